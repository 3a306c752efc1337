"""The calibration's uncertainty (twin.studies.uncertainty) and the report's intervals (twin.report.intervals):
the order-statistic interval's coverage, the Laplace covariance against closed-form regression, a
simulation-based check on a quadratic stand-in and on the twin at reduced size, the bounds, an older
calibration file, and the report's refusals. The surrogate and its sampler have their own tests
(tests/test_surrogate.py).
"""
import json
import math

import numpy as np
import pytest

from controllers.errors import ConfigError
from twin.experiments.result import ExperimentResult
from twin.report import intervals
from twin.studies import uncertainty


def test_min_draws_is_the_closed_form_for_90_percent():
    # [min, max] of n exchangeable draws covers a new one with probability (n - 1) / (n + 1): 18/20 at n = 19
    assert uncertainty.min_draws(0.9) == 19
    assert uncertainty.min_draws(0.8) == 9  # 8/10


def test_interval_refuses_too_few_draws_naming_the_minimum():
    with pytest.raises(ConfigError, match="at least 19"):
        uncertainty.interval(list(range(18)))
    assert uncertainty.interval(list(range(19))) == [0.0, 18.0]
    assert uncertainty.interval(list(range(64))) == [2.0, 61.0]  # k = floor(65 x 0.05) = 3


def test_interval_covers_a_new_draw_at_its_stated_rate():
    # uniform draws: a new one falls in [x_(k), x_(n+1-k)] with probability (n + 1 - 2k) / (n + 1) = 19/21 at n = 20
    rng = np.random.default_rng(1)
    hits = [lo <= new <= hi for lo, hi, new in
            ((*uncertainty.interval(rng.uniform(size=20)), rng.uniform()) for _ in range(4000))]
    expected, sd = 19 / 21, math.sqrt(19 / 21 * 2 / 21 / 4000)
    assert abs(np.mean(hits) - expected) < 4 * sd


def test_laplace_is_ordinary_least_squares_covariance_for_a_line():
    # y = a + b x: var(b) = s^2 / Sxx, var(a) = s^2 (1/n + xbar^2 / Sxx), cov = -xbar s^2 / Sxx, s^2 = RSS / (n - 2)
    x = np.array([0.0, 1.0, 2.0, 3.0, 5.0, 8.0])
    y = np.array([0.1, 0.9, 2.2, 2.8, 5.3, 7.9])
    sxx, xbar = np.sum((x - x.mean()) ** 2), x.mean()
    b = np.sum((x - xbar) * (y - y.mean())) / sxx
    a = y.mean() - b * xbar
    r0 = a + b * x - y
    s2 = np.sum(r0 ** 2) / (len(x) - 2)
    cov, got_s2 = uncertainty.laplace(r0, np.column_stack([np.ones_like(x), x]), np.array([1e9, 1e9]))
    assert got_s2 == pytest.approx(s2)
    assert cov[1, 1] == pytest.approx(s2 / sxx)
    assert cov[0, 0] == pytest.approx(s2 * (1 / len(x) + xbar ** 2 / sxx))
    assert cov[0, 1] == pytest.approx(-xbar * s2 / sxx)


def _estimate():
    return {u.key: math.sqrt(u.high * max(u.low, u.high / 100)) for u in uncertainty.UNKNOWNS}


def _quadratic_stand_in(seed: int, n: int = 16, sigma: float = 0.1, rough: float = 0.03):
    """A stand-in stage: ln targets quadratic in the unknowns' ln values plus a roughness of amplitude ``rough``
    far finer than any step (as the twin's DAC1 dither and encoder counts are), the "paper" one draw of it with a
    Gaussian misfit, and its least-squares calibration."""
    from scipy.optimize import least_squares
    rng = np.random.default_rng(seed)
    keys = [u.key for u in uncertainty.UNKNOWNS]
    p = len(keys)
    a, b, w = 0.5 * rng.normal(size=(n, p)), 0.3 * rng.normal(size=(n, p)), rng.normal(size=(n, p))
    centre = np.log(list(_estimate().values()))

    def f(x):
        return a @ (x - centre) + b @ np.square(x - centre) + rough * np.sin(997.0 * (w @ x))

    paper = f(centre) + rng.normal(scale=sigma, size=n)

    def evaluate(v):
        return [f"t{i}" for i in range(n)], f(np.log([v[k] for k in keys])) - paper

    fit = least_squares(lambda x: f(x) - paper, centre).x
    return dict(zip(keys, np.exp(fit))), evaluate


def test_simulation_based_check_on_a_quadratic_stand_in():
    """The calibration's code path (``posterior_record``: Jacobian, profile, design, surrogate, samples; then
    ``simulation_check``) on a stand-in stage whose ln targets are quadratic in the unknowns' ln values with a
    fine roughness and a Gaussian misfit: synthetic true stages drawn from the posterior, their data generated,
    the surrogate's posterior sampled again; the true values fall inside their 90 % intervals at 0.90 within 3
    binomial sd of the 360 checks (0.047)."""
    values, evaluate = _quadratic_stand_in(5)
    rec = uncertainty.posterior_record(values, evaluate, log=lambda msg: None, points=5000)
    assert rec["ess"] > 1000
    got = uncertainty.simulation_check(rec, evaluate, repeats=60, seed=3, log=lambda msg: None, points=5000)
    assert got["checks"] == 360 and got["expected_rate"] == 0.90
    assert abs(got["rate"] - 0.90) < 3 * got["binomial_sd"]


def test_simulation_based_check_on_the_twin_at_reduced_size():
    """The shipped posterior's check with the twin itself (``check_stored``): 4 true stages drawn from it, their
    quick fit set run by the twin, the surrogate's posterior sampled again. 24 checks at a nominal 0.90 have a
    binomial sd of 0.061; the rate must not fall 3 sd below (0.72): intervals too narrow for the twin's own
    data would (the Laplace's covered 0.69 over 15 stages). An excess cannot be told from 1.0 at this size."""
    got = uncertainty.check_stored(None, repeats=4, log=lambda msg: None)
    assert got["checks"] == 24 and got["rejected_diverged"] <= 4
    assert got["rate"] >= 0.90 - 3 * got["binomial_sd"]


def test_a_record_without_a_surrogate_is_refused_by_the_check_with_what_to_run():
    values, evaluate = _quadratic_stand_in(5)
    rec = uncertainty.record(values, *uncertainty.jacobian(values, evaluate, log=lambda msg: None))
    with pytest.raises(ConfigError, match="--uncertainty-only"):
        uncertainty.simulation_check(rec, evaluate, repeats=2, seed=0, log=lambda msg: None)


def test_draws_of_a_sampled_posterior_are_its_rows_without_replacement():
    est = _estimate()
    keys = tuple(est)
    rows = tuple(tuple(math.log(v) + 0.01 * j for v in est.values()) for j in range(30))
    post = uncertainty.Posterior(keys, tuple(est.values()), (1e-12,) * len(keys), (1e12,) * len(keys),
                                 tuple(map(tuple, np.eye(len(keys)))), samples_log=rows,
                                 samples_sigma=tuple(0.1 + 0.01 * j for j in range(30)))
    draws = post.draws(30, seed=1)
    shift = [math.log(d[keys[0]]) - math.log(est[keys[0]]) for d in draws]
    assert sorted(shift) == pytest.approx([0.01 * j for j in range(30)])
    assert [d[uncertainty.MISFIT] for d in draws] == pytest.approx([0.1 + x for x in shift])  # each row's own


def test_draws_respect_the_bounds_and_keep_the_correlation():
    est = _estimate()
    keys = tuple(est)
    p = len(keys)
    corr = np.full((p, p), 0.6) + 0.4 * np.eye(p)
    cov = 0.3 ** 2 * corr
    post = uncertainty.Posterior(keys, tuple(est.values()), tuple(u.low for u in uncertainty.UNKNOWNS),
                                 tuple(u.high for u in uncertainty.UNKNOWNS), tuple(map(tuple, cov)))
    draws = post.draws(2000, seed=3)
    assert len(draws) == 2000
    for u in uncertainty.UNKNOWNS:
        assert all(u.low <= d[u.key] <= u.high for d in draws)
    logs = np.log([[d[k] for k in keys] for d in draws])
    assert np.corrcoef(logs[:, 0], logs[:, 1])[0, 1] == pytest.approx(0.6, abs=0.08)  # se ~ 0.015


def test_a_floor_level_the_fit_set_cannot_tell_apart_is_drawn_uniformly_over_its_tied_range(tmp_path):
    """The floor grid's costs 0.0121, 0.0122, 0.0130 tie within 10 % of the lowest up to 1 mm/s^2; 0.039 at
    2 mm/s^2 does not. The calibration keeps 0; the draws are uniform on [0, 1e-3] (mean 5e-4, sd
    1e-3 / sqrt(12) = 2.9e-4, so 2000 draws put the mean within 3 se = 1.9e-5) and leave the normal part as it was."""
    from twin.studies import calibration
    grid = [{"floor_accel_rms_m_per_s2": a, "fit_cost": c}
            for a, c in ((0.0, 0.0122), (3e-4, 0.0121), (1e-3, 0.0130), (2e-3, 0.0390), (3e-3, 0.05))]
    assert calibration.floor_levels(grid) == (0.0, 1e-3)
    est = _estimate()
    keys = tuple(est)
    cov = 0.1 ** 2 * np.eye(len(keys))
    rec = {"keys": list(keys), "estimate": list(est.values()), "low": [u.low for u in uncertainty.UNKNOWNS],
           "high": [u.high for u in uncertainty.UNKNOWNS], "cov_log": cov.tolist()}
    (tmp_path / "calibration.json").write_text(json.dumps({"uncertainty": rec, "floor_grid": grid}))
    post = uncertainty.load(tmp_path)
    assert post.uniform == ((uncertainty.FLOOR, 0.0, 1e-3),)
    draws = post.draws(2000, seed=5)
    floor = np.array([d[uncertainty.FLOOR] for d in draws])
    assert floor.min() >= 0.0 and floor.max() <= 1e-3
    assert floor.mean() == pytest.approx(5e-4, abs=1.9e-5)
    plain = uncertainty.posterior(rec).draws(2000, seed=5)
    assert [{k: d[k] for k in keys} for d in draws] == plain
    (tmp_path / "calibration.json").write_text(json.dumps({"uncertainty": rec}))  # a file before the floor
    assert uncertainty.load(tmp_path).uniform == ()


def test_an_older_calibration_file_loads_without_uncertainty(tmp_path):
    (tmp_path / "calibration.json").write_text(json.dumps({"values": {}, "half_gap_fraction": 0.07}))
    assert uncertainty.load(tmp_path) is None


def test_attach_pools_the_code_phases_of_every_draw():
    def result(value, phases):
        r = ExperimentResult("step", {"rows": [{"error_band_m": value, "paper_error_band_m": 5e-8}]})
        r.phase_values[(0, "error_band_m")] = phases
        return r
    nominal = result(5e-8, [float(v) for v in range(30)])
    draws = [{"step": result(float(d), [float(d), d + 0.5])} for d in range(20)]
    intervals.attach({"step": nominal}, draws)
    row = nominal.data["rows"][0]
    assert row["error_band_m_p90_params"] == [0.0, 19.0]  # 20 draws: [x_(1), x_(20)]
    assert row["error_band_m_p90_runs"] == [0.0, 29.0]  # 30 phases: k = floor(31 x 0.05) = 1
    # 40 pooled values 0, 0.5, ..., 19.5: k = floor(41 x 0.05) = 2, the 2nd and the 39th
    assert row["error_band_m_p90"] == [0.5, 19.0]


def test_the_misfit_scatters_a_draw_by_its_lognormal():
    """2000 draws of a metric fixed at 1 with sigma 0.1: the misfit's and the pooled interval are the lognormal's
    exp(+-1.645 x 0.1) (the 5 % quantile's se over 2000 draws is 0.005 in ln: within 4 of it), the parameters'
    interval is the point itself."""
    def result(value):
        return ExperimentResult("step", {"rows": [{"error_band_m": value, "paper_error_band_m": 1.0}]})
    nominal = result(1.0)
    intervals.attach({"step": nominal}, [{"step": result(1.0)} for _ in range(2000)], misfit=[0.1] * 2000, seed=4)
    row = nominal.data["rows"][0]
    assert row["error_band_m_p90_params"] == [1.0, 1.0]
    for key in ("error_band_m_p90_misfit", "error_band_m_p90"):
        assert np.log(row[key]) == pytest.approx([-0.1645, 0.1645], abs=0.02)


def test_reproduce_refuses_too_few_draws_before_running(tmp_path):
    from twin.report.writer import reproduce
    with pytest.raises(ConfigError, match="at least 19"):
        reproduce(tmp_path / "out", quick=True, draws=5)


def test_the_report_says_the_intervals_are_unavailable():
    lines = intervals.render({"uncertainty": {"available": False, "reason": "calibration.json holds none"}})
    assert lines[0].startswith("Intervals unavailable")


def test_the_report_counts_validation_targets_inside_their_intervals():
    def row(freq, paper, lo, hi):
        return {"amplitude_m": 0.5e-3, "frequency_hz": freq, "ecoil": False, "rmse_m": 1e-6, "paper_rmse_m": paper,
                "rmse_m_p90": [lo, hi], "rmse_m_p90_params": [lo, hi], "rmse_m_p90_runs": None}
    results = {"table1": {"rows": [row(5.0, 1.2e-6, 0.9e-6, 1.3e-6),  # validated, inside, width 0.4
                                   row(10.0, 2e-6, 0.8e-6, 1.6e-6),  # validated, outside, width 0.8
                                   row(1.0, 1e-6, 0.5e-6, 1.5e-6)]}}  # fitted: not counted
    got = intervals.check(results)
    assert got == {"validation_inside": 1, "validation_targets": 2, "median_relative_width": pytest.approx(0.6)}
    results["uncertainty"] = {"available": True, "draws": 20, "method": "m", "rejected_diverged": 0,
                              "elapsed_s": 1.0, "check": got}
    text = "\n".join(intervals.render(results))
    assert "1 of 2 targets inside" in text and text.count("**outside**") == 1 and text.count("| inside |") == 2


def test_a_count_on_an_interval_end_is_inside_despite_floating_point():
    """A step band of 5 counts, computed as 50.00000000057 nm (seen in a run), is the paper's 50 nm band; one
    count less (40 nm) or a tenth of a count (49 nm) is outside."""
    lo, hi = 5.000000000057042e-08, 1.199999999999899e-07
    assert intervals.inside(50e-9, [lo, hi]) and intervals.inside(120e-9, [lo, hi])
    assert not intervals.inside(49e-9, [lo, hi]) and not intervals.inside(40e-9, [lo, hi])
    assert not intervals.inside(121e-9, [lo, hi])


def test_draws_of_a_profiled_n_follow_its_likelihood_and_the_rest_its_conditional_normal():
    """N's ln-likelihood linear in ln N through the nodes (which the monotone cubic reproduces exactly): the draws'
    u = ln(N / 100) follow the truncated exponential a e^(-a u) on [0, ln 6], mean 1/a - L / (e^(aL) - 1) =
    0.4487 at a = 2 (sd 0.40: 4000 draws put the mean within 4 se = 0.025); another unknown correlated 0.6 with
    N in the normal moves with it by the normal's regression gain S_rN / S_NN (slope within 4 se). Bounds far
    away, so that no rejection biases either."""
    est = _estimate()
    keys = tuple(est)
    i = keys.index(uncertainty.PROFILED)
    p = len(keys)
    cov = 0.3 ** 2 * (np.full((p, p), 0.6) + 0.4 * np.eye(p))
    nodes = np.log(uncertainty.PROFILE_NODES)
    post = uncertainty.Posterior(keys, tuple(est.values()), (1e-12,) * p, (1e12,) * p, tuple(map(tuple, cov)),
                                 profile=tuple(zip(nodes, -2.0 * (nodes - nodes[0]))))
    draws = post.draws(4000, seed=9)
    u = np.log([d[uncertainty.PROFILED] / 100.0 for d in draws])
    big_l, a = math.log(6.0), 2.0
    assert u.min() >= 0.0 and u.max() <= big_l + 1e-12
    assert u.mean() == pytest.approx(1 / a - big_l / math.expm1(a * big_l), abs=0.025)
    j = 1 if i == 0 else 0
    other = np.log([d[keys[j]] for d in draws])
    slope = np.polyfit(u, other, 1)[0]
    resid_sd = math.sqrt(cov[j, j] - cov[j, i] ** 2 / cov[i, i])
    assert slope == pytest.approx(cov[j, i] / cov[i, i], abs=4 * resid_sd / (u.std() * math.sqrt(len(u))))
