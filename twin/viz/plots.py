"""Matplotlib figures of runs: the standard panels of one run and the caption line naming a run's settings.

``plot_run`` draws position (mm), tracking error e = y - r (nm or um, with the metrics window at its own
scale), coil current (A) and DAC codes (counts) of a ``Trace``; ``twin plot`` and ``RunResult.plot()`` use
it. ``settings_caption`` is the one line every figure carries: Kp, Ki, Kd (the printed PID form: N/m,
1/s, s), e-coil, A, seed, and a status word (e.g. "fitted", "validated", "predicted") when one is given.
Figures are ``matplotlib.figure.Figure`` objects (no pyplot state) unless shown on screen; this module sits
on the sim floor so that ``RunResult.plot`` can use it (it imports only the ``Trace`` type from below).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controllers.errors import ConfigError
from twin.sim.loop import Trace

FIGURE_SUFFIXES = (".png", ".svg")
_SETTINGS = [("kp", "Kp", " N/m"), ("ki", "Ki", " 1/s"), ("kd", "Kd", " s"), ("ecoil", "e-coil", ""),
             ("gain_A", "A", ""), ("seed", "seed", ""), ("ramp_in_s", "ramp-in", " s")]


def _value(key: str, value: Any) -> str:
    if key == "ecoil":
        return "on" if value else "off"
    return f"{value:g}" if isinstance(value, (int, float)) else str(value)


def settings_caption(runs: dict[str, Any] | Sequence[dict[str, Any]], status: str | None = None) -> str:
    """The settings of one run (a ``RunResult.to_json()`` dict) or of several (values that differ are joined
    by "/"), then ``status`` if given: "Kp 15 N/m, Ki 11500 1/s, Kd 1 s, e-coil on/off, A 47, seed 0"."""
    runs = [runs] if isinstance(runs, dict) else list(runs)
    parts = []
    for key, label, unit in _SETTINGS:
        values = [r["trajectory"].get(key) if key == "ramp_in_s" else r.get(key) for r in runs]
        distinct = list(dict.fromkeys(_value(key, v) for v in values if v is not None))
        if distinct:
            parts.append(f"{label} {'/'.join(distinct)}{unit}")
    return ", ".join(parts) + (f"; {status}" if status else "")


def error_scale(e_m: np.ndarray) -> tuple[float, str]:
    """(factor, unit) that shows an error of this size in nm below 2 um, else in um."""
    peak = float(np.max(np.abs(e_m))) if np.size(e_m) else 0.0
    return (1e9, "nm") if peak < 2e-6 else (1e6, "um")


def check_figure_path(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in FIGURE_SUFFIXES:
        raise ConfigError(f"figure file {path} must end in .png or .svg")
    return path


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` to ``path`` (.png or .svg) through a temporary file, so a reader never sees half a figure."""
    path = check_figure_path(path)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    try:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"cannot write the figure {path}: {exc.strerror or exc}; give a writable file") from None
    return path


def new_figure(figsize: tuple[float, float], on_screen: bool = False):
    """A Figure, from pyplot only when it is to be shown on screen (so files leave no global state behind)."""
    if on_screen:
        import matplotlib.pyplot as plt
        return plt.figure(figsize=figsize, layout="constrained")
    from matplotlib.figure import Figure
    return Figure(figsize=figsize, layout="constrained")


def plot_run(trace: Trace, settings: dict[str, Any] | None = None, *, title: str | None = None,
             status: str | None = None, on_screen: bool = False):
    """The standard panels of one run; ``settings`` (``RunResult.to_json()``) add the caption and the
    metrics window, which gets its own error panel at the scale of the error inside it."""
    settings = settings or {}
    start = settings.get("window_start_s")
    windowed = start is not None and start > trace.t_s[0] if len(trace) else False
    n = 5 if windowed else 4
    fig = new_figure((8.5, 1.9 * n + 0.6), on_screen)
    axes = fig.subplots(n, 1, sharex=True)
    t = trace.t_s
    ax = axes[0]
    ax.plot(t, trace.reference_m * 1e3, "k--", lw=0.9, label="reference r")
    ax.plot(t, trace.measured_m * 1e3, lw=0.8, label="measured y (encoder)")
    ax.set_ylabel("position (mm)")
    scale, unit = error_scale(trace.error_m)
    axes[1].plot(t, trace.error_m * scale, lw=0.7, color="C3")
    axes[1].set_ylabel(f"e = y - r ({unit})")
    if windowed:
        end = settings.get("window_end_s", t[-1])
        inside = (t >= start - 1e-12) & (t <= end + 1e-12)
        axes[1].axvspan(start, end, color="0.85", zorder=0, label="metrics window")
        axes[1].legend(fontsize=7, loc="upper right")
        wscale, wunit = error_scale(trace.error_m[inside])
        ax = axes[2]
        ax.plot(t[inside], trace.error_m[inside] * wscale, lw=0.7, color="C3")
        for v, style, label in ((settings.get("rmse_m"), ":", "RMSE"), (settings.get("maxe_m"), "--", "MAXE")):
            if v is not None:
                ax.axhline(v * wscale, color="k", ls=style, lw=0.8, label=f"+-{label} {v * wscale:.3g} {wunit}")
                ax.axhline(-v * wscale, color="k", ls=style, lw=0.8)
        ax.set_ylabel(f"e in window ({wunit})")
        ax.set_title(f"metrics window [{start:g}, {end:g}] s", fontsize=8)
        ax.legend(fontsize=7, loc="upper right")
    ax = axes[-2]
    ax.plot(t, trace.current_A, lw=0.8, label="coil current")
    ax.plot(t, trace.current_command_A, lw=0.6, ls="--", label="drive command")
    ax.set_ylabel("current (A)")
    ax = axes[-1]
    ax.plot(t, trace.dac1_code, lw=0.7, label="DAC1 (coil)")
    ax.plot(t, trace.dac2_code, lw=0.7, label="DAC2 (e-coil)")
    ax.set_ylabel("DAC code (counts)")
    ax.set_xlabel("t (s)")
    for ax in axes:
        ax.grid(True, lw=0.4, alpha=0.6)
        if ax.get_legend_handles_labels()[0] and ax.get_legend() is None:
            ax.legend(fontsize=7, loc="upper right")
    traj = settings.get("trajectory", {})
    name = traj.get("name") or (f"open loop, {settings['current_A']:g} A" if "current_A" in settings else "trace")
    head = title or (f"run: {name}" + (
        f", RMSE {settings['rmse_m'] * 1e6:.4g} um, MAXE {settings['maxe_m'] * 1e6:.4g} um"
        if settings.get("rmse_m") is not None else ""))
    caption = settings_caption(settings, status) if settings.get("kp") is not None else (status or "")
    fig.suptitle(head + (f"\n{caption}" if caption else ""), fontsize=9)
    return fig


def check_display() -> None:
    """Refuse ``--show`` where matplotlib has no screen to draw on (no display: its backend is a file writer)."""
    import matplotlib.pyplot as plt
    canvas = plt.figure().canvas
    plt.close(canvas.figure)
    if canvas.required_interactive_framework is None:
        raise ConfigError(f"--show needs a display, but matplotlib draws with the non-interactive "
                          f"{plt.get_backend()} backend (no display?); drop --show to write the figure to a file "
                          "(--out FIG), or set MPLBACKEND to a GUI backend")
