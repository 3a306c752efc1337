"""Any user input gives a value or a clear ConfigError, never a traceback (issue 13): properties and the CLI."""
import math

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import run_cli
from controllers.errors import ConfigError
from twin.cli import parse_set
from twin.params import TwinParams
from twin.units import UNITS, parse_quantity

PROPERTY = settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
KEYS = [k for k, _, _ in TwinParams.default().describe()]
numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6))
texts = st.one_of(st.text(max_size=12), numbers.map(repr), st.sampled_from(["true", "ture", "maybe", "nan", "-inf",
                                                                            "1e400", "", "none", "0", "-5"]))


@PROPERTY
@given(number=numbers, unit=st.sampled_from(sorted({u for t in UNITS.values() for u in t}) + ["", "xx"]),
       dimension=st.sampled_from(sorted(UNITS)), junk=st.text(max_size=6))
def test_quantity_parser_gives_a_finite_value_or_a_clear_error(number, unit, dimension, junk):
    for text in (f"{number}{unit}", f"{number}{junk}", junk):
        try:
            value = parse_quantity(text, dimension, name="x")
        except ConfigError as exc:
            assert str(exc).startswith("x: ") and "\n" not in str(exc)
        else:
            assert math.isfinite(value)
            if unit in UNITS[dimension] and text == f"{number}{unit}":
                assert value == pytest.approx(float(number) * UNITS[dimension][unit])


@PROPERTY
@given(key=st.one_of(st.sampled_from(KEYS), st.text(max_size=20)), value=texts)
def test_set_parsing_and_parameter_validation_give_parameters_or_a_clear_error(key, value):
    try:
        params = TwinParams.default().with_overrides(parse_set([f"{key}={value}"]))
    except ConfigError as exc:
        assert "\n" not in str(exc)
    else:
        for k, v, _ in params.describe():
            if isinstance(v, float):
                assert math.isfinite(v), k


@pytest.mark.parametrize("flag", ["ture", "maybe", "2"])
def test_booleans_parse_strictly(flag):
    with pytest.raises(ConfigError, match="must be true or false"):
        TwinParams.default().with_overrides(parse_set([f"control.force_to_current={flag}"]))


BAD = [
    ["model", "info", "--json", "--set", "coil.turns=-5"],
    ["run", "sine", "--frequency", "0.999kHz"],
    ["run", "sine", "--frequency", "500Hz"],
    ["run", "sine", "--set", "control.force_to_current=ture"],
    ["run", "open-loop", "--current", "0.1A", "--seed", "-1"],
    ["run", "random", "--path-seed", "-1"],
    ["run", "sine", "--set", "control.sample_time_s=0"],
    ["run", "sine", "--set", "drive.offset_A=nan"],
    ["run", "sine", "--set", "coil.inductance_H=-1"],
    ["run", "sine", "--set", "coil.gap_field_T=nan"],
    ["run", "sine", "--url", "notaurl", "--connect"],
    ["run", "sine", "--save-trace", "/missing/dir/t.npz"],
    ["run", "sine", "--save", "/missing/x.rrd"],
    ["run", "sine", "--magnify", "0", "--headless"],
    ["experiment", "table1", "--workers", "0"],
    ["run", "sine", "--fault", "coil-open@1s=5V"],
    ["run", "sine", "--fault", "wire-snag@9s=5mN"],
]


@pytest.mark.slow
def test_cli_bad_input_is_one_line_and_exit_2():
    for argv in BAD:
        out = run_cli(*argv, "--quiet")
        assert out.returncode == 2, (argv, out.stdout, out.stderr)
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("twin: error: "), (argv, out.stderr)


def test_negative_quantities_with_units_and_the_greek_mu(tmp_path):
    out = run_cli("run", "open-loop", "--current", "-0.1A", "--duration", "0.05s", "--quiet", "--json")
    assert out.returncode == 0, out.stderr
    assert parse_quantity("500μm", "length") == pytest.approx(5e-4)


def test_staircase_steps_and_open_loop_samples_must_be_whole(twin):
    import numpy as np
    from twin import Staircase
    with pytest.raises(ConfigError, match="whole number of stairs"):
        Staircase(steps=2.5)
    with pytest.raises(ConfigError, match="holds 500"):
        twin.run_open_loop(np.zeros(300), duration=0.5)
