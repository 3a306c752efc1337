"""The micro coil's own linear drive and its force on the head (``params.micro_coil``, off by default).

DAC2's voltage (V) drives a second TA115-like drive, I = T V + d (its noise d has the main drive's d3 level),
limited to its current limit, behind its own first-order lag (5 kHz). The force Kf_micro(x) I (N) is applied to
the head held over the controller sample, as d5 and the wires' force are: the current's exact mean over the
sample under the held command (the lag's time constant, 32 us, is 3 % of the sample). The micro coil's back-EMF
(0.29 N/A x 65 mm/s = 19 mV) and its 12-turn inductance are left out.
"""
from __future__ import annotations

import math

from twin.params import MicroCoil
from twin.plant.micro_coil import micro_force_constant


class MicroCoilDrive:
    """The micro coil's drive, lag and force for one run."""

    def __init__(self, coil: MicroCoil, sample_time_s: float) -> None:
        self.coil = coil
        self.sample_decay = math.exp(-sample_time_s / coil.time_constant_s)
        # the mean of u + (i - u) exp(-t / tau) over the sample, as a weight of (i - u)
        self.mean_weight = coil.time_constant_s / sample_time_s * (1.0 - self.sample_decay)
        self.current_A = 0.0

    def force_N(self, dac2_voltage_V: float, noise_A: float, position_m: float) -> tuple[float, bool]:
        """(the force on the head over this sample N, the drive at its limit?) for DAC2's voltage, the drive's
        noise and the head's position at the sample's start; advances the coil current to the sample's end."""
        c = self.coil
        command = c.transconductance_A_per_V * dac2_voltage_V + noise_A
        limited = abs(command) > c.current_limit_A
        if limited:
            command = math.copysign(c.current_limit_A, command)
        mean = command + (self.current_A - command) * self.mean_weight
        self.current_A = command + (self.current_A - command) * self.sample_decay
        return micro_force_constant(c, position_m) * mean, limited
