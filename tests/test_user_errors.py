"""Any user input gives a value or a clear ConfigError, never a traceback (issue 13): properties of the parsers,
the CLI's bad-input cases end to end, and the inputs that must give a correct result instead."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import ROOT, run_cli
from controllers.errors import ConfigError
from twin.cli import main
from twin.commands import parse_set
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
@given(item=st.one_of(st.text(max_size=30), st.tuples(st.text(max_size=12), texts).map("=".join)))
def test_set_parsing_gives_overrides_or_a_clear_error(item):
    try:
        overrides = parse_set([item])
    except ConfigError as exc:
        assert "=" not in item and "\n" not in str(exc)
    else:
        key, _, value = item.partition("=")
        assert list(overrides) == [key.strip()]


@PROPERTY
@given(key=st.one_of(st.sampled_from(KEYS), st.text(max_size=20)), value=texts)
def test_parameter_validation_gives_parameters_or_a_clear_error(key, value):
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


@pytest.fixture
def inputs(tmp_path, monkeypatch):
    """A scratch current folder holding the files the bad-input cases name (``{tmp}`` in their arguments)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("")
    (tmp_path / "adir").mkdir()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    (tmp_path / "ture.toml").write_text('[control]\nforce_to_current = "ture"\n')
    (tmp_path / "latin.toml").write_bytes(b"[control]\nkd = 0.5 # caf\xe9\n")
    (tmp_path / "latin.csv").write_bytes(b"time_s,position_m\n# caf\xe9\n0,0\n1,0.0001\n")
    (tmp_path / "latin_kf.csv").write_bytes(b"# caf\xe9\nposition_m,push_N_per_A,pull_N_per_A\n0,13.5,13.5\n")
    (tmp_path / "at3mm.csv").write_text("time_s,position_m\n0,0.003\n1,0.003\n")
    (tmp_path / "bad.csv").write_text("time_s,position_m\n0,0\n0.1,abc\n")
    (tmp_path / "b.toml").write_text("[control]\nkd = 0.5\n")
    sine = '[trajectory]\nkind = "sine"\n[run]\nduration = "0.2s"\n'  # the CLI's default amplitude and frequency
    (tmp_path / "sine_kp.toml").write_text(sine + "[controller]\nkp = -1\n")
    (tmp_path / "sine_param.toml").write_text(sine + "[parameters]\ncontrol.ecoil_kp = -1\n")
    (tmp_path / "sine_fault.toml").write_text(sine.replace("[run]\n", '[run]\nfaults = ["zz"]\n'))
    (tmp_path / "file_nopath.toml").write_text('[trajectory]\nkind = "file"\n[run]\nduration = "0.2s"\n')
    return tmp_path


def _free_port() -> int:
    from twin.viz.streaming import free_loopback_port
    return free_loopback_port()


# (arguments, what the one error line must say: the value given and the allowed range or the cause)
BAD = [
    (["run", "sine", "--frequency", "0.999kHz"], ["3.138 m/s", "encoder's 0.065 m/s"]),
    (["run", "sine", "--frequency", "0.999kHz", "--amplitude", "1nm"], ["999 Hz", "Nyquist frequency 500 Hz"]),
    (["run", "sine", "--frequency", "500Hz", "--amplitude", "10nm"], ["500 Hz is at or above", "below 500Hz"]),
    (["run", "sine", "--frequency", "1kHz", "--amplitude", "1nm"], ["1000 Hz", "Nyquist"]),
    (["run", "staircase", "--dwell", "1e-9"], ["1e-09 s", "at least 1ms"]),
    (["run", "staircase", "--dwell", "0.5ms"], ["0.0005 s", "1 ms sample"]),
    (["run", "sine", "--set", "control.force_to_current=ture"], ["'ture'", "true or false"]),
    (["run", "sine", "--set", "control.force_to_current=maybe"], ["'maybe'", "true or false"]),
    (["run", "sine", "--params", "{tmp}/ture.toml"], ["'ture'", "true or false"]),
    (["run", "sine", "--save-trace", "/missing/dir/t.npz"], ["/missing/dir does not exist"]),
    (["run", "sine", "--save-trace", "t.txt"], ["t.txt must end in .npz, .csv or .parquet"]),
    (["run", "sine", "--save", "/missing/x.rrd"], ["/missing does not exist"]),
    (["run", "sine", "--save", "{tmp}/adir"], ["adir is a folder"]),
    (["experiment", "ablation", "--quick", "--out", "{tmp}/afile"], ["afile is a file"]),
    (["analyze", "loop", "--quick", "--out", "{tmp}/afile"], ["afile is a file"]),
    (["compare", "default", "{tmp}/b.toml", "--out", "{tmp}/afile"], ["afile is a file"]),
    (["calibrate", "--out", "{tmp}/afile"], ["afile is a file"]),
    (["calibrate", "--uncertainty-only", "--out", "{tmp}/new"], ["calibration.json does not exist"]),
    (["calibrate", "--check-uncertainty", "3", "--out", "{tmp}/new"], ["holds no uncertainty"]),
    (["plot", "{tmp}/none.npz", "--out", "/missing/x.png"], ["/missing does not exist"]),
    (["reproduce", "--quick", "--out", "{tmp}/afile"], ["afile is a file"]),
    (["reproduce", "--quick", "--out", "/proc/x"], ["/proc/x: cannot write there"]),
    (["reproduce", "--quick", "--out", "{tmp}/other"], ["holds notes.txt", "empty or new folder"]),
    (["reproduce", "--quick", "--uncertainty", "--draws", "5", "--out", "{tmp}/new"], ["--draws 5", "at least 19"]),
    (["reproduce", "--quick", "--draws", "30", "--out", "{tmp}/new"], ["--draws applies with --uncertainty"]),
    (["run", "sine", "--connect", "--url", "rerun+http://127.0.0.1:{port}/proxy"], ["no Rerun viewer listens at"]),
    (["run", "sine", "--url", "notaurl", "--connect"], ["'notaurl' is not a Rerun URL"]),
    (["run", "sine", "--duration", "0.1s", "--connect", "--url", "rerun+http://127.0.0.1:99999/proxy"],
     ["rerun+http://127.0.0.1:99999/proxy", "port must be 1-65535"]),
    (["run", "sine", "--duration", "0.1s", "--connect", "--url", "rerun+http://127.0.0.1:abc/proxy"],
     ["rerun+http://127.0.0.1:abc/proxy", "port must be 1-65535"]),
    (["model", "info", "--json", "--set", "coil.turns=-5"], ["coil.turns must be in [1, 100000], got -5"]),
    (["run", "open-loop", "--current", "0.1A", "--seed", "-1"], ["--seed must be >= 0, got -1"]),
    (["run", "random", "--path-seed", "-1"], ["--path-seed must be >= 0, got -1"]),
    (["run", "sine", "--set", "control.sample_time_s=0"], ["control.sample_time_s must be in [1e-05, 0.1] s, got 0"]),
    (["run", "sine", "--set", "drive.offset_A=nan"], ["'drive.offset_A' must be a finite number, got nan"]),
    (["run", "sine", "--set", "coil.inductance_H=-1"], ["coil.inductance_H must be positive", "got -1"]),
    (["run", "sine", "--set", "coil.gap_field_T=nan"], ["'coil.gap_field_T' must be a finite number"]),
    (["run", "sine", "--set", "mechanics.stiffness_N_per_m=-5"], ["mechanics.stiffness_N_per_m", "-5"]),
    (["run", "sine", "--set", "mechanics.mode4_hz=1e7"], ["mechanics.mode4_hz must be in [0.001, 3183.1] Hz"]),
    (["run", "sine", "--set", "mechanics.head_inertia_x_kg_m2=1e-30"],
     ["mechanics.head_inertia_x_kg_m2 must be in [1e-09, 0.1] kg m^2, got 1e-30"]),
    (["run", "sine", "--params", "{tmp}/latin.toml"], ["latin.toml: not UTF-8 text (byte 0xe9"]),
    (["run", "file", "{tmp}/latin.csv"], ["latin.csv: not UTF-8 text (byte 0xe9"]),
    (["run", "sine", "--set", "coil.force_table=latin_kf.csv"], ["latin_kf.csv: not UTF-8 text"]),
    (["run", "sine", "--set", "coil.force_table=./my.csv"], ["file not found: {tmp}/my.csv"]),
    (["run", "sine", "--set", "coil.force_table=/nonexistent/kf.csv"], ["/nonexistent/kf.csv"]),
    (["run", "file", "{tmp}/bad.csv"], ["line 3 is not two numbers"]),
    (["run", "file", "/nonexistent.csv"], ["reference file not found: /nonexistent.csv"]),
    (["run", "sine", "--magnify", "0", "--headless"], ["--magnify must be a positive finite factor, got 0"]),
    (["experiment", "table1", "--workers", "0"], ["--workers must be >= 1, got 0"]),
    (["experiment", "table1", "--quick", "--set", "control.kp=5000"], ["control.kp would change nothing in table1",
                                                                       "the paper's Kp per sine frequency"]),
    (["experiment", "gain-sweep", "--quick", "--set", "control.gain_A=3"], ["control.gain_A", "sweeps A"]),
    (["run", "open-loop", "--current", "1A"], ["open-loop run stopped", "lower the current"]),
    (["run", "open-loop", "--current", "4.5A"], ["within +-4 A", "got 4.5 A"]),
    (["run", "sine", "--offset", "4mm"], ["starts at 4 mm", "--ramp-in"]),
    (["run", "file", "{tmp}/at3mm.csv"], ["starts at 3 mm", "--ramp-in"]),
    (["run", "sine", "--amplitude", "6mm"], ["6 mm", "+-5 mm stroke"]),
    (["run", "sine", "--frequency", "-1Hz"], ["frequency must be positive", "got -1"]),
    (["run", "sine", "--duration", "0s"], ["duration must be in [0.001, 3600] s, got 0 s"]),
    (["run", "sine", "--duration", "0.5ms"], ["duration must be in [0.001, 3600] s, got 0.0005 s"]),  # one range
    (["run", "open-loop", "--current", "0.1A", "--duration", "0s"], ["duration must be in [0.001, 3600] s"]),
    (["run", "scenario", "{tmp}/sine_kp.toml"], ["sine_kp.toml: kp must be in [0, 1e+06], got -1"]),
    (["run", "scenario", "{tmp}/sine_param.toml"], ["control.ecoil_kp must be in [0, 1e+06], got -1"]),
    (["run", "scenario", "{tmp}/sine_fault.toml"], ["sine_fault.toml: faults: 'zz' is not KIND@T"]),
    (["run", "scenario", "{tmp}/file_nopath.toml"], ["file_nopath.toml: [trajectory] path is required for "
                                                      "kind = 'file'"]),
    (["run", "sine", "--kp", "1e308"], ["--kp must be in [0, 1e+06], got 1e+308", "far above any stable loop"]),
    (["run", "sine", "--ki", "inf"], ["--ki must be in [0, 1e+06], got inf"]),
    (["run", "sine", "--set", "control.kp=1e308"], ["control.kp must be in [0, 1e+06], got 1e+308"]),
    (["experiment", "step", "--kp", "1e308"], ["--kp must be in [0, 1e+06], got 1e+308"]),
    (["run", "sine", "--ramp-in", "-1s"], ["ramp-in must be positive and finite, got -1 s", "or 0 for none"]),
    (["run", "sine", "--set", "disturbances.d4.offset=-1"], ["disturbances.d4.offset must be in [-0.5, 0.5], got -1",
                                                             "force-constant error"]),
    (["run", "sine", "--set", "disturbances.d4.offset=5"], ["disturbances.d4.offset must be in [-0.5, 0.5], got 5"]),
    (["run", "random", "--bandwidth", "600Hz"], ["600 Hz is at or above", "Nyquist frequency 500 Hz",
                                                 "give --bandwidth below 500Hz"]),
    (["experiment", "sensitivity", "--quick", "--method", "morris", "--samples", "1"],
     ["--samples must be an integer in [2, 100000], got 1", "Morris' sigma"]),
    (["run", "sine", "--set", "control.ecoil_kp=-1"], ["control.ecoil_kp must be in [0, 1e+06], got -1"]),
    (["run", "sine", "--kd", "0.3", "--set", "control.kd=0.7"], ["--kd 0.3 and control.kd = 0.7", "give one of them"]),
    (["run", "sine", "--no-ecoil", "--gain-a", "10"], ["--gain-a sets the electronic coil's A", "--no-ecoil"]),
    (["run", "sine", "--save", "{tmp}/x.txt"], ["--save writes a Rerun recording: give a .rrd file"]),
    (["experiment", "--list", "table1"], ["--list lists every experiment; drop table1"]),
    (["experiment", "monte-carlo", "--quick", "--spec-rmse", "0.1"],
     ["--spec-rmse must be a length in (0, 5 mm], got 0.1 m", "give a unit, e.g. 0.1um"]),
    (["experiment", "resolution", "--quick", "--set", "protocol.staircase_dwell_s=0.002"],
     ["protocol.staircase_dwell_s must be in [0.01, 10] s, got 0.002 s", "at least 10 samples"]),
    (["run", "sine", "--set", "control.ecoil_ki=-1"], ["control.ecoil_ki must be in [0, 1e+06], got -1"]),
    (["run", "sine", "--set", "environment.floor_accel_rms_m_per_s2=2"],
     ["environment.floor_accel_rms_m_per_s2 must be in [0, 1] m/s^2, got 2 m/s^2", "a lab floor moves at"]),
    (["run", "sine", "--set", "environment.table_mode_hz=0"],
     ["environment.table_mode_hz must be in [0.1, 100] Hz, got 0 Hz", "a few Hz"]),
    (["run", "sine", "--set", "control.model_mass_kg=-1"], ["control.model_mass_kg must be positive", "got -1 kg"]),
    (["run", "sine", "--set", "control.model_damping_N_s_per_m=-1"],
     ["control.model_damping_N_s_per_m must be in [0, 10000] N s/m, got -1"]),
    (["run", "sine", "--set", "control.transconductance_A_per_V=-1"],
     ["control.transconductance_A_per_V must be positive", "got -1 A/V"]),
    (["run", "sine", "--set", "dac.half_range_V=-1"], ["dac.half_range_V must be in [0.001, 100] V, got -1 V"]),
    (["run", "sine", "--set", "disturbances.d6.level=-1"], ["disturbances.d6.level must be in [0, 1000], got -1"]),
    (["run", "sine", "--set", "control.pid_form=ideal"], ["control.pid_form must be one of", "'ideal'"]),
    (["run", "sine", "--set", "control.derivative_filter_per_s=5000"],
     ["control.derivative_filter_per_s must be below 2 / control.sample_time_s = 2000 1/s", "got 5000"]),
    (["experiment", "table1", "--keep-traces"], ["--keep-traces applies to monte-carlo only, not table1"]),
    (["experiment", "sensitivity", "--keep-traces"], ["--keep-traces applies to monte-carlo only, not sensitivity"]),
    (["experiment", "monte-carlo", "--method", "morris"], ["--method applies to sensitivity only, not monte-carlo"]),
    (["run", "open-loop", "--current", "0.1A", "--foo"], ["run open-loop: unrecognized arguments: --foo",
                                                          "(see twin run open-loop --help)"]),
    (["run", "sine", "--amplitude", "nanmm"], ["not a number"]),
    (["run", "sine", "--kp", "-3"], ["kp", "-3"]),
    (["run", "spiral"], ["invalid choice: 'spiral'"]),
    (["run", "sine", "--fault", "coil-open@1s=5V"], ["coil-open"]),
    (["run", "sine", "--fault", "wire-snag@9s=5mN"], ["9 s"]),
    # D14: one wording for A at zero or below; a folder or a device named as a file says what it is
    (["run", "sine", "--gain-a", "0"], ["control.gain_A must be positive and finite, got 0",
                                        "A is the e-coil's amplification"]),
    (["run", "sine", "--gain-a", "-47"], ["control.gain_A must be positive and finite, got -47",
                                          "A is the e-coil's amplification"]),
    (["run", "sine", "--params", "{tmp}/adir"], ["parameter file {tmp}/adir is a folder, not a file"]),
    (["run", "file", "{tmp}/adir"], ["reference file {tmp}/adir is a folder, not a file"]),
    (["run", "file", "/dev/null"], ["reference file /dev/null is a character device, not a file"]),
    (["view", "{tmp}/at3mm.csv", "--web"], ["at3mm.csv is not a Rerun recording", "starts with 'tim'"]),
    (["view", "{tmp}/adir", "--web"], ["recording file {tmp}/adir is a folder, not a file"]),
    (["compare", "default", "{tmp}/b.toml", "--duration", "-1s", "--quiet"],
     ["duration must be in [0.001, 3600] s, got -1 s"]),
]


def _run_main(argv: list[str], capfd) -> tuple[int, str, str]:
    """``twin ARGV`` through the console script's entry point (``twin.cli:main``), in this process."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    out, err = capfd.readouterr()
    return code, out, err


@pytest.mark.parametrize("argv, says", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_cli_bad_input_is_one_line_and_exit_2(argv, says, inputs, capfd):
    port = _free_port()
    argv = [a.format(tmp=inputs, port=port) for a in argv]
    code, out, err = _run_main(argv + ["--quiet"] * (argv[0] in ("run", "experiment", "reproduce", "model")), capfd)
    lines = err.strip().splitlines()
    assert code == 2 and out == "", (argv, out, err)
    assert len(lines) == 1 and lines[0].startswith("twin: error: "), (argv, err)
    for text in says:
        assert text.format(tmp=inputs) in lines[0], (argv, lines[0])
    assert "gains" not in lines[0] or argv[:2] != ["run", "open-loop"]
    assert not list(inputs.glob("MUJOCO_LOG.TXT"))


def test_compare_refuses_a_bad_duration_once_before_any_run(inputs, capfd):
    """Its eight runs share the duration: the error is said once, and no run starts (no progress line)."""
    code, out, err = _run_main(["compare", "default", str(inputs / "b.toml"), "--duration", "-1s"], capfd)
    assert code == 2 and out == "" and err.count("duration must be") == 1 and err.count("\n") == 1, err


def test_cli_bad_input_from_a_real_process(tmp_path):
    """The same errors from a real process: exit status 2, one line, no traceback, no file left behind."""
    for argv in (["run", "staircase", "--dwell", "1e-9"], ["run", "sine", "--seed", "-1"],
                 ["experiment", "table1", "--set", "control.kp=5000"]):
        out = subprocess.run([sys.executable, "-m", "twin", *argv], capture_output=True, text=True, timeout=120,
                             cwd=tmp_path)
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1 and lines[0].startswith("twin: error: "), (argv, out.stderr)
    assert not list(tmp_path.iterdir())


def test_model_info_json_is_one_json_object(capfd):
    code, out, err = _run_main(["model", "info", "--json"], capfd)
    assert code == 0, err
    data = json.loads(out)
    assert {p["key"]: p["value"] for p in data["parameters"]}["coil.turns"] == 480  # Sec. 2.2
    assert data["mover_mass_paper_kg"] == 0.089


def test_negative_quantities_with_units_and_the_greek_mu():
    out = run_cli("run", "open-loop", "--current", "-0.1A", "--duration", "0.05s", "--quiet", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["current_A"] == -0.1
    assert parse_quantity("500μm", "length") == pytest.approx(5e-4)
    assert parse_quantity("-4.9mm", "length") == pytest.approx(-4.9e-3)


def test_staircase_steps_and_open_loop_samples_must_be_whole(twin):
    from twin import Staircase
    with pytest.raises(ConfigError, match="whole number of stairs"):
        Staircase(steps=2.5)
    with pytest.raises(ConfigError, match="holds 500"):
        twin.run_open_loop(np.zeros(300), duration=0.5)


def test_the_loop_represents_a_one_sample_stair_and_a_faster_loop_a_faster_sine(twin):
    from twin import Sine, Staircase
    stairs = Staircase(step_height=10e-9, dwell=1e-3, steps=3, start=0.005)
    result = twin.run(stairs, duration=0.02, transient_s=0.0)
    levels = np.round(result.trace.reference_m / 10e-9).astype(int)  # every stair is commanded, one sample each
    assert list(levels[4:12]) == [0, 1, 2, 3, 2, 1, 0, 0]
    fast = dict(stroke_m=5e-3, max_speed_m_per_s=0.065)
    Sine(amplitude=1e-9, frequency=600.0).validate(0.1, sample_time_s=1e-4, **fast)  # below the 5 kHz Nyquist
    with pytest.raises(ConfigError, match="600 Hz is at or above the 1 kHz loop's Nyquist"):
        Sine(amplitude=1e-9, frequency=600.0).validate(0.1, sample_time_s=1e-3, **fast)


def test_csv_with_a_byte_order_mark_reads_as_without(tmp_path):
    from twin.sim.trajectories import FileReference
    rows = "time_s,position_m\n0,0\n0.5,1e-4\n1,-2e-4\n"
    (tmp_path / "plain.csv").write_text(rows)
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + rows.encode())
    t = np.linspace(0, 1.2, 25)
    expected = np.interp(t, [0, 0.5, 1], [0, 1e-4, -2e-4])
    assert np.array_equal(FileReference(str(tmp_path / "bom.csv")).position(t), expected)
    assert np.array_equal(FileReference(str(tmp_path / "plain.csv")).position(t), expected)
    (tmp_path / "bom.toml").write_bytes(b"\xef\xbb\xbf[control]\nkd = 0.5\n")
    assert TwinParams.from_toml(tmp_path / "bom.toml").control.kd == 0.5


def _scaled_table(path, factor: float) -> None:
    """The package's force-constant table with every constant times ``factor``."""
    lines = (ROOT / "assets" / "force_constant.csv").read_text().splitlines()
    out = [line if line.startswith(("#", "position")) else
           ",".join([line.split(",")[0]] + [repr(float(v) * factor) for v in line.split(",")[1:]]) for line in lines]
    path.write_text("\n".join(out) + "\n")


def test_a_force_table_path_is_from_the_current_folder_or_the_toml_s_folder(tmp_path, monkeypatch, capfd):
    from twin import Twin
    (tmp_path / "stage").mkdir()
    _scaled_table(tmp_path / "stage" / "big.csv", 1.2)
    (tmp_path / "stage" / "p.toml").write_text('[coil]\nforce_table = "big.csv"\n')
    expected = Twin(**{"coil.force_table": str(tmp_path / "stage" / "big.csv")}).static_position_m(0.1)
    assert expected == pytest.approx(1.2 * Twin().static_position_m(0.1), rel=0.01)  # Kf(x) varies slowly in x

    def static(*argv: str) -> float:
        code, out, err = _run_main(["run", "open-loop", "--current", "0.1A", "--duration", "2ms", "--quiet",
                                    "--json", *argv], capfd)
        assert code == 0, err
        return json.loads(out)["static_position_expected_m"]

    monkeypatch.chdir(tmp_path / "stage")
    assert static("--set", "coil.force_table=./big.csv") == expected
    monkeypatch.chdir(tmp_path)  # the TOML's relative path is from the TOML's folder, wherever the command runs
    assert static("--params", "stage/p.toml") == expected
    from twin.sim.scenario import Scenario
    (tmp_path / "stage" / "run.toml").write_text('[trajectory]\nkind = "file"\npath = "ref.csv"\n[run]\n'
                                                 'duration = "0.1s"\n[parameters]\ncoil.force_table = "big.csv"\n')
    (tmp_path / "stage" / "ref.csv").write_text("time_s,position_m\n0,0\n1,1e-4\n")
    scenario = Scenario.from_toml(tmp_path / "stage" / "run.toml")
    assert dict(scenario.overrides)["coil.force_table"] == str(tmp_path / "stage" / "big.csv")
    assert scenario.trajectory.path == str(tmp_path / "stage" / "ref.csv")


def test_a_mujoco_warning_is_a_divergence_and_leaves_no_log_file(twin, tmp_path, monkeypatch, capfd):
    """MuJoCo's own handler appends to ./MUJOCO_LOG.TXT and prints on stdout; the twin's reads the counters."""
    from controllers.open_loop import OpenLoopCurrent
    from twin import RunDiverged
    from twin.sim.loop import run_closed_loop
    monkeypatch.chdir(tmp_path)
    hardware = twin.hardware(seed=0)
    hardware.physics.data.qvel[:] = np.nan  # the state a blown-up integration leaves
    with pytest.raises(RunDiverged, match="MuJoCo warning"):
        run_closed_loop(hardware, OpenLoopCurrent(twin.controller_config(ecoil=False), np.zeros(50)), np.zeros(50),
                        lost_tracking_m=math.inf)
    assert capfd.readouterr().out == ""
    assert not list(tmp_path.iterdir())


def _help(argv: list[str], capture) -> str:
    """``twin ARGV --help`` as one line (``capture``: capsys or capfd)."""
    with pytest.raises(SystemExit):
        main(argv + ["--help"])
    return " ".join(capture.readouterr().out.split())


def test_seed_help_says_when_it_matters(capsys):
    for argv in (["run", "sine"], ["experiment"], ["reproduce"]):
        text = _help(argv, capsys)
        assert "it matters only once something is random" in text and "--set disturbances.d5.level=1e-4" in text
    text = _help(["compare"], capsys)  # compare takes no --set: its parameter sets are the two files
    assert "it matters only once something is random" in text and "--set" not in text
    assert "in A.toml or B.toml: [disturbances.d5] level = 1e-4" in text


def test_help_texts_say_what_the_code_does(capsys):
    calibrate = _help(["calibrate"], capsys)
    assert "d3, d5" not in calibrate
    for unknown in ("wires' stiffness", "damping", "push/pull asymmetry", "derivative filter N", "wires' hysteresis"):
        assert unknown in calibrate
    assert "print one JSON object on stdout" in _help(["design"], capsys)
    assert "default 0: none; a negative time is refused" in _help(["run", "sine"], capsys)
    random = _help(["run", "random"], capsys)
    assert "peak, default" not in random and "its first 60 s (the default 3 s path reaches 0.89 of it" in random
    from twin.sim.trajectories import RandomPath
    path = RandomPath()
    assert np.max(np.abs(path.position(np.arange(0.0, 3.0, 1e-3)))) / path.amplitude == pytest.approx(0.89, abs=0.005)
    assert np.max(np.abs(path.position(np.arange(0.0, 60.0, 1e-3)))) == pytest.approx(path.amplitude, rel=1e-3)


def test_a_scenario_sine_takes_the_cli_s_defaults(tmp_path):
    from twin.cli import build_parser
    from twin.commands import _scenario
    from twin.sim.scenario import Scenario
    from twin.sim.trajectories import Sine
    (tmp_path / "s.toml").write_text('[trajectory]\nkind = "sine"\n[run]\nduration = "1s"\n')
    assert Scenario.from_toml(tmp_path / "s.toml").trajectory == Sine() == _scenario(build_parser().parse_args(
        ["run", "sine"])).trajectory == Sine(amplitude=0.5e-3, frequency=1.0)


def test_a_zero_ramp_in_is_none_and_a_negative_one_is_refused():
    from twin.sim.trajectories import Sine
    assert Sine().with_ramp_in(0.0) == Sine()
    with pytest.raises(ConfigError, match="ramp-in must be positive and finite, got -0.1 s"):
        Sine().with_ramp_in(-0.1)


def test_every_parameter_error_names_the_dotted_key():
    """A value out of range is refused by the parameter set, naming the key as the user typed it, before MuJoCo
    sees a model built from it."""
    from twin import Twin
    keys = [k for k in KEYS if not k.startswith("disturbances.")]
    keys += [f"disturbances.d{n}.{field}" for n in range(1, 8) for field in ("level", "offset")]
    for key in keys:
        for value in (-1.0, 1e300):
            try:
                Twin(**{key: value}).controller_config()
            except ConfigError as exc:
                assert key in str(exc), (key, value, str(exc))


def test_params_files_apply_in_order_then_set(inputs, capfd):
    (inputs / "first.toml").write_text("[control]\nkd = 0.5\nki = 100\n")
    (inputs / "second.toml").write_text("[control]\nkd = 0.7\n")
    code, out, err = _run_main(["model", "info", "--json", "--params", "first.toml", "--params", "second.toml",
                                "--set", "control.ki=200"], capfd)
    assert code == 0, err
    values = {p["key"]: p["value"] for p in json.loads(out)["parameters"]}
    assert (values["control.kd"], values["control.ki"]) == (0.7, 200.0)
    assert "repeatable: applied in order" in _help(["run", "sine"], capfd)


def test_experiment_list_json_is_one_object(capfd):
    code, out, err = _run_main(["experiment", "--list", "--json"], capfd)
    assert code == 0, err
    data = json.loads(out)
    assert set(data) == {"experiments"} and data["experiments"]["table1"].startswith("Table 1")


def test_experiment_out_may_be_the_current_folder(tmp_path, monkeypatch, capfd):
    """An experiment adds its few named files to --out, so the current folder is fine (reproduce refuses it: it
    replaces the whole folder)."""
    monkeypatch.chdir(tmp_path)
    code, _, err = _run_main(["experiment", "identify", "--quick", "--quiet", "--out", "."], capfd)
    assert code == 0, err
    assert {"identify.json", "identify.md"} <= {p.name for p in tmp_path.iterdir()}
    code, _, err = _run_main(["reproduce", "--quick", "--quiet", "--out", "."], capfd)
    assert code == 2 and "--out . is the current folder or holds it, which a complete reproduce would replace" in err


def test_plot_show_without_a_display_is_refused_and_with_out_writes_the_file_too(inputs, capfd, monkeypatch):
    code, _, err = _run_main(["run", "sine", "--duration", "0.05s", "--quiet", "--save-trace", "run.npz"], capfd)
    assert code == 0, err
    out = subprocess.run([sys.executable, "-m", "twin", "plot", "run.npz", "--show", "--out", "a.png"],
                         capture_output=True, text=True, timeout=120, cwd=inputs,
                         env={**os.environ, "MPLBACKEND": "Agg"})
    assert out.returncode == 2 and out.stderr.lower().startswith("twin: error: --show needs a display, but "
                                                                "matplotlib draws with the non-interactive agg backend")
    assert not (inputs / "a.png").exists()
    import matplotlib.pyplot as plt
    import twin.viz.plots
    shown = []
    monkeypatch.setattr(twin.viz.plots, "check_display", lambda: None)  # as with a display
    monkeypatch.setattr(plt, "show", lambda: shown.append(True))
    code, _, err = _run_main(["plot", "run.npz", "--show", "--out", "a.png"], capfd)
    assert code == 0 and err.strip() == "wrote a.png" and shown == [True]
    assert (inputs / "a.png").read_bytes().startswith(b"\x89PNG")


def test_a_second_reproduce_into_the_same_folder_is_refused_while_one_runs(tmp_path, capfd):
    out = tmp_path / "report"
    holder = subprocess.Popen(  # another process, as a running reproduce is: a record lock is per process
        [sys.executable, "-c", "import fcntl, sys, time\n"
         f"lock = open({str(tmp_path / '.report.lock')!r}, 'a'); fcntl.lockf(lock, fcntl.LOCK_EX)\n"
         "print('locked', flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        code, _, err = _run_main(["reproduce", "--quick", "--quiet", "--out", str(out)], capfd)
    finally:
        holder.kill()
        holder.wait()
    assert code == 2 and err.strip() == (f"twin: error: another twin reproduce is writing {out}; wait for it to "
                                         "finish or give another --out")
    assert not out.exists()


def test_a_trace_that_cannot_be_written_keeps_the_result_and_says_why(inputs, capfd):
    """A target the run cannot write (a /proc path: its folder exists, the kernel refuses the file) is found only
    when writing; the result is printed first, then one error line naming the user's path, exit 2."""
    code, out, err = _run_main(["run", "sine", "--duration", "1s", "--json", "--quiet", "--save-trace",
                                "/proc/twin-trace.npz"], capfd)
    assert code == 2 and json.loads(out)["rmse_m"] > 0
    assert err.strip().splitlines() == [err.strip()] and "cannot write the trace to /proc/twin-trace.npz" in err
    assert ".tmp" not in err


def test_a_file_run_lasts_the_files_length_and_says_when_it_holds_the_reference(inputs, capfd):
    """A 2 s file: by default the run lasts its 2 s; --duration 3s says the last position is held from 2 s."""
    t = np.arange(0.0, 2.001, 1e-3)
    path = inputs / "two_seconds.csv"
    np.savetxt(path, np.column_stack([t, 1e-4 * np.sin(2 * np.pi * t)]), delimiter=",", header="time_s,position_m",
               comments="")
    code, out, err = _run_main(["run", "file", str(path), "--json", "--quiet"], capfd)
    assert code == 0 and json.loads(out)["window_end_s"] == pytest.approx(1.999) and "lasts the file's 2 s" in err
    code, out, err = _run_main(["run", "file", str(path), "--duration", "3s", "--json", "--quiet"], capfd)
    assert code == 0 and "ends at 2 s; the run holds its last position from there to 3 s" in err


@pytest.mark.parametrize("samples, says", [("2", "--samples must be an integer in [4, 100000], got 2"),
                                           ("6", "--samples must be a power of 2 for Sobol' indices (Saltelli sampling), got 6; "
                                                 "give 4 or 8")])
def test_sobol_samples_are_a_power_of_2_of_at_least_4(samples, says, capfd):
    code, out, err = _run_main(["experiment", "sensitivity", "--quick", "--quiet", "--samples", samples], capfd)
    assert code == 2 and out == "" and err.strip() == f"twin: error: {says}"
