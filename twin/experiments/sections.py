"""Shared pieces of the report's Markdown sections: tables, numbers in um and nm, twin/paper ratios, and the
default text summary of an experiment's rows (``twin experiment NAME`` without ``--json``)."""
from __future__ import annotations

from typing import Any

from twin.experiments.result import ExperimentResult


def um(v: float | None) -> str:
    return "—" if v is None else f"{v * 1e6:.4g}"


def nm(v: float | None) -> str:
    return "—" if v is None else f"{v * 1e9:.3g}"


def opt(v: float | None, fmt: str) -> str:
    return "—" if v is None else format(v, fmt)


def ratio(twin: float | None, paper: float | None) -> str:
    if paper is None:
        return "withheld"
    if twin is None:
        return "—"
    return f"{twin / paper:.2f}"


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table; every row has the header's number of cells."""
    return (["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
            + ["| " + " | ".join(row) + " |" for row in rows] + [""])


def config(row: dict) -> str:
    return "coil + e-coil" if row["ecoil"] else "coil"


def row_lines(result: ExperimentResult) -> list[str]:
    """One line per result row: its scalar keys, lengths in um."""
    return [", ".join(_fmt(k, v) for k, v in row.items() if v is not None and not isinstance(v, (list, dict)))
            for row in result.data["rows"]]


def _fmt(key: str, value: Any) -> str:
    """``key value`` for the summary: a length key (``rmse_m``) loses its ``_m`` and is printed in um."""
    if isinstance(value, float) and key.endswith("_m"):
        return f"{key.removesuffix('_m')} {value * 1e6:.4f} um"
    return f"{key} {value:g}" if isinstance(value, float) else f"{key} {value}"
