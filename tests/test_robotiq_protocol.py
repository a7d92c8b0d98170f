"""Robotiq URCap socket protocol: the client against the emulator server, the ur_rtde example's exact wire
habits against the server, pipelined GETs, faults, a dropped connection and malformed replies."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator

import pytest

from twin.emulators.robotiq_server import GripperModel, KinematicGripperModel, RobotiqSocketServer
from twin.real.errors import (
    GripperConnectionError,
    GripperFaultError,
    GripperProtocolError,
    GripperTimeoutError,
)
from twin.real.robotiq_client import (
    RobotiqClient,
    counts_from_width_mm,
    force_counts_from_n,
    force_n_from_counts,
    speed_counts_from_mm_s,
    speed_mm_s_from_counts,
    width_mm_from_counts,
)


@pytest.fixture(autouse=True)
def no_leaked_threads():
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 2.0
    while (left := [t for t in set(threading.enumerate()) - before if t.is_alive()]) and \
            time.monotonic() < deadline:
        time.sleep(0.01)
    assert not left, f"threads left running: {left}"


@pytest.fixture
def server() -> Iterator[RobotiqSocketServer]:
    srv = RobotiqSocketServer(KinematicGripperModel(object_counts=160, speed_scale=2.0), port=0,
                              activation_time_s=0.1)
    try:
        yield srv
    finally:
        srv.close()


@pytest.fixture
def client(server: RobotiqSocketServer) -> Iterator[RobotiqClient]:
    c = RobotiqClient("127.0.0.1", server.port, timeout_s=1.0)
    try:
        yield c
    finally:
        c.close()


class UrRtdeExampleGripper:
    """The wire habits of ur_rtde's robotiq_gripper.py example, reproduced: one sendall and one recv(1024)
    per request, ``data == b'ack'`` for SET, ``data.decode().split()`` for GET."""

    def __init__(self, port: int) -> None:
        self.socket = socket.create_connection(("127.0.0.1", port), timeout=1.0)

    def _set_vars(self, **var_dict: int) -> bool:
        cmd = "SET" + "".join(f" {k} {v}" for k, v in var_dict.items()) + "\n"
        self.socket.sendall(cmd.encode())
        data = self.socket.recv(1024)
        return data == b"ack"

    def _get_var(self, variable: str) -> int:
        self.socket.sendall(f"GET {variable}\n".encode())
        data = self.socket.recv(1024)
        var_name, value_str = data.decode("UTF-8").split()
        assert var_name == variable, data
        return int(value_str)

    def _wait(self, cond, timeout_s: float = 3.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            assert time.monotonic() < deadline, "example sequence stuck"
            time.sleep(0.001)

    def reset(self) -> None:
        assert self._set_vars(ACT=0)
        assert self._set_vars(ATR=0)
        self._wait(lambda: self._get_var("ACT") == 0 and self._get_var("STA") == 0)

    def activate(self) -> None:
        self.reset()
        assert self._set_vars(ACT=1)
        self._wait(lambda: self._get_var("ACT") == 1 and self._get_var("STA") == 3)

    def move_and_wait_for_pos(self, position: int, speed: int, force: int) -> tuple[int, int]:
        assert self._set_vars(POS=position, SPE=speed, FOR=force, GTO=1)
        self._wait(lambda: self._get_var("PRE") == position)
        obj = [0]

        def stopped() -> bool:
            obj[0] = self._get_var("OBJ")
            return obj[0] != 0

        self._wait(stopped)
        return self._get_var("POS"), obj[0]


def test_ur_rtde_example_sequence(server: RobotiqSocketServer) -> None:
    g = UrRtdeExampleGripper(server.port)
    try:
        g.activate()
        assert g.move_and_wait_for_pos(0, 255, 0) == (3, 3)  # open: at destination
        assert g.move_and_wait_for_pos(255, 255, 0) == (160, 2)  # closing onto the object at 160
        assert g.move_and_wait_for_pos(100, 255, 0) == (100, 3)
    finally:
        g.socket.close()


def test_client_sequence_and_status(client: RobotiqClient, server: RobotiqSocketServer) -> None:
    client.activate()
    assert client.is_active()
    assert client.move_and_wait(255, 255, 150) == (160, 2)
    st = client.status()
    assert (st.POS, st.PRE, st.OBJ, st.STA, st.FLT) == (160, 255, 2, 3, 0)
    assert st.width_mm == pytest.approx(width_mm_from_counts(160))
    server.model.object_counts = None  # type: ignore[attr-defined]  # the object is gone
    assert client.move_and_wait(0, 255, 0) == (3, 3)
    assert client.move_and_wait(255, 255, 0) == (230, 3)  # fully closed on nothing


def test_obj_is_zero_while_moving_and_pre_updates_at_once(client: RobotiqClient) -> None:
    client.activate()
    client.move(200, 60, 0)  # SPE 60 = about 50 mm/s (x2 speed_scale): about 0.6 s to the object
    r = client.get_many("PRE", "OBJ", "POS")
    assert r["PRE"] == 200 and r["OBJ"] == 0 and r["POS"] < 160
    assert client.wait_until_stopped(timeout_s=3.0) == 2


def test_set_reply_is_exactly_ack_in_one_write(server: RobotiqSocketServer) -> None:
    with socket.create_connection(("127.0.0.1", server.port), timeout=1.0) as s:
        s.sendall(b"SET POS 10 SPE 255 FOR 150 GTO 1\n")
        assert s.recv(1024) == b"ack"
        s.sendall(b"GET PRE\n")
        assert s.recv(1024) == b"PRE 10\n"


def test_pipelined_gets(server: RobotiqSocketServer, client: RobotiqClient) -> None:
    with socket.create_connection(("127.0.0.1", server.port), timeout=1.0) as s:
        s.sendall(b"SET POS 77\nGET PRE\nGET STA\nGET FLT\nGET ACT\n")
        buf = b""
        while buf.count(b"\n") < 4:
            buf += s.recv(1024)
        assert buf == b"ackPRE 77\nSTA 0\nFLT 0\nACT 0\n"
    assert client.get_many("PRE", "STA", "OBJ", "POS") == {"PRE": 77, "STA": 0, "OBJ": 0, "POS": 3}


def test_move_before_activation_gives_fault_0x07(client: RobotiqClient) -> None:
    client.reset()
    client.move(255, 255, 0)
    assert client.get("FLT") == 0x07
    assert client.get("PRE") == 255  # the request is echoed even though nothing moves
    with pytest.raises(GripperFaultError, match="0x07") as info:
        client.wait_until_stopped(timeout_s=1.0)
    assert info.value.code == 0x07
    client.activate()
    assert client.get("FLT") == 0
    assert client.move_and_wait(255, 255, 0) == (160, 2)


def test_move_while_activating_gives_fault_0x05(server: RobotiqSocketServer, client: RobotiqClient) -> None:
    server.activation_time_s = 0.5
    client.reset()
    client.set(ACT=1)
    client.move(50, 255, 0)
    assert client.get_many("STA", "FLT") == {"STA": 1, "FLT": 0x05}


def test_injected_fault_stops_a_wait(server: RobotiqSocketServer, client: RobotiqClient) -> None:
    client.activate()
    client.move(200, 0, 0)
    server.inject_fault(0x0E)
    with pytest.raises(GripperFaultError, match="overcurrent"):
        client.wait_until_stopped(timeout_s=1.0)


def test_dropped_connection_mid_move_then_reconnect(
    server: RobotiqSocketServer, client: RobotiqClient
) -> None:
    client.activate()
    client.move(255, 60, 0)
    assert client.get("OBJ") == 0
    assert server.drop_connections() == 1
    with pytest.raises(GripperConnectionError, match="reconnect"):
        client.wait_until_stopped(timeout_s=2.0)
    assert not client.connected
    with pytest.raises(GripperConnectionError, match="not connected"):
        client.get("POS")
    client.reconnect()
    assert client.wait_until_stopped(timeout_s=3.0) == 2  # the gripper kept moving meanwhile
    assert client.get("POS") == 160


def test_connect_to_nothing_raises_connection_error(server: RobotiqSocketServer) -> None:
    port = server.port
    server.close()
    with pytest.raises(GripperConnectionError, match=str(port)):
        RobotiqClient("127.0.0.1", port, timeout_s=0.5)


def test_stalled_server_times_out(server: RobotiqSocketServer, client: RobotiqClient) -> None:
    server.set_stalled(True)
    t0 = time.monotonic()
    with pytest.raises(GripperTimeoutError):
        client.get("POS")
    assert time.monotonic() - t0 < 2.0
    server.set_stalled(False)
    client.reconnect()
    assert client.get("POS") == 3


def test_server_rejects_bad_requests(server: RobotiqSocketServer, client: RobotiqClient) -> None:
    with socket.create_connection(("127.0.0.1", server.port), timeout=1.0) as s:
        for req, want in [(b"SET POS 300\n", b"err"), (b"SET FOO 1\n", b"err"), (b"SET POS\n", b"err"),
                          (b"GET XYZ\n", b"err\n"), (b"HELLO\n", b"err\n"), (b"SET ACT 2\n", b"err")]:
            s.sendall(req)
            assert s.recv(1024) == want, req
    assert server.bad_requests == 6
    with pytest.raises(ValueError, match="valid: ACT, GTO"):
        client.set(FOO=1)
    with pytest.raises(ValueError, match=r"0\.\.255"):
        client.set(POS=256)
    with pytest.raises(ValueError, match="STA"):
        client.get("XYZ")


class FakeServer:
    """A one-connection server whose replies the test scripts (to test the client's error handling)."""

    def __init__(self, replies: list[bytes]) -> None:
        self.replies = replies
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.listener.settimeout(2.0)
        self.port = self.listener.getsockname()[1]
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            conn, _ = self.listener.accept()
        except OSError:
            return
        with conn:
            conn.settimeout(2.0)
            for reply in self.replies:
                try:
                    if not conn.recv(1024):
                        return
                    conn.sendall(reply)
                except OSError:
                    return
            time.sleep(0.3)

    def close(self) -> None:
        self.listener.close()
        self.thread.join(timeout=3.0)


@pytest.mark.parametrize(
    ("call", "reply", "match"),
    [
        (lambda c: c.set(ACT=1), b"nak", "expected the reply b'ack'"),
        (lambda c: c.get("POS"), b"POS x\n", "POS <int>"),
        (lambda c: c.get("POS"), b"STA 3\n", "POS <int>"),
        (lambda c: c.get("POS"), b"POS 1 2\n", "POS <int>"),
        (lambda c: c.get("POS"), b"x" * 2000, "without a newline"),
    ],
)
def test_client_malformed_replies(call, reply: bytes, match: str) -> None:
    fake = FakeServer([reply])
    try:
        with RobotiqClient("127.0.0.1", fake.port, timeout_s=1.0) as c, \
                pytest.raises(GripperProtocolError, match=match):
            call(c)
    finally:
        fake.close()


def test_client_reads_fragmented_replies() -> None:
    """A GET reply split over TCP segments is still one reply (the example's single recv would break)."""
    listener = socket.create_server(("127.0.0.1", 0))

    def serve() -> None:
        conn, _ = listener.accept()
        with conn:
            conn.recv(1024)
            conn.sendall(b"a")
            time.sleep(0.05)
            conn.sendall(b"ck")
            conn.recv(1024)
            for part in (b"PO", b"S 1", b"23\n"):
                conn.sendall(part)
                time.sleep(0.05)
            time.sleep(0.2)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        with RobotiqClient("127.0.0.1", listener.getsockname()[1], timeout_s=1.0) as c:
            c.set(GTO=0)
            assert c.get("POS") == 123
    finally:
        t.join(timeout=3.0)
        listener.close()


def test_kinematic_model_speed_and_object_stop() -> None:
    now = [0.0]
    m = KinematicGripperModel(start_counts=3, object_counts=100, clock=lambda: now[0])
    assert isinstance(m, GripperModel)
    m.command(230, 255, 0)  # 150 mm/s = about 400 counts/s
    now[0] = 0.1
    pos, obj, moving = m.state()
    assert moving and obj == 0 and pos == pytest.approx(3 + 150.0 / (85 / 227) * 0.1, abs=1)
    now[0] = 1.0
    assert m.state() == (100, 2, False)
    m.command(0, 255, 0)
    now[0] = 2.0
    assert m.state() == (3, 3, False)


def test_register_mappings() -> None:
    assert width_mm_from_counts(230) == 0.0 and width_mm_from_counts(3) == pytest.approx(85.0)
    assert counts_from_width_mm(85.0) == 3 and counts_from_width_mm(0.0) == 230
    assert speed_mm_s_from_counts(0) == 20.0 and speed_mm_s_from_counts(255) == 150.0
    assert force_n_from_counts(0) == 20.0 and force_n_from_counts(255) == 235.0
    assert speed_counts_from_mm_s(1000) == 255 and force_counts_from_n(0) == 0
    assert force_counts_from_n(force_n_from_counts(150)) == 150
