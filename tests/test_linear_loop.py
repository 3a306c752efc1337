"""The 5 and 10 Hz rows of Table 1 are the linear discrete loop's prediction, not an artefact of the simulation.

At 5 and 10 Hz the coil-only tracking error is almost a pure sinusoid at the reference frequency (MAXE/RMSE
about 1.5, as in the paper's 10 Hz row: 2.01 / 1.28). Its amplitude follows in closed form from the loop
(docs/design.md, D12):

  E / R = (g P FF - 1) / (1 + g P C)      e = y - r, at z = exp(j w Ts)

with FF and C the controller's feedforward (backward differences on the identified m, c, k) and printed-form
PID, g = 1 + d4 the plant's force constant over the controller's table (the two tables agree otherwise), and
P the sampled response of the zero-order-held force through the drive's first-order lag and the model's own
compliance J (K - w^2 M + j w C)^-1 J^T, summed over the aliases w + 2 pi n / Ts. The wires' Dahl hysteresis
enters by its describing function (a square wave of +-F_s in phase with the velocity: an equivalent damping
4 F_s / (pi w A)). Nothing here is taken from the loop, the hardware or the controller's code.
"""
import math

import numpy as np
import pytest

from twin import Sine, Twin
from twin.plant.mechanics import derive_chain
from twin.plant.model import _matrices, tendon_jacobian


def _sampled_plant(twin, w: float, extra_damping_N_s_per_m: float, aliases: int = 400) -> complex:
    """y_k / F_k for a force held over each sample (m/N): (1 - e^{-jwT}) / T * sum_n G(j w_n) / (j w_n)."""
    ts = twin.params.control.sample_time_s
    mass, stiff, damp = _matrices(twin.model)
    jac = tendon_jacobian(twin.model)
    damp = damp + extra_damping_N_s_per_m * np.outer(jac, jac)
    tau = twin.params.drive.time_constant_s
    total = 0j
    for n in range(-aliases, aliases + 1):
        wn = w + 2 * math.pi * n / ts
        compliance = jac @ np.linalg.solve(stiff - wn * wn * mass + 1j * wn * damp, jac)
        total += compliance / (1 + 1j * wn * tau) / (1j * wn)
    return complex((1 - np.exp(-1j * w * ts)) / ts * total)


def linear_error_rms_m(twin, amplitude_m: float, frequency_hz: float, kp: float) -> float:
    """RMS of the tracking error's fundamental for a sine r = A sin(w t), coil only, from the closed form."""
    p = twin.params
    ctl, ts = p.control, p.control.sample_time_s
    w = 2 * math.pi * frequency_hz
    z = np.exp(1j * w * ts)
    plant = _sampled_plant(twin, w, 4 * p.mechanics.wire_hysteresis_N / (math.pi * w * amplitude_m))
    back = 1 - 1 / z
    feedforward = ctl.model_mass_kg * back ** 2 / ts ** 2 + ctl.model_damping_N_s_per_m * back / ts \
        + ctl.model_stiffness_N_per_m
    n = ctl.derivative_filter_per_s
    pid = kp * (1 + ctl.ki * ts / (z - 1) + ctl.kd * n / (1 + n * ts / (z - 1)))
    g = 1 + p.disturbances.d4.offset
    return abs((g * plant * feedforward - 1) / (1 + g * plant * pid)) * amplitude_m / math.sqrt(2)


def fundamental_rms_m(t: np.ndarray, e: np.ndarray, frequency_hz: float) -> float:
    w = 2 * math.pi * frequency_hz
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    a, b, _ = np.linalg.lstsq(basis, e, rcond=None)[0]
    return math.hypot(a, b) / math.sqrt(2)


@pytest.mark.parametrize("frequency_hz, kp", [(5.0, 125.0), (10.0, 175.0)])
def test_sine_error_at_the_reference_frequency_is_the_closed_form_loop(twin, frequency_hz, kp):
    """The shipped twin (calibrated plant, encoder and DAC quantization, hysteresis): 0.5 mm sine, coil only,
    the paper's Kp; the fundamental of e over [1, 2] s within 2 % of the closed form (harmonics from the
    push/pull switching and the Dahl square wave, quantization and the loop's start are what may differ)."""
    amplitude = 0.5e-3
    result = twin.run(Sine(amplitude=amplitude, frequency=frequency_hz), duration=2.0, kp=kp, ecoil=False)
    tr = result.trace
    window = tr.t_s >= 1.0
    simulated = fundamental_rms_m(tr.t_s[window], tr.error_m[window], frequency_hz)
    expected = linear_error_rms_m(twin, amplitude, frequency_hz, kp)
    assert simulated == pytest.approx(expected, rel=0.02)
    assert result.rmse == pytest.approx(simulated, rel=0.1)  # the error is the fundamental, as in the paper



def _low_frequency_mass_kg(twin) -> float:
    """The mass a force on the coil sees below the first mode: the static shape's kinetic mass (Rayleigh)."""
    mass, stiff, _ = _matrices(twin.model)
    jac = tendon_jacobian(twin.model)
    shape = np.linalg.solve(stiff, jac)
    shape /= jac @ shape
    return float(shape @ mass @ shape)


def test_no_plant_force_gain_gives_both_the_identified_mass_and_the_10_hz_row(twin):
    """docs/design.md, D11: a plant force g times the controller's table makes the paper's identification return
    the plant's m, c, k divided by g. With the plant's c and k scaled by g, so that the identified c and k stay
    the paper's, the identified mass is m_eff / g, and the 10 Hz row's error falls as g cancels the feedforward's
    missing mass. Over g = 1 ... 1.1, every g that brings the identified mass within 3 % of 0.085 kg (the issue's
    bound) leaves the 10 Hz coil-only RMSE below 0.8 of the paper's 1.28 um (the issue's lower bound), and
    every g that meets the row misses the mass."""
    chain = derive_chain(twin.params.mechanics)
    expected = chain.head_mass_kg + twin.params.mechanics.intermediate_travel_ratio ** 2 * chain.intermediate_mass_kg
    assert _low_frequency_mass_kg(twin) == pytest.approx(expected, rel=1e-3)
    flexures = twin.params.mechanics.stiffness_N_per_m
    mass_ok, row_ok = [], []
    for g in np.linspace(1.0, 1.1, 11):
        plant = Twin(**{"disturbances.d4.offset": g - 1, "mechanics.damping_N_s_per_m": g * 9.243,
                        "mechanics.wire_stiffness_N_per_m": g * 1691 - flexures})
        mass_ok.append(abs(_low_frequency_mass_kg(plant) / g / 0.085 - 1) <= 0.03)
        row_ok.append(linear_error_rms_m(plant, 0.5e-3, 10.0, 175.0) / 1.28e-6 >= 0.8)
    assert any(mass_ok) and any(row_ok)
    assert not any(m and r for m, r in zip(mass_ok, row_ok))
