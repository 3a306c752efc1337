"""The twin's one parameter set: frozen dataclasses with the paper's values and a provenance per value.

Every field carries ``metadata["source"]`` (paper section, or "assumed: why", or "calibrated").
Values calibrated by ``twin calibrate`` live in ``assets/calibrated.toml`` and are applied on top
of the dataclass defaults by ``TwinParams.default()``; nothing else is tuned. Overrides come from a TOML
file or keyword arguments with dotted keys (``{"mechanics.stiffness_N_per_m": 1700}``).
SI units throughout; a field's name carries its unit.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Iterator

from controllers.daq import BITS, DESIGN_BITS, HALF_RANGE_V
from controllers.errors import ConfigError, check_choice, check_positive, check_range, read_text
from controllers.pid import FORMS, check_derivative_filter, check_gain
from controllers.plant_inverse import SCHEMES
from controllers.stage_controller import ECOIL_FORCE_SIGNS
from twin import resources

CALIBRATED = "calibrated: assets/calibrated.toml, written by `twin calibrate`"


def _v(default: Any, source: str) -> Any:
    return field(default=default, metadata={"source": source})


def check_gain_A(value: float) -> float:
    """The e-coil's amplification A, positive and finite: the one check of ``control.gain_A``, also of a Scenario's
    ``gain_A`` (``--gain-a``), which is that override."""
    return check_positive("control.gain_A", value, hint="A is the e-coil's amplification, 1 to 100 in Sec. 4.4")


@dataclass(frozen=True)
class Mechanics:
    """The real stage's mechanics (the plant's truth, not the identified model): the head's actual mass, the
    flexures' measured stiffness, the damping, the wire (cable) to the moving coil, the FEA modes 2-5.
    The controller's identified m, c, k are ``Control.model_*`` (docs/design.md, D11)."""

    stroke_m: float = _v(5e-3, "Sec. 5.3, Table 2: +-5 mm (10 mm in all)")
    end_stop_m: float = _v(5.1e-3, "assumed: end stops 0.1 mm beyond the rated stroke; a run that reaches "
                                   "them has diverged")
    head_mass_kg: float = _v(0.089, "Sec. 4.1: actual mass of the moving parts (coil, bobbin, head, scale); "
                                    "the flexures' intermediate stage comes on top")
    damping_N_s_per_m: float = _v(10.0, f"air damping bobbin-pole (Sec. 2.5) plus the flexures' share at low "
                                        f"frequency; {CALIBRATED} on the identification (its c); 10.0 before "
                                        "calibration (assumed: a round value near the identified c)")
    stiffness_N_per_m: float = _v(1652.5, "measured, the flexure assembly: 1655 (Sec. 2.5), 1650 (Sec. 4.1) "
                                          "(FEA 1781, Eq. 1 1836, identified 1691)")
    wire_stiffness_N_per_m: float = _v(0.0, f"the coil's supple wires (Sec. 2.5, 5.1), head to ground; {CALIBRATED} "
                                            "on the identification, bounds [0, 200] N/m")
    wire_hysteresis_N: float = _v(0.0, f"the wires' rate-independent hysteresis (Dahl), saturation force; "
                                       f"{CALIBRATED}, bounds [0, 2e-3] N")
    wire_hysteresis_length_m: float = _v(5e-6, "assumed: the wires' Dahl transition length (force reaches 63 % of "
                                               "saturation after 5 um of travel), microslip of stranded copper")
    mode2_hz: float = _v(117.47, "FEA, Sec. 2.5: second axial mode")
    mode3_hz: float = _v(122.14, "FEA, Sec. 2.5: assigned to the head's torsion about x")
    mode4_hz: float = _v(203.5, "FEA, Sec. 2.5: assigned to the head's tilt about y")
    mode5_hz: float = _v(203.5, "FEA, Sec. 2.5: assigned to the head's tilt about z")
    intermediate_travel_ratio: float = _v(0.5, "assumed: a compound parallelogram's secondary stage travels "
                                               "half the head's stroke (equal inner and outer beams)")
    head_inertia_x_kg_m2: float = _v(1.6e-5, "assumed: coil ring + head plate about the axis, from the meshes' "
                                           "dimensions (r ~ 15-20 mm)")
    head_inertia_yz_kg_m2: float = _v(1.1e-5, "assumed: same assembly about a diameter")
    flexure_damping_ratio: float = _v(0.01, "assumed: material damping of aluminium flexures (loss factor ~0.02); "
                                            "without it the second mode, which barely moves the air damper, rings")
    physics_timestep_s: float = _v(1e-4, "assumed: Ts/10, 49 steps per period of the 203.5 Hz modes")

    def __post_init__(self) -> None:
        check_range("mechanics.stroke_m", self.stroke_m, 1e-6, 0.1, unit="m")
        check_range("mechanics.end_stop_m", self.end_stop_m, self.stroke_m, 0.2, unit="m",
                    hint="the end stops lie beyond the stroke")
        # upper bounds far beyond any flexure stage the model's one-axis chain describes; past them MuJoCo's
        # inertia check or the chain's derivation fails with a message about the model instead of the key
        check_range("mechanics.head_mass_kg", self.head_mass_kg, 1e-4, 10.0, unit="kg", hint="the paper's is 0.089 kg")
        check_range("mechanics.damping_N_s_per_m", self.damping_N_s_per_m, 0.0, 1e4, unit="N s/m")
        check_range("mechanics.stiffness_N_per_m", self.stiffness_N_per_m, 1.0, 1e6, unit="N/m",
                    hint="the flexures' measured stiffness is ~1652 N/m")
        check_range("mechanics.wire_stiffness_N_per_m", self.wire_stiffness_N_per_m, 0.0, 1e4, unit="N/m")
        check_range("mechanics.wire_hysteresis_N", self.wire_hysteresis_N, 0.0, 1.0, unit="N")
        check_positive("mechanics.wire_hysteresis_length_m", self.wire_hysteresis_length_m, unit="m")
        for name in ("head_inertia_x_kg_m2", "head_inertia_yz_kg_m2"):
            check_range(f"mechanics.{name}", getattr(self, name), 1e-9, 1e-1, unit="kg m^2",
                        hint="the head's are about 1e-5 kg m^2")
        check_range("mechanics.physics_timestep_s", self.physics_timestep_s, 1e-6, 1e-3, unit="s",
                    hint="it must divide the 1 ms controller period")
        stable_hz = 1.0 / (math.pi * self.physics_timestep_s)  # explicit stiffness: omega h < 2
        for name in ("mode2_hz", "mode3_hz", "mode4_hz", "mode5_hz"):
            hz = getattr(self, name)
            check_range(f"mechanics.{name}", hz, 1e-3, stable_hz, unit="Hz",
                        hint=f"{stable_hz:.0f} Hz = 1 / (pi h) is where the {self.physics_timestep_s:g} s physics "
                             "step turns unstable; lower mechanics.physics_timestep_s for a stiffer mode"
                        if isinstance(hz, (int, float)) and hz > stable_hz else "")
        check_range("mechanics.flexure_damping_ratio", self.flexure_damping_ratio, 0.0, 0.2)
        check_range("mechanics.intermediate_travel_ratio", self.intermediate_travel_ratio, 0.01, 0.99)


@dataclass(frozen=True)
class Coil:
    """The voice coil and its force constant (Sec. 2.2, 2.4, 3.1, 3.2)."""

    turns: int = _v(480, "Sec. 2.2")
    resistance_ohm: float = _v(11.9, "Sec. 3.1")
    inductance_H: float = _v(1.060e-3, "Sec. 3.1")
    gap_field_T: float = _v(0.27, "Sec. 2.2")
    mean_circumference_m: float = _v(30.5e-3, "Sec. 2.2 ('averaged circumference'; only a mean diameter "
                                              "of 30.5 mm gives N ~ 393, docs/design.md, D9)")
    force_table: str = _v("assets/force_constant.csv", "shaped as Sec. 2.4/3.2 describe; asymmetry calibrated "
                                                       "on the ablation (docs/design.md, D7)")
    gap_widening_per_A: float = _v(0.0, "option (Sec. 2.4: saturation widens the push/pull gap at high "
                                        "current); off by default: the paper gives no number")
    asymmetry_knee_A: float = _v(0.2e-3, f"{CALIBRATED} (docs/design.md, D7): the push/pull gap grows from 0 at "
                                        "i = 0 (a force even in i, Sec. 2.4) to the measured table's (Fig. 6a) "
                                        "above a few knee currents; 0 is a hard switch")

    def __post_init__(self) -> None:
        check_range("coil.turns", self.turns, 1, 1e5)
        check_positive("coil.inductance_H", self.inductance_H, unit="H")
        check_positive("coil.gap_field_T", self.gap_field_T, unit="T")
        check_positive("coil.mean_circumference_m", self.mean_circumference_m, unit="m")
        check_range("coil.gap_widening_per_A", self.gap_widening_per_A, 0.0, 1.0, unit="1/A")
        check_range("coil.asymmetry_knee_A", self.asymmetry_knee_A, 0.0, 1.0, unit="A",
                    hint="0 is a hard switch by the current's sign; the table's constants hold for |i| >> it")
        check_positive("coil.resistance_ohm", self.resistance_ohm, unit="ohm")


@dataclass(frozen=True)
class CurrentDrive:
    """The TA115 linear current drive (Sec. 3.1, 3.3)."""

    transconductance_A_per_V: float = _v(0.4217, "Sec. 3.1")
    offset_A: float = _v(-0.005, "Sec. 3.1")
    bandwidth_hz: float = _v(5000.0, "Sec. 3.1")
    current_limit_A: float = _v(4.0, "Sec. 3.3")
    compliance_voltage_V: float = _v(24.0, "assumed: TA115 fed by the 0-30 V UTP8305B at 24 V; the coil "
                                           "voltage R*i + Kf*v must stay inside it")
    deadband_A: float = _v(0.0, "option, assumed: a crossover dead band of the output stage, the commanded current's "
                                "half-width (A) that gives no output, beyond it the output is short by it (Sec. 5.1: "
                                "the e-coil needs a drive 'without a dead band'; the TA115 is linear); 0 by default")

    def __post_init__(self) -> None:
        check_positive("drive.transconductance_A_per_V", self.transconductance_A_per_V, unit="A/V")
        check_range("drive.deadband_A", self.deadband_A, 0.0, 0.5, unit="A",
                    hint="a dead band is a half-width >= 0; the study sweeps 0-20 mA")
        check_positive("drive.bandwidth_hz", self.bandwidth_hz, unit="Hz")
        check_range("drive.current_limit_A", self.current_limit_A, 1e-3, 4.0, unit="A",
                    hint="the TA115 delivers at most 4 A")
        check_positive("drive.compliance_voltage_V", self.compliance_voltage_V, unit="V")

    @property
    def time_constant_s(self) -> float:
        """First-order time constant of the drive, 1/(2 pi f_bw) = 31.8 us at 5 kHz."""
        import math
        return 1.0 / (2.0 * math.pi * self.bandwidth_hz)


@dataclass(frozen=True)
class Dacs:
    """The two DAC channels of the NI 6229 (Sec. 2.2, 3.3)."""

    bits: int = _v(16, "Sec. 2.2")
    half_range_V: float = _v(10.0, "Sec. 2.2")
    inl_lsb: float = _v(0.0, "option: peak integral nonlinearity (bow), LSB; off by default")
    dnl_lsb: float = _v(0.0, "option: rms differential nonlinearity per code, LSB; off by default")
    dac2_bits: int | None = _v(None, "None = dac.bits (Sec. 2.2: both channels of the NI 6229); option: DAC2's own "
                                     "resolution, 8-24 bits (Sec. 5.1: a lower-resolution DAC for the e-coil)")

    def __post_init__(self) -> None:
        check_range("dac.bits", self.bits, *BITS)
        if self.dac2_bits is not None:
            check_range("dac.dac2_bits", self.dac2_bits, *DESIGN_BITS, hint="a real DAC has 8 to 24 bits")
        check_range("dac.half_range_V", self.half_range_V, *HALF_RANGE_V, unit="V")
        check_range("dac.inl_lsb", self.inl_lsb, 0.0, 16.0, unit="LSB")
        check_range("dac.dnl_lsb", self.dnl_lsb, 0.0, 4.0, unit="LSB")


@dataclass(frozen=True)
class SummingAmplifier:
    """U1/U2 buffers and the U3 inverting summer, Eq. 4 (Sec. 2.3)."""

    r1_ohm: float = _v(10e3, "Sec. 2.3")
    rf_ohm: float = _v(10e3, "Sec. 2.3")
    r2_ohm: float | None = _v(None, "Sec. 2.3: 470 kOhm for A = 47; None means R2 = A * RF so that the "
                                    "attenuation equals the software gain (docs/design.md, D5)")
    resistor_tolerance: float = _v(0.0, "option: 1 % parts (Sec. 2.3) drawn uniformly per run; off by default")
    rail_V: float = _v(15.0, "Sec. 2.3: +-15 V supplies")

    def __post_init__(self) -> None:
        for n in ("r1_ohm", "rf_ohm"):
            check_positive(f"summing.{n}", getattr(self, n), unit="ohm")
        if self.r2_ohm is not None:
            check_positive("summing.r2_ohm", self.r2_ohm, unit="ohm")
        check_range("summing.resistor_tolerance", self.resistor_tolerance, 0.0, 0.1)
        check_positive("summing.rail_V", self.rail_V, unit="V")

    def built_r2_ohm(self, gain_A: float) -> float:
        """R2 (ohm) of a board built for the software gain ``gain_A``: ``r2_ohm`` if fixed, else A RF (D5)."""
        return self.r2_ohm if self.r2_ohm is not None else gain_A * self.rf_ohm


@dataclass(frozen=True)
class Encoder:
    """Renishaw RGH240 (Sec. 3.3, 4.3)."""

    resolution_m: float = _v(10e-9, "Sec. 3.3")
    max_speed_m_per_s: float = _v(0.065, "Sec. 4.3")

    def __post_init__(self) -> None:
        check_positive("encoder.resolution_m", self.resolution_m, unit="m")
        check_positive("encoder.max_speed_m_per_s", self.max_speed_m_per_s, unit="m/s")


@dataclass(frozen=True)
class Disturbance:
    """One disturbance: white noise of rms ``level`` held per controller sample, plus a constant ``offset``."""

    enabled: bool = True
    level: float = 0.0
    offset: float = 0.0


@dataclass(frozen=True)
class Disturbances:
    """d1-d7 where Sec. 3.3 puts them; units per entry."""

    d1: Disturbance = _v(Disturbance(), "DAC1 output noise (V rms) beyond its quantization; none known")
    d2: Disturbance = _v(Disturbance(), "U1/U2 buffer noise and offset (V); none: the AD817s are offset-trimmed (Sec. 2.3)")
    d3: Disturbance = _v(Disturbance(), f"current-drive output noise (A rms); {CALIBRATED}")
    d4: Disturbance = _v(Disturbance(), "relative error of the plant's force constant against the measured table "
                                        "(Sec. 3.2: 'measurement errors'); offset 0: the table is the measured "
                                        "force constant (Fig. 6a); level: rms drawn once per run")
    d5: Disturbance = _v(Disturbance(), f"environmental force on the head (N rms); {CALIBRATED}")
    d6: Disturbance = _v(Disturbance(), "DAC2 output noise (V rms) beyond its quantization; none known")
    d7: Disturbance = _v(Disturbance(), "U3 summer output noise and offset (V); none: offset-trimmed (Sec. 2.3)")

    def __post_init__(self) -> None:  # here, not in Disturbance, so that an error names which of d1-d7
        for f in fields(self):
            check_range(f"disturbances.{f.name}.level", getattr(self, f.name).level, 0.0, 1e3)
        # a force-constant error: at -1 the coil would push nothing; +-50 % is far beyond the 7 % unit-to-unit
        # spread of Sec. 3.2 (assets/tolerances.toml)
        check_range("disturbances.d4.offset", self.d4.offset, -0.5, 0.5,
                    hint="it is the plant's relative force-constant error, +-50 % at most")

    @property
    def force_gain(self) -> float:
        """The plant's force over its table's, 1 + d4's offset (d4's spread is drawn per run on top)."""
        return 1.0 + (self.d4.offset if self.d4.enabled else 0.0)


@dataclass(frozen=True)
class Environment:
    """The floor's vibration as the isolation table passes it to the stage's base (``twin.hardware.environment``):
    the source Sec. 3.3 names for d5, slow and narrow-band where d5 is white."""

    floor_accel_rms_m_per_s2: float = _v(0.0, f"the floor's horizontal acceleration, white and held per sample "
                                              f"(m/s^2 rms); {CALIBRATED} on the fit set, bounds [0, 0.03]")
    table_mode_hz: float = _v(2.0, "assumed: passive (pneumatic or elastomer) isolation tables of the QD01's class "
                                   "(Sec. 3.3) have their horizontal mode at 1.5-3 Hz")
    table_damping_ratio: float = _v(0.1, "assumed: an isolator's damping of a few to 20 % of critical; 0.1 in between")

    def __post_init__(self) -> None:
        check_range("environment.floor_accel_rms_m_per_s2", self.floor_accel_rms_m_per_s2, 0.0, 1.0, unit="m/s^2",
                    hint="a lab floor moves at 1e-4 to 1e-2 m/s^2; 1 m/s^2 would shake things off the table")
        check_range("environment.table_mode_hz", self.table_mode_hz, 0.1, 100.0, unit="Hz",
                    hint="an isolation table's mode lies at a few Hz")
        check_range("environment.table_damping_ratio", self.table_damping_ratio, 1e-3, 2.0,
                    hint="a fraction of critical damping")


@dataclass(frozen=True)
class MicroCoil:
    """A physical micro coil (Sec. 2.3's homogeneous alternative to the e-coil), off by default: a second winding
    on the bobbin with its own linear drive fed by DAC2, driven by the e-coil's PI in place of the summer.
    Its force constant over the stroke follows the air gap's field (``twin.plant.micro_coil``)."""

    enabled: bool = _v(False, "option: DAC2 drives the micro coil's own drive instead of the summer; off by default")
    force_constant_N_per_A: float = _v(0.29, "Sec. 2.3, Eq. 2: 0.29 N/A for 20 nm per DAC LSB (B l N = 0.27 T x "
                                             "pi 30.5 mm x 12 turns = 0.31 N/A): its value inside the gap")
    width_m: float = _v(4.2e-3, "assumed: 12 turns of the main coil's 0.35 mm wire in one layer (Sec. 2.2)")
    centre_offset_m: float = _v(0.0, "assumed: wound over the middle of the main coil, at the magnets' axial centre "
                                     "(the position that keeps it in the gap over the whole stroke, Sec. 2.3)")
    gap_length_m: float = _v(28e-3, "assumed: the magnets' axial length in the meshes (twin/plant/geometry.py), "
                                    "the effective air gap")
    fringe_m: float = _v(3.6e-3, "assumed: the gap field falls from full to zero over one radial gap width "
                                 "(magnet 17.2 mm to centre pole 13.6 mm) about each magnet end")
    transconductance_A_per_V: float = _v(CurrentDrive.transconductance_A_per_V,
                                         "assumed: a second TA115 like the main one (Sec. 3.1)")
    current_limit_A: float = _v(4.0, "assumed: a TA115 (Sec. 3.3)")
    bandwidth_hz: float = _v(5000.0, "assumed: a TA115 (Sec. 3.1)")

    def __post_init__(self) -> None:
        check_range("micro_coil.force_constant_N_per_A", self.force_constant_N_per_A, 1e-4, 100.0, unit="N/A",
                    hint="a force constant is > 0; Eq. 2 gives 0.29 N/A")
        check_range("micro_coil.width_m", self.width_m, 1e-4, 0.05, unit="m")
        check_range("micro_coil.centre_offset_m", self.centre_offset_m, -0.05, 0.05, unit="m")
        check_range("micro_coil.gap_length_m", self.gap_length_m, 1e-3, 0.1, unit="m")
        check_range("micro_coil.fringe_m", self.fringe_m, 1e-5, 0.02, unit="m")
        check_positive("micro_coil.transconductance_A_per_V", self.transconductance_A_per_V, unit="A/V")
        check_range("micro_coil.current_limit_A", self.current_limit_A, 1e-3, 4.0, unit="A")
        check_positive("micro_coil.bandwidth_hz", self.bandwidth_hz, unit="Hz")

    @property
    def time_constant_s(self) -> float:
        return 1.0 / (2.0 * math.pi * self.bandwidth_hz)


COPPER_J_PER_KG_K, ALUMINIUM_J_PER_KG_K, STEEL_J_PER_KG_K, NDFEB_J_PER_KG_K = 385.0, 900.0, 486.0, 440.0


@dataclass(frozen=True)
class CoilThermal:
    """The coil's heat (Sec. 1, 2.2: "excessive heat generated by the coil"): a lumped chain winding -> bobbin/head
    -> motor case -> ambient, read by the coil-heating study only (every other run is at 20 C). Capacities
    (J/K) from the meshes' volumes x densities (twin/plant/geometry.py) x specific heats; conductances (W/K)
    assumed from the parts' contact areas, with bounds."""

    winding_J_per_K: float = _v(34.92e-3 * COPPER_J_PER_KG_K, "the meshes: coil 34.92 g of copper (fill 0.8) x "
                                                              "385 J/(kg K)")
    head_J_per_K: float = _v((6.71e-3 + 21.1e-3 + 1.76e-3) * ALUMINIUM_J_PER_KG_K,
                             "the meshes: bobbin 6.71 g, head 21.1 g, ruler holder 1.76 g of aluminium x 900 J/(kg K)")
    case_J_per_K: float = _v((56.87e-3 + 139.96e-3 + 200.89e-3) * STEEL_J_PER_KG_K + 86.16e-3 * NDFEB_J_PER_KG_K,
                             "the meshes: back plate, case, centre pole 397.7 g of steel x 486 J/(kg K), six "
                             "magnets 86.2 g of NdFeB x 440 J/(kg K)")
    winding_to_head_W_per_K: float = _v(4.0, "assumed: the winding's 3.9e-3 m^2 on the bobbin through ~0.6 mm of "
                                             "enamel and varnish at ~0.6 W/(m K); bounds [1, 20]")
    head_to_case_W_per_K: float = _v(0.3, "assumed: the air gaps to the magnets (1.3 mm) and the centre pole "
                                          "(0.4 mm) at 0.026 W/(m K) (0.3 W/K) and the flexures; bounds [0.05, 2]")
    case_to_ambient_W_per_K: float = _v(0.5, "assumed: natural convection off the case (~0.01 m^2 at 10 W/(m^2 K)) "
                                             "and conduction into the frame; bounds [0.05, 5]")
    ambient_C: float = _v(20.0, "assumed: a 20 C laboratory, where coil.resistance_ohm was measured (Sec. 3.1)")
    resistance_per_K: float = _v(0.0039, "copper: +0.39 %/K about 20 C (the 11.9 ohm of Sec. 3.1)")
    force_constant_per_K: float = _v(-0.001, "assumed: NdFeB remanence about -0.1 %/K (N42: -0.11 to -0.12 %/K); "
                                             "the magnets are at the motor case's temperature")

    def __post_init__(self) -> None:
        for name in ("winding_J_per_K", "head_J_per_K", "case_J_per_K"):
            check_range(f"thermal.{name}", getattr(self, name), 1e-3, 1e5, unit="J/K",
                        hint="a heat capacity is > 0")
        for name, low, high in (("winding_to_head_W_per_K", 1.0, 20.0), ("head_to_case_W_per_K", 0.05, 2.0),
                                ("case_to_ambient_W_per_K", 0.05, 5.0)):
            check_range(f"thermal.{name}", getattr(self, name), low, high, unit="W/K",
                        hint="a thermal conductance is > 0, inside its assumed bounds")
        check_range("thermal.ambient_C", self.ambient_C, -20.0, 60.0, unit="C")
        check_range("thermal.resistance_per_K", self.resistance_per_K, 0.0, 0.01, unit="1/K")
        check_range("thermal.force_constant_per_K", self.force_constant_per_K, -0.01, 0.0, unit="1/K")

    @property
    def capacities_J_per_K(self) -> tuple[float, float, float]:
        return self.winding_J_per_K, self.head_J_per_K, self.case_J_per_K

    @property
    def conductances_W_per_K(self) -> tuple[float, float, float]:
        """Node i to node i + 1, the last node to ambient."""
        return self.winding_to_head_W_per_K, self.head_to_case_W_per_K, self.case_to_ambient_W_per_K


@dataclass(frozen=True)
class Control:
    """The controller software's settings (Sec. 3.3, 4.2); see ``controllers.StageControllerConfig``."""

    kp: float = _v(15.0, "Sec. 4.2 (125 at 5 Hz, 175 at 10 Hz)")
    ki: float = _v(11500.0, "Sec. 4.2")
    kd: float = _v(1.0, "Sec. 4.2")
    derivative_filter_per_s: float = _v(100.0, f"not in the paper (docs/design.md, D2): {CALIBRATED}; 100 (Simulink's "
                                              "default) before calibration")
    pid_form: str = _v("printed", "Sec. 3.3 as printed (docs/design.md, D1); 'parallel' optional")
    ecoil_kp: float = _v(1.0, "Sec. 4.2")
    ecoil_ki: float = _v(19.0, "Sec. 4.2")
    gain_A: float = _v(47.0, "Sec. 2.3, 4.2")
    feedforward_scheme: str = _v("backward", "docs/design.md, D3; 'central' uses the next reference sample")
    force_to_current: bool = _v(True, "Sec. 3.2")
    dac1_rounding_to_dac2: bool = _v(False, "beyond the paper (off: its architecture): DAC1's rounding re-sent on "
                                            "the A-times finer DAC2 (controllers.StageController)")
    ecoil_force_sign: str = _v("total", "a reading of Fig. 7 chosen on the fit set (docs/design.md, D15): the "
                                        "e-coil's force is converted with the constant of the total force's sign "
                                        "('total', the coil's), not its own ('own')")
    average_N_per_A: float = _v(13.5, "Sec. 3.2: measured average")
    force_table: str | None = _v(None, "the controller's own table; None = the plant's table (docs/design.md, D7)")
    model_mass_kg: float = _v(0.085, "identified, Sec. 4.1: the controller's model (the plant: mechanics.*)")
    model_damping_N_s_per_m: float = _v(9.243, "identified, Sec. 4.1")
    model_stiffness_N_per_m: float = _v(1691.0, "identified, Sec. 4.1")
    transconductance_A_per_V: float | None = _v(None, "None = drive.transconductance_A_per_V, as measured (Sec. 3.1)")
    drive_offset_A: float | None = _v(None, "None = drive.offset_A, as measured (Sec. 3.1)")
    sample_time_s: float = _v(1e-3, "Sec. 3.1: 1 kHz")
    force_constant_scale: float = _v(1.0, "the controller's Kf over its table's (and the average's): 1; a "
                                          "temperature compensation sets 1 + thermal.force_constant_per_K x (its "
                                          "estimate of the magnets' temperature - 20 C)")

    def __post_init__(self) -> None:
        check_range("control.force_constant_scale", self.force_constant_scale, 0.5, 1.5)
        check_range("control.sample_time_s", self.sample_time_s, 1e-5, 0.1, unit="s", hint="the paper's loop runs at 1 ms")
        for name in ("kp", "ki", "kd", "derivative_filter_per_s", "ecoil_kp", "ecoil_ki"):
            check_gain(f"control.{name}", getattr(self, name))
        check_derivative_filter(self.derivative_filter_per_s, self.sample_time_s, self.kd,
                                n_name="control.derivative_filter_per_s", ts_name="control.sample_time_s")
        check_choice("control.pid_form", self.pid_form, FORMS)
        check_choice("control.feedforward_scheme", self.feedforward_scheme, SCHEMES)
        check_choice("control.ecoil_force_sign", self.ecoil_force_sign, ECOIL_FORCE_SIGNS)
        check_gain_A(self.gain_A)
        check_positive("control.average_N_per_A", self.average_N_per_A, unit="N/A")
        check_positive("control.model_mass_kg", self.model_mass_kg, unit="kg")
        check_range("control.model_damping_N_s_per_m", self.model_damping_N_s_per_m, 0.0, 1e4, unit="N s/m")
        check_positive("control.model_stiffness_N_per_m", self.model_stiffness_N_per_m, unit="N/m")
        if self.transconductance_A_per_V is not None:
            check_positive("control.transconductance_A_per_V", self.transconductance_A_per_V, unit="A/V")


@dataclass(frozen=True)
class Safety:
    """The controller's safety layer (``controllers.safety``); the paper describes none: all assumed."""

    tracking_error_m: float = _v(5e-6, "assumed: above the 0.9-2.2 um a 5 mN wire snag gives at the default gains "
                                       "and the < 0.3 um of the paper's runs after start-up; lower it for a nanometre "
                                       "job (0.3 um catches a 50-count encoder glitch on a staircase)")
    tracking_error_lag_s: float = _v(3e-3, "assumed: a loop tracking a moving reference lags it ~1.5 samples (the 5 mm "
                                           "step: 91 um at 62.5 mm/s); twice that")
    speed_hold_s: float = _v(0.05, "assumed: the reference's peak speed is held while the loop settles (~50 ms)")
    dac_end_s: float = _v(0.02, "assumed: DAC1 at its end for 20 ms means the main coil cannot follow")
    frozen_count_s: float = _v(0.01, "assumed: 10 samples without a count ...")
    frozen_reference_m: float = _v(1e-7, "... while the reference moved 10 counts: the encoder stopped")

    def __post_init__(self) -> None:
        for name in ("tracking_error_m", "speed_hold_s", "dac_end_s", "frozen_count_s", "frozen_reference_m"):
            check_positive(f"safety.{name}", getattr(self, name))
        check_range("safety.tracking_error_lag_s", self.tracking_error_lag_s, 0.0, 1.0, unit="s")


@dataclass(frozen=True)
class Protocol:
    """How the experiments run what the paper describes in words only: the staircases of Sec. 4.4 (Figs. 12-13)."""

    staircase_dwell_s: float = _v(0.2, "assumed: Sec. 4.4 and Figs. 12-13 state no dwell per stair; 0.2 s is four "
                                       "times the ~50 ms the loop takes to absorb a stair's feedforward pulse, so "
                                       "each stair has a standstill half for the resolution's criterion "
                                       "(docs/design.md, Assumptions: the staircase protocol)")
    staircase_transition_s: float = _v(0.05, "assumed: the first 50 ms after each stair, where DAC1 rounds the "
                                             "feedforward's acceleration pulse, are reported as the staircase "
                                             "RMSE's transition part, the rest as its standstill part")

    def __post_init__(self) -> None:
        check_range("protocol.staircase_dwell_s", self.staircase_dwell_s, 0.01, 10.0, unit="s",
                    hint="a stair must hold for at least 10 samples of the 1 kHz loop")
        check_range("protocol.staircase_transition_s", self.staircase_transition_s, 0.001,
                    self.staircase_dwell_s, unit="s", hint="the transition part lies within one dwell")


SECTIONS = {"mechanics": Mechanics, "coil": Coil, "drive": CurrentDrive, "dac": Dacs,
            "summing": SummingAmplifier, "encoder": Encoder, "disturbances": Disturbances, "control": Control,
            "safety": Safety, "protocol": Protocol, "micro_coil": MicroCoil, "thermal": CoilThermal,
            "environment": Environment}


@dataclass(frozen=True)
class TwinParams:
    """All parameters of one twin; ``TwinParams.default()`` includes the calibrated values."""

    mechanics: Mechanics = Mechanics()
    coil: Coil = Coil()
    drive: CurrentDrive = CurrentDrive()
    dac: Dacs = Dacs()
    summing: SummingAmplifier = SummingAmplifier()
    encoder: Encoder = Encoder()
    disturbances: Disturbances = Disturbances()
    control: Control = Control()
    safety: Safety = Safety()
    protocol: Protocol = Protocol()
    micro_coil: MicroCoil = MicroCoil()
    thermal: CoilThermal = CoilThermal()
    environment: Environment = Environment()

    @classmethod
    def default(cls) -> "TwinParams":
        """Paper values plus ``assets/calibrated.toml`` (if present)."""
        base = cls()
        path = resources.calibrated_path()
        if path.is_file():
            base = base.with_overrides(read_toml(path))
        return base

    @classmethod
    def from_toml(cls, path: str | Path) -> "TwinParams":
        """Defaults overridden by the TOML file at ``path`` (tables named like the sections)."""
        return cls.default().with_overrides(toml_overrides(path))

    def with_overrides(self, overrides: dict[str, Any] | None = None, **dotted: Any) -> "TwinParams":
        """A copy with values replaced; keys are nested tables or dotted ('control.kp', 'disturbances.d3.level')."""
        flat = dict(_flatten(overrides or {}))
        flat.update({k.replace("__", "."): v for k, v in dotted.items()})
        result = self
        for key, value in flat.items():
            result = _replace_path(result, key.split("."), value, key)
        return result

    def describe(self) -> Iterator[tuple[str, Any, str]]:
        """(dotted key, value, source) for every parameter."""
        yield from _describe(self, "")

    def resolve(self, path: str) -> Path:
        """A data path of a parameter (``assets/NAME``: packaged data; other relative paths: the cwd)."""
        return resources.resolve(path)


def toml_overrides(path: str | Path) -> dict[str, Any]:
    """The overrides of a TOML parameter file as dotted keys; relative file paths in it are from its folder."""
    return anchor_paths(flatten_overrides(read_toml(path)), Path(path).parent)


PATH_PARAMETERS = ("coil.force_table", "control.force_table")  # the parameters whose values name files


def anchor_paths(overrides: dict[str, Any], folder: str | Path) -> dict[str, Any]:
    """Dotted ``overrides`` with the relative file paths of ``PATH_PARAMETERS`` made absolute from ``folder``: a
    TOML file's own folder, the current one for ``--set``; ``assets/NAME`` (packaged data) and none stay."""
    def anchored(key: str, value: str) -> str:
        if value.startswith(resources.ASSET_PREFIX) or value.strip().lower() in ("", "none"):
            return value
        return anchor_path(value, folder, f"parameter {key!r}")
    return {k: anchored(k, v) if k in PATH_PARAMETERS and isinstance(v, str) else v for k, v in overrides.items()}


def anchor_path(value: str, folder: str | Path, what: str) -> str:
    """``value`` (a file path, ``~`` expanded) as an absolute path, a relative one from ``folder``."""
    try:
        return str(Path(folder, Path(value).expanduser()).resolve())  # an absolute value replaces the folder
    except (ValueError, RuntimeError, OSError) as exc:  # a NUL byte, an unknown ~user
        raise ConfigError(f"{what} must name a file, got {value!r} ({exc})") from None


def flatten_overrides(overrides: dict[str, Any]) -> dict[str, Any]:
    """Nested tables (``{"control": {"kp": 5}}``) and dotted keys alike as dotted keys."""
    return dict(_flatten(overrides))


TRUE_WORDS, FALSE_WORDS = ("true", "yes", "on", "1"), ("false", "no", "off", "0")


def parse_bool(value: Any, name: str) -> bool:
    """A strict boolean: True/False, 1/0, or one of the words true/false, yes/no, on/off; anything else is refused."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    if isinstance(value, str):
        word = value.strip().lower()
        if word in TRUE_WORDS:
            return True
        if word in FALSE_WORDS:
            return False
    raise ConfigError(f"{name} must be true or false, got {value!r}")


def read_toml(path: str | Path, kind: str = "parameter") -> dict[str, Any]:
    """A TOML file's tables; a missing, non-UTF-8 or malformed ``kind`` file is a ``ConfigError`` naming it."""
    text = read_text(path, kind)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not a valid TOML file: {exc}") from None


def _flatten(d: dict[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            yield from _flatten(v, key + ".")
        else:
            yield key, v


def _replace_path(obj: Any, parts: list[str], value: Any, full: str) -> Any:
    names = {f.name: f for f in fields(obj)}
    head = parts[0]
    if head not in names:
        raise ConfigError(f"unknown parameter {full!r}: {head!r} is not one of {sorted(names)}")
    current = getattr(obj, head)
    if len(parts) == 1:
        if dataclasses.is_dataclass(current):
            raise ConfigError(f"parameter {full!r} is a group; set one of its fields "
                              f"{[f.name for f in fields(current)]}")
        new = _coerce(value, names[head].type, full)
    else:
        if not dataclasses.is_dataclass(current):
            raise ConfigError(f"unknown parameter {full!r}: {head!r} has no sub-fields")
        new = _replace_path(current, parts[1:], value, full)
    return dataclasses.replace(obj, **{head: new})


def _coerce(value: Any, declared: Any, key: str) -> Any:
    """``value`` as the field's declared type (``"float"``, ``"bool"``, ``"str | None"``, ...), strictly."""
    text = declared if isinstance(declared, str) else getattr(declared, "__name__", str(declared))
    kinds = [k.strip() for k in text.split("|")]
    optional = "None" in kinds
    kind = next((k for k in kinds if k != "None"), "")
    if value is None or (optional and isinstance(value, str) and value.strip().lower() in ("none", "")):
        if optional:
            return None
        raise ConfigError(f"parameter {key!r} must be a {kind}, got no value")
    if kind == "bool":
        return parse_bool(value, f"parameter {key!r}")
    if kind in ("int", "float"):
        try:
            if isinstance(value, bool):
                raise ValueError
            number = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"parameter {key!r} must be {'an integer' if kind == 'int' else 'a number'}, "
                              f"got {value!r}") from None
        if not math.isfinite(number):
            raise ConfigError(f"parameter {key!r} must be a finite number, got {value!r}")
        if kind == "int":
            if number != int(number):
                raise ConfigError(f"parameter {key!r} must be an integer, got {value!r}")
            return int(number)
        return number
    if kind == "str":
        if not isinstance(value, str):
            raise ConfigError(f"parameter {key!r} must be a string, got {value!r}")
        return value
    return value


def _describe(obj: Any, prefix: str) -> Iterator[tuple[str, Any, str]]:
    for f in fields(obj):
        value = getattr(obj, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value) and not isinstance(value, Disturbance):
            yield from _describe(value, key + ".")
        else:
            yield key, value, f.metadata.get("source", "")
