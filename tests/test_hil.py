"""Hardware in the loop: cup_watering in the closed loop through the real backend's own protocol code (Tac3D
UDP receive, Robotiq socket client, ur_rtde over RTDE) against the emulated twin, in real time (about
15 s a run), via the CLI
(``python -m twin hil``). With the built-in receiver always; with the vendor SDK where ``pytac3d`` is
installed (CI installs it)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import yaml

from twin.cli import main

HAVE_SDK = importlib.util.find_spec("PyTac3D") is not None


@pytest.mark.parametrize(
    "source",
    ["builtin", pytest.param("vendor", marks=pytest.mark.skipif(not HAVE_SDK, reason="no pytac3d"))],
)
def test_hil_cup_watering_closed_loop(tmp_path: Path, source: str) -> None:
    out = tmp_path / "hil.json"
    rc = main(["hil", "--scenario", "cup_watering", "--tactile-source", source, "--summary", str(out), "-q"])
    assert rc == 0
    s = json.loads(out.read_text())
    assert s["backend"] == "hil"
    assert s["held"] is True and s["dropped"] is False
    assert s["grip_ratio_median"] is not None and s["grip_ratio_median"] > 1.0
    # the loop is paced by the 30 Hz tactile stream, but how many frames it keeps up with depends on the
    # machine (the vendor SDK decodes in a thread of its own): the rate is benchmarks/bench_rtde.py's to
    # print, not a bound here; the run went through to its end
    assert 0.0 < s["control_rate_hz"] <= 33.0
    assert s["sim_time_s"] > 10.0  # (a loaded machine's slower ticks stretch it: no upper bound)
    assert s["counters"]["invalid_frames"] == 0
    real = s["real"]
    assert real["tactile_rejected"] == 0
    c = real["counters"]
    for k in (
        "tactile_invalid_frames",
        "gripper_disconnects",
        "gripper_errors",
        "gripper_faults",
        "arm_refused",
        "arm_disconnects",
        "arm_writes_dropped",
        *(f"interlock_{kind}" for kind in ("gripper_fault", "gripper_lost", "arm_halted", "arm_lost")),
    ):
        assert c[k] == 0, (k, c)
    # a frame late past the watchdog on a loaded machine holds the gripper for a moment: every hold resumed
    assert c["interlock_holds"] == c["interlock_resumes"] and c["interlock_arm_stops"] == 0, c
    assert c["tactile_zeroed"] == 2 and c["gripper_moves"] > 10 and c["arm_commands"] >= 4
    hil = s["hil"]
    assert hil["wires"]["arm"].startswith("RTDE") and hil["wires"]["tactile"].startswith("Tac3D UDP")
    assert hil["ur"]["rtde_protocol_errors"] == 0 and hil["ur"]["programs_started"] == 1
    assert all(n == 1 for n in hil["calibrations"].values())  # $C once per sensor
    assert hil["robotiq"]["bad_requests"] == 0 and hil["frames_served"] > 300


def test_rig_command_requires_confirmation_and_names_unreachable_devices(tmp_path: Path, capsys) -> None:
    import yaml

    rig = yaml.safe_load(Path("configs/rig.example.yaml").read_text())
    rig["robot_ip"] = "127.0.0.1"
    rig["gripper"]["port"] = 1  # nothing listens there
    rig["tactile"]["sensors"][0]["port"] = 0
    rig["tactile"]["sensors"][1]["port"] = 0
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(rig))
    assert main(["rig", str(path), "-q"]) == 2
    assert "i-understand-the-robot-will-move" in capsys.readouterr().err
    assert main(["rig", str(path), "--dry-run", "-q"]) == 2  # dry run needs no confirmation, but a gripper
    assert "Robotiq URCap server at 127.0.0.1:1" in capsys.readouterr().err
    rig["limits"]["max_sped_m_s"] = 1.0
    path.write_text(yaml.safe_dump(rig))
    assert main(["rig", str(path), "--i-understand-the-robot-will-move", "-q"]) == 2
    assert "limits.max_sped_m_s" in capsys.readouterr().err


def test_twin_mirror_follows_the_real_state() -> None:
    import dataclasses
    import math

    from twin.backend import ArmState, GripperState, Observation
    from twin.dashboard.mirror import TwinMirror

    got = []
    mirror = TwinMirror({"object": "cup"}, forward=got.append)
    try:
        pose = (0.5, 0.1, 0.2, math.pi, 0.0, 0.0)
        obs = Observation(
            0.0, (), GripperState(100, 100, 3, 3, 0, 50.0), ArmState(pose, (0.0,) * 6, (0.0,) * 6)
        )

        @dataclasses.dataclass(frozen=True)
        class Snap:
            observation: Observation

        mirror(Snap(obs))
        assert mirror.sim.tcp.pose() == pytest.approx(pose)
        assert mirror.sim.servo.width_mm == 50.0
        q = got[0].observation.arm.q
        assert (
            any(abs(x) > 1e-6 for x in q) and got[0].observation.arm.tcp_pose == pose
        )  # IK angles filled in
        assert mirror.updates == 1
    finally:
        mirror.close()


@pytest.mark.skipif(importlib.util.find_spec("rtde_receive") is None, reason="ur_rtde not installed")
def test_rig_dry_run_against_the_emulators_leaves_the_controllers_program_untouched(tmp_path: Path) -> None:
    """`python -m twin rig --dry-run` over ur_rtde against the UR controller emulator: it reads the arm
    through the receive interface alone, so no control script is uploaded, and the controller's program
    counters and runtime state are as they were (on a real UR, whatever the operator runs keeps running)."""
    import yaml

    from twin.emulators.hil import start_emulators
    from twin.emulators.ur_controller import pick_loopback_host

    with start_emulators("cup_watering", arm_wire="rtde", ur_host=pick_loopback_host()) as ems:
        assert ems.ur is not None

        def program_state() -> dict[str, object]:
            h = ems.ur.call("health")  # type: ignore[union-attr]
            keys = ("programs_started", "programs_stopped", "programs_refused", "runtime_state", "program")
            return {k: h[k] for k in keys}

        before = program_state()
        width = ems.observation().gripper.width_mm
        rig = tmp_path / "rig.yaml"
        rig.write_text(yaml.safe_dump(ems.rig_config(confirm_motion=False)))
        out = tmp_path / "dry.json"
        rc = main(["rig", str(rig), "--scenario", "cup_watering", "--dry-run", "--duration", "2", "-q",
                   "--summary", str(out)])  # fmt: skip
        assert rc == 0
        assert program_state() == before and before["programs_started"] == 0
        s = json.loads(out.read_text())
        real = s["real"]
        assert real["dry_run"] and real["counters"]["dry_run_commands"] > 30  # it ran and wrote nothing
        assert real["counters"]["reads"] > 30 and real["counters"]["arm_errors"] == 0
        assert ems.observation().gripper.width_mm == pytest.approx(width)  # the fingers never moved


@pytest.mark.skipif(importlib.util.find_spec("rtde_receive") is None, reason="ur_rtde not installed")
def test_the_emulators_command_writes_a_rig_yaml_that_a_dry_run_reads(tmp_path: Path) -> None:
    """`python -m twin emulators --rig-yaml X` serves the twin under the SNs of configs/rig.example.yaml and
    writes a rig config pointing at itself; `python -m twin rig X --dry-run` then reads every device and
    the UR controller runs no program (its dashboard server says so)."""
    import socket
    import subprocess
    import sys
    import time

    from twin.emulators.hil import free_ports
    from twin.emulators.ur_controller import pick_loopback_host

    host = pick_loopback_host()
    rig_yaml, out = tmp_path / "emulated.yaml", tmp_path / "dry.json"
    a, b = free_ports(2)
    em = subprocess.Popen(
        [sys.executable, "-m", "twin", "emulators", "--scenario", "pick_cup", "--tac3d-ports", str(a), str(b),
         "--robotiq-port", "0", "--ur-host", host, "--rig-yaml", str(rig_yaml)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert em.stdout is not None and "Ctrl-C quits" in em.stdout.readline()
        cfg = yaml.safe_load(rig_yaml.read_text())
        assert [s["SN"] for s in cfg["tactile"]["sensors"]] == ["AD2-0065L", "AD2-0066R"]
        assert cfg["robot_ip"] == host
        rc = main(["rig", str(rig_yaml), "--scenario", "pick_cup", "--dry-run", "--duration", "2", "-q",
                   "--summary", str(out)])  # fmt: skip
        assert rc == 0
        s = json.loads(out.read_text())
        assert s["real"]["dry_run"] and s["real"]["counters"]["reads"] > 30
        with socket.create_connection((host, 29999), timeout=5) as dash:
            dash.recv(1024)  # the greeting
            dash.sendall(b"get loaded program\nprogramState\n")
            time.sleep(0.3)
            reply = dash.recv(4096).decode()
        assert "No program loaded" in reply and "STOPPED" in reply
    finally:
        em.terminate()
        em.wait(timeout=20)
