"""Exception tree of the ``twin`` package: one root, one class per kind of failure."""

from __future__ import annotations

from controllers.errors import brief

__all__ = [
    "BackendStateError",
    "SensorTimeoutError",
    "TwinConfigError",
    "TwinError",
    "UnknownBackendError",
    "brief",
    "one_line",
]


class TwinError(Exception):
    """Root of every error raised by :mod:`twin`."""


class TwinConfigError(TwinError, ValueError):
    """A configuration file or value is malformed; the message names the key."""


class UnknownBackendError(TwinError, KeyError):
    """A backend name nobody registered; the message lists the known ones."""

    def __init__(self, name: str, known: list[str]) -> None:
        self.name = name
        self.known = sorted(known)
        super().__init__(f"unknown backend {brief(name)}; known: {', '.join(self.known) or '(none)'}")

    def __str__(self) -> str:
        return str(self.args[0])


class BackendStateError(TwinError, RuntimeError):
    """A lifecycle call out of order, e.g. a command written to a backend that is not active."""


class SensorTimeoutError(TwinError, TimeoutError):
    """No fresh tactile frame arrived within the watchdog period."""


def one_line(e: BaseException) -> str:
    """An exception as one bounded line: its type and message, white space folded."""
    text = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
    return brief(" ".join(text.split()), limit=200, quote=False)
