"""The per-step loop: identification, problem data, solve, and a fallback chain that never fails.

One call of :meth:`Controller.step` at sample ``t``:

1. store the output measured since the last step, ``y(t-1)`` (NaN or None: a missing sample);
2. fit every mode to the window ``u(t-L)..u(t-1)``, ``y(t-L)..y(t-1)`` (eqs. 2-3) and select the
   mode (the prior at ``t = 0``);
3. build the tracking data (4)-(7) for the selected model and solve the tracking QP (the plain
   controller's answer, and everyone's first fallback);
4. for the discriminating controllers, build the problem of (11), (12) or (13) and solve it by
   relaxation and randomisation (Section 4), optionally refined;
5. verify the answer (finite, feasible, a lower bound not above the objective) and otherwise take
   the next fallback: the plain tracking QP, then the shifted previous plan, then the last input.

The input returned is always finite and inside the hard input and rate bounds.  ``status`` is the
:class:`~afdmpc.solvers.problem.SolveStatus` of the requested method and ``fallback`` says which
link of the chain produced the input.
"""

from __future__ import annotations

import enum
import numbers
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from .discrimination import Discriminator
from .errors import SettingsError
from .identification import Identification, IdentificationSettings, Identifier
from .models import ModelBank
from .problems import TrackingMatrices, TrackingStep, tracking_matrices, tracking_step
from .settings import ControllerKind, ControllerSettings
from .solvers.discrimination_solver import solve_discrimination, warm_up
from .solvers.problem import DiscriminationProblem, DiscriminationResult, QuadraticTerms, SolveStatus
from .solvers.qp import QPResult, QPStatus, least_output_widening, solve_tracking_qp

__all__ = ["Fallback", "StepResult", "Controller"]

_FEAS_TOL = 1e-7
#: Exceptions the loop lets through: everything else a solver (or a step's numerics) raises is
#: caught, including what is no ``Exception`` (a Rust panic inside Clarabel is a
#: ``pyo3_runtime.PanicException``, a ``BaseException``).
_PASS_THROUGH = (KeyboardInterrupt, SystemExit, GeneratorExit)
#: A measurement beyond this is no measurement but a glitch: it is treated as a missing sample,
#: since the fit (2) of a window holding it overflows (its square exceeds the float range near
#: 1.3e154) and would leave the identification without a model for T_b steps.
Y_LIMIT = 1e100


class Fallback(enum.StrEnum):
    """Which link of the fallback chain produced the input."""

    NONE = "none"  # the requested method
    PLAIN_QP = "plain_qp"  # the plain tracking QP (4)
    SHIFTED_PLAN = "shifted_plan"  # the previous step's plan, shifted by one sample
    HOLD_LAST = "hold_last"  # the last input, clipped to the bounds


@dataclass(frozen=True, eq=False)
class StepResult:
    """What one control step did.  Timings in ms."""

    u: float
    plan: np.ndarray
    status: SolveStatus
    fallback: Fallback
    mode: int
    identification: Identification
    objective: float
    lower_bound: float
    rank: int | None
    n_draws: int
    missing: bool
    timings: dict[str, float] = field(default_factory=dict)
    message: str = ""


def _number(value) -> float:
    """``value`` as a float if it is a real number (numpy scalars included), else NaN."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return float(value)
    return float("nan")


def _point(value, n: int) -> np.ndarray | None:
    """A solver's point as a finite float vector of shape (n,) (a copy), else None.

    Whatever a replaceable solver returns is checked here: complex, object, boolean or string
    arrays, wrong shapes and non-finite entries are all refused.
    """
    if value is None:
        return None
    try:
        arr = np.asarray(value)
    except Exception:  # noqa: BLE001 - e.g. a ragged list
        return None
    if arr.dtype.kind not in "fiu" or arr.shape != (n,):
        return None
    arr = arr.astype(float)  # a copy: the solver may reuse its buffer
    return arr if np.all(np.isfinite(arr)) else None


def _solve_status(value) -> SolveStatus:
    """A solver's status as a :class:`SolveStatus` (FAILED for anything else)."""
    if isinstance(value, SolveStatus):
        return value
    try:
        return SolveStatus(value)
    except (ValueError, TypeError):
        return SolveStatus.FAILED


_WARMED: set[tuple[str, str]] = set()


def _qp_status(result: QPResult) -> SolveStatus:
    return {
        QPStatus.OPTIMAL: SolveStatus.OPTIMAL,
        QPStatus.INFEASIBLE: SolveStatus.INFEASIBLE,
    }.get(result.status, SolveStatus.FAILED)


class Controller:
    """The output-feedback MPC of Sections 2-4 for a bank of modes.

    Parameters
    ----------
    bank
        The modes (finite models or vicinities of a family).
    settings
        :class:`~afdmpc.settings.ControllerSettings`.
    x_hat_prior
        State estimate at ``t = 0`` (default zero).
    solve_fn, qp_fn
        The nonconvex and QP solvers (defaults: :func:`solve_discrimination`,
        :func:`solve_tracking_qp`); replaceable, e.g. to test the fallback chain.
    """

    def __init__(
        self,
        bank: ModelBank,
        settings: ControllerSettings | None = None,
        *,
        x_hat_prior: np.ndarray | None = None,
        solve_fn: Callable[..., DiscriminationResult] | None = None,
        qp_fn: Callable[..., QPResult] | None = None,
    ) -> None:
        settings = ControllerSettings() if settings is None else settings
        if not isinstance(settings, ControllerSettings):
            raise SettingsError("settings: expected a ControllerSettings")
        if settings.prior_mode >= bank.N:
            raise SettingsError(
                f"prior_mode: {settings.prior_mode} is not a mode of a bank of {bank.N} modes"
            )
        if settings.kind.is_nonconvex and bank.N < 2:
            raise SettingsError(f"kind: the {settings.kind.value!r} controller needs at least two modes")
        self.bank = bank
        self.settings = settings
        self.identifier = Identifier(
            bank, IdentificationSettings(window=settings.window, rho_x=settings.rho_x,
                                         tie_tol=settings.tie_tol)
        )
        self._tracking: list[TrackingMatrices] = [tracking_matrices(m, settings) for m in bank.models]
        self.discriminator: Discriminator | None = None
        self.rho_j = float("nan")
        if settings.kind.is_nonconvex:
            self.discriminator = Discriminator(
                bank.models, settings.window, settings.horizon, settings.rho_x,
                delta=settings.delta, form=settings.vd_form, weights=settings.weights,
            )
            # SPEC: with the squared normalisation, rho_J = gamma_bar_1^2 makes (13) read
            # J(u_f) - min_i ||Gamma_1 (Psi_i u_f + psi_i)||^2 on the example.
            self.rho_j = (float(self.discriminator.gamma_bar[0]) ** 2
                          if settings.rho_j is None else settings.rho_j)
        self.soft_penalty = settings.soft_penalty if settings.soft_penalty is not None else self.rho_j
        if x_hat_prior is not None:
            x_hat_prior = np.asarray(x_hat_prior, dtype=float).reshape(-1)
            n = bank.models[settings.prior_mode].n_states
            if x_hat_prior.shape != (n,) or not np.all(np.isfinite(x_hat_prior)):
                raise SettingsError(f"x_hat_prior: expected {n} finite numbers, got {x_hat_prior}")
        self._x_hat_prior = x_hat_prior
        self._solve_fn = solve_discrimination if solve_fn is None else solve_fn
        self._qp_fn = solve_tracking_qp if qp_fn is None else qp_fn
        self.reset()
        if settings.kind.is_nonconvex and solve_fn is None:
            self._warm_up()

    # ------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the history: the next step is ``t = 0``."""
        s = self.settings
        self.t = 0
        self._u_hist: list[float] = []
        self._y_hist: list[float] = []
        self._u_prev = s.u_prev
        self._mode = s.prior_mode
        self._previous: Identification | None = None
        self._plan: np.ndarray | None = None
        seeds = np.random.SeedSequence(s.seed).spawn(2)
        self._rng = np.random.default_rng(seeds[0])
        self._dither_rng = np.random.default_rng(seeds[1])

    def _warm_up(self) -> None:
        """Run the solver path once per process, so that no control step pays for compiling
        (or loading from the on-disk cache) the kernels it dispatches to."""
        key = (self.settings.kind.value, self.settings.sdp_solver)
        if key in _WARMED:
            return
        warm_up(self.settings.sdp_solver)
        for k in range(2):
            self.step(None if k == 0 else 0.0, 0.0)
        self.reset()
        _WARMED.add(key)

    @property
    def u_prev(self) -> float:
        return self._u_prev

    # ------------------------------------------------------------------------------------
    def step(self, y: float | None, r_f: np.ndarray | float) -> StepResult:
        """Compute ``u(t)``.

        Never raises but for a malformed ``r_f`` (:class:`SettingsError`, before any state
        changes): whatever the measurement, the identification or the solvers do, the input
        returned is finite and inside the hard input and rate bounds.

        Parameters
        ----------
        y
            The output measured since the previous step, ``y(t-1)`` (ignored at ``t = 0``);
            None, NaN, +-inf, a value beyond ``Y_LIMIT`` in magnitude or anything that is not a
            real number is a missing sample (``missing`` is then True; the message says why
            when it is not None or non-finite).
        r_f
            The reference ``r(t) .. r(t+T_f-1)`` (a scalar is held over the horizon).
        """
        s = self.settings
        t_start = time.perf_counter()
        # The reference first: a bad one raises before the history changes (else the histories of
        # u and y would be misaligned from then on).
        r_vec = self._reference(r_f)
        missing = False
        message = ""
        if self.t > 0:
            yv, note = self._measurement(y)
            if not np.isfinite(yv):
                yv = float("nan")
                missing = True
                message = note
            self._y_hist.append(yv)
            if len(self._y_hist) > s.window:
                del self._y_hist[0]

        # 1. identification (eqs. 2-3); on a numerical failure keep the last good fit
        try:
            if self.t == 0:
                ident = self.identifier.prior(self._mode, self._x_hat_prior)
            else:
                ident = self.identifier.fit(np.asarray(self._u_hist), np.asarray(self._y_hist),
                                            self._mode, self._previous)
        except _PASS_THROUGH:
            raise
        except BaseException as exc:  # noqa: BLE001 - the loop must survive its own numerics too
            ident = self._previous if self._previous is not None else self.identifier.prior(self._mode)
            message = f"identification failed ({exc!r}); the previous fit is kept; " + message
        t_ident = time.perf_counter()
        mode = ident.mode

        status = SolveStatus.FAILED
        fallback = Fallback.NONE
        objective = lower_bound = float("nan")
        rank = None
        n_draws = 0
        plan: np.ndarray | None = None
        t_qp = t_ident
        try:
            # 2. tracking data (4)-(7) for the selected model
            if self.bank.modes[mode].family is not None and ident.models[mode] is not self.bank.models[mode]:
                mats = tracking_matrices(ident.models[mode], s)
            else:
                mats = self._tracking[mode]
            x_hat = ident.x_hat if np.all(np.isfinite(ident.x_hat)) else np.zeros(mats.F.shape[1])
            tstep = tracking_step(mats, s, x_hat, r_vec, self._u_prev)

            # 3. the plain tracking QP: the plain answer and the first fallback
            qp, tstep_soft, widen_msg = self._solve_plain(tstep, mats, x_hat, r_vec)
            t_qp = time.perf_counter()

            status = _qp_status(qp)
            objective = qp.objective
            message = message + (widen_msg + "; " if widen_msg else "")
            plan = qp.u if qp.status is QPStatus.OPTIMAL else None
            if plan is not None and not self._plan_ok(plan, tstep_soft):
                plan, status, message = None, SolveStatus.FAILED, message + "QP answer failed verification"

            if s.kind.is_nonconvex:
                hard_out = s.output_bounds == "hard"
                polytope = tstep if hard_out else tstep_soft
                result, prob = self._solve_nonconvex(polytope, ident)
                status = result.status
                rank, n_draws = result.rank, result.n_draws
                if self._result_ok(result, prob):
                    plan = result.u
                    objective = result.objective
                    lower_bound = float("nan") if result.lower_bound is None else result.lower_bound
                else:
                    message = f"{s.kind.value}: {result.status.value}; " + message
                    claimed = result.status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL)
                    if result.u is not None and claimed:
                        status = SolveStatus.FAILED  # an answer that failed verification
                    fallback = Fallback.PLAIN_QP
                    objective = float("nan")
                    if plan is None:
                        fallback = Fallback.SHIFTED_PLAN
            elif plan is None:
                fallback = Fallback.SHIFTED_PLAN
        except _PASS_THROUGH:
            raise
        except BaseException as exc:  # noqa: BLE001 - whatever went wrong, an input is still due
            plan, status, objective = None, SolveStatus.FAILED, float("nan")
            message = f"step failed ({exc!r}); " + message

        if plan is None:
            plan, fallback = self._last_resort()
        t_solve = time.perf_counter()

        u = float(plan[0])
        if s.kind is ControllerKind.DITHERED and s.dither_amplitude > 0:
            if s.dither_kind == "prbs":
                u += s.dither_amplitude * (1.0 if self._dither_rng.random() < 0.5 else -1.0)
            else:
                u += s.dither_amplitude * float(self._dither_rng.standard_normal())
        u = self._clip(u)
        plan = np.array(plan, dtype=float)
        plan[0] = u

        # 4. the history
        self._u_hist.append(u)
        if len(self._u_hist) > s.window:
            del self._u_hist[0]
        self._u_prev = u
        self._mode = mode
        self._previous = ident if self.t > 0 else None
        self._plan = plan
        self.t += 1
        t_end = time.perf_counter()
        timings = {
            "identification": 1e3 * (t_ident - t_start),
            "qp": 1e3 * (t_qp - t_ident),
            "solve": 1e3 * (t_solve - t_ident),
            "total": 1e3 * (t_end - t_start),
        }
        return StepResult(
            u=u, plan=plan, status=status, fallback=fallback, mode=mode, identification=ident,
            objective=objective, lower_bound=lower_bound, rank=rank, n_draws=n_draws,
            missing=missing or ident.missing > 0, timings=timings, message=message.strip("; "),
        )

    # ------------------------------------------------------------------------------------
    def _reference(self, r_f) -> np.ndarray:
        """``r_f`` as ``T_f`` finite values (a scalar is held); a SettingsError otherwise."""
        T_f = self.settings.horizon
        try:
            r_vec = np.asarray(r_f, dtype=float)
        except (TypeError, ValueError):
            raise SettingsError(f"r_f: expected {T_f} finite reference values, got {r_f!r}") from None
        r_vec = np.broadcast_to(r_vec, (T_f,)) if r_vec.ndim == 0 else r_vec.reshape(-1)
        if r_vec.shape != (T_f,) or not np.all(np.isfinite(r_vec)):
            raise SettingsError(f"r_f: expected {T_f} finite reference values, got shape {r_vec.shape}")
        return r_vec

    @staticmethod
    def _measurement(y) -> tuple[float, str]:
        """``y`` as a float; NaN, with a note, for anything that is no real number (a missing sample)."""
        if y is None:
            return float("nan"), ""
        if isinstance(y, np.ndarray) and y.size == 1 and y.dtype.kind in "fiu":
            y = y.reshape(()).item()
        if not isinstance(y, numbers.Real) or isinstance(y, bool):
            return float("nan"), f"y: {type(y).__name__} is not a number, treated as a missing sample; "
        value = float(y)
        if abs(value) > Y_LIMIT and np.isfinite(value):
            return float("nan"), f"y: |y| = {abs(value):.3g} > {Y_LIMIT:g}, treated as a missing sample; "
        return value, ""

    def _result_ok(self, result: DiscriminationResult, prob: DiscriminationProblem) -> bool:
        """The checks of step 5: a finite, feasible point, a finite objective, a bound not above it."""
        if result.u is None or result.status not in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL,
                                                     SolveStatus.TIME_LIMIT):
            return False
        try:
            return bool(
                prob.is_feasible(result.u, _FEAS_TOL)
                and np.isfinite(result.objective)
                and (result.lower_bound is None
                     or result.lower_bound <= result.objective + 1e-7 * (1.0 + abs(result.objective)))
            )
        except Exception:  # noqa: BLE001 - a problem the solver wrote into, say
            return False

    # ------------------------------------------------------------------------------------
    def _solve_plain(self, tstep: TrackingStep, mats: TrackingMatrices, x_hat, r_vec):
        """The plain QP with soft output bounds: hard first, else least widening (SPEC)."""
        qp = self._call_qp(tstep)
        if qp.status is not QPStatus.INFEASIBLE or tstep.n_output_rows == 0:
            return qp, tstep, ""
        widen = least_output_widening(tstep)
        s = self.settings
        if widen is None:
            relaxed = tracking_step(mats, s.replace(y_min=None, y_max=None), x_hat, r_vec, self._u_prev)
            return self._call_qp(relaxed), relaxed, "output bounds dropped"
        widened = tracking_step(mats, s, x_hat, r_vec, self._u_prev, output_widen=widen)
        return self._call_qp(widened), widened, f"output bounds widened by {widen:.3g}"

    def _call_qp(self, tstep: TrackingStep) -> QPResult:
        """The QP solver's answer, checked: a finite point of the right shape or no point at all."""
        failed = QPResult(None, float("nan"), QPStatus.FAILED, 0, 0.0, -99)
        try:
            result = self._qp_fn(tstep)
        except _PASS_THROUGH:
            raise
        except BaseException:  # noqa: BLE001 - the loop must survive any solver
            return failed
        if not isinstance(result, QPResult):
            return failed
        status = result.status if isinstance(result.status, QPStatus) else QPStatus.FAILED
        u = _point(result.u, self.settings.horizon) if status is QPStatus.OPTIMAL else None
        if status is QPStatus.OPTIMAL and u is None:
            return failed
        iterations = result.iterations if isinstance(result.iterations, int) else 0
        exitflag = result.exitflag if isinstance(result.exitflag, int) else -99
        return QPResult(u, _number(result.objective), status, iterations, _number(result.solve_ms), exitflag)

    def _problem(self, tstep: TrackingStep, ident: Identification) -> DiscriminationProblem:
        s = self.settings
        disc = self.discriminator
        u_past = np.asarray(self._u_hist[-(s.window - 1):] if s.window > 1 else [], dtype=float)
        n = tstep.Q_J.shape[0]
        terms = separation = QuadraticTerms.unchecked(np.zeros((0, n, n)), np.zeros((0, n)), np.zeros(0))
        if s.kind is ControllerKind.DISCRIMINATING:
            terms = disc.terms(self.t, u_past, scale=self.rho_j)
        elif s.kind is ControllerKind.SOFT_ALL:
            # J + mu max(0, 1 - barV_D) = J - min(mu barV_D, mu) + mu: one more, constant term
            base = disc.terms(self.t, u_past, scale=self.soft_penalty)
            terms = QuadraticTerms.unchecked(
                np.concatenate([base.M, np.zeros((1, n, n))]),
                np.concatenate([base.m, np.zeros((1, n))]),
                np.concatenate([base.z, [self.soft_penalty]]),
            )
        elif s.kind is ControllerKind.HARD_NEXT:
            separation = disc.terms_next(self.t, u_past, scale=1.0)
        elif s.kind is ControllerKind.HARD_ALL:
            separation = disc.terms(self.t, u_past, scale=1.0)
        return DiscriminationProblem.unchecked(tstep.Q_J, tstep.q_J, terms, tstep.Q_c, tstep.q_c,
                                               separation)

    def _solve_nonconvex(self, tstep: TrackingStep, ident: Identification):
        s = self.settings
        try:
            prob = self._problem(tstep, ident)
        except Exception as exc:  # noqa: BLE001
            failed = DiscriminationResult(None, float("nan"), None, SolveStatus.FAILED, s.method.value,
                                          info={"error": repr(exc)})
            dummy = DiscriminationProblem(Q_J=tstep.Q_J, q_J=np.zeros_like(tstep.q_J))
            return failed, dummy
        try:
            result = self._solve_fn(
                prob, method=s.method.value, n_draws=s.n_draws, rng=self._rng,
                sdp_solver=s.sdp_solver, time_budget_ms=s.time_budget_ms,
            )
        except _PASS_THROUGH:
            raise
        except BaseException as exc:  # noqa: BLE001 - the loop must survive any solver
            result = DiscriminationResult(None, float("nan"), None, SolveStatus.FAILED, s.method.value,
                                          info={"error": repr(exc)})
        if not isinstance(result, DiscriminationResult):
            result = DiscriminationResult(None, float("nan"), None, SolveStatus.FAILED, s.method.value,
                                          info={"error": "solver returned no DiscriminationResult"})
        return self._checked(result, prob.n), prob

    @staticmethod
    def _checked(result: DiscriminationResult, n: int) -> DiscriminationResult:
        """A result whose fields have the documented types (garbage becomes None, NaN or FAILED).

        A point that is present but malformed (wrong shape, non-finite, not real) is replaced by
        an empty array, so that the caller still sees that the solver claimed a point.
        """
        u = _point(result.u, n)
        if u is None and result.u is not None:
            u = np.zeros(0)  # claimed, but unusable: fails the feasibility check
        lower_bound = None if result.lower_bound is None else _number(result.lower_bound)
        rank = result.rank if isinstance(result.rank, numbers.Integral) and not isinstance(
            result.rank, bool) else None
        n_draws = int(result.n_draws) if isinstance(result.n_draws, numbers.Integral) else 0
        return DiscriminationResult(
            u=u, objective=_number(result.objective), lower_bound=lower_bound,
            status=_solve_status(result.status), method=str(result.method), rank=rank, n_draws=n_draws,
            timings=result.timings if isinstance(result.timings, Mapping) else {},
            info=result.info if isinstance(result.info, Mapping) else {},
        )

    def _plan_ok(self, plan, tstep: TrackingStep) -> bool:
        plan = np.asarray(plan, dtype=float)
        if plan.shape != (self.settings.horizon,) or not np.all(np.isfinite(plan)):
            return False
        scale = 1.0 + max(abs(self.settings.u_min), abs(self.settings.u_max))
        if np.any(plan < tstep.u_lo - _FEAS_TOL * scale) or np.any(plan > tstep.u_hi + _FEAS_TOL * scale):
            return False
        if tstep.A.shape[0]:
            Au = tstep.A @ plan
            tol = _FEAS_TOL * (1.0 + np.abs(Au))
            if np.any(Au < tstep.lower - tol) or np.any(Au > tstep.upper + tol):
                return False
        return True

    def _last_resort(self) -> tuple[np.ndarray, Fallback]:
        """The shifted previous plan if it is still admissible, else hold the last input."""
        s = self.settings
        if self._plan is not None and self._plan.shape == (s.horizon,):
            shifted = np.concatenate([self._plan[1:], self._plan[-1:]])
            first = shifted[0]
            if (np.all(np.isfinite(shifted)) and s.u_min <= first <= s.u_max
                    and (s.du_max is None or abs(first - self._u_prev) <= s.du_max)):
                return shifted, Fallback.SHIFTED_PLAN
        return np.full(s.horizon, self._clip(self._u_prev)), Fallback.HOLD_LAST

    def _clip(self, u: float) -> float:
        s = self.settings
        if not np.isfinite(u):
            u = self._u_prev
        if s.du_max is not None:
            u = min(max(u, self._u_prev - s.du_max), self._u_prev + s.du_max)
        return float(min(max(u, s.u_min), s.u_max))
