"""The rig's interlock (twin.real.interlock) as a pure function of the channels' state: each reason is
active exactly while its own condition holds and clears only itself; the gripper is frozen or may not
open while any reason is active; the arm stops when a reason needs it and resumes only when the set
is empty; a halt by the robot controller is latched until the next activation; the next deadline is
the earliest time a tactile reason would be raised."""

from __future__ import annotations

import math
from typing import Any

import pytest

from twin.real.interlock import GripperMode, Interlock, InterlockInputs

SIDES = ("left", "right")


def state(now: float, fresh: tuple[float | None, float | None] = (None, None), **kw: Any) -> InterlockInputs:
    last = tuple(now if f is None else f for f in fresh)
    return InterlockInputs(now=now, last_fresh_s=last, sides=SIDES, **kw)


def lock() -> Interlock:
    return Interlock(stale_frame_s=0.25, arm_stop_after_s=0.5)


def test_nothing_active_everything_free() -> None:
    il = lock()
    t = il.update(state(1.0))
    assert not t.raised and not t.cleared and not t.arm_stop and not t.resumed
    assert il.gripper_mode is GripperMode.FREE and not il.arm_stopped and il.reasons == ()


def test_a_stale_sensor_freezes_the_gripper_then_stops_the_arm_per_sensor() -> None:
    il = lock()
    t = il.update(state(1.0, (0.75, 1.0)))  # left 0.25 s old: stale (at the limit itself)
    assert [r.key for r in t.raised] == ["tactile_stale:left"] and not t.arm_stop
    assert il.gripper_mode is GripperMode.FROZEN and not il.arm_stopped
    t = il.update(state(1.3, (0.75, 1.3)))
    assert [r.key for r in t.raised] == ["tactile_silent:left"] and t.arm_stop and il.arm_stopped
    assert il.reasons == ("tactile_silent:left", "tactile_stale:left")
    t = il.update(state(1.4))  # both fresh again
    assert {r.key for r in t.cleared} == {"tactile_silent:left", "tactile_stale:left"} and t.resumed
    assert il.gripper_mode is GripperMode.FREE and not il.arm_stopped


def test_a_gripper_fault_clearing_while_the_stream_is_stale_keeps_both_held() -> None:
    il = lock()
    il.update(state(1.0, gripper_fault=0x08))
    assert il.reasons == ("gripper_fault",) and il.arm_stopped and il.gripper_mode is GripperMode.FROZEN
    il.update(state(1.25, (1.0, 1.0), gripper_fault=0x08))  # the stream goes stale meanwhile
    t = il.update(state(1.3, (1.0, 1.0)))  # the fault clears, the stream is still stale
    assert [r.key for r in t.cleared] == ["gripper_fault"] and not t.resumed
    assert il.reasons == ("tactile_stale:left", "tactile_stale:right")
    assert il.gripper_mode is GripperMode.FROZEN
    assert il.arm_stopped  # a stale stream alone would not stop the arm, but it stays stopped until all clear
    t = il.update(state(1.35))
    assert t.resumed and not il.arm_stopped and il.gripper_mode is GripperMode.FREE


def test_the_stream_returning_while_the_gripper_is_lost_resumes_nothing() -> None:
    il = lock()
    il.update(state(1.0, gripper_connected=False))
    il.update(state(1.6, (1.0, 1.0), gripper_connected=False))  # silent too
    assert set(il.reasons) >= {"gripper_lost", "tactile_silent:left", "tactile_silent:right"}
    t = il.update(state(1.7, gripper_connected=False))  # frames back
    assert il.reasons == ("gripper_lost",) and not t.resumed and il.arm_stopped
    assert il.gripper_mode is GripperMode.FROZEN
    assert il.update(state(1.8)).resumed


def test_arm_reasons_forbid_opening_but_not_closing_and_a_halt_is_latched() -> None:
    il = lock()
    t = il.update(state(1.0, arm_halt="safety mode 3 (protective stop)"))
    assert [r.key for r in t.raised] == ["arm_halted"] and t.arm_stop
    assert il.gripper_mode is GripperMode.NO_OPEN
    t = il.update(state(1.1))  # the stop is cleared on the pendant: still latched for this run
    assert il.reasons == ("arm_halted",) and not t.cleared and il.arm_stopped
    assert "protective stop" in il.active["arm_halted"].detail
    il.reset()  # the next activation
    assert il.update(state(1.2)).raised == () and not il.arm_stopped
    il.update(state(1.3, arm_connected=False))
    assert il.reasons == ("arm_lost",) and il.gripper_mode is GripperMode.NO_OPEN and il.arm_stopped
    assert il.update(state(1.4)).resumed


def test_the_stop_is_asked_for_once_per_stopped_episode() -> None:
    il = lock()
    stops = [il.update(s).arm_stop for s in (
        state(1.0, gripper_fault=5),
        state(1.1, gripper_fault=5, gripper_connected=False),  # a second reason: already stopped
        state(1.2, gripper_connected=False),
        state(1.3),  # empty: resumed
        state(1.4, arm_connected=False),  # a new episode
    )]  # fmt: skip
    assert stops == [True, False, False, False, True]


def test_next_deadline_is_the_earliest_tactile_limit_not_yet_acted_on() -> None:
    il = lock()
    last = (0.9, 1.0)
    assert il.next_deadline(last, SIDES) == pytest.approx(1.15)  # left goes stale at 0.9 + 0.25
    il.update(state(1.16, last))
    assert il.reasons == ("tactile_stale:left",)
    assert il.next_deadline(last, SIDES) == pytest.approx(1.25)  # then right
    il.update(state(1.3, last))  # a read that came back late: right went stale at 1.25
    assert il.next_deadline(last, SIDES) == pytest.approx(1.4)  # then left goes silent
    assert lock().next_deadline(last, SIDES) == pytest.approx(1.15)  # a passed deadline not acted on: at once
    il.update(state(1.6, last))
    assert il.next_deadline(last, SIDES) == math.inf  # both silent: nothing left to raise
