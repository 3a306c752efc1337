"""The RGH240 incremental encoder: 10 nm counts of the head's position, and its 0.065 m/s speed limit.

count = round(x / resolution) (quantization error within +-5 nm); |v| above the maximum speed is an
overspeed event (the real read head would then lose counts; the twin keeps counting and reports it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from twin.params import Encoder


@dataclass(frozen=True)
class EncoderModel:
    params: Encoder

    def count(self, position_m: float) -> int:
        return math.floor(position_m / self.params.resolution_m + 0.5)

    def overspeed(self, velocity_m_per_s: float) -> bool:
        return abs(velocity_m_per_s) > self.params.max_speed_m_per_s
