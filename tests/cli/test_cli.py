"""The ``clmpc`` command: outputs, and user errors as one ``error:`` line with status 2."""

import json
import subprocess
import sys

import numpy as np
import pytest

from clmpc_app.cli.command import main
from clmpc_app.core.records import COLUMNS


def clmpc(*args, cwd=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "clmpc_app", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=timeout)


@pytest.mark.slow
def test_run_writes_metrics_and_exports(tmp_path):
    m, e, c = tmp_path / "m.json", tmp_path / "e.npz", tmp_path / "e.csv"
    out = clmpc("run", "paper", "--duration", "12", "--metrics", str(m), "--export", str(e))
    assert out.returncode == 0, out.stderr
    assert "full rank at" in out.stdout
    metrics = json.loads(m.read_text())
    for key in ("preset", "controller", "duration_s", "steps", "diverged", "t_full_rank",
                "switch_times", "switch_back_times", "w_err_at_switch", "w_err_final",
                "rms_cmd_pre", "rms_cmd_post", "frac_within_2deg_post", "max_abs_p",
                "p_excess_max", "p_excess_max_mpc", "delta_excess_max_mpc", "qp_solves",
                "qp_failures", "qp_us_p50", "qp_us_p99", "wall_s", "realtime_factor"):
        assert key in metrics
    assert metrics["steps"] == 1201 and metrics["duration_s"] == 12.0
    assert metrics["switch_times"] == [] and metrics["w_err_at_switch"] is None
    data = np.load(e)
    assert set(COLUMNS) <= set(data.files) and len(data["t"]) == 1201
    assert int(data["complete"]) == 1
    out = clmpc("run", "paper", "--duration", "1", "--export", str(c), "--quiet")
    assert out.returncode == 0 and out.stdout == ""
    header = c.read_text().splitlines()[0]
    assert header.split(",") == list(COLUMNS)
    rows = np.loadtxt(c, delimiter=",", skiprows=1)
    assert rows.shape == (101, len(COLUMNS))


def test_presets_lists_builtins(capsys):
    assert main(["presets"]) == 0
    out = capsys.readouterr().out
    for name in ("paper", "clmrac", "mrac", "baseline", "plant_change", "noisy", "chirp"):
        assert name in out


def test_set_overrides_apply(capsys):
    assert main(["run", "paper", "--duration", "2", "--set", "controller=baseline",
                 "--set", "adaptive.w0=[0.0,6.0,2.0,0.0,0.0,0.0]"]) == 0
    assert "(baseline)" in capsys.readouterr().out


@pytest.mark.slow
def test_diverging_run_is_not_a_user_error(tmp_path):
    m = tmp_path / "m.json"
    out = clmpc("run", "paper", "--set", "controller=baseline", "--duration", "20",
                "--metrics", str(m), "--quiet")
    assert out.returncode == 0
    assert json.loads(m.read_text())["diverged"] is True


BAD = [
    (["run", "nosuchpreset"], "unknown preset"),
    (["run", "papr"], "did you mean 'paper'"),
    (["run", "paper", "--set", "switch.eps_tl=0.1"], "did you mean 'switch.eps_tol'"),
    (["run", "paper", "--set", "eps_tol"], "expected KEY=VALUE"),
    (["run", "paper", "--set", "=3"], "key is empty"),
    (["run", "paper", "--set", "switch.eps_tol="], "value is empty"),
    (["run", "paper", "--set", "switch.eps_tol=nan"], "finite"),
    (["run", "paper", "--set", "switch.eps_tol=inf"], "finite"),
    (["run", "paper", "--set", "adaptive.gamma_w=-1"], "out of range"),
    (["run", "paper", "--set", "sim.dt=0"], "sim.dt"),
    (["run", "paper", "--set", "sim.duration=-5"], "sim.duration"),
    (["run", "paper", "--duration", "0"], "sim.duration"),
    (["run", "paper", "--duration", "abc"], "invalid float"),
    (["run", "paper", "--set", "sim.x0=[1.0]"], "sim.x0"),
    (["run", "paper", "--set", "controller=lqr"], "controller"),
    (["run", "paper", "--set", "controller=[1,2"], "not a TOML value"),
    (["run", "paper", "--set", "mpc.control_horizon=50"], "control_horizon"),
    (["run", "paper", "--set", "mpc.dt=0.015"], "multiple"),
    (["run", "paper", "--set", "command.segments=[[5.0,1.0,3.0]]"], "t0 < t1"),
    (["run", "paper", "--set", "limits.delta_min=1"], "limits.delta_min"),
    (["run", "paper", "--set", "adaptive.stack_size=2"], "stack_size"),
    (["run", "paper", "--set", "adaptive.stack_size=7.5"], "integer"),
    (["run", "paper", "--set", "switch.enabled=maybe"], "true or false"),
    (["run", "paper", "--export", "out.txt"], ".npz or .csv"),
    (["run", "paper", "--metrics", "out.csv"], ".json"),
    (["run", "paper", "--record", "out.npz"], ".rrd"),
    (["run", "paper", "--metrics", "/nonexistent/dir/m.json"], "does not exist"),
    (["run", "paper", "--bogus"], "unrecognized arguments"),
    (["frobnicate"], "invalid choice"),
    (["serve", "--port", "70000"], "port"),
    (["serve", "--port", "0"], "port"),
    (["serve", "--rerun-port", "-1"], "port"),
]


@pytest.mark.parametrize("args, needle", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_user_errors_are_one_line_with_status_2(args, needle, tmp_path, monkeypatch, capsys):
    """In-process for speed: an exception escaping main() would fail the test."""
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    assert len(lines) == 1, out.err
    assert lines[0].startswith("error: ")
    assert needle in lines[0]
    assert out.out == ""


@pytest.mark.slow
@pytest.mark.parametrize("args", [["run", "papr"], ["run", "paper", "--set", "sim.dt=0"],
                                  ["serve", "--port", "0"]])
def test_user_errors_from_a_real_process(args, tmp_path):
    out = clmpc(*args, cwd=tmp_path)
    assert out.returncode == 2
    assert out.stderr.startswith("error: ") and len(out.stderr.strip().splitlines()) == 1
    assert "Traceback" not in out.stderr


def test_bad_preset_files(tmp_path, capsys):
    """In-process (the real process's error path: test_user_errors_from_a_real_process)."""
    cases = {
        "syntax.toml": ("[sim\nduration = 1", "TOML syntax error"),
        "unknown.toml": ("[sim]\nduraton = 1.0", "did you mean 'sim.duration'"),
        "type.toml": ("[plant]\nW = 'heavy'", "plant.W"),
    }

    def refused(path, needle):
        code = main(["run", str(path)])
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), err
        assert needle in lines[0], err

    for name, (text, needle) in cases.items():
        (tmp_path / name).write_text(text)
        refused(tmp_path / name, needle)
    (tmp_path / "notes.txt").write_text("x")
    refused(tmp_path / "notes.txt", ".toml")
    refused(tmp_path / "missing.toml", "does not exist")


@pytest.mark.slow
def test_unwritable_output_path(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        out = clmpc("run", "paper", "--metrics", str(ro / "m.json"))
        import os
        if os.geteuid() == 0:   # root ignores permission bits; use a file as "folder"
            blocker = tmp_path / "file"
            blocker.write_text("")
            out = clmpc("run", "paper", "--metrics", str(blocker / "m.json"))
        assert out.returncode == 2 and out.stderr.startswith("error:")
    finally:
        ro.chmod(0o700)


def test_a_reader_that_leaves_early_is_no_error():
    """``clmpc presets | head -1``: the reader closes the pipe before we write; no traceback,
    exit 0 (the read end is closed before the interpreter has even started)."""
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "presets"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0, err
    assert err == ""
