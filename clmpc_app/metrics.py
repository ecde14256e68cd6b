"""Metrics of a finished run (docs/contracts.md, "Metrics JSON")."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .core.closed_loop import RunResult
from .core.plant import N_BASIS


def _f(x: float | np.floating | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _rms(a: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(a * a))) if a.size else None


def compute(result: RunResult) -> dict[str, Any]:
    """Every key of the metrics contract; undefined values are None (JSON null)."""
    p = result.params
    c = result.columns
    t = c["t"]
    dt = p["sim.dt"]
    n = len(t)
    w = np.stack([c[f"W{i}"] for i in range(6)], axis=1)
    w_true = np.stack([c[f"Wtrue{i}"] for i in range(6)], axis=1)
    w_err = np.linalg.norm(w - w_true, axis=1)
    events = result.trace.events
    switch_times = [e.t for e in events if e.kind == "switch_to_mpc"]
    back_times = [e.t for e in events if e.kind == "switch_back"]
    full = np.flatnonzero(c["rank"] >= N_BASIS)
    err = c["phi"] - c["r"]
    mode = c["mode"]
    in_mpc = mode == 1
    p_max = p["limits.p_max"]
    p_excess = np.maximum(np.abs(c["p"]) - p_max, 0.0)
    d_excess = np.maximum.reduce([c["delta_cmd"] - p["limits.delta_max"],
                                  p["limits.delta_min"] - c["delta_cmd"], np.zeros(n)])
    qp = np.asarray(result.qp_us, dtype=float)
    out: dict[str, Any] = {
        "preset": p["name"],
        "controller": p["controller"],
        "duration_s": float(t[-1]) if n else 0.0,
        "steps": n,
        "diverged": bool(result.diverged),
        "interrupted": bool(result.interrupted),
        "t_full_rank": float(t[full[0]]) if full.size else None,
        "switch_times": switch_times,
        "switch_back_times": back_times,
        "w_err_at_switch": None,
        "w_err_final": _f(w_err[-1]) if n else None,
        "rms_cmd_pre": None,
        "rms_cmd_post": None,
        "rms_cmd": _rms(err),
        "frac_within_2deg_post": None,
        "max_abs_p": _f(np.abs(c["p"]).max()) if n else None,
        "p_excess_max": _f(p_excess.max()) if n else None,
        "p_excess_max_mpc": _f(p_excess[in_mpc].max()) if in_mpc.any() else None,
        "delta_excess_max_mpc": _f(d_excess[in_mpc].max()) if in_mpc.any() else None,
        "qp_solves": int(result.qp_solves),
        "qp_failures": int(result.qp_failures),
        "qp_us_p50": _f(np.percentile(qp, 50)) if qp.size else None,
        "qp_us_p99": _f(np.percentile(qp, 99)) if qp.size else None,
        "wall_s": float(result.wall_s),
        "realtime_factor": _f(t[-1] / result.wall_s) if n and result.wall_s > 0 else None,
        "dt": dt,
        "mpc_fraction": float(in_mpc.mean()) if n else 0.0,
    }
    if switch_times:
        i = int(round(switch_times[0] / dt))
        out["w_err_at_switch"] = _f(w_err[i])
        out["rms_cmd_pre"] = _rms(err[:i])
        out["rms_cmd_post"] = _rms(err[i:])
        out["frac_within_2deg_post"] = float(np.mean(np.abs(err[i:]) <= 2.0))
    return out
