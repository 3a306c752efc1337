"""The plant's coil force F(x, i) (N) on a grid of head positions x (m) and coil currents i (A), and its figure
(``twin model force``): the force constant F / i of each current over the stroke, push (i > 0) and pull (i < 0),
as Figs. 3b and 6a show them, and the push/pull gap against |i|, which grows from 0 at i = 0 (Sec. 2.4).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from controllers.errors import ConfigError
from twin.plant.actuator import force_constant
from twin.viz.plots import new_figure

DEFAULT_CURRENTS_A = (1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.5, 1.0, 2.0, 3.0)  # each with its negative
DEFAULT_POSITIONS = 21  # over the stroke


def force_map(twin, positions_m: list[float] | None = None, currents_A: list[float] | None = None) -> dict[str, Any]:
    """JSON-ready ``x_m``, ``current_A`` and ``force_N[x][i]`` of ``twin``'s plant (its compiled model); a position
    beyond the stroke or a current beyond the drive's limit is refused with the range."""
    p = twin.params
    stroke, limit = p.mechanics.stroke_m, p.drive.current_limit_A
    x = list(np.linspace(-stroke, stroke, DEFAULT_POSITIONS)) if positions_m is None else list(positions_m)
    i = sorted({s * c for c in DEFAULT_CURRENTS_A for s in (-1.0, 1.0)}) if currents_A is None else list(currents_A)
    for v in x:
        if not -stroke <= v <= stroke:
            raise ConfigError(f"--position must be within the +-{stroke * 1e3:g} mm stroke, got {v * 1e3:g} mm")
    for v in i:
        if not -limit <= v <= limit:
            raise ConfigError(f"--current must be within the drive's +-{limit:g} A, got {v:g} A")
    force = [[force_constant(twin.model, xv, iv) * iv for iv in i] for xv in x]
    return {"x_m": [float(v) for v in x], "current_A": [float(v) for v in i], "force_N": force,
            "knee_A": p.coil.asymmetry_knee_A}


def draw_force_map(data: dict[str, Any]):
    """Kf = F / i over the stroke for each |i| (push solid, pull dashed) and the gap Kf_pull - Kf_push against |i|
    at the stroke's centre, on a log axis."""
    x = np.array(data["x_m"]) * 1e3
    i = np.array(data["current_A"])
    f = np.array(data["force_N"])
    fig = new_figure((11, 4.6))
    left, right = fig.subplots(1, 2)
    magnitudes = sorted({abs(v) for v in i if v != 0})
    for k, mag in enumerate(magnitudes):
        for sign, style in ((1.0, "-"), (-1.0, "--")):
            cols = np.flatnonzero(np.isclose(i, sign * mag))
            if cols.size:
                left.plot(x, f[:, cols[0]] / (sign * mag), style, color=f"C{k % 10}", lw=0.9,
                          label=f"{mag * 1e3:g} mA" if sign > 0 else None)
    left.set(xlabel="head position x (mm)", ylabel="Kf = F / i (N/A)",
             title="force constant over the stroke: push (solid), pull (dashed)")
    centre = int(np.argmin(np.abs(x)))
    gaps = []
    for mag in magnitudes:
        push, pull = np.flatnonzero(np.isclose(i, mag)), np.flatnonzero(np.isclose(i, -mag))
        if push.size and pull.size:
            gaps.append((mag, f[centre, pull[0]] / -mag - f[centre, push[0]] / mag))
    if gaps:
        right.semilogx([g[0] for g in gaps], [g[1] for g in gaps], "o-")
        right.set_ylim(0, 1.1 * max(g[1] for g in gaps))
    right.axvline(data["knee_A"], color="0.5", ls=":", label=f"knee current {data['knee_A'] * 1e3:g} mA")
    right.set(xlabel="|i| (A)", ylabel="Kf pull - Kf push (N/A)",
              title=f"push/pull gap at x = {x[centre]:g} mm: 0 at i = 0, the table's above a few knees")
    for ax in (left, right):
        ax.grid(True, lw=0.4, alpha=0.6)
        ax.legend(fontsize=7)
    fig.suptitle("The plant's coil force F(x, i), compare Figs. 3a-b and 6a", fontsize=9)
    return fig
