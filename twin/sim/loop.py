"""The sampled closed loop at 1 kHz: read encoder -> controller -> write DACs -> advance physics.

At sample k (t_k = k Ts) the controller reads the encoder count of the head's position at t_k and writes
two DAC codes that take effect at t_k and hold until t_{k+1} (``StageHardware``). The feedforward therefore
uses r_k (and r_{k+1} with the ``central`` scheme). The loop records a ``Trace`` and stops with
``RunDiverged`` (when, and what) on NaN, a head position beyond the stroke's end stops, a tracking error
above 1 mm, a MuJoCo warning, or a limit cycle: an unstable loop held by a saturation (DAC1's end codes,
the drive's current or voltage compliance, the encoder's speed), which keeps the error bounded (0.6 mm rms
at Kp = 400, coil only) but is no tracking. The limit cycle is recognised from what physics allows a
tracking loop: within a window of ``LIMIT_CYCLE_WINDOW`` samples, the hardware is at a limit in at least
``LIMIT_CYCLE_SATURATED`` of them while DAC1's output reverses sign at least ``LIMIT_CYCLE_REVERSALS``
times. A reference inside the stroke and below the encoder's speed needs at most |k x| + |m a| ~ 9 N,
0.7 A of the drive's 4 A, so a loop that keeps hitting limits with an alternating command is oscillating;
its frequency (reversals / 2 per window) is named in the message.
A ``Trace`` saves to and loads from ``.npz``, ``.csv`` and ``.parquet`` files (with the run's settings as a
JSON header) and converts to a pandas DataFrame indexed by time.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from controllers.errors import ConfigError, read_text
from controllers.protocol import Controller, PlanningController
from controllers.safety import SafetyMonitor
from twin.hardware.stage_hardware import Event, StageHardware

LOST_TRACKING_M = 1e-3  # an error of a fifth of the stroke: the loop oscillates against its saturations
LIMIT_CYCLE_WINDOW = 200  # samples (0.2 s): two periods of anything above 10 Hz
LIMIT_CYCLE_SATURATED = 0.2  # fraction of the window with the hardware at a limit
LIMIT_CYCLE_REVERSALS = 4  # sign reversals of the DAC1 code: two full oscillations
TRACE_SUFFIXES = (".npz", ".csv", ".parquet")


def check_trace_path(path: str | Path) -> Path:
    """``path`` as a Path if it names a trace file kind ``Trace.save`` writes, else ``ConfigError``."""
    path = Path(path)
    if path.suffix.lower() not in TRACE_SUFFIXES:
        raise ConfigError(f"trace file {path} must end in {', '.join(TRACE_SUFFIXES[:-1])} or {TRACE_SUFFIXES[-1]}")
    return path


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

    def columns(self) -> dict[str, np.ndarray]:
        """Every signal by name; each name ends in its unit (``_s``, ``_m``, ``_N``, ``_V``, ``_A``; ``_code``: DAC counts)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def to_pandas(self):
        """A pandas DataFrame indexed by ``t_s``, one column per signal (needs pandas: ``pip install 'stage-twin[data]'``)."""
        try:
            import pandas as pd
        except ImportError:
            raise ConfigError("Trace.to_pandas needs pandas: pip install 'stage-twin[data]'") from None
        cols = self.columns()
        return pd.DataFrame(cols, index=pd.Index(cols.pop("t_s"), name="t_s"))

    def save(self, path: str | Path, settings: dict[str, Any] | None = None) -> None:
        """Write every signal to ``path``: ``.npz``, ``.csv`` (a ``# twin trace`` JSON line, then a header) or
        ``.parquet``; ``settings`` (JSON-ready, e.g. ``RunResult.to_json()``) go with it for ``twin plot``."""
        path = check_trace_path(path)
        header = json.dumps(settings or {})
        cols = self.columns()
        kind = path.suffix.lower()
        if kind == ".npz":
            np.savez_compressed(path, settings_json=np.array(header), **cols)
        elif kind == ".csv":
            fmt = ["%d" if name.endswith("_code") else "%.17g" for name in cols]  # %.17g: floats round-trip exactly
            np.savetxt(path, np.column_stack(list(cols.values())), delimiter=",", fmt=fmt, comments="",
                       header=f"# twin trace {header}\n" + ",".join(cols))
        else:
            import pyarrow as pa  # a dependency of rerun-sdk
            import pyarrow.parquet as pq
            pq.write_table(pa.table(cols).replace_schema_metadata({"twin_settings": header}), path)

    @classmethod
    def load(cls, path: str | Path) -> tuple["Trace", dict[str, Any]]:
        """Read a file written by ``save``: the trace and its settings ({} when none were saved)."""
        path = check_trace_path(path)
        if not path.is_file():
            raise ConfigError(f"trace file not found: {path}; write one with --save-trace FILE")
        kind = path.suffix.lower()
        names = [f.name for f in fields(cls)]
        try:
            if kind == ".npz":
                with np.load(path, allow_pickle=False) as z:
                    settings = json.loads(str(z["settings_json"])) if "settings_json" in z else {}
                    arrays = {n: z[n] for n in names}
            elif kind == ".csv":
                lines = read_text(path, "trace").splitlines()
                first = lines[0] if lines else ""
                settings = json.loads(first.partition("# twin trace ")[2] or "{}")
                table = np.genfromtxt(lines, delimiter=",", names=True, skip_header=1 if first.startswith("#") else 0)
                arrays = {n: table[n].astype(np.int32 if n.endswith("_code") else float) for n in names}
            else:
                import pyarrow.parquet as pq
                table = pq.read_table(path)
                settings = json.loads((table.schema.metadata or {}).get(b"twin_settings", b"{}"))
                arrays = {n: table.column(n).to_numpy() for n in names}
        except (KeyError, ValueError) as exc:
            raise ConfigError(f"{path} is not a twin trace ({type(exc).__name__}: {exc}); "
                              f"it needs the columns {', '.join(names)}") from None
        return cls(**arrays), settings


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


def limit_cycle_hz(dac1_code: np.ndarray, saturated: np.ndarray, sample_time_s: float) -> float | None:
    """The frequency (Hz) of an oscillation of the DAC1 codes against the hardware's limits (``saturated``, one
    flag per sample) in this window, or None if there is none."""
    reversals = np.count_nonzero(np.diff(np.sign(dac1_code)) != 0)
    if np.count_nonzero(saturated) >= LIMIT_CYCLE_SATURATED * saturated.size and reversals >= LIMIT_CYCLE_REVERSALS:
        return reversals / 2.0 / (dac1_code.size * sample_time_s)
    return None


def run_closed_loop(hardware: StageHardware, controller: Controller, reference_m: np.ndarray, *,
                    observers: tuple[Observer, ...] = (), observe_every: int = 1000,
                    lost_tracking_m: float = LOST_TRACKING_M,
                    progress: Callable[[float], None] | None = None,
                    safety: SafetyMonitor | None = None) -> Trace:
    """Run ``len(reference_m)`` samples; ``reference_m[k]`` is r at t_k. Returns the full trace.

    ``lost_tracking_m`` is the error beyond which the run counts as diverged; ``inf`` (open loop) also turns
    off the limit-cycle check, since an open-loop current has no loop to oscillate.
    Any ``controllers.Controller`` runs; a ``PlanningController`` is given the reference first, and without a
    ``last`` (``ControllerSignals``) the trace's force columns are NaN.
    ``safety`` (a ``SafetyMonitor``) sees the count, the alarm line, r_k and the controller's codes; once it
    trips, zero current is written and the run goes on open loop (the tracking and limit-cycle checks end
    with the loop; the end stops stay), so that the head's coast-down is in the trace; the trip is an event.
    """
    n = len(reference_m)
    tr = Trace.empty(n)
    ph = hardware.physics
    res = hardware.encoder.params.resolution_m
    if isinstance(controller, PlanningController):
        controller.plan(np.asarray(reference_m, dtype=float))
    nan_signals = (math.nan,) * 5
    ts = hardware.sample_time_s
    tr.t_s[:] = np.arange(n) * ts
    tr.reference_m[:] = reference_m
    ref = tr.reference_m.tolist()  # Python floats: cheap per-sample indexing
    ref_next = ref[1:] + ref[-1:]
    last_flush = 0
    closed = math.isfinite(lost_tracking_m)
    saturated = np.zeros(n, dtype=bool)
    end_stop = hardware.params.mechanics.end_stop_m
    for k in range(n):
        count = hardware.read_encoder()
        x = ph.head_position_m
        r = ref[k]
        y = count * res
        tripped = safety is not None and safety.trip is not None
        lost = abs(y - r) > lost_tracking_m and not tripped
        cycle_hz = None
        if k % 100 == 0:
            if closed and not tripped and k >= LIMIT_CYCLE_WINDOW:
                window = slice(k - LIMIT_CYCLE_WINDOW, k)
                cycle_hz = limit_cycle_hz(tr.dac1_code[window], saturated[window], ts)
        if not (abs(x) <= end_stop) or lost or cycle_hz is not None or ((k % 100 == 0 or k == n - 1)
                                                                         and ph.warnings()):
            if ph.warnings():
                what = f"MuJoCo warning {ph.warnings()}"
            elif lost:
                what = f"tracking error {(y - r) * 1e3:.3g} mm exceeds {lost_tracking_m * 1e3:g} mm"
            elif cycle_hz is not None:
                what = (f"a limit cycle at {cycle_hz:.0f} Hz: the loop oscillates against the hardware's limits "
                        "(DAC1, drive or encoder speed)")
            else:
                what = f"head position {x:.6g} m" + (f" beyond the end stops at +-{end_stop * 1e3:g} mm" if math.isfinite(x) else "")
            tr.error_m[:k] = tr.measured_m[:k] - tr.reference_m[:k]
            partial = tr.truncated(k)
            for obs in observers:
                obs.on_samples(partial, last_flush, k, hardware.events.events)
            if closed:
                raise RunDiverged(f"the closed loop diverged at t = {k * ts:.4f} s: {what}; lower the gains "
                                  "or check the parameters", partial)
            why = ("with no feedback the current alone drives the head, which overshoots its static position: "
                   "lower the current" if math.isfinite(x) and not ph.warnings() else "check the parameters")
            raise RunDiverged(f"the open-loop run stopped at t = {k * ts:.4f} s: {what}; {why}", partial)
        code1, code2 = controller.step(count, r, ref_next[k])
        if safety is not None:
            code1, code2 = safety.check(count, hardware.encoder_alarm, r, (code1, code2))
            if not tripped and safety.trip is not None:
                hardware.events.events.append(Event("safety_trip", safety.trip.t_s, 1, safety.trip.reason))
        s = getattr(controller, "last", None) or nan_signals
        tr.measured_m[k] = y
        tr.true_position_m[k] = x
        tr.intermediate_position_m[k] = ph.intermediate_position_m
        tr.force_command_N[k] = s[2]  # ControllerSignals: force_command_N, force_measured_N, force_ecoil_N
        tr.force_measured_N[k] = s[3]
        tr.force_ecoil_N[k] = s[4]
        tr.dac1_code[k] = code1
        tr.dac2_code[k] = code2
        tr.current_A[k] = hardware.coil_current_A
        tr.lorentz_force_N[k] = ph.lorentz_force_N
        hardware.write_dacs(code1, code2)
        hardware.advance()
        saturated[k] = hardware.saturated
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
