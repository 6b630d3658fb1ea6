"""Algorithm 1 (randomisation with exact line searches): afdmpc.solvers.randomization."""

from __future__ import annotations

import time

import numpy as np
import pytest

from afdmpc.errors import ProblemError
from afdmpc.solvers.problem import DiscriminationProblem
from afdmpc.solvers.randomization import (
    factor_relaxation,
    line_minimum,
    randomize,
    randomize_reference,
)


def random_problem(rng, n=4, K=3, L=0, box=True, indefinite=False):
    """A random instance of the nonconvex problem (bounded polytope)."""
    M = rng.standard_normal((n, n))
    Q_J = M.T @ M * rng.uniform(0.1, 2.0)
    if indefinite:
        Q_J = Q_J - 0.5 * np.trace(Q_J) / n * np.eye(n)
    terms = []
    for _ in range(K):
        B = rng.standard_normal((n, n))
        terms.append((B.T @ B * rng.uniform(0.2, 2.0), rng.standard_normal(n), rng.standard_normal()))
    if box:
        Q_c = np.eye(n) / rng.uniform(0.5, 2.0, n)[:, None]
        q_c = rng.uniform(-0.3, 0.3, n)
    else:  # a box plus general rows
        Q_c = np.vstack([np.eye(n) / 2.0, rng.standard_normal((n, n)) / 2.0])
        q_c = np.concatenate([np.zeros(n), rng.uniform(-0.3, 0.3, n)])
    separation = []
    for _ in range(L):
        B = rng.standard_normal((n, n))
        separation.append((B.T @ B, 0.1 * rng.standard_normal(n), rng.uniform(-1.0, 0.5)))
    return DiscriminationProblem(Q_J=Q_J, q_J=rng.standard_normal(n), terms=terms, Q_c=Q_c, q_c=q_c,
                                 separation=separation)


def random_relaxation(rng, problem, rank=3):
    """A matrix of the relaxation's shape: ``[[phi phi' + S, phi], [phi', 1]]`` with phi feasible."""
    n = problem.n
    phi = np.zeros(n)
    for _ in range(1000):  # a point of the polytope (not necessarily of the separation set)
        phi = rng.uniform(-0.8, 0.8, n)
        if np.max(np.abs(problem.Q_c @ phi + problem.q_c)) <= 1.0:
            break
    F = rng.standard_normal((n, rank)) * 0.5
    U = np.empty((n + 1, n + 1))
    U[:n, :n] = np.outer(phi, phi) + F @ F.T
    U[:n, n] = phi
    U[n, :n] = phi
    U[n, n] = 1.0
    return U


def grid_minimum(problem, phi, d, points=200_001):
    """Dense search along ``phi + a d``: min of f over the feasible grid points, spacing, largest step of f.

    Each quadratic is a scalar quadratic of ``a`` along the line; its three coefficients are
    checked against the problem's own functions on a few points, then used on the whole grid.
    """
    # an a-range that holds the whole polytope interval: every row bounds |a e_j| by 2 + |g0_j|
    e = problem.Q_c @ d
    g0 = problem.Q_c @ phi + problem.q_c
    moving = np.abs(e) > 0
    reach = np.min((2.0 + np.abs(g0))[moving] / np.abs(e)[moving])
    a = np.linspace(-reach, reach, points)
    feasible = np.max(np.abs(g0[None, :] + a[:, None] * e[None, :]), axis=1) <= 1.0 + 1e-12

    def along(M, m, z):
        return (d @ M @ d) * a * a + 2.0 * (d @ (M @ phi + m)) * a + (phi @ M @ phi + 2.0 * m @ phi + z)

    sep = problem.separation
    for l in range(len(sep)):
        feasible &= along(sep.M[l], sep.m[l], sep.z[l]) >= 1.0
    values = along(problem.Q_J, problem.q_J, 0.0)
    terms = problem.terms
    if len(terms):
        values = values - np.min([along(terms.M[k], terms.m[k], terms.z[k]) for k in range(len(terms))],
                                 axis=0)
    sample = np.linspace(0, points - 1, 7).astype(int)
    np.testing.assert_allclose(values[sample], problem.objective(phi + a[sample, None] * d),
                               rtol=1e-9, atol=1e-9)
    if not feasible.any():
        return np.inf, a[1] - a[0], 0.0
    return float(values[feasible].min()), a[1] - a[0], float(np.max(np.abs(np.diff(values))))


@pytest.mark.parametrize("seed", range(12))
def test_exact_line_search_matches_dense_grid(seed):
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, n=int(rng.integers(2, 6)), K=int(rng.integers(1, 6)),
                             L=int(seed % 3 == 2), box=bool(seed % 2), indefinite=seed % 4 == 3)
    U = random_relaxation(rng, problem)
    phi, Phi = factor_relaxation(U, problem.n)
    for _ in range(3):
        d = Phi @ rng.standard_normal(problem.n)
        a, f = line_minimum(problem, phi, d)
        grid_min, spacing, slope = grid_minimum(problem, phi, d)
        if not np.isfinite(grid_min):
            continue
        assert np.isfinite(f)
        # never worse than the grid, and the grid is within its resolution of the exact minimum
        assert f <= grid_min + 1e-9 * (1.0 + abs(grid_min))
        assert f >= grid_min - slope - 1e-9
        u = phi + a * d
        assert problem.constraint_violation(u) <= 1e-9
        assert f == pytest.approx(problem.objective(u), rel=1e-10, abs=1e-10)


def test_line_search_without_terms_is_the_convex_minimum():
    # f = (u - 0.3)^2 along u = a (phi = 0, d = 1) on |u| <= 1: the minimiser is a = 0.3
    problem = DiscriminationProblem(Q_J=np.eye(1), q_J=np.array([-0.3]), Q_c=np.eye(1))
    a, f = line_minimum(problem, np.zeros(1), np.ones(1))
    assert a == pytest.approx(0.3, abs=1e-14)
    assert f == pytest.approx(-0.09, abs=1e-14)


def test_line_search_takes_a_kink_of_the_maximum():
    # f(u) = -min((u-1)^2, (u+1)^2) = max of two concave parabolas: minimum at the kink u = 0
    problem = DiscriminationProblem(
        Q_J=np.zeros((1, 1)), q_J=np.zeros(1),
        terms=[(np.eye(1), np.array([-1.0]), 1.0), (np.eye(1), np.array([1.0]), 1.0)],
        Q_c=np.eye(1) / 0.5,
    )
    a, f = line_minimum(problem, np.array([0.2]), np.ones(1))
    # on |u| <= 0.5: f(+-0.5) = -0.25, f(0) = -1 (both pieces are concave, the kink is the minimum)
    assert 0.2 + a == pytest.approx(0.0, abs=1e-14)
    assert f == pytest.approx(-1.0, abs=1e-14)


def test_line_search_respects_separation_intervals():
    # minimise u^2 subject to u^2 >= 0.25 on |u| <= 1: the minimisers are u = +-0.5
    problem = DiscriminationProblem(Q_J=np.eye(1), q_J=np.zeros(1), Q_c=np.eye(1),
                                    separation=[(4.0 * np.eye(1), np.zeros(1), 0.0)])
    a, f = line_minimum(problem, np.array([0.9]), np.ones(1))
    assert abs(0.9 + a) == pytest.approx(0.5, abs=1e-12)  # +-0.5 tie
    assert f == pytest.approx(0.25, abs=1e-12)
    # a line that never meets the constraint has no feasible point
    a, f = line_minimum(problem, np.array([0.0]), np.zeros(1))
    assert f == np.inf


@pytest.mark.parametrize("seed", range(6))
def test_vectorised_and_reference_agree(seed):
    rng = np.random.default_rng(100 + seed)
    problem = random_problem(rng, n=int(rng.integers(2, 7)), K=int(rng.integers(0, 6)), L=seed % 3,
                             box=bool(seed % 2))
    U = random_relaxation(rng, problem)
    fast = randomize(problem, U, 25, seed)
    slow = randomize_reference(problem, U, 25, seed)
    assert fast.n_draws == slow.n_draws == 25
    assert fast.n_feasible_draws == slow.n_feasible_draws
    assert fast.objective == pytest.approx(slow.objective, rel=1e-10, abs=1e-10)
    if fast.u is not None:
        np.testing.assert_allclose(fast.u, slow.u, atol=1e-8)
    np.testing.assert_allclose(fast.objectives, slow.objectives, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_every_returned_point_is_feasible_and_best_first(seed):
    rng = np.random.default_rng(200 + seed)
    problem = random_problem(rng, n=5, K=4, L=seed % 2, box=bool(seed % 3))
    U = random_relaxation(rng, problem)
    res = randomize(problem, U, 40, seed)
    assert res.points.shape[0] == res.objectives.size
    assert np.all(np.diff(res.objectives) >= 0.0)
    for p, value in zip(res.points, res.objectives, strict=True):
        assert problem.constraint_violation(p) <= 1e-9
        assert value == pytest.approx(problem.objective(p), rel=1e-9, abs=1e-9)
    if res.u is not None:
        assert res.objective == pytest.approx(float(problem.objective(res.u)), rel=1e-12, abs=1e-12)
        assert res.objective <= np.min(res.objectives) + 1e-9


def test_same_seed_same_result_and_generator_equivalent():
    rng = np.random.default_rng(7)
    problem = random_problem(rng, n=6, K=5)
    U = random_relaxation(rng, problem)
    a = randomize(problem, U, 30, 11)
    b = randomize(problem, U, 30, 11)
    c = randomize(problem, U, 30, np.random.default_rng(11))
    for other in (b, c):
        np.testing.assert_array_equal(a.u, other.u)
        assert a.objective == other.objective
        assert a.best_draw == other.best_draw
    d = randomize(problem, U, 30, 12)
    assert d.best_draw != a.best_draw or not np.array_equal(d.points, a.points)


def test_best_point_is_never_worse_than_phi():
    rng = np.random.default_rng(3)
    problem = random_problem(rng, n=5, K=4)
    U = random_relaxation(rng, problem)
    res = randomize(problem, U, 20, 0)
    assert res.phi_feasible
    assert res.objective <= res.phi_objective + 1e-12
    none = randomize(problem, U, 0, 0)
    assert none.n_draws == 0 and none.best_draw == -1
    np.testing.assert_array_equal(none.u, res.phi)


def test_rank_one_relaxation_returns_its_point():
    rng = np.random.default_rng(4)
    problem = random_problem(rng, n=4, K=2)
    phi = np.array([0.1, -0.2, 0.05, 0.3])
    x = np.append(phi, 1.0)
    res = randomize(problem, np.outer(x, x), 10, 0)
    np.testing.assert_allclose(res.u, phi, atol=1e-12)
    assert res.objective == pytest.approx(problem.objective(phi), abs=1e-12)


def test_slightly_infeasible_phi_is_clipped_to_the_polytope():
    # phi on the boundary of the box, 1e-9 outside (as an SDP solution may be): still usable
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=np.array([-5.0, 0.0]), Q_c=np.eye(2) / 2.0)
    phi = np.array([2.0 + 2e-9, 0.0])
    U = np.zeros((3, 3))
    U[:2, :2] = np.outer(phi, phi) + 0.1 * np.eye(2)
    U[:2, 2] = U[2, :2] = phi
    U[2, 2] = 1.0
    res = randomize(problem, U, 10, 0)
    assert res.phi_feasible
    assert problem.constraint_violation(res.u) <= 1e-7


def test_no_feasible_line():
    # the separation constraint u^2 >= 4 cannot hold on |u| <= 1
    problem = DiscriminationProblem(Q_J=np.eye(1), q_J=np.zeros(1), Q_c=np.eye(1),
                                    separation=[(0.25 * np.eye(1), np.zeros(1), 0.0)])
    U = np.array([[0.5, 0.0], [0.0, 1.0]])
    res = randomize(problem, U, 10, 0)
    assert res.u is None and res.objective == np.inf
    assert res.n_feasible_draws == 0 and res.best_draw is None
    assert not res.phi_feasible


def test_deadline_cuts_the_draws_in_chunks():
    rng = np.random.default_rng(5)
    problem = random_problem(rng, n=4, K=3)
    U = random_relaxation(rng, problem)
    res = randomize(problem, U, 100, 0, deadline=time.perf_counter() - 1.0, chunk=8)
    assert res.stopped_by_deadline
    assert res.n_draws == 8
    # the cut run searched the first draws of the same stream
    first = randomize(problem, U, 8, 0)
    np.testing.assert_array_equal(res.points, first.points)
    assert res.objective == first.objective


def test_user_errors():
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=np.zeros(2), Q_c=np.eye(2))
    with pytest.raises(ProblemError, match="^U:"):
        randomize(problem, np.eye(2), 5, 0)
    with pytest.raises(ProblemError, match="^U:"):
        randomize(problem, np.full((3, 3), np.nan), 5, 0)
    with pytest.raises(ProblemError, match="^n_draws:"):
        randomize(problem, np.eye(3), -1, 0)
    with pytest.raises(ProblemError, match="^phi, direction:"):
        line_minimum(problem, np.zeros(3), np.zeros(2))


def test_factor_reproduces_the_covariance():
    rng = np.random.default_rng(6)
    problem = random_problem(rng, n=5, K=1)
    U = random_relaxation(rng, problem, rank=2)
    phi, Phi = factor_relaxation(U, 5)
    np.testing.assert_allclose(phi, U[:5, 5])
    np.testing.assert_allclose(Phi @ Phi.T, U[:5, :5] - np.outer(phi, phi), atol=1e-12)
    # a slightly indefinite remainder (an inexact solve) is clipped, not propagated as NaN
    U2 = U.copy()
    U2[:5, :5] -= 1e-13 * np.eye(5)
    _, Phi2 = factor_relaxation(U2, 5)
    assert np.all(np.isfinite(Phi2))


def test_compiled_evaluations_match_the_problem():
    from afdmpc.solvers.randomization import objective_value, violation_value

    for seed in range(5):
        rng = np.random.default_rng(500 + seed)
        problem = random_problem(rng, n=4, K=seed, L=seed % 3, box=bool(seed % 2))
        for _ in range(5):
            u = rng.uniform(-3.0, 3.0, 4)
            assert objective_value(problem, u) == pytest.approx(float(problem.objective(u)), rel=1e-12,
                                                                abs=1e-12)
            assert max(violation_value(problem, u), 0.0) == pytest.approx(problem.constraint_violation(u),
                                                                          rel=1e-12, abs=1e-12)
