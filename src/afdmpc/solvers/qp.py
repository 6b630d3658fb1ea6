"""The tracking QP of eqs. (4)-(7), solved by DAQP (a dense active-set solver made for MPC).

DAQP solves ``min 0.5 x'Hx + f'x  s.t.  blower <= A x <= bupper`` with simple bounds first.  The
Hessian ``2 Q_J`` is fixed per model; only ``f`` and the bounds change per step.  ``Q_J = G'G``
is singular when the model has no feedthrough (the last input does not reach the horizon), so a
Tikhonov term ``eps ||u||^2`` with ``eps = 1e-9 * max(1, max diag Q_J)`` is added: among the
minimisers it picks (up to that tolerance) the one of least norm, which makes the solution unique
and the runs reproducible.  Output bounds are soft (SPEC): the QP is first solved with them hard;
if that is infeasible, :func:`least_output_widening` finds the least widening that makes them
feasible and the QP is solved again with the widened bounds, so the bounds are met whenever they
can be, and the problem solves when they cannot.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass

import daqp
import numpy as np
from scipy.optimize import linprog

from ..problems import TrackingStep

__all__ = ["QPStatus", "QPResult", "solve_tracking_qp", "least_output_widening", "REGULARISATION"]

REGULARISATION = 1e-9


class QPStatus(enum.StrEnum):
    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    FAILED = "failed"


@dataclass(frozen=True, eq=False)
class QPResult:
    u: np.ndarray | None
    objective: float  # u'Q_J u + 2 q_J'u (no constant, no regularisation)
    status: QPStatus
    iterations: int
    solve_ms: float
    exitflag: int


_DAQP_INFEASIBLE = (-1,)


def _hessian(Q_J: np.ndarray) -> np.ndarray:
    eps = REGULARISATION * max(1.0, float(np.max(np.diag(Q_J))))
    return 2.0 * (Q_J + eps * np.eye(Q_J.shape[0]))


def solve_tracking_qp(step: TrackingStep, hessian: np.ndarray | None = None,
                      primal_tol: float = 1e-9) -> QPResult:
    """Solve ``min u'Q_J u + 2 q_J'u`` over the input box and the rows ``lower <= A u <= upper``.

    ``hessian`` may be passed precomputed (``2 (Q_J + eps I)``; see the module docstring).
    Never raises on numerical trouble: the status says what happened.
    """
    start = time.perf_counter()
    H = _hessian(step.Q_J) if hessian is None else hessian
    f = 2.0 * step.q_J
    bupper = np.concatenate([step.u_hi, step.upper])
    blower = np.concatenate([step.u_lo, step.lower])
    try:
        x, _fval, exitflag, info = daqp.solve(H, f, step.A, bupper, blower, primal_tol=primal_tol)
    except Exception:  # noqa: BLE001 - a solver failure must never escape the control loop
        return QPResult(None, float("nan"), QPStatus.FAILED, 0, 1e3 * (time.perf_counter() - start), -99)
    elapsed = 1e3 * (time.perf_counter() - start)
    iterations = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
    if exitflag in _DAQP_INFEASIBLE:
        return QPResult(None, float("nan"), QPStatus.INFEASIBLE, iterations, elapsed, int(exitflag))
    x = np.asarray(x, dtype=float)
    if exitflag < 1 or not np.all(np.isfinite(x)):
        return QPResult(None, float("nan"), QPStatus.FAILED, iterations, elapsed, int(exitflag))
    objective = float(x @ step.Q_J @ x + 2.0 * step.q_J @ x)
    return QPResult(x, objective, QPStatus.OPTIMAL, iterations, elapsed, int(exitflag))


def least_output_widening(step: TrackingStep) -> float | None:
    """Least ``eps >= 0`` such that the output bounds widened by ``eps`` can be met (an LP).

    Returns None if the LP fails (then the caller drops the output bounds altogether).
    """
    k = step.n_output_rows
    if k == 0:
        return 0.0
    n = step.Q_J.shape[0]
    A_out = step.A[-k:]
    lo_out = step.lower[-k:]
    hi_out = step.upper[-k:]
    rows = []
    rhs = []
    # A_out u - eps <= hi ; -A_out u - eps <= -lo   (infinite sides dropped)
    fin_hi = np.isfinite(hi_out)
    fin_lo = np.isfinite(lo_out)
    if fin_hi.any():
        rows.append(np.hstack([A_out[fin_hi], -np.ones((fin_hi.sum(), 1))]))
        rhs.append(hi_out[fin_hi])
    if fin_lo.any():
        rows.append(np.hstack([-A_out[fin_lo], -np.ones((fin_lo.sum(), 1))]))
        rhs.append(-lo_out[fin_lo])
    A_rate = step.A[:-k] if step.A.shape[0] > k else np.zeros((0, n))
    if A_rate.shape[0]:
        rows.append(np.hstack([A_rate, np.zeros((A_rate.shape[0], 1))]))
        rhs.append(step.upper[: A_rate.shape[0]])
        rows.append(np.hstack([-A_rate, np.zeros((A_rate.shape[0], 1))]))
        rhs.append(-step.lower[: A_rate.shape[0]])
    c = np.zeros(n + 1)
    c[-1] = 1.0
    bounds = [(lo, hi) for lo, hi in zip(step.u_lo, step.u_hi, strict=True)] + [(0.0, None)]
    try:
        res = linprog(c, A_ub=np.vstack(rows), b_ub=np.concatenate(rhs), bounds=bounds, method="highs")
    except Exception:  # noqa: BLE001
        return None
    if res.status != 0 or not np.isfinite(res.fun):
        return None
    # a small margin so that the widened problem is strictly feasible for the QP solver
    return float(res.x[-1]) * (1.0 + 1e-9) + 1e-9
