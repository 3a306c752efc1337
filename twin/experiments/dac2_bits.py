"""How few bits DAC2 needs (Sec. 5.1: "a lower-resolution DAC can be used for the electronic coil"): DAC2 at 8-16
bits x the amplification A from 47 up to the largest A whose e-coil force range still covers what the e-coil
supplies on Table 1's 5 mm 1 Hz sine; per cell the resolution (m, the staircase criterion) and the 10 nm
staircase RMSE (m), over the DAC1 code phases. DAC2's step by Eq. 2 is x_min(bits) / A; a larger A shrinks the
e-coil's range, 10 V / A x T x Kf (N). R2 = A RF for every A (docs/design.md, D5).
"""
from __future__ import annotations

import numpy as np
from matplotlib.patches import Rectangle

from controllers.daq import DESIGN_BITS
from controllers.errors import ConfigError
from twin.experiments.catalog import PREDICTED, Context, Experiment, Option, register
from twin.experiments.claims import Cell, measure, phases, resolution_text
from twin.experiments.panels import finish
from twin.experiments.sections import nm, table
from twin.experiments.result import ExperimentResult
from twin.params import TwinParams
from twin.sim.api import Twin
from twin.sim.scenario import Scenario
from twin.sim.trajectories import Sine
from twin.studies.design import min_open_loop_step
from twin.viz.plots import new_figure, settings_caption

BITS, QUICK_BITS = (8, 10, 12, 14, 16), (8, 12, 16)
GAINS_A = (47.0, 100.0, 220.0, 470.0, 1000.0)  # E-series values from the paper's 47 up
HEIGHTS_M, QUICK_HEIGHTS_M = (10e-9, 20e-9, 50e-9), (10e-9, 50e-9)
RANGE_SINE = (5e-3, 1.0)  # Table 1's largest row: the e-coil's range must cover what it supplies there


def eq2_dac2_step_m(p: TwinParams, bits: int, gain_A: float) -> float:
    """Eq. 2's displacement (m) of one DAC2 LSB through the summer's 1/A."""
    return min_open_loop_step(p.control.model_stiffness_N_per_m, p.control.average_N_per_A,
                              p.drive.transconductance_A_per_V, bits, p.dac.half_range_V) / gain_A


def ecoil_range_N(p: TwinParams, gain_A: float) -> float:
    """The e-coil's force range (N): DAC2's full half-range through 1/A, the drive and the average Kf."""
    return p.dac.half_range_V / gain_A * p.drive.transconductance_A_per_V * p.control.average_N_per_A


def ecoil_peak_N(context: Context) -> float:
    """The largest e-coil force (N) after the start-up on Table 1's 5 mm 1 Hz sine at the paper's A = 47."""
    a, f = RANGE_SINE
    result = Twin().run(Scenario(Sine(amplitude=a, frequency=f), 2.0 if context.quick else 5.0, ecoil=True,
                                 seed=context.seed, kp=15.0, transient_s=1.0, overrides=context.overrides_key()))
    inside = result.trace.t_s >= 1.0
    return float(np.max(np.abs(result.trace.force_ecoil_N[inside])))


def check_bits(bits: tuple[int | str, ...], what: str = "dac2-bits: bits") -> tuple[int, ...]:
    """Resolutions (whole numbers, or their text from the command line) inside ``DESIGN_BITS``."""
    low, high = DESIGN_BITS
    parsed, bad = [], []
    for b in bits:
        text = str(b).strip()
        if isinstance(b, bool) or not text.isdigit() or not low <= int(text) <= high:
            bad.append(b)
        else:
            parsed.append(int(text))
    if bad or not parsed:
        raise ConfigError(f"{what} must be whole numbers in [{low}, {high}], got {bad or 'none'}")
    return tuple(parsed)


def run(context: Context, *, bits: tuple[int, ...] | None = None) -> ExperimentResult:
    bits = check_bits(tuple(bits) if bits else (QUICK_BITS if context.quick else BITS))
    p = TwinParams.default().with_overrides(dict(context.overrides))
    peak = ecoil_peak_N(context)
    gains = [a for a in GAINS_A if ecoil_range_N(p, a) >= peak] or [GAINS_A[0]]
    heights = QUICK_HEIGHTS_M if context.quick else HEIGHTS_M
    cells = [Cell(f"{b} bit A {a:g}", {"dac.dac2_bits": b, "control.gain_A": a}, True, {"bits": b, "gain_A": a})
             for b in bits for a in gains]
    measured = measure(cells, context, heights=heights)
    rows = [{**c.keys, "resolution_m": measured[c.name]["resolution_m"], "rmse_m": measured[c.name]["rmse_m"],
             "rmse_range_m": measured[c.name]["rmse_range_m"],
             "resolved_10nm_fraction": measured[c.name]["resolved_fraction"][10e-9],
             "eq2_dac2_step_m": eq2_dac2_step_m(p, c.keys["bits"], c.keys["gain_A"]),
             "ecoil_range_N": ecoil_range_N(p, c.keys["gain_A"])} for c in cells]
    keeping = [r for r in rows if r["resolution_m"] == 10e-9]
    fewest = min(keeping, key=lambda r: (r["bits"], r["gain_A"])) if keeping else None
    return ExperimentResult("dac2-bits", {
        "rows": rows, "heights_m": list(heights), "code_phases": phases(context), "ecoil_peak_N": peak,
        "largest_gain_A": max(gains), "fewest_bits": None if fewest is None else fewest["bits"],
        "fewest_bits_gain_A": None if fewest is None else fewest["gain_A"]})


def render(d: dict) -> list[str]:
    answer = ("no tried DAC2 kept the 10 nm resolution" if d["fewest_bits"] is None else
              f"the fewest DAC2 bits that keep the 10 nm resolution are **{d['fewest_bits']}**, at A = "
              f"{d['fewest_bits_gain_A']:g}")
    best = next((r for r in d["rows"] if r["bits"] == d["fewest_bits"] and r["gain_A"] == d["fewest_bits_gain_A"]), None)
    spread = "" if best is None else (f" (10 nm staircases resolved at {best['resolved_10nm_fraction']:.0%} of "
                                      f"{d['code_phases']} code phases, RMSE {nm(best['rmse_m'])} nm, range "
                                      f"{nm(best['rmse_range_m'][0])}-{nm(best['rmse_range_m'][1])} nm)")
    return [f"Answer: {answer}{spread}. A runs from the paper's 47 to {d['largest_gain_A']:g}, the largest A whose "
            f"e-coil range (10 V / A x T x Kf) still covers the {d['ecoil_peak_N'] * 1e3:.3g} mN the e-coil supplies "
            "on Table 1's 5 mm 1 Hz sine. Predicted (the paper tries only 16 bits).", ""] + table(
        ["DAC2 bits", "A", "Eq. 2 DAC2 step (nm)", "e-coil range (mN)", "resolution (nm)", "10 nm resolved",
         "10 nm RMSE (nm)", "range (nm)"],
        [[str(r["bits"]), f"{r['gain_A']:g}", nm(r["eq2_dac2_step_m"]), f"{r['ecoil_range_N'] * 1e3:.3g}",
          resolution_text(r["resolution_m"], tuple(d["heights_m"])), f"{r['resolved_10nm_fraction']:.0%}",
          nm(r["rmse_m"]), "-".join(nm(v) for v in r["rmse_range_m"])] for r in d["rows"]]) + [
        f"Heights tried: {', '.join(nm(h) for h in d['heights_m'])} nm, each over {d['code_phases']} staircases whose "
        "bases spread the holding force over one DAC1 code.", "", "![dac2 bits](fig_dac2_bits.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """The 10 nm staircase RMSE over DAC2 bits x A, each cell marked with its resolution; the answer boxed."""
    d = result.data
    bits = sorted({r["bits"] for r in d["rows"]})
    gains = sorted({r["gain_A"] for r in d["rows"]})
    grid = np.full((len(bits), len(gains)), np.nan)
    fig = new_figure((7.5, 4.8))
    ax = fig.subplots()
    for r in d["rows"]:
        i, j = bits.index(r["bits"]), gains.index(r["gain_A"])
        grid[i, j] = r["rmse_m"] * 1e9
        ax.text(j, i, f"{resolution_text(r['resolution_m'], tuple(d['heights_m']))} nm\n{r['rmse_m'] * 1e9:.3g}",
                ha="center", va="center", fontsize=7, color="w" if r["resolution_m"] != 10e-9 else "k")
    image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis_r")
    fig.colorbar(image, ax=ax, label="10 nm staircase RMSE (nm)")
    if d["fewest_bits"] is not None:
        ax.add_patch(Rectangle(
            (gains.index(d["fewest_bits_gain_A"]) - 0.5, bits.index(d["fewest_bits"]) - 0.5), 1, 1, fill=False,
            ec="r", lw=2, label=f"fewest bits for 10 nm: {d['fewest_bits']} at A = {d['fewest_bits_gain_A']:g}"))
        ax.legend(fontsize=7, loc="upper right")
    ax.set_xticks(range(len(gains)), [f"{a:g}" for a in gains])
    ax.set_yticks(range(len(bits)), [str(b) for b in bits])
    ax.set_xlabel("amplification A (R2 = A RF)")
    ax.set_ylabel("DAC2 bits")
    finish(fig, "How few DAC2 bits keep 10 nm (Sec. 5.1): cell = resolution / 10 nm RMSE (nm)",
           settings_caption([], status) if status else f"{d['code_phases']} code phases per cell")
    return {"fig_dac2_bits": fig}


EXPERIMENT = register(Experiment(
    "dac2-bits", "DAC2 at 8-16 bits x A: the fewest bits that keep the 10 nm resolution (Sec. 5.1, Eq. 2)", run,
    order=100, title="Design claim: a lower-resolution DAC2 (Sec. 5.1)", render=render, draw=draw,
    options=(Option("bits", "names", "dac2-bits: a DAC2 resolution to try, 8-24 (repeatable; default 8 10 12 14 16)"),),
    fixed={"control.gain_A": "it sweeps A", "dac.dac2_bits": "it sweeps DAC2's bits"}, sweeping=True,
    role=lambda row: PREDICTED, design_claim=True))
