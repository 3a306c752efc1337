"""The paper's experiments at reduced length, the design equations and the reproduction report."""
import json
import re

import numpy as np
import pytest

from conftest import run_cli
from twin.studies import experiments as ex
from twin.studies.design import design_values, flexure_stiffness
from twin.studies.report import reproduce


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    results = reproduce(out, quick=True, progress_enabled=False)
    return out, results


def test_identification_recovers_the_model_within_2_percent(report):
    _, results = report
    ident = results["identify"]
    assert ident["m_kg"] == pytest.approx(0.085, rel=0.02)
    assert ident["c_N_s_per_m"] == pytest.approx(9.243, rel=0.02)
    assert ident["k_N_per_m"] == pytest.approx(1691.0, rel=0.02)
    assert ident["natural_frequency_hz"] == pytest.approx(22.45, rel=0.02)  # Sec. 4.1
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
    assert [row["gain"] for row in r["gain-sweep"]["rows"]] == ex.GAINS_A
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
    for line in t1:
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert float(cells[3]) / float(cells[4]) == pytest.approx(float(cells[5]), abs=0.01)
        assert cells[9] in ("fitted", "validated") and cells[11] == "withheld" and cells[14] == "predicted (withheld)"


def test_experiment_cli_json():
    out = run_cli("experiment", "ablation", "--quick", "--json", "--quiet", "--workers", "1")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)["rows"]
    assert [r["force_to_current"] for r in rows] == [True, False]


def test_interrupted_reproduce_keeps_what_finished(tmp_path, monkeypatch):
    from twin.studies import report

    def interrupted(**_):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "ORDER", ["ablation", "identify"])
    monkeypatch.setitem(report.EXPERIMENTS, "identify", interrupted)
    with pytest.raises(KeyboardInterrupt):
        report.reproduce(tmp_path, quick=True, workers=1, progress_enabled=False)
    saved = json.loads((tmp_path / "results.json").read_text())
    assert [r["force_to_current"] for r in saved["ablation"]["rows"]] == [True, False]
    text = (tmp_path / "report.md").read_text()
    assert "## System identification" in text and "not run" in text
    assert not list(tmp_path.glob("*.tmp"))


def test_experiment_cli_applies_overrides_and_rejects_unknown_ones(tmp_path):
    toml = tmp_path / "p.toml"
    toml.write_text("[control]\ngain_A = 1.0\n")
    runs = [run_cli("experiment", "ablation", "--quick", "--json", "--quiet", "--workers", "1", *extra)
            for extra in ([], ["--params", str(toml)], ["--set", "control.gain_A=1"])]
    default, from_toml, from_set = (json.loads(r.stdout)["rows"][0]["rmse_m"] for r in runs)
    assert from_toml == from_set != default  # A = 1 leaves DAC2's resolution no better than DAC1's
    bad = run_cli("experiment", "step", "--quick", "--set", "mechanics.stifness=3")
    assert bad.returncode == 2 and "unknown parameter 'mechanics.stifness'" in bad.stderr and "Traceback" not in bad.stderr
