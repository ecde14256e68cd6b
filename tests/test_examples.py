"""Every script in examples/ runs as a user would run it and prints real values.

Each example runs in a fresh interpreter with an output folder; the test then checks what it
printed against the files it wrote and against an independent reading of them.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from clmpc_app.config import presets
from clmpc_app.core.records import COLUMNS
from clmpc_app.outputs.recording import load_recording

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def run_example(name: str, *args: str, env: dict[str, str] | None = None) -> str:
    proc = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, **(env or {})})
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    return proc.stdout


def line(out: str, prefix: str) -> str:
    (match,) = [ln for ln in out.splitlines() if ln.strip().startswith(prefix)]
    return match.strip()[len(prefix):].strip()


def test_every_example_is_tested():
    tested = {"headless_run.py", "custom_preset.py", "recording_roundtrip.py", "custom_plant.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


@pytest.mark.slow
def test_headless_run_prints_the_metrics_it_writes(tmp_path):
    out = run_example("headless_run.py", str(tmp_path))
    m = json.loads((tmp_path / "metrics.json").read_text())
    data = np.load(tmp_path / "samples.npz")
    assert set(COLUMNS) <= set(data.files) and int(data["complete"]) == 1
    assert len(data["t"]) == m["steps"] == 6001
    # the paper run: full rank, one switch to MPC, the roll-rate bound held
    assert 5.0 < m["t_full_rank"] < 8.0
    assert len(m["switch_times"]) == 1 and 20.0 < m["switch_times"][0] < 32.0
    assert m["max_abs_p"] <= 80.0 and m["qp_solves"] > 0
    assert json.loads(line(out, "switches to MPC at:")) == m["switch_times"]
    assert float(line(out, "full rank at:").split()[0]) == m["t_full_rank"]
    printed_w = json.loads(line(out, "final W:"))
    assert np.allclose(printed_w, [data[f"W{i}"][-1] for i in range(6)], atol=1e-4)
    assert abs(float(line(out, "|W - W*| at the end:")) - m["w_err_final"]) < 6e-4


@pytest.mark.slow
def test_headless_run_defaults_to_a_temporary_folder(tmp_path):
    out = run_example("headless_run.py", "--preset", "clmrac", "--duration", "10",
                      env={"TMPDIR": str(tmp_path)})
    (folder,) = tmp_path.glob("clmpc-headless-*")
    m = json.loads((folder / "metrics.json").read_text())
    assert m["controller"] == "clmrac" and m["steps"] == 1001 and m["switch_times"] == []
    assert str(folder / "metrics.json") in out


@pytest.mark.slow
def test_custom_preset_compares_with_the_paper_and_saves_a_preset(tmp_path):
    out = run_example("custom_preset.py", str(tmp_path))
    row = line(out, "switches to MPC at [s]")
    paper_switch, custom_switch = (json.loads(cell) for cell in re.findall(r"\[[^\]]*\]", row))
    assert len(paper_switch) == 1 and len(custom_switch) >= 1
    # a looser switch test switches earlier
    assert custom_switch[0] < paper_switch[0]
    paper_err, custom_err = map(float, line(out, "|W - W*| at the switch").split())
    assert custom_err > paper_err > 0.0
    saved = presets.load(str(tmp_path / "custom.toml"))
    assert saved["switch.eps_tol"] == 0.1 and saved["mpc.r_du"] == 0.05
    assert saved["plant.W"] == presets.load("paper")["plant.W"]


@pytest.mark.slow
def test_recording_roundtrip_reads_back_what_it_wrote(tmp_path):
    out = run_example("recording_roundtrip.py", str(tmp_path), "--duration", "30")
    rec = load_recording(tmp_path / "run.rrd")
    angle = rec.scalars("/roll/angle")
    assert len(angle.step) == 3001 and angle.names == ("phi", "phi_rm", "r")
    assert f"{len(angle.step)} rows, max difference 0 deg" in out
    assert f"entities with per-sample data: {len(rec.entities)}" in out
    assert "/weights/W" in out and "W0, W1, W2, W3, W4, W5" in out
    switches = [e for e in rec.events() if "switch to MPC" in e.text]
    assert len(switches) == 1
    assert f"t = {switches[0].t:6.2f} s" in out
    plans = rec.plans()
    assert plans and f"MPC plans: {len(plans)}" in out


@pytest.mark.slow
def test_custom_plant_learns_the_pendulum_and_its_preset_replays(tmp_path):
    """The pendulum plugin runs, learns W* (printed against the run of its own preset), and
    the preset it writes replays through ``clmpc run`` with the same switch."""
    out = run_example("custom_plant.py", str(tmp_path))
    assert line(out, "basis:") == "[sin θ, ω, tanh(ω/v₀)]"
    w_true = json.loads(line(out, "true W*:"))
    w_final = json.loads(line(out, "final W:"))
    assert w_true == [-9.81, -0.4, -0.8]
    assert np.linalg.norm(np.subtract(w_final, w_true)) < 0.3
    switches = json.loads(line(out, "switches to MPC at:"))
    assert len(switches) >= 1 and float(line(out, "omega above its bound in MPC [deg/s]:")) == 0.0
    preset = tmp_path / "pendulum.toml"
    assert 'model = "examples/custom_plant.py:DampedPendulum"' in preset.read_text()
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "run", str(preset), "--quiet",
                           "--metrics", str(tmp_path / "m.json")], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["switch_times"] == switches
