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
- ``plan(reference_m: numpy.ndarray)``: called with the whole reference before a run, for controllers with
  preview (references are planned in advance, e.g. ``ZpetcController``);
- ``learn() -> bool`` (a ``LearningController``): called after each trial of a repeated reference, returns
  False once learning has stopped (``IterativeLearningController``).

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

from typing import Protocol, runtime_checkable


@runtime_checkable
class Controller(Protocol):
    """Encoder count and reference in, two DAC codes out, explicit reset (see the module docstring)."""

    def step(self, encoder_count: int, reference_m: float,
             next_reference_m: float | None = None) -> tuple[int, int]: ...

    def reset(self) -> None: ...


@runtime_checkable
class LearningController(Controller, Protocol):
    """A controller that improves from trial to trial on a repeated reference."""

    def learn(self) -> bool: ...
