"""Scenario YAML: the packaged ones load; every malformed input is an error naming its key."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from controllers import Phase
from twin.errors import TwinConfigError
from twin.scenario import SCENARIO_DIR, list_scenarios, load_scenario, parse_scenario

BASE = {
    "name": "t",
    "object": "cup",
    "steps": [
        {"phase": "reach"},
        {"phase": "load"},
        {"phase": "lift", "arm": {"moves": [{"to": [0, 0, 0.05]}]}},
        {"phase": "hold", "duration_s": 1.0},
        {"phase": "release", "duration_s": 0.5},
    ],
}


def test_packaged_scenarios_cover_the_paper_and_every_catalogue_object():
    names = list_scenarios()
    assert {"cup_watering", "shake"} <= set(names)
    from twin.objects import load_catalogue

    for obj in load_catalogue():
        assert f"pick_{obj}" in names
    for n in names:
        s = load_scenario(n)
        assert s.steps[0].phase is Phase.REACH
        assert [st.phase for st in s.steps][-1] is Phase.RELEASE


def test_cup_watering_pours_during_the_hold_and_shake_uses_the_papers_motion():
    cup = load_scenario("cup_watering")
    assert cup.mu(0.0) == 0.8 and cup.mu(8.0) == 0.5 and cup.mu(6.5) == pytest.approx(0.65)
    assert cup.mass_kg(8.0) > cup.mass_kg(5.0)
    phases = [s.phase for s in cup.steps]
    for p in Phase:
        assert p in phases
    shake = load_scenario("shake")
    fast = [m for s in shake.steps for m in s.moves if m.speed == 3.0]
    assert len(fast) == 6 and all(m.acceleration == 3.0 for m in fast)


def test_defaults_for_until():
    s = parse_scenario(BASE)
    assert [st.until for st in s.steps] == ["contact", "load_done", "arm_done", "duration", "duration"]


def test_load_by_path(tmp_path):
    p = tmp_path / "mine.yaml"
    p.write_text(yaml.safe_dump(BASE))
    assert load_scenario(str(p)).name == "t"


def _bad(path, value):
    raw = copy.deepcopy(BASE)
    node = raw
    for k in path[:-1]:
        node = node[k]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return raw


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        (("colour",), "red", "colour: unknown key; known: catalogue, control_hz"),
        (("object",), "teapot", "object: must be one of balloon"),
        (("name",), KeyError, "name: required"),
        (("mu",), -0.2, "mu values must be > 0"),
        (("mu",), {"schedule": [[1.0, 0.5], [0.5, 0.4]]}, "increase strictly"),
        (("mass_kg",), "heavy", "mass_kg: must be float"),
        (("duration_s",), 0, "duration_s: must be > 0"),
        (("seed",), -1, "seed: must be >= 0"),
        (("grasp",), {"cf_taget": 0.3}, "grasp: unknown key.*'cf_taget'"),
        (("grasp",), {"cf_target": 1.5}, "grasp: cf_target must be in"),
        (("estimator",), {"n_particles": 1}, "estimator: n_particles"),
        (("estimator",), {"resampler": "x"}, "estimator: unknown resampler"),
        (("fixed_force",), {"force_set_n": -1}, "fixed_force: force_set_n"),
        (("estimator",), {"paper": {"sigma_o": 0}}, "estimator.paper: sigma_o"),
        (("estimator",), {"field": {"noise": 1}}, "estimator.field: .*noise"),
        (("risk",), {"mu_quantile": 1.0}, r"risk\.mu_quantile: must be < 1"),
        (("risk",), {"quantile": 0.1}, "risk.quantile: unknown key; known: mu_quantile"),
        (("steps", 0, "phase"), "grab", r"steps\[0\]\.phase: must be one of .*reach.*; got 'grab'"),
        (("steps", 3, "until"), "forever", r"steps\[3\]\.until: must be one of"),
        (("steps", 3, "duration_s"), KeyError, r"steps\[3\].duration_s is required"),
        (("steps", 2, "arm"), {"moves": [{"to": [0, 0]}]}, r"steps\[2\].arm.moves\[0\].to"),
        (("steps", 2, "arm"), {"moves": [{"to": [0, 0, 1], "speed": 0}]}, r"moves\[0\]\.speed: must be > 0"),
        (("steps", 2, "arm"), {"moves": [], "repeat": 1}, r"steps\[2\]\.arm\.moves: must be a non-empty"),
        (("steps", 2, "arm"), {"moves": [{"to": [0, 0, 1]}], "repeat": 0}, r"repeat: must be >= 1"),
        (("steps", 2, "jump"), 1, r"steps\[2\]\.jump: unknown key"),
        (("steps",), [], "steps: must be a non-empty list"),
        (("start",), {"width": 3}, "start.width: unknown key"),
    ],
)
def test_malformed_scenarios_name_the_key(path, value, match):
    with pytest.raises(TwinConfigError, match=match):
        parse_scenario(_bad(path, value))


def test_first_step_must_be_reach():
    raw = copy.deepcopy(BASE)
    raw["steps"] = raw["steps"][1:]
    with pytest.raises(TwinConfigError, match=r"steps\[0\]\.phase: must be reach"):
        parse_scenario(raw)


def test_unknown_scenario_lists_the_known_ones(tmp_path):
    with pytest.raises(TwinConfigError, match=r"known: .*cup_watering"):
        load_scenario("nope")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed")
    with pytest.raises(TwinConfigError, match="not valid YAML"):
        load_scenario(str(bad))
    assert SCENARIO_DIR.is_dir()


def test_an_object_of_your_own_by_name_from_a_catalogue_beside_the_scenario(tmp_path: Path) -> None:
    """`catalogue:` in a scenario names a catalogue file of your own (relative to the scenario); its
    objects join the packaged ones, the twin loads the object from it, and a run grasps it."""
    import json

    from twin.cli import main

    (tmp_path / "mine.yaml").write_text(
        "objects:\n  strawberry:\n    shape: ellipsoid\n    semi_axes_m: [0.022, 0.022, 0.025]\n"
        "    mass_kg: 0.02\n    mu: 0.6\n    compliance_mm_per_n: 4.0\n    contact_threshold_n: 0.3\n"
    )
    lift = {"moves": [{"to": [0, 0, 0.05], "speed": 0.1, "acceleration": 0.5}]}
    hold = {"phase": "hold", "until": "duration", "duration_s": 1.0}
    steps = [
        {"phase": "reach", "timeout_s": 8},
        {"phase": "load", "timeout_s": 2},
        {"phase": "lift", "arm": lift},
        hold,
    ]
    scenario = {"name": "pick_strawberry", "object": "strawberry", "catalogue": "mine.yaml", "duration_s": 12,
                "steps": steps}  # fmt: skip
    path = tmp_path / "pick_strawberry.yaml"
    path.write_text(yaml.safe_dump(scenario))
    sc = load_scenario(path)
    assert sc.object == "strawberry" and sc.catalogue == str((tmp_path / "mine.yaml").resolve())
    assert sc.object_spec().mass_kg.values == (0.02,)
    out = tmp_path / "s.json"
    assert main(["run", "--scenario", str(path), "--fast", "--headless", "-q", "--summary", str(out)]) == 0
    assert json.loads(out.read_text())["held"] is True
    # a packaged object still works beside it; an unknown one says where objects come from
    assert load_scenario(path, [("object", "cup")]).catalogue is None
    with pytest.raises(TwinConfigError, match="catalogue:"):
        load_scenario(path, [("catalogue", None), ("object", "strawberry")])
