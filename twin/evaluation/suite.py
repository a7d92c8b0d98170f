"""Evaluation suites: a YAML file that says which methods run on how many randomized trials, and
over which ranges the trials are drawn.

Every key is declared once in :class:`Suite` and its sections (type, bounds, unit, doc line);
docs/evaluation.md lists them and ``twin/schemas/suite.schema.json`` is their JSON Schema. For
example::

    name: standard
    seed: 2026                         # master seed: the trials follow from it alone
    trials: 40
    methods: [{estimator: field, controller: catch}, {estimator: paper, controller: oracle}]
    mu: [0.2, 1.2]                     # initial mu, uniform
    wet: {probability: 0.4, factor: [0.5, 0.8], ramp_s: [2.0, 3.0]}
    mass_step: {probability: 0.5, increase: [0.5, 1.5], ramp_s: 0.1}
    shake: {probability: 0.3, amplitude_m: [0.1, 0.3], speed: [0.5, 3.0], repeat: [1, 3]}

A range is ``[low, high]`` with low <= high (a single number means that value). Each trial is a
:class:`~twin.scenario.Scenario` built from its base scenario's YAML mapping, with the object,
the mu and mass schedules, the noise and the hold/shake steps replaced, then validated by
:func:`~twin.scenario.parse_scenario`: the base's reach, load and lift steps, a static hold of
``hold_s``, the shake (if drawn), then the base's replace, unload and release steps.

The events are timed in run time (the twin's schedules are): the hold begins 1-7 s into a run
depending on object and method (the fixed-force baseline loads slowest), so the default window
starts at 6.5 s and the hold step lasts 9 s. Whether a trial's load step fell in its hold is
recorded per run (``load_step_in_hold``); the load-step response is summarised over those only.

Every trial draws all of its random values in the same order whatever the probabilities, from
one ``numpy.random.Generator`` seeded with the master seed, so trials are reproducible and a
probability change does not reshuffle the other draws. The same trials run for every method.

The ``oracle`` controller reads the twin's ground truth and exists for evaluation only: it is the
reference the other methods' grip is divided by (``grip_ratio_vs_oracle``), and a trial it drops
is one that no controller at 30 Hz on this gripper could have saved.

A suite's own ``seed`` is its tuning seed: the one parameters may be tuned on. Results meant to
be reported come from other master seeds (``python -m twin evaluate --seeds ...``) and from
suites marked ``held_out`` (``stress``), which nothing is tuned on at any seed.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Annotated, Any

import msgspec
import numpy as np
from msgspec import Meta

from twin.config import Section, meta, parse
from twin.errors import TwinConfigError, brief
from twin.scenario import SCENARIO_DIR, Scenario, parse_scenario
from twin.validate import MAX_DURATION_S, MAX_SEED
from twin.yamlfiles import apply_overrides, list_named, load_named, read_mapping, resolve_named

__all__ = [
    "DEFAULT_METHODS",
    "ORACLE_CONTROLLER",
    "SUITE_DIR",
    "Method",
    "Suite",
    "Trial",
    "build_scenario",
    "generate_trials",
    "list_suites",
    "load_suite",
    "parse_suite",
]

SUITE_DIR = Path(__file__).resolve().parent.parent / "suites"
#: the most trials one suite may ask for (a 1000-trial sweep of four methods takes about an hour here)
MAX_TRIALS = 100_000


class Method(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One estimator/controller pair of a suite (``{estimator, controller}`` in the YAML), with the
    ``set`` overrides of its runs' scenarios (``--set`` keys: ``{grasp.cf_target: 0.3}``)."""

    estimator: str = "paper"
    controller: str = "paper"
    set: dict[str, Any] = msgspec.field(default_factory=dict)

    @property
    def label(self) -> str:
        base = f"{self.estimator}/{self.controller}"
        return base + "".join(f" {k}={v}" for k, v in self.set.items())


#: the controller that reads the ground truth: the reference the other methods are paired with
ORACLE_CONTROLLER = "oracle"
#: the most parameter axes, values per axis and methods after expansion a suite may have
MAX_AXES, MAX_AXIS_VALUES, MAX_METHODS = 4, 16, 64


def _expand(methods: tuple[Method, ...], axes: dict[str, list[Any]]) -> tuple[Method, ...]:
    """Each method once per combination of the axes' values (the truth references once: they are the
    yardstick the others are paired with)."""
    import itertools

    from twin.estimators import reads_truth

    for key, values in axes.items():
        if not values or len(values) > MAX_AXIS_VALUES:
            raise ValueError(f"axes.{brief(key, quote=False)}: 1 to {MAX_AXIS_VALUES} values")
    combos = list(itertools.product(*axes.values()))
    out: list[Method] = []
    for m in methods:
        if reads_truth(m.controller):
            out.append(m)
            continue
        out.extend(
            Method(m.estimator, m.controller, {**m.set, **dict(zip(axes, c, strict=True))}) for c in combos
        )
    if len(out) > MAX_METHODS:
        raise ValueError(f"axes: {len(out)} methods after expansion (at most {MAX_METHODS})")
    return tuple(out)


DEFAULT_METHODS = (
    Method("paper", "paper"),
    Method("field", "paper"),
    Method("field", "risk_aware"),
    Method("field", "catch"),
    Method("paper", "fixed_force"),
    Method("paper", ORACLE_CONTROLLER),
)

Range = tuple[float, float]
DEFAULT_BASE = ("pick_cup",)


def names(v: str | tuple[str, ...]) -> tuple[str, ...]:
    """A declared name list: one name is a list of one."""
    return (v,) if isinstance(v, str) else tuple(v)


def pair(r: Any) -> tuple[Any, Any]:
    """A declared range as (low, high): a number is (it, it)."""
    return (r, r) if isinstance(r, int | float) else (r[0], r[1])


# a range is [low, high] (low <= high) or one number (that value); bounds per kind of range
_Pos = Annotated[float, Meta(ge=1e-3)]
_NonNeg = Annotated[float, Meta(ge=0)]
_Frac = Annotated[float, Meta(ge=1e-3, le=1.0)]
_Amp = Annotated[float, Meta(ge=1e-3, le=0.5)]
_Reps = Annotated[int, Meta(ge=1, le=1000)]
# (a union of a constrained number with a fixed-length tuple trips msgspec 0.23's decoder: the
# pair is a list of two)
_TWO = Meta(min_length=2, max_length=2)
PosRange = _Pos | Annotated[list[_Pos], _TWO]
NonNegRange = _NonNeg | Annotated[list[_NonNeg], _TWO]
FracRange = _Frac | Annotated[list[_Frac], _TWO]
AmpRange = _Amp | Annotated[list[_Amp], _TWO]
RepsRange = _Reps | Annotated[list[_Reps], _TWO]
Probability = Annotated[float, meta("drawn per trial with this probability", ge=0, le=1)]


def _pair_default(lo: float, hi: float) -> Any:
    """The default of a range field: [lo, hi] (a fresh list per instance)."""
    return msgspec.field(default_factory=lambda: [lo, hi])


def _ranges(section: Any, *keys: str) -> None:
    """Check low <= high for each named range of ``section`` (read them with :func:`pair`)."""
    for name in keys:
        v = getattr(section, name)
        if v is None:
            continue
        lo, hi = pair(v)
        if lo > hi:
            raise ValueError(f"{name}: must have low <= high, got [{lo}, {hi}]")


class WetSpec(Section, frozen=True):
    """Dry to wet: mu falls to mu x factor over ramp_s during the hold."""

    probability: Probability = 0.3
    factor: Annotated[FracRange, meta("mu's final share")] = _pair_default(0.5, 0.8)
    ramp_s: Annotated[PosRange, meta("length of the ramp", "s")] = _pair_default(2.0, 3.0)

    def __post_init__(self) -> None:
        _ranges(self, "factor", "ramp_s")


class MassStepSpec(Section, frozen=True):
    """The load step: + increase x mass over ramp_s during the hold."""

    probability: Probability = 0.5
    increase: Annotated[NonNegRange, meta("the mass's relative increase")] = _pair_default(0.5, 1.5)
    ramp_s: Annotated[float, meta("length of the step", "s", gt=0)] = 0.1

    def __post_init__(self) -> None:
        _ranges(self, "increase")


class ShakeSpec(Section, frozen=True):
    """After the static hold: back-and-forth moveL along x."""

    probability: Probability = 0.3
    amplitude_m: Annotated[AmpRange, meta("stroke", "m")] = _pair_default(0.1, 0.3)
    speed: Annotated[PosRange, meta("moveL speed", "m/s")] = _pair_default(0.5, 3.0)
    acceleration: Annotated[PosRange, meta("moveL acceleration", "m/s^2")] = _pair_default(1.0, 3.0)
    repeat: Annotated[RepsRange, meta("strokes back and forth, ints, inclusive")] = _pair_default(1, 3)

    def __post_init__(self) -> None:
        _ranges(self, "amplitude_m", "speed", "acceleration", "repeat")


class Suite(Section, frozen=True):
    """An evaluation suite (see the module docstring); ranges read as (low, high)."""

    name: Annotated[str, meta("the suite's name", min_length=1)]
    trials: Annotated[int, meta("randomized trials", ge=1, le=MAX_TRIALS)]
    description: str = ""
    seed: Annotated[int, meta("master seed: the trials follow from it alone", ge=0, le=MAX_SEED)] = 0
    held_out: Annotated[bool, meta("nothing is tuned on this suite (it has no tuning seed)")] = False
    tuned: Annotated[
        bool, meta("the packaged stacks were tuned on this suite at its seed (its seed is the tuning seed)")
    ] = False
    methods: Annotated[tuple[Method, ...], meta("{estimator, controller} pairs", min_length=1)] = (
        DEFAULT_METHODS
    )
    base: Annotated[str | tuple[str, ...], meta("base scenario(s), names or YAML paths")] = DEFAULT_BASE
    objects: Annotated[
        str | tuple[str, ...], meta("catalogue objects drawn per trial (default: the base's)")
    ] = ()
    mu: Annotated[PosRange, meta("initial mu, uniform")] = _pair_default(0.2, 1.2)
    wet: WetSpec = WetSpec()
    mass_factor: Annotated[PosRange, meta("x the object's catalogue mass")] = _pair_default(1.0, 1.0)
    mass_step: MassStepSpec = MassStepSpec()
    event_time_s: Annotated[NonNegRange, meta("onset of the wet ramp and of the load step", "s")] = (
        _pair_default(6.5, 7.5)
    )
    hold_s: Annotated[float, meta("length of the static hold step that holds the events", "s", gt=0)] = 9.0
    shake: ShakeSpec = ShakeSpec()
    sensor_noise_n: Annotated[NonNegRange | None, meta("tactile noise per point component", "N")] = None
    duration_s: Annotated[float, meta("hard stop of each run", "s", gt=0, le=MAX_DURATION_S)] = 20.0
    figures: Annotated[tuple[str, ...], meta("scenarios run unchanged for the paper's figure")] = (
        "cup_watering",
        "shake",
    )
    axes: Annotated[
        dict[str, list[Any]],
        meta(
            "parameter axes: each method (but the truth references) runs once per value of each --set "
            "key, e.g. {grasp.cf_target: [0.2, 0.25, 0.3]}; the tables show each value",
            max_length=MAX_AXES,
        ),
    ] = msgspec.field(default_factory=dict)
    source: Annotated[str, meta("where the suite was read from (set by the loader)")] = ""

    def __post_init__(self) -> None:
        _ranges(self, "mu", "mass_factor", "event_time_s", "sensor_noise_n")
        if not names(self.base) or not all(names(self.base)):
            raise ValueError("base: a name or a non-empty list of names")
        if self.tuned and self.held_out:
            raise ValueError("tuned: a held-out suite is one nothing was tuned on")
        if self.axes:
            msgspec.structs.force_setattr(self, "methods", _expand(self.methods, self.axes))
        if len({m.label for m in self.methods}) != len(self.methods):
            raise ValueError("methods: each {estimator, controller, set} may appear once")
        if (
            pair(self.event_time_s)[1] + max(pair(self.wet.ramp_s)[1], self.mass_step.ramp_s)
            > self.duration_s
        ):
            raise ValueError("event_time_s: the events must end before duration_s")

    @property
    def tuning_seed(self) -> int | None:
        """The seed the packaged stacks were tuned on: the suite's own for a suite marked ``tuned``, else
        None (a held-out suite, or one nobody tuned anything on: its tables then name the seeds only)."""
        return self.seed if self.tuned and not self.held_out else None


@dataclass(frozen=True, slots=True)
class Trial:
    """One randomized trial: everything needed to rebuild its scenario (see :func:`build_scenario`)."""

    index: int
    seed: int
    base: str
    object: str
    mu: float
    mass_kg: float
    wet: bool = False
    wet_onset_s: float | None = None
    wet_ramp_s: float | None = None
    wet_factor: float | None = None
    mass_step: bool = False
    mass_step_onset_s: float | None = None
    mass_step_ramp_s: float | None = None
    mass_step_increase: float | None = None
    shake: bool = False
    shake_amplitude_m: float | None = None
    shake_speed: float | None = None
    shake_acceleration: float | None = None
    shake_repeat: int | None = None
    sensor_noise_n: float | None = None
    hold_s: float = 6.0
    duration_s: float = 25.0

    @property
    def mu_final(self) -> float:
        return self.mu * (self.wet_factor if self.wet and self.wet_factor is not None else 1.0)

    @property
    def mass_final_kg(self) -> float:
        inc = self.mass_step_increase if self.mass_step and self.mass_step_increase is not None else 0.0
        return self.mass_kg * (1.0 + inc)

    def as_row(self) -> dict[str, Any]:
        d = asdict(self)
        d["mu_final"] = self.mu_final
        d["mass_final_kg"] = self.mass_final_kg
        return {f"trial_{k}": v for k, v in d.items()}


# -- parsing -------------------------------------------------------------------------------------------
def _base_raw(name: str) -> tuple[dict[str, Any], str]:
    """The YAML mapping of a base scenario (a packaged name or a path) and where it came from."""
    try:
        p = resolve_named(name, SCENARIO_DIR, "scenario")
        return read_mapping(p, "scenario file"), str(p)
    except TwinConfigError as e:
        raise TwinConfigError(f"base: {e}") from None


def parse_suite(raw: Any, *, source: str = "") -> Suite:
    """Validate a suite mapping (as loaded from YAML): its declaration, then what it names (the
    methods, the base scenarios, the objects, the figures) against the registries."""
    from twin.estimators import CONTROLLERS, ESTIMATORS
    from twin.objects import load_catalogue
    from twin.policy import is_policy_name, load_policy

    suite = parse(Suite, raw, "suite")
    if source:
        suite = msgspec.structs.replace(suite, source=source)
    for i, m in enumerate(suite.methods):
        if m.estimator not in ESTIMATORS:
            raise TwinConfigError(
                f"suite methods[{i}].estimator: must be one of {', '.join(sorted(ESTIMATORS))}; "
                f"got {brief(m.estimator)}"
            )
        if is_policy_name(m.controller):
            load_policy(m.controller)  # importable, and a callable
        elif m.controller not in CONTROLLERS:
            raise TwinConfigError(
                f"suite methods[{i}].controller: must be one of {', '.join(sorted(CONTROLLERS))}; "
                f"got {brief(m.controller)}"
            )
    for b in names(suite.base):
        braw, bsrc = _base_raw(b)
        try:
            parse_scenario(braw, source=bsrc)
        except TwinConfigError as e:
            raise TwinConfigError(f"suite base {brief(b)}: {e}") from None
        phases = [st.get("phase") for st in braw.get("steps", []) if isinstance(st, dict)]
        if "lift" not in phases:
            raise TwinConfigError(f"suite base {brief(b)}: needs a lift step (the trial's hold follows it)")
    cat = load_catalogue()
    for o in names(suite.objects):
        if o not in cat:
            raise TwinConfigError(
                f"suite objects: {brief(o)} is not in the catalogue; known: {', '.join(sorted(cat))}"
            )
    for f in suite.figures:
        _base_raw(f)
    return suite


def list_suites() -> list[str]:
    return list_named(SUITE_DIR)


def load_suite(name_or_path: str | Path) -> Suite:
    """A packaged suite (twin/suites/<name>.yaml) by name, or a YAML file by path."""
    return load_named(name_or_path, SUITE_DIR, "suite", parse_suite)


# -- trials ---------------------------------------------------------------------------------------------
def _u(rng: np.random.Generator, r: Any) -> float:
    lo, hi = pair(r)
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


def generate_trials(suite: Suite) -> list[Trial]:
    """The suite's trials, deterministic from ``suite.seed`` (the same list for every method)."""
    from twin.objects import get_object

    rng = np.random.default_rng(suite.seed)
    bases, objects = names(suite.base), names(suite.objects)
    trials = []
    for i in range(suite.trials):
        # fixed draw order: every value is drawn whether or not it is used
        seed = int(rng.integers(0, 2**31 - 1))
        base = bases[int(rng.integers(len(bases)))]
        obj_pick = int(rng.integers(max(1, len(objects))))
        mu = _u(rng, suite.mu)
        mass_factor = _u(rng, suite.mass_factor)
        wet = bool(rng.random() < suite.wet.probability)
        wet_onset = _u(rng, suite.event_time_s)
        wet_ramp = _u(rng, suite.wet.ramp_s)
        wet_factor = _u(rng, suite.wet.factor)
        step = bool(rng.random() < suite.mass_step.probability)
        step_onset = _u(rng, suite.event_time_s)
        step_inc = _u(rng, suite.mass_step.increase)
        shake = bool(rng.random() < suite.shake.probability)
        amp = _u(rng, suite.shake.amplitude_m)
        speed = _u(rng, suite.shake.speed)
        acc = _u(rng, suite.shake.acceleration)
        reps = pair(suite.shake.repeat)
        rep = int(rng.integers(reps[0], reps[1] + 1))
        noise = _u(rng, suite.sensor_noise_n) if suite.sensor_noise_n is not None else None
        if objects:
            obj = objects[obj_pick]
        else:
            obj = str(_base_raw(base)[0]["object"])
        mass0 = get_object(obj).mass_kg(0.0) * mass_factor
        trials.append(
            Trial(
                index=i,
                seed=seed,
                base=base,
                object=obj,
                mu=round(mu, 4),
                mass_kg=round(mass0, 5),
                wet=wet,
                wet_onset_s=round(wet_onset, 3) if wet else None,
                wet_ramp_s=round(wet_ramp, 3) if wet else None,
                wet_factor=round(wet_factor, 4) if wet else None,
                mass_step=step,
                mass_step_onset_s=round(step_onset, 3) if step else None,
                mass_step_ramp_s=suite.mass_step.ramp_s if step else None,
                mass_step_increase=round(step_inc, 4) if step else None,
                shake=shake,
                shake_amplitude_m=round(amp, 4) if shake else None,
                shake_speed=round(speed, 3) if shake else None,
                shake_acceleration=round(acc, 3) if shake else None,
                shake_repeat=rep if shake else None,
                sensor_noise_n=round(noise, 6) if noise is not None else None,
                hold_s=suite.hold_s,
                duration_s=suite.duration_s,
            )
        )
    return trials


def _lift_height_m(steps: list[Any]) -> float:
    z = 0.08
    for s in steps:
        if isinstance(s, Mapping) and s.get("phase") == "lift" and "arm" in s:
            moves = s["arm"].get("moves") or []
            if moves:
                z = float(moves[-1]["to"][2])
    return z


def trial_scenario_dict(trial: Trial, *, suite_name: str = "suite") -> dict[str, Any]:
    """The trial's scenario mapping: the base's YAML with object, schedules, noise and steps replaced."""
    raw = copy.deepcopy(_base_raw(trial.base)[0])
    raw["name"] = f"{suite_name}-{trial.index:03d}"
    raw["description"] = f"trial {trial.index} of suite {suite_name} (base {trial.base})"
    raw["object"] = trial.object
    raw["seed"] = trial.seed
    raw["duration_s"] = trial.duration_s
    if trial.wet and trial.wet_onset_s is not None and trial.wet_ramp_s is not None:
        raw["mu"] = {
            "schedule": [
                [0.0, trial.mu],
                [trial.wet_onset_s, trial.mu],
                [trial.wet_onset_s + trial.wet_ramp_s, trial.mu_final],
            ]
        }
    else:
        raw["mu"] = trial.mu
    if trial.mass_step and trial.mass_step_onset_s is not None and trial.mass_step_ramp_s is not None:
        t0 = trial.mass_step_onset_s
        raw["mass_kg"] = {
            "schedule": [
                [0.0, trial.mass_kg],
                [t0, trial.mass_kg],
                [t0 + trial.mass_step_ramp_s, trial.mass_final_kg],
            ]
        }
    else:
        raw["mass_kg"] = trial.mass_kg
    if trial.sensor_noise_n is not None:
        raw["sensor_noise_n"] = trial.sensor_noise_n
    steps = list(raw["steps"])
    i_lift = max(i for i, s in enumerate(steps) if s.get("phase") == "lift")
    tail_from = next(
        (i for i, s in enumerate(steps) if i > i_lift and s.get("phase") in ("replace", "unload", "release")),
        len(steps),
    )
    z = _lift_height_m(steps)
    new_steps = [*steps[: i_lift + 1], {"phase": "hold", "until": "duration", "duration_s": trial.hold_s}]
    if trial.shake:
        new_steps.append(
            {
                "phase": "hold",
                "arm": {
                    "repeat": trial.shake_repeat,
                    "moves": [
                        {"to": [trial.shake_amplitude_m, 0, z], "speed": trial.shake_speed,
                         "acceleration": trial.shake_acceleration},
                        {"to": [0.0, 0, z], "speed": trial.shake_speed,
                         "acceleration": trial.shake_acceleration},
                    ],
                },
            }
        )  # fmt: skip
        new_steps.append({"phase": "hold", "until": "duration", "duration_s": 0.5})
    new_steps += steps[tail_from:]
    raw["steps"] = new_steps
    return raw


def build_scenario(
    trial: Trial, *, suite_name: str = "suite", overrides: Sequence[tuple[str, Any]] = ()
) -> Scenario:
    """The trial as a validated :class:`Scenario`, with a method's ``set`` ``overrides`` applied."""
    raw = apply_overrides(trial_scenario_dict(trial, suite_name=suite_name), overrides, "scenario")
    return parse_scenario(raw, source=f"{suite_name}#{trial.index}")
