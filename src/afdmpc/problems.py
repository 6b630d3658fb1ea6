"""Per-step problem data as plain arrays (eqs. 4-7 and 11-13).

Everything here is a pure function of (the fitted model, the history, the settings); nothing
here solves the problems it builds.  What does not depend on the measurement (lifted matrices,
``Q_J`` and the QP's Hessian, the constraint matrices and the bound vectors, :class:`StepBounds`)
is built once per model by :func:`tracking_matrices`; per step :func:`tracking_step` adds the
vectors that depend on ``x_hat``, ``r_f`` and ``u(t-1)``.  The soft output-bound rule is
:func:`soft_output_steps` (the steps to try in turn, widened by the LP
:func:`least_output_widening` when the hard one is infeasible), and the nonconvex problem of a
step, (11), (12), (12) soft or (13), is :func:`discrimination_problem`.

The tracking cost (4) is ``||y_f - r_f||^2 + rho_u ||Delta u_f||^2 = u'Q_J u + 2 q_J'u + const``
with, as in Section 3 of the paper,

.. math::

    Q_J = G_f'G_f + \\rho_u \\Xi'\\Xi, \\qquad
    q_J = G_f'(F_f \\hat x - r_f) - \\rho_u u(t-1) \\Xi' e_1,

and ``const = ||F_f x_hat - r_f||^2 + rho_u u(t-1)^2``, which no reported objective includes.
The constraints (5)-(7) are the rows of ``||Q_c u + q_c||_inf <= 1`` (output rows ``Q_O``, input
rows ``Q_I``, rate rows ``Q_DI`` of Section 3).

With ``m`` inputs and ``p`` outputs the same formulas hold in block form, samples stacked by
time, then channel (the order of :meth:`~afdmpc.models.LTIModel.lift`): ``u_f`` has ``m T_f``
entries, ``y_f`` and ``r_f`` ``p T_f``, ``Xi`` is ``Xi_1 kron I_m`` with ``Xi_1`` the SISO
difference matrix, ``e_1`` becomes ``E_1 = e_1 kron I_m`` (so ``u(t-1)`` is an ``m``-vector), the
output error is weighted by ``W = I_{T_f} kron diag(w)`` (``output_weights``; ``W = I`` by
default), ``Q_J = G_f'W G_f + rho_u Xi'Xi``, ``q_J = G_f'W(F_f x_hat - r_f) - rho_u Xi'E_1 u(t-1)``,
and the bounds (5)-(7) are per input and per output, repeated over the horizon.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from .settings import ControllerKind, ControllerSettings
from .solvers.problem import DiscriminationProblem, QuadraticTerms

if TYPE_CHECKING:
    from .discrimination import Discriminator
    from .models import LTIModel

__all__ = [
    "TrackingMatrices",
    "TrackingStep",
    "StepBounds",
    "RateRows",
    "OutputRows",
    "REGULARISATION",
    "tracking_hessian",
    "step_bounds",
    "difference_matrix",
    "tracking_matrices",
    "tracking_step",
    "output_bounds_for_step",
    "least_output_widening",
    "soft_output_steps",
    "discrimination_problem",
]


def difference_matrix(horizon: int, n_inputs: int = 1) -> np.ndarray:
    """``Xi`` of eq. (7): ``Delta u_f = Xi u_f - E_1 u(t-1)``; ``Xi_1 kron I_m`` with ``m`` inputs."""
    n = horizon * n_inputs
    return np.eye(n) - np.eye(n, k=-n_inputs)


#: The Tikhonov weight of the tracking QP's Hessian, relative to ``max(1, max diag Q_J)``
#: (:mod:`afdmpc.solvers.qp` says why).
REGULARISATION = 1e-9


def tracking_hessian(Q_J: np.ndarray) -> np.ndarray:
    """The tracking QP's Hessian ``2 (Q_J + eps I)``, ``eps = REGULARISATION * max(1, max diag Q_J)``."""
    eps = REGULARISATION * max(1.0, float(np.max(np.diag(Q_J))))
    return 2.0 * (Q_J + eps * np.eye(Q_J.shape[0]))


@dataclass(frozen=True, eq=False)
class RateRows:
    """The rate rows (7) of a tracking step, one per entry of ``u_f`` with a finite ``du_max``."""

    du: np.ndarray  # the rows' du_max
    first: np.ndarray  # which inputs of u(t-1) enter a row (the rows of the first sample), (m,) bool
    n_first: int  # how many do
    Qc: np.ndarray  # the rows of Xi over du: the rate rows of Q_c


@dataclass(frozen=True, eq=False)
class OutputRows:
    """The output rows (5) of a tracking step: the bounds over the horizon (widened), and their
    scale in ``Q_c``: fixed (``mid``, ``half``) when every bound is finite on both sides; else a
    missing side is the one the input box implies, ``G u_mid + F_f x_hat +- (reach + 1)``."""

    lo: np.ndarray  # (p T_f,)
    hi: np.ndarray
    lo_finite: np.ndarray
    hi_finite: np.ndarray
    G_mid: np.ndarray  # G_f u_mid, the outputs of the box's centre (without the free response)
    reach: np.ndarray  # how far the input box moves each output from there
    mid: np.ndarray | None = None  # (hi + lo) / 2 and (hi - lo) / 2, when both are finite
    half: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class StepBounds:
    """The measurement-independent part of the constraints (5)-(7) of a tracking step.

    Built once per model and set of bounds by :func:`step_bounds` (the bounds of the settings
    they were built for, the output bounds widened by ``output_widen``); :func:`tracking_step`
    adds per step what depends on ``u(t-1)`` and on the free response ``F_f x_hat``.  Every
    array is read-only (they are shared by every step).
    """

    settings: ControllerSettings  # the settings they were built for (the cache key, by identity)
    output_widen: float
    u_lo: np.ndarray  # (m T_f,): u_min repeated over the horizon
    u_hi: np.ndarray
    Qc_box: np.ndarray  # the input rows of Q_c, diag(2 / (u_max - u_min)) (NaN rows for infinite bounds)
    qc_box: np.ndarray
    A: np.ndarray  # the rows lower <= A u <= upper: rate rows, then output rows
    rates: RateRows | None  # None without rate bounds
    outputs: OutputRows | None  # None without output bounds
    Q_c: np.ndarray | None  # the whole Q_c when it does not depend on the measurement


@dataclass(frozen=True, eq=False)
class TrackingMatrices:
    """The measurement-independent part of the tracking problem for one model.

    ``H`` is the QP's Hessian (:func:`tracking_hessian`) and ``bounds`` the constant part of the
    constraints for the settings the matrices were built with (:class:`StepBounds`).
    """

    F: np.ndarray  # (p T_f, n)
    G: np.ndarray  # (p T_f, m T_f)
    Xi: np.ndarray  # (m T_f, m T_f)
    Q_J: np.ndarray  # (m T_f, m T_f)
    GtF: np.ndarray  # G'W F, (m T_f, n)
    Gt: np.ndarray  # G'W, (m T_f, p T_f)
    Xi_e1: np.ndarray  # Xi'e_1, (T_f,) for one input; Xi'E_1, (m T_f, m) for m inputs
    n_inputs: int = 1
    n_outputs: int = 1
    weights: np.ndarray | None = None  # diag(W), (p T_f,); None for W = I
    H: np.ndarray | None = None  # 2 (Q_J + eps I), the tracking QP's Hessian
    bounds: StepBounds | None = None


def tracking_matrices(model: LTIModel, settings: ControllerSettings, *,
                      bounds_from: TrackingMatrices | None = None) -> TrackingMatrices:
    """Build ``F_f, G_f, Xi, Q_J``, the QP's Hessian and the constant bounds for ``model`` over
    the horizon ``T_f`` (once per model).

    With ``m`` inputs and ``p`` outputs the block forms of the module docstring; the output
    weights ``W`` are ``settings.output_weights`` (None: ``W = I``, the paper's cost).
    ``bounds_from``: the matrices of another model of the same shape, built with the same
    settings, whose bounds are taken as they are when they do not depend on the model (no
    output bounds: the input box and the rate rows depend on the settings alone).
    """
    T_f = settings.horizon
    m, p = model.n_inputs, model.n_outputs
    lifted = model.lift(T_f)
    F = np.asarray(lifted.F, dtype=float)
    G = np.asarray(lifted.G, dtype=float)
    Xi = difference_matrix(T_f, m)
    w = settings.channels("output_weights", p)
    weights = None if w is None else np.tile(w, T_f)
    WG = G if weights is None else weights[:, None] * G
    Q_J = G.T @ WG + settings.rho_u * (Xi.T @ Xi)
    Q_J = 0.5 * (Q_J + Q_J.T)
    Xi_e1 = Xi[0].copy() if m == 1 else Xi[:m].T.copy()
    H = tracking_hessian(Q_J)
    GtF, Gt = WG.T @ F, WG.T.copy()
    # Read-only: these are shared by every step (``Q_J`` is handed to the solvers as is), so a
    # solver that wrote into its input would otherwise corrupt all the steps that follow.
    for array in (F, G, Xi, Q_J, H, GtF, Gt, Xi_e1, *(() if weights is None else (weights,))):
        array.setflags(write=False)
    mats = TrackingMatrices(F=F, G=G, Xi=Xi, Q_J=Q_J, GtF=GtF, Gt=Gt, Xi_e1=Xi_e1,
                            n_inputs=m, n_outputs=p, weights=weights, H=H)
    same_shape = bounds_from is not None and (bounds_from.n_inputs, bounds_from.n_outputs) == (m, p)
    shared = bounds_from.bounds if bounds_from is not None and same_shape else None
    if shared is not None and shared.settings is settings and shared.outputs is None:
        return replace(mats, bounds=shared)
    return replace(mats, bounds=step_bounds(mats, settings))  # the bounds need G and Xi


@dataclass(frozen=True, eq=False)
class TrackingStep:
    """Per-step data of (4)-(7) for the selected model.

    ``lower``/``upper`` bound the rows of ``A`` (``lower <= A u <= upper``) and ``u_lo``/``u_hi``
    the inputs; ``Q_c, q_c`` is the same polytope as the paper's ``||Q_c u + q_c||_inf <= 1``.
    The arrays that do not depend on the measurement are shared by every step and read-only.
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
    H: np.ndarray | None = None  # the QP's Hessian 2 (Q_J + eps I) (None: the QP solver forms it)


def output_bounds_for_step(settings: ControllerSettings, n_outputs: int = 1) -> tuple[np.ndarray, np.ndarray] | None:
    """The output bounds (5) as a pair of ``p``-vectors (``+-inf``: no bound), or None when there are none."""
    if settings.y_min is None and settings.y_max is None:
        return None
    lo = np.full(n_outputs, -math.inf) if settings.y_min is None else settings.channels("y_min", n_outputs)
    hi = np.full(n_outputs, math.inf) if settings.y_max is None else settings.channels("y_max", n_outputs)
    return lo, hi


_EMPTY = np.zeros(0)
_EMPTY.setflags(write=False)


def _two_sided_rows(A: np.ndarray, b: np.ndarray, lo: np.ndarray,
                    hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``lo <= A u + b <= hi`` as ``|Q u + q| <= 1`` (both sides finite)."""
    half = 0.5 * (hi - lo)
    mid = 0.5 * (hi + lo)
    Q = A / half[:, None]
    q = (b - mid) / half
    return Q, q


def step_bounds(mats: TrackingMatrices, settings: ControllerSettings, output_widen: float = 0.0) -> StepBounds:
    """The constant part of the constraints (5)-(7) of :func:`tracking_step` (see :class:`StepBounds`).

    The input bounds (6), the rate bounds (7) and the output bounds (5) are per channel,
    repeated over the horizon; ``output_widen`` widens the output bounds on both sides.
    """
    T_f = settings.horizon
    m, p = mats.n_inputs, mats.n_outputs
    u_min, u_max = settings.channels("u_min", m), settings.channels("u_max", m)
    u_lo, u_hi = np.tile(u_min, T_f), np.tile(u_max, T_f)
    with np.errstate(invalid="ignore", divide="ignore"):  # infinite bounds of the plain controller: NaN rows
        Qc_box = np.diag(np.tile(2.0 / (u_max - u_min), T_f))
        qc_box = np.tile(-(u_max + u_min) / (u_max - u_min), T_f)
    shared = [u_lo, u_hi, Qc_box, qc_box]
    rows_A: list[np.ndarray] = []
    Qc_rows = [Qc_box]
    rates = None
    if settings.du_max is not None:
        du = np.tile(settings.channels("du_max", m), T_f)
        limited = np.isfinite(du)  # an input without a rate bound (inf) has no rate rows
        rates = RateRows(du=du[limited], first=limited[:m].copy(), n_first=int(np.count_nonzero(limited[:m])),
                         Qc=mats.Xi[limited] / du[limited, None])
        rows_A.append(mats.Xi[limited])
        Qc_rows.append(rates.Qc)
        shared += [rates.du, rates.first, rates.Qc]
    outputs = None
    fixed = True
    yb = output_bounds_for_step(settings, p)
    if yb is not None:
        ylo, yhi = np.tile(yb[0] - output_widen, T_f), np.tile(yb[1] + output_widen, T_f)
        # A one-sided bound is completed by the bound the input box implies on each output,
        # so that the rows fit the two-sided form ||Q_c u + q_c||_inf <= 1 exactly.
        mid_u = 0.5 * (u_max + u_min)
        rad_u = 0.5 * (u_max - u_min)
        if np.all(rad_u == rad_u[0]):
            reach = np.abs(mats.G).sum(axis=1) * rad_u[0]
        else:
            reach = np.abs(mats.G) @ np.tile(rad_u, T_f)
        outputs = OutputRows(lo=ylo, hi=yhi, lo_finite=np.isfinite(ylo), hi_finite=np.isfinite(yhi),
                             G_mid=mats.G @ np.tile(mid_u, T_f), reach=reach)
        fixed = bool(np.all(outputs.lo_finite) and np.all(outputs.hi_finite))
        if fixed:  # both sides finite: the rows' scale is fixed, only their offset moves with F_f x_hat
            half = 0.5 * (yhi - ylo)
            outputs = replace(outputs, mid=0.5 * (yhi + ylo), half=half)
            Qc_rows.append(mats.G / half[:, None])
        rows_A.append(mats.G)
        shared += [value for value in vars(outputs).values() if value is not None]
    A = np.vstack(rows_A) if rows_A else np.zeros((0, m * T_f))
    Q_c = np.vstack(Qc_rows) if fixed else None
    for array in (*shared, A, *(() if Q_c is None else (Q_c,))):
        array.setflags(write=False)
    return StepBounds(settings=settings, output_widen=output_widen, u_lo=u_lo, u_hi=u_hi, Qc_box=Qc_box,
                      qc_box=qc_box, A=A, rates=rates, outputs=outputs, Q_c=Q_c)


def tracking_step(
    mats: TrackingMatrices,
    settings: ControllerSettings,
    x_hat: np.ndarray,
    r_f: np.ndarray,
    u_prev: float | np.ndarray,
    output_widen: float = 0.0,
) -> TrackingStep:
    """Per-step vectors of the tracking problem (4)-(7).

    ``r_f`` has ``p T_f`` entries (by time, then output) and ``u_prev`` is ``u(t-1)`` (a float,
    or an ``m``-vector); the input bounds (6), the rate bounds (7) and the output bounds (5) are
    per channel, repeated over the horizon.  ``output_widen`` widens the output bounds on both
    sides: the soft-constraint rule widens them by the least amount that makes the problem
    feasible (see the controller).  The constant part of the constraints is ``mats.bounds``
    when ``settings`` are the ones ``mats`` were built with (else it is built here,
    :func:`step_bounds`); the arrays it holds are shared, read-only, by every step.
    """
    m = mats.n_inputs
    u_last = np.asarray(u_prev, dtype=float).reshape(-1)
    free = mats.F @ x_hat
    err = free - r_f
    if m == 1:
        u_one = float(u_last[0])
        q_J = mats.Gt @ err - settings.rho_u * u_one * mats.Xi_e1
        rate_cost = u_one * u_one
    else:
        q_J = mats.Gt @ err - settings.rho_u * (mats.Xi_e1 @ u_last)
        rate_cost = float(u_last @ u_last)
    weighted = err if mats.weights is None else mats.weights * err
    constant = float(err @ weighted + settings.rho_u * rate_cost)
    b = mats.bounds
    if b is None or b.settings is not settings or b.output_widen != output_widen:
        b = step_bounds(mats, settings, output_widen)

    rows_lo: list[np.ndarray] = []
    rows_hi: list[np.ndarray] = []
    qc_parts = [b.qc_box]
    Q_c = b.Q_c
    if b.rates is not None:
        rates = b.rates
        # (e_1 kron u(t-1)) on the rows with a rate bound: u(t-1) on those of the first sample, zero after
        e1u = np.zeros(rates.du.shape[0])
        e1u[: rates.n_first] = u_last[rates.first]
        rows_lo.append(e1u - rates.du)
        rows_hi.append(e1u + rates.du)
        qc_parts.append(-e1u / rates.du)
    n_out = 0
    if b.outputs is not None:
        out = b.outputs
        rows_lo.append(out.lo - free)
        rows_hi.append(out.hi - free)
        n_out = mats.n_outputs * settings.horizon
        if out.mid is not None and out.half is not None:  # two-sided bounds: the rows of Q_c are fixed
            qc_parts.append((free - out.mid) / out.half)
        else:
            centre = free + out.G_mid
            lo_vec = np.where(out.lo_finite, out.lo, centre - out.reach - 1.0)
            hi_vec = np.where(out.hi_finite, out.hi, centre + out.reach + 1.0)
            Qo, qo = _two_sided_rows(mats.G, free, lo_vec, hi_vec)
            Q_c = np.vstack([b.Qc_box, *(() if b.rates is None else (b.rates.Qc,)), Qo])
            qc_parts.append(qo)
    if rows_lo:
        lower = rows_lo[0] if len(rows_lo) == 1 else np.concatenate(rows_lo)
        upper = rows_hi[0] if len(rows_hi) == 1 else np.concatenate(rows_hi)
    else:
        lower = upper = _EMPTY
    assert Q_c is not None  # fixed, or built above
    return TrackingStep(
        Q_J=mats.Q_J,
        q_J=q_J,
        constant=constant,
        free_response=free,
        u_lo=b.u_lo,
        u_hi=b.u_hi,
        A=b.A,
        lower=lower,
        upper=upper,
        Q_c=Q_c,
        q_c=qc_parts[0] if len(qc_parts) == 1 else np.concatenate(qc_parts),
        n_output_rows=n_out,
        H=mats.H,
    )


def least_output_widening(step: TrackingStep) -> float | None:
    """Least ``eps >= 0`` such that the output bounds widened by ``eps`` can be met (an LP).

    Returns None if the LP fails (then the soft-bound rule drops the output bounds altogether).
    """
    from scipy.optimize import linprog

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


def soft_output_steps(mats: TrackingMatrices, settings: ControllerSettings, x_hat: np.ndarray,
                      r_f: np.ndarray, u_prev: float | np.ndarray) -> Iterator[tuple[TrackingStep, str]]:
    """The tracking steps (4)-(7) of the soft output-bound rule (docs/conventions.rst), in the order to try them.

    First the step with the output bounds (5) hard; then, only when the caller asks for the next
    one (the first was infeasible) and there are output bounds, the step with the bounds widened
    by :func:`least_output_widening`, or without output bounds if that LP fails.  The bounds
    are thus met whenever they can be, and the problem solves when they cannot.  Each step
    comes with a note for the step's message ("" for the first).
    """
    step = tracking_step(mats, settings, x_hat, r_f, u_prev)
    yield step, ""
    if step.n_output_rows == 0:
        return
    widen = least_output_widening(step)
    if widen is None:
        yield tracking_step(mats, settings.replace(y_min=None, y_max=None), x_hat, r_f, u_prev), \
            "output bounds dropped"
    else:
        yield tracking_step(mats, settings, x_hat, r_f, u_prev, output_widen=widen), \
            f"output bounds widened by {widen:.3g}"


def discrimination_problem(kind: ControllerKind, polytope: TrackingStep, discriminator: Discriminator,
                           t: int, u_past: np.ndarray, rho_j: float,
                           soft_penalty: float, pair_weights: np.ndarray | None = None) -> DiscriminationProblem:
    """The nonconvex problem of one step: (11), (12), (12) as a soft constraint, or (13).

    ``J`` and the polytope come from the tracking step ``polytope`` (with the output bounds as
    the controller holds them); the discrimination terms from ``discriminator`` at sample ``t``
    with the past inputs ``u_past``:

    - (13), ``"discriminating"``: ``J(u) - rho_J barV_D(u)``: terms scaled by ``rho_J``;
    - (12) soft, ``"soft-all"``: ``J + mu max(0, 1 - barV_D) = J - min(mu barV_D, mu) + mu``,
      the terms scaled by ``mu`` and one more, constant term ``mu`` (the constant ``+mu`` is
      left out, as every constant is);
    - (11) and (12) hard: the separation constraints ``V_D >= 1`` of the next or of all pairs.

    ``pair_weights`` (``"discriminating"`` with the min form of (10) only; one per pair, in
    ``[0, 1]``): the term of pair ``m`` is divided by its weight ``w_m``, so that (13) reads
    ``J(u) - rho_J min_{i,m} V_{D,m}(u_{D,i}) / w_m``; a pair of weight below
    :data:`afdmpc.excitation.PAIR_CUTOFF` is left out.  None: every pair counts alike.
    """
    n = polytope.Q_J.shape[0]
    terms = separation = _no_terms(n)
    if kind is ControllerKind.DISCRIMINATING:
        terms = discriminator.terms(t, u_past, scale=rho_j)
        if pair_weights is not None and discriminator.n_forms == discriminator.M and discriminator.M > 1:
            terms = _weighted_pairs(terms, np.asarray(pair_weights, dtype=float), discriminator.M)
    elif kind is ControllerKind.SOFT_ALL:
        base = discriminator.terms(t, u_past, scale=soft_penalty)
        terms = QuadraticTerms.unchecked(
            np.concatenate([base.M, np.zeros((1, n, n))]),
            np.concatenate([base.m, np.zeros((1, n))]),
            np.concatenate([base.z, [soft_penalty]]),
            base.shift,  # the constant term, last, may be carried onto a window's row: one row more
        )
    elif kind is ControllerKind.HARD_NEXT:
        separation = discriminator.terms_next(t, u_past, scale=1.0)
    elif kind is ControllerKind.HARD_ALL:
        separation = discriminator.terms(t, u_past, scale=1.0)
    # The polytope's rows as writable arrays of the problem's own, as the solvers have always been
    # given them (the step's are shared and read-only): the compiled kernels are specialised on
    # whether an array is read-only, and a second specialisation would be compiled in the loop.
    return DiscriminationProblem.unchecked(polytope.Q_J, polytope.q_J, terms, _own(polytope.Q_c),
                                           _own(polytope.q_c), separation)


def _own(array: np.ndarray) -> np.ndarray:
    return array if array.flags.writeable else array.copy()


@functools.lru_cache(maxsize=16)
def _no_terms(n: int) -> QuadraticTerms:
    """An empty stack of quadratics in ``n`` variables, shared: it has no entry to write into,
    so it stays writable, as the solvers' compiled kernels are specialised for."""
    return QuadraticTerms.unchecked(np.zeros((0, n, n)), np.zeros((0, n)), np.zeros(0))


def _weighted_pairs(terms: QuadraticTerms, weights: np.ndarray, M: int) -> QuadraticTerms:
    """Terms ``k = (i-1) M + m`` divided by ``w_m``; pairs below the cutoff left out."""
    from .excitation import PAIR_CUTOFF

    if weights.shape != (M,) or not np.all(np.isfinite(weights)):
        return terms
    K = terms.z.shape[0]
    per_term = np.tile(weights, K // M)
    keep = per_term >= PAIR_CUTOFF
    if not keep.any():
        return terms
    scale = 1.0 / per_term[keep]
    shift = int(np.count_nonzero(keep[:M])) if terms.shift == M else 0  # the pairs kept per window
    return QuadraticTerms.unchecked(terms.M[keep] * scale[:, None, None], terms.m[keep] * scale[:, None],
                                    terms.z[keep] * scale, shift)
