"""The coil's wires: a rate-independent (Dahl) hysteresis force on the head, in newtons.

The wires leave the moving coil through slots (Sec. 2.5) and are "supple", but the paper still names them
among the disturbances "especially for submillimeter displacements" (Sec. 5.1). Their elastic part is a
spring to ground in the MJCF model (``mechanics.wire_stiffness_N_per_m``); this is their friction-like
part: stranded copper in silicone slips internally, so the force depends on the path, not on the speed.

Dahl's model with exponent 1: dF/dx = (F_s sign(dx) - F) / x_c, i.e. after a reversal the force relaxes
exponentially, over the transition length x_c (m), towards +-F_s (N), the sign of the motion. Over one
monotone step dx it is integrated exactly: F <- s F_s + (F - s F_s) exp(-|dx| / x_c), s = sign(dx). The
wire's force on the head is -F (it resists the motion). State: F and the last position; ``reset()``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass
class DahlHysteresis:
    """Saturation force ``force_N`` (N) and transition length ``length_m`` (m); explicit, resettable state."""

    force_N: float
    length_m: float
    friction_N: float = field(default=0.0, init=False)  # the Dahl force F; the head feels -F
    position_m: float = field(default=0.0, init=False)

    def reset(self, position_m: float = 0.0) -> None:
        self.friction_N = 0.0
        self.position_m = position_m

    def force_on_head(self, position_m: float) -> float:
        """The wire's hysteretic force (N) on the head after it moved to ``position_m`` (m)."""
        dx = position_m - self.position_m
        self.position_m = position_m
        if dx != 0.0:
            target = math.copysign(self.force_N, dx)
            self.friction_N = target + (self.friction_N - target) * math.exp(-abs(dx) / self.length_m)
        return -self.friction_N
