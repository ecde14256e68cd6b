"""Issues 12 and 14 in the system Chromium (``/usr/bin/chromium``) through Playwright: the
layout on a 1366×768 laptop, the whole-run view and the time slider, Reset as a clean start,
the first browser starting the run, and a live comparison. Skips when Chromium or Playwright
is missing, except in CI.
"""

from __future__ import annotations

import io
import math
import os
import re
import time
from collections.abc import Iterator
from typing import Any

import helpers
import numpy as np
import pytest
from helpers import free_port, wait_for
from PIL import Image

from clmpc_app.config import presets
from clmpc_app.core.records import StepRecord
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.history import COL
from clmpc_app.dashboard.scene import roll_wxyz
from clmpc_app.runner import SPEED_FASTEST, ComparedRecord, Runner
from clmpc_app.support.clock import FakeClock

pytestmark = [pytest.mark.browser, pytest.mark.slow]

LAPTOP = {"width": 1366, "height": 768}
SCREENSHOT = helpers.ROOT / "docs" / "dashboard-compare.png"
SCREENSHOT_VIEWPORT = {"width": 1600, "height": 1000}
#: uPlot's MPC band: rgba(255, 140, 0, 0.16) over white.
BAND = np.array([255, 245, 214])


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[Runner, Dashboard, list[StepRecord]]]:
    with helpers.served_with_run_records("paper") as served:
        yield served


@pytest.fixture(scope="module")
def page(served: tuple[Runner, Dashboard, list[StepRecord]]) -> Iterator[Any]:
    with helpers.dashboard_page(served[1].url, LAPTOP) as p:
        yield p


def angle_times(dash: Dashboard) -> np.ndarray:
    """The times the Roll angle chart holds now (its handle is replaced when it is rebuilt)."""
    return dash.charts.fast[0].handle.data[0]


def run_to_end(runner: Runner) -> None:
    runner.reset()
    assert runner.wait_applied()
    runner.set_speed(SPEED_FASTEST)
    runner.play()
    assert wait_for(lambda: runner.snapshot().finished, 60.0)
    runner.set_speed(1.0)


def band_fraction_start(page: Any, chart: int = 0) -> tuple[float, float]:
    """(where the MPC band starts, how much of the width it covers) in a chart's plot area,
    as fractions of the plot's width, from a screenshot of what the browser drew."""
    box = page.locator(".u-over").nth(chart).bounding_box()
    png = page.screenshot(clip=box)
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    is_band = (np.abs(img - BAND).sum(axis=2) <= 12).mean(axis=0) > 0.3
    cols = np.flatnonzero(is_band)
    if not len(cols):
        return math.nan, 0.0
    return cols[0] / img.shape[1], is_band.mean()


def test_layout_on_a_laptop_shows_the_three_plots_and_the_3d_view(page: Any) -> None:
    charts = page.locator(".u-over")
    bottoms = [charts.nth(i).bounding_box() for i in range(3)]
    assert all(b is not None and b["y"] + b["height"] + 30 <= LAPTOP["height"] for b in bottoms)
    titles = page.evaluate("() => [...document.querySelectorAll('.u-title')]"
                           ".map(e => e.textContent)")
    assert titles[:3] == ["Roll angle", "Roll rate", "Input δ"]
    widths = page.evaluate("() => [...document.querySelectorAll('canvas')]"
                           ".map(e => e.getBoundingClientRect().width)")
    assert max(widths) >= 0.3 * LAPTOP["width"]        # the 3D canvas, between the panels
    assert page.get_by_text("translucent blue ghost", exact=False).count() == 1
    assert page.get_by_text("orange line across the roll dial", exact=False).count() == 1


def test_the_whole_run_view_shows_the_switch_after_speed_max(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, dash, seen = served
    run_to_end(runner)
    switch = next(e.t for r in seen for e in r.events if e.kind == "switch_to_mpc")
    page.get_by_role("button", name="Whole run").click()
    assert wait_for(lambda: dash.timeline.view.span is None, 5.0)
    assert wait_for(lambda: angle_times(dash)[0] == 0.0 and angle_times(dash)[-1] > 59.9, 10.0)
    time.sleep(1.0)
    start, cover = band_fraction_start(page)
    assert start == pytest.approx(switch / 60.0, abs=0.03)
    page.get_by_role("button", name="Last 20 s").click()
    assert wait_for(lambda: angle_times(dash)[0] >= 39.9, 10.0)
    time.sleep(1.0)
    start, cover = band_fraction_start(page)
    assert start < 0.02 and cover > 0.95          # 40-60 s: all MPC


def test_scrubbing_shows_the_state_at_a_chosen_time(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, dash, seen = served
    if not runner.snapshot().finished:
        run_to_end(runner)
    label_for = page.evaluate("""() => [...document.querySelectorAll('label')]
        .find(e => e.textContent.trim() === 'Time [s]').getAttribute('for')""")
    box = page.locator(f'[id="{label_for}"]').locator(
        "xpath=following::input[contains(@class,'NumberInput-input')][1]")
    box.fill("12.5")
    box.press("Enter")
    assert wait_for(lambda: dash.timeline.view.t_end == 12.5, 10.0)
    rec = next(r for r in seen if r.t >= 12.5 - 1e-9)
    row = dash.history.row_at(12.5)
    assert row is not None and abs(row[COL["t"]] - 12.5) <= dash.history.spacing
    line = page.get_by_text(re.compile(r"t = 12\.\d\d s \(viewing"))
    line.first.wait_for(timeout=10_000)
    assert f"φ {row[COL['phi']]:.1f}°" in line.first.inner_text()
    assert abs(row[COL["phi"]] - rec.phi) < 1.0
    assert wait_for(lambda: angle_times(dash)[-1] <= 12.5 + 1e-9, 10.0)
    expected = np.array(roll_wxyz(float(row[COL["phi"]])))
    assert wait_for(lambda: np.allclose(dash.scene.aircraft.wxyz, expected, atol=1e-3), 5.0)
    assert not runner.snapshot().playing
    page.get_by_role("button", name="Now").click()
    assert wait_for(lambda: dash.timeline.view.t_end is None, 5.0)
    assert wait_for(lambda: angle_times(dash)[-1] > 59.9, 5.0)


def test_reset_clears_plots_events_and_the_3d_view(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, dash, _ = served
    if not runner.snapshot().finished:
        run_to_end(runner)
    page.get_by_text("switch to MPC", exact=False).first.wait_for(timeout=10_000)
    runner.pause()
    page.get_by_role("button", name="Reset").click()
    assert wait_for(lambda: len(angle_times(dash)) == 1 and angle_times(dash)[0] == 0.0, 10.0)
    page.get_by_text("of this run appear here", exact=False).first.wait_for(timeout=10_000)
    events = page.get_by_text("switch to MPC: residual", exact=False)
    assert wait_for(lambda: events.count() == 0, 5.0)
    phi0 = runner.params["sim.x0"][0]
    expected = np.array(roll_wxyz(phi0))
    assert wait_for(lambda: np.allclose(dash.scene.aircraft.wxyz, expected, atol=1e-3), 5.0)
    assert dash.history.marks == []
    assert dash.timeline.slider.value == 0.0


def test_a_comparison_runs_beside_the_main_run(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, dash, _ = served
    got: list[ComparedRecord] = []
    unsubscribe = runner.compared_records.subscribe(got.append)
    try:
        page.get_by_text("Compare", exact=True).first.click()
        page.get_by_text("clmrac", exact=True).first.click()
        assert wait_for(lambda: runner.compared == ("clmrac",), 10.0)
        runner.set_speed(5.0)
        runner.play()
        assert wait_for(lambda: runner.snapshot().t > 4.0, 30.0)
        runner.pause()
        page.get_by_text("φ · clmrac", exact=True).first.wait_for(timeout=10_000)
        assert page.get_by_text("φ · clmpc", exact=True).count() >= 1
        assert dash.scene.compared["clmrac"].visible
        assert not dash.scene.compared["mrac"].visible
        table = page.locator("table", has_text="RMS φ−r")
        table.first.wait_for(timeout=10_000)
        assert "clmrac" in table.first.inner_text() and "clmpc*" in \
            table.first.inner_text()
        runner.wait_applied()
        data = dash.charts.fast[0].handle.data
        col = dash.charts.fast[0].columns.index("phi.clmrac") + 1
        by_t = {round(m.record.t, 6): m.record.phi for m in got
                if m.controller == "clmrac"}
        shown = [(t, v) for t, v in zip(data[0], data[col], strict=True)
                 if round(t, 6) in by_t]
        assert len(shown) > 50
        assert all(v == pytest.approx(by_t[round(t, 6)]) for t, v in shown)
    finally:
        unsubscribe()
        runner.set_compared([])


def test_compare_screenshot_shows_three_runs_and_the_plan(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any, tmp_path: Any) -> None:
    """The README's screenshot (rewritten only with CLMPC_UPDATE_SCREENSHOTS=1)."""
    runner, dash, _ = served
    runner.pause()
    runner.set_compared(["clmrac", "mrac"])
    try:
        assert runner.wait_applied()
        runner.set_speed(SPEED_FASTEST)
        runner.play()
        assert wait_for(lambda: runner.snapshot().t > 27.0, 60.0)
        runner.set_speed(1.0)
        assert wait_for(lambda: runner.snapshot().t > 28.5, 10.0)
        runner.pause()
        assert wait_for(lambda: dash.plans.latest() is not None, 5.0)
        if not page.locator("table", has_text="RMS φ−r").first.is_visible():
            page.get_by_text("Compare", exact=True).first.click()
        page.locator("table", has_text="RMS φ−r").first.wait_for(timeout=10_000)
        warning = page.locator(".mantine-Notification-root", has_text="Software WebGL")
        if warning.count():
            warning.first.locator("button").first.click()
        page.get_by_text("plan: slack", exact=False).first.wait_for(timeout=10_000)
        page.set_viewport_size(SCREENSHOT_VIEWPORT)
        page.get_by_text("* main run", exact=False).first.scroll_into_view_if_needed()
        time.sleep(1.5)
        target = SCREENSHOT if os.environ.get("CLMPC_UPDATE_SCREENSHOTS") == "1" else \
            tmp_path / SCREENSHOT.name
        page.screenshot(path=str(target))
        assert target.stat().st_size > 50_000
    finally:
        runner.set_compared([])
        page.set_viewport_size(LAPTOP)


def test_serve_waits_for_the_first_browser(page: Any) -> None:
    clock = FakeClock(settle_timeout=10.0)      # the run's time, moved by the test
    runner = Runner(presets.load("paper"), playing=False, clock=clock).start()
    dash = Dashboard(runner, port=free_port(), wait_for_browser=True)
    try:
        clock.waiters(1)
        clock.run_for(1.0, 0.1)                 # a second without a browser: no sample
        snap = runner.snapshot()
        assert not snap.playing and snap.t == 0.0
        assert "waiting for a browser" in dash.panel.status_view.info.content
        context = page.context.browser.new_context(viewport=LAPTOP)
        try:
            context.new_page().goto(dash.url)
            assert wait_for(lambda: runner.snapshot().playing, 20.0)
            clock.advance(0.205)                # playing at 1× from the connection on
            assert runner.snapshot().t == pytest.approx(0.21)
            assert wait_for(lambda: "waiting" not in dash.panel.status_view.info.content, 5.0)
        finally:
            context.close()
    finally:
        runner.stop()
        dash.stop()
