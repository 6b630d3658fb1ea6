"""Infeasibility certificates, vacuous solutions and the deadline of the SDP backends."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from afdmpc.solvers.problem import DiscriminationProblem
from afdmpc.solvers.sdp import (
    VACUOUS_RESIDUAL,
    SDPSolution,
    SDPStatus,
    certify_farkas,
    dual_slack,
    relax,
    solve_sdp,
)


def boxed(rng, n, K, separation, radius=1.0):
    A = rng.normal(size=(n, n))
    terms = []
    for _ in range(K):
        B = rng.normal(size=(n, n))
        terms.append((B @ B.T / n, 0.3 * rng.normal(size=n), rng.normal()))
    return DiscriminationProblem(A @ A.T / n, rng.normal(size=n), terms, np.eye(n) / radius, np.zeros(n),
                                 separation)


def unreachable(rng, n, count, gain):
    """Separation rows ``u'Mu + 2m'u + z >= 1`` with ``max`` over the box far below 1.

    ``lambda_max(M) <= gain / n`` and ``trace(X) <= n`` in the relaxation, so even the relaxed
    ``trace(M X) + 2 m'u`` stays below ``gain (1 + 0.02 sqrt(n))``, under 1 for every gain used."""
    rows = []
    for _ in range(count):
        W = rng.normal(size=(n, n))
        M = gain * W @ W.T / (n * n * max(1.0, np.linalg.eigvalsh(W @ W.T / n)[-1]))
        rows.append((M, gain * 0.01 * rng.normal(size=n), 0.0))
    return rows


def check_ray(data, sol):
    ray = sol.infeasibility
    assert ray is not None and ray.value > 0.0
    m = data.size
    Y = dual_slack(data, ray.lam, np.zeros(data.K), ray.nu, ray.eta, ray.zeta) - data.C  # C is not in the ray
    assert np.linalg.eigvalsh(0.5 * (Y + Y.T))[0] >= -1e-12 * (1 + np.linalg.norm(Y))
    assert np.all(ray.nu >= 0) and np.all(ray.eta >= 0) and np.all(ray.zeta >= 0)
    assert ray.lam - ray.nu.sum() + ray.eta @ data.S_rhs == pytest.approx(ray.value, rel=1e-9)
    assert m == Y.shape[0]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 100_000), n=st.integers(1, 6), K=st.integers(0, 4), count=st.integers(1, 3),
       gain=st.sampled_from([1e-8, 1e-4, 0.05, 0.3]), tighten=st.booleans())
def test_unreachable_separation_is_proved_infeasible_by_both_backends(seed, n, K, count, gain, tighten):
    rng = np.random.default_rng(seed)
    reachable = [(np.eye(n), np.zeros(n), 0.5)]  # met at the box's corners
    problem = boxed(rng, n, K, reachable + unreachable(rng, n, count, gain))
    data = relax(problem, tighten=tighten)
    fast = solve_sdp(data, "fast")
    clarabel = solve_sdp(data, "clarabel")
    assert clarabel.status is SDPStatus.INFEASIBLE
    assert fast.status is SDPStatus.INFEASIBLE, fast.message
    assert fast.U is None and fast.lower_bound is None
    check_ray(data, fast)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 100_000), n=st.integers(1, 6), K=st.integers(0, 4), L=st.integers(0, 3))
def test_fast_never_claims_infeasible_when_clarabel_finds_a_point(seed, n, K, L):
    rng = np.random.default_rng(seed)
    separation = []
    for _ in range(L):
        W = rng.normal(size=(n, n))
        separation.append((W @ W.T / n, 0.1 * rng.normal(size=n), rng.uniform(-1.0, 0.5)))
    data = relax(boxed(rng, n, K, separation, radius=rng.uniform(0.5, 3.0)))
    fast = solve_sdp(data, "fast")
    clarabel = solve_sdp(data, "clarabel")
    if fast.status is SDPStatus.INFEASIBLE:
        assert clarabel.status is SDPStatus.INFEASIBLE
        check_ray(data, fast)
    if clarabel.status is SDPStatus.OPTIMAL:
        assert fast.status is not SDPStatus.INFEASIBLE


def test_a_ray_that_is_not_a_proof_is_refused():
    rng = np.random.default_rng(3)
    data = relax(boxed(rng, 3, 2, [(np.eye(3), np.zeros(3), 0.5)]))  # feasible: no ray can exist
    for _ in range(50):
        ray = certify_farkas(data, rng.normal(), rng.uniform(0, 2, data.J), rng.uniform(0, 2, data.L), np.zeros(0))
        assert ray is None
    assert certify_farkas(data, math.nan, np.ones(data.J), np.ones(data.L), np.zeros(0)) is None
    assert certify_farkas(data, 1.0, np.ones(data.J), np.zeros(data.L), np.zeros(0)) is None


def test_is_vacuous():
    U = np.eye(2)
    base = dict(U=U, s=0.0, primal_objective=1.0, lower_bound=0.5, status=SDPStatus.INACCURATE, iterations=3,
                solve_ms=0.1, rank=2)
    assert not SDPSolution(**base, primal_residual=1e-9).is_vacuous
    assert SDPSolution(**base, primal_residual=10 * VACUOUS_RESIDUAL).is_vacuous
    assert SDPSolution(**base, primal_residual=math.nan).is_vacuous
    assert SDPSolution(**{**base, "lower_bound": 4.8e6}, primal_residual=1e-9).is_vacuous
    assert not SDPSolution(**{**base, "lower_bound": 1.0 + 1e-9}, primal_residual=1e-9).is_vacuous
    assert not SDPSolution(**{**base, "U": None}, primal_residual=math.nan).is_vacuous


# -- the deadline ----------------------------------------------------------------------------------
def slow_instance():
    rng = np.random.default_rng(5)
    n = 30
    return relax(boxed(rng, n, 30, [], radius=2.0), tighten=False)


@pytest.mark.parametrize("solver", ["fast", "clarabel"])
def test_a_passed_deadline_stops_before_the_solve(solver):
    sol = solve_sdp(slow_instance(), solver, deadline=time.perf_counter() - 1.0)
    assert sol.status is SDPStatus.TIME_LIMIT and sol.U is None


@pytest.mark.parametrize("solver", ["fast", "clarabel"])
def test_the_deadline_stops_the_iteration(solver):
    data = slow_instance()
    solve_sdp(data, solver, deadline=time.perf_counter() + 60.0)  # compile both paths first
    full = solve_sdp(data, solver)
    budget = 0.25 * 1e-3 * full.solve_ms
    start = time.perf_counter()
    sol = solve_sdp(data, solver, deadline=start + budget)
    elapsed = time.perf_counter() - start
    assert sol.status is SDPStatus.TIME_LIMIT, sol.message
    assert sol.iterations < full.iterations
    assert elapsed < budget + 0.5 * 1e-3 * full.solve_ms + 0.05  # one iteration past it, plus the checks
    if sol.lower_bound is not None:  # certified: below the optimum
        assert sol.lower_bound <= full.primal_objective + 1e-7 * (1 + abs(full.primal_objective))


def test_the_kernel_starts_no_iteration_past_its_deadline():
    from afdmpc.solvers.sdp_fast import _run_kernel, layout
    from afdmpc.solvers.sdp_fast.layout import _trace_scale

    data = slow_instance()
    lay = layout(data)
    F, F_rhs, F_s = lay.full_rows(None, None)
    free = _run_kernel(data, lay, F, F_rhs, F_s, 1e-9, 1e-8, 60, _trace_scale(data))
    status, iterations, best, *_ = _run_kernel(data, lay, F, F_rhs, F_s, 1e-9, 1e-8, 60, _trace_scale(data),
                                                time.perf_counter() - 1.0)
    assert free[0] == 0 and free[2] > 0
    assert status == 7 and best == 0  # TIME_LIMIT before the first iteration: no iterate evaluated


def test_a_generous_deadline_changes_nothing():
    data = slow_instance()
    free = solve_sdp(data, "fast")
    timed = solve_sdp(data, "fast", deadline=time.perf_counter() + 60.0)
    assert timed.status is free.status and timed.iterations == free.iterations
    assert timed.primal_objective == free.primal_objective and timed.lower_bound == free.lower_bound
