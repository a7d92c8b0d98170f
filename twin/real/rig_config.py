"""The real rig's config: a rig YAML (``configs/rig.example.yaml``) parsed into :class:`RigConfig`.

Config (a rig YAML, see ``configs/rig.example.yaml``; unknown keys raise :class:`TwinConfigError`)::

    robot_ip: 192.168.1.10          # UR controller (RTDE 30004; the URCap gripper server runs there too)
    rtde: {frequency_hz: 500}       # RTDE rate; -1 = the controller's default
    gripper: {host: null, port: 63352, timeout_s: 0.2, activate_timeout_s: 10.0}   # host null = robot_ip
    tactile:
      source: builtin               # builtin | vendor (PyTac3D, the hardware extra)
      bind_ip: 0.0.0.0              # where the sensor cores send (Tac3D -i <this host> -p <port>)
      zero_on_start: true           # $C per sensor at activate; nothing may touch the pads then
      first_frame_timeout_s: 3.0    # activate refuses if a sensor sends nothing within this
      frame_timeout_s: 0.1          # read() waits at most this for a frame (never past a watchdog deadline)
      sensors: [{SN: AD2-0065L, port: 9988, side: left}, {SN: AD2-0066R, port: 9989, side: right}]
    limits:
      max_speed_m_s: 0.25           # moveL/servoL speed and speedL linear speed are clamped to this
      max_acc_m_s2: 1.2             # and accelerations to this
      force_cap_n: 40.0             # FOR is clamped to force_to_register(force_cap_n)
      max_gripper_step_counts: 20   # POS moves at most this many counts per tick from the last one sent
      max_servo_step_m: 0.01        # a servoL target farther than this from the actual TCP is refused
      max_speed_time_s: 0.5         # speedL's time is clamped to this (0 = until the next command)
      max_angular_speed_rad_s: 1.0  # speedL's angular speed is scaled to this
      workspace: {x_m: [0.2, 0.8], y_m: [-0.5, 0.5], z_m: [0.0, 0.6]}   # TCP targets outside are refused
      orientation: {nominal_rotvec: [3.1416, 0, 0], max_tilt_deg: 30}  # tool axes outside the cone: refused
    watchdog:
      stale_frame_s: 0.2            # no fresh tactile frame for this long: hold the gripper (no new POS)
      arm_stop_after_s: 0.5         # and for this long (>= stale_frame_s): stopL the arm
      stop_acc_m_s2: 2.0            # deceleration of every safety stop
    confirm_motion: false           # must be true (or --i-understand-the-robot-will-move), unless dry_run
    dry_run: false                  # connect and read, never write: no control script, write() records only
    mirror: false                   # the CLI shows the twin following the real state (TwinMirror)

The keys the CLI's ``backend_config(scenario)`` adds for the twin (``object``, ``seed``, ``frame_hz``,
``gui``, ``gripper_start_width_mm``, ``mu``, ``mass_kg``, ``sensor_noise_n``) are accepted and ignored: a
real rig has its own object, friction and noise.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import msgspec

from twin.config import Section, meta, parse
from twin.errors import TwinConfigError
from twin.real.robotiq_client import ROBOTIQ_PORT

__all__ = [
    "MAX_WORKSPACE_M",
    "MIN_FORCE_CAP_N",
    "TWIN_ONLY_KEYS",
    "Gripper",
    "Limits",
    "Orientation",
    "RigConfig",
    "Rtde",
    "SensorSpec",
    "Tactile",
    "Watchdog",
    "Workspace",
]

#: the lower bound of the gripper force cap: FOR 0 is the 2F-85's least force, 20 N
MIN_FORCE_CAP_N = 20.0
#: every workspace coordinate lies within this distance of the base (the UR5e reaches 0.85 m)
MAX_WORKSPACE_M = 1.0
#: keys ``twin.scenario.backend_config`` adds for the twin; accepted and ignored on a rig
TWIN_ONLY_KEYS = frozenset(
    {
        "object",
        "catalogue",
        "seed",
        "frame_hz",
        "gui",
        "gripper_start_width_mm",
        "mu",
        "mass_kg",
        "sensor_noise_n",
    }
)
_SIDES = ("left", "right")


def _seconds(hi: float, doc: str, why: str) -> Any:
    return meta(doc, "s", why, gt=0, le=hi)


Coordinate = Annotated[
    float,
    meta(
        why="each within +-1.0 m of the base: the UR5e reaches 0.85 m",
        ge=-MAX_WORKSPACE_M,
        le=MAX_WORKSPACE_M,
    ),
]
Interval = tuple[Coordinate, Coordinate]


class Rtde(Section, frozen=True):
    frequency_hz: Annotated[
        float, meta("RTDE rate; -1 = the controller's default, else in (0, 500] (the e-Series' rate)", "Hz")
    ] = -1.0

    def __post_init__(self) -> None:
        if not (self.frequency_hz == -1 or 0 < self.frequency_hz <= 500):
            raise ValueError("frequency_hz: must be in (0, 500] (the e-Series' RTDE rate) or -1")


class Gripper(Section, frozen=True):
    host: Annotated[str | None, meta(description="the URCap server; null = robot_ip")] = None
    port: Annotated[int, meta("the URCap socket's TCP port", why="a TCP port number", ge=1, le=65535)] = (
        ROBOTIQ_PORT
    )
    timeout_s: Annotated[
        float,
        _seconds(
            30.0,
            "a reply's timeout: a gripper silent this long counts as lost (the arm stops); the loop waits "
            "for it meanwhile",
            "a reply of the URCap server takes milliseconds",
        ),
    ] = 0.2
    activate_timeout_s: Annotated[
        float, _seconds(60.0, "activation's timeout", "activation takes a few seconds")
    ] = 10.0


class SensorSpec(Section, frozen=True):
    SN: Annotated[str, meta(min_length=1, description="the sensor's serial (quote it: '0001')")]
    port: Annotated[int, meta(ge=0, le=65535, description="the UDP port its core sends to")]
    side: Annotated[Literal["left", "right"], meta(description="which pad it is")]

    @property
    def sn(self) -> str:
        return self.SN


class Tactile(Section, frozen=True):
    sensors: Annotated[
        tuple[SensorSpec, SensorSpec],
        meta(description="the two sensors, one left and one right, distinct SNs"),
    ]
    source: Annotated[
        Literal["builtin", "vendor"], meta(description="the built-in receiver or the vendor SDK (pytac3d)")
    ] = "builtin"
    bind_ip: Annotated[str, meta(description="where the sensor cores send (Tac3D -i <this host>)")] = (
        "0.0.0.0"
    )
    zero_on_start: Annotated[
        bool, meta(description="$C per sensor at activate; nothing may touch the pads")
    ] = True
    first_frame_timeout_s: Annotated[
        float,
        _seconds(
            60.0, "activate refuses a sensor silent this long", "a running sensor sends 30 frames a second"
        ),
    ] = 3.0
    frame_timeout_s: Annotated[
        float,
        _seconds(
            2.0,
            "read() waits at most this for the next frame, and never past the watchdog's next deadline",
            "a running sensor sends 30 frames a second",
        ),
    ] = 0.1

    def __post_init__(self) -> None:
        a, b = self.sensors
        if {a.side, b.side} != set(_SIDES) or a.SN == b.SN:
            raise ValueError("sensors: one left and one right sensor, distinct SNs")
        if a.side != "left":  # the backend's sensor order: left first
            msgspec.structs.force_setattr(self, "sensors", (b, a))


class Workspace(Section, frozen=True):
    x_m: Annotated[
        Interval,
        meta(description="[min, max] of the TCP's x in the base frame", unit="m"),
    ] = (0.2, 0.8)
    y_m: Annotated[Interval, meta(description="[min, max] of y", unit="m")] = (
        -0.5,
        0.5,
    )
    z_m: Annotated[Interval, meta(description="[min, max] of z", unit="m")] = (
        0.0,
        0.6,
    )

    def __post_init__(self) -> None:
        for axis in ("x_m", "y_m", "z_m"):
            lo, hi = getattr(self, axis)
            if not lo < hi:
                raise ValueError(f"{axis}: [min, max] with min < max, got [{lo}, {hi}]")

    @property
    def box(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        return (self.x_m, self.y_m, self.z_m)


class Orientation(Section, frozen=True):
    nominal_rotvec: Annotated[
        tuple[float, float, float],
        meta(
            description="the tool's nominal orientation, a UR rotation vector in the base frame (pi, 0, 0: "
            "the tool axis straight down)",
            unit="rad",
        ),
    ] = (math.pi, 0.0, 0.0)
    max_tilt_deg: Annotated[
        float,
        meta(
            "a target whose tool axis is farther than this from the nominal's is refused (a turn about the "
            "tool axis is free)",
            "deg",
            "an angle between two axes",
            ge=0,
            le=180.0,
        ),
    ] = 30.0

    def __post_init__(self) -> None:
        if not all(math.isfinite(x) for x in self.nominal_rotvec):
            raise ValueError("nominal_rotvec: must be finite")


class Limits(Section, frozen=True):
    max_speed_m_s: Annotated[
        float,
        meta(
            "moveL/servoL speed and speedL's linear speed are clamped to this",
            "m/s",
            "the UR5e's typical TCP speed",
            gt=0,
            le=1.0,
        ),
    ] = 0.25
    max_acc_m_s2: Annotated[
        float,
        meta(
            "accelerations are clamped to this",
            "m/s^2",
            "about 4x ur_rtde's default tool acceleration of 1.2",
            gt=0,
            le=5.0,
        ),
    ] = 1.2
    force_cap_n: Annotated[
        float,
        meta(
            "FOR is clamped to this force's register",
            "N",
            "the 2F-85's grip force range is 20-235 N",
            ge=MIN_FORCE_CAP_N,
            le=235.0,
        ),
    ] = 40.0
    max_gripper_step_counts: Annotated[
        int, meta("POS moves at most this many counts per tick from the last one sent", ge=1, le=255)
    ] = 20
    max_servo_step_m: Annotated[
        float,
        meta(
            "a servoL target farther than this from the TCP is refused",
            "m",
            "a servoL target is a step of one control tick",
            gt=0,
            le=0.05,
        ),
    ] = 0.01
    max_angular_speed_rad_s: Annotated[
        float,
        meta(
            "speedL's angular speed and a moveL's rotation rate are bounded by this",
            "rad/s",
            "the UR5e's tool turns at most about pi rad/s",
            gt=0,
            le=3.2,
        ),
    ] = 1.0
    max_speed_time_s: Annotated[
        float,
        meta(
            "speedL's time is clamped to this (0: until the next command)",
            "s",
            "a speedL command lasts one or a few control ticks",
            ge=0,
            le=5.0,
        ),
    ] = 0.5
    workspace: Annotated[Workspace, meta("TCP targets outside this box are refused")] = Workspace()
    orientation: Annotated[Orientation, meta("tool orientations outside this cone are refused")] = (
        Orientation()
    )


class Watchdog(Section, frozen=True):
    stale_frame_s: Annotated[
        float,
        _seconds(
            2.0,
            "no fresh frame from a sensor this long: freeze the gripper",
            "the sensors send 30 frames a second",
        ),
    ] = 0.2
    arm_stop_after_s: Annotated[
        float,
        _seconds(
            5.0,
            "and this long (>= stale_frame_s): stop the arm",
            "the arm must stop soon after the sensors fall silent",
        ),
    ] = 0.5
    stop_acc_m_s2: Annotated[
        float,
        meta("deceleration of every safety stop", "m/s^2", "ur_rtde's stopL deceleration", gt=0, le=10.0),
    ] = 2.0

    def __post_init__(self) -> None:
        if self.arm_stop_after_s < self.stale_frame_s:
            raise ValueError(
                f"arm_stop_after_s: must be >= watchdog.stale_frame_s ({self.stale_frame_s}), got "
                f"{self.arm_stop_after_s}"
            )


class RigConfig(Section, frozen=True):
    """The rig YAML, validated (units in the key names); :meth:`parse` reads it."""

    robot_ip: Annotated[str, meta(min_length=1, description="the UR controller's address (RTDE 30004)")]
    tactile: Tactile
    rtde: Rtde = Rtde()
    gripper: Gripper = Gripper()
    limits: Limits = Limits()
    watchdog: Watchdog = Watchdog()
    confirm_motion: Annotated[
        bool, meta(description="must be true (or --i-understand-the-robot-will-move), unless dry_run")
    ] = False
    dry_run: Annotated[
        bool,
        meta(description="connect and read, never write (the arm through ur_rtde's receive interface alone)"),
    ] = False
    mirror: Annotated[bool, meta(description="a display-only twin follows the rig on the dashboard")] = False
    gui: Annotated[bool, meta(description="the mirror opens PyBullet's window")] = False

    @property
    def gripper_host(self) -> str:
        return self.gripper.host or self.robot_ip

    @property
    def sensors(self) -> tuple[SensorSpec, SensorSpec]:
        return self.tactile.sensors

    @classmethod
    def parse(cls, config: Any) -> RigConfig:
        """A rig config from a parsed YAML mapping; the keys the CLI adds for the twin are dropped."""
        if not isinstance(config, dict):
            raise TwinConfigError(f"rig config: must be a mapping, got {type(config).__name__}")
        return parse(cls, {k: v for k, v in config.items() if k not in TWIN_ONLY_KEYS}, "rig config")
