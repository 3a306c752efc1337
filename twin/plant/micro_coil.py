"""The micro coil's force constant over the stroke (N/A), from the air gap's geometry (``params.micro_coil``).

The gap field, normalised to 1 inside the magnets' axial length, falls linearly to 0 over ``fringe_m``
centred on each magnet end; a winding of axial ``width_m`` centred ``centre_offset_m`` from the magnets'
centre, with the head at x, sees that profile's mean over its width: Kf_micro(x) = Kf_gap x mean b(z) over
[x + offset - width/2, x + offset + width/2]. The main coil (42 mm over the 28 mm magnets) averages the
profile over its length; a 4.2 mm micro coil keeps Kf_gap only while its whole width stays in the flat part.
"""
from __future__ import annotations

import numpy as np

from twin.params import MicroCoil


def gap_field_fraction(z_m: np.ndarray, coil: MicroCoil) -> np.ndarray:
    """The gap field at axial positions z (m from the magnets' centre) over the field inside the gap."""
    half = coil.gap_length_m / 2.0
    return np.clip((half - np.abs(z_m)) / coil.fringe_m + 0.5, 0.0, 1.0)


def micro_force_constant(coil: MicroCoil, position_m: float | np.ndarray, points: int = 41) -> float | np.ndarray:
    """Kf_micro (N/A) with the head at ``position_m`` (m): the field fraction averaged over the winding's width
    (``points`` points: the profile is piecewise linear, so 41 points are within 0.1 % of the exact mean)."""
    x = np.asarray(position_m, dtype=float)
    across = np.linspace(-coil.width_m / 2.0, coil.width_m / 2.0, points)
    z = x[..., None] + coil.centre_offset_m + across
    kf = coil.force_constant_N_per_A * gap_field_fraction(z, coil).mean(axis=-1)
    return float(kf) if kf.ndim == 0 else kf
