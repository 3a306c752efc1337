"""DACs, summing amplifier, current drive, encoder and the seeded disturbances."""
import math

import mujoco
import numpy as np
import pytest

from twin.hardware.electronics import CurrentDriveModel, Dac, DriveLag, SummingAmplifierModel
from twin.hardware.encoder import EncoderModel
from twin.plant.model import StagePhysics
from twin.params import CurrentDrive, Dacs, Encoder, SummingAmplifier

LSB = 20.0 / 65536


def test_dac_lsb_and_clipping():
    dac = Dac(Dacs())
    assert dac.scale.lsb_V == pytest.approx(305.176e-6, rel=1e-5)
    assert dac.volts(1) == (pytest.approx(LSB), False)
    assert dac.volts(40000) == (pytest.approx(32767 * LSB), True)
    assert dac.volts(-40000) == (pytest.approx(-10.0), True)


def test_dac_inl_bow_is_largest_at_mid_scale():
    dac = Dac(Dacs(inl_lsb=2.0), np.random.default_rng(0))
    assert dac.volts(0)[0] == pytest.approx(2.0 * LSB)
    assert dac.volts(-32768)[0] == pytest.approx(-10.0)


def test_summing_amplifier_eq4_with_A_47():
    amp = SummingAmplifierModel(SummingAmplifier(), 47.0, np.random.default_rng(0))
    assert amp.r2_ohm == pytest.approx(470e3)
    v1, v2 = 1000 * LSB, -2000 * LSB
    v, clipped = amp.drive_voltage(v1, v2, 0.0, 0.0, 0.0)
    assert v == pytest.approx(-(v1 + v2 / 47.0)) and not clipped
    assert amp.drive_voltage(10.0, 10.0 * 47, 0.0, 0.0, 0.0) == (-15.0, True)


def test_resistor_tolerance_stays_within_one_percent():
    amp = SummingAmplifierModel(SummingAmplifier(resistor_tolerance=0.01), 47.0, np.random.default_rng(3))
    assert abs(amp.r2_ohm / 470e3 - 1) <= 0.01 and abs(amp.r1_ohm / 10e3 - 1) <= 0.01
    assert amp.gain2 != pytest.approx(1 / 47.0, rel=1e-6)


def test_current_drive_transconductance_and_limits():
    drive = CurrentDriveModel(CurrentDrive(), 11.9)
    assert drive.current(1.0, 0.0, 0.0) == (pytest.approx(0.4217 - 0.005), False)
    assert drive.current(15.0, 0.0, 0.0)[1]  # 6.3 A asked: limited
    assert drive.current(15.0, 0.0, 0.0)[0] == pytest.approx(24.0 / 11.9)  # compliance: R i <= 24 V
    wide = CurrentDriveModel(CurrentDrive(compliance_voltage_V=100.0), 11.9)
    assert wide.current(15.0, 0.0, 0.0) == (4.0, True)
    assert wide.current(-15.0, 0.0, 0.0) == (-4.0, True)
    # back-EMF Kf v eats into the compliance in the direction of motion
    assert drive.current(15.0, 0.0, 2.0)[0] == pytest.approx(22.0 / 11.9)


def test_drive_lag_is_the_exact_first_order_response_and_hands_the_physics_its_hat_averages():
    """tau = 1/(2 pi 5 kHz) = 31.8 us; each physics step gets the current averaged with the hat weight
    (1 - |t - t_n| / h) / h, here checked against a numerical quadrature of the analytic exponential."""
    tau, h, ts = 1.0 / (2 * math.pi * 5000.0), 1e-4, 1e-3
    lag = DriveLag(tau, h, 10)
    first, second = lag.substep_currents(1.0), lag.substep_currents(-0.3)
    i_end = 1.0 - math.exp(-ts / tau)

    def current(t):
        rising = np.where(t < 0, 0.0, 1.0 - np.exp(-np.clip(t, 0, None) / tau))
        return np.where(t < ts, rising, -0.3 + (i_end + 0.3) * np.exp(-(t - ts) / tau))

    for k, averages in ((0, first), (1, second)):
        for n, value in enumerate(averages):
            tn = k * ts + n * h
            t = np.linspace(tn - h, tn + h, 200001)
            assert value == pytest.approx(np.trapezoid(current(t) * (1 - np.abs(t - tn) / h), t) / h, abs=1e-9)
    assert lag.current_A == pytest.approx(-0.3 + (i_end + 0.3) * math.exp(-ts / tau), rel=1e-12)
    assert len(first) == 7  # steps 7-9 differ from the command by < 1e-9 of the step: handed the command


def test_encoder_quantization_and_overspeed():
    enc = EncoderModel(Encoder())
    assert [enc.count(x) for x in (0.0, 4.9e-9, 5.1e-9, 12.4e-9, -12.4e-9, 1e-3)] == [0, 0, 1, 1, -1, 100000]
    assert not enc.overspeed(0.065) and enc.overspeed(0.0651) and enc.overspeed(-0.07)


def test_open_loop_overspeed_event_is_recorded(twin):
    _, events = twin.run_open_loop(0.3, duration=0.1)  # a 2.3 mm current step: the head jumps at > 0.065 m/s
    assert any(e.kind == "encoder_overspeed" for e in events)


def _noisy(twin, seed):
    noisy = twin.with_overrides(**{"disturbances.d3.level": 1e-4, "disturbances.d5.level": 1e-3})
    trace, _ = noisy.run_open_loop(0.05, duration=0.2, seed=seed)
    return trace.true_position_m


def test_same_seed_bit_identical_other_seed_different(twin):
    a, b, c = _noisy(twin, 7), _noisy(twin, 7), _noisy(twin, 8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_force_constant_error_d4_scales_the_static_displacement(twin):
    from twin.sim.api import static_position_m
    exact = twin.with_overrides(**{"disturbances.d4.offset": 0.0, "mechanics.wire_hysteresis_N": 0.0})
    scaled = exact.with_overrides(**{"disturbances.d4.offset": 0.05})
    base_trace, _ = exact.run_open_loop(0.1, duration=1.0)
    d4_trace, _ = scaled.run_open_loop(0.1, duration=1.0)
    k = twin.params.mechanics.stiffness_N_per_m + twin.params.mechanics.wire_stiffness_N_per_m
    # the same DAC code, hence the same current, in both runs: the ratio of positions is the ratio of statics
    i = base_trace.current_A[-1]
    expected = static_position_m(twin.plant_table.scaled(1.05), i, k) / static_position_m(twin.plant_table, i, k)
    assert d4_trace.true_position_m[-1] / base_trace.true_position_m[-1] == pytest.approx(expected, rel=1e-6)


def _hold_codes(twin, code1: int, code2: int, samples: int = 1500) -> float:
    from twin.plant.actuator import lorentz_gain_installed
    from twin.hardware.stage_hardware import StageHardware
    hw = StageHardware(twin.params, twin.model)
    with lorentz_gain_installed():
        for _ in range(samples):
            hw.write_dacs(code1, code2)
            hw.advance()
    return hw.physics.head_position_m


def test_one_dac_lsb_moves_the_head_by_eq2(twin):
    """Eq. 2 in the simulation: one DAC1 LSB moves the head by LSB T Kf / k, one DAC2 LSB by A = 47 times less.

    Exactly, the step is the difference of two static positions (k x = Kf(x) i): the table's slope makes it
    2 % smaller than Eq. 2's constant-Kf value at 1.9 mm, where i dKf/dx = -36 N/m adds to k = 1691 N/m.
    """
    lsb, t, offset = 20.0 / 65536, 0.4217, -0.005
    base = -2000  # V_drive = +0.61 V (the summer inverts): a push current of 0.25 A
    i0 = t * (-base * lsb) + offset
    x0 = _hold_codes(twin, base, 0)
    assert x0 == pytest.approx(twin.static_position_m(i0), rel=1e-6)
    step1 = _hold_codes(twin, base - 1, 0) - x0
    step2 = _hold_codes(twin, base, -1) - x0
    assert step1 == pytest.approx(twin.static_position_m(i0 + t * lsb) - x0, rel=1e-4)  # 0.92 um: coil only
    assert step2 == pytest.approx(twin.static_position_m(i0 + t * lsb / 47.0) - x0, rel=1e-3)  # 20 nm: e-coil
    kf = twin.plant_table.constant(x0, 1.0)
    assert step1 == pytest.approx(lsb * t * kf / 1691.0, rel=0.025)  # Eq. 2 itself


def test_dac_dnl_option_draws_per_code_errors_of_the_stated_rms():
    dac = Dac(Dacs(dnl_lsb=0.5), np.random.default_rng(1))
    errors = dac.error_V / LSB
    assert errors.size == 65536
    assert np.std(errors) == pytest.approx(0.5, rel=0.02)  # 65536 draws: the rms is known to 0.3 %
    assert dac.volts(1)[0] == pytest.approx(LSB * (1 + errors[32769]))


def test_encoder_reads_the_scale_so_a_head_tilt_shows_as_abbe_error(twin):
    """The scale sits 24.5 mm off the axis: a tilt theta about z moves its reading by -0.0245 m * theta."""
    ph = StagePhysics(twin.model)
    theta = 1e-6
    ph.data.qpos[twin.model.jnt_qposadr[twin.model.joint("head_tilt_z").id]] = theta
    ph.sync()
    assert ph.head_position_m == 0.0
    assert ph.scale_position_m == pytest.approx(-0.0245 * theta, rel=1e-6)
