"""The sampled closed loop at 1 kHz: read encoder -> controller -> write DACs -> advance physics.

At sample k (t_k = k Ts) the controller reads the encoder count of the head's position at t_k and writes
two DAC codes that take effect at t_k and hold until t_{k+1} (``StageHardware``). The feedforward therefore
uses r_k (and r_{k+1} with the ``central`` scheme). The loop records a ``Trace`` and stops with
``RunDiverged`` (when, and what) on NaN, a head position beyond the stroke's end stops, a tracking error
above 1 mm (an unstable loop held in a limit cycle by the drive's saturation), or a MuJoCo warning.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Callable, Protocol

import numpy as np

from controllers.errors import ConfigError
from controllers.protocol import Controller
from twin.hardware.stage_hardware import Event, StageHardware

END_STOP_M = 5.1e-3  # assumed: end stops 0.1 mm beyond the rated +-5 mm stroke
LOST_TRACKING_M = 1e-3  # an error of a fifth of the stroke: the loop oscillates against its saturations


class RunDiverged(ConfigError):
    """The closed loop left the physical envelope; ``trace`` holds the samples up to that point."""

    def __init__(self, message: str, trace: "Trace") -> None:
        super().__init__(message)
        self.trace = trace


@dataclass
class Trace:
    """Per-sample signals of a run, all arrays of shape (n,). Errors are e = y - r (paper's convention)."""

    t_s: np.ndarray
    reference_m: np.ndarray
    measured_m: np.ndarray
    true_position_m: np.ndarray
    intermediate_position_m: np.ndarray
    error_m: np.ndarray
    force_command_N: np.ndarray
    force_measured_N: np.ndarray
    force_ecoil_N: np.ndarray
    dac1_code: np.ndarray
    dac2_code: np.ndarray
    drive_voltage_V: np.ndarray
    current_command_A: np.ndarray
    current_A: np.ndarray
    lorentz_force_N: np.ndarray

    @classmethod
    def empty(cls, n: int) -> "Trace":
        arrays = {f.name: np.zeros(n, dtype=np.int32 if f.name.endswith("_code") else float) for f in fields(cls)}
        return cls(**arrays)

    def truncated(self, n: int) -> "Trace":
        return Trace(**{f.name: getattr(self, f.name)[:n] for f in fields(self)})

    def __len__(self) -> int:
        return len(self.t_s)

    def save(self, path: str) -> None:
        """Write all arrays to an ``.npz`` file."""
        np.savez_compressed(path, **{f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True)
class Metrics:
    """RMSE and MAXE (m) of e = y - r over [window_start_s, window_end_s]."""

    rmse_m: float
    maxe_m: float
    window_start_s: float
    window_end_s: float


def metrics(trace: Trace, transient_s: float) -> Metrics:
    """RMSE and MAXE of the tracking error after the start-up transient."""
    mask = trace.t_s >= transient_s - 1e-12
    if not np.any(mask):
        raise ConfigError(f"the metrics window starts at {transient_s:g} s, after the run's end "
                          f"({trace.t_s[-1]:g} s); run longer or shorten the transient")
    e = trace.error_m[mask]
    return Metrics(float(np.sqrt(np.mean(e * e))), float(np.max(np.abs(e))), float(trace.t_s[mask][0]),
                   float(trace.t_s[-1]))


class Observer(Protocol):
    """Receives the trace as it grows (e.g. the Rerun stream): samples [start, stop) are new."""

    def on_samples(self, trace: Trace, start: int, stop: int, events: list[Event]) -> None: ...


def run_closed_loop(hardware: StageHardware, controller: Controller, reference_m: np.ndarray, *,
                    observers: tuple[Observer, ...] = (), observe_every: int = 1000,
                    lost_tracking_m: float = LOST_TRACKING_M,
                    progress: Callable[[float], None] | None = None) -> Trace:
    """Run ``len(reference_m)`` samples; ``reference_m[k]`` is r at t_k. Returns the full trace.

    ``lost_tracking_m`` is the error beyond which the run counts as diverged (``inf`` for open loop).
    Any ``controllers.Controller`` runs; its optional ``plan(reference)`` is called first, and without a
    ``last`` (``ControllerSignals``) the trace's force columns are NaN.
    """
    n = len(reference_m)
    tr = Trace.empty(n)
    ph = hardware.physics
    res = hardware.encoder.params.resolution_m
    if hasattr(controller, "plan"):
        controller.plan(np.asarray(reference_m, dtype=float))
    nan_signals = (math.nan,) * 5
    ts = hardware.sample_time_s
    tr.t_s[:] = np.arange(n) * ts
    tr.reference_m[:] = reference_m
    ref = tr.reference_m.tolist()  # Python floats: cheap per-sample indexing
    ref_next = ref[1:] + ref[-1:]
    last_flush = 0
    for k in range(n):
        count = hardware.read_encoder()
        x = ph.head_position_m
        r = ref[k]
        y = count * res
        lost = abs(y - r) > lost_tracking_m
        if not (abs(x) <= END_STOP_M) or lost or (k % 100 == 0 and ph.warnings()):
            if ph.warnings():
                what = f"MuJoCo warning {ph.warnings()}"
            elif lost:
                what = f"tracking error {(y - r) * 1e3:.3g} mm exceeds {lost_tracking_m * 1e3:g} mm"
            else:
                what = f"head position {x:.6g} m" + (" beyond the end stops at +-5.1 mm" if math.isfinite(x) else "")
            tr.error_m[:k] = tr.measured_m[:k] - tr.reference_m[:k]
            partial = tr.truncated(k)
            for obs in observers:
                obs.on_samples(partial, last_flush, k, hardware.events.events)
            raise RunDiverged(f"the closed loop diverged at t = {k * ts:.4f} s: {what}; lower the gains "
                              "or check the parameters", partial)
        code1, code2 = controller.step(count, r, ref_next[k])
        s = getattr(controller, "last", None) or nan_signals
        tr.measured_m[k] = y
        tr.true_position_m[k] = x
        tr.intermediate_position_m[k] = ph.intermediate_position_m
        tr.force_command_N[k] = s[2]  # ControllerSignals: force_command_N, force_measured_N, force_ecoil_N
        tr.force_measured_N[k] = s[3]
        tr.force_ecoil_N[k] = s[4]
        tr.dac1_code[k] = code1
        tr.dac2_code[k] = code2
        tr.current_A[k] = ph.coil_current_A
        tr.lorentz_force_N[k] = ph.lorentz_force_N
        hardware.write_dacs(code1, code2)
        hardware.advance()
        tr.drive_voltage_V[k] = hardware.drive_voltage_V
        tr.current_command_A[k] = hardware.commanded_current_A
        if (k + 1) % observe_every == 0 or k + 1 == n:
            tr.error_m[last_flush:k + 1] = tr.measured_m[last_flush:k + 1] - tr.reference_m[last_flush:k + 1]
            for obs in observers:
                obs.on_samples(tr, last_flush, k + 1, hardware.events.events)
            last_flush = k + 1
            if progress is not None:
                progress((k + 1) / n)
    return tr
