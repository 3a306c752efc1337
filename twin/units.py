"""Numbers with unit suffixes for the CLI: '0.5mm', '10nm', '1Hz', '3s', '100ms', '0.1A', '0.0625m/s'.

``parse_quantity(text, dimension)`` returns the SI value; a bare number is taken as SI. A suffix of the
wrong dimension ('3s' for an amplitude) is an error that lists the accepted suffixes.
"""
from __future__ import annotations

import math
import re

from controllers.errors import ConfigError, as_number

UNITS = {
    "length": {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "nm": 1e-9},
    "frequency": {"Hz": 1.0, "kHz": 1e3},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
    "current": {"A": 1.0, "mA": 1e-3},
    "speed": {"m/s": 1.0, "mm/s": 1e-3},
    "force": {"N": 1.0, "mN": 1e-3},
    "voltage": {"V": 1.0, "mV": 1e-3},
    "number": {},
}
_NUMBER = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([^\s\d].*)?$")


def parse_quantity(text: str | float, dimension: str, *, name: str = "value") -> float:
    """SI value of ``text`` for a quantity of ``dimension`` (a key of ``UNITS``)."""
    if isinstance(text, (bool, int, float)):
        value = as_number(name, text, f"a number (examples: {_examples(dimension)})")  # not TOML's true
    else:
        match = _NUMBER.match(str(text))
        if not match:
            raise ConfigError(f"{name}: {text!r} is not a number (examples: {_examples(dimension)})")
        value = float(match.group(1))
        suffix = (match.group(2) or "").strip().replace("\u03bc", "\u00b5")  # Greek mu typed for the micro sign
        if suffix:
            table = UNITS[dimension]
            if suffix not in table:
                raise ConfigError(f"{name}: unit {suffix!r} is not a {dimension}; use one of "
                                  f"{sorted(table) or ['no unit']}")
            value *= table[suffix]
    if not math.isfinite(value):
        raise ConfigError(f"{name}: must be finite, got {text!r}")
    return value


def _examples(dimension: str) -> str:
    return ", ".join(f"1{u}" for u in list(UNITS[dimension])[:3]) or "1.5"
