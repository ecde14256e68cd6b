"""A tune on another plant (issue 25): its base names the plant, the robust draws scale that
plant's m weights, and the Pareto presets it writes run on the same plant."""

from __future__ import annotations

import json
import tomllib

import pyarrow.parquet as pq
import pytest

from clmpc_app.core.plant_loader import resolve

pytestmark = pytest.mark.slow


def test_a_tune_on_elzebdas_plant_keeps_its_five_weights(small_tune, run_clmpc, tmp_path):
    file = small_tune(trials=4)
    file.write_text(file.read_text().replace('base = "paper"', 'base = "wing_rock_elzebda"')
                    .replace('"sim.x0" = [10.0, 0.0]', '"sim.x0" = [10.0, 0.0]\n'
                             '"adaptive.stack_size" = 10'))
    out = tmp_path / "out"
    proc = run_clmpc("tune", str(file), "--out", str(out), "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    table = pq.read_table(out / "trials.parquet").to_pylist()
    assert len(table) == 4 and all(r["runs_ok"] == 2 for r in table)
    plant = resolve("wing_rock_elzebda")
    first = sorted((out / "pareto").glob("*.toml"))[0]
    preset = tomllib.loads(first.read_text())
    assert preset["plant"]["model"] == "wing_rock_elzebda"
    assert len(preset["plant"]["W"]) == plant.m == 5
    info = json.loads(first.with_suffix(".json").read_text())
    m = tmp_path / "m.json"
    proc = run_clmpc("run", str(first), "--metrics", str(m), "--quiet")
    assert proc.returncode == 0, proc.stderr
    got = json.loads(m.read_text())
    assert got["rms_cmd"] == pytest.approx(info["preset_metrics"]["rms_cmd"], rel=1e-12)
    assert got["w_err_final"] == pytest.approx(info["preset_metrics"]["w_err_final"],
                                               rel=1e-12)
