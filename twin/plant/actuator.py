"""The Lorentz-force actuator gain: Kf(x, sign i) from the model's own table, via ``mjcb_act_gain``.

MuJoCo computes the actuator force as gain * ctrl for ``gaintype="user"``; ``ctrl`` is the coil current
(A, from the drive model of ``twin.hardware``) and the gain this callback returns is the force constant (N/A) at the head's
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
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import mujoco
import numpy as np

from controllers.errors import ConfigError
from controllers.force_constant import kf_from_table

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


def force_constant(model: mujoco.MjModel, position_m: float, current_A: float, actuator_id: int = 0) -> float:
    """Kf (N/A) of ``model``'s table at a position and a current (its sign picks push or pull)."""
    return kf_from_table(model_table(model, actuator_id), position_m, current_A)


def lorentz_gain(model: mujoco.MjModel, data: mujoco.MjData, actuator_id: int) -> float:
    """``mjcb_act_gain`` in Python: the force constant for the actuator's tendon length and coil current."""
    tendon = model.actuator_trnid[actuator_id, 0]
    return kf_from_table(model_table(model, actuator_id), data.ten_length[tendon], data.ctrl[actuator_id])


SOURCE = Path(__file__).with_name("lorentz_gain.c")


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "stage-twin"


# no fused multiply-adds: on CPUs with FMA they would round differently from the Python reference
CFLAGS = ["-O2", "-ffp-contract=off", "-shared", "-fPIC"]


@functools.lru_cache(maxsize=1)
def compiled_lorentz_gain():
    """The C callback (a ctypes function pointer), or None (with a warning saying why) when it cannot be built.

    ``lorentz_gain.c`` is compiled against MuJoCo's own headers (shipped in the wheel) into
    ``~/.cache/stage-twin`` (``$XDG_CACHE_HOME``), once per source, flags and MuJoCo version.
    """
    package = Path(mujoco.__file__).parent
    include = package / "include"
    # linked against MuJoCo's own library for mju_error (ctypes loads the callback with local symbols only)
    libraries = sorted(package.glob("libmujoco.so*")) + sorted(package.glob("libmujoco*.dylib"))
    link = [str(libraries[0]), f"-Wl,-rpath,{package}"] if libraries else []
    key = hashlib.sha256(SOURCE.read_bytes() + " ".join(CFLAGS + link).encode()
                         + mujoco.__version__.encode()).hexdigest()[:16]
    lib_path = _cache_dir() / f"lorentz_gain-{key}.so"
    fallback = "the Python Lorentz-gain callback runs instead (same forces, about twice slower)"
    try:
        if not lib_path.is_file():
            compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
            if compiler is None:
                warnings.warn(f"no C compiler (cc, gcc or $CC) found; {fallback}", RuntimeWarning, stacklevel=2)
                return None
            lib_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = lib_path.with_name(f"{lib_path.name}.{os.getpid()}.tmp")
            done = subprocess.run([compiler, *CFLAGS, f"-I{include}", str(SOURCE), "-o", str(tmp), *link, "-lm"],
                                  capture_output=True, text=True)
            if done.returncode != 0:
                warnings.warn(f"compiling {SOURCE.name} with {compiler} failed; {fallback}:\n{done.stderr.strip()}",
                              RuntimeWarning, stacklevel=2)
                return None
            os.replace(tmp, lib_path)  # atomic: parallel workers may race to build it
        lib = ctypes.CDLL(str(lib_path))
    except OSError as exc:  # no writable cache, or a library that will not load
        warnings.warn(f"the compiled Lorentz-gain callback is unavailable ({exc}); {fallback}", RuntimeWarning,
                      stacklevel=2)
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
