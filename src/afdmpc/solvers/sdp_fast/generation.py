"""Constraint generation for the fast SDP solver: the working set of full rows.

At the optimum only a few of the ``K`` epigraph rows ``s <= tr(T_k U)`` (and of the separation
rows) are active.  The driver starts from a working set (:func:`initial_working_set`: the rows
that are smallest at the rank-one matrix of a cheap guess, the clipped minimiser of ``J``),
solves that smaller SDP, checks every row at its solution and adds the violated ones
(:func:`violated_rows`), until none is violated.  In a closed loop :class:`WorkingSetMemory`
starts it from the rows active at the previous relaxation, carried one window on.
"""

from __future__ import annotations

import numbers

import numpy as np
from numba import njit

from ..sdp import SDPData
from .certificate import _row_values

__all__ = ["initial_working_set", "violated_rows", "WorkingSetMemory", "hinted_working_set", "active_rows",
           "CG_INITIAL", "CG_PER_ROUND", "check_rows", "rows_per_round"]

CG_INITIAL = 0.25  # the first working set: this fraction of n + 1 rows of each kind (at least 4)
CG_PER_ROUND = 0.25  # rows added per round: this fraction of n + 1 (at least 4), doubled after round 3


def _initial_guess(data: SDPData) -> np.ndarray:
    """A cheap point ``x = [u; 1]``: the minimiser of ``J`` scaled back into the bounds."""
    m = data.size
    n = m - 1
    x = np.zeros(m)
    x[-1] = 1.0
    Q, q = data.C[:n, :n], data.C[:n, n]
    try:
        u = -np.linalg.solve(Q + 1e-9 * (1.0 + np.abs(np.diag(Q)).max()) * np.eye(n), q)
    except np.linalg.LinAlgError:
        return x
    if not np.all(np.isfinite(u)):
        return x
    if data.J:
        # largest a in [0, 1] with |a h_j'[u; 0] + h_j'e| <= 1 for all j (feasible at a = 0 if any)
        slope = data.h[:, :n] @ u
        offset = data.h[:, n]
        with np.errstate(divide="ignore", invalid="ignore"):
            upper = np.where(slope > 0, (1.0 - offset) / slope, np.where(slope < 0, (-1.0 - offset) / slope,
                                                                          np.inf))
        a = float(np.clip(np.min(upper), 0.0, 1.0))
        u = a * u
    x[:n] = u
    return x


def _initial_working_set(data: SDPData, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the first subproblem: the ``size`` smallest terms and the separation rows with the
    smallest slack at the rank-one matrix of :func:`_initial_guess`."""
    x = _initial_guess(data)
    t_index = np.zeros(0, dtype=np.int64)
    s_index = np.zeros(0, dtype=np.int64)
    if data.K:
        values = np.einsum("i,kij,j->k", x, data.T, x)
        take = min(data.K, size)
        t_index = np.sort(np.argpartition(values, take - 1)[:take]) if take < data.K else np.arange(data.K)
    if data.L:
        slack = np.einsum("i,lij,j->l", x, data.S, x) - data.S_rhs
        take = min(data.L, size)
        s_index = np.sort(np.argpartition(slack, take - 1)[:take]) if take < data.L else np.arange(data.L)
    return t_index, s_index



def initial_working_set(data: SDPData) -> tuple[np.ndarray, np.ndarray]:
    """The first working set (terms, separation rows) of the size set by :data:`CG_INITIAL`."""
    return _initial_working_set(data, max(4, int(CG_INITIAL * data.size)))


def violated_rows(t_values: np.ndarray, s_values: np.ndarray, S_rhs: np.ndarray, s: float,
                  t_index: np.ndarray, s_index: np.ndarray, rounds: int, m: int,
                  feas_margin: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The next working set, or None when no row left out is violated.

    Rows left out and violated by the solution (``s > tr(T_k U)`` or ``tr(S_l U) < rhs_l``, by
    more than ``feas_margin`` relative), the most violated first, a bounded number per round
    (each adds a row to the Schur system), doubled after the third round so that a large active
    set is reached in a few rounds.
    """
    K, L = t_values.shape[0], s_values.shape[0]
    # boolean masks over all rows (sorted indices out, as np.setdiff1d and np.union1d would give)
    t_out = t_values < s - feas_margin * (1.0 + abs(s))
    t_out[t_index] = False
    s_out = s_values < S_rhs - feas_margin * (1.0 + S_rhs)
    s_out[s_index] = False
    t_new = np.flatnonzero(t_out) if K else t_index[:0]
    s_new = np.flatnonzero(s_out) if L else s_index[:0]
    if t_new.size == 0 and s_new.size == 0:
        return None
    per_round = max(4, int(CG_PER_ROUND * m)) * 2 ** max(0, rounds - 3)
    if t_new.size > per_round:
        t_new = t_new[np.argsort(t_values[t_new])[:per_round]]
    if s_new.size > per_round:
        s_new = s_new[np.argsort((s_values - S_rhs)[s_new])[:per_round]]
    return _union(t_index, t_new, K), _union(s_index, s_new, L)


def rows_per_round(rounds: int, m: int) -> int:
    """The most rows of each kind :func:`violated_rows` adds in round ``rounds``."""
    return max(4, int(CG_PER_ROUND * m)) * 2 ** max(0, rounds - 3)


@njit(cache=True)
def _smallest(values, candidates, per_round):
    """The sorted ``per_round`` entries of ``candidates`` with the smallest ``values`` (all if fewer)."""
    if candidates.shape[0] <= per_round:
        return candidates
    order = np.argsort(values[candidates])
    return np.sort(candidates[order[:per_round]])


@njit(cache=True)
def _merge(index, new, size):
    member = np.zeros(size, dtype=np.bool_)
    member[index] = True
    member[new] = True
    return np.flatnonzero(member)


@njit(cache=True)
def check_rows(T, S, S_rhs, U, s, t_index, s_index, per_round, feas_margin, t_values, s_values):
    """:func:`violated_rows` at ``U`` compiled, with the row values (written into ``t_values``,
    ``s_values``): returns ``(found, next terms, next separation rows)`` (the working set
    unchanged when nothing is violated)."""
    _row_values(T, S, U, t_values, s_values)
    K, L = t_values.shape[0], s_values.shape[0]
    t_out = t_values < s - feas_margin * (1.0 + abs(s))
    t_out[t_index] = False
    s_out = s_values < S_rhs - feas_margin * (1.0 + S_rhs)
    s_out[s_index] = False
    t_new = np.flatnonzero(t_out)
    s_new = np.flatnonzero(s_out)
    if t_new.shape[0] == 0 and s_new.shape[0] == 0:
        return False, t_index, s_index
    t_new = _smallest(t_values, t_new, per_round)
    s_new = _smallest(s_values - S_rhs, s_new, per_round)
    return True, _merge(t_index, t_new, K), _merge(s_index, s_new, L)


def _union(index: np.ndarray, new: np.ndarray, size: int) -> np.ndarray:
    """The sorted union of two sets of row indices into ``range(size)`` (``np.union1d``)."""
    member = np.zeros(size, dtype=bool)
    member[index] = True
    member[new] = True
    return np.flatnonzero(member)


class WorkingSetMemory:
    """The rows active at the last solve of each problem shape, to start the next working set there.

    In a closed loop consecutive relaxations have the same shape and few active rows (one to
    three of the terms), which move along the windows from one step to the next: the term of
    window ``i`` is, one sample later, the term of window ``i + 1``, ``term_shift`` rows on
    (:attr:`.sdp.SDPData.term_shift`).  The first working set is the rows remembered and the
    rows the shift carries them to (:func:`hinted_working_set`).  Measured on the relaxations
    of closed loops (100 steps; median solve, mean iterations, against the remembered rows
    alone): the bank of four models with ``T_b = T_f = 20``, 2.3 to 1.3 rounds and 2.9 to
    2.2 ms; eight models with ``T_b = T_f = 10``, 1.12 to 0.86 ms; ``quadruple-tank``, 4.1 to
    3.3 ms; ``pitch-multifault``, 0.92 to 0.76 ms.  (The remembered rows alone had saved about
    a quarter against the cold guess of :func:`initial_working_set`: fewer rows in each round.)
    A hint is only a starting point: rows are still added until none is violated, so the
    solution is that of the full SDP either way, and the hint of another shape is never used.
    One memory per closed loop (it is not thread-safe).
    """

    def __init__(self) -> None:
        self._rows: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray]] = {}

    @staticmethod
    def _key(data: SDPData) -> tuple[int, int, int]:
        return data.size, data.K, data.L

    def hint(self, data: SDPData) -> tuple[np.ndarray, np.ndarray] | None:
        """The active rows (terms, separation rows) remembered for the shape of ``data``, or None."""
        return self._rows.get(self._key(data))

    def remember(self, data: SDPData, t_active: np.ndarray, s_active: np.ndarray) -> None:
        """Keep ``t_active`` and ``s_active`` (sorted indices into the terms and the separation rows)."""
        if len(self._rows) >= 8 and self._key(data) not in self._rows:
            self._rows.clear()
        self._rows[self._key(data)] = (np.array(t_active, dtype=np.int64), np.array(s_active, dtype=np.int64))

    def clear(self) -> None:
        """Forget every shape (e.g. when the closed loop restarts)."""
        self._rows.clear()


def _carried(index: np.ndarray, shift: int, size: int) -> np.ndarray:
    """``index`` and, for a positive integer ``shift``, the rows ``index + shift`` below ``size``
    (sorted); any other ``shift`` carries nothing (it is a hint)."""
    if isinstance(shift, bool) or not isinstance(shift, numbers.Integral) or shift <= 0 or not index.size:
        return index
    moved = index + shift
    return _union(index, moved[moved < size], size)


def hinted_working_set(data: SDPData, memory: WorkingSetMemory | None) -> tuple[np.ndarray, np.ndarray]:
    """The first working set: the remembered active rows of this shape and where the data's
    shifts carry them (``term_shift``, ``separation_shift``: the same rows one step later), at
    least one row; else :func:`initial_working_set`."""
    hint = None if memory is None else memory.hint(data)
    if hint is None or hint[0].size + hint[1].size == 0:
        return initial_working_set(data)
    t_index, s_index = hint
    t_index = _carried(t_index, data.term_shift, data.K)
    s_index = _carried(s_index, data.separation_shift, data.L)
    if data.K and not t_index.size:  # the epigraph needs at least one term
        t_index = initial_working_set(data)[0]
    return t_index, s_index


def active_rows(y: np.ndarray, t_index: np.ndarray, s_index: np.ndarray,
                rel: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """The rows of the working set whose multipliers (``y`` of the kernel, terms then separation
    rows) exceed ``rel`` times the largest of their kind."""
    kt = t_index.size
    mu, eta = y[:kt], y[kt:kt + s_index.size]
    t_active = t_index[mu > rel * mu.max()] if kt else t_index
    s_active = s_index[eta > rel * eta.max()] if s_index.size else s_index
    return t_active, s_active
