"""Command-line interface: ``twin`` (also ``python -m twin``). Run ``twin --help`` for the commands.

Results go to stdout (``--json``: one JSON object), or to stderr when ``--stdout`` sends a recording there;
progress and logs go to stderr. A user mistake (bad value, missing file, unwritable output, unstable gains)
prints one line ``twin: error: ...`` and exits with status 2, without a traceback, before the run wherever it
can be known then.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controllers.errors import ConfigError
from twin.units import parse_quantity


def _checked(check, type_name: str):
    """An argparse type from a parser that raises ConfigError: argparse then names the option and exits 2."""
    def parse(text: str):
        try:
            return check(text)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = type_name
    return parse


def _q(dimension: str, name: str):
    return _checked(lambda text: parse_quantity(text, dimension, name=name), dimension)


def _gain(name: str):
    from controllers.pid import check_gain
    return _checked(lambda text: check_gain(name, text), "gain")


def _whole(name: str, low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{name} must be >= {low}, got {value}")
        return value
    parse.__name__ = "integer"
    return parse


def _parse_fault(text: str):
    from twin.hardware.faults import parse_fault
    return parse_fault(text)


_fault = _checked(_parse_fault, "fault")


def _fault_kinds() -> list[str]:
    from twin.hardware.faults import FAULT_KINDS
    return list(FAULT_KINDS)


def parse_set(items: list[str] | None) -> dict[str, Any]:
    """``--set KEY=VALUE`` options as parameter overrides; a relative file path is from the current folder."""
    from twin.params import anchor_paths
    overrides: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--set expects KEY=VALUE (e.g. control.kd=0.5), got {item!r}")
        overrides[key.strip()] = _literal(value.strip())
    return anchor_paths(overrides, Path.cwd())


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """Parameter overrides of each ``--params FILE.toml`` in order, then ``--set KEY=VALUE`` (later wins), as
    dotted keys."""
    from twin.params import toml_overrides
    overrides: dict[str, Any] = {}
    for path in getattr(args, "params", None) or []:
        overrides.update(toml_overrides(path))
    overrides.update(parse_set(getattr(args, "set", None)))
    return overrides


def _twin(args: argparse.Namespace):
    from twin.sim.api import Twin
    return Twin(**overrides_from_args(args))


def _literal(text: str) -> Any:
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    try:
        return float(text)
    except ValueError:
        return text


def _results_out(args: argparse.Namespace):
    """Where a command's result goes: stdout, or stderr when stdout carries the recording (``--stdout``)."""
    return sys.stderr if getattr(args, "stdout", False) else sys.stdout


def _emit(args: argparse.Namespace, payload: dict, text: str) -> None:
    print(json.dumps(payload, default=_json_default) if getattr(args, "json", False) else text,
          file=_results_out(args))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    import dataclasses
    if dataclasses.is_dataclass(o):  # a parameter group's value, e.g. a Disturbance
        return dataclasses.asdict(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _cmd_model(args: argparse.Namespace) -> None:
    from twin.plant.geometry import mover_mass
    from twin.plant.model import low_frequency_plant, modal_frequencies_hz
    tw = _twin(args)
    if args.what == "modes":
        f = [float(v) for v in modal_frequencies_hz(tw.model)]
        _emit(args, {"frequencies_hz": f}, "modal frequencies (Hz): " + ", ".join(f"{v:.2f}" for v in f))
        return
    lf = low_frequency_plant(tw.model)
    mass = mover_mass()
    rows = [(k, v, s) for k, v, s in tw.describe()]
    payload = {"parameters": [{"key": k, "value": v, "source": s} for k, v, s in rows],
               "low_frequency": {"m_kg": lf.mass_kg, "c_N_s_per_m": lf.damping_N_s_per_m, "k_N_per_m": lf.stiffness_N_per_m},
               "mover_mass_from_meshes_kg": mass["total"], "mover_mass_paper_kg": 0.089}
    lines = [f"{k:42s} {v!s:>22s}  {s}" for k, v, s in rows]
    lines += ["", f"compiled model at low frequency: m = {lf.mass_kg:.5g} kg, c = {lf.damping_N_s_per_m:.5g} N s/m, "
                  f"k = {lf.stiffness_N_per_m:.5g} N/m",
              f"mover mass from meshes x densities: {mass['total'] * 1e3:.1f} g (paper: 89 g actual, 85 g identified); "
              + ", ".join(f"{k} {v * 1e3:.1f} g" for k, v in mass.items() if k != "total")]
    _emit(args, payload, "\n".join(lines))


def _cmd_assets(args: argparse.Namespace) -> None:
    from twin.plant.geometry import build_assets, mover_mass
    paths = build_assets()
    print(f"wrote {len(paths)} meshes to {paths[0].parent}; mover mass {mover_mass()['total'] * 1e3:.1f} g",
          file=sys.stderr)


def _trajectory(args: argparse.Namespace):
    from twin.sim.trajectories import FileReference, RandomPath, Sine, Staircase, Step
    kind = args.trajectory
    if kind == "sine":
        traj = Sine(amplitude=args.amplitude, frequency=args.frequency, offset=args.offset)
    elif kind == "step":
        traj = Step(height=args.height, speed=args.speed, start=args.start)
    elif kind == "staircase":
        traj = Staircase(step_height=args.step_height, dwell=args.dwell, steps=args.steps)
    elif kind == "random":
        traj = RandomPath(amplitude=args.amplitude, bandwidth=args.bandwidth, seed=args.path_seed)
    else:
        traj = FileReference(args.path)
    return traj.with_ramp_in(args.ramp_in)


def _scenario(args: argparse.Namespace):
    """The run the options describe, as the one ``Scenario`` object."""
    from twin.sim.scenario import Scenario
    if args.trajectory == "scenario":
        return Scenario.from_toml(args.path)
    from twin.sim.api import controller_choice
    controller = controller_choice(args.controller, preview=args.preview, learning_gain=args.learning_gain,
                                   q_cutoff_hz=args.q_cutoff)
    return Scenario(_trajectory(args), args.duration, ecoil=args.ecoil, seed=args.seed, kp=args.kp, ki=args.ki,
                    kd=args.kd, gain_A=args.gain_a, force_to_current=False if args.no_force_to_current else None,
                    transient_s=args.transient, controller=controller, iterations=args.iterations,
                    faults=tuple(args.fault or ()), safety=args.safety)


def _cmd_run(args: argparse.Namespace) -> None:
    from twin.progress import Progress
    from twin.viz.streaming import run_stream
    from twin.sim.loop import check_trace_path
    from twin.sim.scenario import check_duration
    if args.save_trace:
        check_trace_path(args.save_trace)  # before the run, not after it
        _check_writable(args.save_trace, "--save-trace")
    tw = _twin(args)
    target = _rerun_target(args)
    progress = Progress(f"run {args.trajectory}", enabled=not args.quiet)
    if args.trajectory == "open-loop":
        expected = tw.static_position_m(args.current)
        settings = {"current": args.current, "duration": args.duration, "seed": args.seed}
        with run_stream(target, "run open-loop", tw.params, tw.model, peak_m=abs(expected),
                        settings=settings) as observers:
            trace, events = tw.run_open_loop(args.current, duration=args.duration, seed=args.seed,
                                             progress=progress, observers=observers + _pace(args))
        payload = {"current_A": args.current, "duration_s": args.duration,
                   "final_position_m": float(trace.true_position_m[-1]),
                   "final_measured_m": float(trace.measured_m[-1]),
                   "static_position_expected_m": expected,
                   "events": [e.to_json() for e in events]}
        text = (f"open loop {args.current:g} A for {args.duration:g} s: final position "
                f"{payload['final_position_m'] * 1e3:.6f} mm (static Kf(x) I / k = {expected * 1e3:.6f} mm); "
                f"{len(events)} events")
    else:
        scenario = _scenario(args)
        traj, params = scenario.trajectory, tw.variant(scenario.overrides).params
        check_duration(scenario.duration, params.control.sample_time_s)
        traj.validate(scenario.duration, stroke_m=params.mechanics.stroke_m,  # before a viewer opens
                      max_speed_m_per_s=params.encoder.max_speed_m_per_s, sample_time_s=params.control.sample_time_s)
        peak = float(np.max(np.abs(traj.position(np.arange(0.0, scenario.duration, 1e-3)))))
        settings = {**traj.describe(), "duration": scenario.duration, "electronic coil": scenario.ecoil,
                    "seed": scenario.seed, "Kp": scenario.kp, "Ki": scenario.ki, "Kd": scenario.kd, "A": scenario.gain_A}
        with run_stream(target, f"run {traj.name}", params, tw.model, peak_m=peak, settings=settings) as observers:
            result = tw.run(scenario, progress=progress, observers=observers + _pace(args))
        trace = result.trace
        payload = result.to_json()
        text = (f"{traj.name}: RMSE {result.rmse * 1e6:.4f} um, MAXE {result.maxe * 1e6:.4f} um over "
                f"[{result.metrics.window_start_s:g}, {result.metrics.window_end_s:g}] s, e-coil "
                f"{'on' if scenario.ecoil else 'off'}, Kp {result.controller.pid.kp:g}, controller "
                f"{result.controller_name}; {len(result.events)} events")
        if result.iterations:
            text += "\ntrials RMSE (um): " + ", ".join(f"{i['rmse_m'] * 1e6:.4f}" for i in result.iterations)
        if result.safety_trip is not None:
            text += f"\nsafety trip at {result.safety_trip.t_s:.3f} s: {result.safety_trip.reason}"
        if result.learning_note and "diverged" in result.learning_note:
            print(f"twin: warning: {result.learning_note}", file=sys.stderr)
    if args.save_trace:
        trace.save(args.save_trace, {k: v for k, v in payload.items() if k != "trace_file"})
        payload["trace_file"] = args.save_trace
    _emit(args, payload, text)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", action="append", metavar="TOML",
                   help="parameter file overriding the defaults (repeatable: applied in order, a later file's "
                        "value wins; --set comes last)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one parameter, e.g. --set control.kd=0.5 (repeatable; see 'twin model info')")
    _add_output(p)


def _add_output(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _add_seed(p: argparse.ArgumentParser, what: str, more: str = "",
              example: str = "--set disturbances.d5.level=1e-4") -> None:
    p.add_argument("--seed", type=_whole("--seed", 0), default=0,
                   help=SEED_HELP.format(what=what, example=example) + more)


def _add_workers(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=_whole("--workers", 1), default=None, help="parallel processes (default: one per core)")


def _add_scheduler(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="send the runs to a running Dask scheduler, e.g. tcp://HOST:8786 (pip install "
                        "'stage-twin[cluster]'; workers need the package too)")


def _add_rerun(p: argparse.ArgumentParser) -> None:
    from twin.viz.streaming import add_rerun_args
    add_rerun_args(p)


def _check_writable(path: str, option: str) -> None:
    """A file ``option`` will write: refused before the run if it is a folder or its folder does not exist."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{option} {path} is a folder; give a file name")
    if not p.parent.is_dir():
        raise ConfigError(f"{option} {path}: the folder {p.parent} does not exist")
    if not os.access(p.parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {path}: the folder {p.parent} is not writable")


def _out_folder(path: str, option: str = "--out") -> Path:
    """The folder ``option`` will write into (created by the writer): refused before the run if it is a file, is not
    writable or cannot be made. A missing folder is made and removed again, so that a run refused later leaves
    nothing behind."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{option} {path} is a file; give a folder (it is created if missing)")
    missing = [q for q in (p, *p.parents) if not q.exists()]
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot create the folder ({exc.strerror})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {path}: the folder is not writable")
    for q in missing:  # deepest first
        q.rmdir()
    return p


def _pace(args: argparse.Namespace) -> tuple:
    """The wall-clock pacer ``--realtime`` asks for, after the stream so that each batch is sent before the wait."""
    from twin.sim.pacing import WallClockPace
    return (WallClockPace(),) if args.realtime else ()


def _rerun_target(args: argparse.Namespace):
    """Rerun's standard flags as a plain ``RerunTarget``."""
    from twin.viz.streaming import RerunTarget, check_viewer
    if args.magnify is not None and not (args.magnify > 0 and np.isfinite(args.magnify)):
        raise ConfigError(f"--magnify must be a positive finite factor, got {args.magnify:g}")
    if args.url and not args.url.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        raise ConfigError(f"--url {args.url!r} is not a Rerun URL; give e.g. rerun+http://127.0.0.1:9876/proxy")
    if args.save:
        _check_writable(args.save, "--save")
    if args.connect or args.url:
        check_viewer(args.url)
    return RerunTarget(connect=bool(args.connect), url=args.url, serve=bool(args.serve), save=args.save,
                       stdout=bool(args.stdout), headless=bool(args.headless), magnify=args.magnify)


_MC, _SENSITIVITY = ("monte-carlo",), ("sensitivity",)
STUDY_OPTIONS = {"runs": _MC, "samples": _SENSITIVITY, "tolerances": _MC + _SENSITIVITY, "sampler": _MC,
                 "spec_rmse": _MC, "spec_maxe": _MC, "keep_traces": _MC, "method": _SENSITIVITY,
                 "metric": _SENSITIVITY, "study_trajectory": _MC + _SENSITIVITY}  # option: the studies taking it


def _executor(args: argparse.Namespace):
    """A context giving the executor of ``--scheduler`` (a Dask cluster), or None (the local pool)."""
    import contextlib
    if not getattr(args, "scheduler", None):
        return contextlib.nullcontext(None)
    from twin.sim.cluster import dask_executor
    return dask_executor(args.scheduler)


def _study_options(args: argparse.Namespace) -> dict[str, Any]:
    """The options of monte-carlo and sensitivity that were given; an experiment an option does not apply to
    refuses it."""
    given = {k: getattr(args, k) for k in STUDY_OPTIONS if getattr(args, k) is not None and getattr(args, k) is not False}
    for key in given:
        if args.name not in STUDY_OPTIONS[key]:
            raise ConfigError(f"--{key.replace('study_', '').replace('_', '-')} applies to "
                              f"{' and '.join(STUDY_OPTIONS[key])} only, not {args.name}")
    if args.keep_traces and not args.out:
        raise ConfigError("--keep-traces writes every run's trace to the --out folder; give --out DIR")
    names = {"spec_rmse": "spec_rmse_m", "spec_maxe": "spec_maxe_m", "study_trajectory": "trajectories"}
    return {names.get(k, k): v for k, v in given.items()}


def _cmd_experiment(args: argparse.Namespace) -> None:
    from twin.params import TwinParams
    from twin.progress import Progress
    from twin.studies.experiments import EXPERIMENTS, STUDIES, SWEEPING, experiment_list, fixed_overrides, why_fixed
    from twin.viz.streaming import recording, stream_results
    if args.list:
        lines = experiment_list()
        _emit(args, {"experiments": dict(line.split(None, 1) for line in lines)}, "\n".join(lines))
        return
    if args.name is None:
        raise ConfigError("give an experiment NAME (one of " + ", ".join(sorted(EXPERIMENTS)) + ") or --list")
    if args.seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {args.seed}")
    if args.svg and not args.out:
        raise ConfigError("--svg writes figures to the --out folder; give --out DIR")
    if args.scheduler and args.name not in SWEEPING:
        raise ConfigError(f"--scheduler sends the runs of a sweep to a cluster; {args.name} runs in this process "
                          f"(use it with {', '.join(SWEEPING)})")
    study = _study_options(args)
    overrides = overrides_from_args(args)
    params = TwinParams.default().with_overrides(overrides)  # a bad override fails here, before any run
    fixed = fixed_overrides(args.name, overrides)
    if fixed:
        raise ConfigError(f"{', '.join(fixed)} would change nothing in {args.name}: "
                          + why_fixed(fixed)
                          + f"; drop {'them' if len(fixed) > 1 else 'it'} from --set/--params")
    out = _out_folder(args.out) if args.out else None
    target = _rerun_target(args)
    progress = Progress(f"experiment {args.name}", enabled=not args.quiet)
    with _executor(args) as executor:
        result = EXPERIMENTS[args.name](quick=args.quick, overrides=overrides, seed=args.seed, kp=args.kp,
                                        workers=args.workers, executor=executor, progress=progress, **study)
    _print_result(args, result)
    if out is not None:
        if args.name in STUDIES:
            from twin.studies.monte_carlo import write_study as write
        else:
            from twin.studies.report import write_experiment as write
        paths = write(result, out, svg=args.svg)
        shown = [str(p) for p in paths if p.parent == out]
        print("wrote " + ", ".join(shown) + (f" and {len(paths) - len(shown)} traces" if len(shown) < len(paths)
                                             else ""), file=sys.stderr)
    with recording(target) as rec:
        stream_results(rec, args.name, result.traces, params)


def _cmd_analyze(args: argparse.Namespace) -> None:
    from twin.studies.loop_analysis import analyze_loop, write_loop_figure
    out = _out_folder(args.out) if args.out else None
    data = analyze_loop(_twin(args), kp=args.kp, ecoil=args.ecoil, quick=args.quick)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "loop.json").write_text(json.dumps(data))
        write_loop_figure(data, out / "loop.png")
    fmt = lambda v, f: "-" if v is None else format(v, f)  # noqa: E731
    a = data["analytic"]
    text = (f"Kp {data['kp']:g}, e-coil {'on' if data['ecoil'] else 'off'}: phase margin "
            f"{fmt(data['phase_margin_deg'], '.1f')} deg, gain margin {fmt(data['gain_margin_db'], '.1f')} dB, "
            f"peak |S| {data['sensitivity_peak']:.2f}, bandwidth {fmt(data['bandwidth_hz'], '.0f')} Hz (model: "
            f"{fmt(a['phase_margin_deg'], '.1f')} deg, {fmt(a['gain_margin_db'], '.1f')} dB, {a['sensitivity_peak']:.2f}, "
            f"{fmt(a['bandwidth_hz'], '.0f')} Hz); twin vs model below 100 Hz within "
            f"{data['below_100hz_max_deviation_db']:.2f} dB / {data['below_100hz_max_deviation_deg']:.1f} deg")
    _emit(args, data, text)


def _cmd_design(args: argparse.Namespace) -> None:
    from twin.studies.experiments import design
    _print_result(args, design())


def _print_result(args: argparse.Namespace, result) -> None:
    from twin.studies.experiments import summary_lines
    print(json.dumps(result.data if result.name != "design" else result.data["values"]) if args.json
          else "\n".join(summary_lines(result)), file=_results_out(args))


def _interrupted_reproduce(out: Path, finished: list[str]) -> str:
    """What an interrupted reproduce left, from the disk: the staging folder is gone once the report swapped in."""
    from twin.studies.report import staging_folder
    staging = staging_folder(out.resolve())
    if not staging.is_dir():
        return f"the report was complete: {out} holds it" if finished else "no experiment finished"
    kept = f"{len(finished)} finished experiment(s) kept in {staging}" if finished else "no experiment finished"
    return f"{kept}; {out} keeps its previous report, if it had one"


def _cmd_reproduce(args: argparse.Namespace) -> None:
    from twin.params import TwinParams
    from twin.studies.experiments import fixed_overrides, why_fixed
    from twin.studies.report import ORDER, check_report_folder, reproduce
    from twin.viz.streaming import recording, stream_results
    out = Path(args.out or ("out/quick" if args.quick else "out/full"))
    overrides = overrides_from_args(args)
    params = TwinParams.default().with_overrides(overrides)  # also checks the overrides before any run
    check_report_folder(out)
    target = _rerun_target(args)
    for name in ORDER:
        if fixed := fixed_overrides(name, overrides):
            print(f"twin: warning: {', '.join(fixed)} not applied in {name}: {why_fixed(fixed)}", file=sys.stderr)
    finished: list[str] = []

    def on_result(result) -> None:
        finished.append(result.name)
        stream_results(rec, result.name, result.traces, params)

    try:
        with _executor(args) as executor, recording(target) as rec:  # one recording for every experiment
            reproduce(out, quick=args.quick, workers=args.workers, executor=executor, progress_enabled=not args.quiet,
                      overrides=overrides, seed=args.seed, svg=args.svg, on_result=on_result)
    except KeyboardInterrupt:
        raise KeyboardInterrupt(_interrupted_reproduce(out, finished)) from None
    print(f"wrote {out / 'report.md'}, {out / 'results.json'} and figures", file=sys.stderr)
    if args.json:
        print(json.dumps({"report": str(out / "report.md"), "results": str(out / "results.json")}),
              file=_results_out(args))


def _cmd_plot(args: argparse.Namespace) -> None:
    from twin.sim.loop import Trace
    from twin.viz.plots import check_figure_path, plot_run, save_figure
    out = None if args.show and not args.out else check_figure_path(args.out or Path(args.trace).with_suffix(".png"))
    if out is not None:
        _check_writable(str(out), "--out")
    if args.show:
        _check_display()
    trace, settings = Trace.load(args.trace)
    fig = plot_run(trace, settings, on_screen=args.show)
    if out is not None:
        save_figure(fig, out)
        print(f"wrote {out}", file=sys.stderr)
        if args.json:
            print(json.dumps({"figure": str(out)}))
    if args.show:
        import matplotlib.pyplot as plt
        plt.show()


def _check_display() -> None:
    """Refuse ``--show`` where matplotlib has no screen to draw on (no display: its backend is a file writer)."""
    import matplotlib.pyplot as plt
    canvas = plt.figure().canvas
    plt.close(canvas.figure)
    if canvas.required_interactive_framework is None:
        raise ConfigError(f"--show needs a display, but matplotlib draws with the non-interactive "
                          f"{plt.get_backend()} backend (no display?); drop --show to write the figure to a file "
                          "(--out FIG), or set MPLBACKEND to a GUI backend")


def _cmd_compare(args: argparse.Namespace) -> None:
    from twin.params import TwinParams, toml_overrides
    from twin.progress import Progress
    from twin.studies.compare import compare, write_comparison
    sets = {}
    for source in (args.a, args.b):
        name = source if source == "default" else Path(source).stem
        if name in sets:
            name = source
        sets[name] = {} if source == "default" else toml_overrides(source)
        TwinParams.default().with_overrides(sets[name])  # a bad file fails here, before any run
    if len(sets) != 2:
        raise ConfigError(f"compare needs two different parameter sets, got {args.a} twice")
    out = _out_folder(args.out)
    result = compare(sets, args.trajectory or ["sine", "staircase"], duration_s=args.duration, seed=args.seed,
                     kp=args.kp, workers=args.workers, progress=Progress("compare", enabled=not args.quiet))
    paths = write_comparison(result, out, svg=args.svg)
    print("wrote " + ", ".join(str(p) for p in paths), file=sys.stderr)
    _emit(args, result.to_json(), "\n".join(result.table()))


def _cmd_view(args: argparse.Namespace) -> None:
    from twin.viz.viewer import view
    view(args.file, web=args.web, grpc_port=args.grpc_port, web_port=args.web_port)


def _cmd_calibrate(args: argparse.Namespace) -> None:
    from twin.studies.calibration import calibrate
    calibrate(_out_folder(args.out) if args.out else None, log=lambda msg: print(msg, file=sys.stderr, flush=True))


class _Parser(argparse.ArgumentParser):
    """argparse with the twin's one-line errors (``twin: error: ...``, exit 2) instead of a usage block."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.set_defaults(_parser=self)  # the innermost (sub)command's parser wins: it names its own --help

    def parse_args(self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None):
        parsed, extra = self.parse_known_args(args, namespace)
        if extra:
            parsed._parser.error(f"unrecognized arguments: {' '.join(extra)}")
        return parsed

    def error(self, message: str):
        where = self.prog.removeprefix("twin").strip()
        self.exit(2, f"twin: error: {where + ': ' if where else ''}{message} (see {self.prog} --help)\n")


SEED_HELP = ("seed of {what} (default 0); it matters only once something is random: every noise level "
             "(disturbances.d1-d7.level), dac.dnl_lsb and summing.resistor_tolerance are 0 by default, so set one, "
             "e.g. {example}")
_NEGATIVE = re.compile(r"^-(\d|\.\d)")


def _join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--offset -4.9mm`` as ``--offset=-4.9mm``: argparse takes '-4.9mm' for an option (only bare numbers
    like '-4.9' pass), so a negative quantity with a unit is bound to the option before it."""
    out: list[str] = []
    for token in argv:
        if out and _NEGATIVE.match(token) and out[-1].startswith("--") and "=" not in out[-1]:
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def build_parser() -> argparse.ArgumentParser:
    from twin.version import __version__
    parser = _Parser(prog="twin", description="Digital twin of a Lorentz-force nanopositioning "
                                     "stage with an electronic coil (MuJoCo physics).")
    parser.add_argument("--version", action="version", version=f"twin {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    model = sub.add_parser("model", help="the MJCF model: modal frequencies, parameters and provenance")
    model.add_argument("what", choices=["modes", "info"])
    _add_common(model)
    model.set_defaults(func=_cmd_model)

    assets = sub.add_parser("assets", help="generate the stage's meshes with trimesh")
    assets.add_argument("what", choices=["build"])
    assets.set_defaults(func=_cmd_assets)

    run = sub.add_parser("run", help="run the stage: open loop or a closed-loop trajectory")
    traj = run.add_subparsers(dest="trajectory", required=True)
    specs = {
        "open-loop": "a constant coil current, no feedback",
        "sine": "r = offset + amplitude sin(2 pi f t)",
        "step": "a step made a ramp (Sec. 4.3: 5 mm at 0.0625 m/s)",
        "staircase": "steps up then down (Sec. 4.4)",
        "random": "a seeded band-limited random path (Sec. 4.5)",
        "file": "a reference from a CSV file with columns time_s,position_m",
        "scenario": "a whole run (trajectory, duration, gains, seed, parameters) from a TOML file",
    }
    from twin.params import Control
    from twin.sim.trajectories import RandomPath, Sine, Staircase, Step
    paper = Control()
    for name, help_text in specs.items():
        p = traj.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--save-trace", metavar="FILE", help="write the trace and the run's settings to FILE: "
                       ".npz, .csv or .parquet (read back by 'twin plot' or twin.Trace.load)")
        _add_common(p)
        _add_rerun(p)
        p.add_argument("--realtime", action="store_true",
                       help="pace the run to the wall clock, one simulated second per second, to watch it live "
                            "(the results are the same)")
        if name == "scenario":
            p.add_argument("path", help="TOML file with [trajectory], [run], [controller], [parameters] tables")
            continue
        p.add_argument("--duration", type=_q("time", "--duration"), default=3.0, help="run length (default 3s)")
        _add_seed(p, "the run's noise")
        if name == "open-loop":
            p.add_argument("--current", type=_q("current", "--current"), required=True, help="coil current, e.g. 0.1A")
            continue
        p.add_argument("--no-ecoil", dest="ecoil", action="store_false", help="coil only (no electronic coil)")
        p.add_argument("--kp", type=_gain("--kp"), help=f"PID Kp (default {paper.kp:g}; the paper used 125 at 5 Hz, "
                                                 "175 at 10 Hz)")
        p.add_argument("--ki", type=_gain("--ki"), help=f"PID Ki (default {paper.ki:g})")
        p.add_argument("--kd", type=_gain("--kd"), help=f"PID Kd (default {paper.kd:g})")
        p.add_argument("--gain-a", type=float, help=f"electronic-coil amplification A (default {paper.gain_A:g})")
        p.add_argument("--no-force-to-current", action="store_true",
                       help=f"use the average {paper.average_N_per_A:g} N/A (Fig. 6b ablation)")
        p.add_argument("--controller", choices=["pid", "zpetc", "ilc"], default="pid",
                       help="pid: the paper's FF + PID (default); zpetc: ZPETC-shaped reference; ilc: iterative "
                            "learning over repeated trials")
        p.add_argument("--iterations", type=int, default=None, help="ILC trials, 1 to 1000 (default 10)")
        p.add_argument("--learning-gain", type=float, default=None, help="ILC learning gain (default 0.5)")
        p.add_argument("--q-cutoff", type=_q("frequency", "--q-cutoff"), default=None,
                       help="ILC robustness (Q) filter cut-off (default 60Hz)")
        p.add_argument("--preview", type=int, default=None, help="ZPETC preview in samples, 2 to 50 (default 4)")
        p.add_argument("--transient", type=_q("time", "--transient"), default=None,
                       help="start-up excluded from RMSE/MAXE (default 1s after the ramp-in; 0 for runs under 2 s)")
        p.add_argument("--fault", action="append", type=_fault, metavar="KIND@T[:DURATION][=SIZE]",
                       help="schedule a hardware fault (repeatable), e.g. wire-snag@1.5s:0.2s=5mN, "
                            "encoder-glitch@1.5s=50, supply-sag@1s=8V; kinds: " + ", ".join(_fault_kinds()))
        p.add_argument("--safety", action=argparse.BooleanOptionalAction, default=None,
                       help="the controller's safety layer (default: on when a --fault is given)")
        p.add_argument("--ramp-in", type=_q("time", "--ramp-in"), default=0.0,
                       help="blend the reference in from rest over this time (quintic, jerk-limited), e.g. 0.2s; "
                            "needed for references starting more than 1 mm away from 0 (default 0: none; a "
                            "negative time is refused)")
        if name == "sine":
            p.add_argument("--amplitude", type=_q("length", "--amplitude"), default=Sine.amplitude,
                           help="default 0.5mm (as in a scenario file)")
            p.add_argument("--frequency", type=_q("frequency", "--frequency"), default=Sine.frequency,
                           help="default 1Hz (as in a scenario file)")
            p.add_argument("--offset", type=_q("length", "--offset"), default=Sine.offset, help="default 0")
        elif name == "step":
            p.add_argument("--height", type=_q("length", "--height"), default=Step.height, help="default 5mm")
            p.add_argument("--speed", type=_q("speed", "--speed"), default=Step.speed,
                           help="ramp speed, default 0.0625m/s")
            p.add_argument("--start", type=_q("time", "--start"), default=Step.start, help="default 0.1s")
        elif name == "staircase":
            p.add_argument("--step-height", type=_q("length", "--step-height"), default=Staircase.step_height,
                           help="default 10nm")
            p.add_argument("--dwell", type=_q("time", "--dwell"), default=Staircase.dwell, help="default 0.2s")
            p.add_argument("--steps", type=_whole("--steps", 1), default=Staircase.steps,
                           help="steps up (then as many down), default 5")
        elif name == "random":
            p.add_argument("--amplitude", type=_q("length", "--amplitude"), default=RandomPath.amplitude,
                           help="scale: the path's peak over its first 60 s (the default 3 s path reaches 0.89 "
                                "of it, a run past 60 s may exceed it), default 1mm")
            p.add_argument("--bandwidth", type=_q("frequency", "--bandwidth"), default=RandomPath.bandwidth,
                           help="highest frequency of the path, below the loop's Nyquist frequency, default 2Hz")
            p.add_argument("--path-seed", type=_whole("--path-seed", 0), default=RandomPath.seed,
                           help="seed of the path (default 0)")
        elif name == "file":
            p.add_argument("path", help="CSV file with header time_s,position_m")
    run.set_defaults(func=_cmd_run)

    from twin.studies.experiments import EXPERIMENTS
    exp = sub.add_parser("experiment", help="run one of the paper's experiments ('twin experiment --list')")
    exp.add_argument("name", nargs="?", choices=sorted(EXPERIMENTS), help="the experiment (see --list)")
    exp.add_argument("--list", action="store_true", help="one line per experiment (--json: one object, name: "
                     "description), then exit")
    exp.add_argument("--quick", action="store_true", help="shorter runs (same physics)")
    _add_seed(exp, "every run's noise", "; monte-carlo and sensitivity draw their stages with it too, so there it "
              "always matters")
    exp.add_argument("--kp", type=_gain("--kp"), default=None, help="PID Kp of every closed-loop run (default 15; "
                     "table1 and loop-margins keep the paper's Kp per frequency and identify runs open loop: they "
                     "refuse it; phase-lag's sines keep the paper's Kp, its random path takes it)")
    exp.add_argument("--out", metavar="DIR", help="also write NAME.json, NAME.md and the figures to DIR")
    exp.add_argument("--svg", action="store_true", help="with --out: figures as SVG too")
    _add_workers(exp)
    _add_scheduler(exp)
    mc = exp.add_argument_group("monte-carlo and sensitivity (stages drawn from their tolerances)")
    mc.add_argument("--runs", type=int, default=None, help="monte-carlo: stages drawn (default 200, --quick 16)")
    mc.add_argument("--samples", type=int, default=None,
                    help="sensitivity: base samples (sobol: N (d + 2) runs, default 64, --quick 8; "
                         "morris: trajectories, N (d + 1) runs, default 20, --quick 4)")
    mc.add_argument("--trajectory", dest="study_trajectory", action="append", default=None,
                    help="preset sine|step|staircase|random (repeatable for monte-carlo; default sine, 3 s)")
    mc.add_argument("--tolerances", metavar="FILE.toml", default=None,
                    help="tolerances to draw from (default: the package's assets/tolerances.toml)")
    mc.add_argument("--sampler", choices=["sobol", "lhs"], default=None,
                    help="monte-carlo: scrambled Sobol' (default) or Latin hypercube, seeded by --seed")
    mc.add_argument("--spec-rmse", type=_q("length", "--spec-rmse"), default=None,
                    help="monte-carlo: the yield's RMSE limit (default 0.1um)")
    mc.add_argument("--spec-maxe", type=_q("length", "--spec-maxe"), default=None,
                    help="monte-carlo: also a MAXE limit for the yield")
    mc.add_argument("--keep-traces", action="store_true",
                    help="monte-carlo: keep every run's trace and write it to --out DIR/traces (default: summaries)")
    mc.add_argument("--method", choices=["sobol", "morris"], default=None, help="sensitivity: indices (default sobol)")
    mc.add_argument("--metric", choices=["rmse", "maxe"], default=None, help="sensitivity: of RMSE (default) or MAXE")
    _add_common(exp)
    _add_rerun(exp)
    exp.set_defaults(func=_cmd_experiment)

    ana = sub.add_parser("analyze", help="measure the loop on the twin: L, S, T and margins (beyond the paper)")
    ana.add_argument("what", choices=["loop"])
    ana.add_argument("--kp", type=_gain("--kp"), default=None, help="PID Kp (default 15)")
    ana.add_argument("--no-ecoil", dest="ecoil", action="store_false", help="coil only")
    ana.add_argument("--quick", action="store_true", help="10 excitation periods instead of 30")
    ana.add_argument("--out", metavar="DIR", help="write loop.json and loop.png (Bode and Nyquist) here")
    _add_common(ana)
    ana.set_defaults(func=_cmd_analyze)

    des = sub.add_parser("design", help="the design equations of Sec. 2.1-2.3 next to the paper's values")
    des.add_argument("--json", action="store_true", help="print one JSON object on stdout: each quantity's twin "
                     "value, the paper's, its unit and a note")
    des.set_defaults(func=_cmd_design)

    rep = sub.add_parser("reproduce", help="run every experiment and write report.md, results.json and figures")
    rep.add_argument("--out", metavar="DIR", help="output folder (default out/quick or out/full), replaced when the "
                     "new report is complete; meanwhile it is built in DIR.partial")
    rep.add_argument("--quick", action="store_true",
                     help="shorter runs: about 15 s on 2 cores, against about 3.5 minutes for the full run")
    _add_workers(rep)
    _add_scheduler(rep)
    _add_seed(rep, "every run's noise")
    rep.add_argument("--svg", action="store_true", help="figures as SVG too (PNG always)")
    _add_common(rep)
    _add_rerun(rep)
    rep.set_defaults(func=_cmd_reproduce)

    from twin.studies.compare import PRESETS
    cmp = sub.add_parser("compare", help="the same runs under two parameter sets, side by side",
                         description="Run each trajectory coil only and with the e-coil under parameter sets A and B "
                                     "(TOML files like --params, or 'default'); print a table of RMSE/MAXE and their "
                                     "ratio and write compare.md, compare.json and an overlay figure to --out.")
    cmp.add_argument("a", metavar="A.toml", help="first parameter file, or 'default'")
    cmp.add_argument("b", metavar="B.toml", help="second parameter file, or 'default'")
    cmp.add_argument("--trajectory", action="append", metavar="NAME",
                     help=f"one of {', '.join(PRESETS)} (paper-like presets) or a CSV reference file; repeatable "
                          "(default: sine and staircase)")
    cmp.add_argument("--duration", type=_q("time", "--duration"), default=None,
                     help="run length (default: each preset's own; needed for a CSV)")
    _add_seed(cmp, "every run's noise", example="in A.toml or B.toml: [disturbances.d5] level = 1e-4")
    cmp.add_argument("--kp", type=_gain("--kp"), default=None, help="PID Kp of every run (default: the parameter set's)")
    _add_workers(cmp)
    cmp.add_argument("--out", metavar="DIR", default="out/compare", help="output folder (default out/compare)")
    cmp.add_argument("--svg", action="store_true", help="the figure as SVG too")
    _add_output(cmp)
    cmp.set_defaults(func=_cmd_compare)

    plot = sub.add_parser("plot", help="plot a saved trace: position, error, current and DAC codes",
                          description="Plot a trace written by 'twin run ... --save-trace FILE' (.npz, .csv or "
                                      ".parquet): position, tracking error (with the metrics window at its own "
                                      "scale), coil current and DAC codes, captioned with the run's settings.")
    plot.add_argument("trace", metavar="RUN", help="trace file (.npz, .csv or .parquet)")
    plot.add_argument("--out", metavar="FIG", help="figure file, .png or .svg (default: RUN with .png)")
    plot.add_argument("--show", action="store_true", help="draw on screen (needs a display) instead of writing a "
                      "file; with --out, write FIG too")
    plot.add_argument("--json", action="store_true", help="print the figure's path as JSON (when one is written)")
    plot.set_defaults(func=_cmd_plot)

    view = sub.add_parser("view", help="open a saved recording (.rrd) in the Rerun viewer",
                          description="Open FILE.rrd (written with --save) in the native Rerun viewer, or with --web "
                                      "serve it on 127.0.0.1 to a browser: prints the URL, serves until Ctrl-C.")
    view.add_argument("file", metavar="FILE.rrd", help="recording written by --save")
    view.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 and print its URL")
    view.add_argument("--web-port", type=int, default=None, help="the web page's port (default: a free one)")
    view.add_argument("--grpc-port", type=int, default=None, help="the recording proxy's port (default: a free one)")
    view.set_defaults(func=_cmd_view)

    cal = sub.add_parser("calibrate", help="re-run the one global calibration of the unknowns (minutes)",
                         description="Calibrate, once and globally, what the paper leaves open: the wires' "
                                     "stiffness and the plant's damping (on the identification's k and c), the "
                                     "force table's push/pull asymmetry (on the ablation), the derivative filter N "
                                     "and the wires' hysteresis (a grid on Table 1's 1 Hz coil-only rows, the "
                                     "resolution, the ablation and the identification); then measure the validation "
                                     "set (Table 1's 5 and 10 Hz coil-only rows, the step band). Writes "
                                     "force_constant.csv, calibrated.toml and calibration.json; about 16 minutes "
                                     "on 2 cores (docs/design.md, Calibration protocol).")
    cal.add_argument("--out", metavar="DIR", help="write the calibration files here (default: the data folder)")
    cal.set_defaults(func=_cmd_calibrate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(_join_negative_values(sys.argv[1:] if argv is None else argv))
    from twin.sim.termination import sigterm_as_interrupt
    with sigterm_as_interrupt() as sigterm:  # SIGTERM as Ctrl-C: workers stopped, what finished kept, exit 143
        try:
            args.func(args)
        except ConfigError as exc:
            print(f"twin: error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt as exc:
            print(f"twin: {'terminated (SIGTERM)' if sigterm.received else 'interrupted'}"
                  + (f": {exc}" if str(exc) else ""), file=sys.stderr)
            return 143 if sigterm.received else 130
        except BrokenPipeError:
            return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
