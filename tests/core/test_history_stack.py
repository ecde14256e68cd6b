"""History stack: rank growth, novelty, σ_min-maximizing replacement, purge (the derivative
estimators are tested in tests/core/test_estimator.py)."""

import numpy as np
import pytest
from oracles import basis, cl_gradient

from clmpc_app.core.history_stack import HistoryStack


def random_points(n, seed=0):
    rng = np.random.default_rng(seed)
    return [basis(*rng.uniform(-1.2, 1.2, size=2)) for _ in range(n)]


def test_rank_grows_only_with_rank_raising_points():
    stack = HistoryStack(10)
    e = np.eye(6)
    assert stack.offer(e[0] + 0.1 * e[1], 0.0)
    assert stack.rank == 1
    assert not stack.offer(2.0 * (e[0] + 0.1 * e[1]), 0.0)    # parallel: no new direction
    assert not stack.offer(e[0] + 0.1 * e[1] + 0.05 * e[2], 0.0)  # only 5 % new: below 0.1
    assert stack.rank == 1 and stack.count == 1
    for i in range(1, 6):
        assert stack.offer(e[i], 0.0)
        assert stack.rank == i + 1
    assert stack.full_rank
    assert stack.sigma_min > 0
    assert stack.sigma_min == pytest.approx(stack.sigma_min_of_z(), rel=1e-9)


def test_rank_equals_numerical_rank_of_z():
    stack = HistoryStack(10)
    for x in random_points(200, seed=3):
        before = stack.rank
        stack.offer(x, 0.0)
        assert stack.rank in (before, before + 1)
        z = stack.zn[:, : stack.count]
        assert stack.rank == np.linalg.matrix_rank(z, tol=1e-9)
        if stack.full_rank:
            break
    assert stack.full_rank


def test_novelty_test_rejects_points_close_to_the_last_stored():
    stack = HistoryStack(10, novelty_tol=0.08)
    for x in np.eye(6):
        stack.offer(x + 0.01, 0.0)
    assert stack.full_rank and stack.count == 6
    last = stack.z[:, 5].copy()
    assert not stack.offer(last * 1.05, 0.0)        # 5 % away: not novel
    assert stack.count == 6
    assert stack.offer(last + 0.2 * np.ones(6), 0.0)   # clearly novel: appended
    assert stack.count == 7


def test_replacement_never_lowers_sigma_min_and_respects_the_size():
    stack = HistoryStack(10, novelty_tol=0.0)
    history = []
    for x in random_points(400, seed=5):
        stack.offer(x, float(x.sum()))
        assert stack.count <= 10
        if stack.full_rank:
            history.append(stack.sigma_min)
            assert stack.sigma_min == pytest.approx(stack.sigma_min_of_z(), rel=1e-7)
    assert stack.count == 10
    assert np.all(np.diff(history) >= -1e-12)
    assert history[-1] > history[0]


def test_replacement_picks_the_best_slot():
    stack = HistoryStack(7, novelty_tol=0.0)
    for x in random_points(7, seed=9):
        stack.offer(x, 0.0)
    while not stack.full_rank or stack.count < 7:
        stack.offer(random_points(1, seed=stack.count + 50)[0], 0.0)
    cand = basis(0.9, -1.1)
    zn = stack.zn.copy()
    v = cand / np.linalg.norm(cand)
    best = max(np.linalg.svd(np.column_stack([*np.delete(zn, i, axis=1).T, v]),
                             compute_uv=False)[-1] for i in range(7))
    old = stack.sigma_min
    stored = stack.offer(cand, 0.0)
    assert stored == (best > old)
    assert stack.sigma_min == pytest.approx(max(best, old), rel=1e-9)


def improving_slots_by_eigenvalues(stack, x):
    """Brute force: the slots whose replacement by x raises λ_min of the judged Gram matrix."""
    v = x / np.linalg.norm(x)
    zn = stack.zn[:, : stack.count]
    omega = zn @ zn.T
    lam1 = np.linalg.eigvalsh(omega)[0]
    gains = [np.linalg.eigvalsh(omega + np.outer(v, v) - np.outer(z, z))[0] - lam1
             for z in zn.T]
    return gains


@pytest.mark.parametrize("seed", range(6))
def test_screen_finds_exactly_the_slots_that_raise_sigma_min(seed):
    """The float screen (interlacing, then the closed-form Schur test) against eigenvalues."""
    rng = np.random.default_rng(seed)
    stack = HistoryStack(10, novelty_tol=0.0)
    for x in random_points(300, seed=seed):
        stack.offer(x, 0.0)
    assert stack.full_rank and stack.count == 10
    checked = 0
    for _ in range(400):
        x = basis(*rng.uniform(-1.5, 1.5, size=2))
        gains = improving_slots_by_eigenvalues(stack, x)
        clear = {i for i, g in enumerate(gains) if g > 1e-10}
        unclear = {i for i, g in enumerate(gains) if abs(g) <= 1e-10}
        slots, _ = stack._screen(tuple(x.tolist()), 1.0 / float(np.linalg.norm(x)))
        assert clear <= set(slots) <= clear | unclear
        checked += bool(clear)
    assert checked > 5, "the draw should include improving points"


def test_purge_empties_the_stack():
    stack = HistoryStack(10)
    for x in random_points(100):
        stack.offer(x, 1.0)
    assert stack.full_rank
    stack.purge()
    assert (stack.count, stack.rank, stack.sigma_min) == (0, 0, 0.0)
    assert not stack.full_rank
    np.testing.assert_array_equal(stack.gram, np.zeros((6, 6)))
    np.testing.assert_array_equal(stack.zd, np.zeros(6))
    assert stack.offer(random_points(1)[0], 0.0) and stack.rank == 1


def test_running_sums_equal_the_stored_data():
    """gram = Σ z_j z_jᵀ and zd = Σ z_j Δ̂_j (what eq. 10 reads) after stores and replacements."""
    stack = HistoryStack(10)
    w_star = np.array([0.8, 6.2, 2.2, -0.6, 0.01, 0.02])
    for x in random_points(300, seed=11):
        stack.offer(x, float(w_star @ x))
    z, d = stack.z[:, : stack.count], stack.dhat[: stack.count]
    np.testing.assert_allclose(stack.gram, z @ z.T, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(stack.zd, z @ d, rtol=1e-12, atol=1e-12)
    w = np.zeros(6)
    np.testing.assert_allclose((stack.gram @ w - stack.zd) / stack.count, cl_gradient(z, d, w))
    np.testing.assert_allclose(cl_gradient(z, d, w_star), 0.0, atol=1e-12)


def test_rejects_capacity_below_basis_size():
    with pytest.raises(ValueError):
        HistoryStack(5)
