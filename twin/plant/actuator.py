"""The Lorentz-force actuator gain: Kf(x, sign i) from the model's own table, via ``mjcb_act_gain``.

MuJoCo computes the actuator force as gain * act for ``gaintype="user"``; ``act`` is the coil current
(A, the 5 kHz drive filter) and the gain this callback returns is the force constant (N/A) at the head's
absolute position x = length of the actuator's tendon, push for i >= 0 and pull for i < 0. The table is
the model's numeric whose index is the actuator's ``gainprm[0]``, laid out as
[n, gap_widening_per_A, x_1..x_n, push_1..push_n, pull_1..pull_n]; so the gain is a pure function of
(model, data) and any number of twins in one process share the one callback without interfering. With a
gap widening gamma (Sec. 2.4, saturation at high current) each constant moves away from the push/pull mean
by a factor (1 + gamma |i|).

Two implementations of the same function: the Python callback ``lorentz_gain`` (the reference, also used
for the drive's back-EMF) and ``lorentz_gain.c``, compiled at first use against MuJoCo's headers and
installed through ctypes (``compiled_lorentz_gain``). MuJoCo calls the C one without entering Python,
about 3 us less per physics step, i.e. half the closed loop's time. The tests pin the two to the same
forces bit for bit. Without a C compiler the Python callback is used.

MuJoCo callbacks are process-global. ``lorentz_gain_installed()`` installs a callback for the duration of
a ``with`` block, nests (a counter), and restores whatever was installed before, as ``mujoco/batch_test.py``
does. ``mujoco.batch`` and ``mujoco.rollout`` refuse Python callbacks; they accept the compiled one.
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import mujoco
import numpy as np

from controllers.force_constant import kf_from_table

TABLE_NAME = "kf_table"


def model_table(model: mujoco.MjModel, actuator_id: int = 0) -> np.ndarray:
    """The numeric table an actuator's gain reads (a view into the model)."""
    k = int(model.actuator_gainprm[actuator_id, 0])
    adr = model.numeric_adr[k]
    return model.numeric_data[adr:adr + model.numeric_size[k]]


def force_constant(model: mujoco.MjModel, position_m: float, current_A: float, actuator_id: int = 0) -> float:
    """Kf (N/A) of ``model``'s table at a position and a current (its sign picks push or pull)."""
    return kf_from_table(model_table(model, actuator_id), position_m, current_A)


def lorentz_gain(model: mujoco.MjModel, data: mujoco.MjData, actuator_id: int) -> float:
    """``mjcb_act_gain`` in Python: the force constant for the actuator's tendon length and coil current."""
    tendon = model.actuator_trnid[actuator_id, 0]
    return kf_from_table(model_table(model, actuator_id), data.ten_length[tendon],
                         data.act[model.actuator_actadr[actuator_id]])


SOURCE = Path(__file__).with_name("lorentz_gain.c")


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "stage-twin"


@functools.lru_cache(maxsize=1)
def compiled_lorentz_gain():
    """The C callback (a ctypes function pointer), or None when no C compiler is at hand.

    ``twin/lorentz_gain.c`` is compiled against MuJoCo's own headers (shipped in the wheel) into
    ``~/.cache/stage-twin`` (``$XDG_CACHE_HOME``), once per source and MuJoCo version.
    """
    include = Path(mujoco.__file__).parent / "include"
    key = hashlib.sha256(SOURCE.read_bytes() + mujoco.__version__.encode()).hexdigest()[:16]
    lib_path = _cache_dir() / f"lorentz_gain-{key}.so"
    try:
        if not lib_path.is_file():
            compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
            if compiler is None:
                return None
            lib_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = lib_path.with_name(f"{lib_path.name}.{os.getpid()}.tmp")
            done = subprocess.run([compiler, "-O2", "-shared", "-fPIC", f"-I{include}", str(SOURCE), "-o", str(tmp),
                                   "-lm"], capture_output=True, text=True)
            if done.returncode != 0:
                return None
            os.replace(tmp, lib_path)  # atomic: parallel workers may race to build it
        lib = ctypes.CDLL(str(lib_path))
    except OSError:  # no writable cache, or a library that will not load: the Python callback serves
        return None
    return GAIN_CALLBACK(ctypes.cast(lib.twin_lorentz_gain, ctypes.c_void_p).value)


GAIN_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int)


_lock = threading.Lock()
_depth = 0
_previous: object = None


@contextmanager
def lorentz_gain_installed(*, compiled: bool = True) -> Iterator[None]:
    """Install the Lorentz gain as MuJoCo's global actuator-gain callback inside the block; restore after.

    ``compiled`` picks the C callback when available (the outermost block decides for nested ones).
    """
    global _depth, _previous
    with _lock:
        if _depth == 0:
            _previous = mujoco.get_mjcb_act_gain()
            fast = compiled_lorentz_gain() if compiled else None
            mujoco.set_mjcb_act_gain(fast if fast is not None else lorentz_gain)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                mujoco.set_mjcb_act_gain(_previous)
                _previous = None
