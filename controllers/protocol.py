"""The pluggable controller interface: what any controller must offer to run in the twin (or on the stage).

A controller is any object with

    step(encoder_count: int, reference_m: float, next_reference_m: float | None) -> (dac1_code, dac2_code)
    reset() -> None

called once per sample k (1 kHz): ``encoder_count`` is the encoder's count at t_k (10 nm each),
``reference_m`` is r_k and ``next_reference_m`` r_{k+1} (metres); the two integer codes take effect at once
and hold until the next sample. ``reset()`` returns it to its state before the first sample. That is all the
NI card offers the real controller, so a class that satisfies ``Controller`` runs unchanged in
``Twin.run(controller=...)``, ``twin run``, sweeps and the report. Optional members the twin uses if present:

- ``last``: a ``ControllerSignals`` of the last sample (forces, currents), recorded in the trace; NaN without it;
- ``plan(reference_m: numpy.ndarray)`` (a ``PlanningController``): called with the whole reference before a
  run, for controllers with preview (references are planned in advance, e.g. ``ZpetcController``);
- ``learn() -> bool``, ``best_trial``, ``stop_reason`` and ``stop_message`` (a ``LearningController``, which
  also plans): ``learn`` is called after each trial of a repeated reference and returns False once learning
  has stopped; the run then keeps the last trial, or the best one if learning diverged
  (``IterativeLearningController``).

Example, a proportional controller on DAC1 (the docs' example; tested)::

    class Proportional:
        def __init__(self, config, table):  # a factory for Twin.run takes the config and force table
            self.config = config
        def reset(self):
            pass
        def step(self, encoder_count, reference_m, next_reference_m=None):
            c = self.config
            force = 2000.0 * (reference_m - encoder_count * c.encoder_resolution_m)  # N
            return c.dac.code(-c.drive.voltage(force / c.average_N_per_A)), 0

    Twin().run(Sine(0.1e-3, 1.0), duration=2.0, controller=Proportional)
"""
from __future__ import annotations

from enum import Enum
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Controller(Protocol):
    """Encoder count and reference in, two DAC codes out, explicit reset (see the module docstring)."""

    def step(self, encoder_count: int, reference_m: float,
             next_reference_m: float | None = None) -> tuple[int, int]: ...

    def reset(self) -> None: ...


@runtime_checkable
class PlanningController(Controller, Protocol):
    """A controller with preview: it is given the whole reference (m, one value per sample) before each run."""

    def plan(self, reference_m: np.ndarray) -> None: ...


class LearningStop(Enum):
    """Why a learning controller stopped learning before its last trial; it decides which trial a run keeps."""

    NOISE_FLOOR = "noise floor"  # the error is down to the encoder's rounding: the last trial is kept
    DIVERGED = "diverged"  # the error grew trial after trial: the best trial is restored and kept


@runtime_checkable
class LearningController(PlanningController, Protocol):
    """A controller that improves from trial to trial on a repeated reference.

    ``best_trial`` is the index of the trial with the lowest error so far (None before the first ``learn``);
    ``stop_reason`` and ``stop_message`` say why learning stopped (None while it goes on).
    """

    best_trial: int | None
    stop_reason: LearningStop | None
    stop_message: str | None

    def learn(self) -> bool: ...
