"""Studies at scale: the lean stepping model, tolerance draws, Monte Carlo and sensitivity, lost workers,
and Dask (a LocalCluster, and a scheduler and worker started with the dask CLI)."""
import dataclasses
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli
from controllers import StageController
from twin import Sine
from twin.hardware.stage_hardware import StageHardware
from twin.params import TwinParams
from twin.plant.actuator import lorentz_gain_installed
from twin.plant.model import build_model
from twin.sim.loop import Trace, run_closed_loop
from twin.sim.scenario import Scenario
from twin.sim.sweep import WORKER_DIED, sweep
from twin.experiments.catalog import Context
from twin.experiments.monte_carlo import EXPERIMENT as monte_carlo_study
from twin.experiments.sensitivity import EXPERIMENT as sensitivity_study
from twin.studies.tolerances import draw, load_tolerances, unit_overrides

SHORT = 0.3  # s: short runs where only exactness is asserted


def test_lean_model_steps_bit_identical_to_the_full_model(twin):
    """The meshes, contact and constraint change nothing in the dynamics: a 10 Hz closed loop (Kp 175,
    e-coil on) on the full physical model, damper-compensated alike, gives the same bits in every signal."""
    import mujoco
    full = build_model(twin.params, twin.plant_table, visual=True, damper_compensated=True)
    lean = twin.stepping_model
    meshes = lambda m: int(np.sum(m.geom_type == mujoco.mjtGeom.mjGEOM_MESH))  # noqa: E731
    assert meshes(full) >= 19 and meshes(lean) == 0
    assert lean.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    reference = Sine(amplitude=0.5e-3, frequency=10.0).position(np.arange(400) * 1e-3)
    traces = []
    for model in (full, lean):
        hardware = StageHardware(twin.params, model, summer_r2_ohm=twin.params.summing.built_r2_ohm(twin.params.control.gain_A), seed=3)
        controller = StageController(twin.with_overrides(**{"control.kp": 175.0}).controller_config(), twin.controller_table)
        with lorentz_gain_installed():
            traces.append(run_closed_loop(hardware, controller, reference))
    a, b = traces
    signals = [f.name for f in dataclasses.fields(Trace) if isinstance(getattr(a, f.name), np.ndarray)]
    assert len(signals) >= 8 and np.ptp(a.true_position_m) > 0.9e-3  # a real run: the head moved 1 mm p-p
    for name in signals:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def _toml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "tol.toml"
    path.write_text(text)
    return path


def test_tolerance_draws_follow_the_defaults_and_pin_the_controller():
    params = TwinParams.default()
    tols = {t.name: t for t in load_tolerances(params)}
    k, r2 = params.mechanics.stiffness_N_per_m, params.control.gain_A * params.summing.rf_ohm
    # the intervals as the paper states them, about the defaults of this run (Sec. 2.3, 2.5)
    assert tols["mechanics.stiffness_N_per_m"].bounds == pytest.approx((k * (1 - 0.071), k * (1 + 0.071)))
    assert tols["summing.r2_ohm"].bounds == pytest.approx((0.99 * r2, 1.01 * r2))
    values = draw(list(tols.values()), 64, seed=1)
    lo, hi = np.array([t.bounds for t in tols.values()]).T
    assert np.all(values >= lo) and np.all(values <= hi)
    # space-filling: every parameter's draws spread over its interval (64 Sobol' points: each eighth hit)
    for j in range(values.shape[1]):
        if hi[j] > lo[j]:
            assert len(np.unique(np.floor(8 * (values[:, j] - lo[j]) / (hi[j] - lo[j])).clip(0, 7))) == 8
    np.testing.assert_array_equal(values, draw(list(tols.values()), 64, seed=1))
    ov = unit_overrides(list(tols.values()), values[0], params)
    drawn = params.with_overrides(ov)
    assert drawn.mechanics.head_mass_kg != params.mechanics.head_mass_kg
    assert drawn.control.model_mass_kg == params.control.model_mass_kg  # the controller keeps its identified model
    assert drawn.control.transconductance_A_per_V == params.drive.transconductance_A_per_V


@pytest.mark.parametrize("text, message", [
    ('["mechanics.mass_kgg"]\nrelative = 0.01\nsource = "x"\n', "valid names: "),
    ('["mechanics.head_mass_kg"]\nrelative = -0.01\nsource = "x"\n', "relative must be >= 0"),
    ('["mechanics.head_mass_kg"]\nrelative = nan\nsource = "x"\n', "must be a finite number"),
    ('["mechanics.head_mass_kg"]\nrelative = 0.01\n', "needs its source"),
    ('["dac.dnl_lsb"]\nabsolute = 1\nsource = "x"\n', "leaves the parameter's range"),
])
def test_bad_tolerances_are_refused(tmp_path, text, message):
    from controllers.errors import ConfigError
    with pytest.raises(ConfigError, match=message):
        load_tolerances(TwinParams.default(), _toml(tmp_path, text))


def test_bad_study_input_on_the_command_line(tmp_path):
    out = run_cli("experiment", "monte-carlo", "--runs", "0")
    assert out.returncode == 2 and "twin: error: --runs must be an integer in [1, 100000], got 0" in out.stderr
    bad = _toml(tmp_path, '["coil.turns_x"]\nrelative = 0.01\nsource = "x"\n')
    out = run_cli("experiment", "monte-carlo", "--runs", "2", "--tolerances", str(bad))
    assert out.returncode == 2 and "unknown tolerance name(s) ['coil.turns_x']" in out.stderr
    assert "mechanics.stiffness_N_per_m" in out.stderr and "Traceback" not in out.stderr
    out = run_cli("experiment", "table1", "--runs", "3")
    assert out.returncode == 2 and "--runs applies to monte-carlo only, not table1" in out.stderr


def test_monte_carlo_summaries_percentiles_yield_and_failures(tmp_path):
    tol = _toml(tmp_path, '["mechanics.stiffness_N_per_m"]\nrelative = 0.071\nsource = "Sec. 2.5"\n'
                          '["control.kp"]\nrelative = 0.1\nsource = "x"\n')
    from controllers.errors import ConfigError
    with pytest.raises(ConfigError, match="unknown tolerance"):  # the controller's knowledge is never drawn
        monte_carlo_study(Context(workers=1), runs=2, tolerances=tol)
    tol = _toml(tmp_path, '["mechanics.stiffness_N_per_m"]\nrelative = 0.071\nsource = "Sec. 2.5"\n')
    result = monte_carlo_study(Context(quick=True, workers=1), runs=6, tolerances=tol, spec_rmse_m=1e-6)
    d = result.data
    rmse = np.array([u["results"]["sine"]["rmse_m"] for u in d["units"]])
    assert d["runs"] == 6 and not d["failed_runs"] and not result.traces
    assert d["rmse_m"]["sine"]["p50"] == pytest.approx(np.median(rmse), rel=1e-12)
    assert d["yield"] == pytest.approx(np.mean(rmse <= 1e-6))
    # a flexure off the controller's model, either way, leaves a feedforward error k_err x: the RMSE grows
    # with |k - k_nominal| (rank correlation of the drawn values, computed here)
    from scipy.stats import spearmanr
    k_nom = TwinParams.default().mechanics.stiffness_N_per_m
    off = [abs(u["parameters"]["mechanics.stiffness_N_per_m"] - k_nom) for u in d["units"]]
    assert spearmanr(off, rmse).statistic > 0.8, (off, rmse)
    assert d["influence"]["sine"][0]["spearman_rho_deviation"] == pytest.approx(spearmanr(off, rmse).statistic)
    # Kp far beyond the loop's stability (the e-coil's loop is unstable above Kp ~ 1e4): every run diverges,
    # is counted as failed, and keeps its drawn parameters
    bad = monte_carlo_study(Context(quick=True, workers=1, kp=1e6), runs=3, tolerances=tol).data
    assert bad["yield"] == 0.0 and len(bad["failed_runs"]) == 3
    assert all("diverged" in f["error"] and "mechanics.stiffness_N_per_m" in f["parameters"] for f in bad["failed_runs"])


def test_an_interrupted_monte_carlo_study_is_the_study_of_its_finished_stages(tmp_path):
    """Ctrl-C after the 3rd of 5 serial runs (raised from the progress callback, as a signal would arrive between
    runs): the study of those 3 stages, each as the uninterrupted study has it, percentiles over them."""
    from twin.experiments.result import ExperimentInterrupted
    tol = _toml(tmp_path, '["mechanics.stiffness_N_per_m"]\nrelative = 0.071\nsource = "Sec. 2.5"\n')

    class CtrlC:
        def runs(self, done, total, failed):
            if done == 3:
                raise KeyboardInterrupt

    with pytest.raises(ExperimentInterrupted) as stop:
        monte_carlo_study(Context(workers=1, progress=CtrlC()), runs=5, tolerances=tol)
    assert stop.value.finished == "3 of 5 stages finished (3 of 5 runs)"
    partial = stop.value.result.data
    full = monte_carlo_study(Context(workers=1), runs=5, tolerances=tol).data
    assert partial["runs"] == 3 and partial["units"] == full["units"][:3]
    assert partial["interrupted"] == {"stages_requested": 5, "runs_finished": 3, "runs_requested": 5}
    rmse = [u["results"]["sine"]["rmse_m"] for u in full["units"][:3]]
    assert partial["rmse_m"]["sine"]["p50"] == np.median(rmse)


def test_sensitivity_ranks_the_stiffness_above_a_resistor(tmp_path):
    """The controller's feedforward assumes the nominal k: a 7 % stiffness error moves the error more than a
    1 % input resistor, which scales only the sub-LSB fine DAC's path (Eq. 4)."""
    tol = _toml(tmp_path, '["mechanics.stiffness_N_per_m"]\nrelative = 0.071\nsource = "Sec. 2.5"\n'
                          '["summing.r2_ohm"]\nrelative = 0.01\nsource = "Sec. 2.3"\n')
    d = sensitivity_study(Context(quick=True, workers=1), method="morris", samples=3, tolerances=tol).data
    assert d["runs"] == 3 * (2 + 1) and [r["parameter"] for r in d["indices"]][0] == "mechanics.stiffness_N_per_m"
    stiffness, resistor = d["indices"]
    # the ranking is resolved: the two 95 % intervals of mu* do not overlap
    low, high = stiffness["mu_star"] - stiffness["mu_star_conf"], resistor["mu_star"] + resistor["mu_star_conf"]
    assert low > high, d["indices"]


def exit_worker(config, table):  # a controller factory that kills the process running it
    os._exit(3)


def test_a_worker_that_dies_is_retried_once_then_reported(twin):
    good = [Scenario(Sine(0.1e-3, 5.0), SHORT, seed=s) for s in range(3)]
    killer = Scenario(Sine(0.1e-3, 5.0), SHORT, controller=exit_worker)
    outcomes = sweep(good + [killer], workers=2, keep_traces=False)
    assert [o.ok for o in outcomes] == [True, True, True, False]
    assert outcomes[3].error.startswith(WORKER_DIED)
    for cfg, out in zip(good, outcomes):  # the others finish, with the results of a serial run
        assert out.summary["rmse_m"] == twin.run(cfg).rmse and out.result is None


def _configs():
    return [Scenario(Sine(0.2e-3, 5.0), SHORT, seed=s, overrides={"mechanics.head_mass_kg": 0.089 + 0.001 * s})
            for s in range(4)]


def test_local_dask_cluster_gives_the_local_pool_bits():
    distributed = pytest.importorskip("distributed")
    local = sweep(_configs(), workers=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        remote = sweep(_configs(), executor=client.get_executor(pure=False))
    for a, b in zip(local, remote):
        assert a.ok and b.ok
        for name in ("true_position_m", "error_m", "dac1_code", "dac2_code"):
            np.testing.assert_array_equal(getattr(a.result.trace, name), getattr(b.result.trace, name))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_is_a_clear_error_and_writes_nothing(tmp_path):
    start = time.monotonic()
    out = run_cli("experiment", "gain-sweep", "--quick", "--scheduler", f"tcp://127.0.0.1:{_free_port()}",
                  "--out", str(tmp_path / "out"))
    assert time.monotonic() - start < 10 + 5  # the 5 s connect timeout, plus Python's start-up
    assert out.returncode == 2 and "twin: error: cannot reach the Dask scheduler" in out.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_dask_cli_scheduler_and_worker_run_a_study_bit_for_bit(tmp_path):
    """A scheduler and a worker started with the dask CLI as separate processes (the installed package only,
    started in another folder): the Monte Carlo study's JSON equals the local pool's."""
    distributed = pytest.importorskip("distributed")
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    dask = str(Path(sys.executable).parent / "dask")  # the CLI the package installs beside this Python
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1",
                               "--port", str(port), "--no-dashboard"], cwd=tmp_path, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        procs.append(subprocess.Popen([dask, "worker",
                                       f"tcp://127.0.0.1:{port}", "--nthreads", "1", "--nworkers", "2",
                                       "--no-dashboard"], cwd=tmp_path, env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with distributed.Client(f"tcp://127.0.0.1:{port}", timeout="60s") as client:
            client.wait_for_workers(2, timeout=120)  # both worker processes up, however loaded the machine
        args = ["experiment", "monte-carlo", "--runs", "4", "--quiet", "--json"]
        remote = run_cli(*args, "--scheduler", f"tcp://127.0.0.1:{port}", timeout=180)
        local = run_cli(*args, "--workers", "2", timeout=180)
        assert remote.returncode == 0, remote.stderr
        assert remote.stdout == local.stdout and '"runs": 4' in local.stdout
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(timeout=30)


def test_influence_ranks_by_the_size_of_rho_not_its_sign():
    """A part whose deviation lowers the RMSE (rho = -1 by construction) is more influential than one whose
    deviation raises it less tightly (0 < rho < 1): |rho| ranks, the sign stays in the row."""
    from twin.experiments.monte_carlo import _influence
    from twin.studies.tolerances import Tolerance
    dev = np.arange(1.0, 11.0)
    strong = Tolerance("a.strong", 0.0, -10.0, 10.0, "test")
    weak = Tolerance("b.weak", 0.0, -10.0, 10.0, "test")
    metric = -dev  # monotone decreasing in strong's |deviation|: Spearman rho = -1 exactly
    weak_dev = np.array([7.0, 8.0, 9.0, 10.0, 5.0, 6.0, 3.0, 4.0, 1.0, 2.0])  # falls with dev, out of order
    rows = _influence([weak, strong], np.column_stack([weak_dev, dev]), metric)
    assert [r["parameter"] for r in rows] == ["a.strong", "b.weak"]
    assert rows[0]["spearman_rho_deviation"] == pytest.approx(-1.0)
    assert 0 < rows[1]["spearman_rho_deviation"] < 1
