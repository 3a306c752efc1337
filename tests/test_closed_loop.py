"""The closed loop at reduced duration, and the CLI's runs and errors."""
import json

import numpy as np
import pytest

from conftest import run_cli
from twin import RunDiverged, Sine, Staircase


@pytest.mark.parametrize("ecoil", [False, True])
def test_half_millimetre_1hz_sine_tracked_below_1um(twin, ecoil):
    result = twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.0, ecoil=ecoil, transient_s=1.0)
    assert result.rmse < 1e-6
    assert result.metrics.window_start_s == pytest.approx(1.0)
    tr = result.trace
    assert len(tr) == 2000 and tr.t_s[1] == pytest.approx(1e-3)
    np.testing.assert_allclose(tr.error_m, tr.measured_m - tr.reference_m)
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


def test_a_limit_cycle_is_divergence_and_its_frequency_is_named(twin):
    """Kp = 400, coil only, keeps the error bounded (0.6 mm rms) by oscillating against the drive's limits."""
    with pytest.raises(RunDiverged, match=r"limit cycle at (\d+) Hz") as caught:
        twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.0, kp=400.0, ecoil=False)
    named = float(__import__("re").search(r"limit cycle at (\d+) Hz", str(caught.value)).group(1))
    code = caught.value.trace.dac1_code.astype(float)
    spectrum = np.abs(np.fft.rfft(code - code.mean()))  # independent: the DAC code's dominant frequency
    peak_hz = np.fft.rfftfreq(code.size, 1e-3)[np.argmax(spectrum)]
    assert named == pytest.approx(peak_hz, rel=0.1)


def test_cli_open_loop_json():
    out = run_cli("run", "open-loop", "--current", "0.1A", "--duration", "1s", "--json", "--quiet")
    assert out.returncode == 0, out.stderr
    payload = json.loads(out.stdout)
    assert payload["final_position_m"] == pytest.approx(payload["static_position_expected_m"], rel=2e-3)
    assert isinstance(payload["events"], list)


def test_cli_sine_json_and_trace(tmp_path):
    npz = tmp_path / "trace.npz"
    out = run_cli("run", "sine", "--amplitude", "0.5mm", "--frequency", "1Hz", "--duration", "1.5s", "--no-ecoil",
                  "--kp", "15", "--seed", "1", "--json", "--save-trace", str(npz), "--quiet")
    assert out.returncode == 0, out.stderr
    payload = json.loads(out.stdout)
    assert payload["rmse_m"] < 1e-6 and payload["maxe_m"] >= payload["rmse_m"] and payload["ecoil"] is False
    with np.load(npz) as data:
        assert data["error_m"].shape == (1500,)


@pytest.mark.parametrize("args, message", [
    (["sine", "--amplitude", "6mm"], "stroke"),
    (["sine", "--frequency", "-1Hz"], "frequency"),
    (["sine", "--duration", "0s"], "duration"),
    (["sine", "--amplitude", "nanmm"], "not a number"),
    (["sine", "--amplitude", "3mm", "--frequency", "5Hz"], "0.065 m/s"),
    (["file", "/nonexistent.csv"], "not found"),
    (["spiral"], "invalid choice"),
    (["sine", "--set", "mechanics.stiffness_N_per_m=-5"], "stiffness"),
    (["sine", "--set", "coil.force_table=/nonexistent/kf.csv"], "not found"),
    (["open-loop", "--current", "4.5A"], "4 A"),
    (["sine", "--kp", "-3"], "kp"),
])
def test_cli_bad_input_is_a_clear_error_without_traceback(args, message):
    out = run_cli("run", *args)
    assert out.returncode == 2
    assert message in out.stderr
    assert "Traceback" not in out.stderr


def test_cli_malformed_csv(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,position_m\n0,0\n0.1,abc\n")
    out = run_cli("run", "file", str(bad))
    assert out.returncode == 2 and "line 3" in out.stderr and "Traceback" not in out.stderr


def test_cli_reference_from_file(tmp_path):
    ref = tmp_path / "ref.csv"
    t = np.arange(0, 1.5, 0.01)
    ref.write_text("time_s,position_m\n" + "\n".join(f"{a},{1e-4 * np.sin(2 * np.pi * a)}" for a in t))
    out = run_cli("run", "file", str(ref), "--duration", "1.5s", "--json", "--quiet")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["rmse_m"] < 1e-6
