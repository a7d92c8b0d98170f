"""Exceptions of the real-rig drivers; all derive from :class:`twin.errors.TwinError`."""

from __future__ import annotations

from collections.abc import Iterable

from twin.errors import TwinError, brief

__all__ = [
    "GripperConnectionError",
    "GripperError",
    "GripperFaultError",
    "GripperProtocolError",
    "GripperTimeoutError",
    "RigConnectionError",
    "Tac3DDecodeError",
    "Tac3DEncodeError",
    "Tac3DError",
    "Tac3DSdkUnavailableError",
    "Tac3DUnknownSensorError",
]


class Tac3DError(TwinError):
    """Root of the Tac3D driver errors."""


class Tac3DEncodeError(Tac3DError, ValueError):
    """A frame cannot be encoded into Tac3D datagrams (missing key, wrong shape, NaN, header too long)."""


class Tac3DDecodeError(Tac3DError, ValueError):
    """Bytes that are not a valid Tac3D frame; ``reason`` names the counter it falls under."""

    def __init__(self, reason: str, message: str, *, sn: str | None = None) -> None:
        self.reason = reason
        self.sn = sn  #: the frame's SN when the reason is an SN nobody expects
        super().__init__(message)


class Tac3DUnknownSensorError(Tac3DError, KeyError):
    """A sensor SN that is not configured (or has sent no frame yet); the message lists the known ones."""

    def __init__(self, sn: str, known: Iterable[str], *, what: str = "configured") -> None:
        self.sn = sn
        self.known = sorted(known)
        super().__init__(f"unknown Tac3D sensor SN {brief(sn)}; {what}: {', '.join(self.known) or '(none)'}")

    def __str__(self) -> str:
        return str(self.args[0])


class Tac3DSdkUnavailableError(Tac3DError, ImportError):
    """The vendor SDK ``PyTac3D`` (PyPI ``pytac3d``, the ``hardware`` extra) is not importable."""


class GripperError(TwinError):
    """Root of the Robotiq gripper driver errors."""


class GripperConnectionError(GripperError, ConnectionError):
    """The TCP connection to the URCap socket server could not be made or was lost; call ``reconnect()``."""


class GripperProtocolError(GripperError):
    """The gripper replied something the protocol does not allow (no ``ack``, wrong variable, not an int)."""


class GripperTimeoutError(GripperError, TimeoutError):
    """No reply, or a polled register did not reach its value, within the timeout."""


class GripperFaultError(GripperError):
    """The gripper reports a fault code (FLT != 0) while a sequence waits on it."""

    def __init__(self, code: int, message: str) -> None:
        self.code = code
        super().__init__(message)


class RigConnectionError(TwinError, ConnectionError):
    """A device of the rig (arm, gripper, tactile receiver) could not be reached at configure/activate; the
    message names the device and its address."""
