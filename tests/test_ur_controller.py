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
from twin.sim.kinematics import TcpTrajectory


class KinematicArm:
    """The twin's TCP trajectory without the twin: stepped by ``advance`` (tests) or by wall time."""

    def __init__(self) -> None:
        self.tcp = TcpTrajectory((0.45, 0.0, 0.05, math.pi, 0.0, 0.0))
        self.commands: list[tuple[str, tuple]] = []

    def advance(self, seconds: float, dt: float = 0.002) -> None:
        for _ in range(round(seconds / dt)):
            self.tcp.update(dt)

    def snapshot(self) -> ArmSnapshot:
        return ArmSnapshot(self.tcp.pose(), self.tcp.twist(), (0.0,) * 6, (0.0,) * 6, self.moving())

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


def test_commands_not_emulated_are_named_counted_and_answered_done() -> None:
    regs, arm = Registers(), KinematicArm()
    texts: list[str] = []
    script = ControlScript(regs, arm, on_text=texts.append)
    _command(regs, 52)  # FREEDRIVE_MODE
    script.cycle()
    assert regs.output_int[0] == 2 and script.not_emulated == {"FREEDRIVE_MODE": 1}
    assert texts == ["command FREEDRIVE_MODE is not emulated"]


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
        steps = np.diff(stamps)
        assert np.allclose(steps, 0.008)  # 125 Hz: every fourth 2 ms cycle
        assert 40 <= len(stamps) <= 60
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
