"""Numerical faults in headless runs: failed QPs fall back, divergence stops cleanly."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import catches_sigterm, wait_for

from clmpc_app.analysis import metrics
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import run
from clmpc_app.core.params import Params


def test_failed_qps_fall_back_to_the_last_input_and_are_counted_and_logged():
    # 10 ADMM iterations (100 on the cold retry) are too few for most solves; the
    # Savitzky-Golay estimator pins the switch at 26.93 s
    p = presets.load("paper").replace({"mpc.max_iter": 10, "sim.duration": 40.0,
                                       "adaptive.derivative": "smoother",
                                       "switch.qp_fallback": 0})
    result = run(p)
    m = metrics.compute(result)
    assert m["switch_times"], "the run must reach MPC for this test to mean anything"
    assert m["qp_failures"] > 0
    failures = [e for e in result.trace.events if e.kind == "qp_failure"]
    assert len(failures) == m["qp_failures"]
    assert "holding the last feasible input" in failures[0].text
    c = result.columns
    mpc = c["mode"] == 1
    assert np.all(np.abs(c["delta_cmd"][mpc]) <= 600.0 + 1e-9)
    assert not m["diverged"]
    assert m["switch_back_times"] == [], "qp_fallback = 0: the MPC holds on"
    assert mpc[-1], "still in MPC mode at the end"


def test_repeated_qp_failures_switch_back_to_the_adaptive_law_and_keep_the_stack():
    p = presets.load("paper").replace({"mpc.max_iter": 10, "sim.duration": 40.0})
    n, dt, dt_mpc = p["switch.qp_fallback"], p["sim.dt"], p["mpc.dt"]
    assert n == 5
    result = run(p)
    events = result.trace.events
    back = next(e for e in events if e.kind == "switch_back")
    assert back.text == "switch back to adaptive: 5 QP failures in a row; history stack kept"
    entered = max(e.t for e in events if e.kind == "switch_to_mpc" and e.t < back.t)
    failed = [e.t for e in events if e.kind == "qp_failure" and entered <= e.t < back.t]
    # at the sample after the 5th failure of 5 consecutive solves (one every Δt_MPC)
    assert len(failed) >= n
    np.testing.assert_allclose(np.diff(failed[-n:]), dt_mpc, atol=1e-9)
    assert not np.isclose(failed, failed[-n] - dt_mpc, atol=1e-9).any(), "not n + 1"
    assert back.t == pytest.approx(failed[-1] + dt)
    c = result.columns
    k = back.step
    assert c["mode"][k - 1] == 1 and c["mode"][k] == 0
    assert c["rank"][k] == 6, "a solver failure says nothing against the model: stack kept"
    # the dwell time holds before the supervisor may switch to MPC again
    again = [e.t for e in events if e.kind == "switch_to_mpc" and e.t > back.t]
    assert again and again[0] - back.t >= p["switch.dwell"] - 1e-9
    assert not metrics.compute(result)["diverged"]


def test_divergence_reported_in_metrics_summary_and_events(tmp_path):
    out = tmp_path / "m.json"
    e = tmp_path / "e.csv"
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "run", "paper", "--set",
                           "controller=baseline", "--metrics", str(out), "--export", str(e)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0
    assert "DIVERGED" in proc.stdout
    m = json.loads(out.read_text())
    assert m["diverged"] is True and m["duration_s"] < 10.0
    assert e.read_text().startswith("# incomplete")


def test_non_finite_true_weights_are_refused_before_they_reach_the_plant():
    sim_params = Params()
    for bad in (float("nan"), float("inf")):
        try:
            sim_params.replace({"plant.W": [bad, 0, 0, 0, 0, 0]})
        except ValueError as exc:
            assert "plant.W[0]" in str(exc)
        else:
            raise AssertionError("non-finite W accepted")


def running(proc: subprocess.Popen, folder: Path, partial: str, timeout: float = 120.0) -> bool:
    """Wait until ``clmpc run`` is past its set-up and sampling: its first chunk of samples
    (8192) is in the partial export ``folder/partial`` (instead of sleeping a guessed time).
    False if the process ended first or the time ran out."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if any(folder.glob(partial)):
            return True
        time.sleep(0.02)
    return False


@pytest.mark.slow
def test_sigterm_during_a_run_writes_outputs_marked_incomplete(tmp_path):
    import signal

    m, e = tmp_path / "m.json", tmp_path / "e.npz"
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "run", "paper", "--duration",
                             "3000", "--metrics", str(m), "--export", str(e), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert running(proc, tmp_path, ".e.npz.*.parts")
    proc.send_signal(signal.SIGTERM)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "marked incomplete" in err and "Traceback" not in err
    metrics = json.loads(m.read_text())
    assert metrics["interrupted"] is True and 0 < metrics["duration_s"] < 3000
    data = np.load(e)
    assert int(data["complete"]) == 0
    assert len(data["t"]) == metrics["steps"] > 10


@pytest.mark.slow
def test_sigterm_during_setup_acts_within_one_second(tmp_path):
    """9 000 001 samples take seconds to set up (the simulation's tables): a SIGTERM then
    stops the process within 1 s, with a one-line note and no output created."""
    import signal
    import time

    m, r = tmp_path / "m.json", tmp_path / "r.rrd"
    r.write_bytes(b"an older recording")
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "run", "paper", "--set",
                             "sim.dt=1e-4", "--duration", "900", "--metrics", str(m),
                             "--record", str(r)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # in setup: its handler is installed (a loaded machine can take seconds to get there)
    # and the tables of 9 000 001 samples take seconds more
    assert wait_for(lambda: catches_sigterm(proc.pid), 60.0), "no SIGTERM handler"
    time.sleep(0.3)
    assert proc.poll() is None
    t0 = time.perf_counter()
    proc.send_signal(signal.SIGTERM)
    _out, err = proc.communicate(timeout=60)
    waited = time.perf_counter() - t0
    assert proc.returncode == 130, err
    assert "SIGTERM during setup; nothing written" in err and "Traceback" not in err
    assert waited < 1.0, f"took {waited:.2f} s"
    assert not m.exists() and r.read_bytes() == b"an older recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.rrd"]


@pytest.mark.slow
def test_more_signals_during_shutdown_do_not_lose_the_outputs(tmp_path):
    """SIGTERM, SIGINT 50 ms later, then a signal every 10 ms until the process ends: the
    first stops the run, none of the others skips writing the metrics or the export."""
    import signal
    import time

    m, e = tmp_path / "m.json", tmp_path / "e.npz"
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "run", "paper", "--duration",
                             "3000", "--metrics", str(m), "--export", str(e), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert running(proc, tmp_path, ".e.npz.*.parts")
    proc.send_signal(signal.SIGTERM)
    time.sleep(0.05)
    sent = 1
    while proc.poll() is None:
        proc.send_signal(signal.SIGINT if sent % 2 else signal.SIGTERM)
        sent += 1
        time.sleep(0.01)
    _out, err = proc.communicate(timeout=60)
    assert sent >= 2
    # 130 as a rule; a signal after the outputs are in place (once the handlers are restored)
    # may still end the process by that signal, which loses nothing.
    assert proc.returncode in (130, -signal.SIGINT, -signal.SIGTERM), err
    assert "outputs written and marked incomplete" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.npz", "m.json"]  # no temp files
    metrics = json.loads(m.read_text())
    assert metrics["interrupted"] is True
    data = np.load(e)
    assert int(data["complete"]) == 0 and len(data["t"]) == metrics["steps"] > 100



def test_ctrl_c_during_an_osqp_solve_reaches_python():
    """OSQP installs its own SIGINT handler during a solve and swallows a Ctrl-C that lands
    there; the MPC delivers it again, so the application's handler sees every one."""
    import signal
    import threading
    import time

    import numpy as np

    from clmpc_app.core.mpc import IncrementalMPC, MPCSettings

    mpc = IncrementalMPC(np.array([[0.0, 1.0], [-4.0, -2.0]]), np.array([[0.0], [4.0]]),
                         MPCSettings(horizon=200, control_horizon=60, eps=1e-9,
                                     max_iter=200_000))
    seen = []
    previous = signal.signal(signal.SIGINT, lambda *_: seen.append(1))
    missed = eaten = 0
    try:
        for k in range(40):
            seen.clear()
            timer = threading.Timer(2e-4 * (k % 8), lambda: signal.raise_signal(signal.SIGINT))
            timer.start()
            sol = mpc.solve(np.array([0.3 + 0.01 * k, -0.2]), 0.1, -0.5, -3.0, 3.0, 0.6)
            timer.join()
            eaten += sol.status == "sigint"
            deadline = time.monotonic() + 0.5
            while not seen and time.monotonic() < deadline:
                time.sleep(0.001)
            missed += not seen
    finally:
        signal.signal(signal.SIGINT, previous)
    assert eaten > 0, "no signal landed inside a solve: the test did not test anything"
    assert missed == 0


def test_a_live_qp_fallback_reaches_the_running_controller():
    from clmpc_app.core.closed_loop import Simulation

    p = presets.load("paper").replace({"mpc.max_iter": 10, "switch.qp_fallback": 0})
    sim = Simulation(p)
    failures = 0
    while failures < 10:
        rec = sim.step()
        failures += sum(e.kind == "qp_failure" for e in rec.events)
        assert not any(e.kind == "switch_back" for e in rec.events)
    sim.set_params({"switch.qp_fallback": 3})
    steps = 3 * round(p["mpc.dt"] / p["sim.dt"]) + 1
    backs = [e for _ in range(steps) for e in sim.step().events if e.kind == "switch_back"]
    assert len(backs) == 1 and "QP failures in a row" in backs[0].text
