"""Global sensitivity (beyond the paper; ``twin experiment sensitivity``) of the RMSE (or MAXE, m) of one
trajectory to the tolerances of Sec. 2.3-4.1: SALib's Sobol' indices (Saltelli sampling, first-order S1 and
total ST with 95 % confidence intervals, ``samples`` base samples -> samples (d + 2) runs) or Morris elementary
effects (mu*, sigma, ``samples`` trajectories -> samples (d + 1) runs), one noise seed.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from controllers.errors import ConfigError
from twin.experiments.catalog import Context, Experiment, Option, register
from twin.experiments.monte_carlo import TOLERANCES, TRAJECTORIES, count, percentiles, trajectory_names
from twin.experiments.result import ExperimentResult
from twin.params import TwinParams
from twin.sim.scenario import Scenario
from twin.sim.sweep import sweep
from twin.studies.compare import trajectory_for
from twin.studies.tolerances import load_tolerances, unit_overrides
from twin.viz.plots import new_figure

DEFAULT_SAMPLES = {("sobol", False): 64, ("sobol", True): 8, ("morris", False): 20, ("morris", True): 4}
METHODS = ("sobol", "morris")
METRICS = ("rmse", "maxe")
MORRIS_LEVELS = 4
# Morris' sigma is the spread of a parameter's elementary effects over the trajectories: one has no spread; Sobol'
# indices from fewer than 4 base samples have bootstrap intervals of zero width (one or two resamples)
MIN_SAMPLES = {"sobol": 4, "morris": 2}


def run(context: Context, *, method: str = "sobol", samples: int | None = None, trajectories: Any = None,
        metric: str = "rmse", tolerances: str | Path | None = None) -> ExperimentResult:
    if method not in METHODS:
        raise ConfigError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if metric not in METRICS:
        raise ConfigError(f"--metric must be one of {', '.join(METRICS)}, got {metric!r}")
    samples = count("--samples", samples, DEFAULT_SAMPLES[(method, context.quick)], MIN_SAMPLES[method],
                     hint="Morris' sigma is the spread of each effect over the N trajectories" if method == "morris"
                     else "")
    if method == "sobol" and samples & (samples - 1):  # Saltelli's sequence keeps its properties at 2^k only
        below = 1 << (samples.bit_length() - 1)
        raise ConfigError(f"--samples must be a power of 2 for Sobol' indices (Saltelli sampling), got {samples}; "
                          f"give {below} or {2 * below}")
    names = trajectory_names(trajectories)
    if len(names) != 1:
        raise ConfigError(f"sensitivity analyses one trajectory at a time, got {names}")
    try:
        from SALib.analyze import morris as morris_analyze, sobol as sobol_analyze
        from SALib.sample import morris as morris_sample, sobol as sobol_sample
    except ImportError:
        raise ConfigError("sensitivity needs SALib: pip install 'stage-twin[sensitivity]'") from None
    params = TwinParams.default().with_overrides(dict(context.overrides))
    tols = load_tolerances(params, tolerances)
    flat = [t.name for t in tols if t.low == t.high]
    if flat:
        raise ConfigError(f"sensitivity needs intervals of nonzero width; {flat} have none")
    problem = {"num_vars": len(tols), "names": [t.name for t in tols], "bounds": [list(t.bounds) for t in tols]}
    if method == "sobol":
        x = sobol_sample.sample(problem, samples, calc_second_order=False, seed=context.seed)
    else:
        x = morris_sample.sample(problem, samples, num_levels=MORRIS_LEVELS, seed=context.seed)
    traj, duration, window = trajectory_for(names[0], None)
    configs = [Scenario(traj, duration, seed=context.seed, kp=context.kp, transient_s=window,
                        overrides={**context.overrides, **unit_overrides(tols, row, params)}, label=f"sample {i}")
               for i, row in enumerate(x)]
    outcomes = sweep(configs, executor=context.executor, workers=context.workers,
                     progress=context.progress, keep_traces=False)
    failed = [{"sample": i, "error": o.error, "parameters": dict(zip(problem["names"], map(float, x[i])))}
              for i, o in enumerate(outcomes) if not o.ok]
    data: dict[str, Any] = {"method": method, "metric": f"{metric}_m", "trajectory": names[0], "samples": samples,
                            "runs": len(configs), "seed": context.seed, "tolerances": [t.describe() for t in tols],
                            "failed_runs": failed, "indices": None}
    if failed:
        data["note"] = "indices need every run; the failed runs are listed with their parameters"
        return ExperimentResult("sensitivity", data)
    y = np.array([o.summary[f"{metric}_m"] for o in outcomes])
    if method == "sobol":
        si = sobol_analyze.analyze(problem, y, calc_second_order=False, seed=context.seed)
        rows = [{"parameter": n, "S1": float(si["S1"][j]), "S1_conf": float(si["S1_conf"][j]),
                 "ST": float(si["ST"][j]), "ST_conf": float(si["ST_conf"][j])} for j, n in enumerate(problem["names"])]
        rows.sort(key=lambda r: -r["ST"])
    else:
        si = morris_analyze.analyze(problem, x, y, num_levels=MORRIS_LEVELS, seed=context.seed)
        rows = [{"parameter": n, "mu_star": float(si["mu_star"][j]), "mu_star_conf": float(si["mu_star_conf"][j]),
                 "sigma": float(si["sigma"][j])} for j, n in enumerate(problem["names"])]
        rows.sort(key=lambda r: -r["mu_star"])
    data.update({"indices": rows, f"{metric}_m": percentiles(y), "confidence_level": 0.95})
    return ExperimentResult("sensitivity", data)


def summary_lines(result: ExperimentResult) -> list[str]:
    """The indices, ranked, with their confidence intervals."""
    d = result.data
    if d["indices"] is None:
        return [f"{len(d['failed_runs'])} of {d['runs']} runs failed: {d['note']}"]
    key, conf = ("ST", "ST_conf") if d["method"] == "sobol" else ("mu_star", "mu_star_conf")
    lines = [f"{d['method']} indices of {d['metric']} on {d['trajectory']} ({d['runs']} runs), ranked by {key}:"]
    for r in d["indices"]:
        extra = (f"S1 {r['S1']:.3f} +- {r['S1_conf']:.3f}, " if d["method"] == "sobol"
                 else f"sigma {r['sigma'] * 1e9:.3g} nm, ")
        scale = 1.0 if d["method"] == "sobol" else 1e9
        lines.append(f"  {r['parameter']:34s} {extra}{key} {r[key] * scale:.3g} +- {r[conf] * scale:.3g}"
                     + ("" if d["method"] == "sobol" else " nm") + ("" if resolved(r, key, conf) else " (unresolved)"))
    if not all(resolved(r, key, conf) for r in d["indices"]):
        lines.append("unresolved: the 95 % interval is wider than the index itself; give more --samples")
    return lines


def resolved(row: dict, key: str, conf: str) -> bool:
    """An index is resolved when its 95 % confidence half-width is below its own size."""
    return row[conf] < abs(row[key])




def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """The indices as a ranked bar chart with their confidence intervals (none when runs failed)."""
    d = result.data
    if d["indices"] is None:
        return {}
    rows = d["indices"][::-1]  # the most influential at the top
    names = [r["parameter"] for r in rows]
    fig = new_figure(figsize=(9, 0.45 * len(rows) + 1.8))
    ax = fig.subplots()
    y = np.arange(len(rows))
    if d["method"] == "sobol":
        ax.barh(y + 0.2, [r["ST"] for r in rows], 0.4, xerr=[r["ST_conf"] for r in rows], label="total ST")
        ax.barh(y - 0.2, [r["S1"] for r in rows], 0.4, xerr=[r["S1_conf"] for r in rows], label="first-order S1")
        ax.set_xlabel("Sobol' index (95 % confidence)")
    else:
        ax.barh(y + 0.2, [r["mu_star"] * 1e9 for r in rows], 0.4, xerr=[r["mu_star_conf"] * 1e9 for r in rows],
                label="mu*")
        ax.barh(y - 0.2, [r["sigma"] * 1e9 for r in rows], 0.4, label="sigma")
        ax.set_xlabel(f"Morris elementary effect on {d['metric']} (nm, 95 % confidence)")
    ax.set_yticks(y, names)
    ax.legend()
    ax.grid(alpha=0.3, axis="x")
    ax.set_title(f"{d['method']} sensitivity of {d['metric']} on {d['trajectory']}, {d['runs']} runs")
    return {"sensitivity": fig}


EXPERIMENT = register(Experiment(
    "sensitivity", "Global sensitivity of RMSE (or MAXE) to the tolerances of Sec. 2.3-4.1: Sobol' S1/ST or Morris "
    "mu*/sigma", run, order=110, draw=draw, summary_lines=summary_lines, sweeping=True,
    options=(Option("samples", "count", "sensitivity: base samples (sobol: N (d + 2) runs, default 64, --quick 8; "
                    "morris: trajectories, N (d + 1) runs, default 20, --quick 4)"), TRAJECTORIES, TOLERANCES,
             Option("method", "choice", "sensitivity: indices (default sobol)", choices=METHODS),
             Option("metric", "choice", "sensitivity: of RMSE (default) or MAXE", choices=METRICS))))
