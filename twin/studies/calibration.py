"""Calibrate the twin's unknowns once, globally, on the paper's visible data (docs/design.md, D10).

Unknowns: the derivative filter N, the force-constant table's push/pull asymmetry (half-gap fraction),
the current-drive noise d3 (A rms) and the environmental force noise d5 (N rms). Targets (visible data only):
Table 1's coil-only column (RMSE and MAXE), the 50 nm / 10 nm resolution, the +-50 / +-10 nm step band,
the ablation's 0.104 / 3.775 um RMSE and 0.2937 / 10.37 um MAXE, and the identification's 93.4 % fit (Eq. 5).
The withheld results are never looked at.

Procedure (each experiment in its --quick form, the runs in parallel):
  1. the asymmetry by bisection so that the ablation without the force-to-current block gives 3.775 um RMSE;
  2. N on a grid, then (d3, d5) on a grid, each minimizing the mean squared log-ratio twin/paper over all targets;
  3. the asymmetry again for the chosen N and noise.
It writes force_constant.csv, calibrated.toml and calibration.json (every target, the twin's value and the
ratio) into the data folder ``assets/`` (or ``out_dir``). Run: ``twin calibrate`` or ``make calibrate``
(a few minutes on 2 cores).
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
from twin.studies import experiments as ex

N_GRID = [100.0, 150.0, 200.0, 300.0, 400.0, 600.0]
D3_GRID = [0.0, 3e-6, 1e-5]
D5_GRID = [0.0, 3e-5, 1e-4]


PAPER = TwinParams()  # the paper's values: the table's average and the stroke it spans


def _table(half_gap: float):
    return shaped_table(average_N_per_A=PAPER.control.average_N_per_A, half_gap_fraction=half_gap,
                        stroke_m=PAPER.mechanics.stroke_m)


def table_path(half_gap: float, tmp: Path) -> str:
    path = tmp / f"kf_{half_gap:.6f}.csv"
    if not path.exists():
        _table(half_gap).to_csv(path)
    return str(path)


def overrides(n: float, half_gap: float, d3: float, d5: float, tmp: Path) -> dict:
    return {"control.derivative_filter_per_s": n, "coil.force_table": table_path(half_gap, tmp),
            "disturbances.d3.level": d3, "disturbances.d5.level": d5}


def ablation_off_rmse(ov: dict) -> float:
    rows = ex.ablation(quick=True, overrides=ov).data["rows"]
    return next(r["rmse_m"] for r in rows if not r["force_to_current"])


def fit_asymmetry(n: float, d3: float, d5: float, tmp: Path) -> float:
    lo, hi = 0.01, 0.25
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if ablation_off_rmse(overrides(n, mid, d3, d5, tmp)) < ex.PAPER["ablation_rmse_m"][False]:
            lo = mid
        else:
            hi = mid
    return round(0.5 * (lo + hi), 5)


def measure(ov: dict, quick: bool = True) -> list[tuple[str, float, float]]:
    """(target name, twin value, paper value) for every visible target."""
    out = []
    for row in ex.table1(quick=quick, overrides=ov).data["rows"]:
        if not row["ecoil"]:
            tag = f"table1 {row['amplitude_m'] * 1e3:g} mm {row['frequency_hz']:g} Hz coil"
            out += [(tag + " RMSE", row["rmse_m"], row["paper_rmse_m"]), (tag + " MAXE", row["maxe_m"], row["paper_maxe_m"])]
    for row in ex.step(quick=quick, overrides=ov).data["rows"]:
        out.append((f"step band {'coil+ecoil' if row['ecoil'] else 'coil'}", row["error_band_m"], row["paper_error_band_m"]))
    for row in ex.resolution(quick=quick, overrides=ov).data["rows"]:
        res = row["resolution_m"] if row["resolution_m"] is not None else 400e-9  # unresolved: beyond the grid
        out.append((f"resolution {'coil+ecoil' if row['ecoil'] else 'coil'}", res, row["paper_resolution_m"]))
    for row in ex.ablation(quick=quick, overrides=ov).data["rows"]:
        tag = f"ablation force-to-current {'on' if row['force_to_current'] else 'off'}"
        out += [(tag + " RMSE", row["rmse_m"], row["paper_rmse_m"]), (tag + " MAXE", row["maxe_m"], row["paper_maxe_m"])]
    fit = ex.identify(quick=quick, overrides=ov).data["fit_percent"]
    out.append(("identification misfit (100 - fit %)", 100.0 - fit, 100.0 - 93.4))
    return out


def cost(targets: list[tuple[str, float, float]]) -> float:
    return sum(math.log(t / p) ** 2 for _, t, p in targets) / len(targets)


def calibrate(out_dir: Path | None = None, *, log: Callable[[str], None] = print) -> dict:
    """Run the calibration; write its three files into ``out_dir`` (default: the data folder); return the report."""
    out_dir = Path(out_dir) if out_dir is not None else resources.assets_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="twin-calibrate-") as tmp_name:
        return _calibrate(out_dir, Path(tmp_name), log)


def _calibrate(out_dir: Path, tmp: Path, log: Callable[[str], None]) -> dict:
    n, d3, d5 = 200.0, 0.0, 0.0
    gap = fit_asymmetry(n, d3, d5, tmp)
    log(f"asymmetry (N = {n:g}, no noise): half-gap {gap:.4f}")
    best = None
    for cand in N_GRID:
        c = cost(measure(overrides(cand, gap, d3, d5, tmp)))
        log(f"N = {cand:g}: cost {c:.4f}")
        if best is None or c < best[0]:
            best = (c, cand)
    n = best[1]
    best = None
    for cd3 in D3_GRID:
        for cd5 in D5_GRID:
            c = cost(measure(overrides(n, gap, cd3, cd5, tmp)))
            log(f"d3 = {cd3:g} A, d5 = {cd5:g} N: cost {c:.4f}")
            if best is None or c < best[0]:
                best = (c, cd3, cd5)
    _, d3, d5 = best
    gap = fit_asymmetry(n, d3, d5, tmp)
    log(f"final: N = {n:g}, d3 = {d3:g} A, d5 = {d5:g} N, half-gap {gap:.4f}")

    table = _table(gap)
    table.to_csv(out_dir / "force_constant.csv", header_comment=(
        "Force constant of the voice coil (docs/design.md, D7): push/pull mirror images about a common curve\n"
        f"averaging {PAPER.control.average_N_per_A:g} N/A over +-5 mm (Sec. 3.2), 3 % end droop, half-gap {gap:.5f} x average x (1 + 0.4 x/5mm);\n"
        "the half-gap is calibrated by `twin calibrate` on the ablation's 3.775 um (Sec. 3.2).\n"
        "Replace with a measured table of the same columns."))
    toml = (f"# Written by `twin calibrate` ({time.strftime('%Y-%m-%d')}); re-run `make calibrate` to renew.\n"
            "# Calibrated on visible data only: Table 1 coil-only, resolution 50/10 nm, step band 50/10 nm,\n"
            "# ablation 0.104/3.775 um, identification fit 93.4 %. See assets/calibration.json for residuals.\n\n"
            f"[control]\nderivative_filter_per_s = {n:g}\n\n"
            f"[disturbances.d3]\nlevel = {d3:g}\n\n[disturbances.d5]\nlevel = {d5:g}\n")
    calibrated = out_dir / "calibrated.toml"
    part = calibrated.with_suffix(".tmp")
    part.write_text(toml)
    part.replace(calibrated)
    final = measure({"control.derivative_filter_per_s": n, "coil.force_table": str(out_dir / "force_constant.csv"),
                     "disturbances.d3.level": d3, "disturbances.d5.level": d5}, quick=False)
    report = {"derivative_filter_per_s": n, "d3_level_A": d3, "d5_level_N": d5, "half_gap_fraction": gap,
              "cost_mean_sq_log_ratio": cost(final),
              "targets": [{"target": name, "twin": t, "paper": p, "ratio": t / p} for name, t, p in final]}
    (out_dir / "calibration.json").write_text(json.dumps(report, indent=1) + "\n")
    lines = [f"{'target':55s} {'twin':>12s} {'paper':>12s} {'ratio':>7s}"]
    lines += [f"{name:55s} {t:12.4g} {p:12.4g} {t / p:7.2f}" for name, t, p in final]
    log("\n".join(lines))
    log(f"wrote force_constant.csv, calibrated.toml and calibration.json to {out_dir}; "
        f"mean squared log-ratio {report['cost_mean_sq_log_ratio']:.4f}")
    return report
