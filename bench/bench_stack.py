"""Benchmark 3b: cost per simulation step against the history-stack size (10 … 100).

Usage: ``python bench/bench_stack.py``

Runs the paper scenario with ``adaptive.stack_size`` from 10 to 100 and reports the loop's
time per sample and the time spent in ``HistoryStack.offer`` per sample.
"""

from __future__ import annotations

import time

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation


def run(size: int) -> tuple[float, float, int]:
    sim = Simulation(presets.load("paper").replace({"adaptive.stack_size": size}))
    offer = sim.stack.offer
    spent = 0.0

    def timed(x, d):
        nonlocal spent
        t0 = time.perf_counter()
        try:
            return offer(x, d)
        finally:
            spent += time.perf_counter() - t0
    sim.stack.offer = timed
    while not sim.done:
        sim.step()
    return sim.wall_s / sim.k * 1e6, spent / sim.k * 1e6, sim.stack.count


if __name__ == "__main__":
    print(f"{'stack size':>10}{'us/step':>10}{'stack us/step':>15}{'stored':>8}")
    for size in (10, 20, 40, 60, 80, 100):
        per_step, stack, stored = run(size)
        print(f"{size:10d}{per_step:10.1f}{stack:15.1f}{stored:8d}")
