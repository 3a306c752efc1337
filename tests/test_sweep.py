"""The fast path equals the straightforward one; sweeps in parallel equal the serial sweep."""
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields

import mujoco
import numpy as np
import pytest

from twin import RunDiverged, Sine, Staircase, Twin
from twin.plant.coil_current import coil_current_installed, compiled_coil_current
from twin.sim.scenario import Scenario
from twin.sim.sweep import sweep


def _same_trace(a, b) -> bool:
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))


def test_compiled_callback_run_is_bit_identical_to_the_python_callback_run(twin):
    ref = Twin(compiled=False).run(Sine(amplitude=2.5e-3, frequency=1.0), duration=0.5, transient_s=0.0)
    fast = twin.run(Sine(amplitude=2.5e-3, frequency=1.0), duration=0.5, transient_s=0.0)
    assert _same_trace(ref.trace, fast.trace)


def _run_counting_steps(twin, compiled: bool, monkeypatch, **choices):
    """A run with the coil current set by the C callback (``compiled``) or from Python, and its mj_step calls."""
    calls = []
    step = mujoco.mj_step

    def counted(model, data, nstep=1):
        calls.append(nstep)
        step(model, data, nstep)

    with monkeypatch.context() as patch, coil_current_installed(compiled=compiled):  # the outermost block decides
        patch.setattr(mujoco, "mj_step", counted)
        return twin.run(Sine(amplitude=0.5e-3, frequency=5.0), **choices), calls


SHORT_RUNS = {  # e-coil on in each
    "default step": ({}, {}),
    "2e-5 s step": ({"mechanics.physics_timestep_s": 2e-5}, {}),
    "faults, d5, wires, safety": ({"disturbances.d5.level": 1e-4},
                                  {"faults": ("wire-snag@0.05s:0.05s=5mN", "dac2-stuck@0.12s", "coil-open@0.16s")}),
}


@pytest.mark.parametrize("case", SHORT_RUNS)
def test_c_coil_current_run_is_bit_identical_to_the_python_stepped_run(twin, monkeypatch, case):
    """One mj_step per sample with coil_current.c setting each step's current equals, to the last bit, the run
    that sets DriveLag's currents from Python step by step: traces, events, faults and the safety trip."""
    if compiled_coil_current() is None:
        pytest.skip("no C compiler: the twin sets the coil current from Python")
    overrides, choices = SHORT_RUNS[case]
    tw = twin.with_overrides(**overrides)
    lag = tw.hardware().drive_lag
    (ref, ref_calls), (fast, fast_calls) = (_run_counting_steps(tw, compiled, monkeypatch, duration=0.2, seed=4,
                                                                ecoil=True, transient_s=0.0, **choices)
                                            for compiled in (False, True))
    assert fast_calls == [lag.substeps] * 200  # one call per sample: the C callback set the currents
    assert len(ref_calls) == 200 * (lag.settled_after + 1)  # the settling steps one at a time, then the rest
    assert _same_trace(ref.trace, fast.trace)
    assert ref.to_json() == fast.to_json()  # metrics, events (saturations, faults, the trip), safety_trip
    if choices:
        assert {"fault_wire-snag", "fault_coil-open", "safety_trip"} <= {e.kind for e in fast.events}


def test_a_mujoco_reset_inside_a_sample_is_the_same_divergence_on_both_paths(twin):
    """A 1e9 N snag at 0.1 s makes MuJoCo reset the data inside sample 100 (mjWARN_BADQACC). Both paths report
    the same divergence with the same trace up to that sample; after it the C path's coil is at 0 A for the rest
    of the sample (the reset zeroed the sample's userdata), the Python path's still follows the lag."""
    if compiled_coil_current() is None:
        pytest.skip("no C compiler: the twin sets the coil current from Python")
    errors = []
    for compiled in (False, True):
        with coil_current_installed(compiled=compiled), pytest.raises(RunDiverged) as info:
            twin.run(Sine(amplitude=0.5e-3, frequency=1.0), duration=0.5, faults=("wire-snag@0.1s=1e9N",))
        errors.append(info.value)
    ref, fast = errors
    assert str(ref) == str(fast) and "mjWARN_BADQACC" in str(fast)
    assert _same_trace(ref.trace.truncated(101), fast.trace.truncated(101))
    assert ref.trace.true_position_m[101] != fast.trace.true_position_m[101]


CONFIGS = [Scenario(Staircase(step_height=10e-9, dwell=0.1, steps=1, start=0.1), 0.4, gain_A=a, label=f"A={a}")
           for a in (4.7, 47.0)] + [Scenario(Sine(amplitude=0.5e-3, frequency=1.0), 0.6, ecoil=False, transient_s=0.0,
                                              overrides=(("disturbances.d3.level", 2e-5),), seed=3)]


def test_sweep_on_two_workers_equals_the_serial_sweep():
    serial = sweep(CONFIGS, workers=1)
    parallel = sweep(CONFIGS, workers=2)
    assert [o.config.label for o in parallel] == [c.label for c in CONFIGS]  # input order
    for s, p in zip(serial, parallel):
        assert s.ok and p.ok
        assert _same_trace(s.result.trace, p.result.trace)


def test_sweep_accepts_any_executor_and_reports_a_failing_run():
    bad = Scenario(Sine(amplitude=0.5e-3, frequency=1.0), 2.0, kp=3000.0, transient_s=0.0, label="unstable")
    seen = []
    with ProcessPoolExecutor(max_workers=1) as pool:
        outcomes = sweep([CONFIGS[0], bad, CONFIGS[1]], executor=pool, progress=seen.append)
    assert [o.ok for o in outcomes] == [True, False, True]
    assert "diverged" in outcomes[1].error and outcomes[1].config.label == "unstable"
    assert seen[-1] == 1.0
