"""Shared fixtures and independent references.

One default Twin per test session (compiling the model costs ~50 ms). The force-constant reference reads
``assets/force_constant.csv`` with numpy and interpolates it with ``np.interp``: it shares no code with the
plant's callbacks (``plant_force_constant``, ``lorentz_gain.c``) or the controller's ``ForceConstantTable``.
"""
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

# the shipped calibration, read with tomllib alone: neither this nor the CSV reference below imports the twin,
# so that nothing of the code under test runs when pytest loads this file (mutmut's forced-fail check needs that)
CALIBRATED = tomllib.loads((ROOT / "assets" / "calibrated.toml").read_text())
FLEXURE_STIFFNESS_N_PER_M = 1652.5  # the flexure assembly: 1655 (Sec. 2.5) and 1650 N/m (Sec. 4.1), averaged
# the plant's static stiffness, head to ground: the flexures and the coil's wires (calibrated)
STIFFNESS_N_PER_M = FLEXURE_STIFFNESS_N_PER_M + CALIBRATED["mechanics"]["wire_stiffness_N_per_m"]
LSB_V = 20.0 / 2 ** 16  # 16-bit DAC over +-10 V, Sec. 2.2
TRANSCONDUCTANCE_A_PER_V, DRIVE_OFFSET_A = 0.4217, -0.005  # Sec. 3.1


def _twin_scope(fixture_name: str, config) -> str:
    """One Twin per session; one per test under mutmut, which maps each function to the tests that called it
    while it collected its statistics: a shared Twin would tie the model's derivation to the first test alone."""
    return "function" if "mutmut" in sys.modules else "session"


@pytest.fixture(scope=_twin_scope)
def twin():
    from twin import Twin
    return Twin()


def run_cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run ``python -m twin ARGS`` and capture its output."""
    return subprocess.run([sys.executable, "-m", "twin", *args], capture_output=True, text=True, timeout=timeout)


def csv_force_constants(path: Path = ROOT / "assets" / "force_constant.csv") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position m, push N/A, pull N/A) columns of the plant's table file, read with numpy alone."""
    rows = [line for line in path.read_text().splitlines() if line and not line.startswith("#")]
    assert rows[0] == "position_m,push_N_per_A,pull_N_per_A"
    x, push, pull = np.loadtxt(rows[1:], delimiter=",", unpack=True)
    return x, push, pull


KNEE_A = CALIBRATED["coil"]["asymmetry_knee_A"]  # the plant's asymmetry knee current (A)


def kf_reference(position_m: float, current_A: float, scale: float = 1.0) -> float:
    """The plant's Kf (N/A): ``np.interp`` on the CSV's columns, their mean plus half their difference times
    tanh(i / knee) (Sec. 2.4's asymmetry, smooth in the current: push for i >> knee, pull for i << -knee)."""
    x, push, pull = csv_force_constants()
    p, q = float(np.interp(position_m, x, push)), float(np.interp(position_m, x, pull))
    side = float(np.tanh(current_A / KNEE_A)) if KNEE_A > 0 else (1.0 if current_A >= 0 else -1.0)
    return scale * (0.5 * (p + q) + 0.5 * (p - q) * side)


def static_reference_m(current_A: float, scale: float = 1.0, stiffness: float = STIFFNESS_N_PER_M) -> float:
    """x with k x = Kf(x, i) i, by fixed-point iteration (|i dKf/dx / k| < 0.01: a contraction)."""
    x = 0.0
    for _ in range(100):
        x = kf_reference(x, current_A, scale) * current_A / stiffness
    return x
