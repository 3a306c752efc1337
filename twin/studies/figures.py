"""The report's figures (like the paper's Figs. 6b, 8-14), drawn from an ``ExperimentResult`` as PNG (and SVG).

Each figure shows the window its table measures at a scale where that error reads, with the start-up apart
(its own panel, the window shaded), marks what the paper states (its numbers or, where it withholds them,
the words of its text), and carries a caption with the runs' settings (``settings_caption``) and, once given,
the status of its numbers (``status``: e.g. "fitted", "validated", "predicted"). Errors are e = y - r.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from twin.sim.loop import Trace
from twin.studies.experiments import PAPER_TABLE1_COIL_ONLY_UM, ExperimentResult
from twin.viz.plots import error_scale, new_figure, save_figure, settings_caption

GRID = {"lw": 0.4, "alpha": 0.6}
CONFIG_COLOR = {False: "C0", True: "C1"}  # coil only / coil + e-coil, in every figure
WINDOW_SHADE = {"color": "0.88", "zorder": 0}


def _config_label(settings: dict) -> str:
    return "coil + e-coil" if settings["ecoil"] else "coil"


def _finish(fig, title: str, caption: str) -> None:
    for ax in fig.axes:
        ax.grid(True, **GRID)
    fig.suptitle(f"{title}\n{caption}", fontsize=9)


def _window(trace: Trace, start_s: float) -> np.ndarray:
    return trace.t_s >= start_s - 1e-12


def _symmetric_limits(ax, *values_m: float, scale: float) -> None:
    """y-limits around the largest of ``values_m``: every drawn sample and line stays inside (none clipped),
    with room at the top for the legend."""
    peak = max(abs(v) for v in values_m) * scale
    ax.set_ylim(-1.15 * peak, 1.7 * peak)


def _table1(result: ExperimentResult, caption: str) -> tuple[str, object]:
    data, start = result.data, result.data["window_start_s"]
    rows = {}
    for label, st in result.settings.items():
        rows.setdefault((st["trajectory"]["amplitude"], st["trajectory"]["frequency"]), []).append(label)
    paper = {row: maxe_um * 1e-6 for row, (_, maxe_um) in PAPER_TABLE1_COIL_ONLY_UM.items()}
    fig = new_figure((11.5, 2.05 * len(rows) + 1.0))
    axes = fig.subplots(len(rows), 2, gridspec_kw={"width_ratios": [1, 2.4]}, squeeze=False)
    for (left, right), ((amp, freq), labels) in zip(axes, rows.items()):
        inside = {lab: _window(result.traces[lab], start) for lab in labels}
        win_peak = max(np.max(np.abs(result.traces[lab].error_m[inside[lab]])) for lab in labels)
        scale, unit = error_scale(np.array([win_peak, paper[(amp, freq)]]))
        for lab in labels:
            tr, st = result.traces[lab], result.settings[lab]
            color = CONFIG_COLOR[st["ecoil"]]
            left.plot(tr.t_s, tr.error_m * 1e6, lw=0.6, color=color)
            right.plot(tr.t_s[inside[lab]], tr.error_m[inside[lab]] * scale, lw=0.6, color=color,
                       label=f"{_config_label(st)}: RMSE {st['rmse_m'] * scale:.4g}, MAXE {st['maxe_m'] * scale:.4g} {unit}")
        left.axvspan(start, data["duration_s"], **WINDOW_SHADE)
        left.set_ylabel("e (um)")
        kp = result.settings[labels[0]]["kp"]
        left.set_title(f"{amp * 1e3:g} mm, {freq:g} Hz, Kp {kp:g}: whole run", fontsize=8)
        p = paper[(amp, freq)]
        right.axhline(p * scale, color="k", ls="--", lw=0.8, label=f"paper MAXE, coil: +-{p * scale:.4g} {unit}")
        right.axhline(-p * scale, color="k", ls="--", lw=0.8)
        _symmetric_limits(right, win_peak, p, scale=scale)
        right.set_ylabel(f"e ({unit})")
        right.set_title(f"metrics window [{start:g}, {data['duration_s']:g}] s (shaded on the left)", fontsize=8)
        right.legend(fontsize=6.5, loc="upper right", ncol=3)
    axes[-1][0].set_xlabel("t (s)")
    axes[-1][1].set_xlabel("t (s)")
    _finish(fig, "Figs. 9-10: tracking error of the Table 1 sines, coil (blue) vs coil + e-coil (orange); the first "
                 f"of {data['code_phases']} code phases (the table's numbers: RMSE pooled, MAXE median)", caption)
    return "fig9_10_table1", fig


def _step(result: ExperimentResult, caption: str) -> tuple[str, object]:
    data, settle = result.data, result.data["settled_from_s"]
    fig = new_figure((9, 8.2))
    a1, a2, a3 = fig.subplots(3, 1)
    first = next(iter(result.traces.values()))
    a1.plot(first.t_s, first.reference_m * 1e3, "k--", lw=1, label="reference r (0.0625 m/s ramp)")
    peaks = []
    for (label, tr), row in zip(result.traces.items(), data["rows"]):
        st = result.settings[label]
        color = CONFIG_COLOR[st["ecoil"]]
        inside = _window(tr, settle)
        a1.plot(tr.t_s, tr.measured_m * 1e3, lw=0.8, color=color, label=f"measured, {_config_label(st)}")
        a2.plot(tr.t_s, tr.error_m * 1e6, lw=0.6, color=color, label=_config_label(st))
        a3.plot(tr.t_s[inside], tr.error_m[inside] * 1e9, lw=0.6, color=color)
        band, paper = row["error_band_m"] * 1e9, row["paper_error_band_m"] * 1e9
        for sign in (1, -1):
            a3.axhline(sign * band, color=color, lw=1.2, label=f"twin band {_config_label(st)}: +-{band:.3g} nm"
                       if sign > 0 else None)
            a3.axhline(sign * paper, color=color, lw=1.0, ls="--",
                       label=f"paper band {_config_label(st)}: +-{paper:g} nm" if sign > 0 else None)
        peaks += [float(np.max(np.abs(tr.error_m[inside]))), row["paper_error_band_m"]]
    a2.axvspan(settle, data["duration_s"], **WINDOW_SHADE, label="band window")
    _symmetric_limits(a3, *peaks, scale=1e9)
    a1.set_ylabel("position (mm)")
    a2.set_ylabel("e (um)")
    a3.set_ylabel("e (nm)")
    a3.set_xlabel("t (s)")
    a2.set_title("whole run: the ramp's start and end set this scale", fontsize=8)
    a3.set_title(f"band window [{settle:g}, {data['duration_s']:g}] s, the first of {data['code_phases']} code "
                 "phases (nothing clipped); the twin's band holds 99 % of |e|, median over the phases", fontsize=8)
    for ax in (a1, a2):
        ax.legend(fontsize=7, loc="best")
    a3.legend(fontsize=7, loc="upper right", ncol=2)
    _finish(fig, "Fig. 11: the 5 mm step as a 0.0625 m/s ramp", caption)
    return "fig11_step", fig


def _resolution(result: ExperimentResult, caption: str) -> tuple[str, object]:
    rows = {r["ecoil"]: r for r in result.data["rows"]}
    fig = new_figure((9, 6))
    axes = fig.subplots(2, 1, sharex=True)
    for ax, ecoil in zip(axes, (True, False)):
        for height, color in (("10 nm", "C2"), ("50 nm", "C4")):
            label = f"{height} {'coil+ecoil' if ecoil else 'coil'}"
            tr = result.traces.get(label)
            if tr is not None:
                ax.plot(tr.t_s, tr.measured_m * 1e9, lw=0.8, color=color, label=f"measured, {height} steps")
                ax.plot(tr.t_s, tr.reference_m * 1e9, "k--", lw=0.8, label=f"reference, {height} steps")
        twin_res = rows[ecoil]["resolution_m"]
        ax.set_title(f"{'coil + electronic coil' if ecoil else 'coil only'}: resolved "
                     f"{'no tried height' if twin_res is None else f'{twin_res * 1e9:g} nm'} "
                     f"(paper {rows[ecoil]['paper_resolution_m'] * 1e9:g} nm)", fontsize=9)
        ax.set_ylabel("position (nm)")
        ax.legend(fontsize=7, loc="upper left", ncol=2)
    axes[-1].set_xlabel("t (s)")
    _finish(fig, "Fig. 12: resolution (staircases of 10 nm and 50 nm steps, the first of "
                 f"{result.data['code_phases']} code phases)", caption)
    return "fig12_resolution", fig


def _gain_sweep(result: ExperimentResult, caption: str) -> tuple[str, object]:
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
    ax.plot(gains[best], rmse[best], "s", ms=10, mfc="none", color="C3", label=f"twin's lowest: A = {gains[best]:g}")
    ax.axvline(43.4, color="0.4", ls=":", lw=1, label="Eq. 3: A = 12.6 / 0.29 = 43.4 (Sec. 2.3)")
    ax.axvline(47, color="k", ls="--", lw=1, label="paper's A = 47, \"verified experimentally\" optimal (Sec. 2.3, 5.1)")
    ax.axhline(10, color="0.5", ls="-.", lw=0.8, label="one step, 10 nm")
    ax.set_xlabel("amplification factor A")
    ax.set_ylabel("RMSE (nm)")
    ax.set_ylim(0, 1.1 * max(high.max(), 10))
    ax.legend(fontsize=7, loc="upper right")
    _finish(fig, "Fig. 13: RMSE of 10 nm tracking vs A (the paper's values are withheld)", caption)
    return "fig13_gain_sweep", fig


def _tracking(result: ExperimentResult, caption: str, title: str, stem: str,
              paper_maxe: dict[str, float] | None = None) -> tuple[str, object]:
    """Position, the whole run's error (window shaded) and the window's error: runs whose window errors differ
    more than fivefold get a panel each, else they share one (as coil vs coil + e-coil in the paper)."""
    labels = list(result.traces)
    start = {lab: result.settings[lab]["window_start_s"] for lab in labels}
    peaks = {lab: float(np.max(np.abs(result.traces[lab].error_m[_window(result.traces[lab], start[lab])])))
             for lab in labels}
    groups = [[lab] for lab in labels] if max(peaks.values()) > 5 * min(peaks.values()) else [labels]
    fig = new_figure((9, 2.3 * (2 + len(groups)) + 0.8))
    axes = fig.subplots(2 + len(groups), 1)
    first = result.traces[labels[0]]
    axes[0].plot(first.t_s, first.reference_m * 1e3, "k--", lw=1, label="reference r")
    for i, lab in enumerate(labels):
        tr = result.traces[lab]
        axes[0].plot(tr.t_s, tr.measured_m * 1e3, lw=0.8, color=f"C{i}", label=f"measured, {lab}")
        axes[1].plot(tr.t_s, tr.error_m * 1e6, lw=0.6, color=f"C{i}", label=lab)
    axes[1].axvspan(min(start.values()), first.t_s[-1], **WINDOW_SHADE, label="metrics window")
    for ax, group in zip(axes[2:], groups):
        scale, unit = error_scale(np.array([peaks[lab] for lab in group]))
        marks = []
        for lab in group:
            tr, st, i = result.traces[lab], result.settings[lab], labels.index(lab)
            inside = _window(tr, start[lab])
            ax.plot(tr.t_s[inside], tr.error_m[inside] * scale, lw=0.6, color=f"C{i}",
                    label=f"{lab}: RMSE {st['rmse_m'] * scale:.4g}, MAXE {st['maxe_m'] * scale:.4g} {unit}")
            marks.append(peaks[lab])
            if paper_maxe and lab in paper_maxe:
                p = paper_maxe[lab]
                ax.axhline(p * scale, color=f"C{i}", ls="--", lw=0.9, label=f"paper MAXE, {lab}: +-{p * scale:.4g} {unit}")
                ax.axhline(-p * scale, color=f"C{i}", ls="--", lw=0.9)
                marks.append(p)
        _symmetric_limits(ax, *marks, scale=scale)
        ax.set_ylabel(f"e ({unit})")
        ax.set_title(f"metrics window [{min(start[lab] for lab in group):g}, {first.t_s[-1]:g}] s", fontsize=8)
        ax.legend(fontsize=7, loc="upper right")
    axes[0].set_ylabel("position (mm)")
    axes[1].set_ylabel("e (um)")
    axes[1].set_title("whole run", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    for ax in axes[:2]:
        ax.legend(fontsize=7, loc="upper right")
    _finish(fig, title, caption)
    return stem, fig


def _bode(result: ExperimentResult, status: str | None) -> tuple[str, object]:
    d = result.data
    b, eq5, sweep = d["bode"], d["paper"]["eq5"], d["sweep"]
    f = np.asarray(b["frequency_hz"])
    s = 2j * np.pi * f
    paper = eq5["b0"] / (s * s + eq5["a1"] * s + eq5["a0"])
    fig = new_figure((7.5, 6.2))
    a1, a2 = fig.subplots(2, 1, sharex=True)
    a1.loglog(f, b["twin_magnitude_m_per_N"], "o", ms=3, label="twin (simulated sweep)")
    a1.loglog(f, b["fit_magnitude_m_per_N"], "-", label="fitted m, c, k")
    a1.loglog(f, np.abs(paper), "k--", lw=0.9, label="paper's Eq. 5")
    a1.set_ylabel("|x / F| (m/N)")
    a1.legend(fontsize=8)
    a2.semilogx(f, b["twin_phase_deg"], "o", ms=3)
    a2.semilogx(f, b["fit_phase_deg"], "-")
    a2.semilogx(f, np.degrees(np.unwrap(np.angle(paper))), "k--", lw=0.9)
    a2.set_ylabel("phase (deg)")
    a2.set_xlabel("frequency (Hz)")
    caption = (f"open loop: {sweep['amplitude_N']:g} N log chirp {sweep['f0_hz']:g}-{sweep['f1_hz']:g} Hz over "
               f"{sweep['duration_s']:g} s; fit {d['fit_percent']:.1f} % (paper 93.4 %)" + (f"; {status}" if status else ""))
    _finish(fig, "Fig. 8: position / force", caption)
    return "fig8_bode", fig


def draw_figures(name: str, result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """The figure(s) of one experiment by file stem (matplotlib Figures); ``status`` (e.g. "fitted",
    "validated", "predicted") is added to the captions."""
    if name == "identify":
        return dict([_bode(result, status)])
    caption = settings_caption(list(result.settings.values()), status)
    if name == "random-path":
        path = result.data["path"]
        return dict([_tracking(result, caption, f"Fig. 14: random path ({path['amplitude'] * 1e3:g} mm peak, "
                               f"{path['bandwidth']:g} Hz band; the paper's errors are withheld)", "fig14_random_path")])
    if name == "ablation":
        paper = {f"force-to-current {'on' if r['force_to_current'] else 'off'}": r["paper_maxe_m"]
                 for r in result.data["rows"]}
        return dict([_tracking(result, caption, "Fig. 6b/c: force-to-current block, 2.5 mm 1 Hz sine with the "
                               "e-coil", "fig6b_ablation", paper_maxe=paper)])
    draw = {"table1": _table1, "step": _step, "resolution": _resolution, "gain-sweep": _gain_sweep}.get(name)
    return dict([draw(result, caption)]) if draw else {}


def write_figures(name: str, result: ExperimentResult, out_dir: Path, *, svg: bool = False,
                  status: str | None = None) -> list[Path]:
    """``draw_figures`` written to ``out_dir`` as PNG, and SVG when ``svg``; returns the files written."""
    suffixes = [".png", ".svg"] if svg else [".png"]
    return [save_figure(fig, out_dir / f"{stem}{suffix}")
            for stem, fig in draw_figures(name, result, status).items() for suffix in suffixes]
