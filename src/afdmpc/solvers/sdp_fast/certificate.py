"""The certificate and the primal checks of the fast SDP solver, compiled.

:func:`_certify` is :func:`afdmpc.solvers.sdp.certify_dual` and :func:`_primal_check` is
:func:`afdmpc.solvers.sdp.relaxation_residual` (with :func:`~afdmpc.solvers.sdp.numerical_rank`),
computed from the full data of the relaxation (14) with the Householder + Sturm eigenvalue
routines of :mod:`.linalg`; ``tests/test_sdp_fast_kernels.py`` checks them against the numpy
reference on random instances.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..sdp import DualCertificate, SDPData
from .layout import FastLayout
from .linalg import _EPS, REASSOCIATE, _count_below, _padded_gershgorin, _smallest_eigenvalue, _tridiagonalise

__all__: list[str] = []

# read-only like the memoised trace direction of SDPData: the check and the repair then share one
# compiled specialisation of _certify (a second one was loaded inside the loop, at its first repair)
_NO_DIRECTION = np.zeros(0)
_NO_DIRECTION.setflags(write=False)


@njit(cache=True, fastmath=REASSOCIATE)
def _slack_matrix(C, T, S, h, rl, rr, lam, mu, nu, eta, zeta, Z):
    """``Z = C - sum mu_k T_k - sum eta_l S_l + sum nu_j h_j h_j' - sum zeta_r G_r - lam e e'`` into
    ``Z`` (exactly symmetric, from the full data); returns ``||Z||_F^2``."""
    m = C.shape[0]
    K = T.shape[0]
    Z[:, :] = C
    for k in range(K):
        c = mu[k]
        if c != 0.0:
            for a in range(m):
                for b in range(m):
                    Z[a, b] -= c * T[k, a, b]
    for l in range(S.shape[0]):
        c = eta[l]
        if c != 0.0:
            for a in range(m):
                for b in range(m):
                    Z[a, b] -= c * S[l, a, b]
    for j in range(h.shape[0]):
        c = nu[j]
        if c != 0.0:
            for a in range(m):
                ha = c * h[j, a]
                for b in range(m):
                    Z[a, b] += ha * h[j, b]
    for r in range(rl.shape[0]):
        c = 0.5 * zeta[r]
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
    return norm


@njit(cache=True, fastmath=REASSOCIATE)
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
        norm = _slack_matrix(C, T, S, h, rl, rr, lam, mu_out, nu_out, eta_out, zeta_out, Z)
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


@njit(cache=True, fastmath=REASSOCIATE)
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


@njit(cache=True, fastmath=REASSOCIATE)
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



@njit(cache=True, fastmath=REASSOCIATE)
def _post_solve(C, T, S, S_rhs, h, rl, rr, U, rank_tol, lam, mu, nu, eta, zeta, mu_out, nu_out, eta_out,
                zeta_out, t_values, s_values):
    """The checks of a solve in one call: :func:`_certify` without a repair and :func:`_primal_check`
    (``U`` symmetrised in place), and the smallest term value (0 without terms).  Returns
    ``(certified, bound, lam, correction, tr(C U), residual, rank, smallest term)``."""
    ok, bound, lam_out, correction = _certify(C, T, S, S_rhs, h, rl, rr, lam, mu, nu, eta, zeta, _NO_DIRECTION,
                                              0.0, 0.0, mu_out, nu_out, eta_out, zeta_out)
    trCU, residual, rank = _primal_check(C, T, S, S_rhs, h, rl, rr, U, rank_tol, t_values, s_values)
    smallest = 0.0
    if t_values.shape[0] > 0:
        smallest = t_values[0]
        for k in range(1, t_values.shape[0]):
            if t_values[k] < smallest or t_values[k] != t_values[k]:
                smallest = t_values[k]
    return ok, bound, lam_out, correction, trCU, residual, rank, smallest


def _checked_solution(data: SDPData, lay: FastLayout, U, rank_tol: float, lam: float, mu, nu, eta, zeta):
    """``(DualCertificate, tr(C U), residual, rank, smallest term)`` of a solve's iterate by one
    compiled call (:func:`_post_solve`); the certificate's trace-direction repair, when needed
    and available, by a second (:func:`_repaired`)."""
    outs = _outputs(lay)
    t_values, s_values = np.empty(lay.K), np.empty(lay.L)
    ok, bound, lam_out, correction, trCU, residual, rank, smallest = _post_solve(
        lay.C, lay.T, lay.S, lay.S_rhs, lay.h, lay.rlt_left, lay.rlt_right, U, rank_tol, float(lam), mu, nu, eta,
        zeta, *outs, t_values, s_values)
    cert = _repaired(data, lay, (ok, bound, lam_out, correction), lam, mu, nu, eta, zeta, outs)
    return cert, float(trCU), float(residual), int(rank), float(smallest)


def _certificate(data: SDPData, lay: FastLayout, lam: float, mu, nu, eta, zeta) -> DualCertificate:
    """The compiled :func:`.sdp.certify_dual`; the trace direction is fetched only if a repair
    is needed (it is memoised per ``h``, but computing it costs more than a solve's checks)."""
    outs = _outputs(lay)
    checked = _certify(lay.C, lay.T, lay.S, lay.S_rhs, lay.h, lay.rlt_left, lay.rlt_right, float(lam), mu, nu, eta,
                       zeta, _NO_DIRECTION, 0.0, 0.0, *outs)
    return _repaired(data, lay, checked, lam, mu, nu, eta, zeta, outs)


def _outputs(lay: FastLayout) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The certificate's multipliers ``(mu, nu, eta, zeta)``, to be written by :func:`_certify`."""
    return np.empty(lay.K), np.empty(lay.J), np.empty(lay.L), np.empty(lay.R)


def _repaired(data: SDPData, lay: FastLayout, checked: tuple, lam: float, mu, nu, eta, zeta,
              outs: tuple) -> DualCertificate:
    """The certificate from the check without a repair (``checked``, :func:`_certify`'s result,
    its multipliers in ``outs``), checked again along the trace direction when it failed and the
    data have one."""
    ok, bound, lam_out, correction = checked
    if not ok and data.trace_direction_min_eig > 0.0:
        ok, bound, lam_out, correction = _certify(
            lay.C, lay.T, lay.S, lay.S_rhs, lay.h, lay.rlt_left, lay.rlt_right, float(lam), mu, nu, eta,
            zeta, data.trace_direction_nu, data.trace_direction_lambda, data.trace_direction_min_eig, *outs)
    mu_out, nu_out, eta_out, zeta_out = outs
    return DualCertificate(float(bound) if ok else None, float(lam_out), mu_out, nu_out, eta_out, zeta_out,
                           float(correction))
