"""The fast path equals the straightforward one; sweeps in parallel equal the serial sweep."""
from concurrent.futures import ProcessPoolExecutor
from dataclasses import fields

import numpy as np

from twin import Sine, Staircase, Twin
from twin.sim.scenario import Scenario
from twin.sim.sweep import sweep


def _same_trace(a, b) -> bool:
    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))


def test_compiled_callback_run_is_bit_identical_to_the_python_callback_run(twin):
    ref = Twin(compiled_gain=False).run(Sine(amplitude=2.5e-3, frequency=1.0), duration=0.5, transient_s=0.0)
    fast = twin.run(Sine(amplitude=2.5e-3, frequency=1.0), duration=0.5, transient_s=0.0)
    assert _same_trace(ref.trace, fast.trace)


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
