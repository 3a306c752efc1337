"""The report's figures show what the tables measure; `twin experiment --list/--out/--seed/--kp`."""
import json

import numpy as np
import pytest

from conftest import run_cli
from twin.experiments import ablation, gain_sweep, resolution, step as step_experiment, table1 as table1_experiment
from twin.experiments.catalog import Context, catalog, get
from twin.experiments.result import ExperimentResult
from twin.report.writer import write_figures


@pytest.fixture(scope="module")
def table1():
    return table1_experiment.EXPERIMENT(Context(quick=True, workers=1))


@pytest.fixture(scope="module")
def step():
    return step_experiment.EXPERIMENT(Context(quick=True, workers=1))


def _lines(ax):
    return {round(float(line.get_ydata()[0]), 6) for line in ax.get_lines() if len(set(line.get_ydata())) == 1}


def test_table1_figure_shows_each_window_at_its_own_scale(table1):
    fig = get("table1").draw(table1, status="predicted")["fig9_10_table1"]
    left, right = fig.axes[0::2], fig.axes[1::2]
    assert len(right) == 6
    for ax_start, ax_win, row in zip(left, right, table1.data["rows"][0::2]):
        labels = [lab for lab, st in table1.settings.items()
                  if (st["trajectory"]["amplitude"], st["trajectory"]["frequency"]) == (row["amplitude_m"], row["frequency_hz"])]
        window = [np.abs(table1.traces[lab].error_m[table1.traces[lab].t_s >= 1.0]) for lab in labels]
        peak = max(float(w.max()) for w in window)
        startup = max(float(np.abs(table1.traces[lab].error_m).max()) for lab in labels)
        scale = 1e9 if ax_win.get_ylabel() == "e (nm)" else 1e6
        low, high = ax_win.get_ylim()
        top = max(peak, row["paper_maxe_m"]) * scale
        assert low <= -peak * scale and high >= top  # every window sample and the paper's MAXE are inside
        assert high - low < 3.0 * top  # ... at a scale the steady error fills
        assert startup > 3 * peak  # the start-up would have hidden it: it has its own panel
        assert ax_start.get_ylim()[0] <= -0.99 * startup * 1e6 or ax_start.get_ylim()[1] >= 0.99 * startup * 1e6
        assert round(row["paper_maxe_m"] * scale, 6) in _lines(ax_win)
    title = fig._suptitle.get_text()
    assert "Kp 15/125/175 N/m, Ki 11500 1/s, Kd 1 s, e-coil off/on, A 47, seed 0; predicted" in title


def test_table1_figure_shades_each_rows_maxe_interval_when_the_report_has_intervals(table1):
    """With ``maxe_m_p90`` in the rows (``twin reproduce --uncertainty``) each window panel shades +-[lo, hi] of
    its rows' MAXE; without, nothing is shaded."""
    import copy
    from dataclasses import replace
    plain = get("table1").draw(table1)["fig9_10_table1"]
    assert not any(ax.patches for ax in plain.axes[1::2])
    data = copy.deepcopy(table1.data)
    for k, row in enumerate(data["rows"]):  # intervals that differ per row and configuration
        row["maxe_m_p90"] = [row["maxe_m"] * (0.8 - 0.01 * k), row["maxe_m"] * (1.3 + 0.01 * k)]
    fig = get("table1").draw(replace(table1, data=data))["fig9_10_table1"]
    for ax, pair in zip(fig.axes[1::2], zip(data["rows"][0::2], data["rows"][1::2])):
        scale = 1e9 if ax.get_ylabel() == "e (nm)" else 1e6
        spans = sorted((round(p.get_bbox().y0, 9), round(p.get_bbox().y1, 9)) for p in ax.patches)
        expected = sorted((round(s * lo * scale, 9), round(s * hi * scale, 9))[::s]
                          for row in pair for lo, hi in [row["maxe_m_p90"]] for s in (1, -1))
        assert spans == expected
        assert ax.get_ylim()[1] >= max(r["maxe_m_p90"][1] for r in pair) * scale  # the bands are in view


def test_step_figure_draws_the_bands_without_clipping(step):
    fig = get("step").draw(step)["fig11_step"]
    band_ax = fig.axes[2]
    assert "0.0625 m/s ramp" in fig._suptitle.get_text() and "step" in fig._suptitle.get_text()
    low, high = band_ax.get_ylim()
    lines = _lines(band_ax)
    for row, (label, tr) in zip(step.data["rows"], step.traces.items()):
        e_nm = tr.error_m[tr.t_s >= step.data["settled_from_s"] - 1e-12] * 1e9
        assert low < e_nm.min() and e_nm.max() < high  # nothing clipped
        assert {round(row["error_band_m"] * 1e9, 6), round(-row["error_band_m"] * 1e9, 6)} <= lines
    assert {50.0, -50.0, 10.0, -10.0} <= lines  # Sec. 4.3: the paper's +-50 and +-10 nm bands


def test_resolution_and_gain_sweep_figures_mark_the_paper(tmp_path):
    res = resolution.EXPERIMENT(Context(quick=True, workers=1))
    legend = [t.get_text() for ax in get("resolution").draw(res)["fig12_resolution"].axes
              for t in ax.get_legend().get_texts()]
    assert "reference, 10 nm steps" in legend and "reference, 50 nm steps" in legend
    sweep = ExperimentResult("gain-sweep", {"rows": [{"gain": a, "rmse_m": 1e-8 * (1 + 1 / a), "maxe_m": 3e-8,
                                                         "rmse_range_m": [1e-8, 2e-8]} for a in gain_sweep.GAINS_A],
                                               "code_phases": 4, "note": ""})
    ax = get("gain-sweep").draw(sweep)["fig13_gain_sweep"].axes[0]
    verticals = {float(line.get_xdata()[0]) for line in ax.get_lines() if len(set(line.get_xdata())) == 1}
    assert {43.4, 47.0} <= verticals  # Eq. 3's A and the paper's chosen, "verified" A (Sec. 2.3, 5.1)
    assert not ax.containers  # no intervals without --uncertainty
    for k, row in enumerate(sweep.data["rows"]):
        row["rmse_m_p90"] = [0.9e-8, (1.5 + k) * 1e-8]
    ax = get("gain-sweep").draw(sweep)["fig13_gain_sweep"].axes[0]
    [bars] = ax.containers  # one error bar per A from its interval's low to its high end
    segments = [seg for col in bars.lines[2] for seg in col.get_segments()]
    assert [(round(s[0][1], 9), round(s[1][1], 9)) for s in segments] == \
        [(9.0, round(15.0 + 10 * k, 9)) for k in range(len(gain_sweep.GAINS_A))]
    paths = write_figures(get("gain-sweep"), sweep, tmp_path, svg=True)
    assert [p.name for p in paths] == ["fig13_gain_sweep.png", "fig13_gain_sweep.svg"]


def test_experiment_list_kp_seed_and_out(tmp_path):
    listed = run_cli("experiment", "--list")
    assert listed.returncode == 0
    lines = listed.stdout.strip().splitlines()
    assert [line.split()[0] for line in lines] == sorted(n for n, e in catalog().items() if e.listed) and all("Sec." in line for line in lines)
    for name, why in (("table1", "Kp per sine frequency"), ("identify", "open loop")):
        refused = run_cli("experiment", name, "--quick", "--kp", "30")
        assert refused.returncode == 2 and why in refused.stderr and "Traceback" not in refused.stderr
    none = run_cli("experiment")
    assert none.returncode == 2 and "--list" in none.stderr
    noisy = ("--set", "disturbances.d3.level=2e-5")  # the calibrated noise levels are zero: the seed needs noise
    out = ("--kp", "30", "--out", str(tmp_path))
    runs = {args: run_cli("experiment", "ablation", "--quick", "--json", "--quiet", "--workers", "1", *args)
            for args in ((), out, noisy, noisy + ("--seed", "1"))}
    rmse = {args: json.loads(r.stdout)["rows"][0]["rmse_m"] for args, r in runs.items()}
    assert rmse[out] != rmse[()] and rmse[noisy] != rmse[noisy + ("--seed", "1")]
    assert json.loads((tmp_path / "ablation.json").read_text())["rows"][0]["rmse_m"] == rmse[out]
    assert "## Force-to-current ablation" in (tmp_path / "ablation.md").read_text()
    assert (tmp_path / "fig6b_ablation.png").stat().st_size > 10_000
