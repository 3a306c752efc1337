"""Pacing a run to the wall clock, to watch it live: one simulated second per second of wall time.

The twin runs tens of times faster than the stage it simulates, so a live view (``twin run ... --connect``)
would receive a long run at once. ``WallClockPace`` is a loop observer (``twin.sim.loop.Observer``): each time
the loop hands over samples (every simulated second), it sleeps until the wall time since the first hand-over
has caught up with the simulated time from the first handed-over sample to the last, divided by ``speed``. It
changes nothing in the run's physics or results, only when its samples reach the other observers (which come
before it in the tuple).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from controllers.errors import check_positive
from twin.hardware.stage_hardware import Event
from twin.sim.loop import Trace


@dataclass
class WallClockPace:
    """Sleeps so that simulated time runs at ``speed`` times the wall clock (``clock``, ``sleep``: seconds)."""

    speed: float = 1.0
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    started: tuple[float, float] | None = field(default=None, init=False)  # (wall s, simulated s) at the first call

    def __post_init__(self) -> None:
        check_positive("pace speed", self.speed, hint="1 is real time")

    def on_samples(self, trace: Trace, start: int, stop: int, events: list[Event]) -> None:
        if self.started is None:
            self.started = (self.clock(), float(trace.t_s[start]))
        wall0, sim0 = self.started
        ahead = (float(trace.t_s[stop - 1]) - sim0) / self.speed - (self.clock() - wall0)
        if ahead > 0:
            self.sleep(ahead)
