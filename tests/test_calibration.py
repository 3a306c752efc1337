"""The calibration's pieces that decide values: the standstill metrics' code phases and the derivative filter's
tie-break. Expected values by hand from the paper's numbers."""
import math

import numpy as np
import pytest

from twin.sim.trajectories import Staircase
from twin.studies import calibration
from twin.experiments.phases import CODE_PHASES, CODE_PHASES_QUICK, code_phase_offsets

CODE_M = 20.0 / 2 ** 16 * 0.4217 * 13.5 / 1691.0  # one DAC1 code of holding position (Eq. 2 with Sec. 3.1, 4.1)
COUNT_M = 10e-9  # encoder resolution (Sec. 3.3)


def test_code_phases_spread_one_dac1_code_in_whole_encoder_counts():
    full, quick = code_phase_offsets(False), code_phase_offsets(True)
    assert len(full) == CODE_PHASES and len(quick) == CODE_PHASES_QUICK
    for j, offset in enumerate(full):
        assert offset / COUNT_M == pytest.approx(round(offset / COUNT_M), abs=1e-9)  # on the encoder's grid
        assert abs(offset - CODE_M * j / CODE_PHASES) <= COUNT_M / 2
    assert set(np.round(np.array(quick) / COUNT_M)) <= set(np.round(np.array(full) / COUNT_M))
    # an 18-bit DAC1 has a code four times smaller: the offsets follow the run's parameters
    fine = code_phase_offsets(False, {"dac.bits": 18})
    last = (CODE_PHASES - 1) / CODE_PHASES
    assert fine[-1] == pytest.approx(round(CODE_M / 4 * last / COUNT_M) * COUNT_M, abs=1e-15)


def test_staircase_base_shifts_every_stair():
    plain, shifted = Staircase(step_height=50e-9), Staircase(step_height=50e-9, base=0.39e-6)
    t = np.linspace(0.0, 3.0, 301)
    assert np.allclose(shifted.position(t) - plain.position(t), 0.39e-6, rtol=0, atol=1e-18)


def test_filter_tie_break_keeps_the_margin_and_skips_a_diverging_loop(monkeypatch):
    """N = 100 and 200 tie on cost (within COST_TIE), 300 does not; N = 100 diverges at Kp 175 (counts as no
    margin), so 200 is kept with its own lowest-cost hysteresis."""
    seen = []

    def fake_loop(twin, *, kp, ecoil, quick):
        n = twin.params.control.derivative_filter_per_s
        seen.append((n, twin.params.mechanics.wire_hysteresis_N, kp, ecoil))
        if n == 100.0:
            raise calibration.RunDiverged("a limit cycle at 68 Hz", None)
        return {"phase_margin_deg": 6.0}

    monkeypatch.setattr(calibration, "analyze_loop", fake_loop)
    grid = [(0.0200, 100.0, 0.5e-3), (0.0300, 100.0, 0.25e-3), (0.0210, 200.0, 1e-3), (0.0205, 200.0, 0.25e-3),
            (0.0200 * (1 + calibration.COST_TIE) * 1.01, 300.0, 0.5e-3)]
    best = calibration._most_robust_filter(grid, {}, lambda msg: None)
    assert best == (200.0, 0.25e-3)
    assert sorted(n for n, *_ in seen) == [100.0, 200.0]  # 300 is not tied: its loop is never measured
    assert all(kp == 175.0 and not ecoil for *_, kp, ecoil in seen)
    assert math.isclose(dict((n, h) for n, h, *_ in seen)[100.0], 0.5e-3)


def test_shortlist_keeps_the_points_within_its_fraction_and_each_filters_best():
    grid = [(0.030, 200.0, 0.5e-3), (0.020, 300.0, 0.5e-3), (0.025, 300.0, 1e-3), (0.0334, 150.0, 0.25e-3),
            (0.050, 150.0, 0.5e-3), (0.0333, 100.0, 0.5e-3), (0.040, 100.0, 0.0)]
    assert calibration.shortlist(grid, 2 / 3) == [(0.020, 300.0, 0.5e-3), (0.025, 300.0, 1e-3),
                                                  (0.030, 200.0, 0.5e-3), (0.0333, 100.0, 0.5e-3),
                                                  (0.0334, 150.0, 0.25e-3)]
    # N = 150's best is beyond 2/3 of the lowest (0.0334 > 0.0333) but still goes to the full length
    assert calibration.shortlist(grid, 0.0) == [(0.020, 300.0, 0.5e-3), (0.030, 200.0, 0.5e-3),
                                                (0.0333, 100.0, 0.5e-3), (0.0334, 150.0, 0.25e-3)]


def test_phase_mean_resolution_is_the_log_mean_of_each_phases_resolution():
    from twin.experiments.resolution import UNRESOLVED_M, phase_mean_resolution

    def heights(fractions):
        return [{"ecoil": False, "step_height_m": h * 1e-9, "resolved_fraction": f} for h, f in fractions] + [
            {"ecoil": True, "step_height_m": 10e-9, "resolved_fraction": 1.0}]

    # a quarter of the phases resolve 40 nm, another quarter 50 nm (70 nm's 0.25 is below 50 nm's 0.5: those
    # phases resolve 50 nm already), the other half 100 nm: (40 50)^(1/4) 100^(1/2) nm
    mixed = heights([(10, 0.0), (40, 0.25), (50, 0.5), (70, 0.25), (100, 1.0), (200, 1.0)])
    assert phase_mean_resolution(mixed, False) == pytest.approx((40 * 50) ** 0.25 * 100 ** 0.5 * 1e-9, rel=1e-12)
    assert phase_mean_resolution(mixed, True) == pytest.approx(10e-9, rel=1e-12)
    half = heights([(50, 0.5), (70, 0.5)])  # half resolve 50 nm, half nothing of the grid
    assert phase_mean_resolution(half, False) == pytest.approx(math.sqrt(50e-9 * UNRESOLVED_M), rel=1e-12)


FIT_SINES = {(0.5e-3, 1.0), (1.0e-3, 1.0), (2.5e-3, 1.0), (5.0e-3, 1.0)}  # docs/design.md, Fit set and validation set
VALIDATION_SINES = {(0.5e-3, 5.0), (0.5e-3, 10.0)}


def test_fit_and_validation_sets_are_disjoint_and_as_documented():
    from twin.experiments import table1
    assert set(table1.FIT_ROWS) == FIT_SINES and set(table1.VALIDATION_ROWS) == VALIDATION_SINES
    assert len(table1.FIT_ROWS) == len(FIT_SINES) and len(table1.VALIDATION_ROWS) == len(VALIDATION_SINES)


def _stub_experiments(monkeypatch, validation_misfit):
    """Every experiment the calibration runs, replaced by a landscape in (N, wire hysteresis): the fit set's
    twin/paper ratios are exp(0.1 + ln(N / 200)^2 + (h / 0.5 mN - 1)^2) on the 1 Hz rows (the others at the
    paper's values), lowest at N = 200 1/s, 0.5 mN; the validation set's (5 and 10 Hz rows, step band) are
    exp(validation_misfit(N, h))."""
    from twin.experiments import ablation, identify, resolution, step, table1
    from twin.experiments.result import ExperimentResult

    def point(context):
        ov = context.overrides
        return ov["control.derivative_filter_per_s"], ov["mechanics.wire_hysteresis_N"]

    def fit_misfit(n, h):
        return 0.1 + math.log(n / 200.0) ** 2 + (h / 0.5e-3 - 1.0) ** 2

    def fake_table1(context, *, rows, ecoil):
        assert ecoil == (False,)
        out = []
        for a, f in rows:
            g = math.exp(fit_misfit(*point(context)) if (a, f) in FIT_SINES else validation_misfit(*point(context)))
            rmse, maxe = (v * 1e-6 for v in table1.PAPER_COIL_ONLY_UM[(a, f)])
            out.append({"amplitude_m": a, "frequency_hz": f, "rmse_m": g * rmse, "maxe_m": g * maxe,
                        "paper_rmse_m": rmse, "paper_maxe_m": maxe})
        return ExperimentResult("table1", {"rows": out})

    def fake_step(context):
        g = math.exp(validation_misfit(*point(context)))
        return ExperimentResult("step", {"rows": [{"ecoil": ec, "error_band_m": g * band, "paper_error_band_m": band}
                                                  for ec, band in step.PAPER_BAND_M.items()]})

    def fake_resolution(context):
        return ExperimentResult("resolution", {"rows": [
            {"ecoil": ec, "phase_mean_resolution_m": r, "paper_resolution_m": r}
            for ec, r in resolution.PAPER_RESOLUTION_M.items()]})

    def fake_ablation(context):
        return ExperimentResult("ablation", {"rows": [
            {"force_to_current": f2c, "rmse_m": ablation.PAPER_RMSE_M[f2c], "maxe_m": ablation.PAPER_MAXE_M[f2c],
             "paper_rmse_m": ablation.PAPER_RMSE_M[f2c], "paper_maxe_m": ablation.PAPER_MAXE_M[f2c]}
            for f2c in (True, False)]})

    def fake_identify(context):
        paper = identify.paper_identified()
        return ExperimentResult("identify", {**paper, "fit_percent": 93.4, "paper": paper})

    for module, fake in ((table1, fake_table1), (step, fake_step), (resolution, fake_resolution),
                         (ablation, fake_ablation), (identify, fake_identify)):
        monkeypatch.setattr(module, "EXPERIMENT", fake)
    monkeypatch.setattr(resolution, "ten_nm_resolved_fraction", lambda context: 1.0)
    monkeypatch.setattr(calibration, "Twin", lambda **overrides: overrides)
    monkeypatch.setattr(calibration, "analyze_loop", lambda twin, **_: {"phase_margin_deg": 6.0})


@pytest.mark.parametrize("validation_misfit", [
    lambda n, h: 0.0,
    # validation values that would pull the choice to N = 100 1/s, 1 mN if they entered any cost
    lambda n, h: 0.1 + 4 * math.log(n / 100.0) ** 2 + 4 * (h / 1e-3 - 1.0) ** 2], ids=["at-paper", "pulling"])
def test_the_calibration_choice_never_reads_the_validation_set(monkeypatch, tmp_path, validation_misfit):
    """The whole calibration on stubbed experiments: the fit set's optimum is kept whatever the validation values
    (with them in the cost, the pulling ones would move N to 100 1/s), and no target is in both sets."""
    _stub_experiments(monkeypatch, validation_misfit)
    report = calibration.calibrate(tmp_path, log=lambda msg: None)
    assert report["values"]["control.derivative_filter_per_s"] == 200.0
    assert report["values"]["mechanics.wire_hysteresis_N"] == 0.5e-3
    fit = {row["target"] for row in report["fit_targets"]}
    validation = {row["target"] for row in report["validation_targets"]}
    assert not fit & validation and len(validation) == 2 * len(VALIDATION_SINES) + 2  # RMSE, MAXE; the step bands
    g = math.exp(validation_misfit(200.0, 0.5e-3))  # the stub reached the validation report
    assert all(row["ratio"] == pytest.approx(g, rel=1e-12, abs=0) for row in report["validation_targets"])
