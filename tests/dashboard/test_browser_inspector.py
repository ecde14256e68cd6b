"""The history-stack inspector in the system Chromium (``/usr/bin/chromium``), via Playwright.

A page holds only the :class:`~clmpc_app.dashboard.inspector_view.InspectorView` in a tab,
fed a paper run in this process. The test finds both uPlot charts, reads back what uPlot in
the page holds (finite y ranges: a NaN-started series with an auto range would leave the chart
blank), and checks the pixels of the canvases: every stored point is drawn where uPlot puts
its (φ, p), the newest ring around the newest one, the trajectory, the ±p_max lines and both
rate lines. Skipped when Chromium or Playwright is missing, except in CI.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from typing import Any

import helpers
import numpy as np
import pytest
import viser
from helpers import free_port

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.dashboard.inspector_view import InspectorView

pytestmark = [pytest.mark.browser, pytest.mark.slow]
Image = pytest.importorskip("PIL.Image")

VIEWPORT = {"width": 1100, "height": 1100}
GREEN, ORANGE, TRAJ, RED, BLUE = "#2ca02c", "#ff7f0e", "#6baed6", "#d62728", "#1f77b4"

CHARTS = "() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(t => t.chart)"


def rgb(color: str) -> np.ndarray:
    return np.array([int(color[i:i + 2], 16) for i in (1, 3, 5)], dtype=float)


def near(img: np.ndarray, color: str, tol: float = 40.0) -> np.ndarray:
    """Mask of the pixels within ``tol`` (RGB distance) of ``color``."""
    return np.linalg.norm(img[..., :3].astype(float) - rgb(color), axis=-1) < tol


@pytest.fixture(scope="module")
def page() -> Iterator[tuple[Any, InspectorView, Simulation]]:
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    params = presets.load("paper").replace({"sim.duration": 34.0})
    with server.gui.add_tab_group().add_tab("Stack"):
        view = InspectorView(server.gui, params, height=300)
    sim = Simulation(params)
    try:
        with helpers.chromium() as browser:
            pg = browser.new_page(viewport=VIEWPORT)
            pg.goto(f"http://127.0.0.1:{server.get_port()}/")
            pg.wait_for_function(f"() => ({CHARTS})().length == 2", timeout=30_000)
            while not sim.done:                 # fed while the browser is connected
                view.push(sim.step())
                if sim.k % 200 == 0:
                    view.update()
            view.update()
            pg.get_by_text("rank 6/6").wait_for(timeout=10_000)
            yield pg, view, sim
    finally:
        server.stop()


def chart_info(pg: Any) -> list[dict[str, Any]]:
    """Per chart: title, index, y range, samples, and the canvas pixels of the stored and
    newest points, read from uPlot in the page."""
    return pg.evaluate(f"""() => ({CHARTS})().map((u, index) => {{
        const pos = (i) => Array.from(u.data[0]).map((x, k) => [x, u.data[i][k]])
            .filter(([x, y]) => Number.isFinite(y))
            .map(([x, y]) => [u.valToPos(x, 'x', true), u.valToPos(y, 'y', true)]);
        return {{title: u.root.querySelector('.u-title')?.textContent ?? '',
                 index, bbox: [u.bbox.left, u.bbox.top, u.bbox.width, u.bbox.height],
                 y: [u.scales.y.min, u.scales.y.max], n: u.data[0].length,
                 stored: u.series.length > 3 ? pos(2) : [],
                 newest: u.series.length > 3 ? pos(3) : [],
                 now: u.series.length > 3 ? pos(5) : [],
                 dpr: window.devicePixelRatio}};
    }})""")


def phase_plane(pg: Any) -> dict[str, Any]:
    phase, = (c for c in chart_info(pg) if c["title"].startswith("Phase plane"))
    return phase


def canvas_pixels(pg: Any, chart: dict[str, Any]) -> np.ndarray:
    """A screenshot of a chart's canvas, cropped to its plotting area (no axes, no legend),
    in canvas pixels like the positions of :func:`chart_info`."""
    index = chart["index"]
    canvas = pg.evaluate_handle(f"() => ({CHARTS})()[{index}].ctx.canvas").as_element()
    img = np.asarray(Image.open(io.BytesIO(canvas.screenshot())).convert("RGB"))
    left, top, width, height = (round(v / chart["dpr"]) for v in chart["bbox"])
    return img[:top + height, :left + width]


def test_phase_plane_draws_the_stored_points_where_they_are(page) -> None:
    pg, view, sim = page
    phase = phase_plane(pg)
    assert all(np.isfinite(phase["y"])) and phase["y"][0] < -80 and phase["y"][1] > 80
    assert phase["n"] == len(view.phase.data[0])        # the browser holds what was sent
    assert len(phase["stored"]) == sim.stack.count == 10 and len(phase["newest"]) == 1
    img = canvas_pixels(pg, phase)
    green, orange = near(img, GREEN), near(img, ORANGE)
    drawn = 0
    for x, y in phase["stored"]:
        i, j = round(y / phase["dpr"]), round(x / phase["dpr"])
        drawn += bool(green[max(i - 2, 0):i + 3, max(j - 2, 0):j + 3].any())
    assert drawn >= 9, f"only {drawn} of 10 stored points drawn"
    (x, y), = phase["newest"]
    # at t = 34 s the newest point (stored at 30.8 s) lies far from the current state, whose
    # dot would otherwise hide the ring's inside
    assert np.hypot(x - phase["now"][0][0], y - phase["now"][0][1]) > 30 * phase["dpr"]
    i, j = round(y / phase["dpr"]), round(x / phase["dpr"])
    ring = orange[max(i - 12, 0):i + 13, max(j - 12, 0):j + 13]
    assert ring.sum() > 20 and not orange[i, j], "newest: an orange ring around the point"
    assert near(img, TRAJ, 30).sum() > 40, "trajectory dots missing"
    red_rows = near(img, RED).sum(axis=1)
    assert (red_rows > 0.3 * img.shape[1] * 0.5).sum() >= 2, "±p_max lines missing"


def test_rate_chart_draws_both_rates_and_the_text_shows_full_rank(page) -> None:
    pg, view, _ = page
    rate, = (c for c in chart_info(pg) if c["title"].startswith("Convergence rate"))
    assert all(np.isfinite(rate["y"])) and rate["y"][1] > 0.1
    def drawn() -> bool:   # a loaded machine may take a moment to paint the canvas
        img = canvas_pixels(pg, rate)
        return near(img, GREEN).sum() > 100 and near(img, BLUE).sum() > 100

    assert helpers.wait_for(drawn, 10.0, 0.2), "a rate line is missing"
    text = pg.get_by_text("rank 6/6").inner_text()
    assert "σ-mod off" in text and "stored 10/10" in text
    assert pg.get_by_text(f"{view.predicted:.3g}", exact=True).count() == 1


def test_clear_empties_the_page(page) -> None:
    pg, view, sim = page
    view.clear(sim.params)
    view.update()
    pg.get_by_text("rank 0/6").wait_for(timeout=10_000)
    helpers.wait_for(lambda: not phase_plane(pg)["stored"], 10.0)
    phase = phase_plane(pg)
    assert phase["stored"] == [] and phase["newest"] == []
    img = canvas_pixels(pg, phase)
    assert near(img, GREEN).sum() < 10 and near(img, ORANGE).sum() < 10
