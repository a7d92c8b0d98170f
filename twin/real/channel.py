"""What the rig's device channels share with the backend that composes them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["ChannelContext"]


@dataclass(frozen=True, slots=True)
class ChannelContext:
    """The backend's counters (incremented by name), its event log (``event(text, level=...)``),
    its clock and its name (for messages), handed to every device channel."""

    counters: dict[str, int]
    event: Callable[..., None]
    clock: Callable[[], float]
    name: str = "real"
