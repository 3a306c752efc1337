"""Shared pieces of the report's figures (like the paper's Figs. 6b, 8-14): grid and title, the metrics window,
error-axis limits, and the tracking figure (position, the whole run's error, the window's error) that several
experiments draw.

Each figure shows the window its table measures at a scale where that error reads, with the start-up apart
(its own panel, the window shaded), marks what the paper states, and carries a caption with the runs'
settings (``settings_caption``) and, once given, the status of its numbers ("fitted", "validated",
"predicted"). Errors are e = y - r.
"""
from __future__ import annotations

import numpy as np

from twin.experiments.result import ExperimentResult
from twin.sim.loop import Trace
from twin.viz.plots import error_scale, new_figure

GRID = {"lw": 0.4, "alpha": 0.6}
CONFIG_COLOR = {False: "C0", True: "C1"}  # coil only / coil + e-coil, in every figure
WINDOW_SHADE = {"color": "0.88", "zorder": 0}


def config_label(settings: dict) -> str:
    return "coil + e-coil" if settings["ecoil"] else "coil"


def finish(fig, title: str, caption: str) -> None:
    for ax in fig.axes:
        ax.grid(True, **GRID)
    fig.suptitle(f"{title}\n{caption}", fontsize=9)


def window(trace: Trace, start_s: float) -> np.ndarray:
    return trace.t_s >= start_s - 1e-12


def symmetric_limits(ax, *values_m: float, scale: float) -> None:
    """y-limits around the largest of ``values_m``: every drawn sample and line stays inside (none clipped),
    with room at the top for the legend."""
    peak = max(abs(v) for v in values_m) * scale
    ax.set_ylim(-1.15 * peak, 1.7 * peak)


def row_of(rows: list[dict], **match) -> dict | None:
    """The first of ``rows`` whose keys have the ``match`` values, or None."""
    return next((r for r in rows if all(r.get(k) == v for k, v in match.items())), None)


def maxe_interval(ax, row: dict | None, scale: float, color: str, name: str) -> float:
    """Shade the 90 % prediction interval of ``row``'s MAXE at +-[lo, hi] (a report run with ``--uncertainty``
    puts ``maxe_m_p90`` in its rows) in ``scale`` units; returns its upper end (m), 0 when the row has none."""
    band = (row or {}).get("maxe_m_p90")
    if not band:
        return 0.0
    lo, hi = band[0] * scale, band[1] * scale
    ax.axhspan(lo, hi, color=color, alpha=0.15, lw=0, label=f"twin's 90 % interval of the MAXE, {name}")
    ax.axhspan(-hi, -lo, color=color, alpha=0.15, lw=0)
    return float(band[1])


def tracking(result: ExperimentResult, caption: str, title: str, stem: str,
              paper_maxe: dict[str, float] | None = None) -> tuple[str, object]:
    """Position, the whole run's error (window shaded) and the window's error: runs whose window errors differ
    more than fivefold get a panel each, else they share one (as coil vs coil + e-coil in the paper)."""
    labels = list(result.traces)
    start = {lab: result.settings[lab]["window_start_s"] for lab in labels}
    peaks = {lab: float(np.max(np.abs(result.traces[lab].error_m[window(result.traces[lab], start[lab])])))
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
            inside = window(tr, start[lab])
            ax.plot(tr.t_s[inside], tr.error_m[inside] * scale, lw=0.6, color=f"C{i}",
                    label=f"{lab}: RMSE {st['rmse_m'] * scale:.4g}, MAXE {st['maxe_m'] * scale:.4g} {unit}")
            marks.append(peaks[lab])
            marks.append(maxe_interval(ax, row_of(result.data.get("rows", []), ecoil=st["ecoil"]), scale, f"C{i}", lab))
            if paper_maxe and lab in paper_maxe:
                p = paper_maxe[lab]
                ax.axhline(p * scale, color=f"C{i}", ls="--", lw=0.9, label=f"paper MAXE, {lab}: +-{p * scale:.4g} {unit}")
                ax.axhline(-p * scale, color=f"C{i}", ls="--", lw=0.9)
                marks.append(p)
        symmetric_limits(ax, *marks, scale=scale)
        ax.set_ylabel(f"e ({unit})")
        ax.set_title(f"metrics window [{min(start[lab] for lab in group):g}, {first.t_s[-1]:g}] s", fontsize=8)
        ax.legend(fontsize=7, loc="upper right")
    axes[0].set_ylabel("position (mm)")
    axes[1].set_ylabel("e (um)")
    axes[1].set_title("whole run", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    for ax in axes[:2]:
        ax.legend(fontsize=7, loc="upper right")
    finish(fig, title, caption)
    return stem, fig

