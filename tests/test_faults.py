"""Faults on the rig's wires (twin.emulators.faults) and the campaign that measures them
(twin.emulators.campaign): the kinds and their triggers, the emulators' fault hooks, and every kind on
the campaign's short grasp, each held to the rig's promise (docs/rig.md): nothing dropped that the
fault-free grasp holds, the gripper never opened by a fault, the arm stopped when a fault needs it
and never moved while stopped, and the recording complete or a readable prefix with the fault in it.
What is asserted is what happened and in which order, not how fast a loaded machine did it."""

from __future__ import annotations

import importlib.util
import itertools
import json
import socket
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from twin.emulators.faults import FAULTS, PROCESS_FAULTS, FaultInjector, parse_fault
from twin.errors import TwinConfigError

HAVE_UR_RTDE = importlib.util.find_spec("rtde_receive") is not None


def test_kinds_cover_every_wire_and_triggers_parse() -> None:
    wires = {k.wire for k in FAULTS.values()}
    assert wires == {"tactile", "gripper", "arm", "combined"} and len(FAULTS) + len(PROCESS_FAULTS) >= 15
    f = parse_fault("gripper_fault_1@hold+0.5")
    assert (f.kind.name, f.phase, f.offset_s, f.at_s) == ("gripper_fault_1", "hold", 0.5, None)
    assert parse_fault("left_dead@3.25").at_s == 3.25 and parse_fault("lossy_1@lift").offset_s == 0.0
    for bad in ("nope@1", "left_dead", "left_dead@", "left_dead@grasp", "left_dead@-1"):
        with pytest.raises(TwinConfigError):
            parse_fault(bad)


class _Recorder:
    """Stand-in emulators: every fault action that reaches them, in order."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[Any, ...]]] = []
        rec = self

        class Part:
            def __getattr__(self, name: str) -> Any:
                return lambda *a, **kw: rec.calls.append((name, a + tuple(sorted(kw.items()))))

        self.tac3d, self.robotiq = Part(), Part()
        self.sensors = ("L", "R")

    def fault(self, name: str, *args: Any) -> None:
        self.calls.append((name, args))


def test_the_injector_fires_on_the_phase_and_plays_the_timeline_in_order() -> None:
    ems = _Recorder()
    inj = FaultInjector(
        ems, [parse_fault("stream_returns_while_fault@hold+0.1"), parse_fault("rtde_drop@0.5")]
    )
    try:
        for k in range(40):  # a 30 Hz loop: reach, then the hold from 0.2 s
            inj(SimpleNamespace(time_s=k / 30, phase="reach" if k < 6 else "hold"))
        deadline = time.monotonic() + 10.0
        while len(inj.log) < 5 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        inj.close()
    whats = [w for _t, _label, w in inj.log]
    assert whats[0] == "both sensors silent" or whats[0] == "RTDE dropped"
    fault = [w for _t, lab, w in inj.log if lab.startswith("stream_returns")]
    assert fault == [
        "both sensors silent",
        "gripper fault 0x08",
        "both sensors back",
        "gripper fault cleared",
    ]
    times = [t for t, lab, _w in inj.log if lab.startswith("stream_returns")]
    assert all(b - a >= 0.19 for a, b in itertools.pairwise(times))  # never early
    assert ("drop_rtde", ()) in ems.calls and ("inject_fault", (8,)) in ems.calls
    events = inj.take_events()
    assert events[0].startswith("fault:") and inj.take_events() == []


def test_the_tac3d_emulator_mutes_restarts_and_jumps_a_sensor() -> None:
    from twin.emulators.hil import free_ports
    from twin.emulators.tac3d_emulator import Tac3DEmulator, synthetic_tac3d_frame
    from twin.real.tac3d_receiver import Tac3DReceiver

    port = free_ports(1)[0]
    with Tac3DReceiver(port=port, bind_ip="127.0.0.1", sensors=["L"]) as rx:

        def frames(sn: str) -> dict[str, Any]:
            return synthetic_tac3d_frame(sn, press_n=1.0)

        em = Tac3DEmulator(frames, targets={"L": ("127.0.0.1", port)}, init_frames=0)
        try:
            first = rx.wait_for_frame("L", timeout_s=2.0)
            em.set_fault("L", muted=True)
            time.sleep(0.2)
            sent = em.frames_sent("L")
            time.sleep(0.3)
            held = rx.get_frame("L")
            assert held is not None and rx.frame_age_s("L") > 0.25  # nothing new arrives while muted
            em.set_fault("L", muted=False, restart=True)
            f = rx.wait_for_frame("L", timeout_s=2.0, newer_than_index=held["index"])
            assert f["index"] < 3 and em.frames_sent("L") > sent  # numbering from 0 again
            assert abs(float(f["3D_Forces"][:, 2].sum())) < 0.05  # a new zero on the loaded pad
            em.set_fault("L", time_jump_s=100.0)
            g = rx.wait_for_frame("L", timeout_s=2.0, newer_than_index=f["index"])
            assert float(g["sendTimestamp"]) > float(first["sendTimestamp"]) + 90.0  # the jump, once
            h = rx.wait_for_frame("L", timeout_s=2.0, newer_than_index=g["index"])
            assert float(h["sendTimestamp"]) < float(first["sendTimestamp"]) + 10.0
        finally:
            em.close()


def test_the_robotiq_server_can_contradict_the_fingers() -> None:
    from twin.emulators.robotiq_server import KinematicGripperModel, RobotiqSocketServer

    server = RobotiqSocketServer(KinematicGripperModel(), port=0, activation_time_s=0.0)
    try:
        with socket.create_connection(("127.0.0.1", server.port), timeout=2.0) as s:
            s.sendall(b"SET ACT 1\nGET STA\n")
            time.sleep(0.1)
            server.set_object_flag(3)
            s.sendall(b"GET OBJ\n")
            time.sleep(0.1)
            assert b"OBJ 3" in s.recv(4096)
    finally:
        server.close()


def test_repair_puts_every_wire_right() -> None:
    """A sensor muted for good on a lossy link, a gripper stalled with a fault and a false OBJ: after
    repair, frames arrive again and the gripper answers with no fault and its own OBJ."""
    from twin.emulators.faults import repair
    from twin.emulators.hil import free_ports
    from twin.emulators.robotiq_server import KinematicGripperModel, RobotiqSocketServer
    from twin.emulators.tac3d_emulator import LinkImpairment, Tac3DEmulator, synthetic_tac3d_frame
    from twin.real.tac3d_receiver import Tac3DReceiver

    port = free_ports(1)[0]
    server = RobotiqSocketServer(KinematicGripperModel(), port=0, activation_time_s=0.0)
    with Tac3DReceiver(port=port, bind_ip="127.0.0.1", sensors=["L"]) as rx:
        em = Tac3DEmulator(lambda sn: synthetic_tac3d_frame(sn, press_n=1.0),
                           targets={"L": ("127.0.0.1", port)}, init_frames=0)  # fmt: skip
        try:
            rx.wait_for_frame("L", timeout_s=2.0)
            em.set_fault("L", muted=True, impairment=LinkImpairment(drop_probability=1.0))
            server.inject_fault(0x08)
            server.set_object_flag(1)  # "an object, the fingers opening": the fingers are at rest
            server.set_stalled(True)
            time.sleep(0.2)
            held = rx.get_frame("L")
            repair(SimpleNamespace(tac3d=em, sensors=["L"], robotiq=server))
            f = rx.wait_for_frame("L", timeout_s=2.0, newer_than_index=held["index"])
            assert f is not None
            with socket.create_connection(("127.0.0.1", server.port), timeout=2.0) as s:
                s.sendall(b"SET ACT 1\nGET FLT\nGET OBJ\n")
                time.sleep(0.2)
                reply = s.recv(4096)
            assert b"FLT 00" in reply or b"FLT 0\n" in reply, reply
            assert b"OBJ 3" in reply, reply  # the model's own again: at rest, no object
        finally:
            em.close()
            server.close()


# ---------------------------------------------------------------------------------- every kind, measured
KINDS = [*FAULTS, *PROCESS_FAULTS]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Any:
    from twin.emulators.campaign import run_case

    if not HAVE_UR_RTDE:
        pytest.skip("ur_rtde not installed")
    return run_case("none", "none", out=tmp_path_factory.mktemp("ref"))


@pytest.mark.skipif(not HAVE_UR_RTDE, reason="ur_rtde not installed")
@pytest.mark.parametrize("kind", KINDS)
def test_each_fault_kind_in_the_hold_keeps_the_rigs_promise(
    kind: str, reference: Any, tmp_path: Path
) -> None:
    from twin.emulators.campaign import run_case

    assert reference.held and not reference.error
    phase = "start" if kind == "fault_at_activation" else "hold"
    case = run_case(kind, phase, out=tmp_path)
    assert case.verdict(reference.held) == [], vars(case)
    assert case.held and not case.dropped
    assert case.opened_mm <= 0.5
    if case.needs_stop and kind != "sigint":
        assert case.stop_s is not None and case.stop_s <= 0.5
    assert case.unplanned_moves == 0
    # a killed loop leaves the prefix up to its recorder's last cut (one each second of wall time); it
    # is signalled a second into its hold, about two seconds into its run
    assert case.recording_ticks > (10 if kind == "sigkill" else 30)
    if kind in FAULTS:
        assert case.recording_complete and case.fault_recorded
        assert case.finished or kind in ("left_dead", "protective_stop", "program_stopped", "rtde_drop")
    elif kind == "sigkill":
        assert case.recording_complete is False  # a readable prefix
    elif kind == "sigint":
        assert case.recording_complete


@pytest.mark.skipif(not HAVE_UR_RTDE, reason="ur_rtde not installed")
def test_the_campaign_command_writes_its_table(tmp_path: Path) -> None:
    from twin.cli import main

    out = tmp_path / "faults"
    assert main(["faults", "--kinds", "gripper_fault_1", "--phases", "lift", "--out", str(out), "-q"]) == 0
    report = json.loads((out / "faults.json").read_text())
    assert report["reference"]["held"] is True and len(report["cases"]) == 1
    assert report["cases"][0]["broken"] == []
    md = (out / "faults.md").read_text()
    assert "| gripper_fault_1 | lift |" in md and "kept every promise" in md


@pytest.mark.skipif(not HAVE_UR_RTDE, reason="ur_rtde not installed")
def test_hil_takes_faults_on_the_command_line(tmp_path: Path) -> None:
    from twin.cli import main

    out = tmp_path / "s.json"
    assert main(["hil", "--scenario", "pick_shake", "--fault", "gripper_fault_1@lift+0.2", "--fault",
                 "left_silent_0.1@hold", "--summary", str(out), "-q"]) == 0  # fmt: skip
    s = json.loads(out.read_text())
    assert s["held"] and not s["dropped"]
    assert any("gripper fault 0x08" in x for x in s["hil"]["faults"])
    assert s["real"]["counters"]["interlock_gripper_fault"] == 1
    assert any(e.split(" ", 1)[1].startswith("backend:fault:gripper_fault_1@lift") for e in s["events"])


def test_an_injector_that_cannot_play_a_fault_reports_it() -> None:
    inj = FaultInjector(SimpleNamespace(tac3d=None, robotiq=None, sensors=()), [parse_fault("left_dead@0")])
    try:
        inj(SimpleNamespace(time_s=0.0, phase="hold"))
        deadline = time.monotonic() + 5.0
        while not inj.log and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        inj.close()
    assert "failed" in inj.log[0][2]
    assert not [t for t in threading.enumerate() if t.name == "fault-injector" and t.is_alive()]


@pytest.mark.skipif(not HAVE_UR_RTDE, reason="ur_rtde not installed")
def test_the_soak_repairs_the_wires_between_grasps(tmp_path: Path) -> None:
    """A soak of a sensor dead for good: the grasp after each one starts again (its activation needs both
    sensors), and the process ends with the threads and sockets it began with. (A grasp with a dead sensor
    takes about 50 s: each read waits out frame_timeout_s for it; the third begins inside the 75 s.)"""
    from twin.cli import main

    out = tmp_path / "soak"
    assert main(["faults", "--soak", "75", "--kinds", "left_dead", "--out", str(out), "-q"]) == 0
    report = json.loads((out / "soak.json").read_text())
    faults = [g["fault"] for g in report["grasps"]]
    assert report["error"] is None and len(faults) >= 3, faults
    assert faults[0] == "none" and all(f.startswith("left_dead@") for f in faults[1:])
    assert all(g["held"] for g in report["grasps"]) and report["dropped"] == 0
    assert report["end"]["threads"] == report["start"]["threads"]
    assert report["end"]["sockets"] == report["start"]["sockets"]
    assert "| 3 | left_dead@" in (out / "soak.md").read_text()
