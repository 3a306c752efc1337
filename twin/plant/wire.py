"""The coil's wires: a rate-independent (Dahl) hysteresis force on the head (N), in MuJoCo's passive forces.

The wires leave the moving coil through slots (Sec. 2.5) and are "supple", but the paper still names them
among the disturbances "especially for submillimeter displacements" (Sec. 5.1). Their elastic part is a
spring to ground in the MJCF model (``mechanics.wire_stiffness_N_per_m``); this is their friction-like
part: stranded copper in silicone slips internally, so the force depends on the path, not on the speed.

Dahl's model with exponent 1: dF/dx = (F_s sign(dx) - F) / x_c, i.e. after a reversal the force relaxes
exponentially, over the transition length x_c (m), towards +-F_s (N), the sign of the motion. Over one
monotone step dx it is integrated exactly: F <- s F_s + (F - s F_s) exp(-|dx| / x_c), s = sign(dx). The
wire's force on the head is -F (it resists the motion), applied at the head's centre of mass along x.

It runs inside MuJoCo's passive forces, so that a sample stays one ``mj_step(model, data, substeps)``: the
state moves once per sample, at its first physics step, from the head's position (the tendon ``head_x``) at
the sample's start, and -F is applied at each of the sample's steps, the force held over the sample as the
twin has calibrated it (``mechanics.wire_hysteresis_N``, docs/design.md). Updated at every physics step
instead, the force follows the head within the sample; at 1e-4 s that moves ``twin reproduce --quick``'s
metrics by up to tens of per cent (a 5 um transition length against up to 3 um of motion per sample), far
beyond the 2 % convergence tolerance (D12), so that would be a change of the plant to recalibrate, not of
its numerics. Where the inputs live:

- F_s, x_c and the tendon and body indices in the model's numeric ``wire_dahl`` ([tendon, body, F_s, x_c],
  written by ``twin.plant.model.build_model``; F_s = 0 switches the callback off);
- the state in ``mjData.userdata``, after the coil current's (``twin.plant.coil_current``): F
  (``STATE_FORCE``), the position it was last updated at (``STATE_POSITION``) and the update flag
  (``STATE_UPDATE``, set by ``StageHardware`` before each sample, cleared by the update): per data, zeroed by
  a reset.

Two implementations of the same function: ``wire_hysteresis`` (Python, the reference) and ``wire_hysteresis.c``
(compiled at first use, ``compiled_wire_hysteresis``), pinned bit for bit by the tests.
``wire_hysteresis_installed()`` installs one for a ``with`` block like ``lorentz_gain_installed()``;
``hysteresis_in_callback()`` says whether one of them is MuJoCo's passive callback now.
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
from twin.plant.callbacks import GlobalCallback, compiled_callback, named_numeric
from twin.plant.coil_current import STATE_SIZE as COIL_STATE_SIZE

NUMERIC_NAME = "wire_dahl"
NUMERIC_SIZE = 4  # [tendon, body, saturation force N, transition length m]
STATE_FORCE, STATE_POSITION, STATE_UPDATE = range(COIL_STATE_SIZE, COIL_STATE_SIZE + 3)  # in mjData.userdata
STATE_END = COIL_STATE_SIZE + 3  # userdata values the twin's callbacks need
_ZERO = np.zeros(3)


def wire_numeric(model: mujoco.MjModel) -> np.ndarray:
    """The numeric ``wire_dahl`` of ``model`` (a view into it); refuses a model without it."""
    return named_numeric(model, NUMERIC_NAME)


def wire_hysteresis(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """``mjcb_passive`` in Python: the Dahl update for the head's move since the last update when the flag is
    set, and -F on the head (the module docstring, operation for operation as ``wire_hysteresis.c``)."""
    try:
        numeric = model.numeric(NUMERIC_NAME)
    except KeyError:
        return  # not a model of the stage twin
    adr, size = model.numeric_adr[numeric.id], model.numeric_size[numeric.id]
    if size != NUMERIC_SIZE or model.nuserdata < STATE_END:
        raise ConfigError(f"numeric {NUMERIC_NAME!r} has {size} values and the model {model.nuserdata} userdata "
                          f"values; expected {NUMERIC_SIZE} and at least {STATE_END}")
    tendon, body, saturation, length = model.numeric_data[adr:adr + NUMERIC_SIZE]
    if saturation <= 0.0:
        return
    tendon, body = int(tendon), int(body)
    if not (0 <= tendon < model.ntendon and 1 <= body < model.nbody and length > 0.0):
        raise ConfigError(f"numeric {NUMERIC_NAME!r} names tendon {tendon}, body {body}, length {length:g}; "
                          f"expected a tendon of the model's {model.ntendon}, a body of its {model.nbody} and a "
                          "positive length")
    state = data.userdata
    if state[STATE_UPDATE] != 0.0:
        x = data.ten_length[tendon]
        dx = x - state[STATE_POSITION]
        state[STATE_POSITION] = x
        state[STATE_UPDATE] = 0.0
        if dx != 0.0:
            target = math.copysign(saturation, dx)
            state[STATE_FORCE] = target + (state[STATE_FORCE] - target) * math.exp(-abs(dx) / length)
    mujoco.mj_applyFT(model, data, np.array([-state[STATE_FORCE], 0.0, 0.0]), _ZERO, data.xipos[body], body,
                      data.qfrc_passive)


SOURCE = Path(__file__).with_name("wire_hysteresis.c")
PASSIVE_CALLBACK = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)


@functools.lru_cache(maxsize=1)
def compiled_wire_hysteresis():
    """The C callback (a ctypes function pointer), or None (with a warning saying why) when it cannot be built."""
    return compiled_callback(SOURCE, "twin_wire_hysteresis", PASSIVE_CALLBACK,
                             "the Python wire-hysteresis callback runs instead (same forces, slower)")


_PASSIVE = GlobalCallback(mujoco.get_mjcb_passive, mujoco.set_mjcb_passive)


def wire_hysteresis_installed(*, compiled: bool = True) -> ContextManager[None]:
    """The wires' hysteresis as MuJoCo's global passive callback inside the block (the C one when ``compiled``
    and available, else the Python reference); the previous after. The outermost block decides for nested ones."""
    def choose():
        fast = compiled_wire_hysteresis() if compiled else None
        return fast if fast is not None else wire_hysteresis
    return _PASSIVE.installed(choose)


def hysteresis_in_callback() -> bool:
    """Whether MuJoCo's passive callback is now one this module installed."""
    installed = _PASSIVE.current
    return installed is not None and mujoco.get_mjcb_passive() is installed
