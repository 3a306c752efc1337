"""The view's numbers: settings in user units, the 3D and plot scales, fitted y ranges, `twin view` errors."""
import numpy as np
import pytest

from conftest import run_cli
from twin.viz.blueprint import data_ranges, format_quantity, readable_range, view_scales


@pytest.mark.parametrize("value, dimension, text", [
    (0.5e-3, "length", "0.5 mm"), (10e-9, "length", "10 nm"), (2.5e-6, "length", "2.5 µm"),
    (0.0625, "speed", "62.5 mm/s"), (0.1, "current", "0.1 A"), (1.0, "frequency", "1 Hz"), (0.2, "time", "0.2 s"),
    (0.0, "length", "0")])
def test_settings_read_in_the_units_a_user_types(value, dimension, text):
    assert format_quantity(value, dimension) == text


def test_scales_show_the_peak_as_the_stroke_and_the_peak_spring_force_as_30_mm():
    s = view_scales(0.5e-3, 1691.0)
    assert s.magnification == pytest.approx(5e-3 / 0.5e-3)
    assert s.arrow_mm_per_N == pytest.approx(30.0 / (1691.0 * 0.5e-3))  # k x_peak = 0.8455 N -> 30 mm
    assert s.position_unit == "mm"
    assert view_scales(50e-9, 1691.0).position_unit == "nm"  # 0.00005 mm, 0.05 um: too small to read
    assert view_scales(5e-3, 1691.0, magnify=200.0).magnification == 200.0


def test_steady_ranges_leave_out_the_start_up_transient():
    t = np.arange(3000) * 1e-3
    error = np.where(t < 0.1, 3000.0, 100.0 * np.sin(2 * np.pi * t))  # a 3 um start-up, then +-100 nm
    r = data_ranges(t, {"error": [error], "position": [error]})
    assert r["error"] == pytest.approx((-100.0, 100.0), abs=1e-9)  # t = 0.25 s and 0.75 s are samples
    assert r["position"] == (-100.0, 3000.0)  # the whole run for the others


def test_readable_range_of_the_coil_current():
    # -58..67 mA: 5 % of 125 mA either side, -64.25..73.25; 10 mA steps would be 13.75 in the range (too close
    # to be labelled), 100 mA ticks only 0 within: the nearer one, 100 (26.75 above, -100 is 35.75 below), is
    # taken in, with 5 % of -64.25..100 above it
    assert readable_range(-58.0, 67.0) == pytest.approx((-64.25, 100.0 + 0.05 * 164.25), rel=1e-12)
    assert readable_range(-0.5, 0.5) == pytest.approx((-0.55, 0.55), rel=1e-12)  # labelled every 0.1


@pytest.mark.parametrize("lo, hi", [(-0.5, 0.5), (-58.0, 67.0), (-597.0, 447.0), (-5.54, 5.77), (0.0, 1.3e-3),
                                    (2.0e4, 3.4e4), (-166.0, 175.0), (-7.0e-9, 1.0e-9), (10.0, 19.0)])
def test_readable_ranges_hold_the_data_and_two_labelled_ticks(lo, hi):
    a, b = readable_range(lo, hi)
    assert a < lo and b > hi and min(lo - a, b - hi) >= 0.05 * (hi - lo) * (1 - 1e-12)
    assert b - a <= 2.5 * (hi - lo)  # widened by at most one labelled step
    # egui_plot labels the smallest power of ten that fits at most 12 times in the range (the view's plots)
    step = 10.0 ** np.ceil(np.log10((b - a) / 12))
    ticks = np.floor(b / step) - np.ceil(a / step) + 1
    assert ticks >= 2, (a, b, step)


def test_view_of_a_missing_recording_is_a_user_error(tmp_path):
    out = run_cli("view", str(tmp_path / "none.rrd"), "--web")
    assert out.returncode == 2
    assert out.stderr.strip() == f"twin: error: recording file not found: {tmp_path / 'none.rrd'} (give a .rrd file " \
                                 "written with --save FILE.rrd)"


def test_mesh_normals_are_smooth_on_a_cylinder_side_and_sharp_at_its_rim_and_a_box():
    import trimesh
    from twin.viz.streaming import crease_normals
    box = trimesh.creation.box()
    _, n = crease_normals(np.asarray(box.vertices), np.asarray(box.faces))
    np.testing.assert_allclose(n, np.repeat(box.face_normals, 3, axis=0), atol=1e-12)  # 90 degree edges
    cyl = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=64)
    p, n = crease_normals(np.asarray(cyl.vertices), np.asarray(cyl.faces))
    side = np.abs(n[:, 2]) < 0.5
    radial = p[side, :2] / np.linalg.norm(p[side, :2], axis=1, keepdims=True)
    # smooth: within half a section (the unequal triangles around a vertex tilt the average) of the radius
    assert np.all(np.einsum("ij,ij->i", n[side, :2], radial) >= np.cos(np.pi / 64))
    np.testing.assert_allclose(n[side, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(n[~side, 2]), 1.0, atol=1e-12)  # caps: flat, the rim stays sharp
