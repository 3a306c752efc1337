"""The coil's heat over a long run (Sec. 1, 2.2; 11.9 ohm at 20 C, Sec. 3.1): a 5 mm hold and Table 1's 5 mm 1 Hz
sine for 10-30 min (``--minutes``), the winding, bobbin/head and motor-case temperatures (C), R(T) of copper
(ohm), Kf(T) of the magnets (at the case's temperature), the drive's voltage headroom (V) and the tracking error
(m), with the paper's controller (Kf of 20 C) and with one that scales its Kf by its own chain's estimate.

How it is simulated, and why that equals a sample-by-sample run: the chain's time constants (2 s, 110 s, 570 s
with the assumed conductances) are far above the loop's (ms to the sine's 1 s period), so (1) the chain is
integrated alone, exactly per 1 s step (``controllers.thermal``), heated by the Joule power the loop draws at
the present temperature, P(T) = <i^2>_20 (Kf_20 / Kf(T))^2 R_20 (1 + alpha_R dT_winding): the loop supplies the
force the motion needs whatever Kf is, so its mean-square current scales with 1 / Kf^2; <i^2>_20 is measured on
the loop at 20 C. The per-sample power's ripple (the sine's i^2 at 2 Hz) moves the winding by at most
P / (C_winding 4 pi f), reported as ``ripple_bound_K``. (2) At representative instants the loop runs a 3 s window
(2 s with --quick) with the plant's R and Kf at that instant's temperatures (``coil.resistance_ohm``,
``disturbances.d4.offset``) and the controller's Kf scale from its estimate (``control.force_constant_scale``),
over code phases. A 30 min hold costs its windows (seconds), not 30 minutes of loop.
"""
from __future__ import annotations

import math

import numpy as np

from controllers.errors import ConfigError
from controllers.thermal import ThermalChain
from twin.experiments.catalog import PREDICTED, Context, Experiment, Option, register
from twin.experiments.panels import finish
from twin.experiments.phases import code_phase_offsets, median_range, phase_label, pooled_range, run_all
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import nm, table
from twin.experiments.table1 import paper_kp
from twin.params import TwinParams
from twin.sim.scenario import Scenario
from twin.sim.trajectories import Sine, Step
from twin.viz.plots import new_figure

INSTANTS_MIN = (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0)  # then every 30 min: the slowest time constant is ~10 min
MINUTES, QUICK_MINUTES, MAX_MINUTES = 30, 10, 366 * 24 * 60
THERMAL_STEP_S = 1.0
PHASES, QUICK_PHASES = 4, 2
WALL_S_PER_SIMULATED_S = 0.14  # the loop's cost on one core of the 2-core machine the timings were taken on
CONFIRM_ABOVE_S = 3600.0
MOTIONS = ("5 mm hold", "5 mm 1 Hz sine")


def instants_min(minutes: float) -> list[float]:
    extra = np.arange(60.0, minutes + 1e-9, 30.0).tolist()
    return [t for t in INSTANTS_MIN if t <= minutes] + extra + ([] if minutes in INSTANTS_MIN or minutes in extra
                                                                 else [float(minutes)])


def estimated_wall_s(minutes: float, quick: bool, workers: int | None) -> float:
    """The study's wall time (s): its loop windows at the measured cost, shared by ``workers`` processes."""
    runs = len(instants_min(minutes)) * len(MOTIONS) * 2 * (QUICK_PHASES if quick else PHASES)
    return runs * (2.0 if quick else 3.0) * WALL_S_PER_SIMULATED_S / (workers or 2)


def check_minutes(minutes: int, quick: bool, workers: int | None, yes: bool) -> float:
    if isinstance(minutes, bool) or not isinstance(minutes, (int, float)) or not 1 <= minutes <= MAX_MINUTES:
        raise ConfigError(f"coil-heating: --minutes must be in [1, {MAX_MINUTES}] (a year), got {minutes!r}")
    wall = estimated_wall_s(minutes, quick, workers)
    if wall > CONFIRM_ABOVE_S and not yes:
        raise ConfigError(f"coil-heating: {minutes:g} simulated minutes would take about {wall / 3600:.1f} h of wall "
                          f"time ({len(instants_min(minutes))} instants); give --yes to run it, or fewer --minutes")
    return float(minutes)


def motion(name: str, offset: float):
    """The trajectory of a motion, shortened by a code phase's offset (m)."""
    if name == MOTIONS[0]:
        return Step(height=Step().height - offset)  # the paper's 5 mm ramp at 0.0625 m/s, then the hold
    return Sine(amplitude=5e-3 - offset, frequency=1.0)


def integrate(p: TwinParams, mean_square_A2: float, minutes: float) -> dict[str, np.ndarray]:
    """The chain heated by the loop's Joule power at its present temperature, per ``THERMAL_STEP_S`` (module doc):
    times (s), node temperatures (C, rows winding/head/case), R (ohm) and the plant's Kf over Kf_20."""
    th = p.thermal
    chain = ThermalChain(th.capacities_J_per_K, th.conductances_W_per_K)
    n = int(round(minutes * 60 / THERMAL_STEP_S))
    rises = np.zeros((3, n + 1))
    for k in range(n):
        w, _, case = rises[:, k]
        power = mean_square_A2 / (1 + th.force_constant_per_K * case) ** 2 * p.coil.resistance_ohm * (
            1 + th.resistance_per_K * w)
        rises[:, k + 1] = chain.step(power, THERMAL_STEP_S)
    return {"t_s": np.arange(n + 1) * THERMAL_STEP_S, "temperatures_C": th.ambient_C + rises,
            "resistance_ohm": p.coil.resistance_ohm * (1 + th.resistance_per_K * rises[0]),
            "kf_scale": 1 + th.force_constant_per_K * rises[2], "chain": chain}


def steady_rise_K(p: TwinParams, mean_square_A2: float) -> float:
    """The winding's final rise (K): the fixed point of rise = P(rise) x sum(1/G) (module doc), or inf if the
    Joule power outgrows the conductance (a thermal runaway)."""
    th, total = p.thermal, sum(1 / g for g in p.thermal.conductances_W_per_K)
    case_share = (1 / th.case_to_ambient_W_per_K) / total
    rise = 0.0
    for _ in range(200):
        power = mean_square_A2 / (1 + th.force_constant_per_K * case_share * rise) ** 2 * p.coil.resistance_ohm * (
            1 + th.resistance_per_K * rise)
        new = power * total
        if new > 1e4:
            return math.inf
        if abs(new - rise) < 1e-9:
            break
        rise = new
    return rise


def run(context: Context, *, minutes: int | None = None, yes: bool = False) -> ExperimentResult:
    minutes = check_minutes(minutes if minutes is not None else (QUICK_MINUTES if context.quick else MINUTES),
                            context.quick, context.workers, yes)
    p = TwinParams.default().with_overrides(dict(context.overrides))
    duration = 2.0 if context.quick else 3.0
    ov = dict(context.overrides)
    count = QUICK_PHASES if context.quick else PHASES
    offsets = code_phase_offsets(context.quick, ov, count)

    def window(name: str, extra: dict, label: str) -> list[Scenario]:
        return [Scenario(motion(name, off), duration, ecoil=True, seed=context.seed, kp=paper_kp(1.0), transient_s=1.0,
                         overrides=tuple(sorted({**ov, **extra}.items())), label=phase_label(label, j))
                for j, off in enumerate(offsets)]

    # the loop at 20 C: each motion's mean-square coil current (A^2) and its commanded one (the estimate's input)
    cold = {name: [o.result for o in run_all(window(name, {}, f"{name} 20 C"), context)] for name in MOTIONS}
    heat = {}
    for name, runs in cold.items():
        inside = [r.trace.t_s >= 1.0 for r in runs]
        heat[name] = {"mean_square_A2": float(np.mean([np.mean(r.trace.current_A[w] ** 2) for r, w in zip(runs, inside)])),
                      "command_mean_square_A2": float(np.mean([np.mean(r.trace.current_command_A[w] ** 2)
                                                               for r, w in zip(runs, inside)]))}
    thermal = {name: integrate(p, h["mean_square_A2"], minutes) for name, h in heat.items()}
    estimate = {name: integrate(p, h["command_mean_square_A2"], minutes) for name, h in heat.items()}
    times = instants_min(minutes)
    cases, configs = [], []
    for name in MOTIONS:
        for t_min in times:
            k = int(round(t_min * 60 / THERMAL_STEP_S))
            truth, est = thermal[name], estimate[name]
            plant = {"coil.resistance_ohm": float(truth["resistance_ohm"][k]),
                     "disturbances.d4.offset": float(truth["kf_scale"][k] - 1)}
            for compensated in (False, True):
                extra = {**plant, **({"control.force_constant_scale": float(est["kf_scale"][k])} if compensated else {})}
                cases.append((name, t_min, compensated, k))
                configs += window(name, extra, f"{name} {t_min:g} min {'compensated' if compensated else '20 C Kf'}")
    outcomes = run_all(configs, context)
    rows = []
    for i, (name, t_min, compensated, k) in enumerate(cases):
        runs = [o.result for o in outcomes[i * count:(i + 1) * count]]
        truth = thermal[name]
        rmse, rmse_range = pooled_range([r.rmse for r in runs])
        maxe, maxe_range = median_range([r.maxe for r in runs])
        rows.append({"motion": name, "minutes": t_min, "compensated": compensated,
                     "winding_C": float(truth["temperatures_C"][0, k]), "head_C": float(truth["temperatures_C"][1, k]),
                     "case_C": float(truth["temperatures_C"][2, k]),
                     "estimated_winding_C": float(estimate[name]["temperatures_C"][0, k]),
                     "resistance_ohm": float(truth["resistance_ohm"][k]), "kf_scale": float(truth["kf_scale"][k]),
                     "rmse_m": rmse, "rmse_range_m": rmse_range, "maxe_m": maxe, "maxe_range_m": maxe_range,
                     "headroom_V": min(headroom_V(p, r, float(truth["resistance_ohm"][k]),
                                                  float(truth["kf_scale"][k])) for r in runs)})
    hold = heat[MOTIONS[0]]["mean_square_A2"]
    chain = thermal[MOTIONS[0]]["chain"]
    result = ExperimentResult("coil-heating", {
        "rows": rows, "minutes": minutes, "code_phases": count, "window_s": duration,
        "coil_resistance_20C_ohm": p.coil.resistance_ohm, "hold_current_A": math.sqrt(hold),
        "hold_power_W": hold * p.coil.resistance_ohm,
        "sine_power_W": heat[MOTIONS[1]]["mean_square_A2"] * p.coil.resistance_ohm,
        "chain_time_constants_s": chain.time_constants_s.tolist(),
        "motions": {name: motion_summary(p, thermal[name], heat[name]["mean_square_A2"]) for name in MOTIONS},
        "ripple_bound_K": heat[MOTIONS[1]]["mean_square_A2"] * p.coil.resistance_ohm
        / (p.thermal.winding_J_per_K * 4 * math.pi * 1.0),
        "curves": {name: {"t_s": thermal[name]["t_s"][::10].tolist(),
                          "temperatures_C": thermal[name]["temperatures_C"][:, ::10].tolist(),
                          "estimated_winding_C": estimate[name]["temperatures_C"][0, ::10].tolist()}
                   for name in MOTIONS}})
    return result


def motion_summary(p: TwinParams, curve: dict, mean_square_A2: float) -> dict:
    """Final temperatures (C), the steady winding rise (K) and the winding's 63 % time (s) of one motion."""
    winding = curve["temperatures_C"][0] - p.thermal.ambient_C
    steady = steady_rise_K(p, mean_square_A2)
    reached = np.flatnonzero(winding >= (1 - math.exp(-1)) * steady) if math.isfinite(steady) else []
    return {"final_winding_C": float(curve["temperatures_C"][0, -1]), "final_head_C": float(curve["temperatures_C"][1, -1]),
            "final_case_C": float(curve["temperatures_C"][2, -1]), "steady_winding_rise_K": steady,
            "time_constant_s": float(curve["t_s"][reached[0]]) if len(reached) else None,
            "final_resistance_ohm": float(curve["resistance_ohm"][-1]), "final_kf_scale": float(curve["kf_scale"][-1])}


def headroom_V(p: TwinParams, run, resistance_ohm: float, kf_scale: float) -> float:
    """The drive's compliance less the largest coil voltage R i + Kf v of the run's window (V; inductance left out:
    1 mH x 2 pi 1 Hz x 1 A = 7 mV)."""
    tr = run.trace
    inside = tr.t_s >= 1.0
    velocity = np.gradient(tr.true_position_m, tr.t_s)
    volts = resistance_ohm * tr.current_A + p.control.average_N_per_A * kf_scale * velocity
    return float(p.drive.compliance_voltage_V - np.max(np.abs(volts[inside])))


def render(d: dict) -> list[str]:
    hold, sine = (d["motions"][m] for m in MOTIONS)
    last = max(r["minutes"] for r in d["rows"])
    by = {(r["motion"], r["minutes"], r["compensated"]): r for r in d["rows"]}
    change = {m: (by[(m, last, False)], by[(m, last, True)], by[(m, 0.0, False)]) for m in MOTIONS}
    tau = hold["time_constant_s"]
    lines = [f"Answer: holding 5 mm takes {d['hold_current_A']:.3g} A, {d['hold_power_W']:.2f} W at 20 C; after "
             f"{d['minutes']:g} min the winding reaches {hold['final_winding_C']:.1f} C (steady rise "
             f"{hold['steady_winding_rise_K']:.1f} K, 63 % after {'—' if tau is None else f'{tau / 60:.1f} min'}; "
             f"R {hold['final_resistance_ohm']:.2f} ohm, Kf x {hold['final_kf_scale']:.4f}), the 1 Hz sine's "
             f"{sine['final_winding_C']:.1f} C. Tracking after {last:g} min against 20 C: "
             + "; ".join(f"{m} RMSE {nm(c[2]['rmse_m'])} -> {nm(c[0]['rmse_m'])} nm (range "
                         f"{nm(c[0]['rmse_range_m'][0])}-{nm(c[0]['rmse_range_m'][1])}), compensated {nm(c[1]['rmse_m'])} nm"
                         for m, c in change.items())
             + f". Assumed conductances (docs/design.md, D18); the chain's time constants "
             f"{', '.join(f'{t:.0f}' for t in d['chain_time_constants_s'])} s. Predicted.", ""]
    return lines + table(
        ["motion", "t (min)", "Kf", "winding (C)", "estimate (C)", "case (C)", "R (ohm)", "Kf / Kf_20", "RMSE (nm)",
         "range", "MAXE (nm)", "headroom (V)"],
        [[r["motion"], f"{r['minutes']:g}", "estimated" if r["compensated"] else "20 C", f"{r['winding_C']:.1f}",
          f"{r['estimated_winding_C']:.1f}", f"{r['case_C']:.1f}", f"{r['resistance_ohm']:.2f}", f"{r['kf_scale']:.4f}",
          nm(r["rmse_m"]), "-".join(nm(v) for v in r["rmse_range_m"]), nm(r["maxe_m"]), f"{r['headroom_V']:.1f}"]
         for r in d["rows"]]) + [
        f"The chain is integrated per {THERMAL_STEP_S:g} s under the loop's Joule power at its temperature; at each "
        f"instant the loop runs {d['window_s']:g} s at that temperature over {d['code_phases']} code phases "
        f"(module docstring); the sine's per-sample heat ripple moves the winding by < {d['ripple_bound_K']:.3f} K.",
        "", "![coil heating](fig_coil_heating.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """Temperatures over the run (the controller's estimate dashed), R and Kf, and the tracking RMSE at the instants
    with the 20 C Kf and with the compensation."""
    d = result.data
    fig = new_figure((11, 8))
    temps, props, track = fig.subplots(3, 1, sharex=True)
    for i, name in enumerate(MOTIONS):
        c = d["curves"][name]
        t = np.array(c["t_s"]) / 60
        for node, (label, ls) in enumerate((("winding", "-"), ("bobbin/head", "-."), ("case", ":"))):
            temps.plot(t, c["temperatures_C"][node], ls, color=f"C{i}", label=f"{name}: {label}")
        temps.plot(t, c["estimated_winding_C"], "--", color="k", lw=0.7, label="controller's estimate" if i else None)
        rows = [r for r in d["rows"] if r["motion"] == name and not r["compensated"]]
        props.plot([r["minutes"] for r in rows], [r["resistance_ohm"] for r in rows], "o-", color=f"C{i}",
                   label=f"{name}: R (ohm)")
        for comp, marker in ((False, "o-"), (True, "s--")):
            rows = [r for r in d["rows"] if r["motion"] == name and r["compensated"] == comp]
            track.plot([r["minutes"] for r in rows], [r["rmse_m"] * 1e9 for r in rows], marker, color=f"C{i}",
                       label=f"{name}: {'Kf compensated' if comp else 'Kf of 20 C'}")
    kf = props.twinx()
    rows = [r for r in d["rows"] if r["motion"] == MOTIONS[0] and not r["compensated"]]
    kf.plot([r["minutes"] for r in rows], [r["kf_scale"] for r in rows], "k^:", label="hold: Kf / Kf_20")
    kf.set_ylabel("Kf / Kf_20")
    kf.legend(fontsize=7, loc="lower right")
    temps.set_ylabel("temperature (C)")
    props.set_ylabel("R (ohm)")
    track.set_ylabel("RMSE (nm)")
    track.set_xlabel("time (min)")
    for ax in (temps, props, track):
        ax.legend(fontsize=7, loc="upper left", ncol=2)
    finish(fig, f"Coil heating over {d['minutes']:g} min: 5 mm hold and 5 mm 1 Hz sine (Sec. 1, 2.2, 3.1)",
           f"hold {d['hold_current_A']:.3g} A, {d['hold_power_W']:.2f} W at 20 C" + (f"; {status}" if status else ""))
    return {"fig_coil_heating": fig}


EXPERIMENT = register(Experiment(
    "coil-heating", "The coil's heat over 10-30 min: temperatures, R(T), Kf(T), headroom and tracking (Sec. 1, 2.2)",
    run, order=104, title="Design claim: the coil's heat (Sec. 1, 2.2, 3.1)", render=render, draw=draw,
    options=(Option("minutes", "count", "coil-heating: simulated minutes (default 30, 10 with --quick; at most a "
                                        "week, and runs estimated above an hour need --yes)"),
             Option("yes", "flag", "coil-heating: run even when the estimated wall time exceeds an hour")),
    fixed={"control.kp": "it uses the paper's Kp 15 (Sec. 4.2, 1 Hz)",
           "coil.resistance_ohm": "it sets R(T) at each instant", "disturbances.d4.offset": "it sets Kf(T) at each instant",
           "control.force_constant_scale": "its compensation sets the controller's Kf"},
    sweeping=True, role=lambda row: PREDICTED, design_claim=True))
