"""The unmodified ur_rtde library (the ur-rtde wheel from PyPI) against the UR controller emulator, served
from the twin running in real time: the receive interface's stream, moveL / stopL through the control
script, protective stops, dropped connections and the dashboard server; then the real backend's reactions
to those faults; and the bytes of the session checked against the RTDE guide by a decoder written here.
Skipped where ur_rtde is not installed (CI installs it)."""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

rtde_control = pytest.importorskip("rtde_control")
rtde_receive = pytest.importorskip("rtde_receive")
dashboard_client = pytest.importorskip("dashboard_client")

from twin.emulators.hil import Emulators, start_emulators  # noqa: E402
from twin.emulators.ur_controller import pick_loopback_host  # noqa: E402


def _arm(ems: Emulators) -> Any:
    assert ems.arm_drive is not None
    return ems.arm_drive


def wait_for(pred: Callable[[], Any], timeout_s: float = 3.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if v := pred():
            return v
        time.sleep(0.005)
    return pred()


@pytest.fixture(scope="module")
def rig() -> Iterator[tuple[Emulators, str]]:
    host = pick_loopback_host()
    ems = start_emulators(
        "cup_watering", arm_wire="rtde", ur_host=host, ur_options={"unlock_delay_s": 0.3, "capture": True}
    )  # the Tac3D stream steps the twin in real time
    try:
        yield ems, host
    finally:
        ems.close()


@pytest.fixture(scope="module")
def ur(rig) -> Iterator[tuple[Any, Any, Any]]:
    _, host = rig
    receive = rtde_receive.RTDEReceiveInterface(host)
    control = rtde_control.RTDEControlInterface(host)
    dash = dashboard_client.DashboardClient(host)
    dash.connect()
    try:
        yield control, receive, dash
    finally:
        control.disconnect()
        receive.disconnect()
        dash.disconnect()


def _healthy(control: Any, receive: Any, dash: Any) -> None:
    """Back to a running script with normal safety, whatever a test left behind."""
    if receive.getSafetyMode() != 1:
        time.sleep(0.35)
        dash.unlockProtectiveStop()
        assert wait_for(lambda: receive.getSafetyMode() == 1)
    if not receive.isConnected():
        assert receive.reconnect()
    if not control.isProgramRunning():
        control.reuploadScript()
        assert wait_for(control.isProgramRunning)


def test_receive_interface_streams_the_twins_tcp_at_500_hz(rig, ur) -> None:
    ems, _ = rig
    _, receive, _ = ur
    t0, ts0 = time.monotonic(), receive.getTimestamp()
    seen = set()
    while time.monotonic() - t0 < 1.0:
        seen.add(receive.getTimestamp())
        time.sleep(0.0002)
    rate = (receive.getTimestamp() - ts0) / 0.002 / (time.monotonic() - t0)
    assert rate == pytest.approx(500.0, rel=0.02)  # the controller's clock: 2 ms a package
    assert len(seen) > 100  # a Python poller sees many of them (how many depends on the machine's load)
    pose = receive.getActualTCPPose()
    assert pose == pytest.approx(list(_arm(ems).snapshot().tcp_pose), abs=1e-9)
    assert receive.getRobotMode() == 7 and receive.getSafetyMode() == 1
    assert receive.getRuntimeState() == 2  # the control script is playing
    assert len(receive.getActualQ()) == 6


def test_movel_reaches_its_target_and_returns_when_done(rig, ur) -> None:
    ems, _ = rig
    control, receive, dash = ur
    _healthy(control, receive, dash)
    start = receive.getActualTCPPose()
    target = list(start)
    target[2] += 0.03
    t0 = time.monotonic()
    assert control.moveL(target, 0.1, 0.5) is True
    elapsed = time.monotonic() - t0
    # UR's trapezoid: 3 cm at 0.1 m/s and 0.5 m/s^2 takes 0.2 + 0.1 + 0.2 = 0.5 s, give or take the twin's
    # 33 ms frames (it moves a frame at a time)
    assert 0.5 - 0.034 <= elapsed <= 0.5 + 0.12
    snap = _arm(ems).snapshot()
    assert not snap.moving
    assert math.dist(snap.tcp_pose[:3], target[:3]) < 1e-4  # within 0.1 mm
    assert control.moveL(start, 0.25, 1.2) is True


def test_stopl_stops_an_asynchronous_move_short_of_its_target(rig, ur) -> None:
    ems, _ = rig
    control, receive, dash = ur
    _healthy(control, receive, dash)
    start = receive.getActualTCPPose()
    target = list(start)
    target[2] += 0.10
    assert control.moveL(target, 0.05, 0.5, True) is True
    assert wait_for(lambda: control.getAsyncOperationProgress() >= 0, 1.0)  # the script's move thread runs
    time.sleep(0.3)
    control.stopL(2.0)
    snap = _arm(ems).snapshot()
    assert not snap.moving and max(map(abs, snap.tcp_speed)) == 0.0
    assert 0.005 < snap.tcp_pose[2] - start[2] < 0.05  # it moved, and stopped well before the target
    assert wait_for(lambda: control.getAsyncOperationProgress() < 0, 1.0)
    assert control.moveL(start, 0.25, 1.2) is True


def test_a_protective_stop_is_reported_and_holds_until_unlocked(ur) -> None:
    control, receive, dash = ur
    _healthy(control, receive, dash)
    control.triggerProtectiveStop()
    assert wait_for(lambda: receive.getSafetyMode() == 3, 1.0)
    assert receive.isProtectiveStopped() and not control.isProgramRunning()
    assert dash.safetystatus() == "Safetystatus: PROTECTIVE_STOP"
    pose = receive.getActualTCPPose()
    assert control.moveL([pose[0], pose[1], pose[2] + 0.01, *pose[3:]], 0.1, 0.5) is False
    with pytest.raises(Exception, match="Cannot unlock protective stop until 5s"):
        dash.unlockProtectiveStop()  # too soon after the stop, as on the controller
    time.sleep(0.35)
    dash.unlockProtectiveStop()
    assert wait_for(lambda: receive.getSafetyMode() == 1, 1.0) and not receive.isProtectiveStopped()
    control.reuploadScript()
    assert wait_for(control.isProgramRunning)
    assert control.moveL(pose, 0.1, 0.5) is True


def test_ur_rtde_does_not_survive_a_dropped_connection_in_its_own_process() -> None:
    """Why the rig runs ur_rtde in a driver process (twin/real/ur_rtde_driver.py): after a dropped RTDE
    connection its control interface reconnects over and over, and its process dies."""

    host = pick_loopback_host()  # a controller of its own: the module's holds the control registers
    with start_emulators("pick_cup", arm_wire="rtde", ur_host=host) as ems:
        _crash_after_a_drop(ems, host)


def _crash_after_a_drop(ems: Emulators, host: str) -> None:
    import subprocess
    import sys

    assert ems.ur is not None
    started = ems.ur.call("health")["programs_started"]
    code = (
        "import time, rtde_control, rtde_receive\n"
        f"r = rtde_receive.RTDEReceiveInterface({host!r}); c = rtde_control.RTDEControlInterface({host!r})\n"
        "print('connected', flush=True)\n"
        "time.sleep(20)\n"
    )
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert child.stdout is not None and child.stdout.readline() == b"connected\n"
        assert wait_for(lambda: ems.ur.call("health")["programs_started"] > started, 5.0)
        started = ems.ur.call("health")["programs_started"]
        ems.fault("drop_rtde")
        # it reconnects and uploads its script again (and again), and the process dies
        assert wait_for(lambda: child.poll() is not None, 15.0)
        assert child.returncode != 0
        assert ems.ur.call("health")["programs_started"] > started
    finally:
        child.kill()
        child.wait()


def test_the_dashboard_stops_and_plays_the_program(rig, ur) -> None:
    control, receive, dash = ur
    _healthy(control, receive, dash)
    dash.stop()
    assert wait_for(lambda: not control.isProgramRunning(), 1.0)
    assert dash.programState().startswith("STOPPED")
    pose = receive.getActualTCPPose()
    assert control.moveL(pose, 0.1, 0.5) is False
    dash.play()
    assert wait_for(control.isProgramRunning, 1.0)
    assert dash.running() and control.moveL(pose, 0.1, 0.5) is True


# -- the session's bytes against the RTDE guide -----------------------------------------------------------

#: bytes per value of each RTDE type (UR's RTDE guide)
SIZES = {"BOOL": 1, "UINT8": 1, "UINT32": 4, "UINT64": 8, "INT32": 4, "DOUBLE": 8, "VECTOR3D": 24,
         "VECTOR6D": 48, "VECTOR6INT32": 24, "VECTOR6UINT32": 24}  # fmt: skip
TYPE_CODES = {ord(c) for c in "VvMUOISP"}


def _messages(chunks: list[bytes]) -> list[tuple[str, bytes]]:
    """Split a byte stream into (type, payload): uint16 big-endian size including the 3-byte header."""
    data = b"".join(chunks)
    out, i = [], 0
    while i + 3 <= len(data):
        size, kind = struct.unpack_from(">HB", data, i)
        assert size >= 3 and kind in TYPE_CODES, (size, kind)
        if i + size > len(data):
            break  # the capture ended inside a message
        out.append((chr(kind), data[i + 3 : i + size]))
        i += size
    return out


def test_the_sessions_packets_follow_the_rtde_guide(rig, ur) -> None:
    ems, _ = rig
    assert ems.ur is not None
    sessions = ems.ur.call("captured")
    assert len(sessions) >= 2
    checked_packages = 0
    for log in sessions:
        sent = _messages([d for direction, d in log if direction == "in"])
        got = _messages([d for direction, d in log if direction == "out"])
        kinds = [k for k, _ in sent]
        assert kinds[:2] == ["V", "v"]  # request protocol version, then the URControl version
        assert sent[0][1] == struct.pack(">H", 2)
        assert got[0] == ("V", b"\x01")
        assert got[1][0] == "v" and struct.unpack(">IIII", got[1][1])[0] == 5  # an e-Series
        replies = iter(p for k, p in got if k == "O")
        outputs: dict[int, list[str]] = {}
        for k, p in sent:
            if k == "O":
                (freq,) = struct.unpack(">d", p[:8])
                names = [n for n in p[8:].decode().split(",") if n]
                reply = next(replies)
                types = reply[1:].decode().split(",")
                assert len(types) == len(names) and reply[0] >= 1 and 0 < freq <= 500
                outputs[reply[0]] = types
                typed = dict(zip(names, types, strict=True))
                for name, kind in (("timestamp", "DOUBLE"), ("actual_TCP_pose", "VECTOR6D"),
                                   ("runtime_state", "UINT32"), ("robot_mode", "INT32"),
                                   ("joint_mode", "VECTOR6INT32"), ("actual_digital_input_bits", "UINT64"),
                                   ("safety_status_bits", "UINT32"), ("output_int_register_0", "INT32")):
                    assert typed.get(name, kind) == kind
        for k, p in got:
            if k == "U":
                types = outputs[p[0]]
                assert len(p) == 1 + sum(SIZES[t] for t in types)
                checked_packages += 1
        in_recipes = [p for k, p in got if k == "I"]
        for p in in_recipes:  # ur_rtde's control interface: 23 input recipes, numbered from 1
            assert p[0] >= 1 and "NOT_FOUND" not in p[1:].decode() and "IN_USE" not in p[1:].decode()
        if in_recipes:
            assert [p[0] for p in in_recipes] == list(range(1, len(in_recipes) + 1))
    assert checked_packages > 100


# -- the real backend's reactions, through ur_rtde ---------------------------------------------------------


@pytest.fixture
def hil() -> Iterator[tuple[Emulators, Any]]:
    """A controller of its own (the module's holds the control registers) and the hil backend on it, its
    ur_rtde in a driver process."""
    from twin.real.backend import HilRealBackend

    ems = start_emulators("pick_cup", arm_wire="rtde", ur_host=pick_loopback_host())
    b = HilRealBackend(emulators=ems)
    try:
        b.configure(ems.rig_config())
        b.activate()
        yield ems, b
    finally:
        b.close()
        ems.close()


def _tick(b: Any, n: int = 3) -> Any:
    for _ in range(n):
        obs = b.read()
    return obs


def test_the_backend_latches_a_protective_stop_and_refuses_motion(hil) -> None:
    from twin.backend import ArmMotion, Command

    ems, backend = hil
    obs = _tick(backend)
    ems.fault("protective_stop")
    assert wait_for(lambda: (_tick(backend, 1), backend.health()["arm_halted"])[1], 2.0)
    h = backend.health()
    assert "safety mode 3" in h["arm_halted"] and h["arm_safety_mode"] == 3
    backend.write(Command(arm=ArmMotion("moveL", obs.arm.tcp_pose, speed=0.1, acceleration=0.5)))
    assert backend.health()["counters"]["arm_refused"] == 1


def test_the_backend_reconnects_after_a_dropped_rtde_connection(hil) -> None:
    ems, backend = hil
    _tick(backend)
    ems.fault("drop_rtde")
    # a new pair of interfaces (a driver process of its own, which uploads the script again), with
    # backoff: a few seconds on a loaded machine
    assert wait_for(lambda: (_tick(backend, 1), backend.health()["counters"]["arm_reconnects"])[1] >= 1, 15.0)
    stamp = _tick(backend).arm.timestamp_s
    time.sleep(0.1)
    assert _tick(backend).arm.timestamp_s > stamp  # fresh data from the controller again
    assert backend.health()["arm_connected"]


def test_the_backend_halts_when_the_program_is_stopped_and_reuploads_it_on_activate(hil) -> None:
    ems, backend = hil
    _tick(backend)
    ems.fault("stop_program")
    assert wait_for(lambda: (_tick(backend, 1), backend.health()["arm_halted"])[1], 2.0)
    assert "control script is not running" in backend.health()["arm_halted"]
    backend.deactivate()
    backend.activate()  # uploads the script again before anything moves
    _tick(backend)
    assert backend.health()["arm_halted"] is None
