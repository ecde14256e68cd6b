"""The Tune folder in the system Chromium (``/usr/bin/chromium``) through Playwright: a tune
chosen in the page (keys, objectives, constraints, budget), Start, the Pareto front drawn
while it runs, the table once it has finished, Apply (the "modified" mark lists the point's
values, Revert all puts them back), then Stop of a second, long tune (no process left, the
folder resumable). Skips when Chromium or Playwright is missing, except in CI."""

from __future__ import annotations

import re
import threading
from pathlib import Path
from typing import Any

import helpers
import pytest

from clmpc_app.dashboard.tune_view import TuneCatalog, attach

pytestmark = [pytest.mark.browser, pytest.mark.slow]

VIEWPORT = {"width": 1600, "height": 1200}


def _labelled(page: Any, label: str) -> Any:
    """The input under the label ``label`` (text inputs' ``for`` points nowhere in viser)."""
    tag = page.locator("label").filter(has_text=re.compile(f"^{re.escape(label)}$")).first
    return tag.locator("xpath=ancestor::div[.//input][1]").locator("input").first


def _choose(page: Any, label: str, option: str) -> None:
    """Pick ``option`` in the dropdown labelled ``label`` (a Mantine combobox)."""
    _labelled(page, label).click()
    page.get_by_role("option", name=option, exact=True).click()


def _type(page: Any, label: str, text: str) -> None:
    box = _labelled(page, label)
    box.click()
    box.press("Control+a")
    box.fill(text)
    box.press("Enter")


def _button(page: Any, name: str) -> Any:
    return page.get_by_role("button", name=name, exact=True)


def _plotted(page: Any) -> int:
    """Pixels of the Pareto and dominated colours in the page's Pareto front chart (its
    canvas, read in the browser): the points uPlot has drawn."""
    return page.evaluate("""() => {
        for (const el of document.querySelectorAll('.uplot')) {
            const title = el.querySelector('.u-title');
            if (!title || title.textContent !== 'Pareto front') continue;
            const canvas = el.querySelector('canvas');
            const px = canvas.getContext('2d').getImageData(0, 0, canvas.width,
                                                            canvas.height).data;
            let n = 0;
            for (let i = 0; i < px.length; i += 4) {
                const [r, g, b] = [px[i], px[i + 1], px[i + 2]];
                if ((Math.abs(r - 214) < 20 && Math.abs(g - 39) < 20 && Math.abs(b - 40) < 20)
                    || (Math.abs(r - 31) < 20 && Math.abs(g - 119) < 20
                        && Math.abs(b - 180) < 20)) n++;
            }
            return n;
        }
        return -1;
    }""")


def test_choose_start_watch_apply_revert_and_stop_in_chromium(tmp_path: Path) -> None:
    root = tmp_path / "tunes"
    with helpers.served_dashboard("paper", playing=False) as (runner, dash):
        view = attach(dash, None, root=root, workers=2)
        try:
            with helpers.dashboard_page(dash.url, VIEWPORT) as page:
                page.get_by_text("Tune", exact=True).first.click()         # open the folder
                page.get_by_text("No tune yet").first.wait_for(timeout=10_000)
                # the keys: switch.eps_tol out, adaptive.gamma_w in (gamma_wb stays)
                _choose(page, "Key", "switch.eps_tol")
                _button(page, "Remove key").click()
                _choose(page, "Key", "adaptive.gamma_w")
                assert helpers.wait_for(lambda: view.key.value == "adaptive.gamma_w", 5.0)
                _type(page, "Low", "1")
                _type(page, "High", "20")
                _button(page, "Add key").click()
                page.get_by_text("adaptive.gamma_w in 1 … 20").first.wait_for(timeout=5_000)
                assert list(view.chosen) == ["adaptive.gamma_wb", "adaptive.gamma_w"]
                _choose(page, "Objective 1", "rms_cmd")
                _choose(page, "Objective 2", "w_err_final")
                _type(page, "Constraints", "qp_failures == 0; not_diverged")
                for label, value in (("Trials", "8"), ("Runs per trial", "1"),
                                     ("W* ± %", "0"), ("Run length (s)", "3")):
                    _type(page, label, value)
                assert helpers.wait_for(
                    lambda: (view.trials.value, view.seeds.value, view.uncertainty.value,
                             view.duration.value) == (8, 1, 0, 3), 5.0), (
                    view.trials.value, view.seeds.value, view.uncertainty.value,
                    view.duration.value)
                _button(page, "Start").click()
                page.get_by_text(re.compile(r"tune 'dashboard-1' started")).first.wait_for(
                    timeout=10_000)
                # live: trials told and points drawn while the tune runs
                page.get_by_text(re.compile(r"dashboard\S*1.*trials told.*running")
                                 ).first.wait_for(timeout=60_000)
                shown = _plotted(page)
                if not (root / "dashboard-1" / "study.db").is_file() or \
                        TuneCatalog(root / "dashboard-1").told == 0:
                    assert shown == 0                       # nothing told: nothing drawn
                drawn = helpers.wait_for(lambda: _plotted(page) > 0 and view.running, 120,
                                         0.1)
                assert drawn, "no point drawn while the tune ran"
                assert helpers.wait_for(lambda: not view.running, 120, 0.2)
                page.get_by_text(re.compile(r"tune 'dashboard-1' finished")).first.wait_for(
                    timeout=10_000)
                # the table, once finished; its header names the keys and objectives
                page.locator("th", has_text="adaptive.gamma_w").first.wait_for(timeout=10_000)
                assert page.locator("th", has_text="w_err_final (held-out)").count() == 1
                assert page.locator("[role=progressbar]").count() >= 1
                cat = TuneCatalog(root / "dashboard-1")
                assert cat.told == 8
                point = cat.points[0]
                before = runner.params
                _button(page, "Apply").click()
                want = point["params"]
                assert helpers.wait_for(
                    lambda: runner.params["adaptive.gamma_w"] == want["adaptive.gamma_w"], 5.0)
                page.get_by_text(re.compile(r"modified: 2")).first.wait_for(timeout=5_000)
                page.get_by_text(re.compile(r"Γ_W \(adaptive\.gamma_w\) 6 → ")).first.wait_for(
                    timeout=5_000)
                _button(page, "Revert all").click()
                assert helpers.wait_for(lambda: runner.params == before, 5.0)
                page.get_by_text(re.compile(r"paper · as loaded")).first.wait_for(
                    timeout=5_000)
                # a long tune, stopped from the page
                threads = threading.active_count()
                _type(page, "Trials", "2000")
                assert helpers.wait_for(lambda: view.trials.value == 2000, 5.0)
                _button(page, "Start").click()
                page.get_by_text(re.compile(r"tune 'dashboard-2' started")).first.wait_for(
                    timeout=10_000)
                assert helpers.wait_for(lambda: (root / "dashboard-2" / "study.db").is_file()
                                        and TuneCatalog(root / "dashboard-2").told >= 1,
                                        60, 0.2)
                job = view.job
                _button(page, "Stop").click()
                page.get_by_text(re.compile(r"tune 'dashboard-2' stopped")).first.wait_for(
                    timeout=60_000)
                assert job is not None and job.survivors() == []
                assert job.returncode == 130, job.last_error()
                assert helpers.wait_for(lambda: threading.active_count() <= threads, 10.0)
                _button(page, "Resume").wait_for(timeout=5_000)
                told = TuneCatalog(root / "dashboard-2").told
                assert 1 <= told < 2000
        finally:
            view.close()
