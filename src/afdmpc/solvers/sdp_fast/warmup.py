"""Compile (or load from numba's on-disk cache) every kernel a control step can reach, before the loop.

A kernel's first call in a process compiles it, or loads it from the cache (tens to hundreds of
milliseconds each under load); a control step must not pay that.  :func:`warm_up` runs the fast
SDP solver on tiny instances along each of its paths (the whole SDP, constraint generation, the
repair of the certificate, the deadline, the phase-one proof of infeasibility), the Clarabel
fallback, and :func:`warm_up_step_kernels`: the compiled kernels of the randomisation's line
searches and centre repair and of the refinement, called with arguments of the types a step
passes them (read-only problem arrays from a frozen :class:`~afdmpc.solvers.problem.DiscriminationProblem`,
writable and read-only points).
"""

from __future__ import annotations

import time

import numpy as np

from ..problem import DiscriminationProblem
from ..sdp import relax, solve_sdp

__all__ = ["warm_up", "warm_up_step_kernels"]


def _tiny_problem(separation_level: float = 0.9) -> DiscriminationProblem:
    n = 2
    terms = [(np.diag([2.0, 0.5]) * (1.0 + 0.1 * k), np.array([0.1, -0.05 * k]), 0.01 * k) for k in range(4)]
    return DiscriminationProblem(Q_J=np.eye(n), q_J=np.array([0.3, -0.2]), terms=terms, Q_c=np.eye(n),
                                 q_c=np.zeros(n), separation=[(np.eye(n), np.zeros(n), separation_level)])


def _both(vector: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A writable and a read-only copy (numba compiles one specialisation for each)."""
    frozen = vector.copy()
    frozen.setflags(write=False)
    return vector.copy(), frozen


def _variants(problem: DiscriminationProblem) -> list[DiscriminationProblem]:
    """The problem with its arrays as given, all writable, writable but for ``Q_J, q_J``, and
    writable but for ``Q_J`` (numba specialises on the flag; a control step's problem has the
    last combination, the data of :func:`.relax` are read-only)."""
    from ..problem import QuadraticTerms

    def build(frozen_Q: bool, frozen_q: bool) -> DiscriminationProblem:
        def copy(a: np.ndarray, frozen: bool = False) -> np.ndarray:
            out = np.array(a, dtype=float, order="C")
            out.setflags(write=not frozen)
            return out

        t, sp = problem.terms, problem.separation
        terms = QuadraticTerms.unchecked(copy(t.M), copy(t.m), copy(t.z))
        sep = QuadraticTerms.unchecked(copy(sp.M), copy(sp.m), copy(sp.z))
        return DiscriminationProblem.unchecked(copy(problem.Q_J, frozen_Q), copy(problem.q_J, frozen_q), terms,
                                               copy(problem.Q_c), copy(problem.q_c), sep)

    return [problem, build(False, False), build(True, True), build(True, False)]


def warm_up_step_kernels(problem: DiscriminationProblem | None = None) -> None:
    """Call the compiled kernels of :mod:`.randomization` and :mod:`.refine` once with each
    argument type a control step uses: the problem's arrays as :class:`LineData` and
    :class:`Refiner` hold them (see :func:`_variants`; pass a step's own ``problem`` to cover
    exactly its types), points writable or read-only."""
    from ..randomization import (
        SEPARATION_TOL,
        LineData,
        _line_minimum_at,
        checked_point,
        objective_value,
        randomize,
        violation_value,
    )
    from ..refine import Refiner, _quadratics

    for variant in _variants(_tiny_problem() if problem is None else problem):
        lines = LineData(variant)
        refiner = Refiner(variant, line_data=lines)
        n = variant.n
        for u in _both(np.full(n, 0.1)):
            for d in _both(np.ones(n)):
                _line_minimum_at(u, d, lines.A, lines.b, lines.g, lines.Q_c, lines.q_c, lines.R, lines.r,
                                 lines.s, SEPARATION_TOL)
            for M, m, z in (refiner._terms, refiner._sep):
                _quadratics(u, M, m, z, np.empty(M.shape[0]), np.empty((M.shape[0], n)))
            checked_point(variant, u)
            objective_value(variant, u)
            violation_value(variant, u)
        for U in _both(np.eye(n + 1)):
            randomize(variant, U, 3, 0, line_data=lines)
        for start in _both(np.full(n, 0.9)):
            refiner.run(start)


def _warm_up_restart(data) -> None:
    """Constraint generation's restart from a checkpoint (:func:`._restart_state`), which a tiny
    instance does not reach by itself: one subproblem on a working set of one term, then the
    restart with one more term, with the argument types of a real round."""
    from . import _restart_state, _run_generation
    from .layout import _trace_scale, layout

    lay = layout(data)
    trace_scale = _trace_scale(data)
    t_index, s_index = np.arange(1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    t_values, s_values = np.empty(lay.K), np.empty(lay.L)
    F, F_rhs, F_s = lay.full_rows(t_index, s_index)
    out = _run_generation(lay, F, F_rhs, F_s, 1e-9, 1e-8, 60, trace_scale, time.perf_counter() + 60.0, None,
                          t_index, s_index, 1, 1e-6, True, t_values, s_values)
    state = out[7]
    grown = (np.arange(2, dtype=np.int64), np.arange(min(1, lay.L), dtype=np.int64))
    with np.errstate(all="ignore"):
        _restart_state(lay, state, (t_index, s_index), grown, t_values, s_values, trace_scale)


def warm_up(*, step_kernels: bool = True, fallback: bool = True) -> None:
    """Compile (or load from numba's on-disk cache) every kernel of :func:`.solve` and, with
    ``step_kernels``, those of the randomisation and the refinement; with ``fallback``, run the
    Clarabel backend once (its import and first solve).  A few seconds the first time after
    installation, a fraction of a second afterwards."""
    from . import solve

    data = relax(_tiny_problem())
    solve(data, constraint_generation=True)
    solve(data, constraint_generation=False)
    solve(data, deadline=time.perf_counter() + 60.0)
    solve(data, deadline=time.perf_counter() - 1.0)
    _warm_up_restart(data)
    infeasible = relax(_tiny_problem(separation_level=-50.0))  # u'u - 50 >= 1: no u in the box
    solve(infeasible)
    # the certificate's repair path: multipliers whose Z is slightly indefinite
    from .certificate import _certificate
    from .layout import layout

    _certificate(data, layout(data), -1e-3, np.full(data.K, 1.0 / data.K), np.zeros(data.J), np.zeros(data.L),
                 np.zeros(data.R))
    # the test of a result far from feasible (a step whose kernel stalled or failed) calls the
    # primal check by itself: the solves above do not reach it
    from . import _far_from_feasible

    for instance in (data, infeasible):
        _far_from_feasible(layout(instance), np.eye(instance.size))
    if fallback:
        try:
            solve_sdp(data, "clarabel")
        except ImportError:  # pragma: no cover - clarabel is a core dependency
            pass
    if step_kernels:
        warm_up_step_kernels()
