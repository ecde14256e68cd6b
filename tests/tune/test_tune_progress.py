"""The progress bar of clmpc tune: a bar with the time left on a terminal, silent elsewhere."""

from __future__ import annotations

import io

from clmpc_app.tune.progress import TrialProgress


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_on_a_terminal_the_bar_shows_trials_infeasible_and_the_eta():
    stream, clock = io.StringIO(), Clock()
    p = TrialProgress(8, 2, stream, tty=True, clock=clock)
    p.start()
    clock.t = 10.0
    p.update([True, False])               # 2 trials in 10 s: 4 left take 20 s
    text = stream.getvalue()
    assert "\r[" in text and "4/8 trials" in text and "1 infeasible" in text
    assert "12.0 trials/min" in text and "ETA 20 s" in text
    p.close()
    assert stream.getvalue().endswith("\n")


def test_not_on_a_terminal_it_writes_nothing():
    stream = io.StringIO()
    p = TrialProgress(4, 0, stream, tty=False)
    p.start()
    p.update([True] * 4)
    p.close()
    assert stream.getvalue() == ""
