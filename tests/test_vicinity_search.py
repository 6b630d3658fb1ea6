"""The vicinity search against brute force: a dense grid of the ball polished by scipy.optimize.

On random instances (the plant inside or outside the ball, with and without noise), the search of
:class:`~afdmpc.identification.Identifier` must reach the minimum of ``V_M`` over the ball that a
dense polar grid finds, polished by SLSQP from the grid's best points, to the search's tolerance;
and its model step must be the global minimiser of its quadratic model in the ball.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.optimize

import afdmpc.identification as identification
from afdmpc.identification import IdentificationSettings, Identifier
from afdmpc.models import Mode, ModelBank, ModelFamily, pitch_actuator, pitch_actuator_family
from afdmpc.models import _pitch_from_theta as pitch_from_theta

TS = 0.01
L = 10
RHO_X = 50.0


def _instance(seed: int):
    rng = np.random.default_rng(seed)
    centre = np.array([rng.uniform(0.3, 0.9), rng.uniform(5.0, 12.0)])
    radius = rng.uniform(0.3, 1.5)
    direction = rng.standard_normal(2)
    direction /= np.linalg.norm(direction)
    plant_theta = centre + direction * radius * rng.uniform(0.2, 2.0)  # inside or outside the ball
    plant_theta[1] = max(plant_theta[1], 1.0)
    plant = pitch_actuator(plant_theta[0], plant_theta[1], TS)
    u = np.clip(np.cumsum(rng.standard_normal(L)) * 0.4, -2.0, 2.0)
    y, _ = plant.simulate(u, rng.uniform(-0.2, 0.2, 2))
    y = y + rng.choice([0.0, 1e-3, 1e-2]) * rng.standard_normal(L)
    return centre, radius, u, y


def _reference_vm(family, u, y, theta) -> float:
    """``V_M`` of the family's model at ``theta``, from scratch (the reference path)."""
    try:
        model = family(np.asarray(theta, dtype=float))
    except Exception:  # noqa: BLE001 - outside the family's domain
        return np.inf
    return identification._fit_model(model, L, u, y, None, RHO_X).vm


def _brute_force(family, centre, radius, u, y) -> tuple[np.ndarray, float]:
    """The minimum of ``V_M`` over the ball: a polar grid, then SLSQP from its five best points."""
    radii = radius * np.sqrt(np.linspace(0.0, 1.0, 17))
    angles = np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False)
    points = [centre] + [centre + rad * np.array([np.cos(a), np.sin(a)]) for rad in radii[1:] for a in angles]
    values = np.array([_reference_vm(family, u, y, p) for p in points])
    best_theta, best_vm = centre, float(values[0])
    ball = {"type": "ineq", "fun": lambda t: radius**2 - float((t - centre) @ (t - centre))}
    for index in np.argsort(values)[:5]:
        result = scipy.optimize.minimize(lambda t: _reference_vm(family, u, y, t) ** 2, points[index],
                                         method="SLSQP", constraints=[ball],
                                         options={"ftol": 1e-16, "maxiter": 300})
        theta = centre + (result.x - centre) * min(1.0, radius / max(np.linalg.norm(result.x - centre), 1e-300))
        vm = _reference_vm(family, u, y, theta)
        if vm < best_vm:
            best_theta, best_vm = theta, vm
        if values[index] < best_vm:
            best_theta, best_vm = points[index], float(values[index])
    return np.asarray(best_theta), best_vm


@pytest.mark.parametrize("fast", [True, False])
def test_search_reaches_the_brute_force_minimum(fast):
    """The search (from the nominal parameter: no previous fit) ends at the brute-force minimum.

    ``fast``: the pitch family's fast path (exact Jacobian); else a family without one (models and
    forward differences)."""
    family = pitch_actuator_family(TS) if fast else ModelFamily(
        functools.partial(pitch_from_theta, Ts=TS, name="pitch"), ("zeta", "omega"))
    reference_family = pitch_actuator_family(TS)
    worst, boundary = 0.0, 0
    for seed in range(10):
        centre, radius, u, y = _instance(seed)
        bank = ModelBank((Mode.vicinity("v", family, tuple(centre), radius),))
        fit = Identifier(bank, IdentificationSettings(L, RHO_X)).fit(u, y, 0)
        theta, vm = np.asarray(fit.thetas[0]), float(fit.vm[0])
        assert np.linalg.norm(theta - centre) <= radius * (1 + 1e-12)
        # the V_M reported is the model's (the reference path at theta_hat)
        assert vm == pytest.approx(_reference_vm(reference_family, u, y, theta), rel=1e-8, abs=1e-12)
        best_theta, best_vm = _brute_force(reference_family, centre, radius, u, y)
        assert vm <= best_vm * (1 + 1e-6) + 1e-10, (seed, vm, best_vm)
        worst = max(worst, (vm - best_vm) / max(best_vm, 1e-12))
        if vm > 1e-6:  # a unique minimiser where the fit is not exact: the same point
            np.testing.assert_allclose(theta, best_theta, rtol=0, atol=2e-3 * max(1.0, radius))
        boundary += np.linalg.norm(theta - centre) > radius * (1 - 1e-9)
    assert 0 < boundary < 10  # both kinds of instance: minima inside and on the edge of the ball


def test_model_step_is_the_global_minimiser_of_the_model_in_the_ball():
    """:func:`_ball_model_step` against a dense search of the model over the ball, definite or not."""
    rng = np.random.default_rng(3)
    for trial in range(200):
        p = 2 if trial < 150 else 3
        M = rng.standard_normal((p, p))
        H = M @ M.T if trial % 2 == 0 else M + M.T  # positive definite, or indefinite
        if trial % 7 == 0:
            H = H - 1.01 * np.linalg.eigvalsh(H)[0] * np.eye(p) if trial % 2 else H  # nearly singular
        g = rng.standard_normal(p) * (0.0 if trial % 23 == 0 else 1.0)  # g = 0: the hard case
        radius = rng.uniform(0.1, 2.0)
        offset = rng.standard_normal(p)
        offset *= rng.uniform(0.0, 1.0) * radius / np.linalg.norm(offset)
        mu = 0.0 if trial % 3 else rng.uniform(0.0, 1.0)
        kappa, Q = np.linalg.eigh(H)

        K = H + mu * np.eye(p)

        def model(z, offset=offset, g=g, K=K):  # one point (p,) or many (k, p)
            delta = z - offset
            return delta @ g + 0.5 * np.einsum("...i,ij,...j->...", delta, K, delta)

        z, predicted = identification._ball_model_step(Q, kappa, mu, offset, g, radius)
        assert np.linalg.norm(z) <= radius * (1 + 1e-10)
        samples = rng.standard_normal((4000, p))
        samples *= (radius * rng.uniform(0, 1, (4000, 1)) ** (1 / p)) / np.linalg.norm(samples, axis=1, keepdims=True)
        sphere = rng.standard_normal((4000, p))
        sphere *= radius / np.linalg.norm(sphere, axis=1, keepdims=True)
        best = min(float(model(samples).min()), float(model(sphere).min()), float(model(offset)))
        assert model(z) <= best + 1e-9 * (1 + abs(best))
        delta = z - offset
        assert predicted == pytest.approx(-(g @ delta + 0.5 * delta @ H @ delta), rel=1e-9, abs=1e-12)
        if mu == 0.0:
            assert predicted >= -1e-12


def _decimal_zoh(zeta, omega, Ts):
    """``expm([[A_c, B_c], [0, 0]] Ts)`` of the pitch actuator in 50-digit decimal arithmetic (Taylor, squaring)."""
    from decimal import Decimal, localcontext

    with localcontext() as context:
        context.prec = 50
        z, w, T = (Decimal(repr(float(v))) if not isinstance(v, Decimal) else v for v in (zeta, omega, Ts))
        X = [[Decimal(0), T, Decimal(0)], [-w * w * T, -2 * z * w * T, w * w * T], [Decimal(0)] * 3]
        norm, squarings = Decimal(max(sum(abs(X[i][j]) for i in range(3)) for j in range(3))), 0
        while norm > Decimal("0.01"):
            norm, squarings = norm / 2, squarings + 1
        X = [[v / 2**squarings for v in row] for row in X]

        def product(P, R):
            return [[sum(P[i][k] * R[k][j] for k in range(3)) for j in range(3)] for i in range(3)]

        E = [[Decimal(int(i == j)) for j in range(3)] for i in range(3)]
        term = [row[:] for row in E]
        for k in range(1, 30):
            term = [[v / k for v in row] for row in product(term, X)]
            E = [[E[i][j] + term[i][j] for j in range(3)] for i in range(3)]
        for _ in range(squarings):
            E = product(E, E)
        return E


def test_pitch_closed_form_against_a_high_precision_reference():
    """The closed-form ZOH matrices and derivatives of the pitch family's fast path, to round-off."""
    from decimal import Decimal

    from afdmpc.models import _pitch_closed_form

    rng = np.random.default_rng(5)
    for trial in range(12):
        zeta, omega = rng.uniform(-0.5, 2.5), 10 ** rng.uniform(-0.5, 1.7)
        if trial < 4:
            zeta = 1.0 + rng.uniform(-1e-6, 1e-6)  # near critical damping (the series of S')
        point = _pitch_closed_form(zeta, omega, TS)
        assert point is not None and point.dA is not None and point.dB is not None
        E = _decimal_zoh(zeta, omega, TS)
        exact = np.array([[float(E[i][j]) for j in range(3)] for i in range(2)])
        np.testing.assert_allclose(point.A, exact[:, :2], rtol=2e-14, atol=2e-15)
        np.testing.assert_allclose(point.B, exact[:, 2], rtol=2e-13, atol=1e-17)
        h = Decimal("1e-20")
        for j in range(2):
            plus = [Decimal(repr(zeta)), Decimal(repr(omega))]
            minus = list(plus)
            plus[j] += h
            minus[j] -= h
            Ep = _decimal_zoh(plus[0], plus[1], Decimal(repr(TS)))
            Em = _decimal_zoh(minus[0], minus[1], Decimal(repr(TS)))
            derivative = np.array([[float((Ep[i][c] - Em[i][c]) / (2 * h)) for c in range(3)] for i in range(2)])
            scale = np.abs(derivative).max()
            np.testing.assert_allclose(point.dA[j], derivative[:, :2], rtol=0, atol=1e-12 * scale)
            np.testing.assert_allclose(point.dB[j], derivative[:, 2], rtol=0, atol=1e-12 * scale)


def _reference_lifting(point, L):
    """The lifting of a family point and its derivatives, by the recursion written out block by block."""
    A, B, C = point.A, point.B, point.C
    n, p = A.shape[0], point.dA.shape[0]
    q = p + 1
    A_hat = np.zeros((q * n, q * n))
    for j in range(q):
        A_hat[j * n:(j + 1) * n, j * n:(j + 1) * n] = A
    A_hat[:n, n:] = point.dA.transpose(1, 0, 2).reshape(n, p * n)
    M = np.zeros((q * n, q))
    M[:n, 0] = B
    M[:n, 1:] = point.dB.T
    for j in range(1, q):
        M[j * n:(j + 1) * n, j] = B
    R = np.empty((L, q * n))
    R[0] = np.concatenate([C, point.dC.reshape(-1)])
    for k in range(1, L):
        np.dot(R[k - 1], A_hat, out=R[k])
    g = np.zeros((q, L + 1))
    g[:, 0] = np.concatenate([[point.D], point.dD])
    g[:, 1:L] = (R[:-1] @ M).T
    rows, cols = np.indices((L, L))
    index = rows - cols
    index[index < 0] = L
    return R.reshape(L, q, n).transpose(1, 0, 2), g[:, index]


@pytest.mark.parametrize(("n", "p"), [(1, 1), (2, 2), (3, 1), (3, 4)])
def test_point_lifting_is_the_block_recursion_bit_for_bit(n, p):
    from afdmpc.models import FamilyPoint

    rng = np.random.default_rng(n * 10 + p)
    for _ in range(5):
        point = FamilyPoint(rng.standard_normal(p), 0.5 * rng.standard_normal((n, n)), rng.standard_normal(n),
                            rng.standard_normal(n), float(rng.standard_normal()), np.zeros(n), 1.0,
                            dA=rng.standard_normal((p, n, n)), dB=rng.standard_normal((p, n)),
                            dC=rng.standard_normal((p, n)), dD=rng.standard_normal(p), dE=np.zeros((p, n)),
                            dD_d=np.zeros(p))
        for L in (1, 2, 7):
            F, G = identification._point_lifting(point, L, True)
            F_ref, G_ref = _reference_lifting(point, L)
            np.testing.assert_array_equal(F, F_ref)
            np.testing.assert_array_equal(G, G_ref)
