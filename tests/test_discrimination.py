"""Tests of afdmpc.discrimination (Lemma 1, eqs. 8-12) against slow, direct implementations."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from afdmpc.discrimination import Discriminator, gamma_bound, gamma_matrix, pairs
from afdmpc.errors import ModelError, ProblemError, SettingsError
from afdmpc.models import from_discrete_tf, pitch_actuator
from afdmpc.solvers.problem import QuadraticTerms

TS = 0.01


# -- random banks -------------------------------------------------------------------------------
def _stable_poly(rng: np.random.Generator, degree: int, radius: float) -> np.ndarray:
    """Monic polynomial with real or complex-conjugate roots inside ``radius``."""
    roots: list[complex] = []
    while len(roots) < degree:
        if degree - len(roots) >= 2 and rng.random() < 0.5:
            r, phi = radius * np.sqrt(rng.random()), np.pi * rng.random()
            roots += [r * np.exp(1j * phi), r * np.exp(-1j * phi)]
        else:
            roots.append(radius * rng.uniform(-1, 1))
    return np.real(np.poly(roots))


def random_model(rng: np.random.Generator, order: int, h_order: int, name: str = "m"):
    """A random stable model with ``order`` poles in G and a minimum-phase H of ``h_order``."""
    den_g = _stable_poly(rng, order, 0.9)
    num_g = rng.standard_normal(order + 1)
    if rng.random() < 0.5:
        num_g[0] = 0.0  # strictly proper: D = 0
    if h_order == 0:
        return from_discrete_tf(num_g, den_g, TS, name=name)
    den_h = _stable_poly(rng, h_order, 0.8)
    num_h = rng.uniform(0.5, 2.0) * _stable_poly(rng, h_order, 0.7)
    return from_discrete_tf(num_g, den_g, TS, num_h, den_h, name=name)


def random_bank(seed: int, N: int):
    rng = np.random.default_rng(seed)
    return [random_model(rng, int(rng.integers(1, 4)), int(rng.integers(0, 3)), f"m{k}") for k in range(N)]


# -- slow, direct reference implementation ----------------------------------------------------
def lift_slow(model, L: int):
    """F, G, H of eq. (2) from the state-space matrices, by explicit matrix powers."""
    A, B, C, E = model.A, model.B, model.C, model.E
    F = np.array([C @ np.linalg.matrix_power(A, k) for k in range(L)])
    G = np.zeros((L, L))
    H = np.zeros((L, L))
    for r in range(L):
        for c in range(r + 1):
            lag = r - c
            if lag == 0:
                G[r, c], H[r, c] = model.D, model.D_d
            else:
                P = np.linalg.matrix_power(A, lag - 1)
                G[r, c], H[r, c] = C @ P @ B, C @ P @ E
    return F, G, H


def gamma_slow(phi, psi, L, rho_x, delta):
    Fp, _, Hp = lift_slow(phi, L)
    Fs, _, Hs = lift_slow(psi, L)
    Hinv = np.linalg.inv(Hp)
    return rho_x * (np.linalg.norm(Hinv @ Fs, 2) + np.linalg.norm(Hinv @ Fp, 2)) + (
        1 + np.linalg.norm(Hinv @ Hs, 2)
    ) * delta


def Gamma_slow(m1, m2, L):
    _, G1, _ = lift_slow(m1, L)
    _, G2, H2 = lift_slow(m2, L)
    return np.linalg.inv(H2) @ (G1 - G2)


def vd_slow(models, L, rho_x, delta, u_b, form="min", weights=None):
    values = []
    for n1, n2 in itertools.combinations(range(len(models)), 2):
        gb = max(gamma_slow(models[n2], models[n1], L, rho_x, delta),
                 gamma_slow(models[n1], models[n2], L, rho_x, delta))
        values.append(np.sum((Gamma_slow(models[n1], models[n2], L) @ u_b) ** 2) / gb**2)
    values = np.array(values)
    if form == "min":
        return values.min()
    w = np.ones(values.size) if weights is None else np.asarray(weights)
    return np.sum(w * values) / values.size


def window_slow(t, T_b, u_f, history, i):
    """u_{D,i} = [u(t-i+1) .. u(t-1), u(t) .. u(t+T_b-i)]; ``history[k] = u(k)``."""
    past = [history[k] for k in range(t - i + 1, t)]
    future = [u_f[k - t] for k in range(t, t + T_b - i + 1)]
    return np.array(past + future, dtype=float)


def ball_lsq_residual(W: np.ndarray, e: np.ndarray, radius: float) -> float:
    """min ||e - W x|| s.t. ||x|| <= radius, exactly (SVD and the secular equation)."""
    U, s, Vt = np.linalg.svd(W, full_matrices=False)
    keep = s > s[0] * 1e-13
    U, s, Vt = U[:, keep], s[keep], Vt[keep]
    c = U.T @ e
    x = Vt.T @ (c / s)
    if np.linalg.norm(x) > radius:
        def excess(lam):
            return np.linalg.norm(s * c / (s**2 + lam)) - radius

        hi = 1.0
        while excess(hi) > 0:
            hi *= 10.0
        lam = brentq(excess, 0.0, hi, xtol=1e-15, rtol=1e-15)
        x = Vt.T @ (s * c / (s**2 + lam))
    return float(np.linalg.norm(e - W @ x))


# -- pairs, Gamma, gamma ---------------------------------------------------------------------------
def test_pairs():
    assert pairs(0) == () and pairs(1) == ()
    assert pairs(2) == ((0, 1),)
    assert pairs(4) == ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))
    for N in range(2, 8):
        p = pairs(N)
        assert len(p) == N * (N - 1) // 2 and all(a < b for a, b in p)
        assert len(set(p)) == len(p)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gamma_matrix_and_bound_match_definitions(seed):
    models = random_bank(seed, 3)
    assert any(not m.disturbance_is_identity for m in models)
    L = 7
    for a, b in itertools.permutations(models, 2):
        np.testing.assert_allclose(gamma_matrix(a, b, L), Gamma_slow(a, b, L), rtol=1e-9, atol=1e-11)
        for rho_x, delta in [(1.0, 0.0), (0.3, 0.7), (0.0, 2.0)]:
            assert gamma_bound(a, b, L, rho_x, delta) == pytest.approx(gamma_slow(a, b, L, rho_x, delta),
                                                                      rel=1e-10)


def test_different_orders_and_nonidentity_h_in_one_bank():
    models = random_bank(0, 4)
    orders = {m.n_states for m in models}
    assert len(orders) >= 2
    disc = Discriminator(models, window=6, horizon=8, rho_x=0.8, delta=0.1)
    assert disc.Gamma.shape == (6, 6, 6) and disc.gamma_bar.shape == (6,)
    for m, (n1, n2) in enumerate(disc.pairs):
        np.testing.assert_allclose(disc.Gamma[m], Gamma_slow(models[n1], models[n2], 6), rtol=1e-9,
                                   atol=1e-11)
        expected = max(gamma_slow(models[n2], models[n1], 6, 0.8, 0.1),
                       gamma_slow(models[n1], models[n2], 6, 0.8, 0.1))
        assert disc.gamma_bar[m] == pytest.approx(expected, rel=1e-10)
        np.testing.assert_allclose(disc.Gamma_normalised[m], disc.Gamma[m] / expected, rtol=1e-9)


@pytest.mark.parametrize("form", ["min", "weighted"])
def test_v_d_matches_definition(form):
    models = random_bank(3, 4)
    weights = [0.5, 1.0, 0.0, 2.0, 1.5, 0.25] if form == "weighted" else None
    disc = Discriminator(models, window=5, horizon=5, rho_x=0.5, delta=0.2, form=form, weights=weights)
    rng = np.random.default_rng(10)
    for _ in range(20):
        u_b = rng.standard_normal(5) * rng.uniform(0.1, 30)
        assert disc.v_d(u_b) == pytest.approx(vd_slow(models, 5, 0.5, 0.2, u_b, form, weights), rel=1e-9)


# -- windows -------------------------------------------------------------------------------------
@pytest.mark.parametrize("t", [0, 1, 2, 3, 4, 5, 9])
def test_windows_element_by_element(t):
    T_b, T_f = 5, 7
    disc = Discriminator(random_bank(4, 2), window=T_b, horizon=T_f, rho_x=1.0)
    rng = np.random.default_rng(t)
    history = rng.standard_normal(t)  # u(0) .. u(t-1)
    u_f = rng.standard_normal(T_f)
    Psi, psi = disc.windows(t, history)
    n = min(T_b, t + 1)
    assert disc.n_windows(t) == n
    assert Psi.shape == (n, T_b, T_f) and psi.shape == (n, T_b)
    np.testing.assert_array_equal(Psi[0], np.hstack([np.eye(T_b), np.zeros((T_b, T_f - T_b))]))
    np.testing.assert_array_equal(psi[0], np.zeros(T_b))
    for i in range(1, n + 1):
        expected = window_slow(t, T_b, u_f, history, i)
        np.testing.assert_allclose(Psi[i - 1] @ u_f + psi[i - 1], expected, rtol=0, atol=1e-15)
        if i >= 2:  # Psi_i = [[0 0], [I_{T_b-i+1} 0]] and psi_i = [u(t-i+1) .. u(t-1), 0 ...]
            block = np.zeros((T_b, T_f))
            block[i - 1:, : T_b - i + 1] = np.eye(T_b - i + 1)
            np.testing.assert_array_equal(Psi[i - 1], block)
            np.testing.assert_array_equal(psi[i - 1], np.r_[history[t - i + 1:t], np.zeros(T_b - i + 1)])
    # the last window at t = 0 and 0 < t < T_b - 1 is [u(0) .. u(t-1), u(t) .. u(T_b - 1)]
    if t < T_b - 1:
        np.testing.assert_allclose(Psi[-1] @ u_f + psi[-1], np.r_[history, u_f[: T_b - t]])
    else:
        np.testing.assert_allclose(Psi[-1] @ u_f + psi[-1], np.r_[history[t - T_b + 1:], u_f[0]])


def test_windows_ignore_older_inputs_and_need_recent_ones():
    disc = Discriminator(random_bank(5, 2), window=4, horizon=4, rho_x=1.0)
    long_past = np.arange(20.0)
    _, psi_long = disc.windows(7, long_past)
    _, psi_short = disc.windows(7, long_past[-3:])
    np.testing.assert_array_equal(psi_long, psi_short)
    with pytest.raises(ProblemError, match="^u_past"):
        disc.windows(7, long_past[-2:])
    with pytest.raises(ProblemError, match="^u_past"):
        disc.terms(2, [1.0])
    with pytest.raises(ProblemError, match="^u_past"):
        disc.terms(5, [1.0, np.nan, 2.0])
    with pytest.raises(ProblemError, match="^t"):
        disc.windows(-1, [])
    disc.windows(0, [])  # no past needed at t = 0


# -- terms: the quadratics of eq. (12) -------------------------------------------------------------
def bar_vd_slow(models, T_b, T_f, rho_x, delta, u_f, t, history, form="min", weights=None):
    return min(vd_slow(models, T_b, rho_x, delta, window_slow(t, T_b, u_f, history, i), form, weights)
               for i in range(1, min(T_b, t + 1) + 1))


@pytest.mark.parametrize("form", ["min", "weighted"])
def test_terms_minimum_is_bar_v_d(form):
    models = random_bank(6, 3)
    T_b, T_f = 4, 6
    weights = [1.0, 0.3, 2.0] if form == "weighted" else None
    disc = Discriminator(models, window=T_b, horizon=T_f, rho_x=0.4, delta=0.05, form=form, weights=weights)
    rng = np.random.default_rng(7)
    for t in [0, 1, 2, 3, 4, 8]:
        history = rng.uniform(-2, 2, t)
        for scale in [1.0, 37.5]:
            terms = disc.terms(t, history, scale=scale)
            assert isinstance(terms, QuadraticTerms)
            assert len(terms) == min(T_b, t + 1) * (disc.M if form == "min" else 1)
            for _ in range(5):
                u_f = rng.uniform(-2, 2, T_f)
                reference = bar_vd_slow(models, T_b, T_f, 0.4, 0.05, u_f, t, history, form, weights)
                assert terms.values(u_f).min() == pytest.approx(scale * reference, rel=1e-9)
                assert disc.bar_v_d(u_f, t, history) == pytest.approx(reference, rel=1e-9)
            # eq. (11): the last window alone
            nxt = disc.terms_next(t, history, scale=scale)
            u_f = rng.uniform(-2, 2, T_f)
            last = window_slow(t, T_b, u_f, history, min(T_b, t + 1))
            assert nxt.values(u_f).min() == pytest.approx(
                scale * vd_slow(models, T_b, 0.4, 0.05, last, form, weights), rel=1e-9)


def test_terms_matrices_do_not_depend_on_the_measurement():
    disc = Discriminator(random_bank(8, 3), window=5, horizon=5, rho_x=1.0)
    a = disc.terms(9, np.ones(4))
    b = disc.terms(9, np.arange(4.0))
    np.testing.assert_array_equal(a.M, b.M)
    assert not np.allclose(a.m, b.m)
    # window 1 never depends on the past
    np.testing.assert_array_equal(a.m[: disc.M], 0.0)
    np.testing.assert_array_equal(a.z[: disc.M], 0.0)


@pytest.mark.parametrize("form", ["min", "weighted"])
def test_the_terms_shift_is_where_a_window_is_one_step_later(form):
    """Row k at t and row k + shift at t + 1 are the same quadratic of the same inputs."""
    weights = [1.0, 0.3, 2.0] if form == "weighted" else None
    disc = Discriminator(random_bank(11, 3), window=4, horizon=6, rho_x=0.4, form=form, weights=weights)
    rng = np.random.default_rng(3)
    u = rng.uniform(-2, 2, 30)
    for t in (3, 7, 12):
        now, later = disc.terms(t, u[:t], scale=3.0), disc.terms(t + 1, u[:t + 1], scale=3.0)
        assert now.shift == later.shift == disc.n_forms
        assert len(now) == len(later)
        np.testing.assert_allclose(now.values(u[t:t + 6])[:len(now) - now.shift],
                                   later.values(u[t + 1:t + 7])[now.shift:], rtol=1e-9, atol=1e-12)
    assert disc.terms_next(7, u[:7]).shift == 0  # the last window: another stretch of inputs at t + 1


def test_a_shift_must_be_a_non_negative_integer():
    M, m, z = np.zeros((2, 3, 3)), np.zeros((2, 3)), np.zeros(2)
    assert QuadraticTerms(M, m, z).shift == 0
    assert QuadraticTerms(M, m, z, np.int64(2)).shift == 2
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ProblemError, match="shift"):
            QuadraticTerms(M, m, z, bad)


@settings(max_examples=40, deadline=None)
@given(
    t=st.integers(0, 12),
    u=st.lists(st.floats(-3, 3), min_size=18, max_size=18),
)
def test_terms_min_equals_bar_v_d_property(t, u):
    disc = _PROPERTY_DISC
    u = np.array(u)
    history, u_f = u[:12][:t], u[12:]
    terms = disc.terms(t, history, scale=2.0)
    value = disc.bar_v_d(u_f, t, history)
    assert terms.values(u_f).min() == pytest.approx(2.0 * value, rel=1e-8, abs=1e-12)


_PROPERTY_DISC = Discriminator(random_bank(9, 3), window=5, horizon=6, rho_x=0.7)


# -- Lemma 1 numerically ------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("delta", [0.0, 0.3])
def test_lemma_1_separates_the_models(seed, delta):
    """Noiseless (or ||d|| < delta) data of model n1, x0 in the ball, ||Gamma u|| >= gamma_bar:
    V_M(n2) >= delta + ||Gamma u|| - gamma(theta_n2, theta_n1) > delta, V_M(n1) <= ||d|| < delta."""
    rng = np.random.default_rng(100 + seed)
    models = random_bank(200 + seed, 2)
    T_b, rho_x = 8, 0.5
    disc = Discriminator(models, window=T_b, horizon=T_b, rho_x=rho_x, delta=delta)
    (n1, n2), Gamma, gamma_bar = disc.pairs[0], disc.Gamma[0], disc.gamma_bar[0]
    gamma_21 = gamma_bound(models[n2], models[n1], T_b, rho_x, delta)
    F1, G1, H1 = lift_slow(models[n1], T_b)
    F2, G2, H2 = lift_slow(models[n2], T_b)
    for _ in range(10):
        direction = rng.standard_normal(T_b)
        u_b = direction * rng.uniform(1.0, 3.0) * gamma_bar / np.linalg.norm(Gamma @ direction)
        assert disc.v_d(u_b) >= 1.0
        x0 = rng.standard_normal(models[n1].n_states)
        x0 *= rho_x * rng.uniform(0, 1) / np.linalg.norm(x0)
        d1 = np.zeros(T_b)
        if delta > 0:
            d1 = rng.standard_normal(T_b)
            d1 *= delta * rng.uniform(0, 0.999) / np.linalg.norm(d1)
        y_b = F1 @ x0 + G1 @ u_b + H1 @ d1
        vm1 = ball_lsq_residual(np.linalg.solve(H1, F1), np.linalg.solve(H1, y_b - G1 @ u_b), rho_x)
        vm2 = ball_lsq_residual(np.linalg.solve(H2, F2), np.linalg.solve(H2, y_b - G2 @ u_b), rho_x)
        assert vm1 <= np.linalg.norm(d1) + 1e-9
        margin = np.linalg.norm(Gamma @ u_b) - gamma_21
        assert vm2 >= delta + margin - 1e-7 * (1 + np.linalg.norm(y_b))
        assert vm2 > delta


# -- validation -------------------------------------------------------------------------------------------
def test_validation():
    models = random_bank(11, 3)
    with pytest.raises(SettingsError, match="^horizon"):
        Discriminator(models, window=5, horizon=4, rho_x=1.0)
    with pytest.raises(ModelError, match="^models"):
        Discriminator(models[:1], window=5, horizon=5, rho_x=1.0)
    with pytest.raises(SettingsError, match="^weights"):
        Discriminator(models, window=5, horizon=5, rho_x=1.0, form="weighted", weights=[1.0, 1.0])
    with pytest.raises(SettingsError, match="^weights"):
        Discriminator(models, window=5, horizon=5, rho_x=1.0, form="weighted", weights=[1.0, -1.0, 1.0])
    with pytest.raises(SettingsError, match="^weights"):
        Discriminator(models, window=5, horizon=5, rho_x=1.0, form="weighted", weights=[0.0, 0.0, 0.0])
    with pytest.raises(SettingsError, match="^form"):
        Discriminator(models, window=5, horizon=5, rho_x=1.0, form="max")
    with pytest.raises(SettingsError, match="^window"):
        Discriminator(models, window=0, horizon=5, rho_x=1.0)
    with pytest.raises(SettingsError, match="^rho_x"):
        Discriminator(models, window=5, horizon=5, rho_x=-1.0)
    with pytest.raises(SettingsError, match="^rho_x"):
        Discriminator(models, window=5, horizon=5, rho_x=0.0, delta=0.0)  # gamma_bar = 0
    with pytest.raises(SettingsError, match="^delta"):
        Discriminator(models, window=5, horizon=5, rho_x=1.0, delta=float("nan"))
    with pytest.raises(ModelError, match="^models"):
        Discriminator([models[0], models[0].with_name("copy")], window=5, horizon=5, rho_x=1.0)
    disc = Discriminator(models, window=5, horizon=5, rho_x=1.0)
    with pytest.raises(ProblemError, match="^u_b"):
        disc.v_d(np.ones(4))
    with pytest.raises(ProblemError, match="^scale"):
        disc.terms(3, np.ones(3), scale=-1.0)
    with pytest.raises(ProblemError, match="^u_f"):
        disc.bar_v_d(np.ones(4), 3, np.ones(3))


def test_window_of_one_sample():
    # T_b = 1 sees only the direct feedthrough D: models must differ in it
    models = [from_discrete_tf([1.0, 0.5], [1.0, -0.5], TS),
              from_discrete_tf([2.0, 0.1], [1.0, -0.3], TS, [1.5, 0.3], [1.0, 0.2])]
    disc = Discriminator(models, window=1, horizon=3, rho_x=1.0)
    terms = disc.terms(5, [0.3, 0.4])
    assert len(terms) == 1
    u_f = np.array([0.7, -1.0, 2.0])
    assert terms.values(u_f).min() == pytest.approx(vd_slow(models, 1, 1.0, 0.0, u_f[:1]))


# -- the paper's example (Section 5) ---------------------------------------------------------------------
def test_paper_example_gamma_bar():
    normal = pitch_actuator(0.6, 11.11, TS)
    fault = pitch_actuator(0.45, 5.73, TS)
    disc = Discriminator([normal, fault], window=10, horizon=10, rho_x=50.0)
    F1, _, _ = lift_slow(normal, 10)
    F2, _, _ = lift_slow(fault, 10)
    # H = identity: both orders of gamma coincide, rho_x (||F_1|| + ||F_2||)
    expected = 50.0 * (np.linalg.norm(F1, 2) + np.linalg.norm(F2, 2))
    assert disc.gamma_bar[0] == pytest.approx(expected, rel=1e-10)
    assert disc.gamma_bar[0] == pytest.approx(291.2510540, rel=1e-8)  # "gamma_bar ~ 3e2" (issue 6)
    assert np.linalg.norm(disc.Gamma[0], 2) == pytest.approx(0.1372538616, rel=1e-8)
    assert disc.default_rho_j == pytest.approx(disc.gamma_bar[0] ** 2)


def test_ball_lsq_helper_matches_cvxpy():
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(5)
    for radius in [0.05, 0.5, 50.0]:
        W, e = rng.standard_normal((8, 3)), rng.standard_normal(8)
        x = cp.Variable(3)
        prob = cp.Problem(cp.Minimize(cp.norm(e - W @ x)), [cp.norm(x) <= radius])
        prob.solve(solver=cp.CLARABEL)
        assert ball_lsq_residual(W, e, radius) == pytest.approx(prob.value, rel=1e-6, abs=1e-8)


def test_models_must_share_the_sampling_time():
    a = pitch_actuator(0.6, 11.11, 0.01)
    b = pitch_actuator(0.45, 5.73, 0.02)
    with pytest.raises(ModelError, match="^models"):
        Discriminator([a, b], window=5, horizon=5, rho_x=1.0)
