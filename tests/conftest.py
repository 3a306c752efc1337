"""Shared fixtures: one default Twin per test session (compiling the model costs ~50 ms)."""
import subprocess
import sys

import pytest


@pytest.fixture(scope="session")
def twin():
    from twin import Twin
    return Twin()


def run_cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """Run ``python -m twin ARGS`` and capture its output."""
    return subprocess.run([sys.executable, "-m", "twin", *args], capture_output=True, text=True, timeout=timeout)
