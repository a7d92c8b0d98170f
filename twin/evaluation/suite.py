"""Evaluation suites: a YAML file that says which methods run on how many randomized trials, and
over which ranges the trials are drawn.

Schema (every key is checked; an unknown key or a bad value is a :class:`TwinConfigError` that
names it)::

    name: standard                     # required, str
    description: ...                   # optional, str
    seed: 0                            # master seed (default 0): the trials follow from it alone
    held_out: false                    # true: nothing is tuned on this suite (no tuning seed)
    trials: 40                         # required, int >= 1
    methods:                           # optional (default: the five below)
      - {estimator: paper, controller: paper}
      - {estimator: field, controller: paper}
      - {estimator: field, controller: risk_aware}
      - {estimator: paper, controller: fixed_force}
      - {estimator: paper, controller: oracle}   # the ground-truth reference (evaluation only)
    base: [pick_cup]                   # base scenario(s), names or YAML paths; one drawn per trial
    objects: [cup, kiwifruit]          # optional: catalogue objects drawn per trial (default: the base's)
    mu: [0.2, 1.2]                     # initial mu, uniform
    wet:                               # dry -> wet: mu falls to mu * factor over ramp_s during the hold
      probability: 0.3
      factor: [0.5, 0.8]
      ramp_s: [2.0, 3.0]
    mass_factor: [0.8, 1.5]            # x the object's catalogue mass
    mass_step:                         # the load step: + increase x mass over ramp_s during the hold
      probability: 0.5
      increase: [0.5, 1.5]
      ramp_s: 0.1
    event_time_s: [6.5, 7.5]           # onset of the wet ramp and of the load step (run time [s])
    hold_s: 9.0                        # length of the static hold step that holds the events [s]
    shake:                             # after the static hold: back-and-forth moveL along x
      probability: 0.3
      amplitude_m: [0.1, 0.3]
      speed: [0.5, 3.0]                # moveL speed [m/s]
      acceleration: [1.0, 3.0]         # moveL acceleration [m/s^2]
      repeat: [1, 3]                   # ints, inclusive
    sensor_noise_n: [0.0, 0.004]       # tactile noise per point component [N]; number or range
    duration_s: 20                     # hard stop of each run [s]
    figures: [cup_watering, shake]     # scenarios run unchanged for the paper's figure (default)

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
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from twin.errors import TwinConfigError, brief
from twin.scenario import SCENARIO_DIR, Scenario, parse_scenario
from twin.validate import MAX_DURATION_S, check_keys, integer, mapping, number
from twin.validate import seed as validate_seed
from twin.yamlfiles import list_named, load_named, read_mapping, resolve_named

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


@dataclass(frozen=True, slots=True)
class Method:
    estimator: str
    controller: str

    @property
    def label(self) -> str:
        return f"{self.estimator}/{self.controller}"


#: the controller that reads the ground truth: the reference the other methods are paired with
ORACLE_CONTROLLER = "oracle"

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


@dataclass(frozen=True, slots=True)
class Suite:
    name: str
    trials: int
    description: str = ""
    seed: int = 0
    held_out: bool = False
    methods: tuple[Method, ...] = DEFAULT_METHODS
    base: tuple[str, ...] = DEFAULT_BASE
    objects: tuple[str, ...] = ()
    mu: Range = (0.2, 1.2)
    wet_probability: float = 0.3
    wet_factor: Range = (0.5, 0.8)
    wet_ramp_s: Range = (2.0, 3.0)
    mass_factor: Range = (1.0, 1.0)
    mass_step_probability: float = 0.5
    mass_step_increase: Range = (0.5, 1.5)
    mass_step_ramp_s: float = 0.1
    event_time_s: Range = (6.5, 7.5)
    hold_s: float = 9.0
    shake_probability: float = 0.3
    shake_amplitude_m: Range = (0.1, 0.3)
    shake_speed: Range = (0.5, 3.0)
    shake_acceleration: Range = (1.0, 3.0)
    shake_repeat: tuple[int, int] = (1, 3)
    sensor_noise_n: Range | None = None
    duration_s: float = 20.0
    figures: tuple[str, ...] = ("cup_watering", "shake")
    source: str = ""

    @property
    def tuning_seed(self) -> int | None:
        """The seed parameters may be tuned on: the suite's own, or None for a held-out suite."""
        return None if self.held_out else self.seed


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
def _range(v: Any, key: str, *, minimum: float | None = None, maximum: float | None = None) -> Range:
    if isinstance(v, list | tuple):
        if len(v) != 2:
            raise TwinConfigError(f"{key} must be [low, high] or a number, got {brief(v)}")
        lo, hi = number(v[0], f"{key}[0]"), number(v[1], f"{key}[1]")
    else:
        lo = hi = number(v, key)
    if lo > hi:
        raise TwinConfigError(f"{key} must have low <= high, got [{lo}, {hi}]")
    if minimum is not None and lo < minimum:
        raise TwinConfigError(f"{key} must be >= {minimum}, got {lo}")
    if maximum is not None and hi > maximum:
        raise TwinConfigError(f"{key} must be <= {maximum}, got {hi}")
    return (lo, hi)


def _probability(v: Any, key: str) -> float:
    p = number(v, key, minimum=0.0)
    if p > 1.0:
        raise TwinConfigError(f"{key} must be in [0, 1], got {brief(p)}")
    return p


def _names(v: Any, key: str) -> tuple[str, ...]:
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
        raise TwinConfigError(f"{key} must be a name or a non-empty list of names, got {brief(v)}")
    return tuple(v)


def _base_raw(name: str) -> tuple[dict[str, Any], str]:
    """The YAML mapping of a base scenario (a packaged name or a path) and where it came from."""
    try:
        p = resolve_named(name, SCENARIO_DIR, "scenario")
        return read_mapping(p, "scenario file"), str(p)
    except TwinConfigError as e:
        raise TwinConfigError(f"base: {e}") from None


_TOP_KEYS = {
    "name", "description", "seed", "held_out", "trials", "methods", "base", "objects", "mu", "wet",
    "mass_factor", "mass_step", "event_time_s", "hold_s", "shake", "sensor_noise_n", "duration_s", "figures",
}  # fmt: skip


def _known_estimator(name: Any) -> bool:
    from twin.estimators import ESTIMATORS

    return isinstance(name, str) and name in ESTIMATORS


def parse_suite(raw: Any, *, source: str = "") -> Suite:
    """Validate a suite mapping (as loaded from YAML)."""
    from twin.estimators import CONTROLLERS, ESTIMATORS
    from twin.objects import load_catalogue

    m = mapping(raw, "suite")
    check_keys(m, "", _TOP_KEYS)
    name = m.get("name")
    if not isinstance(name, str) or not name:
        raise TwinConfigError("name is required and must be a non-empty string")
    if "trials" not in m:
        raise TwinConfigError(f"trials is required: an int in 1..{MAX_TRIALS}")
    trials = integer(m["trials"], "trials", minimum=1, maximum=MAX_TRIALS)
    seed = validate_seed(m.get("seed", 0))
    kw: dict[str, Any] = {"name": name, "trials": trials, "seed": seed, "source": source}
    kw["description"] = str(m.get("description", ""))
    if "held_out" in m:
        if not isinstance(m["held_out"], bool):
            raise TwinConfigError(f"held_out must be true or false, got {brief(m['held_out'])}")
        kw["held_out"] = m["held_out"]
    if "methods" in m:
        ms = m["methods"]
        if not isinstance(ms, list) or not ms:
            raise TwinConfigError("methods must be a non-empty list of {estimator, controller}")
        methods = []
        for i, x in enumerate(ms):
            k = f"methods[{i}]"
            mm = mapping(x, k)
            check_keys(mm, k, {"estimator", "controller"})
            est, ctl = mm.get("estimator", "paper"), mm.get("controller", "paper")
            if not _known_estimator(est):
                raise TwinConfigError(
                    f"{k}.estimator must be one of {', '.join(sorted(ESTIMATORS))}; got {brief(est)}"
                )
            if ctl not in CONTROLLERS:
                raise TwinConfigError(
                    f"{k}.controller must be one of {', '.join(sorted(CONTROLLERS))}; got {brief(ctl)}"
                )
            methods.append(Method(str(est), str(ctl)))
        if len(set(methods)) != len(methods):
            raise TwinConfigError("methods: each {estimator, controller} pair may appear once")
        kw["methods"] = tuple(methods)
    if "base" in m:
        kw["base"] = _names(m["base"], "base")
    for b in kw.get("base", DEFAULT_BASE):
        braw, bsrc = _base_raw(b)
        try:
            parse_scenario(braw, source=bsrc)
        except TwinConfigError as e:
            raise TwinConfigError(f"base {brief(b)}: {e}") from None
        phases = [s.get("phase") for s in braw.get("steps", []) if isinstance(s, dict)]
        if "lift" not in phases:
            raise TwinConfigError(f"base {brief(b)}: needs a lift step (the trial's hold follows it)")
    if "objects" in m:
        objs = _names(m["objects"], "objects")
        cat = load_catalogue()
        for o in objs:
            if o not in cat:
                raise TwinConfigError(
                    f"objects: {brief(o)} is not in the catalogue; known: {', '.join(sorted(cat))}"
                )
        kw["objects"] = objs
    if "mu" in m:
        kw["mu"] = _range(m["mu"], "mu", minimum=1e-3)
    if "wet" in m:
        w = mapping(m["wet"], "wet")
        check_keys(w, "wet", {"probability", "factor", "ramp_s"})
        if "probability" in w:
            kw["wet_probability"] = _probability(w["probability"], "wet.probability")
        if "factor" in w:
            kw["wet_factor"] = _range(w["factor"], "wet.factor", minimum=1e-3, maximum=1.0)
        if "ramp_s" in w:
            kw["wet_ramp_s"] = _range(w["ramp_s"], "wet.ramp_s", minimum=1e-3)
    if "mass_factor" in m:
        kw["mass_factor"] = _range(m["mass_factor"], "mass_factor", minimum=1e-3)
    if "mass_step" in m:
        s = mapping(m["mass_step"], "mass_step")
        check_keys(s, "mass_step", {"probability", "increase", "ramp_s"})
        if "probability" in s:
            kw["mass_step_probability"] = _probability(s["probability"], "mass_step.probability")
        if "increase" in s:
            kw["mass_step_increase"] = _range(s["increase"], "mass_step.increase", minimum=0.0)
        if "ramp_s" in s:
            kw["mass_step_ramp_s"] = number(s["ramp_s"], "mass_step.ramp_s", minimum=0.0, strict=True)
    if "event_time_s" in m:
        kw["event_time_s"] = _range(m["event_time_s"], "event_time_s", minimum=0.0)
    if "hold_s" in m:
        kw["hold_s"] = number(m["hold_s"], "hold_s", minimum=0.0, strict=True)
    if "shake" in m:
        s = mapping(m["shake"], "shake")
        check_keys(s, "shake", {"probability", "amplitude_m", "speed", "acceleration", "repeat"})
        if "probability" in s:
            kw["shake_probability"] = _probability(s["probability"], "shake.probability")
        if "amplitude_m" in s:
            kw["shake_amplitude_m"] = _range(s["amplitude_m"], "shake.amplitude_m", minimum=1e-3, maximum=0.5)
        if "speed" in s:
            kw["shake_speed"] = _range(s["speed"], "shake.speed", minimum=1e-3)
        if "acceleration" in s:
            kw["shake_acceleration"] = _range(s["acceleration"], "shake.acceleration", minimum=1e-3)
        if "repeat" in s:
            r = s["repeat"]
            rr = r if isinstance(r, list) else [r, r]
            ints = all(isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= 1000 for x in rr)
            if len(rr) != 2 or not ints:
                raise TwinConfigError(
                    f"shake.repeat must be an int in 1..1000 or [low, high] of such ints, got {brief(r)}"
                )
            if rr[0] > rr[1]:
                raise TwinConfigError(f"shake.repeat must have low <= high, got {brief(r)}")
            kw["shake_repeat"] = (rr[0], rr[1])
    if "sensor_noise_n" in m:
        kw["sensor_noise_n"] = _range(m["sensor_noise_n"], "sensor_noise_n", minimum=0.0)
    if "duration_s" in m:
        kw["duration_s"] = number(
            m["duration_s"], "duration_s", minimum=0.0, strict=True, maximum=MAX_DURATION_S
        )
    if "figures" in m:
        figs = m["figures"]
        kw["figures"] = () if figs in ([], None) else _names(figs, "figures")
        for f in kw["figures"]:
            _base_raw(f)
    suite = Suite(**kw)
    if suite.event_time_s[1] + max(suite.wet_ramp_s[1], suite.mass_step_ramp_s) > suite.duration_s:
        raise TwinConfigError("event_time_s: the events must end before duration_s")
    return suite


def list_suites() -> list[str]:
    return list_named(SUITE_DIR)


def load_suite(name_or_path: str | Path) -> Suite:
    """A packaged suite (twin/suites/<name>.yaml) by name, or a YAML file by path."""
    return load_named(name_or_path, SUITE_DIR, "suite", parse_suite)


# -- trials ---------------------------------------------------------------------------------------------
def _u(rng: np.random.Generator, r: Range) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def generate_trials(suite: Suite) -> list[Trial]:
    """The suite's trials, deterministic from ``suite.seed`` (the same list for every method)."""
    from twin.objects import get_object

    rng = np.random.default_rng(suite.seed)
    trials = []
    for i in range(suite.trials):
        # fixed draw order: every value is drawn whether or not it is used
        seed = int(rng.integers(0, 2**31 - 1))
        base = suite.base[int(rng.integers(len(suite.base)))]
        obj_pick = int(rng.integers(max(1, len(suite.objects))))
        mu = _u(rng, suite.mu)
        mass_factor = _u(rng, suite.mass_factor)
        wet = bool(rng.random() < suite.wet_probability)
        wet_onset = _u(rng, suite.event_time_s)
        wet_ramp = _u(rng, suite.wet_ramp_s)
        wet_factor = _u(rng, suite.wet_factor)
        step = bool(rng.random() < suite.mass_step_probability)
        step_onset = _u(rng, suite.event_time_s)
        step_inc = _u(rng, suite.mass_step_increase)
        shake = bool(rng.random() < suite.shake_probability)
        amp = _u(rng, suite.shake_amplitude_m)
        speed = _u(rng, suite.shake_speed)
        acc = _u(rng, suite.shake_acceleration)
        rep = int(rng.integers(suite.shake_repeat[0], suite.shake_repeat[1] + 1))
        noise = _u(rng, suite.sensor_noise_n) if suite.sensor_noise_n is not None else None
        if suite.objects:
            obj = suite.objects[obj_pick]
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
                mass_step_ramp_s=suite.mass_step_ramp_s if step else None,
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


def build_scenario(trial: Trial, *, suite_name: str = "suite") -> Scenario:
    """The trial as a validated :class:`Scenario`."""
    raw = trial_scenario_dict(trial, suite_name=suite_name)
    return parse_scenario(raw, source=f"{suite_name}#{trial.index}")
