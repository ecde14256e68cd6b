"""The :class:`~clmpc_app.runner.staging.Staging` alone (no thread, no simulation)."""

from __future__ import annotations

import pytest

from clmpc_app.config import presets
from clmpc_app.core.params import SPEC_BY_KEY, ParamError
from clmpc_app.runner.staging import Staging, UpdateResult


@pytest.fixture
def paper():
    return presets.load("paper")


def test_live_values_are_staged_once_with_their_sources(paper) -> None:
    staging = Staging(paper)
    r1 = staging.stage({"adaptive.gamma_w": 3.0}, "slider", running=paper)
    r2 = staging.stage({"adaptive.gamma_w": 4.0, "limits.p_max": 70.0}, "test", running=paper)
    assert r1 == UpdateResult(("adaptive.gamma_w",), ())
    assert r2.live == ("adaptive.gamma_w", "limits.p_max") and r2.on_reset == ()
    assert staging.accepted["adaptive.gamma_w"] == 4.0
    assert staging.take_live() == ({"adaptive.gamma_w": 4.0, "limits.p_max": 70.0},
                                   "slider, test")
    assert staging.take_live() is None


def test_rebuild_only_values_are_pending_until_the_running_params_have_them(paper) -> None:
    staging = Staging(paper)
    assert not SPEC_BY_KEY["mpc.horizon"].live
    result = staging.stage({"mpc.horizon": 25}, "test", running=paper)
    assert result == UpdateResult((), ("mpc.horizon",))
    assert staging.take_live() is None
    assert staging.pending(paper) == {"mpc.horizon": 25}
    assert staging.pending(staging.accepted) == {}  # after a rebuild from the accepted set
    assert staging.stage({"mpc.horizon": 30}, "test", running=paper).on_reset == ()
    assert staging.pending(paper) == {}


@pytest.mark.parametrize(("updates", "text"), [
    ({"switch.eps": 0.1}, "unknown key"),
    ({"switch.eps_tol": 0.9}, "eps_back"),
    ({"adaptive.gamma_w": "fast"}, "expected a number"),
    ({"mpc.horizon": float("nan")}, "expected an integer"),
    ({"limits.p_max": float("inf")}, "finite"),
    ({"plant.W": None}, "expected a list"),
    ({"adaptive.gamma_w": 3.0, "adaptive.kappa": -1.0}, "kappa"),
])
def test_a_refused_change_changes_nothing(paper, updates, text: str) -> None:
    staging = Staging(paper)
    with pytest.raises(ParamError, match=text):
        staging.stage(updates, "test", running=paper)
    assert staging.accepted == paper and staging.take_live() is None


def test_values_the_simulation_refused_are_taken_back(paper) -> None:
    staging = Staging(paper)
    staging.stage({"adaptive.gamma_w": 3.0, "limits.p_max": 70.0}, "test", running=paper)
    updates, _ = staging.take_live()  # type: ignore[misc]
    staging.refused(updates, running=paper)
    assert staging.accepted == paper


def test_load_replaces_everything_and_drops_what_was_staged(paper) -> None:
    staging = Staging(paper)
    staging.stage({"adaptive.gamma_w": 3.0}, "test", running=paper)
    other = paper.replace({"name": "other", "adaptive.gamma_wb": 2.0})
    staging.load(other)
    assert staging.accepted == other and staging.take_live() is None
    assert staging.stage({}, "test", running=paper) == UpdateResult((), ())
