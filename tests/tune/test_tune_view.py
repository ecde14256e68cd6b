"""The dashboard's Tune folder: a tune chosen in the page, run in the background, its front
followed live, a Pareto point applied through the normal parameter path, Stop and Resume,
and ``clmpc serve --tune DIR`` (a real dashboard, driven over viser's websocket; real
``clmpc tune`` child processes)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import helpers
import numpy as np
import pytest
from helpers import bench_module, free_port

from clmpc_app.config import presets
from clmpc_app.core.params import ParamError
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.tune_view import TuneCatalog, TuneView, attach, tunable_keys
from clmpc_app.runner import Runner
from clmpc_app.tune import spec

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


@pytest.mark.slow
def test_the_catalog_reads_progress_and_points_without_optuna(folder: Path) -> None:
    cat = TuneCatalog(folder)
    assert cat.told == 6 and cat.points and cat.finished and cat.fraction() == 100.0
    assert cat.progress().startswith("**small**: 6 of 6 trials told")
    assert cat.objectives == ("rms_cmd", "w_err_final")
    first = cat.points[0]
    params = cat.params(first["index"])
    assert params == presets.load(str(folder / "pareto" / "00.toml"))
    assert cat.values(first["index"]) == {k: first["params"][k] for k in cat.keys}
    assert params["adaptive.gamma_w"] == first["params"]["adaptive.gamma_w"]
    assert cat.markdown().splitlines()[0].startswith("| NN | adaptive\\.gamma\\_w |")
    for bad in (99, -1, "0", True, None, 0.5):
        with pytest.raises(ParamError, match="is not in tune 'small'"):
            cat.values(bad)


def test_a_folder_without_a_tune_is_an_error_line(tmp_path: Path, capsys) -> None:
    from clmpc_app.cli.command import main

    assert main(["serve", "--tune", str(tmp_path), "--port", str(free_port())]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "not a tune folder (no tune.json)" in err


@pytest.fixture
def dash() -> Iterator[Dashboard]:
    runner = Runner(presets.load("paper")).start()
    d = Dashboard(runner, port=free_port())
    yield d
    view = getattr(d, "tune_view", None)
    if view is not None:
        view.close()
    runner.stop()
    d.stop()


@pytest.mark.slow
def test_apply_sets_the_points_values_through_the_normal_parameter_path(
        dash: Dashboard, folder: Path) -> None:
    """The diff is shown by the modified mark, Revert puts it back, Reset keeps it."""
    dash.tune_view = view = attach(dash, folder, root=folder.parent / "new")
    cat = view.catalog
    assert cat is not None
    point = cat.points[0]
    want = point["params"]["adaptive.gamma_w"]
    before = dash.runner.params
    with bench_load.capture_faults() as faults, bench_load.WireClient(dash.url) as client:
        assert client.find("GuiFolderMessage", "Tune")
        choice = client.find("GuiDropdownMessage", "Pareto point")
        assert client.props[choice].get("value") == cat.label(point)
        client.click(client.button("Apply"))
        assert helpers.wait_for(lambda: dash.runner.params["adaptive.gamma_w"] == want, 5.0)
        assert dash.runner.params == before.replace(cat.values(point["index"]))
        assert dash.session.base == before                       # not a load: the base stays
        assert dash.session.modified() == {
            "adaptive.gamma_w": (before["adaptive.gamma_w"], want),
            "adaptive.gamma_wb": (before["adaptive.gamma_wb"],
                                  point["params"]["adaptive.gamma_wb"])}
        assert helpers.wait_for(lambda: "modified: 2" in dash.panel.presets.modified_mark.content,
                                5.0)
        assert helpers.wait_for(lambda: dash.controls.disagreeing() == {}, 5.0)  # sliders too
        assert "point 00 applied" in dash.panel.messages.line.content
        dash.panel.presets.revert(None)                          # Revert all
        assert dash.runner.params == before and dash.session.modified() == {}
        assert view.apply(point["index"]) is not None
        dash.runner.reset()                                      # Reset keeps them
        assert dash.runner.wait_applied()
        assert dash.runner.sim_params["adaptive.gamma_w"] == want
        assert dash.runner.params["adaptive.gamma_w"] == want
        assert view.apply(42) is None
        assert "Pareto point 42 is not in tune" in dash.panel.messages.line.content
        assert dash.runner.params["adaptive.gamma_w"] == want
        client.drain()
    assert faults == [], faults


def _set(client: Any, label: str, value: Any, kind: str) -> None:
    uuid = client.find(kind, label)
    client.send("GuiUpdateMessage", uuid=uuid, updates={"value": value})


def _choose_small(client: Any, view: TuneView, trials: int,
                  keys: tuple[str, ...] = ("adaptive.gamma_w",)) -> None:
    """The form of a tiny tune (3 s runs, one run per trial, W* fixed), over the wire."""
    for key in (*view.chosen, *keys):
        _set(client, "Key", key, "GuiDropdownMessage")
        assert helpers.wait_for(lambda k=key: view.key.value == k, 5.0, 0.02)
        n = len(view.chosen)
        _set(client, "Remove key" if key in view.chosen else "Add key", True,
             "GuiButtonMessage")
        assert helpers.wait_for(lambda n=n: len(view.chosen) != n, 5.0, 0.02)
    for label, value, kind in (
            ("Objective 1", "rms_cmd", "GuiDropdownMessage"),
            ("Objective 2", "w_err_final", "GuiDropdownMessage"),
            ("Constraints", "qp_failures == 0", "GuiTextMessage"),
            ("Trials", trials, "GuiNumberMessage"), ("Runs per trial", 1, "GuiNumberMessage"),
            ("W* ± %", 0.0, "GuiNumberMessage"), ("Run length (s)", 3.0, "GuiNumberMessage")):
        _set(client, label, value, kind)


def _wait_form(view: TuneView, trials: int) -> bool:
    return helpers.wait_for(lambda: view.trials.value == trials and view.duration.value == 3.0
                            and view.constraints.value == "qp_failures == 0", 5.0, 0.02)


@pytest.mark.slow
def test_start_runs_the_chosen_tune_in_the_background_and_the_front_grows(
        dash: Dashboard, tmp_path: Path) -> None:
    root = tmp_path / "tunes"
    dash.tune_view = view = attach(dash, None, root=root, workers=2)
    points_seen: list[int] = []
    with bench_load.capture_faults() as faults, bench_load.WireClient(dash.url) as client:
        _choose_small(client, view, trials=8, keys=("adaptive.gamma_w", "adaptive.gamma_wb"))
        assert _wait_form(view, 8)
        assert helpers.wait_for(lambda: set(view.chosen) == {"adaptive.gamma_w",
                                                             "adaptive.gamma_wb"}, 5.0)
        client.click(client.button("Start"))
        assert helpers.wait_for(lambda: view.job is not None, 10.0)
        tune = spec.load(root / "dashboard-1.toml")                  # a valid tune file
        assert list(tune.params) == ["adaptive.gamma_w", "adaptive.gamma_wb"]
        assert [o.name for o in tune.objectives] == ["rms_cmd", "w_err_final"]
        assert tune.trials == 8 and tune.start["sim.duration"] == 3.0
        assert tune.base == dash.runner.params.replace({})          # the live run's set

        def front() -> int:
            """Points in the chart's data (what the browsers are sent)."""
            client.drain()
            n = sum(int(np.isfinite(col).sum()) for col in view.scatter.data[1:])
            if view.running:
                points_seen.append(n)
            return n

        assert helpers.wait_for(lambda: (front() >= 1 and view.running) or not view.running,
                                120, 0.1)
        assert helpers.wait_for(lambda: not view.running, 180, 0.2)
        view.close()
        assert view.exit_status == 0, view.job.last_error()
        assert any(n >= 1 for n in points_seen), points_seen    # drawn while it ran
        assert front() == 8
        assert view.table.visible and "adaptive\\.gamma\\_w" in view.table.content
        assert view.choice.visible and view.apply_button.visible
        assert view.bar.value == 100.0 and view.job.survivors() == []
    assert faults == [], faults


def test_a_bad_choice_is_one_message_and_starts_nothing(dash: Dashboard, tmp_path: Path
                                                       ) -> None:
    root = tmp_path / "tunes"
    dash.tune_view = view = attach(dash, None, root=root)
    line = dash.panel.messages.line
    view.constraints.value = "rms_after <= 1"
    assert view.start() is None
    assert "tune not started" in line.content and "is not a metric" in line.content
    view.constraints.value = "p_excess_max_mpc <= -1"
    assert view.start() is None and "can never hold" in line.content
    view.constraints.value = "qp_failures == 0"
    view.key.value = "switch.eps_tol"
    view.low.value, view.high.value = 0.2, 0.1
    assert not view.add_key() and "is empty" in line.content
    view.key.value = "mpc.horizon"
    view.low.value, view.high.value, view.log.value = 5.0, 20.0, False
    assert view.add_key()                       # the range is fine, the corner is not
    assert view.start() is None and "mpc.control_horizon" in line.content
    for key in list(view.chosen):
        view.key.value = key
        assert view.remove_key()
    assert view.start() is None and "choose at least one key" in line.content
    view.key.value = "adaptive.gamma_w"
    assert view.add_key()
    view.objective2.value = view.objective1.value
    assert view.start() is None and "repeat" in line.content
    view.objective2.value = "none"
    view.workers.value = 1000
    assert view.start() is None and "workers 1000" in line.content
    assert view.job is None
    assert not root.exists() or list(root.iterdir()) == []      # nothing written


def _live() -> list[int]:
    """Child processes of this test process that are alive (zombies excluded)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            if fields[0] != "Z" and int(fields[1]) == os.getpid():
                out.append(int(entry.name))
    return out


@pytest.mark.slow
def test_stop_ends_the_tune_and_its_workers_and_repeated_start_stop_grows_nothing(
        dash: Dashboard, tmp_path: Path) -> None:
    root = tmp_path / "tunes"
    dash.tune_view = view = attach(dash, None, root=root, workers=2)
    view.chosen.clear()
    view.key.value = "adaptive.gamma_w"
    assert view.add_key()
    view.trials.value, view.duration.value, view.seeds.value = 2000, 3.0, 1
    view.uncertainty.value = 0.0
    view.objective1.value, view.objective2.value = "rms_cmd", "w_err_final"
    view.constraints.value = "qp_failures == 0"
    threads = threading.active_count()
    children = _live()
    for i in range(3):
        out = view.start()
        assert out is not None and out.name == f"dashboard-{i + 1}"
        assert view.start() is None                                  # one at a time
        assert "a tune is running" in dash.panel.messages.line.content
        if i == 0:   # once with trials told; the others at once (during the child's start)
            assert helpers.wait_for(lambda o=out: TuneCatalog(o).told >= 2
                                    if (o / "tune.json").is_file() else False, 120, 0.1)
        job = view.job
        assert job is not None and job.survivors()
        view.stop()
        assert helpers.wait_for(lambda: not view.running, 60, 0.1)
        assert view.wait()
        assert job.survivors() == [], job.survivors()               # no orphan worker
        assert job.returncode in (130, -signal.SIGTERM), job.last_error()
        assert "stopped" in dash.panel.messages.line.content
    assert _live() == children
    assert threading.active_count() == threads
    first = root / "dashboard-1"
    told = TuneCatalog(first).told
    assert 2 <= told < 2000
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "tune",
                           str(root / "dashboard-1.toml"), "--out", str(first), "--workers",
                           "1", "--trials", str(told + 1)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr                         # the folder resumes
    assert f"resuming {first}: {told} of {told + 1} trials done" in proc.stderr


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


@pytest.mark.slow
def test_resume_continues_an_opened_unfinished_tune(dash: Dashboard, tmp_path: Path) -> None:
    out = _partial(tmp_path, "resume", trials=6, first=2)
    (out / "pareto").rename(out / "pareto-old")     # as if stopped before its end
    dash.tune_view = view = attach(dash, out)
    assert view.catalog is not None and view.catalog.told == 2
    assert not view.catalog.finished and view.resume_button.visible
    assert not view.table.visible and not view.apply_button.visible
    assert view.apply(0) is None and "no finished tune" in dash.panel.messages.line.content
    with bench_load.WireClient(dash.url) as client:
        client.click(client.button("Resume"))
        assert helpers.wait_for(lambda: view.job is not None, 10.0)
        assert helpers.wait_for(lambda: not view.running, 240, 0.1)
        assert view.wait()
        assert view.exit_status == 0 and view.catalog.told == 6
        assert view.progress.content.startswith("**small**: 6 of 6 trials told")
        assert view.table.visible and not view.resume_button.visible
        client.drain()


@pytest.mark.slow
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


def test_the_key_dropdown_offers_the_spec_keys_that_can_be_tuned() -> None:
    keys = tunable_keys()
    assert "switch.eps_tol" in keys and "mpc.horizon" in keys and "adaptive.normalize" in keys
    for never in ("sim.seed", "sim.duration", "plant.W", "command.segments", "name"):
        assert never not in keys
    r = spec.default_range("switch.eps_tol")
    assert (r.low, r.high, r.log) == (0.005, 0.2, True)


@pytest.mark.slow
def test_serve_tune_opens_a_finished_study(folder: Path, tmp_path: Path) -> None:
    port = free_port()
    err = open(tmp_path / "serve.err", "w+")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "serve", "--tune", str(folder),
                             "--port", str(port), "--paused"], stdout=subprocess.PIPE,
                            stderr=err, text=True, cwd=tmp_path)
    try:
        lines = []
        while not any("clmpc dashboard: http://" in x for x in lines):
            line = proc.stdout.readline()
            assert line, "".join(lines) + (tmp_path / "serve.err").read_text()
            lines.append(line)
        with bench_load.WireClient(f"http://127.0.0.1:{port}/") as client:
            assert client.find("GuiFolderMessage", "Tune")
            choice = client.find("GuiDropdownMessage", "Pareto point")
            assert client.props[choice]["visible"] is True
            assert str(client.values[choice]).startswith("00 · trial ")
            tables = [p["_markdown"] for u, p in client.props.items()
                      if client.types[u] == "GuiMarkdownMessage"
                      and str(p.get("_markdown", "")).startswith("| NN |")]
            assert len(tables) == 1 and tables[0].count("\n") == 2 + len(
                TuneCatalog(folder).points)
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0
        err.close()


@pytest.mark.slow
def test_the_live_run_keeps_its_pace_while_a_tune_runs(tmp_path: Path) -> None:
    """The tune's processes run at a lower priority in their own group: the live run plays at
    1× meanwhile (simulated seconds per wall second, no slip), with as many workers as the
    machine has cores."""
    runner = Runner(presets.load("paper"), playing=True).start()
    d = Dashboard(runner, port=free_port())
    view = attach(d, None, root=tmp_path / "tunes", workers=os.cpu_count() or 2)
    try:
        view.chosen.clear()
        view.key.value = "adaptive.gamma_w"
        assert view.add_key()
        view.trials.value, view.duration.value, view.seeds.value = 2000, 10.0, 2
        view.objective1.value, view.objective2.value = "rms_cmd", "w_err_final"
        out = view.start()
        assert out is not None
        job = view.job
        assert job is not None
        assert os.getpriority(os.PRIO_PROCESS, job.process.pid) >= 10
        assert helpers.wait_for(lambda: (out / "study.db").is_file()
                                and TuneCatalog(out).told >= 1, 120, 0.1)
        assert all(os.getpriority(os.PRIO_PROCESS, pid) >= 10 for pid in job.survivors())
        assert len(job.survivors()) >= 2                           # the tune and its workers
        before, slips, t0 = runner.snapshot(), runner.snapshot().slips, time.monotonic()
        time.sleep(6.0)
        after, t1 = runner.snapshot(), time.monotonic()
        assert view.running and after.generation == before.generation
        pace = (after.t - before.t) / (t1 - t0)
        assert 0.9 <= pace <= 1.1, pace
        assert after.slips == slips
    finally:
        view.close()
        runner.stop()
        d.stop()


@pytest.mark.slow
def test_a_tune_folders_texts_are_shown_as_text(folder: Path, tmp_path: Path) -> None:
    import json
    import re
    import shutil

    from clmpc_app.dashboard.safe_text import plain

    payload = '<img src=x onerror="window.__pwned=1">'
    copy = tmp_path / "evil"
    shutil.copytree(folder, copy)
    manifest = json.loads((copy / "tune.json").read_text())
    manifest["name"] = payload
    objectives = manifest["normalized"]["objectives"]
    manifest["normalized"]["objectives"] = {payload: objectives["rms_cmd"],
                                            "w_err_final": objectives["w_err_final"]}
    (copy / "tune.json").write_text(json.dumps(manifest))
    point = json.loads((copy / "pareto" / "00.json").read_text())
    point["holdout_failing"] = [payload]
    point["values"] = {payload: "not a number"}
    (copy / "pareto" / "00.json").write_text(json.dumps(point))
    cat = TuneCatalog(copy)
    for text in (cat.progress(), cat.markdown()):
        assert not re.search(r"(?<!\\)<", text) and plain(payload) in text   # every < escaped
    assert cat.chart()[1:] == ("objective 1", "w_err_final")


def _tune_processes(marker: str) -> list[int]:
    """Live processes whose command line holds ``marker`` (zombies excluded)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if marker in cmd and state != "Z":
            out.append(int(entry.name))
    return out


@pytest.mark.slow
def test_stopping_clmpc_serve_stops_the_tune_it_started(tmp_path: Path) -> None:
    """SIGTERM to ``clmpc serve`` while a tune it started runs: serve ends (0), the tune
    child and its workers end with it, and the tune folder is resumable."""
    port = free_port()
    err = open(tmp_path / "serve.err", "w+")  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "serve", "--port", str(port),
                             "--paused"], stdout=subprocess.PIPE, stderr=err, text=True,
                            cwd=tmp_path)
    file = tmp_path / "tunes" / "dashboard-1.toml"
    try:
        lines: list[str] = []
        while not any("clmpc dashboard: http://" in x for x in lines):
            line = proc.stdout.readline()
            assert line, "".join(lines) + (tmp_path / "serve.err").read_text()
            lines.append(line)
        with bench_load.WireClient(f"http://127.0.0.1:{port}/") as client:
            _set(client, "Key", "switch.eps_tol", "GuiDropdownMessage")
            time.sleep(0.3)
            for label, value, kind in (
                    ("Objective 1", "rms_cmd", "GuiDropdownMessage"),
                    ("Objective 2", "w_err_final", "GuiDropdownMessage"),
                    ("Constraints", "qp_failures == 0", "GuiTextMessage"),
                    ("Trials", 2000, "GuiNumberMessage"), ("Runs per trial", 1,
                                                          "GuiNumberMessage"),
                    ("Run length (s)", 3.0, "GuiNumberMessage")):
                _set(client, label, value, kind)
            time.sleep(0.5)
            client.click(client.button("Start"))
            assert helpers.wait_for(lambda: (tmp_path / "tunes" / "dashboard-1" / "study.db"
                                             ).is_file(), 120, 0.1), \
                (tmp_path / "serve.err").read_text()
            assert helpers.wait_for(lambda: TuneCatalog(file.with_suffix("")).told >= 1,
                                    120, 0.1)
            assert _tune_processes(str(file))
            client.drain()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0
        assert _tune_processes(str(file)) == []
    finally:
        if proc.poll() is None:
            proc.kill()
        err.close()
    told = TuneCatalog(file.with_suffix("")).told
    again = subprocess.run([sys.executable, "-m", "clmpc_app", "tune", str(file), "--out",
                            str(file.with_suffix("")), "--workers", "1", "--trials",
                            str(told + 1), "--quiet"], capture_output=True, text=True,
                           timeout=300, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert TuneCatalog(file.with_suffix("")).told == told + 1


def test_the_default_form_is_a_valid_tune_like_quick_toml(dash: Dashboard, tmp_path: Path
                                                          ) -> None:
    """Untouched, the New tune folder asks for presets/tunes/quick.toml's study: its keys and
    ranges, objectives, constraints, trials, runs and W* ± 10 % (aggregates aside)."""
    from clmpc_app.tune.compose import compose

    dash.tune_view = view = attach(dash, None, root=tmp_path / "tunes")
    doc = compose(view.choices(), "dashboard-1", "paper")
    tune = spec.from_document(doc, "new tune", tmp_path)
    quick = spec.load("quick")
    assert tune.params == quick.params
    assert [(o.name, o.direction) for o in tune.objectives] == [
        (o.name, o.direction) for o in quick.objectives]
    assert [c.text for c in tune.constraints] == [c.text for c in quick.constraints]
    assert (tune.trials, tune.batch, tune.sampler) == (quick.trials, quick.batch, quick.sampler)
    assert tune.start["sim.duration"] == quick.start["sim.duration"] == 30.0
    assert len(tune.robust.runs) == len(quick.robust.runs) == 2
    assert tune.robust.normalized["random"] == quick.robust.normalized["random"]
    assert not view.running and view.job is None
