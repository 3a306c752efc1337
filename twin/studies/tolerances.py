"""Part-to-part tolerances and their draws: which plant and electronics parameters vary from stage to stage,
by how much (``assets/tolerances.toml``, each with its source), and quasi-random samples of them.

A ``Tolerance`` is a uniform interval about the parameter's nominal value, which is the parameter set's at
run time (``TwinParams.default()`` plus overrides), so the tolerances follow any change of the defaults.
``draw(tolerances, n, seed)`` samples the unit cube with ``scipy.stats.qmc`` (scrambled Sobol' or Latin
hypercube, seeded) and maps it onto the intervals. ``unit_overrides`` turns one draw into a run's parameter
overrides, and pins the controller's model (``control.*``) to the nominal plant, as on a production line
where every stage ships with the same controller.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import qmc

from controllers.errors import ConfigError
from twin import resources
from twin.params import TwinParams, read_toml

DEFAULT_TOLERANCES = "tolerances.toml"  # in assets/
SAMPLERS = ("sobol", "lhs")
# what the controller believes of the plant parameters it models by reference; None there means "the
# plant's value", which a drawn plant would carry along, so a study pins it to the nominal value (the
# identified m, c, k are values of their own, control.model_*, and need no pin)
CONTROLLER_KNOWLEDGE = {"drive.transconductance_A_per_V": "control.transconductance_A_per_V",
                        "drive.offset_A": "control.drive_offset_A"}


@dataclass(frozen=True)
class Tolerance:
    """A parameter drawn uniformly on ``nominal + [low, high]`` (in its unit), with the interval's source."""

    name: str
    nominal: float
    low: float
    high: float
    source: str

    @property
    def bounds(self) -> tuple[float, float]:
        return self.nominal + self.low, self.nominal + self.high

    def value(self, u: float) -> float:
        """The parameter at ``u`` in [0, 1] of the interval."""
        lo, hi = self.bounds
        return lo + u * (hi - lo)

    def describe(self) -> dict[str, Any]:
        lo, hi = self.bounds
        return {"name": self.name, "nominal": self.nominal, "low": lo, "high": hi, "source": self.source}


def nominal_values(params: TwinParams) -> dict[str, float]:
    """The plant's real-valued parameters a tolerance may name, with their nominal values (R2 = A RF if unset);
    not the controller's (control.*) and not the integrator's timestep, which no part sets."""
    values = {}
    for key, value, _ in params.describe():
        if key.startswith("control.") or key == "mechanics.physics_timestep_s":
            continue
        if key == "summing.r2_ohm" and value is None:
            value = params.control.gain_A * params.summing.rf_ohm
        if is_dataclass(value):  # a disturbance: its level and offset
            values.update({f"{key}.{f.name}": float(getattr(value, f.name)) for f in fields(value)
                           if isinstance(getattr(value, f.name), float)})
        elif isinstance(value, float):
            values[key] = value
    return values


def load_tolerances(params: TwinParams, path: str | Path | None = None) -> list[Tolerance]:
    """The tolerances of ``path`` (default ``assets/tolerances.toml``) about ``params``' nominal values."""
    path = Path(path) if path is not None else resources.assets_dir() / DEFAULT_TOLERANCES
    data = read_toml(path, "tolerance")
    entries = dict(_leaves(data))
    if not entries:
        raise ConfigError(f"{path}: no tolerances; give tables like [\"summing.r1_ohm\"] with relative = 0.01")
    nominal = nominal_values(params)
    unknown = sorted(set(entries) - set(nominal))
    if unknown:
        raise ConfigError(f"{path}: unknown tolerance name(s) {unknown}; valid names: {', '.join(sorted(nominal))}")
    tolerances = [_tolerance(name, nominal[name], entry, path) for name, entry in entries.items()]
    for t in tolerances:  # both ends must be valid parameter values
        for end in t.bounds:
            try:
                params.with_overrides({t.name: end})
            except ConfigError as exc:
                raise ConfigError(f"{path}: {t.name}: the interval [{t.bounds[0]:g}, {t.bounds[1]:g}] leaves "
                                  f"the parameter's range ({exc})") from None
    return tolerances


def _leaves(data: dict[str, Any], prefix: str = ""):
    """(dotted name, table) for every table that holds a tolerance, quoted (["a.b"]) or nested ([a.b])."""
    for key, value in data.items():
        if not isinstance(value, dict):
            raise ConfigError(f"tolerance {prefix + key} must be a table like {{ relative = 0.01, source = ... }}")
        if value.keys() & {"relative", "absolute", "low", "high"}:
            yield prefix + key, value
        else:
            yield from _leaves(value, prefix + key + ".")


def _tolerance(name: str, nominal: float, entry: dict[str, Any], path: Path) -> Tolerance:
    allowed = {"relative", "absolute", "low", "high", "source"}
    if set(entry) - allowed:
        raise ConfigError(f"{path}: {name}: unknown key(s) {sorted(set(entry) - allowed)}; allowed: {sorted(allowed)}")
    forms = [k for k in ("relative", "absolute") if k in entry] + (["low/high"] if {"low", "high"} & set(entry) else [])
    if len(forms) != 1:
        raise ConfigError(f"{path}: {name}: give exactly one of relative = r, absolute = a, or low = l with high = h; "
                          f"got {forms or 'none'}")

    def number(key: str) -> float:
        v = entry.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{path}: {name}: {key} must be a finite number, got {v!r}")
        return float(v)

    if "relative" in entry or "absolute" in entry:
        key = forms[0]
        width = number(key)
        if width < 0:
            raise ConfigError(f"{path}: {name}: {key} must be >= 0 (a half-width), got {width:g}")
        half = width * abs(nominal) if key == "relative" else width
        if key == "relative" and width >= 1:
            raise ConfigError(f"{path}: {name}: relative must be in [0, 1) (a half-width; 1 would reach zero), "
                              f"got {width:g}")
        low, high = -half, half
    else:
        low, high = number("low"), number("high")
        if low > high:
            raise ConfigError(f"{path}: {name}: low ({low:g}) must not exceed high ({high:g})")
    source = entry.get("source")
    if not isinstance(source, str) or not source.strip():
        raise ConfigError(f"{path}: {name}: every tolerance needs its source = \"...\" (a paper section, or "
                          "'assumed: why')")
    return Tolerance(name, nominal, low, high, source)


def draw(tolerances: list[Tolerance], n: int, *, seed: int = 0, sampler: str = "sobol") -> np.ndarray:
    """``n`` draws (rows) of every tolerance (columns), quasi-random and seeded; values in parameter units."""
    if sampler not in SAMPLERS:
        raise ConfigError(f"sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    d = len(tolerances)
    engine = qmc.Sobol(d, scramble=True, seed=seed) if sampler == "sobol" else qmc.LatinHypercube(d, seed=seed)
    with warnings.catch_warnings():  # Sobol' balance is best at powers of two; any n is still a valid design
        warnings.simplefilter("ignore", UserWarning)
        u = engine.random(n)
    return np.column_stack([[t.value(x) for x in u[:, j]] for j, t in enumerate(tolerances)])


def unit_overrides(tolerances: list[Tolerance], values: np.ndarray, params: TwinParams) -> dict[str, Any]:
    """A run's overrides for one draw: the drawn plant, and the controller's model pinned to the nominal one."""
    overrides: dict[str, Any] = {t.name: float(v) for t, v in zip(tolerances, values)}
    for plant_key, control_key in CONTROLLER_KNOWLEDGE.items():
        section, field_name = control_key.split(".")
        if getattr(getattr(params, section), field_name) is None:
            overrides[control_key] = _get(params, plant_key)
    return overrides


def _get(params: TwinParams, key: str) -> float:
    obj: Any = params
    for part in key.split("."):
        obj = getattr(obj, part)
    return float(obj)
