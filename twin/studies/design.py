"""The paper's design equations (Sec. 2.1-2.3), each value next to the paper's.

Eq. 1: flexure stiffness K = 2 E b h^3 / (5 l^3 + l1^3); the thickness h from the 9 N-per-amp / 5 mm requirement;
coil turns from F = B I l N with l the mean turn length (pi x 30.5 mm, docs/design.md, D9); Eq. 2 minimum open-loop
step X = (1/K)(1/2^(Nbits-1)) V_DAC T Kf; the micro coil's force constant for 20 nm per LSB and its turns;
Eq. 3 amplification A = Kf / Kf_micro (43.4, set to the E-series 47).

The design inputs that are also parameters of the twin (stroke, gap field, turns, mean diameter, DAC bits
and range, identified stiffness, measured force constant, transconductance, A) come from the parameter set;
the constants below appear in the paper's design sections only.
"""
from __future__ import annotations

import math

from twin.params import MicroCoil, TwinParams

E_PA = 70.6e9  # Al 2A21, Sec. 2.1
B, H, L, L1 = 4e-3, 0.4e-3, 22e-3, 18e-3  # Sec. 2.1
FLEXURES = 3
PEAK_FORCE_PER_AMP_N = 9.0  # Sec. 2.1
TARGET_KF_N_PER_A = 10.0  # Sec. 2.2: "at least 10 N/A"
KF_INDICATIVE = 12.6  # Sec. 2.2
T_IDEAL = 0.4  # Sec. 2.2: the transconductance the design assumed
K_FEA = 1781.0  # Sec. 2.1
DESIRED_RESOLUTION_M = 20e-9  # Sec. 2.3


def flexure_stiffness(h: float = H, *, e: float = E_PA, b: float = B, l: float = L, l1: float = L1) -> float:
    """Eq. 1, one flexure (N/m)."""
    return 2.0 * e * b * h ** 3 / (5.0 * l ** 3 + l1 ** 3)


def min_open_loop_step(stiffness: float, kf: float, transconductance: float, bits: int, v_dac: float) -> float:
    """Eq. 2 (m): the displacement of one DAC LSB."""
    return (1.0 / stiffness) * (1.0 / 2 ** (bits - 1)) * v_dac * transconductance * kf


def design_values(params: TwinParams | None = None) -> dict:
    """Every design value as {key: {"twin": value, "paper": value or None, "unit": str, "note": str}}.

    ``params`` defaults to the paper's values (``TwinParams()``, uncalibrated).
    """
    p = params if params is not None else TwinParams()
    bits, v_dac, turns = p.dac.bits, p.dac.half_range_V, p.coil.turns
    identified_k, measured_kf = p.control.model_stiffness_N_per_m, p.control.average_N_per_A
    transconductance = p.drive.transconductance_A_per_V
    needed_total = PEAK_FORCE_PER_AMP_N / p.mechanics.stroke_m
    h_needed = (needed_total / FLEXURES * (5 * L ** 3 + L1 ** 3) / (2 * E_PA * B)) ** (1 / 3)
    turn_length = math.pi * p.coil.mean_circumference_m  # the 30.5 mm as a mean diameter (docs/design.md, D9)
    kf_micro = DESIRED_RESOLUTION_M * K_FEA * 2 ** (bits - 1) / (v_dac * T_IDEAL)
    kf_micro_printed = round(kf_micro, 2)  # Sec. 2.3 carries 0.29 N/A on to Eq. 3
    k1 = flexure_stiffness()

    def row(twin, paper, unit, note=""):
        return {"twin": twin, "paper": paper, "unit": unit, "note": note}

    return {
        "flexure_stiffness_each_N_per_m": row(k1, 612.0, "N/m", "Eq. 1, h = 0.4 mm"),
        "flexure_stiffness_three_N_per_m": row(FLEXURES * k1, 1836.0, "N/m", "FEA 1781, measured 1650-1655"),
        "flexure_thickness_required_m": row(h_needed, 0.39e-3, "m", "9 N per A over 5 mm with three flexures"),
        "coil_turns_for_10_N_per_A": row(TARGET_KF_N_PER_A / (p.coil.gap_field_T * turn_length), 393.0, "turns",
                                         "F = B I l N with l = pi x 30.5 mm; the paper's 393 implies l = 94.2 mm"),
        "force_constant_480_turns_N_per_A": row(p.coil.gap_field_T * turn_length * turns, KF_INDICATIVE, "N/A",
                                                f"B l N; measured average {measured_kf:g}, FEA 12.4"),
        "eq2_min_open_loop_step_m": row(min_open_loop_step(K_FEA, KF_INDICATIVE, T_IDEAL, bits, v_dac), 864e-9, "m",
                                        "K = 1781 N/m, T = 0.4 A/V, Kf = 12.6 N/A"),
        "eq2_min_open_loop_step_identified_m": row(min_open_loop_step(identified_k, measured_kf, transconductance,
                                                                      bits, v_dac),
                                                   None, "m", f"K = {identified_k:g}, T = {transconductance:g}, "
                                                   f"Kf = {measured_kf:g}"),
        "micro_coil_force_constant_N_per_A": row(kf_micro, MicroCoil.force_constant_N_per_A, "N/A",
                                                 "20 nm per LSB by Eq. 2"),
        "micro_coil_turns": row(turns * kf_micro / KF_INDICATIVE, 12.0, "turns",
                                f"scaled from {turns} turns / 12.6 N/A"),
        "amplification_A_eq3": row(KF_INDICATIVE / kf_micro_printed, 43.4, "",
                                   f"12.6 / {kf_micro_printed:g} (Kf_micro as Sec. 2.3 rounds it)"),
        "amplification_A_used": row(p.control.gain_A, 47.0, "", "R2 / RF = 470 k / 10 k, E-series"),
    }
