"""RealBackend against the protocol emulators on 127.0.0.1 (ephemeral ports, bounded timeouts): lifecycle,
confirmation, dry run, watchdog, gripper loss and faults, bad datagrams, limits. The arm is the ur_rtde-shaped
twin adapter over a bare TCP trajectory (RTDE itself is not emulated).

Tests marked with the ``source`` fixture run with the built-in receiver and, where ``PyTac3D`` is importable,
with the vendor SDK: both must pass the same tests.
"""

from __future__ import annotations

import importlib.util
import itertools
import math
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from controllers.robotiq_units import force_to_register
from twin.backend import ArmMotion, Command, GripperRequest, make_backend
from twin.emulators.hil import free_ports
from twin.emulators.robotiq_server import KinematicGripperModel, RobotiqSocketServer
from twin.emulators.tac3d_emulator import LinkImpairment, Tac3DEmulator, synthetic_tac3d_frame
from twin.emulators.twin_adapters import TwinArmControl, TwinArmReceive
from twin.errors import BackendStateError, SensorTimeoutError, TwinConfigError
from twin.real.backend import RealBackend
from twin.real.errors import RigConnectionError
from twin.real.rig_config import RigConfig
from twin.real.tac3d_protocol import TAC3D_DATAGRAM_HEADER, encode_tac3d_frame
from twin.real.tac3d_receiver import make_tac3d_source
from twin.sim.kinematics import TcpTrajectory

SNS = ("AD2-0065L", "AD2-0066R")
START_POSE = (0.45, 0.0, 0.1, math.pi, 0.0, 0.0)
HAVE_SDK = importlib.util.find_spec("PyTac3D") is not None
SOURCES = ["builtin", pytest.param("vendor", marks=pytest.mark.skipif(not HAVE_SDK, reason="no pytac3d"))]


class FakeArmTwin:
    def __init__(self) -> None:
        self.tcp = TcpTrajectory(START_POSE)
        self.time_s = 0.0


class Frames:
    """A frame source whose frames can turn NaN (``nan``) or stop (``paused``: the source raises)."""

    def __init__(self) -> None:
        self.nan = False
        self.press_n = 0.0

    def __call__(self, sn: str) -> dict[str, Any]:
        f = synthetic_tac3d_frame(sn, press_n=self.press_n)
        if self.nan:
            f["3D_Forces"] = f["3D_Forces"].copy()
            f["3D_Forces"][3, 2] = np.nan
        return f


class RecordingServer(RobotiqSocketServer):
    def __init__(self, *a: Any, **kw: Any) -> None:
        self.lines: list[bytes] = []
        super().__init__(*a, **kw)

    def handle_request(self, line: bytes) -> bytes | None:
        self.lines.append(line)
        return super().handle_request(line)

    def sets(self) -> list[str]:
        return [x.decode() for x in self.lines if x.startswith(b"SET")]


class Rig:
    def __init__(self, source: str = "builtin", **emulator_options: Any) -> None:
        self.source = source
        self.ports = free_ports(2)
        self.frames = Frames()
        self.server = RecordingServer(KinematicGripperModel(), port=0, activation_time_s=0.05)
        self.twin = FakeArmTwin()
        self.lock = threading.RLock()
        self.arms: list[tuple[TwinArmControl, TwinArmReceive]] = []
        self.emulator: Tac3DEmulator | None = None
        self.emulator_options = emulator_options
        self.start_emulator()
        self.backends: list[RealBackend] = []

    def start_emulator(self, **kw: Any) -> Tac3DEmulator:
        opts = {"rate_hz": 30.0, "init_frames": 2, **self.emulator_options, **kw}
        self.emulator = Tac3DEmulator(
            self.frames, targets={sn: ("127.0.0.1", p) for sn, p in zip(SNS, self.ports, strict=True)}, **opts
        )
        return self.emulator

    def arm_factory(
        self, robot_ip: str, *, read_only: bool = False
    ) -> tuple[TwinArmControl | None, TwinArmReceive]:
        c, r = TwinArmControl(self.twin, self.lock), TwinArmReceive(self.twin, self.lock)
        r._link = c._link  # one link, as the HIL factory does
        self.arms.append((None if read_only else c, r))
        return self.arms[-1]

    @property
    def control(self) -> TwinArmControl:
        c = self.arms[-1][0]
        assert c is not None, "a read-only arm has no control interface"
        return c

    def config(self, **over: Any) -> dict[str, Any]:
        cfg: dict[str, Any] = {
            "robot_ip": "127.0.0.1",
            "gripper": {"port": self.server.port, "timeout_s": 0.5},
            "tactile": {
                "source": self.source,
                "bind_ip": "127.0.0.1",
                "first_frame_timeout_s": 2.0,
                "sensors": [
                    {"SN": SNS[0], "port": self.ports[0], "side": "left"},
                    {"SN": SNS[1], "port": self.ports[1], "side": "right"},
                ],
            },
            "limits": {"force_cap_n": 30.0, "max_gripper_step_counts": 10, "max_speed_m_s": 0.2},
            "watchdog": {"stale_frame_s": 0.15, "arm_stop_after_s": 0.4},
            "confirm_motion": True,
        }
        for k, v in over.items():
            if isinstance(v, dict) and isinstance(cfg.get(k), dict):
                cfg[k] = {**cfg[k], **v}
            else:
                cfg[k] = v
        return cfg

    def backend(self, *, source_factory: Any = None, **kw: Any) -> RealBackend:
        b = RealBackend(arm_factory=self.arm_factory, source_factory=source_factory, **kw)
        self.backends.append(b)
        return b

    def close(self) -> None:
        for b in self.backends:
            b.close()
        if self.emulator is not None:
            self.emulator.close()
        self.server.close()


@pytest.fixture(params=SOURCES)
def rig(request: pytest.FixtureRequest):
    r = Rig(request.param)
    yield r
    r.close()


@pytest.fixture
def builtin_rig():
    r = Rig("builtin")
    yield r
    r.close()


def active(rig: Rig, **over: Any) -> RealBackend:
    b = rig.backend()
    b.configure(rig.config(**over))
    b.activate()
    return b


def read_for(b: RealBackend, seconds: float) -> list[Any]:
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out.append(b.read())
    return out


def read_until(
    b: RealBackend, done: Callable[[dict[str, Any]], bool], timeout_s: float = 3.0
) -> dict[str, Any]:
    """Read until ``done(health)``; its health then. The timeout only bounds a failing test: when a reaction
    comes is the interlock's business (its deadlines are tested on a clock of their own), and a loaded
    machine delays the frames and the reads that a fixed wait would count on."""
    end = time.monotonic() + timeout_s
    while not done(h := b.health()):
        assert time.monotonic() < end, f"not within {timeout_s} s: {h['interlock']}, holding={h['holding']}"
        b.read()
    return h


# ------------------------------------------------------------------------------------------- lifecycle


def test_lifecycle_zeroes_activates_and_reads_both_sensors_in_side_order(rig: Rig) -> None:
    b = rig.backend()
    assert make_backend("real").name == "real"  # registered
    b.configure(rig.config())
    with pytest.raises(BackendStateError):
        b.write(Command())
    b.activate()
    em = rig.emulator
    assert em is not None
    assert em.calibrations(SNS[0]) == 1 and em.calibrations(SNS[1]) == 1  # $C once per SN
    assert any(line == "SET ACT 1" for line in rig.server.sets())
    t0 = time.monotonic()
    obs = [b.read() for _ in range(9)]
    dt = time.monotonic() - t0
    # paced by the 30 Hz sensor stream: a read waits for the next frame (9 reads span 8 frame periods
    # at least), and a fresh one hands over a newer frame than the read before (how much later a loaded
    # machine gets there is not asserted)
    assert dt > 0.15
    assert [f["SN"] for f in obs[-1].tactile] == list(SNS)
    assert sum(all(o.tactile_fresh) for o in obs) >= 7
    left = [o.tactile[0]["index"] for o in obs if o.tactile_fresh[0]]
    assert all(b > a for a, b in itertools.pairwise(left)), left
    assert obs[-1].gripper.STA == 3 and obs[-1].gripper.FLT == 0
    assert obs[-1].time_s > obs[0].time_s > 0
    assert obs[-1].arm.tcp_pose == pytest.approx(START_POSE)
    assert not hasattr(b, "ground_truth")  # a real rig has no truth
    h = b.health()
    assert h["tactile_rejected"] == 0 and h["counters"]["tactile_zeroed"] == 2
    b.close()
    b.close()
    assert b.health()["state"] == "finalized"


def test_read_timeout_returns_last_frames_not_fresh(builtin_rig: Rig) -> None:
    b = active(builtin_rig, tactile={"frame_timeout_s": 0.05})
    first = b.read()
    assert builtin_rig.emulator is not None
    builtin_rig.emulator.close()
    time.sleep(0.1)
    b.read()
    t0 = time.monotonic()
    o = b.read()
    assert time.monotonic() - t0 < 0.2  # bounded wait
    assert o.tactile_fresh == (False, False)
    assert [f["SN"] for f in o.tactile] == [f["SN"] for f in first.tactile]
    assert b.health()["counters"]["tactile_read_timeouts"] >= 2


# ------------------------------------------------------------------------------------------ config


def test_config_validation_names_the_key(builtin_rig: Rig) -> None:
    cfg = builtin_rig.config()
    for bad, key in (
        ({**cfg, "robot_ipp": "x"}, "robot_ipp"),
        ({**cfg, "limits": {"max_sped_m_s": 1}}, "limits.max_sped_m_s"),
        ({**cfg, "watchdog": {"stale_frame_s": 0.5, "arm_stop_after_s": 0.1}}, "arm_stop_after_s"),
        ({**cfg, "tactile": {**cfg["tactile"], "source": "usb"}}, "tactile.source"),
        ({k: v for k, v in cfg.items() if k != "robot_ip"}, "robot_ip"),
    ):
        with pytest.raises(TwinConfigError, match=key.replace(".", r"\.")):
            RigConfig.parse(bad)
    # the twin-only keys the CLI adds are accepted and ignored
    twin_keys = {
        "object": "cup",
        "seed": 1,
        "frame_hz": 30,
        "gui": False,
        "gripper_start_width_mm": 80,
        "mu": 0.5,
        "mass_kg": 0.1,
        "sensor_noise_n": 0.001,
    }
    assert RigConfig.parse({**cfg, **twin_keys}).sensors[0].sn == SNS[0]


def test_confirmation_required_before_anything_connects(builtin_rig: Rig) -> None:
    b = builtin_rig.backend()
    with pytest.raises(TwinConfigError, match="i-understand-the-robot-will-move"):
        b.configure(builtin_rig.config(confirm_motion=False))
    assert builtin_rig.server.lines == [] and builtin_rig.arms == []
    b2 = builtin_rig.backend(confirm_motion=True)  # the CLI flag
    b2.configure(builtin_rig.config(confirm_motion=False))
    b2.activate()
    assert b2.read().gripper.STA == 3


def test_dry_run_connects_and_reads_but_never_writes(rig: Rig) -> None:
    b = rig.backend()
    b.configure(rig.config(confirm_motion=False, dry_run=True))
    b.activate()
    read_for(b, 0.2)
    b.write(Command(GripperRequest(200, 50, 100), ArmMotion("moveL", (0.45, 0.0, 0.2, math.pi, 0, 0))))
    b.write(Command(arm=ArmMotion("stop")))
    b.deactivate()
    assert rig.server.sets() == []  # no reset, no activation, no move
    assert [c for c, _ in rig.arms] == [None]  # no control interface at all: nothing to move the arm with
    em = rig.emulator
    assert em is not None and em.calibrations(SNS[0]) == 0  # no $C
    assert len(b.dry_run_commands) == 2 and b.health()["counters"]["dry_run_commands"] == 2


def test_activate_refuses_without_frames_naming_sn_and_port(builtin_rig: Rig) -> None:
    b = builtin_rig.backend()
    port = free_ports(1)[0]
    cfg = builtin_rig.config(tactile={"first_frame_timeout_s": 0.3})
    cfg["tactile"]["sensors"][1] = {"SN": "AD2-9999R", "port": port, "side": "right"}
    b.configure(cfg)
    with pytest.raises(SensorTimeoutError, match=rf"AD2-9999R.*{port}"):
        b.activate()


def test_unknown_sn_is_rejected_and_counted(builtin_rig: Rig) -> None:
    b = builtin_rig.backend()
    cfg = builtin_rig.config(tactile={"first_frame_timeout_s": 0.3})
    cfg["tactile"]["sensors"][1] = {"SN": "AD2-9999R", "port": builtin_rig.ports[1], "side": "right"}
    b.configure(cfg)  # the emulator sends AD2-0066R to that port
    with pytest.raises(SensorTimeoutError, match="AD2-9999R") as e:
        b.activate()
    assert b.health()["tactile"]["AD2-9999R"]["receiver"]["unknown_sn"] > 0
    # the error names the SN whose frames it rejected (the sensor the port really has)
    assert "rejected frames of other SNs on that port: AD2-0066R (" in str(e.value)


def test_gripper_unreachable_is_a_clear_error(builtin_rig: Rig) -> None:
    b = builtin_rig.backend()
    with pytest.raises(RigConnectionError, match="Robotiq"):
        b.configure(builtin_rig.config(gripper={"port": free_ports(1, kind=socket.SOCK_STREAM)[0]}))
    assert b._tactile is not None and b._tactile.sources == {}  # the receivers it had bound were closed


@pytest.mark.skipif(importlib.util.find_spec("rtde_control") is None, reason="ur_rtde not installed")
def test_ur_rtde_factory_without_a_robot_raises_a_clear_error(builtin_rig: Rig) -> None:
    from twin.real.backend import ur_rtde_factory

    t0 = time.monotonic()
    with pytest.raises(RigConnectionError, match=r"127\.0\.0\.1"):
        ur_rtde_factory("127.0.0.1")
    assert time.monotonic() - t0 < 10


# ------------------------------------------------------------------------------------------- safety


def test_watchdog_holds_gripper_then_stops_arm_then_resumes(rig: Rig) -> None:
    b = active(rig)
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.2, math.pi, 0, 0), speed=0.05)))
    assert rig.control.calls[-1][0] == "moveL"
    assert rig.emulator is not None
    rig.emulator.close()  # the sensors stop sending
    n_sets = len(rig.server.sets())
    h = read_until(b, lambda h: h["holding"])
    assert h["counters"]["interlock_holds"] == 1
    assert h["interlock"] and set(h["interlock"]) <= {"tactile_stale:left", "tactile_stale:right"}
    assert not h["arm_stopped"]
    assert not any(c[0] == "stopL" for c in rig.control.calls)  # not yet
    b.write(Command(GripperRequest(150, 50, 10)))
    assert len(rig.server.sets()) == n_sets  # held: no new POS
    h = read_until(b, lambda h: h["counters"]["interlock_tactile_silent"] == 2)  # both sensors, silent
    assert h["counters"]["interlock_arm_stops"] == 1 and rig.control.calls[-1][0] == "stopL"
    assert h["arm_stopped"]
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.25, math.pi, 0, 0))))
    assert rig.control.calls[-1][0] == "stopL" and b.health()["counters"]["arm_refused"] == 1
    rig.start_emulator(first_index=100_000, init_frames=0)  # the cores come back
    h = read_until(b, lambda h: not h["holding"])
    assert h["counters"]["interlock_resumes"] == 1 and h["interlock"] == []
    b.write(Command(GripperRequest(150, 50, 10)))
    assert rig.server.sets()[-1].startswith("SET POS")


def test_gripper_socket_dropped_mid_move_reconnects(builtin_rig: Rig) -> None:
    rig = builtin_rig
    b = active(rig)
    b.write(Command(GripperRequest(10, 0, 10)))  # slow move
    assert rig.server.sets()[-1] == "SET POS 10 SPE 0 FOR 10 GTO 1"
    assert rig.server.drop_connections() == 1
    o = b.read()  # notices the loss, keeps reading tactile
    assert all(o.tactile_fresh) or o.tactile
    h = b.health()
    assert not h["gripper_connected"] and h["counters"]["gripper_disconnects"] == 1
    assert rig.control.calls[-1][0] == "stopL"  # arm stopped while the gripper is unreachable
    deadline = time.monotonic() + 2.0
    while not b.health()["gripper_connected"] and time.monotonic() < deadline:
        b.read()
    assert b.health()["counters"]["gripper_reconnects"] == 1
    n = len(rig.server.sets())
    b.write(Command(GripperRequest(10, 0, 10)))  # the same request goes out again on the new link
    assert len(rig.server.sets()) == n + 1


@pytest.mark.parametrize("code", [0x08, 0x0E, 0x07])
def test_fault_codes_hold_gripper_and_stop_arm(builtin_rig: Rig, code: int) -> None:
    rig = builtin_rig
    b = active(rig)
    rig.server.inject_fault(code)
    o = b.read()
    assert o.gripper.FLT == code
    h = b.health()
    assert h["gripper_fault"] == code and h["counters"]["gripper_faults"] == 1 and h["holding"]
    assert rig.control.calls[-1][0] == "stopL"
    n = len(rig.server.sets())
    b.write(Command(GripperRequest(150, 50, 10)))
    assert len(rig.server.sets()) == n
    rig.server.inject_fault(0)
    b.read()
    assert not b.health()["holding"]
    b.write(Command(GripperRequest(150, 50, 10)))
    assert len(rig.server.sets()) == n + 1


def test_force_capped_through_for_and_steps_bounded(builtin_rig: Rig) -> None:
    rig = builtin_rig
    b = active(rig)
    start = b.read().gripper.POS
    b.write(Command(GripperRequest(255, 100, 255)))
    cap = force_to_register(30.0)
    assert rig.server.sets()[-1] == f"SET POS {start + 10} SPE 100 FOR {cap} GTO 1"
    b.write(Command(GripperRequest(255, 100, 255)))
    assert rig.server.sets()[-1] == f"SET POS {start + 20} SPE 100 FOR {cap} GTO 1"
    c = b.health()["counters"]
    assert c["gripper_force_capped"] == 2 and c["gripper_step_limited"] == 2
    n = len(rig.server.sets())
    b.write(Command(GripperRequest(start + 20, 100, 3)))  # unchanged POS/SPE but new FOR: sent
    b.write(Command(GripperRequest(start + 20, 100, 3)))  # unchanged: not sent again
    assert len(rig.server.sets()) == n + 1 and b.health()["counters"]["gripper_moves_skipped"] == 1


def test_workspace_and_speed_limits(builtin_rig: Rig) -> None:
    rig = builtin_rig
    b = active(rig, limits={"workspace": {"x_m": [0.3, 0.6], "y_m": [-0.2, 0.2], "z_m": [0.05, 0.4]}})
    b.read()
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.01, math.pi, 0, 0))))  # below the box
    b.write(Command(arm=ArmMotion("moveL", (0.9, 0.0, 0.2, math.pi, 0, 0))))
    assert rig.control.calls == [] and b.health()["counters"]["arm_refused"] == 2
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.2, math.pi, 0, 0), speed=2.0, acceleration=9.0)))
    name, args = rig.control.calls[-1]
    assert name == "moveL" and args[1] == pytest.approx(0.2) and args[2] == pytest.approx(1.2) and args[3]
    b.write(Command(arm=ArmMotion("servoL", (0.45, 0.0, 0.2, math.pi, 0, 0))))  # 10 cm away: refused
    assert rig.control.calls[-1][0] == "moveL"
    b.write(Command(arm=ArmMotion("speedL", (1.0, 0.0, 0.0, 0, 0, 0), acceleration=0.5, time=5.0)))
    name, args = rig.control.calls[-1]
    assert name == "speedL" and np.linalg.norm(args[0][:3]) == pytest.approx(0.2) and args[2] == 0.5
    c = b.health()["counters"]
    assert c["arm_refused"] == 3 and c["arm_clamped"] == 2


def test_arm_disconnect_reconnects(builtin_rig: Rig) -> None:
    rig = builtin_rig
    b = active(rig)
    rig.control.disconnect()
    b.read()
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.2, math.pi, 0, 0))))
    c = b.health()["counters"]
    assert c["arm_disconnects"] == 1 and c["arm_refused"] == 1 and c["interlock_arm_lost"] == 1
    h = read_until(b, lambda h: h["arm_connected"] and h["interlock"] == [])
    assert h["counters"]["arm_reconnects"] == 1
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.2, math.pi, 0, 0))))
    assert rig.control.calls[-1][0] == "moveL"  # the new link takes motions again


# ---------------------------------------------------------------------------------------- bad input


def _send_nan_frames(rig: Rig, seconds: float) -> None:
    """What a broken core would send: frames with NaN in 3D_Forces (the emulator refuses to encode them)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < end:
            for sn, port in zip(SNS, rig.ports, strict=True):
                f = synthetic_tac3d_frame(sn, index=50_000 + k, timestamp_s=100.0 + k / 30)
                f["3D_Forces"][3, 2] = np.nan
                for d in encode_tac3d_frame(
                    f, serial=900_000 + 2 * k + (sn == SNS[1]), allow_non_finite=True
                ):
                    s.sendto(d, ("127.0.0.1", port))
            k += 1
            time.sleep(1 / 30)


def test_nan_field_is_rejected_counted_and_held(rig: Rig) -> None:
    b = active(rig)
    b.read()
    assert rig.emulator is not None
    rig.emulator.close()
    sender = threading.Thread(target=_send_nan_frames, args=(rig, 0.5))
    sender.start()
    obs = read_for(b, 0.45)
    sender.join()
    for o in obs:
        for f in o.tactile:
            assert np.isfinite(f["3D_Forces"]).all()
    h = b.health()
    if rig.source == "builtin":
        assert h["tactile"][SNS[0]]["receiver"]["non_finite"] > 0  # rejected by the decoder
    else:
        assert h["counters"]["tactile_invalid_frames"] > 0  # the SDK passes NaN; the backend rejects it
    assert h["holding"]  # no valid frame for 0.45 s: the watchdog holds the gripper
    rig.start_emulator(first_index=100_000, init_frames=0)
    read_until(b, lambda h: not h["holding"])  # valid frames again: it resumes


def _send(port: int, datagrams: list[bytes]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for d in datagrams:
            s.sendto(d, ("127.0.0.1", port))


def test_bad_datagrams_through_the_backend_receive_path(builtin_rig: Rig) -> None:
    rig = builtin_rig

    def factory(kind: str, **opts: Any) -> Any:
        return make_tac3d_source(kind, partial_timeout_s=0.2, **opts)

    b = rig.backend(source_factory=factory)
    b.configure(rig.config())
    b.activate()
    port = rig.ports[0]
    frame = synthetic_tac3d_frame(SNS[0], press_n=1.0, index=5, timestamp_s=1.0)  # old index: stale
    good = encode_tac3d_frame(frame, serial=77)
    header_only = TAC3D_DATAGRAM_HEADER.pack(78, 3, 0) + good[0][8:]
    junk = [
        b"\x01\x02\x03",  # short
        b"\x00" * 1500,  # oversized
        TAC3D_DATAGRAM_HEADER.pack(79, 1, 0) + b"{[: not yaml",  # malformed header (index 0, N 1)
        TAC3D_DATAGRAM_HEADER.pack(79, 1, 1) + b"x" * 10,
        TAC3D_DATAGRAM_HEADER.pack(80, 2, 7) + b"x",  # index beyond N
        header_only,  # truncated: the data never come (lost)
        # a good frame of a known SN from another address than its sensor's (source pinning)
        *encode_tac3d_frame(synthetic_tac3d_frame(SNS[0], index=10**6, timestamp_s=2.0), serial=83),
        *encode_tac3d_frame(synthetic_tac3d_frame("AD2-0001X", index=10**6, timestamp_s=2.0), serial=81),
        *encode_tac3d_frame(
            {
                **synthetic_tac3d_frame(SNS[0], index=10**6, timestamp_s=2.0),
                "3D_Normals": np.full((400, 3), np.inf),
            },
            serial=82,
            allow_non_finite=True,
        ),
    ]
    _send(port, junk)
    assert rig.emulator is not None
    for d in reversed(good):  # from the sensor's own address: a frame whose index is old (reordered)
        rig.emulator.send_raw(SNS[0], d)
    obs = read_for(b, 0.5)
    assert sum(o.tactile_fresh[0] for o in obs) >= 10  # the good stream goes on
    r = b.health()["tactile"][SNS[0]]["receiver"]
    for reason in (
        "short",
        "oversized",
        "bad_yaml",
        "bad_index",
        "timeout",
        "stale",
        "unknown_sn",
        "non_finite",
        "foreign_source",
    ):
        assert r[reason] >= 1, (reason, r)
    assert b.health()["tactile_rejected"] >= 8
    assert all(o.tactile[0]["index"] < 10**6 for o in obs)


def test_lost_and_reordered_datagrams_on_a_lossy_link(builtin_rig: Rig) -> None:
    rig = builtin_rig
    assert rig.emulator is not None
    rig.emulator.close()
    rig.start_emulator(impairment=LinkImpairment(drop_probability=0.02, shuffle=True, seed=1))
    b = active(rig)
    obs = read_for(b, 1.0)
    fresh = sum(o.tactile_fresh[0] for o in obs)
    assert 5 <= fresh <= 32  # about half the frames lose a datagram (19 per frame); the rest arrive
    r = b.health()["tactile"][SNS[0]]["receiver"]
    assert r["timeout"] + r["evicted"] + r["late"] >= 1


def test_protective_stop_latches_refuses_arm_motion_and_keeps_the_grip(builtin_rig: Rig) -> None:
    """The robot controller halts the arm (ur_rtde getSafetyMode() 3): the backend records it,
    refuses arm motion until the next activate, and the gripper keeps regulating (an object is
    not let go mid-air); activate refuses while the stop holds."""
    rig = builtin_rig
    b = active(rig)
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.2, math.pi, 0, 0), speed=0.05)))
    assert rig.control.calls[-1][0] == "moveL" and b.health()["counters"]["arm_commands"] == 1
    rig.control.triggerProtectiveStop()
    b.read()
    h = b.health()
    assert h["arm_safety_mode"] == 3 and "protective stop" in h["arm_halted"]
    assert h["counters"]["arm_safety_halts"] == 1
    assert any("halted by the robot controller" in e for e in h["events"])
    n_calls = len(rig.control.calls)
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.25, math.pi, 0, 0))))
    assert len(rig.control.calls) == n_calls and b.health()["counters"]["arm_refused"] == 1
    b.write(Command(GripperRequest(150, 50, 10)))  # the grip is still regulated
    assert rig.server.sets()[-1].startswith("SET POS")
    rig.control.unlockProtectiveStop()  # cleared on the pendant: still latched for this run
    b.read()
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.25, math.pi, 0, 0))))
    assert len(rig.control.calls) == n_calls and b.health()["counters"]["arm_safety_halts"] == 1
    b.deactivate()
    rig.control.triggerProtectiveStop()
    with pytest.raises(RigConnectionError, match="protective stop"):
        b.activate()
    rig.control.unlockProtectiveStop()
    b.activate()  # cleared: a new run may move the arm
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.2, math.pi, 0, 0), speed=0.05)))
    assert rig.control.calls[-1][0] == "moveL"


def test_a_motion_the_controller_rejects_is_counted_not_taken(builtin_rig: Rig) -> None:
    rig = builtin_rig
    b = active(rig)
    rig.control._link.safety_mode = 2  # reduced mode: the arm still moves
    b.read()
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.2, math.pi, 0, 0), speed=0.05)))
    assert b.health()["arm_halted"] is None and b.health()["counters"]["arm_commands"] == 1
    rig.control._link.safety_mode = 9  # a fault appears between the read and the write
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.25, math.pi, 0, 0), speed=0.05)))
    c = b.health()["counters"]
    assert c["arm_motion_rejected"] == 1 and c["arm_commands"] == 1 and c["arm_safety_halts"] == 1
    assert "fault" in b.health()["arm_halted"]


# ------------------------------------------------------------------------------ the interlock, combined


def test_a_gripper_fault_clearing_while_the_stream_is_stale_keeps_the_hold_and_the_stop(
    builtin_rig: Rig,
) -> None:
    rig = builtin_rig
    b = active(rig)
    rig.server.inject_fault(0x08)
    b.read()
    assert rig.control.calls[-1][0] == "stopL"
    assert rig.emulator is not None
    rig.emulator.close()  # and the sensors fall silent
    read_until(b, lambda h: {"tactile_stale:left", "tactile_stale:right"} <= set(h["interlock"]))
    rig.server.inject_fault(0)  # the fault clears while the stream is still stale
    b.read()
    n = len(rig.server.sets())
    b.write(Command(GripperRequest(150, 50, 10), ArmMotion("moveL", (0.45, 0.0, 0.25, math.pi, 0, 0))))
    assert len(rig.server.sets()) == n  # no move on stale data
    assert rig.control.calls[-1][0] == "stopL"  # and the arm stays stopped
    h = b.health()
    assert h["gripper_fault"] == 0 and "gripper_fault" not in h["interlock"]
    assert {"tactile_stale:left", "tactile_stale:right"} <= set(h["interlock"])
    assert h["holding"] and h["gripper_mode"] == "frozen" and h["arm_stopped"]
    rig.start_emulator(first_index=100_000, init_frames=0)
    h = read_until(b, lambda h: h["interlock"] == [])
    assert not h["holding"] and not h["arm_stopped"]
    b.write(
        Command(GripperRequest(150, 50, 10), ArmMotion("moveL", (0.45, 0.0, 0.25, math.pi, 0, 0), speed=0.05))
    )
    assert rig.server.sets()[-1].startswith("SET POS") and rig.control.calls[-1][0] == "moveL"


def test_the_stream_returning_does_not_resume_an_arm_that_a_lost_gripper_stopped(builtin_rig: Rig) -> None:
    rig = builtin_rig
    b = active(rig)
    rig.server.close()  # the gripper's server is gone: every reconnect fails
    b.read()
    assert rig.control.calls[-1][0] == "stopL"
    assert rig.emulator is not None
    rig.emulator.close()
    read_until(b, lambda h: {"tactile_stale:left", "tactile_stale:right"} <= set(h["interlock"]))
    rig.start_emulator(first_index=100_000, init_frames=0)  # the frames come back, the gripper does not
    read_until(b, lambda h: h["interlock"] == ["gripper_lost"])
    n_calls = len(rig.control.calls)
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.25, math.pi, 0, 0), speed=0.05)))
    assert len(rig.control.calls) == n_calls and b.health()["counters"]["arm_refused"] == 1
    h = b.health()
    assert h["interlock"] == ["gripper_lost"] and h["arm_stopped"] and h["counters"]["interlock_resumes"] == 0


def test_a_gripper_fault_present_at_activation_is_reset_before_anything_moves(builtin_rig: Rig) -> None:
    from twin.real.robotiq_client import RobotiqClient

    rig = builtin_rig
    client = RobotiqClient("127.0.0.1", rig.server.port, timeout_s=0.5)
    client.activate(timeout_s=2.0)  # the gripper is already active (STA 3) ...
    client.close()
    rig.server.inject_fault(0x08)  # ... and reports a fault
    rig.server.lines.clear()
    b = active(rig)
    assert "SET ACT 0" in rig.server.sets() and "SET ACT 1" in rig.server.sets()  # reset, then activated
    o = b.read()
    assert o.gripper.FLT == 0 and b.health()["interlock"] == []
    assert any("gripper fault 0x08" in e and "resetting" in e for e in b.health()["events"])


class StuckFaultServer(RecordingServer):
    """A gripper whose fault outlasts a reset (a hardware fault: power-cycle it)."""

    stuck = 0x0B

    def handle_request(self, line: bytes) -> bytes | None:
        reply = super().handle_request(line)
        self._regs["FLT"] = self.stuck
        return reply


def test_a_gripper_fault_that_outlasts_the_reset_refuses_the_activation(builtin_rig: Rig) -> None:
    rig = builtin_rig
    server = StuckFaultServer(KinematicGripperModel(), port=0, activation_time_s=0.05)
    try:
        b = rig.backend()
        b.configure(rig.config(gripper={"port": server.port, "activate_timeout_s": 0.5}))
        with pytest.raises(RigConnectionError, match=r"gripper"):
            b.activate()
        assert not any(x.startswith("SET POS") for x in server.sets())  # nothing moved
        assert rig.arms[-1][0] is not None and rig.control.calls == []
    finally:
        server.close()


# ---------------------------------------------------------------------- the watchdog's times, delivered


class FakeTime:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class FakeStream:
    """Both sensors' frames at 30 Hz on a fake clock until ``stop_at``: a wait advances the clock to the
    next frame, or by its whole timeout if none comes (no sockets, no wall time)."""

    def __init__(self, clock: FakeTime, sns: tuple[str, ...], stop_at: float = math.inf) -> None:
        self.clock, self.sns, self.stop_at = clock, sns, stop_at
        self.t0 = clock.now

    def _time(self, k: int) -> float:
        return self.t0 + k / 30.0

    def wait_for_frame(
        self, sn: str, *, timeout_s: float, newer_than_index: int | None = None
    ) -> dict[str, Any]:
        now = self.clock.now
        newest = math.floor((min(now, self.stop_at - 1e-9) - self.t0) * 30.0 + 1e-9)
        if newer_than_index is None or newest > newer_than_index:
            return synthetic_tac3d_frame(sn, index=newest, timestamp_s=newest / 30.0)
        k = newer_than_index + 1
        if self._time(k) <= now + timeout_s and self._time(k) < self.stop_at:
            self.clock.now = max(now, self._time(k))
            return synthetic_tac3d_frame(sn, index=k, timestamp_s=k / 30.0)
        self.clock.now = now + max(timeout_s, 0.0)
        raise SensorTimeoutError(f"no frame from {sn} within {timeout_s} s")

    def calibrate(self, sn: str) -> None:
        pass

    def frame_age_s(self, sn: str) -> float:
        return 0.0

    def close(self) -> None:
        pass


@pytest.mark.parametrize("frame_timeout_s, stale_s, stop_s", [(0.1, 0.2, 0.5), (0.3, 0.3, 0.35)])
def test_the_hold_and_the_stop_come_when_configured_after_the_last_fresh_frame(
    builtin_rig: Rig, frame_timeout_s: float, stale_s: float, stop_s: float
) -> None:
    """The runner's real-time loop at 30 Hz on a fake clock: the sensors fall silent, and the hold and
    the arm stop come within one control period of the configured times, whatever the read's own timeout
    (the second case's timeout of 0.3 s would have put the stop at 0.6 s if the read waited it out)."""
    rig = builtin_rig
    clock = FakeTime()
    stream = FakeStream(clock, SNS)
    b = rig.backend(source_factory=lambda kind, **opts: stream, clock=clock)
    b.configure(rig.config(tactile={"frame_timeout_s": frame_timeout_s},
                           watchdog={"stale_frame_s": stale_s, "arm_stop_after_s": stop_s}))  # fmt: skip
    b.activate()
    b.write(Command(arm=ArmMotion("moveL", (0.45, 0.0, 0.2, math.pi, 0, 0), speed=0.05)))
    period = 1 / 30
    stream.stop_at = clock.now + 0.5
    last_fresh, held_at, stopped_at, ticks = None, None, None, []
    next_tick = clock.now
    while stopped_at is None and len(ticks) < 200:
        o = b.read()
        h = b.health()
        if any(o.tactile_fresh):
            last_fresh = clock.now
        ticks.append(clock.now)
        if h["holding"] and held_at is None:
            held_at = (clock.now, len(ticks))
        if h["arm_stopped"] and stopped_at is None:
            stopped_at = (clock.now, len(ticks))
        next_tick += period
        clock.now = max(clock.now, next_tick)  # the runner's real-time pacing
    assert last_fresh is not None and held_at is not None and stopped_at is not None
    assert stale_s <= held_at[0] - last_fresh <= stale_s + period
    assert stop_s <= stopped_at[0] - last_fresh <= stop_s + period
    assert rig.control.calls[-1][0] == "stopL"
    last_tick = ticks.index(last_fresh) + 1
    # in control ticks: a tick a period while the reads wait at most a period, else as the timeout allows
    assert held_at[1] - last_tick <= math.ceil(stale_s / min(period, frame_timeout_s)) + 1
    assert stopped_at[1] - held_at[1] <= math.ceil((stop_s - stale_s) / min(period, frame_timeout_s)) + 1
