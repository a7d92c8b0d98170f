"""Robotiq 2F-85 register units <-> physical units (docs/hardware.md).

Position: 0 = open, 255 = closed; real units read about 3 fully open and about 230 fully closed,
and drivers use ``width_mm = 85 * (230 - n) / 227`` (about 0.37 mm per count). Speed 20-150 mm/s
and force 20-235 N map linearly onto 0-255 (FOR 0 is the minimum force, not zero).
"""

from __future__ import annotations

__all__ = [
    "FORCE_RANGE_N",
    "MM_PER_COUNT",
    "POS_CLOSED",
    "POS_OPEN",
    "SPEED_RANGE_MM_S",
    "STROKE_MM",
    "force_from_register",
    "force_to_register",
    "position_to_width_mm",
    "speed_from_register",
    "speed_to_register",
    "width_mm_to_position",
]

STROKE_MM = 85.0
POS_OPEN = 3
POS_CLOSED = 230
MM_PER_COUNT = STROKE_MM / (POS_CLOSED - POS_OPEN)
SPEED_RANGE_MM_S = (20.0, 150.0)
FORCE_RANGE_N = (20.0, 235.0)


def _clip_byte(x: float) -> int:
    return min(255, max(0, round(x)))


def position_to_width_mm(pos: int | float) -> float:
    """Finger opening in mm for a position register value (clamped to [0, 85] mm)."""
    return min(STROKE_MM, max(0.0, STROKE_MM * (POS_CLOSED - pos) / (POS_CLOSED - POS_OPEN)))


def width_mm_to_position(width_mm: float) -> int:
    """Nearest position register value (0-255) for an opening in mm."""
    w = min(STROKE_MM, max(0.0, float(width_mm)))
    return _clip_byte(POS_CLOSED - w * (POS_CLOSED - POS_OPEN) / STROKE_MM)


def speed_to_register(speed_mm_s: float) -> int:
    lo, hi = SPEED_RANGE_MM_S
    return _clip_byte((speed_mm_s - lo) / (hi - lo) * 255.0)


def speed_from_register(spe: int) -> float:
    lo, hi = SPEED_RANGE_MM_S
    return lo + (hi - lo) * min(255, max(0, spe)) / 255.0


def force_to_register(force_n: float) -> int:
    lo, hi = FORCE_RANGE_N
    return _clip_byte((force_n - lo) / (hi - lo) * 255.0)


def force_from_register(fr: int) -> float:
    lo, hi = FORCE_RANGE_N
    return lo + (hi - lo) * min(255, max(0, fr)) / 255.0
