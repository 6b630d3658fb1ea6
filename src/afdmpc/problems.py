"""Per-step problem data as plain arrays (eqs. 4-7 and 11-13).

Everything here is a pure function of (the fitted model, the history, the settings); nothing
here solves anything.  What does not depend on the measurement (lifted matrices, ``Q_J``, the
constraint matrices) is built once per model by :func:`tracking_matrices`; per step
:func:`tracking_step` adds the vectors.

The tracking cost (4) is ``||y_f - r_f||^2 + rho_u ||Delta u_f||^2 = u'Q_J u + 2 q_J'u + const``
with, as in Section 3 of the paper,

.. math::

    Q_J = G_f'G_f + \\rho_u \\Xi'\\Xi, \\qquad
    q_J = G_f'(F_f \\hat x - r_f) - \\rho_u u(t-1) \\Xi' e_1,

and ``const = ||F_f x_hat - r_f||^2 + rho_u u(t-1)^2``, which no reported objective includes.
The constraints (5)-(7) are the rows of ``||Q_c u + q_c||_inf <= 1`` (output rows ``Q_O``, input
rows ``Q_I``, rate rows ``Q_DI`` of Section 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .settings import ControllerSettings

__all__ = [
    "TrackingMatrices",
    "TrackingStep",
    "difference_matrix",
    "tracking_matrices",
    "tracking_step",
    "output_bounds_for_step",
]


def difference_matrix(horizon: int) -> np.ndarray:
    """``Xi`` of eq. (7): ``Delta u_f = Xi u_f - u(t-1) e_1``."""
    return np.eye(horizon) - np.eye(horizon, k=-1)


@dataclass(frozen=True, eq=False)
class TrackingMatrices:
    """The measurement-independent part of the tracking problem for one model."""

    F: np.ndarray  # (T_f, n)
    G: np.ndarray  # (T_f, T_f)
    Xi: np.ndarray  # (T_f, T_f)
    Q_J: np.ndarray  # (T_f, T_f)
    GtF: np.ndarray  # G'F, (T_f, n)
    Gt: np.ndarray  # G', (T_f, T_f)
    Xi_e1: np.ndarray  # Xi'e_1, (T_f,)


def tracking_matrices(model, settings: ControllerSettings) -> TrackingMatrices:
    """Build ``F_f, G_f, Xi, Q_J`` for ``model`` over the horizon ``T_f`` (once per model)."""
    T_f = settings.horizon
    lifted = model.lift(T_f)
    F = np.asarray(lifted.F, dtype=float)
    G = np.asarray(lifted.G, dtype=float)
    Xi = difference_matrix(T_f)
    Q_J = G.T @ G + settings.rho_u * (Xi.T @ Xi)
    Q_J = 0.5 * (Q_J + Q_J.T)
    mats = TrackingMatrices(F=F, G=G, Xi=Xi, Q_J=Q_J, GtF=G.T @ F, Gt=G.T.copy(), Xi_e1=Xi[0].copy())
    # Read-only: these are shared by every step (``Q_J`` is handed to the solvers as is), so a
    # solver that wrote into its input would otherwise corrupt all the steps that follow.
    for array in (F, G, Xi, Q_J, mats.GtF, mats.Gt, mats.Xi_e1):
        array.setflags(write=False)
    return mats


@dataclass(frozen=True, eq=False)
class TrackingStep:
    """Per-step data of (4)-(7) for the selected model.

    ``lower``/``upper`` bound the rows of ``A`` (``lower <= A u <= upper``) and ``u_lo``/``u_hi``
    the inputs; ``Q_c, q_c`` is the same polytope as the paper's ``||Q_c u + q_c||_inf <= 1``.
    """

    Q_J: np.ndarray
    q_J: np.ndarray
    constant: float
    free_response: np.ndarray  # F_f x_hat
    u_lo: np.ndarray
    u_hi: np.ndarray
    A: np.ndarray  # rate rows then output rows
    lower: np.ndarray
    upper: np.ndarray
    Q_c: np.ndarray
    q_c: np.ndarray
    n_output_rows: int


def output_bounds_for_step(settings: ControllerSettings) -> tuple[float, float] | None:
    """The output bounds (5) as a pair, or None when there are none."""
    if settings.y_min is None and settings.y_max is None:
        return None
    lo = -math.inf if settings.y_min is None else settings.y_min
    hi = math.inf if settings.y_max is None else settings.y_max
    return lo, hi


def _two_sided_rows(A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Rows ``lo <= A u + b <= hi`` as ``|Q u + q| <= 1`` (both sides finite)."""
    half = 0.5 * (hi - lo)
    mid = 0.5 * (hi + lo)
    Q = A / half[:, None]
    q = (b - mid) / half
    return Q, q


def tracking_step(
    mats: TrackingMatrices,
    settings: ControllerSettings,
    x_hat: np.ndarray,
    r_f: np.ndarray,
    u_prev: float,
    output_widen: float = 0.0,
) -> TrackingStep:
    """Per-step vectors of the tracking problem (4)-(7).

    ``output_widen`` widens the output bounds on both sides: the soft-constraint rule widens
    them by the least amount that makes the problem feasible (see the controller).
    """
    T_f = settings.horizon
    free = mats.F @ x_hat
    err = free - r_f
    q_J = mats.Gt @ err - settings.rho_u * u_prev * mats.Xi_e1
    constant = float(err @ err + settings.rho_u * u_prev * u_prev)
    u_lo = np.full(T_f, settings.u_min)
    u_hi = np.full(T_f, settings.u_max)

    rows_A = []
    rows_lo = []
    rows_hi = []
    Qc_parts = [np.eye(T_f) * (2.0 / (settings.u_max - settings.u_min))]
    qc_parts = [np.full(T_f, -(settings.u_max + settings.u_min) / (settings.u_max - settings.u_min))]
    if settings.du_max is not None:
        e1u = np.zeros(T_f)
        e1u[0] = u_prev
        rows_A.append(mats.Xi)
        rows_lo.append(e1u - settings.du_max)
        rows_hi.append(e1u + settings.du_max)
        Qc_parts.append(mats.Xi / settings.du_max)
        qc_parts.append(-e1u / settings.du_max)
    n_out = 0
    yb = output_bounds_for_step(settings)
    if yb is not None:
        ylo, yhi = yb[0] - output_widen, yb[1] + output_widen
        rows_A.append(mats.G)
        rows_lo.append(np.full(T_f, ylo) - free)
        rows_hi.append(np.full(T_f, yhi) - free)
        n_out = T_f
        # A one-sided bound is completed by the bound the input box implies on each output,
        # so that the rows fit the two-sided form ||Q_c u + q_c||_inf <= 1 exactly.
        mid_u = 0.5 * (settings.u_max + settings.u_min)
        rad_u = 0.5 * (settings.u_max - settings.u_min)
        reach = np.abs(mats.G).sum(axis=1) * rad_u
        centre = free + mats.G @ np.full(T_f, mid_u)
        lo_vec = np.full(T_f, ylo) if math.isfinite(ylo) else centre - reach - 1.0
        hi_vec = np.full(T_f, yhi) if math.isfinite(yhi) else centre + reach + 1.0
        Qo, qo = _two_sided_rows(mats.G, free, lo_vec, hi_vec)
        Qc_parts.append(Qo)
        qc_parts.append(qo)
    if rows_A:
        A = np.vstack(rows_A)
        lower = np.concatenate(rows_lo)
        upper = np.concatenate(rows_hi)
    else:
        A = np.zeros((0, T_f))
        lower = np.zeros(0)
        upper = np.zeros(0)
    return TrackingStep(
        Q_J=mats.Q_J,
        q_J=q_J,
        constant=constant,
        free_response=free,
        u_lo=u_lo,
        u_hi=u_hi,
        A=A,
        lower=lower,
        upper=upper,
        Q_c=np.vstack(Qc_parts),
        q_c=np.concatenate(qc_parts),
        n_output_rows=n_out,
    )
