"""What a current-drive dead band does to the e-coil (Sec. 5.1: the method suits "linear current drives without a
dead band"): a dead band of half-width 0-20 mA (``drive.deadband_A``, assumed), with and without the e-coil, on
Table 1's 0.5 mm 1 Hz sine (RMSE, MAXE in m; it crosses zero current twice a period) and the staircases at
rest (resolution m, 10 nm RMSE m), where the holding current sits inside the dead band.
"""
from __future__ import annotations

import numpy as np

from twin.experiments.catalog import PREDICTED, Context, Experiment, register
from twin.experiments.claims import Cell, measure, phases, resolution_text
from twin.experiments.panels import CONFIG_COLOR, finish
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import config, nm, table
from twin.experiments.table1 import PAPER_KP
from twin.viz.plots import new_figure

DEADBANDS_A, QUICK_DEADBANDS_A = (0.0, 0.5e-3, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3), (0.0, 2e-3, 20e-3)
HEIGHTS_M, QUICK_HEIGHTS_M = (10e-9, 50e-9, 200e-9), (10e-9, 200e-9)
SINE = (0.5e-3, 1.0)


def run(context: Context) -> ExperimentResult:
    bands = QUICK_DEADBANDS_A if context.quick else DEADBANDS_A
    heights = QUICK_HEIGHTS_M if context.quick else HEIGHTS_M
    cells = [Cell(f"dead band {db * 1e3:g} mA {'coil+ecoil' if ec else 'coil'}", {"drive.deadband_A": db}, ec,
                  {"deadband_A": db, "ecoil": ec}) for db in bands for ec in (False, True)]
    measured = measure(cells, context, heights=heights, sines=(SINE,))
    rows = []
    for c in cells:
        m = measured[c.name]
        s = m["sines"][SINE]
        rows.append({**c.keys, "rmse_m": s["rmse_m"], "rmse_range_m": s["rmse_range_m"], "maxe_m": s["maxe_m"],
                     "maxe_range_m": s["maxe_range_m"], "resolution_m": m["resolution_m"],
                     "staircase_rmse_m": m["rmse_m"], "staircase_rmse_range_m": m["rmse_range_m"]})
    return ExperimentResult("drive-deadband", {"rows": rows, "heights_m": list(heights), "code_phases": phases(context),
                                               "stops_helping_A": stops_helping(rows),
                                               "resolution_lost_A": resolution_lost(rows)})


def stops_helping(rows: list[dict]) -> float | None:
    """The smallest dead band (A) at which the e-coil's sine RMSE no longer lies below the coil-only's whole range
    over the code phases (None: it helps at every dead band tried)."""
    by = {(r["deadband_A"], r["ecoil"]): r for r in rows}
    for db in sorted({r["deadband_A"] for r in rows}):
        if by[(db, True)]["rmse_range_m"][1] >= by[(db, False)]["rmse_range_m"][0]:
            return db
    return None


def resolution_lost(rows: list[dict]) -> float | None:
    """The smallest dead band (A) at which the e-coil resolves no finer a staircase than the coil alone (None:
    it resolves finer at every dead band tried)."""
    by = {(r["deadband_A"], r["ecoil"]): r for r in rows}
    worst = float("inf")  # an unresolved staircase counts as coarser than every height
    for db in sorted({r["deadband_A"] for r in rows}):
        with_ecoil, coil = (by[(db, ec)]["resolution_m"] or worst for ec in (True, False))
        if with_ecoil >= coil:
            return db
    return None


def render(d: dict) -> list[str]:
    hs = tuple(d["heights_m"])
    by = {(r["deadband_A"], r["ecoil"]): r for r in d["rows"]}
    stop = d["stops_helping_A"]
    zero = (by[(0.0, False)]["rmse_m"] / by[(0.0, True)]["rmse_m"]) if (0.0, True) in by else None
    answer = (f"the e-coil lowers the 0.5 mm 1 Hz RMSE {zero:.2g}-fold without a dead band; it stops helping at a "
              f"dead band of {stop * 1e3:g} mA" if stop is not None else
              f"the e-coil helps at every dead band tried (up to {max(r['deadband_A'] for r in d['rows']) * 1e3:g} mA)")
    lost = d["resolution_lost_A"]
    resolution = ("its finer resolution is lost from a dead band of "
                  f"{lost * 1e3:g} mA on (no finer than the coil alone's)" if lost is not None else
                  "it resolves finer staircases at every dead band tried")
    return [f"Answer: {answer} (its RMSE range over {d['code_phases']} code phases reaches the coil-only's); "
            f"{resolution}. Predicted: the paper has no dead band to try.", ""] + table(
        ["dead band (mA)", "configuration", "0.5 mm 1 Hz RMSE (nm)", "range", "MAXE (nm)", "resolution (nm)",
         "10 nm staircase RMSE (nm)"],
        [[f"{r['deadband_A'] * 1e3:g}", config(r), nm(r["rmse_m"]), "-".join(nm(v) for v in r["rmse_range_m"]),
          nm(r["maxe_m"]), resolution_text(r["resolution_m"], hs), nm(r["staircase_rmse_m"])] for r in d["rows"]]) + [
        "Dead band: the drive gives no current for a command within +-half-width, and the command less the "
        "half-width beyond (docs/design.md, D16).", "", "![dead band](fig_drive_deadband.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """RMSE of the 0.5 mm 1 Hz sine and of the 10 nm staircase against the dead band, coil vs coil + e-coil."""
    d = result.data
    fig = new_figure((10, 4.2))
    axes = fig.subplots(1, 2)
    for ax, value, band, what in ((axes[0], "rmse_m", "rmse_range_m", "0.5 mm 1 Hz sine RMSE (nm)"),
                                  (axes[1], "staircase_rmse_m", "staircase_rmse_range_m", "10 nm staircase RMSE (nm)")):
        for ec in (False, True):
            rows = [r for r in d["rows"] if r["ecoil"] == ec]
            x = np.array([r["deadband_A"] for r in rows]) * 1e3
            ax.plot(x, [r[value] * 1e9 for r in rows], "o-", color=CONFIG_COLOR[ec], label=config(rows[0]))
            ax.fill_between(x, [r[band][0] * 1e9 for r in rows], [r[band][1] * 1e9 for r in rows],
                            color=CONFIG_COLOR[ec], alpha=0.2, lw=0)
        if d["resolution_lost_A"] is not None:
            ax.axvline(d["resolution_lost_A"] * 1e3, color="r", ls=":", lw=1,
                       label=f"e-coil's resolution lost: {d['resolution_lost_A'] * 1e3:g} mA")
        if d["stops_helping_A"] is not None:
            ax.axvline(d["stops_helping_A"] * 1e3, color="k", ls="--", lw=1,
                       label=f"e-coil stops helping: {d['stops_helping_A'] * 1e3:g} mA")
        ax.set_xscale("symlog", linthresh=0.5)
        ax.set_yscale("log")
        ax.set_xlabel("drive dead band, half-width (mA)")
        ax.set_ylabel(what)
        ax.legend(fontsize=7)
    finish(fig, "A current-drive dead band against the e-coil's benefit (Sec. 5.1)",
           f"bands: min-max over {d['code_phases']} code phases" + (f"; {status}" if status else ""))
    return {"fig_drive_deadband": fig}


EXPERIMENT = register(Experiment(
    "drive-deadband", "A current-drive dead band of 0-20 mA with and without the e-coil (Sec. 5.1)", run, order=102,
    title="Design claim: a drive without a dead band (Sec. 5.1)", render=render, draw=draw,
    fixed={"control.kp": PAPER_KP, "drive.deadband_A": "it sweeps the dead band"}, sweeping=True,
    role=lambda row: PREDICTED, design_claim=True))
