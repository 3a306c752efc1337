"""How well the fit set determines the calibrated unknowns, and the 90 % intervals that follows from it.

The posterior is a Laplace (Gauss-Newton) approximation in ln(value) space: the fit set's log-ratio residuals
r = ln(twin / paper) (dimensionless) of the quick experiments (``calibration.fit_targets(quick=True)``) at the
calibrated values and one forward step of each unknown give the Jacobian J (per unit of ln value); the residual
scale is the fit set's own, s^2 = RSS / (n - p); the covariance of ln(values) is (J^T J / s^2 + P)^-1, where P is
the precision of a weak Gaussian stand-in for the bounds (so an unknown the fit set does not see stays finite),
and draws outside the bounds are rejected (a truncated normal). Why this and not MCMC or a grid posterior: a
quick fit-set evaluation takes about 6.5 s on 2 cores (2026-12-17), so an MCMC's thousands of evaluations
are hours and a six-dimensional grid more; p + 1 = 7 evaluations, and 5 more along N (below), is what a
re-run affords, and the grids in calibration.json cover two of the six unknowns only. Why forward
steps of 0.1-0.4 in ln(value): the residuals are quantization-limited and partly discrete (a MAXE moves by an
encoder count, 1-3 % of the fit set's MAXE; the resolution by a height of its grid, 40 %), so a step must move
the smooth targets by several counts to be a slope and not the quantization's noise; about one grid step of
the calibration (N 150 -> 200 is 0.29, hysteresis 0.25 -> 0.5 mN is 0.69) is the most the fit set's curvature
allows (docs/design.md, Calibration protocol: uncertainty).

N, the derivative filter, is the one unknown whose fit-set cost is far from the Laplace's parabola: at full
length 0.0142, 0.0164, 0.0244 and 0.0653 at N = 300, 200, 150 and 100 (calibration.json's shortlist), a
likelihood ratio against N = 300 of 0.28 at 200 and 0.003 at 150, where the Gaussian of sd(ln N) 0.63 that
the forward step upwards gave puts 0.55; the loop's edge is below, and nothing stops it above. So N's marginal
is its likelihood evaluated at ``PROFILE_NODES`` (the calibration's grid and above it to the bound), each node
with the other unknowns at their Laplace mean given that N (their Gauss-Newton best for it: a profile to
first order; a synthetic data set of the simulation check moves them by the step its change of data asks,
``profile_log_likelihood``), interpolated in ln N by a monotone cubic (PCHIP) through the nodes'
ln-likelihoods; the other unknowns
are drawn from the Laplace normal conditional on the drawn N, which keeps their correlation with it. A node
whose loop diverges has likelihood 0.

``estimate`` stores the posterior under "uncertainty" in calibration.json (``twin calibrate --uncertainty-only``
re-runs it on the file's values); ``load`` returns it, or None for an older file; ``interval`` is the
distribution-free 90 % interval of exchangeable draws (order statistics), which needs at least ``min_draws()``.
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
from scipy import interpolate, stats

from controllers.errors import ConfigError
from twin import resources
from twin.params import TwinParams
from twin.studies import calibration

COVERAGE = 0.90
HALF_GAP = "half_gap_fraction"  # the force table's push/pull half-gap: a table file (D7), not a parameter key
KNEE = "coil.asymmetry_knee_A"
FLOOR = "environment.floor_accel_rms_m_per_s2"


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
PROFILE_METHOD = ("; N's marginal from its likelihood at the profile's nodes (the others at their Laplace mean "
                  "given N), the others normal given N")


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

    def draws(self, n: int, seed: int) -> list[dict[str, float]]:
        """``n`` draws (key -> value): N from its profile (when there is one) and the rest from the normal in ln
        space given N, those outside the bounds rejected, each with its ``uniform`` unknowns' values."""
        rng = np.random.default_rng(seed)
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


def profile_log_likelihood(residuals: Sequence[Sequence[float] | None], data: np.ndarray | float, s2: float,
                           others: np.ndarray) -> list[float]:
    """Each node's -|r - (I - P) data|^2 / (2 s^2): its residuals ``r`` (at the other unknowns' best for the
    paper's data, ``profile``) against ``data`` in ln(data / paper) (0: the paper's own), the other unknowns
    moved by the Gauss-Newton step that the change of data asks of them (P projects on the columns ``others``
    of the Jacobian), so that the profile follows a data set the others explain differently, e.g. a synthetic
    stage's, from the same evaluations; exact for residuals linear in ln(values). -inf for a node whose loop
    diverged (None)."""
    basis = np.linalg.qr(others)[0]
    unexplained = np.asarray(data, dtype=float) * np.ones(len(basis))
    unexplained = unexplained - basis @ (basis.T @ unexplained)
    return [-math.inf if r is None else -float(np.sum(np.square(np.asarray(r) - unexplained))) / (2.0 * s2)
            for r in residuals]


def calibrated_values(report: dict) -> dict[str, float]:
    """Each unknown's calibrated value from a calibration.json ``report`` (a knee the file predates: the
    parameter set's)."""
    values = {**report["values"], HALF_GAP: report["half_gap_fraction"]}
    values.setdefault(KNEE, TwinParams.default().coil.asymmetry_knee_A)
    return {u.key: float(values[u.key]) for u in UNKNOWNS}


def overrides(values: dict[str, float], tmp: Path) -> dict:
    """Parameter overrides for unknowns ``values`` (the half-gap as a force table written into ``tmp``) on top of
    what the calibration holds."""
    ov = {**calibration.HELD, **{k: v for k, v in values.items() if k != HALF_GAP}}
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


def profile_of(rec: dict, data: np.ndarray | float = 0.0, s2: float | None = None
               ) -> tuple[tuple[float, float], ...]:
    """(ln N, ln likelihood) of ``rec``'s profile nodes against ``data`` (the paper's: 0) with the residual
    variance ``s2`` (the record's by default), over the targets the posterior uses; () without a profile."""
    prof = rec.get("profile")
    if not prof:
        return ()
    used = used_targets(rec["targets"])
    jac = np.array(rec["jacobian_log"])[used]
    others = np.delete(jac, rec["keys"].index(PROFILED), axis=1)
    ll = profile_log_likelihood([None if r is None else np.asarray(r)[used] for r in prof["residuals_log"]],
                                data, rec["residual_sd_log"] ** 2 if s2 is None else s2, others)
    return tuple(zip(map(math.log, prof["nodes"]), ll))


def estimate(folder: Path | None = None, *, log: Callable[[str], None] = print) -> dict:
    """Estimate the posterior at calibration.json's values in ``folder`` (default: the data folder) and store
    it there under "uncertainty"; returns the record. 12 quick fit-set evaluations: 7 for the Jacobian, 5 for
    N's profile (about 6.5 s each on 2 cores, 2026-12-17)."""
    path = Path(folder or resources.assets_dir()) / "calibration.json"
    if not path.is_file():
        raise ConfigError(f"{path} does not exist: run `twin calibrate` first")
    report = json.loads(path.read_text())
    values = calibrated_values(report)
    with tempfile.TemporaryDirectory(prefix="twin-uncertainty-") as tmp:
        evaluate = lambda v: residuals(overrides(v, Path(tmp)))  # noqa: E731
        names, r0, jac = jacobian(values, evaluate, log)
        rec = record(values, names, r0, jac)
        rec["profile"] = profile(rec, evaluate, log)
        rec["method"] += PROFILE_METHOD
    report["uncertainty"] = rec
    part = path.with_suffix(".json.tmp")
    part.write_text(json.dumps(report, indent=1) + "\n")
    part.replace(path)
    log(summary(rec))
    return rec


def summary(rec: dict) -> str:
    """The posterior's sd (as a factor on the value) and its correlations above 0.3, as text."""
    lines = [f"residual sd {rec['residual_sd_log']:.3f} (ln), {rec['n_targets']} targets, {rec['n_unknowns']} "
             "unknowns"]
    for key, value, sd in zip(rec["keys"], rec["estimate"], rec["sd_log"]):
        lines.append(f"{key:36s} {value:10.4g}  sd(ln) {sd:.3f} (x/ {math.exp(sd):.3f})")
    nodes = profile_of(rec)
    if nodes:
        lo, hi = profile_interval(*zip(*nodes))
        lines.append(f"{PROFILED} from its profile at {len(nodes)} nodes: 90 % in [{math.exp(lo):.4g}, "
                     f"{math.exp(hi):.4g}]")
    corr = rec["correlation"]
    lines += [f"corr {a} / {b}: {corr[i][j]:+.2f}" for i, a in enumerate(rec["keys"]) for j, b in
              enumerate(rec["keys"]) if i < j and abs(corr[i][j]) > 0.3]
    return "\n".join(lines)


def simulation_check(rec: dict, evaluate: Callable[[dict[str, float]], tuple[list[str], np.ndarray]],
                     repeats: int, seed: int, log: Callable[[str], None] = print) -> dict:
    """The simulation-based check of the posterior ``rec``: ``repeats`` times, a synthetic "true stage" drawn
    from it, its fit-set data generated by ``evaluate`` (the twin: one fit-set evaluation) plus a misfit of the
    fit set's own scale s, the calibration's Laplace step repeated on those data (one Gauss-Newton step from
    the calibrated values with the stored Jacobian, s^2 again from the residuals), and whether each true value
    lies in its 90 % interval. Expected rate: P(|t_(n-p)| < z_0.95), the normal interval with an estimated
    scale; for a profiled N, its interval from the profile's nodes against the synthetic data (their residuals
    stored: no evaluation more), 0.90. A true stage whose loop diverges in ``evaluate`` is drawn again (no stage
    like the paper's)."""
    post = posterior(rec)
    profiled = post.keys.index(PROFILED) if post.profile else None
    used = used_targets(rec["targets"])
    jac, r_cal = np.array(rec["jacobian_log"])[used], np.array(rec["residuals_log"])[used]
    rng = np.random.default_rng(seed)
    z = float(stats.norm.ppf(0.5 + COVERAGE / 2))
    inside = np.zeros(len(post.keys), dtype=int)
    i, rejected, start = 0, 0, time.monotonic()
    for true in post.draws(4 * repeats, seed):
        try:
            r_true = evaluate(true)[1][used]  # ln twin(true) - ln paper; the paper's values cancel below
        except ConfigError as exc:  # a stage whose loop diverges is no stage like the paper's: drawn again
            if not diverged(exc):
                raise
            rejected += 1
            continue
        i += 1
        data = r_true + rng.normal(scale=rec["residual_sd_log"], size=len(r_true))  # ln(synthetic / paper)
        rho = r_cal - data
        step = -np.linalg.lstsq(jac, rho, rcond=None)[0]
        cov, s2 = laplace(rho + jac @ step, jac, np.array(rec["prior_sd_log"]))
        fit = np.log(post.estimate) + step
        truth = np.log([true[k] for k in post.keys])
        hit = np.abs(truth - fit) <= z * np.sqrt(np.diag(cov))
        if profiled is not None:  # N's interval from its profile's nodes against the synthetic data
            lo, hi = profile_interval(*zip(*profile_of(rec, data, s2)))
            hit[profiled] = lo <= truth[profiled] <= hi
        inside += hit
        log(f"[{time.monotonic() - start:6.1f} s] repeat {i}/{repeats}: {inside.sum()} of {i * len(post.keys)} "
            f"true values inside; ETA {(time.monotonic() - start) / i * (repeats - i):.0f} s")
        if i == repeats:
            break
    else:
        raise ConfigError(f"{rejected} of {4 * repeats} true stages diverged")
    n, p = jac.shape
    # the normal intervals' rate with an estimated scale; a profiled N's is its likelihood interval's nominal
    expected = [COVERAGE if k == profiled else float(2 * stats.t.cdf(z, n - p) - 1) for k in range(p)]
    return {"repeats": repeats, "rejected_diverged": rejected, "checks": repeats * p, "inside": int(inside.sum()),
            "rate": float(inside.sum() / (repeats * p)), "expected_rate": float(np.mean(expected)),
            "inside_per_unknown": dict(zip(post.keys, map(int, inside))),
            "expected_per_unknown": dict(zip(post.keys, expected))}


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
    """The ``Posterior`` of a stored record (N's profile with it when the record has one)."""
    return Posterior(tuple(rec["keys"]), tuple(rec["estimate"]), tuple(rec["low"]), tuple(rec["high"]),
                     tuple(tuple(row) for row in rec["cov_log"]), profile=profile_of(rec))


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
