"""The Rerun view of a run and of an experiment's runs: layout, axis ranges, units and the run's settings as text.

One run (``run_blueprint``): the shaded 3D stage framed on the head (displacement magnification and force-arrow
scale in its title), the run's settings in user units and a compact events log on the left; on the right six
plots on the ``sim_time`` timeline (s) with linked time axes spanning the whole run: position, tracking error
(nm: e = y - r as the controller sees it, x - r as the head moves), coil current (mA), DAC1 and DAC2 codes and the
e-coil force (mN). An experiment (``comparison_blueprint``): the same plots with one line per run, to compare
runs (e.g. coil vs coil + e-coil). ``data_ranges`` finds each plot's data extent over the run (the error, DAC2 and
e-coil plots: over the samples after the start-up transient, which is otherwise tens of times larger) and
``readable_range`` widens it until the viewer labels at least two of its y ticks.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from twin.units import UNITS

TIMELINE = "sim_time"
STAGE_PEAK_SHOWN_MM = 5.0     # the default magnification shows the run's peak as the stage's full stroke
ARROW_PEAK_SHOWN_MM = 30.0    # the spring force at the peak, k x_peak, drawn as an arrow of this length
SETTLE_S = 1.0                # start-up transient left out of the steady y ranges (the metrics' window, Sec. 4.2)
STEADY_PLOTS = frozenset({"error", "dac2", "ecoil"})  # plots the start-up transient would flatten
READS = 0.1                   # a value is shown in the largest unit in which it reads >= 0.1: 0.5 mm, 50 nm
# Position plot units (a 10 nm staircase in mm would read 0.00001)
POSITION_UNITS = (("mm", 1e3), ("um", 1e6), ("nm", 1e9))
# The viewer's plots (egui_plot) tick the y axis at powers of ten only and label a step only where it is at least
# 20 px apart (fully from 30 px). A plot of the run view is ~265 px tall in a 1000 px window (three rows): a range
# of up to 12 steps is labelled at every step (22 px apart, light grey but readable in the browser test's view)
LABELLED_STEPS = 12
EDGE_PAD = 0.05               # of the span, either side: the data off the frame, a tick label at the edge whole

# Series styles: (name, RGB, line width in points); colours unique across plots, so a test can find each plot.
REFERENCE = ("reference r", (150, 150, 150), 4.0)
MEASURED = ("measured y", (31, 119, 180), 1.5)
ERROR = ("e = y - r (encoder)", (23, 190, 207), 1.5)
TRUE_ERROR = ("x - r (true head)", (255, 127, 14), 1.0)
CURRENT_COMMAND = ("command", (150, 150, 150), 4.0)
CURRENT = ("actual", (214, 39, 40), 1.5)
DAC1 = ("DAC1 (coil)", (148, 103, 189), 1.5)
DAC2 = ("DAC2 (e-coil)", (44, 160, 44), 1.5)
ECOIL_FORCE = ("F_e", (140, 86, 75), 1.5)
RUN_COLORS = ((31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14), (140, 86, 75),
              (227, 119, 194), (23, 190, 207), (188, 189, 34), (127, 127, 127))


@dataclass(frozen=True)
class ViewScales:
    """How a run is drawn: 3D magnification, force-arrow length per newton and the position plot's unit."""

    magnification: float = 1.0
    arrow_mm_per_N: float = 10.0
    position_unit: str = "mm"
    peak_m: float = 0.0               # the largest |reference|: the position plot's range before data arrives

    @property
    def position_scale(self) -> float:
        return dict(POSITION_UNITS)[self.position_unit]


def view_scales(peak_m: float, stiffness_N_per_m: float, *, magnify: float | None = None) -> ViewScales:
    """Scales for a run whose largest displacement is ``peak_m``: its peak shown as 5 mm (or ``magnify``),
    the spring force at that peak as a 30 mm arrow, the position in the largest unit that reads >= 0.1."""
    magnification = magnify if magnify else (max(1.0, STAGE_PEAK_SHOWN_MM * 1e-3 / peak_m) if peak_m > 0 else 1.0)
    peak_force = stiffness_N_per_m * peak_m
    arrow = ARROW_PEAK_SHOWN_MM / peak_force if peak_force > 0 else 10.0
    unit = next((u for u, s in POSITION_UNITS if peak_m * s >= READS), POSITION_UNITS[-1][0])
    return ViewScales(magnification=magnification, arrow_mm_per_N=arrow, position_unit=unit, peak_m=peak_m)


@dataclass(frozen=True)
class Camera:
    """3D eye (mm, in the ``stage`` frame, z up)."""

    position: tuple[float, float, float]
    look_target: tuple[float, float, float]


def head_camera(head_center_mm: np.ndarray, scene_radius_mm: float) -> Camera:
    """An oblique eye in front of the head (+x), a little to the side and above, far enough to see the whole
    flexure ring around it (2.2 scene radii: the ring fills most of a 60 degree view)."""
    direction = np.array([1.0, -0.8, 0.55]) / np.linalg.norm([1.0, -0.8, 0.55])
    eye = head_center_mm + 2.2 * scene_radius_mm * direction
    return Camera(tuple(float(v) for v in eye), tuple(float(v) for v in head_center_mm))


def data_ranges(t_s: np.ndarray, signals: dict[str, list[np.ndarray]]) -> dict[str, tuple[float, float]]:
    """Per plot, [min, max] of its series, over the whole run or, for the ``STEADY_PLOTS``, over
    t >= min(1 s, half the run); none for a flat signal (the blueprint shows them as ``readable_range``)."""
    if t_s.size == 0:
        return {}
    settled = t_s >= min(SETTLE_S, 0.5 * float(t_s[-1]))
    out = {}
    for key, series in signals.items():
        values = np.concatenate([np.asarray(s)[settled] if key in STEADY_PLOTS else np.asarray(s) for s in series])
        lo, hi = float(values.min()), float(values.max())
        if math.isfinite(lo) and math.isfinite(hi) and hi > lo:
            out[key] = (lo, hi)
    return out


def readable_range(lo: float, hi: float) -> tuple[float, float]:
    """The y range a plot of data in [lo, hi] shows: 5 % of the span either side, widened, if the viewer would
    label fewer than two of its ticks, to the next multiple of the labelled step on the nearer side.

    With powers-of-ten ticks labelled up to ``LABELLED_STEPS`` per range, +-0.55 is labelled every 0.1, but
    -64..73 mA (138 mA: 10 mA steps too close, 100 mA steps too far apart) would be labelled only "0": it is
    shown as -64..108 mA, labelled 0 and 100.
    """
    pad = EDGE_PAD * (hi - lo)
    lo, hi = lo - pad, hi + pad
    step = 10.0 ** math.floor(math.log10(hi - lo))  # the largest power of ten within the span
    if (hi - lo) / (step / 10) <= LABELLED_STEPS:
        return lo, hi  # labelled every step / 10: at least ten labels
    if math.floor(hi / step) - math.ceil(lo / step) >= 1:
        return lo, hi  # two or more multiples of the step within
    below, above = (math.ceil(lo / step) - 1) * step, (math.floor(hi / step) + 1) * step
    if above - hi <= lo - below:
        return lo, above + EDGE_PAD * (above - lo)
    return below - EDGE_PAD * (hi - below), hi


def merge_ranges(many: list[dict[str, tuple[float, float]]]) -> dict[str, tuple[float, float]]:
    """The union, per plot, of several runs' ranges."""
    out: dict[str, tuple[float, float]] = {}
    for ranges in many:
        for key, (lo, hi) in ranges.items():
            old = out.get(key, (lo, hi))
            out[key] = (min(old[0], lo), max(old[1], hi))
    return out


@dataclass(frozen=True)
class Plot:
    """One time-series plot: title, the entities (relative to a run's prefix) it draws, fixed y range or auto."""

    key: str
    title: str
    entities: tuple[str, ...]

    @property
    def steady(self) -> bool:
        return self.key in STEADY_PLOTS


def plots(scales: ViewScales) -> tuple[Plot, ...]:
    unit = _display_unit(scales.position_unit)
    return (
        Plot("position", f"position ({unit})", ("signals/position",)),
        Plot("error", "tracking error (nm)", ("signals/error_nm", "signals/true_error_nm")),
        Plot("current", "coil current (mA)", ("signals/current_mA",)),
        Plot("dac1", "DAC1 code (coil)", ("signals/dac1",)),
        Plot("dac2", "DAC2 code (e-coil)", ("signals/dac2",)),
        Plot("ecoil", "e-coil force F_e (mN)", ("signals/ecoil_force_mN",)),
    )


def _time_series(plot: Plot, contents: list[str], scales: ViewScales,
                 ranges: dict[str, tuple[float, float]]) -> rrb.TimeSeriesView:
    steady = plot.steady and plot.key in ranges
    extent = ranges.get(plot.key)
    if extent is None and plot.key == "position" and scales.peak_m > 0:  # live, before the data: the reference's
        extent = (-scales.peak_m * scales.position_scale, scales.peak_m * scales.position_scale)
    y_range = readable_range(*extent) if extent else None
    return rrb.TimeSeriesView(
        origin="/", contents=contents,
        name=plot.title + (f", y range of t >= {SETTLE_S:g} s" if steady else ""),
        axis_x=rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal),  # zoom one, all follow
        axis_y=rrb.ScalarAxis(range=y_range) if y_range else None,
        plot_legend=rrb.PlotLegend(corner=rrb.components.Corner2D.LeftTop),
        time_ranges=rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                         end=rrb.TimeRangeBoundary.infinite()),
    )


def _plot_columns(views: list[rrb.TimeSeriesView]) -> rrb.Horizontal:
    """Two columns of three: motion (position, error, current) and the electronics (DAC1, DAC2, e-coil force).
    Six plots in one column are too short for egui's powers-of-ten y ticks: +-0.55 would be labelled only 0."""
    return rrb.Horizontal(rrb.Vertical(*views[:3]), rrb.Vertical(*views[3:]))


def _time_panel() -> rrb.TimePanel:
    # Following: a finished recording opens on its last sample (the 3D pose and events at the end of the run)
    return rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed")


def stage_title(scales: ViewScales) -> str:
    return (f"stage: displacement x{scales.magnification:.3g}, force arrow "
            f"{scales.arrow_mm_per_N:.3g} mm per N")


def run_blueprint(scales: ViewScales, camera: Camera | None = None,
                  ranges: dict[str, tuple[float, float]] | None = None) -> rrb.Blueprint:
    """One run: 3D stage, settings and events left; the six plots, time axes linked, right."""
    ranges = ranges or {}
    eye = (rrb.EyeControls3D(position=camera.position, look_target=camera.look_target, eye_up=(0.0, 0.0, 1.0))
           if camera else None)
    left = rrb.Vertical(
        rrb.Spatial3DView(origin="stage", name=stage_title(scales), eye_controls=eye),
        rrb.Tabs(rrb.TextDocumentView(origin="run/description", name="run"),
                 rrb.TextDocumentView(origin="run/parameters", name="parameters")),
        rrb.TextLogView(origin="events", name="events"),
        row_shares=[5, 3, 1],
    )
    right = _plot_columns([_time_series(p, [f"/{e}" for e in p.entities], scales, ranges) for p in plots(scales)])
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[1, 2]), _time_panel(),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))


def comparison_blueprint(parts: list[str], scales: ViewScales,
                         ranges: dict[str, tuple[float, float]] | None = None) -> rrb.Blueprint:
    """An experiment's runs (below ``runs/<part>/``): the six plots, one line (colour) per run."""
    ranges = ranges or {}
    left = rrb.Vertical(rrb.TextDocumentView(origin="experiment", name="experiment"),
                        rrb.TextLogView(origin="runs", name="events"), row_shares=[4, 1])
    right = _plot_columns([_time_series(p, [f"/runs/{part}/{e}" for part in parts for e in p.entities[:1]],
                                        scales, ranges) for p in plots(scales)])
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[1, 3]), _time_panel(),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))


# The dimension of a run setting, by its name (trajectory fields and the CLI's run options); others print as given.
SETTING_DIMENSIONS = {"amplitude": "length", "offset": "length", "height": "length", "step_height": "length",
                      "frequency": "frequency", "bandwidth": "frequency", "duration": "time", "dwell": "time",
                      "start": "time", "transient": "time", "speed": "speed", "current": "current"}


def format_quantity(value: float, dimension: str) -> str:
    """``value`` (SI) in the largest of the CLI's units of ``dimension`` that reads >= 1: 0.0005 -> '0.5 mm'."""
    units = sorted({s: u for u, s in UNITS[dimension].items()}.items(), reverse=True)  # one name per scale
    if value == 0:
        return "0"
    scale, unit = next(((s, u) for s, u in units if abs(value) / s >= READS * (1 - 1e-12)), units[-1])
    return f"{value / scale:.6g} {_display_unit(unit)}"


def _display_unit(unit: str) -> str:
    return "µm" if unit == "um" else unit


def format_setting(key: str, value) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, (int, float)) and not isinstance(value, bool) and key in SETTING_DIMENSIONS:
        return format_quantity(float(value), SETTING_DIMENSIONS[key])
    return str(value)


def settings_markdown(name: str, settings: dict, scales: ViewScales, stage: bool) -> str:
    """The run panel: what ran, in user units, and how the 3D view is scaled."""
    lines = [f"# {name}", "", "| setting | value |", "| --- | --- |"]
    lines += [f"| {k} | {format_setting(k, v)} |" for k, v in settings.items() if v is not None]
    if stage:
        lines += ["", f"3D: displacement magnified x{scales.magnification:.3g}; the Lorentz force arrow is "
                      f"{scales.arrow_mm_per_N:.3g} mm per N (labelled in mN)."]
    lines += ["", "Tracking error, DAC2 and e-coil force plots: y range of the samples after the start-up "
                  f"transient (t >= {SETTLE_S:g} s); zoom out to see the transient. The full parameter table is "
                  "the next tab."]
    return "\n".join(lines)


def experiment_markdown(name: str, labels: list[str], scales: ViewScales) -> str:
    """The experiment panel: its runs, in the plots' colours."""
    lines = [f"# {name}", "", f"{len(labels)} runs, one line each in every plot (position in "
             f"{_display_unit(scales.position_unit)}):", ""]
    lines += [f"- {label}" for label in labels]
    lines += ["", "Each run's settings and parameters: `runs/<label>/run/` in the recording. Tracking error, DAC2 "
                  f"and e-coil force plots: y range of t >= {SETTLE_S:g} s (after the start-up transient)."]
    return "\n".join(lines)


@dataclass(frozen=True)
class SeriesStyle:
    """Names, colours and widths of one entity's series (``rr.SeriesLines``)."""

    names: tuple[str, ...]
    colors: tuple[tuple[int, int, int], ...]
    widths: tuple[float, ...] = field(default=())

    def lines(self) -> rr.SeriesLines:
        return rr.SeriesLines(names=list(self.names), colors=list(self.colors), widths=list(self.widths))


def _style(*series: tuple[str, tuple[int, int, int], float]) -> SeriesStyle:
    return SeriesStyle(tuple(s[0] for s in series), tuple(s[1] for s in series), tuple(s[2] for s in series))


SERIES_STYLES = {
    "signals/position": _style(REFERENCE, MEASURED),
    "signals/error_nm": _style(ERROR),
    "signals/true_error_nm": _style(TRUE_ERROR),
    "signals/current_mA": _style(CURRENT_COMMAND, CURRENT),
    "signals/dac1": _style(DAC1),
    "signals/dac2": _style(DAC2),
    "signals/ecoil_force_mN": _style(ECOIL_FORCE),
}


def run_series_style(entity: str, label: str, color: tuple[int, int, int]) -> SeriesStyle:
    """An experiment run's series: the run's label in every name, one colour per run (reference lighter)."""
    base = SERIES_STYLES[entity]
    light = tuple(int(c + 0.6 * (255 - c)) for c in color)
    colors = tuple(light if n.startswith(("reference", "command")) else color for n in base.names)
    return SeriesStyle(tuple(f"{label}: {n}" for n in base.names), colors, base.widths)
