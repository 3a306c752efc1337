"""The stage controller's discrete loop as transfer functions in z, from what the controller knows.

Built from a ``StageControllerConfig`` only (the identified m, c, k, the gains, Ts; never the plant's truth),
with the sample timing of the twin (codes take effect at t_k, held to t_{k+1}; docs/design.md, Signal chain):

  P(z)      ZOH discretization of 1/(m s^2 + c s + k): force held over a sample -> encoder position (m/N)
  C(z)      the PID of ``controllers.pid`` (printed or parallel form, forward-Euler integrator and filter)
  FF(z)     the feedforward m r'' + c r' + k r (backward or central differences), N/m
  Ginv(z)   the e-coil's G^-1(y), always backward differences, N/m
  PI(z)     the e-coil's PI on F_cmd - G^-1(y) (0 without the e-coil)

The force-to-current and current-to-voltage blocks invert the drive exactly in this model, and the summing
amplifier's 1/A undoes the software's A, so the force reaching the head is
  F = (1 + PI) F_cmd - PI Ginv y,   F_cmd = FF r + C (r - y).
Hence the loop broken at the plant input (the force):
  K_y = (1 + PI) C + PI Ginv   (the controller's feedback, N/m),   L = P K_y,
  S = 1 / (1 + L),  T = L / (1 + L),
  T_r = P (1 + PI)(FF + C) S   (reference -> position, the closed loop ZPETC inverts),
  J = P (1 + PI) S             (a force added to F_cmd -> position: what ILC's learning filter inverts).
The drive's 5 kHz lag, quantization and the flexures' higher modes are not in this model (the controller
does not know them); the loop measured on the twin contains them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.pid import PIDGains
from controllers.stage_controller import StageControllerConfig


def _trim(p: np.ndarray) -> np.ndarray:
    p = np.atleast_1d(np.asarray(p, dtype=float))
    nz = np.flatnonzero(np.abs(p) > 0)
    return p[nz[0]:] if nz.size else np.zeros(1)


@dataclass(frozen=True)
class Rational:
    """num(z) / den(z), coefficient arrays with the highest power of z first."""

    num: np.ndarray
    den: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "num", _trim(self.num))
        object.__setattr__(self, "den", _trim(self.den))

    def __mul__(self, other: "Rational | float") -> "Rational":
        o = as_rational(other)
        return Rational(np.polymul(self.num, o.num), np.polymul(self.den, o.den))

    __rmul__ = __mul__

    def __add__(self, other: "Rational | float") -> "Rational":
        o = as_rational(other)
        return Rational(np.polyadd(np.polymul(self.num, o.den), np.polymul(o.num, self.den)),
                        np.polymul(self.den, o.den))

    __radd__ = __add__

    def feedback(self) -> "Rational":
        """1 / (1 + self)."""
        return Rational(self.den, np.polyadd(self.den, self.num))

    def response(self, frequency_hz: np.ndarray, sample_time_s: float) -> np.ndarray:
        """Complex frequency response at z = exp(j 2 pi f Ts)."""
        z = np.exp(2j * math.pi * np.asarray(frequency_hz, dtype=float) * sample_time_s)
        return np.polyval(self.num, z) / np.polyval(self.den, z)

    @property
    def relative_degree(self) -> int:
        return len(self.den) - len(self.num)


def as_rational(x: "Rational | float") -> Rational:
    return x if isinstance(x, Rational) else Rational(np.array([float(x)]), np.array([1.0]))


def pid_tf(gains: PIDGains, ts: float) -> Rational:
    """u/e of ``controllers.pid.PID``: P + Ki' Ts / (z - 1) + Kd' N (z - 1) / (z - 1 + N Ts)."""
    p, ki, kd = gains.effective()
    tf = Rational([p], [1.0]) + Rational([ki * ts], [1.0, -1.0])
    if kd > 0:
        n = gains.derivative_filter_per_s
        tf = tf + Rational([kd * n, -kd * n], [1.0, -1.0 + n * ts])
    return tf


def plant_inverse_tf(config: StageControllerConfig, scheme: str) -> Rational:
    """m x'' + c x' + k x of ``controllers.plant_inverse.PlantInverse`` as a transfer function (N/m)."""
    m, c, k = config.model.mass_kg, config.model.damping_N_s_per_m, config.model.stiffness_N_per_m
    ts = config.sample_time_s
    if scheme == "central":  # (z - 2 + 1/z) m / Ts^2 + (z - 1/z) c / (2 Ts) + k, times z / z
        return Rational([m / ts**2 + c / (2 * ts), -2 * m / ts**2 + k, m / ts**2 - c / (2 * ts)], [1.0, 0.0])
    # (1 - 2/z + 1/z^2) m / Ts^2 + (1 - 1/z) c / Ts + k, times z^2 / z^2
    return Rational([m / ts**2 + c / ts + k, -2 * m / ts**2 - c / ts, m / ts**2], [1.0, 0.0, 0.0])


def plant_tf(config: StageControllerConfig) -> Rational:
    """ZOH discretization of the controller's model 1/(m s^2 + c s + k) (m/N)."""
    from scipy.signal import cont2discrete  # here, not at the top: scipy.signal is 70 MB in every run's process

    m = config.model
    num, den, _ = cont2discrete(([1.0], [m.mass_kg, m.damping_N_s_per_m, m.stiffness_N_per_m]),
                                config.sample_time_s, method="zoh")
    return Rational(np.ravel(num), np.ravel(den))


def apply(tf: Rational, x: np.ndarray) -> np.ndarray:
    """Filter ``x`` (samples from rest at 0) through a causal ``tf`` (relative degree >= 0)."""
    if tf.relative_degree < 0:
        raise ValueError("a non-causal transfer function cannot be applied sample by sample")
    from scipy.signal import lfilter  # see plant_tf

    b = np.concatenate([np.zeros(tf.relative_degree), tf.num])
    return lfilter(b, tf.den, x)


@dataclass(frozen=True)
class LoopModel:
    """The blocks of the module docstring for one controller configuration; loop functions on demand.

    The loop functions are combined from the blocks' frequency responses (composing the polynomials
    instead would add exactly cancelling factors at z = 1 that round-off turns into spurious roots).
    """

    config: StageControllerConfig
    plant: Rational
    pid: Rational
    feedforward: Rational
    g_inverse: Rational
    ecoil_pi: Rational | None

    @classmethod
    def of(cls, config: StageControllerConfig) -> "LoopModel":
        ts = config.sample_time_s
        return cls(config, plant_tf(config), pid_tf(config.pid, ts),
                   plant_inverse_tf(config, config.feedforward_scheme), plant_inverse_tf(config, "backward"),
                   pid_tf(config.ecoil_pi, ts) if config.ecoil else None)

    def response(self, name: str, frequency_hz: np.ndarray) -> np.ndarray:
        """Frequency response of ``plant``, ``feedback`` (K_y), ``open_loop`` (L), ``sensitivity`` (S),
        ``complementary`` (T), ``tracking`` (T_r) or ``command_to_position`` (J)."""
        ts = self.config.sample_time_s
        p, c = self.plant.response(frequency_hz, ts), self.pid.response(frequency_hz, ts)
        pi = self.ecoil_pi.response(frequency_hz, ts) if self.ecoil_pi is not None else 0.0
        k_y = (1 + pi) * c + pi * self.g_inverse.response(frequency_hz, ts)
        s = 1.0 / (1.0 + p * k_y)
        values = {"plant": lambda: p, "feedback": lambda: k_y, "open_loop": lambda: p * k_y,
                  "sensitivity": lambda: s, "complementary": lambda: 1.0 - s,
                  "tracking": lambda: p * (1 + pi) * (self.feedforward.response(frequency_hz, ts) + c) * s,
                  "command_to_position": lambda: p * (1 + pi) * s}
        if name not in values:
            raise ValueError(f"unknown loop function {name!r}; one of {sorted(values)}")
        return np.asarray(values[name](), dtype=complex) * np.ones(np.shape(frequency_hz))
