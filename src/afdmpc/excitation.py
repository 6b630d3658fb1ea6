r"""Excitation on demand: the weight ``rho_J`` of (13) scheduled from the diagnosis.

:func:`excitation_weight` is a pure function of the current
:class:`~afdmpc.diagnosis.Diagnosis` (and, for the tracking budget, of what the excitation has
cost so far); :class:`ExcitationScheduler` keeps that cost for the controller
(``rho_j = "auto"``).  The user guide (``docs/guide/excitation.rst``) gives the derivation at
length; in short:

Derivation
----------
*What is lacking.*  Two quantities of the diagnosis say how far it is from certain:

- the *ambiguity* of the probabilities, :math:`A = (1 - \max_n p_n) / (1 - 1/N) \in [0, 1]`:
  the posterior probability that the plant is *not* in the most probable mode, relative to its
  value at full ambiguity (uniform probabilities).  It grows when a rival explains the new
  samples better, and also when the samples bring no evidence at all: the Markov prior of the
  probabilities (``change_prior`` ``q`` per sample) moves probability to the rivals at every
  sample, so that a mode stays certain only while the data keep confirming it.  A fault that is
  invisible without excitation (a steady state at which every mode has the same gain) is thus
  not invisible to the schedule: the ambiguity creeps up by about ``q`` per sample until a
  little excitation makes the data confirm (or refute) the mode;
- the *evidence deficit* of the decision, :math:`D = (h - S_d) / h \in [0, 1]`
  (:func:`evidence_deficit`): the share of the CUSUM threshold the declared mode ``d`` lacks
  against its closest rival (1 while undecided).  It rises as soon as a rival gathers evidence
  against the declared mode, i.e. when the declared mode's prediction errors grow next to a
  rival's;
- the *misfit* of the declared mode, :math:`M \in [0, 1]` (:func:`misfit`): the posterior
  probability, from Shiryaev's test on the declared mode's own standardised prediction errors
  (:attr:`afdmpc.diagnosis.Diagnosis.misfit`), that it has stopped explaining the data, whether
  or not a rival explains them better yet.  Right after a switch the rivals' fits still hold
  samples from before it, so ``A`` and ``D`` can even move the wrong way for up to ``T_b``
  samples; ``M`` does not need a rival, and it is the only term that sees a plant outside the
  bank that no rival explains better.

*What a step of excitation buys.*  Around the plain input ``u_0``, the weight ``rho`` moves the
optimum of (13) by ``O(rho)`` along the gradient of the separation, so the expected evidence of
the step (the Kullback-Leibler divergence of the modes' predictive densities, which grows with
the separation the input creates) is ``I(rho) ~ I_0 + a rho``, while the tracking premium is
``J(u_rho) - J(u_0) ~ c rho^2`` (``u_0`` minimises ``J``: the premium is second order, the
envelope theorem).  Evidence ``I`` against a rival of probability ``p`` lowers its probability
by about ``p I``; with a loss ``lambda`` per sample spent on a wrong mode, the value of the step
is ``lambda a rho (1 - p_max)`` for small ambiguity, and maximising
``lambda a rho (1 - p_max) - c rho^2`` gives ``rho = lambda a (1 - p_max) / (2 c)``: linear in the
ambiguity.  The decision's deficit enters the same way (a deficit ``D`` is ``D h`` nats of
evidence still to gather before the decision is made), and so does the misfit (the same
posterior probability of a wrong mode as ``1 - p_max``, against "some other model" rather than
the bank's rivals).  The terms are three readings of one quantity, the probability that the
declared mode is wrong, so the schedule takes the largest, not their sum:

.. math::

    \rho_J(t) = \rho_{\max}\, \min\bigl(1,\ \max(A(t), D(t), M(t))\bigr),
    \qquad \rho_{\max} = \frac{\lambda a}{2 c},

``rho_max`` the weight at full ambiguity (``a`` and ``c`` depend on the operating point and are
not estimated: ``rho_max`` is the user's, by default the controller's default ``rho_J``).
A weight below ``cutoff`` (1 %) of ``rho_max`` is set to zero: the probabilities of a certain
mode sit at their floor ``~ q`` rather than at zero, and a weight of zero lets the controller
take the plain QP's answer, which is then (13)'s, without solving the relaxation.

*The tracking budget.*  The premium ``c rho^2`` is measured by the controller at every step
(``J(u_applied) - J(u_plain)``, both computed anyway).  From the measured premiums and the
weights they were paid at, ``c = premium / rho^2`` (a running estimate), and the weight is
capped at :math:`\sqrt{\text{budget} / c}`: the weight whose premium is the budget.  Since the
premium of (13) is not always quadratic in the weight, :class:`ExcitationScheduler` also keeps
an account of the budget (see there) that holds the premiums to it whatever their shape.  (Scaling
the new weight by ``sqrt(budget / premium)`` with a premium measured at *another* weight, as a
first version of this schedule did, over- or under-corrects in proportion to the ratio of the
two weights.)

*The probing floor (``excitation_floor``).*  The terms above react to a doubt the data have
already raised, and a switch that leaves no trace until the input moves (every mode of the same
gain at a steady state, as on ``pitch-fault``) raises none: a schedule that waits for a doubt
starts late.  What the excitation present *when* the switch happens is worth follows from the
diagnosis's own prior: the switch time is geometric, probability ``q`` per sample, so while the
diagnosis is certain the switch comes at the next sample with the same probability ``q`` at every
sample, and a step of weight ``rho`` is worth ``lambda q I(rho)``, the same function of ``rho``
at every such sample (``I`` the expected evidence, increasing and concave in ``rho``).  Under an
average premium :math:`\frac{1}{T} \sum_t c \rho_t^2 \le b`, the Lagrangian of
:math:`\max \sum_t \lambda q I(\rho_t)` is separable in ``t`` with the same strictly concave term
at every sample: the optimum is one constant weight ``rho_f`` (the budget spent evenly), whose
value depends on the plant's ``c`` and ``I``.  These are not estimated: the user gives the floor
as a share ``f`` of ``rho_max`` (``excitation_floor``), so that ``auto`` with a floor ``f`` is
the constant weight ``f rho_max`` while the diagnosis is certain, with the reactive terms on top:

.. math::

    \rho_J(t) = \rho_{\max}\, \min\bigl(1,\ \max(f, A(t), D(t), M(t))\bigr)
    \quad \text{once a mode is declared.}

A campaign sweeps ``f`` (``afdmpc campaign --floors``) to draw ``auto``'s trade-off curve next to
the constant weights'.  (A floor estimated online as the weight whose premium is a share of the
plain plan's predicted cost was measured to climb to ``rho_max`` on ``pitch-fault``: at rest the
plain plan's cost is near zero and changes with the mode, so a share of it names no weight.)

*N modes.*  Each pair of modes ``(m, n)`` is a confusion whose plausibility under the current
probabilities is :math:`p_m p_n`; :func:`pair_plausibility` normalises it to 1 for the most
plausible pair.  With ``rho_j = "auto"`` the min form of (10) takes the least of the pairs'
normalised separations *divided* by their plausibility, so that a pair no one doubts needs
little separation and a pair below :data:`PAIR_CUTOFF` drops out of the problem.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .diagnosis import Diagnosis
from .errors import SettingsError

__all__ = ["evidence_deficit", "ambiguity", "misfit", "pair_plausibility", "excitation_weight",
           "ExcitationScheduler", "WEIGHT_CUTOFF", "PAIR_CUTOFF"]

#: Weights below this share of ``rho_max`` are zero (the plain QP's answer is then (13)'s).
WEIGHT_CUTOFF = 0.01
#: Pairs whose plausibility (relative to the most plausible pair) is below this drop out of (13).
PAIR_CUTOFF = 1e-3


def evidence_deficit(diagnosis: Diagnosis) -> float:
    """``D / h`` in ``[0, 1]``: the share of the CUSUM threshold the declared mode lacks.

    1 while undecided or before any evidence; 0 for a bank of one mode (nothing to decide).
    """
    h = diagnosis.threshold
    if not math.isfinite(h) or h <= 0.0:
        return 0.0
    if diagnosis.declared is None:
        return 1.0
    evidence = float(diagnosis.statistics[diagnosis.declared])
    if not math.isfinite(evidence):
        return 1.0
    return min(1.0, max(0.0, (h - evidence) / h))


def ambiguity(diagnosis: Diagnosis) -> float:
    """``(1 - max_n p_n) / (1 - 1/N)`` in ``[0, 1]``: 0 for a certain mode, 1 for uniform probabilities.

    0 for a bank of one mode; 1 when the probabilities are not finite.
    """
    p = np.asarray(diagnosis.probabilities, dtype=float)
    N = p.shape[0]
    if N < 2:
        return 0.0
    if not np.all(np.isfinite(p)):
        return 1.0
    return min(1.0, max(0.0, (1.0 - float(p.max())) / (1.0 - 1.0 / N)))


def misfit(diagnosis: Diagnosis) -> float:
    """``M`` in ``[0, 1]``: the posterior probability that the declared mode stopped explaining the
    data (:attr:`afdmpc.diagnosis.Diagnosis.misfit`); 0 while undecided, 1 when not finite."""
    value = float(getattr(diagnosis, "misfit", 0.0))
    if not math.isfinite(value):
        return 1.0
    return min(1.0, max(0.0, value))


def pair_plausibility(diagnosis: Diagnosis) -> NDArray[np.float64]:
    """``p_m p_n`` of every pair ``(m, n)``, ``m < n`` in the order of
    :func:`afdmpc.discrimination.pairs`, divided by the largest (all ones when not finite)."""
    p = np.asarray(diagnosis.probabilities, dtype=float)
    N = p.shape[0]
    iu = np.triu_indices(N, k=1)
    if not np.all(np.isfinite(p)) or N < 2:
        return np.ones(iu[0].shape[0])
    w = p[iu[0]] * p[iu[1]]
    top = float(w.max()) if w.size else 0.0
    if not top > 0.0:
        return np.ones(w.shape[0])
    out: NDArray[np.float64] = w / top
    return out


def _positive(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not (
            math.isfinite(float(value)) and float(value) > 0.0):
        raise SettingsError(f"must be a positive finite number or None, got {value!r}", field=name)
    return float(value)


def excitation_weight(
    diagnosis: Diagnosis,
    rho_max: float,
    *,
    budget: float | None = None,
    premium: float | None = None,
    premium_weight: float | None = None,
    cutoff: float = WEIGHT_CUTOFF,
) -> float:
    """The weight ``rho_J`` of (13) for the next step: ``rho_max * max(A, D, M)``, within the budget
    (``A`` :func:`ambiguity`, ``D`` :func:`evidence_deficit`, ``M`` :func:`misfit`).

    Parameters
    ----------
    diagnosis
        The current diagnosis.
    rho_max
        The weight at full ambiguity (``>= 0``, finite).
    budget
        The tracking premium per step the excitation may cost (``> 0``), or None for no cap.
    premium
        A premium measured so far (``J(u_applied) - J(u_plain)``, a running mean), used with
        ``budget``; ignored without it.
    premium_weight
        The weight at which ``premium`` was paid (a running root mean square); None: the
        weight this call schedules (the premium was measured at the same weight).
    cutoff
        Weights below ``cutoff * rho_max`` are 0.

    Returns
    -------
    float
        ``rho_J >= 0``.
    """
    if isinstance(rho_max, bool) or not isinstance(rho_max, (int, float)) or not (
            math.isfinite(rho_max) and rho_max >= 0.0):
        raise SettingsError(f"must be a finite number >= 0, got {rho_max!r}", field="rho_max")
    share = min(1.0, max(ambiguity(diagnosis), evidence_deficit(diagnosis), misfit(diagnosis)))
    if share < cutoff:
        return 0.0
    rho = float(rho_max) * share
    if budget is not None:
        budget = _positive(budget, "budget")
        if premium is not None and math.isfinite(premium) and premium > 0.0:
            at = rho if premium_weight is None else float(premium_weight)
            if at > 0.0 and math.isfinite(at):
                curvature = premium / (at * at)  # premium ~ c rho^2
                rho = min(rho, math.sqrt(budget / curvature))
    return rho


class ExcitationScheduler:
    """The weight of (13) at every step for ``rho_j = "auto"``, and the premium it has cost.

    With a budget ``b``, two caps: the weight whose premium is ``b`` by the measured curvature
    (:func:`excitation_weight`), and an account credited with ``b`` per step (at most ``memory``
    steps' worth saved) and debited with every premium paid, with no excitation while it is
    overdrawn.  The account holds the premium to the budget whatever its shape: over ``T`` steps
    the premiums sum to at most ``b (T + memory)`` plus the one premium that overdrew it
    (``spent <= budget * (steps + memory) + largest``).  The curvature cap alone would not: the
    optimum of (13) is not a smooth function of the weight (a weight can tip it into another
    basin, for instance where ``J`` is nearly flat in some input direction), so the premium is
    not always ``c rho^2``.

    With a ``floor`` ``f`` (``excitation_floor``), the weight is at least ``f * rho_max`` once a
    mode is declared (the module's derivation: the constant weight that spends a tracking budget
    evenly, given as a share of ``rho_max``); before the first declaration the deficit is 1 and the
    weight ``rho_max`` anyway.  With a floor the weight is never zero once a mode is declared, so
    the relaxation is solved at every step.  A budget's account (above) still holds the total,
    floor included: while it is overdrawn the weight is zero.

    Parameters
    ----------
    rho_max
        The weight at full ambiguity.
    budget
        Tracking premium per step the excitation may cost (None: no cap).
    memory
        Steps over which the premium and the weight are averaged (an exponential mean).
    floor
        The probing floor as a share of ``rho_max``, in ``(0, 1]`` (None: no floor, the schedule
        of :func:`excitation_weight` alone).
    """

    def __init__(self, rho_max: float, budget: float | None = None, memory: int = 20,
                 floor: float | None = None) -> None:
        if isinstance(rho_max, bool) or not isinstance(rho_max, (int, float)) or not (
                math.isfinite(rho_max) and rho_max >= 0.0):
            raise SettingsError(f"must be a finite number >= 0, got {rho_max!r}", field="rho_j_max")
        self.rho_max = float(rho_max)
        self.budget = None if budget is None else _positive(budget, "excitation_budget")
        if floor is not None:
            floor = _positive(floor, "excitation_floor")
            if floor > 1.0:
                raise SettingsError(f"must be in (0, 1] (a share of rho_max) or None, got {floor!r}",
                                    field="excitation_floor")
        self.floor = floor
        self._alpha = 1.0 / max(1, int(memory))
        self.reset()

    def reset(self) -> None:
        self._premium = math.nan  # running mean of the premium of the excited steps
        self._rho2 = math.nan  # running mean of rho^2 of the same steps
        self._memory = 1.0 / self._alpha
        # the budget's account: credited with the budget at every step (at most `memory` steps'
        # worth saved), debited with every premium paid; no excitation while it is overdrawn
        self.credit = 0.0 if self.budget is None else self.budget * self._memory
        self.spent = 0.0
        self.largest = 0.0
        self.steps = 0

    def weight(self, diagnosis: Diagnosis | None) -> float:
        """The weight of the next step (``rho_max`` without a diagnosis); call once per step."""
        self.steps += 1
        if self.budget is not None:
            self.credit = min(self.credit + self.budget, self.budget * self._memory)
            if self.credit < 0.0:
                return 0.0
        if diagnosis is None:
            return self.rho_max
        at = math.sqrt(self._rho2) if math.isfinite(self._rho2) else None
        rho = excitation_weight(diagnosis, self.rho_max, budget=self.budget,
                                premium=None if at is None else self._premium, premium_weight=at)
        if self.floor is not None and diagnosis.declared is not None:
            return max(rho, self.floor * self.rho_max)
        return rho

    def record(self, rho: float, premium: float) -> None:
        """Take the premium ``J(u_applied) - J(u_plain)`` a step with weight ``rho > 0`` paid."""
        if not (rho > 0.0 and math.isfinite(rho) and math.isfinite(premium)):
            return
        premium = max(0.0, premium)
        self.credit -= premium
        self.spent += premium
        self.largest = max(self.largest, premium)
        if math.isnan(self._premium):
            self._premium, self._rho2 = premium, rho * rho
        else:
            a = self._alpha
            self._premium += a * (premium - self._premium)
            self._rho2 += a * (rho * rho - self._rho2)

    @property
    def premium(self) -> float:
        """The running mean premium of the excited steps (NaN before any)."""
        return self._premium
