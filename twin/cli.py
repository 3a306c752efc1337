"""Command-line interface: ``twin`` (also ``python -m twin``). Run ``twin --help`` for the commands.

The CLI only parses and reports: the experiments' subcommand, options and refusals come from the catalog
(``twin.experiments``), the trajectories' options from their dataclass fields (``twin.sim.trajectories.option``),
and every domain check lives in the API it calls. Results go to stdout (``--json``: one JSON object), or to
stderr when ``--stdout`` sends a recording there; progress and logs go to stderr. A user mistake (bad value,
missing file, unwritable output, unstable gains) prints one line ``twin: error: ...`` and exits with status 2,
without a traceback, before the run wherever it can be known then.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
from typing import Any, Sequence

from controllers.errors import ConfigError
from twin.cli_types import fault as _fault, gain as _gain, quantity as _q, typed as _typed, whole as _whole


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


SEED_HELP = ("seed of {what} (default 0); it matters only once something is random: every noise level "
             "(disturbances.d1-d7.level, environment.floor_accel_rms_m_per_s2), dac.dnl_lsb and "
             "summing.resistor_tolerance are 0 by default, so set one, e.g. {example}")


def _add_seed(p: argparse.ArgumentParser, what: str, more: str = "",
              example: str = "--set disturbances.d5.level=1e-4") -> None:
    p.add_argument("--seed", type=_whole("--seed", 0), default=0,
                   help=SEED_HELP.format(what=what, example=example) + more)


def _add_kp(p: argparse.ArgumentParser, more: str = "") -> None:
    from twin.params import Control
    p.add_argument("--kp", type=_gain("--kp"), default=None,
                   help=f"PID Kp (default {Control().kp:g}, the parameter set's; the paper used 125 at 5 Hz, 175 at "
                        f"10 Hz){more}")


def _add_workers(p: argparse.ArgumentParser, scheduler: bool = True) -> None:
    p.add_argument("--workers", type=_whole("--workers", 1), default=None, help="parallel processes (default: one per core)")
    if scheduler:
        p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="send the runs to a running Dask scheduler, e.g. tcp://HOST:8786 (pip install "
                            "'stage-twin[cluster]'; workers need the package too)")


def _add_rerun(p: argparse.ArgumentParser) -> None:
    from twin.viz.streaming import add_rerun_args
    add_rerun_args(p)


def _add_folder_outputs(p: argparse.ArgumentParser, out_help: str) -> None:
    p.add_argument("--out", metavar="DIR", help=out_help)
    p.add_argument("--svg", action="store_true", help="figures as SVG too (PNG always)")


RUN_KINDS = {
    "open-loop": "a constant coil current, no feedback",
    "sine": "r = offset + amplitude sin(2 pi f t)",
    "step": "a step made a ramp (Sec. 4.3: 5 mm at 0.0625 m/s)",
    "staircase": "steps up then down (Sec. 4.4)",
    "random": "a seeded band-limited random path (Sec. 4.5)",
    "file": "a reference from a CSV file with columns time_s,position_m",
    "scenario": "a whole run (trajectory, duration, gains, seed, parameters) from a TOML file",
}


def _add_trajectory_fields(p: argparse.ArgumentParser, kind: str) -> None:
    """A trajectory's own options, from the fields its dataclass marks with ``trajectories.option``."""
    from twin.sim.scenario import TRAJECTORIES
    if kind == "file":
        p.add_argument("path", help="CSV file with header time_s,position_m")
        return
    for f in dataclasses.fields(TRAJECTORIES[kind]):
        if f.metadata:
            flag = f.metadata["flag"] or "--" + f.name.replace("_", "-")
            p.add_argument(flag, dest=f"traj_{f.name}", metavar=flag[2:].upper().replace("-", "_"), type=_typed(f.metadata["dimension"], flag, f.metadata["low"]),
                           default=f.default, help=f.metadata["help"])


def _add_controller(p: argparse.ArgumentParser) -> None:
    from twin.hardware.faults import FAULT_KINDS
    from twin.params import Control
    paper = Control()
    p.add_argument("--no-ecoil", dest="ecoil", action="store_false", help="coil only (no electronic coil)")
    _add_kp(p)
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
                        "encoder-glitch@1.5s=50, supply-sag@1s=8V; kinds: " + ", ".join(FAULT_KINDS))
    p.add_argument("--safety", action=argparse.BooleanOptionalAction, default=None,
                   help="the controller's safety layer (default: on when a --fault is given)")
    p.add_argument("--ramp-in", type=_q("time", "--ramp-in"), default=0.0,
                   help="blend the reference in from rest over this time (quintic, jerk-limited), e.g. 0.2s; "
                        "needed for references starting more than 1 mm away from 0 (default 0: none; a "
                        "negative time is refused)")


def _add_run(sub, commands) -> None:
    run = sub.add_parser("run", help="run the stage: open loop or a closed-loop trajectory")
    kinds = run.add_subparsers(dest="trajectory", required=True)
    for name, help_text in RUN_KINDS.items():
        p = kinds.add_parser(name, help=help_text, description=help_text)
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
        p.add_argument("--duration", type=_q("time", "--duration"), default=None if name == "file" else 3.0,
                       help="run length (default: the file's length)" if name == "file" else "run length (default 3s)")
        _add_seed(p, "the run's noise")
        if name == "open-loop":
            p.add_argument("--current", type=_q("current", "--current"), required=True, help="coil current, e.g. 0.1A")
            continue
        _add_controller(p)
        _add_trajectory_fields(p, name)
    run.set_defaults(func=commands.cmd_run)


def _add_experiment(sub, commands) -> None:
    from twin.experiments.catalog import catalog, listed
    experiments = catalog()
    fixing = [n for n in listed() if "control.kp" in experiments[n].fixed]
    exp = sub.add_parser("experiment", help="run one of the paper's experiments ('twin experiment --list')")
    exp.add_argument("name", nargs="?", choices=listed(), help="the experiment (see --list)")
    exp.add_argument("--list", action="store_true", help="one line per experiment (--json: one object, name: "
                     "description), then exit")
    exp.add_argument("--quick", action="store_true", help="shorter runs (same physics)")
    _add_seed(exp, "every run's noise", "; monte-carlo and sensitivity draw their stages with it too, so there it "
              "always matters")
    _add_kp(exp, f"; of every closed-loop run where the experiment lets Kp vary: {', '.join(fixing)} refuse it")
    _add_folder_outputs(exp, "also write NAME.json, NAME.md and the figures to DIR")
    _add_workers(exp)
    group = exp.add_argument_group("options of single experiments (each says which)")
    declared: set[str] = set()
    for experiment in experiments.values():
        for o in experiment.options:
            if o.cli_flag in declared:
                continue
            declared.add(o.cli_flag)
            if o.kind == "flag":
                group.add_argument(o.cli_flag, dest=o.name, action="store_true", help=o.help)
            elif o.kind == "choice":
                group.add_argument(o.cli_flag, dest=o.name, choices=o.choices, default=None, help=o.help)
            elif o.kind == "names":
                group.add_argument(o.cli_flag, dest=o.name, action="append", default=None, help=o.help)
            elif o.kind == "path":
                group.add_argument(o.cli_flag, dest=o.name, metavar="FILE", default=None, help=o.help)
            else:
                kind = "count" if o.kind == "count" else o.kind
                group.add_argument(o.cli_flag, dest=o.name, type=_typed(kind, o.cli_flag, o.low) if kind != "count"
                                   else int, default=None, help=o.help)
    _add_common(exp)
    _add_rerun(exp)
    exp.set_defaults(func=commands.cmd_experiment)


def _add_tools(sub, commands) -> None:
    """The commands beside run and experiment: model, assets, analyze, design, reproduce."""
    model = sub.add_parser("model", help="the MJCF model: modal frequencies, parameters and provenance, coil force")
    model.add_argument("what", choices=["modes", "info", "force"])
    model.add_argument("--out", metavar="FIG", help="force: also draw F(x, i) to FIG (.png or .svg)")
    model.add_argument("--position", action="append", type=_q("length", "--position"), metavar="X",
                       help="force: a head position (repeatable; default 21 over the stroke)")
    model.add_argument("--current", action="append", type=_q("current", "--current"), metavar="I",
                       help="force: a coil current (repeatable; default +-1 mA to +-3 A)")
    _add_common(model)
    model.set_defaults(func=commands.cmd_model)
    assets = sub.add_parser("assets", help="generate the stage's meshes with trimesh")
    assets.add_argument("what", choices=["build"])
    assets.set_defaults(func=commands.cmd_assets)
    ana = sub.add_parser("analyze", help="measure the loop on the twin: L, S, T and margins (beyond the paper)")
    ana.add_argument("what", choices=["loop"])
    _add_kp(ana)
    ana.add_argument("--no-ecoil", dest="ecoil", action="store_false", help="coil only")
    ana.add_argument("--quick", action="store_true", help="10 excitation periods instead of 30")
    ana.add_argument("--out", metavar="DIR", help="write loop.json and loop.png (Bode and Nyquist) here")
    _add_common(ana)
    ana.set_defaults(func=commands.cmd_analyze)
    des = sub.add_parser("design", help="the design equations of Sec. 2.1-2.3 next to the paper's values")
    des.add_argument("--json", action="store_true", help="print one JSON object on stdout: each quantity's twin "
                     "value, the paper's, its unit and a note")
    des.set_defaults(func=commands.cmd_design)
    rep = sub.add_parser("reproduce", help="run every experiment and write report.md, results.json and figures")
    rep.add_argument("--quick", action="store_true",
                     help="shorter runs: about 22 s on 2 cores, against about 3 minutes for the full run (21.9 s "
                          "measured 2026-12-17, 176 s 2026-12-18, on an idle 2-vCPU machine)")
    rep.add_argument("--design", action="store_true",
                     help="add the design-claim studies (dac2-bits, single-dac, drive-deadband, micro-coil, "
                          "coil-heating), left out by default to keep the report affordable: they "
                          "add about 1.5 minutes with --quick and 2 minutes at full length (the full report 290 s "
                          "with them against 176 s without, measured 2026-12-18 on 2 cores)")
    _add_folder_outputs(rep, "output folder (default out/quick or out/full), replaced when the new report is "
                             "complete; meanwhile it is built in DIR.partial")
    _add_workers(rep)
    _add_seed(rep, "every run's noise")
    from twin.report.intervals import DEFAULT_DRAWS, help_text
    rep.add_argument("--uncertainty", action="store_true", help=help_text())
    rep.add_argument("--draws", type=int, default=None, metavar="N",
                     help=f"draws for --uncertainty (default {DEFAULT_DRAWS})")
    _add_common(rep)
    _add_rerun(rep)
    rep.set_defaults(func=commands.cmd_reproduce)


def _add_files(sub, commands) -> None:
    """The commands on files and parameter sets: compare, plot, view, calibrate."""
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
    _add_kp(cmp)
    _add_workers(cmp, scheduler=False)
    cmp.add_argument("--out", metavar="DIR", default="out/compare", help="output folder (default out/compare)")
    cmp.add_argument("--svg", action="store_true", help="the figure as SVG too")
    _add_output(cmp)
    cmp.set_defaults(func=commands.cmd_compare)
    plot = sub.add_parser("plot", help="plot a saved trace: position, error, current and DAC codes",
                          description="Plot a trace written by 'twin run ... --save-trace FILE' (.npz, .csv or "
                                      ".parquet): position, tracking error (with the metrics window at its own "
                                      "scale), coil current and DAC codes, captioned with the run's settings.")
    plot.add_argument("trace", metavar="RUN", help="trace file (.npz, .csv or .parquet)")
    plot.add_argument("--out", metavar="FIG", help="figure file, .png or .svg (default: RUN with .png)")
    plot.add_argument("--show", action="store_true", help="draw on screen (needs a display) instead of writing a "
                      "file; with --out, write FIG too")
    plot.add_argument("--json", action="store_true", help="print the figure's path as JSON (when one is written)")
    plot.set_defaults(func=commands.cmd_plot)
    view = sub.add_parser("view", help="open a saved recording (.rrd) in the Rerun viewer",
                          description="Open FILE.rrd (written with --save) in the native Rerun viewer, or with --web "
                                      "serve it on 127.0.0.1 to a browser: prints the URL, serves until Ctrl-C.")
    view.add_argument("file", metavar="FILE.rrd", help="recording written by --save")
    view.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 and print its URL")
    view.add_argument("--web-port", type=int, default=None, help="the web page's port (default: a free one)")
    view.add_argument("--grpc-port", type=int, default=None, help="the recording proxy's port (default: a free one)")
    view.set_defaults(func=commands.cmd_view)
    cal = sub.add_parser("calibrate", help="re-run the one global calibration of the unknowns (minutes)",
                         description=CALIBRATE_HELP)
    cal.add_argument("--out", metavar="DIR", help="write the calibration files here (default: the data folder)")
    cal.add_argument("--uncertainty-only", action="store_true",
                     help="only (re-)estimate the calibrated unknowns' uncertainty on calibration.json's values and "
                          "store it there: 108 quick fit-set evaluations (7 for the Laplace's Jacobian, 5 for the "
                          "derivative filter's profile, 96 for the quadratic surrogate whose posterior the draws "
                          "use), about 3.5 s each on 2 cores, 5-6 min, measured 2026-12-18; a full calibrate ends "
                          "with it")
    cal.add_argument("--check-uncertainty", type=int, metavar="R", default=None,
                     help="only check the stored uncertainty by simulation: R synthetic stages drawn from it, their "
                          "fit set generated by the twin (one quick fit-set evaluation each, about 3.5 s on 2 "
                          "cores) plus a misfit, the surrogate's posterior sampled again for each; prints the "
                          "share of true values inside their 90 %% intervals against the expected 0.90 "
                          "(docs/design.md, Calibration protocol)")
    cal.set_defaults(func=commands.cmd_calibrate)
    export = sub.add_parser("export", help="the stage behind its DAQ card for other tools: an FMI 2.0 co-simulation "
                            "FMU (pip install 'stage-twin[fmu]')",
                            description="Write the stage (plant, electronics, encoder; faults off) as an FMI 2.0 "
                                        "co-simulation FMU: inputs dac1_code, dac2_code, output encoder_count, steps "
                                        "of 1 ms; the parameter set (--params, --set) becomes its defaults. The FMU "
                                        "runs in this Python environment (README: Use the twin from another tool).")
    export.add_argument("what", choices=["fmu"])
    export.add_argument("--out", metavar="FILE.fmu", default="stage.fmu", help="the FMU file (default stage.fmu)")
    _add_seed(export, "the FMU's noise (the start value of its seed parameter)")
    _add_common(export)
    export.set_defaults(func=commands.cmd_export)


CALIBRATE_HELP = ("Calibrate, once and globally, what the paper leaves open: the wires' stiffness and the plant's "
                  "damping (on the identification's k and c), the force table's push/pull asymmetry (on the "
                  "ablation), the derivative filter N and the wires' hysteresis (a grid on Table 1's 1 Hz coil-only "
                  "rows, the resolution, the ablation and the identification), the asymmetry's knee current (the "
                  "largest that keeps the e-coil's 10 nm resolution), the floor's vibration through the isolation "
                  "table (the quietest level the full-length fit set cannot tell from the best); then measure the "
                  "validation set "
                  "(Table 1's 5 and 10 Hz coil-only rows, the step band), and the unknowns' uncertainty (the "
                  "posterior of a quadratic surrogate of the quick fit set, stored in calibration.json). Writes "
                  "force_constant.csv, calibrated.toml and calibration.json; about 24 minutes on 2 cores: 19 for "
                  "the calibration, 5 for the uncertainty "
                  "(measured 2026-12-18; docs/design.md, Calibration protocol).")


def build_parser() -> argparse.ArgumentParser:
    from twin import commands
    from twin.version import __version__
    parser = _Parser(prog="twin", description="Digital twin of a Lorentz-force nanopositioning "
                                              "stage with an electronic coil (MuJoCo physics).")
    parser.add_argument("--version", action="version", version=f"twin {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_tools(sub, commands)
    _add_run(sub, commands)
    _add_experiment(sub, commands)
    _add_files(sub, commands)
    return parser


def _quiet_rerun_sdk() -> None:
    """Import the Rerun SDK with its Rust log lines off, unless RUST_LOG is the user's: its WARN/ERROR lines
    (ANSI-coloured, e.g. "re_sdk::recording_stream: Failed to flush previous sink: gRPC ...") would reach the
    user's stderr, where a command says what went wrong with a recording in one plain line of its own
    (``twin.viz.streaming``: "twin: warning: the recording did not reach every sink: ..."). The Rust logger takes
    its level once, at the import; RUST_LOG is then put back, so that the rerun viewer or server a command
    starts logs as it would."""
    if "RUST_LOG" in os.environ or "rerun" in sys.modules:
        return
    os.environ["RUST_LOG"] = "off"
    try:
        import rerun  # noqa: F401  (every command's parser imports it anyway: the Rerun flags)
    finally:
        del os.environ["RUST_LOG"]


def main(argv: Sequence[str] | None = None) -> int:
    _quiet_rerun_sdk()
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
