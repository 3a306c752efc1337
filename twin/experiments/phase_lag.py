"""Automatic phase-lag compensation (Sec. 5.3's future work): Table 1's sines and the random path, e-coil on,
under the paper's PID, a ZPETC-shaped reference and ILC; RMSE/MAXE (m) after 1 s, and the ILC's RMSE per
trial. The sines run at the paper's Kp per frequency; the random path at the context's Kp (default: the
parameter set's).
"""
from __future__ import annotations

from twin.experiments.catalog import PREDICTED, Context, Experiment, register
from twin.experiments.phases import run_all
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import nm, table
from twin.experiments.table1 import ROWS, paper_kp
from twin.sim.scenario import Scenario
from twin.sim.trajectories import RandomPath, Sine
from twin.viz.plots import new_figure

CONTROLLERS = ("pid", "zpetc", "ilc")


def reference_label(traj) -> str:
    if isinstance(traj, Sine):
        return f"{traj.amplitude * 1e3:g} mm {traj.frequency:g} Hz"
    return "random path"


def run(context: Context) -> ExperimentResult:
    duration, trials = (2.0, 6) if context.quick else (5.0, 10)
    ov = context.overrides_key()
    refs = [(Sine(amplitude=a, frequency=f), paper_kp(f)) for a, f in ROWS]
    refs.append((RandomPath(amplitude=2e-3, bandwidth=2.0, seed=0), context.kp))
    configs = [Scenario(traj, duration, ecoil=True, seed=context.seed, kp=kp, transient_s=1.0, overrides=ov,
                        controller=c, iterations=trials if c == "ilc" else None,
                        label=f"{reference_label(traj)} {c}")
               for traj, kp in refs for c in CONTROLLERS]
    rows, traces = [], {}
    for cfg, out in zip(configs, run_all(configs, context)):
        r = out.result
        rows.append({"reference": reference_label(cfg.trajectory), "controller": cfg.controller,
                     "kp": r.controller.pid.kp, "rmse_m": r.rmse, "maxe_m": r.maxe,
                     "iterations": r.iterations, "learning_note": r.learning_note})
        traces[cfg.label] = r.trace
    return ExperimentResult("phase-lag", {"rows": rows, "duration_s": duration, "window_start_s": 1.0,
                                          "trials": trials}, traces)


def render(d: dict) -> list[str]:
    by_ref: dict[str, dict[str, dict]] = {}
    for r in d["rows"]:
        by_ref.setdefault(r["reference"], {})[r["controller"]] = r
    rows = []
    for ref, rs in by_ref.items():
        pid, zp, ilc = rs["pid"], rs["zpetc"], rs["ilc"]
        rows.append([ref, f"{pid['kp']:g}", nm(pid["rmse_m"]), nm(pid["maxe_m"]), nm(zp["rmse_m"]), nm(zp["maxe_m"]),
                     nm(ilc["rmse_m"]), nm(ilc["maxe_m"]), f"{pid['rmse_m'] / ilc['rmse_m']:.1f}"])
    return table(["reference", "Kp", "PID RMSE (nm)", "MAXE", "ZPETC RMSE (nm)", "MAXE", "ILC RMSE (nm)", "MAXE",
                  "PID / ILC"], rows) + [
        f"E-coil on; RMSE/MAXE over [{d['window_start_s']:g}, {d['duration_s']:g}] s; ILC after up to {d['trials']} "
        "trials (its last one).", "", "![ILC convergence](fig_phase_lag_ilc.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """The ILC's RMSE per trial for each reference (log axis)."""
    fig = new_figure((7, 4.5))
    ax = fig.subplots()
    for i, row in enumerate(r for r in result.data["rows"] if r["controller"] == "ilc" and r["iterations"]):
        rmse = [t["rmse_m"] * 1e9 for t in row["iterations"]]
        ax.semilogy(range(1, len(rmse) + 1), rmse, "o-", ms=3, color=f"C{i}", label=row["reference"])
    ax.set_xlabel("ILC trial")
    ax.set_ylabel("RMSE (nm)")
    ax.set_title("ILC convergence, e-coil on (trial 1 is the PID with DAC1 rounding on DAC2)", fontsize=9)
    ax.legend(fontsize=7)
    return {"fig_phase_lag_ilc": fig}


EXPERIMENT = register(Experiment(
    "phase-lag", "Table 1's sines and the random path, e-coil on: PID (paper gains), ZPETC and ILC (Sec. 5.3's "
    "future work)", run, order=90,
    title="Beyond the paper: automatic phase-lag compensation (Sec. 5.3's future work)", render=render, draw=draw,
    sweeping=True, role=lambda row: PREDICTED))
