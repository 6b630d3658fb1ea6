"""Typed, frozen settings of the controller and of the discrimination solver, checked once.

Every closed set of options is an enum (a :class:`enum.StrEnum`: a string is accepted on input
and converted, and a member still compares equal to its string).  Every size has a documented
limit, checked before anything is allocated:

=================  ==================  ==================================================
setting            limit               why
=================  ==================  ==================================================
``window``         ``MAX_WINDOW``      the fit (2) stores ``T_b`` samples per mode
``horizon``        ``MAX_HORIZON``     (11)-(13) hold ``K`` matrices of ``T_f x T_f``, the
                                       relaxation (14) one of ``(T_f + 1)^2``
``n_draws``        ``MAX_DRAWS``       Algorithm 1 keeps the draws' points, ``n_draws x T_f``
                   ``MAX_DRAW_ENTRIES``  entries, at most this many
=================  ==================  ==================================================

The per-window quadratics of (11)-(13) take ``T_b K T_f (T_f + T_b)`` floats (``K`` pairs of
modes); :class:`~afdmpc.discrimination.Discriminator` refuses more than
:data:`~afdmpc.discrimination.MAX_DISCRIMINATION_BYTES` before allocating them.

:class:`ControllerSettings` is flat (``ControllerSettings(kind=..., window=..., ...)``, as in a
scenario's ``[controller]`` table); its nested views :attr:`~ControllerSettings.identification`,
:attr:`~ControllerSettings.discrimination`, :attr:`~ControllerSettings.solver` and
:attr:`~ControllerSettings.dither` are frozen settings of their own, built from fields already
checked.
"""

from __future__ import annotations

import enum
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any, TypeVar, cast

import numpy as np

from .errors import AfdmpcError, SettingsError

if TYPE_CHECKING:
    from .diagnosis import DiagnosisSettings
    from .identification import IdentificationSettings

__all__ = [
    "ControllerKind",
    "SolveMethod",
    "OutputBounds",
    "VDForm",
    "SDPSolver",
    "DitherKind",
    "BranchBoundMode",
    "SolverSettings",
    "DiscriminationSettings",
    "DitherSettings",
    "ControllerSettings",
    "MAX_WINDOW",
    "MAX_HORIZON",
    "MAX_DRAWS",
    "MAX_DRAW_ENTRIES",
    "RHO_X_MIN",
    "DEFAULT_TIME_BUDGET_MS",
    "integer_setting",
    "number_setting",
    "enum_setting",
    "check_draws",
    "channel_setting",
    "RHO_J_AUTO",
]

#: The value of ``rho_j`` that schedules the weight of (13) from the diagnosis at every step
#: (:mod:`afdmpc.excitation`).
RHO_J_AUTO = "auto"

#: Largest identification window ``T_b``.
MAX_WINDOW = 100_000
#: Largest prediction horizon ``T_f`` (the relaxation (14) of ``T_f = 1000`` alone holds 8 MB
#: per matrix, and takes minutes).
MAX_HORIZON = 1_000
#: Largest number of draws of Algorithm 1 per step.
MAX_DRAWS = 1_000_000
#: Largest ``n_draws * T_f``: Algorithm 1 holds a few arrays of that many floats (512 MB each).
MAX_DRAW_ENTRIES = 2**26
#: Smallest initial-state radius of the fit (2): below it, ``rho_x^2`` times the data's scale
#: underflows and the ball-constrained least squares loses its only free variable.
RHO_X_MIN = 1e-100
#: The budget of a step for a 10 ms sampling period: 8 ms, leaving 2 ms of the period to the
#: measurement, the actuation and the rest of the loop.  See :attr:`ControllerSettings.time_budget_ms`.
DEFAULT_TIME_BUDGET_MS = 8.0


class ControllerKind(enum.StrEnum):
    """The controllers of the paper (Sections 2-3) and the dithered baseline."""

    PLAIN = "plain"  # (4)
    HARD_NEXT = "hard-next"  # (4) with the hard constraint (11)
    HARD_ALL = "hard-all"  # (4) with the hard constraint (12)
    SOFT_ALL = "soft-all"  # (4) with (12) as a soft constraint (exact penalty)
    DISCRIMINATING = "discriminating"  # (13)
    DITHERED = "dithered"  # (4) plus a dither on its input (a baseline, not in the paper)

    @property
    def is_nonconvex(self) -> bool:
        return self in _NONCONVEX_KINDS


#: The kinds whose step solves a nonconvex problem ((11), (12) or (13)).
_NONCONVEX_KINDS = frozenset({ControllerKind.HARD_NEXT, ControllerKind.HARD_ALL, ControllerKind.SOFT_ALL,
                              ControllerKind.DISCRIMINATING})


class SolveMethod(enum.StrEnum):
    """How the nonconvex problems are solved."""

    SDR = "sdr"  # relaxation (14) + randomisation (Algorithm 1), as in the paper
    REFINED = "refined"  # SDR, then a convex-concave refinement that never worsens the point
    GLOBAL = "global"  # spatial branch and bound (SCIP); a yardstick for small instances


class OutputBounds(enum.StrEnum):
    """How the output bounds (5) are held (docs/conventions.rst)."""

    SOFT = "soft"  # met whenever they can be, else widened by the least amount
    HARD = "hard"  # hard in (11)-(13); the plain QP still widens them (its answer is the fallback)


class VDForm(enum.StrEnum):
    """The form of the discrimination measure ``V_D``."""

    MIN = "min"  # eq. (10): the least separation over the pairs
    WEIGHTED = "weighted"  # the weighted average with the weights w_m


class SDPSolver(enum.StrEnum):
    """Backend of the relaxation (14)."""

    FAST = "fast"  # the built-in dense interior-point solver
    CLARABEL = "clarabel"  # Clarabel's conic interior-point solver


class BranchBoundMode(enum.StrEnum):
    """When ``solve_discrimination`` runs its branch and bound on a step whose gap is still open."""

    OFF = "off"
    DEADLINE = "deadline"  # only when the call has a time limit (a deadline, a budget or bb_time_ms)
    ALWAYS = "always"  # also without one: then bb_max_nodes alone bounds it (deterministic)


class DitherKind(enum.StrEnum):
    """The dither of the dithered baseline."""

    PRBS = "prbs"  # +- amplitude with equal probability
    GAUSSIAN = "gaussian"  # amplitude times a standard normal draw


# ------------------------------------------------------------------------------ validators
_Enum = TypeVar("_Enum", bound=enum.Enum)


def enum_setting(cls: type[_Enum], name: str, value: object) -> _Enum:
    """``value`` as a member of ``cls`` (its string accepted), else a SettingsError naming ``name``."""
    try:
        return cls(value)
    except (ValueError, TypeError):
        allowed = ", ".join(repr(m.value) for m in cls)
        raise SettingsError(f"{value!r} is not one of {allowed}", field=name) from None


def integer_setting(name: str, value: object, lo: int = 0, hi: int | None = None, label: str = "") -> int:
    """``value`` as an int in ``[lo, hi]`` (numpy integers and integral floats accepted).

    ``label`` names the quantity in the message (``"T_b"``: "T_b must be at least 1").
    """
    # numpy's timedelta64 registers as an integer: a duration is no count
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or type(value).__name__ == "timedelta64":
        raise SettingsError(f"expected an integer, got {value!r}", field=name)
    if not isinstance(value, numbers.Integral):
        try:
            integral = math.isfinite(float(value)) and float(value).is_integer()
        except (OverflowError, ValueError, TypeError):
            integral = False
        if not integral:
            raise SettingsError(f"expected an integer, got {value!r}", field=name)
        value = int(float(value))
    number = int(value)
    what = f"{label} must" if label else "must"
    if number < lo:
        raise SettingsError(f"{what} be at least {lo}, got {number}", field=name)
    if hi is not None and number > hi:
        raise SettingsError(f"{what} be at most {hi} (the documented limit), got {number}", field=name)
    return number


def number_setting(name: str, value: object, *, optional: bool = False, finite: bool = False,
                   lo: float | None = None, strict: bool = False) -> float | None:
    """``value`` as a float (numpy scalars accepted); None allowed when ``optional``.

    ``lo`` is a lower bound (exclusive when ``strict``); NaN is always refused.
    """
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or type(value).__name__ == "timedelta64":
        kind = "a number or None" if optional else "a number"
        raise SettingsError(f"expected {kind}, got {value!r}", field=name)
    try:
        number = float(value)
    except (OverflowError, ValueError, TypeError):
        raise SettingsError(f"expected a float-sized number, got {value!r}", field=name) from None
    if math.isnan(number):
        raise SettingsError("must not be NaN", field=name)
    if finite and not math.isfinite(number):
        raise SettingsError(f"must be finite, got {number}", field=name)
    if lo is not None and (number <= lo if strict else number < lo):
        word = "greater than" if strict else "at least"
        raise SettingsError(f"must be {word} {lo:g}, got {number}", field=name)
    return number


Channels = float | tuple[float, ...]


def channel_setting(name: str, value: object, *, optional: bool = False) -> float | tuple[float, ...] | None:
    """A setting given per channel: a number (every channel), or a list of numbers (one per channel).

    A number is returned as a float (SISO settings keep their scalar form), a sequence as a
    tuple of floats; NaN is refused, ``+-inf`` allowed (a channel without that bound).  None is
    allowed when ``optional``.  The count is checked against the bank's inputs or outputs by
    :meth:`ControllerSettings.check_channels`.
    """
    if value is None and optional:
        return None
    if isinstance(value, str | bytes) or not hasattr(value, "__iter__"):
        return number_setting(name, value, optional=optional)
    try:
        entries = list(value)
    except TypeError:
        raise SettingsError(f"expected a number or a list of numbers, got {value!r}", field=name) from None
    if not entries:
        raise SettingsError("expected a number or a non-empty list of numbers, got []", field=name)
    out = []
    for index, entry in enumerate(entries):
        out.append(cast(float, number_setting(f"{name}[{index}]", entry)))
    return tuple(out)


def _broadcast(a: object, b: object) -> list[tuple[float, float]] | None:
    """Entry pairs of two channel settings (a number broadcast), None for lists of different lengths."""
    a_list = list(a) if isinstance(a, tuple) else None
    b_list = list(b) if isinstance(b, tuple) else None
    if a_list is not None and b_list is not None and len(a_list) != len(b_list):
        return None
    length = len(a_list) if a_list is not None else len(b_list) if b_list is not None else 1
    return [(a_list[i] if a_list is not None else a, b_list[i] if b_list is not None else b)  # type: ignore[misc]
            for i in range(length)]


def check_draws(n_draws: int, n: int) -> None:
    """Refuse ``n_draws`` draws of ``n`` inputs beyond :data:`MAX_DRAW_ENTRIES` (before allocating)."""
    if n_draws * n > MAX_DRAW_ENTRIES:
        raise SettingsError(f"{n_draws} draws of {n} inputs exceed the documented limit of "
                            f"{MAX_DRAW_ENTRIES} entries (n_draws * T_f)", field="n_draws")


def rho_j_setting(value: object) -> float | str | None:
    """``rho_j``: a finite number >= 0, None (the default weight) or ``"auto"`` (scheduled)."""
    if isinstance(value, str):
        if value.strip().lower() == RHO_J_AUTO:
            return RHO_J_AUTO
        raise SettingsError(f"expected a number >= 0, None or 'auto', got {value!r}", field="rho_j")
    return number_setting("rho_j", value, optional=True, finite=True, lo=0.0)


def _diagnosis_setting(value: object) -> DiagnosisSettings:
    """``diagnosis``: DiagnosisSettings, or a mapping of its fields (errors under ``diagnosis``)."""
    from .diagnosis import DiagnosisSettings

    if isinstance(value, DiagnosisSettings):
        return value
    if isinstance(value, Mapping):
        known = {f.name for f in fields(DiagnosisSettings)}
        for key in value:
            if key not in known:
                raise SettingsError("not a diagnosis setting", field=f"diagnosis.{key}")
        try:
            return DiagnosisSettings(**value)
        except AfdmpcError as exc:
            raise exc.under("diagnosis") from None
    raise SettingsError(f"expected DiagnosisSettings or a mapping of its fields, got {type(value).__name__}",
                        field="diagnosis")


def _default_diagnosis() -> DiagnosisSettings:
    from .diagnosis import DiagnosisSettings

    return DiagnosisSettings()


def _budget(value: object) -> float | None:
    """``time_budget_ms``: positive, ``inf`` meaning no budget (None)."""
    number = number_setting("time_budget_ms", value, optional=True, lo=0.0, strict=True)
    return None if number is None or math.isinf(number) else number


# ------------------------------------------------------------------------------ nested settings
@dataclass(frozen=True)
class SolverSettings:
    """Settings of :func:`~afdmpc.solvers.discrimination_solver.solve_discrimination`.

    Attributes
    ----------
    method
        :class:`SolveMethod`: ``"sdr"`` (relaxation (14) + Algorithm 1, the paper's method),
        ``"refined"`` (then the convex-concave refinement) or ``"global"`` (SCIP).
    n_draws
        Draws of Algorithm 1 (at most :data:`MAX_DRAWS`).
    seed
        Seed of the draws when no generator is passed (None: fresh entropy).
    sdp_solver, sdp_fallback
        Backend of the relaxation, and the one tried when it returns no usable matrix (None: none).
    tighten
        Add the valid RLT rows to the relaxation (tighter bound, slower).
    time_budget_ms
        Budget of the draws and the refinement, counted from the start of the call (the
        relaxation runs to its end unless an absolute ``deadline`` is passed as well; the
        earlier of the two stops the draws); None (or ``inf``) for none.  For ``"global"``:
        SCIP's time limit.
    n_starts, max_refine_iter
        ``"refined"``: distinct best points refined, and the largest number of QPs per start.
    branch_bound
        :class:`BranchBoundMode`: when a ``"refined"`` point's certified relative gap is still
        above ``bb_gap``, a branch and bound over the input polytope
        (:func:`~afdmpc.solvers.branch_bound.branch_and_bound`, bounded by the relaxation (14))
        spends what is left of the time limit on it.  ``"deadline"`` (the default): only when
        the call has a time limit, so that a call without one gives the same numbers as before
        on any machine; ``"always"``: also without one (``bb_max_nodes`` bounds it, and the
        result is deterministic); ``"off"``: never.
    bb_gap
        Relative gap at which the branch and bound stops.
    bb_max_nodes
        Largest number of node relaxations of the branch and bound (the root not counted).
    bb_time_ms
        Largest wall time of the branch and bound, from its start (None: what is left until the
        deadline or the budget).  Not a time limit by itself for ``"deadline"``.
    vertex_starts
        ``"refined"``: when the certified relative gap after the refinement is still above
        :data:`~afdmpc.solvers.multistart.VERTEX_GAP`, refine also from the best
        ``vertex_starts`` vertices of the input box that switch at most twice over the horizon
        (:func:`~afdmpc.solvers.multistart.multi_start`; 0: never), on a problem of at most
        :data:`~afdmpc.solvers.multistart.VERTEX_MAX_TERMS` terms or under a time limit.  Never
        worse than the point it starts from; on the example's closed loops it reaches the certified optimum on the
        few steps where the refinement from the draws stops at a local minimum.
    warm_start
        ``"refined"``, when the caller passes a warm start (the controller: the last plan shifted
        by one sample): refine it (at most :data:`~afdmpc.solvers.warm_start.MAX_QPS` QPs) and try
        to certify the point reached as the global optimum by
        a dual certificate of the relaxation (:mod:`~afdmpc.solvers.warm_start`); when that
        holds (the relaxation is tight there, within ``1e-9``), the relaxation is not solved;
        else the point reached is one more start of the refinement.  With an ``expected_gap``
        (:func:`~afdmpc.solvers.discrimination_solver.solve_discrimination`) no certificate is
        tried: the relaxation is solved to a share of that gap, the warm start is a refinement
        start in place of the last distinct draw.  False: always solve the relaxation first, to ``1e-9``.
    global_time_limit_s
        ``"global"`` without a budget: SCIP's time limit.
    """

    method: SolveMethod = SolveMethod.REFINED
    n_draws: int = 50
    seed: int | None = 0
    sdp_solver: SDPSolver = SDPSolver.FAST
    sdp_fallback: SDPSolver | None = SDPSolver.CLARABEL
    tighten: bool = False
    time_budget_ms: float | None = None
    n_starts: int = 2
    max_refine_iter: int = 50
    branch_bound: BranchBoundMode = BranchBoundMode.DEADLINE
    bb_gap: float = 1e-4
    bb_max_nodes: int = 64
    bb_time_ms: float | None = None
    vertex_starts: int = 2
    warm_start: bool = True
    global_time_limit_s: float = 60.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "method", enum_setting(SolveMethod, "method", self.method))
        set_(self, "n_draws", integer_setting("n_draws", self.n_draws, 0, MAX_DRAWS))
        if self.seed is not None:
            set_(self, "seed", integer_setting("seed", self.seed, 0))
        set_(self, "sdp_solver", enum_setting(SDPSolver, "sdp_solver", self.sdp_solver))
        if self.sdp_fallback is not None:
            set_(self, "sdp_fallback", enum_setting(SDPSolver, "sdp_fallback", self.sdp_fallback))
        if not isinstance(self.tighten, bool):
            raise SettingsError(f"expected True or False, got {self.tighten!r}", field="tighten")
        set_(self, "time_budget_ms", _budget(self.time_budget_ms))
        set_(self, "n_starts", integer_setting("n_starts", self.n_starts, 1, 1000))
        set_(self, "max_refine_iter", integer_setting("max_refine_iter", self.max_refine_iter, 0, 100_000))
        set_(self, "branch_bound", enum_setting(BranchBoundMode, "branch_bound", self.branch_bound))
        set_(self, "bb_gap", number_setting("bb_gap", self.bb_gap, finite=True, lo=0.0))
        set_(self, "bb_max_nodes", integer_setting("bb_max_nodes", self.bb_max_nodes, 0, 1_000_000))
        bb_time = number_setting("bb_time_ms", self.bb_time_ms, optional=True, lo=0.0, strict=True)
        set_(self, "bb_time_ms", None if bb_time is None or math.isinf(bb_time) else bb_time)
        set_(self, "vertex_starts", integer_setting("vertex_starts", self.vertex_starts, 0, 1000))
        if not isinstance(self.warm_start, bool):
            raise SettingsError(f"expected True or False, got {self.warm_start!r}", field="warm_start")
        set_(self, "global_time_limit_s", number_setting("global_time_limit_s", self.global_time_limit_s,
                                                         lo=0.0, strict=True))

    def replace(self, **changes: Any) -> SolverSettings:
        """A copy with some fields changed (validated again)."""
        _refuse_unknown(self, changes, "solver setting")
        return replace(self, **changes)


@dataclass(frozen=True)
class DiscriminationSettings:
    """Settings of the discrimination measure (Lemma 1, eqs. (10)-(13)).

    Attributes
    ----------
    delta
        The threshold ``delta`` of Lemma 1.
    vd_form, weights
        :class:`VDForm` and the weights ``w_m`` of the weighted form.
    rho_j
        Weight of the discrimination term in (13); None for the default (the paper's
        ``gamma_bar_1**2`` for two modes, see :class:`ControllerSettings`); ``"auto"`` to
        schedule it from the diagnosis.
    soft_penalty
        Penalty weight of (12) as a soft constraint; None for ``rho_j``'s value.
    """

    delta: float = 0.0
    vd_form: VDForm = VDForm.MIN
    weights: tuple[float, ...] | None = None
    rho_j: float | str | None = None
    soft_penalty: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "delta", number_setting("delta", self.delta, finite=True, lo=0.0))
        set_(self, "vd_form", enum_setting(VDForm, "vd_form", self.vd_form))
        if self.weights is not None:
            try:
                w = tuple(number_setting("weights", x, finite=True, lo=0.0) for x in self.weights)
            except TypeError:
                raise SettingsError(f"expected a sequence of numbers, got {self.weights!r}",
                                    field="weights") from None
            if not any(x > 0 for x in w):  # type: ignore[operator]
                raise SettingsError(f"need finite non-negative weights, not all zero; got {w}", field="weights")
            set_(self, "weights", w)
        set_(self, "rho_j", rho_j_setting(self.rho_j))
        set_(self, "soft_penalty", number_setting("soft_penalty", self.soft_penalty, optional=True, finite=True,
                                                  lo=0.0))


@dataclass(frozen=True)
class DitherSettings:
    """The dithered baseline: amplitude (>= 0) and :class:`DitherKind`."""

    amplitude: float = 0.0
    kind: DitherKind = DitherKind.PRBS

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", number_setting("dither_amplitude", self.amplitude,
                                                             finite=True, lo=0.0))
        object.__setattr__(self, "kind", enum_setting(DitherKind, "dither_kind", self.kind))


def _refuse_unknown(obj: object, changes: dict[str, Any], what: str) -> None:
    unknown = set(changes) - {f.name for f in fields(obj)}  # type: ignore[arg-type]
    if unknown:
        raise SettingsError(f"not a {what}", field=sorted(unknown)[0])


# ------------------------------------------------------------------------------ the controller
@dataclass(frozen=True)
class ControllerSettings:
    """Every setting of the controller (defaults: the paper's example, Section 5).

    Attributes
    ----------
    kind
        Which controller: see :class:`ControllerKind`.
    window, horizon
        ``T_b`` (identification window, at most :data:`MAX_WINDOW`) and ``T_f`` (prediction
        horizon, at most :data:`MAX_HORIZON`).
    rho_x
        Radius of the initial-state ball in the fit (2), at least :data:`RHO_X_MIN`.
    rho_u
        Weight of the input moves in the tracking cost (4).
    u_min, u_max
        Hard input bounds (6): a number (every input) or a list of ``m`` numbers (one per input).
    du_max
        Hard bound on the input moves (7), relative to ``u(t-1)``; None for none; a number or a
        list of ``m`` positive numbers (``inf`` for an input without a rate bound).
    y_min, y_max
        Output bounds (5); None for none; a number or a list of ``p`` numbers (``-inf``/``inf``
        for an output without that bound).
    output_weights
        Weights of the outputs in the tracking cost (4), ``||y_f - r_f||^2_W`` with
        ``W = I_{T_f} kron diag(w)``: None (all 1), a number or a list of ``p`` non-negative
        numbers.
    output_bounds
        :class:`OutputBounds`: ``"soft"`` (exact: met whenever they can be) or ``"hard"``.
    rho_j
        Weight of the discrimination term in (13).  None: the default, the paper's
        ``gamma_bar_1**2`` for two modes; for more, ``max_m ||Gamma_m||^2 / min_m
        ||Gamma_m / gamma_bar_m||^2``, which gives the closest pair (the one whose normalised
        separation a unit input raises least) the curvature of the most distinct one.
        ``"auto"``: scheduled at every step from the diagnosis
        (:func:`afdmpc.excitation.excitation_weight`), at most ``rho_j_max``.
    rho_j_max
        ``rho_j = "auto"``: the weight at full ambiguity; None for the default weight above.
    excitation_budget
        ``rho_j = "auto"``: the tracking premium per step the excitation may cost, in the units
        of the cost (4) (``J(u_applied) - J(u_plain)`` over the horizon, a running mean); the
        weight is capped so that the premium stays within it.  None: no cap.
    excitation_floor
        ``rho_j = "auto"``: a probing floor under the scheduled weight once a mode is declared,
        as a share of ``rho_j_max`` in ``(0, 1]`` (0.25: the weight is at least ``0.25 rho_j_max``;
        :class:`afdmpc.excitation.ExcitationScheduler`).  None (the default): no floor, and a
        certain diagnosis gives the plain controller's inputs.
    diagnosis
        :class:`~afdmpc.diagnosis.DiagnosisSettings` of the diagnosis the controller runs at
        every step (a mapping of its fields is accepted).
    delta
        The threshold ``delta`` of Lemma 1.
    vd_form, weights
        :class:`VDForm`: ``"min"`` (eq. 10) or ``"weighted"`` (the weighted average with ``w_m``).
    soft_penalty
        Penalty weight of (12) as a soft constraint; None for ``rho_j``'s default.
    method, n_draws, seed
        Solution method of the nonconvex problems, the number of draws of Algorithm 1 (at most
        :data:`MAX_DRAWS`), its seed.
    sdp_solver
        :class:`SDPSolver`: ``"fast"`` (the built-in dense interior-point solver) or ``"clarabel"``.
    time_budget_ms
        Wall-clock budget of one whole step, relaxation included: the step's deadline is its
        start plus this.  A nonconvex solve still running at the deadline is stopped and the
        step returns the plain QP's plan (else the shifted plan) with status ``time_limit``.
        None (the default) or ``inf``: no budget, and then every step's numbers depend on the
        data alone, whatever the machine's load: offline runs (simulations, campaigns, the
        paper's figures) stay reproducible, and a scenario file chooses a budget only by
        setting it.  For a real-time loop with a 10 ms sampling period set
        :data:`DEFAULT_TIME_BUDGET_MS` (8 ms).
    branch_bound, bb_time_ms
        :class:`BranchBoundMode` and the largest wall time of the branch and bound of a loose
        step (None: what is left of the step's budget); see :class:`SolverSettings`.  With the
        default ``"deadline"`` it runs only under a budget, and then a step whose certified gap
        is still open after the refinement (a few in a hundred on the example) takes up to the
        whole budget: ``bb_time_ms`` trades the share of steps at the global optimum (about 8
        nodes, ~1 ms each, close nearly all of them) for a shorter tail of step times.
    vertex_starts
        Refinements from vertices of the input box on a step whose gap stays open after the
        refinement (0: none); see :class:`SolverSettings`.
    warm_start
        ``"refined"``: start each step from the last plan shifted by one sample, and skip the
        relaxation when the local optimum reached from there is certified global by the
        relaxation's dual (:attr:`SolverSettings.warm_start`); after a step left with an open
        gap, solve the relaxation to a thousandth of that gap and refine from the shifted plan
        too.  False: solve the relaxation at every step, each step independent of the last.
    u_prev
        ``u(-1)``.
    prior_mode
        Mode assumed at ``t = 0`` (index into the bank).
    u_prev
        ``u(-1)``: a number (every input) or a list of ``m`` numbers.
    tie_tol
        Tie rule of the mode selection (docs/conventions.rst): the current mode stays within this margin.
    dither_amplitude, dither_kind
        The dithered baseline: amplitude and :class:`DitherKind` ``"prbs"`` or ``"gaussian"``.
    """

    kind: ControllerKind = ControllerKind.PLAIN
    window: int = 10
    horizon: int = 10
    rho_x: float = 50.0
    rho_u: float = 0.0
    u_min: Channels = -2.0
    u_max: Channels = 2.0
    du_max: Channels | None = None
    y_min: Channels | None = None
    y_max: Channels | None = None
    output_bounds: OutputBounds = OutputBounds.SOFT
    rho_j: float | str | None = None
    delta: float = 0.0
    vd_form: VDForm = VDForm.MIN
    weights: tuple[float, ...] | None = None
    soft_penalty: float | None = None
    rho_j_max: float | None = None
    excitation_budget: float | None = None
    excitation_floor: float | None = None
    diagnosis: DiagnosisSettings = field(default_factory=_default_diagnosis)
    method: SolveMethod = SolveMethod.REFINED
    n_draws: int = 50
    seed: int = 0
    sdp_solver: SDPSolver = SDPSolver.FAST
    time_budget_ms: float | None = None
    branch_bound: BranchBoundMode = BranchBoundMode.DEADLINE
    bb_time_ms: float | None = None
    vertex_starts: int = 2
    warm_start: bool = True
    u_prev: Channels = 0.0
    prior_mode: int = 0
    tie_tol: float = 1e-9
    dither_amplitude: float = 0.0
    dither_kind: DitherKind = DitherKind.PRBS
    output_weights: Channels | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "kind", enum_setting(ControllerKind, "kind", self.kind))
        set_(self, "method", enum_setting(SolveMethod, "method", self.method))
        set_(self, "output_bounds", enum_setting(OutputBounds, "output_bounds", self.output_bounds))
        set_(self, "window", integer_setting("window", self.window, 1, MAX_WINDOW, "T_b"))
        set_(self, "horizon", integer_setting("horizon", self.horizon, 1, MAX_HORIZON, "T_f"))
        set_(self, "seed", integer_setting("seed", self.seed, 0))
        set_(self, "prior_mode", integer_setting("prior_mode", self.prior_mode, 0))
        if self.kind.is_nonconvex and self.horizon < self.window:
            raise SettingsError(
                f"the {self.kind.value!r} controller needs T_f >= T_b "
                f"(got T_f = {self.horizon}, T_b = {self.window})", field="horizon"
            )
        set_(self, "rho_x", number_setting("rho_x", self.rho_x, finite=True, lo=RHO_X_MIN))
        set_(self, "rho_u", number_setting("rho_u", self.rho_u, finite=True, lo=0.0))
        set_(self, "tie_tol", number_setting("tie_tol", self.tie_tol, finite=True, lo=0.0))
        for name in ("u_min", "u_max", "u_prev"):
            set_(self, name, channel_setting(name, getattr(self, name)))
        for name in ("du_max", "y_min", "y_max", "output_weights"):
            set_(self, name, channel_setting(name, getattr(self, name), optional=True))
        self._check_channel_pairs()
        # the nested settings check (and convert) their own fields; the flat fields take the result
        disc = DiscriminationSettings(delta=self.delta, vd_form=self.vd_form, weights=self.weights,
                                      rho_j=self.rho_j, soft_penalty=self.soft_penalty)
        for f in fields(disc):
            set_(self, f.name, getattr(disc, f.name))
        set_(self, "rho_j_max", number_setting("rho_j_max", self.rho_j_max, optional=True, finite=True, lo=0.0))
        set_(self, "excitation_budget", number_setting("excitation_budget", self.excitation_budget, optional=True,
                                                       finite=True, lo=0.0, strict=True))
        set_(self, "excitation_floor", number_setting("excitation_floor", self.excitation_floor, optional=True,
                                                      finite=True, lo=0.0, strict=True))
        if self.excitation_floor is not None and self.excitation_floor > 1.0:
            raise SettingsError(f"must be in (0, 1] (a share of rho_j_max) or None, got {self.excitation_floor!r}",
                                field="excitation_floor")
        set_(self, "diagnosis", _diagnosis_setting(self.diagnosis))
        solver = SolverSettings(method=self.method, n_draws=self.n_draws, seed=self.seed,
                                sdp_solver=self.sdp_solver, time_budget_ms=self.time_budget_ms,
                                branch_bound=self.branch_bound, bb_time_ms=self.bb_time_ms,
                                vertex_starts=self.vertex_starts, warm_start=self.warm_start)
        set_(self, "vertex_starts", solver.vertex_starts)
        set_(self, "branch_bound", solver.branch_bound)
        set_(self, "bb_time_ms", solver.bb_time_ms)
        set_(self, "n_draws", solver.n_draws)
        if self.kind.is_nonconvex:
            check_draws(self.n_draws, self.horizon)
        set_(self, "sdp_solver", solver.sdp_solver)
        set_(self, "time_budget_ms", solver.time_budget_ms)
        dither = DitherSettings(amplitude=self.dither_amplitude, kind=self.dither_kind)
        set_(self, "dither_amplitude", dither.amplitude)
        set_(self, "dither_kind", dither.kind)

    def _check_channel_pairs(self) -> None:
        """The checks between the per-channel settings (a number stands for every channel)."""
        box = _broadcast(self.u_min, self.u_max)
        if box is None:
            raise SettingsError(f"u_min has {len(self.u_min)} entries, u_max {len(self.u_max)}"  # type: ignore[arg-type]
                                " (one per input)", field="u_min, u_max")
        if not all(lo < hi for lo, hi in box):
            raise SettingsError(f"need u_min < u_max, got [{self.u_min}, {self.u_max}]", field="u_min, u_max")
        if self.kind.is_nonconvex and not all(math.isfinite(lo) and math.isfinite(hi) for lo, hi in box):
            raise SettingsError(f"the {self.kind.value!r} controller needs finite input bounds",
                                field="u_min, u_max")
        for bound, name in ((self.u_min, "u_min"), (self.u_max, "u_max")):
            pairs = _broadcast(self.u_prev, bound)
            if pairs is None:
                raise SettingsError(f"u_prev has {len(self.u_prev)} entries, {name} {len(bound)}"  # type: ignore[arg-type]
                                    " (one per input)", field="u_prev")
            if not all(lo <= u if name == "u_min" else u <= lo for u, lo in pairs):
                raise SettingsError(f"u(-1) = {self.u_prev} lies outside the input bounds "
                                    f"[{self.u_min}, {self.u_max}]", field="u_prev")
        if self.du_max is not None:
            rates = self.du_max if isinstance(self.du_max, tuple) else (self.du_max,)
            if not all(rate > 0 for rate in rates):
                raise SettingsError(f"must be positive, got {self.du_max}", field="du_max")
        if self.y_min is not None and self.y_max is not None:
            pairs = _broadcast(self.y_min, self.y_max)
            if pairs is None:
                raise SettingsError(f"y_min has {len(self.y_min)} entries, y_max {len(self.y_max)}"  # type: ignore[arg-type]
                                    " (one per output)", field="y_min, y_max")
            if not all(lo < hi for lo, hi in pairs):
                raise SettingsError(f"need y_min < y_max, got [{self.y_min}, {self.y_max}]", field="y_min, y_max")
        if self.output_weights is not None:
            weights = self.output_weights if isinstance(self.output_weights, tuple) else (self.output_weights,)
            if not all(math.isfinite(w) and w >= 0 for w in weights):
                raise SettingsError(f"need finite non-negative weights, got {self.output_weights}",
                                    field="output_weights")

    # -- channels ------------------------------------------------------------------------------
    _INPUT_CHANNELS = ("u_min", "u_max", "du_max", "u_prev")
    _OUTPUT_CHANNELS = ("y_min", "y_max", "output_weights")

    def check_channels(self, n_inputs: int, n_outputs: int) -> None:
        """Refuse per-channel settings whose length is not ``m`` (inputs) or ``p`` (outputs)."""
        for names, count, what in ((self._INPUT_CHANNELS, n_inputs, "input"),
                                   (self._OUTPUT_CHANNELS, n_outputs, "output")):
            for name in names:
                value = getattr(self, name)
                if isinstance(value, tuple) and len(value) != count:
                    raise SettingsError(f"expected a number or a list of {count} numbers (one per {what}: the"
                                        f" bank's models have {count}), got {len(value)}", field=name)

    def channels(self, name: str, count: int) -> Any:
        """The per-channel setting ``name`` as an ndarray of ``count`` floats (None stays None)."""
        value = getattr(self, name)
        if value is None:
            return None
        array = np.array(value, dtype=float).reshape(-1)
        if array.size == 1:
            return np.full(count, array[0])
        if array.size != count:
            raise SettingsError(f"expected a number or a list of {count} numbers, got {array.size}", field=name)
        return array

    # -- nested views ------------------------------------------------------------------------
    @property
    def identification(self) -> IdentificationSettings:
        """The settings of the fit (2) and the mode selection (3)."""
        from .identification import IdentificationSettings

        return IdentificationSettings(window=self.window, rho_x=self.rho_x, tie_tol=self.tie_tol)

    @property
    def discrimination(self) -> DiscriminationSettings:
        return DiscriminationSettings(delta=self.delta, vd_form=self.vd_form, weights=self.weights,
                                      rho_j=self.rho_j, soft_penalty=self.soft_penalty)

    @property
    def solver(self) -> SolverSettings:
        """The settings the controller hands to the discrimination solver."""
        return SolverSettings(method=self.method, n_draws=self.n_draws, seed=self.seed,
                              sdp_solver=self.sdp_solver, time_budget_ms=self.time_budget_ms,
                              branch_bound=self.branch_bound, bb_time_ms=self.bb_time_ms,
                              vertex_starts=self.vertex_starts, warm_start=self.warm_start)

    @property
    def dither(self) -> DitherSettings:
        return DitherSettings(amplitude=self.dither_amplitude, kind=self.dither_kind)

    # -- copies --------------------------------------------------------------------------------
    def replace(self, **changes: Any) -> ControllerSettings:
        """A copy with some fields changed (validated again)."""
        _refuse_unknown(self, changes, "controller setting")
        return replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """Every field by name; enums as their strings (a scenario's ``[controller]`` table)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "diagnosis":
                value = value.as_dict()
            out[f.name] = value.value if isinstance(value, enum.Enum) else value
        return out
