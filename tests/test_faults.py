"""Numerical faults in headless runs: failed QPs fall back, divergence stops cleanly."""

import json
import subprocess
import sys

import numpy as np

from clmpc_app import metrics, presets
from clmpc_app.core.closed_loop import run
from clmpc_app.core.params import Params


def test_failed_qps_fall_back_to_the_last_input_and_are_counted_and_logged():
    p = presets.load("paper").replace({"mpc.max_iter": 10, "sim.duration": 40.0})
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


def test_sigterm_during_a_run_writes_outputs_marked_incomplete(tmp_path):
    import signal
    import time

    m, e = tmp_path / "m.json", tmp_path / "e.npz"
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "run", "paper", "--duration",
                             "3000", "--metrics", str(m), "--export", str(e), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    proc.send_signal(signal.SIGTERM)
    _out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "marked incomplete" in err and "Traceback" not in err
    metrics = json.loads(m.read_text())
    assert metrics["interrupted"] is True and 0 < metrics["duration_s"] < 3000
    data = np.load(e)
    assert int(data["complete"]) == 0
    assert len(data["t"]) == metrics["steps"] > 10
