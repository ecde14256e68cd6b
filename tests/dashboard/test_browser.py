"""End-to-end tests in the system Chromium (``/usr/bin/chromium``), driven by Playwright.

Never downloads a browser. Skips when Chromium or Playwright is missing, except in CI
(``CI=true``), where that is a failure. The dashboard runs in this process, so the tests can
compare what the browser shows with the runner's state. The last test takes the README
screenshot; it rewrites ``docs/dashboard.png`` only with ``CLMPC_UPDATE_SCREENSHOTS=1`` (tests
never change tracked files otherwise).
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import helpers
import pytest
from helpers import port_is_free

from clmpc_app.core.records import MODE_MPC
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.status_view import status_text
from clmpc_app.runner import SPEED_FASTEST, Runner

pytestmark = [pytest.mark.browser, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
SCREENSHOT = ROOT / "docs" / "dashboard.png"
STATUS_RE = re.compile(r"^t = (\d+\.\d{2}) s · (adaptive|MPC)$")
VIEWPORT = {"width": 1280, "height": 800}
SCREENSHOT_VIEWPORT = {"width": 1600, "height": 1000}






def wait_for(pred: Callable[[], Any], timeout: float = 10.0, every: float = 0.02) -> Any:
    return helpers.wait_for(pred, timeout, every)


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[Runner, Dashboard]]:
    with helpers.served_dashboard("paper", playing=True) as served:
        yield served


@pytest.fixture(scope="module")
def browser(served: tuple[Runner, Dashboard]) -> Iterator[Any]:
    with helpers.chromium() as b:
        yield b


class Viewer:
    """One browser tab on the dashboard, recording every request it makes.

    Requests are recorded by the page (``request``, ``websocket`` events) and by a route on
    the whole context, which also sees requests from workers and aborts any that would leave
    127.0.0.1.
    """

    def __init__(self, browser: Any, url: str) -> None:
        self.context = browser.new_context(viewport=VIEWPORT)
        self.requests: list[str] = []
        self.blocked: list[str] = []
        self.context.route("**/*", self._route)
        self.page = self.context.new_page()
        self.page.on("request", lambda req: self.requests.append(req.url))
        self.page.on("websocket", lambda ws: self.requests.append(ws.url))
        self.page.goto(url)
        self.page.wait_for_function(
            "() => !document.body.innerText.includes('Connecting...')", timeout=30_000)
        self.status_locator.wait_for(timeout=30_000)

    def _route(self, route: Any) -> None:
        url = route.request.url
        self.requests.append(url)
        if urlsplit(url).hostname == "127.0.0.1" or url.startswith(("data:", "blob:")):
            route.continue_()
        else:
            self.blocked.append(url)
            route.abort()

    @property
    def status_locator(self) -> Any:
        return self.page.get_by_text(STATUS_RE)

    def status(self) -> tuple[float, str]:
        m = STATUS_RE.match(self.status_locator.inner_text().strip())
        assert m, "status line missing"
        return float(m.group(1)), m.group(2)

    def button(self, name: str) -> Any:
        return self.page.get_by_role("button", name=name, exact=True)

    def ensure_paused(self) -> None:
        if self.button("Pause").count():
            self.button("Pause").click()
        self.button("Play").wait_for(timeout=5_000)

    def open_folder(self, name: str) -> None:
        self.page.get_by_text(name, exact=True).first.click()

    def slider(self, label: str) -> Any:
        tag = self.page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$"))
        uid = tag.first.get_attribute("for")
        return self.page.locator(f'[id="{uid}"] [role="slider"]')

    def close(self) -> None:
        self.context.close()


@pytest.fixture(scope="module")
def viewer(browser: Any, served: tuple[Runner, Dashboard]) -> Iterator[Viewer]:
    v = Viewer(browser, served[1].url)
    yield v
    v.close()


def test_page_loads_without_leaving_loopback(viewer: Viewer,
                                             served: tuple[Runner, Dashboard]) -> None:
    port = served[1].port
    t, mode = viewer.status()
    assert mode in ("adaptive", "MPC") and t >= 0.0
    for name in ("Pause", "Step", "Reset"):
        assert viewer.button(name).count() == 1
    assert viewer.page.get_by_text("Speed", exact=True).count() >= 1
    assert viewer.page.get_by_text("Preset", exact=True).count() >= 1
    assert viewer.requests and not viewer.blocked, viewer.blocked
    hosts = {urlsplit(u).hostname for u in viewer.requests if not u.startswith(("data:",
                                                                               "blob:"))}
    assert hosts == {"127.0.0.1"}, viewer.requests
    assert {urlsplit(u).port for u in viewer.requests if u.startswith(("http", "ws"))} == {port}


def test_status_time_advances_while_playing(viewer: Viewer,
                                            served: tuple[Runner, Dashboard]) -> None:
    """The status line follows the run. (The real-time pace itself is the runner's, tested
    exactly on a fake clock in tests/test_runner.py; no wall-clock rate is asserted here.)"""
    runner = served[0]
    runner.set_speed(1.0)
    runner.play()
    viewer.button("Pause").wait_for(timeout=5_000)
    t0 = viewer.status()[0]
    assert wait_for(lambda: viewer.status()[0] >= t0 + 0.5, 10.0), "the status stood still"
    runner.pause()
    assert runner.wait_applied()
    t = round(runner.snapshot().t, 2)
    assert wait_for(lambda: viewer.status()[0] == t, 5.0), (viewer.status(), t)


def test_pause_stops_time(viewer: Viewer, served: tuple[Runner, Dashboard]) -> None:
    runner = served[0]
    runner.play()
    viewer.button("Pause").click()
    viewer.button("Play").wait_for(timeout=5_000)
    assert wait_for(lambda: not runner.snapshot().playing, 5.0)
    assert runner.wait_applied()
    t = round(runner.snapshot().t, 2)
    # the browser shows the time the run stopped at (that a paused runner takes no sample
    # is tested on a fake clock in tests/test_runner.py)
    assert wait_for(lambda: viewer.status()[0] == t, 5.0), (viewer.status(), t)
    assert not runner.snapshot().playing and round(runner.snapshot().t, 2) == t


def test_step_advances_one_sample(viewer: Viewer, served: tuple[Runner, Dashboard]) -> None:
    runner = served[0]
    viewer.ensure_paused()
    assert runner.wait_applied()
    k0, t0 = runner.snapshot().step, viewer.status()[0]
    viewer.button("Step").click()
    assert wait_for(lambda: viewer.status()[0] == pytest.approx(t0 + 0.01), 5.0)
    assert runner.snapshot().step == k0 + 1
    viewer.button("Step Δt_MPC").click()
    assert wait_for(lambda: viewer.status()[0] == pytest.approx(t0 + 0.06), 5.0)
    assert runner.snapshot().step == k0 + 6


def test_reset_restarts_and_keeps_play_state(viewer: Viewer,
                                             served: tuple[Runner, Dashboard]) -> None:
    runner = served[0]
    viewer.ensure_paused()
    viewer.button("Step").click()
    assert wait_for(lambda: viewer.status()[0] > 0.0, 5.0)
    viewer.button("Reset").click()
    assert wait_for(lambda: viewer.status() == (0.0, "adaptive"), 5.0)
    assert not runner.snapshot().playing and viewer.button("Play").count() == 1
    viewer.button("Play").click()
    viewer.button("Pause").wait_for(timeout=5_000)
    assert wait_for(lambda: viewer.status()[0] > 1.0, 10.0)
    viewer.button("Reset").click()
    assert wait_for(lambda: viewer.status()[0] < 0.5, 5.0)
    assert runner.snapshot().playing and viewer.button("Pause").count() == 1


def test_slider_moved_in_the_browser_changes_the_simulation(
        viewer: Viewer, served: tuple[Runner, Dashboard]) -> None:
    runner = served[0]
    runner.play()
    before = runner.sim_params["adaptive.gamma_w"]
    viewer.open_folder("Learning")
    thumb = viewer.slider("Γ_W")
    thumb.wait_for(timeout=5_000)
    thumb.focus()
    t_press = time.monotonic()
    thumb.press("ArrowRight")
    changed = wait_for(lambda: runner.sim_params["adaptive.gamma_w"] != before, 5.0,
                       every=0.002)
    latency = time.monotonic() - t_press
    assert changed, "the slider change did not reach the simulation"
    assert runner.sim_params["adaptive.gamma_w"] == pytest.approx(before + 0.1)
    assert latency < 1.0, f"slider-to-simulation latency {latency * 1e3:.0f} ms"


def test_second_browser_sees_the_same_simulation(browser: Any, viewer: Viewer,
                                                 served: tuple[Runner, Dashboard]) -> None:
    runner, dash = served
    other = Viewer(browser, dash.url)
    try:
        (t1, _), (t2, _) = viewer.status(), other.status()
        assert abs(t1 - t2) < 0.5
        viewer.ensure_paused()
        assert wait_for(lambda: other.button("Play").count() == 1, 5.0)
        time.sleep(0.3)
        expected = status_text(runner.snapshot())
        assert wait_for(lambda: other.status_locator.inner_text() == expected, 5.0)
        assert viewer.status_locator.inner_text() == expected
        other.open_folder("Learning")
        gamma = runner.params["adaptive.gamma_w"]
        assert other.slider("Γ_W").get_attribute("aria-valuenow") == f"{gamma:g}"
    finally:
        other.close()


def test_switch_is_announced_and_screenshot(viewer: Viewer, served: tuple[Runner, Dashboard],
                                            tmp_path: Path) -> None:
    runner, dash = served
    dash.session.load_preset("paper")
    runner.set_speed(SPEED_FASTEST)
    runner.play()
    assert wait_for(lambda: runner.snapshot().mode == MODE_MPC, 30.0)
    viewer.page.get_by_text("Switch to MPC").first.wait_for(timeout=10_000)
    assert wait_for(lambda: runner.snapshot().t > 37.5, 30.0)
    runner.set_speed(1.0)
    assert wait_for(lambda: viewer.status()[1] == "MPC", 5.0)
    assert "MPC" in viewer.page.locator("span", has_text="● MPC").first.inner_text()
    warning = viewer.page.locator(".mantine-Notification-root",
                                  has_text="Software WebGL rendering")
    if warning.count():
        warning.first.locator("button").first.click()
    viewer.page.set_viewport_size(SCREENSHOT_VIEWPORT)
    time.sleep(2.0)
    target = SCREENSHOT if os.environ.get("CLMPC_UPDATE_SCREENSHOTS") == "1" else \
        tmp_path / SCREENSHOT.name
    viewer.page.screenshot(path=str(target))
    assert target.stat().st_size > 50_000


def test_server_stops_cleanly_and_frees_its_port(served: tuple[Runner, Dashboard]) -> None:
    runner, dash = served
    port = dash.port
    runner.stop()
    dash.stop()
    assert not runner.alive
    assert wait_for(lambda: port_is_free(port), 5.0)
