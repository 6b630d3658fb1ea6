r"""Diagnosis: mode probabilities and a declared mode with a false-alarm rate the user sets.

The identification (eqs. 2-3) fits every mode of the bank to a sliding window.  Overlapping
windows share their samples, so their fits are not independent evidence and their likelihoods
must not be multiplied.  This module turns the fits into evidence that *is* (nearly)
independent from one sample to the next, the one-step prediction errors, and feeds it to a
multiple-model filter (the probabilities) and to a bank of CUSUM tests (the decision).  The
user guide (``docs/guide/diagnosis.rst``) gives the derivation at length; in short:

**Evidence.** The fit computed at sample ``t`` (window ``t-L .. t-1``) gives every mode's state
estimate :math:`\hat x_n(t)`, hence a prediction of the sample not yet in the window,

.. math::

    e_n(t) = y(t) - C_n \hat x_n(t) - D_n u(t) .

Under mode ``n`` with white Gaussian disturbances of standard deviation :math:`\sigma`, and when
the fitted initial state is not on the ball of (2), :math:`e_n(t) = D_d d(t) + g_n' \mathbf d`
is a linear function of the disturbances, with
:math:`g_n' = -C A^L W^+ Q' + C P_d (I - Q (I - W W^+) Q')` (``W``, ``Q`` as in
:mod:`afdmpc.identification`, ``P_d`` the columns :math:`A^{L-1-k} E`), so

.. math::

    e_n(t) \sim \mathcal N(0, \sigma^2 q_n), \qquad q_n = D_d^2 + \|g_n\|^2
    = D_d^2 (1 + h_n),

``h_n`` the leverage of the fitted initial state (:func:`prediction_variance`).  ``q_n`` depends
on the model, ``L`` and which samples of the window are missing only: it is computed once per
mode and window length.  Successive errors share no new sample and are nearly uncorrelated
(their residual correlation is negative, which makes the bound below conservative).

**Probabilities** (the HMM forward recursion, or discrete Wonham filter).  With a Markov prior
that leaves the mode with probability ``q`` per sample (``change_prior``), evenly to the others,

.. math::

    p_n(t) \propto \ell_n(t) \sum_m \pi_{mn} p_m(t-1), \qquad
    \pi_{nn} = 1 - q, \quad \pi_{mn} = q / (N - 1),

with :math:`\ell_n(t)` the predictive density of :math:`e_n(t)`: Gaussian with variance
:math:`\sigma^2 q_n` when the user gives :math:`\sigma`; Student-t with :math:`\nu = n_\sigma - 1`
degrees of freedom and scale :math:`\hat\sigma^2 q_n` when :math:`\sigma` is estimated from
:math:`n_\sigma` errors (the predictive of a Gaussian sample whose variance is estimated from
:math:`n_\sigma` others), which tends to the Gaussian as the estimate firms up.

**Decision** (CUSUM; Basseville and Nikiforov, *Detection of Abrupt Changes*, 1993, sections
2.2 and 7.1).  For every ordered pair the CUSUM of the log-likelihood ratios, kept in
:math:`[0, h]`,

.. math::

    S_{mn}(t) = \min\Bigl(h,\ \max\bigl(0,\ S_{mn}(t-1)
    + \min(\log \ell_m(t) - \log \ell_n(t),\ c)\bigr)\Bigr),

and mode ``m`` is declared at a sample where :math:`\min_{n \ne m} S_{mn} = h` (it explains the
data better than every other mode); the declaration then holds until another mode does the same
(the hysteresis).  A false alarm under mode ``n`` needs :math:`S_{mn}` to reach ``h`` for some
``m``, and each :math:`S_{mn}` is, up to that time, the CUSUM of a likelihood ratio, so Lorden's
bound gives a mean time between false alarms of at least :math:`e^h / (N - 1)`: the threshold

.. math::

    h = \log\bigl((N - 1)\,\mathrm{ARL}_0\bigr)

keeps it at least ``false_alarm_mtbf`` = :math:`\mathrm{ARL}_0` samples.  Capping one sample's
ratio at :math:`c = h / k` (``min_evidence = k``) keeps the bound (it only lowers the
likelihood ratio) and means that no fewer than ``k`` samples, hence no single outlier, can
change a declaration.  Capping the statistics at ``h`` changes nothing before they reach it;
it gives :math:`S_{mn} + S_{nm} \le h`, so that at most one mode qualifies at any sample (no
flicker), and it makes the decisions monotone in ``h``: the statistics for a larger ``h``
exceed those for a smaller one by at most the difference of the thresholds, so every sample at
which a mode qualifies under the larger threshold qualifies it under the smaller one too, and a
stricter target never gives more false alarms on the same data.

**Misfit** (Shiryaev's Bayesian test; Basseville and Nikiforov, chapter 2, Bayes-type
algorithms). The CUSUM compares the modes with one another: it moves only when a rival explains
the new samples *better*. Right after a switch the rivals' fits still hold samples from before
it (their windows are spoilt for up to ``T_b`` samples), while the declared mode's own errors
already show that it no longer fits. A second test reads those directly: under the declared mode
``d`` its standardised error :math:`z_d(t)` (``scaled_errors``) is about
:math:`\mathcal N(0, I_p)`; the alternative is a variance grown by a factor :math:`v > 1`, with the log-likelihood
ratio :math:`\tfrac12 (1 - 1/v) \|z_d\|^2 - \tfrac p2 \log v` (capped at ``h / min_evidence`` as
the CUSUM's). With the same geometric prior ``q`` of a change per sample as the probabilities,
Shiryaev's posterior odds of a change since ``d`` was declared follow

.. math::

    R(t) = \frac{R(t-1) + q}{1 - q}\, \Lambda_d(t), \qquad
    \mathrm{misfit}(t) = \frac{R(t)}{1 + R(t)},

restarted at 0 at every new declaration (a missing sample takes the prior step only).  The
alternative is not tuned: ``v`` (:func:`misfit_variance`) is the variance increase whose expected
evidence, the Kullback-Leibler divergence :math:`\tfrac p2 (v - 1 - \log v)` per sample, over one
identification window of ``T_b`` samples takes the posterior from its prior ``q`` to even odds,
:math:`\tfrac p2 (v - 1 - \log v)\, T_b = \log((1 - q)/q)` (``v = 3.69`` for ``q = 1e-3``,
``T_b = 10``, one output): the smallest misfit that the test finds within the time the bank's
own test needs to see a switch.  The misfit enters no decision (it cannot raise a false alarm);
the excitation schedule (:mod:`afdmpc.excitation`) reads it.  While the noise level is estimated
the ratio is that of the Student-t predictive densities with scales 1 and ``v`` (``nu`` degrees of
freedom, as the probabilities'), :math:`\tfrac{\nu + p}{2} \bigl(\log(1 + \|z_d\|^2/\nu) - \log(1 +
\|z_d\|^2 / (v \nu))\bigr) - \tfrac p2 \log v`: the heavier tails of a young estimate do not read
as a misfit; and the level ``z_d`` is measured against is the estimate's upper 99 % confidence
bound, ``c(n)`` times the estimate (:func:`misfit_level_factors`; 2.7 at 14 errors, 1.6 at 50,
1.07 at 2,000): a level that starts low by chance (the median of 14 errors is below 0.46 of the
true level in about 1.4 % of runs) would otherwise read the true noise as a variance increase
for as long as the estimate takes to catch up.

**Noise level.** Given, or estimated online as :math:`\hat\sigma = \mathrm{median}|z| / 0.6745`
over the last ``noise_window`` standardised errors :math:`z = e_s(t) / \sqrt{q_s}` of the
*selected* mode ``s`` of (3) (whose choice does not depend on :math:`\hat\sigma`, so the estimate
cannot feed back on itself), never below ``noise_floor`` times the largest :math:`|y|` seen.
A median ignores any minority of outliers (transients after a switch, glitches); since a glitch
also spoils the ``T_b`` fits whose window holds it, an error beyond 5 standard deviations
(the Student-t quantile of the same tail probability while the estimate is young,
:func:`outlier_thresholds`) leaves out the errors of the next ``T_b`` samples too (unless nearly every error
is left out for ``4 T_b`` samples in a row: then the level itself has moved and the data are
taken).  Missing samples simply contribute nothing.

Missing samples (non-finite ``y``) and windows that cannot identify every mode's state (shorter
than the state, or a fit whose state is not finite) bring no evidence: the probabilities take
the prior step only, the statistics stay, and everything stays finite.

**Several inputs and outputs.** For a bank of models with ``m`` inputs and ``p`` outputs the
prediction error :math:`e_n(t)` is a ``p``-vector and, with a disturbance of standard deviation
:math:`\sigma_j` on channel ``j`` (``noise_sigma`` a number or one per output),

.. math::

    e_n(t) \sim \mathcal N(0, \Sigma_n), \qquad
    \Sigma_n = D_d \Sigma D_d' + G_n (I_L \otimes \Sigma) G_n', \quad
    \Sigma = \operatorname{diag}(\sigma_j^2),

``G_n`` the map of the window's disturbances to the error
(:func:`afdmpc.identification.prediction_gain`, the block form of ``g_n``).  The likelihood is
the multivariate Gaussian (Student-t with :math:`\nu` degrees of freedom while the levels are
estimated) of :math:`e_n` with covariance :math:`\Sigma_n`; the CUSUM, the probabilities and
the threshold are unchanged.  An estimated level is one per output, the median of
:math:`|e_{s,j}| / \sqrt{(\Sigma_s)_{jj}}` computed with unit levels (exact when every output
has the same level; otherwise the leverage part of :math:`\Sigma_s`, small for ``T_b`` well
above the state dimension, mixes the levels of the other outputs in).  A sample with a missing
entry on some output brings no evidence (the fits of the next windows use its other entries).

Timing and cost: :meth:`Diagnoser.update` takes the fit computed at sample ``t`` and the output
``y(t)`` measured after it (and ``u(t)`` when a mode has a direct feedthrough ``D``); in a
control loop that is the previous step's fit and the measurement the current step receives.
An update costs a few small array operations (``O(N^2)``, in place where no result shares
the array); the memory is fixed at construction
(``O(N^2 + noise_window)``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields
from typing import Any, cast

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from .errors import AfdmpcError, ProblemError, SettingsError
from .identification import Identification, IdentificationSettings, Identifier, prediction_gain
from .identification import _readonly as _frozen  # one read-only copy helper for both modules
from .models import LTIModel, ModelBank

__all__ = [
    "DiagnosisSettings",
    "Diagnosis",
    "Diagnoser",
    "DiagnosisTrace",
    "prediction_variance",
    "cusum_threshold",
    "misfit_variance",
    "outlier_thresholds",
    "misfit_level_factors",
    "MISFIT_LEVEL_CONFIDENCE",
    "diagnose",
]

_EPS = np.finfo(float).eps
#: ``Phi^{-1}(3/4)``: the median of ``|z|`` for a standard normal ``z``.
_MEDIAN_ABS_NORMAL = 0.6744897501960817
#: A standardised error beyond this many standard deviations is an outlier (of a known level;
#: with an estimated level, the Student-t quantile of the same tail probability,
#: :func:`outlier_thresholds`).
_OUTLIER_Z = 5.0


@functools.lru_cache(maxsize=8)
def outlier_thresholds(n_max: int) -> NDArray[np.float64]:
    r"""``out[n]``: the outlier threshold on ``|z| / sigma_hat`` when ``sigma_hat`` rests on ``n``
    errors, for ``n = 0 .. n_max``: the quantile of a Student-t with ``n - 1`` degrees of freedom
    (those of the likelihood) whose two-sided tail probability is a normal's beyond
    :data:`_OUTLIER_Z`, :math:`2 (1 - \Phi(5)) = 5.7 \cdot 10^{-7}`; ``inf`` below two errors.

    A threshold of 5 estimated standard deviations from a handful of errors would call the true
    level an outlier whenever the first errors happen to be small (the median of three is below a
    fifth of the level in about 3 % of runs), and the gate would then keep the estimate there.
    The quantile is about 1,300 at 2 degrees of freedom, 11 at 10, 5.3 at 100 and tends to 5."""
    import scipy.special  # (not scipy.stats: its import alone takes about half a second)

    out = np.full(n_max + 1, math.inf)
    if n_max >= 2:
        dof = np.arange(1, n_max, dtype=float)
        tail = scipy.special.ndtr(-_OUTLIER_Z)  # one side, computed in the lower tail (no 1 - p)
        out[2:] = -scipy.special.stdtrit(dof, tail)
    out.setflags(write=False)  # shared between diagnosers (cached)
    return out


#: Confidence of the upper bound on an estimated noise level that the misfit test compares with
#: (:func:`misfit_level_factors`).
MISFIT_LEVEL_CONFIDENCE = 0.99


@functools.lru_cache(maxsize=8)
def misfit_level_factors(n_max: int) -> NDArray[np.float64]:
    r"""``out[n]``: the factor ``c(n) >= 1`` for which ``sigma <= c(n) sigma_hat`` with confidence
    :data:`MISFIT_LEVEL_CONFIDENCE` when ``sigma_hat = median|z| / 0.6745`` rests on ``n`` errors
    ``z ~ N(0, sigma^2)``, for ``n = 0 .. n_max`` (1 below two errors).

    With ``k = ceil(n / 2)``, ``F(median / sigma)`` is the ``k``-th order statistic of ``n``
    uniforms, ``Beta(k, n - k + 1)`` (``F`` the half-normal distribution; for an even ``n`` the
    median is at least the ``k``-th, so the bound is conservative), hence
    ``c(n) = 0.6745 / F^{-1}(B_{1 - confidence}(k, n - k + 1))``: 2.7 for 14 errors, 1.6 for 50,
    1.2 for 200, 1.07 for 2,000.  The misfit test reads the declared mode's errors against the
    level times ``c(n)``: a level estimated from few errors is low by chance often enough (the
    median of 14 is below 0.46 of the level in about 1.4 % of runs) that the test would otherwise
    read the true noise as a misfit for tens of samples, and the excitation schedule would pay
    for it (:mod:`afdmpc.excitation`)."""
    import scipy.special

    out = np.ones(n_max + 1)
    if n_max >= 2:
        n = np.arange(2, n_max + 1, dtype=float)
        k = np.ceil(0.5 * n)
        u = scipy.special.betaincinv(k, n - k + 1.0, 1.0 - MISFIT_LEVEL_CONFIDENCE)
        out[2:] = np.maximum(1.0, _MEDIAN_ABS_NORMAL / scipy.special.ndtri(0.5 * (1.0 + u)))
    out.setflags(write=False)  # shared between diagnosers (cached)
    return out


#: Measurements beyond this magnitude are glitches, treated as missing (as the controller does).
_Y_LIMIT = 1e100
#: The misfit odds are kept below this (a posterior of 1 - 1e-12): finite whatever the data.
_ODDS_LIMIT = 1e12


# ---------------------------------------------------------------------- settings
def _number(value: Any, name: str) -> float:
    if (isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))
            or isinstance(value, np.timedelta64)):
        raise SettingsError(f"expected a number, got {value!r}", field=name)
    try:
        return float(value)
    except OverflowError:  # an integer beyond a float: as large as a float can say
        return math.inf if value > 0 else -math.inf


def _integer(value: Any, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or isinstance(value, np.timedelta64):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise SettingsError(f"expected an integer, got {value!r}", field=name)
    if value < minimum:
        raise SettingsError(f"must be at least {minimum}, got {value}", field=name)
    return int(value)


@dataclass(frozen=True)
class DiagnosisSettings:
    """Settings of the diagnosis, checked at construction (see the module docstring).

    Attributes
    ----------
    noise_sigma
        Standard deviation :math:`\\sigma` of the disturbance ``d`` of eq. (1) (for ``H = I`` the
        measurement noise on ``y``), in the units of ``y``; ``None`` (default) estimates it
        online.  ``0`` means noiseless data: the floor ``noise_floor`` is then used.  With
        ``p`` outputs a number (every output) or a list of ``p`` numbers.
    change_prior
        Prior probability that the mode changes between two samples, in ``(0, 1)``; it enters
        the probabilities only, not the decisions.  Default ``1e-3``.
    false_alarm_mtbf
        The target mean time between false alarms, in samples (``ARL_0`` of the CUSUM), > 1.
        The threshold is ``h = log((N - 1) * false_alarm_mtbf)`` (Lorden's bound).
        Default ``1e4``.
    min_evidence
        The least number of samples whose evidence can change a declaration (one sample's
        log-likelihood ratio is capped at ``h / min_evidence``), >= 1.  Default 2: no single
        outlier can declare a mode.
    initial_mode
        The mode declared before any evidence (``None``, the default: undecided).  It also
        sets the initial probabilities (``1 - change_prior`` on it; uniform when ``None``).
    noise_window
        Number of recent standardised errors the noise estimate uses (its median), >= 1.
        Default 2000 (relative standard error ``1.17 / sqrt(2000)``, about 2.6 %).
    noise_min_samples
        Errors needed before the estimated noise level is used (until then no evidence is
        taken), >= 2.  Default 3.
    noise_floor
        Relative floor of the noise level: the level used is at least ``noise_floor`` times the
        largest ``|y|`` seen so far (``noise_floor`` itself before any nonzero ``y``), > 0.
        Default ``1e-9``: far below any sensor's noise, far above the round-off of a fit
        (about ``1e-15`` relative), so that a noiseless run neither divides by zero nor reads
        round-off as evidence of a fault.
    """

    noise_sigma: float | tuple[float, ...] | None = None
    change_prior: float = 1e-3
    false_alarm_mtbf: float = 1e4
    min_evidence: int = 2
    initial_mode: int | None = None
    noise_window: int = 2000
    noise_min_samples: int = 3
    noise_floor: float = 1e-9

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if isinstance(self.noise_sigma, np.ndarray) and self.noise_sigma.ndim == 0:
            set_(self, "noise_sigma", self.noise_sigma.item())
        if isinstance(self.noise_sigma, list | tuple | np.ndarray):  # one per output
            levels = tuple(_number(v, f"noise_sigma[{i}]") for i, v in enumerate(self.noise_sigma))
            if not levels or not all(math.isfinite(v) and v >= 0.0 for v in levels):
                raise SettingsError(f"expected finite levels >= 0, one per output, got {list(levels)}",
                                    field="noise_sigma")
            set_(self, "noise_sigma", levels)
        elif self.noise_sigma is not None:
            sigma = _number(self.noise_sigma, "noise_sigma")
            if not (math.isfinite(sigma) and sigma >= 0.0):
                raise SettingsError(f"must be finite and >= 0 (or None to estimate it), got {sigma}",
                                    field="noise_sigma")
            set_(self, "noise_sigma", sigma)
        prior = _number(self.change_prior, "change_prior")
        if not 0.0 < prior < 1.0:
            raise SettingsError(f"must lie in (0, 1), got {prior}", field="change_prior")
        set_(self, "change_prior", prior)
        mtbf = _number(self.false_alarm_mtbf, "false_alarm_mtbf")
        if not (mtbf > 1.0 and math.isfinite(mtbf)):
            raise SettingsError(f"must be a finite number of samples > 1, got {mtbf}", field="false_alarm_mtbf")
        set_(self, "false_alarm_mtbf", mtbf)
        set_(self, "min_evidence", _integer(self.min_evidence, "min_evidence", 1))
        if self.initial_mode is not None:
            set_(self, "initial_mode", _integer(self.initial_mode, "initial_mode", 0))
        set_(self, "noise_window", _integer(self.noise_window, "noise_window", 1))
        set_(self, "noise_min_samples", _integer(self.noise_min_samples, "noise_min_samples", 2))
        floor = _number(self.noise_floor, "noise_floor")
        if not (math.isfinite(floor) and floor > 0.0):
            raise SettingsError(f"must be positive and finite, got {floor}", field="noise_floor")
        set_(self, "noise_floor", floor)

    def as_dict(self) -> dict[str, Any]:
        """The settings as a flat dict (for summaries)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def cusum_threshold(n_modes: int, false_alarm_mtbf: float) -> float:
    """The CUSUM threshold ``h = log((N - 1) ARL_0)`` that keeps the mean time between false alarms
    at least ``false_alarm_mtbf`` samples (Lorden's bound, union over the ``N - 1`` rivals).

    ``inf`` for a bank of one mode (there is nothing to decide).
    """
    if n_modes < 2:
        return math.inf
    return math.log((n_modes - 1) * float(false_alarm_mtbf))


def misfit_variance(change_prior: float, window: int, n_outputs: int = 1) -> float:
    r"""The variance ratio ``v > 1`` of the misfit test's alternative (module docstring).

    The root of :math:`\tfrac{p}{2}(v - 1 - \log v)\, T_b = \log\bigl((1 - q) / q\bigr)`: the
    increase of the declared mode's error variance whose expected evidence (the Kullback-Leibler
    divergence of :math:`\mathcal N(0, v I_p)` from :math:`\mathcal N(0, I_p)`, per sample) over
    one identification window of ``T_b`` samples takes the posterior of a change from its prior
    ``q`` (``change_prior``) to even odds.
    """
    q = float(change_prior)
    target = 2.0 * math.log((1.0 - q) / q) / (float(window) * int(n_outputs))
    if not target > 0.0:  # q >= 1/2: any increase is worth a look; the test's weakest alternative
        return 1.0 + 1e-6
    lo, hi = 1.0, 2.0
    while hi - 1.0 - math.log(hi) < target:
        hi *= 2.0
    for _ in range(100):  # bisection: v - 1 - log v is increasing for v > 1
        mid = 0.5 * (lo + hi)
        if mid - 1.0 - math.log(mid) < target:
            lo = mid
        else:
            hi = mid
    return hi


# ---------------------------------------------------------------------- the prediction variance
def prediction_variance(model: LTIModel, window: int, observed: ArrayLike | None = None) -> float:
    r"""``q`` with :math:`\operatorname{Var} e(t) = \sigma^2 q` for the one-step prediction error.

    ``e(t) = y(t) - C x_hat(t) - D u(t)`` of the fit (2) of ``model`` over a window of length
    ``window`` ending at ``t - 1``, when the data come from ``model`` with white disturbances of
    variance :math:`\sigma^2` and the fitted initial state lies inside the ball of (2):

    .. math::

        q = D_d^2 + \|g\|^2, \qquad
        g' = -C A^L W^+ Q' + C P_d \bigl(I - Q (I - W W^+) Q'\bigr),

    with ``H_o' = Q R`` (``H_o`` the rows of ``H_L`` at the observed samples), ``W = R^{-T} F_o``
    and ``P_d = [A^{L-1} E, .., E]``.  ``q / D_d^2 - 1`` is the leverage of the fitted state.

    Parameters
    ----------
    model
    window
        ``L >= 1``.
    observed
        Boolean mask of the window's observed samples (default: all).

    Returns
    -------
    float
        ``q``; ``inf`` when the observed samples do not determine the state (``W`` has rank
        below ``n``), so that the prediction carries an unbounded error.
    """
    L = int(window)
    if L < 1:
        raise ProblemError(f"must be at least 1, got {window}", field="window")
    if observed is None and model.D_d == 1.0 and model.B.ndim == 1 and not model.E.any():
        q = _identity_disturbance_variance(model, L)
        if q is not None:
            return q
    lifted = model.lift(L, warn=False)
    if observed is None:
        mask = np.ones(L, dtype=bool)
    else:
        mask = np.asarray(observed, dtype=bool)
        if mask.shape != (L,):
            raise ProblemError(f"expected shape ({L},), got {mask.shape}", field="observed")
    n = model.n_states
    if int(mask.sum()) < n:
        return math.inf
    F_o, H_o = lifted.F[mask], lifted.H[mask]
    Q, R = scipy.linalg.qr(H_o.T, mode="economic")  # H_o' = Q R
    W = scipy.linalg.solve_triangular(R, F_o, trans="T", lower=False)
    U, s, Vt = scipy.linalg.svd(W, full_matrices=False)
    if s.size < n or not s[0] > 0.0 or s[-1] <= max(W.shape) * _EPS * s[0]:
        return math.inf
    W_pinv = Vt.T @ (U.T / s[:, None])
    power = np.eye(n)
    P_d = np.empty((n, L))
    for k in range(L - 1, -1, -1):
        P_d[:, k] = power @ model.E
        power = power @ model.A
    g = -(model.C @ power @ W_pinv) @ Q.T
    if np.any(model.E):
        QU = Q @ U
        g = g + (model.C @ P_d) @ (np.eye(L) - Q @ Q.T + QU @ QU.T)
    with np.errstate(over="ignore"):  # a D_d near the float limit: an infinite variance, like the case above
        return float(np.square(np.float64(model.D_d)) + g @ g)


#: The LAPACK SVD of :func:`_identity_disturbance_variance` and its workspace size per shape.
_GESDD, _GESDD_LWORK = scipy.linalg.get_lapack_funcs(("gesdd", "gesdd_lwork"), (np.zeros((1, 1)),))
_GESDD_WORK: dict[tuple[int, int], int] = {}


def _identity_disturbance_variance(model: LTIModel, L: int) -> float | None:
    """:func:`prediction_variance` of a SISO model with ``H_L = I`` (``E = 0``, ``D_d = 1``), complete window.

    The same value bit for bit, without what the general formula spends on ``H_L = I``: the QR
    of ``H_L' = I`` is ``Q = R = I`` exactly (every Householder reflector is the identity), so
    ``W = F_L`` and ``g' = -C A^L W^+``; ``F_L`` and ``A^L`` come from one loop of the products
    that :meth:`~afdmpc.models.LTIModel.lift` and the general path form, and the SVD is the same
    LAPACK routine called directly.  None where the general path must decide (an SVD that fails,
    a non-finite product).
    """
    A, C = model.A, model.C
    n = A.shape[0]
    if L < n:
        return math.inf
    F = np.empty((L, n))
    power = np.eye(n)
    for k in range(L):  # ndarray.dot: the BLAS call of ``@`` (bit for bit) at half the overhead
        F[k] = C.dot(power)
        power = power.dot(A)
    lwork = _GESDD_WORK.get((L, n))
    if lwork is None:
        work, info = _GESDD_LWORK(L, n, compute_uv=1, full_matrices=0)
        if info != 0:
            return None
        lwork = _GESDD_WORK.setdefault((L, n), max(int(work.real), 1))
    U, s, Vt, info = _GESDD(F, compute_uv=1, lwork=lwork, full_matrices=0)
    if info != 0 or not math.isfinite(s.sum()):
        return None
    if s.size < n or not s[0] > 0.0 or s[-1] <= L * _EPS * s[0]:
        return math.inf
    W_pinv = Vt.T.dot(U.T / s[:, None])
    g = -(C.dot(power).dot(W_pinv))
    gg = g.dot(g)
    if not math.isfinite(gg):
        return None
    return float(np.square(np.float64(1.0)) + gg)


_TRTRS = scipy.linalg.get_lapack_funcs("trtrs", (np.zeros((1, 1)),))


def _solve_lower(factor: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``scipy.linalg.solve_triangular(factor, b, lower=True)`` by the same LAPACK call, without its validation."""
    if not (np.isfinite(factor).all() and np.isfinite(b).all()):
        raise ValueError("array must not contain infs or NaNs")
    if factor.flags.f_contiguous:
        x, info = _TRTRS(factor, b, lower=1, trans=0, unitdiag=0)
    else:  # as scipy: the transposed system, since trtrs expects Fortran ordering
        x, info = _TRTRS(factor.T, b, lower=0, trans=1, unitdiag=0)
    if info > 0:
        raise np.linalg.LinAlgError(f"singular matrix: resolution failed at diagonal {info - 1}")
    if info < 0:
        raise ValueError(f"illegal value in {-info}-th argument of internal trtrs")
    return x


def _vector(value: Any, count: int) -> NDArray[np.float64]:
    """``value`` as ``count`` floats (NaN for what is no real number; a number on one channel)."""
    try:
        raw = np.asarray(value)
        if raw.dtype.kind not in "biuf" or raw.size != count:
            return np.full(count, math.nan)
        with np.errstate(all="ignore"):
            return raw.astype(float).reshape(count)
    except (TypeError, ValueError, OverflowError):
        return np.full(count, math.nan)


def _median(values: NDArray[np.float64]) -> float:
    """The median of a short or long sample, cheaply (sorting small ones in Python)."""
    n = values.shape[0]
    if n <= 64:
        ordered = sorted(values.tolist())
        half = n // 2
        return ordered[half] if n % 2 else 0.5 * (ordered[half - 1] + ordered[half])
    return float(np.median(values))


# ---------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class Diagnosis:
    """The diagnosis after one sample (see the module docstring).

    Attributes
    ----------
    sample
        Index of the sample whose measurement was processed last (updates since the last
        reset, minus one).
    probabilities : ndarray, shape (N,)
        Posterior probability of every mode (finite, summing to one).
    declared
        The declared mode (index into the bank), or None while undecided.
    declared_since
        The sample at which the current declaration was made (None while undecided; -1 for an
        ``initial_mode``).
    noise_sigma
        The noise level used (given, or the estimate with its floor); NaN while the estimate
        has fewer than ``noise_min_samples`` errors.  With ``p`` outputs an ndarray ``(p,)``.
    statistics : ndarray, shape (N,)
        The CUSUM evidence of every mode against its closest rival, ``min_{n != m} S_mn``;
        mode ``m`` is declared when it reaches ``threshold``.
    threshold
        ``h = log((N - 1) * false_alarm_mtbf)``.
    prediction_errors : ndarray, shape (N,) or (N, p)
        ``e_n = y - C_n x_hat_n - D_n u`` of this sample (NaN when it brought no evidence).
    scaled_errors : ndarray, shape (N,) or (N, p)
        ``e_n / (sigma sqrt(q_n))``: about standard normal under the true mode (NaN when no
        evidence); with ``p`` outputs the whitened ``L_n^{-1} e_n`` (``L_n L_n' = Sigma_n``).
    updated
        True when this sample entered the probabilities and statistics.
    misfit
        Posterior probability that the declared mode has stopped explaining the data since it
        was declared (the one-sided test on its own standardised errors, :func:`misfit_variance`
        and the module docstring); 0 while undecided or for a bank of one mode.
    """

    sample: int
    probabilities: NDArray[np.float64]
    declared: int | None
    declared_since: int | None
    noise_sigma: Any  # float, or ndarray (p,)
    statistics: NDArray[np.float64]
    threshold: float
    prediction_errors: NDArray[np.float64]
    scaled_errors: NDArray[np.float64]
    updated: bool
    misfit: float = 0.0

    @property
    def N(self) -> int:
        return int(self.probabilities.shape[0])


# ---------------------------------------------------------------------- the diagnoser
class Diagnoser:
    """Mode probabilities and declared mode, one :meth:`update` per sample.

    Parameters
    ----------
    bank
        The modes (as given to the identification).
    settings
        :class:`DiagnosisSettings` (default: all defaults).
    window
        ``T_b``, the identification's longest window: the prediction variances ``q_n`` of
        every mode and every ``L = 1 .. T_b`` are computed here, once.
    """

    def __init__(self, bank: ModelBank, settings: DiagnosisSettings | None = None, *, window: int) -> None:
        if not isinstance(bank, ModelBank):
            raise SettingsError(f"expected a ModelBank, got {type(bank).__name__}", field="bank")
        settings = DiagnosisSettings() if settings is None else settings
        if not isinstance(settings, DiagnosisSettings):
            raise SettingsError(f"expected DiagnosisSettings, got {type(settings).__name__}", field="settings")
        window = _integer(window, "window", 1)
        if settings.initial_mode is not None and settings.initial_mode >= bank.N:
            raise SettingsError(f"{settings.initial_mode} is not a mode of a bank of {bank.N} modes",
                                field="initial_mode")
        self.bank = bank
        self.settings = settings
        self._outlier_z = outlier_thresholds(settings.noise_window)
        self._misfit_level2 = misfit_level_factors(settings.noise_window) ** 2
        self.window = window
        N = bank.N
        self._N = N
        self._models = bank.models
        self._block = not all(model.is_siso for model in self._models)
        self._n_out, self._n_in = bank.n_outputs, bank.n_inputs
        self._D = np.array([m.D for m in self._models])
        self._uses_input = bool(np.any(self._D != 0.0))
        if self._block:
            self._init_block(settings)
        else:
            given = settings.noise_sigma
            if isinstance(given, tuple):
                if len(given) != 1:
                    raise SettingsError(f"expected a number or one level per output (1), got {len(given)}",
                                        field="noise_sigma")
                given = given[0]
            self._given: Any = given
            # _q[L, n]: prediction variance factor of mode n after a complete window of length L
            self._q = np.full((window + 1, N), math.inf)
            for n, model in enumerate(self._models):
                for L in range(1, window + 1):
                    self._q[L, n] = prediction_variance(model, L)
            self._q_ok = np.all(np.isfinite(self._q), axis=1)
        self.threshold = cusum_threshold(N, settings.false_alarm_mtbf)
        self._cap = self.threshold / settings.min_evidence
        q = settings.change_prior
        self._stay = 1.0 - q
        self._move = q / (N - 1) if N > 1 else 0.0
        self._misfit_v = misfit_variance(q, window, self._n_out)
        self._misfit_gain = 0.5 * (1.0 - 1.0 / self._misfit_v)
        self._misfit_offset = 0.5 * self._n_out * math.log(self._misfit_v)
        # one sample's evidence is capped like the CUSUM's (and finite for a bank of one mode)
        self._misfit_cap = min(self._cap, 2.0 * math.log(_ODDS_LIMIT))
        self._nan = _frozen(np.full(N, math.nan))
        self._vicinities = tuple(n for n, mode in enumerate(bank.modes) if mode.is_vicinity)
        self._gap_cache: dict[tuple[int, int, bytes], float] = {}
        self._vicinity_cache: list[tuple[Any, int, float] | None] = [None] * N
        self.reset()

    @property
    def N(self) -> int:
        return self._N

    @property
    def uses_input(self) -> bool:
        """True when some mode has a direct feedthrough ``D != 0``, so that :meth:`update` needs ``u``."""
        return self._uses_input

    def reset(self) -> None:
        """Forget every sample: back to the prior probabilities, zero statistics, no noise estimate."""
        s = self.settings
        N = self._N
        self._sample = -1
        if s.initial_mode is None:
            self._p = np.full(N, 1.0 / N)
            self._declared: int | None = 0 if N == 1 else None
            self._since: int | None = -1 if N == 1 else None
        else:
            self._p = np.full(N, self._move)
            self._p[s.initial_mode] = self._stay if N > 1 else 1.0
            self._declared, self._since = s.initial_mode, -1
        self._S = np.zeros((N, N))
        np.fill_diagonal(self._S, self.threshold)
        self._llr = np.empty((N, N))  # scratch of _correct
        self._stat = np.zeros(N)
        self._misfit_odds = 0.0  # Shiryaev's odds that the declared mode stopped fitting
        self._misfit = 0.0
        self._misfit_mode = self._declared
        # noise estimate: ring buffer of |z| of the selected mode
        self._absz = np.empty((s.noise_window, self._n_out) if self._block else s.noise_window)
        self._n_absz = 0
        # what the estimate's number of errors sets: the outlier gate and the misfit test's level
        self._outlier_limit = float(self._outlier_z[0])
        self._level2_factor = float(self._misfit_level2[0])
        self._next_absz = 0
        self._fresh = 0
        self._sigma_hat: Any = np.full(self._n_out, math.nan) if self._block else math.nan
        self._tainted = 0
        self._excluded = 0
        self._y_scale = 0.0
        # which of the last T_b measurements were observed (the identification's window)
        self._seen = np.zeros((self.window, self._n_out) if self._block else self.window, dtype=bool)
        self._n_seen = 0

    # ------------------------------------------------------------------ one sample
    def update(self, identification: Identification, y: float | None, u: float | None = None) -> Diagnosis:
        """Take the measurement ``y(t)`` against the fit computed at sample ``t``.

        Never raises on data: a missing ``y`` (None or non-finite), a fit that cannot identify
        every mode's state, or non-finite state estimates bring no evidence.

        Parameters
        ----------
        identification
            The fit computed at sample ``t`` from the window ending at ``t - 1`` (its ``x_hats``
            are the state estimates at ``t``), as :meth:`afdmpc.identification.Identifier.fit`
            returns it.  In a control loop: the fit of the previous step.
        y
            ``y(t)``, the output measured after that fit.
        u
            ``u(t)``, the input applied at ``t``; needed only when a mode has ``D != 0``
            (:attr:`uses_input`), ignored otherwise.

        Returns
        -------
        Diagnosis
        """
        if not isinstance(identification, Identification) or identification.N != self._N:
            raise ProblemError(f"expected the Identification of a bank of {self._N} modes", field="identification")
        if self._block:
            return self._update_block(identification, y, u)
        if self._uses_input and (u is None or not math.isfinite(float(u))):
            raise ProblemError("a mode has a direct feedthrough D != 0: u(t) is needed", field="u")
        self._sample += 1
        yv = math.nan
        if y is not None:
            try:
                yv = float(y)
            except (TypeError, ValueError):
                yv = math.nan
        observed = math.isfinite(yv) and abs(yv) <= _Y_LIMIT
        errors = q = None
        if observed:
            q = self._variances(identification, int(identification.window))
            if q is not None:
                errors = self._errors(identification, yv, 0.0 if u is None else float(u))
            self._y_scale = max(self._y_scale, abs(yv))
        # the window of the next fit holds this sample: keep track of which were observed
        seen = self._seen
        seen[:-1] = seen[1:]
        seen[-1] = observed
        self._n_seen = min(self._n_seen + 1, self.window)

        self._predict()
        if errors is None or q is None:
            return self._result(self._nan, self._nan, False)
        sel = identification.mode
        self._record_noise(abs(float(errors[sel])) / math.sqrt(float(q[sel])))
        sigma, dof = self._noise_level()
        if not math.isfinite(sigma):
            return self._result(errors, self._nan, False)
        scale = np.sqrt(q)
        scale *= sigma
        z = errors / scale
        if dof is None:
            loglik = -0.5 * z * z - np.log(scale)
        else:
            loglik = -0.5 * (dof + 1.0) * np.log1p(z * z / dof) - np.log(scale)
        if self._declared is not None:
            z_d = float(z[self._declared])
            self._misfit_evidence(z_d * z_d, dof)
        self._correct(loglik)
        return self._result(errors, z, True)

    # ------------------------------------------------------------------ pieces
    def _variances(self, ident: Identification, L: int) -> NDArray[np.float64] | None:
        """The ``q_n`` of this fit, or None when the fit cannot identify every mode's state."""
        if L < 1 or L > self.window or ident.missing >= L:
            return None
        if ident.missing == 0:
            if not self._q_ok[L]:
                return None
            if not self._vicinities:
                return self._q[L]
            q = self._q[L]
            observed = None
        else:
            # the window ends with the last measurement this diagnoser saw
            if self._n_seen < L:
                return None
            observed = self._seen[self.window - L:]
            if int(L - observed.sum()) != ident.missing:
                return None  # not called at every sample: the gaps are unknown
            key_mask = observed.tobytes()
            q = np.empty(self._N)
            for n, model in enumerate(self._models):
                key = (n, L, key_mask)
                value = self._gap_cache.get(key)
                if value is None:
                    if len(self._gap_cache) > 4096:
                        self._gap_cache.clear()
                    value = prediction_variance(model, L, observed)
                    self._gap_cache[key] = value
                q[n] = value
        models = ident.models
        for n in self._vicinities:
            model = models[n]
            if model is not self._models[n]:  # the vicinity's fitted model
                cached = self._vicinity_cache[n]
                if cached is not None and cached[0] is model and cached[1] == L and observed is None:
                    value = cached[2]
                else:
                    value = prediction_variance(model, L, observed)
                    self._vicinity_cache[n] = (model, L, value)
                if q is self._q[L]:
                    q = q.copy()
                q[n] = value
        if not np.isfinite(q).all():
            return None
        return q

    def _errors(self, ident: Identification, y: float, u: float) -> NDArray[np.float64] | None:
        errors = np.empty(self._N)
        for n, (model, x_hat) in enumerate(zip(ident.models, ident.x_hats, strict=True)):
            e = y - float(model.C.dot(x_hat)) - model.D * u  # ndarray.dot: the BLAS call of ``@``
            if not math.isfinite(e):
                return None
            errors[n] = e
        return errors

    def _predict(self) -> None:
        """The Markov prior step ``p <- Pi' p`` (a new array: results share the old one), and
        the prior step of the misfit odds."""
        if self._N > 1:
            p = self._p * (self._stay - self._move)
            p += self._move  # sum(p) = 1 before the step
            p /= p.sum()
            self._p = p
        if self._declared is not None:
            q = self.settings.change_prior
            odds = (self._misfit_odds + q) / (1.0 - q)
            self._misfit_odds = odds if odds < _ODDS_LIMIT else _ODDS_LIMIT
            self._misfit = self._misfit_odds / (1.0 + self._misfit_odds)

    def _misfit_evidence(self, energy: float, dof: float | None) -> None:
        """Shiryaev's update of the misfit odds with ``||z_d||^2`` of the declared mode ``d``
        (Student-t ratio with ``dof`` degrees of freedom while the noise level is estimated)."""
        if self._declared is None or not math.isfinite(energy):
            return
        if dof is None:
            llr = self._misfit_gain * energy - self._misfit_offset
        else:
            energy = energy / self._level2_factor  # against the level's upper bound
            half = 0.5 * (dof + self._n_out)
            llr = half * (math.log1p(energy / dof) - math.log1p(energy / (self._misfit_v * dof))) - self._misfit_offset
        odds = self._misfit_odds * math.exp(llr if llr < self._misfit_cap else self._misfit_cap)
        self._misfit_odds = odds if odds < _ODDS_LIMIT else _ODDS_LIMIT
        self._misfit = self._misfit_odds / (1.0 + self._misfit_odds)

    def _correct(self, loglik: NDArray[np.float64]) -> None:
        """Bayes' rule for the probabilities; the CUSUM recursions and the decision."""
        weights = np.exp(loglik - loglik.max())
        p = self._p * weights  # a new array: results share the old one
        total = p.sum()
        if total > 0.0 and math.isfinite(total):
            p /= total
            self._p = p
        if self._N < 2:
            return
        # S is kept in [0, h] (h on its diagonal, so that a row's minimum is over the rivals);
        # in place, in a buffer of this diagnoser (a few calls fewer than np.clip and a new array)
        llr = self._llr
        np.subtract.outer(loglik, loglik, out=llr)
        np.minimum(llr, self._cap, out=llr)
        S = self._S
        S += llr
        np.maximum(S, 0.0, out=S)
        np.minimum(S, self.threshold, out=S)
        stat = S.min(axis=1)
        candidate = int(stat.argmax())
        if stat[candidate] >= self.threshold and candidate != self._declared:
            self._declared, self._since = candidate, self._sample
            self._misfit_odds = self._misfit = 0.0  # a new declaration: its own test starts
        self._stat = stat

    def _record_noise(self, absz: float | NDArray[np.float64]) -> None:
        """Add one standardised error (a float, or one per output) to the robust noise estimate."""
        block = isinstance(absz, np.ndarray)
        finite = bool(np.isfinite(absz).all()) if block else math.isfinite(absz)
        if not finite or self._given is not None:
            return
        # An outlier spoils the fits of the T_b windows that hold it, hence their errors too:
        # those are left out, unless nearly everything is (then the level itself has moved).
        # With several outputs the rule looks at the largest standardised error.
        # The threshold is the Student-t quantile of the estimate's degrees of freedom
        # (outlier_thresholds): a young estimate is not trusted to call the true level an outlier.
        sigma = self._sigma_hat
        limit = self._outlier_limit
        if block:
            outlier = bool(np.isfinite(sigma).all() and (absz > limit * sigma).any())
        else:
            outlier = math.isfinite(sigma) and absz > limit * sigma
        if outlier:
            self._tainted = self.window + 1
        if self._tainted > 0:
            self._tainted -= 1
            self._excluded += 1
            if self._excluded <= 4 * self.window:
                return
        else:
            self._excluded = 0
        self._absz[self._next_absz] = absz
        self._next_absz = (self._next_absz + 1) % self._absz.shape[0]
        self._n_absz = min(self._n_absz + 1, self._absz.shape[0])
        self._fresh += 1
        # the median is refreshed at every sample while the buffer is short, then every
        # n / 16 samples: O(1) amortised work per sample
        if self._fresh >= max(1, self._n_absz // 16) and self._n_absz >= self.settings.noise_min_samples:
            recent = self._absz[: self._n_absz]
            median = np.median(recent, axis=0) if block else _median(recent)
            self._sigma_hat = median / _MEDIAN_ABS_NORMAL
            self._outlier_limit = float(self._outlier_z[self._n_absz])
            self._level2_factor = float(self._misfit_level2[self._n_absz])
            self._fresh = 0

    def _floor(self) -> float:
        floor = self.settings.noise_floor
        return floor * self._y_scale if self._y_scale > 0.0 else floor

    def _noise_level(self) -> tuple[float, float | None]:
        """The level used and the degrees of freedom of the likelihood (None: Gaussian)."""
        given = self._given
        if given is not None:
            return max(given, self._floor()), None
        if self._n_absz < self.settings.noise_min_samples or not math.isfinite(self._sigma_hat):
            return math.nan, None
        return max(self._sigma_hat, self._floor()), float(self._n_absz - 1)

    # ------------------------------------------------------------------ several inputs and outputs
    def _init_block(self, settings: DiagnosisSettings) -> None:
        """The gains ``G_n`` and ``D_d`` of every mode and window length (module docstring)."""
        p = self._n_out
        given = settings.noise_sigma
        if isinstance(given, tuple) and len(given) != p:
            raise SettingsError(f"expected a number or one level per output ({p}), got {len(given)}",
                                field="noise_sigma")
        self._given = None if given is None else np.broadcast_to(np.asarray(given, dtype=float), (p,)).copy()
        self._D_d = [model.matrices.D_d for model in self._models]
        self._channel_index: dict[int, NDArray[np.intp]] = {}  # np.tile(arange(p), L) by L p
        self._gains: list[list[NDArray[np.float64] | None]] = [
            [None, *(prediction_gain(model, L) for L in range(1, self.window + 1))] for model in self._models]
        self._unit_var = [[None if g is None else np.diag(self._covariance(n, g, np.ones(p))) for g in gains]
                          for n, gains in enumerate(self._gains)]
        self._nan_block = _frozen(np.full((self._N, p), math.nan))
        self._block_cache: dict[tuple[Any, int, bytes], NDArray[np.float64] | None] = {}
        # the Cholesky factor of Sigma_n and its log-determinant, by mode, for the last gain, D_d and levels
        self._factors: list[tuple[Any, Any, bytes, NDArray[np.float64], float] | None] = [None] * self._N

    def _covariance(self, n: int, gain: NDArray[np.float64], sigma: NDArray[np.float64],
                    D_d: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """``Sigma_n = D_d diag(sigma^2) D_d' + G (I kron diag(sigma^2)) G'``."""
        var = sigma * sigma
        D_d = self._D_d[n] if D_d is None else D_d
        p = var.shape[0]
        index = self._channel_index.get(gain.shape[1])
        if index is None:  # np.tile(var, L) by one gather: the same entries
            index = self._channel_index.setdefault(gain.shape[1], np.tile(np.arange(p), gain.shape[1] // p))
        return (D_d * var) @ D_d.T + (gain * var[index]) @ gain.T

    def _factor(self, n: int, gain: NDArray[np.float64], D_d: NDArray[np.float64],
                sigma: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
        """The Cholesky factor of ``Sigma_n`` and its log-determinant, kept while gain, ``D_d`` and levels stay.

        The levels change only when the estimate is refreshed (or never, when given): most samples
        reuse the factor.  Raises ``numpy.linalg.LinAlgError`` when ``Sigma_n`` is not positive definite.
        """
        key = sigma.tobytes()
        cached = self._factors[n]
        if cached is not None and cached[0] is gain and cached[1] is D_d and cached[2] == key:
            return cached[3], cached[4]
        factor: NDArray[np.float64] = np.asarray(np.linalg.cholesky(self._covariance(n, gain, sigma, D_d)),
                                                 dtype=np.float64)
        log_det = 2.0 * float(np.sum(np.log(np.diag(factor))))
        self._factors[n] = (gain, D_d, key, factor, log_det)
        return factor, log_det

    def _block_gains(self, ident: Identification, L: int) -> list[tuple[NDArray, NDArray]] | None:
        """``(G_n, D_d)`` of every mode for this fit, or None when some state is not identified."""
        if L < 1 or L > self.window or ident.missing >= L * self._n_out:
            return None
        observed: NDArray[np.bool_] | None = None
        if ident.missing:
            if self._n_seen < L:
                return None
            observed = self._seen[self.window - L:]
            if int(observed.size - observed.sum()) != ident.missing:
                return None  # not called at every sample: the gaps are unknown
        out = []
        for n, model in enumerate(ident.models):
            own = model is self._models[n]
            if own and observed is None:
                gain = self._gains[n][L]
            else:
                key = (id(model) if not own else n, L, b"" if observed is None else observed.tobytes())
                if key not in self._block_cache:
                    if len(self._block_cache) > 4096:
                        self._block_cache.clear()
                    self._block_cache[key] = prediction_gain(model, L, observed)
                gain = self._block_cache[key]
            if gain is None:
                return None
            out.append((gain, model.matrices.D_d))
        return out

    def _update_block(self, ident: Identification, y: Any, u: Any) -> Diagnosis:
        """:meth:`update` with ``p`` outputs or ``m`` inputs (vector errors, covariances ``Sigma_n``)."""
        p, m = self._n_out, self._n_in
        row = _vector(y, p)
        u_vec = _vector(u, m) if self._uses_input else np.zeros(m)
        if self._uses_input and not np.isfinite(u_vec).all():
            raise ProblemError("a mode has a direct feedthrough D != 0: u(t) is needed", field="u")
        self._sample += 1
        entries = np.isfinite(row) & (np.abs(row) <= _Y_LIMIT)  # |NaN| <= limit is False (no warning)
        gains = errors = None
        if entries.all():
            gains = self._block_gains(ident, int(ident.window))
            if gains is not None:
                errors = self._block_errors(ident, row, u_vec)
            self._y_scale = max(self._y_scale, float(np.max(np.abs(row))))
        seen = self._seen
        seen[:-1] = seen[1:]
        seen[-1] = entries
        self._n_seen = min(self._n_seen + 1, self.window)

        self._predict()
        if errors is None or gains is None:
            return self._result(self._nan_block, self._nan_block, False)
        sel = ident.mode
        L = int(ident.window)
        if gains[sel][0] is self._gains[sel][L] and gains[sel][1] is self._D_d[sel]:
            unit = cast("NDArray[np.float64]", self._unit_var[sel][L])  # the own model without gaps: made once
        else:
            unit = np.diag(self._covariance(sel, gains[sel][0], np.ones(p), gains[sel][1]))
        self._record_noise(np.abs(errors[sel]) / np.sqrt(unit))
        sigma, dof = self._noise_level_block()
        if not np.isfinite(sigma).all():
            return self._result(errors, self._nan_block, False)
        loglik = np.empty(self._N)
        whitened = np.empty((self._N, p))
        for n, (gain, D_d) in enumerate(gains):
            try:
                factor, log_det = self._factor(n, gain, D_d, sigma)
            except np.linalg.LinAlgError:
                return self._result(errors, self._nan_block, False)
            whitened[n] = _solve_lower(factor, errors[n])
            distance = float(whitened[n] @ whitened[n])
            if dof is None:
                loglik[n] = -0.5 * distance - 0.5 * log_det
            else:
                loglik[n] = -0.5 * (dof + p) * math.log1p(distance / dof) - 0.5 * log_det
        if self._declared is not None:
            w_d = whitened[self._declared]
            self._misfit_evidence(float(w_d @ w_d), dof)
        self._correct(loglik)
        return self._result(errors, whitened, True)

    def _block_errors(self, ident: Identification, y: NDArray, u: NDArray) -> NDArray[np.float64] | None:
        errors = np.array([y - model.matrices.C @ x_hat - model.matrices.D @ u
                           for model, x_hat in zip(ident.models, ident.x_hats, strict=True)])
        return errors if np.isfinite(errors).all() else None

    def _noise_level_block(self) -> tuple[NDArray[np.float64], float | None]:
        """The levels used (one per output) and the degrees of freedom (None: Gaussian)."""
        floor = self._floor()
        if self._given is not None:
            return np.maximum(self._given, floor), None
        if self._n_absz < self.settings.noise_min_samples or not np.isfinite(self._sigma_hat).all():
            return np.full(self._n_out, math.nan), None
        return np.maximum(self._sigma_hat, floor), float(self._n_absz - 1)

    def _result(self, errors: NDArray[np.float64], z: NDArray[np.float64], updated: bool) -> Diagnosis:
        # every array handed out is one the diagnoser never writes again: no copies needed
        for array in (self._p, self._stat, errors, z):
            array.setflags(write=False)
        if self._block:
            levels, _ = self._noise_level_block()
            return Diagnosis(
                sample=self._sample, probabilities=self._p, declared=self._declared,
                declared_since=self._since, noise_sigma=_frozen(levels), statistics=self._stat,
                threshold=self.threshold, prediction_errors=errors, scaled_errors=z, updated=updated,
                misfit=self._misfit,
            )
        sigma, _ = self._noise_level()
        diagnosis = object.__new__(Diagnosis)  # Diagnosis(...) of every field, without the frozen __init__
        diagnosis.__dict__.update(
            sample=self._sample, probabilities=self._p, declared=self._declared,
            declared_since=self._since, noise_sigma=sigma, statistics=self._stat,
            threshold=self.threshold, prediction_errors=errors, scaled_errors=z, updated=updated,
            misfit=self._misfit,
        )
        return diagnosis

    def current(self) -> Diagnosis:
        """The diagnosis as it stands (the prior after :meth:`reset`), without taking a sample."""
        nan = self._nan_block if self._block else self._nan
        return self._result(nan, nan, False)


# ---------------------------------------------------------------------- offline
@dataclass(frozen=True, eq=False)
class DiagnosisTrace:
    """The diagnosis of a recorded run, one row per sample.

    Row ``k`` is the diagnosis available at sample ``k``: it has taken the measurements
    ``y(0) .. y(k-1)``, the same data as the fits of row ``k`` (row 0 is the prior).

    Attributes
    ----------
    probabilities : ndarray, shape (T, N)
    declared : ndarray of int, shape (T,)
        The declared mode, -1 while undecided.
    declared_since : ndarray of int, shape (T,)
        The sample at which the declaration of that row was made (-1 while undecided or for an
        initial mode).
    noise_sigma : ndarray, shape (T,), or (T, p) for a bank of ``p`` outputs (not SISO)
    statistics : ndarray, shape (T, N)
    threshold : float
    mode_names : tuple of str
    """

    probabilities: NDArray[np.float64]
    declared: NDArray[np.int_]
    declared_since: NDArray[np.int_]
    noise_sigma: NDArray[np.float64]
    statistics: NDArray[np.float64]
    threshold: float
    mode_names: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.declared.shape[0])


class DiagnosisRecorder:
    """Collects :class:`Diagnosis` rows into a :class:`DiagnosisTrace` (preallocated, ``T`` rows)."""

    def __init__(self, steps: int, n_modes: int, threshold: float, mode_names: tuple[str, ...],
                 n_outputs: int = 1) -> None:
        self.probabilities = np.full((steps, n_modes), math.nan)
        self.declared = np.full(steps, -1, dtype=int)
        self.declared_since = np.full(steps, -1, dtype=int)
        self.noise_sigma = np.full(steps if n_outputs == 1 else (steps, n_outputs), math.nan)
        self.statistics = np.zeros((steps, n_modes))
        self.threshold = threshold
        self.mode_names = mode_names

    def record(self, k: int, diagnosis: Diagnosis) -> None:
        self.probabilities[k] = diagnosis.probabilities
        self.declared[k] = -1 if diagnosis.declared is None else diagnosis.declared
        since = diagnosis.declared_since
        self.declared_since[k] = -1 if since is None else since
        self.noise_sigma[k] = diagnosis.noise_sigma
        self.statistics[k] = diagnosis.statistics

    def trace(self) -> DiagnosisTrace:
        return DiagnosisTrace(self.probabilities, self.declared, self.declared_since, self.noise_sigma,
                              self.statistics, self.threshold, self.mode_names)


def _identification_settings(traj: Any, given: IdentificationSettings | None) -> tuple[IdentificationSettings, int]:
    meta = getattr(traj, "meta", None) or {}
    recorded = meta.get("settings") if isinstance(meta, dict) or hasattr(meta, "get") else None
    prior_mode = 0
    if isinstance(recorded, dict):
        prior_mode = int(recorded.get("prior_mode", 0))
    if given is not None:
        if not isinstance(given, IdentificationSettings):
            raise SettingsError(f"expected IdentificationSettings, got {type(given).__name__}",
                                field="identification")
        return given, prior_mode
    if not isinstance(recorded, dict) or "window" not in recorded or "rho_x" not in recorded:
        raise SettingsError("the trajectory does not record the controller's window and rho_x "
                            "(meta['settings']): give IdentificationSettings", field="identification")
    try:
        ident = IdentificationSettings(window=int(recorded["window"]), rho_x=float(recorded["rho_x"]),
                                       tie_tol=float(recorded.get("tie_tol", 1e-9)))
    except AfdmpcError as exc:
        raise exc.under("identification") from None
    return ident, prior_mode


def diagnose(
    traj: Any,
    bank: ModelBank,
    settings: DiagnosisSettings | None = None,
    *,
    identification: IdentificationSettings | None = None,
) -> DiagnosisTrace:
    """Run the diagnosis over a recorded run (a :class:`~afdmpc.trajectory.Trajectory`).

    The trajectory records ``V_M`` but not the state estimates the diagnosis needs, so the fits
    are recomputed from the recorded inputs and outputs: the identification is deterministic,
    so these are the fits the controller computed (a measurement beyond ``1e100`` in magnitude
    is missing, as in the controller).

    Parameters
    ----------
    traj
        The run: ``u``, ``y`` and ``mode_names`` are used.
    bank
        The bank the run's controller used (its mode names must match ``traj.mode_names``).
    settings
        Diagnosis settings (default: all defaults).
    identification
        Window and ``rho_x`` of the fits; default: the controller's, from ``traj.meta["settings"]``.

    Returns
    -------
    DiagnosisTrace
        Row ``k`` has taken ``y(0) .. y(k-1)`` (as the controller's diagnosis at sample ``k``).
    """
    if not isinstance(bank, ModelBank):
        raise SettingsError(f"expected a ModelBank, got {type(bank).__name__}", field="bank")
    names = tuple(getattr(traj, "mode_names", ()))
    if names != tuple(bank.names):
        raise SettingsError(f"the bank's modes {list(bank.names)} are not the trajectory's {list(names)}",
                            field="bank")
    ident_settings, prior_mode = _identification_settings(traj, identification)
    if not 0 <= prior_mode < bank.N:
        prior_mode = 0
    u = np.asarray(traj.u, dtype=float)
    y = np.array(traj.y, dtype=float)
    T = u.shape[0]
    siso = all(model.is_siso for model in bank.models)
    expected = (T,) if siso else (T, bank.n_outputs)
    if y.shape != expected:
        raise ProblemError(f"expected shape {expected} like u, got {y.shape}", field="y")
    y[~(np.abs(y) <= _Y_LIMIT)] = math.nan  # NaN compares False: missing stays missing
    identifier = Identifier(bank, ident_settings)
    diagnoser = Diagnoser(bank, settings, window=ident_settings.window)
    recorder = DiagnosisRecorder(T, bank.N, diagnoser.threshold, names, 1 if siso else bank.n_outputs)
    if T == 0:
        return recorder.trace()
    recorder.record(0, diagnoser.current())
    previous = identifier.prior(prior_mode)
    Tb = ident_settings.window
    for k in range(1, T):
        diagnosis = diagnoser.update(previous, y[k - 1], u[k - 1])
        recorder.record(k, diagnosis)
        start = max(0, k - Tb)
        previous = identifier.fit(u[start:k], y[start:k], previous.mode, previous)
    return recorder.trace()
