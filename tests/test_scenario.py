"""The one description of a run (Scenario), strict parameter parsing, and one source for the paper's constants."""
import ast
from pathlib import Path

import numpy as np
import pytest

from controllers.errors import ConfigError
from twin import Sine, TwinParams
from twin.sim.scenario import Scenario

ROOT = Path(__file__).resolve().parent.parent


def test_a_scenario_runs_exactly_as_the_same_keywords(twin):
    """The keywords and the Scenario are one run: the same trace as the same choices made another way (Kp as a
    parameter override), and each choice is taken (a different Kp or e-coil setting gives another trace)."""
    sine = Sine(amplitude=0.5e-3, frequency=5.0)
    by_keywords = twin.run(sine, duration=0.5, kp=125.0, seed=3, ecoil=False)
    by_scenario = twin.run(Scenario(sine, 0.5, kp=125.0, seed=3, ecoil=False))
    by_parameter = twin.run(Scenario(sine, 0.5, seed=3, ecoil=False, overrides={"control.kp": 125.0}))
    for other in (by_scenario, by_parameter):
        np.testing.assert_array_equal(by_keywords.trace.error_m, other.trace.error_m)
        np.testing.assert_array_equal(by_keywords.trace.dac1_code, other.trace.dac1_code)
        assert (other.rmse, other.maxe) == (by_keywords.rmse, by_keywords.maxe)
    assert (by_keywords.controller.pid.kp, by_keywords.ecoil, by_keywords.seed) == (125.0, False, 3)
    for changed in (dict(kp=175.0, ecoil=False), dict(kp=125.0, ecoil=True)):
        other = twin.run(sine, duration=0.5, seed=3, **changed)
        assert np.max(np.abs(other.trace.error_m - by_keywords.trace.error_m)) > 10e-9, changed  # a count
    with pytest.raises(ConfigError, match="not both"):
        twin.run(Scenario(sine, 0.5), kp=3.0)


def test_scenario_overrides_run_on_a_variant_compiled_once(twin):
    sc = Scenario(Sine(amplitude=0.5e-3, frequency=1.0), 0.3, overrides={"control": {"gain_A": 10.0}})
    assert sc.overrides == (("control.gain_A", 10.0),)  # a dict is accepted and stored hashable
    result = twin.run(sc)
    assert result.controller.gain_A == 10.0
    assert twin.variant(sc.overrides) is twin.variant(sc.overrides)
    assert twin.variant(()) is twin


def test_scenario_from_toml_with_units(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[trajectory]\nkind = "sine"\namplitude = "0.5mm"\nfrequency = "10Hz"\n\n'
                    '[run]\nduration = "1500ms"\necoil = false\nseed = 4\n\n[controller]\nkp = 175\n\n'
                    '[parameters]\ncontrol.kd = 0.5\n')
    sc = Scenario.from_toml(path)
    assert (sc.trajectory.amplitude, sc.trajectory.frequency) == (0.5e-3, 10.0)
    assert (sc.duration, sc.ecoil, sc.seed, sc.kp) == (1.5, False, 4, 175.0)
    assert sc.overrides == (("control.kd", 0.5), ("control.kp", 175.0))  # one channel: the control.* keys (D14)


@pytest.mark.parametrize("text, message", [
    ('[trajectory]\nkind = "sin"\n[run]\nduration = 1\n', "kind must be one of"),
    ('[trajectory]\nkind = "sine"\namplitude = "3s"\nfrequency = 1\n[run]\nduration = 1\n', "not a length"),
    ('[trajectory]\nkind = "sine"\namplitude = 1e-4\nfrequency = 1\n[run]\nduration = 1\necoil = "ture"\n',
     "true or false"),
    ('[trajectory]\nkind = "sine"\namplitude = 1e-4\nfrequency = 1\n[run]\nramp_in = "-1s"\n', "ramp-in must be"),
    ('[trajectory]\nkind = "sine"\namplitude = 1e-4\nfrequency = 1\n[run]\nduration = 1\nspeed = 2\n', "unknown key"),
])
def test_bad_scenario_files_are_clear_errors(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        Scenario.from_toml(path)


@pytest.mark.parametrize("value, expected", [("true", True), ("False", False), ("on", True), ("0", False),
                                             (True, True), (0, False)])
def test_booleans_parse_strictly(value, expected):
    assert TwinParams().with_overrides({"control.force_to_current": value}).control.force_to_current is expected


@pytest.mark.parametrize("key, value, message", [
    ("control.force_to_current", "ture", "true or false"), ("control.force_to_current", "maybe", "true or false"),
    ("control.force_to_current", 2, "true or false"), ("control.model_mass_kg", "abc", "must be a number"),
    ("coil.turns", 2.5, "integer"), ("dac.bits", True, "integer"), ("control.kp", "fast", "must be a number"),
])
def test_values_coerce_from_the_declared_type_not_the_current_value(key, value, message):
    with pytest.raises(ConfigError, match=message):
        TwinParams().with_overrides({key: value})
    assert TwinParams().with_overrides({"control.model_mass_kg": "0.09"}).control.model_mass_kg == 0.09
    assert TwinParams().with_overrides({"control.drive_offset_A": "none"}).control.drive_offset_A is None


PAPER_CONSTANTS = {13.5: "average force constant (Sec. 3.2)", 0.4217: "transconductance (Sec. 3.1)",
                   1691.0: "identified stiffness (Sec. 4.1)", 9.243: "identified damping (Sec. 4.1)",
                   11500.0: "PID Ki (Sec. 4.2)", 0.065: "encoder speed (Sec. 4.3)", 0.29: "micro-coil Kf (Sec. 2.3)"}


def test_each_paper_constant_is_written_once_in_the_code():
    """Numeric literals in twin/ and controllers/ (docstrings and comments are text, not values)."""
    seen = {v: [] for v in PAPER_CONSTANTS}
    for path in [*(ROOT / "twin").rglob("*.py"), *(ROOT / "controllers").rglob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and type(node.value) in (int, float) and node.value in seen:
                seen[node.value].append(f"{path.relative_to(ROOT)}:{node.lineno}")
    many = {PAPER_CONSTANTS[v]: places for v, places in seen.items() if len(places) > 1}
    assert not many, f"paper constants written more than once: {many}"


def test_a_controller_choice_has_one_home_the_control_keys():
    """kp=... is the override control.kp (docs/design.md, D14): either spelling gives the same Scenario, and both
    at once with different values are refused."""
    by_keyword = Scenario(Sine(), 2.0, kp=175.0, gain_A=10.0)
    by_override = Scenario(Sine(), 2.0, overrides={"control.kp": 175.0, "control.gain_A": 10.0})
    assert by_keyword == by_override and by_override.kp == 175.0 and by_override.gain_A == 10.0
    assert Scenario(Sine(), 2.0, kp=175.0, overrides={"control.kp": 175.0}) == Scenario(Sine(), 2.0, kp=175.0)
    with pytest.raises(ConfigError, match="kp = 100.0 and the override control.kp = 175.0 disagree"):
        Scenario(Sine(), 2.0, kp=100.0, overrides={"control.kp": 175.0})


def test_a_scenario_file_takes_a_ramp_in_and_the_cli_s_3_s_duration(tmp_path):
    """[run] ramp_in gives the trajectory a smooth start (as --ramp-in); without [run] duration a file runs the
    3 s of `twin run`."""
    from twin.sim.trajectories import RampIn
    path = tmp_path / "s.toml"
    path.write_text('[trajectory]\nkind = "sine"\noffset = "3mm"\n[run]\nramp_in = "200ms"\n')
    sc = Scenario.from_toml(path)
    assert sc.duration == 3.0 and isinstance(sc.trajectory, RampIn) and sc.trajectory.ramp_in_s == 0.2
