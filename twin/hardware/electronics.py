"""Drive electronics behind the DAQ card: two DACs, the op-amp summing circuit, the linear current drive.

- ``Dac``: code -> volts (LSB = 20 V / 2^16 = 305.2 uV), codes clipped to range, optional INL bow and
  per-code DNL (LSB), output noise d1/d6 (V rms). Held constant between writes (zero-order hold).
- ``SummingAmplifier``: U1, U2 buffers (noise/offset d2) and the U3 inverting summer of Eq. 4,
  V_drive = -(V1 RF/R1 + V2 RF/R2) + d7, clipped at the +-15 V rails. With R2 = A RF the e-coil's
  DAC2 voltage is attenuated by exactly the software gain A (docs/design.md, D5); resistor tolerance optional.
- ``CurrentDriveModel``: I = T V + I0 + d3 (T = 0.4217 A/V, I0 = -0.005 A, Sec. 3.1), optionally through a
  dead band of half-width D (``dead_band``: 0 for |I| <= D, I -+ D beyond), limited to +-4 A and to the
  drive's voltage compliance |R i + Kf v| <= V_c (back-EMF Kf v of the moving coil).
- ``DriveLag``: the drive's 5 kHz bandwidth, a first-order lag (tau = 31.8 us) from the commanded current to
  the coil current, integrated exactly over each sample, and the current each physics step applies (below).

Why ``DriveLag`` hands the physics hat-weighted averages. MuJoCo's semi-implicit step applies the force of
the step's start, F_n, and then x_{n+1} - 2 x_n + x_{n-1} = h^2 F_n / m: exactly the motion the continuous
equation gives for the force that interpolates the F_n linearly. So the force to hand it is not the
current's value at t_n but its average weighted by the hat function of half-width h about t_n; the
current's exact response to the held command gives that average in closed form (``step_currents``).
Sampling the current instead (MuJoCo's own filter, with or without ``actearly``) shifts the response by up
to a physics step (100 us at 1e-4 s), which is numerics, not physics.

Every ``apply``-style method returns its output and whether it saturated; noise values are passed in so
that the randomness stays with the run's one generator.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.daq import DacScale
from controllers.errors import ConfigError
from twin.params import CurrentDrive, Dacs, SummingAmplifier


class Dac:
    """One bipolar DAC channel (16 bit unless ``bits`` says otherwise: DAC2's ``dac.dac2_bits``)."""

    def __init__(self, params: Dacs, rng: np.random.Generator | None = None, *, bits: int | None = None) -> None:
        bits = params.bits if bits is None else bits
        self.scale = DacScale(bits, params.half_range_V)
        self.error_V: np.ndarray | None = None
        if params.inl_lsb or params.dnl_lsb:
            codes = np.arange(self.scale.code_min, self.scale.code_max + 1)
            u = codes / 2 ** (bits - 1)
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

    def __init__(self, params: SummingAmplifier, r2_ohm: float, rng: np.random.Generator) -> None:
        """``r2_ohm``: the nominal R2 the board was built with (``params.r2_ohm`` or A RF)."""
        tol = params.resistor_tolerance
        draw = (lambda r: r * (1.0 + rng.uniform(-tol, tol))) if tol else (lambda r: r)
        self.r1_ohm, self.rf_ohm, self.r2_ohm = draw(params.r1_ohm), draw(params.rf_ohm), draw(r2_ohm)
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


def dead_band(current_A: float, half_width_A: float) -> float:
    """A crossover dead band: no output for |current| <= half-width, the output short by it beyond (A)."""
    if current_A > half_width_A:
        return current_A - half_width_A
    if current_A < -half_width_A:
        return current_A + half_width_A
    return 0.0


@dataclass(frozen=True)
class CurrentDriveModel:
    """The TA115 transconductance, current limit and voltage compliance."""

    params: CurrentDrive
    coil_resistance_ohm: float

    def current(self, drive_voltage_V: float, noise_A: float, back_emf_V: float,
                compliance_voltage_V: float | None = None) -> tuple[float, bool]:
        """(commanded coil current A, limited?) for an input voltage, the drive noise d3 and back-EMF Kf v;
        ``compliance_voltage_V`` replaces the parameter's (a sagging supply)."""
        p = self.params
        i = p.transconductance_A_per_V * drive_voltage_V + p.offset_A + noise_A
        if p.deadband_A:
            i = dead_band(i, p.deadband_A)
        r = self.coil_resistance_ohm
        vc = p.compliance_voltage_V if compliance_voltage_V is None else compliance_voltage_V
        limit = p.current_limit_A
        high, low = (vc - back_emf_V) / r, (-vc - back_emf_V) / r
        # min(limit, high) and max(-limit, low), as the builtins pick them: once per sample, at a fraction of
        # the builtins' call cost (they were half of this method's)
        high = high if high < limit else limit
        low = low if low > -limit else -limit
        if i > high:
            return high, True
        if i < low:
            return low, True
        return i, False


class DriveLag:
    """The coil current behind the drive's first-order lag: exact over each held sample, state explicit.

    ``current_A`` is the coil current at the present sample time t_k. ``hold(u)`` takes the command u held
    over [t_k, t_k + Ts), advances ``current_A`` to t_k + Ts and returns the sample's hold; ``step_currents``
    of the hold returns, for each of the ``substeps`` physics steps, the coil current averaged with the hat
    weight (1 - |t - t_n| / h) / h over [t_n - h, t_n + h], where i(t) = u + (i_k - u) exp(-(t - t_k) / tau)
    inside the sample and the previous command's response before it. Steps whose average differs from u by
    less than 1e-9 of the current step (|i_k - u|) are left out, to be stepped at u (``settled_after``).
    ``twin/plant/coil_current.c`` applies the same two formulas to these weights inside MuJoCo, from the same
    hold; ``step_currents`` is its reference. ``twin/hardware/electronics.c`` forms the hold as ``hold`` does.
    """

    def __init__(self, time_constant_s: float, step_s: float, substeps: int) -> None:
        a = step_s / time_constant_s
        self.substeps = substeps
        self.right = (1.0 - (1.0 - math.exp(-a)) / a) / a  # hat's right half over the rising exponential
        self.left = ((math.exp(a) - 1.0) / a - 1.0) / a  # its left half over the previous sample's tail
        self.decay = [math.exp(-n * a) * (self.left + self.right) for n in range(substeps)]
        self.settled_after = next((n for n in range(1, substeps) if self.decay[n] < 1e-9), substeps)
        self.sample_decay = math.exp(-a * substeps)
        self.reset()

    def reset(self) -> None:
        self.current_A = 0.0
        self.previous_command_A = 0.0

    def hold(self, command_A: float) -> tuple[float, float, float]:
        """Hold ``command_A`` (A) over this sample and advance ``current_A`` to its end; returns what the
        sample's step currents are formed from: (the command, the coil current at the sample's start, the
        previous sample's command), A."""
        u, i, before = command_A, self.current_A, self.previous_command_A
        self.current_A = u + (i - u) * self.sample_decay
        self.previous_command_A = u
        return u, i, before

    def step_currents(self, command_A: float, current_A: float, previous_command_A: float) -> list[float]:
        """Hat-averaged coil current (A) of each physics step of a sample until it settles, for the sample's hold
        (``hold``'s values: the command, the coil current at the sample's start, the previous command, A)."""
        u, i, before = command_A, current_A, previous_command_A
        first = 0.5 * (before + u) + (i - before) * self.left + (i - u) * self.right
        return [first] + [u + (i - u) * w for w in self.decay[1:self.settled_after]]
