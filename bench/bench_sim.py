"""Benchmark 1: the 60 s paper run — wall time, real-time factor, and where the time goes.

Usage: ``python bench/bench_sim.py [--repeats N] [--no-compiled] [--baseline REV]``

The wall time is the simulation loop alone (``Simulation.step``, as in the metrics' ``wall_s``;
recording off), best and median of N runs, for the sources of this checkout (pure Python) and,
unless ``--no-compiled`` or it cannot be built here, for the same sources compiled by mypyc
(``CLMPC_COMPILE=mypyc``, built into a temporary directory first). Both are timed in fresh
interpreters in the same invocation, so their ratio is meaningful on a noisy machine.
``--baseline REV`` adds the pure sources of a git revision (``git archive REV``, e.g. the commit
before a change) to the same alternation, so that a change's cost is measured in one run. The
breakdown comes from a separate instrumented run of the pure build in which each part is
wrapped by a timer, so its total is a little above the clean run's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tools")]  # this checkout's sources, not an install

import compiled_core  # noqa: E402

from clmpc_app.config import presets  # noqa: E402
from clmpc_app.core.closed_loop import Simulation  # noqa: E402

TIMING = """
import json, statistics, sys
import clmpc_app.core.closed_loop as simulation
from clmpc_app.config import presets
params = presets.load("paper")
def clean_run():
    sim = simulation.Simulation(params)
    while not sim.done:
        sim.step()
    return sim.wall_s
clean_run()  # warm caches and imports
walls = [clean_run() for _ in range(int(sys.argv[1]))]
print(json.dumps({"module": simulation.__file__, "walls": walls}))
"""


def instrumented_run(params) -> tuple[dict[str, float], float, float]:
    totals: dict[str, float] = defaultdict(float)

    def timed(name, fn):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                totals[name] += time.perf_counter() - t0
        return wrapper

    t0 = time.perf_counter()
    sim = Simulation(params)
    build = time.perf_counter() - t0
    try:
        sim.plant.advance = timed("plant (RK4)", sim.plant.advance)
        sim.control.law.step = timed("adaptive law (eq. 9/10/18)", sim.control.law.step)
        sim.stack.offer = timed("history stack", sim.stack.offer)
        sim.estimator.push = timed("derivative estimator", sim.estimator.push)
        sim.supervisor.push = timed("supervisor", sim.supervisor.push)
        sim.supervisor.decide = timed("supervisor", sim.supervisor.decide)
        mpc = sim.mpc
        solve = mpc.solve
        qp_us = 0.0

        def solve_timed(*args):
            nonlocal qp_us
            sol = solve(*args)
            qp_us += sol.solve_us
            return sol
        mpc.solve = timed("MPC (vectors + OSQP)", solve_timed)
        while not sim.done:
            sim.step()
    finally:
        pass
    totals["  of which OSQP update+solve"] = qp_us * 1e-6
    return totals, sim.wall_s, build


def timed_build(pythonpath: Path, repeats: int, compiled: bool) -> list[float]:
    """Clean-run wall times of the paper run in a fresh interpreter importing from there."""
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    proc = subprocess.run([sys.executable, "-c", TIMING, str(repeats)], capture_output=True,
                          text=True, env=env, cwd=tempfile.gettempdir(), check=True)
    out = json.loads(proc.stdout)
    module = Path(out["module"]).resolve()
    if (module.suffix in (".so", ".pyd")) != compiled or pythonpath.resolve() not in module.parents:
        raise RuntimeError(f"timed the wrong build: {out['module']}")
    return out["walls"]


def baseline_sources(rev: str, target: Path) -> Path:
    """The package sources of git revision ``rev``, unpacked into ``target``."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "clmpc_app", "presets"],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(target)], input=archive, check=True)
    return target


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-compiled", action="store_true", help="time the pure build only")
    ap.add_argument("--baseline", metavar="REV",
                    help="also time the pure sources of this git revision")
    args = ap.parse_args()
    params = presets.load("paper")
    duration = params["sim.duration"]
    samples = round(duration / params["sim.dt"]) + 1
    builds = [("pure Python", ROOT, False)]
    why = "--no-compiled" if args.no_compiled else compiled_core.unavailable()
    with tempfile.TemporaryDirectory() as tmp:
        if why is None:
            (Path(tmp) / "compiled").mkdir()
            builds.append(("mypyc-compiled", compiled_core.build(Path(tmp) / "compiled"), True))
        if args.baseline:
            (Path(tmp) / "baseline").mkdir()
            builds.append((f"pure, {args.baseline}"[:18],
                           baseline_sources(args.baseline, Path(tmp) / "baseline"), False))
        # alternate the builds so that load on a shared machine hits both alike
        walls: dict[str, list[float]] = {name: [] for name, _, _ in builds}
        for _ in range(2):
            for name, path, compiled in builds:
                walls[name] += timed_build(path, max(1, args.repeats // 2 + 1), compiled)
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}, "
          f"{os.cpu_count()} CPUs")
    print(f"paper run, {duration:g} s simulated, {samples} samples, recording off")
    print(f"{'build':18}{'best [s]':>10}{'median [s]':>12}{'x real time':>13}"
          f"{'us/sample':>11}{'vs pure':>9}")
    pure_best = min(walls["pure Python"])
    for name, _, _ in builds:
        best, med = min(walls[name]), statistics.median(walls[name])
        print(f"{name:18}{best:10.3f}{med:12.3f}{duration / best:13.0f}"
              f"{best / samples * 1e6:11.1f}{pure_best / best:8.2f}x")
    if why is not None:
        print(f"mypyc-compiled build not timed: {why}")
    if args.baseline:
        base = walls[builds[-1][0]]
        print(f"pure Python against {args.baseline}: "
              f"{pure_best / min(base):.2f}x the time (best), "
              f"{statistics.median(walls['pure Python']) / statistics.median(base):.2f}x "
              "(median)")
    totals, wall, build = instrumented_run(params)
    print(f"\nbreakdown of the pure build (instrumented run, loop {wall:.3f} s):")
    print(f"{'part':34}{'s':>10}{'share':>10}")
    shown = 0.0
    for name, sec in sorted(totals.items(), key=lambda kv: -kv[1]):
        if not name.startswith("  "):
            shown += sec
        print(f"{name:34}{sec:10.4f}{sec / wall:10.1%}")
    rest = wall - shown
    print(f"{'rest of the step (control, record)':34}{rest:10.4f}{rest / wall:10.1%}")
    print(f"{'MPC build + OSQP setup (once)':34}{build:10.4f}")
    print("recording: see bench/bench_recording.py")


if __name__ == "__main__":
    main()
