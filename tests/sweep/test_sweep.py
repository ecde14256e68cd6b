"""``clmpc sweep``: sweep files, expansion, results rows, resume rules, summary.

Sweeps here are short (12 s of simulated time per run) so that the whole file runs in
seconds; the kill-and-resume and Dask tests are in test_sweep_exec.py.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from clmpc_app.cli.command import main
from clmpc_app.config import presets
from clmpc_app.sweep import expand, parse, spec, store, summary
from clmpc_app.sweep.progress import Progress

ROOT = Path(__file__).resolve().parents[2]

#: Metrics that measure the machine, not the run: excluded when rows are compared.
TIMING = {"wall_s", "realtime_factor", "qp_us_p50", "qp_us_p99"}

SWEEP = """\
name = "small"
base = "paper"
seed = 3
samples = 2

[set]
"sim.duration" = 12.0

[grid]
"switch.eps_tol" = [0.03, 0.4]
"adaptive.gamma_w" = [3.0, 6.0]

[random]
"sim.seed" = { dist = "integers", low = 0, high = 1000 }
"plant.noise" = { dist = "uniform", low = [0.0, 0.0], high = [0.02, 0.1] }
"plant.W" = { dist = "scale", low = 0.9, high = 1.1 }
"""


def clmpc(*args: str, cwd: Path | None = None, timeout: float = 120):
    return subprocess.run([sys.executable, "-m", "clmpc_app", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=timeout)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The SWEEP above, run once by the real command with 2 local workers."""
    root = tmp_path_factory.mktemp("sweep")
    file = root / "small.toml"
    file.write_text(SWEEP)
    out = root / "out"
    proc = clmpc("sweep", str(file), "--out", str(out), "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    return file, out, proc


def rows(folder: Path) -> list[dict]:
    return pq.read_table(folder / "results.parquet").to_pylist()


def same_metrics(a: dict, b: dict) -> None:
    """Equal but for the timing metrics; float sums may differ in the last bits."""
    keys = (set(a) | set(b)) - TIMING
    for key in sorted(keys):
        x, y = a.get(key), b.get(key)
        if isinstance(x, float) and isinstance(y, float):
            assert math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12), (key, x, y)
        else:
            assert x == y, (key, x, y)


# ---------------------------------------------------------------- sweep files and expansion

def test_runs_are_grid_major_and_draws_are_paired_and_seeded():
    sweep = parse(SWEEP)
    runs = expand(sweep)
    assert sweep.n_runs == len(runs) == 8
    assert [r.run for r in runs] == list(range(8))
    grid = [(r.values["switch.eps_tol"], r.values["adaptive.gamma_w"]) for r in runs]
    assert grid == [(0.03, 3.0)] * 2 + [(0.03, 6.0)] * 2 + [(0.4, 3.0)] * 2 + [(0.4, 6.0)] * 2
    drawn = [{k: r.values[k] for k in sweep.random} for r in runs]
    assert drawn[0] != drawn[1]                       # two samples per point
    assert all(drawn[i] == drawn[i % 2] for i in range(8))   # same draws at every point
    base_w = np.array(sweep.start["plant.W"])
    for d in drawn:
        assert 0 <= d["sim.seed"] < 1000 and isinstance(d["sim.seed"], int)
        assert all(0.0 <= n <= hi for n, hi in zip(d["plant.noise"], (0.02, 0.1), strict=True))
        ratio = np.array(d["plant.W"]) / base_w
        assert np.all((ratio >= 0.9) & (ratio <= 1.1)) and np.ptp(ratio) > 0  # per element
    again = expand(parse(SWEEP))
    assert [r.values for r in again] == [r.values for r in runs]
    other = expand(parse(SWEEP.replace("seed = 3", "seed = 4")))
    assert [r.values for r in other] != [r.values for r in runs]
    unpaired = expand(parse(SWEEP.replace("samples = 2", "samples = 2\npaired = false")))
    assert len({json.dumps(r.values["plant.noise"]) for r in unpaired}) == 8


def test_shared_scale_and_choice_draws():
    sweep = parse(textwrap.dedent("""\
        samples = 20
        [random]
        "plant.W" = { dist = "scale", low = 0.7, high = 1.3, per_element = false }
        "controller" = { dist = "choice", values = ["clmpc", "mrac"] }
        "switch.eps_tol" = { dist = "normal", mean = 0.05, std = 0.001 }
        """))
    runs = expand(sweep)
    base = np.array(presets.load("paper")["plant.W"])
    for r in runs:
        ratio = np.array(r.values["plant.W"]) / base
        assert np.allclose(ratio, ratio[0]) and 0.7 <= ratio[0] <= 1.3
    assert {r.values["controller"] for r in runs} == {"clmpc", "mrac"}
    assert abs(np.mean([r.values["switch.eps_tol"] for r in runs]) - 0.05) < 0.002


def test_the_hash_ignores_formatting_and_names_but_not_values():
    digest = parse(SWEEP).digest()
    reformatted = "# a comment\n" + SWEEP.replace('"sim.duration" = 12.0', '"sim.duration" = 1.2e1')
    assert parse(reformatted.replace('name = "small"', 'name = "renamed"')).digest() == digest
    assert parse(SWEEP.replace("[0.03, 0.4]", "[0.03, 0.41]")).digest() != digest
    assert parse(SWEEP.replace("high = 1000", "high = 999")).digest() != digest


BAD = {
    "unknown key": ('[grid]\n"switch.eps_tl" = [0.1]\n',
                    "[grid] unknown key 'switch.eps_tl' (did you mean 'switch.eps_tol'?)"),
    "unknown top-level key": ('sample = 3\n[grid]\n"switch.eps_tol" = [0.1]\n',
                              "unknown key 'sample' (did you mean 'samples'?)"),
    "bad distribution": ('samples = 2\n[random]\n"sim.seed" = { dist = "poisson", low = 0 }\n',
                         "unknown distribution 'poisson'; allowed: uniform, normal, integers"),
    "missing argument": ('samples = 2\n[random]\n"switch.eps_tol" = { dist = "normal", '
                         'mean = 0.05 }\n', "dist = 'normal' needs mean and std"),
    "wrong kind": ('samples = 2\n[random]\n"sim.seed" = { dist = "uniform", low = 0, '
                   'high = 9 }\n', "cannot draw a int value (use 'integers')"),
    "empty grid": ('[grid]\n"switch.eps_tol" = []\n', "the list of values is empty"),
    "out-of-range grid value": ('[grid]\n"switch.eps_tol" = [0.03, 20.0]\n',
                                "switch.eps_tol = 20.0 is out of range; allowed: a number in "
                                "0 … 10"),
    "out-of-range uniform": ('samples = 2\n[random]\n"plant.noise" = { dist = "uniform", '
                             'low = 0.0, high = [1.0, 30.0] }\n',
                             "[random] plant.noise.high: plant.noise[1] = 30.0 is out of "
                             "range"),
    "out-of-range draw": ('samples = 50\n[random]\n"switch.eps_tol" = { dist = "normal", '
                          'mean = 0.01, std = 0.05 }\n', "drew a value outside the spec"),
    "cross-field rule": ('[grid]\n"switch.eps_tol" = [0.03, 0.6]\n',
                         "run 1 (switch.eps_tol = 0.6): switch.eps_back = 0.5 must exceed"),
    "grid and random": ('samples = 2\n[grid]\n"sim.seed" = [1]\n[random]\n"sim.seed" = '
                        '{ dist = "integers", low = 0, high = 9 }\n',
                        "sim.seed is in both [grid] and [random]"),
    "random without samples": ('[random]\n"sim.seed" = { dist = "integers", low = 0, '
                               'high = 9 }\n', "[random] needs samples >= 1"),
    "nothing to sweep": ('base = "paper"\n', "nothing to sweep"),
    "unknown base": ('base = "papr"\n[grid]\n"sim.seed" = [1]\n',
                     "base: unknown preset 'papr' (did you mean 'paper'?)"),
    "too many runs": ('samples = 100000\n[grid]\n"sim.seed" = [1, 2]\n[random]\n"plant.noise" '
                      '= { dist = "uniform", low = 0.0, high = 0.1 }\n',
                      "200000 runs (2 grid points x 100000 samples); at most 100000"),
    "toml syntax": ('[grid\n', "TOML syntax error"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_sweep_file_is_one_error_line_with_status_2(case, tmp_path, capsys):
    text, expected = BAD[case]
    file = tmp_path / "bad.toml"
    file.write_text(text)
    out = tmp_path / "out"
    assert main(["sweep", str(file), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {file}: ") and err.count("\n") == 1, err
    assert expected in err, err
    assert not out.exists()  # nothing runs, nothing is created


@pytest.mark.parametrize("args, expected", [
    (["--workers", "0"], "--workers 0: allowed 1 … 1024"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "exclude each other"),
    (["--scheduler", "localhost:8786"], "expected an address like tcp://HOST:8786"),
    (["--batch-size", "0"], "--batch-size 0: allowed 1 … 1000"),
])
def test_bad_options(args, expected, tmp_path, capsys):
    file = tmp_path / "s.toml"
    file.write_text(SWEEP)
    assert main(["sweep", str(file), "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and expected in err, err


# ---------------------------------------------------------------- results rows

@pytest.mark.slow
def test_results_have_one_typed_row_per_run(small):
    file, out, proc = small
    table = pq.read_table(out / "results.parquet")
    sweep = spec.load(file)
    assert table.column_names[:3] == ["run", "status", "error"]
    assert table.column_names[3:3 + len(sweep.swept)] == list(sweep.swept)
    assert table["run"].to_pylist() == list(range(8))
    assert set(table["status"].to_pylist()) <= {"ok", "diverged"}
    assert table.schema.field("plant.W").type == pa.list_(pa.float64())
    assert table.schema.field("switch_times").type == pa.list_(pa.float64())
    assert table.schema.field("sim.seed").type == pa.int64()
    manifest = json.loads(table.schema.metadata[store.META_KEY])
    assert manifest["hash"] == sweep.digest() and manifest["runs"] == 8
    for row, spec_ in zip(table.to_pylist(), expand(sweep), strict=True):
        for key, value in spec_.values.items():
            assert row[key] == store.column_value(key, value)
    assert "8/8 runs" in proc.stderr  # the progress lines (not a terminal here)


@pytest.mark.slow
@pytest.mark.parametrize("run", [1, 6])
def test_a_row_equals_clmpc_run_with_the_same_parameters(small, run, tmp_path, capsys):
    file, out, _ = small
    row = rows(out)[run]
    sets = [f"{k}={json.dumps(row[k])}" for k in spec.load(file).swept]
    metrics = tmp_path / "m.json"
    args = ["run", "paper", "--set", "sim.duration=12.0", "--metrics", str(metrics), "--quiet"]
    for item in sets:
        args += ["--set", item]
    assert main(args) == 0, capsys.readouterr().err
    skip = {"run", "status", "error", *spec.load(file).swept}
    same_metrics({k: v for k, v in row.items() if k not in skip},
                 json.loads(metrics.read_text()))


@pytest.mark.slow
def test_run_from_sweep_reproduces_a_row(small, tmp_path, capsys):
    _, out, _ = small
    metrics = tmp_path / "m.json"
    assert main(["run", "--from-sweep", f"{out}:5", "--metrics", str(metrics), "--quiet"]) == 0
    row = rows(out)[5]
    same_metrics({k: row[k] for k in json.loads(metrics.read_text())},
                 json.loads(metrics.read_text()))
    capsys.readouterr()
    assert main(["run", "--from-sweep", f"{out}:8"]) == 2
    assert "run 8 is not in this sweep; runs are 0 … 7" in capsys.readouterr().err
    assert main(["run", "paper", "--from-sweep", f"{out}:1"]) == 2
    assert "give a PRESET or --from-sweep DIR:RUN" in capsys.readouterr().err
    assert main(["run", "--from-sweep", str(out)]) == 2
    assert "expected DIR:RUN" in capsys.readouterr().err


@pytest.mark.slow
def test_a_finished_sweep_reruns_nothing_and_a_changed_file_is_refused(small, tmp_path,
                                                                        capsys):
    file, out, _ = small
    before = sorted(p.name for p in (out / "parts").iterdir())
    assert main(["sweep", str(file), "--out", str(out), "--quiet"]) == 0
    assert sorted(p.name for p in (out / "parts").iterdir()) == before
    changed = tmp_path / "changed.toml"
    changed.write_text(SWEEP.replace("[0.03, 0.4]", "[0.03, 0.2]").replace("seed = 3",
                                                                           "seed = 5"))
    capsys.readouterr()
    assert main(["sweep", str(changed), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: --out {out}: the folder holds sweep 'small' started from a "
                          "different sweep file (changed: seed 3 -> 5, [grid] switch.eps_tol)")
    assert err.count("\n") == 1
    other = tmp_path / "notasweep"
    other.mkdir()
    (other / "x.txt").write_text("x")
    assert main(["sweep", str(file), "--out", str(other)]) == 2
    assert "the folder is not empty and holds no sweep" in capsys.readouterr().err


# ---------------------------------------------------------------- summary

def _floats(values):
    return np.array([np.nan if v is None else v for v in values], dtype=float)


@pytest.mark.slow
def test_the_summary_table_matches_the_parquet(small):
    _, out, proc = small
    data = json.loads((out / "summary" / "summary.json").read_text())
    table = rows(out)
    assert data["runs"] == data["rows"] == 8 and data["complete"]
    groups = {g["value"]: g for g in data["tables"]["switch.eps_tol"]["groups"]}
    assert set(groups) == {"0.03", "0.4"}
    for value, g in groups.items():
        mine = [r for r in table if r["switch.eps_tol"] == float(value)]
        switched = [r["switch_times"][0] for r in mine if r["switch_times"]]
        assert g["runs"] == len(mine) == 4
        assert g["no_switch"] == len(mine) - len(switched)
        if switched:
            assert g["t_switch_median"] == pytest.approx(np.median(switched))
            assert g["t_switch_p25"] == pytest.approx(np.percentile(switched, 25))
        else:
            assert g["t_switch_median"] is None
        post = _floats([r["rms_cmd_post"] for r in mine])
        post = post[~np.isnan(post)]
        assert g["rms_cmd_post_median"] == (pytest.approx(np.median(post)) if post.size else None)
        assert g["w_err_final_median"] == pytest.approx(np.median([r["w_err_final"] for r in mine]))
        excess = [(r["p_excess_max_mpc"] or 0.0) > summary.P_EXCESS_DEG_S for r in mine]
        assert g["p_violation"] == pytest.approx(np.mean(excess))
        assert g["diverged"] == sum(r["status"] == "diverged" for r in mine)
    # a larger eps_tol switches earlier (or at all): the table shows the physics
    assert groups["0.4"]["no_switch"] < groups["0.03"]["no_switch"]
    assert f"{groups['0.4']['t_switch_median']:.2f}" in proc.stdout


@pytest.mark.slow
def test_the_summary_writes_figures_and_a_page(small):
    _, out, _ = small
    folder = out / "summary"
    pngs = sorted(p.name for p in folder.glob("*.png"))
    assert pngs == sorted(["by_switch.eps_tol.png", "by_adaptive.gamma_w.png", "by_sim.seed.png",
                           "by_plant.noise.png", "by_plant.W.png", "tracking_error.png",
                           "heatmap_switch.eps_tol_adaptive.gamma_w.png"])
    import matplotlib.image

    for name in pngs:
        image = matplotlib.image.imread(folder / name)
        assert image.shape[0] > 200 and image.shape[1] > 300, name
        assert image[..., :3].std() > 0.05, name    # not a blank canvas
    page = (folder / "index.html").read_text()
    for name in pngs:
        assert f"src='{name}'" in page
    assert "<td>0.03</td>" in page and "switch.eps_tol" in page


@pytest.mark.slow
def test_summary_of_a_partial_sweep_uses_the_parts(small, tmp_path, capsys):
    _, out, _ = small
    partial = tmp_path / "partial"
    (partial / "parts").mkdir(parents=True)
    (partial / "manifest.json").write_text((out / "manifest.json").read_text())
    for part in sorted((out / "parts").iterdir())[:2]:
        (partial / "parts" / part.name).write_bytes(part.read_bytes())
    assert main(["sweep", "summary", str(partial)]) == 0
    text = capsys.readouterr().out
    done = len(store.merge_tables(spec.load(small[0]).swept,
                                  sorted((partial / "parts").iterdir())))
    assert f"sweep small: 8 runs (partial: {done} of 8)" in text
    assert main(["sweep", "summary", str(tmp_path / "none")]) == 2
    assert "not a sweep folder" in capsys.readouterr().err


# ---------------------------------------------------------------- store and progress

def test_parts_with_failed_and_null_only_rows_merge_into_typed_columns(tmp_path):
    keys = ("switch.eps_tol", "plant.changes")
    failed = [{"run": 1, "status": "failed", "error": "ValueError: boom",
               "switch.eps_tol": 0.1, "plant.changes": ((3.0, (1.0,) * 6),)}]
    ok = [{"run": 0, "status": "ok", "error": None, "switch.eps_tol": 0.05,
           "plant.changes": (), "w_err_at_switch": None, "switch_times": [], "steps": 3}]
    for i, batch in enumerate((failed, ok)):
        pq.write_table(store.rows_table(keys, batch), tmp_path / f"part-{i}.parquet")
    table = store.merge_tables(keys, sorted(tmp_path.glob("part-*.parquet")))
    assert table["run"].to_pylist() == [0, 1]
    assert table.schema.field("w_err_at_switch").type == pa.float64()
    assert table.schema.field("switch_times").type == pa.list_(pa.float64())
    got = table.to_pylist()
    assert got[1]["error"] == "ValueError: boom" and got[1]["steps"] is None
    assert json.loads(got[1]["plant.changes"]) == [[3.0, [1.0] * 6]]


def test_progress_lines_in_a_log_and_a_bar_on_a_terminal():
    import io

    clock = iter(np.arange(0.0, 100.0, 1.0))
    log = io.StringIO()
    p = Progress(20, done=4, stream=log, tty=False, clock=lambda: next(clock))
    for _ in range(16):
        p.update(["ok"])
    p.update([])
    lines = log.getvalue().splitlines()
    assert len(lines) == 8 and lines[-1].startswith("sweep 100%: 20/20 runs, 0 failed")
    tty = io.StringIO()
    p = Progress(10, stream=tty, tty=True, clock=lambda: 0.0)
    p.update(["ok", "failed", "diverged"])
    p.close()
    assert "]  30% 3/10 runs · 1 failed · 1 diverged" in tty.getvalue()
    assert tty.getvalue().startswith("\r[#########.....") and tty.getvalue().endswith("\n")
