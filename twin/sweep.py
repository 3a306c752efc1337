"""``twin.sweep``: the public name of ``twin.sim.sweep`` (parallel studies), kept for scripts that import it."""
from twin.sim.sweep import RunConfig, Scenario, SweepOutcome, default_workers, run_config, sweep

__all__ = ["RunConfig", "Scenario", "SweepOutcome", "default_workers", "run_config", "sweep"]
