"""Rerun streaming: a saved recording read back, and a live run through a real loopback gRPC server."""
import os
import signal
import subprocess
import time
from collections import Counter

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from conftest import run_cli
from twin import Sine
from twin.viz.blueprint import ViewScales
from twin.viz.streaming import RerunStream, rerun_binary, start_loopback_server

SIGNALS = {"/signals/position": 2, "/signals/error_nm": 1, "/signals/true_error_nm": 1, "/signals/current_mA": 2,
           "/signals/dac1": 1, "/signals/dac2": 1, "/signals/ecoil_force_mN": 1, "/signals/force": 2,
           "/signals/drive_voltage": 1}  # entity: series per row


def _read(path):
    chunks = RrdReader(str(path)).stream().to_chunks()
    rows, widths, last = Counter(), {}, {}
    for c in chunks:
        if c.is_static:
            rows["static " + c.entity_path] += c.num_rows
            continue
        batch = c.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            rows[c.entity_path] += c.num_rows
            continue
        values = batch.column("Scalars:scalars").to_pylist()
        rows[c.entity_path] += c.num_rows
        widths[c.entity_path] = {len(v) for v in values}
        if c.entity_path in ("/signals/position", "/signals/true_error_nm"):
            ticks = batch.column("tick").to_pylist()
            i = int(np.argmax(ticks))
            if ticks[i] >= last.get(c.entity_path, (-1,))[0]:
                last[c.entity_path] = (ticks[i], values[i])
    if last:  # the true position x = r + (x - r): reference (mm, series 0) plus the true error (nm)
        (tick, position), (_, true_error) = last["/signals/position"], last["/signals/true_error_nm"]
        last = {"tick": tick, "value": position[0] + true_error[0] * 1e-6}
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
    assert rows["/stage/head"] == 60  # one pose every 10 samples
    assert rows["static /stage/head/coil"] == 1 and rows["static /run/description"] == 1
    assert rows["static /run/parameters"] == 1
    assert rows["static /stage/magnet_1"] == 1 and rows["static /stage/flexure_stage/flexure_1"] == 1
    assert last["tick"] == 599
    assert last["value"] == pytest.approx(result.trace.true_position_m[-1] * 1e3, rel=1e-9)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the proxy's stream is cut, not closed
def test_cli_streams_to_a_real_loopback_server(tmp_path):
    server, url = start_loopback_server()
    download = None
    try:
        assert "127.0.0.1" in url
        out = run_cli("run", "sine", "--duration", "0.5s", "--connect", "--url", url, "--json", "--quiet")
        assert out.returncode == 0, out.stderr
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
        assert last["tick"] == 499
        import json
        assert last["value"] == pytest.approx(json.loads(out.stdout)["final_position_m"] * 1e3, rel=1e-9)
    finally:
        if download and download.poll() is None:
            download.kill()
        os.kill(server.pid, signal.SIGTERM)
        server.wait(10)
    assert server.poll() is not None


def test_no_rerun_flag_streams_nothing(twin):
    from twin.cli import _rerun_target, build_parser
    from twin.viz.streaming import run_stream
    plain = _rerun_target(build_parser().parse_args(["run", "sine"]))
    with run_stream(plain, "run sine", twin.params, twin.model) as observers:
        assert observers == ()
    saving = _rerun_target(build_parser().parse_args(["run", "sine", "--save", "/dev/null"]))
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
    from twin.studies import report
    monkeypatch.setattr(report, "ORDER", ["ablation", "step"])
    path = tmp_path / "all.rrd"
    assert main(["reproduce", "--quick", "--workers", "1", "--quiet", "--out", str(tmp_path / "r"),
                 "--save", str(path)]) == 0
    rows, _, _ = _read(path)
    assert rows["/runs/ablation/force-to-current_on/signals/error_nm"] == 2000
    assert rows["/runs/step/step_coil/signals/error_nm"] == 1500  # the quick step: 1.5 s
