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
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Any

import msgspec
from msgspec import Meta

from twin.config import Section, meta, parse
from twin.errors import TwinConfigError, brief

__all__ = [
    "DEFAULT_CATALOGUE",
    "SHAPES",
    "Catalogue",
    "ObjectSpec",
    "Schedule",
    "ScheduleSpec",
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
    """A number or ``{schedule: [[t_s, v], ...]}`` (or an existing :class:`Schedule`, or a parsed
    :class:`ScheduleSpec`) as a Schedule.

    Args:
        value: the YAML value.
        key: the config key, named in error messages.
        minimum: values must be >= minimum (> minimum when ``strict_min``).
    """
    if isinstance(value, ScheduleSpec):
        value = msgspec.to_builtins(value)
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


class ScheduleSpec(Section, frozen=True):
    """``{schedule: [[t_s, value], ...]}``: piecewise linear through the knots, times increasing."""

    schedule: Annotated[list[tuple[float, float]], Meta(min_length=1, description="[t_s, value] knots")]


Positive = Annotated[float, Meta(gt=0)]
Value = float | ScheduleSpec


class _Entry(Section, frozen=True, tag_field="shape"):
    """One catalogue object: its mass (``mass_kg``, or a container's ``empty_mass_kg`` +
    ``fill_level`` x ``contents_full_kg``), friction and surface; the shape's sizes in the subclasses."""

    mu: Annotated[Value, meta("pad-object friction: a number or a schedule")]
    mass_kg: Annotated[Value | None, meta("mass: a number or a schedule", "kg")] = None
    empty_mass_kg: Annotated[Positive | None, meta("a container's own mass", "kg")] = None
    contents_full_kg: Annotated[float, meta("its contents when full", "kg", ge=0)] = 0.0
    fill_level: Annotated[Value, meta("0-1, a number or a schedule")] = 0.0
    compliance_mm_per_n: Annotated[
        float, meta("surface compliance per 1 mm^2 point, in series with the pad", "mm/N", ge=0)
    ] = 0.0
    contact_threshold_n: Annotated[float, meta("the paper's F_n_thr for this object's weight", "N", gt=0)] = (
        0.5
    )
    description: str = ""

    def __post_init__(self) -> None:
        if self.mass_kg is None and self.empty_mass_kg is None:
            raise ValueError("mass_kg: required (or empty_mass_kg + contents_full_kg + fill_level)")


class Sphere(_Entry, frozen=True, kw_only=True, tag="sphere"):
    radius_m: Annotated[Positive, meta(unit="m")]


class Cylinder(_Entry, frozen=True, kw_only=True, tag="cylinder"):
    radius_m: Annotated[Positive, meta(unit="m")]
    height_m: Annotated[Positive, meta(unit="m")]


class Box(_Entry, frozen=True, kw_only=True, tag="box"):
    half_extents_m: Annotated[tuple[Positive, Positive, Positive], meta(unit="m")]


class Ellipsoid(_Entry, frozen=True, kw_only=True, tag="ellipsoid"):
    semi_axes_m: Annotated[tuple[Positive, Positive, Positive], meta(unit="m")]


class Catalogue(Section, frozen=True):
    """An object catalogue file: ``objects``, name -> entry (``shape`` picks the entry's sizes)."""

    objects: dict[str, Sphere | Cylinder | Box | Ellipsoid]


_SHAPE_CLASSES: dict[str, type[_Entry]] = {
    "sphere": Sphere,
    "cylinder": Cylinder,
    "box": Box,
    "ellipsoid": Ellipsoid,
}


def _object_spec(name: str, e: _Entry) -> ObjectSpec:
    key = f"objects.{name}"
    shape = str(msgspec.inspect.type_info(type(e)).tag)  # type: ignore[attr-defined]
    size = {k: getattr(e, k) for k in SHAPES[shape]}
    if e.mass_kg is not None:
        mass = parse_schedule(e.mass_kg, f"{key}.mass_kg", minimum=0.0, strict_min=True)
    else:
        fill = parse_schedule(e.fill_level, f"{key}.fill_level", minimum=0.0)
        if max(fill.values) > 1.0:
            raise TwinConfigError(f"{key}.fill_level values must be in [0, 1], got {max(fill.values)}")
        empty = float(e.empty_mass_kg or 0.0)
        mass = Schedule(fill.times_s, tuple(empty + f * e.contents_full_kg for f in fill.values))
    return ObjectSpec(
        name=name,
        shape=shape,
        size=size,
        mass_kg=mass,
        mu=parse_schedule(e.mu, f"{key}.mu", minimum=0.0, strict_min=True),
        compliance_mm_per_n=e.compliance_mm_per_n,
        contact_threshold_n=e.contact_threshold_n,
        description=e.description,
    )


def load_catalogue(path: str | Path | None = None) -> dict[str, ObjectSpec]:
    """All objects of a catalogue file (default: the packaged ``twin/data/objects.yaml``)."""
    from twin.yamlfiles import read_yaml

    p = Path(path) if path is not None else DEFAULT_CATALOGUE
    raw = read_yaml(p, "object catalogue")
    where = f"object catalogue {brief(str(p), quote=False)}"
    if not isinstance(raw, Mapping) or not isinstance(raw.get("objects"), Mapping):
        raise TwinConfigError(f"{where} needs a top-level 'objects' mapping")
    parse(Catalogue, {"objects": {}, **{k: v for k, v in raw.items() if k != "objects"}}, where)
    out = {}
    for name, entry in raw["objects"].items():
        key = f"{where} objects.{brief(name, quote=False)}"
        shape = entry.get("shape") if isinstance(entry, Mapping) else None
        if shape not in _SHAPE_CLASSES:
            raise TwinConfigError(f"{key}.shape: must be one of {', '.join(SHAPES)}; got {brief(shape)}")
        out[str(name)] = _object_spec(str(name), parse(_SHAPE_CLASSES[shape], entry, key))
    return out


def get_object(
    name: str, *, catalogue: Mapping[str, ObjectSpec] | None = None, **overrides: Any
) -> ObjectSpec:
    """One object by name, with optional ``mu`` / ``mass_kg`` overrides; unknown names list the known ones."""
    cat = catalogue if catalogue is not None else load_catalogue()
    if name not in cat:
        raise TwinConfigError(f"object: unknown object {brief(name)}; known: {', '.join(sorted(cat))}")
    return cat[name].with_overrides(**overrides)
