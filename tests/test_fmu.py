"""The FMU of ``twin export fmu``, run by FMPy as an independent FMI master: it validates, the project's controller in
FMPy's loop reproduces ``twin run sine`` sample for sample, a controller written here finds the static position of
the closed form, and bad steps, codes, parameters and export paths are refused with one clear message."""
import json
import math
import sys
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import (FMU2Slave, calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)
from fmpy.validation import validate_fmu

from conftest import DRIVE_OFFSET_A, LSB_V, TRANSCONDUCTANCE_A_PER_V, static_reference_m
from twin.cli import main

TS = 1e-3
RESOLUTION_M = 10e-9  # the RGH240's count, Sec. 3.3


def twin_cli(capsys, *args: str) -> tuple[int, str, str]:
    """``twin ARGS`` in this process (a subprocess costs 1.5 s of imports): exit status, stdout, stderr."""
    status = main(list(args))
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The default FMU (the command line writes the same, test_export_says_...)."""
    from twin.interop.export import export_fmu
    return export_fmu(tmp_path_factory.mktemp("fmu") / "stage.fmu")


@pytest.fixture(autouse=True)
def _sys_path():
    """pythonfmu puts each instance's resources folder first on sys.path; the folders go with the test."""
    saved = list(sys.path)
    yield
    sys.path[:] = saved


class Master:
    """One FMU instance in FMPy, with its log (status, message) kept."""

    def __init__(self, path, folder, name="stage", **parameters):
        md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.log = []
        self._callbacks = fmi2CallbackFunctions()  # held here: FMPy's C side keeps only the pointers
        self._callbacks.logger = fmi2CallbackLoggerTYPE(
            lambda env, instance, status, category, message: self.log.append((status, message.decode())))
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path), str(folder / name)),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for key, value in parameters.items():
            (self.fmu.setInteger if isinstance(value, int) else self.fmu.setReal)([self.vr[key]], [value])
        self.fmu.exitInitializationMode()
        self.t = 0.0

    def outputs(self):
        count = self.fmu.getInteger([self.vr["encoder_count"]])[0]
        x, i = self.fmu.getReal([self.vr["head_position_m"], self.vr["coil_current_A"]])
        return count, x, i

    def step(self, code1, code2, samples=1):
        self.fmu.setInteger([self.vr["dac1_code"], self.vr["dac2_code"]], [code1, code2])
        self.fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=samples * TS)
        self.t += samples * TS

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def test_the_fmu_validates_and_describes_its_model_version_and_units(exported):
    path = exported
    assert validate_fmu(str(path)) == []
    root = ET.fromstring(zipfile.ZipFile(path).read("modelDescription.xml"))
    from twin import TwinParams, __version__
    assert (root.get("fmiVersion"), root.get("modelName"), root.get("version")) == ("2.0", "StageTwin", __version__)
    units = {u.get("name") for u in root.iter("Unit")}
    variables = {v.get("name"): v for v in root.iter("ScalarVariable")}
    kinds = {name: (v.get("causality"), v[0].tag) for name, v in variables.items()}
    assert kinds["dac1_code"] == kinds["dac2_code"] == ("input", "Integer")
    assert kinds["encoder_count"] == ("output", "Integer")
    for name, unit in (("head_position_m", "m"), ("coil_current_A", "A"), ("coil_force_N", "N"),
                       ("mechanics.stiffness_N_per_m", "N/m"), ("disturbances.d3.level", "A")):
        assert variables[name][0].get("unit") == unit in units
    params = TwinParams.default()
    stiffness = variables["mechanics.stiffness_N_per_m"]
    assert float(stiffness[0].get("start")) == params.mechanics.stiffness_N_per_m  # exact, not 16 digits
    assert "Sec. 2.5" in stiffness.get("description")  # the provenance of `twin model info`


def test_export_writes_the_fmu_and_names_the_environment_it_needs(tmp_path, capsys):
    status, out, err = twin_cli(capsys, "export", "fmu", "--out", str(tmp_path / "stage.fmu"), "--json")
    assert status == 0, err
    said = json.loads(out)
    assert said["fmu"] == str(tmp_path / "stage.fmu") and zipfile.is_zipfile(said["fmu"])
    assert said["runtime"]["python"] == sys.executable  # FMPy runs it from this Python
    assert said["runtime"]["PYTHONHOME"] == sys.base_prefix  # another tool gives the FMU's Python this home
    status, out, _ = twin_cli(capsys, "export", "fmu", "--out", str(tmp_path / "stage.fmu"))
    assert status == 0 and f"run FMPy with {sys.executable}" in out


def test_fmpy_with_the_stage_controller_reproduces_twin_run_sine_sample_for_sample(exported, tmp_path, capsys):
    """The order of one sample is run_closed_loop's: read the count at t_k, the controller's codes, write them,
    advance one sample; in FMI terms: get encoder_count at t_k, set the codes, doStep(t_k, Ts)."""
    from twin import Trace, Twin
    from controllers import StageController
    npz = tmp_path / "sine.npz"
    status, _, err = twin_cli(capsys, "run", "sine", "--amplitude", "0.5mm", "--frequency", "1Hz", "--duration", "2s",
                              "--save-trace", str(npz), "--quiet")
    assert status == 0, err
    trace, settings = Trace.load(npz)
    assert settings["ecoil"] and len(trace) == 2000
    reference = trace.reference_m
    assert np.max(np.abs(reference - 0.5e-3 * np.sin(2 * math.pi * np.arange(2000) * TS))) < 1e-15
    twin = Twin()
    controller = StageController(twin.controller_config(ecoil=True), twin.controller_table)
    master = Master(exported, tmp_path)
    counts, positions, currents, codes = [], [], [], []
    for k in range(len(reference)):
        count, x, i = master.outputs()
        code1, code2 = controller.step(count, reference[k], reference[min(k + 1, len(reference) - 1)])
        master.step(code1, code2)
        counts.append(count), positions.append(x), currents.append(i), codes.append((code1, code2))
    master.close()
    assert np.array_equal(counts, np.rint(trace.measured_m / RESOLUTION_M).astype(int))
    assert np.max(np.abs(np.array(positions) - trace.true_position_m)) <= 1e-12
    assert np.array_equal(np.array(codes), np.column_stack([trace.dac1_code, trace.dac2_code]))
    assert np.max(np.abs(np.array(currents) - trace.current_A)) <= 1e-12


def test_a_controller_written_here_holds_the_head_where_k_x_equals_kf_i(tmp_path, capsys):
    """Codes held by this test's own controller, with A and k set as FMI parameters: the static position solves
    k x = Kf(x) i with i from Eq. 4 and the drive, V = -(V1 + V2 / A), i = T V + offset.

    Tolerance 1e-5 relative (16 nm of 1.6 mm): the noise levels are 0 and the wires' hysteresis is set to 0 at export;
    the transient decays as exp(-c t / 2 m) = exp(-52 t / s), 1e-34 after 1.5 s; the compiled flexure chain's
    static stiffness is k + k_wire to its 1e-5 (README, Tests) and the drive's lag has settled (31.8 us)."""
    from twin import TwinParams
    out = tmp_path / "exact.fmu"
    status, _, err = twin_cli(capsys, "export", "fmu", "--out", str(out), "--set", "mechanics.wire_hysteresis_N=0")
    assert status == 0, err
    gain_a, stiffness = 20.0, 2000.0
    master = Master(out, tmp_path, **{"control.gain_A": gain_a, "mechanics.stiffness_N_per_m": stiffness})

    def hold(count: int) -> tuple[int, int]:  # the controller: a ramp in 100 samples (slow: no overspeed), then held
        ramp = min(1.0, master.t / 0.1)
        return round(-2000 * ramp), round(1000 * ramp)

    for _ in range(1500):
        count, _, _ = master.outputs()
        master.step(*hold(count))
    count, x, i = master.outputs()
    master.close()
    assert not master.log
    current = TRANSCONDUCTANCE_A_PER_V * -(-2000 + 1000 / gain_a) * LSB_V + DRIVE_OFFSET_A
    k = stiffness + TwinParams.default().mechanics.wire_stiffness_N_per_m
    expected = static_reference_m(current, stiffness=k)
    assert i == pytest.approx(current, rel=1e-12)
    assert x == pytest.approx(expected, rel=1e-5)
    assert abs(count * RESOLUTION_M - expected) <= RESOLUTION_M * (1 + 1e-5 * expected / RESOLUTION_M)


def test_the_fmu_carries_the_parameter_files_it_was_exported_with(tmp_path, capsys):
    """A force table 1.5 times the packaged one, given with --set and deleted after the export: a held code still
    settles at the static position of the scaled table, to the wires' hysteresis F_s / k = 0.3 um (1e-4)."""
    from conftest import ROOT
    lines = (ROOT / "assets" / "force_constant.csv").read_text().splitlines()
    rows = [line for line in lines if line and not line.startswith("#")]
    scaled = [rows[0]] + [",".join([x, *(repr(1.5 * float(v)) for v in kf)]) for x, *kf in
                          (row.split(",") for row in rows[1:])]
    table = tmp_path / "table.csv"
    table.write_text("\n".join(scaled) + "\n")
    out = tmp_path / "scaled.fmu"
    status, _, err = twin_cli(capsys, "export", "fmu", "--out", str(out), "--set", f"coil.force_table={table}")
    assert status == 0, err
    table.unlink()
    master = Master(out, tmp_path)
    for _ in range(1000):
        master.step(-2000, 0)
    _, x, i = master.outputs()
    master.close()
    assert x == pytest.approx(static_reference_m(i, scale=1.5), rel=1e-3)


def test_a_step_not_a_multiple_of_ts_is_refused_and_logged_a_multiple_runs(exported, tmp_path):
    from fmpy.fmi1 import FMICallException
    master = Master(exported, tmp_path)
    with pytest.raises(FMICallException, match="discard"):  # pythonfmu's status for a refused step (module doc)
        master.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.5e-3)
    assert master.log == [(3, "communication step 0.0015 s refused: the stage's DAQ card runs at Ts = 0.001 s, "
                              "so a step must be Ts or a whole multiple of it")]
    master.step(-100, 0, samples=3)  # 3 ms
    master.step(-100, 0)
    assert master.fmu.getReal([master.vr["head_position_m"]])[0] > 0  # the push current moved the head
    with pytest.raises(FMICallException):
        master.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=TS)  # the FMU is at 4 ms
    assert "the FMU is at t = 0.004 s" in master.log[-1][1]
    master.close()


def test_codes_beyond_16_bit_are_clamped_as_the_dac_does_with_a_warning(exported, tmp_path):
    over, at_end = Master(exported, tmp_path, "over"), Master(exported, tmp_path, "end")  # two in one process
    for _ in range(20):
        over.step(0, 40000)
        at_end.step(0, 32767)
    assert over.outputs() == at_end.outputs()
    assert over.outputs()[1] < 0  # DAC2's +10 V / A pulls the head
    assert over.log[0] == (1, "dac2_code 40000 is outside the DAC's codes [-32768, 32767]; clamped to 32767")
    assert not at_end.log
    over.close(), at_end.close()


def test_a_head_driven_past_its_end_stops_ends_the_run_with_a_message(exported, tmp_path):
    from fmpy.fmi1 import FMICallException
    master = Master(exported, tmp_path)
    with pytest.raises(FMICallException):  # DAC1's end code: 4 A, 50 N, the 5.1 mm end stop within 10 ms
        for _ in range(10):
            master.step(-32768, 0)
    assert master.log[-1][0] == 3 and master.log[-1][1].startswith("the stage left its model at t = ")
    master.close()


def test_a_bad_parameter_value_fails_the_initialization_naming_its_key(exported, tmp_path):
    from fmpy.fmi1 import FMICallException
    with pytest.raises(FMICallException, match="fatal"):  # pythonfmu: a Python exception is fmi2Fatal
        Master(exported, tmp_path, **{"mechanics.head_mass_kg": -1.0})


@pytest.mark.parametrize("args, message", [
    (["--out", "{tmp}"], "--out {tmp} is a folder; give a file name"),
    (["--out", "{tmp}/missing/stage.fmu"], "the folder {tmp}/missing does not exist"),
    (["--out", "{tmp}/stage.zip"], "the FMU file {tmp}/stage.zip must end in .fmu"),
    (["--out", "/proc/stage.fmu"], "cannot write the FMU /proc/stage.fmu"),
    (["--out", "{tmp}/stage.fmu", "--set", "mechanics.mass=0.1"], "unknown parameter 'mechanics.mass'"),
])
def test_export_refuses_bad_input_in_one_line(tmp_path, capsys, args, message):
    status, _, err = twin_cli(capsys, "export", "fmu", *[a.format(tmp=tmp_path) for a in args])
    assert status == 2  # main() returned: no exception, hence no traceback
    assert err.startswith("twin: error: ") and err.count("\n") == 1, err
    assert message.format(tmp=tmp_path) in err
    assert not list(tmp_path.iterdir())  # nothing half-written
