"""The config kinds declared with :mod:`twin.config`, and the files made from their declarations:
the JSON Schemas shipped in ``twin/schemas/`` (editors validate and complete the YAML files with
them: the example files carry a ``yaml-language-server`` modeline) and the key tables of the docs.

``python -m twin.config_kinds`` rewrites both; a test fails when either is out of date.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from twin.config import doc_table, schema_path, schema_text

__all__ = ["DOC_TABLES", "KINDS", "write"]


def _kinds() -> dict[str, type]:
    from twin.evaluation.suite import Suite
    from twin.objects import Catalogue
    from twin.real.rig_config import RigConfig
    from twin.scenario import ScenarioFile
    from twin.sim.backend import SimConfig

    return {
        "rig": RigConfig,
        "sim": SimConfig,
        "objects": Catalogue,
        "scenario": ScenarioFile,
        "suite": Suite,
    }


#: kind -> the section class of a whole file
KINDS = _kinds()
ROOT = Path(__file__).resolve().parent.parent
#: kind -> the doc page whose generated key table it owns (between the two markers)
DOC_TABLES = {
    "rig": ROOT / "docs" / "rig.md",
    "sim": ROOT / "docs" / "twin.md",
    "objects": ROOT / "docs" / "twin.md",
    "scenario": ROOT / "docs" / "usage.md",
    "suite": ROOT / "docs" / "evaluation.md",
}


def _markers(kind: str) -> tuple[str, str]:
    start = f"<!-- {kind} config keys: generated from its declaration -->"
    return start, f"<!-- end of {kind} config keys -->"


def _table(kind: str) -> str:
    if kind != "objects":
        return doc_table(KINDS[kind])
    from twin.objects import SHAPES, Box, Cylinder, Ellipsoid, Sphere, _Entry

    shapes = {"sphere": Sphere, "cylinder": Cylinder, "box": Box, "ellipsoid": Ellipsoid}
    common = doc_table(_Entry)
    sizes = "\n".join(
        f"* `shape: {name}` sizes: {', '.join(f'`{k}`' for k in SHAPES[name])}" for name in shapes
    )
    return f"Each entry of `objects` (name -> entry):\n\n{common}\n{sizes}\n"


def table_block(kind: str) -> str:
    start, end = _markers(kind)
    return f"{start}\n\n{_table(kind)}\n{end}"


def doc_with_table(kind: str, text: str) -> str:
    """``text`` with the kind's key table between its markers (appended when there are none)."""
    start, end = _markers(kind)
    block = table_block(kind)
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    if pattern.search(text):
        return pattern.sub(lambda _m: block, text)
    return text.rstrip() + "\n\n" + block + "\n"


def write() -> list[Path]:
    out = []
    for kind, cls in KINDS.items():
        path = schema_path(kind)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(schema_text(cls))
        out.append(path)
        doc = DOC_TABLES[kind]
        doc.write_text(doc_with_table(kind, doc.read_text()))
        out.append(doc)
    return out


if __name__ == "__main__":
    for p in write():
        print(f"wrote {p}", file=sys.stderr)
