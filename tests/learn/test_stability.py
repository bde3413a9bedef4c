"""dspolicy.learn.stability: condition (41), its round-off tolerance, the chart and the projection.

docs/method.md, sections 2.3 and 2.4.  The judge is always computed here:
``np.linalg.eigvalsh(A + A^T)`` and ``b + A x_g``, never the functions under test.
"""

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from dspolicy._jax import jax, jnp
from dspolicy.learn import stability
from dspolicy.learn.stability import (
    A_from_chart,
    chart_from_A,
    component_holds,
    holds,
    project,
    strictly_inside,
)

_A_from_chart_j = jax.jit(functools.partial(A_from_chart, xp=jnp))
_tril_j = jax.jit(stability.tril_from_packed, static_argnums=1, static_argnames="xp")
_triu1_j = jax.jit(stability.triu1_from_packed, static_argnums=1, static_argnames="xp")


def lam_max(A):
    """The oracle: ``lambda_max(A_k + A_k^T)`` of each matrix."""
    A = np.asarray(A, float)
    return np.linalg.eigvalsh(A + np.swapaxes(A, -1, -2))[..., -1]


def tol_rule(A):
    """The tolerance of section 2.3: ``1e-9 (1 + max |A|)`` over all entries of a model."""
    return 1e-9 * (1.0 + np.max(np.abs(A)))


def with_sym_eig(lams, other=-10.0, seed=0):
    """Matrices (K, 2, 2) with ``lambda_max(A + A^T) = lams[k]`` exactly (in real arithmetic), a
    rotated symmetric part and a skew part; ``max |A|`` is set by ``other``."""
    rng = np.random.default_rng(seed)
    out = []
    for lam in lams:
        c, s = np.cos(0.3), np.sin(0.3)
        R = np.array([[c, -s], [s, c]])
        W = rng.normal()
        out.append(R @ np.diag([0.5 * lam, other]) @ R.T + np.array([[0.0, W], [-W, 0.0]]))
    return np.array(out)


def diag_model(lams, other=-10.0):
    """Diagonal (K, 2, 2) matrices: ``lambda_max(A + A^T) = lams[k]`` to the last bit, ``max|A| = |other|``."""
    return np.array([np.diag([0.5 * lam, other]) for lam in lams])


# --------------------------------------------------------------------------
# sym, skew, sym_eig_max, tolerance
# --------------------------------------------------------------------------


def test_sym_and_skew_closed_form():
    A = np.array([[1.0, 2.0], [4.0, 3.0]])
    np.testing.assert_array_equal(stability.sym(A), [[1.0, 3.0], [3.0, 3.0]])
    np.testing.assert_array_equal(stability.skew(A), [[0.0, -1.0], [1.0, 0.0]])


def test_sym_and_skew_split_batches():
    A = np.random.default_rng(0).normal(size=(2, 3, 4, 4))
    S, W = stability.sym(A), stability.skew(A)
    np.testing.assert_allclose(S + W, A, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(S, np.swapaxes(S, -1, -2))
    np.testing.assert_array_equal(W, -np.swapaxes(W, -1, -2))


def test_sym_eig_max_matches_eigvalsh():
    A = np.random.default_rng(1).normal(size=(2, 3, 3, 3))
    np.testing.assert_allclose(stability.sym_eig_max(A), lam_max(A), rtol=1e-14, atol=1e-14, strict=True)
    # the skew part does not count: diag(-1, -3) plus a rotation
    np.testing.assert_allclose(stability.sym_eig_max(np.array([[-1.0, 5.0], [-5.0, -3.0]])), -2.0, rtol=1e-15)


def test_sym_eig_max_is_nan_where_not_finite():
    A = np.random.default_rng(2).normal(size=(4, 2, 2))
    A[1, 0, 1] = np.nan
    A[3, 1, 1] = np.inf
    out = stability.sym_eig_max(A)
    assert np.isnan(out[1]) and np.isnan(out[3])
    np.testing.assert_allclose(out[[0, 2]], lam_max(A[[0, 2]]), rtol=1e-14)


def test_tolerance_rule():
    assert stability.ROUNDOFF == 1e-9
    A = np.zeros((2, 3, 2, 2))  # two models of three components
    A[0, 1, 0, 1] = -7.0
    A[1, 2, 1, 0] = 0.5
    np.testing.assert_allclose(stability.tolerance(A), [8e-9, 1.5e-9], rtol=1e-15, strict=True)


# --------------------------------------------------------------------------
# component_holds / holds: the tolerance at its boundary
# --------------------------------------------------------------------------


@pytest.mark.parametrize("eps", [0.1, 1e-3])
def test_component_holds_at_the_boundary_of_the_tolerance(eps):
    # max |A| = 10, so tol = 1.1e-8; lambda_max(A + A^T) is exact for diagonal A
    tol = 1.1e-8
    lams = [-eps, -eps + 0.5 * tol, -eps + 2.0 * tol, -eps - 1.0, -eps + 1e-3]
    A = diag_model(lams)
    np.testing.assert_array_equal(lam_max(A), lams)
    np.testing.assert_allclose(tol_rule(A), tol, rtol=1e-15)
    np.testing.assert_array_equal(component_holds(A, eps), [True, True, False, True, False])
    assert not holds(A, eps)
    assert holds(A[[0, 1, 3]], eps)


def test_component_holds_needs_a_negative_eigenvalue_even_without_margin():
    # eps = 0: within the tolerance but >= 0 is not stable; below 0 by less than tol is
    tol = 1.1e-8
    A = diag_model([0.5 * tol, 0.0, -0.5 * tol, -1.0])
    np.testing.assert_array_equal(component_holds(A, 0.0), [False, False, True, True])


def test_component_holds_on_rotated_matrices_matches_the_oracle():
    eps = 0.05
    lams = [-eps - 1e-6, -eps + 1e-6, -0.5, 0.2]
    A = with_sym_eig(lams)
    np.testing.assert_allclose(lam_max(A), lams, rtol=0, atol=1e-13)
    expected = lam_max(A) <= -eps + tol_rule(A)
    np.testing.assert_array_equal(expected, [True, False, True, False])
    np.testing.assert_array_equal(component_holds(A, eps), expected)


def test_holds_per_model_of_a_batch():
    rng = np.random.default_rng(3)
    eps = 0.01
    A = rng.normal(size=(40, 2, 3, 3)) - 1.5 * np.eye(3)  # some models stable, some not
    expected = np.all(lam_max(A) <= -eps + 1e-9 * (1 + np.abs(A).max(axis=(1, 2, 3)))[:, None], axis=1)
    assert 0 < expected.sum() < len(expected)  # both kinds occur
    np.testing.assert_array_equal(holds(A, eps), expected)


def test_not_finite_components_never_hold():
    A = diag_model([-1.0, -1.0, -1.0])
    A[1, 0, 0] = np.nan
    assert not component_holds(A, 0.1)[1]
    assert not holds(A, 0.1)
    A[1, 0, 0] = -np.inf
    assert not holds(A, 0.1)


# --------------------------------------------------------------------------
# bias_residual and report: both parts of (41)
# --------------------------------------------------------------------------


def test_bias_residual_closed_form():
    A = np.array([[[-1.0, 0.0], [0.0, -2.0]], [[-3.0, 1.0], [0.0, -1.0]]])
    xg = np.array([1.0, 2.0])
    b = np.array([[1.0, 4.0 + 3.0], [1.0 + 4.0, 2.0]])  # A x_g = (-1, -4), (-1, -2); b + A x_g = (0, 3), (4, 0)
    assert stability.bias_residual(A, b, xg) == 4.0


def test_bias_tied_at_its_boundary():
    # b_k = -A_k x_g up to tol(A) (1 + |x_g|); |x_g| = 5, max|A| = 10: bound 1.1e-8 * 6
    A = diag_model([-1.0, -2.0])
    xg = np.array([3.0, -4.0])
    bound = 1.1e-8 * 6.0
    for factor, tied in [(0.0, True), (0.5, True), (0.99, True), (2.0, False), (1e6, False)]:
        b = -np.einsum("kij,j->ki", A, xg)
        b[1, 1] += factor * bound
        assert bool(stability.bias_tied(A, b, xg)) is tied, factor


def test_report_values_match_the_oracle():
    A = with_sym_eig([-0.3, -0.05, -2.0], seed=4)
    xg = np.array([3.0, -4.0])
    b = -np.einsum("kij,j->ki", A, xg) + np.array([[0.0, 0.0], [1e-3, 0.0], [0.0, -2e-3]])
    rep = stability.report(A, b, xg, eps=0.01)
    assert rep.max_sym_eig == pytest.approx(np.max(lam_max(A)), abs=1e-14)
    assert rep.max_bias_residual == pytest.approx(np.max(np.linalg.norm(b + np.einsum("kij,j->ki", A, xg), axis=1)),
                                                  rel=1e-12)
    assert rep.eps == 0.01 and isinstance(rep.eps, float)
    assert rep.stable is False  # the residual 2e-3 is far above the tolerance
    assert rep.as_dict() == {"max_sym_eig": rep.max_sym_eig, "max_bias_residual": rep.max_bias_residual,
                             "eps": 0.01, "stable": False, "lyapunov": "identity"}


def test_report_bias_tolerance_at_its_boundary():
    # stable when |b + A x_g| <= tol(A) (1 + |x_g|); |x_g| = 5, max|A| = 10: bound 1.1e-8 * 6
    A = diag_model([-1.0, -2.0])
    xg = np.array([3.0, -4.0])
    bound = 1.1e-8 * 6.0
    for factor, stable in [(0.0, True), (0.5, True), (2.0, False)]:
        b = -np.einsum("kij,j->ki", A, xg)
        b[1, 0] += factor * bound
        rep = stability.report(A, b, xg, eps=0.5)
        assert rep.stable is stable, factor
    # the eigenvalue part with the margin: lambda_max = -1 fails eps = 1.5
    assert stability.report(A, -np.einsum("kij,j->ki", A, xg), xg, eps=1.5).stable is False


# --------------------------------------------------------------------------
# strictly_inside and project
# --------------------------------------------------------------------------


def test_strictly_inside_at_its_threshold():
    # lambda_min(-(sym(A) + eps/2 I)) > 1e-12 (1 + max|A|); here 1 + max|A| = 6
    eps = 0.1
    t = 1e-12 * 6.0
    A = np.array([np.diag([-0.5 * eps - f * t, -5.0]) for f in (0.0, 0.5, 2.0, 1e6)])
    np.testing.assert_array_equal(strictly_inside(A, eps), [False, False, True, True])
    # batched over policies: (P, K, d, d) -> (P, K)
    np.testing.assert_array_equal(strictly_inside(np.stack([A, A[::-1]]), eps),
                                  [[False, False, True, True], [True, True, False, False]])


@settings(max_examples=25, deadline=None)
@given(d=st.integers(1, 4), seed=st.integers(0, 2**32 - 1), eps=st.floats(1e-4, 1.0),
       size=st.floats(1e-3, 1e3))
def test_project_satisfies_margin(d, seed, eps, size):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(3, d, d)) * size
    slack = 1e-9
    P = project(A, eps, slack)
    tol = 1e-12 * (1 + np.abs(A).max())
    assert np.max(lam_max(P)) <= -(eps + 2 * slack) + tol
    # the skew-symmetric part is kept
    np.testing.assert_allclose(P - np.swapaxes(P, 1, 2), A - np.swapaxes(A, 1, 2), rtol=0, atol=tol)
    # idempotent
    np.testing.assert_allclose(project(P, eps, slack), P, rtol=0, atol=10 * tol)
    # and the chart of the projection reproduces it
    L, N = chart_from_A(A, eps, slack)
    np.testing.assert_allclose(A_from_chart(L, N, eps), P, rtol=0, atol=1e-9 * (1 + np.abs(A).max()))


def test_project_leaves_stable_matrices_unchanged():
    rng = np.random.default_rng(0)
    eps = 0.05
    M = rng.normal(size=(6, 3, 3))
    S = -(M @ np.swapaxes(M, 1, 2) + (0.5 * eps + 1e-3) * np.eye(3))
    W = rng.normal(size=(6, 3, 3))
    A = S + W - np.swapaxes(W, 1, 2)
    np.testing.assert_allclose(project(A, eps), A, rtol=0, atol=1e-13)


def test_project_clips_the_symmetric_eigenvalues():
    # sym(A) = diag(2, -3, -0.01): eigenvalues above -(eps/2 + slack) are clipped to it
    eps, slack = 0.1, 1e-3
    A = np.diag([2.0, -3.0, -0.01]) + np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 2.0], [0.0, -2.0, 0.0]])
    c = -(0.5 * eps + slack)
    expected = np.diag([c, -3.0, c]) + np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 2.0], [0.0, -2.0, 0.0]])
    np.testing.assert_allclose(project(A[None], eps, slack)[0], expected, rtol=0, atol=1e-14)


def test_project_is_nearest_in_frobenius():
    rng = np.random.default_rng(1)
    eps, slack = 0.1, 1e-9
    A = rng.normal(size=(1, 3, 3)) * 2
    P = project(A, eps, slack)
    best = np.linalg.norm(P - A)
    for _ in range(300):
        B = project(P + rng.normal(size=P.shape) * 0.3, eps, slack)  # random feasible
        assert np.max(lam_max(B)) <= -eps
        assert np.linalg.norm(B - A) >= best - 1e-12


# --------------------------------------------------------------------------
# the chart
# --------------------------------------------------------------------------


@pytest.mark.parametrize("d, expected", [(1, (1, 0)), (2, (3, 1)), (3, (6, 3)), (4, (10, 6))])
def test_n_chart_params(d, expected):
    assert stability.n_chart_params(d) == expected
    assert sum(expected) == d * d


@pytest.mark.parametrize("d", [1, 2, 3])
def test_packed_triangles_follow_numpy_index_order(d):
    m, m1 = stability.n_chart_params(d)
    v = np.arange(1.0, m + 1)
    u = np.arange(1.0, m1 + 1)
    L = np.zeros((d, d))
    L[np.tril_indices(d)] = v
    U = np.zeros((d, d))
    U[np.triu_indices(d, k=1)] = u
    np.testing.assert_array_equal(stability.tril_from_packed(v, d), L)
    np.testing.assert_array_equal(stability.triu1_from_packed(u, d), U)
    np.testing.assert_array_equal(np.asarray(_tril_j(jnp.asarray(v), d, xp=jnp)), L)
    np.testing.assert_array_equal(np.asarray(_triu1_j(jnp.asarray(u), d, xp=jnp)), U)
    # batched leading axes
    np.testing.assert_array_equal(stability.tril_from_packed(np.stack([v, 2 * v]), d), np.stack([L, 2 * L]))


def test_A_from_chart_closed_form():
    # d = 2: L = [[1, 0], [2, 3]], N = [[0, 4], [0, 0]]
    A = A_from_chart(np.array([[1.0, 2.0, 3.0]]), np.array([[4.0]]), 0.5)
    LLt = np.array([[1.0, 2.0], [2.0, 13.0]])
    expected = -(LLt + 0.25 * np.eye(2)) + np.array([[0.0, 4.0], [-4.0, 0.0]])
    np.testing.assert_allclose(A[0], expected, rtol=1e-15)
    np.testing.assert_allclose(A[0] + A[0].T, -2 * LLt - 0.5 * np.eye(2), rtol=1e-15)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_A_from_chart_numpy_and_jax_agree(d):
    rng = np.random.default_rng(d)
    m, m1 = stability.n_chart_params(d)
    L, N = rng.normal(size=(2, 4, m)) * 3, rng.normal(size=(2, 4, m1)) * 3  # (P, K, .)
    A = A_from_chart(L, N, 0.02)
    assert A.shape == (2, 4, d, d)
    np.testing.assert_allclose(np.asarray(_A_from_chart_j(jnp.asarray(L), jnp.asarray(N), 0.02)), A,
                               rtol=1e-14, atol=1e-14)


finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@st.composite
def charts(draw):
    K = draw(st.integers(1, 4))
    d = draw(st.integers(1, 4))
    m, m1 = stability.n_chart_params(d)
    L = draw(hnp.arrays(np.float64, (K, m), elements=finite))
    N = draw(hnp.arrays(np.float64, (K, m1), elements=finite))
    eps = draw(st.floats(0.0, 10.0))
    return L, N, eps


@settings(max_examples=100, deadline=None)
@given(charts())
def test_any_finite_chart_gives_the_margin(chart):
    L, N, eps = chart
    A = A_from_chart(L, N, eps)
    assert np.all(np.isfinite(A))
    assert np.max(lam_max(A)) <= -eps + tol_rule(A)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_chart_round_trip_on_stable_matrices(d):
    rng = np.random.default_rng(d)
    K, eps = 4, 0.1
    m, m1 = stability.n_chart_params(d)
    L = rng.normal(size=(K, m))
    diag = [i * (i + 1) // 2 + i for i in range(d)]  # packed positions of L_ii
    L[:, diag] = np.abs(L[:, diag]) + 0.3  # positive diagonal, away from 0
    N = rng.normal(size=(K, m1)) * 3
    A = A_from_chart(L, N, eps)
    L2, N2 = chart_from_A(A, eps)
    np.testing.assert_allclose(L2, L, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(N2, N, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(A_from_chart(L2, N2, eps), A, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("d", [1, 2, 3])
def test_chart_from_A_then_A_from_chart_is_identity_on_stable(d):
    # any matrix whose symmetric part is <= -(eps/2 + margin) I, skew part arbitrary
    rng = np.random.default_rng(10 + d)
    eps = 0.02
    M = rng.normal(size=(5, d, d))
    S = -(M @ np.swapaxes(M, 1, 2) + (0.5 * eps + 0.1) * np.eye(d))
    W = rng.normal(size=(5, d, d)) * 5
    A = S + (W - np.swapaxes(W, 1, 2))
    L, N = chart_from_A(A, eps)
    np.testing.assert_allclose(A_from_chart(L, N, eps), A, rtol=1e-11, atol=1e-11)


def test_chart_from_A_on_the_boundary_and_outside():
    # sym(A) = -(eps/2) I (L would be 0, no Cholesky factor) and an unstable A: the projection
    # with the slack makes the chart exist, and the result keeps the margin
    eps, slack = 0.2, 1e-6
    W = np.array([[0.0, 3.0], [-3.0, 0.0]])
    A = np.stack([-0.5 * eps * np.eye(2) + W, np.eye(2) + W])
    L, N = chart_from_A(A, eps, slack)
    B = A_from_chart(L, N, eps)
    np.testing.assert_allclose(lam_max(B), -eps - 2 * slack, rtol=0, atol=1e-12)
    np.testing.assert_allclose(B - B.transpose(0, 2, 1), A - A.transpose(0, 2, 1), rtol=0, atol=1e-14)
