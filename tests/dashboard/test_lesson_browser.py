"""The dashboard's Lesson panel and Figures button.

The first tests drive :class:`~clmpc_app.dashboard.lesson_panel.LessonPlayer` on a real
runner thread and compare it with the headless lesson run (the dashboard must pause on the
very sample where ``clmpc run LESSON`` reaches each checkpoint). The browser tests walk a
lesson in the system Chromium with Next and Back, check the pause, the rendered markdown and
that a second browser shows the same step, open a lesson from the Preset dropdown and
download the figures.
"""

from __future__ import annotations

import io
import struct
import time
import zipfile
from collections.abc import Callable, Iterator
from typing import Any

import helpers
import pytest
from helpers import free_port
from test_browser import VIEWPORT

from clmpc_app.analysis import figures
from clmpc_app.config import lessons, presets
from clmpc_app.config.locate import builtin_root
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.figures_button import RunCollector, current_figures, download_name
from clmpc_app.dashboard.lesson_panel import LessonPlayer, progress_text
from clmpc_app.runner import SPEED_FASTEST, Runner

LESSON = "lesson_5_plant_change"      # one run, six steps, every kind of event checkpoint


def wait_for(pred: Callable[[], Any], timeout: float = 30.0) -> Any:
    return helpers.wait_for(pred, timeout, 0.01)


@pytest.fixture(scope="module")
def headless() -> lessons.LessonRun:
    lesson = lessons.load(LESSON)
    assert lesson is not None
    return lessons.run(lesson)


def _player(name: str) -> tuple[Runner, LessonPlayer]:
    runner = Runner(presets.load(name), playing=False, speed=SPEED_FASTEST).start()
    player = LessonPlayer(runner)
    lesson = lessons.load(name)
    assert lesson is not None
    player.open(lesson)
    runner.play()
    return runner, player


def _paused(player: LessonPlayer, number: int) -> bool:
    v = player.view
    return v.number == number and v.status in ("reached", "ended")


# ---------------------------------------------------------------------- player (no browser)
def test_the_dashboard_pauses_on_the_headless_checkpoints(headless):
    runner, player = _player(LESSON)
    try:
        for cp in headless.checkpoints:
            assert wait_for(lambda cp=cp: _paused(player, cp.step)), player.view
            view = player.view
            assert view.status == "reached" and view.t_reached == cp.t, (cp, view)
            assert wait_for(lambda: not runner.snapshot().playing, 5.0)
            time.sleep(0.05)
            snap = runner.snapshot()
            assert snap.step == cp.record.step + 1 and not snap.playing    # no sample more
            assert player.next() == (cp.step < len(headless.checkpoints))
        assert "end of the lesson" in progress_text(player.view)
    finally:
        runner.stop()
        player.stop()


def test_back_replays_the_previous_step_from_its_start(headless):
    runner, player = _player(LESSON)
    try:
        for number in (1, 2, 3):
            assert wait_for(lambda n=number: _paused(player, n))
            player.next()
        assert wait_for(lambda: _paused(player, 4))
        runner.set_speed(2.0)
        assert player.back()
        assert player.view.status == "seeking" and player.view.number == 1
        assert wait_for(lambda: _paused(player, 3))
        assert player.view.t_reached == headless.checkpoints[2].t
        assert runner.snapshot().speed == 2.0      # the speed before Back is restored
    finally:
        runner.stop()
        player.stop()


@pytest.mark.slow
def test_live_and_reset_steps_apply_their_values():
    name = "lesson_4_constraints"
    headless = lessons.run(lessons.load(name))
    runner, player = _player(name)
    try:
        for cp in headless.checkpoints:
            assert wait_for(lambda cp=cp: _paused(player, cp.step)), player.view
            assert player.view.t_reached == cp.t
            step = player.view.step
            for key, value in step.set.items():
                assert runner.sim_params[key] == value
            player.next()
        assert runner.sim_params["controller"] == "clmrac"
    finally:
        runner.stop()
        player.stop()


@pytest.mark.slow
def test_collector_keeps_the_current_run_and_makes_the_figures():
    runner = Runner(presets.load("paper").replace({"sim.duration": 6.0}), playing=False,
                    speed=SPEED_FASTEST).start()
    collector = RunCollector(runner, max_samples=400)
    try:
        assert current_figures(collector) is None
        runner.play()
        assert wait_for(lambda: runner.snapshot().finished)
        cols, _ = collector.snapshot()
        assert len(cols["t"]) == 400 and collector.dropped == 201
        name, data = current_figures(collector)
        assert name == download_name("paper", 3.99) == "figures-paper-t4s.zip"
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            assert len(zf.namelist()) == 9
            assert "first 400 samples" in zf.read(f"{name[:-4]}/index.html").decode()
        runner.reset()
        assert wait_for(lambda: len(collector.snapshot()[0]["t"]) < 400, 5.0)
    finally:
        runner.stop()
        collector.close()


# ---------------------------------------------------------------------- in the browser
@pytest.fixture(scope="module")
def served() -> Iterator[tuple[Runner, Dashboard]]:
    with helpers.served_dashboard(LESSON, playing=False, speed=SPEED_FASTEST) as served:
        served[0].play()     # the dashboard opened the lesson at t = 0
        yield served


@pytest.fixture(scope="module")
def browser(served: tuple[Runner, Dashboard]) -> Iterator[Any]:
    with helpers.chromium() as b:
        yield b


class Tab:
    def __init__(self, browser: Any, url: str) -> None:
        self.context = browser.new_context(viewport=VIEWPORT, accept_downloads=True)
        self.page = self.context.new_page()
        self.page.goto(url)
        self.page.wait_for_function(
            "() => !document.body.innerText.includes('Connecting...')", timeout=30_000)
        self.page.get_by_text("Lesson", exact=True).first.wait_for(timeout=30_000)

    def button(self, name: str) -> Any:
        return self.page.get_by_role("button", name=name, exact=True)

    def choose(self, label: str, option: str) -> None:
        """Pick ``option`` in the dropdown labelled ``label`` (a Mantine combobox)."""
        tag = self.page.locator("label").filter(has_text=label).first
        self.page.locator(f'[id="{tag.get_attribute("for")}"]').click()
        self.page.get_by_role("option", name=option, exact=True).click()

    def progress(self, text: str) -> Any:
        return self.page.get_by_text(text, exact=False).first

    def close(self) -> None:
        self.context.close()


@pytest.mark.browser
@pytest.mark.slow
def test_walk_a_lesson_with_next_in_two_browsers(browser, served, headless):
    runner, dash = served
    lesson = lessons.load(LESSON)
    a = Tab(browser, dash.url)
    b = Tab(browser, dash.url)
    try:
        n = len(lesson.steps)
        for cp, step in zip(headless.checkpoints, lesson.steps, strict=True):
            head = step.text.strip().splitlines()[0].lstrip("# ").strip()
            for tab in (a, b):
                # the step's markdown is rendered: its heading is an <h4>, "Question:" bold
                tab.page.locator("h4", has_text=head).first.wait_for(timeout=30_000)
                assert tab.page.locator("strong", has_text="Question:").count() >= 1
                tab.progress(f"Step {cp.step} of {n}").wait_for(timeout=30_000)
                # "paused at t = 10.00 s" or "paused at the switch to MPC (t = 22.78 s)"
                tab.progress(f"t = {cp.t:.2f} s").wait_for(timeout=60_000)
            assert not runner.snapshot().playing
            assert a.button("Play").count() == 1 and b.button("Play").count() == 1
            assert runner.snapshot().step == cp.record.step + 1
            if cp.step < n:
                (a if cp.step % 2 else b).button("Next").click()
        assert a.button("Next").is_disabled() and b.button("Next").is_disabled()
        a.progress("end of the lesson").wait_for(timeout=10_000)
        b.button("Back").click()
        for tab in (a, b):
            tab.progress(f"Step {n - 1} of {n}").wait_for(timeout=30_000)
            tab.progress(f"t = {headless.checkpoints[n - 2].t:.2f} s").wait_for(
                timeout=60_000)
    finally:
        a.close()
        b.close()


@pytest.mark.browser
@pytest.mark.slow
def test_preset_dropdown_opens_and_closes_a_lesson_and_figures_download(browser, served):
    runner, dash = served
    tab = Tab(browser, dash.url)
    try:
        lesson = lessons.load("lesson_3_switch")
        title = lesson.title
        tab.choose("Preset", "lesson_3_switch")
        tab.page.locator("h3", has_text=title).first.wait_for(timeout=15_000)
        tab.progress(f"Step 1 of {len(lesson.steps)}").wait_for(timeout=10_000)
        eps = lesson.steps[0].params["switch.eps_tol"]
        assert wait_for(lambda: runner.params["switch.eps_tol"] == eps, 5.0)
        if tab.button("Play").count():      # a preset load keeps the play state
            tab.button("Play").click()
        tab.progress("at t = 40.00 s").wait_for(timeout=60_000)     # step 1: until t >= 40
        with tab.page.expect_download(timeout=60_000) as info:
            tab.button("Figures").click()
        download = info.value
        assert download.suggested_filename == "figures-lesson_3_switch-t40s.zip"
        with zipfile.ZipFile(download.path()) as zf:
            folder = download.suggested_filename[:-4]
            names = sorted(zf.namelist())
            assert names == sorted(f"{folder}/{n}" for n in
                                   [*(f"{f}.{e}" for f in figures.FIGURES
                                      for e in ("png", "svg")), "index.html"])
            png = zf.read(f"{folder}/fig2_performance.png")
            assert struct.unpack(">II", png[16:24]) == figures.png_size("fig2_performance")
        tab.choose("Preset", "paper")
        assert wait_for(lambda: dash.lesson.view.lesson is None, 10.0)
        tab.page.locator("h3", has_text=title).first.wait_for(state="hidden", timeout=10_000)
    finally:
        tab.close()


@pytest.mark.browser
@pytest.mark.slow
def test_clmpc_serve_opens_a_lesson_file(browser, tmp_path):
    import signal
    import subprocess
    import sys

    source = (builtin_root() / "lesson_5_plant_change.toml").read_text()
    mine = tmp_path / "my_lesson.toml"
    mine.write_text(source.replace('name = "lesson_5_plant_change"', 'name = "my_lesson"')
                    .replace('title = "A plant change in flight and the switch back"',
                             'title = "My own plant-change lesson"'))
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "serve", str(mine), "--port",
                             str(port), "--paused"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        while "clmpc dashboard:" not in line and proc.poll() is None:
            line = proc.stdout.readline()
        assert f":{port}/" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        tab = Tab(browser, f"http://127.0.0.1:{port}/")
        try:
            tab.page.locator("h3", has_text="My own plant-change lesson").first.wait_for(
                timeout=15_000)
            tab.progress("Step 1 of 6").wait_for(timeout=10_000)
            assert tab.button("Play").count() == 1          # --paused is kept
        finally:
            tab.close()
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0
