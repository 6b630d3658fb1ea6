"""``solve_discrimination``: the nonconvex problems (11)-(13) by relaxation, randomisation, refinement.

Three methods:

``"sdr"``
    The paper's method as is (Section 4): the relaxation (14), then, unless its solution has rank
    one, Algorithm 1 (:mod:`.randomization`, exact line searches).
``"refined"`` (the default)
    ``"sdr"``, then the convex-concave refinement of :mod:`.refine` from the best point found and
    from the next best distinct ones (``n_starts`` in all); never worse than ``"sdr"`` with the same
    draws.  When the relaxed centre ``phi`` is itself feasible and within ``1e-9`` (relative, the
    SDP's tolerance) of the certified bound, it is returned at once, without the draws (the
    generator is advanced as they would have advanced it).  A step whose certified relative gap is
    still above ``bb_gap`` then goes to the branch and bound of :mod:`.branch_bound` (the relaxation
    already solved is its root, the refined point its incumbent) for what is left of the time limit
    (``branch_bound``: ``"deadline"`` by default, i.e. only when the call has one); the better point
    and the higher certified bound are kept, so it never returns a worse point than the refinement
    alone.
``"global"``
    Spatial branch and bound by SCIP (:mod:`.global_`), a yardstick for small instances.

Every result carries the relaxation's certified lower bound (SCIP's dual bound for
``"global"``), so the gap ``objective - lower_bound`` measures the quality of the point at every
step, and is zero when the relaxation is tight.  Before returning, the point is checked (finite,
feasible to ``FEASIBILITY_TOL``) and the bound too (never above the objective beyond round-off;
otherwise it is dropped and the reason put in ``info``).  Numerical trouble never raises: the
status says what happened (see :class:`~afdmpc.solvers.problem.SolveStatus`).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ..errors import SettingsError, SolverUnavailableError
from ..settings import BranchBoundMode, SDPSolver, SolveMethod, SolverSettings, check_draws, number_setting
from .branch_bound import BranchBoundSettings, branch_and_bound
from .multistart import VERTEX_GAP, VERTEX_MAX_TERMS, multi_start
from .multistart import warm_up as warm_up_multistart
from .problem import (
    BOUND_TOL,
    FEASIBILITY_TOL,
    DiscriminationProblem,
    DiscriminationResult,
    SolverInfo,
    SolveStatus,
    SolveTimings,
    build_result,
    verified_result,
)
from .randomization import CLIP_TOL, LineData, checked_point, randomize, violation_value
from .refine import Refiner, RefineStatus
from .sdp import SDPData, SDPSolution, SDPStatus, relax, solve_sdp
from .sdp_fast.generation import WorkingSetMemory
from .warm_start import MAX_QPS as WARM_START_QPS
from .warm_start import certified_start
from .warm_start import warm_up as warm_up_warm_start

__all__ = ["solve_discrimination", "SolverSettings", "WorkingSetMemory", "warm_up", "METHODS", "OPTIMALITY_GAP",
           "FEASIBILITY_TOL", "BOUND_TOL", "SDP_TOL", "LOOSE_TOL_SHARE", "LOOSE_TOL_MAX"]

METHODS = tuple(m.value for m in SolveMethod)
#: A point whose relative gap to the certified bound is at most this is reported OPTIMAL.
OPTIMALITY_GAP = 1e-6
#: An inexact relaxation whose own relative gap exceeds this is solved again by the fallback.
_SDP_RETRY_GAP = 1e-4
#: Starting points closer than this (infinity norm) to one already refined are skipped ...
_DISTINCT = 1e-6
#: ... and so are those within this fraction of the extent of all the points.
_SPREAD = 0.1
#: ``"refined"`` refines unless the relative gap is already below this: far below OPTIMALITY_GAP
#: (a point optimal to 1e-6 can still be improved cheaply), but not below the accuracy of the
#: bound itself (the SDP solves to ~1e-9 relative), where no improvement could be confirmed.
_REFINE_GAP = 1e-8
#: ``"refined"`` takes the relaxed centre ``phi = U[:n, n]`` as it is, without draws or refinement,
#: when it is feasible and its relative gap to the certified bound is at most this: the
#: relaxation is tight at ``phi`` to the tolerance of the SDP solve itself (``tol = 1e-9``), so
#: any other point could be better by at most that much.  (On the example two thirds of the
#: steps are such: the relaxation is tight but its solution has rank two or more, the analytic
#: centre of an optimal face that also holds ``[phi; 1][phi; 1]'``.)
_CENTRE_GAP = 1e-9


#: The built-in SDP solver's own tolerance (relative gap of the relaxation).
SDP_TOL = 1e-9
#: After a step that left its gap open, the relaxation is solved to this share of the expected
#: gap (:func:`solve_discrimination`, ``expected_gap``) ...
LOOSE_TOL_SHARE = 1e-3
#: ... but never to a tolerance above this: on the example's loose steps (gaps of 6e-5 to 5e-2)
#: 11.8 interior-point iterations instead of 15.6, a bound lower by at most 2.6e-6 (relative).
LOOSE_TOL_MAX = 1e-5
#: The wall time (s) the fallback backend of the relaxation last took, per backend and order of
#: the relaxation's matrix (each older time shrunk by :data:`_FALLBACK_COST_DECAY` per fallback
#: solve or skip): under a deadline the fallback is started only when that much time is left,
#: since a backend cannot be stopped inside its setup (Clarabel's takes milliseconds) and its
#: answer would come too late to be used.
_FALLBACK_COST: dict[tuple[str, int], float] = {}
_FALLBACK_COST_DECAY = 0.9
_FALLBACK_COST_SIZE = 64


#: The wall time (s) of the last warm starts per problem shape ``(n, K, J)`` (the envelope, as
#: :data:`_FALLBACK_COST`): under a deadline a warm start is tried only when that much is left
#: (its QPs and its certificate cannot be cut, and the relaxation would then have no time).
_WARM_START_COST: dict[tuple[str, int], float] = {}


def _relative_gap(objective: float, bound: float | None) -> float:
    if bound is None or not math.isfinite(objective):
        return math.inf
    return (objective - bound) / max(1.0, abs(objective))


def _note_cost(table: dict, key: Any, seconds: float) -> None:
    """Remember a wall time in ``table`` (:data:`_FALLBACK_COST`, :data:`_WARM_START_COST`) as the
    envelope of the times seen, each older one shrunk by :data:`_FALLBACK_COST_DECAY`."""
    if key not in table and len(table) >= _FALLBACK_COST_SIZE:
        table.pop(next(iter(table)))
    table[key] = max(seconds, _FALLBACK_COST_DECAY * table.get(key, 0.0))


def _fallback_of(s: SolverSettings) -> SDPSolver | None:
    """The backend tried when the relaxation's first one fails: another one than the first."""
    fallback = s.sdp_fallback
    if fallback is s.sdp_solver:
        fallback = SDPSolver.FAST if s.sdp_solver is SDPSolver.CLARABEL else SDPSolver.CLARABEL
    return fallback


def time_fallback(problem: DiscriminationProblem, settings: SolverSettings) -> None:
    """Solve the relaxation of ``problem`` once by the fallback backend of ``settings`` and remember
    how long it took (:data:`_FALLBACK_COST`): a controller does this at its warm-up, so that its
    first fallback under a deadline is not started without the time it needs."""
    fallback = _fallback_of(settings)
    if fallback is None:
        return
    seconds = math.inf
    try:
        data = relax(problem, tighten=settings.tighten)
        for _ in range(2):  # the second solve's time: the first may pay for the backend's first call
            t0 = time.perf_counter()
            solve_sdp(data, fallback.value)
            seconds = time.perf_counter() - t0
    except Exception:  # noqa: BLE001 - a missing or failing backend: nothing to measure
        return
    _FALLBACK_COST.pop((fallback.value, data.size), None)  # a fresh measurement, not an envelope
    _note_cost(_FALLBACK_COST, (fallback.value, data.size), seconds)


def _needs_fallback(sol: SDPSolution) -> bool:
    """No matrix (without an infeasibility proof), a vacuous one (a primal residual far above
    tolerance, or a bound above what the matrix attains), or an inexact one whose own gap is wide.

    An unboundedness claim is checked by the fallback backend too (see :func:`_better_relaxation`).
    """
    if sol.status is SDPStatus.INFEASIBLE:
        return False
    if sol.U is None or sol.lower_bound is None or sol.is_vacuous:
        return True
    if sol.status is SDPStatus.OPTIMAL:
        return False
    return _relative_gap(sol.primal_objective, sol.lower_bound) > _SDP_RETRY_GAP


def _better_relaxation(second: SDPSolution, first: SDPSolution) -> bool:
    """Whether the fallback's solution replaces the first: a matrix where there was none, or a
    higher certified bound (or a bound where there was none), or a claim of infeasibility or
    unboundedness where the first had no usable matrix.  A first claim of unboundedness
    stands unless the fallback solves the relaxation to optimality with a certified bound."""
    if first.status is SDPStatus.UNBOUNDED:
        return second.status is SDPStatus.OPTIMAL and second.U is not None and second.lower_bound is not None
    if second.U is None:  # a proof of infeasibility or of unboundedness where the first had nothing
        return (second.status in (SDPStatus.INFEASIBLE, SDPStatus.UNBOUNDED)
                and (first.U is None or first.is_vacuous))
    if first.U is None or first.lower_bound is None or first.is_vacuous:
        return not second.is_vacuous
    return second.lower_bound is not None and second.lower_bound > first.lower_bound


_SDP_STATUS = {
    SDPStatus.OPTIMAL: SolveStatus.OPTIMAL,
    SDPStatus.INACCURATE: SolveStatus.SUBOPTIMAL,
    SDPStatus.INFEASIBLE: SolveStatus.INFEASIBLE,
    SDPStatus.UNBOUNDED: SolveStatus.UNBOUNDED,
    SDPStatus.MAX_ITERATIONS: SolveStatus.FAILED,
    SDPStatus.TIME_LIMIT: SolveStatus.TIME_LIMIT,
    SDPStatus.FAILED: SolveStatus.FAILED,
}
"""The relaxation's statuses as the public :class:`SolveStatus` (for a relaxation without a matrix)."""


def unbounded_ray(problem: DiscriminationProblem, u0: np.ndarray) -> bool:
    """Whether a feasible ``u0`` starts a ray ``u0 + a d`` (``a >= 0``) that certifies unboundedness.

    ``d`` is the direction of ``u0`` projected onto the null space of ``Q_c`` (so the polytope
    holds along the ray); the ray certifies when every separation constraint
    ``c2 a^2 + c1 a + c0 >= 1`` holds for all ``a >= 0`` and every piece ``J - q_k`` of the
    objective falls without bound along it (negative curvature, or none and a negative slope).
    Exact up to the rounding of the projection; False whenever it cannot tell.
    """
    n = problem.n
    norm = float(np.linalg.norm(u0))
    if not norm > 0.0:
        return False
    d = u0 / norm
    if problem.Q_c.shape[0]:
        _, sv, Vt = np.linalg.svd(problem.Q_c)
        rank = int(np.sum(sv > 1e-12 * max(1.0, float(sv.max()))))
        null = Vt[rank:]
        if not len(null):
            return False
        d = null.T @ (null @ d)
        if not float(np.linalg.norm(d)) > 1e-9:
            return False
        d = d / float(np.linalg.norm(d))
    terms = problem.terms
    A = problem.Q_J[None] - terms.M if len(terms) else problem.Q_J[None]
    b = problem.q_J[None] - terms.m if len(terms) else problem.q_J[None]
    curvature = np.einsum("i,kij,j->k", d, A, d)
    slope = (A @ u0 + b) @ d
    scale = 1e-10 * (1.0 + float(np.abs(A).max()) + float(np.abs(b).max()))
    if not np.all((curvature < -scale) | ((np.abs(curvature) <= scale) & (slope < -scale))):
        return False
    sep = problem.separation
    for R, r, s in zip(sep.M, sep.m, sep.z, strict=True):
        c2 = float(d @ R @ d)
        c1 = 2.0 * float((R @ u0 + r) @ d)
        c0 = float(u0 @ R @ u0 + 2.0 * r @ u0 + s)
        if c0 < 1.0 or c2 < 0.0 or (c1 < 0.0 and c1 * c1 > 4.0 * c2 * (c0 - 1.0)):
            return False
    return bool(n)


def _settings(settings: SolverSettings | None, overrides: dict[str, Any]) -> SolverSettings:
    if settings is None:
        settings = SolverSettings()
    elif not isinstance(settings, SolverSettings):
        raise SettingsError(f"expected a SolverSettings or None, got {type(settings).__name__}", field="settings")
    if not overrides:
        return settings
    return settings.replace(**overrides)


def _generator(rng: object, settings: SolverSettings) -> np.random.Generator:
    if rng is None:
        return np.random.default_rng(settings.seed)
    if not isinstance(rng, np.random.Generator):
        raise SettingsError(f"expected a numpy.random.Generator or None, got {type(rng).__name__}", field="rng")
    return rng


def solve_discrimination(problem: DiscriminationProblem, settings: SolverSettings | None = None,
                         rng: np.random.Generator | None = None, *, deadline: float | None = None,
                         memory: WorkingSetMemory | None = None, warm_start: object = None,
                         expected_gap: object = None, polish_first: object = True,
                         **overrides: Any) -> DiscriminationResult:
    """Solve the discrimination problem (the common form of eqs. (11)-(13)); see the module docstring.

    Parameters
    ----------
    problem
        The nonconvex problem.
    settings
        :class:`~afdmpc.settings.SolverSettings` (default: ``SolverSettings()``).
    rng
        The draws come from ``rng`` when given (a ``numpy.random.Generator``, advanced by the
        call), else from ``numpy.random.default_rng(settings.seed)``: the same seed gives the
        same result.
    deadline
        An absolute ``time.perf_counter()`` time that bounds the whole call, the relaxation
        included: the interior-point method, the fallback backend, the draws and the refinement
        stop there, and the call returns the best point it has with status TIME_LIMIT (no point
        when the relaxation itself was cut).  None: no deadline.  The settings'
        ``time_budget_ms`` is another, softer limit, counted from the start of the call, on the
        draws and the refinement only (at least one chunk of draws runs).
    memory
        A :class:`~afdmpc.solvers.sdp_fast.WorkingSetMemory` kept across the calls of one closed
        loop, or None: the fast SDP solver's constraint generation then starts from the rows
        active at the previous relaxation of the same shape (fewer rows and rounds on the large
        banks; the bound is the relaxation's either way, within its tolerance).
    warm_start
        A point of ``n`` entries near the solution (in a closed loop: the last plan shifted by
        one sample), or None.  With ``"refined"`` and the setting ``warm_start`` (on by
        default) it is refined first, and when the point reached is certified globally optimal
        by a dual certificate of the relaxation (:mod:`.warm_start`), that point is returned
        without solving the relaxation (``info["warm_start"]`` says ``"certified"``, or why not;
        the generator advances as the draws would have advanced it).  Otherwise the local
        optimum it reached is one more start of the refinement that follows.
    expected_gap
        The certified relative gap that this problem is expected to keep open (in a closed loop:
        the last step's, after a step that ended ``suboptimal``), or None.  With ``"refined"``,
        the setting ``warm_start`` and the built-in SDP solver, the relaxation is then solved to
        the relative tolerance ``LOOSE_TOL_SHARE * expected_gap`` (at least the solver's default
        ``1e-9``, at most :data:`LOOSE_TOL_MAX`) instead of ``1e-9``: a bound that is 1 % below
        the point gains nothing from its last four interior-point iterations.  The bound stays
        certified (the dual point reached is checked); ``info["sdp_tol"]`` gives the tolerance
        when it was loosened.  A ``warm_start`` is then not tried for a certificate: it is a
        start of the refinement in place of the last of the ``n_starts`` distinct draws (the
        best draw is refined still, so the point is never worse than the paper's method's).
    polish_first
        With a ``warm_start`` tried for a certificate: polish it as it is (Newton on its KKT
        system, with corrections of its active sets) and certify that, before refining it
        (default True).  In the example's loop the polish alone certifies about three in four
        of the certified steps, with no QP; where it rarely does (``quadruple-tank``: about one
        attempt in eight) it costs more than it saves, and the controller turns it off (see
        :class:`~afdmpc.controller.Controller`).  ``info["warm_start_polish"]`` says
        ``"certified"`` or ``"failed"`` when it was tried.
    **overrides
        Fields of :class:`~afdmpc.settings.SolverSettings` that replace those of ``settings``:
        ``solve_discrimination(problem, method="refined", n_draws=50, seed=0)``.

    Returns
    -------
    DiscriminationResult
        ``status``: OPTIMAL when the relaxation has rank one and is tight at its solution, or the
        relative gap to the certified bound is at most ``OPTIMALITY_GAP``, or SCIP proved
        optimality; SUBOPTIMAL otherwise; INFEASIBLE when the relaxation is infeasible;
        UNBOUNDED when it is unbounded below (no point); NO_FEASIBLE_POINT when no draw gave a
        feasible point; TIME_LIMIT when the deadline or the budget cut the solve (with the best
        point so far, if any); FAILED on numerical failure.  ``timings``
        (:class:`~afdmpc.solvers.problem.SolveTimings`, ms): ``sdp``, ``randomization``,
        ``refine``, ``branch_bound`` (when it ran), ``total``; ``info``:
        :class:`~afdmpc.solvers.problem.SolverInfo` (``nodes``, ``bb_status`` and
        ``bb_gap_before``, the relative gap it started from, when the branch and bound ran).

    Raises
    ------
    SettingsError
        For an unknown setting, an invalid value or a ``problem`` that is no DiscriminationProblem.
    SolverUnavailableError
        For a missing optional solver (pyscipopt for ``"global"``).
    """
    t_start = time.perf_counter()
    s = _settings(settings, overrides)
    if not isinstance(problem, DiscriminationProblem):
        raise SettingsError(f"expected a DiscriminationProblem, got {type(problem).__name__}", field="problem")
    if deadline is not None and not (type(deadline) is float and deadline == deadline):  # a float: as it is
        deadline = number_setting("deadline", deadline)  # a number (an int beyond a float: refused)
    if memory is not None and not isinstance(memory, WorkingSetMemory):
        raise SettingsError(f"expected a WorkingSetMemory or None, got {type(memory).__name__}", field="memory")
    if s.method is SolveMethod.GLOBAL:
        return _solve_global(problem, s, deadline, t_start)
    check_draws(s.n_draws, problem.n)
    start = _warm_start_point(warm_start, problem.n)
    tol = _relaxation_tolerance(expected_gap, s)
    if not isinstance(polish_first, (bool, np.bool_)):
        raise SettingsError(f"expected True or False, got {_short(polish_first)}", field="polish_first")
    return _Solve(problem, s, _generator(rng, s), deadline, t_start, memory, start, tol,
                  loose=expected_gap is not None, polish_first=bool(polish_first)).run()


def _relaxation_tolerance(expected_gap: object, s: SolverSettings) -> float | None:
    """The fast SDP solver's tolerance for a step expected to keep the relative gap ``expected_gap``
    open (None: its default); a SettingsError for anything but None or a non-negative number."""
    if expected_gap is None:
        return None
    gap = float(number_setting("expected_gap", expected_gap, lo=0.0) or 0.0)
    if not (s.warm_start and s.method is SolveMethod.REFINED and s.sdp_solver is SDPSolver.FAST):
        return None
    tol = min(LOOSE_TOL_MAX, max(SDP_TOL, LOOSE_TOL_SHARE * gap))
    return None if tol <= SDP_TOL else tol


def _warm_start_point(warm_start: object, n: int) -> np.ndarray | None:
    """``warm_start`` as a float vector of ``n`` entries (None: none); a SettingsError otherwise."""
    if warm_start is None:
        return None
    try:
        point = np.array(warm_start, dtype=float).reshape(-1)
    except (TypeError, ValueError, OverflowError):
        point = None
    if point is None or point.shape != (n,) or not np.isrealobj(point):
        raise SettingsError(f"expected {n} real numbers or None, got {_short(warm_start)}", field="warm_start")
    return point


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."



class _Solve:
    """One call of :func:`solve_discrimination` by relaxation (14), Algorithm 1 and refinement."""

    def __init__(self, problem: DiscriminationProblem, settings: SolverSettings,
                 rng: np.random.Generator, deadline: float | None, t_start: float,
                 memory: WorkingSetMemory | None = None, warm_start: np.ndarray | None = None,
                 sdp_tol: float | None = None, loose: bool = False, polish_first: bool = True) -> None:
        self.problem = problem
        self.polish_first = polish_first
        self.memory = memory
        self.sdp_tol = sdp_tol  # the relaxation's tolerance when loosened (see _relaxation_tolerance)
        self.warm_start = warm_start if settings.warm_start and settings.method is SolveMethod.REFINED else None
        # a gap is expected to stay open: the warm start is no candidate for a certificate, only a
        # start of the refinement; so is the point a failed certificate reached
        self.loose = loose
        self.seed = self.warm_start if loose else None
        if loose:
            self.warm_start = None
        self.line_data: LineData | None = None
        self.refiner: Refiner | None = None  # the warm start's, reused by the refinement when unchanged
        self.s = settings
        self.rng = rng
        self.deadline = deadline  # the hard one: everything stops there
        budget = None if settings.time_budget_ms is None else t_start + 1e-3 * settings.time_budget_ms
        # the draws and the refinement stop at the earlier of the two
        self.soft = budget if deadline is None else (deadline if budget is None else min(budget, deadline))
        self.t_start = t_start
        self.timings: dict[str, float] = {}
        self.info: dict[str, Any] = {}

    def _past(self) -> bool:
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def finish(self, u: np.ndarray | None, objective: float, lower_bound: float | None,
               status: SolveStatus, rank: int | None = None, n_draws: int = 0) -> DiscriminationResult:
        """Build the result and verify it, once (:func:`~afdmpc.solvers.problem.verified_result`)."""
        self.timings["total"] = 1e3 * (time.perf_counter() - self.t_start)
        raw = build_result(u, objective, lower_bound, status, self.s.method.value, rank, n_draws,
                      SolveTimings.of(self.timings), SolverInfo.of(self.info))
        result = verified_result(self.problem, raw, self.s.method.value, rejected=SolveStatus.NO_FEASIBLE_POINT)
        if result.u is not None and result.lower_bound is None and unbounded_ray(self.problem, result.u):
            # no certified bound, and the point lies on a feasible ray along which the objective
            # falls without bound: the problem is unbounded, and no point is its answer
            info = result.info if isinstance(result.info, SolverInfo) else SolverInfo()
            return DiscriminationResult(None, -math.inf, None, SolveStatus.UNBOUNDED, result.method,
                                        rank=result.rank, n_draws=result.n_draws, timings=result.timings,
                                        info=info.with_(verification="a feasible ray of unbounded descent "
                                                                     "through the point"))
        return result

    def run(self) -> DiscriminationResult:
        data = None
        if self.warm_start is not None:
            data = relax(self.problem, tighten=self.s.tighten)
            certified = self._certified_start(data, self.warm_start)
            if certified is not None:
                return certified
        t_sdp = self.t_start if data is None else time.perf_counter()
        try:
            sol = self._relaxation(data)
        except (SolverUnavailableError, SettingsError):
            raise
        except Exception as exc:  # noqa: BLE001 - numerical trouble must not raise
            self.timings["sdp"] = 1e3 * (time.perf_counter() - t_sdp)
            self.info["error"] = f"relaxation: {exc!r}"
            return self.finish(None, math.nan, None, SolveStatus.FAILED)
        self.timings["sdp"] = 1e3 * (time.perf_counter() - t_sdp)
        if sol.U is None or not np.isfinite(sol.U).all():
            status = _SDP_STATUS[sol.status] if sol.U is None else SolveStatus.FAILED
            if status is SolveStatus.SUBOPTIMAL:  # inaccurate, but no matrix
                status = SolveStatus.FAILED
            return self.finish(None, math.nan, None, status)
        if sol.status is SDPStatus.UNBOUNDED:
            return self.finish(None, -math.inf, None, SolveStatus.UNBOUNDED)
        if self._past():
            self.info["deadline_hit"] = "after the relaxation"
            return self.finish(None, math.nan, sol.lower_bound, SolveStatus.TIME_LIMIT, sol.rank)
        try:
            return self._after_relaxation(sol)
        except (SolverUnavailableError, SettingsError):
            raise
        except Exception as exc:  # noqa: BLE001 - numerical trouble must not raise
            self.info["error"] = repr(exc)
            return self.finish(None, math.nan, sol.lower_bound, SolveStatus.FAILED, sol.rank, self.s.n_draws)

    # -- the warm start, certified by the relaxation's dual ------------------------------------
    def _certified_start(self, data: SDPData, start: np.ndarray) -> DiscriminationResult | None:
        """The refined warm start when it is certified optimal (:func:`.warm_start.certified_start`),
        else None (``info["warm_start"]`` says why; the relaxation is then solved as without it)."""
        t0 = time.perf_counter()
        s, problem = self.s, self.problem
        key: Any = (problem.n, len(problem.terms), problem.Q_c.shape[0])
        expected = _WARM_START_COST.get(key)
        left = None if self.deadline is None else self.deadline - t0
        if left is not None and left <= 0.0:
            self.info["warm_start"] = "skipped: the deadline has passed"
            return None
        if left is not None and expected is not None and left < expected:
            _note_cost(_WARM_START_COST, key, 0.0)  # the estimate shrinks: tried again once it fits
            self.info["warm_start"] = (f"skipped: {1e3 * left:.2f} ms left before the deadline, "
                                       f"the last warm starts took {1e3 * expected:.2f} ms")
            return None
        try:
            local = certified_start(problem, start, data, self._warm_start_refiner, deadline=self.soft,
                                    polish_first=self.polish_first)
        except Exception as exc:  # noqa: BLE001 - numerical trouble must not raise: the relaxation follows
            self.info["warm_start"] = f"failed: {exc!r}"
            self.timings["warm_start"] = 1e3 * (time.perf_counter() - t0)
            return None
        elapsed = time.perf_counter() - t0
        _note_cost(_WARM_START_COST, key, elapsed)
        self.timings["warm_start"] = 1e3 * elapsed
        if local.polish is not None:
            self.info["warm_start_polish"] = local.polish
        if not local.certified or local.u is None:
            self.info["warm_start"] = local.reason
            if local.u is not None:  # the local optimum reached: a start of the refinement that follows
                self.seed = local.u
            return None
        # the generator advances as the draws would have advanced it (as for the relaxed centre)
        self.rng.standard_normal((s.n_draws, problem.n))
        self.info["warm_start"] = "certified"
        self.timings.update(sdp=0.0, randomization=0.0, refine=0.0)
        return self.finish(local.u, local.objective, local.lower_bound, SolveStatus.OPTIMAL, 1, 0)

    def _warm_start_refiner(self) -> Refiner:
        """The refiner of the warm start (built only when the shifted plan is not certified as it
        is); the refinement after the relaxation reuses it and its line data."""
        self.line_data = LineData(self.problem)
        self.refiner = Refiner(self.problem, max_iter=min(self.s.max_refine_iter, WARM_START_QPS),
                               line_data=self.line_data)
        return self.refiner

    # -- the relaxation (14), with the fallback backend ---------------------------------------
    def _relaxation(self, data: SDPData | None = None) -> SDPSolution:
        s = self.s
        if data is None:
            data = relax(self.problem, tighten=s.tighten)
        options: dict[str, Any] = {}
        if self.memory is not None and s.sdp_solver is SDPSolver.FAST:
            options["memory"] = self.memory
        if self.sdp_tol is not None:
            options["tol"] = self.sdp_tol
            self.info["sdp_tol"] = self.sdp_tol
        sol = solve_sdp(data, s.sdp_solver.value, deadline=self.deadline, **options)
        used = s.sdp_solver.value
        fallback = _fallback_of(s)  # another backend: Clarabel's is the fast solver, and vice versa
        if fallback is not None and _needs_fallback(sol) and not self._past():
            self.info.update(sdp_first_status=sol.status.value, sdp_first_message=sol.message)
            second = self._fallback_relaxation(data, fallback)
            if second is not None and _better_relaxation(second, sol):
                sol, used = second, fallback.value
        self.info.update(sdp_status=sol.status.value, sdp_iterations=sol.iterations, sdp_solver=used)
        if sol.message:
            self.info["sdp_message"] = sol.message
        return sol

    def _fallback_relaxation(self, data: SDPData, fallback: SDPSolver) -> SDPSolution | None:
        """The relaxation solved by the fallback backend, or None: the backend is missing, or under
        a deadline the time left is less than its last solve of this order took (:data:`_FALLBACK_COST`)."""
        key = (fallback.value, data.size)
        expected = _FALLBACK_COST.get(key)
        left = None if self.deadline is None else self.deadline - time.perf_counter()
        if left is not None and expected is not None and left < expected:
            _note_cost(_FALLBACK_COST, key, 0.0)  # the estimate shrinks: tried again once it fits
            self.info["sdp_fallback_skipped"] = (
                f"{1e3 * left:.2f} ms left before the deadline, the last {fallback.value} solve of "
                f"this shape took {1e3 * expected:.2f} ms")
            return None
        t0 = time.perf_counter()
        try:
            second = solve_sdp(data, fallback.value, deadline=self.deadline)
        except SolverUnavailableError as exc:
            self.info["sdp_fallback_error"] = str(exc)
            return None
        _note_cost(_FALLBACK_COST, key, time.perf_counter() - t0)
        return second

    # -- rank one, Algorithm 1, refinement ------------------------------------------------------
    def _after_relaxation(self, sol: SDPSolution) -> DiscriminationResult:
        problem, s = self.problem, self.s
        U, lower_bound, rank = sol.U, sol.lower_bound, sol.rank
        assert U is not None  # checked by run()
        n = problem.n
        phi = np.array(U[:n, n], dtype=float)
        t0 = time.perf_counter()
        checked = checked_point(problem, phi)  # (violation, objective); inf when phi is not finite
        if rank == 1 and checked[0] <= FEASIBILITY_TOL:
            value = checked[1]
            tight = (sol.status is SDPStatus.OPTIMAL and abs(value - sol.primal_objective)
                     <= OPTIMALITY_GAP * max(1.0, abs(value)))
            if tight or _relative_gap(value, lower_bound) <= OPTIMALITY_GAP:
                self.timings["randomization"] = 1e3 * (time.perf_counter() - t0)
                self.timings["refine"] = 0.0
                self.info["rank_one"] = True
                return self.finish(phi, value, lower_bound, SolveStatus.OPTIMAL, rank, 0)
        if s.method is SolveMethod.REFINED and self._centre_is_optimal(checked, lower_bound):
            # the centre is at the certified bound to the accuracy of the SDP solve: no draw and
            # no refinement could be confirmed better (see _CENTRE_GAP); the generator still
            # advances as the draws would have advanced it, so later calls draw the same lines
            self.rng.standard_normal((s.n_draws, n))
            self.timings["randomization"] = 1e3 * (time.perf_counter() - t0)
            self.timings["refine"] = 0.0
            value = self.info["phi_objective"]
            self.info.update(n_feasible_draws=0, best_draw=-1, phi_feasible=True, sdr_objective=value)
            return self.finish(phi, value, lower_bound, SolveStatus.OPTIMAL, rank, 0)

        # Algorithm 1
        U = _repair_centre(problem, U, phi, self.info)
        line_data = LineData(problem) if self.line_data is None else self.line_data
        rand = randomize(problem, U, s.n_draws, self.rng, deadline=self.soft, line_data=line_data)
        t1 = time.perf_counter()
        self.timings["randomization"] = 1e3 * (t1 - t0)
        self.info.update(n_feasible_draws=rand.n_feasible_draws, best_draw=rand.best_draw,
                         phi_objective=rand.phi_objective, phi_feasible=rand.phi_feasible,
                         sdr_objective=rand.objective)
        stopped = rand.stopped_by_deadline
        if rand.u is None:
            self.timings["refine"] = 0.0
            status = SolveStatus.TIME_LIMIT if stopped else SolveStatus.NO_FEASIBLE_POINT
            return self.finish(None, math.inf, lower_bound, status, rank, rand.n_draws)
        u, objective = rand.u, rand.objective

        # refinement
        refiner: Refiner | None = None
        if s.method is SolveMethod.REFINED and _relative_gap(objective, lower_bound) > _REFINE_GAP:
            refiner = self.refiner
            if refiner is None or refiner.rho != 0.0:  # (a proximal weight set by the warm start: afresh)
                refiner = Refiner(problem, max_iter=s.max_refine_iter, line_data=line_data)
            refiner.max_iter = s.max_refine_iter
            statuses: list[str] = []
            starts = _distinct_starts(rand.points, s.n_starts)
            if self.seed is not None and s.n_starts:
                # after a loose step the seed (the shifted plan) takes the place of the last distinct
                # draw (the same quality in the loop, a sixth fewer QPs); after a failed certificate
                # its local optimum is one more start (never worse than without the warm start)
                starts = (starts[:max(1, s.n_starts - 1)] if self.loose else starts) + [self.seed]
            for k, start in enumerate(starts):
                if k and self.soft is not None and time.perf_counter() > self.soft:
                    stopped = True
                    break
                res = refiner.run(start, deadline=self.soft)
                statuses.append(res.status.value)
                if res.status is RefineStatus.TIME_LIMIT:
                    stopped = True
                if res.objective < objective:
                    u, objective = res.u, res.objective
                if _relative_gap(objective, lower_bound) <= _REFINE_GAP:
                    break
            self.info.update(refine_status=tuple(statuses), refine_starts=len(statuses))
            u, objective, stopped = self._vertex_starts(refiner, u, objective, lower_bound, stopped)
        self.timings["refine"] = 1e3 * (time.perf_counter() - t1)
        if s.method is SolveMethod.REFINED:
            u, objective, lower_bound = self._close_gap(sol, u, objective, lower_bound)

        if _relative_gap(objective, lower_bound) <= OPTIMALITY_GAP:
            status = SolveStatus.OPTIMAL
        elif stopped:
            status = SolveStatus.TIME_LIMIT
        else:
            status = SolveStatus.SUBOPTIMAL
        return self.finish(u, objective, lower_bound, status, rank, rand.n_draws)


    def _centre_is_optimal(self, checked: tuple[float, float], lower_bound: float | None) -> bool:
        """Whether the relaxed centre ``phi`` (its violation and objective ``checked``, by
        :func:`~.randomization.checked_point`) is feasible and within :data:`_CENTRE_GAP` of the
        certified bound (its objective is then kept in ``info["phi_objective"]``)."""
        if lower_bound is None:
            return False
        violation, value = checked
        if violation > FEASIBILITY_TOL:
            return False
        if _relative_gap(value, lower_bound) > _CENTRE_GAP:
            return False
        self.info["phi_objective"] = value
        return True

    def _vertex_starts(self, refiner: Refiner, u: np.ndarray, objective: float, lower_bound: float | None,
                       stopped: bool) -> tuple[np.ndarray, float, bool]:
        """Refine from box vertices when the gap is still open (:func:`~.multistart.multi_start`)."""
        s = self.s
        if not s.vertex_starts or stopped or _relative_gap(objective, lower_bound) <= VERTEX_GAP:
            return u, objective, stopped
        if self.soft is None and self.problem.terms.M.shape[0] > VERTEX_MAX_TERMS:
            return u, objective, stopped  # a large problem without a time limit: see VERTEX_MAX_TERMS
        if self.soft is not None and time.perf_counter() > self.soft:
            return u, objective, True
        res = multi_start(self.problem, u, objective, n_starts=s.vertex_starts, refiner=refiner, deadline=self.soft)
        self.info["vertex_starts"] = res.n_starts
        if res.improved and res.u is not None:
            u, objective = res.u, res.objective
        return u, objective, stopped or res.stopped_by_deadline

    # -- branch and bound on a loose step -----------------------------------------------------
    def _bb_limit(self) -> tuple[bool, float | None]:
        """Whether the branch and bound runs (by the mode and the time limits), and its deadline."""
        s = self.s
        if s.branch_bound is BranchBoundMode.OFF or s.bb_max_nodes == 0:
            return False, None
        limit = self.soft
        if s.branch_bound is BranchBoundMode.DEADLINE and limit is None:
            return False, None
        if s.bb_time_ms is not None:
            own = time.perf_counter() + 1e-3 * s.bb_time_ms
            limit = own if limit is None else min(limit, own)
        return limit is None or time.perf_counter() < limit, limit

    def _close_gap(self, sol: SDPSolution, u: np.ndarray, objective: float,
                   lower_bound: float | None) -> tuple[np.ndarray, float, float | None]:
        """Spend what is left of the time limit on a branch and bound when the gap is still open.

        The root is the relaxation already solved (``sol``); the refined point is the incumbent.
        The better point and the higher certified bound are kept, so the result is never worse
        than the refinement's and its gap never wider.
        """
        s = self.s
        if lower_bound is None or _relative_gap(objective, lower_bound) <= s.bb_gap:
            return u, objective, lower_bound
        run, limit = self._bb_limit()
        if not run:
            return u, objective, lower_bound
        t0 = time.perf_counter()
        fallback = _fallback_of(s)
        # the vertex starts ran already after the refinement (when on): not again at the root
        bb_settings = BranchBoundSettings(gap=s.bb_gap, max_nodes=s.bb_max_nodes, sdp_solver=s.sdp_solver.value,
                                          sdp_fallback=None if fallback is None else fallback.value,
                                          vertex_starts=0 if s.vertex_starts else BranchBoundSettings.vertex_starts)
        # the node draws have their own stream: the step's generator is not advanced by a search
        # whose length depends on the clock
        res = branch_and_bound(self.problem, u, deadline=limit, settings=bb_settings, root=sol,
                               rng=np.random.default_rng(0 if s.seed is None else s.seed))
        self.timings["branch_bound"] = 1e3 * (time.perf_counter() - t0)
        self.info.update(nodes=res.nodes, bb_status=res.status.value,
                         bb_gap_before=_relative_gap(objective, lower_bound))
        if res.u is not None and res.objective < objective and violation_value(self.problem, res.u) <= FEASIBILITY_TOL:
            u, objective = np.asarray(res.u, dtype=float), float(res.objective)
        if res.lower_bound is not None and math.isfinite(res.lower_bound) and res.lower_bound > lower_bound:
            lower_bound = min(float(res.lower_bound), objective)
        return u, objective, lower_bound


def _distinct_starts(points: np.ndarray, count: int, spread: float | None = None) -> list[np.ndarray]:
    """The best point and the next best ones far from those taken (``count`` in all).

    "Far" is an infinity-norm distance above ``spread`` times the extent of the points (the
    best points of neighbouring lines tend to share a basin; refining several of one basin
    costs time and finds nothing new).
    """
    spread = _SPREAD if spread is None else spread
    if not len(points):
        return []
    extent = float((points.max(axis=0) - points.min(axis=0)).max()) if len(points) > 1 else 0.0
    radius = max(spread * extent, _DISTINCT)
    chosen = [points[0]]
    if count < 2 or len(points) < 2:
        return chosen
    # the distance of every point to the nearest one taken (infinity norm), one pass per point taken
    nearest = np.abs(points - points[0]).max(axis=1)
    i = 0
    while i + 1 < len(points):
        far = nearest[i + 1:] > radius
        j = int(far.argmax())
        if not far[j]:
            break
        i += 1 + j
        chosen.append(points[i])
        if len(chosen) == count:
            break
        nearest = np.fmin(nearest, np.abs(points - points[i]).max(axis=1))
    return chosen


def _solve_global(problem: DiscriminationProblem, s: SolverSettings, deadline: float | None,
                  t_start: float) -> DiscriminationResult:
    from .global_ import solve_global

    limit = s.global_time_limit_s if s.time_budget_ms is None else 1e-3 * s.time_budget_ms
    if deadline is not None:
        limit = max(min(limit, deadline - time.perf_counter()), 1e-3)
    method = SolveMethod.GLOBAL.value
    try:
        res = solve_global(problem, time_limit_s=limit, gap=OPTIMALITY_GAP)
    except SolverUnavailableError:
        raise
    except Exception as exc:  # noqa: BLE001 - numerical trouble must not raise
        return verified_result(problem, DiscriminationResult(None, math.nan, None, SolveStatus.FAILED, method,
                                                             info=SolverInfo(error=repr(exc))), method)
    total = 1e3 * (time.perf_counter() - t_start)
    raw = DiscriminationResult(res.u, res.objective, res.lower_bound, res.status, method,
                               timings=SolveTimings(scip=res.solve_ms, total=total),
                               info=SolverInfo(scip_status=res.scip_status, nodes=res.nodes))
    return verified_result(problem, raw, method, keep_optimal=True, rejected=SolveStatus.NO_FEASIBLE_POINT)


#: A centre outside the polytope by more than this is left alone (it is not round-off).
_REPAIR_LIMIT = 1e-5


def _repair_centre(problem: DiscriminationProblem, U: np.ndarray, phi: np.ndarray,
                   info: dict[str, Any]) -> np.ndarray:
    """Project ``phi = U[:n, n]`` onto the polytope when an inexact SDP left it just outside.

    An interior-point solution satisfies ``h_j'Uh_j <= 1`` only to its tolerance, so ``phi`` can
    violate a row by ~1e-7; every line of Algorithm 1 would then be infeasible at ``a = 0`` and
    the draws would find nothing.  The repair is the closest point of the polytope (a DAQP QP),
    written into the last column of a copy of ``U``; the bound is untouched.
    """
    if not problem.Q_c.shape[0]:
        return U
    excess = float(np.abs(problem.Q_c @ phi + problem.q_c).max()) - 1.0
    if not (CLIP_TOL < excess <= _REPAIR_LIMIT):
        return U
    import daqp

    n = problem.n
    lo = -1.0 - problem.q_c
    hi = 1.0 - problem.q_c
    # DAQP wants writable buffers; the problem's arrays are read-only
    x, _, flag, _ = daqp.solve(np.eye(n), -phi, np.array(problem.Q_c), hi, lo, primal_tol=1e-12)
    if flag < 1 or not np.all(np.isfinite(x)):
        return U
    repaired = np.array(U, dtype=float)
    repaired[:n, n] = x
    repaired[n, :n] = x
    info["centre_repaired"] = excess
    return repaired


def warm_up(sdp_solver: str = "fast") -> None:
    """Compile (or load from the on-disk cache) every kernel of the ``"sdr"``/``"refined"`` path.

    The first call of each compiled kernel in a process costs milliseconds to seconds; a
    controller calls this once before its loop so that no control step pays it.
    """
    problem = DiscriminationProblem(
        Q_J=np.eye(2), q_J=np.array([0.3, -0.2]),
        terms=[(np.diag([2.0, 0.5]), np.array([0.1, 0.0]), 0.0), (np.diag([0.5, 2.0]), np.zeros(2), 0.1)],
        Q_c=np.eye(2), q_c=np.zeros(2), separation=[(np.eye(2), np.zeros(2), 0.9)],
    )
    from .branch_bound import warm_up as warm_up_branch_bound
    from .sdp_fast import warm_up as warm_up_sdp
    from .sdp_fast import warm_up_step_kernels

    if sdp_solver == "fast":
        warm_up_sdp()  # every SDP path (generation, deadline, infeasibility proof, Clarabel) and the step kernels
    else:
        warm_up_step_kernels()  # the randomisation and refinement kernels
    solve_discrimination(problem, method="refined", n_draws=4, sdp_solver=sdp_solver)
    warm_up_branch_bound(sdp_solver)
    warm_up_multistart()
    warm_up_warm_start()
    U = np.eye(3)
    randomize(problem, U, 2, 0)
    Refiner(problem).run(np.array([0.9, 0.9]))
