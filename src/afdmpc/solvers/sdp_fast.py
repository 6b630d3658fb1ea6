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
complement ``M_ij = tr(A_i Z^{-1} A_j U)`` is formed from the small matrices directly (full rows
from ``G_k = L_Z^{-1} A_k L_U``, so the full block is the Gram matrix of the ``G_k``; low-rank rows
from the Gram matrices ``V Z^{-1} V'`` and ``V U V'``), bordered by the one free variable ``s``
and solved by a Cholesky factorisation.  All arrays are small and dense, so a step costs tens
of microseconds.  The multipliers are then certified by :func:`.sdp.certify_dual`.

Accuracy: near the end ``Z^{-1}`` is huge and round-off makes ``A(dU)`` drift from what the
Schur system promised; each corrector step is therefore refined once against the residual of its
primal equation, and the best iterate seen is returned.  When round-off stops progress before
``tol`` (about one solve in ten on random instances, none of 200 at the paper's example, often
with the RLT rows, which are linearly dependent with ``U_nn = 1``) the status is INACCURATE; the
bound is certified all the same.

Infeasibility: if the dual objective grows without bound while ``y / (b'y)`` is a Farkas ray
(``-sum y_i A_i >= 0``), the relaxation is reported INFEASIBLE; a diverging ``tr U`` is
reported UNBOUNDED.

Small dense matrices: a multi-threaded BLAS only adds synchronisation overhead here (on a busy
2-core machine it made the n = 40 solves many times slower); set ``OPENBLAS_NUM_THREADS=1``.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from ..errors import SettingsError
from .sdp import SDPData, SDPSolution, SDPStatus, certify_dual, failed_solution, finish_solution

__all__ = ["solve", "FastLayout", "layout"]

# status codes of the compiled kernel
_CONVERGED, _MAX_ITER, _INFEASIBLE, _UNBOUNDED, _STALLED, _FAILED, _FAILED_SCHUR = 0, 1, 2, 3, 4, 5, 6


class FastLayout:
    """The SDP rearranged for the kernel (built once per :class:`SDPData`, cached on it)."""

    def __init__(self, data: SDPData) -> None:
        m, K, J, L, R = data.size, data.K, data.J, data.L, data.R
        self.m = m
        self.C = np.ascontiguousarray(data.C)
        self.F = np.ascontiguousarray(np.concatenate([data.T, data.S], axis=0)).reshape(K + L, m, m)
        # [F_1 ... F_nf] side by side, for the batched products of the Schur complement
        self.Fh = np.ascontiguousarray(np.transpose(self.F, (1, 0, 2)).reshape(m, (K + L) * m))
        self.F_rhs = np.concatenate([np.zeros(K), data.S_rhs])
        self.F_s = np.concatenate([-np.ones(K), np.zeros(L)])
        e = np.zeros(m)
        e[-1] = 1.0
        self.V = np.ascontiguousarray(np.vstack([e[None], data.h]))
        # low-rank rows: 0 -> U_nn = 1; 1..J -> -h_j h_j' ; then the RLT rows
        ptr = [0]
        ta, tb, tc = [], [], []
        ta.append(0)
        tb.append(0)
        tc.append(1.0)
        ptr.append(len(ta))
        for j in range(J):
            ta.append(j + 1)
            tb.append(j + 1)
            tc.append(-1.0)
            ptr.append(len(ta))
        for r in range(R):
            ia, ib = int(data.rlt_index[r, 0]) + 1, int(data.rlt_index[r, 1]) + 1
            sa, sb = float(data.rlt_sign[r, 0]), float(data.rlt_sign[r, 1])
            # (e - sa h_a)'U(e - sb h_b) = ee' - sb e h_b' - sa h_a e' + sa sb h_a h_b'
            for a, b, c in ((0, 0, 1.0), (0, ib, -sb), (0, ia, -sa), (ia, ib, sa * sb)):
                ta.append(a)
                tb.append(b)
                tc.append(c)
            ptr.append(len(ta))
        self.term_ptr = np.array(ptr, dtype=np.int64)
        self.term_a = np.array(ta, dtype=np.int64)
        self.term_b = np.array(tb, dtype=np.int64)
        self.term_c = np.array(tc, dtype=float)
        self.low_rhs = np.concatenate([[1.0], -np.ones(J), np.zeros(R)])
        self.low_slack = np.concatenate([[0.0], np.ones(J + R)])
        self.use_s = K > 0
        self.n_full = K + L
        self.n_low = 1 + J + R
        self.K, self.J, self.L, self.R = K, J, L, R


def layout(data: SDPData) -> FastLayout:
    """The cached :class:`FastLayout` of ``data``."""
    cached = data._cache.get("fast_layout")
    if cached is None:
        cached = FastLayout(data)
        data._cache["fast_layout"] = cached
    return cached


# -- small dense kernels ---------------------------------------------------------------------
@njit(cache=True)
def _cholesky(A, out):
    """Lower Cholesky factor of A into out; returns False if A is not (numerically) PD."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= out[j, k] * out[j, k]
        if not d > 0.0:
            return False
        d = math.sqrt(d)
        out[j, j] = d
        for i in range(j + 1, n):
            v = A[i, j]
            for k in range(j):
                v -= out[i, k] * out[j, k]
            out[i, j] = v / d
        for i in range(j):
            out[i, j] = 0.0
    return True


@njit(cache=True)
def _lower_inverse(Lf, out):
    """Inverse of a lower-triangular matrix."""
    n = Lf.shape[0]
    for j in range(n):
        out[j, j] = 1.0 / Lf[j, j]
        for i in range(j + 1, n):
            v = 0.0
            for k in range(j, i):
                v -= Lf[i, k] * out[k, j]
            out[i, j] = v / Lf[i, i]
        for i in range(j):
            out[i, j] = 0.0


@njit(cache=True)
def _chol_solve(Lf, b, out):
    n = Lf.shape[0]
    for i in range(n):
        v = b[i]
        for k in range(i):
            v -= Lf[i, k] * out[k]
        out[i] = v / Lf[i, i]
    for i in range(n - 1, -1, -1):
        v = out[i]
        for k in range(i + 1, n):
            v -= Lf[k, i] * out[k]
        out[i] = v / Lf[i, i]


@njit(cache=True)
def _tridiagonalise(A, d, e):
    """Householder reduction of the symmetric A (overwritten) to tridiagonal (d, e)."""
    n = A.shape[0]
    v = np.empty(n)
    p = np.empty(n)
    for k in range(n - 2):
        alpha = 0.0
        for i in range(k + 1, n):
            alpha += A[i, k] * A[i, k]
        alpha = math.sqrt(alpha)
        d[k] = A[k, k]
        if alpha == 0.0:
            e[k] = 0.0
            continue
        if A[k + 1, k] > 0.0:
            alpha = -alpha
        vv = 0.0
        for i in range(k + 1, n):
            v[i] = A[i, k]
        v[k + 1] -= alpha
        for i in range(k + 1, n):
            vv += v[i] * v[i]
        e[k] = alpha
        if vv == 0.0:
            continue
        beta = 2.0 / vv
        vp = 0.0
        for i in range(k + 1, n):
            acc = 0.0
            for j in range(k + 1, n):
                acc += A[i, j] * v[j]
            p[i] = beta * acc
            vp += v[i] * p[i]
        half = 0.5 * beta * vp
        for i in range(k + 1, n):
            p[i] -= half * v[i]
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                A[i, j] -= v[i] * p[j] + p[i] * v[j]
    if n >= 2:
        d[n - 2] = A[n - 2, n - 2]
        e[n - 2] = A[n - 1, n - 2]
    d[n - 1] = A[n - 1, n - 1]


@njit(cache=True)
def _count_below(d, e, x):
    """Sturm count: number of eigenvalues of the tridiagonal (d, e) below x."""
    n = d.shape[0]
    count = 0
    q = d[0] - x
    if q < 0.0:
        count += 1
    for i in range(1, n):
        if q == 0.0:
            q = 1e-300
        q = d[i] - x - e[i - 1] * e[i - 1] / q
        if q < 0.0:
            count += 1
    return count


@njit(cache=True)
def _max_step_psd(Linv, dX, full):
    """Largest a with X + a dX >= 0 (X = L L', Linv = L^{-1}); inf if none bounds it.

    If ``X + full dX`` is positive definite (one Cholesky), ``full`` is returned: callers cap
    the step there anyway.  Otherwise the smallest eigenvalue of ``Linv dX Linv'`` is bracketed
    by Sturm bisection on its tridiagonal form and the bracket's lower end is used (a slightly
    short step, never a long one).
    """
    W = Linv @ dX @ Linv.T
    n = W.shape[0]
    for i in range(n):
        for j in range(i):
            a = 0.5 * (W[i, j] + W[j, i])
            W[i, j] = a
            W[j, i] = a
    trial = full * W
    for i in range(n):
        trial[i, i] += 1.0
    factor = np.empty((n, n))
    if _cholesky(trial, factor):
        return full
    d = np.empty(n)
    e = np.zeros(max(n - 1, 1))
    _tridiagonalise(W, d, e)
    lo = 0.0
    for i in range(n):
        r = 0.0
        if i > 0:
            r += abs(e[i - 1])
        if i < n - 1:
            r += abs(e[i])
        lo = min(lo, d[i] - r)
    hi = min(0.0, -1.0 / full)  # the Cholesky above showed lambda_min < -1/full
    if lo >= hi:
        return -1.0 / min(lo, hi) if min(lo, hi) < 0.0 else np.inf
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _count_below(d, e, mid) > 0:
            hi = mid
        else:
            lo = mid
        if hi - lo <= 1e-3 * abs(lo):
            break
    return -1.0 / lo


@njit(cache=True)
def _max_step_vec(x, dx, mask):
    best = np.inf
    for i in range(x.shape[0]):
        if mask[i] > 0.0 and dx[i] < 0.0:
            a = -x[i] / dx[i]
            if a < best:
                best = a
    return best


@njit(cache=True)
def _apply_A(X, Fflat, V, term_ptr, term_a, term_b, term_c, out):
    """out_i = <A_i, sym(X)> for the full rows (``Fflat`` (nf, m*m)) then the low-rank rows."""
    nf = Fflat.shape[0]
    if nf > 0:
        out[:nf] = Fflat @ np.ascontiguousarray(X).ravel()
    W = V @ X @ V.T
    nl = term_ptr.shape[0] - 1
    for r in range(nl):
        v = 0.0
        for t in range(term_ptr[r], term_ptr[r + 1]):
            a = term_a[t]
            b = term_b[t]
            v += term_c[t] * 0.5 * (W[a, b] + W[b, a])
        out[nf + r] = v


@njit(cache=True)
def _apply_At(y, Fflat, V, term_ptr, term_a, term_b, term_c, out):
    """out = sum_i y_i A_i (symmetric)."""
    nf = Fflat.shape[0]
    m = out.shape[0]
    if nf > 0:
        out[:, :] = (y[:nf] @ Fflat).reshape(m, m)
    else:
        out[:, :] = 0.0
    nv = V.shape[0]
    Y = np.zeros((nv, nv))
    nl = term_ptr.shape[0] - 1
    for r in range(nl):
        yr = y[nf + r]
        for t in range(term_ptr[r], term_ptr[r + 1]):
            a = term_a[t]
            b = term_b[t]
            c = 0.5 * yr * term_c[t]
            Y[a, b] += c
            Y[b, a] += c
    out += V.T @ Y @ V


@njit(cache=True)
def _schur(Linv_Z, L_U, Fh, V, term_ptr, term_a, term_b, term_c, M):
    """M_ij = tr(A_i Z^{-1} A_j U) with Z^{-1} = Linv_Z' Linv_Z and U = L_U L_U'.

    Full rows: ``G_k' = L_U' F_k Linv_Z'`` for all k by two matrix products over the stacked
    ``Fh = [F_1 ... F_nf]``, then ``M_ik = <G_i, G_k>``.  Low-rank rows: Gram matrices
    ``P = V Z^{-1} V'``, ``Q = V U V'`` and ``W_k = V Z^{-1} F_k U V'``.
    """
    m = L_U.shape[0]
    nf = Fh.shape[1] // m
    nl = term_ptr.shape[0] - 1
    nv = V.shape[0]
    X = V @ Linv_Z.T  # rows: (L_Z^{-1} v)'
    Y = V @ L_U  # rows: (L_U' v)'
    P = X @ X.T  # V Z^{-1} V'
    Q = Y @ Y.T  # V U V'
    if nf > 0:
        B1 = L_U.T @ Fh  # block k (columns): L_U' F_k
        B2 = np.empty((nf * m, m))
        for k in range(nf):
            for p in range(m):
                for q in range(m):
                    B2[k * m + p, q] = B1[p, k * m + q]
        Gt = B2 @ Linv_Z.T  # block k (rows): G_k'
        Gflat = Gt.reshape(nf, m * m)
        Mff = Gflat @ Gflat.T
        for i in range(nf):
            for k in range(nf):
                M[i, k] = Mff[i, k]
        C1 = Gt @ X.T  # block k (rows): G_k' X'
        C2 = np.empty((m, nf * nv))
        for k in range(nf):
            for p in range(m):
                for q in range(nv):
                    C2[p, k * nv + q] = C1[k * m + p, q]
        Wt = Y @ C2  # block k (columns): W_k' = Y G_k' X'
        for r in range(nl):
            for k in range(nf):
                v = 0.0
                for t in range(term_ptr[r], term_ptr[r + 1]):
                    a = term_a[t]
                    b = term_b[t]
                    v += term_c[t] * 0.5 * (Wt[a, k * nv + b] + Wt[b, k * nv + a])
                M[nf + r, k] = v
                M[k, nf + r] = v
    for r in range(nl):
        for q in range(r, nl):
            v = 0.0
            for t in range(term_ptr[r], term_ptr[r + 1]):
                al = term_a[t]
                be = term_b[t]
                ct = term_c[t]
                for t2 in range(term_ptr[q], term_ptr[q + 1]):
                    ga = term_a[t2]
                    de = term_b[t2]
                    v += ct * term_c[t2] * 0.25 * (P[be, ga] * Q[de, al] + P[be, de] * Q[ga, al]
                                                  + P[al, ga] * Q[de, be] + P[al, de] * Q[ga, be])
            M[nf + r, nf + q] = v
            M[nf + q, nf + r] = v


@njit(cache=True)
def _solve_bordered(LM, fs, x2, fx2, use_s, M, rhs, rs, dy, x1, res):
    """Solve [M f; f' 0][dy; ds] = [rhs; rs] from the Cholesky factor LM of M (one refinement)."""
    ny = rhs.shape[0]
    _chol_solve(LM, rhs, x1)
    # one step of iterative refinement against the (shifted) M that was factorised
    for i in range(ny):
        acc = rhs[i]
        for j in range(ny):
            acc -= M[i, j] * x1[j]
        res[i] = acc
    _chol_solve(LM, res, dy)
    for i in range(ny):
        x1[i] += dy[i]
    ds = 0.0
    if use_s:
        ds = (np.sum(fs * x1) - rs) / fx2
        for i in range(ny):
            dy[i] = x1[i] - ds * x2[i]
    else:
        for i in range(ny):
            dy[i] = x1[i]
    return ds


@njit(cache=True)
def _ipm(C, F, Fh, F_rhs, F_s, V, term_ptr, term_a, term_b, term_c, low_rhs, low_slack, use_s,
         gap_tol, feas_tol, max_iter, trace_scale):
    """Infeasible-start HKM predictor-corrector; returns the best iterate seen (see module doc)."""
    m = C.shape[0]
    nf = F.shape[0]
    Fflat = F.reshape(nf, m * m)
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
    c_s = -1.0 if use_s else 0.0
    n_slack = 0
    n_K = 0
    for i in range(ny):
        if slack[i] > 0.0:
            n_slack += 1
        if fs[i] != 0.0:
            n_K += 1
    normC = math.sqrt(np.sum(C * C))
    normb = math.sqrt(np.sum(b * b))

    # infeasible start: U, Z multiples of I; slacks and multipliers positive, sum mu = 1
    U = np.eye(m) * trace_scale
    Z = np.eye(m) * (1.0 + normC)
    w = slack.copy()
    y = slack.copy()
    if use_s:
        for i in range(ny):
            if fs[i] != 0.0:
                y[i] = 1.0 / n_K
    s = 0.0

    L_U = np.zeros((m, m))
    L_Z = np.zeros((m, m))
    Linv_Z = np.zeros((m, m))
    Linv_U = np.zeros((m, m))
    M = np.zeros((ny, ny))
    LM = np.zeros((ny, ny))
    AU = np.empty(ny)
    AtY = np.empty((m, m))
    AtD = np.empty((m, m))
    AG = np.empty(ny)
    AdU = np.empty(ny)
    ddy = np.empty(ny)
    step_fraction = 0.98
    full_step = 1.0 / step_fraction
    x1 = np.empty(ny)
    x2 = np.zeros(ny)
    res = np.empty(ny)
    dy = np.empty(ny)
    dw = np.empty(ny)
    dU = np.empty((m, m))
    dZ = np.empty((m, m))
    dUa = np.zeros((m, m))
    dZa = np.zeros((m, m))
    dwa = np.zeros(ny)
    dya = np.zeros(ny)

    best_U = U.copy()
    best_y = y.copy()
    best_s = s
    best_merit = np.inf
    best_it = 0
    best_pinf = np.inf
    info = np.zeros(6)  # pobj, dobj, relative gap, primal and dual residuals, mu of the best iterate

    status = _MAX_ITER
    it = 0
    for it in range(1, max_iter + 1):
        if not _cholesky(U, L_U) or not _cholesky(Z, L_Z):
            status = _FAILED
            break
        _lower_inverse(L_Z, Linv_Z)
        _lower_inverse(L_U, Linv_U)
        Zi = Linv_Z.T @ Linv_Z

        _apply_A(U, Fflat, V, term_ptr, term_a, term_b, term_c, AU)
        rp = b - AU + slack * w - fs * s
        _apply_At(y, Fflat, V, term_ptr, term_a, term_b, term_c, AtY)
        Rd = C - AtY - Z
        rs = c_s - np.sum(fs * y) if use_s else 0.0
        pobj = np.sum(C * U) + c_s * s
        dobj = np.sum(b * y)
        mu = (np.sum(U * Z) + np.sum(slack * w * y)) / (m + n_slack)
        rel_gap = abs(pobj - dobj) / (1.0 + abs(pobj) + abs(dobj))
        pinf = math.sqrt(np.sum(rp * rp)) / (1.0 + normb)
        dinf = (math.sqrt(np.sum(Rd * Rd)) + abs(rs)) / (1.0 + normC)
        merit = max(rel_gap / gap_tol, max(pinf, dinf) / feas_tol)
        if merit < best_merit:
            best_merit = merit
            best_U[:, :] = U
            best_y[:] = y
            best_s = s
            best_it = it
            info[0] = pobj
            info[1] = dobj
            info[2] = rel_gap
            info[3] = pinf
            info[4] = dinf
            info[5] = mu
        best_pinf = min(best_pinf, pinf)
        if merit <= 1.0:
            status = _CONVERGED
            break
        # Farkas ray: y / b'y with -sum y_i A_i >= 0 certifies primal infeasibility
        if dobj > 1e6 * (1.0 + abs(pobj)) and dobj > 1e6:
            Ray = -AtY / dobj
            lo = np.linalg.eigvalsh(0.5 * (Ray + Ray.T))[0]
            if lo > -1e-8 * (1.0 + normC / dobj) and abs(np.sum(fs * y)) / dobj < 1e-6:
                status = _INFEASIBLE
                break
        if np.trace(U) > 1e10 * trace_scale:
            status = _UNBOUNDED
            break
        # near the end round-off in the Newton step caps the primal accuracy; stop when the
        # residual has grown well past the best one instead of wandering off
        if rel_gap < 1e3 * gap_tol and pinf > max(100.0 * best_pinf, feas_tol):
            status = _STALLED
            break

        _schur(Linv_Z, L_U, Fh, V, term_ptr, term_a, term_b, term_c, M)
        diag_max = 0.0
        for i in range(ny):
            if slack[i] > 0.0:
                M[i, i] += w[i] / y[i]
            if M[i, i] > diag_max:
                diag_max = M[i, i]
        # a tiny shift guards against (nearly) dependent rows, e.g. repeated terms or the RLT
        # rows of one pair, whose sum is a multiple of e e'; raised only if the factorisation fails
        factored = False
        shift = 1e-14 * diag_max
        for _attempt in range(5):
            for i in range(ny):
                M[i, i] += shift
            if _cholesky(M, LM):
                factored = True
                break
            shift *= 99.0
        if not factored:
            status = _FAILED_SCHUR
            break
        fx2 = 1.0
        if use_s:
            _chol_solve(LM, fs, x2)
            fx2 = np.sum(fs * x2)

        ds = 0.0
        sigma = 0.0
        ap = 0.0
        ad = 0.0
        # once a full dual step was taken Rd is round-off only: drop its (costly) terms
        dual_feasible = math.sqrt(np.sum(Rd * Rd)) <= 1e-14 * (1.0 + normC)
        ZiRdU = np.zeros((m, m)) if dual_feasible else Zi @ Rd @ U
        AZiRdU = np.zeros(ny)
        if not dual_feasible:
            _apply_A(ZiRdU, Fflat, V, term_ptr, term_a, term_b, term_c, AZiRdU)
        for phase in range(2):
            # Gm = target Z^{-1} - U - Z^{-1} Rd U - Z^{-1} (dZa dUa); A(U) is known already
            if phase == 0:
                Gm = -U - ZiRdU
                cw = -w * y
                rhs = rp + AU + AZiRdU
            else:
                target = sigma * mu
                extra = Zi @ (target * np.eye(m) - dZa @ dUa)
                Gm = extra - U - ZiRdU
                cw = target - w * y - dwa * dya
                _apply_A(extra, Fflat, V, term_ptr, term_a, term_b, term_c, AG)
                rhs = rp + AU + AZiRdU - AG
            for i in range(ny):
                if slack[i] > 0.0:
                    rhs[i] += cw[i] / y[i]
            ds = _solve_bordered(LM, fs, x2, fx2, use_s, M, rhs, rs, dy, x1, res)
            _apply_At(dy, Fflat, V, term_ptr, term_a, term_b, term_c, AtD)
            dZ[:, :] = Rd - AtD
            T1 = Gm + Zi @ AtD @ U
            dU[:, :] = 0.5 * (T1 + T1.T)
            for i in range(ny):
                if slack[i] > 0.0:
                    dw[i] = (cw[i] - w[i] * dy[i]) / y[i]
                else:
                    dw[i] = 0.0
            if phase == 1 and rel_gap < 1e-4:
                # Round-off in Z^{-1} (huge near the end) makes A(dU) drift from what the Schur
                # system promised, which would stall the primal residual near 1e-8: refine the
                # Newton step once against the residual of its primal equation (late iterations only:
                # before that the error is far below the residual itself).
                _apply_A(dU, Fflat, V, term_ptr, term_a, term_b, term_c, AdU)
                mismatch = 0.0
                for i in range(ny):
                    res[i] = rp[i] - AdU[i] + slack[i] * dw[i] - fs[i] * ds
                    mismatch += res[i] * res[i]
                if mismatch > 0.0:
                    rhs[:] = res
                    dds = _solve_bordered(LM, fs, x2, fx2, use_s, M, rhs, 0.0, ddy, x1, res)
                    _apply_At(ddy, Fflat, V, term_ptr, term_a, term_b, term_c, AtD)
                    T1 = Zi @ AtD @ U
                    for p in range(m):
                        for q in range(m):
                            dU[p, q] += 0.5 * (T1[p, q] + T1[q, p])
                            dZ[p, q] -= AtD[p, q]
                    for i in range(ny):
                        dy[i] += ddy[i]
                        if slack[i] > 0.0:
                            dw[i] -= w[i] * ddy[i] / y[i]
                    ds += dds
            ap = min(_max_step_psd(Linv_U, dU, full_step), _max_step_vec(w, dw, slack))
            ad = min(_max_step_psd(Linv_Z, dZ, full_step), _max_step_vec(y, dy, slack))
            if phase == 0:
                apa = min(1.0, ap)
                ada = min(1.0, ad)
                gap_a = (np.sum((U + apa * dU) * (Z + ada * dZ))
                         + np.sum(slack * (w + apa * dw) * (y + ada * dy)))
                ratio = max(gap_a / (m + n_slack), 0.0) / mu
                sigma = ratio * ratio * ratio
                dUa[:, :] = dU
                dZa[:, :] = dZ
                dwa[:] = dw
                dya[:] = dy
        ap = min(1.0, step_fraction * ap)
        ad = min(1.0, step_fraction * ad)
        U = U + ap * dU
        U = 0.5 * (U + U.T)
        w = w + ap * dw
        s = s + ap * ds
        y = y + ad * dy
        Z = Z + ad * dZ
        Z = 0.5 * (Z + Z.T)
        if ap < 1e-10 and ad < 1e-10:
            status = _STALLED
            break
    if status == _STALLED or status == _MAX_ITER or status == _FAILED_SCHUR or status == _FAILED:
        if best_merit <= 1.0:
            status = _CONVERGED
        elif status == _FAILED and best_it > 0:
            status = _STALLED  # a factorisation failed late: the best iterate is still usable
    return status, it, best_it, best_U, best_y, best_s, info


def _check_options(tol, feas_tol, max_iter) -> None:
    for name, value in (("tol", tol), ("feas_tol", feas_tol)):
        if not (isinstance(value, float | int) and 0.0 < value < 1.0):
            raise SettingsError(f"{name}: expected a number in (0, 1), got {value!r}")
    if not (isinstance(max_iter, int) and max_iter > 0):
        raise SettingsError(f"max_iter: expected a positive integer, got {max_iter!r}")


def solve(data: SDPData, *, tol: float = 1e-9, feas_tol: float = 1e-8, max_iter: int = 60) -> SDPSolution:
    """Solve the relaxation (14) by the dense HKM predictor-corrector method (see module docstring).

    Parameters
    ----------
    data
        From :func:`afdmpc.solvers.sdp.relax`.
    tol
        Relative gap ``|pobj - dobj| / (1 + |pobj| + |dobj|)`` at which to stop.
    feas_tol
        Relative primal and dual residuals at which to stop.
    max_iter
        Iteration limit.

    Returns
    -------
    SDPSolution
        Never raises on numerical trouble.  The first call compiles the kernel (cached on disk).
    """
    _check_options(tol, feas_tol, max_iter)
    start = time.perf_counter()
    lay = layout(data)
    trace_scale = 1.0
    if math.isfinite(data.trace_bound):
        trace_scale = max(1.0, data.trace_bound / lay.m)
    with np.errstate(all="ignore"):
        status, iterations, best_iteration, U, y, s, info = _ipm(
            lay.C, lay.F, lay.Fh, lay.F_rhs, lay.F_s, lay.V, lay.term_ptr, lay.term_a, lay.term_b,
            lay.term_c, lay.low_rhs, lay.low_slack, lay.use_s, float(tol), float(feas_tol), int(max_iter),
            float(trace_scale))
    elapsed = 1e3 * (time.perf_counter() - start)
    if status == _INFEASIBLE:
        return failed_solution(SDPStatus.INFEASIBLE, "fast", "Farkas certificate of primal infeasibility",
                               iterations, elapsed)
    if status == _UNBOUNDED:
        return failed_solution(SDPStatus.UNBOUNDED, "fast", "U diverges: the rows do not bound u",
                               iterations, elapsed)
    if status in (_FAILED, _FAILED_SCHUR) or not (np.all(np.isfinite(U)) and np.all(np.isfinite(y))):
        which = "the Schur complement" if status == _FAILED_SCHUR else "U or Z"
        return failed_solution(SDPStatus.FAILED, "fast", f"factorisation of {which} failed",
                               iterations, elapsed)
    K, J = lay.K, lay.J
    nf = lay.n_full
    # y = [mu (K), eta (L), lam, nu (J; rows -h h'), zeta (R)]
    cert = certify_dual(data, y[nf], y[:K], y[nf + 1:nf + 1 + J], y[K:nf], y[nf + 1 + J:])
    if status == _CONVERGED:
        sdp_status, message = SDPStatus.OPTIMAL, ""
    elif status == _MAX_ITER:
        sdp_status, message = SDPStatus.MAX_ITERATIONS, f"no convergence in {max_iter} iterations"
    else:
        sdp_status, message = SDPStatus.INACCURATE, "steps stalled before the tolerance"
    del best_iteration, info
    return finish_solution(data, U, s, cert, sdp_status, iterations,
                           1e3 * (time.perf_counter() - start), "fast", message=message)
