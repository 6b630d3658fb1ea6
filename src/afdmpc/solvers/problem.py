"""The nonconvex discrimination problem as data, and the result of solving it.

The problem (the common form of eqs. (11)-(13) of Cheong and Manchester) is

.. math::

    \\min_u \\; u^\\top Q_J u + 2 q_J^\\top u - \\min_k \\left(u^\\top P_k u + 2 p_k^\\top u + c_k\\right)

    \\text{s.t.}\\; \\|Q_c u + q_c\\|_\\infty \\le 1, \\qquad
    u^\\top R_l u + 2 r_l^\\top u + s_l \\ge 1 \\;\\; \\forall l .

With no ``terms`` the objective is the convex ``J`` alone; the optional ``separation``
constraints are the hard discrimination constraints (11)/(12).  The objective never includes
a constant that does not depend on ``u`` except the ``c_k`` of the terms: the same convention
is used for ``objective`` and ``lower_bound`` of every result.
"""

from __future__ import annotations

import enum
import functools
import math
import numbers
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from ..errors import ProblemError

__all__ = [
    "QuadraticTerms",
    "DiscriminationProblem",
    "SolveStatus",
    "DiscriminationResult",
    "SolveTimings",
    "SolverInfo",
    "FieldMapping",
    "verified_result",
    "FEASIBILITY_TOL",
    "BOUND_TOL",
]

#: Largest constraint violation of a returned point (:meth:`DiscriminationProblem.constraint_violation`).
FEASIBILITY_TOL = 1e-7
#: A lower bound may exceed the objective by at most this times ``1 + |objective|`` (round-off).
BOUND_TOL = 1e-7


def _as_float_array(name: str, value: object, ndim: int) -> np.ndarray:
    """``value`` as a read-only float copy of ``ndim`` dimensions, finite and real, else a ProblemError."""
    if value is None:
        raise ProblemError(f"expected a {ndim}-d array of numbers, got None", field=name)
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:  # a ragged list, say
        raise ProblemError(f"expected a {ndim}-d array of numbers ({exc})", field=name) from None
    if raw.dtype.kind == "c":
        raise ProblemError("complex entries are not allowed", field=name)
    if raw.dtype.kind not in "biuf":
        raise ProblemError(f"expected numbers, got an array of {raw.dtype}", field=name)
    if raw.ndim != ndim:
        raise ProblemError(f"expected a {ndim}-d array, got shape {raw.shape}", field=name)
    try:
        arr = np.array(raw, dtype=float, copy=True)
    except OverflowError:
        raise ProblemError("entries must be finite", field=name) from None
    if not np.all(np.isfinite(arr)):
        raise ProblemError("entries must be finite", field=name)
    arr.setflags(write=False)
    return arr


def _vector(name: str, value: object) -> np.ndarray:
    """A 1-d array from a vector, a column or a row (a scalar is refused)."""
    try:
        ndim = np.ndim(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):  # a ragged list, say: _as_float_array says what is wrong
        ndim = -1
    if ndim == 2 and 1 in np.shape(value):  # type: ignore[call-overload]
        value = np.reshape(value, -1)  # type: ignore[call-overload]
    return _as_float_array(name, value, 1)


@dataclass(frozen=True, eq=False)
class QuadraticTerms:
    """A stack of quadratics ``u'M_k u + 2 m_k'u + z_k``: ``M`` (K, n, n), ``m`` (K, n), ``z`` (K,).

    ``shift`` (a hint, 0: none) says how the rows move in a closed loop: row ``k`` of this step
    is row ``k + shift`` of the next step's stack of the same length (the same quadratic of the
    same inputs, counted from a time one sample earlier).  The discrimination terms of (12)-(13)
    are ordered by window and one window later is the same stretch of inputs, so their shift is
    the number of terms per window; constraint generation uses it to carry the active rows of
    one relaxation over to the next (:class:`~afdmpc.solvers.sdp_fast.WorkingSetMemory`).  The
    values of a problem never depend on it.
    """

    M: np.ndarray
    m: np.ndarray
    z: np.ndarray
    shift: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.shift, bool) or not isinstance(self.shift, numbers.Integral) or self.shift < 0:
            raise ProblemError(f"shift: expected a non-negative integer, got {self.shift!r}", field="terms")
        object.__setattr__(self, "shift", int(self.shift))
        M = _as_float_array("terms", self.M, 3)
        m = _as_float_array("terms", self.m, 2)
        z = _as_float_array("terms", self.z, 1)
        K = M.shape[0]
        if M.shape[1] != M.shape[2] or m.shape != (K, M.shape[1]) or z.shape != (K,):
            raise ProblemError(
                f"inconsistent shapes M{M.shape}, m{m.shape}, z{z.shape}; "
                "expected (K, n, n), (K, n), (K,)", field="terms"
            )
        if K and not np.allclose(M, np.swapaxes(M, 1, 2), rtol=1e-10, atol=1e-12 * (1 + np.abs(M).max())):
            raise ProblemError("every matrix must be symmetric", field="terms")
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "m", m)
        object.__setattr__(self, "z", z)

    @classmethod
    def unchecked(cls, M: np.ndarray, m: np.ndarray, z: np.ndarray, shift: int = 0) -> QuadraticTerms:
        """Wrap arrays the library built itself, skipping the checks (the per-step hot path)."""
        obj = object.__new__(cls)
        object.__setattr__(obj, "M", M)
        object.__setattr__(obj, "m", m)
        object.__setattr__(obj, "z", z)
        object.__setattr__(obj, "shift", shift)
        return obj

    @classmethod
    def empty(cls, n: int) -> QuadraticTerms:
        return cls(np.zeros((0, n, n)), np.zeros((0, n)), np.zeros(0))

    @classmethod
    def from_triples(cls, triples: object, n: int, name: str = "terms") -> QuadraticTerms:
        """Build from ``[(M_1, m_1, z_1), ...]`` (every matrix ``n x n``); errors name ``name``."""
        if isinstance(triples, QuadraticTerms):
            return triples
        if triples is None or isinstance(triples, (str, bytes)) or not isinstance(triples, Iterable):
            raise ProblemError(f"expected a sequence of (matrix, vector, constant) triples, got {triples!r}",
                               field=name)
        try:
            triples = list(triples)
        except TypeError:  # iterable in type only, a 0-d array say
            raise ProblemError(f"expected a sequence of (matrix, vector, constant) triples, got {triples!r}",
                               field=name) from None
        if not triples:
            return cls.empty(n)
        Ms, ms, zs = [], [], []
        for k, tr in enumerate(triples):
            if isinstance(tr, (str, bytes)) or not isinstance(tr, Sequence) or len(tr) != 3:
                raise ProblemError("expected a triple (matrix, vector, constant)", field=f"{name}[{k}]")
            M = _as_float_array(f"{name}[{k}]", tr[0], 2)
            m = _vector(f"{name}[{k}]", tr[1])
            z = _as_float_array(f"{name}[{k}]", tr[2], 0)
            if M.shape != (n, n) or m.shape != (n,):
                raise ProblemError(f"expected a {n} x {n} matrix and {n} entries, got {M.shape} and {m.shape}",
                                   field=f"{name}[{k}]")
            Ms.append(M)
            ms.append(m)
            zs.append(float(z))
        try:
            return cls(np.stack(Ms), np.stack(ms), np.array(zs))
        except ProblemError as exc:
            raise ProblemError(exc.detail, field=name) from None

    def __len__(self) -> int:
        return self.M.shape[0]

    def values(self, u: np.ndarray) -> np.ndarray:
        """Every quadratic at ``u``: shape (K,) for ``u`` (n,), (D, K) for a batch (D, n)."""
        u = np.asarray(u, dtype=float)
        if u.ndim == 1:
            return np.einsum("i,kij,j->k", u, self.M, u) + 2.0 * self.m @ u + self.z
        return np.einsum("di,kij,dj->dk", u, self.M, u) + 2.0 * u @ self.m.T + self.z


@dataclass(frozen=True, eq=False, init=False)
class DiscriminationProblem:
    """Data of the nonconvex problem in the module docstring (plain numpy arrays).

    Parameters
    ----------
    Q_J, q_J
        Convex part of the objective (``J(u) = u'Q_J u + 2 q_J'u``), shapes (n, n) and (n,).
    terms
        ``[(P_1, p_1, c_1), ...]`` (or a :class:`QuadraticTerms`): the objective subtracts their minimum.
    Q_c, q_c
        Polytope ``||Q_c u + q_c||_inf <= 1``, shapes (J, n) and (J,); J may be 0.
    separation
        ``[(R_1, r_1, s_1), ...]``: hard constraints ``u'R_l u + 2 r_l'u + s_l >= 1``.
    """

    Q_J: np.ndarray
    q_J: np.ndarray
    terms: QuadraticTerms
    Q_c: np.ndarray
    q_c: np.ndarray
    separation: QuadraticTerms

    def __init__(self, Q_J: object, q_J: object, terms: object = (), Q_c: object = None, q_c: object = None,
                 separation: object = ()) -> None:
        self._check(Q_J, q_J, terms, Q_c, q_c, separation)

    def _check(self, Q_J_in: object, q_J_in: object, terms_in: object, Q_c_in: object, q_c_in: object,
               separation_in: object) -> None:
        Q_J = _as_float_array("Q_J", Q_J_in, 2)
        n = Q_J.shape[0]
        if Q_J.shape != (n, n) or n == 0:
            raise ProblemError(f"expected a non-empty square matrix, got shape {Q_J.shape}", field="Q_J")
        if not np.allclose(Q_J, Q_J.T, rtol=1e-10, atol=1e-12 * (1 + np.abs(Q_J).max())):
            raise ProblemError("must be symmetric", field="Q_J")
        q_J = _vector("q_J", q_J_in)
        if q_J.shape != (n,):
            raise ProblemError(f"expected shape ({n},), got {q_J.shape}", field="q_J")
        Q_c = _as_float_array("Q_c", np.zeros((0, n)) if Q_c_in is None else Q_c_in, 2)
        q_raw = np.zeros(Q_c.shape[0]) if q_c_in is None else q_c_in
        q_c = np.zeros(0) if Q_c.shape[0] == 0 and np.size(q_raw) == 0 else _vector("q_c", q_raw)  # type: ignore[arg-type]
        if Q_c.shape[1] != n:
            raise ProblemError(f"expected shape (J, {n}), got {Q_c.shape}", field="Q_c")
        if q_c.shape != (Q_c.shape[0],):
            raise ProblemError(f"expected shape ({Q_c.shape[0]},), got {q_c.shape}", field="q_c")
        terms = QuadraticTerms.from_triples(terms_in, n, "terms")
        separation = QuadraticTerms.from_triples(separation_in, n, "separation")
        for label, tt in (("terms", terms), ("separation", separation)):
            if len(tt) and tt.M.shape[1] != n:
                raise ProblemError(f"matrices must be {n} x {n}, got {tt.M.shape[1:]}", field=label)
        for name, value in (("Q_J", Q_J), ("q_J", q_J), ("Q_c", Q_c), ("q_c", q_c),
                            ("terms", terms), ("separation", separation)):
            object.__setattr__(self, name, value)

    @classmethod
    def unchecked(cls, Q_J: np.ndarray, q_J: np.ndarray, terms: QuadraticTerms, Q_c: np.ndarray,
                  q_c: np.ndarray, separation: QuadraticTerms) -> DiscriminationProblem:
        """Wrap data the library built itself, skipping the checks (the per-step hot path)."""
        obj = object.__new__(cls)
        for name, value in (("Q_J", Q_J), ("q_J", q_J), ("terms", terms), ("Q_c", Q_c),
                            ("q_c", q_c), ("separation", separation)):
            object.__setattr__(obj, name, value)
        return obj

    # -- sizes -----------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of decision variables."""
        return self.Q_J.shape[0]

    # -- evaluation ------------------------------------------------------------------------
    def convex_part(self, u: np.ndarray) -> np.ndarray | float:
        u = np.asarray(u, dtype=float)
        if u.ndim == 1:
            return float(u @ self.Q_J @ u + 2.0 * self.q_J @ u)
        return np.einsum("di,ij,dj->d", u, self.Q_J, u) + 2.0 * u @ self.q_J

    def discrimination_part(self, u: np.ndarray) -> np.ndarray | float:
        """``min_k (u'P_k u + 2 p_k'u + c_k)``, 0 when there are no terms."""
        u = np.asarray(u, dtype=float)
        if not len(self.terms):
            return 0.0 if u.ndim == 1 else np.zeros(u.shape[0])
        vals = self.terms.values(u)
        return float(vals.min()) if u.ndim == 1 else vals.min(axis=1)

    def objective(self, u: np.ndarray) -> np.ndarray | float:
        """The objective at ``u`` (n,) or at each row of a batch (D, n)."""
        return self.convex_part(u) - self.discrimination_part(u)

    def constraint_violation(self, u: np.ndarray) -> float:
        """Largest violation of any constraint at ``u`` (0 when feasible, ``inf`` when not finite).

        The one feasibility check of the library: the solvers accept their points with this very
        function (a compiled kernel), so a returned point always passes it.
        """
        point = np.asarray(u)
        if point.shape != (self.n,) or point.dtype.kind not in "biuf":
            raise ProblemError(f"expected {self.n} real numbers, got shape {point.shape}", field="u")
        return _checks().violation_value(self, point)

    def is_feasible(self, u: np.ndarray, tol: float = 1e-7) -> bool:
        """``u`` has shape (n,), is finite and violates no constraint by more than ``tol``."""
        u = np.asarray(u)
        if u.shape != (self.n,) or u.dtype.kind not in "biuf":
            return False
        u = u.astype(float)
        return bool(np.all(np.isfinite(u))) and self.constraint_violation(u) <= tol


class SolveStatus(enum.StrEnum):
    """What a discrimination solve achieved (a fixed list; see :class:`DiscriminationResult`)."""

    OPTIMAL = "optimal"  # certified: rank-one relaxation, zero gap, or a global solver's proof
    SUBOPTIMAL = "suboptimal"  # a feasible point, with a gap to the lower bound (if any)
    INFEASIBLE = "infeasible"  # the relaxation (hence the problem) is infeasible
    NO_FEASIBLE_POINT = "no_feasible_point"  # relaxation solved, but no feasible point was found
    UNBOUNDED = "unbounded"  # the relaxation is unbounded below (the constraints do not bound u)
    TIME_LIMIT = "time_limit"  # stopped by the deadline; ``u`` is the best point so far (may be None)
    FAILED = "failed"  # a numerical failure; ``u`` is None


class FieldMapping(Mapping[str, Any]):
    """A frozen dataclass read as a mapping of its fields that are set (not None)."""

    def __getitem__(self, key: str) -> Any:
        value = getattr(self, key, None) if key in self._names() else None
        if value is None:
            raise KeyError(key)
        return value

    def __iter__(self) -> Iterator[str]:
        return (name for name in self._names() if getattr(self, name) is not None)

    def __len__(self) -> int:
        return sum(1 for _ in self)

    @classmethod
    def _names(cls) -> tuple[str, ...]:
        return _field_names(cls)


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    """The field names of a dataclass, once per class (``fields`` is slow for a per-step lookup)."""
    return tuple(f.name for f in fields(cls))


@functools.cache
def _field_defaults(cls: type) -> tuple[dict[str, Any], frozenset[str]]:
    """The default of every field of a dataclass whose fields all have plain defaults, and the names."""
    defaults = {f.name: f.default for f in fields(cls)}
    return defaults, frozenset(defaults)


def _built(cls: type, values: Mapping[str, Any]) -> Any:
    """``cls(**values)`` for a frozen dataclass of plain defaults and no ``__post_init__``, the
    instance's dictionary written at once (the generated ``__init__`` sets every field by
    ``object.__setattr__``: slow for the two dozen fields built at every step)."""
    defaults, names = _field_defaults(cls)
    if not names.issuperset(values):
        unknown = sorted(set(values) - names)
        raise TypeError(f"{cls.__name__}.__init__() got an unexpected keyword argument {unknown[0]!r}")
    obj: Any = object.__new__(cls)
    state = obj.__dict__
    state.update(defaults)
    state.update(values)
    return obj


@dataclass(frozen=True)
class SolveTimings(FieldMapping):
    """Wall times of one discrimination solve, in ms (None: the phase did not run)."""

    warm_start: float | None = None
    sdp: float | None = None
    randomization: float | None = None
    refine: float | None = None
    branch_bound: float | None = None
    scip: float | None = None
    total: float | None = None

    @classmethod
    def of(cls, values: Mapping[str, Any]) -> SolveTimings:
        """``SolveTimings(**values)``, faster (the hot path builds one per step)."""
        return _built(cls, values)


@dataclass(frozen=True)
class SolverInfo(FieldMapping):
    """What a discrimination solve did, beyond its result (None: does not apply)."""

    warm_start: str | None = None
    warm_start_polish: str | None = None
    sdp_solver: str | None = None
    sdp_status: str | None = None
    sdp_iterations: int | None = None
    sdp_tol: float | None = None
    sdp_message: str | None = None
    sdp_first_status: str | None = None
    sdp_first_message: str | None = None
    sdp_fallback_error: str | None = None
    sdp_fallback_skipped: str | None = None
    rank_one: bool | None = None
    centre_repaired: float | None = None
    n_feasible_draws: int | None = None
    best_draw: int | None = None
    phi_objective: float | None = None
    phi_feasible: bool | None = None
    sdr_objective: float | None = None
    refine_status: tuple[str, ...] | None = None
    refine_starts: int | None = None
    vertex_starts: int | None = None
    scip_status: str | None = None
    nodes: int | None = None
    bb_status: str | None = None
    bb_gap_before: float | None = None
    deadline_hit: str | None = None
    verification: str | None = None
    lower_bound: str | None = None
    error: str | None = None

    def with_(self, **changes: Any) -> SolverInfo:
        return replace(self, **changes)

    @classmethod
    def of(cls, values: Mapping[str, Any]) -> SolverInfo:
        """``SolverInfo(**values)``, faster (the hot path builds one per step)."""
        return _built(cls, values)


@dataclass(frozen=True, eq=False)
class DiscriminationResult:
    """Result of :func:`afdmpc.solve_discrimination`.

    ``objective`` and ``lower_bound`` use the problem's own convention (no constant beyond the
    ``c_k``); ``lower_bound`` is ``None`` where the method gives none.  Timings are in ms.
    """

    u: np.ndarray | None
    objective: float
    lower_bound: float | None
    status: SolveStatus
    method: str
    rank: int | None = None
    n_draws: int = 0
    timings: Mapping[str, float] = field(default_factory=SolveTimings)
    info: Mapping[str, Any] = field(default_factory=SolverInfo)

    @property
    def gap(self) -> float | None:
        """Absolute gap ``objective - lower_bound`` (None without a bound or a point)."""
        if self.lower_bound is None or self.u is None:
            return None
        return self.objective - self.lower_bound

    @property
    def relative_gap(self) -> float | None:
        g = self.gap
        if g is None:
            return None
        return g / max(1.0, abs(self.objective))


def build_result(u: np.ndarray | None, objective: float, lower_bound: float | None, status: SolveStatus,
                 method: str, rank: int | None, n_draws: int, timings: Mapping[str, float],
                 info: Mapping[str, Any]) -> DiscriminationResult:
    """``DiscriminationResult(...)`` with every field given, faster (its generated ``__init__`` sets
    each field by ``object.__setattr__``; the hot path builds two per step)."""
    obj = object.__new__(DiscriminationResult)
    obj.__dict__.update(u=u, objective=objective, lower_bound=lower_bound, status=status, method=method,
                        rank=rank, n_draws=n_draws, timings=timings, info=info)
    return obj


def _real(value: object) -> float:
    """A real number as a float (NaN for anything else, an overflowing int included)."""
    if type(value) is float:  # the usual case, before the slower checks
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return math.nan
    try:
        return float(value)
    except (OverflowError, TypeError, ValueError):
        return math.nan


def _integer(value: object) -> int | None:
    """An integer (no bool) as an int, else None."""
    if type(value) is int:  # the usual case, before the slower checks
        return value
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)
    return None


@functools.cache
def _checks() -> Any:
    """The compiled evaluations of :mod:`.randomization` (imported on first use: it imports this module)."""
    from . import randomization

    return randomization


def _checked_point(problem: DiscriminationProblem, point: np.ndarray) -> tuple[float, float]:
    return _checks().checked_point(problem, point)


def verified_result(problem: DiscriminationProblem, result: object, method: str = "",
                    *, keep_optimal: bool = False,
                    rejected: SolveStatus = SolveStatus.FAILED,
                    strict: bool = False) -> DiscriminationResult:
    """The one check of a discrimination solver's answer, made where it leaves the solver.

    Whatever ``result`` is (a solver may be replaced, and return garbage), the answer has the
    documented types: a point is kept only if it is a finite real vector of shape ``(n,)`` that
    passes :meth:`DiscriminationProblem.constraint_violation` within :data:`FEASIBILITY_TOL` (a
    copy, its objective recomputed with the problem's own function); a lower bound only if it is
    finite and not above the objective beyond :data:`BOUND_TOL` (else it is dropped and OPTIMAL
    becomes SUBOPTIMAL, unless ``keep_optimal``: SCIP's proof is its own).  A claim without a
    point (OPTIMAL, SUBOPTIMAL) becomes NO_FEASIBLE_POINT; a claimed point that fails becomes
    ``rejected``.  With ``strict`` (an answer from outside the library), an objective that is
    no finite real, a bound that is no real, or a bound above the objective, discredits the whole answer: the point is
    dropped and the status is FAILED.
    """
    if not isinstance(result, DiscriminationResult):
        return DiscriminationResult(None, math.nan, None, SolveStatus.FAILED, method,
                                    info=SolverInfo(error="the solver returned no DiscriminationResult"))
    status = result.status if isinstance(result.status, SolveStatus) else SolveStatus.FAILED
    if not isinstance(result.status, SolveStatus):
        try:
            status = SolveStatus(result.status)
        except (TypeError, ValueError):
            status = SolveStatus.FAILED
    info = result.info if isinstance(result.info, SolverInfo) else SolverInfo()
    notes: dict[str, Any] = {}
    u: np.ndarray | None = None
    objective = math.nan
    if result.u is not None:
        raw = result.u
        if type(raw) is not np.ndarray:
            try:
                raw = np.asarray(raw)
            except Exception:  # noqa: BLE001 - a ragged list, say
                raw = np.zeros(0)
        point = raw.astype(float) if raw.dtype.kind in "biuf" and raw.shape == (problem.n,) else None
        claimed_ok = not strict or (math.isfinite(_real(result.objective)) and (
            result.lower_bound is None or not math.isnan(_real(result.lower_bound))))
        # the feasibility check of constraint_violation and the objective of objective_value, in
        # one compiled call (the violation is inf when an entry of the point is not finite)
        violation, value = _checked_point(problem, point) if point is not None and claimed_ok else (math.inf, 0.0)
        if violation <= FEASIBILITY_TOL:
            objective = value
            if math.isfinite(objective):
                u = point
            else:
                notes["verification"] = "the objective is not finite; the point was dropped"
        else:
            notes["verification"] = "the point failed the feasibility check and was dropped"
        if u is None and status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL):
            status = rejected  # an answer that failed verification
    if u is None:
        objective = math.nan if status is SolveStatus.FAILED else (
            -math.inf if status is SolveStatus.UNBOUNDED else math.inf)
        if status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL):
            status = SolveStatus.NO_FEASIBLE_POINT
    lower_bound: float | None = None
    if result.lower_bound is not None:
        bound = _real(result.lower_bound)
        if not math.isfinite(bound):
            notes["lower_bound"] = f"dropped: not finite ({result.lower_bound!r})"
        elif u is not None and bound > objective + BOUND_TOL * (1.0 + abs(objective)):
            notes["lower_bound"] = f"dropped: {bound!r} exceeds the objective {objective!r}"
            if strict:
                u, objective, status = None, math.nan, SolveStatus.FAILED
            elif status is SolveStatus.OPTIMAL and not keep_optimal:
                status = SolveStatus.SUBOPTIMAL
        else:
            lower_bound = bound
    rank = _integer(result.rank)
    n_draws = _integer(result.n_draws)
    timings = result.timings if isinstance(result.timings, SolveTimings) else SolveTimings()
    label = str(result.method) if isinstance(result.method, str) else method
    return build_result(u, objective, lower_bound, status, label, rank, 0 if n_draws is None else n_draws, timings,
                        replace(info, **notes) if notes else info)
