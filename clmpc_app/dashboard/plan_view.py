"""The MPC's plan at the latest solve, ready to draw over the live charts (issue 14).

At every solve (every Δt_MPC in MPC mode) the record carries a
:class:`~clmpc_app.core.records.Prediction`: the QP's planned inputs ν_avail(k … k+N_c−1)
propagated through the ideal system (17) from the measured state. :func:`overlay_of` turns it
into a :class:`PlanOverlay` on the charts' own time axis; :class:`PlanTracker` keeps the
latest one between the runner thread (which pushes records) and the UI thread (which draws).

Time axis. ``t[0]`` is the solve time (the record's ``t``) with the measured state (φ̃, p̃)
the QP started from; ``t[1:]`` are the N_p predicted samples at Δt_MPC spacing, ``t[i] =
t[0] + i Δt_MPC``, so the plan ends N_p Δt_MPC (1.5 s in the paper) ahead of the solve. φ and
p are sampled values (draw them as lines through the points); ν_avail[i] is the input the plan
applies over [t[i], t[i+1]) (draw it as a step), held after the control horizon as the MPC
assumes; its last value repeats ν_avail[N_p − 1] so the step ends at ``t[-1]``.

"Active" means a constraint row of the QP (core/mpc.py) that holds with equality, within
``tol``:

- ν bounds (eqs. 14, 31–32): the QP has one row per planned move, ν_lo ≤ ν_avail(k+i) ≤ ν_hi
  for i < N_c, with the bounds of the solve held over the horizon. A sample is flagged when
  its planned input is at (or, by the solver's tolerance, past) ν_lo or ν_hi; held samples
  after N_c carry the flag of the last move, whose row bounds them. The counts in
  :meth:`PlanOverlay.text` count rows, i.e. moves (at most N_c).
- the roll-rate bound (eq. 33, softened): rows |p_i| ≤ p̄ + s for the N_p predicted samples,
  p̄ = (1 − back-off) p_max the planning bound, s ≥ 0 the slack. A sample is flagged when
  |p_i| ≥ p̄ − tol: on the bound, or past it where the slack is in use (s > 0 means the plan
  cannot keep |p| ≤ p̄). The first sample (the measured state) is no decision of the QP and is
  never flagged. The counts count rows (at most N_p).

Units: s, deg, deg/s (record units).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.records import MODE_MPC, StepRecord

#: Default activity tolerance, deg or deg/s. OSQP stops at a primal residual of about
#: ``mpc.eps`` = 1e-5 rad (5.7e-4 deg) where its polishing step fails; polished solutions sit
#: on their bounds to rounding. Rows that are not active stay well clear of 1e-3 on the paper
#: run (the gaps jump from 1e-14 to above 1e-3).
TOL = 1e-3


@dataclass(frozen=True, slots=True)
class PlanOverlay:
    """One solve's plan on the charts' time axis (see the module docstring).

    Attributes
    ----------
    t
        s: the solve time, then the N_p predicted sample times (N_p + 1 values).
    phi, p
        deg, deg/s: the measured state at the solve, then the prediction of (17).
    nu_avail
        deg: the planned ν_avail over [t[i], t[i+1]) (held past N_c), N_p + 1 values.
    p_active
        Per sample: the rate row is active (|p| ≥ p_max − tol); False at the solve.
    nu_active
        Per sample: ν_avail at ν_lo or ν_hi (within tol).
    nu_lo, nu_hi
        deg: the eq. (14) bounds on ν_avail used by this solve.
    p_max
        deg/s: the planning bound p̄ (already backed off).
    slack
        deg/s: the QP's slack s (a solver round-off below 0 shows as 0, since s ≥ 0).
    solve_us
        µs: the QP's update + solve time.
    n_nu_min, n_nu_max, n_p_max
        Active QP rows: moves at ν_lo, moves at ν_hi, predicted samples at ±p̄ or beyond.
    """

    t: np.ndarray
    phi: np.ndarray
    p: np.ndarray
    nu_avail: np.ndarray
    p_active: np.ndarray
    nu_active: np.ndarray
    nu_lo: float
    nu_hi: float
    p_max: float
    slack: float
    solve_us: float
    n_nu_min: int = 0
    n_nu_max: int = 0
    n_p_max: int = 0

    def text(self) -> str:
        """One line for the dashboard, e.g.
        ``plan: slack 0.00 deg/s · solve 43 µs · active: ν_min ×0, ν_max ×3, p_max ×0``."""
        return (f"plan: slack {self.slack:.2f} deg/s · solve {self.solve_us:.0f} µs · "
                f"active: ν_min ×{self.n_nu_min}, ν_max ×{self.n_nu_max}, "
                f"p_max ×{self.n_p_max}")


def overlay_of(rec: StepRecord, tol: float = TOL) -> PlanOverlay | None:
    """The plan of the solve at ``rec``, or None where ``rec`` has no solve.

    Parameters
    ----------
    rec
        A record; its ``prediction`` is computed here if it was deferred.
    tol
        Activity tolerance, deg (ν bounds) and deg/s (rate bound).
    """
    plan = rec.prediction
    if plan is None:
        return None
    t_ahead, phi_ahead, p_ahead, moves = plan.t, plan.phi, plan.p, plan.nu_avail
    n = len(t_ahead)
    t = np.concatenate(((rec.t,), t_ahead))
    phi = np.concatenate(((rec.phi_meas,), phi_ahead))
    p = np.concatenate(((rec.p_meas,), p_ahead))
    if len(moves):
        nu = np.asarray(moves, dtype=np.float64)[np.minimum(np.arange(n + 1), len(moves) - 1)]
    else:
        nu = np.full(n + 1, np.nan)
    lo, hi, p_max = plan.nu_lo, plan.nu_hi, plan.p_max
    at_lo = moves <= lo + tol
    at_hi = moves >= hi - tol
    nu_active = (nu <= lo + tol) | (nu >= hi - tol)
    rate_rows = np.abs(p_ahead) >= p_max - tol
    p_active = np.concatenate(((False,), rate_rows))
    for flags in (p_active, nu_active):
        flags.flags.writeable = False
    for arr in (t, phi, p, nu):
        arr.flags.writeable = False
    slack = max(plan.slack, 0.0)  # the QP poses s ≥ 0; OSQP may return −1e−27
    return PlanOverlay(t, phi, p, nu, p_active, nu_active, lo, hi, p_max, slack,
                       plan.solve_us, int(np.count_nonzero(at_lo)),
                       int(np.count_nonzero(at_hi)), int(np.count_nonzero(rate_rows)))


class PlanTracker:
    """The latest plan of a running simulation, between two threads.

    :meth:`push` runs on the runner thread for every record (subscribe it to
    ``runner.records``): it keeps a reference to the latest record that carries a plan, and
    drops it on a record outside MPC mode (a switch back, a new run). It does not compute the
    plan: that happens in :meth:`latest`, on the UI thread, once per solve. A QP failure in
    MPC mode carries no plan; the last one stays (the MPC holds its last feasible input).
    Reference assignments are atomic in Python, so no lock is needed.

    Parameters
    ----------
    tol
        Activity tolerance for :func:`overlay_of`.
    """

    __slots__ = ("_cache", "_rec", "tol")

    def __init__(self, tol: float = TOL) -> None:
        self.tol = tol
        self._rec: StepRecord | None = None
        self._cache: tuple[StepRecord, PlanOverlay | None] | None = None

    def push(self, rec: StepRecord) -> None:
        """Note ``rec`` (runner thread; O(1))."""
        if rec.prediction is not None:
            self._rec = rec
        elif rec.mode != MODE_MPC:
            self._rec = None

    def latest(self) -> PlanOverlay | None:
        """The overlay of the latest solve, or None outside MPC mode (UI thread)."""
        rec = self._rec
        if rec is None:
            return None
        cache = self._cache
        if cache is not None and cache[0] is rec:
            return cache[1]
        overlay = overlay_of(rec, self.tol)
        self._cache = (rec, overlay)
        return overlay

    def clear(self) -> None:
        """Forget the plan (a new run starts)."""
        self._rec = None
        self._cache = None
