r"""Identification of the operating mode and state estimation (Section 2, eqs. 2-3).

The fit of a model ``P_theta`` to the window ``u_b = [u(t-L) .. u(t-1)]``,
``y_b = [y(t-L) .. y(t-1)]`` (``L = min(T_b, t)``) is eq. (2),

.. math::

    V_M(\theta) = \min_{x_0, \mathbf{d}} \|\mathbf{d}\|_2 \quad \text{s.t.} \quad
    \mathbf{y}_b = F_L x_0 + G_L \mathbf{u}_b + H_L \mathbf{d}, \quad \|x_0\|_2 \le \rho_x .

Since ``H_L`` is invertible, ``d = e - W x_0`` with ``e = H_L^{-1}(y_b - G_L u_b)`` and
``W = H_L^{-1} F_L``, so ``V_M`` is the value of a ball-constrained least-squares problem,
solved exactly by :func:`ball_constrained_lsq` (SVD of ``W``, then the secular equation of the
Lagrange multiplier solved to machine precision).  ``W`` depends only on the model and ``L``:
:class:`Identifier` precomputes it, its SVD, ``H_L^{-1} G_L`` and the maps that carry the fitted
``(x_0, d)`` to the state at time ``t``, for every finite mode and every ``L = 1 .. T_b``.  The
mode estimate is eq. (3) with the tie rule of docs/conventions.rst: when the best ``V_M`` is within
``tie_tol`` of the current mode's, the current mode stays.

State estimate: ``x_hat(t) = A^L x_0 + sum_k A^{L-1-k} (B u_k + E d_k)``, the fitted model's
state at time ``t`` (start from the fitted ``x_0`` at ``t-L``, drive with the window's inputs and
the fitted disturbances).

Several inputs and outputs
--------------------------
For a bank of models with ``m`` inputs and ``p`` outputs the windows are arrays of shape
``(L, m)`` and ``(L, p)`` (row ``k`` is time ``t-L+k``); they are stacked by time, then channel
(``u_window.reshape(-1)``), the ordering of :meth:`afdmpc.models.LTIModel.lift`, and
``e = H_L^{-1}(y - G_L u)``, ``W = H_L^{-1} F_L`` are formed by block triangular solves
(:class:`afdmpc.models.BlockTriangularSolver`).  The fit is the same exact ball-constrained
least-squares problem, with ``L p`` rows.  A missing sample is one non-finite entry: it drops
that channel's row at that time, the other channels of the same time stay.  The fitted
disturbances are returned as ``(L, p)`` arrays.  A SISO bank keeps 1-d windows.

Missing samples
---------------
A non-finite ``y`` (NaN or inf) in the window is a missing sample.  Its row of the lifted
equations is dropped, but the disturbance still acts at that time, so

.. math::

    V_M = \min \|\mathbf{d}\|_2 \quad \text{s.t.} \quad
    \mathbf{y}_o = F_o x_0 + G_o \mathbf{u} + H_o \mathbf{d}, \quad \|x_0\|_2 \le \rho_x ,

with ``F_o, G_o, H_o`` the observed rows (``H_o`` has full row rank).  For fixed ``x_0`` the
minimum-norm ``d`` is ``H_o' (H_o H_o')^{-1} (y_o - F_o x_0 - G_o u)`` and its norm is
``||Lc^{-1}(y_o - F_o x_0 - G_o u)||`` with ``Lc Lc' = H_o H_o'``.  Hence ``V_M`` is again a
ball-constrained least-squares problem with ``e = Lc^{-1}(y_o - G_o u)``, ``W = Lc^{-1} F_o``.
``Lc`` is obtained as ``R'`` from the QR factorisation ``H_o' = Q R`` (no squared condition
number), and then the minimum-norm disturbance is simply ``d = Q (e - W x_0)``.  With nothing
missing this reduces to the triangular form above (``Lc = H_L`` up to signs).  Windows with gaps
are rare and computed on the fly.

When every sample of the window is missing there is nothing to fit: ``V_M = 0`` for every mode,
the current mode stays, and the state estimate is propagated open loop with ``d = 0``: from the
previous estimate, ``x_hat = A x_hat_prev + B u(t-1)``, when ``previous`` (the fit of the previous
sample) is given, else from ``x_0 = 0`` at ``t - L``.

Inputs are what the controller applied: a non-finite ``u`` raises
:class:`~afdmpc.errors.ProblemError`.

Vicinities
----------
For a mode that is a ball ``||theta - theta_n|| <= rho_theta`` of a family, ``theta_hat``
minimises ``V_M`` over the ball (eq. 3 restricted to ``Theta_n``) by a trust-region Newton
(variable-projection) search on the residual ``d(theta)``: every step minimises the quadratic
model ``g'delta + delta' (J'J + S) delta / 2`` exactly inside the ball (the ball is the trust
region), with ``S`` a secant estimate of the second-order term Gauss-Newton neglects (so the
convergence is superlinear where the residual is not small, as on the ball's edge), and is
accepted only when it lowers ``V_M``; the search stops when the model promises a relative
decrease of ``V_M`` below ``1e-10``.  It is warm-started from the previous estimate (and its
``S``), or the nominal parameter, whichever fits better, is local, and never raises on data: if
the search fails, the best point evaluated so far is returned.  For a family that offers its matrices
(:func:`~afdmpc.models.family_point`, as :func:`~afdmpc.models.pitch_actuator_family` does) and
has ``E = 0``, the search lifts ``F_L, G_L`` from the point's ``A, B, C`` without building a
model, and its Jacobian is exact (the derivatives of the lifted matrices in ``theta``, carried
through the ball-constrained fit); otherwise the family's models are lifted and the Jacobian is
a forward difference.  The lifted data are kept by ``theta`` across iterations and samples.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray
from scipy.linalg.blas import dtrsv

from .errors import AfdmpcError, ModelError, ProblemError, SettingsError
from .models import BlockTriangularSolver, LTIModel, Mode, ModelBank
from .settings import MAX_WINDOW, RHO_X_MIN

__all__ = [
    "BallLSQ",
    "SVDFactors",
    "svd_factors",
    "ball_constrained_lsq",
    "ball_constrained_lsq_svd",
    "IdentificationSettings",
    "Identification",
    "Identifier",
    "prediction_gain",
    "prediction_covariance",
]

_EPS = np.finfo(float).eps


# ---------------------------------------------------------------------- ball-constrained LSQ
@dataclass(frozen=True, eq=False)
class BallLSQ:
    r"""Solution of :math:`\min_x \|e - W x\|_2` s.t. :math:`\|x\|_2 \le \rho`.

    Attributes
    ----------
    x : ndarray, shape (n,)
        The minimiser (the minimum-norm one when the constraint is inactive and ``W`` is rank
        deficient).
    residual : float
        ``||e - W x||``, the optimal value.
    active : bool
        True when the unconstrained minimum-norm solution lies outside the ball (then
        ``||x|| = rho``).
    multiplier : float
        The Lagrange multiplier ``lambda >= 0`` of ``(W'W + lambda I) x = W'e``; 0 when inactive,
        ``inf`` when ``rho = 0`` and the constraint is active (no finite multiplier exists there).
    residual_vector : ndarray, shape (m,)
        ``e - W x``.
    """

    x: NDArray[np.float64]
    residual: float
    active: bool
    multiplier: float
    residual_vector: NDArray[np.float64] = field(repr=False)


@dataclass(frozen=True, eq=False)
class SVDFactors:
    """The thin SVD of ``W`` restricted to its numerical rank: ``W ~ U diag(s) Vt``.

    Singular values below ``max(m, n) * eps * s_max`` count as zero.
    """

    W: NDArray[np.float64]
    U: NDArray[np.float64]
    s: NDArray[np.float64]
    Vt: NDArray[np.float64]
    #: The transposed views ``U'`` and ``V`` (made once: the per-step fit uses them every sample).
    Ut: NDArray[np.float64] = field(init=False, repr=False)
    V: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "Ut", self.U.T)
        object.__setattr__(self, "V", self.Vt.T)

    @property
    def rank(self) -> int:
        return self.s.shape[0]


def svd_factors(W: ArrayLike) -> SVDFactors:
    """The numerical-rank SVD of ``W`` for :func:`ball_constrained_lsq_svd` (compute it once per ``W``)."""
    W = _finite_matrix(W, "W")
    return _svd_factors(W)


def _svd_factors(W: NDArray[np.float64]) -> SVDFactors:
    m, n = W.shape
    if m == 0 or n == 0:
        return SVDFactors(W, np.zeros((m, 0)), np.zeros(0), np.zeros((0, n)))
    U, s, Vt = scipy.linalg.svd(W, full_matrices=False, lapack_driver="gesdd")
    if not np.all(np.isfinite(s)):  # gesdd can fail silently on hard matrices; gesvd is robust
        U, s, Vt = scipy.linalg.svd(W, full_matrices=False, lapack_driver="gesvd")
    rank = int(np.sum(s > max(m, n) * _EPS * s[0])) if s[0] > 0.0 else 0
    return SVDFactors(W, np.ascontiguousarray(U[:, :rank]), s[:rank].copy(),
                      np.ascontiguousarray(Vt[:rank]))


def _finite_matrix(W: Any, name: str) -> NDArray[np.float64]:
    try:
        array = np.asarray(W, dtype=float)
    except (TypeError, ValueError):
        raise ProblemError(f"{name}: expected a real matrix") from None
    if array.ndim != 2:
        raise ProblemError(f"{name}: expected a 2-d array, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ProblemError(f"{name}: all entries must be finite")
    return array


def _check_rhs(e: Any, m: int, radius: Any) -> tuple[NDArray[np.float64], float]:
    e = np.asarray(e, dtype=float)
    if e.shape != (m,):
        raise ProblemError(f"e: expected shape ({m},) (one entry per row of W), got {e.shape}")
    if not np.all(np.isfinite(e)):
        raise ProblemError("e: all entries must be finite")
    try:
        radius = float(radius)
    except (TypeError, ValueError):
        raise ProblemError(f"radius: expected a real number >= 0, got {radius!r}") from None
    if math.isnan(radius) or radius < 0.0:
        raise ProblemError(f"radius: must be >= 0 (inf for no constraint), got {radius}")
    return e, radius


def ball_constrained_lsq(W: ArrayLike, e: ArrayLike, radius: float) -> BallLSQ:
    r"""Exact solution of :math:`\min_x \|e - W x\|_2` s.t. :math:`\|x\|_2 \le \rho` (the fit of eq. 2).

    With the SVD ``W = U S V'`` and ``c = U' e``: if the minimum-norm least-squares solution
    ``V S^+ c`` lies in the ball it is the answer (``active = False``).  Otherwise the solution is
    ``x(lambda) = V (S^2 + lambda I)^{-1} S c`` with ``lambda > 0`` the root of the secular
    equation ``||x(lambda)|| = rho``, found by safeguarded Newton iterations on
    ``1/||x(lambda)|| - 1/rho`` (concave and nearly linear, so Newton converges monotonically)
    inside the bracket ``[0, ||S c|| / rho]``, to machine precision.

    The problem is convex (``W'W`` is positive semidefinite), so the trust-region "hard case"
    reduces to two benign situations, both handled: ``e`` orthogonal to some (even the leading)
    left singular vectors simply drops those terms from the secular function, and a
    rank-deficient ``W`` whose minimum-norm solution lies in the ball has many minimisers, of
    which the minimum-norm one is returned.  ``rho = 0`` gives ``x = 0``.

    Parameters
    ----------
    W : array_like, shape (m, n)
    e : array_like, shape (m,)
    radius : float
        ``rho >= 0``; ``inf`` for an unconstrained problem.

    See Also
    --------
    ball_constrained_lsq_svd : the same from a precomputed SVD (the per-step path).
    """
    W = _finite_matrix(W, "W")
    e, radius = _check_rhs(e, W.shape[0], radius)
    return _ball_lsq(_svd_factors(W), e, radius)


def ball_constrained_lsq_svd(factors: SVDFactors, e: ArrayLike, radius: float) -> BallLSQ:
    """:func:`ball_constrained_lsq` with the SVD of ``W`` precomputed by :func:`svd_factors`."""
    if not isinstance(factors, SVDFactors):
        raise ProblemError("factors: expected SVDFactors (from svd_factors(W)),"
                           f" got {type(factors).__name__}")
    e, radius = _check_rhs(e, factors.W.shape[0], radius)
    return _ball_lsq(factors, e, radius)


def _ball_lsq(factors: SVDFactors, e: NDArray[np.float64], radius: float) -> BallLSQ:
    return BallLSQ(*_ball_lsq_parts(factors, e, radius))


def _ball_lsq_fast(factors: SVDFactors, e: NDArray[np.float64], radius: float) -> BallLSQ:
    """:func:`_ball_lsq` without the frozen ``__init__`` (the vicinity search's many fits)."""
    x, residual, active, multiplier, residual_vector = _ball_lsq_parts(factors, e, radius)
    solution = object.__new__(BallLSQ)
    solution.__dict__.update(x=x, residual=residual, active=active, multiplier=multiplier,
                             residual_vector=residual_vector)
    return solution


def _ball_lsq_parts(factors: SVDFactors, e: NDArray[np.float64],
                    radius: float) -> tuple[NDArray[np.float64], float, bool, float, NDArray[np.float64]]:
    """:func:`_ball_lsq` as the tuple ``(x, residual, active, multiplier, residual_vector)`` (the per-step path).

    ``ndarray.dot`` rather than ``@``: the same BLAS call (bit for bit) at half the overhead on these tiny arrays.
    """
    s = factors.s
    c = factors.Ut.dot(e)
    y_ls = c / s
    norm_ls = math.sqrt(y_ls.dot(y_ls))
    if norm_ls <= radius:
        y, active, multiplier = y_ls, False, 0.0
    elif radius == 0.0:
        y, active, multiplier = np.zeros_like(y_ls), True, math.inf
    else:
        a = s * c
        s2 = s * s
        multiplier = _secular_root(s2, a, radius, norm_ls)
        y = a / (s2 + multiplier)
        norm_y = math.sqrt(y.dot(y))
        if norm_y > 0.0:
            y = y * (radius / norm_y)  # removes the last ulp of infeasibility
        active = True
    x = factors.V.dot(y)
    residual_vector = e - factors.W.dot(x)
    return x, math.sqrt(residual_vector.dot(residual_vector)), active, multiplier, residual_vector


def _secular_root(s2: NDArray[np.float64], a: NDArray[np.float64], radius: float, norm_ls: float) -> float:
    """The root ``lambda > 0`` of ``1/||x(lambda)|| = 1/radius``, ``x_i = a_i / (s2_i + lambda)``."""
    inverse_radius = 1.0 / radius
    lower = 0.0
    upper = math.sqrt(float(a @ a)) * inverse_radius  # there ||x|| <= ||a|| / lambda = radius
    lam = 0.0
    f = 1.0 / norm_ls - inverse_radius  # < 0: x(0) lies outside the ball
    y = a / s2
    for _ in range(200):
        phi = float(y @ y)
        # f' = phi^{-3/2} sum y_i^2 / (s2_i + lambda) > 0
        derivative = float((y * y) @ (1.0 / (s2 + lam))) / (phi * math.sqrt(phi))
        if f < 0.0:
            lower = max(lower, lam)
        else:
            upper = min(upper, lam)
        step = -f / derivative if derivative > 0.0 else math.inf
        candidate = lam + step
        if not (lower <= candidate <= upper) or not math.isfinite(candidate):
            candidate = 0.5 * (lower + upper)
        # Converged when the step or the bracket is down to a few ulps of lambda (f is then
        # evaluated at its own round-off level and Newton can only dither between neighbours).
        if f == 0.0 or abs(step) <= 4.0 * _EPS * lam or upper - lower <= 4.0 * _EPS * upper:
            if lower <= candidate <= upper:
                lam = candidate
            break
        lam = candidate
        y = a / (s2 + lam)
        f = 1.0 / math.sqrt(float(y @ y)) - inverse_radius
    return lam


# ---------------------------------------------------------------------- settings and result
@dataclass(frozen=True)
class IdentificationSettings:
    """Settings of the fit (2) and the mode selection (3).

    Attributes
    ----------
    window
        ``T_b >= 1``, the longest identification window.
    rho_x
        Radius of the initial-state ball in (2), > 0 (``inf`` allowed: unconstrained).
    tie_tol
        The tie rule of docs/conventions.rst: the current mode stays when the best ``V_M`` is within
        ``tie_tol`` of its own.
    vicinity_max_iter
        Iterations of the vicinity search per fit: Jacobians, each with one fit per step tried (a
        family with a fast path differentiates exactly; else ``n_parameters`` more fits for the
        forward differences).
    """

    window: int
    rho_x: float
    tie_tol: float = 1e-9
    vicinity_max_iter: int = 25

    def __post_init__(self) -> None:
        if isinstance(self.window, bool) or not isinstance(self.window, int | np.integer) or self.window < 1:
            raise SettingsError(f"window: T_b must be an integer >= 1, got {self.window!r}")
        if self.window > MAX_WINDOW:
            raise SettingsError(f"window: T_b must be at most {MAX_WINDOW} (the documented limit), got {self.window}")
        object.__setattr__(self, "window", int(self.window))
        for name in ("rho_x", "tie_tol"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise SettingsError(f"{name}: expected a real number, got {getattr(self, name)!r}") from None
            object.__setattr__(self, name, value)
        if math.isnan(self.rho_x) or self.rho_x < RHO_X_MIN:
            raise SettingsError(f"rho_x: the initial-state radius must be at least {RHO_X_MIN:g} "
                                f"(below it the fit (2) underflows), got {self.rho_x}")
        if not math.isfinite(self.tie_tol) or self.tie_tol < 0.0:
            raise SettingsError(f"tie_tol: must be finite and >= 0, got {self.tie_tol}")
        max_iter = self.vicinity_max_iter
        if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 0:
            raise SettingsError(f"vicinity_max_iter: must be an integer >= 0, got {self.vicinity_max_iter!r}")


def _readonly(array: NDArray[np.float64]) -> NDArray[np.float64]:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


def _freeze(array: NDArray[np.float64]) -> None:
    """Make an array that nothing else holds read-only in place (no copy)."""
    array.setflags(write=False)


@dataclass(frozen=True, eq=False)
class Identification:
    """The fit of every mode at one time ``t`` (eqs. 2-3).

    Attributes
    ----------
    vm : ndarray, shape (N,)
        ``V_M`` of every mode (the minimum over the vicinity for a vicinity mode).
    mode : int
        The selected mode (eq. 3 with the tie rule).
    x_hat : ndarray
        State estimate of the selected mode's fitted model at ``t``.
    x_hats : tuple of ndarray
        State estimate of every mode's fitted model at ``t``.
    models : tuple of LTIModel
        The fitted model of every mode (``family(theta_hat)`` for a vicinity).
    thetas : tuple of (ndarray or None)
        The parameter of every mode's fitted model (None when the model has none).
    theta_hat : ndarray or None
        ``thetas[mode]``.
    missing : int
        Number of missing (non-finite) output entries in the window (one per channel and time).
    x0s : tuple of ndarray
        The fitted initial state ``x_0`` at ``t - L`` of every mode (zeros when nothing was fitted).
    disturbances : tuple of ndarray
        The fitted (minimum-norm) disturbance ``d`` over the window of every mode; ``||d|| = V_M``.
    window : int
        ``L``, the window length used (0 for the prior).
    """

    vm: NDArray[np.float64]
    mode: int
    x_hat: NDArray[np.float64]
    x_hats: tuple[NDArray[np.float64], ...]
    models: tuple[LTIModel, ...]
    thetas: tuple[NDArray[np.float64] | None, ...]
    theta_hat: NDArray[np.float64] | None
    missing: int = 0
    x0s: tuple[NDArray[np.float64], ...] = ()
    disturbances: tuple[NDArray[np.float64], ...] = ()
    window: int = 0

    @property
    def N(self) -> int:
        return self.vm.shape[0]

    @property
    def model(self) -> LTIModel:
        """The selected mode's fitted model."""
        return self.models[self.mode]


def _identification(vm: NDArray[np.float64], mode: int, x_hat: NDArray[np.float64],
                    x_hats: tuple[NDArray[np.float64], ...], models: tuple[LTIModel, ...],
                    thetas: tuple[NDArray[np.float64] | None, ...], theta_hat: NDArray[np.float64] | None,
                    missing: int, x0s: tuple[NDArray[np.float64], ...],
                    disturbances: tuple[NDArray[np.float64], ...], window: int) -> Identification:
    """``Identification(...)`` of every field, without the frozen ``__init__``'s eleven ``object.__setattr__``.

    The per-step path: the instance is the same (a frozen dataclass without ``__post_init__``; its
    fields written once into its ``__dict__``).
    """
    ident = object.__new__(Identification)
    ident.__dict__.update(vm=vm, mode=mode, x_hat=x_hat, x_hats=x_hats, models=models, thetas=thetas,
                          theta_hat=theta_hat, missing=missing, x0s=x0s, disturbances=disturbances, window=window)
    return ident


# ---------------------------------------------------------------------- per-(mode, L) data
@dataclass(frozen=True, eq=False)
class _WindowData:
    """Everything of the fit (2) that depends on the model and ``L`` only."""

    H_fortran: NDArray[np.float64] | None  # None when H_L = D_d I
    D_d: float
    HiG: NDArray[np.float64]  # H_L^{-1} G_L
    factors: SVDFactors  # SVD of W = H_L^{-1} F_L
    # None in the throw-away data of a vicinity search, which needs V_M only:
    A_power: NDArray[np.float64] | None  # A^L
    P_u: NDArray[np.float64] | None  # columns A^{L-1-k} B
    P_d: NDArray[np.float64] | None  # columns A^{L-1-k} E; None when E = 0
    solver: BlockTriangularSolver | None = None  # H_L of a model with m or p > 1 (None: H_L = I)


def _propagators(model: LTIModel, L: int) -> tuple[NDArray, NDArray, NDArray | None]:
    """``A^L`` and the maps of the window's inputs and disturbances to ``x(t)``."""
    if not model.is_siso:
        return _block_propagators(model, L)
    n = model.n_states
    P_u = np.empty((n, L))
    P_d = np.empty((n, L)) if not model.disturbance_is_static else None
    A, B, E = model.A, model.B, model.E
    power = np.eye(n)  # A^{L-1-k}, built from k = L-1 down
    for k in range(L - 1, -1, -1):  # ndarray.dot: the BLAS call of ``@`` (bit for bit), less overhead
        P_u[:, k] = power.dot(B)
        if P_d is not None:
            P_d[:, k] = power.dot(E)
        power = power.dot(A)
    return power, P_u, P_d


def _block_propagators(model: LTIModel, L: int) -> tuple[NDArray, NDArray, NDArray | None]:
    """:func:`_propagators` in block form: ``P_u`` (n, L m), ``P_d`` (n, L p), blocks by time."""
    A, B, _, _, E, _ = model.matrices
    n, m, p = model.n_states, model.n_inputs, model.n_outputs
    P_u = np.empty((n, L * m))
    P_d = np.empty((n, L * p)) if not model.disturbance_is_static else None
    power = np.eye(n)
    for k in range(L - 1, -1, -1):
        P_u[:, k * m:(k + 1) * m] = power @ B
        if P_d is not None:
            P_d[:, k * p:(k + 1) * p] = power @ E
        power = power @ A
    return power, P_u, P_d


#: Largest memory the fit's per-window data may take (checked before allocating, like
#: :data:`~afdmpc.discrimination.MAX_DISCRIMINATION_BYTES`).
MAX_IDENTIFICATION_BYTES = 2**30


def identification_bytes(n_models: int, window: int) -> int:
    """Bytes of the window data an :class:`Identifier` precomputes for the fit (2).

    Per mode, one window of every length ``L = 1 .. T_b``, each with up to three ``L x L``
    matrices (``G_L``, ``H_L`` and ``H_L^{-1} G_L``) in float64: ``3 T_b (T_b + 1)(2 T_b + 1) / 6``
    floats per mode.
    """
    return 8 * 3 * n_models * window * (window + 1) * (2 * window + 1) // 6


def _window_data(model: LTIModel, L: int, warn: bool = True, with_state: bool = True) -> _WindowData:
    lifted = model.lift(L, warn=warn)
    if not all(np.all(np.isfinite(M)) for M in (lifted.F, lifted.G, lifted.H)):
        raise ModelError(f"model {model.name!r}: the window of {L} samples overflows (the powers of A "
                         "or the gains exceed a float)", field="A")
    if not model.is_siso:
        return _block_window_data(model, L, warn, with_state)
    if model.disturbance_is_static:
        H_fortran = None
        W = lifted.F / model.D_d
        HiG = lifted.G / model.D_d
    else:
        H_fortran = np.asfortranarray(lifted.H)
        W = scipy.linalg.solve_triangular(lifted.H, lifted.F, lower=True)
        HiG = scipy.linalg.solve_triangular(lifted.H, lifted.G, lower=True)
    if not (np.all(np.isfinite(W)) and np.all(np.isfinite(HiG))):  # before the SVD, which would raise
        raise ModelError(f"model {model.name!r}: the window of {L} samples overflows (H is numerically "
                         "singular: D_d too small for the model's gains)", field="D_d")
    A_power, P_u, P_d = _propagators(model, L) if with_state else (None, None, None)
    return _WindowData(H_fortran, model.D_d, HiG, _svd_factors(W), A_power, P_u, P_d)


def _block_window_data(model: LTIModel, L: int, warn: bool, with_state: bool) -> _WindowData:
    """:func:`_window_data` of a model with several inputs or outputs (block triangular solves)."""
    lifted = model.lift(L, warn=warn)
    solver = None if model.disturbance_is_identity else lifted.solver()
    W = lifted.F if solver is None else solver.solve(lifted.F)
    HiG = lifted.G if solver is None else solver.solve(lifted.G)
    A_power, P_u, P_d = _propagators(model, L) if with_state else (None, None, None)
    return _WindowData(None, 1.0, HiG, _svd_factors(np.array(W)), A_power, P_u, P_d, solver)


def prediction_gain(model: LTIModel, window: int, observed: ArrayLike | None = None) -> NDArray[np.float64] | None:
    r"""The map ``G_e`` of the window's disturbances to the one-step prediction error of the fit (2).

    ``e(t) = y(t) - C x_hat(t) - D u(t)``, with ``x_hat(t)`` the state estimate of the fit of
    ``model`` over the window ``t-L .. t-1`` (``L = window``), is, when the data come from
    ``model`` and the fitted initial state lies inside the ball of (2),

    .. math::

        e(t) = D_d d(t) + G_e \mathbf d, \qquad
        G_e = -C A^L W^+ Q' + C P_d \bigl(I - Q (I - W W^+) Q'\bigr),

    with ``H_o' = Q R`` (``H_o`` the rows of ``H_L`` at the observed entries), ``W = R^{-T} F_o``
    and ``P_d`` the block columns ``A^{L-1-k} E``; ``d(t)`` is the disturbance of sample ``t``
    and ``\mathbf d`` those of the window, stacked by time, then channel.  So with disturbances
    of covariance ``Sigma`` per sample, ``Cov e = D_d Sigma D_d' + G_e (I_L kron Sigma) G_e'``
    (:func:`prediction_covariance`).

    Parameters
    ----------
    model
    window
        ``L >= 1``.
    observed
        Boolean mask of the window's observed entries, shape ``(L,)`` or ``(L, p)`` (default: all).

    Returns
    -------
    ndarray, shape (p, L p), or None
        None when the observed entries do not determine the state (``W`` of rank below ``n``):
        the prediction then carries an unbounded error.
    """
    L = int(window)
    if L < 1:
        raise ProblemError(f"must be at least 1, got {window}", field="window")
    p, n = model.n_outputs, model.n_states
    lifted = model.lift(L, warn=False)
    mask = np.ones(L * p, dtype=bool) if observed is None else np.asarray(observed, dtype=bool).reshape(-1)
    if mask.shape != (L * p,):
        raise ProblemError(f"expected {L * p} entries (L = {L} samples of {p} outputs), got {mask.size}",
                           field="observed")
    if int(mask.sum()) < n:
        return None
    F_o, H_o = lifted.F[mask], lifted.H[mask]
    Q, R = scipy.linalg.qr(H_o.T, mode="economic")  # H_o' = Q R
    W = scipy.linalg.solve_triangular(R, F_o, trans="T", lower=False)
    U, sv, Vt = scipy.linalg.svd(W, full_matrices=False)
    if sv.size < n or not sv[0] > 0.0 or sv[-1] <= max(W.shape) * _EPS * sv[0]:
        return None
    W_pinv = Vt.T @ (U.T / sv[:, None])
    A, _, C, _, E, _ = model.matrices
    power, _, P_d = _block_propagators(model, L)
    gain = -(C @ power @ W_pinv) @ Q.T
    if P_d is not None:
        QU = Q @ U
        gain = gain + (C @ P_d) @ (np.eye(L * p) - Q @ Q.T + QU @ QU.T)
    return np.asarray(gain, dtype=float)


def prediction_covariance(model: LTIModel, window: int, sigma: ArrayLike = 1.0,
                          observed: ArrayLike | None = None) -> NDArray[np.float64] | None:
    r"""``Cov e(t)`` of the one-step prediction error (see :func:`prediction_gain`), shape ``(p, p)``.

    ``sigma`` is the standard deviation of the disturbance ``d``: a number, or one per channel
    (``Sigma = diag(sigma^2)``, independent channels and samples).  For one output and
    ``sigma = 1`` this is the ``q`` of :func:`afdmpc.diagnosis.prediction_variance`.  None when
    the window does not determine the state.
    """
    gain = prediction_gain(model, window, observed)
    if gain is None:
        return None
    p = model.n_outputs
    L = gain.shape[1] // p
    variances = np.broadcast_to(np.asarray(sigma, dtype=float) ** 2, (p,))
    D_d = model.matrices.D_d
    covariance = (D_d * variances) @ D_d.T + (gain * np.tile(variances, L)) @ gain.T
    return np.asarray(0.5 * (covariance + covariance.T), dtype=float)


@dataclass(eq=False, slots=True)
class _ModeFit:
    vm: float
    x0: NDArray[np.float64]
    d: NDArray[np.float64]
    x_hat: NDArray[np.float64] | None  # None until asked for (vicinity search)
    residual_vector: NDArray[np.float64]


def _state_of(fit: _ModeFit) -> NDArray[np.float64]:
    """``fit.x_hat`` where it is known to be set (the fits of :meth:`Identifier.fit`)."""
    return cast("NDArray[np.float64]", fit.x_hat)


def _state_estimate(model: LTIModel, L: int, x0: NDArray, u: NDArray, d: NDArray) -> NDArray:
    """``x_hat(t) = A^L x0 + sum_k A^{L-1-k} (B u_k + E d_k)``: the fitted model's state at ``t``."""
    A_power, P_u, P_d = _propagators(model, L)
    x_hat = A_power @ x0 + P_u @ u
    if P_d is not None:
        x_hat += P_d @ d
    return x_hat


def _fit_complete(data: _WindowData, u: NDArray, y: NDArray, rho_x: float) -> _ModeFit:
    """The fit (2) of a window without gaps from precomputed data (the per-step path)."""
    if data.solver is not None:
        e = data.solver.solve(y)
        e -= data.HiG.dot(u)
    elif data.H_fortran is None:
        if data.D_d != 1.0:
            e = y / data.D_d
            e -= data.HiG.dot(u)
        else:
            e = y - data.HiG.dot(u)
    else:
        e = dtrsv(data.H_fortran, y, lower=1)
        e -= data.HiG.dot(u)
    x0, residual, _, _, d = _ball_lsq_parts(data.factors, e, rho_x)  # d = H^{-1}(y - F x0 - G u) = e - W x0
    x_hat = None
    if data.A_power is not None and data.P_u is not None:
        x_hat = data.A_power.dot(x0) + data.P_u.dot(u)
        if data.P_d is not None:
            x_hat += data.P_d.dot(d)
    return _ModeFit(residual, x0, d, x_hat, d)


def _fit_with_gaps(model: LTIModel, L: int, u: NDArray, y: NDArray, observed: NDArray,
                   rho_x: float, warn: bool = True, with_state: bool = True) -> _ModeFit:
    """The fit (2) with the rows of missing samples dropped (see the module docstring)."""
    lifted = model.lift(L, warn=warn)
    F_o, G_o, H_o = lifted.F[observed], lifted.G[observed], lifted.H[observed]
    Q, R = scipy.linalg.qr(H_o.T, mode="economic")  # H_o' = Q R, so H_o H_o' = R' R
    e = scipy.linalg.solve_triangular(R, y[observed] - G_o @ u, trans="T", lower=False)
    W = scipy.linalg.solve_triangular(R, F_o, trans="T", lower=False)
    solution = _ball_lsq(_svd_factors(W), e, rho_x)
    d = Q @ solution.residual_vector  # H_o' (H_o H_o')^{-1} (y_o - F_o x0 - G_o u)
    x_hat = _state_estimate(model, L, solution.x, u, d) if with_state else None
    return _ModeFit(solution.residual, solution.x, d, x_hat, solution.residual_vector)


def _fit_model(model: LTIModel, L: int, u: NDArray, y: NDArray, observed: NDArray | None,
               rho_x: float) -> _ModeFit:
    """``V_M`` of a model computed from scratch, without the state estimate (vicinity search)."""
    if observed is None:
        return _fit_complete(_window_data(model, L, warn=False, with_state=False), u, y, rho_x)
    return _fit_with_gaps(model, L, u, y, observed, rho_x, warn=False, with_state=False)


# ---------------------------------------------------------------------- the identifier
class Identifier:
    """The fit (2) of every mode of a bank and the mode estimate (3), one call per sample.

    Parameters
    ----------
    bank : ModelBank
    settings : IdentificationSettings

    At construction, for every mode and every window length ``L = 1 .. T_b``: the lifted
    matrices, ``W = H_L^{-1} F_L`` (triangular solves, never ``H_L^{-1}``), ``H_L^{-1} G_L``,
    the SVD of ``W`` and the state propagators.  A fit then costs one triangular solve, two small
    matrix-vector products and the secular equation per finite mode.
    """

    def __init__(self, bank: ModelBank, settings: IdentificationSettings) -> None:
        if not isinstance(bank, ModelBank):
            raise ModelError(f"bank: expected a ModelBank, got {type(bank).__name__}")
        if not isinstance(settings, IdentificationSettings):
            raise SettingsError(f"settings: expected IdentificationSettings, got {type(settings).__name__}")
        needed = identification_bytes(bank.N, settings.window)
        if needed > MAX_IDENTIFICATION_BYTES:  # before anything is allocated
            raise SettingsError(
                f"the fit's windows of {bank.N} models with T_b = {settings.window} would take "
                f"{needed / 2**30:.3g} GiB (limit {MAX_IDENTIFICATION_BYTES / 2**30:g} GiB); "
                "use a shorter window, or fewer modes", field="window")
        self.bank = bank
        self.settings = settings
        self._rho_x = settings.rho_x
        # _data[n][L - 1]: nominal models' window data (vicinities use it for their nominal fit)
        self._data: tuple[tuple[_WindowData, ...], ...] = tuple(
            tuple(_window_data(mode.model, L) for L in range(1, settings.window + 1)) for mode in bank.modes
        )
        self._nominal_thetas = tuple(
            None if mode.theta is None else _readonly(np.asarray(mode.theta)) for mode in bank.modes
        )
        self._vicinity = tuple(mode.is_vicinity for mode in bank.modes)
        self._modes = tuple(bank.modes)
        self._N = bank.N
        self._tie_tol = settings.tie_tol
        self._siso = all(mode.model.is_siso for mode in bank.modes)
        self._m, self._p = bank.n_inputs, bank.n_outputs
        for mode in bank.modes:  # the vicinities' caches now: they compile their kernels (never inside a step)
            if mode.is_vicinity:
                _vicinity_cache(self, mode, cast(Callable[[NDArray], LTIModel], mode.family))

    @property
    def window(self) -> int:
        """``T_b``."""
        return self.settings.window

    @property
    def N(self) -> int:
        return self.bank.N

    # ------------------------------------------------------------------ t = 0
    def prior(self, mode: int = 0, x_hat: ArrayLike | None = None) -> Identification:
        """The estimate at ``t = 0`` (no data): ``V_M = 0``, the given mode, ``x_hat = 0`` unless given."""
        mode = self._mode_index(mode, "mode")
        models = self.bank.models
        x_hats = [np.zeros(model.n_states) for model in models]
        if x_hat is not None:
            state = np.asarray(x_hat, dtype=float).reshape(-1)
            n = models[mode].n_states
            if state.shape != (n,) or not np.all(np.isfinite(state)):
                raise ProblemError(f"x_hat: expected a finite state of shape ({n},) for mode"
                                   f" {self.bank.names[mode]!r}, got shape {state.shape}")
            x_hats[mode] = state
        x_hats_ro = tuple(_readonly(x) for x in x_hats)
        return Identification(
            vm=_readonly(np.zeros(self.N)), mode=mode, x_hat=x_hats_ro[mode], x_hats=x_hats_ro,
            models=models, thetas=self._nominal_thetas, theta_hat=self._nominal_thetas[mode], missing=0,
            x0s=x_hats_ro, disturbances=tuple(_readonly(self._disturbance_shape(np.zeros(0))) for _ in models),
            window=0,
        )

    def _disturbance_shape(self, d: NDArray[np.float64]) -> NDArray[np.float64]:
        """The stacked disturbance ``d`` (L p,) as the caller sees it: (L,) SISO, (L, p) otherwise."""
        return d if self._siso else d.reshape(-1, self._p)

    # ------------------------------------------------------------------ t > 0
    def fit(
        self,
        u_window: ArrayLike,
        y_window: ArrayLike,
        current_mode: int,
        previous: Identification | None = None,
    ) -> Identification:
        """Fit every mode to the window (eq. 2) and select the mode (eq. 3, tie rule of docs/conventions.rst).

        Parameters
        ----------
        u_window, y_window : array_like, shape (L,), or (L, m) and (L, p)
            ``u(t-L) .. u(t-1)`` and ``y(t-L) .. y(t-1)``, ``0 <= L <= T_b``: 1-d for a SISO
            bank, one column per channel otherwise.  Non-finite ``y`` entries are missing samples
            (see the module docstring); ``u`` must be finite.  ``L = 0`` returns :meth:`prior`
            of ``current_mode``.
        current_mode : int
            The mode selected at the previous sample (kept on ties).
        previous : Identification, optional
            The fit of the previous sample: warm start of the vicinity searches and the state
            propagated when the whole window is missing.

        Returns
        -------
        Identification
        """
        if self._siso:
            u, y, current_mode = self._check_window(u_window, y_window, current_mode)
            L = u.shape[0]
        else:
            u, y, current_mode = self._check_block_window(u_window, y_window, current_mode)
            L = u.shape[0] // self._m
        if L == 0:
            return self.prior(current_mode)
        if math.isfinite(y.dot(y)):  # a scalar test: nothing is missing (the mask only when it fails)
            n_missing, observed = 0, None
        else:
            finite = np.isfinite(y)
            n_missing = int(y.shape[0] - np.count_nonzero(finite))
            if n_missing == y.shape[0]:
                return self._all_missing(u, current_mode, previous)
            observed = None if n_missing == 0 else finite
        fits: list[_ModeFit] = []
        models: list[LTIModel] = []
        thetas: list[NDArray[np.float64] | None] = []
        rho_x = self._rho_x
        theta_n: NDArray[np.float64] | None
        for n, mode in enumerate(self._modes):
            if observed is None:
                fit_n = _fit_complete(self._data[n][L - 1], u, y, rho_x)
            else:
                fit_n = _fit_with_gaps(mode.model, L, u, y, observed, rho_x)
            if self._vicinity[n]:
                warm = _warm_start(previous, n, mode)
                model_n, theta_n, fit_n = self._search_vicinity(mode, L, u, y, observed, fit_n, warm)
                # the search's fit may share its arrays with the search's own tables: copies
                fit_n = _ModeFit(fit_n.vm, _readonly(fit_n.x0), _readonly(fit_n.d), _readonly(_state_of(fit_n)),
                                 fit_n.residual_vector)
            else:
                model_n, theta_n = mode.model, self._nominal_thetas[n]
                _freeze(fit_n.x0)  # new arrays of this fit only: read-only in place, no copy
                _freeze(fit_n.d)
                _freeze(_state_of(fit_n))
            fits.append(fit_n)
            models.append(model_n)
            thetas.append(theta_n)
        vm = np.array([f.vm for f in fits])
        vm.flags.writeable = False
        selected = self._select(vm, current_mode)
        x_hats = tuple([_state_of(f) for f in fits])
        disturbances = tuple([f.d for f in fits]) if self._siso else tuple(
            [_readonly(self._disturbance_shape(f.d)) for f in fits])
        return _identification(
            vm, selected, x_hats[selected], x_hats, tuple(models), tuple(thetas), thetas[selected], n_missing,
            tuple([f.x0 for f in fits]), disturbances, L,
        )

    def _select(self, vm: NDArray[np.float64], current_mode: int) -> int:
        """Eq. (3) with the tie rule of docs/conventions.rst; ``argmin`` takes the lowest index among exact ties."""
        best = int(vm.argmin())
        if vm[current_mode] - vm[best] <= self._tie_tol:
            return current_mode
        return best

    def _mode_index(self, mode: Any, name: str) -> int:
        if isinstance(mode, bool) or not isinstance(mode, int | np.integer) or not 0 <= mode < self.N:
            raise ProblemError(f"{name}: expected a mode index in 0 .. {self.N - 1}, got {mode!r}")
        return int(mode)

    def _check_window(self, u_window: Any, y_window: Any, current_mode: Any) -> tuple[NDArray, NDArray, int]:
        u = np.asarray(u_window, dtype=float)
        y = np.array(y_window, dtype=float)  # a copy: the caller's array is never written through the fit
        if u.ndim != 1:
            raise ProblemError(f"u_window: expected a 1-d array, got shape {u.shape}")
        if y.shape != u.shape:
            raise ProblemError(f"y_window: expected shape {u.shape} (as u_window), got {y.shape}")
        if u.shape[0] > self.settings.window:
            raise ProblemError(f"u_window: the window holds {u.shape[0]} samples,"
                               f" more than T_b = {self.settings.window}")
        if not math.isfinite(u.dot(u)) and not np.all(np.isfinite(u)):  # the mask only when the scalar test fails
            raise ProblemError("u_window: the applied inputs must be finite")
        if type(current_mode) is int and 0 <= current_mode < self._N:
            return u, y, current_mode
        return u, y, self._mode_index(current_mode, "current_mode")

    def _check_block_window(self, u_window: Any, y_window: Any, current_mode: Any) -> tuple[NDArray, NDArray, int]:
        """The windows of a bank with several inputs or outputs, stacked by time, then channel."""
        m, p = self._m, self._p
        u = np.asarray(u_window, dtype=float)
        y = np.array(y_window, dtype=float)
        if u.ndim == 1 and m == 1:
            u = u.reshape(-1, 1)
        if y.ndim == 1 and p == 1:
            y = y.reshape(-1, 1)
        if u.ndim != 2 or u.shape[1] != m:
            raise ProblemError(f"u_window: expected shape (L, {m}) (one column per input), got {u.shape}")
        if y.ndim != 2 or y.shape != (u.shape[0], p):
            raise ProblemError(f"y_window: expected shape ({u.shape[0]}, {p}) (L as u_window, one column per"
                               f" output), got {y.shape}")
        if u.shape[0] > self.window:
            raise ProblemError(f"u_window: the window holds {u.shape[0]} samples,"
                               f" more than T_b = {self.window}")
        if not np.all(np.isfinite(u)):
            raise ProblemError("u_window: the applied inputs must be finite")
        return u.reshape(-1), y.reshape(-1), self._mode_index(current_mode, "current_mode")

    def _all_missing(self, u: NDArray, current_mode: int, previous: Identification | None) -> Identification:
        L = u.shape[0] // self._m
        models = list(self.bank.models)
        thetas = list(self._nominal_thetas)
        x_hats = []
        usable = previous is not None and previous.N == self.N
        for n, mode in enumerate(self.bank.modes):
            model = mode.model
            if previous is not None and usable and self._vicinity[n] and previous.thetas[n] is not None:
                model, thetas[n] = previous.models[n], previous.thetas[n]
                models[n] = model
            if previous is not None and usable and previous.x_hats[n].shape == (model.n_states,):
                B_u = model.B * u[-1] if self._siso else model.matrices.B @ u[-self._m:]
                x_hats.append(model.A @ previous.x_hats[n] + B_u)
            else:
                data = self._data[n][L - 1] if model is mode.model else _window_data(model, L, warn=False)
                x_hats.append(data.P_u @ u)
        x_hats_ro = tuple(_readonly(x) for x in x_hats)
        return Identification(
            vm=_readonly(np.zeros(self.N)), mode=current_mode, x_hat=x_hats_ro[current_mode],
            x_hats=x_hats_ro,
            models=tuple(models), thetas=tuple(thetas), theta_hat=thetas[current_mode], missing=L * self._p,
            x0s=tuple(_readonly(np.zeros(m.n_states)) for m in models),
            disturbances=tuple(_readonly(self._disturbance_shape(np.zeros(L * self._p))) for _ in models),
            window=L,
        )

    # ------------------------------------------------------------------ vicinities
    def _search_vicinity(
        self, mode: Mode, L: int, u: NDArray, y: NDArray, observed: NDArray | None,
        nominal_fit: _ModeFit, warm: NDArray | None,
    ) -> tuple[LTIModel, NDArray[np.float64], _ModeFit]:
        """``theta_hat = argmin V_M`` over the ball of the mode (eq. 3 on ``Theta_n``)."""
        family = cast(Callable[[NDArray], LTIModel], mode.family)  # a vicinity: its family is set
        radius = mode.radius
        rho_x = self._rho_x
        cache = _vicinity_cache(self, mode, family)
        centre = cache.centre
        fast = cache.fast
        # the fast path's fits of this window: the SVD and the solution (numpy), or the Jacobian (compiled)
        solutions: dict[bytes, tuple[SVDFactors, BallLSQ] | NDArray | None] = {}
        # the window for the compiled evaluation (one writable buffer: the kernel's argument types)
        uy = np.concatenate((u, y)) if fast and observed is None and cache.compiled else None

        def evaluate(theta: NDArray) -> tuple[LTIModel | None, _ModeFit] | None:
            key = np.ascontiguousarray(theta, dtype=float).tobytes()
            try:
                if uy is not None:  # one compiled call: lifting, fit and Jacobian (None: the numpy path)
                    outcome = cache.compiled_fit(key, theta, uy, L, rho_x)
                    if outcome is not None:
                        compiled_fit, J = outcome
                        if not math.isfinite(compiled_fit.vm):
                            return None
                        solutions[key] = J
                        return None, compiled_fit
                if fast:  # the family's point: no model is built (None), H_L = D_d I
                    point_data = cache.point_data(key, L, theta)
                    if point_data is None:
                        return None
                    point_fit, factors, solution = _fit_point(point_data, u, y, observed, rho_x)
                    if not math.isfinite(point_fit.vm):
                        return None
                    solutions[key] = (factors, solution)
                    return None, point_fit
                model = cache.model(key, theta)
                if model is None:
                    return None
                if observed is None:
                    data = cache.window_data(key, L, model)
                    if data is None:
                        return None
                    fit = _fit_complete(data, u, y, rho_x)
                else:
                    fit = _fit_with_gaps(model, L, u, y, observed, rho_x, warn=False, with_state=False)
            except (AfdmpcError, ArithmeticError, np.linalg.LinAlgError, ValueError):
                return None
            if not math.isfinite(fit.vm):
                return None
            return model, fit

        def jacobian(theta: NDArray) -> NDArray | None:
            """The exact Jacobian of the fast path's residual at ``theta`` (None: use differences)."""
            key = np.ascontiguousarray(theta, dtype=float).tobytes()
            if key not in solutions and evaluate(theta) is None:
                return None
            entry = solutions[key]
            if not isinstance(entry, tuple):  # the compiled evaluation's Jacobian (None: differences)
                return entry
            derivatives = cache.point_derivatives(key, L, theta)
            if derivatives is None:
                return None
            factors, solution = entry
            return _residual_jacobian(factors, solution, derivatives[0], derivatives[1], u, observed)

        best_theta: NDArray = centre
        best_model: LTIModel | None = mode.model
        best_fit = nominal_fit
        accepted = False
        if warm is not None:
            warm = _project(warm, centre, radius)
            evaluated = evaluate(warm)
            if evaluated is not None and evaluated[1].vm <= nominal_fit.vm:
                best_theta, (best_model, best_fit) = warm, evaluated
                accepted = True
        if fast and not accepted:  # the search works on the fast path's residuals throughout
            evaluated = evaluate(centre)
            if evaluated is not None:
                best_model, best_fit = evaluated
        try:
            y_o = y if observed is None else y[observed]
            f_floor = 1e-14 * (1.0 + math.sqrt(y_o.dot(y_o)))  # numpy's norm of a vector, bit for bit
            searched = None
            start_key = np.ascontiguousarray(best_theta, dtype=float).tobytes()
            if uy is not None and cache.compiled == "pitch" and start_key in solutions \
                    and not isinstance(solutions[start_key], tuple):  # started at a compiled evaluation
                searched = _compiled_search(cache, best_theta, best_fit, solutions[start_key], centre, radius,
                                            self.settings.vicinity_max_iter, f_floor, uy, L, rho_x,
                                            cache.secant if accepted else None)
            if searched is not None:
                best_theta, best_fit, cache.secant = searched
            else:
                best_theta, best_model, best_fit, cache.secant = _ball_search(
                    evaluate, best_theta, best_model, best_fit, centre, radius,
                    self.settings.vicinity_max_iter, f_floor, jacobian if fast else None,
                    cache.secant if accepted else None,
                )
        except (AfdmpcError, ArithmeticError, np.linalg.LinAlgError, ValueError):
            pass  # keep the best point evaluated before the failure
        if best_model is None:  # a point of the fast path: its model (kept by theta across samples)
            if np.array_equal(best_theta, centre):
                best_model = None
            else:
                best_model = cache.model(np.ascontiguousarray(best_theta, dtype=float).tobytes(), best_theta)
            if best_model is None:
                best_theta, best_model, best_fit = centre, mode.model, nominal_fit
        if best_fit.x_hat is None:
            best_key = np.ascontiguousarray(best_theta, dtype=float).tobytes()
            A_power, P_u, P_d = cache.propagators(best_key, L, best_model)  # kept by theta, as the models
            x_hat = A_power.dot(best_fit.x0) + P_u.dot(u)
            if P_d is not None:
                x_hat += P_d.dot(best_fit.d)
            best_fit = _ModeFit(best_fit.vm, best_fit.x0, best_fit.d, x_hat, best_fit.residual_vector)
        return best_model, _readonly(best_theta), best_fit


def _compiled_search(cache: _VicinityCache, theta: NDArray, fit: _ModeFit, J: Any, centre: NDArray, radius: float,
                     max_iter: int, f_floor: float, uy: NDArray, L: int, rho_x: float,
                     secant: NDArray | None) -> tuple[NDArray, _ModeFit, NDArray] | None:
    """:func:`_ball_search` of the pitch actuator's vicinity as one compiled call (None: the numpy search).

    ``J`` the Jacobian of the compiled evaluation at ``theta`` (None: forward differences).
    Returns ``(theta, fit, S)``.
    """
    kernels = _KERNELS if _KERNELS is not None else _identification_kernels()
    S = secant.copy() if secant is not None and secant.shape == (2, 2) else np.zeros((2, 2))
    jacobian_ok = J is not None
    status, theta_end, vm, x0, r, S = kernels.pitch_search(
        np.array(theta, dtype=float), float(fit.vm), fit.residual_vector, fit.x0,
        J if jacobian_ok else np.zeros((L, 2)), jacobian_ok, S, np.array(centre, dtype=float), float(radius),
        int(max_iter), float(f_floor), cache._Ts, uy, L, rho_x)
    if status != kernels.OK:
        return None
    if vm == fit.vm and np.array_equal(theta_end, theta):
        return theta, fit, S
    return theta_end, _ModeFit(vm, x0, r, None, r), S


#: Largest number of parameter points whose model (and window data) a vicinity keeps for reuse.
_VICINITY_CACHE_SIZE = 512
_LIFT_ERRORS = (AfdmpcError, ArithmeticError, np.linalg.LinAlgError, ValueError)


class _VicinityCache:
    """The models of a vicinity's family and their window data, by ``theta`` (bit for bit).

    A model of the family costs a matrix exponential and a lifting; the fit of a window from its
    window data costs a triangular solve and the secular equation.  The search evaluates the same
    points again and again: its warm start is where the previous step's search ended, and the
    forward differences of the Jacobian there are the points the previous search already
    evaluated; so the models and their window data are kept (the first :data:`_VICINITY_CACHE_SIZE`
    points, then the oldest are dropped).  A point where the family or the lifting failed is
    kept as None.  The family is deterministic, so a hit gives exactly what a new evaluation
    would: the search's result is the same with or without the cache.

    Fast path: when the family offers its matrices by :func:`~afdmpc.models.family_point` and
    its disturbance model is static (``E = 0``, so ``H_L = D_d I``; checked at the nominal
    parameter, a point with ``E != 0`` counts as a failure), the search builds no model per
    point: ``data`` holds the window data lifted from the point's matrices
    (:func:`_point_window_data`) and ``derivatives`` the derivatives of ``W`` and ``H_L^{-1} G_L``
    in ``theta`` (:func:`_point_derivatives`, for the exact Jacobian of
    :func:`_residual_jacobian`); ``models`` holds only the models of the points where a search
    ended.
    """

    def __init__(self, family: Callable[[NDArray], LTIModel], centre: NDArray | None = None) -> None:
        from .models import ModelFamily, family_point

        self.family = family
        #: The nominal parameter (read-only).
        self.centre = _readonly(np.zeros(0) if centre is None else centre)
        self.models: dict[bytes, LTIModel | None] = {}
        self.data: dict[tuple[int, bytes], _WindowData | None] = {}
        self.derivatives: dict[tuple[int, bytes], tuple[NDArray, NDArray] | None] = {}
        self.state_maps: dict[tuple[int, bytes], tuple[LTIModel, tuple[NDArray, NDArray, NDArray | None]]] = {}
        self._point: Callable[[NDArray, bool], Any] | None = None
        #: The secant term of the last search (:func:`_ball_search`), its warm start at the next sample.
        self.secant: NDArray | None = None
        if isinstance(family, ModelFamily) and centre is not None:
            try:
                point = family_point(family, centre)
            except _LIFT_ERRORS:
                point = None
            if point is not None and not np.any(point.E):
                self._point = family.builder.point  # type: ignore[attr-defined]
        #: The compiled evaluation (:mod:`afdmpc.identification_kernels`): "pitch" for the pitch
        #: actuator's closed form, "point" for another family's points, None without a fast path.
        self.compiled: str | None = None
        if self._point is not None:
            from .models import _PitchBuilder

            builder = family.builder  # type: ignore[attr-defined]
            pitch = isinstance(builder, _PitchBuilder) and type(builder.keywords.get("Ts")) is float
            self.compiled = "pitch" if pitch and centre is not None and centre.shape == (2,) else "point"
            self._Ts = float(builder.keywords["Ts"]) if pitch else math.nan
            _identification_kernels().warm_up()
        #: Packed points of the compiled evaluation of a family other than the pitch actuator's.
        self.packed: dict[bytes, tuple[NDArray, int, int, float] | None] = {}

    @property
    def fast(self) -> bool:
        """True when the family's points are lifted directly (no model per evaluation)."""
        return self._point is not None

    def point_data(self, key: bytes, L: int, theta: NDArray) -> _WindowData | None:
        """The window data of the family's point ``theta`` (fast path), None where it fails."""
        data_key = (L, key)
        if data_key in self.data:
            return self.data[data_key]
        derivatives = None
        try:  # the derivatives as well: the search asks for them at most points it evaluates
            point = cast(Callable[[NDArray, bool], Any], self._point)(np.array(theta, dtype=float), True)
            data: _WindowData | None
            data, derivatives = _point_window_data(point, L)
        except _LIFT_ERRORS:
            data = None
        self._store(self.data, data_key, data)
        if data is not None and data_key not in self.derivatives:
            self._store(self.derivatives, data_key, derivatives)
        return data

    def compiled_fit(self, key: bytes, theta: NDArray, uy: NDArray, L: int,
                     rho_x: float) -> tuple[_ModeFit, NDArray | None] | None:
        """The fit (2) at ``theta`` and the Jacobian of its residual by one compiled call.

        ``uy`` the window's inputs then outputs (no gaps).  Returns the fit and the Jacobian (None
        where :func:`_residual_jacobian` gives None), or None where the compiled evaluation does
        not apply (the point is outside the closed form's range or the family's domain, or its
        lifting or SVD is not finite): the caller then takes the numpy path, the reference.
        """
        kernels = _KERNELS if _KERNELS is not None else _identification_kernels()
        if self.compiled == "pitch":
            status, vm, x0, r, J, _, _, jacobian_ok = kernels.pitch_fit(
                float(theta[0]), float(theta[1]), self._Ts, uy, L, rho_x)
        else:
            if key in self.packed:
                packed = self.packed[key]
            else:
                packed = None
                try:
                    point = cast(Callable[[NDArray, bool], Any], self._point)(np.array(theta, dtype=float), True)
                    values = kernels.pack_point(point)
                    D_d = _static_disturbance(point)
                    if values is not None and not (_nonzero(point.dE) or _nonzero(point.dD_d)):
                        packed = (values, int(np.shape(point.A)[0]), int(np.shape(point.dA)[0]), D_d)
                except _LIFT_ERRORS:
                    packed = None
                self._store(self.packed, key, packed)
            if packed is None:
                return None
            status, vm, x0, r, J, _, _, jacobian_ok = kernels.point_fit(packed[0], packed[1], packed[2], packed[3],
                                                                        uy, L, rho_x)
        if status != kernels.OK:
            return None
        fit = _ModeFit(vm, x0, r, None, r)
        return fit, (J if jacobian_ok else None)

    def point_derivatives(self, key: bytes, L: int, theta: NDArray) -> tuple[NDArray, NDArray] | None:
        """``dW`` (p, L, n) and ``d(H_L^{-1} G_L)`` (p, L, L) at the point ``theta`` (fast path)."""
        data_key = (L, key)
        if data_key in self.derivatives:
            return self.derivatives[data_key]
        try:
            point = cast(Callable[[NDArray, bool], Any], self._point)(np.array(theta, dtype=float), True)
            derivatives = _point_derivatives(point, L)
        except _LIFT_ERRORS:
            derivatives = None
        self._store(self.derivatives, data_key, derivatives)
        return derivatives

    @staticmethod
    def _store(table: dict[Any, Any], key: Any, value: Any) -> None:
        if _VICINITY_CACHE_SIZE <= 0:
            return
        while len(table) >= _VICINITY_CACHE_SIZE:
            del table[next(iter(table))]
        table[key] = value

    def propagators(self, key: bytes, L: int, model: LTIModel) -> tuple[NDArray, NDArray, NDArray | None]:
        """:func:`_propagators` of the model at ``theta`` (the state estimate where a search ended)."""
        data_key = (L, key)
        cached = self.state_maps.get(data_key)
        if cached is None or cached[0] is not model:
            cached = (model, _propagators(model, L))
            self._store(self.state_maps, data_key, cached)
        return cached[1]

    def model(self, key: bytes, theta: NDArray) -> LTIModel | None:
        if key in self.models:
            return self.models[key]
        try:
            model: LTIModel | None = self.family(np.array(theta, dtype=float))
        except _LIFT_ERRORS:
            model = None
        self._store(self.models, key, model)
        return model

    def window_data(self, key: bytes, L: int, model: LTIModel) -> _WindowData | None:
        data_key = (L, key)
        if data_key in self.data:
            return self.data[data_key]
        try:
            data: _WindowData | None = _window_data(model, L, warn=False, with_state=False)
        except _LIFT_ERRORS:
            data = None
        self._store(self.data, data_key, data)
        return data


_KERNELS: Any = None


def _identification_kernels() -> Any:
    """:mod:`afdmpc.identification_kernels` (imported on first use: numba only with a vicinity)."""
    global _KERNELS
    if _KERNELS is None:
        from . import identification_kernels

        _KERNELS = identification_kernels
    return _KERNELS


def _vicinity_cache(identifier: Identifier, mode: Mode, family: Callable[[NDArray], LTIModel]) -> _VicinityCache:
    """The identifier's cache of ``mode`` (made on first use; one per mode of its bank)."""
    caches: dict[int, _VicinityCache] = identifier.__dict__.setdefault("_vicinity_caches", {})
    cache = caches.get(id(mode))
    if cache is None or cache.family is not family:
        cache = caches[id(mode)] = _VicinityCache(family, np.asarray(mode.theta, dtype=float))
    return cache


def _warm_start(previous: Identification | None, n: int, mode: Mode) -> NDArray | None:
    if previous is None or previous.N <= n or previous.thetas[n] is None or mode.family is None:
        return None
    theta = np.asarray(previous.thetas[n], dtype=float)
    if theta.shape != (mode.family.n_parameters,) or not np.isfinite(theta).all():
        return None
    return theta


def _project(theta: NDArray, centre: NDArray, radius: float) -> NDArray:
    offset = theta - centre
    distance = math.sqrt(float(offset @ offset))
    if distance <= radius:
        return theta
    return centre + offset * (radius / distance)


#: The search stops when its quadratic model promises, or its last step achieved, a decrease of
#: ``V_M^2 / 2`` below ``_SEARCH_RTOL * V_M^2`` (``V_M`` then changes by about this fraction of itself).
_SEARCH_RTOL = 1e-10


def _ball_search(evaluate, theta, model, fit, centre, radius, max_iter, f_floor, jacobian=None, secant=None):
    r"""Minimise ``V_M(theta) = ||r(theta)||`` over the ball ``||theta - centre|| <= radius`` (eq. 3 on ``Theta_n``).

    A trust-region Newton search with the exact Jacobian and a secant second-order term.  At
    ``theta`` with the residual ``r``, its Jacobian ``J`` (``jacobian(theta)`` when given and not
    None, else forward differences) and the gradient ``g = J' r`` of ``V_M^2 / 2``, the step
    minimises the model

    .. math::

        m(\delta) = g'\delta + \tfrac12 \delta' (J'J + S + \mu I) \delta
        \quad \text{s.t.} \quad \|\theta + \delta - \theta_n\| \le \rho_\theta

    globally (one ``p x p`` eigendecomposition per iteration, then the secular equation of the
    ball for any ``mu``; :func:`_ball_model_step`): the ball itself is the trust region, and
    ``mu = 0`` (the full step) unless a step failed to lower ``V_M``.  ``S`` approximates the
    second-order term :math:`\sum_i r_i \nabla^2 r_i` that Gauss-Newton neglects, which makes
    Gauss-Newton converge only linearly where the residual is not small (on the edge of a ball
    that does not hold the plant, or inside it with noisy data); it is built by the symmetric
    rank-one secant update (:func:`_secant_update`) from the exact Jacobians of successive
    points, so the steps become Newton steps and the convergence superlinear.  ``secant`` is
    ``S`` at the end of the previous sample's search (its warm start, as ``theta`` is
    warm-started); ``S`` is dropped when a step with it fails.

    A step is taken only when it lowers ``V_M``.  Stops at ``V_M <= f_floor`` (a fit at
    round-off), when the model promises, or the last step achieved, a decrease of ``V_M^2 / 2``
    below ``_SEARCH_RTOL V_M^2`` (``V_M`` would change by less than that fraction of itself: the
    model's promise needs no evaluation to be turned down), on a negligible step, or after
    ``max_iter`` iterations.  Returns ``(theta, model, fit, S)``.
    """
    p = theta.shape[0]
    r, f = fit.residual_vector, fit.vm
    S = secant if secant is not None and secant.shape == (p, p) else np.zeros((p, p))
    mu = 0.0
    previous: tuple[NDArray, NDArray, NDArray] | None = None  # theta, g, J before the last accepted step
    for _ in range(max_iter):
        if f <= f_floor:
            break
        J = jacobian(theta) if jacobian is not None else None
        if J is None:
            J = _difference_jacobian(evaluate, theta, r)
            if J is None:
                break
        g = J.T.dot(r)
        if previous is not None:
            S = _secant_update(S, theta - previous[0], (J - previous[2]).T.dot(r))
        JJ = J.T.dot(J)
        scale = float(JJ.trace())
        if not scale > 0.0 or not math.isfinite(scale):
            break
        kappa, Q = _model_eigen(JJ, S)
        if kappa is None:
            S = np.zeros((p, p))
            kappa, Q = _model_eigen(JJ, S)
            if kappa is None:
                break
        offset = theta - centre
        step_tol = 4.0 * _EPS * (1.0 + math.sqrt(theta.dot(theta)))
        half_f2 = 0.5 * f * f
        improved = done = False
        for _attempt in range(10):
            z, predicted = _ball_model_step(Q, kappa, mu, offset, g, radius)
            candidate = centre + z
            step = candidate - theta
            if math.sqrt(step.dot(step)) <= step_tol or predicted <= _SEARCH_RTOL * 2.0 * half_f2:
                done = True  # converged: nothing worth an evaluation is left in the model
                break
            evaluated = evaluate(candidate)
            if evaluated is not None and evaluated[1].vm < f:
                f_new = evaluated[1].vm
                achieved = half_f2 - 0.5 * f_new * f_new
                previous = (theta, g, J)
                theta, (model, fit) = candidate, evaluated
                r, f = fit.residual_vector, f_new
                # the model was good: back to the full step; else keep some damping
                mu = 0.0 if achieved >= 0.25 * predicted else 0.1 * mu
                done = achieved <= _SEARCH_RTOL * f * f
                improved = True
                break
            if np.any(S):  # a failed step: first without the secant term, then damped
                S = np.zeros((p, p))
                kappa, Q = _model_eigen(JJ, S)
                if kappa is None:
                    break
                continue
            mu = max(10.0 * mu, 1e-8 * scale)
        if done or not improved:
            break
    return theta, model, fit, S


def _model_eigen(JJ: NDArray, S: NDArray) -> tuple[NDArray | None, NDArray]:
    """The eigenvalues (ascending) and vectors of the model Hessian ``J'J + S`` (None when not finite).

    Two parameters in closed form (a Jacobi rotation), more by ``numpy.linalg.eigh``.
    """
    H = JJ + S
    if H.shape == (2, 2):
        a, b, c = float(H[0, 0]), 0.5 * float(H[0, 1] + H[1, 0]), float(H[1, 1])
        if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
            return None, H
        mean, radius = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
        large = mean + radius if mean >= 0.0 else mean - radius  # the eigenvalue of largest magnitude
        other = (a * c - b * b) / large if large != 0.0 else 0.0  # the other, without cancellation
        low, high = (other, large) if mean >= 0.0 else (large, other)  # high = mean + radius
        phi = 0.5 * math.atan2(2.0 * b, a - c)  # (cos, sin) is the eigenvector of mean + radius
        cos, sin = math.cos(phi), math.sin(phi)
        return np.array([low, high]), np.array([[-sin, cos], [cos, sin]])
    if not np.all(np.isfinite(H)):
        return None, H
    kappa, Q = np.linalg.eigh(0.5 * (H + H.T))
    return kappa, Q


def _ball_model_step(Q: NDArray, kappa: NDArray, mu: float, offset: NDArray, g: NDArray,
                     radius: float) -> tuple[NDArray, float]:
    r"""The global minimiser ``z = theta + delta - c`` of the model of :func:`_ball_search` in the ball.

    The model is :math:`g'\delta + \frac12 \delta' (H + \mu I)\delta`.

    ``H = Q diag(kappa) Q'`` symmetric, possibly indefinite (the secant term).  In ``z`` the model is
    :math:`\frac12 z'Kz - b'z` with ``K = H + mu I`` and ``b = K offset - g``: the unconstrained
    minimiser ``K^{-1} b`` when ``K`` is positive definite and it lies in the ball, else
    ``(K + lambda I)^{-1} b`` on the sphere with ``lambda > max(0, -kappa_min)`` the root of the
    secular equation of :func:`ball_constrained_lsq` (shifted by ``-kappa_min`` for an indefinite
    ``K``; in the "hard case", where that root does not exist, ``lambda = -kappa_min`` and the
    step is completed to the sphere along the eigenvector of ``kappa_min``; the trust-region
    subproblem, Moré and Sorensen).  Also returns the predicted decrease
    :math:`-(g'\delta + \frac12 \delta' H \delta)` of the undamped model (>= 0).
    """
    k = kappa + mu
    offset_q, g_q = Q.T.dot(offset), Q.T.dot(g)
    beta = k * offset_q - g_q  # Q' b
    k_min = float(k[0])
    scale = max(float(abs(k[-1])), 1e-300)
    if k_min > 1e-12 * scale:
        y = beta / k
        norm = math.sqrt(y.dot(y))
        shift = 0.0
    else:  # indefinite or singular: the solution lies on the sphere, lambda > -k_min
        shift = 1e-12 * scale - k_min
        y = beta / (k + shift)
        norm = math.sqrt(y.dot(y))
        if norm <= radius:  # the hard case: lambda = -k_min (to round-off), then along the eigenvector
            if radius > 0.0:
                y = y.copy()
                y[0] += math.copysign(math.sqrt(max(radius * radius - (norm * norm - y[0] * y[0]), 0.0)) - abs(y[0]),
                                      y[0] if y[0] != 0.0 else 1.0)
            norm = radius + 1.0  # handled: skip the secular equation below
            shift = math.nan
    if norm > radius and not math.isnan(shift):
        if radius == 0.0:
            y = np.zeros_like(y)
        else:
            k_shifted = k + shift
            if k_shifted.shape[0] == 2:
                k0, k1 = k_shifted.tolist()
                b0, b1 = beta.tolist()
                lam = _secular_root_pair(k0, k1, b0, b1, radius, norm)
            else:
                lam = _secular_root_small(k_shifted.tolist(), beta.tolist(), radius, norm)
            y = beta / (k_shifted + lam)
            norm_y = math.sqrt(y.dot(y))
            if norm_y > 0.0:
                y = y * (radius / norm_y)
    z = Q.dot(y)
    delta_q = y - offset_q  # Q' delta
    predicted = -(g_q.dot(delta_q) + 0.5 * (kappa * delta_q).dot(delta_q))
    return z, float(predicted)


def _secular_root_small(s2: list[float], a: list[float], radius: float, norm_ls: float) -> float:
    """:func:`_secular_root` on Python floats (the few parameters of a vicinity: no array per iteration)."""
    inverse_radius = 1.0 / radius
    lower = 0.0
    upper = math.sqrt(sum([v * v for v in a])) * inverse_radius
    lam = 0.0
    f = 1.0 / norm_ls - inverse_radius
    pairs = list(zip(a, s2, strict=True))
    y = [ai / si for ai, si in pairs]
    for _ in range(200):
        phi = sum([v * v for v in y])
        derivative = sum([v * v / (si + lam) for v, (_, si) in zip(y, pairs, strict=True)]) / (phi * math.sqrt(phi))
        if f < 0.0:
            lower = max(lower, lam)
        else:
            upper = min(upper, lam)
        step = -f / derivative if derivative > 0.0 else math.inf
        candidate = lam + step
        if not (lower <= candidate <= upper) or not math.isfinite(candidate):
            candidate = 0.5 * (lower + upper)
        if f == 0.0 or abs(step) <= 4.0 * _EPS * lam or upper - lower <= 4.0 * _EPS * upper:
            if lower <= candidate <= upper:
                lam = candidate
            break
        lam = candidate
        y = [ai / (si + lam) for ai, si in pairs]
        f = 1.0 / math.sqrt(sum([v * v for v in y])) - inverse_radius
    return lam


def _secular_root_pair(s0: float, s1: float, a0: float, a1: float, radius: float, norm_ls: float) -> float:
    """:func:`_secular_root_small` of two parameters (the same operations in the same order, bit for bit)."""
    inverse_radius = 1.0 / radius
    lower = 0.0
    upper = math.sqrt(a0 * a0 + a1 * a1) * inverse_radius
    lam = 0.0
    f = 1.0 / norm_ls - inverse_radius
    y0, y1 = a0 / s0, a1 / s1
    tol = 4.0 * _EPS
    for _ in range(200):
        q0, q1 = y0 * y0, y1 * y1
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
        y0, y1 = a0 / (s0 + lam), a1 / (s1 + lam)
        f = 1.0 / math.sqrt(y0 * y0 + y1 * y1) - inverse_radius
    return lam


def _secant_update(S: NDArray, s: NDArray, y_sharp: NDArray) -> NDArray:
    r"""The symmetric rank-one secant update of ``S ~ sum_i r_i Hess r_i`` (structured as in NL2SOL).

    ``s`` the step and ``y_sharp = (J_+ - J)' r_+`` (the change of the gradient ``J'r`` that
    ``J'J`` does not explain): ``S_+ = S + d d' / (d's)``, ``d = y_sharp - S s``, so that
    ``S_+ s = y_sharp``.  Symmetric rank one rather than BFGS-like: on the edge of the ball the
    Hessian of ``V_M^2 / 2`` along the sphere may be indefinite (the ball's multiplier makes up
    for it).  Skipped when ``d's`` is negligible.
    """
    d = y_sharp - S.dot(s)
    ds = float(d.dot(s))
    if not abs(ds) > 1e-8 * math.sqrt(float(d.dot(d)) * float(s.dot(s))) or not math.isfinite(ds):
        return S
    updated = S + d[:, None] * d / ds  # np.outer(d, d) / ds: the same products, without the function call
    return updated if np.isfinite(updated).all() else S


def _difference_jacobian(evaluate, theta: NDArray, r: NDArray) -> NDArray | None:
    """The forward-difference Jacobian of the residual at ``theta`` (backwards where forward fails)."""
    p = theta.shape[0]
    J = np.empty((r.shape[0], p))
    for j in range(p):
        h = 1e-7 * max(1.0, abs(theta[j]))
        step_theta = theta.copy()
        step_theta[j] += h
        evaluated = evaluate(step_theta)
        if evaluated is None:  # e.g. outside the family's domain: difference backwards
            step_theta[j] = theta[j] - h
            h = -h
            evaluated = evaluate(step_theta)
            if evaluated is None:
                return None
        J[:, j] = (evaluated[1].residual_vector - r) / h
    return J


# ---------------------------------------------------------------------- the fast path of a vicinity
#: ``_TOEPLITZ_INDEX[L][i, k] = i - k`` below the diagonal, ``L`` above (an appended zero).
_TOEPLITZ_INDEX: dict[int, NDArray[np.intp]] = {}


def _toeplitz_index(L: int) -> NDArray[np.intp]:
    index = _TOEPLITZ_INDEX.get(L)
    if index is None:
        rows, cols = np.indices((L, L))
        index = rows - cols
        index[index < 0] = L
        index = _TOEPLITZ_INDEX.setdefault(L, index)
    return index


#: The LAPACK SVD of the vicinity search and its workspace size per shape.
_GESDD, _GESDD_LWORK = scipy.linalg.get_lapack_funcs(("gesdd", "gesdd_lwork"), (np.zeros((1, 1)),))
_GESDD_WORK: dict[tuple[int, int], int] = {}


def _search_svd(W: NDArray[np.float64]) -> SVDFactors:
    """:func:`_svd_factors` (bit for bit) by the LAPACK routine called directly: the search's many small SVDs."""
    m, n = W.shape
    lwork = _GESDD_WORK.get((m, n))
    if lwork is None:
        work, info = _GESDD_LWORK(m, n, compute_uv=1, full_matrices=0)
        if info != 0 or m == 0 or n == 0:
            return _svd_factors(W)
        lwork = _GESDD_WORK.setdefault((m, n), max(int(work.real), 1))
    U, s, Vt, info = _GESDD(W, compute_uv=1, lwork=lwork, full_matrices=0)
    if info != 0 or not math.isfinite(s.sum()):  # (a sum that overflows takes the same path, to the same result)
        return _svd_factors(W)  # with its fallback to gesvd
    rank = int(np.count_nonzero(s > max(m, n) * _EPS * s[0])) if s[0] > 0.0 else 0
    U, Vt = np.ascontiguousarray(U[:, :rank]), np.ascontiguousarray(Vt[:rank])
    factors = object.__new__(SVDFactors)  # SVDFactors(W, U, s, Vt) without the frozen __init__
    factors.__dict__.update(W=W, U=U, s=s[:rank].copy(), Vt=Vt, Ut=U.T, V=Vt.T)
    return factors


def _point_lifting(point: Any, L: int, derivatives: bool) -> tuple[NDArray, NDArray]:
    r"""``F_L`` and ``G_L`` of a family point, and with ``derivatives`` their derivatives in ``theta``.

    ``F_L`` (rows ``C A^k``) and the Markov parameters ``g`` of ``G_L`` (``D, CB, CAB, ...``) by
    the recursion :math:`R_{k+1} = R_k \hat A` on the row :math:`R_0 = [C, \partial_1 C, ..]` with
    the block matrix :math:`\hat A = [[A, \partial_1 A, ..], [0, A, 0], ..]`, whose powers carry
    the product rule: :math:`R_k = [C A^k, \partial_1 (C A^k), ..]` and
    :math:`R_{k-1} [[B, \partial_1 B, ..], [0, B, ..], ..] = [g_k, \partial_1 g_k, ..]`.  Returns
    ``F`` (q, L, n) and ``G`` (q, L, L): index 0 the values, ``1 + j`` the derivatives in
    ``theta[j]`` (``q = 1`` without derivatives).
    """
    A, B, C = point.A, point.B, point.C
    n = A.shape[0]
    if derivatives:
        dA = np.asarray(point.dA)
        p = dA.shape[0]
        q = p + 1
        A_to, A_from, M_to, M_from = _lift_layout(n, p)
        A_hat = np.zeros(q * n * q * n)
        A_hat[A_to] = np.concatenate([A.reshape(-1), dA.reshape(-1)])[A_from]
        A_hat = A_hat.reshape(q * n, q * n)
        M = np.zeros(q * n * q)
        M[M_to] = np.concatenate([B, np.asarray(point.dB).reshape(-1)])[M_from]
        M = M.reshape(q * n, q)
        R0 = np.concatenate([C, np.asarray(point.dC).reshape(-1)])
        g0 = np.concatenate([[point.D], np.asarray(point.dD)])
    else:
        q, A_hat, R0, M, g0 = 1, A, C, B.reshape(n, 1), np.array([point.D])
    R = np.empty((L, q * n))
    R[0] = R0
    for k in range(1, L):
        R[k - 1].dot(A_hat, out=R[k])
    g = np.zeros((q, L + 1))  # the appended zero fills the Toeplitz matrix above its diagonal
    g[:, 0] = g0
    g[:, 1:L] = R[:-1].dot(M).T
    return R.reshape(L, q, n).transpose(1, 0, 2), g[:, _toeplitz_index(L)]


#: ``_LIFT_LAYOUT[n, p]``: where :func:`_point_lifting` writes ``[A, dA]`` into ``A_hat`` and ``[B, dB]`` into ``M``.
_LIFT_LAYOUT: dict[tuple[int, int], tuple[NDArray[np.intp], ...]] = {}


def _lift_layout(n: int, p: int) -> tuple[NDArray[np.intp], ...]:
    r"""The flat indices of :func:`_point_lifting`'s block matrices (``q = p + 1``), made once per ``(n, p)``.

    ``A_hat`` (q n, q n): ``A`` in every diagonal block, ``dA[j]`` in the block ``(0, j + 1)``; ``M``
    (q n, q): ``B`` in the column ``j`` of the block row ``j``, ``dB[j]`` in the column ``j + 1`` of
    the block row 0.  Returns ``(A_to, A_from, M_to, M_from)``: ``A_hat.flat[A_to] = [A.flat, dA.flat][A_from]``
    and ``M.flat[M_to] = [B, dB.flat][M_from]``.
    """
    layout = _LIFT_LAYOUT.get((n, p))
    if layout is None:
        q = p + 1
        rows, cols = np.indices((n, n))
        A_to = [((j * n + rows) * (q * n) + j * n + cols).reshape(-1) for j in range(q)]
        A_from = [(rows * n + cols).reshape(-1)] * q
        A_to += [(rows * (q * n) + (j + 1) * n + cols).reshape(-1) for j in range(p)]
        A_from += [n * n + j * n * n + (rows * n + cols).reshape(-1) for j in range(p)]
        r = np.arange(n)
        M_to = [(j * n + r) * q + j for j in range(q)] + [r * q + j + 1 for j in range(p)]
        M_from = [r] * q + [n + j * n + r for j in range(p)]
        layout = _LIFT_LAYOUT.setdefault((n, p), tuple(np.concatenate(v) for v in (A_to, A_from, M_to, M_from)))
    return layout


def _static_disturbance(point: Any) -> float:
    """``D_d`` of a point whose ``H_L = D_d I`` (``E = 0``); raises ModelError otherwise."""
    D_d = float(point.D_d)
    if _nonzero(point.E) or D_d == 0.0:
        raise ModelError("the fast path of a vicinity needs a static disturbance model (E = 0, D_d != 0)")
    return D_d


def _point_window_data(point: Any, L: int) -> tuple[_WindowData, tuple[NDArray, NDArray] | None]:
    """The window data of the fit (2) from a family point (:func:`_window_data` without the state maps).

    And, when the point has derivatives, :func:`_point_derivatives` from the same lifting.
    """
    D_d = _static_disturbance(point)
    derivatives = point.dA is not None and not (_nonzero(point.dE) or _nonzero(point.dD_d))
    F, G = _whitened_lifting(point, L, derivatives, D_d)
    data = _search_window_data(D_d, G[0], _search_svd(F[0]))
    return data, ((F[1:], G[1:]) if derivatives else None)


def _nonzero(array: Any) -> bool:
    """``np.any(array)`` (by ``np.count_nonzero`` where it is an ndarray: the per-point path)."""
    return bool(np.count_nonzero(array)) if type(array) is np.ndarray else bool(np.any(array))


def _search_window_data(D_d: float, HiG: NDArray[np.float64], factors: SVDFactors) -> _WindowData:
    """``_WindowData(None, D_d, HiG, factors, None, None, None)`` without the frozen ``__init__``."""
    data = object.__new__(_WindowData)
    data.__dict__.update(H_fortran=None, D_d=D_d, HiG=HiG, factors=factors, A_power=None, P_u=None, P_d=None,
                         solver=None)
    return data


def _point_derivatives(point: Any, L: int) -> tuple[NDArray, NDArray] | None:
    """``dW = dF_L / D_d`` (p, L, n) and ``d(H_L^{-1} G_L) = dG_L / D_d`` (p, L, L) at a family point.

    None when the point has no derivatives or its disturbance model depends on ``theta``
    (``dE`` or ``dD_d`` nonzero).
    """
    D_d = _static_disturbance(point)
    if point.dA is None or _nonzero(point.dE) or _nonzero(point.dD_d):
        return None
    F, G = _whitened_lifting(point, L, True, D_d)
    return F[1:], G[1:]


def _whitened_lifting(point: Any, L: int, derivatives: bool, D_d: float) -> tuple[NDArray, NDArray]:
    """:func:`_point_lifting` divided by ``D_d`` (``H_L = D_d I``), C-contiguous: the same arrays on every path."""
    F, G = _point_lifting(point, L, derivatives)
    if D_d != 1.0:
        F, G = F / D_d, G / D_d
    return np.ascontiguousarray(F), np.ascontiguousarray(G)


def _fit_point(data: _WindowData, u: NDArray, y: NDArray, observed: NDArray | None,
               rho_x: float) -> tuple[_ModeFit, SVDFactors, BallLSQ]:
    """The fit (2) from a family point's window data (``H_L = D_d I``); with gaps, on the observed rows.

    With ``H_L = D_d I`` the minimum-norm disturbance of a window with gaps is the residual
    ``(y_o - F_o x_0 - G_o u) / D_d`` on the observed samples and 0 on the missing ones (the
    module docstring's ``Q (e - W x_0)``, up to the signs of the QR factors).
    """
    if observed is None:
        factors = data.factors
        e = y / data.D_d if data.D_d != 1.0 else y.copy()
        e -= data.HiG.dot(u)
    else:
        factors = _search_svd(data.factors.W[observed])
        e = y[observed] / data.D_d
        e -= data.HiG[observed].dot(u)
    solution = _ball_lsq_fast(factors, e, rho_x)
    r = solution.residual_vector
    if observed is None:
        d = r
    else:
        d = np.zeros(u.shape[0])
        d[observed] = r
    return _ModeFit(solution.residual, solution.x, d, None, r), factors, solution


def _residual_jacobian(factors: SVDFactors, solution: BallLSQ, dW: NDArray, dHiG: NDArray, u: NDArray,
                       observed: NDArray | None) -> NDArray | None:
    r"""The exact Jacobian ``dr/dtheta`` (m, p) of the residual ``r = e - W x_0`` of the fit (2).

    Variable projection: ``x_0(theta)`` is the ball-constrained minimiser, so with
    ``M = W'W + lambda I`` (``lambda`` the multiplier of :func:`ball_constrained_lsq`) and, per
    parameter, ``de = -d(H^{-1}G) u``, ``v = de - dW x_0``, ``q = dW' r + W' v``:
    ``dx_0 = M^{-1} (q - dlambda x_0)``, with ``dlambda = x_0' M^{-1} q / x_0' M^{-1} x_0`` when the
    ball is active (``||x_0|| = rho_x`` stays) and ``0`` when not; then ``dr = v - W dx_0``.
    ``M^{-1}`` comes from the SVD of ``W``.  None when ``W`` is rank deficient and the ball
    inactive (the minimiser is then not differentiable in general: the caller differences).
    """
    x, r = solution.x, solution.residual_vector
    if observed is not None:
        dW, dHiG = dW[:, observed], dHiG[:, observed]
    v = -(dHiG @ u) - dW @ x  # (p, m)
    if math.isinf(solution.multiplier):  # rho_x = 0: x_0 = 0 whatever theta
        return np.ascontiguousarray(v.T)
    n = x.shape[0]
    if factors.rank < n:
        return None
    W, s, Vt = factors.W, factors.s, factors.Vt
    inverse = 1.0 / (s * s + solution.multiplier)
    q = dW.transpose(0, 2, 1) @ r + v @ W  # (p, n)
    dx = Vt.T @ (inverse[:, None] * (Vt @ q.T))  # (n, p)
    if solution.active:
        Mx = Vt.T @ (inverse * (Vt @ x))
        dx -= np.outer(Mx, (x @ dx) / float(x @ Mx))
    J = v.T - W @ dx
    return J if math.isfinite(J.sum()) or np.all(np.isfinite(J)) else None
