"""Benchmark 6: the derivative estimators under measurement noise (docs/estimators.md).

Usage: ``python bench/bench_estimator.py [--seeds N] [--only-targets]``

For noise levels 0, 1, 2 and 4 times the ``noisy`` preset's (σ_φ = 0.05°, σ_p = 0.2 deg/s) and
each estimator (``adaptive.derivative`` with its settings), the paper preset is run closed loop
with noise seeds 0 … N−1 and reports, as the median over the seeds:

- ``Δ̂ err stored``: RMS of Δ̂_j − Δ(x_j) over the points the history stack stored (the data
  the adaptive law learns from), rad/s²; ``Δ̂ err all``: the same over every estimated sample;
- ``floor``: the switch residual's floor, the median window RMS of Wᵀφ(x̂_j) − Δ̂_j over the
  MPC-eligible samples (window full, excitation gate passed, stack at full rank), rad/s²;
  ``floor ≥30 s``: the median window RMS over t ≥ 30 s (the issue's target figure);
- ``switch``: the first switch to MPC (median of the seeds that switched, and how many did);
- ``‖W − W*‖``: at the end of the run.

The row "kalman, σ = the sensor's" is the Kalman smoother told the true noise
(``adaptive.kalman_sigma_phi``/``_p`` = ``plant.noise``), as a user would set it from the
sensors' specifications.

Then the targets: at 2× noise (the paper preset's own seed 0) the default estimator's floor over
t ≥ 30 s ≤ 0.04 rad/s² and its Δ̂ errors at least 2× below the cubic Savitzky–Golay smoother's;
the ``noisy`` preset switches with ε_tol = 0.03 and holds the roll-rate bound; the noise-free
paper run reaches full rank at about 6 s and switches in 20–35 s.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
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


def _median(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    return statistics.median(vals) if vals else None


def table(seeds: int) -> dict[tuple[str, int], list[dict[str, float | None]]]:
    base = presets.load("paper")
    noisy = presets.load("noisy")["plant.noise"]
    out = {}
    for level in LEVELS:
        noise = (noisy[0] * level, noisy[1] * level)
        for name, over in ESTIMATORS.items():
            if name == MATCHED:
                if not level:
                    continue
                over = {**over, "adaptive.kalman_sigma_phi": noise[0],
                        "adaptive.kalman_sigma_p": noise[1]}
            runs = []
            for seed in range(seeds if level else 1):
                runs.append(measure(base.replace({**over, "plant.noise": noise,
                                                  "sim.seed": seed})))
            out[(name, level)] = runs
    return out


def _fmt(x: float | None, digits: int = 3) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def print_table(results, seeds: int, default: str) -> None:
    noisy = presets.load("noisy")["plant.noise"]
    print(f"paper preset, closed loop; median over seeds 0…{seeds - 1} (noise-free: one run)")
    print("| noise σ_φ, σ_p | estimator | Δ̂ err stored | Δ̂ err all | floor | floor ≥30 s "
          "| switch [s] | ‖W − W*‖ end |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for level in LEVELS:
        for name in ESTIMATORS:
            if (name, level) not in results:
                continue
            runs = results[(name, level)]
            sw = [r["switch"] for r in runs if r["switch"] is not None]
            switch = f"{statistics.median(sw):.1f} ({len(sw)}/{len(runs)})" if sw else \
                f"— (0/{len(runs)})"
            label = f"**{name}**" if name == default else name
            noise = f"{level}×: {noisy[0] * level:g}°, {noisy[1] * level:g}°/s"
            print(f"| {noise} | {label} | {_fmt(_median([r['err_stored'] for r in runs]))} "
                  f"| {_fmt(_median([r['err_all'] for r in runs]))} "
                  f"| {_fmt(_median([r['floor'] for r in runs]))} "
                  f"| {_fmt(_median([r['floor30'] for r in runs]))} | {switch} "
                  f"| {_fmt(_median([r['w_err'] for r in runs]), 2)} |")


def default_name() -> str:
    """The row whose settings are the spec's defaults."""
    for name, over in ESTIMATORS.items():
        if name != MATCHED and Params().replace(over) == Params():
            return name
    return Params()["adaptive.derivative"]


def targets() -> list[tuple[str, bool, str]]:
    """(what, met, figures) for each target of the issue."""
    checks = []
    paper = presets.load("paper")
    two_x = {"plant.noise": (0.1, 0.5)}   # the "twice the noisy preset"
    now = measure(paper.replace(two_x))
    old = measure(paper.replace({**two_x, **ESTIMATORS["smoother (cubic SG, ±10)"]}))
    checks.append(("σ = (0.1°, 0.5°/s): default estimator's floor over t ≥ 30 s ≤ 0.04 rad/s²",
                   now["floor30"] <= 0.04,
                   f"{now['floor30']:.4f} (cubic SG smoother: {old['floor30']:.4f})"))
    for key, what in (("err_stored", "stored points"), ("err_all", "all samples")):
        ratio = old[key] / now[key]
        checks.append((f"σ = (0.1°, 0.5°/s): Δ̂ error at {what} ≥ 2× below the cubic SG smoother",
                       ratio >= 2.0, f"{now[key]:.4f} vs {old[key]:.4f} ({ratio:.1f}×)"))
    noisy = presets.load("noisy")
    m = metrics.compute(run(noisy))
    sw = m["switch_times"]
    checks.append(("noisy preset switches with eps_tol = 0.03",
                   bool(sw) and noisy["switch.eps_tol"] == 0.03,
                   f"eps_tol {noisy['switch.eps_tol']:g}, switch at {sw}"))
    checks.append(("noisy preset holds the roll-rate bound",
                   m["p_excess_max"] <= 0.5,
                   f"max |p| {m['max_abs_p']:.1f} deg/s, p_max {noisy['limits.p_max']:g}"))
    m = metrics.compute(run(paper))
    sw = m["switch_times"]
    checks.append(("noise-free paper: full rank about 6 s, switch in 20–35 s",
                   m["t_full_rank"] is not None and 4.0 <= m["t_full_rank"] <= 9.0
                   and len(sw) >= 1 and 20.0 <= sw[0] <= 35.0,
                   f"full rank {m['t_full_rank']} s, switch {sw}"))
    return checks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="noise seeds per cell (default 3)")
    ap.add_argument("--only-targets", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    default = default_name()
    if not args.only_targets:
        print_table(table(max(1, args.seeds)), max(1, args.seeds), default)
        print()
    print(f"targets (default estimator: {default}):")
    for what, met, figures in targets():
        print(f"  [{'met' if met else 'MISSED'}] {what}: {figures}")
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
