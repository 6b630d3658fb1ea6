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
short dot products are vectorised (reassociation allowed, IEEE NaN/inf semantics kept), so an
iteration at the paper's size (m = 11, 10 terms, 10 bounds) costs about 20 microseconds on a
2-core machine, and a solve 14 iterations (median).

Constraint generation (``constraint_generation``, on by default when there are many full rows,
e.g. the 120 terms of a bank of four models with ``T_b = 20``):
at the optimum only a few of the ``K`` epigraph rows ``s <= tr(T_k U)`` (and of the separation
rows) are active.  The solver starts from a working set (the rows that are smallest at the
rank-one matrix of a cheap guess, the clipped minimiser of ``J``), solves that smaller SDP,
checks every row at its solution and adds the violated ones, until none is violated.  A
subproblem's optimum that is feasible for the full problem is optimal for it, and the
subproblem's multipliers with ``mu_k = 0`` for the omitted rows are dual feasible for the full
problem, so the value and the certified bound are those of the full SDP; the certificate and
the primal residual are always computed against the full data.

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

Small dense matrices: a multi-threaded BLAS only adds synchronisation overhead here (on a busy
2-core machine it made the n = 40 solves many times slower); set ``OPENBLAS_NUM_THREADS=1``.
"""

from __future__ import annotations

import math
import time
from functools import lru_cache

import numpy as np
from numba import njit

from ..errors import SettingsError
from .sdp import (
    RANK_TOLERANCE,
    DualCertificate,
    SDPData,
    SDPSolution,
    SDPStatus,
    assemble_solution,
    failed_solution,
)

__all__ = ["solve", "warm_up", "FastLayout", "layout", "CG_MIN_ROWS"]

# status codes of the compiled kernel
_CONVERGED, _MAX_ITER, _INFEASIBLE, _UNBOUNDED, _STALLED, _FAILED, _FAILED_SCHUR = 0, 1, 2, 3, 4, 5, 6

# constraint generation is used by default when there are more full rows (terms + separation
# constraints) than this and than n + 1: below it one solve of the whole SDP is cheaper than the
# two or three solves of a part (measured: 0.37 against 0.42 ms at the paper's K = 10, n = 10)
CG_MIN_ROWS = 24
_CG_MAX_ROUNDS = 20
_CG_INITIAL = 0.25
_CG_PER_ROUND = 0.25
_EPS = float(np.finfo(float).eps)
_NO_DIRECTION = np.zeros(0)
# step lengths are bracketed by Cholesky tests of X + a dX to these relative widths (lower end)
_STEP_REL = 3e-3
_PREDICTOR_STEP_REL = 0.1
# Reassociation lets LLVM vectorise the many short dot products (without it each is a chain of
# dependent additions); NaN and infinity keep their IEEE meaning (no "nnan"/"ninf" flags), and
# the error bounds of the Cholesky and Householder steps do not depend on the summation order.
_REASSOCIATE = {"reassoc", "contract"}


@lru_cache(maxsize=64)
def _low_rank_rows(J: int, rlt: bytes, R: int) -> tuple[np.ndarray, ...]:
    """Term lists of the low-rank rows (``U_nn = 1``, the bounds, the RLT rows); they depend on
    the number of bounds and the RLT index/sign table only, so they are built once per shape."""
    table = np.frombuffer(rlt, dtype=float).reshape(R, 4) if R else np.zeros((0, 4))
    ta, tb, tc, ptr = [0], [0], [1.0], [0, 1]
    for j in range(J):
        ta.append(j + 1)
        tb.append(j + 1)
        tc.append(-1.0)
        ptr.append(len(ta))
    for r in range(R):
        ia, ib = int(table[r, 0]) + 1, int(table[r, 1]) + 1
        sa, sb = float(table[r, 2]), float(table[r, 3])
        # (e - sa h_a)'U(e - sb h_b) = ee' - sb e h_b' - sa h_a e' + sa sb h_a h_b'
        for a, b, c in ((0, 0, 1.0), (0, ib, -sb), (0, ia, -sa), (ia, ib, sa * sb)):
            ta.append(a)
            tb.append(b)
            tc.append(c)
        ptr.append(len(ta))
    out = (np.array(ptr, dtype=np.int64), np.array(ta, dtype=np.int64), np.array(tb, dtype=np.int64),
           np.array(tc, dtype=float), np.concatenate([[1.0], -np.ones(J), np.zeros(R)]),
           np.concatenate([[0.0], np.ones(J + R)]))
    for arr in out:
        arr.setflags(write=False)
    return out


class FastLayout:
    """The SDP rearranged for the kernels (built once per :class:`SDPData`, cached on it)."""

    def __init__(self, data: SDPData) -> None:
        m, K, J, L, R = data.size, data.K, data.J, data.L, data.R
        self.m = m
        self.C = data.C
        self.T = data.T
        self.S = data.S
        self.S_rhs = data.S_rhs
        self.h = data.h
        e = np.zeros((1, m))
        e[0, -1] = 1.0
        self.V = np.ascontiguousarray(np.vstack([e, data.h]))
        if R:
            self.rlt_left, self.rlt_right = data.rlt_vectors
            table = np.hstack([data.rlt_index.astype(float), data.rlt_sign]).tobytes()
        else:
            self.rlt_left = self.rlt_right = np.zeros((0, m))
            table = b""
        (self.term_ptr, self.term_a, self.term_b, self.term_c, self.low_rhs,
         self.low_slack) = _low_rank_rows(J, table, R)
        self.use_s = K > 0
        self.n_full = K + L
        self.n_low = 1 + J + R
        self.K, self.J, self.L, self.R = K, J, L, R

    def full_rows(self, t_index: np.ndarray | None = None,
                  s_index: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(F, rhs, f)`` of the full rows: the terms ``t_index`` then the separation rows
        ``s_index`` (all when None)."""
        T = self.T if t_index is None else self.T[t_index]
        S = self.S if s_index is None else self.S[s_index]
        kw, lw = T.shape[0], S.shape[0]
        if lw == 0:
            F = np.ascontiguousarray(T)
        elif kw == 0:
            F = np.ascontiguousarray(S)
        else:
            F = np.concatenate([T, S], axis=0)
        rhs = np.zeros(kw + lw)
        rhs[kw:] = self.S_rhs if s_index is None else self.S_rhs[s_index]
        f = np.zeros(kw + lw)
        f[:kw] = -1.0
        return F, rhs, f


def layout(data: SDPData) -> FastLayout:
    """The cached :class:`FastLayout` of ``data``."""
    cached = data._cache.get("fast_layout")
    if cached is None:
        cached = FastLayout(data)
        data._cache["fast_layout"] = cached
    return cached


# -- small dense kernels ---------------------------------------------------------------------
@njit(cache=True, fastmath=_REASSOCIATE)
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


@njit(cache=True, fastmath=_REASSOCIATE)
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


@njit(cache=True, fastmath=_REASSOCIATE)
def _chol_solve(Lf, Lt, b, out):
    """Solve ``Lf Lf' x = b``; ``Lt`` is ``Lf'`` (rows for the backward pass, contiguous)."""
    n = Lf.shape[0]
    for i in range(n):
        v = b[i]
        for k in range(i):
            v -= Lf[i, k] * out[k]
        out[i] = v / Lf[i, i]
    for i in range(n - 1, -1, -1):
        v = out[i]
        for k in range(i + 1, n):
            v -= Lt[i, k] * out[k]
        out[i] = v / Lt[i, i]


@njit(cache=True, fastmath=_REASSOCIATE)
def _tridiagonalise(A, d, e, v, w):
    """Householder reduction of the symmetric A to tridiagonal (d, e), from (and overwriting)
    its lower triangle; v, w are work vectors."""
    n = A.shape[0]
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
        for i in range(k + 1, n):
            v[i] = A[i, k]
        v[k + 1] -= alpha
        vv = 0.0
        for i in range(k + 1, n):
            vv += v[i] * v[i]
        e[k] = alpha
        if vv == 0.0:
            continue
        beta = 2.0 / vv
        # w = beta A v from the lower triangle, then w -= (beta v'w / 2) v
        for i in range(k + 1, n):
            w[i] = 0.0
        for i in range(k + 1, n):
            acc = A[i, i] * v[i]
            vi = v[i]
            for j in range(k + 1, i):
                acc += A[i, j] * v[j]
                w[j] += A[i, j] * vi
            w[i] += acc
        vw = 0.0
        for i in range(k + 1, n):
            w[i] *= beta
            vw += v[i] * w[i]
        half = 0.5 * beta * vw
        for i in range(k + 1, n):
            w[i] -= half * v[i]
        for i in range(k + 1, n):
            vi = v[i]
            wi = w[i]
            for j in range(k + 1, i + 1):
                A[i, j] -= vi * w[j] + wi * v[j]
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
def _gershgorin(d, e):
    n = d.shape[0]
    lo = np.inf
    hi = -np.inf
    for i in range(n):
        r = 0.0
        if i > 0:
            r += abs(e[i - 1])
        if i < n - 1:
            r += abs(e[i])
        lo = min(lo, d[i] - r)
        hi = max(hi, d[i] + r)
    return lo, hi


@njit(cache=True, fastmath=_REASSOCIATE)
def _max_step_chol(X, dX, full, rel, trial, factor):
    """A lower estimate of the largest a <= full with X + a dX > 0, by Cholesky tests only:
    ``full`` if that is positive definite, else halving until a positive definite point is
    found, then bisection until the bracket is ``rel`` of its upper end."""
    n = X.shape[0]
    lo = 0.0
    hi = full
    a = full
    for _ in range(200):
        for i in range(n):
            for j in range(n):
                trial[i, j] = X[i, j] + a * dX[i, j]
        if _cholesky(trial, factor):
            if a == full:
                return full
            lo = a
        else:
            hi = a
        if lo > 0.0 and hi - lo <= rel * hi:
            break
        a = 0.5 * (lo + hi) if lo > 0.0 else 0.5 * hi
        if hi < 1e-300:
            break
    return lo


@njit(cache=True)
def _max_step_vec(x, dx, mask):
    best = np.inf
    for i in range(x.shape[0]):
        if mask[i] > 0.0 and dx[i] < 0.0:
            a = -x[i] / dx[i]
            if a < best:
                best = a
    return best


@njit(cache=True, fastmath=_REASSOCIATE)
def _low_values(G, nf, term_ptr, term_a, term_b, term_c, out):
    """out[nf + r] = sum_t c_t sym(G)[a_t, b_t] for the low-rank rows, G = V X V'."""
    for r in range(term_ptr.shape[0] - 1):
        v = 0.0
        for t in range(term_ptr[r], term_ptr[r + 1]):
            a = term_a[t]
            b = term_b[t]
            v += term_c[t] * 0.5 * (G[a, b] + G[b, a])
        out[nf + r] = v


@njit(cache=True, fastmath=_REASSOCIATE)
def _apply_A(X, Fflat, V, term_ptr, term_a, term_b, term_c, diag_only, VX, VXV, out):
    """out_i = <A_i, sym(X)> for the full rows (``Fflat`` (nf, m*m)) then the low-rank rows.

    ``diag_only``: every low-rank row is one term ``c v_a v_a'`` (no RLT rows), whose value is
    the quadratic form ``c v_a' X v_a`` (one product ``V X`` instead of the Gram matrix)."""
    m = X.shape[0]
    nf = Fflat.shape[0]
    if nf > 0:
        np.dot(Fflat, X.reshape(m * m), out[:nf])
    np.dot(V, X, VX)
    if diag_only:
        for r in range(term_ptr.shape[0] - 1):
            t = term_ptr[r]
            a = term_a[t]
            acc = 0.0
            for p in range(m):
                acc += VX[a, p] * V[a, p]
            out[nf + r] = term_c[t] * acc
    else:
        np.dot(VX, V.T, VXV)
        _low_values(VXV, nf, term_ptr, term_a, term_b, term_c, out)


@njit(cache=True, fastmath=_REASSOCIATE)
def _apply_At(yv, Fflat, V, term_ptr, term_a, term_b, term_c, diag_only, Ysm, YV, VtYV, out):
    """out = sum_i y_i A_i (symmetric)."""
    m = out.shape[0]
    nf = Fflat.shape[0]
    nv = V.shape[0]
    flat = out.reshape(m * m)
    if nf > 0:
        np.dot(yv[:nf], Fflat, flat)
    else:
        flat[:] = 0.0
    if diag_only:
        # sum_r y_r c_r v_a v_a' = V' diag(coef) V
        for a in range(nv):
            Ysm[0, a] = 0.0
        for r in range(term_ptr.shape[0] - 1):
            t = term_ptr[r]
            Ysm[0, term_a[t]] += yv[nf + r] * term_c[t]
        for a in range(nv):
            c = Ysm[0, a]
            for p in range(m):
                YV[a, p] = c * V[a, p]
    else:
        Ysm[:, :] = 0.0
        for r in range(term_ptr.shape[0] - 1):
            yr = yv[nf + r]
            for t in range(term_ptr[r], term_ptr[r + 1]):
                a = term_a[t]
                b = term_b[t]
                c = 0.5 * yr * term_c[t]
                Ysm[a, b] += c
                Ysm[b, a] += c
        np.dot(Ysm, V, YV)
    np.dot(V.T, YV, VtYV)
    for p in range(m):
        for q in range(m):
            out[p, q] += VtYV[p, q]


@njit(cache=True, fastmath=_REASSOCIATE)
def _schur(Li_Z, L_U, Fh, Fv, Pu, Qz, Pz, WU, term_ptr, term_a, term_b, term_c, diag_only,
           B1, B2, Gt, Mff, FQ, colsum, M):
    """M_ij = tr(A_i Z^{-1} A_j U) with Z^{-1} = Li_Z' Li_Z and U = L_U L_U'.

    Full rows: ``G_k' = L_U' F_k Li_Z'`` for all k by two products over the stacked ``F_k``
    (``Fh`` side by side, ``Fv`` on top of each other), then ``M_ik = <G_i, G_k>``.  Mixed:
    ``tr(F_k Z^{-1} sym(v_a v_b') U) = sym((U v_b)' F_k (Z^{-1} v_a))`` with ``Pu = U V'``,
    ``Qz = Z^{-1} V'`` and ``FQ`` the stacked ``F_k Qz``.  Low-rank: from the Gram matrices
    ``Pz = V Z^{-1} V'`` and ``WU = V U V'``.  ``diag_only``: one term ``c v_a v_a'`` per row.
    """
    m = L_U.shape[0]
    nf = Fv.shape[0] // m
    nl = term_ptr.shape[0] - 1
    nv = Pu.shape[1]
    if nf > 0:
        np.dot(L_U.T, Fh, B1)  # block k (columns): L_U' F_k
        for k in range(nf):
            for p in range(m):
                for q in range(m):
                    B2[k * m + p, q] = B1[p, k * m + q]
        np.dot(B2, Li_Z.T, Gt)  # block k (rows): G_k', contiguous: row k of Gflat is vec(G_k')
        Gflat = Gt.reshape(nf, m * m)
        np.dot(Gflat, Gflat.T, Mff)
        for i in range(nf):
            for k in range(nf):
                M[i, k] = Mff[i, k]
        np.dot(Fv, Qz, FQ)  # block k (rows): F_k Z^{-1} V'
        for k in range(nf):
            base = k * m
            if diag_only:
                # colsum_a = (U v_a)' F_k (Z^{-1} v_a), by rows of Pu and FQ (contiguous)
                for a in range(nv):
                    colsum[a] = 0.0
                for p in range(m):
                    for a in range(nv):
                        colsum[a] += Pu[p, a] * FQ[base + p, a]
                for r in range(nl):
                    t = term_ptr[r]
                    v = term_c[t] * colsum[term_a[t]]
                    M[nf + r, k] = v
                    M[k, nf + r] = v
                continue
            for r in range(nl):
                v = 0.0
                for t in range(term_ptr[r], term_ptr[r + 1]):
                    a = term_a[t]
                    b = term_b[t]
                    acc = 0.0
                    for p in range(m):
                        acc += Pu[p, b] * FQ[base + p, a]
                    if a != b:
                        acc2 = 0.0
                        for p in range(m):
                            acc2 += Pu[p, a] * FQ[base + p, b]
                        acc = 0.5 * (acc + acc2)
                    v += term_c[t] * acc
                M[nf + r, k] = v
                M[k, nf + r] = v
    if diag_only:
        # tr(c v_a v_a' Z^{-1} c' v_g v_g' U) = c c' Pz[a, g] WU[g, a]
        for r in range(nl):
            tr_ = term_ptr[r]
            a = term_a[tr_]
            cr = term_c[tr_]
            for q in range(r, nl):
                tq = term_ptr[q]
                g = term_a[tq]
                v = cr * term_c[tq] * Pz[a, g] * WU[g, a]
                M[nf + r, nf + q] = v
                M[nf + q, nf + r] = v
        return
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
                    v += ct * term_c[t2] * 0.25 * (Pz[be, ga] * WU[de, al] + Pz[be, de] * WU[ga, al]
                                                  + Pz[al, ga] * WU[de, be] + Pz[al, de] * WU[ga, be])
            M[nf + r, nf + q] = v
            M[nf + q, nf + r] = v


@njit(cache=True, fastmath=_REASSOCIATE)
def _solve_bordered(LM, LMt, fs, x2, fx2, use_s, M, rhs, rs, dy, x1, res, refine):
    """Solve [M f; f' 0][dy; ds] = [rhs; rs] from the Cholesky factor LM of M (``refine``: one
    step of iterative refinement against the shifted M that was factorised)."""
    ny = rhs.shape[0]
    _chol_solve(LM, LMt, rhs, x1)
    if refine:
        for i in range(ny):
            acc = rhs[i]
            for j in range(ny):
                acc -= M[i, j] * x1[j]
            res[i] = acc
        _chol_solve(LM, LMt, res, dy)
        for i in range(ny):
            x1[i] += dy[i]
    ds = 0.0
    if use_s:
        acc = 0.0
        for i in range(ny):
            acc += fs[i] * x1[i]
        ds = (acc - rs) / fx2
        for i in range(ny):
            dy[i] = x1[i] - ds * x2[i]
    else:
        for i in range(ny):
            dy[i] = x1[i]
    return ds


@njit(cache=True, fastmath=_REASSOCIATE)
def _sym_step(Zi, AtD, U, base, tmp, T1, out, accumulate):
    """out = sym(base + Zi AtD U), or out += sym(Zi AtD U) when ``accumulate``."""
    m = U.shape[0]
    np.dot(Zi, AtD, tmp)
    np.dot(tmp, U, T1)
    if accumulate:
        for p in range(m):
            for q in range(m):
                out[p, q] += 0.5 * (T1[p, q] + T1[q, p])
    else:
        for p in range(m):
            for q in range(m):
                out[p, q] = 0.5 * (base[p, q] + base[q, p] + T1[p, q] + T1[q, p])


@njit(cache=True, fastmath=_REASSOCIATE)
def _ipm(C, F, F_rhs, F_s, V, term_ptr, term_a, term_b, term_c, low_rhs, low_slack, use_s,
         gap_tol, feas_tol, max_iter, trace_scale):
    """Infeasible-start HKM predictor-corrector; returns the best iterate seen (see module doc)."""
    m = C.shape[0]
    nf = F.shape[0]
    nv = V.shape[0]
    Fflat = F.reshape(nf, m * m)
    Fv = F.reshape(nf * m, m)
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

    # -- work arrays, allocated once ------------------------------------------------------
    U = np.eye(m) * trace_scale  # infeasible start: U, Z multiples of I; w, y positive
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
    Li_Z = np.zeros((m, m))
    Zi = np.empty((m, m))
    Rd = np.empty((m, m))
    AtY = np.empty((m, m))
    AtD = np.empty((m, m))
    ZiRdU = np.zeros((m, m))
    Gm = np.empty((m, m))
    extra = np.empty((m, m))
    tmp = np.empty((m, m))
    T1 = np.empty((m, m))
    dU = np.empty((m, m))
    dZ = np.empty((m, m))
    dUa = np.zeros((m, m))
    dZa = np.zeros((m, m))
    VtYV = np.empty((m, m))
    sw_trial = np.empty((m, m))
    sw_factor = np.empty((m, m))
    Pu = np.empty((m, nv))
    Qz = np.empty((m, nv))
    WU = np.empty((nv, nv))
    Pz = np.empty((nv, nv))
    VXV = np.empty((nv, nv))
    Ysm = np.empty((nv, nv))
    YV = np.empty((nv, m))
    Fh = np.empty((m, nf * m))  # the F_k side by side
    for k in range(nf):
        for p in range(m):
            for q in range(m):
                Fh[p, k * m + q] = F[k, p, q]
    B1 = np.empty((m, nf * m))
    B2 = np.empty((nf * m, m))
    Gt = np.empty((nf * m, m))
    Mff = np.empty((nf, nf))
    colsum = np.empty(nv)
    VX = np.empty((nv, m))
    diag_only = True
    for r in range(nl):
        if term_ptr[r + 1] - term_ptr[r] != 1 or term_a[term_ptr[r]] != term_b[term_ptr[r]]:
            diag_only = False
    FQ = np.empty((nf * m, nv))
    M = np.zeros((ny, ny))
    LM = np.zeros((ny, ny))
    LMt = np.zeros((ny, ny))
    AU = np.empty(ny)
    rp = np.empty(ny)
    AG = np.empty(ny)
    AdU = np.empty(ny)
    AZiRdU = np.zeros(ny)
    rhs = np.empty(ny)
    cw = np.empty(ny)
    ddy = np.empty(ny)
    x1 = np.empty(ny)
    x2 = np.zeros(ny)
    res = np.empty(ny)
    dy = np.empty(ny)
    dw = np.empty(ny)
    dwa = np.zeros(ny)
    dya = np.zeros(ny)
    step_fraction = 0.98
    full_step = 1.0 / step_fraction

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
        _lower_inverse(L_Z, Li_Z)
        np.dot(Li_Z.T, Li_Z, Zi)

        # residuals; A(U) from the Gram matrix V U V' (kept for the Schur complement)
        if nf > 0:
            np.dot(Fflat, U.reshape(m * m), AU[:nf])
        np.dot(U, V.T, Pu)
        np.dot(V, Pu, WU)
        _low_values(WU, nf, term_ptr, term_a, term_b, term_c, AU)
        _apply_At(y, Fflat, V, term_ptr, term_a, term_b, term_c, diag_only, Ysm, YV, VtYV, AtY)
        sum_fy = 0.0
        dobj = 0.0
        wy = 0.0
        pinf2 = 0.0
        for i in range(ny):
            rp[i] = b[i] - AU[i] + slack[i] * w[i] - fs[i] * s
            pinf2 += rp[i] * rp[i]
            sum_fy += fs[i] * y[i]
            dobj += b[i] * y[i]
            wy += slack[i] * w[i] * y[i]
        rd2 = 0.0
        pobj = c_s * s
        uz = 0.0
        for p in range(m):
            for q in range(m):
                rd = C[p, q] - AtY[p, q] - Z[p, q]
                Rd[p, q] = rd
                rd2 += rd * rd
                pobj += C[p, q] * U[p, q]
                uz += U[p, q] * Z[p, q]
        rs = c_s - sum_fy if use_s else 0.0
        mu = (uz + wy) / (m + n_slack)
        rel_gap = abs(pobj - dobj) / (1.0 + abs(pobj) + abs(dobj))
        pinf = math.sqrt(pinf2) / (1.0 + normb)
        norm_rd = math.sqrt(rd2)
        dinf = (norm_rd + abs(rs)) / (1.0 + normC)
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
            if lo > -1e-8 * (1.0 + normC / dobj) and abs(sum_fy) / dobj < 1e-6:
                status = _INFEASIBLE
                break
        trace_U = 0.0
        for p in range(m):
            trace_U += U[p, p]
        if trace_U > 1e10 * trace_scale:
            status = _UNBOUNDED
            break
        # near the end round-off in the Newton step caps the primal accuracy; stop when the
        # residual has grown well past the best one instead of wandering off
        if rel_gap < 1e3 * gap_tol and pinf > max(100.0 * best_pinf, feas_tol):
            status = _STALLED
            break

        np.dot(Zi, V.T, Qz)
        np.dot(V, Qz, Pz)
        _schur(Li_Z, L_U, Fh, Fv, Pu, Qz, Pz, WU, term_ptr, term_a, term_b, term_c, diag_only,
               B1, B2, Gt, Mff, FQ, colsum, M)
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
        for i in range(ny):
            for j in range(i + 1):
                LMt[j, i] = LM[i, j]
        fx2 = 1.0
        if use_s:
            _chol_solve(LM, LMt, fs, x2)
            fx2 = 0.0
            for i in range(ny):
                fx2 += fs[i] * x2[i]

        ds = 0.0
        sigma = 0.0
        ap = 0.0
        ad = 0.0
        # once a full dual step was taken Rd is round-off only: drop its (costly) terms
        dual_feasible = norm_rd <= 1e-14 * (1.0 + normC)
        if dual_feasible:
            ZiRdU[:, :] = 0.0
            AZiRdU[:] = 0.0
        else:
            np.dot(Zi, Rd, tmp)
            np.dot(tmp, U, ZiRdU)
            _apply_A(ZiRdU, Fflat, V, term_ptr, term_a, term_b, term_c, diag_only, VX, VXV, AZiRdU)
        for phase in range(2):
            # Gm = target Z^{-1} - U - Z^{-1} Rd U - Z^{-1} (dZa dUa); A(U) is known already
            if phase == 0:
                for p in range(m):
                    for q in range(m):
                        Gm[p, q] = -U[p, q] - ZiRdU[p, q]
                for i in range(ny):
                    cw[i] = -w[i] * y[i]
                    rhs[i] = rp[i] + AU[i] + AZiRdU[i]
            else:
                target = sigma * mu
                np.dot(dZa, dUa, tmp)
                for p in range(m):
                    for q in range(m):
                        tmp[p, q] = -tmp[p, q]
                    tmp[p, p] += target
                np.dot(Zi, tmp, extra)
                for p in range(m):
                    for q in range(m):
                        Gm[p, q] = extra[p, q] - U[p, q] - ZiRdU[p, q]
                _apply_A(extra, Fflat, V, term_ptr, term_a, term_b, term_c, diag_only, VX, VXV, AG)
                for i in range(ny):
                    cw[i] = target - w[i] * y[i] - dwa[i] * dya[i]
                    rhs[i] = rp[i] + AU[i] + AZiRdU[i] - AG[i]
            for i in range(ny):
                if slack[i] > 0.0:
                    rhs[i] += cw[i] / y[i]
            # the predictor only sets the centring: its system is solved without refinement
            ds = _solve_bordered(LM, LMt, fs, x2, fx2, use_s, M, rhs, rs, dy, x1, res, phase == 1)
            _apply_At(dy, Fflat, V, term_ptr, term_a, term_b, term_c, diag_only, Ysm, YV, VtYV, AtD)
            for p in range(m):
                for q in range(m):
                    dZ[p, q] = Rd[p, q] - AtD[p, q]
            _sym_step(Zi, AtD, U, Gm, tmp, T1, dU, False)
            for i in range(ny):
                if slack[i] > 0.0:
                    dw[i] = (cw[i] - w[i] * dy[i]) / y[i]
                else:
                    dw[i] = 0.0
            if phase == 1 and rel_gap < 1e-4:
                # Round-off in Z^{-1} (huge near the end) makes A(dU) drift from what the Schur
                # system promised, which would stall the primal residual near 1e-8: refine the
                # Newton step once against the residual of its primal equation (late iterations
                # only: before that the error is far below the residual itself).
                _apply_A(dU, Fflat, V, term_ptr, term_a, term_b, term_c, diag_only, VX, VXV, AdU)
                mismatch = 0.0
                for i in range(ny):
                    res[i] = rp[i] - AdU[i] + slack[i] * dw[i] - fs[i] * ds
                    mismatch += res[i] * res[i]
                if mismatch > 0.0:
                    rhs[:] = res
                    dds = _solve_bordered(LM, LMt, fs, x2, fx2, use_s, M, rhs, 0.0, ddy, x1, res, True)
                    _apply_At(ddy, Fflat, V, term_ptr, term_a, term_b, term_c, diag_only, Ysm, YV, VtYV, AtD)
                    _sym_step(Zi, AtD, U, Gm, tmp, T1, dU, True)
                    for p in range(m):
                        for q in range(m):
                            dZ[p, q] -= AtD[p, q]
                    for i in range(ny):
                        dy[i] += ddy[i]
                        if slack[i] > 0.0:
                            dw[i] -= w[i] * ddy[i] / y[i]
                    ds += dds
            # the predictor's steps only set the centring parameter: a coarse bracket will do
            rel = _PREDICTOR_STEP_REL if phase == 0 else _STEP_REL
            ap = min(_max_step_chol(U, dU, full_step, rel, sw_trial, sw_factor), _max_step_vec(w, dw, slack))
            ad = min(_max_step_chol(Z, dZ, full_step, rel, sw_trial, sw_factor), _max_step_vec(y, dy, slack))
            if phase == 0:
                apa = min(1.0, ap)
                ada = min(1.0, ad)
                gap_a = 0.0
                for p in range(m):
                    for q in range(m):
                        gap_a += (U[p, q] + apa * dU[p, q]) * (Z[p, q] + ada * dZ[p, q])
                for i in range(ny):
                    gap_a += slack[i] * (w[i] + apa * dw[i]) * (y[i] + ada * dy[i])
                ratio = max(gap_a / (m + n_slack), 0.0) / mu
                sigma = ratio * ratio * ratio
                dUa[:, :] = dU
                dZa[:, :] = dZ
                dwa[:] = dw
                dya[:] = dy
        ap = min(1.0, step_fraction * ap)
        ad = min(1.0, step_fraction * ad)
        for p in range(m):
            for q in range(p + 1):
                u_new = U[p, q] + ap * 0.5 * (dU[p, q] + dU[q, p])
                U[p, q] = u_new
                U[q, p] = u_new
                z_new = Z[p, q] + ad * 0.5 * (dZ[p, q] + dZ[q, p])
                Z[p, q] = z_new
                Z[q, p] = z_new
        for i in range(ny):
            w[i] += ap * dw[i]
            y[i] += ad * dy[i]
        s = s + ap * ds
        if ap < 1e-10 and ad < 1e-10:
            status = _STALLED
            break
    if status == _STALLED or status == _MAX_ITER or status == _FAILED_SCHUR or status == _FAILED:
        if best_merit <= 1.0:
            status = _CONVERGED
        elif status == _FAILED and best_it > 0:
            status = _STALLED  # a factorisation failed late: the best iterate is still usable
    return status, it, best_it, best_U, best_y, best_s, info


# -- compiled post-processing: the certificate and the checks against the FULL data ----------
@njit(cache=True)
def _smallest_eigenvalue(d, e, lo, hi):
    """Lower end of a bracket of ``lambda_min`` of the tridiagonal (d, e) inside ``[lo, hi]``
    (``count_below(lo) == 0 < count_below(hi)``), bisected to a few ulps of the spectral radius."""
    tol = 4.0 * _EPS * max(abs(lo), abs(hi)) + 1e-300
    for _ in range(200):
        if hi - lo <= tol:
            break
        mid = 0.5 * (lo + hi)
        if _count_below(d, e, mid) >= 1:
            hi = mid
        else:
            lo = mid
    return lo


@njit(cache=True)
def _padded_gershgorin(d, e):
    lo, hi = _gershgorin(d, e)
    pad = 1e-12 * max(abs(lo), abs(hi)) + 1e-300
    return lo - pad, hi + pad


@njit(cache=True, fastmath=_REASSOCIATE)
def _certify(C, T, S, S_rhs, h, rl, rr, lam, mu, nu, eta, zeta, dir_nu, dir_lam, dir_min_eig,
             mu_out, nu_out, eta_out, zeta_out):
    """:func:`.sdp.certify_dual` compiled: the same projection, check and repair (see there).

    ``Z`` is formed from the full data; ``lambda_min(Z) >= margin`` is decided by one Sturm count
    at ``margin`` on the Householder tridiagonal form (backward stable like ``eigvalsh``), and
    ``lambda_min`` is bisected only when a repair is needed.  ``dir_min_eig <= 0``: no repair.
    Returns ``(certified, bound, lam, correction)``; the multipliers go to the ``*_out`` arrays.
    """
    m = C.shape[0]
    K = T.shape[0]
    finite = math.isfinite(lam)
    for arr in (mu, nu, eta, zeta):
        for i in range(arr.shape[0]):
            if not math.isfinite(arr[i]):
                finite = False
    total = 0.0
    for k in range(K):
        mu_out[k] = mu[k] if mu[k] > 0.0 else 0.0
        total += mu_out[k]
    for j in range(nu.shape[0]):
        nu_out[j] = nu[j] if nu[j] > 0.0 else 0.0
    for l in range(eta.shape[0]):
        eta_out[l] = eta[l] if eta[l] > 0.0 else 0.0
    for r in range(zeta.shape[0]):
        zeta_out[r] = zeta[r] if zeta[r] > 0.0 else 0.0
    if not finite or (K > 0 and not (total > 0.0 and math.isfinite(total))):
        return False, np.nan, lam, 0.0
    if K > 0:
        for k in range(K):
            mu_out[k] /= total
    Z = np.empty((m, m))
    d = np.empty(m)
    e = np.zeros(max(m - 1, 1))
    v = np.empty(m)
    p = np.empty(m)
    correction = 0.0
    for _attempt in range(3):
        Z[:, :] = C
        for k in range(K):
            c = mu_out[k]
            if c != 0.0:
                for a in range(m):
                    for b in range(m):
                        Z[a, b] -= c * T[k, a, b]
        for l in range(S.shape[0]):
            c = eta_out[l]
            if c != 0.0:
                for a in range(m):
                    for b in range(m):
                        Z[a, b] -= c * S[l, a, b]
        for j in range(h.shape[0]):
            c = nu_out[j]
            if c != 0.0:
                for a in range(m):
                    ha = c * h[j, a]
                    for b in range(m):
                        Z[a, b] += ha * h[j, b]
        for r in range(rl.shape[0]):
            c = 0.5 * zeta_out[r]
            if c != 0.0:
                for a in range(m):
                    for b in range(m):
                        Z[a, b] -= c * (rl[r, a] * rr[r, b] + rr[r, a] * rl[r, b])
        Z[m - 1, m - 1] -= lam
        norm = 0.0
        for a in range(m):
            for b in range(a):
                x = 0.5 * (Z[a, b] + Z[b, a])
                Z[a, b] = x
                Z[b, a] = x
        for a in range(m):
            for b in range(m):
                norm += Z[a, b] * Z[a, b]
        margin = 16.0 * m * _EPS * (1.0 + math.sqrt(norm))
        _tridiagonalise(Z, d, e, v, p)
        if _count_below(d, e, margin) == 0:
            bound = lam
            for j in range(nu_out.shape[0]):
                bound -= nu_out[j]
            for l in range(eta_out.shape[0]):
                bound += eta_out[l] * S_rhs[l]
            return True, bound, lam, correction
        if not dir_min_eig > 0.0:
            break
        lo, hi = _padded_gershgorin(d, e)
        z_min = _smallest_eigenvalue(d, e, lo, hi)
        if not math.isfinite(z_min):
            break
        step = (2.0 * margin - z_min) / dir_min_eig
        for j in range(nu_out.shape[0]):
            nu_out[j] += step * dir_nu[j]
        lam -= step * dir_lam
        correction += step
    return False, np.nan, lam, correction


@njit(cache=True, fastmath=_REASSOCIATE)
def _row_values(T, S, U, t_values, s_values):
    """``tr(T_k U)`` and ``tr(S_l U)`` of every full row."""
    m = U.shape[0]
    for k in range(T.shape[0]):
        v = 0.0
        for a in range(m):
            for b in range(m):
                v += T[k, a, b] * U[a, b]
        t_values[k] = v
    for l in range(S.shape[0]):
        v = 0.0
        for a in range(m):
            for b in range(m):
                v += S[l, a, b] * U[a, b]
        s_values[l] = v


@njit(cache=True, fastmath=_REASSOCIATE)
def _primal_check(C, T, S, S_rhs, h, rl, rr, U, rank_tol, t_values, s_values):
    """Symmetrise ``U`` in place; return ``(tr(C U), residual, rank)`` and fill the values
    ``tr(T_k U)``, ``tr(S_l U)`` of every row (the residual of :func:`.sdp.relaxation_residual`;
    the rank of :func:`.sdp.numerical_rank`, by Sturm counts)."""
    m = U.shape[0]
    for a in range(m):
        for b in range(a):
            x = 0.5 * (U[a, b] + U[b, a])
            U[a, b] = x
            U[b, a] = x
    trCU = 0.0
    for a in range(m):
        for b in range(m):
            trCU += C[a, b] * U[a, b]
    _row_values(T, S, U, t_values, s_values)
    worst = abs(U[m - 1, m - 1] - 1.0)
    for l in range(S.shape[0]):
        worst = max(worst, S_rhs[l] - s_values[l])
    for j in range(h.shape[0]):
        v = 0.0
        for a in range(m):
            acc = 0.0
            for b in range(m):
                acc += U[a, b] * h[j, b]
            v += h[j, a] * acc
        worst = max(worst, v - 1.0)
    for r in range(rl.shape[0]):
        v = 0.0
        for a in range(m):
            acc = 0.0
            for b in range(m):
                acc += U[a, b] * rr[r, b]
            v += rl[r, a] * acc
        worst = max(worst, -v)
    A = U.copy()
    d = np.empty(m)
    e = np.zeros(max(m - 1, 1))
    _tridiagonalise(A, d, e, np.empty(m), np.empty(m))
    lo, hi = _padded_gershgorin(d, e)
    if _count_below(d, e, 0.0) > 0:  # only a negative eigenvalue adds to the residual
        worst = max(worst, -_smallest_eigenvalue(d, e, lo, 0.0))
    # the largest eigenvalue to a relative 1e-9 is plenty for the rank threshold
    top_lo, top_hi = lo, hi
    for _ in range(200):
        if top_hi - top_lo <= 1e-9 * abs(top_hi):
            break
        mid = 0.5 * (top_lo + top_hi)
        if _count_below(d, e, mid) >= m:
            top_hi = mid
        else:
            top_lo = mid
    rank = 0
    if top_hi > 0.0:
        rank = m - _count_below(d, e, rank_tol * top_hi)
    return trCU, max(worst, 0.0), rank


# -- the driver ----------------------------------------------------------------------------------
def _check_options(tol, feas_tol, max_iter, constraint_generation) -> None:
    for name, value in (("tol", tol), ("feas_tol", feas_tol)):
        if not (isinstance(value, float | int) and 0.0 < value < 1.0):
            raise SettingsError(f"{name}: expected a number in (0, 1), got {value!r}")
    if not (isinstance(max_iter, int) and max_iter > 0):
        raise SettingsError(f"max_iter: expected a positive integer, got {max_iter!r}")
    if constraint_generation not in (None, True, False):
        raise SettingsError(f"constraint_generation: expected True, False or None (automatic), "
                            f"got {constraint_generation!r}")


def _run_kernel(data: SDPData, lay: FastLayout, F, F_rhs, F_s, tol, feas_tol, max_iter, trace_scale):
    with np.errstate(all="ignore"):
        return _ipm(lay.C, F, F_rhs, F_s, lay.V, lay.term_ptr, lay.term_a, lay.term_b, lay.term_c,
                    lay.low_rhs, lay.low_slack, lay.use_s, float(tol), float(feas_tol), int(max_iter),
                    float(trace_scale))


def _initial_guess(data: SDPData) -> np.ndarray:
    """A cheap point ``x = [u; 1]``: the minimiser of ``J`` scaled back into the bounds."""
    m = data.size
    n = m - 1
    x = np.zeros(m)
    x[-1] = 1.0
    Q, q = data.C[:n, :n], data.C[:n, n]
    try:
        u = -np.linalg.solve(Q + 1e-9 * (1.0 + np.abs(np.diag(Q)).max()) * np.eye(n), q)
    except np.linalg.LinAlgError:
        return x
    if not np.all(np.isfinite(u)):
        return x
    if data.J:
        # largest a in [0, 1] with |a h_j'[u; 0] + h_j'e| <= 1 for all j (feasible at a = 0 if any)
        slope = data.h[:, :n] @ u
        offset = data.h[:, n]
        with np.errstate(divide="ignore", invalid="ignore"):
            upper = np.where(slope > 0, (1.0 - offset) / slope, np.where(slope < 0, (-1.0 - offset) / slope,
                                                                          np.inf))
        a = float(np.clip(np.min(upper), 0.0, 1.0))
        u = a * u
    x[:n] = u
    return x


def _initial_working_set(data: SDPData, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the first subproblem: the ``size`` smallest terms and the separation rows with the
    smallest slack at the rank-one matrix of :func:`_initial_guess`."""
    x = _initial_guess(data)
    t_index = np.zeros(0, dtype=np.int64)
    s_index = np.zeros(0, dtype=np.int64)
    if data.K:
        values = np.einsum("i,kij,j->k", x, data.T, x)
        take = min(data.K, size)
        t_index = np.sort(np.argpartition(values, take - 1)[:take]) if take < data.K else np.arange(data.K)
    if data.L:
        slack = np.einsum("i,lij,j->l", x, data.S, x) - data.S_rhs
        take = min(data.L, size)
        s_index = np.sort(np.argpartition(slack, take - 1)[:take]) if take < data.L else np.arange(data.L)
    return t_index, s_index


@njit(cache=True)
def _trace_scale_of(h):
    m = h.shape[1]
    total = 1.0
    for i in range(m - 1):
        top = 0.0
        for j in range(h.shape[0]):
            top = max(top, abs(h[j, i]))
        total += min(1.0 / (top * top), 1e12) if top > 0.0 else 1.0
    return max(1.0, total / m)


def _trace_scale(data: SDPData) -> float:
    """Scale ``tau`` of the starting point ``U = tau I``: ``tr(U)`` about the size of the
    feasible set's trace, estimated cheaply as ``1 + sum_i r_i^2`` with ``r_i = 1 / max_j |h_ji|``
    (exact for a box; the iteration count hardly depends on it within a factor of ten)."""
    return float(_trace_scale_of(data.h)) if data.J else 1.0


def _certificate(data: SDPData, lay: FastLayout, lam: float, mu, nu, eta, zeta) -> DualCertificate:
    """The compiled :func:`.sdp.certify_dual`; the trace direction is fetched only if a repair
    is needed (it is memoised per ``h``, but computing it costs more than a solve's checks)."""
    K, J, L, R = lay.K, lay.J, lay.L, lay.R
    mu_out, nu_out, eta_out, zeta_out = np.empty(K), np.empty(J), np.empty(L), np.empty(R)
    ok, bound, lam_out, correction = _certify(
        lay.C, lay.T, lay.S, lay.S_rhs, lay.h, lay.rlt_left, lay.rlt_right, float(lam), mu, nu, eta,
        zeta, _NO_DIRECTION, 0.0, 0.0, mu_out, nu_out, eta_out, zeta_out)
    if not ok and data.trace_direction_min_eig > 0.0:
        ok, bound, lam_out, correction = _certify(
            lay.C, lay.T, lay.S, lay.S_rhs, lay.h, lay.rlt_left, lay.rlt_right, float(lam), mu, nu, eta,
            zeta, data.trace_direction_nu, data.trace_direction_lambda, data.trace_direction_min_eig,
            mu_out, nu_out, eta_out, zeta_out)
    return DualCertificate(float(bound) if ok else None, float(lam_out), mu_out, nu_out, eta_out, zeta_out,
                           float(correction))


def solve(data: SDPData, *, tol: float = 1e-9, feas_tol: float = 1e-8, max_iter: int = 60,
          constraint_generation: bool | None = None) -> SDPSolution:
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
        Iteration limit (of each subproblem with constraint generation).
    constraint_generation
        Solve with a working set of the full rows (terms and separation constraints), adding
        the violated ones until none is (module docstring).  None (default): when there are more
        full rows than both :data:`CG_MIN_ROWS` and the order ``n + 1`` of ``U`` (below that one
        solve of the whole SDP is cheaper).  The result is that of the full SDP either way.

    Returns
    -------
    SDPSolution
        Never raises on numerical trouble.  The first call compiles the kernels (cached on disk).
        ``iterations`` counts the iterations of all subproblems; ``message`` reports the rounds.
    """
    _check_options(tol, feas_tol, max_iter, constraint_generation)
    start = time.perf_counter()
    lay = layout(data)
    trace_scale = _trace_scale(data)
    K, L, J = lay.K, lay.L, lay.J
    use_cg = (constraint_generation if constraint_generation is not None
              else lay.n_full > max(CG_MIN_ROWS, lay.m))
    use_cg = bool(use_cg) and lay.n_full > 1
    t_values = np.empty(K)
    s_values = np.empty(L)
    if use_cg:
        t_index, s_index = _initial_working_set(data, max(4, int(_CG_INITIAL * lay.m)))
    else:
        t_index = s_index = None
    total_iterations = 0
    rounds = 0
    gave_up = False
    feas_margin = max(feas_tol, 1e-3 * tol)
    while True:
        rounds += 1
        F, F_rhs, F_s = lay.full_rows(t_index, s_index)
        status, iterations, _best, U, y, s, _info = _run_kernel(data, lay, F, F_rhs, F_s, tol, feas_tol,
                                                                max_iter, trace_scale)
        total_iterations += iterations
        if t_index is None:
            break
        if status == _INFEASIBLE:
            break  # a subproblem is a relaxation of the full SDP: that one is infeasible too
        failed = status in (_UNBOUNDED, _FAILED, _FAILED_SCHUR) or not bool(
            np.all(np.isfinite(U)) and np.all(np.isfinite(y)))
        if failed or rounds >= _CG_MAX_ROUNDS:
            t_index = s_index = None  # give up on the working set: one solve of the whole SDP
            gave_up = True
            continue
        _row_values(lay.T, lay.S, U, t_values, s_values)
        # rows left out and violated by the solution: s > tr(T_k U) or tr(S_l U) < rhs_l
        t_new = np.flatnonzero(t_values < s - feas_margin * (1.0 + abs(s))) if K else t_index[:0]
        s_new = np.flatnonzero(s_values < lay.S_rhs - feas_margin * (1.0 + lay.S_rhs)) if L else s_index[:0]
        t_new = np.setdiff1d(t_new, t_index, assume_unique=True)
        s_new = np.setdiff1d(s_new, s_index, assume_unique=True)
        if t_new.size == 0 and s_new.size == 0:
            break
        # the most violated first, a bounded number per round (each adds a row to the Schur system),
        # doubled after the third round so that a large active set is reached in a few rounds
        per_round = max(4, int(_CG_PER_ROUND * lay.m)) * 2 ** max(0, rounds - 3)
        if t_new.size > per_round:
            t_new = t_new[np.argsort(t_values[t_new])[:per_round]]
        if s_new.size > per_round:
            s_new = s_new[np.argsort((s_values - lay.S_rhs)[s_new])[:per_round]]
        t_index = np.union1d(t_index, t_new)
        s_index = np.union1d(s_index, s_new)

    elapsed = 1e3 * (time.perf_counter() - start)
    if status == _INFEASIBLE:
        return failed_solution(SDPStatus.INFEASIBLE, "fast", "Farkas certificate of primal infeasibility",
                               total_iterations, elapsed)
    if status == _UNBOUNDED:
        return failed_solution(SDPStatus.UNBOUNDED, "fast", "U diverges: the rows do not bound u",
                               total_iterations, elapsed)
    if status in (_FAILED, _FAILED_SCHUR) or not (np.all(np.isfinite(U)) and np.all(np.isfinite(y))):
        which = "the Schur complement" if status == _FAILED_SCHUR else "U or Z"
        return failed_solution(SDPStatus.FAILED, "fast", f"factorisation of {which} failed",
                               total_iterations, elapsed)

    # multipliers of the full problem: zero for the rows left out of the working set
    nf = F.shape[0]
    if t_index is None:
        mu, eta = y[:K], y[K:nf]
    else:
        mu, eta = np.zeros(K), np.zeros(L)
        mu[t_index] = y[:t_index.size]
        eta[s_index] = y[t_index.size:nf]
    cert = _certificate(data, lay, y[nf], mu, y[nf + 1:nf + 1 + J], eta, y[nf + 1 + J:])
    trCU, residual, rank = _primal_check(lay.C, lay.T, lay.S, lay.S_rhs, lay.h, lay.rlt_left,
                                         lay.rlt_right, U, RANK_TOLERANCE, t_values, s_values)
    smallest_term = float(np.min(t_values)) if K else 0.0
    if status == _CONVERGED:
        sdp_status, message = SDPStatus.OPTIMAL, ""
    elif status == _MAX_ITER:
        sdp_status, message = SDPStatus.MAX_ITERATIONS, f"no convergence in {max_iter} iterations"
    else:
        sdp_status, message = SDPStatus.INACCURATE, "steps stalled before the tolerance"
    if use_cg:
        note = (f"constraint generation: {rounds - 1} rounds, then the whole SDP" if gave_up else
                f"constraint generation: {rounds} rounds, {nf} of {K + L} rows")
        message = f"{message}; {note}" if message else note
    # (U, s) feasible for every epigraph row: s at most the smallest term of the full data
    s_full = min(float(s), smallest_term) if K else 0.0
    return assemble_solution(data, U, s_full, cert, sdp_status, total_iterations,
                             1e3 * (time.perf_counter() - start), "fast", message,
                             residual=residual, rank=rank, primal_objective=trCU - smallest_term)


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) every kernel of :func:`solve`, including the
    constraint-generation path, so that no control step pays for it (a few seconds the first
    time after installation, milliseconds afterwards)."""
    from .problem import DiscriminationProblem  # local: the solver itself needs only SDPData
    from .sdp import relax

    n = 2
    terms = [(np.diag([2.0, 0.5]) * (1.0 + 0.1 * k), np.array([0.1, -0.05 * k]), 0.01 * k) for k in range(4)]
    problem = DiscriminationProblem(Q_J=np.eye(n), q_J=np.array([0.3, -0.2]), terms=terms, Q_c=np.eye(n),
                                    q_c=np.zeros(n), separation=[(np.eye(n), np.zeros(n), 0.9)])
    data = relax(problem)
    solve(data, constraint_generation=True)
    solve(data, constraint_generation=False)
