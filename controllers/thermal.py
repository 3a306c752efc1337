"""A lumped thermal chain (capacities C_i in J/K, conductances G_i in W/K from node i to node i + 1, the last
node's to ambient) heated at its first node by P (W): C dT/dt = P e_0 - L T, T the rises above ambient (K).

``step(power_W, dt_s)`` advances the rises exactly for a power held over ``dt_s`` (the matrix exponential of
the linear chain, so any step is stable); ``steady_rises_K(power_W)`` is L^-1 e_0 P (the first node's rise
is P times the sum of the 1/G_i). ``time_constants_s`` are the chain's modes' -1/eigenvalues. Pure numpy/scipy:
the same chain is the twin's truth (the winding, the bobbin/head, the motor case) and the model from which a
controller estimates the winding's temperature (``twin.experiments.coil_heating``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.linalg import expm

from controllers.errors import ConfigError


@dataclass
class ThermalChain:
    """The chain's capacities and conductances, and its rises above ambient ``rises_K`` (start: 0)."""

    capacities_J_per_K: Sequence[float]
    conductances_W_per_K: Sequence[float]
    rises_K: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        c, g = np.asarray(self.capacities_J_per_K, float), np.asarray(self.conductances_W_per_K, float)
        if c.shape != g.shape or c.ndim != 1 or c.size == 0:
            raise ConfigError(f"a thermal chain needs one conductance per capacity, got {c.size} and {g.size}")
        if np.any(~np.isfinite(c)) or np.any(c <= 0) or np.any(~np.isfinite(g)) or np.any(g <= 0):
            raise ConfigError(f"thermal capacities and conductances must be > 0, got C = {c.tolist()} J/K, "
                              f"G = {g.tolist()} W/K")
        n = c.size
        laplacian = np.diag(g.copy())  # node i's own conductance onward
        for i in range(n - 1):
            laplacian[i + 1, i + 1] += g[i]
            laplacian[i, i + 1] = laplacian[i + 1, i] = -g[i]
        self._c, self._laplacian = c, laplacian
        self._rate = -laplacian / c[:, None]  # dT/dt = rate T + e_0 P / C_0
        self._steps: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.rises_K = np.zeros(n)

    def steady_rises_K(self, power_W: float) -> np.ndarray:
        """Every node's rise (K) once a constant ``power_W`` has heated the first node for ever."""
        heat = np.zeros(self._c.size)
        heat[0] = power_W
        return np.linalg.solve(self._laplacian, heat)

    @property
    def time_constants_s(self) -> np.ndarray:
        """The chain's time constants (s), slowest first."""
        return np.sort(-1.0 / np.linalg.eigvals(self._rate).real)[::-1]

    def step(self, power_W: float, dt_s: float) -> np.ndarray:
        """Advance the rises by ``dt_s`` (s) under ``power_W`` held; returns them (K)."""
        if dt_s not in self._steps:
            phi = expm(self._rate * dt_s)
            per_watt = (np.eye(self._c.size) - phi) @ self.steady_rises_K(1.0)
            self._steps[dt_s] = (phi, per_watt)
        phi, per_watt = self._steps[dt_s]
        self.rises_K = phi @ self.rises_K + per_watt * power_W
        return self.rises_K
