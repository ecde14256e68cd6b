"""The history stack of concurrent learning (sec. 2 of the paper): recorded regressors
φ(x_j) and model-error estimates Δ̂_j, with rank-growing recording and the
σ_min-maximizing replacement of Chowdhary & Johnson (ACC 2011).

The stack only stores data; the adaptive law (:mod:`clmpc_app.core.adaptive_law`) reads its
sums Σ z_j z_jᵀ and Σ z_j Δ̂_j.
"""

from __future__ import annotations

import math
import operator
from bisect import bisect_left
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .params import Params
from .plant import UNROLLED_M


@dataclass(frozen=True, slots=True)
class StackSettings:
    """Recording rules of the history stack (preset keys ``adaptive.stack_size``,
    ``rank_tol``, ``novelty_tol``, ``normalize``); the tolerances are live-tunable."""

    capacity: int
    rank_tol: float
    novelty_tol: float
    normalize: bool

    @classmethod
    def from_params(cls, params: Params) -> StackSettings:
        return cls(capacity=params["adaptive.stack_size"], rank_tol=params["adaptive.rank_tol"],
                   novelty_tol=params["adaptive.novelty_tol"],
                   normalize=params["adaptive.normalize"])


class HistoryStack:
    """The history stack Z = [φ(x₁), …, φ(x_p)] with its model-error estimates Δ̂_j.

    Recording follows docs/paper-reading.md: until rank m, store a point only if the part of it
    orthogonal to the stored points exceeds ``rank_tol`` of its norm; then append points that
    are novel (‖φ − φ_last‖/‖φ‖ ≥ ``novelty_tol``) up to ``capacity``; then replace by the
    singular-value-maximizing rule of Chowdhary & Johnson (ACC 2011): try the new point in every
    slot and keep the best slot if that raises σ_min(Z).

    Parameters
    ----------
    capacity
        Maximum number of stored points (≥ m).
    m
        Basis dimension.
    rank_tol, novelty_tol
        Thresholds above.
    normalize
        If True, rank and σ_min are judged on unit-norm columns, so that the basis elements'
        different scales (1 against φ³) do not decide which points matter.
    """

    def __init__(self, capacity: int, m: int = UNROLLED_M, rank_tol: float = 0.1,
                 novelty_tol: float = 0.08, normalize: bool = True) -> None:
        if capacity < m:
            raise ValueError(f"capacity {capacity} is below the basis size {m}")
        self.capacity, self.m = capacity, m
        self.rank_tol, self.novelty_tol, self.normalize = rank_tol, novelty_tol, normalize
        self.z = np.zeros((m, capacity))        # raw φ(x_j) columns
        self.zn = np.zeros((m, capacity))       # columns as judged (unit norm if normalize)
        self.dhat = np.zeros(capacity)          # Δ̂_j, rad/s²
        self.states = np.zeros((2, capacity))   # the state x_j of each point (rad, rad/s)
        self._state: tuple[float, float] | None = None   # the state of the point on offer
        self.purge()

    @classmethod
    def from_settings(cls, settings: StackSettings, m: int = UNROLLED_M) -> HistoryStack:
        return cls(settings.capacity, m, settings.rank_tol, settings.novelty_tol,
                   settings.normalize)

    def retune(self, settings: StackSettings) -> None:
        """Adopt new tolerances; capacity and normalization are fixed for the stack's life."""
        self.rank_tol, self.novelty_tol = settings.rank_tol, settings.novelty_tol

    def purge(self) -> None:
        """Forget every stored point (the data describe a plant that has changed)."""
        self.count = 0
        self.rank = 0
        self.sigma_min = 0.0
        self._basis: list[tuple[float, ...]] = []  # orthonormal basis of the stored span
        self._last: tuple[float, ...] | None = None
        self._omega = np.zeros((self.m, self.m))  # Σ zn_j zn_jᵀ
        self.gram = np.zeros((self.m, self.m))    # Σ z_j z_jᵀ (raw), for eq. (10)
        self.zd = np.zeros(self.m)                # Σ z_j Δ̂_j
        self.newest = -1                          # slot of the last stored point
        self.replaced = False                     # True if it overwrote an older point
        # Ω = Q diag(λ) Qᵀ, λ ascending, and the stored columns in that basis (Qᵀ zn_j), as
        # floats for the per-sample replacement tests.
        self._lam: tuple[float, ...] = (0.0,) * self.m
        self._q_rows: tuple[tuple[float, ...], ...] = ((0.0,) * self.m,) * self.m
        self._zt_cols: list[tuple[float, ...]] = []
        # (ẑ₀², ẑ₁², ẑ₀ẑ₁, slot) of every stored column, sorted by ẑ₀², and the ẑ₀² alone
        self._screen_rows: list[tuple[float, float, float, int]] = []
        self._z00: list[float] = []
        # 1/(λ_k − λ₁) for k ≥ 1 (None if λ₁ is nearly repeated) and Σ_k ẑ_k²/(λ_k − λ₁)
        self._inv_gaps: tuple[float, ...] | None = None
        self._schur_a: list[float] = []
        self.version = getattr(self, "version", -1) + 1  # bumped on every change of the data

    @property
    def full_rank(self) -> bool:
        return self.rank >= self.m

    def offer(self, x: Sequence[float], dhat: float,
              state: tuple[float, float] | None = None) -> bool:
        """Consider one point φ(x) (m floats) with its Δ̂; return True if it was stored.

        ``state`` is the point's x (rad, rad/s), kept for the inspector; None: (x[1], x[2]),
        which are φ and p on the paper's basis.

        Runs every sample, and nearly every point is rejected: the rejection paths (novelty
        test, replacement screens) work on Python floats and build no arrays; for m = 6 they
        are written out, for any other m they are loops.
        """
        xs = x if type(x) is tuple else tuple(map(float, x))
        self._state = state
        if self.m != UNROLLED_M:
            return self._offer_any(xs, dhat)
        a0, a1, a2, a3, a4, a5 = xs
        norm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3 + a4 * a4 + a5 * a5)
        if norm == 0.0 or not math.isfinite(norm) or not math.isfinite(dhat):
            return False
        full = self.rank >= self.m
        if full and self._last is not None:
            b0, b1, b2, b3, b4, b5 = self._last
            e0, e1, e2, e3, e4, e5 = a0 - b0, a1 - b1, a2 - b2, a3 - b3, a4 - b4, a5 - b5
            d2 = e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3 + e4 * e4 + e5 * e5
            tol = self.novelty_tol * norm
            if d2 < tol * tol:
                return False
        scale = 1.0 / norm if self.normalize else 1.0
        if full and self.count >= self.capacity:
            slots, certain = self._screen(xs, scale)
            if not slots:
                return False
            xa = np.array(xs)
            return self._replace(xa, xa * scale, dhat, slots, certain)
        return self._append(xs, scale, norm, dhat, full)

    def _offer_any(self, xs: tuple[float, ...], dhat: float) -> bool:
        """:meth:`offer` for any basis length m (the same tests, as loops)."""
        if len(xs) != self.m:
            raise ValueError(f"a regressor of {len(xs)} entries offered to a stack of m = "
                             f"{self.m}")
        norm = math.sqrt(sum(map(operator.mul, xs, xs)))
        if norm == 0.0 or not math.isfinite(norm) or not math.isfinite(dhat):
            return False
        full = self.rank >= self.m
        if full and self._last is not None:
            e = [a - b for a, b in zip(xs, self._last, strict=True)]
            tol = self.novelty_tol * norm
            if sum(map(operator.mul, e, e)) < tol * tol:
                return False
        scale = 1.0 / norm if self.normalize else 1.0
        if full and self.count >= self.capacity:
            slots, certain = self._screen(xs, scale)
            if not slots:
                return False
            xa = np.array(xs)
            return self._replace(xa, xa * scale, dhat, slots, certain)
        return self._append(xs, scale, norm, dhat, full)

    def _append(self, xs: tuple[float, ...], scale: float, norm: float, dhat: float,
                full: bool) -> bool:
        """Store a point that is not full-rank-and-full: rank growth or an append."""
        if not full:
            # Gram–Schmidt against the stored span: the part of v = scale·x outside it.
            v = [scale * a for a in xs]
            resid = v
            for b in self._basis:
                c = sum(map(operator.mul, b, v))
                resid = [ri - c * bi for ri, bi in zip(resid, b, strict=True)]
            rn = math.sqrt(sum(map(operator.mul, resid, resid)))
            if rn <= self.rank_tol * (1.0 if self.normalize else norm):
                return False
            self._basis.append(tuple(ri / rn for ri in resid))
            self.rank += 1
        xa = np.array(xs)
        self._store(self.count, xa, xa * scale, dhat)
        self.count += 1
        self._update_sigma()
        return True

    def _store(self, slot: int, x: np.ndarray, v: np.ndarray, dhat: float) -> None:
        self.newest, self.replaced = slot, slot < self.count
        st = self._state
        if st is None:
            self.states[0, slot], self.states[1, slot] = x[1], x[2]
        else:
            self.states[0, slot], self.states[1, slot] = st
        self.z[:, slot] = x
        self.zn[:, slot] = v
        self.dhat[slot] = dhat
        self._last = tuple(x.tolist())
        n = max(self.count, slot + 1)
        z, zn = self.z[:, :n], self.zn[:, :n]
        self._omega = zn @ zn.T
        self.gram = z @ z.T
        self.zd = z @ self.dhat[:n]
        self.version += 1

    def _update_sigma(self) -> None:
        if self.rank < self.m:
            self.sigma_min = 0.0
            return
        lam, vec = np.linalg.eigh(self._omega)
        self.sigma_min = float(np.sqrt(max(lam[0], 0.0)))
        self._lam = tuple(lam.tolist())
        self._q_rows = tuple(map(tuple, vec.T.tolist()))
        self._zt_cols = list(map(tuple, (vec.T @ self.zn[:, : self.count]).T.tolist()))
        self._screen_rows = sorted((z[0] * z[0], z[1] * z[1], z[0] * z[1], i)
                                   for i, z in enumerate(self._zt_cols))
        self._z00 = [row[0] for row in self._screen_rows]
        gaps = [lk - self._lam[0] for lk in self._lam[1:]]
        if min(gaps) <= 1e-12 * max(self._lam[-1], 1e-300):
            self._inv_gaps = None
        else:
            inv = self._inv_gaps = tuple(1.0 / g for g in gaps)
            self._schur_a = [sum(zk * zk * ig for zk, ig in zip(z[1:], inv, strict=True))
                             for z in self._zt_cols]

    def _screen(self, xs: tuple[float, ...], scale: float) -> tuple[list[int], bool]:
        """Slots whose replacement by the judged point v = scale·x raises σ_min(Z), and
        whether the exact test decided them all by a clear margin.

        With Ω = Σ zn_j zn_jᵀ = Q diag(λ) Qᵀ and Ω_i = Ω − z_i z_iᵀ + v vᵀ (z_i = zn_i), slot i
        raises λ₁ = λ_min(Ω) exactly when Ω_i − λ₁I ≻ 0. Two tests on floats, no eigenvalue:

        1. Necessary (Cauchy interlacing): the 2 × 2 compression of Ω_i − λ₁I onto the two
           bottom eigenvectors, [[α, β], [β, δ]], must be positive definite: α > 0, δ > 0,
           αδ > β². α = v̂₀² − ẑ₀² > 0 only for the slots below v̂₀² in the sorted ẑ₀²,
           so a bisection leaves the few worth a look; most points stop here.
        2. Exact, for the survivors: A = Ω + v vᵀ − λ₁I is positive definite (α > 0 gives
           v̂₀ ≠ 0), and A − z_i z_iᵀ ≻ 0 ⇔ z_iᵀ A⁻¹ z_i < 1 (Schur complement). In the
           eigenbasis A = diag(0, g_k) + v̂ v̂ᵀ with g_k = λ_k − λ₁, and solving A y = ẑ in
           closed form (row 0 gives v̂·y = s = ẑ₀/v̂₀) leaves
           zᵀA⁻¹z = a − 2 s b + s² (1 + c),  a = Σ_k ẑ_k²/g_k, b = Σ_k ẑ_k v̂_k/g_k,
           c = Σ_k v̂_k²/g_k (k ≥ 1), with a kept per slot: five products a slot.

        A small margin keeps borderline slots; :meth:`_replace` decides them by eigenvalues.
        """
        if self.m != UNROLLED_M:
            return self._screen_any(xs, scale)
        none: tuple[list[int], bool] = ([], True)
        q = self._q_rows
        a0, a1, a2, a3, a4, a5 = xs
        c0, c1, c2, c3, c4, c5 = q[0]
        v0 = scale * (a0 * c0 + a1 * c1 + a2 * c2 + a3 * c3 + a4 * c4 + a5 * c5)
        v00 = v0 * v0
        n_alpha = bisect_left(self._z00, v00)   # slots with α > 0
        if n_alpha == 0:
            return none
        d0, d1, d2, d3, d4, d5 = q[1]
        v1 = scale * (a0 * d0 + a1 * d1 + a2 * d2 + a3 * d3 + a4 * d4 + a5 * d5)
        survivors = self._interlacing(n_alpha, v0, v1)
        if not survivors:
            return none
        inv = self._inv_gaps
        if inv is None:
            return survivors, False       # λ₁ (nearly) repeated: let the eigenvalues decide
        vh = [v1] + [scale * (a0 * r[0] + a1 * r[1] + a2 * r[2] + a3 * r[3] + a4 * r[4]
                              + a5 * r[5]) for r in q[2:]]
        w1, w2, w3, w4, w5 = (vk * ig for vk, ig in zip(vh, inv, strict=True))  # v̂_k/g_k
        c_plus_1 = 1.0 + vh[0] * w1 + vh[1] * w2 + vh[2] * w3 + vh[3] * w4 + vh[4] * w5
        zt, schur_a = self._zt_cols, self._schur_a
        slots = []
        certain = True
        for i in survivors:
            z0, z1, z2, z3, z4, z5 = zt[i]
            s = z0 / v0
            b = z1 * w1 + z2 * w2 + z3 * w3 + z4 * w4 + z5 * w5
            value = schur_a[i] - 2.0 * s * b + s * s * c_plus_1   # z_iᵀ A⁻¹ z_i
            if value < 1.0 + 1e-9:
                slots.append(i)
                certain = certain and value < 1.0 - 1e-6
        return slots, certain

    def _interlacing(self, n_alpha: int, v0: float, v1: float) -> list[int]:
        """The slots among the first ``n_alpha`` (those with α > 0) that pass the necessary
        2 × 2 interlacing test of :meth:`_screen`, in slot order; ``v0``, ``v1``: the first two
        coordinates of the scaled candidate in the stack's eigenbasis."""
        lam = self._lam
        v00 = v0 * v0
        v11 = lam[1] - lam[0] + v1 * v1
        v01 = v0 * v1
        survivors = []
        for z00, z11, z01, i in self._screen_rows[:n_alpha]:
            delta = v11 - z11
            if delta > 0.0:
                alpha = v00 - z00
                beta = v01 - z01
                if alpha * delta > beta * beta:
                    survivors.append(i)
        survivors.sort()
        return survivors

    def _screen_any(self, xs: tuple[float, ...], scale: float) -> tuple[list[int], bool]:
        """:meth:`_screen` for any basis length m: the same two tests, as loops."""
        none: tuple[list[int], bool] = ([], True)
        q = self._q_rows
        vh = [scale * sum(map(operator.mul, xs, row)) for row in q]   # v̂ = Qᵀ v
        v0 = vh[0]
        v00 = v0 * v0
        n_alpha = bisect_left(self._z00, v00)
        if n_alpha == 0:
            return none
        survivors = self._interlacing(n_alpha, v0, vh[1])
        if not survivors:
            return none
        inv = self._inv_gaps
        if inv is None:
            return survivors, False
        wk = [vk * ig for vk, ig in zip(vh[1:], inv, strict=True)]     # v̂_k/g_k
        c_plus_1 = 1.0 + sum(map(operator.mul, vh[1:], wk))
        zt, schur_a = self._zt_cols, self._schur_a
        slots = []
        certain = True
        for i in survivors:
            z = zt[i]
            s = z[0] / v0
            b = sum(map(operator.mul, z[1:], wk))
            value = schur_a[i] - 2.0 * s * b + s * s * c_plus_1   # z_iᵀ A⁻¹ z_i
            if value < 1.0 + 1e-9:
                slots.append(i)
                certain = certain and value < 1.0 - 1e-6
        return slots, certain

    def _replace(self, x: np.ndarray, v: np.ndarray, dhat: float, slots: list[int],
                 certain: bool) -> bool:
        """Store (x, Δ̂) in the best of ``slots`` if that raises σ_min(Z).

        ``certain``: every slot passed the exact test of :meth:`_screen` by a clear margin, so
        a single slot is stored without computing its eigenvalues.
        """
        if len(slots) == 1 and certain:   # the only candidate, and clearly better
            self._store(slots[0], x, v, dhat)
            self._update_sigma()
            return True
        zn = self.zn[:, slots]
        omegas = (self._omega + np.outer(v, v)) - zn.T[:, :, None] * zn.T[:, None, :]
        lam_min = np.linalg.eigvalsh(omegas)[:, 0]
        best = int(np.argmax(lam_min))
        candidate = float(np.sqrt(max(lam_min[best], 0.0)))
        if candidate <= self.sigma_min:
            return False
        self._store(slots[best], x, v, dhat)
        self._update_sigma()
        return True

    def gram_lambda_min(self) -> float:
        """λ_min(Σ_j φ(x_j) φ(x_j)ᵀ) of the raw stored regressors (0 below full rank): the
        rate of the stored-data term of eq. (10), Γ_Wb λ_min / p, bounds the decay of
        ‖W − W*‖ it alone would give."""
        if self.rank < self.m:
            return 0.0
        return max(float(np.linalg.eigvalsh(self.gram)[0]), 0.0)

    def sigma_min_of_z(self) -> float:
        """σ_min of the judged Z computed from scratch by SVD (for checks)."""
        if self.count == 0:
            return 0.0
        s = np.linalg.svd(self.zn[:, : self.count], compute_uv=False)
        return float(s[-1]) if self.count >= self.m else 0.0
