"""Shared fixtures and independent references.

One default Twin per test session (compiling the model costs ~50 ms). The force-constant reference reads
``assets/force_constant.csv`` with numpy and interpolates it with ``np.interp``: it shares no code with the
plant's callbacks (``kf_from_table``, ``lorentz_gain.c``) or the controller's ``ForceConstantTable``.
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

def _plant_stiffness() -> float:
    from twin.params import TwinParams
    mech = TwinParams.default().mechanics  # the calibrated plant: flexures (measured) and wires
    return mech.stiffness_N_per_m + mech.wire_stiffness_N_per_m


STIFFNESS_N_PER_M = _plant_stiffness()  # the plant's static stiffness, head to ground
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


def kf_reference(position_m: float, current_A: float, scale: float = 1.0) -> float:
    """Kf (N/A) by ``np.interp`` on the CSV's push column for a current >= 0 and its pull column below 0."""
    x, push, pull = csv_force_constants()
    return scale * float(np.interp(position_m, x, push if current_A >= 0 else pull))


def static_reference_m(current_A: float, scale: float = 1.0, stiffness: float = STIFFNESS_N_PER_M) -> float:
    """x with k x = Kf(x, sign i) i, by fixed-point iteration (|i dKf/dx / k| < 0.01: a contraction)."""
    x = 0.0
    for _ in range(100):
        x = kf_reference(x, current_A, scale) * current_A / stiffness
    return x
