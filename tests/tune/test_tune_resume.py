"""An interrupted tune resumes with the same command: SIGTERM (exit 130) and SIGKILL of the
real client process, then the identical command finishes the study without losing or
repeating a told trial."""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

#: Every test here runs `clmpc tune` or its engine on worker processes.
pytestmark = pytest.mark.slow


def start(file: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "clmpc_app", "tune", str(file), "--out",
                             str(out), "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def told(out: Path) -> int:
    try:
        with sqlite3.connect(f"file:{out / 'study.db'}?mode=ro", uri=True, timeout=1) as db:
            return db.execute("select count(*) from trials where state = 'COMPLETE'"
                              ).fetchone()[0]
    except sqlite3.Error:
        return 0


def wait_for_trials(out: Path, n: int, proc: subprocess.Popen, timeout: float = 120) -> None:
    end = time.monotonic() + timeout
    while told(out) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < end, "no trials told in time"
        time.sleep(0.05)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_an_interrupted_tune_resumes_with_the_same_command(small_tune, tmp_path, sig):
    total = 24
    file = small_tune(trials=total, batch=2, duration=4.0)
    out = tmp_path / "out"
    proc = start(file, out)
    wait_for_trials(out, 4, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    before = told(out)
    assert 4 <= before < total, "interrupted too late to test a resume"
    if sig == signal.SIGTERM:
        assert proc.returncode == 130, err
        assert "interrupted by SIGTERM" in err and "run the same command again" in err
    else:
        assert proc.returncode == -signal.SIGKILL
    assert not (out / "trials.parquet").exists()
    again = subprocess.run([sys.executable, "-m", "clmpc_app", "tune", str(file), "--out",
                            str(out), "--workers", "2"], capture_output=True, text=True,
                           timeout=300)
    assert again.returncode == 0, again.stderr
    assert f"resuming {out}: {before} of {total} trials done" in again.stderr
    assert f"({total - before} this time)" in again.stdout
    rows = pq.read_table(out / "trials.parquet").to_pylist()
    assert [r["trial"] for r in rows] == list(range(total))    # none lost, none twice
    assert all(r["runs_ok"] + r["runs_diverged"] + r["runs_failed"] == 2 for r in rows)
    with sqlite3.connect(out / "study.db") as db:
        states = db.execute("select state, count(*) from trials group by state").fetchall()
    assert states == [("COMPLETE", total)]
