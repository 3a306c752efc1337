"""``twin export fmu``: write the stage (``twin.interop.fmu.StageTwin``) as an FMI 2.0 co-simulation FMU file.

The FMU carries the exported parameter overrides (``--params``/``--set``, files they name included), its slave
script and pythonfmu's wrapper library, but no Python: at run time it imports ``twin`` from the process that loads
it. ``runtime_environment`` says what that process needs; ``modelDescription.xml`` gets the units (FMI 2.0
``UnitDefinitions``) and start values that round-trip exactly.
"""
from __future__ import annotations

import importlib.util
import json
import os
import shutil
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from controllers.errors import ConfigError
from twin.params import PATH_PARAMETERS, TwinParams
from twin.resources import ASSET_PREFIX
from twin.version import __version__

SCRIPT = "stage_twin_fmu"  # the slave module inside the FMU (pythonfmu imports it from the FMU's resources)
# The slave module: a host that is not a Python with twin (a C tool, Python preloaded) gets the exporting environment's
# site-packages as a site folder, so that its .pth files (an editable install's among them) are read.
# pythonfmu 0.7.0 runs this module's code again at every fmi2Instantiate and then releases a reference to the module's
# namespace it never took: the second instance in a process would find the namespace freed. Each run holds one.
SHIM = """import importlib.util
import site

globals().setdefault("_held_by_pythonfmu", []).append(globals())
if importlib.util.find_spec("twin") is None:
    site.addsitedir({site!r})
from twin.interop.fmu import {model}  # noqa: E402,F401  (the slave pythonfmu instantiates)
"""
# FMI 2.0 units by their SI base-unit exponents
BASE_UNITS = {"m": {"m": 1}, "m/s2": {"m": 1, "s": -2}, "kg": {"kg": 1}, "A": {"A": 1},
              "N": {"kg": 1, "m": 1, "s": -2}, "N/m": {"kg": 1, "s": -2}, "N.s/m": {"kg": 1, "s": -1}, "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
              "1": {}}


def runtime_environment() -> dict[str, str]:
    """What a process needs to run the FMU on this machine: this Python, its packages, and (for a host that is
    not Python) the shared libpython to preload. ``ConfigError`` if pythonfmu or its binary for here is missing."""
    if importlib.util.find_spec("pythonfmu") is None:
        raise ConfigError("exporting an FMU needs pythonfmu: pip install 'stage-twin[fmu]'")
    from pythonfmu import FmuBuilder
    if not FmuBuilder.has_binary():
        raise ConfigError(f"pythonfmu has no FMU binary for this platform ({sys.platform}); FMUs can be exported "
                          "on Linux and Windows x86-64")
    libdir, library = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    shared = sysconfig.get_config_var("Py_ENABLE_SHARED") and libdir and library and Path(libdir, library).is_file()
    return {"python": sys.executable, "PYTHONHOME": sys.base_prefix, "site": sysconfig.get_paths()["purelib"],
            "LD_PRELOAD": str(Path(libdir, library)) if shared else ""}


def runtime_note(env: dict[str, str]) -> str:
    """How to run the FMU with ``env`` (``runtime_environment``), as ``twin export fmu`` prints it."""
    external = (f"other FMI tools: start them with LD_PRELOAD={env['LD_PRELOAD']} PYTHONHOME={env['PYTHONHOME']} "
                f"(the FMU then imports twin from {env['site']})" if env["LD_PRELOAD"] else
                "other FMI tools cannot load it: this Python has no shared libpython (build one with "
                "--enable-shared)")
    return (f"the FMU runs Python and imports stage-twin {__version__} from the process that loads it: from FMPy, "
            f"run FMPy with {env['python']}; {external}")


def export_fmu(out: str | Path, overrides: dict[str, Any] | None = None, *, seed: int = 0) -> Path:
    """Write the FMU to ``out`` (``*.fmu``) with the parameter ``overrides`` (dotted keys) as its defaults."""
    out = Path(out)
    if out.suffix.lower() != ".fmu":
        raise ConfigError(f"the FMU file {out} must end in .fmu")
    env = runtime_environment()
    overrides = dict(overrides or {})
    params = TwinParams.default().with_overrides(overrides)  # unknown keys and bad values fail here
    from pythonfmu import FmuBuilder

    from twin.interop.fmu import MODEL_NAME, OUTPUT_UNITS, PARAMETERS, SETTINGS_FILE, parameter_value
    with tempfile.TemporaryDirectory(prefix="twin_fmu_") as tmp:
        folder = Path(tmp)
        files = {}  # parameter files travel in the FMU: the path they had here means nothing where it runs
        for key in PATH_PARAMETERS:
            value = overrides.get(key)
            if isinstance(value, str) and value.strip().lower() not in ("", "none") \
                    and not value.startswith(ASSET_PREFIX):
                files[key] = f"{key}{Path(value).suffix}"
                shutil.copyfile(params.resolve(value), folder / files[key])
        settings = {"twin_version": __version__, "overrides": overrides, "seed": seed, "files": files}
        (folder / SETTINGS_FILE).write_text(json.dumps(settings))
        docs = folder / "documentation"
        docs.mkdir()
        (docs / "runtime.txt").write_text(runtime_note(env) + "\n")
        script = folder / f"{SCRIPT}.py"
        script.write_text(SHIM.format(site=env["site"], model=MODEL_NAME))
        saved_path = list(sys.path)
        try:
            built = FmuBuilder.build_FMU(script, dest=folder / f"{MODEL_NAME}.fmu", documentation_folder=docs,
                                         project_files=[folder / SETTINGS_FILE, *(folder / f for f in files.values())])
        finally:  # the builder leaves the script's folder on sys.path and the script in sys.modules
            sys.path[:] = saved_path
            sys.modules.pop(SCRIPT, None)
        partial = out.with_name(f".{out.name}.partial")  # beside out: os.replace is then atomic
        try:
            _complete_description(built, partial, {**PARAMETERS, **OUTPUT_UNITS},
                                  {key: repr(parameter_value(params, key)) for key in PARAMETERS})
            os.replace(partial, out)
        except OSError as exc:
            raise ConfigError(f"cannot write the FMU {out}: {exc.strerror}") from None
        finally:  # a failed export leaves no half-written FMU behind
            partial.unlink(missing_ok=True)
    return out


def _complete_description(fmu: Path, out: Path, units: dict[str, str], starts: dict[str, str]) -> None:
    """Copy ``fmu`` to ``out`` with what pythonfmu leaves out of its modelDescription.xml: ``units`` (variable name:
    FMI unit) declared and set, the outputs as the InitialUnknowns FMI 2.0 requires, and the ``starts`` of Real
    parameters written exactly (pythonfmu prints 16 digits, a double needs 17)."""
    with zipfile.ZipFile(fmu) as src:
        root = ET.fromstring(src.read("modelDescription.xml"))
        definitions = ET.Element("UnitDefinitions")
        for name in sorted(set(units.values())):
            ET.SubElement(ET.SubElement(definitions, "Unit", name=name), "BaseUnit",
                          {k: str(v) for k, v in BASE_UNITS[name].items()})
        root.insert(list(root).index(root.find("CoSimulation")) + 1, definitions)
        for variable in root.iter("ScalarVariable"):
            real = variable.find("Real")
            name = variable.get("name")
            if real is not None and name in units:
                real.set("unit", units[name])
            if real is not None and name in starts:
                real.set("start", starts[name])
        structure = root.find("ModelStructure")
        initial = ET.Element("InitialUnknowns")
        for unknown in structure.find("Outputs"):
            ET.SubElement(initial, "Unknown", index=unknown.get("index"))
        structure.insert(list(structure).index(structure.find("Outputs")) + 1, initial)
        ET.indent(root)
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
            for item in src.infolist():
                data = src.read(item) if item.filename != "modelDescription.xml" else \
                    ET.tostring(root, encoding="UTF-8", xml_declaration=True)
                dst.writestr(item.filename, data)
