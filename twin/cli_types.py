"""The command line's argparse types: each wraps one of the project's parsers (quantities with units, PID gains,
whole numbers, faults), so a bad value is argparse's one-line error naming the option (exit 2)."""
from __future__ import annotations

import argparse

from controllers.errors import ConfigError
from twin.units import parse_quantity


def checked(check, type_name: str):
    """An argparse type from a parser that raises ConfigError: argparse then names the option and exits 2."""
    def parse(text: str):
        try:
            return check(text)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = type_name
    return parse


def quantity(dimension: str, name: str):
    return checked(lambda text: parse_quantity(text, dimension, name=name), dimension)


def gain(name: str):
    from controllers.pid import check_gain
    return checked(lambda text: check_gain(name, text), "gain")


def whole(name: str, low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{name} must be >= {low}, got {value}")
        return value
    parse.__name__ = "integer"
    return parse


def _parse_fault(text: str):
    from twin.hardware.faults import parse_fault
    return parse_fault(text)


fault = checked(_parse_fault, "fault")


def typed(dimension: str, flag: str, low: int = 0):
    """The argparse type of a quantity (``twin.units`` dimension) or of a whole number (``"count"``)."""
    return whole(flag, low) if dimension == "count" else quantity(dimension, flag)
