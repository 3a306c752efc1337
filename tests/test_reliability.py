"""Reliability (issue 25): a recording on stdout that is one RRD stream whatever the timing, a --scheduler where
no Dask listens, SIGTERM to a command with a worker pool, booleans given as numbers, the API's own mistakes."""
import contextlib
import http.server
import os
import socket
import subprocess
import sys
import textwrap
import threading
import time

import pytest
from rerun.chunk import RrdReader

from conftest import run_cli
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
