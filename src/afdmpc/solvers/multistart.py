"""Multi-start refinement from the vertices of the input box: where the relaxation (14) is loose.

The lines of Algorithm 1 all run through the relaxed centre ``phi`` inside the span of
``U - phi phi'``, which has rank two or three on the example (Section 5): where the relaxation is
loose, every draw and so every refinement from the draws (:mod:`.refine`) can end in the same
local minimum of (13), far from the global one.  The objective of (13) is the tracking cost
minus a maximum of convex discrimination quadratics, concave where the discrimination term
dominates, so its local minima lie on the boundary of the input polytope, mostly at vertices of
the input box: inputs at their bounds that switch a few times over the horizon (the bang-bang
inputs of input design).  :func:`multi_start` therefore evaluates ``f`` at every vertex of the
box whose sign pattern switches at most ``max_switches`` times in time (each input channel with
its own polarity, all channels switching at the same samples), keeps the feasible ones (the
polytope may have more rows than the box) and refines from the best ``n_starts`` of them.  The
result is never worse than the point given.

On the recorded closed-loop steps of the two example scenarios (``benchmarks/closed_loop_quality.py``)
the refinement alone ends above the certified global optimum on 8 of 400 steps; the 92 vertices
with at most two switches (``T_f = 10``) and four refinements from them, run only on the 42
steps whose certified gap exceeds ``1e-3``, reach it on all 400.  This is a heuristic, not a
certificate: the certified gap of a step stays what the relaxation (and a branch and bound,
:mod:`.branch_bound`) proves.

Its cost is that of ``n_starts`` refinements and of the vertices' evaluation (at most
:data:`MAX_VERTEX_WORK` multiply-adds): about half a millisecond on the example, but some 10 ms
for banks with hundreds of terms (4 modes with ``T_b = T_f = 20``, 8 modes with 10), whose QPs
have a row per term: run it only where the gap is large (:data:`VERTEX_GAP`) and under a
deadline.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from ..errors import ProblemError
from .problem import DiscriminationProblem
from .randomization import LineData, _objective, _violation
from .refine import Refiner, RefineStatus

__all__ = ["MultiStartResult", "box_of", "switching_patterns", "vertex_candidates", "multi_start",
           "MAX_VERTICES", "MAX_VERTEX_WORK", "VERTEX_GAP", "VERTEX_MAX_TERMS", "warm_up"]

#: Largest number of vertices evaluated per call (fewer switches are allowed beyond it).
MAX_VERTICES = 1024
#: Largest number of multiply-adds spent on evaluating vertices per call (about a millisecond):
#: a vertex costs ``K n^2`` for the terms, so large problems get fewer switches.
MAX_VERTEX_WORK = 2_000_000
#: The relative certified gap above which a solver should run :func:`multi_start` (the steps below
#: it were all at the global optimum on the example; see the module docstring).
VERTEX_GAP = 1e-3
#: Without a time limit a solver runs :func:`multi_start` only on problems of at most this many
#: terms (the example has 10, ``quadruple-tank`` 30): each start is a refinement whose QPs grow
#: with the terms, and on the larger banks (120 and 280 terms) four starts cost some 10 ms, which
#: would set the tail of the step times.  Under a time limit any size runs, until the deadline.
VERTEX_MAX_TERMS = 32
#: A vertex counts as feasible when it violates no row by more than this.
_FEASIBILITY_TOL = 1e-9
#: A refined point must improve on the best so far by this much (relative) to replace it.
_IMPROVEMENT = 1e-12


@dataclass(frozen=True, eq=False)
class MultiStartResult:
    """Result of :func:`multi_start`.

    Attributes
    ----------
    u, objective
        The best point (the one given unless a refinement from a vertex beat it) and its objective.
    improved
        Whether a vertex start gave a better point.
    n_vertices, n_starts
        Feasible vertices evaluated, and refinements run from them.
    stopped_by_deadline
        Whether the deadline cut the refinements short.
    elapsed_ms
        Wall time of the call.
    """

    u: np.ndarray | None
    objective: float
    improved: bool
    n_vertices: int
    n_starts: int
    stopped_by_deadline: bool = False
    elapsed_ms: float = 0.0


def box_of(problem: DiscriminationProblem) -> tuple[np.ndarray, np.ndarray] | None:
    """The box ``lo <= u <= hi`` given by the polytope's rows with a single nonzero, or None when some
    variable has no finite bound from such rows (or the box is empty)."""
    n = problem.n
    Q_c = np.asarray(problem.Q_c, dtype=float)
    q_c = np.asarray(problem.q_c, dtype=float)
    if not n or not Q_c.shape[0]:
        return None
    lo = np.full(n, -np.inf)
    hi = np.full(n, np.inf)
    if not _box_rows(np.ascontiguousarray(Q_c), np.ascontiguousarray(q_c), lo, hi):
        return None
    return lo, hi


@njit(cache=True)
def _box_rows(Q_c, q_c, lo, hi):
    """Tighten ``lo, hi`` by every row of ``|Q_c u + q_c| <= 1`` with a single nonzero; whether
    every variable got a finite, non-empty interval (exact: only divisions, minima and maxima)."""
    rows, n = Q_c.shape
    for i in range(rows):
        col = -1
        count = 0
        for j in range(n):
            if Q_c[i, j] != 0.0:
                count += 1
                col = j
        if count != 1:
            continue
        a = Q_c[i, col]
        first = (-1.0 - q_c[i]) / a
        second = (1.0 - q_c[i]) / a
        lo[col] = max(lo[col], min(first, second))
        hi[col] = min(hi[col], max(first, second))
    for j in range(n):
        if not (abs(lo[j]) < np.inf and abs(hi[j]) < np.inf and lo[j] <= hi[j]):
            return False
    return True


@lru_cache(maxsize=16)
def switching_patterns(steps: int, n_inputs: int = 1, max_switches: int = 2,
                       max_vertices: int = MAX_VERTICES) -> np.ndarray:
    """Sign patterns ``(P, steps * n_inputs)`` of ``+-1`` that switch at most ``max_switches`` times in time.

    Entries are stacked by time, then channel (the order of ``u_f``); every channel has its own
    polarity and all switch at the same samples.  Patterns with fewer switches come first; the
    count stops at ``max_vertices`` (the largest number of switches that fits; the patterns without
    a switch are always there).  Read-only, cached.
    """
    if steps < 1 or n_inputs < 1 or max_switches < 0:
        raise ProblemError(f"switching_patterns: need steps, n_inputs >= 1 and max_switches >= 0, got "
                           f"{steps}, {n_inputs}, {max_switches}")
    polarities = np.array(list(itertools.product((1.0, -1.0), repeat=n_inputs)))  # (2^m, m)
    patterns: list[np.ndarray] = []
    for switches in range(min(max_switches, steps - 1) + 1):
        count = math.comb(steps - 1, switches) * polarities.shape[0]
        if patterns and len(patterns) + count > max_vertices:
            break
        for cuts in itertools.combinations(range(1, steps), switches):
            base = np.ones(steps)
            for c in cuts:
                base[c:] = -base[c:]
            patterns.extend((base[:, None] * polarities[:, None, :]).reshape(polarities.shape[0], -1))
    out = np.array(patterns)
    out.setflags(write=False)
    return out


@njit(cache=True)
def _vertex_values(P, Q_J, q_J, M, m, z, Q_c, q_c, R, r, s, tol, out):
    """``out[i] = f(P[i])`` when ``P[i]`` is feasible to ``tol``, else ``inf``."""
    for i in range(P.shape[0]):
        u = P[i]
        if _violation(u, Q_c, q_c, R, r, s) > tol:
            out[i] = np.inf
        else:
            out[i] = _objective(u, Q_J, q_J, M, m, z)


def vertex_candidates(problem: DiscriminationProblem, *, max_switches: int = 2, n_inputs: int = 1,
                      line_data: LineData | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The feasible box vertices of :func:`switching_patterns`, best first, and their objectives.

    Empty when the polytope has no finite box (:func:`box_of`) or ``n`` is not a multiple of
    ``n_inputs``.  At most :data:`MAX_VERTEX_WORK` multiply-adds are spent: a large problem gets
    the vertices with fewer switches only.
    """
    n = problem.n
    box = box_of(problem)
    if box is None or n % n_inputs:
        return np.zeros((0, n)), np.zeros(0)
    lo, hi = box
    per_vertex = n * n * (len(problem.terms) + len(problem.separation) + 1) + n * problem.Q_c.shape[0]
    cap = int(min(MAX_VERTICES, max(1, MAX_VERTEX_WORK // max(per_vertex, 1))))
    patterns = switching_patterns(n // n_inputs, n_inputs, max_switches, cap)
    points = 0.5 * (lo + hi) + 0.5 * (hi - lo) * patterns
    data = LineData(problem) if line_data is None else line_data
    values = np.empty(points.shape[0])
    _vertex_values(points, *data._objective_data, data.Q_c, data.q_c, data.R, data.r,  # type: ignore[call-arg]
                   data.s, _FEASIBILITY_TOL, values)
    order = np.argsort(values, kind="stable")
    order = order[np.isfinite(values[order])]
    return points[order], values[order]


def multi_start(problem: DiscriminationProblem, u: np.ndarray | None, objective: float = math.inf, *,
                n_starts: int = 4, max_switches: int = 2, n_inputs: int = 1, refiner: Refiner | None = None,
                deadline: float | None = None) -> MultiStartResult:
    """Refine from the best ``n_starts`` box vertices (see the module docstring); never worse than ``u``.

    Parameters
    ----------
    problem
        The nonconvex problem (the common form of eqs. (11)-(13)).
    u, objective
        The best point known and its objective (None and ``inf`` when there is none).
    n_starts
        Refinements run, from the feasible vertices with the lowest objectives.
    max_switches, n_inputs
        The vertices: sign patterns switching at most ``max_switches`` times over the horizon,
        for ``n_inputs`` channels (``n = T_f n_inputs``).
    refiner
        A :class:`~afdmpc.solvers.refine.Refiner` of ``problem``, if already built.
    deadline
        A ``time.perf_counter()`` value after which no refinement starts (a running one stops).

    Returns
    -------
    MultiStartResult
    """
    start = time.perf_counter()
    for name, value, low in (("n_starts", n_starts, 0), ("max_switches", max_switches, 0),
                             ("n_inputs", n_inputs, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ProblemError(f"{name}: expected an integer >= {low}, got {value!r}")
    refiner = Refiner(problem) if refiner is None else refiner
    best_u = None if u is None else np.asarray(u, dtype=float)
    best = float(objective) if best_u is not None else math.inf
    points, _ = vertex_candidates(problem, max_switches=max_switches, n_inputs=n_inputs,
                                  line_data=refiner._lines)
    improved = stopped = False
    runs = 0
    for point in points[:n_starts]:
        if deadline is not None and time.perf_counter() > deadline:
            stopped = True
            break
        res = refiner.run(point, deadline=deadline)
        runs += 1
        threshold = best - _IMPROVEMENT * (1.0 + abs(best)) if math.isfinite(best) else math.inf
        if res.objective < threshold and res.status is not RefineStatus.INFEASIBLE_START:
            best_u, best, improved = res.u, float(res.objective), True
    return MultiStartResult(best_u, best, improved, int(points.shape[0]), runs, stopped,
                            1e3 * (time.perf_counter() - start))


def warm_up() -> None:
    """Compile (or load) the kernel of :func:`vertex_candidates` with the argument types of a step.

    :func:`afdmpc.solvers.sdp_fast.warm_up_step_kernels` covers the refinement's kernels; a
    controller that calls :func:`multi_start` should call this once before its loop as well.
    """
    from .sdp_fast.warmup import _tiny_problem, _variants

    for variant in _variants(_tiny_problem()):
        multi_start(variant, None, n_starts=1)
