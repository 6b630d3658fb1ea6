"""The certified warm start (:mod:`afdmpc.solvers.warm_start`): the least-squares kernel, the
validity of the bound against independent SDP solves, the solver's shortcut and the controller's use."""

from __future__ import annotations

import numpy as np
import pytest
from factories import concave_problem
from hypothesis import given, settings
from hypothesis import strategies as st

import afdmpc
from afdmpc.errors import SettingsError
from afdmpc.settings import ControllerSettings, SolverSettings
from afdmpc.solvers.discrimination_solver import solve_discrimination
from afdmpc.solvers.problem import DiscriminationProblem
from afdmpc.solvers.refine import Refiner
from afdmpc.solvers.sdp import relax, solve_sdp
from afdmpc.solvers.warm_start import CERTIFIED_GAP, _basic_solution, certified_start, certify_point


def _loop(steps: int) -> list:
    """``(problem, the solver's result, the last plan)`` of each step of a closed loop of the
    paper's example on the relaxation path (no warm start)."""
    scenario = afdmpc.load_scenario("pitch-fault").with_(steps=steps)
    settings = scenario.controller.replace(kind="discriminating", warm_start=False)
    seen = []
    afdmpc.simulate(scenario, settings, noise_sigma=0.005, seed=2, on_step=lambda k, r: seen.append(r))
    return [(seen[k].problem, seen[k].discrimination, seen[k - 1].plan) for k in range(1, len(seen))
            if seen[k].problem is not None]


@pytest.fixture(scope="module")
def loop_problems():
    """The problems and plans of a closed loop of the paper's example (relaxation path)."""
    return _loop(40)


def _shifted(plan: np.ndarray) -> np.ndarray:
    return np.append(plan[1:], plan[-1])


@settings(max_examples=60, deadline=None)
@given(rows=st.integers(1, 14), cols=st.integers(1, 14), rank=st.integers(0, 14), seed=st.integers(0, 2**31))
def test_the_basic_solution_solves_a_consistent_system_of_any_rank(rows, cols, rank, seed):
    rng = np.random.default_rng(seed)
    rank = min(rank, rows, cols)
    A = rng.standard_normal((rows, rank)) @ rng.standard_normal((rank, cols))
    b = A @ rng.standard_normal(cols)  # in the range of A
    x = _basic_solution(A, b)
    assert np.all(np.isfinite(x))
    assert np.linalg.norm(A @ x - b) <= 1e-9 * (1.0 + np.linalg.norm(b)) * (1.0 + np.linalg.norm(A))
    # at most rank(A) nonzero entries (a basic solution)
    assert np.count_nonzero(x) <= max(np.linalg.matrix_rank(A), 0)


def test_a_certified_point_is_the_relaxation_optimum_of_two_independent_solvers(loop_problems):
    certified = 0
    for problem, _result, plan in loop_problems[:25]:
        data = relax(problem)
        local = certified_start(problem, _shifted(plan), data, Refiner(problem))
        if not local.certified:
            continue
        certified += 1
        assert problem.is_feasible(local.u, tol=1e-9)
        assert local.lower_bound <= local.objective
        for backend in ("fast", "clarabel"):
            sol = solve_sdp(data, backend)
            scale = max(1.0, abs(local.objective))
            # a certified bound is at most the SDP optimum (weak duality) ...
            assert local.lower_bound <= sol.primal_objective + 1e-7 * scale
            # ... and the point reaches the SDP's own certified bound
            assert local.objective - sol.lower_bound <= 1e-7 * scale
    assert certified >= 10


@pytest.mark.parametrize("seed", range(12))
def test_the_bound_of_any_point_is_valid(seed):
    """Whatever point is certified, a bound it returns is below the relaxation's optimum."""
    problem = concave_problem(n=4, seed=seed)
    data = relax(problem)
    rng = np.random.default_rng(seed)
    sdp = solve_sdp(data, "clarabel")
    for _ in range(5):
        u = rng.uniform(-1.0, 2.0, problem.n)
        local = certify_point(problem, u, data)
        if local.lower_bound is not None:
            assert local.lower_bound <= sdp.primal_objective + 1e-7 * max(1.0, abs(sdp.primal_objective))
        if local.certified:
            assert local.objective <= sdp.primal_objective + 1e-7 * max(1.0, abs(sdp.primal_objective))


def test_the_solver_returns_the_certified_start_and_advances_the_generator_as_the_draws(loop_problems):
    problem, result, plan = next((p, r, pl) for p, r, pl in loop_problems
                                 if certified_start(p, _shifted(pl), relax(p), Refiner(p)).certified)
    rng = np.random.default_rng(5)
    fast = solve_discrimination(problem, rng=rng, n_draws=50, warm_start=_shifted(plan))
    assert fast.info["warm_start"] == "certified"
    assert fast.status.value == "optimal" and fast.rank == 1 and fast.n_draws == 0
    assert fast.timings["warm_start"] > 0 and fast.timings["sdp"] == 0.0
    slow = solve_discrimination(problem, n_draws=50, warm_start=None)
    scale = max(1.0, abs(slow.objective))
    assert fast.objective <= slow.objective + CERTIFIED_GAP * scale
    assert slow.lower_bound - fast.objective <= 1e-8 * scale
    expected = np.random.default_rng(5)
    expected.standard_normal((50, problem.n))
    assert rng.bit_generator.state == expected.bit_generator.state


def test_without_a_certificate_the_relaxation_path_runs_as_without_a_warm_start():
    problem = concave_problem(n=5, seed=1)  # a loose relaxation: no certificate
    infeasible = np.full(problem.n, 50.0)
    b = solve_discrimination(problem, seed=3)
    for start in (infeasible, np.full(problem.n, np.nan)):
        a = solve_discrimination(problem, seed=3, warm_start=start)
        assert a.info["warm_start"] != "certified"
        assert np.array_equal(a.u, b.u) and a.objective == b.objective and a.lower_bound == b.lower_bound
    # a feasible start that is not certified: the local optimum it reached is one more start of the
    # refinement, so the point is never worse, and the relaxation is the same
    a = solve_discrimination(problem, seed=3, warm_start=np.zeros(problem.n))
    assert a.info["warm_start"] != "certified"
    assert a.objective <= b.objective + 1e-12 * (1.0 + abs(b.objective)) and a.lower_bound == b.lower_bound
    assert a.info["refine_starts"] in (b.info["refine_starts"], b.info["refine_starts"] + 1)
    off = solve_discrimination(problem, SolverSettings(warm_start=False), seed=3, warm_start=np.zeros(problem.n))
    assert off.info.get("warm_start") is None
    sdr = solve_discrimination(problem, method="sdr", seed=3, warm_start=np.zeros(problem.n))
    assert sdr.info.get("warm_start") is None  # the paper's method as it is


def test_separation_constraints_go_to_the_relaxation():
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=np.array([0.3, -0.2]),
                                    terms=[(np.eye(2), np.zeros(2), 0.0)], Q_c=np.eye(2), q_c=np.zeros(2),
                                    separation=[(np.eye(2), np.zeros(2), 0.5)])
    r = solve_discrimination(problem, warm_start=np.array([0.9, 0.0]))
    assert "separation" in r.info["warm_start"]
    assert r.u is not None and r.info.get("sdp_solver") == "fast"


@pytest.mark.parametrize("bad", ["abc", [1.0, 2.0], np.zeros((2, 3)), object(), [1 + 2j] * 5])
def test_a_malformed_warm_start_is_one_settings_error(bad):
    problem = concave_problem(n=5, seed=0)
    with pytest.raises(SettingsError, match="warm_start"):
        solve_discrimination(problem, warm_start=bad)


def test_the_setting_is_validated_and_passed_to_the_solver():
    with pytest.raises(SettingsError, match="warm_start"):
        SolverSettings(warm_start="yes")
    with pytest.raises(SettingsError, match="warm_start"):
        ControllerSettings(warm_start=1)
    assert ControllerSettings(warm_start=False).solver.warm_start is False
    assert ControllerSettings().solver.warm_start is SolverSettings().warm_start is True


def test_the_controller_certifies_most_steps_of_the_example_and_off_means_never():
    scenario = afdmpc.load_scenario("pitch-fault").with_(steps=60)
    runs = {}
    for on in (True, False):
        steps: list = []
        settings = scenario.controller.replace(kind="discriminating", warm_start=on)
        afdmpc.simulate(scenario, settings, noise_sigma=0.005, seed=4, on_step=lambda k, r, seen=steps: seen.append(r))
        runs[on] = [r.discrimination.info.get("warm_start") for r in steps if r.discrimination is not None]
    assert all(w is None for w in runs[False])
    assert sum(w == "certified" for w in runs[True]) >= len(runs[True]) // 3
    assert runs[True][0] is None  # no plan before the first step


def test_an_injected_solver_keeps_its_signature():
    scenario = afdmpc.load_scenario("pitch-fault").with_(steps=4)
    seen = []

    def solver(problem, *, settings, rng, deadline):
        seen.append(problem.n)
        return solve_discrimination(problem, settings, rng, deadline=deadline)

    from afdmpc.controller import Controller

    ctrl = Controller(scenario.bank, scenario.controller.replace(kind="discriminating"), solve_fn=solver)
    afdmpc.simulate(scenario, controller=ctrl)
    assert seen


@settings(max_examples=40, deadline=None)
@given(n=st.integers(2, 6), K=st.integers(1, 3), seed=st.integers(0, 2**31))
def test_on_random_tight_problems_the_certified_point_is_the_sdp_optimum(n, K, seed):
    """A strongly convex ``J`` and small terms: a tight relaxation whose optimum often lies on the
    box.  The refined start is certified, and its value is Clarabel's SDP optimum."""
    rng = np.random.default_rng(seed)
    G = rng.standard_normal((n, n))
    Q_J = G @ G.T + n * np.eye(n)
    q_J = 3.0 * n * rng.standard_normal(n)
    terms = []
    for _ in range(K):
        B = 0.05 * rng.standard_normal((n, n))
        terms.append((B @ B.T, 0.1 * rng.standard_normal(n), float(rng.uniform(0.0, 1.0))))
    problem = DiscriminationProblem(Q_J=Q_J, q_J=q_J, terms=terms, Q_c=np.eye(n), q_c=np.zeros(n))
    data = relax(problem)
    local = certified_start(problem, rng.uniform(-0.5, 0.5, n), data, Refiner(problem))
    sdp = solve_sdp(data, "clarabel")
    scale = max(1.0, abs(sdp.primal_objective))
    if local.lower_bound is not None:
        assert local.lower_bound <= sdp.primal_objective + 1e-7 * scale
    assert local.certified, local.reason
    assert problem.is_feasible(local.u, tol=1e-9)
    assert abs(local.objective - sdp.primal_objective) <= 1e-6 * scale


@pytest.mark.parametrize("name", ["quadruple-tank", "pitch-multifault"])
def test_the_warm_start_certifies_steps_of_other_banks(name):
    scenario = afdmpc.load_scenario(name).with_(steps=40)
    steps: list = []
    settings = scenario.controller.replace(kind="discriminating")
    afdmpc.simulate(scenario, settings, seed=1, on_step=lambda k, r: steps.append(r))
    solved = [r.discrimination for r in steps if r.discrimination is not None]
    certified = [d for d in solved if d.info.get("warm_start") == "certified"]
    assert certified
    for d in certified:
        assert d.status.value == "optimal" and d.lower_bound <= d.objective
        assert d.objective - d.lower_bound <= CERTIFIED_GAP * max(1.0, abs(d.objective))


def test_under_a_deadline_the_warm_start_is_skipped_when_its_last_time_does_not_fit(loop_problems, monkeypatch):
    import time

    from afdmpc.solvers import discrimination_solver as ds

    problem, _result, plan = loop_problems[5]
    key = (problem.n, len(problem.terms), problem.Q_c.shape[0])
    monkeypatch.setitem(ds._WARM_START_COST, key, 10.0)  # the last warm starts "took" 10 s
    r = solve_discrimination(problem, warm_start=_shifted(plan), deadline=time.perf_counter() + 5.0)
    assert r.info["warm_start"].startswith("skipped")
    assert ds._WARM_START_COST[key] < 10.0  # the estimate shrinks: tried again once it fits
    assert r.u is not None and r.info.get("sdp_solver") == "fast"
    # without a deadline the estimate does not matter
    monkeypatch.setitem(ds._WARM_START_COST, key, 10.0)
    r = solve_discrimination(problem, warm_start=_shifted(plan))
    assert not r.info["warm_start"].startswith("skipped")


def test_a_warm_start_past_its_deadline_certifies_nothing(loop_problems):
    import time

    problem, _result, plan = loop_problems[5]
    local = certified_start(problem, _shifted(plan), relax(problem), Refiner(problem),
                            deadline=time.perf_counter() - 1.0)
    assert not local.certified and "deadline" in local.reason


def test_only_a_suboptimal_step_stops_the_next_warm_start():
    from afdmpc.controller import _tight
    from afdmpc.solvers.problem import DiscriminationResult, SolveStatus

    u = np.zeros(3)
    assert not _tight(DiscriminationResult(u, 1.0, 0.5, SolveStatus.SUBOPTIMAL, "refined"))
    assert _tight(DiscriminationResult(u, 1.0, 1.0 - 1e-8, SolveStatus.SUBOPTIMAL, "refined"))
    for status in (SolveStatus.OPTIMAL, SolveStatus.TIME_LIMIT, SolveStatus.FAILED):
        assert _tight(DiscriminationResult(None, float("nan"), None, status, "refined"))


@pytest.fixture(scope="module")
def loose_problems():
    """Problems of the example's closed loop whose certified gap stayed open (relaxation path)."""
    return [(p, r, plan) for p, r, plan in _loop(110) if r.relative_gap is not None and r.relative_gap > 1e-4]


def test_an_expected_gap_loosens_the_relaxation_and_its_bound_stays_valid(loose_problems):
    loose = loose_problems
    assert len(loose) >= 3
    for problem, _result, plan in loose[:6]:
        default = solve_discrimination(problem, seed=1)
        hinted = solve_discrimination(problem, seed=1, expected_gap=default.relative_gap)
        assert hinted.info["sdp_tol"] == pytest.approx(min(1e-5, 1e-3 * default.relative_gap))
        assert hinted.info["sdp_iterations"] <= default.info["sdp_iterations"]
        clarabel = solve_sdp(relax(problem), "clarabel")
        assert hinted.lower_bound <= clarabel.primal_objective * relax(problem).objective_scale + 1e-7 * (
            1.0 + abs(hinted.objective))  # a valid bound ...
        assert hinted.lower_bound >= default.lower_bound - 1e-4 * (1.0 + abs(default.objective))  # ... as good
        assert hinted.relative_gap <= default.relative_gap + 1e-4
        # with a warm start: a start of the refinement in place of the last distinct draw, the same
        # relaxation, never worse than the paper's method (the best draw)
        seeded = solve_discrimination(problem, seed=1, expected_gap=default.relative_gap, warm_start=_shifted(plan))
        assert seeded.info.get("warm_start") is None  # no certificate is tried where a gap is expected
        assert seeded.info["refine_starts"] <= hinted.info["refine_starts"]
        best_draw = seeded.info["sdr_objective"]  # Algorithm 1's point of the same call
        assert seeded.objective <= best_draw + 1e-12 * (1.0 + abs(best_draw))  # (rounding)
        assert seeded.lower_bound == hinted.lower_bound


def test_a_small_or_no_expected_gap_changes_nothing(loose_problems):
    problem = loose_problems[0][0]
    base = solve_discrimination(problem, seed=2)
    for gap in (None, 0.0, 1e-7, 1e-6):
        r = solve_discrimination(problem, seed=2, expected_gap=gap)
        assert r.info.get("sdp_tol") is None
        assert np.array_equal(r.u, base.u) and r.objective == base.objective and r.lower_bound == base.lower_bound
    assert solve_discrimination(problem, SolverSettings(warm_start=False), expected_gap=0.5).info.get("sdp_tol") is None
    for options in ({"method": "sdr"}, {"sdp_solver": "clarabel"}):
        assert solve_discrimination(problem, seed=2, expected_gap=0.5, **options).info.get("sdp_tol") is None


@pytest.mark.parametrize("bad", [-1e-3, float("nan"), "0.1", [0.1], True])
def test_a_malformed_expected_gap_is_one_settings_error(bad):
    with pytest.raises(SettingsError, match="expected_gap"):
        solve_discrimination(concave_problem(n=4, seed=0), expected_gap=bad)


def test_the_controller_hints_the_gap_only_after_a_suboptimal_step():
    scenario = afdmpc.load_scenario("pitch-fault").with_(steps=120)
    steps: list = []
    settings = scenario.controller.replace(kind="discriminating")
    afdmpc.simulate(scenario, settings, noise_sigma=0.005, seed=4, on_step=lambda k, r: steps.append(r))
    hinted = 0
    for before, now in zip(steps[:-1], steps[1:], strict=True):
        if now.discrimination is None or before.discrimination is None:
            continue
        tol = now.discrimination.info.get("sdp_tol")
        if before.discrimination.status == "suboptimal" and before.discrimination.relative_gap > 1e-6:
            hinted += tol is not None
        else:
            assert tol is None
    assert hinted >= 5


def test_the_shifted_plan_is_mostly_certified_without_a_qp_and_its_bound_is_valid(loop_problems):
    """The polish alone (no refinement) certifies most certified steps of the loop; each such
    certificate agrees with Clarabel's solve of the relaxation."""
    direct = refined = 0
    for problem, _result, plan in loop_problems:
        data = relax(problem)
        built: list[Refiner] = []

        def make(problem=problem, built=built) -> Refiner:
            built.append(Refiner(problem))
            return built[-1]

        local = certified_start(problem, _shifted(plan), data, make)
        if not local.certified:
            continue
        if built:
            refined += 1
            continue
        direct += 1
        sol = solve_sdp(data, "clarabel")
        scale = max(1.0, abs(local.objective))
        assert problem.is_feasible(local.u, tol=1e-9)
        assert local.lower_bound <= sol.primal_objective + 1e-7 * scale
        assert local.objective - sol.lower_bound <= 1e-7 * scale
    assert direct >= 10 and direct > refined


def test_the_corrections_find_the_active_sets_a_start_misreads(loop_problems, monkeypatch):
    """From a certified optimum with one saturated input pulled inside its box, the sets read off
    the start miss that bound: a correction adds it back and reaches the same certified point
    (on most such starts); without corrections the polish stops at a point that is not optimal."""
    from afdmpc.solvers import warm_start

    tried = fixed = 0
    for problem, _result, plan in loop_problems:
        data = relax(problem)
        best = certified_start(problem, _shifted(plan), data, Refiner(problem))
        if not best.certified:
            continue
        rows = problem.Q_c @ best.u + problem.q_c
        for j in np.flatnonzero(np.abs(rows) >= 1.0 - 1e-7):
            i = int(np.argmax(np.abs(problem.Q_c[j])))  # the input of this box row
            moved = best.u.copy()
            moved[i] -= 1e-3 * np.sign(rows[j]) * np.sign(problem.Q_c[j, i])
            if problem.constraint_violation(moved) > 0.0:
                continue
            monkeypatch.setattr(warm_start, "_SET_CORRECTIONS", 0)
            without = certify_point(problem, moved, data)
            monkeypatch.undo()
            if without.certified:
                continue  # the released bound was not needed (a zero multiplier)
            tried += 1
            local = certify_point(problem, moved, data)
            if local.certified:
                fixed += 1
                assert np.allclose(local.u, best.u, atol=1e-7)
                assert abs(local.objective - best.objective) <= 1e-9 * max(1.0, abs(best.objective))
            break
        if tried >= 8:
            break
    assert tried >= 3 and fixed >= 0.75 * tried  # a heuristic: most, not all


def test_polish_first_false_skips_the_polish_and_the_refinement_still_certifies(loop_problems):
    for problem, _result, plan in loop_problems:
        on = solve_discrimination(problem, warm_start=_shifted(plan))
        if on.info.warm_start_polish != "certified":
            continue
        off = solve_discrimination(problem, warm_start=_shifted(plan), polish_first=False)
        assert off.info.warm_start_polish is None
        if off.info["warm_start"] == "certified":
            scale = max(1.0, abs(on.objective))
            assert abs(off.objective - on.objective) <= 1e-9 * scale
            return
    pytest.fail("no step certified both ways")


@pytest.mark.parametrize("bad", ["yes", 1, None, np.array([True])])
def test_a_malformed_polish_first_is_one_settings_error(bad):
    problem = concave_problem(n=3, seed=0)
    with pytest.raises(SettingsError) as err:
        solve_discrimination(problem, warm_start=np.zeros(3), polish_first=bad)
    assert err.value.field == "polish_first"


@pytest.mark.parametrize(("name", "mostly"), [("pitch-fault", True), ("quadruple-tank", False)])
def test_the_controller_polishes_first_where_it_pays(name, mostly):
    """On the example the polish is tried at nearly every warm start; on the quadruple tank, where
    it seldom certifies, the controller tries it only now and then."""
    scenario = afdmpc.load_scenario(name)
    seen = []
    afdmpc.simulate(scenario, scenario.controller.replace(kind="discriminating"), steps=150, seed=0,
                    on_step=lambda k, r: seen.append(r.discrimination))
    tried_for_certificate = [d for d in seen if d is not None and d.info.warm_start is not None
                             and not d.info.warm_start.startswith("the warm start")]
    polished = [d for d in tried_for_certificate if d.info.warm_start_polish is not None]
    share = len(polished) / len(tried_for_certificate)
    if mostly:
        assert share >= 0.8
    else:
        assert 0.0 < share <= 0.5
