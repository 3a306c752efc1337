"""Scheduled faults and the safety layer: each fault kind's physics and the trip it causes (issue 13)."""
import numpy as np
import pytest

from controllers.errors import ConfigError
from controllers.safety import SafetyLimits, SafetyMonitor
from twin import Sine, Staircase, Twin
from twin.hardware.faults import Fault, parse_fault
from twin.sim.scenario import Scenario
from twin.sim.trajectories import Step

SINE = Sine(0.5e-3, 1.0)  # at t = 0.5 s it crosses zero at its fastest, 3.14 mm/s


@pytest.fixture(scope="module")
def twin():
    return Twin()


def _run(twin, fault, trajectory=SINE, duration=1.0, **choices):
    return twin.run(trajectory, duration=duration, faults=[fault], **choices)


def _settled(result, twin):
    """Final position (m) and speed (m/s) of the head: it must rest inside the stroke."""
    x = result.trace.true_position_m
    return x[-1], abs(x[-1] - x[-2]) / twin.params.control.sample_time_s


def test_parse_fault_forms():
    assert parse_fault("wire-snag@1.5s:0.2s=5mN") == Fault("wire-snag", 1.5, 0.2, 5e-3)
    assert parse_fault("encoder-glitch@1.5s=50") == Fault("encoder-glitch", 1.5, None, 50.0)
    assert parse_fault("supply-sag@1s=8V") == Fault("supply-sag", 1.0, None, 8.0)
    assert parse_fault("coil-open@200ms") == Fault("coil-open", 0.2)
    for bad, says in [("bogus@1s", "unknown kind"), ("coil-open", "is not KIND@T"), ("coil-open@1s=5V", "no size"),
                      ("wire-snag@1s", "needs a size"), ("encoder-glitch@1s:0.1s=5", "no duration"),
                      ("encoder-glitch@1s=2.5", "whole number"), ("wire-snag@-1s=5mN", ">= 0"),
                      ("wire-snag@1s:0s=5mN", "> 0"), ("supply-sag@1s=8mN", "not a voltage")]:
        with pytest.raises(ConfigError, match=says):
            parse_fault(bad)
    with pytest.raises(ConfigError, match="not before the run's end"):
        Scenario(SINE, 1.0, faults=["coil-open@1s"])
    assert Scenario(SINE, 2.0, faults=("coil-open@1s",)).faults == (Fault("coil-open", 1.0),)


def test_encoder_dropout_trips_on_the_alarm_and_the_head_comes_to_rest(twin):
    r = _run(twin, "encoder-dropout@0.5s")
    assert r.safety_trip is not None and r.safety_trip.reason.startswith("encoder alarm")
    assert 0.5 <= r.safety_trip.t_s <= 0.505
    x, v = _settled(r, twin)
    # zero current is code-rounded: at most half an LSB (305 uV) through T = 0.4217 A/V, Kf ~ 13.5 N/A, k = 1691 N/m
    assert abs(x) < 13.5 * 0.5 * 20 / 2 ** 16 * 0.4217 / 1691 + 20e-9 and v < 1e-4
    dac = twin.controller_config().dac
    after = r.trace.t_s > r.safety_trip.t_s
    assert np.all(r.trace.dac2_code[after] == 0)  # the e-coil path obeys the same trip
    assert np.all(r.trace.dac1_code[after] == dac.code(-twin.controller_config().drive.voltage(0.0)))
    kinds = [e["kind"] for e in r.to_json()["events"]]
    assert "safety_trip" in kinds and "fault_encoder-dropout" in kinds


@pytest.mark.parametrize("ecoil", [True, False])
def test_coil_open_trips_within_50_ms_and_the_head_returns_to_rest(twin, ecoil):
    r = _run(twin, "coil-open@0.5s", ecoil=ecoil)
    assert r.safety_trip is not None and 0.5 <= r.safety_trip.t_s <= 0.55
    # no current can flow: what flowed decays with the drive's 31.8 us lag, below e^-31 of it after 1 ms
    assert np.abs(r.trace.current_A[r.trace.t_s > 0.501]).max() < 1e-12
    x, v = _settled(r, twin)
    assert abs(x) < 1e-7 and v < 1e-4  # no force but the flexures': rest at 0 (decay c / 2m = 54 /s over 0.5 s)


@pytest.mark.parametrize("ecoil", [True, False])
def test_dac1_stuck_trips_within_50_ms_and_the_head_rests_where_the_stuck_code_holds_it(twin, ecoil):
    r = _run(twin, "dac1-stuck@0.5s", ecoil=ecoil)
    assert r.safety_trip is not None and 0.5 <= r.safety_trip.t_s <= 0.55
    tr = r.trace
    stuck = int(tr.dac1_code[499])  # the code DAC1 had when it stuck; the trip cannot change it
    # the trace logs what DAC1 held from 0.5 s on, and what the controller asked for in its own column
    assert np.all(tr.dac1_code[500:] == stuck) and np.any(tr.dac1_commanded_code[500:] != stuck)
    assert np.array_equal(tr.dac1_code[:500], tr.dac1_commanded_code[:500])
    assert np.array_equal(tr.dac2_code, tr.dac2_commanded_code)  # DAC2 is not stuck
    p = twin.params
    current = -stuck * 2 * p.dac.half_range_V / 2 ** p.dac.bits * p.drive.transconductance_A_per_V + p.drive.offset_A
    x, v = _settled(r, twin)
    assert x == pytest.approx(twin.static_position_m(current), abs=1e-6) and v < 1e-4
    assert abs(x) < p.mechanics.stroke_m


def test_wire_snag_of_5_mN_trips_nothing_and_the_error_recovers(twin):
    r = _run(twin, "wire-snag@0.5s:0.2s=5mN", duration=1.2)
    assert r.safety_trip is None
    snag = [e for e in r.events if e.kind == "fault_wire-snag"]
    assert len(snag) == 1 and snag[0].start_s == pytest.approx(0.5) and snag[0].samples == 200
    e, t = np.abs(r.trace.error_m), r.trace.t_s
    before = e[(t > 0.3) & (t < 0.5)].max()
    during = e[(t >= 0.5) & (t < 0.7)].max()
    assert before < during < 5e-3 / twin.params.mechanics.stiffness_N_per_m  # the loop resists: below F / k
    assert e[t > 1.0].max() < 2 * before + 20e-9  # recovered to the level before, within two counts


def test_encoder_glitch_shifts_the_count_and_a_tight_tracking_limit_reports_it(twin):
    r = _run(twin, "encoder-glitch@0.5s=50", trajectory=Staircase(), duration=1.0)
    assert r.safety_trip is None  # the default limit (5 um) is above a 5 mN snag's error; the glitch is 0.5 um
    offset = r.trace.measured_m - r.trace.true_position_m
    assert np.median(offset[r.trace.t_s > 0.8]) == pytest.approx(50 * 10e-9, abs=10e-9)  # the count keeps the jump
    tight = Twin(**{"safety.tracking_error_m": 3e-7})
    r = _run(tight, "encoder-glitch@0.5s=50", trajectory=Staircase(), duration=1.0)
    assert r.safety_trip is not None and r.safety_trip.t_s == pytest.approx(0.5)
    assert r.safety_trip.reason.startswith("tracking error")
    assert r.to_json()["safety_trip"] == {"t_s": 0.5, "reason": r.safety_trip.reason}


def test_supply_sag_limits_the_current_to_the_sagged_compliance(twin):
    r = _run(twin, "supply-sag@0.3s:0.3s=0.3V", safety=False)
    t, i = r.trace.t_s, r.trace.current_command_A
    sag = (t >= 0.3) & (t < 0.6)
    v = np.abs(np.diff(r.trace.true_position_m[(t >= 0.299) & (t < 0.601)])).max() / 1e-3
    # |R i + Kf v| <= V: R = 11.9 ohm, Kf below 15 N/A over the stroke (force table), v its peak over the sag
    assert np.abs(i[sag]).max() <= (0.3 + 15.0 * v) / 11.9
    assert np.abs(i[t < 0.3]).max() > 0.3 / 11.9  # before the sag the sine needed more
    assert any(e.kind == "drive_limit" and 0.3 <= e.start_s < 0.6 for e in r.events)


def test_dac2_stuck_holds_its_code_in_the_hardware(twin):
    hw = twin.hardware(faults=(Fault("dac2-stuck", 0.002),))
    for code in (100, 200, 300, 400):
        hw.write_dacs(0, code)
        hw.advance()
    assert hw.codes == (0, 200)  # stuck at t = 2 ms with the code of the sample before


def test_paper_runs_never_trip_the_safety_layer(twin):
    for traj, duration in [(SINE, 1.5), (Step(height=5e-3), 0.4), (Staircase(), 1.0)]:
        for ecoil in (True, False):
            assert twin.run(traj, duration=duration, ecoil=ecoil, safety=True).safety_trip is None


def _limits(**kw):
    base = dict(sample_time_s=1e-3, encoder_resolution_m=10e-9, tracking_error_m=5e-6, tracking_error_lag_s=3e-3,
                speed_hold_s=0.05, dac_end_s=0.02, frozen_count_s=0.01, frozen_reference_m=1e-7,
                dac_code_min=-32768, dac_code_max=32767, zero_codes=(-39, 0))
    return SafetyLimits(**{**base, **kw})


def test_safety_trips_on_a_frozen_count_and_a_dac_at_its_end_and_latches():
    m = SafetyMonitor(_limits())
    for k in range(30):  # the reference moves 25 nm per sample; the count never changes and no alarm
        codes = m.check(0, False, k * 25e-9, (5, 6))
        if m.trip:
            break
    # the reference leaves the 100 nm band at k = 5 (125 nm); 10 samples later the count is frozen
    assert m.trip.reason.startswith("frozen count") and m.trip.t_s == pytest.approx(0.015)
    assert codes == (-39, 0) and m.check(0, False, 0.0, (5, 6)) == (-39, 0)  # latched
    m.reset()
    for k in range(30):
        m.check(k % 2, False, 0.0, (32767, 0))
        if m.trip:
            break
    assert m.trip.reason.startswith("DAC1 at its end code") and m.trip.t_s == pytest.approx(0.019)


def test_a_stage_resting_on_one_count_may_start_a_ramp():
    """1 s at rest on one count, then the 0.0625 m/s ramp of Sec. 4.3 (62.5 um per sample): the count moves
    2 samples later, well inside the 10 ms a frozen encoder is given."""
    m = SafetyMonitor(_limits(tracking_error_m=1.0))
    for k in range(1000):
        m.check(0, False, 0.0, (5, 6))
    for k in range(1, 12):
        m.check(0 if k <= 2 else 6250 * (k - 2), False, k * 62.5e-6, (5, 6))
    assert m.trip is None
    m.reset()  # a reference that leaves the band and comes back (a dither of 150 nm) restarts the wait
    for k in range(40):
        m.check(0, False, 150e-9 if k % 8 < 6 else 0.0, (5, 6))
    assert m.trip is None


def test_faults_and_the_trip_are_streamed_to_rerun_as_events(twin, tmp_path):
    import rerun as rr
    from rerun.chunk import RrdReader
    from twin.viz.streaming import RerunStream
    path = tmp_path / "fault.rrd"
    rec = rr.RecordingStream("test_faults")
    rec.save(str(path))
    stream = RerunStream(rec, name="test", model=twin.model, params=twin.params)
    twin.run(SINE, duration=0.7, faults=["encoder-dropout@0.5s"], observers=(stream,))
    rec.flush()
    rec.disconnect()
    texts = []
    for c in RrdReader(str(path)).stream().to_chunks():
        batch = c.to_record_batch()
        if c.entity_path.endswith("/events") and "TextLog:text" in batch.schema.names:
            texts += [str(t) for t in batch.column("TextLog:text").to_pylist()]
            assert {n for n in batch.schema.names if ":" not in n and not n.startswith("rerun.")} == {"sim_time"}
    assert any("fault_encoder-dropout at 0.500 s" in t for t in texts), texts
    assert any("safety_trip at 0.500 s: encoder alarm" in t for t in texts), texts


@pytest.mark.parametrize("ecoil, trip_ms", [(False, 16), (True, 31)])
def test_dac1_stuck_at_1_3_s_trips_as_the_readme_says(twin, ecoil, trip_ms):
    """README's numbers for its own command (twin run sine --duration 2.5s --fault dac1-stuck@1.3s); they depend
    on where the sine is when DAC1 freezes (at 0.5 s: 14 and 20 ms)."""
    r = _run(twin, "dac1-stuck@1.3s", duration=2.5, ecoil=ecoil)
    assert r.safety_trip is not None and round((r.safety_trip.t_s - 1.3) * 1e3) == trip_ms
    early = _run(twin, "dac1-stuck@0.5s", duration=2.5, ecoil=ecoil)
    assert round((early.safety_trip.t_s - 0.5) * 1e3) == {False: 14, True: 20}[ecoil]


def test_encoder_dropout_freezes_the_count_and_trips_in_the_same_sample(twin):
    """README: "dropout trips in the same sample". The sine crosses zero at 3.14 mm/s at 0.5 s, so the count of
    the sample before (0.499 s) differs from every later true count by hundreds of counts."""
    r = _run(twin, "encoder-dropout@0.5s")
    ts = twin.params.control.sample_time_s
    k = int(round(0.5 / ts))  # the fault's first sample
    m = r.trace.measured_m
    assert r.trace.t_s[k] == pytest.approx(0.5) and m[k - 1] != m[k - 2]  # live before the fault
    assert np.all(m[k:] == m[k - 1])  # frozen at the last count read, from the fault's own sample
    assert r.safety_trip.t_s == pytest.approx(0.5, abs=1e-9)
