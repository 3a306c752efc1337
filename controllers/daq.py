"""Volts to DAC codes, as the DAQ card's driver does it (the NI 6229's channels, Sec. 2.2/3.3;
bits and range come from the parameter set).

A code c in [-2^(bits-1), 2^(bits-1) - 1] stands for c * LSB volts with LSB = 2 * half_range / 2^bits
(305.18 uV for 16 bit, +-10 V). Out-of-range voltages are clipped to the end codes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from controllers.errors import check_range

BITS = (2, 24)  # the resolutions and ranges a DAC may be given (also the parameter set's limits)
DESIGN_BITS = (8, 24)  # the resolutions a design study may choose: DACs on sale have 8 to 24 bits
HALF_RANGE_V = (1e-3, 100.0)


@dataclass(frozen=True)
class DacScale:
    """Resolution and range of one bipolar DAC."""

    bits: int
    half_range_V: float

    lsb_V: float = field(init=False)
    code_min: int = field(init=False)
    code_max: int = field(init=False)

    def __post_init__(self) -> None:
        check_range("dac bits", self.bits, *BITS, hint="a real DAC has 8 to 20 bits")
        check_range("dac half_range_V", self.half_range_V, *HALF_RANGE_V, unit="V")
        object.__setattr__(self, "lsb_V", 2.0 * self.half_range_V / 2 ** self.bits)
        object.__setattr__(self, "code_min", -(2 ** (self.bits - 1)))
        object.__setattr__(self, "code_max", 2 ** (self.bits - 1) - 1)

    def code(self, volts: float) -> int:
        """Nearest code for ``volts``, clipped to the DAC's range."""
        c = math.floor(volts / self.lsb_V + 0.5)
        if c < self.code_min:
            return self.code_min
        return self.code_max if c > self.code_max else c
