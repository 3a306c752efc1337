"""Loop analysis measured on the twin, as a commissioning engineer measures the real stage (``twin analyze loop``).

While the loop holds the stage at r = 0, a periodic multisine force d (Schroeder phases, every 1 Hz line from
1 Hz to the last line below the Nyquist frequency, 499 Hz at 1 kHz: the whole band the sampled loop has, so
that no margin is missed past the flexures' modes; amplitudes ~ 1 + 30 Hz / f so that the plant input stays above the quantization noise
where the loop gain is high, 0.1 N rms) joins the main coil's force at the plant input (``StageController``'s
``excitation_N``). The controller output u (F_cmd + F_e, computed from the encoder counts) and the plant input
v = u + d are what the card knows; no MuJoCo truth is read. With d as the reference signal, scipy.signal's
cross-spectral densities (``csd``, one excitation period per segment, rectangular window: no leakage on the
period's lines) give
  S = H_dv = v/d,   T = -H_du = -u/d,   L = -H_du / H_dv,
after one second of settling. The analytic discrete loop of the controller's model (``controllers.loop_model``)
goes on the same figure. Margins (of either): phase margin at |L| = 1, gain margin at phase -180 deg, modulus
margin = peak |S| (``sensitivity_peak``), and ``bandwidth_hz`` = the first frequency where |S| reaches
1/sqrt(2) (the -3 dB disturbance-rejection band).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import csd

from controllers import StageController
from controllers.loop_model import LoopModel
from twin.viz.plots import save_figure

FIRST_LINE_HZ = 1  # excited lines, 1 Hz apart (the 1 s period's grid), from here up to the last below Nyquist
EXCITATION_RMS_N = 0.1  # assumed: moves the stage by ~1 um, 100 encoder counts, far inside the stroke
LOW_FREQUENCY_BOOST_HZ = 30.0  # line amplitude ~ 1 + 30 Hz / f: the loop rejects low lines by |1 + L| ~ 30 dB at 1 Hz
SETTLE_S = 1.0


def excited_lines(period_samples: int) -> np.ndarray:
    """The excited line numbers of a ``period_samples`` period: ``FIRST_LINE_HZ`` up to the last below Nyquist."""
    return np.arange(FIRST_LINE_HZ, (period_samples + 1) // 2)


def multisine(n: int, sample_time_s: float, period_samples: int) -> np.ndarray:
    """Schroeder-phased multisine (N) on the ``excited_lines`` of a ``period_samples`` period, ``n`` samples."""
    lines = excited_lines(period_samples)
    phases = -math.pi * lines * (lines - 1) / len(lines)
    t = np.arange(n) * sample_time_s
    f0 = 1.0 / (period_samples * sample_time_s)
    shape = 1.0 + LOW_FREQUENCY_BOOST_HZ / (f0 * lines)
    amp = EXCITATION_RMS_N * shape / math.sqrt(0.5 * np.sum(shape ** 2))
    return np.sin(2 * math.pi * f0 * np.multiply.outer(t, lines) + phases) @ amp


@dataclass
class ExcitedController:
    """``StageController`` with a per-sample force added at the plant input (a ``controllers.Controller``)."""

    inner: StageController
    excitation_N: np.ndarray
    last: Any = field(default=None, init=False)
    _k: int = field(default=0, init=False)

    def reset(self) -> None:
        self.inner.reset()
        self._k = 0

    def step(self, encoder_count: int, reference_m: float, next_reference_m: float | None = None) -> tuple[int, int]:
        d = float(self.excitation_N[min(self._k, len(self.excitation_N) - 1)])
        self._k += 1
        codes = self.inner.step(encoder_count, reference_m, next_reference_m, excitation_N=d)
        self.last = self.inner.last
        return codes


def margins(frequency_hz: np.ndarray, open_loop: np.ndarray) -> dict[str, float | None]:
    """Phase margin (deg), gain margin (dB), peak |S| and the -3 dB sensitivity bandwidth (Hz) of L(f)."""
    mag = np.abs(open_loop)
    phase = np.degrees(np.unwrap(np.angle(open_loop)))
    s = np.abs(1.0 / (1.0 + open_loop))
    pm, gm = None, None
    for i in np.flatnonzero(np.diff(np.sign(mag - 1.0))):
        w = (1.0 - mag[i]) / (mag[i + 1] - mag[i])
        ph = phase[i] + w * (phase[i + 1] - phase[i])
        margin = (ph + 360.0) % 360.0 - 180.0  # 180 deg + phase, brought into [-180, 180)
        pm = margin if pm is None else min(pm, margin)
    wrapped = (phase + 180.0) % 360.0 - 180.0  # -180 deg crossings of the wrapped phase
    for i in np.flatnonzero((np.abs(np.diff(wrapped)) > 180.0) & (mag[:-1] < 1.0)):  # crossings past crossover
        g = -20 * math.log10(0.5 * (mag[i] + mag[i + 1]))
        gm = g if gm is None else min(gm, g)
    above = np.flatnonzero(s >= 1 / math.sqrt(2))
    return {"phase_margin_deg": pm, "gain_margin_db": gm, "sensitivity_peak": float(s.max()),
            "bandwidth_hz": float(frequency_hz[above[0]]) if above.size else None}


def _max_deviation_db(ratio: np.ndarray) -> float:
    return float(np.max(np.abs(20 * np.log10(np.abs(ratio))))) if ratio.size else 0.0


def _max_deviation_deg(ratio: np.ndarray) -> float:
    return float(np.max(np.abs(np.degrees(np.angle(ratio))))) if ratio.size else 0.0


def analyze_loop(twin, *, kp: float | None = None, ecoil: bool = True, quick: bool = False,
                 seed: int = 0) -> dict[str, Any]:
    """Measure L, S, T on ``twin`` (a ``twin.sim.api.Twin``) and compare with the analytic loop; JSON-ready."""
    from twin.sim.trajectories import Sine
    ts = twin.params.control.sample_time_s
    period = int(round(1.0 / ts))
    periods = 10 if quick else 30
    n = int(round(SETTLE_S / ts)) + periods * period
    d = multisine(n, ts, period)
    config = (twin if kp is None else twin.variant((("control.kp", kp),))).controller_config(ecoil=ecoil)
    controller = ExcitedController(StageController(config, twin.controller_table), d)
    result = twin.run(Sine(amplitude=0.0, frequency=1.0), duration=n * ts, controller=controller, seed=seed,
                      transient_s=SETTLE_S)
    tr = result.trace
    keep = slice(int(round(SETTLE_S / ts)), n)
    u = (tr.force_command_N + tr.force_ecoil_N)[keep]
    v = u + d[keep]
    fs = 1.0 / ts
    f, p_dd = csd(d[keep], d[keep], fs=fs, window="boxcar", nperseg=period, noverlap=0, detrend=False)
    _, p_du = csd(d[keep], u, fs=fs, window="boxcar", nperseg=period, noverlap=0, detrend=False)
    _, p_dv = csd(d[keep], v, fs=fs, window="boxcar", nperseg=period, noverlap=0, detrend=False)
    band = excited_lines(period)[[0, -1]] / (period * ts)
    lines = (f >= band[0] - 1e-9) & (f <= band[1] + 1e-9)
    f = f[lines]
    h_du, h_dv = (p_du / p_dd)[lines], (p_dv / p_dd)[lines]
    measured = {"open_loop": -h_du / h_dv, "sensitivity": h_dv, "complementary": -h_du}
    model = LoopModel.of(config)
    fine = np.logspace(math.log10(band[0]), math.log10(0.5 * fs * 0.999), 4000)
    analytic = {k: model.response(k, f) for k in measured}

    def arrays(prefix: str, values: dict[str, np.ndarray]) -> dict[str, list[float]]:
        out = {}
        for k, h in values.items():
            out[f"{prefix}{k}_magnitude_db"] = (20 * np.log10(np.abs(h))).tolist()
            out[f"{prefix}{k}_phase_deg"] = np.degrees(np.unwrap(np.angle(h))).tolist()
        return out

    ratio = measured["open_loop"] / analytic["open_loop"]
    below = f < 100.0
    # where |L| is within 20 dB of 1, the band that sets the margins; far below crossover |S| is tiny, so v is
    # mostly the DACs' quantization and L = -u/v is measured badly there (the e-coil's PI raises |L| most)
    crossover = np.abs(20 * np.log10(np.abs(analytic["open_loop"]))) <= 20.0
    return {"kp": config.pid.kp, "ecoil": ecoil, **margins(f, measured["open_loop"]),
            "analytic": margins(fine, model.response("open_loop", fine)),
            "excitation": {"kind": "Schroeder multisine at the plant input", "rms_N": EXCITATION_RMS_N,
                           "lines_hz": band.tolist(), "periods": periods, "settle_s": SETTLE_S},
            "below_100hz_max_deviation_db": _max_deviation_db(ratio[below]),
            "below_100hz_max_deviation_deg": _max_deviation_deg(ratio[below]),
            "crossover_band_max_deviation_db": _max_deviation_db(ratio[crossover]),
            "crossover_band_max_deviation_deg": _max_deviation_deg(ratio[crossover]),
            "frequencies_hz": f.tolist(), **arrays("", measured), **arrays("analytic_", analytic)}


def write_loop_figure(data: dict[str, Any], path: Path) -> None:
    """Bode (L, S, T) and Nyquist (L) of the measured points and the analytic loop, as PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    f = np.array(data["frequencies_hz"])
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(14, 4.2))
    for key, color in (("open_loop", "C0"), ("sensitivity", "C1"), ("complementary", "C2")):
        a1.semilogx(f, data[f"{key}_magnitude_db"], "o", ms=2.5, color=color, label=f"{key} (twin)")
        a1.semilogx(f, data[f"analytic_{key}_magnitude_db"], "-", color=color, lw=1, label=f"{key} (model)")
    a1.set_xlabel("frequency (Hz)")
    a1.set_ylabel("magnitude (dB)")
    a1.legend(fontsize=7)
    a2.semilogx(f, data["open_loop_phase_deg"], "o", ms=2.5, label="L (twin)")
    a2.semilogx(f, data["analytic_open_loop_phase_deg"], "-", lw=1, label="L (model)")
    a2.set_xlabel("frequency (Hz)")
    a2.set_ylabel("phase of L (deg)")
    a2.legend(fontsize=7)
    for prefix, style in (("", "o"), ("analytic_", "-")):
        mag = 10 ** (np.array(data[f"{prefix}open_loop_magnitude_db"]) / 20)
        ph = np.radians(data[f"{prefix}open_loop_phase_deg"])
        a3.plot(mag * np.cos(ph), mag * np.sin(ph), style, ms=2.5, lw=1,
                label="L (twin)" if not prefix else "L (model)")
    a3.plot([-1], [0], "r+", ms=10)
    a3.set_xlim(-4, 2)
    a3.set_ylim(-4, 2)
    a3.set_aspect("equal")
    a3.set_title("Nyquist", fontsize=9)
    a3.legend(fontsize=7)
    fig.suptitle(f"loop at the plant input: Kp {data['kp']:g}, e-coil {'on' if data['ecoil'] else 'off'}")
    save_figure(fig, path)
    plt.close(fig)


def summary_line(data: dict[str, Any]) -> str:
    """``twin analyze loop``'s text: the measured margins, the analytic loop's, and their deviation below 100 Hz."""
    fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
    a = data["analytic"]
    return (f"Kp {data['kp']:g}, e-coil {'on' if data['ecoil'] else 'off'}: phase margin "
            f"{fmt(data['phase_margin_deg'], '.1f')} deg, gain margin {fmt(data['gain_margin_db'], '.1f')} dB, "
            f"peak |S| {data['sensitivity_peak']:.2f}, bandwidth {fmt(data['bandwidth_hz'], '.0f')} Hz (model: "
            f"{fmt(a['phase_margin_deg'], '.1f')} deg, {fmt(a['gain_margin_db'], '.1f')} dB, {a['sensitivity_peak']:.2f}, "
            f"{fmt(a['bandwidth_hz'], '.0f')} Hz), measured on {data['excitation']['lines_hz'][0]:g}-"
            f"{data['excitation']['lines_hz'][1]:g} Hz; twin vs model within "
            f"{data['crossover_band_max_deviation_db']:.2f} dB / {data['crossover_band_max_deviation_deg']:.1f} deg "
            f"where |L| is within 20 dB of 1, {data['below_100hz_max_deviation_db']:.2f} dB / "
            f"{data['below_100hz_max_deviation_deg']:.1f} deg below 100 Hz")
