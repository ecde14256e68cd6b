"""The parameter spec's validation (``core/params.py``): every message names the key, the
value and what is allowed; bounds are inclusive; the cross-field rules hold at their
boundaries. (Presets and their files are tested in ``tests/config``.)"""

from __future__ import annotations

import math

import pytest

from clmpc_app.core.params import ParamError, Params, coerce, get_spec, suggest


def refused(updates, match):
    with pytest.raises(ParamError, match=match):
        Params(updates)


def test_a_choice_names_what_is_allowed_and_the_closest_one():
    with pytest.raises(ParamError) as info:
        coerce("controller", "clmcp")
    text = str(info.value)
    assert text.startswith("controller = 'clmcp' is not allowed; allowed: one of ")
    assert "clmpc" in text and text.endswith("(did you mean 'clmpc'?)")
    with pytest.raises(ParamError, match=r"allowed: one of .*[^?]\)?$") as info:
        coerce("controller", "zzzzzz")
    assert "did you mean" not in str(info.value)
    assert coerce("controller", "mrac") == "mrac"
    assert suggest("colour", ["color", "flavor"]) == " (did you mean 'color'?)"
    assert suggest("xyz", ["color"]) == ""


def test_bounds_are_inclusive_and_named_with_their_range():
    spec = get_spec("mpc.horizon")
    assert coerce("mpc.horizon", spec.lo) == spec.lo and coerce("mpc.horizon", spec.hi) == spec.hi
    with pytest.raises(ParamError) as info:
        coerce("mpc.horizon", spec.hi + 1)
    assert (spec.lo, spec.hi) == (2, 200)
    assert str(info.value) == "mpc.horizon = 201 is out of range; allowed: an integer in 2 … 200"
    with pytest.raises(ParamError, match=r"^mpc.horizon: expected an integer, got 2\.5$"):
        coerce("mpc.horizon", 2.5)
    low = get_spec("switch.eps_tol").lo
    with pytest.raises(ParamError, match=r"^switch.eps_tol = .* is out of range; allowed: a "
                                         r"number in "):
        coerce("switch.eps_tol", low - 1.0)
    with pytest.raises(ParamError, match=r"^sim.dt: expected a finite number, got nan$"):
        coerce("sim.dt", math.nan)
    assert get_spec("controller").allowed().startswith("one of clmpc")


def test_plant_changes_are_checked_key_by_key():
    w = list(Params()["plant.W"])
    ok = Params({"plant.changes": [{"t": 5.0, "W": w}, [1.0, w]], "sim.duration": 10.0})
    assert [t for t, _ in ok["plant.changes"]] == [1.0, 5.0]           # sorted by time
    refused({"plant.changes": [{"t": 1.0, "W": w, "x": 1}]},
            r"^plant.changes\[0\]: expected keys t and W, got \['W', 't', 'x'\]$")
    refused({"plant.changes": [{"t": 1.0}]},
            r"^plant.changes\[0\]: expected keys t and W, got \['t'\]$")
    refused({"plant.changes": [{"t": math.inf, "W": w}]},
            r"^plant.changes\[0\].t: expected a time >= 0 s, got inf$")
    refused({"plant.changes": [{"t": -1.0, "W": w}]},
            r"^plant.changes\[0\].t: expected a time >= 0 s, got -1.0$")
    refused({"plant.changes": [{"t": 1.0, "W": w[:-1]}]}, r"^plant.changes\[0\].W: ")
    refused({"plant.changes": [{"t": 1.0, "W": [*w, 0.0]}]}, r"^plant.changes\[0\].W: ")
    refused({"plant.changes": [{"t": 1.0, "W": [*w[:-1], "x"]}]},
            r"^plant.changes\[0\].W\[5\]: expected a number, got 'x'$")


def test_the_cross_field_rules_at_their_boundaries():
    refused({"sim.dt": 0.01, "mpc.dt": 0.025},
            r"^mpc.dt = 0.025 s must be a whole multiple of sim.dt = 0.01 s$")
    refused({"sim.dt": 0.01, "mpc.dt": 0.005}, r"^mpc.dt = 0.005 s must be a whole multiple")
    assert Params({"sim.dt": 0.01, "mpc.dt": 0.03})["mpc.dt"] == 0.03
    refused({"command.t_start": 5.0, "command.t_end": 5.0},
            r"^command.t_start = 5 must be below command.t_end = 5$")
    coarse = {"sim.dt": 0.05, "mpc.dt": 0.05}
    assert Params({**coarse, "switch.window": 0.1})["switch.window"] == 0.1
    refused({**coarse, "switch.window": 0.075},
            r"^switch.window = 0.075 s must cover at least two steps \(sim.dt = 0.05 s\)$")
    eps = Params()["switch.eps_tol"]
    refused({"switch.eps_back": eps}, r"^switch.eps_back = .* must exceed switch.eps_tol")
