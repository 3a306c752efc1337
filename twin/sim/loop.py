"""The sampled closed loop at 1 kHz: read encoder -> controller -> write DACs -> advance physics.

At sample k (t_k = k Ts) the controller reads the encoder count of the head's position at t_k and writes
two DAC codes that take effect at t_k and hold until t_{k+1} (``StageHardware``). The feedforward therefore
uses r_k (and r_{k+1} with the ``central`` scheme). Each sample is read -> control -> write -> advance ->
record. The loop records a ``Trace`` and stops with ``RunDiverged`` (when, and what) once the run leaves the
physical envelope (``Envelope``), each rule a function that argues its limit: the head beyond the end stops
or NaN (``beyond_end_stops``), a tracking error above 1 mm (``lost_tracking``), a limit cycle against the
hardware's saturations (``limit_cycle``), or a MuJoCo warning (``StagePhysics.invalid_state``).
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
from controllers.stage_controller import ControllerSignals
from twin.hardware.stage_hardware import Event, StageHardware

LOST_TRACKING_M = 1e-3  # an error of a fifth of the stroke: the loop oscillates against its saturations
LIMIT_CYCLE_WINDOW = 200  # samples (0.2 s): two periods of anything above 10 Hz
LIMIT_CYCLE_SATURATED = 0.2  # fraction of the window with the hardware at a limit
LIMIT_CYCLE_REVERSALS = 4  # sign reversals of the DAC1 code: two full oscillations
SLOW_CHECK_EVERY = 100  # samples (0.1 s) between the checks too costly for every sample: warnings, limit cycles
UNKNOWN_SIGNALS = ControllerSignals(*[math.nan] * len(ControllerSignals._fields))  # a controller without ``last``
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
    dac1_code: np.ndarray  # what the DACs output over the sample (a stuck DAC holds its code)
    dac2_code: np.ndarray
    dac1_commanded_code: np.ndarray  # what the controller (behind the safety layer, if any) wrote
    dac2_commanded_code: np.ndarray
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
        try:
            self._write(path, json.dumps(settings or {}))
        except OSError as exc:
            raise ConfigError(f"cannot write the trace to {path}: {exc.strerror or exc}; give a writable file "
                              "(--save-trace FILE)") from None

    def _write(self, path: Path, header: str) -> None:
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
                    arrays = {n: z[n] for n in _stored(names, z.files)}
            elif kind == ".csv":
                lines = read_text(path, "trace").splitlines()
                first = lines[0] if lines else ""
                settings = json.loads(first.partition("# twin trace ")[2] or "{}")
                table = np.genfromtxt(lines, delimiter=",", names=True, skip_header=1 if first.startswith("#") else 0)
                arrays = {n: table[n].astype(np.int32 if n.endswith("_code") else float)
                          for n in _stored(names, table.dtype.names or ())}
            else:
                import pyarrow.parquet as pq
                table = pq.read_table(path)
                settings = json.loads((table.schema.metadata or {}).get(b"twin_settings", b"{}"))
                arrays = {n: table.column(n).to_numpy() for n in _stored(names, table.column_names)}
            for name, older in COMMANDED_BEFORE.items():
                arrays.setdefault(name, arrays[older])
        except (KeyError, ValueError) as exc:
            raise ConfigError(f"{path} is not a twin trace ({type(exc).__name__}: {exc}); "
                              f"it needs the columns {', '.join(names)}") from None
        return cls(**arrays), settings


# a trace saved before the DACs' output and the controller's codes had columns apart logged the commanded codes
# as dac1_code / dac2_code: there, the two are the same (and differ only under a stuck-DAC fault)
COMMANDED_BEFORE = {"dac1_commanded_code": "dac1_code", "dac2_commanded_code": "dac2_code"}


def _stored(names: list[str], columns) -> list[str]:
    """The trace's columns to read from a file with ``columns``: all of them but the commanded codes of an older file."""
    have = set(columns)
    return [n for n in names if n in have or n not in COMMANDED_BEFORE]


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


def beyond_end_stops(head_position_m: float, end_stop_m: float) -> str | None:
    """Why the head's position (m) is out of the stage's reach, or None: past the end stops (0.1 mm beyond the
    rated stroke; flexures driven that far are no longer the stage's) or NaN (the physics itself failed)."""
    if abs(head_position_m) <= end_stop_m:
        return None
    return f"head position {head_position_m:.6g} m" + (
        f" beyond the end stops at +-{end_stop_m * 1e3:g} mm" if math.isfinite(head_position_m) else "")


def lost_tracking(error_m: float, lost_tracking_m: float) -> str | None:
    """Why the tracking error e = y - r (m) means the loop has lost the reference, or None: beyond
    ``lost_tracking_m`` (1 mm, a fifth of the stroke) a stable loop has no way to be; an unstable one is
    oscillating against its saturations."""
    if not abs(error_m) > lost_tracking_m:
        return None
    return f"tracking error {error_m * 1e3:.3g} mm exceeds {lost_tracking_m * 1e3:g} mm"


def limit_cycle(dac1_code: np.ndarray, saturated: np.ndarray, sample_time_s: float) -> str | None:
    """Why this window of DAC1 codes and saturation flags (one per sample) is an oscillation, or None.

    An unstable loop held by a saturation (DAC1's end codes, the drive's current or voltage compliance, the
    encoder's speed) keeps the error bounded (0.6 mm rms at Kp = 400, coil only) but is no tracking. A reference
    inside the stroke and below the encoder's speed needs at most |k x| + |m a| ~ 9 N, 0.7 A of the drive's 4 A,
    so a loop that is at a limit in at least ``LIMIT_CYCLE_SATURATED`` of the window while DAC1's output reverses
    sign at least ``LIMIT_CYCLE_REVERSALS`` times is oscillating; its frequency (reversals / 2 per window) is named.
    """
    reversals = np.count_nonzero(np.diff(np.sign(dac1_code)) != 0)
    if np.count_nonzero(saturated) >= LIMIT_CYCLE_SATURATED * saturated.size and reversals >= LIMIT_CYCLE_REVERSALS:
        hz = reversals / 2.0 / (dac1_code.size * sample_time_s)
        return (f"a limit cycle at {hz:.0f} Hz: the loop oscillates against the hardware's limits "
                "(DAC1, drive or encoder speed)")
    return None


class Envelope:
    """The physical envelope of one run: the divergence rules above, checked at each sample before the controller
    acts. ``looping`` is False in open loop and once the safety layer has opened the loop: the tracking and
    limit-cycle rules end with the loop, the end stops and MuJoCo's warnings stay."""

    __slots__ = ("physics", "end_stop_m", "lost_tracking_m", "closed", "looping", "dac1_code", "saturated",
                 "sample_time_s", "last_sample", "invalid_state")

    def __init__(self, hardware: StageHardware, lost_tracking_m: float, dac1_code: np.ndarray,
                 saturated: np.ndarray) -> None:
        self.physics = hardware.physics
        self.end_stop_m = hardware.params.mechanics.end_stop_m
        self.lost_tracking_m = lost_tracking_m
        self.closed = self.looping = math.isfinite(lost_tracking_m)
        self.dac1_code, self.saturated = dac1_code, saturated  # the run's, filled as it goes
        self.sample_time_s = hardware.sample_time_s
        self.last_sample = len(saturated) - 1
        self.invalid_state: str | None = None  # MuJoCo's warnings when last checked

    def breach(self, k: int, head_position_m: float, error_m: float) -> str | None:
        """What left the envelope at sample k, or None. The limit cycle and MuJoCo's warnings are checked every
        ``SLOW_CHECK_EVERY`` samples, the warnings also at the last sample and at any other breach, which they
        then name: a state MuJoCo refused explains whatever else went wrong."""
        stop = beyond_end_stops(head_position_m, self.end_stop_m)
        lost = lost_tracking(error_m, self.lost_tracking_m) if self.looping else None
        periodic = k % SLOW_CHECK_EVERY == 0
        cycle = None
        if periodic and self.looping and k >= LIMIT_CYCLE_WINDOW:
            window = slice(k - LIMIT_CYCLE_WINDOW, k)
            cycle = limit_cycle(self.dac1_code[window], self.saturated[window], self.sample_time_s)
        if stop or lost or cycle or periodic or k == self.last_sample:
            self.invalid_state = self.physics.invalid_state()
            return self.invalid_state or lost or cycle or stop
        return None

    def diverged(self, k: int, what: str, head_position_m: float, trace: Trace) -> RunDiverged:
        """The error for a breach ``what`` at sample k, with the samples before it."""
        when = f"t = {k * self.sample_time_s:.4f} s"
        if self.closed:
            return RunDiverged(f"the closed loop diverged at {when}: {what}; lower the gains or check the parameters",
                               trace)
        why = ("with no feedback the current alone drives the head, which overshoots its static position: lower the "
               "current" if math.isfinite(head_position_m) and self.invalid_state is None
               else "check the parameters")
        return RunDiverged(f"the open-loop run stopped at {when}: {what}; {why}", trace)


def _show(observers: tuple[Observer, ...], trace: Trace, start: int, stop: int, events: list[Event]) -> None:
    """Fill in e = y - r over samples [start, stop) and hand them to the observers."""
    trace.error_m[start:stop] = trace.measured_m[start:stop] - trace.reference_m[start:stop]
    for obs in observers:
        obs.on_samples(trace, start, stop, events)


def _through_safety(safety: SafetyMonitor, hardware: StageHardware, envelope: Envelope, count: int,
                    reference_m: float, codes: tuple[int, int]) -> tuple[int, int]:
    """The codes the safety layer lets through (zero current once it has tripped); its trip is an event and
    opens the loop."""
    was_tripped = safety.trip is not None
    codes = safety.check(count, hardware.encoder_alarm, reference_m, codes)
    if not was_tripped and safety.trip is not None:
        hardware.events.events.append(Event("safety_trip", safety.trip.t_s, 1, safety.trip.reason))
        envelope.looping = False
    return codes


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
    ts = hardware.sample_time_s
    tr.t_s[:] = np.arange(n) * ts
    tr.reference_m[:] = reference_m
    ref = tr.reference_m.tolist()  # Python floats: cheap per-sample indexing
    ref_next = ref[1:] + ref[-1:]
    if isinstance(controller, PlanningController):
        controller.plan(np.asarray(reference_m, dtype=float))
    ph = hardware.physics
    res = hardware.encoder.params.resolution_m
    saturated = np.zeros(n, dtype=bool)
    envelope = Envelope(hardware, lost_tracking_m, tr.dac1_code, saturated)
    events = hardware.events.events
    # each sample's values go into the trace through memoryviews of its columns, a third of the cost of
    # ndarray.__setitem__ for a Python scalar; the arrays see them at once
    (measured, true_position, intermediate, force_command, force_measured, force_ecoil, dac1_commanded,
     dac2_commanded, current, lorentz, saturated_k, dac1, dac2, drive_voltage, current_command) = map(memoryview, (
        tr.measured_m, tr.true_position_m, tr.intermediate_position_m, tr.force_command_N, tr.force_measured_N,
        tr.force_ecoil_N, tr.dac1_commanded_code, tr.dac2_commanded_code, tr.current_A, tr.lorentz_force_N,
        saturated, tr.dac1_code, tr.dac2_code, tr.drive_voltage_V, tr.current_command_A))
    shown = 0
    for k in range(n):
        count = hardware.read_encoder()  # read
        x = ph.head_position_m
        r = ref[k]
        y = count * res
        what = envelope.breach(k, x, y - r)
        if what is not None:
            partial = tr.truncated(k)
            _show(observers, partial, shown, k, events)
            raise envelope.diverged(k, what, x, partial)
        code1, code2 = controller.step(count, r, ref_next[k])  # control
        if safety is not None:
            code1, code2 = _through_safety(safety, hardware, envelope, count, r, (code1, code2))
        signals = getattr(controller, "last", None) or UNKNOWN_SIGNALS
        measured[k] = y  # record t_k: what the controller saw and sent, the plant as it was
        true_position[k] = x
        intermediate[k] = ph.intermediate_position_m
        force_command[k] = signals.force_command_N
        force_measured[k] = signals.force_measured_N
        force_ecoil[k] = signals.force_ecoil_N
        try:
            dac1_commanded[k], dac2_commanded[k] = code1, code2
        except TypeError:  # a memoryview takes whole numbers only: a controller of its own returned others
            raise ConfigError(f"the controller's step returned DAC codes {code1!r}, {code2!r} at sample {k}; "
                              "a controller returns two integers (Controller protocol, controllers/protocol.py)"
                              ) from None
        current[k] = hardware.coil_current_A
        lorentz[k] = ph.lorentz_force_N
        hardware.write_dacs(code1, code2)  # write
        hardware.advance()  # advance to t_{k+1}
        saturated_k[k] = hardware.saturated  # record what the electronics made of the codes over the sample
        dac1[k], dac2[k] = hardware.codes
        drive_voltage[k] = hardware.drive_voltage_V
        current_command[k] = hardware.commanded_current_A
        if (k + 1) % observe_every == 0 or k + 1 == n:
            _show(observers, tr, shown, k + 1, events)
            shown = k + 1
            if progress is not None:
                progress((k + 1) / n)
    return tr
