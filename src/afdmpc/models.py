r"""Discrete-time LTI models, their lifting over a window, model families and banks (Section 2).

Every model of the paper's eq. (1) is realised in state space with an unobserved disturbance ``d``:

.. math::

    x(t+1) = A x(t) + B u(t) + E d(t), \qquad y(t) = C x(t) + D u(t) + D_d d(t),

with ``D_d`` invertible so that the disturbance operator :math:`\mathcal{H}` is invertible (docs/conventions.rst).
``H = identity`` is ``E = 0, D_d = I``.  Over a window of length ``L`` the model is lifted to

.. math::

    \mathbf{y} = F_L x_0 + G_L \mathbf{u} + H_L \mathbf{d}

(eq. 2): ``F_L`` has block rows ``C A^k`` (``k = 0 .. L-1``), ``G_L`` is the block lower-triangular
Toeplitz matrix of the Markov parameters ``D, CB, CAB, ...`` and ``H_L`` the same with ``E, D_d``.

Inputs, outputs and disturbances.  A model has ``m`` inputs, ``p`` outputs and ``q = p``
disturbances (``H`` square and invertible needs ``q = p`` and ``D_d`` invertible): ``B`` is
``n x m``, ``C`` ``p x n``, ``D`` ``p x m``, ``E`` ``n x p`` and ``D_d`` ``p x p``.  A SISO model
(``m = p = 1``) keeps the vector form of the paper: ``B, C, E`` of shape ``(n,)`` and ``D, D_d``
floats; any other model stores 2-d matrices.  :attr:`LTIModel.matrices` gives the 2-d form of
every model.

Sample ordering.  Every stacked signal over a window is ordered by time, then by channel:
``y = [y_1(t-L) .. y_p(t-L), y_1(t-L+1) .. y_p(t-L+1), ...]`` (the row-major flattening of an
``(L, p)`` array, ``y_window.reshape(-1)``), and the same for ``u`` (``m`` channels) and ``d``
(``p`` channels).  Block row ``k`` of ``F_L, G_L, H_L`` is the output at time ``k`` of the window,
block column ``j`` of ``G_L`` (``H_L``) the input (disturbance) at time ``j``.

Constructors: :func:`pitch_actuator` (the example of Section 5, physical coordinates, ZOH),
:func:`from_continuous_ss`, :func:`from_continuous_tf`, :func:`from_discrete_tf` (with an optional
disturbance transfer function H), :func:`from_discrete_ss`, :func:`from_control` (python-control)
and :func:`from_scipy` (scipy.signal).  Parametrised families (:class:`ModelFamily`), the modes of
the paper (a model, or a vicinity of a parameter in a family: :class:`Mode`) and the bank of modes
(:class:`ModelBank`) complete the module.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple, cast

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from .errors import ModelError

__all__ = [
    "NumericalWarning",
    "Lifted",
    "BlockTriangularSolver",
    "StateSpaceMatrices",
    "LTIModel",
    "zoh",
    "carry_state",
    "PITCH_COORDINATES",
    "pitch_actuator",
    "from_discrete_ss",
    "from_continuous_ss",
    "from_continuous_tf",
    "from_discrete_tf",
    "from_control",
    "from_scipy",
    "ModelFamily",
    "pitch_actuator_family",
    "Mode",
    "ModelBank",
    "FamilyPoint",
    "family_point",
]

# Entries of A^k beyond this (with an unstable A) make F, G, H and W = H^{-1} F lose digits.
GROWTH_WARN_LIMIT = 1e8
# Condition number of H_L beyond which H^{-1}(y - G u) carries too few correct digits.
COND_H_WARN_LIMIT = 1e12


class NumericalWarning(UserWarning):
    """Lifted matrices so ill-conditioned that the fit (2) or the prediction lose accuracy."""


def _readonly(array: NDArray[np.float64]) -> NDArray[np.float64]:
    array = np.array(array, dtype=float, copy=True)
    array.setflags(write=False)
    return array


_FLOAT64 = np.dtype(np.float64)


def _real_array(value: Any, name: str, what: str = "a real matrix") -> NDArray[np.float64]:
    """``value`` as a float array; complex, non-numeric or out-of-range data raise a ModelError.

    Complex entries are refused rather than cast (numpy would drop the imaginary part), and an
    integer too large for a float is refused rather than raising OverflowError.
    """
    try:
        raw = np.asarray(value)
        if np.iscomplexobj(raw):
            raise ModelError(f"expected real entries, got complex data {_brief(value)}", field=name)
        array = np.array(raw, dtype=float)
    except ModelError:
        raise
    except (TypeError, ValueError, OverflowError):
        raise ModelError(f"expected {what}, got {_brief(value)}", field=name) from None
    return array


def _brief(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _finite_float(value: Any, name: str) -> float:
    if type(value) is float and math.isfinite(value):  # the per-step case: no array
        return value
    array = _real_array(value, name, "a real number")
    if array.size != 1:
        raise ModelError(f"{name}: expected a scalar, got an array of shape {array.shape}")
    number = float(array.reshape(()))
    if not math.isfinite(number):
        raise ModelError(f"{name}: must be finite, got {number}")
    return number


def _matrix(value: Any, name: str) -> NDArray[np.float64]:
    array = _real_array(value, name)
    if not np.all(np.isfinite(array)):
        raise ModelError(f"{name}: all entries must be finite")
    return array


@dataclass(frozen=True, eq=False)
class Lifted:
    """The lifted matrices of eq. (2) over a window of length ``L`` (samples by time, then channel).

    Attributes
    ----------
    F : ndarray, shape (L p, n)
        Block rows ``C A^k``, ``k = 0 .. L-1``.
    G : ndarray, shape (L p, L m)
        Block lower-triangular Toeplitz matrix of ``D, CB, CAB, ...``.
    H : ndarray, shape (L p, L p)
        Block lower-triangular Toeplitz matrix of ``D_d, CE, CAE, ...`` (invertible).
    n_inputs, n_outputs : int
        ``m`` and ``p`` (1 for a SISO model: then ``G, H`` are ``L x L`` lower triangular).
    """

    F: NDArray[np.float64]
    G: NDArray[np.float64]
    H: NDArray[np.float64]
    n_inputs: int = 1
    n_outputs: int = 1

    @property
    def L(self) -> int:
        return self.F.shape[0] // self.n_outputs

    def solver(self) -> BlockTriangularSolver:
        """A solver of ``H_L z = b`` (block forward substitution, never ``H_L^{-1}``)."""
        return BlockTriangularSolver.of(self.H, self.n_outputs)


@dataclass(frozen=True, eq=False)
class BlockTriangularSolver:
    r"""Solves ``H_L z = b`` for a block lower-triangular ``H_L`` with invertible ``p x p`` diagonal blocks.

    When the diagonal block ``D_d`` is lower triangular (every SISO model, and ``D_d = I``),
    ``H_L`` is lower triangular and one triangular solve does it.  Otherwise
    ``H_L = (I_L \otimes D_d) K`` with ``K = (I_L \otimes D_d)^{-1} H_L`` unit lower triangular
    (its diagonal blocks are ``I``): ``z = K^{-1} (I_L \otimes D_d)^{-1} b``, an LU solve with
    ``D_d`` per block and one unit-triangular solve.  ``H_L^{-1}`` is never formed.
    """

    T: NDArray[np.float64]  # H_L (lower triangular) or K (unit lower triangular)
    block_lu: tuple[NDArray[np.float64], NDArray[np.int32]] | None  # LU of D_d, None: T is H_L
    p: int

    @classmethod
    def of(cls, H: NDArray[np.float64], p: int) -> BlockTriangularSolver:
        """The solver of ``H`` (``L p x L p``, block lower triangular with ``p x p`` blocks)."""
        if p == 1 or H.shape[0] == 0 or not np.any(np.triu(H[:p, :p], 1)):
            return cls(np.asfortranarray(H), None, p)
        lu = scipy.linalg.lu_factor(H[:p, :p], check_finite=False)
        K = _block_solve(lu, H, p)
        return cls(np.asfortranarray(K), lu, p)

    def solve(self, rhs: ArrayLike) -> NDArray[np.float64]:
        """``H_L^{-1} rhs`` for ``rhs`` of shape ``(L p,)`` or ``(L p, k)``."""
        rhs = np.asarray(rhs, dtype=float)
        if self.T.shape[0] == 0:
            return np.array(rhs, dtype=float)
        if self.block_lu is None:
            return scipy.linalg.solve_triangular(self.T, rhs, lower=True, check_finite=False)
        z = _block_solve(self.block_lu, rhs, self.p)
        return scipy.linalg.solve_triangular(self.T, z, lower=True, unit_diagonal=True, check_finite=False)


def _block_solve(lu: Any, rhs: NDArray[np.float64], p: int) -> NDArray[np.float64]:
    """``(I_L kron D_d)^{-1} rhs`` from the LU factors of ``D_d``: one solve per block of ``p`` rows."""
    vector = rhs.ndim == 1
    columns = rhs.reshape(rhs.shape[0], -1)
    L, k = columns.shape[0] // p, columns.shape[1]
    stacked = columns.reshape(L, p, k).transpose(1, 0, 2).reshape(p, L * k)
    solved = scipy.linalg.lu_solve(lu, stacked, check_finite=False)
    out = solved.reshape(p, L, k).transpose(1, 0, 2).reshape(L * p, k)
    return out.reshape(-1) if vector else out


class StateSpaceMatrices(NamedTuple):
    """The matrices of a model in 2-d form: ``A`` (n, n), ``B`` (n, m), ``C`` (p, n), ``D`` (p, m),
    ``E`` (n, p), ``D_d`` (p, p)."""

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    D: NDArray[np.float64]
    E: NDArray[np.float64]
    D_d: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class LTIModel:
    r"""A discrete-time LTI model with disturbance (eq. 1, state-space form of docs/conventions.rst).

    .. math::

        x(t+1) = A x(t) + B u(t) + E d(t), \qquad y(t) = C x(t) + D u(t) + D_d d(t)

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n,) or (n, m)
        A 1-d ``B`` (or a column ``(n, 1)``) is a single input.
    C : array_like, shape (n,) or (p, n)
        A 1-d ``C`` (or a row ``(1, n)``) is a single output.
    D : float or array_like, shape (p, m)
        Direct feedthrough of the input.
    E : array_like, shape (n,) or (n, p)
        Disturbance input matrix; as many disturbances as outputs (``H`` square).
    D_d : float or array_like, shape (p, p)
        Direct feedthrough of the disturbance; invertible (``H`` invertible): nonzero for ``p = 1``.
    Ts : float
        Sampling time, positive.
    name : str
        Name used in reports and banks.
    theta : tuple of float, optional
        The parameter of the family the model comes from.
    coordinates : str, optional
        A label of the state's coordinates when they are physical quantities (``"y, dy/dt"``
        for :func:`pitch_actuator`).  At a plant switch between two models with the same label
        the state carries over as it is; otherwise it is mapped so that the output continues
        (see :func:`carry_state`).  None: the realisation's own coordinates.

    The arrays are stored as read-only copies; a model is immutable, which lets :meth:`lift`
    cache its result per window length.  A SISO model (``m = p = 1``) stores ``B, C, E`` as
    vectors of shape ``(n,)`` and ``D, D_d`` as floats; any other model stores ``B`` (n, m),
    ``C`` (p, n), ``D`` (p, m), ``E`` (n, p), ``D_d`` (p, p).  :attr:`matrices` is the 2-d form
    of either.
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    D: Any  # float (SISO) or ndarray (p, m)
    E: NDArray[np.float64]
    D_d: Any  # float (SISO) or ndarray (p, p)
    Ts: float
    name: str = "model"
    theta: tuple[float, ...] | None = None
    coordinates: str | None = None
    _lift_cache: dict[int, Lifted] = field(default_factory=dict, init=False, repr=False, compare=False)
    _matrices: StateSpaceMatrices | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        A = _matrix(self.A, "A")
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
            raise ModelError(f"A: expected a square (n, n) matrix with n >= 1, got shape {A.shape}")
        n = A.shape[0]
        B2, C2, E2, D2, D_d2 = _model_matrices(n, self.B, self.C, self.E, self.D, self.D_d)
        siso = B2.shape[1] == 1 and C2.shape[0] == 1
        D: Any
        D_d: Any
        if siso:  # the vector form of the paper (and of every SISO reader)
            B, C, E = B2.reshape(n), C2.reshape(n), E2.reshape(n)
            D, D_d = float(D2[0, 0]), float(D_d2[0, 0])
        else:
            B, C, E, D, D_d = B2, C2, E2, _readonly(D2), _readonly(D_d2)
        Ts = _finite_float(self.Ts, "Ts")
        if Ts <= 0.0:
            raise ModelError(f"Ts: the sampling time must be > 0, got {Ts}")
        if not isinstance(self.name, str):
            raise ModelError(f"name: expected a string, got {self.name!r}")
        if self.coordinates is not None and (not isinstance(self.coordinates, str) or not self.coordinates):
            raise ModelError(f"expected a non-empty label or None, got {self.coordinates!r}", field="coordinates")
        theta = self.theta
        if theta is not None:
            theta_array = _real_array(theta, "theta", "a sequence of real numbers").reshape(-1)
            if not np.isfinite(theta_array).all():
                raise ModelError(f"theta: all entries must be finite, got {theta!r}")
            theta = tuple(float(v) for v in theta_array)
        set_(self, "A", _readonly(A))
        set_(self, "B", _readonly(B))
        set_(self, "C", _readonly(C))
        set_(self, "E", _readonly(E))
        set_(self, "D", D)
        set_(self, "D_d", D_d)
        set_(self, "Ts", Ts)
        set_(self, "theta", theta)
        set_(self, "_matrices", StateSpaceMatrices(self.A, _readonly(B2), _readonly(C2), _readonly(D2),
                                                   _readonly(E2), _readonly(D_d2)))

    # ------------------------------------------------------------------ properties
    @property
    def n_states(self) -> int:
        """The state dimension ``n``."""
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        """The number of inputs ``m``."""
        return self.matrices.B.shape[1]

    @property
    def n_outputs(self) -> int:
        """The number of outputs ``p`` (and of disturbances)."""
        return self.matrices.C.shape[0]

    @property
    def is_siso(self) -> bool:
        """True for one input and one output (stored in the vector form of the paper)."""
        return self.B.ndim == 1  # the vector form: B (n,) and C (n,) exactly when m = p = 1

    @property
    def matrices(self) -> StateSpaceMatrices:
        """``A, B, C, D, E, D_d`` as 2-d arrays (``B`` (n, m), ``C`` (p, n), ``D`` (p, m), ...), read-only."""
        return cast(StateSpaceMatrices, self._matrices)  # set in __post_init__

    @property
    def disturbance_is_identity(self) -> bool:
        """True when ``H`` is the identity operator (``E = 0``, ``D_d = I``)."""
        if not self.is_siso:
            return bool(np.array_equal(self.D_d, np.eye(self.n_outputs)) and not np.any(self.E))
        return self.D_d == 1.0 and not np.any(self.E)

    @property
    def disturbance_is_static(self) -> bool:
        """True when ``H = D_d`` (``E = 0``), so that ``H_L = D_d I``."""
        return not self.E.any()

    def with_name(self, name: str) -> LTIModel:
        """The same model under another name."""
        return replace(self, name=name)

    def __repr__(self) -> str:
        theta = "" if self.theta is None else f", theta={self.theta}"
        sizes = "" if self.is_siso else f", n_inputs={self.n_inputs}, n_outputs={self.n_outputs}"
        return f"LTIModel(name={self.name!r}, n_states={self.n_states}{sizes}, Ts={self.Ts}{theta})"

    # ------------------------------------------------------------------ eq. (2)
    def markov(self, L: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The first ``L`` Markov parameters of ``G`` (``D, CB, CAB, ...``) and of ``H``.

        Shapes ``(L,)`` and ``(L,)`` for a SISO model, ``(L, p, m)`` and ``(L, p, p)`` otherwise.
        """
        L = _window_length(L)
        if not self.is_siso:
            return self._markov_blocks(L)
        g = np.empty(L)
        h = np.empty(L)
        if L == 0:
            return g, h
        g[0], h[0] = self.D, self.D_d
        row = self.C.copy()  # C A^(k-1)
        for k in range(1, L):
            g[k] = row @ self.B
            h[k] = row @ self.E
            row = row @ self.A
        return g, h

    def _markov_blocks(self, L: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        A, B, C, D, E, D_d = self.matrices
        p, m = D.shape
        g = np.empty((L, p, m))
        h = np.empty((L, p, p))
        if L == 0:
            return g, h
        g[0], h[0] = D, D_d
        rows = C.copy()  # C A^(k-1)
        for k in range(1, L):
            g[k] = rows @ B
            h[k] = rows @ E
            rows = rows @ A
        return g, h

    def lift(self, L: int, *, warn: bool = True) -> Lifted:
        r"""The lifted matrices ``F_L, G_L, H_L`` of eq. (2), cached per ``L``.

        .. math::

            \mathbf{y} = F_L x_0 + G_L \mathbf{u} + H_L \mathbf{d}

        Warns with :class:`NumericalWarning` when ``A`` is unstable and ``A^k`` grows beyond
        ``1e8`` over the window, or when ``cond(H_L)`` exceeds ``1e12`` (a disturbance model
        whose inverse is unstable): the fit (2) then loses most of its digits.  ``warn=False``
        skips that check (used for the many throw-away models of a vicinity search).
        """
        L = _window_length(L)
        cached = self._lift_cache.get(L)
        if cached is not None:
            return cached
        if not self.is_siso:
            return self._lift_blocks(L, warn)
        n = self.n_states
        F = np.empty((L, n))
        power = np.eye(n)
        max_power = 1.0
        for k in range(L):
            F[k] = self.C @ power
            power = power @ self.A
            if warn:
                max_power = max(max_power, float(np.max(np.abs(power))))
        g, h = self.markov(L)
        G = _lower_toeplitz(g)
        H = _lower_toeplitz(h)
        if warn:
            self._warn_if_ill_conditioned(L, max_power, H)
        lifted = Lifted(_readonly(F), _readonly(G), _readonly(H))
        self._lift_cache[L] = lifted
        return lifted

    def _lift_blocks(self, L: int, warn: bool) -> Lifted:
        """The block form of :meth:`lift` (``m`` or ``p`` > 1): block rows by time, then channel."""
        A, _, C, _, _, _ = self.matrices
        n, p, m = self.n_states, self.n_outputs, self.n_inputs
        F = np.empty((L * p, n))
        power = np.eye(n)
        max_power = 1.0
        for k in range(L):
            F[k * p:(k + 1) * p] = C @ power
            power = power @ A
            if warn:
                max_power = max(max_power, float(np.max(np.abs(power))))
        g, h = self._markov_blocks(L)
        G = _block_lower_toeplitz(g)
        H = _block_lower_toeplitz(h)
        if warn:
            self._warn_if_ill_conditioned(L, max_power, H)
        lifted = Lifted(_readonly(F), _readonly(G), _readonly(H), n_inputs=m, n_outputs=p)
        self._lift_cache[L] = lifted
        return lifted

    def _warn_if_ill_conditioned(self, L: int, max_power: float, H: NDArray[np.float64]) -> None:
        if max_power > GROWTH_WARN_LIMIT:
            radius = float(np.max(np.abs(np.linalg.eigvals(self.A))))
            if radius > 1.0:
                warnings.warn(
                    f"model {self.name!r}: A is unstable (spectral radius {radius:.4g}) and the entries"
                    f" of A^k reach {max_power:.3g} over a window of {L}; the lifted matrices of (2)"
                    " lose accuracy (shorten the window or rescale the model)",
                    NumericalWarning,
                    stacklevel=3,
                )
        if L > 1 and not self.disturbance_is_static:
            if self.is_siso or not np.any(np.triu(H, 1)):
                rcond, info = scipy.linalg.lapack.dtrcon(H, norm="1", uplo="L", diag="N")
            else:  # a general D_d: the LU estimate (H_L^{-1} is not formed)
                lu, _, info = scipy.linalg.lapack.dgetrf(H)
                rcond, info = scipy.linalg.lapack.dgecon(lu, float(np.max(np.sum(np.abs(H), axis=0))),
                                                         norm="1") if info == 0 else (0.0, 0)
            if info == 0 and (rcond == 0.0 or 1.0 / rcond > COND_H_WARN_LIMIT):
                cond = math.inf if rcond == 0.0 else 1.0 / rcond
                warnings.warn(
                    f"model {self.name!r}: H_L is ill-conditioned (cond ~ {cond:.3g} over a window of"
                    f" {L}); H^{{-1}}(y - G u) in (2) loses accuracy (the inverse disturbance model is"
                    " unstable or nearly so)",
                    NumericalWarning,
                    stacklevel=3,
                )

    # ------------------------------------------------------------------ simulation
    def simulate(
        self, u: ArrayLike, x0: ArrayLike | None = None, d: ArrayLike | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Simulate eq. (1) from ``x0`` (default 0) with inputs ``u`` and disturbances ``d`` (default 0).

        For a SISO model ``u, d`` have shape ``(L,)``; otherwise ``u`` has shape ``(L, m)`` and
        ``d`` ``(L, p)`` (a 1-d ``u`` is accepted when ``m = 1``, a 1-d ``d`` when ``p = 1``).

        Returns
        -------
        y : ndarray, shape (L,) or (L, p)
            ``y(0) .. y(L-1)``.
        x_final : ndarray, shape (n,)
            The state ``x(L)`` after the last input.
        """
        if not self.is_siso:
            return self._simulate_blocks(u, x0, d)
        u = _real_array(u, "u", "a sequence of real inputs").reshape(-1)
        L = u.shape[0]
        if not np.all(np.isfinite(u)):
            raise ModelError("u: all inputs must be finite")
        d = np.zeros(L) if d is None else _real_array(d, "d", "a sequence of real disturbances").reshape(-1)
        if d.shape != (L,) or not np.all(np.isfinite(d)):
            raise ModelError(f"d: expected {L} finite disturbances (one per input), got shape {d.shape}")
        x = self._state(x0, "x0")
        y = np.empty(L)
        A, B, C, E = self.A, self.B, self.C, self.E
        for k in range(L):
            y[k] = C @ x + self.D * u[k] + self.D_d * d[k]
            x = A @ x + B * u[k] + E * d[k]
        return y, x

    def step(self, x: ArrayLike, u: Any, d: Any = 0.0) -> tuple[Any, NDArray[np.float64]]:
        """One step of eq. (1): returns ``(y(t), x(t+1))`` from ``x(t), u(t), d(t)``.

        SISO: ``u, d`` and ``y`` are floats.  Otherwise ``u`` has shape ``(m,)``, ``d`` ``(p,)``
        (a scalar ``d`` is the same value on every channel) and ``y`` is an ndarray ``(p,)``.
        """
        x = self._state(x, "x")
        if not self.is_siso:
            A, B, C, D, E, D_d = self.matrices
            u_vector = self._signal(u, self.n_inputs, "u", 1)[0]
            d_vector = (np.full(self.n_outputs, _finite_float(d, "d")) if np.ndim(d) == 0
                        else self._signal(d, self.n_outputs, "d", 1)[0])
            return C @ x + D @ u_vector + D_d @ d_vector, A @ x + B @ u_vector + E @ d_vector
        u = _finite_float(u, "u")
        d = _finite_float(d, "d")
        # ndarray.dot: the BLAS call of ``@`` (bit for bit) at half the overhead on these tiny arrays
        y = float(self.C.dot(x) + self.D * u + self.D_d * d)
        return y, self.A.dot(x) + self.B * u + self.E * d

    def _signal(self, value: Any, channels: int, name: str, length: int | None) -> NDArray[np.float64]:
        """A finite signal of shape ``(L, channels)`` (a 1-d array is one channel, or one sample)."""
        array = _real_array(value, name, "a real signal")
        if array.ndim == 0 and channels == 1:
            array = array.reshape(1)
        if array.ndim == 1 and (channels == 1 or length == 1):
            array = array.reshape(-1, channels) if channels == 1 else array.reshape(1, -1)
        if array.ndim != 2 or array.shape[1] != channels or (length is not None and array.shape[0] != length):
            rows = "L" if length is None else str(length)
            raise ModelError(f"{name}: expected shape ({rows}, {channels}) (one column per channel), got {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ModelError(f"{name}: all entries must be finite")
        return array

    def _simulate_blocks(self, u: Any, x0: Any, d: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        A, B, C, D, E, D_d = self.matrices
        u_array = self._signal(u, self.n_inputs, "u", None)
        L = u_array.shape[0]
        d_array = np.zeros((L, self.n_outputs)) if d is None else self._signal(d, self.n_outputs, "d", L)
        x = self._state(x0, "x0")
        y = np.empty((L, self.n_outputs))
        for k in range(L):
            y[k] = C @ x + D @ u_array[k] + D_d @ d_array[k]
            x = A @ x + B @ u_array[k] + E @ d_array[k]
        return y, x

    def _state(self, x: ArrayLike | None, name: str) -> NDArray[np.float64]:
        n = self.A.shape[0]
        if x is None:
            return np.zeros(n)
        if type(x) is np.ndarray and x.dtype is _FLOAT64 and x.shape == (n,) and math.isfinite(x.dot(x)):
            return x.copy()  # the per-step case: a finite float state (the scalar test; the mask when it fails)
        state = _real_array(x, name, "a real state vector").reshape(-1)
        if state.shape != (n,) or not np.all(np.isfinite(state)):
            raise ModelError(f"{name}: expected a finite state of shape ({n},), got shape {state.shape}")
        return state


def _siso_model(A: NDArray[np.float64], B: NDArray[np.float64], C: NDArray[np.float64], D: float,
                E: NDArray[np.float64], D_d: float, Ts: float, name: str, theta: tuple[float, ...] | None,
                coordinates: str | None) -> LTIModel:
    """``LTIModel(A, B, C, D, E, D_d, Ts, name=name, theta=theta, coordinates=coordinates)`` of data known valid.

    For a family's builder, whose matrices are finite by construction: float arrays ``A`` (n, n),
    ``B, C, E`` (n,), float ``D``, ``D_d != 0`` and ``Ts > 0``, a tuple of floats ``theta``.  The
    same model, field by field, as the checked constructor makes (read-only copies, the 2-d forms
    of :attr:`LTIModel.matrices`), without the checks.
    """
    n = A.shape[0]
    model = object.__new__(LTIModel)
    A_ro, B_ro, C_ro, E_ro = _readonly(A), _readonly(B), _readonly(C), _readonly(E)
    # the 2-d forms as read-only views of the vectors (the checked constructor's are copies: the same entries)
    matrices = StateSpaceMatrices(A_ro, B_ro.reshape(n, 1), C_ro.reshape(1, n), _readonly(np.array([[D]])),
                                  E_ro.reshape(n, 1), _readonly(np.array([[D_d]])))
    model.__dict__.update(A=A_ro, B=B_ro, C=C_ro, D=float(D), E=E_ro, D_d=float(D_d), Ts=Ts, name=name,
                          theta=theta, coordinates=coordinates, _lift_cache={}, _matrices=matrices)
    return model


def _window_length(L: Any) -> int:
    if isinstance(L, bool) or not isinstance(L, int | np.integer) or L < 0:
        raise ModelError(f"L: the window length must be an integer >= 0, got {L!r}")
    return int(L)


def _lower_toeplitz(first_column: NDArray[np.float64]) -> NDArray[np.float64]:
    L = first_column.shape[0]
    if L == 0:
        return np.zeros((0, 0))
    return scipy.linalg.toeplitz(first_column, np.zeros(L))


def _block_lower_toeplitz(blocks: NDArray[np.float64]) -> NDArray[np.float64]:
    """The block lower-triangular Toeplitz matrix with first block column ``blocks`` (L, r, c)."""
    L, r, c = blocks.shape
    out = np.zeros((L, r, L, c))
    for k in range(L):
        for j in range(k + 1):
            out[k, :, j, :] = blocks[k - j]
    return out.reshape(L * r, L * c)


def _model_matrices(
    n: int, B: Any, C: Any, E: Any, D: Any, D_d: Any
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
           NDArray[np.float64]]:
    """``B`` (n, m), ``C`` (p, n), ``E`` (n, p), ``D`` (p, m), ``D_d`` (p, p) from the shapes accepted.

    1-d ``B, C, E`` and scalar ``D, D_d`` are the single-channel (SISO) forms; ``(n, 1)`` and
    ``(1, n)`` as well.  ``H`` invertible needs ``E`` with ``p`` columns and ``D_d`` invertible.
    """
    B_array = _matrix(B, "B")
    if B_array.ndim == 1 or B_array.ndim == 0:
        if B_array.shape != (n,):
            raise ModelError(f"B: expected a single input, shape ({n},) (n = {n} states), or an ({n}, m)"
                             f" matrix, got {B_array.shape}")
        B_array = B_array.reshape(n, 1)
    elif B_array.ndim != 2 or B_array.shape[0] != n or B_array.shape[1] < 1:
        raise ModelError(f"B: expected shape ({n},) or ({n}, m) (n = {n} states), got {B_array.shape}")
    m = B_array.shape[1]
    C_array = _matrix(C, "C")
    if C_array.ndim == 1 or C_array.ndim == 0:
        if C_array.shape != (n,):
            raise ModelError(f"C: expected a single output, shape ({n},) (n = {n} states), or a (p, {n})"
                             f" matrix, got {C_array.shape}")
        C_array = C_array.reshape(1, n)
    elif C_array.ndim != 2 or C_array.shape[1] != n or C_array.shape[0] < 1:
        raise ModelError(f"C: expected shape ({n},) or (p, {n}) (n = {n} states), got {C_array.shape}")
    p = C_array.shape[0]
    E, D, D_d = _real_array(E, "E"), _real_array(D, "D"), _real_array(D_d, "D_d")  # ragged lists refused here
    single_output = E.ndim <= 1 and D.size == 1 and D_d.size == 1
    if p > 1 and single_output:
        raise ModelError(f"C: {p} outputs (shape {C_array.shape}), but D, E and D_d have the shapes of a"
                         f" single output; give D ({p}, {m}), E ({n}, {p}) and D_d ({p}, {p})")
    E_array = _matrix(E, "E")
    if E_array.ndim <= 1:
        if E_array.shape != (n,) or p != 1:
            raise ModelError(f"E: expected shape ({n}, {p}) (n = {n} states, one disturbance per output),"
                             f" got {E_array.shape}")
        E_array = E_array.reshape(n, 1)
    elif E_array.ndim != 2 or E_array.shape[0] != n:
        raise ModelError(f"E: expected shape ({n}, {p}) (n = {n} states, one disturbance per output),"
                         f" got {E_array.shape}")
    elif E_array.shape[1] != p:
        raise ModelError(f"E: {E_array.shape[1]} disturbances for {p} outputs; H invertible needs as many"
                         f" disturbances as outputs (q = p), expected shape ({n}, {p})")
    if p == 1 and m == 1:
        D_array = np.array([[_finite_float(D, "D")]])
    else:
        D_array = _matrix(D, "D")
        if D_array.shape != (p, m):
            raise ModelError(f"D: expected shape ({p}, {m}) (p = {p} outputs, m = {m} inputs), got {D_array.shape}")
    if p == 1:
        D_d_value = _finite_float(D_d, "D_d")
        if D_d_value == 0.0:
            raise ModelError("D_d: must be nonzero, else H is not invertible")
        D_d_array = np.array([[D_d_value]])
    else:
        D_d_array = _matrix(D_d, "D_d")
        if D_d_array.shape != (p, p):
            raise ModelError(f"D_d: expected shape ({p}, {p}) (one disturbance per output: H square),"
                             f" got {D_d_array.shape}")
        singular = np.linalg.svd(D_d_array, compute_uv=False)
        if not singular[-1] > p * np.finfo(float).eps * singular[0]:
            raise ModelError(f"D_d: must be invertible, else H is not invertible (singular values {singular})")
    return B_array, C_array, E_array, D_array, D_d_array


def carry_state(old: LTIModel, new: LTIModel, x: ArrayLike) -> NDArray[np.float64]:
    r"""The state of ``new`` that continues the state ``x`` of ``old`` at a plant switch.

    A plant that changes model keeps its physical state, but two models may realise their state
    in different coordinates (a transfer function's canonical form, a scaled or permuted state
    space).  The rule, in this order:

    1. ``x`` as it is when both models label the same physical ``coordinates`` (every
       :func:`pitch_actuator` does), when ``new`` is ``old``, or when they share ``A`` and ``C``
       (then the rule below gives ``x`` as well);
    2. otherwise the state whose zero-input output continues the old model's: with the
       observability matrices :math:`O_m` of rows :math:`C_m A_m^k`, :math:`k = 0 .. L-1`,
       :math:`L = \max(n_{old}, n_{new})` (the ``F_L`` of eq. 2),

       .. math::

           x_{new} = rg\min \{\|x\|_2 : x 	ext{ minimises } \|O_{new} x - O_{old} x_{old}\|_2\},

       the minimum-norm least-squares solution (the pseudo-inverse).  When ``new`` is observable
       and of the old model's order, this is exact: ``y`` and its next ``L - 1`` zero-input
       samples (the output and its derivatives) continue.  When ``new`` has a lower order, the
       continuation is the closest in least squares.  When ``new`` is unobservable (``O_new`` rank
       deficient), the part of its state the output cannot see starts at 0 (the minimum norm),
       and the observable part matches the old zero-input output in least squares (exactly when
       that output is one ``new`` can produce).

    Parameters
    ----------
    old, new : LTIModel
        The plant's model before and after the switch (any orders).
    x : array_like, shape (old.n_states,)
        The state of ``old`` at the switch (after its last step).

    Returns
    -------
    ndarray, shape (new.n_states,)
    """
    if not isinstance(old, LTIModel) or not isinstance(new, LTIModel):
        raise ModelError("expected two LTIModel", field="old" if not isinstance(old, LTIModel) else "new")
    state = old._state(x, "x")
    same = new is old or (old.coordinates is not None and old.coordinates == new.coordinates) or (
        old.A.shape == new.A.shape and np.array_equal(old.A, new.A) and np.array_equal(old.C, new.C))
    if same and new.n_states == old.n_states:
        return state.copy()
    L = max(old.n_states, new.n_states)
    target = old.lift(L, warn=False).F @ state
    solution, *_ = np.linalg.lstsq(new.lift(L, warn=False).F, target, rcond=None)
    return np.asarray(solution, dtype=float)


# ---------------------------------------------------------------------- constructors
def _sampling_time(Ts: Any) -> float:
    Ts = _finite_float(Ts, "Ts")
    if Ts <= 0.0:
        raise ModelError(f"Ts: the sampling time must be > 0, got {Ts}")
    return Ts


def zoh(
    A: ArrayLike, B: ArrayLike, Ts: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r"""Zero-order-hold discretisation of ``dx/dt = A x + B u``.

    ``[[A_d, B_d], [0, I]] = expm([[A, B], [0, 0]] Ts)``.
    """
    A = _matrix(A, "A")
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ModelError(f"A: expected a square matrix, got shape {A.shape}")
    n = A.shape[0]
    B = _matrix(B, "B").reshape(n, -1) if np.size(B) else np.zeros((n, 1))
    Ts = _sampling_time(Ts)
    m = B.shape[1]
    augmented = np.zeros((n + m, n + m))
    augmented[:n, :n] = A * Ts
    augmented[:n, n:] = B * Ts
    with np.errstate(all="ignore"):
        exponential = scipy.linalg.expm(augmented) if np.all(np.isfinite(augmented)) else augmented
    if not np.all(np.isfinite(exponential)):
        scale = float(np.max(np.abs(A))) * Ts if A.size else 0.0
        raise ModelError(f"the zero-order hold expm(A Ts) is not finite (the entries of A Ts reach {scale:.3g}): "
                         "the model is too fast or too unstable for the sampling time", field="A")
    return exponential[:n, :n], exponential[:n, n:]


def _static_state_space(
    A: NDArray[np.float64], B: NDArray[np.float64], C: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """A static gain has no state; give it one unobservable, uncontrollable state (n >= 1).

    ``B, C`` keep their form: vectors (SISO) or ``(0, m)`` and ``(p, 0)`` matrices.
    """
    if A.size == 0:
        if B.ndim == 2 or C.ndim == 2:
            return np.zeros((1, 1)), np.zeros((1, B.shape[-1])), np.zeros((C.shape[0], 1))
        return np.zeros((1, 1)), np.zeros(1), np.zeros(1)
    return A, B, C


def _state_space(A: Any, B: Any, C: Any, D: Any) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """``A`` (n, n), ``B`` (n, m), ``C`` (p, n), ``D`` (p, m) from a state-space model of any size.

    1-d ``B`` and ``C`` are a single input and a single output; a scalar ``D`` is accepted for one
    input and one output, and ``D = 0`` for any size (no feedthrough).  A static gain gets one
    dummy state.
    """
    A = _matrix(A, "A")
    if A.size == 0:
        A = np.zeros((0, 0))
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ModelError(f"A: expected a square (n, n) matrix, got shape {A.shape}")
    n = A.shape[0]
    B = _matrix(B, "B")
    C = _matrix(C, "C")
    D = _matrix(D, "D")
    if B.ndim <= 1:
        if B.size != n:
            raise ModelError(f"B: expected a single input, shape ({n},) or ({n}, 1), or an ({n}, m) matrix,"
                             f" got {B.shape}")
        B = B.reshape(n, 1)
    elif B.ndim != 2 or B.shape[0] != n or B.shape[1] < 1:
        raise ModelError(f"B: expected shape ({n}, m) (n = {n} states, m inputs), got {B.shape}")
    if C.ndim <= 1:
        if C.size != n:
            raise ModelError(f"C: expected a single output, shape ({n},) or (1, {n}), or a (p, {n}) matrix,"
                             f" got {C.shape}")
        C = C.reshape(1, n)
    elif C.ndim != 2 or C.shape[1] != n or C.shape[0] < 1:
        raise ModelError(f"C: expected shape (p, {n}) (p outputs, n = {n} states), got {C.shape}")
    p, m = C.shape[0], B.shape[1]
    if D.size == 1 and (p, m) == (1, 1):
        D = D.reshape(1, 1)
    elif D.size == 1 and D.ndim < 2 and float(D.reshape(())) == 0.0:
        D = np.zeros((p, m))
    elif D.shape != (p, m):
        raise ModelError(f"D: expected shape ({p}, {m}) (p = {p} outputs, m = {m} inputs), got {D.shape}")
    A, B, C = _static_state_space(A, B, C)
    return A, B, C, D


def from_discrete_ss(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    D: ArrayLike,
    Ts: float,
    E: ArrayLike | None = None,
    D_d: ArrayLike = 1.0,
    name: str = "model",
    theta: Sequence[float] | None = None,
    coordinates: str | None = None,
) -> LTIModel:
    """A model from discrete-time state-space matrices; ``H = identity`` unless ``E, D_d`` given.

    Any number of inputs and outputs: ``B`` (n, m), ``C`` (p, n), ``D`` (p, m) (``D = 0``: no
    feedthrough); ``E`` (n, p) defaults to 0 and a scalar ``D_d`` is ``D_d I_p``.

    ``coordinates`` labels a state made of physical quantities (see :class:`LTIModel`): models
    with the same label keep the state as it is at a plant switch.
    """
    A, B, C, D = _state_space(A, B, C, D)
    p = C.shape[0]
    E_value: Any = np.zeros((A.shape[0], p)) if E is None else _matrix(E, "E")
    if p > 1 and np.size(D_d) == 1:
        D_d = _finite_float(D_d, "D_d") * np.eye(p)
    return LTIModel(A, B, C, D, E_value, D_d, _sampling_time(Ts), name=name,
                    theta=None if theta is None else tuple(theta), coordinates=coordinates)


def from_continuous_ss(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    D: ArrayLike,
    Ts: float,
    name: str = "model",
    theta: Sequence[float] | None = None,
    coordinates: str | None = None,
) -> LTIModel:
    """Zero-order-hold discretisation of a continuous-time state-space model; ``H = identity``.

    Any number of inputs and outputs (``B`` (n, m), ``C`` (p, n), ``D`` (p, m)), as
    :func:`from_discrete_ss`.  The zero-order hold keeps the state's coordinates, so
    ``coordinates`` (see :class:`LTIModel`) labels the sampled model's state as well.
    """
    A, B, C, D = _state_space(A, B, C, D)
    Ad, Bd = zoh(A, B, Ts)
    return from_discrete_ss(Ad, Bd, C, D, Ts, name=name, theta=theta, coordinates=coordinates)


PITCH_COORDINATES = "y, dy/dt"


def pitch_actuator(zeta: float, omega: float, Ts: float, name: str = "pitch") -> LTIModel:
    r"""The blade pitch actuator of Section 5, ``omega^2 / (s^2 + 2 zeta omega s + omega^2)``.

    Realised in the physical coordinates of docs/conventions.rst, ``x = [y, dy/dt]``:
    ``A = [[0, 1], [-omega^2, -2 zeta omega]]``, ``B = [0, omega^2]'``, ``C = [1, 0]``, ``D = 0``,
    discretised by zero-order hold, ``H = identity``, ``theta = (zeta, omega)`` and
    ``coordinates = "y, dy/dt"`` (:data:`PITCH_COORDINATES`): at a switch between two pitch
    actuators the state carries over as it is.

    Parameters
    ----------
    zeta : float
        Damping ratio (finite; a negative value gives an unstable model).
    omega : float
        Natural frequency in rad/s, > 0.
    Ts : float
        Sampling time in s.
    """
    zeta = _finite_float(zeta, "zeta")
    omega = _finite_float(omega, "omega")
    if omega <= 0.0:
        raise ModelError(f"omega: the natural frequency must be > 0, got {omega}")
    omega2, damping = omega * omega, 2.0 * zeta * omega
    if not (math.isfinite(omega2) and math.isfinite(damping)):
        raise ModelError(f"too large: omega^2 = {omega2} and 2 zeta omega = {damping} must be finite", field="omega")
    A = np.array([[0.0, 1.0], [-omega2, -damping]])
    B = np.array([0.0, omega2])
    return from_continuous_ss(A, B, [1.0, 0.0], 0.0, Ts, name=name, theta=(zeta, omega),
                              coordinates=PITCH_COORDINATES)


def _polynomial(coefficients: Any, name: str) -> NDArray[np.float64]:
    array = _matrix(coefficients, name)
    if array.ndim == 2 and 1 in array.shape:
        array = array.reshape(-1)
    if array.ndim == 0:
        array = array.reshape(1)
    if array.ndim != 1:
        raise ModelError(f"{name}: expected a 1-d coefficient array (SISO), got shape {array.shape}")
    trimmed = np.trim_zeros(array, "f")
    return trimmed


def _tf_state_space(
    num: Any, den: Any, num_name: str, den_name: str
) -> tuple[NDArray, NDArray, NDArray, float]:
    """A controllable-canonical realisation of a proper SISO transfer function (descending powers)."""
    num = _polynomial(num, num_name)
    den = _polynomial(den, den_name)
    if den.size == 0:
        raise ModelError(f"{den_name}: the denominator is zero")
    if num.size == 0:
        num = np.zeros(1)
    if num.size > den.size:
        raise ModelError(
            f"{num_name}: the transfer function is improper (numerator degree {num.size - 1} >"
            f" denominator degree {den.size - 1}); it must be proper"
        )
    if den.size == 1:  # a static gain: no state (tf2ss would add a dummy one)
        return np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(num[-1] / den[0])
    from scipy.signal import tf2ss  # scipy.signal takes most of a second to import: only when needed

    with np.errstate(all="ignore"):
        A, B, C, D = tf2ss(num, den)
    if not all(np.all(np.isfinite(M)) for M in (A, B, C, D)):
        raise ModelError("the state-space realisation is not finite: the leading coefficient is too small "
                         f"relative to the others (the coefficients divided by it overflow), got {den[0]!r}",
                         field=den_name)
    return A, B.reshape(-1), C.reshape(-1), float(np.asarray(D).reshape(()))


def from_continuous_tf(
    num: ArrayLike, den: ArrayLike, Ts: float, name: str = "model", theta: Sequence[float] | None = None
) -> LTIModel:
    """ZOH discretisation of a proper continuous-time transfer function ``num(s) / den(s)``.

    Coefficients in descending powers of ``s``; ``H = identity``.
    """
    A, B, C, D = _tf_state_space(num, den, "num", "den")
    if A.size == 0:
        return from_discrete_ss(A, B, C, D, Ts, name=name, theta=theta)
    return from_continuous_ss(A, B, C, D, Ts, name=name, theta=theta)


def from_discrete_tf(
    num_g: ArrayLike,
    den_g: ArrayLike,
    Ts: float,
    num_h: ArrayLike | None = None,
    den_h: ArrayLike | None = None,
    name: str = "model",
    theta: Sequence[float] | None = None,
) -> LTIModel:
    """A model from discrete-time transfer functions ``G(z) = num_g/den_g`` and ``H(z) = num_h/den_h``.

    Coefficients in descending powers of ``z`` (the scipy.signal convention).  Without ``H`` the
    disturbance is the identity.  With ``H``, ``[G H]`` is realised on the stacked state
    ``x = [x_g; x_h]`` (a non-minimal realisation when ``G`` and ``H`` share poles):
    ``A = blkdiag(A_g, A_h)``, ``B = [B_g; 0]``, ``E = [0; B_h]``, ``C = [C_g C_h]``, ``D = D_g``,
    ``D_d = D_h``.  ``H`` must be proper with a nonzero direct feedthrough (``H`` invertible).
    """
    Ts = _sampling_time(Ts)
    A_g, B_g, C_g, D_g = _tf_state_space(num_g, den_g, "num_g", "den_g")
    if num_h is None and den_h is None:
        return from_discrete_ss(A_g, B_g, C_g, D_g, Ts, name=name, theta=theta)
    if num_h is None or den_h is None:
        missing = "num_h" if num_h is None else "den_h"
        raise ModelError(f"{missing}: give both num_h and den_h, or neither (H = identity)")
    num_h_trimmed = _polynomial(num_h, "num_h")
    den_h_trimmed = _polynomial(den_h, "den_h")
    if den_h_trimmed.size and num_h_trimmed.size < den_h_trimmed.size:
        raise ModelError("num_h: H is not invertible (strictly proper: no direct feedthrough);"
                         " num_h and den_h must have the same degree with a nonzero leading coefficient")
    A_h, B_h, C_h, D_h = _tf_state_space(num_h, den_h, "num_h", "den_h")
    if D_h == 0.0:
        raise ModelError("num_h: H is not invertible (zero direct feedthrough)")
    n_g, n_h = A_g.shape[0], A_h.shape[0]
    A = scipy.linalg.block_diag(A_g, A_h) if n_g + n_h else np.zeros((0, 0))
    B = np.concatenate([B_g, np.zeros(n_h)])
    E = np.concatenate([np.zeros(n_g), B_h])
    C = np.concatenate([C_g, C_h])
    if A.size == 0:
        A, B, C = _static_state_space(A, B, C)
        E = np.zeros(1)
    return LTIModel(A, B, C, D_g, E, D_h, Ts, name=name, theta=None if theta is None else tuple(theta))


def _discrete_sampling_time(dt: Any, Ts: float | None, source: str) -> float:
    """The sampling time of a discrete-time python-control or scipy system (``dt is True``: unspecified)."""
    if dt is True:
        if Ts is None:
            raise ModelError(f"Ts: {source} is discrete-time with an unspecified sampling time; give Ts")
        return _sampling_time(Ts)
    dt = _sampling_time(dt)
    if Ts is not None and not math.isclose(_sampling_time(Ts), dt, rel_tol=1e-12, abs_tol=0.0):
        raise ModelError(f"Ts: {Ts} does not match the sampling time {dt} of the discrete-time {source}")
    return dt


def _tf_matrix_state_space(
    num: Sequence[Sequence[Any]], den: Sequence[Sequence[Any]], p: int, m: int
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """A realisation of a ``p x m`` matrix of proper transfer functions, one block per entry.

    Entry ``(i, j)`` is realised by :func:`_tf_state_space` (controllable canonical form) and the
    blocks are stacked: ``A = blkdiag(A_ij)``, the block of ``(i, j)`` is driven by input ``j``
    and read by output ``i``.  The realisation is not minimal when entries share poles (it has
    the sum of the entries' orders as states); it is exact in input-output terms.
    """
    blocks = []
    D = np.zeros((p, m))
    for i in range(p):
        for j in range(m):
            A_ij, B_ij, C_ij, D_ij = _tf_state_space(num[i][j], den[i][j], f"num[{i}][{j}]", f"den[{i}][{j}]")
            D[i, j] = D_ij
            if A_ij.shape[0]:
                blocks.append((i, j, A_ij, B_ij, C_ij))
    n = sum(block[2].shape[0] for block in blocks)
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    C = np.zeros((p, n))
    start = 0
    for i, j, A_ij, B_ij, C_ij in blocks:
        stop = start + A_ij.shape[0]
        A[start:stop, start:stop] = A_ij
        B[start:stop, j] = B_ij
        C[i, start:stop] = C_ij
        start = stop
    return A, B, C, D


def from_control(sys: Any, Ts: float | None = None, name: str = "model") -> LTIModel:
    """A model from a python-control ``StateSpace`` or ``TransferFunction``; ``H = identity``.

    A continuous-time system (``dt = 0``, or ``dt = None``) is discretised by ZOH with ``Ts``
    (required); a discrete-time system keeps its ``dt`` (``Ts``, if given, must match it; with
    ``dt = True``, unspecified, ``Ts`` is required).  MIMO systems are accepted; a MIMO
    ``TransferFunction`` is realised entry by entry (a non-minimal realisation when entries
    share poles, see :func:`_tf_matrix_state_space`).
    """
    import control

    if not isinstance(sys, control.StateSpace | control.TransferFunction):
        raise ModelError("sys: expected a python-control StateSpace or TransferFunction,"
                         f" got {type(sys).__name__}")
    # dt = None is python-control's "either" timebase (static gains get it); treated as continuous,
    # which is exact for a static gain.
    continuous = sys.dt is None or (sys.dt == 0 and sys.dt is not True)
    if continuous:
        if Ts is None:
            raise ModelError("Ts: a continuous-time system needs a sampling time for the ZOH discretisation")
        Ts_value = _sampling_time(Ts)
    else:
        Ts_value = _discrete_sampling_time(sys.dt, Ts, "python-control system")
    if isinstance(sys, control.TransferFunction) and (sys.ninputs != 1 or sys.noutputs != 1):
        A, B, C, D = _tf_matrix_state_space(sys.num, sys.den, sys.noutputs, sys.ninputs)
        if continuous:
            return from_continuous_ss(A, B, C, D, Ts_value, name=name)
        return from_discrete_ss(A, B, C, D, Ts_value, name=name)
    if isinstance(sys, control.TransferFunction):
        num = np.asarray(sys.num[0][0], dtype=float)
        den = np.asarray(sys.den[0][0], dtype=float)
        if continuous:
            return from_continuous_tf(num, den, Ts_value, name=name)
        return from_discrete_tf(num, den, Ts_value, name=name)
    if continuous:
        return from_continuous_ss(sys.A, sys.B, sys.C, sys.D, Ts_value, name=name)
    return from_discrete_ss(sys.A, sys.B, sys.C, sys.D, Ts_value, name=name)


def from_scipy(sys: Any, Ts: float | None = None, name: str = "model") -> LTIModel:
    """A model from a scipy.signal ``lti`` or ``dlti`` (TransferFunction, StateSpace, ZerosPolesGain).

    A continuous-time system is discretised by ZOH with ``Ts`` (required); a discrete-time system
    keeps its ``dt`` (``Ts``, if given, must match it).  ``H = identity``.  A MIMO
    ``StateSpace`` is accepted, and a ``TransferFunction`` with several outputs (scipy's
    one-input, common-denominator form) is converted to state space.
    """
    import scipy.signal as signal

    if not isinstance(sys, signal.lti | signal.dlti):
        raise ModelError(f"sys: expected a scipy.signal lti or dlti system, got {type(sys).__name__}")
    continuous = isinstance(sys, signal.lti)
    if continuous:
        if Ts is None:
            raise ModelError("Ts: a continuous-time system needs a sampling time for the ZOH discretisation")
        Ts_value = _sampling_time(Ts)
    else:
        Ts_value = _discrete_sampling_time(sys.dt, Ts, "scipy.signal system")
    if isinstance(sys, signal.ZerosPolesGain):
        sys = sys.to_tf()
    if isinstance(sys, signal.TransferFunction):
        num = np.atleast_1d(np.asarray(sys.num, dtype=float))
        if num.ndim > 1 and num.shape[0] > 1:
            A, B, C, D = signal.tf2ss(num, np.asarray(sys.den, dtype=float))
            if continuous:
                return from_continuous_ss(A, B, C, D, Ts_value, name=name)
            return from_discrete_ss(A, B, C, D, Ts_value, name=name)
        num = num.reshape(-1)
        den = np.asarray(sys.den, dtype=float)
        if continuous:
            return from_continuous_tf(num, den, Ts_value, name=name)
        return from_discrete_tf(num, den, Ts_value, name=name)
    if isinstance(sys, signal.StateSpace):
        if continuous:
            return from_continuous_ss(sys.A, sys.B, sys.C, sys.D, Ts_value, name=name)
        return from_discrete_ss(sys.A, sys.B, sys.C, sys.D, Ts_value, name=name)
    raise ModelError(f"sys: unsupported scipy.signal system type {type(sys).__name__}")


# ---------------------------------------------------------------------- families, modes, banks
@dataclass(frozen=True)
class ModelFamily:
    """A family of models parametrised by ``theta`` (the paper's ``P_theta`` of eq. 1).

    Parameters
    ----------
    builder : callable
        Maps a parameter vector (1-d ndarray) to an :class:`LTIModel`.  Prefer a picklable
        callable (a module-level function or :func:`functools.partial` of one) so that families
        travel to Dask workers.
    parameter_names : sequence of str
        One name per entry of ``theta``.
    name : str
        Name of the family.
    """

    builder: Callable[[NDArray[np.float64]], LTIModel]
    parameter_names: tuple[str, ...]
    name: str = "family"

    def __post_init__(self) -> None:
        if not callable(self.builder):
            raise ModelError(f"builder: expected a callable theta -> LTIModel, got {self.builder!r}")
        names = tuple(self.parameter_names)
        if not names or not all(isinstance(n, str) for n in names):
            raise ModelError(f"parameter_names: expected a non-empty sequence of strings, got {names!r}")
        object.__setattr__(self, "parameter_names", names)

    @property
    def n_parameters(self) -> int:
        return len(self.parameter_names)

    def __call__(self, theta: ArrayLike) -> LTIModel:
        """The model of parameter ``theta``; its ``theta`` attribute is set to the parameter."""
        if (type(theta) is np.ndarray and theta.dtype is _FLOAT64 and theta.shape == (len(self.parameter_names),)
                and math.isfinite(theta.dot(theta))):  # the per-sample case (the scalar test; the mask when it fails)
            theta_array = theta.copy()
        else:
            theta_array = _real_array(theta, "theta", "a sequence of real parameters").reshape(-1)
            if theta_array.shape != (self.n_parameters,):
                raise ModelError(f"theta: expected {self.n_parameters} parameters {self.parameter_names},"
                                 f" got {theta_array.shape[0]}")
            if not np.isfinite(theta_array).all():
                raise ModelError(f"theta: all parameters must be finite, got {theta_array}")
        model = self.builder(theta_array.copy())
        if not isinstance(model, LTIModel):
            raise ModelError(f"builder: returned {type(model).__name__}, expected an LTIModel")
        as_tuple = tuple(theta_array.tolist())
        if model.theta != as_tuple:
            model = replace(model, theta=as_tuple)
        return model


def _pitch_from_theta(theta: NDArray[np.float64], Ts: float, name: str) -> LTIModel:
    return pitch_actuator(theta[0], theta[1], Ts, name=name)


def pitch_actuator_family(Ts: float, name: str = "pitch") -> ModelFamily:
    """The family of pitch actuators of Section 5, ``theta = (zeta, omega)`` (see :func:`pitch_actuator`)."""
    return ModelFamily(_PitchBuilder(_pitch_from_theta, Ts=_sampling_time(Ts), name=name),
                       ("zeta", "omega"), name=name)


@dataclass(frozen=True)
class Mode:
    r"""An operating mode of the plant: a set :math:`\Theta_n` of parameters (Section 2).

    Either a single model (``radius = 0`` or no family: :math:`\Theta_n = \{\theta_n\}`) or a
    vicinity :math:`\Theta_n = \{\theta : \|\theta - \theta_n\|_2 \le \rho_\theta\}` of the
    nominal parameter ``theta`` in ``family``.

    Parameters
    ----------
    name : str
    model : LTIModel
        The nominal model (``family(theta)`` for a vicinity).
    family : ModelFamily, optional
    theta : sequence of float, optional
        The nominal parameter ``theta_n``; defaults to ``model.theta``.
    radius : float
        ``rho_theta >= 0``; > 0 needs a family.
    """

    name: str
    model: LTIModel
    family: ModelFamily | None = None
    theta: tuple[float, ...] | None = None
    radius: float = 0.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.name, str) or not self.name:
            raise ModelError(f"name: expected a non-empty string, got {self.name!r}")
        if not isinstance(self.model, LTIModel):
            raise ModelError(f"model: expected an LTIModel, got {type(self.model).__name__}")
        radius = _finite_float(self.radius, "radius")
        if radius < 0.0:
            raise ModelError(f"radius: the vicinity radius must be >= 0, got {radius}")
        set_(self, "radius", radius)
        if self.family is not None and not isinstance(self.family, ModelFamily):
            raise ModelError(f"family: expected a ModelFamily, got {type(self.family).__name__}")
        theta = self.theta if self.theta is not None else self.model.theta
        if theta is not None:
            theta_array = _real_array(theta, "theta", "a sequence of real parameters").reshape(-1)
            if not np.isfinite(theta_array).all():
                raise ModelError(f"theta: all entries must be finite, got {theta!r}")
            theta = tuple(float(v) for v in theta_array)
        set_(self, "theta", theta)
        if self.family is not None:
            if theta is None:
                raise ModelError("theta: a mode with a family needs its nominal parameter theta")
            if len(theta) != self.family.n_parameters:
                raise ModelError(f"theta: expected {self.family.n_parameters} parameters"
                                 f" {self.family.parameter_names}, got {len(theta)}")
        elif radius > 0.0:
            raise ModelError(f"family: a vicinity (radius {radius} > 0) needs a model family")

    @classmethod
    def vicinity(cls, name: str, family: ModelFamily, theta: ArrayLike, radius: float) -> Mode:
        """The mode ``{theta' : ||theta' - theta|| <= radius}`` of ``family``, nominal ``family(theta)``."""
        if not isinstance(family, ModelFamily):
            raise ModelError(f"expected a ModelFamily, got {type(family).__name__}", field="family")
        if not isinstance(name, str) or not name:
            raise ModelError(f"expected a non-empty string, got {name!r}", field="name")
        theta_array = _real_array(theta, "theta", "a sequence of real parameters").reshape(-1)
        return cls(name, family(theta_array).with_name(name), family=family,
                   theta=tuple(float(v) for v in theta_array), radius=radius)

    @property
    def is_vicinity(self) -> bool:
        """True when the parameter set is a ball of positive radius (searched by the fit)."""
        return self.family is not None and self.radius > 0.0

    @property
    def Ts(self) -> float:
        return self.model.Ts


@dataclass(frozen=True)
class ModelBank:
    """The modes of the plant, :math:`\\Theta = \\cup_n \\Theta_n` (Section 2), on one sampling time."""

    modes: tuple[Mode, ...]

    def __post_init__(self) -> None:
        if isinstance(self.modes, str | bytes | dict):
            raise ModelError(f"expected a sequence of Mode, got {type(self.modes).__name__}", field="modes")
        modes = tuple(self.modes) if isinstance(self.modes, Iterable) else (self.modes,)
        if not modes:
            raise ModelError("modes: a bank needs at least one mode")
        for index, mode in enumerate(modes):
            if not isinstance(mode, Mode):
                raise ModelError(f"modes[{index}]: expected a Mode, got {type(mode).__name__}")
        first = modes[0]
        for mode in modes[1:]:
            if not math.isclose(mode.Ts, first.Ts, rel_tol=1e-12, abs_tol=0.0):
                raise ModelError(f"modes: mode {mode.name!r} has Ts = {mode.Ts} but mode {first.name!r}"
                                 f" has Ts = {first.Ts}; all modes must share one sampling time")
            sizes, first_sizes = (mode.model.n_inputs, mode.model.n_outputs), (first.model.n_inputs,
                                                                              first.model.n_outputs)
            if sizes != first_sizes:
                raise ModelError(f"modes: mode {mode.name!r} has {sizes[0]} inputs and {sizes[1]} outputs but mode"
                                 f" {first.name!r} has {first_sizes[0]} and {first_sizes[1]}; all modes must share"
                                 " the plant's inputs and outputs")
        seen: set[str] = set()
        for mode in modes:
            if mode.name in seen:
                raise ModelError(f"modes: duplicate mode name {mode.name!r}; names must be unique")
            seen.add(mode.name)
        object.__setattr__(self, "modes", modes)

    @classmethod
    def from_models(cls, models: Iterable[LTIModel]) -> ModelBank:
        """A finite bank, one mode per model, named after the models."""
        if isinstance(models, LTIModel):
            models = (models,)
        if not isinstance(models, Iterable) or isinstance(models, str | bytes | dict):
            raise ModelError(f"expected a sequence of LTIModel, got {type(models).__name__}", field="models")
        try:
            models = tuple(models)
        except TypeError:  # iterable in type only, a 0-d array say
            raise ModelError(f"expected a sequence of LTIModel, got {type(models).__name__}", field="models") from None
        for index, model in enumerate(models):
            if not isinstance(model, LTIModel):
                raise ModelError(f"models[{index}]: expected an LTIModel, got {type(model).__name__}")
        return cls(tuple(Mode(model.name, model) for model in models))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(mode.name for mode in self.modes)

    @property
    def models(self) -> tuple[LTIModel, ...]:
        """The nominal models ``P_{theta_n}``."""
        return tuple(mode.model for mode in self.modes)

    @property
    def N(self) -> int:
        """The number of modes."""
        return len(self.modes)

    @property
    def Ts(self) -> float:
        return self.modes[0].Ts

    @property
    def n_inputs(self) -> int:
        """``m``, shared by every mode."""
        return self.modes[0].model.n_inputs

    @property
    def n_outputs(self) -> int:
        """``p``, shared by every mode."""
        return self.modes[0].model.n_outputs

    def index(self, name: str) -> int:
        """The index of the mode called ``name``."""
        for index, mode in enumerate(self.modes):
            if mode.name == name:
                return index
        raise ModelError(f"name: no mode called {name!r} in the bank (modes: {', '.join(self.names)})")

    def __len__(self) -> int:
        return len(self.modes)

    def __iter__(self):
        return iter(self.modes)

    def __getitem__(self, index: int) -> Mode:
        return self.modes[index]


# ---------------------------------------------------------------------- fast path of families
@dataclass(frozen=True, eq=False)
class FamilyPoint:
    r"""The discrete-time matrices of a family's model at ``theta``, and optionally their derivatives.

    What :func:`family_point` returns for a family that offers a fast path: the matrices of eq. (1)
    that ``family(theta)`` holds (up to rounding when the derivatives are asked for as well),
    without building and validating an :class:`LTIModel` (the
    vicinity search of :class:`~afdmpc.identification.Identifier` evaluates many points per
    sample), and with ``derivatives=True`` their derivatives in ``theta`` (the Jacobian of its
    trust-region Newton steps).  ``d*[j]`` is the derivative in ``theta[j]``.

    Attributes
    ----------
    theta : ndarray, shape (p,)
    A : ndarray, shape (n, n)
    B, C, E : ndarray, shape (n,)
    D, D_d : float
    dA : ndarray, shape (p, n, n), or None
    dB, dC, dE : ndarray, shape (p, n), or None
    dD, dD_d : ndarray, shape (p,), or None
        None when the derivatives were not asked for.
    """

    theta: NDArray[np.float64]
    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    D: float
    E: NDArray[np.float64]
    D_d: float
    dA: NDArray[np.float64] | None = None
    dB: NDArray[np.float64] | None = None
    dC: NDArray[np.float64] | None = None
    dD: NDArray[np.float64] | None = None
    dE: NDArray[np.float64] | None = None
    dD_d: NDArray[np.float64] | None = None

    @property
    def has_derivatives(self) -> bool:
        return self.dA is not None


def family_point(family: ModelFamily, theta: ArrayLike, derivatives: bool = False) -> FamilyPoint | None:
    """The matrices of ``family(theta)`` (and their derivatives in ``theta``) by the family's fast path.

    A family offers a fast path when its builder has a method ``point(theta, derivatives)``
    returning a :class:`FamilyPoint` whose matrices are those of ``builder(theta)`` (the builder
    of :func:`pitch_actuator_family` does).  None when the family offers none.

    Parameters
    ----------
    family : ModelFamily
    theta : array_like, shape (family.n_parameters,)
    derivatives : bool
        Also the derivatives of the matrices in ``theta``.

    Raises
    ------
    ModelError
        ``theta`` of the wrong shape or not finite, or outside the family's domain (as
        ``family(theta)`` would).
    """
    point = getattr(family.builder, "point", None)
    if point is None:
        return None
    theta_array = _real_array(theta, "theta", "a sequence of real parameters").reshape(-1)
    if theta_array.shape != (family.n_parameters,):
        raise ModelError(f"theta: expected {family.n_parameters} parameters {family.parameter_names},"
                         f" got {theta_array.shape[0]}")
    if not np.all(np.isfinite(theta_array)):
        raise ModelError(f"theta: all parameters must be finite, got {theta_array}")
    result = point(theta_array.copy(), derivatives)
    if not isinstance(result, FamilyPoint):
        raise ModelError(f"builder.point: returned {type(result).__name__}, expected a FamilyPoint")
    return result


def _pitch_point(zeta: float, omega: float, Ts: float, derivatives: bool) -> FamilyPoint:
    r"""The fast path of :func:`pitch_actuator`: its ZOH matrices and their derivatives in ``(zeta, omega)``.

    Without derivatives the values are those of ``pitch_actuator(zeta, omega, Ts)`` bit for bit
    (the same ``expm`` of the augmented matrix :math:`X = [[A_c, B_c], [0, 0]] T_s` as
    :func:`zoh`).  With derivatives, values and derivatives come from their closed form
    (:func:`_pitch_closed_form`, equal to the ``expm`` up to rounding) where it is in range, else
    from one ``expm`` of the
    block-triangular matrix ``[[X, E_1, E_2], [0, X, 0], [0, 0, X]]``, whose upper blocks are
    ``expm(X)`` (equal to the former up to rounding) and the Fréchet derivatives
    :math:`L(X, E_j)`, :math:`E_j = \partial X / \partial \theta_j` (Higham, *Functions of
    Matrices*, thm. 3.6); ``E_j`` is scaled to the norm of ``X`` (the derivative is linear in
    ``E_j``) so that the scaling and squaring is that of ``X``.
    """
    zeta, omega = float(zeta), float(omega)  # real: the point's theta passed _real_array
    if not math.isfinite(zeta):
        raise ModelError(f"zeta: must be finite, got {zeta}")
    if not math.isfinite(omega):
        raise ModelError(f"omega: must be finite, got {omega}")
    if omega <= 0.0:
        raise ModelError(f"omega: the natural frequency must be > 0, got {omega}")
    omega2, damping = omega * omega, 2.0 * zeta * omega
    if not (math.isfinite(omega2) and math.isfinite(damping)):
        raise ModelError(f"too large: omega^2 = {omega2} and 2 zeta omega = {damping} must be finite", field="omega")
    if derivatives:
        closed = _pitch_closed_form(zeta, omega, Ts)
        if closed is not None:
            return closed
    X = np.zeros((3, 3))
    X[0, 1] = Ts
    X[1, 0] = -omega2 * Ts
    X[1, 1] = -damping * Ts
    X[1, 2] = omega2 * Ts
    norm_X = max(omega2 * Ts, (1.0 + abs(damping)) * Ts)  # its 1-norm (largest column sum)
    if not derivatives:
        exponential = _quiet_expm(X, norm_X)
        if exponential is None:
            raise ModelError(f"the zero-order hold expm(A Ts) is not finite (the entries of A Ts reach"
                             f" {max(omega2, abs(damping), 1.0) * Ts:.3g}): the model is too fast or too unstable"
                             " for the sampling time", field="A")
        point = object.__new__(FamilyPoint)  # FamilyPoint(theta, A, B, C, 0, E, 1) without the frozen __init__
        point.__dict__.update(theta=np.array([zeta, omega]), A=exponential[:2, :2].copy(), B=exponential[:2, 2].copy(),
                              C=np.array([1.0, 0.0]), D=0.0, E=np.zeros(2), D_d=1.0, dA=None, dB=None, dC=None,
                              dD=None, dE=None, dD_d=None)
        return point
    return _pitch_point_expm(zeta, omega, Ts, X, norm_X)


def _pitch_point_expm(zeta: float, omega: float, Ts: float, X: NDArray[np.float64], norm_X: float) -> FamilyPoint:
    """The values and derivatives of :func:`_pitch_point` from one block ``expm`` (beyond the closed form's range)."""
    omega2, damping = omega * omega, 2.0 * zeta * omega
    theta = np.array([zeta, omega])
    C, E = np.array([1.0, 0.0]), np.zeros(2)
    # E_zeta = dX/dzeta has the entry (1, 1) = -2 omega Ts; E_omega = dX/domega the entries
    # (1, 0) = -2 omega Ts, (1, 1) = -2 zeta Ts, (1, 2) = 2 omega Ts.
    scales = [norm_X / max(norm_E, 1e-300) for norm_E in  # over the 1-norms of E_zeta, E_omega
              (2.0 * omega * Ts, 2.0 * max(omega, abs(zeta)) * Ts)]
    x_entries = [Ts, -omega2 * Ts, -damping * Ts, omega2 * Ts]
    block = np.zeros((9, 9))
    block[_PITCH_BLOCK_ROWS, _PITCH_BLOCK_COLS] = x_entries * 3 + [
        -2.0 * omega * Ts * scales[0],
        -2.0 * omega * Ts * scales[1], -2.0 * zeta * Ts * scales[1], 2.0 * omega * Ts * scales[1]]
    big = _quiet_expm(block, norm_X)  # the scaled E_j have 1-norms norm_X as well
    if big is None:
        raise ModelError("the zero-order hold expm(A Ts) or its derivative in theta is not finite", field="A")
    frechet = np.stack([big[:3, 3:6] / scales[0], big[:3, 6:9] / scales[1]])
    zeros = np.zeros((2, 2))
    return FamilyPoint(theta, big[:2, :2].copy(), big[:2, 2].copy(), C, 0.0, E, 1.0, dA=frechet[:, :2, :2].copy(),
                       dB=frechet[:, :2, 2].copy(), dC=zeros.copy(), dD=np.zeros(2), dE=zeros.copy(), dD_d=np.zeros(2))


#: Beyond these ``|sigma|`` and ``|z|`` (see :func:`_pitch_closed_form`) the block ``expm`` is used instead.
_PITCH_CLOSED_SIGMA, _PITCH_CLOSED_Z = 20.0, 400.0
#: Taylor coefficients ``k / (2k + 1)!`` of ``T(z) = dS/dz`` (used for ``|z| < 0.1``; the tail is below 1e-22).
_T_SERIES = tuple(k / math.factorial(2 * k + 1) for k in range(9, 0, -1))


def _pitch_closed_form(zeta: float, omega: float, Ts: float) -> FamilyPoint | None:
    r"""The ZOH matrices of the pitch actuator and their derivatives in ``(zeta, omega)`` in closed form.

    With :math:`M = A_c T_s`, :math:`\sigma = \operatorname{tr} M / 2 = -\zeta \omega T_s` and
    :math:`N = M - \sigma I`, :math:`N^2 = z I` with :math:`z = \sigma^2 - \det M = (\zeta^2 - 1)
    \omega^2 T_s^2`, so

    .. math::

        A = e^{M} = e^{\sigma} \bigl(C(z) I + S(z) N\bigr), \qquad
        C(z) = \cosh\sqrt z, \quad S(z) = \frac{\sinh\sqrt z}{\sqrt z}

    (entire in ``z``: cosines and sines for an underdamped ``z < 0``), and since
    :math:`A_c^{-1} B_c = [-1, 0]'`, :math:`B = \int_0^{T_s} e^{A_c s} ds\, B_c = (A - I) A_c^{-1} B_c
    = [1 - A_{00}, -A_{10}]'`.  The derivatives follow from :math:`C' = S / 2` and
    :math:`S' = T(z) = (C - S) / (2 z)` (its Taylor series near 0).  The same matrices as the block
    ``expm`` up to rounding, at a fraction of its cost.  None where ``e^sigma`` or ``C(z)`` could
    leave a comfortable range (``|sigma| > 20`` or ``|z| > 400``): the caller uses the ``expm``.
    """
    a = omega * Ts
    sigma = -zeta * a
    z = (zeta * zeta - 1.0) * a * a
    if not (abs(sigma) <= _PITCH_CLOSED_SIGMA and abs(z) <= _PITCH_CLOSED_Z):
        return None
    if z < 0.0:
        w = math.sqrt(-z)
        half = math.sin(0.5 * w)
        c_minus_1 = -2.0 * half * half
        S = math.sin(w) / w if w > 1e-8 else 1.0 + z / 6.0
    else:
        w = math.sqrt(z)
        half = math.sinh(0.5 * w)
        c_minus_1 = 2.0 * half * half
        S = math.sinh(w) / w if w > 1e-8 else 1.0 + z / 6.0
    C = 1.0 + c_minus_1
    if abs(z) < 0.1:
        T = 0.0
        for coefficient in _T_SERIES:
            T = T * z + coefficient
    else:
        T = (C - S) / (2.0 * z)
    growth = math.exp(sigma)
    em1 = math.expm1(sigma)
    # A = e^sigma (C I + S N), N = [[-sigma, Ts], [-omega^2 Ts, sigma]]
    n10 = -omega * a
    A00 = growth * (C - S * sigma)
    A01 = growth * S * Ts
    A10 = growth * S * n10
    A11 = growth * (C + S * sigma)
    # 1 - A00: near A00 = 1 (small sigma and z) as -(e^sigma C - 1) + e^sigma S sigma, without the
    # cancellation of 1 - A00; elsewhere 1 - A00 itself (the former would cancel in em1 * c_minus_1)
    B0 = -(em1 + c_minus_1 + em1 * c_minus_1) + growth * S * sigma if abs(A00 - 1.0) < 0.5 else 1.0 - A00
    # d sigma, d z and dN in (zeta, omega)
    dsigma = (-a, -zeta * Ts)
    dz = (2.0 * zeta * a * a, 2.0 * (zeta * zeta - 1.0) * a * Ts)
    dN = ((a, 0.0, 0.0, -a), (zeta * Ts, 0.0, -2.0 * a, -zeta * Ts))  # entries 00, 01, 10, 11
    dA = []
    for j in range(2):
        dC, dS = 0.5 * S * dz[j], T * dz[j]
        n00, n01, n10_, n11 = dN[j]
        dA += [dsigma[j] * A00 + growth * (dC - dS * sigma + S * n00),
               dsigma[j] * A01 + growth * (dS * Ts + S * n01),
               dsigma[j] * A10 + growth * (dS * n10 + S * n10_),
               dsigma[j] * A11 + growth * (dC + dS * sigma + S * n11)]
    total = A00 + A01 + A10 + A11 + B0 + sum(dA)
    if not math.isfinite(total):  # a non-finite entry (or an overflow of their sum: the expm decides)
        return None
    # every array a view of one buffer (one allocation): theta, A, B, C, E, dA, dB, then the zeros
    values = np.zeros(36)
    values[:20] = [zeta, omega, A00, A01, A10, A11, B0, -A10, 1.0, 0.0, 0.0, 0.0, *dA]
    dA_array = values[12:20].reshape(2, 2, 2)
    values[20:24] = -dA_array[:, :, 0].reshape(-1)
    point = object.__new__(FamilyPoint)  # FamilyPoint(...) without the frozen __init__
    point.__dict__.update(theta=values[0:2], A=values[2:6].reshape(2, 2), B=values[6:8], C=values[8:10], D=0.0,
                          E=values[10:12], D_d=1.0, dA=dA_array, dB=values[20:24].reshape(2, 2),
                          dC=values[24:28].reshape(2, 2), dD=values[28:30], dE=values[30:34].reshape(2, 2),
                          dD_d=values[34:36])
    return point


#: The nonzero entries of the pitch actuator's block matrix ``[[X, E_zeta, E_omega], [0, X, 0], [0, 0, X]]``:
#: ``X`` at (0, 1), (1, 0), (1, 1), (1, 2) of each diagonal block, then ``E_zeta`` and ``E_omega``.
_PITCH_BLOCK_ROWS = np.array([0, 1, 1, 1, 3, 4, 4, 4, 6, 7, 7, 7, 1, 1, 1, 1])
_PITCH_BLOCK_COLS = np.array([1, 0, 1, 2, 4, 3, 4, 5, 7, 6, 7, 8, 4, 6, 7, 8])


def _quiet_expm(X: NDArray[np.float64], norm: float) -> NDArray[np.float64] | None:
    """``expm(X)`` as :func:`zoh` computes it, or None when not finite (no floating-point warnings).

    ``norm`` bounds the entries of ``X`` (inf or nan when ``X`` is not finite).
    """
    if norm < 32.0:  # far from overflow: no warning can arise (and np.errstate is costly)
        exponential = _generic_expm(X)
    elif math.isfinite(norm):
        with np.errstate(all="ignore"):
            exponential = scipy.linalg.expm(X)
    else:
        return None
    return exponential if np.isfinite(exponential).all() else None


def _scipy_expm_kernels() -> tuple[Callable[..., Any], Callable[..., Any]] | None:
    """SciPy's own kernels of ``expm`` (the Pade degree and scaling, the Pade step), or None when
    this SciPy does not have them as :func:`_generic_expm` calls them (it then calls ``expm``)."""
    try:
        from scipy.linalg._matfuncs_expm import pade_UV_calc, pick_pade_structure
    except ImportError:
        return None
    X = np.array([[0.0, 0.01, 0.0], [-1.2, -0.13, 1.2], [0.0, 0.0, 0.0]])  # a pitch actuator's X
    for scale in (1.0, 40.0):  # without and with squarings
        ours = _expm_by(X * scale, pick_pade_structure, pade_UV_calc)
        if ours is None or not np.array_equal(ours, scipy.linalg.expm(X * scale)):
            return None
    return pick_pade_structure, pade_UV_calc


def _expm_by(X: NDArray[np.float64], pick: Callable[..., Any], pade: Callable[..., Any]) -> NDArray[np.float64] | None:
    """SciPy's ``expm`` of a square float matrix that is neither diagonal nor triangular, without
    its wrapper: the same kernels and squarings, so the same result bit for bit (None on a kernel error)."""
    n = X.shape[0]
    work = np.empty((5, n, n))
    work[0] = X
    m, squarings = pick(work)
    if m < 0 or pade(work, m) != 0:
        return None
    exponential = work[0]
    for _ in range(squarings):
        exponential = exponential @ exponential
    return exponential


_EXPM_KERNELS = _scipy_expm_kernels()


def _generic_expm(X: NDArray[np.float64]) -> NDArray[np.float64]:
    """``scipy.linalg.expm(X)`` bit for bit, for the augmented matrix of a pitch actuator (its
    (0, 1) and (1, 0) entries are nonzero: neither triangular nor diagonal), at a fifth of the
    cost (SciPy's wrapper, its bandwidth test among it, costs four times its kernels at 3 x 3)."""
    if _EXPM_KERNELS is not None and X[0, 1] != 0.0 and X[1, 0] != 0.0:
        exponential = _expm_by(X, *_EXPM_KERNELS)
        if exponential is not None:
            return exponential
    return scipy.linalg.expm(X)


class _PitchBuilder(functools.partial):
    """The builder of :func:`pitch_actuator_family` (``_pitch_from_theta`` with ``Ts``, ``name``) and its fast path."""

    def __call__(self, theta: NDArray[np.float64]) -> LTIModel:
        """``pitch_actuator(theta[0], theta[1], Ts, name)``, from its fast path (the same matrices bit for bit)."""
        point = _pitch_point(theta[0], theta[1], self.keywords["Ts"], False)
        Ts, name = self.keywords["Ts"], self.keywords["name"]
        if type(Ts) is float and type(name) is str:  # always, unless the builder was made by hand
            return _siso_model(point.A, point.B, point.C, point.D, point.E, point.D_d, Ts, name,
                               (float(point.theta[0]), float(point.theta[1])), PITCH_COORDINATES)
        return LTIModel(point.A, point.B, point.C, point.D, point.E, point.D_d, Ts, name=name,
                        theta=(float(point.theta[0]), float(point.theta[1])), coordinates=PITCH_COORDINATES)

    def point(self, theta: NDArray[np.float64], derivatives: bool = False) -> FamilyPoint:
        return _pitch_point(theta[0], theta[1], self.keywords["Ts"], derivatives)
