"""The report's 90 % prediction intervals: for each metric (m) of every row the report compares or predicts,
``K_p90`` = [lo, hi] of what a single measurement like the paper's would show, with its three sources apart:
``K_p90_params`` (the calibration's uncertainty: the metric over draws of the calibrated unknowns),
``K_p90_runs`` (the run-to-run spread at the calibrated values: the DAC1 code phases, which a single run samples
once) and ``K_p90_misfit`` (how far the paper's numbers lie from the twin's: the likelihood's misfit, exp(eps)
with each draw's sigma, at the calibrated values). ``K_p90`` pools every draw's code phases, each times its
draw's exp(eps) (the mixture of all three); a metric that is not taken over code phases (one run per row:
random path, ablation, phase lag, the resolution's heights) has its parameter interval times the misfit, and
``K_p90_runs`` null; a posterior without a misfit (an older calibration) leaves it out. Every interval is
distribution-free (``uncertainty.interval``). Then the validation set's coverage (targets inside their
``K_p90``) and sharpness (median width / the twin's value).
"""
from __future__ import annotations

import sys
import tempfile
import time
from concurrent.futures import Executor
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controllers.errors import ConfigError
import twin.experiments.catalog as registry
from twin.experiments.catalog import VALIDATED, Context
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import table
from twin.progress import Progress
from twin.studies import uncertainty

EXPERIMENTS = ("table1", "step", "resolution", "gain-sweep", "random-path", "ablation", "phase-lag")
METRICS = ("rmse_m", "maxe_m", "error_band_m", "resolution_m", "rmse_standstill_m", "rmse_transition_m")
# one draw of EXPERIMENTS on 2 idle cores, measured: full length 20 draws in 4912 s (2026-12-17), --quick 20 in
# 378 s (2026-12-18)
SECONDS_PER_DRAW = {False: 246.0, True: 19.0}
FLOAT_ENDS = 1e-9  # relative: floating-point noise of a count (1e-11 seen), far below a count (10 nm of 50)
DEFAULT_DRAWS = 20  # the fewest (19) plus one: the 90 % interval is then [x_(1), x_(20)] with coverage 19/21


def help_text() -> str:
    return (f"add 90 %% prediction intervals from N draws of the calibration's uncertainty (default {DEFAULT_DRAWS}, "
            f"at least {uncertainty.min_draws()}): each draw runs table1, step, resolution, gain-sweep, random-path, "
            f"ablation and phase-lag again, about {SECONDS_PER_DRAW[False] / 60:.0f} min per draw on 2 cores "
            f"(--quick: {SECONDS_PER_DRAW[True]:.0f} s), so {DEFAULT_DRAWS} draws add about "
            f"{DEFAULT_DRAWS * SECONDS_PER_DRAW[False] / 3600:.1f} h (--quick: "
            f"{DEFAULT_DRAWS * SECONDS_PER_DRAW[True] / 60:.0f} min)")


def names() -> list[str]:
    """The experiments of ``EXPERIMENTS`` that the report runs, in its order."""
    return [n for n in registry.report_order() if n in EXPERIMENTS]


def run_draws(posterior: uncertainty.Posterior, n: int, *, quick: bool, seed: int, overrides: dict[str, Any],
              executor: Executor | None, workers: int | None, progress_enabled: bool,
              only: dict[str, dict[str, Any]] | None = None
              ) -> tuple[list[dict[str, ExperimentResult]], int, list[float]]:
    """Every experiment of ``names()`` (or of ``only``: name -> the experiment's options) at each of ``n`` draws of ``posterior`` (the user's ``overrides`` win
    over a draw: a value set by hand is not uncertain), through the sweep executor; progress and ETA on
    stderr. A draw whose closed loop diverges is rejected and replaced: the paper ran every one of these loops
    on the stage, so such a parameter set contradicts its data (the posterior of the quick fit set, whose
    loops are the Kp 15 ones, reaches N below ~120 1/s, where the Kp 175 coil-only loop is unstable, D12).
    Returns the results, the number rejected and each kept draw's misfit scale (``uncertainty.MISFIT``; empty
    for a posterior without one)."""
    if n < uncertainty.min_draws():
        raise ConfigError(f"--draws {n}: a 90 % interval needs at least {uncertainty.min_draws()} draws")
    experiments = registry.catalog()
    todo = only if only is not None else {name: {} for name in names()}
    out: list[dict[str, ExperimentResult]] = []
    misfit: list[float | None] = []
    rejected, start = 0, time.monotonic()
    with tempfile.TemporaryDirectory(prefix="twin-draws-") as tmp:  # the drawn half-gaps' force tables
        for values in posterior.draws(4 * n, seed):
            d = len(out) + 1
            ov = {**uncertainty.overrides(values, Path(tmp)), **overrides}
            try:
                results = {}
                for name in todo:
                    exp = experiments[name]
                    context = Context(quick=quick, overrides={k: v for k, v in ov.items() if k not in exp.fixed},
                                      seed=seed, executor=executor, workers=workers, progress=Progress(
                                          f"uncertainty draw {d}/{n} {name}", enabled=progress_enabled))
                    results[name] = exp(context, **todo[name])
            except ConfigError as exc:
                if not uncertainty.diverged(exc):
                    raise
                rejected += 1
                continue
            out.append(results)
            misfit.append(values.get(uncertainty.MISFIT))
            if progress_enabled:
                elapsed = time.monotonic() - start
                print(f"uncertainty: {d}/{n} draws ({rejected} rejected: diverged), {elapsed:.0f} s, ETA "
                      f"{elapsed / d * (n - d) / 60:.1f} min", file=sys.stderr, flush=True)
            if len(out) == n:
                return out, rejected, (misfit if None not in misfit else [])
    raise ConfigError(f"{rejected} of {4 * n} draws diverged: the posterior lies mostly where the loops are unstable")


def attach(nominal: dict[str, ExperimentResult], draws: list[dict[str, ExperimentResult]],
           misfit: Sequence[float] = (), seed: int = 0) -> None:
    """Write ``K_p90``, ``K_p90_params``, ``K_p90_runs`` and ``K_p90_misfit`` beside each metric K of the
    ``nominal`` results' rows. ``misfit`` is each draw's misfit scale sigma (ln; () for a posterior without one):
    the paper's number is the twin's times exp(eps), eps ~ N(0, sigma^2) drawn once per draw and metric (the
    likelihood's own model of the fit set, ``twin.studies.surrogate``; seeded by ``seed``), so ``K_p90`` pools
    every draw's code phases times its exp(eps) and ``K_p90_misfit`` is the twin's value times them alone."""
    rng = np.random.default_rng(seed)
    for name, result in nominal.items():
        for i, row in enumerate(result.data["rows"]):
            for key in METRICS:
                if not isinstance(row.get(key), float):
                    continue
                values = [d[name].data["rows"][i][key] for d in draws]
                factor = np.exp(np.asarray(misfit) * rng.standard_normal(len(misfit))) if len(misfit) else None
                if any(v is None for v in values):  # unresolved at some draw: beyond the grid, no interval
                    for suffix in ("", "_params", "_runs", "_misfit"):
                        row[f"{key}_p90{suffix}"] = None
                    continue
                runs = result.phase_values.get((i, key))
                scale = factor if factor is not None else np.ones(len(draws))
                pooled = [v * f for d, f in zip(draws, scale) for v in d[name].phase_values.get((i, key), [])]
                row[f"{key}_p90_params"] = uncertainty.interval(values)
                row[f"{key}_p90_runs"] = (uncertainty.interval(runs)
                                          if runs and len(runs) >= uncertainty.min_draws() else None)
                row[f"{key}_p90_misfit"] = (uncertainty.interval(row[key] * factor) if factor is not None
                                            else None)
                row[f"{key}_p90"] = (uncertainty.interval(pooled) if pooled
                                     else uncertainty.interval(np.asarray(values) * scale))


def inside(value: float, p90: list[float]) -> bool:
    """Whether ``value`` lies in the interval [lo, hi]; the ends are taken to the last few bits, because a step
    band or a resolution is a number of encoder counts computed in floating point (50 nm came out as
    50.00000000057 nm) and the paper's value sits exactly on such a count."""
    lo, hi = p90
    return value >= lo - FLOAT_ENDS * abs(lo) and value <= hi + FLOAT_ENDS * abs(hi)


def compared(results: dict[str, Any]) -> list[dict[str, Any]]:
    """Every metric with a visible paper value and an interval: experiment, row, key, set, twin, paper,
    intervals, inside."""
    out = []
    experiments = registry.catalog()
    for name in names():
        data = results.get(name)
        role = experiments[name].role
        for i, row in enumerate(data["rows"] if data else []):
            for key in METRICS:
                paper, p90 = row.get(f"paper_{key}"), row.get(f"{key}_p90")
                if paper is None or p90 is None:
                    continue
                out.append({"experiment": name, "row": i, "key": key, "set": role(row) if role else None,
                            "twin": row[key], "paper": paper, "p90": p90, "p90_params": row[f"{key}_p90_params"],
                            "p90_runs": row[f"{key}_p90_runs"], "p90_misfit": row.get(f"{key}_p90_misfit"),
                            "inside": inside(paper, p90)})
    return out


def check(results: dict[str, Any]) -> dict[str, Any]:
    """The validation set's coverage (targets inside their 90 % interval) and sharpness (median of the interval's
    width over the twin's value)."""
    val = [c for c in compared(results) if c["set"] == VALIDATED]
    widths = [(c["p90"][1] - c["p90"][0]) / c["twin"] for c in val]
    return {"validation_inside": sum(c["inside"] for c in val), "validation_targets": len(val),
            "median_relative_width": float(np.median(widths)) if widths else None}


def _label(c: dict[str, Any], results: dict[str, Any]) -> str:
    row = results[c["experiment"]]["rows"][c["row"]]
    where = (f"{row['amplitude_m'] * 1e3:g} mm {row['frequency_hz']:g} Hz" if "amplitude_m" in row else "")
    config = ("coil+ecoil" if row.get("ecoil") else "coil") if "ecoil" in row else (
        f"force-to-current {'on' if row.get('force_to_current') else 'off'}")
    return f"{c['experiment']} {where} {config} {c['key'].removesuffix('_m')}".replace("  ", " ")


def _nm(pair: list[float] | None) -> str:
    return "-" if pair is None else f"{pair[0] * 1e9:.4g}-{pair[1] * 1e9:.4g}"


def render(results: dict[str, Any]) -> list[str]:
    """The report section: availability, coverage and sharpness, and the compared metrics with their intervals."""
    info = results.get("uncertainty")
    if info is None:
        return ["Not computed: `twin reproduce --uncertainty [--draws N]` adds them (see `--help` for the time).", ""]
    if not info["available"]:
        return [f"Intervals unavailable: {info['reason']}.", ""]
    cov = info["check"]
    width = cov["median_relative_width"]
    out = [f"{info['draws']} draws of the calibration's uncertainty ({info['method']}: "
           f"{info['rejected_diverged']} rejected), "
           f"{'quick' if results.get('quick') else 'full-length'} experiments, {info['elapsed_s']:.0f} s. "
           f"p90 pools every draw's DAC1 code phases (what a single run like the paper's shows)"
           + (", each draw times its misfit exp(eps), eps ~ N(0, sigma^2) with the draw's sigma (how far the "
              "paper's numbers fall from the twin's, as the fit set shows)" if info.get("misfit") else "")
           + "; params: the metric over the draws; runs: its code phases at the calibrated values"
           + ("; misfit: the twin's value times the draws' exp(eps) alone" if info.get("misfit") else "")
           + ". Validation coverage: "
           f"{cov['validation_inside']} of {cov['validation_targets']} targets inside their 90 % interval; "
           f"sharpness: median relative width " + ("-" if width is None else f"{width:.2f}") + ".", ""]
    rows = [[_label(c, results), c["set"] or "", f"{c['twin'] * 1e9:.4g}", _nm(c["p90"]), _nm(c["p90_params"]),
             _nm(c["p90_runs"]), _nm(c["p90_misfit"]), f"{c['paper'] * 1e9:.4g}",
             "inside" if c["inside"] else "**outside**"] for c in compared(results)]
    return out + table(["metric", "set", "twin (nm)", "p90 (nm)", "p90 params", "p90 runs", "p90 misfit",
                        "paper (nm)", "paper in p90"], rows) + [
        "Every metric of these experiments' rows has its intervals in results.json (`K_p90`, `K_p90_params`, "
        "`K_p90_runs`, `K_p90_misfit`), the withheld ones included.", ""]


def uncertainty_pass(results: dict[str, Any], nominal: dict[str, ExperimentResult], n: int, *, quick: bool, seed: int,
                     overrides: dict[str, Any], executor: Executor | None, workers: int | None,
                     progress_enabled: bool) -> dict[str, Any]:
    """Run the draws and attach the intervals to ``nominal`` (whose data are ``results``' entries); returns
    results.json's "uncertainty" entry with the validation check (a calibration file without a posterior:
    unavailable, and why)."""
    posterior = uncertainty.load()
    if posterior is None:
        return {"available": False, "reason": "calibration.json holds no uncertainty (an older calibration; "
                                              "`twin calibrate --uncertainty-only` adds it)"}
    start = time.monotonic()
    draws, rejected, misfit = run_draws(posterior, n, quick=quick, seed=seed, overrides=overrides,
                                        executor=executor, workers=workers, progress_enabled=progress_enabled)
    attach(nominal, draws, misfit, seed)
    return {"available": True, "draws": n, "rejected_diverged": rejected,
            "method": posterior.method + ", diverging loops rejected",
            "keys": list(posterior.keys),
            "uniform": [{"key": k, "low": lo, "high": hi} for k, lo, hi in posterior.uniform],
            "misfit": bool(misfit), "elapsed_s": time.monotonic() - start, "check": check(results)}
