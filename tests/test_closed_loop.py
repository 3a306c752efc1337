"""The closed loop at reduced duration, and the CLI's runs and errors."""
import json
import math

import numpy as np
import pytest

from conftest import (LSB_V, TRANSCONDUCTANCE_A_PER_V, csv_force_constants, kf_reference, run_cli,
                      static_reference_m)
from controllers.errors import ConfigError
from twin import RunDiverged, Sine, Staircase, Step
from twin.sim.loop import Trace, metrics


def _hand_metrics(t_s, error_m, start_s):
    e = np.asarray(error_m)[np.asarray(t_s) >= start_s - 1e-12]
    return math.sqrt(float(np.sum(e * e)) / e.size), float(np.max(np.abs(e)))


def test_metrics_are_rms_and_peak_of_the_error_in_the_window():
    """A hand example: e = (10, 3, -4, 0, 0) um at 0..4 ms, window from 1 ms: RMSE sqrt(25/4) = 2.5 um
    (the mean absolute error would be 1.75), MAXE 4 um; the start-up sample of 10 um is outside."""
    tr = Trace.empty(5)
    tr.t_s[:] = np.arange(5) * 1e-3
    tr.error_m[:] = np.array([10.0, 3.0, -4.0, 0.0, 0.0]) * 1e-6
    m = metrics(tr, 1e-3)
    assert (m.rmse_m, m.maxe_m) == (pytest.approx(2.5e-6, rel=1e-12), pytest.approx(4e-6, rel=1e-12))
    assert (m.window_start_s, m.window_end_s) == (pytest.approx(1e-3), pytest.approx(4e-3))
    assert metrics(tr, 0.0).maxe_m == pytest.approx(10e-6)
    with pytest.raises(ConfigError, match="after the run's end"):
        metrics(tr, 5e-3)


@pytest.mark.parametrize("ecoil", [False, True])
def test_half_millimetre_1hz_sine_tracked_within_the_papers_error(twin, ecoil):
    """Table 1, 0.5 mm at 1 Hz: the stage measured RMSE 0.119 um and MAXE 0.394 um with the coil only. A fit-set
    row: the calibrated twin is within the fit band (RMSE 0.8-1.25x, MAXE 0.75-1.33x). It has no environmental
    disturbance (d5 calibrated to 0); what lifts its RMSE a few % over the paper's is the force-to-current block
    over-correcting where the current is within a few knee currents of 0 (docs/design.md, D7)."""
    result = twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.0, ecoil=ecoil, transient_s=1.0)
    tr = result.trace
    assert len(tr) == 2000 and tr.t_s[1] == pytest.approx(1e-3)
    np.testing.assert_allclose(tr.error_m, tr.measured_m - tr.reference_m)  # e = y - r, the paper's sign
    assert (result.rmse, result.maxe) == pytest.approx(_hand_metrics(tr.t_s, tr.error_m, 1.0), rel=1e-12)
    assert result.metrics.window_start_s == pytest.approx(1.0)
    assert result.rmse < 1.25 * 0.119e-6 and result.maxe < 1.33 * 0.394e-6
    # the encoder reads the head to within its +-5 nm quantization (plus the tilt's Abbe error, nil here)
    assert np.max(np.abs(tr.measured_m - tr.true_position_m)) <= 5e-9 + 1e-12


def test_electronic_coil_lowers_the_error_of_a_10nm_staircase(twin):
    stairs = Staircase(step_height=10e-9, dwell=0.2, steps=3, start=0.3)
    coil = twin.run(stairs, duration=1.6, ecoil=False, transient_s=0.3)
    both = twin.run(stairs, duration=1.6, ecoil=True, transient_s=0.3)
    assert both.rmse < coil.rmse


def test_unstable_gain_is_reported_as_divergence(twin):
    with pytest.raises(RunDiverged, match="diverged at t ="):
        twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.0, kp=3000.0)


def test_the_divergence_rules_name_what_left_the_envelope():
    from twin.sim.loop import beyond_end_stops, limit_cycle, lost_tracking
    assert beyond_end_stops(5.1e-3, 5.1e-3) is None
    assert beyond_end_stops(-5.2e-3, 5.1e-3) == "head position -0.0052 m beyond the end stops at +-5.1 mm"
    assert beyond_end_stops(math.nan, 5.1e-3) == "head position nan m"
    assert lost_tracking(-1e-3, 1e-3) is None and lost_tracking(math.nan, 1e-3) is None  # NaN: the end stops' rule
    assert lost_tracking(-1.5e-3, 1e-3) == "tracking error -1.5 mm exceeds 1 mm"
    square = np.tile(np.repeat([300, -300], 10), 10)  # 50 Hz at 1 kHz, 19 reversals in the 200-sample window
    assert limit_cycle(square, np.ones(200, dtype=bool), 1e-3).startswith("a limit cycle at 48 Hz")
    assert limit_cycle(square, np.arange(200) < 39, 1e-3) is None  # at a limit in under a fifth of the window
    assert limit_cycle(np.full(200, 300), np.ones(200, dtype=bool), 1e-3) is None  # saturated, no oscillation


@pytest.mark.parametrize("kp, kd", [(400.0, 1.0), (15.0, 0.0)])
def test_a_limit_cycle_is_divergence_and_its_frequency_is_named(twin, kp, kd):
    """Coil only, Kp = 400 keeps the error bounded (0.6 mm rms) by oscillating against the drive's limits; without
    its derivative the paper's Kp 15 loop does the same at about 20 Hz, four cycles in the rule's 0.2 s window."""
    from scipy.signal import detrend
    with pytest.raises(RunDiverged, match=r"limit cycle at (\d+) Hz") as caught:
        twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.0, kp=kp, kd=kd, ecoil=False)
    named = float(__import__("re").search(r"limit cycle at (\d+) Hz", str(caught.value)).group(1))
    # independent: the dominant frequency of the DAC1 codes over the 0.4 s before the stop, the sine's slow part
    # detrended away, zero-padded to a 0.1 Hz grid
    code = detrend(caught.value.trace.dac1_code[-400:].astype(float))
    spectrum = np.abs(np.fft.rfft(code, 10_000))
    peak_hz = np.fft.rfftfreq(10_000, 1e-3)[np.argmax(spectrum)]
    assert named == pytest.approx(peak_hz, rel=0.1)


def test_cli_open_loop_json():
    # without the plant's force gain (d4) and the wires' hysteresis, which the reference leaves out
    out = run_cli("run", "open-loop", "--current", "0.1A", "--duration", "1s", "--json", "--quiet",
                  "--set", "disturbances.d4.offset=0", "--set", "mechanics.wire_hysteresis_N=0")
    assert out.returncode == 0, out.stderr
    payload = json.loads(out.stdout)
    assert payload["static_position_expected_m"] == pytest.approx(static_reference_m(0.1), rel=1e-9)
    # the current the DAC can give: 0.1 A + 5 mA offset over 0.4217 A/V is 815.9 LSB, written as code -816
    code = round((0.1 + 0.005) / 0.4217 / LSB_V)
    assert code == 816
    current = 0.4217 * code * LSB_V - 0.005
    assert payload["final_position_m"] == pytest.approx(static_reference_m(current), rel=1e-6)


def test_cli_sine_json_and_trace(tmp_path):
    npz = tmp_path / "trace.npz"
    out = run_cli("run", "sine", "--amplitude", "0.5mm", "--frequency", "1Hz", "--duration", "1.5s", "--no-ecoil",
                  "--kp", "15", "--seed", "1", "--json", "--save-trace", str(npz), "--quiet")
    assert out.returncode == 0, out.stderr
    payload = json.loads(out.stdout)
    assert payload["rmse_m"] < 1e-6 and payload["ecoil"] is False and payload["seed"] == 1
    with np.load(npz) as data:
        assert data["error_m"].shape == (1500,)
        # runs shorter than 2 s measure from t = 0
        hand = _hand_metrics(data["t_s"], data["error_m"], 0.0)
    assert (payload["rmse_m"], payload["maxe_m"]) == pytest.approx(hand, rel=1e-12)


def test_cli_reference_from_file(tmp_path):
    ref = tmp_path / "ref.csv"
    t = np.arange(0, 1.5, 0.01)
    ref.write_text("time_s,position_m\n" + "\n".join(f"{a},{1e-4 * np.sin(2 * np.pi * a)}" for a in t))
    out = run_cli("run", "file", str(ref), "--duration", "1.5s", "--json", "--quiet")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["rmse_m"] < 1e-6


def test_trace_saves_every_signal(tmp_path):
    from dataclasses import fields
    tr = Trace.empty(3)
    tr.t_s[:] = [0.0, 1e-3, 2e-3]
    tr.dac2_code[:] = [1, -2, 3]
    tr.save(str(tmp_path / "t.npz"))
    with np.load(tmp_path / "t.npz") as data:
        assert sorted(data.files) == sorted([f.name for f in fields(Trace)] + ["settings_json"])
        assert data["dac2_code"].dtype == np.int32 and list(data["dac2_code"]) == [1, -2, 3]
        assert list(data["t_s"]) == [0.0, 1e-3, 2e-3]
    assert len(tr.truncated(2)) == 2 and list(tr.truncated(2).dac2_code) == [1, -2]


def test_observers_get_the_trace_once_per_simulated_second_and_at_the_end(twin):
    seen, progress = [], []

    class Recorder:
        def on_samples(self, trace, start, stop, events):
            e = trace.error_m[start:stop]
            seen.append((start, stop, bool(np.all(e == trace.measured_m[start:stop] - trace.reference_m[start:stop]))))

    twin.run(Sine(amplitude=0.1e-3, frequency=1.0), duration=2.5, observers=(Recorder(),), progress=progress.append)
    assert seen == [(0, 1000, True), (1000, 2000, True), (2000, 2500, True)]
    assert progress == pytest.approx([0.4, 0.8, 1.0])


def test_a_diverged_run_keeps_its_samples_and_shows_them_to_the_observers(twin):
    seen = []

    class Recorder:
        def on_samples(self, trace, start, stop, events):
            seen.append((start, stop, len(trace)))

    with pytest.raises(RunDiverged) as info:
        twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.0, kp=3000.0, observers=(Recorder(),))
    partial = info.value.trace
    n = len(partial)
    assert 0 < n < 2000 and seen[-1] == (seen[-1][0], n, n)
    np.testing.assert_array_equal(partial.error_m, partial.measured_m - partial.reference_m)
    assert np.any(partial.error_m != 0.0)


def test_trace_signals_are_what_the_controller_and_the_plant_produced(twin):
    """A central-feedforward run replayed through a fresh controller gives the recorded forces and codes; the
    drive's current is T V - 5 mA; the Lorentz force is Kf(x, sign i) i (np.interp); the intermediate stage
    travels half the head's stroke at 1 Hz (equal beams, modes far above)."""
    from controllers import StageController
    tw = twin.with_overrides(**{"control.feedforward_scheme": "central", "disturbances.d4.offset": 0.0})
    result = tw.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=0.5, transient_s=0.0)
    tr = result.trace
    ctl = StageController(result.controller, tw.controller_table)
    ref = list(tr.reference_m) + [tr.reference_m[-1]]
    for k in range(len(tr)):
        codes = ctl.step(int(round(tr.measured_m[k] / 10e-9)), ref[k], ref[k + 1])
        s = ctl.last
        assert codes == (tr.dac1_code[k], tr.dac2_code[k])
        assert (tr.force_command_N[k], tr.force_measured_N[k], tr.force_ecoil_N[k]) == (
            s.force_command_N, s.force_measured_N, s.force_ecoil_N)
    np.testing.assert_allclose(tr.current_command_A, 0.4217 * tr.drive_voltage_V - 0.005, rtol=1e-12, atol=1e-15)
    moving = np.abs(tr.current_A) > 1e-3
    kf = np.array([kf_reference(x, i) for x, i in zip(tr.true_position_m[moving], tr.current_A[moving])])
    np.testing.assert_allclose(tr.lorentz_force_N[moving] / tr.current_A[moving], kf, rtol=1e-3)
    settled = tr.t_s >= 0.3  # the start-up kick rings the 117 Hz mode (zeta ~1.5 %) for a few 0.1 s
    assert np.max(np.abs(tr.intermediate_position_m - tr.true_position_m / 2)[settled]) < 1e-6


def test_ecoil_at_standstill_passes_g_inverse_of_the_encoder_counts_to_dac2(twin):
    """docs/design.md D3: at rest after the 5 mm step the e-coil's DAC2 code follows G^-1(y)'s mass term on the
    counts, m 10 nm / Ts^2 per count of second difference (0.85 mN), through the PI's Kp = 1 and the DAC2 code's
    force LSB x T x Kf / A (20 V / 2^16 x 0.4217 A/V x Kf / 47): with the table's constants at 5 mm (push 11.8,
    pull 14.6 N/A; the controller converts the e-coil's force, whose sign follows the second difference, by the
    constant of its own sign) between 21.2 and 26.3 codes per count."""
    step = Step()
    settled = step.ramp_end_s + 0.5
    tr = twin.run(step, duration=1.5, ecoil=True, transient_s=settled).trace
    rest = tr.t_s >= settled
    counts = np.round(tr.measured_m[rest] / 10e-9)
    basis = np.column_stack([np.diff(counts, 2), np.diff(counts)[1:], np.ones(rest.sum() - 2)])
    per_second_difference = np.linalg.lstsq(basis, tr.dac2_code[rest][2:].astype(float), rcond=None)[0][0]
    x, push, pull = csv_force_constants()
    kf_push, kf_pull = (float(np.interp(step.height, x, kf)) for kf in (push, pull))
    codes = [0.085 * 10e-9 / 1e-3 ** 2 / (LSB_V * TRANSCONDUCTANCE_A_PER_V * kf / 47.0) for kf in (kf_pull, kf_push)]
    assert 0.98 * codes[0] <= per_second_difference <= 1.02 * codes[1]  # 2 %: the lstsq fit of a few 100 counts
