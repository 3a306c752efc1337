"""The ``twin`` commands behind the command line (``twin.cli`` parses, these act): each ``cmd_*`` takes the
parsed options, calls the API (which makes every domain check) and reports the result: stdout (``--json``: one
JSON object), or stderr when ``--stdout`` sends a recording there; notes and progress on stderr.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from controllers.errors import ConfigError


def _literal(text: str) -> Any:
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    try:
        return float(text)
    except ValueError:
        return text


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
    dotted keys; checked against the parameter set before any run."""
    from twin.params import TwinParams, toml_overrides
    overrides: dict[str, Any] = {}
    for path in getattr(args, "params", None) or []:
        overrides.update(toml_overrides(path))
    overrides.update(parse_set(getattr(args, "set", None)))
    TwinParams.default().with_overrides(overrides)
    return overrides


def _twin(args: argparse.Namespace):
    from twin.sim.api import Twin
    return Twin(**overrides_from_args(args))


def _out(args: argparse.Namespace):
    """Where a command's result goes: stdout, or stderr when stdout carries the recording (``--stdout``)."""
    return sys.stderr if getattr(args, "stdout", False) else sys.stdout


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if dataclasses.is_dataclass(o):  # a parameter group's value, e.g. a Disturbance
        return dataclasses.asdict(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _emit(args: argparse.Namespace, payload: Any, text: str) -> None:
    print(json.dumps(payload, default=_json_default) if getattr(args, "json", False) else text, file=_out(args))


def _note(message: str) -> None:
    print(message, file=sys.stderr)


def _pace(args: argparse.Namespace) -> tuple:
    """The wall-clock pacer ``--realtime`` asks for, after the stream so that each batch is sent before the wait."""
    from twin.sim.pacing import WallClockPace
    return (WallClockPace(),) if args.realtime else ()


def _executor(args: argparse.Namespace):
    """A context giving the executor of ``--scheduler`` (a Dask cluster), or None (the local pool)."""
    if not getattr(args, "scheduler", None):
        return contextlib.nullcontext(None)
    from twin.sim.cluster import dask_executor
    return dask_executor(args.scheduler)


def cmd_model(args: argparse.Namespace) -> None:
    from twin.plant.geometry import mover_mass
    from twin.plant.model import low_frequency_plant, modal_frequencies_hz
    tw = _twin(args)
    if args.what != "force" and (args.out or args.position or args.current):
        raise ConfigError(f"--out, --position and --current apply to 'twin model force', not {args.what}")
    if args.what == "force":
        _model_force(args, tw)
        return
    if args.what == "modes":
        f = [float(v) for v in modal_frequencies_hz(tw.model)]
        _emit(args, {"frequencies_hz": f}, "modal frequencies (Hz): " + ", ".join(f"{v:.2f}" for v in f))
        return
    lf, mass, rows = low_frequency_plant(tw.model), mover_mass(), list(tw.describe())
    payload = {"parameters": [{"key": k, "value": v, "source": s} for k, v, s in rows],
               "low_frequency": {"m_kg": lf.mass_kg, "c_N_s_per_m": lf.damping_N_s_per_m, "k_N_per_m": lf.stiffness_N_per_m},
               "mover_mass_from_meshes_kg": mass["total"], "mover_mass_paper_kg": 0.089}
    lines = [f"{k:42s} {v!s:>22s}  {s}" for k, v, s in rows]
    lines += ["", f"compiled model at low frequency: m = {lf.mass_kg:.5g} kg, c = {lf.damping_N_s_per_m:.5g} N s/m, "
                  f"k = {lf.stiffness_N_per_m:.5g} N/m",
              f"mover mass from meshes x densities: {mass['total'] * 1e3:.1f} g (paper: 89 g actual, 85 g identified); "
              + ", ".join(f"{k} {v * 1e3:.1f} g" for k, v in mass.items() if k != "total")]
    _emit(args, payload, "\n".join(lines))


def _model_force(args: argparse.Namespace, tw) -> None:
    from twin.outputs import check_writable
    from twin.studies.force_map import draw_force_map, force_map
    from twin.viz.plots import check_figure_path, save_figure
    if args.out:
        check_figure_path(args.out)
        check_writable(args.out, "--out")
    data = force_map(tw, args.position, args.current)
    if args.out:
        _note(f"wrote {save_figure(draw_force_map(data), args.out)}")
    mid = len(data["x_m"]) // 2
    lines = [f"F (N) at x = {data['x_m'][mid] * 1e3:g} mm (knee current {data['knee_A'] * 1e3:g} mA):"]
    lines += [f"  i = {i * 1e3:9.3f} mA: F = {f:+.6f} N, F/i = {f / i:.5f} N/A"
              for i, f in zip(data["current_A"], data["force_N"][mid]) if i != 0]
    _emit(args, data, "\n".join(lines))


def cmd_assets(args: argparse.Namespace) -> None:
    from twin.plant.geometry import build_assets, mover_mass
    paths = build_assets()
    _note(f"wrote {len(paths)} meshes to {paths[0].parent}; mover mass {mover_mass()['total'] * 1e3:.1f} g")


def _scenario(args: argparse.Namespace):
    """The run the options describe, as the one ``Scenario`` object."""
    from twin.sim.api import controller_choice
    from twin.sim.scenario import TRAJECTORIES, Scenario
    from twin.sim.trajectories import FileReference
    if args.trajectory == "scenario":
        return Scenario.from_toml(args.path)
    if args.trajectory == "file":
        traj = FileReference(args.path, until_s=args.duration)  # the rows the run needs (without --duration: all)
    else:
        cls = TRAJECTORIES[args.trajectory]
        traj = cls(**{f.name: getattr(args, f"traj_{f.name}") for f in dataclasses.fields(cls) if f.metadata})
    _refuse_conflicts(args)
    controller = controller_choice(args.controller, preview=args.preview, learning_gain=args.learning_gain,
                                   q_cutoff_hz=args.q_cutoff)
    duration = traj.span_s[1] if args.duration is None else args.duration  # a file: its length by default
    return Scenario(traj.with_ramp_in(args.ramp_in), duration, ecoil=args.ecoil, seed=args.seed, kp=args.kp,
                    ki=args.ki, kd=args.kd, gain_A=args.gain_a,
                    force_to_current=False if args.no_force_to_current else None, transient_s=args.transient,
                    controller=controller, iterations=args.iterations, faults=tuple(args.fault or ()),
                    safety=args.safety)


def _refuse_conflicts(args: argparse.Namespace) -> None:
    """Options that contradict each other or change nothing are refused, not silently resolved."""
    overrides = overrides_from_args(args)
    for flag, key in (("--kp", "kp"), ("--ki", "ki"), ("--kd", "kd"), ("--gain-a", "gain_A")):
        given = getattr(args, key.lower() if key != "gain_A" else "gain_a")
        if given is not None and f"control.{key}" in overrides and overrides[f"control.{key}"] != given:
            raise ConfigError(f"{flag} {given:g} and control.{key} = {overrides[f'control.{key}']:g} (--set/--params) "
                              "disagree; give one of them")
    if not args.ecoil and args.gain_a is not None:
        raise ConfigError("--gain-a sets the electronic coil's A, and --no-ecoil runs without it; drop one")


def _file_notes(reference, duration_s: float | None) -> None:
    """Where a file run holds its reference (before its start, past its end) or cuts it, on stderr."""
    first, last = reference.span_s
    if first > 0:
        _note(f"twin: note: {reference.path} starts at {first:g} s; the run holds its first position before")
    if duration_s is None:
        _note(f"twin: note: the run lasts the file's {last:g} s (give --duration to change it)")
    elif duration_s > last:
        _note(f"twin: note: {reference.path} ends at {last:g} s; the run holds its last position from there to "
              f"{duration_s:g} s")
    elif duration_s < last:
        _note(f"twin: note: the run stops at {duration_s:g} s, before the end of {reference.path} at {last:g} s")


def _run_open_loop(args: argparse.Namespace, tw, target, progress) -> tuple[Any, dict, str, dict]:
    from twin.viz.streaming import run_stream
    expected = tw.static_position_m(args.current)
    settings = {"current": args.current, "duration": args.duration, "seed": args.seed}
    with run_stream(target, "run open-loop", tw.params, tw.model, peak_m=abs(expected), settings=settings) as obs:
        trace, events = tw.run_open_loop(args.current, duration=args.duration, seed=args.seed, progress=progress,
                                         observers=obs + _pace(args))
    payload = {"current_A": args.current, "duration_s": args.duration, "final_position_m": float(trace.true_position_m[-1]),
               "final_measured_m": float(trace.measured_m[-1]), "static_position_expected_m": expected,
               "events": [e.to_json() for e in events]}
    text = (f"open loop {args.current:g} A for {args.duration:g} s: final position "
            f"{payload['final_position_m'] * 1e3:.6f} mm (static Kf(x) I / k = {expected * 1e3:.6f} mm); "
            f"{len(events)} events")
    from twin.version import provenance
    return trace, payload, text, {**payload, "overrides": overrides_from_args(args), "provenance": provenance()}


def _run_closed_loop(args: argparse.Namespace, tw, target, progress) -> tuple[Any, dict, str, dict]:
    from twin.viz.streaming import run_stream
    scenario = _scenario(args)
    reference = tw.reference(scenario)  # every check of the run, before a viewer opens
    if args.trajectory == "file":
        from twin.sim.trajectories import RampIn
        traj = scenario.trajectory
        _file_notes(traj.trajectory if isinstance(traj, RampIn) else traj, args.duration)
    sc, traj = scenario, scenario.trajectory
    settings = {**traj.describe(), "duration": sc.duration, "electronic coil": sc.ecoil, "seed": sc.seed,
                "Kp": sc.kp, "Ki": sc.ki, "Kd": sc.kd, "A": sc.gain_A}
    params = tw.variant(sc.overrides).params
    with run_stream(target, f"run {traj.name}", params, tw.model, peak_m=float(np.max(np.abs(reference))),
                    settings=settings) as observers:
        result = tw.run(scenario, progress=progress, observers=observers + _pace(args))
    text = (f"{traj.name}: RMSE {result.rmse * 1e6:.4f} um, MAXE {result.maxe * 1e6:.4f} um over "
            f"[{result.metrics.window_start_s:g}, {result.metrics.window_end_s:g}] s, e-coil "
            f"{'on' if sc.ecoil else 'off'}, Kp {result.controller.pid.kp:g}, controller "
            f"{result.controller_name}; {len(result.events)} events")
    if result.iterations:
        text += "\ntrials RMSE (um): " + ", ".join(f"{i['rmse_m'] * 1e6:.4f}" for i in result.iterations)
    if result.safety_trip is not None:
        text += f"\nsafety trip at {result.safety_trip.t_s:.3f} s: {result.safety_trip.reason}"
    if result.learning_diverged:
        _note(f"twin: warning: {result.learning_note}")
    return result.trace, result.to_json(), text, result.trace_settings(overrides_from_args(args))


def cmd_run(args: argparse.Namespace) -> None:
    from twin.outputs import check_writable
    from twin.progress import Progress
    from twin.sim.loop import check_trace_path
    from twin.viz.streaming import rerun_target
    if args.save_trace:
        check_trace_path(args.save_trace)  # before the run, not after it
        check_writable(args.save_trace, "--save-trace")
    tw, target = _twin(args), rerun_target(args)
    progress = Progress(f"run {args.trajectory}", enabled=not args.quiet)
    run = _run_open_loop if args.trajectory == "open-loop" else _run_closed_loop
    trace, payload, text, settings = run(args, tw, target, progress)  # settings: what a saved trace records
    if args.save_trace:
        try:
            trace.save(args.save_trace, settings)
        except ConfigError:
            _emit(args, payload, text)  # the run's result is kept on stdout; the error follows on stderr
            raise
        payload["trace_file"] = args.save_trace
    _emit(args, payload, text)


def _given(args: argparse.Namespace, name: str) -> bool:
    value = getattr(args, name, None)
    return value is not None and value is not False  # 0 is a value given (``--runs 0`` is refused by the study)


def _study_options(args: argparse.Namespace, experiment) -> dict[str, Any]:
    """The experiment's own options that were given; an option of another experiment is refused."""
    from twin.experiments.catalog import catalog
    experiments = catalog()
    for o in {o.cli_flag: o for e in experiments.values() for o in e.options}.values():
        if o not in experiment.options and _given(args, o.name):
            takers = [e.name for e in experiments.values() if o in e.options]
            raise ConfigError(f"{o.cli_flag} applies to {' and '.join(takers)} only, not {experiment.name}")
    if _given(args, "keep_traces") and not args.out:
        raise ConfigError("--keep-traces writes every run's trace to the --out folder; give --out DIR")
    return {o.name: getattr(args, o.name) for o in experiment.options if _given(args, o.name)}


def cmd_experiment(args: argparse.Namespace) -> None:
    from twin.experiments.catalog import Context, experiment_list, get, listed, why_fixed
    from twin.outputs import out_folder
    from twin.experiments.result import ExperimentInterrupted
    from twin.progress import Progress
    from twin.viz.streaming import recording, rerun_target, stream_results
    if args.list:
        if args.name is not None:
            raise ConfigError(f"--list lists every experiment; drop {args.name} (or --list to run it)")
        lines = experiment_list()
        _emit(args, {"experiments": dict(line.split(None, 1) for line in lines)}, "\n".join(lines))
        return
    if args.name is None:
        raise ConfigError("give an experiment NAME (one of " + ", ".join(listed()) + ") or --list")
    experiment = get(args.name)
    if args.svg and not args.out:
        raise ConfigError("--svg writes figures to the --out folder; give --out DIR")
    if args.scheduler and not experiment.sweeping:
        sweeping = [n for n in listed() if get(n).sweeping]
        raise ConfigError(f"--scheduler sends the runs of a sweep to a cluster; {args.name} runs in this process "
                          f"(use it with {', '.join(sweeping)})")
    study, overrides = _study_options(args, experiment), overrides_from_args(args)
    if fixed := experiment.fixed_overrides(overrides):
        raise ConfigError(f"{', '.join(fixed)} would change nothing in {args.name}: {why_fixed(fixed)}; drop "
                          f"{'them' if len(fixed) > 1 else 'it'} from --set/--params")
    out = out_folder(args.out) if args.out else None
    target = rerun_target(args)
    with _executor(args) as executor:
        context = Context(quick=args.quick, overrides=overrides, seed=args.seed, kp=args.kp, executor=executor,
                          workers=args.workers, progress=Progress(f"experiment {args.name}", enabled=not args.quiet))
        try:
            result = experiment(context, **study)
        except ExperimentInterrupted as stop:  # main says "interrupted: ..." and exits 130 (143 on SIGTERM)
            if stop.result is None:
                raise KeyboardInterrupt(f"{stop.finished}; nothing to keep") from None
            written = _keep_experiment(args, experiment, stop.result, out)
            kept = f"kept in {written}" if written else "their results are above (--out DIR writes them)"
            raise KeyboardInterrupt(f"{stop.finished}; {kept}") from None
    _keep_experiment(args, experiment, result, out)
    with recording(target) as rec:
        stream_results(rec, args.name, result.traces, _twin(args).params)


def _keep_experiment(args: argparse.Namespace, experiment, result, out: Path | None) -> str | None:
    """Print ``result`` (text or --json) and write it to ``out`` if given; the JSON file written, if any."""
    from twin.report.writer import write_experiment
    _emit(args, result.data, "\n".join(experiment.summary_lines(result)))
    if out is None:
        return None
    paths = write_experiment(result, out, svg=args.svg)
    shown = [str(p) for p in paths if p.parent == out]
    _note("wrote " + ", ".join(shown) + (f" and {len(paths) - len(shown)} traces" if len(shown) < len(paths) else ""))
    return str(paths[0])


def cmd_analyze(args: argparse.Namespace) -> None:
    from twin.outputs import out_folder
    from twin.studies.loop_analysis import analyze_loop, summary_line, write_loop_figure
    out = out_folder(args.out) if args.out else None
    data = analyze_loop(_twin(args), kp=args.kp, ecoil=args.ecoil, quick=args.quick)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "loop.json").write_text(json.dumps(data))
        write_loop_figure(data, out / "loop.png")
    _emit(args, data, summary_line(data))


def cmd_design(args: argparse.Namespace) -> None:
    from twin.experiments.catalog import get
    design = get("design")
    result = design()
    _emit(args, result.data["values"], "\n".join(design.summary_lines(result)))


def cmd_reproduce(args: argparse.Namespace) -> None:
    from twin.experiments.catalog import catalog, report_order, why_fixed
    from twin.report.folder import check_report_folder, interrupted_report
    from twin.report.writer import reproduce
    from twin.viz.streaming import recording, rerun_target, stream_results
    from twin.report.intervals import DEFAULT_DRAWS
    if args.draws is not None and not args.uncertainty:
        raise ConfigError("--draws applies with --uncertainty")
    out = Path(args.out or ("out/quick" if args.quick else "out/full"))
    overrides = overrides_from_args(args)
    params = _twin(args).params
    check_report_folder(out)
    target = rerun_target(args)
    for name in (report_order(True) if args.design else report_order()):
        if fixed := catalog()[name].fixed_overrides(overrides):
            _note(f"twin: warning: {', '.join(fixed)} not applied in {name}: {why_fixed(fixed)}")
    finished: list[str] = []

    def on_result(result) -> None:
        finished.append(result.name)
        stream_results(rec, result.name, result.traces, params)

    try:
        with _executor(args) as executor, recording(target) as rec:  # one recording for every experiment
            reproduce(out, quick=args.quick, workers=args.workers, executor=executor, progress_enabled=not args.quiet,
                      overrides=overrides, seed=args.seed, svg=args.svg, on_result=on_result,
                      design_claims=args.design,
                      draws=(DEFAULT_DRAWS if args.draws is None else args.draws) if args.uncertainty else None)
    except KeyboardInterrupt:
        raise KeyboardInterrupt(interrupted_report(out, finished)) from None
    _note(f"wrote {out / 'report.md'}, {out / 'results.json'} and figures")
    if args.json:
        print(json.dumps({"report": str(out / "report.md"), "results": str(out / "results.json")}), file=_out(args))


def cmd_plot(args: argparse.Namespace) -> None:
    from twin.outputs import check_writable
    from twin.sim.loop import Trace
    from twin.viz.plots import check_display, check_figure_path, plot_run, save_figure
    out = None if args.show and not args.out else check_figure_path(args.out or Path(args.trace).with_suffix(".png"))
    if out is not None:
        check_writable(str(out), "--out")
    if args.show:
        check_display()
    trace, settings = Trace.load(args.trace)
    fig = plot_run(trace, settings, on_screen=args.show)
    if out is not None:
        save_figure(fig, out)
        _note(f"wrote {out}")
        if args.json:
            print(json.dumps({"figure": str(out)}))
    if args.show:
        import matplotlib.pyplot as plt
        plt.show()


def cmd_compare(args: argparse.Namespace) -> None:
    from twin.outputs import out_folder
    from twin.progress import Progress
    from twin.studies.compare import compare, parameter_sets, write_comparison
    sets = parameter_sets(args.a, args.b)
    out = out_folder(args.out)
    result = compare(sets, args.trajectory or ["sine", "staircase"], duration_s=args.duration, seed=args.seed,
                     kp=args.kp, workers=args.workers, progress=Progress("compare", enabled=not args.quiet))
    _note("wrote " + ", ".join(str(p) for p in write_comparison(result, out, svg=args.svg)))
    _emit(args, result.to_json(), "\n".join(result.table()))


def cmd_view(args: argparse.Namespace) -> None:
    from twin.viz.viewer import view
    view(args.file, web=args.web, grpc_port=args.grpc_port, web_port=args.web_port)


def cmd_export(args: argparse.Namespace) -> None:
    from twin.interop.export import export_fmu, runtime_environment, runtime_note
    from twin.outputs import check_writable
    check_writable(args.out, "--out")
    env = runtime_environment()  # pythonfmu, its binary for this platform, a shared libpython for other tools
    path = export_fmu(args.out, overrides_from_args(args), seed=args.seed)
    _emit(args, {"fmu": str(path), "runtime": env}, f"wrote {path}\n{runtime_note(env)}")


def cmd_calibrate(args: argparse.Namespace) -> None:
    from twin.outputs import out_folder
    from twin.studies.calibration import calibrate
    from twin.studies import uncertainty
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    folder = out_folder(args.out) if args.out else None
    if args.check_uncertainty is not None:
        if args.check_uncertainty < 1:
            raise ConfigError(f"--check-uncertainty {args.check_uncertainty}: give at least 1 repeat")
        print(json.dumps(uncertainty.check_stored(folder, args.check_uncertainty, log=log), indent=1))
        return
    if not args.uncertainty_only:
        calibrate(folder, log=log)
    uncertainty.estimate(folder, log=log)
