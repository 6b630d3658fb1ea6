"""``solve_discrimination``: the nonconvex problems (11)-(13) by relaxation, randomisation, refinement.

Three methods:

``"sdr"``
    The paper's method as is (Section 4): the relaxation (14), then, unless its solution has rank
    one, Algorithm 1 (:mod:`.randomization`, exact line searches).
``"refined"`` (the default)
    ``"sdr"``, then the convex-concave refinement of :mod:`.refine` from the best point found and
    from the next best distinct ones (``n_starts`` in all); never worse than ``"sdr"`` with the
    same draws.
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

import numpy as np

from ..errors import SettingsError, SolverUnavailableError
from .problem import DiscriminationProblem, DiscriminationResult, SolveStatus
from .randomization import CLIP_TOL, LineData, objective_value, randomize, violation_value
from .refine import Refiner, RefineStatus
from .sdp import SDPStatus, relax, solve_sdp

__all__ = ["solve_discrimination", "warm_up", "METHODS", "OPTIMALITY_GAP", "FEASIBILITY_TOL", "BOUND_TOL"]

METHODS = ("sdr", "refined", "global")
#: A point whose relative gap to the certified bound is at most this is reported OPTIMAL.
OPTIMALITY_GAP = 1e-6
#: Largest constraint violation of a returned point.
FEASIBILITY_TOL = 1e-7
#: A lower bound may exceed the objective by at most this times ``1 + |objective|`` (round-off).
BOUND_TOL = 1e-7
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


def _relative_gap(objective: float, bound: float | None) -> float:
    if bound is None or not math.isfinite(objective):
        return math.inf
    return (objective - bound) / max(1.0, abs(objective))


def _needs_fallback(sol) -> bool:
    """No matrix (without an infeasibility proof), or an inexact one whose own gap is wide."""
    if sol.status is SDPStatus.INFEASIBLE:
        return False
    if sol.U is None or sol.lower_bound is None:
        return True
    if sol.status is SDPStatus.OPTIMAL:
        return False
    return _relative_gap(sol.primal_objective, sol.lower_bound) > _SDP_RETRY_GAP


def _better_relaxation(second, first) -> bool:
    """Whether the fallback's solution replaces the first: a matrix where there was none, or a
    higher certified bound (or a bound where there was none)."""
    if second.U is None:
        return second.status is SDPStatus.INFEASIBLE and first.U is None
    if first.U is None or first.lower_bound is None:
        return True
    return second.lower_bound is not None and second.lower_bound > first.lower_bound


def _check_arguments(problem, method, n_draws, time_budget_ms, n_starts, max_refine_iter):
    if not isinstance(problem, DiscriminationProblem):
        raise SettingsError(f"problem: expected a DiscriminationProblem, got {type(problem).__name__}")
    method = getattr(method, "value", method)  # accept afdmpc.settings.SolveMethod
    if method not in METHODS:
        raise SettingsError(f"method: {method!r} is not one of {', '.join(map(repr, METHODS))}")
    if isinstance(n_draws, bool) or not isinstance(n_draws, (int, np.integer)) or n_draws < 0:
        raise SettingsError(f"n_draws: expected a non-negative integer, got {n_draws!r}")
    if time_budget_ms is not None and (isinstance(time_budget_ms, bool) or not isinstance(
            time_budget_ms, (int, float)) or not time_budget_ms > 0 or not math.isfinite(time_budget_ms)):
        raise SettingsError(f"time_budget_ms: expected a positive number or None, got {time_budget_ms!r}")
    if isinstance(n_starts, bool) or not isinstance(n_starts, (int, np.integer)) or n_starts < 1:
        raise SettingsError(f"n_starts: expected a positive integer, got {n_starts!r}")
    if isinstance(max_refine_iter, bool) or not isinstance(max_refine_iter, (int, np.integer)) \
            or max_refine_iter < 0:
        raise SettingsError(f"max_refine_iter: expected a non-negative integer, got {max_refine_iter!r}")
    return method


def _finish(problem: DiscriminationProblem, u, objective, lower_bound, status, method, rank, n_draws,
            timings, info, t_start) -> DiscriminationResult:
    """Verify the point and the bound, then build the result (the checks of the module docstring)."""
    info = dict(info)
    if u is not None:
        u = np.asarray(u, dtype=float)
        if not (u.shape == (problem.n,) and np.all(np.isfinite(u))
                and violation_value(problem, u) <= FEASIBILITY_TOL):
            info["verification"] = "the point failed the feasibility check and was dropped"
            u = None
            status = SolveStatus.NO_FEASIBLE_POINT if status is not SolveStatus.TIME_LIMIT else status
        else:
            objective = objective_value(problem, u)
            if not math.isfinite(objective):
                info["verification"] = "the objective is not finite; the point was dropped"
                u = None
                status = SolveStatus.FAILED
    if u is None:
        objective = math.nan if status is SolveStatus.FAILED else math.inf
        if status is SolveStatus.OPTIMAL or status is SolveStatus.SUBOPTIMAL:
            status = SolveStatus.NO_FEASIBLE_POINT
    if lower_bound is not None:
        lower_bound = float(lower_bound)
        if not math.isfinite(lower_bound):
            info["lower_bound"] = f"dropped: not finite ({lower_bound})"
            lower_bound = None
        elif u is not None and lower_bound > objective + BOUND_TOL * (1.0 + abs(objective)):
            info["lower_bound"] = f"dropped: {lower_bound!r} exceeds the objective {objective!r}"
            lower_bound = None
            if status is SolveStatus.OPTIMAL and method != "global":
                status = SolveStatus.SUBOPTIMAL
    timings = dict(timings)
    timings["total"] = 1e3 * (time.perf_counter() - t_start)
    return DiscriminationResult(u=u, objective=objective, lower_bound=lower_bound, status=status,
                                method=method, rank=rank, n_draws=n_draws, timings=timings, info=info)


def _distinct_starts(points: np.ndarray, count: int, spread: float = None) -> list[np.ndarray]:
    """The best point and the next best ones far from those taken (``count`` in all).

    "Far" is an infinity-norm distance above ``spread`` times the extent of the points (the
    best points of neighbouring lines tend to share a basin; refining several of one basin
    costs time and finds nothing new).
    """
    spread = _SPREAD if spread is None else spread
    if not len(points):
        return []
    extent = float(np.max(points.max(axis=0) - points.min(axis=0))) if len(points) > 1 else 0.0
    radius = max(spread * extent, _DISTINCT)
    chosen = [points[0]]
    for p in points[1:]:
        if len(chosen) == count:
            break
        if all(float(np.max(np.abs(p - q))) > radius for q in chosen):
            chosen.append(p)
    return chosen


def _solve_global(problem, time_budget_ms, global_time_limit_s, t_start) -> DiscriminationResult:
    from .global_ import solve_global

    limit = global_time_limit_s if time_budget_ms is None else 1e-3 * time_budget_ms
    try:
        res = solve_global(problem, time_limit_s=limit, gap=OPTIMALITY_GAP)
    except SolverUnavailableError:
        raise
    except Exception as exc:  # noqa: BLE001 - numerical trouble must not raise
        return _finish(problem, None, math.nan, None, SolveStatus.FAILED, "global", None, 0,
                       {}, {"error": repr(exc)}, t_start)
    info = {"scip_status": res.scip_status, "nodes": res.nodes}
    if res.infeasible:
        status = SolveStatus.INFEASIBLE
    elif res.proved_optimal:
        status = SolveStatus.OPTIMAL
    elif res.scip_status == "timelimit":
        status = SolveStatus.TIME_LIMIT
    elif res.u is not None:
        status = SolveStatus.SUBOPTIMAL
    else:
        status = SolveStatus.FAILED
    return _finish(problem, res.u, res.objective, res.lower_bound, status, "global", None, 0,
                   {"global": res.solve_ms}, info, t_start)


def solve_discrimination(problem: DiscriminationProblem, method: str = "refined", n_draws: int = 50,
                         seed: int | None = 0, sdp_solver: str = "fast", tighten: bool = False,
                         time_budget_ms: float | None = None, rng: np.random.Generator | None = None,
                         *, n_starts: int = 2, max_refine_iter: int = 50,
                         sdp_fallback: str | None = "clarabel",
                         global_time_limit_s: float = 60.0) -> DiscriminationResult:
    """Solve the discrimination problem (the common form of eqs. (11)-(13)); see the module docstring.

    Parameters
    ----------
    problem
        The nonconvex problem.
    method
        ``"sdr"`` (relaxation (14) + Algorithm 1, the paper's method), ``"refined"`` (the same,
        then the convex-concave refinement) or ``"global"`` (SCIP).
    n_draws
        Draws of Algorithm 1.
    seed, rng
        The draws come from ``rng`` when given (a ``numpy.random.Generator``, advanced by the
        call), else from ``numpy.random.default_rng(seed)``: the same seed gives the same result.
    sdp_solver
        Backend of the relaxation: ``"fast"`` or ``"clarabel"``.
    tighten
        Add the valid RLT rows to the relaxation (tighter bound, slower).
    sdp_fallback
        Backend tried when ``sdp_solver`` returns no matrix (FAILED, UNBOUNDED, ...) without
        proving infeasibility, no certified bound, or an inexact solution whose own relative gap
        exceeds ``1e-4``; the fallback's solution is kept if it has a higher certified bound.
        None for none.  ``info`` records the first attempt.
    time_budget_ms
        Budget of the randomisation and refinement, counted from the start of the call (the SDP
        itself is not interrupted; at least one chunk of draws runs).  For ``"global"``: SCIP's
        time limit.  None: no budget.
    n_starts
        ``"refined"``: number of distinct best points of Algorithm 1 the refinement starts from.
    max_refine_iter
        ``"refined"``: largest number of QPs per start.
    global_time_limit_s
        ``"global"`` without a budget: SCIP's time limit.

    Returns
    -------
    DiscriminationResult
        ``status``: OPTIMAL when the relaxation has rank one and is tight at its solution, or the
        relative gap to the certified bound is at most ``OPTIMALITY_GAP``, or SCIP proved
        optimality; SUBOPTIMAL otherwise; INFEASIBLE when the relaxation is infeasible;
        NO_FEASIBLE_POINT when no draw gave a feasible point; TIME_LIMIT when the budget cut
        the draws or the refinement (with the best point so far); FAILED on numerical failure.
        ``timings`` in ms: ``sdp``, ``randomization``, ``refine``, ``total``.

    Raises
    ------
    SettingsError
        For an unknown ``method`` or invalid numbers.
    SolverUnavailableError
        For an unknown ``sdp_solver`` or a missing optional solver (pyscipopt for ``"global"``).
    """
    t_start = time.perf_counter()
    method = _check_arguments(problem, method, n_draws, time_budget_ms, n_starts, max_refine_iter)
    n_draws = int(n_draws)
    if rng is not None and not isinstance(rng, np.random.Generator):
        raise SettingsError(f"rng: expected a numpy.random.Generator or None, got {type(rng).__name__}")
    if rng is None and method != "global":
        try:
            rng = np.random.default_rng(seed)
        except (TypeError, ValueError) as exc:
            raise SettingsError(f"seed: expected a non-negative integer or None, got {seed!r}") from exc
    if method == "global":
        return _solve_global(problem, time_budget_ms, global_time_limit_s, t_start)
    deadline = None if time_budget_ms is None else t_start + 1e-3 * float(time_budget_ms)
    timings: dict[str, float] = {}
    info: dict[str, object] = {}

    # -- the relaxation (14) -------------------------------------------------------------------
    try:
        data = relax(problem, tighten=tighten)
        sol = solve_sdp(data, sdp_solver)
        used = sdp_solver
        if sdp_fallback == sdp_solver:
            # the fallback must be another backend: Clarabel's is the fast solver, and vice versa
            sdp_fallback = "fast" if sdp_solver == "clarabel" else "clarabel"
        if sdp_fallback is not None and _needs_fallback(sol):
            info.update(sdp_first_status=sol.status.value, sdp_first_message=sol.message)
            try:
                second = solve_sdp(data, sdp_fallback)
            except SolverUnavailableError as exc:
                info["sdp_fallback_error"] = str(exc)
            else:
                if _better_relaxation(second, sol):
                    sol, used = second, sdp_fallback
    except (SolverUnavailableError, SettingsError):
        raise
    except Exception as exc:  # noqa: BLE001 - numerical trouble must not raise
        timings["sdp"] = 1e3 * (time.perf_counter() - t_start)
        return _finish(problem, None, math.nan, None, SolveStatus.FAILED, method, None, 0, timings,
                       {"error": f"relaxation: {exc!r}"}, t_start)
    t_sdp = time.perf_counter()
    timings["sdp"] = 1e3 * (t_sdp - t_start)
    info.update(sdp_status=sol.status.value, sdp_iterations=sol.iterations, sdp_solver=used)
    if sol.message:
        info["sdp_message"] = sol.message
    if sol.status is SDPStatus.INFEASIBLE:
        return _finish(problem, None, math.inf, None, SolveStatus.INFEASIBLE, method, None, 0, timings,
                       info, t_start)
    U = sol.U
    if U is None or not np.all(np.isfinite(U)):
        return _finish(problem, None, math.nan, None, SolveStatus.FAILED, method, None, 0, timings,
                       info, t_start)
    lower_bound = sol.lower_bound
    rank = sol.rank

    try:
        return _after_relaxation(problem, method, U, sol, lower_bound, rank, n_draws, rng,
                                 deadline, n_starts, max_refine_iter, timings, info, t_start)
    except (SolverUnavailableError, SettingsError):
        raise
    except Exception as exc:  # noqa: BLE001 - numerical trouble must not raise
        info["error"] = repr(exc)
        return _finish(problem, None, math.nan, lower_bound, SolveStatus.FAILED, method, rank, n_draws,
                       timings, info, t_start)


#: A centre outside the polytope by more than this is left alone (it is not round-off).
_REPAIR_LIMIT = 1e-5


def _repair_centre(problem, U, phi, info):
    """Project ``phi = U[:n, n]`` onto the polytope when an inexact SDP left it just outside.

    An interior-point solution satisfies ``h_j'Uh_j <= 1`` only to its tolerance, so ``phi`` can
    violate a row by ~1e-7; every line of Algorithm 1 would then be infeasible at ``a = 0`` and
    the draws would find nothing.  The repair is the closest point of the polytope (a DAQP QP),
    written into the last column of a copy of ``U``; the bound is untouched.
    """
    if not problem.Q_c.shape[0]:
        return U
    excess = float(np.max(np.abs(problem.Q_c @ phi + problem.q_c))) - 1.0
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


def _after_relaxation(problem, method, U, sol, lower_bound, rank, n_draws, rng, deadline,
                      n_starts, max_refine_iter, timings, info, t_start) -> DiscriminationResult:
    # -- rank one: phi is the optimum when the relaxation is tight at it -------------------------
    n = problem.n
    phi = np.array(U[:n, n], dtype=float)
    t0 = time.perf_counter()
    if rank == 1 and np.all(np.isfinite(phi)) and violation_value(problem, phi) <= FEASIBILITY_TOL:
        value = objective_value(problem, phi)
        tight = (sol.status is SDPStatus.OPTIMAL and abs(value - sol.primal_objective)
                 <= OPTIMALITY_GAP * max(1.0, abs(value)))
        if tight or _relative_gap(value, lower_bound) <= OPTIMALITY_GAP:
            timings["randomization"] = 1e3 * (time.perf_counter() - t0)
            timings["refine"] = 0.0
            info["rank_one"] = True
            return _finish(problem, phi, value, lower_bound, SolveStatus.OPTIMAL, method, rank, 0,
                           timings, info, t_start)

    # -- Algorithm 1 ---------------------------------------------------------------------------
    U = _repair_centre(problem, U, phi, info)
    line_data = LineData(problem)
    rand = randomize(problem, U, n_draws, rng, deadline=deadline, line_data=line_data)
    t1 = time.perf_counter()
    timings["randomization"] = 1e3 * (t1 - t0)
    info.update(n_feasible_draws=rand.n_feasible_draws, best_draw=rand.best_draw,
                phi_objective=rand.phi_objective, phi_feasible=rand.phi_feasible,
                sdr_objective=rand.objective)
    stopped = rand.stopped_by_deadline
    if rand.u is None:
        timings["refine"] = 0.0
        status = SolveStatus.TIME_LIMIT if stopped else SolveStatus.NO_FEASIBLE_POINT
        return _finish(problem, None, math.inf, lower_bound, status, method, rank, rand.n_draws,
                       timings, info, t_start)
    u, objective = rand.u, rand.objective

    # -- refinement ----------------------------------------------------------------------------
    if method == "refined" and _relative_gap(objective, lower_bound) > _REFINE_GAP:
        refiner = Refiner(problem, max_iter=max_refine_iter, line_data=line_data)
        starts = _distinct_starts(rand.points, n_starts)
        statuses = []
        for k, start in enumerate(starts):
            if k and deadline is not None and time.perf_counter() > deadline:
                stopped = True
                break
            res = refiner.run(start, deadline=deadline)
            statuses.append(res.status.value)
            if res.status is RefineStatus.TIME_LIMIT:
                stopped = True
            if res.objective < objective:
                u, objective = res.u, res.objective
            if _relative_gap(objective, lower_bound) <= _REFINE_GAP:
                break
        info.update(refine_status=statuses, refine_starts=len(statuses))
    timings["refine"] = 1e3 * (time.perf_counter() - t1)

    gap = _relative_gap(objective, lower_bound)
    if gap <= OPTIMALITY_GAP:
        status = SolveStatus.OPTIMAL
    elif stopped:
        status = SolveStatus.TIME_LIMIT
    else:
        status = SolveStatus.SUBOPTIMAL
    return _finish(problem, u, objective, lower_bound, status, method, rank, rand.n_draws, timings,
                   info, t_start)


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
    if sdp_solver == "fast":
        from .sdp_fast import warm_up as warm_up_sdp

        warm_up_sdp()  # both paths of the SDP kernel, constraint generation included
    solve_discrimination(problem, method="refined", n_draws=4, sdp_solver=sdp_solver)
    U = np.eye(3)
    randomize(problem, U, 2, 0)
    Refiner(problem).run(np.array([0.9, 0.9]))
