"""The rig's gripper channel: the Robotiq 2F-85 through the URCap socket protocol
(:class:`~twin.real.robotiq_client.RobotiqClient`).

:class:`GripperChannel` reads the status registers every tick, reconnects with backoff (and
sends the current request again on the new connection), reports faults and a lost connection
to the backend (which holds the grip and stops the arm), activates the gripper at start-up when
it is not active, and writes moves within the rig's limits (:func:`twin.real.limits.limit_gripper`),
skipping a request already sent.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from controllers.robotiq_units import position_to_width_mm
from twin.backend import GripperState
from twin.real.channel import ChannelContext, DeviceChannel
from twin.real.errors import GripperError, RigConnectionError
from twin.real.limits import limit_gripper
from twin.real.rig_config import RigConfig
from twin.real.robotiq_client import FAULT_CODES, RobotiqClient

__all__ = ["GripperChannel"]

logger = logging.getLogger(__name__)


class GripperChannel(DeviceChannel):
    """The gripper of ``rig`` (see the module docstring); ``on_fault``, ``on_fault_cleared`` and
    ``on_lost`` are the backend's safety reactions."""

    def __init__(
        self,
        rig: RigConfig,
        ctx: ChannelContext,
        *,
        on_fault: Callable[[], None],
        on_fault_cleared: Callable[[], None],
        on_lost: Callable[[], None],
    ) -> None:
        super().__init__(rig, ctx)
        self._on_fault = on_fault
        self._on_fault_cleared = on_fault_cleared
        self._on_lost = on_lost
        self.client: RobotiqClient | None = None
        self.ok = False
        self._retry_s = 0.0
        self._backoff_s = 0.1
        self.gripper_state = GripperState(POS=0, PRE=0, OBJ=0, STA=0, FLT=0, width_mm=position_to_width_mm(0))
        self.last_sent: tuple[int, int, int] | None = None
        self.last_pos: int | None = None
        self.fault = 0

    def connect(self) -> None:
        rig = self.rig
        try:
            self.client = RobotiqClient(rig.gripper_host, rig.gripper.port, timeout_s=rig.gripper.timeout_s)
        except GripperError as e:
            raise RigConnectionError(str(e)) from e
        self.ok = True

    def start(self) -> None:
        """Read the gripper; activate it unless active (not in a dry run); start from its position."""
        rig = self.rig
        self.read()
        if self.gripper_state.STA != 3:
            if rig.dry_run:
                self._event(f"dry run: gripper not active (STA {self.gripper_state.STA}); not activating it")
            else:
                assert self.client is not None
                try:
                    self.client.activate(timeout_s=rig.gripper.activate_timeout_s)
                except GripperError as e:
                    raise RigConnectionError(f"{self.name}: gripper activation failed: {e}") from e
                self.read()
        self.last_pos = self.gripper_state.POS
        self.last_sent = None

    def read(self) -> None:
        g = self.client
        if g is None:
            return
        if not self.ok:
            if self._clock() < self._retry_s:
                return
            try:
                g.reconnect()
            except GripperError as e:
                self._backoff_s = min(2.0, self._backoff_s * 2)
                self._retry_s = self._clock() + self._backoff_s
                logger.debug("gripper reconnect failed: %s", e)
                return
            self.ok = True
            self._backoff_s = 0.1
            self.last_sent = None  # re-send the current request on the new connection
            self.counters["gripper_reconnects"] += 1
            self._event("gripper: reconnected", level=logging.INFO)
        try:
            st = g.status()
        except GripperError as e:
            self.lost(e)
            return
        self.gripper_state = GripperState(
            st.POS, st.PRE, st.OBJ, st.STA, st.FLT, position_to_width_mm(st.POS)
        )
        if st.FLT != self.fault:
            if st.FLT != 0:
                self.counters["gripper_faults"] += 1
                self._event(
                    f"gripper fault 0x{st.FLT:02X} ({FAULT_CODES.get(st.FLT, 'unknown code')}): "
                    "holding the gripper and stopping the arm"
                )
                self._on_fault()
            else:
                self._event("gripper fault cleared", level=logging.INFO)
                self._on_fault_cleared()
            self.fault = st.FLT

    def lost(self, e: Exception) -> None:
        if self.ok:
            self.counters["gripper_disconnects"] += 1
            self._event(f"gripper connection lost ({e}); reconnecting; arm stopped")
            self._on_lost()
        else:
            self.counters["gripper_errors"] += 1
        self.ok = False
        self._retry_s = self._clock() + self._backoff_s
        if self.client is not None:
            self.client.close()

    def write(self, pos: int, spe: int, force: int, *, hold: bool) -> None:
        rig = self.rig
        if hold:
            self.counters["gripper_held_writes"] += 1
            return
        if not self.ok or self.client is None:
            self.counters["gripper_held_writes"] += 1
            return
        ref = self.last_pos if self.last_pos is not None else self.gripper_state.POS
        lim = limit_gripper(pos, spe, force, last_pos=ref, rig=rig)
        self.counters["gripper_force_capped"] += int(lim.force_capped)
        self.counters["gripper_step_limited"] += int(lim.step_limited)
        pos, spe, force = lim.pos, lim.spe, lim.force
        req = (int(pos), int(spe), int(force))
        if req == self.last_sent:
            self.counters["gripper_moves_skipped"] += 1
            return
        try:
            self.client.move(*req)
        except GripperError as e:
            self.lost(e)
            return
        self.last_sent = req
        self.last_pos = req[0]
        self.counters["gripper_moves"] += 1

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        self.ok = False
