"""Benchmark: ``clmpc sweep`` throughput, overhead per run and scaling.

Usage: ``python bench/bench_sweep.py [--runs 100] [--duration 60] [--no-dask] [--target]
[--compiled]``

A paper sweep of ``--runs`` runs (``switch.eps_tol`` on a fine grid, so every run is a real,
different paper run) is timed

- bare: ``clmpc_app.run`` + ``metrics.compute`` in one process, run after run;
- with 1 and 2 local worker processes, and on a Dask ``LocalCluster`` of 2 single-threaded
  worker processes (cluster start excluded): from the sweep file to the merged
  ``results.parquet`` (expansion, validation, pool start, parts, merge; no summary).

It prints runs/s, the overhead per run of the 1-worker sweep over the bare runs, the
2-worker speedup, the runs per hour a 64-core cluster would give at the measured per-core
rate, where the time of a sweep goes (imports, process start, OSQP set-up, metrics, parquet,
summary) and the projected wall time of the issue's target, 200 paper runs of 60 s on 2
cores (``--target`` runs it). ``--compiled`` repeats the bare and 2-worker figures with the
mypyc-compiled core (built into a temporary folder; needs a C compiler).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

from clmpc_app.analysis import metrics  # noqa: E402
from clmpc_app.config import presets  # noqa: E402
from clmpc_app.core.closed_loop import Simulation, run  # noqa: E402
from clmpc_app.sweep import expand, parse  # noqa: E402
from clmpc_app.sweep.backends import DaskBackend, LocalBackend  # noqa: E402
from clmpc_app.sweep.engine import run_sweep  # noqa: E402


def sweep_text(runs: int, duration: float) -> str:
    tols = ", ".join(f"{x:.6g}" for x in np.linspace(0.02, 0.06, runs))
    return (f'name = "bench"\nbase = "paper"\n[set]\n"sim.duration" = {duration}\n'
            f'[grid]\n"switch.eps_tol" = [{tols}]\n')


def bare(text: str, n: int) -> tuple[float, float]:
    """Wall and CPU seconds per run of run + metrics in this process (first ``n`` runs)."""
    sweep = parse(text)
    specs = expand(sweep)[:n]
    run(sweep.start.replace(specs[0].values))  # warm
    t0, c0 = time.perf_counter(), time.process_time()
    for s in specs:
        metrics.compute(run(sweep.start.replace(s.values)))
    return (time.perf_counter() - t0) / len(specs), (time.process_time() - c0) / len(specs)


def _children_cpu() -> float:
    t = os.times()
    return t.children_user + t.children_system


def _tree_cpu() -> float:
    """CPU seconds of the live processes below this one (Dask's nannies and workers)."""
    import psutil

    total = 0.0
    for p in psutil.Process().children(recursive=True):
        try:
            c = p.cpu_times()
            total += c.user + c.system
        except psutil.Error:
            pass
    return total


def timed_sweep(text: str, folder: Path, backend, cpu=_children_cpu) -> tuple[float, float]:
    """Wall seconds of a sweep, and its CPU seconds (client + workers) per run."""
    sweep = parse(text)
    t0, c0, w0 = time.perf_counter(), time.process_time(), cpu()
    outcome = run_sweep(sweep, folder, backend, warn=print)
    wall = time.perf_counter() - t0
    used = time.process_time() - c0 + cpu() - w0
    assert outcome.complete and outcome.ran == sweep.n_runs, outcome
    return wall, used / sweep.n_runs


def dask_sweep(text: str, folder: Path) -> tuple[float, float, float]:
    import dask
    import distributed

    t0 = time.perf_counter()
    # the workers' statistical profiler samples every thread every 10 ms: off for runs
    with dask.config.set({"distributed.worker.profile.enabled": False}), \
            distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                     dashboard_address=None) as cluster:
        started = time.perf_counter() - t0
        wall, cpu = timed_sweep(text, folder,
                                lambda start: DaskBackend(cluster.scheduler_address, start),
                                cpu=_tree_cpu)
    return wall, cpu, started


def breakdown(text: str, tmp: Path) -> dict[str, float]:
    """Where a sweep's time goes, one item at a time (seconds)."""
    out: dict[str, float] = {}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import clmpc_app.sweep.worker"], check=True)
    out["python start + import of the worker module (per spawned process)"] = \
        time.perf_counter() - t0
    p = presets.load("paper")
    sims = []
    t0 = time.perf_counter()
    for _ in range(20):
        sims.append(Simulation(p))
    out["Simulation set-up incl. OSQP (per run)"] = (time.perf_counter() - t0) / 20
    result = run(p)
    t0 = time.perf_counter()
    for _ in range(20):
        metrics.compute(result)
    out["metrics.compute (per run)"] = (time.perf_counter() - t0) / 20
    out["closed loop alone (per run, wall_s)"] = result.wall_s
    from clmpc_app.sweep import store, summary

    row = {"run": 0, "status": "ok", "error": None, "switch.eps_tol": 0.03,
           **metrics.compute(result)}
    import pyarrow.parquet as pq

    t0 = time.perf_counter()
    for _ in range(20):
        buf = io.BytesIO()
        pq.write_table(store.rows_table(["switch.eps_tol"], [row] * 5), buf)
    out["parquet part of 5 rows (per batch, no fsync)"] = (time.perf_counter() - t0) / 20
    start = p.as_dict()
    t0 = time.perf_counter()
    backend = LocalBackend(2, start)
    from clmpc_app.sweep.backends import Batch

    backend.submit(Batch([(0, {"sim.duration": 0.01})]))
    while not backend.wait(0.01):
        pass
    out["local pool start to first result (fork, 2 workers)"] = time.perf_counter() - t0
    backend.close()
    folder = tmp / "summary-probe"
    timed_sweep(sweep_text(12, 5.0), folder, lambda s: LocalBackend(2, s))
    t0 = time.perf_counter()
    summary.write(folder)
    out["summary (tables, 2 PNGs, index.html)"] = time.perf_counter() - t0
    return out


def compiled_figures(args: argparse.Namespace) -> None:
    import compiled_core

    why = compiled_core.unavailable()
    if why:
        print(f"\nmypyc-compiled build not timed: {why}")
        return
    with tempfile.TemporaryDirectory() as tmp:
        target = compiled_core.build(Path(tmp) / "compiled")
        env = {**os.environ, "PYTHONPATH": str(target)}
        cmd = [sys.executable, __file__, "--runs", str(args.runs), "--duration",
               str(args.duration), "--no-dask", "--json"]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True,
                              cwd=tmp)
        figs = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"\nmypyc-compiled core ({figs['module']}):")
    print(f"  bare run + metrics      {figs['bare']:.3f} s/run")
    print(f"  2 local workers         {figs['rate2']:.2f} runs/s")
    print(f"  200 x 60 s on 2 cores   {200 / figs['rate2']:.1f} s (projected)")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--no-dask", action="store_true")
    ap.add_argument("--target", action="store_true", help="also run the 200 x 60 s sweep")
    ap.add_argument("--compiled", action="store_true", help="also time the compiled core")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    text = sweep_text(args.runs, args.duration)
    n = args.runs
    with tempfile.TemporaryDirectory() as tmp_:
        tmp = Path(tmp_)
        per_run, per_run_cpu = bare(text, min(n, 30))
        w1, c1 = timed_sweep(text, tmp / "w1", lambda s: LocalBackend(1, s))
        w2, c2 = timed_sweep(text, tmp / "w2", lambda s: LocalBackend(2, s))
        if args.json:
            import clmpc_app.core.closed_loop as cl

            print(json.dumps({"bare": per_run, "bare_cpu": per_run_cpu, "rate1": n / w1,
                              "rate2": n / w2, "cpu1": c1, "module": Path(cl.__file__).name}))
            return
        dask = None if args.no_dask else dask_sweep(text, tmp / "dask")
        parts = breakdown(text, tmp)
        target = None
        if args.target:
            big = sweep_text(200, 60.0)
            target = timed_sweep(big, tmp / "target", lambda s: LocalBackend(2, s))[0]
    load = os.getloadavg()[0]
    print(f"paper sweep, {n} runs of {args.duration:g} s, {os.cpu_count()} cores "
          f"(load average {load:.2f} at the end)")
    print(f"{'':28}{'wall s':>9}{'runs/s':>9}{'CPU ms/run':>12}")
    print(f"{'bare run + metrics, 1 core':28}{per_run * n:9.2f}{1 / per_run:9.2f}"
          f"{per_run_cpu * 1e3:12.1f}")
    print(f"{'1 local worker':28}{w1:9.2f}{n / w1:9.2f}{c1 * 1e3:12.1f}")
    print(f"{'2 local workers':28}{w2:9.2f}{n / w2:9.2f}{c2 * 1e3:12.1f}")
    if dask is not None:
        print(f"{'Dask LocalCluster, 2 workers':28}{dask[0]:9.2f}{n / dask[0]:9.2f}"
              f"{dask[1] * 1e3:12.1f}   (cluster start {dask[2]:.1f} s, not counted)")
    overhead = w1 / (per_run * n) - 1
    print(f"\noverhead per run, 1 worker over bare: {100 * overhead:+.1f} % wall "
          f"({(w1 / n - per_run) * 1e3:+.1f} ms/run), {100 * (c1 / per_run_cpu - 1):+.1f} % "
          "CPU (client + worker; robust to other load)")
    print(f"2-worker speedup over 1: {w1 / w2:.2f}x")
    if dask is not None:
        print(f"Dask 2 workers over local 2: {w2 / dask[0]:.2f}x the local rate")
    print(f"64-core cluster at the measured per-core rate: {n / w1 * 64 * 3600:,.0f} runs/hour")
    print(f"200 paper runs of 60 s on 2 cores: {200 / (n / w2) * 60 / args.duration:.1f} s "
          "projected" + (f", {target:.1f} s measured" if target is not None else ""))
    print("\nwhere the time goes:")
    for what, s in parts.items():
        print(f"  {what:64}{s * 1e3:9.1f} ms")
    if args.compiled:
        compiled_figures(args)


if __name__ == "__main__":
    main()
