"""A certified warm start: a local optimum proved global by a dual certificate of the relaxation.

In a closed loop the problem of one step is close to the last one's, and the last plan shifted
by one sample is close to the new optimum.  Where the relaxation (14) is tight, a local optimum
``u*`` reached from there is the global one, and the relaxation's dual has a point that proves
it: at a KKT point of the problem in the common form of eqs. (11)-(13),

.. math::

    \\nabla J(u^*) - \\sum_{k \\in A} \\mu_k \\nabla q_k(u^*) + \\sum_{j \\in B} \\kappa_j \\sigma_j a_j = 0,
    \\qquad \\textstyle\\sum_k \\mu_k = 1,\\; \\mu, \\kappa \\ge 0,

(``A`` the terms at their minimum ``s``, ``B`` the bounds met, ``sigma_j = +-1`` their sides,
``a_j`` the rows of ``Q_c``), the multipliers ``mu_k``, ``nu_j = kappa_j / 2`` and the ``lambda``
that makes ``Z [u*; 1] = 0`` (the last row of ``Z x = 0``) are a dual point of (14) whose
objective ``lambda - sum nu`` equals ``f(u*)``.  It is a valid lower bound exactly when ``Z`` is
positive semidefinite, which :func:`~afdmpc.solvers.sdp.certify_dual` checks (with its repair by
the trace direction, which lowers the bound by a few rounding errors).  A point whose objective
is within :data:`CERTIFIED_GAP` (relative) of the bound so certified is optimal to the tolerance
of an SDP solve, and the relaxation need not be solved at all.

:func:`certified_start` is that path: the warm start as it is, else the refinement of :mod:`.refine`
from it (two QPs, median, on the example's loop); the active sets read off the point, a Gauss-Newton polish
of the KKT system above (a least-squares step, so that a degenerate vertex, with more active
rows than unknowns, is no obstacle), then the certificate.  It fails, and says why, when the
start is not feasible, the polished multipliers have the wrong sign, or the bound is short of
the point's objective (a local optimum that is not global, or a relaxation that is not tight
there): the caller then solves the relaxation as without a warm start.  Separation constraints
(problem (12) with hard separation) are not handled here: such a problem always goes to the
relaxation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from .problem import FEASIBILITY_TOL, DiscriminationProblem
from .randomization import _checked_point, _kernel_data, checked_point
from .refine import Refiner, _quadratics
from .sdp import SDPData
from .sdp_fast.certificate import _NO_DIRECTION, _certify
from .sdp_fast.layout import layout

__all__ = ["CERTIFIED_GAP", "MAX_QPS", "LocalCertificate", "certify_point", "certified_start"]

#: A point within this relative gap of its certified bound is taken as the global optimum (the
#: tolerance of the SDP solve, as the relaxed centre's test of :mod:`.discrimination_solver`).
CERTIFIED_GAP = 1e-9
#: QPs of the refinement from the warm start at most: a start that needs more is far from the
#: optimum (on the example two QPs are the median, and a cap of 6 certifies as many steps as 50).
MAX_QPS = 6
#: A term is taken as active when it is within this (relative) of the smallest ...
_TERM_ACTIVE = 1e-6
#: ... and a bound when ``|a_j'u + b_j|`` is within this of 1.
_BOUND_ACTIVE = 1e-7
#: Gauss-Newton steps of the KKT polish at most (it converges in two or three).
_POLISH_STEPS = 8
#: Pivots of the QR factorisation below this share of the first count as zero (rank deficiency).
_RANK_TOL = 1e-12
#: A polished multiplier below ``-_SIGN_TOL * (1 + max |multiplier|)`` has the wrong sign.
_SIGN_TOL = 1e-9
#: A term below the active ones, or a bound row past 1, by more than this (relative) joins its set.
_VIOLATION_TOL = 1e-9
#: Corrections of the active sets at most (:func:`_corrected_sets`).  On 209 warm starts of the
#: example's loop (300 steps), the polish alone certified 62, 134, 143, 150 and 160 with 0, 2, 3,
#: 4 and 8 corrections, and a failed attempt took 130, 177, 205, 265 and 399 us (median, one
#: run): past 3 the certificates gained no longer pay for the longer failures.
_SET_CORRECTIONS = 3


@njit(cache=True)
def _active_sets(u, Q_c, q_c, M, m, z, term_tol, bound_tol):
    """The terms within ``term_tol`` (relative) of the smallest at ``u``, the bounds met to
    ``bound_tol`` and their sides, and the smallest term: ``(terms, bounds, signs, lowest)``."""
    K, n = m.shape
    values = np.empty(K)
    _quadratics(u, M, m, z, values, np.empty((K, n)))
    lowest = np.min(values) if K else 0.0
    terms = np.flatnonzero(values <= lowest + term_tol * (1.0 + abs(lowest)))
    rows = Q_c @ u + q_c
    bounds = np.flatnonzero(np.abs(rows) >= 1.0 - bound_tol)
    signs = np.sign(rows[bounds])
    return terms, bounds, signs, lowest


@njit(cache=True)
def _kkt_residual(u, mu, kappa, s, Q_J, q_J, M, m, z, Q_c, q_c, terms, bounds, signs, r, G):
    """The KKT residual (stationarity, active terms at ``s``, active bounds met, ``sum mu = 1``)
    into ``r``, the active terms' gradients ``2 (M_k u + m_k)`` into ``G``; returns ``max |r|``."""
    n = u.shape[0]
    nA, nB = terms.shape[0], bounds.shape[0]
    for i in range(n):
        acc = 2.0 * q_J[i]
        for j in range(n):
            acc += 2.0 * Q_J[i, j] * u[j]
        r[i] = acc
    total = 0.0
    for a in range(nA):
        k = terms[a]
        value = z[k]
        for i in range(n):
            row = m[k, i]
            for j in range(n):
                row += M[k, i, j] * u[j]
            G[a, i] = 2.0 * row
            value += u[i] * (row + m[k, i])
            r[i] -= mu[a] * G[a, i]
        r[n + a] = value - s
        total += mu[a]
    for b in range(nB):
        j = bounds[b]
        acc = q_c[j]
        for i in range(n):
            acc += Q_c[j, i] * u[i]
            r[i] += kappa[b] * signs[b] * Q_c[j, i]
        r[n + nA + b] = signs[b] * acc - 1.0
    r[n + nA + nB] = total - 1.0
    worst = 0.0
    for i in range(r.shape[0]):
        worst = max(worst, abs(r[i]))
    return worst


@njit(cache=True)
def _basic_solution(A_in, b_in):
    """A basic least-squares solution of ``A x = b`` by Householder QR with column pivoting: the
    columns past the numerical rank (pivots below ``_RANK_TOL`` of the first) get zero, the others
    solve the triangular system.  For a consistent rank-deficient system (the KKT system of a
    degenerate vertex) it is an exact solution, at a tenth of the cost of LAPACK's SVD-based
    ``lstsq`` at these sizes."""
    A = A_in.copy()
    b = b_in.copy()
    rows, cols = A.shape
    perm = np.arange(cols)
    v = np.empty(rows)
    rank = 0
    first = 0.0
    for k in range(min(rows, cols)):
        best, pivot = -1.0, k
        for j in range(k, cols):  # the column of largest remaining norm
            acc = 0.0
            for i in range(k, rows):
                acc += A[i, j] * A[i, j]
            if acc > best:
                best, pivot = acc, j
        if pivot != k:
            for i in range(rows):
                A[i, k], A[i, pivot] = A[i, pivot], A[i, k]
            perm[k], perm[pivot] = perm[pivot], perm[k]
        alpha = math.sqrt(best)
        if k == 0:
            first = alpha
        if not alpha > _RANK_TOL * first:
            break
        rank = k + 1
        if A[k, k] > 0.0:
            alpha = -alpha
        vnorm2 = 0.0
        for i in range(k, rows):
            v[i] = A[i, k]
        v[k] -= alpha
        for i in range(k, rows):
            vnorm2 += v[i] * v[i]
        if vnorm2 > 0.0:
            for j in range(k, cols):
                acc = 0.0
                for i in range(k, rows):
                    acc += v[i] * A[i, j]
                tau = 2.0 * acc / vnorm2
                for i in range(k, rows):
                    A[i, j] -= tau * v[i]
            acc = 0.0
            for i in range(k, rows):
                acc += v[i] * b[i]
            tau = 2.0 * acc / vnorm2
            for i in range(k, rows):
                b[i] -= tau * v[i]
    y = np.zeros(rank)
    for i in range(rank - 1, -1, -1):
        acc = b[i]
        for j in range(i + 1, rank):
            acc -= A[i, j] * y[j]
        y[i] = acc / A[i, i]
    x = np.zeros(cols)
    for i in range(rank):
        x[perm[i]] = y[i]
    return x


@njit(cache=True)
def _polish(u0, s0, Q_J, q_J, M, m, z, Q_c, q_c, terms, bounds, signs, steps):
    """Gauss-Newton on the KKT system of the active sets from ``u0`` and the smallest term ``s0``
    there (multipliers from the
    least-squares fit of stationarity at ``u0``), each step a basic least-squares solution
    (:func:`_basic_solution`: a degenerate vertex, with more active rows than unknowns, is the
    usual case of a saturated plan).  Returns ``(ok, u, mu, kappa, s)``; ``ok`` is False when a
    step is not finite."""
    n = u0.shape[0]
    nA, nB = terms.shape[0], bounds.shape[0]
    N = n + nA + nB + 1
    u = u0.copy()
    G = np.empty((max(nA, 1), n))
    r = np.empty(N)
    # the multipliers that fit stationarity (and sum mu = 1) best at u0
    mu = np.zeros(nA)
    kappa = np.zeros(nB)
    s = s0 if nA else 0.0
    _kkt_residual(u, mu, kappa, s, Q_J, q_J, M, m, z, Q_c, q_c, terms, bounds, signs, r, G)
    fit = np.zeros((n + 1, nA + nB))
    rhs = np.zeros(n + 1)
    for i in range(n):
        for a in range(nA):
            fit[i, a] = -G[a, i]
        for b in range(nB):
            fit[i, nA + b] = signs[b] * Q_c[bounds[b], i]
        rhs[i] = -r[i]
    for a in range(nA):
        fit[n, a] = 1.0
    rhs[n] = 1.0
    if nA + nB > 0:
        x = _basic_solution(fit, rhs)
        mu[:] = x[:nA]
        kappa[:] = x[nA:]
    Jac = np.zeros((N, N))
    scale = 1.0
    for i in range(n):
        scale = max(scale, abs(q_J[i]))
        for j in range(n):
            scale = max(scale, abs(Q_J[i, j]))
    previous = np.inf
    for _step in range(steps):
        worst = _kkt_residual(u, mu, kappa, s, Q_J, q_J, M, m, z, Q_c, q_c, terms, bounds, signs, r, G)
        if not worst < np.inf:
            return False, u, mu, kappa, s
        # converged, or at the floor that rounding sets (a step no longer halves the residual)
        if worst <= 1e-14 * scale or worst > 0.5 * previous:
            break
        previous = worst
        Jac[:, :] = 0.0
        for i in range(n):
            for j in range(n):
                acc = 2.0 * Q_J[i, j]
                for a in range(nA):
                    acc -= 2.0 * mu[a] * M[terms[a], i, j]
                Jac[i, j] = acc
            for a in range(nA):
                Jac[i, n + a] = -G[a, i]
                Jac[n + a, i] = G[a, i]
            for b in range(nB):
                Jac[i, n + nA + b] = signs[b] * Q_c[bounds[b], i]
                Jac[n + nA + b, i] = signs[b] * Q_c[bounds[b], i]
        for a in range(nA):
            Jac[n + a, N - 1] = -1.0
            Jac[N - 1, n + a] = 1.0
        d = _basic_solution(Jac, -r)
        for i in range(N):
            if not abs(d[i]) < np.inf:
                return False, u, mu, kappa, s
        for i in range(n):
            u[i] += d[i]
        for a in range(nA):
            mu[a] += d[n + a]
        for b in range(nB):
            kappa[b] += d[n + nA + b]
        s += d[N - 1]
    return True, u, mu, kappa, s


@njit(cache=True)
def _dual_point(u, mu, kappa, terms, bounds, signs, q_J, m, z, q_c, K, scale):
    """The relaxation's dual point (scaled units, :func:`.sdp.relax`) of the KKT multipliers:
    ``(lam, mu, nu)``, ``lam`` from the last row of ``Z [u; 1] = 0``."""
    n = u.shape[0]
    J = q_c.shape[0]
    mu_full = np.zeros(K)
    nu = np.zeros(J)
    lam = 0.0
    for i in range(n):
        lam += q_J[i] * u[i]
    for a in range(terms.shape[0]):
        k = terms[a]
        mu_full[k] = mu[a]
        value = z[k]
        for i in range(n):
            value += m[k, i] * u[i]
        lam -= mu[a] * value
    lam /= scale
    for b in range(bounds.shape[0]):
        j = bounds[b]
        nu[j] = kappa[b] / (2.0 * scale)
        # nu_j (h_j'x) h_j[n], with h_j'x = signs[b] at the polished point
        lam += nu[j] * signs[b] * q_c[j]
    return lam, mu_full, nu


@dataclass(frozen=True, eq=False)
class LocalCertificate:
    """What :func:`certify_point` found: the polished point, its objective, the certified bound
    (None when none could be made) and, when the point is not certified optimal, why."""

    u: np.ndarray | None
    objective: float
    lower_bound: float | None
    reason: str = ""
    #: The polish of the warm start as it came (:func:`certified_start`): ``"certified"`` when it
    #: reached this point without a refinement, ``"failed"`` when the refinement followed it,
    #: None when it was not tried.
    polish: str | None = None

    @property
    def certified(self) -> bool:
        """The point is within :data:`CERTIFIED_GAP` (relative) of its certified bound."""
        return not self.reason


def _failed(reason: str, u: np.ndarray | None = None, objective: float = math.nan,
            lower_bound: float | None = None) -> LocalCertificate:
    return LocalCertificate(u, objective, lower_bound, reason)


@njit(cache=True)
def _sign_floor(mu, kappa, sign_tol):
    """A multiplier below this has the wrong sign: ``-sign_tol (1 + max |multiplier|)``."""
    largest = 0.0
    for a in range(mu.shape[0]):
        largest = max(largest, abs(mu[a]))
    for b in range(kappa.shape[0]):
        largest = max(largest, abs(kappa[b]))
    return -sign_tol * (largest + 1.0)


@njit(cache=True)
def _has_new(candidates, current):
    """Whether some entry of ``candidates`` is not in ``current`` (both short index vectors)."""
    for i in range(candidates.shape[0]):
        found = False
        for j in range(current.shape[0]):
            if current[j] == candidates[i]:
                found = True
                break
        if not found:
            return True
    return False


@njit(cache=True)
def _first_blocking(u, d, s, terms, bounds, M, m, z, Q_c, q_c, values, grads, tol):
    """The first constraint outside the active sets met on the segment ``u + a d``, ``0 < a <= 1``:
    a term falling to the active ones' value, or a bound row reaching ``+-1``.  Returns ``(a,
    kind, index, side)``: ``kind`` 1 a term, 2 a row (``side`` its sign), 0 none (``a = 1``)."""
    K, n = m.shape
    J = Q_c.shape[0]
    _quadratics(u, M, m, z, values, grads)
    in_terms = np.zeros(K, dtype=np.bool_)
    for a in range(terms.shape[0]):
        in_terms[terms[a]] = True
    in_bounds = np.zeros(J, dtype=np.bool_)
    for b in range(bounds.shape[0]):
        in_bounds[bounds[b]] = True
    # the active terms' common value along the segment, from the first active term
    a0 = terms[0]
    lin0 = 0.0
    for i in range(n):
        lin0 += grads[a0, i] * d[i]
    quad0 = 0.0
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += M[a0, i, j] * d[j]
        quad0 += d[i] * acc
    best, kind, index, side = 1.0, 0, -1, 0.0
    for k in range(K):
        if in_terms[k]:
            continue
        # q_k - q_a0 along the segment: c + b a + q a^2, positive at a = 0 (k is above)
        c = values[k] - values[a0]
        if not c > tol * (1.0 + abs(s)):
            continue
        lin = 0.0
        quad = 0.0
        for i in range(n):
            lin += grads[k, i] * d[i]
            acc = 0.0
            for j in range(n):
                acc += M[k, i, j] * d[j]
            quad += d[i] * acc
        b_, q_ = lin - lin0, quad - quad0
        root = np.inf
        if abs(q_) <= 1e-300:
            if b_ < 0.0:
                root = -c / b_
        else:
            disc = b_ * b_ - 4.0 * q_ * c
            if disc >= 0.0:
                sq = math.sqrt(disc)
                for r in ((-b_ - sq) / (2.0 * q_), (-b_ + sq) / (2.0 * q_)):
                    if 0.0 < r < root:
                        root = r
        if root < best:
            best, kind, index, side = root, 1, k, 0.0
    for j in range(J):
        if in_bounds[j]:
            continue
        row, slope = q_c[j], 0.0
        for i in range(n):
            row += Q_c[j, i] * u[i]
            slope += Q_c[j, i] * d[i]
        if abs(row) > 1.0 + tol:
            continue  # violated already (a start feasible only to tolerance): not a blocking row
        if slope > 0.0:
            a = (1.0 - row) / slope
            sign = 1.0
        elif slope < 0.0:
            a = (-1.0 - row) / slope
            sign = -1.0
        else:
            continue
        if a < best:
            best, kind, index, side = max(a, 0.0), 2, j, sign
    return best, kind, index, side


@njit(cache=True)
def _corrected_sets(u0, s0, Q_J, q_J, M, m, z, Q_c, q_c, terms, bounds, signs, steps, rounds, sign_tol, tol,
                    term_tol, bound_tol):
    """An active-set iteration on the KKT system from the sets read off the start, ``rounds``
    corrections at most.  Each round polishes (:func:`_polish`) the current sets from the current
    point and moves towards the polished point only as far as the first term or bound row it
    meets (:func:`_first_blocking`), which then joins its set; a full step ends at a KKT point of
    the sets, where the terms and rows tied there (:func:`_active_sets`) join them, or else a
    multiplier of the wrong sign leaves its set (the most negative first).  A
    start on the active sets of a KKT point (the shifted plan of a closed loop, whose saturated
    inputs stay saturated, or a local optimum) needs no correction.  Returns ``_polish``'s tuple
    and the sets of the last polish."""
    K, n = m.shape
    values = np.empty(K)
    grads = np.empty((K, n))
    ok, u, mu, kappa, s = _polish(u0, s0, Q_J, q_J, M, m, z, Q_c, q_c, terms, bounds, signs, steps)
    point, level = u0.copy(), s0
    for _round in range(rounds):
        if not ok or terms.shape[0] == 0:
            break
        d = u - point
        a, kind, index, side = _first_blocking(point, d, level, terms, bounds, M, m, z, Q_c, q_c, values, grads,
                                               tol)
        if kind == 1:
            terms = np.append(terms, index)
        elif kind == 2:
            bounds = np.append(bounds, index)
            signs = np.append(signs, side)
        if kind != 0:
            point = point + a * d
            _quadratics(point, M, m, z, values, grads)
            level = values[terms[0]]
            ok, u, mu, kappa, s = _polish(point, level, Q_J, q_J, M, m, z, Q_c, q_c, terms, bounds, signs, steps)
            continue
        # a full step: a KKT point of these sets.  Rows and terms tied at it join them first (the
        # optimum of a saturated plan is a degenerate vertex: its multipliers have the right signs
        # only with every tied term); else the most negative multiplier leaves its set, if any
        point, level = u.copy(), s
        tied_terms, tied_rows, tied_signs, _lowest = _active_sets(point, Q_c, q_c, M, m, z, term_tol, bound_tol)
        if _has_new(tied_terms, terms) or _has_new(tied_rows, bounds):
            terms, bounds, signs = tied_terms, tied_rows, tied_signs
            ok, u, mu, kappa, s = _polish(point, level, Q_J, q_J, M, m, z, Q_c, q_c, terms, bounds, signs, steps)
            continue
        lowest, drop_term, drop_row = _sign_floor(mu, kappa, sign_tol), -1, -1
        for i in range(mu.shape[0]):
            if mu[i] < lowest and terms.shape[0] > 1:
                lowest, drop_term, drop_row = mu[i], i, -1
        for i in range(kappa.shape[0]):
            if kappa[i] < lowest:
                lowest, drop_term, drop_row = kappa[i], -1, i
        if drop_term >= 0:
            keep = np.ones(terms.shape[0], dtype=np.bool_)
            keep[drop_term] = False
            terms = terms[keep]
        elif drop_row >= 0:
            keep = np.ones(bounds.shape[0], dtype=np.bool_)
            keep[drop_row] = False
            bounds, signs = bounds[keep], signs[keep]
        else:
            break
        ok, u, mu, kappa, s = _polish(point, level, Q_J, q_J, M, m, z, Q_c, q_c, terms, bounds, signs, steps)
    return ok, u, mu, kappa, s, terms, bounds, signs


@njit(cache=True)
def _certify_kernel(u0, Q_J, q_J, M, m, z, Q_c, q_c, R, r, s, C, T, S, S_rhs, h, rl, rr, dir_nu, dir_lam,
                    dir_min_eig, scale, term_tol, bound_tol, steps, rounds, sign_tol, feasibility_tol):
    """The whole of :func:`certify_point` but the messages, in one compiled call: active sets,
    KKT polish, sign and feasibility checks, the dual point and its certificate (with the repair
    by the trace direction when the check alone fails, as :func:`.sdp_fast.certificate._certificate`).

    Returns ``(code, point, objective, bound, violation)``: ``code`` 0 a certified dual point
    (``bound`` its value, scaled units), 1 the polish diverged, 2 a multiplier of the wrong sign,
    3 the point is infeasible, 4 ``Z`` is not PSD."""
    nan = np.nan
    terms, bounds, signs, lowest = _active_sets(u0, Q_c, q_c, M, m, z, term_tol, bound_tol)
    ok, polished, mu, kappa, _s, terms, bounds, signs = _corrected_sets(
        u0, lowest, Q_J, q_J, M, m, z, Q_c, q_c, terms, bounds, signs, steps, rounds, sign_tol, _VIOLATION_TOL,
        term_tol, bound_tol)
    if not ok:
        return 1, u0, nan, nan, nan
    floor = _sign_floor(mu, kappa, sign_tol)
    if (mu.shape[0] and mu.min() < floor) or (kappa.shape[0] and kappa.min() < floor):
        return 2, polished, nan, nan, nan
    violation, objective = _checked_point(polished, Q_J, q_J, M, m, z, Q_c, q_c, R, r, s)
    if not violation <= feasibility_tol:
        polished = u0  # the polish left the feasible set: certify the point as it came
        violation, objective = _checked_point(polished, Q_J, q_J, M, m, z, Q_c, q_c, R, r, s)
        if not violation <= feasibility_tol:
            return 3, polished, objective, nan, violation
    lam, mu_full, nu = _dual_point(polished, np.maximum(mu, 0.0), np.maximum(kappa, 0.0), terms, bounds, signs,
                                   q_J, m, z, q_c, m.shape[0], scale)
    L, n_rlt = S.shape[0], rl.shape[0]
    eta, zeta = np.zeros(L), np.zeros(n_rlt)
    mu_out, nu_out, eta_out, zeta_out = np.empty(mu_full.shape[0]), np.empty(nu.shape[0]), np.empty(L), np.empty(n_rlt)
    certified, bound, _lam, _correction = _certify(C, T, S, S_rhs, h, rl, rr, lam, mu_full, nu, eta, zeta,
                                                   _NO_DIRECTION, 0.0, 0.0, mu_out, nu_out, eta_out, zeta_out)
    if not certified and dir_min_eig > 0.0:
        certified, bound, _lam, _correction = _certify(C, T, S, S_rhs, h, rl, rr, lam, mu_full, nu, eta, zeta,
                                                       dir_nu, dir_lam, dir_min_eig, mu_out, nu_out, eta_out,
                                                       zeta_out)
    if not certified:
        return 4, polished, objective, nan, violation
    return 0, polished, objective, bound, violation


def certify_point(problem: DiscriminationProblem, u: np.ndarray, data: SDPData) -> LocalCertificate:
    """Polish the local optimum ``u`` of ``problem`` and certify it by the relaxation ``data``
    (:func:`~afdmpc.solvers.sdp.relax` of the same problem), see the module docstring.

    The bound of a returned certificate is valid whatever ``u`` is (the dual point is checked);
    ``certified`` says whether it reaches the objective of the polished point."""
    if len(problem.separation):
        return _failed("separation constraints are not handled by the warm start")
    if not len(problem.terms):
        return _failed("no terms")
    (Q_J, q_J, M, m, z), (Q_c, q_c, R, r, s) = _kernel_data(problem)
    point = np.array(u, dtype=float, order="C")
    lay = layout(data)
    trace = data._trace
    scale = data.objective_scale
    code, polished, objective, raw_bound, violation = _certify_kernel(
        point, Q_J, q_J, M, m, z, Q_c, q_c, R, r, s, lay.C, lay.T, lay.S, lay.S_rhs, lay.h, lay.rlt_left,
        lay.rlt_right, trace.nu, trace.lam, trace.min_eig, scale, _TERM_ACTIVE, _BOUND_ACTIVE, _POLISH_STEPS,
        _SET_CORRECTIONS, _SIGN_TOL, FEASIBILITY_TOL)
    objective = float(objective)
    if code == 1:
        return _failed("the KKT polish diverged")
    if code == 2:
        return _failed("a multiplier of the KKT point has the wrong sign (not a local minimum of this active set)")
    if code == 3:
        return _failed(f"the point violates a constraint by {float(violation):.1e}")
    if code == 4:
        return _failed("the dual point of the KKT multipliers is not dual feasible (Z is not PSD)", polished,
                       objective)
    lower_bound = float(raw_bound)
    bound = min(scale * lower_bound, objective)
    gap = (objective - scale * lower_bound) / max(1.0, abs(objective))
    if gap > CERTIFIED_GAP:
        return _failed(f"the certified bound is {gap:.1e} (relative) below the point", polished, objective, bound)
    return LocalCertificate(polished, objective, bound)


def certified_start(problem: DiscriminationProblem, u_start: np.ndarray, data: SDPData,
                    refiner: Refiner | Callable[[], Refiner], deadline: float | None = None,
                    polish_first: bool = True) -> LocalCertificate:
    """Certify ``u_start`` as it is (with ``polish_first``), else refine it (by ``refiner``, of
    the same problem) and certify the point reached (:func:`certify_point`); an infeasible or
    non-finite start is refused with its reason.

    In a closed loop the shifted plan often lies near the active sets of the new optimum (its
    saturated inputs stay saturated): the polish and its corrections (:func:`_corrected_sets`)
    then reach the optimum, and no QP is solved.  Where they rarely do (a plan far from every
    bound, many terms), ``polish_first = False`` saves the attempt.  ``refiner`` may be a
    zero-argument callable that builds the :class:`Refiner`: it is called only when the
    refinement runs.  The certificate's ``polish`` says whether the polish was tried, and
    whether it alone reached the point."""
    start = np.array(u_start, dtype=float, order="C").reshape(-1)
    if start.shape != (problem.n,):
        return _failed(f"the warm start has {start.size} entries, the problem {problem.n}")
    violation, _objective = checked_point(problem, start)
    if not violation <= 1e-7:
        return _failed("the warm start is not feasible" if math.isfinite(violation) else "the warm start is not finite")
    if deadline is not None and time.perf_counter() >= deadline:
        return _failed("the deadline passed before the warm start")
    if polish_first:
        direct = certify_point(problem, start, data)
        if direct.certified:
            return replace(direct, polish="certified")
    run = refiner if isinstance(refiner, Refiner) else refiner()
    result = run.run(start, deadline=deadline)
    polish = "failed" if polish_first else None
    if deadline is not None and time.perf_counter() >= deadline:
        return replace(_failed("the deadline passed during the refinement"), polish=polish)
    return replace(certify_point(problem, result.u, data), polish=polish)


def warm_up() -> None:
    """Compile (or load from the cache) the kernels of :func:`certified_start` with the argument
    types a control step passes them, on a tiny problem whose warm start is certified."""
    from .sdp import relax

    terms = [(np.diag([0.2, 0.1]), np.array([0.05, 0.0]), 1.0), (np.diag([0.1, 0.2]), np.zeros(2), 1.2)]
    problem = DiscriminationProblem(Q_J=np.eye(2), q_J=np.array([0.3, -0.2]), terms=terms, Q_c=np.eye(2),
                                    q_c=np.zeros(2))
    data = relax(problem)
    certified_start(problem, np.array([0.1, 0.1]), data, Refiner(problem))
    certify_point(problem, np.array([-1.0, 0.2]), data)  # on a bound (refused: its multiplier has the wrong sign)
