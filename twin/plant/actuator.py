"""The Lorentz-force actuator gain: Kf(x, i) (N/A) from the model's own table, via ``mjcb_act_gain``.

MuJoCo computes the actuator force as gain * ctrl for ``gaintype="user"``; ``ctrl`` is the coil current
(A, from the drive model of ``twin.hardware``) and the gain this callback returns is the force constant (N/A) at the head's
absolute position x = length of the actuator's tendon. The push/pull asymmetry of the table is smooth in the
current (Sec. 2.4: the coil's field attracted to the back plate, a force even in i, whose share saturates):
Kf = mean + (push - mean) (1 + gamma |i|) tanh(i / i_k), with the knee current i_k in ``gainprm[1]``
(``coil.asymmetry_knee_A``); so F = Kf i has the same slope, the mean constant, on both sides of i = 0, and
the table's push (i > 0) or pull (i < 0) constant once |i| >> i_k. The table is
the model's numeric whose index is the actuator's ``gainprm[0]``, laid out as
[n, gap_widening_per_A, x_1..x_n, push_1..push_n, pull_1..pull_n]; so the gain is a pure function of
(model, data) and any number of twins in one process share the one callback without interfering. With a
gap widening gamma (Sec. 2.4, saturation at high current) each constant moves away from the push/pull mean
by a factor (1 + gamma |i|).

Two implementations of the same function: the Python callback ``lorentz_gain`` (the reference, also used
for the drive's back-EMF) and ``lorentz_gain.c``, compiled at first use against MuJoCo's headers and
installed through ctypes (``compiled_lorentz_gain``, by ``twin.plant.callbacks``). MuJoCo calls the C one
without entering Python, about 3 us less per physics step, i.e. half the closed loop's time. The tests pin
the two to the same forces bit for bit. Without a C compiler the Python callback is used.

MuJoCo callbacks are process-global. ``lorentz_gain_installed()`` installs a callback for the duration of
a ``with`` block, nests (a counter), and restores whatever was installed before, as ``mujoco/batch_test.py``
does. ``mujoco.batch`` and ``mujoco.rollout`` refuse Python callbacks; they accept the compiled one.
"""
from __future__ import annotations

import ctypes
import functools
import math
from pathlib import Path
from typing import ContextManager

import mujoco
import numpy as np

from controllers.errors import ConfigError
from controllers.force_constant import push_pull_at
from twin.plant.callbacks import GlobalCallback, compiled_callback

TABLE_NAME = "kf_table"


def model_table(model: mujoco.MjModel, actuator_id: int = 0) -> np.ndarray:
    """The numeric table an actuator's gain reads (a view into the model); refuses a model that has none.

    The same checks as ``lorentz_gain.c``: gainprm[0] is the index of the numeric ``kf_table``, whose size is
    2 + 3 n for its header n >= 2.
    """
    index = float(model.actuator_gainprm[actuator_id, 0])
    k = int(index)
    if index != k or not 0 <= k < model.nnumeric or model.numeric(k).name != TABLE_NAME:
        raise ConfigError(f"actuator {actuator_id}'s gainprm[0] = {index:g} names no numeric {TABLE_NAME!r} "
                          f"(the model has {model.nnumeric} numerics): not a model of the stage twin")
    adr, size = model.numeric_adr[k], model.numeric_size[k]
    table = model.numeric_data[adr:adr + size]
    n = int(table[0]) if size else 0
    if n < 2 or size != 2 + 3 * n or table[0] != n:
        raise ConfigError(f"numeric {TABLE_NAME!r} has {size} values, header n = {table[0] if size else 0:g}; "
                          "expected 2 + 3 n with n >= 2")
    return table


def plant_force_constant(table: np.ndarray, position_m: float, current_A: float, knee_A: float) -> float:
    """Kf (N/A) of the plant at a position (m) and a coil current (A): the formula of the module docstring,
    operation for operation as ``lorentz_gain.c`` (``math.tanh`` is the C library's)."""
    push, pull = push_pull_at(table, position_m)
    mean = 0.5 * (push + pull)
    half = 0.5 * (push - pull)
    widening = 1.0 + table[1] * abs(current_A)
    side = math.tanh(current_A / knee_A) if knee_A > 0.0 else (1.0 if current_A >= 0.0 else -1.0)
    return mean + half * widening * side


def force_constant(model: mujoco.MjModel, position_m: float, current_A: float, actuator_id: int = 0) -> float:
    """Kf (N/A) of ``model``'s coil at a position and a current."""
    return plant_force_constant(model_table(model, actuator_id), position_m, current_A,
                                float(model.actuator_gainprm[actuator_id, 1]))


def lorentz_gain(model: mujoco.MjModel, data: mujoco.MjData, actuator_id: int) -> float:
    """``mjcb_act_gain`` in Python: the force constant for the actuator's tendon length and coil current."""
    tendon = model.actuator_trnid[actuator_id, 0]
    return plant_force_constant(model_table(model, actuator_id), data.ten_length[tendon], data.ctrl[actuator_id],
                                float(model.actuator_gainprm[actuator_id, 1]))


SOURCE = Path(__file__).with_name("lorentz_gain.c")
GAIN_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int)


@functools.lru_cache(maxsize=1)
def compiled_lorentz_gain():
    """The C callback (a ctypes function pointer), or None (with a warning saying why) when it cannot be built
    (``twin.plant.callbacks.compiled_callback``: compiled once per source, flags and MuJoCo version)."""
    return compiled_callback(SOURCE, "twin_lorentz_gain", GAIN_CALLBACK,
                             "the Python Lorentz-gain callback runs instead (same forces, about twice slower)")


_GAIN = GlobalCallback(mujoco.get_mjcb_act_gain, mujoco.set_mjcb_act_gain)


def lorentz_gain_installed(*, compiled: bool = True) -> ContextManager[None]:
    """Install the Lorentz gain as MuJoCo's global actuator-gain callback inside the block; restore after.

    ``compiled`` picks the C callback when available (the outermost block decides for nested ones).
    """
    def choose():
        fast = compiled_lorentz_gain() if compiled else None
        return fast if fast is not None else lorentz_gain
    return _GAIN.installed(choose)
