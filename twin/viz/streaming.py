"""Live visualization in the Rerun viewer: the 3D stage and every signal of the chain, streamed as it runs.

The only module that imports rerun. ``RerunStream`` is a loop observer: every 1000 samples (one simulated
second) it sends the new samples with ``rr.send_columns`` (one call per entity, not one ``rr.log`` per sample),
on the ``sim_time`` (duration, s) and ``tick`` (sequence) timelines:

- ``signals/position`` [reference, measured, true] (mm), ``signals/error_nm`` (nm),
  ``signals/force`` [command, lorentz, ecoil] (N), ``signals/current`` [command, actual] (A),
  ``signals/dac`` [dac1, dac2] (codes), ``signals/drive_voltage`` (V), ``events`` (text log);
  an entity with several series carries one scalar per series in each row;
- ``stage/**``: the model's meshes (``assets/meshes``, as MuJoCo compiled them) logged once as static,
  under their body; ``stage/head`` and
  ``stage/flexure_stage`` follow the simulated position, magnified by ``magnification`` (stated in the
  view's name and in ``run/description``); ``stage/head/force`` is the Lorentz force as an arrow.

``RerunTarget`` says where a recording goes (the CLI builds it from Rerun's standard flags
``--headless --connect --serve --url --save --stdout``); ``run_stream`` and ``stream_results`` open it.
With no target nothing is streamed and nothing costs. ``--serve`` starts the
``rerun`` binary as a gRPC server bound to 127.0.0.1 (loopback) and leaves it running for viewers.
"""
from __future__ import annotations

import argparse
import importlib.util
import re
import shutil
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from controllers.errors import ConfigError
from twin.hardware.stage_hardware import Event
from twin.sim.loop import Trace
from twin.params import TwinParams

TIMELINE = "sim_time"
TRANSFORM_EVERY = 10  # samples per 3D pose: 100 Hz is smooth to the eye and 10x cheaper


def add_rerun_args(parser: argparse.ArgumentParser) -> None:
    """Rerun's standard flags on a sub-command (``rr.script_add_args``) plus the displacement magnification."""
    rr.script_add_args(parser)
    parser.add_argument("--magnify", type=float, default=None,
                        help="3D displacement magnification (default: the run's peak reference shown as 5 mm)")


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


def blueprint(magnification: float) -> rrb.Blueprint:
    """3D stage left; position, error, currents and DAC codes stacked on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(origin="stage", name=f"stage (displacement x{magnification:g})"),
                         rrb.TextDocumentView(origin="run/description", name="run"), row_shares=[3, 1]),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="signals/position", name="position (mm)"),
                rrb.TimeSeriesView(origin="signals/error_nm", name="tracking error e = y - r (nm)"),
                rrb.TimeSeriesView(origin="signals/current", name="coil current (A)"),
                rrb.TimeSeriesView(origin="signals/dac", name="DAC codes"),
                rrb.TextLogView(origin="events", name="events"),
            ),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )


class RerunStream:
    """Streams a run to a ``rr.RecordingStream`` in batches (an ``Observer`` of ``run_closed_loop``)."""

    def __init__(self, recording: rr.RecordingStream, *, name: str, model: mujoco.MjModel | None = None,
                 params: TwinParams | None = None, magnification: float = 1.0, description: str = "",
                 prefix: str = "") -> None:
        """``model=None`` streams the signals only (no 3D stage); ``prefix`` puts every entity below a path."""
        if not magnification > 0:
            raise ConfigError(f"magnification must be positive, got {magnification:g}")
        self.rec = recording
        self.magnification = magnification
        self.prefix = prefix
        self.stage = model is not None
        self._events_sent = 0
        self._log_static(name, params, description, model)

    def _log_static(self, name: str, params: TwinParams | None, description: str, model: mujoco.MjModel | None) -> None:
        rec, pre = self.rec, self.prefix
        if not pre:
            rec.send_property("run", rr.AnyValues(experiment=name, magnification=self.magnification))
        lines = [f"# {name}", "", f"3D displacement magnified x{self.magnification:g}." if self.stage else "",
                 "", description, ""]
        if params is not None:
            lines += ["| parameter | value | source |", "| --- | --- | --- |"]
            lines += [f"| {k} | {v} | {s} |" for k, v, s in params.describe()]
        rec.log(f"{pre}run/description", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN),
                static=True)
        if model is not None:
            rec.log("stage", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
            for path, vertices, faces, color in stage_meshes(model):
                rec.log(path, rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces, albedo_factor=color),
                        static=True)
        series = {"signals/position": ["reference", "measured", "true"], "signals/force": ["command", "lorentz", "ecoil"],
                  "signals/current": ["command", "actual"], "signals/dac": ["dac1", "dac2"]}
        for path, names in series.items():
            rec.log(pre + path, rr.SeriesLines(names=names), static=True)

    def on_samples(self, trace: Trace, start: int, stop: int, events: list[Event]) -> None:
        if stop <= start:
            return
        rec = self.rec
        sl = slice(start, stop)
        idx = [rr.TimeColumn(TIMELINE, duration=trace.t_s[sl]),
               rr.TimeColumn("tick", sequence=np.arange(start, stop))]
        columns = {
            "signals/position": [trace.reference_m[sl] * 1e3, trace.measured_m[sl] * 1e3, trace.true_position_m[sl] * 1e3],
            "signals/error_nm": [trace.error_m[sl] * 1e9],
            "signals/force": [trace.force_command_N[sl], trace.lorentz_force_N[sl], trace.force_ecoil_N[sl]],
            "signals/current": [trace.current_command_A[sl], trace.current_A[sl]],
            "signals/dac": [trace.dac1_code[sl], trace.dac2_code[sl]],
            "signals/drive_voltage": [trace.drive_voltage_V[sl]],
        }
        for path, values in columns.items():  # one row per sample, one scalar per series of the entity
            rec.send_columns(self.prefix + path, indexes=idx, columns=rr.Scalars.columns(
                scalars=np.column_stack(values).astype(float)).partition([len(values)] * (stop - start)))
        pose = np.arange(start + (-start) % TRANSFORM_EVERY, stop, TRANSFORM_EVERY)
        if self.stage and pose.size:
            x = trace.true_position_m[pose] * 1e3 * self.magnification
            xi = trace.intermediate_position_m[pose] * 1e3 * self.magnification
            pidx = [rr.TimeColumn(TIMELINE, duration=trace.t_s[pose]), rr.TimeColumn("tick", sequence=pose)]
            zeros = np.zeros_like(x)
            rec.send_columns("stage/head", indexes=pidx,
                             columns=rr.Transform3D.columns(translation=np.column_stack([x, zeros, zeros])))
            rec.send_columns("stage/flexure_stage", indexes=pidx,
                             columns=rr.Transform3D.columns(translation=np.column_stack([xi, zeros, zeros])))
            force = trace.lorentz_force_N[pose] * 10.0  # 10 mm of arrow per newton
            rec.send_columns("stage/head/force", indexes=pidx, columns=rr.Arrows3D.columns(
                vectors=np.column_stack([force, zeros, zeros]), origins=np.tile([8.0, 0.0, 0.0], (pose.size, 1))))
        for ev in events[self._events_sent:]:
            rec.set_time(TIMELINE, duration=ev.start_s)
            detail = f": {ev.detail}" if ev.detail else ""  # faults (fault_<kind>) and a safety trip come this way too
            rec.log(f"{self.prefix}events", rr.TextLog(f"{ev.kind} at {ev.start_s:.3f} s{detail}",
                                                       level=rr.TextLogLevel.WARN))
        self._events_sent = len(events)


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


def _free_loopback_port() -> int:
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
    port = port or _free_loopback_port()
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


def peak_magnification(peak_m: float) -> float:
    """Magnification that shows ``peak_m`` of motion as 5 mm (at least 1)."""
    return max(1.0, 5e-3 / peak_m) if peak_m > 0 else 1.0


def stream_results(rec: rr.RecordingStream | None, name: str, traces: dict[str, Trace], params: TwinParams) -> None:
    """Log an experiment's finished runs, each below ``runs/<experiment>/<label>/``, to ``rec`` (None: nowhere).

    The runs of an experiment go through a process pool, so they are streamed when the experiment ends; a
    command that runs several experiments streams them all into its one recording.
    """
    if rec is None or not traces:
        return
    exp = _entity_part(name)
    rec.log(f"experiments/{exp}", rr.TextDocument(f"# {name}\n\n" + "\n".join(f"- {label}" for label in traces)),
            static=True)
    for label, trace in traces.items():
        stream = RerunStream(rec, name=f"{name}: {label}", params=params, prefix=f"runs/{exp}/{_entity_part(label)}/")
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


@contextmanager
def _recording(target: RerunTarget, bp: rrb.Blueprint | None) -> Iterator[rr.RecordingStream]:
    """A recording sent where ``target`` says; flushed and closed at the end."""
    rec = rr.RecordingStream("lorentz_stage_twin", recording_id=None)
    if target.stdout:
        rec.stdout(default_blueprint=bp)
    elif target.serve:
        proc, url = start_loopback_server()
        print(f"rerun server on {url} (pid {proc.pid}); open it with `rerun {url}`, stop it with "
              f"`kill {proc.pid}`", file=sys.stderr)
        rec.connect_grpc(url, default_blueprint=bp)
    elif target.connect or target.url:
        rec.connect_grpc(target.url, default_blueprint=bp)
    elif target.save:
        rec.save(target.save, default_blueprint=bp)
    else:  # --headless alone: record in memory only (nothing leaves the process)
        rec.memory_recording()
    try:
        yield rec
    finally:
        rec.flush()
        rec.disconnect()


@contextmanager
def run_stream(target: RerunTarget, name: str, params: TwinParams, model: mujoco.MjModel, *,
               peak_m: float = 5e-3, description: str = "") -> Iterator[tuple[RerunStream, ...]]:
    """The observers a run is given: one ``RerunStream`` to ``target`` if it is active, else none."""
    if not target.active:
        yield ()
        return
    magnification = target.magnify if target.magnify else peak_magnification(peak_m)
    with _recording(target, blueprint(magnification)) as rec:
        yield (RerunStream(rec, name=name, model=model, params=params, magnification=magnification,
                           description=description),)
