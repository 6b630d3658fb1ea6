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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import ProblemError

__all__ = [
    "QuadraticTerms",
    "DiscriminationProblem",
    "SolveStatus",
    "DiscriminationResult",
]


def _as_float_array(name: str, value, ndim: int) -> np.ndarray:
    arr = np.array(value, dtype=float, copy=True)
    if arr.ndim != ndim:
        raise ProblemError(f"{name}: expected a {ndim}-d array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ProblemError(f"{name}: entries must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class QuadraticTerms:
    """A stack of quadratics ``u'M_k u + 2 m_k'u + z_k``: ``M`` (K, n, n), ``m`` (K, n), ``z`` (K,)."""

    M: np.ndarray
    m: np.ndarray
    z: np.ndarray

    def __post_init__(self) -> None:
        M = _as_float_array("terms matrices", self.M, 3)
        m = _as_float_array("terms vectors", self.m, 2)
        z = _as_float_array("terms constants", self.z, 1)
        K = M.shape[0]
        if M.shape[1] != M.shape[2] or m.shape != (K, M.shape[1]) or z.shape != (K,):
            raise ProblemError(
                f"terms: inconsistent shapes M{M.shape}, m{m.shape}, z{z.shape}; "
                "expected (K, n, n), (K, n), (K,)"
            )
        if K and not np.allclose(M, np.swapaxes(M, 1, 2), rtol=1e-10, atol=1e-12 * (1 + np.abs(M).max())):
            raise ProblemError("terms: every matrix must be symmetric")
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "m", m)
        object.__setattr__(self, "z", z)

    @classmethod
    def unchecked(cls, M: np.ndarray, m: np.ndarray, z: np.ndarray) -> QuadraticTerms:
        """Wrap arrays the library built itself, skipping the checks (the per-step hot path)."""
        obj = object.__new__(cls)
        object.__setattr__(obj, "M", M)
        object.__setattr__(obj, "m", m)
        object.__setattr__(obj, "z", z)
        return obj

    @classmethod
    def empty(cls, n: int) -> QuadraticTerms:
        return cls(np.zeros((0, n, n)), np.zeros((0, n)), np.zeros(0))

    @classmethod
    def from_triples(cls, triples: Sequence, n: int) -> QuadraticTerms:
        """Build from ``[(M_1, m_1, z_1), ...]``."""
        if isinstance(triples, QuadraticTerms):
            return triples
        triples = list(triples)
        if not triples:
            return cls.empty(n)
        for k, tr in enumerate(triples):
            if len(tr) != 3:
                raise ProblemError(f"terms[{k}]: expected a triple (matrix, vector, constant)")
        return cls(
            np.stack([np.asarray(t[0], dtype=float) for t in triples]),
            np.stack([np.asarray(t[1], dtype=float).reshape(-1) for t in triples]),
            np.array([float(t[2]) for t in triples]),
        )

    def __len__(self) -> int:
        return self.M.shape[0]

    def values(self, u: np.ndarray) -> np.ndarray:
        """Every quadratic at ``u``: shape (K,) for ``u`` (n,), (D, K) for a batch (D, n)."""
        u = np.asarray(u, dtype=float)
        if u.ndim == 1:
            return np.einsum("i,kij,j->k", u, self.M, u) + 2.0 * self.m @ u + self.z
        return np.einsum("di,kij,dj->dk", u, self.M, u) + 2.0 * u @ self.m.T + self.z


@dataclass(frozen=True, eq=False)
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
    terms: QuadraticTerms | Sequence = ()
    Q_c: np.ndarray | None = None
    q_c: np.ndarray | None = None
    separation: QuadraticTerms | Sequence = ()

    def __post_init__(self) -> None:
        Q_J = _as_float_array("Q_J", self.Q_J, 2)
        n = Q_J.shape[0]
        if Q_J.shape != (n, n) or n == 0:
            raise ProblemError(f"Q_J: expected a non-empty square matrix, got shape {Q_J.shape}")
        if not np.allclose(Q_J, Q_J.T, rtol=1e-10, atol=1e-12 * (1 + np.abs(Q_J).max())):
            raise ProblemError("Q_J: must be symmetric")
        q_J = _as_float_array("q_J", np.reshape(self.q_J, -1), 1)
        if q_J.shape != (n,):
            raise ProblemError(f"q_J: expected shape ({n},), got {q_J.shape}")
        Q_c = np.zeros((0, n)) if self.Q_c is None else self.Q_c
        q_c = np.zeros(np.shape(Q_c)[0]) if self.q_c is None else np.reshape(self.q_c, -1)
        Q_c = _as_float_array("Q_c", Q_c, 2)
        q_c = _as_float_array("q_c", q_c, 1)
        if Q_c.shape[1] != n or q_c.shape != (Q_c.shape[0],):
            raise ProblemError(f"Q_c, q_c: expected shapes (J, {n}) and (J,), got {Q_c.shape} and {q_c.shape}")
        terms = QuadraticTerms.from_triples(self.terms, n)
        separation = QuadraticTerms.from_triples(self.separation, n)
        for label, tt in (("terms", terms), ("separation", separation)):
            if len(tt) and tt.M.shape[1] != n:
                raise ProblemError(f"{label}: matrices must be {n} x {n}, got {tt.M.shape[1:]}")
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
        """Largest violation of any constraint (0 when ``u`` is feasible)."""
        u = np.asarray(u, dtype=float)
        worst = 0.0
        if self.Q_c.shape[0]:
            worst = max(worst, float(np.max(np.abs(self.Q_c @ u + self.q_c))) - 1.0)
        if len(self.separation):
            worst = max(worst, 1.0 - float(self.separation.values(u).min()))
        return max(worst, 0.0)

    def is_feasible(self, u: np.ndarray, tol: float = 1e-7) -> bool:
        u = np.asarray(u, dtype=float)
        return u.shape == (self.n,) and bool(np.all(np.isfinite(u))) and self.constraint_violation(u) <= tol


class SolveStatus(enum.StrEnum):
    """What a discrimination solve achieved (a fixed list; see :class:`DiscriminationResult`)."""

    OPTIMAL = "optimal"  # certified: rank-one relaxation, zero gap, or a global solver's proof
    SUBOPTIMAL = "suboptimal"  # a feasible point, with a gap to the lower bound (if any)
    INFEASIBLE = "infeasible"  # the relaxation (hence the problem) is infeasible
    NO_FEASIBLE_POINT = "no_feasible_point"  # relaxation solved, but no feasible point was found
    TIME_LIMIT = "time_limit"  # stopped by the time budget; ``u`` is the best point so far (may be None)
    FAILED = "failed"  # a numerical failure; ``u`` is None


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
    timings: Mapping[str, float] = field(default_factory=dict)
    info: Mapping[str, object] = field(default_factory=dict)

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
