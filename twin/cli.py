"""Command-line interface: ``twin`` (also ``python -m twin``). Run ``twin --help`` for the commands.

Results go to stdout (``--json``: one JSON object); progress and logs go to stderr. A user mistake
(bad value, missing file, unstable gains) prints one line ``twin: error: ...`` and exits with status 2,
without a traceback.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controllers.errors import ConfigError
from twin.units import parse_quantity


def _q(dimension: str, name: str):
    def parse(text: str) -> float:
        try:
            return parse_quantity(text, dimension, name=name)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = dimension
    return parse


def parse_set(items: list[str] | None) -> dict[str, Any]:
    """``--set KEY=VALUE`` options as parameter overrides."""
    overrides: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--set expects KEY=VALUE (e.g. control.kd=0.5), got {item!r}")
        overrides[key.strip()] = _literal(value.strip())
    return overrides


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """Parameter overrides of ``--params FILE.toml`` then ``--set KEY=VALUE`` (later wins), as dotted keys."""
    from twin.params import toml_overrides
    overrides = toml_overrides(args.params) if getattr(args, "params", None) else {}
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


def _emit(args: argparse.Namespace, payload: dict, text: str) -> None:
    if getattr(args, "json", False):
        print(json.dumps(payload, default=_json_default))
    else:
        print(text)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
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
        return Sine(amplitude=args.amplitude, frequency=args.frequency, offset=args.offset)
    if kind == "step":
        return Step(height=args.height, speed=args.speed, start=args.start)
    if kind == "staircase":
        return Staircase(step_height=args.step_height, dwell=args.dwell, steps=args.steps)
    if kind == "random":
        return RandomPath(amplitude=args.amplitude, bandwidth=args.bandwidth, seed=args.path_seed)
    return FileReference(args.path)


def _cmd_run(args: argparse.Namespace) -> None:
    from twin.progress import Progress
    from twin.viz.streaming import run_stream
    tw = _twin(args)
    target = _rerun_target(args)
    progress = Progress(f"run {args.trajectory}", enabled=not args.quiet)
    if args.trajectory == "open-loop":
        expected = tw.static_position_m(args.current)
        settings = {"current": args.current, "duration": args.duration, "seed": args.seed}
        with run_stream(target, "run open-loop", tw.params, tw.model, peak_m=abs(expected),
                        settings=settings) as observers:
            trace, events = tw.run_open_loop(args.current, duration=args.duration, seed=args.seed,
                                             progress=progress, observers=observers)
        payload = {"current_A": args.current, "duration_s": args.duration,
                   "final_position_m": float(trace.true_position_m[-1]),
                   "final_measured_m": float(trace.measured_m[-1]),
                   "static_position_expected_m": expected,
                   "events": [e.to_json() for e in events]}
        text = (f"open loop {args.current:g} A for {args.duration:g} s: final position "
                f"{payload['final_position_m'] * 1e3:.6f} mm (static Kf(x) I / k = {expected * 1e3:.6f} mm); "
                f"{len(events)} events")
    else:
        traj = _trajectory(args)
        traj.validate(args.duration)
        peak = float(np.max(np.abs(traj.position(np.arange(0.0, args.duration, 1e-3)))))
        settings = {**traj.describe(), "duration": args.duration, "electronic coil": args.ecoil, "seed": args.seed,
                    "Kp": args.kp, "Ki": args.ki, "Kd": args.kd, "A": args.gain_a}
        with run_stream(target, f"run {args.trajectory}", tw.params, tw.model, peak_m=peak,
                        settings=settings) as observers:
            result = tw.run(traj, duration=args.duration, ecoil=args.ecoil, seed=args.seed,
                            kp=args.kp, ki=args.ki, kd=args.kd, gain_A=args.gain_a,
                            force_to_current=False if args.no_force_to_current else None,
                            transient_s=args.transient, progress=progress, observers=observers)
        trace = result.trace
        payload = result.to_json()
        text = (f"{traj.name}: RMSE {result.rmse * 1e6:.4f} um, MAXE {result.maxe * 1e6:.4f} um over "
                f"[{result.metrics.window_start_s:g}, {result.metrics.window_end_s:g}] s, e-coil "
                f"{'on' if args.ecoil else 'off'}, Kp {result.controller.pid.kp:g}; {len(result.events)} events")
    if args.save_trace:
        trace.save(args.save_trace)
        payload["trace_file"] = args.save_trace
    _emit(args, payload, text)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", metavar="TOML", help="parameter file overriding the defaults")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one parameter, e.g. --set control.kd=0.5 (repeatable; see 'twin model info')")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _add_rerun(p: argparse.ArgumentParser) -> None:
    from twin.viz.streaming import add_rerun_args
    add_rerun_args(p)


def _rerun_target(args: argparse.Namespace):
    """Rerun's standard flags as a plain ``RerunTarget``."""
    from twin.viz.streaming import RerunTarget
    return RerunTarget(connect=bool(args.connect), url=args.url, serve=bool(args.serve), save=args.save,
                       stdout=bool(args.stdout), headless=bool(args.headless), magnify=args.magnify)


def _cmd_experiment(args: argparse.Namespace) -> None:
    from twin.params import TwinParams
    from twin.progress import Progress
    from twin.studies.experiments import EXPERIMENTS
    from twin.viz.streaming import stream_results
    overrides = overrides_from_args(args)
    params = TwinParams.default().with_overrides(overrides)  # a bad override fails here, before any run
    progress = Progress(f"experiment {args.name}", enabled=not args.quiet)
    result = EXPERIMENTS[args.name](quick=args.quick, overrides=overrides, workers=args.workers, progress=progress)
    _print_result(args, result)
    stream_results(_rerun_target(args), args.name, result.traces, params)


def _cmd_design(args: argparse.Namespace) -> None:
    from twin.studies.experiments import design
    _print_result(args, design())


def _print_result(args: argparse.Namespace, result) -> None:
    from twin.studies.experiments import summary_lines
    if args.json:
        print(json.dumps(result.data if result.name != "design" else result.data["values"]))
    else:
        print("\n".join(summary_lines(result)))


def _cmd_reproduce(args: argparse.Namespace) -> None:
    from twin.params import TwinParams
    from twin.studies.report import reproduce
    from twin.viz.streaming import stream_results
    out = Path(args.out or ("out/quick" if args.quick else "out/full"))
    overrides = overrides_from_args(args)
    params = TwinParams.default().with_overrides(overrides)  # also checks the overrides before any run
    target = _rerun_target(args)
    reproduce(out, quick=args.quick, workers=args.workers, progress_enabled=not args.quiet, overrides=overrides,
              on_result=lambda r: stream_results(target, r.name, r.traces, params))
    print(f"wrote {out / 'report.md'}, {out / 'results.json'} and figures", file=sys.stderr)
    if args.json:
        print(json.dumps({"report": str(out / "report.md"), "results": str(out / "results.json")}))


def _cmd_view(args: argparse.Namespace) -> None:
    from twin.viz.viewer import view
    view(args.file, web=args.web, grpc_port=args.grpc_port, web_port=args.web_port)


def _cmd_calibrate(args: argparse.Namespace) -> None:
    from twin.studies.calibration import calibrate
    calibrate(Path(args.out) if args.out else None, log=lambda msg: print(msg, file=sys.stderr, flush=True))


def build_parser() -> argparse.ArgumentParser:
    from twin.version import __version__
    parser = argparse.ArgumentParser(prog="twin", description="Digital twin of a Lorentz-force nanopositioning "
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
    }
    for name, help_text in specs.items():
        p = traj.add_parser(name, help=help_text, description=help_text)
        p.add_argument("--duration", type=_q("time", "--duration"), default=3.0, help="run length (default 3s)")
        p.add_argument("--seed", type=int, default=0, help="seed of the run's noise (default 0)")
        p.add_argument("--save-trace", metavar="NPZ", help="write the trace arrays to this .npz file")
        _add_common(p)
        _add_rerun(p)
        if name == "open-loop":
            p.add_argument("--current", type=_q("current", "--current"), required=True, help="coil current, e.g. 0.1A")
            continue
        p.add_argument("--no-ecoil", dest="ecoil", action="store_false", help="coil only (no electronic coil)")
        p.add_argument("--kp", type=float, help="PID Kp (default 15; the paper used 125 at 5 Hz, 175 at 10 Hz)")
        p.add_argument("--ki", type=float, help="PID Ki (default 11500)")
        p.add_argument("--kd", type=float, help="PID Kd (default 1)")
        p.add_argument("--gain-a", type=float, help="electronic-coil amplification A (default 47)")
        p.add_argument("--no-force-to-current", action="store_true", help="use the average 13.5 N/A (Fig. 6b ablation)")
        p.add_argument("--transient", type=_q("time", "--transient"), default=None,
                       help="start-up excluded from RMSE/MAXE (default 1s; 0 for runs under 2 s)")
        if name == "sine":
            p.add_argument("--amplitude", type=_q("length", "--amplitude"), default=0.5e-3, help="default 0.5mm")
            p.add_argument("--frequency", type=_q("frequency", "--frequency"), default=1.0, help="default 1Hz")
            p.add_argument("--offset", type=_q("length", "--offset"), default=0.0, help="default 0")
        elif name == "step":
            p.add_argument("--height", type=_q("length", "--height"), default=5e-3, help="default 5mm")
            p.add_argument("--speed", type=_q("speed", "--speed"), default=0.0625, help="ramp speed, default 0.0625m/s")
            p.add_argument("--start", type=_q("time", "--start"), default=0.1, help="default 0.1s")
        elif name == "staircase":
            p.add_argument("--step-height", type=_q("length", "--step-height"), default=10e-9, help="default 10nm")
            p.add_argument("--dwell", type=_q("time", "--dwell"), default=0.2, help="default 0.2s")
            p.add_argument("--steps", type=int, default=5, help="steps up (then as many down), default 5")
        elif name == "random":
            p.add_argument("--amplitude", type=_q("length", "--amplitude"), default=1e-3, help="peak, default 1mm")
            p.add_argument("--bandwidth", type=_q("frequency", "--bandwidth"), default=2.0, help="default 2Hz")
            p.add_argument("--path-seed", type=int, default=0, help="seed of the path (default 0)")
        elif name == "file":
            p.add_argument("path", help="CSV file with header time_s,position_m")
    run.set_defaults(func=_cmd_run)

    from twin.studies.experiments import EXPERIMENTS
    exp = sub.add_parser("experiment", help="run one of the paper's experiments")
    exp.add_argument("name", choices=sorted(EXPERIMENTS))
    exp.add_argument("--quick", action="store_true", help="shorter runs (same physics)")
    exp.add_argument("--workers", type=int, default=None, help="parallel processes (default: one per core)")
    _add_common(exp)
    _add_rerun(exp)
    exp.set_defaults(func=_cmd_experiment)

    des = sub.add_parser("design", help="the design equations of Sec. 2.1-2.3 next to the paper's values")
    des.add_argument("--json", action="store_true")
    des.set_defaults(func=_cmd_design)

    rep = sub.add_parser("reproduce", help="run every experiment and write report.md, results.json and figures")
    rep.add_argument("--out", metavar="DIR", help="output folder (default out/quick or out/full)")
    rep.add_argument("--quick", action="store_true", help="shorter runs: about 2 minutes on 2 cores")
    rep.add_argument("--workers", type=int, default=None, help="parallel processes (default: one per core)")
    _add_common(rep)
    _add_rerun(rep)
    rep.set_defaults(func=_cmd_reproduce)

    view = sub.add_parser("view", help="open a saved recording (.rrd) in the Rerun viewer",
                          description="Open FILE.rrd (written with --save) in the native Rerun viewer, or with --web "
                                      "serve it on 127.0.0.1 to a browser: prints the URL, serves until Ctrl-C.")
    view.add_argument("file", metavar="FILE.rrd", help="recording written by --save")
    view.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 and print its URL")
    view.add_argument("--web-port", type=int, default=None, help="the web page's port (default: a free one)")
    view.add_argument("--grpc-port", type=int, default=None, help="the recording proxy's port (default: a free one)")
    view.set_defaults(func=_cmd_view)

    cal = sub.add_parser("calibrate", help="re-run the one global calibration of the unknowns (minutes)",
                         description="Calibrate the derivative filter N, the force-constant asymmetry and the "
                                     "noise levels d3, d5 on the paper's visible data (docs/design.md, "
                                     "Calibration protocol).")
    cal.add_argument("--out", metavar="DIR", help="write the calibration files here (default: the data folder)")
    cal.set_defaults(func=_cmd_calibrate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        args.func(args)
    except ConfigError as exc:
        print(f"twin: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("twin: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
