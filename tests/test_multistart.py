"""Multi-start refinement from box vertices: afdmpc.solvers.multistart."""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest
from factories import concave_problem
from hypothesis import given, settings
from hypothesis import strategies as st

from afdmpc.errors import ProblemError, SettingsError
from afdmpc.solvers.branch_bound import BranchBoundSettings, branch_and_bound
from afdmpc.solvers.multistart import (
    MAX_VERTICES,
    box_of,
    multi_start,
    switching_patterns,
    vertex_candidates,
)
from afdmpc.solvers.problem import DiscriminationProblem
from afdmpc.solvers.refine import refine


def test_box_of_reads_the_single_variable_rows():
    problem = concave_problem(lo=-1.0, hi=2.0)
    lo, hi = box_of(problem)
    np.testing.assert_allclose(lo, -1.0)
    np.testing.assert_allclose(hi, 2.0)
    # a row coupling two variables gives no box of its own
    coupled = DiscriminationProblem(Q_J=np.eye(2), q_J=np.zeros(2), terms=[], Q_c=np.array([[1.0, 1.0]]),
                                    q_c=np.zeros(1))
    assert box_of(coupled) is None



def _box_by_numpy(Q_c, q_c):
    """The box of the single-variable rows, written the obvious way (the reference)."""
    n = Q_c.shape[1]
    lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
    for a_row, b in zip(Q_c, q_c, strict=True):
        cols = np.flatnonzero(a_row)
        if cols.size == 1:
            ends = sorted(((-1.0 - b) / a_row[cols[0]], (1.0 - b) / a_row[cols[0]]))
            lo[cols[0]], hi[cols[0]] = max(lo[cols[0]], ends[0]), min(hi[cols[0]], ends[1])
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo <= hi).all()):
        return None
    return lo, hi


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 6), st.integers(1, 12), st.integers(0, 2**32 - 1))
def test_box_of_matches_the_rows_bit_for_bit(n, rows, seed):
    """Rate rows (two nonzeros) are skipped; several rows on one variable intersect; a variable
    without a single-variable row, or an empty interval, gives None."""
    rng = np.random.default_rng(seed)
    Q_c = rng.standard_normal((rows, n)) * (rng.random((rows, n)) < 0.4)
    Q_c[rng.random(rows) < 0.5] = 0.0
    for i in rng.integers(0, rows, size=rows // 2):  # single-variable rows, some of either sign
        Q_c[i] = 0.0
        Q_c[i, rng.integers(n)] = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 3.0)
    q_c = rng.uniform(-2.0, 2.0, rows)
    problem = DiscriminationProblem(Q_J=np.eye(n), q_J=np.zeros(n), terms=[], Q_c=Q_c, q_c=q_c)
    expected, got = _box_by_numpy(Q_c, q_c), box_of(problem)
    assert (got is None) == (expected is None)
    if got is not None:
        assert np.array_equal(got[0], expected[0]) and np.array_equal(got[1], expected[1])

def switches(row, m):
    signs = row.reshape(-1, m)
    return int(np.sum(np.any(signs[1:] != signs[:-1], axis=1)))


@pytest.mark.parametrize(("steps", "m", "s", "count"), [(10, 1, 2, 2 * (1 + 9 + 36)), (10, 2, 2, 4 * (1 + 9 + 36)),
                                                         (4, 1, 3, 16), (1, 1, 2, 2)])
def test_switching_patterns_count_and_switches(steps, m, s, count):
    P = switching_patterns(steps, m, s)
    assert P.shape == (count, steps * m)
    assert len({tuple(row) for row in P}) == count  # no duplicates
    assert np.all(np.abs(P) == 1.0)
    assert all(switches(row, m) <= s for row in P)
    assert not P.flags.writeable


def test_switching_patterns_stop_below_the_cap():
    P = switching_patterns(30, 1, 5)
    assert 0 < P.shape[0] <= MAX_VERTICES
    assert max(switches(row, 1) for row in P) < 5
    assert switching_patterns(10, 1, 2, 25).shape == (20, 10)  # 2 + 18 fit, the 72 with two switches do not
    assert switching_patterns(10, 1, 2, 1).shape == (2, 10)  # the constant patterns always
    with pytest.raises(ProblemError):
        switching_patterns(0, 1, 2)


def test_large_problems_get_fewer_vertices():
    from afdmpc.solvers.multistart import MAX_VERTEX_WORK

    n, K = 20, 60
    rng = np.random.default_rng(5)
    terms = [(np.eye(n) * rng.uniform(0.5, 2.0), rng.standard_normal(n), 0.0) for _ in range(K)]
    problem = DiscriminationProblem(Q_J=0.1 * np.eye(n), q_J=np.zeros(n), terms=terms, Q_c=np.eye(n),
                                    q_c=np.zeros(n))
    points, _ = vertex_candidates(problem, max_switches=2)
    per_vertex = n * n * (K + 1) + n * n
    assert points.shape[0] * per_vertex <= MAX_VERTEX_WORK
    assert points.shape[0] == 2 * (1 + 19)  # the 342 patterns with two switches do not fit
    small, _ = vertex_candidates(concave_problem(n=20, seed=5), max_switches=2)
    assert small.shape[0] == 2 * (1 + 19 + 171)  # with 3 terms they all do


def test_vertex_candidates_are_feasible_sorted_and_valued():
    problem = concave_problem(n=5, seed=3)
    points, values = vertex_candidates(problem, max_switches=4)
    assert points.shape == (32, 5)  # every vertex of the 5-box
    assert np.all(np.diff(values) >= 0.0)
    for u, v in zip(points, values, strict=True):
        assert problem.constraint_violation(u) <= 1e-12
        assert v == pytest.approx(float(problem.objective(u)), rel=1e-12, abs=1e-12)


def test_infeasible_vertices_are_left_out():
    problem = concave_problem(n=3, seed=1)
    # one more row: u_0 + u_1 <= 1 (|u_0 + u_1 - 0| <= 1 with both in [-1, 2]) cuts vertices off
    Q_c = np.vstack([problem.Q_c, [[1.0, 1.0, 0.0]]])
    q_c = np.concatenate([problem.q_c, [0.0]])
    cut = DiscriminationProblem(Q_J=problem.Q_J, q_J=problem.q_J, terms=problem.terms, Q_c=Q_c, q_c=q_c)
    points, _ = vertex_candidates(cut, max_switches=2)
    assert 0 < points.shape[0] < 8
    assert all(cut.constraint_violation(u) <= 1e-9 for u in points)


@pytest.mark.parametrize("seed", range(6))
def test_multi_start_finds_the_best_vertex_and_is_never_worse(seed):
    problem = concave_problem(n=4, seed=seed)
    lo, hi = box_of(problem)
    vertices = [lo + (hi - lo) * np.array(bits) for bits in itertools.product((0.0, 1.0), repeat=4)]
    # the worst vertex as the incumbent, refined first (a local minimum there)
    worst = max(vertices, key=lambda v: float(problem.objective(v)))
    start = refine(problem, worst)
    res = multi_start(problem, start.u, start.objective, n_starts=16, max_switches=3)
    assert res.objective <= start.objective
    assert problem.constraint_violation(res.u) <= 1e-9
    assert res.objective == pytest.approx(float(problem.objective(res.u)), rel=1e-10, abs=1e-10)
    best_vertex = min(float(problem.objective(v)) for v in vertices)
    assert res.objective <= best_vertex + 1e-9 * (1.0 + abs(best_vertex))
    assert res.n_vertices == 16 and res.n_starts == 16


def test_multi_start_without_a_point_and_past_a_deadline():
    problem = concave_problem(n=3, seed=2)
    res = multi_start(problem, None, n_starts=2)
    assert res.u is not None and math.isfinite(res.objective) and res.improved
    late = multi_start(problem, None, n_starts=2, deadline=time.perf_counter() - 1.0)
    assert late.u is None and late.objective == math.inf and late.stopped_by_deadline and late.n_starts == 0
    for bad in ({"n_starts": -1}, {"max_switches": 1.5}, {"n_inputs": 0}, {"n_starts": True}):
        with pytest.raises(ProblemError):
            multi_start(problem, None, **bad)


def test_no_box_means_no_starts():
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=np.zeros(2), terms=[(np.eye(2), np.zeros(2), 0.0)],
                                    Q_c=np.array([[1.0, 1.0], [1.0, -1.0]]), q_c=np.zeros(2))
    u = np.zeros(2)
    res = multi_start(problem, u, float(problem.objective(u)))
    assert res.n_vertices == 0 and not res.improved
    np.testing.assert_array_equal(res.u, u)


def test_branch_and_bound_vertex_settings():
    assert BranchBoundSettings(vertex_starts=0).vertex_starts == 0
    for bad in ({"vertex_starts": -1}, {"max_switches": 2.0}):
        with pytest.raises(SettingsError):
            BranchBoundSettings(**bad)
    problem = concave_problem(n=3, seed=4)
    with_vertices = branch_and_bound(problem, None, settings=BranchBoundSettings(max_nodes=1))
    without = branch_and_bound(problem, None, settings=BranchBoundSettings(max_nodes=1, vertex_starts=0))
    assert with_vertices.objective <= without.objective + 1e-12


def test_vertex_kernel_is_warm_for_a_control_step():
    from numba.core.registry import CPUDispatcher

    import afdmpc
    from afdmpc.controller import Controller
    from afdmpc.solvers import multistart
    from afdmpc.solvers.discrimination_solver import solve_discrimination

    multistart.warm_up()
    before = {name: set(map(str, f.signatures)) for name, f in vars(multistart).items()
              if isinstance(f, CPUDispatcher)}
    problems = []

    def recording(problem, **kw):
        problems.append(problem)
        return solve_discrimination(problem, **kw)

    scenario = afdmpc.load_scenario("pitch-fault").with_(steps=15)
    settings = scenario.controller.replace(kind="discriminating")
    afdmpc.simulate(scenario, controller=Controller(scenario.bank, settings, solve_fn=recording))
    res = multi_start(problems[-1], None, n_starts=1)
    assert res.n_vertices > 0
    after = {name: set(map(str, f.signatures)) for name, f in vars(multistart).items()
             if isinstance(f, CPUDispatcher)}
    assert after == before
