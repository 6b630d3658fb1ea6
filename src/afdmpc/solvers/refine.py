"""Local refinement of a feasible point by a convex-concave iteration: never worse than the start.

The problem of :mod:`afdmpc.solvers.problem` (the common form of eqs. (11)-(13)),
``f(u) = J(u) - min_k q_k(u)``, is a difference of convex functions when every ``P_k`` is
positive semidefinite: ``-q_k`` is concave, so at the current point ``u0``

.. math::

    -q_k(u) \\le l_k(u) := -q_k(u_0) - \\nabla q_k(u_0)^\\top (u - u_0),
    \\qquad f(u) \\le g(u) := J(u) + \\max_k l_k(u), \\qquad g(u_0) = f(u_0).

Minimising the convex majorant ``g`` is the QP (in ``(u, tau)``)

.. math::

    \\min\\; u^\\top Q_J^+ u + 2 (q_J - Q_J^- u_0)^\\top u + \\tau
            + \\varepsilon \\|u - u_0\\|^2 + \\varepsilon (\\tau - \\tau_0)^2
    \\quad \\text{s.t.}\\; \\tau \\ge l_k(u)\\;\\forall k,\\;\\; \\|Q_c u + q_c\\|_\\infty \\le 1,\\;\\;
    q_l(u_0) + \\nabla q_l(u_0)^\\top (u - u_0) \\ge 1 \\;\\forall l,

solved by DAQP, on one workspace per Hessian (``daqp.Model``): each QP updates the linear term
and the rows, and starts from the working set the last one ended with.  ``Q_J = Q_J^+ - Q_J^-``
splits an indefinite ``Q_J`` (the concave part
``-u'Q_J^- u`` is linearised with the ``l_k``).  The linearised separation constraints are inner
approximations (``q_l`` convex: the tangent lies below), so every iterate stays feasible.  The
proximal terms centred at the current point are what makes the Hessian positive definite (``J``
may be only semidefinite, ``tau`` has no curvature); they are themselves majorants (zero at
``u0``), so ``f(u_new) <= g(u_new) + prox <= g(u0) = f(u0)``: the iteration is a
majorise-minimise scheme whatever their size, and its fixed points are the same as without them.
Their weight ``PROX_WEIGHT * max(1, max diag Q_J)`` is tiny, so they barely slow it down.

After each step ``u0 -> u1``, ``f`` is minimised exactly along the line ``u0 + a (u1 - u0)`` by
the line search of Algorithm 1 (:meth:`~afdmpc.solvers.randomization.LineData.line_minimum`;
``a = 1`` is feasible, so this is never worse than the step): the plain iteration converges
only linearly (ratio about 1/2 on random instances); with the line search the steps are fewer
and the worst cases much shorter (measured on 60 random instances with ``n = 6``, ``K = 5``:
median 7 -> 5 accepted steps, maximum 42 -> 17), and the end point is never worse (better on
15 of the 60).

A step is accepted only if the true ``f`` decreases by more than ``1e-12 (1 + |f|)`` and the
point stays feasible; otherwise the iteration stops (a stationary point of the majorant, up to
tolerance).  It also stops after a step that gained less than ``1e-10 (1 + |f|)`` (the tail of a
linear convergence, worth about as much as that step).  When some ``P_k`` is indefinite the
linearisation is no longer a majorant; a rejected step then triggers a proximal weight
``rho >= max_k (-lambda_min(P_k))``, which restores it (``-u'P_k u <= l + rho ||u - u0||^2``),
and the step is tried again.

What depends only on data a control loop repeats from step to step is computed once per value:
the split of ``Q_J`` and the curvature deficit of the ``P_k`` (small caches keyed by the
matrices' bytes); the handling of a QP step (objective, line search, acceptance test) is one
compiled call.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass

import daqp
import numpy as np
from numba import njit

from ..errors import ProblemError
from .problem import DiscriminationProblem
from .randomization import SEPARATION_TOL, LineData, _line_minimum_at, _objective, _violation

__all__ = ["RefineStatus", "RefineResult", "Refiner", "refine", "PROX_WEIGHT"]

#: Weight of the proximal terms, relative to ``max(1, max diag Q_J)``.
PROX_WEIGHT = 1e-8
#: A step must lower ``f`` by more than this times ``1 + |f|``.
DECREASE_TOL = 1e-12
#: After a step that lowered ``f`` by less than this times ``1 + |f|`` the iteration stops.
PROGRESS_TOL = 1e-10
#: Feasibility accepted for an iterate (polytope rows and separation constraints).
FEASIBILITY_TOL = 1e-9
#: DAQP's primal feasibility tolerance (its default, 1e-6, is too loose for the checks here).
DAQP_PRIMAL_TOL = 1e-11
_INF = 1e30  # DAQP's "no bound"
_NO_F = np.empty(0)  # no linear term to form (see _linearise)


@njit(cache=True)
def _quadratics(u, M, m, z, values, grads):
    """``values[k] = u'M_k u + 2 m_k'u + z_k`` and ``grads[k] = 2 (M_k u + m_k)`` (small, hot)."""
    K, n = m.shape
    for k in range(K):
        acc = z[k]
        for i in range(n):
            row = m[k, i]
            for j in range(n):
                row += M[k, i, j] * u[j]
            grads[k, i] = 2.0 * row
            acc += u[i] * (row + m[k, i])
        values[k] = acc


@njit(cache=True)
def _linearise(u0, M, m, z, values, grads, A, row0, f, lin, weight2):
    """One QP's data that the point ``u0`` fixes: ``values``, ``grads`` (:func:`_quadratics`),
    copied into the rows ``row0 ..`` of ``A``; with ``f`` of positive length, ``f[i] = 2 lin_i -
    weight2 u0_i`` too.  Returns ``min_k values[k]`` (NaN if any is NaN, as numpy's ``min``)."""
    _quadratics(u0, M, m, z, values, grads)
    K, n = m.shape
    lowest = np.inf
    for k in range(K):
        v = values[k]
        if v < lowest or v != v:
            lowest = v
        for i in range(n):
            A[row0 + k, i] = grads[k, i]
    if f.shape[0]:
        for i in range(n):
            f[i] = 2.0 * lin[i] - weight2 * u0[i]
    return lowest


@njit(cache=True)
def _all_finite(x):
    """``np.isfinite(x).all()`` for a vector, without its temporaries."""
    for i in range(x.shape[0]):
        if not abs(x[i]) < np.inf:
            return False
    return True


#: How many problem shapes the caches below keep (a controller has one per mode and window count).
_CACHE_SIZE = 8
#: ``Q_J`` (its bytes) -> its scale and DC split; ``M`` stack -> its curvature deficit.  Both
#: depend only on data that a control loop repeats from step to step (the QP's Hessian and the
#: discrimination quadratics), so they are computed once per shape, not once per step.
_SPLITS: dict[tuple, tuple[float, np.ndarray | None, np.ndarray | None]] = {}
_DEFICITS: dict[tuple, float] = {}


def _remember(cache: dict, key: tuple, value: object) -> None:
    if len(cache) >= _CACHE_SIZE:
        cache.pop(next(iter(cache)))  # the oldest entry
    cache[key] = value


def _split_of(Q_J: np.ndarray) -> tuple[float, np.ndarray | None, np.ndarray | None]:
    """``max(1, max diag Q_J)`` and the split ``Q_J = Q_plus - Q_minus`` (both None when ``Q_J`` is
    positive semidefinite, the usual case, settled by one cheap factorisation); cached by value."""
    Q_J = np.ascontiguousarray(Q_J)
    key = (Q_J.shape, Q_J.tobytes())
    hit = _SPLITS.get(key)
    if hit is not None:
        return hit
    n = Q_J.shape[0]
    scale = max(1.0, float(np.max(np.diag(Q_J)))) if n else 1.0
    Q_plus = Q_minus = None
    try:  # the usual case, Q_J positive semidefinite, settled by one cheap factorisation
        np.linalg.cholesky(Q_J + 1e-12 * scale * np.eye(n))
    except np.linalg.LinAlgError:  # DC split of an indefinite Q_J
        w, V = np.linalg.eigh(Q_J)
        if w[0] < 0.0:
            Q_plus = (V * np.maximum(w, 0.0)) @ V.T
            Q_minus = (V * np.maximum(-w, 0.0)) @ V.T
            for a in (Q_plus, Q_minus):
                a.setflags(write=False)
    value = (scale, Q_plus, Q_minus)
    _remember(_SPLITS, key, value)
    return value


@njit(cache=True)
def _after_step(u, u_new, f_cur, line_search, tolerance, decrease_tol, A, b, g, Q_c, q_c, R, r, s, sep_tol,
                Q_J, q_J, M, m, z):
    """What :meth:`Refiner.run` does with a QP step ``u -> u_new``, in one compiled call.

    ``f(u_new)``; with ``line_search``, when it is below ``f_cur``, the exact minimum of ``f``
    along the step's line (never worse than the step itself, ``a = 1`` being feasible, and often
    much better where the iteration converges slowly), taken when it is lower and feasible to
    ``tolerance``.  Returns the point, its value and whether it lowers ``f_cur`` by more than
    ``decrease_tol (1 + |f_cur|)`` while feasible to ``tolerance`` (the acceptance test).
    """
    f_new = _objective(u_new, Q_J, q_J, M, m, z)
    checked = False  # the feasibility of u_new is known (to tolerance)
    if line_search and f_new < f_cur:
        step = u_new - u
        a, _ = _line_minimum_at(u, step, A, b, g, Q_c, q_c, R, r, s, sep_tol)
        if a != 1.0 and np.isfinite(a):
            u_line = u + a * step
            f_line = _objective(u_line, Q_J, q_J, M, m, z)
            if f_line < f_new and _violation(u_line, Q_c, q_c, R, r, s) <= tolerance:
                u_new = u_line
                f_new = f_line
                checked = True
    decreased = f_new < f_cur - decrease_tol * (1.0 + abs(f_cur))
    if decreased and not checked:
        decreased = _violation(u_new, Q_c, q_c, R, r, s) <= tolerance
    return u_new, f_new, decreased


class RefineStatus(enum.StrEnum):
    """Why the refinement stopped."""

    CONVERGED = "converged"  # no further decrease: a stationary point of the majorant
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    QP_FAILED = "qp_failed"  # DAQP failed; the best point so far is returned
    INFEASIBLE_START = "infeasible_start"  # the start is not feasible; returned unchanged


@dataclass(frozen=True, eq=False)
class RefineResult:
    """Result of :func:`refine`: the point, its objective (never above the start's), and why it stopped."""

    u: np.ndarray
    objective: float
    iterations: int
    status: RefineStatus
    start_objective: float
    qp_iterations: int = 0
    elapsed_ms: float = 0.0


class Refiner:
    """The convex-concave refinement of the module docstring, set up once per problem.

    Parameters
    ----------
    problem
        The nonconvex problem.
    max_iter
        Largest number of QPs solved per start.
    line_search
        After each accepted step, minimise ``f`` exactly along the step's line (the line search of
        Algorithm 1): the point is never worse than the plain step, and the slow linear
        convergence of the plain iteration is mostly avoided.
    line_data
        The problem's :class:`~afdmpc.solvers.randomization.LineData`, if already built.
    """

    def __init__(self, problem: DiscriminationProblem, max_iter: int = 50, line_search: bool = True,
                 line_data: LineData | None = None) -> None:
        if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
            raise ProblemError(f"max_iter: expected a non-negative integer, got {max_iter!r}")
        self.problem = problem
        self.max_iter = int(max_iter)
        self.line_search = bool(line_search)
        self._lines = LineData(problem) if line_data is None else line_data
        n = problem.n
        self.n = n
        scale, Q_plus, Q_minus = _split_of(problem.Q_J)
        self.Q_plus = problem.Q_J if Q_plus is None else Q_plus
        self.Q_minus = Q_minus
        self._q_J = np.array(problem.q_J, dtype=float)
        self.prox = PROX_WEIGHT * scale
        self.rho = 0.0  # extra proximal weight, set only if some P_k turns out indefinite
        self._rho_checked = False
        terms = problem.terms
        self.K = len(terms)
        self.L = len(problem.separation)
        J = problem.Q_c.shape[0]
        self.has_tau = self.K > 0
        nx = n + 1 if self.has_tau else n
        self.nx = nx
        # constraint rows: polytope, epigraph (tau >= l_k), linearised separation
        A = np.zeros((J + self.K + self.L, nx))
        A[:J, :n] = problem.Q_c
        if self.has_tau:
            A[J:J + self.K, n] = 1.0
        self.A = A
        self.J = J
        self.blower = np.full(A.shape[0], -_INF)
        self.bupper = np.full(A.shape[0], _INF)
        self.blower[:J] = -1.0 - problem.q_c
        self.bupper[:J] = 1.0 - problem.q_c
        # C-contiguous copies for the compiled kernels (one specialisation for every problem)
        self._terms = tuple(np.ascontiguousarray(a) for a in (terms.M, terms.m, terms.z))
        sep = problem.separation
        self._sep = tuple(np.ascontiguousarray(a) for a in (sep.M, sep.m, sep.z))
        self._values = np.empty(self.K)
        self._grads = np.empty((self.K, n))
        self._sep_values = np.empty(self.L)
        self._sep_grads = np.empty((self.L, n))
        self._set_hessian()

    def objective(self, u: np.ndarray) -> float:
        """``f(u)``, the same as ``problem.objective`` up to rounding (compiled: it is on the hot path)."""
        return self._lines.objective(u)

    def _set_hessian(self) -> None:
        n = self.n
        H = np.zeros((self.nx, self.nx))
        H[:n, :n] = 2.0 * (self.Q_plus + (self.prox + self.rho) * np.eye(n))
        if self.has_tau:
            H[n, n] = 2.0 * self.prox
        self.H = H
        self._workspace: daqp.Model | None = None  # set up at the first QP of this Hessian

    def _curvature_deficit(self) -> float:
        """``max_k (-lambda_min(P_k))``, 0 when every ``P_k`` is positive semidefinite.

        A batched Cholesky factorisation of ``P_k + delta I`` (``delta`` tiny) settles the usual
        case cheaply; only when it fails are the eigenvalues computed.
        """
        if not self.K:
            return 0.0
        M = np.ascontiguousarray(self.problem.terms.M)
        key = (M.shape, M.tobytes())
        deficit = _DEFICITS.get(key)
        if deficit is None:
            delta = 1e-10 * max(1.0, float(np.abs(M).max()))
            try:
                np.linalg.cholesky(M + delta * np.eye(self.n))
                deficit = 0.0
            except np.linalg.LinAlgError:
                deficit = max(0.0, -float(np.linalg.eigvalsh(M).min()))
            _remember(_DEFICITS, key, deficit)
        return deficit

    def _violation(self, u: np.ndarray) -> float:
        return self._lines.violation(u)

    def _qp_step(self, u0: np.ndarray) -> tuple[np.ndarray | None, int]:
        problem = self.problem
        n, J, K = self.n, self.J, self.K
        weight = self.prox + self.rho
        f = np.empty(self.nx)
        # (a writable copy of q_J when Q_J is convex: the kernel then sees one kind of array)
        lin = self._q_J if self.Q_minus is None else problem.q_J - self.Q_minus @ u0
        A = self.A
        if K:
            grads, values = self._grads, self._values  # grad q_k(u0), q_k(u0)
            # the rows of A and f[:n] = 2 lin - 2 weight u0, in one compiled call
            lowest = _linearise(u0, *self._terms, values, grads, A, J, f, lin, 2.0 * weight)  # type: ignore[call-arg]
            # tau + grad_k'u >= -q_k(u0) + grad_k'u0
            self.blower[J:J + K] = grads @ u0 - values
            f[n] = 1.0 - 2.0 * self.prox * -lowest  # max(-values), to the bit
        else:
            f[:n] = 2.0 * lin - 2.0 * weight * u0
        if self.L:
            grads, values = self._sep_grads, self._sep_values
            _linearise(u0, *self._sep, values, grads, A, J + K, _NO_F, lin, 0.0)  # type: ignore[call-arg]
            # q_l(u0) + grad_l'(u - u0) >= 1
            self.blower[J + K:] = 1.0 - values + grads @ u0
        # one DAQP workspace per Hessian: each QP updates its data and starts from the working set
        # the last one ended with (the QPs of one refinement differ by a step; on the example's
        # loop 4.6 active-set iterations a QP instead of 23.8 cold, 19 us instead of 43); a QP the
        # workspace fails is solved again cold
        try:
            x, exitflag, iterations = self._hot_qp(f)
        except Exception:  # noqa: BLE001 - the workspace failed: the cold solve below decides
            x, exitflag, iterations = None, 0, 0
        if exitflag < 1:
            self._workspace = None
            try:
                x, _fval, exitflag, info = daqp.solve(self.H, f, A, self.bupper, self.blower,
                                                      primal_tol=DAQP_PRIMAL_TOL)
            except Exception:  # noqa: BLE001 - a solver failure must not escape the control loop
                return None, iterations
            iterations += int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        if exitflag < 1:
            return None, iterations
        if type(x) is not np.ndarray or x.dtype != np.float64 or x.ndim != 1:
            x = np.ascontiguousarray(x, dtype=float).reshape(-1)
        if not _all_finite(x):
            return None, iterations
        return x[:n].copy(), iterations

    def _hot_qp(self, f: np.ndarray) -> tuple[np.ndarray, int, int]:
        """This step's QP (linear term ``f``, the rows in ``A`` and ``blower``) on the refiner's
        DAQP workspace, set up at the first QP of the current Hessian: ``(x, exitflag, iterations)``."""
        workspace = self._workspace
        if workspace is None:
            workspace = daqp.Model()
            workspace.setup(self.H, f, self.A, self.bupper, self.blower)
            workspace.settings = {"primal_tol": DAQP_PRIMAL_TOL}
            self._workspace = workspace
        else:
            workspace.update(f=f, A=self.A, blower=self.blower)
        x, _fval, exitflag, info = workspace.solve()
        iterations = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        return x, int(exitflag), iterations

    def run(self, u_start: np.ndarray, deadline: float | None = None) -> RefineResult:
        """Refine from ``u_start`` until no progress, ``max_iter`` QPs, or ``deadline`` (perf_counter)."""
        start = time.perf_counter()
        u = np.array(u_start, dtype=float).reshape(-1)
        if u.shape != (self.n,) or not np.isfinite(u).all():
            raise ProblemError(f"u_start: expected a finite vector of length {self.n}, got shape {u.shape}")
        f0 = self.objective(u)
        start_violation = self._violation(u)
        if start_violation > 1e-7:
            return RefineResult(u, f0, 0, RefineStatus.INFEASIBLE_START, f0, 0,
                                1e3 * (time.perf_counter() - start))
        # a start that is feasible only to tolerance may be kept; new points must do as well
        tolerance = max(FEASIBILITY_TOL, start_violation)
        f_cur = f0
        accepted = 0
        qp_iterations = 0
        status = RefineStatus.MAX_ITER
        solves = 0
        while solves < self.max_iter:
            if deadline is not None and time.perf_counter() > deadline:
                status = RefineStatus.TIME_LIMIT
                break
            solves += 1
            u_new, its = self._qp_step(u)
            qp_iterations += its
            if u_new is None:
                status = RefineStatus.QP_FAILED
                break
            lines = self._lines
            u_new, f_new, decreased = _after_step(u, u_new, f_cur, self.line_search, tolerance, DECREASE_TOL,
                                                  lines.A, lines.b, lines.g, lines.Q_c, lines.q_c, lines.R,
                                                  lines.r, lines.s, SEPARATION_TOL, *lines._objective_data)
            if decreased:
                small = f_new > f_cur - PROGRESS_TOL * (1.0 + abs(f_cur))
                u, f_cur = u_new, f_new
                accepted += 1
                if small:  # the linear tail: what is left is of the order of this step
                    status = RefineStatus.CONVERGED
                    break
                continue
            # no decrease: converged, unless an indefinite P_k broke the majorisation
            if not self._rho_checked:
                self._rho_checked = True
                deficit = self._curvature_deficit()
                if deficit > 0.0:
                    self.rho = deficit
                    self._set_hessian()
                    continue
            status = RefineStatus.CONVERGED
            break
        return RefineResult(u, f_cur, accepted, status, f0, qp_iterations,
                            1e3 * (time.perf_counter() - start))


def refine(problem: DiscriminationProblem, u_start: np.ndarray, *, max_iter: int = 50,
           deadline: float | None = None) -> RefineResult:
    """Convex-concave refinement of ``u_start`` (see the module docstring); never increases ``f``.

    Parameters
    ----------
    problem
        The nonconvex problem (the common form of eqs. (11)-(13)).
    u_start
        A feasible point (for example the output of Algorithm 1).  An infeasible start is
        returned unchanged with status ``INFEASIBLE_START``.
    max_iter
        Largest number of QPs.
    deadline
        A ``time.perf_counter()`` value after which no new QP is started.

    Returns
    -------
    RefineResult
    """
    return Refiner(problem, max_iter=max_iter).run(u_start, deadline=deadline)
