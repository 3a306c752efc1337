"""MuJoCo's profiler timers stopped for a run: ``mjcb_time`` set to a clock that stands still (``stopped_clock.c``).

The Python bindings install a monotonic clock in ``mjcb_time`` (``mujoco.set_mjcb_time(None)`` restores it), and
``mj_step`` reads it at the start and end of each of its timed stages: about a hundred clock reads per 1 kHz
controller sample at the twin's ten physics steps a sample, measured at 7 us of a lean sample's 25 us of
stepping (2026-12-17, this repository's benchmark machine). The twin reads none of ``mjData.timer``; inside
``profiler_timers_stopped()`` their ``number`` still counts and their ``duration`` stays 0 s. The physics is
untouched: no force, state or step depends on the clock. Without a C compiler the default clock stays (a warning
says so) and runs are as before, only slower.
"""
from __future__ import annotations

import ctypes
import functools
from pathlib import Path
from typing import ContextManager

import mujoco

from twin.plant.callbacks import GlobalCallback, compiled_callback

SOURCE = Path(__file__).with_name("stopped_clock.c")
TIME_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_double)


@functools.lru_cache(maxsize=1)
def compiled_stopped_clock():
    """The still clock as a ctypes function pointer, or None (with a warning) when it cannot be built."""
    return compiled_callback(SOURCE, "twin_stopped_clock", TIME_CALLBACK,
                             "MuJoCo's profiler clock stays on (same results, slower runs)")


_TIME = GlobalCallback(mujoco.get_mjcb_time, mujoco.set_mjcb_time)


def profiler_timers_stopped() -> ContextManager[None]:
    """Inside the block MuJoCo's profiler clock stands still; after it, the clock that was there (the bindings'
    default: ``get_mjcb_time()`` is None then, and ``set_mjcb_time(None)`` puts the default back)."""
    return _TIME.installed(compiled_stopped_clock)
