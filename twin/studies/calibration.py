"""Calibrate what the paper leaves open, once, globally, on a fit set of its visible data; check the rest.

The plant carries the paper's physical values (head mass 0.089 kg, flexures 1652.5 N/m, the FEA modes); the
controller carries the identified model (0.085 kg, 9.243 N s/m, 1691 N/m) and the measured tables
(docs/design.md, D11). What neither states is calibrated here, within the bounds of ``BOUNDS``:

- on the identification (Sec. 4.1): the wires' stiffness and the plant's damping, so that the plant's
  static stiffness and damping are what the identification measures (``identification_fit``). Its force
  constant is the measured table (Fig. 6a: ``disturbances.d4.offset`` = 0) and its mass the head's actual
  0.089 kg plus the intermediate stage, so the identification divides by the right force and k, c come out as
  the paper's; the mass is not fitted: the twin's identification returns the plant's effective mass, 8 %
  above the paper's 0.085 kg, which Sec. 4.1 itself puts below the actual 0.089 kg (docs/design.md, D11);
- on the ablation (Sec. 3.2, Fig. 6b): the push/pull asymmetry of the force-constant table (bisection on the
  RMSE without the force-to-current block);
- on the rest of the fit set (Table 1's 1 Hz coil-only rows, the 50 / 10 nm resolution as its phase mean
  ``phase_mean_resolution_m``, the ablation, the identification's fit %): the derivative filter N and the wires'
  Dahl hysteresis, on a grid, minimizing the mean squared log-ratio twin / paper, first with the quick
  experiments; the grid points within ``SHORTLIST`` of the lowest quick cost and each N's best are measured
  again with the full-length ones, and on those costs each N
  takes its best hysteresis, and of the N within ``COST_TIE`` of the lowest cost the one with the most phase
  margin at the paper's Kp 175 coil-only is kept (measured on the twin, ``analyze_loop``). The grid runs on the
  asymmetry bisected before it (N = 150, no hysteresis); the asymmetry is bisected again on the chosen values.
  ``calibration.json`` keeps the grid's and the shortlist's costs. Then the knee current of the smooth push/pull
  asymmetry (``fit_knee``, docs/design.md, D7): the largest of its grid that keeps the e-coil's 10 nm resolution;
  then the floor's vibration through the isolation table (``fit_floor``): the quietest level of its grid within
  ``COST_TIE`` of the lowest full-length fit cost.

The validation set (Table 1's 5 and 10 Hz coil-only rows, the step band) is never looked at here until the
end, where every target is measured once with the full-length experiments and written, fit and validation
apart, to ``calibration.json``; the withheld results (the e-coil columns) are predictions and never enter.
It writes force_constant.csv, calibrated.toml and calibration.json into the data folder ``assets/`` (or
``out_dir``). Run: ``twin calibrate`` or ``make calibrate`` (about half an hour on 2 cores).
"""
from __future__ import annotations

import json
import math
import tempfile
import time
from pathlib import Path
from typing import Callable

from controllers import shaped_table
from twin import resources
from twin.params import TwinParams
from twin.sim.api import Twin
from twin.sim.loop import RunDiverged
from twin.experiments import ablation, identify, resolution, step, table1
from twin.experiments.catalog import Context
from twin.experiments.table1 import FIT_ROWS, VALIDATION_ROWS
from twin.studies.loop_analysis import analyze_loop

PAPER = TwinParams()  # the paper's values: the identified model, the table's average, the stroke
BOUNDS = {  # physically plausible ranges (docs/design.md, Calibration protocol)
    "mechanics.wire_stiffness_N_per_m": (0.0, 200.0),  # up to ~12 % of the flexures: a loop of supple wire
    "mechanics.damping_N_s_per_m": (5.0, 15.0),  # around the identified 9.243 N s/m
    "mechanics.wire_hysteresis_N": (0.0, 2e-3),  # up to a few mN: the wires are "supple" (Sec. 2.5)
    "control.derivative_filter_per_s": (50.0, 600.0),  # N Ts < 2 with margin
    # the push/pull gap's knee current (D7): below the 63 mA peak of the 0.5 mm 1 Hz row, whose error needs the
    # table's asymmetry at its current (5 mA: 1.29x the paper's RMSE); above 10 uA, where it is a hard switch
    "coil.asymmetry_knee_A": (10e-6, 30e-3),
    # a lab floor's horizontal acceleration: from a quiet basement (1e-4 m/s^2) to a busy upper floor (3e-2)
    "environment.floor_accel_rms_m_per_s2": (0.0, 3e-2),
}
HALF_GAP_BOUNDS = (0.01, 0.25)  # the force table's push/pull half-gap (D7), as a fraction of the average: bisected within
# paper values the calibration holds, overriding whatever an earlier calibrated.toml said; it does not write them
HELD = {"disturbances.d4.offset": PAPER.disturbances.d4.offset}  # the table is the measured force constant
N_GRID = [100.0, 150.0, 200.0, 300.0]
HYSTERESIS_GRID = [0.0, 0.1e-3, 0.25e-3, 0.5e-3, 1e-3]
KNEE_GRID = [20e-6, 50e-6, 0.1e-3, 0.2e-3, 0.5e-3, 2e-3]
FLOOR_GRID = [0.0, 3e-4, 1e-3, 2e-3, 3e-3]  # m/s^2 rms: from 2e-3 on the e-coil resolves 20 nm, not 10 (floor_grid)
# assumed: derivative filters whose best fit cost is within this fraction of the lowest are equivalent (the
# grid's costs move by a few % when a MAXE moves by one encoder count, and by more when a resolution moves by a
# grid step). Among them the calibration keeps the N that leaves the paper's Kp 175 coil-only loop the most phase
# margin: the paper ran that loop on the real stage. It is the loop of the 10 Hz validation row, whose number the
# choice never reads.
COST_TIE = 0.10
# assumed: the grid's short runs (quick experiments: 2 s sines, 4 code phases) shortlist the grid points whose
# cost is within this fraction of the lowest; the shortlist is re-measured with the full-length experiments (the
# numbers the report shows), and the choice is made on those. The same point's quick and full-length costs
# differed by up to 25 % (-14 % to +26 % with 64 code phases); with two points off by that much in opposite
# directions, (1 + 0.25) / (1 - 0.25) - 1 = 2/3 keeps every point that could be the best at full length.
SHORTLIST = 2 / 3


def _table(half_gap: float):
    return shaped_table(average_N_per_A=PAPER.control.average_N_per_A, half_gap_fraction=half_gap,
                        stroke_m=PAPER.mechanics.stroke_m)


def table_path(half_gap: float, tmp: Path) -> str:
    path = tmp / f"kf_{half_gap:.6f}.csv"
    if not path.exists():
        _table(half_gap).to_csv(path)
    return str(path)


def _clip(key: str, value: float) -> float:
    low, high = BOUNDS[key]
    return min(max(value, low), high)


def identification_fit(base: dict, log: Callable[[str], None]) -> dict:
    """Wire stiffness and damping such that the plant's k and c are the identified ones, seen through its force.

    The identification measures x / F_assumed = G / g with g = 1 + d4 the plant's force against the table it
    assumes, so the plant's static stiffness k + k_w and damping c are g times the identified k and c (g = 1:
    the table is the measured force constant). Its mass stays the paper's actual value; the twin's own
    identification of that plant is reported against the paper's, m included.
    """
    target = identify.paper_identified()
    params = TwinParams.default().with_overrides(base)
    gain = params.disturbances.force_gain
    values = {"mechanics.wire_stiffness_N_per_m": target["k_N_per_m"] * gain - params.mechanics.stiffness_N_per_m,
              "mechanics.damping_N_s_per_m": target["c_N_s_per_m"] * gain}
    values = {key: _clip(key, value) for key, value in values.items()}
    got = identify.EXPERIMENT(Context(quick=True, overrides={**base, **values})).data
    log(f"plant: wire {values['mechanics.wire_stiffness_N_per_m']:.1f} N/m, damping "
        f"{values['mechanics.damping_N_s_per_m']:.3f} N s/m (force gain {gain:.4f}); identified on the twin: "
        f"m {got['m_kg']:.4f} kg, c {got['c_N_s_per_m']:.3f} N s/m, k {got['k_N_per_m']:.1f} N/m")
    return values


def ablation_off_rmse(ov: dict) -> float:
    rows = ablation.EXPERIMENT(Context(quick=True, overrides=ov)).data["rows"]
    return next(r["rmse_m"] for r in rows if not r["force_to_current"])


def fit_asymmetry(ov: dict, tmp: Path) -> float:
    lo, hi = HALF_GAP_BOUNDS
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        if ablation_off_rmse({**ov, "coil.force_table": table_path(mid, tmp)}) < ablation.PAPER_RMSE_M[False]:
            lo = mid
        else:
            hi = mid
    return round(0.5 * (lo + hi), 5)


def _table1_rows(ov: dict, rows: list[tuple[float, float]], quick: bool) -> list[tuple[str, float, float]]:
    out = []
    for row in table1.EXPERIMENT(Context(quick=quick, overrides=ov), rows=rows, ecoil=(False,)).data["rows"]:
        tag = f"table1 {row['amplitude_m'] * 1e3:g} mm {row['frequency_hz']:g} Hz coil"
        out += [(tag + " RMSE", row["rmse_m"], row["paper_rmse_m"]), (tag + " MAXE", row["maxe_m"], row["paper_maxe_m"])]
    return out


def resolution_target(ecoil: bool) -> str:
    """The fit set's name of a resolution target (its phase mean)."""
    return f"resolution {'coil+ecoil' if ecoil else 'coil'} (phase mean)"


def fit_targets(ov: dict, quick: bool = True) -> list[tuple[str, float, float]]:
    """(target, twin, paper) of the fit set."""
    out = _table1_rows(ov, FIT_ROWS, quick)
    for row in resolution.EXPERIMENT(Context(quick=quick, overrides=ov)).data["rows"]:
        out.append((resolution_target(row["ecoil"]), row["phase_mean_resolution_m"], row["paper_resolution_m"]))
    for row in ablation.EXPERIMENT(Context(quick=quick, overrides=ov)).data["rows"]:
        tag = f"ablation force-to-current {'on' if row['force_to_current'] else 'off'}"
        out += [(tag + " RMSE", row["rmse_m"], row["paper_rmse_m"]), (tag + " MAXE", row["maxe_m"], row["paper_maxe_m"])]
    ident = identify.EXPERIMENT(Context(quick=quick, overrides=ov)).data
    out.append(("identification misfit (100 - fit %)", 100.0 - ident["fit_percent"], 100.0 - 93.4))
    for key, label in (("m_kg", "identified m"), ("c_N_s_per_m", "identified c"), ("k_N_per_m", "identified k")):
        out.append((label, ident[key], ident["paper"][key]))
    return out


def validation_targets(ov: dict, quick: bool = False) -> list[tuple[str, float, float]]:
    """(target, twin, paper) of the validation set: never used to choose a value."""
    out = _table1_rows(ov, VALIDATION_ROWS, quick)
    for row in step.EXPERIMENT(Context(quick=quick, overrides=ov)).data["rows"]:
        out.append((f"step band {'coil+ecoil' if row['ecoil'] else 'coil'}", row["error_band_m"],
                    row["paper_error_band_m"]))
    return out


def cost(targets: list[tuple[str, float, float]]) -> float:
    return sum(math.log(t / p) ** 2 for _, t, p in targets) / len(targets)


def calibrate(out_dir: Path | None = None, *, log: Callable[[str], None] = print) -> dict:
    """Run the calibration; write its three files into ``out_dir`` (default: the data folder); return the report."""
    out_dir = Path(out_dir) if out_dir is not None else resources.assets_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="twin-calibrate-") as tmp_name:
        return _calibrate(out_dir, Path(tmp_name), log)


def _trial(ov: dict, n: float, hysteresis: float) -> dict:
    return {**ov, "control.derivative_filter_per_s": n, "mechanics.wire_hysteresis_N": hysteresis}


def shortlist(grid: list[tuple[float, float, float]], fraction: float = SHORTLIST) -> list[tuple[float, float, float]]:
    """The grid's (cost, N, hysteresis) within ``fraction`` of the lowest cost, and each N's lowest, lowest first:
    the choice compares the N at full length (``_most_robust_filter``), so every N takes part with its best."""
    lowest = min(c for c, _, _ in grid)
    best_per_n = {min(g for g in grid if g[1] == n) for _, n, _ in grid}
    return sorted({g for g in grid if g[0] <= lowest * (1 + fraction)} | best_per_n)


def _most_robust_filter(grid: list[tuple[float, float, float]], ov: dict, say: Callable[[str], None]) -> tuple:
    """(N, hysteresis) from the grid's (cost, N, hysteresis): each N with its lowest-cost hysteresis; of the N
    within ``COST_TIE`` of the lowest cost, the one whose paper Kp 175 coil-only loop has the most phase margin
    on the twin (a loop that diverges or never crosses over counts as none)."""
    per_n = {n: min((c, h) for c, nn, h in grid if nn == n) for n in sorted({n for _, n, _ in grid})}
    lowest = min(c for c, _ in per_n.values())
    kp = table1.paper_kp(10.0)
    margins: dict[float, float] = {}
    for n, (c, h) in per_n.items():
        if c > lowest * (1 + COST_TIE):
            continue
        try:
            pm = analyze_loop(Twin(**_trial(ov, n, h)), kp=kp, ecoil=False, quick=True)["phase_margin_deg"]
        except RunDiverged:
            pm = None
        margins[n] = -math.inf if pm is None else pm
        say(f"N = {n:g} 1/s (wire hysteresis {h * 1e3:g} mN, fit cost {c:.4f}) is within {COST_TIE:.0%} of the "
            f"lowest: Kp {kp:g} coil-only phase margin " + ("none (diverged)" if pm is None else f"{pm:.1f} deg"))
    n = max(margins, key=margins.get)
    return n, per_n[n][1]


def fit_knee(ov: dict, say: Callable[[str], None]) -> tuple[float, list[dict[str, float]]]:
    """The asymmetry's knee current (A): the largest of ``KNEE_GRID`` (the smoothest force) at which the fit set's
    e-coil resolution holds, i.e. at least half of the full-length 10 nm staircases (64 code phases) are resolved.
    A staircase near x = 0 runs at currents of 0.1 mA and less, where a knee above them removes the push/pull
    asymmetry the controller's block still corrects; 4 quick code phases cannot see it (every knee up to 3 mA
    resolved them). Returns the knee and the grid's resolved fractions."""
    grid = []
    for knee in KNEE_GRID:
        fraction = resolution.ten_nm_resolved_fraction(Context(overrides={**ov, "coil.asymmetry_knee_A": knee}))
        say(f"asymmetry knee {knee * 1e3:g} mA: 10 nm e-coil staircases resolved {fraction:.3f}")
        grid.append({"knee_A": knee, "ecoil_10nm_resolved_fraction": fraction})
    kept = [g["knee_A"] for g in grid if g["ecoil_10nm_resolved_fraction"] >= 0.5]
    return (max(kept) if kept else min(KNEE_GRID)), grid


def fit_floor(ov: dict, say: Callable[[str], None]) -> tuple[float, list[dict[str, float]]]:
    """The floor's acceleration through the isolation table (m/s^2 rms) on ``FLOOR_GRID`` at full length, the
    other values held: the quietest of the levels the fit set cannot tell from the best (``floor_levels``).
    Its slow motion is what the resolutions' standstills see first (a little dithers the 50 nm coil-only
    staircase, more breaks the e-coil's 10 nm one); the sines' MAXE moves by a few % at most. Returns the level
    and the grid's costs."""
    grid = []
    for level in FLOOR_GRID:
        c = cost(fit_targets({**ov, "environment.floor_accel_rms_m_per_s2": level}, quick=False))
        say(f"floor acceleration {level * 1e3:g} mm/s^2 rms: full-length fit cost {c:.4f}")
        grid.append({"floor_accel_rms_m_per_s2": level, "fit_cost": c})
    return floor_levels(grid)[0], grid


def floor_levels(grid: list[dict[str, float]]) -> tuple[float, float]:
    """(quietest, loudest) floor level of the grid whose fit cost is within ``COST_TIE`` of the lowest: the
    levels the fit set cannot tell apart. The calibration keeps the quietest (no disturbance the data do not
    ask for); the prediction intervals draw the level uniformly between the two (``uncertainty.Posterior``)."""
    lowest = min(g["fit_cost"] for g in grid)
    tied = [g["floor_accel_rms_m_per_s2"] for g in grid if g["fit_cost"] <= lowest * (1 + COST_TIE)]
    return min(tied), max(tied)


def _calibrate(out_dir: Path, tmp: Path, log: Callable[[str], None]) -> dict:
    start = time.monotonic()
    say = lambda msg: log(f"[{time.monotonic() - start:6.1f} s] {msg}")  # noqa: E731
    ov = {**HELD, "control.derivative_filter_per_s": 150.0, "mechanics.wire_hysteresis_N": 0.0,
          "coil.asymmetry_knee_A": PAPER.coil.asymmetry_knee_A,
          "disturbances.d3.level": 0.0, "disturbances.d5.level": 0.0, "environment.floor_accel_rms_m_per_s2": 0.0,
          "coil.force_table": table_path(0.08, tmp)}
    ov.update(identification_fit(ov, say))
    grid_gap = fit_asymmetry(ov, tmp)
    ov["coil.force_table"] = table_path(grid_gap, tmp)
    say(f"asymmetry: half-gap {grid_gap:.4f} (the grid's; bisected again on the chosen values)")
    grid = []
    for n in N_GRID:
        for hyst in HYSTERESIS_GRID:
            c = cost(fit_targets(_trial(ov, n, hyst)))
            say(f"N = {n:g} 1/s, wire hysteresis {hyst * 1e3:g} mN: fit cost {c:.4f}")
            grid.append((c, n, hyst))
    full = []
    for c, n, hyst in shortlist(grid):
        full.append((cost(fit_targets(_trial(ov, n, hyst), quick=False)), n, hyst))
        say(f"shortlisted N = {n:g} 1/s, wire hysteresis {hyst * 1e3:g} mN (quick cost {c:.4f}): full-length fit "
            f"cost {full[-1][0]:.4f}")
    best = _most_robust_filter(full, ov, say)
    ov["control.derivative_filter_per_s"], ov["mechanics.wire_hysteresis_N"] = best
    ov["coil.asymmetry_knee_A"], knee_grid = fit_knee(ov, say)
    ov["environment.floor_accel_rms_m_per_s2"], floor_grid = fit_floor(ov, say)
    gap = fit_asymmetry(ov, tmp)
    ov["coil.force_table"] = table_path(gap, tmp)
    say(f"final: N = {best[0]:g} 1/s, hysteresis {best[1] * 1e3:g} mN, knee {ov['coil.asymmetry_knee_A'] * 1e3:g} mA, "
        f"floor {ov['environment.floor_accel_rms_m_per_s2'] * 1e3:g} mm/s^2, half-gap {gap:.4f}")
    grids = {"quick_grid": [{"N_per_s": n, "wire_hysteresis_N": h, "fit_cost": c} for c, n, h in grid],
             "full_length_shortlist": [{"N_per_s": n, "wire_hysteresis_N": h, "fit_cost": c} for c, n, h in full],
             "grid_half_gap_fraction": grid_gap, "knee_grid": knee_grid, "floor_grid": floor_grid}
    return write_calibration(out_dir, ov, gap, grids, log, say)


def write_calibration(out_dir: Path, ov: dict, gap: float, grids: dict, log: Callable[[str], None],
                      say: Callable[[str], None]) -> dict:
    """Write force_constant.csv (the half-gap ``gap``), calibrated.toml (``ov``'s calibrated values) and
    calibration.json (the fit and validation sets measured at full length with them, and ``grids``)."""
    table = _table(gap)
    table.to_csv(out_dir / "force_constant.csv", header_comment=(
        "Force constant of the voice coil (docs/design.md, D7): push/pull mirror images about a common curve\n"
        f"averaging {PAPER.control.average_N_per_A:g} N/A over +-5 mm (Sec. 3.2), 3 % end droop, half-gap {gap:.5f} "
        "x average x (1 + 0.4 x/5mm);\n"
        "the half-gap is calibrated by `twin calibrate` on the ablation's 3.775 um (Sec. 3.2).\n"
        "The controller holds this table; the plant's force is it times (1 + disturbances.d4.offset).\n"
        "Replace with a measured table of the same columns."))
    written = {k: v for k, v in ov.items() if k != "coil.force_table" and k not in HELD}
    sections: dict[str, list[str]] = {}
    for key, value in sorted(written.items()):
        table_name, _, field = key.rpartition(".")
        sections.setdefault(table_name, []).append(f"{field} = {value:.6g}")
    toml = [f"# Written by `twin calibrate` ({time.strftime('%Y-%m-%d')}); re-run `make calibrate` to renew.",
            "# Fit set: Table 1 1 Hz coil-only, resolution 50/10 nm, ablation, identification (m, c, k, fit %).",
            "# Validation set (never fitted): Table 1 5 and 10 Hz coil-only, step band. See calibration.json.", ""]
    for name, lines in sections.items():
        toml += [f"[{name}]", *lines, ""]
    part = out_dir / "calibrated.toml.tmp"
    part.write_text("\n".join(toml))
    part.replace(out_dir / "calibrated.toml")
    final_ov = {**HELD, **written, "coil.force_table": str(out_dir / "force_constant.csv")}
    fit = fit_targets(final_ov, quick=False)
    validation = validation_targets(final_ov, quick=False)
    at_bounds = [key for key, value in written.items() if key in BOUNDS and value in BOUNDS[key]]

    def rows(targets):
        return [{"target": name, "twin": t, "paper": p, "ratio": t / p} for name, t, p in targets]

    report = {"values": written, "half_gap_fraction": gap, "bounds": BOUNDS, "at_bounds": at_bounds, **grids,
              "fit_cost_mean_sq_log_ratio": cost(fit), "validation_cost_mean_sq_log_ratio": cost(validation),
              "fit_targets": rows(fit), "validation_targets": rows(validation)}
    (out_dir / "calibration.json").write_text(json.dumps(report, indent=1) + "\n")
    for title, targets in (("fit set", fit), ("validation set (not fitted)", validation)):
        log(f"\n{title}\n{'target':55s} {'twin':>12s} {'paper':>12s} {'ratio':>7s}")
        log("\n".join(f"{name:55s} {t:12.4g} {p:12.4g} {t / p:7.2f}" for name, t, p in targets))
    for key in at_bounds:
        log(f"twin calibrate: warning: {key} = {written[key]:g} sits on its bound {BOUNDS[key]}")
    say(f"wrote force_constant.csv, calibrated.toml and calibration.json to {out_dir}; fit cost "
        f"{report['fit_cost_mean_sq_log_ratio']:.4f}, validation cost {report['validation_cost_mean_sq_log_ratio']:.4f}")
    return report
