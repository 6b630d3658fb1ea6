"""solve_discrimination: afdmpc.solvers.discrimination_solver."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import scipy.signal
from scipy.optimize import minimize

from afdmpc.errors import SettingsError
from afdmpc.settings import SolveMethod
from afdmpc.solvers import discrimination_solver as ds
from afdmpc.solvers.discrimination_solver import solve_discrimination
from afdmpc.solvers.global_ import variable_bounds
from afdmpc.solvers.problem import DiscriminationProblem, SolveStatus
from afdmpc.solvers.refine import refine
from afdmpc.solvers.sdp import SDPStatus, failed_solution, solve_sdp


def random_problem(rng, n=4, K=3, L=0):
    M = rng.standard_normal((n, n))
    Q_J = M.T @ M * rng.uniform(0.1, 2.0)
    terms = []
    for _ in range(K):
        B = rng.standard_normal((n, n))
        terms.append((B.T @ B * rng.uniform(0.2, 2.0), rng.standard_normal(n), rng.standard_normal()))
    separation = []
    for _ in range(L):
        B = rng.standard_normal((n, n))
        separation.append((B.T @ B, 0.1 * rng.standard_normal(n), rng.uniform(-1.0, 0.5)))
    return DiscriminationProblem(Q_J=Q_J, q_J=rng.standard_normal(n), terms=terms,
                                 Q_c=np.eye(n) / rng.uniform(0.5, 2.0, n)[:, None],
                                 q_c=rng.uniform(-0.3, 0.3, n), separation=separation)


def _actuator(zeta, omega, Ts=0.01):
    A = np.array([[0.0, 1.0], [-omega**2, -2.0 * zeta * omega]])
    B = np.array([[0.0], [omega**2]])
    Ad, Bd, Cd, _, _ = scipy.signal.cont2discrete((A, B, np.array([[1.0, 0.0]]), np.zeros((1, 1))), Ts)
    return Ad, Bd[:, 0], Cd[0]


def _lifted(Ad, Bd, Cd, T):
    g = np.zeros(T)
    for i in range(1, T):
        g[i] = Cd @ np.linalg.matrix_power(Ad, i - 1) @ Bd
    G = np.array([[g[i - j] if i >= j else 0.0 for j in range(T)] for i in range(T)])
    F = np.array([Cd @ np.linalg.matrix_power(Ad, k) for k in range(T)])
    return F, G


def example_like_problem(rng, T=10):
    """The paper's example (13) at one step: two pitch actuators, T_b = T_f = 10, |u| <= 2."""
    F1, G1 = _lifted(*_actuator(0.6, 11.11), T)
    F2, G2 = _lifted(*_actuator(0.45, 5.73), T)
    Gamma = G1 - G2
    past = rng.uniform(-2.0, 2.0, T)
    terms = []
    for i in range(1, T + 1):
        Psi = np.zeros((T, T))
        Psi[i - 1:, :T - i + 1] = np.eye(T - i + 1)
        psi = np.zeros(T)
        psi[:i - 1] = past[T - i + 1:]
        GP, gp = Gamma @ Psi, Gamma @ psi
        terms.append((GP.T @ GP, GP.T @ gp, gp @ gp))
    x = np.array([rng.uniform(-0.5, 1.5), rng.uniform(-10.0, 10.0)])
    return DiscriminationProblem(Q_J=G1.T @ G1, q_J=G1.T @ (F1 @ x - 1.0), terms=terms,
                                 Q_c=np.eye(T) / 2.0, q_c=np.zeros(T))


def _bound_ok(res):
    return res.lower_bound is None or res.lower_bound <= res.objective + 1e-7 * (1.0 + abs(res.objective))


@pytest.mark.parametrize("seed", range(8))
def test_bound_never_above_objective_and_refined_never_worse(seed):
    rng = np.random.default_rng(seed)
    problem = example_like_problem(rng) if seed < 3 else random_problem(rng, n=5, K=4, L=int(seed % 3 == 0))
    sdr = solve_discrimination(problem, method="sdr", n_draws=30, seed=seed)
    ref = solve_discrimination(problem, method="refined", n_draws=30, seed=seed)
    for res in (sdr, ref):
        assert res.u is not None
        assert problem.constraint_violation(res.u) <= 1e-7
        assert res.objective == pytest.approx(float(problem.objective(res.u)), rel=1e-12, abs=1e-12)
        assert res.lower_bound is not None and _bound_ok(res)
        assert res.status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL)
        assert set(res.timings) >= {"sdp", "randomization", "refine", "total"}
    if ref.n_draws == 0 and ref.info.get("best_draw") == -1:
        # the relaxed centre itself, at the certified bound to the SDP's tolerance: no draw can
        # be better by more than that
        assert ref.objective - ref.lower_bound <= 1e-9 * max(1.0, abs(ref.objective))
        assert ref.objective <= sdr.objective + 1e-9 * max(1.0, abs(sdr.objective))
    else:
        assert ref.objective <= sdr.objective + 1e-12 * (1.0 + abs(sdr.objective))
    assert sdr.method == "sdr" and ref.method == "refined"
    assert sdr.lower_bound == ref.lower_bound


def test_refined_takes_an_optimal_centre_without_draws():
    """A relaxation tight at its centre (rank above one: the analytic centre of an optimal face):
    ``refined`` returns the centre, OPTIMAL, and advances the generator as the draws would."""
    from afdmpc.solvers.sdp import relax, solve_sdp

    rng = np.random.default_rng(0)
    for _ in range(50):
        problem = example_like_problem(rng)
        sol = solve_sdp(relax(problem))
        n = problem.n
        phi = sol.U[:n, n]
        gap = (float(problem.objective(phi)) - sol.lower_bound) / max(1.0, abs(float(problem.objective(phi))))
        if sol.rank > 1 and problem.constraint_violation(phi) <= 1e-9 and gap <= 1e-9:
            break
    else:
        pytest.skip("no instance tight at its centre")
    gen = np.random.default_rng(7)
    res = solve_discrimination(problem, method="refined", n_draws=30, rng=gen)
    assert res.status is SolveStatus.OPTIMAL and res.n_draws == 0
    assert res.info["best_draw"] == -1
    np.testing.assert_array_equal(res.u, phi)
    reference = np.random.default_rng(7)
    reference.standard_normal((30, n))
    assert gen.standard_normal() == reference.standard_normal()


def test_rank_one_relaxation_gives_the_exact_optimum():
    # a convex problem (no terms, Q_J positive definite): the relaxation is tight and has rank one
    rng = np.random.default_rng(11)
    M = rng.standard_normal((4, 4))
    Q_J = M.T @ M + 0.5 * np.eye(4)
    q_J = 3.0 * rng.standard_normal(4)
    problem = DiscriminationProblem(Q_J=Q_J, q_J=q_J, Q_c=np.eye(4))
    res = solve_discrimination(problem, method="sdr")
    qp = minimize(lambda u: u @ Q_J @ u + 2 * q_J @ u, np.zeros(4), jac=lambda u: 2 * (Q_J @ u + q_J),
                  bounds=[(-1.0, 1.0)] * 4, method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-12})
    assert res.rank == 1 and res.status is SolveStatus.OPTIMAL
    assert res.n_draws == 0 and res.info.get("rank_one")
    np.testing.assert_allclose(res.u, qp.x, atol=1e-6)
    assert res.objective == pytest.approx(qp.fun, abs=1e-8)
    assert res.relative_gap <= ds.OPTIMALITY_GAP


def test_infeasible_relaxation():
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=np.zeros(2), Q_c=np.eye(2),
                                    separation=[(np.zeros((2, 2)), np.zeros(2), 0.0)])  # 0 >= 1
    res = solve_discrimination(problem)
    assert res.status is SolveStatus.INFEASIBLE and res.u is None


def test_no_feasible_point_and_its_cure_by_draws():
    # min 0 subject to u^2 >= 1 on |u| <= 1: the relaxation's centre phi = 0 is infeasible
    problem = DiscriminationProblem(Q_J=np.zeros((1, 1)), q_J=np.zeros(1), Q_c=np.eye(1),
                                    separation=[(np.eye(1), np.zeros(1), 0.0)])
    none = solve_discrimination(problem, method="sdr", n_draws=0)
    if none.rank == 1:  # a backend that lands on a vertex finds the point without draws
        assert none.status is SolveStatus.OPTIMAL
    else:
        assert none.status is SolveStatus.NO_FEASIBLE_POINT and none.u is None
        assert none.lower_bound is not None
    some = solve_discrimination(problem, method="sdr", n_draws=5)
    assert some.status is SolveStatus.OPTIMAL
    assert abs(some.u[0]) == pytest.approx(1.0, abs=1e-9)


def _suboptimal_instance():
    for seed in range(50):
        problem = random_problem(np.random.default_rng(1000 + seed), n=5, K=4)
        res = solve_discrimination(problem, method="sdr", n_draws=40)
        if res.status is SolveStatus.SUBOPTIMAL and res.relative_gap > 1e-2:
            return problem
    raise AssertionError("no instance with a gap found")


def test_time_limit_stops_the_draws():
    problem = _suboptimal_instance()
    res = solve_discrimination(problem, method="refined", n_draws=200, time_budget_ms=1e-6)
    assert res.status is SolveStatus.TIME_LIMIT
    assert res.u is not None and problem.constraint_violation(res.u) <= 1e-7
    assert res.n_draws < 200
    assert _bound_ok(res)


def test_failed_relaxation(monkeypatch):
    def failing(data, solver="fast", **options):
        return failed_solution(SDPStatus.FAILED, solver, "forced")

    monkeypatch.setattr(ds, "solve_sdp", failing)
    problem = random_problem(np.random.default_rng(2))
    res = solve_discrimination(problem, sdp_fallback=None)
    assert res.status is SolveStatus.FAILED and res.u is None
    res = solve_discrimination(problem)  # the fallback backend fails too here
    assert res.status is SolveStatus.FAILED and "sdp_first_status" in res.info


def test_fallback_backend_rescues_a_failed_solve(monkeypatch):
    def fast_fails(data, solver="fast", **options):
        if solver == "fast":
            return failed_solution(SDPStatus.FAILED, solver, "forced")
        return solve_sdp(data, solver, **options)

    monkeypatch.setattr(ds, "solve_sdp", fast_fails)
    problem = random_problem(np.random.default_rng(3))
    res = solve_discrimination(problem)
    assert res.u is not None and res.info["sdp_solver"] == "clarabel"
    assert res.info["sdp_first_status"] == "failed"


def test_fallback_backend_replaces_a_loose_inexact_solve(monkeypatch):
    def fast_loose(data, solver="fast", **options):
        sol = solve_sdp(data, "clarabel", **options)
        if solver == "fast":  # an inexact solve with a valid but far too low bound
            return dataclasses.replace(sol, status=SDPStatus.INACCURATE, lower_bound=sol.lower_bound - 50.0)
        return sol

    monkeypatch.setattr(ds, "solve_sdp", fast_loose)
    problem = random_problem(np.random.default_rng(3))
    res = solve_discrimination(problem)
    assert res.info["sdp_first_status"] == "inaccurate" and res.info["sdp_solver"] == "clarabel"
    assert res.lower_bound == pytest.approx(solve_sdp(ds.relax(problem), "clarabel").lower_bound)


def test_under_a_deadline_the_fallback_starts_only_with_the_time_it_took_before(monkeypatch):
    calls = []

    def fast_fails(data, solver="fast", **options):
        calls.append(solver)
        if solver == "fast":
            return failed_solution(SDPStatus.FAILED, solver, "forced")
        return solve_sdp(data, solver, **options)

    monkeypatch.setattr(ds, "solve_sdp", fast_fails)
    monkeypatch.setattr(ds, "_FALLBACK_COST", {})
    problem = random_problem(np.random.default_rng(3))
    key = ("clarabel", problem.n + 1)
    ds._FALLBACK_COST[key] = 30.0  # the last fallback of this shape took 30 s
    res = solve_discrimination(problem, deadline=time.perf_counter() + 5.0)
    assert calls == ["fast"] and res.u is None and res.status is SolveStatus.FAILED
    assert "30000.00 ms" in res.info["sdp_fallback_skipped"]
    assert ds._FALLBACK_COST[key] == pytest.approx(0.9 * 30.0)  # shrunk: tried again once it fits
    ds._FALLBACK_COST[key] = 1e-6
    calls.clear()
    res = solve_discrimination(problem, deadline=time.perf_counter() + 5.0)
    assert calls == ["fast", "clarabel"] and res.u is not None and "sdp_fallback_skipped" not in res.info
    assert 0.0 < ds._FALLBACK_COST[key] < 5.0  # what it took now
    ds._FALLBACK_COST[key] = 30.0
    calls.clear()
    assert solve_discrimination(problem).u is not None and calls == ["fast", "clarabel"]  # no deadline
    monkeypatch.undo()
    ds.time_fallback(problem, ds.SolverSettings())
    assert 0.0 < ds._FALLBACK_COST[key] < 5.0

    def broken(*args, **kwargs):
        raise RuntimeError("forced")

    monkeypatch.setattr(ds, "solve_sdp", broken)
    monkeypatch.setattr(ds, "_FALLBACK_COST", {})
    ds.time_fallback(problem, ds.SolverSettings())  # a failing backend: nothing measured, no error
    assert ds._FALLBACK_COST == {}


def test_numerical_trouble_never_raises(monkeypatch):
    def broken(*args, **kwargs):
        raise FloatingPointError("forced")

    problem = _suboptimal_instance()  # not rank one: the randomisation runs
    monkeypatch.setattr(ds, "randomize", broken)
    res = solve_discrimination(problem)
    assert res.status is SolveStatus.FAILED and res.u is None and "error" in res.info
    assert res.lower_bound is not None


def test_a_bound_above_the_objective_is_dropped(monkeypatch):
    def wrong_bound(data, solver="fast", **options):
        sol = solve_sdp(data, solver, **options)
        return dataclasses.replace(sol, lower_bound=sol.lower_bound + 100.0)

    monkeypatch.setattr(ds, "solve_sdp", wrong_bound)
    problem = random_problem(np.random.default_rng(5))
    res = solve_discrimination(problem)
    assert res.lower_bound is None and "lower_bound" in res.info
    assert res.status is not SolveStatus.OPTIMAL


def test_same_seed_same_result():
    problem = random_problem(np.random.default_rng(6), n=5, K=4)
    a = solve_discrimination(problem, seed=3)
    b = solve_discrimination(problem, seed=3)
    c = solve_discrimination(problem, rng=np.random.default_rng(3), seed=99)
    for other in (b, c):
        np.testing.assert_array_equal(a.u, other.u)
        assert a.objective == other.objective and a.status is other.status


def test_separation_constraints_are_met():
    rng = np.random.default_rng(7)
    problem = random_problem(rng, n=4, K=2, L=2)
    res = solve_discrimination(problem, n_draws=40)
    assert res.u is not None
    assert float(problem.separation.values(res.u).min()) >= 1.0 - 1e-7


def test_tightened_relaxation_and_clarabel_backend():
    problem = random_problem(np.random.default_rng(8), n=4, K=3)
    plain = solve_discrimination(problem, method="sdr")
    tight = solve_discrimination(problem, method="sdr", tighten=True)
    clar = solve_discrimination(problem, method="sdr", sdp_solver="clarabel")
    for res in (plain, tight, clar):
        assert res.lower_bound is not None and _bound_ok(res)
    assert tight.lower_bound >= plain.lower_bound - 1e-6 * (1.0 + abs(plain.lower_bound))
    assert clar.lower_bound == pytest.approx(plain.lower_bound, rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_global_agrees_with_multistart_refinement(seed):
    pytest.importorskip("pyscipopt")
    rng = np.random.default_rng(50 + seed)
    problem = random_problem(rng, n=int(rng.integers(2, 5)), K=int(rng.integers(1, 4)))
    res = solve_discrimination(problem, method="global")
    assert res.method == "global" and res.status is SolveStatus.OPTIMAL
    assert _bound_ok(res) and res.lower_bound is not None
    lo, hi = variable_bounds(problem)
    best = np.inf
    for _ in range(300):  # refinement from random feasible starts (the polytope is a box here)
        best = min(best, refine(problem, rng.uniform(lo, hi)).objective)
    scale = 1.0 + abs(best)
    assert res.objective <= best + 1e-7 * scale
    assert res.objective >= best - 1e-5 * scale
    # and the SDP-based methods never claim a bound above the global optimum
    sdr = solve_discrimination(problem, method="refined")
    assert sdr.lower_bound <= res.objective + 1e-6 * scale
    assert sdr.objective >= res.objective - 1e-6 * scale


def test_user_errors():
    problem = random_problem(np.random.default_rng(9))
    with pytest.raises(SettingsError, match="^method:"):
        solve_discrimination(problem, method="exact")
    with pytest.raises(SettingsError, match="^n_draws:"):
        solve_discrimination(problem, n_draws=-1)
    with pytest.raises(SettingsError, match="^time_budget_ms:"):
        solve_discrimination(problem, time_budget_ms=0.0)
    with pytest.raises(SettingsError, match="^n_starts:"):
        solve_discrimination(problem, n_starts=0)
    with pytest.raises(SettingsError, match="^max_refine_iter:"):
        solve_discrimination(problem, max_refine_iter=-2)
    with pytest.raises(SettingsError, match="^rng:"):
        solve_discrimination(problem, rng=3)
    with pytest.raises(SettingsError, match="^seed:"):
        solve_discrimination(problem, seed=-5)
    with pytest.raises(SettingsError, match="^problem:"):
        solve_discrimination("not a problem")
    # the settings enum is accepted as well as its value
    assert solve_discrimination(problem, method=SolveMethod.SDR).method == "sdr"


def test_a_centre_just_outside_the_polytope_is_repaired():
    """An inexact SDP can leave phi = U[:n, n] outside a bound by ~1e-7: the draws must still work."""
    from afdmpc.solvers.discrimination_solver import _repair_centre
    from afdmpc.solvers.randomization import randomize

    n = 3
    problem = DiscriminationProblem(Q_J=np.eye(n), q_J=np.full(n, -5.0),
                                    terms=[(0.1 * np.eye(n), np.zeros(n), 0.0)],
                                    Q_c=np.eye(n), q_c=np.zeros(n))
    phi = np.array([1.0 + 5e-7, 0.3, -0.2])  # the optimum sits on the bound u_0 = 1
    U = np.eye(n + 1) * 1e-3
    U[:n, :n] += np.outer(phi, phi)
    U[:n, n] = U[n, :n] = phi
    U[n, n] = 1.0
    info = {}
    repaired = _repair_centre(problem, U, phi, info)
    assert "centre_repaired" in info
    assert np.max(np.abs(repaired[:n, n])) <= 1.0 + 1e-9
    result = randomize(problem, repaired, 20, 0)
    assert result.u is not None and problem.is_feasible(result.u) and result.phi_feasible
    # a feasible centre, or one far outside (not round-off), is left alone
    inside = U.copy()
    inside[:n, n] = inside[n, :n] = [0.9, 0.3, -0.2]
    assert _repair_centre(problem, inside, inside[:n, n], {}) is inside
    far = U.copy()
    far[:n, n] = far[n, :n] = [1.5, 0.3, -0.2]
    assert _repair_centre(problem, far, far[:n, n], {}) is far


# -- branch and bound on a loose step ------------------------------------------------------------
#: Instances of ``random_problem`` whose refined point keeps a certified gap of 1-50% (seed: the
#: branch and bound closes them in 2-200 nodes).
_LOOSE_SEEDS = (0, 1, 2, 3, 7, 8, 10, 12, 24, 28, 37)
#: How far past its deadline a solve may return.  The work after the last check is one iteration
#: of a node's relaxation or one refinement QP and the verification (well below a millisecond);
#: on a loaded machine the process is also descheduled for 10-20 ms at a time, hence the margin.
#: Without the deadline the same call runs for seconds (thousands of nodes at gap 0).
_DEADLINE_MARGIN_S = 0.25


def _gap(res) -> float:
    gap = res.relative_gap
    assert gap is not None
    return float(gap)


@pytest.mark.parametrize("seed", _LOOSE_SEEDS)
def test_branch_bound_never_worse_than_refined(seed):
    problem = random_problem(np.random.default_rng(seed))
    refined = solve_discrimination(problem, n_draws=20, seed=0, branch_bound="off")
    closed = solve_discrimination(problem, n_draws=20, seed=0, branch_bound="always", bb_max_nodes=8)
    assert refined.u is not None and closed.u is not None
    assert closed.objective <= refined.objective
    assert closed.lower_bound is not None and refined.lower_bound is not None
    assert closed.lower_bound >= refined.lower_bound
    assert _gap(closed) <= _gap(refined)
    assert _bound_ok(closed)
    assert closed.info["nodes"] >= 1 and closed.info["bb_status"] is not None
    assert closed.info["bb_gap_before"] == pytest.approx(refined.relative_gap)
    assert closed.timings["branch_bound"] >= 0.0


def test_default_runs_branch_bound_only_under_a_time_limit():
    problem = random_problem(np.random.default_rng(3))
    untimed = solve_discrimination(problem, n_draws=20, seed=0)
    off = solve_discrimination(problem, n_draws=20, seed=0, branch_bound="off")
    # no time limit: the numbers of the refinement alone, whatever the machine
    assert untimed.objective == off.objective and untimed.lower_bound == off.lower_bound
    assert "nodes" not in untimed.info and "branch_bound" not in untimed.timings
    timed = solve_discrimination(problem, n_draws=20, seed=0, deadline=time.perf_counter() + 5.0)
    assert timed.info["nodes"] >= 1
    assert _gap(timed) <= _gap(off)


@pytest.mark.parametrize("seed", (3, 7, 24))
def test_a_loose_step_closes_its_gap_with_a_budget(seed):
    problem = random_problem(np.random.default_rng(seed))
    refined = solve_discrimination(problem, n_draws=20, seed=0, branch_bound="off")
    assert _gap(refined) > 1e-3  # loose
    # the node cap, not the time, must be what could stop it: the gap closes on any machine
    res = solve_discrimination(problem, n_draws=20, seed=0, time_budget_ms=60000.0, bb_gap=1e-6,
                               bb_max_nodes=10**4)
    assert _gap(res) <= 1e-6
    assert res.status is SolveStatus.OPTIMAL
    assert res.info["bb_status"] == "optimal"
    assert res.objective <= refined.objective
    # and the optimum is the global one (a dense multistart cannot beat it)
    lo, hi = variable_bounds(problem)
    rng = np.random.default_rng(0)
    for start in rng.uniform(lo, hi, (30, problem.n)):
        r = refine(problem, np.clip(start, lo, hi))
        if r.u is not None:
            assert r.objective >= res.objective - 1e-6 * max(1.0, abs(res.objective))


def test_a_recorded_loose_step_of_the_example_closes():
    """A step of the example (pitch-fault, discriminating, k = 66) where the refinement stays 2.8%
    above the certified bound: the step's own branch and bound closes it."""
    from afdmpc.controller import Controller
    from afdmpc.scenario import load_scenario
    from afdmpc.simulation import simulate

    scenario = load_scenario("pitch-fault")
    settings = scenario.controller.replace(kind="discriminating")
    problems: list[DiscriminationProblem] = []

    def recording(problem, **kw):
        problems.append(problem)
        return solve_discrimination(problem, **kw)

    simulate(scenario.with_(steps=70), controller=Controller(scenario.bank, settings, solve_fn=recording))
    gaps = [(_gap(solve_discrimination(p, n_draws=50, seed=k)), k) for k, p in enumerate(problems)]
    worst, k = max(gaps)
    assert worst > 1e-3
    res = solve_discrimination(problems[k], n_draws=50, seed=k, time_budget_ms=20000.0, bb_max_nodes=10**4)
    assert _gap(res) <= 1e-4  # bb_gap
    assert res.info["nodes"] >= 1, res.info["nodes"]


@pytest.mark.parametrize("budget_ms", (0.5, 2.0, 5.0, 20.0))
def test_branch_bound_keeps_the_deadline(budget_ms):
    problem = random_problem(np.random.default_rng(2))  # needs ~200 nodes to close
    solve_discrimination(problem, n_draws=20, seed=0, branch_bound="off")  # compiled
    start = time.perf_counter()
    res = solve_discrimination(problem, n_draws=20, seed=0, bb_max_nodes=10**6, bb_gap=0.0,
                               deadline=start + 1e-3 * budget_ms)
    elapsed = time.perf_counter() - start
    assert elapsed <= 1e-3 * budget_ms + _DEADLINE_MARGIN_S
    assert res.status in (SolveStatus.TIME_LIMIT, SolveStatus.SUBOPTIMAL, SolveStatus.OPTIMAL)
    if res.u is not None:
        assert _bound_ok(res)


def test_bb_time_ms_caps_the_branch_bound():
    problem = random_problem(np.random.default_rng(2))
    start = time.perf_counter()
    res = solve_discrimination(problem, n_draws=20, seed=0, branch_bound="always", bb_max_nodes=10**6,
                               bb_gap=0.0, bb_time_ms=3.0)
    assert time.perf_counter() - start <= 1.0  # the refined solve + 3 ms + a margin
    assert res.timings["branch_bound"] <= 3.0 + 1e3 * _DEADLINE_MARGIN_S


@pytest.mark.parametrize("name, value", [("branch_bound", "sometimes"), ("bb_gap", -1.0), ("bb_gap", float("nan")),
                                         ("bb_max_nodes", -1), ("bb_max_nodes", 1.5), ("bb_time_ms", 0.0),
                                         ("bb_time_ms", -2.0)])
def test_branch_bound_settings_are_checked(name, value):
    problem = random_problem(np.random.default_rng(0))
    with pytest.raises(SettingsError) as err:
        solve_discrimination(problem, **{name: value})
    assert err.value.field == name


def test_warm_up_covers_the_branch_bound_paths():
    """After ``warm_up``, a step that runs the branch and bound compiles (or loads) no kernel."""
    from numba.core.registry import CPUDispatcher

    from afdmpc.solvers import randomization
    from afdmpc.solvers import refine as refine_module
    from afdmpc.solvers.sdp_fast import certificate, clock, ipm, layout, linalg, operators

    modules = (randomization, refine_module, ipm, certificate, linalg, operators, layout, clock)

    def signatures():
        return {(m.__name__, name): set(map(str, f.signatures))
                for m in modules for name, f in vars(m).items() if isinstance(f, CPUDispatcher)}

    ds.warm_up()
    before = signatures()
    for seed in (0, 2, 28):
        res = solve_discrimination(random_problem(np.random.default_rng(seed)), n_draws=20, seed=0,
                                   branch_bound="always", bb_max_nodes=12)
        assert res.info["nodes"] >= 1
    after = signatures()
    new = {key: sigs - before.get(key, set()) for key, sigs in after.items() if sigs - before.get(key, set())}
    assert not new, f"compiled inside the step: {new}"


def _distinct_starts_by_definition(points, count):
    """The starts as defined: the best point, then each next one farther than the radius from
    every point taken (the loop the vectorised version replaces)."""
    if not len(points):
        return []
    extent = float(np.max(points.max(axis=0) - points.min(axis=0))) if len(points) > 1 else 0.0
    radius = max(ds._SPREAD * extent, ds._DISTINCT)
    chosen = [points[0]]
    for p in points[1:]:
        if len(chosen) == count:
            break
        if all(float(np.max(np.abs(p - q))) > radius for q in chosen):
            chosen.append(p)
    return chosen


@pytest.mark.parametrize("seed", range(8))
def test_distinct_starts_are_those_of_their_definition(seed):
    rng = np.random.default_rng(seed)
    for _ in range(300):
        n, d, count = int(rng.integers(0, 60)), int(rng.integers(1, 12)), int(rng.integers(1, 6))
        points = rng.standard_normal((n, d)) * rng.choice([1e-8, 1e-3, 1.0])
        if n and rng.random() < 0.3:  # clusters: many points at the best one
            points[rng.integers(0, n, size=max(1, n // 2))] = points[0]
        if n and rng.random() < 0.05:
            points[rng.integers(0, n)] = np.nan
        got = ds._distinct_starts(points, count)
        want = _distinct_starts_by_definition(points, count)
        assert len(got) == len(want)
        assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(got, want, strict=True))
