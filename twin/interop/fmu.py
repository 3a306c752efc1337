"""The stage behind the DAQ card as an FMI 2.0 co-simulation slave (pythonfmu): DAC codes in, encoder count out.

One communication step is Ts = 1 ms (``control.sample_time_s``) or a whole multiple of it. Over a step the two input
codes ``dac1_code``, ``dac2_code`` (Integer, as ``StageHardware.write_dacs`` takes them) are held, exactly as
``twin.sim.loop.run_closed_loop`` holds a controller's codes over a sample; the outputs at a communication point t_k are
the hardware's at t_k: ``encoder_count`` (Integer, counts of ``encoder.resolution_m``), and as diagnostics the head's
true position ``head_position_m`` (m), the coil current ``coil_current_A`` (A) and the Lorentz force
``coil_force_N`` (N, of the last physics step). Plant, electronics and encoder are ``StageHardware``'s, faults off;
the controller lives in the importing tool. A code outside the DAC's range is clamped, as the DAC does, with a logged
warning. The parameters (mass, stiffness, damping, A, the noise levels d1-d7, seed) are FMI ``fixed`` parameters: they
may be set before ``fmi2ExitInitializationMode``, where the hardware is built from them.

pythonfmu turns a step the slave refuses into ``fmi2Discard`` and a Python exception into ``fmi2Fatal``; there is no
path to ``fmi2Error``. A bad step (not a multiple of Ts, or at the wrong time) is refused with ``fmi2Discard`` and a
message of status ``fmi2Error``; a bad parameter value fails ``fmi2ExitInitializationMode`` with ``fmi2Fatal``, the
message naming the key. pythonfmu hands messages to the master only with logging on (``loggingOn``).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from controllers.errors import ConfigError
from twin.params import TwinParams
from twin.plant.actuator import lorentz_gain_installed
from twin.plant.coil_current import coil_current_installed
from twin.plant.wire import wire_hysteresis_installed
from twin.version import __version__

MODEL_NAME = "StageTwin"  # also the FMU's modelIdentifier: the name of its binary
SETTINGS_FILE = "twin_settings.json"  # in the FMU's resources: the exported overrides and the twin's version
# the FMI parameters: dotted keys of the parameter set, and the unit of each (FMI 2.0 unit names)
PARAMETERS: dict[str, str] = {
    "mechanics.head_mass_kg": "kg",
    "mechanics.stiffness_N_per_m": "N/m",
    "mechanics.damping_N_s_per_m": "N.s/m",
    "control.gain_A": "1",
    "disturbances.d1.level": "V",
    "disturbances.d2.level": "V",
    "disturbances.d3.level": "A",
    "disturbances.d4.level": "1",
    "disturbances.d5.level": "N",
    "disturbances.d6.level": "V",
    "disturbances.d7.level": "V",
    "environment.floor_accel_rms_m_per_s2": "m/s2",
}
OUTPUT_UNITS = {"head_position_m": "m", "coil_current_A": "A", "coil_force_N": "N"}
STEP_TOLERANCE = 1e-9  # relative: a step of n Ts computed in floating point (n * 0.001) is still n samples


def parameter_value(params: TwinParams, key: str) -> float:
    """The value of a dotted key of ``PARAMETERS`` in ``params``."""
    obj: Any = params
    for part in key.split("."):
        obj = getattr(obj, part)
    return float(obj)


def parameter_description(params: TwinParams, key: str) -> str:
    """The provenance of a key (for a noise level: of its disturbance), as ``twin model info`` gives it."""
    sources = {k: s for k, _, s in params.describe()}
    return sources.get(key) or sources[key.rsplit(".", 1)[0]]


class StageTwin(Fmi2Slave):
    """The FMI slave; ``twin.interop.export.export_fmu`` packs it with the exported parameter overrides."""

    author = "stage-twin"
    version = __version__
    description = ("Lorentz-force nanopositioning stage behind its DAQ card (MuJoCo plant, DACs, summing amplifier, "
                   "current drive, 10 nm encoder; faults off): DAC codes in, encoder count out, steps of 1 ms")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=1e-3)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        settings = json.loads(Path(self.resources, SETTINGS_FILE).read_text())
        if settings["twin_version"] != __version__:  # the FMU carries its settings, not the twin's code
            raise ConfigError(f"this FMU was exported by stage-twin {settings['twin_version']} but the Python "
                              f"environment running it has {__version__}; export it again here")
        self._overrides: dict[str, Any] = {**settings["overrides"],  # the parameter files it carries
                                           **{k: str(Path(self.resources, f)) for k, f in settings["files"].items()}}
        params = TwinParams.default().with_overrides(self._overrides)
        self._values = {key: parameter_value(params, key) for key in PARAMETERS}
        self.seed = int(settings["seed"])
        self.dac1_code = self.dac2_code = 0
        self.encoder_count = 0
        self.head_position_m = self.coil_current_A = self.coil_force_N = 0.0
        self._twin = self._hardware = None  # built at fmi2ExitInitializationMode
        self._start_s = 0.0
        for key in PARAMETERS:
            self.register_variable(Real(key, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                        initial=Fmi2Initial.exact, description=parameter_description(params, key),
                                        getter=lambda k=key: self._values[k],
                                        setter=lambda v, k=key: self._values.__setitem__(k, float(v))), nested=False)
        self.register_variable(Integer("seed", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                       initial=Fmi2Initial.exact, description="seed of the run's one random "
                                       "generator (every noise draw); it matters once a noise level is set"))
        for name in ("dac1_code", "dac2_code"):
            self.register_variable(Integer(name, causality=Fmi2Causality.input, variability=Fmi2Variability.discrete,
                                           description=f"{name[:4].upper()} code, held over the step (16 bit: "
                                           "-32768 to 32767 for -10 to +10 V; outside: clamped)"))
        self.register_variable(Integer("encoder_count", causality=Fmi2Causality.output,
                                       variability=Fmi2Variability.discrete,
                                       description="encoder counter at the communication point (counts of 10 nm)"))
        for name, what in (("head_position_m", "the head's true position"), ("coil_current_A", "the coil current"),
                           ("coil_force_N", "the Lorentz force on the head (last physics step)")):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        description=f"diagnostic: {what} at the communication point"))

    def setup_experiment(self, start_time: float, stop_time: float | None, tolerance: float | None) -> None:
        self._start_s = start_time

    def exit_initialization_mode(self) -> None:
        from twin.sim.api import Twin  # here: the model is compiled once the master has set the parameters
        self._twin = Twin(**{**self._overrides, **self._values})
        self._hardware = self._twin.hardware(seed=self.seed)
        self._publish()

    def _publish(self) -> None:
        hw = self._hardware
        self.encoder_count = hw.read_encoder()
        self.head_position_m = hw.physics.head_position_m
        self.coil_current_A = hw.coil_current_A
        self.coil_force_N = hw.physics.lorentz_force_N

    def _refuse(self, message: str) -> bool:
        self.log(message, Fmi2Status.error)
        return False

    def _code(self, name: str, scale) -> int:
        code = int(getattr(self, name))
        if scale.code_min <= code <= scale.code_max:
            return code
        clamped = min(max(code, scale.code_min), scale.code_max)
        self.log(f"{name} {code} is outside the DAC's codes [{scale.code_min}, {scale.code_max}]; clamped to "
                 f"{clamped}", Fmi2Status.warning)
        return clamped

    def do_step(self, current_time: float, step_size: float) -> bool:
        hw = self._hardware
        ts = hw.sample_time_s
        samples = round(step_size / ts)
        if samples < 1 or abs(step_size - samples * ts) > STEP_TOLERANCE * samples * ts:
            return self._refuse(f"communication step {step_size:.9g} s refused: the stage's DAQ card runs at "
                                f"Ts = {ts:g} s, so a step must be Ts or a whole multiple of it")
        now = self._start_s + hw.time_s
        if abs(current_time - now) > STEP_TOLERANCE * max(1.0, abs(now)):
            return self._refuse(f"doStep at t = {current_time:.9g} s refused: the FMU is at t = {now:.9g} s")
        codes = self._code("dac1_code", hw.dac1.scale), self._code("dac2_code", hw.dac2.scale)
        compiled = self._twin.compiled
        with lorentz_gain_installed(compiled=compiled), coil_current_installed(compiled=compiled), \
                wire_hysteresis_installed(compiled=compiled):
            for _ in range(samples):  # run_closed_loop's sample: the codes written at t_k, then one sample
                hw.write_dacs(*codes)
                hw.advance()
        self._publish()
        x, stop = self.head_position_m, hw.params.mechanics.end_stop_m
        invalid = hw.physics.invalid_state()
        if not abs(x) <= stop or invalid:
            return self._refuse(f"the stage left its model at t = {self._start_s + hw.time_s:.4f} s: head position "
                                f"{x:.6g} m (end stops at +-{stop:g} m){'; ' + invalid if invalid else ''}")
        return True
