"""System identification (Sec. 4.1, Fig. 8): an open-loop 0.1 N log-chirp force sweep through DAC1, the fitted
m (kg), c (N s/m), k (N/m) and the Bode plot of position over force. Fit set (the calibration's wires and
damping are taken on its k and c).
"""
from __future__ import annotations

import numpy as np

from twin.experiments.catalog import FITTED, Context, Experiment, register
from twin.experiments.panels import finish
from twin.experiments.result import ExperimentResult
from twin.experiments.sections import table
from twin.params import TwinParams
from twin.sim.api import Twin
from twin.studies.identification import fit_mass_spring_damper, frequency_response, log_chirp
from twin.viz.plots import new_figure

OPEN_LOOP = "it runs open loop (a force sweep through DAC1): no controller gain acts"
SWEEP_N = 0.1  # Sec. 4.1


def paper_identified() -> dict[str, float]:
    """The paper's identified m, c, k (Sec. 4.1): the controller's model as the parameter set carries it."""
    c = TwinParams().control
    return {"m_kg": c.model_mass_kg, "c_N_s_per_m": c.model_damping_N_s_per_m, "k_N_per_m": c.model_stiffness_N_per_m}


def run(context: Context) -> ExperimentResult:
    twin = Twin(**dict(context.overrides))
    f0, f1, duration = (1.0, 100.0, 10.0) if context.quick else (0.1, 100.0, 100.0)
    ts = twin.params.control.sample_time_s
    t = np.arange(int(round(duration / ts))) * ts
    force = log_chirp(t, f0, f1, duration, SWEEP_N)
    # Sec. 4.1's model i k_f = m x'' + c x' + k x has one force constant: the sweep is applied as i = F / 13.5 N/A
    current = force / twin.params.control.average_N_per_A
    trace, _ = twin.run_open_loop(current, duration=duration, seed=context.seed, progress=context.progress)
    fit = fit_mass_spring_damper(force, trace.measured_m, ts, f0, f1)
    freqs, h = frequency_response(force, trace.measured_m, ts, f0, f1)
    model = fit.response(freqs)
    paper = paper_identified()
    data = {"m_kg": fit.mass_kg, "c_N_s_per_m": fit.damping_N_s_per_m, "k_N_per_m": fit.stiffness_N_per_m,
            "natural_frequency_hz": fit.natural_frequency_hz, "fit_percent": fit.fit_percent,
            "sweep": {"amplitude_N": SWEEP_N, "f0_hz": f0, "f1_hz": f1, "duration_s": duration},
            "transfer_function": {"b0": 1 / fit.mass_kg, "a1": fit.damping_N_s_per_m / fit.mass_kg,
                                  "a0": fit.stiffness_N_per_m / fit.mass_kg},
            "paper": {**paper, "natural_frequency_hz": 22.45, "fit_percent": 93.4,
                      "eq5": {"b0": 11.76, "a1": 108.7, "a0": 18720.0}},
            "eq5_note": (f"Eq. 5's a0 = 18720 1/s^2 is not k/m = {paper['k_N_per_m']:g}/{paper['m_kg']:g} = "
                         f"{paper['k_N_per_m'] / paper['m_kg']:.0f} 1/s^2 (21.8 vs 22.45 Hz); "
                         "the twin uses the identified m, c, k (docs/design.md, D6)"),
            "bode": {"frequency_hz": freqs.tolist(),
                     "twin_magnitude_m_per_N": np.abs(h).tolist(),
                     "twin_phase_deg": np.degrees(np.unwrap(np.angle(h))).tolist(),
                     "fit_magnitude_m_per_N": np.abs(model).tolist(),
                     "fit_phase_deg": np.degrees(np.unwrap(np.angle(model))).tolist()}}
    return ExperimentResult("identify", data)


def summary_lines(result: ExperimentResult) -> list[str]:
    d, p = result.data, result.data["paper"]
    return [f"m = {d['m_kg']:.4f} kg, c = {d['c_N_s_per_m']:.3f} N s/m, k = {d['k_N_per_m']:.1f} N/m, "
            f"fn = {d['natural_frequency_hz']:.2f} Hz, fit {d['fit_percent']:.1f} % (paper: {p['m_kg']:g}, "
            f"{p['c_N_s_per_m']:g}, {p['k_N_per_m']:g}, {p['natural_frequency_hz']:g} Hz, {p['fit_percent']:g} %)",
            d["eq5_note"]]


def render(d: dict) -> list[str]:
    p, tf = d["paper"], d["transfer_function"]
    keys = [("m_kg", "m (kg)"), ("c_N_s_per_m", "c (N s/m)"), ("k_N_per_m", "k (N/m)"),
            ("natural_frequency_hz", "natural frequency (Hz)"), ("fit_percent", "fit (%)")]
    return table(["quantity", "twin", "paper", "ratio", "set"],
                 [[label, f"{d[k]:.4g}", f"{p[k]:g}", f"{d[k] / p[k]:.3f}", FITTED] for k, label in keys]) + [
        "The plant is not the identified model (head 0.089 kg and the intermediate stage on the flexures' measured "
        "1652.5 N/m, with wires, and the measured force table; docs/design.md, D11): this is the paper's "
        "identification run on it. Its m is the plant's effective mass (the head plus a quarter of the "
        "intermediate stage); the paper's 0.085 kg, which the controller keeps, is below its own actual 0.089 kg.",
        "",
        f"Twin TF = {tf['b0']:.2f} / (s^2 + {tf['a1']:.1f} s + {tf['a0']:.0f}); paper Eq. 5 = 11.76 / "
        f"(s^2 + 108.7 s + 18720). {d['eq5_note']}.", "",
        "The twin's points are the sampled response (encoder over commanded force), so they carry the zero-order "
        "hold's half-sample delay (18 deg at 100 Hz) and the second mode's approach; the curve is the fitted "
        "continuous m, c, k.", "", "![Bode](fig8_bode.png)", ""]


def draw(result: ExperimentResult, status: str | None = None) -> dict[str, object]:
    """Fig. 8: the twin's sampled response, the fitted m, c, k and the paper's Eq. 5."""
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
    finish(fig, "Fig. 8: position / force", caption)
    return {"fig8_bode": fig}


EXPERIMENT = register(Experiment(
    "identify", "System identification: open-loop 0.1 N force sweep, fitted m, c, k and Bode plot (Sec. 4.1, Fig. 8)",
    run, order=10, title="System identification (Sec. 4.1, Fig. 8)", render=render, draw=draw,
    summary_lines=summary_lines,
    fixed={f"control.{k}": OPEN_LOOP for k in ("kp", "ki", "kd", "derivative_filter_per_s", "pid_form", "ecoil_kp",
                                               "ecoil_ki", "feedforward_scheme", "force_to_current")},
    role=lambda row: FITTED))
