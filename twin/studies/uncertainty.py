"""How well the fit set determines the calibrated unknowns, and the 90 % intervals that follow from it.

Everything is in ln(value) space of the unknowns and in the fit set's log-ratio residuals r = ln(twin / paper)
(dimensionless) of the quick experiments (``calibration.fit_targets(quick=True)``). The posterior is built in
three steps, each on the evaluations of the one before:

1. **Laplace** (Gauss-Newton): r at the calibrated values and one forward step of each unknown give the
   Jacobian J; the residual scale is the fit set's own, s^2 = RSS / (n - p); the covariance is
   (J^T J / s^2 + P)^-1, P the precision of a weak Gaussian stand-in for the bounds. Forward steps of 0.1-0.4
   in ln(value): the residuals are quantization-limited (a MAXE moves by an encoder count, 1-3 % of the fit
   set's MAXE), so a step must move the smooth targets by several counts to be a slope and not the
   quantization's noise (docs/design.md, Calibration protocol: uncertainty).
2. **N's profile**: the fit set's cost in the derivative filter N is far from a parabola (at full length
   0.0142, 0.0164, 0.0244, 0.0653 at N = 300, 200, 150, 100), so N's likelihood is evaluated at
   ``PROFILE_NODES`` with the others at their Laplace mean given N, and interpolated by a monotone cubic (PCHIP)
   in ln N; a node whose loop diverges has likelihood 0.
3. **The surrogate's posterior** (``twin.studies.surrogate``), the one the draws and the check use: a quadratic
   in ln(values) per target, fitted to the evaluations of 1 and 2, ``DESIGN_DRAWS`` draws of their posterior
   widened (``tempered``) and ``ROUNDS`` of ``ROUND_DRAWS`` draws of the surrogate's own posterior, each round
   fitted again, so the last evaluations lie where the posterior is. Its likelihood carries the surrogate's own
   error per target and the misfit scale marginalized; it is sampled by importance sampling and
   ``SAMPLES_STORED`` equally weighted rows are kept. Why: the Laplace's simulation check failed (0.78 of its
   expected 0.87 over 40 synthetic stages): the wires' stiffness and damping act on the 1 Hz rows through a
   V (the error grows with the plant/model mismatch either way), of which a forward step sees one arm, and the
   unknowns lie on a thin ridge (N against the damping and the stiffness), which one slope per unknown cannot
   follow. Why not MCMC on the twin: a quick fit-set evaluation takes about 3.5 s on 2 cores (2026-12-18), so
   an MCMC's thousands of evaluations are hours; 108 evaluations are 5-6 minutes.

The paper's data enter in the quick fit set's terms (``data_of``): the calibration fits the full-length
experiments, so the likelihood is taken at the offset r_quick - r_full that the calibrated values show.

``estimate`` stores the posterior under "uncertainty" in calibration.json (``twin calibrate --uncertainty-only``
re-runs it on the file's values); ``load`` returns it, or None for an older file; ``interval`` is the
distribution-free 90 % interval of exchangeable draws (order statistics), which needs at least ``min_draws()``;
``simulation_check`` draws synthetic true stages from it and counts how often the intervals hold them.
"""
from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from scipy import interpolate

from controllers.errors import ConfigError
from twin import resources
from twin.params import TwinParams
from twin.studies import calibration, surrogate

COVERAGE = 0.90
HALF_GAP = "half_gap_fraction"  # the force table's push/pull half-gap: a table file (D7), not a parameter key
KNEE = "coil.asymmetry_knee_A"
FLOOR = "environment.floor_accel_rms_m_per_s2"
# a draw's misfit scale sigma (ln): not a parameter of the twin but of how the paper's numbers scatter about
# it, which the prediction intervals carry (twin.report.intervals)
MISFIT = "misfit_sd_log"


@dataclass(frozen=True)
class Unknown:
    """A calibrated unknown: its key (a dotted parameter, or ``HALF_GAP``), its bounds in its own unit, and the
    forward-difference step of the Jacobian in ln(value)."""

    key: str
    low: float
    high: float
    step_log: float


UNKNOWNS = (
    Unknown("control.derivative_filter_per_s", *calibration.BOUNDS["control.derivative_filter_per_s"], 0.3),
    Unknown("mechanics.wire_hysteresis_N", *calibration.BOUNDS["mechanics.wire_hysteresis_N"], 0.4),
    # the ablation's RMSE without the block is about proportional to the half-gap: 10 % is 10 % on that target
    Unknown(HALF_GAP, *calibration.HALF_GAP_BOUNDS, 0.1),
    Unknown(KNEE, *calibration.BOUNDS[KNEE], 0.4),  # the knee grid's 2 -> 3 mA
    # 20 N/m of plant/model mismatch triples the 0.5 mm 1 Hz error (docs/design.md, D12): 0.2 is 8 N/m
    Unknown("mechanics.wire_stiffness_N_per_m", *calibration.BOUNDS["mechanics.wire_stiffness_N_per_m"], 0.2),
    Unknown("mechanics.damping_N_s_per_m", *calibration.BOUNDS["mechanics.damping_N_s_per_m"], 0.1),
)
# targets made of heights of a grid (10, 20, 30, 40, 50, 70, ... nm): over the quick experiments' 4 code
# phases their ln-ratio is a step function of the unknowns (jumps of a quarter of ln 2 or ln 1.4), whose finite
# difference is 0 or a jump over the step, never a slope; they stay out of J and of s^2 (a jump of 0.69 over a
# step of 0.1 read as a slope of 6.9 pinned the half-gap to 1 % in the first estimate)
DISCRETE_TARGETS = tuple(calibration.resolution_target(ecoil) for ecoil in (False, True))
# the bounds' stand-in prior: sd half the ln-width of [max(low, high / PRIOR_SPAN), high] (a zero low bound has
# no logarithm); weak next to any target that sees the unknown
PRIOR_SPAN = 100.0
PROFILED = "control.derivative_filter_per_s"  # N (module docstring)
PROFILE_NODES = (*calibration.N_GRID, 400.0, 600.0)  # 1/s: the calibration's N grid, then up to its bound
PROFILE_FINE = 2001  # points in ln N of the interpolated likelihood, for the draws' inverse CDF
# the surrogate's design (module docstring): draws of the Laplace-and-profile posterior tempered by DESIGN_TEMPER
# (its variance times 4, N's ln-likelihood over 4: twice as wide, so the quadratic is fitted beyond where the
# posterior lies), then ROUNDS of ROUND_DRAWS draws of the surrogate's own posterior, each fitted again
DESIGN_DRAWS = 64  # a full quadratic in 6 unknowns has 28 terms: more than twice as many points
DESIGN_TEMPER = 4.0
ROUNDS = 2
ROUND_DRAWS = 16
# an evaluation whose used targets' RSS exceeds this (a typical target 0.35 off in ln, 40 %; the calibrated
# values' is 0.16) lies where no draw goes, and would bend the quadratic where one does: not fitted
FIT_RSS = 2.0
SAMPLES_STORED = 1000  # equally weighted rows of the posterior kept in calibration.json for the draws
METHOD = ("a quadratic surrogate of the quick fit set's ln(twin / paper) over ln(values), fitted to the Laplace's "
          "and the profile's evaluations and a sequential design; its posterior (its own leave-one-out error per "
          "target, the misfit scale marginalized, flat in ln(value) within the bounds and the fitted points' "
          "support) by importance sampling")


def used_targets(names: Sequence[str]) -> np.ndarray:
    """Which of the fit set's targets ``names`` the posterior uses: all but ``DISCRETE_TARGETS`` (a mask)."""
    return np.array([name not in DISCRETE_TARGETS for name in names])


def diverged(exc: ConfigError) -> bool:
    """Whether an evaluation's error is a diverging loop (a stage at the loop's edge), not a mistake to report."""
    return "diverged" in str(exc)


def min_draws(coverage: float = COVERAGE) -> int:
    """The fewest exchangeable draws whose [min, max] covers a new one with probability >= ``coverage``:
    (n - 1) / (n + 1) >= coverage, n >= (1 + coverage) / (1 - coverage) (19 for 90 %)."""
    return math.ceil((1 + coverage) / (1 - coverage) - 1e-9)


def interval(values: Sequence[float], coverage: float = COVERAGE) -> list[float]:
    """[x_(k), x_(n+1-k)] of the sorted ``values``, k = floor((n + 1)(1 - coverage) / 2): a new exchangeable
    value falls inside with probability (n + 1 - 2k) / (n + 1) >= ``coverage``. Fewer than ``min_draws`` values
    are a ConfigError naming the minimum."""
    x = sorted(float(v) for v in values)
    k = math.floor((len(x) + 1) * (1 - coverage) / 2 + 1e-9)
    if k < 1:
        raise ConfigError(f"{len(x)} draws are too few for a {coverage:.0%} interval: at least "
                          f"{min_draws(coverage)} are needed")
    return [x[k - 1], x[len(x) - k]]


def laplace(r0: np.ndarray, jac: np.ndarray, prior_sd: np.ndarray) -> tuple[np.ndarray, float]:
    """Gauss-Newton covariance of the unknowns (ln space) from the residuals ``r0`` (n) at the estimate and
    their Jacobian ``jac`` (n x p), with the residual variance s^2 = RSS / (n - p) and a Gaussian prior of
    ``prior_sd`` (p) about the estimate; returns (covariance, s^2)."""
    n, p = jac.shape
    if n <= p:
        raise ConfigError(f"{n} targets cannot estimate a residual scale for {p} unknowns")
    s2 = float(r0 @ r0) / (n - p)
    precision = jac.T @ jac / s2 + np.diag(1.0 / np.square(prior_sd))
    return np.linalg.inv(precision), s2


@dataclass(frozen=True)
class Posterior:
    """The stored posterior: each unknown's key, estimate, bounds, and the covariance of ln(values)."""

    keys: tuple[str, ...]
    estimate: tuple[float, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    cov_log: tuple[tuple[float, ...], ...]
    # (key, low, high) of the unknowns the fit set leaves flat over a range: drawn uniformly and independently
    uniform: tuple[tuple[str, float, float], ...] = ()
    # (ln N, ln likelihood) at the profile's nodes (module docstring); () for a record without them: N normal too
    profile: tuple[tuple[float, float], ...] = ()
    # equally weighted rows of ln(values) of the surrogate's posterior, and each row's misfit scale sigma (drawn
    # from its posterior given the row and the paper's data); () for a record without them
    samples_log: tuple[tuple[float, ...], ...] = ()
    samples_sigma: tuple[float, ...] = ()

    @property
    def method(self) -> str:
        """How the draws are made, in a phrase for the report."""
        if self.samples_log:
            return "the quadratic surrogate's posterior of the quick fit set in ln(value), importance-sampled"
        return ("Laplace in ln(value)" + (f", {PROFILED} from its profile" if self.profile else "")
                + ", truncated to the bounds")

    def draws(self, n: int, seed: int) -> list[dict[str, float]]:
        """``n`` draws (key -> value), each with its ``uniform`` unknowns' values: rows of ``samples_log``
        (without replacement while there are enough) with their misfit scale under ``MISFIT``, or else N from
        its profile (when there is one) and the rest from the normal in ln space given N, those outside the
        bounds rejected."""
        rng = np.random.default_rng(seed)
        if self.samples_log:
            rows = rng.choice(len(self.samples_log), size=n, replace=n > len(self.samples_log))
            out = [dict(zip(self.keys, map(float, np.exp(self.samples_log[i])))) for i in rows]
            for d, i in zip(out, rows if self.samples_sigma else ()):
                d[MISFIT] = float(self.samples_sigma[i])
        else:
            out = self._normal_draws(n, rng)
        for key, low, high in self.uniform:
            for d, v in zip(out, rng.uniform(low, high, size=len(out))):
                d[key] = float(v)
        return out

    def _normal_draws(self, n: int, rng: np.random.Generator) -> list[dict[str, float]]:
        mean, cov = np.log(self.estimate), np.array(self.cov_log)
        low, high = np.array(self.low), np.array(self.high)
        out: list[dict[str, float]] = []
        for _ in range(1000):
            logs = self._log_draws(mean, cov, max(n, 16), rng)
            values = np.exp(logs)
            inside = values[np.all((values >= low) & (values <= high), axis=1)]
            out += [dict(zip(self.keys, map(float, v))) for v in inside]
            if len(out) >= n:
                return out[:n]
        raise ConfigError("the posterior lies almost wholly outside the bounds: no draws")

    def _log_draws(self, mean: np.ndarray, cov: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` rows of ln(values): the normal, or with a profile N's ln from it and the rest given N."""
        if not self.profile:
            return rng.multivariate_normal(mean, cov, size=n)
        i = self.keys.index(PROFILED)
        grid, cdf = profile_cdf(*zip(*self.profile))
        ln_n = np.interp(rng.uniform(size=n), cdf, grid)
        rest = [j for j in range(len(mean)) if j != i]
        gain, cond_cov = conditional(cov, i)
        logs = np.empty((n, len(mean)))
        logs[:, i] = ln_n
        logs[:, rest] = (mean[rest] + np.outer(ln_n - mean[i], gain)
                         + rng.multivariate_normal(np.zeros(len(rest)), cond_cov, size=n))
        return logs


def conditional(cov: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
    """The normal's other coordinates given coordinate i: (the gain S_ri / S_ii of their mean on x_i - mean_i,
    their covariance S_rr - S_ri S_ir / S_ii)."""
    rest = [j for j in range(len(cov)) if j != i]
    gain = cov[rest, i] / cov[i, i]
    return gain, cov[np.ix_(rest, rest)] - np.outer(gain, cov[i, rest])


def profile_cdf(nodes_log: Sequence[float], log_likelihood: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """(ln N grid, CDF) of the likelihood through the nodes: a monotone cubic (PCHIP) in ln-likelihood between
    them (no overshoot past a node), 0 outside the nodes; a node at -inf (a diverged loop) counts as 50 below the
    highest, e^-50."""
    x = np.asarray(nodes_log, dtype=float)
    ll = np.asarray(log_likelihood, dtype=float)
    ll = np.where(np.isfinite(ll), ll, np.max(ll[np.isfinite(ll)]) - 50.0) - np.max(ll[np.isfinite(ll)])
    grid = np.linspace(x[0], x[-1], PROFILE_FINE)
    density = np.exp(interpolate.PchipInterpolator(x, ll)(grid))
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(grid))])
    return grid, cdf / cdf[-1]


def profile_interval(nodes_log: Sequence[float], log_likelihood: Sequence[float],
                     coverage: float = COVERAGE) -> tuple[float, float]:
    """The equal-tailed ``coverage`` interval of ln N under the profile's likelihood (a flat prior in ln N)."""
    grid, cdf = profile_cdf(nodes_log, log_likelihood)
    lo, hi = np.interp([(1 - coverage) / 2, (1 + coverage) / 2], cdf, grid)
    return float(lo), float(hi)


def profile_log_likelihood(residuals: Sequence[Sequence[float] | None], s2: float) -> list[float]:
    """Each node's -|r|^2 / (2 s^2) for its residuals ``r`` (ln(twin / paper)); -inf for a node whose loop
    diverged (None)."""
    return [-math.inf if r is None else -float(np.sum(np.square(r))) / (2.0 * s2) for r in residuals]


def calibrated_values(report: dict) -> dict[str, float]:
    """Each unknown's calibrated value from a calibration.json ``report`` (a knee the file predates: the
    parameter set's)."""
    values = {**report["values"], HALF_GAP: report["half_gap_fraction"]}
    values.setdefault(KNEE, TwinParams.default().coil.asymmetry_knee_A)
    return {u.key: float(values[u.key]) for u in UNKNOWNS}


def overrides(values: dict[str, float], tmp: Path) -> dict:
    """Parameter overrides for unknowns ``values`` (the half-gap as a force table written into ``tmp``; a draw's
    ``MISFIT`` is no parameter) on top of what the calibration holds."""
    ov = {**calibration.HELD, **{k: v for k, v in values.items() if k not in (HALF_GAP, MISFIT)}}
    if HALF_GAP in values:
        ov["coil.force_table"] = calibration.table_path(values[HALF_GAP], tmp)
    return ov


def residuals(ov: dict) -> tuple[list[str], np.ndarray]:
    """The quick fit set's names and ln(twin / paper) at overrides ``ov``."""
    targets = calibration.fit_targets(ov, quick=True)
    return [name for name, _, _ in targets], np.array([math.log(t / p) for _, t, p in targets])


def jacobian(values: dict[str, float], evaluate: Callable[[dict[str, float]], tuple[list[str], np.ndarray]],
             log: Callable[[str], None]) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(target names, residuals at ``values``, forward-difference Jacobian per unit of ln value), ``evaluate``
    giving the names and residuals at unknowns' values."""
    start = time.monotonic()
    names, r0 = evaluate(values)
    log(f"[{time.monotonic() - start:6.1f} s] residuals at the calibrated values: RSS {r0 @ r0:.4f}")
    columns = []
    for i, u in enumerate(UNKNOWNS, start=1):
        if values[u.key] <= 0:
            raise ConfigError(f"{u.key} = {values[u.key]:g}: the posterior is in ln(value) and needs it positive")
        stepped = {**values, u.key: values[u.key] * math.exp(u.step_log)}
        columns.append((evaluate(stepped)[1] - r0) / u.step_log)
        log(f"[{time.monotonic() - start:6.1f} s] {i}/{len(UNKNOWNS)} {u.key} x exp({u.step_log:g}): "
            f"|dr/dln| {np.linalg.norm(columns[-1]):.3f}; ETA "
            f"{(time.monotonic() - start) / (i + 1) * (len(UNKNOWNS) - i):.0f} s")
    return names, r0, np.array(columns).T


def prior_sd() -> np.ndarray:
    """The bounds' stand-in prior's sd per unknown (ln space)."""
    return np.array([0.5 * math.log(u.high / max(u.low, u.high / PRIOR_SPAN)) for u in UNKNOWNS])


def record(values: dict[str, float], names: list[str], r0: np.ndarray, jac: np.ndarray) -> dict:
    """The JSON record of the posterior (what calibration.json keeps under "uncertainty"); the targets of
    ``DISCRETE_TARGETS`` are kept in it but not used."""
    used = used_targets(names)
    cov, s2 = laplace(r0[used], jac[used], prior_sd())
    sd = np.sqrt(np.diag(cov))
    return {"method": "Laplace (Gauss-Newton) in ln(value) from a forward-difference Jacobian of the quick fit "
                      "set's ln(twin / paper); s^2 = RSS / (n - p); draws truncated to the bounds",
            "keys": [u.key for u in UNKNOWNS], "estimate": [values[u.key] for u in UNKNOWNS],
            "low": [u.low for u in UNKNOWNS], "high": [u.high for u in UNKNOWNS],
            "step_log": [u.step_log for u in UNKNOWNS], "prior_sd_log": list(prior_sd()),
            "residual_sd_log": math.sqrt(s2), "n_targets": int(used.sum()), "n_unknowns": len(UNKNOWNS),
            "not_used": [name for name in names if name in DISCRETE_TARGETS],
            "targets": names, "residuals_log": list(map(float, r0)), "jacobian_log": jac.tolist(),
            "cov_log": cov.tolist(), "sd_log": list(map(float, sd)),
            "correlation": (cov / np.outer(sd, sd)).tolist()}


def profile(rec: dict, evaluate: Callable[[dict[str, float]], tuple[list[str], np.ndarray]],
            log: Callable[[str], None]) -> dict:
    """N's profile for the Laplace record ``rec`` (module docstring): at each node (``PROFILE_NODES`` and the
    calibrated N) the other unknowns at their Laplace mean given that N, within their bounds, and the quick fit
    set's residuals there (``evaluate``), None where the loop diverged; the calibrated N reuses ``rec``'s."""
    keys, i = rec["keys"], rec["keys"].index(PROFILED)
    mean, cov = np.log(rec["estimate"]), np.array(rec["cov_log"])
    gain, _ = conditional(cov, i)
    rest = [j for j in range(len(keys)) if j != i]
    nodes = sorted({*PROFILE_NODES, rec["estimate"][i]})
    at, residuals_log, start = [], [], time.monotonic()
    for count, node in enumerate(nodes, start=1):
        logs = mean[rest] + gain * (math.log(node) - mean[i])
        values = {keys[j]: float(np.clip(math.exp(v), rec["low"][j], rec["high"][j])) for j, v in zip(rest, logs)}
        values[PROFILED] = float(node)
        if node == rec["estimate"][i]:
            r = list(rec["residuals_log"])
        else:
            try:
                r = list(map(float, evaluate(values)[1]))
            except ConfigError as exc:  # the loop's edge: this N has likelihood 0
                if not diverged(exc):
                    raise
                r = None
        at.append(values)
        residuals_log.append(r)
        log(f"[{time.monotonic() - start:6.1f} s] profile {count}/{len(nodes)}: N = {node:g} 1/s, "
            + ("the loop diverged" if r is None else f"RSS {float(np.square(r).sum()):.4f}"))
    return {"key": PROFILED, "nodes": nodes, "at": at, "residuals_log": residuals_log}


def profile_of(rec: dict) -> tuple[tuple[float, float], ...]:
    """(ln N, ln likelihood) of ``rec``'s profile nodes with the record's residual variance, over the targets the
    posterior uses; () without a profile."""
    prof = rec.get("profile")
    if not prof:
        return ()
    used = used_targets(rec["targets"])
    ll = profile_log_likelihood([None if r is None else np.asarray(r)[used] for r in prof["residuals_log"]],
                                rec["residual_sd_log"] ** 2)
    return tuple(zip(map(math.log, prof["nodes"]), ll))


def tempered(post: Posterior, factor: float) -> Posterior:
    """``post`` widened: its covariance times ``factor``, its profile's ln-likelihood over ``factor``."""
    return replace(post, cov_log=tuple(tuple(factor * c for c in row) for row in post.cov_log),
                   profile=tuple((x, ll / factor) for x, ll in post.profile), samples_log=(), samples_sigma=())


def evaluated(points: Sequence[dict[str, float]], evaluate: Callable[[dict[str, float]], tuple[list[str], np.ndarray]],
              log: Callable[[str], None], label: str) -> list[tuple[dict[str, float], list[float]]]:
    """(values, residuals) of each of ``points`` by ``evaluate``, those whose loop diverged left out, with
    progress and ETA on ``log``."""
    out, start = [], time.monotonic()
    for count, values in enumerate(points, start=1):
        try:
            out.append((values, list(map(float, evaluate(values)[1]))))
        except ConfigError as exc:  # the loop's edge: no stage like the paper's, no point of the surrogate
            if not diverged(exc):
                raise
        elapsed = time.monotonic() - start
        log(f"[{elapsed:6.1f} s] {label} {count}/{len(points)} ({count - len(out)} diverged); ETA "
            f"{elapsed / count * (len(points) - count):.0f} s")
    return out


def design(rec: dict, evaluate: Callable[[dict[str, float]], tuple[list[str], np.ndarray]],
           log: Callable[[str], None], seed: int, *, points: int = surrogate.PROPOSAL_POINTS) -> dict:
    """The surrogate's evaluations (module docstring): the Jacobian's 7 and the profile's nodes from ``rec``,
    ``DESIGN_DRAWS`` of the tempered Laplace-and-profile posterior, then ``ROUNDS`` of ``ROUND_DRAWS`` of the
    surrogate's posterior fitted to all before them; as {"values_log", "residuals_log", "from_posterior"}."""
    keys, est = rec["keys"], np.log(rec["estimate"])
    r0, jac = np.array(rec["residuals_log"]), np.array(rec["jacobian_log"])
    x = [est] + [est + step * np.eye(len(keys))[i] for i, step in enumerate(rec["step_log"])]
    r = [r0] + [r0 + step * jac[:, i] for i, step in enumerate(rec["step_log"])]
    prof = rec.get("profile") or {"at": [], "residuals_log": []}
    for at, res in zip(prof["at"], prof["residuals_log"]):
        if res is not None and at[PROFILED] != rec["estimate"][keys.index(PROFILED)]:
            x.append(np.log([at[k] for k in keys]))
            r.append(np.asarray(res))
    from_post = [False] * len(x)
    rng = np.random.default_rng(seed)
    stages = [("design", tempered(posterior(rec), DESIGN_TEMPER).draws(DESIGN_DRAWS, seed))]
    for round_ in range(ROUNDS + 1):
        label, draws = stages[-1]
        for values, res in evaluated(draws, evaluate, log, label):
            x.append(np.log([values[k] for k in keys]))
            r.append(np.asarray(res))
            from_post.append(round_ > 0)
        if round_ < ROUNDS:
            found = {"values_log": x, "residuals_log": r, "from_posterior": from_post}
            rows = surrogate.sample(surrogate_of({**rec, "design": found}), np.array(rec["data_log"]), rng,
                                    points=points).resample(ROUND_DRAWS, rng)
            stages.append((f"round {round_ + 1}", [dict(zip(keys, map(float, np.exp(row)))) for row in rows]))
    return {"values_log": np.array(x).tolist(), "residuals_log": np.array(r).tolist(), "from_posterior": from_post}


def data_of(rec: dict, full_length: dict[str, float] | None) -> np.ndarray:
    """The paper's data in the quick fit set's terms, over the targets the posterior uses: r_quick - r_full at the
    calibrated values (ln), where ``full_length`` maps each target to its full-length ln(twin / paper). The
    calibration fits the full-length experiments and the posterior's evaluations are quick ones; the two differ
    by a count of a MAXE over 4 code phases against 64 (the 1 mm MAXE by 0.08, the rest by 0.02 or less), so the
    surrogate's likelihood of the paper is taken at the offset the calibrated values show, constant about them
    (a first-order multi-fidelity correction). Without ``full_length`` (or a target missing from it): 0."""
    used = used_targets(rec["targets"])
    if not full_length or any(name not in full_length for name in rec["targets"]):
        return np.zeros(int(used.sum()))
    offset = np.array(rec["residuals_log"]) - np.array([full_length[name] for name in rec["targets"]])
    return offset[used]


def full_length_residuals(report: dict) -> dict[str, float]:
    """Each fit-set target's full-length ln(twin / paper) at the calibrated values, from a calibration.json
    ``report`` (empty for a file without them)."""
    return {t["target"]: math.log(t["ratio"]) for t in report.get("fit_targets", ())}


def surrogate_of(rec: dict) -> surrogate.Surrogate:
    """The ``Surrogate`` of ``rec``'s design over the targets the posterior uses: the evaluations within
    ``FIT_RSS`` fitted, its error from those drawn from a surrogate's posterior (all, before there are any)."""
    d, used = rec["design"], used_targets(rec["targets"])
    x, r = np.array(d["values_log"], dtype=float), np.array(d["residuals_log"], dtype=float)[:, used]
    keep = np.square(r).sum(axis=1) <= FIT_RSS
    from_post = np.array(d["from_posterior"], dtype=bool)[keep]
    with np.errstate(divide="ignore"):  # a zero low bound is -inf in ln
        low = np.log(np.array(rec["low"], dtype=float))
    return surrogate.fit(x[keep], r[keep], np.log(rec["estimate"]), low, np.log(rec["high"]),
                         from_post if from_post.any() else np.ones(len(from_post), dtype=bool))


def posterior_record(values: dict[str, float], evaluate: Callable[[dict[str, float]], tuple[list[str], np.ndarray]],
                     log: Callable[[str], None], *, full_length: dict[str, float] | None = None, seed: int = 0,
                     points: int = surrogate.PROPOSAL_POINTS) -> dict:
    """The posterior's record at the calibrated ``values`` with ``evaluate`` (the fit set's names and residuals
    at unknowns' values): the Laplace (``jacobian``, ``record``), N's ``profile``, the surrogate's ``design``
    and ``SAMPLES_STORED`` rows of its posterior (``points`` proposal points a stage) given ``data_of`` the
    ``full_length`` residuals at ``values`` (target -> ln(twin / paper); None: the quick ones stand for them)."""
    rec = record(values, *jacobian(values, evaluate, log))
    rec["data_log"] = data_of(rec, full_length).tolist()
    rec["profile"] = profile(rec, evaluate, log)
    rec["design"] = design(rec, evaluate, log, seed, points=points)
    rng = np.random.default_rng(seed)
    samples = surrogate.sample(surrogate_of(rec), np.array(rec["data_log"]), rng, points=points)
    rec["samples_log"] = np.round(samples.resample(SAMPLES_STORED, rng), 6).tolist()
    rec["ess"] = samples.ess
    rec["method"] = METHOD
    return rec


def estimate(folder: Path | None = None, *, log: Callable[[str], None] = print) -> dict:
    """Estimate the posterior at calibration.json's values in ``folder`` (default: the data folder) and store
    it there under "uncertainty"; returns the record. 108 quick fit-set evaluations: 7 for the Jacobian, 5 for
    N's profile, 96 for the surrogate (about 3.5 s each on 2 cores, 2026-12-18)."""
    path = Path(folder or resources.assets_dir()) / "calibration.json"
    if not path.is_file():
        raise ConfigError(f"{path} does not exist: run `twin calibrate` first")
    report = json.loads(path.read_text())
    with tempfile.TemporaryDirectory(prefix="twin-uncertainty-") as tmp:
        rec = posterior_record(calibrated_values(report), lambda v: residuals(overrides(v, Path(tmp))), log,
                               full_length=full_length_residuals(report))
    report["uncertainty"] = rec
    part = path.with_suffix(".json.tmp")
    part.write_text(json.dumps(report, indent=1) + "\n")
    part.replace(path)
    log(summary(rec))
    return rec


def summary(rec: dict) -> str:
    """The Laplace's sd (as a factor on the value), N's profile interval, and, with a surrogate, each unknown's
    90 % interval from its posterior's samples and their correlations above 0.3, as text."""
    lines = [f"residual sd {rec['residual_sd_log']:.3f} (ln), {rec['n_targets']} targets, {rec['n_unknowns']} "
             "unknowns; the Laplace:"]
    for key, value, sd in zip(rec["keys"], rec["estimate"], rec["sd_log"]):
        lines.append(f"{key:36s} {value:10.4g}  sd(ln) {sd:.3f} (x/ {math.exp(sd):.3f})")
    nodes = profile_of(rec)
    if nodes:
        lo, hi = profile_interval(*zip(*nodes))
        lines.append(f"{PROFILED} from its profile at {len(nodes)} nodes: 90 % in [{math.exp(lo):.4g}, "
                     f"{math.exp(hi):.4g}]")
    corr = rec["correlation"]
    if "samples_log" in rec:
        x = np.array(rec["samples_log"])
        error_sd = np.sqrt(surrogate_of(rec).error_var)
        lines.append(f"the surrogate's posterior ({len(rec['design']['values_log'])} evaluations, its error sd "
                     f"{np.median(error_sd):.3f} median over the targets, max {error_sd.max():.3f}; importance "
                     f"weights' ESS {rec['ess']:.0f}):")
        for key, col in zip(rec["keys"], x.T):
            lo, mid, hi = np.exp(np.quantile(col, [0.05, 0.5, 0.95]))
            lines.append(f"{key:36s} median {mid:10.4g}  90 % in [{lo:.4g}, {hi:.4g}]")
        corr = np.corrcoef(x.T)
    lines += [f"corr {a} / {b}: {corr[i][j]:+.2f}" for i, a in enumerate(rec["keys"]) for j, b in
              enumerate(rec["keys"]) if i < j and abs(corr[i][j]) > 0.3]
    return "\n".join(lines)


def simulation_check(rec: dict, evaluate: Callable[[dict[str, float]], tuple[list[str], np.ndarray]],
                     repeats: int, seed: int, log: Callable[[str], None] = print, *,
                     points: int = surrogate.PROPOSAL_POINTS) -> dict:
    """The simulation-based check of the posterior ``rec``: ``repeats`` times, a synthetic "true stage" drawn
    from it (its unknowns a stored row, its misfit scale that row's draw of the scale's posterior given it and
    the paper's data, ``MISFIT``), its fit-set data generated by ``evaluate`` (the twin: one
    fit-set evaluation) plus a Gaussian misfit of that scale, the surrogate's posterior given those data
    sampled as for the paper's, and whether each true value lies in its 90 % interval; expected 0.90 for each
    unknown. The scale is drawn and not set to the Laplace's s (0.125, the misfit at the calibrated values,
    which are not the quick fit set's best): a synthetic stage noisier than the paper's data has a posterior
    wider than the one its truth was drawn from, and covers more often than 0.90 (0.96 over 60 stages). A true
    stage whose loop diverges in ``evaluate`` is drawn again (no stage like the paper's). A record without a
    surrogate (before 2026-12-18) is a ConfigError.
    """
    if "design" not in rec:
        raise ConfigError("the stored uncertainty has no surrogate: run `twin calibrate --uncertainty-only` again")
    post, sur, used = posterior(rec), surrogate_of(rec), used_targets(rec["targets"])
    rng = np.random.default_rng(seed)
    inside = np.zeros(len(post.keys), dtype=int)
    i, rejected, start = 0, 0, time.monotonic()
    for true in post.draws(4 * repeats, seed):
        try:
            r_true = evaluate(true)[1][used]  # ln twin(true) - ln paper; the paper's values cancel
        except ConfigError as exc:
            if not diverged(exc):
                raise
            rejected += 1
            continue
        i += 1
        truth = np.log([true[k] for k in post.keys])
        data = r_true + rng.normal(scale=true[MISFIT], size=len(r_true))  # ln(synthetic / paper)
        lo, hi = surrogate.sample(sur, data, rng, points=points).interval(COVERAGE)
        inside += (lo <= truth) & (truth <= hi)
        log(f"[{time.monotonic() - start:6.1f} s] repeat {i}/{repeats}: {inside.sum()} of {i * len(post.keys)} "
            f"true values inside; ETA {(time.monotonic() - start) / i * (repeats - i):.0f} s")
        if i == repeats:
            break
    else:
        raise ConfigError(f"{rejected} of {4 * repeats} true stages diverged")
    checks = repeats * len(post.keys)
    return {"repeats": repeats, "rejected_diverged": rejected, "checks": checks, "inside": int(inside.sum()),
            "rate": float(inside.sum() / checks), "expected_rate": COVERAGE,
            "binomial_sd": math.sqrt(COVERAGE * (1 - COVERAGE) / checks),
            "inside_per_unknown": dict(zip(post.keys, map(int, inside)))}


def check_stored(folder: Path | None, repeats: int, *, seed: int = 0, log: Callable[[str], None] = print) -> dict:
    """``simulation_check`` of the posterior in calibration.json of ``folder`` (default: the data folder) with
    the twin's quick fit set."""
    path = Path(folder or resources.assets_dir()) / "calibration.json"
    rec = json.loads(path.read_text()).get("uncertainty") if path.is_file() else None
    if rec is None:
        raise ConfigError(f"{path} holds no uncertainty: run `twin calibrate --uncertainty-only` first")
    with tempfile.TemporaryDirectory(prefix="twin-check-") as tmp:
        return simulation_check(rec, lambda v: residuals(overrides(v, Path(tmp))), repeats, seed, log)


def posterior(rec: dict) -> Posterior:
    """The ``Posterior`` of a stored record (N's profile and the surrogate's samples with it when the record has
    them)."""
    samples = np.array(rec.get("samples_log", ()), dtype=float)
    sigma = (surrogate.scale_draws(surrogate_of(rec), samples, np.array(rec["data_log"]), np.random.default_rng(0))
             if len(samples) else ())
    return Posterior(tuple(rec["keys"]), tuple(rec["estimate"]), tuple(rec["low"]), tuple(rec["high"]),
                     tuple(tuple(row) for row in rec["cov_log"]), profile=profile_of(rec),
                     samples_log=tuple(map(tuple, samples)), samples_sigma=tuple(map(float, sigma)))


def load(folder: Path | None = None) -> Posterior | None:
    """The posterior stored in calibration.json of ``folder`` (default: the data folder); None for a file
    without one (older format) or no file."""
    path = Path(folder or resources.assets_dir()) / "calibration.json"
    if not path.exists():
        return None
    report = json.loads(path.read_text())
    rec = report.get("uncertainty")
    return None if rec is None else replace(posterior(rec), uniform=undetermined(report))


def undetermined(report: dict) -> tuple[tuple[str, float, float], ...]:
    """The unknowns a calibration.json ``report`` leaves flat over a range, as (key, low, high): the floor's
    level where its grid's fit costs tie (``calibration.floor_levels``; none in a file without the grid)."""
    grid = report.get("floor_grid")
    if not grid:
        return ()
    low, high = calibration.floor_levels(grid)
    return ((FLOOR, low, high),) if high > low else ()
