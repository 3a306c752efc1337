"""A physical micro coil against the electronic coil (Sec. 2.3's homogeneous alternative, Kf_micro = 0.29 N/A by
Eq. 2, its own linear drive and 16-bit DAC2; ``params.micro_coil``): the e-coil's PI drives it in place of the
summer. Wound at the magnets' centre (assumed) and, to test "its efficacy depends on it being in the effective
air gap over the whole stroke", 10 mm off it; on Table 1's 1 Hz rows (RMSE, MAXE in m), the 5 mm step's error
band (m) and the resolution (m).
"""
from __future__ import annotations

import numpy as np

from twin.experiments.catalog import PREDICTED, Context, Experiment, register
from twin.experiments.claims import Cell, measure, phases, resolution_text
from twin.experiments.panels import finish
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import nm, table
from twin.experiments.table1 import FIT_ROWS, PAPER_KP
from twin.params import MicroCoil, TwinParams
from twin.plant.micro_coil import micro_force_constant
from twin.viz.plots import new_figure

OFF_CENTRE_M = 10e-3
HEIGHTS_M, QUICK_HEIGHTS_M = (10e-9, 20e-9, 50e-9), (10e-9, 50e-9)
QUICK_SINES = ((0.5e-3, 1.0), (5e-3, 1.0))
CONFIGS = {"electronic coil": {}, "micro coil": {"micro_coil.enabled": True},
           "micro coil 10 mm off centre": {"micro_coil.enabled": True, "micro_coil.centre_offset_m": OFF_CENTRE_M}}


def run(context: Context) -> ExperimentResult:
    sines = QUICK_SINES if context.quick else tuple(FIT_ROWS)
    heights = QUICK_HEIGHTS_M if context.quick else HEIGHTS_M
    cells = [Cell(name, overrides, True, {"configuration": name}) for name, overrides in CONFIGS.items()]
    measured = measure(cells, context, heights=heights, sines=sines, step=True)
    p = TwinParams.default().with_overrides(dict(context.overrides))
    stroke = np.linspace(-p.mechanics.stroke_m, p.mechanics.stroke_m, 101)
    rows, profiles = [], {}
    for c in cells:
        m = measured[c.name]
        coil = p.with_overrides(c.overrides).micro_coil
        kf = micro_force_constant(coil, stroke) if coil.enabled else None
        if kf is not None:
            profiles[c.name] = kf.tolist()
        rows.append({**c.keys, "resolution_m": m["resolution_m"], "rmse_10nm_m": m["rmse_m"],
                     "error_band_m": m["error_band_m"], "error_band_range_m": m["error_band_range_m"],
                     "kf_micro_min_N_per_A": None if kf is None else float(kf.min()),
                     "sines": [{"amplitude_m": a, "frequency_hz": f, **m["sines"][(a, f)]} for a, f in sines]})
    return ExperimentResult("micro-coil", {"rows": rows, "heights_m": list(heights), "code_phases": phases(context),
                                           "stroke_m": stroke.tolist(), "kf_micro_N_per_A": profiles})


def render(d: dict) -> list[str]:
    hs = tuple(d["heights_m"])
    by = {r["configuration"]: r for r in d["rows"]}
    e, mc = by["electronic coil"], by["micro coil"]
    ratios = [m["rmse_m"] / s["rmse_m"] for m, s in zip(mc["sines"], e["sines"])]
    off = by["micro coil 10 mm off centre"]
    answer = (f"wound at the gap's centre the micro coil matches the electronic coil within the code phases' spread "
              f"where their ranges overlap: Table 1 1 Hz RMSE micro/e-coil {min(ratios):.2f}-{max(ratios):.2f}, "
              f"resolution {resolution_text(mc['resolution_m'], hs)} vs {resolution_text(e['resolution_m'], hs)} nm, "
              f"step band +-{nm(mc['error_band_m'])} vs +-{nm(e['error_band_m'])} nm; 10 mm off centre its Kf falls to "
              f"{off['kf_micro_min_N_per_A']:.3g} N/A at the stroke's end and its resolution is "
              f"{resolution_text(off['resolution_m'], hs)} nm")
    sine_cells = lambda r: [f"{nm(s['rmse_m'])} / {nm(s['maxe_m'])}" for s in r["sines"]]  # noqa: E731
    return [f"Answer: {answer}. Predicted (the paper builds no micro coil).", ""] + table(
        ["configuration", "Kf_micro min over the stroke (N/A)", "resolution (nm)", "10 nm RMSE (nm)",
         "step band (nm)"] + [f"{s['amplitude_m'] * 1e3:g} mm {s['frequency_hz']:g} Hz RMSE / MAXE (nm)"
                              for s in e["sines"]],
        [[r["configuration"], "—" if r["kf_micro_min_N_per_A"] is None else f"{r['kf_micro_min_N_per_A']:.3g}",
          resolution_text(r["resolution_m"], hs), nm(r["rmse_10nm_m"]), f"+-{nm(r['error_band_m'])}", *sine_cells(r)]
         for r in d["rows"]]) + [
        f"Each number over {d['code_phases']} code phases (RMSE pooled, MAXE and band the median). The micro coil's "
        "Kf over the stroke: the gap field (flat over the magnets' 28 mm, fringing over 3.6 mm) averaged over its "
        "4.2 mm width (docs/design.md, D17).", "", "![micro coil](fig_micro_coil.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """Left: Kf_micro over the stroke for both placements. Right: Table 1's 1 Hz RMSE per configuration."""
    d = result.data
    fig = new_figure((11, 4.2))
    left, right = fig.subplots(1, 2)
    x = np.array(d["stroke_m"]) * 1e3
    for i, (name, kf) in enumerate(d["kf_micro_N_per_A"].items()):
        left.plot(x, kf, color=f"C{i + 2}", label=name)
    eq2 = MicroCoil.force_constant_N_per_A
    left.axhline(eq2, color="k", ls="--", lw=0.8, label=f"Eq. 2: {eq2:g} N/A")
    left.set_xlabel("head position (mm)")
    left.set_ylabel("Kf_micro (N/A)")
    left.set_ylim(0, 0.35)
    left.legend(fontsize=7)
    width = 0.8 / len(d["rows"])
    for i, r in enumerate(d["rows"]):
        amps = np.arange(len(r["sines"]))
        right.bar(amps + i * width, [s["rmse_m"] * 1e9 for s in r["sines"]], width, color=f"C{i + 1}",
                  yerr=np.array([[s["rmse_m"] - s["rmse_range_m"][0], s["rmse_range_m"][1] - s["rmse_m"]]
                                 for s in r["sines"]]).T * 1e9, capsize=2,
                  label=f"{r['configuration']}: resolution {resolution_text(r['resolution_m'], tuple(d['heights_m']))} nm")
    right.set_xticks(np.arange(len(d["rows"][0]["sines"])) + width,
                     [f"{s['amplitude_m'] * 1e3:g} mm" for s in d["rows"][0]["sines"]])
    right.set_ylabel("Table 1 1 Hz RMSE (nm)")
    right.legend(fontsize=7)
    finish(fig, "A physical micro coil vs the electronic coil (Sec. 2.3)",
           f"bars: min-max over {d['code_phases']} code phases" + (f"; {status}" if status else ""))
    return {"fig_micro_coil": fig}


EXPERIMENT = register(Experiment(
    "micro-coil", "A physical micro coil (0.29 N/A, its own drive and DAC) vs the electronic coil (Sec. 2.3)", run,
    order=103, title="Design claim: a physical micro coil (Sec. 2.3)", render=render, draw=draw,
    fixed={"control.kp": PAPER_KP, "micro_coil.enabled": "it compares the micro coil with the e-coil",
           "micro_coil.centre_offset_m": "it places the micro coil itself"}, sweeping=True,
    role=lambda row: PREDICTED, design_claim=True))
