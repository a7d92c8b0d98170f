"""The rig's gripper channel: the Robotiq 2F-85 through the URCap socket protocol
(:class:`~twin.real.robotiq_client.RobotiqClient`).

:class:`GripperChannel` reads the status registers every tick and reports them (:attr:`fault`, the FLT
register; :attr:`ok`, whether the socket is up), reconnects with backoff (and sends the current request
again on the new connection), activates the gripper at start-up when it is not active or reports a
fault, and writes moves within the rig's limits (:func:`twin.real.limits.limit_gripper`) in the mode
the backend's interlock allows (:class:`~twin.real.interlock.GripperMode`), skipping a request already
sent. It decides nothing about the arm: the interlock reads its state.
"""

from __future__ import annotations

import logging

from controllers.robotiq_units import position_to_width_mm
from twin.backend import GripperState
from twin.real.channel import ChannelContext, DeviceChannel
from twin.real.errors import GripperError, RigConnectionError
from twin.real.interlock import GripperMode
from twin.real.limits import limit_gripper
from twin.real.rig_config import RigConfig
from twin.real.robotiq_client import FAULT_CODES, RobotiqClient

__all__ = ["GripperChannel"]

logger = logging.getLogger(__name__)


class GripperChannel(DeviceChannel):
    """The gripper of ``rig`` (see the module docstring)."""

    def __init__(self, rig: RigConfig, ctx: ChannelContext) -> None:
        super().__init__(rig, ctx)
        self.client: RobotiqClient | None = None
        self.ok = False
        self._retry_s = 0.0
        self._backoff_s = 0.1
        self.gripper_state = GripperState(POS=0, PRE=0, OBJ=0, STA=0, FLT=0, width_mm=position_to_width_mm(0))
        self.last_sent: tuple[int, int, int] | None = None
        self.last_pos: int | None = None
        self.fault = 0

    @property
    def fault_name(self) -> str:
        return FAULT_CODES.get(self.fault, "unknown code") if self.fault else ""

    def connect(self) -> None:
        rig = self.rig
        try:
            self.client = RobotiqClient(rig.gripper_host, rig.gripper.port, timeout_s=rig.gripper.timeout_s)
        except GripperError as e:
            raise RigConnectionError(str(e)) from e
        self.ok = True

    def start(self) -> None:
        """Read the gripper; activate it unless it is active, or reset and activate it when it reports a
        fault (not in a dry run); start from its position. A fault that outlasts the reset refuses the
        start (:class:`RigConnectionError`): nothing moves with a faulted gripper."""
        rig = self.rig
        self.read()
        st = self.gripper_state
        if st.STA != 3 or st.FLT != 0:
            if rig.dry_run:
                self._event(f"dry run: gripper STA {st.STA}, FLT 0x{st.FLT:02X}; not activating it")
            else:
                assert self.client is not None
                if st.FLT != 0:
                    self._event(f"gripper fault 0x{st.FLT:02X} ({self.fault_name}) at start: resetting it")
                try:
                    self.client.activate(timeout_s=rig.gripper.activate_timeout_s, force_reset=st.FLT != 0)
                except GripperError as e:
                    raise RigConnectionError(f"{self.name}: gripper activation failed: {e}") from e
                self.read()
                if self.gripper_state.FLT != 0 or not self.ok:
                    what = f"fault 0x{self.fault:02X} ({self.fault_name})" if self.ok else "lost"
                    raise RigConnectionError(
                        f"{self.name}: the gripper is {what} after its reset and activation; clear it "
                        "(power-cycle the gripper if it persists) and activate again"
                    )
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
                self._event(f"gripper fault 0x{st.FLT:02X} ({FAULT_CODES.get(st.FLT, 'unknown code')})")
            else:
                self._event("gripper fault cleared", level=logging.INFO)
            self.fault = st.FLT

    def lost(self, e: Exception) -> None:
        if self.ok:
            self.counters["gripper_disconnects"] += 1
            self._event(f"gripper connection lost ({e}); reconnecting")
        else:
            self.counters["gripper_errors"] += 1
        self.ok = False
        self._retry_s = self._clock() + self._backoff_s
        if self.client is not None:
            self.client.close()

    def write(self, pos: int, spe: int, force: int, *, mode: GripperMode) -> None:
        """Send a move within the limits: none while ``mode`` is frozen, and no opening past the last
        position sent while it is no-open (the request closes or keeps the position)."""
        rig = self.rig
        if mode is GripperMode.FROZEN or not self.ok or self.client is None:
            self.counters["gripper_held_writes"] += 1
            return
        ref = self.last_pos if self.last_pos is not None else self.gripper_state.POS
        if mode is GripperMode.NO_OPEN and pos < ref:  # a smaller POS is a wider opening
            self.counters["gripper_opening_refused"] += 1
            pos = ref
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
