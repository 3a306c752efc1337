"""The design-claim studies of issue 28 (dac2-bits, single-dac, drive-deadband, micro-coil, coil-heating): each
option's physics against an independent computation, their refusals, and one quick study end to end."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.errors import ConfigError
from controllers.thermal import ThermalChain
from twin import Twin
from twin.experiments.catalog import Context, get, report_order
from twin.hardware.electronics import CurrentDriveModel, Dac
from twin.params import TwinParams
from twin.plant.geometry import DENSITY, stage_parts
from twin.plant.micro_coil import micro_force_constant


@pytest.mark.parametrize("bits", [8, 12, 16])
def test_dac2_step_is_eq2_over_a(bits):
    """DAC2's LSB through the summer, the drive and Kf moves the head by Eq. 2's x_min / A."""
    p = TwinParams().with_overrides({"dac.dac2_bits": bits})
    dac = Dac(p.dac, bits=p.dac.dac2_bits)
    lsb_V = dac.volts(1)[0] - dac.volts(0)[0]
    a, k, kf, t = 47.0, 1691.0, 13.5, 0.4217
    eq2 = (1 / k) * (1 / 2 ** (bits - 1)) * 10.0 * t * kf / a  # Sec. 2.3, Eq. 2, by hand
    assert lsb_V / a * t * kf / k == pytest.approx(eq2, rel=1e-12)
    assert lsb_V == pytest.approx(20.0 / 2 ** bits)


def test_dead_band_static_offset():
    """Open loop, a dead band of D shortens a held current I by D: the head rests where I - D alone holds it."""
    current, band = 0.1, 5e-3
    with_band = Twin(**{"drive.deadband_A": band})
    trace, _ = with_band.run_open_loop(current, duration=0.6)
    expected = Twin().static_position_m(current - band)  # x = Kf(x) (I - D) / k without any dead band
    assert trace.true_position_m[-50:].mean() == pytest.approx(expected, rel=2e-3)
    drive = CurrentDriveModel(with_band.params.drive, 11.9)
    offset = with_band.params.drive.offset_A
    assert drive.current(0.0, 0.0, 0.0)[0] == 0.0  # the -5 mA offset lies inside the 5 mm dead band
    assert drive.current(1.0, 0.0, 0.0)[0] == pytest.approx(0.4217 + offset - band)


def test_micro_coil_force_constant_over_the_stroke():
    """Centred in the 28 mm gap the 4.2 mm micro coil keeps Eq. 2's 0.29 N/A over +-5 mm; 10 mm off centre, its
    winding crosses the magnets' end, where the field falls linearly over the fringe (by hand: at +5 mm the band
    [12.9, 17.1] mm against a fringe from 12.2 to 15.8 mm)."""
    p = TwinParams()
    stroke = np.linspace(-5e-3, 5e-3, 21)
    assert np.allclose(micro_force_constant(p.micro_coil, stroke), 0.29)
    off = p.with_overrides({"micro_coil.centre_offset_m": 10e-3}).micro_coil
    # the field (15.8 mm - z) / 3.6 mm integrated over [12.9, 15.8] mm, 0 beyond, over the 4.2 mm width
    mean_field = (15.8 - 12.9) ** 2 / (2 * 3.6) / 4.2
    assert micro_force_constant(off, 5e-3, points=2001) == pytest.approx(0.29 * mean_field, rel=1e-3)


def test_micro_coil_holds_the_head():
    """Open loop through DAC2 into the micro coil's drive: the head rests at Kf_micro T V / k."""
    tw = Twin(**{"micro_coil.enabled": True})
    hw = tw.hardware()
    code = 20000
    volts = code * 20.0 / 2 ** 16
    for _ in range(600):
        hw.write_dacs(tw.controller_config().dac.code(-tw.controller_config().drive.voltage(0.0)), code)
        hw.advance()
    k = tw.params.mechanics.stiffness_N_per_m + tw.params.mechanics.wire_stiffness_N_per_m
    assert hw.physics.head_position_m == pytest.approx(0.29 * 0.4217 * volts / k, rel=0.02)


def test_thermal_one_node_closed_form():
    """One node: the steady rise is P R_th and the rise reaches 1 - 1/e of it after C R_th."""
    c, g, power = 50.0, 0.25, 4.7
    chain = ThermalChain([c], [g])
    assert chain.steady_rises_K(power)[0] == pytest.approx(power / g)
    assert chain.time_constants_s[0] == pytest.approx(c / g)
    tau = c / g
    rise = chain.step(power, tau)[0]
    assert rise == pytest.approx(power / g * (1 - math.exp(-1)), rel=1e-12)


def test_thermal_chain_steady_rise_and_joule_heat():
    """The three-node chain's winding rises by P x the sum of the series resistances; the hold's Joule heat is
    I^2 R at 20 C."""
    th = TwinParams().thermal
    chain = ThermalChain(th.capacities_J_per_K, th.conductances_W_per_K)
    current = 0.63
    power = current ** 2 * 11.9  # Sec. 3.1's resistance
    assert power == pytest.approx(4.72, abs=0.01)
    assert chain.steady_rises_K(power)[0] == pytest.approx(power * (1 / 4.0 + 1 / 0.3 + 1 / 0.5))
    for _ in range(20000):  # 20000 s, 35 slowest time constants: the transient has died out
        rises = chain.step(power, 1.0)
    assert rises == pytest.approx(chain.steady_rises_K(power), rel=1e-9)


def test_heat_capacities_follow_the_meshes():
    """The capacities are the meshes' volumes x densities x specific heats."""
    mass = {p.name: abs(p.mesh.volume) * DENSITY[p.material] for p in stage_parts()}
    th = TwinParams().thermal
    assert th.winding_J_per_K == pytest.approx(mass["coil"] * 385.0, rel=1e-3)
    assert th.head_J_per_K == pytest.approx((mass["bobbin"] + mass["head"] + mass["ruler_holder"]) * 900.0, rel=1e-3)
    steel = mass["back_plate"] + mass["motor_case"] + mass["center_pole"]
    magnets = sum(v for n, v in mass.items() if n.startswith("magnet_"))
    assert th.case_J_per_K == pytest.approx(steel * 486.0 + magnets * 440.0, rel=1e-3)


@pytest.mark.parametrize("key, value, words", [
    ("dac.dac2_bits", 7, "[8, 24]"), ("dac.dac2_bits", 25, "[8, 24]"), ("drive.deadband_A", -1e-3, "drive.deadband_A"),
    ("micro_coil.force_constant_N_per_A", 0.0, "micro_coil.force_constant_N_per_A"),
    ("micro_coil.force_constant_N_per_A", -0.29, "micro_coil.force_constant_N_per_A"),
    ("thermal.head_to_case_W_per_K", 0.0, "thermal.head_to_case_W_per_K"),
    ("thermal.case_to_ambient_W_per_K", -1.0, "thermal.case_to_ambient_W_per_K")])
def test_bad_design_parameters_are_refused(key, value, words):
    with pytest.raises(ConfigError, match=r".*") as err:
        TwinParams().with_overrides({key: value})
    assert words in str(err.value) and "\n" not in str(err.value)


def test_bad_study_options_are_refused():
    with pytest.raises(ConfigError, match=r"must be whole numbers in \[8, 24\]"):
        get("dac2-bits")(Context(quick=True), bits=("6",))
    with pytest.raises(ConfigError, match=r"--minutes must be in \[1, 527040\]"):
        get("coil-heating")(Context(quick=True), minutes=0)
    with pytest.raises(ConfigError, match="would take about .* h of wall time .* give --yes"):
        get("coil-heating")(Context(quick=True, workers=2), minutes=200000)
    with pytest.raises(ConfigError, match="thermal capacities and conductances must be > 0"):
        ThermalChain([1.0], [0.0])


def test_design_claims_are_behind_reproduce_design():
    studies = ["dac2-bits", "single-dac", "drive-deadband", "micro-coil", "coil-heating"]
    assert not set(studies) & set(report_order())
    assert report_order(design_claims=True)[-5:] == studies


def test_new_options_are_in_model_info():
    described = {key: source for key, _, source in TwinParams().describe()}
    for key in ("dac.dac2_bits", "drive.deadband_A", "micro_coil.force_constant_N_per_A", "micro_coil.gap_length_m",
                "thermal.winding_to_head_W_per_K", "thermal.force_constant_per_K", "control.force_constant_scale"):
        assert described[key], key
    assert described["drive.deadband_A"].startswith("option, assumed")


def test_coil_heating_quick_end_to_end():
    """Ten minutes of a 5 mm hold and sine: the winding warms, R follows copper's coefficient, Kf the magnets'."""
    d = get("coil-heating")(Context(quick=True, workers=1), minutes=5).data
    assert d["coil_resistance_20C_ohm"] == 11.9
    assert d["hold_power_W"] == pytest.approx(d["hold_current_A"] ** 2 * 11.9, rel=1e-12)
    for r in d["rows"]:
        assert r["resistance_ohm"] == pytest.approx(11.9 * (1 + 0.0039 * (r["winding_C"] - 20.0)), rel=1e-9)
        assert r["kf_scale"] == pytest.approx(1 - 0.001 * (r["case_C"] - 20.0), rel=1e-9)
    hold = [r for r in d["rows"] if r["motion"] == "5 mm hold"]
    assert hold[-1]["winding_C"] > hold[0]["winding_C"] + 5.0
