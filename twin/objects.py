"""Object catalogue of the twin and time schedules (pure Python + PyYAML, no simulator).

A catalogue entry (``twin/data/objects.yaml``) gives an object's geometry (a primitive: sphere,
cylinder, box or ellipsoid, sizes in m), its mass, friction mu, surface compliance and the
contact threshold force the paper sets per object weight (F_n_thr).

Any numeric property that may change during a run (``mass_kg``, ``mu``) is a :class:`Schedule`:
in YAML either a plain number or a piecewise-linear schedule over time,
``{schedule: [[t0_s, v0], [t1_s, v1], ...]}``, held constant before the first and after the last
knot. Malformed values raise :class:`~twin.errors.TwinConfigError` naming the key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from twin.errors import TwinConfigError, brief

__all__ = [
    "DEFAULT_CATALOGUE",
    "SHAPES",
    "ObjectSpec",
    "Schedule",
    "get_object",
    "load_catalogue",
    "parse_schedule",
]

DEFAULT_CATALOGUE = Path(__file__).with_name("data") / "objects.yaml"

#: shape -> required size keys (m)
SHAPES: dict[str, tuple[str, ...]] = {
    "sphere": ("radius_m",),
    "cylinder": ("radius_m", "height_m"),
    "box": ("half_extents_m",),
    "ellipsoid": ("semi_axes_m",),
}


@dataclass(frozen=True, slots=True)
class Schedule:
    """A value over time: constant, or piecewise linear through knots (t_s, value).

    Before the first knot the first value holds, after the last the last value holds.
    """

    times_s: tuple[float, ...]
    values: tuple[float, ...]

    @classmethod
    def constant(cls, value: float) -> Schedule:
        return cls((0.0,), (float(value),))

    @property
    def is_constant(self) -> bool:
        return len(set(self.values)) == 1

    def __call__(self, t_s: float) -> float:
        ts, vs = self.times_s, self.values
        if len(ts) == 1 or t_s <= ts[0]:
            return vs[0]
        if t_s >= ts[-1]:
            return vs[-1]
        # few knots: a linear scan beats numpy's call overhead
        for i in range(1, len(ts)):
            if t_s < ts[i]:
                t0, t1 = ts[i - 1], ts[i]
                w = (t_s - t0) / (t1 - t0)
                return vs[i - 1] + w * (vs[i] - vs[i - 1])
        return vs[-1]

    def scaled(self, factor: float) -> Schedule:
        return Schedule(self.times_s, tuple(v * factor for v in self.values))

    def to_yaml(self) -> float | dict[str, list[list[float]]]:
        if len(self.values) == 1:
            return self.values[0]
        return {"schedule": [[t, v] for t, v in zip(self.times_s, self.values, strict=True)]}


def _number(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TwinConfigError(f"{key} must be a number, got {brief(value)}")
    try:
        v = float(value)
    except OverflowError:  # an int too large for a float
        v = math.inf
    if not math.isfinite(v):
        raise TwinConfigError(f"{key} must be finite, got {brief(value)}")
    return v


def parse_schedule(
    value: Any, key: str, *, minimum: float | None = None, strict_min: bool = False
) -> Schedule:
    """A number or ``{schedule: [[t_s, v], ...]}`` (or an existing :class:`Schedule`) as a Schedule.

    Args:
        value: the YAML value.
        key: the config key, named in error messages.
        minimum: values must be >= minimum (> minimum when ``strict_min``).
    """
    if isinstance(value, Schedule):
        sched = value
    elif isinstance(value, Mapping):
        if set(value) != {"schedule"}:
            raise TwinConfigError(
                f"{key} must be a number or {{schedule: [[t_s, value], ...]}}, got keys {brief(list(value))}"
            )
        knots = value["schedule"]
        if not isinstance(knots, list | tuple) or len(knots) == 0:
            raise TwinConfigError(f"{key}.schedule must be a non-empty list of [t_s, value] pairs")
        ts: list[float] = []
        vs: list[float] = []
        for i, knot in enumerate(knots):
            if not isinstance(knot, list | tuple) or len(knot) != 2:
                raise TwinConfigError(f"{key}.schedule[{i}] must be a [t_s, value] pair, got {brief(knot)}")
            ts.append(_number(knot[0], f"{key}.schedule[{i}][0]"))
            vs.append(_number(knot[1], f"{key}.schedule[{i}][1]"))
        for i in range(1, len(ts)):
            if not ts[i] > ts[i - 1]:
                raise TwinConfigError(
                    f"{key}.schedule times must increase strictly; knot {i} has t={ts[i]} after t={ts[i - 1]}"
                )
        sched = Schedule(tuple(ts), tuple(vs))
    else:
        sched = Schedule.constant(_number(value, key))
    if minimum is not None:
        for v in sched.values:
            if (strict_min and not v > minimum) or (not strict_min and not v >= minimum):
                op = ">" if strict_min else ">="
                raise TwinConfigError(f"{key} values must be {op} {minimum}, got {v}")
    return sched


@dataclass(frozen=True, slots=True)
class ObjectSpec:
    """One catalogue object. Sizes in m, mass in kg, compliance per sensing point in mm/N.

    Attributes:
        name: catalogue key.
        shape: one of :data:`SHAPES`.
        size: the shape's sizes (see :data:`SHAPES`), m.
        mass_kg: mass schedule (for the cup: empty mass + fill_level x full water mass).
        mu: friction coefficient schedule (pad-object).
        compliance_mm_per_n: the object's surface compliance per 1 mm^2 sensing point, in series
            with the pad elastomer (0 = rigid).
        contact_threshold_n: the paper's F_n_thr for this object's weight.
        description: free text.
    """

    name: str
    shape: str
    size: dict[str, Any]
    mass_kg: Schedule
    mu: Schedule
    compliance_mm_per_n: float = 0.0
    contact_threshold_n: float = 0.5
    description: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def with_overrides(self, *, mu: Any = None, mass_kg: Any = None) -> ObjectSpec:
        """A copy with mu and/or mass replaced by a number or schedule (validated)."""
        out = self
        if mu is not None:
            out = replace(out, mu=parse_schedule(mu, "mu", minimum=0.0, strict_min=True))
        if mass_kg is not None:
            out = replace(out, mass_kg=parse_schedule(mass_kg, "mass_kg", minimum=0.0, strict_min=True))
        return out

    @property
    def half_extent_z_m(self) -> float:
        """Half height along the object's z axis (how high its centre sits when standing on a table)."""
        s = self.size
        if self.shape == "sphere":
            return float(s["radius_m"])
        if self.shape == "cylinder":
            return float(s["height_m"]) / 2.0
        if self.shape == "box":
            return float(s["half_extents_m"][2])
        return float(s["semi_axes_m"][2])


def _parse_size(shape: str, raw: Mapping[str, Any], key: str) -> dict[str, Any]:
    size: dict[str, Any] = {}
    for name in SHAPES[shape]:
        if name not in raw:
            raise TwinConfigError(f"{key}.{name} is required for shape {brief(shape)}")
        v = raw[name]
        if name in ("half_extents_m", "semi_axes_m"):
            if not isinstance(v, list | tuple) or len(v) != 3:
                raise TwinConfigError(f"{key}.{name} must be a list of 3 numbers, got {brief(v)}")
            vals = [_number(x, f"{key}.{name}[{i}]") for i, x in enumerate(v)]
            if min(vals) <= 0:
                raise TwinConfigError(f"{key}.{name} must be > 0, got {vals}")
            size[name] = tuple(vals)
        else:
            x = _number(v, f"{key}.{name}")
            if x <= 0:
                raise TwinConfigError(f"{key}.{name} must be > 0, got {x}")
            size[name] = x
    return size


def _parse_object(name: str, raw: Any) -> ObjectSpec:
    key = f"objects.{name}"
    if not isinstance(raw, Mapping):
        raise TwinConfigError(f"{key} must be a mapping, got {type(raw).__name__}")
    shape = raw.get("shape")
    if shape not in SHAPES:
        raise TwinConfigError(f"{key}.shape must be one of {', '.join(SHAPES)}; got {brief(shape)}")
    size = _parse_size(shape, raw, key)
    if "mass_kg" in raw:
        mass = parse_schedule(raw["mass_kg"], f"{key}.mass_kg", minimum=0.0, strict_min=True)
    elif "empty_mass_kg" in raw:
        # a container: mass = empty + fill_level * full contents
        empty = _number(raw["empty_mass_kg"], f"{key}.empty_mass_kg")
        full = _number(raw.get("contents_full_kg", 0.0), f"{key}.contents_full_kg")
        fill = parse_schedule(raw.get("fill_level", 0.0), f"{key}.fill_level", minimum=0.0)
        if max(fill.values) > 1.0:
            raise TwinConfigError(f"{key}.fill_level values must be in [0, 1], got {max(fill.values)}")
        if empty <= 0 or full < 0:
            raise TwinConfigError(f"{key}: empty_mass_kg must be > 0 and contents_full_kg >= 0")
        mass = Schedule(fill.times_s, tuple(empty + f * full for f in fill.values))
    else:
        raise TwinConfigError(f"{key} needs mass_kg (or empty_mass_kg + contents_full_kg + fill_level)")
    if "mu" not in raw:
        raise TwinConfigError(f"{key}.mu is required")
    mu = parse_schedule(raw["mu"], f"{key}.mu", minimum=0.0, strict_min=True)
    compliance = _number(raw.get("compliance_mm_per_n", 0.0), f"{key}.compliance_mm_per_n")
    if compliance < 0:
        raise TwinConfigError(f"{key}.compliance_mm_per_n must be >= 0, got {compliance}")
    thr = _number(raw.get("contact_threshold_n", 0.5), f"{key}.contact_threshold_n")
    if thr <= 0:
        raise TwinConfigError(f"{key}.contact_threshold_n must be > 0, got {thr}")
    known = {
        *SHAPES[shape],
        "shape",
        "mass_kg",
        "empty_mass_kg",
        "contents_full_kg",
        "fill_level",
        "mu",
        "compliance_mm_per_n",
        "contact_threshold_n",
        "description",
    }
    extra = {k: v for k, v in raw.items() if k not in known}
    return ObjectSpec(
        name=name,
        shape=shape,
        size=size,
        mass_kg=mass,
        mu=mu,
        compliance_mm_per_n=compliance,
        contact_threshold_n=thr,
        description=str(raw.get("description", "")),
        extra=extra,
    )


def load_catalogue(path: str | Path | None = None) -> dict[str, ObjectSpec]:
    """All objects of a catalogue file (default: the packaged ``twin/data/objects.yaml``)."""
    from twin.yamlfiles import read_yaml

    p = Path(path) if path is not None else DEFAULT_CATALOGUE
    raw = read_yaml(p, "object catalogue")
    if not isinstance(raw, Mapping) or not isinstance(raw.get("objects"), Mapping):
        raise TwinConfigError(f"object catalogue {brief(str(p))} needs a top-level 'objects' mapping")
    return {str(name): _parse_object(str(name), entry) for name, entry in raw["objects"].items()}


def get_object(
    name: str, *, catalogue: Mapping[str, ObjectSpec] | None = None, **overrides: Any
) -> ObjectSpec:
    """One object by name, with optional ``mu`` / ``mass_kg`` overrides; unknown names list the known ones."""
    cat = catalogue if catalogue is not None else load_catalogue()
    if name not in cat:
        raise TwinConfigError(f"object: unknown object {brief(name)}; known: {', '.join(sorted(cat))}")
    return cat[name].with_overrides(**overrides)
