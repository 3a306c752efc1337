"""Resolution (Sec. 4.4, Fig. 12): the smallest staircase step (10-200 nm) resolved, coil vs coil + e-coil.
Fit set.

Staircases of 5 steps up and 5 down (3 with ``quick``); a step height is *resolved* when every stair's mean
measured position rises or falls by the step height within +-50 % and the rms scatter of the position about
its stair's mean (second half of each dwell) is below half a step: adjacent stairs are then distinguishable,
as a reader of Fig. 12 judges. ``resolution_m`` is the smallest height tried that is resolved at at least
half of the DAC1 code's phases (staircases from ``code_phase_offsets``); each height's RMSE is pooled over them.
``phase_mean_resolution_m`` is the geometric mean over the phases of each phase's resolution: what the paper's
one staircase, at a phase nobody knows, would read in the mean of its log; unlike ``resolution_m`` it moves
smoothly with the fraction of phases that resolve a height, which is what the calibration's cost needs.
"""
from __future__ import annotations

import math

import numpy as np

from controllers.errors import ConfigError
from twin.experiments.catalog import FITTED, Context, Experiment, register
from twin.experiments.panels import finish
from twin.experiments.phases import config_name, first, over_phases, phase_count, phase_label, pooled_range
from twin.params import Protocol, TwinParams
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import config, nm, ratio, table
from twin.sim.loop import Trace
from twin.sim.scenario import Scenario
from twin.sim.trajectories import Staircase
from twin.viz.plots import new_figure, settings_caption

HEIGHTS_M = [10e-9, 20e-9, 30e-9, 40e-9, 50e-9, 70e-9, 100e-9, 150e-9, 200e-9]
QUICK_HEIGHTS_M = (10e-9, 20e-9, 30e-9, 50e-9, 70e-9, 100e-9, 200e-9)
PAPER_RESOLUTION_M = {False: 50e-9, True: 10e-9}  # Sec. 4.4, Fig. 12
UNRESOLVED_M = 400e-9  # a phase that resolves no height of the grid: twice its largest


def phase_mean_resolution(heights: list[dict], ecoil: bool) -> float:
    """The geometric mean (m) over code phases of each phase's resolution, from the heights' resolved fractions
    (``run``'s ``heights``). A phase that resolves a height is taken to resolve every larger one, so the fraction
    of phases whose resolution is at most h is the running maximum of the fractions up to h; the phases that
    resolve no height count at ``UNRESOLVED_M``."""
    log_sum, below = 0.0, 0.0
    for h in sorted((h for h in heights if h["ecoil"] == ecoil), key=lambda h: h["step_height_m"]):
        up_to = max(below, h["resolved_fraction"])
        log_sum += (up_to - below) * math.log(h["step_height_m"])
        below = up_to
    return math.exp(log_sum + (1.0 - below) * math.log(UNRESOLVED_M))


def staircase_resolved(trace: Trace, stairs: Staircase) -> tuple[bool, float, float]:
    """(resolved?, worst relative rise error, rms scatter / height) of a staircase run (see module doc)."""
    n_levels = 2 * stairs.steps + 1
    means, scatter = [], []
    for i in range(n_levels):
        t0 = stairs.start + (i - 1) * stairs.dwell if i else stairs.start - stairs.dwell
        inside = (trace.t_s >= t0 + stairs.dwell / 2) & (trace.t_s < t0 + stairs.dwell)
        y = trace.measured_m[inside]
        if y.size == 0:
            raise ConfigError("the staircase run is shorter than its stairs; run longer")
        means.append(y.mean())
        scatter.append(y - y.mean())
    rises = np.diff(means)
    expected = np.diff(stairs.step_height * stairs.level(stairs.start + (np.arange(n_levels) - 0.5) * stairs.dwell))
    rise_err = float(np.max(np.abs(rises - expected)) / stairs.step_height)
    rms = float(np.sqrt(np.mean(np.concatenate(scatter) ** 2)) / stairs.step_height)
    return rise_err < 0.5 and rms < 0.5, rise_err, rms


def protocol(context: Context) -> Protocol:
    """The staircase protocol of the context's parameter set (``protocol.*``: dwell, transition part)."""
    return TwinParams.default().with_overrides(dict(context.overrides)).protocol


def stairs(height: float, quick: bool, dwell_s: float, base: float = 0.0) -> Staircase:
    """The staircase of the resolution and the gain sweep: stairs of ``dwell_s`` from 0.5 s, 5 up and 5 down."""
    return Staircase(step_height=height, dwell=dwell_s, steps=3 if quick else 5, start=0.5, base=base)


def rmse_parts(trace: Trace, staircase: Staircase, transition_s: float) -> tuple[float, float]:
    """The staircase RMSE's standstill and transition parts (m) over the metrics window (from the first stair):
    the samples within ``transition_s`` after a stair's change, and the others."""
    inside = trace.t_s >= staircase.start - 1e-12
    settling = staircase.settling(trace.t_s, transition_s)
    return (float(np.sqrt(np.mean(trace.error_m[inside & ~settling] ** 2))),
            float(np.sqrt(np.mean(trace.error_m[inside & settling] ** 2))))


def pooled_parts(runs: list, transition_s: float) -> dict[str, float]:
    """``rmse_standstill_m`` and ``rmse_transition_m`` pooled over the code phases' runs (equal windows)."""
    parts = np.array([rmse_parts(r.trace, cfg.trajectory, transition_s) for cfg, r in runs])
    return {"rmse_standstill_m": pooled_range(list(parts[:, 0]))[0],
            "rmse_transition_m": pooled_range(list(parts[:, 1]))[0]}


def stairs_duration(staircase: Staircase) -> float:
    return staircase.start + (2 * staircase.steps + 1) * staircase.dwell


def ten_nm_resolved_fraction(context: Context) -> float:
    """The fraction of the e-coil's 10 nm staircases over the code phases that are resolved (the calibration's
    check of the e-coil resolution alone)."""
    dwell = protocol(context).staircase_dwell_s

    def staircase(_, j: int, offset: float) -> Scenario:
        st = stairs(10e-9, context.quick, dwell, offset)
        return Scenario(st, stairs_duration(st), ecoil=True, seed=context.seed, kp=context.kp, transient_s=st.start,
                        overrides=context.overrides_key(), label=phase_label("10 nm coil+ecoil", j))

    [(_, runs)] = over_phases([None], staircase, context)
    return sum(staircase_resolved(r.trace, cfg.trajectory)[0] for cfg, r in runs) / len(runs)


def run(context: Context) -> ExperimentResult:
    heights = [h for h in HEIGHTS_M if not context.quick or h in QUICK_HEIGHTS_M]
    ov, proto = context.overrides_key(), protocol(context)

    def staircase(item: tuple[bool, float], j: int, offset: float) -> Scenario:
        ec, h = item
        st = stairs(h, context.quick, proto.staircase_dwell_s, offset)
        return Scenario(st, stairs_duration(st), ecoil=ec, seed=context.seed, kp=context.kp, transient_s=st.start,
                        overrides=ov, label=phase_label(f"{h * 1e9:g} nm {config_name(ec)}", j))

    rows: list[dict] = []
    per_height: list[dict] = []
    result = ExperimentResult("resolution", {"rows": rows, "heights": per_height,
                                             "code_phases": phase_count(context)})
    resolved: dict[bool, float | None] = {False: None, True: None}
    ten_nm: dict[bool, dict[str, float]] = {}
    for (ec, h), runs in over_phases([(ec, h) for ec in (False, True) for h in heights], staircase, context):
        judged = [staircase_resolved(r.trace, cfg.trajectory) for cfg, r in runs]
        fraction = sum(ok for ok, _, _ in judged) / len(judged)
        rmse = pooled_range([r.rmse for _, r in runs])[0]
        per_height.append({"ecoil": ec, "step_height_m": h, "resolved": fraction >= 0.5,
                           "resolved_fraction": fraction,
                           "rise_error_fraction": float(np.median([r for _, r, _ in judged])),
                           "scatter_fraction": float(np.median([q for _, _, q in judged])), "rmse_m": rmse,
                           **pooled_parts(runs, proto.staircase_transition_s)})
        if fraction >= 0.5 and resolved[ec] is None:
            resolved[ec] = h
        if h == 10e-9:
            ten_nm[ec] = {"rmse_m": rmse, **pooled_parts(runs, proto.staircase_transition_s)}
        if h in (10e-9, 50e-9):
            result.keep(*first(runs))
    for ec in (False, True):
        rows.append({"ecoil": ec, "resolution_m": resolved[ec],
                     "phase_mean_resolution_m": phase_mean_resolution(per_height, ec), **ten_nm[ec],
                     "paper_resolution_m": PAPER_RESOLUTION_M[ec]})
    result.data.update({"dwell_s": proto.staircase_dwell_s, "transition_s": proto.staircase_transition_s})
    return result


def render(d: dict) -> list[str]:
    return table(["configuration", "twin resolution (nm)", "paper", "ratio", "set", "twin phase mean (nm)",
                  "twin 10 nm staircase RMSE (nm)"],
                 [[config(r), nm(r["resolution_m"]), nm(r["paper_resolution_m"]),
                   ratio(r["resolution_m"], r["paper_resolution_m"]), FITTED, nm(r.get("phase_mean_resolution_m")),
                   nm(r["rmse_m"])] for r in d["rows"]]) + [
        f"A height counts as resolved when at least half of {d['code_phases']} staircases, whose bases spread the "
        "holding force over one DAC1 code, resolve it; the RMSE is pooled over them, the figure the first staircase. "
        "The phase mean is the geometric mean of each staircase's own resolution, what the calibration fits. "
        "Staircases resolved, by height: " + "; ".join(config(r) + " " + ", ".join(
            f"{nm(h['step_height_m'])} nm {round(h['resolved_fraction'] * d['code_phases'])}" for h in d["heights"]
            if h["ecoil"] == r["ecoil"] and h["step_height_m"] <= 100e-9) for r in d["rows"])
        + f" (of {d['code_phases']}).", "",
        f"Staircase protocol (docs/design.md, Assumptions): {d['dwell_s']:g} s per stair. The 10 nm staircase's RMSE "
        f"in its first {d['transition_s'] * 1e3:g} ms after each stair and in the rest: " + "; ".join(
            f"{config(r)} {nm(r['rmse_transition_m'])} and {nm(r['rmse_standstill_m'])} nm" for r in d["rows"])
        + ".", "",
        "![resolution](fig12_resolution.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """Fig. 12: the 10 nm and 50 nm staircases, e-coil on (top) and coil only (bottom)."""
    caption = settings_caption(list(result.settings.values()), status)
    rows = {r["ecoil"]: r for r in result.data["rows"]}
    fig = new_figure((9, 6))
    axes = fig.subplots(2, 1, sharex=True)
    for ax, ecoil in zip(axes, (True, False)):
        for height, color in (("10 nm", "C2"), ("50 nm", "C4")):
            tr = result.traces.get(f"{height} {config_name(ecoil)}")
            if tr is not None:
                ax.plot(tr.t_s, tr.measured_m * 1e9, lw=0.8, color=color, label=f"measured, {height} steps")
                ax.plot(tr.t_s, tr.reference_m * 1e9, "k--", lw=0.8, label=f"reference, {height} steps")
        twin_res = rows[ecoil]["resolution_m"]
        ax.set_title(f"{'coil + electronic coil' if ecoil else 'coil only'}: resolved "
                     f"{'no tried height' if twin_res is None else f'{twin_res * 1e9:g} nm'} "
                     f"(paper {rows[ecoil]['paper_resolution_m'] * 1e9:g} nm)", fontsize=9)
        ax.set_ylabel("position (nm)")
        ax.legend(fontsize=7, loc="upper left", ncol=2)
    axes[-1].set_xlabel("t (s)")
    finish(fig, "Fig. 12: resolution (staircases of 10 nm and 50 nm steps, the first of "
                f"{result.data['code_phases']} code phases)", caption)
    return {"fig12_resolution": fig}


EXPERIMENT = register(Experiment(
    "resolution", "Resolution: the smallest staircase step resolved, 10-200 nm, coil vs coil + e-coil (Sec. 4.4, "
    "Fig. 12)", run, order=40, title="Resolution (Sec. 4.4, Fig. 12)", render=render, draw=draw, sweeping=True,
    role=lambda row: FITTED))
