"""The quadratic surrogate and its importance sampler (twin.studies.surrogate) against closed forms: an exact fit
of a quadratic, the leave-one-out residual against refitting without the point, and a linear-Gaussian posterior
with an unknown scale, which is a Student t."""
import math

import numpy as np
import pytest
from scipy import stats

from controllers.errors import ConfigError
from twin.studies import surrogate


def _points(rng, m=40, p=3):
    return rng.uniform(-1.0, 1.0, size=(m, p))


def test_a_quadratic_is_fitted_exactly_with_no_error():
    rng = np.random.default_rng(1)
    x = _points(rng)
    true = lambda x: 0.3 + x @ [1.0, -2.0, 0.5] + 0.7 * x[:, 0] * x[:, 2] - 0.4 * x[:, 1] ** 2  # noqa: E731
    r = np.column_stack([true(x), -true(x)])
    sur = surrogate.fit(x, r, np.zeros(3), np.full(3, -np.inf), np.full(3, np.inf), np.ones(len(x), bool))
    z = _points(rng, 5)
    assert sur.predict(z)[:, 0] == pytest.approx(true(z), abs=1e-9)
    assert sur.error_var == pytest.approx([0.0, 0.0], abs=1e-18)


def test_the_error_is_the_mean_square_of_refitting_without_each_point():
    rng = np.random.default_rng(2)
    x = _points(rng, m=30, p=2)
    r = (np.sin(3 * x[:, 0]) + x[:, 1] ** 3)[:, None]
    sur = surrogate.fit(x, r, np.zeros(2), np.full(2, -np.inf), np.full(2, np.inf), np.ones(len(x), bool))
    loo = []
    for j in range(len(x)):
        keep = np.arange(len(x)) != j
        coef = np.linalg.lstsq(surrogate.features(x[keep]), r[keep], rcond=None)[0]
        loo.append(float(r[j, 0] - (surrogate.features(x[j:j + 1]) @ coef)[0, 0]))
    assert sur.error_var[0] == pytest.approx(np.mean(np.square(loo)), rel=1e-9)


def test_too_few_points_for_the_quadratic_name_the_minimum():
    x = np.zeros((8, 3))
    with pytest.raises(ConfigError, match="at least 13"):
        surrogate.fit(x, x[:, :1], np.zeros(3), np.full(3, -np.inf), np.full(3, np.inf), np.ones(8, bool))


def test_a_linear_gaussian_posterior_with_an_unknown_scale_is_a_student_t():
    """d = a z + noise with sigma unknown, flat priors in z and ln sigma: z | d is a Student t with n - 1 degrees
    of freedom about a.d / |a|^2 with scale s / |a|, s^2 = RSS_min / (n - 1). The sampled 90 % interval's ends
    within 0.15 of the t's scale of its own (the weighted quantiles' sampling error at an effective size over
    2000 is about 0.05 of it)."""
    rng = np.random.default_rng(3)
    n = 12
    a = rng.normal(size=n)
    d = a * 0.2 + rng.normal(scale=0.1, size=n)
    x = np.linspace(-1.0, 1.0, 25)[:, None]
    sur = surrogate.fit(x, x * a, np.zeros(1), np.full(1, -np.inf), np.full(1, np.inf), np.ones(len(x), bool))
    samples = surrogate.sample(sur, d, rng, points=20_000)
    assert samples.ess > 2000
    loc = a @ d / (a @ a)
    scale = math.sqrt(np.sum(np.square(d - a * loc)) / (n - 1)) / math.sqrt(a @ a)
    lo, hi = samples.interval(0.9)
    t = stats.t.ppf(0.95, n - 1)
    assert lo[0] == pytest.approx(loc - t * scale, abs=0.15 * scale)
    assert hi[0] == pytest.approx(loc + t * scale, abs=0.15 * scale)


def test_resampling_keeps_each_point_about_n_times_its_weight():
    x = np.arange(4.0)[:, None]
    samples = surrogate.Samples(x, np.array([0.5, 0.25, 0.25, 0.0]), 8 / 3)
    rows = samples.resample(8, np.random.default_rng(0))[:, 0]
    assert sorted(rows.tolist()) == [0.0] * 4 + [1.0] * 2 + [2.0] * 2


def test_the_misfit_scale_is_drawn_from_its_chi_square_posterior():
    """Residuals e of n targets, no surrogate error, a flat prior in ln sigma: RSS / sigma^2 is chi-square with n
    degrees of freedom, so sigma's median is sqrt(RSS / chi2_n median); the draws are points of SIGMA_GRID, so
    their median lies within one grid step (0.16 in ln) of it."""
    rng = np.random.default_rng(6)
    n = 16
    e = rng.normal(scale=0.07, size=n)
    x = np.linspace(-1.0, 1.0, 25)[:, None]
    sur = surrogate.fit(x, np.zeros((len(x), n)), np.zeros(1), np.full(1, -np.inf), np.full(1, np.inf),
                        np.ones(len(x), bool))
    sigma = surrogate.scale_draws(sur, np.zeros((4000, 1)), e, rng)
    step = math.log(surrogate.SIGMA_GRID[1] / surrogate.SIGMA_GRID[0])
    exact = math.sqrt(np.sum(e ** 2) / stats.chi2.median(n))
    assert abs(math.log(np.median(sigma)) - math.log(exact)) <= step
