"""Exception tree of the controllers package.

Every error a user can trigger through configuration or input data is a subclass of
:class:`ControllerError`, and its message names the offending key or value and, where there
is a fixed set of valid choices, lists them.
"""

from __future__ import annotations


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
        super().__init__(f"unknown {kind} {name!r}; known: {', '.join(self.known)}")

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0])


class PhaseError(ControllerError):
    """A phase transition was requested that the grasp phase machine does not allow."""
