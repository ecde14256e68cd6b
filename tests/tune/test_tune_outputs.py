"""What a tune leaves in DIR: the study, trials.parquet, the Pareto presets (reproduced by
``clmpc run``), the figures, index.html (escaped), and the held-out validation marking."""

from __future__ import annotations

import json
import sqlite3

import optuna
import pyarrow.parquet as pq
import pytest
from helpers import assert_same_metrics

from clmpc_app.analysis import metrics
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import run
from clmpc_app.tune import pareto

#: Every test here runs `clmpc tune` or its engine on worker processes.
pytestmark = pytest.mark.slow

MACHINE = ("wall_s", "realtime_factor", "qp_us_p50", "qp_us_p99")


def test_a_small_tune_writes_every_output_and_each_pareto_preset_reproduces_its_run(
        small_tune, run_clmpc, tmp_path):
    file = small_tune(trials=8, extra='description = "<b>&amp; \\"quoted\\"</b>"\n')
    out = tmp_path / "out"
    proc = run_clmpc("tune", str(file), "--out", str(out), "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    for name in ("study.db", "trials.parquet", "index.html", "pareto.png", "pareto.svg",
                 "hypervolume.png", "hypervolume.svg"):
        assert (out / name).is_file(), name
    # the study is a real Optuna study in SQLite, with every trial
    study = optuna.load_study(study_name="clmpc-tune", storage=f"sqlite:///{out}/study.db")
    assert [t.number for t in study.trials] == list(range(8))
    assert [d.name for d in study.directions] == ["MINIMIZE", "MINIMIZE"]
    table = pq.read_table(out / "trials.parquet").to_pylist()
    assert [r["trial"] for r in table] == list(range(8))
    for row, t in zip(table, study.trials, strict=True):
        assert row["adaptive.gamma_w"] == t.params["adaptive.gamma_w"]
        assert [row["rms_cmd"], row["w_err_final"]] == t.values
        assert row["class"] in ("pareto", "dominated", "infeasible")
        assert row["runs_ok"] == 2 and row["feasible"] == (row["class"] != "infeasible")
    # the Pareto class is exactly the non-dominated feasible trials
    feas = [r for r in table if r["feasible"]]
    front = pareto.nondominated([(r["rms_cmd"], r["w_err_final"]) for r in feas])
    assert sorted(feas[i]["trial"] for i in front) == \
        sorted(r["trial"] for r in table if r["class"] == "pareto")
    presets_written = sorted((out / "pareto").glob("*.toml"))
    assert len(presets_written) == sum(r["class"] == "pareto" for r in table)
    # every validated point's preset gives, through clmpc run, the metrics in its record
    info = json.loads((out / "pareto" / "00.json").read_text())
    m = tmp_path / "m.json"
    proc = run_clmpc("run", str(out / "pareto" / "00.toml"), "--metrics", str(m), "--quiet")
    assert proc.returncode == 0, proc.stderr
    got = json.loads(m.read_text())
    assert_same_metrics(got, info["preset_metrics"], skip=MACHINE)
    # ... and its parameters are the trial's
    params = presets.load(str(out / "pareto" / "00.toml"))
    for key, value in info["params"].items():
        assert params[key] == value
    page = (out / "index.html").read_text()
    assert "<b>&amp;" not in page and "&lt;b&gt;&amp;amp; &quot;quoted&quot;&lt;/b&gt;" in page
    assert f"{got['rms_cmd']:.4g}" in page              # the preset run's value in the table
    assert "hypervolume.png" in page


def _max_abs_p(seed: int) -> float:
    params = presets.load("paper").replace({"sim.duration": 3.0, "sim.x0": (10.0, 0.0),
                                            "plant.noise": (0.5, 2.0), "sim.seed": seed})
    return metrics.compute(run(params))["max_abs_p"]


def test_a_point_whose_constraint_fails_on_the_held_out_set_is_marked_not_hidden(
        tmp_path, run_clmpc):
    a, b = _max_abs_p(0), _max_abs_p(5)
    assert a != b
    train, held = (0, 5) if a < b else (5, 0)
    bound = (a + b) / 2                     # holds on the training seed, fails on the other
    file = tmp_path / "held.toml"
    file.write_text(f"""
name = "held"
base = "paper"
trials = 2
batch = 2
constraints = ["max_abs_p <= {bound!r}"]
[set]
"sim.duration" = 3.0
"sim.x0" = [10.0, 0.0]
"plant.noise" = [0.5, 2.0]
[params]
"adaptive.kappa" = {{ values = [0.01] }}
[objectives]
"rms_cmd" = "minimize"
[robust]
seeds = [{train}]
[holdout]
seeds = [{held}]
""")
    out = tmp_path / "out"
    proc = run_clmpc("tune", str(file), "--out", str(out), "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    table = pq.read_table(out / "trials.parquet").to_pylist()
    assert all(r["feasible"] for r in table)
    info = json.loads((out / "pareto" / "00.json").read_text())
    assert info["holdout_failing"] == [f"max_abs_p <= {bound!r}"]
    page = (out / "index.html").read_text()
    assert '<tr class="fails">' in page and "FAILS: max_abs_p &lt;= " in page
    assert "FAILS max_abs_p" in proc.stdout                    # and in the printed summary


def test_a_diverging_trial_is_infeasible_not_a_crash(tmp_path, run_clmpc):
    file = tmp_path / "div.toml"
    file.write_text("""
base = "paper"
trials = 3
batch = 3
[set]
"sim.duration" = 3.0
"sim.x0" = [10.0, 0.0]
"adaptive.K" = [0.01, 0.01]
"limits.saturate" = false
[params]
"plant.W" = { values = [] }
[objectives]
"rms_cmd" = "minimize"
""".replace('"plant.W" = { values = [] }', '"adaptive.gamma_w" = { values = [0.0, 100.0] }'))
    out = tmp_path / "out"
    proc = run_clmpc("tune", str(file), "--out", str(out), "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    rows = pq.read_table(out / "trials.parquet").to_pylist()
    diverged = [r for r in rows if r["runs_diverged"]]
    assert diverged, "the test needs a diverging trial"
    assert all(r["class"] == "infeasible" and "not_diverged" in r["failing"] for r in diverged)


def test_a_changed_tune_file_in_the_same_folder_is_refused(small_tune, run_clmpc, tmp_path):
    out = tmp_path / "out"
    proc = run_clmpc("tune", str(small_tune(trials=2, batch=2)), "--out", str(out),
                     "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    with sqlite3.connect(out / "study.db") as db:
        assert db.execute("select count(*) from trials").fetchone()[0] == 2
    changed = small_tune(name="changed.toml", trials=2, batch=2, aggregate="worst")
    proc = run_clmpc("tune", str(changed), "--out", str(out))
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: --out") and "[objectives] rms_cmd" in proc.stderr
    # more trials for the same file continue the study
    proc = run_clmpc("tune", str(small_tune(trials=2, batch=2)), "--out", str(out),
                     "--trials", "4", "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    assert "resuming" in proc.stderr
    with sqlite3.connect(out / "study.db") as db:
        assert db.execute("select count(*) from trials").fetchone()[0] == 4
