"""Small tune files and the real ``clmpc`` command for the tests of ``clmpc tune``."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

#: A tune whose runs take a few hundredths of a second: 3 s runs from a 10° roll.
SMALL = """
name = "small"
base = "paper"
seed = 3
trials = {trials}
batch = {batch}
sampler = "{sampler}"
constraints = {constraints}

[set]
"sim.duration" = {duration}
"sim.x0" = [10.0, 0.0]

[params]
"adaptive.gamma_w" = {{ low = 1.0, high = 20.0 }}
"adaptive.gamma_wb" = {{ low = 1.0, high = 20.0 }}

[objectives]
"rms_cmd" = {{ direction = "minimize", aggregate = "{aggregate}" }}
"w_err_final" = "minimize"

[robust]
seeds = [0, 1]
random = {{ "plant.W" = {{ dist = "scale", low = 0.9, high = 1.1 }} }}

[holdout]
seeds = [7]
points = 3
"""


@pytest.fixture
def small_tune(tmp_path: Path) -> Callable[..., Path]:
    """Write the small tune file (placeholders overridable, ``extra``: top-level lines
        put first) and return its path."""

    def write(name: str = "small.toml", trials: int = 8, batch: int = 4, sampler: str = "tpe",
              constraints: str = '["qp_failures == 0"]', duration: float = 3.0,
              aggregate: str = "mean", extra: str = "") -> Path:
        path = tmp_path / name
        path.write_text(extra + SMALL.format(trials=trials, batch=batch, sampler=sampler,
                                             constraints=constraints, duration=duration,
                                             aggregate=aggregate))
        return path

    return write


def clmpc(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """The real command, in a subprocess (this worktree's code via PYTHONPATH)."""
    return subprocess.run([sys.executable, "-m", "clmpc_app", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture
def run_clmpc() -> Callable[..., subprocess.CompletedProcess]:
    return clmpc
