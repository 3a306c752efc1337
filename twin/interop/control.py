"""python-control objects (``pip install 'stage-twin[control]'``) of the loop, all discrete with dt = Ts (s).

``controller_blocks`` gives the controller's blocks and the identified plant of ``controllers.loop_model`` as
``control.TransferFunction`` (units as there: the plant m/N, the PID and the e-coil's PI N/N, the feedforward and
G^-1 N/m); ``open_loop`` composes them into L = P ((1 + PI) C + PI G^-1) broken at the plant input;
``band`` evaluates a discrete system on the analysed band (1 Hz to Nyquist) as a ``FrequencyResponseData``;
``measured_loop`` turns the loop ``twin analyze loop`` measured on the twin (``analyze_loop``'s result) into a
``control.FrequencyResponseData`` with omega in rad/s.
"""
from __future__ import annotations

import math
from typing import Any

import control
import numpy as np

from controllers.loop_model import LoopModel, Rational
from controllers.stage_controller import StageControllerConfig
from twin.studies.loop_analysis import FIRST_LINE_HZ


def transfer_function(rational: Rational, sample_time_s: float) -> control.TransferFunction:
    """``rational`` (coefficients of z, highest power first) as a discrete ``TransferFunction``."""
    return control.tf(rational.num, rational.den, sample_time_s)


def controller_blocks(config: StageControllerConfig) -> dict[str, control.TransferFunction]:
    """``plant`` (the identified m, c, k, ZOH), ``pid``, ``feedforward``, ``g_inverse`` and, with the e-coil,
    ``ecoil_pi``: the discrete blocks of the controller configured as ``config``."""
    model, ts = LoopModel.of(config), config.sample_time_s
    blocks = {"plant": model.plant, "pid": model.pid, "feedforward": model.feedforward, "g_inverse": model.g_inverse}
    if model.ecoil_pi is not None:
        blocks["ecoil_pi"] = model.ecoil_pi
    return {name: transfer_function(r, ts) for name, r in blocks.items()}


def open_loop(config: StageControllerConfig) -> control.TransferFunction:
    """L = P K_y with K_y = (1 + PI) C + PI G^-1 (C alone without the e-coil), the loop broken at the plant input;
    the integrators' poles at z = 1 that the sum repeats in numerator and denominator are cancelled (minreal)."""
    b = controller_blocks(config)
    feedback = b["pid"] if "ecoil_pi" not in b else (1 + b["ecoil_pi"]) * b["pid"] + b["ecoil_pi"] * b["g_inverse"]
    return control.minreal(b["plant"] * feedback, verbose=False)


def band(system: control.TransferFunction, points: int = 4000) -> control.FrequencyResponseData:
    """``system`` on the band ``twin analyze loop`` analyses, from its lowest line (1 Hz) to just below Nyquist, on a
    log grid. Margins with the e-coil need it: its loop has a double pole at z = 1 (the PI's and the PID's
    integrators) that round-off splits, and python-control's polynomial method then finds crossovers below 1 Hz
    where |L| is above 100."""
    nyquist_hz = 0.5 / system.dt
    f = np.logspace(math.log10(FIRST_LINE_HZ), math.log10(0.999 * nyquist_hz), points)
    return control.frd(system, 2 * math.pi * f)


def measured_loop(data: dict[str, Any], sample_time_s: float) -> control.FrequencyResponseData:
    """The measured L of ``twin.studies.loop_analysis.analyze_loop``'s result ``data`` at its excited lines."""
    f = np.asarray(data["frequencies_hz"])
    response = 10 ** (np.asarray(data["open_loop_magnitude_db"]) / 20) * np.exp(
        1j * np.radians(data["open_loop_phase_deg"]))
    return control.frd(response, 2 * math.pi * f, dt=sample_time_s)
