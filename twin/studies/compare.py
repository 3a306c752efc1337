"""``twin compare A.toml B.toml``: the same runs under two parameter sets, side by side.

Each named trajectory (a paper-like preset, or a CSV reference) runs coil only and coil + e-coil under both
parameter sets, with the same seed and gains; the result is a table (RMSE and MAXE over each run's metrics
window, in um, and their ratio B / A) and one overlay figure (one row per trajectory and configuration:
the whole run's error, and the metrics window at its own scale). Use it to see what another flexure, DAC
or amplification factor changes.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from controllers.errors import ConfigError
from twin.sim.api import Twin
from twin.sim.scenario import Scenario
from twin.sim.sweep import sweep
from twin.sim.trajectories import FileReference, RandomPath, Sine, Staircase, Step, Trajectory
from twin.experiments.result import ExperimentResult
from twin.viz.plots import error_scale, new_figure, save_figure, settings_caption

# paper-like runs as the experiments run them (Table 1's first row, Fig. 11's step, Fig. 12's staircase,
# Fig. 14's path): trajectory, duration (s), start of the metrics window (s)
PRESETS: dict[str, tuple[Trajectory, float, float]] = {
    "sine": (Sine(amplitude=0.5e-3, frequency=1.0), 3.0, 1.0),
    "step": (Step(height=5e-3, speed=0.0625, start=0.1), 1.5, 0.1 + 5e-3 / 0.0625 + 0.5),
    "staircase": (Staircase(step_height=10e-9, dwell=0.2, steps=3, start=0.5), 1.9, 0.5),
    "random": (RandomPath(amplitude=2e-3, bandwidth=2.0), 3.0, 1.0),
}


def trajectory_for(name: str, duration_s: float | None) -> tuple[Trajectory, float, float | None]:
    """A preset by name, or a CSV reference by path (then ``duration_s`` is needed and the metrics window
    follows ``Twin.run``'s default); with the run's duration and the window's start."""
    if name in PRESETS:
        traj, default, window_start = PRESETS[name]
        return traj, duration_s or default, window_start
    if name.endswith(".csv"):
        if duration_s is None:
            raise ConfigError(f"--trajectory {name}: a CSV reference needs --duration")
        return FileReference(name, until_s=duration_s), duration_s, None
    raise ConfigError(f"--trajectory must be one of {', '.join(PRESETS)} or a .csv file, got {name!r}")


@dataclass
class Comparison:
    """Rows (one per trajectory and configuration, with both sets' errors) and each run's trace and settings."""

    names: tuple[str, str]
    rows: list[dict[str, Any]]
    runs: dict[str, ExperimentResult] = field(default_factory=dict)  # per parameter set name

    def to_json(self) -> dict[str, Any]:
        return {"parameter_sets": list(self.names), "rows": self.rows}

    def table(self) -> list[str]:
        """The comparison as a Markdown table (errors in um)."""
        a, b = self.names
        head = ["trajectory", "configuration", f"RMSE {a}", f"RMSE {b}", "ratio", f"MAXE {a}", f"MAXE {b}", "ratio"]
        lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        for r in self.rows:
            ea, eb = r["sets"][a], r["sets"][b]
            lines.append("| " + " | ".join([
                r["trajectory"], "coil + e-coil" if r["ecoil"] else "coil", f"{ea['rmse_m'] * 1e6:.4g}",
                f"{eb['rmse_m'] * 1e6:.4g}", f"{eb['rmse_m'] / ea['rmse_m']:.3g}", f"{ea['maxe_m'] * 1e6:.4g}",
                f"{eb['maxe_m'] * 1e6:.4g}", f"{eb['maxe_m'] / ea['maxe_m']:.3g}"]) + " |")
        return lines + ["", "RMSE and MAXE in um over each run's metrics window; ratio = second set / first set."]


def parameter_sets(a: str, b: str) -> dict[str, dict[str, Any]]:
    """The two parameter sets of ``twin compare A B`` by name (a file's stem, or 'default'), each checked before
    any run; the same set twice is refused."""
    from twin.params import TwinParams, toml_overrides
    sets: dict[str, dict[str, Any]] = {}
    for source in (a, b):
        name = source if source == "default" else Path(source).stem
        if name in sets:
            name = source
        sets[name] = {} if source == "default" else toml_overrides(source)
        TwinParams.default().with_overrides(sets[name])  # a bad file fails here, before any run
    if len(sets) != 2:
        raise ConfigError(f"compare needs two different parameter sets, got {a} twice")
    return sets


def compare(parameter_sets: dict[str, dict[str, Any]], trajectories: list[str], *, duration_s: float | None = None,
            seed: int = 0, kp: float | None = None, workers: int | None = None,
            progress: Callable[[float], None] | None = None) -> Comparison:
    """Run every trajectory, coil only and with the e-coil, under both parameter sets (name -> dotted overrides)."""
    if len(parameter_sets) != 2:
        raise ConfigError(f"compare needs two parameter sets with distinct names, got {len(parameter_sets)}")
    picked = {name: trajectory_for(name, duration_s) for name in dict.fromkeys(trajectories)}
    configs = [Scenario(traj, duration, ecoil=ecoil, seed=seed, kp=kp, transient_s=window_start,
                         overrides=tuple(sorted(ov.items())), label=f"{index}|{name}|{'coil+ecoil' if ecoil else 'coil'}")
               for index, ov in enumerate(parameter_sets.values())
               for name, (traj, duration, window_start) in picked.items()
               for ecoil in (False, True)]
    twin = Twin()
    for config in configs:  # every check a run makes before it starts, here once for all: one error, no run
        twin.reference(config)
    outcomes = sweep(configs, workers=workers, progress=progress)
    failed = [o for o in outcomes if not o.ok]
    names = tuple(parameter_sets)
    if failed:
        raise ConfigError("; ".join(f"{names[int(o.config.label.split('|')[0])]}, "
                                    f"{o.config.label.split('|', 1)[1].replace('|', ' ')}: {o.error}" for o in failed))
    result = Comparison(names, [], {n: ExperimentResult("compare", {}) for n in names})  # type: ignore[arg-type]
    for out in outcomes:
        index, rest = out.config.label.split("|", 1)
        traj, config = rest.rsplit("|", 1)
        result.runs[names[int(index)]].keep(f"{traj} {config}", out.result)
    for name in picked:
        for ecoil in (False, True):
            label = f"{name} {'coil+ecoil' if ecoil else 'coil'}"
            result.rows.append({"trajectory": name, "ecoil": ecoil, "sets": {
                n: {k: result.runs[n].settings[label][k] for k in ("rmse_m", "maxe_m", "window_start_s")}
                for n in names}})
    return result


def draw_comparison(result: Comparison):
    """One row per trajectory and configuration: both sets' whole-run error, and the metrics window apart."""
    a, b = result.names
    labels = list(result.runs[a].traces)
    fig = new_figure((11.5, 2.1 * len(labels) + 1.0))
    axes = fig.subplots(len(labels), 2, gridspec_kw={"width_ratios": [1, 2.4]}, squeeze=False)
    for (left, right), label in zip(axes, labels):
        traces = {n: result.runs[n].traces[label] for n in result.names}
        start = result.runs[a].settings[label]["window_start_s"]
        inside = {n: tr.t_s >= start - 1e-12 for n, tr in traces.items()}
        scale, unit = error_scale(np.concatenate([traces[n].error_m[inside[n]] for n in result.names]))
        for i, n in enumerate(result.names):
            tr, st = traces[n], result.runs[n].settings[label]
            left.plot(tr.t_s, tr.error_m * 1e6, lw=0.6, color=f"C{i}")
            right.plot(tr.t_s[inside[n]], tr.error_m[inside[n]] * scale, lw=0.6, color=f"C{i}",
                       label=f"{n}: RMSE {st['rmse_m'] * scale:.4g}, MAXE {st['maxe_m'] * scale:.4g} {unit}")
        left.axvspan(start, traces[a].t_s[-1], color="0.88", zorder=0)
        left.set_title(f"{label}: whole run", fontsize=8)
        left.set_ylabel("e (um)")
        right.set_title(f"metrics window from {start:g} s (shaded on the left)", fontsize=8)
        right.set_ylabel(f"e ({unit})")
        right.legend(fontsize=7, loc="upper right")
        for ax in (left, right):
            ax.grid(True, lw=0.4, alpha=0.6)
    axes[-1][0].set_xlabel("t (s)")
    axes[-1][1].set_xlabel("t (s)")
    fig.suptitle(f"tracking error e = y - r: {a} (blue) vs {b} (orange)\n"
                 + settings_caption(list(result.runs[a].settings.values())), fontsize=9)
    return fig


def write_comparison(result: Comparison, out_dir: Path, *, svg: bool = False) -> list[Path]:
    """``compare.json``, ``compare.md`` and the overlay figure ``compare.png`` (and ``.svg``) in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for fname, text in (("compare.json", json.dumps(result.to_json(), indent=1)),
                        ("compare.md", "\n".join([f"# {result.names[0]} vs {result.names[1]}", ""] + result.table()
                                                 + ["", "![error overlay](compare.png)", ""]))):
        tmp = out_dir / (fname + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, out_dir / fname)
        paths.append(out_dir / fname)
    fig = draw_comparison(result)
    return paths + [save_figure(fig, out_dir / f"compare{s}") for s in ([".png", ".svg"] if svg else [".png"])]
