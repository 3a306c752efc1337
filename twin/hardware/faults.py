"""Scheduled hardware faults: what can break on the stage, when, for how long and how badly.

A ``Fault`` (frozen) is one scheduled fault: ``kind`` (a key of ``FAULT_KINDS``), ``start_s`` (s), an optional
``duration_s`` (s; None = to the end of the run) and an optional ``size`` in SI units (counts, V, N). The
command-line form ``KIND@T[:DURATION][=SIZE]`` (``wire-snag@1.5s:0.2s=5mN``, ``encoder-glitch@1.5s=50``,
``supply-sag@1s=8V``) is parsed in one place, ``parse_fault``.

``FaultSchedule`` applies a run's faults inside ``StageHardware`` (explicit state, ``reset()``):

- ``encoder-dropout``: the count freezes at its last value and the read head raises its alarm line (as a
  Renishaw read head's error output does when it loses the scale's signal);
- ``encoder-glitch`` (size: counts): the count jumps by ``size`` counts at ``start_s`` and keeps the offset
  (an incremental counter that miscounted never learns it); no alarm;
- ``dac1-stuck``, ``dac2-stuck``: the channel's output holds the code it had when the fault began;
- ``coil-open``: no current can flow (the drive's output runs to its compliance, which the drive reports);
- ``supply-sag`` (size: V): the drive's compliance voltage drops to ``size``;
- ``wire-snag`` (size: N): a force of ``size`` on the head along x, released after ``duration_s``.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from controllers.errors import ConfigError
from twin.units import parse_quantity


@dataclass(frozen=True)
class FaultKind:
    """What a kind of fault needs: the dimension of its size (None: it has none) and whether it lasts."""

    size_dimension: str | None
    size_unit: str  # how the size is reported in JSON
    lasts: bool  # False: a one-off event at start_s (no duration)
    help: str


FAULT_KINDS: dict[str, FaultKind] = {
    "encoder-dropout": FaultKind(None, "", True, "the count freezes, the read head's alarm line is raised"),
    "encoder-glitch": FaultKind("number", "counts", False, "the count jumps by SIZE counts, no alarm"),
    "dac1-stuck": FaultKind(None, "", True, "DAC1 holds its last code"),
    "dac2-stuck": FaultKind(None, "", True, "DAC2 holds its last code"),
    "coil-open": FaultKind(None, "", True, "no current can flow in the coil"),
    "supply-sag": FaultKind("voltage", "V", True, "the drive's compliance voltage drops to SIZE"),
    "wire-snag": FaultKind("force", "N", True, "a force of SIZE on the head, released after DURATION"),
}
_SYNTAX = "KIND@T[:DURATION][=SIZE], e.g. wire-snag@1.5s:0.2s=5mN, encoder-glitch@1.5s=50, supply-sag@1s=8V"
_FORM = re.compile(r"^\s*([a-z0-9-]+)\s*@\s*([^:=]+?)\s*(?::\s*([^=]+?)\s*)?(?:=\s*(.+?)\s*)?$")


@dataclass(frozen=True)
class Fault:
    """One scheduled fault (see the module docstring); checked on construction."""

    kind: str
    start_s: float
    duration_s: float | None = None
    size: float | None = None

    def __post_init__(self) -> None:
        spec = FAULT_KINDS.get(self.kind)
        if spec is None:
            raise ConfigError(f"unknown fault kind {self.kind!r}; choose one of {', '.join(FAULT_KINDS)}")
        start = _finite(self.start_s, f"{self.kind}: start time")
        if start < 0:
            raise ConfigError(f"{self.kind}: the start time must be >= 0 s, got {start:g} s")
        object.__setattr__(self, "start_s", start)
        if self.duration_s is not None:
            if not spec.lasts:
                raise ConfigError(f"{self.kind} is a one-off event at its start time; it takes no duration")
            duration = _finite(self.duration_s, f"{self.kind}: duration")
            if duration <= 0:
                raise ConfigError(f"{self.kind}: the duration must be > 0 s, got {duration:g} s")
            object.__setattr__(self, "duration_s", duration)
        if spec.size_dimension is None:
            if self.size is not None:
                raise ConfigError(f"{self.kind} takes no size (=SIZE), got {self.size!r}")
            return
        if self.size is None:
            raise ConfigError(f"{self.kind} needs a size: {self.kind}@T=SIZE in {spec.size_unit}")
        size = _finite(self.size, f"{self.kind}: size")
        if self.kind == "encoder-glitch" and (size != int(size) or size == 0):
            raise ConfigError(f"encoder-glitch: the jump must be a non-zero whole number of counts, got {size:g}")
        if self.kind == "supply-sag" and size < 0:
            raise ConfigError(f"supply-sag: the compliance voltage must be >= 0 V, got {size:g} V")
        object.__setattr__(self, "size", size)

    @property
    def end_s(self) -> float:
        return math.inf if self.duration_s is None else self.start_s + self.duration_s

    def to_json(self) -> dict:
        spec = FAULT_KINDS[self.kind]
        out = {"kind": self.kind, "start_s": self.start_s, "duration_s": self.duration_s}
        if spec.size_dimension is not None:
            out.update(size=self.size, unit=spec.size_unit)
        return out


def parse_fault(text: str, where: str = "") -> Fault:
    """A ``Fault`` from its command-line form ``KIND@T[:DURATION][=SIZE]`` (times and sizes with units); errors
    begin with ``where`` it was given (a scenario's ``faults``; argparse names ``--fault`` itself)."""
    prefix = f"{where}: " if where else ""
    match = _FORM.match(str(text))
    if not match:
        raise ConfigError(f"{prefix}{text!r} is not {_SYNTAX}")
    kind, start, duration, size = match.groups()
    if kind not in FAULT_KINDS:
        raise ConfigError(f"{prefix}unknown kind {kind!r}; choose one of {', '.join(FAULT_KINDS)}")
    dimension = FAULT_KINDS[kind].size_dimension
    if size is not None and dimension is not None:
        size = parse_quantity(size, dimension, name=f"{prefix}{kind} size")
    return Fault(kind, parse_quantity(start, "time", name=f"{prefix}{kind} start"),
                 None if duration is None else parse_quantity(duration, "time", name=f"{prefix}{kind} duration"),
                 size)  # a size given to a kind without one is refused by Fault


def faults_from(items) -> tuple[Fault, ...]:
    """Faults given as ``Fault``s, their command-line strings or JSON-like dicts, as a tuple ordered by start."""
    out = []
    if isinstance(items, (str, Fault, dict)):  # one fault given alone: 'coil-open@0.5s' is not seven faults
        items = (items,)
    for item in items or ():
        if isinstance(item, Fault):
            out.append(item)
        elif isinstance(item, str):
            out.append(parse_fault(item, where="faults"))
        elif isinstance(item, dict):
            unknown = set(item) - {"kind", "start_s", "duration_s", "size", "unit"}
            if unknown or "kind" not in item or "start_s" not in item:
                raise ConfigError(f"a fault needs kind and start_s (optional duration_s, size), got {item!r}")
            out.append(Fault(item["kind"], item["start_s"], item.get("duration_s"), item.get("size")))
        else:
            raise ConfigError(f"a fault is a Fault, a string {_SYNTAX} or a dict, got {type(item).__name__}")
    return tuple(sorted(out, key=lambda f: f.start_s))


def _finite(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be finite, got {value!r}")
    return v


class FaultSchedule:
    """A run's faults as the hardware applies them, sample by sample (state explicit, ``reset()``)."""

    def __init__(self, faults: tuple[Fault, ...], sample_time_s: float) -> None:
        self.faults = faults
        self.kinds = tuple(dict.fromkeys(f.kind for f in faults))
        self.sample_time_s = sample_time_s
        self.reset()

    def reset(self) -> None:
        self.frozen_count: int | None = None
        self.last_count = 0
        self.alarm = False

    def __bool__(self) -> bool:
        return bool(self.faults)

    def _active(self, kind: str, t: float) -> Fault | None:
        eps = 1e-9 * self.sample_time_s  # t is k Ts: a fault at 1.5 s begins at the sample t = 1.5 s
        return next((f for f in self.faults if f.kind == kind and f.start_s - eps <= t < f.end_s - eps), None)

    def active_kinds(self, t: float) -> list[str]:
        """The kinds acting in the sample that starts at ``t`` (a one-off glitch in the sample it happens)."""
        eps = 1e-9 * self.sample_time_s
        return [f.kind for f in self.faults if f.start_s - eps <= t
                and t < (f.end_s if FAULT_KINDS[f.kind].lasts else f.start_s + self.sample_time_s) - eps]

    def encoder(self, count: int, t: float) -> int:
        """The count the card reads at ``t`` for the head's true ``count``; sets ``alarm``."""
        eps = 1e-9 * self.sample_time_s
        count += sum(int(f.size) for f in self.faults if f.kind == "encoder-glitch" and f.start_s - eps <= t)
        if self._active("encoder-dropout", t):
            if self.frozen_count is None:
                self.frozen_count = self.last_count
            self.alarm = True
            return self.frozen_count
        self.frozen_count, self.alarm = None, False
        self.last_count = count
        return count

    def codes(self, codes: tuple[int, int], held: tuple[int, int], t: float) -> tuple[int, int]:
        """The codes the DACs output: a stuck channel keeps its ``held`` code (the one of the last sample)."""
        c1 = held[0] if self._active("dac1-stuck", t) else codes[0]
        c2 = held[1] if self._active("dac2-stuck", t) else codes[1]
        return c1, c2

    def coil_open(self, t: float) -> bool:
        return self._active("coil-open", t) is not None

    def compliance_voltage_V(self, t: float, normal_V: float) -> float:
        sag = self._active("supply-sag", t)
        return normal_V if sag is None else min(normal_V, sag.size)

    def head_force_N(self, t: float) -> float:
        eps = 1e-9 * self.sample_time_s
        return sum(f.size for f in self.faults if f.kind == "wire-snag" and f.start_s - eps <= t < f.end_s - eps)
