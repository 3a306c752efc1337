"""The smooth start from rest (``--ramp-in``): its closed-form shape, the encoder's speed limit, and runs away from 0."""
import numpy as np
import pytest

from conftest import run_cli
from controllers.errors import ConfigError
from twin import Sine, Step
from twin.sim.trajectories import RampIn


def test_blend_of_a_constant_has_the_quintic_closed_form():
    """For r = c the blend is c s(t/T): peak speed s'(1/2) c / T = 1.875 c / T and peak jerk s'''(0) c / T^3 = 60 c / T^3."""
    c, ramp, ts = 4e-3, 0.2, 1e-3
    r = Sine(amplitude=0.0, frequency=1.0, offset=c).with_ramp_in(ramp)
    t = np.arange(0.0, 0.5, ts)
    x = r.position(t)
    assert x[0] == 0.0 and x[t >= ramp] == pytest.approx(c, abs=1e-15)
    assert x[int(round(ramp / 2 / ts))] == pytest.approx(c / 2, rel=1e-12)
    speed = np.diff(x) / ts
    assert speed[0] == pytest.approx(c * 10 * (ts / ramp) ** 3 / ts, rel=0.01)  # from rest: s ~ 10 u^3 near 0
    assert speed.max() == pytest.approx(1.875 * c / ramp, rel=1e-3)  # differences on 1 ms: error (Ts/T)^2
    jerk = np.diff(x, 3) / ts ** 3
    # the first third difference is centred 1.5 Ts in, where s''' = 60 - 360 u: 4.5 % below the peak at T = 0.2 s
    assert np.abs(jerk).max() == pytest.approx(60 * c / ramp ** 3 * (1 - 6 * 1.5 * ts / ramp), rel=0.01)
    assert r.describe() == {**Sine(amplitude=0.0, frequency=1.0, offset=c).describe(), "ramp_in_s": ramp}
    assert r.name == "sine" and r.ramp_in_s == ramp


def test_too_short_a_ramp_in_is_refused_and_the_suggested_one_passes():
    sine = Sine(amplitude=0.5e-3, frequency=1.0, offset=4e-3)
    with pytest.raises(ConfigError) as err:
        sine.with_ramp_in(0.05).validate(3.0, stroke_m=5e-3, max_speed_m_per_s=0.065, sample_time_s=1e-3)
    text = str(err.value)
    assert "0.065 m/s" in text and "lengthen the ramp-in to at least" in text
    suggested = float(text.rsplit("at least ", 1)[1].split(" s")[0])
    # hand estimate: the blend's 1.875 (offset + amplitude) / T plus the sine's own 2 pi f A must stay below 0.065 m/s
    estimate = 1.875 * 4.5e-3 / (0.065 - 2 * np.pi * 0.5e-3)
    assert 0.8 * estimate < suggested < 1.2 * estimate
    sine.with_ramp_in(suggested).validate(3.0, stroke_m=5e-3, max_speed_m_per_s=0.065, sample_time_s=1e-3)
    with pytest.raises(ConfigError):
        sine.with_ramp_in(0.9 * suggested).validate(3.0, stroke_m=5e-3, max_speed_m_per_s=0.065, sample_time_s=1e-3)
    with pytest.raises(ConfigError, match="shorter than the run"):
        sine.with_ramp_in(3.0).validate(3.0, stroke_m=5e-3, max_speed_m_per_s=0.065, sample_time_s=1e-3)
    with pytest.raises(ConfigError, match="ramp-in"):
        RampIn(sine, 0.0)


def test_a_start_away_from_rest_is_refused_without_and_tracks_with_a_ramp_in(twin):
    sine = Sine(amplitude=0.5e-3, frequency=1.0, offset=4e-3)
    with pytest.raises(ConfigError, match="starts at 4 mm.*--ramp-in"):
        twin.run(sine, duration=2.5)
    result = twin.run(sine.with_ramp_in(0.2), duration=2.5)
    assert result.metrics.window_start_s == pytest.approx(1.2)  # the 1 s start-up counts from the ramp's end
    assert not [e for e in result.events if e.kind == "encoder_overspeed"]
    assert result.rmse < 1e-6 and result.maxe < 1e-6  # Sec. 5.1: with the e-coil both stay below 1 um
    assert result.trajectory["ramp_in_s"] == 0.2


def test_cli_ramp_in_and_its_refusal():
    bad = run_cli("run", "sine", "--offset", "4mm", "--duration", "2s", "--quiet")
    assert bad.returncode == 2 and "--ramp-in" in bad.stderr and "Traceback" not in bad.stderr
    ok = run_cli("run", "step", "--start", "0", "--height", "2mm", "--ramp-in", "0.1s", "--duration", "1s",
                 "--quiet", "--json")
    assert ok.returncode == 0, ok.stderr
    import json
    assert json.loads(ok.stdout)["trajectory"]["ramp_in_s"] == pytest.approx(0.1)
    assert Step(height=2e-3, start=0.0).with_ramp_in(0.0) == Step(height=2e-3, start=0.0)
