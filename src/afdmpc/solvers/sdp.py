"""The semidefinite relaxation (14) of the discrimination problem, and its solvers.

With ``x = [u; 1]`` and ``U = x x'`` the problem of :mod:`afdmpc.solvers.problem` is relaxed to
(eq. 14 of Cheong and Manchester, with the SPEC's normalisation)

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
"""

from __future__ import annotations

import enum
import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import ProblemError, SolverUnavailableError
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
]

RANK_TOLERANCE = 1e-6  # eigenvalues of U above this times the largest count towards its rank


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr, dtype=float)
    arr.setflags(write=False)
    return arr


def _homogenise(M: np.ndarray, m: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Stack of ``[[M_k, m_k], [m_k', z_k]]`` for quadratics ``u'M_k u + 2 m_k'u + z_k``."""
    K, n = m.shape
    out = np.zeros((K, n + 1, n + 1))
    out[:, :n, :n] = M
    out[:, :n, n] = m
    out[:, n, :n] = m
    out[:, n, n] = z
    return out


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
    trace_direction, trace_direction_nu, trace_direction_lambda, trace_bound
        ``D = sum_j nu_j h_j h_j' + lambda e e'`` with ``D >= I`` (checked), hence
        ``tr(U) <= trace_bound = sum(nu) + lambda`` on the feasible set; used to repair a
        multiplier vector whose ``Z`` has a tiny negative eigenvalue.  ``trace_bound`` is ``inf``
        (and the direction zero) when the rows do not bound ``u``.
    tighten
        Whether the RLT rows are present.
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
    trace_direction: np.ndarray
    trace_direction_nu: np.ndarray
    trace_direction_lambda: float
    trace_direction_min_eig: float
    trace_bound: float
    tighten: bool = False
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
    sigma, V = np.linalg.eigh(A.T @ A)
    if sigma[0] <= 1e-12 * max(1.0, sigma[-1]):
        return np.zeros(J), 0.0, 0.0
    g = V.T @ (A.T @ b)
    best = (math.inf, 0.0, 0.0)
    for factor in (1.02, 1.1, 1.25, 1.5, 2.0, 3.0, 5.0):
        t = factor / sigma[0]
        lam = 1.0 - t * float(b @ b) + t * t * float(np.sum(g * g / (t * sigma - 1.0)))
        lam += 1e-9 * (1.0 + abs(lam))  # a margin against round-off in the check below
        bound = J * t + lam
        if bound < best[0]:
            best = (bound, t, lam)
    _, t, lam = best
    nu = np.full(J, t)
    e = np.zeros(n + 1)
    e[-1] = 1.0
    D = t * h.T @ h + lam * np.outer(e, e)
    min_eig = float(np.linalg.eigvalsh(D)[0])
    if not min_eig > 0.5:
        return np.zeros(J), 0.0, 0.0
    return nu, lam, min_eig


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
        example reach ~1e5), each separation matrix by its own largest entry.
    """
    if not isinstance(problem, DiscriminationProblem):
        raise ProblemError(f"problem: expected a DiscriminationProblem, got {type(problem).__name__}")
    n = problem.n
    C = _homogenise(problem.Q_J[None], problem.q_J[None], np.zeros(1))[0]
    terms, sep = problem.terms, problem.separation
    T = _homogenise(terms.M, terms.m, terms.z) if len(terms) else np.zeros((0, n + 1, n + 1))
    S = _homogenise(sep.M, sep.m, sep.z) if len(sep) else np.zeros((0, n + 1, n + 1))
    h = np.hstack([problem.Q_c, problem.q_c[:, None]])

    scale = max(float(np.max(np.abs(C))), float(np.max(np.abs(T))) if len(T) else 0.0)
    scale = scale if scale > 0.0 else 1.0
    S_scale = np.array([max(float(np.max(np.abs(Sl))), 1e-300) for Sl in S]) if len(S) else np.zeros(0)
    S_scaled = S / S_scale[:, None, None] if len(S) else S

    J = h.shape[0]
    if tighten and J > 1:
        pairs = [(i, j) for i in range(J) for j in range(i + 1, J)]
        index = np.array([p for p in pairs for _ in range(4)], dtype=np.int64)
        sign = np.array([sg for _ in pairs for sg in ((1, 1), (1, -1), (-1, 1), (-1, -1))], dtype=float)
    else:
        index = np.zeros((0, 2), dtype=np.int64)
        sign = np.zeros((0, 2))

    nu_bar, lam_bar, min_eig = _trace_direction(h, n)
    e = np.zeros(n + 1)
    e[-1] = 1.0
    if min_eig > 0.0:
        direction = nu_bar[0] * h.T @ h + lam_bar * np.outer(e, e)
        trace_bound = float(np.sum(nu_bar) + lam_bar) / min_eig
    else:
        direction = np.zeros((n + 1, n + 1))
        trace_bound = math.inf
    index.setflags(write=False)
    return SDPData(
        n=n,
        C=_frozen(C / scale),
        T=_frozen(T / scale),
        h=_frozen(h),
        S=_frozen(S_scaled),
        S_rhs=_frozen(1.0 / S_scale if len(S) else np.zeros(0)),
        S_scale=_frozen(S_scale),
        rlt_index=index,
        rlt_sign=_frozen(sign),
        objective_scale=scale,
        trace_direction=_frozen(direction),
        trace_direction_nu=_frozen(nu_bar),
        trace_direction_lambda=float(lam_bar),
        trace_direction_min_eig=float(min_eig),
        trace_bound=trace_bound,
        tighten=bool(tighten),
    )


class SDPStatus(enum.StrEnum):
    """What a solve of the relaxation achieved."""

    OPTIMAL = "optimal"  # converged; lower_bound certified
    INACCURATE = "inaccurate"  # a U was found but the tolerance or the certificate was not reached
    INFEASIBLE = "infeasible"  # the relaxation (hence the problem) has no feasible point
    UNBOUNDED = "unbounded"  # the relaxation is unbounded below (the rows do not bound u)
    MAX_ITERATIONS = "max_iterations"  # stopped by the iteration limit
    FAILED = "failed"  # numerical failure; nothing usable


@dataclass(frozen=True, eq=False)
class SDPSolution:
    """A solution of the relaxation (14), in the problem's units.

    Attributes
    ----------
    U
        ``(n+1) x (n+1)`` symmetric PSD matrix (``None`` unless OPTIMAL/INACCURATE/MAX_ITERATIONS).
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
                    solve_ms: float = 0.0) -> SDPSolution:
    """A solution without a point (FAILED, INFEASIBLE or UNBOUNDED)."""
    return SDPSolution(U=None, s=math.nan, primal_objective=math.nan, lower_bound=None, status=status,
                       iterations=iterations, solve_ms=solve_ms, rank=None, solver=solver, message=message)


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


def certify_dual(data: SDPData, lam: float, mu: np.ndarray, nu: np.ndarray, eta: np.ndarray,
                 zeta: np.ndarray) -> DualCertificate:
    """Turn approximate multipliers (scaled units) into a certified lower bound on the SDP.

    The multipliers are projected onto their sign constraints and ``mu`` onto ``sum mu = 1``;
    then ``Z`` is formed exactly and its smallest eigenvalue ``z_min`` computed (``eigvalsh`` is
    backward stable: its error is below ``m * eps * ||Z||``, covered by the margin below).  If
    ``z_min < margin``, a multiple ``t`` of the trace direction ``D >= d_min I`` is added
    (``nu += t nu_D``, ``lam -= t lam_D``), which raises every eigenvalue of ``Z`` by at least
    ``t d_min`` and lowers the dual objective by ``t (sum nu_D + lam_D)``; the result is checked
    again.  The bound is the dual objective ``lam - sum nu + sum eta_l S_rhs_l`` at that point,
    which weak duality makes a lower bound on ``tr(C U) - s`` for every feasible ``(U, s)``.
    Returns ``lower_bound=None`` when no certificate could be made (no trace direction and
    ``Z`` not PSD).
    """
    mu = np.maximum(np.asarray(mu, dtype=float), 0.0)
    nu = np.maximum(np.asarray(nu, dtype=float), 0.0)
    eta = np.maximum(np.asarray(eta, dtype=float), 0.0)
    zeta = np.maximum(np.asarray(zeta, dtype=float), 0.0)
    lam = float(lam)
    if data.K:
        total = float(np.sum(mu))
        if not total > 0.0 or not np.all(np.isfinite(mu)):
            return DualCertificate(None, lam, mu, nu, eta, zeta, 0.0)
        mu = mu / total
    values = (lam, *mu, *nu, *eta, *zeta)
    if not all(math.isfinite(v) for v in values):
        return DualCertificate(None, lam, mu, nu, eta, zeta, 0.0)
    m = data.size
    correction = 0.0
    for _attempt in range(3):
        Z = dual_slack(data, lam, mu, nu, eta, zeta)
        z_min = float(np.linalg.eigvalsh(Z)[0])
        margin = 16.0 * m * np.finfo(float).eps * (1.0 + float(np.linalg.norm(Z)))
        if z_min >= margin:
            bound = lam - float(np.sum(nu)) + float(eta @ data.S_rhs)
            return DualCertificate(bound, lam, mu, nu, eta, zeta, correction)
        if data.trace_direction_min_eig <= 0.0:
            break
        step = (2.0 * margin - z_min) / data.trace_direction_min_eig
        nu = nu + step * data.trace_direction_nu
        lam = lam - step * data.trace_direction_lambda
        correction += step
    return DualCertificate(None, lam, mu, nu, eta, zeta, correction)


def finish_solution(data: SDPData, U: np.ndarray, s_scaled: float, cert: DualCertificate,
                    status: SDPStatus, iterations: int, solve_ms: float, solver: str,
                    message: str = "", primal_tol: float = 1e-7) -> SDPSolution:
    """Common post-processing: symmetrise ``U``, rank, residual, units, certified bound."""
    U = 0.5 * (U + U.T)
    eigenvalues = np.linalg.eigvalsh(U)
    residual = relaxation_residual(data, U, eigenvalues)
    if status is SDPStatus.OPTIMAL and (cert.lower_bound is None or residual > primal_tol):
        status = SDPStatus.INACCURATE
        message = message or ("dual certificate failed" if cert.lower_bound is None
                              else f"primal residual {residual:.2e} above {primal_tol:.0e}")
    sc = data.objective_scale
    lower = None if cert.lower_bound is None else sc * cert.lower_bound
    U.setflags(write=False)
    return SDPSolution(
        U=U,
        s=sc * float(s_scaled),
        primal_objective=data.objective(U),
        lower_bound=lower,
        status=status,
        iterations=int(iterations),
        solve_ms=float(solve_ms),
        rank=numerical_rank(U, eigenvalues=eigenvalues),
        lam=sc * cert.lam,
        mu=cert.mu,
        nu=sc * cert.nu,
        eta=sc * cert.eta / data.S_scale if data.L else np.zeros(0),
        zeta=sc * cert.zeta,
        primal_residual=residual,
        solver=solver,
        message=message,
    )


# -- the registry -------------------------------------------------------------------------------
_SOLVERS: dict[str, tuple[str, str]] = {
    "fast": ("afdmpc.solvers.sdp_fast", "solve"),
    "clarabel": ("afdmpc.solvers.sdp_clarabel", "solve"),
}


def available_solvers() -> tuple[str, ...]:
    """Names accepted by :func:`solve_sdp`."""
    return tuple(_SOLVERS)


def _backend(name: str) -> Callable[..., SDPSolution]:
    if name not in _SOLVERS:
        raise SolverUnavailableError(f"solver: {name!r} is not one of {', '.join(map(repr, _SOLVERS))}")
    module_name, function = _SOLVERS[name]
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:  # e.g. clarabel or numba missing
        raise SolverUnavailableError(
            f"solver: {name!r} needs a package that is not installed ({exc})") from exc
    return getattr(module, function)


def solve_sdp(data: SDPData, solver: str = "fast", **options) -> SDPSolution:
    """Solve the relaxation (14) with the named backend.

    Parameters
    ----------
    data
        From :func:`relax`.
    solver
        ``"fast"`` (dense interior-point method, numba) or ``"clarabel"``.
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
    try:
        return backend(data, **options)
    except (np.linalg.LinAlgError, FloatingPointError, ZeroDivisionError, ArithmeticError) as exc:
        return failed_solution(SDPStatus.FAILED, solver, f"numerical failure: {exc}")
