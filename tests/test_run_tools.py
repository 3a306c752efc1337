"""The tools around a run: trace files (.npz/.csv/.parquet), to_pandas(), result.plot(), `twin plot` and the
wall-clock pacing of `twin run --realtime`."""
import json
from dataclasses import fields

import numpy as np
import pytest

from conftest import run_cli
from controllers.errors import ConfigError
from twin import Sine, Trace
from twin.sim.pacing import WallClockPace


@pytest.fixture(scope="module")
def result(twin):
    return twin.run(Sine(amplitude=0.5e-3, frequency=2.0), duration=0.6, transient_s=0.3)


@pytest.mark.parametrize("suffix", [".npz", ".csv", ".parquet"])
def test_trace_files_round_trip_exactly_with_the_settings(result, tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
    result.save_trace(path)
    trace, settings = Trace.load(path)
    for f in fields(Trace):
        a, b = getattr(result.trace, f.name), getattr(trace, f.name)
        assert a.dtype.kind == b.dtype.kind and np.array_equal(a, b), f.name
    assert settings == json.loads(json.dumps(result.trace_settings()))
    assert settings["kp"] == 15.0 and settings["window_start_s"] == pytest.approx(0.3)


def test_to_pandas_is_indexed_by_time_with_units_in_the_column_names(result):
    df = result.trace.to_pandas()
    assert df.index.name == "t_s" and len(df) == 600
    assert np.allclose(np.diff(df.index.to_numpy()), 1e-3)  # one sample per 1 ms
    assert list(df.columns) == [f.name for f in fields(Trace) if f.name != "t_s"]
    assert all(c.rsplit("_", 1)[1] in ("m", "N", "V", "A", "code") for c in df.columns)
    np.testing.assert_array_equal(df["error_m"], df["measured_m"] - df["reference_m"])
    # the encoder quantizes: every measured position is a whole number of 10 nm counts
    assert np.allclose(df["measured_m"] / 10e-9, np.round(df["measured_m"] / 10e-9), atol=1e-6)


def test_bad_trace_files_are_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"\.npz, \.csv or \.parquet"):
        Trace.load(tmp_path / "run.txt")
    with pytest.raises(ConfigError, match="not found"):
        Trace.load(tmp_path / "none.csv")
    other = tmp_path / "other.csv"
    other.write_text("time_s,position_m\n0,0\n1,1\n")
    with pytest.raises(ConfigError, match="not a twin trace"):
        Trace.load(other)
    cli = run_cli("run", "sine", "--duration", "60s", "--save-trace", str(tmp_path / "run.txt"), "--quiet")
    assert cli.returncode == 2 and "must end in .npz, .csv or .parquet" in cli.stderr  # refused before the run


def test_result_plot_shows_the_metrics_window_at_its_own_scale(result, tmp_path):
    fig = result.plot(tmp_path / "run.png")  # a 2 Hz sine from rest: a start-up of a few um, then tens of nm
    assert (tmp_path / "run.png").stat().st_size > 20_000
    ylabels = [ax.get_ylabel() for ax in fig.axes]
    assert ylabels == ["position (mm)", "e = y - r (um)", "e in window (nm)", "current (A)", "DAC code (counts)"]
    low, high = fig.axes[2].get_ylim()
    maxe_nm = result.maxe * 1e9
    assert high >= maxe_nm and low <= -maxe_nm and high - low < 2.6 * maxe_nm  # the window's error fills its panel
    assert "Kp 15 N/m, Ki 11500 1/s, Kd 1 s, e-coil on, A 47, seed 0" in fig._suptitle.get_text()
    with pytest.raises(ConfigError, match=r"\.png or \.svg"):
        result.plot(tmp_path / "run.jpg")


def test_twin_plot_cli(tmp_path):
    trace = tmp_path / "r.parquet"
    run = run_cli("run", "staircase", "--duration", "1s", "--steps", "1", "--quiet", "--save-trace", str(trace))
    assert run.returncode == 0, run.stderr
    out = run_cli("plot", str(trace), "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["figure"] == str(tmp_path / "r.png")
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    svg = run_cli("plot", str(trace), "--out", str(tmp_path / "r.svg"))
    assert svg.returncode == 0 and (tmp_path / "r.svg").read_text().lstrip().startswith("<?xml")
    missing = run_cli("plot", str(tmp_path / "none.npz"))
    assert missing.returncode == 2 and "trace file not found" in missing.stderr


def test_compare_matches_direct_runs_and_a_finer_dac_lowers_the_coil_only_staircase_error(twin):
    from twin import Twin
    from twin.studies.compare import PRESETS, compare
    result = compare({"16 bit": {}, "18 bit": {"dac.bits": 18}}, ["staircase"], workers=1)
    stairs, duration, window = PRESETS["staircase"]
    direct = Twin(**{"dac.bits": 18}).run(stairs, duration=duration, ecoil=False, transient_s=window)
    coil = next(r for r in result.rows if not r["ecoil"])
    assert coil["sets"]["18 bit"]["rmse_m"] == direct.rmse  # same physics, same seed: bit-identical
    assert coil["sets"]["16 bit"]["rmse_m"] == twin.run(stairs, duration=duration, ecoil=False, transient_s=window).rmse
    # coil only, the 10 nm staircase is limited by DAC1's LSB (Eq. 2); two more bits make it 4x finer
    assert coil["sets"]["18 bit"]["rmse_m"] < 0.5 * coil["sets"]["16 bit"]["rmse_m"]
    table = result.table()
    assert table[0].startswith("| trajectory | configuration | RMSE 16 bit | RMSE 18 bit | ratio")
    assert len(table[2:-2]) == 2


def test_compare_cli(tmp_path):
    b = tmp_path / "stiff.toml"
    b.write_text("[mechanics]\nstiffness_N_per_m = 2000.0\n")
    out = run_cli("compare", "default", str(b), "--trajectory", "step", "--out", str(tmp_path / "c"), "--json",
                  "--quiet", "--workers", "1")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)["rows"]
    assert [(r["trajectory"], r["ecoil"]) for r in rows] == [("step", False), ("step", True)]
    assert set(rows[0]["sets"]) == {"default", "stiff"}
    assert {p.name for p in (tmp_path / "c").iterdir()} == {"compare.json", "compare.md", "compare.png"}
    bad = run_cli("compare", "default", str(b), "--trajectory", "zigzag")
    assert bad.returncode == 2 and "--trajectory must be one of sine, step, staircase, random" in bad.stderr
    same = run_cli("compare", "default", "default")
    assert same.returncode == 2 and "two different parameter sets" in same.stderr


def test_realtime_pacing_holds_each_batch_until_the_wall_clock_catches_up():
    """The loop hands over 1000 samples per simulated second, each after 0.05 s of computing: at 1x the pacer
    waits 0.999 s after the first batch (its samples span 0 ... 0.999 s) and 0.95 s after each later one; at 2x,
    half of the simulated time."""
    for speed, first, later in ((1.0, 0.999, 0.95), (2.0, 0.4995, 0.45)):
        now, waits = [0.0], []

        def sleep(s):
            waits.append(s)
            now[0] += s

        pace = WallClockPace(speed=speed, clock=lambda: now[0], sleep=sleep)
        trace = Trace(**{f.name: np.zeros(3000) for f in fields(Trace)} | {"t_s": np.arange(3000) * 1e-3})
        for k in range(3):
            now[0] += 0.05 if k else 0.0
            pace.on_samples(trace, 1000 * k, 1000 * (k + 1), [])
        assert waits == pytest.approx([first, later, later])
    with pytest.raises(ConfigError, match="pace speed"):
        WallClockPace(speed=0.0)


def test_a_saved_trace_records_overrides_seed_version_and_commit(tmp_path, capfd):
    """A trace file says how its run was made: the --set overrides, the seed, the version and the commit."""
    from twin.cli import main
    from twin.sim.loop import Trace
    from twin.version import provenance
    path = tmp_path / "run.npz"
    assert main(["run", "sine", "--duration", "1s", "--seed", "3", "--quiet", "--set", "control.kd=0.8",
                 "--save-trace", str(path)]) == 0
    _, settings = Trace.load(path)
    assert settings["overrides"] == {"control.kd": 0.8} and settings["seed"] == 3 and settings["kd"] == 0.8
    assert settings["provenance"] == provenance()


def test_to_pandas_columns_are_the_trace_arrays_in_their_units(result):
    """Every column is its trace array (the units its name says), and two physical relations hold in metres."""
    trace = result.trace
    df = trace.to_pandas()
    np.testing.assert_array_equal(df.index.to_numpy(), trace.t_s)
    for name, array in trace.columns().items():
        if name != "t_s":
            np.testing.assert_array_equal(df[name].to_numpy(), array, err_msg=name)
    # the encoder reads the head's true position to within one 10 nm count (it rounds; on the axis, no Abbe arm)
    assert np.max(np.abs(df["true_position_m"] - df["measured_m"])) <= 10e-9
    # the flexure stage sits between the ground (0) and the head: same sign, smaller displacement
    far = np.abs(df["true_position_m"]) > 0.1e-3
    ratio = df["intermediate_position_m"][far] / df["true_position_m"][far]
    assert far.sum() > 100 and ((ratio > 0) & (ratio < 1)).all()


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_a_trace_saved_before_the_commanded_code_columns_loads_with_them_equal_to_the_dacs(result, tmp_path, suffix):
    """Older traces logged the controller's codes as dac1_code / dac2_code (the same as the DACs' output without a
    stuck DAC); they load with the commanded columns copied from those."""
    path = tmp_path / f"old{suffix}"
    cols = {k: v for k, v in result.trace.columns().items() if "commanded" not in k}
    if suffix == ".npz":
        np.savez(path, **cols)
    else:
        path.write_text(",".join(cols) + "\n" + "\n".join(",".join(repr(c[i].item()) for c in cols.values())
                                                           for i in range(len(result.trace))) + "\n")
    trace, settings = Trace.load(path)
    assert settings == {}
    assert np.array_equal(trace.dac1_commanded_code, result.trace.dac1_code)
    assert np.array_equal(trace.dac2_commanded_code, result.trace.dac2_code)
    missing = {k: v for k, v in cols.items() if k != "current_A"}
    np.savez(tmp_path / "broken.npz", **missing)
    with pytest.raises(ConfigError, match="not a twin trace"):  # only the commanded codes may be absent
        Trace.load(tmp_path / "broken.npz")


def test_a_long_csv_reference_is_read_only_as_far_as_the_run_needs(twin, tmp_path):
    """D11: 200 s of a reference at 1 kHz (4.8 MB); a 3 s run reads its first 3 s (the file's end from its tail),
    and the whole file is held in about its size, not the ~10x that text lines and Python floats took."""
    import tracemalloc
    from twin.sim.scenario import Scenario
    from twin.sim.trajectories import FileReference
    path = tmp_path / "long.csv"
    t = np.arange(200_000) * 1e-3
    np.savetxt(path, np.column_stack([t, 0.2e-3 * np.sin(2 * np.pi * t)]), delimiter=",", fmt=["%.3f", "%.9e"],
               header="time_s,position_m", comments="")
    size = path.stat().st_size
    tracemalloc.start()
    cut = FileReference(str(path), until_s=3.0)
    cut_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.reset_peak()
    whole = FileReference(str(path))
    whole_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert cut_peak < 0.1 * size, (cut_peak, size)  # 3002 rows of 16 bytes, the tail read (64 kB): 0.3 MB
    assert whole_peak < 2 * size, (whole_peak, size)  # 200 000 rows of 16 bytes, and a temporary copy
    assert cut.span_s == whole.span_s == (0.0, 199.999)
    np.testing.assert_array_equal(twin.reference(Scenario(cut, 3.0)), twin.reference(Scenario(whole, 3.0)))
    with pytest.raises(ConfigError, match="was read up to 3 s .until_s., and the run lasts 5 s"):
        twin.reference(Scenario(cut, 5.0))
    out = run_cli("run", "file", str(path), "--duration", "0.2s", "--transient", "0s", "--quiet")
    assert out.returncode == 0, out.stderr
    assert f"the run stops at 0.2 s, before the end of {path} at 199.999 s" in out.stderr
