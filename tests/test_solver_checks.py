"""The per-step checks of the solvers in their fast forms: the same answers as the plain ones."""

from __future__ import annotations

import math

import numpy as np
import pytest

from afdmpc.problems import TrackingStep
from afdmpc.solvers.problem import DiscriminationProblem, SolverInfo, SolveTimings
from afdmpc.solvers.qp import QPResult, QPStatus, verified_qp_result
from afdmpc.solvers.randomization import checked_point, objective_value, violation_value


def _problem() -> DiscriminationProblem:
    return DiscriminationProblem(
        Q_J=np.eye(2), q_J=np.array([0.3, -0.2]),
        terms=[(np.diag([2.0, 0.5]), np.array([0.1, 0.0]), 0.0), (np.diag([0.5, 2.0]), np.zeros(2), 0.1)],
        Q_c=np.eye(2), q_c=np.zeros(2), separation=[(np.eye(2), np.zeros(2), 0.9)],
    )


def test_checked_point_is_the_violation_and_the_objective_to_the_bit():
    problem = _problem()
    rng = np.random.default_rng(0)
    for u in rng.uniform(-1.5, 1.5, size=(50, 2)):
        violation, objective = checked_point(problem, u)
        assert violation == violation_value(problem, u)
        assert objective == objective_value(problem, u)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_checked_point_refuses_a_point_that_is_not_finite(bad):
    violation, objective = checked_point(_problem(), np.array([0.5, bad]))
    assert violation == math.inf and math.isnan(objective)


def test_the_fast_constructors_build_the_same_records():
    values = dict(sdp_status="optimal", sdp_iterations=12, best_draw=-1, phi_feasible=True)
    assert SolverInfo.of(values) == SolverInfo(**values)
    assert dict(SolverInfo.of(values)) == values
    assert SolveTimings.of({"sdp": 0.5, "total": 0.7}) == SolveTimings(sdp=0.5, total=0.7)
    with pytest.raises(TypeError):
        SolverInfo.of({"no_such_field": 1})


def _step() -> TrackingStep:
    lo, hi = np.full(3, -1.0), np.full(3, 2.0)
    for a in (lo, hi):
        a.setflags(write=False)
    return TrackingStep(Q_J=np.eye(3), q_J=np.zeros(3), constant=0.0, free_response=np.zeros(3), u_lo=lo,
                        u_hi=hi, A=np.zeros((0, 3)), lower=np.zeros(0), upper=np.zeros(0), Q_c=np.zeros((0, 3)),
                        q_c=np.zeros(0), n_output_rows=0)


@pytest.mark.parametrize("u, ok", [
    ([0.0, 1.0, -1.0], True),
    ([2.0 + 1e-7, 0.0, 0.0], True),  # within the tolerance 1e-7 (1 + max |bound|)
    ([2.0 + 1e-6, 0.0, 0.0], False),
    ([-1.0 - 1e-6, 0.0, 0.0], False),
    ([math.nan, 0.0, 0.0], False),
    ([0.0, math.inf, 0.0], False),
    ([0.0, 0.0, -math.inf], False),
])
def test_the_qp_answer_is_checked_against_the_box(u, ok):
    step = _step()
    for _ in range(2):  # the widened box is remembered after the first call
        res = verified_qp_result(QPResult(np.array(u), 0.0, QPStatus.OPTIMAL, 1, 0.0, 1), step)
        assert (res.status is QPStatus.OPTIMAL) is ok
        assert (res.u is not None) is ok
