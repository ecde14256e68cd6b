"""``clmpc serve --tune DIR``: the Tune folder lists a tune's Pareto points and applies one
through the normal parameter path (a real dashboard, driven over viser's websocket)."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import helpers
import pytest
from helpers import bench_module, free_port

from clmpc_app.config import presets
from clmpc_app.core.params import ParamError
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.tune_view import TuneCatalog, attach
from clmpc_app.runner import Runner

bench_load = bench_module("bench_load")


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from conftest import SMALL

    root = tmp_path_factory.mktemp("tuneview")
    (root / "t.toml").write_text(SMALL.format(trials=6, batch=3, sampler="tpe",
                                              constraints='["qp_failures == 0"]',
                                              duration=3.0, aggregate="mean"))
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "tune", str(root / "t.toml"),
                           "--out", str(root / "out"), "--workers", "2", "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return root / "out"


def test_the_catalog_reads_progress_and_points_without_optuna(folder: Path) -> None:
    cat = TuneCatalog(folder)
    assert cat.told == 6 and cat.points
    assert cat.progress().startswith("**small**: 6 of 6 trials told")
    assert cat.objectives == ("rms_cmd", "w_err_final")
    first = cat.points[0]
    params = cat.params(first["index"])
    assert params == presets.load(str(folder / "pareto" / "00.toml"))
    assert params["adaptive.gamma_w"] == first["params"]["adaptive.gamma_w"]
    assert cat.markdown().splitlines()[0].startswith("| NN | adaptive.gamma_w |")
    for bad in (99, -1, "0", True, None, 0.5):
        with pytest.raises(ParamError, match="is not in tune 'small'"):
            cat.params(bad)


def test_a_folder_without_a_tune_is_an_error_line(tmp_path: Path, capsys) -> None:
    from clmpc_app.cli.command import main

    assert main(["serve", "--tune", str(tmp_path), "--port", str(free_port())]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "not a tune folder (no tune.json)" in err


@pytest.fixture
def dash(folder: Path) -> Iterator[Dashboard]:
    runner = Runner(presets.load("paper")).start()
    d = Dashboard(runner, port=free_port())
    d.tune_view = attach(d, folder)
    yield d
    runner.stop()
    d.stop()


def test_the_tune_folder_applies_a_pareto_point(dash: Dashboard) -> None:
    view = dash.tune_view
    cat = view.catalog
    with bench_load.capture_faults() as faults, bench_load.WireClient(dash.url) as client:
        assert client.find("GuiFolderMessage", "Tune")
        choice = client.find("GuiDropdownMessage", "Pareto point")
        assert client.props[choice].get("value") == cat.label(cat.points[0])
        client.click(client.button("Apply"))
        expected = cat.params(cat.points[0]["index"])
        assert helpers.wait_for(lambda: dash.runner.params == expected, 5.0, 0.01)
        assert view.applied == cat.points[0]["index"]
        assert view.apply(42) is None
        assert "Pareto point 42 is not in tune" in dash.panel.messages.line.content
        assert dash.runner.params == expected
        client.drain()
    assert faults == [], faults


def _partial(root: Path, name: str, trials: int, first: int) -> Path:
    from conftest import SMALL

    file = root / f"{name}.toml"
    file.write_text(SMALL.format(trials=trials, batch=2, sampler="tpe",
                                 constraints='["qp_failures == 0"]', duration=3.0,
                                 aggregate="mean"))
    out = root / name
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "tune", str(file), "--out",
                           str(out), "--workers", "1", "--quiet", "--trials", str(first)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return out


def test_start_resumes_the_folders_tune_and_stop_stops_it_resumably(tmp_path: Path) -> None:
    out = _partial(tmp_path, "resume", trials=6, first=2)
    runner = Runner(presets.load("paper")).start()
    d = Dashboard(runner, port=free_port())
    try:
        view = attach(d, out)
        assert view.catalog.told == 2 and view.catalog.points      # the 2-trial front
        with bench_load.WireClient(d.url) as client:
            client.click(client.button("Start"))
            assert helpers.wait_for(lambda: view.exit_status is not None, 240, 0.1)
            assert view.exit_status == 0 and view.catalog.told == 6
            assert view.progress.content.startswith("**small**: 6 of 6 trials told")
            client.drain()
        long = _partial(tmp_path, "long", trials=500, first=1)
        view = attach(d, long)
        assert view.start()
        assert not view.start()                                    # one at a time
        assert helpers.wait_for(lambda: TuneCatalog(long).told >= 3, 240, 0.1)
        view.stop()
        assert helpers.wait_for(lambda: view.exit_status is not None, 60, 0.1)
        assert view.exit_status == 130 and 3 <= view.catalog.told < 500
    finally:
        runner.stop()
        d.stop()


def test_the_chart_tells_pareto_dominated_and_infeasible_trials_apart(folder: Path) -> None:
    import pyarrow.parquet as pq

    cat = TuneCatalog(folder)
    (xs, pareto_y, dominated_y, _infeasible), xlabel, ylabel = cat.chart()
    assert (xlabel, ylabel) == ("rms_cmd", "w_err_final") and xs == sorted(xs)
    rows = pq.read_table(folder / "trials.parquet").to_pylist()
    want = {r["class"]: sorted((r["rms_cmd"], r["w_err_final"]) for r in rows
                               if r["class"] == c) for c in ("pareto", "dominated")
            for r in rows if r["class"] == c}
    got = {"pareto": sorted((x, y) for x, y in zip(xs, pareto_y, strict=True) if y is not None),
           "dominated": sorted((x, y) for x, y in zip(xs, dominated_y, strict=True)
                               if y is not None)}
    assert got["pareto"] == want.get("pareto", []) and got["pareto"]
    assert got["dominated"] == want.get("dominated", [])
    assert len(xs) == len(rows)


@pytest.mark.browser
@pytest.mark.slow
def test_in_chromium_the_tune_folder_shows_the_table_and_apply_loads_a_point(folder: Path):
    with helpers.served_dashboard("paper", playing=False) as (runner, dash):
        view = attach(dash, folder)
        expected = view.catalog.params(view.catalog.points[0]["index"])
        with helpers.dashboard_page(dash.url, {"width": 1366, "height": 900}) as page:
            page.get_by_text("Tune", exact=True).first.wait_for(timeout=30_000)
            page.get_by_text("Pareto front").first.wait_for(timeout=30_000)
            assert page.locator("th", has_text="adaptive.gamma_w").count() >= 1
            assert page.get_by_text("6 of 6 trials told").count() == 1
            page.get_by_role("button", name="Apply").click()
            assert helpers.wait_for(lambda: runner.params == expected, 10.0, 0.05)
            page.get_by_text("point 00 applied").first.wait_for(timeout=10_000)
