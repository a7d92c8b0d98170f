"""RealBackend: the UR5e + Robotiq 2F-85 + two Tac3D rig behind the backend interface, registered ``"real"``.

* arm: ur_rtde's ``RTDEControlInterface`` / ``RTDEReceiveInterface`` (imported lazily, inside
  :func:`ur_rtde_factory`); any ``arm_factory(robot_ip) -> (control, receive)`` with the same method names
  can stand in (the HIL passes :func:`twin.real.twin_adapters.twin_arm_factory`);
* gripper: the Robotiq URCap socket protocol through :class:`~twin.real.robotiq_client.RobotiqClient`;
* tactile: two Tac3D sensors by SN and UDP port through the built-in receiver or the vendor SDK
  (:func:`~twin.real.tac3d_receiver.make_tac3d_source`), zeroed with ``$C`` at activation.

Config (a rig YAML, see ``configs/rig.example.yaml``; unknown keys raise :class:`TwinConfigError`)::

    robot_ip: 192.168.1.10          # UR controller (RTDE 30004; the URCap gripper server runs there too)
    rtde: {frequency_hz: 500}       # RTDE rate; -1 = the controller's default
    gripper: {host: null, port: 63352, timeout_s: 1.0, activate_timeout_s: 10.0}   # host null = robot_ip
    tactile:
      source: builtin               # builtin | vendor (PyTac3D, the hardware extra)
      bind_ip: 0.0.0.0              # where the sensor cores send (Tac3D -i <this host> -p <port>)
      zero_on_start: true           # $C per sensor at activate; nothing may touch the pads then
      first_frame_timeout_s: 3.0    # activate refuses if a sensor sends nothing within this
      frame_timeout_s: 0.1          # read() waits at most this for the next frame
      sensors: [{SN: AD2-0065L, port: 9988, side: left}, {SN: AD2-0066R, port: 9989, side: right}]
    limits:
      max_speed_m_s: 0.25           # moveL/servoL speed and speedL linear speed are clamped to this
      max_acc_m_s2: 1.2             # and accelerations to this
      force_cap_n: 40.0             # FOR is clamped to force_to_register(force_cap_n)
      max_gripper_step_counts: 20   # POS moves at most this many counts per tick from the last one sent
      max_servo_step_m: 0.01        # a servoL target farther than this from the actual TCP is refused
      max_speed_time_s: 0.5         # speedL's time is clamped to this (0 = until the next command)
      workspace: {x_m: [0.2, 0.8], y_m: [-0.5, 0.5], z_m: [0.0, 0.6]}   # TCP targets outside are refused
    watchdog:
      stale_frame_s: 0.2            # no fresh tactile frame for this long: hold the gripper (no new POS)
      arm_stop_after_s: 0.5         # and for this long (>= stale_frame_s): stopL the arm
      stop_acc_m_s2: 2.0            # deceleration of every safety stop
    confirm_motion: false           # must be true (or --i-understand-the-robot-will-move), unless dry_run
    dry_run: false                  # connect and read, never write: write() records the command only
    mirror: false                   # the CLI shows the twin following the real state (TwinMirror)

The keys the CLI's ``backend_config(scenario)`` adds for the twin (``object``, ``seed``, ``frame_hz``,
``gui``, ``gripper_start_width_mm``, ``mu``, ``mass_kg``, ``sensor_noise_n``) are accepted and ignored: a
real rig has its own object, friction and noise.

On a real rig there is no ground truth: ``RealBackend`` has no ``ground_truth``; the HIL's
:class:`HilRealBackend` ("hil") adds it from the emulated twin.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.robotiq_units import force_to_register, position_to_width_mm
from twin.backend import (
    ArmMotion,
    ArmState,
    BackendBase,
    Command,
    GripperState,
    LifecycleState,
    Observation,
    TactileFrame,
    register_backend,
)
from twin.errors import SensorTimeoutError, TwinConfigError, TwinError, brief
from twin.real.errors import GripperError, RigConnectionError
from twin.real.robotiq_client import FAULT_CODES, ROBOTIQ_PORT, RobotiqClient
from twin.real.tac3d_protocol import TAC3D_REQUIRED_FIELDS
from twin.validate import key_names, number

__all__ = ["RIG_KEYS", "TWIN_ONLY_KEYS", "HilRealBackend", "RealBackend", "RigConfig", "ur_rtde_factory"]

logger = logging.getLogger(__name__)

ArmFactory = Callable[[str], tuple[Any, Any]]
SourceFactory = Callable[..., Any]

#: keys ``twin.cli.backend_config`` adds for the twin; accepted and ignored here
TWIN_ONLY_KEYS = frozenset(
    {"object", "seed", "frame_hz", "gui", "gripper_start_width_mm", "mu", "mass_kg", "sensor_noise_n"}
)
RIG_KEYS = frozenset(
    {"robot_ip", "rtde", "gripper", "tactile", "limits", "watchdog", "confirm_motion", "dry_run", "mirror"}
)
_SECTION_KEYS = {
    "rtde": {"frequency_hz"},
    "gripper": {"host", "port", "timeout_s", "activate_timeout_s"},
    "tactile": {"source", "bind_ip", "zero_on_start", "first_frame_timeout_s", "frame_timeout_s", "sensors"},
    "limits": {
        "max_speed_m_s",
        "max_acc_m_s2",
        "force_cap_n",
        "max_gripper_step_counts",
        "max_servo_step_m",
        "max_speed_time_s",
        "workspace",
    },
    "watchdog": {"stale_frame_s", "arm_stop_after_s", "stop_acc_m_s2"},
}
_SIDES = ("left", "right")


def ur_rtde_factory(robot_ip: str, *, frequency_hz: float = -1.0) -> tuple[Any, Any]:
    """ur_rtde's control and receive interfaces for ``robot_ip`` (imported here, lazily)."""
    try:
        import rtde_control
        import rtde_receive
    except ImportError as e:
        raise RigConnectionError(
            f"ur_rtde is not installed ({e}); install the hardware extra: "
            "pip install 'gentle-grasp[hardware]'"
        ) from e
    try:
        receive = rtde_receive.RTDEReceiveInterface(robot_ip, frequency_hz)
        control = rtde_control.RTDEControlInterface(robot_ip, frequency_hz)
    except RuntimeError as e:
        raise RigConnectionError(
            f"cannot connect to the UR controller at {robot_ip} over RTDE (port 30004): {e}; is the arm on, "
            "in Remote Control mode, and the IP right?"
        ) from e
    return control, receive


# --------------------------------------------------------------------------------------------- config


def _section(config: Mapping[str, Any], name: str) -> dict[str, Any]:
    sec = config.get(name, {})
    if sec is None:
        sec = {}
    if not isinstance(sec, Mapping):
        raise TwinConfigError(f"rig config {name}: must be a mapping, got {type(sec).__name__}")
    unknown = set(sec) - _SECTION_KEYS[name]
    if unknown:
        raise TwinConfigError(
            f"unknown rig config key(s) {key_names(f'{name}.{brief(k, quote=False)}' for k in unknown)}; "
            f"known in {name}: {', '.join(sorted(_SECTION_KEYS[name]))}"
        )
    return dict(sec)


#: Plausibility bounds of the rig's numbers, (upper bound, why): a typo such as ``force_cap_n: 1e6``
#: must not silently lift a safety limit to the hardware's maximum. The ranges are the datasheets'
#: (2F-85: 20-235 N grip force; UR5e: 1 m/s typical TCP speed) or a generous multiple of the default.
RIG_BOUNDS: dict[str, tuple[float, str]] = {
    "limits.max_speed_m_s": (1.0, "the UR5e's typical TCP speed"),
    "limits.max_acc_m_s2": (5.0, "about 4x ur_rtde's default tool acceleration of 1.2"),
    "limits.force_cap_n": (235.0, "the 2F-85's grip force range is 20-235 N"),
    "limits.max_servo_step_m": (0.05, "a servoL target is a step of one control tick"),
    "limits.max_speed_time_s": (5.0, "a speedL command lasts one or a few control ticks"),
    "watchdog.stale_frame_s": (2.0, "the sensors send 30 frames a second"),
    "watchdog.arm_stop_after_s": (5.0, "the arm must stop soon after the sensors fall silent"),
    "watchdog.stop_acc_m_s2": (10.0, "ur_rtde's stopL deceleration"),
    "gripper.timeout_s": (30.0, "a reply of the URCap server takes milliseconds"),
    "gripper.activate_timeout_s": (60.0, "activation takes a few seconds"),
    "tactile.first_frame_timeout_s": (60.0, "a running sensor sends 30 frames a second"),
    "tactile.frame_timeout_s": (2.0, "a running sensor sends 30 frames a second"),
}
#: the lower bound of the gripper force cap: FOR 0 is the 2F-85's least force, 20 N
MIN_FORCE_CAP_N = 20.0
#: every workspace coordinate lies within this distance of the base (the UR5e reaches 0.85 m)
MAX_WORKSPACE_M = 1.0


def _number(
    sec: Mapping[str, Any], key: str, default: float, what: str, *, lo: float = 0.0, strict: bool = True
) -> float:
    hi, why = RIG_BOUNDS.get(f"{what}.{key}", (None, ""))
    return number(
        sec.get(key, default), f"rig config {what}.{key}:", minimum=lo, strict=strict, maximum=hi, why=why
    )


def _bool(config: Mapping[str, Any], key: str, default: bool, what: str = "") -> bool:
    v = config.get(key, default)
    if not isinstance(v, bool):
        raise TwinConfigError(f"rig config {what}{key}: must be true or false, got {brief(v)}")
    return v


@dataclass(frozen=True, slots=True)
class SensorSpec:
    sn: str
    port: int
    side: str


@dataclass(frozen=True, slots=True)
class RigConfig:
    """The validated rig YAML (units in the key names)."""

    robot_ip: str
    rtde_frequency_hz: float
    gripper_host: str
    gripper_port: int
    gripper_timeout_s: float
    gripper_activate_timeout_s: float
    tactile_source: str
    bind_ip: str
    zero_on_start: bool
    first_frame_timeout_s: float
    frame_timeout_s: float
    sensors: tuple[SensorSpec, ...]
    max_speed_m_s: float
    max_acc_m_s2: float
    force_cap_n: float
    max_gripper_step_counts: int
    max_servo_step_m: float
    max_speed_time_s: float
    workspace: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]
    stale_frame_s: float
    arm_stop_after_s: float
    stop_acc_m_s2: float
    confirm_motion: bool
    dry_run: bool
    mirror: bool

    @classmethod
    def parse(cls, config: Mapping[str, Any]) -> RigConfig:
        unknown = set(config) - RIG_KEYS - TWIN_ONLY_KEYS
        if unknown:
            raise TwinConfigError(
                f"unknown rig config key(s) {key_names(unknown)}; known: "
                f"{', '.join(sorted(RIG_KEYS))} (and the twin's {', '.join(sorted(TWIN_ONLY_KEYS))}, ignored)"
            )
        ip = config.get("robot_ip")
        if not isinstance(ip, str) or not ip:
            raise TwinConfigError(
                f"rig config robot_ip: required, the UR controller's address; got {brief(ip)}"
            )
        rtde = _section(config, "rtde")
        freq = rtde.get("frequency_hz", -1.0)
        if isinstance(freq, bool) or not isinstance(freq, int | float) or not (freq == -1 or 0 < freq <= 500):
            raise TwinConfigError(
                f"rig config rtde.frequency_hz: must be in (0, 500] (the e-Series' RTDE rate) or -1, "
                f"got {brief(freq)}"
            )
        g = _section(config, "gripper")
        host = g.get("host") or ip
        if not isinstance(host, str):
            raise TwinConfigError(f"rig config gripper.host: must be a string, got {brief(host)}")
        port = g.get("port", ROBOTIQ_PORT)
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            raise TwinConfigError(f"rig config gripper.port: must be a TCP port number, got {brief(port)}")
        t = _section(config, "tactile")
        source = t.get("source", "builtin")
        if source not in ("builtin", "vendor"):
            raise TwinConfigError(
                f"rig config tactile.source: must be one of builtin, vendor; got {brief(source)}"
            )
        sensors_raw = t.get("sensors")
        if not isinstance(sensors_raw, list) or len(sensors_raw) != 2:
            raise TwinConfigError(
                "rig config tactile.sensors: required, a list of two {SN, port, side} (side left and right)"
            )
        sensors = []
        for i, s in enumerate(sensors_raw):
            if not isinstance(s, Mapping) or set(s) - {"SN", "port", "side"}:
                extra = key_names(set(s) - {"SN", "port", "side"}) if isinstance(s, Mapping) else brief(s)
                raise TwinConfigError(
                    f"rig config tactile.sensors[{i}]: needs exactly SN, port, side; unknown: {extra}"
                )
            sn, sport, side = s.get("SN"), s.get("port"), s.get("side")
            if not isinstance(sn, str) or not sn:
                raise TwinConfigError(
                    f"rig config tactile.sensors[{i}].SN: a non-empty string (quote it: '0001'), "
                    f"got {brief(sn)}"
                )
            if isinstance(sport, bool) or not isinstance(sport, int) or not 0 <= sport <= 65535:
                raise TwinConfigError(f"rig config tactile.sensors[{i}].port: a UDP port, got {brief(sport)}")
            if side not in _SIDES:
                raise TwinConfigError(
                    f"rig config tactile.sensors[{i}].side: left or right, got {brief(side)}"
                )
            sensors.append(SensorSpec(sn, sport, side))
        if {s.side for s in sensors} != set(_SIDES) or sensors[0].sn == sensors[1].sn:
            raise TwinConfigError("rig config tactile.sensors: one left and one right sensor, distinct SNs")
        sensors.sort(key=lambda s: _SIDES.index(s.side))
        lim = _section(config, "limits")
        ws = lim.get("workspace", {"x_m": [0.2, 0.8], "y_m": [-0.5, 0.5], "z_m": [0.0, 0.6]})
        if not isinstance(ws, Mapping) or set(ws) != {"x_m", "y_m", "z_m"}:
            raise TwinConfigError(
                "rig config limits.workspace: a mapping of x_m, y_m, z_m: [min, max] (m, "
                f"robot base frame); got {brief(ws)}"
            )
        box = []
        for axis in ("x_m", "y_m", "z_m"):
            lo_hi = ws[axis]
            if (
                not isinstance(lo_hi, list | tuple)
                or len(lo_hi) != 2
                or not all(
                    isinstance(v, int | float) and not isinstance(v, bool) and abs(v) <= MAX_WORKSPACE_M
                    for v in lo_hi
                )
                or not lo_hi[0] < lo_hi[1]
            ):
                raise TwinConfigError(
                    f"rig config limits.workspace.{axis}: [min, max] in m with min < max, each within "
                    f"+-{MAX_WORKSPACE_M} m of the base (the UR5e reaches 0.85 m), got {brief(lo_hi)}"
                )
            box.append((float(lo_hi[0]), float(lo_hi[1])))
        steps = lim.get("max_gripper_step_counts", 20)
        if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= 255:
            raise TwinConfigError(
                f"rig config limits.max_gripper_step_counts: an int in 1..255, got {brief(steps)}"
            )
        wd = _section(config, "watchdog")
        stale = _number(wd, "stale_frame_s", 0.2, "watchdog")
        arm_stop = _number(wd, "arm_stop_after_s", 0.5, "watchdog")
        if arm_stop < stale:
            raise TwinConfigError(
                f"rig config watchdog.arm_stop_after_s ({arm_stop}) must be >= "
                f"watchdog.stale_frame_s ({stale})"
            )
        cap = _number(lim, "force_cap_n", 40.0, "limits", lo=MIN_FORCE_CAP_N, strict=False)
        return cls(
            robot_ip=ip,
            rtde_frequency_hz=float(freq),
            gripper_host=host,
            gripper_port=port,
            gripper_timeout_s=_number(g, "timeout_s", 1.0, "gripper"),
            gripper_activate_timeout_s=_number(g, "activate_timeout_s", 10.0, "gripper"),
            tactile_source=source,
            bind_ip=str(t.get("bind_ip", "0.0.0.0")),
            zero_on_start=_bool(t, "zero_on_start", True, "tactile."),
            first_frame_timeout_s=_number(t, "first_frame_timeout_s", 3.0, "tactile"),
            frame_timeout_s=_number(t, "frame_timeout_s", 0.1, "tactile"),
            sensors=tuple(sensors),
            max_speed_m_s=_number(lim, "max_speed_m_s", 0.25, "limits"),
            max_acc_m_s2=_number(lim, "max_acc_m_s2", 1.2, "limits"),
            force_cap_n=cap,
            max_gripper_step_counts=steps,
            max_servo_step_m=_number(lim, "max_servo_step_m", 0.01, "limits"),
            max_speed_time_s=_number(lim, "max_speed_time_s", 0.5, "limits"),
            workspace=(box[0], box[1], box[2]),
            stale_frame_s=stale,
            arm_stop_after_s=arm_stop,
            stop_acc_m_s2=_number(wd, "stop_acc_m_s2", 2.0, "watchdog"),
            confirm_motion=_bool(config, "confirm_motion", False),
            dry_run=_bool(config, "dry_run", False),
            mirror=_bool(config, "mirror", False),
        )


# -------------------------------------------------------------------------------------------- backend

_ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
#: ur_rtde ``getRobotMode()`` of a powered arm running its program
_ROBOT_MODE_RUNNING = 7
#: ``getSafetyMode()`` values the arm may move in (1 normal, 2 reduced), and the names of the others
_SAFETY_MODES_OK = (1, 2)
_SAFETY_MODE_NAMES = {
    3: "protective stop", 4: "recovery", 5: "safeguard stop", 6: "system emergency stop",
    7: "robot emergency stop", 8: "violation", 9: "fault", 10: "validate joint id",
    11: "undefined safety mode", 12: "automatic mode safeguard stop", 13: "three-position enabling stop",
}  # fmt: skip


def _finite_frame(frame: Mapping[str, Any]) -> bool:
    try:
        return all(np.isfinite(np.asarray(frame[k], dtype=np.float64)).all() for k in TAC3D_REQUIRED_FIELDS)
    except (KeyError, TypeError, ValueError):
        return False


class RealBackend(BackendBase):
    """The real rig. ``arm_factory(robot_ip) -> (control, receive)`` defaults to ur_rtde;
    ``source_factory(kind, **options)`` to :func:`~twin.real.tac3d_receiver.make_tac3d_source`;
    ``confirm_motion`` (the CLI's ``--i-understand-the-robot-will-move``) overrides the YAML's when True."""

    def __init__(
        self,
        name: str = "real",
        *,
        arm_factory: ArmFactory | None = None,
        source_factory: SourceFactory | None = None,
        confirm_motion: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(name=name, state=LifecycleState.UNCONFIGURED)
        self._arm_factory = arm_factory
        self._source_factory = source_factory
        self._confirm_override = bool(confirm_motion)
        self._clock = clock
        self.rig: RigConfig | None = None
        self._sources: dict[int, Any] = {}
        self._gripper: RobotiqClient | None = None
        self._control: Any = None
        self._receive: Any = None
        self.dry_run_commands: list[Command] = []  #: what write() would have sent, in dry-run mode
        self._reset_state()

    # -- bookkeeping ---------------------------------------------------------------------------------
    def _reset_state(self) -> None:
        self.counters: dict[str, int] = dict.fromkeys(
            (
                "reads",
                "writes",
                "tactile_frames",
                "tactile_read_timeouts",
                "tactile_invalid_frames",
                "tactile_zeroed",
                "watchdog_holds",
                "watchdog_arm_stops",
                "watchdog_resumes",
                "gripper_moves",
                "gripper_moves_skipped",
                "gripper_force_capped",
                "gripper_step_limited",
                "gripper_held_writes",
                "gripper_disconnects",
                "gripper_reconnects",
                "gripper_errors",
                "gripper_faults",
                "arm_commands",
                "arm_clamped",
                "arm_refused",
                "arm_disconnects",
                "arm_reconnects",
                "arm_errors",
                "arm_writes_dropped",
                "safety_stops",
                "arm_safety_halts",
                "arm_motion_rejected",
                "dry_run_commands",
            ),
            0,
        )
        self.events: list[tuple[float, str]] = []
        self._t0 = self._clock()
        self._last_index: list[int | None] = [None, None]
        self._last_fresh_s: list[float] = [self._t0, self._t0]
        self._frames: list[TactileFrame | None] = [None, None]
        self._gripper_state = GripperState(
            POS=0, PRE=0, OBJ=0, STA=0, FLT=0, width_mm=position_to_width_mm(0)
        )
        self._arm_state = ArmState(_ZERO6, _ZERO6, _ZERO6, 0.0)
        self._last_sent: tuple[int, int, int] | None = None
        self._last_pos: int | None = None
        self._hold = False
        self._arm_stopped = False
        # the robot controller itself halted the arm (protective stop, e-stop, not running):
        # latched until the next activate, since the scenario's motion is void after it
        self._arm_halted: str | None = None
        self._arm_safety_mode: int | None = None
        self._arm_robot_mode: int | None = None
        self._fault = 0
        self._gripper_ok = False
        self._gripper_retry_s = 0.0
        self._gripper_backoff_s = 0.1
        self._arm_ok = False
        self._arm_retry_s = 0.0
        self._arm_backoff_s = 0.1
        self.dry_run_commands = []

    def _event(self, what: str, *, level: int = logging.WARNING) -> None:
        t = self._clock() - self._t0
        self.events.append((t, what))
        del self.events[:-500]
        logger.log(level, "%s: %s", self.name, what)

    @property
    def _cfg(self) -> RigConfig:
        if self.rig is None:
            raise TwinError(f"{self.name}: not configured")
        return self.rig

    # -- lifecycle -----------------------------------------------------------------------------------
    def _on_configure(self, config: dict[str, Any]) -> None:
        rig = RigConfig.parse(config)
        if not (rig.confirm_motion or self._confirm_override or rig.dry_run):
            raise TwinConfigError(
                "rig config confirm_motion is false: the real robot will move. Set confirm_motion: true in "
                "the rig YAML or pass --i-understand-the-robot-will-move (or dry_run: true to only read)"
            )
        self._disconnect_all()
        self.rig = rig
        self._reset_state()
        try:
            self._connect_tactile(rig)
            self._connect_gripper(rig)
            self._connect_arm(rig)
        except BaseException:
            self._disconnect_all()
            raise
        logger.info(
            "%s: connected (arm %s, gripper %s:%d, tactile %s on %s)%s",
            self.name,
            rig.robot_ip,
            rig.gripper_host,
            rig.gripper_port,
            rig.tactile_source,
            ", ".join(f"{s.sn}@{s.port}" for s in rig.sensors),
            " [dry run]" if rig.dry_run else "",
        )

    def _connect_tactile(self, rig: RigConfig) -> None:
        factory = self._source_factory
        if factory is None:
            from twin.real.tac3d_receiver import make_tac3d_source

            factory = make_tac3d_source
        by_port: dict[int, list[str]] = {}
        for s in rig.sensors:
            by_port.setdefault(s.port, []).append(s.sn)
        for port, sns in by_port.items():
            opts: dict[str, Any] = {"port": port, "sensors": sns}
            opts["bind_ip"] = (
                rig.bind_ip
                if rig.tactile_source == "builtin"
                else ("" if rig.bind_ip in ("0.0.0.0", "") else rig.bind_ip)
            )
            try:
                self._sources[port] = factory(rig.tactile_source, **opts)
            except OSError as e:
                raise RigConnectionError(
                    f"cannot receive Tac3D frames of {', '.join(sns)} on UDP {rig.bind_ip}:{port}: {e}"
                ) from e

    def _source(self, i: int) -> Any:
        return self._sources[self._cfg.sensors[i].port]

    def _connect_gripper(self, rig: RigConfig) -> None:
        try:
            self._gripper = RobotiqClient(rig.gripper_host, rig.gripper_port, timeout_s=rig.gripper_timeout_s)
        except GripperError as e:
            raise RigConnectionError(str(e)) from e
        self._gripper_ok = True

    def _connect_arm(self, rig: RigConfig) -> None:
        if self._arm_factory is not None:
            try:
                self._control, self._receive = self._arm_factory(rig.robot_ip)
            except RuntimeError as e:
                raise RigConnectionError(f"cannot connect to the arm at {rig.robot_ip}: {e}") from e
        else:
            self._control, self._receive = ur_rtde_factory(rig.robot_ip, frequency_hz=rig.rtde_frequency_hz)
        self._arm_ok = True

    def _on_activate(self) -> None:
        rig = self._cfg
        self._t0 = self._clock()
        # 1. every sensor sends (bounded), 2. zero them while nothing touches, 3. the gripper is active
        for i, s in enumerate(rig.sensors):
            try:
                frame = self._source(i).wait_for_frame(s.sn, timeout_s=rig.first_frame_timeout_s)
            except SensorTimeoutError as e:
                raise SensorTimeoutError(
                    f"{self.name}: no Tac3D frame from {s.side} sensor SN {brief(s.sn)} on UDP port {s.port} "
                    f"within {rig.first_frame_timeout_s} s: is its core running with -i <this host> "
                    f"-p {s.port}? ({e})"
                ) from None
            self._frames[i] = frame
        if rig.zero_on_start and not rig.dry_run:
            for i, s in enumerate(rig.sensors):
                before = self._frames[i]
                self._source(i).calibrate(s.sn)
                self.counters["tactile_zeroed"] += 1
                self._event(f"tactile_zeroed:{s.sn}", level=logging.INFO)
                # the next frames are zeroed; skip the one possibly in flight
                idx = before.get("index") if before is not None else None
                for _ in range(2):
                    try:
                        f = self._source(i).wait_for_frame(
                            s.sn, timeout_s=rig.first_frame_timeout_s, newer_than_index=idx
                        )
                    except SensorTimeoutError as e:
                        raise SensorTimeoutError(
                            f"{self.name}: sensor {brief(s.sn)} (port {s.port}) stopped sending after $C: {e}"
                        ) from None
                    idx = f.get("index")
                    self._frames[i] = f
        elif rig.zero_on_start:
            self._event("dry run: tactile zeroing ($C) skipped", level=logging.INFO)
        self._read_gripper()
        if self._gripper_state.STA != 3:
            if rig.dry_run:
                self._event(f"dry run: gripper not active (STA {self._gripper_state.STA}); not activating it")
            else:
                assert self._gripper is not None
                try:
                    self._gripper.activate(timeout_s=rig.gripper_activate_timeout_s)
                except GripperError as e:
                    raise RigConnectionError(f"{self.name}: gripper activation failed: {e}") from e
                self._read_gripper()
        self._last_pos = self._gripper_state.POS
        self._last_sent = None
        self._arm_halted = None
        self._read_arm()
        if self._arm_halted is not None and not rig.dry_run:
            raise RigConnectionError(
                f"{self.name}: the arm is not ready to move: {self._arm_halted}; clear it on the teach "
                "pendant (or the dashboard server) and activate again"
            )
        now = self._clock()
        self._last_fresh_s = [now, now]
        self._hold = self._arm_stopped = False

    def _on_deactivate(self) -> None:
        if self._cfg.dry_run:
            return
        self._stop_arm("deactivate")

    def _on_close(self) -> None:
        self._disconnect_all()

    def _disconnect_all(self) -> None:
        for src in self._sources.values():
            try:
                src.close()
            except Exception:
                logger.exception("%s: closing a Tac3D source failed", self.name)
        self._sources = {}
        if self._gripper is not None:
            self._gripper.close()
            self._gripper = None
        for iface in (self._control, self._receive):
            if iface is not None and hasattr(iface, "disconnect"):
                try:
                    iface.disconnect()
                except Exception:
                    logger.exception("%s: disconnecting the arm failed", self.name)
        self._control = self._receive = None
        self._gripper_ok = self._arm_ok = False

    # -- read ----------------------------------------------------------------------------------------
    def _on_read(self) -> Observation:
        rig = self._cfg
        self.counters["reads"] += 1
        fresh = self._read_tactile(rig)
        now = self._clock()
        for i, f in enumerate(fresh):
            if f:
                self._last_fresh_s[i] = now
        if self.state is LifecycleState.ACTIVE:
            self._watchdog(now)
        self._read_gripper()
        self._read_arm()
        frames = tuple(f if f is not None else {} for f in self._frames)
        return Observation(
            time_s=now - self._t0,
            tactile=frames,
            gripper=self._gripper_state,
            arm=self._arm_state,
            tactile_fresh=tuple(fresh),
        )

    def _read_tactile(self, rig: RigConfig) -> list[bool]:
        fresh = [False, False]
        deadline = self._clock() + rig.frame_timeout_s
        first = True
        for i, s in enumerate(rig.sensors):
            # wait (bounded) for the first sensor's next frame: the loop paces at the sensor rate; the
            # other sensor's frame of the same instant follows within a few ms
            left = deadline - self._clock() if first else min(0.02, max(0.0, deadline - self._clock()))
            try:
                frame = self._source(i).wait_for_frame(
                    s.sn, timeout_s=max(left, 0.0), newer_than_index=self._last_index[i]
                )
            except SensorTimeoutError:
                self.counters["tactile_read_timeouts"] += 1
                continue
            finally:
                first = False
            if not _finite_frame(frame):  # the vendor SDK passes NaN through; the built-in rejects it
                self.counters["tactile_invalid_frames"] += 1
                self._last_index[i] = frame.get("index")
                self._event(f"tactile_invalid_frame:{s.sn}:index {frame.get('index')}")
                continue
            self._frames[i] = frame
            self._last_index[i] = frame.get("index")
            self.counters["tactile_frames"] += 1
            fresh[i] = True
        return fresh

    def _watchdog(self, now: float) -> None:
        rig = self._cfg
        age = now - min(self._last_fresh_s)
        if age > rig.stale_frame_s:
            if not self._hold:
                self._hold = True
                self.counters["watchdog_holds"] += 1
                self._event(f"watchdog: tactile frames stale for {age:.3f} s: holding the gripper")
            if age > rig.arm_stop_after_s and not self._arm_stopped:
                self.counters["watchdog_arm_stops"] += 1
                self._event(f"watchdog: tactile frames stale for {age:.3f} s: stopping the arm")
                self._stop_arm("watchdog")
        elif self._hold and not self._fault:
            self._hold = False
            self._arm_stopped = False
            self.counters["watchdog_resumes"] += 1
            self._event("watchdog: tactile frames back: resuming", level=logging.INFO)

    def _read_gripper(self) -> None:
        g = self._gripper
        if g is None:
            return
        if not self._gripper_ok:
            if self._clock() < self._gripper_retry_s:
                return
            try:
                g.reconnect()
            except GripperError as e:
                self._gripper_backoff_s = min(2.0, self._gripper_backoff_s * 2)
                self._gripper_retry_s = self._clock() + self._gripper_backoff_s
                logger.debug("%s: gripper reconnect failed: %s", self.name, e)
                return
            self._gripper_ok = True
            self._gripper_backoff_s = 0.1
            self._last_sent = None  # re-send the current request on the new connection
            self.counters["gripper_reconnects"] += 1
            self._event("gripper: reconnected", level=logging.INFO)
        try:
            st = g.status()
        except GripperError as e:
            self._gripper_lost(e)
            return
        self._gripper_state = GripperState(
            st.POS, st.PRE, st.OBJ, st.STA, st.FLT, position_to_width_mm(st.POS)
        )
        if st.FLT != self._fault:
            if st.FLT != 0:
                self.counters["gripper_faults"] += 1
                self._event(
                    f"gripper fault 0x{st.FLT:02X} ({FAULT_CODES.get(st.FLT, 'unknown code')}): "
                    "holding the gripper and stopping the arm"
                )
                self._hold = True
                if self.state is LifecycleState.ACTIVE:
                    self._stop_arm("gripper fault")
            else:
                self._event("gripper fault cleared", level=logging.INFO)
                self._hold = False
                self._arm_stopped = False
            self._fault = st.FLT

    def _gripper_lost(self, e: Exception) -> None:
        if self._gripper_ok:
            self.counters["gripper_disconnects"] += 1
            self._event(f"gripper connection lost ({e}); reconnecting; arm stopped")
            if self.state is LifecycleState.ACTIVE:
                self._stop_arm("gripper lost")
        else:
            self.counters["gripper_errors"] += 1
        self._gripper_ok = False
        self._gripper_retry_s = self._clock() + self._gripper_backoff_s
        if self._gripper is not None:
            self._gripper.close()

    def _read_arm(self) -> None:
        if self._receive is None:
            return
        self._check_arm_link()
        if not self._arm_ok:
            return
        try:
            pose = tuple(float(x) for x in self._receive.getActualTCPPose())
            speed = tuple(float(x) for x in self._receive.getActualTCPSpeed())
            q = tuple(float(x) for x in self._receive.getActualQ())
            stamp = float(self._receive.getTimestamp())
        except RuntimeError as e:
            self._arm_lost(f"receive failed: {e}")
            return
        if len(pose) == 6 and len(speed) == 6 and all(map(math.isfinite, pose + speed)):
            self._arm_state = ArmState(pose, speed, q if len(q) == 6 else _ZERO6, stamp)
        else:
            self.counters["arm_errors"] += 1
        self._check_arm_modes()

    def _check_arm_modes(self) -> None:
        """Latch a halt of the arm by the robot controller (safety mode other than normal or
        reduced, or a robot mode other than running): arm writes are refused until the next
        activate, the gripper keeps regulating its grip (an object is not let go mid-air), and
        an event records it."""
        r = self._receive
        try:
            safety = int(r.getSafetyMode()) if hasattr(r, "getSafetyMode") else None
            robot = int(r.getRobotMode()) if hasattr(r, "getRobotMode") else None
        except (RuntimeError, TypeError, ValueError):
            self.counters["arm_errors"] += 1
            return
        self._arm_safety_mode, self._arm_robot_mode = safety, robot
        why = None
        if safety is not None and safety not in _SAFETY_MODES_OK:
            why = f"safety mode {safety} ({_SAFETY_MODE_NAMES.get(safety, 'unknown')})"
        elif robot is not None and robot != _ROBOT_MODE_RUNNING:
            why = f"robot mode {robot} (not running)"
        if why is not None and self._arm_halted is None:
            self._arm_halted = why
            self.counters["arm_safety_halts"] += 1
            self._event(
                f"arm: halted by the robot controller, {why}: arm writes refused until the next "
                "activate; the gripper keeps its grip",
                level=logging.ERROR,
            )

    def _check_arm_link(self) -> None:
        c = self._control
        if c is None:
            return
        try:
            connected = bool(c.isConnected())
        except RuntimeError:
            connected = False
        if connected and not self._arm_ok:
            self._arm_ok = True
        elif not connected and self._arm_ok:
            self._arm_lost("control interface disconnected")
        if not self._arm_ok and self._clock() >= self._arm_retry_s:
            if not hasattr(c, "reconnect"):
                return
            try:
                ok = bool(c.reconnect())
                if (
                    ok
                    and self._receive is not None
                    and hasattr(self._receive, "isConnected")
                    and not self._receive.isConnected()
                    and hasattr(self._receive, "reconnect")
                ):
                    ok = bool(self._receive.reconnect())
            except RuntimeError:
                ok = False
            if ok:
                self._arm_ok = True
                self._arm_backoff_s = 0.1
                self.counters["arm_reconnects"] += 1
                self._event("arm: reconnected", level=logging.INFO)
            else:
                self._arm_backoff_s = min(2.0, self._arm_backoff_s * 2)
                self._arm_retry_s = self._clock() + self._arm_backoff_s

    def _arm_lost(self, why: str) -> None:
        if self._arm_ok:
            self.counters["arm_disconnects"] += 1
            self._event(f"arm: {why}; arm writes stop until it reconnects")
        self._arm_ok = False
        self._arm_retry_s = self._clock() + self._arm_backoff_s

    def _stop_arm(self, why: str) -> None:
        self._arm_stopped = True
        if self._cfg.dry_run or self._control is None or not self._arm_ok:
            return
        try:
            self._control.stopL(self._cfg.stop_acc_m_s2)
            self.counters["safety_stops"] += 1
        except RuntimeError as e:
            self._arm_lost(f"stopL ({why}) failed: {e}")

    # -- write ---------------------------------------------------------------------------------------
    def _on_write(self, command: Command) -> None:
        rig = self._cfg
        self.counters["writes"] += 1
        if rig.dry_run:
            self.dry_run_commands.append(command)
            del self.dry_run_commands[:-1000]
            self.counters["dry_run_commands"] += 1
            return
        if command.gripper is not None:
            self._write_gripper(rig, command.gripper.POS, command.gripper.SPE, command.gripper.FOR)
        if command.arm is not None:
            self._write_arm(rig, command.arm)

    def _write_gripper(self, rig: RigConfig, pos: int, spe: int, force: int) -> None:
        if self._hold:
            self.counters["gripper_held_writes"] += 1
            return
        if not self._gripper_ok or self._gripper is None:
            self.counters["gripper_held_writes"] += 1
            return
        cap = force_to_register(rig.force_cap_n)
        if force > cap:
            force = cap
            self.counters["gripper_force_capped"] += 1
        ref = self._last_pos if self._last_pos is not None else self._gripper_state.POS
        step = rig.max_gripper_step_counts
        if abs(pos - ref) > step:
            pos = ref + step if pos > ref else ref - step
            self.counters["gripper_step_limited"] += 1
        req = (int(pos), int(spe), int(force))
        if req == self._last_sent:
            self.counters["gripper_moves_skipped"] += 1
            return
        try:
            self._gripper.move(*req)
        except GripperError as e:
            self._gripper_lost(e)
            return
        self._last_sent = req
        self._last_pos = req[0]
        self.counters["gripper_moves"] += 1

    def _refuse_arm(self, why: str) -> None:
        self.counters["arm_refused"] += 1
        self._event(f"arm command refused: {why}")

    def _write_arm(self, rig: RigConfig, a: ArmMotion) -> None:
        if not self._arm_ok or self._control is None:
            self.counters["arm_writes_dropped"] += 1
            return
        if self._arm_halted is not None and a.kind != "stop":
            self._refuse_arm(f"{a.kind} after the robot controller halted the arm ({self._arm_halted})")
            return
        if self._arm_stopped and a.kind != "stop":
            self._refuse_arm(f"{a.kind} while a safety stop holds the arm")
            return
        speed, acc = a.speed, a.acceleration
        clamped = acc > rig.max_acc_m_s2 or (a.kind in ("moveL", "servoL") and speed > rig.max_speed_m_s)
        acc = min(acc, rig.max_acc_m_s2)
        speed = min(speed, rig.max_speed_m_s)
        ok = True
        try:
            if a.kind == "stop":
                self._control.stopL(max(acc, rig.stop_acc_m_s2))
            elif a.kind == "speedL":
                v = np.asarray(a.target[:3], dtype=np.float64)
                n = float(np.linalg.norm(v))
                if n > rig.max_speed_m_s:
                    v *= rig.max_speed_m_s / n
                    clamped = True
                t = a.time if 0 < a.time <= rig.max_speed_time_s else rig.max_speed_time_s
                if not self._inside(self._arm_state.tcp_pose):
                    self._refuse_arm(
                        f"speedL from a TCP outside the workspace {self._arm_state.tcp_pose[:3]}"
                    )
                    return
                ok = self._control.speedL([*map(float, v), *map(float, a.target[3:])], acc, t)
            else:
                if not self._inside(a.target):
                    self._refuse_arm(
                        f"{a.kind} target {tuple(round(x, 4) for x in a.target[:3])} outside the "
                        f"workspace {rig.workspace}"
                    )
                    return
                if a.kind == "moveL":
                    ok = self._control.moveL(list(a.target), speed, acc, True)
                else:
                    d = float(np.linalg.norm(np.subtract(a.target[:3], self._arm_state.tcp_pose[:3])))
                    if d > rig.max_servo_step_m:
                        self._refuse_arm(
                            f"servoL step of {d:.4f} m > max_servo_step_m {rig.max_servo_step_m}"
                        )
                        return
                    ok = self._control.servoL(
                        list(a.target), speed, acc, a.time or 0.002, a.lookahead_time, a.gain
                    )
        except RuntimeError as e:
            self._arm_lost(f"{a.kind} failed: {e}")
            return
        if ok is False:  # ur_rtde: the controller did not take the command
            self.counters["arm_motion_rejected"] += 1
            self._event(f"arm: the robot controller rejected {a.kind}")
            self._check_arm_modes()
            return
        self.counters["arm_commands"] += 1
        self.counters["arm_clamped"] += int(clamped)

    def _inside(self, pose: tuple[float, ...]) -> bool:
        return all(lo <= float(x) <= hi for x, (lo, hi) in zip(pose[:3], self._cfg.workspace, strict=True))

    # -- health --------------------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """Connection flags, watchdog state, the backend's counters and each receiver's counters."""
        rig = self.rig
        out: dict[str, Any] = {
            "state": self.state.value,
            "dry_run": bool(rig and rig.dry_run),
            "gripper_connected": self._gripper_ok,
            "arm_connected": self._arm_ok,
            "holding": self._hold,
            "arm_stopped": self._arm_stopped,
            "arm_halted": self._arm_halted,
            "arm_safety_mode": self._arm_safety_mode,
            "arm_robot_mode": self._arm_robot_mode,
            "gripper_fault": self._fault,
            "counters": dict(self.counters),
            "tactile": {},
        }
        rejected = 0
        if rig is not None:
            for i, s in enumerate(rig.sensors):
                src = self._sources.get(s.port)
                entry: dict[str, Any] = {"side": s.side, "port": s.port}
                if src is not None:
                    age = src.frame_age_s(s.sn)
                    entry["frame_age_s"] = None if math.isinf(age) else age
                    entry["last_index"] = self._last_index[i]
                    if hasattr(src, "counters"):
                        c = src.counters()
                        entry["receiver"] = {k: getattr(c, k) for k in c.__dataclass_fields__}
                        entry["rejected"] = c.rejected
                    elif hasattr(src, "ignored_frames"):
                        entry["rejected"] = int(getattr(src, "rejected", src.ignored_frames))
                        entry["receiving"] = bool(getattr(src, "receiving", True))
                        if hasattr(src, "screened"):
                            entry["screened"] = dict(src.screened)
                out["tactile"][s.sn] = entry
            # two sensors on one port share a receiver: count its rejections once
            seen: set[int] = set()
            for s in rig.sensors:
                if s.port not in seen:
                    seen.add(s.port)
                    rejected += int(out["tactile"][s.sn].get("rejected", 0))
        out["tactile_rejected"] = rejected
        out["events"] = [f"{t:.3f} {e}" for t, e in self.events[-50:]]
        return out


register_backend("real")(RealBackend)


class HilRealBackend(RealBackend):
    """RealBackend against the emulators (:func:`twin.real.hil.start_emulators`), registered ``"hil"``:
    the same code on the wire, plus ``ground_truth()`` from the emulated twin for scoring (a subclass, so a
    plain RealBackend never satisfies :class:`~twin.backend.GroundTruthSource`)."""

    def __init__(
        self,
        name: str = "hil",
        *,
        emulators: Any = None,
        source_factory: SourceFactory | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(
            name,
            arm_factory=emulators.arm_factory if emulators is not None else None,
            source_factory=source_factory,
            confirm_motion=True,  # it moves the twin only
            clock=clock,
        )
        self.emulators = emulators

    def _on_configure(self, config: dict[str, Any]) -> None:
        if self.emulators is None:
            raise TwinConfigError(
                "the hil backend runs against emulators it is given: use `python -m twin hil` (or "
                "HilRealBackend(emulators=twin.real.hil.start_emulators(...)))"
            )
        super()._on_configure(config)

    def ground_truth(self) -> Any:
        return self.emulators.ground_truth()


register_backend("hil")(HilRealBackend)
