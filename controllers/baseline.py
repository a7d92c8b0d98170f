"""A fixed-force baseline: the same seven phases, but the holding phases regulate the grip
normal force to a set value instead of cf. It uses no friction estimate at all, so it is the
reference the adaptive controller is compared against: too little force drops a wet cup, too
much crushes a chip.
"""

from __future__ import annotations

from dataclasses import dataclass

from controllers.contact import GraspContact
from controllers.errors import ConfigError, brief
from controllers.grasp import GraspConfig, GraspController

__all__ = ["FixedForceConfig", "FixedForceController"]


@dataclass(frozen=True, slots=True)
class FixedForceConfig:
    """Set-point and gain of the force loop: dx_g = k (F_set - F_n) outside +-tolerance."""

    force_set_n: float = 4.0
    gain_mm_per_n: float = 0.3
    tolerance_n: float = 0.2

    def __post_init__(self) -> None:
        if not self.force_set_n > 0.0:
            raise ConfigError(f"force_set_n must be > 0, got {brief(self.force_set_n)}")
        if not self.gain_mm_per_n > 0.0:
            raise ConfigError(f"gain_mm_per_n must be > 0, got {brief(self.gain_mm_per_n)}")
        if not self.tolerance_n >= 0.0:
            raise ConfigError(f"tolerance_n must be >= 0, got {brief(self.tolerance_n)}")


class FixedForceController(GraspController):
    """Closes to a set normal force and holds it; cf is reported (for logging) but not used."""

    def __init__(self, config: GraspConfig | None = None, force: FixedForceConfig | None = None) -> None:
        super().__init__(config)
        self.force = force or FixedForceConfig()
        if self.force.force_set_n >= self.config.force_cap_n:
            raise ConfigError(
                f"force_set_n ({self.force.force_set_n}) must be below "
                f"force_cap_n ({self.config.force_cap_n})"
            )

    def _law(self, contact: GraspContact, cf: float) -> tuple[float, bool, int]:
        """dx_g = k (F_set - F_n) outside +-tolerance; cf plays no part (a count below the set
        force is "too loose", never "sliding": this controller does not judge slip)."""
        del cf
        f = self.force
        err = f.force_set_n - contact.normal_force_n
        in_band = abs(err) <= f.tolerance_n
        return (0.0 if in_band else f.gain_mm_per_n * err), in_band, int(err > f.tolerance_n)
