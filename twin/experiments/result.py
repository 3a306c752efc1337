"""What every experiment and study returns: ``ExperimentResult`` (JSON-ready data, and the traces its figures draw)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from twin.sim.api import RunResult
from twin.sim.loop import Trace


@dataclass
class ExperimentResult:
    """An experiment's JSON-ready ``data``, and per run label the ``traces`` and ``settings``
    (``RunResult.to_json()`` without its events) that figures draw and caption."""

    name: str
    data: dict[str, Any]
    traces: dict[str, Trace] = field(default_factory=dict)
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    # per (row index, metric key) the metric of each DAC1 code phase: the run-to-run spread a single measurement
    # like the paper's samples once (twin.report.intervals); kept out of ``data`` (64 numbers per metric)
    phase_values: dict[tuple[int, str], list[float]] = field(default_factory=dict)

    def keep(self, label: str, result: RunResult, *, trace: bool = True) -> None:
        if trace:
            self.traces[label] = result.trace
        self.settings[label] = {k: v for k, v in result.to_json().items() if k != "events"}


class ExperimentInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM) stopped a study that keeps what finished: ``result`` is the study over its finished
    runs (None if none finished), ``finished`` says how many of how many (``twin experiment`` writes the
    result and says so)."""

    def __init__(self, result: ExperimentResult | None, finished: str) -> None:
        super().__init__(finished)
        self.result, self.finished = result, finished
