"""Open-loop commands: a precomputed current (A) or force (N) per sample, written to DAC1 as the controller would.

Used for the open-loop run and the swept-sine identification (Sec. 4.1): a force goes through the
controller's ``ForceToCurrent`` at the measured position, and the current through the same
``CurrentToVoltage`` inverse and software negation as the closed loop's main path; DAC2 stays at 0.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.drive_inverse import ForceToCurrent
from controllers.stage_controller import ControllerSignals, StageControllerConfig


@dataclass
class OpenLoopCurrent:
    """Plays ``currents_A[k]`` at sample k (held at the last value after the end).

    With ``force_to_current`` set, the samples are forces (N) converted to currents at the measured position.
    """

    config: StageControllerConfig
    currents_A: np.ndarray
    force_to_current: ForceToCurrent | None = None
    sample: int = field(default=0, init=False)
    last: ControllerSignals | None = field(default=None, init=False)

    def reset(self) -> None:
        self.sample = 0
        self.last = None

    def step(self, encoder_count: int, reference_m: float, next_reference_m: float | None = None) -> tuple[int, int]:
        c = self.config
        value = float(self.currents_A[min(self.sample, len(self.currents_A) - 1)])
        self.sample += 1
        if self.force_to_current is None:
            force, i = 0.0, value
        else:
            force = value
            i = self.force_to_current.current(force, encoder_count * c.encoder_resolution_m)
        code1 = c.dac.code(-c.drive.voltage(i))
        self.last = ControllerSignals(force, 0.0, force, 0.0, 0.0, i, 0.0, code1, 0)
        return code1, 0
