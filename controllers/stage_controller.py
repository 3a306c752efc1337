"""The stage controller of Sec. 3.3 / Fig. 7 at 1 kHz: encoder count in, two DAC codes out.

Signal flow per sample k (SI units; tracking error e = y - r as in the paper, the feedback acts on
r - y so that all gains stay positive, docs/design.md, D4):

  main coil:  F_cmd = FF(r) + PID(r - y)
              V1 = -CurrentToVoltage(ForceToCurrent(F_cmd, y))            -> DAC1 code
  e-coil:     F_meas = G^-1(y);  F_e = PI(F_cmd - F_meas)
              V2 = -A * CurrentToVoltage(ForceToCurrent(F_e, y), no offset) -> DAC2 code
  micro coil: (``micro_coil``, instead of the summer) V2 = F_e / Kf_micro / T_micro -> DAC2 code

The negations undo the inverting summer of Eq. 4, so V_drive = V_main + V_e. With ``ecoil=False`` DAC2
stays at code 0. ``dac1_rounding_to_dac2`` (off by default, not in the paper) adds A times DAC1's rounding
error V1 - code1 LSB to V2: the summer's 1/A turns it into DAC1's missing fraction of an LSB, so the main
coil's force is resolved to DAC2's LSB / A instead of DAC1's LSB. This package never imports MuJoCo: the same object could drive the real stage
through a DAQ card that reads the encoder counter and writes two analog outputs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

from controllers.daq import DacScale
from controllers.drive_inverse import CurrentToVoltage, ForceToCurrent
from controllers.errors import check_choice, check_positive
from controllers.force_constant import ForceConstantTable
from controllers.pid import PID, PIDGains
from controllers.plant_inverse import MassSpringDamper, PlantInverse

# the e-coil's current flows in the one coil with the main current: "total" converts its force with the constant
# of the total force's sign (the coil's), "own" with that of its own sign (docs/design.md, D15)
ECOIL_FORCE_SIGNS = ("own", "total")


@dataclass(frozen=True)
class MicroCoilOutput:
    """The controller's model of a physical micro coil on DAC2 (Sec. 2.3's alternative to the e-coil): its nominal
    force constant (N/A; Eq. 2's 0.29) and its own drive's transconductance (A/V), no inverting summer between."""

    force_constant_N_per_A: float
    transconductance_A_per_V: float

    def __post_init__(self) -> None:
        check_positive("micro coil force constant", self.force_constant_N_per_A, unit="N/A")
        check_positive("micro coil transconductance", self.transconductance_A_per_V, unit="A/V")

    def voltage(self, force_N: float) -> float:
        """DAC2's voltage (V) for the micro coil's force."""
        return force_N / self.force_constant_N_per_A / self.transconductance_A_per_V


@dataclass(frozen=True, kw_only=True)
class StageControllerConfig:
    """Everything the controller software knows: gains, models of the hardware, rates.

    No defaults: the values come from the parameter set (``twin.Twin.controller_config`` builds this from
    ``twin.params``), or, on the real stage, from its commissioning.
    """

    sample_time_s: float  # s
    pid: PIDGains  # main coil
    ecoil_pi: PIDGains  # electronic coil
    ecoil: bool
    gain_A: float  # the e-coil's software amplification A
    model: MassSpringDamper  # identified m, c, k
    feedforward_scheme: str
    force_to_current: bool
    average_N_per_A: float  # the one force constant used without the force-to-current block
    drive: CurrentToVoltage  # the controller's estimate of the drive
    dac: DacScale
    encoder_resolution_m: float  # m per count
    dac1_rounding_to_dac2: bool = False  # beyond the paper: DAC1's rounding re-sent on the A-times finer DAC2
    ecoil_force_sign: str = "own"  # which force's sign picks the e-coil's push/pull constant: "own" or "total"
    dac2: DacScale | None = None  # DAC2's own resolution (a design study's); None: ``dac``'s
    micro_coil: MicroCoilOutput | None = None  # DAC2 drives a physical micro coil instead of the summer

    @property
    def ecoil_dac(self) -> DacScale:
        return self.dac if self.dac2 is None else self.dac2

    def __post_init__(self) -> None:
        check_positive("sample_time_s", self.sample_time_s, unit="s")
        check_positive("gain_A", self.gain_A, hint="A is the e-coil's amplification, 1 to 100 in Sec. 4.4")
        check_positive("encoder_resolution_m", self.encoder_resolution_m, unit="m")
        check_choice("ecoil_force_sign", self.ecoil_force_sign, ECOIL_FORCE_SIGNS)


class ControllerSignals(NamedTuple):
    """What the controller computed at one sample (N, A, V, codes)."""

    force_feedforward_N: float
    force_feedback_N: float
    force_command_N: float
    force_measured_N: float
    force_ecoil_N: float
    current_main_A: float
    current_ecoil_A: float
    dac1_code: int
    dac2_code: int


@dataclass
class ElectronicCoil:
    """The e-coil loop: PI on (F_cmd - G^-1 y), through the same inverse blocks, scaled by A (Sec. 3.3)."""

    config: StageControllerConfig
    inverse: PlantInverse = field(init=False)
    pi: PID = field(init=False)

    def __post_init__(self) -> None:
        c = self.config
        self.inverse = PlantInverse(c.model, c.sample_time_s, "backward")
        self.pi = PID(c.ecoil_pi, c.sample_time_s)

    def reset(self) -> None:
        self.inverse.reset()
        self.pi.reset()

    def step(self, position_m: float, force_command_N: float) -> tuple[float, float]:
        """(measured force N, e-coil force N) for this sample."""
        measured = self.inverse.step(position_m)
        return measured, self.pi.step(force_command_N - measured)


@dataclass
class StageController:
    """FF + PID on the main coil, optional electronic coil; explicit state, ``reset()`` to start over."""

    config: StageControllerConfig
    table: ForceConstantTable
    feedforward: PlantInverse = field(init=False)
    feedback: PID = field(init=False)
    electronic_coil: ElectronicCoil = field(init=False)
    to_current: ForceToCurrent = field(init=False)
    last: ControllerSignals | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        c = self.config
        self.feedforward = PlantInverse(c.model, c.sample_time_s, c.feedforward_scheme)
        self.feedback = PID(c.pid, c.sample_time_s)
        self.electronic_coil = ElectronicCoil(c)
        self.to_current = ForceToCurrent(self.table, c.force_to_current, c.average_N_per_A)
        self._ecoil_dac = c.ecoil_dac  # a property of the (frozen) config: looked up once, not per sample

    def reset(self) -> None:
        self.feedforward.reset()
        self.feedback.reset()
        self.electronic_coil.reset()
        self.last = None

    def step(self, encoder_count: int, reference_m: float, next_reference_m: float | None = None, *,
             added_command_N: float = 0.0, excitation_N: float = 0.0) -> tuple[int, int]:
        """DAC1 and DAC2 codes for this sample, from the encoder count and the reference r_k (m).

        ``next_reference_m`` (r_{k+1}) is used only by the ``central`` feedforward scheme.
        ``added_command_N`` joins the force command F_cmd like the feedforward (a learned feedforward, ILC);
        ``excitation_N`` joins the main coil's force after the controller, at the plant input (a measurement
        excitation, which the feedback then sees as a disturbance).
        """
        c = self.config
        y = encoder_count * c.encoder_resolution_m
        f_ff = self.feedforward.step(reference_m, next_reference_m) + added_command_N
        f_fb = self.feedback.step(reference_m - y)
        f_cmd = f_ff + f_fb
        i_main = self.to_current.current(f_cmd + excitation_N, y)
        v1 = -c.drive.voltage(i_main)
        code1 = c.dac.code(v1)
        if c.ecoil and c.micro_coil is not None:  # the e-coil's PI drives the micro coil's own drive
            f_meas, f_e = self.electronic_coil.step(y, f_cmd)
            i_e = f_e / c.micro_coil.force_constant_N_per_A
            code2 = self._ecoil_dac.code(c.micro_coil.voltage(f_e))
        elif c.ecoil:
            f_meas, f_e = self.electronic_coil.step(y, f_cmd)
            i_e = (self.to_current.current(f_e, y) if c.ecoil_force_sign == "own"
                   else self.to_current.share(f_e, f_cmd + f_e, y))
            v2 = -c.gain_A * c.drive.voltage(i_e, include_offset=False)
            if c.dac1_rounding_to_dac2:  # the summer adds V2 / A to V1: A times DAC1's rounding cancels it
                v2 += c.gain_A * (v1 - code1 * c.dac.lsb_V)
            code2 = self._ecoil_dac.code(v2)
        else:
            f_meas = f_e = i_e = 0.0
            code2 = 0
        self.last = ControllerSignals(f_ff, f_fb, f_cmd, f_meas, f_e, i_main, i_e, code1, code2)
        return code1, code2


@dataclass
class WrappedStageController:
    """The part ZPETC and ILC share: a ``StageController`` they feed, its signals as theirs (``last``), and the
    sample index into the reference they planned; ``reset()`` restarts all three."""

    config: StageControllerConfig
    table: ForceConstantTable
    inner: StageController = field(init=False)
    last: ControllerSignals | None = field(default=None, init=False)
    _sample: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        self.inner = StageController(self.config, self.table)

    def reset(self) -> None:
        self.inner.reset()
        self.last = None
        self._sample = 0

    def _inner_step(self, encoder_count: int, reference_m: float, next_reference_m: float | None,
                    added_command_N: float = 0.0) -> tuple[int, int]:
        codes = self.inner.step(encoder_count, reference_m, next_reference_m, added_command_N=added_command_N)
        self.last = self.inner.last
        return codes
