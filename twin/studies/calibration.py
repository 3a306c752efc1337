"""Calibrate what the paper leaves open, once, globally, on a fit set of its visible data; check the rest.

The plant carries the paper's physical values (head mass 0.089 kg, flexures 1652.5 N/m, the FEA modes); the
controller carries the identified model (0.085 kg, 9.243 N s/m, 1691 N/m) and the measured tables
(docs/design.md, D11). What neither states is calibrated here, within the bounds of ``BOUNDS``:

- on the identification (Sec. 4.1): the plant's force-constant error against the measured table
  (``disturbances.d4.offset``), the wires' stiffness and the plant's damping, so that the plant is the
  identified model times the one force gain the identification cannot see (it scales m, c and k alike):
  the head's actual mass fixes the gain, the identified k then the wire and c the damping, in closed form
  (``identification_fit``); running the paper's identification on the twin must then return the paper's
  m, c, k within 3 % (checked, fit set);
- on the ablation (Sec. 3.2, Fig. 6b): the push/pull asymmetry of the force-constant table (bisection on the
  RMSE without the force-to-current block);
- on the rest of the fit set (Table 1's 1 Hz coil-only rows, the 50 / 10 nm resolution, the ablation, the
  identification's fit %): the derivative filter N and the wires' Dahl hysteresis, on a grid, minimizing
  the mean squared log-ratio twin / paper.

The validation set (Table 1's 5 and 10 Hz coil-only rows, the step band) is never looked at here until the
end, where every target is measured once with the full-length experiments and written, fit and validation
apart, to ``calibration.json``; the withheld results (the e-coil columns) are predictions and never enter.
It writes force_constant.csv, calibrated.toml and calibration.json into the data folder ``assets/`` (or
``out_dir``). Run: ``twin calibrate`` or ``make calibrate`` (about ten minutes on 2 cores).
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
from twin.sim.scenario import Scenario
from twin.sim.sweep import sweep
from twin.sim.trajectories import Sine
from twin.studies import experiments as ex

PAPER = TwinParams()  # the paper's values: the identified model, the table's average, the stroke
BOUNDS = {  # physically plausible ranges (docs/design.md, Calibration protocol)
    "disturbances.d4.offset": (-0.05, 0.10),  # Sec. 3.2: 13.5 N/A measured vs 12.6 designed, 12.4 FEA
    "mechanics.wire_stiffness_N_per_m": (0.0, 200.0),  # up to ~12 % of the flexures: a loop of supple wire
    "mechanics.damping_N_s_per_m": (5.0, 15.0),  # around the identified 9.243 N s/m
    "mechanics.wire_hysteresis_N": (0.0, 2e-3),  # up to a few mN: the wires are "supple" (Sec. 2.5)
    "control.derivative_filter_per_s": (50.0, 600.0),  # N Ts < 2 with margin
}
N_GRID = [100.0, 150.0, 200.0, 300.0]
HYSTERESIS_GRID = [0.0, 0.1e-3, 0.25e-3, 0.5e-3, 1e-3]
FIT_ROWS = [(a, f) for a, f in ex.TABLE1_ROWS if f == 1.0]
VALIDATION_ROWS = [(a, f) for a, f in ex.TABLE1_ROWS if f != 1.0]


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
    """d4 offset, wire stiffness and damping such that the plant is the identified model times one force gain.

    The identification measures x / F_assumed = G / g with g the plant's force against the table, so the
    plant (m_eff, c, k + k_w) = g (m, c, k)_identified makes the controller's model exact up to that gain,
    which its force table carries too: g = m_eff / m_identified fixes the rest in closed form. The twin's own
    identification of that plant is then reported, as the paper's would be, with its method's small bias.
    """
    target = ex.paper_identified()
    mech = TwinParams.default().with_overrides(base).mechanics
    from twin.plant.mechanics import derive_chain
    chain = derive_chain(mech)
    a = mech.intermediate_travel_ratio
    gain = (chain.head_mass_kg + a * a * chain.intermediate_mass_kg) / target["m_kg"]  # m_eff / m_identified
    values = {"disturbances.d4.offset": gain - 1.0,
              "mechanics.wire_stiffness_N_per_m": target["k_N_per_m"] * gain - mech.stiffness_N_per_m,
              "mechanics.damping_N_s_per_m": target["c_N_s_per_m"] * gain}
    values = {key: _clip(key, value) for key, value in values.items()}
    got = ex.identify(quick=True, overrides={**base, **values}).data
    log(f"plant: force gain {gain:.4f} (d4 offset {values['disturbances.d4.offset']:+.4f}), wire "
        f"{values['mechanics.wire_stiffness_N_per_m']:.1f} N/m, damping {values['mechanics.damping_N_s_per_m']:.3f} "
        f"N s/m; identified on the twin: m {got['m_kg']:.4f} kg, c {got['c_N_s_per_m']:.3f} N s/m, "
        f"k {got['k_N_per_m']:.1f} N/m")
    return values


def ablation_off_rmse(ov: dict) -> float:
    rows = ex.ablation(quick=True, overrides=ov).data["rows"]
    return next(r["rmse_m"] for r in rows if not r["force_to_current"])


def fit_asymmetry(ov: dict, tmp: Path) -> float:
    lo, hi = 0.01, 0.25
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        if ablation_off_rmse({**ov, "coil.force_table": table_path(mid, tmp)}) < ex.PAPER["ablation_rmse_m"][False]:
            lo = mid
        else:
            hi = mid
    return round(0.5 * (lo + hi), 5)


def _table1_rows(ov: dict, rows: list[tuple[float, float]], quick: bool) -> list[tuple[str, float, float]]:
    duration = 2.0 if quick else 5.0
    configs = [Scenario(Sine(amplitude=a, frequency=f), duration, ecoil=False, kp=ex.paper_kp(f), transient_s=1.0,
                        overrides=ov) for a, f in rows]
    out = []
    for (a, f), outcome in zip(rows, sweep(configs)):
        if not outcome.ok:
            raise RuntimeError(f"table1 {a * 1e3:g} mm {f:g} Hz: {outcome.error}")
        rmse, maxe = ex.PAPER_TABLE1_COIL_ONLY_UM[(a, f)]
        tag = f"table1 {a * 1e3:g} mm {f:g} Hz coil"
        out += [(tag + " RMSE", outcome.result.rmse, rmse * 1e-6), (tag + " MAXE", outcome.result.maxe, maxe * 1e-6)]
    return out


def fit_targets(ov: dict, quick: bool = True) -> list[tuple[str, float, float]]:
    """(target, twin, paper) of the fit set."""
    out = _table1_rows(ov, FIT_ROWS, quick)
    for row in ex.resolution(quick=quick, overrides=ov).data["rows"]:
        res = row["resolution_m"] if row["resolution_m"] is not None else 400e-9  # unresolved: beyond the grid
        out.append((f"resolution {'coil+ecoil' if row['ecoil'] else 'coil'}", res, row["paper_resolution_m"]))
    for row in ex.ablation(quick=quick, overrides=ov).data["rows"]:
        tag = f"ablation force-to-current {'on' if row['force_to_current'] else 'off'}"
        out += [(tag + " RMSE", row["rmse_m"], row["paper_rmse_m"]), (tag + " MAXE", row["maxe_m"], row["paper_maxe_m"])]
    ident = ex.identify(quick=quick, overrides=ov).data
    out.append(("identification misfit (100 - fit %)", 100.0 - ident["fit_percent"], 100.0 - 93.4))
    for key, label in (("m_kg", "identified m"), ("c_N_s_per_m", "identified c"), ("k_N_per_m", "identified k")):
        out.append((label, ident[key], ident["paper"][key]))
    return out


def validation_targets(ov: dict, quick: bool = False) -> list[tuple[str, float, float]]:
    """(target, twin, paper) of the validation set: never used to choose a value."""
    out = _table1_rows(ov, VALIDATION_ROWS, quick)
    for row in ex.step(quick=quick, overrides=ov).data["rows"]:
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


def _calibrate(out_dir: Path, tmp: Path, log: Callable[[str], None]) -> dict:
    start = time.monotonic()
    say = lambda msg: log(f"[{time.monotonic() - start:6.1f} s] {msg}")  # noqa: E731
    ov = {"control.derivative_filter_per_s": 150.0, "mechanics.wire_hysteresis_N": 0.0,
          "disturbances.d3.level": 0.0, "disturbances.d5.level": 0.0,
          "coil.force_table": table_path(0.08, tmp)}
    ov.update(identification_fit(ov, say))
    gap = fit_asymmetry(ov, tmp)
    ov["coil.force_table"] = table_path(gap, tmp)
    say(f"asymmetry: half-gap {gap:.4f}")
    best = None
    for n in N_GRID:
        for hyst in HYSTERESIS_GRID:
            trial = {**ov, "control.derivative_filter_per_s": n, "mechanics.wire_hysteresis_N": hyst}
            c = cost(fit_targets(trial))
            say(f"N = {n:g} 1/s, wire hysteresis {hyst * 1e3:g} mN: fit cost {c:.4f}")
            if best is None or c < best[0]:
                best = (c, n, hyst)
    ov["control.derivative_filter_per_s"], ov["mechanics.wire_hysteresis_N"] = best[1], best[2]
    gap = fit_asymmetry(ov, tmp)
    ov["coil.force_table"] = table_path(gap, tmp)
    say(f"final: N = {best[1]:g} 1/s, hysteresis {best[2] * 1e3:g} mN, half-gap {gap:.4f}")

    table = _table(gap)
    table.to_csv(out_dir / "force_constant.csv", header_comment=(
        "Force constant of the voice coil (docs/design.md, D7): push/pull mirror images about a common curve\n"
        f"averaging {PAPER.control.average_N_per_A:g} N/A over +-5 mm (Sec. 3.2), 3 % end droop, half-gap {gap:.5f} "
        "x average x (1 + 0.4 x/5mm);\n"
        "the half-gap is calibrated by `twin calibrate` on the ablation's 3.775 um (Sec. 3.2).\n"
        "The controller holds this table; the plant's force is it times (1 + disturbances.d4.offset).\n"
        "Replace with a measured table of the same columns."))
    written = {k: v for k, v in ov.items() if k != "coil.force_table"}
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
    final_ov = {**written, "coil.force_table": str(out_dir / "force_constant.csv")}
    fit = fit_targets(final_ov, quick=False)
    validation = validation_targets(final_ov, quick=False)
    at_bounds = [key for key, value in written.items() if key in BOUNDS and value in BOUNDS[key]]

    def rows(targets):
        return [{"target": name, "twin": t, "paper": p, "ratio": t / p} for name, t, p in targets]

    report = {"values": written, "half_gap_fraction": gap, "bounds": BOUNDS, "at_bounds": at_bounds,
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
