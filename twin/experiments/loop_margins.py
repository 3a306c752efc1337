"""Loop margins of the paper's PID configurations (beyond the paper): phase margin (deg), gain margin (dB),
peak |S| and bandwidth (Hz) measured on the twin with a multisine at the plant input, beside the analytic
discrete loop's, for Kp 15, 125 and 175 (Sec. 4.2), with and without the electronic coil.
"""
from __future__ import annotations

from twin.experiments.catalog import PREDICTED, Context, Experiment, register
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import config, opt, table
from twin.sim.api import Twin
from twin.studies.loop_analysis import analyze_loop

PAPER_GAINS = (15.0, 125.0, 175.0)  # Sec. 4.2
MARGINS_KP = "it measures the paper's Kp 15, 125 and 175 (Sec. 4.2)"
KEYS = ("kp", "ecoil", "phase_margin_deg", "gain_margin_db", "sensitivity_peak", "bandwidth_hz", "analytic")


def run(context: Context) -> ExperimentResult:
    twin = Twin(**dict(context.overrides))
    rows = []
    for gain in PAPER_GAINS:
        for ec in (True, False):
            d = analyze_loop(twin, kp=gain, ecoil=ec, quick=context.quick, seed=context.seed)
            rows.append({**{k: d[k] for k in KEYS}, "lines_hz": d["excitation"]["lines_hz"]})
    return ExperimentResult("loop-margins", {"rows": rows})


def render(d: dict) -> list[str]:
    return table(["Kp", "configuration", "phase margin (deg)", "gain margin (dB)", "peak abs(S)", "bandwidth (Hz)",
                  "model: PM / GM / peak abs(S)"],
                 [[f"{r['kp']:g}", config(r), opt(r["phase_margin_deg"], ".1f"), opt(r["gain_margin_db"], ".1f"),
                   f"{r['sensitivity_peak']:.2f}", opt(r["bandwidth_hz"], ".0f"),
                   f"{opt(r['analytic']['phase_margin_deg'], '.1f')} / {opt(r['analytic']['gain_margin_db'], '.1f')}"
                   f" / {r['analytic']['sensitivity_peak']:.2f}"] for r in d["rows"]]) + [
        f"Measured with a multisine at the plant input on every 1 Hz line of {_band(d)} Hz, the whole band below "
        "Nyquist (`twin analyze loop`); the model is the controller's analytic discrete loop. Bandwidth: first "
        "frequency where abs(S) reaches -3 dB. The two differ most at the flexures' second mode (about 117 Hz), "
        "which the controller's one-mode model lacks (docs/design.md, D12).", ""]


def _band(d: dict) -> str:
    low, high = d["rows"][0]["lines_hz"]
    return f"{low:g}-{high:g}"


EXPERIMENT = register(Experiment(
    "loop-margins", "Margins measured on the twin (and of the analytic loop) for the PID gains of Sec. 4.2", run,
    order=80, title="Beyond the paper: loop margins of the paper's PID configurations", render=render,
    fixed={"control.kp": MARGINS_KP + "; for another Kp run 'twin analyze loop --kp ...'"},
    role=lambda row: PREDICTED))
