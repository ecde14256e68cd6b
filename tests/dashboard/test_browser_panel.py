"""The side panel in the system Chromium (``/usr/bin/chromium``) through Playwright (issue 12):
the "modified" mark and Revert all, a plant change that Reset undoes, and what viser does
with text inputs' labels. Skips when Chromium or Playwright is missing, except in CI.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from typing import Any

import helpers
import pytest

from clmpc_app.core.params import PAPER_W, SPEC_BY_KEY
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.controls import control_label
from clmpc_app.runner import Runner

pytestmark = [pytest.mark.browser, pytest.mark.slow]

VIEWPORT = {"width": 1600, "height": 1000}
P_MAX = control_label(SPEC_BY_KEY["limits.p_max"])
W0 = "W*₀ · 1"  # the first element of W* (Plant & command)


def wait_for(pred: Callable[[], Any], timeout: float = 10.0) -> Any:
    return helpers.wait_for(pred, timeout, 0.02)


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[Runner, Dashboard]]:
    with helpers.served_dashboard("paper", playing=False) as served:
        yield served


@pytest.fixture(scope="module")
def page(served: tuple[Runner, Dashboard]) -> Iterator[Any]:
    with helpers.dashboard_page(served[1].url, VIEWPORT) as p:
        yield p


def own_input(page: Any, label: str) -> Any:
    """The input the label's ``for`` names (nothing for a text input)."""
    uid = page.evaluate("""(label) => [...document.querySelectorAll('label')]
        .find(e => e.textContent.trim() === label)?.getAttribute('for')""", label)
    return page.locator(f'input[id="{uid}"]')


def shown_box(page: Any, folder: str, label: str) -> Any:
    box = helpers.labelled_input(page, label)
    if not box.is_visible():
        page.locator("form").get_by_text(folder, exact=True).first.click()
    box.wait_for(timeout=10_000)
    return box


def button(page: Any, name: str) -> Any:
    return page.get_by_role("button", name=name, exact=True)


def test_a_typed_change_is_marked_and_revert_all_puts_it_back(
        page: Any, served: tuple[Runner, Dashboard]) -> None:
    runner, dash = served
    box = shown_box(page, "Limits", P_MAX)
    box.click()
    box.press("Control+a")
    box.press_sequentially("40", delay=80)
    box.press("Enter")
    assert wait_for(lambda: runner.params["limits.p_max"] == 40.0, 5.0)
    page.get_by_text("p_max (limits.p_max) 80 → 40").wait_for(timeout=5_000)
    page.get_by_text("modified: 1").wait_for(timeout=5_000)
    button(page, "Revert all").click()
    assert wait_for(lambda: runner.params["limits.p_max"] == 80.0, 5.0)
    assert wait_for(lambda: box.input_value() == "80", 5.0), box.input_value()
    page.get_by_text("p_max (limits.p_max) 80 → 40").wait_for(state="detached",
                                                              timeout=5_000)
    assert page.get_by_text("modified:").count() == 0
    page.get_by_text(re.compile(r"paper · as loaded")).wait_for(timeout=5_000)
    assert button(page, "Revert all").count() == 0  # hidden when nothing is modified
    assert dash.controls.disagreeing() == {}


def test_reset_undoes_the_plant_change(page: Any, served: tuple[Runner, Dashboard]) -> None:
    runner = served[0]
    w0 = shown_box(page, "Plant & command", W0)
    button(page, "Plant change (−W*₀)").click()
    assert wait_for(lambda: runner.params["plant.W"][0] == -PAPER_W[0], 5.0)
    page.get_by_text("plant change: W*₀ 0.8 → −0.8").first.wait_for(timeout=5_000)
    assert wait_for(lambda: float(w0.input_value()) == -PAPER_W[0], 5.0)
    page.get_by_text(re.compile(r"Reset restores W\*")).wait_for(timeout=5_000)
    button(page, "Plant change (−W*₀)").click()  # twice is once
    page.get_by_text(re.compile(r"already changed")).wait_for(timeout=5_000)
    assert runner.params["plant.W"][0] == -PAPER_W[0]
    button(page, "Step").click()
    assert wait_for(lambda: runner.snapshot().step >= 1, 5.0)
    button(page, "Reset").click()
    assert wait_for(lambda: runner.params["plant.W"] == PAPER_W, 5.0)
    assert runner.wait_applied() and runner.sim_params["plant.W"] == PAPER_W
    assert wait_for(lambda: float(w0.input_value()) == PAPER_W[0], 5.0), w0.input_value()
    page.get_by_text(re.compile(r"Reset restored the preset's W\* \(W\*₀ −0\.8 → 0\.8\)")
                     ).first.wait_for(timeout=5_000)
    assert wait_for(lambda: page.get_by_text(re.compile(r"Reset restores W\*")).count() == 0,
                    5.0)  # the info line no longer warns


@pytest.mark.xfail(strict=True, reason="the parameters' number boxes are text inputs since "
                   "issue 22 (item 3: viser's number input misreads what is typed), and "
                   "viser 1.1.1's TextInput gives its <input> another id than its label's "
                   "for (see test_text_input_labels_point_at_their_inputs)")
def test_number_input_labels_point_at_their_inputs(page: Any) -> None:
    shown_box(page, "Limits", P_MAX)
    box = own_input(page, P_MAX)
    assert box.count() == 1 and box.get_attribute("type") != "hidden"


@pytest.mark.xfail(strict=True, reason="viser 1.1.1's TextInput renders <label for=uuid> but "
                   "gives its <input> Mantine's generated id, and no Python prop sets it: "
                   "text inputs cannot be reached through their labels (issue 12, item 9)")
def test_text_input_labels_point_at_their_inputs(page: Any) -> None:
    page.get_by_text("Save & record", exact=True).first.click()
    uid = page.evaluate(
        """() => {
            for (const el of document.querySelectorAll('label')) {
                if (el.textContent.trim() === 'Preset name') return el.getAttribute('for');
            }
            return null;
        }""")
    assert uid
    assert page.locator(f'input[id="{uid}"]').count() == 1
