"""The stage controller's safety layer: it watches what the DAQ card sees and, on a fault, stops the drive.

Inputs per sample k (nothing else: this is what the real card offers): the encoder count, the read head's
alarm line, the reference r_k (m) and the two DAC codes the controller wants to write. Trips, checked in
this order, each with a one-line reason:

- ``encoder alarm``: the read head raised its alarm line (lost signal);
- ``tracking error``: |y - r| beyond ``tracking_error_m + tracking_error_lag_s * v_ref``, where v_ref is the
  reference's speed held at its recent peak (a following-error limit that grows with the commanded speed,
  as motion controllers' do: a loop tracking a moving reference lags it by a few samples);
- ``DAC1 at its end code``: DAC1 held at code_min or code_max for ``dac_end_s`` (the main coil's command
  cannot follow; DAC2 is left out: the e-coil's end code only limits its 1/A share, and it saturates in the
  paper's own 10 Hz sine and 5 mm step);
- ``frozen count``: the count has not changed for ``frozen_count_s`` while the reference stood more than
  ``frozen_reference_m`` from where it was at the last count (an encoder that stopped counting without raising
  its alarm). The time counts from when the reference left that band (and restarts if it comes back), not from
  the last count: a stage that rests quietly on one count and then starts a ramp is not frozen.

On a trip the layer latches: from then on it writes ``zero_codes`` (the codes of zero coil current on DAC1
and DAC2) whatever the controller asks, and ``trip`` says when and why. ``reset()`` re-arms it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from controllers.errors import check_positive


@dataclass(frozen=True, kw_only=True)
class SafetyLimits:
    """The trip limits (SI units) and what the card must write to stop the drive."""

    sample_time_s: float
    encoder_resolution_m: float
    tracking_error_m: float
    tracking_error_lag_s: float
    speed_hold_s: float  # the time constant over which the reference's peak speed is forgotten
    dac_end_s: float
    frozen_count_s: float
    frozen_reference_m: float
    dac_code_min: int
    dac_code_max: int
    zero_codes: tuple[int, int]

    def __post_init__(self) -> None:
        for name in ("sample_time_s", "encoder_resolution_m", "tracking_error_m", "speed_hold_s", "dac_end_s",
                     "frozen_count_s", "frozen_reference_m"):
            check_positive(f"safety.{name}", getattr(self, name))
        if not (self.tracking_error_lag_s >= 0 and math.isfinite(self.tracking_error_lag_s)):
            check_positive("safety.tracking_error_lag_s", self.tracking_error_lag_s, unit="s")


@dataclass(frozen=True)
class SafetyTrip:
    """When the safety layer tripped (s, the sample's time) and why."""

    t_s: float
    reason: str

    def to_json(self) -> dict:
        return {"t_s": round(self.t_s, 6), "reason": self.reason}


class SafetyMonitor:
    """Checks each sample's inputs against ``SafetyLimits``; latches the first trip (explicit state)."""

    def __init__(self, limits: SafetyLimits) -> None:
        self.limits = limits
        ts = limits.sample_time_s
        self._decay = math.exp(-ts / limits.speed_hold_s)
        self._dac_end_samples = max(1, round(limits.dac_end_s / ts))
        self._frozen_samples = max(1, round(limits.frozen_count_s / ts))
        self.reset()

    def reset(self) -> None:
        self.trip: SafetyTrip | None = None
        self._k = 0
        self._previous_reference: float | None = None
        self._speed = 0.0
        self._end_run = 0
        self._count: int | None = None
        self._reference_at_count = 0.0
        self._away_since: int | None = None  # first sample of the reference's stay beyond the band

    def check(self, encoder_count: int, alarm: bool, reference_m: float, codes: tuple[int, int]) -> tuple[int, int]:
        """The codes to write this sample: ``codes``, or ``zero_codes`` once tripped."""
        lim = self.limits
        k, self._k = self._k, self._k + 1
        if self.trip is not None:
            return lim.zero_codes
        ts = lim.sample_time_s
        if self._previous_reference is not None:
            self._speed = max(abs(reference_m - self._previous_reference) / ts, self._speed * self._decay)
        self._previous_reference = reference_m
        if encoder_count != self._count:
            self._count, self._reference_at_count, self._away_since = encoder_count, reference_m, None
        self._end_run = self._end_run + 1 if codes[0] in (lim.dac_code_min, lim.dac_code_max) else 0
        error = encoder_count * lim.encoder_resolution_m - reference_m
        allowed = lim.tracking_error_m + lim.tracking_error_lag_s * self._speed
        moved = abs(reference_m - self._reference_at_count)
        if moved <= lim.frozen_reference_m:
            self._away_since = None
        elif self._away_since is None:
            self._away_since = k
        reason = None
        if alarm:
            reason = "encoder alarm: the read head lost the scale's signal"
        elif abs(error) > allowed:
            reason = f"tracking error {error * 1e6:.3g} um beyond the limit {allowed * 1e6:.3g} um"
        elif self._end_run >= self._dac_end_samples:
            reason = f"DAC1 at its end code {codes[0]} for {self._end_run * ts * 1e3:.0f} ms"
        elif self._away_since is not None and k - self._away_since >= self._frozen_samples:
            reason = (f"frozen count: no count for {(k - self._away_since) * ts * 1e3:.0f} ms while the reference "
                      f"stood more than {lim.frozen_reference_m * 1e6:.3g} um away (now {moved * 1e6:.3g} um)")
        if reason is None:
            return codes
        self.trip = SafetyTrip(k * ts, reason)
        return lim.zero_codes
