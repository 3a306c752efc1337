"""The wires' Dahl hysteresis inside MuJoCo's passive forces: the closed form, the C callback = the Python one."""
import contextlib
import copy
import math

import mujoco
import numpy as np
import pytest

from controllers.errors import ConfigError
from twin import Sine, Twin
from twin.plant import wire
from twin.plant.model import StagePhysics

SATURATION_N, LENGTH_M = 2e-3, 5e-6


def _physics(twin, saturation_N=SATURATION_N):
    model = copy.copy(twin.stepping_model)
    wire.wire_numeric(model)[2:] = saturation_N, LENGTH_M
    return StagePhysics(model)


def _wire_force_at(physics, positions_m):
    """Place the head (both slides share its x: all on the inner one) at each position in turn and evaluate the
    passive forces with the update flag set (a sample's first step), then once more without it (the sample's
    other steps); the Dahl state F and the head's x force read back from qfrc_passive, both times."""
    model, data = physics.model, physics.data
    inner = model.jnt_qposadr[model.joint("flexure_inner").id]
    states, forces = [], []
    for x in positions_m:
        data.qpos[inner] = x
        data.userdata[wire.STATE_UPDATE] = 1.0
        for _ in range(2):
            mujoco.mj_forward(model, data)
            spring_only = data.qfrc_spring[inner] + data.qfrc_damper[inner] + data.qfrc_gravcomp[inner]
            states.append(data.userdata[wire.STATE_FORCE])
            forces.append(data.qfrc_passive[inner] - spring_only)
    return np.array(states), np.array(forces)


PATH_M = [0.0, 2e-6, 5e-6, 20e-6, 12e-6, 12e-6, 3e-6]


def _dahl_closed_form(path_m):
    """F along a path of monotone pieces: from F0, a move X in direction s ends at s F_s + (F0 - s F_s) e^(-X / x_c)."""
    force, out = 0.0, []
    for a, b in zip([0.0] + path_m[:-1], path_m):
        if b != a:
            s = math.copysign(SATURATION_N, b - a)
            force = s + (force - s) * math.exp(-abs(b - a) / LENGTH_M)
        out.append(force)
    return np.array(out)


@pytest.mark.parametrize("compiled", [False, True])
def test_the_passive_callback_follows_dahls_closed_form_and_pushes_the_head_back(twin, compiled):
    """Up 20 um (F -> 98 % of F_s), back 8 um, held, back 9 um: the state is the closed form's and the head feels
    -F along x; a call without the flag, or at the same position (the held step), changes nothing."""
    if compiled and wire.compiled_wire_hysteresis() is None:
        pytest.skip("no C compiler: the twin runs the Python callback")
    physics = _physics(twin)
    with wire.wire_hysteresis_installed(compiled=compiled):
        states, forces = _wire_force_at(physics, PATH_M)
    assert physics.data.userdata[wire.STATE_UPDATE] == 0.0  # the update cleared the flag
    expected = np.repeat(_dahl_closed_form(PATH_M), 2)
    np.testing.assert_allclose(states, expected, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(forces, -expected, rtol=1e-9, atol=1e-15)
    assert states[6] > 0.98 * SATURATION_N and states[-1] < 0  # saturated upwards (at 20 um), then reversed


def test_compiled_wire_hysteresis_equals_the_python_one_step_by_step(twin):
    """Stepping under a varying coil force, updated every tenth step (a sample of ten), the C and Python
    callbacks give the same passive forces and states to the last bit."""
    if wire.compiled_wire_hysteresis() is None:
        pytest.skip("no C compiler: the twin runs the Python callback")
    from twin.plant.actuator import lorentz_gain_installed
    runs = []
    for compiled in (False, True):
        physics = _physics(twin)
        seen = []
        with lorentz_gain_installed(), wire.wire_hysteresis_installed(compiled=compiled):
            for k in range(300):
                physics.ctrl[physics.actuator] = 0.2 * math.sin(k / 15.0)
                physics.data.userdata[wire.STATE_UPDATE] = float(k % 10 == 0)
                mujoco.mj_step(physics.model, physics.data)
                seen.append((*physics.data.qfrc_passive, *physics.data.userdata, *physics.data.qpos))
        runs.append(np.array(seen))
    assert np.array_equal(runs[0], runs[1])
    assert np.ptp(runs[1][:, physics.model.nv + wire.STATE_FORCE]) > SATURATION_N  # it swung both ways


def test_a_run_with_the_wires_hysteresis_is_bit_identical_on_both_paths():
    hysteretic = {"mechanics.wire_hysteresis_N": 1e-3}
    ref = Twin(compiled=False, **hysteretic).run(Sine(amplitude=0.2e-3, frequency=5.0), duration=0.3)
    fast = Twin(**hysteretic).run(Sine(amplitude=0.2e-3, frequency=5.0), duration=0.3)
    assert np.array_equal(ref.trace.true_position_m, fast.trace.true_position_m)
    assert np.array_equal(ref.trace.dac1_code, fast.trace.dac1_code)


@pytest.mark.parametrize("compiled", [False, True])
def test_no_saturation_force_no_passive_force_and_other_models_untouched(twin, compiled):
    if compiled and wire.compiled_wire_hysteresis() is None:
        pytest.skip("no C compiler here")
    foreign = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><joint type="slide"/><geom size=".1"/>'
                                             '</body></worldbody></mujoco>')
    data = mujoco.MjData(foreign)
    data.qpos[0] = 1.0
    with wire.wire_hysteresis_installed(compiled=compiled):
        mujoco.mj_forward(foreign, data)
        states, forces = _wire_force_at(_physics(twin, saturation_N=0.0), PATH_M)
    assert data.qfrc_passive[0] == 0.0
    assert not states.any() and not forces.any()


def test_a_bad_wire_numeric_is_refused_by_both_callbacks(twin):
    for compiled in (False, True):
        if compiled and wire.compiled_wire_hysteresis() is None:
            continue
        physics = _physics(twin)
        wire.wire_numeric(physics.model)[0] = physics.model.ntendon  # no such tendon
        with wire.wire_hysteresis_installed(compiled=compiled), pytest.raises((mujoco.FatalError, ConfigError),
                                                                               match="names tendon"):
            mujoco.mj_forward(physics.model, physics.data)


def test_hardware_stepped_outside_the_callbacks_block_still_has_the_wires_hysteresis(twin):
    """A sample stepped without the passive callback installed runs the Python reference for that sample: the
    same head positions, to the last bit, as inside the block with the C callback."""
    from twin.plant.actuator import lorentz_gain_installed
    tw = twin.with_overrides(**{"mechanics.wire_hysteresis_N": 1e-3})
    runs = []
    for block in (False, True):
        hw = tw.hardware()
        positions = []
        with lorentz_gain_installed(), wire.wire_hysteresis_installed() if block else contextlib.nullcontext():
            for k in range(60):
                hw.write_dacs(int(3000 * math.sin(k / 6.0)), 0)
                hw.advance()
                positions.append(hw.physics.head_position_m)
        runs.append(positions)
    assert runs[0] == runs[1]
    assert mujoco.get_mjcb_passive() is None  # the sample's own block put back what was there
