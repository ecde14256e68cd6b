"""The dashboard of ``wing_rock_tarn_hsu`` in the system Chromium: the weights chart has the
plant's five series named by its basis terms, the charts use its states and units, the
weight controls have five entries, and the page raises no error."""

from __future__ import annotations

from typing import Any

import helpers
import pytest

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_the_browser_shows_the_plants_charts_and_controls() -> None:
    with helpers.served_dashboard("wing_rock_tarn_hsu", playing=True) as (runner, dash), \
            helpers.chromium() as browser:
        page = browser.new_context(viewport={"width": 1600, "height": 1000}).new_page()
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(f"http://127.0.0.1:{dash.port}/")
        page.wait_for_function(
            "() => !document.body.innerText.includes('Connecting...')", timeout=30_000)

        def text() -> Any:
            return page.evaluate("() => document.body.innerText")

        assert helpers.wait_for(lambda: "Roll rate dφ/dτ" in text(), 30.0)
        body = text()
        for label in ("W₀ · φ", "W₃ · φφ′²", "W₄ · φ³", "W*₄", "Weights W vs W* (dotted)"):
            assert label in body, label
        assert "W₅" not in body and "W*₅" not in body
        assert helpers.wait_for(lambda: runner.snapshot().t > 1.0, 30.0)
        assert runner.error is None and errors == []
        page.get_by_text("Plant & command").first.click()
        assert helpers.wait_for(lambda: "W*₂ · φ²φ′" in text(), 10.0)
