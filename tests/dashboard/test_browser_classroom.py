"""Classroom mode in a real headless Chromium (issue 26): the student link, a page whose
controls are disabled, a teacher's change arriving, the fork and the way back."""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from typing import Any

import helpers
import pytest
from helpers import free_port

from clmpc_app.config import presets
from clmpc_app.core.params import SPEC_BY_KEY
from clmpc_app.dashboard.classroom import Classroom
from clmpc_app.dashboard.controls import control_label
from clmpc_app.dashboard.tokens import ClassTokens, new_token
from clmpc_app.runner import Runner

pytestmark = pytest.mark.browser
LAPTOP = {"width": 1366, "height": 768}
STATUS = re.compile(r"^t = \d+\.\d{2} s")


def wait_for(pred: Callable[[], Any], timeout: float = 15.0) -> Any:
    return helpers.wait_for(pred, timeout, 0.05)


@pytest.fixture(scope="module")
def room() -> Iterator[Classroom]:
    helpers.require_chromium()
    runner = Runner(presets.load("paper")).start()
    room = Classroom(runner, ClassTokens(new_token(), new_token()), port=free_port(),
                     max_private=1, log=lambda line: None)
    try:
        yield room
    finally:
        runner.stop()
        room.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with helpers.chromium() as b:
        yield b


def button(page: Any, name: str) -> Any:
    return page.get_by_role("button", name=name, exact=True).first


def test_without_the_link_the_browser_gets_403(room: Classroom, browser: Any) -> None:
    context = browser.new_context()
    try:
        page = context.new_page()
        for url in (room.teacher.url, room.students.url):
            response = page.goto(url)
            assert response is not None and response.status == 403
            assert "open the link you were given" in page.content()
    finally:
        context.close()


def test_a_student_follows_with_controls_disabled_forks_and_returns(
        room: Classroom, browser: Any) -> None:
    context = browser.new_context(viewport=LAPTOP)
    try:
        page = context.new_page()
        page.goto(room.student_link)
        assert page.url == room.students.url           # the token left the address bar
        page.get_by_text(STATUS).first.wait_for(timeout=30_000)
        cookies = {c["name"]: c for c in context.cookies()}
        mine = cookies[room.student_access.cookie]
        assert mine["httpOnly"] and mine["sameSite"] == "Strict"
        assert wait_for(lambda: room.students_connected() == 1)
        for name in ("Play", "Reset", "Step"):
            assert button(page, name).is_disabled(), name
        assert button(page, "My own run").is_enabled()
        box = helpers.labelled_input(page, control_label(SPEC_BY_KEY["limits.p_max"]))
        assert box.is_disabled()
        assert page.evaluate("document.cookie") == ""  # HttpOnly: no script reads it
        # the teacher changes p_max: the student's box shows it
        room.runner.set_params({"limits.p_max": 55.0})
        assert wait_for(lambda: box.input_value() == "55")
        # My own run: a link to the private run appears for this student only
        button(page, "My own run").click()
        ready = page.get_by_role("link", name="open it")
        ready.wait_for(timeout=20_000)
        href = page.get_by_role("link", name="open it").get_attribute("href")
        run = next(iter(room.private.values()))
        assert href == run.url
        page.goto(href)
        assert page.url == run.dashboard.url
        page.get_by_text(STATUS).first.wait_for(timeout=30_000)
        assert wait_for(lambda: run.runner.snapshot().playing)   # plays once watched
        assert button(page, "Reset").is_enabled()
        own = helpers.labelled_input(page, control_label(SPEC_BY_KEY["limits.p_max"]))
        assert own.is_enabled() and own.input_value() == "55"
        page.locator("form").get_by_text("Limits", exact=True).first.click()
        own.fill("45")
        own.press("Enter")
        assert wait_for(lambda: run.runner.params["limits.p_max"] == 45.0)
        assert room.runner.params["limits.p_max"] == 55.0     # the teacher's is untouched
        page.get_by_text("Save & record", exact=True).first.click()
        assert page.get_by_text("Record", exact=True).first.is_visible()
        assert run.dashboard.panel.recording.record.disabled
        assert button(page, "Save preset").is_disabled()
        # Follow the teacher
        page.get_by_role("link", name="Follow the teacher").click()
        page.wait_for_url(room.students.url)
        page.get_by_text(STATUS).first.wait_for(timeout=30_000)
        page.get_by_text("All 1 private runs are in use").wait_for(timeout=10_000)
        assert button(page, "My own run").is_enabled()
        assert wait_for(lambda: not run.runner.snapshot().playing)   # its page left
    finally:
        context.close()
        room.runner.set_params({"limits.p_max": 80.0})
        for owner in tuple(room.private):
            room.free(owner)


def test_the_teacher_page_shows_the_class(room: Classroom, browser: Any) -> None:
    context = browser.new_context(viewport=LAPTOP)
    try:
        teacher = context.new_page()
        teacher.goto(room.teacher_link)
        assert teacher.url == room.teacher.url
        teacher.get_by_text(STATUS).first.wait_for(timeout=30_000)
        student = browser.new_context(viewport=LAPTOP)
        try:
            page = student.new_page()
            page.goto(room.student_link)
            page.get_by_text(STATUS).first.wait_for(timeout=30_000)
            teacher.get_by_text(re.compile(r"1 student connected")).wait_for(timeout=15_000)
            assert button(teacher, "Play").is_enabled() or button(teacher, "Pause").is_enabled()
        finally:
            student.close()
    finally:
        context.close()
