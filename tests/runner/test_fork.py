"""A forked Simulation goes on exactly as the original (the classroom's "My own run")."""

from __future__ import annotations

import numpy as np
import pytest

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.runner import Runner
from clmpc_app.runner.fork import fork_simulation


def columns(recs: list) -> np.ndarray:
    return np.array([[r.t, r.phi, r.p, r.delta, r.mode, *r.W] for r in recs])


@pytest.mark.parametrize("k", [300, 2500])   # learning (adaptive), and in MPC mode
def test_a_fork_goes_on_bit_for_bit_as_the_original(k: int) -> None:
    sim = Simulation(presets.load("paper"))
    for _ in range(k):
        sim.step()
    twin = fork_simulation(sim)
    again = fork_simulation(sim)
    assert twin.t == sim.t and twin.mode == sim.mode
    theirs = columns([sim.step() for _ in range(2500)])
    mine = columns([twin.step() for _ in range(2500)])
    np.testing.assert_array_equal(mine, theirs)
    np.testing.assert_array_equal(columns([again.step() for _ in range(2500)]), theirs)
    assert 1 in set(theirs[:, 4])   # the MPC ran in the compared stretch


def test_a_fork_is_independent_of_the_original() -> None:
    sim = Simulation(presets.load("paper"))
    for _ in range(2400):
        sim.step()
    twin = fork_simulation(sim)
    twin.set_params({"limits.p_max": 30.0}, "test")
    assert sim.params["limits.p_max"] == 80.0
    a = [sim.step().p for _ in range(300)]
    b = [twin.step().p for _ in range(300)]
    assert max(abs(x) for x in b) < max(abs(x) for x in a)


def test_runner_fork_takes_the_state_between_two_samples() -> None:
    with Runner(presets.load("paper"), playing=True, speed=5.0) as runner:
        runner.step(10)
        sim = runner.fork()
        assert sim.t <= runner.snapshot().t
        assert sim.params == runner.params
