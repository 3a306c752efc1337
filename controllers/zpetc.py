"""Zero-phase-error tracking control (Tomizuka 1987) of the identified closed loop: a reference prefilter.

The closed loop r -> y of ``StageController`` is T_r = P (1 + PI)(FF + C) S (``controllers.loop_model``,
from the controller's model, never the plant's truth). Its zeros are those of (1 + PI) and (FF + C), which
are stable and invertible, and the ZOH sampling zero of P = Bp / Ap at z = -b2/b1 (about -0.96 at 1 kHz),
which is not (its inverse rings at the Nyquist frequency). ZPETC inverts the acceptable part and replaces
Bp by its zero-phase image: the desired position is y_d = H r with

  H = Bp(q) Bp*(q) / (q Bp(1)^2) * W(q),   Bp*(q) = b1 + b2 q,   so that H(e^jw) is real (no phase error),

and W = sum_{n=0..M} (g u)^n with u = -(q - 2 + 1/q), g = b1 b2 / (b1 + b2)^2 compensates ZPETC's gain
droop |Bp|^2 / Bp(1)^2 = 1 - g u (extended ZPETC, after Torfs et al. 1992): the gain error is (g u)^(M+1),
1e-9 at 10 Hz for M = 2. The shaped reference r* fed to the loop is the one that makes the model's output
exactly y_d: the force F = Ap(q) Bp*(q) W(q) r / (q Bp(1)^2) moves the model along y_d, and
  r* = [(1 + PI)(FF + C)]^-1 (F + K_y y_d)
is what the controller needs to command F while y = y_d (K_y: its feedback, ``loop_model``). Preview:
F needs r_{k+2+M}; ``preview_samples`` = 2 + M. The stage's references are planned in advance, so the
prefilter runs over the whole reference before the run (``plan``); beyond its end the reference continues as
its point reflection, and before the start it rests at its first value.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.errors import ConfigError, check_range
from controllers.loop_model import LoopModel, Rational, apply
from controllers.stage_controller import StageControllerConfig, WrappedStageController

MIN_PREVIEW = 2  # relative degree 1 of P plus the one unacceptable sampling zero
MAX_PREVIEW = 50  # samples; each one beyond 2 is one term of the gain compensation W


def _noncausal(coeffs_desc: np.ndarray, lead: int, x: np.ndarray) -> np.ndarray:
    """y_k = sum_i c_i x_{k + lead - i} for a polynomial in q (highest power first, its degree minus
    ``lead`` being the power of the last coefficient); x rests at x_0 before its start and continues
    after its end as its point reflection about the last sample (position and velocity continuous)."""
    deg = len(coeffs_desc) - 1
    ahead, behind = lead, deg - lead
    after = 2.0 * x[-1] - x[-2:-2 - ahead:-1] if ahead else np.zeros(0)
    padded = np.concatenate([np.full(behind, x[0]), x, after])
    return np.convolve(padded, coeffs_desc, mode="valid")


@dataclass(frozen=True)
class ZpetcPrefilter:
    """The shaped reference r* for the closed loop of one controller configuration (see module doc)."""

    config: StageControllerConfig
    preview_samples: int = 4  # assumed: M = 2 gain-compensation terms, gain error 1e-9 at 10 Hz

    def __post_init__(self) -> None:
        check_range("ZPETC preview", self.preview_samples, MIN_PREVIEW, MAX_PREVIEW, unit="samples",
                    hint="2 samples for the plant's delay and sampling zero, each further one compensates gain")
        model = LoopModel.of(self.config)
        b1, b2 = model.plant.num if len(model.plant.num) == 2 else (0.0, model.plant.num[0])
        if not (b1 > 0 and abs(b2 / b1) < 1.0 + 1e-12 and b2 >= 0):
            raise ConfigError(f"ZPETC: the sampled plant model's numerator {model.plant.num} is not b1 z + b2 "
                              "with 0 <= b2 <= b1; check the controller's m, c, k")
        gain = b1 * b2 / (b1 + b2) ** 2
        w = np.array([1.0])
        term = np.array([1.0])
        minus_u = np.array([1.0, -2.0, 1.0])  # q - 2 + 1/q, times q (lead 1)
        for _ in range(self.preview_samples - MIN_PREVIEW):
            term = np.convolve(term, -gain * minus_u)
            w = np.pad(w, 1) + term  # both symmetric about q^0
        m_terms = self.preview_samples - MIN_PREVIEW
        bp1 = (b1 + b2) ** 2
        b_star = np.array([b2, b1])  # b2 q + b1
        object.__setattr__(self, "_force", (np.convolve(np.convolve(model.plant.den, b_star), w) / bp1,
                                            2 + m_terms))
        object.__setattr__(self, "_position", (np.convolve(np.convolve([b1, b2], b_star), w) / bp1, 1 + m_terms))
        boost = (model.ecoil_pi + 1.0) if model.ecoil_pi is not None else Rational([1.0], [1.0])
        shaped = boost * (model.feedforward + model.pid)
        zeros = np.roots(shaped.num)
        if zeros.size and np.max(np.abs(zeros)) >= 1.0:
            raise ConfigError(f"ZPETC: the closed loop has a zero at |z| = {np.max(np.abs(zeros)):.4g} >= 1 "
                              "(from the PID or feedforward); ZPETC cannot invert it, change the gains")
        object.__setattr__(self, "_model", model)
        object.__setattr__(self, "_inverse", Rational(shaped.den, shaped.num))

    def _reference(self, reference_m: np.ndarray) -> np.ndarray:
        r = np.asarray(reference_m, dtype=float)
        if r.ndim != 1 or len(r) <= self.preview_samples:
            raise ConfigError(f"ZPETC: the preview of {self.preview_samples} samples is longer than the reference "
                              f"({len(r)} samples); run longer or shorten the preview")
        return r

    def desired(self, reference_m: np.ndarray) -> np.ndarray:
        """y_d = H r (m): what the model's output follows when fed ``shaped(r)``, with no phase error and the gain
        error (g u)^(M+1) of the module doc."""
        r = self._reference(reference_m)
        return r[0] + self._desired_deviation(r - r[0])

    def _desired_deviation(self, deviation_m: np.ndarray) -> np.ndarray:
        return _noncausal(self._position[0], self._position[1], deviation_m)

    def shaped(self, reference_m: np.ndarray) -> np.ndarray:
        """r* (m) for the reference r_k (m), same length."""
        r = self._reference(reference_m)
        r0 = r[0]
        dev = r - r0  # the loop is linear and at rest at r0: shape the deviation
        force = _noncausal(self._force[0], self._force[1], dev)
        y_d = self._desired_deviation(dev)
        m = self._model
        feedback = apply(m.pid, y_d)
        if m.ecoil_pi is not None:
            feedback = feedback + apply(m.ecoil_pi, feedback) + apply(m.ecoil_pi, apply(m.g_inverse, y_d))
        return r0 + apply(self._inverse, force + feedback)


@dataclass
class ZpetcController(WrappedStageController):
    """``StageController`` fed the ZPETC-shaped reference; conforms to ``controllers.Controller``."""

    preview_samples: int = 4
    prefilter: ZpetcPrefilter = field(init=False)
    _shaped: list[float] | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.prefilter = ZpetcPrefilter(self.config, self.preview_samples)

    def plan(self, reference_m: np.ndarray) -> None:
        """Shape the whole reference before the run (the preview)."""
        self._shaped = self.prefilter.shaped(reference_m).tolist()
        self._sample = 0

    def step(self, encoder_count: int, reference_m: float, next_reference_m: float | None = None) -> tuple[int, int]:
        if self._shaped is None:
            raise ConfigError("ZPETC needs the reference in advance: call plan(reference) before the run")
        k = min(self._sample, len(self._shaped) - 1)
        self._sample += 1
        return self._inner_step(encoder_count, self._shaped[k], self._shaped[min(k + 1, len(self._shaped) - 1)])
