"""The electronics and sensors behind the DAQ card: DACs, summing amplifier and current drive
(``electronics``), the encoder (``encoder``) and ``StageHardware``, the boundary a controller talks to
(``stage_hardware``)."""
from twin.hardware.stage_hardware import Event, EventLog, StageHardware

__all__ = ["Event", "EventLog", "StageHardware"]
