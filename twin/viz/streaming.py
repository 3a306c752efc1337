"""Live visualization in the Rerun viewer: the 3D stage and every signal of the chain, streamed as it runs.

The only module that logs to rerun (``blueprint`` lays the view out). ``RerunStream`` is a loop observer: the
loop hands it every 1000 samples (one simulated second), and it sends what is new at most five times a second
of wall time (``SEND_PERIOD_S``) and at the run's end (also one cut short by an exception: ``finish``), with
``rr.send_columns`` (one call per entity, not one ``rr.log`` per sample), on the ``sim_time`` timeline
(duration, s). What the view shows is recorded:

- ``signals/position`` [reference, measured] (in ``ViewScales.position_unit``: mm, um or nm),
  ``signals/error_nm`` e = y - r and ``signals/true_error_nm`` x - r (nm), ``signals/current_mA`` [command,
  actual] (mA), ``signals/dac1``, ``signals/dac2`` (codes), ``signals/ecoil_force_mN`` (mN), ``events`` (text
  log); an entity with several series carries one scalar per series in each row (every signal of the run is in
  its trace file, ``Trace.save``);
- ``stage/**``: the model's meshes (``assets/meshes``, as MuJoCo compiled them, with vertex normals split at
  sharp edges, ``crease_normals``) logged once as static, under their body; ``stage/head`` and
  ``stage/flexure_stage`` follow the simulated position at 50 Hz, magnified by ``ViewScales.magnification``
  (stated in the view's title and the run panel); ``stage/head/force`` is the Lorentz force as an arrow on the
  head's axis in front of its face, ``arrow_mm_per_N`` long per newton, labelled in mN;
- ``run/description`` (the run's settings in user units), ``run/parameters`` (every parameter, its source).

``RerunTarget`` says where a recording goes (the CLI builds it from Rerun's standard flags
``--headless --connect --serve --url --save --stdout``); ``run_stream`` and ``stream_results`` open it.
With no target nothing is streamed and nothing costs. The flags combine: every one given is a sink of the one
recording (``set_sinks``). ``--serve`` starts the ``rerun`` binary as a gRPC server bound to 127.0.0.1
(loopback) and leaves it running for viewers. ``--connect`` is refused before the run when no viewer listens
(``check_viewer``). ``--stdout`` is a ``FileSink`` into a pipe that threads copy to stdout (one RRD stream
whatever the load, ``_StdoutCopy``), so that a closed pipe (``| head -c 100``) stops the copy, not the run. Rerun's problems never lose a run's result: the
final flush waits at most ``FLUSH_TIMEOUT_S`` and a failure is a warning on stderr.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import queue
import re
import select
import shutil
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator
from urllib.parse import urlsplit

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from controllers.errors import ConfigError
from twin.hardware.stage_hardware import Event
from twin.params import TwinParams
from twin.sim.loop import Trace
from twin.viz.blueprint import (RUN_COLORS, SERIES_STYLES, TIMELINE, Camera, ViewScales, comparison_blueprint,
                                data_ranges, experiment_markdown, head_camera, merge_ranges, plots, run_blueprint,
                                run_series_style, settings_markdown, view_scales)

# wall time between sends: five updates a second keep a live view growing; a send costs 3-4 ms in the loop (ten
# entities at 0.1-0.3 ms each, the first after the loop's work up to 1 ms), 2 % of the time between sends
SEND_PERIOD_S = 0.2
TRANSFORM_EVERY = 20  # samples per 3D pose: 50 Hz is smooth to the eye and 20x cheaper
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"  # where --connect goes without --url (Rerun's default)
FLUSH_TIMEOUT_S = 5.0  # the longest a finished run waits for a viewer to take its recording


def add_rerun_args(parser: argparse.ArgumentParser) -> None:
    """Rerun's standard flags on a sub-command (the names of ``rr.script_add_args``; their help says what the twin
    does with them, which is not all of what Rerun's scripts do) plus the displacement magnification."""
    parser.add_argument("--headless", action="store_true",
                        help="record without a viewer or file: alone, the recording stays in this process (nothing "
                             "is shown or written)")
    parser.add_argument("--connect", action="store_true",
                        help=f"stream to a running Rerun viewer (--url, default {DEFAULT_URL}); refused before the "
                             "run when none answers there")
    parser.add_argument("--serve", action="store_true",
                        help="start a Rerun gRPC server on 127.0.0.1 (the rerun binary, left running after the "
                             "command), stream to it and print its URL and process id; open a viewer on it with "
                             "'rerun URL' (nothing is opened for you)")
    parser.add_argument("--url", default=None, help="the Rerun viewer to stream to (implies --connect)")
    parser.add_argument("--save", default=None, metavar="FILE.rrd",
                        help="write the recording to FILE.rrd (open it later with 'twin view FILE.rrd')")
    parser.add_argument("--stdout", action="store_true",
                        help="write the recording alone to stdout (redirect or pipe it); the result goes to stderr")
    parser.add_argument("--magnify", type=float, default=None,
                        help="3D displacement magnification (default: the run's peak reference shown as 5 mm)")


def rerun_target(args: argparse.Namespace) -> "RerunTarget":
    """Rerun's standard flags (``add_rerun_args``) as a plain ``RerunTarget``, checked before any run: the
    magnification, the URL's scheme, a writable ``--save`` file and a reachable viewer."""
    from twin.outputs import check_writable
    if args.magnify is not None and not (args.magnify > 0 and np.isfinite(args.magnify)):
        raise ConfigError(f"--magnify must be a positive finite factor, got {args.magnify:g}")
    if args.url and not args.url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        raise ConfigError(f"--url {args.url!r} is not a Rerun URL; give e.g. rerun+http://127.0.0.1:9876/proxy")
    if args.save:
        check_writable(args.save, "--save")
        if not args.save.lower().endswith(".rrd"):
            raise ConfigError(f"--save writes a Rerun recording: give a .rrd file, got {args.save}")
    if args.connect or args.url:
        check_viewer(args.url)
    return RerunTarget(connect=bool(args.connect), url=args.url, serve=bool(args.serve), save=args.save,
                       stdout=bool(args.stdout), headless=bool(args.headless), magnify=args.magnify)


@dataclass(frozen=True)
class RerunTarget:
    """Where a recording goes, as Rerun's standard flags say; all unset: nowhere (nothing is streamed)."""

    connect: bool = False
    url: str | None = None
    serve: bool = False
    save: str | None = None
    stdout: bool = False
    headless: bool = False
    magnify: float | None = None  # 3D displacement magnification; None: the run's peak shown as 5 mm

    @property
    def active(self) -> bool:
        return bool(self.connect or self.url or self.serve or self.save or self.stdout or self.headless)


class RerunStream:
    """Streams a run to a ``rr.RecordingStream`` in batches (an ``Observer`` of ``run_closed_loop``): the samples
    handed to it are sent once ``SEND_PERIOD_S`` has passed since the last send, and all of them at the end
    (``stop == len(trace)``, a divergence's partial trace too) or at ``finish`` (a run cut short)."""

    def __init__(self, recording: rr.RecordingStream, *, name: str, model: mujoco.MjModel | None = None,
                 params: TwinParams | None = None, scales: ViewScales = ViewScales(), settings: dict | None = None,
                 prefix: str = "", run_style: tuple[str, tuple[int, int, int]] | None = None) -> None:
        """``model=None`` streams the signals only (no 3D stage); ``prefix`` puts every entity below a path;
        ``run_style`` (label, colour) names and colours the series of one run among several (an experiment)."""
        if not scales.magnification > 0:
            raise ConfigError(f"magnification must be positive, got {scales.magnification:g}")
        self.rec = recording
        self.scales = scales
        self.prefix = prefix
        self.stage = model is not None
        self._events_sent = 0
        self._trace: Trace | None = None
        self._events: list[Event] = []
        self._stop = 0      # samples handed to the stream
        self._sent = 0      # samples sent
        self._log_static(name, params, settings or {}, model, run_style)
        self._sent_at = time.monotonic()

    def _log_static(self, name: str, params: TwinParams | None, settings: dict, model: mujoco.MjModel | None,
                    run_style: tuple[str, tuple[int, int, int]] | None) -> None:
        rec, pre = self.rec, self.prefix
        if not pre:
            rec.send_property("run", rr.AnyValues(experiment=name, magnification=self.scales.magnification))
        rec.log(f"{pre}run/description", rr.TextDocument(settings_markdown(name, settings, self.scales, self.stage),
                                                         media_type=rr.MediaType.MARKDOWN), static=True)
        if params is not None:
            table = ["| parameter | value | source |", "| --- | --- | --- |"]
            table += [f"| {k} | {v} | {s} |" for k, v, s in params.describe()]
            rec.log(f"{pre}run/parameters", rr.TextDocument("\n".join(table), media_type=rr.MediaType.MARKDOWN),
                    static=True)
        if model is not None:
            rec.log("stage", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
            rec.log("stage/head/force", rr.Arrows3D.from_fields(radii=[1.2], colors=[ARROW_RGB]), static=True)
            for path, mesh in shaded_meshes(model):
                rec.log(path, mesh, static=True)
        for path, style in SERIES_STYLES.items():
            if run_style is not None:
                style = run_series_style(path, *run_style)
            rec.log(pre + path, style.lines(), static=True)

    def on_samples(self, trace: Trace, start: int, stop: int, events: list[Event]) -> None:
        # against what was sent, not the loop's ``start``: a divergence at the sample of the last hand-over
        # (start == stop) ends the run, and the samples held back since the last send go with it
        if stop <= self._sent:
            return
        self._trace, self._stop, self._events = trace, stop, events
        if stop < len(trace) and time.monotonic() - self._sent_at < SEND_PERIOD_S:
            return  # a later call sends these samples with its own
        self._send_held()

    def finish(self) -> None:
        """Send the samples and events handed to the stream and not sent yet (up to ``SEND_PERIOD_S`` of wall
        time of a run ended by an exception or Ctrl-C); after a run's end, which sent them all, nothing. A failure
        to send is a warning on stderr: it must not replace the run's own error or result."""
        if self._stop <= self._sent and len(self._events) <= self._events_sent:
            return
        try:
            self._send_held()
        except Exception as exc:  # whatever Rerun raises: the run's own exception, or result, goes on
            print(f"twin: warning: the last samples did not reach the recording: {exc}", file=sys.stderr)

    def _send_held(self) -> None:
        assert self._trace is not None
        self._send(self._trace, self._sent, self._stop, self._events)
        self._sent, self._sent_at = self._stop, time.monotonic()

    def _send(self, trace: Trace, start: int, stop: int, events: list[Event]) -> None:
        rec = self.rec
        sl = slice(start, stop)
        idx = [rr.TimeColumn(TIMELINE, duration=trace.t_s[sl])]
        for path, series in entity_signals(trace, sl, self.scales).items():
            # one row per sample: an (n, series) array is partitioned by rows (rr.Scalars.columns infers it)
            scalars = (series[0] if len(series) == 1 else np.column_stack(series)).astype(float)
            rec.send_columns(self.prefix + path, indexes=idx, columns=rr.Scalars.columns(scalars=scalars))
        pose = np.arange(start + (-start) % TRANSFORM_EVERY, stop, TRANSFORM_EVERY)
        if self.stage and pose.size:
            self._send_poses(trace, pose)
        new = events[self._events_sent:]
        if new:  # faults (fault_<kind>) and a safety trip come this way too; rr.log would add log_time timelines
            text = [f"{ev.kind} at {ev.start_s:.3f} s" + (f": {ev.detail}" if ev.detail else "") for ev in new]
            rec.send_columns(f"{self.prefix}events",
                             indexes=[rr.TimeColumn(TIMELINE, duration=np.array([ev.start_s for ev in new]))],
                             columns=rr.TextLog.columns(text=text, level=[rr.TextLogLevel.WARN] * len(new)))
        self._events_sent = len(events)

    def _send_poses(self, trace: Trace, pose: np.ndarray) -> None:
        mag = self.scales.magnification
        x = trace.true_position_m[pose] * 1e3 * mag
        xi = trace.intermediate_position_m[pose] * 1e3 * mag
        pidx = [rr.TimeColumn(TIMELINE, duration=trace.t_s[pose])]
        zeros = np.zeros_like(x)
        self.rec.send_columns("stage/head", indexes=pidx,
                              columns=rr.Transform3D.columns(translation=np.column_stack([x, zeros, zeros])))
        self.rec.send_columns("stage/flexure_stage", indexes=pidx,
                              columns=rr.Transform3D.columns(translation=np.column_stack([xi, zeros, zeros])))
        force = trace.lorentz_force_N[pose]
        arrow = force * self.scales.arrow_mm_per_N
        # a pull (+x) starts at the face, a push (-x) ends there: the arrow stays in front of the head plate,
        # which would hide a push drawn from the face
        self.rec.send_columns("stage/head/force", indexes=pidx, columns=rr.Arrows3D.columns(
            origins=np.column_stack([ARROW_FACE_MM + np.maximum(-arrow, 0.0), zeros, zeros]),
            vectors=np.column_stack([arrow, zeros, zeros]), labels=[f"F = {1e3 * f:.3g} mN" for f in force]))

    def data_ranges(self) -> dict[str, tuple[float, float]]:
        """The plots' data extents over the samples handed to the stream so far (``blueprint.data_ranges``)."""
        return data_ranges(*_plot_signals(self._trace, self._stop, self.scales)) if self._trace is not None else {}


ARROW_FACE_MM = 8.0  # head frame, on its axis: the force arrow meets the head 3 mm in front of its face (x = 5 mm)
ARROW_RGB = (214, 39, 40)


def entity_signals(trace: Trace, sl: slice, scales: ViewScales) -> dict[str, list[np.ndarray]]:
    """Each streamed entity's series over the samples ``sl``, in its plot's units."""
    pos = scales.position_scale
    return {
        "signals/position": [trace.reference_m[sl] * pos, trace.measured_m[sl] * pos],
        "signals/error_nm": [trace.error_m[sl] * 1e9],
        "signals/true_error_nm": [(trace.true_position_m[sl] - trace.reference_m[sl]) * 1e9],
        "signals/current_mA": [trace.current_command_A[sl] * 1e3, trace.current_A[sl] * 1e3],
        "signals/dac1": [trace.dac1_code[sl]],
        "signals/dac2": [trace.dac2_code[sl]],
        "signals/ecoil_force_mN": [trace.force_ecoil_N[sl] * 1e3],
    }


def _plot_signals(trace: Trace, stop: int, scales: ViewScales) -> tuple[np.ndarray, dict[str, list[np.ndarray]]]:
    """What each plot of ``blueprint.plots`` draws, in its units, over the first ``stop`` samples."""
    signals = entity_signals(trace, slice(0, stop), scales)
    return trace.t_s[:stop], {p.key: [s for e in p.entities for s in signals[e]] for p in plots(scales)}


_SHADED: dict[int, tuple[mujoco.MjModel, list[tuple[str, rr.Mesh3D]]]] = {}


def shaded_meshes(model: mujoco.MjModel) -> list[tuple[str, rr.Mesh3D]]:
    """(entity path, ``rr.Mesh3D`` with crease normals) of every mesh of ``model``, built once per model (every
    run of a twin has the same). Face corners with the same position and normal share one vertex: a smooth side
    needs one per vertex, a sharp edge one per face, and the recording carries about a third of the corners."""
    cached = _SHADED.get(id(model))
    if cached is None or cached[0] is not model:  # the model is kept, so its id cannot be reused meanwhile
        meshes = []
        for path, vertices, faces, color in stage_meshes(model):
            positions, normals = crease_normals(vertices, faces)
            shared, corner_vertex = np.unique(np.column_stack([positions, normals]), axis=0, return_inverse=True)
            meshes.append((path, rr.Mesh3D(vertex_positions=shared[:, :3], vertex_normals=shared[:, 3:],
                                           triangle_indices=corner_vertex.reshape(-1, 3).astype(np.uint32),
                                           albedo_factor=color)))
        cached = _SHADED[id(model)] = (model, meshes)
    return cached[1]


def stage_meshes(model: mujoco.MjModel) -> list[tuple[str, np.ndarray, np.ndarray, tuple[int, int, int]]]:
    """(entity path, vertices in the body frame (mm), faces, RGB) of every mesh geom of the model."""
    out = []
    for g in range(model.ngeom):
        mesh = model.geom_dataid[g]
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH or mesh < 0:
            continue
        v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.geom_quat[g])
        vertices = (model.mesh_vert[v0:v0 + nv] @ rot.reshape(3, 3).T + model.geom_pos[g]) * 1e3
        body = model.body(model.geom_bodyid[g]).name
        parent = "stage" if body == "stator" else f"stage/{body}"
        rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]
        out.append((f"{parent}/{model.geom(g).name}", vertices, model.mesh_face[f0:f0 + nf],
                    tuple(int(255 * c) for c in rgba[:3])))
    return out


CREASE_COS = np.cos(np.radians(30.0))  # faces meeting at more than 30 degrees keep a sharp edge


def crease_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per face corner: its position and a normal averaged (area-weighted) over the faces around that vertex
    within 30 degrees of the corner's face, so a cylinder's side shades smoothly and its rim stays sharp."""
    cross = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    unit = cross / np.maximum(np.linalg.norm(cross, axis=1, keepdims=True), 1e-300)
    corner_vertex, corner_face = faces.ravel(), np.repeat(np.arange(len(faces)), 3)
    # every (corner, face around the corner's vertex) pair: corners sorted by vertex, each paired with its group
    order = np.argsort(corner_vertex, kind="stable")
    counts = np.bincount(corner_vertex, minlength=len(vertices))
    degree = counts[corner_vertex]
    corner = np.repeat(np.arange(len(corner_vertex)), degree)
    member = np.arange(len(corner)) - np.repeat(np.cumsum(degree) - degree, degree)
    face = corner_face[order[np.repeat(np.cumsum(counts)[corner_vertex] - degree, degree) + member]]
    keep = np.einsum("ij,ij->i", unit[corner_face[corner]], unit[face]) >= CREASE_COS
    corner, face = corner[keep], face[keep]
    normals = np.column_stack([np.bincount(corner, weights=cross[face, k], minlength=len(corner_vertex))
                               for k in range(3)])  # |cross| = twice the area: the weights
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    return vertices[corner_vertex], normals


def stage_camera(meshes: list[tuple[str, np.ndarray, np.ndarray, tuple[int, int, int]]]) -> Camera:
    """The eye framed on the head's centre, far enough to see every mesh (the flexure ring included)."""
    head = np.concatenate([v for path, v, _, _ in meshes if path.startswith("stage/head/")])
    center = 0.5 * (head.min(axis=0) + head.max(axis=0))
    everything = np.concatenate([v for _, v, _, _ in meshes])
    return head_camera(center, float(np.max(np.linalg.norm(everything - center, axis=1))))


def free_loopback_port() -> int:
    """A TCP port free on 127.0.0.1 now (the OS picks it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rerun_binary() -> str:
    """The viewer/server executable shipped with rerun-sdk (the ``rerun`` script on PATH only wraps it)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec and spec.origin:
        exe = Path(spec.origin).with_name("rerun")
        if exe.is_file():
            return str(exe)
    return shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))


def start_loopback_server(port: int | None = None) -> tuple[subprocess.Popen, str]:
    """Start ``rerun --serve-grpc`` bound to 127.0.0.1; returns the process and its proxy URL."""
    exe = rerun_binary()
    port = port or free_loopback_port()
    proc = subprocess.Popen([exe, "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return proc, f"rerun+http://127.0.0.1:{port}/proxy"
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"the rerun server did not start on 127.0.0.1:{port}")


def stream_results(rec: rr.RecordingStream | None, name: str, traces: dict[str, Trace], params: TwinParams) -> None:
    """Log an experiment's finished runs, each below ``runs/<experiment>/<label>/``, to ``rec`` (None: nowhere),
    with one view comparing them.

    The runs of an experiment go through a process pool, so they are streamed when the experiment ends; a
    command that runs several experiments streams them all into its one recording (the view shows the last).
    """
    if rec is None or not traces:
        return
    exp = _entity_part(name)
    parts = {label: f"{exp}/{_entity_part(label)}" for label in traces}
    peak = max(float(np.max(np.abs(tr.reference_m))) if len(tr) else 0.0 for tr in traces.values())
    scales = view_scales(peak, params.mechanics.stiffness_N_per_m)
    ranges = merge_ranges([data_ranges(*_plot_signals(tr, len(tr), scales)) for tr in traces.values()])
    rec.send_blueprint(comparison_blueprint(list(parts.values()), scales, ranges))
    rec.log(f"experiments/{exp}", rr.TextDocument(experiment_markdown(name, list(traces), scales),
                                                  media_type=rr.MediaType.MARKDOWN), static=True)
    for i, (label, trace) in enumerate(traces.items()):
        stream = RerunStream(rec, name=f"{name}: {label}", params=params, scales=scales,
                             prefix=f"runs/{parts[label]}/", run_style=(label, RUN_COLORS[i % len(RUN_COLORS)]))
        stream.on_samples(trace, 0, len(trace), [])


def _entity_part(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]+", "_", text).strip("_")


@contextmanager
def recording(target: RerunTarget) -> Iterator[rr.RecordingStream | None]:
    """One recording for a whole command (every experiment of a reproduce in it), or None if nothing streams."""
    if not target.active:
        yield None
        return
    with _recording(target, None) as rec:
        yield rec


_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes.fromhex("000000040000000000")  # + empty SETTINGS frame


def check_viewer(url: str | None) -> None:
    """Refuse ``--connect`` (to ``url``, default ``DEFAULT_URL``) at once when no viewer answers there: Rerun
    would hold the run waiting for it (and, on a peer that accepts but never answers, forever), then lose the
    recording. A gRPC server answers HTTP/2's connection preface with its SETTINGS frame; over TLS
    (``rerun+https``, ``rerun://``) only the TCP connection is checked."""
    url = url or DEFAULT_URL
    parts = urlsplit(url)
    plain = parts.scheme == "rerun+http"
    try:
        port = parts.port  # ValueError: not a number, or beyond 65535
    except ValueError:
        port = 0
    if port == 0:
        raise ConfigError(f"--connect: {url} has no valid port; the port must be 1-65535, "
                          "e.g. rerun+http://127.0.0.1:9876/proxy")
    port = port or (80 if plain else 443)
    hint = "start one (.venv/bin/rerun), give its --url, or --save FILE.rrd and open it with 'twin view'"
    try:
        with socket.create_connection((parts.hostname or "127.0.0.1", port), timeout=2.0) as sock:
            if plain:
                sock.sendall(_H2_PREFACE)
                frame = sock.recv(9)
                if len(frame) < 9 or frame[3] != 0x4:
                    raise ConfigError(f"--connect: {url} answers, but not as a Rerun viewer (no gRPC); {hint}")
    except OSError as exc:
        why = "it does not answer" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise ConfigError(f"--connect: no Rerun viewer listens at {url} ({why}); {hint}") from None


class _StdoutCopy:
    """Copies a recording to stdout from threads; a closed pipe ends the copy (one warning), not the run.

    Rerun writes the recording as one RRD stream (one header, one footer) with a ``FileSink`` into a pipe of
    ours; one thread drains the pipe into memory (Rerun's writer never waits on stdout), another copies that to
    stdout. A ``BinaryStream`` read periodically would not do: each read is an RRD stream of its own, footer
    and all, and two of them end to end are a file Rerun refuses (``CRC check failed``, ``rerun rrd verify``:
    corrupt manifest); how many reads a run took depended on the machine's load."""

    def __init__(self) -> None:
        self._read_fd, self._write_fd = os.pipe()
        self.sink = rr.FileSink(f"/dev/fd/{self._write_fd}")
        self.closed = False
        self._done = threading.Event()  # set once Rerun wrote everything: the pipe then holds the rest
        self._chunks: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self._reader = threading.Thread(target=self._drain, name="rrd-pipe", daemon=True)
        self._writer = threading.Thread(target=self._write, name="rrd-to-stdout", daemon=True)
        self._reader.start()
        self._writer.start()

    def _drain(self) -> None:
        while True:
            done = self._done.is_set()  # read before looking at the pipe: all was written before it was set
            if select.select([self._read_fd], [], [], 0.0 if done else 0.2)[0]:
                data = os.read(self._read_fd, 1 << 20)
                if not data:
                    break  # every write end closed
                self._chunks.put(data)
            elif done:
                break
        self._chunks.put(None)

    def _write(self) -> None:
        while (data := self._chunks.get()) is not None:
            self._copy(data)

    def _copy(self, data: bytes) -> None:
        if self.closed:
            return  # after the pipe closed the data is read and dropped, so that it does not pile up
        try:
            sys.stdout.buffer.write(data)
            sys.stdout.buffer.flush()
        except (BrokenPipeError, ValueError):
            self.closed = True
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # the interpreter's own flush at exit must not fail either
            os.close(devnull)
            print("twin: warning: stdout closed; the recording stops there, the run goes on", file=sys.stderr)

    def close(self) -> None:
        """Copy the rest and stop the threads; called once the recording's sinks are closed (its footer written)."""
        os.close(self._write_fd)
        self._done.set()
        self._reader.join()
        self._writer.join()
        os.close(self._read_fd)


def _sinks(target: RerunTarget, rec: rr.RecordingStream) -> tuple[list, _StdoutCopy | None]:
    """The sinks of every flag given, and the stdout copier of ``--stdout``."""
    sinks: list = []
    if target.serve:
        proc, url = start_loopback_server()
        print(f"rerun server on {url} (pid {proc.pid}); open it with `rerun {url}`, stop it with "
              f"`kill {proc.pid}`", file=sys.stderr)
        sinks.append(rr.GrpcSink(url))
    if target.connect or target.url:
        sinks.append(rr.GrpcSink(target.url or DEFAULT_URL))
    if target.save:
        sinks.append(rr.FileSink(target.save))
    copier = None
    if target.stdout:
        copier = _StdoutCopy()
        sinks.append(copier.sink)
    return sinks, copier


@contextmanager
def _recording(target: RerunTarget, bp: rrb.Blueprint | None) -> Iterator[rr.RecordingStream]:
    """A recording sent to every sink ``target`` names; flushed (at most ``FLUSH_TIMEOUT_S``) and closed at the end."""
    rec = rr.RecordingStream("lorentz_stage_twin", recording_id=None)
    sinks, copier = _sinks(target, rec)
    if sinks:
        rec.set_sinks(*sinks, default_blueprint=bp)
    else:  # --headless alone: record in memory only (nothing leaves the process)
        rec.memory_recording()
    try:
        yield rec
    finally:
        try:
            rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
            flushed = True
        except RuntimeError as exc:  # a viewer gone or mute: the run's result matters more than its recording
            print(f"twin: warning: the recording did not reach every sink: {exc}", file=sys.stderr)
            flushed = False
        _disconnect(rec, wait_s=None if flushed else 1.0)  # closes the sinks: the file's and stdout's footers
        if copier is not None:
            copier.close()


def _disconnect(rec: rr.RecordingStream, *, wait_s: float | None) -> None:
    """Close the recording's sinks, waiting at most ``wait_s`` (None: as long as it takes). A gRPC sink whose
    peer accepts but never answers blocks its close for good; then Rerun's own exit handler, which would wait
    on it again, is dropped and the process ends without it."""
    closer = threading.Thread(target=rec.disconnect, name="rerun-disconnect", daemon=True)
    closer.start()
    closer.join(wait_s)
    if closer.is_alive():
        rr.unregister_shutdown()


@contextmanager
def run_stream(target: RerunTarget, name: str, params: TwinParams, model: mujoco.MjModel, *,
               peak_m: float = 5e-3, settings: dict | None = None) -> Iterator[tuple[RerunStream, ...]]:
    """The observers a run is given: one ``RerunStream`` to ``target`` if it is active, else none.

    The view opens with automatic y ranges (the run is live; position: the reference's peak); when the run
    ends, the same view is sent again with y ranges fitted to the run (``blueprint.readable_range`` of
    ``blueprint.data_ranges``).
    """
    if not target.active:
        yield ()
        return
    scales = view_scales(peak_m, params.mechanics.stiffness_N_per_m, magnify=target.magnify)
    camera = stage_camera(stage_meshes(model))
    with _recording(target, run_blueprint(scales, camera)) as rec:
        stream = RerunStream(rec, name=name, model=model, params=params, scales=scales, settings=settings)
        try:
            yield (stream,)
        finally:  # a run cut short (an exception, Ctrl-C) keeps what the stream held back; a finished one sent it
            stream.finish()
        rec.send_blueprint(run_blueprint(scales, camera, stream.data_ranges()))
