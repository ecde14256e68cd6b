"""Issue 12 in the system Chromium (``/usr/bin/chromium``) through Playwright: what a user
types is applied once, with its final value, and a refused value is replaced in the widget
by the value in use. Skips when Chromium or Playwright is missing, except in CI.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterator
from typing import Any

import helpers
import pytest

from clmpc_app.core.params import SPEC_BY_KEY
from clmpc_app.core.records import StepRecord
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.commit import SETTLE_S
from clmpc_app.dashboard.controls import control_label
from clmpc_app.runner import Runner
from clmpc_app.support.clock import FakeClock

pytestmark = [pytest.mark.browser, pytest.mark.slow]

LAPTOP = {"width": 1366, "height": 768}


def wait_for(pred: Callable[[], Any], timeout: float = 10.0, every: float = 0.02) -> Any:
    return helpers.wait_for(pred, timeout, every)


@pytest.fixture(scope="module")
def commit_clock() -> FakeClock:
    """The settler's time: a keystroke is never applied early because the machine is slow
    to deliver the next one; the tests move this clock past the quiet time."""
    return FakeClock(settle_timeout=10.0)


@pytest.fixture(scope="module")
def served(commit_clock: FakeClock) -> Iterator[tuple[Runner, Dashboard, list[StepRecord]]]:
    with helpers.served_dashboard("paper", {"commit_clock": commit_clock},
                                  playing=False) as (runner, dash):
        seen: list[StepRecord] = []
        unsubscribe = runner.records.subscribe(seen.append)
        yield runner, dash, seen
        unsubscribe()


@pytest.fixture(scope="module")
def page(served: tuple[Runner, Dashboard, list[StepRecord]]) -> Iterator[Any]:
    with helpers.dashboard_page(served[1].url, LAPTOP) as p:
        yield p


def open_folder(page: Any, name: str) -> None:
    """Open a parameter folder (they sit in the controls' form; "MPC" is also a legend)."""
    page.locator("form").get_by_text(name, exact=True).first.click()


def shown_box(page: Any, folder: str, label: str) -> Any:
    """The number box labelled ``label``, its folder opened if it is closed."""
    box = helpers.labelled_input(page, label)
    if not box.is_visible():
        open_folder(page, folder)
    box.wait_for(timeout=10_000)
    return box


def param_events(seen: list[StepRecord], key: str) -> list[str]:
    return [e.text for r in seen for e in r.events
            if e.kind == "param_change" and e.text.startswith(f"{key}:")]


def test_typing_a_multi_digit_number_applies_only_the_final_value(
        page: Any, served: tuple[Runner, Dashboard, list[StepRecord]]) -> None:
    runner, dash, seen = served
    box = shown_box(page, "Limits", control_label(SPEC_BY_KEY["limits.p_max"]))
    arrivals: list[tuple[float, Any]] = []
    dash.controls.controls["limits.p_max"].handles[0].on_update(
        lambda e: arrivals.append((time.monotonic(), e.target.value)))
    touches = dash.controls.settler.touches
    box.click()
    box.press("Control+a")
    box.press_sequentially("40", delay=120)  # a user's typing pace
    box.press("Enter")
    assert wait_for(lambda: runner.params["limits.p_max"] == 40.0, 5.0)
    # both keystrokes ("4", "40") have reached the settler and nothing waits in it: no
    # later commit can come (instead of sleeping to see whether one does)
    assert wait_for(lambda: dash.controls.settler.touches == touches + 2, 5.0), arrivals
    assert dash.controls.settled()
    runner.step()
    assert runner.wait_applied()
    assert runner.params["limits.p_max"] == 40.0
    assert param_events(seen, "limits.p_max") == ["limits.p_max: 80 -> 40 (dashboard)"], \
        arrivals
    assert box.input_value() == "40"


def test_typing_without_enter_applies_after_a_pause(
        page: Any, served: tuple[Runner, Dashboard, list[StepRecord]],
        commit_clock: FakeClock) -> None:
    runner, dash, _ = served
    box = shown_box(page, "MPC", control_label(SPEC_BY_KEY["mpc.horizon"]))
    touches = dash.controls.settler.touches
    box.click()
    box.press("Control+a")
    box.press_sequentially("60", delay=150)  # "6" alone is below N_c = 10
    assert wait_for(lambda: dash.controls.settler.touches == touches + 2, 5.0)
    assert runner.params["mpc.horizon"] == 30            # the settler's clock stood still
    commit_clock.advance(SETTLE_S)                       # the pause after typing
    assert wait_for(lambda: runner.params["mpc.horizon"] == 60, 5.0)
    assert dash.controls.settled()
    assert "refused" not in dash.panel.messages.line.content
    assert box.input_value() == "60"


def test_a_refused_value_is_replaced_by_the_value_in_use(
        page: Any, served: tuple[Runner, Dashboard, list[StepRecord]]) -> None:
    runner, dash, _ = served
    box = shown_box(page, "Limits", control_label(SPEC_BY_KEY["limits.p_max"]))
    before = runner.params["limits.p_max"]
    box.click()
    box.press("Control+a")
    box.press_sequentially("2000", delay=100)
    box.press("Enter")
    assert wait_for(lambda: box.input_value() == f"{before:g}", 5.0), box.input_value()
    assert runner.params["limits.p_max"] == before
    assert dash.controls.disagreeing() == {}
    page.get_by_text(re.compile(r"p_max stays")).first.wait_for(timeout=5_000)
