"""Floor vibration through the vibration isolation table (``params.environment``, Sec. 3.3's d5 source).

The paper puts the stage on a vibration isolation table (QD01, Sec. 3.3) and names "environmental noise, which
makes it through" it as d5; Sec. 5.1 finds "the MAXE was more sensitive to environmental disturbances". White
force noise cannot be that: it raises a 10 nm standstill band before any MAXE. What a table passes is the floor's
horizontal acceleration filtered by its own mode (a few Hz, lightly damped): slow, narrow-band motion of the
stage's base. In the base's frame every moving body of mass m feels -m a(t), which the plant applies as a
pseudo-gravity along the axis (exact for the head and the flexures' intermediate stage alike).

``TableVibration`` gives the table's acceleration a (m/s^2) per controller sample: the floor's acceleration, white
with rms ``floor_accel_rms_m_per_s2`` and held per sample as d1-d7 are, through the table's transmissibility
T(s) = (2 zeta w s + w^2) / (s^2 + 2 zeta w s + w^2) (a base-excited spring-damper: the textbook isolator),
discretized exactly for the held input (zero-order hold).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.signal import cont2discrete, lfilter

from twin.params import Environment

_CHUNK = 4096  # samples drawn and filtered at a time


def table_transmissibility(env: Environment) -> tuple[list[float], list[float]]:
    """(numerator, denominator) of T(s), table acceleration over floor acceleration (dimensionless)."""
    w = 2.0 * math.pi * env.table_mode_hz
    z = env.table_damping_ratio
    return [2.0 * z * w, w * w], [1.0, 2.0 * z * w, w * w]


class TableVibration:
    """The table's acceleration sample by sample for one run (its own generator: the other disturbances' draws
    stay as they are); the filter's state starts at rest."""

    def __init__(self, env: Environment, sample_time_s: float, rng: np.random.Generator) -> None:
        num, den = table_transmissibility(env)
        b, a, _ = cont2discrete((num, den), sample_time_s, method="zoh")
        self._b, self._a = np.ravel(b), np.ravel(a)
        self._state = np.zeros(len(self._a) - 1)
        self._rms = env.floor_accel_rms_m_per_s2
        self._rng = rng
        self._chunk: list[float] = []
        self._next = 0

    def next_accel(self) -> float:
        """The table's acceleration over the coming sample (m/s^2)."""
        if self._next == len(self._chunk):
            floor = self._rms * self._rng.standard_normal(_CHUNK)
            table, self._state = lfilter(self._b, self._a, floor, zi=self._state)
            self._chunk, self._next = table.tolist(), 0
        self._next += 1
        return self._chunk[self._next - 1]
