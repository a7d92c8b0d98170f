"""Writing run results: JSON-safe values and CSV tables (shared by the CLI and the evaluation)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["jsonable", "read_csv", "write_csv"]


def jsonable(x: Any) -> Any:
    """``x`` with NaN/inf as None and numpy scalars as Python numbers, recursively."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if hasattr(x, "item"):
        return x.item()
    return x


def write_csv(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """One row per dict; the columns are the union of the keys in first-seen order; None -> ''."""
    keys: dict[str, None] = {}
    for r in rows:
        keys.update(dict.fromkeys(r))
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(keys))
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})


def _cell(v: str) -> Any:
    if v == "":
        return None
    if v in ("True", "False"):
        return v == "True"
    try:
        return float(v)
    except ValueError:
        return v


def read_csv(path: Path) -> list[dict[str, Any]]:
    """The rows :func:`write_csv` wrote, typed back: '' -> None, True/False -> bool, numbers ->
    float, anything else stays a string."""
    with path.open(newline="") as fh:
        return [{k: _cell(v) for k, v in r.items()} for r in csv.DictReader(fh)]
