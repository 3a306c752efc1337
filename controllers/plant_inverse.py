"""Plant inverse m*x'' + c*x' + k*x of a sampled position signal, in newtons.

One operator serves twice (Sec. 3.3, docs/design.md, D3): as the feedforward on the reference r and as
G^-1 on the measured position y for the electronic-coil loop. The paper's printed
``m (z-2)/(Ts z)`` is not a second difference; we use proper discrete derivatives:

- ``backward`` (default, causal): x'_k = (x_k - x_{k-1})/Ts, x''_k = (x_k - 2 x_{k-1} + x_{k-2})/Ts^2.
- ``central`` (needs the next sample, so only for a reference known ahead):
  x'_k = (x_{k+1} - x_{k-1})/(2 Ts), x''_k = (x_{k+1} - 2 x_k + x_{k-1})/Ts^2.

State: the last two samples. Before any sample the signal is taken to have rested at its first value.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from controllers.errors import ConfigError, check_choice, check_positive

SCHEMES = ("backward", "central")


@dataclass(frozen=True)
class MassSpringDamper:
    """The controller's model of the stage: mass (kg), damping (N s/m), stiffness (N/m)."""

    mass_kg: float
    damping_N_s_per_m: float
    stiffness_N_per_m: float

    def __post_init__(self) -> None:
        check_positive("mass_kg", self.mass_kg, unit="kg")
        if not self.damping_N_s_per_m >= 0:
            raise ConfigError(f"damping_N_s_per_m must be >= 0, got {self.damping_N_s_per_m:g}")
        check_positive("stiffness_N_per_m", self.stiffness_N_per_m, unit="N/m")


@dataclass
class PlantInverse:
    """Sampled m x'' + c x' + k x (N) with explicit, resettable state (the last two inputs, m)."""

    model: MassSpringDamper
    sample_time_s: float
    scheme: str = "backward"
    previous: float | None = field(default=None, init=False)
    before_previous: float | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        check_positive("sample_time_s", self.sample_time_s, unit="s")
        check_choice("derivative scheme", self.scheme, SCHEMES)
        ts, m = self.sample_time_s, self.model  # the step's constants, once: the same doubles as written out
        self._central = self.scheme == "central"
        self._two_ts, self._ts_squared = 2.0 * ts, ts * ts
        self._m, self._c, self._k = m.mass_kg, m.damping_N_s_per_m, m.stiffness_N_per_m

    def reset(self) -> None:
        self.previous = None
        self.before_previous = None

    def step(self, x: float, x_next: float | None = None) -> float:
        """Force (N) for sample x_k (m); ``x_next`` = x_{k+1} is required by the central scheme."""
        previous = self.previous
        if previous is None:
            previous = self.previous = self.before_previous = x
        if self._central:
            if x_next is None:
                raise ConfigError("the central derivative scheme needs the next reference sample")
            vel = (x_next - previous) / self._two_ts
            acc = (x_next - 2.0 * x + previous) / self._ts_squared
        else:
            vel = (x - previous) / self.sample_time_s
            acc = (x - 2.0 * previous + self.before_previous) / self._ts_squared
        self.before_previous, self.previous = previous, x
        return self._m * acc + self._c * vel + self._k * x
