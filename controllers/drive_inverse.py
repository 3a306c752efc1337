"""The two inverse hardware models of Sec. 3.3: force-to-current (N -> A) and current-to-voltage (A -> V).

``ForceToCurrent`` equalizes push and pull (Sec. 3.2): i = F / Kf(x, sign F) from the controller's own
force-constant table. The position x is the *measured* head position: Kf depends on where the coil
actually is, the encoder gives that to 10 nm, and at the micrometre tracking errors of interest the
reference and the measurement pick the same Kf to better than 1e-6. Disabled (the ablation of
Fig. 6b), it uses one average constant (the measured average of Sec. 3.2).

``CurrentToVoltage`` inverts the drive's I = T*V + I0 (Sec. 3.1) with the controller's own estimate of T and I0.
The values come from the parameter set (``twin.params``); these classes keep no defaults of their own. The drive's offset I0 belongs once to the summed drive voltage, so the
electronic-coil path, whose voltage is added to the main path's by the summing amplifier, uses the
incremental inverse V = I / T (``include_offset=False``): two offset corrections would double it.
"""
from __future__ import annotations

from dataclasses import dataclass

from controllers.errors import check_positive
from controllers.force_constant import ForceConstantTable


@dataclass(frozen=True)
class ForceToCurrent:
    """Commanded current (A) for a force (N) at a measured position (m)."""

    table: ForceConstantTable
    enabled: bool
    average_N_per_A: float  # the one constant used when disabled

    def __post_init__(self) -> None:
        check_positive("average_N_per_A", self.average_N_per_A, unit="N/A")

    def current(self, force_N: float, position_m: float) -> float:
        if not self.enabled:
            return force_N / self.average_N_per_A
        return force_N / self.table.constant(position_m, force_N)

    def share(self, force_N: float, total_force_N: float, position_m: float) -> float:
        """The current (A) of a part ``force_N`` of a coil's ``total_force_N``: by the constant of the total's sign,
        the one the coil's whole current meets."""
        if not self.enabled:
            return force_N / self.average_N_per_A
        return force_N / self.table.constant(position_m, total_force_N)


@dataclass(frozen=True)
class CurrentToVoltage:
    """Drive input voltage (V) for a current (A): the inverse of I = T*V + I0."""

    transconductance_A_per_V: float
    offset_A: float

    def __post_init__(self) -> None:
        check_positive("transconductance_A_per_V", self.transconductance_A_per_V, unit="A/V")

    def voltage(self, current_A: float, *, include_offset: bool = True) -> float:
        offset = self.offset_A if include_offset else 0.0
        return (current_A - offset) / self.transconductance_A_per_V
