"""The paper's grasp controller (Algorithm 2) as a seven-phase machine.

Phases (Johansson's): reach, load, lift, hold, replace, unload, release.

* **reach** closes by ``reach_step_mm`` per tick until contact, then enters load. Contact is
  either the paper's test, the largest sensor normal force above ``contact_threshold_n``
  (F_n_thr, set per object weight), or, with ``contact_detection="field"``, a test on the field
  itself that needs no per-object value: both pads have at least ``field_contact_points``
  points pressing above the sensor's noise (the contact-area mask of the metrics), i.e. a
  contact patch exists on each side. The field test ends reach at the first touch, before any
  real force has built up; the law then loads the grasp.
* **load, lift, hold, replace**: every tick, with cf from the current mu estimate, the
  proportional law ``dx_g = K_p (cf_target - cf)`` acts when ``|cf - cf_target| > delta_cf`` and
  holds inside the band; x_g is the closing travel, so a positive dx_g narrows the fingers.
  Load ends when cf is inside the band, or when the law wants to open but the contact floor or
  the quantization memory (below) stops it: the grasp is then as gentle as it can be. It never
  ends on the first ``min_load_ticks`` frames of a contact.
  The law's tangential load (``holding_load``) is the paper's F_t, the integral of the per-point
  magnitudes, or the resultant shear |sum f_t,i| of each pad, its median over the last
  ``holding_load_ticks`` ticks, cf taken on the pad with the least margin. F_t carries the
  sensor's noise as a bias (each |f_t,i| adds about 1.25 sigma, a few tenths of a newton over a
  contact area, where a light object's load is a tenth); the resultant carries it as a spread of
  sigma sqrt(|C|) that the median narrows. The catch reflex's cues read F_t either way: they
  look at changes, which the bias does not reach, and a fast one.
* **unload** opens by ``unload_step_mm`` per tick; **release** opens to ``release_width_mm``.

Lift, hold, replace, unload and release are requested by a task sequencer (a scenario or an
operator) through :meth:`GraspController.request`. A lift requested before load has ended is
kept and taken as soon as it ends. Release may be requested from any phase (an abort).

Safety, applied every tick whatever the phase:

* every step is bounded by ``max_step_mm`` (opening in the holding phases by
  ``max_open_step_mm``, about one register count: loosening is the risky direction); the width
  command stays in
  [min_width_mm, max_width_mm] and within ``max_lead_mm`` of the measured width, so the
  command cannot wind up far inside an object;
* force cap: no closing step is commanded while the largest sensor normal force is at or above
  ``force_cap_n``, and the gripper's own force register (FOR) is set from the same cap;
* contact floor: in the holding phases no opening step is commanded while the grip normal force
  is at or below ``contact_threshold_n``; if contact is lost altogether the controller closes by
  ``reach_step_mm`` to take the object again;
* no fresh tactile frame (``contact is None``): the width command is held.

Quantization memory. The Robotiq position register moves the fingers in steps of about 0.37 mm,
and on a stiff contact one step can change the grip force by more than the whole cf band: the
law then cycles between a position that is too loose and one that is too firm, and dropping
contact on the loose side loses the object. So the controller remembers positions found too
loose in the current grasp: a position where cf stayed below the band for ``loose_ticks`` ticks
(forgotten again after ``loose_memory_ticks``, so the grasp may relax when the load eases), and
a position where the contact slid (cf under half the band's lower edge), barely touched or was
lost (kept for the whole grasp). It also remembers the grip force last seen at each count
(from reach on) and treats a count where it was at or below the contact floor as loose: on a
stiff contact the count just below the first one past F_n_thr can hold almost nothing. It never
opens to a remembered loose position or wider ("quantization_hold"); the grasp then rests on
the gentlest position that held. With the catch reflex on it also does not open over a cliff
("short_hold", :meth:`GraspController._opens_short`): a count that, seen at rest, held under
half the present grip and too little for the present load.

What happened is reported in :attr:`ControllerOutput.events` so that it can be recorded.

One module for the controller: the phases, the law, the quantization memory and the catch reflex act
on the same per-grasp state on every tick, and splitting them would spread one tick's logic over
files.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from controllers.contact import DEFAULT_CONTACT_THRESHOLD_N, GraspContact, contact_coefficient
from controllers.errors import PhaseError, brief, require
from controllers.robotiq_units import (
    FORCE_RANGE_N,
    MM_PER_COUNT,
    SPEED_RANGE_MM_S,
    STROKE_MM,
    force_to_register,
    speed_to_register,
    width_mm_to_position,
)

__all__ = ["ControllerOutput", "GraspConfig", "GraspController", "GripperCommand", "Phase"]


class Phase(Enum):
    REACH = "reach"
    LOAD = "load"
    LIFT = "lift"
    HOLD = "hold"
    REPLACE = "replace"
    UNLOAD = "unload"
    RELEASE = "release"


CONTACT_DETECTION = ("threshold", "field")
#: what the holding law reads as the tangential load: the paper's F_t (the integral of the per-point
#: magnitudes), or the resultant shear |sum f_t,i| filtered over ``holding_load_ticks`` (no noise bias)
HOLDING_LOADS = ("magnitudes", "resultant")
_REGULATED = frozenset({Phase.LOAD, Phase.LIFT, Phase.HOLD, Phase.REPLACE})
_HOLDING = frozenset({Phase.LIFT, Phase.HOLD, Phase.REPLACE})
#: an opening step to a count whose grip, as last seen, is under this share of the present grip
#: is a cliff (a soft or curved contact losing its pressed area)
_CLIFF = 0.5
#: fingers that moved less than this since the last tick, on an unchanged command, are at rest
_SETTLED_MM = 0.05
#: ticks of F_t / F_n history the catch reflex compares the current ratio with
_RATIO_WINDOW = 8
#: the fall of F_t right after an opening step that makes the catch reflex undo the step
_REOPEN_LOAD_DROP = 0.2
#: a change of F_t counts for the catch reflex only beyond this many sigmas of its recent spread
_NOISE_SIGMAS = 4.0
#: phase -> phases a sequencer may request from it (release is allowed from anywhere).
_REQUESTABLE: dict[Phase, frozenset[Phase]] = {
    Phase.REACH: frozenset({Phase.LIFT}),  # kept until reach and load have ended
    Phase.LOAD: frozenset({Phase.LIFT}),
    Phase.LIFT: frozenset({Phase.HOLD, Phase.REPLACE}),
    Phase.HOLD: frozenset({Phase.REPLACE}),
    Phase.REPLACE: frozenset({Phase.UNLOAD}),
    Phase.UNLOAD: frozenset(),
    Phase.RELEASE: frozenset(),
}


@dataclass(frozen=True, slots=True)
class GraspConfig:
    """Controller parameters; lengths in mm, forces in N, one step = one control tick."""

    cf_target: float = 0.25
    delta_cf: float = 0.05
    kp_mm: float = 2.0
    contact_threshold_n: float = 0.5
    reach_step_mm: float = 0.5
    unload_step_mm: float = 0.5
    max_step_mm: float = 1.0
    max_open_step_mm: float = 0.4
    max_lead_mm: float = 5.0
    min_width_mm: float = 0.0
    max_width_mm: float = STROKE_MM
    release_width_mm: float = STROKE_MM
    force_cap_n: float = 25.0
    speed_mm_s: float = 50.0
    loose_ticks: int = 2
    loose_memory_ticks: int = 90
    min_load_ticks: int = 5
    contact_detection: str = "threshold"
    field_contact_points: int = 6
    catch_step_mm: float = 0.0
    catch_cf: float = 0.1
    catch_gain: float = 0.5
    catch_rise: float = 0.3
    catch_hold_ticks: int = 15
    catch_speed_mm_s: float = 150.0
    catch_stiffness_n_per_mm: float = 2.0
    holding_load: str = "magnitudes"
    holding_load_ticks: int = 8

    def __post_init__(self) -> None:
        require(0.0 < self.cf_target < 1.0, self, "cf_target", "in (0, 1)")
        require(
            0.0 <= self.delta_cf < min(self.cf_target, 1.0 - self.cf_target),
            self,
            "delta_cf",
            "in [0, min(cf_target, 1 - cf_target))",
        )
        require(self.kp_mm > 0.0, self, "kp_mm", "> 0")
        require(self.contact_threshold_n > 0.0, self, "contact_threshold_n", "> 0")
        require(self.max_step_mm > 0.0, self, "max_step_mm", "> 0")
        require(0.0 < self.reach_step_mm <= self.max_step_mm, self, "reach_step_mm", "in (0, max_step_mm]")
        require(0.0 < self.unload_step_mm <= self.max_step_mm, self, "unload_step_mm", "in (0, max_step_mm]")
        require(self.max_lead_mm >= self.max_step_mm, self, "max_lead_mm", ">= max_step_mm")
        require(
            0.0 < self.max_open_step_mm <= self.max_step_mm, self, "max_open_step_mm", "in (0, max_step_mm]"
        )
        require(
            isinstance(self.min_load_ticks, int) and self.min_load_ticks >= 1,
            self,
            "min_load_ticks",
            "an int >= 1",
        )
        require(
            0.0 <= self.min_width_mm < self.max_width_mm <= STROKE_MM,
            self,
            "max_width_mm",
            f"in (min_width_mm, {STROKE_MM}]",
        )
        require(
            self.min_width_mm <= self.release_width_mm <= self.max_width_mm,
            self,
            "release_width_mm",
            "in [min_width_mm, max_width_mm]",
        )
        require(self.force_cap_n > self.contact_threshold_n, self, "force_cap_n", "> contact_threshold_n")
        require(self.speed_mm_s > 0.0, self, "speed_mm_s", "> 0")
        require(
            isinstance(self.loose_ticks, int) and self.loose_ticks >= 1, self, "loose_ticks", "an int >= 1"
        )
        require(
            self.contact_detection in CONTACT_DETECTION,
            self,
            "contact_detection",
            f"one of {', '.join(CONTACT_DETECTION)}",
        )
        require(
            isinstance(self.field_contact_points, int) and self.field_contact_points >= 1,
            self,
            "field_contact_points",
            "an int >= 1",
        )
        require(
            isinstance(self.loose_memory_ticks, int) and self.loose_memory_ticks >= 0,
            self,
            "loose_memory_ticks",
            "an int >= 0",
        )
        require(
            0.0 <= self.catch_step_mm <= STROKE_MM,
            self,
            "catch_step_mm",
            f"in [0, {STROKE_MM}] (0: no catch)",
        )
        require(
            0.0 <= self.catch_cf < self.cf_target - self.delta_cf,
            self,
            "catch_cf",
            "in [0, the band's lower edge)",
        )
        require(0.0 <= self.catch_gain <= 10.0, self, "catch_gain", "in [0, 10]")
        require(self.catch_rise > 0.0, self, "catch_rise", "> 0")
        require(
            isinstance(self.catch_hold_ticks, int) and self.catch_hold_ticks >= 0,
            self,
            "catch_hold_ticks",
            "an int >= 0",
        )
        require(
            SPEED_RANGE_MM_S[0] <= self.catch_speed_mm_s <= SPEED_RANGE_MM_S[1],
            self,
            "catch_speed_mm_s",
            f"in [{SPEED_RANGE_MM_S[0]}, {SPEED_RANGE_MM_S[1]}] (the 2F-85's speed range)",
        )
        require(self.catch_stiffness_n_per_mm > 0.0, self, "catch_stiffness_n_per_mm", "> 0")
        require(
            self.holding_load in HOLDING_LOADS, self, "holding_load", f"one of {', '.join(HOLDING_LOADS)}"
        )
        require(
            isinstance(self.holding_load_ticks, int) and self.holding_load_ticks >= 1,
            self,
            "holding_load_ticks",
            "an int >= 1",
        )

    def replace(self, **changes: Any) -> GraspConfig:
        """A copy with some fields changed (validated again)."""
        from dataclasses import replace as _replace

        return _replace(self, **changes)


@dataclass(frozen=True, slots=True)
class GripperCommand:
    """A Robotiq request: registers POS, SPE, FOR (0-255) and the same position in mm."""

    position: int
    speed: int
    force: int
    width_mm: float


@dataclass(frozen=True, slots=True)
class ControllerOutput:
    command: GripperCommand
    phase: Phase
    cf: float | None
    mu_used: float
    acting_sensor: int | None
    dx_mm: float
    load_done: bool
    events: tuple[str, ...]


class GraspController:
    """Seven-phase grasp controller; call :meth:`start`, then :meth:`step` once per tick."""

    def __init__(self, config: GraspConfig | None = None) -> None:
        self.config = config or GraspConfig()
        self.phase = Phase.REACH
        self.width_cmd_mm = self.config.max_width_mm
        self.load_done = False
        self._lift_requested = False
        self._started = False
        self._reset_memory()

    def _reset_memory(self) -> None:
        self._tick = 0
        self._load_ticks = 0
        self._loose_run = 0  # consecutive loose ticks at the current position
        self._loose_run_pos = -1
        self._loose_until: dict[int, float] = {}  # POS register -> tick the mark expires (inf: kept)
        self._force_at: dict[int, float] = {}  # POS register -> grip force last seen there
        self._settled_at: dict[int, float] = {}  # POS register -> grip force last seen at rest there
        self._width_seen_mm = float("nan")  # the measured opening on the previous tick
        self._catching = False  # this tick's step is a catch (bounded by catch_step_mm)
        self._last_dx = 0.0  # the closing travel commanded on the previous tick
        self._no_open_until = 0  # no opening step before this tick (after a catch)
        # (F_t / F_n, F_n, F_t) of the recent regulated ticks
        self._ratios: deque[tuple[float, float, float]] = deque(maxlen=_RATIO_WINDOW)
        self._load_kept = 1.0  # F_t now over its recent level (1 unless it fell out of its noise)
        self._load_growth_n = 0.0  # F_t now minus its recent level
        self._load_rising = False  # F_t rose out of its noise on this tick
        self._grip_n = 0.0  # the grip's recent level (F_n median)
        self._follow_n = 0.0  # F_t's rise since the last tick, when out of its noise
        self._fast_ticks = 0  # ticks left at the catch speed
        self._resultants: deque[tuple[float, ...]] = deque(maxlen=self.config.holding_load_ticks)
        self._resultant_ratio = 0.0  # this tick's resultant over F_n, on the pad where it is largest

    # -- sequencing -------------------------------------------------------------------------
    def start(self, width_mm: float) -> None:
        """Begin a grasp at reach from the measured opening ``width_mm``."""
        c = self.config
        self.phase = Phase.REACH
        self.width_cmd_mm = min(c.max_width_mm, max(c.min_width_mm, float(width_mm)))
        self.load_done = False
        self._lift_requested = False
        self._started = True
        self._reset_memory()

    def set_config(self, config: GraspConfig) -> None:
        """Swap parameters (e.g. cf_target or K_p from the dashboard) without resetting the phase."""
        self.config = config

    def request(self, phase: Phase, *, force: bool = False) -> None:
        """A sequencer's request to move on to ``phase``.

        A lift requested before load has ended waits for it, unless ``force`` (the sequencer's
        load step timed out: the grasp is as settled as it will get). Raises
        :class:`PhaseError` for a transition the machine does not allow.
        """
        if phase is Phase.RELEASE:
            self.phase = Phase.RELEASE
            return
        if phase not in _REQUESTABLE[self.phase]:
            allowed = sorted(p.value for p in _REQUESTABLE[self.phase] | {Phase.RELEASE})
            raise PhaseError(
                f"cannot request {brief(phase.value)} in phase {brief(self.phase.value)}; "
                f"allowed: {', '.join(allowed)}"
            )
        if phase is Phase.LIFT and not (self.phase is Phase.LOAD and (self.load_done or force)):
            self._lift_requested = True
            return
        self.phase = phase

    # -- control ----------------------------------------------------------------------------
    def step(self, contact: GraspContact | None, mu_hat: float, width_mm: float) -> ControllerOutput:
        """One control tick.

        Args:
            contact: metrics of this tick's tactile frames, or None when no fresh valid frame.
            mu_hat: the friction value the controller forms cf with (the filter's estimate).
            width_mm: the gripper's measured opening [mm].
        """
        if not self._started:
            self.start(width_mm)
        c = self.config
        events: list[str] = []
        cf: float | None = None
        acting: int | None = None
        dx = 0.0  # closing travel this tick (positive narrows)

        if contact is None:
            events.append("no_frame_hold")
        elif self.phase is Phase.REACH:
            self._force_at[width_mm_to_position(self.width_cmd_mm)] = contact.normal_force_n
            if self.touching(contact):
                self.phase = Phase.LOAD
                events.append("contact")
            elif self.width_cmd_mm <= c.min_width_mm:
                events.append("reach_failed")
            else:
                dx = c.reach_step_mm
        if contact is not None and self.phase in _REGULATED:
            dx, cf, acting = self._regulate(contact, mu_hat, events)
            if self._last_dx == 0.0 and abs(width_mm - self._width_seen_mm) <= _SETTLED_MM:
                self._settled_at[width_mm_to_position(self.width_cmd_mm)] = contact.normal_force_n
        elif contact is not None and self.phase is Phase.UNLOAD:
            dx = -c.unload_step_mm
            if not contact.in_contact:
                events.append("unloaded")
        self._width_seen_mm = width_mm
        if self.phase is Phase.RELEASE:
            dx = -c.max_step_mm

        if self.phase is Phase.LOAD and self.load_done and self._lift_requested:
            self.phase = Phase.LIFT
            self._lift_requested = False
            events.append("lift")

        max_close = c.max_step_mm
        if self._catching:
            max_close = max(c.max_step_mm, c.catch_step_mm)
            self._catching = False
            self._fast_ticks = 2  # the fingers keep the catch speed until they get there
            self._no_open_until = self._tick + c.catch_hold_ticks
        if dx < 0.0 and self.phase in _HOLDING and self._tick < self._no_open_until:
            events.append("catch_hold")  # a grasp that just gave way settles before it relaxes
            dx = 0.0
        if dx > max_close or (dx < -c.max_open_step_mm and self.phase in _REGULATED):
            dx = max_close if dx > 0 else -c.max_open_step_mm
            events.append("step_limited")
        elif dx < -c.max_step_mm:
            dx = -c.max_step_mm
            events.append("step_limited")
        if dx < 0.0 and self.phase in _REGULATED and self._opens_into_loose(self.width_cmd_mm - dx):
            events.append("quantization_hold")
            dx = 0.0
            if self.phase is Phase.LOAD and not self.load_done and self._load_ticks >= c.min_load_ticks:
                self.load_done = True  # as gentle as this contact allows
                events.append("load_done")
        if dx < 0.0 and contact is not None and self._opens_short(self.width_cmd_mm - dx, contact, mu_hat):
            events.append("short_hold")
            dx = 0.0
        target = self.width_cmd_mm - dx
        lo = max(c.min_width_mm, width_mm - c.max_lead_mm)
        hi = min(c.max_width_mm, width_mm + c.max_lead_mm)
        if self.phase is Phase.RELEASE:
            hi = min(hi, c.release_width_mm)
        if lo <= hi and not lo <= target <= hi:
            target = min(hi, max(lo, target))
            events.append("range_limited")
        dx = self.width_cmd_mm - target
        self._last_dx = dx
        self.width_cmd_mm = target
        self._tick += 1
        speed = c.catch_speed_mm_s if self._fast_ticks > 0 else c.speed_mm_s
        self._fast_ticks = max(0, self._fast_ticks - 1)
        cmd = GripperCommand(
            position=width_mm_to_position(target),
            speed=speed_to_register(speed),
            force=force_to_register(max(c.force_cap_n, FORCE_RANGE_N[0])),
            width_mm=target,
        )
        return ControllerOutput(cmd, self.phase, cf, mu_hat, acting, dx, self.load_done, tuple(events))

    def touching(self, contact: GraspContact) -> bool:
        """Reach's contact test (see the module docstring)."""
        c = self.config
        if c.contact_detection == "field":
            return all(
                int(np.count_nonzero(s.point_normal_n)) >= c.field_contact_points for s in contact.sensors
            )
        return contact.max_normal_force_n > c.contact_threshold_n

    @property
    def floor_n(self) -> float:
        """Grip force below which no opening step is taken: the object's threshold, or with
        field detection the metrics' own contact limit (the quantization memory does the rest)."""
        if self.config.contact_detection == "field":
            return DEFAULT_CONTACT_THRESHOLD_N
        return self.config.contact_threshold_n

    def _regulate(
        self, contact: GraspContact, mu_hat: float, events: list[str]
    ) -> tuple[float, float | None, int | None]:
        c = self.config
        if not contact.in_contact:
            events.append("contact_lost")
            self._mark_loose(permanent=True)
            return c.reach_step_mm, None, None
        acting = contact.acting_sensor(mu_hat)
        cf = contact.cf(mu_hat) if c.holding_load == "magnitudes" else self._resultant_cf(contact, mu_hat)
        assert cf is not None  # in contact
        self._force_at[width_mm_to_position(self.width_cmd_mm)] = contact.normal_force_n
        dx, in_band, loose = self._law(contact, cf)
        if loose == 2 or contact.normal_force_n <= self.floor_n:
            self._mark_loose(permanent=True)  # sliding, or barely touching: never again this grasp
        elif loose:
            self._mark_loose(permanent=False)
        else:
            self._loose_run = 0
        if c.catch_step_mm > 0.0:
            dx = self._catch(contact, mu_hat, cf, dx, events)
        if dx > 0.0 and contact.max_normal_force_n >= c.force_cap_n:
            events.append("force_cap")
            dx = 0.0
        floor_blocked = dx < 0.0 and contact.normal_force_n <= self.floor_n
        if floor_blocked:
            events.append("contact_floor")
            dx = 0.0
        self._load_ticks += self.phase is Phase.LOAD
        settled = self._load_ticks >= c.min_load_ticks  # a contact's first frames are no verdict
        if self.phase is Phase.LOAD and not self.load_done and settled and (in_band or floor_blocked):
            self.load_done = True
            events.append("load_done")
        return dx, cf, acting

    def _resultant_cf(self, contact: GraspContact, mu_hat: float) -> float:
        """cf from each pad's resultant shear, its median over the last ``holding_load_ticks`` ticks, on
        the pad with the least margin (``holding_load: resultant``)."""
        now = tuple(s.resultant_tangential_n for s in contact.sensors)
        self._resultants.append(now)
        # this tick's largest ratio of the resultant to its pad's grip: the slide cue and the catch
        # step's restore read the present load, the law its median
        self._resultant_ratio = max(
            (r / s.normal_force_n for r, s in zip(now, contact.sensors, strict=True) if s.in_contact),
            default=0.0,
        )
        loads = np.median(np.array(self._resultants), axis=0)
        cfs = [
            contact_coefficient(float(load), s.normal_force_n, mu_hat)
            for load, s in zip(loads, contact.sensors, strict=True)
            if s.in_contact
        ]
        return min(cfs)

    def _catch(self, contact: GraspContact, mu_hat: float, cf: float, dx: float, events: list[str]) -> float:
        """The catch reflex's say on this tick's closing travel ``dx`` (see :meth:`_catch_step`).
        The F_t history it reads runs through every regulated phase; it acts in the holding ones."""
        c = self.config
        rising = self._ratio_rising(contact)
        if self.phase not in _HOLDING:
            return dx
        if c.holding_load == "resultant":  # a slide shows in this tick's load, not in its median
            cf = contact_coefficient(self._resultant_ratio, 1.0, mu_hat)
        if cf <= c.catch_cf or rising:
            dx = max(dx, self._catch_step(contact, mu_hat, cf, events))
        elif self._last_dx < 0.0 and self._load_kept < 1.0 - _REOPEN_LOAD_DROP and cf < c.cf_target:
            # the last step opened, the contact no longer carries the load it carried (one
            # that holds keeps F_t when F_n eases, one that slips sheds both) and the margin
            # fell under its target (a soft contact whose pressed area shrinks sheds measured
            # F_t too, but keeps its margin): undo the step; F_t no longer tells the load, so ask
            # for catch_gain more than the grip before
            self._catching = True
            events.append("catch_reopened")
            self._mark_loose(permanent=True)
            regrip = ((1.0 + c.catch_gain) * self._grip_n - contact.normal_force_n) / self._stiffness()
            dx = max(dx, -self._last_dx + MM_PER_COUNT, min(regrip, c.catch_step_mm))
        elif self._tick < self._no_open_until and self._follow_n > 0.0:
            # just after a catch the load still grows (a ramp, or a contact still slipping):
            # follow every rise of F_t with the grip it needs
            self._catching = True
            events.append("catch_follow")
            travel = self._follow_n / (mu_hat * (1.0 - c.cf_target)) / self._stiffness()
            dx = max(dx, min(c.catch_step_mm, max(travel, MM_PER_COUNT)))
        elif dx < 0.0 and self._load_rising:
            events.append("catch_hold")  # never loosen while the load is growing
            dx = 0.0
        return dx

    def _catch_step(self, contact: GraspContact, mu: float, cf: float, events: list[str]) -> float:
        """The catch reflex: the closing travel that brings cf back to its target in one step.

        It fires on two cues. cf at or below ``catch_cf``: the tangential load has outgrown
        what the grip holds at the friction the controller believes in, the grasp slides.
        F_t / F_n up by more than ``catch_rise`` on its recent level at a steady grip: the load
        grew faster than any friction estimate follows (a load step), so this
        cue does not depend on mu being right.

        The grip force that restores cf_target at the same F_t and mu is
        F_n (1 - cf_raw) / (1 - cf_target), cf_raw the unclipped 1 - F_t / (mu F_n). On a load
        step the grip grows at least by what the added tangential load needs at the believed mu
        and margin, ΔF_t / (mu (1 - cf_target)) (the increment depends on mu far less than
        the absolute cf does). A contact that
        slides transmits no more than the true mu F_n, so there F_t understates the load: the
        step asks for at least ``catch_gain`` times more grip force (half again, by default), and
        repeats on every tick the grasp still slides, a geometric search that reaches a load
        several times the grip in a few ticks.

        The travel follows from the contact's stiffness, read from the forces this grasp has
        seen at neighbouring register counts (the slope towards the nearest looser count
        visited; ``catch_stiffness_n_per_mm`` before one is known). The step is bounded by
        ``catch_step_mm`` and by what keeps the pads under the force cap, and runs at
        ``catch_speed_mm_s``. For ``catch_hold_ticks`` after it the grasp does not open (it settles
        on its new grip first); then the holding law takes over again, and the count that gave
        way is remembered as loose, so the grasp never reopens to it.
        """
        c = self.config
        fn = contact.normal_force_n
        ratio = self._resultant_ratio if c.holding_load == "resultant" else contact.tangential_force_n / fn
        cf_raw = 1.0 - ratio / mu
        restore = (1.0 - cf_raw) / (1.0 - c.cf_target) - 1.0
        sliding = cf <= c.catch_cf
        # a load step: the grip the added tangential load needs at the believed mu and margin
        grown = self._load_growth_n / (mu * (1.0 - c.cf_target)) / fn
        extra_n = fn * (max(restore, c.catch_gain) if sliding else max(restore, grown))
        k = self._stiffness()
        headroom_n = c.force_cap_n - contact.max_normal_force_n
        travel = min(extra_n, headroom_n) / k
        if travel <= 0.0:
            return 0.0
        self._catching = True
        events.append("catch_slide" if sliding else "catch_load")
        self._mark_loose(permanent=True)  # the count that gave way: never reopened to this grasp
        return min(c.catch_step_mm, max(travel, MM_PER_COUNT))

    def _ratio_rising(self, contact: GraspContact) -> bool:
        """Whether F_t / F_n jumped above its recent level at a steady grip: the load
        grew faster than any friction estimate follows (a load step), whatever mu is believed.
        Records the rise of F_t the catch step is sized by, and how much of its recent level F_t
        kept (for the undo of an opening step); changes within F_t's noise count for neither."""
        ratio = contact.tangential_force_n / contact.normal_force_n
        recent = list(self._ratios)
        self._ratios.append((ratio, contact.normal_force_n, contact.tangential_force_n))
        self._load_kept = 1.0
        self._load_rising = False
        self._follow_n = 0.0
        if len(recent) < _RATIO_WINDOW // 2:
            return False
        base = float(np.median([r for r, _, _ in recent]))
        grip = float(np.median([f for _, f, _ in recent]))
        loads = np.array([t for _, _, t in recent])
        load = float(np.median(loads))
        # F_t's own spread at this grip (median absolute deviation): a change must stand out of it
        spread = 1.4826 * float(np.median(np.abs(loads - load)))
        change = contact.tangential_force_n - load
        self._load_growth_n = max(0.0, change)
        self._load_rising = change > _NOISE_SIGMAS * spread
        self._grip_n = grip
        prev = recent[-1][2]
        rise = contact.tangential_force_n - prev
        self._follow_n = rise if rise > _NOISE_SIGMAS * spread else 0.0
        self._load_kept = (
            contact.tangential_force_n / load if load > 0.0 and -change > _NOISE_SIGMAS * spread else 1.0
        )
        if change <= _NOISE_SIGMAS * spread:
            return False
        # a steady grip: not one being let go, nor one the reflex itself is closing (a contact
        # taken again after a slide picks its load up again, which is no load step)
        steady = abs(contact.normal_force_n - grip) <= 0.1 * grip
        return steady and base > 0.0 and ratio > base * (1.0 + self.config.catch_rise)

    def _stiffness(self) -> float:
        """N per mm of closing at the current count, from the forces seen at this count and the
        nearest looser count this grasp visited (the configured value before there is one)."""
        c = self.config
        here = width_mm_to_position(self.width_cmd_mm)
        f_here = self._force_at.get(here)
        looser = [p for p, f in self._force_at.items() if p < here and f > self.floor_n]
        if f_here is not None and looser:
            p = max(looser)
            k = (f_here - self._force_at[p]) / ((here - p) * MM_PER_COUNT)
            if k > 0.0:
                return min(100.0, max(0.2, k))
        return c.catch_stiffness_n_per_mm

    def _law(self, contact: GraspContact, cf: float) -> tuple[float, bool, int]:
        """The holding law: (closing step dx_g [mm], inside the dead band, looseness: 0 fine,
        1 too loose, 2 sliding).

        Algorithm 2: dx_g = K_p (cf_target - cf) outside |cf - cf_target| <= delta_cf; sliding
        is cf under half the band's lower edge.
        """
        c = self.config
        err = c.cf_target - cf
        in_band = abs(err) <= c.delta_cf
        loose = 2 if cf < 0.5 * (c.cf_target - c.delta_cf) else int(err > c.delta_cf)
        return (0.0 if in_band else c.kp_mm * err), in_band, loose

    # -- quantization memory ---------------------------------------------------------------------
    def _mark_loose(self, *, permanent: bool) -> None:
        pos = width_mm_to_position(self.width_cmd_mm)
        if permanent:
            self._loose_until[pos] = float("inf")
            return
        self._loose_run = self._loose_run + 1 if pos == self._loose_run_pos else 1
        self._loose_run_pos = pos
        if self._loose_run >= self.config.loose_ticks:
            keep = self._loose_until.get(pos, -1.0)
            self._loose_until[pos] = max(keep, float(self._tick + self.config.loose_memory_ticks))

    def _opens_short(self, target_mm: float, contact: GraspContact, mu_hat: float) -> bool:
        """With the catch reflex on, in the holding phases: would the command open over a cliff?

        A cliff is a count between the target and the present one whose grip force, last seen there
        with the fingers at rest, is under ``_CLIFF`` of the present grip and would not carry the
        present tangential load at the believed mu with the cf target's margin. On a soft or
        curved contact one count can take most of the grip away (the pressed area shrinks), and
        the law, which sees only the present count, would step there and then have to catch.
        Forces seen while the fingers travel (a catch, a load) are not used: they are transients.
        """
        c = self.config
        if c.catch_step_mm <= 0.0 or self.phase not in _HOLDING or not contact.in_contact:
            return False
        new = width_mm_to_position(target_mm)
        here = width_mm_to_position(self.width_cmd_mm)
        seen = [f for p, f in self._settled_at.items() if new <= p < here]
        if not seen or min(seen) >= _CLIFF * contact.normal_force_n:
            return False
        return min(seen) * mu_hat * (1.0 - c.cf_target) < contact.tangential_force_n

    def _opens_into_loose(self, target_mm: float) -> bool:
        """Would the command reach a position (register) found loose, or a wider one, or one
        where the grip force was last seen at or below the contact floor?"""
        new = width_mm_to_position(target_mm)
        if new >= width_mm_to_position(self.width_cmd_mm):
            return False  # stays on the same register value: nothing changes at the fingers
        if any(p >= new and until > self._tick for p, until in self._loose_until.items()):
            return True
        return any(p >= new and f <= self.floor_n for p, f in self._force_at.items())
