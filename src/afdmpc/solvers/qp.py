"""The tracking QP of eqs. (4)-(7), solved by DAQP (a dense active-set solver made for MPC).

DAQP solves ``min 0.5 x'Hx + f'x  s.t.  blower <= A x <= bupper`` with simple bounds first.  The
Hessian ``2 Q_J`` is fixed per model (built once, :func:`~afdmpc.problems.tracking_hessian`, and
carried by the step); only ``f`` and the bounds change per step.  ``Q_J = G'G``
is singular when the model has no feedthrough (the last input does not reach the horizon), so a
Tikhonov term ``eps ||u||^2`` with ``eps = 1e-9 * max(1, max diag Q_J)`` is added: among the
minimisers it picks (up to that tolerance) the one of least norm, which makes the solution unique
and the runs reproducible.  Output bounds are soft (docs/conventions.rst): the QP is first solved with them hard;
if that is infeasible, :func:`least_output_widening` finds the least widening that makes them
feasible and the QP is solved again with the widened bounds, so the bounds are met whenever they
can be, and the problem solves when they cannot.
"""

from __future__ import annotations

import enum
import numbers
import time
from dataclasses import dataclass
from typing import Protocol

import daqp
import numpy as np

from ..problems import REGULARISATION, TrackingStep, least_output_widening, tracking_hessian
from .problem import SolveStatus

__all__ = ["QPStatus", "QPResult", "TrackingQPSolver", "solve_tracking_qp", "verified_qp_result",
           "least_output_widening", "REGULARISATION"]


class QPStatus(enum.StrEnum):
    """DAQP's outcome, as the QP backend reports it."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    FAILED = "failed"

    @property
    def solve_status(self) -> SolveStatus:
        """The public status (the one mapping of the QP's statuses)."""
        return _PUBLIC_STATUS[self]


#: Each QP status as the public status of the same value (looked up once, not per step).
_PUBLIC_STATUS = {status: SolveStatus(status.value) for status in QPStatus}


@dataclass(frozen=True, eq=False)
class QPResult:
    """The tracking QP's answer: its point (None unless OPTIMAL), objective, status, DAQP's data."""

    u: np.ndarray | None
    objective: float  # u'Q_J u + 2 q_J'u (no constant, no regularisation)
    status: QPStatus
    iterations: int
    solve_ms: float
    exitflag: int


_DAQP_INFEASIBLE = (-1,)


_hessian = tracking_hessian


def _writable(array: np.ndarray) -> np.ndarray:
    """DAQP takes writable buffers only: a shared read-only array is handed over as a copy."""
    return array if array.flags.writeable else array.copy()


def solve_tracking_qp(step: TrackingStep, hessian: np.ndarray | None = None,
                      primal_tol: float = 1e-9) -> QPResult:
    """Solve ``min u'Q_J u + 2 q_J'u`` over the input box and the rows ``lower <= A u <= upper``.

    ``hessian`` may be passed precomputed (``2 (Q_J + eps I)``; see the module docstring); by
    default the step's own (``step.H``, built once per model), else it is formed here.
    Never raises on numerical trouble: the status says what happened.
    """
    start = time.perf_counter()
    if hessian is None:
        hessian = _hessian(step.Q_J) if step.H is None else step.H
    f = 2.0 * step.q_J
    bupper = np.concatenate([step.u_hi, step.upper])
    blower = np.concatenate([step.u_lo, step.lower])
    try:
        x, _fval, exitflag, info = daqp.solve(_writable(hessian), f, _writable(step.A), bupper, blower,
                                              primal_tol=primal_tol)
    except Exception:  # noqa: BLE001 - a solver failure must never escape the control loop
        return QPResult(None, float("nan"), QPStatus.FAILED, 0, 1e3 * (time.perf_counter() - start), -99)
    elapsed = 1e3 * (time.perf_counter() - start)
    iterations = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
    if exitflag in _DAQP_INFEASIBLE:
        return QPResult(None, float("nan"), QPStatus.INFEASIBLE, iterations, elapsed, int(exitflag))
    x = np.asarray(x, dtype=float)
    if exitflag < 1 or not np.isfinite(x).all():
        return QPResult(None, float("nan"), QPStatus.FAILED, iterations, elapsed, int(exitflag))
    objective = float(x @ step.Q_J @ x + f @ x)  # f = 2 q_J
    return _optimal(x, objective, iterations, elapsed, int(exitflag))




def _optimal(u: np.ndarray, objective: float, iterations: int, solve_ms: float, exitflag: int) -> QPResult:
    """``QPResult(u, objective, QPStatus.OPTIMAL, ...)``, its dictionary written at once (the
    generated ``__init__`` of a frozen dataclass sets each field by ``object.__setattr__``)."""
    obj = object.__new__(QPResult)
    obj.__dict__.update(u=u, objective=objective, status=QPStatus.OPTIMAL, iterations=iterations,
                        solve_ms=solve_ms, exitflag=exitflag)
    return obj


class TrackingQPSolver(Protocol):
    """What the controller calls to solve the tracking QP (4)-(7) (:func:`solve_tracking_qp`)."""

    def __call__(self, step: TrackingStep, /) -> QPResult: ...


_FAILED = QPResult(None, float("nan"), QPStatus.FAILED, 0, 0.0, -99)


#: ``(u_lo, u_hi)`` (by identity, the arrays kept alive here) -> the box widened by the tolerance
#: of :func:`verified_qp_result`: a controller's steps share one pair, so it is formed once.
_BOXES: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, bool]]] = {}
_BOXES_SIZE = 8


def _widened_box(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """``lo - tol * scale`` and ``hi + tol * scale`` with ``scale = 1 + max |lo|, |hi|`` (the
    test of :func:`verified_qp_result`), and whether both are finite."""
    key = (id(lo), id(hi))
    hit = _BOXES.get(key)
    if hit is not None and hit[0] is lo and hit[1] is hi:
        return hit[2]
    scale = 1.0 + float(np.abs(np.concatenate([lo, hi])).max())
    low, high = lo - _QP_TOL * scale, hi + _QP_TOL * scale
    box = (low, high, bool(np.isfinite(low).all() and np.isfinite(high).all()))
    if not (lo.flags.writeable or hi.flags.writeable):  # only read-only bounds can be remembered
        if len(_BOXES) >= _BOXES_SIZE:
            _BOXES.pop(next(iter(_BOXES)))
        _BOXES[key] = (lo, hi, box)
    return box


#: A point may leave the rows of its step by this much, relative to their scale (round-off).
_QP_TOL = 1e-7


def _real(value: object) -> float:
    if type(value) is float:  # the usual case, before the slower checks
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return float("nan")
    try:
        return float(value)
    except (OverflowError, TypeError, ValueError):
        return float("nan")


def _integer(value: object, default: int) -> int:
    if type(value) is int:  # the usual case, before the slower checks
        return value
    return int(value) if isinstance(value, numbers.Integral) else default


def verified_qp_result(result: object, step: TrackingStep) -> QPResult:
    """The one check of a QP solver's answer, where it leaves the solver.

    A point is kept only with status OPTIMAL, as a finite real vector of the step's size inside
    the input box and the rows ``lower <= A u <= upper`` of ``step`` (to ``1e-7`` relative); an
    OPTIMAL answer without such a point is FAILED.  Every field gets its documented type.
    """
    if not isinstance(result, QPResult) or not isinstance(result.status, QPStatus):
        return _FAILED
    iterations = _integer(result.iterations, 0)
    exitflag = _integer(result.exitflag, -99)
    if result.status is not QPStatus.OPTIMAL:
        return QPResult(None, float("nan"), result.status, iterations, _real(result.solve_ms), exitflag)
    try:
        raw = np.asarray(result.u)
    except Exception:  # noqa: BLE001 - a ragged list, say
        return _FAILED
    n = step.Q_J.shape[0]
    if raw.dtype.kind not in "biuf" or raw.shape != (n,):
        return _FAILED
    u = raw.astype(float)  # a copy: the solver may reuse its buffer
    lo, hi = step.u_lo, step.u_hi
    box = _widened_box(lo, hi) if type(lo) is np.ndarray and type(hi) is np.ndarray else None
    if box is not None and box[2]:
        # a finite box: the comparisons fail at a NaN or an infinite entry of u, too
        if not ((u >= box[0]).all() and (u <= box[1]).all()):
            return _FAILED
    else:
        if not np.isfinite(u).all():
            return _FAILED
        scale = 1.0 + float(np.abs(np.concatenate([lo, hi])).max())
        if (u < lo - _QP_TOL * scale).any() or (u > hi + _QP_TOL * scale).any():
            return _FAILED
    if step.A.shape[0]:
        Au = step.A @ u
        tol = _QP_TOL * (1.0 + np.abs(Au))
        if (Au < step.lower - tol).any() or (Au > step.upper + tol).any():
            return _FAILED
    return _optimal(u, _real(result.objective), iterations, _real(result.solve_ms), exitflag)
