"""Fault detection and isolation: decision rules and detection metrics of a closed-loop run.

A run (:class:`afdmpc.trajectory.Trajectory`) records at every sample the fits ``V_M`` of the
bank's modes and the selected mode (eq. 3).  A *decision rule* turns these into a *declared*
mode per sample (an index into ``mode_names``, or -1 for undecided):

``"selected"``
    The declared mode is the selected mode ``argmin_n V_M(theta_n)`` (with the SPEC's tie rule,
    as recorded in ``Trajectory.mode``).
``"consecutive"``
    A mode is declared at the sample where it has been selected ``k`` samples in a row, and
    the declaration holds until another mode has been selected ``k`` samples in a row; before
    any mode has, the declaration is -1.  ``k = 1`` is the ``"selected"`` rule.
``"threshold"``
    Lemma 1's rule: mode ``n`` is declared at a sample iff ``V_M(theta_n) < delta`` and every
    other mode has ``V_M >= delta`` (NaN counts as ``>= delta``); when no mode or more than one
    mode is below ``delta``, the sample is undecided (-1).  Under the discrimination condition
    (9) and noiseless data from a mode of the bank, Lemma 1 guarantees that at most one mode is
    below ``delta``, and the true one is when ``P[V_M < delta] >= beta`` holds for it.

Metrics (:func:`detection_metrics`) are computed on the declared modes; see
:class:`DetectionMetrics` for the exact definitions, including a run without a switch.
"""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass

import numpy as np

from .errors import AfdmpcError, SettingsError
from .trajectory import Trajectory

__all__ = [
    "DecisionKind",
    "DecisionRule",
    "DetectionMetrics",
    "declared_modes",
    "switch_sample",
    "detection_metrics",
]


class DecisionKind(enum.StrEnum):
    """The decision rules of the module docstring."""

    SELECTED = "selected"
    CONSECUTIVE = "consecutive"
    THRESHOLD = "threshold"


@dataclass(frozen=True)
class DecisionRule:
    """Settings of a decision rule, checked at construction.

    Attributes
    ----------
    kind
        ``"selected"``, ``"consecutive"`` or ``"threshold"`` (see the module docstring).
    k
        Number of consecutive selections that declare a mode (``"consecutive"``), ``k >= 1``.
    delta
        Threshold of Lemma 1 (``"threshold"``): positive and finite, required by that rule.
    """

    kind: DecisionKind = DecisionKind.SELECTED
    k: int = 3
    delta: float | None = None

    def __post_init__(self) -> None:
        try:
            kind = DecisionKind(self.kind)
        except ValueError:
            allowed = ", ".join(repr(m.value) for m in DecisionKind)
            raise SettingsError(f"kind: {self.kind!r} is not one of {allowed}") from None
        object.__setattr__(self, "kind", kind)
        k = self.k
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
            if isinstance(k, float) and k.is_integer():
                k = int(k)
            else:
                raise SettingsError(f"k: expected a positive integer, got {self.k!r}")
        if k < 1:
            raise SettingsError(f"k: must be at least 1, got {k}")
        object.__setattr__(self, "k", int(k))
        if self.delta is not None:
            if isinstance(self.delta, bool) or not isinstance(self.delta, (int, float, np.floating)):
                raise SettingsError(f"delta: expected a number or None, got {self.delta!r}")
            delta = float(self.delta)
            if not (math.isfinite(delta) and delta > 0):
                raise SettingsError(f"delta: must be positive and finite, got {delta}")
            object.__setattr__(self, "delta", delta)
        if kind is DecisionKind.THRESHOLD and self.delta is None:
            raise SettingsError("delta: the 'threshold' rule needs a positive threshold delta")


def _check_trajectory(traj: Trajectory) -> tuple[int, int]:
    T = len(traj)
    N = len(traj.mode_names)
    for name in ("mode", "true_mode", "u", "y_true", "r"):
        shape = np.shape(getattr(traj, name))
        if shape != (T,):
            raise AfdmpcError(f"{name}: expected shape ({T},) like t, got {shape}")
    if np.shape(traj.vm) != (T, N):
        raise AfdmpcError(f"vm: expected shape ({T}, {N}) (samples, modes), got {np.shape(traj.vm)}")
    return T, N


def declared_modes(traj: Trajectory, rule: DecisionRule | None = None) -> np.ndarray:
    """The declared mode at each sample (int array, -1 = undecided) under ``rule``."""
    rule = DecisionRule() if rule is None else rule
    T, N = _check_trajectory(traj)
    selected = np.asarray(traj.mode, dtype=int)
    if rule.kind is DecisionKind.SELECTED:
        return np.where((selected >= 0) & (selected < N), selected, -1)
    if rule.kind is DecisionKind.CONSECUTIVE:
        declared = np.full(T, -1, dtype=int)
        current, streak, last = -1, 0, -1
        for j in range(T):
            s = int(selected[j])
            if s < 0 or s >= N:
                streak, last = 0, -1
            elif s == last:
                streak += 1
            else:
                streak, last = 1, s
            if streak >= rule.k:
                current = last
            declared[j] = current
        return declared
    below = np.asarray(traj.vm, dtype=float) < rule.delta  # NaN compares False
    count = below.sum(axis=1)
    return np.where(count == 1, np.argmax(below, axis=1), -1).astype(int)


def switch_sample(traj: Trajectory, index: int = 0) -> int:
    """The first sample ``k`` with ``t[k] >= switch_times[index]`` (-1 when the run has no such switch)."""
    if index >= len(traj.switch_times):
        return -1
    s = float(traj.switch_times[index])
    Ts = traj.Ts
    tol = 1e-9 * Ts if math.isfinite(Ts) else 1e-12
    k = int(np.searchsorted(np.asarray(traj.t, dtype=float), s - tol, side="left"))
    return k if k < len(traj) else -1


@dataclass(frozen=True)
class DetectionMetrics:
    """Detection, isolation and control metrics of one run (see :func:`detection_metrics`).

    Attributes
    ----------
    detection_delay
        Samples from the first switch ``k_s`` to the first sample ``k_d`` from which the new
        true mode ``true_mode[k_s]`` is declared at every sample up to the end of that phase (the
        next switch or the end of the run): ``k_d - k_s``.  NaN when it is not declared at the
        phase's last sample, when the run has no switch, or when ``true_mode[k_s] = -1``.
    isolation_accuracy
        Share of the samples after the warm-up with ``true_mode >= 0`` whose declared mode is the
        true mode (undecided samples count as wrong); NaN when there are none.
    false_alarm_rate
        Share of the samples after the warm-up and before the first switch (all samples after
        the warm-up for a run without a switch) with ``true_mode >= 0`` whose declared mode is a
        decided mode other than the true one; NaN when there are none.
    missed_detection
        True iff the run has a switch to a mode of the bank (``true_mode[k_s] >= 0``) and
        ``detection_delay`` is NaN.  A run without a switch has nothing to detect: False.
    tracking_cost
        ``sum (y_true - r)^2`` over the samples after the warm-up, on the plant's noise-free
        output ``y_true`` (the quality of control, not of the measurement).
    input_energy
        ``sum u^2`` over the samples after the warm-up.
    max_input_move
        ``max |u(k) - u(k-1)|`` over the samples ``k`` after the warm-up; ``u(-1)`` is
        ``meta["u_prev"]`` when the trajectory has it, else the move at ``k = 0`` is left out.
        NaN when no move is left.
    n_samples
        Number of samples after the warm-up.
    switch_sample
        ``k_s`` (-1 without a switch).
    """

    detection_delay: float
    isolation_accuracy: float
    false_alarm_rate: float
    missed_detection: bool
    tracking_cost: float
    input_energy: float
    max_input_move: float
    n_samples: int
    switch_sample: int

    def as_dict(self) -> dict[str, float | int | bool]:
        """The metrics as a flat dict (for tables and data frames)."""
        return asdict(self)


def _share(mask: np.ndarray, among: np.ndarray) -> float:
    total = int(among.sum())
    return float((mask & among).sum()) / total if total else math.nan


def detection_metrics(
    traj: Trajectory, rule: DecisionRule | None = None, warmup: int = 0
) -> DetectionMetrics:
    """Detection and control metrics of one run (definitions in :class:`DetectionMetrics`).

    Parameters
    ----------
    traj
        The run.
    rule
        The decision rule (default: ``DecisionRule()``, the selected mode).
    warmup
        Number of samples at the start left out of the shares, sums and moves (for instance the
        identification window ``T_b``, while the fits see fewer than ``T_b`` samples).
        The detection delay is measured whatever the warm-up.
    """
    rule = DecisionRule() if rule is None else rule
    if isinstance(warmup, bool) or not isinstance(warmup, (int, np.integer)) or warmup < 0:
        raise SettingsError(f"warmup: expected a non-negative integer number of samples, got {warmup!r}")
    warmup = int(warmup)
    declared = declared_modes(traj, rule)
    T = len(traj)
    true_mode = np.asarray(traj.true_mode, dtype=int)
    after = np.arange(T) >= warmup
    known = true_mode >= 0

    k_s = switch_sample(traj, 0)
    delay = math.nan
    missed = False
    if k_s >= 0 and true_mode[k_s] >= 0:
        target = true_mode[k_s]
        k_next = switch_sample(traj, 1)
        phase_end = T if k_next < 0 else k_next
        wrong = np.nonzero(declared[k_s:phase_end] != target)[0]
        if wrong.size == 0:
            delay = 0.0
        elif wrong[-1] < phase_end - k_s - 1:
            delay = float(wrong[-1] + 1)
        missed = math.isnan(delay)

    before = np.arange(T) < (k_s if k_s >= 0 else T)
    accuracy = _share(declared == true_mode, after & known)
    false_alarms = _share((declared >= 0) & (declared != true_mode), after & before & known)

    u = np.asarray(traj.u, dtype=float)
    error = np.asarray(traj.y_true, dtype=float) - np.asarray(traj.r, dtype=float)
    tracking = float(np.sum(error[after] ** 2))
    energy = float(np.sum(u[after] ** 2))
    u_prev = traj.meta.get("u_prev") if traj.meta else None
    if u_prev is not None:
        moves = np.abs(np.diff(u, prepend=float(u_prev)))
        moves = moves[after]
    else:
        moves = np.abs(np.diff(u))[after[1:]]
    max_move = float(moves.max()) if moves.size else math.nan

    return DetectionMetrics(
        detection_delay=delay,
        isolation_accuracy=accuracy,
        false_alarm_rate=false_alarms,
        missed_detection=missed,
        tracking_cost=tracking,
        input_energy=energy,
        max_input_move=max_move,
        n_samples=int(after.sum()),
        switch_sample=k_s,
    )
