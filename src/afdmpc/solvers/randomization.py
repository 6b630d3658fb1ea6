"""Algorithm 1 of Cheong and Manchester: randomisation around the relaxation (14), exact line searches.

Given a solution ``U`` of the relaxation (14),

.. math::

    U = \\begin{bmatrix} \\Phi\\Phi^\\top + \\phi\\phi^\\top & \\phi \\\\ \\phi^\\top & 1 \\end{bmatrix},

each draw ``xi ~ N(0, I)`` defines the line ``u(a) = phi + a d`` with ``d = Phi xi``.  Along it,
for the problem of :mod:`afdmpc.solvers.problem`,

* every polytope row ``|Q_c u + q_c|_j <= 1`` is an interval of ``a``, so the polytope is the
  exact interval ``[a_lo, a_hi]`` (``a = 0`` lies in it: ``phi`` meets every relaxed bound, so
  rows that ``phi`` violates by at most ``clip_tol`` are treated as met at ``a = 0``);
* the objective is ``f(a) = max_k h_k(a)``, ``h_k = J - q_k``, the maximum of scalar quadratics;
  its minimum over a union of closed intervals is attained at an interval end, at a stationary
  point of some ``h_k`` or at a crossing ``h_k = h_m``, so evaluating ``f`` at those candidates
  minimises it exactly (no grid);
* every separation constraint ``q_l(u) >= 1`` is a scalar quadratic inequality in ``a``; the ends
  of its feasible intervals (its roots) join the candidates and every candidate is checked.

A line with no feasible point is skipped (the paper's "go to Step 1").  The best point over all
lines, and ``phi`` itself when it is feasible, is returned.  :func:`randomize` batches the
products with the data over draws (BLAS) and runs the line searches in a compiled kernel, which
skips a candidate defined by piece ``k`` when ``h_k`` there already exceeds the best value
found (``f >= h_k``), and the roots of a crossing ``h_k = h_m`` when a sign test at the ends of
the line's interval shows that none lies in it: the result is the same as evaluating every
candidate.  With more than ``ENVELOPE_MIN_PIECES`` pieces the ``K(K-1)/2`` crossings are too
many (a growing bank has hundreds of pieces); the search then walks along the upper envelope of
the pieces and takes as candidates only the crossings where the top piece changes and the
stationary points of the convex top pieces (about ``K`` root computations per breakpoint of the
envelope); every candidate is still evaluated exactly, and the minimum is the same (the same
roots, by the same formula).  The factor of ``U``, the clipping at the centre and the ordering of the points are
compiled too (numpy's BLAS products are kept where they fix the rounding of the results).
:func:`randomize_reference` is the plain per-draw Python loop, kept as the slow path of the
benchmarks and as a cross-check in the tests.  The same exact line search, on one line through
any feasible point, is :func:`line_minimum` (and :meth:`LineData.line_minimum`, which the
refinement of :mod:`.refine` uses along its steps).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import ProblemError
from .problem import DiscriminationProblem

__all__ = [
    "RandomizationResult",
    "LineData",
    "factor_relaxation",
    "randomize",
    "randomize_reference",
    "line_minimum",
    "objective_value",
    "violation_value",
    "checked_point",
    "CLIP_TOL",
    "SEPARATION_TOL",
    "ENVELOPE_MIN_PIECES",
]

#: Rows of the polytope that ``phi`` violates by at most this much count as met at ``a = 0``.
CLIP_TOL = 5e-8
#: A candidate meets a separation constraint when ``q_l >= 1 - SEPARATION_TOL`` (roots are rounded).
SEPARATION_TOL = 1e-10
#: Eigenvalues of ``U[:n,:n] - phi phi'`` below this fraction of the largest are clipped to zero.
EIGEN_CLIP = 1e-12


@dataclass(frozen=True, eq=False)
class RandomizationResult:
    """Result of Algorithm 1.

    Attributes
    ----------
    u, objective
        Best feasible point found (None and ``inf`` if none) and its true objective.
    n_draws, n_feasible_draws
        Lines searched and lines that had a feasible point.
    best_draw
        Index of the draw that gave ``u``; -1 when ``u`` is ``phi`` itself, None without a point.
    phi, phi_objective, phi_feasible
        The centre ``phi = U[:n, n]``, its objective, and whether it is feasible (to ``CLIP_TOL``).
    points, objectives
        The best point of every feasible line and ``phi`` (if feasible), best first (ties keep the
        draw order), with their values along the lines (equal to the true objective up to
        rounding): starting points for a refinement.
    stopped_by_deadline
        True when a deadline cut the draws short.
    elapsed_ms
        Wall time of the call.
    """

    u: np.ndarray | None
    objective: float
    n_draws: int
    n_feasible_draws: int
    best_draw: int | None
    phi: np.ndarray
    phi_objective: float
    phi_feasible: bool
    points: np.ndarray
    objectives: np.ndarray
    stopped_by_deadline: bool = False
    elapsed_ms: float = 0.0


def factor_relaxation(U: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``phi = U[:n, n]`` and an ``n x n`` factor ``Phi`` with ``Phi Phi' = U[:n,:n] - phi phi'``.

    The factor comes from an eigendecomposition; eigenvalues below ``EIGEN_CLIP`` times the
    largest (in particular the small negative ones of an inexact solve) are set to zero, so
    ``Phi`` may be rank deficient (zero when ``U`` has rank one).
    """
    U = np.asarray(U, dtype=float)
    if U.shape != (n + 1, n + 1):
        raise ProblemError(f"U: expected shape ({n + 1}, {n + 1}), got {U.shape}")
    if not np.isfinite(U).all():
        raise ProblemError("U: entries must be finite")
    return _factor(U, n, EIGEN_CLIP)


@njit(cache=True)
def _factor(U, n, clip):
    """The body of :func:`factor_relaxation`, compiled (numba's ``eigh`` calls the same LAPACK
    routine as numpy's, on the lower triangle, so ``Phi`` is the same to the bit)."""
    phi = np.empty(n)
    for i in range(n):
        phi[i] = U[i, n]
    W = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            W[i, j] = U[i, j] - phi[i] * phi[j]
    # eigh reads one triangle only, so no symmetrisation is needed
    w, V = np.linalg.eigh(W)
    top = w[n - 1] if n else 0.0
    Phi = np.zeros((n, n))
    if not top > 0.0:
        return phi, Phi
    for j in range(n):
        if w[j] < clip * top:
            w[j] = 0.0
        root = np.sqrt(w[j])
        for i in range(n):
            Phi[i, j] = V[i, j] * root
    return phi, Phi


@njit(cache=True)
def _objective(u, Q_J, q_J, M, m, z):
    n = u.shape[0]
    value = 0.0
    for i in range(n):
        row = 2.0 * q_J[i]
        for j in range(n):
            row += Q_J[i, j] * u[j]
        value += u[i] * row
    lowest = np.inf
    for k in range(m.shape[0]):
        acc = z[k]
        for i in range(n):
            row = 2.0 * m[k, i]
            for j in range(n):
                row += M[k, i, j] * u[j]
            acc += u[i] * row
        if acc < lowest:
            lowest = acc
    if m.shape[0]:
        value -= lowest
    return value


def objective_value(problem: DiscriminationProblem, u: np.ndarray) -> float:
    """``f(u) = J(u) - min_k q_k(u)`` for one point, compiled (``problem.objective`` up to rounding).

    On the hot path of the solvers: a few microseconds instead of the tens of an einsum.
    """
    return float(_objective(_point(u), *_kernel_data(problem)[0]))


@njit(cache=True)
def _violation(u, Q_c, q_c, R, r, s):
    n = u.shape[0]
    worst = 0.0
    for j in range(q_c.shape[0]):
        acc = q_c[j]
        for i in range(n):
            acc += Q_c[j, i] * u[i]
        if not abs(acc) < np.inf:  # NaN or inf: no finite point is this far out
            return np.inf
        worst = max(worst, abs(acc) - 1.0)
    for l in range(s.shape[0]):
        acc = s[l]
        for i in range(n):
            row = 2.0 * r[l, i]
            for j in range(n):
                row += R[l, i, j] * u[j]
            acc += u[i] * row
        if not abs(acc) < np.inf:
            return np.inf
        worst = max(worst, 1.0 - acc)
    return worst


def violation_value(problem: DiscriminationProblem, u: np.ndarray) -> float:
    """Largest constraint violation at ``u``: the one feasibility check (``problem.constraint_violation``).

    ``inf`` when a row is not finite at ``u`` (an overflow is no feasible point).
    """
    return float(_violation(_point(u), *_kernel_data(problem)[1]))


def _frozen_copy(a: np.ndarray) -> np.ndarray:
    """``a`` as a C-contiguous read-only float array: a read-only view when it is C-contiguous
    float already (no copy), else a copy.  Every problem passes its arrays to the kernels with
    the same flags, so that each kernel has one specialisation, compiled by the warm-up."""
    if type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous:
        out = a.view()
    else:
        out = np.array(a, dtype=float, order="C")
    out.setflags(write=False)
    return out


def _point(u: np.ndarray) -> np.ndarray:
    """``u`` as a fresh writable C-contiguous float vector (one specialisation of the kernels)."""
    return np.array(u, dtype=float, order="C")


def _kernel_data(problem: DiscriminationProblem) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """The problem's arrays as the compiled kernels take them (C-contiguous), made once per problem:
    ``(Q_J, q_J, M, m, z)`` of the objective and ``(Q_c, q_c, R, r, s)`` of the constraints."""
    data = problem.__dict__.get("_kernel_data")
    if data is None:
        terms, sep = problem.terms, problem.separation
        c = _frozen_copy
        data = (tuple(c(a) for a in (problem.Q_J, problem.q_J, terms.M, terms.m, terms.z)),
                tuple(c(a) for a in (problem.Q_c, problem.q_c, sep.M, sep.m, sep.z)))
        object.__setattr__(problem, "_kernel_data", data)
    return data


@njit(cache=True)
def _checked_point(u, Q_J, q_J, M, m, z, Q_c, q_c, R, r, s):
    """``(violation, objective)`` at ``u`` by :func:`_violation` and :func:`_objective`;
    ``(inf, nan)`` when an entry of ``u`` is not finite."""
    for i in range(u.shape[0]):
        if not abs(u[i]) < np.inf:
            return np.inf, np.nan
    return _violation(u, Q_c, q_c, R, r, s), _objective(u, Q_J, q_J, M, m, z)


def checked_point(problem: DiscriminationProblem, u: np.ndarray) -> tuple[float, float]:
    """``(violation_value(problem, u), objective_value(problem, u))`` in one compiled call, for a
    float vector ``u`` of length ``n``; ``(inf, nan)`` when an entry of ``u`` is not finite."""
    objective_data, constraint_data = _kernel_data(problem)
    violation, objective = _checked_point(_point(u), *objective_data,
                                          *constraint_data)
    return float(violation), float(objective)


class LineData:
    """Everything of a problem that the line searches need, stacked once per problem.

    ``h_k(u) = J(u) - q_k(u) = u'A_k u + 2 b_k'u + g_k`` with ``A_k = Q_J - P_k``,
    ``b_k = q_J - p_k``, ``g_k = -c_k``; with no terms the single piece is ``J``.
    """

    def __init__(self, problem: DiscriminationProblem) -> None:
        n = problem.n
        terms = problem.terms
        if len(terms):
            self.A = problem.Q_J[None, :, :] - terms.M
            self.b = problem.q_J[None, :] - terms.m
            self.g = -terms.z.copy()
        else:
            self.A = problem.Q_J[None, :, :].copy()
            self.b = problem.q_J[None, :].copy()
            self.g = np.zeros(1)
        self.K = self.A.shape[0]
        # (n, K*n): one matmul gives d'A_k for every draw and piece
        self.A_flat = np.ascontiguousarray(self.A.transpose(1, 0, 2).reshape(n, self.K * n))
        self.A = np.ascontiguousarray(self.A)
        self.b = np.ascontiguousarray(self.b)
        self.Q_c = np.ascontiguousarray(problem.Q_c)
        self.q_c = np.ascontiguousarray(problem.q_c)
        sep = problem.separation
        self.L = len(sep)
        self.R = np.ascontiguousarray(sep.M)
        self.r = np.ascontiguousarray(sep.m)
        self.s = np.ascontiguousarray(sep.z)
        self.R_flat = np.ascontiguousarray(self.R.transpose(1, 0, 2).reshape(n, self.L * n))
        self.n = n
        # the objective's own data, C-contiguous once (objective_value converts them per call)
        self._objective_data = tuple(np.ascontiguousarray(a) for a in (problem.Q_J, problem.q_J, terms.M, terms.m,
                                                                       terms.z))

    def objective(self, u: np.ndarray) -> float:
        """``f(u)``, the same as :func:`objective_value` (to the bit) without its conversions."""
        return float(_objective(u, *self._objective_data))

    def violation(self, u: np.ndarray) -> float:
        """The largest constraint violation at ``u``, the same as :func:`violation_value`."""
        return float(_violation(u, self.Q_c, self.q_c, self.R, self.r, self.s))

    def line_minimum(self, u: np.ndarray, d: np.ndarray,
                     sep_tol: float = SEPARATION_TOL) -> tuple[float, float]:
        """Exact minimum of ``f`` along ``u + a d`` for a feasible ``u`` (one compiled call)."""
        return _line_minimum_at(u, d, self.A, self.b, self.g, self.Q_c, self.q_c, self.R, self.r, self.s,
                                sep_tol)

    def pieces_at(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``A_k phi + b_k`` (K, n) and ``h_k(phi)`` (K,)."""
        Aphi = self.A @ phi  # (K, n)
        grad_half = Aphi + self.b
        values = Aphi @ phi + 2.0 * self.b @ phi + self.g
        return grad_half, values


@njit(cache=True)
def _real_roots(c2, c1, c0):
    """Real roots of ``c2 x^2 + c1 x + c0`` (stable formula; NaN for missing roots)."""
    if c2 == 0.0:
        if c1 == 0.0:
            return np.nan, np.nan
        return -c0 / c1, np.nan
    disc = c1 * c1 - 4.0 * c2 * c0
    if disc < 0.0:
        return np.nan, np.nan
    sq = np.sqrt(disc)
    qq = -0.5 * (c1 + (sq if c1 >= 0.0 else -sq))
    if qq == 0.0:
        return 0.0, np.nan
    return qq / c2, c0 / qq


#: Relative margin of the no-root test of :func:`_search_one` (far above the rounding of the test
#: and of the roots).
_ROOT_MARGIN = 1e-9


@njit(cache=True)
def _monotone(c2, c1, a_lo, a_hi, span):
    """Whether the slope ``2 c2 a + c1`` has one sign at both ends of ``[a_lo, a_hi]``, by a margin."""
    margin = _ROOT_MARGIN * (2.0 * abs(c2) * span + abs(c1))
    s_lo = 2.0 * c2 * a_lo + c1
    s_hi = 2.0 * c2 * a_hi + c1
    return (s_lo > margin and s_hi > margin) or (s_lo < -margin and s_hi < -margin)


@njit(cache=True)
def _value(a, a_lo, a_hi, alpha, beta, gamma, sigma, tau, omega, sep_tol):
    """``f`` at ``a`` on the current line, ``inf`` when ``a`` is infeasible."""
    if not (a_lo <= a <= a_hi):
        return np.inf
    for l in range(sigma.shape[0]):
        if (sigma[l] * a + tau[l]) * a + omega[l] < 1.0 - sep_tol:
            return np.inf
    fa = -np.inf
    for k in range(alpha.shape[0]):
        v = (alpha[k] * a + beta[k]) * a + gamma[k]
        if v > fa:
            fa = v
    return fa


@njit(cache=True)
def _value_capped(a, cap, first, a_lo, a_hi, alpha, beta, gamma, sigma, tau, omega, sep_tol):
    """``f`` at ``a`` when it is at most ``cap``; otherwise a value above ``cap``, and early.

    The same feasibility tests as :func:`_value`; the pieces are scanned from ``first`` on and
    the scan stops at the first piece above ``cap`` (the candidate is then rejected whatever the
    other pieces are).  When ``f(a) <= cap`` every piece is seen and the value is exactly
    :func:`_value`'s (a maximum does not depend on the order of its terms), so a search that
    only compares the result with ``cap`` decides as with :func:`_value`.  Returns ``(value,
    piece)``: ``piece`` the one found above ``cap`` (``first`` otherwise), the natural first try
    for the next candidate, since the envelope's top piece changes slowly along a line.
    """
    if not (a_lo <= a <= a_hi):
        return np.inf, first
    for l in range(sigma.shape[0]):
        if (sigma[l] * a + tau[l]) * a + omega[l] < 1.0 - sep_tol:
            return np.inf, first
    K = alpha.shape[0]
    fa = -np.inf
    for i in range(K):
        k = first + i
        if k >= K:
            k -= K
        v = (alpha[k] * a + beta[k]) * a + gamma[k]
        if v > fa:
            fa = v
            if fa > cap:
                return fa, k
    return fa, first


@njit(cache=True)
def _fixed_candidates(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol):
    """The best of the candidates that do not depend on the pieces: ``a = 0``, the finite ends of
    ``[a_lo, a_hi]`` and the roots of every separation constraint (the ends of its feasible
    intervals).  Ties go to the smaller ``|a|``; returns ``(a, f)``, ``f = inf`` if none is feasible."""
    L = omega.shape[0]
    best_a = 0.0
    best_f = _value(0.0, a_lo, a_hi, alpha, beta, gamma, sigma, tau, omega, sep_tol)
    for t in range(2 + 2 * L):
        if t == 0:
            a = a_lo
        elif t == 1:
            a = a_hi
        else:
            r1, r2 = _real_roots(sigma[(t - 2) // 2], tau[(t - 2) // 2], omega[(t - 2) // 2] - 1.0)
            a = r1 if t % 2 == 0 else r2
        if not np.isfinite(a):
            continue
        fa = _value(a, a_lo, a_hi, alpha, beta, gamma, sigma, tau, omega, sep_tol)
        if fa < best_f or (fa == best_f and abs(a) < abs(best_a)):
            best_f = fa
            best_a = a
    return best_a, best_f


@njit(cache=True)
def _search_one(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol, h_lo, h_hi, size):
    """Exact minimum of ``max_k (alpha_k a^2 + beta_k a + gamma_k)`` over the feasible ``a`` of one line.

    Feasible: ``a_lo <= a <= a_hi`` and ``sigma_l a^2 + tau_l a + omega_l >= 1 - sep_tol``.  The
    candidates are ``a = 0``, the finite interval ends, the roots of every separation
    constraint, the stationary points of the convex pieces (a stationary point of a concave
    piece is never a minimiser of the maximum) and every crossing of two pieces.  A candidate
    defined by piece ``k`` is evaluated only when ``h_k`` there does not exceed the best value so
    far (``f >= h_k``): that skips most of them and changes nothing.  Ties go to the smaller
    ``|a|``.  Returns ``(a, f)``, ``f = inf`` when no point is feasible.

    The crossings of two pieces cost a square root and two divisions each, and nearly all of
    them fall outside ``[a_lo, a_hi]``.  A pair is skipped without its roots when their difference
    ``p = h_k - h_j`` has one sign at both ends, by more than ``_ROOT_MARGIN`` times the pieces'
    scale (``h_lo``, ``h_hi`` hold every piece at the ends, ``size`` its scale
    ``|alpha| s^2 + |beta| s + |gamma|`` with ``s = max(|a_lo|, |a_hi|)``; work arrays of length
    K), and no sign change in between: ``p`` curves away from zero (concave above it, convex
    below it) or is monotone (its slope has one sign at both ends, again by a margin).  The
    roots :func:`_real_roots` would compute then lie outside the interval too (their rounding
    is far below the margin) and would be rejected: the result is the same.  In doubt (NaN
    included) the roots are computed.
    """
    K = gamma.shape[0]
    if not a_lo <= a_hi:
        return 0.0, np.inf
    best_a, best_f = _fixed_candidates(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol)
    for k in range(K):
        ak = alpha[k]
        if ak > 0.0:
            a = -beta[k] / (2.0 * ak)
            if a_lo <= a <= a_hi and (ak * a + beta[k]) * a + gamma[k] <= best_f:
                fa = _value(a, a_lo, a_hi, alpha, beta, gamma, sigma, tau, omega, sep_tol)
                if fa < best_f or (fa == best_f and abs(a) < abs(best_a)):
                    best_f = fa
                    best_a = a
    span = max(abs(a_lo), abs(a_hi))
    finite = span < np.inf
    top = 0  # the piece that last rejected a crossing (tried first at the next one)
    if finite:
        for k in range(K):
            h_lo[k] = (alpha[k] * a_lo + beta[k]) * a_lo + gamma[k]
            h_hi[k] = (alpha[k] * a_hi + beta[k]) * a_hi + gamma[k]
            size[k] = _ROOT_MARGIN * ((abs(alpha[k]) * span + abs(beta[k])) * span + abs(gamma[k]))
    for k in range(K):
        ak = alpha[k]
        bk = beta[k]
        gk = gamma[k]
        for j in range(k + 1, K):
            c2 = ak - alpha[j]
            if finite:
                margin = size[k] + size[j]
                d_lo = h_lo[k] - h_lo[j]
                d_hi = h_hi[k] - h_hi[j]
                if d_lo > margin and d_hi > margin:
                    if c2 <= 0.0 or _monotone(c2, bk - beta[j], a_lo, a_hi, span):
                        continue  # no root in [a_lo, a_hi]: the test below would reject the roots
                elif d_lo < -margin and d_hi < -margin:
                    if c2 >= 0.0 or _monotone(c2, bk - beta[j], a_lo, a_hi, span):
                        continue
            r1, r2 = _real_roots(c2, bk - beta[j], gk - gamma[j])
            for t in range(2):
                a = r1 if t == 0 else r2
                if not (a_lo <= a <= a_hi):  # also rejects NaN
                    continue
                if (ak * a + bk) * a + gk > best_f:
                    continue
                fa, top = _value_capped(a, best_f, top, a_lo, a_hi, alpha, beta, gamma, sigma, tau, omega, sep_tol)
                if fa < best_f or (fa == best_f and abs(a) < abs(best_a)):
                    best_f = fa
                    best_a = a
    return best_a, best_f


#: Lines with more pieces than this are searched along the upper envelope of the pieces
#: (:func:`_search_envelope`, about ``K`` root computations per breakpoint of the envelope), lines
#: with at most this many by every crossing of two pieces (:func:`_search_one`, ``K(K-1)/2``
#: pairs).  On the lines of a bank of 8 models the walk costs 1.3 us against 2.7 us for 32
#: pieces, 1.6 against 7.6 for 64 and 4.3 against 200 to 285 for 280; at 16 pieces or fewer
#: both take 1.1 to 1.5 us, and the built-in scenarios (at most 30 pieces) keep the pairwise
#: search.  A
#: compile-time constant of the kernels (changing it needs a recompilation).
ENVELOPE_MIN_PIECES = 32


@njit(cache=True)
def _top_piece(a, alpha, beta, values):
    """The largest of ``values[k] = h_k(a)``; ties: larger slope ``2 alpha_k a + beta_k``, then
    larger curvature ``alpha_k``.  Returns ``(k, max_k h_k(a))``."""
    top = 0
    for k in range(1, values.shape[0]):
        v = values[k]
        if v > values[top]:
            top = k
        elif v == values[top]:
            slope = 2.0 * alpha[k] * a + beta[k]
            slope_top = 2.0 * alpha[top] * a + beta[top]
            if slope > slope_top or (slope == slope_top and alpha[k] > alpha[top]):
                top = k
    return top, values[top]


@njit(cache=True)
def _overtakes(c2, c1, c0, a):
    """Where ``p(x) = c2 x^2 + c1 x + c0`` (a difference ``h_j - h_k``) is positive, seen from ``a``.

    Returns ``(above, x)``: ``above`` when ``p > 0`` just right of ``a`` (``h_j`` is above
    ``h_k`` there), else ``x`` the first root ``x > a`` at which ``p`` turns positive (NaN if
    none).  Decided from the roots of :func:`_real_roots` alone (the larger root of a convex
    ``p``, the smaller of a concave one, the root of a rising line), so that the pieces' order
    never contradicts the crossings the walk finds: with the same roots, ``-p`` is positive
    just right of ``a`` only where ``p`` is not.
    """
    r1, r2 = _real_roots(c2, c1, c0)
    if c2 == 0.0:
        if c1 > 0.0:
            return a >= r1, (r1 if r1 > a else np.nan)
        if c1 < 0.0:
            return a < r1, np.nan
        return c0 > 0.0, np.nan
    if r1 != r1:  # no real root: p has the sign of c2 everywhere
        return c2 > 0.0, np.nan
    if r2 != r2:  # a double root (at 0): the sign of c2 on both sides
        return c2 > 0.0, np.nan
    lo = min(r1, r2)
    hi = max(r1, r2)
    if c2 > 0.0:  # positive outside [lo, hi]
        if a < lo or a >= hi:
            return True, np.nan
        return False, hi
    # concave: positive on (lo, hi)
    if lo <= a < hi:
        return True, np.nan
    return False, (lo if lo > a else np.nan)


@njit(cache=True)
def _search_envelope(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol, values, h_hi, scale):
    """The minimum of :func:`_search_one`, found by a walk along the upper envelope ``f = max_k h_k``.

    On a finite interval ``[a_lo, a_hi]`` the walk starts with the top piece at ``a_lo``
    (:func:`_top_piece`) and goes from breakpoint to breakpoint: the next one is the smallest
    root ``r > a`` of ``h_j - h_k`` (:func:`_real_roots`, as in the pairwise search) at which a
    piece ``j`` rises above the top piece ``k`` (:func:`_overtakes`), and ``j`` is the top piece
    after it.  A piece found above the top piece just right of ``a`` (a tie at ``a`` decided by
    rounding, several pieces crossing at one point) becomes the top piece in its place, and the
    scan is repeated with it; a replaced piece does not return at the same point.  On each
    segment ``f`` is the top piece, so the minimum of ``f`` over a feasible interval lies at a
    breakpoint, at the stationary point of a convex top piece inside its segment, at an end of
    the interval or at a root of a separation constraint: those are the candidates, with
    ``a = 0``.  All are evaluated exactly (a breakpoint's value is the largest
    of the pieces' values there, the same terms as :func:`_value`'s), so ``f`` at the returned
    point is its true value even if the walk missed a breakpoint (only the minimum could then be
    higher).  A candidate where the top piece already exceeds the best value is skipped (``f >=
    h_k``), and a pair whose difference has no root in ``[a, a_hi]`` by the sign test of
    :func:`_search_one`.

    Falls back to :func:`_search_one` (same arguments; ``values``, ``h_hi``, ``scale`` are work
    arrays of length K) on an infinite interval, on non-finite coefficients or values, and when
    the walk passes ``4 K + 8`` breakpoints or repeats a scan as often at one point (an envelope
    of K quadratics has at most ``4 K - 2`` segments: more means it stalls on rounding).
    Returns ``(a, f)``.
    """
    K = gamma.shape[0]
    if not a_lo <= a_hi:
        return 0.0, np.inf
    span = max(abs(a_lo), abs(a_hi))
    if not span < np.inf:
        return _search_one(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol, values, h_hi, scale)
    for k in range(K):
        values[k] = (alpha[k] * a_lo + beta[k]) * a_lo + gamma[k]
        h_hi[k] = (alpha[k] * a_hi + beta[k]) * a_hi + gamma[k]
        scale[k] = _ROOT_MARGIN * ((abs(alpha[k]) * span + abs(beta[k])) * span + abs(gamma[k]))
        if not (abs(values[k]) < np.inf and abs(h_hi[k]) < np.inf and scale[k] < np.inf):
            return _search_one(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol, values, h_hi, scale)
    best_a, best_f = _fixed_candidates(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol)
    cap = 4 * K + 8
    a = a_lo
    top, _ = _top_piece(a, alpha, beta, values)
    left = np.full(K, -1, dtype=np.int64)  # the breakpoint at which a piece was replaced on top
    breakpoints = 0
    switches = 0
    while True:
        # the next breakpoint: the first root r > a at which a piece rises above the top piece
        r = a_hi
        after = -1
        switched = False
        for j in range(K):
            if j == top:
                continue
            c2 = alpha[j] - alpha[top]
            c1 = beta[j] - beta[top]
            margin = scale[j] + scale[top]
            if values[j] - values[top] < -margin and h_hi[j] - h_hi[top] < -margin:
                if c2 >= 0.0 or _monotone(c2, c1, a, a_hi, span):
                    continue  # h_j stays below h_top on [a, a_hi]
            above, x = _overtakes(c2, c1, gamma[j] - gamma[top], a)
            if above and left[j] != breakpoints:
                # j is on top: it replaces the top piece for the rest of this scan (the pieces
                # before j are compared with it in the next one), and the replaced piece does not
                # come back at this point (rounding cannot make the replacements cycle)
                left[top] = breakpoints
                top = j
                r = a_hi
                after = -1
                switched = True
                continue
            if x < r:  # also rejects NaN
                r = x
                after = j
        if switched:
            switches += 1
            if switches > cap:
                break
            continue
        switches = 0
        # the top piece on [a, r]: its stationary point when convex and inside
        ak = alpha[top]
        bk = beta[top]
        gk = gamma[top]
        if ak > 0.0:
            x = -bk / (2.0 * ak)
            if a < x < r and (ak * x + bk) * x + gk <= best_f:
                fx = _value(x, a_lo, a_hi, alpha, beta, gamma, sigma, tau, omega, sep_tol)
                if fx < best_f or (fx == best_f and abs(x) < abs(best_a)):
                    best_f = fx
                    best_a = x
        if after < 0:
            return best_a, best_f
        breakpoints += 1
        if breakpoints > cap:
            break
        a = r
        top = after
        high = -np.inf
        for k in range(K):
            v = (alpha[k] * a + beta[k]) * a + gamma[k]
            values[k] = v
            if v > high:
                high = v
        # f(r): the largest value (as in _value) where r is feasible
        if high <= best_f and _feasible(a, a_lo, a_hi, sigma, tau, omega, sep_tol):
            if high < best_f or abs(a) < abs(best_a):
                best_f = high
                best_a = a
    return _search_one(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol, values, h_hi, scale)


@njit(cache=True)
def _feasible(a, a_lo, a_hi, sigma, tau, omega, sep_tol):
    """The feasibility test of :func:`_value`."""
    if not (a_lo <= a <= a_hi):
        return False
    for l in range(sigma.shape[0]):
        if (sigma[l] * a + tau[l]) * a + omega[l] < 1.0 - sep_tol:
            return False
    return True


@njit(cache=True)
def _search(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol, w1, w2, w3):
    """The exact line search: :func:`_search_envelope` for more than ``ENVELOPE_MIN_PIECES``
    pieces, :func:`_search_one` otherwise (``w1, w2, w3``: work arrays of length K)."""
    if gamma.shape[0] > ENVELOPE_MIN_PIECES:
        return _search_envelope(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol, w1, w2, w3)
    return _search_one(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol, w1, w2, w3)


@njit(cache=True)
def _interval(e, g0, i):
    """The polytope interval ``[a_lo, a_hi]`` of line ``i`` (``e = Q_c d``, ``g0 = Q_c phi + q_c``)."""
    a_lo = -np.inf
    a_hi = np.inf
    for j in range(g0.shape[0]):
        ej = e[i, j]
        if ej > 0.0:
            a_lo = max(a_lo, (-1.0 - g0[j]) / ej)
            a_hi = min(a_hi, (1.0 - g0[j]) / ej)
        elif ej < 0.0:
            a_lo = max(a_lo, (1.0 - g0[j]) / ej)
            a_hi = min(a_hi, (-1.0 - g0[j]) / ej)
        elif abs(g0[j]) > 1.0:
            a_lo = np.inf
    return a_lo, a_hi


@njit(cache=True)
def _search_lines(directions, dA, grad_half, gamma, e, g0, dR, sep_half, omega, sep_tol, out_a, out_f):
    """Exact minimisation of ``f`` along every line ``phi + a d`` (see the module docstring).

    ``directions`` (D, n); ``dA`` (D, K*n) holds ``d'A_k``; ``grad_half`` (K, n) is
    ``A_k phi + b_k`` and ``gamma`` (K,) is ``h_k(phi)``, so ``h_k(a) = alpha_k a^2 + beta_k a +
    gamma_k`` with ``alpha_k = d'A_k d`` and ``beta_k = 2 d'(A_k phi + b_k)``.  ``e`` (D, J) is
    ``Q_c d`` and ``g0`` (J,) is ``Q_c phi + q_c`` (clipped); ``dR``, ``sep_half``, ``omega`` are
    the same for the separation constraints.  Writes the minimiser and the minimum of line ``i``
    to ``out_a[i]`` and ``out_f[i]`` (``inf`` when the line has no feasible point); the search
    itself is :func:`_search` (the pairwise search, or the envelope walk for many pieces).
    """
    D, n = directions.shape
    K = gamma.shape[0]
    L = omega.shape[0]
    alpha = np.empty(K)
    beta = np.empty(K)
    sigma = np.empty(L)
    tau = np.empty(L)
    h_lo = np.empty(K)
    h_hi = np.empty(K)
    size = np.empty(K)
    for i in range(D):
        out_a[i] = 0.0
        out_f[i] = np.inf
        a_lo, a_hi = _interval(e, g0, i)
        if not a_lo <= a_hi:
            continue
        _along_line(dA, grad_half, directions, i, alpha, beta)
        _along_line(dR, sep_half, directions, i, sigma, tau)
        out_a[i], out_f[i] = _search(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol, h_lo, h_hi, size)


@njit(cache=True)
def _along_line(dM, half, directions, i, quad, lin):
    """Coefficients of a stack of quadratics along line ``i``: ``quad[k] = d'M_k d`` (from the
    precomputed products ``dM[i, k n : (k+1) n] = M_k d``) and ``lin[k] = 2 half_k'd``."""
    n = directions.shape[1]
    for k in range(quad.shape[0]):
        acc = 0.0
        bcc = 0.0
        for j in range(n):
            acc += dM[i, k * n + j] * directions[i, j]
            bcc += half[k, j] * directions[i, j]
        quad[k] = acc
        lin[k] = 2.0 * bcc


@njit(cache=True)
def _quadratic_along(M, m, z, u, d):
    """``(d'Md, 2 d'(Mu + m), u'Mu + 2m'u + z)``: the quadratic ``u'Mu + 2m'u + z`` along ``u + a d``."""
    n = u.shape[0]
    c2 = 0.0
    c1 = 0.0
    c0 = z
    for i in range(n):
        Md = 0.0
        Mu = 0.0
        for j in range(n):
            Md += M[i, j] * d[j]
            Mu += M[i, j] * u[j]
        c2 += d[i] * Md
        c1 += d[i] * (Mu + m[i])
        c0 += u[i] * (Mu + 2.0 * m[i])
    return c2, 2.0 * c1, c0


@njit(cache=True)
def _line_minimum_at(u, d, A, b, g, Q_c, q_c, R, r, s, sep_tol):
    """Exact minimum of ``f`` along ``u + a d`` from the raw data (``A_k, b_k, g_k`` of :class:`LineData`)."""
    K = g.shape[0]
    L = s.shape[0]
    J = q_c.shape[0]
    alpha = np.empty(K)
    beta = np.empty(K)
    gamma = np.empty(K)
    for k in range(K):
        alpha[k], beta[k], gamma[k] = _quadratic_along(A[k], b[k], g[k], u, d)
    sigma = np.empty(L)
    tau = np.empty(L)
    omega = np.empty(L)
    for l in range(L):
        sigma[l], tau[l], omega[l] = _quadratic_along(R[l], r[l], s[l], u, d)
    e = np.empty((1, J))
    g0 = np.empty(J)
    for j in range(J):
        acc_e = 0.0
        acc_g = q_c[j]
        for i in range(u.shape[0]):
            acc_e += Q_c[j, i] * d[i]
            acc_g += Q_c[j, i] * u[i]
        e[0, j] = acc_e
        g0[j] = min(1.0, max(-1.0, acc_g))  # u is feasible: clip its round-off
    a_lo, a_hi = _interval(e, g0, 0)
    return _search(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, sep_tol, np.empty(K), np.empty(K), np.empty(K))


class _Centre:
    """What the lines through one ``phi`` share: the pieces and the rows evaluated at ``phi``."""

    def __init__(self, problem: DiscriminationProblem, data: LineData, phi: np.ndarray,
                 clip_tol: float, sep_tol: float) -> None:
        self.grad_half, self.gamma = data.pieces_at(phi)
        self.objective = float(self.gamma.max())
        g0 = data.Q_c @ phi + data.q_c
        # rows phi meets up to clip_tol count as met: then a = 0 lies in every interval
        self.feasible = bool(_clip_rows(g0, clip_tol))
        self.g0 = g0
        if data.L:
            Rphi = data.R @ phi
            self.sep_half = Rphi + data.r
            self.omega = Rphi @ phi + 2.0 * data.r @ phi + data.s
            self.feasible = self.feasible and float(self.omega.min()) >= 1.0 - sep_tol
        else:
            self.sep_half = np.zeros((0, data.n))
            self.omega = np.zeros(0)


@njit(cache=True)
def _clip_rows(g0, clip_tol):
    """Clip to ``[-1, 1]``, in place, the rows of ``g0 = Q_c phi + q_c`` that ``phi`` meets up to
    ``clip_tol``; return whether it meets them all (``max |g0| - 1 <= clip_tol``)."""
    worst = -np.inf
    for j in range(g0.shape[0]):
        size = abs(g0[j])
        if size > worst or size != size:  # a NaN stays (as in numpy's max): no comparison replaces it
            worst = size
        if size <= 1.0 + clip_tol:
            g0[j] = min(max(g0[j], -1.0), 1.0)
    violation = worst - 1.0 if g0.shape[0] else -1.0
    return violation <= clip_tol


@njit(cache=True)
def _ordered_points(phi, directions, a_best, f_best, n_done, phi_feasible, phi_objective):
    """The best point of every feasible line, and ``phi`` (label -1) when it is feasible, by value
    (a stable sort: ties keep the draw order, ``phi`` first); returns the values, the labels and
    the points ``phi + a d``."""
    n = phi.shape[0]
    lines = 0
    for i in range(n_done):
        if f_best[i] < np.inf:
            lines += 1
    count = lines + (1 if phi_feasible else 0)
    values = np.empty(count)
    labels = np.empty(count, dtype=np.int64)
    pos = 0
    if phi_feasible:
        values[0] = phi_objective
        labels[0] = -1
        pos = 1
    for i in range(n_done):
        if f_best[i] < np.inf:
            values[pos] = f_best[i]
            labels[pos] = i
            pos += 1
    order = np.argsort(values, kind="mergesort")
    objectives = np.empty(count)
    sorted_labels = np.empty(count, dtype=np.int64)
    points = np.empty((count, n))
    for r in range(count):
        label = labels[order[r]]
        objectives[r] = values[order[r]]
        sorted_labels[r] = label
        if lines:
            step = a_best[label] if label >= 0 else 0.0
            row = label if label >= 0 else 0
            for j in range(n):
                points[r, j] = phi[j] + step * directions[row, j]
        else:
            for j in range(n):
                points[r, j] = phi[j]
    return objectives, sorted_labels, points


def _check_draws(n_draws) -> int:
    if isinstance(n_draws, bool) or not isinstance(n_draws, (int, np.integer)) or n_draws < 0:
        raise ProblemError(f"n_draws: expected a non-negative integer, got {n_draws!r}")
    return int(n_draws)


def _generator(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _collect(data, phi, centre, directions, a_best, f_best, n_done, stopped, start):
    # phi has the label -1 and a = 0; a_best/directions of the lines otherwise
    objectives, labels, points = _ordered_points(phi, directions, a_best, f_best, n_done, centre.feasible,
                                                 centre.objective)
    n_lines = labels.shape[0] - (1 if centre.feasible else 0)
    if objectives.size:
        u, best = points[0].copy(), int(labels[0])
        # the objective at the point itself (the line's value differs only by rounding)
        obj = data.objective(u)
    else:
        u, obj, best = None, float("inf"), None
    return RandomizationResult(
        u=u, objective=obj, n_draws=n_done, n_feasible_draws=n_lines, best_draw=best,
        phi=phi, phi_objective=centre.objective, phi_feasible=centre.feasible, points=points,
        objectives=objectives, stopped_by_deadline=stopped,
        elapsed_ms=1e3 * (time.perf_counter() - start),
    )


def line_minimum(problem: DiscriminationProblem, phi: np.ndarray, direction: np.ndarray, *,
                 clip_tol: float = CLIP_TOL, sep_tol: float = SEPARATION_TOL) -> tuple[float, float]:
    """Exact minimum of ``f(phi + a d)`` over the feasible ``a`` (Step 2 of Algorithm 1, one line).

    Returns ``(a, f)``; ``f`` is ``inf`` (and ``a`` 0) when the line has no feasible point.
    """
    phi = np.asarray(phi, dtype=float)
    d = np.asarray(direction, dtype=float).reshape(1, -1)
    if phi.shape != (problem.n,) or d.shape != (1, problem.n):
        raise ProblemError(f"phi, direction: expected vectors of length {problem.n}")
    data = LineData(problem)
    centre = _Centre(problem, data, phi, clip_tol, sep_tol)
    a = np.zeros(1)
    f = np.full(1, np.inf)
    _search_lines(d, d @ data.A_flat, centre.grad_half, centre.gamma, d @ data.Q_c.T, centre.g0,
                  d @ data.R_flat, centre.sep_half, centre.omega, sep_tol, a, f)
    return float(a[0]), float(f[0])


def randomize(problem: DiscriminationProblem, U: np.ndarray, n_draws: int,
              rng: np.random.Generator | int | None = 0, *, deadline: float | None = None,
              chunk: int = 16, clip_tol: float = CLIP_TOL, sep_tol: float = SEPARATION_TOL,
              line_data: LineData | None = None) -> RandomizationResult:
    """Algorithm 1 (Section 4) with exact line searches, batched over draws.

    Parameters
    ----------
    problem
        The nonconvex problem (13) (or (4) with (11)/(12)) as :class:`DiscriminationProblem`.
    U
        A solution of the relaxation (14), shape ``(n+1, n+1)``.
    n_draws
        Number of Gaussian draws ``xi`` (lines searched).
    rng
        A ``numpy.random.Generator`` or a seed; the ``n_draws x n`` draws are taken at once, in
        the order :func:`randomize_reference` takes them one by one, so a seed fixes the run.
    deadline
        A ``time.perf_counter()`` value; when given, the lines are searched in chunks of
        ``chunk`` draws and the search stops after the chunk that passes it.
    clip_tol, sep_tol
        Tolerances of the feasibility of ``phi`` for the polytope and of candidates for the
        separation constraints (see the module constants).
    line_data
        Precomputed :class:`LineData` of ``problem`` (built here if None).

    Returns
    -------
    RandomizationResult
    """
    start = time.perf_counter()
    n_draws = _check_draws(n_draws)
    data = LineData(problem) if line_data is None else line_data
    phi, Phi = factor_relaxation(U, problem.n)
    centre = _Centre(problem, data, phi, clip_tol, sep_tol)
    directions = _generator(rng).standard_normal((n_draws, problem.n)) @ Phi.T
    a_best = np.zeros(n_draws)
    f_best = np.full(n_draws, np.inf)
    step = n_draws if deadline is None else max(1, int(chunk))
    done = 0
    stopped = False
    while done < n_draws:
        stop = min(n_draws, done + step)
        d = directions[done:stop]
        _search_lines(d, d @ data.A_flat, centre.grad_half, centre.gamma, d @ data.Q_c.T, centre.g0,
                      d @ data.R_flat, centre.sep_half, centre.omega, sep_tol,
                      a_best[done:stop], f_best[done:stop])
        done = stop
        if deadline is not None and done < n_draws and time.perf_counter() > deadline:
            stopped = True
            break
    return _collect(data, phi, centre, directions, a_best, f_best, done, stopped, start)


def randomize_reference(problem: DiscriminationProblem, U: np.ndarray, n_draws: int,
                        rng: np.random.Generator | int | None = 0, *, clip_tol: float = CLIP_TOL,
                        sep_tol: float = SEPARATION_TOL) -> RandomizationResult:
    """The same algorithm as :func:`randomize`, one draw at a time in plain Python (slow path).

    Every candidate of a line is evaluated with the problem's own objective and constraint
    functions (no pruning, no shared coefficients), so this is also an independent check.
    """
    start = time.perf_counter()
    n_draws = _check_draws(n_draws)
    n = problem.n
    data = LineData(problem)
    phi, Phi = factor_relaxation(U, n)
    centre = _Centre(problem, data, phi, clip_tol, sep_tol)
    generator = _generator(rng)
    terms = problem.terms
    sep = problem.separation
    g0 = centre.g0
    directions = np.zeros((n_draws, n))
    a_best = np.zeros(n_draws)
    f_best = np.full(n_draws, np.inf)

    def line(M, m, z, d):  # coefficients of u'Mu + 2m'u + z along phi + a d
        return float(d @ M @ d), float(2.0 * d @ (M @ phi + m)), float(phi @ M @ phi + 2.0 * m @ phi + z)

    def roots(c2, c1, c0):
        if c2 == 0.0:
            return [] if c1 == 0.0 else [-c0 / c1]
        disc = c1 * c1 - 4.0 * c2 * c0
        if disc < 0.0:
            return []
        sq = np.sqrt(disc)
        qq = -0.5 * (c1 + (sq if c1 >= 0.0 else -sq))
        return [0.0] if qq == 0.0 else [qq / c2, c0 / qq]

    for i in range(n_draws):
        d = Phi @ generator.standard_normal(n)
        directions[i] = d
        a_lo, a_hi = -np.inf, np.inf
        for j in range(problem.Q_c.shape[0]):
            e = float(problem.Q_c[j] @ d)
            if e > 0.0:
                a_lo, a_hi = max(a_lo, (-1.0 - g0[j]) / e), min(a_hi, (1.0 - g0[j]) / e)
            elif e < 0.0:
                a_lo, a_hi = max(a_lo, (1.0 - g0[j]) / e), min(a_hi, (-1.0 - g0[j]) / e)
            elif abs(g0[j]) > 1.0:
                a_lo = np.inf
        if not a_lo <= a_hi:
            continue
        if len(terms):
            pieces = [line(problem.Q_J - terms.M[k], problem.q_J - terms.m[k], -terms.z[k], d)
                      for k in range(len(terms))]
        else:
            pieces = [line(problem.Q_J, problem.q_J, 0.0, d)]
        candidates = [0.0] + [x for x in (a_lo, a_hi) if np.isfinite(x)]
        for l in range(len(sep)):
            c2, c1, c0 = line(sep.M[l], sep.m[l], sep.z[l], d)
            candidates += roots(c2, c1, c0 - 1.0)
        for k, (a2, a1, a0) in enumerate(pieces):
            if a2 > 0.0:
                candidates.append(-a1 / (2.0 * a2))
            for b2, b1, b0 in pieces[k + 1:]:
                candidates += roots(a2 - b2, a1 - b1, a0 - b0)
        best_f, best_a = np.inf, 0.0
        for a in candidates:
            if not a_lo <= a <= a_hi:
                continue
            u = phi + a * d
            if len(sep) and float(sep.values(u).min()) < 1.0 - sep_tol:
                continue
            fa = float(problem.objective(u))
            if fa < best_f or (fa == best_f and abs(a) < abs(best_a)):
                best_f, best_a = fa, a
        a_best[i] = best_a
        f_best[i] = best_f
    return _collect(data, phi, centre, directions, a_best, f_best, n_draws, False, start)
