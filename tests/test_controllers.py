"""Controller blocks against hand-computed difference equations (no MuJoCo)."""
import math
import re
import subprocess
import sys

import numpy as np
import pytest

from controllers import (PID, CurrentToVoltage, DacScale, ForceConstantTable, ForceToCurrent, MassSpringDamper, PIDGains,
                         PlantInverse, StageController, StageControllerConfig, shaped_table)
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
    with pytest.raises(ConfigError, match="derivative filter N must be below 2 / Ts = 2000 1/s"):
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
    assert dac.code(1.0) == 3277  # 3276.8 LSB
    assert dac.code(-1.0) == -3277 and dac.code(0.5 * 20.0 / 65536) == 1  # half an LSB rounds up
    assert dac.code(11.0) == 32767 and dac.code(-11.0) == -32768


def _hand_controller(counts, refs, table, *, ecoil=True, gain_a=47.0):
    """Fig. 7 written out sample by sample: FF + printed PID (15, 11500, 1, N = 100) on the main coil, PI (1, 19)
    on F_cmd - G^-1(y) scaled by A on the e-coil, Kf by np.interp (push for F >= 0), the drive inverted with and
    without its -5 mA offset, volts rounded to 305 uV codes. Returns [(code1, code2, F_ff, F_fb, F_meas, F_e)]."""
    m, c, k, ts, kp, ki, kd, n = 0.085, 9.243, 1691.0, 1e-3, 15.0, 11500.0, 1.0, 100.0
    lsb = 20.0 / 65536

    def kf(y, f):
        return np.interp(y, table.position_m, table.push_N_per_A if f >= 0 else table.pull_N_per_A)

    def code(volts):
        return int(min(max(math.floor(volts / lsb + 0.5), -32768), 32767))

    out = []
    r1 = r2 = y1 = y2 = e_prev = None
    integ = deriv = pi_integ = 0.0
    for count, r in zip(counts, refs):
        y = count * 10e-9
        if r1 is None:
            r1 = r2 = r
            y1 = y2 = y
        f_ff = m * (r - 2 * r1 + r2) / ts ** 2 + c * (r - r1) / ts + k * r
        e = r - y
        deriv = (1 - n * ts) * deriv + kp * kd * n * (e - (e if e_prev is None else e_prev))
        f_fb = kp * e + integ + deriv
        integ += kp * ki * ts * e
        e_prev = e
        f_cmd = f_ff + f_fb
        code1 = code(-((f_cmd / kf(y, f_cmd)) + 0.005) / 0.4217)
        f_meas = m * (y - 2 * y1 + y2) / ts ** 2 + c * (y - y1) / ts + k * y
        f_e = (f_cmd - f_meas) + pi_integ
        pi_integ += 19.0 * ts * (f_cmd - f_meas)
        code2 = code(-gain_a * (f_e / kf(y, f_e)) / 0.4217) if ecoil else 0
        out.append((code1, code2, f_ff, f_fb, f_meas, f_e))
        r2, r1, y2, y1 = r1, r, y1, y
    return out


@pytest.mark.parametrize("ecoil, gain_a", [(True, 47.0), (True, 10.0), (False, 47.0)])
def test_stage_controller_equals_the_hand_written_signal_chain(ecoil, gain_a):
    """Codes exactly and forces to 1e-12 over a 10 nm staircase with some encoder noise, push and pull."""
    table = shaped_table(average_N_per_A=13.5, half_gap_fraction=0.05, stroke_m=STROKE)
    ctl = StageController(paper_config(ecoil=ecoil, gain_A=gain_a), table)
    refs = [1e-3 + 10e-9 * (j // 4) - 2e-6 * (j >= 12) for j in range(20)]
    counts = [100000 + (j // 5) + (-1) ** j - 200 * (j >= 13) for j in range(20)]
    hand = _hand_controller(counts, refs, table, ecoil=ecoil, gain_a=gain_a)
    got = []
    for count, r in zip(counts, refs):
        code1, code2 = ctl.step(count, r)
        s = ctl.last
        assert (s.dac1_code, s.dac2_code) == (code1, code2)
        assert s.force_command_N == pytest.approx(s.force_feedforward_N + s.force_feedback_N, rel=1e-12)
        got.append((code1, code2, s.force_feedforward_N, s.force_feedback_N, s.force_measured_N, s.force_ecoil_N))
        f_cmd, kf = s.force_command_N, (lambda f: np.interp(count * 10e-9, table.position_m,
                                                            table.push_N_per_A if f >= 0 else table.pull_N_per_A))
        assert s.current_main_A == pytest.approx(f_cmd / kf(f_cmd), rel=1e-12)
        assert s.current_ecoil_A == (pytest.approx(s.force_ecoil_N / kf(s.force_ecoil_N), rel=1e-12) if ecoil else 0.0)
    assert [g[:2] for g in got] == [h[:2] for h in hand]
    forces = np.array([g[2:] for g in got])
    expected = np.array([h[2:] for h in hand])
    if not ecoil:
        expected[:, 2:] = 0.0
    np.testing.assert_allclose(forces, expected, rtol=1e-12, atol=1e-12)
    assert len({np.sign(f) for f in forces[:, 3]}) > 1 or not ecoil  # the e-coil force takes both signs
    ctl.reset()
    assert ctl.step(counts[0], refs[0]) == got[0][:2]


def test_force_constant_table_csv_round_trip_average_and_scale(tmp_path):
    """The shaped table averages its nominal constant over the stroke (mean of u^2 on [-1, 1] is 1/3, the gap's
    slope averages out); written to CSV and read back it gives the same constants; scaling multiplies both."""
    table = shaped_table(average_N_per_A=13.5, half_gap_fraction=0.05, stroke_m=STROKE)
    assert table.source == "shaped_table" and table.position_m.size == 49  # -6..6 mm every 0.25 mm
    np.testing.assert_allclose(np.diff(table.position_m), 0.25e-3, rtol=1e-9)
    u = table.position_m / 5e-3
    np.testing.assert_allclose(table.pull_N_per_A - table.push_N_per_A, 2 * 0.05 * 13.5 * (1 + 0.4 * u), rtol=1e-12)
    # the common curve droops by 3 % (of u^2 - 1/3) toward the ends: 2 % below the average at +-5 mm
    np.testing.assert_allclose(0.5 * (table.pull_N_per_A + table.push_N_per_A), 13.5 * (1 - 0.03 * (u * u - 1 / 3)),
                               rtol=1e-12)
    path = tmp_path / "kf.csv"
    table.to_csv(path, header_comment="made by a test\nsecond line")
    text = path.read_text().splitlines()
    assert text[:3] == ["# made by a test", "# second line", "position_m,push_N_per_A,pull_N_per_A"]
    back = ForceConstantTable.from_csv(path)
    assert back.source == str(path)
    np.testing.assert_allclose(back.position_m, table.position_m, rtol=1e-6)
    np.testing.assert_allclose(back.push_N_per_A, table.push_N_per_A, atol=1e-6)
    np.testing.assert_allclose(back.pull_N_per_A, table.pull_N_per_A, atol=1e-6)
    assert not list(tmp_path.glob("*.tmp"))
    x = 1.3e-3
    scaled = table.scaled(1.05)
    assert scaled.source == "shaped_table x 1.05"
    assert scaled.constant(x, 1.0) == pytest.approx(1.05 * np.interp(x, table.position_m, table.push_N_per_A), rel=1e-12)
    assert scaled.constant(x, -1.0) == pytest.approx(1.05 * np.interp(x, table.position_m, table.pull_N_per_A), rel=1e-12)
    # held beyond the ends, interpolated between the grid points
    assert table.constant(-7e-3, 1.0) == table.push_N_per_A[0] and table.constant(7e-3, -1.0) == table.pull_N_per_A[-1]
    assert table.constant(table.position_m[3], 1.0) == pytest.approx(table.push_N_per_A[3], rel=1e-15)


def test_force_constant_table_rejects_bad_files(tmp_path):
    bad_header = tmp_path / "h.csv"
    bad_header.write_text("x,push\n0,1\n")
    with pytest.raises(ConfigError, match="header must contain"):
        ForceConstantTable.from_csv(bad_header)
    bad_row = tmp_path / "r.csv"
    bad_row.write_text("position_m,push_N_per_A,pull_N_per_A\n-0.006,13,14\n0.006,abc,14\n")
    with pytest.raises(ConfigError, match="line 3"):
        ForceConstantTable.from_csv(bad_row)
    with pytest.raises(ConfigError, match="push_N_per_A must be positive"):
        ForceConstantTable(np.array([-6e-3, 6e-3]), np.array([13.0, -1.0]), np.array([14.0, 14.0]))
    with pytest.raises(ConfigError, match="pull_N_per_A must be positive"):
        ForceConstantTable(np.array([-6e-3, 6e-3]), np.array([13.0, 13.0]), np.array([0.0, 14.0]))
    with pytest.raises(ConfigError, match="row 3 .* does not exceed row 2"):  # a repeated position
        ForceConstantTable(np.array([-6e-3, 0.0, 0.0, 6e-3]), np.ones(4), np.ones(4))
    with pytest.raises(ConfigError, match="NaN"):
        ForceConstantTable(np.array([-6e-3, 6e-3]), np.array([13.0, np.nan]), np.array([14.0, 14.0]))
    with pytest.raises(ConfigError, match="1-D of equal length"):
        ForceConstantTable(np.array([-6e-3, 6e-3]), np.array([13.0]), np.array([14.0, 14.0]))


def test_central_feedforward_of_a_parabola_is_exact():
    """x = a t^2: central differences give x' = 2 a t and x'' = 2 a exactly; the controller passes r_{k+1} on."""
    a = 3.0
    t = np.arange(6) * TS
    r = a * t * t
    ff = PlantInverse(PAPER_MODEL, TS, "central")
    ctl = StageController(paper_config(feedforward_scheme="central", ecoil=False),
                          shaped_table(average_N_per_A=13.5, half_gap_fraction=0.05, stroke_m=STROKE))
    for k in range(1, 5):
        expected = 0.085 * 2 * a + 9.243 * 2 * a * t[k] + 1691.0 * r[k]
        if k == 1:
            ff.step(r[0], r[1])
            ctl.step(0, r[0], r[1])
        assert ff.step(r[k], r[k + 1]) == pytest.approx(expected, rel=1e-9)
        ctl.step(0, r[k], r[k + 1])
        assert ctl.last.force_feedforward_N == pytest.approx(expected, rel=1e-9)


def test_open_loop_player_writes_each_current_through_the_drive_inverse_then_holds_the_last():
    from controllers.open_loop import OpenLoopCurrent
    from controllers.stage_controller import ControllerSignals
    cfg = paper_config(ecoil=False)
    player = OpenLoopCurrent(cfg, np.array([0.1, -0.2, 0.3]))
    lsb = 20.0 / 65536
    codes = [player.step(0, 0.0) for _ in range(5)]
    hand = [math.floor(-(i + 0.005) / 0.4217 / lsb + 0.5) for i in (0.1, -0.2, 0.3, 0.3, 0.3)]
    assert codes == [(c, 0) for c in hand] and hand[0] == -816
    assert player.last == ControllerSignals(0.0, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0, hand[-1], 0)
    player.reset()
    assert player.last is None and player.step(0, 0.0) == (hand[0], 0)


def test_paper_kp_by_sine_frequency():
    from twin.experiments.table1 import paper_kp
    """Sec. 4.2: Kp 15 at 1 Hz, 125 at 5 Hz, 175 at 10 Hz; the next listed frequency's value in between."""
    assert [paper_kp(f) for f in (0.5, 1.0, 1.5, 5.0, 7.0, 10.0, 20.0)] == [15.0, 15.0, 125.0, 125.0, 175.0, 175.0, 175.0]


def test_table_arrays_are_stored_as_floats():
    table = ForceConstantTable([-6e-3, 6e-3], [13, 13], [14, 14])
    assert {table.position_m.dtype, table.push_N_per_A.dtype, table.pull_N_per_A.dtype} == {np.dtype(float)}


GAIN_HINT = "gains are >= 0 (the sign convention keeps them positive) and bounded far above any stable loop"


@pytest.mark.parametrize("build, message", [
    (lambda: DacScale(30, 10.0), "dac bits must be in [2, 24], got 30; a real DAC has 8 to 20 bits"),
    (lambda: DacScale(16, 0.0), "dac half_range_V must be in [0.001, 100] V, got 0 V"),
    (lambda: ForceToCurrent(shaped_table(average_N_per_A=13.5, half_gap_fraction=0.05, stroke_m=STROKE), True, 0.0),
     "average_N_per_A must be positive and finite, got 0 N/A"),
    (lambda: CurrentToVoltage(-1.0, -0.005), "transconductance_A_per_V must be positive and finite, "
                                                              "got -1 A/V"),
    (lambda: MassSpringDamper(0.0, 9.243, 1691.0), "mass_kg must be positive and finite, got 0 kg"),
    (lambda: MassSpringDamper(0.085, -1.0, 1691.0), "damping_N_s_per_m must be >= 0, got -1"),
    (lambda: MassSpringDamper(0.085, 9.243, float("inf")), "stiffness_N_per_m must be positive and finite, got inf N/m"),
    (lambda: PlantInverse(PAPER_MODEL, 0.0), "sample_time_s must be positive and finite, got 0 s"),
    (lambda: PlantInverse(PAPER_MODEL, TS, "forward"), "derivative scheme must be one of ('backward', 'central'), "
                                                              "got 'forward'"),
    (lambda: paper_config(sample_time_s=-1e-3), "sample_time_s must be positive and finite, got -0.001 s"),
    (lambda: paper_config(gain_A=0.0), "gain_A must be positive and finite, got 0; A is the e-coil's "
                                                "amplification, 1 to 100 in Sec. 4.4"),
    (lambda: paper_config(encoder_resolution_m=0.0), "encoder_resolution_m must be positive and finite, got 0 m"),
    (lambda: PIDGains(1.0, 0.0, 0.0, 100.0, "ideal"), "PID form must be one of ('printed', 'parallel'), got 'ideal'"),
    (lambda: PIDGains(1.0, float("nan"), 0.0, 100.0, "printed"), "PID gain ki must be in [0, 1e+06], got nan; " + GAIN_HINT),
    (lambda: PIDGains(float("inf"), 0.0, 0.0, 100.0, "printed"), "PID gain kp must be in [0, 1e+06], got inf; " + GAIN_HINT),
    (lambda: PIDGains(1e308, 0.0, 0.0, 100.0, "printed"), "PID gain kp must be in [0, 1e+06], got 1e+308; " + GAIN_HINT),
    (lambda: PID(PIDGains(1.0, 0.0, 1.0, 2000.0, "printed"), TS), "derivative filter N must be below 2 / "
                                                                                "Ts = 2000 1/s for a stable derivative filter, got 2000 1/s"),
])
def test_bad_controller_settings_name_the_parameter_value_and_range(build, message):
    with pytest.raises(ConfigError, match="^" + re.escape(message) + "$"):
        build()


def test_limits_are_inclusive_where_the_physics_allows():
    """No damping is a valid model; a PI (kd = 0) has no derivative filter to destabilize."""
    assert MassSpringDamper(0.085, 0.0, 1691.0).damping_N_s_per_m == 0.0
    assert MassSpringDamper(0.085, 0.5, 1691.0).damping_N_s_per_m == 0.5
    assert PID(PIDGains(1.0, 19.0, 0.0, 3000.0, "printed"), TS).step(1.0) == 1.0
    with pytest.raises(ConfigError, match="cover the stroke"):  # the negative end alone missing
        ForceConstantTable(np.array([-4e-3, 6e-3]), np.array([13.0, 13.0]), np.array([14.0, 14.0])).check_covers(5e-3)
    assert ForceConstantTable(np.array([-6e-3, 6e-3]), np.array([0.5, 0.5]), np.array([0.6, 0.6])).constant(0, 1) == 0.5


def test_blocks_on_different_timebases_are_refused_where_they_combine(twin):
    """A controller built for a 2 ms loop cannot run the twin's 1 ms loop (Sec. 3.1: 1 kHz); the error names both."""
    from dataclasses import replace
    from controllers import StageController
    from controllers.timebase import common_timebase
    from twin import Sine
    assert common_timebase(a=1e-3, b=None, c=1e-3) == 1e-3
    slow = StageController(replace(twin.controller_config(), sample_time_s=2e-3), twin.controller_table)
    with pytest.raises(ConfigError, match="controller 2 ms, loop 1 ms"):
        twin.run(Sine(), duration=1.0, controller=slow)


def test_a_controller_returning_codes_that_are_not_whole_numbers_is_named(twin):
    """The Controller protocol's codes are integers (a DAC takes a count); a float is refused at its sample, with
    the values, not truncated (an int-like numpy integer is a whole number and runs)."""
    from twin import Sine

    class Rounding:
        def __init__(self, code):
            self.code = code

        def reset(self):
            pass

        def step(self, encoder_count, reference_m, next_reference_m=None):
            return self.code, 0

    with pytest.raises(ConfigError, match=r"returned DAC codes 3.7, 0 at sample 0; a controller returns two integers"):
        twin.run(Sine(), duration=0.1, controller=Rounding(3.7))
    assert twin.run(Sine(), duration=0.1, transient_s=0.0, controller=Rounding(np.int64(3))).trace.dac1_code[5] == 3
