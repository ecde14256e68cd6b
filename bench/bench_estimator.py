"""Benchmark 6: the derivative estimators under measurement noise (docs/estimators.md).

Usage: ``python bench/bench_estimator.py [--seeds N] [--jobs J] [--only-targets]``

For noise levels 0, 1, 2 and 4 times the ``noisy`` preset's (σ_φ = 0.05°, σ_p = 0.2 deg/s) and
each estimator (``adaptive.derivative`` with its settings), the paper preset is run closed loop
with noise seeds 0 … N−1 (N = 12 by default) and reports, as the median and, in brackets, the
range (min–max) over the seeds:

- ``Δ̂ err stored``: RMS of Δ̂_j − Δ(x_j) over the points the history stack stored (the data
  the adaptive law learns from), rad/s²; ``Δ̂ err all``: the same over every estimated sample;
- ``floor``: the switch residual's floor, the median window RMS of Wᵀφ(x̂_j) − Δ̂_j over the
  MPC-eligible samples (window full, excitation gate passed, stack at full rank), rad/s²;
  ``floor ≥30 s``: the median window RMS over t ≥ 30 s (the issue's target figure);
- ``switch``: the first switch to MPC (median and range over the seeds that switched, and how
  many did);
- ``‖W − W*‖``: at the end of the run.

The noise-free runs draw nothing: one run each. The row "kalman, σ = the sensor's" is the
Kalman smoother told the true noise (``adaptive.kalman_sigma_phi``/``_p`` = ``plant.noise``),
as a user would set it from the sensors' specifications.

Then the targets, each figure that depends on the noise draw again as median (range) over the
same seeds: at σ = 0.1°, 0.5 deg/s the default estimator's floor over t ≥ 30 s ≤ 0.04 rad/s²
(judged on the median; seed 0 is the paper preset's own) and its Δ̂ errors at least 2× below
the cubic Savitzky–Golay smoother's (the per-seed ratio's median); the ``noisy`` preset
switches with ε_tol = 0.03 and holds the roll-rate bound (its own seed 7, and on every one of
the seeds); the noise-free paper run reaches full rank at about 6 s and switches in 20–35 s.

The runs are independent and go to ``--jobs`` worker processes (default: the machine's cores).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # this checkout's sources, not an install

from clmpc_app.analysis import metrics  # noqa: E402
from clmpc_app.config import presets  # noqa: E402
from clmpc_app.core.closed_loop import Simulation, run  # noqa: E402
from clmpc_app.core.params import Params  # noqa: E402
from clmpc_app.core.plant import uncertainty  # noqa: E402

#: The Kalman smoother told the true sensor noise (kalman_sigma_* = plant.noise; not at 0×).
MATCHED = "kalman, σ = the sensor's"
#: The estimators compared; the first is the estimator before the Kalman smoother existed.
ESTIMATORS: dict[str, dict[str, object]] = {
    "smoother (cubic SG, ±10)": {"adaptive.derivative": "smoother"},
    "smoother (slope, ±10)": {"adaptive.derivative": "smoother", "adaptive.smoother_order": 1},
    "kalman, no input gain": {"adaptive.derivative": "kalman",
                              "adaptive.kalman_input_gain": False},
    "kalman": {"adaptive.derivative": "kalman"},
    MATCHED: {"adaptive.derivative": "kalman"},
    "exact": {"adaptive.derivative": "exact"},
}
LEVELS = (0, 1, 2, 4)


def measure(params: Params) -> dict[str, float | None]:
    """One instrumented closed-loop run: the figures of the table."""
    sim = Simulation(params)
    est, stack, plant = sim.estimator, sim.stack, sim.plant
    truth: list[float] = []                 # Δ(x_k) of every sample k
    last: list[float] = [math.nan]          # Δ(x_j) of the sample the estimator just gave
    err_all: list[float] = []
    err_stored: list[float] = []
    push, offer = est.push, stack.offer

    def push_traced(phi_m, p_m, y, w, tr):
        truth.append(uncertainty(plant.phi, plant.p, plant.settings.w_true))
        out = push(phi_m, p_m, y, w, tr)
        if out is not None:
            last[0] = truth[len(truth) - 1 - est.lag]
            err_all.append(out[0] - last[0])
        return out

    def offer_traced(z, dhat):
        stored = offer(z, dhat)
        if stored:
            err_stored.append(dhat - last[0])
        return stored

    est.push = push_traced
    stack.offer = offer_traced
    residual, eligible, times = [], [], []
    switch = None
    full_rank = None
    while not sim.done:
        rec = sim.step()
        residual.append(rec.residual)
        times.append(rec.t)
        eligible.append(sim.supervisor.excited and stack.full_rank)
        if full_rank is None and rec.rank >= 6:
            full_rank = rec.t
        if switch is None and any(e.kind == "switch_to_mpc" for e in rec.events):
            switch = rec.t
    res, t, ok = np.array(residual), np.array(times), np.array(eligible)
    w_err = float(np.linalg.norm(np.subtract(rec.W, rec.W_true)))
    return {
        "err_stored": _rms(err_stored), "err_all": _rms(err_all),
        "floor": float(np.nanmedian(res[ok])) if ok.any() else None,
        "floor30": float(np.nanmedian(res[t >= 30.0])),
        "switch": switch, "full_rank": full_rank, "w_err": w_err,
    }


def _rms(x: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x else math.nan


def spread(values: Sequence[float | None]) -> tuple[float, float, float, int] | None:
    """(median, min, max, count) of the finite values, or None if there are none."""
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return None
    return statistics.median(vals), min(vals), max(vals), len(vals)


def fmt_spread(values: Sequence[float | None], digits: int = 3) -> str:
    """``median (min–max)`` over the seeds; one value alone (or all equal) as itself."""
    s = spread(values)
    if s is None:
        return "—"
    med, lo, hi, _ = s
    if f"{lo:.{digits}f}" == f"{hi:.{digits}f}":
        return f"{med:.{digits}f}"
    return f"{med:.{digits}f} ({lo:.{digits}f}–{hi:.{digits}f})"


def fmt_switch(values: Sequence[float | None]) -> str:
    """The first switch over the seeds that switched, and how many did."""
    sw = [v for v in values if v is not None]
    if not sw:
        return f"— (0/{len(values)})"
    if len(sw) == 1 or min(sw) == max(sw):
        return f"{statistics.median(sw):.1f} ({len(sw)}/{len(values)})"
    return (f"{statistics.median(sw):.1f} ({min(sw):.1f}–{max(sw):.1f}; "
            f"{len(sw)}/{len(values)})")


def measure_all(params: Sequence[Params], jobs: int) -> list[dict[str, float | None]]:
    """:func:`measure` of every run, in ``jobs`` processes (in order)."""
    if jobs <= 1 or len(params) <= 1:
        return [measure(p) for p in params]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(measure, params, chunksize=1))


def table(seeds: int, jobs: int) -> dict[tuple[str, int], list[dict[str, float | None]]]:
    base = presets.load("paper")
    noisy = presets.load("noisy")["plant.noise"]
    cells: list[tuple[str, int]] = []
    runs: list[Params] = []
    for level in LEVELS:
        noise = (noisy[0] * level, noisy[1] * level)
        for name, over in ESTIMATORS.items():
            if name == MATCHED:
                if not level:
                    continue
                over = {**over, "adaptive.kalman_sigma_phi": noise[0],
                        "adaptive.kalman_sigma_p": noise[1]}
            for seed in range(seeds if level else 1):  # noise-free: nothing is drawn
                cells.append((name, level))
                runs.append(base.replace({**over, "plant.noise": noise, "sim.seed": seed}))
    out: dict[tuple[str, int], list[dict[str, float | None]]] = {}
    for cell, result in zip(cells, measure_all(runs, jobs), strict=True):
        out.setdefault(cell, []).append(result)
    return out


def print_table(results, seeds: int, default: str) -> None:
    noisy = presets.load("noisy")["plant.noise"]
    print(f"paper preset, closed loop; median (min–max) over noise seeds 0–{seeds - 1} "
          "(noise-free: one run)")
    print("| noise σ_φ, σ_p | estimator | Δ̂ err stored | Δ̂ err all | floor | floor ≥30 s "
          "| switch [s] | ‖W − W*‖ end |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for level in LEVELS:
        for name in ESTIMATORS:
            if (name, level) not in results:
                continue
            runs = results[(name, level)]
            label = f"**{name}**" if name == default else name
            noise = f"{level}×: {noisy[0] * level:g}°, {noisy[1] * level:g}°/s"
            cols = [fmt_spread([r[k] for r in runs]) for k in
                    ("err_stored", "err_all", "floor", "floor30")]
            print(f"| {noise} | {label} | {' | '.join(cols)} "
                  f"| {fmt_switch([r['switch'] for r in runs])} "
                  f"| {fmt_spread([r['w_err'] for r in runs], 2)} |")


def default_name() -> str:
    """The row whose settings are the spec's defaults."""
    for name, over in ESTIMATORS.items():
        if name != MATCHED and Params().replace(over) == Params():
            return name
    return Params()["adaptive.derivative"]


def targets(seeds: int, jobs: int) -> list[tuple[str, bool, str]]:
    """(what, met, figures) for each target of the issue; figures that depend on the noise
    draw are given as median (min–max) over noise seeds 0 … seeds−1."""
    checks = []
    over = f"over seeds 0–{seeds - 1}"
    paper = presets.load("paper")
    two_x = {"plant.noise": (0.1, 0.5)}   # the "twice the noisy preset"
    old_est = ESTIMATORS["smoother (cubic SG, ±10)"]
    runs = [paper.replace({**two_x, "sim.seed": s}) for s in range(seeds)]
    runs += [paper.replace({**two_x, **old_est, "sim.seed": s}) for s in range(seeds)]
    noisy = presets.load("noisy")
    noisy_runs = [noisy, *(noisy.replace({"sim.seed": s}) for s in range(seeds))]
    measured = measure_all(runs, jobs)
    now, old = measured[:seeds], measured[seeds:]
    floor = [r["floor30"] for r in now]
    med = spread(floor)
    below = sum(1 for f in floor if f is not None and f <= 0.04)
    checks.append((f"σ = (0.1°, 0.5°/s): default estimator's floor over t ≥ 30 s ≤ 0.04 rad/s² "
                   f"(median {over})",
                   med is not None and med[0] <= 0.04,
                   f"median {fmt_spread(floor, 4)} {over}, ≤ 0.04 on {below}/{seeds} seeds, "
                   f"seed 0 (the paper preset's) {_one(floor[0])}; cubic SG smoother "
                   f"{fmt_spread([r['floor30'] for r in old], 4)}; first switch [s] "
                   f"{fmt_switch([r['switch'] for r in now])}"))
    for key, what in (("err_stored", "stored points"), ("err_all", "all samples")):
        ratio = [o[key] / n[key] for o, n in zip(old, now, strict=True)
                 if n[key] and o[key] is not None]
        rmed = spread(ratio)
        checks.append((f"σ = (0.1°, 0.5°/s): Δ̂ error at {what} ≥ 2× below the cubic SG smoother "
                       f"(median ratio {over})",
                       rmed is not None and rmed[0] >= 2.0,
                       f"{fmt_spread([r[key] for r in now], 4)} vs "
                       f"{fmt_spread([r[key] for r in old], 4)}; ratio "
                       f"{fmt_spread(ratio, 1)}×, ≥ 2× on "
                       f"{sum(1 for r in ratio if r >= 2.0)}/{len(ratio)} seeds"))
    ms = _metrics_all(noisy_runs, jobs)
    own, drawn = ms[0], ms[1:]
    first = [m["switch_times"][0] if m["switch_times"] else None for m in drawn]
    switched = sum(1 for f in first if f is not None)
    checks.append((f"noisy preset switches with eps_tol = 0.03 (its seed {noisy['sim.seed']} "
                   f"and every seed 0–{seeds - 1})",
                   bool(own["switch_times"]) and switched == seeds
                   and noisy["switch.eps_tol"] == 0.03,
                   f"eps_tol {noisy['switch.eps_tol']:g}; seed {noisy['sim.seed']}: switch at "
                   f"{own['switch_times']}; {over}: {switched}/{seeds} switched, first switch "
                   f"{fmt_spread(first, 2)} s"))
    excess = [m["p_excess_max"] for m in drawn]
    checks.append((f"noisy preset holds the roll-rate bound (excess ≤ 0.5 deg/s; its seed and "
                   f"every seed 0–{seeds - 1})",
                   own["p_excess_max"] <= 0.5 and all(e <= 0.5 for e in excess),
                   f"seed {noisy['sim.seed']}: max |p| {own['max_abs_p']:.1f} deg/s; {over}: max "
                   f"|p| {fmt_spread([m['max_abs_p'] for m in drawn], 1)} deg/s, excess "
                   f"{fmt_spread(excess, 2)} deg/s; p_max {noisy['limits.p_max']:g}"))
    m = metrics.compute(run(paper))
    sw = m["switch_times"]
    checks.append(("noise-free paper (nothing drawn): full rank about 6 s, switch in 20–35 s",
                   m["t_full_rank"] is not None and 4.0 <= m["t_full_rank"] <= 9.0
                   and len(sw) >= 1 and 20.0 <= sw[0] <= 35.0,
                   f"full rank {m['t_full_rank']} s, switch {sw}"))
    return checks


def _one(x: float | None) -> str:
    return "—" if x is None else f"{x:.4f}"


def _metrics(params: Params) -> dict:
    return metrics.compute(run(params))


def _metrics_all(params: Sequence[Params], jobs: int) -> list[dict]:
    if jobs <= 1:
        return [_metrics(p) for p in params]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(_metrics, params, chunksize=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=12,
                    help="noise seeds 0 … N−1 per noisy cell and target (default 12)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="worker processes (default: the machine's cores)")
    ap.add_argument("--only-targets", action="store_true")
    args = ap.parse_args()
    seeds, jobs = max(1, args.seeds), max(1, args.jobs)
    t0 = time.perf_counter()
    default = default_name()
    if not args.only_targets:
        print_table(table(seeds, jobs), seeds, default)
        print()
    print(f"targets (default estimator: {default}; median (min–max) over noise seeds "
          f"0–{seeds - 1}):")
    for what, met, figures in targets(seeds, jobs):
        print(f"  [{'met' if met else 'MISSED'}] {what}: {figures}")
    print(f"\n({time.perf_counter() - t0:.0f} s, {jobs} processes)")


if __name__ == "__main__":
    main()
