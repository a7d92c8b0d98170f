"""Scenarios: a YAML file that says what object is grasped, how its friction and mass change, how
the arm moves, and which phase the grasp is in when. Anyone can write one without code.

Schema (every key is checked; an unknown key or a bad value is a :class:`TwinConfigError` that
names it)::

    name: cup_watering                 # required, str
    description: ...                   # optional, str
    object: cup                        # required: a name from twin/data/objects.yaml
    mu: 0.8                            # optional: number or {schedule: [[t_s, mu], ...]}
    mass_kg: {schedule: [[0, 0.05], [5, 0.05], [8, 0.16]]}   # optional, same forms
    sensor_noise_n: 0.002              # optional: tactile noise per point component [N]
    duration_s: 30                     # optional: hard stop of the run [s] (default 60)
    control_hz: 30                     # optional: control rate [Hz] (default 30)
    seed: 0                            # optional: default seed (the CLI's --seed wins)
    start:                             # optional
      gripper_width_mm: 80             #   opening at the start
    grasp: {cf_target: 0.25, ...}      # optional: any GraspConfig field
    estimator:                         # optional: FilterConfig fields, and per observation model
      n_particles: 1000                #   its own parameters:
      paper: {sigma_o: 0.05}
      field: {point_noise_n: 0.0005}
    fixed_force: {force_set_n: 3.0}    # optional: FixedForceConfig fields (the baseline)
    risk: {mu_quantile: 0.1}           # optional: the risk-aware controller's posterior quantile
    steps:                             # required, non-empty list, run in order
      - phase: reach                   # reach | load | lift | hold | replace | unload | release
        until: contact                 # contact | load_done | arm_done | duration | unloaded
        timeout_s: 5                   # optional: give up waiting (recorded as an event)
        duration_s: 8                  # for until: duration
        arm:                           # optional: arm moves started when the step begins
          moves:                       #   moveL targets as offsets [dx, dy, dz] in m from the
            - {to: [0, 0, 0.10], speed: 0.1, acceleration: 0.5}   # scenario's start pose
          repeat: 1                    #   run the list this many times

Each step's ``until`` has a default: reach -> contact, load -> load_done, unload -> unloaded,
a step with arm moves -> arm_done, otherwise duration. ``phase`` is requested from the controller
when the step begins (reach starts the grasp; load follows contact by itself).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from controllers import ControllerError, FilterConfig, GraspConfig, Phase
from controllers.baseline import FixedForceConfig
from twin.errors import TwinConfigError, brief
from twin.objects import Schedule, load_catalogue, parse_schedule
from twin.validate import MAX_DURATION_S, check_keys, integer, mapping, number
from twin.validate import seed as validate_seed
from twin.yamlfiles import list_named, load_named

__all__ = [
    "SCENARIO_DIR",
    "UNTIL",
    "ArmMove",
    "Scenario",
    "Step",
    "backend_config",
    "list_scenarios",
    "load_scenario",
    "parse_scenario",
]

SCENARIO_DIR = Path(__file__).with_name("scenarios")
UNTIL = ("contact", "load_done", "arm_done", "duration", "unloaded")
#: the risk-aware controller forms cf with this posterior quantile of mu unless a scenario says
DEFAULT_MU_QUANTILE = 0.1
#: Bounds that keep an untrusted scenario file from asking for unbounded time or memory: a run of at
#: most a day (MAX_DURATION_S), a loop of at most 1 kHz (the rig's sensors send 30 Hz), at most
#: 10 000 arm moves a step.
MAX_CONTROL_HZ = 1000.0
MAX_ARM_MOVES = 10_000
#: observation models whose parameters a scenario may set under ``estimator.<name>``
_ESTIMATOR_MODEL_KEYS = ("paper", "field")


@dataclass(frozen=True, slots=True)
class ArmMove:
    """A moveL to ``start pose + offset_m`` at ``speed`` [m/s] and ``acceleration`` [m/s^2]."""

    offset_m: tuple[float, float, float]
    speed: float = 0.1
    acceleration: float = 0.5


@dataclass(frozen=True, slots=True)
class Step:
    phase: Phase
    until: str
    duration_s: float | None = None
    timeout_s: float | None = None
    moves: tuple[ArmMove, ...] = ()


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    object: str
    steps: tuple[Step, ...]
    description: str = ""
    mu: Schedule | None = None
    mass_kg: Schedule | None = None
    sensor_noise_n: float | None = None
    duration_s: float = 60.0
    control_hz: float = 30.0
    seed: int = 0
    gripper_width_mm: float = 80.0
    grasp: dict[str, Any] = field(default_factory=dict)
    estimator: dict[str, Any] = field(default_factory=dict)
    fixed_force: dict[str, Any] = field(default_factory=dict)
    risk: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    def grasp_config(self, contact_threshold_n: float, **overrides: Any) -> GraspConfig:
        """GraspConfig: defaults, then the object's contact threshold, then the scenario's, then overrides."""
        params = {"contact_threshold_n": contact_threshold_n, **self.grasp, **overrides}
        return GraspConfig(**params)

    def filter_config(self) -> FilterConfig:
        return FilterConfig(**{k: v for k, v in self.estimator.items() if k not in _ESTIMATOR_MODEL_KEYS})

    def model_params(self, estimator: str) -> dict[str, Any]:
        """Parameters of observation model ``estimator`` (``estimator.<name>`` in the YAML)."""
        return dict(self.estimator.get(estimator, {}))

    def fixed_force_config(self) -> FixedForceConfig:
        return FixedForceConfig(**self.fixed_force)

    def risk_quantile(self) -> float:
        return float(self.risk.get("mu_quantile", DEFAULT_MU_QUANTILE))


def _dataclass_params(raw: Any, key: str, cls: type, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    m = mapping(raw, key)
    allowed = {f.name for f in fields(cls)} | set(extra)
    check_keys(m, key, allowed)
    params = dict(m)
    try:  # validate now, so that a bad value is an error at load time, naming the key
        cls(**{k: v for k, v in params.items() if k not in extra})
    except (TypeError, ValueError, ControllerError) as e:
        raise TwinConfigError(f"{key}: {e}") from None
    return params


def _parse_estimator(raw: Any) -> dict[str, Any]:
    params = _dataclass_params(raw, "estimator", FilterConfig, _ESTIMATOR_MODEL_KEYS)
    from controllers import make_observation_model

    for name in _ESTIMATOR_MODEL_KEYS:
        if name in params:
            sub = mapping(params[name], f"estimator.{name}")
            try:
                make_observation_model(name, **sub)
            except (TypeError, ValueError, ControllerError) as e:
                raise TwinConfigError(f"estimator.{name}: {e}") from None
            params[name] = dict(sub)
    return params


def _parse_risk(raw: Any) -> dict[str, Any]:
    m = mapping(raw, "risk")
    check_keys(m, "risk", {"mu_quantile"})
    if "mu_quantile" in m:
        q = number(m["mu_quantile"], "risk.mu_quantile", minimum=0.0)
        if not q < 1.0:
            raise TwinConfigError(f"risk.mu_quantile must be in [0, 1), got {brief(q)}")
    return dict(m)


def _parse_moves(raw: Any, key: str) -> tuple[ArmMove, ...]:
    m = mapping(raw, key)
    check_keys(m, key, {"moves", "repeat"})
    moves_raw = m.get("moves")
    if not isinstance(moves_raw, list) or not moves_raw:
        raise TwinConfigError(
            f"{key}.moves must be a non-empty list of {{to: [dx, dy, dz], speed, acceleration}}"
        )
    repeat = integer(m.get("repeat", 1), f"{key}.repeat", minimum=1, maximum=MAX_ARM_MOVES)
    if len(moves_raw) * repeat > MAX_ARM_MOVES:
        raise TwinConfigError(
            f"{key}: {len(moves_raw)} moves x repeat {repeat} is more than {MAX_ARM_MOVES} moves in one step"
        )
    moves = []
    for i, mv in enumerate(moves_raw):
        k = f"{key}.moves[{i}]"
        mm = mapping(mv, k)
        check_keys(mm, k, {"to", "speed", "acceleration"})
        to = mm.get("to")
        if not isinstance(to, list | tuple) or len(to) != 3:
            raise TwinConfigError(f"{k}.to must be [dx, dy, dz] in m, got {brief(to)}")
        off = tuple(number(x, f"{k}.to[{j}]") for j, x in enumerate(to))
        moves.append(
            ArmMove(
                (off[0], off[1], off[2]),
                number(mm.get("speed", 0.1), f"{k}.speed", minimum=0.0, strict=True),
                number(mm.get("acceleration", 0.5), f"{k}.acceleration", minimum=0.0, strict=True),
            )
        )
    return tuple(moves) * repeat


def _parse_step(raw: Any, i: int) -> Step:
    key = f"steps[{i}]"
    m = mapping(raw, key)
    check_keys(m, key, {"phase", "until", "duration_s", "timeout_s", "arm"})
    try:
        phase = Phase(m.get("phase"))
    except ValueError:
        raise TwinConfigError(
            f"{key}.phase must be one of {', '.join(p.value for p in Phase)}; got {brief(m.get('phase'))}"
        ) from None
    moves = _parse_moves(m["arm"], f"{key}.arm") if "arm" in m else ()
    default_until = {Phase.REACH: "contact", Phase.LOAD: "load_done", Phase.UNLOAD: "unloaded"}.get(
        phase, "arm_done" if moves else "duration"
    )
    until = m.get("until", default_until)
    if until not in UNTIL:
        raise TwinConfigError(f"{key}.until must be one of {', '.join(UNTIL)}; got {brief(until)}")
    duration = m.get("duration_s")
    if duration is not None:
        duration = number(duration, f"{key}.duration_s", minimum=0.0)
    if until == "duration" and duration is None:
        raise TwinConfigError(f"{key}.duration_s is required with until: duration")
    if until == "arm_done" and not moves:
        raise TwinConfigError(f"{key}: until: arm_done needs arm moves")
    timeout = m.get("timeout_s")
    if timeout is not None:
        timeout = number(timeout, f"{key}.timeout_s", minimum=0.0, strict=True)
    return Step(phase, until, duration, timeout, moves)


_TOP_KEYS = {
    "name", "description", "object", "mu", "mass_kg", "sensor_noise_n", "duration_s", "control_hz",
    "seed", "start", "grasp", "estimator", "fixed_force", "risk", "steps",
}  # fmt: skip


def parse_scenario(raw: Any, *, source: str = "") -> Scenario:
    """Validate a scenario mapping (as loaded from YAML)."""
    m = mapping(raw, "scenario")
    check_keys(m, "", _TOP_KEYS)
    name = m.get("name")
    if not isinstance(name, str) or not name:
        raise TwinConfigError("name is required and must be a non-empty string")
    obj = m.get("object")
    catalogue = load_catalogue()
    if obj not in catalogue:
        raise TwinConfigError(f"object must be one of {', '.join(sorted(catalogue))}; got {brief(obj)}")
    steps_raw = m.get("steps")
    if not isinstance(steps_raw, list) or not steps_raw:
        raise TwinConfigError("steps is required and must be a non-empty list")
    steps = tuple(_parse_step(s, i) for i, s in enumerate(steps_raw))
    if steps[0].phase is not Phase.REACH:
        raise TwinConfigError(f"steps[0].phase must be reach, got {brief(steps[0].phase.value)}")
    start = mapping(m.get("start", {}), "start")
    check_keys(start, "start", {"gripper_width_mm"})
    seed = validate_seed(m.get("seed", 0))
    noise = m.get("sensor_noise_n")
    return Scenario(
        name=name,
        object=str(obj),
        steps=steps,
        description=str(m.get("description", "")),
        mu=parse_schedule(m["mu"], "mu", minimum=0.0, strict_min=True) if "mu" in m else None,
        mass_kg=parse_schedule(m["mass_kg"], "mass_kg", minimum=0.0, strict_min=True)
        if "mass_kg" in m
        else None,
        sensor_noise_n=None if noise is None else number(noise, "sensor_noise_n", minimum=0.0),
        duration_s=number(
            m.get("duration_s", 60.0), "duration_s", minimum=0.0, strict=True, maximum=MAX_DURATION_S
        ),
        control_hz=number(
            m.get("control_hz", 30.0), "control_hz", minimum=0.0, strict=True, maximum=MAX_CONTROL_HZ
        ),
        seed=seed,
        gripper_width_mm=number(start.get("gripper_width_mm", 80.0), "start.gripper_width_mm", minimum=0.0),
        grasp=_dataclass_params(m.get("grasp", {}), "grasp", GraspConfig),
        estimator=_parse_estimator(m.get("estimator", {})),
        fixed_force=_dataclass_params(m.get("fixed_force", {}), "fixed_force", FixedForceConfig),
        risk=_parse_risk(m.get("risk", {})),
        source=source,
    )


def list_scenarios() -> list[str]:
    """Names of the packaged scenarios."""
    return list_named(SCENARIO_DIR)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A packaged scenario by name, or a YAML file by path."""
    return load_named(name_or_path, SCENARIO_DIR, "scenario", parse_scenario)


def backend_config(scenario: Any, *, seed: int, headless: bool) -> dict[str, Any]:
    """The backend configuration a scenario implies (the object and its schedules for the twin)."""
    cfg: dict[str, Any] = {
        "object": scenario.object,
        "seed": seed,
        "frame_hz": scenario.control_hz,
        "gui": not headless,
        "gripper_start_width_mm": scenario.gripper_width_mm,
    }
    if scenario.mu is not None:
        cfg["mu"] = scenario.mu
    if scenario.mass_kg is not None:
        cfg["mass_kg"] = scenario.mass_kg
    if scenario.sensor_noise_n is not None:
        cfg["sensor_noise_n"] = scenario.sensor_noise_n
    return cfg
