"""Global solution by SCIP: afdmpc.solvers.global_."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from scipy.optimize import minimize

from afdmpc.errors import SolverUnavailableError
from afdmpc.solvers.global_ import solve_global, variable_bounds
from afdmpc.solvers.problem import DiscriminationProblem

pytest.importorskip("pyscipopt")


def small_problem(rng, n, K, L=0, box=True):
    M = rng.standard_normal((n, n))
    Q_J = M.T @ M * rng.uniform(0.1, 1.0)
    terms = []
    for _ in range(K):
        B = rng.standard_normal((n, n))
        terms.append((B.T @ B * rng.uniform(0.2, 1.5), rng.standard_normal(n), rng.standard_normal()))
    if box:
        Q_c = np.eye(n) / rng.uniform(0.5, 1.5, n)[:, None]
        q_c = rng.uniform(-0.3, 0.3, n)
    else:
        Q_c = np.vstack([np.eye(n) / 1.5, rng.standard_normal((2, n)) / 2.0])
        q_c = np.concatenate([np.zeros(n), rng.uniform(-0.3, 0.3, 2)])
    separation = []
    for _ in range(L):
        B = rng.standard_normal((n, n))
        separation.append((B.T @ B, np.zeros(n), rng.uniform(-0.5, 0.5)))
    return DiscriminationProblem(Q_J=Q_J, q_J=rng.standard_normal(n), terms=terms, Q_c=Q_c, q_c=q_c,
                                 separation=separation)


def multistart_slsqp(problem, starts=60, seed=0):
    """Best local minimum of the epigraph form ``min J(u) - t, t <= q_k(u)`` from random starts (SLSQP).

    Independent of afdmpc's solvers: only the problem's data and scipy.
    """
    rng = np.random.default_rng(seed)
    n = problem.n
    lo, hi = variable_bounds(problem)
    terms, sep = problem.terms, problem.separation
    K = len(terms)
    nx = n + 1 if K else n

    def objective(x):
        u = x[:n]
        grad = np.zeros(nx)
        grad[:n] = 2.0 * (problem.Q_J @ u + problem.q_J)
        value = float(u @ problem.Q_J @ u + 2.0 * problem.q_J @ u)
        if K:
            grad[n] = -1.0
            value -= x[n]
        return value, grad

    def constraints(x):  # every entry >= 0
        u = x[:n]
        g = problem.Q_c @ u + problem.q_c
        parts = [1.0 - g, 1.0 + g]
        if K:
            parts.append(terms.values(u) - x[n])
        if len(sep):
            parts.append(sep.values(u) - 1.0)
        return np.concatenate(parts)

    def jacobian(x):
        u = x[:n]
        rows = [np.hstack([-problem.Q_c, np.zeros((problem.Q_c.shape[0], nx - n))]),
                np.hstack([problem.Q_c, np.zeros((problem.Q_c.shape[0], nx - n))])]
        if K:
            rows.append(np.hstack([2.0 * (terms.M @ u + terms.m), -np.ones((K, 1))]))
        if len(sep):
            rows.append(np.hstack([2.0 * (sep.M @ u + sep.m), np.zeros((len(sep), nx - n))]))
        return np.vstack(rows)

    cons = [{"type": "ineq", "fun": constraints, "jac": jacobian}]
    best = (np.inf, None)
    for _ in range(starts):
        u0 = rng.uniform(lo, hi)
        x0 = np.append(u0, float(terms.values(u0).min())) if K else u0
        res = minimize(objective, x0, jac=True, method="SLSQP", constraints=cons,
                       options={"ftol": 1e-13, "maxiter": 500})
        u = res.x[:n]
        if problem.constraint_violation(u) <= 1e-7:
            value = float(problem.objective(u))
            if value < best[0]:
                best = (value, u)
    return best


@pytest.mark.parametrize("seed", range(6))
def test_agrees_with_multistart_local_search(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 5))
    problem = small_problem(rng, n=n, K=int(rng.integers(1, 4)), L=int(seed == 5), box=seed % 2 == 0)
    res = solve_global(problem, time_limit_s=30.0)
    assert res.proved_optimal
    assert res.u is not None and problem.constraint_violation(res.u) <= 1e-7
    assert res.lower_bound <= res.objective + 1e-7 * (1.0 + abs(res.objective))
    value, _ = multistart_slsqp(problem, seed=seed)
    scale = 1.0 + abs(value)
    # never worse than the multistart search, and equal to it on instances this small
    assert res.objective <= value + 1e-7 * scale
    assert res.objective >= value - 1e-5 * scale


def test_known_optimum():
    # f(u) = -min((u-1)^2, (u+1)^2) on |u| <= 0.5: the maximum of two concave parabolas, min -1 at u = 0
    problem = DiscriminationProblem(
        Q_J=np.zeros((1, 1)), q_J=np.zeros(1),
        terms=[(np.eye(1), np.array([-1.0]), 1.0), (np.eye(1), np.array([1.0]), 1.0)],
        Q_c=np.eye(1) / 0.5,
    )
    res = solve_global(problem)
    assert res.proved_optimal
    assert res.u[0] == pytest.approx(0.0, abs=1e-6)
    assert res.objective == pytest.approx(-1.0, abs=1e-7)


def test_infeasible_separation():
    problem = DiscriminationProblem(Q_J=np.eye(1), q_J=np.zeros(1), Q_c=np.eye(1),
                                    separation=[(0.25 * np.eye(1), np.zeros(1), 0.0)])
    res = solve_global(problem)
    assert res.infeasible and res.u is None and not res.proved_optimal


def test_variable_bounds_from_box_rows_and_from_lps():
    box = DiscriminationProblem(Q_J=np.eye(2), q_J=np.zeros(2), Q_c=np.diag([0.5, -2.0]),
                                q_c=np.array([0.5, 0.0]))
    lo, hi = variable_bounds(box)
    np.testing.assert_allclose(lo, [-3.0, -0.5])
    np.testing.assert_allclose(hi, [1.0, 0.5])
    # a rotated square |u1 + u2| <= 1, |u1 - u2| <= 1: |u_i| <= 1 by LP
    rotated = DiscriminationProblem(Q_J=np.eye(2), q_J=np.zeros(2), Q_c=np.array([[1.0, 1.0], [1.0, -1.0]]))
    lo, hi = variable_bounds(rotated)
    np.testing.assert_allclose(lo, [-1.0, -1.0], atol=1e-9)
    np.testing.assert_allclose(hi, [1.0, 1.0], atol=1e-9)


def test_missing_pyscipopt_raises_with_an_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyscipopt", None)
    problem = DiscriminationProblem(Q_J=np.eye(1), q_J=np.zeros(1), Q_c=np.eye(1))
    with pytest.raises(SolverUnavailableError, match="^method: .*pip install pyscipopt"):
        solve_global(problem)


def test_empty_polytope_is_infeasible():
    # |u1 + u2| <= 1 and |u1 + u2 - 4| <= 1 cannot both hold
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=np.zeros(2), Q_c=np.array([[1.0, 1.0], [1.0, 1.0]]),
                                    q_c=np.array([0.0, -4.0]))
    res = solve_global(problem)
    assert res.infeasible and res.u is None
