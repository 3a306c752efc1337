"""The amplification factor A from 1 to 100 (Sec. 4.4, Fig. 13): RMSE (m) of the 10 nm staircase for each A,
with R2 = A RF (docs/design.md, D5); each A's RMSE pooled and MAXE the median over staircases whose bases
spread the holding force over one DAC1 code, as for the resolution. The paper's values are withheld: a
prediction.
"""
from __future__ import annotations

import numpy as np

from twin.experiments.catalog import PREDICTED, Context, Experiment, register
from twin.experiments.panels import finish
from twin.experiments.phases import first, median_range, over_phases, phase_count, phase_label, pooled_range
from twin.experiments.resolution import pooled_parts, protocol, stairs, stairs_duration
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import nm, table
from twin.sim.scenario import Scenario
from twin.viz.plots import new_figure, settings_caption

GAINS_A = [1.0, 2.2, 4.7, 10.0, 27.0, 47.0, 68.0, 100.0]


def run(context: Context) -> ExperimentResult:
    ov, proto = context.overrides_key(), protocol(context)

    def staircase(a: float, j: int, offset: float) -> Scenario:
        st = stairs(10e-9, context.quick, proto.staircase_dwell_s, offset)
        return Scenario(st, stairs_duration(st), ecoil=True, seed=context.seed, kp=context.kp, gain_A=a,
                        transient_s=st.start, overrides=ov, label=phase_label(f"A = {a:g}", j))

    rows: list[dict] = []
    result = ExperimentResult("gain-sweep", {"rows": rows, "code_phases": phase_count(context),
                                             "note": "R2 = A * RF for every A (docs/design.md, D5)"})
    for a, runs in over_phases(GAINS_A, staircase, context):
        rmse, rmse_range = pooled_range([r.rmse for _, r in runs])
        rows.append({"gain": a, "rmse_m": rmse, "rmse_range_m": rmse_range,
                     "maxe_m": median_range([r.maxe for _, r in runs])[0],
                     **pooled_parts(runs, proto.staircase_transition_s)})
        result.keep(*first(runs), trace=False)
        result.phase_values.update({(len(rows) - 1, "rmse_m"): [r.rmse for _, r in runs],
                                    (len(rows) - 1, "maxe_m"): [r.maxe for _, r in runs]})
    return result


def render(d: dict) -> list[str]:
    best = min(d["rows"], key=lambda r: r["rmse_m"])
    low, high = best["rmse_range_m"]
    alike = [f"{r['gain']:g}" for r in d["rows"] if r is not best and low <= r["rmse_m"] <= high]
    return table(["A", "twin RMSE (nm)", "range over code phases (nm)", "standstill part (nm)",
                  "transition part (nm)", "paper"],
                 [[f"{r['gain']:g}", nm(r["rmse_m"]), "-".join(nm(v) for v in r["rmse_range_m"]),
                   nm(r["rmse_standstill_m"]), nm(r["rmse_transition_m"]), "withheld"] for r in d["rows"]]) + [
        f"RMSE: of all samples of {d['code_phases']} staircases whose bases spread the holding force over one DAC1 "
        f"code. Lowest at A = {best['gain']:g} ({nm(best['rmse_m'])} nm); the values at A = "
        f"{', '.join(alike) or 'none'} lie inside its range over the code phases ({nm(low)}-{nm(high)} nm), so "
        f"this study cannot tell them from it. {d['note']}.", "", "![gain sweep](fig13_gain_sweep.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """Fig. 13: RMSE against A on a log axis, its range over the code phases, Eq. 3's A and the paper's A = 47."""
    caption = settings_caption(list(result.settings.values()), status)
    rows = result.data["rows"]
    gains = np.array([r["gain"] for r in rows])
    rmse = np.array([r["rmse_m"] for r in rows]) * 1e9
    best = int(np.argmin(rmse))
    fig = new_figure((7, 4.6))
    ax = fig.subplots()
    low, high = np.array([r["rmse_range_m"] for r in rows]).T * 1e9
    ax.fill_between(gains, low, high, color="C1", alpha=0.2, lw=0,
                    label=f"twin: range over {result.data['code_phases']} DAC1 code phases")
    ax.semilogx(gains, rmse, "o-", color="C1", label="twin: RMSE of the 10 nm staircase (pooled)")
    if all(r.get("rmse_m_p90") for r in rows):  # a report run with --uncertainty
        lo90, hi90 = np.array([r["rmse_m_p90"] for r in rows]).T * 1e9
        ax.errorbar(gains, (lo90 + hi90) / 2, yerr=(hi90 - lo90) / 2, fmt="none", ecolor="C3", capsize=3, lw=0.9,
                    label="twin: 90 % prediction interval (parameters and code phases)")
        high = np.maximum(high, hi90)
    ax.plot(gains[best], rmse[best], "s", ms=10, mfc="none", color="C3", label=f"twin's lowest: A = {gains[best]:g}")
    ax.axvline(43.4, color="0.4", ls=":", lw=1, label="Eq. 3: A = 12.6 / 0.29 = 43.4 (Sec. 2.3)")
    ax.axvline(47, color="k", ls="--", lw=1, label="paper's A = 47, \"verified experimentally\" optimal (Sec. 2.3, 5.1)")
    ax.axhline(10, color="0.5", ls="-.", lw=0.8, label="one step, 10 nm")
    ax.set_xlabel("amplification factor A")
    ax.set_ylabel("RMSE (nm)")
    ax.set_ylim(0, 1.1 * max(high.max(), 10))
    ax.legend(fontsize=7, loc="upper right")
    finish(fig, "Fig. 13: RMSE of 10 nm tracking vs A (the paper's values are withheld)", caption)
    return {"fig13_gain_sweep": fig}


EXPERIMENT = register(Experiment(
    "gain-sweep", "Amplification factor A from 1 to 100: RMSE of the 10 nm staircase (Sec. 4.4, Fig. 13)",
    run, order=50, title="Amplification factor A (Sec. 4.4, Fig. 13)", render=render, draw=draw,
    fixed={"control.gain_A": "it sweeps A from 1 to 100 (Sec. 4.4)"}, sweeping=True, role=lambda row: PREDICTED))
