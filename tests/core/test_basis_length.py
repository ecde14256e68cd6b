"""The history stack and the adaptive law on bases of length m = 5 and m = 8, against numpy.

The blocks of Fig. 1 have written-out float kernels for the paper's m = 6 and loops for any
other m. Here the loops are checked against direct numpy statements of the same rules (the
oracles of tests/oracles.py, sized by m), and, at m = 6, against the written-out kernels.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.linalg
from oracles import cl_gradient

from clmpc_app.core.adaptive_law import AdaptiveGains, AdaptiveLaw, weight_rate
from clmpc_app.core.history_stack import HistoryStack
from clmpc_app.core.params import Params
from clmpc_app.core.plant import basis_tuple


def basis5(phi: float, p: float) -> np.ndarray:
    """Elzebda's basis [φ, p, |φ|p, |p|p, φ³]."""
    return np.array([phi, p, abs(phi) * p, abs(p) * p, phi ** 3])


def basis8(phi: float, p: float) -> np.ndarray:
    """An 8-term basis: the paper's six, φp and φ²."""
    return np.array([1.0, phi, p, abs(phi) * p, abs(p) * p, phi ** 3, phi * p, phi * phi])


BASES = {5: basis5, 8: basis8}


def points(m: int, n: int, seed: int) -> list[tuple[float, ...]]:
    rng = np.random.default_rng(seed)
    return [tuple(BASES[m](*rng.uniform(-1.3, 1.3, size=2)).tolist()) for _ in range(n)]


def w_star(m: int) -> np.ndarray:
    return np.linspace(-1.0, 2.0, m)


# ---------------------------------------------------------------------- history stack
@pytest.mark.parametrize("m", [5, 8])
def test_rank_and_sigma_min_equal_numpy(m):
    stack = HistoryStack(12, m=m, novelty_tol=0.0)
    sigmas = []
    for x in points(m, 400, seed=m):
        stack.offer(x, float(w_star(m) @ np.array(x)))
        zn = stack.zn[:, : stack.count]
        assert stack.rank == np.linalg.matrix_rank(zn, tol=1e-9)
        assert stack.count <= 12
        if stack.full_rank:
            sv = np.linalg.svd(zn, compute_uv=False)[-1]
            assert stack.sigma_min == pytest.approx(sv, rel=1e-7)
            sigmas.append(stack.sigma_min)
    assert stack.full_rank and stack.rank == m and stack.count == 12
    assert np.all(np.diff(sigmas) >= -1e-12), "a replacement never lowers σ_min"
    assert sigmas[-1] > sigmas[0], "replacements raised σ_min"


@pytest.mark.parametrize("m", [5, 8])
def test_running_sums_equal_the_stored_data(m):
    stack = HistoryStack(12, m=m)
    for x in points(m, 300, seed=11 + m):
        stack.offer(x, float(w_star(m) @ np.array(x)))
    z, d = stack.z[:, : stack.count], stack.dhat[: stack.count]
    np.testing.assert_allclose(stack.gram, z @ z.T, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(stack.zd, z @ d, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cl_gradient(z, d, w_star(m)), 0.0, atol=1e-12)
    assert stack.gram.shape == (m, m)


@pytest.mark.parametrize(("m", "seed"), list(itertools.product([5, 8], range(3))))
def test_screen_finds_exactly_the_slots_that_raise_sigma_min(m, seed):
    """The loop form of the float screen against eigenvalues of every replacement."""
    rng = np.random.default_rng(seed)
    stack = HistoryStack(12, m=m, novelty_tol=0.0)
    for x in points(m, 300, seed=seed + 100):
        stack.offer(x, 0.0)
    assert stack.full_rank and stack.count == 12
    checked = 0
    for _ in range(300):
        x = BASES[m](*rng.uniform(-1.5, 1.5, size=2))
        v = x / np.linalg.norm(x)
        zn = stack.zn[:, : stack.count]
        omega = zn @ zn.T
        lam1 = np.linalg.eigvalsh(omega)[0]
        gains = [np.linalg.eigvalsh(omega + np.outer(v, v) - np.outer(z, z))[0] - lam1
                 for z in zn.T]
        clear = {i for i, g in enumerate(gains) if g > 1e-10}
        unclear = {i for i, g in enumerate(gains) if abs(g) <= 1e-10}
        slots, _ = stack._screen(tuple(x.tolist()), 1.0 / float(np.linalg.norm(x)))
        assert clear <= set(slots) <= clear | unclear
        checked += bool(clear)
    assert checked >= 3, "the draw should include improving points"


def test_the_loops_equal_the_written_out_kernels_at_m6():
    """Two stacks fed the same paper-basis points, one through the m = 6 kernels and one
    through the loops, store the same points in the same slots."""
    rng = np.random.default_rng(3)
    fast, loops = HistoryStack(10), HistoryStack(10)
    for _ in range(600):
        x = basis_tuple(*rng.uniform(-1.3, 1.3, size=2))
        a = fast.offer(x, 0.5)
        loops._state = None
        b = loops._offer_any(x, 0.5)
        assert a == b
    np.testing.assert_allclose(fast.z, loops.z, rtol=1e-12, atol=1e-15)
    assert (fast.rank, fast.count) == (loops.rank, loops.count) == (6, 10)


def test_a_regressor_of_the_wrong_length_is_refused():
    stack = HistoryStack(10, m=5)
    with pytest.raises(ValueError, match="6 entries offered to a stack of m = 5"):
        stack.offer((1.0,) * 6, 0.0)


def test_stored_states_are_kept_per_slot():
    stack = HistoryStack(6, m=5)
    x = (0.3, -0.2, 0.06, 0.04, 0.027)
    assert stack.offer(x, 0.1, (0.3, -0.2))
    np.testing.assert_array_equal(stack.states[:, 0], [0.3, -0.2])


# ---------------------------------------------------------------------- adaptive law
def expected_step(m, w, phi_x, e, stack, *, dt, k, q, gamma_w, gamma_wb, kappa, gamma_mpc,
                  stored_data, mpc_mode, average):
    """W + Δt Ẇ of eqs. (9) + (10) or (18), sized by m, with P from scipy."""
    a = np.array([[0.0, 1.0], [-k[0], -k[1]]])
    pb = scipy.linalg.solve_continuous_lyapunov(a.T, -np.diag(q)) @ np.array([0.0, 1.0])
    z, dhat = stack.z[:, : stack.count], stack.dhat[: stack.count]
    rate = np.zeros(m)
    if stored_data and stack.count:
        gain = gamma_mpc if mpc_mode else gamma_wb
        eps = z.T @ w - dhat
        rate -= gain * (z @ eps) / (stack.count if average else 1.0)
    if not mpc_mode:
        rate -= gamma_w * phi_x * (e @ pb)
        if stack.rank < m:
            rate -= gamma_w * kappa * w
    return w + dt * rate


@pytest.mark.parametrize(("m", "offers", "mpc_mode", "average"),
                         list(itertools.product([5, 8], [0, 3, 400], [False, True], [True, False])))
def test_one_step_equals_the_equations(m, offers, mpc_mode, average):
    rng = np.random.default_rng(offers + 10 * m + mpc_mode)
    stack = HistoryStack(12, m=m)
    for x in points(m, offers, seed=offers + m):
        stack.offer(x, float(w_star(m) @ np.array(x) + 0.1 * rng.standard_normal()))
    if offers == 400:
        assert stack.full_rank
    params = Params({"controller": "clmrac", "adaptive.K": (3.0, 1.5), "adaptive.Q": (2.0, 0.5),
                     "adaptive.gamma_w": 5.0, "adaptive.gamma_wb": 7.0, "adaptive.kappa": 0.05,
                     "mpc.gamma": 4.0, "adaptive.stack_average": average, "sim.dt": 0.02,
                     "mpc.dt": 0.04})
    gains = AdaptiveGains.from_params(params)
    law = AdaptiveLaw(gains)
    for _ in range(4):
        w = rng.normal(size=m) * 2.0
        phi_x = BASES[m](*rng.uniform(-1.2, 1.2, size=2))
        e = rng.normal(size=2) * 0.2
        got = law.step(tuple(w.tolist()), tuple(phi_x.tolist()), float(e[0]), float(e[1]),
                       stack, mpc_mode)
        assert len(got) == m and all(type(v) is float for v in got)
        want = expected_step(m, w, phi_x, e, stack, dt=0.02, k=(3.0, 1.5), q=(2.0, 0.5),
                             gamma_w=5.0, gamma_wb=7.0, kappa=0.05, gamma_mpc=4.0,
                             stored_data=True, mpc_mode=mpc_mode, average=average)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        plain = w + 0.02 * weight_rate(gains, w, phi_x, e, stack, mpc_mode)
        np.testing.assert_allclose(got, plain, rtol=1e-12, atol=1e-12)


def test_the_comparison_has_weight():
    """The stored-data step moves W well beyond the tolerance (a 10 % error would show)."""
    stack = HistoryStack(12, m=8)
    for x in points(8, 400, seed=1):
        stack.offer(x, float(w_star(8) @ np.array(x)))
    step = 0.02 * 7.0 * cl_gradient(stack.z[:, : stack.count], stack.dhat[: stack.count],
                                    np.zeros(8))
    assert np.max(np.abs(0.1 * step)) > 1e-6
