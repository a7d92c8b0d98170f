"""Exception tree of the controllers package.

Every error a user can trigger through configuration or input data is a subclass of
:class:`ControllerError`, and its message names the offending key or value and, where there
is a fixed set of valid choices, lists them.
"""

from __future__ import annotations

import reprlib
from typing import Any

__all__ = [
    "ConfigError",
    "ControllerError",
    "InvalidFrameError",
    "PhaseError",
    "UnknownNameError",
    "brief",
    "require",
]

_REPR = reprlib.Repr()
_REPR.maxstring = 60
_REPR.maxother = 60
_REPR.maxlong = 40
_REPR.maxlevel = 3
for _attr in ("maxlist", "maxtuple", "maxdict", "maxset", "maxfrozenset", "maxdeque", "maxarray"):
    setattr(_REPR, _attr, 6)


def brief(value: Any, *, limit: int = 80, quote: bool = True) -> str:
    """A bounded rendering of ``value`` for an error message: its repr (``str`` when not ``quote``),
    cut to at most ``limit`` characters. The work is bounded too: long strings, deep or long
    containers and huge ints are cut before they are rendered (``reprlib``), since a value from a
    config file or a datagram can be arbitrarily large."""
    try:
        if quote:
            text = _REPR.repr(value)
        elif isinstance(value, str):
            text = value[: limit + 1]
        else:
            text = _REPR.repr(value)
    except Exception:  # a huge int (over Python's digit limit), a broken __repr__
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


class ControllerError(Exception):
    """Root of every error raised by :mod:`controllers`."""


class ConfigError(ControllerError, ValueError):
    """A parameter is out of range or of the wrong kind."""


class InvalidFrameError(ControllerError, ValueError):
    """A tactile frame has the wrong shape or holds NaN or inf."""


class UnknownNameError(ControllerError, KeyError):
    """A plug-in (resampler, observation model, ...) was asked for by a name nobody registered."""

    def __init__(self, kind: str, name: str, known: list[str]) -> None:
        self.kind = kind
        self.name = name
        self.known = sorted(known)
        super().__init__(f"unknown {kind} {brief(name)}; known: {', '.join(self.known)}")

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class PhaseError(ControllerError):
    """A phase transition was requested that the grasp phase machine does not allow."""


def require(ok: bool, config: Any, key: str, what: str) -> None:
    """A config check: raise :class:`ConfigError` ``"<key> must be <what>, got <value>"`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"{key} must be {what}, got {brief(getattr(config, key))}")
