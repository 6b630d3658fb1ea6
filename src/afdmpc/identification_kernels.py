"""Compiled kernels of the vicinity search's fast path (:mod:`afdmpc.identification`).

One evaluation of the search at a family point (a SISO model with ``E = 0``, so ``H_L = D_d I``)
lifts the point over the window with the derivatives in ``theta`` (the block recursion of
:func:`~afdmpc.identification._point_lifting`), solves the ball-constrained fit (2) from the SVD
of ``W = F_L / D_d`` (:func:`~afdmpc.identification._ball_lsq_parts` with its secular equation)
and forms the exact Jacobian of the residual in ``theta`` by variable projection
(:func:`~afdmpc.identification._residual_jacobian`): the same operations as the numpy reference,
as one compiled call instead of about a hundred small numpy calls.  The results agree with the
reference to round-off (the sums run in another order).

:func:`warm_up` compiles (or loads from numba's on-disk cache) the kernel with the argument types
the search passes it; :class:`~afdmpc.identification.Identifier` calls it at construction when its
bank has a vicinity whose family offers the fast path, so no control step pays for it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .models import _PITCH_CLOSED_SIGMA, _PITCH_CLOSED_Z, _T_SERIES

__all__ = ["point_fit", "pitch_fit", "pitch_search", "pack_point", "warm_up"]

_EPS = float(np.finfo(float).eps)

#: Status codes of :func:`point_fit`.
OK, FAILED = 0, 1


def pack_point(point) -> np.ndarray | None:
    """The matrices of a family point and their derivatives as one float64 vector for :func:`point_fit`.

    Layout ``[A (n n), B (n), C (n), D, dA (p n n), dB (p n), dC (p n), dD (p)]``.  None when the
    point has no derivatives.
    """
    if point.dA is None:
        return None
    return np.concatenate((np.ravel(point.A), np.ravel(point.B), np.ravel(point.C), np.array([float(point.D)]),
                           np.ravel(point.dA), np.ravel(point.dB), np.ravel(point.dC), np.ravel(point.dD)))


@njit(cache=True)
def _secular_root(s2, a, radius, norm_ls):  # pragma: no cover - compiled
    """:func:`afdmpc.identification._secular_root`, compiled (the same iteration, loops for the sums)."""
    eps = 2.220446049250313e-16
    k = s2.shape[0]
    inverse_radius = 1.0 / radius
    lower = 0.0
    acc = 0.0
    for i in range(k):
        acc += a[i] * a[i]
    upper = math.sqrt(acc) * inverse_radius
    lam = 0.0
    f = 1.0 / norm_ls - inverse_radius
    for _ in range(200):
        phi = 0.0
        weighted = 0.0
        for i in range(k):
            yi = a[i] / (s2[i] + lam)
            phi += yi * yi
            weighted += yi * yi / (s2[i] + lam)
        derivative = weighted / (phi * math.sqrt(phi))
        if f < 0.0:
            lower = max(lower, lam)
        else:
            upper = min(upper, lam)
        step = -f / derivative if derivative > 0.0 else math.inf
        candidate = lam + step
        if not (lower <= candidate <= upper) or not math.isfinite(candidate):
            candidate = 0.5 * (lower + upper)
        if f == 0.0 or abs(step) <= 4.0 * eps * lam or upper - lower <= 4.0 * eps * upper:
            if lower <= candidate <= upper:
                lam = candidate
            break
        lam = candidate
        phi = 0.0
        for i in range(k):
            yi = a[i] / (s2[i] + lam)
            phi += yi * yi
        f = 1.0 / math.sqrt(phi) - inverse_radius
    return lam


@njit(cache=True)
def _jacobi_svd(W):  # pragma: no cover - compiled
    """The thin SVD ``W = U diag(s) Vt`` of a tall matrix by one-sided Jacobi rotations (Hestenes).

    Columns of ``U diag(s)`` are rotated until they are orthogonal to working precision (the
    relative accuracy of one-sided Jacobi), then sorted by norm, descending.  For the few
    columns of a window's ``W`` this is a few rotations: far cheaper than LAPACK's workspace and
    checks.  ``ok`` is False when the sweeps did not converge or the result is not finite.
    """
    m, n = W.shape
    X = W.copy()
    V = np.eye(n)
    tol = 2.220446049250313e-16
    converged = False
    for _sweep in range(60):
        rotated = False
        for i in range(n - 1):
            for j in range(i + 1, n):
                alpha = 0.0
                beta = 0.0
                gamma = 0.0
                for t in range(m):
                    alpha += X[t, i] * X[t, i]
                    beta += X[t, j] * X[t, j]
                    gamma += X[t, i] * X[t, j]
                if gamma == 0.0 or abs(gamma) <= tol * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                tangent = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                cosine = 1.0 / math.sqrt(1.0 + tangent * tangent)
                sine = cosine * tangent
                for t in range(m):
                    a = X[t, i]
                    b = X[t, j]
                    X[t, i] = cosine * a - sine * b
                    X[t, j] = sine * a + cosine * b
                for t in range(n):
                    a = V[t, i]
                    b = V[t, j]
                    V[t, i] = cosine * a - sine * b
                    V[t, j] = sine * a + cosine * b
        if not rotated:
            converged = True
            break
    norms = np.empty(n)
    for i in range(n):
        acc = 0.0
        for t in range(m):
            acc += X[t, i] * X[t, i]
        norms[i] = math.sqrt(acc)
    order = np.argsort(-norms)
    s = np.empty(n)
    U = np.zeros((m, n))
    Vt = np.empty((n, n))
    for k in range(n):
        i = order[k]
        s[k] = norms[i]
        for t in range(n):
            Vt[k, t] = V[t, i]
        if norms[i] > 0.0:
            for t in range(m):
                U[t, k] = X[t, i] / norms[i]
    return U, s, Vt, converged and math.isfinite(s.sum())


@njit(cache=True)
def point_fit(packed, n, p, D_d, uy, L, rho_x):  # pragma: no cover - compiled
    r"""The fit (2) of a window at a family point and the Jacobian of its residual in ``theta``.

    Parameters
    ----------
    packed : ndarray
        The point from :func:`pack_point` (``n`` states, ``p`` parameters).
    D_d : float
        The point's ``D_d`` (``H_L = D_d I``, nonzero).
    uy : ndarray, shape (2 L,)
        The window's inputs, then its outputs (no gaps).
    rho_x : float
        The radius of the ball of ``x_0``.

    Returns
    -------
    status : int
        :data:`OK`, or :data:`FAILED` when the lifting or the SVD is not finite (the caller then
        takes the numpy path).
    vm, x0 (n,), r (L,), multiplier, active
        As :func:`~afdmpc.identification._ball_lsq_parts` (``r`` the residual vector ``e - W x0``).
    J : ndarray, shape (L, p)
        ``dr/dtheta``.
    jacobian_ok : bool
        False where :func:`~afdmpc.identification._residual_jacobian` returns None (``W`` rank
        deficient with the ball inactive, or a non-finite Jacobian).
    """
    eps = 2.220446049250313e-16
    u = uy[:L]
    y = uy[L:]
    q = p + 1
    A = packed[0:n * n].reshape((n, n))
    B = packed[n * n:n * n + n]
    C = packed[n * n + n:n * n + 2 * n]
    D = packed[n * n + 2 * n]
    o = n * n + 2 * n + 1
    dA = packed[o:o + p * n * n].reshape((p, n, n))
    o += p * n * n
    dB = packed[o:o + p * n].reshape((p, n))
    o += p * n
    dC = packed[o:o + p * n].reshape((p, n))
    o += p * n
    dD = packed[o:o + p]
    # the rows R_k = [C A^k, d_1 (C A^k), ..] (F and dF), and the Markov parameters g_k and their derivatives
    F = np.empty((q, L, n))
    for i in range(n):
        F[0, 0, i] = C[i]
        for j in range(p):
            F[j + 1, 0, i] = dC[j, i]
    for k in range(1, L):
        for i in range(n):
            s = 0.0
            for l in range(n):
                s += F[0, k - 1, l] * A[l, i]
            F[0, k, i] = s
        for j in range(p):
            for i in range(n):
                s = 0.0
                for l in range(n):
                    s += F[0, k - 1, l] * dA[j, l, i] + F[j + 1, k - 1, l] * A[l, i]
                F[j + 1, k, i] = s
    g = np.zeros((q, L))  # g[:, 0] = D, g[:, k] = R_{k-1} M
    g[0, 0] = D
    for j in range(p):
        g[j + 1, 0] = dD[j]
    for k in range(1, L):
        s = 0.0
        for l in range(n):
            s += F[0, k - 1, l] * B[l]
        g[0, k] = s
        for j in range(p):
            s = 0.0
            for l in range(n):
                s += F[0, k - 1, l] * dB[j, l] + F[j + 1, k - 1, l] * B[l]
            g[j + 1, k] = s
    inv_D_d = 1.0 / D_d
    if D_d != 1.0:
        for a in range(q):
            for k in range(L):
                g[a, k] = g[a, k] / D_d
                for i in range(n):
                    F[a, k, i] = F[a, k, i] / D_d
    # e = y / D_d - (G / D_d) u, with G lower Toeplitz in g[0]; Gu[a] = G_a u for every a
    Gu = np.zeros((q, L))
    for a in range(q):
        for t in range(L):
            s = 0.0
            for k in range(t + 1):
                s += g[a, t - k] * u[k]
            Gu[a, t] = s
    e = np.empty(L)
    for t in range(L):
        e[t] = (y[t] * inv_D_d if D_d != 1.0 else y[t]) - Gu[0, t]
    W = np.ascontiguousarray(F[0])
    x0 = np.zeros(n)
    r = e.copy()
    J = np.zeros((L, p))
    total = 0.0
    for a in range(q):
        for k in range(L):
            total += g[a, k]
            for i in range(n):
                total += F[a, k, i]
    if not math.isfinite(total):
        return FAILED, math.nan, x0, r, J, 0.0, False, False
    # the numerical-rank SVD of W
    if L < n:  # a wide W: LAPACK's SVD (the search's windows are longer than the state)
        U_full, s_full, Vt_full = np.linalg.svd(W, full_matrices=False)
        svd_ok = math.isfinite(s_full.sum())
    else:
        U_full, s_full, Vt_full, svd_ok = _jacobi_svd(W)
    if not svd_ok:
        return FAILED, math.nan, x0, r, J, 0.0, False, False
    rank = 0
    if s_full[0] > 0.0:
        threshold = max(L, n) * eps * s_full[0]
        for i in range(s_full.shape[0]):
            if s_full[i] > threshold:
                rank += 1
    U = np.ascontiguousarray(U_full[:, :rank])
    sv = s_full[:rank].copy()
    Vt = np.ascontiguousarray(Vt_full[:rank])
    # the ball-constrained least squares
    c = np.zeros(rank)
    for k in range(rank):
        acc = 0.0
        for t in range(L):
            acc += U[t, k] * e[t]
        c[k] = acc
    y_ls = c / sv
    norm_ls = math.sqrt(np.dot(y_ls, y_ls))
    if norm_ls <= rho_x:
        yv = y_ls
        active = False
        multiplier = 0.0
    elif rho_x == 0.0:
        yv = np.zeros_like(y_ls)
        active = True
        multiplier = math.inf
    else:
        av = sv * c
        s2 = sv * sv
        multiplier = _secular_root(s2, av, rho_x, norm_ls)
        yv = av / (s2 + multiplier)
        norm_y = math.sqrt(np.dot(yv, yv))
        if norm_y > 0.0:
            yv = yv * (rho_x / norm_y)
        active = True
    for i in range(n):
        s = 0.0
        for k in range(rank):
            s += Vt[k, i] * yv[k]
        x0[i] = s
    for t in range(L):
        s = 0.0
        for i in range(n):
            s += W[t, i] * x0[i]
        r[t] = e[t] - s
    vm = math.sqrt(np.dot(r, r))
    # the Jacobian: v = -(dG u) - dW x0 (p, L)
    v = np.empty((p, L))
    for j in range(p):
        for t in range(L):
            s = 0.0
            for i in range(n):
                s += F[j + 1, t, i] * x0[i]
            v[j, t] = -Gu[j + 1, t] - s
    if math.isinf(multiplier):
        J = np.ascontiguousarray(v.T)
        return OK, vm, x0, r, J, multiplier, active, True
    if rank < n:
        return OK, vm, x0, r, J, multiplier, active, False
    inverse = 1.0 / (sv * sv + multiplier)
    qm = np.empty((p, n))  # q = dW' r + W' v
    for j in range(p):
        for i in range(n):
            s = 0.0
            for t in range(L):
                s += F[j + 1, t, i] * r[t] + W[t, i] * v[j, t]
            qm[j, i] = s
    dx = np.zeros((n, p))  # V diag(inverse) V' q'
    for j in range(p):
        for k in range(rank):
            acc = 0.0
            for i in range(n):
                acc += Vt[k, i] * qm[j, i]
            acc *= inverse[k]
            for i in range(n):
                dx[i, j] += Vt[k, i] * acc
    if active:
        Mx = np.zeros(n)
        for k in range(rank):
            acc = 0.0
            for i in range(n):
                acc += Vt[k, i] * x0[i]
            acc *= inverse[k]
            for i in range(n):
                Mx[i] += Vt[k, i] * acc
        xMx = 0.0
        for i in range(n):
            xMx += x0[i] * Mx[i]
        for j in range(p):
            s = 0.0
            for i in range(n):
                s += x0[i] * dx[i, j]
            s /= xMx
            for i in range(n):
                dx[i, j] -= Mx[i] * s
    for t in range(L):
        for j in range(p):
            s = 0.0
            for i in range(n):
                s += W[t, i] * dx[i, j]
            J[t, j] = v[j, t] - s
    if not math.isfinite(J.sum()):
        return OK, vm, x0, r, J, multiplier, active, False
    return OK, vm, x0, r, J, multiplier, active, True


@njit(cache=True)
def _pitch_packed(zeta, omega, Ts):  # pragma: no cover - compiled
    """:func:`afdmpc.models._pitch_closed_form` in the layout of :func:`pack_point` (``n = p = 2``).

    ``ok`` is False where the closed form does not apply (out of its range, or outside the
    family's domain): the caller then takes the reference path, which raises or uses the ``expm``.
    """
    packed = np.zeros(4 + 2 + 2 + 1 + 8 + 4 + 4 + 2)
    if not (math.isfinite(zeta) and math.isfinite(omega)) or not omega > 0.0:
        return packed, False
    omega2 = omega * omega
    damping = 2.0 * zeta * omega
    if not (math.isfinite(omega2) and math.isfinite(damping)):
        return packed, False
    a = omega * Ts
    sigma = -zeta * a
    z = (zeta * zeta - 1.0) * a * a
    if not (abs(sigma) <= _PITCH_CLOSED_SIGMA and abs(z) <= _PITCH_CLOSED_Z):
        return packed, False
    if z < 0.0:
        w = math.sqrt(-z)
        half = math.sin(0.5 * w)
        c_minus_1 = -2.0 * half * half
        S = math.sin(w) / w if w > 1e-8 else 1.0 + z / 6.0
    else:
        w = math.sqrt(z)
        half = math.sinh(0.5 * w)
        c_minus_1 = 2.0 * half * half
        S = math.sinh(w) / w if w > 1e-8 else 1.0 + z / 6.0
    C = 1.0 + c_minus_1
    if abs(z) < 0.1:
        T = 0.0
        for coefficient in _T_SERIES:
            T = T * z + coefficient
    else:
        T = (C - S) / (2.0 * z)
    growth = math.exp(sigma)
    em1 = math.expm1(sigma)
    n10 = -omega * a
    A00 = growth * (C - S * sigma)
    A01 = growth * S * Ts
    A10 = growth * S * n10
    A11 = growth * (C + S * sigma)
    if abs(A00 - 1.0) < 0.5:
        B0 = -(em1 + c_minus_1 + em1 * c_minus_1) + growth * S * sigma
    else:
        B0 = 1.0 - A00
    dsigma = (-a, -zeta * Ts)
    dz = (2.0 * zeta * a * a, 2.0 * (zeta * zeta - 1.0) * a * Ts)
    dN = ((a, 0.0, 0.0, -a), (zeta * Ts, 0.0, -2.0 * a, -zeta * Ts))
    packed[0] = A00
    packed[1] = A01
    packed[2] = A10
    packed[3] = A11
    packed[4] = B0
    packed[5] = -A10
    packed[6] = 1.0
    total = A00 + A01 + A10 + A11 + B0
    for j in range(2):
        dC = 0.5 * S * dz[j]
        dS = T * dz[j]
        m00, m01, m10, m11 = dN[j]
        d00 = dsigma[j] * A00 + growth * (dC - dS * sigma + S * m00)
        d01 = dsigma[j] * A01 + growth * (dS * Ts + S * m01)
        d10 = dsigma[j] * A10 + growth * (dS * n10 + S * m10)
        d11 = dsigma[j] * A11 + growth * (dC + dS * sigma + S * m11)
        packed[9 + 4 * j] = d00
        packed[10 + 4 * j] = d01
        packed[11 + 4 * j] = d10
        packed[12 + 4 * j] = d11
        packed[17 + 2 * j] = -d00  # dB = -dA[:, :, 0]
        packed[18 + 2 * j] = -d10
        total += d00 + d01 + d10 + d11
    return packed, math.isfinite(total)


@njit(cache=True)
def pitch_fit(zeta, omega, Ts, uy, L, rho_x):  # pragma: no cover - compiled
    """:func:`point_fit` at the pitch actuator's point ``(zeta, omega)`` from its closed form.

    The status is :data:`FAILED` also where the closed form does not apply.
    """
    packed, ok = _pitch_packed(zeta, omega, Ts)
    if not ok:
        return FAILED, math.nan, np.zeros(2), np.zeros(L), np.zeros((L, 2)), 0.0, False, False
    return point_fit(packed, 2, 2, 1.0, uy, L, rho_x)


_WARMED = False


def warm_up() -> None:
    """Compile (or load from the cache) :func:`point_fit` for the argument types of the search."""
    global _WARMED
    if _WARMED:
        return
    n, p, L = 2, 2, 3
    packed = np.concatenate((np.array([0.9, 0.1, -0.2, 0.8, 0.1, 0.2, 1.0, 0.0, 0.0]),
                             np.linspace(0.0, 0.1, p * n * n + 2 * p * n + p)))
    uy = np.array([0.1, -0.2, 0.3, 0.05, 0.02, -0.01])
    point_fit(packed, n, p, 1.0, uy, L, 1.0)  # inactive ball
    point_fit(packed, n, p, 1.0, uy, L, 1e-3)  # active ball: the secular equation
    point_fit(packed, n, p, 2.0, uy, L, math.inf)
    pitch_fit(0.6, 30.0, 0.01, uy, L, 1.0)
    pitch_fit(0.6, -1.0, 0.01, uy, L, 1.0)
    warm_up_search()
    _WARMED = True


# ---------------------------------------------------------------------- the search of the pitch actuator
#: :data:`afdmpc.identification._SEARCH_RTOL`.
_SEARCH_RTOL = 1e-10
#: Status of :func:`pitch_search` when an evaluation left the compiled path (the caller searches again by numpy).
ABORTED = 2


@njit(cache=True)
def _secular_root_pair(s0, s1, a0, a1, radius, norm_ls):  # pragma: no cover - compiled
    """:func:`afdmpc.identification._secular_root_pair`, compiled (the same operations)."""
    eps = 2.220446049250313e-16
    inverse_radius = 1.0 / radius
    lower = 0.0
    upper = math.sqrt(a0 * a0 + a1 * a1) * inverse_radius
    lam = 0.0
    f = 1.0 / norm_ls - inverse_radius
    y0 = a0 / s0
    y1 = a1 / s1
    tol = 4.0 * eps
    for _ in range(200):
        q0 = y0 * y0
        q1 = y1 * y1
        phi = q0 + q1
        derivative = (q0 / (s0 + lam) + q1 / (s1 + lam)) / (phi * math.sqrt(phi))
        if f < 0.0:
            if lam > lower:
                lower = lam
        elif lam < upper:
            upper = lam
        step = -f / derivative if derivative > 0.0 else math.inf
        candidate = lam + step
        if not (lower <= candidate <= upper) or not math.isfinite(candidate):
            candidate = 0.5 * (lower + upper)
        if f == 0.0 or abs(step) <= tol * lam or upper - lower <= tol * upper:
            if lower <= candidate <= upper:
                lam = candidate
            break
        lam = candidate
        y0 = a0 / (s0 + lam)
        y1 = a1 / (s1 + lam)
        f = 1.0 / math.sqrt(y0 * y0 + y1 * y1) - inverse_radius
    return lam


@njit(cache=True)
def _model_eigen(JJ, S):  # pragma: no cover - compiled
    """:func:`afdmpc.identification._model_eigen` of two parameters: ``ok``, eigenvalues, vectors."""
    kappa = np.zeros(2)
    Q = np.zeros((2, 2))
    a = JJ[0, 0] + S[0, 0]
    b = 0.5 * ((JJ[0, 1] + S[0, 1]) + (JJ[1, 0] + S[1, 0]))
    c = JJ[1, 1] + S[1, 1]
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
        return False, kappa, Q
    mean = 0.5 * (a + c)
    radius = math.hypot(0.5 * (a - c), b)
    large = mean + radius if mean >= 0.0 else mean - radius
    other = (a * c - b * b) / large if large != 0.0 else 0.0
    if mean >= 0.0:
        kappa[0], kappa[1] = other, large
    else:
        kappa[0], kappa[1] = large, other
    phi = 0.5 * math.atan2(2.0 * b, a - c)
    cos = math.cos(phi)
    sin = math.sin(phi)
    Q[0, 0], Q[0, 1], Q[1, 0], Q[1, 1] = -sin, cos, cos, sin
    return True, kappa, Q


@njit(cache=True)
def _ball_model_step(Q, kappa, mu, offset, g, radius):  # pragma: no cover - compiled
    """:func:`afdmpc.identification._ball_model_step` of two parameters."""
    k = kappa + mu
    offset_q = Q.T.copy().dot(offset)
    g_q = Q.T.copy().dot(g)
    beta = k * offset_q - g_q
    k_min = k[0]
    scale = max(abs(k[1]), 1e-300)
    if k_min > 1e-12 * scale:
        y = beta / k
        norm = math.sqrt(np.dot(y, y))
        shift = 0.0
    else:
        shift = 1e-12 * scale - k_min
        y = beta / (k + shift)
        norm = math.sqrt(np.dot(y, y))
        if norm <= radius:
            if radius > 0.0:
                y = y.copy()
                sign = y[0] if y[0] != 0.0 else 1.0
                y[0] += math.copysign(math.sqrt(max(radius * radius - (norm * norm - y[0] * y[0]), 0.0)) - abs(y[0]),
                                      sign)
            norm = radius + 1.0
            shift = math.nan
    if norm > radius and not math.isnan(shift):
        if radius == 0.0:
            y = np.zeros_like(y)
        else:
            k_shifted = k + shift
            lam = _secular_root_pair(k_shifted[0], k_shifted[1], beta[0], beta[1], radius, norm)
            y = beta / (k_shifted + lam)
            norm_y = math.sqrt(np.dot(y, y))
            if norm_y > 0.0:
                y = y * (radius / norm_y)
    z = Q.dot(y)
    delta_q = y - offset_q
    predicted = -(np.dot(g_q, delta_q) + 0.5 * np.dot(kappa * delta_q, delta_q))
    return z, predicted


@njit(cache=True)
def _secant_update(S, s, y_sharp):  # pragma: no cover - compiled
    """:func:`afdmpc.identification._secant_update`, compiled."""
    d = y_sharp - S.dot(s)
    ds = np.dot(d, s)
    if not abs(ds) > 1e-8 * math.sqrt(np.dot(d, d) * np.dot(s, s)) or not math.isfinite(ds):
        return S
    updated = S + np.outer(d, d) / ds
    return updated if math.isfinite(updated.sum()) else S


@njit(cache=True)
def pitch_search(theta, f, r, x0, J0, jacobian_ok, S, centre, radius, max_iter, f_floor, Ts, uy, L,
                 rho_x):  # pragma: no cover - compiled
    r""":func:`afdmpc.identification._ball_search` of the pitch actuator's vicinity, every evaluation compiled.

    Starts at ``theta`` with its fit (``f = V_M``, the residual ``r``, ``x0``) and the Jacobian
    ``J0`` of :func:`pitch_fit` there (or forward differences where ``jacobian_ok`` is False),
    ``S`` the secant term to start from.  Returns ``(status, theta, f, x0, r, S)``: status
    :data:`OK`, or :data:`ABORTED` when an evaluation left the closed form's range (the caller then
    runs the numpy search from the same start).
    """
    eps = 2.220446049250313e-16
    J = J0.copy()
    have_previous = False
    previous_theta = theta.copy()
    previous_J = J0.copy()
    mu = 0.0
    for _ in range(max_iter):
        if f <= f_floor:
            break
        if not jacobian_ok:  # forward differences (backwards where forward fails)
            J = np.empty((L, 2))
            failed = False
            for j in range(2):
                h = 1e-7 * max(1.0, abs(theta[j]))
                step_theta = theta.copy()
                step_theta[j] += h
                status, vm, _, r_step, _, _, _, _ = pitch_fit(step_theta[0], step_theta[1], Ts, uy, L, rho_x)
                if status != OK:
                    return ABORTED, theta, f, x0, r, S
                if not math.isfinite(vm):
                    step_theta[j] = theta[j] - h
                    h = -h
                    status, vm, _, r_step, _, _, _, _ = pitch_fit(step_theta[0], step_theta[1], Ts, uy, L, rho_x)
                    if status != OK:
                        return ABORTED, theta, f, x0, r, S
                    if not math.isfinite(vm):
                        failed = True
                        break
                for t in range(L):
                    J[t, j] = (r_step[t] - r[t]) / h
            if failed:
                break
        g = J.T.copy().dot(r)
        if have_previous:
            S = _secant_update(S, theta - previous_theta, (J - previous_J).T.copy().dot(r))
        JJ = J.T.copy().dot(J)
        scale = JJ[0, 0] + JJ[1, 1]
        if not scale > 0.0 or not math.isfinite(scale):
            break
        ok, kappa, Q = _model_eigen(JJ, S)
        if not ok:
            S = np.zeros((2, 2))
            ok, kappa, Q = _model_eigen(JJ, S)
            if not ok:
                break
        offset = theta - centre
        step_tol = 4.0 * eps * (1.0 + math.sqrt(np.dot(theta, theta)))
        half_f2 = 0.5 * f * f
        improved = False
        done = False
        for _attempt in range(10):
            z, predicted = _ball_model_step(Q, kappa, mu, offset, g, radius)
            candidate = centre + z
            step = candidate - theta
            if math.sqrt(np.dot(step, step)) <= step_tol or predicted <= _SEARCH_RTOL * 2.0 * half_f2:
                done = True
                break
            status, vm, x0_new, r_new, J_new, _, _, ok_new = pitch_fit(candidate[0], candidate[1], Ts, uy, L, rho_x)
            if status != OK:
                return ABORTED, theta, f, x0, r, S
            if math.isfinite(vm) and vm < f:
                achieved = half_f2 - 0.5 * vm * vm
                previous_theta, previous_J = theta, J
                have_previous = True
                theta = candidate
                f, x0, r, J, jacobian_ok = vm, x0_new, r_new, J_new, ok_new
                mu = 0.0 if achieved >= 0.25 * predicted else 0.1 * mu
                done = achieved <= _SEARCH_RTOL * f * f
                improved = True
                break
            if S[0, 0] != 0.0 or S[0, 1] != 0.0 or S[1, 0] != 0.0 or S[1, 1] != 0.0:
                S = np.zeros((2, 2))
                ok, kappa, Q = _model_eigen(JJ, S)
                if not ok:
                    break
                continue
            mu = max(10.0 * mu, 1e-8 * scale)
        if done or not improved:
            break
    return OK, theta, f, x0, r, S


def warm_up_search() -> None:
    """Compile (or load) :func:`pitch_search` for the argument types of the search."""
    L = 4
    uy = np.array([0.1, -0.2, 0.3, 0.1, 0.0, 0.004, 0.02, 0.05])
    theta, centre = np.array([0.6, 20.0]), np.array([0.6, 20.0])
    for rho_x in (50.0, 1e-3):
        status, vm, x0, r, J, _, _, ok = pitch_fit(theta[0], theta[1], 0.01, uy, L, rho_x)
        for jacobian_ok in (ok, False):
            pitch_search(theta.copy(), vm, r, x0, J, jacobian_ok, np.zeros((2, 2)), centre, 2.0, 20, 1e-14,
                         0.01, uy, L, rho_x)
