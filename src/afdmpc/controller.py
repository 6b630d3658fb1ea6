"""The per-step loop: identification, problem data, solve, and a fallback chain that never fails.

One call of :meth:`Controller.step` at sample ``t``, read top to bottom:

1. the deadline: the step's start plus ``time_budget_ms`` (none without a budget); the
   nonconvex solve gets an earlier one, by the time the step has been seen to need after a solve
   stopped by its deadline (:data:`TAIL_RESERVE_SHARE` and the constants after it), so that the
   step itself ends by its deadline;
2. record the output measured since the last step, ``y(t-1)`` (anything that is no real number
   of sensible size is a missing sample), and update the diagnosis with it
   (:class:`~afdmpc.diagnosis.Diagnoser`: the fit of the previous step against the sample it did
   not see; a missing sample or a stale fit brings no evidence);
3. fit every mode to the window ``u(t-L)..u(t-1)``, ``y(t-L)..y(t-1)`` (eqs. 2-3) and select the
   mode (the prior at ``t = 0``);
4. the plain tracking QP (4)-(7) for the selected model under the soft output-bound rule
   (:func:`~afdmpc.problems.soft_output_steps`): the plain controller's answer, and everyone's
   first fallback;
5. for the discriminating controllers, the problem (11), (12) or (13) of the step
   (:func:`~afdmpc.problems.discrimination_problem`), solved by relaxation and randomisation
   (Section 4), optionally refined, before the deadline; with ``rho_j = "auto"`` the weight of
   (13) is scheduled from the diagnosis (:mod:`afdmpc.excitation`), and a weight of zero takes
   the plain QP's answer, which is then (13)'s, without solving the relaxation;
6. the fallback chain: the requested method's plan, the plain QP's, the shifted previous plan,
   the last input held; the first that passes the one admissibility check (a finite plan whose
   first input meets the hard bounds (6)-(7)) is taken;
7. shape the input (the dither of the dithered baseline, the clip to the hard bounds) and record.

A solver's answer is checked once, where it leaves the solver
(:func:`~afdmpc.solvers.problem.verified_result`, :func:`~afdmpc.solvers.qp.verified_qp_result`):
an injected solver (``solve_fn``, ``qp_fn``) may return anything.  The input returned is always
finite and inside the hard input and rate bounds.  ``status`` is the
:class:`~afdmpc.solvers.problem.SolveStatus` of the requested method (``time_limit`` when the
deadline cut its solve) and ``fallback`` says which link of the chain produced the input.

With ``m`` inputs and ``p`` outputs (a bank of MIMO models) the same step runs in block form: the
measurement is a ``p``-vector (an entry that is no real number is a missing entry), the
reference ``r_f`` is ``(T_f, p)`` (or a ``p``-vector, or a number, held over the horizon), the
plan has ``m T_f`` entries (by time, then input), the input is an ``m``-vector clipped per input,
and the histories hold rows (``u_past`` is ``(k, m)``).  A SISO bank keeps the float forms.
"""

from __future__ import annotations

import enum
import functools
import gc
import math
import numbers
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np

from .diagnosis import Diagnoser, Diagnosis
from .discrimination import Discriminator, check_discrimination_size
from .errors import AfdmpcError, SettingsError, SolverUnavailableError
from .excitation import ExcitationScheduler, pair_plausibility
from .identification import Identification, Identifier
from .models import LTIModel, ModelBank
from .problems import TrackingMatrices, TrackingStep, discrimination_problem, soft_output_steps, tracking_matrices
from .settings import (
    RHO_J_AUTO,
    ControllerKind,
    ControllerSettings,
    DitherKind,
    OutputBounds,
    SolveMethod,
    SolverSettings,
    VDForm,
    check_draws,
)
from .solvers.discrimination_solver import (
    OPTIMALITY_GAP,
    WorkingSetMemory,
    solve_discrimination,
    time_fallback,
    warm_up,
)
from .solvers.problem import (
    DiscriminationProblem,
    DiscriminationResult,
    FieldMapping,
    SolverInfo,
    SolveStatus,
    verified_result,
)
from .solvers.qp import QPResult, QPStatus, TrackingQPSolver, solve_tracking_qp, verified_qp_result

__all__ = ["Fallback", "StepResult", "StepTimings", "DiscriminationSolver", "TrackingQPSolver", "Controller"]

_FEAS_TOL = 1e-7
#: Exceptions the loop lets through: everything else a solver (or a step's numerics) raises is
#: caught, including what is no ``Exception`` (a Rust panic inside Clarabel is a
#: ``pyo3_runtime.PanicException``, a ``BaseException``).
_PASS_THROUGH = (KeyboardInterrupt, SystemExit, GeneratorExit)
#: A measurement beyond this is no measurement but a glitch: it is treated as a missing sample,
#: since the fit (2) of a window holding it overflows (its square exceeds the float range near
#: 1.3e154) and would leave the identification without a model for T_b steps.
Y_LIMIT = 1e100
#: Under a budget, the nonconvex solve's deadline is the step's minus a reserve for what the step
#: does after the solve stops (the relaxation's certificate, the checks, the fallback chain): at
#: first this share of the budget, then the envelope of the times seen (the largest since, each
#: older one shrunk by :data:`TAIL_RESERVE_DECAY` per step, with the margin
#: :data:`TAIL_RESERVE_MARGIN`), at most :data:`TAIL_RESERVE_MAX_SHARE` of the budget.
TAIL_RESERVE_SHARE = 0.1
#: Per budgeted step, the reserve shrinks by this factor towards the times seen since.
TAIL_RESERVE_DECAY = 0.998
#: A time seen sets the reserve to this multiple of itself (the same tail varies by a tenth or
#: two from step to step: without a margin the decayed reserve is overrun by that much).
TAIL_RESERVE_MARGIN = 1.25
#: The reserve never takes more than this share of the budget from the solve.
TAIL_RESERVE_MAX_SHARE = 0.5
#: The warm start's polish is tried first (``solve_discrimination(..., polish_first=True)``) while
#: the exponential average (weight ``POLISH_ODDS_WEIGHT``) of how often it certified the step is
#: at least ``POLISH_ODDS_MIN``: a failed polish costs about half of what a successful one saves
#: (on the example; more on larger problems).  Skipped steps raise the average by
#: ``POLISH_ODDS_RECOVERY``, so after a run of failures it is tried again every dozen steps or so.
POLISH_ODDS_MIN = 0.35
POLISH_ODDS_WEIGHT = 0.2
POLISH_ODDS_RECOVERY = 0.01


class Fallback(enum.StrEnum):
    """Which link of the fallback chain produced the input."""

    NONE = "none"  # the requested method
    PLAIN_QP = "plain_qp"  # the plain tracking QP (4)
    SHIFTED_PLAN = "shifted_plan"  # the previous step's plan, shifted by one sample
    HOLD_LAST = "hold_last"  # the last input, clipped to the bounds


class DiscriminationSolver(Protocol):
    """What the controller calls to solve (11)-(13) (:func:`solve_discrimination`)."""

    def __call__(self, problem: DiscriminationProblem, /, *, settings: SolverSettings,
                 rng: np.random.Generator, deadline: float | None) -> DiscriminationResult: ...


@dataclass(frozen=True)
class StepTimings(FieldMapping):
    """Wall times of one step in ms: the fit, the plain QP, everything solved, the whole step."""

    identification: float
    qp: float
    solve: float
    total: float


@dataclass(frozen=True, eq=False)
class StepResult:
    """What one control step did.  Timings in ms.

    ``diagnosis`` is the :class:`~afdmpc.diagnosis.Diagnosis` after the sample this step received
    (its ``probabilities`` and ``declared`` mode; None when the bank admits no diagnosis);
    ``rho_j`` the weight of (13) the step used (NaN for the controllers without (13)).
    ``u`` is a float for a single-input bank, an ndarray ``(m,)`` otherwise; ``plan`` has
    ``m T_f`` entries (by time, then input).  ``problem`` is the step's nonconvex problem (11),
    (12) or (13) and ``discrimination`` the solver's own result for it (its point, bound,
    timings and information, before the fallback chain); both None when the step solved none
    (the plain and dithered controllers, ``rho_j = "auto"`` at weight zero).
    """

    u: Any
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
    timings: StepTimings
    message: str = ""
    diagnosis: Diagnosis | None = None
    rho_j: float = float("nan")
    problem: DiscriminationProblem | None = None
    discrimination: DiscriminationResult | None = None


@dataclass(frozen=True, eq=False)
class _Candidate:
    """One link of the fallback chain: a plan (None: this link has none) and what it reports."""

    plan: np.ndarray | None
    fallback: Fallback
    status: SolveStatus = SolveStatus.FAILED
    objective: float = float("nan")
    lower_bound: float = float("nan")
    note: str = ""


_WARMED: set[tuple[str, str]] = set()


def _failed(exc: BaseException | str, method: str) -> DiscriminationResult:
    return DiscriminationResult(None, float("nan"), None, SolveStatus.FAILED, method,
                                info=SolverInfo(error=exc if isinstance(exc, str) else repr(exc)))


class Controller:
    """The output-feedback MPC of Sections 2-4 for a bank of modes.

    Parameters
    ----------
    bank
        The modes (finite models or vicinities of a family), a :class:`~afdmpc.models.ModelBank`.
    settings
        :class:`~afdmpc.settings.ControllerSettings`.
    x_hat_prior
        State estimate at ``t = 0`` (default zero).
    solve_fn, qp_fn
        The nonconvex and QP solvers (:class:`DiscriminationSolver`, :class:`TrackingQPSolver`;
        defaults: :func:`solve_discrimination`, :func:`solve_tracking_qp`); replaceable, e.g. to
        test the fallback chain.  Their answers are checked once, where they leave the solver.

    Raises
    ------
    SettingsError
        For a bank that is no ModelBank, settings that do not fit it, or a malformed prior.
    SolverUnavailableError
        For ``method="global"`` without pyscipopt (field ``method``).
    """

    def __init__(
        self,
        bank: ModelBank,
        settings: ControllerSettings | None = None,
        *,
        x_hat_prior: np.ndarray | None = None,
        solve_fn: DiscriminationSolver | None = None,
        qp_fn: TrackingQPSolver | None = None,
    ) -> None:
        settings = ControllerSettings() if settings is None else settings
        if not isinstance(bank, ModelBank):
            raise SettingsError(f"expected a ModelBank (ModelBank.from_models([...])), got {type(bank).__name__}",
                                field="bank")
        if not isinstance(settings, ControllerSettings):
            raise SettingsError(f"expected a ControllerSettings, got {type(settings).__name__}", field="settings")
        if settings.prior_mode >= bank.N:
            raise SettingsError(f"{settings.prior_mode} is not a mode of a bank of {bank.N} modes",
                                field="prior_mode")
        if settings.kind.is_nonconvex and bank.N < 2:
            raise SettingsError(f"the {settings.kind.value!r} controller needs at least two modes", field="kind")
        m, p = bank.models[0].n_inputs, bank.models[0].n_outputs
        sizes = {(model.n_inputs, model.n_outputs) for model in bank.models}
        if len(sizes) > 1:
            raise SettingsError(f"every mode needs the same numbers of inputs and outputs, got {sorted(sizes)}",
                                field="bank")
        settings.check_channels(m, p)
        if settings.kind.is_nonconvex:  # before anything is allocated
            check_draws(settings.n_draws, settings.horizon * m)
            check_discrimination_size(bank.N, settings.window, settings.horizon, settings.vd_form, n_inputs=m)
        if settings.kind.is_nonconvex and settings.method is SolveMethod.GLOBAL and solve_fn is None:
            from .solvers.global_ import _import_scip

            try:
                _import_scip()
            except SolverUnavailableError as exc:
                raise SolverUnavailableError(exc.detail, field="method") from None
        self.bank = bank
        self.settings = settings
        self.n_inputs, self.n_outputs = m, p
        self._siso = (m, p) == (1, 1)
        self._u_min, self._u_max = settings.channels("u_min", m), settings.channels("u_max", m)
        self._du_max = settings.channels("du_max", m)
        # what the admissibility check and the clip compare with, fixed per controller: the
        # bounds widened by the tolerance, and for a single input the bounds as floats
        tol_vector = _FEAS_TOL * (1.0 + np.maximum(np.abs(self._u_min), np.abs(self._u_max)))
        self._admit_lo, self._admit_hi = self._u_min - tol_vector, self._u_max + tol_vector
        self._admit_rate = None if self._du_max is None else self._du_max + tol_vector
        self._scalar = (float(self._u_min[0]), float(self._u_max[0]),
                        None if self._du_max is None else float(self._du_max[0]))
        self._scalar_tol = _FEAS_TOL * (1.0 + max(abs(self._scalar[0]), abs(self._scalar[1])))
        self.identifier = Identifier(bank, settings.identification)
        self._tracking: list[TrackingMatrices] = [tracking_matrices(m, settings) for m in bank.models]
        # a family's mode: its last fitted model and that model's matrices (rebuilt when the fit moves)
        self._fitted_tracking: dict[int, tuple[LTIModel, TrackingMatrices]] = {}
        self.discriminator: Discriminator | None = None
        self.rho_j = float("nan")
        self.excitation: ExcitationScheduler | None = None
        if settings.kind.is_nonconvex:
            self.discriminator = Discriminator(
                bank.models, settings.window, settings.horizon, settings.rho_x,
                delta=settings.delta, form=settings.vd_form, weights=settings.weights,
            )
            try:
                default = _default_rho_j(self.discriminator)
            except OverflowError:  # gains beyond a float's square root
                default = math.inf
            needs_default = settings.rho_j is None or (settings.rho_j == RHO_J_AUTO and settings.rho_j_max is None)
            if needs_default and not math.isfinite(default):
                raise SettingsError("the default weight overflows (the models' gains are too large for a float); "
                                    "give rho_j", field="rho_j")
            if settings.rho_j == RHO_J_AUTO:
                # rho_j is the weight at full ambiguity; the step's weight is scheduled
                self.rho_j = default if settings.rho_j_max is None else float(settings.rho_j_max)
                if settings.kind is ControllerKind.DISCRIMINATING:
                    self.excitation = ExcitationScheduler(self.rho_j, settings.excitation_budget,
                                                          floor=settings.excitation_floor)
            else:
                self.rho_j = default if settings.rho_j is None else float(settings.rho_j)
        self.soft_penalty = settings.soft_penalty if settings.soft_penalty is not None else self.rho_j
        self.diagnoser: Diagnoser | None = None
        try:
            self.diagnoser = Diagnoser(bank, settings.diagnosis, window=settings.window)
        except SettingsError as exc:
            raise exc.under("diagnosis") from None
        except AfdmpcError:
            self.diagnoser = None  # a bank the diagnosis cannot model: the loop runs without it
        self._x_hat_prior = self._prior(x_hat_prior)
        self._solver_settings = settings.solver
        self._budget_s = None if settings.time_budget_ms is None else 1e-3 * settings.time_budget_ms
        self._reserve_s = 0.0 if self._budget_s is None else TAIL_RESERVE_SHARE * self._budget_s
        # the default solver verifies its own answers (verified_result); an injected one is
        # checked here, at its boundary, with the same function
        # the built-in solver remembers the rows its constraint generation needed at the last
        # relaxation of the same shape (one memory per controller: runs stay reproducible)
        self._sdp_memory = WorkingSetMemory()
        self._solve: DiscriminationSolver = (functools.partial(solve_discrimination, memory=self._sdp_memory)
                                             if solve_fn is None else _Checked(solve_fn))
        self._qp: TrackingQPSolver = solve_tracking_qp if qp_fn is None else qp_fn
        # the built-in solver starts each step from the last plan shifted (an injected one keeps
        # the DiscriminationSolver signature)
        self._warm_starts = solve_fn is None and settings.warm_start and settings.method is SolveMethod.REFINED
        self.reset()
        if settings.kind.is_nonconvex and solve_fn is None:
            self._warm_up()

    def _prior(self, x_hat_prior: object) -> np.ndarray | None:
        if x_hat_prior is None:
            return None
        n = self.bank.models[self.settings.prior_mode].n_states
        try:
            raw = np.asarray(x_hat_prior)
            ok = raw.dtype.kind in "biuf"
            prior = raw.astype(float).reshape(-1) if ok else np.zeros(0)
        except (TypeError, ValueError, OverflowError):
            prior = np.zeros(0)
        if prior.shape != (n,) or not np.all(np.isfinite(prior)):
            raise SettingsError(f"expected {n} finite numbers, got {x_hat_prior!r}", field="x_hat_prior")
        return prior

    # ------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the history: the next step is ``t = 0``."""
        s = self.settings
        self.t = 0
        self._u_hist: list[Any] = []  # floats (SISO) or m-vectors
        self._y_hist: list[Any] = []  # floats (SISO) or p-vectors
        u_prev = s.channels("u_prev", self.n_inputs)
        self._u_prev: Any = float(u_prev[0]) if self._siso else u_prev
        self._mode = s.prior_mode
        self._previous: Identification | None = None
        self._fit: Identification | None = None  # the last step's fit, for the diagnosis
        self._fit_stale = False
        self._problem: DiscriminationProblem | None = None
        self._plan: np.ndarray | None = None
        self._last_tight = True  # whether the last solve was optimal to its certified bound (see _nonconvex)
        self._last_gap = 0.0  # its certified relative gap (0 when it had none)
        self._polish_odds = 1.0  # how often the warm start's polish alone certified it (see _record_polish)
        self._sdp_memory.clear()
        if self.diagnoser is not None:
            self.diagnoser.reset()
        if self.excitation is not None:
            self.excitation.reset()
        seeds = np.random.SeedSequence(s.seed).spawn(2)
        self._rng = np.random.default_rng(seeds[0])
        self._dither_rng = np.random.default_rng(seeds[1])

    def _warm_up(self) -> None:
        """Run the solver path once per process, so that no control step pays for compiling
        (or loading from the on-disk cache) the kernels it dispatches to.  SCIP (``"global"``)
        compiles nothing: its warm-up would only spend SCIP's time limit twice."""
        s = self.settings
        key = (s.kind.value, s.sdp_solver.value)
        if key in _WARMED or s.method is SolveMethod.GLOBAL:
            return
        warm_up(s.sdp_solver.value)
        budget, self._budget_s = self._budget_s, None  # the warm-up must reach every kernel
        try:
            for k in range(2):
                self.step(None if k == 0 else (0.0 if self.n_outputs == 1 else np.zeros(self.n_outputs)), 0.0)
            if self._problem is not None:  # how long a fallback solve of the relaxation takes here
                time_fallback(self._problem, self._solver_settings)
        finally:
            self._budget_s = budget
        self.reset()
        _WARMED.add(key)
        # Everything imported and warmed so far (some 150,000 objects: numba's, scipy's, ours) goes
        # to the permanent generation of the garbage collector: a full collection scans what was
        # allocated since, not the whole process (about 40 ms on the benchmark machine, where a
        # step takes 1-6 ms), and so cannot land a pause of that size in a step.
        gc.collect()
        gc.freeze()

    @property
    def u_prev(self) -> Any:
        """``u(t-1)``: a float for a single input, an ndarray ``(m,)`` otherwise."""
        return self._u_prev.copy() if isinstance(self._u_prev, np.ndarray) else self._u_prev

    # ------------------------------------------------------------------------------------
    def step(self, y: object, r_f: object) -> StepResult:
        """Compute ``u(t)``: record ``y(t-1)``, identify (2)-(3), build and solve the step's
        problems ((4)-(7), then (11)-(13)), walk the fallback chain, shape the input.

        Never raises but for a malformed ``r_f`` (:class:`SettingsError` naming ``r_f``, before
        any state changes): whatever the measurement, the identification or the solvers do, the
        input returned is finite and inside the hard input and rate bounds.

        Parameters
        ----------
        y
            The output measured since the previous step, ``y(t-1)`` (ignored at ``t = 0``);
            None, NaN, +-inf, a value beyond ``Y_LIMIT`` in magnitude or anything that is not a
            real number is a missing sample (``missing`` is then True; the message says why
            when it is not None or non-finite).  With ``p`` outputs a ``p``-vector, each entry
            a sample of its own (a missing entry drops its own row of the fit).
        r_f
            The reference ``r(t) .. r(t+T_f-1)`` (a real scalar is held over the horizon); with
            ``p`` outputs an array ``(T_f, p)``, a ``p``-vector or a scalar (held).

        Returns
        -------
        StepResult
            The input ``u(t)`` (a float, or an ``m``-vector) and its plan, the requested method's
            status, the fallback link used, the fit and the diagnosis, the certified bound and
            the objective, the weight of (13) used, and the step's timings.
        """
        s = self.settings
        t_start = time.perf_counter()
        # the solve's deadline: the step's, less the reserve for what follows the solve
        deadline = None if self._budget_s is None else t_start + self._budget_s - self._reserve_s
        r_vec = self._reference(r_f)  # first: a bad one raises before the history changes
        missing, notes = self._record(y)
        diagnosis = self._diagnose(notes)
        ident = self._identify(notes)
        t_ident = t_qp = time.perf_counter()
        chain: list[_Candidate] = []
        result: DiscriminationResult | None = None
        rho_j = self._weight(diagnosis)
        try:
            plain, polytope, hard = self._plain(ident, r_vec, notes)
            t_qp = time.perf_counter()
            if s.kind.is_nonconvex and self.excitation is not None and rho_j == 0.0:
                # (13) with rho_J = 0 is the plain QP over the same polytope: its answer is (13)'s
                chain.append(replace(plain, fallback=Fallback.NONE))
            elif s.kind.is_nonconvex:
                result = self._nonconvex(hard if s.output_bounds is OutputBounds.HARD else polytope,
                                         deadline, rho_j, diagnosis)
                chain.append(self._no_worse_than_plain(self._from_result(result), plain))
            chain.append(plain)
        except _PASS_THROUGH:
            raise
        except BaseException as exc:  # noqa: BLE001 - whatever went wrong, an input is still due
            chain = [_Candidate(None, Fallback.NONE, note=f"step failed ({exc!r})")]
        chosen = self._choose(chain)
        t_solve = time.perf_counter()
        notes[:0] = [c.note for c in chain[: chain.index(chosen) + 1] if c.note]
        self._record_premium(rho_j, chosen, chain, polytope if result is not None else None)
        u, plan = self._shape_input(chosen.plan)
        step = self._finish_step(u, plan, ident, chain[0], chosen, result, missing, notes,
                                 (t_start, t_ident, t_qp, t_solve), diagnosis, rho_j)
        if deadline is not None and self._budget_s is not None:
            self._learn_reserve(time.perf_counter() - deadline, self._budget_s)
        return step

    def _learn_reserve(self, tail: float, budget: float) -> None:
        """Update the reserve by the time this step took past its solve's deadline (``tail``, s)."""
        reserve = max(TAIL_RESERVE_DECAY * self._reserve_s, TAIL_RESERVE_MARGIN * tail)
        self._reserve_s = min(reserve, TAIL_RESERVE_MAX_SHARE * budget)

    # -- the parts of a step, in their order -------------------------------------------------
    def _reference(self, r_f: object) -> np.ndarray:
        """``r_f`` as ``T_f`` finite reals (a real scalar is held); a SettingsError otherwise."""
        if not self._siso:
            return self._block_reference(r_f)
        T_f = self.settings.horizon
        if type(r_f) is np.ndarray and r_f.dtype == np.float64 and r_f.shape == (T_f,):  # the usual form
            if not np.isfinite(r_f).all():
                raise SettingsError(f"expected {T_f} finite real reference values, got {_brief(r_f)}", field="r_f")
            return r_f.copy()
        if isinstance(r_f, int) and not isinstance(r_f, bool):  # beyond int64, numpy would make it an object
            try:
                r_f = float(r_f)
            except OverflowError:
                pass  # beyond a float: refused below
        try:
            raw = np.asarray(r_f)
            kind_ok = raw.dtype.kind in "iuf"  # no strings, booleans, objects, complex
            with np.errstate(over="ignore"):  # a float128 beyond a float becomes inf: refused below
                r_vec = raw.astype(float) if kind_ok else np.zeros(0)
        except (TypeError, ValueError, OverflowError):
            r_vec = np.zeros(0)
        r_vec = np.broadcast_to(r_vec, (T_f,)) if r_vec.ndim == 0 else r_vec.reshape(-1)
        if r_vec.shape != (T_f,) or not np.isfinite(r_vec).all():
            raise SettingsError(f"expected {T_f} finite real reference values, got {_brief(r_f)}", field="r_f")
        return r_vec

    def _block_reference(self, r_f: object) -> np.ndarray:
        """``r_f`` with ``p`` outputs: ``(T_f, p)``, a ``p``-vector or a scalar held; stacked ``(T_f p,)``."""
        T_f, p = self.settings.horizon, self.n_outputs
        if type(r_f) is np.ndarray and r_f.dtype == np.float64 and r_f.shape == (T_f, p) \
                and np.isfinite(r_f).all():  # the usual form
            return r_f.flatten()
        try:
            raw = np.asarray(r_f)
            r_arr = raw.astype(float) if raw.dtype.kind in "iuf" else np.zeros((0, 0))
        except (TypeError, ValueError, OverflowError):
            r_arr = np.zeros((0, 0))
        if r_arr.ndim == 0 or r_arr.shape == (p,):
            r_arr = np.broadcast_to(r_arr, (T_f, p))
        if r_arr.shape != (T_f, p) or not np.isfinite(r_arr).all():
            raise SettingsError(f"expected finite real reference values of shape ({T_f}, {p}) (T_f samples of"
                                f" {p} outputs), a {p}-vector or a number, got {_brief(r_f)}", field="r_f")
        return np.array(r_arr, dtype=float).reshape(-1)

    def _record(self, y: object) -> tuple[bool, list[str]]:
        """Store ``y(t-1)`` (NaN for a missing sample); whether it is missing, and why."""
        if self.t == 0:
            return False, []
        if not self._siso:
            row, notes = _block_measurement(y, self.n_outputs)
            self._y_hist.append(row)
            if len(self._y_hist) > self.settings.window:
                del self._y_hist[0]
            return not bool(np.all(np.isfinite(row))), notes
        value, note = _measurement(y)
        self._y_hist.append(value)
        if len(self._y_hist) > self.settings.window:
            del self._y_hist[0]
        return not math.isfinite(value), [note] if note else []

    def _diagnose(self, notes: list[str]) -> Diagnosis | None:
        """The diagnosis after ``y(t-1)``: the last step's fit against the sample it did not see.

        A missing sample, or a fit that was the one before it kept after a failure (stale),
        brings no evidence.  Never raises: on any failure the diagnosis stands as it was.
        """
        dg = self.diagnoser
        if dg is None:
            return None
        try:
            if self.t == 0 or self._fit is None:
                return dg.current()
            y_new = None if self._fit_stale else self._y_hist[-1]
            return dg.update(self._fit, y_new, self._u_prev)
        except _PASS_THROUGH:
            raise
        except BaseException as exc:  # noqa: BLE001 - the diagnosis must not stop the loop
            notes.append(f"diagnosis failed ({exc!r}); it stands as it was")
            try:
                return dg.current()
            except _PASS_THROUGH:
                raise
            except BaseException:  # noqa: BLE001
                return None

    def _weight(self, diagnosis: Diagnosis | None) -> float:
        """The weight of (13) of this step: fixed, or scheduled from the diagnosis (``"auto"``)."""
        if self.excitation is None:
            return self.rho_j
        try:
            return self.excitation.weight(diagnosis)
        except _PASS_THROUGH:
            raise
        except BaseException:  # noqa: BLE001 - a schedule that fails excites fully
            return self.rho_j

    def _record_premium(self, rho_j: float, chosen: _Candidate, chain: list[_Candidate],
                        polytope: TrackingStep | None) -> None:
        """``J(u_applied) - J(u_plain)`` of a step that excited (``"auto"``), for the budget."""
        if self.excitation is None or polytope is None or chosen.fallback is not Fallback.NONE or rho_j <= 0:
            return
        plain = next((c for c in chain if c.fallback is Fallback.PLAIN_QP), None)
        if plain is None or plain.plan is None or chosen.plan is None:
            return
        try:
            Q, q = polytope.Q_J, polytope.q_J

            def cost(u: np.ndarray) -> float:
                return float(u @ Q @ u + 2.0 * q @ u)

            j_plain = cost(plain.plan)
            self.excitation.record(rho_j, cost(chosen.plan) - j_plain)
        except (ValueError, FloatingPointError, TypeError):
            return

    def _identify(self, notes: list[str]) -> Identification:
        """The fit (2)-(3) of every mode; on a numerical failure, the last good fit."""
        self._fit_stale = False
        try:
            if self.t == 0:
                return self.identifier.prior(self._mode, self._x_hat_prior)
            return self.identifier.fit(np.asarray(self._u_hist), np.asarray(self._y_hist),
                                       self._mode, self._previous)
        except _PASS_THROUGH:
            raise
        except BaseException as exc:  # noqa: BLE001 - the loop must survive its own numerics too
            notes.insert(0, f"identification failed ({exc!r}); the previous fit is kept")
            self._fit_stale = True
            return self._previous if self._previous is not None else self.identifier.prior(self._mode)

    def _plain(self, ident: Identification, r_vec: np.ndarray,
               notes: list[str]) -> tuple[_Candidate, TrackingStep, TrackingStep]:
        """The plain tracking QP (4)-(7) under the soft output-bound rule: the plain controller's
        answer and everyone's first fallback.  Also the polytope it solved, and the hard one."""
        mode = ident.mode
        model = ident.models[mode]
        if self.bank.modes[mode].family is not None and model is not self.bank.models[mode]:
            mats = self._fitted_matrices(mode, model)
        else:
            mats = self._tracking[mode]
        x_hat = ident.x_hat if np.isfinite(ident.x_hat).all() else np.zeros(mats.F.shape[1])
        steps: Iterator[tuple[TrackingStep, str]] = soft_output_steps(mats, self.settings, x_hat, r_vec,
                                                                      self._u_prev)
        hard, _ = next(steps)
        step, qp = hard, self._call_qp(hard)
        if qp.status is QPStatus.INFEASIBLE:  # only then is the widening LP solved (the generator is lazy)
            for step, note in steps:  # the hard bounds were infeasible: widen them (or drop them)
                qp = self._call_qp(step)
                notes.append(note)
                if qp.status is not QPStatus.INFEASIBLE:
                    break
        fallback = Fallback.PLAIN_QP if self.settings.kind.is_nonconvex else Fallback.NONE
        plain = _Candidate(qp.u, fallback, qp.status.solve_status, qp.objective)
        return plain, step, hard

    def _fitted_matrices(self, mode: int, model: LTIModel) -> TrackingMatrices:
        """The tracking matrices of a family's fitted model: built when the fit gives a new model,
        kept while it gives the same one (models are immutable)."""
        last = self._fitted_tracking.get(mode)
        if last is not None and last[0] is model:
            return last[1]
        mats = tracking_matrices(model, self.settings, bounds_from=self._tracking[mode])
        self._fitted_tracking[mode] = (model, mats)
        return mats

    def _call_qp(self, step: TrackingStep) -> QPResult:
        try:
            return verified_qp_result(self._qp(step), step)
        except _PASS_THROUGH:
            raise
        except BaseException:  # noqa: BLE001 - the loop must survive any solver
            return verified_qp_result(None, step)

    def _nonconvex(self, polytope: TrackingStep, deadline: float | None, rho_j: float,
                   diagnosis: Diagnosis | None) -> DiscriminationResult:
        """Problem (11), (12) or (13) of this step with the weight ``rho_j``, solved before ``deadline``."""
        s = self.settings
        assert self.discriminator is not None  # built for every nonconvex kind
        u_past = np.asarray(self._u_hist[-(s.window - 1):] if s.window > 1 else [], dtype=float)
        if not self._siso:
            u_past = u_past.reshape(-1, self.n_inputs)
        weights = None
        if self.excitation is not None and diagnosis is not None and s.vd_form is VDForm.MIN:
            weights = pair_plausibility(diagnosis)  # "auto": each pair by how plausible its confusion is
        problem = discrimination_problem(s.kind, polytope, self.discriminator, self.t, u_past, rho_j,
                                         self.soft_penalty, weights)
        self._problem = problem
        if deadline is not None and time.perf_counter() >= deadline:
            return DiscriminationResult(None, float("nan"), None, SolveStatus.TIME_LIMIT, s.method.value,
                                        info=SolverInfo(deadline_hit="before the nonconvex solve"))
        try:
            if self._warm_starts:
                # after a step left with an open gap the next one nearly always is too, and with about
                # that gap: the relaxation then needs no more accuracy than a share of it, and the
                # shifted plan is a start of the refinement instead of a candidate for a certificate
                start = self._shifted_plan()
                expected = None if self._last_tight else self._last_gap
                polish = self._polish_odds >= POLISH_ODDS_MIN
                result = self._solve(problem, settings=self._solver_settings, rng=self._rng, deadline=deadline,
                                     warm_start=start, expected_gap=expected,  # type: ignore[call-arg]
                                     polish_first=polish)
                self._record_polish(polish, result)
                self._last_tight = _tight(result)
                gap = result.relative_gap
                self._last_gap = gap if gap is not None and 0.0 < gap < math.inf else 0.0
                return result
            return self._solve(problem, settings=self._solver_settings, rng=self._rng, deadline=deadline)
        except _PASS_THROUGH:
            raise
        except BaseException as exc:  # noqa: BLE001 - the loop must survive any solver
            return _failed(exc, s.method.value)

    def _record_polish(self, tried: bool, result: DiscriminationResult) -> None:
        """Follow how often the warm start's polish alone certifies it: an exponential average of
        its outcomes where it was tried; where it was not, the odds recover slowly, so that it is
        tried again now and then (the loop may have moved to where it pays)."""
        outcome = getattr(result.info, "warm_start_polish", None)
        if outcome is not None:
            self._polish_odds += POLISH_ODDS_WEIGHT * (float(outcome == "certified") - self._polish_odds)
        elif not tried:
            self._polish_odds = min(1.0, self._polish_odds + POLISH_ODDS_RECOVERY)

    def _no_worse_than_plain(self, candidate: _Candidate, plain: _Candidate) -> _Candidate:
        """``"auto"``: the plain QP's plan when it scores better in (13) than the solver's point.

        The plain plan is feasible for (13) (the same polytope); with a small weight a randomised
        point can be worse than it, and its tracking premium would then buy nothing.
        """
        problem = getattr(self, "_problem", None)
        if self.excitation is None or problem is None or plain.plan is None or candidate.plan is None:
            return candidate
        try:
            ours = float(problem.objective(candidate.plan))
            theirs = float(problem.objective(plain.plan))
        except (ValueError, FloatingPointError, TypeError):
            return candidate
        if math.isfinite(theirs) and theirs < ours - 1e-12 * (1.0 + abs(ours)):
            return replace(plain, fallback=Fallback.NONE, status=candidate.status, objective=theirs)
        return candidate

    def _from_result(self, result: DiscriminationResult) -> _Candidate:
        """The nonconvex solve as the chain's first link (its status is the step's)."""
        lower_bound = float("nan") if result.lower_bound is None else result.lower_bound
        usable = result.status in (SolveStatus.OPTIMAL, SolveStatus.SUBOPTIMAL, SolveStatus.TIME_LIMIT)
        if result.u is not None and usable:
            return _Candidate(result.u, Fallback.NONE, result.status, result.objective, lower_bound)
        return _Candidate(None, Fallback.NONE, result.status,
                          note=f"{self.settings.kind.value}: {result.status.value}")

    def _choose(self, chain: list[_Candidate]) -> _Candidate:
        """The first admissible link of ``chain``; the last resorts are appended to it (and
        built) only when no earlier link is admissible."""
        for candidate in chain:
            if self._admissible(candidate.plan):
                return candidate
        resorts = self._last_resorts()
        chain += resorts
        return next(c for c in resorts if self._admissible(c.plan))

    def _shifted_plan(self) -> np.ndarray | None:
        """The last step's plan shifted by one sample (its last input held), None before the first."""
        T_f, m = self.settings.horizon, self.n_inputs
        if self._plan is not None and self._plan.shape == (T_f * m,):
            return np.concatenate([self._plan[m:], self._plan[-m:]])
        return None

    def _last_resorts(self) -> list[_Candidate]:
        """The shifted previous plan, then the last input held (always admissible once clipped)."""
        shifted = self._shifted_plan()
        T_f = self.settings.horizon
        held = (np.full(T_f, self._clip(self._u_prev)) if self._siso
                else np.tile(self._clip_vector(self._u_prev), T_f))
        return [_Candidate(shifted, Fallback.SHIFTED_PLAN), _Candidate(held, Fallback.HOLD_LAST)]

    def _admissible(self, plan: np.ndarray | None) -> bool:
        """The one check of every link: a finite plan of ``T_f`` inputs whose first input meets
        the hard input (6) and rate (7) bounds."""
        s = self.settings
        m = self.n_inputs
        if plan is None or plan.shape != (s.horizon * m,) or not np.isfinite(plan).all():
            return False
        if not self._siso:
            first_vector = plan[:m]
            inside = ((self._admit_lo <= first_vector) & (first_vector <= self._admit_hi)).all()
            rate_ok = self._admit_rate is None or (np.abs(first_vector - self._u_prev) <= self._admit_rate).all()
            return bool(inside and rate_ok)
        first = float(plan[0])
        u_min, u_max, du_max = self._scalar
        tol = self._scalar_tol
        return (u_min - tol <= first <= u_max + tol
                and (du_max is None or abs(first - self._u_prev) <= du_max + tol))

    def _shape_input(self, plan: np.ndarray | None) -> tuple[Any, np.ndarray]:
        """The dither of the dithered baseline, then the clip to the hard bounds."""
        s = self.settings
        assert plan is not None  # the chain ends with an admissible link
        if not self._siso:
            m = self.n_inputs
            u_vector = np.array(plan[:m], dtype=float)
            if s.kind is ControllerKind.DITHERED and s.dither_amplitude > 0:
                if s.dither_kind is DitherKind.PRBS:
                    u_vector += s.dither_amplitude * np.where(self._dither_rng.random(m) < 0.5, 1.0, -1.0)
                else:
                    u_vector += s.dither_amplitude * self._dither_rng.standard_normal(m)
            u_vector = self._clip_vector(u_vector)
            plan = np.array(plan, dtype=float)
            plan[:m] = u_vector
            return u_vector, plan
        u = float(plan[0])
        if s.kind is ControllerKind.DITHERED and s.dither_amplitude > 0:
            if s.dither_kind is DitherKind.PRBS:
                u += s.dither_amplitude * (1.0 if self._dither_rng.random() < 0.5 else -1.0)
            else:
                u += s.dither_amplitude * float(self._dither_rng.standard_normal())
        u = self._clip(u)
        plan = np.array(plan, dtype=float)
        plan[0] = u
        return u, plan

    def _finish_step(self, u: Any, plan: np.ndarray, ident: Identification, requested: _Candidate,
                     chosen: _Candidate, result: DiscriminationResult | None, missing: bool,
                     notes: list[str], times: tuple[float, float, float, float],
                     diagnosis: Diagnosis | None = None, rho_j: float = math.nan) -> StepResult:
        """Record the step in the history and report it (``times``: start, fitted, QP, solved)."""
        s = self.settings
        self._u_hist.append(u)
        if len(self._u_hist) > s.window:
            del self._u_hist[0]
        self._u_prev = u
        self._mode = ident.mode
        self._previous = ident if self.t > 0 else None
        self._fit = ident
        self._plan = plan
        self.t += 1
        t_start, t_ident, t_qp, t_solve = times
        timings = StepTimings(identification=1e3 * (t_ident - t_start), qp=1e3 * (t_qp - t_ident),
                              solve=1e3 * (t_solve - t_ident), total=1e3 * (time.perf_counter() - t_start))
        return StepResult(
            u=u, plan=plan, status=requested.status, fallback=chosen.fallback, mode=ident.mode,
            identification=ident,
            objective=chosen.objective if chosen is requested else float("nan"),
            lower_bound=chosen.lower_bound if chosen is requested else float("nan"),
            rank=None if result is None else result.rank, n_draws=0 if result is None else result.n_draws,
            missing=missing or ident.missing > 0, timings=timings, message="; ".join(n for n in notes if n),
            diagnosis=diagnosis, rho_j=rho_j if s.kind.is_nonconvex else math.nan,
            problem=self._problem if result is not None else None, discrimination=result,
        )

    def _clip_vector(self, u: np.ndarray) -> np.ndarray:
        """:meth:`_clip` per input (a non-finite entry is replaced by the last input's)."""
        u = np.where(np.isfinite(u), u, self._u_prev)
        if self._du_max is not None:
            u = np.clip(u, self._u_prev - self._du_max, self._u_prev + self._du_max)
        return np.asarray(np.clip(u, self._u_min, self._u_max), dtype=float)

    def _clip(self, u: float) -> float:
        """``u`` inside the bounds (6)-(7) of a single input (a non-finite ``u`` is replaced by the last input)."""
        u_min, u_max, du_max = self._scalar
        if not math.isfinite(u):
            u = self._u_prev
        if du_max is not None:
            u = min(max(u, self._u_prev - du_max), self._u_prev + du_max)
        return float(min(max(u, u_min), u_max))


def _tight(result: DiscriminationResult) -> bool:
    """False when a solve ran to its end with its certified gap still open (above
    ``OPTIMALITY_GAP``: status ``suboptimal``); a solve cut by its deadline, or one that failed,
    says nothing against the next warm start (under a tight budget it is the cheapest answer)."""
    if result.status is not SolveStatus.SUBOPTIMAL:
        return True
    if result.u is None or result.lower_bound is None or not math.isfinite(result.objective):
        return False
    return result.objective - result.lower_bound <= OPTIMALITY_GAP * max(1.0, abs(result.objective))


def _default_rho_j(discriminator: Discriminator) -> float:
    r"""The default weight of (13): the paper's ``gamma_bar_1^2`` for two modes; for more, the
    weight that gives the closest pair the curvature of the most distinct one.

    docs/conventions.rst: with the squared normalisation, ``rho_J = gamma_bar_1^2`` makes (13) read
    ``J(u_f) - min_i ||Gamma_1 (Psi_i u_f + psi_i)||^2`` on the example (two modes, one pair):
    the concave term has the curvature ``||Gamma_1||^2``.  With more pairs the min of (10) is
    held by the closest pair ``m*``, the one whose normalised separation a unit input raises least
    (the least ``||Gamma_m / gamma_bar_m||_2``); the default

    .. math::

        \rho_J = \frac{\max_m \|\Gamma_m\|_2^2}{\min_m \|\Gamma_m / \bar\gamma_m\|_2^2}

    gives its term ``rho_J ||Gamma_m* u||^2 / gamma_bar_m*^2`` the curvature of the most distinct
    pair's unnormalised separation, so that the pair that binds is excited as a bank of two
    distinct modes would be (for two modes this is ``gamma_bar_1^2``).
    """
    if discriminator.M == 1:
        return float(discriminator.gamma_bar[0]) ** 2
    normalised = min(float(np.linalg.norm(g, 2)) for g in discriminator.Gamma_normalised)
    largest = max(float(np.linalg.norm(g, 2)) for g in discriminator.Gamma)
    return (largest / normalised) ** 2


class _Checked:
    """An injected discrimination solver, its answers checked once (:func:`verified_result`)."""

    def __init__(self, solve_fn: Any) -> None:
        self._solve_fn = solve_fn

    def __call__(self, problem: DiscriminationProblem, /, *, settings: SolverSettings,
                 rng: np.random.Generator, deadline: float | None) -> DiscriminationResult:
        raw = self._solve_fn(problem, settings=settings, rng=rng, deadline=deadline)
        return verified_result(problem, raw, settings.method.value, strict=True)


def _measurement(y: object) -> tuple[float, str]:
    """``y`` as a float; NaN, with a note, for anything that is no real number (a missing sample)."""
    if y is None:
        return float("nan"), ""
    if isinstance(y, np.ndarray) and y.size == 1 and y.dtype.kind in "fiu":
        y = y.reshape(()).item()
    if not isinstance(y, numbers.Real) or isinstance(y, (bool, np.bool_, np.timedelta64, np.datetime64)):
        return float("nan"), f"y: {type(y).__name__} is not a number, treated as a missing sample"
    try:
        value = float(y)
    except (OverflowError, TypeError, ValueError):
        return float("nan"), f"y: {_brief(y)} is not a float, treated as a missing sample"
    if abs(value) > Y_LIMIT and np.isfinite(value):
        return float("nan"), f"y: |y| = {abs(value):.3g} > {Y_LIMIT:g}, treated as a missing sample"
    return value, ""


def _block_measurement(y: object, p: int) -> tuple[np.ndarray, list[str]]:
    """``y`` as a ``p``-vector; NaN entries for what is no real number (missing entries)."""
    if y is None:
        return np.full(p, np.nan), []
    try:
        raw = np.asarray(y)
        ok = raw.dtype.kind in "iuf" and raw.shape == (p,)
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        entries = list(y) if isinstance(y, list | tuple) and len(y) == p else None
        if entries is None:
            return np.full(p, np.nan), [f"y: expected {p} outputs, got {_brief(y)}; treated as a missing sample"]
        values = [_measurement(entry) for entry in entries]
        return np.array([v for v, _ in values]), [note for _, note in values if note]
    with np.errstate(all="ignore"):
        row = raw.astype(float)
    big = np.isfinite(row) & (np.abs(row) > Y_LIMIT)
    notes = [f"y: |y| = {float(np.max(np.abs(row[big]))):.3g} > {Y_LIMIT:g}, treated as a missing entry"] \
        if np.any(big) else []
    row[big] = np.nan
    row[~np.isfinite(row)] = np.nan
    return row, notes


def _brief(value: object) -> str:
    text = repr(value) if not isinstance(value, np.ndarray) else f"an array of shape {value.shape}"
    return text if len(text) <= 60 else text[:57] + "..."
