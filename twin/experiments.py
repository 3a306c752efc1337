"""The paper's experiments (Sec. 2-4) as Python functions and ``twin experiment NAME`` commands."""
from __future__ import annotations


def add_cli(sub, add_common, add_rerun) -> None:
    """Register the experiment commands (filled in with the experiments)."""
