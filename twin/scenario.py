"""Scenarios: a YAML file that says what object is grasped, how its friction and mass change, how
the arm moves, and which phase the grasp is in when. Anyone can write one without code.

Every key is declared once in :class:`ScenarioFile` and its sections (type, bounds, unit, doc
line); docs/usage.md lists them and ``twin/schemas/scenario.schema.json`` is their JSON Schema. A
file looks like::

    name: cup_watering
    object: cup                        # a name from twin/data/objects.yaml
    mu: {schedule: [[0, 0.8], [5, 0.8], [8, 0.5]]}      # a number or a schedule
    grasp: {cf_target: 0.25}           # GraspConfig fields
    steps:                             # run in order; the first is reach
      - {phase: reach}
      - {phase: lift, arm: {moves: [{to: [0, 0, 0.10], speed: 0.1, acceleration: 0.5}]}}
      - {phase: hold, until: duration, duration_s: 8}

Each step's ``until`` has a default: reach -> contact, load -> load_done, unload -> unloaded,
a step with arm moves -> arm_done, otherwise duration. ``phase`` is requested from the controller
when the step begins (reach starts the grasp; load follows contact by itself).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

from controllers import ControllerError, FilterConfig, GraspConfig, Phase
from controllers.baseline import FixedForceConfig
from twin.config import Section, meta, parse
from twin.errors import TwinConfigError, brief
from twin.objects import Schedule, ScheduleSpec, load_catalogue, parse_schedule
from twin.validate import MAX_DURATION_S, MAX_SEED, check_keys, mapping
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
    #: the catalogue file the object comes from, when it is not a packaged one (an absolute path)
    catalogue: str | None = None

    def object_spec(self) -> Any:
        """The object's catalogue entry (:class:`~twin.objects.ObjectSpec`), from its own catalogue file
        when it has one."""
        from twin.objects import get_object

        return get_object(self.object, catalogue=load_catalogue(self.catalogue) if self.catalogue else None)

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

    def risk_quantile(self, default: float = DEFAULT_MU_QUANTILE) -> float:
        """The scenario's ``risk.mu_quantile``, or ``default`` (the controller's) when it sets none."""
        q = self.risk.get("mu_quantile")
        return default if q is None else float(q)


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


class MoveSpec(Section, frozen=True):
    to: Annotated[tuple[float, float, float], meta("offset [dx, dy, dz] from the start pose", "m")]
    speed: Annotated[float, meta("moveL speed", "m/s", gt=0)] = 0.1
    acceleration: Annotated[float, meta("moveL acceleration", "m/s^2", gt=0)] = 0.5


class ArmSpec(Section, frozen=True):
    moves: Annotated[
        list[MoveSpec], meta("moveL targets, run in order", min_length=1, max_length=MAX_ARM_MOVES)
    ]
    repeat: Annotated[int, meta("run the list this many times", ge=1, le=MAX_ARM_MOVES)] = 1

    def __post_init__(self) -> None:
        if len(self.moves) * self.repeat > MAX_ARM_MOVES:
            raise ValueError(
                f"repeat: {len(self.moves)} moves x repeat {self.repeat} is more than {MAX_ARM_MOVES} moves "
                "in one step"
            )


class StepSpec(Section, frozen=True):
    phase: Annotated[
        Literal["reach", "load", "lift", "hold", "replace", "unload", "release"],
        meta("the phase requested from the controller when the step begins"),
    ]
    until: Annotated[
        Literal["contact", "load_done", "arm_done", "duration", "unloaded"] | None,
        meta(
            "when the step ends; default: reach contact, load load_done, unload unloaded, a step with "
            "arm moves arm_done, otherwise duration"
        ),
    ] = None
    duration_s: Annotated[float | None, meta("for until: duration", "s")] = None
    timeout_s: Annotated[Annotated[float, Meta(gt=0)] | None, meta("give up waiting (an event)", "s")] = None
    arm: Annotated[ArmSpec | None, meta("arm moves started when the step begins")] = None

    def __post_init__(self) -> None:
        if self.duration_s is not None and self.duration_s < 0:
            raise ValueError(f"duration_s: must be >= 0, got {self.duration_s}")


class StartSpec(Section, frozen=True):
    gripper_width_mm: Annotated[float, meta("opening at the start", "mm", ge=0)] = 80.0


class RiskSpec(Section, frozen=True):
    mu_quantile: (
        Annotated[
            float,
            meta(
                "the risk-aware controllers' posterior quantile of mu (unset: 0.1 for risk_aware, "
                "0.05 for catch)",
                ge=0,
                lt=1,
            ),
        ]
        | None
    ) = None


class ScenarioFile(Section, frozen=True):
    """A scenario YAML file (see the module docstring)."""

    name: Annotated[str, meta("the scenario's name", min_length=1)]
    object: Annotated[str, meta("a name from the object catalogue (the packaged one, or catalogue's)")]
    steps: Annotated[list[StepSpec], meta("run in order; the first is reach", min_length=1)]
    description: str = ""
    catalogue: Annotated[
        str | None,
        meta(
            "an object catalogue YAML of your own (a path, relative to this file's folder): its objects "
            "join the packaged ones"
        ),
    ] = None
    mu: Annotated[float | ScheduleSpec | None, meta("friction: a number or a schedule")] = None
    mass_kg: Annotated[float | ScheduleSpec | None, meta("mass: a number or a schedule", "kg")] = None
    sensor_noise_n: Annotated[
        Annotated[float, Meta(ge=0)] | None, meta("tactile noise per point component", "N")
    ] = None
    duration_s: Annotated[float, meta("hard stop of the run", "s", gt=0, le=MAX_DURATION_S)] = 60.0
    control_hz: Annotated[float, meta("control rate", "Hz", gt=0, le=MAX_CONTROL_HZ)] = 30.0
    seed: Annotated[int, meta("default seed (the CLI's --seed wins)", ge=0, le=MAX_SEED)] = 0
    start: StartSpec = StartSpec()
    grasp: Annotated[dict[str, Any], meta("GraspConfig fields (controllers.grasp)")] = msgspec.field(
        default_factory=dict
    )
    estimator: Annotated[
        dict[str, Any], meta("FilterConfig fields, and per observation model (paper, field) its own")
    ] = msgspec.field(default_factory=dict)
    fixed_force: Annotated[dict[str, Any], meta("FixedForceConfig fields (the baseline)")] = msgspec.field(
        default_factory=dict
    )
    risk: RiskSpec = RiskSpec()


def _step(spec: StepSpec, i: int) -> Step:
    key = f"steps[{i}]"
    phase = Phase(spec.phase)
    moves: tuple[ArmMove, ...] = ()
    if spec.arm is not None:
        moves = tuple(ArmMove(m.to, m.speed, m.acceleration) for m in spec.arm.moves) * spec.arm.repeat
    default_until = {Phase.REACH: "contact", Phase.LOAD: "load_done", Phase.UNLOAD: "unloaded"}.get(
        phase, "arm_done" if moves else "duration"
    )
    until = spec.until or default_until
    if until == "duration" and spec.duration_s is None:
        raise TwinConfigError(f"{key}.duration_s is required with until: duration")
    if until == "arm_done" and not moves:
        raise TwinConfigError(f"{key}: until: arm_done needs arm moves")
    return Step(phase, until, spec.duration_s, spec.timeout_s, moves)


def parse_scenario(raw: Any, *, source: str = "") -> Scenario:
    """Validate a scenario mapping (as loaded from YAML)."""
    f = parse(ScenarioFile, raw, "scenario")
    catalogue = load_catalogue()
    own: str | None = None
    if f.catalogue is not None:
        where = Path(source).parent if source and Path(source).is_file() else Path.cwd()
        path = Path(f.catalogue) if Path(f.catalogue).is_absolute() else where / f.catalogue
        try:
            mine = load_catalogue(path)
        except TwinConfigError as e:
            raise TwinConfigError(f"scenario catalogue: {e}") from None
        if f.object in mine:  # the twin then loads the object from that file
            own = str(path.resolve())
        catalogue = {**catalogue, **mine}
    if f.object not in catalogue:
        hint = "" if f.catalogue else " (an object of your own: name its catalogue file with catalogue:)"
        raise TwinConfigError(
            f"scenario object: must be one of {', '.join(sorted(catalogue))}; got {brief(f.object)}{hint}"
        )
    steps = tuple(_step(spec, i) for i, spec in enumerate(f.steps))
    if steps[0].phase is not Phase.REACH:
        raise TwinConfigError(f"scenario steps[0].phase: must be reach, got {brief(steps[0].phase.value)}")

    def sched(v: Any, key: str) -> Schedule | None:
        if v is None:
            return None
        return parse_schedule(v, key, minimum=0.0, strict_min=True)

    return Scenario(
        name=f.name,
        object=f.object,
        catalogue=own,
        steps=steps,
        description=f.description,
        mu=sched(f.mu, "mu"),
        mass_kg=sched(f.mass_kg, "mass_kg"),
        sensor_noise_n=f.sensor_noise_n,
        duration_s=f.duration_s,
        control_hz=f.control_hz,
        seed=f.seed,
        gripper_width_mm=f.start.gripper_width_mm,
        grasp=_dataclass_params(f.grasp, "grasp", GraspConfig),
        estimator=_parse_estimator(f.estimator),
        fixed_force=_dataclass_params(f.fixed_force, "fixed_force", FixedForceConfig),
        risk=msgspec.to_builtins(f.risk),
        source=source,
    )


def list_scenarios() -> list[str]:
    """Names of the packaged scenarios."""
    return list_named(SCENARIO_DIR)


def load_scenario(name_or_path: str | Path, overrides: Sequence[tuple[str, Any]] = ()) -> Scenario:
    """A packaged scenario by name, or a YAML file by path, with ``overrides`` (``--set key=value``:
    dotted key paths of the scenario file, e.g. ``grasp.cf_target``) applied and checked like the file."""
    return load_named(name_or_path, SCENARIO_DIR, "scenario", parse_scenario, overrides)


def backend_config(scenario: Any, *, seed: int, headless: bool) -> dict[str, Any]:
    """The backend configuration a scenario implies (the object and its schedules for the twin)."""
    cfg: dict[str, Any] = {
        "object": scenario.object,
        "seed": seed,
        "frame_hz": scenario.control_hz,
        "gui": not headless,
        "gripper_start_width_mm": scenario.gripper_width_mm,
    }
    if getattr(scenario, "catalogue", None):
        cfg["catalogue"] = scenario.catalogue
    if scenario.mu is not None:
        cfg["mu"] = scenario.mu
    if scenario.mass_kg is not None:
        cfg["mass_kg"] = scenario.mass_kg
    if scenario.sensor_noise_n is not None:
        cfg["sensor_noise_n"] = scenario.sensor_noise_n
    return cfg
