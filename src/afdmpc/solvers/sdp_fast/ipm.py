"""The interior-point phases of the fast SDP solver (infeasible-start HKM, Mehrotra predictor-corrector).

The standard form and the rows are described in the package docstring.  The kernel keeps its
state in three small typed records (numba named tuples):

* :data:`Rows`, the problem: ``C``, the full rows ``F`` (flat, stacked and side by side), the
  pool ``V`` of low-rank vectors with the term lists of the low-rank rows, ``b``, the column
  ``f`` of the free variable ``s`` and the mask of rows with a slack;
* :data:`Iterate`, the point ``(U, Z, w, y, s)`` and the best iterate seen;
* :data:`Work`, every work array, allocated once per solve.

One iteration is :func:`_factor_iterate` (Cholesky factors of ``U`` and ``Z``),
:func:`_residuals`, :func:`_stop_test`, :func:`_factor_schur`, then the predictor and the
corrector (:func:`_direction`, :func:`_refine_direction`, :func:`_step_lengths`,
:func:`_centring`) and :func:`_advance`.  :func:`ipm` runs them (:func:`_iterate`) until the
tolerance, a certificate of infeasibility, a stall, the iteration limit or the deadline.
:func:`ipm_resumable` (constraint generation) can also stop at a checkpoint, a looser gap at
which the driver looks for violated rows, and be resumed from the :data:`Iterate` it returned
(exactly: the same iterates as without the stop) or started from any interior :data:`Iterate`.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from .clock import now
from .generation import check_rows
from .linalg import REASSOCIATE, _chol_solve, _cholesky, _lower_inverse, _max_step_chol, _max_step_vec
from .operators import _apply_A, _apply_At, _low_values, _schur, _solve_bordered, _sym_step

__all__ = ["ipm", "ipm_resumable", "ipm_generation", "restart_iterate", "Iterate", "CHECKPOINT", "CONVERGED",
           "MAX_ITER", "INFEASIBLE", "UNBOUNDED", "STALLED", "FAILED", "FAILED_SCHUR", "TIME_LIMIT"]

# status codes of the compiled kernel
CONVERGED, MAX_ITER, INFEASIBLE, UNBOUNDED, STALLED, FAILED, FAILED_SCHUR, TIME_LIMIT = 0, 1, 2, 3, 4, 5, 6, 7
CHECKPOINT = 8  # (ipm_resumable only) the check tolerance was reached: resume from the returned state
_CONTINUE = -1

# step lengths are bracketed by Cholesky tests of X + a dX to these relative widths (lower end)
_STEP_REL = 3e-3
_PREDICTOR_STEP_REL = 0.1
_STEP_FRACTION = 0.98

Rows = namedtuple("Rows", ["C", "Fflat", "Fv", "Fh", "V", "term_ptr", "term_a", "term_b", "term_c",
                           "diag_only", "b", "fs", "slack", "use_s", "c_s", "n_slack", "normC", "normb"])
Iterate = namedtuple("Iterate", ["U", "Z", "w", "y", "s", "best_U", "best_y", "best"])
Work = namedtuple("Work", [
    "L_U", "L_Z", "Li_Z", "Zi", "Rd", "AtY", "AtD", "ZiRdU", "Gm", "extra", "tmp", "T1", "dU", "dZ",
    "dUa", "dZa", "VtYV", "sw_trial", "sw_factor", "Pu", "Qz", "WU", "Pz", "VXV", "Ysm", "YV", "VX",
    "B1", "B2", "Gt", "Mff", "FQ", "colsum", "M", "LM", "LMt", "AU", "rp", "AG", "AdU", "AZiRdU",
    "rhs", "cw", "ddy", "x1", "x2", "res", "dy", "dw", "dwa", "dya"])
# entries of Iterate.best: merit, s, iteration and the smallest primal residual so far, then
# the six entries of the best iterate's info (pobj, dobj, gap, residuals, mu)
_B_MERIT, _B_S, _B_IT, _B_PINF, _B_INFO = 0, 1, 2, 3, 4


@njit(cache=True)
def _rows(C, F, F_rhs, F_s, V, term_ptr, term_a, term_b, term_c, low_rhs, low_slack, use_s):
    """The :data:`Rows` record of the standard form (full rows then low-rank rows)."""
    m = C.shape[0]
    nf = F.shape[0]
    nl = term_ptr.shape[0] - 1
    ny = nf + nl
    b = np.empty(ny)
    fs = np.zeros(ny)
    slack = np.empty(ny)
    for i in range(nf):
        b[i] = F_rhs[i]
        fs[i] = F_s[i]
        slack[i] = 1.0
    for r in range(nl):
        b[nf + r] = low_rhs[r]
        slack[nf + r] = low_slack[r]
    n_slack = 0
    for i in range(ny):
        if slack[i] > 0.0:
            n_slack += 1
    Fh = np.empty((m, nf * m))  # the F_k side by side
    for k in range(nf):
        for p in range(m):
            for q in range(m):
                Fh[p, k * m + q] = F[k, p, q]
    diag_only = True
    for r in range(nl):
        if term_ptr[r + 1] - term_ptr[r] != 1 or term_a[term_ptr[r]] != term_b[term_ptr[r]]:
            diag_only = False
    c_s = -1.0 if use_s else 0.0
    return Rows(C, F.reshape(nf, m * m), F.reshape(nf * m, m), Fh, V, term_ptr, term_a, term_b, term_c,
                diag_only, b, fs, slack, use_s, c_s, n_slack, math.sqrt(np.sum(C * C)), math.sqrt(np.sum(b * b)))


@njit(cache=True)
def _workspace(m, nf, nv, ny):
    """Every work array of an iteration (:data:`Work`)."""
    return Work(
        np.zeros((m, m)), np.zeros((m, m)), np.zeros((m, m)), np.empty((m, m)), np.empty((m, m)),
        np.empty((m, m)), np.empty((m, m)), np.zeros((m, m)), np.empty((m, m)), np.empty((m, m)),
        np.empty((m, m)), np.empty((m, m)), np.empty((m, m)), np.empty((m, m)), np.zeros((m, m)),
        np.zeros((m, m)), np.empty((m, m)), np.empty((m, m)), np.empty((m, m)),
        np.empty((m, nv)), np.empty((m, nv)), np.empty((nv, nv)), np.empty((nv, nv)), np.empty((nv, nv)),
        np.empty((nv, nv)), np.empty((nv, m)), np.empty((nv, m)),
        np.empty((m, nf * m)), np.empty((nf * m, m)), np.empty((nf * m, m)), np.empty((nf, nf)),
        np.empty((nf * m, nv)), np.empty(nv), np.zeros((ny, ny)), np.zeros((ny, ny)), np.zeros((ny, ny)),
        np.empty(ny), np.empty(ny), np.empty(ny), np.empty(ny), np.zeros(ny),
        np.empty(ny), np.empty(ny), np.empty(ny), np.empty(ny), np.zeros(ny), np.empty(ny), np.empty(ny),
        np.empty(ny), np.zeros(ny), np.zeros(ny))


@njit(cache=True)
def _start(P, trace_scale):
    """Infeasible start: ``U``, ``Z`` multiples of ``I``; ``w``, ``y`` positive, ``sum mu = 1``."""
    m = P.C.shape[0]
    ny = P.b.shape[0]
    U = np.eye(m) * trace_scale
    Z = np.eye(m) * (1.0 + P.normC)
    w = P.slack.copy()
    y = P.slack.copy()
    if P.use_s:
        n_K = 0
        for i in range(ny):
            if P.fs[i] != 0.0:
                n_K += 1
        for i in range(ny):
            if P.fs[i] != 0.0:
                y[i] = 1.0 / n_K
    best = np.array([np.inf, 0.0, 0.0, np.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    return Iterate(U, Z, w, y, np.zeros(1), U.copy(), y.copy(), best)


@njit(cache=True, fastmath=REASSOCIATE)
def _factor_iterate(X, W):
    """Cholesky factors of ``U`` and ``Z`` and ``Z^{-1}``; False if either is not positive definite."""
    if not _cholesky(X.U, W.L_U) or not _cholesky(X.Z, W.L_Z):
        return False
    _lower_inverse(W.L_Z, W.Li_Z)
    np.dot(W.Li_Z.T, W.Li_Z, W.Zi)
    return True


@njit(cache=True, fastmath=REASSOCIATE)
def _residuals(P, X, W):
    """Residuals and objectives at the iterate; ``A(U)`` from the Gram matrix ``V U V'`` (kept for
    the Schur complement).  Returns ``(pobj, dobj, rel_gap, pinf, dinf, mu, norm_rd, rs, sum_fy)``."""
    m = P.C.shape[0]
    nf = P.Fflat.shape[0]
    ny = P.b.shape[0]
    U, Z, w, y = X.U, X.Z, X.w, X.y
    s = X.s[0]
    if nf > 0:
        np.dot(P.Fflat, U.reshape(m * m), W.AU[:nf])
    np.dot(U, P.V.T, W.Pu)
    np.dot(P.V, W.Pu, W.WU)
    _low_values(W.WU, nf, P.term_ptr, P.term_a, P.term_b, P.term_c, W.AU)
    _apply_At(y, P.Fflat, P.V, P.term_ptr, P.term_a, P.term_b, P.term_c, P.diag_only, W.Ysm, W.YV, W.VtYV, W.AtY)
    sum_fy = 0.0
    dobj = 0.0
    wy = 0.0
    pinf2 = 0.0
    for i in range(ny):
        W.rp[i] = P.b[i] - W.AU[i] + P.slack[i] * w[i] - P.fs[i] * s
        pinf2 += W.rp[i] * W.rp[i]
        sum_fy += P.fs[i] * y[i]
        dobj += P.b[i] * y[i]
        wy += P.slack[i] * w[i] * y[i]
    rd2 = 0.0
    pobj = P.c_s * s
    uz = 0.0
    for p in range(m):
        for q in range(m):
            rd = P.C[p, q] - W.AtY[p, q] - Z[p, q]
            W.Rd[p, q] = rd
            rd2 += rd * rd
            pobj += P.C[p, q] * U[p, q]
            uz += U[p, q] * Z[p, q]
    rs = P.c_s - sum_fy if P.use_s else 0.0
    mu = (uz + wy) / (m + P.n_slack)
    rel_gap = abs(pobj - dobj) / (1.0 + abs(pobj) + abs(dobj))
    pinf = math.sqrt(pinf2) / (1.0 + P.normb)
    norm_rd = math.sqrt(rd2)
    dinf = (norm_rd + abs(rs)) / (1.0 + P.normC)
    return pobj, dobj, rel_gap, pinf, dinf, mu, norm_rd, rs, sum_fy


@njit(cache=True)
def _keep_best(X, info, merit, it, pobj, dobj, rel_gap, pinf, dinf, mu):
    """Remember the iterate if its merit is the best so far (the kernel returns the best one)."""
    best = X.best
    if merit < best[_B_MERIT]:
        best[_B_MERIT] = merit
        X.best_U[:, :] = X.U
        X.best_y[:] = X.y
        best[_B_S] = X.s[0]
        best[_B_IT] = it
        info[0] = pobj
        info[1] = dobj
        info[2] = rel_gap
        info[3] = pinf
        info[4] = dinf
        info[5] = mu
    best[_B_PINF] = min(best[_B_PINF], pinf)


@njit(cache=True, fastmath=REASSOCIATE)
def _stop_test(P, X, W, merit, pobj, dobj, sum_fy, rel_gap, pinf, gap_tol, feas_tol, trace_scale):
    """The status at which to stop, or ``_CONTINUE``: converged, a Farkas ray (``y / b'y`` with
    ``-sum y_i A_i >= 0`` certifies primal infeasibility), a diverging ``tr U``, or a stall."""
    if merit <= 1.0:
        return CONVERGED
    if dobj > 1e6 * (1.0 + abs(pobj)) and dobj > 1e6:
        Ray = -W.AtY / dobj
        lo = np.linalg.eigvalsh(0.5 * (Ray + Ray.T))[0]
        if lo > -1e-8 * (1.0 + P.normC / dobj) and abs(sum_fy) / dobj < 1e-6:
            return INFEASIBLE
    m = X.U.shape[0]
    trace_U = 0.0
    for p in range(m):
        trace_U += X.U[p, p]
    if trace_U > 1e10 * trace_scale:
        return UNBOUNDED
    # near the end round-off in the Newton step caps the primal accuracy; stop when the
    # residual has grown well past the best one instead of wandering off
    if rel_gap < 1e3 * gap_tol and pinf > max(100.0 * X.best[_B_PINF], feas_tol):
        return STALLED
    return _CONTINUE


@njit(cache=True, fastmath=REASSOCIATE)
def _factor_schur(P, X, W):
    """Form and factorise the Schur complement; returns ``(ok, f'M^{-1}f)``.

    A tiny shift guards against (nearly) dependent rows, e.g. repeated terms or the RLT rows of
    one pair, whose sum is a multiple of ``e e'``; it is raised only if the factorisation fails."""
    ny = P.b.shape[0]
    M = W.M
    np.dot(W.Zi, P.V.T, W.Qz)
    np.dot(P.V, W.Qz, W.Pz)
    _schur(W.Li_Z, W.L_U, P.Fh, P.Fv, W.Pu, W.Qz, W.Pz, W.WU, P.term_ptr, P.term_a, P.term_b, P.term_c,
           P.diag_only, W.B1, W.B2, W.Gt, W.Mff, W.FQ, W.colsum, M)
    diag_max = 0.0
    for i in range(ny):
        if P.slack[i] > 0.0:
            M[i, i] += X.w[i] / X.y[i]
        if M[i, i] > diag_max:
            diag_max = M[i, i]
    factored = False
    shift = 1e-14 * diag_max
    for _attempt in range(5):
        for i in range(ny):
            M[i, i] += shift
        if _cholesky(M, W.LM):
            factored = True
            break
        shift *= 99.0
    if not factored:
        return False, 1.0
    for i in range(ny):
        for j in range(i + 1):
            W.LMt[j, i] = W.LM[i, j]
    fx2 = 1.0
    if P.use_s:
        _chol_solve(W.LM, W.LMt, P.fs, W.x2)
        fx2 = 0.0
        for i in range(ny):
            fx2 += P.fs[i] * W.x2[i]
    return True, fx2


@njit(cache=True, fastmath=REASSOCIATE)
def _dual_residual_term(P, X, W, norm_rd):
    """``Z^{-1} Rd U`` and its image ``A(.)``; zero once a full dual step was taken (``Rd`` is then
    round-off only and its terms are costly)."""
    if norm_rd <= 1e-14 * (1.0 + P.normC):
        W.ZiRdU[:, :] = 0.0
        W.AZiRdU[:] = 0.0
    else:
        np.dot(W.Zi, W.Rd, W.tmp)
        np.dot(W.tmp, X.U, W.ZiRdU)
        _apply_A(W.ZiRdU, P.Fflat, P.V, P.term_ptr, P.term_a, P.term_b, P.term_c, P.diag_only, W.VX, W.VXV,
                 W.AZiRdU)


@njit(cache=True, fastmath=REASSOCIATE)
def _direction(P, X, W, phase, sigma, mu, rs, fx2):
    """The predictor (``phase == 0``: affine scaling) or the corrector direction ``(dU, dZ, dw, dy)``
    into the work arrays; returns ``ds``.  ``Gm = target Z^{-1} - U - Z^{-1} Rd U - Z^{-1} (dZa dUa)``."""
    m = P.C.shape[0]
    ny = P.b.shape[0]
    U, w, y = X.U, X.w, X.y
    if phase == 0:
        for p in range(m):
            for q in range(m):
                W.Gm[p, q] = -U[p, q] - W.ZiRdU[p, q]
        for i in range(ny):
            W.cw[i] = -w[i] * y[i]
            W.rhs[i] = W.rp[i] + W.AU[i] + W.AZiRdU[i]
    else:
        target = sigma * mu
        np.dot(W.dZa, W.dUa, W.tmp)
        for p in range(m):
            for q in range(m):
                W.tmp[p, q] = -W.tmp[p, q]
            W.tmp[p, p] += target
        np.dot(W.Zi, W.tmp, W.extra)
        for p in range(m):
            for q in range(m):
                W.Gm[p, q] = W.extra[p, q] - U[p, q] - W.ZiRdU[p, q]
        _apply_A(W.extra, P.Fflat, P.V, P.term_ptr, P.term_a, P.term_b, P.term_c, P.diag_only, W.VX, W.VXV, W.AG)
        for i in range(ny):
            W.cw[i] = target - w[i] * y[i] - W.dwa[i] * W.dya[i]
            W.rhs[i] = W.rp[i] + W.AU[i] + W.AZiRdU[i] - W.AG[i]
    for i in range(ny):
        if P.slack[i] > 0.0:
            W.rhs[i] += W.cw[i] / y[i]
    # the predictor only sets the centring: its system is solved without refinement
    ds = _solve_bordered(W.LM, W.LMt, P.fs, W.x2, fx2, P.use_s, W.M, W.rhs, rs, W.dy, W.x1, W.res, phase == 1)
    _apply_At(W.dy, P.Fflat, P.V, P.term_ptr, P.term_a, P.term_b, P.term_c, P.diag_only, W.Ysm, W.YV, W.VtYV,
              W.AtD)
    for p in range(m):
        for q in range(m):
            W.dZ[p, q] = W.Rd[p, q] - W.AtD[p, q]
    _sym_step(W.Zi, W.AtD, U, W.Gm, W.tmp, W.T1, W.dU, False)
    for i in range(ny):
        if P.slack[i] > 0.0:
            W.dw[i] = (W.cw[i] - w[i] * W.dy[i]) / y[i]
        else:
            W.dw[i] = 0.0
    return ds


@njit(cache=True, fastmath=REASSOCIATE)
def _refine_direction(P, X, W, ds, fx2):
    """Refine the corrector once against the residual of its primal equation; returns ``ds``.

    Round-off in ``Z^{-1}`` (huge near the end) makes ``A(dU)`` drift from what the Schur system
    promised, which would stall the primal residual near 1e-8 (late iterations only: before that
    the error is far below the residual itself)."""
    m = P.C.shape[0]
    ny = P.b.shape[0]
    _apply_A(W.dU, P.Fflat, P.V, P.term_ptr, P.term_a, P.term_b, P.term_c, P.diag_only, W.VX, W.VXV, W.AdU)
    mismatch = 0.0
    for i in range(ny):
        W.res[i] = W.rp[i] - W.AdU[i] + P.slack[i] * W.dw[i] - P.fs[i] * ds
        mismatch += W.res[i] * W.res[i]
    if not mismatch > 0.0:
        return ds
    W.rhs[:] = W.res
    dds = _solve_bordered(W.LM, W.LMt, P.fs, W.x2, fx2, P.use_s, W.M, W.rhs, 0.0, W.ddy, W.x1, W.res, True)
    _apply_At(W.ddy, P.Fflat, P.V, P.term_ptr, P.term_a, P.term_b, P.term_c, P.diag_only, W.Ysm, W.YV, W.VtYV,
              W.AtD)
    _sym_step(W.Zi, W.AtD, X.U, W.Gm, W.tmp, W.T1, W.dU, True)
    for p in range(m):
        for q in range(m):
            W.dZ[p, q] -= W.AtD[p, q]
    for i in range(ny):
        W.dy[i] += W.ddy[i]
        if P.slack[i] > 0.0:
            W.dw[i] -= X.w[i] * W.ddy[i] / X.y[i]
    return ds + dds


@njit(cache=True, fastmath=REASSOCIATE)
def _step_lengths(P, X, W, rel):
    """Largest primal and dual steps (up to ``1 / step fraction``) that keep the iterate interior."""
    full_step = 1.0 / _STEP_FRACTION
    ap = min(_max_step_chol(X.U, W.dU, full_step, rel, W.sw_trial, W.sw_factor), _max_step_vec(X.w, W.dw, P.slack))
    ad = min(_max_step_chol(X.Z, W.dZ, full_step, rel, W.sw_trial, W.sw_factor), _max_step_vec(X.y, W.dy, P.slack))
    return ap, ad


@njit(cache=True, fastmath=REASSOCIATE)
def _centring(P, X, W, ap, ad, mu):
    """Mehrotra's centring parameter from the predictor's steps; keeps the predictor's direction."""
    m = P.C.shape[0]
    ny = P.b.shape[0]
    apa = min(1.0, ap)
    ada = min(1.0, ad)
    gap_a = 0.0
    for p in range(m):
        for q in range(m):
            gap_a += (X.U[p, q] + apa * W.dU[p, q]) * (X.Z[p, q] + ada * W.dZ[p, q])
    for i in range(ny):
        gap_a += P.slack[i] * (X.w[i] + apa * W.dw[i]) * (X.y[i] + ada * W.dy[i])
    ratio = max(gap_a / (m + P.n_slack), 0.0) / mu
    W.dUa[:, :] = W.dU
    W.dZa[:, :] = W.dZ
    W.dwa[:] = W.dw
    W.dya[:] = W.dy
    return ratio * ratio * ratio


@njit(cache=True, fastmath=REASSOCIATE)
def _advance(X, W, ap, ad, ds):
    """Take the (fraction-to-the-boundary) step; ``U`` and ``Z`` stay exactly symmetric."""
    m = X.U.shape[0]
    U, Z = X.U, X.Z
    for p in range(m):
        for q in range(p + 1):
            u_new = U[p, q] + ap * 0.5 * (W.dU[p, q] + W.dU[q, p])
            U[p, q] = u_new
            U[q, p] = u_new
            z_new = Z[p, q] + ad * 0.5 * (W.dZ[p, q] + W.dZ[q, p])
            Z[p, q] = z_new
            Z[q, p] = z_new
    for i in range(X.w.shape[0]):
        X.w[i] += ap * W.dw[i]
        X.y[i] += ad * W.dy[i]
    X.s[0] = X.s[0] + ap * ds


@njit(cache=True, fastmath=REASSOCIATE)
def _newton_step(P, X, W, mu, rs, rel_gap, norm_rd, fx2):
    """Predictor, centring and corrector; returns the damped step lengths and ``ds``."""
    _dual_residual_term(P, X, W, norm_rd)
    sigma = 0.0
    ds = 0.0
    ap = ad = 0.0
    for phase in range(2):
        ds = _direction(P, X, W, phase, sigma, mu, rs, fx2)
        if phase == 1 and rel_gap < 1e-4:
            ds = _refine_direction(P, X, W, ds, fx2)
        # the predictor's steps only set the centring parameter: a coarse bracket will do
        ap, ad = _step_lengths(P, X, W, _PREDICTOR_STEP_REL if phase == 0 else _STEP_REL)
        if phase == 0:
            sigma = _centring(P, X, W, ap, ad, mu)
    return min(1.0, _STEP_FRACTION * ap), min(1.0, _STEP_FRACTION * ad), ds


@njit(cache=True, fastmath=REASSOCIATE)
def _iterate(P, X, W, info, it0, gap_tol, feas_tol, max_iter, trace_scale, deadline, check_tol):
    """Iterations ``it0, it0 + 1, ...`` from the iterate ``X``; returns ``(status, last iteration)``.

    With a finite ``deadline`` (a ``time.perf_counter()`` value) an iteration is started only if
    it would end before the deadline, judged by the wall time of the one before (the first one of
    a call: if the deadline has not passed): the kernel returns ``TIME_LIMIT`` before the
    deadline, not one iteration after it.

    ``check_tol > 0``: stop with ``CHECKPOINT`` (before the stop test would continue) at the first
    iterate whose relative gap is at most ``check_tol`` and whose residuals are at most
    ``max(feas_tol, check_tol)``; the iterate is left as it was, so that resuming from it at the
    same iteration continues exactly as if there had been no stop."""
    timed = deadline < np.inf
    status = MAX_ITER
    it = it0
    check_feas = max(feas_tol, check_tol)
    last = 0.0  # the wall time of the last iteration of this call (0 before the second)
    started = 0.0  # when the last iteration started
    for it in range(it0, max_iter + 1):
        if timed:
            t_now = now()
            if it > it0:
                last = t_now - started
            started = t_now
            # an iteration that would end past the deadline is not started (nor the first one
            # of a call once the deadline has passed)
            if t_now + last >= deadline:
                status = TIME_LIMIT
                break
        if not _factor_iterate(X, W):
            status = FAILED
            break
        pobj, dobj, rel_gap, pinf, dinf, mu, norm_rd, rs, sum_fy = _residuals(P, X, W)
        merit = max(rel_gap / gap_tol, max(pinf, dinf) / feas_tol)
        _keep_best(X, info, merit, it, pobj, dobj, rel_gap, pinf, dinf, mu)
        stop = _stop_test(P, X, W, merit, pobj, dobj, sum_fy, rel_gap, pinf, gap_tol, feas_tol, trace_scale)
        if stop != _CONTINUE:
            status = stop
            break
        if check_tol > 0.0 and rel_gap <= check_tol and max(pinf, dinf) <= check_feas:
            status = CHECKPOINT
            break
        ok, fx2 = _factor_schur(P, X, W)
        if not ok:
            status = FAILED_SCHUR
            break
        ap, ad, ds = _newton_step(P, X, W, mu, rs, rel_gap, norm_rd, fx2)
        _advance(X, W, ap, ad, ds)
        if ap < 1e-10 and ad < 1e-10:
            status = STALLED
            break
    if status != CHECKPOINT:
        best_merit, best_it = X.best[_B_MERIT], int(X.best[_B_IT])
        if status == STALLED or status == MAX_ITER or status == FAILED_SCHUR or status == FAILED:
            if best_merit <= 1.0:
                status = CONVERGED
            elif status == FAILED and best_it > 0:
                status = STALLED  # a factorisation failed late: the best iterate is still usable
    return status, it


@njit(cache=True, fastmath=REASSOCIATE)
def ipm(C, F, F_rhs, F_s, V, term_ptr, term_a, term_b, term_c, low_rhs, low_slack, use_s,
        gap_tol, feas_tol, max_iter, trace_scale, deadline):
    """Infeasible-start HKM predictor-corrector; returns the best iterate seen (package docstring).

    ``deadline`` is a ``time.perf_counter()`` value (``inf`` for none): an iteration starts
    only if it would end before it (by the time the one before took).  Returns ``(status,
    iterations, best iteration, U, y, s, info)`` with ``info = (pobj, dobj, relative gap, primal
    and dual residuals, mu)`` of the best iterate.
    """
    P = _rows(C, F, F_rhs, F_s, V, term_ptr, term_a, term_b, term_c, low_rhs, low_slack, use_s)
    m, nf, nv, ny = C.shape[0], F.shape[0], V.shape[0], P.b.shape[0]
    W = _workspace(m, nf, nv, ny)
    X = _start(P, trace_scale)
    info = np.zeros(6)
    status, it = _iterate(P, X, W, info, 1, gap_tol, feas_tol, max_iter, trace_scale, deadline, 0.0)
    return status, it, int(X.best[_B_IT]), X.best_U, X.best_y, X.best[_B_S], info


@njit(cache=True)
def _prepared(C, F, F_rhs, F_s, V, term_ptr, term_a, term_b, term_c, low_rhs, low_slack, use_s, trace_scale,
              state, it0):
    """The rows, the workspace and the iterate of a run of :func:`_iterate`: started cold
    (``it0 <= 0``; ``state`` ignored) or resumed from the checkpoint ``state`` at ``it0``.
    Returns ``(P, W, X, it0)``, ``it0`` the first iteration to run."""
    P = _rows(C, F, F_rhs, F_s, V, term_ptr, term_a, term_b, term_c, low_rhs, low_slack, use_s)
    m, nf, nv, ny = C.shape[0], F.shape[0], V.shape[0], P.b.shape[0]
    W = _workspace(m, nf, nv, ny)
    if it0 <= 0:
        X = _start(P, trace_scale)
        it0 = 1
    else:
        X = state
    return P, W, X, it0


@njit(cache=True, fastmath=REASSOCIATE)
def ipm_resumable(C, F, F_rhs, F_s, V, term_ptr, term_a, term_b, term_c, low_rhs, low_slack, use_s,
                  gap_tol, feas_tol, max_iter, trace_scale, deadline, check_tol, state, it0):
    """:func:`ipm` with a checkpoint (see :func:`_iterate`), started cold (``it0 = 0``) or resumed.

    ``state`` is the :data:`Iterate` a ``CHECKPOINT`` returned (any :data:`Iterate` of the
    right shapes when ``it0 = 0``: it is then ignored) and ``it0`` the iteration it stopped at.
    Returns ``(status, iterations, best iteration, U, y, s, info, state)``; ``info`` is the
    best iterate's, written into ``state`` too (the last entries of ``state.best``)."""
    P, W, X, it0 = _prepared(C, F, F_rhs, F_s, V, term_ptr, term_a, term_b, term_c, low_rhs, low_slack, use_s,
                             trace_scale, state, it0)
    info = X.best[_B_INFO:]
    status, it = _iterate(P, X, W, info, it0, gap_tol, feas_tol, max_iter, trace_scale, deadline, check_tol)
    return status, it, int(X.best[_B_IT]), X.best_U, X.best_y, X.best[_B_S], info.copy(), X


@njit(cache=True, fastmath=REASSOCIATE)
def ipm_generation(C, F, F_rhs, F_s, V, term_ptr, term_a, term_b, term_c, low_rhs, low_slack, use_s,
                   gap_tol, feas_tol, max_iter, trace_scale, deadline, check_tols, state, it0,
                   T, S, S_rhs, t_index, s_index, per_round, feas_margin, can_grow, t_values, s_values):
    """One subproblem of constraint generation: :func:`ipm_resumable` stopped at each checkpoint
    ``check_tols`` (decreasing), where the rows left out are checked (:func:`.generation.check_rows`
    with ``T``, ``S``, ``S_rhs``, the working set ``t_index``, ``s_index`` and the row values written
    into ``t_values``, ``s_values``); resumed in place when none is violated (or ``can_grow`` is
    False), so the iterates are those of :func:`ipm_resumable` and its resumption.

    Returns ``(status, iterations, best iteration, U, y, s, info, state, next terms, next
    separation rows)``; ``status`` is ``CHECKPOINT`` exactly when violated rows were found (the
    next working set), and ``state`` is then the checkpoint's iterate."""
    P, W, X, it0 = _prepared(C, F, F_rhs, F_s, V, term_ptr, term_a, term_b, term_c, low_rhs, low_slack, use_s,
                             trace_scale, state, it0)
    info = X.best[_B_INFO:]
    status = MAX_ITER
    it = it0
    for c in range(check_tols.shape[0] + 1):
        check = check_tols[c] if c < check_tols.shape[0] else 0.0
        status, it = _iterate(P, X, W, info, it0, gap_tol, feas_tol, max_iter, trace_scale, deadline, check)
        if status != CHECKPOINT:
            break
        found, t_next, s_next = check_rows(T, S, S_rhs, X.U, X.s[0], t_index, s_index, per_round, feas_margin,
                                           t_values, s_values)
        if found and can_grow:
            return (status, it, int(X.best[_B_IT]), X.best_U, X.best_y, X.best[_B_S], info.copy(), X,
                    t_next, s_next)
        it0 = it
    return status, it, int(X.best[_B_IT]), X.best_U, X.best_y, X.best[_B_S], info.copy(), X, t_index, s_index


@njit(cache=True)
def restart_iterate(X, mu, t_values, s_values, S_rhs, t_old, s_old, t_new, s_new, low_slack, use_s, trace_scale,
                    normC, blend):
    """The start of the next subproblem of constraint generation from the checkpoint ``X`` of the
    last one (the working set ``t_old``, ``s_old`` grown to ``t_new``, ``s_new``, sorted; ``mu`` the
    checkpoint's complementarity): the rows kept keep their slacks and multipliers, an added row
    gets its slack at the checkpoint (at least ``sqrt(mu)``) and the multiplier ``mu / w``, then
    the point is moved ``blend`` of the way to the cold start of :func:`_start`.  Elementwise in
    the order of the numpy expressions (no contraction)."""
    m = X.U.shape[0]
    nl = low_slack.shape[0]
    kt_old = t_old.shape[0]
    nf_old = kt_old + s_old.shape[0]
    k_new = t_new.shape[0]
    nf_new = k_new + s_new.shape[0]
    ny = nf_new + nl
    s0 = X.s[0]
    floor = math.sqrt(max(mu, 0.0))
    w = np.empty(ny)
    y = np.empty(ny)
    for i in range(k_new):
        w[i] = t_values[t_new[i]] - s0
    for i in range(s_new.shape[0]):
        w[k_new + i] = s_values[s_new[i]] - S_rhs[s_new[i]]
    for i in range(nf_new):
        if floor != floor or w[i] < floor:  # np.maximum (NaN propagates)
            w[i] = floor
        y[i] = mu / w[i]
    for j in range(kt_old):
        pos = np.searchsorted(t_new, t_old[j])
        w[pos] = X.w[j]
        y[pos] = X.y[j]
    for j in range(s_old.shape[0]):
        pos = k_new + np.searchsorted(s_new, s_old[j])
        w[pos] = X.w[kt_old + j]
        y[pos] = X.y[kt_old + j]
    for r in range(nl):
        w[nf_new + r] = X.w[nf_old + r]
        y[nf_new + r] = X.y[nf_old + r]
    a = 1.0 - blend
    cu = blend * trace_scale
    cz = blend * (1.0 + normC)
    U = np.empty((m, m))
    Z = np.empty((m, m))
    for p in range(m):
        for q in range(m):
            e = 1.0 if p == q else 0.0
            U[p, q] = a * X.U[p, q] + cu * e
            Z[p, q] = a * X.Z[p, q] + cz * e
    w_out = np.empty(ny)
    y_out = np.empty(ny)
    for i in range(ny):
        slack = 1.0 if i < nf_new else low_slack[i - nf_new]
        cold = slack
        if use_s and i < k_new:
            cold = 1.0 / k_new
        w_out[i] = a * w[i] + blend * slack
        y_out[i] = a * y[i] + blend * cold
    best = np.zeros(10)
    best[_B_MERIT] = np.inf
    best[_B_PINF] = np.inf
    return Iterate(U, Z, w_out, y_out, X.s.copy(), np.empty((m, m)), np.empty(ny), best)
