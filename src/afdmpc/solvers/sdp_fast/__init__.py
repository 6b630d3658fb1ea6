"""A dense primal-dual interior-point solver for the relaxation (14), compiled with numba.

The relaxation has one matrix variable of order ``m = n + 1`` (11 at the paper's example) and a
few dozen scalar constraints, which general conic solvers handle with sparse machinery whose
overhead dominates at this size (issue 4).  Here the problem is written in the standard form

.. math::

    \\min_{U \\succeq 0,\\, w \\ge 0,\\, s}\\; \\langle C, U\\rangle - s \\quad\\text{s.t.}\\quad
    \\mathcal A_i(U) - w_i + f_i s = b_i \\;(i \\text{ with a slack}), \\qquad
    \\mathcal A_0(U) = U_{nn} = 1,

whose dual is the dual of :mod:`.sdp`: ``Z = C - sum_i y_i A_i >= 0``, ``y_i >= 0`` for the rows
with a slack, and ``f'y = -1`` (that is ``sum mu = 1``, from the free ``s``).  The rows are

* "full" rows ``A_i = T_k`` (``f_i = -1``, ``b_i = 0``) and ``A_i = S_l`` (``b_i = S_rhs_l``);
* "low-rank" rows ``A_r = sum_t c_t sym(v_a v_b')`` over a pool ``V = [e; h_1; ...; h_J]`` of
  vectors: ``U_nn = 1`` (``e e'``), the bounds ``-h_j h_j'`` (``b = -1``) and the RLT rows.

Each iteration is an infeasible-start HKM step with Mehrotra's predictor-corrector: the Schur
complement ``M_ij = tr(A_i Z^{-1} A_j U)`` is formed from the small matrices directly (the
full block is the Gram matrix of ``G_k = L_Z^{-1} F_k L_U``; the mixed block from ``F_k Z^{-1} V'``
and ``U V'``; the low-rank block from the Gram matrices ``V Z^{-1} V'`` and ``V U V'``), bordered
by the one free variable ``s`` and solved by a Cholesky factorisation.  Step lengths are the
lower ends of brackets found by Cholesky tests of ``X + a dX`` (relative width 3e-3 for the
corrector, 0.1 for the predictor, whose steps only set the centring parameter).  Every array is
allocated once per solve, every product is one BLAS call into a preallocated output, and the
short dot products are vectorised (reassociation allowed, IEEE NaN/inf semantics kept).  At the
paper's size (m = 11, 10 terms, 10 bounds) an iteration costs about 90 microseconds on the
2-core machine of the benchmarks page and a solve takes 12 iterations (median; ``python
benchmarks/bench_sdp.py --profile`` prints both): some 25 small products and 29 Cholesky
factorisations of order 11 an iteration, most of them the step-length brackets.

Constraint generation (``constraint_generation``, on by default when there are many full rows,
e.g. the 120 terms of a bank of four models with ``T_b = 20``):
at the optimum only a few of the ``K`` epigraph rows ``s <= tr(T_k U)`` (and of the separation
rows) are active.  The solver starts from a working set (the rows that are smallest at the
rank-one matrix of a cheap guess, the clipped minimiser of ``J``), solves that smaller SDP,
checks every row at its solution and adds the violated ones, until none is violated.  A
subproblem's optimum that is feasible for the full problem is optimal for it, and the
subproblem's multipliers with ``mu_k = 0`` for the omitted rows are dual feasible for the full
problem, so the value and the certified bound are those of the full SDP; the certificate and
the primal residual are always computed against the full data.  A subproblem is checked early,
at a relative gap of :data:`CG_CHECK_GAPS` (a checkpoint of :func:`.ipm.ipm_resumable`): rows
violated there start the next subproblem at once (from the checkpoint's iterate, moved
:data:`CG_RESTART_BLEND` of the way to the cold start), and otherwise it is resumed where it
stopped, on the same iterates as without the stop (a bank of four models with
``T_b = T_f = 20``: 42 to 29 iterations a solve, mean).  ``solve(data, memory=WorkingSetMemory())`` (one memory per
closed loop) starts the first working set from the rows active at the previous solve of the
same shape and from where the data's ``term_shift`` carries them one step on (the windows of
the terms move by one sample a step): the first working set is then nearly the active set
(the same bank in the closed loop: 2.3 to 1.3 rounds, 27.7 to 20.6 iterations and 2.9 to
2.2 ms a solve, median, against the remembered rows alone).

Accuracy: near the end ``Z^{-1}`` is huge and round-off makes ``A(dU)`` drift from what the
Schur system promised; each corrector step is therefore refined once against the residual of its
primal equation, and the best iterate seen is returned.  When round-off stops progress before
``tol`` (about one solve in ten on random instances, often with the RLT rows, which are linearly
dependent with ``U_nn = 1``) the status is INACCURATE; the bound is certified all the same.

Infeasibility: if the dual objective grows without bound while ``y / (b'y)`` is a Farkas ray
(``-sum y_i A_i >= 0``), the relaxation is reported INFEASIBLE; a diverging ``tr U`` is
reported UNBOUNDED.

Post-processing (the certificate of :func:`.sdp.certify_dual`, the primal residual, the rank,
the values of all rows) is compiled too: the smallest and largest eigenvalues come from a
Householder tridiagonalisation and Sturm bisection, both backward stable like LAPACK's
``eigvalsh``, and several times cheaper at this size.

Deadline: ``solve(data, deadline=t)`` (a ``time.perf_counter()`` value) stops the iteration
before ``t``: an iteration is started only if it would end by ``t``, judged by the time the
one before took (read from a compiled clock, see :mod:`.clock`; the driver also checks ``t``
between rounds of constraint generation), and returns ``TIME_LIMIT`` with the best iterate and
its certified bound, if the certificate holds there.

The package: :mod:`.linalg` (Cholesky, Householder + Sturm, step brackets), :mod:`.operators`
(``A``, ``A*``, the Schur complement, the bordered solve), :mod:`.ipm` (the interior-point
phases, with their state in typed records), :mod:`.generation` (constraint generation),
:mod:`.certificate` (the compiled certificate and primal checks), :mod:`.layout` (the data
rearranged for the kernels) and :mod:`.clock`; the driver :func:`solve` and :func:`warm_up` are
here.

Small dense matrices: a multi-threaded BLAS only adds synchronisation overhead here (on a busy
2-core machine it made the n = 40 solves many times slower); set ``OPENBLAS_NUM_THREADS=1``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ...errors import SettingsError
from ..sdp import (
    RANK_TOLERANCE,
    VACUOUS_RESIDUAL,
    SDPData,
    SDPSolution,
    SDPStatus,
    assemble_solution,
    certify_farkas,
    failed_solution,
)
from . import ipm as _ipm_module
from .certificate import _certificate, _checked_solution, _primal_check  # noqa: F401 - _certificate: tests
from .generation import WorkingSetMemory, active_rows, check_rows, hinted_working_set, rows_per_round
from .layout import FastLayout, _trace_scale, layout

__all__ = ["solve", "warm_up", "warm_up_step_kernels", "FastLayout", "layout", "CG_MIN_ROWS", "CG_CHECK_GAPS",
           "CG_RESTART_BLEND", "WorkingSetMemory"]

# names kept for callers of the former single module (tests, benchmarks)
_ipm = _ipm_module.ipm
_CONVERGED, _MAX_ITER, _INFEASIBLE, _UNBOUNDED = (_ipm_module.CONVERGED, _ipm_module.MAX_ITER,
                                                  _ipm_module.INFEASIBLE, _ipm_module.UNBOUNDED)
_STALLED, _FAILED, _FAILED_SCHUR, _TIME_LIMIT = (_ipm_module.STALLED, _ipm_module.FAILED,
                                                 _ipm_module.FAILED_SCHUR, _ipm_module.TIME_LIMIT)

# constraint generation is used by default when there are more full rows (terms + separation
# constraints) than this and than n + 1: below it one solve of the whole SDP is cheaper than the
# two or three solves of a part (measured: 0.37 against 0.42 ms at the paper's K = 10, n = 10)
CG_MIN_ROWS = 24
_CG_MAX_ROUNDS = 20
#: Relative gaps at which a subproblem of constraint generation is checked for violated rows
#: before it is solved to the tolerance (decreasing).
CG_CHECK_GAPS: tuple[float, ...] = (3e-3,)
#: The next subproblem after a checkpoint starts from its iterate moved this fraction of the way
#: to the cold start (1: cold).
CG_RESTART_BLEND = 0.2


def _check_options(tol, feas_tol, max_iter, constraint_generation, deadline) -> None:
    for name, value in (("tol", tol), ("feas_tol", feas_tol)):
        if not (isinstance(value, float | int) and 0.0 < value < 1.0):
            raise SettingsError(f"expected a number in (0, 1), got {value!r}", field=name)
    if not (isinstance(max_iter, int) and max_iter > 0):
        raise SettingsError(f"expected a positive integer, got {max_iter!r}", field="max_iter")
    if constraint_generation not in (None, True, False):
        raise SettingsError(f"expected True, False or None (automatic), got {constraint_generation!r}",
                            field="constraint_generation")
    if deadline is not None and not (isinstance(deadline, float | int) and not math.isnan(deadline)):
        raise SettingsError(f"expected a time.perf_counter() value or None, got {deadline!r}", field="deadline")


def _run_kernel(data: SDPData, lay: FastLayout, F, F_rhs, F_s, tol, feas_tol, max_iter, trace_scale,
                deadline: float = math.inf):
    """One call of the compiled :func:`.ipm.ipm` on the rows ``F`` (and the low-rank rows of ``lay``)."""
    with np.errstate(all="ignore"):
        return _ipm(lay.C, F, F_rhs, F_s, lay.V, lay.term_ptr, lay.term_a, lay.term_b, lay.term_c,
                    lay.low_rhs, lay.low_slack, lay.use_s, float(tol), float(feas_tol), int(max_iter),
                    float(trace_scale), float(deadline))


def _multipliers(y: np.ndarray, nf: int, K: int, L: int, J: int, t_index: np.ndarray | None,
                 s_index: np.ndarray | None) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(lam, mu, nu, eta, zeta)`` of the full problem from the kernel's ``y`` (zero for the rows
    left out of the working set)."""
    if t_index is None or s_index is None:
        mu, eta = y[:K], y[K:nf]
    else:
        mu, eta = np.zeros(K), np.zeros(L)
        mu[t_index] = y[:t_index.size]
        eta[s_index] = y[t_index.size:nf]
    return float(y[nf]), mu, y[nf + 1:nf + 1 + J], eta, y[nf + 1 + J:]


def _far_from_feasible(lay: FastLayout, U: np.ndarray) -> bool:
    """Whether ``U`` violates the relaxation by more than :data:`.sdp.VACUOUS_RESIDUAL` (compiled check)."""
    t_values, s_values = np.empty(lay.K), np.empty(lay.L)
    _trCU, residual, _rank = _primal_check(lay.C, lay.T, lay.S, lay.S_rhs, lay.h, lay.rlt_left, lay.rlt_right,
                                           U.copy(), RANK_TOLERANCE, t_values, s_values)
    return not residual <= VACUOUS_RESIDUAL


def _cold_state(m: int, ny: int) -> tuple:
    """A placeholder :data:`.ipm.Iterate` for a cold start of :func:`.ipm.ipm_resumable` (ignored)."""
    return _ipm_module.Iterate(np.empty((m, m)), np.empty((m, m)), np.empty(ny), np.empty(ny), np.empty(1),
                               np.empty((m, m)), np.empty(ny), np.empty(10))


def _run_resumable(lay: FastLayout, F, F_rhs, F_s, tol, feas_tol, max_iter, trace_scale, deadline,
                   check_tol: float, state, it0: int):
    """One call of the compiled :func:`.ipm.ipm_resumable` (cold when ``it0 = 0``)."""
    if state is None:
        state = _cold_state(lay.m, F.shape[0] + lay.n_low)
    with np.errstate(all="ignore"):
        return _ipm_module.ipm_resumable(lay.C, F, F_rhs, F_s, lay.V, lay.term_ptr, lay.term_a, lay.term_b,
                                         lay.term_c, lay.low_rhs, lay.low_slack, lay.use_s, float(tol),
                                         float(feas_tol), int(max_iter), float(trace_scale), float(deadline),
                                         float(check_tol), state, int(it0))


def _run_generation(lay: FastLayout, F, F_rhs, F_s, tol, feas_tol, max_iter, trace_scale, deadline, state,
                    t_index, s_index, per_round: int, feas_margin: float, can_grow: bool, t_values, s_values):
    """One subproblem of constraint generation, :func:`.ipm.ipm_generation` (cold when ``state`` is None)."""
    it0 = 0 if state is None else 1
    if state is None:
        state = _cold_state(lay.m, F.shape[0] + lay.n_low)
    with np.errstate(all="ignore"):
        return _ipm_module.ipm_generation(
            lay.C, F, F_rhs, F_s, lay.V, lay.term_ptr, lay.term_a, lay.term_b, lay.term_c, lay.low_rhs,
            lay.low_slack, lay.use_s, float(tol), float(feas_tol), int(max_iter), float(trace_scale),
            float(deadline), np.array(CG_CHECK_GAPS, dtype=float), state, it0, lay.T, lay.S, lay.S_rhs,
            t_index, s_index, int(per_round), float(feas_margin), bool(can_grow), t_values, s_values)


def _restart_state(lay: FastLayout, state, old: tuple[np.ndarray, np.ndarray], new: tuple[np.ndarray, np.ndarray],
                   t_values: np.ndarray, s_values: np.ndarray, trace_scale: float):
    """The start of the next subproblem from the checkpoint ``state`` of the last one.

    The rows kept keep their slacks and multipliers; an added row gets the slack it has at the
    checkpoint (at least ``sqrt(mu)``: it is violated there) and the multiplier ``mu / w``; then
    the point is moved :data:`CG_RESTART_BLEND` of the way to the cold start of :func:`.ipm._start`
    (interior, and better centred than the checkpoint's iterate for the new rows)."""
    (t_old, s_old), (t_new, s_new) = old, new
    slack_old = np.concatenate([np.ones(t_old.size + s_old.size), lay.low_slack])
    mu = ((float(np.sum(state.U * state.Z)) + float(np.dot(slack_old * state.w, state.y)))
          / (lay.m + slack_old.sum()))
    normC = math.sqrt(float(np.sum(lay.C * lay.C)))
    return _ipm_module.restart_iterate(state, mu, t_values, s_values, lay.S_rhs, t_old, s_old, t_new, s_new,
                                       lay.low_slack, bool(lay.use_s), float(trace_scale), normC,
                                       float(CG_RESTART_BLEND))


def _solve_rows(data: SDPData, lay: FastLayout, use_cg: bool, tol: float, feas_tol: float, max_iter: int,
                deadline: float, memory: WorkingSetMemory | None = None):
    """The kernel on the whole SDP, or constraint generation over working sets of its full rows.

    With constraint generation each subproblem stops at the checkpoints (relative gaps
    :data:`CG_CHECK_GAPS`): when rows left out are violated there, the next working set is
    solved at once; otherwise the subproblem is resumed where it stopped (the same iterates as
    without the stop) and its solution checked again.

    Returns ``(status, iterations, rounds, gave_up, F rows, t_index, s_index, U, y, s)``; the
    indices are None when the last solve was of the whole SDP."""
    trace_scale = _trace_scale(data)
    t_values, s_values = np.empty(lay.K), np.empty(lay.L)
    t_index, s_index = hinted_working_set(data, memory) if use_cg else (None, None)
    total_iterations = rounds = 0
    gave_up = False
    feas_margin = max(feas_tol, 1e-3 * tol)
    state = None  # the start of the next subproblem when it follows a checkpoint (else cold)
    while True:
        rounds += 1
        F, F_rhs, F_s = lay.full_rows(t_index, s_index)
        if t_index is None or s_index is None:
            status, iterations, _best, U, y, s, _info = _run_kernel(data, lay, F, F_rhs, F_s, tol, feas_tol,
                                                                    max_iter, trace_scale, deadline)
        else:
            status, iterations, _best, U, y, s, _info, state, t_next, s_next = _run_generation(
                lay, F, F_rhs, F_s, tol, feas_tol, max_iter, trace_scale, deadline, state, t_index, s_index,
                rows_per_round(rounds, lay.m), feas_margin, rounds < _CG_MAX_ROUNDS, t_values, s_values)
            grown = (t_next, s_next) if status == _ipm_module.CHECKPOINT else None
            if grown is not None:
                total_iterations += iterations
                if time.perf_counter() >= deadline:
                    status = _TIME_LIMIT  # with the best iterate of this subproblem
                    break
                if CG_RESTART_BLEND < 1.0:
                    state = _restart_state(lay, state, (t_index, s_index), grown, t_values, s_values, trace_scale)
                else:
                    state = None
                t_index, s_index = grown
                continue
        total_iterations += iterations
        if t_index is None or s_index is None or status in (_INFEASIBLE, _TIME_LIMIT):
            break  # (a subproblem is a relaxation of the full SDP: when it is infeasible, so is that)
        if time.perf_counter() >= deadline:
            status = _TIME_LIMIT
            break
        failed = status in (_UNBOUNDED, _FAILED, _FAILED_SCHUR) or not bool(
            np.all(np.isfinite(U)) and np.all(np.isfinite(y)))
        if failed or rounds >= _CG_MAX_ROUNDS:
            t_index = s_index = None  # give up on the working set: one solve of the whole SDP
            gave_up = True
            continue
        state = None  # after a solve to the tolerance the next subproblem starts cold
        found, t_next, s_next = check_rows(lay.T, lay.S, lay.S_rhs, U, float(s), t_index, s_index,
                                           rows_per_round(rounds, lay.m), feas_margin, t_values, s_values)
        grown = (t_next, s_next) if found else None
        if grown is None:
            if memory is not None and status == _CONVERGED:
                memory.remember(data, *active_rows(y[:F.shape[0]], t_index, s_index))
            break
        t_index, s_index = grown
    return status, total_iterations, rounds, gave_up, F, t_index, s_index, U, y, s


def _phase_one(data: SDPData, lay: FastLayout, tol: float, feas_tol: float, max_iter: int, deadline: float):
    """Look for a Farkas ray of the relaxation by a phase-one SDP; the checked certificate or None.

    ``max s  s.t.  tr(S_l U) / c_l >= rhs_l / c_l + s`` (``c_l = max(1, rhs_l)``, so the rows are
    well scaled even where ``S_rhs`` is huge), with the bounds, the RLT rows and ``U_nn = 1`` as
    they are and no terms: the kernel's epigraph form with ``C = 0``.  Its optimum is negative
    exactly when no ``U`` meets every separation row, and its dual multipliers, mapped back
    through ``c_l``, are then a Farkas ray (:func:`.sdp.certify_farkas` checks it in numpy).
    """
    if not lay.L:
        return None
    c = np.maximum(1.0, lay.S_rhs)
    F = np.ascontiguousarray(lay.S / c[:, None, None])
    F.setflags(write=False)  # as full_rows() passes it (one specialisation of the kernel)
    rhs = lay.S_rhs / c
    f = -np.ones(lay.L)
    with np.errstate(all="ignore"):
        status, _it, _best, _U, y, _s, _info = _ipm(
            lay.zero_C, F, rhs, f, lay.V, lay.term_ptr, lay.term_a, lay.term_b, lay.term_c,
            lay.low_rhs, lay.low_slack, True, tol, feas_tol, max_iter, _trace_scale(data), deadline)
    if status in (_FAILED, _FAILED_SCHUR, _UNBOUNDED) or not np.all(np.isfinite(y)):
        return None
    L, J = lay.L, lay.J
    return certify_farkas(data, y[L], y[L + 1:L + 1 + J], y[:L] / c, y[L + 1 + J:])


def _outcome(status: int, max_iter: int, iterations: int) -> tuple[SDPStatus, str]:
    """The public status and message of a kernel status that left an iterate."""
    if status == _CONVERGED:
        return SDPStatus.OPTIMAL, ""
    if status == _MAX_ITER:
        return SDPStatus.MAX_ITERATIONS, f"no convergence in {max_iter} iterations"
    if status == _TIME_LIMIT:
        return SDPStatus.TIME_LIMIT, f"stopped by the deadline after {iterations} iterations"
    return SDPStatus.INACCURATE, "steps stalled before the tolerance"


def solve(data: SDPData, *, tol: float = 1e-9, feas_tol: float = 1e-8, max_iter: int = 60,
          constraint_generation: bool | None = None, deadline: float | None = None,
          memory: WorkingSetMemory | None = None) -> SDPSolution:
    """Solve the relaxation (14) by the dense HKM predictor-corrector method (see the package docstring).

    Parameters
    ----------
    data
        From :func:`afdmpc.solvers.sdp.relax`.
    tol
        Relative gap ``|pobj - dobj| / (1 + |pobj| + |dobj|)`` at which to stop.
    feas_tol
        Relative primal and dual residuals at which to stop.
    max_iter
        Iteration limit (of each subproblem with constraint generation).
    constraint_generation
        Solve with a working set of the full rows (terms and separation constraints), adding
        the violated ones until none is (package docstring).  None (default): when there are more
        full rows than both :data:`CG_MIN_ROWS` and the order ``n + 1`` of ``U`` (below that one
        solve of the whole SDP is cheaper).  The result is that of the full SDP either way.
    deadline
        A ``time.perf_counter()`` value, or None: past it the iteration stops and the status is
        ``TIME_LIMIT``, with the best iterate and its certified bound (if the certificate holds).
    memory
        A :class:`WorkingSetMemory` (one per closed loop), or None: with constraint generation the
        first working set is then the rows active at the last converged solve of the same shape
        (where there was one), and this solve's active rows are remembered.  The result is that
        of the full SDP either way (within the tolerance: the iterates differ).

    Returns
    -------
    SDPSolution
        Never raises on numerical trouble.  The first call compiles the kernels (cached on disk).
        ``iterations`` counts the iterations of all subproblems; ``message`` reports the rounds.
    """
    _check_options(tol, feas_tol, max_iter, constraint_generation, deadline)
    if memory is not None and not isinstance(memory, WorkingSetMemory):
        raise SettingsError(f"expected a WorkingSetMemory or None, got {type(memory).__name__}", field="memory")
    start = time.perf_counter()
    lay = layout(data)
    K, L, J = lay.K, lay.L, lay.J
    use_cg = (constraint_generation if constraint_generation is not None
              else lay.n_full > max(CG_MIN_ROWS, lay.m))
    use_cg = bool(use_cg) and lay.n_full > 1
    stop_at = math.inf if deadline is None else float(deadline)
    status, total_iterations, rounds, gave_up, F, t_index, s_index, U, y, s = _solve_rows(
        data, lay, use_cg, float(tol), float(feas_tol), int(max_iter), stop_at, memory)

    finite = bool(np.isfinite(U).all() and np.isfinite(y).all())
    if status == _INFEASIBLE or (status not in (_CONVERGED, _TIME_LIMIT, _UNBOUNDED) and (
            not finite or _far_from_feasible(lay, U))):
        # the kernel's own Farkas test, or a result far from feasible: look for a checked proof,
        # the kernel's ray (y / b'y, the terms' share negligible) first, then a phase-one SDP
        ray = None
        if status == _INFEASIBLE and np.all(np.isfinite(y)):
            lam, _mu, nu, eta, zeta = _multipliers(y, F.shape[0], K, L, J, t_index, s_index)
            ray = certify_farkas(data, lam, nu, eta, zeta)
        if ray is None:
            ray = _phase_one(data, lay, float(tol), float(feas_tol), int(max_iter), stop_at)
        if ray is not None:
            return failed_solution(SDPStatus.INFEASIBLE, "fast", "Farkas certificate of primal infeasibility",
                                   total_iterations, 1e3 * (time.perf_counter() - start), infeasibility=ray)
        if status == _INFEASIBLE:
            status = _STALLED  # the kernel's ray did not pass the check: report what the iterate is
    elapsed = 1e3 * (time.perf_counter() - start)
    if status == _UNBOUNDED:
        return failed_solution(SDPStatus.UNBOUNDED, "fast", "U diverges: the rows do not bound u",
                               total_iterations, elapsed)
    if status == _TIME_LIMIT and (total_iterations <= 1 or not finite):
        return failed_solution(SDPStatus.TIME_LIMIT, "fast", "the deadline passed before a usable iterate",
                               total_iterations, elapsed)
    if status in (_FAILED, _FAILED_SCHUR) or not finite:
        which = "the Schur complement" if status == _FAILED_SCHUR else "U or Z"
        return failed_solution(SDPStatus.FAILED, "fast", f"factorisation of {which} failed",
                               total_iterations, elapsed)

    nf = F.shape[0]
    lam, mu, nu, eta, zeta = _multipliers(y, nf, K, L, J, t_index, s_index)
    cert, trCU, residual, rank, smallest_term = _checked_solution(data, lay, U, RANK_TOLERANCE, lam, mu, nu, eta,
                                                                 zeta)
    sdp_status, message = _outcome(status, max_iter, total_iterations)
    if use_cg:
        note = (f"constraint generation: {rounds - 1} rounds, then the whole SDP" if gave_up else
                f"constraint generation: {rounds} rounds, {nf} of {K + L} rows")
        message = f"{message}; {note}" if message else note
    # (U, s) feasible for every epigraph row: s at most the smallest term of the full data
    s_full = min(float(s), smallest_term) if K else 0.0
    return assemble_solution(data, U, s_full, cert, sdp_status, total_iterations,
                             1e3 * (time.perf_counter() - start), "fast", message,
                             residual=residual, rank=rank, primal_objective=trCU - smallest_term)


from .warmup import warm_up, warm_up_step_kernels  # noqa: E402 - warmup calls solve
