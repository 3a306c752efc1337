"""The physics is converged: metrics do not move when the step is refined, and the open loop has the continuous
plant's phase (no delay or lead from the integrator)."""
import math

import numpy as np
import pytest

from twin import Sine, Twin
from twin.plant.model import _matrices, tendon_jacobian

QUIET = {"disturbances.d3.level": 0.0, "disturbances.d5.level": 0.0}
LINEAR = {**QUIET, "mechanics.wire_hysteresis_N": 0.0, "disturbances.d4.offset": 0.0}  # no path-dependent force


def test_tracking_error_is_the_same_at_a_five_times_finer_step():
    """The paper's hardest row (0.5 mm, 10 Hz, Kp 175, coil only): RMSE within 2 % at 1e-4 s and 2e-5 s."""
    sine = Sine(amplitude=0.5e-3, frequency=10.0)
    rmse = [Twin(**QUIET, **{"mechanics.physics_timestep_s": h}).run(sine, duration=1.5, kp=175.0, ecoil=False,
                                                                      transient_s=0.5).rmse
            for h in (1e-4, 2e-5)]
    assert rmse[0] == pytest.approx(rmse[1], rel=0.02)


@pytest.mark.parametrize("frequency_hz", [10.0, 50.0])
def test_open_loop_phase_is_the_continuous_plant_and_drive_lag(frequency_hz, tmp_path):
    """Head position against a sinusoidal current command: phase of ZOH x drive lag x compliance J (K - w^2 M +
    j w C)^-1 J^T of the model's own matrices, to within 3 us of delay.

    A flat 13.5 N/A table (push = pull, no position dependence) keeps the force linear in the current, and a
    24-bit DAC keeps rounding out of the phase: what is left to differ is the integration.
    """
    flat = tmp_path / "flat.csv"
    flat.write_text("position_m,push_N_per_A,pull_N_per_A\n-0.006,13.5,13.5\n0.006,13.5,13.5\n")
    tw = Twin(**LINEAR, **{"dac.bits": 24, "coil.force_table": str(flat)})
    ts, n_periods = tw.params.control.sample_time_s, 20
    w = 2 * math.pi * frequency_hz
    n = int(round(n_periods / frequency_hz / ts)) + 500
    t = np.arange(n) * ts
    trace, _ = tw.run_open_loop(0.1 * np.sin(w * t), duration=n * ts)
    keep = t >= 0.5  # the mechanical transient (time constant 2 m / c = 18 ms) has died out
    basis = np.column_stack([np.sin(w * t[keep]), np.cos(w * t[keep]), np.ones(keep.sum())])
    a, b, _ = np.linalg.lstsq(basis, trace.true_position_m[keep], rcond=None)[0]
    measured = complex(a, b)  # x = Re(X e^{jwt}) / j-convention: a sin + b cos = Im((a + j b) e^{jwt})
    mass, stiff, damp = _matrices(tw.model)
    j = tendon_jacobian(tw.model)
    compliance = j @ np.linalg.solve(stiff - w * w * mass + 1j * w * damp, j)
    zoh = math.sin(w * ts / 2) / (w * ts / 2) * np.exp(-1j * w * ts / 2)
    lag = 1.0 / (1.0 + 1j * w * tw.params.drive.time_constant_s)
    expected = zoh * lag * compliance * 13.5 * 0.1
    assert abs(measured) == pytest.approx(abs(expected), rel=1e-3)
    delay_error_s = (np.angle(measured) - np.angle(expected)) / w
    assert abs(delay_error_s) < 3e-6, f"{delay_error_s * 1e6:.2f} us"
