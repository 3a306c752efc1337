"""Reliability (issue 25): a recording on stdout that is one RRD stream whatever the timing, a --scheduler where
no Dask listens, SIGTERM to a command with a worker pool, booleans given as numbers, the API's own mistakes."""
import contextlib
import http.server
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest
from rerun.chunk import RrdReader

from conftest import run_cli
from twin.experiments.catalog import Context
from twin.experiments.monte_carlo import EXPERIMENT as monte_carlo_study
from controllers.errors import ConfigError


def test_a_recording_on_stdout_sent_in_several_pieces_is_one_readable_rrd(tmp_path):
    # the flaky test's race made deterministic: data that reaches stdout in pieces far apart in time (the old
    # copier read its BinaryStream every 0.2 s, and each read was an RRD stream of its own with its own footer)
    script = textwrap.dedent("""
        import time
        import rerun as rr
        from twin.viz.streaming import RerunTarget, _recording
        with _recording(RerunTarget(stdout=True), None) as rec:
            for i in range(3):
                rec.send_columns("x", indexes=[rr.TimeColumn("sim_time", duration=[float(i)])],
                                 columns=rr.Scalars.columns(scalars=[float(i)]))
                rec.flush(timeout_sec=5)
                time.sleep(0.5)
    """)
    piped = tmp_path / "piped.rrd"
    with piped.open("wb") as fh:
        out = subprocess.run([sys.executable, "-c", script], stdout=fh, stderr=subprocess.PIPE, text=True,
                             timeout=120)
    assert out.returncode == 0 and not out.stderr, out.stderr
    data = piped.read_bytes()
    assert data.count(b"RRF2FOOT") == 1  # one stream, one footer
    rows = sum(c.num_rows for c in RrdReader(str(piped)).stream().to_chunks()
               if c.entity_path == "/x" and not c.is_static)
    assert rows == 3


# --- D1: a --scheduler where something other than Dask listens -------------------------------------------------

@contextlib.contextmanager
def _http_server():
    """A real HTTP server on loopback: accepts, reads, waits for a request line that Dask never sends."""
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{httpd.server_address[1]}"
    finally:
        httpd.shutdown()
        httpd.server_close()


@contextlib.contextmanager
def _byte_server():
    """A port that sends random bytes to whoever connects (the first 8 are Dask's length word: exabytes)."""
    server = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def serve() -> None:
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = server.accept()
            except OSError:
                continue
            with conn:
                with contextlib.suppress(OSError):
                    while not stop.is_set():
                        conn.sendall(b"\xff" * 8 + os.urandom(4096))
                        time.sleep(0.01)
    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    finally:
        stop.set()
        thread.join()
        server.close()


@pytest.mark.parametrize("server, why", [(_http_server, "sent no Dask handshake within 2 s"),
                                         (_byte_server, "its first message announces 18446744073709551615 bytes")])
def test_a_scheduler_address_where_something_else_listens_is_refused_within_the_deadline(server, why):
    import distributed  # noqa: F401  (imported before the clock starts: seconds on a loaded machine)
    from twin.sim.cluster import CONNECT_TIMEOUT_S, dask_executor
    with server() as address:
        start = time.monotonic()
        with pytest.raises(ConfigError) as exc:
            with dask_executor(address):
                pass
        elapsed = time.monotonic() - start
    assert str(exc.value).startswith(f"--scheduler {address} is not a Dask scheduler (") and why in str(exc.value)
    assert elapsed < CONNECT_TIMEOUT_S


def test_the_cli_refuses_an_http_server_as_scheduler_in_one_line_before_any_run(tmp_path):
    with _http_server() as address:
        start = time.monotonic()
        out = run_cli("experiment", "gain-sweep", "--quick", "--scheduler", address, "--out", str(tmp_path / "out"))
        elapsed = time.monotonic() - start
    assert out.returncode == 2, out.stderr
    assert out.stderr.splitlines() == [out.stderr.strip()] and out.stderr.startswith(
        f"twin: error: --scheduler {address} is not a Dask scheduler ("), out.stderr
    assert elapsed < 10 + 5  # the 2 s handshake wait, plus Python's and dask's start-up (as an unreachable one)
    assert not (tmp_path / "out").exists()


def test_a_real_scheduler_passes_the_probe():
    from distributed import LocalCluster
    from twin.sim.cluster import check_scheduler
    with LocalCluster(n_workers=0, processes=False, dashboard_address=None, scheduler_port=0) as cluster:
        check_scheduler(cluster.scheduler_address)  # no ConfigError: the handshake is Dask's


# --- D2: SIGTERM to a command with a worker pool ----------------------------------------------------------------

def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(FileNotFoundError):
            out += [int(c) for c in open(f"/proc/{pid}/task/{task}/children").read().split()]
    return out


def _alive(pid: int) -> bool:
    """A process that exists and is not a zombie (an orphan re-parented to PID 1 counts as alive)."""
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _start_and_signal(tmp_path, args: list[str], *, when: str, sig: int) -> tuple[int, str, list[int], float, str]:
    """Start ``twin ARGS`` with its own pipes, wait until its two pool workers exist and ``when`` is on stderr,
    send ``sig`` to the main process alone; the exit status, stderr, the workers, the seconds until EOF and
    stdout."""
    # SIGINT as a terminal gives it: a process inherits an ignored SIGINT (an earlier test's library in this pytest
    # worker left it so), and Python then installs no KeyboardInterrupt for it: the study ran on to its end
    proc = subprocess.Popen([sys.executable, "-m", "twin", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp_path, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True)
    reader.start()
    out: list[str] = []
    eof = threading.Thread(target=lambda: out.append(proc.stdout.read()), daemon=True)  # returns at EOF: every
    eof.start()                                                       # holder of the pipe (the workers too) has gone
    try:
        deadline = time.monotonic() + 120
        while not (len(_children(proc.pid)) >= 2 and when in "".join(err)):
            assert proc.poll() is None and time.monotonic() < deadline, "".join(err)
            time.sleep(0.05)
        workers = _children(proc.pid)
        os.kill(proc.pid, sig)
        start = time.monotonic()
        eof.join(60)
        reader.join(60)
        eof_s = time.monotonic() - start
        assert not eof.is_alive(), f"no EOF 60 s after signal {sig}: a process holds the pipes; {''.join(err)}"
        proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, "".join(err), workers, eof_s, "".join(out)


pytestmark_linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and PR_SET_PDEATHSIG")


@pytestmark_linux
def test_sigterm_to_reproduce_stops_its_workers_keeps_the_finished_experiment_and_exits_143(tmp_path):
    import signal
    status, err, workers, eof_s, _ = _start_and_signal(
        tmp_path, ["reproduce", "--quick", "--workers", "2", "--out", "rep"], when="[2/9] table1", sig=signal.SIGTERM)
    assert status == 143 and "Traceback" not in err, err
    assert err.splitlines()[-1] == (f"twin: terminated (SIGTERM): 1 finished experiment(s) kept in "
                                    f"{tmp_path / 'rep.partial'}; rep keeps its previous report, if it had one")
    assert "identify" in json.loads((tmp_path / "rep.partial" / "results.json").read_text())
    assert len(workers) == 2 and not [w for w in workers if _alive(w)] and eof_s < 30


# 40 runs: the 39 after the first take seconds however fast the machine; with 12 a study finished before the signal
MC_RUNS = 40
MC_KEPT = rf"(\d+) of {MC_RUNS} stages finished \((\d+) of {MC_RUNS} runs\); "


@pytestmark_linux
def test_sigterm_to_a_monte_carlo_study_stops_its_workers_keeps_its_finished_stages_and_exits_143(tmp_path):
    import re
    import signal
    status, err, workers, _, out = _start_and_signal(
        tmp_path, ["experiment", "monte-carlo", "--runs", str(MC_RUNS), "--workers", "2", "--json"],
        when=f"1/{MC_RUNS} runs", sig=signal.SIGTERM)
    assert status == 143 and "Traceback" not in err, err
    kept = re.fullmatch("twin: terminated \\(SIGTERM\\): " + MC_KEPT + r"their results are above \(--out DIR writes "
                        r"them\)", err.splitlines()[-1])
    assert kept, err
    data = json.loads(out)  # no --out: the finished stages' study on stdout
    assert data["runs"] == int(kept.group(1)) >= 1 and data["interrupted"]["runs_finished"] == int(kept.group(2))
    assert len(workers) == 2 and not [w for w in workers if _alive(w)]


@pytestmark_linux
def test_ctrl_c_in_a_monte_carlo_study_writes_the_finished_stages_as_the_full_study_has_them(tmp_path):
    """D10: the stages finished before Ctrl-C are written to --out, each with the results an uninterrupted
    study gives it, and the message says how many of how many; exit 130."""
    import re
    import signal
    status, err, workers, _, _ = _start_and_signal(
        tmp_path, ["experiment", "monte-carlo", "--runs", str(MC_RUNS), "--workers", "2", "--out", "mc"],
        when=f"1/{MC_RUNS} runs", sig=signal.SIGINT)
    assert status == 130 and "Traceback" not in err, err
    written = tmp_path / "mc" / "monte-carlo.json"
    kept = re.fullmatch("twin: interrupted: " + MC_KEPT + f"kept in {re.escape(str(written.relative_to(tmp_path)))}",
                        err.splitlines()[-1])
    assert kept, err
    partial = json.loads(written.read_text())
    n = int(kept.group(1))
    assert 1 <= n < MC_RUNS and partial["runs"] == n and len(partial["units"]) == n
    assert partial["interrupted"] == {"stages_requested": MC_RUNS, "runs_finished": int(kept.group(2)),
                                      "runs_requested": MC_RUNS}
    full = json.loads(json.dumps(monte_carlo_study(Context(workers=1), runs=MC_RUNS).data))
    by_unit = {u["unit"]: u for u in full["units"]}
    assert all(u == by_unit[u["unit"]] for u in partial["units"])
    assert (tmp_path / "mc" / "monte_carlo.png").stat().st_size > 10_000
    assert len(workers) == 2 and not [w for w in workers if _alive(w)]


@pytestmark_linux
def test_pool_workers_die_with_a_parent_killed_outright(tmp_path):
    import signal
    status, err, workers, eof_s, _ = _start_and_signal(
        tmp_path, ["experiment", "monte-carlo", "--runs", "40", "--workers", "2"], when="1/40 runs",
        sig=signal.SIGKILL)
    assert status == -signal.SIGKILL and len(workers) == 2
    deadline = time.monotonic() + 10  # the kernel's death signal: at once; reaping by PID 1 may take a moment
    while [w for w in workers if _alive(w)] and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [w for w in workers if _alive(w)] and eof_s < 30


# --- D3: booleans are not numbers -------------------------------------------------------------------------------

@pytest.mark.parametrize("table, line, key", [("run", 'duration = true', "duration"),
                                              ("run", 'transient = true', "transient"),
                                              ("controller", "kp = true", "kp"),
                                              ("trajectory", "amplitude = true", "amplitude")])
def test_a_scenario_file_refuses_a_boolean_where_a_number_goes(tmp_path, table, line, key):
    run = {"run": 'duration = "0.5s"', "controller": "", "trajectory": ""}
    text = (f'[trajectory]\nkind = "sine"\n{line if table == "trajectory" else ""}\n'
            f'[run]\n{run["run"] if key != "duration" else ""}\n{line if table == "run" else ""}\n'
            f'[controller]\n{line if table == "controller" else ""}\n')
    path = tmp_path / "s.toml"
    path.write_text(text)
    out = run_cli("run", "scenario", str(path), "--quiet")
    assert out.returncode == 2 and out.stdout == "", out.stderr
    assert out.stderr.startswith(f"twin: error: {path}: {key} must be a number") and "the boolean True" in out.stderr
    assert len(out.stderr.splitlines()) == 1 and "Traceback" not in out.stderr


@pytest.mark.parametrize("make", [lambda: __import__("twin").Sine(amplitude=True),
                                  lambda: __import__("twin").Sine(frequency=True),
                                  lambda: __import__("twin").Step(height=True),
                                  lambda: __import__("twin").Sine(amplitude=__import__("numpy").bool_(True))],
                         ids=["sine-amplitude", "sine-frequency", "step-height", "numpy-bool"])
def test_python_trajectories_refuse_a_boolean_as_a_number(make):
    with pytest.raises(ConfigError, match="got the boolean True; give a number"):
        make()


def test_a_number_is_still_a_number():
    from twin import Sine
    from twin.units import parse_quantity
    assert Sine(amplitude=1e-4).amplitude == 1e-4 and parse_quantity(2, "time") == 2.0


# --- D13: the API's own mistakes ----------------------------------------------------------------------------------

def test_ecoil_none_is_refused_rather_than_run_coil_only():
    from twin import Sine
    from twin.sim.scenario import Scenario
    with pytest.raises(ConfigError, match=r"ecoil must be True .* or False .*, got None"):
        Scenario(Sine(), 1.0, ecoil=None)


def test_a_single_fault_string_is_one_fault():
    from twin import Sine
    from twin.hardware.faults import Fault
    from twin.sim.scenario import Scenario
    one = Scenario(Sine(), 1.0, faults="coil-open@0.5s").faults
    assert one == Scenario(Sine(), 1.0, faults=["coil-open@0.5s"]).faults
    assert len(one) == 1 and isinstance(one[0], Fault) and one[0].kind == "coil-open" and one[0].start_s == 0.5


@pytest.mark.parametrize("configs, message", [([1, 2], r"configs\[0\] is int 1, not a Scenario"),
                                              (5, "sweep takes a list of Scenarios, got int")])
def test_sweep_names_what_is_not_a_scenario(configs, message):
    from twin.sweep import sweep
    with pytest.raises(ConfigError, match=message):
        sweep(configs)


@pytest.mark.parametrize("workers", [0, -1, 1.5, True])
def test_sweep_refuses_workers_the_cli_refuses(workers):
    from twin import Sine
    from twin.sim.scenario import Scenario
    from twin.sweep import sweep
    with pytest.raises(ConfigError, match=r"workers must be a whole number >= 1"):
        sweep([Scenario(Sine(), 0.01)], workers=workers)


# --- D17: a metric needs a window of a few samples --------------------------------------------------------------

def test_a_metrics_window_of_fewer_than_ten_samples_is_refused_and_ten_are_measured(twin):
    from twin import Sine
    with pytest.raises(ConfigError, match=r"metrics window holds 9 sample\(s\) .* at least 10 \(10 ms\)"):
        twin.run(Sine(), duration=0.009)
    with pytest.raises(ConfigError, match=r"metrics window holds 4 sample\(s\)"):
        twin.run(Sine(), duration=1.004, transient_s=1.0)  # 1.000 ... 1.003 s after the transient
    result = twin.run(Sine(), duration=0.010)
    e = result.trace.error_m  # the window is the whole run: 10 samples, recomputed here
    assert len(e) == 10 and result.rmse == pytest.approx(float(np.sqrt(np.mean(e ** 2))), rel=1e-12)
