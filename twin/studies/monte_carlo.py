"""Studies of many stages: Monte Carlo tolerance analysis and global sensitivity (``twin experiment monte-carlo``,
``twin experiment sensitivity``).

Each run is one stage drawn from ``assets/tolerances.toml`` (``twin.studies.tolerances``: the plant and its
electronics vary, the controller keeps its nominal model). Runs go through ``twin.sweep`` with summaries only
(metrics, drawn parameters, events) unless ``keep_traces``, so memory stays flat in the number of runs.

- monte-carlo: ``runs`` stages (scrambled Sobol' or Latin hypercube, seeded by ``seed``; each stage has its own
  noise seed) on each trajectory preset (``twin.studies.compare.PRESETS``; the metrics window as there).
  Percentiles p5/p50/p95 of RMSE and MAXE per trajectory; the yield is the fraction of stages whose every run
  finished with RMSE <= ``spec_rmse_m`` (and MAXE <= ``spec_maxe_m`` if given). A failed (diverged) run counts
  against the yield and is listed with its parameters. ``influence`` ranks the parameters by the Spearman
  rank correlation of their deviation from nominal, |x - x0|, with the RMSE: the controller is matched to the
  nominal stage, so a part off either way costs accuracy (the value itself correlates with ~0).
- sensitivity: SALib's Sobol' indices (Saltelli sampling, first-order S1 and total ST with 95 % confidence
  intervals, ``samples`` base samples -> samples (d + 2) runs) or Morris elementary effects (mu*, sigma,
  ``samples`` trajectories -> samples (d + 1) runs) of the RMSE (or MAXE) of one trajectory, one noise seed.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from controllers.errors import ConfigError
from twin.params import TwinParams
from twin.sim.scenario import Scenario
from twin.sim.sweep import sweep
from twin.studies.compare import PRESETS, trajectory_for
from twin.studies.result import ExperimentResult
from twin.studies.tolerances import draw, load_tolerances, unit_overrides

MAX_RUNS = 100_000
DEFAULT_RUNS = {False: 200, True: 16}  # by quick
DEFAULT_SAMPLES = {("sobol", False): 64, ("sobol", True): 8, ("morris", False): 20, ("morris", True): 4}
SPEC_RMSE_M = 0.1e-6  # the example spec: 0.1 um RMSE
METHODS = ("sobol", "morris")
METRICS = ("rmse", "maxe")
MORRIS_LEVELS = 4
# Morris' sigma is the spread of a parameter's elementary effects over the trajectories: one has no spread
MIN_SAMPLES = {"sobol": 1, "morris": 2}


def _count(name: str, value: Any, default: int, low: int = 1, hint: str = "") -> int:
    value = default if value is None else value
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= MAX_RUNS:
        raise ConfigError(f"{name} must be an integer in [{low}, {MAX_RUNS}], got {value!r}"
                          + (f"; {hint}" if hint else ""))
    return int(value)


def _trajectories(names: Any) -> list[str]:
    names = list(names or ["sine"])
    for name in names:
        if name not in PRESETS:
            raise ConfigError(f"--trajectory must be one of {', '.join(PRESETS)}, got {name!r}")
    if len(set(names)) != len(names):
        raise ConfigError(f"--trajectory names a preset twice: {names}")
    return names


def _spec(name: str, value: float | None) -> float | None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be a finite length > 0, got {value!r}")
    return value


def _percentiles(values: np.ndarray) -> dict[str, float] | None:
    if values.size == 0:
        return None
    p5, p50, p95 = np.percentile(values, [5, 50, 95])
    return {"p5": float(p5), "p50": float(p50), "p95": float(p95)}


def monte_carlo(*, runs: int | None = None, trajectories: Any = None, tolerances: str | Path | None = None,
                seed: int = 0, sampler: str = "sobol", spec_rmse_m: float | None = SPEC_RMSE_M,
                spec_maxe_m: float | None = None, keep_traces: bool = False, quick: bool = False,
                overrides: dict | None = None, kp: float | None = None, **options: Any) -> ExperimentResult:
    """Monte Carlo tolerance analysis: stages drawn from the tolerances of Sec. 2.3-4.1, RMSE/MAXE percentiles, yield."""
    runs = _count("--runs", runs, DEFAULT_RUNS[quick])
    names = _trajectories(trajectories)
    spec_rmse_m, spec_maxe_m = _spec("--spec-rmse", spec_rmse_m), _spec("--spec-maxe", spec_maxe_m)
    params = TwinParams.default().with_overrides(overrides or {})
    tols = load_tolerances(params, tolerances)
    values = draw(tols, runs, seed=seed, sampler=sampler)
    noise_seeds = np.random.default_rng(seed).integers(0, 2 ** 31 - 1, size=runs)
    unit_ov = [{**(overrides or {}), **unit_overrides(tols, row, params)} for row in values]
    configs = []
    for name in names:
        traj, duration, window = trajectory_for(name, None)
        configs += [Scenario(traj, duration, seed=int(noise_seeds[i]), kp=kp, transient_s=window,
                             overrides=unit_ov[i], label=f"unit {i} {name}") for i in range(runs)]
    outcomes = sweep(configs, executor=options.get("executor"), workers=options.get("workers"),
                     progress=options.get("progress"), keep_traces=keep_traces)
    result = ExperimentResult("monte-carlo", {})
    units = [{"unit": i, "noise_seed": int(noise_seeds[i]),
              "parameters": {t.name: float(v) for t, v in zip(tols, values[i])}, "results": {}} for i in range(runs)]
    failed, passing = [], np.ones(runs, dtype=bool)
    rmse_p, maxe_p, yields, influence = {}, {}, {}, {}
    for k, name in enumerate(names):
        rmse, maxe = np.full(runs, np.nan), np.full(runs, np.nan)
        for i in range(runs):
            out = outcomes[k * runs + i]
            if out.ok:
                s = out.summary
                rmse[i], maxe[i] = s["rmse_m"], s["maxe_m"]
                units[i]["results"][name] = {"rmse_m": s["rmse_m"], "maxe_m": s["maxe_m"], "events": s["events"]}
                if keep_traces:
                    result.keep(out.config.label, out.result)
            else:
                units[i]["results"][name] = {"error": out.error}
                failed.append({"unit": i, "trajectory": name, "error": out.error, "parameters": units[i]["parameters"]})
        ok = np.isfinite(rmse)
        good = ok & (rmse <= (spec_rmse_m or math.inf)) & (maxe <= (spec_maxe_m or math.inf))
        passing &= good
        rmse_p[name], maxe_p[name] = _percentiles(rmse[ok]), _percentiles(maxe[ok])
        yields[name] = float(good.mean())
        influence[name] = _influence(tols, values[ok], rmse[ok])
    result.data.update({
        "runs": runs, "trajectories": names, "sampler": sampler, "seed": seed,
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
    return sorted(rows, key=lambda r: -r["spearman_rho_deviation"])


def sensitivity(*, method: str = "sobol", samples: int | None = None, trajectories: Any = None,
                metric: str = "rmse", tolerances: str | Path | None = None, seed: int = 0, quick: bool = False,
                overrides: dict | None = None, kp: float | None = None, **options: Any) -> ExperimentResult:
    """Global sensitivity of RMSE (or MAXE) to the tolerances of Sec. 2.3-4.1: Sobol' S1/ST or Morris mu*/sigma."""
    if method not in METHODS:
        raise ConfigError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if metric not in METRICS:
        raise ConfigError(f"--metric must be one of {', '.join(METRICS)}, got {metric!r}")
    samples = _count("--samples", samples, DEFAULT_SAMPLES[(method, quick)], MIN_SAMPLES[method],
                     hint="Morris' sigma is the spread of each effect over the N trajectories" if method == "morris"
                     else "")
    names = _trajectories(trajectories)
    if len(names) != 1:
        raise ConfigError(f"sensitivity analyses one trajectory at a time, got {names}")
    try:
        from SALib.analyze import morris as morris_analyze, sobol as sobol_analyze
        from SALib.sample import morris as morris_sample, sobol as sobol_sample
    except ImportError:
        raise ConfigError("sensitivity needs SALib: pip install 'stage-twin[sensitivity]'") from None
    params = TwinParams.default().with_overrides(overrides or {})
    tols = load_tolerances(params, tolerances)
    flat = [t.name for t in tols if t.low == t.high]
    if flat:
        raise ConfigError(f"sensitivity needs intervals of nonzero width; {flat} have none")
    problem = {"num_vars": len(tols), "names": [t.name for t in tols], "bounds": [list(t.bounds) for t in tols]}
    if method == "sobol":
        x = sobol_sample.sample(problem, samples, calc_second_order=False, seed=seed)
    else:
        x = morris_sample.sample(problem, samples, num_levels=MORRIS_LEVELS, seed=seed)
    traj, duration, window = trajectory_for(names[0], None)
    configs = [Scenario(traj, duration, seed=seed, kp=kp, transient_s=window,
                        overrides={**(overrides or {}), **unit_overrides(tols, row, params)}, label=f"sample {i}")
               for i, row in enumerate(x)]
    outcomes = sweep(configs, executor=options.get("executor"), workers=options.get("workers"),
                     progress=options.get("progress"), keep_traces=False)
    failed = [{"sample": i, "error": o.error, "parameters": dict(zip(problem["names"], map(float, x[i])))}
              for i, o in enumerate(outcomes) if not o.ok]
    data: dict[str, Any] = {"method": method, "metric": f"{metric}_m", "trajectory": names[0], "samples": samples,
                            "runs": len(configs), "seed": seed, "tolerances": [t.describe() for t in tols],
                            "failed_runs": failed, "indices": None}
    if failed:
        data["note"] = "indices need every run; the failed runs are listed with their parameters"
        return ExperimentResult("sensitivity", data)
    y = np.array([o.summary[f"{metric}_m"] for o in outcomes])
    if method == "sobol":
        si = sobol_analyze.analyze(problem, y, calc_second_order=False, seed=seed)
        rows = [{"parameter": n, "S1": float(si["S1"][j]), "S1_conf": float(si["S1_conf"][j]),
                 "ST": float(si["ST"][j]), "ST_conf": float(si["ST_conf"][j])} for j, n in enumerate(problem["names"])]
        rows.sort(key=lambda r: -r["ST"])
    else:
        si = morris_analyze.analyze(problem, x, y, num_levels=MORRIS_LEVELS, seed=seed)
        rows = [{"parameter": n, "mu_star": float(si["mu_star"][j]), "mu_star_conf": float(si["mu_star_conf"][j]),
                 "sigma": float(si["sigma"][j])} for j, n in enumerate(problem["names"])]
        rows.sort(key=lambda r: -r["mu_star"])
    data.update({"indices": rows, f"{metric}_m": _percentiles(y), "confidence_level": 0.95})
    return ExperimentResult("sensitivity", data)


def summary_lines(result: ExperimentResult) -> list[str]:
    """Human-readable lines of a monte-carlo or sensitivity result."""
    d = result.data
    if result.name == "monte-carlo":
        lines = [f"{d['runs']} stages, yield {100 * d['yield']:.1f} % (RMSE <= {_um(d['spec']['rmse_m'])}"
                 + (f", MAXE <= {_um(d['spec']['maxe_m'])}" if d["spec"]["maxe_m"] else "")
                 + f"), {len(d['failed_runs'])} failed runs"]
        for name in d["trajectories"]:
            r, m = d["rmse_m"][name], d["maxe_m"][name]
            top = d["influence"][name][0] if d["influence"][name] else None
            lines.append(f"{name}: RMSE p5/p50/p95 " + ("-" if r is None else "/".join(_um(r[k]) for k in r))
                         + ", MAXE " + ("-" if m is None else "/".join(_um(m[k]) for k in m))
                         + (f"; most influential {top['parameter']} (rho of |deviation| {top['spearman_rho_deviation']:+.2f})"
                            if top else ""))
        lines += [f"failed: unit {f['unit']} {f['trajectory']}: {f['error']}" for f in d["failed_runs"][:10]]
        return lines
    if d["indices"] is None:
        return [f"{len(d['failed_runs'])} of {d['runs']} runs failed: {d['note']}"]
    key, conf = ("ST", "ST_conf") if d["method"] == "sobol" else ("mu_star", "mu_star_conf")
    lines = [f"{d['method']} indices of {d['metric']} on {d['trajectory']} ({d['runs']} runs), ranked by {key}:"]
    for r in d["indices"]:
        extra = (f"S1 {r['S1']:.3f} +- {r['S1_conf']:.3f}, " if d["method"] == "sobol"
                 else f"sigma {r['sigma'] * 1e9:.3g} nm, ")
        scale = 1.0 if d["method"] == "sobol" else 1e9
        lines.append(f"  {r['parameter']:34s} {extra}{key} {r[key] * scale:.3g} +- {r[conf] * scale:.3g}"
                     + ("" if d["method"] == "sobol" else " nm"))
    return lines


def _um(v: float | None) -> str:
    return "-" if v is None else f"{v * 1e6:.4g} um"


def write_study(result: ExperimentResult, out_dir: Path, *, svg: bool = False) -> list[Path]:
    """``NAME.json``, ``NAME.md``, the figures and, if traces were kept, ``traces/*.npz``; returns the files."""
    from twin.studies.tolerance_figures import draw_study
    from twin.version import provenance
    from twin.viz.plots import save_figure
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{result.name}.json", out_dir / f"{result.name}.md"]
    paths[0].write_text(json.dumps({"provenance": provenance(), **result.data}, indent=1))
    paths[1].write_text("\n".join([f"## {result.name}", ""] + summary_lines(result)) + "\n")
    for stem, fig in draw_study(result).items():
        paths += [save_figure(fig, out_dir / f"{stem}{suffix}") for suffix in ([".png", ".svg"] if svg else [".png"])]
    if result.traces:
        (out_dir / "traces").mkdir(exist_ok=True)
        for label, trace in result.traces.items():
            path = out_dir / "traces" / (label.replace(" ", "_") + ".npz")
            trace.save(path, result.settings[label])
            paths.append(path)
    return paths
