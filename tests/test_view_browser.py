"""The Rerun view as a user sees it: Rerun's web viewer in a real headless Chromium (Debian's package, driven by
Playwright), reading a saved run through ``twin view FILE.rrd --web`` and a live run streamed with --connect.

Checks come from the pixels: the 3D view shows the stage's meshes, every plot draws its series across the run
(each plot's series colour is unique among the plots, ``twin.viz.blueprint``), the live plots grow, and no viewer
panic. Screenshots (``saved_NN.png``, ``live_NN.png``; the saved run's settled view also as ``saved_final.png``)
go to pytest's tmp_path and, when TWIN_SCREENSHOT_DIR is set, there too.
"""
import io
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from twin.viz import blueprint as bp
from twin.viz.viewer import serve_web

CHROMIUM = Path("/usr/lib/chromium/chromium")  # the real binary; /usr/bin/chromium is a shell wrapper
# SwiftShader WebGL in headless Chromium; WebGPU crashes Rerun 0.41's viewer (buffer too large), so the URL
# asks for renderer=webgl
FLAGS = ["--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-gl=angle", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
VIEWPORT = {"width": 1600, "height": 1000}
SETTLE_TIMEOUT_S = 180.0  # the data appears 10-35 s after the page on 2 loaded cores
PLOT_SERIES = {"position": bp.MEASURED, "error": bp.TRUE_ERROR, "current": bp.CURRENT, "dac1": bp.DAC1,
               "dac2": bp.DAC2, "ecoil": bp.ECOIL_FORCE}
PLOTS_FROM_X = int(0.34 * VIEWPORT["width"])  # the two plot columns: right of the left third (run_blueprint)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing in CI: .ci/run installs Debian's chromium before the tests")
        pytest.skip(f"no Chromium at {CHROMIUM}: install Debian's package (`apt-get install -y chromium`, "
                    f"as .ci/run does)")
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        yield b
        b.close()


class Page:
    """A browser page on the viewer that keeps its console and writes numbered screenshots."""

    def __init__(self, browser, url: str, out: Path, name: str) -> None:
        self.page = browser.new_page(viewport=VIEWPORT)
        self.console: list[str] = []
        self.page.on("console", lambda m: self.console.append(m.text))
        self.out, self.name, self.count = out, name, 0
        self.page.goto(url)

    def shot(self) -> tuple[np.ndarray, bytes]:
        png = self.page.screenshot()
        self.write(png, f"{self.name}_{self.count:02d}.png")
        self.count += 1
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int), png

    def write(self, png: bytes, filename: str) -> None:
        """``png`` to the test's tmp_path and, if TWIN_SCREENSHOT_DIR is set, there too."""
        (self.out / filename).write_bytes(png)
        if os.environ.get("TWIN_SCREENSHOT_DIR"):
            target = Path(os.environ["TWIN_SCREENSHOT_DIR"])
            target.mkdir(parents=True, exist_ok=True)
            shutil.copy(self.out / filename, target / filename)

    def settle(self, every_s: float = 3.0) -> np.ndarray:
        """Screenshots every few seconds until two consecutive ones are identical; the last one, also written
        as ``<name>_final.png``."""
        deadline = time.monotonic() + SETTLE_TIMEOUT_S
        previous = None
        while time.monotonic() < deadline:
            time.sleep(every_s)
            pixels, png = self.shot()
            self.check_alive()
            if png == previous and _series_extent(pixels, bp.MEASURED[1]) > 0:
                self.write(png, f"{self.name}_final.png")
                return pixels
            previous = png
        raise AssertionError(f"the view did not settle within {SETTLE_TIMEOUT_S:g} s ({self.count} screenshots "
                             f"in {self.out})")

    def check_alive(self) -> None:
        panics = [m for m in self.console if "panicked" in m]
        assert not panics, panics[0][:500]
        body = self.page.inner_text("body")
        assert "panicked" not in body and not re.search(r"error occurred|something went wrong", body, re.I), body[:500]


def _mask(pixels: np.ndarray, rgb, tol: int = 14) -> np.ndarray:
    return np.all(np.abs(pixels - np.array(rgb)) <= tol, axis=2)


def _series_extent(pixels: np.ndarray, rgb) -> float:
    """Horizontal span of a colour's pixels, as a fraction of the window width (a legend dot: < 1 %)."""
    cols = np.flatnonzero(_mask(pixels, rgb).sum(axis=0) >= 1)
    return (cols[-1] - cols[0]) / pixels.shape[1] if cols.size else 0.0


def _right_edge(pixels: np.ndarray, rgb) -> int:
    cols = np.flatnonzero(_mask(pixels, rgb).sum(axis=0) >= 1)
    return int(cols[-1]) if cols.size else -1


def _check_stage(pixels: np.ndarray) -> None:
    """The 3D view (left third, upper half) shows the stage: a large area differs from the view's background,
    with the flexures' blue (127, 165, 216) shaded over a range of intensities (lit meshes, normals)."""
    h, w, _ = pixels.shape
    region = pixels[int(0.06 * h):int(0.5 * h), int(0.02 * w):int(0.31 * w)]
    colors, counts = np.unique(region.reshape(-1, 3), axis=0, return_counts=True)
    background = colors[np.argmax(counts)]
    stage = np.abs(region - background).sum(axis=2) > 40
    assert stage.mean() > 0.2, f"the 3D view shows almost nothing but background ({stage.mean():.1%})"
    blue = region[(region[..., 2] > region[..., 0] + 40) & (region[..., 2] > 120)]
    assert len(blue) > 2000, f"the flexures are not visible ({len(blue)} bluish pixels)"
    assert np.ptp(blue.sum(axis=1)) > 120, "the flexures are drawn flat: no shading across their faces"


def _check_plots(pixels: np.ndarray) -> None:
    """Each plot draws its series across the run: its colour spans most of a plot's width (half of the two plot
    columns, right of the 3D view, whose force arrow is the current's red), not only the legend's dot."""
    columns = pixels[:, PLOTS_FROM_X:]
    for plot, (name, rgb, _) in PLOT_SERIES.items():
        extent = _series_extent(columns, rgb)
        assert extent > 0.3, f"plot {plot}: series {name!r} spans {extent:.1%} of the plot columns"


def test_saved_run_in_the_web_viewer(browser, tmp_path):
    """A 1 Hz sine run of 2.75 s: the view opens on its last sample, the sine's trough, where the 3D head is
    displaced most and the force arrow is longest."""
    rrd = tmp_path / "sine.rrd"
    run = subprocess.run([sys.executable, "-m", "twin", "run", "sine", "--amplitude", "0.5mm", "--frequency", "1Hz",
                          "--duration", "2.75s", "--save", str(rrd), "--quiet"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    view = subprocess.Popen([sys.executable, "-m", "twin", "view", str(rrd), "--web"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        url = view.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:") and "renderer=webgl" in url, (url, view.stderr.read())
        page = Page(browser, url, tmp_path, "saved")
        pixels = page.settle()
        _check_stage(pixels)
        _check_plots(pixels)
        page.page.close()
    finally:
        view.terminate()  # twin view stops its rerun server on SIGTERM
        view.wait(20)
    assert view.returncode == 0


def test_live_run_grows_in_the_web_viewer(browser, tmp_path):
    """A 40 s run paced to the wall clock (--realtime) streams with --connect into the open page, and its plots
    grow: screenshots from the run's start until the view settles show the plots drawn, and changing. Unpaced,
    the twin (tens of times faster than real time) can finish before the software-rendered viewer
    draws its first frame, which then shows the whole run at once."""
    server, url, proxy = serve_web()
    run = None
    try:
        page = Page(browser, url, tmp_path, "live")
        page.page.wait_for_timeout(5000)  # the page and its wasm load before the run starts
        run = subprocess.Popen([sys.executable, "-m", "twin", "run", "sine", "--duration", "40s", "--realtime",
                                "--connect", "--url", proxy, "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               text=True)
        drawn, previous = [], None
        deadline = time.monotonic() + SETTLE_TIMEOUT_S
        while time.monotonic() < deadline:
            pixels, png = page.shot()
            page.check_alive()
            if _series_extent(pixels, bp.MEASURED[1]) > 0.2:
                drawn.append(pixels)
            if run.poll() is not None and png == previous and drawn:
                break
            previous = png
            time.sleep(1.0)
        assert run.wait(60) == 0, run.stderr.read()
        plots = slice(PLOTS_FROM_X, None)
        assert len(drawn) >= 2 and not np.array_equal(drawn[0][:, plots], drawn[-1][:, plots]), \
            f"the plots did not grow: {len(drawn)} of {page.count} screenshots show them, none differ"
        page.page.close()
    finally:
        if run is not None and run.poll() is None:
            run.kill()
        server.terminate()
        server.wait(20)
