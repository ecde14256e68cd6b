"""Fixtures shared by several test files, and the order the files are started in.

Under pytest-xdist (the README's command: ``-n auto --dist loadfile --no-loadscope-reorder``)
each test file runs on one worker, and the files are handed out in collection order. The
longest files are collected first (:data:`EARLY`), so that the compiled-core build does not
start last and leave the other workers idle meanwhile (docs/testing.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

from clmpc_app.config import presets
from clmpc_app.core.params import Params
from clmpc_app.runner import Runner

#: Test files started first, longest first (``--durations`` on the 2-core machine): the build
#: of the compiled core, the browser tests, the subprocess-heavy ones. Any other file keeps
#: its place after these.
EARLY = (
    "test_compiled.py", "test_limits.py", "test_outputs.py", "test_figures.py",
    "test_browser.py", "test_browser_timeline.py", "test_browser_polish.py", "test_load.py",
    "test_cli.py",
    "test_sweep.py", "test_sweep_exec.py", "test_lesson_browser.py",
    "test_browser_inspector.py", "test_browser_panel.py", "test_browser_trust.py",
    "test_recording_leaks.py", "test_inspector_view.py", "test_recording_atomic.py",
    "test_lessons.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Collect the files of :data:`EARLY` first, in that order (a stable sort: the tests of a
    file keep theirs, and so do all other files)."""
    rank = {name: i for i, name in enumerate(EARLY)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session", autouse=True)
def own_user_presets(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Each test process (each xdist worker) saves user presets in a folder of its own,
    never in ``~/.config/clmpc/presets``: tests that save presets neither see each other's
    files nor a developer's. A test that needs another folder sets ``$CLMPC_PRESET_DIR``
    itself (monkeypatch restores this one)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CLMPC_PRESET_DIR", str(tmp_path_factory.mktemp("user-presets")))
        yield


@pytest.fixture
def make_runner() -> Iterator[Callable[..., Runner]]:
    """Build started runners (the paper preset unless given parameters); every one is
    stopped, and checked to have stopped, after the test."""
    made: list[Runner] = []

    def make(params: Params | None = None, **kw: Any) -> Runner:
        runner = Runner(params or presets.load("paper"), **kw).start()
        made.append(runner)
        return runner

    yield make
    for runner in made:
        runner.stop()
        assert not runner.alive
