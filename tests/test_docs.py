"""The documentation's references resolve: every relative link of the README and docs/, and every
``docs/*.md`` a module, test or script cites, names a file of the repository."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MARKDOWN = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SOURCES = [
    p
    for d in ("controllers", "twin", "tests", "benchmarks", "scripts", "launch_scripts")
    for p in sorted((ROOT / d).rglob("*"))
    if p.suffix in {".py", ".sh", ".yaml"}
]
_LINK = re.compile(r"\]\(([^)\s]+)\)")
_CITED = re.compile(r"\bdocs/[\w./-]+\.md\b")


@pytest.mark.parametrize("doc", MARKDOWN, ids=lambda p: p.name)
def test_every_relative_link_resolves(doc: Path) -> None:
    missing = []
    for target in _LINK.findall(doc.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue  # a URL or an anchor in the same page
        if not (doc.parent / target.split("#", 1)[0]).exists():
            missing.append(target)
    assert not missing, f"{doc.relative_to(ROOT)} links to missing files: {missing}"


def test_every_cited_doc_exists() -> None:
    missing = sorted(
        {
            f"{p.relative_to(ROOT)}: {m}"
            for p in SOURCES
            for m in _CITED.findall(p.read_text(encoding="utf-8", errors="replace"))
            if not (ROOT / m).exists()
        }
    )
    assert not missing, missing


def test_no_notes_outside_the_repository_are_cited() -> None:
    """physics and hardware facts live in docs/; a bare ``physics.md`` outside docs/ links is a
    reference to notes the reader does not have."""
    bare = re.compile(r"(?<![\w/\[(])(physics|hardware|ecosystem)\.md")
    hits = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in [*SOURCES, ROOT / "README.md"]
        if p != Path(__file__).resolve()
        for i, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1)
        if bare.search(line)
    ]
    assert not hits, hits


def test_the_tree_has_the_specified_layout_and_the_readme_table_names_real_paths() -> None:
    """urdf/, controllers/, twin/, tests/ and launch_scripts/ at the top of the tree, and every path of
    the README's "Where things live" table there; a checkout loads its URDFs from urdf/ (a wheel from
    the copy inside the package: scripts/wheel_check.sh checks that one)."""
    from twin.resources import URDF_NAMES, urdf_path

    for top in ("urdf", "controllers", "twin", "tests", "launch_scripts"):
        assert (ROOT / top).is_dir(), top
    assert not (ROOT / "twin" / "urdf").exists()  # one copy of the robot description
    for name in URDF_NAMES:
        assert urdf_path(name) == ROOT / "urdf" / name
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    table = readme.split("## Where things live", 1)[1].split("\n## ", 1)[0]
    cells = [row.split("|")[1] for row in table.splitlines() if row.startswith("| `")]
    paths = [p for cell in cells for p in re.findall(r"`([^`]+)`", cell)]
    assert len(paths) >= 10
    missing = [p for p in paths if not (ROOT / p.rstrip("/")).exists()]
    assert not missing, missing
