"""The real rig's config: a rig YAML (``configs/rig.example.yaml``) parsed into :class:`RigConfig`.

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
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from twin.errors import TwinConfigError, brief
from twin.real.robotiq_client import ROBOTIQ_PORT
from twin.validate import key_names, number

__all__ = [
    "MAX_WORKSPACE_M",
    "MIN_FORCE_CAP_N",
    "RIG_BOUNDS",
    "RIG_KEYS",
    "TWIN_ONLY_KEYS",
    "RigConfig",
    "SensorSpec",
]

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
