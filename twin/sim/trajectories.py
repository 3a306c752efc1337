"""Reference trajectories r(t) in metres: sine, the 5 mm step as a ramp, a staircase, a seeded random path,
and a CSV file. ``validate`` checks that it stays inside the stroke and below the encoder's speed limit,
both from the parameter set (``mechanics.stroke_m``, ``encoder.max_speed_m_per_s``).

A trajectory is a frozen dataclass with ``position(t)`` (vectorized over a numpy array of times, s)
and ``validate(duration_s, stroke_m=..., max_speed_m_per_s=..., sample_time_s=...)``, which raises
``ConfigError`` naming the offending parameter; it also refuses what the sampled loop cannot represent (a sine
or a random path's bandwidth at or above Nyquist, a stair shorter than a sample).
``trajectory.with_ramp_in(seconds)`` gives any of them a smooth start from rest (``RampIn``), for
references that start away from the stage's rest position r = 0 (a sine with an offset, a CSV at 3 mm).
"""
from __future__ import annotations

import csv
import math
from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers.errors import ConfigError, check_positive, check_range, text_lines



def option(default, dimension: str, help: str, *, flag: str | None = None, low: int = 0):
    """A trajectory field that ``twin run`` exposes as an option: its ``dimension`` (a unit dimension of
    ``twin.units``, e.g. "length", or "count" for a whole number), its help text, and its flag (default
    ``--field-name``); a count's smallest value ``low``. The command line is built from these fields alone."""
    return field(default=default, metadata={"dimension": dimension, "help": help, "flag": flag, "low": low})


class Trajectory:
    """Base: subclasses define ``position(t)``; ``validate`` checks stroke and speed over a duration."""

    name = "trajectory"
    ramp_in_s = 0.0  # s: the smooth start from rest (``RampIn``); none for a plain trajectory

    def position(self, t: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def with_ramp_in(self, duration_s: float) -> "Trajectory":
        """This trajectory blended in from rest over ``duration_s`` seconds (see ``RampIn``); 0 keeps it as is, a
        negative time is refused."""
        return self if duration_s == 0 else RampIn(self, duration_s)

    def _speed_hint(self, duration_s: float, max_speed_m_per_s: float, sample_time_s: float) -> str:
        return "reduce amplitude or frequency"

    def validate(self, duration_s: float, *, stroke_m: float, max_speed_m_per_s: float,
                 sample_time_s: float) -> None:
        check_positive("duration", duration_s, unit="s", hint="give e.g. --duration 3s")
        # checked on the loop's own grid (the timebase the run samples r on): a sine's speed from differences on
        # it is exact to (w Ts)^2 / 24
        t = np.arange(0.0, duration_s + sample_time_s, sample_time_s)
        r = self.position(t)
        if not np.all(np.isfinite(r)):
            raise ConfigError(f"{self.name}: the reference contains NaN or infinite values")
        peak = float(np.max(np.abs(r)))
        if peak > stroke_m * (1 + 1e-9):
            raise ConfigError(f"{self.name}: the reference reaches {peak * 1e3:.4g} mm, beyond the "
                              f"+-{stroke_m * 1e3:g} mm stroke; "
                              "reduce the amplitude or offset")
        speed = float(np.max(np.abs(np.diff(r)))) / sample_time_s if r.size > 1 else 0.0
        if speed > max_speed_m_per_s * (1 + 1e-6):
            raise ConfigError(f"{self.name}: the reference moves at up to {speed:.4g} m/s, faster than the encoder's "
                              f"{max_speed_m_per_s:g} m/s; {self._speed_hint(duration_s, max_speed_m_per_s, sample_time_s)}")

    def describe(self) -> dict:
        return {"name": self.name, **{k: v for k, v in self.__dict__.items() if not k.startswith("_")}}


@dataclass(frozen=True)
class Sine(Trajectory):
    """r = offset + amplitude * sin(2 pi f t): starts at the offset, as the paper's Figs. 9-10. The defaults
    (0.5 mm, 1 Hz) are Table 1's first row, and those of ``twin run sine`` and a scenario file."""

    amplitude: float = option(0.5e-3, "length", "default 0.5mm (as in a scenario file)")
    frequency: float = option(1.0, "frequency", "default 1Hz (as in a scenario file)")
    offset: float = option(0.0, "length", "default 0")
    name: str = field(default="sine", init=False)

    def __post_init__(self) -> None:
        check_range("amplitude", self.amplitude, 0.0, 1.0, unit="m")
        check_positive("frequency", self.frequency, unit="Hz")
        check_range("offset", self.offset, -1.0, 1.0, unit="m")

    def position(self, t: np.ndarray) -> np.ndarray:
        return self.offset + self.amplitude * np.sin(2.0 * math.pi * self.frequency * np.asarray(t, float))

    def validate(self, duration_s: float, *, stroke_m: float, max_speed_m_per_s: float,
                 sample_time_s: float) -> None:
        speed = 2.0 * math.pi * self.frequency * self.amplitude  # the continuous peak: samples may alias it
        if speed > max_speed_m_per_s * (1 + 1e-6):
            raise ConfigError(f"{self.name}: the reference moves at up to {speed:.4g} m/s (2 pi f A), faster than "
                              f"the encoder's {max_speed_m_per_s:g} m/s; reduce amplitude or frequency")
        _check_below_nyquist(self.name, self.frequency, sample_time_s, "--frequency")
        super().validate(duration_s, stroke_m=stroke_m, max_speed_m_per_s=max_speed_m_per_s,
                         sample_time_s=sample_time_s)


@dataclass(frozen=True)
class Step(Trajectory):
    """A step of ``height`` made a ramp at ``speed`` (Sec. 4.3: 5 mm at 0.0625 m/s), starting at ``start``."""

    height: float = option(5e-3, "length", "default 5mm")
    speed: float = option(0.0625, "speed", "ramp speed, default 0.0625m/s")
    start: float = option(0.1, "time", "default 0.1s")
    name: str = field(default="step", init=False)

    def __post_init__(self) -> None:
        check_range("height", self.height, -1.0, 1.0, unit="m")
        check_positive("speed", self.speed, unit="m/s")
        check_range("start", self.start, 0.0, 1e6, unit="s")

    @property
    def ramp_end_s(self) -> float:
        return self.start + abs(self.height) / self.speed

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        return np.sign(self.height) * np.clip((t - self.start) * self.speed, 0.0, abs(self.height))


@dataclass(frozen=True)
class Staircase(Trajectory):
    """Steps of ``step_height`` every ``dwell`` seconds from ``base`` (m): ``steps`` up, then the same down (Fig. 12)."""

    step_height: float = option(10e-9, "length", "default 10nm")
    dwell: float = option(0.2, "time", "default 0.2s")
    steps: int = option(5, "count", "steps up (then as many down), default 5", low=1)
    start: float = 0.5
    base: float = 0.0
    name: str = field(default="staircase", init=False)

    def __post_init__(self) -> None:
        check_range("step_height", self.step_height, 1e-10, 1.0, unit="m")
        check_positive("dwell", self.dwell, unit="s")
        if isinstance(self.steps, bool) or not float(self.steps).is_integer():
            raise ConfigError(f"steps must be a whole number of stairs, got {self.steps!r}")
        check_range("steps", self.steps, 1, 10000)
        check_range("start", self.start, 0.0, 1e6, unit="s")
        check_range("base", self.base, -1.0, 1.0, unit="m")

    def level(self, t: np.ndarray) -> np.ndarray:
        """Index of the stair (0 = start level) at each time."""
        k = np.floor((np.asarray(t, float) - self.start) / self.dwell) + 1
        k = np.clip(k, 0, 2 * self.steps)
        return np.where(k <= self.steps, k, 2 * self.steps - k)

    def position(self, t: np.ndarray) -> np.ndarray:
        return self.base + self.step_height * self.level(t)

    def settling(self, t: np.ndarray, after_s: float) -> np.ndarray:
        """True at the times within ``after_s`` (s) after a stair's change (the 2 ``steps`` changes from ``start``)."""
        since = np.asarray(t, float) - self.start
        changes = np.arange(2 * self.steps) * self.dwell
        return np.any((since[:, None] >= changes - 1e-12) & (since[:, None] < changes + after_s - 1e-12), axis=1)

    def validate(self, duration_s: float, *, stroke_m: float, max_speed_m_per_s: float,
                 sample_time_s: float) -> None:
        if self.dwell < sample_time_s * (1 - 1e-9):  # a stair between two samples is never commanded
            raise ConfigError(f"{self.name}: a stair of {self.dwell:g} s is shorter than the {_rate(sample_time_s)} "
                              f"loop's {sample_time_s * 1e3:g} ms sample, so the loop would skip stairs; give "
                              f"--dwell of at least {sample_time_s * 1e3:g}ms")
        super().validate(duration_s, stroke_m=stroke_m, max_speed_m_per_s=max_speed_m_per_s,
                         sample_time_s=sample_time_s)


@dataclass(frozen=True)
class RandomPath(Trajectory):
    """A seeded band-limited random path: ``components`` sines below ``bandwidth`` Hz with random phases
    and 1/f amplitudes, faded in over the first ``fade`` seconds. ``amplitude`` is a scale: the unfaded path's
    peak over its first 60 s; a shorter run's peak stays below it (the default 3 s path reaches 0.89 of it), a
    longer one's may exceed it."""

    amplitude: float = option(1e-3, "length", "scale: the path's peak over its first 60 s (the default 3 s path "
                              "reaches 0.89 of it, a run past 60 s may exceed it), default 1mm")
    bandwidth: float = option(2.0, "frequency", "highest frequency of the path, below the loop's Nyquist "
                              "frequency, default 2Hz")
    seed: int = option(0, "count", "seed of the path (default 0)", flag="--path-seed")
    components: int = 12
    fade: float = 0.5
    name: str = field(default="random", init=False)

    def __post_init__(self) -> None:
        check_range("amplitude", self.amplitude, 0.0, 1.0, unit="m")
        check_positive("bandwidth", self.bandwidth, unit="Hz")
        check_range("components", self.components, 1, 1000)

    def validate(self, duration_s: float, *, stroke_m: float, max_speed_m_per_s: float,
                 sample_time_s: float) -> None:
        _check_below_nyquist(self.name, self.bandwidth, sample_time_s, "--bandwidth")
        super().validate(duration_s, stroke_m=stroke_m, max_speed_m_per_s=max_speed_m_per_s,
                         sample_time_s=sample_time_s)

    def _terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng(self.seed)
        f = np.sort(rng.uniform(0.1, self.bandwidth, self.components))
        return f, 1.0 / f, rng.uniform(0, 2 * math.pi, self.components)

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        f, a, ph = self._terms()
        raw = np.sin(2 * math.pi * np.multiply.outer(t, f) + ph) @ a
        probe = np.sin(2 * math.pi * np.multiply.outer(np.arange(0, 60, 1e-3), f) + ph) @ a
        raw = raw * (self.amplitude / np.max(np.abs(probe)))
        fade = np.clip(t / self.fade, 0, 1) if self.fade > 0 else 1.0
        return raw * fade * fade * (3 - 2 * fade)  # smoothstep: no jump in position or velocity


@dataclass(frozen=True)
class FileReference(Trajectory):
    """A reference read from a CSV with columns ``time_s,position_m`` (linear interpolation; held after).

    ``until_s`` (s, or None: every row) reads the rows up to the first one after that time and stops there: a
    run of a few seconds of a long file reads and holds those rows only (the rest is neither read nor checked;
    its last time is read from the file's end, for ``span_s``), and a run longer than ``until_s`` is refused.
    The rows are parsed line by line into float arrays, so that the whole file is never held as text."""

    path: str
    until_s: float | None = None
    name: str = field(default="file", init=False)

    def __post_init__(self) -> None:
        t, r, end = _read_reference_csv(Path(self.path), self.until_s)
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_r", r)
        object.__setattr__(self, "_end_s", end)

    def position(self, t: np.ndarray) -> np.ndarray:
        return np.interp(np.asarray(t, float), self._t, self._r)

    @property
    def span_s(self) -> tuple[float, float]:
        """The file's first and last times (s); before and after them the reference is held."""
        return float(self._t[0]), self._end_s

    def validate(self, duration_s: float, *, stroke_m: float, max_speed_m_per_s: float,
                 sample_time_s: float) -> None:
        if self._end_s > self._t[-1] and duration_s > self.until_s:  # rows beyond until_s were left unread
            raise ConfigError(f"{self.path} was read up to {self.until_s:g} s (until_s), and the run lasts "
                              f"{duration_s:g} s; give until_s of at least the run's duration")
        super().validate(duration_s, stroke_m=stroke_m, max_speed_m_per_s=max_speed_m_per_s,
                         sample_time_s=sample_time_s)

    def describe(self) -> dict:
        return {"name": self.name, "path": self.path}


def _check_below_nyquist(name: str, frequency_hz: float, sample_time_s: float, option: str) -> None:
    """Refuse a frequency at or above the sampled loop's Nyquist frequency, which the loop cannot represent."""
    nyquist = 0.5 / sample_time_s
    if frequency_hz >= nyquist:
        raise ConfigError(f"{name}: {frequency_hz:g} Hz is at or above the {_rate(sample_time_s)} loop's "
                          f"Nyquist frequency {nyquist:g} Hz; the loop cannot represent it (give {option} "
                          f"below {nyquist:g}Hz)")


def _rate(sample_time_s: float) -> str:
    """The loop's rate as a reader says it: '1 kHz' for 1 ms."""
    return f"{1e-3 / sample_time_s:g} kHz"


def quintic_blend(u: np.ndarray) -> np.ndarray:
    """s(u) = 10u^3 - 15u^4 + 6u^5 on [0, 1] (0 before, 1 after): slope and curvature vanish at both ends."""
    u = np.clip(np.asarray(u, float), 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


@dataclass(frozen=True)
class RampIn(Trajectory):
    """``trajectory`` blended in from rest over ``duration`` seconds: r = s(t / duration) r_inner(t), with
    the quintic ``quintic_blend`` s. r, r' and r'' start at 0 (the head at rest on its flexures) and join
    the inner trajectory with continuous velocity and acceleration, so the jerk stays bounded; ``validate``
    also checks the blend against the encoder's speed limit and names the shortest ramp-in that keeps below it."""

    trajectory: Trajectory
    duration: float

    def __post_init__(self) -> None:
        if not isinstance(self.trajectory, Trajectory):
            raise ConfigError(f"ramp-in needs a trajectory, got {type(self.trajectory).__name__}")
        check_positive("ramp-in", self.duration, unit="s", hint="give e.g. --ramp-in 0.2s, or 0 for none")

    @property
    def name(self) -> str:  # type: ignore[override]
        return self.trajectory.name

    @property
    def ramp_in_s(self) -> float:  # type: ignore[override]
        return self.duration

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        return quintic_blend(t / self.duration) * self.trajectory.position(t)

    def validate(self, duration_s: float, *, stroke_m: float, max_speed_m_per_s: float,
                 sample_time_s: float) -> None:
        self.trajectory.validate(duration_s, stroke_m=stroke_m, max_speed_m_per_s=max_speed_m_per_s,
                                 sample_time_s=sample_time_s)
        if self.duration >= duration_s:
            raise ConfigError(f"the ramp-in ({self.duration:g} s) must be shorter than the run ({duration_s:g} s)")
        super().validate(duration_s, stroke_m=stroke_m, max_speed_m_per_s=max_speed_m_per_s,
                         sample_time_s=sample_time_s)

    def _speed_hint(self, duration_s: float, max_speed_m_per_s: float, sample_time_s: float) -> str:
        def fast(ramp: float) -> bool:
            t = np.arange(0.0, min(ramp, duration_s) + sample_time_s, sample_time_s)
            r = quintic_blend(t / ramp) * self.trajectory.position(t)
            return bool(np.max(np.abs(np.diff(r))) / sample_time_s > max_speed_m_per_s)

        short, long = self.duration, self.duration
        while fast(long):  # the blend's own speed falls as 1/ramp-in; the inner trajectory's is within the limit
            short, long = long, 2 * long
            if long > duration_s:
                return "lengthen the ramp-in (and the run)"
        for _ in range(12):
            mid = 0.5 * (short + long)
            short, long = (mid, long) if fast(mid) else (short, mid)
        return f"lengthen the ramp-in to at least {math.ceil(long * 100) / 100:g} s"

    def describe(self) -> dict:
        return {**self.trajectory.describe(), "ramp_in_s": self.duration}


def _read_reference_csv(path: Path, until_s: float | None) -> tuple[np.ndarray, np.ndarray, float]:
    """The times and positions of the rows up to the first one after ``until_s`` (every row if None), and the
    file's last time."""
    times, positions = array("d"), array("d")  # 16 bytes a row: a line's text and its Python floats are not kept
    cut = False
    with text_lines(path, "reference", hint="give a CSV with columns time_s,position_m") as lines:
        reader = csv.reader(line for line in lines if line.strip() and not line.startswith("#"))
        header = next(reader, None)
        if header is None or [h.strip() for h in header[:2]] != ["time_s", "position_m"]:
            raise ConfigError(f"{path}: the first line must be the header 'time_s,position_m', got {header}")
        for row in reader:
            try:
                t, r = float(row[0]), float(row[1])
            except (IndexError, ValueError):
                raise ConfigError(f"{path}: line {reader.line_num} is not two numbers: {row}") from None
            times.append(t)
            positions.append(r)
            if until_s is not None and t > until_s and len(times) >= 2:  # a duration the run refuses reads 2 rows
                cut = True
                break
    if len(times) < 2:
        raise ConfigError(f"{path}: needs at least two samples, got {len(times)}")
    t, r = np.frombuffer(times), np.frombuffer(positions)
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(r))):
        raise ConfigError(f"{path}: contains NaN or infinite values")
    if np.any(np.diff(t) <= 0):
        raise ConfigError(f"{path}: time_s must be strictly increasing")
    return t, r, (_last_time(path) if cut else float(t[-1]))


def _last_time(path: Path, block: int = 1 << 16) -> float:
    """The time of a CSV reference's last row, read from the end of the file."""
    with path.open("rb") as fh:
        fh.seek(max(0, fh.seek(0, 2) - block))
        lines = [ln for ln in fh.read().splitlines() if ln.strip() and not ln.startswith(b"#")]
    try:
        return float(lines[-1].split(b",")[0])
    except (IndexError, ValueError):
        raise ConfigError(f"{path}: its last line is not two numbers: {lines[-1][:80] if lines else b''!r}") from None
