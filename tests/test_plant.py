"""The MJCF plant: compilation, modes, low-frequency m, c, k, and the Lorentz force's static balance."""
import shutil

import mujoco
import numpy as np
import pytest

from controllers import ForceConstantTable
from controllers.errors import ConfigError
from twin.plant import coil_current
from twin.plant.actuator import compiled_lorentz_gain, lorentz_gain, lorentz_gain_installed
from twin.plant.coil_current import compiled_coil_current, coil_current_installed
from twin.hardware.compiled_electronics import compiled_electronics
from twin.plant.mechanics import chain_frequencies_hz, derive_chain
from twin.plant.model import StagePhysics, build_model, low_frequency_plant, modal_frequencies_hz
from twin.plant.timers import compiled_stopped_clock, profiler_timers_stopped
from twin.params import Mechanics, TwinParams
from twin.resources import mesh_dir, model_path
from twin.sim.trajectories import Sine

PAPER_MODES_HZ = [22.45, 117.47, 122.14, 203.5, 203.5]


def test_standalone_model_loads_and_steps_without_warnings():
    model = mujoco.MjModel.from_xml_path(str(model_path()))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    with lorentz_gain_installed():
        for _ in range(200):
            data.ctrl[:] = rng.uniform(-1, 1, model.nu)
            mujoco.mj_step(model, data)
    assert all(w.number == 0 for w in data.warning)
    assert model.body("head") and model.actuator("coil")


def _hand_chain(mech):
    """m_i and the low-frequency m, c, k by hand: det(K - w2^2 M) = 0 is linear in m_i; the static split of the
    series flexures (k_o = k_i = 2 k at alpha = 0.5) gives the intermediate stage's share of the motion."""
    k_o = k_i = 2.0 * mech.stiffness_N_per_m
    k_w, m_h = mech.wire_stiffness_N_per_m, mech.head_mass_kg
    lam = (2 * np.pi * 117.47) ** 2
    m_i = (k_o + k_i - k_i ** 2 / (k_i + k_w - lam * m_h)) / lam
    alpha = k_i / (k_o + k_i)  # the intermediate stage's share of the head's static displacement
    return m_i, m_h + alpha ** 2 * m_i, mech.damping_N_s_per_m, mech.stiffness_N_per_m + k_w


def test_standalone_model_is_the_calibrated_plant():
    """models/stage.xml carries the numbers the twin compiles from the calibrated parameter set."""
    standalone = mujoco.MjModel.from_xml_path(str(model_path()))
    _, m, c, k = _hand_chain(TwinParams.default().mechanics)
    lf = low_frequency_plant(standalone)
    assert (lf.mass_kg, lf.damping_N_s_per_m, lf.stiffness_N_per_m) == pytest.approx((m, c, k), rel=1e-5)


def test_modal_frequencies_2_to_5_are_the_fea_values(twin):
    np.testing.assert_allclose(modal_frequencies_hz(twin.model)[1:], PAPER_MODES_HZ[1:], rtol=1e-6)


def test_low_frequency_m_c_k_of_the_plant(twin):
    m_i, m, c, k = _hand_chain(twin.params.mechanics)
    lf = low_frequency_plant(twin.model)
    assert twin.model.body("flexure_stage").mass[0] == pytest.approx(m_i, rel=1e-9)
    assert twin.model.body("head").mass[0] == pytest.approx(0.089, rel=1e-12)  # Sec. 4.1, actual
    assert (lf.mass_kg, lf.damping_N_s_per_m, lf.stiffness_N_per_m) == pytest.approx((m, c, k), rel=1e-6)


def test_stiffness_override_goes_through_mjspec():
    tw_params = TwinParams.default().with_overrides(**{"mechanics.stiffness_N_per_m": 1781.0})
    from twin import Twin
    lf = low_frequency_plant(Twin(tw_params).model)
    assert lf.stiffness_N_per_m == pytest.approx(1781.0 + tw_params.mechanics.wire_stiffness_N_per_m, rel=1e-9)


def _settle(twin, current: float) -> float:
    """Hold the coil current (ctrl, bypassing the electronics) until static; return the head position."""
    ph = StagePhysics(twin.model)
    ph.data.ctrl[ph.actuator] = current
    with lorentz_gain_installed():
        mujoco.mj_step(ph.model, ph.data, 15000)  # 1.5 s: the 22 Hz mode (zeta 0.39) decays by e^-80
    return ph.head_position_m


def _hand_static(twin, current: float) -> float:
    """x = Kf(x, i) i / (k + k_wire) by fixed point, Kf from the table's CSV columns with np.interp."""
    lines = [line for line in twin.params.resolve(twin.params.coil.force_table).read_text().splitlines()
             if line and not line.startswith("#")]
    header = lines[0].split(",")
    values = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    table = {name: values[:, i] for i, name in enumerate(header)}
    mean = 0.5 * (table["push_N_per_A"] + table["pull_N_per_A"])
    half = 0.5 * (table["push_N_per_A"] - table["pull_N_per_A"])
    knee = twin.params.coil.asymmetry_knee_A
    column = mean + half * (np.tanh(current / knee) if knee > 0 else np.sign(current))  # Sec. 2.4, smooth in i
    k = twin.params.mechanics.stiffness_N_per_m + twin.params.mechanics.wire_stiffness_N_per_m
    x = 0.0
    for _ in range(60):
        x = np.interp(x, table["position_m"], column) * current / k
    return float(x)


@pytest.mark.parametrize("current", [0.1, -0.1, 0.3, -0.3])
def test_static_position_is_kf_times_current_over_k(twin, current):
    """The physical model held at a current (no electronics, so no d4): (k + k_wire) x = Kf(x, sign i) i."""
    assert _settle(twin, current) == pytest.approx(_hand_static(twin, current), rel=1e-6)


def test_push_and_pull_differ_as_the_table_says(twin):
    xp, xn = _settle(twin, 0.2), _settle(twin, -0.2)
    ratio = abs(xp / xn)
    table = twin.plant_table
    assert ratio == pytest.approx(table.constant(xp, 1.0) / table.constant(xn, -1.0), rel=1e-6)
    assert abs(ratio - 1.0) > 0.01  # the asymmetry is visible, not rounding


def test_gain_callback_is_a_pure_function_of_model_and_data(twin):
    """Two twins with different tables in one process each see their own table."""
    other_table = ForceConstantTable(np.array([-6e-3, 6e-3]), np.array([10.0, 10.0]), np.array([11.0, 11.0]))
    other = build_model(twin.params, other_table)
    d1, d2 = mujoco.MjData(twin.model), mujoco.MjData(other)
    d1.ctrl[0] = d2.ctrl[0] = 0.5
    assert lorentz_gain(other, d2, 0) == pytest.approx(10.0, rel=1e-12)  # 0.5 A is many knee currents: push
    assert lorentz_gain(twin.model, d1, 0) == pytest.approx(twin.plant_table.constant(0.0, 0.5))
    d2.ctrl[0] = -0.5
    assert lorentz_gain(other, d2, 0) == pytest.approx(11.0, rel=1e-12)


def test_callback_context_restores_the_previous_callback():
    def previous(m, d, i):
        return 1.0
    mujoco.set_mjcb_act_gain(previous)
    try:
        with lorentz_gain_installed(compiled=False):
            with lorentz_gain_installed():
                assert mujoco.get_mjcb_act_gain() is lorentz_gain
            assert mujoco.get_mjcb_act_gain() is lorentz_gain
        assert mujoco.get_mjcb_act_gain() is previous
        with lorentz_gain_installed():
            assert mujoco.get_mjcb_act_gain() is compiled_lorentz_gain()
        assert mujoco.get_mjcb_act_gain() is previous
    finally:
        mujoco.set_mjcb_act_gain(None)


def test_coil_current_context_installs_the_c_callback_or_none_and_restores_the_previous():
    def previous(m, d):
        pass
    mujoco.set_mjcb_control(previous)
    try:
        with coil_current_installed(compiled=False):
            with coil_current_installed():
                assert mujoco.get_mjcb_control() is None and not coil_current.stepped_in_c()
        assert mujoco.get_mjcb_control() is previous and not coil_current.stepped_in_c()
        if compiled_coil_current() is not None:
            with coil_current_installed():
                assert mujoco.get_mjcb_control() is compiled_coil_current() and coil_current.stepped_in_c()
                mujoco.set_mjcb_control(previous)  # replaced behind the block's back: Python sets the currents
                assert not coil_current.stepped_in_c()
        assert mujoco.get_mjcb_control() is previous
    finally:
        mujoco.set_mjcb_control(None)


def test_compiled_callback_equals_the_python_one(twin):
    """The compiled C callback is the same function: the same forces to the last bit."""
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler: the twin runs the Python callback")
    assert compiled_lorentz_gain() is not None
    traces = []
    for compiled in (False, True):
        ph = StagePhysics(twin.model)
        forces = []
        with lorentz_gain_installed(compiled=compiled):
            for current in (0.3, -0.2, 0.05, -0.4):
                ph.data.ctrl[ph.actuator] = current
                for _ in range(50):
                    mujoco.mj_step(ph.model, ph.data, 10)
                    forces.append(ph.lorentz_force_N)
        traces.append(np.array(forces))
    assert np.array_equal(traces[0], traces[1])


def _arm(physics, command, current, previous, steps):
    """What CoilCurrentSteps.hold and step_held write before the mj_step: the sample in the data's userdata."""
    state = physics.data.userdata
    state[coil_current.STATE_COMMAND], state[coil_current.STATE_CURRENT] = command, current
    state[coil_current.STATE_PREVIOUS], state[coil_current.STATE_STEPS_LEFT] = previous, steps


@pytest.mark.parametrize("tau", [1.0 / (2 * np.pi * 5000.0), 1e-3])  # the drive's lag; one that never settles
def test_compiled_coil_current_sets_each_step_to_the_drive_lags_current(twin, tau):
    """Step by step, coil_current.c sets ctrl to DriveLag.step_currents' value (the Python reference), to the
    last bit, then the command for the settled steps; after the sample's last step it leaves ctrl alone."""
    if compiled_coil_current() is None:
        pytest.skip("no C compiler: the twin sets the coil current from Python")
    import copy
    from twin.hardware.electronics import DriveLag
    physics = StagePhysics(copy.copy(twin.stepping_model))
    steps = 10
    lag, reference = DriveLag(tau, 1e-4, steps), DriveLag(tau, 1e-4, steps)
    assert (lag.settled_after < steps) == (tau < 1e-4)  # both branches of the C: settling, and none
    coil_current.CoilCurrentSteps(physics.model, physics.data, physics.actuator, substeps=steps,
                                  settled_after=lag.settled_after, left=lag.left, right=lag.right, decay=lag.decay)
    applied, expected = [], []
    with lorentz_gain_installed(), coil_current_installed():
        for command in (0.3, -0.2, -0.2, 0.05, 1.7):
            currents = reference.step_currents(*reference.hold(command))
            expected += currents + [command] * (steps - len(currents))
            _arm(physics, *lag.hold(command), steps)
            for _ in range(steps):
                mujoco.mj_step(physics.model, physics.data)
                applied.append(physics.coil_current_A)
        physics.ctrl[physics.actuator] = 0.123
        mujoco.mj_step(physics.model, physics.data)  # no sample in progress: the callback leaves ctrl alone
    assert applied == expected
    assert physics.coil_current_A == 0.123


def test_coil_current_leaves_other_models_alone_and_refuses_a_bad_drive_lag_numeric(twin):
    if compiled_coil_current() is None:
        pytest.skip("no C compiler here")
    foreign = mujoco.MjModel.from_xml_string(FOREIGN_USER_GAIN.format(numeric=""))
    data = mujoco.MjData(foreign)
    data.ctrl[0] = 0.5
    with coil_current_installed():
        mujoco.mj_step(foreign, data)
        assert data.ctrl[0] == 0.5
        physics = StagePhysics(twin.stepping_model)  # its numeric is all zeros: no weights written
        _arm(physics, 0.1, 0.0, 0.0, 3)
        with pytest.raises(mujoco.FatalError, match="numeric 'drive_lag' has"):
            mujoco.mj_step(physics.model, physics.data)
    with pytest.raises(ConfigError, match="no numeric 'drive_lag'"):
        coil_current.drive_lag_numeric(foreign)


def test_gap_widening_option_widens_push_pull_gap_with_current(twin):
    wide = build_model(twin.params.with_overrides(**{"coil.gap_widening_per_A": 0.2}), twin.plant_table)
    from twin.plant.actuator import force_constant
    gap_low = force_constant(wide, 0.0, -0.1) - force_constant(wide, 0.0, 0.1)
    gap_high = force_constant(wide, 0.0, -2.0) - force_constant(wide, 0.0, 2.0)
    base_gap = twin.plant_table.constant(0.0, -1) - twin.plant_table.constant(0.0, 1)
    knee = twin.params.coil.asymmetry_knee_A
    side = (lambda i: np.tanh(i / knee)) if knee > 0 else np.sign
    assert gap_low == pytest.approx(base_gap * 1.02 * side(0.1), rel=1e-9)
    assert gap_high == pytest.approx(base_gap * 1.4 * side(2.0), rel=1e-9)



def test_bad_inputs_name_the_parameter():
    with pytest.raises(ConfigError, match="stiffness_N_per_m.*-5"):
        TwinParams().with_overrides(**{"mechanics.stiffness_N_per_m": -5.0})
    with pytest.raises(ConfigError, match="cover the stroke"):
        ForceConstantTable(np.array([-4e-3, 4e-3]), np.array([13.0, 13.0]), np.array([14.0, 14.0])).check_covers(5e-3)
    with pytest.raises(ConfigError, match="strictly increasing"):
        ForceConstantTable(np.array([-6e-3, 1e-3, 0.0, 6e-3]), np.ones(4), np.ones(4))
    with pytest.raises(ConfigError, match="not found"):
        ForceConstantTable.from_csv("/nonexistent/table.csv")
    with pytest.raises(ConfigError, match="unknown parameter"):
        TwinParams().with_overrides(**{"mechanics.stifness": 1.0})


def test_meshes_are_reproducible_from_the_generator(tmp_path):
    from twin.plant.geometry import build_assets, mover_mass
    for path in build_assets(tmp_path):
        assert path.read_bytes() == (mesh_dir() / path.name).read_bytes(), path.name
    assert 0.03 < mover_mass()["total"] < 0.089  # the modelled parts; fasteners, glue and wires are not drawn


def test_toml_overrides(tmp_path):
    from twin import Twin
    toml = tmp_path / "p.toml"
    toml.write_text("[control]\ngain_A = 27\n\n[mechanics]\nstiffness_N_per_m = 1700.0\nwire_stiffness_N_per_m = 0\n")
    tw = Twin(toml=toml)
    assert tw.params.control.gain_A == 27.0
    assert low_frequency_plant(tw.model).stiffness_N_per_m == pytest.approx(1700.0, rel=1e-9)
    bad = tmp_path / "bad.toml"
    bad.write_text("[control\n")
    with pytest.raises(ConfigError, match="not a valid TOML file"):
        Twin(toml=bad)


def test_mujoco_batch_accepts_the_compiled_callback_and_refuses_the_python_one(twin):
    from mujoco.batch import Batch
    if compiled_lorentz_gain() is None:
        pytest.skip("no C compiler: the twin runs the Python callback")
    with lorentz_gain_installed():
        batch = Batch(twin.model, nsim=2, nthread=2)
        ctrl, qpos = batch.bind("ctrl"), batch.bind("qpos")
        ctrl[:, 0] = [0.1, -0.1]
        for _ in range(15000):  # 1.5 s: static
            batch.step()
        heads = qpos[:, 0] + qpos[:, 1]  # head_x = q_outer + q_inner
    assert heads == pytest.approx([_hand_static(twin, 0.1), _hand_static(twin, -0.1)], rel=1e-6)
    with lorentz_gain_installed(compiled=False):
        with pytest.raises(ValueError, match="mjcb_act_gain"):
            Batch(twin.model, nsim=1).step()


FOREIGN_USER_GAIN = """<mujoco><worldbody><body><joint name="j" type="slide"/><geom size=".1" mass="1"/></body>
</worldbody><custom>{numeric}</custom><actuator><general joint="j" gaintype="user" gainprm="0"/></actuator></mujoco>"""


@pytest.mark.parametrize("numeric", ["", '<numeric name="other" data="2 0 -1 1 1 1 1 1"/>',
                                     '<numeric name="kf_table" data="3 0 -1 1 1 1"/>'])
@pytest.mark.parametrize("compiled", [True, False])
def test_both_callbacks_refuse_a_model_that_is_not_the_twins(numeric, compiled):
    if compiled and compiled_lorentz_gain() is None:
        pytest.skip("no C compiler here")
    model = mujoco.MjModel.from_xml_string(FOREIGN_USER_GAIN.format(numeric=numeric))
    data = mujoco.MjData(model)
    data.ctrl[0] = 1.0
    with lorentz_gain_installed(compiled=compiled), pytest.raises((mujoco.FatalError, ConfigError),
                                                                   match="kf_table"):
        mujoco.mj_step(model, data)


@pytest.mark.parametrize("compiled, runs_instead", [(compiled_lorentz_gain, "the Python Lorentz-gain callback"),
                                                    (compiled_coil_current, "the coil current is set from Python"),
                                                    (compiled_electronics, "the electronics run in Python"),
                                                    (compiled_stopped_clock, "profiler clock stays on")])
def test_a_failed_compile_is_a_visible_warning_with_the_compilers_message(tmp_path, monkeypatch, compiled,
                                                                           runs_instead):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    broken = tmp_path / "cc"
    broken.write_text("#!/bin/sh\necho 'cc: fatal error: this compiler is broken' >&2\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    with pytest.warns(RuntimeWarning, match="this compiler is broken") as seen:
        assert compiled.__wrapped__() is None
    assert runs_instead in str(seen[0].message)


def test_a_run_stops_mujocos_profiler_clock_and_gives_the_default_back(twin):
    """Inside a run the timers count each stage's calls and add 0 s; after it the bindings' own clock is back
    (``get_mjcb_time()`` None, and a step's timed duration above 0), for whoever profiles MuJoCo next."""
    if compiled_stopped_clock() is None:
        pytest.skip("no C compiler here")
    model = twin.stepping_model
    data = mujoco.MjData(model)
    step = mujoco.mjtTimer.mjTIMER_STEP
    with profiler_timers_stopped():
        assert mujoco.get_mjcb_time() is compiled_stopped_clock()
        mujoco.mj_step(model, data, 50)
    assert data.timer[step].number == 50 and data.timer[step].duration == 0.0
    seen = []

    class Clock:
        def on_samples(self, trace, start, stop, events):
            seen.append(mujoco.get_mjcb_time())
    twin.run(Sine(amplitude=1e-4, frequency=5.0), duration=0.01, observers=(Clock(),))
    assert seen == [compiled_stopped_clock()]
    assert mujoco.get_mjcb_time() is None
    mujoco.mj_step(model, data, 50)
    assert data.timer[step].number == 100 and data.timer[step].duration > 0.0


def test_the_stopped_profiler_clock_changes_no_result(twin, monkeypatch):
    """A run with MuJoCo's default clock gives the same trace, to the last bit, as with the clock stopped: no
    force, state or step reads it."""
    import contextlib
    import twin.sim.api as api
    sine = Sine(amplitude=5e-4, frequency=5.0)
    stopped = twin.run(sine, duration=0.05).trace
    monkeypatch.setattr(api, "profiler_timers_stopped", contextlib.nullcontext)
    ticking = twin.run(sine, duration=0.05).trace
    for name, column in stopped.columns().items():
        assert np.array_equal(column, ticking.columns()[name]), name


def _hand_system(mech):
    """M, C, K of the axial chain in the joints (q_outer, q_inner), built by hand from the parameters: the head
    rides on both slides; flexure damping stiffness-proportional, 2 zeta / w2 (w2 = 117.47 Hz); the air damper
    and the wires on head_x = q_outer + q_inner."""
    m_i, _, _, _ = _hand_chain(mech)
    k_o = k_i = 2.0 * mech.stiffness_N_per_m
    beta = 2 * mech.flexure_damping_ratio / (2 * np.pi * 117.47)
    air = mech.damping_N_s_per_m - beta * mech.stiffness_N_per_m
    jj = np.ones((2, 2))
    mass = np.array([[m_i + mech.head_mass_kg, mech.head_mass_kg], [mech.head_mass_kg, mech.head_mass_kg]])
    return mass, beta * np.diag([k_o, k_i]) + air * jj, np.diag([k_o, k_i]) + mech.wire_stiffness_N_per_m * jj


def _damped_modes(mass, damp, stiff) -> np.ndarray:
    """(natural frequency Hz, damping ratio) of each mode, by frequency: eigenvalues of the state matrix."""
    n = len(mass)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(mass, stiff), -np.linalg.solve(mass, damp)]])
    lam = np.linalg.eigvals(a)
    lam = lam[lam.imag > 0]
    modes = np.column_stack([np.abs(lam) / (2 * np.pi), -lam.real / np.abs(lam)])
    return modes[np.argsort(modes[:, 0])]


@pytest.mark.parametrize("zeta", [0.01, 0.02])
def test_axial_damped_modes_equal_the_hand_built_system(twin, zeta):
    """Both axial modes' frequencies and damping ratios; a 2 % flexure damping must reach the model by MjSpec."""
    from twin.plant.model import _matrices
    tw = twin.with_overrides(**{"mechanics.flexure_damping_ratio": zeta})
    mass, stiff, damp = _matrices(tw.model)
    compiled = _damped_modes(mass[:2, :2], damp[:2, :2], stiff[:2, :2])
    np.testing.assert_allclose(compiled, _damped_modes(*_hand_system(tw.params.mechanics)), rtol=1e-6)


def test_the_coil_force_is_smooth_in_the_current(twin):
    """Sec. 2.4: the push/pull gap comes from a force even in i (the coil's field attracted to the back plate), so
    it vanishes at i = 0: F = Kf i has one slope there, the push/pull mean from the CSV by hand, from both sides;
    the gap grows with |i| and is the table's at 1 A (Fig. 6a)."""
    from conftest import csv_force_constants
    from twin.plant.actuator import force_constant
    x_table, push, pull = csv_force_constants()
    for x in (-5e-3, 0.0, 5e-3):
        p, q = np.interp(x, x_table, push), np.interp(x, x_table, pull)
        eps = 1e-9  # A: F(eps) / eps and F(-eps) / -eps are the one-sided slopes at i = 0
        assert force_constant(twin.model, x, eps) == pytest.approx(0.5 * (p + q), rel=1e-4)
        assert force_constant(twin.model, x, -eps) == pytest.approx(0.5 * (p + q), rel=1e-4)
        gaps = [force_constant(twin.model, x, -i) - force_constant(twin.model, x, i) for i in (1e-7, 1e-3, 1e-2, 1.0)]
        assert gaps == sorted(gaps) and gaps[0] < gaps[-1] / 100
        assert gaps[-1] == pytest.approx(q - p, rel=1e-9)


def test_model_force_gives_the_grid_and_refuses_what_the_stage_cannot(capfd):
    """twin model force --json: F(x, i) on the grid asked for, F = Kf i by the table at 1 A; a current past the
    drive's 4 A or a position past the 5 mm stroke is one error line, exit 2."""
    import json
    from conftest import csv_force_constants
    from twin.cli import main
    assert main(["model", "force", "--json", "--position", "0", "--current", "1A", "--current", "-1A"]) == 0
    data = json.loads(capfd.readouterr().out)
    x_table, push, pull = csv_force_constants()
    assert data["x_m"] == [0.0] and data["current_A"] == [1.0, -1.0]
    assert data["force_N"][0] == pytest.approx([np.interp(0, x_table, push), -np.interp(0, x_table, pull)], rel=1e-9)
    for argv, says in ((["--current", "4.5A"], "within the drive's +-4 A, got 4.5 A"),
                       (["--position", "5.5mm"], "within the +-5 mm stroke, got 5.5 mm")):
        assert main(["model", "force", *argv]) == 2
        err = capfd.readouterr().err.strip()
        assert err.startswith("twin: error: ") and says in err and "\n" not in err
