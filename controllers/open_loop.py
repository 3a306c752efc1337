"""Open-loop current command: a precomputed current per sample (A) written to DAC1 as the controller would.

Used for the open-loop run and the swept-sine identification (Sec. 4.1, where the paper's model i k_f =
m x'' + c x' + k x has one force constant: i = F / 13.5 N/A): the current goes through the
same ``CurrentToVoltage`` inverse and software negation as the closed loop's main path; DAC2 stays at 0.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.stage_controller import ControllerSignals, StageControllerConfig


@dataclass
class OpenLoopCurrent:
    """Plays ``currents_A[k]`` at sample k (held at the last value after the end)."""

    config: StageControllerConfig
    currents_A: np.ndarray
    sample: int = field(default=0, init=False)
    last: ControllerSignals | None = field(default=None, init=False)

    def reset(self) -> None:
        self.sample = 0
        self.last = None

    def step(self, encoder_count: int, reference_m: float, next_reference_m: float | None = None) -> tuple[int, int]:
        c = self.config
        i = float(self.currents_A[min(self.sample, len(self.currents_A) - 1)])
        self.sample += 1
        code1 = c.dac.code(-c.drive.voltage(i))
        self.last = ControllerSignals(0.0, 0.0, 0.0, 0.0, 0.0, i, 0.0, code1, 0)
        return code1, 0
