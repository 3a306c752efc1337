"""The paper's experiments at reduced length, the design equations and the reproduction report."""
import json
import math
import re
import subprocess

import numpy as np
import pytest

from conftest import ROOT, run_cli
from controllers.errors import ConfigError
from twin import Sine
from twin.experiments import gain_sweep, table1
from twin.experiments.catalog import Context
from twin.experiments.phases import CODE_PHASES_QUICK, code_phase_offsets
from twin.studies.design import design_values, flexure_stiffness
from twin.report.writer import reproduce, write_experiment


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    results = reproduce(out, quick=True, progress_enabled=False)
    return out, results


def test_identification_recovers_the_plant_k_c_and_its_effective_mass(report):
    """k and c as the paper identified them; m the plant's effective mass, the head's actual 0.089 kg plus a
    quarter of the 12.6 g intermediate stage (docs/design.md, D8, D11), not the paper's 0.085 kg."""
    _, results = report
    ident = results["identify"]
    assert ident["m_kg"] == pytest.approx(0.089 + 0.25 * 0.0126, rel=0.02)
    assert ident["c_N_s_per_m"] == pytest.approx(9.243, rel=0.02)
    assert ident["k_N_per_m"] == pytest.approx(1691.0, rel=0.02)
    assert ident["natural_frequency_hz"] == pytest.approx(math.sqrt(1691.0 / 0.0921) / (2 * math.pi), rel=0.02)
    # Sec. 4.1 reports a 93.4 % fit on the stage; the quick sweep starts at 1 Hz instead of 0.1 Hz
    assert ident["fit_percent"] == pytest.approx(93.4, abs=2.0)


def test_design_reproduces_the_paper():
    v = {k: d["twin"] for k, d in design_values().items()}
    assert v["flexure_stiffness_each_N_per_m"] == pytest.approx(612, abs=0.5)
    assert v["flexure_stiffness_three_N_per_m"] == pytest.approx(1836, abs=1)
    assert 0.39e-3 <= v["flexure_thickness_required_m"] <= 0.40e-3
    assert v["eq2_min_open_loop_step_m"] == pytest.approx(864e-9, abs=0.5e-9)
    # Eq. 2 solved for Kf at 20 nm per LSB with K = 1781 N/m, T = 0.4 A/V (Sec. 2.3): 0.2918, printed as 0.29
    assert v["micro_coil_force_constant_N_per_A"] == pytest.approx(20e-9 * 1781 * 2 ** 15 / (10.0 * 0.4), rel=1e-12)
    # Eq. 3: A = 12.6 / Kf_micro; 43.18 with the unrounded 0.2918, 43.4 as printed from 0.29
    assert v["amplification_A_eq3"] == pytest.approx(43.4, abs=0.3)
    # Eq. 1 by hand for h = 0.8 mm: 2 E b h^3 / (5 l^3 + l1^3)
    assert flexure_stiffness(0.8e-3) == pytest.approx(2 * 70.6e9 * 4e-3 * 0.8e-3 ** 3 / (5 * 22e-3 ** 3 + 18e-3 ** 3),
                                                      rel=1e-12)


def test_cli_design_json():
    out = run_cli("design", "--json")
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["flexure_stiffness_each_N_per_m"]["paper"] == 612.0


def test_experiments_return_rows_of_the_documented_shape(report):
    _, r = report
    assert len(r["table1"]["rows"]) == 12
    assert {"amplitude_m", "frequency_hz", "ecoil", "rmse_m", "maxe_m"} <= set(r["table1"]["rows"][0])
    assert [row["ecoil"] for row in r["step"]["rows"]] == [False, True]
    assert all(row["error_band_m"] > 0 for row in r["step"]["rows"])
    assert {"ecoil", "resolution_m", "rmse_m"} <= set(r["resolution"]["rows"][0])
    assert [row["gain"] for row in r["gain-sweep"]["rows"]] == gain_sweep.GAINS_A
    assert {"ecoil", "rmse_m", "maxe_m"} <= set(r["random-path"]["rows"][0])
    assert [row["force_to_current"] for row in r["ablation"]["rows"]] == [True, False]


def test_force_to_current_block_matters(report):
    """Without the block the push/pull asymmetry is left uncompensated: the error grows by an order of magnitude."""
    on, off = report[1]["ablation"]["rows"]
    assert off["rmse_m"] > 10 * on["rmse_m"]


def test_electronic_coil_resolves_10nm(report):
    rows = {row["ecoil"]: row for row in report[1]["resolution"]["rows"]}
    assert rows[True]["resolution_m"] == pytest.approx(10e-9)
    assert rows[False]["resolution_m"] is None or rows[False]["resolution_m"] > 10e-9


def test_report_is_written_and_its_tables_parse(report):
    out, results = report
    text = (out / "report.md").read_text()
    assert json.loads((out / "results.json").read_text())["table1"]["rows"] == results["table1"]["rows"]
    for fig in ("fig8_bode.png", "fig9_10_table1.png", "fig11_step.png", "fig12_resolution.png",
                "fig13_gain_sweep.png", "fig14_random_path.png", "fig6b_ablation.png"):
        assert (out / fig).stat().st_size > 10_000
    tables = re.findall(r"((?:^\|.*\|\n)+)", text, flags=re.M)
    assert len(tables) >= 8
    for table in tables:
        lines = table.strip().splitlines()
        widths = {line.count("|") for line in lines}
        assert len(widths) == 1, table  # every row has as many cells as the header
        assert set(lines[1].replace("|", "").split()) == {"---"}
    t1 = next(t for t in tables if "RMSE coil (um) twin" in t).strip().splitlines()[2:]
    assert len(t1) == 6
    roles = design_table1_roles()
    marks = {"fit": "fitted", "validation": "validated"}
    for line in t1:
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert float(cells[3]) / float(cells[4]) == pytest.approx(float(cells[5]), abs=0.01)
        assert cells[9] == marks[roles[(float(cells[0]), float(cells[1]))]], cells
        assert cells[11] == "withheld" and cells[14] == "predicted (withheld)"


def design_table1_roles() -> dict[tuple[float, float], str]:
    """Each coil-only Table 1 row's calibration role, (stroke mm, f Hz) -> "fit" or "validation", as
    docs/design.md's table of experiments states it."""
    text = (ROOT / "docs" / "design.md").read_text()
    rows = re.findall(r"^\| Table 1 coil only, ([\d.]+) mm (\d+) Hz[^|]*\|[^|]*\|[^|]*\| (\w+) \|$", text, flags=re.M)
    roles = {(float(a), float(f)): role for a, f, role in rows}
    assert len(roles) == 6 and sorted(set(roles.values())) == ["fit", "validation"], rows
    return roles


def test_experiment_cli_json():
    out = run_cli("experiment", "ablation", "--quick", "--json", "--quiet", "--workers", "1")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)["rows"]
    assert [r["force_to_current"] for r in rows] == [True, False]


def _interrupted(context, **_):
    raise KeyboardInterrupt


def test_interrupted_reproduce_keeps_the_previous_report_and_what_finished(tmp_path, monkeypatch):
    import dataclasses
    from twin.experiments import catalog
    from twin.report import writer as report
    out = tmp_path / "r"
    monkeypatch.setattr(catalog, "report_order", lambda: ["ablation"])
    report.reproduce(out, quick=True, workers=1, progress_enabled=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert "Incomplete" not in before["report.md"].decode() and "fig6b_ablation.png" in before
    monkeypatch.setattr(catalog, "report_order", lambda: ["ablation", "identify"])
    monkeypatch.setitem(catalog._REGISTRY, "identify", dataclasses.replace(catalog.get("identify"), run=_interrupted))
    with pytest.raises(KeyboardInterrupt):
        report.reproduce(out, quick=True, workers=1, progress_enabled=False, overrides={"control.kd": 0.9})
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # the previous complete report, untouched
    partial = tmp_path / "r.partial"
    saved = json.loads((partial / "results.json").read_text())
    assert [r["force_to_current"] for r in saved["ablation"]["rows"]] == [True, False] and "identify" not in saved
    assert saved["overrides"] == {"control.kd": 0.9}
    text = (partial / "report.md").read_text()
    assert "**Incomplete**: 1 of 2 experiments finished" in text and "## System identification" in text
    assert not list(partial.glob("*.tmp"))
    monkeypatch.setattr(catalog, "report_order", lambda: ["ablation"])  # the next complete reproduce replaces both
    report.reproduce(out, quick=True, workers=1, progress_enabled=False, overrides={"control.kd": 0.9})
    assert json.loads((out / "results.json").read_text())["overrides"] == {"control.kd": 0.9}
    assert sorted(p.name for p in tmp_path.iterdir()) == [".r.lock", "r"]


def test_reproduce_interrupted_by_sigint_after_an_experiment_leaves_the_previous_report(tmp_path):
    import signal
    import subprocess
    import sys
    import time
    out = tmp_path / "r"
    script = ("import dataclasses, sys, time\nfrom twin.experiments import catalog\n"
              "catalog.report_order = lambda: ['ablation'] + sys.argv[1:]\n"
              "catalog._REGISTRY['identify'] = dataclasses.replace(catalog.get('identify'), "
              "run=lambda context: time.sleep(120))\n"
              "from twin.cli import main\n"
              f"sys.exit(main(['reproduce', '--quick', '--workers', '1', '--quiet', '--out', {str(out)!r}]))\n")
    first = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    run = subprocess.Popen([sys.executable, "-c", script, "identify"], stderr=subprocess.PIPE, text=True)
    partial = tmp_path / "r.partial" / "results.json"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not (partial.is_file() and "ablation" in json.loads(partial.read_text())):
        time.sleep(0.2)
    run.send_signal(signal.SIGINT)  # Ctrl-C, while the second experiment runs
    _, err = run.communicate(timeout=60)
    assert run.returncode == 130
    assert err.strip() == (f"twin: interrupted: 1 finished experiment(s) kept in {tmp_path / 'r.partial'}; {out} "
                           "keeps its previous report, if it had one")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_reproduce_records_overrides_seed_version_and_commit(tmp_path, monkeypatch, capsys):
    from twin.cli import main
    from twin.experiments import catalog
    from twin.version import __version__
    monkeypatch.setattr(catalog, "report_order", lambda: ["ablation"])
    noisy = ["--set", "disturbances.d5.level=1e-4"]
    runs = {}
    for seed, extra in (("0", []), ("3", []), ("3", ["--set", "control.force_to_current=false"])):
        out = tmp_path / f"r{len(runs)}"
        assert main(["reproduce", "--quick", "--workers", "1", "--quiet", "--out", str(out), "--seed", seed,
                     *noisy, *extra]) == 0
        runs[seed, tuple(extra)] = (json.loads((out / "results.json").read_text()), (out / "report.md").read_text(),
                                    capsys.readouterr().err)
    plain, text, _ = runs["0", ()]
    git = lambda *a: subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()  # noqa: E731
    head = git("rev-parse", "HEAD") + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")
    assert plain["provenance"] == {"version": __version__, "commit": head}
    assert plain["seed"] == 0 and plain["overrides"] == {"disturbances.d5.level": 1e-4}
    assert f"stage twin {__version__}, commit {head}; seed 0" in text
    assert "with the overrides `disturbances.d5.level` = 0.0001" in text and "one calibrated" not in text
    seeded, text, _ = runs["3", ()]
    assert seeded["seed"] == 3 and "; seed 3 " in text
    assert seeded["ablation"]["rows"][0]["rmse_m"] != plain["ablation"]["rows"][0]["rmse_m"]  # the seed reached the runs
    fixed, text, err = runs["3", ("--set", "control.force_to_current=false")]
    assert fixed["overrides_not_applied"] == {"ablation": ["control.force_to_current"]}
    assert fixed["ablation"]["rows"] == seeded["ablation"]["rows"]  # ablation sets the block itself
    assert "not applied where an experiment sets the parameter itself or never uses it: " \
           "`control.force_to_current` in ablation" in text
    assert "twin: warning: control.force_to_current not applied in ablation: it runs the force-to-current block" in err


def test_reproduce_without_overrides_says_the_one_calibrated_set():
    from twin.report.markdown import render_markdown
    text = render_markdown({"overrides": {}, "seed": 0}, quick=True, elapsed_s=1.0)
    assert "the one calibrated parameter set (`assets/calibrated.toml`), without overrides" in text


def test_experiment_cli_applies_overrides_and_rejects_unknown_ones(tmp_path):
    toml = tmp_path / "p.toml"
    toml.write_text("[control]\ngain_A = 1.0\n")
    runs = [run_cli("experiment", "ablation", "--quick", "--json", "--quiet", "--workers", "1", *extra)
            for extra in ([], ["--params", str(toml)], ["--set", "control.gain_A=1"])]
    default, from_toml, from_set = (json.loads(r.stdout)["rows"][0]["rmse_m"] for r in runs)
    assert from_toml == from_set != default  # A = 1 leaves DAC2's resolution no better than DAC1's
    bad = run_cli("experiment", "step", "--quick", "--set", "mechanics.stifness=3")
    assert bad.returncode == 2 and "unknown parameter 'mechanics.stifness'" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.parametrize("out", [".", "sub/.."])
def test_reproduce_into_the_current_folder_is_refused(tmp_path, monkeypatch, capsys, out):
    """The swap replaces the whole --out folder: the current folder cannot be it (nor hold it)."""
    from twin.cli import main
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path)
    assert main(["reproduce", "--quick", "--quiet", "--out", out]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0] == (f"twin: error: --out {out} is the current folder or holds it, which a "
                                        "complete reproduce would replace; give a new folder, e.g. --out report")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]


def test_table1_takes_a_subset_and_its_first_code_phase_is_the_plain_sine(twin, tmp_path):
    """The calibration asks table1 for a few coil-only rows; the phase-0 sine is the paper's sine itself (offset
    0), so its run is the one `Twin.run` gives; a row Table 1 does not have is refused before anything runs. A
    subset still writes its section and figure, with the column it did not run marked so."""
    res = table1.EXPERIMENT(Context(quick=True, workers=1), rows=[(1e-3, 1.0)], ecoil=(False,))
    written = write_experiment(res, tmp_path)
    assert {p.name for p in written} >= {"table1.md", "fig9_10_table1.png"}
    [line] = [ln for ln in (tmp_path / "table1.md").read_text().splitlines() if ln.startswith("| 1 | 1 | 15 |")]
    assert line.count("not run") == 5 and "| 0.166 |" in line and "| 0.555 |" in line  # the paper's 1 mm 1 Hz row
    [row] = res.data["rows"]
    assert (row["amplitude_m"], row["frequency_hz"], row["ecoil"], row["kp"]) == (1e-3, 1.0, False, 15.0)
    assert res.data["code_phases"] == CODE_PHASES_QUICK and list(res.settings) == ["1 mm 1 Hz coil"]
    plain = twin.run(Sine(amplitude=1e-3, frequency=1.0), duration=2.0, kp=15.0, ecoil=False, transient_s=1.0)
    assert res.settings["1 mm 1 Hz coil"]["rmse_m"] == plain.rmse
    # the row's RMSE is the RMSE of every code phase's window samples together, recomputed phase by phase
    windows = [plain.trace.error_m[plain.trace.t_s >= 1.0]]
    for offset in code_phase_offsets(quick=True)[1:]:
        r = twin.run(Sine(amplitude=1e-3 - offset, frequency=1.0), duration=2.0, kp=15.0, ecoil=False, transient_s=1.0)
        windows.append(r.trace.error_m[r.trace.t_s >= 1.0])
    pooled = np.sqrt(np.mean(np.square(np.concatenate(windows))))
    assert row["rmse_m"] == pytest.approx(pooled, rel=1e-12, abs=0)
    per_phase = [np.sqrt(np.mean(np.square(w))) for w in windows]
    assert row["rmse_range_m"] == [min(per_phase), max(per_phase)]
    assert abs(np.mean(per_phase) - pooled) > 1e-5 * pooled  # the phases differ: their mean is another number
    with pytest.raises(ConfigError, match="among Table 1's"):
        table1.EXPERIMENT(Context(quick=True), rows=[(0.7e-3, 1.0)])


def test_reproduce_svg_writes_every_figure_as_svg_too(tmp_path, monkeypatch):
    from twin.experiments import catalog
    monkeypatch.setattr(catalog, "report_order", lambda: ["phase-lag"])
    out = tmp_path / "r"
    reproduce(out, quick=True, workers=1, progress_enabled=False, svg=True)
    pngs = {p.stem for p in out.glob("*.png")}
    assert "fig_phase_lag_ilc" in pngs and {p.stem for p in out.glob("*.svg")} == pngs
    assert (out / "fig_phase_lag_ilc.svg").read_text().lstrip().startswith("<?xml")


def test_a_staircase_rmse_splits_into_its_transition_and_standstill_parts(twin):
    """The parts partition the metrics window: N e_rms^2 = N_t e_t^2 + N_s e_s^2, with the transition samples
    counted by hand: 50 ms (50 samples) after each of the 2 x 3 stair changes from 0.5 s."""
    from twin.experiments.resolution import rmse_parts, stairs, stairs_duration
    st = stairs(10e-9, True, 0.2)
    result = twin.run(st, duration=stairs_duration(st), transient_s=st.start)
    still, moving = rmse_parts(result.trace, st, 0.05)
    t, e = result.trace.t_s, result.trace.error_m
    window = t >= 0.5 - 1e-12
    k = np.round((t - 0.5) * 1000).astype(int)  # samples since the first stair
    settling = window & (k < 6 * 200) & (k % 200 < 50)
    assert np.count_nonzero(settling) == 6 * 50
    assert moving == pytest.approx(np.sqrt(np.mean(e[settling] ** 2)), rel=1e-12)
    assert still == pytest.approx(np.sqrt(np.mean(e[window & ~settling] ** 2)), rel=1e-12)
    n, n_t = np.count_nonzero(window), 300
    assert n * result.rmse ** 2 == pytest.approx(n_t * moving ** 2 + (n - n_t) * still ** 2, rel=1e-9)
