"""System identification of Sec. 4.1: an open-loop force swept sine and a mass-spring-damper fit.

The sweep is a logarithmic chirp of force amplitude 0.1 N from f0 to f1 (0.1-100 Hz in the paper),
applied as a current with the one average force constant of the paper's model; the encoder measures the
response. The push/pull asymmetry of the real force constant is then part of what the fit cannot explain. The fit
minimizes the output error between the measured position and the zero-order-hold discretization of
1/(m s^2 + c s + k) driven by the same commanded force, starting from a frequency-domain estimate (linear
least squares on 1/H with the ZOH's half-sample delay removed). ``fit_percent`` is the normalized RMSE fit
100 (1 - |y - y_fit| / |y - mean(y)|), as system-identification tools report it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.signal


def log_chirp(t: np.ndarray, f0: float, f1: float, duration: float, amplitude: float) -> np.ndarray:
    """amplitude * sin(phase) with the instantaneous frequency rising exponentially from f0 to f1 (Hz)."""
    rate = math.log(f1 / f0) / duration
    return amplitude * np.sin(2 * math.pi * f0 * (np.exp(rate * t) - 1.0) / rate)


def _simulate(params: np.ndarray, force: np.ndarray, ts: float) -> np.ndarray:
    m, c, k = params
    num, den, _ = scipy.signal.cont2discrete(([1.0], [m, c, k]), ts, method="zoh")
    return scipy.signal.lfilter(np.squeeze(num), den, force)


@dataclass(frozen=True)
class MassSpringDamperFit:
    mass_kg: float
    damping_N_s_per_m: float
    stiffness_N_per_m: float
    fit_percent: float

    @property
    def natural_frequency_hz(self) -> float:
        return math.sqrt(self.stiffness_N_per_m / self.mass_kg) / (2 * math.pi)

    def response(self, frequency_hz: np.ndarray) -> np.ndarray:
        s = 2j * math.pi * np.asarray(frequency_hz)
        return 1.0 / (self.mass_kg * s * s + self.damping_N_s_per_m * s + self.stiffness_N_per_m)


def frequency_response(force: np.ndarray, position: np.ndarray, ts: float, f0: float, f1: float,
                       points: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """H = Y/F (m/N) at log-spaced frequencies inside the sweep's band, from the FFT of the whole record."""
    n = len(force)
    freqs = np.fft.rfftfreq(n, ts)
    fy, ff = np.fft.rfft(position - position.mean()), np.fft.rfft(force - force.mean())
    centres = np.geomspace(f0 * 1.5, f1 / 1.05, points)
    kept, h = [], []
    for fc in centres:
        band = (freqs > fc / 1.04) & (freqs < fc * 1.04)
        if np.any(band):  # at low frequency a short record has no bin in a narrow band
            kept.append(fc)
            h.append(np.sum(fy[band] * np.conj(ff[band])) / np.sum(np.abs(ff[band]) ** 2))
    return np.array(kept), np.array(h)


def fit_mass_spring_damper(force: np.ndarray, position: np.ndarray, ts: float, f0: float, f1: float) -> MassSpringDamperFit:
    """m, c, k from the commanded force (N) and the measured position (m), both sampled at ts (s)."""
    freqs, h = frequency_response(force, position, ts, f0, f1)
    w = 2 * math.pi * freqs
    inv = (1.0 / h) * np.exp(-1j * w * ts / 2)  # remove the zero-order hold's half-sample delay
    a = np.column_stack([np.ones_like(w), -w * w])
    k0, m0 = np.linalg.lstsq(a, inv.real, rcond=None)[0]
    c0 = float(np.linalg.lstsq(w[:, None], inv.imag, rcond=None)[0][0])
    guess = np.array([max(m0, 1e-4), max(c0, 1e-3), max(k0, 1.0)])
    y = position - position[0]
    scale = guess.copy()

    def residual(p):
        return _simulate(p * scale, force, ts) - y

    sol = scipy.optimize.least_squares(residual, np.ones(3), x_scale=np.ones(3), bounds=(1e-3, 1e3))
    m, c, k = sol.x * scale
    y_fit = _simulate(sol.x * scale, force, ts)
    fit = 100.0 * (1.0 - np.linalg.norm(y - y_fit) / np.linalg.norm(y - y.mean()))
    return MassSpringDamperFit(float(m), float(c), float(k), float(fit))
