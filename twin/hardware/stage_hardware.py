"""The hardware behind the DAQ card: what a controller talks to, and all the physics it cannot see.

``StageHardware`` offers exactly what the NI 6229 offers the real controller:

- ``read_encoder()`` -> the encoder counter (int, 10 nm counts) at the present sample time t_k;
- ``write_dacs(code1, code2)`` -> the two analog-output codes; they take effect at once, at t_k, and are
  held (zero-order hold) until the next write: the computation delay is taken as zero;
- ``advance()`` -> one controller sample (Ts = 1 ms): the physics runs ``substeps`` MuJoCo steps.

Behind it: DACs -> summing amplifier -> current drive -> coil current (``DriveLag``, the 5 kHz lag
integrated exactly; each physics step's current is set by ``mjcb_control`` inside one ``mj_step`` per sample
under ``coil_current_installed()``, else from Python step by step, bit for bit the same) -> Lorentz force
(``mjcb_act_gain``) -> flexure mechanics and wires (a spring in the model, their Dahl hysteresis once per
sample by ``mjcb_passive``, ``twin.plant.wire``, inside the one mj_step; its Python reference for a sample
stepped outside ``wire_hysteresis_installed()``) -> encoder. Disturbances d1-d7 (Sec. 3.3) are drawn from the
run's one ``numpy.random.Generator``, the floor's vibration through the isolation table
(``twin.hardware.environment``) from a generator spawned from it; the same seed gives bit-identical runs. Saturations and encoder overspeed are
recorded as events (onset time and number of samples).
Scheduled faults (``twin.hardware.faults``) act here, where they would on the stage: on the count and the
read head's alarm line (``encoder_alarm``), the DAC outputs, the drive and the head; each is an event
``fault_<kind>`` while it acts.

The electronics of a sample, from the DAC codes to the drive lag's hold and the head's force, run in one C call
(``twin.hardware.compiled_electronics``, the same doubles) unless the hardware is built with ``compiled=False``
or no C compiler is found; then ``_electronics`` (the Python reference) runs them. A run with the micro coil
(``params.micro_coil``) runs the reference too: its drive draws from a generator of its own and its force
constant is Python's (``twin.plant.micro_coil``), which the C would have to duplicate.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import mujoco
import numpy as np

from controllers.errors import ConfigError
from twin.plant.actuator import force_constant, model_table
from twin.plant.coil_current import CoilCurrentSteps, stepped_in_c
from twin.hardware.compiled_electronics import (IO_CLIP1, IO_CLIP2, IO_CODE1, IO_CODE2, IO_COIL_OPEN,
                                                IO_COMMAND, IO_COMPLIANCE, IO_DRIVE_V, IO_LAG_CURRENT, IO_LIMITED,
                                                IO_RAIL, IO_ROW, IO_SATURATED, IO_SNAG, CompiledElectronics,
                                                compiled_electronics)
from twin.hardware.electronics import CurrentDriveModel, Dac, DriveLag, SummingAmplifierModel
from twin.hardware.encoder import EncoderModel
from twin.hardware.environment import TableVibration
from twin.hardware.faults import Fault, FaultSchedule
from twin.hardware.micro_coil import MicroCoilDrive
from twin.plant.model import StagePhysics, physics_steps_per_sample
from twin.plant.wire import STATE_UPDATE, hysteresis_in_callback, wire_hysteresis_installed
from twin.params import TwinParams

NOISE_COLUMNS = ("d1", "d2_u1", "d2_u2", "d3", "d5", "d6", "d7")
_CHUNK = 4096  # samples of noise drawn at a time


@dataclass
class Event:
    """A saturation or overspeed episode: when it began, how many samples it lasted so far."""

    kind: str
    start_s: float
    samples: int = 1
    detail: str = ""  # e.g. why the safety layer tripped

    def to_json(self) -> dict:
        return {"kind": self.kind, "start_s": round(self.start_s, 6), "samples": self.samples,
                **({"detail": self.detail} if self.detail else {})}


@dataclass
class EventLog:
    """Episodes per kind; consecutive samples of the same kind extend one episode."""

    events: list[Event] = field(default_factory=list)
    ongoing: dict[str, Event] = field(default_factory=dict)  # the episodes the last sample extended, by kind

    def mark(self, kind: str, active: bool, time_s: float) -> None:
        if not active and not self.ongoing:
            return
        ev = self.ongoing.get(kind)
        if active:
            if ev is None:
                ev = Event(kind, time_s)
                self.events.append(ev)
                self.ongoing[kind] = ev
            else:
                ev.samples += 1
        elif ev is not None:
            del self.ongoing[kind]


class StageHardware:
    """The simulated stage and electronics for one run (one seed)."""

    def __init__(self, params: TwinParams, model: mujoco.MjModel, *, summer_r2_ohm: float, seed: int = 0,
                 faults: tuple[Fault, ...] = (), compiled: bool = True) -> None:
        """``summer_r2_ohm``: the summing amplifier's R2 as the board was built (ohm; R2 = A RF for the
        controller's A), the hardware never reads a controller setting. ``compiled``: the electronics in C
        when they can be (module docstring), else the Python reference."""
        self.params = params
        self.rng = np.random.default_rng(seed)
        ts = params.control.sample_time_s
        self.substeps = physics_steps_per_sample(ts, model.opt.timestep)
        self.sample_time_s = ts
        model = copy.copy(model)
        d4 = params.disturbances.d4
        if d4.enabled and (d4.level or d4.offset):
            table = model_table(model)  # a view: scaling it changes this run's model only (a copy)
            n = int(table[0])
            spread = d4.level * self.rng.standard_normal() if d4.level else 0.0  # no draw without a spread
            table[2 + n:] *= params.disturbances.force_gain + spread
        self.physics = StagePhysics(model)
        self._wires_hysteretic = params.mechanics.wire_hysteresis_N > 0  # then MuJoCo must run twin.plant.wire's
        # memoryviews of MjData buffers (fixed for its lifetime): a value written at a third of ndarray's cost
        self._userdata = memoryview(self.physics.data.userdata)
        self._head_force = memoryview(self.physics.xfrc_applied[self.physics.head_body])  # the head's wrench
        self.dac1 = Dac(params.dac, self.rng)
        self.dac2 = Dac(params.dac, self.rng, bits=params.dac.dac2_bits)
        # DAC2 wired to a micro coil's own drive instead of the summer (off by default); its drive's noise has
        # d3's level, from a generator of its own so that the other disturbances' draws stay as they are
        self.micro_coil = MicroCoilDrive(params.micro_coil, ts) if params.micro_coil.enabled else None
        self._micro_rng = self.rng.spawn(1)[0] if self.micro_coil is not None else None
        self.summer = SummingAmplifierModel(params.summing, summer_r2_ohm, self.rng)
        # the isolation table's acceleration (off at a still floor), from a generator of its own as well
        env = params.environment
        self.table = (TableVibration(env, ts, self.rng.spawn(1)[0]) if env.floor_accel_rms_m_per_s2 > 0
                      else None)
        self._gravity = self.physics.model.opt.gravity  # a view: the table's acceleration goes in its x
        self.drive = CurrentDriveModel(params.drive, params.coil.resistance_ohm)
        lag = self.drive_lag = DriveLag(params.drive.time_constant_s, model.opt.timestep, self.substeps)
        self._coil_steps = CoilCurrentSteps(model, self.physics.data, self.physics.actuator, substeps=lag.substeps,
                                            settled_after=lag.settled_after, left=lag.left, right=lag.right,
                                            decay=lag.decay)
        self.encoder = EncoderModel(params.encoder)
        dist = params.disturbances
        specs = [getattr(dist, c.split("_")[0]) for c in NOISE_COLUMNS]
        self._noise_level = np.array([d.level if d.enabled else 0.0 for d in specs])
        self._noise_offset = np.array([d.offset if d.enabled else 0.0 for d in specs])
        self.events = EventLog()
        self.sample = 0
        self.codes = (0, 0)
        self._held_codes = (0, 0)  # the codes the DACs output in the last sample (a stuck DAC keeps its)
        self.drive_voltage_V = 0.0
        self.commanded_current_A = 0.0
        self.saturated = False  # the last sample hit a limit: a DAC's end code, a rail, the drive's, the encoder's
        self.faults = FaultSchedule(tuple(faults), ts)
        self._faulty = bool(self.faults)  # fixed for the run: the per-sample checks read a bool, not __bool__
        self.encoder_alarm = False  # the read head's alarm line, as the card reads it with the count
        self._noise: list[list[float]] = []  # the reference's rows
        function = compiled_electronics() if compiled and self.micro_coil is None else None
        self.compiled = function is not None  # the electronics run in C
        if self.compiled:
            self._noise_chunk = np.zeros((_CHUNK, len(NOISE_COLUMNS)))  # electronics.c reads it in place
            board = CompiledElectronics(function, self.physics, self._noise_chunk, dac1=self.dac1, dac2=self.dac2,
                                        summer=self.summer, drive=self.drive, lag=lag)
            self._board = board  # owns the arrays the C reads
            self._sample_in_c, self._board_address, self._io = board.function, board.address, memoryview(board.io)

    @property
    def time_s(self) -> float:
        return self.sample * self.sample_time_s

    @property
    def coil_current_A(self) -> float:
        """The coil current at the present sample time (A)."""
        return self._io[IO_LAG_CURRENT] if self.compiled else self.drive_lag.current_A

    def read_encoder(self) -> int:
        """Encoder count at the present sample (``encoder_alarm`` is the alarm line at the same sample)."""
        count = self.encoder.count(self.physics.scale_position_m)
        if self._faulty:
            count = self.faults.encoder(count, self.time_s)
            self.encoder_alarm = self.faults.alarm
        return count

    def write_dacs(self, code1: int, code2: int) -> None:
        """Set both analog outputs (held until the next write)."""
        self.codes = (code1, code2)

    def _noise_draw(self) -> np.ndarray:
        """The next ``_CHUNK`` rows of the noise columns (V, A, N as their disturbance)."""
        return self._noise_offset + self._noise_level * self.rng.standard_normal((_CHUNK, len(NOISE_COLUMNS)))

    def _noise_row(self) -> list[float]:
        i = self.sample % _CHUNK
        if i == 0 or not self._noise:
            self._noise = self._noise_draw().tolist()  # rows of Python floats: cheap to unpack once per sample
        return self._noise[i]

    def _force_constant(self) -> float:
        """Kf (N/A) the coil has now: the gain MuJoCo applied in the last step, F / i (the table at i = 0)."""
        ph = self.physics
        i = ph.coil_current_A
        if i != 0.0:
            return ph.lorentz_force_N / i
        return force_constant(ph.model, ph.head_position_m, 0.0, ph.actuator)

    def _step_physics(self) -> None:
        """The sample's physics steps for the drive lag's hold the electronics wrote to userdata."""
        if stepped_in_c():  # one mj_step: coil_current.c sets each step's current from the lag's weights
            self._coil_steps.step_held()
        else:  # the reference: the same currents set from Python, one step at a time while they settle
            ph = self.physics
            model, data, ctrl, a = ph.model, ph.data, ph.ctrl, ph.actuator
            held = self._coil_steps.held()
            steps = self.drive_lag.step_currents(*held)
            for applied in steps:
                ctrl[a] = applied
                mujoco.mj_step(model, data)
            if len(steps) < self.substeps:
                ctrl[a] = held[0]  # the command
                mujoco.mj_step(model, data, self.substeps - len(steps))

    def _electronics_in_c(self, t: float) -> bool:
        """``electronics.c`` on the held codes for the sample that starts at ``t`` (s); whether it saturated."""
        io = self._io
        i = self.sample % _CHUNK
        if i == 0:
            self._noise_chunk[:] = self._noise_draw()
        io[IO_ROW] = i
        io[IO_CODE1], io[IO_CODE2] = self.codes
        if self._faulty:
            faults = self.faults
            io[IO_COMPLIANCE] = faults.compliance_voltage_V(t, self.params.drive.compliance_voltage_V)
            io[IO_COIL_OPEN] = faults.coil_open(t)
            io[IO_SNAG] = faults.head_force_N(t)
        self._sample_in_c(self._board_address)
        self.drive_voltage_V, self.commanded_current_A = io[IO_DRIVE_V], io[IO_COMMAND]
        return io[IO_SATURATED] != 0.0

    def _electronics(self, t: float) -> tuple[bool, bool, bool, bool]:
        """The reference of ``electronics.c`` for the sample that starts at ``t`` (s): the drive voltage and
        commanded current, the head's force and the drive lag's hold; (DAC1 clipped, DAC2 clipped, the summer at
        a rail, the drive limited)."""
        d1, d2a, d2b, d3, d5, d6, d7 = self._noise_row()
        faulty, faults = self._faulty, self.faults
        code1, code2 = self.codes
        v1, clip1 = self.dac1.volts(code1)
        v2, clip2 = self.dac2.volts(code2)
        ph = self.physics
        micro_N = 0.0
        if self.micro_coil is not None:
            d3_level = self._noise_level[NOISE_COLUMNS.index("d3")]
            micro_N, micro_limited = self.micro_coil.force_N(
                v2 + d6, d3_level * self._micro_rng.standard_normal() if d3_level else 0.0, ph.head_position_m)
            clip2 = clip2 or micro_limited
            v2 = d6 = 0.0  # the summer's DAC2 input is unconnected
        vd, rail = self.summer.drive_voltage(v1 + d1, v2 + d6, d2a, d2b, d7)
        back_emf = self._force_constant() * ph.head_velocity_m_per_s
        if faulty:
            current, limited = self.drive.current(vd, d3, back_emf, faults.compliance_voltage_V(
                t, self.params.drive.compliance_voltage_V))
            if faults.coil_open(t):  # the drive's output runs to its compliance and no current flows
                current, limited = 0.0, True
            d5 += faults.head_force_N(t)
        else:
            current, limited = self.drive.current(vd, d3, back_emf)
        self._head_force[0] = d5 + micro_N  # along x, held over the sample
        self.drive_voltage_V, self.commanded_current_A = vd, current
        self._coil_steps.hold(*self.drive_lag.hold(current))
        return clip1, clip2, rail, limited

    def advance(self) -> None:
        """Run the electronics on the held codes and the physics for one controller sample."""
        t = self.sample * self.sample_time_s
        faulty, faults = self._faulty, self.faults
        if faulty:
            self.codes = faults.codes(self.codes, self._held_codes, t)
            self._held_codes = self.codes
        if self.compiled:
            saturated, limits = self._electronics_in_c(t), None
        else:
            limits = self._electronics(t)
            saturated = limits[0] or limits[1] or limits[2] or limits[3]
        if self.table is not None:  # in the base's frame: a pseudo-gravity -a on every moving body
            self._gravity[0] = -self.table.next_accel()
        self._userdata[STATE_UPDATE] = 1.0  # the wires' force moves at the sample's first step, then holds
        if self._wires_hysteretic and not hysteresis_in_callback():  # stepped outside Twin.run's callbacks
            with wire_hysteresis_installed(compiled=False):
                self._step_physics()
        else:
            self._step_physics()
        ph = self.physics
        ph.sync()
        self.sample += 1
        overspeed = self.encoder.overspeed(ph.head_velocity_m_per_s)
        self.saturated = saturated or overspeed
        ev = self.events
        if self.saturated or ev.ongoing:  # else no episode starts or ends: the common sample marks nothing
            if limits is None:
                io = self._io
                limits = io[IO_CLIP1] != 0.0, io[IO_CLIP2] != 0.0, io[IO_RAIL] != 0.0, io[IO_LIMITED] != 0.0
            clip1, clip2, rail, limited = limits
            ev.mark("dac1_clip", clip1, t)
            ev.mark("dac2_clip", clip2, t)
            ev.mark("summer_rail", rail, t)
            ev.mark("drive_limit", limited, t)
            ev.mark("encoder_overspeed", overspeed, self.time_s)
        if faulty:
            acting = faults.active_kinds(t)
            for kind in faults.kinds:
                ev.mark(f"fault_{kind}", kind in acting, t)
