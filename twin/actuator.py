"""The Lorentz-force actuator gain: Kf(x, sign i) from the model's own table, via ``mjcb_act_gain``.

MuJoCo computes the actuator force as gain * act for ``gaintype="user"``; ``act`` is the coil current
(A, the 5 kHz drive filter) and the gain this callback returns is the force constant (N/A) at the head's
absolute position x = length of the actuator's tendon, push for i >= 0 and pull for i < 0. The table
is the model's numeric ``kf_table`` = [n, gap_widening_per_A, x_1..x_n, push_1..push_n, pull_1..pull_n],
so the gain is a pure function of (model, data): any number of twins in one process share the one
callback without interfering. With a gap widening gamma (Sec. 2.4, saturation at high current) each
constant moves away from the push/pull mean by a factor (1 + gamma * |i|).

MuJoCo callbacks are process-global. ``lorentz_gain_installed()`` installs the callback for the duration
of a ``with`` block, nests (a counter), and restores whatever was installed before, as
``mujoco/batch_test.py`` does. ``mujoco.batch`` and ``mujoco.rollout`` run without the GIL and refuse
Python callbacks, so they cannot simulate this model's coil force.
"""
from __future__ import annotations

import threading
from contextlib import contextmanager
from typing import Iterator

import mujoco
import numpy as np

TABLE_NAME = "kf_table"


def table_vector(position_m: np.ndarray, push: np.ndarray, pull: np.ndarray, gap_widening_per_A: float) -> list[float]:
    """The flat layout of numeric ``kf_table``."""
    return [float(len(position_m)), float(gap_widening_per_A), *map(float, position_m), *map(float, push),
            *map(float, pull)]


def force_constant(model: mujoco.MjModel, position_m: float, current_A: float) -> float:
    """Kf (N/A) of ``model``'s table at a position and a current (its sign picks push or pull)."""
    t = model.numeric(TABLE_NAME).data
    n = int(t[0])
    xs = t[2:2 + n]
    push = np.interp(position_m, xs, t[2 + n:2 + 2 * n])
    pull = np.interp(position_m, xs, t[2 + 2 * n:2 + 3 * n])
    widening = t[1] * abs(current_A)
    if widening:
        mean = 0.5 * (push + pull)
        push, pull = mean + (push - mean) * (1.0 + widening), mean + (pull - mean) * (1.0 + widening)
    return float(push if current_A >= 0.0 else pull)


def lorentz_gain(model: mujoco.MjModel, data: mujoco.MjData, actuator_id: int) -> float:
    """``mjcb_act_gain``: the force constant for this actuator's tendon length and activation (coil current)."""
    tendon = model.actuator_trnid[actuator_id, 0]
    return force_constant(model, data.ten_length[tendon], data.act[model.actuator_actadr[actuator_id]])


_lock = threading.Lock()
_depth = 0
_previous: object = None


@contextmanager
def lorentz_gain_installed() -> Iterator[None]:
    """Install ``lorentz_gain`` as MuJoCo's global actuator-gain callback inside the block; restore after."""
    global _depth, _previous
    with _lock:
        if _depth == 0:
            _previous = mujoco.get_mjcb_act_gain()
            mujoco.set_mjcb_act_gain(lorentz_gain)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                mujoco.set_mjcb_act_gain(_previous)
                _previous = None
