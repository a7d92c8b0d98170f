"""Checks of configuration values shared by the scenario, suite, twin and rig parsers; every
error is a TwinConfigError that names the key."""

from __future__ import annotations

import ipaddress
import math
from collections.abc import Iterable, Mapping
from typing import Any

from twin.errors import TwinConfigError, brief

__all__ = [
    "MAX_DURATION_S",
    "MAX_SEED",
    "check_keys",
    "integer",
    "is_loopback_host",
    "key_names",
    "mapping",
    "network_port",
    "number",
    "seed",
]


#: the largest seed the CLI and the config files accept (numpy and PyBullet both take 32 bits)
MAX_SEED = 2**32 - 1
#: the longest run a scenario, a suite or a command line may ask for: a day of run time
MAX_DURATION_S = 86_400.0


def number(
    v: Any,
    key: str,
    *,
    minimum: float | None = None,
    strict: bool = False,
    maximum: float | None = None,
    why: str = "",
) -> float:
    """``v`` as a float; it must be a finite number (not a bool), >= ``minimum`` (> when ``strict``)
    and <= ``maximum`` if given; ``why`` (e.g. "the 2F-85's range") follows a range error."""
    if isinstance(v, bool) or not isinstance(v, int | float) or not _finite(v):
        raise TwinConfigError(f"{key} must be a finite number, got {brief(v)}")
    because = f" ({why})" if why else ""
    if minimum is not None and (v <= minimum if strict else v < minimum):
        raise TwinConfigError(f"{key} must be {'>' if strict else '>='} {minimum}{because}, got {brief(v)}")
    if maximum is not None and v > maximum:
        raise TwinConfigError(f"{key} must be <= {maximum}{because}, got {brief(v)}")
    return float(v)


def is_loopback_host(host: str) -> bool:
    """Whether a bind address only ever serves this machine: ``localhost`` or a loopback IP."""
    if host in ("localhost", ""):
        return host == "localhost"
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _finite(v: int | float) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:  # an int too large for a float
        return False


def integer(v: Any, key: str, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """``v`` as an int (not a bool), in ``minimum..maximum`` where given."""
    ok = isinstance(v, int) and not isinstance(v, bool)
    if ok and ((minimum is not None and v < minimum) or (maximum is not None and v > maximum)):
        ok = False
    if not ok:
        lo = "" if minimum is None else str(minimum)
        hi = "" if maximum is None else str(maximum)
        what = f"in {lo}..{hi}" if lo and hi else (f">= {lo}" if lo else (f"<= {hi}" if hi else ""))
        raise TwinConfigError(f"{key} must be an int {what}".rstrip() + f", got {brief(v)}")
    return int(v)


def seed(v: Any, key: str = "seed") -> int:
    """A random seed: an int in 0..MAX_SEED."""
    return integer(v, key, minimum=0, maximum=MAX_SEED)


def mapping(v: Any, key: str) -> Mapping[str, Any]:
    if not isinstance(v, Mapping):
        raise TwinConfigError(f"{key} must be a mapping, got {type(v).__name__}")
    return v


def key_names(keys: Iterable[Any], *, most: int = 5) -> str:
    """Keys for an error message, bounded: at most ``most`` of them, each cut short, then how many more.
    Keys of a YAML mapping need not be strings (``1: x``), so they are ordered by their text."""
    ks = sorted(keys, key=lambda k: (type(k).__name__, str(k)[:100]))
    shown = ", ".join(brief(k, limit=40) for k in ks[:most])
    return shown + (f" (+{len(ks) - most} more)" if len(ks) > most else "")


def check_keys(raw: Mapping[str, Any], key: str, allowed: set[str] | tuple[str, ...]) -> None:
    """Unknown keys of ``raw`` are an error naming them and listing the allowed ones."""
    unknown = set(raw) - set(allowed)
    if unknown:
        where = f"{key}: " if key else ""
        raise TwinConfigError(
            f"{where}unknown key(s) {key_names(unknown)}; allowed: {', '.join(sorted(allowed))}"
        )


def network_port(v: Any, what: str, *, listen: bool) -> int:
    """``v`` as a port number: 1..65535, or 0 (any free port) when ``listen``; else a one-line
    TwinConfigError naming ``what``."""
    lo = 0 if listen else 1
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= 65535:
        free = " (0: any free port)" if listen else ""
        raise TwinConfigError(f"{what} must be an integer in {lo}..65535{free}, got {brief(v)}")
    return int(v)

