"""Rerun streaming: a saved recording read back, a live run through a real loopback gRPC server, Rerun's flags
together, a recording on stdout (and a pipe closed early), and a viewer that never answers."""
import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from conftest import run_cli
from twin import Sine
from twin.viz.blueprint import ViewScales
from twin.viz.streaming import RerunStream, rerun_binary, start_loopback_server

SIGNALS = {"/signals/position": 2, "/signals/error_nm": 1, "/signals/true_error_nm": 1, "/signals/current_mA": 2,
           "/signals/dac1": 1, "/signals/dac2": 1, "/signals/ecoil_force_mN": 1}  # entity: series per row


def _read(path):
    chunks = RrdReader(str(path)).stream().to_chunks()
    rows, widths, last = Counter(), {}, {}
    for c in chunks:
        if c.is_static:
            rows["static " + c.entity_path] += c.num_rows
            continue
        batch = c.to_record_batch()
        # one timeline, the view's: a second one (tick, log_time) is one the viewer could open on
        assert {n for n in batch.schema.names if ":" not in n and not n.startswith("rerun.")} == {"sim_time"}
        if "Scalars:scalars" not in batch.schema.names:
            rows[c.entity_path] += c.num_rows
            continue
        values = batch.column("Scalars:scalars").to_pylist()
        rows[c.entity_path] += c.num_rows
        widths[c.entity_path] = {len(v) for v in values}
        if c.entity_path in ("/signals/position", "/signals/true_error_nm"):
            t_ns = batch.column("sim_time").cast(pa.int64()).to_numpy()
            i = int(np.argmax(t_ns))
            if t_ns[i] >= last.get(c.entity_path, (-1,))[0]:
                last[c.entity_path] = (t_ns[i], values[i])
    if last:  # the true position x = r + (x - r): reference (mm, series 0) plus the true error (nm)
        (t_ns, position), (_, true_error) = last["/signals/position"], last["/signals/true_error_nm"]
        last = {"t_s": t_ns * 1e-9, "value": position[0] + true_error[0] * 1e-6}
    return rows, widths, last


def test_saved_recording_holds_every_signal_and_the_final_position(twin, tmp_path):
    path = tmp_path / "run.rrd"
    rec = rr.RecordingStream("test_twin")
    rec.save(str(path))
    stream = RerunStream(rec, name="test", model=twin.model, params=twin.params, scales=ViewScales(magnification=1e3))
    result = twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=0.6, observers=(stream,))
    rec.flush()
    rec.disconnect()
    rows, widths, last = _read(path)
    for entity, series in SIGNALS.items():
        assert rows[entity] == len(result.trace) == 600, entity
        assert widths[entity] == {series}, entity
    assert rows["/stage/head"] == 30  # one pose every 20 samples (50 Hz)
    assert rows["static /stage/head/coil"] == 1 and rows["static /run/description"] == 1
    assert rows["static /run/parameters"] == 1
    assert rows["static /stage/magnet_1"] == 1 and rows["static /stage/flexure_stage/flexure_1"] == 1
    assert last["t_s"] == pytest.approx(0.599, abs=1e-9)  # the last sample, on the sim_time timeline (ns)
    assert last["value"] == pytest.approx(result.trace.true_position_m[-1] * 1e3, rel=1e-9)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the proxy's stream is cut, not closed
def test_cli_streams_to_a_real_loopback_server(tmp_path):
    server, url = start_loopback_server()
    download = None
    try:
        assert "127.0.0.1" in url
        saved = tmp_path / "also.rrd"  # two of Rerun's flags at once: both get the recording
        out = run_cli("run", "sine", "--duration", "0.5s", "--connect", "--url", url, "--save", str(saved), "--json",
                      "--quiet")
        assert out.returncode == 0, out.stderr
        assert _read(saved)[0]["/signals/position"] == 500
        download = subprocess.Popen([rerun_binary(), "download", url, "-o", str(tmp_path)],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
        target = tmp_path / "output.rrd"
        size, stable_since, deadline = -1, time.monotonic(), time.monotonic() + 30
        while time.monotonic() < deadline:  # the proxy's stream never ends: wait until the file stops growing
            now = target.stat().st_size if target.exists() else -1
            if now != size:
                size, stable_since = now, time.monotonic()
            elif size > 0 and time.monotonic() - stable_since > 1.5:
                break
            time.sleep(0.2)
        download.terminate()
        download.wait(10)
        rows, _, last = _read(target)
        assert rows["/signals/position"] == 500
        assert last["t_s"] == pytest.approx(0.499, abs=1e-9)
        assert last["value"] == pytest.approx(json.loads(out.stdout)["final_position_m"] * 1e3, rel=1e-9)
    finally:
        if download and download.poll() is None:
            download.kill()
        os.kill(server.pid, signal.SIGTERM)
        server.wait(10)
    assert server.poll() is not None


def test_stdout_carries_the_recording_alone_and_save_gets_it_too(tmp_path):
    saved, piped = tmp_path / "saved.rrd", tmp_path / "piped.rrd"
    with piped.open("wb") as fh:
        out = subprocess.run([sys.executable, "-m", "twin", "run", "sine", "--duration", "0.5s", "--stdout", "--save",
                              str(saved), "--json", "--quiet"], stdout=fh, stderr=subprocess.PIPE, text=True,
                             timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stderr)["rmse_m"] > 0  # the result goes to stderr when stdout carries the recording
    # one recording, the same sinks' kind (a FileSink each): the same chunks, the recording's properties too
    (rows, widths, last), (saved_rows, saved_widths, saved_last) = _read(piped), _read(saved)
    assert rows["static /__properties"] > 0 and (rows, widths, last) == (saved_rows, saved_widths, saved_last) and rows["/signals/position"] == 500


def test_a_pipe_closed_early_ends_the_program_cleanly(tmp_path):
    run = subprocess.Popen([sys.executable, "-m", "twin", "run", "sine", "--duration", "3s", "--stdout"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=False, cwd=tmp_path)
    assert len(run.stdout.read(100)) == 100  # `| head -c 100`
    run.stdout.close()
    _, err = run.communicate(timeout=60)
    err = err.decode()
    assert run.returncode == 0 and "Traceback" not in err, err
    assert "sine: RMSE" in err and not list(tmp_path.iterdir())


def test_a_viewer_that_accepts_but_never_answers_is_refused_before_the_run():
    from twin.viz.streaming import check_viewer
    from controllers.errors import ConfigError
    with socket.create_server(("127.0.0.1", 0)) as server:  # listens, never speaks gRPC
        url = f"rerun+http://127.0.0.1:{server.getsockname()[1]}/proxy"
        start = time.monotonic()
        with pytest.raises(ConfigError, match=re.escape(f"no Rerun viewer listens at {url} (it does not answer)")):
            check_viewer(url)
        assert time.monotonic() - start < 5


def test_a_viewer_gone_at_the_end_costs_a_warning_not_the_result(twin, capsys):
    from twin.viz.streaming import _recording, RerunTarget, free_loopback_port
    url = f"rerun+http://127.0.0.1:{free_loopback_port()}/proxy"  # nobody there any more
    with _recording(RerunTarget(connect=True, url=url), None) as rec:
        rec.log("x", rr.Scalars([1.0]))
    assert "twin: warning: the recording did not reach every sink" in capsys.readouterr().err


def test_rerun_s_own_log_lines_stay_off_the_user_s_stderr(tmp_path):
    """D16: a peer that passes the viewer check (it answers HTTP/2's preface with SETTINGS) and then drops every
    connection makes Rerun's Rust side log ERROR lines, ANSI-coloured, to stderr; the user sees one plain warning
    of the twin's and the result."""
    import threading
    with socket.create_server(("127.0.0.1", 0)) as server:
        def answer_then_drop():
            while True:
                try:
                    conn, _ = server.accept()
                except OSError:
                    return
                with conn, contextlib.suppress(OSError):
                    conn.settimeout(1.0)
                    conn.recv(1024)
                    conn.sendall(bytes.fromhex("000000040000000000"))  # an empty SETTINGS frame, then gone

        threading.Thread(target=answer_then_drop, daemon=True).start()
        url = f"rerun+http://127.0.0.1:{server.getsockname()[1]}/proxy"
        out = subprocess.run([sys.executable, "-m", "twin", "run", "sine", "--duration", "0.3s", "--quiet", "--url",
                              url], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                             env={k: v for k, v in os.environ.items() if k != "RUST_LOG"})
    assert out.returncode == 0 and out.stdout.startswith("sine: RMSE"), out.stderr
    [line] = out.stderr.splitlines()
    assert line.startswith("twin: warning: the recording did not reach every sink: ") and url in line, out.stderr


def test_serve_starts_a_loopback_grpc_server_left_running_as_its_help_says(tmp_path):
    from twin.viz.streaming import check_viewer
    help_text = " ".join(run_cli("run", "sine", "--help").stdout.split())
    assert ("--serve start a Rerun gRPC server on 127.0.0.1 (the rerun binary, left running after the command), "
            "stream to it and print its URL and process id") in help_text and "web viewer" not in help_text
    out = run_cli("run", "sine", "--duration", "0.3s", "--serve", "--quiet")
    said = re.search(r"rerun server on (rerun\+http://127\.0\.0\.1:\d+/proxy) \(pid (\d+)\)", out.stderr)
    assert out.returncode == 0 and said and "\x1b[" not in out.stderr, out.stderr
    pid = int(said.group(2))
    try:
        check_viewer(said.group(1))  # after the command: a gRPC server answers there
    finally:
        os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + 10
    while _running(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _running(pid)


def _running(pid: int) -> bool:
    """A process that exists and is not a zombie (Linux: /proc)."""
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_no_rerun_flag_streams_nothing(twin, tmp_path):
    from twin.cli import build_parser
    from twin.viz.streaming import rerun_target
    from twin.viz.streaming import run_stream
    plain = rerun_target(build_parser().parse_args(["run", "sine"]))
    with run_stream(plain, "run sine", twin.params, twin.model) as observers:
        assert observers == ()
    saving = rerun_target(build_parser().parse_args(["run", "sine", "--save", str(tmp_path / "run.rrd")]))
    with run_stream(saving, "run sine", twin.params, twin.model) as observers:
        assert len(observers) == 1


def test_experiment_streams_its_runs_to_a_recording(tmp_path):
    path = tmp_path / "ablation.rrd"
    out = run_cli("experiment", "ablation", "--quick", "--workers", "1", "--save", str(path), "--quiet", "--json")
    assert out.returncode == 0, out.stderr
    rows, _, _ = _read(path)
    for label in ("force-to-current_on", "force-to-current_off"):
        assert rows[f"/runs/ablation/{label}/signals/error_nm"] == 2000  # the quick ablation: 2 s at 1 kHz


def test_reproduce_saves_every_experiment_into_one_recording(tmp_path, monkeypatch):
    from twin.cli import main
    from twin.experiments import catalog
    monkeypatch.setattr(catalog, "report_order", lambda: ["ablation", "step"])
    path = tmp_path / "all.rrd"
    assert main(["reproduce", "--quick", "--workers", "1", "--quiet", "--out", str(tmp_path / "r"),
                 "--save", str(path)]) == 0
    rows, _, _ = _read(path)
    assert rows["/runs/ablation/force-to-current_on/signals/error_nm"] == 2000
    assert rows["/runs/step/step_coil/signals/error_nm"] == 1500  # the quick step: 1.5 s


@pytest.mark.parametrize("period_s, sends", [(0.0, 3), (3600.0, 1)])
def test_stream_sends_at_most_once_a_period_and_the_rest_at_the_end(twin, tmp_path, monkeypatch, period_s, sends):
    """The loop hands the stream 1000 samples at a time; it sends them when SEND_PERIOD_S has passed since its
    last send (a period of 0: every batch) and whatever is left at the run's end (an hour: one send)."""
    from twin.viz import streaming
    monkeypatch.setattr(streaming, "SEND_PERIOD_S", period_s)
    path = tmp_path / "run.rrd"
    rec = rr.RecordingStream("test_twin")
    rec.save(str(path))
    twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=3.0, observers=(RerunStream(rec, name="test"),))
    rec.flush()
    rec.disconnect()
    chunks = [c for c in RrdReader(str(path)).stream().to_chunks()
              if c.entity_path == "/signals/position" and not c.is_static]
    assert len(chunks) == sends and sum(c.num_rows for c in chunks) == 3000


def test_shaded_meshes_share_vertices_and_keep_every_corner(twin):
    """The recorded meshes index shared vertices; each face corner still has crease_normals' position and normal."""
    from twin.viz.streaming import crease_normals, shaded_meshes, stage_meshes
    corners = shared = 0
    for (path, mesh), (_, vertices, faces, _) in zip(shaded_meshes(twin.model), stage_meshes(twin.model)):
        positions, normals = crease_normals(vertices, faces)
        v = np.asarray(mesh.vertex_positions.as_arrow_array().flatten()).reshape(-1, 3)
        n = np.asarray(mesh.vertex_normals.as_arrow_array().flatten()).reshape(-1, 3)
        tri = np.asarray(mesh.triangle_indices.as_arrow_array().flatten()).ravel()
        np.testing.assert_allclose(v[tri], positions, atol=1e-5 * np.abs(positions).max(), err_msg=path)  # float32
        np.testing.assert_allclose(n[tri], normals, atol=1e-6, err_msg=path)
        corners, shared = corners + len(positions), shared + len(v)
    assert shared < 0.5 * corners  # smooth sides share their corners


def test_a_divergence_at_a_flush_sends_every_sample_held_back(twin, tmp_path, monkeypatch):
    """A reference stepping 2 mm (beyond the 1 mm lost-tracking limit) at sample 1000 diverges at k = 1000, the
    sample the loop last handed the stream; with an hour between sends the stream still holds samples 0-999 and
    the divergence must send them all."""
    from controllers import StageController
    from twin import RunDiverged
    from twin.plant.actuator import lorentz_gain_installed
    from twin.sim.loop import run_closed_loop
    from twin.viz import streaming
    monkeypatch.setattr(streaming, "SEND_PERIOD_S", 3600.0)
    path = tmp_path / "run.rrd"
    rec = rr.RecordingStream("test_twin")
    rec.save(str(path))
    reference = np.where(np.arange(2000) < 1000, 0.0, 2e-3)
    controller = StageController(twin.controller_config(), twin.controller_table)
    with lorentz_gain_installed(), pytest.raises(RunDiverged, match=r"diverged at t = 1\.0000 s") as info:
        run_closed_loop(twin.hardware(seed=0), controller, reference, observers=(RerunStream(rec, name="test"),))
    rec.flush()
    rec.disconnect()
    assert len(info.value.trace) == 1000
    rows, _, last = _read(path)
    for entity in SIGNALS:
        assert rows[entity] == 1000, entity
    assert last["t_s"] == pytest.approx(0.999, abs=1e-9)
    assert last["value"] == pytest.approx(info.value.trace.true_position_m[-1] * 1e3, rel=1e-9)


class _Interrupt:
    """An observer after the stream: Ctrl-C once the loop has handed out ``at`` samples."""

    def __init__(self, at: int | None) -> None:
        self.at = at

    def on_samples(self, trace, start, stop, events):
        if stop == self.at:
            raise KeyboardInterrupt


@pytest.mark.parametrize("interrupt_at, rows", [(1000, 1000), (None, 1500)])
def test_run_stream_sends_what_it_holds_once_whether_the_run_ends_or_is_cut_short(twin, tmp_path, monkeypatch,
                                                                                  interrupt_at, rows):
    """With an hour between sends the stream holds every sample until the end: a Ctrl-C after 1000 of 1500
    samples still records those 1000; a finished run records each of its 1500 samples once."""
    from twin.viz import streaming
    monkeypatch.setattr(streaming, "SEND_PERIOD_S", 3600.0)
    path = tmp_path / "run.rrd"
    target = streaming.RerunTarget(save=str(path))
    with pytest.raises(KeyboardInterrupt) if interrupt_at else contextlib.nullcontext():
        with streaming.run_stream(target, "run sine", twin.params, twin.model) as observers:
            twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=1.5,
                     observers=(*observers, _Interrupt(interrupt_at)))
    counted, _, last = _read(path)
    for entity in SIGNALS:
        assert counted[entity] == rows, entity
    assert counted["/stage/head"] == rows // 20  # one pose every 20 samples
    assert last["t_s"] == pytest.approx((rows - 1) * 1e-3, abs=1e-9)


def test_a_rerun_failure_while_sending_the_rest_is_a_warning_not_the_runs_error(twin, tmp_path, monkeypatch,
                                                                                 capsys):
    """The user's Ctrl-C comes through, not Rerun's error from sending the held-back samples."""
    from twin.viz import streaming
    monkeypatch.setattr(streaming, "SEND_PERIOD_S", 3600.0)
    target = streaming.RerunTarget(save=str(tmp_path / "run.rrd"))

    def refuse(*args, **kwargs):
        raise RuntimeError("sink gone")

    with pytest.raises(KeyboardInterrupt):
        with streaming.run_stream(target, "run sine", twin.params, twin.model) as (stream,):
            try:
                twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=1.5, observers=(stream, _Interrupt(1000)))
            finally:
                monkeypatch.setattr(stream.rec, "send_columns", refuse)
    # the loop handed 1000 samples; the stream held them (an hour between sends), then Rerun refused them
    assert "twin: warning: the last samples did not reach the recording: sink gone" in capsys.readouterr().err
