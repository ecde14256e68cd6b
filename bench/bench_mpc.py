"""Benchmarks 2 and 3: MPC accuracy against an exact QP solver, and cost against the horizons.

Usage: ``python bench/bench_mpc.py``

Accuracy: every QP of the paper run (the states the closed loop actually visited) is solved
again by OSQP in a fresh workspace, as in the run, and exactly by daqp (a dense active-set
solver); the error of the applied ΔU₀ is reported relative to the input range of that step.
The exact solutions are computed first, so the timed loop runs OSQP alone, as the simulation
does (interleaving daqp evicted OSQP's working set and added ~5 µs to every solve).
Both solver coordinates of :class:`~clmpc_app.core.mpc.IncrementalMPC` are compared. Scaling: the
median cost of one update + solve against N_p (N_c = 10) and N_c (N_p = 60) on the same
states.
"""

from __future__ import annotations

import statistics
import time

import daqp
import numpy as np

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.mpc import IncrementalMPC, MPCSettings


def paper_qps() -> list[tuple]:
    sim = Simulation(presets.load("paper"))
    args = []
    while not sim.done:
        rec = sim.step()
        if rec.qp_us > 0:
            args.append(sim.mpc.last_args)
    return args


def exact(mpc: IncrementalMPC, a: tuple) -> np.ndarray:
    q, lo, hi = (v.copy() for v in mpc.qp_vectors(*a))
    z, _f, flag, _ = daqp.solve(mpc.hessian, q, mpc.constraints, np.minimum(hi, 1e30),
                                np.maximum(lo, -1e30))
    if flag != 1:
        raise RuntimeError(f"daqp failed with flag {flag}")
    return z


def accuracy(args: list[tuple]) -> None:
    a_m = np.array([[0.0, 1.0], [-4.0, -2.0]])
    b_m = np.array([[0.0], [4.0]])
    print(f"accuracy on the {len(args)} QPs of the paper run (error of ΔU₀ / input range)")
    print(f"{'coordinates':12}{'fail':>6}{'max err':>11}{'p99 err':>11}{'<=1e-4':>9}"
          f"{'p50 us':>9}{'mean us':>9}{'p99 us':>9}{'iter p50':>9}{'iter p90':>9}")
    reference = IncrementalMPC(a_m, b_m, MPCSettings())
    exact_du0 = [float(exact(reference, a)[0]) for a in args]  # first: the timed loop is OSQP alone
    for coords in ("input", "increment"):
        mpc = IncrementalMPC(a_m, b_m, MPCSettings(), coordinates=coords)
        sols = [mpc.solve(*a) for a in args]
        us = [sol.solve_us for sol in sols]
        its = [sol.iterations for sol in sols]
        fails = sum(not sol.ok for sol in sols)
        errs = [abs(float(sol.du[0]) - z0) / (a[4] - a[3])
                for sol, z0, a in zip(sols, exact_du0, args, strict=True) if sol.ok]
        e = np.array(errs)
        print(f"{coords:12}{fails:6d}{e.max():11.2e}{np.percentile(e, 99):11.2e}"
              f"{np.mean(e <= 1e-4):9.2%}{np.median(us):9.1f}{np.mean(us):9.1f}"
              f"{np.percentile(us, 99):9.1f}{np.median(its):9.0f}{np.percentile(its, 90):9.0f}")


def scaling(args: list[tuple]) -> None:
    a_m = np.array([[0.0, 1.0], [-4.0, -2.0]])
    b_m = np.array([[0.0], [4.0]])
    print("\ncost per MPC update + solve on the paper-run states [us]")
    print(f"{'N_p':>5}{'N_c':>5}{'median':>9}{'mean':>9}{'median/N_p':>12}")
    rows = [(n, 10) for n in (10, 20, 30, 50, 70, 100)] + [(60, n) for n in (2, 5, 10, 20, 40)]
    for np_, nc in rows:
        mpc = IncrementalMPC(a_m, b_m, MPCSettings(horizon=np_, control_horizon=nc))
        us = []
        for a in args:
            t0 = time.perf_counter()
            mpc.solve(*a)
            us.append((time.perf_counter() - t0) * 1e6)
        med = statistics.median(us)
        print(f"{np_:5d}{nc:5d}{med:9.1f}{statistics.fmean(us):9.1f}{med / np_:12.2f}")


if __name__ == "__main__":
    qps = paper_qps()
    accuracy(qps)
    scaling(qps)
