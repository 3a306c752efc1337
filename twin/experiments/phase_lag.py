"""Automatic phase-lag compensation (Sec. 5.3's future work): Table 1's sines and the random path, e-coil on,
under the paper's PID, a ZPETC-shaped reference and ILC in the paper's architecture, and, reported apart, ILC
with DAC1's rounding re-sent on DAC2 (beyond the paper, ``control.dac1_rounding_to_dac2``); RMSE/MAXE (m) after
1 s, and the ILC's RMSE per trial, each trial on a fresh noise realisation. The sines run at the paper's Kp per
frequency; the random path at the context's Kp (default: the parameter set's).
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

# (controller, DAC1's rounding on DAC2): the paper's architecture, then the extra reported apart
VARIANTS = (("pid", False), ("zpetc", False), ("ilc", False), ("ilc", True))


def reference_label(traj) -> str:
    if isinstance(traj, Sine):
        return f"{traj.amplitude * 1e3:g} mm {traj.frequency:g} Hz"
    return "random path"


def run(context: Context) -> ExperimentResult:
    duration, trials = (2.0, 6) if context.quick else (5.0, 10)
    ov = context.overrides_key()
    refs = [(Sine(amplitude=a, frequency=f), paper_kp(f)) for a, f in ROWS]
    refs.append((RandomPath(amplitude=2e-3, bandwidth=2.0, seed=0), context.kp))
    configs = [Scenario(traj, duration, ecoil=True, seed=context.seed, kp=kp, transient_s=1.0,
                        overrides={**dict(ov), "control.dac1_rounding_to_dac2": rounding} if rounding else ov,
                        controller=c, iterations=trials if c == "ilc" else None,
                        label=f"{reference_label(traj)} {c}{' dac2' if rounding else ''}")
               for traj, kp in refs for c, rounding in VARIANTS]
    rows, traces = [], {}
    for cfg, out in zip(configs, run_all(configs, context)):
        r = out.result
        rows.append({"reference": reference_label(cfg.trajectory), "controller": cfg.controller,
                     "dac1_rounding_to_dac2": r.controller.dac1_rounding_to_dac2,
                     "kp": r.controller.pid.kp, "rmse_m": r.rmse, "maxe_m": r.maxe,
                     "iterations": r.iterations, "learning_note": r.learning_note})
        traces[cfg.label] = r.trace
    return ExperimentResult("phase-lag", {"rows": rows, "duration_s": duration, "window_start_s": 1.0,
                                          "trials": trials}, traces)


def render(d: dict) -> list[str]:
    by_ref: dict[str, dict[str, dict]] = {}
    for r in d["rows"]:
        by_ref.setdefault(r["reference"], {})[r["controller"] + ("+dac2" if r["dac1_rounding_to_dac2"] else "")] = r
    rows = []
    for ref, rs in by_ref.items():
        pid, zp, ilc, extra = rs["pid"], rs["zpetc"], rs["ilc"], rs["ilc+dac2"]
        rows.append([ref, f"{pid['kp']:g}", nm(pid["rmse_m"]), nm(pid["maxe_m"]), nm(zp["rmse_m"]), nm(zp["maxe_m"]),
                     nm(ilc["rmse_m"]), nm(ilc["maxe_m"]), f"{pid['rmse_m'] / ilc['rmse_m']:.1f}",
                     nm(extra["rmse_m"]), nm(extra["maxe_m"])])
    return table(["reference", "Kp", "PID RMSE (nm)", "MAXE", "ZPETC RMSE (nm)", "MAXE", "ILC RMSE (nm)", "MAXE",
                  "PID / ILC", "ILC + DAC1 rounding on DAC2 RMSE (nm)", "MAXE"], rows) + [
        f"E-coil on; RMSE/MAXE over [{d['window_start_s']:g}, {d['duration_s']:g}] s; ILC after up to {d['trials']} "
        "trials (its last one), each trial on a fresh noise realisation (seeds in `iterations`). PID, ZPETC and ILC "
        "run the paper's architecture; the last two columns add, beyond it, DAC1's rounding re-sent on DAC2.", "",
        "![ILC convergence](fig_phase_lag_ilc.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """The ILC's RMSE per trial for each reference (log axis)."""
    fig = new_figure((7, 4.5))
    ax = fig.subplots()
    ilc = [r for r in result.data["rows"] if r["controller"] == "ilc" and r["iterations"]
           and not r["dac1_rounding_to_dac2"]]
    for i, row in enumerate(ilc):
        rmse = [t["rmse_m"] * 1e9 for t in row["iterations"]]
        ax.semilogy(range(1, len(rmse) + 1), rmse, "o-", ms=3, color=f"C{i}", label=row["reference"])
    ax.set_xlabel("ILC trial")
    ax.set_ylabel("RMSE (nm)")
    ax.set_title("ILC convergence, e-coil on, the paper's architecture (trial 1 is the paper's PID)", fontsize=9)
    ax.legend(fontsize=7)
    return {"fig_phase_lag_ilc": fig}


EXPERIMENT = register(Experiment(
    "phase-lag", "Table 1's sines and the random path, e-coil on: PID (paper gains), ZPETC and ILC (Sec. 5.3's "
    "future work)", run, order=90,
    title="Beyond the paper: automatic phase-lag compensation (Sec. 5.3's future work)", render=render, draw=draw,
    sweeping=True, role=lambda row: PREDICTED))
