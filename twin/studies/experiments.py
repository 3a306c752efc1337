"""The paper's experiments on the twin (Sec. 2-4): Python functions and ``twin experiment NAME`` commands.

Each experiment returns an ``ExperimentResult``: ``data`` (JSON-ready, keys carry units) and the traces a
figure needs and draws, with their settings. ``quick=True`` shortens every run (for tests and ``make demo``);
the physics is the same. ``seed`` seeds every run's noise; ``kp`` sets the PID Kp of every closed-loop run
where the experiment lets it vary (table1 and identify refuse it, saying why).
Closed-loop runs go through ``twin.sweep`` (a process pool by default). Definitions:

- table1: RMSE/MAXE of e = y - r after the first second (the integrator's start-up), paper gains
  (Kp 15 / 125 / 175 at 1 / 5 / 10 Hz), with and without the electronic coil; over sines whose amplitudes
  spread the turning points' force over one DAC1 code (``code_phase_offsets``), the RMSE pooled, the MAXE
  their median.
- step: the 5 mm step as a 0.0625 m/s ramp; ``error_band_m`` is the half-width that holds 99 % of the
  error samples from 0.5 s after the ramp to the end (the "main error band" of Fig. 11), the median over
  steps whose ends spread the holding force over one DAC1 code (``code_phase_offsets``).
- resolution: staircases of 5 steps up and 5 down; a step height is *resolved* when every stair's mean
  measured position rises or falls by the step height within +-50 % and the rms scatter of the position
  about its stair's mean (second half of each dwell) is below half a step: adjacent stairs are then
  distinguishable, as a reader of Fig. 12 judges. ``resolution_m`` is the smallest height tried that is
  resolved at at least half of the DAC1 code's phases (staircases from ``code_phase_offsets``).
- gain-sweep: RMSE of the 10 nm staircase for each A, with R2 = A RF (docs/design.md, D5), pooled over the
  DAC1 code's phases.
- random-path: a seeded band-limited path (2 mm peak, 2 Hz), RMSE/MAXE after its 0.5 s fade-in + 0.5 s.
- ablation: the 2.5 mm 1 Hz sine with the electronic coil, force-to-current block on and off (Fig. 6b).
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from controllers.errors import ConfigError
from twin.sim.api import RunResult, Twin
from twin.sim.loop import Trace
from twin.params import TwinParams
from twin.sim.scenario import Scenario
from twin.sim.sweep import SweepOutcome, sweep
from twin.sim.trajectories import RandomPath, Sine, Staircase, Step
from twin.studies.design import min_open_loop_step
from twin.studies.result import ExperimentResult

TABLE1_ROWS = [(0.5e-3, 1.0), (0.5e-3, 5.0), (0.5e-3, 10.0), (1.0e-3, 1.0), (2.5e-3, 1.0), (5.0e-3, 1.0)]
PAPER_TABLE1_COIL_ONLY_UM = {(0.5e-3, 1.0): (0.119, 0.394), (0.5e-3, 5.0): (0.280, 0.547),
                             (0.5e-3, 10.0): (1.280, 2.010), (1.0e-3, 1.0): (0.166, 0.555),
                             (2.5e-3, 1.0): (0.357, 0.889), (5.0e-3, 1.0): (0.732, 1.700)}
GAINS_A = [1.0, 2.2, 4.7, 10.0, 27.0, 47.0, 68.0, 100.0]
RESOLUTION_HEIGHTS_M = [10e-9, 20e-9, 30e-9, 40e-9, 50e-9, 70e-9, 100e-9, 150e-9, 200e-9]
PAPER = {"step_band_m": {False: 50e-9, True: 10e-9}, "resolution_m": {False: 50e-9, True: 10e-9},
         "ablation_rmse_m": {True: 0.104e-6, False: 3.775e-6}, "ablation_maxe_m": {True: 0.2937e-6, False: 10.37e-6}}


# runs per metric, spread over one DAC1 code (code_phase_offsets). 64 because a median over 16 still moved by up
# to 7.8 % (a MAXE) or a whole height (the coil resolution) between interleaved sets of 16 phases at one
# physics step; over 64, every metric the report shows is within 2 % of its value at a 1e-5 s step
# (docs/design.md, D12).
CODE_PHASES, CODE_PHASES_QUICK = 64, 4
PAPER_KP_BY_FREQUENCY_HZ = {1.0: 15.0, 5.0: 125.0, 10.0: 175.0}  # Sec. 4.2
# why table1 and loop-margins take no Kp (an override or --kp): one text for both refusals
_PAPER_KP = "it uses the paper's Kp per sine frequency (15 at 1 Hz, 125 at 5 Hz, 175 at 10 Hz; Sec. 4.2)"
_MARGINS_KP = "it measures the paper's Kp 15, 125 and 175 (Sec. 4.2)"


def paper_kp(frequency_hz: float) -> float:
    """Kp the paper used for a sine of this frequency (15 at 1 Hz, 125 at 5 Hz, 175 at 10 Hz, Sec. 4.2).

    Between the listed frequencies the next higher listed value applies; beyond 10 Hz, 175.
    """
    for f in sorted(PAPER_KP_BY_FREQUENCY_HZ):
        if frequency_hz <= f + 1e-9:
            return PAPER_KP_BY_FREQUENCY_HZ[f]
    return PAPER_KP_BY_FREQUENCY_HZ[max(PAPER_KP_BY_FREQUENCY_HZ)]


Options = dict[str, Any]


def _overrides(overrides: dict[str, Any] | None) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted((overrides or {}).items()))


def _fixed_kp(kp: float | None, experiment: str, why: str) -> None:
    if kp is not None:
        raise ConfigError(f"{experiment} does not take --kp: {why}")


def _run_all(configs: list[Scenario], options: Options) -> list[SweepOutcome]:
    outcomes = sweep(configs, executor=options.get("executor"), workers=options.get("workers"),
                     progress=options.get("progress"))
    failed = [o for o in outcomes if not o.ok]
    if failed:
        raise ConfigError("; ".join(f"{o.config.label or o.config.trajectory.name}: {o.error}" for o in failed))
    return outcomes


def table1(*, quick: bool = False, overrides: dict | None = None, seed: int = 0, kp: float | None = None,
           rows: list[tuple[float, float]] | None = None, ecoil: tuple[bool, ...] = (False, True),
           **options: Any) -> ExperimentResult:
    """Table 1: sines 0.5-5 mm at 1-10 Hz, RMSE/MAXE after 1 s, coil vs coil + e-coil (Sec. 4.2, Figs. 9-10).

    Each number is taken over sines whose amplitudes, reduced by whole encoder counts, spread the turning
    points' force over one DAC1 code (``code_phase_offsets``): the RMSE pooled over their windows, the MAXE their
    median; ``rmse_range_m`` and ``maxe_range_m`` give their min-max. ``rows`` ((amplitude m, frequency Hz),
    default all six) and ``ecoil`` pick a part of the table."""
    _fixed_kp(kp, "table1", f"{_PAPER_KP}; for another Kp run 'twin run sine --kp ...'")
    rows = TABLE1_ROWS if rows is None else list(rows)
    unknown = [row for row in rows if row not in PAPER_TABLE1_COIL_ONLY_UM]
    if unknown or not rows:
        raise ConfigError(f"table1 rows must be among Table 1's (amplitude m, frequency Hz) {TABLE1_ROWS}, got "
                          f"{unknown or 'none'}")
    duration = 2.0 if quick else 5.0
    ov = _overrides(overrides)
    offsets = code_phase_offsets(quick, overrides)

    def sine(row: tuple[float, float, bool], j: int, offset: float) -> Scenario:
        a, f, ec = row
        return Scenario(Sine(amplitude=a - offset, frequency=f), duration, ecoil=ec, seed=seed, kp=paper_kp(f),
                        transient_s=1.0, overrides=ov,
                        label=_phase_label(f"{a * 1e3:g} mm {f:g} Hz {'coil+ecoil' if ec else 'coil'}", j))

    table = []
    result = ExperimentResult("table1", {"rows": table, "duration_s": duration, "window_start_s": 1.0,
                                         "code_phases": len(offsets)})
    for (a, f, ec), runs in _over_phases([(a, f, ec) for a, f in rows for ec in ecoil], sine, offsets, options):
        rmse, rmse_range = _pooled_range([r.rmse for _, r in runs])
        maxe, maxe_range = _median_range([r.maxe for _, r in runs])
        paper = PAPER_TABLE1_COIL_ONLY_UM[(a, f)]
        table.append({"amplitude_m": a, "frequency_hz": f, "ecoil": ec, "kp": runs[0][0].kp,
                      "rmse_m": rmse, "maxe_m": maxe, "rmse_range_m": rmse_range, "maxe_range_m": maxe_range,
                      "paper_rmse_m": None if ec else paper[0] * 1e-6,
                      "paper_maxe_m": None if ec else paper[1] * 1e-6})
        result.keep(*_first(runs))
    return result


def _over_phases(items: list, scenario: Callable[[Any, int, float], Scenario], offsets: list[float],
                 options: Options) -> list[tuple[Any, list[tuple[Scenario, RunResult]]]]:
    """Run ``scenario(item, phase, offset)`` for every item at every code phase (one sweep); each item with its
    (scenario, result) pairs, phase 0 first."""
    configs = [scenario(item, j, offset) for item in items for j, offset in enumerate(offsets)]
    outcomes = _run_all(configs, options)
    n = len(offsets)
    return [(item, [(configs[i * n + j], outcomes[i * n + j].result) for j in range(n)])
            for i, item in enumerate(items)]


def _median_range(values: list[float]) -> tuple[float, list[float]]:
    """An extreme-value metric (MAXE, error band) over the code phases: their median, and their min-max."""
    return float(np.median(values)), [min(values), max(values)]


def _pooled_range(rmse_values: list[float]) -> tuple[float, list[float]]:
    """An RMSE over the code phases: the RMSE of all their windows' samples together (the windows are equally
    long), and their min-max. Unlike a median it uses every phase's value, so a wide spread (a 10 nm staircase's
    RMSE ranges over a factor 4 at A = 1) still gives a number that a finer physics step leaves alone."""
    return float(np.sqrt(np.mean(np.square(rmse_values)))), [min(rmse_values), max(rmse_values)]


def _first(runs: list[tuple[Scenario, RunResult]]) -> tuple[str, RunResult]:
    """The phase-0 run, which the figures show: (label, result)."""
    return runs[0][0].label, runs[0][1]


def error_band(trace: Trace, start_s: float, fraction: float = 0.99) -> float:
    """Half-width (m) holding ``fraction`` of |e| samples after ``start_s``."""
    e = trace.error_m[trace.t_s >= start_s]
    return float(np.quantile(np.abs(e), fraction))


def code_phase_offsets(quick: bool, overrides: dict | None = None) -> list[float]:
    """Position offsets (m, >= 0) that spread the holding force evenly over one DAC1 code.

    At standstill the coil-only loop dithers between the two DAC1 codes around the force it needs, and the
    dither's pattern, so the error band and the stairs' scatter, depends on where that force falls between
    two codes: a nuisance the paper's single run sampled once. A sine's MAXE, set where the quantization's
    pattern peaks, is as much a single draw (one run's 0.5 mm 1 Hz MAXE lies anywhere in -13 % ... +27 % of the
    median). One code is Eq. 2's step with the controller's k and average Kf (20 V / 2^16 x 0.4217 A/V x
    13.5 N/A / 1691 N/m = 1.03 um with the paper's values); each offset is a whole number of encoder counts, so
    that the reference stays on the encoder's grid. Table 1, the step, the resolution and the gain sweep run at
    each offset and pool the RMSE, and take the median of the MAXE and the error band (docs/design.md,
    Experiments and metrics).
    """
    p = TwinParams.default().with_overrides(overrides)
    code_m = min_open_loop_step(p.control.model_stiffness_N_per_m, p.control.average_N_per_A,
                                p.drive.transconductance_A_per_V, p.dac.bits, p.dac.half_range_V)
    count_m = p.encoder.resolution_m
    n = CODE_PHASES_QUICK if quick else CODE_PHASES
    return [round(code_m * j / n / count_m) * count_m for j in range(n)]


def _phase_label(label: str, phase: int) -> str:
    return label + (f" phase {phase}" if phase else "")


def step(*, quick: bool = False, overrides: dict | None = None, seed: int = 0, kp: float | None = None,
         **options: Any) -> ExperimentResult:
    """The 5 mm step as a 0.0625 m/s ramp: the 99 % error band after settling (Sec. 4.3, Fig. 11).

    The band is the median over steps whose ends spread the holding force over one DAC1 code."""
    duration = 1.5 if quick else 3.0
    offsets = code_phase_offsets(quick, overrides)
    settle = Step().ramp_end_s + 0.5  # the paper's 5 mm at 0.0625 m/s; the offsets shorten it by < 1 um
    ov = _overrides(overrides)

    def ramp(ec: bool, j: int, offset: float) -> Scenario:
        return Scenario(Step(height=Step().height - offset), duration, ecoil=ec, seed=seed, kp=kp,
                        transient_s=settle, overrides=ov,
                        label=_phase_label(f"step {'coil+ecoil' if ec else 'coil'}", j))

    rows = []
    result = ExperimentResult("step", {"rows": rows, "settled_from_s": settle, "duration_s": duration,
                                       "code_phases": len(offsets)})
    for ec, runs in _over_phases([False, True], ramp, offsets, options):
        band, band_range = _median_range([error_band(r.trace, settle) for _, r in runs])
        label, first = _first(runs)
        rows.append({"ecoil": ec, "error_band_m": band, "error_band_range_m": band_range,
                     "rmse_m": first.rmse, "maxe_m": first.maxe,
                     "paper_error_band_m": PAPER["step_band_m"][ec],
                     "overspeed_samples": sum(e.samples for e in first.events if e.kind == "encoder_overspeed")})
        result.keep(label, first)
    return result


def staircase_resolved(trace: Trace, stairs: Staircase) -> tuple[bool, float, float]:
    """(resolved?, worst relative rise error, rms scatter / height) of a staircase run (see module doc)."""
    n_levels = 2 * stairs.steps + 1
    means, scatter = [], []
    for i in range(n_levels):
        t0 = stairs.start + (i - 1) * stairs.dwell if i else stairs.start - stairs.dwell
        window = (trace.t_s >= t0 + stairs.dwell / 2) & (trace.t_s < t0 + stairs.dwell)
        y = trace.measured_m[window]
        if y.size == 0:
            raise ConfigError("the staircase run is shorter than its stairs; run longer")
        means.append(y.mean())
        scatter.append(y - y.mean())
    rises = np.diff(means)
    expected = np.diff(stairs.step_height * stairs.level(stairs.start + (np.arange(n_levels) - 0.5) * stairs.dwell))
    rise_err = float(np.max(np.abs(rises - expected)) / stairs.step_height)
    rms = float(np.sqrt(np.mean(np.concatenate(scatter) ** 2)) / stairs.step_height)
    return rise_err < 0.5 and rms < 0.5, rise_err, rms


def _stairs(height: float, quick: bool, base: float = 0.0) -> Staircase:
    return Staircase(step_height=height, dwell=0.2, steps=3 if quick else 5, start=0.5, base=base)


def _stairs_duration(stairs: Staircase) -> float:
    return stairs.start + (2 * stairs.steps + 1) * stairs.dwell


def resolution(*, quick: bool = False, overrides: dict | None = None, seed: int = 0, kp: float | None = None,
               **options: Any) -> ExperimentResult:
    """Resolution: the smallest staircase step resolved, 10-200 nm, coil vs coil + e-coil (Sec. 4.4, Fig. 12).

    A height counts as resolved when it is at at least half of the DAC1 code's phases (``code_phase_offsets``);
    the RMSE of each height is pooled over them."""
    heights = [h for h in RESOLUTION_HEIGHTS_M if not quick or h in (10e-9, 20e-9, 30e-9, 50e-9, 70e-9, 100e-9, 200e-9)]
    offsets = code_phase_offsets(quick, overrides)
    ov = _overrides(overrides)

    def staircase(item: tuple[bool, float], j: int, offset: float) -> Scenario:
        ec, h = item
        st = _stairs(h, quick, offset)
        return Scenario(st, _stairs_duration(st), ecoil=ec, seed=seed, kp=kp, transient_s=st.start, overrides=ov,
                        label=_phase_label(f"{h * 1e9:g} nm {'coil+ecoil' if ec else 'coil'}", j))

    rows, per_height = [], []
    result = ExperimentResult("resolution", {"rows": rows, "heights": per_height, "code_phases": len(offsets)})
    resolved: dict[bool, float | None] = {False: None, True: None}
    ten_nm_rmse: dict[bool, float] = {}
    for (ec, h), runs in _over_phases([(ec, h) for ec in (False, True) for h in heights], staircase, offsets,
                                      options):
        judged = [staircase_resolved(r.trace, cfg.trajectory) for cfg, r in runs]
        fraction = sum(ok for ok, _, _ in judged) / len(judged)
        rmse = _pooled_range([r.rmse for _, r in runs])[0]
        per_height.append({"ecoil": ec, "step_height_m": h, "resolved": fraction >= 0.5,
                           "resolved_fraction": fraction,
                           "rise_error_fraction": float(np.median([r for _, r, _ in judged])),
                           "scatter_fraction": float(np.median([q for _, _, q in judged])), "rmse_m": rmse})
        if fraction >= 0.5 and resolved[ec] is None:
            resolved[ec] = h
        if h == 10e-9:
            ten_nm_rmse[ec] = rmse
        if h in (10e-9, 50e-9):
            result.keep(*_first(runs))
    for ec in (False, True):
        rows.append({"ecoil": ec, "resolution_m": resolved[ec], "rmse_m": ten_nm_rmse[ec],
                     "paper_resolution_m": PAPER["resolution_m"][ec]})
    return result


def gain_sweep(*, quick: bool = False, overrides: dict | None = None, seed: int = 0, kp: float | None = None,
               **options: Any) -> ExperimentResult:
    """Amplification factor A from 1 to 100: RMSE of the 10 nm staircase (Sec. 4.4, Fig. 13).

    Each A's RMSE (pooled) and MAXE (median) are taken over staircases whose bases spread the holding force over
    one DAC1 code (``code_phase_offsets``), as for the resolution; ``rmse_range_m`` gives their min-max."""
    offsets = code_phase_offsets(quick, overrides)
    ov = _overrides(overrides)

    def staircase(a: float, j: int, offset: float) -> Scenario:
        st = _stairs(10e-9, quick, offset)
        return Scenario(st, _stairs_duration(st), ecoil=True, seed=seed, kp=kp, gain_A=a, transient_s=st.start,
                        overrides=ov, label=_phase_label(f"A = {a:g}", j))

    rows = []
    result = ExperimentResult("gain-sweep", {"rows": rows, "code_phases": len(offsets),
                                             "note": "R2 = A * RF for every A (docs/design.md, D5)"})
    for a, runs in _over_phases(GAINS_A, staircase, offsets, options):
        rmse, rmse_range = _pooled_range([r.rmse for _, r in runs])
        rows.append({"gain": a, "rmse_m": rmse, "rmse_range_m": rmse_range,
                     "maxe_m": _median_range([r.maxe for _, r in runs])[0]})
        result.keep(*_first(runs), trace=False)
    return result


def random_path(*, quick: bool = False, overrides: dict | None = None, seed: int = 0, kp: float | None = None,
                path_seed: int = 0, **options: Any) -> ExperimentResult:
    """A seeded band-limited random path (2 mm peak, 2 Hz): RMSE/MAXE, coil vs coil + e-coil (Sec. 4.5, Fig. 14)."""
    path = RandomPath(amplitude=2e-3, bandwidth=2.0, seed=path_seed)
    duration = 3.0 if quick else 10.0
    configs = [Scenario(path, duration, ecoil=ec, seed=seed, kp=kp, transient_s=1.0, overrides=_overrides(overrides),
                         label=f"random {'coil+ecoil' if ec else 'coil'}") for ec in (False, True)]
    rows = []
    result = ExperimentResult("random-path", {"rows": rows, "path": path.describe(), "duration_s": duration})
    for cfg, out in zip(configs, _run_all(configs, options)):
        rows.append({"ecoil": cfg.ecoil, "rmse_m": out.result.rmse, "maxe_m": out.result.maxe})
        result.keep(cfg.label, out.result)
    return result


def ablation(*, quick: bool = False, overrides: dict | None = None, seed: int = 0, kp: float | None = None,
             **options: Any) -> ExperimentResult:
    """The force-to-current block on and off, 2.5 mm 1 Hz sine with the e-coil (Sec. 3.2, Fig. 6b)."""
    duration = 2.0 if quick else 5.0
    configs = [Scenario(Sine(amplitude=2.5e-3, frequency=1.0), duration, ecoil=True, seed=seed, kp=kp,
                         force_to_current=f2c, transient_s=1.0, overrides=_overrides(overrides),
                         label=f"force-to-current {'on' if f2c else 'off'}") for f2c in (True, False)]
    rows = []
    result = ExperimentResult("ablation", {"rows": rows})
    for cfg, out in zip(configs, _run_all(configs, options)):
        f2c = cfg.force_to_current
        rows.append({"force_to_current": f2c, "rmse_m": out.result.rmse, "maxe_m": out.result.maxe,
                     "paper_rmse_m": PAPER["ablation_rmse_m"][f2c], "paper_maxe_m": PAPER["ablation_maxe_m"][f2c]})
        result.keep(cfg.label, out.result)
    return result


def identify(*, quick: bool = False, overrides: dict | None = None, seed: int = 0, kp: float | None = None,
             **options: Any) -> ExperimentResult:
    """System identification: open-loop 0.1 N force sweep, fitted m, c, k and Bode plot (Sec. 4.1, Fig. 8)."""
    _fixed_kp(kp, "identify", "it runs open loop (a force sweep through DAC1, no PID)")
    from twin.studies.identification import fit_mass_spring_damper, frequency_response, log_chirp
    twin = Twin(**(overrides or {}))
    f0, f1, duration = (1.0, 100.0, 10.0) if quick else (0.1, 100.0, 100.0)
    ts = twin.params.control.sample_time_s
    t = np.arange(int(round(duration / ts))) * ts
    force = log_chirp(t, f0, f1, duration, 0.1)
    # Sec. 4.1's model i k_f = m x'' + c x' + k x has one force constant: the sweep is applied as i = F / 13.5 N/A
    current = force / twin.params.control.average_N_per_A
    trace, _ = twin.run_open_loop(current, duration=duration, seed=seed, progress=options.get("progress"))
    fit = fit_mass_spring_damper(force, trace.measured_m, ts, f0, f1)
    freqs, h = frequency_response(force, trace.measured_m, ts, f0, f1)
    model = fit.response(freqs)
    paper = paper_identified()
    data = {"m_kg": fit.mass_kg, "c_N_s_per_m": fit.damping_N_s_per_m, "k_N_per_m": fit.stiffness_N_per_m,
            "natural_frequency_hz": fit.natural_frequency_hz, "fit_percent": fit.fit_percent,
            "sweep": {"amplitude_N": 0.1, "f0_hz": f0, "f1_hz": f1, "duration_s": duration},
            "transfer_function": {"b0": 1 / fit.mass_kg, "a1": fit.damping_N_s_per_m / fit.mass_kg,
                                  "a0": fit.stiffness_N_per_m / fit.mass_kg},
            "paper": {**paper, "natural_frequency_hz": 22.45, "fit_percent": 93.4,
                      "eq5": {"b0": 11.76, "a1": 108.7, "a0": 18720.0}},
            "eq5_note": (f"Eq. 5's a0 = 18720 1/s^2 is not k/m = {paper['k_N_per_m']:g}/{paper['m_kg']:g} = "
                         f"{paper['k_N_per_m'] / paper['m_kg']:.0f} 1/s^2 (21.8 vs 22.45 Hz); "
                         "the twin uses the identified m, c, k (docs/design.md, D6)"),
            "bode": {"frequency_hz": freqs.tolist(),
                     "twin_magnitude_m_per_N": np.abs(h).tolist(), "twin_phase_deg": np.degrees(np.unwrap(np.angle(h))).tolist(),
                     "fit_magnitude_m_per_N": np.abs(model).tolist(),
                     "fit_phase_deg": np.degrees(np.unwrap(np.angle(model))).tolist()}}
    return ExperimentResult("identify", data)


def paper_identified() -> dict[str, float]:
    """The paper's identified m, c, k (Sec. 4.1): the controller's model as the parameter set carries it."""
    c = TwinParams().control
    return {"m_kg": c.model_mass_kg, "c_N_s_per_m": c.model_damping_N_s_per_m, "k_N_per_m": c.model_stiffness_N_per_m}


def phase_lag(*, quick: bool = False, overrides: dict | None = None, seed: int = 0, kp: float | None = None,
              **options: Any) -> ExperimentResult:
    """Table 1's sines and the random path, e-coil on: PID (paper gains), ZPETC and ILC (Sec. 5.3's future work).

    The sines run at the paper's Kp per frequency; the random path at ``kp`` (default: the parameter set's)."""
    duration, trials = (2.0, 6) if quick else (5.0, 10)
    ov = _overrides(overrides)
    refs = [(Sine(amplitude=a, frequency=f), paper_kp(f)) for a, f in TABLE1_ROWS]
    refs.append((RandomPath(amplitude=2e-3, bandwidth=2.0, seed=0), kp))
    configs = [Scenario(traj, duration, ecoil=True, seed=seed, kp=kp, transient_s=1.0, overrides=ov, controller=c,
                         iterations=trials if c == "ilc" else None,
                         label=f"{_reference_label(traj)} {c}")
               for traj, kp in refs for c in ("pid", "zpetc", "ilc")]
    rows, traces = [], {}
    for cfg, out in zip(configs, _run_all(configs, options)):
        r = out.result
        rows.append({"reference": _reference_label(cfg.trajectory), "controller": cfg.controller,
                     "kp": r.controller.pid.kp, "rmse_m": r.rmse, "maxe_m": r.maxe,
                     "iterations": r.iterations, "learning_note": r.learning_note})
        traces[cfg.label] = r.trace
    return ExperimentResult("phase-lag", {"rows": rows, "duration_s": duration, "window_start_s": 1.0,
                                          "trials": trials}, traces)


def _reference_label(traj) -> str:
    if isinstance(traj, Sine):
        return f"{traj.amplitude * 1e3:g} mm {traj.frequency:g} Hz"
    return "random path"


def loop_margins(*, quick: bool = False, overrides: dict | None = None, seed: int = 0, kp: float | None = None,
                 **_: Any) -> ExperimentResult:
    """Margins measured on the twin (and of the analytic loop) for the PID gains of Sec. 4.2."""
    _fixed_kp(kp, "loop-margins", f"{_MARGINS_KP}; for another Kp run 'twin analyze loop --kp ...'")
    from twin.studies.loop_analysis import analyze_loop
    twin = Twin(**(overrides or {}))
    rows = []
    for gain in (15.0, 125.0, 175.0):
        for ec in (True, False):
            d = analyze_loop(twin, kp=gain, ecoil=ec, quick=quick, seed=seed)
            rows.append({k: d[k] for k in ("kp", "ecoil", "phase_margin_deg", "gain_margin_db", "sensitivity_peak",
                                           "bandwidth_hz", "analytic")})
    return ExperimentResult("loop-margins", {"rows": rows})


def design(**_: Any) -> ExperimentResult:
    from twin.studies.design import design_values
    return ExperimentResult("design", {"values": design_values()})


def monte_carlo(**options: Any) -> ExperimentResult:
    """Monte Carlo tolerance analysis: stages drawn from the tolerances of Sec. 2.3-4.1, RMSE/MAXE percentiles, yield."""
    from twin.studies.monte_carlo import monte_carlo as study
    return study(**options)


def sensitivity(**options: Any) -> ExperimentResult:
    """Global sensitivity of RMSE (or MAXE) to the tolerances of Sec. 2.3-4.1: Sobol' S1/ST or Morris mu*/sigma."""
    from twin.studies.monte_carlo import sensitivity as study
    return study(**options)


EXPERIMENTS: dict[str, Callable[..., ExperimentResult]] = {
    "identify": identify, "table1": table1, "step": step, "resolution": resolution, "gain-sweep": gain_sweep,
    "random-path": random_path, "ablation": ablation, "phase-lag": phase_lag, "loop-margins": loop_margins,
    "monte-carlo": monte_carlo, "sensitivity": sensitivity,
}
_OPEN_LOOP = "it runs open loop (a force sweep through DAC1): no controller gain acts"
# the parameters an experiment sets itself run by run, or never uses: an override of them changes nothing there
FIXED_PARAMETERS: dict[str, dict[str, str]] = {
    "identify": {f"control.{k}": _OPEN_LOOP for k in ("kp", "ki", "kd", "derivative_filter_per_s", "pid_form",
                                                      "ecoil_kp", "ecoil_ki", "feedforward_scheme",
                                                      "force_to_current")},
    "table1": {"control.kp": _PAPER_KP},
    "gain-sweep": {"control.gain_A": "it sweeps A from 1 to 100 (Sec. 4.4)"},
    "ablation": {"control.force_to_current": "it runs the force-to-current block on and off (Sec. 3.2)"},
    "loop-margins": {"control.kp": _MARGINS_KP},
}


def fixed_overrides(name: str, overrides: dict[str, Any] | None) -> dict[str, str]:
    """The keys of ``overrides`` that experiment ``name`` sets itself or never uses (they would change nothing),
    each with why."""
    fixed = FIXED_PARAMETERS.get(name, {})
    return {k: fixed[k] for k in (overrides or {}) if k in fixed}


def why_fixed(fixed: dict[str, str]) -> str:
    """The reasons of ``fixed_overrides``, each once."""
    return "; ".join(dict.fromkeys(fixed.values()))


# studies beyond the paper, of many drawn stages (twin.studies.monte_carlo): not in the report, own options
STUDIES = ("monte-carlo", "sensitivity")
# experiments whose runs go through twin.sweep, so --scheduler can send them to a cluster
SWEEPING = ("table1", "step", "resolution", "gain-sweep", "random-path", "ablation", "phase-lag") + STUDIES


def experiment_list() -> list[str]:
    """One line per experiment: its name and the first line of its docstring (``twin experiment --list``)."""
    return [f"{name:12s} {fn.__doc__.strip().splitlines()[0]}" for name, fn in sorted(EXPERIMENTS.items())]


def summary_lines(result: ExperimentResult) -> list[str]:
    """Human-readable lines for a result (the CLI's text output)."""
    d = result.data
    if result.name in STUDIES:
        from twin.studies.monte_carlo import summary_lines as study_lines
        return study_lines(result)
    if result.name == "identify":
        p = d["paper"]
        return [f"m = {d['m_kg']:.4f} kg, c = {d['c_N_s_per_m']:.3f} N s/m, k = {d['k_N_per_m']:.1f} N/m, "
                f"fn = {d['natural_frequency_hz']:.2f} Hz, fit {d['fit_percent']:.1f} % (paper: {p['m_kg']:g}, "
                f"{p['c_N_s_per_m']:g}, {p['k_N_per_m']:g}, {p['natural_frequency_hz']:g} Hz, {p['fit_percent']:g} %)",
                d["eq5_note"]]
    if result.name == "design":
        return [f"{k:40s} twin {v['twin']:.5g} {v['unit']:6s} paper {v['paper'] if v['paper'] is not None else '-'}"
                f"  ({v['note']})" for k, v in d["values"].items()]
    lines = []
    for row in d["rows"]:
        lines.append(", ".join(_fmt(k, v) for k, v in row.items()
                               if v is not None and not isinstance(v, (list, dict))))
    return lines


def _fmt(key: str, value: Any) -> str:
    """``key value`` for the summary: a length key (``rmse_m``) loses its ``_m`` and is printed in um."""
    if isinstance(value, float) and key.endswith("_m"):
        return f"{key.removesuffix('_m')} {value * 1e6:.4f} um"
    return f"{key} {value:g}" if isinstance(value, float) else f"{key} {value}"
