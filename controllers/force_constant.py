"""Force-constant table of the voice-coil actuator: Kf (N/A) against head position (m), push and pull.

The paper (Sec. 2.4, 3.2, Fig. 6a) measures a pushing constant (current > 0, force toward +x) and a
pulling constant (current < 0) that differ and vary along the stroke. ``ForceConstantTable`` holds
such a table, validates it (strictly increasing positions, positive constants; ``check_covers`` for the
stroke, which the parameter set knows) and interpolates it linearly. The CSV format is three columns with a header:
``position_m,push_N_per_A,pull_N_per_A``.

This module imports no MuJoCo: the same table is the plant's "true" actuator (the twin writes it
into the MJCF model) and the controller's own copy in its force-to-current block.
"""
from __future__ import annotations

import csv
import math
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.errors import ConfigError, read_text


@dataclass(frozen=True, eq=False)
class ForceConstantTable:
    """Push/pull force constants (N/A) at strictly increasing head positions (m).

    Arrays have shape (n,), n >= 2. ``push`` applies to a positive current, ``pull`` to a negative one;
    both are magnitudes (positive numbers).
    """

    position_m: np.ndarray
    push_N_per_A: np.ndarray
    pull_N_per_A: np.ndarray
    source: str = "in memory"

    def __post_init__(self) -> None:
        x = np.asarray(self.position_m, dtype=float)
        push = np.asarray(self.push_N_per_A, dtype=float)
        pull = np.asarray(self.pull_N_per_A, dtype=float)
        where = f"force-constant table ({self.source})"
        if x.ndim != 1 or x.shape != push.shape or x.shape != pull.shape or x.size < 2:
            raise ConfigError(f"{where}: position, push and pull must be 1-D of equal length >= 2, "
                              f"got shapes {x.shape}, {push.shape}, {pull.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(push)) and np.all(np.isfinite(pull))):
            raise ConfigError(f"{where}: contains NaN or infinite values")
        if np.any(np.diff(x) <= 0):
            i = int(np.argmax(np.diff(x) <= 0))
            raise ConfigError(f"{where}: position_m must be strictly increasing, but row {i + 2} "
                              f"({x[i + 1]:g} m) does not exceed row {i + 1} ({x[i]:g} m)")
        for name, col in (("push_N_per_A", push), ("pull_N_per_A", pull)):
            if np.any(col <= 0):
                raise ConfigError(f"{where}: {name} must be positive (a magnitude), got min {col.min():g}")
        object.__setattr__(self, "position_m", x)
        object.__setattr__(self, "push_N_per_A", push)
        object.__setattr__(self, "pull_N_per_A", pull)
        object.__setattr__(self, "_flat", table_vector(x, push, pull, 0.0))  # a list: fast scalar indexing
        object.__setattr__(self, "_last", [(math.nan, 0.0, 0.0)])  # ``constant``'s last (position, push, pull)

    @classmethod
    def from_csv(cls, path: str | Path) -> "ForceConstantTable":
        """Read ``position_m,push_N_per_A,pull_N_per_A`` rows from ``path``."""
        path = Path(path)
        text = read_text(path, "force-constant table",
                         hint="give an existing CSV with columns position_m,push_N_per_A,pull_N_per_A")
        rows = []
        reader = csv.DictReader(line for line in text.splitlines() if not line.startswith("#"))
        need = {"position_m", "push_N_per_A", "pull_N_per_A"}
        if reader.fieldnames is None or not need <= set(reader.fieldnames):
            raise ConfigError(f"{path}: header must contain {sorted(need)}, got {reader.fieldnames}")
        for n, row in enumerate(reader, start=2):
            try:
                rows.append([float(row[k]) for k in ("position_m", "push_N_per_A", "pull_N_per_A")])
            except (TypeError, ValueError):
                raise ConfigError(f"{path}: line {n} is not three numbers: {row}") from None
        a = np.array(rows, dtype=float).reshape(-1, 3)
        return cls(a[:, 0], a[:, 1], a[:, 2], source=str(path))

    def to_csv(self, path: str | Path, *, header_comment: str = "") -> None:
        """Write the table as CSV (comment lines start with '#')."""
        path = Path(path)
        lines = [f"# {c}" for c in header_comment.splitlines() if c] + ["position_m,push_N_per_A,pull_N_per_A"]
        lines += [f"{x:.6e},{p:.6f},{q:.6f}" for x, p, q in zip(self.position_m, self.push_N_per_A, self.pull_N_per_A)]
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text("\n".join(lines) + "\n")
        tmp.replace(path)

    def constant(self, position_m: float, force_sign: float) -> float:
        """Kf (N/A) at ``position_m`` for a positive (push) or negative (pull) force or current, as the paper's
        force-to-current block picks it (Sec. 3.2).

        Zero takes the push constant; the choice does not matter there because current = force / Kf = 0.
        The constants of the last position are kept: a controller asks twice per sample at the same measured
        position (the main coil's current and the e-coil's), and the interpolation is most of the cost. One
        tuple, replaced whole, so that threads sharing a table never see a position with another's constants.
        """
        last = self._last[0]
        if last[0] != position_m:
            push, pull = push_pull_at(self._flat, position_m)
            last = self._last[0] = (position_m, push, pull)
        return last[1] if force_sign >= 0.0 else last[2]

    def check_covers(self, stroke_m: float) -> "ForceConstantTable":
        """The table itself if its positions span [-stroke_m, stroke_m] (m), else a ``ConfigError``."""
        x = self.position_m
        if x[0] > -stroke_m or x[-1] < stroke_m:
            raise ConfigError(f"force-constant table ({self.source}): positions must cover the stroke "
                              f"[{-stroke_m:g}, {stroke_m:g}] m, got [{x[0]:g}, {x[-1]:g}] m; extend the table")
        return self

    def scaled(self, factor: float) -> "ForceConstantTable":
        """The same table with both constants multiplied by ``factor`` (a force-constant error, d4)."""
        return ForceConstantTable(self.position_m, self.push_N_per_A * factor, self.pull_N_per_A * factor,
                                  source=f"{self.source} x {factor:g}")


def table_vector(position_m: np.ndarray, push: np.ndarray, pull: np.ndarray, gap_widening_per_A: float) -> list[float]:
    """The flat layout of the numeric table."""
    return [float(len(position_m)), float(gap_widening_per_A), *map(float, position_m), *map(float, push),
            *map(float, pull)]


def push_pull_at(table: np.ndarray, position_m: float) -> tuple[float, float]:
    """The push and pull constants (N/A) of a flat table (``table_vector``) at a position (m): linear
    interpolation, held beyond the ends (the interpolation of ``twin/plant/lorentz_gain.c``, in the same order)."""
    n = int(table[0])
    if position_m <= table[2]:
        j, frac = 0, 0.0
    elif position_m >= table[1 + n]:
        j, frac = n - 2, 1.0
    else:  # the C file's binary search; bisect runs it in C, a third of the Python loop's cost per sample
        j = bisect_right(table, position_m, 2, 2 + n) - 3
        frac = (position_m - table[2 + j]) / (table[3 + j] - table[2 + j])
    push = table[2 + n + j] + frac * (table[3 + n + j] - table[2 + n + j])
    pull = table[2 + 2 * n + j] + frac * (table[3 + 2 * n + j] - table[2 + 2 * n + j])
    return push, pull


def shaped_table(*, average_N_per_A: float, half_gap_fraction: float, stroke_m: float, gap_slope: float = 0.4,
                 end_droop: float = 0.03, span_m: float = 6e-3, points: int = 49) -> ForceConstantTable:
    """A table of the shape Sec. 2.4/3.2 describe, for when no measured table is at hand.

    Push and pull are mirror images about a common curve that averages ``average_N_per_A`` over the
    stroke and droops by ``end_droop`` (fraction) at +-``stroke_m`` (fringing at the gap's ends). The back plate
    lowers push and raises pull: pull - push = 2 * half_gap_fraction * average * (1 + gap_slope * x / stroke_m).
    """
    x = np.linspace(-span_m, span_m, points)
    u = x / stroke_m
    common = average_N_per_A * (1.0 - end_droop * (u * u - 1.0 / 3.0))  # mean of u^2 over [-1, 1] is 1/3
    half_gap = half_gap_fraction * average_N_per_A * (1.0 + gap_slope * u)
    return ForceConstantTable(x, common - half_gap, common + half_gap, source="shaped_table")
