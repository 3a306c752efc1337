"""Reliability (issue 25): a recording on stdout that is one RRD stream whatever the timing, a --scheduler where
no Dask listens, SIGTERM to a command with a worker pool, booleans given as numbers, the API's own mistakes."""
import subprocess
import sys
import textwrap

from rerun.chunk import RrdReader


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
