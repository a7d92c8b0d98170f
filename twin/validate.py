"""Checks of configuration values shared by the scenario, suite, twin and rig parsers; every
error is a TwinConfigError that names the key."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from twin.errors import TwinConfigError

__all__ = ["check_keys", "mapping", "number"]


def number(v: Any, key: str, *, minimum: float | None = None, strict: bool = False) -> float:
    """``v`` as a float; it must be a finite number (not a bool), and >= ``minimum`` (> when
    ``strict``) if given."""
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise TwinConfigError(f"{key} must be a finite number, got {v!r}")
    if minimum is not None and (v <= minimum if strict else v < minimum):
        raise TwinConfigError(f"{key} must be {'>' if strict else '>='} {minimum}, got {v!r}")
    return float(v)


def mapping(v: Any, key: str) -> Mapping[str, Any]:
    if not isinstance(v, Mapping):
        raise TwinConfigError(f"{key} must be a mapping, got {type(v).__name__}")
    return v


def check_keys(raw: Mapping[str, Any], key: str, allowed: set[str] | tuple[str, ...]) -> None:
    """Unknown keys of ``raw`` are an error naming them and listing the allowed ones."""
    unknown = sorted(set(raw) - set(allowed))
    if unknown:
        where = f"{key}: " if key else ""
        raise TwinConfigError(
            f"{where}unknown key(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(sorted(allowed))}"
        )
