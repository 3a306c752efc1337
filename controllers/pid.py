"""Discrete PID (and PI) controller with a filtered derivative, sample time Ts; output in the caller's units.

Forms (docs/design.md, D1), both with forward-Euler integrator and derivative filter as printed in Sec. 3.3:

- ``printed`` (default, the paper's and Simulink's "ideal" form):
  u = Kp * (1 + Ki*Ts/(z-1) + Kd*N/(1 + N*Ts/(z-1))) e  -- Kp multiplies every term.
- ``parallel``: u = (Kp + Ki*Ts/(z-1) + Kd*N/(1 + N*Ts/(z-1))) e.

Difference equations (I and D are the integrator and filtered-derivative states):
  u_k = P * e_k + I_k + D_k
  I_{k+1} = I_k + Ki' * Ts * e_k
  D_k = (1 - N*Ts) * D_{k-1} + Kd' * N * (e_k - e_{k-1})
with P = Kp, Ki' = Kp*Ki, Kd' = Kp*Kd for the printed form and P, Ki', Kd' = Kp, Ki, Kd for the parallel one.
The derivative filter is stable for 0 <= N*Ts < 2.

N is not given in the paper (docs/design.md, D2); the parameter set carries it (calibrated once, globally).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from controllers.errors import ConfigError, check_choice, check_range

FORMS = ("printed", "parallel")
# Far above any stable loop of this stage (Kp 175, Ki 11500 at most in the paper), yet low enough that the
# printed form's Kp Ki and Kp Kd times a stroke-sized error stay far from float overflow, which would reach the
# DACs as a NaN voltage.
MAX_GAIN = 1e6


def check_derivative_filter(n_per_s: float, sample_time_s: float, kd: float, *, n_name: str, ts_name: str) -> None:
    """Refuse a derivative filter that is unstable at this sample time (N Ts >= 2) where a derivative acts."""
    if kd > 0 and not n_per_s * sample_time_s < 2.0:
        raise ConfigError(f"{n_name} must be below 2 / {ts_name} = {2.0 / sample_time_s:g} 1/s for a stable "
                          f"derivative filter, got {n_per_s:g} 1/s")


def check_gain(name: str, value: float) -> float:
    """Return ``value`` as float if it is a gain in [0, ``MAX_GAIN``], else raise ``ConfigError`` naming it."""
    return check_range(name, value, 0.0, MAX_GAIN, hint="gains are >= 0 (the sign convention keeps them positive) "
                                                      "and bounded far above any stable loop")


@dataclass(frozen=True)
class PIDGains:
    """Kp, Ki (1/s), Kd (s), derivative filter N (1/s) and the form; units of u per unit of e."""

    kp: float
    ki: float
    kd: float
    derivative_filter_per_s: float
    form: str

    def __post_init__(self) -> None:
        check_choice("PID form", self.form, FORMS)
        for name in ("kp", "ki", "kd", "derivative_filter_per_s"):
            check_gain(f"PID gain {name}", getattr(self, name))

    def effective(self) -> tuple[float, float, float]:
        """(P, Ki', Kd') of the difference equations."""
        if self.form == "printed":
            return self.kp, self.kp * self.ki, self.kp * self.kd
        return self.kp, self.ki, self.kd


@dataclass
class PID:
    """A PID (a PI when kd = 0) with explicit, resettable state."""

    gains: PIDGains
    sample_time_s: float
    integral: float = field(default=0.0, init=False)
    derivative: float = field(default=0.0, init=False)
    previous_error: float | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        check_derivative_filter(self.gains.derivative_filter_per_s, self.sample_time_s, self.gains.kd,
                                n_name="derivative filter N", ts_name="Ts")
        n_ts = self.gains.derivative_filter_per_s * self.sample_time_s
        self._p, ki, kd = self.gains.effective()
        self._ki_ts = ki * self.sample_time_s  # the integrator's gain per sample: u's I_k grows by Ki' Ts e_k
        self._decay = 1.0 - n_ts
        self._kdn = kd * self.gains.derivative_filter_per_s

    def reset(self) -> None:
        self.integral = 0.0
        self.derivative = 0.0
        self.previous_error = None

    def step(self, error: float) -> float:
        """Output u_k for error e_k; advances the state to k+1."""
        prev = error if self.previous_error is None else self.previous_error
        self.derivative = self._decay * self.derivative + self._kdn * (error - prev)
        u = self._p * error + self.integral + self.derivative
        self.integral += self._ki_ts * error
        self.previous_error = error
        return u
