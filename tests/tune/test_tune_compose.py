"""A tune file composed from the dashboard's choices (``clmpc_app.tune.compose``): written as
TOML that reads back equal, validated like any tune file, refusals in one line."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from clmpc_app.config import presets
from clmpc_app.tune import spec
from clmpc_app.tune.compose import Choices, compose, split_constraints, to_toml


def _choices(**kw) -> Choices:
    params = {k: spec.default_range(k) for k in ("switch.eps_tol", "adaptive.normalize",
                                                 "adaptive.stack_size")}
    base = dict(params=params, objectives=(("switch_times[0]", "minimize"),
                                           ("frac_within_2deg_post", "maximize")))
    return Choices(**{**base, **kw})


def test_the_composed_file_reads_back_and_is_the_tune_chosen(tmp_path: Path) -> None:
    (tmp_path / "b.toml").write_text(presets.to_toml(presets.load("paper")))
    doc = compose(_choices(duration=20.0, aggregate="cvar", trials=7, sampler="nsga2"),
                  "dashboard-3", "b.toml", 'a "quoted" description')
    text = to_toml(doc)
    assert tomllib.loads(text) == doc
    file = tmp_path / "dashboard-3.toml"
    file.write_text(text)
    tune = spec.load(file)
    assert tune.name == "dashboard-3" and tune.trials == 7 and tune.sampler == "nsga2"
    assert tune.params["switch.eps_tol"] == spec.Range("switch.eps_tol", "float", 0.005, 0.2,
                                                       True)
    assert tune.params["adaptive.normalize"].values == (True, False)
    assert tune.params["adaptive.stack_size"].low == 6 and \
        tune.params["adaptive.stack_size"].kind == "int"
    assert [(o.name, o.direction, o.aggregate) for o in tune.objectives] == [
        ("switch_times[0]", "minimize", "cvar"), ("frac_within_2deg_post", "maximize", "cvar")]
    assert [c.text for c in tune.constraints][:3] == ["p_excess_max_mpc <= 0.8",
                                                      "no_switch_back", "qp_failures == 0"]
    assert tune.start["sim.duration"] == 20.0
    assert len(tune.robust.runs) == 2                       # 2 seeds, each its own draw of W*
    ws = [r["plant.W"] for r in tune.robust.runs]
    base_w = presets.load("paper")["plant.W"]
    assert ws[0] != ws[1] and all(abs(w / b - 1) <= 0.1 + 1e-12 for run in ws
                                  for w, b in zip(run, base_w, strict=True) if b)
    assert {r["sim.seed"] for r in tune.holdout.runs}.isdisjoint({0, 1})


def test_no_uncertainty_and_the_bases_duration_leave_them_out(tmp_path: Path) -> None:
    doc = compose(_choices(uncertainty=0.0, seeds=3), "t", "paper")
    assert doc["set"] == {} and doc["robust"] == {"seeds": 3}
    tune = spec.from_document(doc, "new tune", tmp_path)
    assert [r["sim.seed"] for r in tune.robust.runs] == [0, 1, 2]
    assert all("plant.W" not in r for r in tune.robust.runs)


@pytest.mark.parametrize(("kw", "message"), [
    ({"params": {}}, "choose at least one key"),
    ({"objectives": ()}, "at least one objective"),
    ({"objectives": (("rms_cmd", "minimize"), ("rms_cmd", "maximize"))}, "repeat rms_cmd"),
    ({"trials": 0}, "trials 0: allowed 1"),
    ({"seeds": 51}, "runs per trial 51"),
    ({"uncertainty": 1.5}, "W\\* uncertainty 1.5"),
])
def test_what_a_file_cannot_hold_is_refused_in_one_line(kw: dict, message: str) -> None:
    with pytest.raises(spec.TuneError, match=message):
        compose(_choices(**kw), "t", "paper")


def test_the_spec_check_names_the_choice(tmp_path: Path) -> None:
    doc = compose(_choices(constraints=("rms_after <= 1",)), "t", "paper")
    with pytest.raises(spec.TuneError, match=r"^new tune: constraints: 'rms_after' is not a "):
        spec.from_document(doc, "new tune", tmp_path)
    with pytest.raises(spec.TuneError, match="is empty"):
        spec.from_range("switch.eps_tol", {"low": 0.2, "high": 0.1})
    with pytest.raises(spec.TuneError, match="cannot be tuned"):
        spec.default_range("plant.W")
    with pytest.raises(spec.TuneError, match="unknown"):
        spec.default_range("switch.nope")


def test_constraints_split_on_semicolons_and_lines() -> None:
    assert split_constraints(" a <= 1;b>=2\n\n switched ;") == ("a <= 1", "b>=2", "switched")
    assert split_constraints("") == ()
