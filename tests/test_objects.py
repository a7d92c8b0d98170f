"""Object catalogue and schedules (pure python, no simulator)."""

from __future__ import annotations

import pytest

from twin.errors import TwinConfigError
from twin.objects import Schedule, get_object, load_catalogue, parse_schedule

PAPER_OBJECTS = {"cup", "plastic_chips", "sponge_wipe", "balloon", "soft_toy", "kiwifruit"}


def test_catalogue_holds_the_paper_objects_with_valid_properties():
    cat = load_catalogue()
    assert PAPER_OBJECTS <= set(cat)
    for spec in cat.values():
        assert spec.mass_kg(0.0) > 0 and spec.mu(0.0) > 0 and spec.contact_threshold_n > 0
        assert spec.compliance_mm_per_n >= 0
        # fits the 85 mm stroke across the grasp axis (object y)
        s = spec.size
        if spec.shape in ("sphere", "cylinder"):
            width_m = 2 * s["radius_m"]
        elif spec.shape == "box":
            width_m = 2 * s["half_extents_m"][1]
        else:
            width_m = 2 * s["semi_axes_m"][1]
        assert width_m < 0.085, spec.name
    # the contact threshold is set per object weight: heavier objects get higher thresholds
    by_mass = sorted(cat.values(), key=lambda o: o.mass_kg(0.0))
    assert by_mass[0].contact_threshold_n < by_mass[-1].contact_threshold_n


def test_cup_fill_level_sets_the_mass(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(
        "objects:\n  cup:\n    shape: cylinder\n    radius_m: 0.035\n    height_m: 0.1\n"
        "    empty_mass_kg: 0.01\n    contents_full_kg: 0.2\n"
        "    fill_level: {schedule: [[5.0, 0.0], [8.0, 1.0]]}\n"
        "    mu: {schedule: [[0.0, 0.8], [5.0, 0.8], [8.0, 0.5]]}\n"
    )
    cup = load_catalogue(p)["cup"]
    assert cup.mass_kg(0.0) == pytest.approx(0.01)
    assert cup.mass_kg(6.5) == pytest.approx(0.11)
    assert cup.mass_kg(100.0) == pytest.approx(0.21)
    assert cup.mu(6.5) == pytest.approx(0.65)


def test_schedule_is_piecewise_linear_and_held_at_the_ends():
    s = parse_schedule({"schedule": [[0.0, 0.8], [5.0, 0.8], [8.0, 0.5]]}, "mu")
    assert s(-1.0) == 0.8 and s(2.5) == 0.8 and s(6.5) == pytest.approx(0.65) and s(9.0) == 0.5
    assert parse_schedule(0.3, "mu")(123.0) == 0.3
    assert Schedule.constant(2.0).is_constant


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ("wet", "mu must be a number"),
        ({"schedule": []}, "mu.schedule must be a non-empty list"),
        ({"schedule": [[0.0, 0.8], [0.0, 0.5]]}, "mu.schedule times must increase"),
        ({"schedule": [[0.0]]}, r"mu.schedule\[0\] must be a \[t_s, value\] pair"),
        ({"knots": [[0.0, 1.0]]}, "mu must be a number or"),
        (-0.1, "mu values must be > 0"),
        (float("nan"), "mu must be finite"),
    ],
)
def test_schedule_errors_name_the_key(value, match):
    with pytest.raises(TwinConfigError, match=match):
        parse_schedule(value, "mu", minimum=0.0, strict_min=True)


def test_unknown_object_lists_the_known_ones_and_overrides_apply():
    with pytest.raises(TwinConfigError, match=r"known: .*balloon.*cup"):
        get_object("teapot")
    cup = get_object("cup", mu={"schedule": [[0, 0.8], [1, 0.4]]}, mass_kg=0.2)
    assert cup.mu(1.0) == 0.4 and cup.mass_kg(0.0) == 0.2


def test_bad_catalogue_entries_name_the_key(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("objects:\n  thing:\n    shape: torus\n    mass_kg: 0.1\n    mu: 0.5\n")
    with pytest.raises(TwinConfigError, match=r"objects\.thing\.shape: must be one of sphere"):
        load_catalogue(p)
    p.write_text("objects:\n  thing:\n    shape: sphere\n    mass_kg: 0.1\n    mu: 0.5\n")
    with pytest.raises(TwinConfigError, match=r"objects\.thing radius_m: required"):
        load_catalogue(p)
    entry = "objects:\n  thing:\n    shape: sphere\n    radius_m: 0.1\n    mass_kg: 0.1\n    mu: 0.5\n"
    p.write_text(entry + "    c: 2\n")
    with pytest.raises(TwinConfigError, match=r"objects\.thing c: unknown key; known: .*radius_m"):
        load_catalogue(p)
    with pytest.raises(TwinConfigError, match="not found"):
        load_catalogue(tmp_path / "missing.yaml")
