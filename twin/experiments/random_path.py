"""A seeded band-limited random path (Sec. 4.5, Fig. 14): 2 mm peak, 2 Hz band; RMSE/MAXE (m) after its 0.5 s
fade-in + 0.5 s, coil vs coil + e-coil. The paper's errors are withheld: a prediction.
"""
from __future__ import annotations

from twin.experiments.catalog import PREDICTED, Context, Experiment, Option, register
from twin.experiments.panels import tracking
from twin.experiments.phases import config_name, run_all
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import config, table, um
from twin.sim.scenario import Scenario
from twin.sim.trajectories import RandomPath
from twin.viz.plots import settings_caption


def run(context: Context, *, path_seed: int = 0) -> ExperimentResult:
    path = RandomPath(amplitude=2e-3, bandwidth=2.0, seed=path_seed)
    duration = 3.0 if context.quick else 10.0
    configs = [Scenario(path, duration, ecoil=ec, seed=context.seed, kp=context.kp, transient_s=1.0,
                        overrides=context.overrides_key(), label=f"random {config_name(ec)}") for ec in (False, True)]
    rows: list[dict] = []
    result = ExperimentResult("random-path", {"rows": rows, "path": path.describe(), "duration_s": duration})
    for cfg, out in zip(configs, run_all(configs, context)):
        rows.append({"ecoil": cfg.ecoil, "rmse_m": out.result.rmse, "maxe_m": out.result.maxe})
        result.keep(cfg.label, out.result)
    return result


def render(d: dict) -> list[str]:
    return table(["configuration", "twin RMSE (um)", "twin MAXE (um)", "paper"],
                 [[config(r), um(r["rmse_m"]), um(r["maxe_m"]), "withheld"] for r in d["rows"]]) + [
        f"Path: {d['path']}.", "", "![random path](fig14_random_path.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """Fig. 14: position and error of the path, coil vs coil + e-coil."""
    path = result.data["path"]
    stem, fig = tracking(result, settings_caption(list(result.settings.values()), status),
                         f"Fig. 14: random path ({path['amplitude'] * 1e3:g} mm peak, {path['bandwidth']:g} Hz band; "
                         "the paper's errors are withheld)", "fig14_random_path")
    return {stem: fig}


EXPERIMENT = register(Experiment(
    "random-path", "A seeded band-limited random path (2 mm peak, 2 Hz): RMSE/MAXE, coil vs coil + e-coil "
    "(Sec. 4.5, Fig. 14)", run, order=60, title="Random path (Sec. 4.5, Fig. 14)", render=render, draw=draw,
    options=(Option("path_seed", "count", "random-path: seed of the path (default 0)", low=0),),
    sweeping=True, role=lambda row: PREDICTED))
