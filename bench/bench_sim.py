"""Benchmark 1: the 60 s paper run — wall time, real-time factor, and where the time goes.

Usage: ``python bench/bench_sim.py [--repeats N]``

The wall time is the simulation loop alone (``Simulation.step``, as in the metrics' ``wall_s``),
best and median of N runs. The breakdown comes from a separate instrumented run in which
each part is wrapped by a timer, so its total is a little above the clean run's.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections import defaultdict

import clmpc_app.simulation as simulation
from clmpc_app import presets
from clmpc_app.simulation import Simulation


def clean_run(params) -> float:
    sim = Simulation(params)
    while not sim.done:
        sim.step()
    return sim.wall_s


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
    original_rk4 = simulation.rk4_step
    simulation.rk4_step = timed("plant (RK4)", original_rk4)
    try:
        sim._learn = timed("learning law (eq. 9/10/18)", sim._learn)
        sim.stack.offer = timed("history stack", sim.stack.offer)
        sim.smoother.push = timed("derivative smoother", sim.smoother.push)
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
        mpc.solve = timed("MPC (vectors + OSQP + plan)", solve_timed)
        while not sim.done:
            sim.step()
    finally:
        simulation.rk4_step = original_rk4
    totals["  of which OSQP update+solve"] = qp_us * 1e-6
    return totals, sim.wall_s, build


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    params = presets.load("paper")
    clean_run(params)  # warm caches and imports
    walls = [clean_run(params) for _ in range(args.repeats)]
    best, med = min(walls), statistics.median(walls)
    duration = params["sim.duration"]
    print(f"machine: {platform.processor() or platform.machine()}, {platform.python_version()}")
    print(f"paper run, {duration:g} s simulated, {round(duration / params['sim.dt']) + 1} samples")
    print(f"{'':34}{'best':>10}{'median':>10}")
    print(f"{'simulation wall time [s]':34}{best:10.3f}{med:10.3f}")
    print(f"{'real-time factor':34}{duration / best:10.0f}{duration / med:10.0f}")
    print(f"{'per sample [us]':34}{best / 6001 * 1e6:10.1f}{med / 6001 * 1e6:10.1f}")
    totals, wall, build = instrumented_run(params)
    print(f"\nbreakdown (instrumented run, loop {wall:.3f} s):")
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
