"""Models with several inputs and outputs: the block lifting (2), the fit (2)-(3), Lemma 1 and V_D.

Every block quantity is checked against an independent construction (simulation, explicit
inverses on small matrices, concatenated windows), and the block code is checked to reduce to the
SISO code when the extra channels are inert.
"""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.signal as signal

from afdmpc.discrimination import Discriminator, gamma_bound, gamma_matrix
from afdmpc.errors import ModelError, ProblemError
from afdmpc.identification import IdentificationSettings, Identifier, ball_constrained_lsq
from afdmpc.models import (
    BlockTriangularSolver,
    LTIModel,
    ModelBank,
    from_continuous_ss,
    from_continuous_tf,
    from_control,
    from_discrete_ss,
    from_scipy,
    pitch_actuator,
)
from afdmpc.solvers.problem import DiscriminationProblem
from afdmpc.solvers.sdp import SDPStatus, relax, solve_sdp

TS = 0.1


def random_mimo(rng: np.random.Generator, n: int, m: int, p: int, *, disturbance: bool = True,
                lower: bool = False, name: str = "mimo") -> LTIModel:
    """A random stable model; a dynamic disturbance with a full (or lower-triangular) D_d."""
    A = rng.standard_normal((n, n))
    A *= 0.9 / max(1e-12, float(np.max(np.abs(np.linalg.eigvals(A)))))
    if disturbance:
        D_d = rng.standard_normal((p, p)) + 3.0 * np.eye(p)
        if lower:
            D_d = np.tril(D_d)
        E = rng.standard_normal((n, p))
    else:
        D_d, E = np.eye(p), np.zeros((n, p))
    return LTIModel(A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m)),
                    E, D_d, TS, name=name)


def impulse_lift(model: LTIModel, L: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """F, G, H of (2) column by column from simulations (unit initial states, inputs, disturbances)."""
    n, m, p = model.n_states, model.n_inputs, model.n_outputs
    F = np.column_stack([model.simulate(np.zeros((L, m)), np.eye(n)[j])[0].reshape(-1) for j in range(n)])
    G = np.zeros((L * p, L * m))
    H = np.zeros((L * p, L * p))
    for k in range(L):
        for j in range(m):
            u = np.zeros((L, m))
            u[k, j] = 1.0
            G[:, k * m + j] = model.simulate(u)[0].reshape(-1)
        for j in range(p):
            d = np.zeros((L, p))
            d[k, j] = 1.0
            H[:, k * p + j] = model.simulate(np.zeros((L, m)), None, d)[0].reshape(-1)
    return F, G, H


def widen_inputs(model: LTIModel) -> LTIModel:
    """The SISO ``model`` with a second, inert input (zero column of B and D)."""
    B = np.column_stack([model.B, np.zeros(model.n_states)])
    return LTIModel(model.A, B, model.C.reshape(1, -1), [[model.D, 0.0]], model.E, model.D_d, model.Ts,
                    name=model.name)


# ---------------------------------------------------------------------- models
@pytest.mark.parametrize("seed", range(4))
def test_block_lift_matches_simulation_and_markov_parameters(seed):
    rng = np.random.default_rng(seed)
    n, m, p, L = int(rng.integers(1, 5)), int(rng.integers(1, 4)), int(rng.integers(2, 4)), 6
    model = random_mimo(rng, n, m, p)
    assert (model.n_inputs, model.n_outputs, model.is_siso) == (m, p, False)
    lifted = model.lift(L)
    assert lifted.F.shape == (L * p, n) and lifted.G.shape == (L * p, L * m) and lifted.H.shape == (L * p, L * p)
    assert lifted.L == L and (lifted.n_inputs, lifted.n_outputs) == (m, p)
    for got, want in zip((lifted.F, lifted.G, lifted.H), impulse_lift(model, L), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    g, h = model.markov(L)
    A, B, C, D, E, D_d = model.matrices
    np.testing.assert_array_equal(g[0], D)
    np.testing.assert_array_equal(h[0], D_d)
    for k in range(1, L):
        power = np.linalg.matrix_power(A, k - 1)
        np.testing.assert_allclose(g[k], C @ power @ B, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(h[k], C @ power @ E, rtol=1e-12, atol=1e-13)
    x0, u, d = rng.standard_normal(n), rng.standard_normal((L, m)), rng.standard_normal((L, p))
    y, x_final = model.simulate(u, x0, d)
    np.testing.assert_allclose(lifted.F @ x0 + lifted.G @ u.reshape(-1) + lifted.H @ d.reshape(-1), y.reshape(-1),
                               rtol=1e-11, atol=1e-11)
    x = x0
    for k in range(L):
        y_k, x = model.step(x, u[k], d[k])
        np.testing.assert_allclose(y_k, y[k], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(x, x_final, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("lower", [False, True])
def test_block_triangular_solver(lower):
    rng = np.random.default_rng(11)
    model = random_mimo(rng, 3, 2, 3, lower=lower)
    lifted = model.lift(7)
    solver = lifted.solver()
    assert (solver.block_lu is None) == lower  # a lower-triangular D_d makes H_L triangular
    rhs = rng.standard_normal((21, 4))
    np.testing.assert_allclose(lifted.H @ solver.solve(rhs), rhs, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(solver.solve(rhs[:, 0]), np.linalg.solve(lifted.H, rhs[:, 0]), rtol=1e-10, atol=1e-12)
    siso = pitch_actuator(0.6, 11.11, 0.01).lift(10)
    np.testing.assert_array_equal(BlockTriangularSolver.of(siso.H, 1).solve(siso.F),
                                  scipy.linalg.solve_triangular(siso.H, siso.F, lower=True))


def test_siso_models_keep_the_vector_form():
    model = pitch_actuator(0.6, 11.11, 0.01)
    assert model.is_siso and model.B.shape == (2,) and isinstance(model.D, float)
    A, B, C, D, E, D_d = model.matrices
    assert B.shape == (2, 1) and C.shape == (1, 2) and D.shape == (1, 1) and E.shape == (2, 1) and D_d.shape == (1, 1)
    np.testing.assert_array_equal(B[:, 0], model.B)
    # the block lifting of a SISO model is the scalar one
    blocks = model._lift_blocks(12, warn=False)
    scalar = model.lift(12)
    for got, want in zip((blocks.F, blocks.G, blocks.H), (scalar.F, scalar.G, scalar.H), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-15)


def test_shape_errors_name_the_field():
    A = np.eye(2) * 0.5
    good = {"A": A, "B": np.ones((2, 2)), "C": np.ones((2, 2)), "D": np.zeros((2, 2)), "E": np.zeros((2, 2)),
            "D_d": np.eye(2), "Ts": TS}
    LTIModel(**good)
    cases = [
        ({"E": np.zeros((2, 1))}, "E", "q = p"),
        ({"E": np.zeros((2, 3))}, "E", "q = p"),
        ({"D_d": [[1.0, 2.0], [2.0, 4.0]]}, "D_d", "invertible"),
        ({"D_d": np.eye(3)}, "D_d", "(2, 2)"),
        ({"D": np.zeros((2, 3))}, "D", "(2, 2)"),
        ({"B": np.ones((3, 2))}, "B", "(2, m)"),
        ({"C": np.ones((2, 3))}, "C", "(p, 2)"),
    ]
    for change, field, fragment in cases:
        with pytest.raises(ModelError) as info:
            LTIModel(**{**good, **change})
        assert info.value.field == field and fragment in str(info.value), str(info.value)


def test_bank_modes_share_inputs_and_outputs():
    rng = np.random.default_rng(2)
    with pytest.raises(ModelError, match="^modes:.*inputs and outputs"):
        ModelBank.from_models([random_mimo(rng, 2, 2, 2, name="a"), random_mimo(rng, 2, 1, 2, name="b")])
    bank = ModelBank.from_models([random_mimo(rng, 2, 2, 3, name="a"), random_mimo(rng, 3, 2, 3, name="b")])
    assert (bank.n_inputs, bank.n_outputs) == (2, 3)


def test_mimo_constructors():
    rng = np.random.default_rng(5)
    A, B, C = -np.diag([1.0, 2.0, 3.0]), rng.standard_normal((3, 2)), rng.standard_normal((2, 3))
    D = rng.standard_normal((2, 2))
    model = from_continuous_ss(A, B, C, D, TS)
    reference = control.c2d(control.ss(A, B, C, D), TS, method="zoh")
    np.testing.assert_allclose(model.A, reference.A, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.B, reference.B, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(model.C, C)
    assert model.disturbance_is_identity and model.matrices.E.shape == (3, 2)
    for converted in (from_control(control.ss(A, B, C, D), Ts=TS),
                      from_scipy(signal.StateSpace(A, B, C, D), Ts=TS)):
        np.testing.assert_allclose(converted.A, model.A, rtol=0, atol=1e-14)
        np.testing.assert_allclose(converted.B, model.B, rtol=0, atol=1e-14)
    # D = 0 for any size, a scalar D_d is D_d I
    ss = from_discrete_ss(np.eye(2) * 0.5, np.ones((2, 2)), np.eye(2), 0.0, TS, E=np.eye(2), D_d=2.0)
    np.testing.assert_array_equal(ss.D, np.zeros((2, 2)))
    np.testing.assert_array_equal(ss.D_d, 2.0 * np.eye(2))
    # a MIMO transfer function, realised entry by entry: each entry's response is the SISO one
    num = [[[1.0], [2.0, 1.0]], [[1.0, 0.5], [3.0]]]
    den = [[[1.0, 1.0], [1.0, 2.0, 1.0]], [[1.0, 3.0], [1.0, 0.2]]]
    tf = from_control(control.tf(num, den), Ts=TS)
    assert (tf.n_inputs, tf.n_outputs) == (2, 2)
    u = rng.standard_normal((30, 2))
    y, _ = tf.simulate(u)
    expected = np.zeros((30, 2))
    for i in range(2):
        for j in range(2):
            expected[:, i] += from_continuous_tf(num[i][j], den[i][j], TS).simulate(u[:, j])[0]
    np.testing.assert_allclose(y, expected, rtol=1e-11, atol=1e-12)
    simo = from_scipy(signal.lti([[1.0], [2.0]], [1.0, 1.0]), Ts=TS)
    y, _ = simo.simulate(np.ones(10))
    siso = from_continuous_tf([1.0], [1.0, 1.0], TS).simulate(np.ones(10))[0]
    np.testing.assert_allclose(y, np.column_stack([siso, 2.0 * siso]), rtol=1e-12, atol=1e-14)


def test_simulate_rejects_wrong_shapes():
    model = random_mimo(np.random.default_rng(0), 2, 2, 2)
    with pytest.raises(ModelError, match="^u:"):
        model.simulate(np.zeros((5, 3)))
    with pytest.raises(ModelError, match="^d:"):
        model.simulate(np.zeros((5, 2)), None, np.zeros((4, 2)))


# ---------------------------------------------------------------------- identification
def _bank(rng: np.random.Generator, m: int = 2, p: int = 2, lower: bool = False) -> ModelBank:
    return ModelBank.from_models([random_mimo(rng, 3, m, p, name="a", lower=lower),
                                  random_mimo(rng, 4, m, p, name="b", lower=lower),
                                  random_mimo(rng, 2, m, p, name="c", disturbance=False)])


@pytest.mark.parametrize("seed", range(4))
def test_mimo_model_fits_its_own_noiseless_data_exactly(seed):
    rng = np.random.default_rng(seed)
    bank = _bank(rng, m=int(rng.integers(1, 4)), p=int(rng.integers(2, 4)), lower=bool(seed % 2))
    identifier = Identifier(bank, IdentificationSettings(window=8, rho_x=10.0))
    for true in range(bank.N):
        model = bank.models[true]
        x0 = rng.standard_normal(model.n_states)
        u = rng.standard_normal((8, bank.n_inputs))
        y, x_end = model.simulate(u, x0)
        fit = identifier.fit(u, y, current_mode=(true + 1) % bank.N)
        assert fit.vm[true] <= 1e-12 * (1 + np.abs(y).max()), fit.vm
        assert fit.mode == true and fit.window == 8 and fit.missing == 0
        np.testing.assert_allclose(fit.x_hat, x_end, rtol=1e-9, atol=1e-9)
        assert fit.disturbances[true].shape == (8, bank.n_outputs)
        # with gaps: a NaN entry drops its own row only
        gappy = y.copy()
        gappy[2, 0] = np.nan
        gappy[5, -1] = np.nan
        fit = identifier.fit(u, gappy, current_mode=(true + 1) % bank.N)
        assert fit.missing == 2 and fit.vm[true] <= 1e-12 * (1 + np.abs(y).max())
        np.testing.assert_allclose(fit.x_hat, x_end, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("rho_x", [0.05, 1e3])
def test_mimo_fit_equals_the_explicit_ball_problem(rho_x):
    rng = np.random.default_rng(7)
    bank = _bank(rng, m=2, p=3)
    identifier = Identifier(bank, IdentificationSettings(window=6, rho_x=rho_x))
    u, y = rng.standard_normal((6, 2)), rng.standard_normal((6, 3))
    fit = identifier.fit(u, y, current_mode=0)
    for n, model in enumerate(bank.models):
        F, G, H = impulse_lift(model, 6)
        Hinv = np.linalg.inv(H)  # explicit, as a reference on a small matrix
        reference = ball_constrained_lsq(Hinv @ F, Hinv @ (y.reshape(-1) - G @ u.reshape(-1)), rho_x)
        assert fit.vm[n] == pytest.approx(reference.residual, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(fit.x0s[n], reference.x, rtol=1e-7, atol=1e-9)
        # the fitted (x0, d) reproduce the data
        y_fit, _ = model.simulate(u, fit.x0s[n], fit.disturbances[n])
        np.testing.assert_allclose(y_fit, y, rtol=1e-9, atol=1e-9)


def test_mimo_all_missing_window_propagates_the_previous_estimate():
    rng = np.random.default_rng(3)
    bank = _bank(rng)
    identifier = Identifier(bank, IdentificationSettings(window=5, rho_x=10.0))
    u = rng.standard_normal((5, 2))
    y, _ = bank.models[0].simulate(u, rng.standard_normal(3))
    previous = identifier.fit(u, y, 0)
    missing = identifier.fit(u, np.full((5, 2), np.nan), 0, previous=previous)
    assert missing.missing == 10 and np.all(missing.vm == 0.0)
    for n, model in enumerate(bank.models):
        np.testing.assert_allclose(missing.x_hats[n], model.A @ previous.x_hats[n] + model.B @ u[-1], rtol=1e-14)
        assert missing.disturbances[n].shape == (5, 2)


def test_mimo_windows_are_checked():
    identifier = Identifier(_bank(np.random.default_rng(0)), IdentificationSettings(window=4, rho_x=1.0))
    with pytest.raises(ProblemError, match="^u_window:"):
        identifier.fit(np.zeros(4), np.zeros((4, 2)), 0)
    with pytest.raises(ProblemError, match="^y_window:"):
        identifier.fit(np.zeros((4, 2)), np.zeros((3, 2)), 0)
    with pytest.raises(ProblemError, match="^u_window:.*T_b"):
        identifier.fit(np.zeros((5, 2)), np.zeros((5, 2)), 0)


def test_an_inert_extra_input_gives_the_siso_fit():
    """SISO is the special case: a second input with zero gain changes no V_M and no state."""
    siso_bank = ModelBank.from_models([pitch_actuator(0.6, 11.11, 0.01, name="normal"),
                                       pitch_actuator(0.45, 5.73, 0.01, name="fault")])
    wide_bank = ModelBank.from_models([widen_inputs(model) for model in siso_bank.models])
    settings = IdentificationSettings(window=10, rho_x=50.0)
    rng = np.random.default_rng(4)
    u = rng.uniform(-2, 2, 10)
    y, _ = siso_bank.models[1].simulate(u, [0.1, 0.0])
    y[3] = np.nan
    siso = Identifier(siso_bank, settings).fit(u, y, 0)
    wide = Identifier(wide_bank, settings).fit(np.column_stack([u, rng.standard_normal(10)]), y.reshape(-1, 1), 0)
    np.testing.assert_allclose(wide.vm, siso.vm, rtol=1e-10, atol=1e-13)
    for a, b in zip(wide.x_hats, siso.x_hats, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)


def test_decoupled_channels_add_up():
    """Two SISO models side by side: with an unconstrained x0, V_M^2 is the sum of the two V_M^2."""
    rng = np.random.default_rng(9)
    first = LTIModel([[0.8, 0.1], [0.0, 0.5]], [1.0, 0.5], [1.0, 0.0], 0.0, [0.3, 0.1], 1.5, TS)
    second = LTIModel([[0.6]], [1.0], [2.0], 0.1, [0.0], -0.7, TS)
    A = np.zeros((3, 3))
    A[:2, :2], A[2:, 2:] = first.A, second.A
    B = np.zeros((3, 2))
    B[:2, 0], B[2, 1] = first.B, second.B[0]
    C = np.zeros((2, 3))
    C[0, :2], C[1, 2] = first.C, second.C[0]
    E = np.zeros((3, 2))
    E[:2, 0], E[2, 1] = first.E, second.E[0]
    both = LTIModel(A, B, C, np.diag([first.D, second.D]), E, np.diag([first.D_d, second.D_d]), TS)
    settings = IdentificationSettings(window=7, rho_x=float("inf"))
    u, y = rng.standard_normal((7, 2)), rng.standard_normal((7, 2))
    vm = Identifier(ModelBank.from_models([both]), settings).fit(u, y, 0).vm[0]
    parts = [Identifier(ModelBank.from_models([model]), settings).fit(u[:, k], y[:, k], 0).vm[0]
             for k, model in enumerate((first, second))]
    assert vm**2 == pytest.approx(parts[0] ** 2 + parts[1] ** 2, rel=1e-10)


# ---------------------------------------------------------------------- discrimination
@pytest.mark.parametrize("seed", range(3))
def test_block_gamma_against_a_direct_construction(seed):
    rng = np.random.default_rng(seed)
    m, p, T_b, rho_x, delta = int(rng.integers(1, 4)), int(rng.integers(2, 4)), 5, 2.0, 0.3
    models = [random_mimo(rng, int(rng.integers(1, 4)), m, p, name=f"m{k}") for k in range(3)]
    disc = Discriminator(models, T_b, T_b + 2, rho_x, delta)
    assert disc.Gamma.shape == (3, T_b * p, T_b * m) and disc.n_decision == (T_b + 2) * m
    lifts = [impulse_lift(model, T_b) for model in models]
    for k, (n1, n2) in enumerate(disc.pairs):
        (F1, G1, H1), (F2, G2, H2) = lifts[n1], lifts[n2]
        Gamma = np.linalg.solve(H2, G1 - G2)
        np.testing.assert_allclose(disc.Gamma[k], Gamma, rtol=1e-9, atol=1e-11)
        np.testing.assert_allclose(gamma_matrix(models[n1], models[n2], T_b), Gamma, rtol=1e-9, atol=1e-11)

        def gamma(Fp, Hp, Fs, Hs):
            inverse = np.linalg.inv(Hp)
            return rho_x * (np.linalg.norm(inverse @ Fs, 2) + np.linalg.norm(inverse @ Fp, 2)) + (
                1 + np.linalg.norm(inverse @ Hs, 2)) * delta

        expected = max(gamma(F2, H2, F1, H1), gamma(F1, H1, F2, H2))
        assert disc.gamma_bar[k] == pytest.approx(expected, rel=1e-9)
        assert gamma_bound(models[n2], models[n1], T_b, rho_x, delta) == pytest.approx(gamma(F2, H2, F1, H1),
                                                                                         rel=1e-9)
        # Gamma u_b is the part of model n2's whitened residual that the input produces under model n1
        u_b = rng.standard_normal((T_b, m))
        y1 = models[n1].simulate(u_b)[0].reshape(-1)
        np.testing.assert_allclose(disc.Gamma[k] @ u_b.reshape(-1), np.linalg.solve(H2, y1 - G2 @ u_b.reshape(-1)),
                                   rtol=1e-9, atol=1e-10)


def test_block_terms_shift_by_one_window_per_step():
    """With m inputs too, row k at t and row k + shift at t + 1 are the same quadratic of the same inputs."""
    rng = np.random.default_rng(22)
    m, T_b, T_f = 2, 4, 6
    disc = Discriminator([random_mimo(rng, 3, m, 2, name=f"m{k}") for k in range(3)], T_b, T_f, rho_x=1.0)
    u = rng.standard_normal((30, m))
    for t in (3, 9):
        now, later = disc.terms(t, u[:t]), disc.terms(t + 1, u[:t + 1])
        assert now.shift == disc.n_forms == 3
        np.testing.assert_allclose(now.values(u[t:t + T_f].reshape(-1))[:len(now) - now.shift],
                                   later.values(u[t + 1:t + 1 + T_f].reshape(-1))[now.shift:], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("form", ["min", "weighted"])
def test_block_terms_are_v_d_of_the_future_windows(form):
    rng = np.random.default_rng(21)
    m, p, T_b, T_f = 2, 2, 4, 6
    models = [random_mimo(rng, 3, m, p, name=f"m{k}") for k in range(3)]
    disc = Discriminator(models, T_b, T_f, rho_x=1.0, form=form, weights=[1.0, 2.0, 0.5])
    u_past = rng.standard_normal((9, m))
    for t in (0, 1, 2, 5):
        u_f = rng.standard_normal(T_f * m)
        terms = disc.terms(t, u_past, scale=1.0)
        assert terms.M.shape[1:] == (T_f * m, T_f * m)
        assert terms.values(u_f).min() == pytest.approx(disc.bar_v_d(u_f, t, u_past), rel=1e-10)
        assert disc.bar_v_d(u_f.reshape(T_f, m), t, u_past) == disc.bar_v_d(u_f, t, u_past)
        Psi, psi = disc.windows(t, u_past)
        i = min(T_b, t + 1)
        window = np.concatenate([u_past[len(u_past) - (i - 1):] if i > 1 else np.zeros((0, m)),
                                 u_f.reshape(T_f, m)[: T_b - i + 1]])
        np.testing.assert_allclose(Psi[i - 1] @ u_f + psi[i - 1], window.reshape(-1), rtol=0, atol=1e-15)
        nxt = disc.terms_next(t, u_past)
        assert nxt.values(u_f).min() == pytest.approx(disc.v_d(window), rel=1e-10)


def test_an_inert_extra_input_gives_the_siso_discrimination():
    siso = [pitch_actuator(0.6, 11.11, 0.01, name="normal"), pitch_actuator(0.45, 5.73, 0.01, name="fault")]
    wide = [widen_inputs(model) for model in siso]
    a = Discriminator(siso, 10, 10, rho_x=50.0)
    b = Discriminator(wide, 10, 10, rho_x=50.0)
    np.testing.assert_allclose(b.gamma_bar, a.gamma_bar, rtol=1e-12)
    np.testing.assert_allclose(b.Gamma[:, :, 0::2], a.Gamma, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(b.Gamma[:, :, 1::2], 0.0)
    rng = np.random.default_rng(0)
    u_past, u_f = rng.standard_normal(9), rng.standard_normal(10)
    wide_past = np.column_stack([u_past, rng.standard_normal(9)])
    wide_f = np.column_stack([u_f, rng.standard_normal(10)]).reshape(-1)
    for t in (0, 3, 20):
        assert b.bar_v_d(wide_f, t, wide_past) == pytest.approx(a.bar_v_d(u_f, t, u_past), rel=1e-10)


def test_discriminator_rejects_mixed_sizes():
    rng = np.random.default_rng(1)
    with pytest.raises(ModelError, match="^models:.*inputs and outputs"):
        Discriminator([random_mimo(rng, 2, 2, 2), random_mimo(rng, 2, 1, 2)], 3, 3, rho_x=1.0)


@pytest.mark.parametrize("seed", range(4))
def test_relaxation_bound_is_below_the_objective_on_random_mimo_instances(seed):
    """The SDP value of (14) built from the block terms is a lower bound of the objective (13)."""
    rng = np.random.default_rng(100 + seed)
    m, p, T_b, T_f = 2, 2, 3, 3
    models = [random_mimo(rng, int(rng.integers(1, 4)), m, p, name=f"m{k}") for k in range(3)]
    disc = Discriminator(models, T_b, T_f, rho_x=0.5)
    n = disc.n_decision
    t = int(rng.integers(0, 4))
    u_past = rng.uniform(-1, 1, (4, m))
    lifted = models[0].lift(T_f)
    # J = ||y_f - r_f||^2 with y_f = F x + G u_f, plus a small input weight: u'Q u + 2 q'u (+ const)
    x, r = rng.standard_normal(models[0].n_states), rng.standard_normal(T_f * p)
    Q_J = lifted.G.T @ lifted.G + 0.01 * np.eye(n)
    q_J = lifted.G.T @ (lifted.F @ x - r)
    terms = disc.terms(t, u_past, scale=disc.default_rho_j)
    bound = 2.0  # |u| <= 2 on every entry: ||u / 2||_inf <= 1
    problem = DiscriminationProblem(0.5 * (Q_J + Q_J.T), q_J, terms, np.eye(n) / bound, np.zeros(n))
    solution = solve_sdp(relax(problem))
    assert solution.status is SDPStatus.OPTIMAL and solution.lower_bound is not None
    assert solution.lower_bound <= solution.primal_objective + 1e-7 * (1 + abs(solution.primal_objective))
    points = rng.uniform(-bound, bound, (4000, n))
    points = np.vstack([points, np.sign(points[:500]) * bound])  # vertices, where -V_D is smallest
    values = problem.objective(points)
    assert np.all(solution.lower_bound <= values + 1e-8 * (1 + np.abs(values)))


# ---------------------------------------------------------------------- the quadruple-tank bank
def quadruple_tank(gamma1: float = 0.70, gamma2: float = 0.60, a3: float = 0.071, Ts: float = 5.0,
                   name: str = "normal") -> LTIModel:
    """Johansson's quadruple-tank process (IEEE TCST 8(3), 2000) linearised at the operating point P-.

    A1 = A3 = 28, A2 = A4 = 32 cm^2; a1 = a3 = 0.071, a2 = a4 = 0.057 cm^2; kc = 0.5 V/cm;
    g = 981 cm/s^2; h0 = (12.4, 12.7, 1.8, 1.4) cm; k1 = 3.33, k2 = 3.35 cm^3/(V s).  ``gamma1``
    and ``a3`` other than P-'s are the faults of the example (parameter changes at P-).
    """
    A1, A2, A3, A4 = 28.0, 32.0, 28.0, 32.0
    outlets = (0.071, 0.057, a3, 0.057)
    h0, g, kc, k1, k2 = (12.4, 12.7, 1.8, 1.4), 981.0, 0.5, 3.33, 3.35
    T = [area / outlet * np.sqrt(2.0 * level / g) for area, outlet, level in zip((A1, A2, A3, A4), outlets, h0,
                                                                                 strict=True)]
    A = np.array([[-1 / T[0], 0, A3 / (A1 * T[2]), 0], [0, -1 / T[1], 0, A4 / (A2 * T[3])],
                  [0, 0, -1 / T[2], 0], [0, 0, 0, -1 / T[3]]])
    B = np.array([[gamma1 * k1 / A1, 0], [0, gamma2 * k2 / A2], [0, (1 - gamma2) * k2 / A3],
                  [(1 - gamma1) * k1 / A4, 0]])
    C = kc * np.eye(2, 4)
    return from_continuous_ss(A, B, C, 0.0, Ts, name=name)


def test_quadruple_tank_bank_through_the_numerical_core():
    bank = ModelBank.from_models([quadruple_tank(), quadruple_tank(gamma1=0.90, name="valve_1_clogged"),
                                  quadruple_tank(a3=0.0355, name="outlet_3_clogged")])
    assert (bank.n_inputs, bank.n_outputs, bank.N) == (2, 2, 3)
    # the time constants follow from the published parameters: 62.7, 90.3, 23.9, 30.0 s at P-
    poles = np.sort(-np.log(np.linalg.eigvals(bank.models[0].A).real) / 5.0)
    np.testing.assert_allclose(1.0 / poles, [90.34, 62.70, 29.99, 23.89], rtol=1e-3)
    # the clogged valve cuts the static cross-coupling v1 -> y2 to a third
    gains = [model.matrices.C @ np.linalg.solve(np.eye(4) - model.A, model.matrices.B) for model in bank.models]
    assert gains[1][1, 0] == pytest.approx(gains[0][1, 0] / 3.0, rel=1e-9)
    disc = Discriminator(bank.models, 10, 10, rho_x=5.0)
    assert disc.Gamma.shape == (3, 20, 20) and np.all(disc.gamma_bar > 0)
    identifier = Identifier(bank, IdentificationSettings(window=10, rho_x=5.0))
    rng = np.random.default_rng(0)
    for true, model in enumerate(bank.models):
        u = rng.uniform(-3, 3, (10, 2))
        y, x_end = model.simulate(u, [0.5, -0.5, 0.2, 0.1])
        fit = identifier.fit(u, y, current_mode=0)
        assert fit.mode == true and fit.vm[true] <= 1e-12
        np.testing.assert_allclose(fit.x_hat, x_end, rtol=1e-8, atol=1e-10)


def _tank_from_theta(theta: np.ndarray) -> LTIModel:
    return quadruple_tank(gamma1=float(theta[0]), gamma2=float(theta[1]), name="tank")


def test_vicinity_search_with_vector_outputs():
    """theta_hat of a vicinity mode minimises V_M over the ball with a stacked (L p) residual."""
    from afdmpc.models import Mode, ModelFamily

    family = ModelFamily(_tank_from_theta, ("gamma1", "gamma2"), name="tank")
    bank = ModelBank((Mode.vicinity("near", family, [0.70, 0.60], 0.15),
                      Mode("clogged", quadruple_tank(a3=0.0355, name="clogged"))))
    identifier = Identifier(bank, IdentificationSettings(window=10, rho_x=5.0))
    rng = np.random.default_rng(2)
    u = rng.uniform(-3, 3, (10, 2))
    y, _ = quadruple_tank(gamma1=0.78, gamma2=0.55).simulate(u, [0.3, -0.2, 0.1, 0.0])
    fit = identifier.fit(u, y, current_mode=1)
    assert fit.mode == 0
    np.testing.assert_allclose(fit.theta_hat, [0.78, 0.55], atol=1e-5)
    assert fit.vm[0] <= 1e-6


def test_step_accepts_scalars_for_single_channels_and_checks_shapes():
    model = random_mimo(np.random.default_rng(8), 2, 1, 2)
    x = np.array([0.1, -0.2])
    y, x_next = model.step(x, 0.5, 0.0)
    y_vec, x_vec = model.step(x, [0.5], [0.0, 0.0])
    np.testing.assert_array_equal(y, y_vec)
    np.testing.assert_array_equal(x_next, x_vec)
    with pytest.raises(ModelError, match="^d:"):
        model.step(x, 0.5, [0.0, 0.0, 0.0])
    with pytest.raises(ModelError, match="^u:"):
        model.step(x, [0.5, 0.1], 0.0)
