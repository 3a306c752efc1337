"""MuJoCo's process-wide callbacks for the twin: a C callback compiled at first use, a callback installed for a block.

``compiled_callback(source, symbol, signature, fallback)`` compiles one of the twin's C files against
MuJoCo's own headers (shipped in the wheel) and library, with this package's headers (``kf_table.h``, shared by
``lorentz_gain.c`` and ``twin/hardware/electronics.c``) on the include path, into ``~/.cache/stage-twin``
(``$XDG_CACHE_HOME``), once per source, headers, flags and MuJoCo version, and returns the function as a ctypes
pointer (``signature``: a ``ctypes.CFUNCTYPE`` for a MuJoCo callback, a ``ctypes.PYFUNCTYPE`` for a function
Python calls). Without a compiler, or when
the compile or the loading fails, it warns (a RuntimeWarning with the compiler's message and what runs instead)
and returns None; the caller's Python reference then runs. The flags forbid fused multiply-adds: on CPUs with
FMA they would round differently from the Python reference, and every C callback here must compute the same
doubles as its Python twin, operation for operation (the tests compare them bit for bit).

``GlobalCallback`` is one of MuJoCo's global callback slots (``mjcb_act_gain``, ``mjcb_control``): MuJoCo calls
it for every model of the process. ``installed(choose)`` puts ``choose()`` in the slot for the duration of a
``with`` block, nests (a counter: the outermost block chooses for nested ones), and restores whatever was there
before, as ``mujoco/batch_test.py`` does.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import threading
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

import mujoco
import numpy as np

from controllers.errors import ConfigError

# no fused multiply-adds: on CPUs with FMA they would round differently from the Python reference
CFLAGS = ["-O2", "-ffp-contract=off", "-shared", "-fPIC"]
HEADERS = Path(__file__).parent  # the C headers the sources share (kf_table.h): on the include path, in the key


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "stage-twin"


def compiled_callback(source: Path, symbol: str, signature: type, fallback: str):
    """``symbol`` of the C file ``source`` as a ctypes function of ``signature``, or None (with a RuntimeWarning
    ending in ``fallback``, what runs instead) when it cannot be built or loaded."""
    package = Path(mujoco.__file__).parent
    include = package / "include"
    # linked against MuJoCo's own library for mju_error (ctypes loads the callback with local symbols only)
    libraries = sorted(package.glob("libmujoco.so*")) + sorted(package.glob("libmujoco*.dylib"))
    link = [str(libraries[0]), f"-Wl,-rpath,{package}"] if libraries else []
    headers = b"".join(h.read_bytes() for h in sorted(HEADERS.glob("*.h")))
    key = hashlib.sha256(source.read_bytes() + headers + " ".join(CFLAGS + link).encode()
                         + mujoco.__version__.encode()).hexdigest()[:16]
    lib_path = _cache_dir() / f"{source.stem}-{key}.so"
    try:
        if not lib_path.is_file():
            compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
            if compiler is None:
                warnings.warn(f"no C compiler (cc, gcc or $CC) found; {fallback}", RuntimeWarning, stacklevel=3)
                return None
            lib_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = lib_path.with_name(f"{lib_path.name}.{os.getpid()}.tmp")
            done = subprocess.run([compiler, *CFLAGS, f"-I{include}", f"-I{HEADERS}", str(source), "-o", str(tmp),
                                   *link, "-lm"], capture_output=True, text=True)
            if done.returncode != 0:
                warnings.warn(f"compiling {source.name} with {compiler} failed; {fallback}:\n{done.stderr.strip()}",
                              RuntimeWarning, stacklevel=3)
                return None
            os.replace(tmp, lib_path)  # atomic: parallel workers may race to build it
        lib = ctypes.CDLL(str(lib_path))
    except OSError as exc:  # no writable cache, or a library that will not load
        warnings.warn(f"the compiled {source.name} is unavailable ({exc}); {fallback}", RuntimeWarning, stacklevel=3)
        return None
    return signature(ctypes.cast(getattr(lib, symbol), ctypes.c_void_p).value)


class GlobalCallback:
    """One of MuJoCo's global callback slots, installed for ``with`` blocks (module docstring)."""

    def __init__(self, get: Callable[[], object], set_: Callable[[object], None]) -> None:
        self._get, self._set = get, set_
        self._lock = threading.Lock()
        self._depth = 0
        self._previous: object = None
        self.current: object = None  # what the outermost block installed; None outside every block

    @contextmanager
    def installed(self, choose: Callable[[], object]) -> Iterator[None]:
        """``choose()`` (called by the outermost block only) in the slot inside the block; the previous after."""
        with self._lock:
            if self._depth == 0:
                self._previous = self._get()
                self.current = choose()
                self._set(self.current)
            self._depth += 1
        try:
            yield
        finally:
            with self._lock:
                self._depth -= 1
                if self._depth == 0:
                    self._set(self._previous)
                    self._previous = self.current = None


def named_numeric(model: mujoco.MjModel, name: str) -> np.ndarray:
    """The numeric ``name`` of ``model`` (a view into its data) that a callback reads; refuses a model without it."""
    try:
        numeric = model.numeric(name)
    except KeyError:
        raise ConfigError(f"the model has no numeric {name!r}: not a model built by "
                          "twin.plant.model.build_model") from None
    adr, size = model.numeric_adr[numeric.id], model.numeric_size[numeric.id]
    return model.numeric_data[adr:adr + size]
