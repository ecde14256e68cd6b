"""History-stack branches no other test reaches (issue 20 §4): the nearly repeated smallest
eigenvalue of Ω = Σ zn_j zn_jᵀ, where the closed-form screen steps aside and the eigenvalues
decide, and the final acceptance guard of the replacement (σ_min must rise).

The stack is built with a known spectrum: Z = U diag(s) Vᵀ with random orthogonal U, V, so
Ω = Z Zᵀ = U diag(s²) Uᵀ and the two smallest eigenvalues are 1 and 1 + 1e-13 (nearly
repeated, relative to λ_max = 9). Every expectation comes from numpy eigenvalues of the
candidate matrices Ω − z_i z_iᵀ + v vᵀ, not from the stack's own arithmetic.
"""

from __future__ import annotations

import numpy as np
import pytest
from oracles import basis

from clmpc_app.core.history_stack import HistoryStack

EPS = 1e-13
S = np.array([1.0, np.sqrt(1.0 + EPS), 2.0, 2.0, 2.5, 3.0])


def orthogonal(rng):
    return np.linalg.qr(rng.normal(size=(6, 6)))[0]


def nearly_repeated_stack(seed=1):
    """A full stack (capacity 6, raw columns) whose Ω has λ₁ ≈ λ₂ and the columns of Z."""
    rng = np.random.default_rng(seed)
    u, v = orthogonal(rng), orthogonal(rng)
    z = u @ np.diag(S) @ v.T
    stack = HistoryStack(6, normalize=False, novelty_tol=0.0)
    for j in range(6):
        assert stack.offer(z[:, j], float(j))
    assert stack.full_rank and stack.count == 6
    return stack, z


def best_replacement_lambda(z, x):
    """max over slots i of λ_min(Ω − z_i z_iᵀ + x xᵀ), by numpy."""
    omega = z @ z.T
    return max(np.linalg.eigvalsh(omega + np.outer(x, x) - np.outer(zi, zi))[0] for zi in z.T)


def aligned_offer(z, j, factor=1.5):
    """A point whose components on the two bottom eigenvectors of Ω are ``factor`` times those
    of column j and whose other components are zero: the 2 × 2 interlacing screen passes slot
    j alone, but the point drops column j's other directions."""
    _, q = np.linalg.eigh(z @ z.T)
    zh = q.T @ z[:, j]
    vh = np.zeros(6)
    vh[:2] = factor * zh[:2]
    return q @ vh


def test_the_construction_has_a_nearly_repeated_smallest_eigenvalue():
    stack, z = nearly_repeated_stack()
    lam = np.linalg.eigvalsh(z @ z.T)
    assert lam[0] == pytest.approx(1.0, abs=1e-12)
    assert 0.0 < lam[1] - lam[0] <= 1e-12 * lam[-1]
    assert stack.sigma_min == pytest.approx(1.0, abs=1e-12)
    assert stack.sigma_min == pytest.approx(stack.sigma_min_of_z(), abs=1e-12)


@pytest.mark.parametrize("j", [0, 1, 2, 4, 5])
def test_a_lowering_replacement_is_refused_when_the_smallest_eigenvalue_is_repeated(j):
    stack, z = nearly_repeated_stack()
    x = aligned_offer(z, j)
    best = best_replacement_lambda(z, x)
    assert np.sqrt(best) < stack.sigma_min - 1e-3      # every slot would lower σ_min
    before = (stack.sigma_min, stack.z.copy(), stack.dhat.copy(), stack.version)
    assert not stack.offer(x, 99.0)
    assert stack.sigma_min == before[0]
    np.testing.assert_array_equal(stack.z, before[1])
    np.testing.assert_array_equal(stack.dhat, before[2])
    assert stack.version == before[3]
    assert stack.sigma_min == pytest.approx(stack.sigma_min_of_z(), abs=1e-12)


def test_in_the_repeated_case_the_screen_hands_its_survivor_to_the_eigenvalues():
    """The screen passes the aligned slot (interlacing cannot exclude it) and marks the
    result uncertain, so the replacement computes eigenvalues instead of storing blindly."""
    stack, z = nearly_repeated_stack()
    x = aligned_offer(z, 1)
    slots, certain = stack._screen(tuple(x.tolist()), 1.0)
    assert slots == [1] and certain is False


@pytest.mark.parametrize("seed", range(2))
def test_sigma_min_never_falls_in_the_repeated_case(seed):
    """Random aligned and unaligned offers: σ_min never falls and stays equal to the SVD of
    the stored columns; an offer whose best slot (numpy) lowers σ_min is refused. With λ₁
    doubled no rank-one swap can lift it past λ₂ (interlacing), so nothing rises by more
    than that gap: the test checks that bound too, and expects no stored offer to matter."""
    stack, _ = nearly_repeated_stack(seed + 10)
    rng = np.random.default_rng(seed)
    for k in range(40):
        z = stack.z[:, : stack.count].copy()
        x = aligned_offer(z, k % 6, factor=rng.uniform(1.05, 2.0)) if k % 2 else \
            rng.normal(size=6) * 1.5
        old = stack.sigma_min
        lam2 = np.linalg.eigvalsh(z @ z.T)[1]
        best = np.sqrt(max(best_replacement_lambda(z, x), 0.0))
        got = stack.offer(x, 0.0)
        if best < old - 1e-9:
            assert not got
        assert stack.sigma_min >= old
        assert stack.sigma_min ** 2 <= lam2 + 1e-12
        assert stack.sigma_min == pytest.approx(stack.sigma_min_of_z(), rel=1e-9)


# ------------------------------------------------------------------ settings and the SVD check
def test_settings_retune_and_the_svd_check_below_full_rank():
    from clmpc_app.core.history_stack import StackSettings
    from clmpc_app.core.params import Params

    settings = StackSettings.from_params(Params({"adaptive.stack_size": 12,
                                                 "adaptive.rank_tol": 0.2,
                                                 "adaptive.novelty_tol": 0.3,
                                                 "adaptive.normalize": False}))
    assert settings == StackSettings(12, 0.2, 0.3, False)
    stack = HistoryStack.from_settings(settings)
    assert (stack.capacity, stack.m, stack.rank_tol, stack.novelty_tol, stack.normalize) == (
        12, 6, 0.2, 0.3, False)
    assert stack.z.shape == (6, 12)
    assert stack.sigma_min_of_z() == 0.0                 # empty
    e = np.eye(6)
    for i in range(3):
        assert stack.offer(e[i], 0.0)
    assert stack.sigma_min_of_z() == 0.0 == stack.sigma_min   # below full rank: 0, not σ₃
    assert np.linalg.svd(stack.zn[:, :3], compute_uv=False)[-1] == pytest.approx(1.0)
    # retune: new tolerances from the next offer on, capacity and normalization kept
    stack.retune(StackSettings(50, 0.9, 0.0, True))
    assert (stack.rank_tol, stack.novelty_tol) == (0.9, 0.0)
    assert (stack.capacity, stack.normalize) == (12, False)
    assert not stack.offer(e[3] + 0.5 * e[0], 0.0)       # 0.89 of its norm is new: < 0.9
    assert stack.offer(e[3], 0.0)


# ------------------------------------------------------------------ the screen's margin
def random_full_stack(seed=0):
    rng = np.random.default_rng(seed)
    stack = HistoryStack(10, novelty_tol=0.0, normalize=False)
    for _ in range(300):
        stack.offer(basis(*rng.uniform(-1.2, 1.2, size=2)), 0.0)
    assert stack.full_rank and stack.count == 10
    return stack


def replacement_gains(stack, v):
    """λ_min(Ω − z_i z_iᵀ + v vᵀ) − λ_min(Ω) for every slot i, by numpy."""
    zn = stack.zn[:, : stack.count]
    omega = zn @ zn.T
    lam1 = np.linalg.eigvalsh(omega)[0]
    return np.array([np.linalg.eigvalsh(omega + np.outer(v, v) - np.outer(z, z))[0] - lam1
                     for z in zn.T])


def borderline_offer(stack, slot=3):
    """v(θ) = 1.001 z_slot + θ q_max, and θ* where replacing ``slot`` by v stops raising λ₁
    (bisection on the numpy gain): offers near θ* change σ_min by about 1e-12."""
    zn = stack.zn[:, : stack.count]
    q_max = np.linalg.eigh(zn @ zn.T)[1][:, -1]
    z = zn[:, slot]

    def v(theta):
        return 1.001 * z + theta * q_max

    a, b = 0.0, 1.0
    assert replacement_gains(stack, v(a))[slot] > 0 > replacement_gains(stack, v(b))[slot]
    for _ in range(60):
        m = 0.5 * (a + b)
        a, b = (m, b) if replacement_gains(stack, v(m))[slot] > 0 else (a, m)
    return v, b


@pytest.mark.parametrize(("offset", "raises"), [(-1e-8, True), (1e-8, False)])
def test_a_replacement_inside_the_screens_margin_is_decided_by_eigenvalues(offset, raises):
    """Within the screen's margin (z_iᵀA⁻¹z_i within 1e-9 of 1) the slot goes to the
    eigenvalue test: stored if it raises σ_min by however little, refused if it lowers it."""
    stack = random_full_stack()
    v, theta = borderline_offer(stack)
    x = v(theta + offset)
    gains = replacement_gains(stack, x)
    assert 1e-13 < abs(gains.max()) < 1e-10           # borderline for every slot
    assert (gains.max() > 0) == raises and int(np.argmax(gains)) == 3
    old, lam1 = stack.sigma_min, stack.sigma_min ** 2
    version = stack.version
    assert stack.offer(x, 1.0) == raises
    if raises:
        assert stack.sigma_min > old
        assert stack.sigma_min ** 2 == pytest.approx(lam1 + gains.max(), rel=0, abs=1e-14)
        np.testing.assert_array_equal(stack.z[:, 3], x)
    else:
        assert stack.sigma_min == old and stack.version == version


@pytest.mark.parametrize("seed", range(3))
def test_offer_reports_exactly_whether_the_data_changed(seed):
    """True from offer ⇔ the stored data changed (every path: rank growth, append, the
    single clear slot, the eigenvalue decision); a stored replacement raised σ_min."""
    stack = HistoryStack(8, novelty_tol=0.0)
    rng = np.random.default_rng(seed + 100)
    replaced = 0
    for _ in range(300):
        x = basis(*rng.uniform(-1.3, 1.3, size=2))
        before_z, before_version, old = stack.z.copy(), stack.version, stack.sigma_min
        full = stack.count == stack.capacity
        stored = stack.offer(x, 0.5)
        assert stored == (stack.version != before_version)
        assert stored == (not np.array_equal(stack.z, before_z))
        if stored and full:
            replaced += 1
            assert stack.replaced and stack.sigma_min > old
        elif stored:
            assert not stack.replaced and stack.newest == stack.count - 1   # appended
    assert replaced >= 3


def test_gram_lambda_min_is_that_of_the_raw_stored_regressors():
    stack = HistoryStack(10)                   # normalized judging, raw Gram matrix
    rng = np.random.default_rng(4)
    while not stack.full_rank:
        assert stack.gram_lambda_min() == 0.0
        stack.offer(basis(*rng.uniform(-1.2, 1.2, size=2)), 0.0)
    for _ in range(50):
        stack.offer(basis(*rng.uniform(-1.2, 1.2, size=2)), 0.0)
        z = stack.z[:, : stack.count]
        want = np.linalg.eigvalsh(z @ z.T)[0]
        assert 0.0 < want < 1.0                 # small: a clamp at 1 or λ₂ would show
        assert stack.gram_lambda_min() == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("full", [False, True])
def test_zero_and_non_finite_points_are_refused(full):
    stack = random_full_stack() if full else HistoryStack(10)
    good = basis(0.3, -0.4)
    state = (stack.count, stack.version, stack.z.copy())
    for x, d in [(np.zeros(6), 0.0), (np.full(6, np.inf), 0.0), (np.full(6, np.nan), 0.0),
                 (np.r_[np.inf, np.zeros(5)], 0.0), (good, np.nan), (good, np.inf)]:
        assert stack.offer(x, d) is False
        assert (stack.count, stack.version) == state[:2]
        np.testing.assert_array_equal(stack.z, state[2])
    assert stack.offer(good, 0.0) or full        # a finite point is still taken when new


def test_below_full_rank_only_the_rank_test_applies():
    """The novelty test starts at full rank: below it a point close to the last stored one
    is stored if it adds a direction (novelty_tol above rank_tol makes the two differ)."""
    stack = HistoryStack(10, rank_tol=0.1, novelty_tol=0.5)
    e = np.eye(6)
    assert stack.offer(e[0], 0.0)
    x = e[0] + 0.3 * e[1]                     # 29 % of it is new, 29 % from the last point
    assert np.linalg.norm(x - e[0]) < 0.5 * np.linalg.norm(x)
    assert stack.offer(x, 0.0) and stack.rank == 2


def test_rank_and_novelty_thresholds_on_the_boundary():
    """Exactly rank_tol of the norm is not a new direction ("exceeds"); exactly novelty_tol
    away from the last point is novel ("at least"). Raw integer columns make both exact."""
    stack = HistoryStack(10, rank_tol=0.8, novelty_tol=0.8, normalize=False)
    e = np.eye(6)
    assert stack.offer(3.0 * e[0], 0.0)
    assert not stack.offer(3.0 * e[0] + 4.0 * e[1], 0.0)     # residual 4 = 0.8 · 5
    assert stack.offer(3.0 * e[0] + 4.5 * e[1], 0.0)         # residual above 0.8 of the norm
    stack = HistoryStack(10, rank_tol=0.1, novelty_tol=0.8, normalize=False)
    for i in (1, 2, 3, 4, 5):
        assert stack.offer(e[i], 0.0)
    assert stack.offer(3.0 * e[0], 0.0) and stack.full_rank and stack.count == 6
    assert stack.offer(3.0 * e[0] + 4.0 * e[1], 0.0)         # ‖x − last‖ = 4 = 0.8 · 5
    assert stack.count == 7
    assert not stack.offer(3.0 * e[0] + 4.0 * e[1] + 0.1 * e[2], 0.0)   # close to the last
