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
from collections import deque
from collections.abc import Mapping
from typing import Any

from .core.records import MODE_MPC, StackView, StepRecord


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

    Parameters
    ----------
    window
        Number of samples in the fit (e.g. 1 s worth).
    """

    def __init__(self, window: int) -> None:
        if window < 2:
            raise ValueError(f"window must be at least 2 samples, got {window}")
        self.window = window
        self._points: deque[tuple[float, float]] = deque(maxlen=window)

    def reset(self) -> None:
        self._points.clear()

    def push(self, t: float, w_err: float) -> float | None:
        """Add ‖W − W*‖ at time ``t`` (s); return the rate (1/s) once the window is full."""
        if not w_err > 0.0 or not math.isfinite(w_err):
            self._points.clear()      # ln undefined: start a new fit
            return None
        self._points.append((t, math.log(w_err)))
        if len(self._points) < self.window:
            return None
        n = len(self._points)
        mt = sum(p[0] for p in self._points) / n
        my = sum(p[1] for p in self._points) / n
        sxx = sum((p[0] - mt) ** 2 for p in self._points)
        sxy = sum((p[0] - mt) * (p[1] - my) for p in self._points)
        return -sxy / sxx if sxx > 0.0 else None


class RateTracker:
    """Predicted and observed rates, one pair per record.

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

    def push(self, rec: StepRecord) -> tuple[float, float | None]:
        """(predicted, observed) after ``rec``; observed is None while its window fills."""
        if rec.stack is not None:
            self.view = rec.stack
        if rec.stack is not None or rec.mode != self._mode:
            self._mode = rec.mode
            self.predicted = (predicted_rate(self.view, self.params, rec.mode)
                              if self.view is not None else 0.0)
        err = math.sqrt(sum((a - b) ** 2 for a, b in zip(rec.W, rec.W_true, strict=True)))
        if any(e.kind == "plant_change" for e in rec.events):
            self.observed.reset()
        return self.predicted, self.observed.push(rec.t, err)
