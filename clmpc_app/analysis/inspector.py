"""The history-stack inspector: the convergence rate the theory predicts next to the observed.

For the stored-data term of eq. (10) alone, Ẇ = −(Γ/p) Σ_j φ(x_j) φ(x_j)ᵀ (W − W*) (with exact
Δ̂_j), so ‖W − W*‖ decays at least at the rate

    predicted = Γ λ_min(Σ_j φ(x_j) φ(x_j)ᵀ) / p        (1/s; without the 1/p when
                                                         ``adaptive.stack_average`` is false)

with Γ = Γ_Wb in adaptive mode and Γ of eq. (18) in MPC mode. The observed rate is
−d/dt ln‖W − W*‖, the least-squares slope over a sliding window. When the observed rate falls
well below the predicted one, something other than the stack drives the weights (the
instantaneous term, noise in Δ̂); when the predicted rate is small, the stack is not rich
enough. Both are computed from :class:`~clmpc_app.core.records.StepRecord` s only, so the
dashboard, the recorder and scripts share them.
"""

from __future__ import annotations

import math
import operator
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ..core.records import MODE_MPC, StackView, StepRecord


def predicted_rate(view: StackView, params: Mapping[str, Any], mode: int) -> float:
    """Γ λ_min(Σ φ φᵀ) / p of the stack in ``view`` (0 below full rank), 1/s."""
    n = len(view.phi)
    if n == 0 or view.lambda_min <= 0.0:
        return 0.0
    gamma = params["mpc.gamma"] if mode == MODE_MPC else params["adaptive.gamma_wb"]
    average = params.get("adaptive.stack_average", True)
    return gamma * view.lambda_min / (n if average else 1)


class ObservedRate:
    """−d/dt ln‖W − W*‖ as the least-squares slope over the last ``window`` samples.

    O(1) per sample (amortized): running sums Σu, Σv, Σu², Σuv of u = t − t₀ and
    v = ln‖W − W*‖ − y₀ over the window, the evicted sample subtracted. The origin (t₀, y₀)
    is a sample of the window; every ``window`` samples it moves to the window's oldest
    sample and the sums are recomputed about it in one pass (so u stays within two window
    lengths, v within the window's own spread, and the rounding that adding and subtracting
    accumulate is cleared): the slope equals the direct least-squares fit to ~1e-12 relative
    however long the run (an hour at dt = 0.01 s, ``tests/analysis/test_inspector.py``).

    Parameters
    ----------
    window
        Number of samples in the fit (e.g. 1 s worth).
    """

    def __init__(self, window: int) -> None:
        if window < 2:
            raise ValueError(f"window must be at least 2 samples, got {window}")
        self.window = window
        self._t: deque[float] = deque()     # the window's samples, absolute t (s) and ln
        self._y: deque[float] = deque()
        self.reset()

    def reset(self) -> None:
        """Forget every sample (the next fit starts with the next one)."""
        self._t.clear()
        self._y.clear()
        self._t0 = self._y0 = 0.0           # origin of the sums
        self._age = 0                       # samples added since the origin was set
        self._su = self._sv = self._suu = self._suv = 0.0

    def __len__(self) -> int:
        return len(self._t)

    def push(self, t: float, w_err: float) -> float | None:
        """Add ‖W − W*‖ at time ``t`` (s); return the rate (1/s) once the window is full."""
        if not w_err > 0.0 or not math.isfinite(w_err):
            self.reset()              # ln undefined: start a new fit
            return None
        rate = self._fit([t], [math.log(w_err)])[0]
        return None if math.isnan(rate) else rate

    def push_many(self, t: Sequence[float] | np.ndarray, w_err: Sequence[float] | np.ndarray,
                  resets: Iterable[int] = ()) -> np.ndarray:
        """:meth:`push` for each sample in order; the rates (1/s), NaN where push gives None.

        Parameters
        ----------
        t, w_err
            Times (s) and ‖W − W*‖ of the samples.
        resets
            Indices of the samples before which the fit starts again (:meth:`reset`).
        """
        tt = np.asarray(t, dtype=np.float64)
        e = np.asarray(w_err, dtype=np.float64)
        ok = (e > 0.0) & np.isfinite(e)
        with np.errstate(divide="ignore", invalid="ignore"):
            y = np.log(np.where(ok, e, 1.0))
        n = len(e)
        out = np.full(n, np.nan)
        bad = np.flatnonzero(~ok).tolist()
        pos = 0
        for b in sorted({*bad, *(int(i) for i in resets if 0 <= i < n)}):
            if pos < b:
                out[pos:b] = self._fit_array(tt[pos:b], y[pos:b])
            self.reset()
            pos = b + 1 if not ok[b] else b
        if pos < n:
            out[pos:] = self._fit_array(tt[pos:], y[pos:])
        return out

    def _fit_array(self, t: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`_fit` on arrays, vectorized; equal to it up to rounding (~1e-13).

        The window's sums are differences of cumulative sums taken in blocks: the window
        that starts in block b (samples b·w … b·w + w − 1 of the window samples kept from
        before followed by ``t``) is summed over that block and the next one, relative to the
        block's first sample, so every sum stays as small as the running ones.
        """
        w, kept = self.window, len(self._t)
        tt = np.concatenate((np.fromiter(self._t, np.float64, kept), t))
        yy = np.concatenate((np.fromiter(self._y, np.float64, kept), y))
        total = len(tt)
        out = np.full(len(t), np.nan)
        ends = np.arange(max(kept, w - 1), total)     # samples that close a full window
        if ends.size:
            starts = ends - (w - 1)
            block = starts // w
            idx = np.minimum(np.arange(block[-1] + 1)[:, None] * w + np.arange(2 * w),
                             total - 1)
            u = tt[idx] - tt[idx[:, :1]]
            v = yy[idx] - yy[idx[:, :1]]
            lo = starts - block * w
            hi = lo + w

            def window_sum(a: np.ndarray) -> np.ndarray:
                c = np.cumsum(a, axis=1)
                c = np.concatenate((np.zeros((len(c), 1)), c), axis=1)
                return c[block, hi] - c[block, lo]

            su, sv, suu, suv = (window_sum(a) for a in (u, v, u * u, u * v))
            sxx = suu - su * su / w
            with np.errstate(divide="ignore", invalid="ignore"):
                rate = -(suv - su * sv / w) / sxx
            out[ends - kept] = np.where(sxx > 1e-12 * suu, rate, np.nan)
        self._t.clear()
        self._y.clear()
        self._t.extend(tt[-w:].tolist())
        self._y.extend(yy[-w:].tolist())
        self._rebase()
        return out

    def _fit(self, t: list[float], y: list[float]) -> list[float]:
        """Add the samples (t s, y = ln‖W − W*‖); the rate after each, NaN while unknown."""
        ts, ys, window = self._t, self._y, self.window
        t0, y0, age = self._t0, self._y0, self._age
        su, sv, suu, suv = self._su, self._sv, self._suu, self._suv
        out: list[float] = []
        nan = math.nan
        for ti, yi in zip(t, y, strict=True):
            if not ts:
                t0, y0, age = ti, yi, 0
            elif age >= window:
                self._rebase()
                t0, y0, age = self._t0, self._y0, 0
                su, sv, suu, suv = self._su, self._sv, self._suu, self._suv
            u, v = ti - t0, yi - y0
            ts.append(ti)
            ys.append(yi)
            su += u
            sv += v
            suu += u * u
            suv += u * v
            age += 1
            n = len(ts)
            if n > window:
                u0, v0 = ts.popleft() - t0, ys.popleft() - y0
                su -= u0
                sv -= v0
                suu -= u0 * u0
                suv -= u0 * v0
                n -= 1
            sxx = suu - su * su / n
            if n < window or not sxx > 1e-12 * suu:   # window filling, or no spread in t
                out.append(nan)
            else:
                out.append(-(suv - su * sv / n) / sxx)
        self._t0, self._y0, self._age = t0, y0, age
        self._su, self._sv, self._suu, self._suv = su, sv, suu, suv
        return out

    def _rebase(self) -> None:
        """Move the origin to the oldest sample of the window and recompute the sums about
        it (one pass, every ``window`` samples: amortized O(1); it also clears the rounding
        that adding and subtracting accumulates)."""
        t0, y0 = self._t[0], self._y[0]
        us = [a - t0 for a in self._t]
        vs = [b - y0 for b in self._y]
        self._su, self._sv = sum(us), sum(vs)
        self._suu = sum(map(operator.mul, us, us))
        self._suv = sum(map(operator.mul, us, vs))
        self._t0, self._y0, self._age = t0, y0, 0


def weight_error(W: np.ndarray, W_true: np.ndarray) -> np.ndarray:
    """‖W − W*‖ of each row of ``W`` and ``W_true`` (``(n, 6)``, native units)."""
    d = np.asarray(W, dtype=np.float64) - np.asarray(W_true, dtype=np.float64)
    return np.sqrt(np.einsum("ij,ij->i", d, d))


class RateTracker:
    """Predicted and observed rates, one pair per record.

    :meth:`push` takes one record (the dashboard), :meth:`push_many` a batch (the recorder);
    both give the same values and may be mixed.

    Parameters
    ----------
    params
        The run's parameters (Γ values, ``sim.dt``, ``adaptive.stack_average``).
    window_s
        Length of the observed-rate fit, s.
    """

    def __init__(self, params: Mapping[str, Any], window_s: float = 1.0) -> None:
        self.params = params
        self.observed = ObservedRate(max(2, int(round(window_s / params["sim.dt"]))))
        self.view: StackView | None = None
        self.predicted = 0.0
        self._mode = -1

    def set_params(self, params: Mapping[str, Any]) -> None:
        """Live parameter change (Γ, ``adaptive.stack_average``): the predicted rate follows
        from the next record on."""
        self.params = params
        self._mode = -1

    def _update(self, rec: StepRecord) -> None:
        if rec.stack is not None:
            self.view = rec.stack
        if rec.stack is not None or rec.mode != self._mode:
            self._mode = rec.mode
            self.predicted = (predicted_rate(self.view, self.params, rec.mode)
                              if self.view is not None else 0.0)

    def push(self, rec: StepRecord) -> tuple[float, float | None]:
        """(predicted, observed) after ``rec``; observed is None while its window fills."""
        self._update(rec)
        err = math.sqrt(sum((a - b) ** 2 for a, b in zip(rec.W, rec.W_true, strict=True)))
        if any(e.kind == "plant_change" for e in rec.events):
            self.observed.reset()
        return self.predicted, self.observed.push(rec.t, err)

    def push_many(self, records: Sequence[StepRecord], t: np.ndarray | None = None,
                  w_err: np.ndarray | None = None, mode: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`push` for each of ``records``: predicted and observed rates (1/s), NaN
        where observed is None.

        Parameters
        ----------
        records
            Consecutive records.
        t, w_err, mode
            Their times (s), ‖W − W*‖ (:func:`weight_error`) and modes, if already at hand.
        """
        n = len(records)
        if w_err is None:
            w_err = weight_error(np.array([r.W for r in records]).reshape(n, -1),
                                 np.array([r.W_true for r in records]).reshape(n, -1))
        if mode is None:
            mode = np.fromiter((r.mode for r in records), dtype=np.float64, count=n)
        switched = np.flatnonzero(np.diff(mode, prepend=self._mode)).tolist()
        marked = [i for i, r in enumerate(records) if r.stack is not None or r.events]
        predicted = np.empty(n)
        resets: list[int] = []
        start = 0
        for i in sorted({*switched, *marked}):
            rec = records[i]
            if rec.events and any(e.kind == "plant_change" for e in rec.events):
                resets.append(i)
            if rec.stack is not None or rec.mode != self._mode:
                predicted[start:i] = self.predicted
                self._update(rec)
                start = i
        predicted[start:] = self.predicted
        if t is None:
            t = np.fromiter((r.t for r in records), dtype=np.float64, count=n)
        observed = self.observed.push_many(t, w_err, resets)
        return predicted, observed
