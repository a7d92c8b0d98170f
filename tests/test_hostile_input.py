"""Hostile input, case by case: every file, datagram and command-line value the project reads is
untrusted. Each case asserts either a clear one-line error or a bounded, counted reaction, and
that nothing stalls. The dashboard's origin check is in test_dashboard_security.py, the
emulators' port checks, idle timeout and connection cap in test_emulator_hardening.py."""

from __future__ import annotations

import importlib.util
import json
import resource
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from twin.cli import main
from twin.errors import TwinConfigError, brief
from twin.yamlfiles import parse_yaml, read_mapping

#: nine levels of nine-fold aliases: 9^9 (387 million) leaves from a few hundred bytes
ALIAS_BOMB = "\n".join(
    ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
)


def rss_mib() -> float:
    """The process's resident set now (not the peak), in MiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def one_line_error(capsys: Any, argv: list[str], needle: str, *, within_s: float = 10.0) -> str:
    """``python -m twin argv`` exits 2 within ``within_s`` with one stderr line naming ``needle``."""
    t0 = time.monotonic()
    rc = main(argv)
    took = time.monotonic() - t0
    err = capsys.readouterr().err.strip()
    assert rc == 2, (argv, rc, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in err, err
    assert needle in lines[0], (needle, lines[0])
    assert took < within_s, took
    return lines[0]


# --------------------------------------------------------------------------------------- the YAML reader


def test_alias_bomb_is_refused_at_once_without_memory() -> None:
    rss0 = rss_mib()
    t0 = time.monotonic()
    with pytest.raises(TwinConfigError, match="aliases"):
        parse_yaml(ALIAS_BOMB + "\nSN: *a8\n", "header")
    assert time.monotonic() - t0 < 0.5
    assert rss_mib() - rss0 < 20


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("a: " + "[" * 5000 + "]" * 5000, "not valid YAML"),  # deeper than libyaml's own limit
        ("a: " + "[" * 40 + "]" * 40, "nested deeper than 32"),
        ("x: " + "1" * 5000, "not valid YAML"),  # an int over Python's digit limit
        ("a: 1\n---\nb: 2\n", "more than one YAML document"),
        ("{[1]: 2}", "not valid YAML"),  # an unhashable key
        ("x: !!python/object/apply:os.system [ls]", "not valid YAML"),  # no arbitrary tags
        ("\x00\x01", "not text"),
        ("a: [1, 2\n", "not valid YAML"),
    ],
)
def test_malformed_yaml_is_one_line_error(text: str, needle: str) -> None:
    with pytest.raises(TwinConfigError) as e:
        parse_yaml(text, "t.yaml")
    msg = str(e.value)
    assert needle in msg and "\n" not in msg and len(msg) < 300, msg


def test_too_many_nodes_and_too_many_bytes_are_refused() -> None:
    with pytest.raises(TwinConfigError, match="more than 100 YAML nodes"):
        parse_yaml("[" + ", ".join(["1"] * 200) + "]", "t", max_nodes=100)
    with pytest.raises(TwinConfigError, match="larger than 1000 bytes"):
        parse_yaml("a: " + "x" * 2000, "t", max_bytes=1000)


def test_yaml_12_floats_are_numbers() -> None:
    got = parse_yaml("mu: 1e9\nx: 2E-3\ny: -1.5e+2\nz: 1_000\ns: '1e9'\nv: 1.0\n", "t")
    assert got == {"mu": 1e9, "x": 2e-3, "y": -150.0, "z": 1000, "s": "1e9", "v": 1.0}
    assert isinstance(got["mu"], float)


def test_brief_bounds_work_and_length() -> None:
    shared: list[Any] = ["x" * 10**6]
    for _ in range(30):  # a deeply shared structure: its full repr would never finish
        shared = [shared] * 10
    t0 = time.monotonic()
    text = brief(shared)
    assert time.monotonic() - t0 < 2.0 and len(text) <= 80  # bounded: a full repr would take forever
    assert len(brief("y" * 10**7)) <= 80 and len(brief(10**5000)) <= 80
    assert brief("short") == "'short'" and brief("plain", quote=False) == "plain"


# ---------------------------------------------------------------------------------------- config files


def _bomb_files(tmp_path: Path) -> dict[str, Path]:
    files = {}
    for kind in ("scenario", "suite", "rig", "backend", "catalogue"):
        p = tmp_path / f"{kind}_bomb.yaml"
        p.write_text(ALIAS_BOMB + "\nname: *a8\n")
        files[kind] = p
    return files


def test_alias_bombs_in_every_config_kind_fail_fast_and_flat(tmp_path: Path, capsys: Any) -> None:
    from twin.evaluation.suite import load_suite
    from twin.objects import load_catalogue
    from twin.scenario import load_scenario

    f = _bomb_files(tmp_path)
    rss0 = rss_mib()
    for load, path in (
        (load_scenario, f["scenario"]),
        (load_suite, f["suite"]),
        (lambda p: read_mapping(p, "rig YAML"), f["rig"]),
        (load_catalogue, f["catalogue"]),
    ):
        t0 = time.monotonic()
        with pytest.raises(TwinConfigError, match="aliases"):
            load(path)
        assert time.monotonic() - t0 < 1.0
    one_line_error(capsys, ["run", "--scenario", str(f["scenario"]), "-q"], "aliases")
    one_line_error(capsys, ["run", "--backend-config", str(f["backend"]), "--duration", "1", "-q"], "aliases")
    one_line_error(capsys, ["evaluate", "--suite", str(f["suite"]), "-q", "--out", str(tmp_path)], "aliases")
    one_line_error(capsys, ["rig", str(f["rig"]), "--dry-run", "-q"], "aliases")
    assert rss_mib() - rss0 < 50


def test_binary_files_directories_and_deep_nesting_are_one_line_errors(tmp_path: Path, capsys: Any) -> None:
    binary = tmp_path / "blob.yaml"
    binary.write_bytes(bytes(range(256)) * 4)
    deep = tmp_path / "deep.yaml"
    deep.write_text("name: x\nsteps: " + "[" * 5000 + "]" * 5000 + "\n")
    folder = tmp_path / "folder.yaml"
    folder.mkdir()
    one_line_error(capsys, ["run", "--scenario", str(binary), "-q"], "not UTF-8")
    one_line_error(capsys, ["evaluate", "--suite", str(binary), "-q", "--out", str(tmp_path)], "not UTF-8")
    one_line_error(capsys, ["rig", str(binary), "--dry-run", "-q"], "not UTF-8")
    one_line_error(capsys, ["run", "--scenario", str(folder), "-q"], "is a directory")
    one_line_error(capsys, ["run", "--scenario", str(deep), "-q"], "not valid YAML")
    one_line_error(capsys, ["run", "--scenario", "no\x00such", "-q"], "not a name or a path")


def _scenario_with(tmp_path: Path, **changes: Any) -> Path:
    from twin.scenario import SCENARIO_DIR

    raw = yaml.safe_load((SCENARIO_DIR / "pick_cup.yaml").read_text())
    for dotted, value in changes.items():
        target = raw
        *head, last = dotted.split("__")
        for k in head:
            target = target[int(k)] if isinstance(target, list) else target.setdefault(k, {})
        target[last] = value
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


def test_scenario_sizes_are_bounded(tmp_path: Path, capsys: Any) -> None:
    from twin.scenario import SCENARIO_DIR

    raw = yaml.safe_load((SCENARIO_DIR / "shake.yaml").read_text())
    step = next(i for i, s in enumerate(raw["steps"]) if "arm" in s)
    raw["steps"][step]["arm"]["repeat"] = 1_000_000_000
    p = tmp_path / "repeat.yaml"
    p.write_text(yaml.safe_dump(raw))
    one_line_error(capsys, ["run", "--scenario", str(p), "-q"], f"steps[{step}].arm.repeat: must be <= 10000")
    one_line_error(
        capsys,
        ["run", "--scenario", str(_scenario_with(tmp_path, estimator__n_particles=100_000_000)), "-q"],
        "n_particles must be an int in 2..100000",
    )
    one_line_error(
        capsys,
        ["run", "--scenario", str(_scenario_with(tmp_path, duration_s=1e12)), "-q"],
        "duration_s: must be <= 86400",
    )
    one_line_error(
        capsys,
        ["run", "--scenario", str(_scenario_with(tmp_path, estimator__field__grid_points=10**8)), "-q"],
        "grid_points must be an int in 8..10000",
    )


def test_mu_written_as_1e9_is_a_number(tmp_path: Path) -> None:
    from twin.scenario import load_scenario

    p = tmp_path / "mu.yaml"
    p.write_text(_scenario_with(tmp_path).read_text().replace("object: cup", "object: cup\nmu: 1e9"))
    assert load_scenario(p).mu is not None and load_scenario(p).mu.values == (1e9,)


# --------------------------------------------------------------------------------------------- the CLI


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["run", "--duration", "nan"], "argument --duration: must be finite"),
        (["run", "--duration", "inf"], "argument --duration: must be finite"),
        (["run", "--duration", "0"], "argument --duration: must be in (0, 86400]"),
        (["run", "--duration", "-5"], "argument --duration: must be in (0, 86400]"),
        (["run", "--seed", "-1"], "argument --seed: must be an integer in 0..4294967295"),
        (["run", "--seed", "1e3"], "argument --seed: not an integer"),
        (["run", "--dashboard", "--port", "70000"], "argument --port: must be an integer in 0..65535"),
        (["run", "--dashboard", "--port", "-1"], "argument --port: must be an integer in 0..65535"),
        (["evaluate", "--trials", "-3"], "argument --trials: must be an integer in 1..100000"),
        (["evaluate", "--workers", "0"], "argument --workers: must be an integer in 1..256"),
        (["replay", "x.mcap", "--seed", "-2"], "argument --seed"),
        (["hil", "--duration", "0"], "argument --duration"),
        (["rig", "r.yaml", "--port", "99999"], "argument --port"),
    ],
)
def test_command_line_numbers_are_checked_before_anything_runs(argv: list[str], needle: str, capsys) -> None:
    one_line_error(capsys, argv, needle, within_s=2.0)


def test_output_paths_are_checked_before_the_run(tmp_path: Path, capsys: Any) -> None:
    (tmp_path / "file").write_text("")
    bad = str(tmp_path / "file" / "out.json")  # its folder cannot be made: the parent is a file
    recording = tmp_path / "r.mcap"
    assert main(["run", "--duration", "0.2", "-q", "--record", str(recording)]) == 0
    capsys.readouterr()
    for argv, flag in (
        (["run", "--summary", bad], "--summary"),
        (["run", "--trace", bad], "--trace"),
        (["run", "--record", bad], "--record"),
        (["replay", str(recording), "--summary", bad], "--summary"),
        (["replay", str(recording), "--trace", bad], "--trace"),
        (["hil", "--summary", bad], "--summary"),
        (["rig", "r.yaml", "--trace", bad], "--trace"),
        (["evaluate", "--out", bad], "--out"),
        (["evaluate", "--out", str(tmp_path / "file")], "--out"),  # a file, not a folder
        (["run", "--summary", str(tmp_path)], "--summary"),  # a folder, not a file
        (["plot", str(recording), "--out", bad], "--out"),
    ):
        one_line_error(capsys, argv, f"argument {flag}", within_s=2.0)
    # a folder that does not exist yet is made before the run, and the results land in it
    out = tmp_path / "new" / "deeper" / "s.json"
    assert main(["run", "--duration", "0.2", "-q", "--summary", str(out)]) == 0
    assert json.loads(out.read_text())["scenario"] == "cup_watering"


# ------------------------------------------------------------------------------------------- rig limits


@pytest.mark.parametrize(
    ("section", "key", "value", "needle"),
    [
        ("limits", "force_cap_n", 1e6, "limits.force_cap_n: must be <= 235.0 (the 2F-85's grip force"),
        ("limits", "force_cap_n", 5.0, "limits.force_cap_n: must be >= 20.0"),
        ("limits", "max_speed_m_s", 100, "limits.max_speed_m_s: must be <= 1.0 (the UR5e's typical TCP"),
        ("limits", "max_acc_m_s2", 1000, "limits.max_acc_m_s2: must be <= 5.0"),
        ("limits", "max_servo_step_m", 1.0, "limits.max_servo_step_m: must be <= 0.05"),
        ("watchdog", "stale_frame_s", 60, "watchdog.stale_frame_s: must be <= 2.0"),
        ("rtde", "frequency_hz", 10_000, "rtde.frequency_hz: must be in (0, 500]"),
        ("gripper", "port", 70000, "gripper.port: must be <= 65535 (a TCP port number)"),
    ],
)
def test_rig_limits_have_plausibility_bounds(section: str, key: str, value: Any, needle: str) -> None:
    from twin.real.rig_config import RigConfig

    rig = yaml.safe_load(Path("configs/rig.example.yaml").read_text())
    RigConfig.parse(rig)  # the example itself is plausible
    rig.setdefault(section, {})[key] = value
    with pytest.raises(TwinConfigError) as e:
        RigConfig.parse(rig)
    assert needle in str(e.value), str(e.value)


def test_rig_workspace_must_lie_within_reach() -> None:
    from twin.real.rig_config import RigConfig

    rig = yaml.safe_load(Path("configs/rig.example.yaml").read_text())
    rig["limits"]["workspace"]["z_m"] = [0.0, 50.0]
    needle = r"limits\.workspace\.z_m\[1\]: must be <= 1\.0 .*within \+-1.0 m"
    with pytest.raises(TwinConfigError, match=needle):
        RigConfig.parse(rig)


def test_unknown_keys_of_any_type_and_number_are_named_briefly() -> None:
    from twin.real.rig_config import RigConfig

    rig = yaml.safe_load(Path("configs/rig.example.yaml").read_text())
    rig["limits"].update({"x" * 10_000: 1, **{f"k{i}": i for i in range(50)}})
    with pytest.raises(TwinConfigError) as e:
        RigConfig.parse(rig)
    msg = str(e.value)
    assert "rig config limits.xxx" in msg and "unknown key; known: force_cap_n" in msg and len(msg) < 600, msg
    rig["limits"] = {1: "an int key"}
    with pytest.raises(TwinConfigError, match=r"^rig config limits: keys must be strings$"):
        RigConfig.parse(rig)


# -------------------------------------------------------------------------------------- the Tac3D wire


def _bomb_datagram(serial: int) -> bytes:
    from twin.real.tac3d_protocol import TAC3D_DATAGRAM_HEADER

    header = (ALIAS_BOMB + "\nSN: *a8\nindex: 1\ntimestamp: 1.0\nmsg: ''\ndata: []\n").encode()
    return TAC3D_DATAGRAM_HEADER.pack(serial, 0, 0) + header


def test_reassembler_rejects_the_bomb_in_bounded_time() -> None:
    from twin.real.tac3d_protocol import Tac3DReassembler

    r = Tac3DReassembler()
    rss0 = rss_mib()
    t0 = time.perf_counter()
    for k in range(100):
        assert r.feed(_bomb_datagram(k), ("10.0.0.9", 9), float(k)) is None
    per = (time.perf_counter() - t0) / 100
    assert r.counters.bad_yaml == 100 and per < 0.005, per
    assert rss_mib() - rss0 < 20


def test_a_frame_announcing_too_many_datagrams_is_refused() -> None:
    from twin.real.tac3d_protocol import TAC3D_DATAGRAM_HEADER, Tac3DReassembler

    r = Tac3DReassembler()
    assert r.feed(TAC3D_DATAGRAM_HEADER.pack(1, 65535, 1) + b"x" * 1392, None, 0.0) is None
    assert r.counters.too_large == 1 and r.pending_frames == 0


def test_source_pinning_rejects_a_known_sn_from_another_address() -> None:
    from twin.emulators.tac3d_emulator import synthetic_tac3d_frame
    from twin.real.tac3d_protocol import Tac3DReassembler, encode_tac3d_frame

    r = Tac3DReassembler(source_silence_s=0.5)
    sensor, intruder = ("192.168.1.20", 4000), ("192.168.1.66", 4000)

    def feed(index: int, addr: Any, t: float) -> Any:
        out = None
        for d in encode_tac3d_frame(synthetic_tac3d_frame("L", index=index, timestamp_s=t), serial=index):
            out = r.feed(d, addr, t)
        return out

    assert feed(1, sensor, 0.0) is not None
    assert feed(2, intruder, 0.1) is None and r.counters.foreign_source == 1
    assert feed(3, sensor, 0.2) is not None  # the sensor's own stream goes on
    # a restarted core sends from a new address: accepted once the pinned one has been silent long enough
    assert feed(4, intruder, 0.6) is None and r.counters.foreign_source == 2
    assert feed(5, intruder, 0.8) is not None
    assert feed(6, sensor, 0.9) is None  # and the pin moved with it


def test_bomb_on_the_sensor_port_does_not_delay_the_next_frame() -> None:
    from twin.emulators.tac3d_emulator import synthetic_tac3d_frame
    from twin.real.tac3d_protocol import encode_tac3d_frame
    from twin.real.tac3d_receiver import Tac3DReceiver

    with Tac3DReceiver(port=0, bind_ip="127.0.0.1", sensors=["L"]) as rx, socket.socket(
        socket.AF_INET, socket.SOCK_DGRAM
    ) as tx:
        target = ("127.0.0.1", rx.port)
        rss0 = rss_mib()
        for i in range(1, 4):
            tx.sendto(_bomb_datagram(1000 + i), target)
            t0 = time.monotonic()
            for d in encode_tac3d_frame(synthetic_tac3d_frame("L", index=i, timestamp_s=i / 30), serial=i):
                tx.sendto(d, target)
            frame = rx.wait_for_frame("L", timeout_s=1.0, newer_than_index=i - 1 if i > 1 else None)
            assert frame["index"] == i
            # a bomb expanded would take seconds; the bound leaves a loaded machine its margin
            assert time.monotonic() - t0 < 0.25
        assert rx.counters().bad_yaml == 3
        assert rss_mib() - rss0 < 20


@pytest.mark.skipif(importlib.util.find_spec("PyTac3D") is None, reason="no pytac3d")
def test_vendor_sdk_is_screened_from_bombs_and_short_datagrams() -> None:
    """The vendor SDK's own receive thread dies on a short datagram or a header whose SN is not a string,
    and expands aliases; the adapter screens every datagram before the SDK sees it, and counts it."""
    from twin.emulators.tac3d_emulator import synthetic_tac3d_frame
    from twin.real.tac3d_protocol import encode_tac3d_frame
    from twin.real.tac3d_receiver import VendorTac3DReceiver

    rx = VendorTac3DReceiver(port=0, bind_ip="127.0.0.1", sensors=["L"])
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            target = ("127.0.0.1", rx.port)

            def frame_latency(i: int, *junk: bytes) -> float:
                for d in junk:
                    tx.sendto(d, target)
                t0 = time.monotonic()
                frame = synthetic_tac3d_frame("L", index=i, timestamp_s=i / 30)
                for d in encode_tac3d_frame(frame, serial=i):
                    tx.sendto(d, target)
                got = rx.wait_for_frame("L", timeout_s=1.0, newer_than_index=i - 1 if i > 1 else None)
                assert got["index"] == i
                return time.monotonic() - t0

            # the SDK's own decoding of a frame (ruamel.yaml) takes a good part of a frame period:
            # the bomb must add less than one period to that
            clean = max(frame_latency(i) for i in range(1, 4))
            rss0 = rss_mib()
            for i in range(4, 7):
                late = frame_latency(i, _bomb_datagram(1000 + i), b"\x01\x02")
                assert late < clean + 1 / 30, (late, clean)
            assert rx.receiving and rx.screened == {"bad_yaml": 3, "short": 3} and rx.rejected == 6
            assert rss_mib() - rss0 < 20
    finally:
        rx.close()


def test_bomb_stream_through_hil_keeps_the_loop_ticking() -> None:
    """The real backend in the closed loop against the emulated twin, while a hostile host floods both
    sensor ports with alias-bomb headers (50 a second each): the loop keeps ticking on fresh frames,
    every bomb is counted, and no sensor ever falls silent. What a loaded machine may change (a frame
    late past the 0.2 s stale limit now and then) is not held against it; a stall of the loop by the
    bombs (its largest gap between ticks over 0.5 s, 15 frame periods) would be."""
    from twin.emulators.hil import start_emulators
    from twin.real.backend import HilRealBackend
    from twin.runner import Runner
    from twin.scenario import load_scenario

    sc = load_scenario("cup_watering")
    ems = start_emulators(sc, seed=sc.seed, serve_tactile=False)
    backend = HilRealBackend(emulators=ems)
    stop = threading.Event()
    sent = [0]

    def flood() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            k = 0
            while not stop.is_set() and k < 2000:
                for port in ems.tac3d_ports:
                    s.sendto(_bomb_datagram(k), ("127.0.0.1", port))
                    sent[0] += 1
                k += 1
                time.sleep(0.02)

    walls: list[float] = []
    try:
        backend.configure(ems.rig_config())
        ems.serve_tactile()
        attacker = threading.Thread(target=flood, daemon=True)
        attacker.start()
        rss0 = rss_mib()
        runner = Runner(backend, sc, seed=sc.seed, pacing="fast", duration_s=4.0,
                        sinks=[lambda snap: walls.append(time.monotonic())])  # fmt: skip
        runner.run()
        stop.set()
        attacker.join(timeout=2.0)
        health = backend.health()
    finally:
        stop.set()
        backend.close()
        ems.close()
    gaps = np.diff(walls)
    assert len(walls) > 90 and gaps.max() < 0.5, (len(walls), gaps.max())
    bad_yaml = sum(t["receiver"]["bad_yaml"] for t in health["tactile"].values())
    assert bad_yaml >= 0.9 * sent[0] > 100, (bad_yaml, sent[0])
    c = health["counters"]
    assert c["tactile_frames"] >= 0.8 * 2 * len(walls) and c["interlock_tactile_silent"] == 0, c
    assert rss_mib() - rss0 < 50


# ----------------------------------------------------------------------------------------- recordings


def test_a_recording_missing_its_last_byte_is_incomplete(tmp_path: Path) -> None:
    from twin.recording import read_recording

    path = tmp_path / "r.mcap"
    assert main(["run", "--duration", "0.3", "-q", "--record", str(path)]) == 0
    assert read_recording(path).complete
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-1])
    rec = read_recording(cut)
    assert not rec.complete and rec.n_ticks == read_recording(path).n_ticks


def test_the_dashboard_is_read_only_on_a_backend_that_drives_hardware() -> None:
    from twin.backend import BackendBase, make_backend
    from twin.cli import dashboard_read_only

    rig_like = BackendBase(name="rig")  # no ground truth, as the real backend
    sim = make_backend("sim")
    assert dashboard_read_only(rig_like, read_only=False, control=False)
    assert not dashboard_read_only(rig_like, read_only=False, control=True)  # --dashboard-control
    assert not dashboard_read_only(sim, read_only=False, control=False)
    assert dashboard_read_only(sim, read_only=True, control=True)  # --read-only always wins
