"""Preset TOML load/save and validation against the parameter spec."""

import pytest

from clmpc_app.config import presets
from clmpc_app.core.params import SPECS, ParamError, Params, coerce, get_spec


def test_every_builtin_preset_loads_and_describes_itself():
    names = presets.builtin_names()
    assert names[0] == "paper"
    for required in ("paper", "clmrac", "mrac", "baseline", "plant_change", "noisy", "chirp"):
        assert required in names
    for name in names:
        p = presets.load(name)
        assert p["name"] == name
        assert len(p["description"]) > 40


def test_paper_preset_is_the_spec_defaults():
    assert presets.load("paper").replace({"name": "custom", "description": ""}) == Params()


def test_round_trip_through_toml(tmp_path):
    p = presets.load("plant_change").replace({"switch.eps_tol": 0.041, "plant.noise": [0.1, 0.2]})
    text = presets.to_toml(p)
    assert presets.from_toml(text) == p
    f = tmp_path / "x.toml"
    f.write_text(presets.to_toml(p, only_changed=True))
    assert presets.load(str(f)) == p


def test_save_user_is_atomic_and_refuses_builtins_and_traversal(tmp_path, monkeypatch):
    monkeypatch.setenv("CLMPC_PRESET_DIR", str(tmp_path / "user"))
    path = presets.save_user(Params({"switch.eps_tol": 0.05}), "mine")
    assert path.parent == (tmp_path / "user").resolve()
    assert presets.load("mine")["switch.eps_tol"] == 0.05
    assert "mine" in presets.user_names()
    assert not list((tmp_path / "user").glob("*.tmp"))
    for bad in ("paper", "../evil", "a/b", "", ".hidden", "x" * 65):
        with pytest.raises(ParamError):
            presets.save_user(Params(), bad)
    assert not (tmp_path / "evil.toml").exists()


@pytest.mark.parametrize("text, match", [
    ("controller = 'clmpc'\n[swich]\neps_tol = 0.1", r"unknown section \[swich\]"),
    ("[switch]\neps_tl = 0.1", "did you mean 'switch.eps_tol'"),
    ("[switch]\neps_tol = 'big'", "switch.eps_tol: expected a number"),
    ("[switch]\neps_tol = nan", "finite"),
    ("[adaptive]\ngamma_w = -1.0", "out of range"),
    ("[sim]\ndt = 0.0", "sim.dt"),
    ("[sim]\nx0 = [1.0]", "sim.x0"),
    ("controller = 'lqr'", "controller"),
    ("[mpc]\nhorizon = 5\ncontrol_horizon = 10", "control_horizon"),
    ("[mpc]\ndt = 0.033", "multiple"),
    ("[command]\nsegments = [[5.0, 3.0, 10.0]]", "t0 < t1"),
    ("[command]\nsegments = [[70.0, 80.0, 10.0]]", "not inside the run"),
    ("[limits]\ndelta_min = 0.0\ndelta_max = 0.0", "must be below"),
    ("[adaptive]\nstack_size = 3", "stack_size"),
    ("[plant]\nchanges = [{ t = 1.0, W = [1.0] }]", "6 numbers"),
    ("this is not toml", "TOML syntax error"),
])
def test_bad_presets_name_the_key(text, match):
    with pytest.raises(ParamError, match=match):
        presets.from_toml(text)


def test_spec_is_complete_and_defaults_are_valid():
    for spec in SPECS:
        assert spec.help and spec.symbol and spec.group
        assert coerce(spec.key, spec.default) == spec.default
        if spec.kind in ("float", "int"):
            assert spec.lo <= spec.default <= spec.hi and spec.step


#: Values the parameter spec must admit (docs/contracts.md, "Preset TOML"): each one alone.
DESIGN_BOUNDS = [
    ("adaptive.stack_size", 6), ("adaptive.stack_size", 200), ("adaptive.rank_tol", 1e-4),
    ("adaptive.rank_tol", 0.5), ("adaptive.kappa", 0.0), ("adaptive.gamma_w", 0.0),
    ("adaptive.gamma_w", 100.0), ("adaptive.gamma_wb", 0.0), ("adaptive.gamma_wb", 100.0),
    ("sim.x0", (90.0, -90.0)), ("sim.x0", (-90.0, 90.0)), ("limits.p_max", 1000.0),
    ("limits.delta_max", 10000.0), ("limits.delta_min", -10000.0),
]


@pytest.mark.parametrize(("key", "value"), DESIGN_BOUNDS, ids=lambda v: str(v))
def test_design_minimum_bounds_are_admitted(key, value):
    """Each documented extreme is accepted and kept as given, and lies inside the spec's
    range (so a slider or a sweep can reach it too)."""
    params = Params({key: value})
    assert params[key] == value
    spec = get_spec(key)
    for x in value if isinstance(value, tuple) else (value,):
        assert (spec.lo is None or spec.lo <= x) and (spec.hi is None or x <= spec.hi), spec


def test_the_extremes_together_are_admitted():
    together = dict(DESIGN_BOUNDS[1::2])
    assert Params(together).as_dict().items() >= {k: v for k, v in together.items()}.items()
