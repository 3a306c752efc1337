"""Running the twin: the sampled 1 kHz loop (``loop``), the ``Twin`` API (``api``), reference trajectories
(``trajectories``) and parallel sweeps (``sweep``)."""
