"""The UR controller emulator against clients written here from UR's RTDE guide and dashboard protocol
(raw sockets, their own encoder), and the control-script interpreter against the register protocol of
ur_rtde's script. In one process, with a kinematic arm; ur_rtde itself is the client in
tests/test_ur_rtde_wire.py."""

from __future__ import annotations

import math
import re
import socket
import struct
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from twin.emulators import ur_script
from twin.emulators.tcp_service import TcpService
from twin.emulators.ur_controller import ArmSnapshot, URControllerEmulator
from twin.emulators.ur_script import ControlScript, Registers, ScriptError
from twin.rig_geometry import pose_transform, tcp_transform
from twin.sim.kinematics import TcpTrajectory


class KinematicArm:
    """The twin's arm trajectory without the twin: stepped by ``advance`` (tests) or by wall time. A
    contact is a plane at ``floor_z`` under the TCP (the clearance is the TCP's height above it)."""

    def __init__(self, floor_z: float = -1.0) -> None:
        self.tcp = TcpTrajectory((0.45, 0.0, 0.05, math.pi, 0.0, 0.0))
        self.commands: list[tuple[str, tuple]] = []
        self.floor_z = floor_z
        self.watching = False

    def advance(self, seconds: float, dt: float = 0.002) -> None:
        for _ in range(round(seconds / dt)):
            self.tcp.update(dt)

    def snapshot(self) -> ArmSnapshot:
        q = tuple(map(float, self.tcp.joints()))
        gap = self.tcp.pose()[2] - self.floor_z if self.watching else math.inf
        return ArmSnapshot(
            self.tcp.pose(), self.tcp.twist(), q, tuple(map(float, self.tcp.qd)), self.moving(), gap
        )

    def pose(self) -> tuple[float, ...]:
        return self.tcp.pose()

    def joints(self) -> tuple[float, ...]:
        return tuple(map(float, self.tcp.joints()))

    def clearance_m(self) -> float:
        return self.snapshot().clearance_m

    def watch_contact(self, on: bool) -> None:
        self.commands.append(("watch_contact", (on,)))
        self.watching = on

    def move_j(self, q, speed, acceleration) -> None:
        self.commands.append(("move_j", (tuple(q), speed, acceleration)))
        self.tcp.move_j(tuple(q), speed, acceleration)

    def speed_j(self, qd, acceleration) -> None:
        self.commands.append(("speed_j", (tuple(qd), acceleration)))
        self.tcp.speed_j(tuple(qd), acceleration)

    def servo_j(self, q, gain) -> None:
        self.commands.append(("servo_j", (tuple(q), gain)))
        self.tcp.servo_j(tuple(q), gain)

    def stop_j(self, deceleration) -> None:
        self.commands.append(("stop_j", (deceleration,)))
        self.tcp.stop_j(deceleration)

    def moving(self) -> bool:
        return self.tcp.mode != "idle"

    def move_l(self, pose, speed, acceleration) -> None:
        self.commands.append(("move_l", (tuple(pose), speed, acceleration)))
        self.tcp.move_l(tuple(pose), speed, acceleration)

    def speed_l(self, xd, acceleration) -> None:
        self.commands.append(("speed_l", (tuple(xd), acceleration)))
        self.tcp.speed_l(tuple(xd), acceleration, 0.0)

    def servo_l(self, pose, speed, acceleration, lookahead_s) -> None:
        self.commands.append(("servo_l", (tuple(pose), speed, acceleration, lookahead_s)))
        self.tcp.servo_l(tuple(pose), speed, acceleration, lookahead_s)

    def stop(self, deceleration) -> None:
        self.commands.append(("stop", (deceleration,)))
        self.tcp.stop(deceleration)


# -- the control script's register protocol ---------------------------------------------------------------


def _command(regs: Registers, cmd: int, floats: list[float] = (), ints: list[int] = ()) -> None:
    regs.input_int[0] = cmd
    for i, v in enumerate(floats):
        regs.input_double[i] = v
    for i, v in enumerate(ints, start=1):
        regs.input_int[i] = v


def test_sync_movel_blocks_the_loop_until_the_arm_is_at_rest_then_signals_done() -> None:
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm)
    assert regs.output_int[0] == 1  # ready
    _command(regs, 3, [0.45, 0.0, 0.10, math.pi, 0.0, 0.0, 0.25, 1.2], [0])
    script.cycle()
    assert script.blocked == "movel" and regs.output_int[0] == 1  # not done while the arm moves
    cycles = 0
    while regs.output_int[0] != 2:
        arm.advance(0.002)
        script.cycle()
        cycles += 1
    # UR's trapezoid for 5 cm at 0.25 m/s, 1.2 m/s^2: 2 * sqrt(0.05 / 1.2) = 0.408 s
    assert cycles * 0.002 == pytest.approx(2 * math.sqrt(0.05 / 1.2), abs=0.01)
    assert arm.tcp.pose()[2] == pytest.approx(0.10, abs=1e-9)
    _command(regs, 0)
    script.cycle()
    assert regs.output_int[0] == 1 and not script.executing_cmd


def test_async_movel_reports_progress_in_the_scripts_bit_layout() -> None:
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm)
    op0 = (regs.output_int[2] >> 24) & 0x7F
    _command(regs, 3, [0.45, 0.0, 0.06, math.pi, 0.0, 0.0, 0.1, 1.0], [1])
    script.cycle()
    assert regs.output_int[0] == 2  # done at once: the move runs in the script's move thread
    reg = regs.output_int[2]
    assert reg & 0x8000 and (reg >> 24) & 0x7F == op0 + 1  # running, a new operation id
    arm.advance(1.0)
    script.cycle()
    assert not regs.output_int[2] & 0x8000  # finished


def test_speedl_runs_until_speed_stop_which_blocks_until_rest() -> None:
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm)
    _command(regs, 10, [0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.5, 0.1])  # time 0.1 s: the thread re-issues it
    script.cycle()
    assert regs.output_int[0] == 1  # realtime: ready at once
    arm.advance(1.0)
    assert arm.tcp.twist()[2] == pytest.approx(0.05)  # still moving after `time`, as on the robot
    _command(regs, 15, [2.0])
    script.cycle()
    assert script.blocked == "stopl"
    arm.advance(0.1)
    script.cycle()
    assert regs.output_int[0] == 2 and not arm.moving()


@pytest.mark.parametrize(
    ("floats", "why"),
    [
        ([0.45, 0.0, math.nan, math.pi, 0, 0, 0.25, 1.2], "non-finite"),
        ([2.0, 0, 0.1, math.pi, 0, 0, 0.25, 1.2], "reach"),
    ],
)
def test_a_bad_target_is_a_runtime_error_that_ends_the_script(floats: list[float], why: str) -> None:
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm)
    _command(regs, 3, floats, [0])
    with pytest.raises(ScriptError, match=why):
        script.cycle()
    assert not script.keep_running and not arm.commands


@pytest.mark.parametrize(("cmd", "name"), [(52, "FREEDRIVE_MODE"), (6, "FORCE_MODE"), (66, "DIRECT_TORQUE")])
def test_commands_the_twin_cannot_honour_stop_the_program_and_never_answer_done(cmd: int, name: str) -> None:
    regs, arm = Registers(), KinematicArm()
    texts: list[str] = []
    script = ControlScript(regs, arm, on_text=texts.append)
    _command(regs, cmd)
    with pytest.raises(ScriptError, match=f"{name} is not emulated"):
        script.cycle()
    assert regs.output_int[0] == 1 and script.not_emulated == {name: 1} and not script.keep_running
    assert texts == [f"command {name} is not emulated"] and not arm.commands


def test_an_unknown_command_id_is_answered_done_and_logged_once_per_second_with_its_count(caplog) -> None:
    regs, arm = Registers(), KinematicArm()
    now = [0.0]
    script = ControlScript(regs, arm, clock=lambda: now[0])
    with caplog.at_level("ERROR", logger="twin.emulators.ur_script"):
        for k in range(1000):  # 2 s of a 500 Hz client sending an id the script has no branch for
            now[0] = k * 0.002
            _command(regs, 5)
            script.cycle()
            assert regs.output_int[0] == 2
            _command(regs, 0)
            script.cycle()
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2 and "(5)" in lines[0] and "500 times since the last report" in lines[1]


def _run_until_done(script: ControlScript, regs: Registers, arm: KinematicArm, limit_s: float = 20) -> float:
    """Cycle the script (and the arm, 2 ms a cycle) until it signals done; the time it took."""
    cycles = 0
    while regs.output_int[0] != 2:
        arm.advance(0.002)
        script.cycle()
        cycles += 1
        assert cycles * 0.002 < limit_s, "never done"
    _command(regs, 0)
    script.cycle()
    return cycles * 0.002


def test_sync_movej_moves_every_joint_on_one_profile_to_the_target() -> None:
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm)
    q0 = np.array(arm.joints())
    target = q0 + np.array([0.4, -0.2, 0.1, 0.0, 0.3, -0.5])
    _command(regs, 1, [*target, 1.05, 1.4], [0])
    script.cycle()
    assert script.blocked == "movej"
    half: list[np.ndarray] = []
    cycles = 0
    while regs.output_int[0] != 2:
        arm.advance(0.002)
        script.cycle()
        cycles += 1
        if cycles == 200:
            half.append(np.array(arm.joints()))
    # the leading joint (0.5 rad) on UR's trapezoid at 1.05 rad/s, 1.4 rad/s^2: 2 sqrt(0.5 / 1.4) = 1.195 s
    assert cycles * 0.002 == pytest.approx(2 * math.sqrt(0.5 / 1.4), abs=0.01)
    np.testing.assert_allclose(arm.joints(), target, atol=1e-12)
    fraction = (half[0] - q0)[target != q0] / (target - q0)[target != q0]
    assert np.ptp(fraction) < 1e-12  # every joint the same share of its way at the same time
    # the TCP the arm reports is the forward kinematics of its joints
    np.testing.assert_allclose(pose_transform(arm.pose()), tcp_transform(target), atol=1e-9)


def test_movej_ik_reaches_the_pose_on_the_solution_nearest_the_present_joints() -> None:
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm)
    q0 = np.array(arm.joints())
    pose = list(arm.pose())
    pose[0] += 0.05
    pose[2] += 0.1
    _command(regs, 2, [*pose, 1.0, 2.0], [0])
    script.cycle()
    _run_until_done(script, regs, arm)
    assert np.allclose(arm.pose()[:3], pose[:3], atol=1e-9)
    assert np.max(np.abs(np.array(arm.joints()) - q0)) < 0.6  # a neighbouring solution, not a flip


@pytest.mark.parametrize(
    ("cmd", "floats", "why"),
    [
        (1, [0.0, 0.0, 4.0, 0.0, 0.0, 0.0, 1.0, 1.0], "joint limits"),  # the elbow's limit is pi
        (2, [0.0, 0.0, 0.05, math.pi, 0.0, 0.0, 1.0, 1.0], "inverse kinematics"),  # inside the base
        (11, [0.0, -1.57, 1.57, -1.57, -1.57, 0.0, 0.5, 0.5, 0.002, 0.5, 300.0], "lookahead"),
    ],
)
def test_a_joint_command_the_controller_cannot_take_is_a_runtime_error(cmd, floats, why) -> None:
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm)
    _command(regs, cmd, floats, [0])
    with pytest.raises(ScriptError, match=why):
        script.cycle()
    assert not [c for c in arm.commands if c[0] != "watch_contact"]


def test_servoj_tracks_a_500_hz_stream_with_the_lookahead_as_its_delay() -> None:
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm)
    q = np.array(arm.joints())
    errors = []
    for k in range(1000):  # 2 s: joints 0 and 1 at 0.5 rad/s, as ur_rtde's servoj_example.py
        _command(regs, 11, [*q, 0.5, 0.5, 0.002, 0.1, 300.0])
        script.cycle()
        assert regs.output_int[0] == 1  # realtime: ready at once
        arm.advance(0.002)
        if k > 500:
            errors.append(q[:2] - np.array(arm.joints())[:2])
        q = q + np.array([0.001, 0.001, 0, 0, 0, 0])
    # the mean of the last 0.1 s of targets lags 0.05 s, 0.025 rad at 0.5 rad/s, plus the servo's own lag
    lag = np.mean(errors, axis=0)
    assert lag == pytest.approx([0.025 + 0.5 / 300] * 2, abs=2e-3)
    _command(regs, 16, [10.0])  # servoStop: a stopL
    script.cycle()
    _run_until_done(script, regs, arm)
    assert not arm.moving()


def test_speedj_then_speed_stop_stops_in_joint_space() -> None:
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm)
    q0 = np.array(arm.joints())
    _command(regs, 9, [0.2, 0.0, 0.0, 0.0, 0.0, -0.1, 1.0, 0.0])
    script.cycle()
    arm.advance(1.0)
    np.testing.assert_allclose(arm.tcp.qd, [0.2, 0, 0, 0, 0, -0.1], atol=1e-12)
    _command(regs, 15, [2.0])
    script.cycle()
    assert script.blocked == "stopj"
    _run_until_done(script, regs, arm)
    moved = np.array(arm.joints()) - q0
    # the leading joint: 0.2 s to 0.2 rad/s at 1 rad/s^2 (0.02 rad), 0.8 s at speed (0.16 rad), then
    # 0.1 s to stop at 2 rad/s^2 (0.01 rad); the other joint on the same profile at half the speed
    assert moved[0] == pytest.approx(0.19, abs=1e-3) and moved[5] == pytest.approx(-0.095, abs=1e-3)
    assert np.all(moved[1:5] == 0.0)


_PATH = """def rtde_control():
    def exec_move_path():
        textmsg("exec_move_path")
        # inject move path
\tsignal_async_progress(0)
\tmovel(p[0.45,0,0.15,3.14159,0,0],a=1.2,v=0.25,r=0.02)
\tsignal_async_progress(1)
\tmovej([0.4,-3.6,1.7,0.4,-1.5708,1.9],a=1.4,v=1.05,r=0)
    end
end
"""


def test_move_path_is_read_from_the_uploaded_script_and_run_with_progress() -> None:
    path = ur_script.parse_move_path(_PATH)
    assert [e.move for e in path] == ["movel", "movej"] and path[0].blend == 0.02 and path[1].joints
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm, path=path)
    _command(regs, 45, [], [1])  # asynchronously
    script.cycle()
    assert regs.output_int[0] == 2  # done at once: the path runs in the move thread
    seen = []
    for _ in range(5000):
        arm.advance(0.002)
        script.cycle()
        reg = regs.output_int[2]
        state = (bool(reg & 0x8000), reg & 0x7FFF)
        if not seen or seen[-1] != state:
            seen.append(state)
        if not reg & 0x8000:
            break
    assert seen == [(True, 0), (True, 1), (False, 0)]  # running through entry 0, entry 1, then finished
    np.testing.assert_allclose(arm.joints(), [0.4, -3.6, 1.7, 0.4, -1.5708, 1.9], atol=1e-12)


@pytest.mark.parametrize(
    "bad",
    ["\tmovel(p[1,2,3],a=1,v=1,r=0)", "\tmovel(p[0,0,0,0,0,nan],a=1,v=1,r=0)", '\tpopup("hi")'],
)
def test_a_path_that_is_not_ur_rtdes_path_code_is_refused(bad: str) -> None:
    with pytest.raises(ScriptError, match="exec_move_path"):
        ur_script.parse_move_path(f"# inject move path\n{bad}\n end\n")


def test_move_until_contact_stops_and_returns_to_the_pose_of_first_contact() -> None:
    regs, arm = Registers(), KinematicArm(floor_z=0.0123)
    script = ControlScript(regs, arm)
    start = arm.pose()
    _command(regs, 51, [0.0, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5])
    script.cycle()
    took = _run_until_done(script, regs, arm)
    assert arm.pose()[2] == pytest.approx(0.0123, abs=1e-5)  # the clearance's zero, between two cycles
    assert np.allclose(arm.pose()[:2], start[:2]) and took > (start[2] - 0.0123) / 0.1
    assert [c[0] for c in arm.commands] == ["watch_contact", "speed_l", "watch_contact", "stop", "move_l"]


def test_kinematics_queries_answer_from_the_ur5e_model() -> None:
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm)
    q = list(arm.joints())
    _command(regs, 44, [*q, 0.0, 0.0, 0.15, 0.0, 0.0, 0.0])  # get_forward_kin(q, tcp = the pads' centre)
    script.cycle()
    assert np.allclose(regs.output_double[:6], arm.pose(), atol=1e-9)
    _command(regs, 0)
    script.cycle()
    _command(regs, 46, list(arm.pose()))  # get_inverse_kin: the present joints
    script.cycle()
    assert np.allclose(regs.output_double[:6], q, atol=1e-9)
    _command(regs, 0)
    script.cycle()
    _command(regs, 60, [2.0, 0.0, 0.1, math.pi, 0.0, 0.0])  # out of reach: no solution
    script.cycle()
    assert regs.output_int[1] == 0


def test_upper_range_registers_shift_every_read_and_write() -> None:
    regs, arm = Registers(), KinematicArm()
    script = ControlScript(regs, arm, offsets=(24, 24))
    assert regs.output_int[24] == 1 and regs.output_int[0] == 0
    regs.input_int[24] = 26  # GET_STEPTIME
    script.cycle()
    assert regs.output_double[24] == pytest.approx(0.002)


def _wheel_script() -> str | None:
    """The text of ur_rtde's control script as the installed library carries it (compiled into librtde as
    string literals, in pieces, not in order: enough to search), or None without ur_rtde."""
    import importlib.util

    spec = importlib.util.find_spec("rtde_control")
    if spec is None or spec.origin is None:
        return None
    for lib in sorted(Path(spec.origin).parent.glob("librtde.so*")):
        data = lib.read_bytes()
        at = [
            data.find(m) for m in (b"# HEADER_BEGIN", b"# NODE_CONTROL_LOOP_ENDS", b"def process_cmd(cmd):")
        ]
        if min(at) >= 0:
            lo, hi = max(0, min(at) - 65536), max(at) + 4096
            return data[lo:hi].replace(b"\0", b"\n").decode("ascii", "replace")
    return None


def test_the_interpreters_command_table_is_the_one_of_ur_rtdes_script() -> None:
    script = _wheel_script()
    if script is None:
        pytest.skip("ur_rtde is not installed")
    branches = {int(n) for n in re.findall(r"(?:el)?if cmd == (\d+):", script)}
    assert ur_script.EMULATED_COMMANDS - {0} <= branches
    loop = re.search(r"if (cmd == 24 or .*):", script)
    assert loop is not None
    assert {int(n) for n in re.findall(r"cmd == (\d+)", loop.group(1))} == ur_script.REALTIME_COMMANDS
    # the handshake: ready is 1 and done is 2 in output_int_register_0 (what the arguments of each command
    # mean is checked through ur_rtde itself, tests/test_ur_rtde_wire.py)
    assert "write_output_integer_reg(0, 1)" in script and "write_output_integer_reg(0, 2)" in script


# -- RTDE on the wire, with a client written from the guide --------------------------------------------


class RawRtde:
    """A minimal RTDE v2 client: big-endian header (uint16 size incl. header, uint8 type), payloads."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.create_connection((host, port), timeout=2.0)
        self.buf = b""

    def send(self, kind: str, payload: bytes = b"") -> None:
        self.sock.sendall(struct.pack(">HB", 3 + len(payload), ord(kind)) + payload)

    def recv(self) -> tuple[str, bytes]:
        while len(self.buf) < 3 or len(self.buf) < struct.unpack(">H", self.buf[:2])[0]:
            data = self.sock.recv(65536)
            if not data:
                raise ConnectionError("closed")
            self.buf += data
        size, kind = struct.unpack(">HB", self.buf[:3])
        payload, self.buf = self.buf[3:size], self.buf[size:]
        return chr(kind), payload

    def recv_kind(self, kind: str) -> bytes:
        for _ in range(1000):
            k, p = self.recv()
            if k == kind:
                return p
        raise AssertionError(f"no {kind!r} message")

    def handshake(self) -> None:
        self.send("V", struct.pack(">H", 2))
        assert self.recv_kind("V") == b"\x01"

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def controller() -> Iterator[tuple[URControllerEmulator, KinematicArm]]:
    arm = KinematicArm()
    ur = URControllerEmulator(
        arm, host="127.0.0.1", rtde_port=0, dashboard_port=0, script_ports=(0,), unlock_delay_s=0.2
    )
    try:
        yield ur, arm
    finally:
        ur.close()


def test_rtde_handshake_version_and_recipes(controller) -> None:
    ur, _ = controller
    c = RawRtde("127.0.0.1", ur.ports["rtde"])
    try:
        c.send("V", struct.pack(">H", 1))
        assert c.recv_kind("V") == b"\x00"  # only version 2
        c.handshake()
        c.send("v")
        assert struct.unpack(">IIII", c.recv_kind("v"))[:2] == (5, 15)
        c.send("O", struct.pack(">d", 125.0) + b"timestamp,no_such_variable")
        reply = c.recv_kind("O")
        assert reply[0] == 0 and reply[1:] == b"DOUBLE,NOT_FOUND"
        c.send("O", struct.pack(">d", 125.0) + b"timestamp,actual_TCP_pose,runtime_state,safety_status_bits")
        reply = c.recv_kind("O")
        assert reply[0] == 1 and reply[1:] == b"DOUBLE,VECTOR6D,UINT32,UINT32"
        c.send("S")
        assert c.recv_kind("S") == b"\x01"
        stamps = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.4:
            p = c.recv_kind("U")
            assert p[0] == 1 and len(p) == 1 + 8 + 48 + 4 + 4
            stamps.append(struct.unpack(">d", p[1:9])[0])
            pose = struct.unpack(">6d", p[9:57])
        assert pose[:3] == pytest.approx((0.45, 0.0, 0.05))
        # 125 Hz: every fourth 2 ms cycle. A loaded host may run a cycle late and skip the ones it missed,
        # as the controller's clock is the cycle count: the steps are whole multiples of 8 ms
        cycles = np.diff(stamps) / 0.008
        assert np.allclose(cycles, np.round(cycles)) and np.all(np.round(cycles) >= 1)
        assert np.mean(np.round(cycles) == 1) > 0.8
        assert 25 <= len(stamps) <= 60
        c.send("P")
        assert c.recv_kind("P") == b"\x01"
    finally:
        c.close()


def test_an_input_another_client_writes_is_in_use_until_it_leaves(controller) -> None:
    ur, _ = controller
    a, b = RawRtde("127.0.0.1", ur.ports["rtde"]), RawRtde("127.0.0.1", ur.ports["rtde"])
    try:
        a.handshake()
        b.handshake()
        a.send("I", b"input_int_register_0,input_double_register_0")
        assert a.recv_kind("I") == b"\x01INT32,DOUBLE"
        b.send("I", b"input_int_register_0")
        assert b.recv_kind("I") == b"\x00IN_USE"
        b.send("I", b"input_double_register_5,speed_slider_fraction,nope")
        assert b.recv_kind("I") == b"\x00DOUBLE,DOUBLE,NOT_FOUND"
        a.send("S")
        a.recv_kind("S")
        a.send("U", struct.pack(">Bid", 1, 7, 2.5))
        deadline = time.monotonic() + 1.0
        while ur.regs.input_int[0] != 7 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert ur.regs.input_int[0] == 7 and ur.regs.input_double[0] == 2.5
        a.close()
        time.sleep(0.2)
        b.send("I", b"input_int_register_0")
        assert b.recv_kind("I") == b"\x01INT32"
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize(
    ("raw", "why"),
    [
        (struct.pack(">HB", 2, ord("V")), "size"),
        (struct.pack(">HB", 3, ord("X")), "unknown message type"),
        (
            struct.pack(">HB", 3 + 2, ord("V")) + b"\x00\x02" + struct.pack(">HB", 4, ord("U")) + b"\x09",
            "input recipe 9",
        ),
        (
            struct.pack(">HBH", 5, ord("V"), 2) + struct.pack(">HB", 3 + 5, ord("I")) + b"a,\xffb,",
            "not ASCII",
        ),
    ],
)
def test_a_broken_rtde_message_gets_an_exception_text_and_the_connection_closes(controller, raw, why) -> None:
    ur, _ = controller
    c = RawRtde("127.0.0.1", ur.ports["rtde"])
    try:
        c.sock.sendall(raw)
        text = c.recv_kind("M")
        n = text[0]
        assert why in text[1 : 1 + n].decode() and text[-1] == 0  # level EXCEPTION
        with pytest.raises((ConnectionError, OSError)):
            for _ in range(100):
                c.recv()
    finally:
        c.close()
    assert ur.counters["rtde_protocol_errors"] == 1
    ok = RawRtde("127.0.0.1", ur.ports["rtde"])  # the controller serves the next client
    ok.handshake()
    ok.close()


def test_a_client_that_does_not_read_is_cut_off_without_stalling_the_cycle(controller) -> None:
    ur, _ = controller
    c = RawRtde("127.0.0.1", ur.ports["rtde"])
    c.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    c.handshake()
    names = ",".join(f"output_double_register_{i}" for i in range(48))
    c.send("O", struct.pack(">d", 500.0) + names.encode())
    c.recv_kind("O")
    c.send("S")
    deadline = time.monotonic() + 10.0
    while ur.counters["slow_clients"] == 0 and time.monotonic() < deadline:
        time.sleep(0.05)  # never read: 389-byte packages at 500 Hz fill the buffers in about 2 s
    c.close()
    assert ur.counters["slow_clients"] == 1 and ur.counters["packages_dropped"] >= 1
    assert ur.lateness()["p99_ms"] < 5.0


# -- the dashboard server and the script ports -------------------------------------------------------------


def _dashboard(port: int) -> tuple[socket.socket, object]:
    s = socket.create_connection(("127.0.0.1", port), timeout=2.0)
    f = s.makefile("rwb")
    assert f.readline() == b"Connected: Universal Robots Dashboard Server\n"
    return s, f


def _ask(f, line: str) -> str:
    f.write(line.encode() + b"\n")
    f.flush()
    return f.readline().decode().rstrip("\n")


def test_dashboard_replies_as_polyscope_5(controller) -> None:
    ur, _ = controller
    s, f = _dashboard(ur.ports["dashboard"])
    try:
        assert _ask(f, "robotmode") == "Robotmode: RUNNING"
        assert _ask(f, "safetystatus") == "Safetystatus: NORMAL"
        assert _ask(f, "programState") == "STOPPED <unnamed>"
        assert _ask(f, "is in remote control") == "true"
        assert re.match(r"URSoftware 5\.15\.\d+\.\d+", _ask(f, "PolyscopeVersion"))
        assert _ask(f, "get serial number").isdigit()
        assert _ask(f, "play") == "Failed to execute: play"  # nothing loaded
        assert _ask(f, "stop") == "Stopped"
        assert _ask(f, "no such command") == "could not understand: 'no such command'"
        assert _ask(f, "x" * 5000).startswith("could not understand")
        ur.protective_stop()
        assert _ask(f, "safetystatus") == "Safetystatus: PROTECTIVE_STOP"
        assert _ask(f, "unlock protective stop").startswith("Cannot unlock protective stop until 5s")
        time.sleep(0.25)
        assert _ask(f, "unlock protective stop") == "Protective stop releasing"
        assert _ask(f, "safetymode") == "Safetymode: NORMAL"
        assert _ask(f, "power off") == "Powering off"
        assert _ask(f, "robotmode") == "Robotmode: POWER_OFF"
        assert _ask(f, "power on") == "Powering on" and _ask(f, "brake release") == "Brake releasing"
        assert _ask(f, "robotmode") == "Robotmode: RUNNING"
        assert _ask(f, "quit") == "Disconnected"
        assert f.readline() == b""  # closed
    finally:
        s.close()


def test_script_ports_run_ur_rtdes_script_only_and_bound_the_program(controller) -> None:
    ur, _ = controller
    s = socket.create_connection(("127.0.0.1", ur.ports["script"][0]), timeout=2.0)
    try:
        s.sendall(b"def my_prog():\n  movel(p[0.5, 0, 0.1, 0, 3.14, 0])\nend\n")
        deadline = time.monotonic() + 2.0
        while ur.counters["programs_refused"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert ur.counters["programs_refused"] == 1 and ur.runtime_state == 1 and "not run" in ur.text_log[-1]
        s.sendall(b"def rtde_control():\n" + b"  # filler\n" * 120_000)  # over 1 MiB, never ended
        deadline = time.monotonic() + 2.0
        while ur.counters["programs_refused"] == 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert ur.counters["programs_refused"] == 2
    finally:
        s.close()


_CONTROL_SCRIPT = (
    b'def rtde_control():\n  # HEADER_BEGIN\n  textmsg("RTDE Control Script Loaded")\n'
    b"  def process_cmd(cmd):\n    return True\n  end\nend\n"
)  # what the controller recognises as ur_rtde's script: its definition and markers


def test_a_program_starts_after_the_rtde_inputs_sent_before_it(controller, monkeypatch) -> None:
    """ur_rtde's movePath: stopScript (command 255 on the RTDE socket, until the program stops), a clear
    (command 0, RTDE socket), the upload (script socket). The new program must find the clear, however
    late the RTDE socket's thread reads it, or its first cycle stops it and ur_rtde waits forever."""
    ur, _ = controller
    read = ur._rtde_message

    def slow_inputs(c, kind: int, payload: bytes):
        if kind == ord("U") and payload[:1] == b"\x01":
            time.sleep(0.05)  # the RTDE socket's thread, descheduled on a loaded machine
        return read(c, kind, payload)

    monkeypatch.setattr(ur, "_rtde_message", slow_inputs)

    def until(done, limit_s: float = 2.0) -> bool:
        end = time.monotonic() + limit_s
        while not done() and time.monotonic() < end:
            time.sleep(0.002)
        return done()

    c = RawRtde("127.0.0.1", ur.ports["rtde"])
    s = socket.create_connection(("127.0.0.1", ur.ports["script"][0]), timeout=2.0)
    try:
        c.handshake()
        c.send("I", b"input_int_register_0")
        assert c.recv_kind("I") == b"\x01INT32"
        s.sendall(_CONTROL_SCRIPT)
        assert until(lambda: ur.runtime_state == 2)
        c.send("U", struct.pack(">Bi", 1, 255))  # stopScript
        assert until(lambda: ur.runtime_state == 1)
        c.send("U", struct.pack(">Bi", 1, 0))  # the clear, and at once the next program
        s.sendall(_CONTROL_SCRIPT)
        assert until(lambda: ur.counters["programs_started"] == 2)
        time.sleep(0.1)
        assert ur.counters["unsettled_program_starts"] == 0
        assert ur.runtime_state == 2 and ur.counters["programs_stopped"] == 1
    finally:
        s.close()
        c.close()


def test_services_refuse_peers_outside_the_allowed_networks() -> None:
    served = []
    svc = TcpService(
        "probe",
        lambda conn, peer, stop: served.append(peer),
        host="127.0.0.1",
        port=0,
        allowed=["10.0.0.0/8"],
    )
    try:
        c = socket.create_connection(("127.0.0.1", svc.port), timeout=1.0)
        assert c.recv(10) == b""  # closed at once
        c.close()
        assert svc.refused_peer == 1 and not served
    finally:
        svc.close()
