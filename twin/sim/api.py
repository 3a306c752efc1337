"""The Python API: ``Twin(...).run(scenario)`` or ``Twin(...).run(trajectory, duration=..., ...)`` -> ``RunResult``.

A ``Twin`` holds one parameter set (``TwinParams.default()`` plus overrides by keyword or TOML file),
the plant's force-constant table and the compiled MuJoCo model. ``run`` takes a ``Scenario`` (or builds
one from its keywords), builds fresh hardware (one seeded generator) and a fresh controller, runs the
sampled loop with MuJoCo's callbacks installed (``lorentz_gain_installed()``, ``coil_current_installed()``,
``wire_hysteresis_installed()``) and returns the trace with RMSE/MAXE over the window after the start-up
transient. A scenario's parameter overrides run on a variant of the twin, compiled once and kept (``Twin.variant``).

    >>> from twin import Twin, Sine
    >>> result = Twin().run(Sine(amplitude=0.5e-3, frequency=1.0), duration=3.0, ecoil=True)
    >>> result.rmse, result.maxe            # metres
"""
from __future__ import annotations

import functools
import math
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import mujoco
import numpy as np

from controllers import (CurrentToVoltage, DacScale, ForceConstantTable, MassSpringDamper, PIDGains,
                         StageController, StageControllerConfig)
from controllers.errors import ConfigError, check_range
from controllers.ilc import IlcSettings, IterativeLearningController
from controllers.stage_controller import MicroCoilOutput
from controllers.open_loop import OpenLoopCurrent
from controllers.protocol import Controller, LearningController, LearningStop
from controllers.safety import SafetyLimits, SafetyMonitor, SafetyTrip
from controllers.timebase import common_timebase
from controllers.zpetc import ZpetcController
from twin.plant.actuator import force_constant, lorentz_gain_installed
from twin.plant.coil_current import coil_current_installed
from twin.plant.wire import wire_hysteresis_installed
from twin.hardware.stage_hardware import Event, StageHardware
from twin.sim.loop import LOST_TRACKING_M, Metrics, Observer, Trace, metrics, run_closed_loop
from twin.plant.model import build_model, build_stepping_model
from twin.plant.timers import profiler_timers_stopped
from twin.params import TwinParams
from twin.sim.scenario import Scenario, check_duration
from twin.sim.trajectories import Trajectory

DEFAULT_TRANSIENT_S = 1.0  # s excluded from the metrics: the integrator's start-up (the 1 Hz sines' first period)
CONTROLLERS: dict[str, Callable[[StageControllerConfig, ForceConstantTable], Controller]] = {
    "pid": StageController, "zpetc": ZpetcController, "ilc": IterativeLearningController}
MIN_METRIC_SAMPLES = 10  # RMSE/MAXE of one sample are 0 (the loop starts on the reference): 10 ms at 1 kHz
DEFAULT_TRIALS = 10  # a learning controller's trials unless told: the "after <= 10 trials"
MAX_TRIALS = 1000
MAX_VARIANTS = 4  # compiled variants a twin keeps (about 1 MB each; a study draws new ones per run)
ControllerChoice = str | Callable[[StageControllerConfig, ForceConstantTable], Controller] | Controller | None


@dataclass
class RunResult:
    """One run: the trace, the metrics window, the events and what was run."""

    trace: Trace
    metrics: Metrics
    events: list[Event]
    trajectory: dict
    ecoil: bool
    seed: int
    controller: StageControllerConfig
    scenario: Scenario
    controller_name: str = "pid"
    iterations: list[dict] | None = None  # a learning controller's trials: rmse_m, maxe_m of each
    learning_note: str | None = None  # why learning stopped early, if it did
    learning_stop: LearningStop | None = None  # the same, as a value (the note is for people)
    safety_trip: SafetyTrip | None = None  # when and why the safety layer stopped the drive

    @property
    def rmse(self) -> float:
        return self.metrics.rmse_m

    @property
    def maxe(self) -> float:
        return self.metrics.maxe_m

    @property
    def learning_diverged(self) -> bool:
        """Learning stopped because the error grew: this is the best trial, not the last."""
        return self.learning_stop is LearningStop.DIVERGED

    def to_json(self) -> dict[str, Any]:
        c = self.controller
        return {
            "trajectory": self.trajectory, "controller": self.controller_name, "ecoil": self.ecoil, "seed": self.seed,
            "kp": c.pid.kp, "ki": c.pid.ki, "kd": c.pid.kd, "gain_A": c.gain_A,
            "force_to_current": c.force_to_current,
            "rmse_m": self.rmse, "maxe_m": self.maxe,
            "window_start_s": self.metrics.window_start_s, "window_end_s": self.metrics.window_end_s,
            "final_position_m": float(self.trace.true_position_m[-1]) if len(self.trace) else None,
            "samples": len(self.trace),
            "events": [e.to_json() for e in self.events],
            "faults": [f.to_json() for f in self.scenario.faults],
            "safety_trip": None if self.safety_trip is None else self.safety_trip.to_json(),
            **({"iterations": self.iterations, "learning_note": self.learning_note} if self.iterations else {}),
        }

    def plot(self, path: str | Path | None = None, *, status: str | None = None, on_screen: bool = False):
        """The standard panels of this run (position, error, current, DAC codes) as a matplotlib Figure;
        ``path`` (.png or .svg) also writes it, ``on_screen=True`` draws it through pyplot (for ``plt.show()``)."""
        from twin.viz.plots import plot_run, save_figure
        fig = plot_run(self.trace, self.to_json(), status=status, on_screen=on_screen)
        if path is not None:
            save_figure(fig, path)
        return fig

    def trace_settings(self, twin_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        """What a saved trace records of its run: ``to_json()``, the parameter overrides (the twin's, then the
        scenario's), and the version and commit that ran it."""
        from twin.version import provenance
        return {**self.to_json(), "overrides": {**(twin_overrides or {}), **dict(self.scenario.overrides)},
                "provenance": provenance()}

    def save_trace(self, path: str | Path, *, twin_overrides: dict[str, Any] | None = None) -> None:
        """The trace with ``trace_settings``, as ``.npz``, ``.csv`` or ``.parquet`` (``twin plot`` reads it)."""
        self.trace.save(path, self.trace_settings(twin_overrides))


class Twin:
    """The digital twin of the stage: parameters, plant model, and runs of the closed loop."""

    def __init__(self, params: TwinParams | None = None, *, toml: str | Path | None = None,
                 compiled: bool = True, **overrides: Any) -> None:
        """``compiled=False`` runs the Python references of the C code, the Lorentz gain, the coil current and
        the wires' hysteresis of each physics step and the electronics of each sample (the same results, bit for
        bit, up to the last sample of a run that diverges inside MuJoCo; slower)."""
        self.compiled = compiled
        base = params if params is not None else (TwinParams.from_toml(toml) if toml else TwinParams.default())
        self.params = base.with_overrides(**overrides) if overrides else base
        stroke = self.params.mechanics.stroke_m
        self.plant_table = ForceConstantTable.from_csv(self.params.resolve(self.params.coil.force_table)
                                                       ).check_covers(stroke)
        ct = self.params.control.force_table
        self.controller_table = (ForceConstantTable.from_csv(self.params.resolve(ct)).check_covers(stroke) if ct
                                 else self.plant_table)
        if self.params.control.force_constant_scale != 1.0:  # a temperature compensation's Kf estimate
            self.controller_table = self.controller_table.scaled(self.params.control.force_constant_scale)
        self.stepping_model: mujoco.MjModel = build_stepping_model(self.params, self.plant_table)
        self._variants: OrderedDict[tuple[tuple[str, Any], ...], Twin] = OrderedDict()

    @functools.cached_property
    def model(self) -> mujoco.MjModel:
        """The physical model, with the meshes, as any MuJoCo tool shows it (the view, ``twin model``); built at
        first use: runs step ``stepping_model``, and a Monte Carlo study's drawn stages need no other."""
        return build_model(self.params, self.plant_table)

    def with_overrides(self, **overrides: Any) -> "Twin":
        return Twin(self.params.with_overrides(**overrides), compiled=self.compiled)

    def variant(self, overrides: tuple[tuple[str, Any], ...]) -> "Twin":
        """This twin with ``overrides`` (dotted keys) applied; compiled once per distinct overrides and kept
        (the ``MAX_VARIANTS`` most recently used: a Monte Carlo study draws new overrides for every run)."""
        if not overrides:
            return self
        if overrides in self._variants:
            self._variants.move_to_end(overrides)
        else:
            self._variants[overrides] = Twin(self.params.with_overrides(dict(overrides)),
                                             compiled=self.compiled)
            if len(self._variants) > MAX_VARIANTS:
                self._variants.popitem(last=False)
        return self._variants[overrides]

    def controller_config(self, *, ecoil: bool = True) -> StageControllerConfig:
        """The controller's configuration from the parameter set's ``control`` (a run's Kp, A, ... are its
        ``control.*`` overrides, applied by ``variant``); ``ecoil`` switches the electronic coil."""
        c, p = self.params.control, self.params
        pick = lambda v, default: default if v is None else v  # noqa: E731
        return StageControllerConfig(
            sample_time_s=c.sample_time_s,
            pid=PIDGains(c.kp, c.ki, c.kd, c.derivative_filter_per_s, c.pid_form),
            ecoil_pi=PIDGains(c.ecoil_kp, c.ecoil_ki, 0.0, c.derivative_filter_per_s, c.pid_form),
            ecoil=ecoil, gain_A=c.gain_A,
            model=MassSpringDamper(c.model_mass_kg, c.model_damping_N_s_per_m, c.model_stiffness_N_per_m),
            feedforward_scheme=c.feedforward_scheme,
            force_to_current=c.force_to_current,
            ecoil_force_sign=c.ecoil_force_sign,
            dac1_rounding_to_dac2=c.dac1_rounding_to_dac2,
            average_N_per_A=c.average_N_per_A * c.force_constant_scale,
            drive=CurrentToVoltage(pick(c.transconductance_A_per_V, p.drive.transconductance_A_per_V),
                                   pick(c.drive_offset_A, p.drive.offset_A)),
            dac=DacScale(p.dac.bits, p.dac.half_range_V),
            encoder_resolution_m=p.encoder.resolution_m,
            dac2=None if p.dac.dac2_bits is None else DacScale(p.dac.dac2_bits, p.dac.half_range_V),
            micro_coil=MicroCoilOutput(p.micro_coil.force_constant_N_per_A, p.micro_coil.transconductance_A_per_V)
            if p.micro_coil.enabled else None,
        )

    def hardware(self, *, seed: int = 0, faults: tuple = ()) -> StageHardware:
        """Fresh simulated hardware with its scheduled ``faults``. The summing amplifier is built for the
        controller's A: R2 = A RF (docs/design.md, D5) unless summing.r2_ohm fixes the resistor. Its electronics
        run in C unless the twin is ``compiled=False``."""
        r2 = self.params.summing.built_r2_ohm(self.params.control.gain_A)
        return StageHardware(self.params, self.stepping_model, summer_r2_ohm=r2, seed=seed, faults=faults,
                             compiled=self.compiled)

    @contextmanager
    def _callbacks(self) -> Iterator[None]:
        """MuJoCo's callbacks for a run: the Lorentz gain, the coil current and the wires' hysteresis of each
        physics step, and the profiler's clock stopped (``twin.plant.timers``: no result reads it)."""
        with lorentz_gain_installed(compiled=self.compiled), coil_current_installed(compiled=self.compiled), \
                wire_hysteresis_installed(compiled=self.compiled), profiler_timers_stopped():
            yield

    def safety_monitor(self, config: StageControllerConfig) -> SafetyMonitor:
        """The safety layer for a controller configured as ``config``, with the limits of ``params.safety``."""
        s, dac = self.params.safety, config.dac
        return SafetyMonitor(SafetyLimits(
            sample_time_s=config.sample_time_s, encoder_resolution_m=config.encoder_resolution_m,
            tracking_error_m=s.tracking_error_m, tracking_error_lag_s=s.tracking_error_lag_s,
            speed_hold_s=s.speed_hold_s, dac_end_s=s.dac_end_s, frozen_count_s=s.frozen_count_s,
            frozen_reference_m=s.frozen_reference_m, dac_code_min=dac.code_min, dac_code_max=dac.code_max,
            zero_codes=(dac.code(-config.drive.voltage(0.0)), 0)))  # the summer inverts; DAC2 has no offset

    def run(self, scenario: Scenario | Trajectory, *, duration: float | None = None,
            observers: tuple[Observer, ...] = (), progress: Callable[[float], None] | None = None,
            **choices: Any) -> RunResult:
        """Run the closed loop for a ``Scenario``, or for a trajectory with ``duration`` (s) and the scenario's
        keyword choices (``ecoil``, ``seed``, ``kp``, ``ki``, ``kd``, ``gain_A``, ``force_to_current``,
        ``transient_s``), and measure the tracking error.

        ``transient_s`` (default 1 s, or 0 for runs shorter than 2 s, counted from the end of the trajectory's
        ramp-in) is excluded from RMSE/MAXE.
        ``controller`` (a scenario choice): a name of ``CONTROLLERS`` (default ``"pid"``, the paper's), a
        factory taking the ``StageControllerConfig`` and the controller's force table (e.g. a class), or a ready
        ``controllers.Controller``. A ``LearningController`` (``"ilc"``) runs ``iterations`` trials of the
        same reference from rest (default 10, or fewer once learning stops) and returns the last trial, with
        every trial's metrics in ``iterations``; if learning diverged, the best trial.
        """
        if isinstance(scenario, Scenario):
            if duration is not None or choices:
                raise ConfigError("give either a Scenario or a trajectory with keywords, not both; "
                                  f"got a Scenario and {sorted(choices) + (['duration'] if duration else [])}")
        else:
            if duration is None:
                raise ConfigError("a run needs a duration (s), e.g. twin.run(Sine(...), duration=3.0)")
            scenario = Scenario(scenario, duration, **choices)
        return self.variant(scenario.overrides)._run(scenario, observers, progress)

    def reference(self, scenario: Scenario) -> np.ndarray:
        """The reference of ``scenario`` sampled at the controller's rate (m), after every check a run makes before
        it starts (duration, stroke, speed, Nyquist, the first sample's distance from rest), against the
        parameter set with the scenario's overrides: the CLI calls it before a viewer opens."""
        return self.variant(scenario.overrides)._reference(scenario)

    def _reference(self, sc: Scenario) -> np.ndarray:
        ts = self.params.control.sample_time_s
        check_duration(sc.duration, ts)
        trajectory = sc.trajectory
        trajectory.validate(sc.duration, stroke_m=self.params.mechanics.stroke_m,
                            max_speed_m_per_s=self.params.encoder.max_speed_m_per_s, sample_time_s=ts)
        n = int(math.floor(sc.duration / ts + 1e-9))
        reference = trajectory.position(np.arange(n) * ts)
        if abs(reference[0]) > LOST_TRACKING_M:  # the head rests at 0: such a run is lost at its first sample
            raise ConfigError(f"{trajectory.name}: the reference starts at {reference[0] * 1e3:.4g} mm, more than "
                              f"{LOST_TRACKING_M * 1e3:g} mm from the head's rest position 0; give it a smooth start "
                              "(--ramp-in 0.2s, or trajectory.with_ramp_in(0.2))")
        return reference

    def _run(self, sc: Scenario, observers: tuple[Observer, ...],
             progress: Callable[[float], None] | None) -> RunResult:
        reference = self._reference(sc)
        trajectory = sc.trajectory
        transient_s = sc.transient_s
        if transient_s is None:  # counted from the end of the ramp-in, if any
            ramp = trajectory.ramp_in_s
            transient_s = ramp + (DEFAULT_TRANSIENT_S if sc.duration - ramp >= 2 * DEFAULT_TRANSIENT_S else 0.0)
        check_range("transient_s", transient_s, 0.0, sc.duration, unit="s")
        _check_metrics_window(len(reference), transient_s, sc.duration, self.params.control.sample_time_s)
        config = self.controller_config(ecoil=sc.ecoil)
        ctrl, name = self._controller(sc.controller, config)
        learning = isinstance(ctrl, LearningController)
        trials = _trials(sc.iterations, learning, name, trajectory, sc.duration)

        def one_trial(trial: int) -> RunResult:
            hardware = self.hardware(seed=trial_seed(sc.seed, trial), faults=sc.faults)
            safety = self.safety_monitor(config) if sc.safety_on else None
            ctrl.reset()
            part = None if progress is None else (lambda f: progress((trial + f) / trials))
            with self._callbacks():
                trace = run_closed_loop(hardware, ctrl, reference, observers=observers if trial == trials - 1
                                        or not learning else (), progress=part, safety=safety)
            return RunResult(trace, metrics(trace, transient_s), list(hardware.events.events),
                             trajectory.describe(), sc.ecoil, sc.seed, config, sc, name,
                             safety_trip=None if safety is None else safety.trip)

        if not learning:
            return one_trial(0)
        history, best, result = [], None, None
        for trial in range(trials):
            result = one_trial(trial)
            history.append({"rmse_m": result.rmse, "maxe_m": result.maxe, "seed": trial_seed(sc.seed, trial)})
            more = ctrl.learn()
            if ctrl.best_trial == trial:
                best = result
            if not more:
                break
        stop = ctrl.stop_reason
        kept = best if (best is not None and stop is LearningStop.DIVERGED) else result
        kept.iterations, kept.learning_note, kept.learning_stop = history, ctrl.stop_message, stop
        return kept

    def _controller(self, choice: ControllerChoice, config: StageControllerConfig) -> tuple[Controller, str]:
        """The controller instance for a run and its name."""
        if choice is None or isinstance(choice, str):
            key = choice or "pid"
            if key not in CONTROLLERS:
                raise ConfigError(f"unknown controller {key!r}; choose one of {', '.join(CONTROLLERS)} "
                                  "or pass a factory or a controllers.Controller")
            return CONTROLLERS[key](config, self.controller_table), key
        if isinstance(choice, Controller) and not isinstance(choice, type):
            own = getattr(choice, "config", None)  # a ready controller carries the timebase it was built for
            common_timebase(controller=getattr(own, "sample_time_s", None), loop=config.sample_time_s)
            return choice, type(choice).__name__
        if callable(choice):
            made = choice(config, self.controller_table)
            if not isinstance(made, Controller):
                raise ConfigError(f"the controller factory {choice!r} returned {type(made).__name__}, which lacks "
                                  "step(encoder_count, reference_m, next_reference_m) and reset()")
            label = getattr(choice, "__name__", None) or getattr(getattr(choice, "func", None), "__name__", "custom")
            return made, {cls.__name__: key for key, cls in CONTROLLERS.items()}.get(label, label)
        raise ConfigError(f"controller must be a name ({', '.join(CONTROLLERS)}), a factory or a "
                          f"controllers.Controller, got {type(choice).__name__}")

    def run_open_loop(self, current_A: float | np.ndarray, *, duration: float, seed: int = 0,
                      progress: Callable[[float], None] | None = None,
                      observers: tuple[Observer, ...] = ()) -> tuple[Trace, list[Event]]:
        """Drive a constant current, or one current per sample (A, shape (n,)), through DAC1; no feedback."""
        ts = self.params.control.sample_time_s
        check_duration(duration, ts)
        n = int(math.floor(duration / ts + 1e-9))
        config = self.controller_config(ecoil=False)
        currents = np.broadcast_to(np.asarray(current_A, dtype=float), (n,)) if np.ndim(current_A) == 0 \
            else np.asarray(current_A, dtype=float)
        if currents.shape != (n,):
            raise ConfigError(f"the current has {currents.size} samples but the duration {duration:g} s holds {n}; "
                              "give one current per sample of the run (or a single value)")
        limit = self.params.drive.current_limit_A
        peak = float(np.max(np.abs(currents)))
        if not np.isfinite(peak) or peak > limit:
            raise ConfigError(f"current must be within +-{limit:g} A (the TA115's limit), got {peak:g} A")
        hardware = self.hardware(seed=seed)
        with self._callbacks():
            trace = run_closed_loop(hardware, OpenLoopCurrent(config, currents), np.zeros(len(currents)),
                                    observers=observers, progress=progress, lost_tracking_m=math.inf)
        return trace, list(hardware.events.events)

    def static_position_m(self, current_A: float) -> float:
        """x solving (k + k_wire) x = (1 + d4) Kf(x, i) i with the plant's force constant: where a constant current
        holds the head (without the wires' hysteresis, which shifts it by up to F_s / k)."""
        p = self.params
        gain = p.disturbances.force_gain
        return static_position_m(lambda x: gain * force_constant(self.stepping_model, x, current_A), current_A,
                                 p.mechanics.stiffness_N_per_m + p.mechanics.wire_stiffness_N_per_m)

    def describe(self) -> list[tuple[str, Any, str]]:
        return list(self.params.describe())



def controller_choice(name: str = "pid", *, preview: int | None = None, learning_gain: float | None = None,
                      q_cutoff_hz: float | None = None) -> ControllerChoice:
    """A named controller with its options (a picklable factory), as ``twin run --controller`` builds it."""
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
    if preview is not None and name != "zpetc":
        raise ConfigError(f"--preview applies to the zpetc controller, not {name}")
    if (learning_gain is not None or q_cutoff_hz is not None) and name != "ilc":
        raise ConfigError(f"--learning-gain and --q-cutoff apply to the ilc controller, not {name}")
    if name == "zpetc" and preview is not None:
        return functools.partial(ZpetcController, preview_samples=preview)
    if name == "ilc" and (learning_gain is not None or q_cutoff_hz is not None):
        d = IlcSettings()
        settings = IlcSettings(learning_gain=d.learning_gain if learning_gain is None else learning_gain,
                               q_cutoff_hz=d.q_cutoff_hz if q_cutoff_hz is None else q_cutoff_hz)
        return functools.partial(IterativeLearningController, settings=settings)
    return name


def _check_metrics_window(samples: int, transient_s: float, duration_s: float, ts: float) -> None:
    """Refuse a run whose metrics window (t >= transient) holds fewer than ``MIN_METRIC_SAMPLES`` samples."""
    window = samples - int(math.ceil(transient_s / ts - 1e-9))
    if window < MIN_METRIC_SAMPLES:
        raise ConfigError(f"the metrics window holds {max(window, 0)} sample(s) ({duration_s:g} s run, "
                          f"{transient_s:g} s transient, {ts * 1e3:g} ms per sample); RMSE and MAXE need at "
                          f"least {MIN_METRIC_SAMPLES} ({MIN_METRIC_SAMPLES * ts * 1e3:g} ms): run longer, "
                          f"e.g. --duration {(MIN_METRIC_SAMPLES * ts + transient_s) * 1e3:g}ms, or shorten "
                          "the transient")


def trial_seed(seed: int, trial: int) -> int:
    """The noise seed of a learning controller's trial: the run's for the first, a fresh one for each next, so
    that learning cannot cancel one noise realisation (``numpy.random.SeedSequence`` of the pair)."""
    return seed if trial == 0 else int(np.random.SeedSequence([seed, trial]).generate_state(1)[0])


def _trials(iterations: int | None, learning: bool, name: str, trajectory: Trajectory, duration: float) -> int:
    """Number of trials of a run, checked: one without learning; a sine must hold whole periods to repeat."""
    if iterations is not None:
        if not isinstance(iterations, (int, np.integer)) or not 1 <= iterations <= MAX_TRIALS:
            raise ConfigError(f"iterations must be an integer in [1, {MAX_TRIALS}], got {iterations!r}")
        if iterations > 1 and not learning:
            raise ConfigError(f"iterations > 1 needs a learning controller (ilc); the {name} controller "
                              "runs one trial")
    if not learning:
        return 1
    frequency = getattr(trajectory, "frequency", None)
    if frequency is not None:
        periods = duration * frequency
        if abs(periods - round(periods)) > 1e-6 or round(periods) < 1:
            raise ConfigError(f"ILC learns a reference that repeats over the trial: {duration:g} s of a "
                              f"{frequency:g} Hz sine is {periods:.4g} periods; give a duration of whole periods "
                              f"(e.g. {max(1, round(periods)) / frequency:g} s)")
    return int(iterations) if iterations is not None else DEFAULT_TRIALS


def static_position_m(kf: Callable[[float], float], current_A: float, stiffness_N_per_m: float) -> float:
    """Fixed point of x = Kf(x) i / k for the force constant ``kf`` (N/A) at the current (a contraction:
    dKf/dx * i / k << 1 over the stroke)."""
    x = 0.0
    for _ in range(50):
        x_new = kf(x) * current_A / stiffness_N_per_m
        if abs(x_new - x) < 1e-15:
            break
        x = x_new
    return x_new
