"""``clmpc serve --sweep DIR``: the Sweep folder lists a sweep's runs and replays one.

The catalog is checked headless; the folder on a real dashboard (viser server, a Runner)
through a websocket client speaking viser's protocol, as a browser would.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import helpers
import pytest
from helpers import bench_module, free_port

from clmpc_app.cli.sweep import params_from_sweep
from clmpc_app.config import presets
from clmpc_app.core.params import ParamError
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.safe_text import plain
from clmpc_app.dashboard.sweep_browser import T_SWITCH, SweepCatalog, attach
from clmpc_app.runner import Runner

bench_load = bench_module("bench_load")

SWEEP = """\
name = "browse"
base = "paper"
seed = 5
samples = 3
[set]
"sim.duration" = 12.0
[grid]
"switch.eps_tol" = [0.03, 0.4]
[random]
"plant.W" = { dist = "scale", low = 0.8, high = 1.2 }
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("browse")
    (root / "browse.toml").write_text(SWEEP)
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "sweep", str(root / "browse.toml"),
                           "--out", str(root / "out"), "--workers", "2", "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return root / "out"


def wait_for(pred: Callable[[], Any], timeout: float = 5.0) -> Any:
    return helpers.wait_for(pred, timeout, 0.01)


@pytest.mark.slow
def test_the_catalog_sorts_by_a_metric_with_missing_values_last(folder: Path) -> None:
    cat = SweepCatalog(folder)
    assert cat.n_runs == 6 and cat.complete and cat.swept == ("switch.eps_tol", "plant.W")
    assert {"run", T_SWITCH, "rms_cmd", "w_err_final", "switch.eps_tol"} <= set(cat.sort_keys)
    assert "wall_s" not in cat.sort_keys and "plant.W" not in cat.sort_keys
    rows = cat.order("w_err_final")
    values = [r["w_err_final"] for r in rows]
    assert values == sorted(values)
    assert [r["w_err_final"] for r in cat.order("w_err_final", descending=True)] == values[::-1]
    by_switch = cat.order(T_SWITCH)
    switched = [r[T_SWITCH] for r in by_switch if r[T_SWITCH] is not None]
    assert switched == sorted(switched) and switched  # eps_tol = 0.4 switches within 12 s
    assert all(r[T_SWITCH] is None for r in by_switch[len(switched):])
    with pytest.raises(ParamError, match=r"cannot sort by 'plant\.W'"):
        cat.order("plant.W")


@pytest.mark.slow
def test_the_catalog_rebuilds_each_run_exactly(folder: Path) -> None:
    cat = SweepCatalog(folder)
    for row in cat.rows:
        params = cat.params(row["run"])
        assert params == params_from_sweep(f"{folder}:{row['run']}")
        assert params["switch.eps_tol"] == row["switch.eps_tol"]
        assert list(params["plant.W"]) == row["plant.W"]
        assert params["sim.duration"] == 12.0
    for bad in (6, -1, 2.5, "1", True, None):
        with pytest.raises(ParamError, match="is not in sweep 'browse'"):
            cat.params(bad)
    text = cat.markdown(cat.order("rms_cmd")[:2], "rms_cmd")
    cols = ("run", "status", "switch.eps_tol", "plant.W", "rms_cmd")   # as plain text
    assert text.splitlines()[0] == "| " + " | ".join(plain(c) for c in cols) + " |"
    assert len(text.splitlines()) == 4


def test_a_bad_sweep_folder_is_an_error_line(tmp_path: Path, capsys) -> None:
    from clmpc_app.cli.command import main

    assert main(["serve", "--sweep", str(tmp_path), "--port", str(free_port())]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "not a sweep folder (no manifest.json)" in err


@pytest.fixture
def dash(folder: Path) -> Iterator[Dashboard]:
    runner = Runner(presets.load("paper")).start()
    d = Dashboard(runner, port=free_port())
    d.sweep_browser = attach(d, folder)
    yield d
    runner.stop()
    d.stop()


@pytest.mark.slow
def test_the_sweep_folder_sorts_lists_and_loads_a_run(dash: Dashboard, folder: Path) -> None:
    browser = dash.sweep_browser
    cat = browser.catalog
    with bench_load.capture_faults() as faults, bench_load.WireClient(dash.url) as client:
        assert client.find("GuiFolderMessage", "Sweep")
        sort = client.find("GuiDropdownMessage", "Sort by")
        client.send("GuiUpdateMessage", uuid=sort, updates={"value": "w_err_final"})
        best = cat.order("w_err_final")[0]
        label = cat.label(best, "w_err_final")
        run = client.find("GuiDropdownMessage", "Run")
        assert client.pump(lambda c: c.props[run].get("value") == label, timeout=5.0)
        assert label.startswith(f"run {best['run']} · ok · w_err_final = ")
        table = [p["_markdown"] for u, p in client.props.items()
                 if client.types[u] == "GuiMarkdownMessage"
                 and str(p.get("_markdown", "")).startswith("| run |")]
        assert table and f"| {best['run']} | ok |" in table[0].splitlines()[2]
        client.click(client.button("Load run"))
        expected = cat.params(best["run"])
        assert wait_for(lambda: dash.runner.params == expected), "the run was not loaded"
        assert browser.loaded == best["run"]
        assert wait_for(lambda: dash.runner.sim_params["plant.W"] == expected["plant.W"])
        # a run typed by number; one that is not in the sweep is refused, nothing changes
        number = client.find("GuiNumberMessage", "Run #")
        client.send("GuiUpdateMessage", uuid=number, updates={"value": 3})
        assert wait_for(lambda: browser.number.value == 3)
        client.click(client.button("Load run #"))
        assert wait_for(lambda: dash.runner.params == cat.params(3))
        # the click's own message comes last in its callback: wait for it before the next one
        assert wait_for(lambda: "run 3 loaded" in dash.panel.messages.line.content)
        assert browser.load_run(17) is None
        assert "run 17 is not in sweep" in dash.panel.messages.line.content
        assert dash.runner.params == cat.params(3)
        client.drain()
    assert faults == [], faults
