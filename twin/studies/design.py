"""The paper's design equations (Sec. 2.1-2.3), each value next to the paper's.

Eq. 1: flexure stiffness K = 2 E b h^3 / (5 l^3 + l1^3); the thickness h from the 9 N-per-amp / 5 mm requirement;
coil turns from F = B I l N with l the mean turn length (pi x 30.5 mm, docs/design.md, D9); Eq. 2 minimum open-loop
step X = (1/K)(1/2^(Nbits-1)) V_DAC T Kf; the micro coil's force constant for 20 nm per LSB and its turns;
Eq. 3 amplification A = Kf / Kf_micro (43.4, set to the E-series 47).
"""
from __future__ import annotations

import math

E_PA = 70.6e9  # Al 2A21, Sec. 2.1
B, H, L, L1 = 4e-3, 0.4e-3, 22e-3, 18e-3  # Sec. 2.1
FLEXURES = 3
PEAK_FORCE_PER_AMP_N = 9.0  # Sec. 2.1
STROKE_M = 5e-3
GAP_FIELD_T = 0.27  # Sec. 2.2
MEAN_DIAMETER_M = 30.5e-3  # Sec. 2.2 ("averaged circumference"; taken as a diameter, docs/design.md, D9)
TARGET_KF_N_PER_A = 10.0  # Sec. 2.2: "at least 10 N/A"
TURNS = 480
KF_INDICATIVE = 12.6  # Sec. 2.2
DAC_BITS, V_DAC, T_IDEAL = 16, 10.0, 0.4  # Sec. 2.2
K_FEA = 1781.0  # Sec. 2.1
DESIRED_RESOLUTION_M = 20e-9  # Sec. 2.3


def flexure_stiffness(h: float = H, *, e: float = E_PA, b: float = B, l: float = L, l1: float = L1) -> float:
    """Eq. 1, one flexure (N/m)."""
    return 2.0 * e * b * h ** 3 / (5.0 * l ** 3 + l1 ** 3)


def min_open_loop_step(stiffness: float, kf: float, transconductance: float, bits: int = DAC_BITS,
                       v_dac: float = V_DAC) -> float:
    """Eq. 2 (m): the displacement of one DAC LSB."""
    return (1.0 / stiffness) * (1.0 / 2 ** (bits - 1)) * v_dac * transconductance * kf


def design_values(*, identified_k: float = 1691.0, measured_kf: float = 13.5, transconductance: float = 0.4217) -> dict:
    """Every design value as {key: {"twin": value, "paper": value or None, "unit": str, "note": str}}."""
    needed_total = PEAK_FORCE_PER_AMP_N / STROKE_M
    h_needed = (needed_total / FLEXURES * (5 * L ** 3 + L1 ** 3) / (2 * E_PA * B)) ** (1 / 3)
    turn_length = math.pi * MEAN_DIAMETER_M
    kf_micro = DESIRED_RESOLUTION_M * K_FEA * 2 ** (DAC_BITS - 1) / (V_DAC * T_IDEAL)
    k1 = flexure_stiffness()

    def row(twin, paper, unit, note=""):
        return {"twin": twin, "paper": paper, "unit": unit, "note": note}

    return {
        "flexure_stiffness_each_N_per_m": row(k1, 612.0, "N/m", "Eq. 1, h = 0.4 mm"),
        "flexure_stiffness_three_N_per_m": row(FLEXURES * k1, 1836.0, "N/m", "FEA 1781, measured 1650-1655"),
        "flexure_thickness_required_m": row(h_needed, 0.39e-3, "m", "9 N per A over 5 mm with three flexures"),
        "coil_turns_for_10_N_per_A": row(TARGET_KF_N_PER_A / (GAP_FIELD_T * turn_length), 393.0, "turns",
                                         "F = B I l N with l = pi x 30.5 mm; the paper's 393 implies l = 94.2 mm"),
        "force_constant_480_turns_N_per_A": row(GAP_FIELD_T * turn_length * TURNS, KF_INDICATIVE, "N/A",
                                                "B l N; measured average 13.5, FEA 12.4"),
        "eq2_min_open_loop_step_m": row(min_open_loop_step(K_FEA, KF_INDICATIVE, T_IDEAL), 864e-9, "m",
                                        "K = 1781 N/m, T = 0.4 A/V, Kf = 12.6 N/A"),
        "eq2_min_open_loop_step_identified_m": row(min_open_loop_step(identified_k, measured_kf, transconductance),
                                                   None, "m", f"K = {identified_k:g}, T = {transconductance:g}, "
                                                   f"Kf = {measured_kf:g}"),
        "micro_coil_force_constant_N_per_A": row(kf_micro, 0.29, "N/A", "20 nm per LSB by Eq. 2"),
        "micro_coil_turns": row(TURNS * kf_micro / KF_INDICATIVE, 12.0, "turns", "scaled from 480 turns / 12.6 N/A"),
        "amplification_A_eq3": row(KF_INDICATIVE / 0.29, 43.4, "", "12.6 / 0.29"),
        "amplification_A_used": row(470e3 / 10e3, 47.0, "", "R2 / RF = 470 k / 10 k, E-series"),
    }
