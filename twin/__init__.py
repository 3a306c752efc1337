"""Digital twin of a Lorentz-force nanopositioning stage with an electronic coil (MuJoCo physics).

Main entry points: ``Twin`` (parameters, model, runs), the trajectories ``Sine``, ``Step``, ``Staircase``,
``RandomPath``, ``FileReference``, ``TwinParams`` (the one parameter set with provenance), ``Scenario`` (one run,
completely) and ``ConfigError``, the one error a user's mistake raises (its home is ``controllers.errors``, shared
with the controller code that could drive the real stage).
The names load on first use, so ``import twin`` (and ``twin --version``) stays cheap.
"""
from importlib import import_module

from twin.version import __version__

_HOMES = {"ConfigError": "controllers.errors", "Scenario": "twin.sim.scenario", "RunResult": "twin.sim.api", "Twin": "twin.sim.api", "RunDiverged": "twin.sim.loop",
          "Trace": "twin.sim.loop", "TwinParams": "twin.params", "FileReference": "twin.sim.trajectories",
          "RampIn": "twin.sim.trajectories", "RandomPath": "twin.sim.trajectories", "Sine": "twin.sim.trajectories",
          "Staircase": "twin.sim.trajectories", "Step": "twin.sim.trajectories"}

__all__ = ["__version__", *sorted(_HOMES)]


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'twin' has no attribute {name!r}")
