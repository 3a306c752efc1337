"""Monte Carlo tolerance analysis (beyond the paper; ``twin experiment monte-carlo``): stages drawn from the
tolerances of Sec. 2.3-4.1, RMSE/MAXE (m) percentiles per trajectory, the yield against a spec.

Each run is one stage drawn from ``assets/tolerances.toml`` (``twin.studies.tolerances``: the plant and its
electronics vary, the controller keeps its nominal model). Runs go through ``twin.sweep`` with summaries only
(metrics, drawn parameters, events) unless ``keep_traces``, so memory stays flat in the number of runs.
``runs`` stages (scrambled Sobol' or Latin hypercube, seeded by the context's seed; each stage has its own
noise seed) on each trajectory preset (``twin.studies.compare.PRESETS``; the metrics window as there).
Percentiles p5/p50/p95 of RMSE and MAXE per trajectory; the yield is the fraction of stages whose every run
finished with RMSE <= ``spec_rmse_m`` (and MAXE <= ``spec_maxe_m`` if given). A failed (diverged) run counts
against the yield and is listed with its parameters. ``influence`` ranks the parameters by the Spearman rank
correlation of their deviation from nominal, |x - x0|, with the RMSE: the controller is matched to the nominal
stage, so a part off either way costs accuracy (the value itself correlates with ~0). Interrupted (Ctrl-C,
SIGTERM), it raises ``ExperimentInterrupted`` with the study of the stages whose every run finished, its data
marked ``interrupted`` (``twin experiment`` prints and writes it).
"""
from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from controllers.errors import ConfigError
from twin.experiments.catalog import Context, Experiment, Option, register
from twin.experiments.result import ExperimentInterrupted, ExperimentResult
from twin.params import TwinParams
from twin.sim.scenario import Scenario
from twin.sim.sweep import SweepInterrupted, sweep
from twin.studies.compare import PRESETS, trajectory_for
from twin.studies.tolerances import SAMPLERS, draw as draw_stages, load_tolerances, unit_overrides
from twin.viz.plots import new_figure

MAX_RUNS = 100_000
DEFAULT_RUNS = {False: 200, True: 16}  # by quick
SPEC_RMSE_M = 0.1e-6  # the example spec: 0.1 um RMSE
# assumed: below 10 stages a Spearman rho's 90 % interval spans about +-0.6, so no parameter is named most influential
MIN_RUNS_FOR_INFLUENCE = 10


def count(name: str, value: Any, default: int, low: int = 1, hint: str = "") -> int:
    value = default if value is None else value
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= MAX_RUNS:
        raise ConfigError(f"{name} must be an integer in [{low}, {MAX_RUNS}], got {value!r}"
                          + (f"; {hint}" if hint else ""))
    return int(value)


def trajectory_names(names: Any) -> list[str]:
    names = list(names or ["sine"])
    for name in names:
        if name not in PRESETS:
            raise ConfigError(f"--trajectory must be one of {', '.join(PRESETS)}, got {name!r}")
    if len(set(names)) != len(names):
        raise ConfigError(f"--trajectory names a preset twice: {names}")
    return names


SPEC_MAX_M = 5e-3  # an error beyond the +-5 mm stroke (Sec. 1) is no spec: a bare 0.1 would be 0.1 m


def _spec(name: str, value: float | None) -> float | None:
    if value is not None and (isinstance(value, bool) or not (math.isfinite(value) and 0 < value <= SPEC_MAX_M)):
        raise ConfigError(f"{name} must be a length in (0, {SPEC_MAX_M * 1e3:g} mm], got {value!r} m; give a unit, "
                          "e.g. 0.1um")
    return value


def percentiles(values: np.ndarray) -> dict[str, float] | None:
    if values.size == 0:
        return None
    p5, p50, p95 = np.percentile(values, [5, 50, 95])
    return {"p5": float(p5), "p50": float(p50), "p95": float(p95)}



def um(v: float | None) -> str:
    return "-" if v is None else f"{v * 1e6:.4g} um"


def run(context: Context, *, runs: int | None = None, trajectories: Any = None,
        tolerances: str | Path | None = None, sampler: str = "sobol", spec_rmse_m: float | None = SPEC_RMSE_M,
        spec_maxe_m: float | None = None, keep_traces: bool = False) -> ExperimentResult:
    runs = count("--runs", runs, DEFAULT_RUNS[context.quick])
    names = trajectory_names(trajectories)
    spec_rmse_m, spec_maxe_m = _spec("--spec-rmse", spec_rmse_m), _spec("--spec-maxe", spec_maxe_m)
    params = TwinParams.default().with_overrides(dict(context.overrides))
    tols = load_tolerances(params, tolerances)
    values = draw_stages(tols, runs, seed=context.seed, sampler=sampler)
    noise_seeds = np.random.default_rng(context.seed).integers(0, 2 ** 31 - 1, size=runs)
    unit_ov = [{**context.overrides, **unit_overrides(tols, row, params)} for row in values]
    configs = []
    for name in names:
        traj, duration, window = trajectory_for(name, None)
        configs += [Scenario(traj, duration, seed=int(noise_seeds[i]), kp=context.kp, transient_s=window,
                             overrides=unit_ov[i], label=f"unit {i} {name}") for i in range(runs)]
    study = functools.partial(_study, context, names, tols, values, noise_seeds, sampler=sampler,
                              spec=(spec_rmse_m, spec_maxe_m), keep_traces=keep_traces)
    try:
        outcomes = sweep(configs, executor=context.executor, workers=context.workers,
                         progress=context.progress, keep_traces=keep_traces)
    except SweepInterrupted as stop:  # Ctrl-C or SIGTERM: the stages whose every run finished are the study
        finished = [i for i in range(runs) if all(stop.outcomes[k * runs + i] is not None for k in range(len(names)))]
        done = sum(o is not None for o in stop.outcomes)
        partial = study(stop.outcomes, finished) if finished else None
        if partial is not None:
            partial.data["interrupted"] = {"stages_requested": runs, "runs_finished": done,
                                           "runs_requested": len(configs)}
        raise ExperimentInterrupted(partial, f"{len(finished)} of {runs} stages finished ({done} of {len(configs)} "
                                             "runs)") from None
    return study(outcomes, list(range(runs)))


def _study(context: Context, names: list[str], tols, values: np.ndarray, noise_seeds: np.ndarray,
           outcomes: list, stages: list[int], *, sampler: str, spec: tuple[float | None, float | None],
           keep_traces: bool) -> ExperimentResult:
    """The study over the drawn ``stages`` (indices into ``values``; ``outcomes`` holds trajectory k's run of
    stage i at k * len(values) + i)."""
    spec_rmse_m, spec_maxe_m = spec
    drawn = len(values)
    result = ExperimentResult("monte-carlo", {})
    units = [{"unit": i, "noise_seed": int(noise_seeds[i]),
              "parameters": {t.name: float(v) for t, v in zip(tols, values[i])}, "results": {}} for i in stages]
    runs = len(stages)
    values = values[stages]
    failed, passing = [], np.ones(runs, dtype=bool)
    rmse_p, maxe_p, yields, influence = {}, {}, {}, {}
    for k, name in enumerate(names):
        rmse, maxe = np.full(runs, np.nan), np.full(runs, np.nan)
        for j, i in enumerate(stages):
            out = outcomes[k * drawn + i]
            if out.ok:
                s = out.summary
                rmse[j], maxe[j] = s["rmse_m"], s["maxe_m"]
                units[j]["results"][name] = {"rmse_m": s["rmse_m"], "maxe_m": s["maxe_m"], "events": s["events"]}
                if keep_traces:
                    result.keep(out.config.label, out.result)
            else:
                units[j]["results"][name] = {"error": out.error}
                failed.append({"unit": i, "trajectory": name, "error": out.error, "parameters": units[j]["parameters"]})
        ok = np.isfinite(rmse)
        good = ok & (rmse <= (spec_rmse_m or math.inf)) & (maxe <= (spec_maxe_m or math.inf))
        passing &= good
        rmse_p[name], maxe_p[name] = percentiles(rmse[ok]), percentiles(maxe[ok])
        yields[name] = float(good.mean())
        influence[name] = _influence(tols, values[ok], rmse[ok])
    result.data.update({
        "runs": runs, "trajectories": names, "sampler": sampler, "seed": context.seed,
        "spec": {"rmse_m": spec_rmse_m, "maxe_m": spec_maxe_m},
        "tolerances": [t.describe() for t in tols],
        "rmse_m": rmse_p, "maxe_m": maxe_p, "yield": float(passing.mean()), "yield_by_trajectory": yields,
        "failed_runs": failed, "influence": influence, "units": units})
    return result


def _influence(tols, values: np.ndarray, metric: np.ndarray) -> list[dict[str, Any]]:
    """Parameters ranked by Spearman rho of |x - nominal| with the metric (0 for one that did not vary)."""
    rows = []
    for j, t in enumerate(tols):
        column = np.abs(values[:, j] - t.nominal) if len(values) else np.array([])
        rho = 0.0
        if len(column) > 2 and np.ptp(column) > 0 and np.ptp(metric) > 0:
            rho = float(spearmanr(column, metric).statistic)
        rows.append({"parameter": t.name, "spearman_rho_deviation": rho})
    return sorted(rows, key=lambda r: -abs(r["spearman_rho_deviation"]))


def summary_lines(result: ExperimentResult) -> list[str]:
    """The yield, and per trajectory the percentiles and the most influential parameter."""
    d = result.data
    lines = [f"{d['runs']} stages, yield {100 * d['yield']:.1f} % (RMSE <= {um(d['spec']['rmse_m'])}"
             + (f", MAXE <= {um(d['spec']['maxe_m'])}" if d["spec"]["maxe_m"] else "")
             + f"), {len(d['failed_runs'])} failed runs"]
    for name in d["trajectories"]:
        r, m = d["rmse_m"][name], d["maxe_m"][name]
        top = d["influence"][name][0] if d["influence"][name] and d["runs"] >= MIN_RUNS_FOR_INFLUENCE else None
        lines.append(f"{name}: RMSE p5/p50/p95 " + ("-" if r is None else "/".join(um(r[k]) for k in r))
                     + ", MAXE " + ("-" if m is None else "/".join(um(m[k]) for k in m))
                     + (f"; most influential {top['parameter']} (rho of |deviation| {top['spearman_rho_deviation']:+.2f})"
                        if top else f"; fewer than {MIN_RUNS_FOR_INFLUENCE} stages rank no parameter"
                        if d["runs"] < MIN_RUNS_FOR_INFLUENCE else ""))
    lines += [f"failed: unit {f['unit']} {f['trajectory']}: {f['error']}" for f in d["failed_runs"][:10]]
    if "interrupted" in d:
        lines.append(f"interrupted: {d['runs']} of {d['interrupted']['stages_requested']} stages finished; the "
                     "numbers above are theirs")
    return lines


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """Histograms of RMSE and MAXE with the spec, and the most influential parameter against the RMSE."""
    d = result.data
    names = d["trajectories"]
    fig = new_figure(figsize=(13, 3.6 * len(names)))
    axes = fig.subplots(len(names), 3, squeeze=False)
    for row, name in zip(axes, names):
        ok = [u for u in d["units"] if "rmse_m" in u["results"][name]]
        rmse = np.array([u["results"][name]["rmse_m"] for u in ok]) * 1e6
        maxe = np.array([u["results"][name]["maxe_m"] for u in ok]) * 1e6
        for ax, values, label, spec in ((row[0], rmse, "RMSE", d["spec"]["rmse_m"]),
                                        (row[1], maxe, "MAXE", d["spec"]["maxe_m"])):
            ax.hist(values, bins=max(5, min(40, len(values) // 5)), color="tab:blue", alpha=0.8)
            if spec:
                ax.axvline(spec * 1e6, color="tab:red", label=f"spec {spec * 1e6:g} um")
                ax.legend()
            ax.set(xlabel=f"{label} (um)", ylabel="stages", title=f"{name}: {label}, {len(values)} stages")
            ax.grid(alpha=0.3)
        top = d["influence"][name][0]["parameter"] if d["influence"][name] else None
        ax = row[2]
        if top is not None:
            x = np.array([u["parameters"][top] for u in ok])
            ax.scatter(x, rmse, s=8, alpha=0.6)
            rho = d["influence"][name][0]["spearman_rho_deviation"]
            nominal = next(t["nominal"] for t in d["tolerances"] if t["name"] == top)
            ax.axvline(nominal, color="grey", lw=0.8, label="nominal (the controller's model)")
            ax.legend()
            ax.set(xlabel=top, ylabel="RMSE (um)", title=f"most influential: Spearman rho of |deviation| {rho:+.2f}")
        ax.grid(alpha=0.3)
    fig.suptitle(f"Monte Carlo: {d['runs']} stages ({d['sampler']}, seed {d['seed']}), yield "
                 f"{100 * d['yield']:.1f} %, {len(d['failed_runs'])} failed runs")
    return {"monte_carlo": fig}




TRAJECTORIES = Option("trajectories", "names", "preset sine|step|staircase|random (repeatable for monte-carlo; "
                      "default sine, 3 s)", choices=tuple(PRESETS), flag="--trajectory")
TOLERANCES = Option("tolerances", "path", "tolerances to draw from (default: the package's assets/tolerances.toml)")

EXPERIMENT = register(Experiment(
    "monte-carlo", "Monte Carlo tolerance analysis: stages drawn from the tolerances of Sec. 2.3-4.1, RMSE/MAXE "
    "percentiles, yield", run, order=100, draw=draw, summary_lines=summary_lines, sweeping=True, writes_traces=True,
    options=(Option("runs", "count", "monte-carlo: stages drawn (default 200, --quick 16)"), TRAJECTORIES, TOLERANCES,
             Option("sampler", "choice", "monte-carlo: scrambled Sobol' (default) or Latin hypercube, seeded by "
                    "--seed", choices=SAMPLERS),
             Option("spec_rmse_m", "length", "monte-carlo: the yield's RMSE limit (default 0.1um)", flag="--spec-rmse"),
             Option("spec_maxe_m", "length", "monte-carlo: also a MAXE limit for the yield", flag="--spec-maxe"),
             Option("keep_traces", "flag", "monte-carlo: keep every run's trace and write it to --out DIR/traces "
                    "(default: summaries)"))))
