"""A quadratic surrogate of the quick fit set's ln-ratio residuals over the calibrated unknowns, and the posterior
it gives, sampled by importance sampling.

Everything is in ln(value) space of the unknowns (dimensionless) and in ln(twin / paper) of the targets. The
surrogate f(x) is, per target, a full quadratic in z = x - center (1 + p + p(p+1)/2 terms), fitted by least
squares to the fit set's evaluations. The twin's residuals are not a smooth function: the DAC1 code's dither
and the encoder's counts make a MAXE jump by a count and an RMSE scatter (docs/design.md, D12), so the twin is
f(x) + e with e the surrogate's own error. Its variance per target, ``error_var``, is the leave-one-out residual
of the fit (hat-matrix closed form) over the evaluations drawn from an earlier surrogate's posterior (where the
posterior is), or over all of them before there are such. The likelihood of data d (ln(data / paper); the
paper's own: 0) is prod_t N(d_t - f_t(x); 0, error_var_t + sigma^2), with the misfit scale sigma unknown and
marginalized on ``SIGMA_GRID`` under a flat prior in ln sigma (a Jeffreys prior), so the interval carries the
scale's uncertainty as a t does. The prior is flat in ln(value) inside the bounds and inside ``support``, the
ellipsoid the fitted points span (their mean and covariance, out to the farthest of them): a quadratic is not
trusted where it was not fitted.

Why importance sampling and not MCMC: the surrogate costs microseconds a point in bulk, so 40 000 points of a
multivariate t (5 degrees of freedom) proposal, adapted at least twice to the weighted points' mean and
covariance, cost about a second, need no burn-in and give their own diagnostic, the weights' effective sample size
(``Samples.ess``); a chain on the same target needs its autocorrelation checked instead.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from controllers.errors import ConfigError

# the misfit scale sigma's grid (ln ratio): from 1 %, below the encoder's count on the fit set's smallest MAXE, to
# 100 %, a factor e on every target
SIGMA_GRID = np.exp(np.linspace(math.log(0.01), math.log(1.0), 30))
PROPOSAL_DF = 5  # the proposal's tails: heavier than the posterior's, so the weights stay bounded
PROPOSAL_POINTS = 40_000
ADAPT_STAGES = 3
MAX_STAGES = 8
ADAPT_INFLATION = 1.5  # the adapted proposal's covariance over the weighted points': a margin for the tails
MIN_ESS = 200  # below this the weights rest on a few points: an error, not an interval


def features(z: np.ndarray) -> np.ndarray:
    """The quadratic's terms of the rows of ``z`` (m x p): 1, z_i, z_i z_j (i <= j)."""
    z = np.atleast_2d(z)
    p = z.shape[1]
    cross = [z[:, i] * z[:, j] for i in range(p) for j in range(i, p)]
    return np.column_stack([np.ones(len(z)), z, *cross])


@dataclass(frozen=True)
class Surrogate:
    """The fitted quadratic (``coef``: terms x targets, about ``center``), its error variance per target, the
    support ellipsoid (``support_mean``, ``support_inv_cov``, ``support_reach`` in squared Mahalanobis distance)
    and the bounds in ln(value) (-inf for a zero low bound)."""

    center: np.ndarray
    coef: np.ndarray
    error_var: np.ndarray
    support_mean: np.ndarray
    support_inv_cov: np.ndarray
    support_reach: float
    low: np.ndarray
    high: np.ndarray

    @property
    def support_cov(self) -> np.ndarray:
        return np.linalg.inv(self.support_inv_cov)

    def predict(self, x: np.ndarray) -> np.ndarray:
        """The residuals (m x targets) at the rows of ``x``."""
        return features(np.atleast_2d(x) - self.center) @ self.coef

    def inside(self, x: np.ndarray) -> np.ndarray:
        """Whether each row of ``x`` lies in the bounds and the support."""
        x = np.atleast_2d(x)
        d = x - self.support_mean
        reach = np.einsum("ij,jk,ik->i", d, self.support_inv_cov, d)
        return np.all((x >= self.low) & (x <= self.high), axis=1) & (reach <= self.support_reach)

    def log_likelihood_by_scale(self, x: np.ndarray, data: np.ndarray) -> np.ndarray:
        """ln of the likelihood of ``data`` at the rows of ``x`` (m) for each misfit scale of ``SIGMA_GRID``: m x
        len(SIGMA_GRID)."""
        e2 = np.square(np.asarray(data) - self.predict(x))
        var = self.error_var[None, :] + np.square(SIGMA_GRID)[:, None]  # (sigma, target)
        return -0.5 * (np.einsum("mt,st->ms", e2, 1.0 / var) + np.log(var).sum(axis=1)[None, :])

    def log_posterior(self, x: np.ndarray, data: np.ndarray) -> np.ndarray:
        """ln of the (unnormalized) posterior at the rows of ``x`` given ``data``: the likelihood with the misfit
        scale marginalized, -inf outside the bounds or the support."""
        x = np.atleast_2d(x)
        ll = self.log_likelihood_by_scale(x, data)
        top = ll.max(axis=1)
        out = top + np.log(np.exp(ll - top[:, None]).sum(axis=1))
        return np.where(self.inside(x), out, -np.inf)

def fit(points_log: np.ndarray, residuals: np.ndarray, center: np.ndarray, low: np.ndarray, high: np.ndarray,
        error_from: np.ndarray) -> Surrogate:
    """The ``Surrogate`` of ``residuals`` (m x targets) at ``points_log`` (m x p), about ``center``, with its error
    variance from the leave-one-out residuals of the points ``error_from`` (a mask of m)."""
    terms = features(points_log - center)
    m, q = terms.shape
    if m <= q + 2:
        raise ConfigError(f"{m} evaluations cannot fit a quadratic of {q} terms: at least {q + 3} are needed")
    coef, *_ = np.linalg.lstsq(terms, residuals, rcond=None)
    leverage = np.einsum("ij,ji->i", terms, np.linalg.pinv(terms))
    loo = (residuals - terms @ coef) / (1.0 - np.minimum(leverage, 1.0 - 1e-9))[:, None]
    mean = points_log.mean(axis=0)
    inv_cov = np.linalg.inv(np.atleast_2d(np.cov(points_log.T)))
    d = points_log - mean
    reach = float(np.einsum("ij,jk,ik->i", d, inv_cov, d).max())
    return Surrogate(center, coef, np.square(loo[error_from]).mean(axis=0), mean, inv_cov, reach, low, high)


@dataclass(frozen=True)
class Samples:
    """Weighted points of a posterior (rows of ``x`` in ln value, ``weight`` summing to 1) and the weights'
    effective sample size 1 / sum(w^2)."""

    x: np.ndarray
    weight: np.ndarray
    ess: float

    def interval(self, coverage: float) -> tuple[np.ndarray, np.ndarray]:
        """Each coordinate's equal-tailed ``coverage`` interval (weighted quantiles)."""
        q = np.array([(1 - coverage) / 2, (1 + coverage) / 2])
        lo, hi = [], []
        for col in self.x.T:
            order = np.argsort(col)
            mid = np.cumsum(self.weight[order]) - 0.5 * self.weight[order]
            a, b = np.interp(q, mid, col[order])
            lo.append(a)
            hi.append(b)
        return np.array(lo), np.array(hi)

    def resample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` equally weighted rows (systematic resampling: each point about n w times)."""
        cuts = (rng.uniform() + np.arange(n)) / n
        return self.x[np.minimum(np.searchsorted(np.cumsum(self.weight), cuts), len(self.x) - 1)]


def sample(surrogate: Surrogate, data: np.ndarray, rng: np.random.Generator, *,
           points: int = PROPOSAL_POINTS) -> Samples:
    """Importance samples of ``surrogate``'s posterior given ``data``: a multivariate t proposal started on the
    support's mean and covariance and adapted to the weighted points after each stage, ``ADAPT_STAGES`` stages
    or more (up to ``MAX_STAGES``) until the effective sample size reaches ``MIN_ESS``; a ConfigError if it
    never does."""
    mean, cov = surrogate.support_mean, surrogate.support_cov
    for stage in range(1, MAX_STAGES + 1):
        proposal = stats.multivariate_t(loc=mean, shape=cov, df=PROPOSAL_DF, seed=rng)
        x = proposal.rvs(size=points).reshape(points, -1)
        log_w = surrogate.log_posterior(x, data) - proposal.logpdf(x)
        if not np.isfinite(log_w).any():
            raise ConfigError("no proposal point lies inside the surrogate's support and the bounds")
        w = np.exp(log_w - log_w.max())
        w /= w.sum()
        ess = float(1.0 / np.sum(np.square(w)))
        if stage >= ADAPT_STAGES and ess >= MIN_ESS:
            return Samples(x, w, ess)
        mean = w @ x
        cov = ADAPT_INFLATION * ((w[:, None] * (x - mean)).T @ (x - mean))
    raise ConfigError(f"the posterior's importance weights rest on {ess:.0f} points after {MAX_STAGES} stages "
                      f"(at least {MIN_ESS} are needed): the surrogate's posterior is narrower than its proposal "
                      "can reach")


def scale_draws(surrogate: Surrogate, x: np.ndarray, data: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The misfit scale sigma drawn from its posterior given each row of ``x`` and ``data`` (on ``SIGMA_GRID``,
    flat in ln sigma): with the unknowns, a draw of the whole posterior, as a synthetic stage's misfit needs."""
    ll = surrogate.log_likelihood_by_scale(x, data)
    p = np.exp(ll - ll.max(axis=1, keepdims=True))
    cdf = np.cumsum(p / p.sum(axis=1, keepdims=True), axis=1)
    return SIGMA_GRID[np.minimum((cdf < rng.uniform(size=(len(cdf), 1))).sum(axis=1), len(SIGMA_GRID) - 1)]
