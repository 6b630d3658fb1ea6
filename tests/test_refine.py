"""Convex-concave refinement: afdmpc.solvers.refine."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from afdmpc.errors import ProblemError
from afdmpc.solvers.problem import DiscriminationProblem
from afdmpc.solvers.refine import Refiner, RefineStatus, refine


def random_problem(rng, n=4, K=3, L=0, box=True, indefinite_q=False, indefinite_p=False):
    M = rng.standard_normal((n, n))
    Q_J = M.T @ M * rng.uniform(0.1, 2.0)
    if indefinite_q:
        Q_J = Q_J - 0.5 * np.trace(Q_J) / n * np.eye(n)
    terms = []
    for _ in range(K):
        B = rng.standard_normal((n, n))
        P = B.T @ B * rng.uniform(0.2, 2.0)
        if indefinite_p:
            P = P - 0.3 * np.trace(P) / n * np.eye(n)
        terms.append((P, rng.standard_normal(n), rng.standard_normal()))
    if box:
        Q_c = np.eye(n) / rng.uniform(0.5, 2.0, n)[:, None]
        q_c = rng.uniform(-0.3, 0.3, n)
    else:
        Q_c = np.vstack([np.eye(n) / 2.0, rng.standard_normal((n, n)) / 2.0])
        q_c = np.concatenate([np.zeros(n), rng.uniform(-0.3, 0.3, n)])
    separation = []
    for _ in range(L):
        B = rng.standard_normal((n, n))
        separation.append((B.T @ B, 0.1 * rng.standard_normal(n), rng.uniform(-1.0, 0.5)))
    return DiscriminationProblem(Q_J=Q_J, q_J=rng.standard_normal(n), terms=terms, Q_c=Q_c, q_c=q_c,
                                 separation=separation)


def feasible_point(rng, problem, tries=5000):
    for _ in range(tries):
        u = rng.uniform(-2.0, 2.0, problem.n)
        if problem.constraint_violation(u) == 0.0:
            return u
    return None


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), K=st.integers(0, 5), L=st.integers(0, 2),
       box=st.booleans(), indefinite_q=st.booleans(), indefinite_p=st.booleans())
def test_never_increases_and_stays_feasible(seed, n, K, L, box, indefinite_q, indefinite_p):
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, n=n, K=K, L=L, box=box, indefinite_q=indefinite_q,
                             indefinite_p=indefinite_p)
    u0 = feasible_point(rng, problem)
    if u0 is None:
        return
    res = refine(problem, u0)
    f0 = float(problem.objective(u0))
    assert res.start_objective == pytest.approx(f0, rel=1e-12, abs=1e-12)
    assert res.objective <= f0 + 1e-12 * (1.0 + abs(f0))
    assert res.objective == pytest.approx(float(problem.objective(res.u)), rel=1e-10, abs=1e-10)
    assert problem.constraint_violation(res.u) <= 1e-9
    assert res.status in (RefineStatus.CONVERGED, RefineStatus.MAX_ITER)
    if res.iterations == 0:
        np.testing.assert_array_equal(res.u, u0)


def test_convex_problem_reaches_its_minimum():
    # f(u) = ||u||^2 + 2 q'u - 0.5 ||u||^2 = 0.5 ||u||^2 + 2 q'u: minimum at u = -2 q (inside the box)
    q = np.array([0.1, -0.2])
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=q, terms=[(0.5 * np.eye(2), np.zeros(2), 0.0)],
                                    Q_c=np.eye(2) / 2.0)
    res = refine(problem, np.array([1.5, 1.5]), max_iter=200)
    assert res.status is RefineStatus.CONVERGED
    np.testing.assert_allclose(res.u, -2.0 * q, atol=1e-5)
    assert res.objective == pytest.approx(-2.0 * q @ q, abs=1e-9)


def test_one_dimensional_concave_end_points():
    # f(u) = -(u - 0.1)^2 on |u| <= 1: local minima at both ends, the global one at u = -1 (-1.21)
    problem = DiscriminationProblem(Q_J=np.zeros((1, 1)), q_J=np.zeros(1),
                                    terms=[(np.eye(1), np.array([-0.1]), 0.01)], Q_c=np.eye(1))
    # the plain iteration from u = 0.3 moves to the nearer end, u = 1
    plain = Refiner(problem, line_search=False).run(np.array([0.3]))
    assert plain.u[0] == pytest.approx(1.0, abs=1e-12)
    assert plain.objective == pytest.approx(-0.81, abs=1e-12)
    # the exact line search along its step sees the whole segment and takes the better end
    searched = refine(problem, np.array([0.3]))
    assert searched.u[0] == pytest.approx(-1.0, abs=1e-12)
    assert searched.objective == pytest.approx(-1.21, abs=1e-12)


def test_line_search_never_worse_than_the_plain_iteration():
    worse = 0
    for seed in range(20):
        rng = np.random.default_rng(300 + seed)
        problem = random_problem(rng, n=5, K=4, L=seed % 2)
        u0 = feasible_point(rng, problem)
        plain = Refiner(problem, line_search=False, max_iter=1).run(u0)
        searched = Refiner(problem, max_iter=1).run(u0)
        worse += searched.objective > plain.objective + 1e-12 * (1.0 + abs(plain.objective))
    assert worse == 0


def test_two_terms_reach_the_kink():
    # f(u) = u^2 - min((u-1)^2, (u+1)^2) = 2|u| - 1 on |u| <= 2: minimum at the kink u = 0
    problem = DiscriminationProblem(
        Q_J=np.eye(1), q_J=np.zeros(1),
        terms=[(np.eye(1), np.array([-1.0]), 1.0), (np.eye(1), np.array([1.0]), 1.0)],
        Q_c=np.eye(1) / 2.0,
    )
    res = refine(problem, np.array([1.7]))
    assert res.u[0] == pytest.approx(0.0, abs=1e-8)
    assert res.objective == pytest.approx(-1.0, abs=1e-8)


def test_does_not_move_from_an_optimum():
    q = np.array([0.1, -0.2])
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=q, terms=[(0.5 * np.eye(2), np.zeros(2), 0.0)],
                                    Q_c=np.eye(2) / 2.0)
    u_star = -2.0 * q
    res = refine(problem, u_star)
    assert res.iterations == 0
    np.testing.assert_array_equal(res.u, u_star)
    assert res.status is RefineStatus.CONVERGED


def test_does_not_move_from_a_vertex_optimum_of_a_rank_one_relaxation():
    # maximise the distance from c within the box: -||u - c||^2, optimum at the far vertex (rank one)
    c = np.array([0.3, -0.4, 0.2])
    problem = DiscriminationProblem(Q_J=np.zeros((3, 3)), q_J=np.zeros(3),
                                    terms=[(np.eye(3), -c, c @ c)], Q_c=np.eye(3))
    vertex = -np.sign(c)
    res = refine(problem, vertex)
    assert res.iterations == 0
    np.testing.assert_array_equal(res.u, vertex)


def test_fixed_point_is_stationary():
    # refining a refined point does nothing: the output is a fixed point of the iteration
    rng = np.random.default_rng(1)
    problem = random_problem(rng, n=5, K=4, L=1)
    u0 = feasible_point(rng, problem)
    first = refine(problem, u0, max_iter=500)
    assert first.status is RefineStatus.CONVERGED
    again = refine(problem, first.u)
    assert again.objective >= first.objective - 1e-10 * (1.0 + abs(first.objective))


def test_separation_constraints_stay_met():
    # minimise ||u||^2 subject to ||u - 0||^2 >= 1 (a hole) in the box |u| <= 2
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=np.zeros(2), Q_c=np.eye(2) / 2.0,
                                    separation=[(np.eye(2), np.zeros(2), 0.0)])
    res = refine(problem, np.array([1.5, 1.2]), max_iter=200)
    assert problem.constraint_violation(res.u) <= 1e-9
    assert res.objective == pytest.approx(1.0, abs=1e-6)


def test_indefinite_terms_trigger_the_proximal_safeguard():
    # P = diag(1, -1): -q is not concave; the iteration must still never increase f
    problem = DiscriminationProblem(Q_J=0.1 * np.eye(2), q_J=np.zeros(2),
                                    terms=[(np.diag([1.0, -1.0]), np.zeros(2), 0.0)], Q_c=np.eye(2))
    refiner = Refiner(problem)
    res = refiner.run(np.array([0.2, 0.5]))
    assert res.objective <= float(problem.objective(np.array([0.2, 0.5])))
    assert refiner.rho >= 1.0 - 1e-12


def test_indefinite_objective_is_split():
    # J = u1^2 - u2^2 (indefinite), no terms: from (0.5, 0.2) the point goes to (0, +1)
    problem = DiscriminationProblem(Q_J=np.diag([1.0, -1.0]), q_J=np.zeros(2), Q_c=np.eye(2))
    refiner = Refiner(problem)
    assert refiner.Q_minus is not None
    res = refiner.run(np.array([0.5, 0.2]))
    np.testing.assert_allclose(res.u, [0.0, 1.0], atol=1e-6)


def test_infeasible_start_is_returned_unchanged():
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=np.zeros(2), Q_c=np.eye(2))
    res = refine(problem, np.array([3.0, 0.0]))
    assert res.status is RefineStatus.INFEASIBLE_START
    np.testing.assert_array_equal(res.u, [3.0, 0.0])


def test_deadline_and_max_iter():
    rng = np.random.default_rng(2)
    problem = random_problem(rng, n=4, K=3)
    u0 = feasible_point(rng, problem)
    res = refine(problem, u0, deadline=time.perf_counter() - 1.0)
    assert res.status is RefineStatus.TIME_LIMIT and res.iterations == 0
    res = refine(problem, u0, max_iter=0)
    assert res.status is RefineStatus.MAX_ITER
    np.testing.assert_array_equal(res.u, u0)


def test_user_errors():
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=np.zeros(2), Q_c=np.eye(2))
    with pytest.raises(ProblemError, match="^u_start:"):
        refine(problem, np.zeros(3))
    with pytest.raises(ProblemError, match="^u_start:"):
        refine(problem, np.array([np.nan, 0.0]))
    with pytest.raises(ProblemError, match="^max_iter:"):
        Refiner(problem, max_iter=-1)


@pytest.mark.parametrize("seed", range(4))
def test_qp_step_minimises_the_convex_majorant(seed):
    # the DAQP step (with its proximal regularisation) against CVXPY on the majorant g of the docstring
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(400 + seed)
    n, K = 4, 3
    M = rng.standard_normal((n, n))
    problem = random_problem(rng, n=n, K=K, L=seed % 2)
    problem = DiscriminationProblem(Q_J=M.T @ M, q_J=problem.q_J, terms=problem.terms, Q_c=problem.Q_c,
                                    q_c=problem.q_c, separation=problem.separation)
    u0 = feasible_point(rng, problem)
    terms, sep = problem.terms, problem.separation
    grads = 2.0 * (terms.M @ u0 + terms.m)
    values = terms.values(u0)

    def majorant(u):
        return float(u @ problem.Q_J @ u + 2 * problem.q_J @ u + np.max(-values - grads @ (u - u0)))

    u = cp.Variable(n)
    cons = [cp.abs(problem.Q_c @ u + problem.q_c) <= 1]
    for l in range(len(sep)):
        g = 2.0 * (sep.M[l] @ u0 + sep.m[l])
        cons.append(sep.values(u0)[l] + g @ (u - u0) >= 1)
    objective = cp.sum_squares(M @ u) + 2 * problem.q_J @ u + cp.max(-values - grads @ (u - u0))
    cp.Problem(cp.Minimize(objective), cons).solve(solver=cp.CLARABEL)
    step, _ = Refiner(problem)._qp_step(u0)
    assert problem.constraint_violation(step) <= 1e-9
    assert majorant(step) <= majorant(u.value) + 1e-6 * (1.0 + abs(majorant(u.value)))
    # and the majorant lies above f, touching it at u0
    assert float(problem.objective(step)) <= majorant(step) + 1e-9
    assert majorant(u0) == pytest.approx(float(problem.objective(u0)), abs=1e-9)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), K=st.integers(1, 5), L=st.integers(0, 1),
       indefinite_p=st.booleans())
def test_the_hot_started_workspace_solves_each_qp_as_a_cold_solve(seed, n, K, L, indefinite_p):
    """The QPs of one refiner on its DAQP workspace, each hot-started from the last one's working
    set, against the same QPs solved cold: the same (unique, strictly convex) solutions."""
    import daqp

    from afdmpc.solvers import refine as refine_module

    rng = np.random.default_rng(seed)
    problem = random_problem(rng, n=n, K=K, L=L, indefinite_p=indefinite_p)
    points = [u for u in (feasible_point(rng, problem, tries=500) for _ in range(6)) if u is not None]

    class Cold(Refiner):
        def _hot_qp(self, f):
            x, _fval, exitflag, info = daqp.solve(self.H, f, self.A, self.bupper, self.blower,
                                                  primal_tol=refine_module.DAQP_PRIMAL_TOL)
            return x, exitflag, int(info.get("iterations", 0))

    hot, cold = Refiner(problem), Cold(problem)
    for u in points:
        a, _ = hot._qp_step(u)
        b, _ = cold._qp_step(u)
        assert (a is None) == (b is None)
        if a is not None:
            assert np.allclose(a, b, rtol=1e-6, atol=1e-6)
    assert hot._workspace is not None or not points


def _raise(self, f):
    raise AttributeError("no workspace API")


@pytest.mark.parametrize("failure", [lambda self, f: (np.zeros(self.nx), -1, 3), _raise],
                         ids=["exitflag", "raises"])
def test_a_failing_workspace_falls_back_to_the_cold_qp(monkeypatch, failure):
    """A QP the hot-started workspace does not solve (or a workspace that raises) is solved again
    cold: the refinement goes on."""
    rng = np.random.default_rng(3)
    problem = random_problem(rng, n=4, K=3)
    u0 = feasible_point(rng, problem)
    expected = Refiner(problem).run(u0)
    monkeypatch.setattr(Refiner, "_hot_qp", failure)
    result = Refiner(problem).run(u0)
    assert result.status == expected.status
    assert result.objective == pytest.approx(expected.objective, rel=1e-7, abs=1e-7)
