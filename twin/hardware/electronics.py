"""Drive electronics behind the DAQ card: two DACs, the op-amp summing circuit, the linear current drive.

- ``Dac``: code -> volts (LSB = 20 V / 2^16 = 305.2 uV), codes clipped to range, optional INL bow and
  per-code DNL (LSB), output noise d1/d6 (V rms). Held constant between writes (zero-order hold).
- ``SummingAmplifier``: U1, U2 buffers (noise/offset d2) and the U3 inverting summer of Eq. 4,
  V_drive = -(V1 RF/R1 + V2 RF/R2) + d7, clipped at the +-15 V rails. With R2 = A RF the e-coil's
  DAC2 voltage is attenuated by exactly the software gain A (docs/design.md, D5); resistor tolerance optional.
- ``CurrentDriveModel``: I = T V + I0 + d3 (T = 0.4217 A/V, I0 = -0.005 A, Sec. 3.1), limited to +-4 A and
  to the drive's voltage compliance |R i + Kf v| <= V_c (back-EMF Kf v of the moving coil).

Every ``apply``-style method returns its output and whether it saturated; noise values are passed in so
that the randomness stays with the run's one generator.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.daq import DacScale
from controllers.errors import ConfigError
from twin.params import CurrentDrive, Dacs, SummingAmplifier


class Dac:
    """One 16-bit bipolar DAC channel."""

    def __init__(self, params: Dacs, rng: np.random.Generator | None = None) -> None:
        self.scale = DacScale(params.bits, params.half_range_V)
        self.error_V: np.ndarray | None = None
        if params.inl_lsb or params.dnl_lsb:
            codes = np.arange(self.scale.code_min, self.scale.code_max + 1)
            u = codes / 2 ** (params.bits - 1)
            err = params.inl_lsb * (1.0 - u * u)  # bow: zero at the ends, inl_lsb at mid-scale
            if params.dnl_lsb:
                if rng is None:
                    raise ConfigError("DAC DNL needs the run's random generator")
                err = err + rng.normal(0.0, params.dnl_lsb, size=codes.size)
            self.error_V = err * self.scale.lsb_V

    def volts(self, code: int) -> tuple[float, bool]:
        """(output voltage, clipped?) for a code."""
        s = self.scale
        c = s.code_min if code < s.code_min else (s.code_max if code > s.code_max else code)
        v = c * s.lsb_V
        if self.error_V is not None:
            v += self.error_V[c - s.code_min]
        return v, c != code


class SummingAmplifierModel:
    """Eq. 4 with actual resistor values (drawn within tolerance from the run's generator)."""

    def __init__(self, params: SummingAmplifier, gain_A: float, rng: np.random.Generator) -> None:
        r2 = params.r2_ohm if params.r2_ohm is not None else gain_A * params.rf_ohm
        tol = params.resistor_tolerance
        draw = (lambda r: r * (1.0 + rng.uniform(-tol, tol))) if tol else (lambda r: r)
        self.r1_ohm, self.rf_ohm, self.r2_ohm = draw(params.r1_ohm), draw(params.rf_ohm), draw(r2)
        self.gain1 = self.rf_ohm / self.r1_ohm
        self.gain2 = self.rf_ohm / self.r2_ohm
        self.rail_V = params.rail_V

    def drive_voltage(self, v1: float, v2: float, buffer_error1: float, buffer_error2: float,
                      summer_error: float) -> tuple[float, bool]:
        """(V_drive, clipped at a rail?) for DAC voltages v1, v2 and the op-amp errors (V)."""
        v = -((v1 + buffer_error1) * self.gain1 + (v2 + buffer_error2) * self.gain2) + summer_error
        if v > self.rail_V:
            return self.rail_V, True
        if v < -self.rail_V:
            return -self.rail_V, True
        return v, False


@dataclass(frozen=True)
class CurrentDriveModel:
    """The TA115 transconductance, current limit and voltage compliance."""

    params: CurrentDrive
    coil_resistance_ohm: float

    def current(self, drive_voltage_V: float, noise_A: float, back_emf_V: float) -> tuple[float, bool]:
        """(commanded coil current A, limited?) for an input voltage, the drive noise d3 and back-EMF Kf v."""
        p = self.params
        i = p.transconductance_A_per_V * drive_voltage_V + p.offset_A + noise_A
        r = self.coil_resistance_ohm
        high = min(p.current_limit_A, (p.compliance_voltage_V - back_emf_V) / r)
        low = max(-p.current_limit_A, (-p.compliance_voltage_V - back_emf_V) / r)
        if i > high:
            return high, True
        if i < low:
            return low, True
        return i, False
