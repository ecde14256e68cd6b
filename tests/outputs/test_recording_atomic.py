"""Recordings are written atomically: under ``NAME.partial.rrd`` and renamed onto ``NAME.rrd``
when closed (also on SIGTERM / SIGINT), so a run that is killed never destroys the previous
recording, and what it recorded is still there, under a name the user can find.

Real processes (``clmpc run``, ``clmpc serve``), real signals, real rerun files read back.
"""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import free_port

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.outputs.recording import Recorder, load_recording
from clmpc_app.outputs.recording.recorder import partial_path

ROOT = Path(__file__).resolve().parents[2]
# a killed run's partial file has no footer, which rerun's reader warns about
pytestmark = pytest.mark.filterwarnings("ignore:RRD file has no footer")
CLMPC = [sys.executable, "-m", "clmpc_app"]


def short_params(duration: float = 0.5):
    return presets.load("paper").replace({"sim.duration": duration})


def record(path: Path, samples: int, **kw) -> Recorder:
    """A closed recording of ``samples`` samples to ``path``."""
    rec = Recorder.to_file(path, short_params(), **kw)
    sim = Simulation(short_params())
    for _ in range(samples):
        rec.log(sim.step())
    rec.close()
    return rec


def opening_bytes(folder: Path) -> int:
    """The size of a paper recording with no sample (blueprint, styling, meshes, documents)."""
    with Recorder.to_file(folder / "empty-opening.rrd", presets.load("paper")):
        pass
    return (folder / "empty-opening.rrd").stat().st_size


def wait_for_partial(partial: Path, proc: subprocess.Popen, size: int = 100_000,
                     beyond_opening: bool = True) -> None:
    """Wait until ``partial`` holds ``size`` bytes (of samples, beyond a recording's opening,
    if ``beyond_opening``)."""
    if beyond_opening:
        size += opening_bytes(partial.parent)
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        if partial.exists() and partial.stat().st_size > size:
            return
        if proc.poll() is not None:
            pytest.fail(f"ended early: {proc.communicate()}")
        time.sleep(0.02)
    proc.kill()
    pytest.fail("no recording data appeared")


def test_a_recording_appears_only_when_it_is_closed(tmp_path: Path) -> None:
    path = tmp_path / "r.rrd"
    rec = Recorder.to_file(path, short_params(), batch_size=10)
    sim = Simulation(short_params())
    for _ in range(30):
        rec.log(sim.step())
    assert not path.exists() and partial_path(path).stat().st_size > 0
    assert rec.path == path  # what the user asked for
    rec.close()
    assert path.is_file() and not partial_path(path).exists()
    assert len(load_recording(path).scalars("/roll/angle").step) == 30


def test_a_replaced_recording_keeps_its_mode_and_a_link_stays_a_link(tmp_path: Path) -> None:
    path = tmp_path / "r.rrd"
    record(path, 5)
    os.chmod(path, 0o640)
    record(path, 7)
    assert stat.S_IMODE(path.stat().st_mode) == 0o640
    assert len(load_recording(path).scalars("/mode").step) == 7
    real = tmp_path / "data" / "real.rrd"
    real.parent.mkdir()
    record(real, 3)
    link = tmp_path / "link.rrd"
    link.symlink_to(real)
    record(link, 9)
    assert link.is_symlink() and link.resolve() == real
    assert len(load_recording(real).scalars("/mode").step) == 9
    assert not partial_path(real).exists() and not partial_path(link).exists()


@pytest.mark.slow
def test_sigkill_leaves_the_previous_recording_and_the_partial_one(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    done = subprocess.run([*CLMPC, "run", "paper", "--duration", "1", "--record", str(path),
                           "--quiet"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    before = path.read_bytes()
    assert len(load_recording(path).scalars("/roll/angle").step) == 101
    proc = subprocess.Popen([*CLMPC, "run", "paper", "--duration", "3600", "--record",
                             str(path), "--quiet"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=ROOT)
    partial = partial_path(path)
    wait_for_partial(partial, proc)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert path.read_bytes() == before  # the previous recording, untouched
    cut = load_recording(partial)  # and the killed run's, up to its last batch
    steps = cut.scalars("/roll/angle").step
    assert len(steps) > 1000 and (steps == range(len(steps))).all()
    again = subprocess.run([*CLMPC, "run", "paper", "--duration", "0.5", "--record",
                            str(path), "--quiet"], capture_output=True, text=True,
                           timeout=120, cwd=ROOT)
    assert again.returncode == 0, again.stderr
    assert len(load_recording(path).scalars("/roll/angle").step) == 51
    assert not partial.exists()


def _serve(tmp_path: Path, path: Path) -> subprocess.Popen:
    proc = subprocess.Popen([*CLMPC, "serve", "--port", str(free_port()), "--record",
                             str(path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=tmp_path)
    assert proc.stdout is not None
    deadline = time.monotonic() + 60
    line = ""
    while "clmpc dashboard:" not in line and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
    assert "clmpc dashboard:" in line, line
    return proc


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL])
def test_clmpc_serve_record_is_atomic(tmp_path: Path, sig: signal.Signals) -> None:
    path = tmp_path / "session.rrd"
    record(path, 4)
    before = path.read_bytes()
    proc = _serve(tmp_path, path)
    try:
        # the session plays at 1× from the start: its first batches reach the partial file
        wait_for_partial(partial_path(path), proc, size=1_000, beyond_opening=False)
        time.sleep(0.6)  # a batch is due every 0.5 s
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if sig == signal.SIGKILL:
        assert path.read_bytes() == before
        assert partial_path(path).exists()
        load_recording(partial_path(path))  # readable
    else:
        assert proc.returncode == 0, out
        assert "Traceback" not in out
        assert not partial_path(path).exists() and path.read_bytes() != before
        load_recording(path)
