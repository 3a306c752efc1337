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


def test_shortlist_keeps_the_grid_points_within_its_fraction_of_the_lowest_cost():
    grid = [(0.030, 200.0, 0.5e-3), (0.020, 300.0, 0.5e-3), (0.0334, 150.0, 0.25e-3), (0.0333, 100.0, 0.5e-3)]
    assert calibration.shortlist(grid, 2 / 3) == [(0.020, 300.0, 0.5e-3), (0.030, 200.0, 0.5e-3),
                                                  (0.0333, 100.0, 0.5e-3)]
    assert calibration.shortlist(grid, 0.0) == [(0.020, 300.0, 0.5e-3)]
