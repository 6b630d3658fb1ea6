"""The semidefinite relaxation (14) of the discrimination problem, and its solvers.

With ``x = [u; 1]`` and ``U = x x'`` the problem of :mod:`afdmpc.solvers.problem` is relaxed to
(eq. 14 of Cheong and Manchester, with the squared normalisation of docs/conventions.rst)

.. math::

    \\min_{U \\succeq 0,\\, s} \\; \\operatorname{tr}(C U) - s
    \\quad \\text{s.t.}\\quad
    \\operatorname{tr}(T_k U) \\ge s, \\quad
    h_j^\\top U h_j \\le 1, \\quad
    \\operatorname{tr}(S_l U) \\ge 1, \\quad
    U_{nn} = 1,

with ``C = [[Q_J, q_J], [q_J', 0]]``, ``T_k = [[P_k, p_k], [p_k', c_k]]`` (the terms whose minimum
the objective subtracts; the epigraph variable ``s`` only when there are terms), ``h_j`` the rows
of ``[Q_c q_c]`` (the paper's form of the infinity-norm bounds) and ``S_l = [[R_l, r_l], [r_l',
s_l]]`` the separation constraints.  Its dual, one LMI of size ``n + 1``, is

.. math::

    \\max \\; \\lambda - \\sum_j \\nu_j + \\sum_l \\eta_l \\quad\\text{s.t.}\\quad
    Z = C - \\sum_k \\mu_k T_k + \\sum_j \\nu_j h_j h_j^\\top - \\sum_l \\eta_l S_l
        - \\sum_r \\zeta_r G_r - \\lambda e e^\\top \\succeq 0,
    \\quad \\textstyle\\sum_k \\mu_k = 1, \\; \\mu, \\nu, \\eta, \\zeta \\ge 0 .

``tighten=True`` adds the valid RLT products ``(1 - sigma_i h_i'x)(1 - sigma_j h_j'x) >= 0``
(``i < j``, ``sigma = +-1``), i.e. ``tr(G_r U) >= 0`` with ``G_r = sym((e - sigma_i h_i)(e -
sigma_j h_j)')``; with ``i = j`` and opposite signs they are the paper's ``h_j'Uh_j <= 1``.

:func:`relax` builds the SDP as plain arrays (:class:`SDPData`), scaled so that the largest entry
of ``C`` and the ``T_k`` is one; :func:`solve_sdp` runs a backend (``"fast"``: the dense
interior-point method of :mod:`.sdp_fast`; ``"clarabel"``: Clarabel called directly) and maps
the solution back to the problem's units.  The ``lower_bound`` of a solution is certified: it is
the dual objective at a multiplier vector that was checked to be dual feasible (``Z`` positive
semidefinite after an explicit correction, see :func:`certify_dual`), never an unchecked number.

:func:`relax` runs at every control step, so it only copies the data once into the homogenised
matrices (about 15 microseconds at the paper's example); the trace direction that the
certificate may need (:class:`SDPData`) is computed on first use and memoised per bound matrix.
The fast backend passes :func:`certify_dual` a compiled eigenvalue routine and builds its
solution with :func:`assemble_solution`; the Clarabel backend uses :func:`finish_solution`.
"""

from __future__ import annotations

import enum
import importlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..errors import ProblemError, SolverUnavailableError
from ..settings import number_setting
from .problem import DiscriminationProblem

__all__ = [
    "SDPData",
    "SDPStatus",
    "SDPSolution",
    "relax",
    "solve_sdp",
    "available_solvers",
    "certify_dual",
    "relaxation_residual",
    "numerical_rank",
    "RANK_TOLERANCE",
    "DualCertificate",
    "dual_slack",
    "assemble_solution",
    "finish_solution",
    "failed_solution",
    "FarkasCertificate",
    "certify_farkas",
    "VACUOUS_RESIDUAL",
]

RANK_TOLERANCE = 1e-6  # eigenvalues of U above this times the largest count towards its rank
VACUOUS_RESIDUAL = 1e-3  # a primal residual (or bound-above-objective excess) past this: no information


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class SDPData:
    """The relaxation (14) as plain, scaled arrays (see the module docstring).

    Attributes
    ----------
    n
        Dimension of ``u``; every matrix is ``(n + 1) x (n + 1)``.
    C, T
        Objective matrix and the terms' matrices (K, n+1, n+1), both divided by ``objective_scale``.
    h
        Rows ``[a_j; b_j]`` (J, n+1) of the bounds ``h_j'Uh_j <= 1`` (not scaled).
    S, S_rhs
        Separation constraints ``tr(S_l U) >= S_rhs_l``: each ``S_l`` divided by ``S_scale_l``
        and ``S_rhs_l = 1 / S_scale_l``.
    rlt_index, rlt_sign
        ``tighten`` rows: ``(e - sign[r,0] h[index[r,0]])' U (e - sign[r,1] h[index[r,1]]) >= 0``.
    objective_scale
        The SDP value in the problem's units is ``objective_scale * (tr(C U) - s)``.
    trace_direction, trace_direction_nu, trace_direction_lambda, trace_direction_min_eig, trace_bound
        (Properties, computed on first use and memoised per ``h``.)
        ``D = sum_j nu_j h_j h_j' + lambda e e'`` with ``D >= d_min I`` (checked), hence
        ``tr(U) <= trace_bound = (sum(nu) + lambda) / d_min`` on the feasible set; used to
        repair a multiplier vector whose ``Z`` has a tiny negative eigenvalue.  ``trace_bound``
        is ``inf`` (and the direction zero) when the rows do not bound ``u``.
    tighten
        Whether the RLT rows are present.
    term_shift, separation_shift
        The ``shift`` of the problem's terms and separation constraints
        (:class:`~afdmpc.solvers.problem.QuadraticTerms`): where a row of ``T`` (of ``S``) will
        be in the next closed-loop step's relaxation, a hint for constraint generation only.
    """

    n: int
    C: np.ndarray
    T: np.ndarray
    h: np.ndarray
    S: np.ndarray
    S_rhs: np.ndarray
    S_scale: np.ndarray
    rlt_index: np.ndarray
    rlt_sign: np.ndarray
    objective_scale: float
    tighten: bool = False
    term_shift: int = 0
    separation_shift: int = 0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # -- sizes ------------------------------------------------------------------------------
    @property
    def size(self) -> int:
        """Order ``n + 1`` of the matrix variable ``U``."""
        return self.n + 1

    @property
    def K(self) -> int:
        return self.T.shape[0]

    @property
    def J(self) -> int:
        return self.h.shape[0]

    @property
    def L(self) -> int:
        return self.S.shape[0]

    @property
    def R(self) -> int:
        return self.rlt_index.shape[0]

    @property
    def has_epigraph(self) -> bool:
        """Whether the epigraph variable ``s`` (and ``sum mu = 1``) is present (``K > 0``)."""
        return self.K > 0

    # -- the trace direction (memoised per h: the bounds seldom change between control steps) --
    @property
    def _trace(self) -> _TraceDirection:
        cached = self._cache.get("trace")
        if cached is None:
            cached = _trace_direction_of(self.h.tobytes(), self.h.shape[0], self.n)
            self._cache["trace"] = cached
        return cached

    @property
    def trace_direction(self) -> np.ndarray:
        return self._trace.direction

    @property
    def trace_direction_nu(self) -> np.ndarray:
        return self._trace.nu

    @property
    def trace_direction_lambda(self) -> float:
        return self._trace.lam

    @property
    def trace_direction_min_eig(self) -> float:
        return self._trace.min_eig

    @property
    def trace_bound(self) -> float:
        return self._trace.bound

    # -- derived matrices (cached) -------------------------------------------------------------
    @property
    def rlt_vectors(self) -> tuple[np.ndarray, np.ndarray]:
        """``(g, g')`` (R, n+1) each: row r is ``g_r' U g'_r >= 0``."""
        if "rlt" not in self._cache:
            e = np.zeros(self.size)
            e[-1] = 1.0
            left = e - self.rlt_sign[:, :1] * self.h[self.rlt_index[:, 0]]
            right = e - self.rlt_sign[:, 1:] * self.h[self.rlt_index[:, 1]]
            self._cache["rlt"] = (_frozen(left), _frozen(right))
        return self._cache["rlt"]

    @property
    def G(self) -> np.ndarray:
        """The RLT matrices ``sym(g_r g'_r')`` (R, n+1, n+1)."""
        if "G" not in self._cache:
            left, right = self.rlt_vectors
            outer = left[:, :, None] * right[:, None, :]
            self._cache["G"] = _frozen(0.5 * (outer + np.swapaxes(outer, 1, 2)))
        return self._cache["G"]

    # -- maps back to the problem's units -----------------------------------------------------
    def objective(self, U: np.ndarray) -> float:
        """The relaxation's objective ``tr(C U) - min_k tr(T_k U)`` at ``U``, in the problem's units."""
        value = float(np.sum(self.C * U))
        if self.K:
            value -= float(np.min(np.einsum("kij,ij->k", self.T, U)))
        return self.objective_scale * value


@dataclass(frozen=True, eq=False)
class _TraceDirection:
    """``D = sum_j nu_j h_j h_j' + lam e e' >= min_eig I`` (checked) and ``trace_bound``."""

    nu: np.ndarray
    lam: float
    min_eig: float
    direction: np.ndarray
    bound: float


def _trace_direction(h: np.ndarray, n: int) -> tuple[np.ndarray, float, float]:
    """Multipliers ``nu >= 0, lambda`` with ``sum nu_j h_j h_j' + lambda e e' >= I``.

    Uniform ``nu_j = t``: with ``h_j = [a_j; b_j]``, ``A = [a_j']`` and ``g = A'b``, the matrix
    ``t H'H + lambda ee' - I`` is PSD iff ``t A'A > I`` and
    ``lambda >= 1 - t b'b + t^2 g'(t A'A - I)^{-1} g`` (Schur complement).  ``t`` is chosen on a
    short grid to make ``J t + lambda`` (the trace bound) small.  Returns ``(nu, lambda, min_eig)``
    where ``min_eig`` is the checked smallest eigenvalue of the direction (``>= 1`` nominally);
    ``nu`` is empty when the rows do not bound ``u``.
    """
    J = h.shape[0]
    if J == 0:
        return np.zeros(0), 0.0, 0.0
    A, b = h[:, :n], h[:, n]
    sigma, V = _gram_eigen(np.ascontiguousarray(A).tobytes(), J, n)
    if sigma[0] <= 1e-12 * max(1.0, sigma[-1]):
        return np.zeros(J), 0.0, 0.0
    g = V.T @ (A.T @ b)
    # the grid of t, vectorised: lam(t) = 1 - t b'b + t^2 sum g_i^2 / (t sigma_i - 1)
    factors = np.array([1.02, 1.1, 1.25, 1.5, 2.0, 3.0, 5.0])
    t_grid = factors / sigma[0]
    lam_grid = (1.0 - t_grid * float(b @ b)
                + t_grid**2 * np.sum(g * g / (t_grid[:, None] * sigma[None, :] - 1.0), axis=1))
    lam_grid += 1e-9 * (1.0 + np.abs(lam_grid))  # a margin against round-off in the check below
    best = int(np.argmin(J * t_grid + lam_grid))  # the first of equal bounds, as a loop would pick
    t, lam = float(t_grid[best]), float(lam_grid[best])
    nu = np.full(J, t)
    D = t * h.T @ h
    D[n, n] += lam
    min_eig = float(np.linalg.eigvalsh(D)[0])
    if not min_eig > 0.5:
        return np.zeros(J), 0.0, 0.0
    return nu, lam, min_eig


@lru_cache(maxsize=16)
def _gram_eigen(A_bytes: bytes, J: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``eigh(A'A)`` of the bound rows ``A`` (J, n), memoised on their bytes: where only the
    offsets ``b`` move from step to step (rate bounds, output bounds), it is computed once."""
    A = np.frombuffer(A_bytes, dtype=float).reshape(J, n)
    sigma, V = np.linalg.eigh(A.T @ A)
    return _frozen(sigma), _frozen(V)


@lru_cache(maxsize=64)
def _trace_direction_of(h_bytes: bytes, J: int, n: int) -> _TraceDirection:
    """:func:`_trace_direction` memoised on the bytes of ``h`` (the bounds of a controller's
    mode change only with its rate or output bounds, and not at all at the paper's example)."""
    h = np.frombuffer(h_bytes, dtype=float).reshape(J, n + 1)
    nu, lam, min_eig = _trace_direction(h, n)
    if min_eig > 0.0:
        direction = nu[0] * h.T @ h
        direction[n, n] += lam
        bound = float(np.sum(nu) + lam) / min_eig
    else:
        direction = np.zeros((n + 1, n + 1))
        bound = math.inf
    return _TraceDirection(_frozen(nu), float(lam), float(min_eig), _frozen(direction), bound)


@lru_cache(maxsize=32)
def _rlt_tables(J: int) -> tuple[np.ndarray, np.ndarray]:
    """The RLT rows' index and sign tables for ``J`` bounds (read-only; built once per ``J``):
    every pair ``i < j`` with the four sign combinations."""
    if J > 1:
        pairs = [(i, j) for i in range(J) for j in range(i + 1, J)]
        index = np.array([p for p in pairs for _ in range(4)], dtype=np.int64)
        sign = np.array([sg for _ in pairs for sg in ((1, 1), (1, -1), (-1, 1), (-1, -1))], dtype=float)
    else:
        index = np.zeros((0, 2), dtype=np.int64)
        sign = np.zeros((0, 2))
    index.setflags(write=False)
    sign.setflags(write=False)
    return index, sign


def relax(problem: DiscriminationProblem, *, tighten: bool = False) -> SDPData:
    """Build the semidefinite relaxation (14) of ``problem`` as scaled plain arrays.

    Parameters
    ----------
    problem
        The nonconvex problem (common form of eqs. 11-13).
    tighten
        Add the RLT products of pairs of bounds (valid, tighter, but ``2 J (J - 1)`` more rows).

    Returns
    -------
    SDPData
        ``C`` and the ``T_k`` divided by the largest entry of any of them (the raw terms of the
        example reach ~1e5), each separation matrix by its own largest entry.  This runs at
        every control step: it only copies the data once into the homogenised matrices (the
        trace direction is computed on first use and memoised per bound matrix).
    """
    if not isinstance(problem, DiscriminationProblem):
        raise ProblemError(f"problem: expected a DiscriminationProblem, got {type(problem).__name__}")
    n = problem.n
    m = n + 1
    terms = problem.terms
    sep = problem.separation
    Q_c = problem.Q_c
    K, L = terms.M.shape[0], sep.M.shape[0]
    # C and the T_k in one buffer: one pass finds the scale, one divides (this runs every step)
    CT = np.empty((K + 1, m, m))
    CT[0, :n, :n] = problem.Q_J
    CT[0, :n, n] = problem.q_J
    CT[0, n, :n] = problem.q_J
    CT[0, n, n] = 0.0
    if K:
        CT[1:, :n, :n] = terms.M
        CT[1:, :n, n] = terms.m
        CT[1:, n, :n] = terms.m
        CT[1:, n, n] = terms.z
    scale = max(float(CT.max()), -float(CT.min()))
    scale = scale if scale > 0.0 else 1.0
    CT /= scale
    CT.setflags(write=False)
    C, T = CT[0], CT[1:]
    S = np.empty((L, m, m))
    if L:
        S[:, :n, :n] = sep.M
        S[:, :n, n] = sep.m
        S[:, n, :n] = sep.m
        S[:, n, n] = sep.z
        S_scale = np.maximum(np.abs(S).reshape(L, -1).max(axis=1), 1e-300)
        S /= S_scale[:, None, None]
    else:
        S_scale = np.zeros(0)
    J = Q_c.shape[0]
    h = np.empty((J, m))
    h[:, :n] = Q_c
    h[:, n] = problem.q_c

    index, sign = _rlt_tables(J if tighten else 0)
    for arr in (S, h, S_scale):
        arr.setflags(write=False)
    S_rhs = 1.0 / S_scale if L else np.zeros(0)
    S_rhs.setflags(write=False)
    return SDPData(
        n=n,
        C=C,
        T=T,
        h=h,
        S=S,
        S_rhs=S_rhs,
        S_scale=S_scale,
        rlt_index=index,
        rlt_sign=sign,
        objective_scale=scale,
        tighten=bool(tighten),
        term_shift=terms.shift,
        separation_shift=sep.shift,
    )


class SDPStatus(enum.StrEnum):
    """What a solve of the relaxation achieved."""

    OPTIMAL = "optimal"  # converged; lower_bound certified
    INACCURATE = "inaccurate"  # a U was found but the tolerance or the certificate was not reached
    INFEASIBLE = "infeasible"  # the relaxation (hence the problem) has no feasible point
    UNBOUNDED = "unbounded"  # the relaxation is unbounded below (the rows do not bound u)
    MAX_ITERATIONS = "max_iterations"  # stopped by the iteration limit
    TIME_LIMIT = "time_limit"  # stopped by the deadline
    FAILED = "failed"  # numerical failure; nothing usable


@dataclass(frozen=True, eq=False)
class SDPSolution:
    """A solution of the relaxation (14), in the problem's units.

    Attributes
    ----------
    U
        ``(n+1) x (n+1)`` symmetric PSD matrix (``None`` unless OPTIMAL/INACCURATE/MAX_ITERATIONS,
        or TIME_LIMIT when the solve was stopped with an iterate).
    s
        Epigraph variable (``min_k tr(T_k U)`` at the optimum; 0 without terms).
    primal_objective
        ``tr(C U) - min_k tr(T_k U)`` evaluated at the returned ``U``.
    lower_bound
        Certified lower bound on the SDP optimum, hence on the nonconvex problem; ``None`` when it
        could not be certified.
    rank
        Numerical rank of ``U`` (eigenvalues above ``RANK_TOLERANCE`` times the largest).
    lam, mu, nu, eta, zeta
        Dual multipliers (problem units) of ``U_nn = 1``, the terms, the bounds, the separation
        constraints and the RLT rows; the certified ones when ``lower_bound`` is not None.
    primal_residual
        Largest violation of a constraint of the relaxation by ``U`` (including ``-lambda_min(U)``).
    infeasibility
        With status INFEASIBLE from the fast backend: the checked :class:`FarkasCertificate`.
    """

    U: np.ndarray | None
    s: float
    primal_objective: float
    lower_bound: float | None
    status: SDPStatus
    iterations: int
    solve_ms: float
    rank: int | None
    lam: float = math.nan
    mu: np.ndarray = field(default_factory=lambda: np.zeros(0))
    nu: np.ndarray = field(default_factory=lambda: np.zeros(0))
    eta: np.ndarray = field(default_factory=lambda: np.zeros(0))
    zeta: np.ndarray = field(default_factory=lambda: np.zeros(0))
    primal_residual: float = math.nan
    solver: str = ""
    message: str = ""
    infeasibility: FarkasCertificate | None = None

    @property
    def is_vacuous(self) -> bool:
        """Whether a returned matrix and bound carry no information about the problem.

        True when ``U`` violates the relaxation by far more than any solver tolerance (a primal
        residual above :data:`VACUOUS_RESIDUAL`), or when the certified bound lies far above the
        objective at ``U`` (by more than :data:`VACUOUS_RESIDUAL` relative): a bound above every
        value the primal attains means ``U`` is far from feasible (or the relaxation has no
        feasible point at all, where every number is a valid bound).  Such a solution should be
        solved again by another backend, not used.
        """
        if self.U is None:
            return False
        if not self.primal_residual <= VACUOUS_RESIDUAL:  # (NaN included)
            return True
        return (self.lower_bound is not None
                and self.lower_bound - self.primal_objective > VACUOUS_RESIDUAL * max(1.0, abs(self.primal_objective)))

    @property
    def u(self) -> np.ndarray | None:
        """``U[:n, n]``: the point ``phi`` of Algorithm 1 (the optimum itself when rank one)."""
        return None if self.U is None else self.U[:-1, -1].copy()

    @property
    def gap(self) -> float | None:
        """``primal_objective - lower_bound`` (None without a certified bound)."""
        if self.lower_bound is None or self.U is None:
            return None
        return self.primal_objective - self.lower_bound


def failed_solution(status: SDPStatus, solver: str, message: str, iterations: int = 0,
                    solve_ms: float = 0.0, infeasibility: FarkasCertificate | None = None) -> SDPSolution:
    """A solution without a point (FAILED, INFEASIBLE, UNBOUNDED or TIME_LIMIT)."""
    return SDPSolution(U=None, s=math.nan, primal_objective=math.nan, lower_bound=None, status=status,
                       iterations=iterations, solve_ms=solve_ms, rank=None, solver=solver, message=message,
                       infeasibility=infeasibility)


# -- shared post-processing ---------------------------------------------------------------------
def numerical_rank(U: np.ndarray, tol: float = RANK_TOLERANCE, eigenvalues: np.ndarray | None = None) -> int:
    """Number of eigenvalues of ``U`` above ``tol`` times the largest."""
    eig = np.linalg.eigvalsh(U) if eigenvalues is None else eigenvalues
    top = float(eig[-1])
    if top <= 0.0:
        return 0
    return int(np.sum(eig > tol * top))


def relaxation_residual(data: SDPData, U: np.ndarray, eigenvalues: np.ndarray | None = None) -> float:
    """Largest violation by ``U`` of a constraint of the relaxation (the epigraph excluded).

    Bounds ``h_j'Uh_j - 1``, separation ``S_rhs_l - tr(S_l U)`` (scaled rows), RLT rows,
    ``|U_nn - 1|`` and ``-lambda_min(U)``.
    """
    worst = abs(float(U[-1, -1]) - 1.0)
    eig = np.linalg.eigvalsh(U) if eigenvalues is None else eigenvalues
    worst = max(worst, -float(eig[0]))
    if data.J:
        worst = max(worst, float(np.max(np.einsum("ji,ik,jk->j", data.h, U, data.h))) - 1.0)
    if data.L:
        worst = max(worst, float(np.max(data.S_rhs - np.einsum("lij,ij->l", data.S, U))))
    if data.R:
        left, right = data.rlt_vectors
        worst = max(worst, -float(np.min(np.einsum("ri,ik,rk->r", left, U, right))))
    return max(worst, 0.0)


@dataclass(frozen=True, eq=False)
class DualCertificate:
    """A checked dual-feasible point (scaled units) and its objective (a lower bound)."""

    lower_bound: float | None  # scaled units; None if not certified
    lam: float
    mu: np.ndarray
    nu: np.ndarray
    eta: np.ndarray
    zeta: np.ndarray
    correction: float  # the multiple of the trace direction that was added (0 if none)


def dual_slack(data: SDPData, lam: float, mu: np.ndarray, nu: np.ndarray, eta: np.ndarray,
               zeta: np.ndarray) -> np.ndarray:
    """``Z = C - sum mu_k T_k + sum nu_j h_j h_j' - sum eta_l S_l - sum zeta_r G_r - lam e e'`` (scaled)."""
    Z = data.C.copy()
    if data.K:
        Z -= np.einsum("k,kij->ij", mu, data.T)
    if data.J:
        Z += (data.h.T * nu) @ data.h
    if data.L:
        Z -= np.einsum("l,lij->ij", eta, data.S)
    if data.R:
        Z -= np.einsum("r,rij->ij", zeta, data.G)
    Z[-1, -1] -= lam
    return 0.5 * (Z + Z.T)


SlackExtremes = Callable[[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray], tuple[float, float]]


def _numpy_slack_extremes(data: SDPData) -> SlackExtremes:
    """``(lambda_min(Z), ||Z||_F)`` of :func:`dual_slack` by LAPACK (the reference hook)."""

    def extremes(lam, mu, nu, eta, zeta):
        Z = dual_slack(data, lam, mu, nu, eta, zeta)
        return float(np.linalg.eigvalsh(Z)[0]), float(np.linalg.norm(Z))

    return extremes


def certify_dual(data: SDPData, lam: float, mu: np.ndarray, nu: np.ndarray, eta: np.ndarray,
                 zeta: np.ndarray, *, slack_extremes: SlackExtremes | None = None) -> DualCertificate:
    """Turn approximate multipliers (scaled units) into a certified lower bound on the SDP.

    The multipliers are projected onto their sign constraints and ``mu`` onto ``sum mu = 1``;
    then ``Z`` is formed exactly from the full data and its smallest eigenvalue ``z_min``
    computed (``eigvalsh``, or the compiled Householder + Sturm bisection of ``slack_extremes``,
    are backward stable: the error is below ``m * eps * ||Z||``, covered by the margin below).
    If ``z_min < margin``, a multiple ``t`` of the trace direction ``D >= d_min I`` is added
    (``nu += t nu_D``, ``lam -= t lam_D``), which raises every eigenvalue of ``Z`` by at least
    ``t d_min`` and lowers the dual objective by ``t (sum nu_D + lam_D)``; the result is checked
    again.  The bound is the dual objective ``lam - sum nu + sum eta_l S_rhs_l`` at that point,
    which weak duality makes a lower bound on ``tr(C U) - s`` for every feasible ``(U, s)``.
    Returns ``lower_bound=None`` when no certificate could be made (no trace direction and
    ``Z`` not PSD).

    ``slack_extremes(lam, mu, nu, eta, zeta) -> (lambda_min lower estimate, ||Z||_F)`` replaces
    the LAPACK evaluation (the fast backend passes a compiled one).
    """
    mu = np.maximum(np.asarray(mu, dtype=float), 0.0)
    nu = np.maximum(np.asarray(nu, dtype=float), 0.0)
    eta = np.maximum(np.asarray(eta, dtype=float), 0.0)
    zeta = np.maximum(np.asarray(zeta, dtype=float), 0.0)
    lam = float(lam)
    if data.K:
        total = float(np.sum(mu))
        if not (total > 0.0 and math.isfinite(total)):
            return DualCertificate(None, lam, mu, nu, eta, zeta, 0.0)
        mu = mu / total
    # one sum per vector: non-finite if any entry is (or, conservatively, if a sum overflows)
    if not (math.isfinite(lam) and math.isfinite(float(np.sum(nu)) + float(np.sum(eta))
                                                 + float(np.sum(zeta)))):
        return DualCertificate(None, lam, mu, nu, eta, zeta, 0.0)
    extremes = slack_extremes if slack_extremes is not None else _numpy_slack_extremes(data)
    m = data.size
    correction = 0.0
    for _attempt in range(3):
        z_min, z_norm = extremes(lam, mu, nu, eta, zeta)
        margin = 16.0 * m * np.finfo(float).eps * (1.0 + z_norm)
        if z_min >= margin:
            bound = lam - float(np.sum(nu)) + float(eta @ data.S_rhs)
            return DualCertificate(bound, lam, mu, nu, eta, zeta, correction)
        if not data.trace_direction_min_eig > 0.0 or not math.isfinite(z_min):
            break
        step = (2.0 * margin - z_min) / data.trace_direction_min_eig
        nu = nu + step * data.trace_direction_nu
        lam = lam - step * data.trace_direction_lambda
        correction += step
    return DualCertificate(None, lam, mu, nu, eta, zeta, correction)


@dataclass(frozen=True, eq=False)
class FarkasCertificate:
    """A checked proof that the relaxation (14) has no feasible point (scaled units).

    Multipliers ``lam`` (free), ``nu, eta, zeta >= 0`` of ``U_nn = 1``, the bounds, the separation
    and the RLT rows (the terms get none: ``s`` is free) with

    .. math::

        Y = \\sum_j \\nu_j h_j h_j^\\top - \\sum_l \\eta_l S_l - \\sum_r \\zeta_r G_r - \\lambda e e^\\top
        \\succeq 0 \\quad\\text{and}\\quad
        \\lambda - \\sum_j \\nu_j + \\sum_l \\eta_l\\, \\mathrm{rhs}_l > 0 .

    For a feasible ``U``, ``0 <= tr(Y U) <= sum nu - lam - sum eta rhs < 0``: a contradiction.
    ``value`` is the (positive) dual objective of the ray normalised to ``sum eta = 1``;
    ``min_eig`` the checked smallest eigenvalue of ``Y``.
    """

    value: float
    min_eig: float
    lam: float
    nu: np.ndarray
    eta: np.ndarray
    zeta: np.ndarray


def certify_farkas(data: SDPData, lam: float, nu: np.ndarray, eta: np.ndarray,
                   zeta: np.ndarray) -> FarkasCertificate | None:
    """Check a candidate Farkas ray of the relaxation (14) (scaled units); None if it is no proof.

    The multipliers are projected onto their signs and normalised (``sum eta = 1``, or the
    largest entry when there are no separation rows); ``Y`` of :class:`FarkasCertificate` is
    formed exactly from the data and its smallest eigenvalue computed by LAPACK (backward stable:
    error below ``m eps ||Y||``).  If it is below a margin of that size, a multiple of the trace
    direction ``D >= d_min I`` is added (``nu += t nu_D``, ``lam -= t lam_D``), which lowers the
    objective by ``t (sum nu_D + lam_D)``; the ray is a proof when ``Y`` then clears the margin
    and the objective is still positive by more than round-off.
    """
    nu = np.maximum(np.asarray(nu, dtype=float), 0.0)
    eta = np.maximum(np.asarray(eta, dtype=float), 0.0)
    zeta = np.maximum(np.asarray(zeta, dtype=float), 0.0)
    lam = float(lam)
    norm = float(np.sum(eta)) if data.L else max(float(np.max(nu, initial=0.0)), float(np.max(zeta, initial=0.0)))
    if not (norm > 0.0 and math.isfinite(norm) and math.isfinite(lam)):
        return None
    lam, nu, eta, zeta = lam / norm, nu / norm, eta / norm, zeta / norm
    if not all(math.isfinite(float(np.sum(v))) for v in (nu, eta, zeta)):
        return None
    m = data.size
    zero = SDPData(n=data.n, C=np.zeros((m, m)), T=np.zeros((0, m, m)), h=data.h, S=data.S,
                   S_rhs=data.S_rhs, S_scale=data.S_scale, rlt_index=data.rlt_index, rlt_sign=data.rlt_sign,
                   objective_scale=1.0, tighten=data.tighten)
    for _attempt in range(3):
        Y = dual_slack(zero, lam, np.zeros(0), nu, eta, zeta)
        y_min = float(np.linalg.eigvalsh(Y)[0])
        y_norm = float(np.linalg.norm(Y))
        margin = 16.0 * m * np.finfo(float).eps * (1.0 + y_norm)
        value = lam - float(np.sum(nu)) + float(eta @ data.S_rhs)
        size = abs(lam) + float(np.sum(nu)) + float(np.abs(eta @ data.S_rhs))
        if y_min >= margin:
            if value > 1e3 * np.finfo(float).eps * (1.0 + size):
                return FarkasCertificate(value, y_min, lam, nu, eta, zeta)
            return None
        if not data.trace_direction_min_eig > 0.0 or not math.isfinite(y_min):
            return None
        step = (2.0 * margin - y_min) / data.trace_direction_min_eig
        nu = nu + step * data.trace_direction_nu
        lam = lam - step * data.trace_direction_lambda
    return None


def assemble_solution(data: SDPData, U: np.ndarray, s_scaled: float, cert: DualCertificate,
                      status: SDPStatus, iterations: int, solve_ms: float, solver: str, message: str,
                      *, residual: float, rank: int, primal_objective: float,
                      primal_tol: float = 1e-7) -> SDPSolution:
    """An :class:`SDPSolution` in the problem's units from checked scaled quantities.

    ``U`` must be symmetric (it is frozen, not copied); ``residual`` is
    :func:`relaxation_residual` and ``primal_objective`` is ``tr(C U) - min_k tr(T_k U)``
    (scaled) over all terms.  OPTIMAL becomes INACCURATE without a certificate or with a
    residual above ``primal_tol``.
    """
    if status is SDPStatus.OPTIMAL and (cert.lower_bound is None or residual > primal_tol):
        status = SDPStatus.INACCURATE
        reason = ("dual certificate failed" if cert.lower_bound is None
                  else f"primal residual {residual:.2e} above {primal_tol:.0e}")
        message = f"{reason}; {message}" if message else reason
    sc = data.objective_scale
    lower = None if cert.lower_bound is None else sc * cert.lower_bound
    U.setflags(write=False)
    # every field written at once (the generated __init__ of a frozen dataclass sets each one by
    # object.__setattr__; this runs once per relaxation, inside the loop)
    solution = object.__new__(SDPSolution)
    solution.__dict__.update(
        U=U,
        s=sc * float(s_scaled),
        primal_objective=sc * float(primal_objective),
        lower_bound=lower,
        status=status,
        iterations=int(iterations),
        solve_ms=float(solve_ms),
        rank=int(rank),
        lam=sc * cert.lam,
        mu=cert.mu,
        nu=sc * cert.nu,
        eta=sc * cert.eta / data.S_scale if data.L else np.zeros(0),
        zeta=sc * cert.zeta,
        primal_residual=float(residual),
        solver=solver,
        message=message,
        infeasibility=None,
    )
    return solution


def finish_solution(data: SDPData, U: np.ndarray, s_scaled: float, cert: DualCertificate,
                    status: SDPStatus, iterations: int, solve_ms: float, solver: str,
                    message: str = "", primal_tol: float = 1e-7) -> SDPSolution:
    """Common post-processing (numpy): symmetrise ``U``, rank, residual, units, certified bound."""
    U = 0.5 * (U + U.T)
    eigenvalues = np.linalg.eigvalsh(U)
    residual = relaxation_residual(data, U, eigenvalues)
    objective = float(np.sum(data.C * U))
    if data.K:
        objective -= float(np.min(np.einsum("kij,ij->k", data.T, U)))
    return assemble_solution(data, U, s_scaled, cert, status, iterations, solve_ms, solver, message,
                             residual=residual, rank=numerical_rank(U, eigenvalues=eigenvalues),
                             primal_objective=objective, primal_tol=primal_tol)


# -- the registry -------------------------------------------------------------------------------
_SOLVERS: dict[str, tuple[str, str]] = {
    "fast": ("afdmpc.solvers.sdp_fast", "solve"),
    "clarabel": ("afdmpc.solvers.sdp_clarabel", "solve"),
}


def available_solvers() -> tuple[str, ...]:
    """Names accepted by :func:`solve_sdp`."""
    return tuple(_SOLVERS)


def _backend(name: str) -> Callable[..., SDPSolution]:
    if not isinstance(name, str) or name not in _SOLVERS:
        raise SolverUnavailableError(f"solver: {name!r} is not one of {', '.join(map(repr, _SOLVERS))}")
    module_name, function = _SOLVERS[name]
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:  # e.g. clarabel or numba missing
        raise SolverUnavailableError(
            f"solver: {name!r} needs a package that is not installed ({exc})") from exc
    return getattr(module, function)


def solve_sdp(data: SDPData, solver: str = "fast", *, deadline: float | None = None, **options) -> SDPSolution:
    """Solve the relaxation (14) with the named backend.

    Parameters
    ----------
    data
        From :func:`relax`.
    solver
        ``"fast"`` (dense interior-point method, numba) or ``"clarabel"``.
    deadline
        A ``time.perf_counter()`` value by which the solve must be done, or None: past it, the
        solve stops with status ``TIME_LIMIT`` (both backends stop their iteration when it passes and
        return the last iterate with its certified bound, if the certificate holds).
    **options
        Passed to the backend (for both: ``tol``, ``max_iter``).

    Returns
    -------
    SDPSolution
        Never raises on numerical trouble: the status says what happened.

    Raises
    ------
    SolverUnavailableError
        For an unknown solver name or a backend whose package is missing.
    """
    if not isinstance(data, SDPData):
        raise ProblemError(f"data: expected the SDPData of relax(), got {type(data).__name__}")
    backend = _backend(solver)
    if deadline is not None:
        deadline = number_setting("deadline", deadline)  # a real number (an int beyond a float: refused)
    if deadline is not None and time.perf_counter() >= deadline:
        return failed_solution(SDPStatus.TIME_LIMIT, solver, "the deadline passed before the solve")
    try:
        if deadline is not None:
            options["deadline"] = float(deadline)
        return backend(data, **options)
    except (np.linalg.LinAlgError, FloatingPointError, ZeroDivisionError, ArithmeticError) as exc:
        return failed_solution(SDPStatus.FAILED, solver, f"numerical failure: {exc}")
