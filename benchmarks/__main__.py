"""Benchmarks: the closed loop's speed as ratios against raw MuJoCo stepping of the same model, same run.

(a) raw: ``models/stage.xml`` at the twin's physics timestep, the coil switched to a fixed gain (no callback),
    stepped in chunks of 10 steps (one controller sample) with a constant control; the full shipped model
    (meshes and all), as the issue defines it; ``lean_over_full_step``: the same stepping of the lean model
    runs are stepped on (``Twin.stepping_model``) over the full one; ``loop_over_raw_untimed``: (b) over the same
    raw stepping with MuJoCo's profiler clock stopped as a run stops it (``twin.plant.timers``: the bindings'
    default clock is read about a hundred times a sample), the engine's limit with nothing the twin does not use;
(b) loop: the full closed loop, electronic coil on, no Rerun (1 Hz, 0.5 mm sine);
(c) rerun: the same, streamed to an .rrd file; ``rerun_fixed_ms`` and ``rerun_us_per_sample``: (c) - (b) split
    into what a recording costs once (its file sink, the static logs, the meshes, the final flush) and what each
    sample adds, from the same timings at ``SHORT_S`` and ``SIM_S``;
(d) sweep: 8 closed-loop runs of the same length on 1 worker and on 2 workers;
(e) memory: peak resident memory of a 60 s run with its full trace, in a fresh process;
(f) ilc_trial_over_pid: one ILC trial (its learning update included) over one PID run of the same length;
(g) dask_over_pool: the 8-run sweep of (d) on a running 2-worker Dask ``LocalCluster`` (loopback, one thread per
    worker; started before the timing, as a cluster is running before a study is sent) over the 2-worker pool;
(h) monte_carlo_runs_per_minute: a Monte Carlo study of 3 s runs (the default tolerances) on 2 workers;
    ``monte_carlo_over_raw``: its wall time per simulated second per worker over (a)'s raw stepping per
    simulated second (1 would be a pool that costs nothing beyond MuJoCo); ``monte_carlo_peak_pss_mb``: the
    peak proportional set size (Linux PSS: shared pages split among their sharers) of this process and all
    its descendants during the study, sampled every 50 ms (the figure a 2-worker study costs a machine);
(i) loop_parts_us_per_sample: where (b)'s time goes, one run with a timer around each part (the timers' own
    cost, about 1 us per sample, lands in the parts): the physics (MuJoCo's steps of the lean model with the
    Lorentz callback), the rest of ``StageHardware.advance`` (electronics, drive lag, wires, events), the
    controller's ``step`` and the loop itself (encoder read, trace, checks).
(a), (b) and (c) are timed in turn in each of ``--repeat`` rounds; each ratio is the median of the rounds'
ratios, each time the median of the rounds. Ratios are what compare across machines; absolute
times vary with the machine and its load. ``--json`` prints one JSON object; ``--compare BASELINE.json`` (a
former ``--json`` output) also prints each key's change against it, so that a change that slows the loop is
seen before it lands.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time

import mujoco

SIM_S = 5.0  # s simulated per timing: long enough that a run's fixed costs do not dominate
SHORT_S = 0.5  # s simulated by the short run that separates the stream's fixed cost from its cost per sample


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def raw_untimed(twin, sim_s: float) -> None:
    from twin.plant.timers import profiler_timers_stopped
    with profiler_timers_stopped():
        raw_stepping(twin, sim_s)


def raw_stepping(twin, sim_s: float, model: mujoco.MjModel | None = None) -> None:
    model = copy.copy(twin.model if model is None else model)
    model.actuator_gaintype[:] = mujoco.mjtGain.mjGAIN_FIXED
    model.actuator_gainprm[:, 0] = 13.5
    data = mujoco.MjData(model)
    data.ctrl[:] = 0.05
    substeps = int(round(twin.params.control.sample_time_s / model.opt.timestep))
    for _ in range(int(round(sim_s / twin.params.control.sample_time_s))):
        mujoco.mj_step(model, data, substeps)


def closed_loop(twin, sim_s: float, observers=()) -> None:
    from twin import Sine
    twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=sim_s, observers=observers)


def ilc_trial(twin, sim_s: float) -> None:
    from twin import Sine
    twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=sim_s, controller="ilc", iterations=1)


def with_rerun(twin, sim_s: float) -> None:
    import rerun as rr
    from twin.viz.streaming import RerunStream
    with tempfile.TemporaryDirectory() as tmp:
        rec = rr.RecordingStream("twin_bench")
        rec.save(os.path.join(tmp, "bench.rrd"))
        stream = RerunStream(rec, name="bench", model=twin.model)
        closed_loop(twin, sim_s, (stream,))
        rec.flush()
        rec.disconnect()


def sweep_time(workers: int, executor=None) -> float:
    from twin import Sine
    from twin.sim.scenario import Scenario
    from twin.sim.sweep import sweep
    configs = [Scenario(Sine(amplitude=0.5e-3, frequency=1.0), SIM_S, gain_A=a, transient_s=0.0)
               for a in (1, 2.2, 4.7, 10, 27, 47, 68, 100)]
    t0 = time.perf_counter()
    outcomes = sweep(configs, workers=workers, executor=executor)
    elapsed = time.perf_counter() - t0
    assert all(o.ok for o in outcomes), [o.error for o in outcomes if not o.ok]
    return elapsed


def monte_carlo_rate(runs: int) -> tuple[float, float, float]:
    """(runs per minute, wall seconds per simulated second per worker, peak PSS MB) of a Monte Carlo study of
    ``runs`` 3 s runs on 2 workers."""
    from twin.experiments.catalog import Context
    from twin.experiments.monte_carlo import EXPERIMENT as monte_carlo
    from twin.studies.compare import trajectory_for
    _, duration_s, _ = trajectory_for("sine", None)
    with PeakPss() as pss:
        t0 = time.perf_counter()
        result = monte_carlo(Context(workers=2), runs=runs)
        elapsed = time.perf_counter() - t0
    assert result.data["runs"] == runs
    return 60.0 * runs / elapsed, elapsed / (runs * duration_s / 2), pss.peak_mb


def _pss_kb(pid: int) -> int:
    """Pss of one process (kB) from /proc/PID/smaps_rollup; 0 once it has gone."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("Pss:"))
    except (OSError, StopIteration):
        return 0


def _descendants(pid: int) -> list[int]:
    """``pid``'s children, grandchildren, ... (the pool's workers, their resource trackers)."""
    found, todo = [], [pid]
    while todo:
        parent = todo.pop()
        try:
            with open(f"/proc/{parent}/task/{parent}/children") as f:
                kids = [int(c) for c in f.read().split()]
        except OSError:
            kids = []
        found += kids
        todo += kids
    return found


class PeakPss:
    """The peak summed PSS (MB) of this process and its descendants while the block runs, sampled in a thread."""

    PERIOD_S = 0.05

    def __enter__(self) -> "PeakPss":
        self.peak_mb = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self) -> None:
        me = os.getpid()
        while True:
            total_kb = sum(_pss_kb(p) for p in [me, *_descendants(me)])
            self.peak_mb = max(self.peak_mb, total_kb / 1024.0)
            if self._stop.wait(self.PERIOD_S):
                return

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def dask_ratios(repeat: int) -> list[float]:
    """(d)'s 2-worker sweep on a LocalCluster over the same on the process pool, interleaved."""
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        executor = client.get_executor(pure=False)
        return [sweep_time(2, executor) / sweep_time(2) for _ in range(repeat)]


def loop_parts(twin, sim_s: float) -> dict[str, float]:
    """(i): microseconds per sample of each part of one closed-loop run, timed in place."""
    from controllers.stage_controller import StageController
    from twin.hardware.stage_hardware import StageHardware
    spent = {"physics": 0.0, "advance": 0.0, "controller": 0.0}
    originals = [(StageController, "step", "controller"), (StageHardware, "advance", "advance"),
                 (mujoco, "mj_step", "physics")]

    def timed(fn, part):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            spent[part] += time.perf_counter() - t0
            return out
        return wrapper

    saved = [getattr(owner, name) for owner, name, _ in originals]
    try:
        for (owner, name, part), fn in zip(originals, saved):
            setattr(owner, name, timed(fn, part))
        total = _median_time(lambda: closed_loop(twin, sim_s), 1)
    finally:
        for (owner, name, _), fn in zip(originals, saved):
            setattr(owner, name, fn)
    us = 1e6 / round(sim_s / twin.params.control.sample_time_s)
    return {"physics": spent["physics"] * us, "electronics": (spent["advance"] - spent["physics"]) * us,
            "controller": spent["controller"] * us,
            "loop": (total - spent["advance"] - spent["controller"]) * us}


# VmHWM, not ru_maxrss: Linux carries ru_maxrss across exec, so a child would report the parent's peak
MEMORY_SNIPPET = """
from twin import Twin, Sine
r = Twin().run(Sine(amplitude=0.5e-3, frequency=1.0), duration=60.0)
assert len(r.trace) == 60000
hwm = next(line for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print(int(hwm.split()[1]) / 1024.0)
"""


def peak_memory_mb() -> float:
    out = subprocess.run([sys.executable, "-c", MEMORY_SNIPPET], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def stepping_keys(twin, repeat: int) -> dict[str, float]:
    """(a), (b), (c) timed in turn in each of ``repeat`` rounds, and their keys: each ratio the median of the
    rounds' ratios, each time the median of the rounds."""
    raws, untimed, loops, reruns, leans, extra_short, extra_long = [], [], [], [], [], [], []
    for _ in range(repeat):  # interleaved, so that the machine's load affects (a), (b), (c) alike
        raws.append(_median_time(lambda: raw_stepping(twin, SIM_S), 1))
        untimed.append(_median_time(lambda: raw_untimed(twin, SIM_S), 1))
        leans.append(_median_time(lambda: raw_stepping(twin, SIM_S, twin.stepping_model), 1))
        loops.append(_median_time(lambda: closed_loop(twin, SIM_S), 1))
        reruns.append(_median_time(lambda: with_rerun(twin, SIM_S), 1))
        extra_long.append(reruns[-1] - loops[-1])
        extra_short.append(_median_time(lambda: with_rerun(twin, SHORT_S), 1)
                           - _median_time(lambda: closed_loop(twin, SHORT_S), 1))
    raw, loop, rerun = statistics.median(raws), statistics.median(loops), statistics.median(reruns)
    loop_over_raw = statistics.median(b / a for a, b in zip(raws, loops))
    loop_over_untimed = statistics.median(b / a for a, b in zip(untimed, loops))
    rerun_over_loop = statistics.median(c / b for b, c in zip(loops, reruns))
    lean_over_full = statistics.median(b / a for a, b in zip(raws, leans))
    samples = round((SIM_S - SHORT_S) / twin.params.control.sample_time_s)
    rerun_per_sample = statistics.median(b - a for a, b in zip(extra_short, extra_long)) / samples
    rerun_fixed = statistics.median(extra_long) - rerun_per_sample * round(SIM_S / twin.params.control.sample_time_s)
    us_per_sim_ms = 1e6 / (SIM_S * 1e3)
    return {
        "raw_us_per_sim_ms": raw * us_per_sim_ms,
        "raw_untimed_us_per_sim_ms": statistics.median(untimed) * us_per_sim_ms,
        "us_per_sim_ms": loop * us_per_sim_ms,
        "rerun_us_per_sim_ms": rerun * us_per_sim_ms,
        "realtime_factor": SIM_S / loop,
        "loop_over_raw": loop_over_raw,
        "loop_over_raw_untimed": loop_over_untimed,
        "lean_over_full_step": lean_over_full,
        "rerun_over_loop": rerun_over_loop,
        "rerun_fixed_ms": rerun_fixed * 1e3,
        "rerun_us_per_sample": rerun_per_sample * 1e6,
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeat", type=int, default=5, help="repetitions per timing (median), default 5")
    parser.add_argument("--mc-runs", type=int, default=40, help="runs of the timed Monte Carlo study, default 40")
    parser.add_argument("--compare", metavar="BASELINE.json", help="a former --json output: print each key's change")
    args = parser.parse_args()
    baseline = None
    if args.compare:
        with open(args.compare) as f:
            baseline = json.load(f)
    from twin import Twin
    twin = Twin()
    closed_loop(twin, 0.2)  # warm-up: imports, the compiled callback, caches
    ilc_trial(twin, 1.0)
    with_rerun(twin, 0.2)
    stepping = stepping_keys(twin, args.repeat)
    pairs = [(sweep_time(1), sweep_time(2)) for _ in range(args.repeat)]  # interleaved like (a)-(c)
    sweep1, sweep2 = statistics.median(p[0] for p in pairs), statistics.median(p[1] for p in pairs)
    speedup = statistics.median(p[0] / p[1] for p in pairs)
    ilc_ratios = []  # one ILC trial (learning update included) against one PID run of the same length
    for _ in range(args.repeat):
        pid_s = _median_time(lambda: closed_loop(twin, SIM_S), 1)
        ilc_s = _median_time(lambda: ilc_trial(twin, SIM_S), 1)
        ilc_ratios.append(ilc_s / pid_s)
    parts = loop_parts(twin, SIM_S)
    memory = peak_memory_mb()
    dask_over_pool = statistics.median(dask_ratios(args.repeat))
    studies = [monte_carlo_rate(args.mc_runs) for _ in range(max(1, args.repeat // 2))]
    mc_rate = statistics.median(s[0] for s in studies)
    raw_per_sim_s = stepping["raw_us_per_sim_ms"] * 1e-3  # s per simulated s
    result = {
        "cores": os.cpu_count(),
        **stepping,
        "sweep_1_worker_s": sweep1,
        "sweep_2_workers_s": sweep2,
        "sweep_speedup_2_workers": speedup,
        "peak_memory_mb": memory,
        "ilc_trial_over_pid": statistics.median(ilc_ratios),
        "dask_over_pool": dask_over_pool,
        "monte_carlo_runs_per_minute": mc_rate,
        "monte_carlo_runs": args.mc_runs,
        "monte_carlo_over_raw": statistics.median(s[1] for s in studies) / raw_per_sim_s,
        "monte_carlo_peak_pss_mb": max(s[2] for s in studies),
        "loop_parts_us_per_sample": parts,
        "repeat": args.repeat,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print_table(result)
    if baseline is not None:
        print_comparison(baseline, result, sys.stdout if not args.json else sys.stderr)


TARGETS = {"loop_over_raw": "<= 1.2", "rerun_over_loop": "<= 1.05", "sweep_speedup_2_workers": ">= 1.9",
           "monte_carlo_over_raw": "<= 1.4", "monte_carlo_peak_pss_mb": "<= 400", "peak_memory_mb": "<= 100",
           "ilc_trial_over_pid": "<= 1.1", "dask_over_pool": "<= 1.15", "lean_over_full_step": "<= 0.8"}


def print_table(result: dict) -> None:
    """The short table ``make bench`` prints: the issue's ratios with their targets, then where a sample goes."""
    rows = [("raw MuJoCo stepping", f"{result['raw_us_per_sim_ms']:.1f} us per simulated ms"),
            ("  the same, profiler clock stopped", f"{result['raw_untimed_us_per_sim_ms']:.1f} us per simulated ms"),
            ("closed loop, e-coil on", f"{result['us_per_sim_ms']:.1f} us per simulated ms, "
                                       f"real-time factor {result['realtime_factor']:.1f}")]
    rows += [(key, f"{result[key]:.2f}   (target {target})") for key, target in TARGETS.items() if key in result]
    rows += [("loop_over_raw_untimed", f"{result['loop_over_raw_untimed']:.2f}   (against raw stepping with the "
                                       "profiler clock stopped too)")]
    rows += [("the stream's cost", f"{result['rerun_fixed_ms']:.1f} ms a recording + "
                                   f"{result['rerun_us_per_sample']:.2f} us a sample"),
             ("Monte Carlo, 3 s runs, 2 workers", f"{result['monte_carlo_runs_per_minute']:.0f} runs per minute"),
             ("one sample of the loop, us", ", ".join(f"{k} {v:.1f}"
                                                      for k, v in result["loop_parts_us_per_sample"].items()))]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:{width}s}  {value}")


def _flat(result: dict, prefix: str = "") -> dict[str, float]:
    out = {}
    for key, value in result.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[prefix + key] = float(value)
    return out


def print_comparison(baseline: dict, result: dict, out) -> None:
    """Each numeric key's baseline, new value and relative change; keys only one side has are named."""
    old, new = _flat(baseline), _flat(result)
    width = max(len(k) for k in {*old, *new})
    print(f"{'key':{width}s}  {'baseline':>12s}  {'now':>12s}  change", file=out)
    for key in sorted({*old, *new}):
        if key not in old or key not in new:
            print(f"{key:{width}s}  {'only ' + ('now' if key in new else 'in the baseline')}", file=out)
            continue
        a, b = old[key], new[key]
        change = f"{(b - a) / abs(a) * 100:+.1f} %" if a else ("=" if b == a else "new from 0")
        print(f"{key:{width}s}  {a:12.4g}  {b:12.4g}  {change}", file=out)


if __name__ == "__main__":
    main()
