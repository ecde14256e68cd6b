"""rerun recordings: contents vs --export, events, live stream binding, interruption.

Real rerun, no mocks: recordings are written by the recorder and read back with rerun's own
reader (``rerun.chunk.RrdReader``, wrapped by :func:`clmpc_app.outputs.recording.load_recording`).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from clmpc_app.cli.command import main
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.records import COLUMNS, Prediction, StepRecord
from clmpc_app.outputs.recording import (
    LOOPBACK,
    Recorder,
    RecorderError,
    load_blueprint_views,
    load_recording,
)
from clmpc_app.outputs.recording.layout import COLUMN_ENTITY, SERIES
from clmpc_app.outputs.recording.recorder import partial_path

#: The entities of docs/contracts.md (contract) with their series count.
CONTRACT = {
    "/roll/angle": 3, "/roll/rate": 2, "/control/delta": 1, "/weights/W": 6,
    "/weights/W_true": 6, "/mode": 1, "/learning/sigma_min": 1, "/switch/residual": 1,
}
PAPER_SWITCH_S = 22.8


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    """The paper preset run headless with --record and --export (in process)."""
    out = tmp_path_factory.mktemp("paper")
    rrd, npz = out / "paper.rrd", out / "paper.npz"
    assert main(["run", "paper", "--record", str(rrd), "--export", str(npz), "--quiet"]) == 0
    with np.load(npz) as data:
        export = {k: data[k] for k in COLUMNS}
    return rrd, export


@pytest.fixture(scope="module")
def paper_rec(paper_run):
    return load_recording(paper_run[0])


def test_every_entity_has_one_row_per_sample_on_both_timelines(paper_run, paper_rec) -> None:
    _, export = paper_run
    n = len(export["t"])
    assert n == 6001
    for path, width in CONTRACT.items():
        assert {"step", "sim_time"} <= paper_rec.timelines[path], path
        s = paper_rec.scalars(path)
        assert s.values.shape == (n, width), path
        np.testing.assert_array_equal(s.step, np.arange(n))
        np.testing.assert_allclose(s.t, export["t"], rtol=0, atol=1e-9)
        assert len(s.names) == width, f"{path} series are named with rr.SeriesLines"
    for s in SERIES:  # the extra entities too
        assert paper_rec.scalars(s.path).values.shape[0] == n, s.path


def test_values_equal_the_export(paper_run, paper_rec) -> None:
    _, export = paper_run
    for column, (path, i) in COLUMN_ENTITY.items():
        series = paper_rec.scalars(path)
        assert series.names[i] == column
        np.testing.assert_allclose(series.values[:, i], export[column], rtol=1e-12, atol=0,
                                   equal_nan=True, err_msg=column)
    assert np.isnan(export["residual"][0]), "residual starts undefined (NaN) in both"


def test_constraint_lines_and_blueprint(paper_rec) -> None:
    rate = paper_rec.scalars("/roll/rate_limits")
    np.testing.assert_array_equal(rate.column("p_max"), 80.0)
    np.testing.assert_array_equal(rate.column("-p_max"), -80.0)
    delta = paper_rec.scalars("/control/delta_limits")
    np.testing.assert_array_equal(delta.values, [[-600.0, 600.0]] * delta.values.shape[0])
    thresholds = paper_rec.scalars("/switch/thresholds")
    np.testing.assert_array_equal(thresholds.values[0], [0.03, 0.5])
    assert paper_rec.blueprints == 1, "the default blueprint travels with the recording"
    assert "TextDocument:text" in paper_rec.static["/params"]


def test_default_blueprint_lays_out_every_contract_entity(paper_run) -> None:
    views = load_blueprint_views(paper_run[0])
    plotted = {path for v in views if v.kind == "TimeSeries" for path in v.contents}
    # the mode is a state lane (/state/mode, tests/outputs/test_recording_review.py); /mode
    # stays in the recording for scripts
    assert set(CONTRACT) - {"/mode"} <= plotted
    assert any(v.kind == "StateTimeline" and v.origin == "/state" for v in views)
    assert {"/roll/rate_limits", "/control/delta_limits", "/switch/thresholds"} <= plotted
    weights = next(v for v in views if "/weights/W" in v.contents)
    assert "/weights/W_true" in weights.contents, "W* shown with W"
    assert any(v.kind == "TextLog" and v.origin == "/events" for v in views)
    assert any(v.kind == "2D" and v.origin == "/mpc/prediction" for v in views)


def test_switch_event_at_the_switch_time(paper_run, paper_rec) -> None:
    _, export = paper_run
    first_mpc = int(np.argmax(export["mode"] == 1))
    t_switch = export["t"][first_mpc]
    assert abs(t_switch - PAPER_SWITCH_S) < 0.5
    switches = [e for e in paper_rec.events() if "switch to MPC" in e.text]
    assert len(switches) == 1
    assert switches[0].step == first_mpc
    assert switches[0].t == pytest.approx(t_switch, abs=1e-9)
    opening = paper_rec.events()[0]
    assert opening.step == 0 and opening.text.startswith("preset load: paper")


def test_mpc_plan_at_every_solve(paper_run, paper_rec) -> None:
    _, export = paper_run
    solves = np.flatnonzero(export["qp_us"] > 0)
    plans = paper_rec.plans()
    assert [p.step for p in plans] == solves.tolist()
    first = plans[0]
    k = solves[0]
    assert first.t == pytest.approx(export["t"][k])
    assert first.values["phi"][0] == pytest.approx(export["phi_meas"][k], abs=1e-4)
    assert first.values["p"][0] == pytest.approx(export["p_meas"][k], abs=1e-4)
    assert first.t_ahead[-1] == pytest.approx(1.5, abs=1e-6)   # N_p · Δt_MPC
    assert len(first.values["phi"]) == len(first.t_ahead)
    guides = paper_rec.plans("/mpc/prediction/guides", ("r", "p_max", "-p_max"))[0]
    assert guides.values["p_max"][0] == pytest.approx(80.0, abs=1e-4)


def _short(duration: float = 2.0):
    return presets.load("paper").replace({"sim.duration": duration})


def test_param_change_event_from_simulation_and_log_event(tmp_path: Path) -> None:
    """Simulation.set_params' events, also passed to log_event, are recorded once."""
    params = _short()
    path = tmp_path / "tune.rrd"
    sim = Simulation(params)
    with Recorder.to_file(path, params) as rec:
        for _ in range(100):
            rec.log(sim.step())
        events = sim.set_params({"switch.eps_tol": 0.05}, source="dashboard")
        rec.log_events(events)              # the dashboard logs them now ...
        rec.set_params(sim.params)
        while not sim.done:
            rec.log(sim.step())             # ... and the next record carries them too
    logged = [e for e in load_recording(path).events() if "switch.eps_tol" in e.text]
    assert len(logged) == 1
    assert logged[0].step == 100 and logged[0].t == pytest.approx(1.0)
    assert "0.03" in logged[0].text and "0.05" in logged[0].text
    eps = load_recording(path).scalars("/switch/thresholds").column("eps_tol")
    assert eps[0] == 0.03 and eps[-1] == 0.05


def test_param_change_through_the_dashboard_runner(tmp_path: Path) -> None:
    from clmpc_app.runner import SPEED_FASTEST, Runner

    path = tmp_path / "runner.rrd"
    params = _short()
    rec = Recorder.to_file(path, params)
    runner = Runner(params, playing=False, speed=SPEED_FASTEST)
    unsubscribe = runner.records.subscribe(rec.log)
    with runner:
        runner.step(50)
        assert runner.wait_applied(10.0)
        runner.set_params({"adaptive.gamma_w": 3.0}, source="dashboard")
        runner.step(50)
        assert runner.wait_applied(10.0)
    unsubscribe()
    rec.close()
    loaded = load_recording(path)
    changes = [e for e in loaded.events() if "adaptive.gamma_w" in e.text]
    assert len(changes) == 1
    assert changes[0].step == 50
    assert "6 -> 3" in changes[0].text and "dashboard" in changes[0].text
    np.testing.assert_array_equal(loaded.scalars("/roll/angle").step, np.arange(100))


def test_plans_of_different_horizons_in_one_batch(tmp_path: Path) -> None:
    params = _short(0.1)
    base = Simulation(params).step()

    def planned(step: int, n: int) -> StepRecord:
        t = step * 0.01
        plan = Prediction(t + 0.05 * np.arange(1, n + 1), np.arange(n, dtype=float),
                          -np.arange(n, dtype=float), np.full(min(n, 3), 2.0))
        return dataclasses.replace(base, step=step, t=t, events=(), prediction=plan)

    with Recorder.to_file(tmp_path / "plans.rrd", params) as rec:
        for record in (planned(0, 5), planned(1, 5), planned(2, 8)):
            rec.log(record)
    plans = load_recording(tmp_path / "plans.rrd").plans()
    assert [p.step for p in plans] == [0, 1, 2]
    assert [len(p.t_ahead) for p in plans] == [6, 6, 9]
    last = plans[2]
    np.testing.assert_allclose(last.t_ahead, 0.05 * np.arange(9), atol=1e-6)
    np.testing.assert_allclose(last.values["phi"][1:], np.arange(8), atol=1e-5)
    np.testing.assert_allclose(last.values["p"][1:], -np.arange(8), atol=1e-5)
    np.testing.assert_allclose(last.values["nu_avail"], 2.0)   # held after N_c
    assert len(last.values["nu_avail"]) == 8


def _listening(port: int) -> list[str]:
    conns = psutil.Process(os.getpid()).net_connections(kind="inet")
    return [c.laddr.ip for c in conns if c.status == psutil.CONN_LISTEN and c.laddr.port == port]


def test_live_stream_binds_loopback_only(tmp_path: Path) -> None:
    params = _short(0.5)
    rec = Recorder.serve_grpc(0, params)
    try:
        port = rec.port
        assert port is not None
        assert _listening(port) == [LOOPBACK], "bound to 127.0.0.1 and nothing else"
        assert rec.connect_hint == f"rerun --connect rerun+http://127.0.0.1:{port}/proxy"
        sim = Simulation(params)
        while not sim.done:
            rec.log(sim.step())
        rec.start_file(tmp_path / "side.rrd")      # Record toggle beside the live stream
        rec.new_run(params)                         # Reset: a second recording, same server
        sim = Simulation(params)
        for _ in range(10):
            rec.log(sim.step())
        with pytest.raises(RecorderError, match="in use"):
            Recorder.serve_grpc(port, params)
    finally:
        rec.close()
    rec.close()                                      # idempotent
    deadline = time.monotonic() + 5.0
    while _listening(port) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _listening(port), "closing frees the port"
    assert [p.name for p in rec.files] == ["side.rrd", "side-run2.rrd"]
    second = load_recording(tmp_path / "side-run2.rrd")
    np.testing.assert_array_equal(second.scalars("/roll/angle").step, np.arange(10))
    assert second.events()[0].text.startswith("preset load: paper")


def test_record_toggle_mid_run(tmp_path: Path) -> None:
    params = _short(1.0)
    sim = Simulation(params)
    rec = Recorder(params)                     # no sink yet: the dashboard before Record
    for _ in range(30):
        rec.log(sim.step())
    rec.start_file(tmp_path / "mid.rrd")
    for _ in range(40):
        rec.log(sim.step())
    assert rec.stop_file() == tmp_path / "mid.rrd"
    for _ in range(10):
        rec.log(sim.step())
    rec.close()
    loaded = load_recording(tmp_path / "mid.rrd")
    np.testing.assert_array_equal(loaded.scalars("/mode").step, np.arange(30, 70))
    assert loaded.events()[0].text.startswith("recording starts at t = 0.30 s")


def _opening_bytes(folder: Path) -> int:
    """The size of a paper recording with no sample: blueprint, styling, meshes, documents."""
    with Recorder.to_file(folder / "empty.rrd", presets.load("paper")):
        pass
    return (folder / "empty.rrd").stat().st_size


def _wait_for_data(path: Path, proc: subprocess.Popen, timeout: float = 60.0,
                   size: int = 200_000) -> None:
    """Wait until the recording to ``path`` (written as its partial file) holds data: ``size``
    bytes more than its opening (a batch of samples)."""
    partial = partial_path(path)
    enough = _opening_bytes(path.parent) + size
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if partial.exists() and partial.stat().st_size > enough:
            return
        if proc.poll() is not None:
            pytest.fail(f"clmpc run ended early: {proc.communicate()}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail("no recording data appeared")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [pytest.param(signal.SIGTERM, id="SIGTERM"),
                                 pytest.param(signal.SIGINT, id="SIGINT")])
def test_interrupted_recording_is_readable(tmp_path: Path, sig: signal.Signals) -> None:
    path = tmp_path / "cut.rrd"
    proc = subprocess.Popen(
        # with MPC: a Ctrl-C that lands inside an OSQP solve is re-raised by the MPC
        [sys.executable, "-m", "clmpc_app", "run", "paper", "--duration", "3600",
         "--record", str(path), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # about 540 B a sample with the blueprint: 1 MB holds more than 1000 samples, whatever
    # the machine's load (200 kB was once reached at 616)
    _wait_for_data(path, proc, size=1_000_000)
    assert not path.exists()  # written under the partial name until it is closed
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert not partial_path(path).exists()  # renamed onto the target on the signal
    loaded = load_recording(path)
    steps = loaded.scalars("/roll/angle").step
    n = len(steps)
    assert 1000 <= n < 360001, "cut mid-run, after the first batch"
    np.testing.assert_array_equal(steps, np.arange(n))
    for entity in CONTRACT:
        np.testing.assert_array_equal(loaded.scalars(entity).step, np.arange(n))
    last = loaded.events()[-1]
    assert last.text == f"recording stopped: interrupted by {sig.name}"
    assert last.step == n - 1 and last.level == "WARN"


def test_core_does_not_import_rerun() -> None:
    code = ("import sys, clmpc_app.core.closed_loop, clmpc_app.runner, clmpc_app.analysis.metrics; "
            "sys.exit('rerun' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_port_helpers_refuse_a_taken_port() -> None:
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        s.listen()
        with pytest.raises(RecorderError, match="in use"):
            Recorder.serve_grpc(s.getsockname()[1], _short(0.1))
