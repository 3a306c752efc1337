"""The sample time (s) that discrete blocks carry, and the one check where they combine: blocks of different
timebases do not make one sampled loop (as python-control's ``dt`` and ``common_timebase``)."""
from __future__ import annotations

from controllers.errors import ConfigError


def common_timebase(**sample_times_s: float | None) -> float:
    """The one sample time (s) of the named blocks that carry one (None: a block without its own); blocks on
    different timebases are a ``ConfigError`` naming each."""
    carried = {name: ts for name, ts in sample_times_s.items() if ts is not None}
    if not carried:
        raise ConfigError("no block carries a sample time")
    first = next(iter(carried.values()))
    if any(abs(ts - first) > 1e-12 * first for ts in carried.values()):
        raise ConfigError("blocks on different timebases cannot run in one loop: "
                          + ", ".join(f"{name} {ts * 1e3:g} ms" for name, ts in carried.items())
                          + "; build them from one parameter set (control.sample_time_s)")
    return first
