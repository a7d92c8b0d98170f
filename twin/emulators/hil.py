"""Hardware in the loop: the PyBullet twin behind the real rig's wire protocols, for the real backend.

:func:`start_emulators` builds a twin (the ``sim`` backend, looked up by name in the registry so this module
does not import ``twin.sim``) in ``read_advances: "none"`` mode and serves it:

* a Tac3D UDP stream (:class:`~twin.emulators.tac3d_emulator.Tac3DEmulator`: the vendor's datagram format and
  1400-byte fragments, ``InitializeProgress`` at start-up, ``$C`` handling) of the twin's pad frames. The
  emulator's 30 Hz send clock is the twin's clock: before each frame goes out the twin is stepped by one
  frame period, so every datagram carries a new twin frame and the twin runs in wall-clock time;
* a Robotiq URCap socket server (:class:`~twin.emulators.robotiq_server.RobotiqSocketServer`) whose
  gripper model drives the twin's gripper servo (ack and GET replies, PRE/OBJ/STA, faults);
* the arm, by ``arm_wire``: ``"rtde"``, a UR controller
  (:class:`~twin.emulators.ur_controller.URControllerEmulator`: RTDE, the script ports and the dashboard
  server) that ur_rtde itself connects to; or ``"adapter"``, ur_rtde-shaped Python adapters
  (:mod:`twin.emulators.twin_adapters`) that the real backend calls directly, for tests that run without
  ur_rtde or in one process.

With ``"rtde"`` the controller runs in a process of its own (:mod:`twin.emulators.ur_process`) and drives the
twin's arm in this one; the backend, with ur_rtde, may run in this process.

:class:`~twin.real.backend.HilRealBackend` ("hil") is the real backend plus ``ground_truth()`` from the twin.
"""

from __future__ import annotations

import logging
import socket
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from twin.backend import Observation, make_backend
from twin.emulators.robotiq_server import RobotiqSocketServer, check_listen_port
from twin.emulators.tac3d_emulator import Tac3DEmulator, check_target_port
from twin.emulators.twin_adapters import TwinArmControl, TwinArmReceive, twin_arm_factory
from twin.emulators.ur_controller import ArmSnapshot, SnapshotArm
from twin.emulators.ur_process import ControllerProcess
from twin.errors import TwinError, brief

__all__ = [
    "ARM_WIRES",
    "Emulators",
    "TwinArmDrive",
    "TwinGripperModel",
    "check_emulator_ports",
    "free_ports",
    "start_emulators",
]

#: how the emulators serve the arm (see the module docstring)
ARM_WIRES = ("rtde", "adapter")

logger = logging.getLogger(__name__)


def free_ports(n: int, *, kind: int = socket.SOCK_DGRAM, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct ports the OS calls free right now (bound and released at once; fine on loopback)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, kind)
            s.bind((host, 0))
            socks.append(s)
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


def check_emulator_ports(tac3d_ports: Sequence[object] | None, robotiq_port: object) -> list[int] | None:
    """The Tac3D receiver ports (each 1..65535; None stays None: pick free ones) after checking them and
    the Robotiq server port (0..65535, 0 any free one), so a bad port fails before anything starts;
    :class:`~twin.errors.TwinError` with one line otherwise."""
    check_listen_port(robotiq_port)
    if tac3d_ports is None:
        return None
    try:
        ports = list(tac3d_ports) if not isinstance(tac3d_ports, (str, bytes)) else None
    except TypeError:
        ports = None
    if ports is None:
        raise TwinError(f"Tac3D receiver ports must be a list of ports, got {brief(tac3d_ports)}")
    names = ("left", "right") if len(ports) == 2 else [f"#{i + 1}" for i in range(len(ports))]
    return [check_target_port(p, f"Tac3D receiver port ({n})") for n, p in zip(names, ports, strict=True)]


class TwinGripperModel:
    """The Robotiq server's gripper model over the twin's gripper servo (``request(pos, spe, force)``,
    ``position_register``, ``obj``, ``velocity_mm_s``)."""

    def __init__(self, sim: Any, lock: threading.RLock) -> None:
        self._sim = sim
        self._lock = lock

    def command(self, pos: int, speed: int, force: int) -> None:
        with self._lock:
            self._sim.servo.request(int(pos), int(speed), int(force))

    def state(self) -> tuple[int, int, bool]:
        with self._lock:
            s = self._sim.servo
            return int(s.position_register), int(s.obj), bool(s.velocity_mm_s != 0.0)


class TwinArmDrive(SnapshotArm):
    """The UR controller emulator's arm over the twin's arm (``sim.tcp``, a
    :class:`~twin.sim.kinematics.TcpTrajectory`): the script's motions, and a snapshot the controller
    cycle reads without the twin's lock (refreshed after every twin step and command, and handed to
    ``on_snapshot``, the controller process's link, if set). The joint angles are the trajectory's, the
    joint speeds their change between two twin steps. While a contact is watched (moveUntilContact) the
    snapshot carries the gripper's clearance to the table or the object; a part that already touched when
    the watch began counts only once it has come free."""

    def __init__(self, sim: Any, lock: threading.RLock) -> None:
        self._sim = sim
        self._lock = lock
        self.on_snapshot: Callable[[ArmSnapshot], None] | None = None
        self._q: tuple[float, ...] = tuple(float(x) for x in sim.tcp.joints())
        self._qd: tuple[float, ...] = (0.0,) * 6
        self._q_time = -1.0
        self._watch: list[bool] | None = None  # per part and body: counts for the contact
        self._snap = ArmSnapshot((0.0,) * 6, (0.0,) * 6, self._q, self._qd, False)
        self.refresh()

    def refresh(self, obs: Observation | None = None) -> None:
        """Take a new snapshot (``obs``: a new twin step's observation; the joint speeds change then)."""
        with self._lock:
            tcp = self._sim.tcp
            q = tuple(float(x) for x in tcp.joints())
            t = float(self._sim.time_s)
            if obs is not None:
                if tcp.joint_driven:
                    self._qd = tuple(float(x) for x in tcp.qd)
                elif self._q_time >= 0 and t > self._q_time:
                    self._qd = tuple((a - b) / (t - self._q_time) for a, b in zip(q, self._q, strict=True))
                if tcp.mode == "idle":
                    self._qd = (0.0,) * 6
                self._q_time = t
            self._q = q
            gap = float("inf")
            if self._watch is not None:
                gaps = self._sim.tool_clearances_m()
                self._watch = [w or g > 0.0 for w, g in zip(self._watch, gaps, strict=True)]
                gap = min([g for w, g in zip(self._watch, gaps, strict=True) if w], default=float("inf"))
            self._snap = ArmSnapshot(tcp.pose(), tcp.twist(), self._q, self._qd, tcp.mode != "idle", gap)
            if self.on_snapshot is not None:
                self.on_snapshot(self._snap)

    def snapshot(self) -> ArmSnapshot:
        return self._snap

    def moving(self) -> bool:
        return self._snap.moving

    def _apply(self, motion: Callable[..., None], *args: Any) -> None:
        with self._lock:
            motion(*args)
            self.refresh()

    def move_l(self, pose: Sequence[float], speed: float, acceleration: float) -> None:
        self._apply(self._sim.tcp.move_l, tuple(pose), speed, acceleration)

    def speed_l(self, xd: Sequence[float], acceleration: float) -> None:
        self._apply(self._sim.tcp.speed_l, tuple(xd), acceleration, 0.0)  # until the next command

    def stop(self, deceleration: float) -> None:
        self._apply(self._sim.tcp.stop, deceleration)

    def move_j(self, q: Sequence[float], speed: float, acceleration: float) -> None:
        self._apply(self._sim.tcp.move_j, tuple(q), speed, acceleration)

    def speed_j(self, qd: Sequence[float], acceleration: float) -> None:
        self._apply(self._sim.tcp.speed_j, tuple(qd), acceleration)

    def servo_j(self, q: Sequence[float], gain: float) -> None:
        self._apply(self._sim.tcp.servo_j, tuple(q), gain)

    def stop_j(self, deceleration: float) -> None:
        self._apply(self._sim.tcp.stop_j, deceleration)

    def watch_contact(self, on: bool) -> None:
        with self._lock:
            self._watch = [g > 0.0 for g in self._sim.tool_clearances_m()] if on else None
            self.refresh()


class Emulators:
    """The twin and its three faces (Tac3D stream, Robotiq server, arm adapters); see the module docstring.

    ``sim_config``: the ``sim`` backend's config (``read_advances`` is forced to ``"none"``). ``tac3d_ports``:
    the receivers' UDP ports (left, right) on ``host``; ``robotiq_port`` 0 = ephemeral (see
    :attr:`robotiq_port`). ``zero_on_calibrate``: whether ``$C`` re-zeroes the stream (the twin's pads have
    no drift to remove, so by default ``$C`` is counted and answered but bakes no frame's noise in).
    ``robotiq_options``: more keyword arguments of the Robotiq server (``max_connections``,
    ``idle_timeout_s``, ``evict_idle_s``). ``tac3d_sns``: the SNs the sensors send under (left, right;
    default the twin's). ``arm_wire``: ``"rtde"`` serves a UR controller on ``ur_host``
    (default ``host``; ur_rtde needs its standard ports there) in a process of its own, with ``ur_options``
    (keyword arguments of :class:`~twin.emulators.ur_controller.URControllerEmulator`), ``"adapter"`` the
    Python adapters (:attr:`arm_factory`). Ports are checked before the twin is built; a bad port or a bind
    failure raises :class:`~twin.errors.TwinError`. :attr:`failure` says if a server thread stopped.
    """

    def __init__(
        self,
        sim_config: Mapping[str, Any],
        *,
        tac3d_ports: Sequence[int],
        robotiq_port: int = 0,
        host: str = "127.0.0.1",
        init_frames: int = 10,
        zero_on_calibrate: bool = False,
        activation_time_s: float = 0.1,
        serve_tactile: bool = True,
        robotiq_options: Mapping[str, Any] | None = None,
        arm_wire: str = "adapter",
        ur_host: str | None = None,
        ur_options: Mapping[str, Any] | None = None,
        tac3d_sns: Sequence[str] | None = None,
    ) -> None:
        tac3d_ports = check_emulator_ports(tac3d_ports, robotiq_port) or []
        if arm_wire not in ARM_WIRES:
            raise TwinError(f"arm_wire must be one of {', '.join(ARM_WIRES)}, got {brief(arm_wire)}")
        self.arm_wire = arm_wire
        self.lock = threading.RLock()
        cfg = dict(sim_config)
        cfg["read_advances"] = "none"
        cfg["gui"] = False
        self.sim: Any = make_backend("sim")
        self._sim_config = dict(cfg)
        self.sim.configure(cfg)
        self.sim.activate()
        self.frame_period_s = 1.0 / float(getattr(self.sim, "frame_hz", 30.0))
        self._obs: Observation = self.sim.read()
        self.sensors: tuple[str, ...] = tuple(str(f["SN"]) for f in self._obs.tactile)
        if tac3d_sns is not None:  # the SNs served on the wire (the left pad's first)
            sns = tuple(str(x) for x in tac3d_sns)
            if len(sns) != len(self.sensors) or len(set(sns)) != len(sns) or not all(sns):
                raise TwinError(
                    f"tac3d_sns: {len(self.sensors)} distinct SNs (left, right), got {brief(sns)}"
                )
            self.sensors = sns
        if len(tac3d_ports) != len(self.sensors):
            raise ValueError(
                f"tac3d_ports needs {len(self.sensors)} ports (left, right), got {brief(tac3d_ports)}"
            )
        self.host = host
        self.tac3d_ports = tuple(int(p) for p in tac3d_ports)
        self.frames_served = 0
        self._closed = False
        self.robotiq: RobotiqSocketServer | None = None
        self.tac3d: Tac3DEmulator | None = None
        self.ur: ControllerProcess | None = None
        #: the controller's view of the twin's arm (with the arm on its wire only)
        self.arm_drive: TwinArmDrive | None = None
        self.ur_host = ur_host or host
        try:
            if arm_wire == "rtde":
                self.arm_drive = TwinArmDrive(self.sim, self.lock)
                options = dict(ur_options or {})
                self.ur = ControllerProcess(self.arm_drive, self.lock, host=self.ur_host, **options)
                self.arm_drive.on_snapshot = self.ur.publish
            self.robotiq = RobotiqSocketServer(
                TwinGripperModel(self.sim, self.lock),
                host=host,
                port=robotiq_port,
                activation_time_s=activation_time_s,
                **dict(robotiq_options or {}),
            )
            self._tac3d_options: dict[str, Any] = {
                "init_frames": init_frames,
                "zero_on_calibrate": zero_on_calibrate,
            }
            if serve_tactile:
                self.serve_tactile()
        except BaseException:
            self.close()
            raise
        #: the real backend's arm factory: None (ur_rtde itself) when the arm is on its wire
        self.arm_factory = (
            None if self.ur is not None else twin_arm_factory(self.sim, self.lock, observe=self.observation)
        )
        logger.info(
            "HIL emulators: Tac3D %s -> %s:%s, Robotiq on %s:%d, arm %s",
            self.sensors,
            host,
            self.tac3d_ports,
            host,
            self.robotiq_port,
            self.wires()["arm"],
        )

    def wires(self) -> dict[str, str]:
        """Which wire each device is served on."""
        arm = (
            f"RTDE {self.ur_host}:{self.ur.ports['rtde']} (ur_rtde), dashboard :{self.ur.ports['dashboard']}"
            if self.ur is not None
            else "Python adapter (ur_rtde-shaped, no wire)"
        )
        return {
            "tactile": f"Tac3D UDP -> {self.host}:{','.join(map(str, self.tac3d_ports))}",
            "gripper": f"Robotiq socket {self.host}:{self.robotiq_port}",
            "arm": arm,
        }

    def serve_tactile(self) -> Tac3DEmulator:
        """Start the Tac3D stream (once). Starting it after the receivers are bound keeps the first frame
        whole: a receiver bound while a frame is half sent counts the half as a lost (timed-out) frame."""
        if self.tac3d is None:
            self.tac3d = Tac3DEmulator(
                self._frame_source,
                targets={sn: (self.host, p) for sn, p in zip(self.sensors, self.tac3d_ports, strict=True)},
                rate_hz=1.0 / self.frame_period_s,
                bind_ip=self.host,
                **self._tac3d_options,
            )
        return self.tac3d

    # -- the twin's clock: one frame period per frame sent ---------------------------------------------
    def _frame_source(self, sn: str) -> Mapping[str, Any]:
        with self.lock:
            if sn == self.sensors[0]:  # the emulator asks for the sensors in order, once per period
                self.sim.step(self.frame_period_s)
                self._obs = self.sim.read()
                if self.arm_drive is not None:
                    self.arm_drive.refresh(self._obs)
                self.frames_served += 1
            frame = self._obs.tactile[self.sensors.index(sn)]
        # the emulator numbers the frames and stamps them with its own clock, like a sensor core
        return {k: v for k, v in frame.items() if k not in ("index", "sendTimestamp", "recvTimestamp")}

    def observation(self) -> Observation:
        """The twin's latest observation (what the adapters report as joint angles)."""
        with self.lock:
            return self._obs

    def ground_truth(self) -> Any:
        with self.lock:
            return self.sim.ground_truth()

    @property
    def failure(self) -> str | None:
        """One line if a background thread (the Tac3D sender, the Robotiq accept loop) stopped on its own,
        else None: whoever serves the emulators polls it so a dead stream does not go unnoticed."""
        for part in (self.tac3d, self.robotiq, self.ur):
            if part is not None and part.failure is not None:
                return part.failure
        return None

    def health(self) -> dict[str, Any]:
        """The frames served and the Tac3D sender's and the Robotiq server's health."""
        return {
            "frames_served": self.frames_served,
            "failure": self.failure,
            "tac3d": self.tac3d.health() if self.tac3d is not None else None,
            "robotiq": self.robotiq.health() if self.robotiq is not None else None,
            "ur": self.ur.health() if self.ur is not None else None,
            "wires": self.wires(),
        }

    @property
    def robotiq_port(self) -> int:
        return self.robotiq.port if self.robotiq is not None else 0

    def arm_adapters(self) -> tuple[TwinArmControl, TwinArmReceive]:
        if self.arm_factory is None:
            raise TwinError("the arm is served over RTDE: connect ur_rtde to it, there are no adapters")
        control, receive = self.arm_factory(self.host)
        assert control is not None
        return control, receive

    def fault(self, name: str, *args: Any) -> Any:
        """Inject a fault of the arm's controller: ``protective_stop``, ``drop_rtde``, ``stop_program``
        or ``late_cycles`` (``duration_s``, ``late_by_s``). :mod:`twin.emulators.faults` has the faults of
        every wire, on a schedule."""
        if self.ur is None:
            raise TwinError("arm faults need the arm on its wire (arm_wire='rtde')")
        if name not in (
            "protective_stop",
            "drop_rtde",
            "stop_program",
            "late_cycles",
            "unlock_protective_stop",
        ):
            raise TwinError(
                f"unknown fault {brief(name)} (protective_stop, drop_rtde, stop_program, late_cycles; "
                "unlock_protective_stop clears one)"
            )
        return self.ur.call(name, *args)

    def rig_config(self, *, source: str = "builtin", **overrides: Any) -> dict[str, Any]:
        """A rig config for the real backend pointing at these emulators (merge ``overrides`` over it)."""
        cfg: dict[str, Any] = {
            "robot_ip": self.ur_host,
            "gripper": {"host": self.host, "port": self.robotiq_port, "timeout_s": 0.2},
            "tactile": {
                "source": source,
                "bind_ip": self.host,
                "zero_on_start": True,
                "sensors": [
                    {"SN": sn, "port": port, "side": side}
                    for sn, port, side in zip(self.sensors, self.tac3d_ports, ("left", "right"), strict=True)
                ],
            },
            "limits": {"force_cap_n": 40.0, "max_speed_m_s": 0.25, "max_acc_m_s2": 1.2},
            "confirm_motion": True,
        }
        for k, v in overrides.items():
            if isinstance(v, Mapping) and isinstance(cfg.get(k), dict):
                cfg[k] = {**cfg[k], **v}
            else:
                cfg[k] = v
        return cfg

    def reset_world(self) -> None:
        """The twin's object back on the table where the scenario puts it, the fingers open and the arm at
        its start (a soak's next grasp): the wires and their servers stay as they are."""
        with self.lock:
            self.sim.deactivate()
            self.sim.configure(dict(self._sim_config))
            self.sim.activate()
            self._obs = self.sim.read()
            if self.arm_drive is not None:
                self.arm_drive.refresh(self._obs)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.tac3d is not None:
            self.tac3d.close()
        if self.robotiq is not None:
            self.robotiq.close()
        if self.ur is not None:
            self.ur.close()
        with self.lock:
            self.sim.close()

    def __enter__(self) -> Emulators:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def start_emulators(
    scenario: Any = "cup_watering",
    *,
    tac3d_ports: Sequence[int] | None = None,
    robotiq_port: int = 0,
    host: str = "127.0.0.1",
    seed: int | None = None,
    sim_config: Mapping[str, Any] | None = None,
    **options: Any,
) -> Emulators:
    """The emulators for a scenario (name, YAML path or :class:`~twin.scenario.Scenario`) or, with
    ``sim_config``, for that twin config. ``tac3d_ports`` None picks two free UDP ports. The ports are
    checked before the scenario is loaded."""
    tac3d_ports = check_emulator_ports(tac3d_ports, robotiq_port)
    if sim_config is None:
        from twin.scenario import Scenario, backend_config, load_scenario

        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        sim_config = backend_config(sc, seed=sc.seed if seed is None else seed, headless=True)
    ports = list(tac3d_ports) if tac3d_ports is not None else free_ports(2, host=host)
    return Emulators(sim_config, tac3d_ports=ports, robotiq_port=robotiq_port, host=host, **options)
