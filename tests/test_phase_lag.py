"""Beyond the paper: the controller protocol, ZPETC, ILC and the loop analysis (issue 11)."""
import math

import numpy as np
import pytest

from controllers.errors import ConfigError
from controllers.protocol import Controller, LearningController, LearningStop, PlanningController
from tests.conftest import run_cli

# the controller's model held at the identified values, whatever the plant's defaults become
NOMINAL_MODEL = {"control.model_mass_kg": 0.085, "control.model_stiffness_N_per_m": 1691.0,
                 "control.model_damping_N_s_per_m": 9.243}
# a plant that is the controller's model: a head of 81.77 g on the 117.47 Hz chain has the low-frequency mass
# 0.085 kg (m_h + m_i / 4, m_i = 12.93 g), no wires, no force-gain error
PLANT_AS_MODEL = {"mechanics.head_mass_kg": 0.0817684, "mechanics.stiffness_N_per_m": 1691.0,
                  "mechanics.damping_N_s_per_m": 9.243, "mechanics.wire_stiffness_N_per_m": 0.0,
                  "mechanics.wire_hysteresis_N": 0.0, "disturbances.d4.offset": 0.0}


class Proportional:
    """The docs' example controller (controllers/protocol.py): a P loop on DAC1 only."""

    def __init__(self, config, table):
        self.config = config

    def reset(self):
        pass

    def step(self, encoder_count, reference_m, next_reference_m=None):
        c = self.config
        force = 2000.0 * (reference_m - encoder_count * c.encoder_resolution_m)
        return c.dac.code(-c.drive.voltage(force / c.average_N_per_A)), 0


def test_user_controller_runs_and_obeys_its_static_stiffness(twin):
    from twin import Sine
    assert isinstance(Proportional(None, None), Controller)
    tw = twin.with_overrides(**{"mechanics.wire_hysteresis_N": 0.0})  # the wires' hysteresis would shift it
    r = tw.run(Sine(amplitude=0.0, offset=0.1e-3, frequency=1.0), duration=1.5, controller=Proportional,
               transient_s=1.0)
    # static: the commanded 2000 (r - y) N arrives scaled by (1 + d4) Kf_push(y) / 13.5 (the example divides by
    # the average constant), against (k + k_wire) y: y = r g / (k + k_wire + g), g = 2000 (1 + d4) Kf / 13.5
    p = tw.params
    g = 2000.0 * (1 + p.disturbances.d4.offset) * tw.plant_table.constant(52e-6, 1.0) / 13.5
    expected = 0.1e-3 * g / (p.mechanics.stiffness_N_per_m + p.mechanics.wire_stiffness_N_per_m + g)
    assert r.trace.measured_m[-1] == pytest.approx(expected, abs=0.1e-6)  # the 23 Hz mode has rung down
    assert math.isnan(r.trace.force_command_N[0])


def test_the_loop_knows_planning_and_learning_controllers_by_their_protocols(twin):
    from controllers.ilc import IterativeLearningController
    from controllers.zpetc import ZpetcController
    config, table = twin.controller_config(), twin.controller_table
    assert not isinstance(Proportional(config, table), PlanningController)
    zpetc, ilc = ZpetcController(config, table), IterativeLearningController(config, table)
    assert isinstance(zpetc, PlanningController) and not isinstance(zpetc, LearningController)
    assert isinstance(ilc, LearningController) and ilc.stop_reason is None


def zoh_numerator(mass_kg, damping, stiffness, ts):
    """b1, b2 of the ZOH-sampled 1/(m s^2 + c s + k) = (b1 z + b2) / (z^2 + a1 z + a2), from its pulse response:
    y_1 = C Gamma = b1, y_2 = C Phi Gamma = b2 - a1 b1 with a1 = -trace(Phi)."""
    from scipy.linalg import expm
    a = np.array([[0.0, 1.0], [-stiffness / mass_kg, -damping / mass_kg]])
    augmented = np.zeros((3, 3))
    augmented[:2, :2], augmented[:2, 2] = a * ts, np.array([0.0, 1.0 / mass_kg]) * ts
    e = expm(augmented)
    phi, gamma = e[:2, :2], e[:2, 2]
    b1 = gamma[0]
    return b1, (phi @ gamma)[0] - np.trace(phi) * b1


def test_zpetc_default_preview_leaves_the_gain_error_its_docstring_claims_at_10_hz(twin):
    """controllers/zpetc.py: the desired output H r has no phase error and the gain error (g u)^(M + 1), 1e-9 at
    10 Hz with the default 4 samples of preview (M = 2), g = b1 b2 / (b1 + b2)^2 of the sampled model and
    u = 2 - 2 cos(w Ts). Measured on a 10 Hz sine through the default controller's prefilter, away from its ends."""
    from controllers.zpetc import ZpetcController
    config = twin.controller_config()
    m, ts = config.model, config.sample_time_s
    b1, b2 = zoh_numerator(m.mass_kg, m.damping_N_s_per_m, m.stiffness_N_per_m, ts)
    gu = b1 * b2 / (b1 + b2) ** 2 * (2.0 - 2.0 * math.cos(2 * math.pi * 10.0 * ts))
    t = np.arange(4000) * ts
    y = ZpetcController(config, twin.controller_table).prefilter.desired(1e-3 * np.sin(2 * np.pi * 10.0 * t))
    middle = slice(1000, 3000)  # 20 whole periods
    basis = np.column_stack([np.sin(2 * np.pi * 10.0 * t[middle]), np.cos(2 * np.pi * 10.0 * t[middle])])
    (in_phase, quadrature), *_ = np.linalg.lstsq(basis, y[middle], rcond=None)
    assert abs(quadrature) < 1e-15  # m: no phase error
    assert 1.0 - in_phase / 1e-3 == pytest.approx(gu ** 3, rel=1e-4, abs=0)
    assert 0.9e-9 < gu ** 3 < 1e-9


def test_a_diverging_ilc_run_keeps_its_best_trial_and_says_so_by_value(twin):
    from twin import Sine
    from twin.sim.api import controller_choice
    r = twin.run(Sine(amplitude=0.5e-3, frequency=10.0), duration=2.0, kp=175, iterations=12,
                 controller=controller_choice("ilc", learning_gain=3.0))
    assert r.learning_diverged and r.learning_stop is LearningStop.DIVERGED
    rmse = [t["rmse_m"] for t in r.iterations]
    assert r.rmse == min(rmse) < rmse[-1]


def test_zpetc_and_ilc_beat_pid_at_10_hz():
    from twin import Sine, Twin
    twin = Twin(**NOMINAL_MODEL, **PLANT_AS_MODEL)  # the model's prediction of the PID's error holds for it
    sine = Sine(amplitude=0.5e-3, frequency=10.0)
    pid = twin.run(sine, duration=2.0, kp=175, transient_s=1.0)
    zp = twin.run(sine, duration=2.0, kp=175, transient_s=1.0, controller="zpetc")
    ilc = twin.run(sine, duration=2.0, kp=175, transient_s=1.0, controller="ilc", iterations=8)
    # PID: the model's |T_r - 1| at 10 Hz (9.7e-4) times 0.5 mm / sqrt(2); the plant also has the drive's 32 us
    # lag and the second mode, which the controller's model leaves out: measured +11 %
    assert pid.rmse == pytest.approx(0.5e-3 * 9.7e-4 / math.sqrt(2), rel=0.15)
    assert zp.rmse < pid.rmse / 3
    assert ilc.rmse < 30e-9 and ilc.rmse < pid.rmse / 10
    assert len(ilc.iterations) == 8 and ilc.iterations[-1]["rmse_m"] == ilc.rmse


@pytest.mark.parametrize("overrides", [{"mechanics.head_mass_kg": 0.0817684 * 1.1},
                                       {"mechanics.head_mass_kg": 0.0817684 * 0.9},
                                       {"mechanics.stiffness_N_per_m": 1691.0 * 1.05},
                                       {"mechanics.stiffness_N_per_m": 1691.0 * 0.95}])
def test_ilc_converges_monotonically_with_plant_model_mismatch(overrides):
    """The learning law on a loop that stays stable with the mismatch: N = 200 1/s (Kp 175 phase margin 6.3 deg,
    docs/design.md D12). At the shipped N = 300 (3.3 deg) a 10 % lighter head leaves the 10 Hz loop ringing at
    2.6-2.8 um whatever the ILC learns, which is the loop's margin, not the learning law."""
    from twin import Sine, Twin
    tw = Twin(**NOMINAL_MODEL, **{**PLANT_AS_MODEL, **overrides, "control.derivative_filter_per_s": 200.0})
    r = tw.run(Sine(amplitude=0.5e-3, frequency=10.0), duration=2.0, kp=175, transient_s=1.0,
               controller="ilc", iterations=5)
    rmse = [t["rmse_m"] for t in r.iterations]
    # alpha = 0.5 with a model error below 100 %: each trial at most (1 - 0.5 (1 - 0.1)) ~ 0.55 of the last, plus
    # the quantization floor; monotonic
    assert all(b < a for a, b in zip(rmse, rmse[1:])), rmse
    assert rmse[-1] < rmse[0] / 5


def test_loop_analysis_matches_the_analytic_loop_below_100_hz():
    from twin import Twin
    from twin.studies.loop_analysis import analyze_loop
    tw = Twin(**NOMINAL_MODEL, **PLANT_AS_MODEL)
    d = analyze_loop(tw, kp=15, ecoil=False, quick=True)
    assert d["below_100hz_max_deviation_db"] < 1.0
    assert d["below_100hz_max_deviation_deg"] < 5.0
    assert d["phase_margin_deg"] == pytest.approx(d["analytic"]["phase_margin_deg"], abs=5.0)
    assert d["sensitivity_peak"] == pytest.approx(d["analytic"]["sensitivity_peak"], rel=0.05)


def test_ilc_reference_must_repeat_and_iterations_in_range(twin):
    from twin import Sine
    with pytest.raises(ConfigError, match="whole periods"):
        twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.5, controller="ilc")
    with pytest.raises(ConfigError, match=r"\[1, 1000\]"):
        twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.0, controller="ilc", iterations=1001)
    with pytest.raises(ConfigError, match="learning controller"):
        twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.0, iterations=3)
    with pytest.raises(ConfigError, match="unknown controller"):
        twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.0, controller="lqr")


def test_cli_bad_inputs_and_divergence_warning():
    # 20 samples: enough for the metrics window (10, D17), not for a preview of 30
    out = run_cli("run", "sine", "--duration", "20ms", "--controller", "zpetc", "--preview", "30", "--quiet")
    assert out.returncode == 2 and "preview of 30 samples is longer than the reference (20 samples)" in out.stderr
    out = run_cli("run", "sine", "--controller", "ilc", "--iterations", "0", "--quiet")
    assert out.returncode == 2 and "twin: error: iterations must be" in out.stderr
    out = run_cli("run", "sine", "--controller", "foo", "--quiet")
    assert out.returncode == 2 and "invalid choice" in out.stderr
    out = run_cli("run", "sine", "--frequency", "10Hz", "--kp", "175", "--duration", "2s", "--controller", "ilc",
                  "--learning-gain", "3", "--iterations", "12", "--quiet", "--json")
    assert out.returncode == 0 and "twin: warning: ILC learning diverged" in out.stderr
    import json
    data = json.loads(out.stdout)
    assert data["rmse_m"] == min(t["rmse_m"] for t in data["iterations"])  # the best trial kept


def test_loop_analysis_measures_to_nyquist_and_finds_the_e_coil_loops_gain_margin(twin):
    """1 kHz: lines 1-499 Hz. With the e-coil at Kp 175 the loop's -180 deg crossing lies near 300 Hz, beyond the
    200 Hz an earlier excitation stopped at: the measured gain margin exists and agrees with the analytic loop's."""
    from twin.studies.loop_analysis import analyze_loop
    d = analyze_loop(twin, kp=175, ecoil=True, quick=True)
    assert d["excitation"]["lines_hz"] == [1.0, 499.0] and d["frequencies_hz"][-1] == 499.0
    assert d["gain_margin_db"] is not None and d["analytic"]["gain_margin_db"] is not None
    assert d["gain_margin_db"] == pytest.approx(d["analytic"]["gain_margin_db"], abs=1.0)
    assert d["sensitivity_peak"] > 2.0  # Bode's integral: a loop of this bandwidth cannot keep |S| near 1


def test_each_ilc_trial_meets_a_fresh_noise_realisation(twin):
    """With drive noise on, learning over one repeated noise realisation would cancel it; each trial's seed is
    therefore new (the first is the run's own, so trial 1 is the plain PID run), and recorded."""
    from twin import Sine
    noisy = twin.with_overrides(**{"disturbances.d3.level": 1e-4})
    ilc = noisy.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.0, controller="ilc", iterations=3, seed=5)
    seeds = [t["seed"] for t in ilc.iterations]
    assert seeds[0] == 5 and len(set(seeds)) == len(seeds)
    pid = noisy.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=2.0, seed=5)
    assert ilc.iterations[0]["rmse_m"] == pid.rmse  # trial 1: the paper's PID on the run's own noise
