"""The rig's tactile channel: two Tac3D sensors by SN and UDP port, through the built-in receiver
or the vendor SDK (:func:`~twin.real.tac3d_receiver.make_tac3d_source`).

:class:`TactileChannel` binds the receivers, waits (bounded) for every sensor's first frames,
zeroes the sensors with ``$C`` at start-up, then reads the newest frame per sensor each tick,
paced by the first sensor's stream, rejecting frames with NaN or inf (the vendor SDK passes
them through). It counts into the backend's counters and reports through its event log; the
watchdog on stale frames stays with the backend, which also holds the gripper and the arm.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from twin.backend import TactileFrame, at_sensor_precision
from twin.errors import SensorTimeoutError, brief
from twin.real.channel import ChannelContext, DeviceChannel
from twin.real.errors import RigConnectionError
from twin.real.rig_config import RigConfig
from twin.real.tac3d_protocol import TAC3D_REQUIRED_FIELDS

__all__ = ["TactileChannel", "finite_frame"]

logger = logging.getLogger(__name__)


def finite_frame(frame: Mapping[str, Any]) -> bool:
    """Whether every array a controller reads is present and finite."""
    try:
        return all(np.isfinite(np.asarray(frame[k], dtype=np.float64)).all() for k in TAC3D_REQUIRED_FIELDS)
    except (KeyError, TypeError, ValueError):
        return False


class TactileChannel(DeviceChannel):
    """The two sensors of ``rig`` (see the module docstring); ``source_factory(kind, **options)``
    defaults to the project's receivers."""

    def __init__(
        self, rig: RigConfig, ctx: ChannelContext, *, source_factory: Callable[..., Any] | None = None
    ) -> None:
        super().__init__(rig, ctx)
        self._factory = source_factory
        self.sources: dict[int, Any] = {}
        self.last_index: list[int | None] = [None, None]
        self.frames: list[TactileFrame | None] = [None, None]

    def connect(self) -> None:
        """Bind one receiver per UDP port (two sensors may share one)."""
        rig = self.rig
        factory = self._factory
        if factory is None:
            from twin.real.tac3d_receiver import make_tac3d_source

            factory = make_tac3d_source
        by_port: dict[int, list[str]] = {}
        for s in rig.sensors:
            by_port.setdefault(s.port, []).append(s.sn)
        for port, sns in by_port.items():
            opts: dict[str, Any] = {"port": port, "sensors": sns}
            opts["bind_ip"] = (
                rig.tactile.bind_ip
                if rig.tactile.source == "builtin"
                else ("" if rig.tactile.bind_ip in ("0.0.0.0", "") else rig.tactile.bind_ip)
            )
            try:
                self.sources[port] = factory(rig.tactile.source, **opts)
            except OSError as e:
                raise RigConnectionError(
                    f"cannot receive Tac3D frames of {', '.join(sns)} on UDP "
                    f"{rig.tactile.bind_ip}:{port}: {e}"
                ) from e

    def source(self, i: int) -> Any:
        return self.sources[self.rig.sensors[i].port]

    def start(self, *, zero: bool) -> None:
        """Wait (bounded) for every sensor's first frame; with ``zero``, send ``$C`` to each and
        wait for frames made after it (nothing may touch the pads meanwhile)."""
        rig = self.rig
        timeout = rig.tactile.first_frame_timeout_s
        for i, s in enumerate(rig.sensors):
            try:
                first_frame = self.source(i).wait_for_frame(s.sn, timeout_s=timeout)
                self.frames[i] = at_sensor_precision(first_frame)
            except SensorTimeoutError as e:
                others: dict[str, int] = getattr(self.source(i), "rejected_sns", dict)()
                hint = (
                    "; it rejected frames of other SNs on that port: "
                    + ", ".join(f"{sn} ({n})" for sn, n in others.items())
                    + ": is tactile.sensors' SN the sensor's?"
                    if others
                    else ""
                )
                raise SensorTimeoutError(
                    f"{self.name}: no Tac3D frame from {s.side} sensor SN {brief(s.sn)} on UDP port {s.port} "
                    f"within {timeout} s: is its core running with -i <this host> -p {s.port}? ({e}){hint}"
                ) from None
        if not zero:
            return
        for i, s in enumerate(rig.sensors):
            before = self.frames[i]
            self.source(i).calibrate(s.sn)
            self.counters["tactile_zeroed"] += 1
            self._event(f"tactile_zeroed:{s.sn}", level=logging.INFO)
            # the next frames are zeroed; skip the one possibly in flight
            idx = before.get("index") if before is not None else None
            for _ in range(2):
                try:
                    f = self.source(i).wait_for_frame(s.sn, timeout_s=timeout, newer_than_index=idx)
                except SensorTimeoutError as e:
                    raise SensorTimeoutError(
                        f"{self.name}: sensor {brief(s.sn)} (port {s.port}) stopped sending after $C: {e}"
                    ) from None
                idx = f.get("index")
                self.frames[i] = at_sensor_precision(f)

    def read(self, *, until: float = math.inf) -> list[bool]:
        """The newest frame per sensor (in :attr:`frames`); which of them are fresh. Waits at most
        ``frame_timeout_s``, and never past ``until`` (the interlock's next deadline, on the backend's
        clock), so that a reaction to stale frames is not delayed by the wait for one."""
        rig = self.rig
        fresh = [False, False]
        deadline = min(self._clock() + rig.tactile.frame_timeout_s, until)
        first = True
        for i, s in enumerate(rig.sensors):
            # wait (bounded) for the first sensor's next frame: the loop paces at the sensor rate; the
            # other sensor's frame of the same instant follows within a few ms
            left = deadline - self._clock() if first else min(0.02, max(0.0, deadline - self._clock()))
            try:
                frame = self.source(i).wait_for_frame(
                    s.sn, timeout_s=max(left, 0.0), newer_than_index=self.last_index[i]
                )
            except SensorTimeoutError:
                self.counters["tactile_read_timeouts"] += 1
                continue
            finally:
                first = False
            if not finite_frame(frame):  # the vendor SDK passes NaN through; the built-in rejects it
                self.counters["tactile_invalid_frames"] += 1
                self.last_index[i] = frame.get("index")
                self._event(f"tactile_invalid_frame:{s.sn}:index {frame.get('index')}")
                continue
            self.frames[i] = at_sensor_precision(frame)
            self.last_index[i] = frame.get("index")
            self.counters["tactile_frames"] += 1
            fresh[i] = True
        return fresh

    def health(self) -> tuple[dict[str, Any], int]:
        """Per SN: port, frame age, last index and the receiver's counters; and the rejected
        datagrams over all receivers (two sensors on one port share a receiver: counted once)."""
        out: dict[str, Any] = {}
        for i, s in enumerate(self.rig.sensors):
            src = self.sources.get(s.port)
            entry: dict[str, Any] = {"side": s.side, "port": s.port}
            if src is not None:
                age = src.frame_age_s(s.sn)
                entry["frame_age_s"] = None if math.isinf(age) else age
                entry["last_index"] = self.last_index[i]
                if hasattr(src, "counters"):
                    c = src.counters()
                    entry["receiver"] = {k: getattr(c, k) for k in c.__dataclass_fields__}
                    entry["rejected"] = c.rejected
                elif hasattr(src, "ignored_frames"):
                    entry["rejected"] = int(getattr(src, "rejected", src.ignored_frames))
                    entry["receiving"] = bool(getattr(src, "receiving", True))
                    if hasattr(src, "screened"):
                        entry["screened"] = dict(src.screened)
            out[s.sn] = entry
        rejected = 0
        seen: set[int] = set()
        for s in self.rig.sensors:
            if s.port not in seen:
                seen.add(s.port)
                rejected += int(out[s.sn].get("rejected", 0))
        return out, rejected

    def close(self) -> None:
        for src in self.sources.values():
            try:
                src.close()
            except Exception:
                logger.exception("%s: closing a Tac3D source failed", self.name)
        self.sources = {}
