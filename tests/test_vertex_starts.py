"""The vertex starts in the solver and the controller's memory of the working set."""

from __future__ import annotations

import numpy as np
import pytest
from factories import concave_problem

from afdmpc.errors import SettingsError
from afdmpc.settings import ControllerSettings, SolverSettings
from afdmpc.solvers.discrimination_solver import solve_discrimination
from afdmpc.solvers.multistart import VERTEX_GAP
from afdmpc.solvers.problem import DiscriminationProblem


def test_vertex_starts_is_validated_and_passed_to_the_solver():
    with pytest.raises(SettingsError, match="vertex_starts"):
        SolverSettings(vertex_starts=-1)
    with pytest.raises(SettingsError, match="vertex_starts"):
        ControllerSettings(vertex_starts=1.5)
    assert ControllerSettings(vertex_starts=0).solver.vertex_starts == 0
    assert ControllerSettings().solver.vertex_starts == SolverSettings().vertex_starts == 2


@pytest.mark.parametrize("seed", range(8))
def test_vertex_starts_never_worse_and_run_only_on_a_loose_step(seed):
    problem = concave_problem(n=5, seed=seed)
    without = solve_discrimination(problem, method="refined", n_draws=6, seed=seed, vertex_starts=0)
    with_ = solve_discrimination(problem, method="refined", n_draws=6, seed=seed, vertex_starts=4)
    assert with_.u is not None and without.u is not None
    assert with_.objective <= without.objective + 1e-9 * (1 + abs(without.objective))
    gap = without.relative_gap
    ran = with_.info.get("vertex_starts")
    if gap is not None and gap <= VERTEX_GAP:
        assert ran is None and np.array_equal(with_.u, without.u)
    else:
        assert ran is not None and ran >= 1


def test_the_sdr_method_takes_no_vertex_starts():
    problem = concave_problem(n=5, seed=3)
    r = solve_discrimination(problem, method="sdr", n_draws=6, seed=3, vertex_starts=4)
    assert r.info.get("vertex_starts") is None


def test_two_fresh_controllers_give_the_same_inputs_with_the_working_set_memory():
    from afdmpc.bench import bank_scenario
    from afdmpc.simulation import simulate

    scenario = bank_scenario(4, 20, 20, steps=12, noise=0.005)
    a = simulate(scenario, scenario.controller, seed=1)
    b = simulate(scenario, scenario.controller, seed=1)
    assert np.array_equal(np.asarray(a.u), np.asarray(b.u))


def test_a_large_problem_takes_vertex_starts_only_under_a_time_limit():
    import time

    from afdmpc.solvers.multistart import VERTEX_MAX_TERMS

    rng = np.random.default_rng(4)
    n = 4
    terms = []
    for _ in range(VERTEX_MAX_TERMS + 4):
        B = rng.standard_normal((n, n))
        terms.append((B.T @ B, rng.standard_normal(n), rng.standard_normal()))
    problem = DiscriminationProblem(Q_J=0.1 * np.eye(n), q_J=0.1 * rng.standard_normal(n), terms=terms,
                                    Q_c=np.eye(n), q_c=np.zeros(n))
    loose = []
    for seed in range(6):
        free = solve_discrimination(problem, method="refined", n_draws=3, seed=seed, vertex_starts=4)
        assert free.info.get("vertex_starts") is None
        timed = solve_discrimination(problem, method="refined", n_draws=3, seed=seed, vertex_starts=4,
                                     deadline=time.perf_counter() + 60.0)
        if free.relative_gap is not None and free.relative_gap > VERTEX_GAP:
            loose.append(timed.info.get("vertex_starts"))
    assert all(v is not None and v >= 1 for v in loose)
