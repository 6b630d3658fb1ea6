"""Tests of the relaxation (14) and its solvers (sdp.py, sdp_fast.py, sdp_clarabel.py)."""

from __future__ import annotations

import math

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.signal import cont2discrete

from afdmpc.errors import ProblemError, SettingsError, SolverUnavailableError
from afdmpc.solvers import sdp_fast
from afdmpc.solvers.problem import DiscriminationProblem
from afdmpc.solvers.sdp import (
    SDPSolution,
    SDPStatus,
    _trace_direction,
    available_solvers,
    certify_dual,
    dual_slack,
    numerical_rank,
    relax,
    relaxation_residual,
    solve_sdp,
)

REL_TOL = 1e-6


# -- instances -------------------------------------------------------------------------------
def random_problem(rng, n, K, extra_rows=0, L=0, rank_deficient=False):
    """Box ``|u_i| <= r`` plus random rows; random terms; optional separation constraints."""
    A = rng.normal(size=(n, n))
    Q_J = A @ A.T / n
    q_J = rng.normal(size=n)
    terms = []
    for _ in range(K):
        if rank_deficient:  # like Psi' Gamma' Gamma Psi with a short Gamma
            W = rng.normal(size=(max(1, n // 2), n))
            P = W.T @ W
        else:
            B = rng.normal(size=(n, n))
            P = B @ B.T / n
        terms.append((P, 0.5 * rng.normal(size=n), rng.normal()))
    radius = rng.uniform(1.0, 3.0)
    Q_c = [np.eye(n) / radius]
    q_c = [np.zeros(n)]
    if extra_rows:
        Q_c.append(0.3 * rng.normal(size=(extra_rows, n)))
        q_c.append(0.1 * rng.normal(size=extra_rows))
    separation = []
    for _ in range(L):
        W = rng.normal(size=(n, n))
        separation.append((0.5 * W @ W.T / n, 0.1 * rng.normal(size=n), 0.0))
    return DiscriminationProblem(Q_J, q_J, terms, np.vstack(Q_c), np.concatenate(q_c), separation)


def _actuator(zeta, omega, Ts=0.01):
    A = np.array([[0.0, 1.0], [-omega**2, -2.0 * zeta * omega]])
    B = np.array([[0.0], [omega**2]])
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, np.array([[1.0, 0.0]]), np.zeros((1, 1))), Ts, method="zoh")
    return Ad, Bd[:, 0], Cd[0], float(Dd[0, 0])


def _lifted(Ad, Bd, Cd, Dd, L):
    markov = [Dd] + [Cd @ np.linalg.matrix_power(Ad, k) @ Bd for k in range(L - 1)]
    G = np.zeros((L, L))
    for i in range(L):
        for j in range(i + 1):
            G[i, j] = markov[i - j]
    F = np.array([Cd @ np.linalg.matrix_power(Ad, k) for k in range(L)])
    return F, G


ACTUATORS = [(0.6, 11.11), (0.45, 5.73), (0.54, 10.0), (0.5, 6.3)]  # normal, fault, two others


def example_problem(rng, window=10, horizon=10, n_models=2):
    """The paper's example (Section 5) at a random step: terms ||Gamma_m (Psi_i u + psi_i)||^2
    for every pair m of ``n_models`` actuators and every future window i (K = M * window)."""
    models = [_actuator(*zo) for zo in ACTUATORS[:n_models]]
    F_f, G_f = _lifted(*models[0], horizon)
    G_b = [_lifted(*mdl, window)[1] for mdl in models]
    past = rng.uniform(-2.0, 2.0, window)  # u(t - T_b) .. u(t - 1)
    terms = []
    for a in range(n_models):
        for b in range(a + 1, n_models):
            GG = (G_b[a] - G_b[b]).T @ (G_b[a] - G_b[b])
            for i in range(1, window + 1):  # u_{D,i} = [u(t-i+1) .. u(t-1), u(t) .. u(t+T_b-i)]
                Psi = np.zeros((window, horizon))
                psi = np.zeros(window)
                n_past = i - 1
                if n_past:
                    psi[:n_past] = past[window - n_past:]
                for row in range(n_past, window):
                    Psi[row, row - n_past] = 1.0
                terms.append((Psi.T @ GG @ Psi, Psi.T @ GG @ psi, psi @ GG @ psi))
    x = rng.normal(0.0, 0.1, 2)
    return DiscriminationProblem(G_f.T @ G_f, G_f.T @ (F_f @ x - 1.0), terms,
                                 Q_c=np.eye(horizon) / 2.0, q_c=np.zeros(horizon))


def feasible_points(problem, rng, count=300):
    """Random feasible points: uniform in the box of the first n rows, filtered by all rows."""
    radius = 1.0 / np.abs(np.diag(problem.Q_c[: problem.n])).max()
    u = rng.uniform(-radius, radius, size=(count, problem.n))
    vertices = radius * rng.choice([-1.0, 1.0], size=(count, problem.n))
    u = np.vstack([u, vertices, 0.5 * u])
    keep = [p for p in u if problem.is_feasible(p, tol=0.0)]
    return np.array(keep).reshape(-1, problem.n)


def cvxpy_value(data):
    """The same SDP modelled in CVXPY and solved by Clarabel (an independent formulation)."""
    m = data.size
    U = cp.Variable((m, m), symmetric=True)
    constraints = [U >> 0, U[m - 1, m - 1] == 1]
    objective = cp.trace(data.C @ U)
    if data.K:
        s = cp.Variable()
        constraints += [cp.trace(data.T[k] @ U) >= s for k in range(data.K)]
        objective = objective - s
    constraints += [data.h[j] @ U @ data.h[j] <= 1 for j in range(data.J)]
    constraints += [cp.trace(data.S[l] @ U) >= data.S_rhs[l] for l in range(data.L)]
    constraints += [cp.trace(data.G[r] @ U) >= 0 for r in range(data.R)]
    problem = cp.Problem(cp.Minimize(objective), constraints)
    problem.solve(solver=cp.CLARABEL)
    return problem.status, data.objective_scale * problem.value


def relative(a, b):
    return abs(a - b) / max(1.0, abs(b))


def check_solution(data, problem, sol: SDPSolution, rng):
    """Defining properties of a solved relaxation (OPTIMAL, or INACCURATE: tolerance missed by round-off)."""
    assert sol.status in (SDPStatus.OPTIMAL, SDPStatus.INACCURATE), sol.message
    U = sol.U
    assert U.shape == (data.size, data.size)
    assert np.allclose(U, U.T)
    assert np.linalg.eigvalsh(U)[0] >= -1e-8
    assert abs(U[-1, -1] - 1.0) <= 1e-7
    assert relaxation_residual(data, U) <= 1e-7
    assert sol.lower_bound is not None
    scale = 1.0 + abs(sol.primal_objective)
    assert sol.lower_bound <= sol.primal_objective + 1e-8 * scale
    points = feasible_points(problem, rng)
    assert len(points) > 0
    assert np.all(sol.lower_bound <= problem.objective(points) + 1e-9 * scale)


# -- relax -------------------------------------------------------------------------------------
def test_relax_homogenises_and_scales():
    rng = np.random.default_rng(0)
    problem = random_problem(rng, 5, 4, extra_rows=2, L=1)
    scaled = DiscriminationProblem(1e5 * problem.Q_J, 1e5 * problem.q_J,
                                   [(1e5 * P, 1e5 * p, 1e5 * c) for P, p, c in zip(
                                       problem.terms.M, problem.terms.m, problem.terms.z, strict=True)],
                                   problem.Q_c, problem.q_c, problem.separation)
    for prob in (problem, scaled):
        data = relax(prob)
        largest = max(np.abs(data.C).max(), np.abs(data.T).max())
        assert largest == pytest.approx(1.0)
        assert np.abs(data.S).max() == pytest.approx(1.0)
        for u in rng.normal(size=(5, prob.n)):
            x = np.append(u, 1.0)
            U = np.outer(x, x)
            # at a rank-one U the relaxation's objective is the problem's objective
            assert data.objective(U) == pytest.approx(prob.objective(u), rel=1e-12, abs=1e-9)
            assert np.allclose(data.h @ x, prob.Q_c @ u + prob.q_c)
            assert np.allclose(np.einsum("lij,i,j->l", data.S, x, x) / data.S_rhs, prob.separation.values(u))


def test_relax_trace_bound_holds_on_feasible_points():
    rng = np.random.default_rng(1)
    for _ in range(5):
        problem = random_problem(rng, 6, 3, extra_rows=3)
        data = relax(problem)
        assert math.isfinite(data.trace_bound)
        for u in feasible_points(problem, rng, 100):
            assert 1.0 + u @ u <= data.trace_bound * (1 + 1e-12)
    no_rows = DiscriminationProblem(np.eye(2), np.zeros(2))
    assert relax(no_rows).trace_bound == math.inf


def test_relax_tighten_adds_valid_rlt_rows():
    rng = np.random.default_rng(2)
    problem = random_problem(rng, 4, 2, extra_rows=1)
    data = relax(problem, tighten=True)
    J = problem.Q_c.shape[0]
    assert data.R == 2 * J * (J - 1)
    left, right = data.rlt_vectors
    for u in feasible_points(problem, rng, 50):
        x = np.append(u, 1.0)
        assert np.all((left @ x) * (right @ x) >= -1e-12)
        assert np.allclose(np.einsum("rij,i,j->r", data.G, x, x), (left @ x) * (right @ x))


def test_relax_rejects_other_input():
    with pytest.raises(ProblemError, match="^problem"):
        relax({"Q_J": np.eye(2)})
    with pytest.raises(ProblemError, match="^data"):
        solve_sdp("not data")


def test_registry_and_options():
    assert set(available_solvers()) == {"fast", "clarabel"}
    data = relax(random_problem(np.random.default_rng(3), 3, 2))
    with pytest.raises(SolverUnavailableError, match="^solver"):
        solve_sdp(data, solver="mosek")
    with pytest.raises(SettingsError, match="^tol"):
        solve_sdp(data, solver="fast", tol=0.0)
    with pytest.raises(SettingsError, match="^feas_tol"):
        solve_sdp(data, solver="fast", feas_tol=2.0)
    with pytest.raises(SettingsError, match="^max_iter"):
        solve_sdp(data, solver="clarabel", max_iter=0)


# -- cross-checks on random instances --------------------------------------------------------------
CASES = [
    # seed, n, K, extra rows, L, rank deficient, tighten
    (10, 2, 1, 0, 0, False, False),
    (11, 3, 5, 2, 0, True, False),
    (12, 5, 12, 3, 0, False, False),
    (13, 7, 8, 0, 1, True, False),
    (14, 9, 3, 4, 2, False, False),
    (15, 12, 10, 2, 0, True, False),
    (16, 12, 12, 0, 2, False, False),
    (17, 6, 0, 3, 1, False, False),
    (18, 4, 6, 1, 0, False, True),
    (19, 3, 4, 2, 1, True, True),
]


@pytest.mark.parametrize("case", CASES, ids=[f"seed{c[0]}-n{c[1]}-K{c[2]}" for c in CASES])
def test_solvers_agree_with_each_other_and_cvxpy(case):
    seed, n, K, rows, L, rank_deficient, tighten = case
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, n, K, rows, L, rank_deficient)
    data = relax(problem, tighten=tighten)
    fast = solve_sdp(data, "fast")
    direct = solve_sdp(data, "clarabel", tol=1e-8 if tighten else 1e-9)
    status, reference = cvxpy_value(data)
    assert status == cp.OPTIMAL
    check_solution(data, problem, fast, rng)
    assert direct.status in (SDPStatus.OPTIMAL, SDPStatus.INACCURATE)
    assert direct.lower_bound is not None
    assert relative(fast.primal_objective, direct.primal_objective) < REL_TOL
    assert relative(fast.primal_objective, reference) < REL_TOL
    assert relative(fast.lower_bound, direct.lower_bound) < REL_TOL
    # both bounds are certified: neither exceeds the other's primal value
    assert fast.lower_bound <= direct.primal_objective + 1e-8 * (1 + abs(direct.primal_objective))
    assert direct.lower_bound <= fast.primal_objective + 1e-8 * (1 + abs(fast.primal_objective))
    # the epigraph variable sits at the smallest term
    if K:
        values = np.einsum("kij,ij->k", data.T, fast.U) * data.objective_scale
        assert fast.s == pytest.approx(values.min(), rel=1e-6, abs=1e-6)
        assert fast.mu.sum() == pytest.approx(1.0)
    assert np.all(fast.nu >= 0) and np.all(fast.mu >= 0) and np.all(fast.eta >= 0)
    # constraint generation gives the same SDP: value, bound, and a certificate on the full data
    if data.K + data.L > 1:
        generated = solve_sdp(data, "fast", constraint_generation=True)
        assert "constraint generation" in generated.message
        check_solution(data, problem, generated, rng)
        assert relative(generated.primal_objective, direct.primal_objective) < REL_TOL
        assert relative(generated.lower_bound, direct.lower_bound) < REL_TOL
        assert generated.mu.shape == (data.K,) and generated.eta.shape == (data.L,)


def test_tightening_never_lowers_the_bound():
    rng = np.random.default_rng(20)
    for _ in range(3):
        problem = random_problem(rng, 4, 5, extra_rows=2)
        plain = solve_sdp(relax(problem), "fast")
        tight = solve_sdp(relax(problem, tighten=True), "fast")
        assert plain.status is SDPStatus.OPTIMAL
        # the RLT rows of one pair are linearly dependent with U_nn = 1, which often stops the
        # interior-point method a little short of 1e-9: INACCURATE, with a certified bound
        assert tight.status in (SDPStatus.OPTIMAL, SDPStatus.INACCURATE)
        assert tight.lower_bound is not None
        assert relaxation_residual(relax(problem, tighten=True), tight.U) < 1e-7
        assert tight.primal_objective >= plain.primal_objective - 1e-7 * (1 + abs(plain.primal_objective))
        assert np.all(tight.lower_bound <= problem.objective(feasible_points(problem, rng)) + 1e-8)
        # with the RLT rows and a working set of the terms: the same bound
        generated = solve_sdp(relax(problem, tighten=True), "fast", constraint_generation=True)
        assert generated.lower_bound is not None
        assert relative(generated.primal_objective, tight.primal_objective) < REL_TOL
        assert relative(generated.lower_bound, tight.lower_bound) < REL_TOL


# -- rank one ---------------------------------------------------------------------------------------
def test_convex_instance_is_rank_one_at_the_qp_optimum():
    rng = np.random.default_rng(30)
    n = 4
    A = rng.normal(size=(n, n))
    Q_J = A @ A.T + 0.5 * np.eye(n)
    q_J = 3.0 * rng.normal(size=n)
    rows = np.vstack([np.eye(n), 0.4 * rng.normal(size=(2, n))])
    offsets = np.concatenate([np.zeros(n), [0.2, -0.1]])
    problem = DiscriminationProblem(Q_J, q_J, [(np.zeros((n, n)), np.zeros(n), 0.0)], rows, offsets)
    u = cp.Variable(n)
    qp = cp.Problem(cp.Minimize(cp.quad_form(u, Q_J) + 2 * q_J @ u), [cp.abs(rows @ u + offsets) <= 1])
    qp.solve(solver=cp.CLARABEL)
    for solver in ("fast", "clarabel"):
        sol = solve_sdp(relax(problem), solver)
        assert sol.status is SDPStatus.OPTIMAL
        assert sol.rank == 1
        x = np.append(u.value, 1.0)
        assert np.allclose(sol.U, np.outer(x, x), atol=1e-4)  # a degenerate QP: u* is pinned to ~1e-5 only
        assert sol.primal_objective == pytest.approx(qp.value, rel=1e-7, abs=1e-7)
        assert sol.lower_bound <= qp.value + 1e-9


@pytest.mark.parametrize("seed", [31, 32, 33])
def test_one_dimensional_instance_is_tight(seed):
    """n = 1, one nonconvex term: the relaxation is exact; compare with a fine grid."""
    rng = np.random.default_rng(seed)
    radius = rng.uniform(0.5, 2.0)
    problem = DiscriminationProblem(np.array([[rng.uniform(0.1, 1.0)]]), rng.normal(size=1),
                                    [(np.array([[rng.uniform(0.0, 3.0)]]), rng.normal(size=1), rng.normal())],
                                    np.array([[1.0 / radius]]), np.zeros(1))
    grid = np.linspace(-radius, radius, 200001)[:, None]
    values = problem.objective(grid)
    best = grid[np.argmin(values), 0]
    sol = solve_sdp(relax(problem), "fast")
    assert sol.status is SDPStatus.OPTIMAL
    assert sol.rank == 1
    assert sol.u[0] == pytest.approx(best, abs=1e-4)
    assert sol.primal_objective == pytest.approx(values.min(), abs=1e-6)
    assert sol.lower_bound <= values.min() + 1e-9


# -- infeasible and unbounded ----------------------------------------------------------------------
@pytest.mark.parametrize("solver", ["fast", "clarabel"])
def test_unreachable_separation_is_infeasible(solver):
    n = 3
    problem = DiscriminationProblem(np.eye(n), np.ones(n), [(np.eye(n), np.zeros(n), 0.0)],
                                    np.eye(n), np.zeros(n), [(0.01 * np.eye(n), np.zeros(n), 0.0)])
    sol = solve_sdp(relax(problem), solver)
    assert sol.status is SDPStatus.INFEASIBLE
    assert sol.U is None and sol.lower_bound is None


@pytest.mark.parametrize("solver", ["fast", "clarabel"])
def test_unbounded_relaxation_is_reported(solver):
    problem = DiscriminationProblem(-np.eye(2), np.zeros(2))  # no rows bound u
    sol = solve_sdp(relax(problem), solver)
    assert sol.status in (SDPStatus.UNBOUNDED, SDPStatus.FAILED)
    assert sol.lower_bound is None


# -- the example's instances -----------------------------------------------------------------------
def test_example_instances_agree_and_bound_the_objective():
    rng = np.random.default_rng(40)
    for _ in range(6):
        problem = example_problem(rng)
        data = relax(problem)
        fast = solve_sdp(data, "fast")
        direct = solve_sdp(data, "clarabel")
        check_solution(data, problem, fast, rng)
        assert direct.status is SDPStatus.OPTIMAL
        assert relative(fast.primal_objective, direct.primal_objective) < REL_TOL
        assert fast.rank == direct.rank
        generated = solve_sdp(data, "fast", constraint_generation=True)
        check_solution(data, problem, generated, rng)
        assert relative(generated.primal_objective, direct.primal_objective) < REL_TOL
        assert relative(generated.lower_bound, direct.lower_bound) < REL_TOL


# -- the certificate ---------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), noise=st.floats(1e-6, 1.0))
def test_certificate_is_a_lower_bound_for_any_multipliers(seed, noise):
    """Whatever multipliers go in, a certified bound never exceeds the SDP optimum."""
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, 4, 3, extra_rows=1, L=int(rng.integers(0, 2)))
    data = relax(problem)
    sol = solve_sdp(data, "clarabel")
    if sol.status is not SDPStatus.OPTIMAL:
        return
    sc = data.objective_scale
    lam = sol.lam / sc + noise * rng.normal()
    mu = np.abs(sol.mu + noise * rng.normal(size=data.K))
    nu = np.abs(sol.nu / sc + noise * rng.normal(size=data.J))
    eta = np.abs(sol.eta * data.S_scale / sc + noise * rng.normal(size=data.L))
    cert = certify_dual(data, lam, mu, nu, eta, np.zeros(0))
    assert cert.lower_bound is not None  # the rows bound u, so a repair always exists
    assert np.linalg.eigvalsh(dual_slack(data, cert.lam, cert.mu, cert.nu, cert.eta, cert.zeta))[0] >= 0
    assert sc * cert.lower_bound <= sol.primal_objective + 1e-8 * (1 + abs(sol.primal_objective))


def test_certificate_without_trace_bound_refuses():
    problem = DiscriminationProblem(np.eye(2), np.zeros(2), [(np.eye(2), np.zeros(2), 0.0)])
    data = relax(problem)
    cert = certify_dual(data, 10.0, np.ones(1), np.zeros(0), np.zeros(0), np.zeros(0))
    assert cert.lower_bound is None


# -- constraint generation ---------------------------------------------------------------------------
def _objective_bound_checks(problem, sol, rng):
    scale = 1.0 + abs(sol.primal_objective)
    assert sol.lower_bound is not None
    assert sol.lower_bound <= sol.primal_objective + 1e-8 * scale
    points = feasible_points(problem, rng, 200)
    assert np.all(sol.lower_bound <= problem.objective(points) + 1e-9 * scale)


@pytest.mark.parametrize("seed, n_models, window", [(50, 4, 20), (51, 4, 20), (52, 3, 10), (53, 4, 10)])
def test_many_terms_constraint_generation_is_exact(seed, n_models, window):
    """N = 3, 4 banks (K = M * T_b up to 120 terms): the working-set solve is the full SDP."""
    rng = np.random.default_rng(seed)
    problem = example_problem(rng, window, window, n_models)
    data = relax(problem)
    assert data.K > sdp_fast.CG_MIN_ROWS
    generated = solve_sdp(data, "fast")  # on by default at this size
    whole = solve_sdp(data, "fast", constraint_generation=False)
    direct = solve_sdp(data, "clarabel")
    assert "constraint generation" in generated.message
    assert "constraint generation" not in whole.message
    assert direct.status is SDPStatus.OPTIMAL
    for sol in (generated, whole):
        assert sol.status in (SDPStatus.OPTIMAL, SDPStatus.INACCURATE), sol.message
        assert relative(sol.primal_objective, direct.primal_objective) < REL_TOL
        assert relative(sol.lower_bound, direct.lower_bound) < REL_TOL
        assert relaxation_residual(data, sol.U) <= 1e-7
        _objective_bound_checks(problem, sol, rng)
    # the multipliers are those of the full problem: dual feasible with the full data
    sc = data.objective_scale
    Z = dual_slack(data, generated.lam / sc, generated.mu, generated.nu / sc, generated.eta, generated.zeta)
    margin = 1e-12 * (1.0 + np.linalg.norm(Z))
    assert np.linalg.eigvalsh(Z)[0] >= -margin
    assert generated.mu.shape == (data.K,) and generated.mu.sum() == pytest.approx(1.0)
    assert np.count_nonzero(generated.mu) < data.K  # rows left out carry mu = 0
    values = np.einsum("kij,ij->k", data.T, generated.U) * sc
    assert generated.s <= values.min() + 1e-12 * (1.0 + abs(values.min()))
    assert generated.s == pytest.approx(values.min(), rel=1e-6, abs=1e-6)


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")
def test_constraint_generation_on_separation_rows():
    """Hard constraints (11)/(12) give many full separation rows: generated like the terms."""
    rng = np.random.default_rng(60)
    n = 6
    separation = []
    for _ in range(30):
        direction = rng.normal(size=n)
        direction /= np.linalg.norm(direction)
        # (d'u)^2 + 2 p'u + c >= 1: a slab, reachable inside the box |u| <= 1
        separation.append((np.outer(direction, direction), 0.2 * rng.normal(size=n), rng.uniform(0.2, 0.8)))
    A = rng.normal(size=(n, n))
    problem = DiscriminationProblem(A @ A.T / n, rng.normal(size=n), [], np.eye(n), np.zeros(n), separation)
    data = relax(problem)
    generated = solve_sdp(data, "fast")
    whole = solve_sdp(data, "fast", constraint_generation=False)
    # Clarabel stops a little short here (AlmostSolved, both directly and through CVXPY), so
    # its values are compared at REL_TOL, the two fast solves (the same SDP) tightly
    direct = solve_sdp(data, "clarabel")
    status, reference = cvxpy_value(data)
    assert "constraint generation" in generated.message
    assert status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
    assert direct.status in (SDPStatus.OPTIMAL, SDPStatus.INACCURATE)
    assert generated.status is SDPStatus.OPTIMAL and whole.status is SDPStatus.OPTIMAL
    assert relative(generated.primal_objective, whole.primal_objective) < 1e-8
    assert relative(generated.lower_bound, whole.lower_bound) < 1e-8
    assert relative(generated.primal_objective, reference) < REL_TOL
    assert relative(generated.primal_objective, direct.primal_objective) < REL_TOL
    assert relative(generated.lower_bound, direct.lower_bound) < REL_TOL
    assert generated.lower_bound <= direct.primal_objective + 1e-8 * (1 + abs(direct.primal_objective))
    _objective_bound_checks(problem, generated, rng)
    assert relaxation_residual(data, generated.U) <= 1e-7
    assert generated.eta.shape == (data.L,) and np.count_nonzero(generated.eta) < data.L


def test_constraint_generation_detects_infeasibility():
    """Only one of many separation rows is unreachable: the working set must come to hold it."""
    n = 3
    reachable = [(np.diag(np.roll([1.0, 0.0, 0.0], k)), np.zeros(n), 0.5) for k in range(3)] * 4
    unreachable = [(0.01 * np.eye(n), np.zeros(n), 0.0)]
    problem = DiscriminationProblem(np.eye(n), np.ones(n), [(np.eye(n), np.zeros(n), 0.0)],
                                    np.eye(n), np.zeros(n), reachable + unreachable)
    sol = solve_sdp(relax(problem), "fast", constraint_generation=True)
    assert sol.status is SDPStatus.INFEASIBLE
    assert sol.U is None and sol.lower_bound is None


def test_constraint_generation_falls_back_to_the_whole_sdp(monkeypatch):
    rng = np.random.default_rng(61)
    problem = example_problem(rng, 10, 10, 4)
    data = relax(problem)
    monkeypatch.setattr(sdp_fast, "_CG_MAX_ROUNDS", 1)
    sol = solve_sdp(data, "fast", constraint_generation=True)
    direct = solve_sdp(data, "clarabel")
    if "then the whole SDP" not in sol.message:  # the first working set happened to suffice
        assert "1 rounds" in sol.message
    assert relative(sol.primal_objective, direct.primal_objective) < REL_TOL
    _objective_bound_checks(problem, sol, rng)


def test_constraint_generation_option_is_checked():
    data = relax(random_problem(np.random.default_rng(62), 3, 2))
    with pytest.raises(SettingsError, match="^constraint_generation"):
        solve_sdp(data, "fast", constraint_generation="yes")


# -- the compiled post-processing against its numpy reference ----------------------------------------
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), noise=st.floats(1e-9, 1e-1), L=st.integers(0, 2), tighten=st.booleans())
def test_compiled_certificate_matches_certify_dual(seed, noise, L, tighten):
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, 4, 3, extra_rows=1, L=L)
    data = relax(problem, tighten=tighten)
    sol = solve_sdp(data, "clarabel", tol=1e-8)
    if sol.lower_bound is None:
        return
    sc = data.objective_scale
    lam = sol.lam / sc + noise * rng.normal()
    mu = sol.mu + noise * rng.normal(size=data.K)
    nu = sol.nu / sc + noise * rng.normal(size=data.J)
    eta = (sol.eta * data.S_scale / sc if data.L else np.zeros(0)) + noise * rng.normal(size=data.L)
    zeta = sol.zeta / sc + noise * rng.normal(size=data.R)
    reference = certify_dual(data, lam, mu, nu, eta, zeta)
    compiled = sdp_fast._certificate(data, sdp_fast.layout(data), lam, mu, nu, eta, zeta)
    assert (reference.lower_bound is None) == (compiled.lower_bound is None)
    if compiled.lower_bound is None:
        return
    # the compiled certificate is genuinely dual feasible and bounds the SDP optimum
    Z = dual_slack(data, compiled.lam, compiled.mu, compiled.nu, compiled.eta, compiled.zeta)
    assert np.linalg.eigvalsh(Z)[0] >= 0.0
    assert np.all(compiled.mu >= 0) and compiled.mu.sum() == pytest.approx(1.0)
    assert sc * compiled.lower_bound <= sol.primal_objective + 1e-8 * (1 + abs(sol.primal_objective))
    # and equals the reference up to the repair, whose size differs with the eigenvalue method
    assert compiled.lower_bound == pytest.approx(reference.lower_bound, rel=1e-9, abs=1e-9)


def test_compiled_certificate_refuses_non_finite_multipliers():
    data = relax(random_problem(np.random.default_rng(63), 3, 2))
    lay = sdp_fast.layout(data)
    for bad in (np.array([np.nan, 1.0]), np.array([0.0, 0.0])):
        cert = sdp_fast._certificate(data, lay, 0.0, bad, np.ones(data.J), np.zeros(0), np.zeros(0))
        assert cert.lower_bound is None
    cert = sdp_fast._certificate(data, lay, np.inf, np.ones(2), np.ones(data.J), np.zeros(0), np.zeros(0))
    assert cert.lower_bound is None


@pytest.mark.parametrize("seed", [70, 71, 72])
def test_compiled_primal_check_matches_numpy(seed):
    rng = np.random.default_rng(seed)
    problem = random_problem(rng, 6, 4, extra_rows=2, L=2)
    data = relax(problem, tighten=bool(seed % 2))
    lay = sdp_fast.layout(data)
    m = data.size
    for rank in (1, 3, m):
        W = rng.normal(size=(m, rank))
        U = W @ W.T / m
        U[-1, -1] = 1.0 + 1e-3 * rng.normal()
        for perturb in (0.0, 1e-4):
            V = U - perturb * np.eye(m)  # slightly indefinite: -lambda_min enters the residual
            t_values, s_values = np.empty(data.K), np.empty(data.L)
            trCU, residual, rank_c = sdp_fast._primal_check(
                lay.C, lay.T, lay.S, lay.S_rhs, lay.h, lay.rlt_left, lay.rlt_right, V.copy(), 1e-6,
                t_values, s_values)
            assert residual == pytest.approx(relaxation_residual(data, V), rel=1e-9, abs=1e-13)
            assert rank_c == numerical_rank(V)
            assert trCU == pytest.approx(float(np.sum(data.C * V)), rel=1e-12, abs=1e-12)
            assert np.allclose(t_values, np.einsum("kij,ij->k", data.T, V), rtol=1e-12, atol=1e-12)
            assert np.allclose(s_values, np.einsum("lij,ij->l", data.S, V), rtol=1e-12, atol=1e-12)


# -- the trace direction -----------------------------------------------------------------------------
def test_trace_direction_is_lazy_and_memoised_per_bounds():
    rng = np.random.default_rng(80)
    problem = random_problem(rng, 5, 3, extra_rows=2)
    first, second = relax(problem), relax(problem)
    assert "trace" not in first._cache  # not computed by relax
    assert first.trace_bound == second.trace_bound
    assert first._cache["trace"] is second._cache["trace"]  # memoised on the bytes of h
    nu, lam, min_eig = _trace_direction(np.asarray(first.h), first.n)
    assert np.array_equal(first.trace_direction_nu, nu)
    assert first.trace_direction_lambda == lam and first.trace_direction_min_eig == min_eig
    D = first.trace_direction
    assert np.linalg.eigvalsh(D)[0] >= min_eig * (1 - 1e-12)
    with pytest.raises(ValueError):
        first.trace_direction_nu[0] = 1.0  # frozen: the memo is shared


def test_warm_up_compiles_both_paths():
    sdp_fast.warm_up()  # must not raise; compiles the constraint-generation path as well


# -- constraint generation: the checkpoint and the memory of active rows ------------------------------
def _kernel_args(data, lay):
    F, F_rhs, F_s = lay.full_rows()
    return F, F_rhs, F_s, sdp_fast._trace_scale(data)


def test_resumed_kernel_continues_exactly_where_it_stopped():
    """ipm_resumable stopped at the checkpoint and resumed gives the very iterates of one run."""
    from afdmpc.solvers.sdp_fast import ipm as kernel

    rng = np.random.default_rng(70)
    data = relax(example_problem(rng, 10, 10, 3))
    lay = sdp_fast.layout(data)
    F, F_rhs, F_s, scale = _kernel_args(data, lay)
    straight = sdp_fast._run_kernel(data, lay, F, F_rhs, F_s, 1e-9, 1e-8, 60, scale)
    no_stop = sdp_fast._run_resumable(lay, F, F_rhs, F_s, 1e-9, 1e-8, 60, scale, math.inf, 0.0, None, 0)
    first = sdp_fast._run_resumable(lay, F, F_rhs, F_s, 1e-9, 1e-8, 60, scale, math.inf, 1e-3, None, 0)
    assert first[0] == kernel.CHECKPOINT and 1 < first[1] < straight[1]
    assert first[6][2] > 1e-9  # stopped well before the tolerance
    resumed = sdp_fast._run_resumable(lay, F, F_rhs, F_s, 1e-9, 1e-8, 60, scale, math.inf, 0.0, first[7], first[1])
    for other in (no_stop, resumed):
        assert other[:3] == straight[:3]  # status, iterations, best iteration
        assert np.array_equal(other[3], straight[3]) and np.array_equal(other[4], straight[4])
        assert other[5] == straight[5] and np.array_equal(other[6], straight[6])


def test_memory_of_active_rows_starts_the_next_working_set():
    """A closed loop of similar relaxations: with the memory the bound is the same, the first
    working set is the rows active at the previous solve, and another shape does not use it."""
    rng = np.random.default_rng(71)
    memory = sdp_fast.WorkingSetMemory()
    problems = [example_problem(np.random.default_rng(72 + k), 10, 10, 4) for k in range(4)]
    for k, problem in enumerate(problems):
        data = relax(problem)
        hint = memory.hint(data)
        assert (hint is None) == (k == 0)
        remembered = solve_sdp(data, "fast", memory=memory)
        plain = solve_sdp(data, "fast")
        assert "constraint generation" in remembered.message
        assert remembered.status in (SDPStatus.OPTIMAL, SDPStatus.INACCURATE), remembered.message
        assert relative(remembered.lower_bound, plain.lower_bound) < REL_TOL
        _objective_bound_checks(problem, remembered, rng)
        if remembered.status is SDPStatus.OPTIMAL:
            t_active, _ = memory.hint(data)
            assert t_active.size and np.all(remembered.mu[t_active] > 0.0)
    other = relax(example_problem(rng, 10, 10, 3))  # another number of terms: no hint
    assert memory.hint(other) is None
    memory.clear()
    assert memory.hint(relax(problems[0])) is None
    with pytest.raises(SettingsError, match="^memory"):
        solve_sdp(other, "fast", memory={})


def test_the_shift_carries_the_remembered_rows_one_step_on():
    """The hint is the rows active last time and where the terms' shift moves them (inside range)."""
    from dataclasses import replace

    from afdmpc.solvers.sdp_fast.generation import hinted_working_set

    data = replace(relax(example_problem(np.random.default_rng(73), 10, 10, 4)), term_shift=6)
    assert data.K == 60
    memory = sdp_fast.WorkingSetMemory()
    memory.remember(data, np.array([1, 5, 57]), np.zeros(0, dtype=np.int64))
    t_index, s_index = hinted_working_set(data, memory)
    assert t_index.tolist() == [1, 5, 7, 11, 57] and s_index.size == 0
    t_index, _ = hinted_working_set(replace(data, term_shift=0), memory)
    assert t_index.tolist() == [1, 5, 57]


def test_carrying_the_active_rows_saves_rounds_of_constraint_generation_in_a_closed_loop():
    """The relaxations a controller meets on a bank of four models: with the shifted hint the
    bounds are those without it, and constraint generation needs fewer iterations in all."""
    from dataclasses import replace

    from afdmpc.bench import bank_scenario
    from afdmpc.controller import Controller
    from afdmpc.simulation import simulate

    scenario = bank_scenario(4, 10, 10, steps=40, noise=0.005)
    controller = Controller(scenario.bank, scenario.controller)
    problems = []
    simulate(scenario, controller=controller, seed=1,
             on_step=lambda k, step: problems.append(step.problem) if step.problem is not None else None)
    assert len(problems) == 40
    carried, kept = sdp_fast.WorkingSetMemory(), sdp_fast.WorkingSetMemory()
    iterations = {"carried": 0, "kept": 0}
    for problem in problems[12:]:  # every window filled: the same shape from step to step
        data = relax(problem)
        assert data.term_shift == 6
        a = sdp_fast.solve(data, memory=carried)
        b = sdp_fast.solve(replace(data, term_shift=0), memory=kept)
        assert relative(a.lower_bound, b.lower_bound) < REL_TOL
        iterations["carried"] += a.iterations
        iterations["kept"] += b.iterations
    assert iterations["carried"] < 0.9 * iterations["kept"], iterations


@pytest.mark.parametrize("shift", [-6, 0, 2.5, True, None])
def test_a_shift_that_is_no_positive_integer_carries_nothing(shift):
    from dataclasses import replace

    from afdmpc.solvers.sdp_fast.generation import hinted_working_set

    data = relax(example_problem(np.random.default_rng(74), 10, 10, 4))
    memory = sdp_fast.WorkingSetMemory()
    memory.remember(data, np.array([1, 5]), np.zeros(0, dtype=np.int64))
    odd = replace(data, term_shift=shift)
    assert hinted_working_set(odd, memory)[0].tolist() == [1, 5]
    solution = sdp_fast.solve(odd, memory=memory)
    assert relative(solution.lower_bound, sdp_fast.solve(data).lower_bound) < REL_TOL
