"""Metrics of a run (docs/contracts.md, "Metrics JSON"), computed online.

:class:`Online` consumes the run's columns chunk by chunk (as a streaming
:class:`~clmpc_app.core.records.Trace` hands them out) and keeps only running sums, extrema and
the QP times, so a headless run never holds its samples; :func:`compute` feeds a finished
run's columns to it in one chunk. Both paths are the same code.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..core.closed_loop import RunResult
from ..core.params import Params
from ..core.records import Event, basis_length


def _f(x: float | np.floating | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _max(a: float | None, b: float) -> float:
    """Running maximum that, like ``ndarray.max``, propagates NaN."""
    return b if a is None or math.isnan(b) else (a if math.isnan(a) else max(a, b))


class _Sums:
    """Sum of squares and count of the tracking error over one span (pre, post, whole)."""

    __slots__ = ("n", "sq", "within")

    def __init__(self) -> None:
        self.n = 0
        self.sq = 0.0
        self.within = 0

    def add(self, err: np.ndarray) -> None:
        self.n += err.size
        self.sq += float(np.dot(err, err))
        self.within += int(np.count_nonzero(np.abs(err) <= 2.0))

    def rms(self) -> float | None:
        return _f(math.sqrt(self.sq / self.n)) if self.n else None


class Online:
    """Every key of the metrics contract from the run's columns, chunk by chunk.

    Parameters
    ----------
    params
        The run's parameters (limits for the excesses, ``sim.dt``).

    Call :meth:`add` with each chunk of columns (``{name: array}``, names of
    :func:`~clmpc_app.core.records.columns` of the plant's m)
    and the events of its samples, in order, then
    :meth:`finish` with the run's result.
    """

    def __init__(self, params: Params) -> None:
        self.params = params
        self._m = params.plant.m
        self._p_max = params["limits.p_max"]
        self._d_lo, self._d_hi = params["limits.delta_min"], params["limits.delta_max"]
        self.n = 0
        self._t_last = 0.0
        self._t_full: float | None = None
        self.switch_times: list[float] = []
        self.back_times: list[float] = []
        self._split: int | None = None          # sample index of the first switch to MPC
        self._w_err_split: float | None = None
        self._w_err_last: float | None = None
        self._all, self._pre, self._post = _Sums(), _Sums(), _Sums()
        self._max_abs_p: float | None = None
        self._p_ex: float | None = None
        self._p_ex_mpc: float | None = None
        self._d_ex_mpc: float | None = None
        self._mpc = 0
        self._qp = array("d")

    def add(self, c: Mapping[str, np.ndarray], events: Sequence[Event] = ()) -> None:
        """Consume the next ``len(c["t"])`` samples and the events attached to them."""
        t = c["t"]
        m = len(t)
        for e in events:
            if e.kind == "switch_to_mpc":
                self.switch_times.append(e.t)
                if self._split is None:
                    self._split = int(round(e.t / self.params["sim.dt"]))
            elif e.kind == "switch_back":
                self.back_times.append(e.t)
        if m == 0:
            return
        start = self.n
        n_w = basis_length(list(c)) or self._m     # an export knows its m, not its plant
        w = np.stack([c[f"W{i}"] for i in range(n_w)], axis=1)
        w_true = np.stack([c[f"Wtrue{i}"] for i in range(n_w)], axis=1)
        w_err = np.linalg.norm(w - w_true, axis=1)
        if self._t_full is None:
            full = np.flatnonzero(c["rank"] >= n_w)
            if full.size:
                self._t_full = float(t[full[0]])
        err = c["phi"] - c["r"]
        self._all.add(err)
        # Samples before the first switch go to "pre", from it on to "post".
        cut = m if self._split is None else min(max(self._split - start, 0), m)
        self._pre.add(err[:cut])
        self._post.add(err[cut:])
        if self._split is not None and start <= self._split < start + m:
            self._w_err_split = _f(w_err[self._split - start])
        in_mpc = c["mode"] == 1
        abs_p = np.abs(c["p"])
        p_excess = np.maximum(abs_p - self._p_max, 0.0)
        d_cmd = c["delta_cmd"]
        d_excess = np.maximum.reduce([d_cmd - self._d_hi, self._d_lo - d_cmd, np.zeros(m)])
        self._max_abs_p = _max(self._max_abs_p, float(abs_p.max()))
        self._p_ex = _max(self._p_ex, float(p_excess.max()))
        if in_mpc.any():
            self._p_ex_mpc = _max(self._p_ex_mpc, float(p_excess[in_mpc].max()))
            self._d_ex_mpc = _max(self._d_ex_mpc, float(d_excess[in_mpc].max()))
        self._mpc += int(np.count_nonzero(in_mpc))
        qp = c["qp_us"]
        self._qp.extend(qp[qp > 0.0].tolist())
        self._w_err_last = float(w_err[-1])
        self._t_last = float(t[-1])
        self.n += m

    def finish(self, result: RunResult) -> dict[str, Any]:
        """The metrics JSON object (undefined values None) of ``result``."""
        p = result.params
        n = self.n
        qp = np.frombuffer(self._qp, dtype=np.float64) if len(self._qp) else np.zeros(0)
        out: dict[str, Any] = {
            "preset": p["name"],
            "controller": p["controller"],
            "duration_s": self._t_last if n else 0.0,
            "steps": n,
            "diverged": bool(result.diverged),
            "interrupted": bool(result.interrupted),
            "t_full_rank": self._t_full,
            "switch_times": list(self.switch_times),
            "switch_back_times": list(self.back_times),
            "w_err_at_switch": None,
            "w_err_final": _f(self._w_err_last) if n else None,
            "rms_cmd_pre": None,
            "rms_cmd_post": None,
            "rms_cmd": self._all.rms(),
            "frac_within_2deg_post": None,
            "max_abs_p": _f(self._max_abs_p),
            "p_excess_max": _f(self._p_ex),
            "p_excess_max_mpc": _f(self._p_ex_mpc),
            "delta_excess_max_mpc": _f(self._d_ex_mpc),
            "qp_solves": int(result.qp_solves),
            "qp_failures": int(result.qp_failures),
            "qp_us_p50": _f(np.percentile(qp, 50)) if qp.size else None,
            "qp_us_p99": _f(np.percentile(qp, 99)) if qp.size else None,
            "wall_s": float(result.wall_s),
            "realtime_factor": _f(self._t_last / result.wall_s) if n and result.wall_s > 0
            else None,
            "dt": p["sim.dt"],
            "mpc_fraction": self._mpc / n if n else 0.0,
        }
        if self.switch_times:
            out["w_err_at_switch"] = self._w_err_split
            out["rms_cmd_pre"] = self._pre.rms()
            out["rms_cmd_post"] = self._post.rms()
            post = self._post
            out["frac_within_2deg_post"] = post.within / post.n if post.n else None
        return out


def compute(result: RunResult) -> dict[str, Any]:
    """Every key of the metrics contract of a run whose trace kept its columns."""
    online = Online(result.params)
    online.add(result.columns, result.trace.events)
    return online.finish(result)
