"""Lumped mechanics of the flexure-guided head: masses and stiffnesses of the real stage (the plant's truth).

The chain along the motion axis x is ground --k_outer-- flexure intermediate stage (m_i) --k_inner-- head
(m_h), the compound parallelogram of Fig. 1: the intermediate stage carries a fraction alpha of the head's
displacement (alpha = 0.5 for equal beams). The air damping between bobbin and center pole (Sec. 2.5)
acts between head and ground, and so do the coil's wires (stiffness k_w; their hysteresis is applied by
``twin.hardware``). The head also tilts (about y, z) and twists (about x) on the flexures: the parasitic
modes 3-5.

Given the head's actual mass m_h (Sec. 4.1), the flexures' measured stiffness k (Sec. 2.5, 4.1), alpha, k_w
and the second axial mode f2 (FEA, Sec. 2.5), the chain follows in closed form:
  k = k_outer k_inner / (k_outer + k_inner), alpha = k_inner / (k_outer + k_inner)   (static split)
  det(K - (2 pi f2)^2 M) = 0 with K = [[k_o + k_i, -k_i], [-k_i, k_i + k_w]], M = diag(m_i, m_h),
  which is linear in m_i: m_i = (k_o + k_i - k_i^2 / (k_i + k_w - lambda2 m_h)) / lambda2.
The first mode and the low-frequency mass m_h + alpha^2 m_i then follow. The rotational stiffnesses are
I * (2 pi f)^2 with the head's inertias.

Flexure material damping (ratio zeta) is stiffness-proportional on the axial joints, c_j = (2 zeta / w2) k_j,
so that the second mode has damping ratio zeta; it adds (2 zeta / w2) k to the low-frequency damping,
which is taken off the head-to-ground air damper so that c stays exact. The rotational joints get
c = 2 zeta I w. Run ``python -m twin.plant.mechanics`` to print the derivation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.errors import ConfigError
from twin.params import Mechanics


@dataclass(frozen=True)
class FlexureChain:
    """Masses (kg), stiffnesses (N/m, N m/rad), damping (N s/m) and inertias (kg m^2) of the MJCF model."""

    intermediate_mass_kg: float
    head_mass_kg: float
    outer_stiffness_N_per_m: float
    inner_stiffness_N_per_m: float
    damping_N_s_per_m: float  # head to ground (air), the low-frequency c less the flexures' share
    wire_stiffness_N_per_m: float  # head to ground
    outer_damping_N_s_per_m: float
    inner_damping_N_s_per_m: float
    torsion_damping_N_m_s: float
    tilt_damping_N_m_s: float
    head_inertia_x_kg_m2: float
    head_inertia_yz_kg_m2: float
    torsion_stiffness_N_m_per_rad: float
    tilt_y_stiffness_N_m_per_rad: float
    tilt_z_stiffness_N_m_per_rad: float


def derive_chain(mech: Mechanics) -> FlexureChain:
    """The chain of ``mech``'s head mass, stiffnesses and second axial mode (module docstring)."""
    m_h, k, a, k_w = mech.head_mass_kg, mech.stiffness_N_per_m, mech.intermediate_travel_ratio, mech.wire_stiffness_N_per_m
    total = k / (a * (1.0 - a))
    k_outer, k_inner = total * (1.0 - a), total * a
    lam = (2.0 * math.pi * mech.mode2_hz) ** 2
    head_term = k_inner + k_w - lam * m_h
    if head_term >= 0:
        raise ConfigError(f"no flexure chain has a head of {m_h:g} kg on {k:g} N/m (+ {k_w:g} N/m of wire) and a "
                          f"second mode at {mech.mode2_hz:g} Hz; raise mechanics.mode2_hz above "
                          f"{math.sqrt((k_inner + k_w) / m_h) / 2 / math.pi:.1f} Hz")
    m_i = (k_outer + k_inner - k_inner * k_inner / head_term) / lam
    ix, iyz = mech.head_inertia_x_kg_m2, mech.head_inertia_yz_kg_m2
    w = lambda f: (2.0 * math.pi * f) ** 2  # noqa: E731
    zeta = mech.flexure_damping_ratio
    beta = 2.0 * zeta / math.sqrt(lam)
    air = mech.damping_N_s_per_m - beta * k
    if air < 0:
        raise ConfigError(f"mechanics.damping_N_s_per_m ({mech.damping_N_s_per_m:g} N s/m) is below the flexures' own "
                          f"share {beta * k:.3g} N s/m; lower mechanics.flexure_damping_ratio")
    return FlexureChain(m_i, m_h, k_outer, k_inner, air, k_w, beta * k_outer, beta * k_inner,
                        2 * zeta * ix * 2 * math.pi * mech.mode3_hz, 2 * zeta * iyz * 2 * math.pi * mech.mode4_hz,
                        ix, iyz, ix * w(mech.mode3_hz), iyz * w(mech.mode4_hz), iyz * w(mech.mode5_hz))


def chain_frequencies_hz(chain: FlexureChain) -> np.ndarray:
    """Undamped modal frequencies (Hz) of the lumped chain, ascending (independent of MuJoCo)."""
    mi, mh, ko, ki = (chain.intermediate_mass_kg, chain.head_mass_kg, chain.outer_stiffness_N_per_m,
                      chain.inner_stiffness_N_per_m)
    mass = np.diag([mi, mh])
    stiff = np.array([[ko + ki, -ki], [-ki, ki + chain.wire_stiffness_N_per_m]])
    axial = np.sqrt(np.linalg.eigvals(np.linalg.solve(mass, stiff)).real)
    rot = np.sqrt([chain.torsion_stiffness_N_m_per_rad / chain.head_inertia_x_kg_m2,
                   chain.tilt_y_stiffness_N_m_per_rad / chain.head_inertia_yz_kg_m2,
                   chain.tilt_z_stiffness_N_m_per_rad / chain.head_inertia_yz_kg_m2])
    return np.sort(np.concatenate([axial, rot])) / (2.0 * math.pi)


def main() -> None:
    from twin.params import TwinParams
    mech = TwinParams.default().mechanics
    chain = derive_chain(mech)
    print("Flexure chain for m_h = %.4g kg, c = %.4g N s/m, k = %.4g N/m, k_w = %.4g N/m, alpha = %.2f, f2 = %.2f Hz"
          % (mech.head_mass_kg, mech.damping_N_s_per_m, mech.stiffness_N_per_m, mech.wire_stiffness_N_per_m,
             mech.intermediate_travel_ratio, mech.mode2_hz))
    for name, value in chain.__dict__.items():
        print(f"  {name:32s} {value:.6g}")
    print("  modes (Hz):", np.round(chain_frequencies_hz(chain), 3))


if __name__ == "__main__":
    main()
