"""Benchmark: ``clmpc tune`` against a grid over the same box, and Optuna's overhead.

Usage: ``python bench/bench_tune.py [--trials 60] [--grid 5,5,4,2] [--seeds 3] [--workers 2]
[--duration 60]``

On the paper preset, ε_tol (``switch.eps_tol``, 0.005–0.2 log), Γ_W and Γ_Wb
(``adaptive.gamma_w``, ``adaptive.gamma_wb``, 1–20) and r_Δu (``mpc.r_du``, 1e-4–1 log) are
tuned for (first switch time ``switch_times[0]``, post-switch RMS(φ − r) ``rms_cmd_post``),
both the mean over the robustness set, under the roll-rate constraint
``p_excess_max_mpc <= 0.8`` (1 % of p_max), no divergence and a switch in every run. The
robustness set is 5 seeds, each with its own draw of W* × U(0.8, 1.2) elementwise.

- The tune: ``--trials`` trials (TPE, generations of 4) on ``--workers`` local workers, for
  each of ``--seeds`` sampler seeds: hypervolume, wall time, Optuna's time per trial (ask +
  tell on the in-memory study, and the SQLite writes on their thread) against the trial's
  simulation time (the runs' own wall time, summed).
- The grid (run first): the product of ``--grid`` points per key (log-spaced on log keys), 200 by
  default, every point on the same robustness set through the same backend, aggregated and
  checked by the same code.

Both hypervolumes use the same reference point (60 s, 30 deg): the run's end and a tracking
error far worse than any run that switches. Figures over the sampler seeds are the median and
the range.
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from clmpc_app.sweep.backends import LocalBackend
from clmpc_app.sweep.engine import StopFlag
from clmpc_app.tune import pareto, spec
from clmpc_app.tune.engine import run_rows, run_tune
from clmpc_app.tune.folder import TuneFolder
from clmpc_app.tune.results import collect
from clmpc_app.tune.study import Studies
from clmpc_app.tune.trials import feasible, summarize

REFERENCE = (60.0, 30.0)


def tune_text(trials: int, seed: int, duration: float) -> str:
    return f"""
name = "bench"
base = "paper"
seed = {seed}
trials = {trials}
batch = 4
sampler = "tpe"
constraints = ["p_excess_max_mpc <= 0.8", "switched"]

[set]
"sim.duration" = {duration}

[params]
"switch.eps_tol" = {{}}
"adaptive.gamma_w" = {{ low = 1.0, high = 20.0 }}
"adaptive.gamma_wb" = {{ low = 1.0, high = 20.0 }}
"mpc.r_du" = {{}}

[objectives]
"switch_times[0]" = {{ direction = "minimize", reference = {REFERENCE[0]} }}
"rms_cmd_post" = {{ direction = "minimize", reference = {REFERENCE[1]} }}

[robust]
seeds = 5
seed = 11
random = {{ "plant.W" = {{ dist = "scale", low = 0.8, high = 1.2 }} }}

[holdout]
points = 0
"""


def grid_points(tune: spec.Tune, counts: list[int]) -> list[dict[str, float]]:
    axes = []
    for (key, r), n in zip(tune.params.items(), counts, strict=True):
        assert r.low is not None and r.high is not None
        xs = np.geomspace(r.low, r.high, n) if r.log else np.linspace(r.low, r.high, n)
        axes.append([(key, float(x)) for x in xs])
    return [dict(p) for p in itertools.product(*axes)]


def grid_hypervolume(tune: spec.Tune, counts: list[int], workers: int) -> tuple[float, int,
                                                                                float]:
    points = grid_points(tune, counts)
    runs = tune.robust.runs
    items = [(j * len(runs) + r, {**v, **p}) for j, p in enumerate(points)
             for r, v in enumerate(runs)]
    backend = LocalBackend(workers, tune.start.as_dict())
    t0 = time.perf_counter()
    with StopFlag() as stop:
        try:
            rows = run_rows(backend, items, stop, print)
        finally:
            backend.close()
    wall = time.perf_counter() - t0
    front = []
    for j in range(len(points)):
        s = summarize(tune, [rows[j * len(runs) + r] for r in range(len(runs))])
        if feasible(s) and None not in s["values"]:
            front.append(pareto.as_minimum(tune.objectives, s["values"]))
    return pareto.hypervolume(front, REFERENCE), len(front), wall


def one_tune(text: str, workers: int, folder: Path) -> dict[str, float]:
    tune = spec.parse(text, source="bench.toml")
    out = run_tune(tune, folder, lambda start: LocalBackend(workers, start))
    opened = TuneFolder.open(folder, tune)
    try:
        results = collect(tune, Studies(tune, opened.url).stored)
    finally:
        opened.close()
    feas = sum(t.feasible for t in results.trials)
    return {"hv": results.hypervolume[-1], "wall": out.wall_s, "feasible": feas,
            "pareto": len(results.pareto), "optuna_ms": 1e3 * out.optuna_s / out.ran,
            "store_ms": 1e3 * out.store_s / out.ran, "sim_s": out.sim_s / out.ran}


def med_range(xs: list[float], fmt: str = "{:.4g}") -> str:
    return (f"{fmt.format(statistics.median(xs))} ({fmt.format(min(xs))} … "
            f"{fmt.format(max(xs))})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--grid", default="5,5,4,2")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=0, help="sampler seeds from this one")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    counts = [int(x) for x in args.grid.split(",")]
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    tune = spec.parse(tune_text(args.trials, 0, args.duration), source="bench.toml")
    hv_grid, n_front, wall_grid = grid_hypervolume(tune, counts, args.workers)
    print(f"grid {args.grid}: hypervolume {hv_grid:.4g} ({n_front} feasible), wall "
          f"{wall_grid:.1f} s", flush=True)
    stats = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            s = one_tune(tune_text(args.trials, seed, args.duration), args.workers,
                         Path(tmp) / f"t{seed}")
            stats.append(s)
            print(f"tune seed {seed}: hypervolume {s['hv']:.4g}, {s['feasible']} feasible, "
                  f"{s['pareto']} Pareto, wall {s['wall']:.1f} s; per trial: Optuna "
                  f"{s['optuna_ms']:.1f} ms + SQLite {s['store_ms']:.1f} ms (on its thread), "
                  f"simulation {s['sim_s']:.3f} s", flush=True)
    n_grid = int(np.prod(counts))
    hvs = [s["hv"] for s in stats]
    print(f"\ngrid {args.grid} = {n_grid} points x {len(tune.robust.runs)} runs: hypervolume "
          f"{hv_grid:.4g} ({n_front} feasible), wall {wall_grid:.1f} s")
    walls = med_range([s["wall"] for s in stats], "{:.1f}")
    print(f"tune {args.trials} trials x {len(tune.robust.runs)} runs, {args.seeds} sampler "
          f"seeds: hypervolume {med_range(hvs)}; wall {walls} s with {args.workers} workers")
    ratio = [100 * s["optuna_ms"] / (1e3 * s["sim_s"]) for s in stats]
    ratio_all = [100 * (s["optuna_ms"] + s["store_ms"]) / (1e3 * s["sim_s"]) for s in stats]
    print(f"Optuna per trial: {med_range([s['optuna_ms'] for s in stats], '{:.1f}')} ms = "
          f"{med_range(ratio, '{:.2f}')} % of the trial's simulation time "
          f"({med_range([s['sim_s'] for s in stats], '{:.3f}')} s); with the SQLite writes "
          f"{med_range(ratio_all, '{:.2f}')} %")
    ok_hv = min(hvs) >= hv_grid
    ok_over = max(ratio) < 5.0
    print(f"target hypervolume(tune) >= hypervolume(grid) on every seed: "
          f"{'met' if ok_hv else 'NOT met'}; Optuna < 5 %: {'met' if ok_over else 'NOT met'}")
    return 0 if ok_hv and ok_over else 1


if __name__ == "__main__":
    sys.exit(main())
