"""The declarative config layer (twin.config): the shipped JSON Schemas and docs tables are those of
the declarations, every YAML of the repository parses, and the example rig file validates against
its schema in an editor's terms (jsonschema) as well as through the parser."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from twin.config import json_schema, schema_path, schema_text
from twin.config_kinds import DOC_TABLES, KINDS, doc_with_table
from twin.yamlfiles import read_mapping

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_the_shipped_schema_and_docs_table_are_the_declarations(kind: str) -> None:
    assert schema_path(kind).read_text() == schema_text(KINDS[kind]), "run python -m twin.config_kinds"
    doc = DOC_TABLES[kind].read_text()
    assert doc_with_table(kind, doc) == doc, "run python -m twin.config_kinds"


def test_the_example_rig_file_validates_in_an_editor_and_parses() -> None:
    jsonschema = pytest.importorskip("jsonschema")
    from twin.real.rig_config import RigConfig

    path = ROOT / "configs" / "rig.example.yaml"
    first = path.read_text().splitlines()[0]
    assert first == "# yaml-language-server: $schema=../twin/schemas/rig.schema.json"
    assert (path.parent / first.split("=", 1)[1]).resolve() == schema_path("rig").resolve()
    data = yaml.safe_load(path.read_text())
    jsonschema.Draft202012Validator(json.loads(schema_path("rig").read_text())).validate(data)
    RigConfig.parse(read_mapping(path, "rig YAML"))
    bad = {**data, "limits": {**data["limits"], "force_cap_n": 1e6}}
    assert not jsonschema.Draft202012Validator(json_schema(RigConfig)).is_valid(bad)


def test_every_yaml_file_of_the_repository_parses() -> None:
    from twin.evaluation.suite import list_suites, load_suite
    from twin.objects import load_catalogue
    from twin.scenario import list_scenarios, load_scenario

    assert len(load_catalogue()) >= 6
    cat = ROOT / "twin" / "data" / "objects.yaml"
    assert cat.read_text().splitlines()[0] == "# yaml-language-server: $schema=../schemas/objects.schema.json"
    for name in list_scenarios():
        load_scenario(name)
        first = (ROOT / "twin" / "scenarios" / f"{name}.yaml").read_text().splitlines()[0]
        assert first == "# yaml-language-server: $schema=../schemas/scenario.schema.json", name
    for name in list_suites():
        load_suite(name)
        first = (ROOT / "twin" / "suites" / f"{name}.yaml").read_text().splitlines()[0]
        assert first == "# yaml-language-server: $schema=../schemas/suite.schema.json", name
    from twin.real.rig_config import RigConfig

    rigs = sorted((ROOT / "configs").glob("*.yaml"))
    assert rigs
    for path in rigs:
        RigConfig.parse(read_mapping(path, "rig YAML"))
    found = {
        p.relative_to(ROOT) for p in ROOT.rglob("*.yaml") if ".venv" not in p.parts and ".git" not in p.parts
    }
    known = {p.relative_to(ROOT) for p in rigs} | {
        p.relative_to(ROOT)
        for d in ("twin/scenarios", "twin/suites", "twin/data")
        for p in (ROOT / d).glob("*.yaml")
    }
    assert found <= known, f"YAML files no test parses: {sorted(map(str, found - known))}"


def test_the_sim_config_is_typed_where_the_old_parser_coerced() -> None:
    from twin.config import parse
    from twin.errors import TwinConfigError
    from twin.sim.backend import SimConfig

    assert parse(SimConfig, {"implicit": False}, "sim config").implicit is False
    with pytest.raises(TwinConfigError, match=r"^sim config implicit: must be bool, got str$"):
        parse(SimConfig, {"implicit": "no"}, "sim config")
    with pytest.raises(TwinConfigError, match=r"^sim config sensor_noise_n: must be >= 0"):
        parse(SimConfig, {"sensor_noise_n": -1.0}, "sim config")
