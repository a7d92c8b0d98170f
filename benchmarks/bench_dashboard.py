"""Control tick timing with the dashboard: no dashboard, dashboard without a browser, and with a
headless chromium connected (prints figures; last line is JSON).

    python benchmarks/bench_dashboard.py [--seconds 10]

Each condition runs the twin in real time (30 Hz) on a scenario that holds the cup, and measures
in the same run: the compute time of a tick (read -> metrics -> filter -> controller; the
snapshot's ``tick_compute_s``), the whole loop period (wall time between ticks, which includes
the twin's physics and the sinks), and the dashboard's redraw rate. Needs Debian's chromium and
playwright for the third condition (skipped with a note otherwise).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import threading
import time

import numpy as np

from twin.backend import make_backend
from twin.runner import Runner
from twin.scenario import backend_config, parse_scenario

SCENARIO = {
    "name": "bench_hold",
    "object": "cup",
    "duration_s": 120,
    "steps": [
        {"phase": "reach", "timeout_s": 8},
        {"phase": "load", "timeout_s": 3, "arm": {"moves": [{"to": [0, 0, 0.002], "speed": 0.01}]}},
        {"phase": "lift", "arm": {"moves": [{"to": [0, 0, 0.05], "speed": 0.1}]}},
        {"phase": "hold", "duration_s": 110},
        {"phase": "release", "duration_s": 1},
    ],
}
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


def run_condition(seconds: float, *, dashboard: bool, browser: bool) -> dict[str, float]:
    scenario = parse_scenario(SCENARIO)
    backend = make_backend("sim")
    backend.configure(backend_config(scenario, seed=0, headless=True))
    dash = None
    sinks = []
    compute, walls = [], []

    def timing(s):
        compute.append(s.tick_compute_s)
        walls.append(s.wall_s)

    sinks.append(timing)
    if dashboard:
        from twin.dashboard import Dashboard

        dash = Dashboard(port=0)
        sinks.append(dash.publish)
    runner = Runner(backend, scenario, pacing="realtime", sinks=sinks, duration_s=seconds + 3.0)
    th = threading.Thread(target=runner.run, daemon=True)
    pw = None
    try:
        if browser and dash is not None:
            from playwright.sync_api import sync_playwright

            pw = sync_playwright().start()
            b = pw.chromium.launch(
                executable_path=CHROMIUM,
                args=["--no-sandbox", "--headless=new", "--disable-gpu", "--disable-background-networking"],
            )
            page = b.new_page(viewport={"width": 1600, "height": 1200})
            page.goto(dash.url)
        th.start()
        time.sleep(3.0)  # past reach and lift: measure the hold
        n0 = len(compute)
        f0 = dash.frames_drawn if dash else 0
        t0 = time.perf_counter()
        time.sleep(seconds)
        dt = time.perf_counter() - t0
        n1 = len(compute)
        frames = (dash.frames_drawn - f0) if dash else 0
    finally:
        runner.stop_requested = True
        th.join(timeout=10)
        backend.close()
        if dash is not None:
            dash.close()
        if pw is not None:
            pw.stop()
    c = np.array(compute[n0:n1]) * 1e3
    periods = np.diff(np.array(walls[n0:n1])) * 1e3
    return {
        "ticks": int(n1 - n0),
        "tick_compute_median_ms": float(np.median(c)),
        "tick_compute_p99_ms": float(np.percentile(c, 99)),
        "loop_period_median_ms": float(np.median(periods)),
        "loop_period_p99_ms": float(np.percentile(periods, 99)),
        "control_rate_hz": float((n1 - n0) / dt),
        "dashboard_redraw_hz": float(frames / dt),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    res: dict[str, dict[str, float] | str] = {}
    res["no_dashboard"] = run_condition(args.seconds, dashboard=False, browser=False)
    res["dashboard_no_browser"] = run_condition(args.seconds, dashboard=True, browser=False)
    have_browser = os.path.exists(CHROMIUM)
    try:
        import playwright  # noqa: F401
    except ImportError:
        have_browser = False
    if have_browser:
        res["dashboard_with_browser"] = run_condition(args.seconds, dashboard=True, browser=True)
    else:
        res["dashboard_with_browser"] = "skipped: chromium or playwright missing"
    for name, r in res.items():
        if isinstance(r, str):
            print(f"{name:24s} {r}")
            continue
        print(
            f"{name:24s} tick compute median {r['tick_compute_median_ms']:.3f} ms "
            f"p99 {r['tick_compute_p99_ms']:.3f} ms"
            f" | loop period median {r['loop_period_median_ms']:.1f} ms p99 {r['loop_period_p99_ms']:.1f} ms"
            f" | {r['control_rate_hz']:.1f} Hz control, {r['dashboard_redraw_hz']:.1f} Hz redraw"
        )
    base = res["no_dashboard"]
    if isinstance(base, dict):
        for name in ("dashboard_no_browser", "dashboard_with_browser"):
            r = res[name]
            if isinstance(r, dict):
                r["tick_compute_ratio_vs_no_dashboard"] = (
                    r["tick_compute_median_ms"] / base["tick_compute_median_ms"]
                )
    print(json.dumps(res))


if __name__ == "__main__":
    main()
