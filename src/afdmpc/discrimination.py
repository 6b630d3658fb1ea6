"""Model discrimination: Lemma 1 and eqs. (8)-(12) of Cheong and Manchester.

For two models ``theta_n1``, ``theta_n2`` of the bank lifted over the identification window
``T_b`` (``F_b, G_b, H_b``, see :meth:`afdmpc.models.LTIModel.lift`),

.. math::

    \\Gamma(\\theta_{n_2}, \\theta_{n_1}) = H_{b,n_2}^{-1} (G_{b,n_1} - G_{b,n_2})        \\quad (8)

    \\gamma(\\varphi, \\psi) = \\rho_x \\left(\\|H_{b,\\varphi}^{-1} F_{b,\\psi}\\|_2
        + \\|H_{b,\\varphi}^{-1} F_{b,\\varphi}\\|_2\\right)
        + \\left(1 + \\|H_{b,\\varphi}^{-1} H_{b,\\psi}\\|_2\\right) \\delta      \\quad \\text{(Lemma 1)}

    \\bar\\gamma_m = \\max\\{\\gamma(\\theta_{n_2}, \\theta_{n_1}), \\gamma(\\theta_{n_1}, \\theta_{n_2})\\}

for every pair ``m = (n1, n2)``, ``n1 < n2``, ``M = N(N-1)/2`` pairs.  With the squared
normalisation (the paper's ``1/gamma_bar_m`` in (10) is a slip), condition (9) reads

.. math::

    V_D(u_b) = \\min_m \\|\\Gamma_m u_b\\|_2^2 / \\bar\\gamma_m^2 \\ge 1                   \\quad (10)

or, in the weighted form, ``V_D(u_b) = (1/M) sum_m w_m ||Gamma_m u_b||^2 / gamma_bar_m^2``.

Future windows.  At time ``t`` with ``u_f = [u(t) .. u(t+T_f-1)]`` the identification window
that the controller will see at time ``t + T_b - i + 1`` is

.. math::

    u_{D,i} = \\Psi_i u_f + \\psi_i = [u(t-i+1) \\dots u(t-1),\\; u(t) \\dots u(t+T_b-i)]',
    \\qquad i = 1 \\dots \\min(T_b, t+1),

so that (11) is ``V_D(u_{D, min(T_b, t+1)}) >= 1`` and (12) is
``bar V_D(u_f) = min_i V_D(u_{D,i}) >= 1``.

Everything that does not depend on the measurement (``Gamma_m``, ``gamma_bar_m``, ``Psi_i``
and every quadratic form in ``u_f``) is computed once by :class:`Discriminator`; per step only
the vectors that depend on the past inputs are formed (two small matrix products).

Several inputs and outputs.  For models with ``m`` inputs and ``p`` outputs everything holds in
block form, with signals stacked by time, then channel (the ordering of
:meth:`afdmpc.models.LTIModel.lift`): ``Gamma_m`` is ``T_b p x T_b m`` (``H_{b,n2}^{-1}`` by
block triangular solves), the norms of Lemma 1 are spectral norms of the block matrices,
``u_f = [u(t); .. ; u(t+T_f-1)]`` has ``m T_f`` entries and ``Psi_i`` is the scalar selection
matrix Kronecker ``I_m`` (``T_b m x T_f m``).  Past inputs are given as ``(k, m)`` arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.linalg import solve_triangular

from .errors import ModelError, ProblemError, SettingsError
from .models import BlockTriangularSolver
from .solvers.problem import QuadraticTerms

__all__ = [
    "pairs",
    "discrimination_bytes",
    "check_discrimination_size",
    "MAX_DISCRIMINATION_BYTES",
    "gamma_matrix",
    "gamma_bound",
    "Discriminator",
]


def _check_window(window: object, name: str = "window") -> int:
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)):
        if isinstance(window, float) and window.is_integer():
            window = int(window)
        else:
            raise SettingsError(f"{name}: expected a positive integer, got {window!r}")
    window = int(window)
    if window < 1:
        raise SettingsError(f"{name}: must be at least 1, got {window}")
    return window


def _check_nonnegative(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise SettingsError(f"{name}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or value < 0:
        raise SettingsError(f"{name}: must be non-negative and finite, got {value}")
    return value


def _lifted(model, window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lifted = model.lift(window)
    F = np.asarray(lifted.F, dtype=float)
    G = np.asarray(lifted.G, dtype=float)
    H = np.asarray(lifted.H, dtype=float)
    return F.reshape(G.shape[0], -1), G, H


def _solve_lower(H: np.ndarray, rhs: np.ndarray, p: int = 1) -> np.ndarray:
    """``H^{-1} rhs`` for the lower-triangular (invertible: docs/conventions.rst) ``H_b``; block lower triangular
    with ``p x p`` blocks for ``p`` outputs (block triangular solves, never ``H_b^{-1}``)."""
    if p == 1:
        return solve_triangular(H, rhs, lower=True, check_finite=False)
    return BlockTriangularSolver.of(H, p).solve(rhs)


def _outputs(model) -> int:
    return int(getattr(model, "n_outputs", 1))


def _spectral_norm(matrix: np.ndarray) -> float:
    if matrix.size == 0:
        return 0.0
    return float(np.linalg.norm(matrix, 2))


#: Largest memory the per-window quadratics of (11)-(13) may take (checked before allocating).
MAX_DISCRIMINATION_BYTES = 2**30


def discrimination_bytes(window: int, horizon: int, n_forms: int, n_inputs: int = 1) -> int:
    """Bytes of the per-window quadratics a :class:`Discriminator` precomputes.

    ``T_b`` windows times ``K`` forms of an ``m T_f x m T_f`` matrix and an ``m T_f x m (T_b - 1)``
    cross term (``m = n_inputs``), in float64, counted twice (the symmetrised copy is built from
    the first).
    """
    return 8 * 2 * window * n_forms * n_inputs * n_inputs * horizon * (horizon + window)


def check_discrimination_size(n_models: int, window: int, horizon: int, form: str = "min",
                              n_inputs: int = 1) -> None:
    """Refuse, before allocating, a :class:`Discriminator` beyond :data:`MAX_DISCRIMINATION_BYTES`."""
    n_forms = n_models * (n_models - 1) // 2 if form == "min" else 1
    needed = discrimination_bytes(window, horizon, n_forms, n_inputs)
    if needed > MAX_DISCRIMINATION_BYTES:
        raise SettingsError(
            f"the future windows of {n_models} models with T_b = {window}, T_f = {horizon} would take "
            f"{needed / 2**30:.3g} GiB (limit {MAX_DISCRIMINATION_BYTES / 2**30:g} GiB); "
            "use a shorter horizon or window, or fewer modes", field="horizon")


def pairs(N: int) -> tuple[tuple[int, int], ...]:
    """The unordered pairs ``m = (n1, n2)`` with ``n1 < n2`` of ``N`` models, ``M = N(N-1)/2``.

    Ordered lexicographically: ``(0, 1), (0, 2), ..., (1, 2), ...`` (0-based model indices).
    """
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 0:
        raise SettingsError(f"N: expected a non-negative integer number of models, got {N!r}")
    N = int(N)
    return tuple((n1, n2) for n1 in range(N) for n2 in range(n1 + 1, N))


def gamma_matrix(model_n1, model_n2, window: int) -> np.ndarray:
    """``Gamma(theta_n2, theta_n1) = H_{b,n2}^{-1} (G_{b,n1} - G_{b,n2})`` of eq. (8).

    Parameters
    ----------
    model_n1, model_n2
        Models (:class:`afdmpc.models.LTIModel`) ``theta_n1`` and ``theta_n2``.
    window
        ``T_b``, the length of the identification window.

    Returns
    -------
    ndarray, shape (T_b, T_b), or (T_b p, T_b m) with m inputs and p outputs
        The matrix mapping ``u_b`` to the part of model ``n2``'s fitted disturbance that the
        input alone produces when the data come from model ``n1``.
    """
    window = _check_window(window)
    _, G1, _ = _lifted(model_n1, window)
    _, G2, H2 = _lifted(model_n2, window)
    if G1.shape != G2.shape:
        raise ModelError(f"models: the two models have different numbers of inputs or outputs"
                         f" (lifted G of shapes {G1.shape} and {G2.shape})")
    return _solve_lower(H2, G1 - G2, _outputs(model_n2))


def gamma_bound(phi, psi, window: int, rho_x: float, delta: float = 0.0) -> float:
    """``gamma(phi, psi)`` of Lemma 1 (spectral norms).

    .. math::

        \\gamma(\\varphi, \\psi) = \\rho_x (\\|H_\\varphi^{-1} F_\\psi\\|_2
            + \\|H_\\varphi^{-1} F_\\varphi\\|_2) + (1 + \\|H_\\varphi^{-1} H_\\psi\\|_2) \\delta

    Parameters
    ----------
    phi, psi
        The models ``phi`` and ``psi``; ``gamma(phi, psi)`` bounds what the initial states and
        disturbances can contribute to ``H_phi^{-1}(y - G_phi u)`` when the data come from ``psi``.
    window
        ``T_b``.
    rho_x, delta
        Radius of the initial-state ball of (2) and the threshold of Lemma 1.
    """
    window = _check_window(window)
    rho_x = _check_nonnegative(rho_x, "rho_x")
    delta = _check_nonnegative(delta, "delta")
    F_phi, _, H_phi = _lifted(phi, window)
    F_psi, _, H_psi = _lifted(psi, window)
    if H_phi.shape != H_psi.shape:
        raise ModelError(f"models: phi and psi have different numbers of outputs"
                         f" (lifted H of shapes {H_phi.shape} and {H_psi.shape})")
    p = _outputs(phi)
    state_part = _spectral_norm(_solve_lower(H_phi, F_psi, p)) + _spectral_norm(_solve_lower(H_phi, F_phi, p))
    disturbance_part = 1.0 + _spectral_norm(_solve_lower(H_phi, H_psi, p))
    return rho_x * state_part + disturbance_part * delta


def _selection_matrices(window: int, horizon: int, m: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``Psi_i`` (T_b, T_b, T_f) and ``S_i`` (T_b, T_b, T_b-1) with ``psi_i = S_i u_hist``.

    ``u_hist = [u(t-T_b+1) .. u(t-1)]`` (zero-padded on the left when fewer inputs exist;
    the windows that are used never read the padding).  Index ``i-1`` holds window ``i``.
    With ``m`` inputs each matrix is Kronecker ``I_m``: ``Psi_i`` (T_b m, T_f m), ``S_i``
    (T_b m, (T_b-1) m), signals stacked by time, then channel.
    """
    if m > 1:
        Psi, S = _selection_matrices(window, horizon)
        eye = np.eye(m)
        return (np.stack([np.kron(P, eye) for P in Psi]), np.stack([np.kron(P, eye) for P in S]))
    Psi = np.zeros((window, window, horizon))
    S = np.zeros((window, window, window - 1))
    for i in range(1, window + 1):
        # rows i-1 .. T_b-1 of u_{D,i} are u(t) .. u(t+T_b-i) = u_f[0 .. T_b-i]
        for row in range(i - 1, window):
            Psi[i - 1, row, row - i + 1] = 1.0
        # rows 0 .. i-2 are u(t-i+1) .. u(t-1) = u_hist[T_b-i .. T_b-2]
        for row in range(i - 1):
            S[i - 1, row, window - i + row] = 1.0
    return Psi, S


class Discriminator:
    """Discrimination data of a bank over a window (Lemma 1, eqs. 8-12), precomputed.

    Parameters
    ----------
    models
        The bank's nominal models ``theta_1 .. theta_N`` (:class:`afdmpc.models.LTIModel`;
        any state dimensions, any invertible ``H``), at least two, same ``Ts``.
    window, horizon
        ``T_b`` and ``T_f``; the future windows need ``T_f >= T_b``.
    rho_x, delta
        Radius of the initial-state ball of (2) and the threshold ``delta`` of Lemma 1.
    form
        ``"min"`` (eq. 10) or ``"weighted"`` (the weighted average with ``weights``).
    weights
        ``w_m``, one per pair (``M`` values, finite, non-negative, not all zero); ``None`` means
        all ones.  Validated whenever given; only the weighted form uses them.

    Attributes
    ----------
    pairs : tuple of (n1, n2)
        The pairs ``m`` (0-based, ``n1 < n2``), see :func:`pairs`.
    n_inputs, n_outputs : int
        ``m`` and ``p`` of the models (1 and 1 for SISO; the shapes below then read ``T_b``,
        ``T_f`` for ``T_b m``, ``T_f m`` and ``T_b p``).
    Gamma : ndarray (M, T_b p, T_b m)
        ``Gamma_m = Gamma(theta_n2, theta_n1)`` of eq. (8).
    gamma_bar : ndarray (M,)
        ``gamma_bar_m = max(gamma(theta_n2, theta_n1), gamma(theta_n1, theta_n2))``.
    Gamma_normalised : ndarray (M, T_b p, T_b m)
        ``Gamma_m / gamma_bar_m`` (so condition (9) is ``||Gamma_normalised_m u_b|| >= 1``).
    Psi : ndarray (T_b, T_b m, T_f m)
        ``Psi[i-1]`` is ``Psi_i``.
    gram : ndarray (K, T_b m, T_b m)
        The quadratic forms of ``V_D`` on a window: ``V_D(v) = min_k v'gram_k v``.  For the min
        form ``K = M`` and ``gram_m = Gamma~_m'Gamma~_m``; for the weighted form ``K = 1`` and
        ``gram_1 = (1/M) sum_m w_m Gamma~_m'Gamma~_m``.

    Notes
    -----
    The quadratics of :meth:`terms` are ordered window-major: term ``k = (i-1) K + j`` is
    window ``i`` and form ``j``.  ``gamma_bar_m > 0`` is required (true whenever
    ``rho_x > 0`` and the models' outputs depend on their states, or ``delta > 0``), and each
    pair must differ in its input response over the window (``Gamma_m != 0``): otherwise no
    input can discriminate the pair and ``V_D`` is identically 0.
    """

    def __init__(
        self,
        models: Sequence,
        window: int,
        horizon: int,
        rho_x: float,
        delta: float = 0.0,
        form: str = "min",
        weights: Sequence[float] | None = None,
    ) -> None:
        models = tuple(models)
        if len(models) < 2:
            raise ModelError(
                f"models: discrimination needs at least 2 models in the bank, got {len(models)}"
            )
        Ts = [float(getattr(model, "Ts", math.nan)) for model in models]
        if not all(math.isclose(x, Ts[0], rel_tol=1e-12, abs_tol=0.0) for x in Ts):
            raise ModelError(f"models: every model must have the same sampling time, got {Ts}")
        window = _check_window(window, "window")
        horizon = _check_window(horizon, "horizon")
        if horizon < window:
            raise SettingsError(
                f"horizon: the future windows need T_f >= T_b (got T_f = {horizon}, T_b = {window})"
            )
        rho_x = _check_nonnegative(rho_x, "rho_x")
        delta = _check_nonnegative(delta, "delta")
        form = getattr(form, "value", form)  # accept afdmpc.settings.VDForm
        if form not in ("min", "weighted"):
            raise SettingsError(f"form: {form!r} is not 'min' or 'weighted'")
        sizes = [(int(getattr(model, "n_inputs", 1)), _outputs(model)) for model in models]
        if any(size != sizes[0] for size in sizes):
            raise ModelError(f"models: every model must have the same numbers of inputs and outputs, got {sizes}")
        self.n_inputs, self.n_outputs = sizes[0]
        n_in, n_out = self.n_inputs, self.n_outputs
        check_discrimination_size(len(models), window, horizon, form, n_inputs=n_in)
        self.models = models
        self.window = window
        self.horizon = horizon
        self.rho_x = rho_x
        self.delta = delta
        self.form = form
        self.pairs = pairs(len(models))
        M = len(self.pairs)

        if weights is None:
            w = np.ones(M)
        else:
            w = np.asarray(weights, dtype=float).reshape(-1)
            if w.shape != (M,):
                raise SettingsError(f"weights: expected one weight per pair, M = {M}, got {w.size}")
            if not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
                raise SettingsError(f"weights: need finite non-negative weights, not all zero; got {w}")
        self.weights = w
        self.weights.setflags(write=False)

        lifted = [_lifted(model, window) for model in models]
        Gamma = np.empty((M, window * n_out, window * n_in))
        gamma_bar = np.empty(M)
        p = n_out
        for m, (n1, n2) in enumerate(self.pairs):
            (F1, G1, H1), (F2, G2, H2) = lifted[n1], lifted[n2]
            Gamma[m] = _solve_lower(H2, G1 - G2, p)
            gamma_21 = rho_x * (_spectral_norm(_solve_lower(H2, F1, p)) + _spectral_norm(_solve_lower(H2, F2, p)))
            gamma_21 += (1.0 + _spectral_norm(_solve_lower(H2, H1, p))) * delta
            gamma_12 = rho_x * (_spectral_norm(_solve_lower(H1, F2, p)) + _spectral_norm(_solve_lower(H1, F1, p)))
            gamma_12 += (1.0 + _spectral_norm(_solve_lower(H1, H2, p))) * delta
            gamma_bar[m] = max(gamma_21, gamma_12)
            if not gamma_bar[m] > 0:
                raise SettingsError(
                    f"rho_x: gamma_bar is 0 for the pair of models {n1} and {n2} (rho_x = {rho_x}, "
                    f"delta = {delta}); Lemma 1 needs rho_x > 0 with state-dependent outputs, or delta > 0"
                )
            scale = max(np.abs(G1).max(), np.abs(G2).max(), 1e-300)
            if not np.abs(G1 - G2).max() > 1e-12 * scale:
                raise ModelError(
                    f"models: models {n1} and {n2} have the same input response over the window "
                    f"T_b = {window}; no input can discriminate them"
                )
        Gamma_normalised = Gamma / gamma_bar[:, None, None]
        self.Gamma = Gamma
        self.gamma_bar = gamma_bar
        self.Gamma_normalised = Gamma_normalised

        single = np.einsum("mab,mac->mbc", Gamma_normalised, Gamma_normalised)
        if form == "min":
            gram = single
        else:
            gram = np.einsum("m,mbc->bc", w, single)[None] / M
        gram = 0.5 * (gram + np.swapaxes(gram, 1, 2))
        self.gram = gram

        Psi, S = _selection_matrices(window, horizon, n_in)
        self.Psi = Psi
        self._S = S
        # Per (window i, form k): u_D = Psi_i u_f + S_i h with h = u_hist, so
        # v_k(u_D) = u_f'(Psi'A Psi)u_f + 2 u_f'(Psi'A S) h + h'(S'A S) h.
        self._quad = np.einsum("iaf,kab,ibg->ikfg", Psi, gram, Psi)
        self._quad = 0.5 * (self._quad + np.swapaxes(self._quad, 2, 3))
        self._cross = np.einsum("iaf,kab,ibh->ikfh", Psi, gram, S)  # (T_b, K, T_f m, (T_b-1) m)
        self._const = np.einsum("iah,kab,ibg->ikhg", S, gram, S)  # (T_b, K, (T_b-1) m, (T_b-1) m)
        for arr in (self.Gamma, self.gamma_bar, self.Gamma_normalised, self.gram, self.Psi,
                    self._S, self._quad, self._cross, self._const):
            arr.setflags(write=False)

    # -- sizes -------------------------------------------------------------------------------
    @property
    def N(self) -> int:
        """Number of models."""
        return len(self.models)

    @property
    def M(self) -> int:
        """Number of pairs ``N(N-1)/2``."""
        return len(self.pairs)

    @property
    def n_decision(self) -> int:
        """The length ``m T_f`` of the decision vector ``u_f``."""
        return self.horizon * self.n_inputs

    @property
    def n_forms(self) -> int:
        """``K``: quadratics per window (``M`` for the min form, 1 for the weighted form)."""
        return self.gram.shape[0]

    @property
    def default_rho_j(self) -> float:
        """The example's weight of (13), ``rho_J = gamma_bar_1^2`` (Section 5)."""
        return float(self.gamma_bar[0] ** 2)

    def n_windows(self, t: int) -> int:
        """Number of future windows ``min(T_b, t+1)`` at time ``t``."""
        t = self._check_time(t)
        return min(self.window, t + 1)

    # -- eq. (10) ----------------------------------------------------------------------------
    def v_d(self, u_b: np.ndarray) -> float:
        """``V_D(u_b)`` of eq. (10) (squared normalisation, docs/conventions.rst), or its weighted form.

        Parameters
        ----------
        u_b : ndarray (T_b,), or (T_b, m) / (T_b m,) with m inputs
            An identification window of inputs ``[u(t-T_b) .. u(t-1)]``.
        """
        u_b = np.asarray(u_b, dtype=float)
        if self.n_inputs > 1:
            if u_b.shape not in ((self.window, self.n_inputs), (self.window * self.n_inputs,)):
                raise ProblemError(f"u_b: expected shape ({self.window}, {self.n_inputs}) or"
                                   f" ({self.window * self.n_inputs},), got {u_b.shape}")
            u_b = u_b.reshape(-1)
        elif u_b.shape != (self.window,):
            raise ProblemError(f"u_b: expected shape ({self.window},), got {u_b.shape}")
        if not np.all(np.isfinite(u_b)):
            raise ProblemError("u_b: entries must be finite")
        per_pair = np.sum((self.Gamma_normalised @ u_b) ** 2, axis=1)
        if self.form == "min":
            return float(per_pair.min())
        return float(self.weights @ per_pair) / self.M

    # -- future windows ----------------------------------------------------------------------
    def _check_time(self, t: int) -> int:
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or t < 0:
            raise ProblemError(f"t: expected a non-negative integer time, got {t!r}")
        return int(t)

    def _history(self, t: int, u_past) -> np.ndarray:
        """``[u(t-T_b+1) .. u(t-1)]`` from ``u_past`` (ending at ``u(t-1)``), zero-padded."""
        if self.n_inputs > 1:
            return self._block_history(t, u_past)
        needed = min(self.window - 1, t)
        hist = np.zeros(self.window - 1)
        if needed == 0:
            return hist
        u_past = np.asarray(u_past, dtype=float).reshape(-1)
        if u_past.shape[0] < needed:
            raise ProblemError(
                f"u_past: at time t = {t} the windows need the last {needed} inputs "
                f"u(t-{needed}) .. u(t-1), got {u_past.shape[0]}"
            )
        recent = u_past[u_past.shape[0] - needed:]
        if not np.isfinite(recent).all():
            raise ProblemError("u_past: entries must be finite")
        hist[self.window - 1 - needed:] = recent
        return hist

    def _block_history(self, t: int, u_past) -> np.ndarray:
        """:meth:`_history` with ``m`` inputs: ``u_past`` (k, m), stacked ``(T_b-1) m`` vector."""
        m = self.n_inputs
        needed = min(self.window - 1, t)
        hist = np.zeros((self.window - 1, m))
        if needed == 0:
            return hist.reshape(-1)
        u_past = np.asarray(u_past, dtype=float)
        if u_past.ndim != 2 or u_past.shape[1] != m:
            raise ProblemError(f"u_past: expected shape (k, {m}) (one column per input), got {u_past.shape}")
        if u_past.shape[0] < needed:
            raise ProblemError(
                f"u_past: at time t = {t} the windows need the last {needed} inputs "
                f"u(t-{needed}) .. u(t-1), got {u_past.shape[0]}"
            )
        recent = u_past[u_past.shape[0] - needed:]
        if not np.isfinite(recent).all():
            raise ProblemError("u_past: entries must be finite")
        hist[self.window - 1 - needed:] = recent
        return hist.reshape(-1)

    def windows(self, t: int, u_past) -> tuple[np.ndarray, np.ndarray]:
        """``(Psi_i, psi_i)`` for ``i = 1 .. min(T_b, t+1)``: ``u_{D,i} = Psi_i u_f + psi_i``.

        Parameters
        ----------
        t
            Current time (sample index, ``t >= 0``).
        u_past
            Past inputs ending with ``u(t-1)``; at least ``min(T_b-1, t)`` of them (older ones
            are ignored); with ``m`` inputs an array ``(k, m)``, one row per time.

        Returns
        -------
        Psi : ndarray (I, T_b m, T_f m)
        psi : ndarray (I, T_b m)
        """
        t = self._check_time(t)
        n = min(self.window, t + 1)
        hist = self._history(t, u_past)
        return self.Psi[:n], self._S[:n] @ hist

    def _scale(self, scale: float) -> float:
        if isinstance(scale, bool) or not isinstance(scale, (int, float, np.floating, np.integer)):
            raise ProblemError(f"scale: expected a number, got {scale!r}")
        scale = float(scale)
        if not math.isfinite(scale) or scale < 0:
            raise ProblemError(f"scale: must be non-negative and finite, got {scale}")
        return scale

    def _terms(self, first: int, last: int, hist: np.ndarray, scale: float, shift: int) -> QuadraticTerms:
        T_f = self.horizon * self.n_inputs  # the length of u_f
        quad = self._quad[first:last].reshape(-1, T_f, T_f)
        cross = self._cross[first:last] @ hist  # (I, K, T_f)
        const = (self._const[first:last] @ hist) @ hist  # (I, K)
        return QuadraticTerms.unchecked(scale * quad, scale * cross.reshape(-1, T_f), scale * const.reshape(-1),
                                        shift)

    def terms(self, t: int, u_past, scale: float = 1.0) -> QuadraticTerms:
        """Quadratics of ``u_f`` whose minimum is ``scale * bar V_D(u_f)`` (eq. 12).

        Term ``k = (i-1) K + j`` is ``scale * v_j(Psi_i u_f + psi_i)`` with ``v_j`` the ``j``-th
        quadratic of :attr:`gram`: ``M_k = scale Psi_i'A_j Psi_i``, ``m_k = scale Psi_i'A_j psi_i``,
        ``z_k = scale psi_i'A_j psi_i``.  Min form: one term per (window, pair); weighted form:
        one per window.  Only ``m_k`` and ``z_k`` are computed per call.  Window ``i`` at ``t`` is
        window ``i + 1`` at ``t + 1`` (the same inputs), so the terms' ``shift`` is the number of
        terms per window, :attr:`n_forms`.

        Parameters
        ----------
        t, u_past
            As in :meth:`windows`.
        scale
            Non-negative factor (``rho_J`` in (13), 1 for the constraint (12)).
        """
        t = self._check_time(t)
        scale = self._scale(scale)
        hist = self._history(t, u_past)
        return self._terms(0, min(self.window, t + 1), hist, scale, self.n_forms)

    def terms_next(self, t: int, u_past, scale: float = 1.0) -> QuadraticTerms:
        """The quadratics of constraint (11): window ``i = min(T_b, t+1)`` only.

        ``V_D(u_{D, min(T_b, t+1)}) >= 1`` is ``min_k (u'M_k u + 2 m_k'u + z_k) >= 1`` for these terms
        (with ``scale = 1``).
        """
        t = self._check_time(t)
        scale = self._scale(scale)
        hist = self._history(t, u_past)
        i = min(self.window, t + 1)
        return self._terms(i - 1, i, hist, scale, 0)  # the same window index, not the same inputs

    def bar_v_d(self, u_f: np.ndarray, t: int, u_past) -> float:
        """``bar V_D(u_f) = min_{i <= min(T_b, t+1)} V_D(u_{D,i})`` of eq. (12), from its definition.

        Builds each window ``[u(t-i+1) .. u(t-1), u(t) .. u(t+T_b-i)]`` by concatenation (not
        through ``Psi_i``): an independent check of :meth:`terms`.
        """
        t = self._check_time(t)
        u_f = np.asarray(u_f, dtype=float)
        if self.n_inputs > 1:
            return self._block_bar_v_d(u_f, t, u_past)
        if u_f.shape != (self.horizon,):
            raise ProblemError(f"u_f: expected shape ({self.horizon},), got {u_f.shape}")
        hist = self._history(t, u_past)
        T_b = self.window
        values = []
        for i in range(1, min(T_b, t + 1) + 1):
            past = hist[T_b - i:]  # u(t-i+1) .. u(t-1), i-1 values
            values.append(self.v_d(np.concatenate([past, u_f[: T_b - i + 1]])))
        return float(min(values))

    def _block_bar_v_d(self, u_f: np.ndarray, t: int, u_past) -> float:
        """:meth:`bar_v_d` with ``m`` inputs: ``u_f`` (T_f m,) or (T_f, m), windows by concatenating rows."""
        m = self.n_inputs
        if u_f.shape not in ((self.horizon * m,), (self.horizon, m)):
            raise ProblemError(f"u_f: expected shape ({self.horizon * m},) or ({self.horizon}, {m}), got {u_f.shape}")
        rows = u_f.reshape(self.horizon, m)
        hist = self._history(t, u_past).reshape(self.window - 1, m)
        T_b = self.window
        values = []
        for i in range(1, min(T_b, t + 1) + 1):
            past = hist[T_b - i:]  # u(t-i+1) .. u(t-1), i-1 rows
            values.append(self.v_d(np.concatenate([past, rows[: T_b - i + 1]])))
        return float(min(values))
