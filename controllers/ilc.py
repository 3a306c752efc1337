"""Frequency-domain iterative learning control (ILC) on top of ``StageController``, for repeated references.

Each trial runs the same reference from the same start. The controller records its own tracking error
e_j = y - r (encoder and reference only) and, after the trial (``learn``), updates a learned force that joins
the force command F_cmd in the next trial (like the model feedforward):

    f_{j+1} = Q (f_j - alpha J^-1 e_j),

with J = P (1 + PI) S the model's map from a force added to F_cmd to the position (the process sensitivity
P S, times the e-coil's 1 + PI; ``controllers.loop_model``, from the controller's model only), inverted
non-causally over the whole trial with the FFT (zero-padded to twice the trial: no wrap-around), the
robustness filter Q(f) = 1 / (1 + (f / f_Q)^(2 n)) applied with zero phase, and the learning gain alpha.
With a model error Delta = J_true / J - 1 the error contracts at every frequency where
|Q (1 - alpha (1 + Delta))| < 1: for alpha = 0.5 any |Delta| < 1 (at any phase up to 60 deg) converges
monotonically. Above f_Q (below the flexures' 115/117 Hz anti-resonance/resonance pair, which the model
does not know) Q stops learning. The DC bin is not learned (J(0) = 0: the PID's integrator owns it).

Progress is judged by the rms error after ``judged_from_s`` (the twin's metrics window; the whole trial
is learned). Learning stops when that error reaches the floor, the encoder's quantization noise
q / sqrt(12) (2.9 nm for q = 10 nm): below it the encoder cannot tell the error from its own rounding. It
also stops when the rms error grows for 3 trials in a row (a gain or Q filter too aggressive for the real
plant): the learned force of the best trial is restored and ``stop_reason``/``stop_message`` say so.

Once the repeating error is learned, DAC1's 1.7 mN force steps are the largest non-repeating error in motion,
and learning cannot remove what does not repeat: the controller's ``dac1_rounding_to_dac2`` (beyond the paper,
``control.dac1_rounding_to_dac2``, off by default as in the paper's architecture) re-sends DAC1's rounding on
DAC2 for any controller, this one included.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controllers.errors import ConfigError, check_range
from controllers.loop_model import LoopModel
from controllers.protocol import LearningStop
from controllers.stage_controller import WrappedStageController

GROWING_TRIALS_TO_STOP = 3


@dataclass(frozen=True)
class IlcSettings:
    """Learning gain, Q filter (cut-off Hz, order) and the error floor (m; None: encoder q / sqrt(12))."""

    learning_gain: float = 0.5  # assumed: converges for any model error below 100 %; averages noise (module doc)
    q_cutoff_hz: float = 60.0  # assumed: half the flexures' 115/117 Hz mode pair, Q(115 Hz) = 0.005
    q_order: int = 4  # assumed: 4th-order Butterworth magnitude, applied forward and backward
    floor_m: float | None = None
    judged_from_s: float = 1.0  # the twin's metrics window: the sine's start from rest is not learnable above f_Q

    def __post_init__(self) -> None:
        check_range("ILC learning gain", self.learning_gain, 1e-3, 10.0,
                    hint="0.5 halves the repeating error per trial; above 2 learning diverges")
        check_range("ILC Q-filter cut-off", self.q_cutoff_hz, 0.1, 500.0, unit="Hz",
                    hint="below the Nyquist frequency 500 Hz; 60 Hz stays below the flexures' 115 Hz mode")
        check_range("ILC Q-filter order", self.q_order, 1, 12)
        if self.floor_m is not None:
            check_range("ILC error floor", self.floor_m, 0.0, 1e-3, unit="m")


@dataclass
class IterativeLearningController(WrappedStageController):
    """``StageController`` plus a learned force command; conforms to ``controllers.LearningController``.

    ``reset()`` starts a trial (the learned force is kept); ``learn()`` ends it. ``trial_rmse_m`` lists the
    rms error of every finished trial over the whole trial, as the controller measured it.
    """

    settings: IlcSettings = IlcSettings()
    learned_N: np.ndarray | None = field(default=None, init=False)
    trial_rmse_m: list[float] = field(default_factory=list, init=False)
    best_trial: int | None = field(default=None, init=False)
    stop_reason: LearningStop | None = field(default=None, init=False)
    stop_message: str | None = field(default=None, init=False)
    _reference: np.ndarray | None = field(default=None, init=False)
    _error: np.ndarray = field(default_factory=lambda: np.zeros(0), init=False)
    _learned: list[float] = field(default_factory=list, init=False)
    _best_learned: np.ndarray | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.model = LoopModel.of(self.config)

    @property
    def floor_m(self) -> float:
        s = self.settings
        return s.floor_m if s.floor_m is not None else self.config.encoder_resolution_m / math.sqrt(12.0)

    @property
    def learning(self) -> bool:
        return self.stop_reason is None

    def plan(self, reference_m: np.ndarray) -> None:
        """The trial's reference; every trial must replay the first one's."""
        r = np.asarray(reference_m, dtype=float)
        if self._reference is None:
            self._reference = r.copy()
        elif r.shape != self._reference.shape or not np.array_equal(r, self._reference):
            raise ConfigError(f"ILC learns a repeating reference: this trial's reference ({len(r)} samples) differs "
                              f"from the first trial's ({len(self._reference)} samples); replay the same reference")
        if len(self._error) != len(r):
            self._error = np.zeros(len(r))
        self._sample = 0

    def step(self, encoder_count: int, reference_m: float, next_reference_m: float | None = None) -> tuple[int, int]:
        k = self._sample
        if k >= len(self._error):
            raise ConfigError("ILC needs the trial's reference in advance: call plan(reference) before each trial")
        self._sample = k + 1
        f = self._learned[k] if self._learned else 0.0
        codes = self._inner_step(encoder_count, reference_m, next_reference_m, added_command_N=f)
        self._error[k] = encoder_count * self.config.encoder_resolution_m - reference_m
        return codes

    def learn(self) -> bool:
        """End the trial: update the learned force; False once learning has stopped (floor or divergence)."""
        if self._sample != len(self._error) or not len(self._error):
            raise ConfigError(f"ILC: the trial ended after {self._sample} of {len(self._error)} samples; "
                              "learning needs whole trials")
        e = self._error
        start = int(round(self.settings.judged_from_s / self.config.sample_time_s))
        judged = e[start:] if start < len(e) else e
        rmse = float(np.sqrt(np.mean(judged * judged)))
        self.trial_rmse_m.append(rmse)
        if self.best_trial is None or rmse < self.trial_rmse_m[self.best_trial]:
            self.best_trial = len(self.trial_rmse_m) - 1
            self._best_learned = None if self.learned_N is None else self.learned_N.copy()
        if not self.learning:
            return False
        hist = self.trial_rmse_m
        if len(hist) > GROWING_TRIALS_TO_STOP and all(
                hist[-i] > hist[-i - 1] for i in range(1, GROWING_TRIALS_TO_STOP + 1)):
            self._set_learned(self._best_learned)
            self.stop_reason = LearningStop.DIVERGED
            self.stop_message = (
                f"ILC learning diverged: the rms error grew for {GROWING_TRIALS_TO_STOP} trials in a row "
                f"({hist[-GROWING_TRIALS_TO_STOP - 1] * 1e9:.4g} -> {rmse * 1e9:.4g} nm); learning stopped, the "
                f"best trial ({self.best_trial + 1}) kept; lower the learning gain or the Q-filter cut-off")
            return False
        if rmse <= self.floor_m:
            self.stop_reason = LearningStop.NOISE_FLOOR
            self.stop_message = (f"ILC reached the noise floor: rms error {rmse * 1e9:.3g} nm <= "
                                 f"{self.floor_m * 1e9:.3g} nm (encoder quantization); learning stopped")
            return False
        previous = self.learned_N if self.learned_N is not None else np.zeros(len(e))
        self._set_learned(self._filtered_update(previous, e))
        return True

    def _set_learned(self, learned: np.ndarray | None) -> None:
        self.learned_N = learned
        self._learned = [] if learned is None else learned.tolist()

    def _filtered_update(self, learned: np.ndarray, error: np.ndarray) -> np.ndarray:
        """Q (f - alpha J^-1 e) over the trial, by zero-padded FFT (non-causal, zero phase Q)."""
        n = len(error)
        n_fft = 1 << (2 * n - 1).bit_length()
        freqs = np.fft.rfftfreq(n_fft, self.config.sample_time_s)
        s = self.settings
        inverse = np.zeros(len(freqs), dtype=complex)
        inverse[1:] = 1.0 / self.model.response("command_to_position", freqs[1:])
        q = 1.0 / (1.0 + (freqs / s.q_cutoff_hz) ** (2 * s.q_order))
        spectrum = q * (np.fft.rfft(learned, n_fft) - s.learning_gain * inverse * np.fft.rfft(error, n_fft))
        return np.fft.irfft(spectrum, n_fft)[:n]
