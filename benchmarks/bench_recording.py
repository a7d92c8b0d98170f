"""Benchmark of the recorder: bytes on disk and cost on the control thread, the compact recording against
the JSON one older versions wrote, in the same run, read back by both reference readers.

    python benchmarks/bench_recording.py [--scenario cup_watering] [--duration S] [--no-js]

The scenario runs four times on the headless twin with the same seed: without a recorder; with the JSON
recorder writing on the control thread (``Recorder(encoding="json", background=False)``) on the twin's
frames at full float64 precision, as recordings were before the compact encoding (the reference); the same
on the frames on the sensor's grid (:data:`twin.backend.TACTILE_RESOLUTION`), as the loop consumes them
now (the same ticks as the next run); and with the recorder as it ships (protobuf tactile channels,
encoding and writing on its own thread). For each recorder: the file's bytes; the time each tick's call
costs the control thread (mean, p99); the loop's wall time against the run without a recorder, per tick
(the whole cost the loop sees, the writer thread's share of the interpreter included; the loop runs flat
out here, so this is an upper bound of what a 30 Hz loop that sleeps between ticks sees); the time the
recorder takes to finish after the run. Then ``--realtime-s`` of the scenario at its own 30 Hz pace, with
and without the recorder: the tick's compute time (frames to command, p50 and p99), where the recorder's
thread does its work between the ticks. Then each file is read back: with Python's ``mcap`` (every tick
present, every tactile array equal bit for bit to what the loop consumed) and with the TypeScript
reference reader ``@mcap/core`` from npm, which decodes the protobuf channels with protobufjs from the
schemas in the file (benchmarks/mcap_js; installed once with npm into ~/.cache/gentle-grasp).

Targets: the compact file <= 1/5 of the reference's bytes (the ratio to the JSON file of the same frames is
printed too); <= 0.5 ms per tick on the control thread.
Prints figures; the last line is JSON. Exits 1 if a reader fails or the replay is not exact.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
JS_DIR = HERE / "mcap_js"


def run_once(scenario: str, duration_s: float | None, path: Path | None, *, full_precision: bool = False,
             pacing: str = "fast", **recorder: Any) -> dict[str, Any]:  # fmt: skip
    import twin.sim.backend as sim_backend
    from twin.backend import make_backend
    from twin.recording import Recorder
    from twin.runner import Runner
    from twin.scenario import backend_config, load_scenario

    sc = load_scenario(scenario)
    backend = make_backend("sim")
    backend.configure(backend_config(sc, seed=sc.seed, headless=True))
    precision = sim_backend.at_sensor_precision
    if full_precision:  # the frames as the twin computes them, before they were put on the sensor's grid
        sim_backend.at_sensor_precision = lambda frame: dict(frame)
    seen: list[tuple[dict[str, Any], ...]] = []
    calls: list[float] = []
    rec = Recorder(path, **recorder) if path is not None else None

    def timed(snap: Any) -> None:
        t0 = time.perf_counter()
        if rec is not None:
            rec(snap)
        calls.append(time.perf_counter() - t0)

    def keep(snap: Any) -> None:
        seen.append(tuple(snap.observation.tactile))

    try:
        t0 = time.perf_counter()
        result = Runner(backend, sc, seed=sc.seed, duration_s=duration_s, sinks=[timed, keep],
                        pacing=pacing).run()  # type: ignore[arg-type]
        loop_s = time.perf_counter() - t0
    finally:
        backend.close()
        sim_backend.at_sensor_precision = precision
    t1 = time.perf_counter()
    if rec is not None:
        rec.close()
    finish_s = time.perf_counter() - t1
    c = np.array(calls) * 1e3
    compute = np.array([r["compute_ms"] for r in result.rows])
    return {
        "compute_ms_p50": float(np.percentile(compute, 50)),
        "compute_ms_p99": float(np.percentile(compute, 99)),
        "ticks": len(result.rows),
        "loop_s": loop_s,
        "finish_s": finish_s,
        "call_ms_mean": float(c.mean()),
        "call_ms_p99": float(np.percentile(c, 99)),
        "bytes": path.stat().st_size if path is not None else 0,
        "dropped": getattr(rec, "ticks_dropped", 0),
        "errors": getattr(rec, "errors", 0),
        "seen": seen,
    }


def check_python(path: Path, seen: list[tuple[dict[str, Any], ...]]) -> dict[str, Any]:
    """Read with Python's mcap: complete, every tick, every tactile array bit-exact."""
    from mcap.reader import make_reader

    from twin.recording import decode_frame, read_recording, tactile_topic

    with open(path, "rb") as f:
        n_messages = sum(1 for _ in make_reader(f).iter_messages())
    rec = read_recording(path)
    exact = rec.n_ticks == len(seen)
    for i in range(len(seen[0]) if seen else 0):
        msgs = rec.topic(tactile_topic(i))
        exact = exact and len(msgs) == len(seen)
        for m, frames in zip(msgs, seen, strict=False):
            got, want = decode_frame(m), frames[i]
            exact = (
                exact
                and list(got) == list(want)
                and all(
                    np.array_equal(got[k], want[k]) if isinstance(want[k], np.ndarray) else got[k] == want[k]
                    for k in want
                )
            )
    return {"complete": rec.complete, "ticks": rec.n_ticks, "messages": n_messages, "exact": bool(exact)}


def js_reader() -> Path | None:
    """benchmarks/mcap_js installed (npm ci) in a cache directory keyed by its lock file; None without npm."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        return None
    lock = (JS_DIR / "package-lock.json").read_bytes()
    key = hashlib.sha256(lock + (JS_DIR / "package.json").read_bytes()).hexdigest()[:12]
    root = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "gentle-grasp" / f"mcap_js-{key}"
    if not (root / "node_modules" / "@mcap" / "core").is_dir():
        root.mkdir(parents=True, exist_ok=True)
        for name in ("package.json", "package-lock.json"):
            shutil.copy(JS_DIR / name, root / name)
        subprocess.run(["npm", "ci", "--no-audit", "--no-fund", "--loglevel=error"], cwd=root, check=True,
                       stdout=subprocess.DEVNULL, timeout=600)  # fmt: skip
    shutil.copy(JS_DIR / "read_mcap.mjs", root / "read_mcap.mjs")
    return root / "read_mcap.mjs"


def check_js(script: Path, path: Path) -> dict[str, Any]:
    out = subprocess.run(["node", str(script), str(path)], capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        return {"ok": False, "error": out.stderr.strip().splitlines()[-1:] or ["exit " + str(out.returncode)]}
    d = json.loads(out.stdout.strip().splitlines()[-1])
    return {"ok": True, "messages": d["messages"], "topics": {t: v["count"] for t, v in d["topics"].items()},
            "first_tactile": d["topics"].get("/tactile/left", {}).get("first")}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="cup_watering")
    ap.add_argument("--duration", type=float, default=None, help="run time [s] (default: the scenario's)")
    ap.add_argument("--no-js", action="store_true", help="skip the @mcap/core check")
    ap.add_argument("--realtime-s", type=float, default=8.0,
                    help="also run this long at real time, with and without the recorder (0: not)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_recording_"))
    try:
        bare = run_once(args.scenario, args.duration, None)
        ref = run_once(args.scenario, args.duration, tmp / "json.mcap", encoding="json", background=False)
        full = run_once(args.scenario, args.duration, tmp / "json_full.mcap", encoding="json",
                        background=False, full_precision=True)  # fmt: skip
        new = run_once(args.scenario, args.duration, tmp / "compact.mcap")
        js = None if args.no_js else js_reader()
        ok = True
        machine = f"{os.cpu_count()} cores, {platform.machine()}, Python {platform.python_version()}"
        res: dict[str, Any] = {"scenario": args.scenario, "ticks": new["ticks"], "machine": machine}
        runs = (("json_full_precision", full, tmp / "json_full.mcap"), ("json", ref, tmp / "json.mcap"),
                ("compact", new, tmp / "compact.mcap"))  # fmt: skip
        for name, r, path in runs:
            py = check_python(path, r["seen"])
            extra = r["loop_s"] - bare["loop_s"]
            fig = {
                "bytes": r["bytes"],
                "call_ms_mean": r["call_ms_mean"],
                "call_ms_p99": r["call_ms_p99"],
                "loop_ms_per_tick_added": 1e3 * extra / r["ticks"],
                "finish_s": r["finish_s"],
                "ticks_dropped": r["dropped"],
                "python_reader": py,
            }
            ok = ok and py["exact"] and py["complete"] and r["errors"] == 0 and r["dropped"] == 0
            if js is not None:
                fig["js_reader"] = check_js(js, path)
                ok = ok and fig["js_reader"]["ok"] and fig["js_reader"]["messages"] == py["messages"]
            res[name] = fig
            print(f"{name:19s} {r['bytes'] / 1e6:7.2f} MB  call {r['call_ms_mean']:.3f} ms (p99 "
                  f"{r['call_ms_p99']:.3f})  loop +{fig['loop_ms_per_tick_added']:.3f} ms/tick  finish "
                  f"{r['finish_s']:.2f} s  python reader: {py}  js reader: "
                  f"{fig.get('js_reader', {}).get('messages', 'skipped')} messages")  # fmt: skip
        # against what the JSON recorder wrote of the frames at full precision (the recordings before the
        # compact encoding), and against the JSON recorder on the same frames as the compact one
        res["bytes_ratio"] = new["bytes"] / full["bytes"]
        res["bytes_ratio_same_frames"] = new["bytes"] / ref["bytes"]
        res["call_ms_ratio"] = new["call_ms_mean"] / full["call_ms_mean"]
        # at the loop's own pace (30 Hz, sleeping between ticks), where the recorder's thread works in the
        # gaps: the tick's compute time (frames to command) with and without it
        rt = args.realtime_s
        if rt > 0:
            rt_bare = run_once(args.scenario, rt, None, pacing="realtime")
            rt_rec = run_once(args.scenario, rt, tmp / "rt.mcap", pacing="realtime")
            res["realtime"] = {"duration_s": rt, "ticks": rt_rec["ticks"],
                               "compute_ms_p50": [rt_bare["compute_ms_p50"], rt_rec["compute_ms_p50"]],
                               "compute_ms_p99": [rt_bare["compute_ms_p99"], rt_rec["compute_ms_p99"]],
                               "call_ms_mean": rt_rec["call_ms_mean"],
                               "call_ms_p99": rt_rec["call_ms_p99"]}  # fmt: skip
            print(f"realtime {rt:g} s: tick compute p50 {rt_bare['compute_ms_p50']:.2f} -> "
                  f"{rt_rec['compute_ms_p50']:.2f} ms, p99 {rt_bare['compute_ms_p99']:.2f} -> "
                  f"{rt_rec['compute_ms_p99']:.2f} ms without -> with the recorder; hand-over "
                  f"{rt_rec['call_ms_mean']:.3f} ms (p99 {rt_rec['call_ms_p99']:.3f})")  # fmt: skip
        res["targets"] = {
            "bytes_at_most_a_fifth": res["bytes_ratio"] <= 0.2,
            "control_thread_at_most_0.5_ms_per_tick": res["compact"]["call_ms_mean"] <= 0.5,
        }
        res["readers_ok"] = ok
        print(
            f"compact / json at full precision: bytes {res['bytes_ratio']:.3f}, control-thread ms per tick "
            f"{res['call_ms_ratio']:.3f}; compact / json of the same frames: bytes "
            f"{res['bytes_ratio_same_frames']:.3f}; the loop alone "
            f"{1e3 * bare['loop_s'] / bare['ticks']:.2f} ms/tick"
        )
        print(json.dumps(res))
        return 0 if ok else 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
