"""What the rig's device channels share with the backend that composes them."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from twin.real.rig_config import RigConfig

__all__ = ["ChannelContext", "DeviceChannel"]


@dataclass(frozen=True, slots=True)
class ChannelContext:
    """The backend's counters (incremented by name), its event log (``event(text, level=...)``),
    its clock and its name (for messages), handed to every device channel."""

    counters: dict[str, int]
    event: Callable[..., None]
    clock: Callable[[], float]
    name: str = "real"


class DeviceChannel:
    """Base of the device channels: the rig's config and the backend's context, as attributes."""

    def __init__(self, rig: RigConfig, ctx: ChannelContext) -> None:
        self.rig = rig
        self.name = ctx.name
        self.counters = ctx.counters
        self._event = ctx.event
        self._clock = ctx.clock
