"""DACs, summing amplifier, current drive, encoder and the seeded disturbances."""
import math

import mujoco
import numpy as np
import pytest
import scipy.signal

from conftest import STIFFNESS_N_PER_M, kf_reference, static_reference_m

from twin.hardware.electronics import CurrentDriveModel, Dac, DriveLag, SummingAmplifierModel
from twin.hardware.encoder import EncoderModel
from twin.hardware.stage_hardware import StageHardware
from twin.plant.model import StagePhysics
from twin.params import CurrentDrive, Dacs, Encoder, SummingAmplifier

LSB = 20.0 / 65536


def test_dac_lsb_and_saturation_at_the_end_codes():
    """Codes -32768..32767 pass unclipped; one code beyond either end clips to it and raises the flag."""
    dac = Dac(Dacs())
    assert dac.scale.lsb_V == pytest.approx(305.176e-6, rel=1e-5)
    assert dac.volts(1) == (pytest.approx(LSB, rel=1e-12), False)
    assert dac.volts(32767) == (pytest.approx(32767 * LSB, rel=1e-12), False)
    assert dac.volts(32768) == (pytest.approx(32767 * LSB, rel=1e-12), True)
    assert dac.volts(40000) == (pytest.approx(32767 * LSB, rel=1e-12), True)
    assert dac.volts(-32768) == (pytest.approx(-10.0, rel=1e-12), False)
    assert dac.volts(-32769) == (pytest.approx(-10.0, rel=1e-12), True)


@pytest.mark.parametrize("code, bow_lsb", [
    (0, 2.0), (16384, 1.5), (-16384, 1.5), (8192, 2.0 * (1 - 1 / 16)), (-32768, 0.0),
    (32767, 2.0 * (1 - (32767 / 32768) ** 2)),
])
def test_dac_inl_is_a_parabolic_bow_of_the_stated_peak(code, bow_lsb):
    """INL 2 LSB: error = 2 (1 - u^2) LSB with u = code / 32768: the peak at mid-scale, zero at the ends."""
    v, clipped = Dac(Dacs(inl_lsb=2.0), np.random.default_rng(0)).volts(code)
    assert (v - code * LSB) / LSB == pytest.approx(bow_lsb, abs=1e-9) and not clipped


def test_dac_inl_and_dnl_add():
    """With both options the per-code error is the bow plus the same seeded DNL draws as without the bow."""
    dnl_only = Dac(Dacs(dnl_lsb=0.5), np.random.default_rng(1)).error_V / LSB
    both = Dac(Dacs(inl_lsb=1.0, dnl_lsb=0.5), np.random.default_rng(1)).error_V / LSB
    u = np.arange(-32768, 32768) / 32768
    np.testing.assert_allclose(both - dnl_only, 1.0 - u * u, atol=1e-9)


def test_summing_amplifier_eq4_with_A_47():
    amp = SummingAmplifierModel(SummingAmplifier(), 47.0 * SummingAmplifier().rf_ohm, np.random.default_rng(0))
    assert amp.r2_ohm == pytest.approx(470e3)
    v1, v2 = 1000 * LSB, -2000 * LSB
    v, clipped = amp.drive_voltage(v1, v2, 0.0, 0.0, 0.0)
    assert v == pytest.approx(-(v1 + v2 / 47.0)) and not clipped
    assert amp.drive_voltage(10.0, 10.0 * 47, 0.0, 0.0, 0.0) == (-15.0, True)


def test_resistor_tolerance_stays_within_one_percent():
    amp = SummingAmplifierModel(SummingAmplifier(resistor_tolerance=0.01), 47.0 * SummingAmplifier().rf_ohm,
                                np.random.default_rng(3))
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
    # back-EMF Kf v eats into the compliance in the direction of motion and adds to it against it
    assert drive.current(15.0, 0.0, 2.0) == (pytest.approx(22.0 / 11.9, rel=1e-12), True)
    assert drive.current(-15.0, 0.0, 2.0) == (pytest.approx(-26.0 / 11.9, rel=1e-12), True)
    assert drive.current(-15.0, 0.0, -2.0) == (pytest.approx(-22.0 / 11.9, rel=1e-12), True)


def test_drive_lag_is_the_exact_first_order_response_and_hands_the_physics_its_hat_averages():
    """tau = 1/(2 pi 5 kHz) = 31.8 us; each physics step gets the current averaged with the hat weight
    (1 - |t - t_n| / h) / h, here checked against a numerical quadrature of the analytic exponential."""
    tau, h, ts = 1.0 / (2 * math.pi * 5000.0), 1e-4, 1e-3
    lag = DriveLag(tau, h, 10)
    first = lag.step_currents(*lag.hold(1.0))
    second = lag.step_currents(*lag.hold(-0.3))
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
    exact = twin.with_overrides(**{"disturbances.d4.offset": 0.0, "mechanics.wire_hysteresis_N": 0.0})
    scaled = exact.with_overrides(**{"disturbances.d4.offset": 0.05})
    base_trace, _ = exact.run_open_loop(0.1, duration=1.0)
    d4_trace, _ = scaled.run_open_loop(0.1, duration=1.0)
    # the same DAC code, hence the same current, in both runs: the ratio of positions is the ratio of statics
    i = base_trace.current_A[-1]
    assert base_trace.true_position_m[-1] == pytest.approx(static_reference_m(i), rel=1e-6)
    assert d4_trace.true_position_m[-1] == pytest.approx(static_reference_m(i, scale=1.05), rel=1e-6)


def _hold_codes(twin, code1: int, code2: int, samples: int = 1500) -> float:
    from twin.plant.actuator import lorentz_gain_installed
    from twin.hardware.stage_hardware import StageHardware
    hw = _hardware(twin)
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
    assert x0 == pytest.approx(static_reference_m(i0), rel=1e-6)
    step1 = _hold_codes(twin, base - 1, 0) - x0
    step2 = _hold_codes(twin, base, -1) - x0
    assert step1 == pytest.approx(static_reference_m(i0 + t * lsb) - x0, rel=1e-4)  # 0.92 um: coil only
    assert step2 == pytest.approx(static_reference_m(i0 + t * lsb / 47.0) - x0, rel=1e-3)  # 20 nm: e-coil
    kf = kf_reference(x0, 1.0)
    assert step1 == pytest.approx(lsb * t * kf / STIFFNESS_N_PER_M, rel=0.025)  # Eq. 2 itself, the plant's k


def test_dac_dnl_option_draws_per_code_errors_of_the_stated_rms():
    dac = Dac(Dacs(dnl_lsb=0.5), np.random.default_rng(1))
    errors = dac.error_V / LSB
    assert errors.size == 65536
    assert np.std(errors) == pytest.approx(0.5, rel=0.02)  # 65536 draws: the rms is known to 0.3 %
    assert dac.volts(1)[0] == pytest.approx(LSB * (1 + errors[32769]))


# the plant's force gain (d4) and the wires' hysteresis off: the references use the table as it is
EXACT = {"disturbances.d4.offset": 0.0, "mechanics.wire_hysteresis_N": 0.0}


def _hardware(twin, **overrides):
    from twin.hardware.stage_hardware import StageHardware
    tw = twin.with_overrides(**{**EXACT, **overrides})
    return StageHardware(tw.params, tw.model, summer_r2_ohm=tw.params.summing.built_r2_ohm(tw.params.control.gain_A))


def test_encoder_reads_the_scale_so_a_head_tilt_shows_as_abbe_error(twin):
    """A torque tilts the head about z; the scale, 24.5 mm off the axis (and 5 mm ahead), reads the tilt.

    tau = 1 mN m on the tilt stiffness I (2 pi 203.5 Hz)^2 = 17.98 N m/rad gives theta = 5.6e-5 rad, so the
    scale moves by 0.005 (cos theta - 1) - 0.0245 sin theta = -1.36 um: 136 counts, while the head's x stays.
    """
    from twin.plant.actuator import lorentz_gain_installed
    hw = _hardware(twin)
    ph = hw.physics
    tau = 1e-3
    ph.xfrc_applied[ph.head_body, 5] = tau  # torque about z; advance() writes only the x force d5
    with lorentz_gain_installed():
        for _ in range(1000):  # 1 s: the tilt mode (zeta 1 %, 1279 rad/s) decays by e^-12.8
            hw.write_dacs(-39, 0)  # cancels the drive's -5 mA offset to 19 uA
            hw.advance()
    theta = tau / (1.1e-5 * (2 * math.pi * 203.5) ** 2)
    shift = 0.005 * (math.cos(theta) - 1.0) - 0.0245 * math.sin(theta)
    assert shift / 10e-9 == pytest.approx(-136.2, abs=0.1)
    assert ph.scale_position_m - ph.head_position_m == pytest.approx(shift, rel=1e-3)
    assert abs(hw.read_encoder() - (ph.head_position_m + shift) / 10e-9) <= 0.5 + 0.2


def test_dac_codes_take_effect_in_the_sample_they_are_written(twin):
    """Zero computation delay: the drive voltage and current of a sample come from the codes written in it."""
    from twin.plant.actuator import lorentz_gain_installed
    hw = _hardware(twin)
    with lorentz_gain_installed():
        hw.write_dacs(-2000, 0)
        hw.advance()
        assert hw.drive_voltage_V == pytest.approx(2000 * LSB, rel=1e-12)
        i = 0.4217 * 2000 * LSB - 0.005
        assert hw.commanded_current_A == pytest.approx(i, rel=1e-12)
        # and the 5 kHz drive (tau = 31.8 us) has reached it within the 1 ms sample
        assert hw.physics.coil_current_A == pytest.approx(i, rel=1e-9)
        hw.write_dacs(0, -4700)
        hw.advance()
        assert hw.drive_voltage_V == pytest.approx(4700 * LSB / 47.0, rel=1e-12)
        hw.write_dacs(32767, 32767)  # the top codes: not clipped
        hw.advance()
        hw.write_dacs(-32768, 32768)  # the bottom code is not clipped; one beyond the top is
        hw.advance()
    assert [(e.kind, e.start_s, e.samples) for e in hw.events.events if e.kind.startswith("dac")] == [
        ("dac2_clip", pytest.approx(0.003), 1)]


@pytest.mark.parametrize("velocity", [0.05, -0.05])
def test_back_emf_narrows_the_drive_compliance_in_the_direction_of_motion(twin, velocity):
    """A coil moving at v induces Kf v against the drive: of the 24 V, 24 - Kf v is left for R i while
    pushing along +x, and 24 + Kf v while pulling (Kf v signed). The drive is asked for 4.2 A either way."""
    from twin.plant.actuator import lorentz_gain_installed
    emf = {}
    for code1, sign in ((-32768, 1.0), (32767, -1.0)):
        hw = _hardware(twin)
        ph = hw.physics
        ph.data.qvel[0] = velocity  # the outer slide: the head (q_outer + q_inner) moves at v
        hw.write_dacs(code1, 0)
        with lorentz_gain_installed():
            hw.advance()
        # at rest at x = 0 with no current yet, the back-EMF uses Kf(0, i = 0): the push/pull mean (Sec. 2.4)
        emf[sign] = kf_reference(0.0, 0.0) * velocity
        assert hw.commanded_current_A == pytest.approx(sign * (24.0 - sign * emf[sign]) / 11.9, rel=1e-12)
        assert any(e.kind == "drive_limit" for e in hw.events.events)


def test_summer_r2_follows_the_runs_gain_A(twin):
    """R2 = A RF for the A of each run (D5): V_drive = -(V1 + V2 / A) with A = 10 here, not the default 47."""
    from twin import Staircase
    result = twin.run(Staircase(step_height=10e-9, dwell=0.05, steps=2, start=0.05), duration=0.2, gain_A=10.0)
    tr = result.trace
    assert np.count_nonzero(tr.dac2_code) > 50
    np.testing.assert_allclose(tr.drive_voltage_V, -(tr.dac1_code * LSB + tr.dac2_code * LSB / 10.0),
                               rtol=1e-12, atol=1e-15)
    assert twin.with_overrides(**{"control.gain_A": 10.0}).hardware().summer.r2_ohm == pytest.approx(100e3, rel=1e-12)
    fixed = twin.with_overrides(**{"summing.r2_ohm": 220e3})  # a fitted resistor overrides A
    assert fixed.with_overrides(**{"control.gain_A": 10.0}).hardware().summer.r2_ohm == 220e3


def test_environmental_force_d5_sets_the_standstill_spectrum(twin):
    """d5 (white, sigma = 1 mN held per 1 ms sample) seen by the encoder at standstill: below 15 Hz the head
    follows the low-frequency plant, S_x(f) = 2 sigma^2 Ts sinc^2(f Ts) |1 / (k - m w^2 + j c w)|^2 (one-sided).

    8 s at 1 Hz resolution gives 15 Welch segments; the mean of 14 bins of their ratio has a spread of ~8 %,
    so 25 % is three of those. Without d5 the head stands still (the spectrum is the quantization's, ~1e-5).
    """
    sigma, ts = 1e-3, 1e-3
    noisy = twin.with_overrides(**{**EXACT, "disturbances.d5.level": sigma})
    from twin.plant.model import low_frequency_plant  # the plant's m, c, k (tested against hand formulas)
    lf = low_frequency_plant(noisy.model)
    trace, _ = noisy.run_open_loop(0.0, duration=8.0, seed=4)
    f, psd = scipy.signal.welch(trace.measured_m, fs=1 / ts, nperseg=1000)
    band = (f >= 2.0) & (f <= 15.0)
    w = 2 * math.pi * f[band]
    expected = 2 * sigma ** 2 * ts * np.sinc(f[band] * ts) ** 2 / np.abs(
        lf.stiffness_N_per_m - lf.mass_kg * w * w + 1j * lf.damping_N_s_per_m * w) ** 2
    assert np.mean(psd[band] / expected) == pytest.approx(1.0, abs=0.25)
    quiet, _ = twin.run_open_loop(0.0, duration=8.0, seed=4)
    assert np.mean(scipy.signal.welch(quiet.measured_m, fs=1 / ts, nperseg=1000)[1][band] / expected) < 1e-3


def test_events_open_extend_close_and_serialize():
    from twin.hardware.stage_hardware import EventLog
    log = EventLog()
    for k, active in enumerate([False, True, True, False, True]):
        log.mark("drive_limit", active, k * 1e-3)
    assert [e.to_json() for e in log.events] == [{"kind": "drive_limit", "start_s": 0.001, "samples": 2},
                                                 {"kind": "drive_limit", "start_s": 0.004, "samples": 1}]
    assert log.events[0].to_json()["start_s"] == round(0.001, 6)


def test_disturbance_offsets_enter_where_sec_3_3_puts_them(twin):
    """One sample with every offset on: d1 on DAC1 and d2 on both buffers pass the summer's RF/R1 = 1,
    d6 on DAC2 and d2 on its buffer are divided by A = 47, d7 adds at the summer's output, d3 at the drive's."""
    from twin.plant.actuator import lorentz_gain_installed
    offsets = {"d1": 0.01, "d2": 0.47, "d3": 0.002, "d6": 0.094, "d7": -0.03}
    hw = _hardware(twin, **{f"disturbances.{d}.offset": v for d, v in offsets.items()})
    with lorentz_gain_installed():
        hw.write_dacs(-1000, 470)
        hw.advance()
    v1, v2 = -1000 * LSB + 0.01 + 0.47, 470 * LSB + 0.094 + 0.47
    vd = -(v1 + v2 / 47.0) - 0.03
    assert hw.drive_voltage_V == pytest.approx(vd, rel=1e-12)
    assert hw.commanded_current_A == pytest.approx(0.4217 * vd - 0.005 + 0.002, rel=1e-12)
    off = _hardware(twin, **{"disturbances.d7.offset": -0.03, "disturbances.d7.enabled": False})
    with lorentz_gain_installed():
        off.write_dacs(-1000, 0)
        off.advance()
    assert off.drive_voltage_V == pytest.approx(1000 * LSB, rel=1e-12)  # a disabled disturbance is absent


def test_noise_is_drawn_from_the_runs_generator_in_chunks_without_seams(twin):
    """d7 white noise (1 mV rms) at the summer's output, with both DACs at 0: V_drive is the noise itself, the
    7th column of standard normals drawn 4096 rows at a time from numpy's generator of the run's seed."""
    from twin.plant.actuator import lorentz_gain_installed
    hw = _hardware(twin, **{"disturbances.d7.level": 1e-3})
    volts = []
    with lorentz_gain_installed():
        for _ in range(4100):
            hw.write_dacs(0, 0)
            hw.advance()
            volts.append(hw.drive_voltage_V)
    rng = np.random.default_rng(0)
    expected = np.concatenate([1e-3 * rng.standard_normal((4096, 7))[:, 6] for _ in range(2)])[:4100]
    np.testing.assert_allclose(volts, expected, rtol=1e-12, atol=1e-18)


def test_physics_step_must_divide_the_controller_period(twin):
    from controllers.errors import ConfigError
    one = _hardware(twin, **{"mechanics.physics_timestep_s": 1e-3})  # one MuJoCo step per sample is allowed
    assert one.substeps == 1
    assert _hardware(twin).substeps == 10
    with pytest.raises(ConfigError, match=r"physics_timestep_s \(0.0003 s\) must divide the controller period 0.001 s"):
        _hardware(twin, **{"mechanics.physics_timestep_s": 3e-4})


def test_saturation_events_name_the_stage_that_saturated(twin):
    """R2 = RF (A = 1) lets the summer reach its +-15 V rail; 4 A beyond the drive's 15 V x 0.4217 = 6.3 A."""
    from twin.plant.actuator import lorentz_gain_installed
    hw = _hardware(twin, **{"summing.r2_ohm": 10e3})
    with lorentz_gain_installed():
        hw.advance()  # before any write the codes are (0, 0): only the drive's offset
        assert hw.drive_voltage_V == 0.0 and hw.commanded_current_A == pytest.approx(-0.005, rel=1e-12)
        for codes in ((40000, 0), (-32768, -32768), (0, 0)):
            hw.write_dacs(*codes)
            hw.advance()
    # the 4 A kick also takes the head past the encoder's 0.065 m/s within the sample after it
    assert [(e.kind, round(e.start_s, 6), e.samples) for e in hw.events.events] == [
        ("dac1_clip", 0.001, 1), ("drive_limit", 0.001, 2), ("encoder_overspeed", 0.002, 1), ("summer_rail", 0.002, 1)]


def test_hardware_draws_dnl_resistors_and_d4_from_the_runs_generator_in_order(twin):
    """Seed 0: d4's factor first, then DAC1's and DAC2's DNL, then R1, RF, R2 within their tolerance."""
    from twin.hardware.stage_hardware import StageHardware
    tw = twin.with_overrides(**{"disturbances.d4.level": 0.05, "dac.dnl_lsb": 0.5,
                                "summing.resistor_tolerance": 0.01, "summing.r1_ohm": 20e3})
    hw = StageHardware(tw.params, tw.model, summer_r2_ohm=tw.params.summing.built_r2_ohm(tw.params.control.gain_A), seed=0)
    rng = np.random.default_rng(0)
    factor = 1.0 + tw.params.disturbances.d4.offset + 0.05 * rng.standard_normal()
    dnl1, dnl2 = 0.5 * rng.standard_normal(65536), 0.5 * rng.standard_normal(65536)
    r1, rf, r2 = (r * (1.0 + rng.uniform(-0.01, 0.01)) for r in (20e3, 10e3, 470e3))
    np.testing.assert_allclose(hw.dac1.error_V / LSB, dnl1, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(hw.dac2.error_V / LSB, dnl2, rtol=1e-12, atol=1e-12)
    assert (hw.summer.r1_ohm, hw.summer.rf_ohm, hw.summer.r2_ohm) == pytest.approx((r1, rf, r2), rel=1e-12)
    # the summer with these resistors: V = -(V1 RF/R1 + V2 RF/R2)
    assert hw.summer.drive_voltage(1.0, 2.0, 0.0, 0.0, 0.0) == (pytest.approx(-(rf / r1 + 2.0 * rf / r2), rel=1e-12), False)
    from twin.plant.actuator import model_table
    base, scaled = model_table(tw.model), model_table(hw.physics.model)
    n = int(base[0])
    np.testing.assert_allclose(scaled[2 + n:], factor * base[2 + n:], rtol=1e-12)
    np.testing.assert_array_equal(scaled[:2 + n], base[:2 + n])
    assert abs(np.mean(dnl1)) < 0.01  # the DNL draws are zero-mean


def test_a_disabled_disturbance_is_absent_whatever_its_level(twin):
    from twin.plant.actuator import lorentz_gain_installed
    hw = _hardware(twin, **{"disturbances.d7.level": 1e-3, "disturbances.d7.enabled": False})
    with lorentz_gain_installed():
        hw.advance()
    assert hw.drive_voltage_V == 0.0


def test_dac_half_range_sets_the_lsb():
    assert Dac(Dacs(half_range_V=5.0)).volts(1)[0] == pytest.approx(10.0 / 65536, rel=1e-12)


def test_the_tables_acceleration_deflects_the_flexures_by_their_inertia():
    """A table accelerating at a constant a0 is, in the base's frame, a pseudo-gravity -a0 on each moving body.

    Statics on the two axial joints (generalized forces; the wires k_w act on head_x = q_o + q_i):
    outer: k_o q_o + k_w y = -(m_h + m_i) a0, inner: k_i q_i + k_w y = -m_h a0, with k_o = k_i = 3305 N/m
    (2 x 1652.5, Sec. 2.5), m_h = 0.089 kg (Sec. 4.1), m_i = 0.0125777 kg (the FEA's second mode, models/stage.xml).
    """
    from twin.plant.actuator import lorentz_gain_installed
    from twin.sim.api import Twin
    tw = Twin(**EXACT, **{"environment.floor_accel_rms_m_per_s2": 1e-3})
    k_w = tw.params.mechanics.wire_stiffness_N_per_m
    a0, k, m_h, m_i = 0.2, 3305.0, 0.089, 0.0125777

    class Constant:  # the table held at a0: the plant's part, not the filter, is under test
        def next_accel(self) -> float:
            return a0

    positions = []
    for table in (None, Constant()):
        hw = StageHardware(tw.params, tw.model, summer_r2_ohm=tw.params.summing.built_r2_ohm(tw.params.control.gain_A))
        hw.table = table
        with lorentz_gain_installed():
            for _ in range(600):  # the 23 Hz mode (zeta 0.35) settles in a fraction of this
                hw.write_dacs(-39, 0)
                hw.advance()
        positions.append(hw.physics.head_position_m)
    q_o, q_i = np.linalg.solve([[k + k_w, k_w], [k_w, k + k_w]], [-(m_h + m_i) * a0, -m_h * a0])
    assert positions[1] - positions[0] == pytest.approx(q_o + q_i, rel=2e-3)


def test_the_table_passes_the_floor_through_its_own_mode():
    """The generated table acceleration over the floor's (regenerated from the same seed) is the isolator's
    T(jw) = (2 zeta w_n jw + w_n^2) / (w_n^2 - w^2 + 2 zeta w_n jw): 1 well below the mode, sqrt(1 + 4 zeta^2) /
    (2 zeta) = 5.10 at it (2 Hz, zeta 0.1), and |T| at 50 Hz = 0.0812; the exact ZOH discretization at 1 kHz is
    within 1 % of these below 50 Hz, the transfer estimate of a noise-free filter within a fraction of that."""
    from scipy.signal import csd, welch
    from twin.hardware.environment import TableVibration
    from twin.params import Environment
    env, rms, n = Environment(floor_accel_rms_m_per_s2=1e-3), 1e-3, 1 << 18
    table = TableVibration(env, 1e-3, np.random.default_rng(7))
    out = np.array([table.next_accel() for _ in range(n)])
    floor = rms * np.random.default_rng(7).standard_normal(n)
    f, pxy = csd(floor, out, fs=1000.0, nperseg=1 << 14)
    _, pxx = welch(floor, fs=1000.0, nperseg=1 << 14)
    gain = np.abs(pxy / pxx)
    wn, z = 2 * math.pi * 2.0, 0.1
    for hz in (0.25, 2.0, 50.0):
        w = 2 * math.pi * hz
        expected = abs((2 * z * wn * 1j * w + wn ** 2) / (wn ** 2 - w ** 2 + 2 * z * wn * 1j * w))
        assert gain[np.argmin(abs(f - hz))] == pytest.approx(expected, rel=0.02), hz
