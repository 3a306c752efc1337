"""One controller sample of the electronics in one C call: ``electronics.c``, the board behind the DAQ card.

``StageHardware.advance`` runs, per 1 ms sample, DAC1 and DAC2 (code -> V, the INL/DNL error of the code), the
summing amplifier (V), the back-EMF (V) and the current drive (V -> A: transconductance, dead band, current
limit, compliance), and forms the drive lag's hold, which ``twin/plant/coil_current.c`` turns into each physics
step's coil current. In Python that is about 15 k instructions a sample (MuJoCo's steps are 160 k);
``electronics.c`` does the same arithmetic, operation for operation (compiled without fused multiply-adds by
``twin.plant.callbacks.compiled_callback``), in one ctypes call before the sample's ``mj_step``: about 1.5 k
instructions with the call. The Python
code (``twin.hardware.electronics``, ``StageHardware._electronics``) stays the reference: ``Twin(compiled=False)``
or ``StageHardware(compiled=False)`` runs it, and so does a machine without a C compiler; the tests pin the two
to the same traces bit for bit.

``CompiledElectronics`` is the board of one ``StageHardware``: the C function and a ``Board`` (a
``ctypes.Structure`` that mirrors ``electronics.c``'s struct) that points into the run's MjData buffers, its
force-constant table, the DACs' error tables and the noise chunk, all fixed for their lifetime, with the
constants of the run. Each sample's inputs (the codes, the noise row, the faults' compliance voltage, coil-open
flag and snag force), outputs (drive voltage V, commanded current A, the saturation flags) and the drive lag's
state (A) are the doubles of ``io`` (``IO_*``), which Python writes and reads through a memoryview: owned by
Python, they survive a MuJoCo reset of the data inside the sample.
"""
from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np

from twin.hardware.electronics import CurrentDriveModel, Dac, DriveLag, SummingAmplifierModel
from twin.plant.actuator import model_table
from twin.plant.callbacks import compiled_callback
from twin.plant.coil_current import STATE_COMMAND, STATE_CURRENT, STATE_PREVIOUS
from twin.plant.model import StagePhysics

(IO_CODE1, IO_CODE2, IO_ROW, IO_COMPLIANCE, IO_COIL_OPEN, IO_SNAG, IO_LAG_CURRENT, IO_LAG_COMMAND, IO_DRIVE_V,
 IO_COMMAND, IO_CLIP1, IO_CLIP2, IO_RAIL, IO_LIMITED, IO_SATURATED) = range(15)  # electronics.c's io layout
IO_SIZE = 15
NOISE_COLUMNS = 7  # d1, d2_u1, d2_u2, d3, d5, d6, d7: StageHardware's noise chunk, row by row
# electronics.c writes the hold as three consecutive values from STATE_COMMAND
assert (STATE_CURRENT, STATE_PREVIOUS) == (STATE_COMMAND + 1, STATE_COMMAND + 2)


class _Dac(ctypes.Structure):
    _fields_ = [("code_min", ctypes.c_double), ("code_max", ctypes.c_double), ("lsb_V", ctypes.c_double),
                ("error_V", ctypes.c_void_p)]


class Board(ctypes.Structure):
    """``electronics.c``'s ``board``, field for field."""

    _fields_ = [("io", ctypes.c_void_p), ("noise", ctypes.c_void_p), ("kf_table", ctypes.c_void_p),
                ("qpos", ctypes.c_void_p), ("qvel", ctypes.c_void_p), ("ctrl", ctypes.c_void_p),
                ("actuator_force", ctypes.c_void_p), ("hold", ctypes.c_void_p), ("head_force", ctypes.c_void_p),
                ("term_dof", ctypes.c_void_p), ("term_coef", ctypes.c_void_p), ("nterms", ctypes.c_int),
                ("dac1", _Dac), ("dac2", _Dac), ("gain1", ctypes.c_double), ("gain2", ctypes.c_double),
                ("rail_V", ctypes.c_double), ("transconductance_A_per_V", ctypes.c_double),
                ("offset_A", ctypes.c_double), ("deadband_A", ctypes.c_double),
                ("resistance_ohm", ctypes.c_double), ("current_limit_A", ctypes.c_double),
                ("knee_A", ctypes.c_double), ("sample_decay", ctypes.c_double)]


SOURCE = Path(__file__).with_name("electronics.c")
# called from Python with the GIL held: a third cheaper than CFUNCTYPE's release and re-acquire, and the C
# function is a few hundred instructions
SAMPLE_FUNCTION = ctypes.PYFUNCTYPE(None, ctypes.c_void_p)


@functools.lru_cache(maxsize=1)
def compiled_electronics():
    """The C function (a ctypes function pointer), or None (with a warning saying why) when it cannot be built."""
    return compiled_callback(SOURCE, "twin_electronics_sample", SAMPLE_FUNCTION,
                             "the electronics run in Python (the same doubles, about 13 k instructions per sample "
                             "slower)")


def _address(array: np.ndarray) -> int:
    return array.ctypes.data


def _dac(dac: Dac) -> _Dac:
    s = dac.scale
    return _Dac(s.code_min, s.code_max, s.lsb_V, None if dac.error_V is None else _address(dac.error_V))


class CompiledElectronics:
    """``electronics.c``'s board for one ``StageHardware`` (module docstring): ``function(address)`` runs a
    sample on ``io``; the drive lag starts at rest, as ``DriveLag.reset`` leaves it."""

    def __init__(self, function, physics: StagePhysics, noise: np.ndarray, *, dac1: Dac, dac2: Dac,
                 summer: SummingAmplifierModel, drive: CurrentDriveModel, lag: DriveLag) -> None:
        """``noise``: the hardware's chunk of noise rows (C-contiguous doubles, ``NOISE_COLUMNS`` a row), refilled
        in place; the DACs' error tables are theirs, kept alive by the hardware as ``physics`` and ``noise`` are."""
        self.function = function
        self.io = np.zeros(IO_SIZE)
        self.io[IO_COMPLIANCE] = drive.params.compliance_voltage_V
        self._term_dof = np.array([dof for dof, _ in physics.terms], dtype=np.intc)
        self._term_coef = np.array([coef for _, coef in physics.terms])
        data, a = physics.data, physics.actuator
        p = drive.params
        self.board = Board(
            io=_address(self.io), noise=_address(noise), kf_table=_address(model_table(physics.model, a)),
            qpos=_address(data.qpos), qvel=_address(data.qvel), ctrl=_address(data.ctrl[a:]),
            actuator_force=_address(data.actuator_force[a:]), hold=_address(data.userdata[STATE_COMMAND:]),
            head_force=_address(data.xfrc_applied[physics.head_body]), term_dof=_address(self._term_dof),
            term_coef=_address(self._term_coef), nterms=len(self._term_dof), dac1=_dac(dac1), dac2=_dac(dac2),
            gain1=summer.gain1, gain2=summer.gain2, rail_V=summer.rail_V,
            transconductance_A_per_V=p.transconductance_A_per_V, offset_A=p.offset_A, deadband_A=p.deadband_A,
            resistance_ohm=drive.coil_resistance_ohm, current_limit_A=p.current_limit_A,
            knee_A=float(physics.model.actuator_gainprm[a, 1]), sample_decay=lag.sample_decay)
        self.address = ctypes.addressof(self.board)
