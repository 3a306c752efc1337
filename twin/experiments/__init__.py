"""The paper's experiments and the studies beyond it, one module each, registered in one catalog
(``twin.experiments.catalog``). Adding an experiment is one new module here that calls ``register`` with its
``Experiment``, plus its test: the CLI, ``twin reproduce``, the report, the figures and the calibration read
the catalog. The experiments receive plain values (a ``Context`` and their typed options), never
command-line arguments."""
from twin.experiments.catalog import Context, Experiment, Option

__all__ = ["Context", "Experiment", "Option"]
