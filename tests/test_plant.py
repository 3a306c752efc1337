"""The MJCF plant: compilation, modes, low-frequency m, c, k, and the Lorentz force's static balance."""
import shutil

import math

import mujoco
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from conftest import kf_reference, static_reference_m
from controllers import ForceConstantTable
from controllers.errors import ConfigError
from twin.plant.actuator import compiled_lorentz_gain, lorentz_gain, lorentz_gain_installed
from twin.plant.model import StagePhysics, build_model, low_frequency_plant, modal_frequencies_hz
from twin.params import TwinParams
from twin.resources import mesh_dir, model_path

# The chain's design targets (Sec. 2.5, 4.1) and the assumptions of twin.params (head inertias, 1 % flexure damping)
M_KG, C_N_S_PER_M, K_N_PER_M, F2_HZ = 0.085, 9.243, 1691.0, 117.47
F3_HZ, F45_HZ = 122.14, 203.5
INERTIA_X, INERTIA_YZ, ZETA = 1.6e-5, 1.1e-5, 0.01
HEAD_X = np.array([1.0, 1.0, 0.0, 0.0, 0.0])  # tendon head_x = q_outer + q_inner (models/stage.xml)


def _hand_chain() -> dict:
    """The flexure chain solved without twin.plant.mechanics: equal beams (alpha = 1/2) give k_outer = k_inner =
    2 k and m = m_h + m_i / 4; the intermediate mass is the light root of det(K - w2^2 M) = 0, found by bisection."""
    k_j = 2.0 * K_N_PER_M
    lam = (2.0 * math.pi * F2_HZ) ** 2

    def det(m_i):
        m_h = M_KG - m_i / 4.0
        return (2.0 * k_j - lam * m_i) * (k_j - lam * m_h) - k_j * k_j

    grid = np.linspace(1e-6, 4.0 * M_KG, 4001)
    signs = np.flatnonzero(np.diff(np.sign([det(g) for g in grid])))
    m_i = scipy.optimize.brentq(det, grid[signs[0]], grid[signs[0] + 1], xtol=1e-15, rtol=1e-15)
    c_j = 2.0 * ZETA * k_j / math.sqrt(lam)  # stiffness-proportional: mode 2 gets the ratio ZETA
    # at low frequency the intermediate stage moves by half the head: the joints' damping adds c_j (1/4 + 1/4)
    return {"m_i": m_i, "m_h": M_KG - m_i / 4.0, "k_j": k_j, "c_j": c_j, "c_air": C_N_S_PER_M - c_j / 2.0}


def _hand_system() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M, C, K (5 x 5, dofs outer, inner, torsion, tilt y, tilt z) built by hand from the targets."""
    h = _hand_chain()
    w3, w45 = 2 * math.pi * F3_HZ, 2 * math.pi * F45_HZ
    mass = np.diag([h["m_i"] + h["m_h"], h["m_h"], INERTIA_X, INERTIA_YZ, INERTIA_YZ])
    mass[0, 1] = mass[1, 0] = h["m_h"]  # the head rides on the intermediate stage: its x is q_outer + q_inner
    stiff = np.diag([h["k_j"], h["k_j"], INERTIA_X * w3 ** 2, INERTIA_YZ * w45 ** 2, INERTIA_YZ * w45 ** 2])
    damp = np.diag([h["c_j"], h["c_j"], 2 * ZETA * INERTIA_X * w3, 2 * ZETA * INERTIA_YZ * w45,
                    2 * ZETA * INERTIA_YZ * w45]) + h["c_air"] * np.outer(HEAD_X, HEAD_X)
    return mass, damp, stiff


def _compiled_system(model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M (MuJoCo's mj_fullM), C and K of a compiled model from its raw joint, dof and tendon arrays."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    damp = np.diag(model.dof_damping) + model.tendon_damping[0] * np.outer(HEAD_X, HEAD_X)
    return mass, damp, np.diag(model.jnt_stiffness)


def _damped_modes(mass, damp, stiff) -> np.ndarray:
    """(natural frequency Hz, damping ratio) of each mode, by frequency: eigenvalues of the state matrix."""
    n = len(mass)
    a = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(mass, stiff), -np.linalg.solve(mass, damp)]])
    lam = np.linalg.eigvals(a)
    lam = lam[lam.imag > 0]
    modes = np.column_stack([np.abs(lam) / (2 * math.pi), -lam.real / np.abs(lam)])
    return modes[np.argsort(modes[:, 0])]


def _expected_modes_hz() -> np.ndarray:
    h = _hand_chain()
    mass = np.array([[h["m_i"] + h["m_h"], h["m_h"]], [h["m_h"], h["m_h"]]])
    axial = np.sqrt(scipy.linalg.eigh(np.diag([h["k_j"], h["k_j"]]), mass, eigvals_only=True)) / (2 * math.pi)
    return np.array([axial[0], F2_HZ, F3_HZ, F45_HZ, F45_HZ])


def test_hand_chain_has_the_targets_second_mode():
    """The reference itself: mode 2 of the hand chain is the FEA's 117.47 Hz, mode 1 just below sqrt(k/m)/2pi."""
    modes = _expected_modes_hz()
    assert modes[1] == pytest.approx(F2_HZ, rel=1e-9)
    assert 22.3 < modes[0] < math.sqrt(K_N_PER_M / M_KG) / (2 * math.pi) == pytest.approx(22.45, abs=0.01)


def test_modes_and_low_frequency_m_c_k_of_the_compiled_model(twin):
    """Modes 1-5 and m, c, k are derived exactly (to rounding): 1e-5 relative against the hand reference."""
    np.testing.assert_allclose(modal_frequencies_hz(twin.model), _expected_modes_hz(), rtol=1e-5)
    lf = low_frequency_plant(twin.model)
    assert (lf.mass_kg, lf.damping_N_s_per_m, lf.stiffness_N_per_m) == pytest.approx(
        (M_KG, C_N_S_PER_M, K_N_PER_M), rel=1e-5)
    # the same m, c, k by the series formulas on the model's raw arrays (not through low_frequency_plant)
    m = twin.model
    k_o, k_i = m.jnt_stiffness[0], m.jnt_stiffness[1]
    k = k_o * k_i / (k_o + k_i)
    share = k / k_o  # the intermediate stage's travel per unit of head travel
    assert k == pytest.approx(K_N_PER_M, rel=1e-5)
    assert m.body_mass[3] + share ** 2 * m.body_mass[2] == pytest.approx(M_KG, rel=1e-5)
    c = m.tendon_damping[0] + share ** 2 * m.dof_damping[0] + (1 - share) ** 2 * m.dof_damping[1]
    assert c == pytest.approx(C_N_S_PER_M, rel=1e-5)


def test_damped_modes_of_the_compiled_model_equal_the_hand_built_system(twin):
    """Frequencies and damping ratios of all five modes (mode 2: 1 % flexure damping plus its air-damper share)."""
    compiled, hand = _damped_modes(*_compiled_system(twin.model)), _damped_modes(*_hand_system())
    np.testing.assert_allclose(compiled, hand, rtol=1e-5)
    assert 0.01 < hand[1, 1] < 0.02  # mode 2 barely moves the air damper: its damping is mostly the flexures'


def test_standalone_model_file_carries_the_derived_values():
    """models/stage.xml (6 significant digits) is the same plant as the one the twin compiles."""
    standalone = mujoco.MjModel.from_xml_path(str(model_path()))
    np.testing.assert_allclose(modal_frequencies_hz(standalone), _expected_modes_hz(), rtol=1e-5)
    np.testing.assert_allclose(_damped_modes(*_compiled_system(standalone)), _damped_modes(*_hand_system()),
                               rtol=1e-5)


def test_stiffness_override_goes_through_mjspec():
    tw_params = TwinParams.default().with_overrides(**{"mechanics.stiffness_N_per_m": 1781.0})
    from twin import Twin
    lf = low_frequency_plant(Twin(tw_params).model)
    assert lf.stiffness_N_per_m == pytest.approx(1781.0, rel=1e-9)


def _settle(twin, current: float, compiled: bool = True) -> float:
    """Hold the coil current (ctrl, bypassing the electronics) until static; return the head position."""
    ph = StagePhysics(twin.model)
    ph.data.ctrl[ph.actuator] = current
    with lorentz_gain_installed(compiled=compiled):
        mujoco.mj_step(ph.model, ph.data, 15000)  # 1.5 s: the 22 Hz mode (zeta 0.39) decays by e^-80
    return ph.head_position_m


@pytest.mark.parametrize("compiled", [True, False], ids=["C", "python"])
@pytest.mark.parametrize("current", [0.1, -0.1, 0.3, -0.3])
def test_static_position_is_kf_times_current_over_k(twin, current, compiled):
    """k x = Kf(x, sign i) i with Kf from np.interp on the CSV: push for i > 0, pull for i < 0 (Sec. 3.2).

    The balance is exact; the residual is the decay of the 5 kHz filter and of the damped modes (< 1e-9).
    Push and pull differ by ~10 % at these positions, so a swap or a 5 % gain error is 10^4 times the tolerance.
    """
    x = _settle(twin, current, compiled)
    assert x == pytest.approx(static_reference_m(current), rel=1e-6)
    assert x == pytest.approx(kf_reference(x, current) * current / K_N_PER_M, rel=1e-6)
    opposite = static_reference_m(current) * kf_reference(0.0, -current) / kf_reference(0.0, current)
    assert abs(x / opposite - 1.0) > 0.05  # the other column's constant is visibly not the one applied


def test_gain_callback_is_a_pure_function_of_model_and_data(twin):
    """Two twins with different tables in one process each see their own table."""
    other_table = ForceConstantTable(np.array([-6e-3, 6e-3]), np.array([10.0, 10.0]), np.array([11.0, 11.0]))
    other = build_model(twin.params, other_table)
    d1, d2 = mujoco.MjData(twin.model), mujoco.MjData(other)
    d1.act[0] = d2.act[0] = 0.5
    assert lorentz_gain(other, d2, 0) == 10.0
    assert lorentz_gain(twin.model, d1, 0) == pytest.approx(kf_reference(0.0, 0.5), rel=1e-12)
    d2.act[0] = -0.5
    assert lorentz_gain(other, d2, 0) == 11.0
    d1.act[0] = -0.5
    assert lorentz_gain(twin.model, d1, 0) == pytest.approx(kf_reference(0.0, -0.5), rel=1e-12)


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


def test_compiled_callback_equals_the_python_one(twin):
    """The numba-compiled C callback is the same function: the same forces to the last bit."""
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


def test_gap_widening_option_widens_push_pull_gap_with_current(twin):
    wide = build_model(twin.params.with_overrides(**{"coil.gap_widening_per_A": 0.2}), twin.plant_table)
    from twin.plant.actuator import force_constant
    x = 1.5e-3
    push, pull = kf_reference(x, 1.0), kf_reference(x, -1.0)
    mean, half_gap = 0.5 * (push + pull), 0.5 * (pull - push)
    # each constant moves away from the push/pull mean by (1 + gamma |i|), gamma = 0.2 1/A
    assert force_constant(wide, x, 0.1) == pytest.approx(mean - half_gap * 1.02, rel=1e-12)
    assert force_constant(wide, x, -0.1) == pytest.approx(mean + half_gap * 1.02, rel=1e-12)
    assert force_constant(wide, x, 2.0) == pytest.approx(mean - half_gap * 1.4, rel=1e-12)
    assert force_constant(wide, x, -2.0) == pytest.approx(mean + half_gap * 1.4, rel=1e-12)


def test_bad_inputs_name_the_parameter():
    with pytest.raises(ConfigError, match="stiffness_N_per_m.*-5"):
        TwinParams().with_overrides(**{"mechanics.stiffness_N_per_m": -5.0})
    with pytest.raises(ConfigError, match="cover the stroke"):
        ForceConstantTable(np.array([-4e-3, 4e-3]), np.array([13.0, 13.0]), np.array([14.0, 14.0]))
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
    toml.write_text("[control]\ngain_A = 27\n\n[mechanics]\nstiffness_N_per_m = 1700.0\n")
    tw = Twin(toml=toml)
    assert tw.params.control.gain_A == 27.0
    assert low_frequency_plant(tw.model).stiffness_N_per_m == pytest.approx(1700.0, rel=1e-9)
    bad = tmp_path / "bad.toml"
    bad.write_text("[control\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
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
    assert heads == pytest.approx([static_reference_m(0.1), static_reference_m(-0.1)], rel=1e-6)
    with lorentz_gain_installed(compiled=False):
        with pytest.raises(ValueError, match="mjcb_act_gain"):
            Batch(twin.model, nsim=1).step()


def test_derivation_printout_lists_the_chain_and_its_modes(capsys):
    from twin.plant.mechanics import main
    main()
    out = capsys.readouterr().out
    assert "m = 0.085 kg, c = 9.243 N s/m, k = 1691 N/m, alpha = 0.50, f2 = 117.47 Hz" in out
    assert "modes (Hz): [ 22.431 117.47  122.14  203.5   203.5  ]" in out
    h = _hand_chain()
    assert f"intermediate_mass_kg {h['m_i']:.6g}".replace(" ", "") in out.replace(" ", "")


def test_compiled_callback_cache_follows_xdg(monkeypatch, tmp_path):
    from pathlib import Path
    from twin.plant.actuator import _cache_dir
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert _cache_dir() == tmp_path / "stage-twin"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert _cache_dir() == Path(tmp_path / "home" / ".cache" / "stage-twin")


def test_flexure_damping_ratio_reaches_the_compiled_model(twin):
    """The XML carries the 1 % values; a 2 % ratio must come from the derivation, not from the file."""
    global ZETA
    tw = twin.with_overrides(**{"mechanics.flexure_damping_ratio": 0.02, "drive.bandwidth_hz": 1000.0})
    saved, ZETA = ZETA, 0.02
    try:
        hand = _damped_modes(*_hand_system())
    finally:
        ZETA = saved
    np.testing.assert_allclose(_damped_modes(*_compiled_system(tw.model)), hand, rtol=1e-5)
    assert tw.model.actuator_dynprm[0, 0] == pytest.approx(1 / (2 * math.pi * 1000.0), rel=1e-12)


def test_impossible_chains_are_refused():
    from twin.plant.mechanics import derive_chain
    from twin.params import Mechanics
    with pytest.raises(ConfigError, match="no flexure chain .* second mode at 10 Hz"):
        derive_chain(Mechanics(mode2_hz=10.0))  # far below sqrt(k/m)/2pi = 22.45 Hz
    with pytest.raises(ConfigError, match="below the flexures' own share"):
        derive_chain(Mechanics(damping_N_s_per_m=0.01, flexure_damping_ratio=0.2))
