"""Controllers side by side (clmpc_app.analysis.compare): same plant, command, state and noise."""

import json

import numpy as np
import pytest

from clmpc_app.analysis import compare, metrics
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import run
from clmpc_app.core.params import ParamError

OTHERS = ("clmrac", "mrac", "baseline")


@pytest.fixture(scope="module")
def noisy_paper():
    """The paper run cut to 35 s (it switches at about 27 s) with sensor noise, so that the
    'same noise sequence' claim is tested too."""
    return presets.load("paper").replace({"sim.duration": 35.0, "plant.noise": (0.02, 0.1)})


@pytest.fixture(scope="module")
def comparison(noisy_paper):
    return compare.run_comparison(noisy_paper, OTHERS)


def test_each_compared_run_equals_its_own_single_run(noisy_paper, comparison):
    assert [r.controller for r in comparison.runs] == ["clmpc", *OTHERS]
    for compared in comparison.runs:
        single = run(noisy_paper.replace({"controller": compared.controller})).columns
        got = compared.result.columns
        for name in got:
            if name != "qp_us":
                np.testing.assert_array_equal(got[name], single[name], err_msg=name)


def test_every_run_saw_the_same_command_and_noise(comparison):
    main = comparison.runs[0].result.columns
    for compared in comparison.runs[1:]:
        c = compared.result.columns
        n = len(c["t"])          # the baseline (W(0) = 0 fixed) diverges early: compare its span
        assert n > 200
        np.testing.assert_array_equal(c["r"], main["r"][:n])
        # the same noise draws: measurement minus truth is the same sequence in every run
        np.testing.assert_allclose(c["phi_meas"] - c["phi"],
                                   (main["phi_meas"] - main["phi"])[:n], atol=1e-9)


def test_split_time_and_after_metrics(comparison):
    main = comparison.runs[0]
    assert comparison.t_split == main.metrics["switch_times"][0]
    assert 20.0 < comparison.t_split < 35.0
    for compared in comparison.runs:
        c = compared.result.columns
        after = c["t"] >= comparison.t_split - 1e-9
        err = c["phi"][after] - c["r"][after]
        if not err.size:         # diverged before the split
            assert compared.result.diverged and compared.metrics["rms_cmd_after"] is None
            continue
        assert compared.metrics["rms_cmd_after"] == pytest.approx(np.sqrt(np.mean(err ** 2)))
        assert compared.metrics["frac_within_2deg_after"] == pytest.approx(
            np.mean(np.abs(err) <= 2.0))
        # every usual metrics key is there too
        assert set(metrics.compute(compared.result)) <= set(compared.metrics)
    doc = comparison.document()
    assert doc["t_split"] == comparison.t_split
    assert [m["controller"] for m in doc["runs"]] == ["clmpc", *OTHERS]


def test_the_table_names_every_controller(comparison):
    text = comparison.table()
    for ctrl in ("clmpc", *OTHERS):
        assert any(line.startswith(ctrl) for line in text.splitlines()), ctrl
    assert f"t >= {comparison.t_split:.2f} s" in text


def test_without_a_switch_the_after_metrics_are_null():
    params = presets.load("paper").replace({"sim.duration": 10.0})
    comp = compare.run_comparison(params, ("mrac",))
    assert comp.t_split is None
    assert all(r.metrics["rms_cmd_after"] is None for r in comp.runs)
    assert "whole run" in comp.table()


@pytest.mark.parametrize(("text", "why"), [
    ("clmrac,pid", "unknown controller 'pid'"),
    ("mrac,mrac", "listed twice"),
    ("clmpc", "preset's own controller"),
    ("mrac,", "comma-separated"),
])
def test_bad_controller_lists_are_refused(text, why):
    with pytest.raises(ParamError, match=why):
        compare.parse_controllers(text, "clmpc")


def test_lockstep_gives_the_single_runs_records(noisy_paper):
    params = noisy_paper.replace({"sim.duration": 3.0})
    lock = compare.Lockstep(params, ("clmrac", "baseline"))
    rows: dict[str, list] = {c: [] for c in lock.sims}
    while not lock.done:
        for ctrl, rec in lock.step().items():
            rows[ctrl].append(rec.row()[:-1])           # without qp_us
    for ctrl, got in rows.items():
        single = run(params.replace({"controller": ctrl})).trace.rows
        assert got == [row[:-1] for row in single], ctrl


def test_live_changes_reach_only_the_controllers_they_mean_something_for(noisy_paper):
    lock = compare.Lockstep(noisy_paper.replace({"sim.duration": 1.0}), ("mrac", "baseline"))
    ignored = lock.set_params({"mpc.q_phi": 2.0, "adaptive.gamma_w": 3.0,
                               "limits.p_max": 70.0})
    assert ignored == {"clmpc": [], "mrac": ["mpc.q_phi"],
                       "baseline": ["mpc.q_phi", "adaptive.gamma_w"]}
    assert lock.sims["clmpc"].params["mpc.q_phi"] == 2.0
    assert lock.sims["mrac"].params["mpc.q_phi"] == 1.0
    assert all(sim.params["limits.p_max"] == 70.0 for sim in lock.sims.values())


# --------------------------------------------------------------------------- the CLI


def _main(*argv):
    from clmpc_app.cli.command import main

    return main(list(argv))


TIMING = {"wall_s", "realtime_factor", "qp_us_p50", "qp_us_p99"}


@pytest.mark.slow
def test_cli_compare_writes_one_document_and_one_export_per_controller(tmp_path, capsys):
    metrics_path, export_path = tmp_path / "m.json", tmp_path / "run.npz"
    rc = _main("run", "paper", "--duration", "30", "--compare", "clmrac,mrac",
               "--metrics", str(metrics_path), "--export", str(export_path), "--quiet")
    assert rc == 0
    doc = json.loads(metrics_path.read_text())
    assert set(doc) == {"t_split", "runs"}
    assert [r["controller"] for r in doc["runs"]] == ["clmpc", "clmrac", "mrac"]
    assert doc["t_split"] == doc["runs"][0]["switch_times"][0]
    for ctrl, path in (("clmrac", tmp_path / "run.clmrac.npz"),
                       ("mrac", tmp_path / "run.mrac.npz")):
        single_m, single_x = tmp_path / f"{ctrl}.json", tmp_path / f"{ctrl}.npz"
        assert _main("run", "paper", "--duration", "30", "--set", f"controller={ctrl}",
                     "--metrics", str(single_m), "--export", str(single_x), "--quiet") == 0
        single = json.loads(single_m.read_text())
        compared = next(r for r in doc["runs"] if r["controller"] == ctrl)
        assert {k: v for k, v in compared.items() if k not in TIMING | {
            "rms_cmd_after", "frac_within_2deg_after"}} == \
            {k: v for k, v in single.items() if k not in TIMING}
        a, b = np.load(path), np.load(single_x)
        for name in a.files:
            if name != "qp_us":
                np.testing.assert_array_equal(a[name], b[name], err_msg=f"{ctrl}: {name}")
        assert compared["rms_cmd_after"] is not None
    assert export_path.exists()


def test_cli_compare_prints_the_table(capsys):
    assert _main("run", "paper", "--duration", "30", "--compare", "clmrac") == 0
    out = capsys.readouterr().out
    assert "comparison since the split" in out
    assert any(line.startswith("clmrac") for line in out.splitlines())


@pytest.mark.parametrize(("arg", "why"), [("clmpc", "own controller"), ("mrac,mrac", "twice"),
                                          ("pid", "unknown controller")])
def test_cli_compare_user_errors(arg, why, capsys):
    assert _main("run", "paper", "--compare", arg) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and why in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_cli_compare_records_the_compared_runs_under_compare(tmp_path):
    """The compared runs land under /compare/<ctrl>/ with the main run's entity names, their
    values equal the compared run's own export, and the table rows are /events at the end."""
    from clmpc_app.outputs.recording import load_recording

    rrd, npz = tmp_path / "cmp.rrd", tmp_path / "cmp.npz"
    assert _main("run", "paper", "--duration", "25", "--compare", "clmrac", "--record", str(rrd),
                 "--export", str(npz), "--quiet") == 0
    rec = load_recording(rrd)
    main, compared = np.load(npz), np.load(tmp_path / "cmp.clmrac.npz")
    for entity, column in (("/roll/angle", "phi"), ("/weights/W", "W3")):
        assert f"/compare/clmrac{entity}" in rec.entities
        series = rec.scalars(f"/compare/clmrac{entity}")
        np.testing.assert_allclose(series.column(column), compared[column], rtol=0, atol=1e-9)
        np.testing.assert_allclose(rec.scalars(entity).column(column), main[column], rtol=0,
                                   atol=1e-9)
    texts = [e.text for e in rec.events()]
    rows = [t for t in texts if t.startswith("comparison: clmrac")]
    assert len(rows) == 1 and any(t.startswith("comparison: clmpc") for t in texts)
