"""``clmpc sweep`` cut short and resumed, a dead worker, and the same sweep on Dask.

The client is the real command in a subprocess: SIGTERM to it midway, then the identical
command resumes; a worker process SIGKILLed midway is replaced within the same session. No
run may be repeated or lost: the part files together hold every run exactly once.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pyarrow.parquet as pq
import pytest

from clmpc_app.cli.command import main
from clmpc_app.config import presets
from clmpc_app.sweep import worker
from clmpc_app.sweep.backends import LocalBackend
from clmpc_app.sweep.engine import StopFlag, Work, execute

TIMING = {"wall_s", "realtime_factor", "qp_us_p50", "qp_us_p99"}

#: 30 runs of 20 s each (about 0.07 s of CPU each): long enough to be interrupted midway.
LONG = """\
name = "long"
base = "paper"
[set]
"sim.duration" = 20.0
"plant.noise" = [0.01, 0.05]
[grid]
"sim.seed" = [{seeds}]
"""


def sweep_file(tmp_path: Path, n: int = 30) -> Path:
    f = tmp_path / "long.toml"
    f.write_text(LONG.format(seeds=", ".join(str(i) for i in range(n))))
    return f


def start(file: Path, out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "clmpc_app", "sweep", str(file), "--out",
                             str(out), "--batch-size", "1", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def part_runs(out: Path) -> list[int]:
    """Every run held by the part files, with repeats if there were any."""
    runs: list[int] = []
    for part in sorted((out / "parts").glob("part-*.parquet")):
        runs += pq.read_table(part, columns=["run"])["run"].to_pylist()
    return runs


def wait_for_parts(out: Path, n: int, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the sweep ended before it could be interrupted"
        if len(list((out / "parts").glob("part-*.parquet"))) >= n:
            return
        time.sleep(0.01)
    raise AssertionError("no parts appeared")


def workers_of(proc: subprocess.Popen) -> list[psutil.Process]:
    """The client's worker processes (its children, but not multiprocessing's helpers)."""
    kids = psutil.Process(proc.pid).children(recursive=True)
    return [k for k in kids if "resource_tracker" not in " ".join(k.cmdline())]


@pytest.mark.slow
def test_sigterm_to_the_client_then_the_same_command_resumes(tmp_path):
    file, out = sweep_file(tmp_path), tmp_path / "out"
    proc = start(file, out, "--workers", "1")
    wait_for_parts(out, 3, proc)
    workers = workers_of(proc)
    assert workers
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted by SIGTERM" in err and "run the same command again to resume" in err
    assert "Traceback" not in err
    _, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive, "worker processes outlived the client"
    first = part_runs(out)
    assert 3 <= len(first) < 30 and len(set(first)) == len(first)
    assert not (out / "results.parquet").exists()
    kept = {p.name: p.read_bytes() for p in (out / "parts").iterdir()}

    proc = start(file, out, "--workers", "2")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert f"resuming {out}: {len(first)} of 30 runs already done" in err
    for name, data in kept.items():          # the first session's parts are untouched
        assert (out / "parts" / name).read_bytes() == data
    runs = part_runs(out)
    assert sorted(runs) == list(range(30))    # no gaps, and no run written twice
    table = pq.read_table(out / "results.parquet")
    assert table["run"].to_pylist() == list(range(30))
    assert set(table["status"].to_pylist()) == {"ok"}
    assert table["sim.seed"].to_pylist() == list(range(30))


@pytest.mark.slow
def test_sigkill_to_the_client_takes_its_workers_and_its_lock_along(tmp_path):
    file, out = sweep_file(tmp_path, n=16), tmp_path / "out"
    proc = start(file, out, "--workers", "2")
    wait_for_parts(out, 2, proc)
    workers = workers_of(proc)
    proc.kill()
    proc.communicate(timeout=30)
    _, alive = psutil.wait_procs(workers, timeout=5)
    assert not alive, "orphaned workers"
    first = part_runs(out)
    proc = start(file, out, "--workers", "2")   # the lock went with the dead client
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    runs = part_runs(out)
    assert set(first) <= set(runs) and sorted(runs) == list(range(16))  # none twice, none lost
    assert f"resuming {out}: {len(first)} of 16 runs already done" in err


@pytest.mark.slow
def test_a_killed_worker_is_replaced_and_its_runs_are_redone(tmp_path):
    file, out = sweep_file(tmp_path), tmp_path / "out"
    proc = start(file, out, "--workers", "2")
    wait_for_parts(out, 2, proc)
    victim = workers_of(proc)[0]
    victim.kill()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "lost with a dead worker; trying again" in err
    assert sorted(part_runs(out)) == list(range(30))
    table = pq.read_table(out / "results.parquet")
    assert set(table["status"].to_pylist()) == {"ok"}


def test_a_batch_submitted_after_a_worker_died_is_lost_not_raised():
    """The pool can break between two waits (a worker killed meanwhile): submitting to it
    then must give a lost batch that is run again, never an exception out of the sweep."""
    from clmpc_app.sweep.backends import Batch, WorkerLost

    start = presets.load("paper").replace({"sim.duration": 0.5}).as_dict()
    backend = LocalBackend(1, start)
    try:
        backend.submit(Batch([(0, {})]))
        assert [o[1][0]["run"] for o in backend.wait(60.0)] == [0]
        (victim,) = psutil.Process().children()
        victim.kill()
        deadline = time.monotonic() + 30.0
        while not getattr(backend._pool, "_broken", False) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert backend._pool._broken, "the pool never noticed its dead worker"
        backend.submit(Batch([(1, {})]))            # raised BrokenProcessPool before
        (outcome,) = backend.wait(10.0)
        assert outcome[0].items == [(1, {})] and isinstance(outcome[1], WorkerLost)
        backend.submit(Batch([(2, {})]))            # a fresh pool runs the next one
        assert [o[1][0]["run"] for o in backend.wait(60.0)] == [2]
    finally:
        backend.close(cancel=True)


def _dies_on_run_3(start, items):
    """A batch function whose run 3 kills its worker process, as a crashing run would."""
    if any(run == 3 for run, _ in items):
        os._exit(3)
    return worker.run_batch(start, items)


def test_a_run_that_kills_its_worker_is_isolated_and_recorded_as_failed():
    start = presets.load("paper").replace({"sim.duration": 1.0}).as_dict()
    items = [(i, {"sim.seed": i}) for i in range(8)]
    got: dict[int, dict] = {}
    seen: list[int] = []

    def on_rows(_batch, rows):
        for row in rows:
            seen.append(row["run"])
            got[row["run"]] = row

    warnings: list[str] = []
    backend = LocalBackend(2, start, fn=_dies_on_run_3)
    try:
        with StopFlag() as stop:
            execute(Work(items, size=2), backend, on_rows, stop, warnings.append, poll=0.05)
    finally:
        backend.close()
    assert sorted(seen) == list(range(8))      # each run reported exactly once
    assert got[3]["status"] == "failed"
    assert got[3]["error"].startswith("WorkerLost: the worker died running this run by itself")
    assert all(got[i]["status"] == "ok" for i in range(8) if i != 3)
    assert warnings and "run" in warnings[0]


SMALL = """\
name = "dask"
base = "paper"
seed = 11
samples = 3
[set]
"sim.duration" = 12.0
[grid]
"switch.eps_tol" = [0.03, 0.4]
[random]
"plant.W" = { dist = "scale", low = 0.8, high = 1.2 }
"sim.seed" = { dist = "integers", low = 0, high = 100 }
"plant.noise" = { dist = "uniform", low = 0.0, high = [0.02, 0.1] }
"""


@pytest.mark.slow
def test_dask_and_local_workers_give_the_same_table_row_for_row(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    file = tmp_path / "dask.toml"
    file.write_text(SMALL)
    local = subprocess.run([sys.executable, "-m", "clmpc_app", "sweep", str(file), "--out",
                            str(tmp_path / "local"), "--workers", "2", "--quiet"],
                           capture_output=True, text=True, timeout=120)
    assert local.returncode == 0, local.stderr
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  protocol="tcp", dashboard_address=None) as cluster:
        rc = main(["sweep", str(file), "--out", str(tmp_path / "dask"), "--scheduler",
                   cluster.scheduler_address, "--batch-size", "2"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "on Dask scheduler tcp://" in captured.err
    a = pq.read_table(tmp_path / "local" / "results.parquet")
    b = pq.read_table(tmp_path / "dask" / "results.parquet")
    assert a.column_names == b.column_names and a.num_rows == b.num_rows == 6
    keep = [c for c in a.column_names if c not in TIMING]
    for x, y in zip(a.select(keep).to_pylist(), b.select(keep).to_pylist(), strict=True):
        assert x == y, {k: (x[k], y[k]) for k in x if x[k] != y[k]}
    assert (tmp_path / "dask" / "summary" / "index.html").exists()
