"""A sweep on a plant with five weights: a scale draw on its W*, a grid and the runs' weights
of the plant's length; a sweep whose [set] gives W* the wrong length names the plant."""

from __future__ import annotations

from pathlib import Path

import pytest

from clmpc_app.core.params import ParamError
from clmpc_app.sweep import spec
from clmpc_app.sweep.expand import expand, params_of

ROOT = Path(__file__).resolve().parents[2]
BASE = ROOT / "presets" / "wing_rock_tarn_hsu.toml"

TEXT = f'''
name = "tarn_w"
base = "{BASE}"
seed = 1
samples = 3

[grid]
"switch.eps_tol" = [0.02, 0.05]

[random]
"plant.W" = {{ dist = "scale", low = 0.8, high = 1.2 }}
'''


def test_a_sweep_draws_the_plants_five_weights():
    sweep = spec.parse(TEXT, "tarn.toml")
    assert sweep.start.plant.name == "wing_rock_tarn_hsu"
    runs = expand(sweep)
    assert len(runs) == 6
    w_star = sweep.start["plant.W"]
    for run in runs:
        w = run.values["plant.W"]
        assert len(w) == 5
        assert all(0.8 * abs(a) - 1e-12 <= abs(b) <= 1.2 * abs(a) + 1e-12
                   for a, b in zip(w_star, w, strict=True))
        params = params_of(sweep, run)
        assert params.plant.m == 5 and params["plant.W"] == w


def test_a_sweep_that_sets_the_wrong_length_names_the_plant():
    bad = TEXT.replace("[grid]", '[set]\n"plant.W" = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n\n[grid]')
    bad = bad.replace('"plant.W" = { dist = "scale", low = 0.8, high = 1.2 }', "")
    bad = bad.replace("[random]\n", "")
    with pytest.raises(ParamError, match=r"plant\.W has 6 entries for wing_rock_tarn_hsu"):
        spec.parse(bad, "bad.toml")
