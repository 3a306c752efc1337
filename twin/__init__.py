"""Digital twin of a Lorentz-force nanopositioning stage with an electronic coil (MuJoCo physics).

Main entry points: ``Twin`` (parameters, model, runs), the trajectories ``Sine``, ``Step``, ``Staircase``,
``RandomPath``, ``FileReference``, and ``TwinParams`` (the one parameter set with provenance).
"""
from twin.version import __version__
from twin.sim.api import RunResult, Twin
from twin.sim.loop import RunDiverged, Trace
from twin.params import TwinParams
from twin.sim.trajectories import FileReference, RandomPath, Sine, Staircase, Step

__all__ = ["__version__", "FileReference", "RandomPath", "RunDiverged", "RunResult", "Sine", "Staircase", "Step", "Trace",
           "Twin", "TwinParams"]
