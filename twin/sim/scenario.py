"""One run of the twin, completely described: ``Scenario`` (a frozen dataclass, picklable, loadable from TOML).

A scenario holds the trajectory, the duration (s), the controller (PID by default, or ZPETC, ILC, a user's
own) and its per-run choices (Kp, Ki, Kd, the e-coil, its gain A, the force-to-current block), the seed of the run's noise, the metrics' transient (s),
parameter overrides (dotted keys, as ``--set``), a label, scheduled ``faults`` (``twin.hardware.faults.Fault``s,
or their strings ``"wire-snag@1.5s:0.2s=5mN"``) and ``safety`` (the safety layer: None = on when faults are
scheduled, the paper's runs have none). It is what the CLI builds from its options,
what ``Twin.run`` takes and what a sweep ships to its workers. ``None`` means "the parameter set's value".

TOML form (numbers in SI units, or strings with a unit suffix as on the command line)::

    [trajectory]
    kind = "sine"            # sine | step | staircase | random | file (a file needs path = "ref.csv")
    amplitude = "0.5mm"      # a sine's defaults, as for twin run sine: 0.5mm, 1Hz
    frequency = "10Hz"

    [run]
    duration = "3s"          # optional, default 3s as for twin run; ramp_in = "0.2s" gives a smooth start
    ecoil = true
    seed = 0
    faults = ["wire-snag@1.5s:0.2s=5mN"]   # optional; safety = true/false (default: on with faults)

    [controller]
    kp = 175

    [parameters]             # overrides, as in a --params file
    control.kd = 0.5
"""
from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Any

from controllers.errors import ConfigError, check_range
from controllers.pid import check_gain
from twin.hardware.faults import Fault, faults_from
from twin.params import anchor_path, anchor_paths, check_gain_A, flatten_overrides, parse_bool, read_toml
from twin.sim.trajectories import FileReference, RandomPath, Sine, Staircase, Step, Trajectory
from twin.units import parse_quantity

TRAJECTORIES: dict[str, type[Trajectory]] = {"sine": Sine, "step": Step, "staircase": Staircase,
                                             "random": RandomPath, "file": FileReference}
# the dimension of each trajectory field, for values given with a unit suffix
_DIMENSIONS = {"amplitude": "length", "offset": "length", "height": "length", "step_height": "length",
               "frequency": "frequency", "bandwidth": "frequency", "speed": "speed", "start": "time",
               "dwell": "time", "fade": "time"}

MAX_DURATION_S = 3600.0
DEFAULT_DURATION_S = 3.0  # s: a scenario file without [run] duration runs as long as `twin run` does by default


def check_duration(duration_s: float, sample_time_s: float) -> float:
    """A run's length, from one sample of the loop to an hour: the one range every run is held to."""
    return check_range("duration", duration_s, sample_time_s, MAX_DURATION_S, unit="s",
                       hint="give e.g. --duration 3s (duration = \"3s\" in a scenario file)")


# the controller's per-run choices, each a ``control.*`` key of the parameter set
CONTROLLER_CHOICES = ("kp", "ki", "kd", "gain_A", "force_to_current")


@dataclass(frozen=True)
class Scenario:
    """A run: trajectory, ``duration`` (s), controller choices, seed, overrides (see the module docstring)."""

    trajectory: Trajectory
    duration: float
    ecoil: bool = True
    seed: int = 0
    kp: float | None = None
    ki: float | None = None
    kd: float | None = None
    gain_A: float | None = None
    force_to_current: bool | None = None
    transient_s: float | None = None
    overrides: tuple[tuple[str, Any], ...] = ()
    label: str = ""
    controller: Any = None  # "pid" (None), "zpetc", "ilc", or a picklable factory (see Twin.run)
    iterations: int | None = None  # trials of a learning controller
    faults: tuple[Fault, ...] = ()  # a list, strings or dicts are accepted and stored as a tuple of Faults
    safety: bool | None = None  # the safety layer; None: on when faults are scheduled

    def __post_init__(self) -> None:
        if not isinstance(self.trajectory, Trajectory):
            raise ConfigError(f"trajectory must be a twin trajectory (Sine, Step, ...), got "
                              f"{type(self.trajectory).__name__}")
        if isinstance(self.duration, bool) or not isinstance(self.duration, (int, float)) \
                or not math.isfinite(self.duration):
            raise ConfigError(f"duration must be a number of seconds, got {self.duration!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not isinstance(self.ecoil, bool):  # None is not "off": it would run coil-only without a word
            raise ConfigError(f"ecoil must be True (coil + e-coil, the default) or False (coil only), got "
                              f"{self.ecoil!r}")
        if self.force_to_current is not None and not isinstance(self.force_to_current, bool):
            raise ConfigError(f"force_to_current must be true or false, got {self.force_to_current!r}")
        for name in ("kp", "ki", "kd", "gain_A", "transient_s"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{name} must be a number, got {value!r}")
            if name in ("kp", "ki", "kd"):
                check_gain(name, value)
            elif name == "gain_A":
                check_gain_A(value)
            elif not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
        object.__setattr__(self, "faults", faults_from(self.faults))
        late = [f for f in self.faults if f.start_s >= self.duration]
        if late and self.duration > 0:  # else the run refuses the duration itself (check_duration)
            raise ConfigError(f"fault {late[0].kind} starts at {late[0].start_s:g} s, not before the run's end "
                              f"({self.duration:g} s)")
        if self.safety is not None and not isinstance(self.safety, bool):
            raise ConfigError(f"safety must be true, false or None, got {self.safety!r}")
        self._fold_controller_choices()

    def _fold_controller_choices(self) -> None:
        """The run's controller choices have one home, the parameter set's ``control.*`` keys: a choice given as
        a keyword (``kp=175``) is stored among the overrides, and an override of one shows as the keyword; both
        at once with different values is refused."""
        overrides = dict(flatten_overrides(self.overrides) if isinstance(self.overrides, dict) else self.overrides)
        for name in CONTROLLER_CHOICES:
            key, value = f"control.{name}", getattr(self, name)
            if value is not None and key in overrides and overrides[key] != value:
                raise ConfigError(f"{name} = {value!r} and the override {key} = {overrides[key]!r} disagree; "
                                  "give one of them")
            if value is not None:
                overrides[key] = value
            object.__setattr__(self, name, overrides.get(key))
        object.__setattr__(self, "overrides", tuple(sorted(overrides.items())))

    @classmethod
    def from_toml(cls, path: str | Path) -> "Scenario":
        """A scenario from a TOML file (see the module docstring); errors name the file and the key."""
        path = Path(path)
        data = read_toml(path, "scenario")
        unknown = set(data) - {"trajectory", "run", "controller", "parameters"}
        if unknown:
            raise ConfigError(f"{path}: unknown table(s) {sorted(unknown)}; use [trajectory], [run], "
                              "[controller], [parameters]")
        run, ctrl = dict(data.get("run", {})), dict(data.get("controller", {}))
        allowed_run = {"duration", "ecoil", "seed", "transient", "ramp_in", "label", "faults", "safety"}
        allowed_ctrl = {"kind", "kp", "ki", "kd", "gain_A", "force_to_current", "iterations"}
        for table, keys, allowed in (("run", run, allowed_run), ("controller", ctrl, allowed_ctrl)):
            if set(keys) - allowed:
                raise ConfigError(f"{path}: unknown key(s) {sorted(set(keys) - allowed)} in [{table}]; "
                                  f"allowed: {sorted(allowed)}")
        bools = {k: parse_bool(v, f"{path}: {k}") for k, v in {**run, **ctrl}.items()
                 if k in ("ecoil", "force_to_current", "safety")}
        seed = run.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ConfigError(f"{path}: seed must be a non-negative integer, got {seed!r}")
        try:
            duration = parse_quantity(run.get("duration", DEFAULT_DURATION_S), "time", name="duration")
            trajectory = trajectory_from_table(dict(data.get("trajectory", {})), where=str(path), folder=path.parent,
                                               until_s=duration)
            ramp_in = parse_quantity(run.get("ramp_in", 0.0), "time", name="ramp_in")
            return cls(trajectory.with_ramp_in(ramp_in), duration,
                       ecoil=bools.get("ecoil", True), seed=seed,
                       kp=_number(ctrl, "kp"), ki=_number(ctrl, "ki"), kd=_number(ctrl, "kd"),
                       gain_A=_number(ctrl, "gain_A"), force_to_current=bools.get("force_to_current"),
                       transient_s=(parse_quantity(run["transient"], "time", name="transient")
                                    if "transient" in run else None),
                       overrides=anchor_paths(flatten_overrides(data.get("parameters", {})), path.parent),
                       label=str(run.get("label", "")),
                       controller=ctrl.get("kind"), iterations=ctrl.get("iterations"),
                       faults=_fault_list(run.get("faults", []), path), safety=bools.get("safety"))
        except ConfigError as exc:  # name the file, once
            if str(exc).startswith(f"{path}:"):
                raise
            raise ConfigError(f"{path}: {exc}") from None

    @property
    def safety_on(self) -> bool:
        return bool(self.faults) if self.safety is None else self.safety

    def describe(self) -> dict[str, Any]:
        """JSON-ready: every field, the trajectory as its description."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["trajectory"] = self.trajectory.describe()
        out["overrides"] = dict(self.overrides)
        out["faults"] = [f.to_json() for f in self.faults]
        return out


def _fault_list(items: Any, path: Path) -> list:
    if not isinstance(items, list):
        raise ConfigError(f"{path}: faults must be a list of strings like \"wire-snag@1.5s:0.2s=5mN\", got {items!r}")
    return items


def _number(table: dict, key: str) -> float | None:
    return None if key not in table else parse_quantity(table[key], "number", name=key)


def trajectory_from_table(table: dict[str, Any], *, where: str = "trajectory", folder: str | Path = ".",
                          until_s: float | None = None) -> Trajectory:
    """A trajectory from ``{"kind": "sine", "amplitude": "0.5mm", ...}`` (numbers SI, or strings with units); a
    relative ``path`` (a CSV reference) is from ``folder``, the scenario file's, and is read up to ``until_s``
    (the run's duration: ``FileReference.until_s``)."""
    kind = table.pop("kind", None)
    if kind not in TRAJECTORIES:
        raise ConfigError(f"{where}: [trajectory] kind must be one of {sorted(TRAJECTORIES)}, got {kind!r}")
    cls = TRAJECTORIES[kind]
    accepted = {f.name for f in fields(cls) if f.init} - {"until_s"}  # the run's duration, not a key of the file
    if set(table) - accepted:
        raise ConfigError(f"{where}: unknown key(s) {sorted(set(table) - accepted)} for a {kind}; "
                          f"allowed: {sorted(accepted)}")
    missing = [f.name for f in fields(cls) if f.init and f.default is MISSING and f.name not in table]
    if missing:
        raise ConfigError(f"{where}: [trajectory] {' and '.join(missing)} {'is' if len(missing) == 1 else 'are'} "
                          f"required for kind = {kind!r}" + (", e.g. path = \"ref.csv\" (columns time_s,position_m)"
                                                             if missing == ["path"] else ""))
    values = {}
    for key, value in table.items():
        if key == "path":
            values[key] = anchor_path(str(value), folder, f"{where}: [trajectory] path")
        elif key in ("seed", "steps", "components"):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{where}: {key} must be an integer, got {value!r}")
            values[key] = value
        else:
            values[key] = parse_quantity(value, _DIMENSIONS.get(key, "number"), name=key)
    if cls is FileReference:
        values["until_s"] = until_s
    return cls(**values)
