"""The fast path equals the straightforward one; sweeps in parallel equal the serial sweep."""
import math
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


ELECTRONICS_RUNS = {  # e-coil on in each; every option and fault electronics.c computes, and its saturations
    "default": ({}, {}),
    "noise, offsets, tolerances, INL, DNL, d4": (
        {**{f"disturbances.{d}.level": v for d, v in (("d1", 2e-4), ("d2", 1e-4), ("d3", 2e-5), ("d5", 1e-4),
                                                    ("d6", 3e-4), ("d7", 1e-4), ("d4", 0.05))},
         **{f"disturbances.{d}.offset": v for d, v in (("d1", 1e-3), ("d2", -2e-3), ("d3", 1e-3), ("d6", 0.01),
                                                     ("d7", -1e-3))},
         "summing.resistor_tolerance": 0.01, "dac.inl_lsb": 2.0, "dac.dnl_lsb": 0.5}, {}),
    "dead band, 12-bit DAC2, 2e-5 s step": ({"drive.deadband_A": 0.02, "dac.dac2_bits": 12,
                                             "mechanics.physics_timestep_s": 2e-5}, {}),
    "every fault, a floor": ({"environment.floor_accel_rms_m_per_s2": 0.01},
                             {"faults": ("supply-sag@0.02s:0.03s=0.5V", "wire-snag@0.05s:0.05s=5mN",
                                         "dac1-stuck@0.08s:0.01s", "dac2-stuck@0.12s", "coil-open@0.16s",
                                         "encoder-glitch@0.1s=3")}),
    "the summer's rails, the drive's limit": ({"summing.r2_ohm": 10e3, "control.kp": 2000.0}, {"safety": False}),
}


@pytest.mark.parametrize("case", ELECTRONICS_RUNS)
def test_c_electronics_run_is_bit_identical_to_the_python_electronics_run(twin, monkeypatch, case):
    """electronics.c (one call per sample) equals, to the last bit, StageHardware's Python electronics, the run
    a machine without a C compiler makes, with the same C callbacks: traces, events, faults and the trip."""
    from twin.hardware import stage_hardware
    if stage_hardware.compiled_electronics() is None:
        pytest.skip("no C compiler: the twin runs the electronics in Python")
    overrides, choices = ELECTRONICS_RUNS[case]
    tw = twin.with_overrides(**overrides)
    assert tw.hardware().compiled
    fast = _outcome(tw, choices)
    with monkeypatch.context() as patch:
        patch.setattr(stage_hardware, "compiled_electronics", lambda: None)  # as without a compiler
        assert not tw.hardware().compiled
        ref = _outcome(tw, choices)
    assert _same_trace(ref.trace, fast.trace)
    assert str(ref) == str(fast)
    if isinstance(fast, RunDiverged):
        return
    assert ref.to_json() == fast.to_json()  # metrics, events (saturations, faults, the trip), safety_trip
    kinds = {e.kind for e in fast.events}
    if "faults" in choices:
        assert {f"fault_{k}" for k in ("supply-sag", "wire-snag", "coil-open")} | {"drive_limit"} <= kinds
    if case.startswith("the summer"):
        assert {"summer_rail", "drive_limit"} <= kinds
    if "drive.deadband_A" in overrides:  # the back-EMF's Kf at a coil current of exactly 0 A: the table's
        assert np.count_nonzero(fast.trace.current_command_A == 0.0) > 10


def _outcome(tw, choices):
    """A short run's result, or its divergence (with the trace up to it)."""
    try:
        return tw.run(Sine(amplitude=0.5e-3, frequency=5.0), duration=0.2, seed=4, ecoil=True, transient_s=0.0,
                      **choices)
    except RunDiverged as diverged:
        return diverged


@pytest.mark.parametrize("coil_in_c", [True, False])
def test_c_electronics_equal_the_python_electronics_sample_by_sample(twin, coil_in_c):
    """Codes beyond both DACs' ends, through the summer's rails and the drive's limits, with DNL and noise: each
    sample's drive voltage, commanded and coil current, saturation and head position, and the events, are the
    same doubles from electronics.c as from the Python electronics, the physics stepped by coil_current.c or
    from Python."""
    from twin.hardware.stage_hardware import StageHardware
    from twin.plant.actuator import lorentz_gain_installed
    if StageHardware(twin.params, twin.stepping_model, summer_r2_ohm=470e3).compiled is False:
        pytest.skip("no C compiler: the twin runs the electronics in Python")
    tw = twin.with_overrides(**{"summing.r2_ohm": 10e3, "dac.dnl_lsb": 0.5, "disturbances.d7.level": 1e-3})
    runs, events = [], []
    for compiled in (True, False):
        hw = StageHardware(tw.params, tw.stepping_model, summer_r2_ohm=10e3, seed=2, compiled=compiled)
        assert hw.compiled == compiled
        seen = []
        with lorentz_gain_installed(), coil_current_installed(compiled=coil_in_c):
            for k in range(300):
                hw.write_dacs(int(40000 * math.sin(k / 7.0)), int(40000 * math.cos(k / 5.0)))
                hw.advance()
                seen.append((hw.drive_voltage_V, hw.commanded_current_A, hw.coil_current_A, hw.saturated,
                             hw.physics.head_position_m))
        runs.append(seen)
        events.append([e.to_json() for e in hw.events.events])
    assert runs[0] == runs[1] and events[0] == events[1]
    assert {"dac1_clip", "dac2_clip", "summer_rail", "drive_limit"} <= {e["kind"] for e in events[0]}


def test_the_python_electronics_run_for_compiled_false_and_the_micro_coil(twin):
    assert not twin.with_overrides(**{"micro_coil.enabled": True}).hardware().compiled
    from twin import Twin
    assert not Twin(compiled=False).hardware().compiled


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
