"""python-control objects of the loop: the blocks carry dt = Ts and are the paper's difference equations, and
control.stability_margins on them gives the margins ``twin analyze loop`` reports for its analytic loop."""
import math

import control
import numpy as np
import pytest

from twin.interop.control import band, controller_blocks, measured_loop, open_loop
from twin.studies.loop_analysis import analyze_loop

TS = 1e-3


def test_the_blocks_are_discrete_at_ts_and_the_papers_difference_equations(twin):
    config = twin.controller_config(ecoil=True)
    blocks = controller_blocks(config)
    assert sorted(blocks) == ["ecoil_pi", "feedforward", "g_inverse", "pid", "plant"]
    assert all(b.dt == TS for b in blocks.values())
    c = twin.params.control
    z = np.exp(2j * math.pi * np.array([1.0, 10.0, 100.0]) * TS)
    n = c.derivative_filter_per_s  # Sec. 3.3's printed PID, forward-Euler integrator and filter, by hand
    pid = c.kp * (1 + c.ki * TS / (z - 1) + c.kd * n / (1 + n * TS / (z - 1)))
    assert np.allclose(blocks["pid"](z), pid, rtol=1e-12)
    assert np.allclose(blocks["ecoil_pi"](z), c.ecoil_kp * (1 + c.ecoil_ki * TS / (z - 1)), rtol=1e-12)
    m, b, k = c.model_mass_kg, c.model_damping_N_s_per_m, c.model_stiffness_N_per_m  # backward differences
    assert np.allclose(blocks["g_inverse"](z), m * (1 - 1 / z) ** 2 / TS**2 + b * (1 - 1 / z) / TS + k, rtol=1e-12)
    assert control.dcgain(blocks["plant"]) == pytest.approx(1 / k, rel=1e-9)  # a ZOH keeps the static gain


@pytest.mark.parametrize("kp, ecoil", [(175.0, False), (15.0, True)])
def test_stability_margins_match_the_reports_analytic_margins(twin, kp, ecoil):
    report = analyze_loop(twin, kp=kp, ecoil=ecoil, quick=True)
    gm, pm, *_ = control.stability_margins(band(open_loop(twin.variant((("control.kp", kp),)).controller_config(ecoil=ecoil))))
    assert pm == pytest.approx(report["analytic"]["phase_margin_deg"], abs=0.1)
    assert 20 * math.log10(gm) == pytest.approx(report["analytic"]["gain_margin_db"], abs=0.1)
    measured = measured_loop(report, TS)  # the twin's loop at its lines, omega in rad/s
    assert measured.dt == TS
    f = np.array(report["frequencies_hz"])
    line = int(np.flatnonzero(f == 10.0)[0])
    value = measured.eval(2 * math.pi * 10.0)
    assert 20 * math.log10(abs(value)) == pytest.approx(report["open_loop_magnitude_db"][line], abs=1e-9)
    assert math.degrees(np.angle(value)) == pytest.approx(
        (report["open_loop_phase_deg"][line] + 180) % 360 - 180, abs=1e-9)
