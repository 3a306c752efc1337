"""The coil current of each physics step set inside MuJoCo: ``coil_current.c`` as ``mjcb_control``.

Each physics step must apply the drive lag's hat-averaged coil current (``twin.hardware.electronics.DriveLag``,
docs/design.md D12), a closed form in the sample's command u, the coil current i at the sample's start and
the previous command, with weights that depend only on the drive's time constant and the step. Set from Python,
the steps in which the current still settles (7 of 10 at 1e-4 s, 34 of 50 at 2e-5 s) are one ``mj_step`` call
each; set by this callback, a sample is one ``mj_step(model, data, substeps)``, about 5 us less per sample.

Where its inputs live (the layout is in ``coil_current.c``'s comment too):

- the weights, constants of a run, in the model's numeric ``drive_lag`` ([actuator, substeps, settled_after,
  left, right, decay_1 .. decay_{substeps-1}], ``numeric_size(substeps)`` values; ``build_model`` reserves
  it): ``CoilCurrentSteps`` writes DriveLag's own numbers there once, into the model of one run (every
  ``StageHardware`` steps a copy of its model). In the model because a reset of the data must not lose them.
- the sample, in ``mjData.userdata`` ([steps left, u, i, previous u], ``STATE_SIZE``): per-data state, the
  hold (u, i, previous u) written by the electronics (``CoilCurrentSteps.hold`` from Python, or
  ``twin/hardware/electronics.c``), the steps left by ``CoilCurrentSteps.step_held`` before its ``mj_step``,
  and counted down by the callback. At 0
  steps left (the sample done, or the data reset) the callback leaves ``ctrl`` alone, so ``mj_forward``
  and every other model of the process are untouched. A MuJoCo reset of a bad state inside a sample
  (mjWARN_BADQACC and the like, a run the loop then reports diverged) therefore leaves the coil at 0 A, as
  the reset set it, for the rest of that sample, where the Python path goes on setting the lag's currents.

There is no Python version of the callback: the reference (and the fallback without a C compiler) is
``StageHardware`` setting the same currents from the same hold, ``DriveLag.step_currents``, one ``mj_step`` at a
time. The tests
pin the two paths to the same traces bit for bit. ``coil_current_installed()`` installs the callback for a
``with`` block like ``lorentz_gain_installed()``; ``stepped_in_c()`` says whether it is MuJoCo's control
callback now, i.e. whether a sample may be one ``mj_step``.
"""
from __future__ import annotations

import ctypes
import functools
from pathlib import Path
from typing import ContextManager, Sequence

import mujoco
import numpy as np

from controllers.errors import ConfigError
from twin.plant.callbacks import GlobalCallback, compiled_callback, named_numeric

NUMERIC_NAME = "drive_lag"
STATE_STEPS_LEFT, STATE_COMMAND, STATE_CURRENT, STATE_PREVIOUS = range(4)  # the layout of mjData.userdata
STATE_SIZE = 4
_DECAY = 4  # decay_n is the numeric's value _DECAY + n


def numeric_size(substeps: int) -> int:
    """Values of the numeric ``drive_lag`` for ``substeps`` physics steps per sample."""
    return _DECAY + substeps


def drive_lag_numeric(model: mujoco.MjModel) -> np.ndarray:
    """The numeric ``drive_lag`` of ``model`` (a view into it); refuses a model without one or without the userdata."""
    numeric = named_numeric(model, NUMERIC_NAME)
    if model.nuserdata < STATE_SIZE:
        raise ConfigError(f"the model has {model.nuserdata} userdata values; the coil-current callback needs "
                          f"{STATE_SIZE}: not a model built by twin.plant.model.build_model")
    return numeric


class CoilCurrentSteps:
    """``coil_current.c``'s inputs for one model and its data: the drive lag's weights once, then each sample."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, actuator: int, *, substeps: int,
                 settled_after: int, left: float, right: float, decay: Sequence[float]) -> None:
        """``left``, ``right``, ``decay`` (``substeps`` values, ``decay[0]`` unused) and ``settled_after`` are
        ``DriveLag``'s; the numeric must have ``numeric_size(substeps)`` values."""
        numeric = drive_lag_numeric(model)
        if numeric.size != numeric_size(substeps) or len(decay) != substeps:
            raise ConfigError(f"the model's numeric {NUMERIC_NAME!r} has {numeric.size} values, {substeps} physics "
                              f"steps per sample need {numeric_size(substeps)}: the model was built for another "
                              "physics timestep")
        numeric[:] = [actuator, substeps, settled_after, left, right, *decay[1:]]
        self.model, self.data, self.substeps = model, data, substeps
        self._state = memoryview(data.userdata)  # fixed for the data's lifetime; cheaper to write than ndarray

    def hold(self, command_A: float, current_A: float, previous_command_A: float) -> None:
        """The sample's hold (``DriveLag.hold``): the held command, the coil current at the sample's start and
        the previous command (A)."""
        state = self._state
        state[STATE_COMMAND] = command_A
        state[STATE_CURRENT] = current_A
        state[STATE_PREVIOUS] = previous_command_A

    def held(self) -> tuple[float, float, float]:
        """The hold the electronics wrote for this sample, as ``hold`` takes it (A)."""
        state = self._state
        return state[STATE_COMMAND], state[STATE_CURRENT], state[STATE_PREVIOUS]

    def step_held(self) -> None:
        """The sample's ``substeps`` physics steps in one ``mj_step``, each with its coil current set by the
        callback from the hold in userdata."""
        self._state[STATE_STEPS_LEFT] = self.substeps
        mujoco.mj_step(self.model, self.data, self.substeps)


SOURCE = Path(__file__).with_name("coil_current.c")
CONTROL_CALLBACK = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)


@functools.lru_cache(maxsize=1)
def compiled_coil_current():
    """The C callback (a ctypes function pointer), or None (with a warning saying why) when it cannot be built."""
    return compiled_callback(SOURCE, "twin_coil_current", CONTROL_CALLBACK,
                             "the coil current is set from Python, one physics step at a time (the same "
                             "currents, about 5 us per sample slower)")


_CONTROL = GlobalCallback(mujoco.get_mjcb_control, mujoco.set_mjcb_control)


def coil_current_installed(*, compiled: bool = True) -> ContextManager[None]:
    """The C coil-current callback as MuJoCo's global control callback inside the block (none with
    ``compiled=False`` or without a compiler: the Python path then sets the currents); the previous after.
    The outermost block decides for nested ones."""
    return _CONTROL.installed(lambda: compiled_coil_current() if compiled else None)


def stepped_in_c() -> bool:
    """Whether MuJoCo's control callback is now the compiled coil current (installed by this module)."""
    installed = _CONTROL.current
    return installed is not None and mujoco.get_mjcb_control() is installed
