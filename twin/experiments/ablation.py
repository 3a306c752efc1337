"""The force-to-current block on and off (Sec. 3.2, Fig. 6b): the 2.5 mm 1 Hz sine with the electronic coil,
RMSE/MAXE (m) after 1 s, against the paper's Fig. 6b/c values. Fit set.
"""
from __future__ import annotations

from twin.experiments.catalog import FITTED, Context, Experiment, register
from twin.experiments.panels import tracking
from twin.experiments.phases import run_all
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import ratio, table, um
from twin.sim.scenario import Scenario
from twin.sim.trajectories import Sine
from twin.viz.plots import settings_caption

PAPER_RMSE_M = {True: 0.104e-6, False: 3.775e-6}  # Fig. 6b/c, by force-to-current on
PAPER_MAXE_M = {True: 0.2937e-6, False: 10.37e-6}


def label(force_to_current: bool) -> str:
    return f"force-to-current {'on' if force_to_current else 'off'}"


def run(context: Context) -> ExperimentResult:
    duration = 2.0 if context.quick else 5.0
    configs = [Scenario(Sine(amplitude=2.5e-3, frequency=1.0), duration, ecoil=True, seed=context.seed,
                        kp=context.kp, force_to_current=f2c, transient_s=1.0, overrides=context.overrides_key(),
                        label=label(f2c)) for f2c in (True, False)]
    rows: list[dict] = []
    result = ExperimentResult("ablation", {"rows": rows})
    for cfg, out in zip(configs, run_all(configs, context)):
        f2c = cfg.force_to_current
        rows.append({"force_to_current": f2c, "rmse_m": out.result.rmse, "maxe_m": out.result.maxe,
                     "paper_rmse_m": PAPER_RMSE_M[f2c], "paper_maxe_m": PAPER_MAXE_M[f2c]})
        result.keep(cfg.label, out.result)
    return result


def render(d: dict) -> list[str]:
    return table(["force-to-current", "RMSE twin (um)", "paper", "ratio", "MAXE twin (um)", "paper", "ratio", "set"],
                 [["on" if r["force_to_current"] else "off", um(r["rmse_m"]), um(r["paper_rmse_m"]),
                   ratio(r["rmse_m"], r["paper_rmse_m"]), um(r["maxe_m"]), um(r["paper_maxe_m"]),
                   ratio(r["maxe_m"], r["paper_maxe_m"]), FITTED] for r in d["rows"]]) + [
        "![ablation](fig6b_ablation.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """Fig. 6b/c: the sine's error with the block on and off, each against the paper's MAXE."""
    paper = {label(r["force_to_current"]): r["paper_maxe_m"] for r in result.data["rows"]}
    stem, fig = tracking(result, settings_caption(list(result.settings.values()), status),
                         "Fig. 6b/c: force-to-current block, 2.5 mm 1 Hz sine with the e-coil", "fig6b_ablation",
                         paper_maxe=paper)
    return {stem: fig}


EXPERIMENT = register(Experiment(
    "ablation", "The force-to-current block on and off, 2.5 mm 1 Hz sine with the e-coil (Sec. 3.2, Fig. 6b)",
    run, order=70, title="Force-to-current ablation (Sec. 3.2, Fig. 6b): 2.5 mm, 1 Hz, e-coil on", render=render,
    draw=draw, fixed={"control.force_to_current": "it runs the force-to-current block on and off (Sec. 3.2)"},
    sweeping=True, role=lambda row: FITTED))
