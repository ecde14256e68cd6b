"""Fixtures shared by several test files."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

from clmpc_app.config import presets
from clmpc_app.core.params import Params
from clmpc_app.runner import Runner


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
