"""The emulators against hostile or mistaken input: ports out of range or in use give one-line errors (the
library and ``python -m twin emulators``), the Robotiq server bounds its connections (idle timeout, cap,
eviction of a stale one) without slowing a polling client, and a Tac3D sender that fails is reported rather
than left dead. Loopback only; every wait is bounded."""

from __future__ import annotations

import errno
import os
import socket
import threading
import time
import types
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from twin.cli import main
from twin.emulators.hil import free_ports, start_emulators
from twin.emulators.robotiq_server import RobotiqSocketServer
from twin.emulators.tac3d_emulator import Tac3DEmulator, synthetic_tac3d_frame
from twin.errors import TwinError
from twin.real.errors import GripperConnectionError
from twin.real.robotiq_client import RobotiqClient

CLI_WAIT_S = 8.0  # the longest a test lets ``python -m twin emulators`` run


@pytest.fixture(autouse=True)
def no_leaked_threads() -> Iterator[None]:
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 3.0
    while (left := [t for t in set(threading.enumerate()) - before if t.is_alive()]) and \
            time.monotonic() < deadline:
        time.sleep(0.01)
    assert not left, f"threads left running: {left}"


@pytest.fixture
def bounded_cli_wait(monkeypatch: pytest.MonkeyPatch) -> None:
    """``python -m twin emulators`` serves until Ctrl-C: if it fails to stop on its own, a Ctrl-C after
    ``CLI_WAIT_S`` ends it (exit 0), so the test fails instead of hanging."""
    import twin.cli.rig as real_cli

    deadline = time.monotonic() + CLI_WAIT_S

    def sleep(s: float) -> None:
        if time.monotonic() > deadline:
            raise KeyboardInterrupt
        time.sleep(s)

    monkeypatch.setattr(real_cli, "time", types.SimpleNamespace(sleep=sleep, monotonic=time.monotonic))


def wait_until(cond: Callable[[], bool], timeout_s: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def closed_by_peer(s: socket.socket, timeout_s: float = 2.0) -> bool:
    """True if the server ends the connection (EOF or reset) within ``timeout_s``; False if it stays open."""
    s.settimeout(timeout_s)
    try:
        return s.recv(64) == b""
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


def one_line_error(exc: pytest.ExceptionInfo[TwinError]) -> str:
    text = str(exc.value)
    assert text and "\n" not in text and "Traceback" not in text, text
    return text


def connect(port: int) -> socket.socket:
    return socket.create_connection(("127.0.0.1", port), timeout=2.0)


# ------------------------------------------------------------------------------------------------ ports


@pytest.mark.parametrize("port", [70000, -1, 65536, True, "63352", 1.5, None])
def test_robotiq_server_rejects_a_port_out_of_range(port: Any) -> None:
    with pytest.raises(TwinError) as exc:
        RobotiqSocketServer(port=port)
    text = one_line_error(exc)
    assert "Robotiq server port" in text and "0..65535" in text and repr(port) in text


def test_robotiq_server_port_in_use_is_a_one_line_error() -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        with pytest.raises(TwinError) as exc:
            RobotiqSocketServer(port=port)
    text = one_line_error(exc)
    assert f"127.0.0.1:{port}" in text and os.strerror(errno.EADDRINUSE) in text
    assert exc.value.__cause__ is None and exc.value.__suppress_context__


@pytest.mark.parametrize("port", [70000, 0, -1, "9988", None])
def test_tac3d_emulator_rejects_a_target_port_out_of_range(port: Any) -> None:
    with pytest.raises(TwinError) as exc:
        Tac3DEmulator(synthetic_tac3d_frame, targets={"L": ("127.0.0.1", 9988), "R": ("127.0.0.1", port)})
    text = one_line_error(exc)
    assert "of R" in text and "1..65535" in text and repr(port) in text


def test_tac3d_emulator_bind_failure_is_a_one_line_error(monkeypatch: pytest.MonkeyPatch) -> None:
    class BusySocket(socket.socket):
        def bind(self, address: Any) -> None:
            raise OSError(errno.EADDRINUSE, os.strerror(errno.EADDRINUSE))

    created: list[socket.socket] = []

    def make(*a: Any, **kw: Any) -> socket.socket:
        created.append(BusySocket(*a, **kw))
        return created[-1]

    monkeypatch.setattr(socket, "socket", make)
    with pytest.raises(TwinError) as exc:
        Tac3DEmulator(synthetic_tac3d_frame, targets={"L": ("127.0.0.1", 9988)})
    monkeypatch.undo()
    text = one_line_error(exc)
    assert text.startswith("Tac3D emulator L: cannot open a UDP socket on 127.0.0.1")
    assert os.strerror(errno.EADDRINUSE) in text
    assert created and all(s.fileno() == -1 for s in created)  # nothing left open


@pytest.mark.parametrize(
    "argv",
    [
        ["--tac3d-ports", "70000", "1"],
        ["--tac3d-ports", "9988", "0"],
        ["--robotiq-port", "70000"],
        ["--robotiq-port", "-5"],
    ],
)
def test_cli_rejects_bad_ports_before_starting(
    argv: list[str], capsys: pytest.CaptureFixture[str], bounded_cli_wait: None
) -> None:
    t0 = time.monotonic()
    assert main(["emulators", *argv]) == 2
    assert time.monotonic() - t0 < 2.0  # no scenario, no twin loaded
    captured = capsys.readouterr()
    errors = [line for line in captured.err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in captured.err, captured.err
    assert argv[-1] in errors[0] or argv[-2] in errors[0]
    assert captured.out == ""


def test_cli_robotiq_port_in_use_is_a_one_line_error(
    capsys: pytest.CaptureFixture[str], bounded_cli_wait: None
) -> None:
    """Loads the scenario and the twin once: the bind fails after them and everything is closed again."""
    left, right = free_ports(2)
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        rc = main(["emulators", "--robotiq-port", str(port), "--tac3d-ports", str(left), str(right)])
    assert rc == 2
    captured = capsys.readouterr()
    errors = [line for line in captured.err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in captured.err, captured.err
    assert f"127.0.0.1:{port}" in errors[0] and os.strerror(errno.EADDRINUSE) in errors[0]


# ------------------------------------------------------------------------------- connection limits


@pytest.fixture
def make_server() -> Iterator[Callable[..., RobotiqSocketServer]]:
    servers: list[RobotiqSocketServer] = []

    def make(**kw: Any) -> RobotiqSocketServer:
        servers.append(RobotiqSocketServer(port=0, activation_time_s=0.05, **kw))
        return servers[-1]

    yield make
    for s in servers:
        s.close()


def test_idle_connections_are_closed_after_the_timeout_and_counted(make_server) -> None:
    srv = make_server(idle_timeout_s=0.3)
    with connect(srv.port) as silent, connect(srv.port) as dribbler, \
            RobotiqClient("127.0.0.1", srv.port, timeout_s=1.0) as poller:
        assert wait_until(lambda: srv.connections == 3)
        t0 = time.monotonic()
        dribbled = False
        # a dribbler sends bytes but never a whole line; the poller sends a request every 50 ms
        while time.monotonic() - t0 < 0.8:
            try:
                dribbler.sendall(b"G")
            except OSError:
                dribbled = True
            assert poller.get("STA") == 0
            time.sleep(0.05)
        assert closed_by_peer(silent, 1.0)
        assert dribbled or closed_by_peer(dribbler, 1.0)
        assert wait_until(lambda: srv.idle_closed == 2, 1.0), srv.health()
        assert poller.get("STA") == 0  # the polling client was never idle
        h = srv.health()
        assert h["connections"] == 1 and h["idle_closed"] == 2 and h["accepted"] == 3
        assert h["refused_connections"] == 0 and h["evicted"] == 0 and h["running"] and h["failure"] is None


def test_over_the_cap_a_connect_is_closed_fast_and_a_reaped_slot_serves_a_new_client(make_server) -> None:
    srv = make_server(max_connections=3, idle_timeout_s=0.5, evict_idle_s=None)
    legit = RobotiqClient("127.0.0.1", srv.port, timeout_s=1.0)
    fillers = [connect(srv.port) for _ in range(2)]
    late = RobotiqClient("127.0.0.1", srv.port, timeout_s=1.0, connect=False)
    try:
        assert wait_until(lambda: srv.connections == 3)
        t0 = time.monotonic()
        with connect(srv.port) as extra:
            assert closed_by_peer(extra, 1.0)
        assert time.monotonic() - t0 < 0.5
        assert srv.refused_connections == 1 and srv.accepted == 3
        # a reconnecting client is turned away too while the slots are held ...
        late.connect()
        with pytest.raises(GripperConnectionError):
            late.get("STA")
        assert srv.refused_connections == 2
        # ... until the idle ones are reaped; the polling client keeps its slot meanwhile
        deadline = time.monotonic() + 3.0
        while srv.idle_closed < 2 and time.monotonic() < deadline:
            assert legit.get("STA") == 0
            time.sleep(0.05)
        assert srv.idle_closed == 2, srv.health()
        late.reconnect()
        late.activate(timeout_s=2.0)
        assert late.get("STA") == 3 and legit.get("STA") == 3
        h = srv.health()
        assert h["connections"] == 2 and h["refused_connections"] == 2 and h["accepted"] == 4
    finally:
        legit.close()
        late.close()
        for f in fillers:
            f.close()


def test_full_of_stale_connections_a_new_client_takes_the_longest_idle_slot(make_server) -> None:
    srv = make_server(max_connections=2, idle_timeout_s=30.0, evict_idle_s=0.5)
    stale = connect(srv.port)
    poller = RobotiqClient("127.0.0.1", srv.port, timeout_s=1.0)
    try:
        assert wait_until(lambda: srv.connections == 2)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.7:  # the stale one idles past evict_idle_s, the poller does not
            assert poller.get("STA") == 0
            time.sleep(0.03)
        with RobotiqClient("127.0.0.1", srv.port, timeout_s=1.0) as newcomer:
            assert newcomer.get("STA") == 0  # served at once, not after idle_timeout_s
            assert closed_by_peer(stale, 1.0)
            assert srv.evicted == 1 and srv.refused_connections == 0
            # both slots are now busy and fresh: the next connect is refused, nobody is evicted
            assert poller.get("STA") == 0
            with connect(srv.port) as extra:
                assert closed_by_peer(extra, 1.0)
            assert srv.evicted == 1 and srv.refused_connections == 1
            assert poller.get("STA") == 0 and newcomer.get("STA") == 0
    finally:
        stale.close()
        poller.close()


def test_a_connect_flood_does_not_slow_a_polling_client(make_server) -> None:
    """With the cap full, 50 parallel connects are closed by the accept thread (no thread, no request
    served) while a polling client's round trips stay short. Connects the kernel's accept backlog (8)
    holds back wait for a SYN retransmit; those still unaccepted after their timeout count as held off."""
    cap, flood = 8, 50
    srv = make_server(max_connections=cap, idle_timeout_s=30.0, evict_idle_s=None)
    legit = RobotiqClient("127.0.0.1", srv.port, timeout_s=1.0)
    fillers = [connect(srv.port) for _ in range(cap - 1)]
    outcomes: list[str] = []
    lock = threading.Lock()
    start = threading.Event()

    def attacker() -> None:
        start.wait(2.0)
        try:
            with socket.create_connection(("127.0.0.1", srv.port), timeout=3.0) as s:
                s.sendall(b"GET STA\n")
                s.settimeout(3.0)
                outcome = "closed" if s.recv(64) == b"" else "served"
        except ConnectionResetError:
            outcome = "closed"
        except OSError:  # TimeoutError: still in the kernel's backlog, never accepted
            outcome = "held off"
        with lock:
            outcomes.append(outcome)

    threads = [threading.Thread(target=attacker, daemon=True) for _ in range(flood)]
    try:
        assert wait_until(lambda: srv.connections == cap)
        legit.activate(timeout_s=2.0)
        for t in threads:
            t.start()
        start.set()
        round_trips, most_conn_threads = [], 0
        deadline = time.monotonic() + 8.0
        while (any(t.is_alive() for t in threads) or len(round_trips) < 20) and time.monotonic() < deadline:
            t0 = time.monotonic()
            st = legit.status()
            round_trips.append(time.monotonic() - t0)
            assert st.STA == 3
            most_conn_threads = max(most_conn_threads, sum(
                t.name.startswith("robotiq-conn-") for t in threading.enumerate()))
            time.sleep(0.01)
        for t in threads:
            t.join(timeout=1.0)
        assert len(outcomes) == flood and "served" not in outcomes, outcomes
        assert max(round_trips) < 0.5, max(round_trips)
        closed = outcomes.count("closed")
        assert closed >= flood // 2, outcomes
        assert srv.refused_connections >= closed and srv.connections == cap and srv.accepted == cap
        assert most_conn_threads <= cap
    finally:
        start.set()
        legit.close()
        for f in fillers:
            f.close()


class FlakyListener:
    """A listening socket whose accept() first raises the given errors, then works."""

    def __init__(self, real: socket.socket, errors: list[int]) -> None:
        self.real = real
        self.errors = list(errors)

    def accept(self) -> tuple[socket.socket, Any]:
        if self.errors:
            code = self.errors.pop(0)
            raise OSError(code, os.strerror(code))
        return self.real.accept()

    def close(self) -> None:
        self.real.close()


def test_transient_accept_errors_are_counted_and_accepting_goes_on(make_server) -> None:
    srv = make_server()
    srv._listener = FlakyListener(srv._listener, [errno.EMFILE, errno.ECONNABORTED])
    assert wait_until(lambda: srv.accept_errors == 2, 2.0)
    with RobotiqClient("127.0.0.1", srv.port, timeout_s=1.0) as c:
        assert c.get("STA") == 0
    assert srv.running and srv.failure is None


def test_an_accept_thread_that_dies_is_reported(make_server) -> None:
    srv = make_server()
    srv._listener = FlakyListener(srv._listener, [errno.EINVAL])
    assert wait_until(lambda: srv.failure is not None, 2.0)
    text = srv.failure
    assert text is not None and "\n" not in text and f"port {srv.port}" in text and "Errno" in text
    assert not srv.running and srv.health()["failure"] == text


def test_emulators_expose_the_connection_counters() -> None:
    with start_emulators("cup_watering", robotiq_options={"idle_timeout_s": 0.2}) as ems:
        assert ems.failure is None
        with connect(ems.robotiq_port) as s:
            assert closed_by_peer(s, 2.0)
        assert wait_until(lambda: ems.health()["robotiq"]["idle_closed"] == 1, 1.0)
        h = ems.health()
        assert h["failure"] is None and h["tac3d"]["running"] and h["robotiq"]["running"]
        assert set(h["robotiq"]) >= {"requests", "bad_requests", "connections", "idle_closed",
                                     "refused_connections"}


# ------------------------------------------------------------------------------------- Tac3D sender


@pytest.fixture
def receiver() -> Iterator[socket.socket]:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    try:
        yield rx
    finally:
        rx.close()


def test_failed_sends_are_counted_and_the_stream_goes_on(receiver: socket.socket) -> None:
    port = receiver.getsockname()[1]
    with Tac3DEmulator(synthetic_tac3d_frame, targets={"A": ("127.0.0.1", port)}, rate_hz=100.0,
                       init_frames=0) as em:
        receiver.recv(2048)
        em._sensors["A"].target = ("127.0.0.1", 0)  # every sendto now fails (EINVAL)
        assert wait_until(lambda: em.send_errors("A") >= 5, 2.0)
        assert em.running and em.failure is None
        em._sensors["A"].target = ("127.0.0.1", port)
        while True:  # drain what was queued before, then frames arrive again
            receiver.settimeout(0.0)
            try:
                receiver.recv(2048)
            except BlockingIOError:
                break
        receiver.settimeout(2.0)
        assert receiver.recv(2048)
        assert em.health()["send_errors"]["A"] >= 5 and em.health()["running"]


def test_a_sender_thread_that_dies_is_reported(receiver: socket.socket) -> None:
    port = receiver.getsockname()[1]
    em = Tac3DEmulator(synthetic_tac3d_frame, targets={"A": ("127.0.0.1", port)}, rate_hz=100.0,
                       init_frames=0)
    try:
        receiver.recv(2048)
        assert em.running and em.failure is None
        em._sensors["A"].target = ("127.0.0.1", 70000)  # sendto raises OverflowError, not an OSError
        assert wait_until(lambda: em.failure is not None, 2.0)
        assert not em.running
        text = em.failure
        assert text is not None and "\n" not in text and "OverflowError" in text
        assert em.health()["failure"] == text
    finally:
        em.close()
    assert em.failure is not None  # still says why after close


def test_emulators_command_exits_when_a_thread_dies(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], bounded_cli_wait: None
) -> None:
    """The command's wait loop polls the emulators' failure and ends with one error line."""
    import twin.emulators.hil as hil

    left, right = free_ports(2)
    made: list[Any] = []

    def start(*a: Any, **kw: Any) -> Any:
        made.append(start_emulators(*a, **kw))
        return made[-1]

    monkeypatch.setattr(hil, "start_emulators", start)

    def kill_sender() -> None:
        if wait_until(lambda: bool(made), 10.0):
            assert made[0].tac3d is not None
            for sensor in made[0].tac3d._sensors.values():
                sensor.target = ("127.0.0.1", 70000)

    killer = threading.Thread(target=kill_sender, daemon=True)
    killer.start()
    t0 = time.monotonic()
    rc = main(["emulators", "--robotiq-port", "0", "--tac3d-ports", str(left), str(right)])
    killer.join(timeout=2.0)
    assert rc == 2 and time.monotonic() - t0 < CLI_WAIT_S
    captured = capsys.readouterr()
    errors = [line for line in captured.err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: emulators stopped: Tac3D emulator: the sender")
    assert "OverflowError" in errors[0] and "Traceback" not in captured.err
    assert made[0]._closed
