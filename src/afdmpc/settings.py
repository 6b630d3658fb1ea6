"""Typed, frozen settings of the controller, checked at construction."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields, replace

from .errors import SettingsError

__all__ = ["ControllerKind", "SolveMethod", "ControllerSettings"]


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
        return self in (ControllerKind.HARD_NEXT, ControllerKind.HARD_ALL,
                        ControllerKind.SOFT_ALL, ControllerKind.DISCRIMINATING)


class SolveMethod(enum.StrEnum):
    """How the nonconvex problems are solved."""

    SDR = "sdr"  # relaxation (14) + randomisation (Algorithm 1), as in the paper
    REFINED = "refined"  # SDR, then a convex-concave refinement that never worsens the point
    GLOBAL = "global"  # spatial branch and bound (SCIP); a yardstick for small instances


def _enum(cls, name: str, value):
    try:
        return cls(value)
    except ValueError:
        allowed = ", ".join(repr(m.value) for m in cls)
        raise SettingsError(f"{name}: {value!r} is not one of {allowed}") from None


@dataclass(frozen=True)
class ControllerSettings:
    """Every setting of the controller (defaults: the paper's example, Section 5).

    Attributes
    ----------
    kind
        Which controller: see :class:`ControllerKind`.
    window, horizon
        ``T_b`` (identification window) and ``T_f`` (prediction horizon).
    rho_x
        Radius of the initial-state ball in the fit (2).
    rho_u
        Weight of the input moves in the tracking cost (4).
    u_min, u_max
        Hard input bounds (6).
    du_max
        Hard bound on the input moves (7), relative to ``u(t-1)``; None for none.
    y_min, y_max
        Output bounds (5); None for none.
    output_bounds
        ``"soft"`` (exact: met whenever they can be) or ``"hard"``.
    rho_j
        Weight of the discrimination term in (13); None for the paper's ``gamma_bar_1**2``.
    delta
        The threshold ``delta`` of Lemma 1.
    vd_form, weights
        ``"min"`` (eq. 10) or ``"weighted"`` (the weighted average with ``w_m``).
    soft_penalty
        Penalty weight of (12) as a soft constraint; None for ``rho_j``'s default.
    method, n_draws, seed
        Solution method of the nonconvex problems, the number of draws of Algorithm 1, its seed.
    sdp_solver
        ``"fast"`` (the built-in dense interior-point solver) or ``"clarabel"``.
    time_budget_ms
        Budget for one step's randomisation and refinement; None for no cap.
    u_prev
        ``u(-1)``.
    prior_mode
        Mode assumed at ``t = 0`` (index into the bank).
    tie_tol
        Tie rule of the mode selection (SPEC): the current mode stays within this margin.
    dither_amplitude, dither_kind
        The dithered baseline: amplitude and ``"prbs"`` or ``"gaussian"``.
    """

    kind: ControllerKind = ControllerKind.PLAIN
    window: int = 10
    horizon: int = 10
    rho_x: float = 50.0
    rho_u: float = 0.0
    u_min: float = -2.0
    u_max: float = 2.0
    du_max: float | None = None
    y_min: float | None = None
    y_max: float | None = None
    output_bounds: str = "soft"
    rho_j: float | None = None
    delta: float = 0.0
    vd_form: str = "min"
    weights: tuple[float, ...] | None = None
    soft_penalty: float | None = None
    method: SolveMethod = SolveMethod.REFINED
    n_draws: int = 50
    seed: int = 0
    sdp_solver: str = "fast"
    time_budget_ms: float | None = None
    u_prev: float = 0.0
    prior_mode: int = 0
    tie_tol: float = 1e-9
    dither_amplitude: float = 0.0
    dither_kind: str = "prbs"

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "kind", _enum(ControllerKind, "kind", self.kind))
        set_(self, "method", _enum(SolveMethod, "method", self.method))
        for name in ("window", "horizon", "n_draws", "seed", "prior_mode"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                if isinstance(value, float) and value.is_integer():
                    set_(self, name, int(value))
                else:
                    raise SettingsError(f"{name}: expected an integer, got {value!r}")
        if self.window < 1:
            raise SettingsError(f"window: T_b must be at least 1, got {self.window}")
        if self.horizon < 1:
            raise SettingsError(f"horizon: T_f must be at least 1, got {self.horizon}")
        if self.kind.is_nonconvex and self.horizon < self.window:
            raise SettingsError(
                f"horizon: the {self.kind.value!r} controller needs T_f >= T_b "
                f"(got T_f = {self.horizon}, T_b = {self.window})"
            )
        if self.n_draws < 0:
            raise SettingsError(f"n_draws: must be non-negative, got {self.n_draws}")
        if self.prior_mode < 0:
            raise SettingsError(f"prior_mode: must be a mode index >= 0, got {self.prior_mode}")
        for name in ("rho_x", "rho_u", "u_min", "u_max", "delta", "u_prev", "tie_tol",
                     "dither_amplitude"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise SettingsError(f"{name}: expected a number, got {value!r}")
            set_(self, name, float(value))
        for name in ("du_max", "y_min", "y_max", "rho_j", "soft_penalty", "time_budget_ms"):
            value = getattr(self, name)
            if value is not None:
                if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
                    raise SettingsError(f"{name}: expected a number or None, got {value!r}")
                set_(self, name, float(value))
        if not self.rho_x > 0 or not math.isfinite(self.rho_x):
            raise SettingsError(f"rho_x: must be positive and finite, got {self.rho_x}")
        if self.rho_u < 0 or not math.isfinite(self.rho_u):
            raise SettingsError(f"rho_u: must be non-negative and finite, got {self.rho_u}")
        if math.isnan(self.u_min) or math.isnan(self.u_max) or not self.u_min < self.u_max:
            raise SettingsError(f"u_min, u_max: need u_min < u_max, got [{self.u_min}, {self.u_max}]")
        if self.kind.is_nonconvex and not (math.isfinite(self.u_min) and math.isfinite(self.u_max)):
            raise SettingsError(
                f"u_min, u_max: the {self.kind.value!r} controller needs finite input bounds"
            )
        if not self.u_min <= self.u_prev <= self.u_max:
            raise SettingsError(
                f"u_prev: u(-1) = {self.u_prev} lies outside the input bounds [{self.u_min}, {self.u_max}]"
            )
        if self.du_max is not None and not self.du_max > 0:
            raise SettingsError(f"du_max: must be positive, got {self.du_max}")
        if self.y_min is not None and self.y_max is not None and not self.y_min < self.y_max:
            raise SettingsError(f"y_min, y_max: need y_min < y_max, got [{self.y_min}, {self.y_max}]")
        if self.output_bounds not in ("soft", "hard"):
            raise SettingsError(f"output_bounds: {self.output_bounds!r} is not 'soft' or 'hard'")
        if self.vd_form not in ("min", "weighted"):
            raise SettingsError(f"vd_form: {self.vd_form!r} is not 'min' or 'weighted'")
        if self.weights is not None:
            w = tuple(float(x) for x in self.weights)
            if not all(math.isfinite(x) and x >= 0 for x in w) or not any(x > 0 for x in w):
                raise SettingsError(f"weights: need finite non-negative weights, not all zero; got {w}")
            set_(self, "weights", w)
        for name in ("rho_j", "soft_penalty"):
            value = getattr(self, name)
            if value is not None and (value < 0 or not math.isfinite(value)):
                raise SettingsError(f"{name}: must be non-negative and finite, got {value}")
        if self.delta < 0:
            raise SettingsError(f"delta: must be non-negative, got {self.delta}")
        if self.sdp_solver not in ("fast", "clarabel"):
            raise SettingsError(f"sdp_solver: {self.sdp_solver!r} is not 'fast' or 'clarabel'")
        if self.time_budget_ms is not None and not self.time_budget_ms > 0:
            raise SettingsError(f"time_budget_ms: must be positive, got {self.time_budget_ms}")
        if self.tie_tol < 0:
            raise SettingsError(f"tie_tol: must be non-negative, got {self.tie_tol}")
        if self.dither_amplitude < 0:
            raise SettingsError(f"dither_amplitude: must be non-negative, got {self.dither_amplitude}")
        if self.dither_kind not in ("prbs", "gaussian"):
            raise SettingsError(f"dither_kind: {self.dither_kind!r} is not 'prbs' or 'gaussian'")

    def replace(self, **changes) -> ControllerSettings:
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise SettingsError(f"{sorted(unknown)[0]}: not a controller setting")
        return replace(self, **changes)

    def as_dict(self) -> dict:
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.value if isinstance(value, enum.Enum) else value
        return out
