"""Controller blocks against hand-computed difference equations (no MuJoCo)."""
import math
import subprocess
import sys

import numpy as np
import pytest

from controllers import (PID, CurrentToVoltage, DacScale, ForceToCurrent, MassSpringDamper, PIDGains, PlantInverse,
                         StageController, StageControllerConfig, shaped_table)
from controllers.errors import ConfigError

TS = 1e-3
PAPER_MODEL = MassSpringDamper(0.085, 9.243, 1691.0)  # Sec. 4.1
STROKE = 5e-3  # Sec. 5.3


def paper_config(**changes) -> StageControllerConfig:
    """The controller as Sec. 3.3 / 4.2 set it up, literal values from the paper."""
    values = dict(sample_time_s=TS, pid=PIDGains(15.0, 11500.0, 1.0, 100.0, "printed"),
                  ecoil_pi=PIDGains(1.0, 19.0, 0.0, 100.0, "printed"), ecoil=True, gain_A=47.0, model=PAPER_MODEL,
                  feedforward_scheme="backward", force_to_current=True, average_N_per_A=13.5,
                  drive=CurrentToVoltage(0.4217, -0.005), dac=DacScale(16, 10.0), encoder_resolution_m=10e-9)
    return StageControllerConfig(**{**values, **changes})


def test_controllers_package_never_imports_mujoco():
    code = "import sys, controllers; assert 'mujoco' not in sys.modules, 'controllers imported mujoco'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_pid_printed_form_step_response():
    kp, ki, kd, n = 15.0, 11500.0, 1.0, 100.0
    pid = PID(PIDGains(kp, ki, kd, n, "printed"), TS)
    errors = [0.0, 1.0, 1.0, 1.0, 1.0]
    out = [pid.step(e) for e in errors]
    # hand-computed: I_k = Kp Ki Ts sum_{j<k} e_j ; D_k = (1 - N Ts) D_{k-1} + Kp Kd N (e_k - e_{k-1})
    integ, deriv, prev, expected = 0.0, 0.0, 0.0, []
    for e in errors:
        deriv = (1 - n * TS) * deriv + kp * kd * n * (e - prev)
        expected.append(kp * e + integ + deriv)
        integ += kp * ki * TS * e
        prev = e
    assert out == pytest.approx(expected, rel=1e-12)
    assert out[1] == pytest.approx(kp * (1 + kd * n))  # the derivative kick of a unit step: Kp (1 + Kd N)
    assert out[2] == pytest.approx(kp * (1 + ki * TS + kd * n * (1 - n * TS)))


def test_pid_ramp_integrates_as_forward_euler():
    pid = PID(PIDGains(2.0, 10.0, 0.0, 100.0, "printed"), TS)
    ramp = np.arange(6) * 1e-3
    out = [pid.step(e) for e in ramp]
    expected = [2.0 * e + 2.0 * 10.0 * TS * ramp[:k].sum() for k, e in enumerate(ramp)]
    assert out == pytest.approx(expected, rel=1e-12)


def test_pid_parallel_form_does_not_scale_integral_and_derivative_by_kp():
    pid = PID(PIDGains(15.0, 11500.0, 1.0, 100.0, "parallel"), TS)
    pid.step(0.0)
    assert pid.step(1.0) == pytest.approx(15.0 + 1.0 * 100.0)
    assert pid.step(1.0) == pytest.approx(15.0 + 11500.0 * TS + 100.0 * (1 - 100.0 * TS))


def test_pid_reset_and_bad_gains():
    pid = PID(PIDGains(1.0, 1.0, 0.0, 100.0, "printed"), TS)
    pid.step(1.0)
    pid.reset()
    assert (pid.integral, pid.derivative, pid.previous_error) == (0.0, 0.0, None)
    with pytest.raises(ConfigError, match="kp"):
        PIDGains(-1.0, 0.0, 0.0, 100.0, "printed")
    with pytest.raises(ConfigError, match="N\\*Ts"):
        PID(PIDGains(1.0, 0.0, 1.0, 3000.0, "printed"), TS)


def test_feedforward_of_a_sine_is_the_backward_difference_plant_inverse():
    m = MassSpringDamper(0.085, 9.243, 1691.0)
    ff = PlantInverse(m, TS)
    t = np.arange(50) * TS
    r = 0.5e-3 * np.sin(2 * math.pi * 5.0 * t)
    out = np.array([ff.step(x) for x in r])
    k = np.arange(2, 50)
    vel = (r[k] - r[k - 1]) / TS
    acc = (r[k] - 2 * r[k - 1] + r[k - 2]) / TS ** 2
    assert out[2:] == pytest.approx(0.085 * acc + 9.243 * vel + 1691.0 * r[k], rel=1e-12, abs=1e-15)
    # and it approaches the continuous inverse to O(Ts): at 5 Hz the phase error is w Ts = 3 %
    w = 2 * math.pi * 5.0
    exact = 0.5e-3 * ((1691.0 - 0.085 * w * w) * np.sin(w * t) + 9.243 * w * np.cos(w * t))
    assert np.max(np.abs(out[5:] - exact[5:])) < 0.05 * np.max(np.abs(exact))


def test_feedforward_central_scheme_needs_the_next_sample():
    ff = PlantInverse(PAPER_MODEL, TS, "central")
    with pytest.raises(ConfigError, match="next reference"):
        ff.step(0.0)
    ff.reset()
    ff.step(0.0, 1e-6)
    assert ff.step(1e-6, 2e-6) == pytest.approx(9.243 * 1e-6 / TS + 1691.0 * 1e-6)


def test_force_to_current_uses_push_and_pull_on_either_side_of_zero():
    table = shaped_table(average_N_per_A=13.5, half_gap_fraction=0.05, stroke_m=STROKE)
    block = ForceToCurrent(table, True, 13.5)
    x = 1e-3
    assert block.current(1.0, x) == pytest.approx(1.0 / np.interp(x, table.position_m, table.push_N_per_A))
    assert block.current(-1.0, x) == pytest.approx(-1.0 / np.interp(x, table.position_m, table.pull_N_per_A))
    assert block.current(0.0, x) == 0.0
    assert ForceToCurrent(table, False, 13.5).current(1.35, x) == pytest.approx(0.1)


def test_current_to_voltage_inverts_the_drive():
    c2v = CurrentToVoltage(0.4217, -0.005)
    v = c2v.voltage(0.1)
    assert 0.4217 * v - 0.005 == pytest.approx(0.1)
    assert c2v.voltage(0.1, include_offset=False) == pytest.approx(0.1 / 0.4217)


def test_dac_scale_codes():
    dac = DacScale(16, 10.0)
    assert dac.lsb_V == pytest.approx(20.0 / 65536)
    assert dac.code(1.0) == round(1.0 / dac.lsb_V)
    assert dac.code(11.0) == 32767 and dac.code(-11.0) == -32768


def test_electronic_coil_output_is_scaled_by_A():
    table = shaped_table(average_N_per_A=13.5, half_gap_fraction=0.05, stroke_m=STROKE)
    cfg = paper_config()
    ctl = StageController(cfg, table)
    for count, r in [(0, 0.0), (0, 1e-6), (50, 2e-6), (150, 3e-6)]:
        code1, code2 = ctl.step(count, r)
    s = ctl.last
    y = 150 * 10e-9
    i_e = s.force_ecoil_N / table.constant(y, s.force_ecoil_N)
    assert s.current_ecoil_A == pytest.approx(i_e)
    assert code2 == cfg.dac.code(-47.0 * i_e / 0.4217)
    assert code1 == cfg.dac.code(-(s.current_main_A + 0.005) / 0.4217)
    assert s.force_command_N == pytest.approx(s.force_feedforward_N + s.force_feedback_N)
    off = StageController(paper_config(ecoil=False), table)
    assert off.step(0, 1e-6)[1] == 0
