"""Tests of afdmpc.identification: the ball-constrained fit (2), the mode estimate (3), vicinities."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from afdmpc.errors import ProblemError, SettingsError
from afdmpc.identification import (
    Identification,
    IdentificationSettings,
    Identifier,
    ball_constrained_lsq,
    ball_constrained_lsq_svd,
    svd_factors,
)
from afdmpc.models import (
    LTIModel,
    Mode,
    ModelBank,
    from_discrete_tf,
    pitch_actuator,
    pitch_actuator_family,
)

TS = 0.01
NORMAL = (0.6, 11.11)
FAULT = (0.45, 5.73)


def paper_bank() -> ModelBank:
    return ModelBank.from_models([pitch_actuator(*NORMAL, TS, name="normal"),
                                  pitch_actuator(*FAULT, TS, name="fault")])


def random_disturbance_model(rng: np.random.Generator, order: int, name: str) -> LTIModel:
    """A stable G and a minimum-phase biproper H (H_L well conditioned), from transfer functions."""
    poles_g = rng.uniform(-0.9, 0.9, order)
    poles_h = rng.uniform(-0.8, 0.8, order)
    zeros_h = rng.uniform(-0.7, 0.7, order)
    num_g = rng.standard_normal(order)  # strictly proper G
    return from_discrete_tf(num_g, np.poly(poles_g), TS, num_h=rng.uniform(0.5, 2.0) * np.poly(zeros_h),
                            den_h=np.poly(poles_h), name=name)


def cvxpy_ball_lsq(W: np.ndarray, e: np.ndarray, radius: float) -> float:
    return cvxpy_ball_lsq_point(W, e, radius)[0]


def cvxpy_ball_lsq_point(W: np.ndarray, e: np.ndarray, radius: float) -> tuple[float, np.ndarray]:
    x = cp.Variable(W.shape[1])
    problem = cp.Problem(cp.Minimize(cp.norm(e - W @ x)), [cp.norm(x) <= radius])
    problem.solve(solver="CLARABEL")
    return float(problem.value), np.asarray(x.value)


def cvxpy_fit(model: LTIModel, u: np.ndarray, y: np.ndarray, rho_x: float) -> float:
    """Eq. (2) solved as stated (variables x0 and d, equality constraint), rows of missing y dropped."""
    L = u.shape[0]
    lifted = model.lift(L)
    observed = np.isfinite(y)
    x0, d = cp.Variable(model.n_states), cp.Variable(L)
    constraints = [lifted.F[observed] @ x0 + lifted.G[observed] @ u + lifted.H[observed] @ d == y[observed],
                   cp.norm(x0) <= rho_x]
    problem = cp.Problem(cp.Minimize(cp.norm(d)), constraints)
    problem.solve(solver="CLARABEL")
    return float(problem.value)


# ---------------------------------------------------------------------- ball-constrained least squares
def random_instance(rng: np.random.Generator, kind: str) -> tuple[np.ndarray, np.ndarray, float]:
    m, n = int(rng.integers(1, 12)), int(rng.integers(1, 6))
    W = rng.standard_normal((m, n)) * 10.0 ** rng.uniform(-2, 2)
    if kind == "rank-deficient" and n > 1:
        W[:, -1] = 2.0 * W[:, 0]
    if kind == "zero-column":
        W[:, 0] = 0.0
    if kind == "zero-row":
        W[0] = 0.0
    e = rng.standard_normal(m)
    unconstrained = np.linalg.norm(np.linalg.pinv(W) @ e)
    factor = {"active": 0.3, "inactive": 3.0}.get(kind, rng.uniform(0.1, 2.0))
    return W, e, float(factor * unconstrained)


KINDS = ["active", "inactive", "rank-deficient", "zero-column", "zero-row", "any"]


@pytest.mark.parametrize("kind", KINDS)
def test_ball_lsq_agrees_with_cvxpy(kind):
    rng = np.random.default_rng(100 + KINDS.index(kind))
    for _ in range(8):
        W, e, radius = random_instance(rng, kind)
        solution = ball_constrained_lsq(W, e, radius)
        reference, x_reference = cvxpy_ball_lsq_point(W, e, radius)
        assert solution.residual == pytest.approx(reference, rel=1e-6, abs=1e-7)
        # Never worse than the interior-point point, once that is made feasible (it may leave the
        # ball by ~1e-9, which is how it can report a slightly lower value).
        norm_reference = np.linalg.norm(x_reference)
        if norm_reference > radius:
            x_reference = x_reference * (radius / norm_reference)
        assert solution.residual <= np.linalg.norm(e - W @ x_reference) * (1 + 1e-13) + 1e-15
        assert np.linalg.norm(solution.x) <= radius * (1 + 4e-16)
        assert solution.residual == pytest.approx(np.linalg.norm(e - W @ solution.x), rel=1e-13, abs=1e-15)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(1, 15), n=st.integers(1, 6),
       scale=st.floats(-3, 3), factor=st.floats(0.01, 3.0))
def test_ball_lsq_optimality_conditions(seed, m, n, scale, factor):
    rng = np.random.default_rng(seed)
    W = rng.standard_normal((m, n)) * 10.0**scale
    e = rng.standard_normal(m)
    unconstrained = np.linalg.pinv(W) @ e
    assume(abs(factor - 1.0) > 1e-6)  # on the sphere itself "active" is decided by round-off
    radius = factor * np.linalg.norm(unconstrained)
    solution = ball_constrained_lsq(W, e, radius)
    # Active exactly when the unconstrained (minimum-norm) fit lies outside the ball.
    assert solution.active == bool(np.linalg.norm(unconstrained) > radius)
    if solution.active:
        # KKT: ||x|| = radius, lambda > 0, (W'W + lambda I) x = W'e, to machine precision.
        assert np.linalg.norm(solution.x) == pytest.approx(radius, rel=1e-14)
        assert solution.multiplier > 0.0
        stationarity = W.T @ (W @ solution.x - e) + solution.multiplier * solution.x
        scale_kkt = np.linalg.norm(W.T @ e) + np.linalg.norm(W, 2) ** 2 * np.linalg.norm(solution.x)
        assert np.linalg.norm(stationarity) <= 1e-12 * scale_kkt
    else:
        np.testing.assert_allclose(solution.x, unconstrained, rtol=1e-9,
                                   atol=1e-12 * np.linalg.norm(unconstrained))
        assert solution.multiplier == 0.0


def test_ball_lsq_hard_case_e_orthogonal_to_leading_singular_vectors():
    rng = np.random.default_rng(7)
    U, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    V, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    W = U[:, :3] @ np.diag([10.0, 1.0, 0.1]) @ V.T
    e = 0.7 * U[:, 2] + 0.3 * U[:, 4]  # no component on the two leading left singular vectors
    for radius in (0.5, 2.0, 10.0):
        solution = ball_constrained_lsq(W, e, radius)
        assert solution.residual == pytest.approx(cvxpy_ball_lsq(W, e, radius), rel=1e-6, abs=1e-8)
        # The solution lies along the third right singular vector only.
        np.testing.assert_allclose(V[:, :2].T @ solution.x, 0.0, atol=1e-14)
    e_perp = U[:, 4]  # orthogonal to the range of W: x = 0 and the constraint is inactive
    solution = ball_constrained_lsq(W, e_perp, 1.0)
    # round-off only: a few eps / sigma_min (= 0.1), whatever the machine's BLAS
    assert not solution.active and np.linalg.norm(solution.x) <= 100 * np.finfo(float).eps / 0.1
    assert solution.residual == pytest.approx(1.0, rel=1e-14)


def test_ball_lsq_degenerate_shapes_and_radius_zero():
    rng = np.random.default_rng(8)
    W, e = rng.standard_normal((5, 3)), rng.standard_normal(5)
    solution = ball_constrained_lsq(W, e, 0.0)
    assert solution.active and np.all(solution.x == 0.0) and solution.multiplier == np.inf
    assert solution.residual == pytest.approx(np.linalg.norm(e), rel=1e-15)
    zero = ball_constrained_lsq(np.zeros((4, 2)), e[:4], 1.0)
    assert not zero.active and np.all(zero.x == 0.0)
    no_rows = ball_constrained_lsq(np.zeros((0, 3)), np.zeros(0), 1.0)
    assert no_rows.x.shape == (3,) and no_rows.residual == 0.0
    no_columns = ball_constrained_lsq(np.zeros((3, 0)), e[:3], 1.0)
    assert no_columns.x.shape == (0,) and no_columns.residual == pytest.approx(np.linalg.norm(e[:3]))
    unconstrained = ball_constrained_lsq(W, e, np.inf)
    np.testing.assert_allclose(unconstrained.x, np.linalg.lstsq(W, e, rcond=None)[0], rtol=1e-12)


def test_ball_lsq_from_precomputed_svd_is_identical():
    rng = np.random.default_rng(9)
    W = rng.standard_normal((10, 2))
    factors = svd_factors(W)
    for _ in range(5):
        e = rng.standard_normal(10) * 5
        direct = ball_constrained_lsq(W, e, 0.5)
        cached = ball_constrained_lsq_svd(factors, e, 0.5)
        np.testing.assert_array_equal(direct.x, cached.x)
        assert direct.residual == cached.residual and direct.active == cached.active


def test_ball_lsq_input_errors():
    with pytest.raises(ProblemError, match="^W:"):
        ball_constrained_lsq(np.ones(3), np.ones(3), 1.0)
    with pytest.raises(ProblemError, match="^W:"):
        ball_constrained_lsq([[np.nan]], [1.0], 1.0)
    with pytest.raises(ProblemError, match="^e:"):
        ball_constrained_lsq(np.ones((3, 2)), np.ones(2), 1.0)
    with pytest.raises(ProblemError, match="^e:"):
        ball_constrained_lsq(np.ones((1, 1)), [np.inf], 1.0)
    with pytest.raises(ProblemError, match="^radius:"):
        ball_constrained_lsq(np.ones((1, 1)), [1.0], -1.0)
    with pytest.raises(ProblemError, match="^factors:"):
        ball_constrained_lsq_svd(np.ones((1, 1)), [1.0], 1.0)


# ---------------------------------------------------------------------- settings
def test_settings_validation():
    settings_ = IdentificationSettings(10, 50.0)
    assert settings_.tie_tol == 1e-9
    cases = (({"window": 0}, "window"), ({"window": 2.5}, "window"), ({"window": True}, "window"),
             ({"rho_x": 0.0}, "rho_x"), ({"rho_x": -1.0}, "rho_x"), ({"rho_x": np.nan}, "rho_x"),
             ({"tie_tol": -1.0}, "tie_tol"), ({"vicinity_max_iter": -1}, "vicinity_max_iter"))
    for kwargs, field in cases:
        arguments = {"window": 10, "rho_x": 50.0} | kwargs
        with pytest.raises(SettingsError, match=f"^{field}:"):
            IdentificationSettings(**arguments)


# ---------------------------------------------------------------------- the fit (2) of a bank
@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_model_fitted_to_its_own_noiseless_data_gives_zero(order):
    rng = np.random.default_rng(order)
    models = [random_disturbance_model(rng, order, f"m{k}") for k in range(3)]
    rho_x = 5.0
    identifier = Identifier(ModelBank.from_models(models), IdentificationSettings(12, rho_x))
    for index, model in enumerate(models):
        for _ in range(3):
            x0 = rng.standard_normal(model.n_states)
            x0 *= rng.uniform(0.0, 1.0) * rho_x / np.linalg.norm(x0)  # anywhere inside the ball
            u = rng.uniform(-2, 2, 12)
            y, x_true = model.simulate(u, x0)
            fit = identifier.fit(u, y, current_mode=(index + 1) % 3)
            assert fit.vm[index] <= 1e-9 * np.linalg.norm(y)
            assert fit.mode == index
            # The state estimate is the true state (L >= n and the pair (A, C) observable).
            scale = np.linalg.norm(x_true)
            np.testing.assert_allclose(fit.x_hats[index], x_true, rtol=1e-8, atol=1e-8 * scale)
            # x0 is as accurate as W = H^{-1} F is conditioned (the stacked [G H] realisations of
            # order 4 have 8 states and cond(W) ~ 1e8).
            tolerance = 1e-14 * np.linalg.cond(identifier._data[index][11].factors.W) * rho_x
            np.testing.assert_allclose(fit.x0s[index], x0, rtol=0, atol=max(tolerance, 1e-10))
            assert fit.x_hat is fit.x_hats[index] and fit.window == 12 and fit.missing == 0


def test_bank_fit_matches_cvxpy_on_eq_2():
    rng = np.random.default_rng(11)
    models = [random_disturbance_model(rng, 2, "a"), random_disturbance_model(rng, 3, "b"),
              pitch_actuator(*NORMAL, TS, name="pitch")]
    identifier = Identifier(ModelBank.from_models(models), IdentificationSettings(10, 1.0))
    for L in (3, 10):
        u = rng.standard_normal(L)
        y = rng.standard_normal(L) * 3.0  # data from no model: some balls active
        fit = identifier.fit(u, y, 0)
        for n, model in enumerate(models):
            assert fit.vm[n] == pytest.approx(cvxpy_fit(model, u, y, 1.0), rel=1e-6, abs=1e-8)
            # The reported disturbance reproduces the data and has norm V_M.
            lifted = model.lift(L)
            reproduced = lifted.F @ fit.x0s[n] + lifted.G @ u + lifted.H @ fit.disturbances[n]
            np.testing.assert_allclose(reproduced, y, rtol=1e-10, atol=1e-10)
            assert np.linalg.norm(fit.disturbances[n]) == pytest.approx(fit.vm[n], rel=1e-12)
            assert np.linalg.norm(fit.x0s[n]) <= 1.0 + 1e-12
            # x_hat is the fitted model's state at t, driven by the fitted x0 and d.
            _, x_end = model.simulate(u, fit.x0s[n], fit.disturbances[n])
            np.testing.assert_allclose(fit.x_hats[n], x_end, rtol=1e-10, atol=1e-12)


def test_paper_bank_identifies_the_plant_and_short_windows_tie():
    bank = paper_bank()
    identifier = Identifier(bank, IdentificationSettings(10, 50.0))
    rng = np.random.default_rng(12)
    u = rng.uniform(-2, 2, 10)
    y, _ = bank.models[1].simulate(u, [0.1, 0.0])
    fit = identifier.fit(u, y, current_mode=0)
    assert fit.mode == 1 and fit.vm[1] < 1e-12 and fit.vm[0] > 1e-3
    # With L <= 2 = n both second-order models fit any data exactly: a tie, the current mode stays.
    for L in (1, 2):
        for current in (0, 1):
            short = identifier.fit(u[:L], y[:L], current_mode=current)
            assert np.all(short.vm < 1e-12) and short.mode == current and short.window == L


def test_tie_rule():
    normal = pitch_actuator(*NORMAL, TS, name="normal")
    bank = ModelBank.from_models([normal, normal.with_name("copy"), pitch_actuator(*FAULT, TS, name="fault")])
    identifier = Identifier(bank, IdentificationSettings(10, 50.0))
    rng = np.random.default_rng(13)
    u = rng.uniform(-2, 2, 10)
    y, _ = normal.simulate(u, [0.1, 0.0])
    y = y + 0.01 * rng.standard_normal(10)  # V_M > 0, equal for the two copies
    fit = identifier.fit(u, y, current_mode=2)
    assert fit.vm[0] == fit.vm[1] and fit.mode == 0  # the lowest index among exact ties
    assert identifier.fit(u, y, current_mode=1).mode == 1  # the current mode stays on a tie
    gap = fit.vm[2] - fit.vm[0]
    assert gap > 0
    wide = Identifier(bank, IdentificationSettings(10, 50.0, tie_tol=1.01 * gap))
    assert wide.fit(u, y, current_mode=2).mode == 2  # within tie_tol: stays
    narrow = Identifier(bank, IdentificationSettings(10, 50.0, tie_tol=0.99 * gap))
    assert narrow.fit(u, y, current_mode=2).mode == 0


def test_prior():
    identifier = Identifier(paper_bank(), IdentificationSettings(10, 50.0))
    prior = identifier.prior()
    assert isinstance(prior, Identification)
    assert prior.mode == 0 and np.all(prior.vm == 0) and np.all(prior.x_hat == 0) and prior.window == 0
    np.testing.assert_array_equal(prior.theta_hat, NORMAL)
    given_state = identifier.prior(1, x_hat=[0.1, 0.0])
    assert given_state.mode == 1 and np.all(given_state.x_hat == [0.1, 0.0])
    assert identifier.fit([], [], current_mode=1).mode == 1
    with pytest.raises(ProblemError, match="^x_hat:"):
        identifier.prior(0, x_hat=[1.0])
    with pytest.raises(ProblemError, match="^mode:"):
        identifier.prior(2)


def test_fit_input_errors():
    identifier = Identifier(paper_bank(), IdentificationSettings(4, 50.0))
    with pytest.raises(ProblemError, match="^u_window:.*finite"):
        identifier.fit([0.0, np.nan], [0.0, 0.0], 0)
    with pytest.raises(ProblemError, match="^u_window:.*T_b"):
        identifier.fit(np.zeros(5), np.zeros(5), 0)
    with pytest.raises(ProblemError, match="^y_window:"):
        identifier.fit(np.zeros(3), np.zeros(2), 0)
    with pytest.raises(ProblemError, match="^current_mode:"):
        identifier.fit(np.zeros(3), np.zeros(3), 5)
    with pytest.raises(ProblemError, match="^u_window:"):
        identifier.fit(np.zeros((3, 1)), np.zeros((3, 1)), 0)


# ---------------------------------------------------------------------- missing samples
def test_missing_samples_drop_rows():
    rng = np.random.default_rng(14)
    models = [random_disturbance_model(rng, 2, "a"), pitch_actuator(*NORMAL, TS, name="pitch"),
              random_disturbance_model(rng, 3, "c")]
    identifier = Identifier(ModelBank.from_models(models), IdentificationSettings(10, 2.0))
    u = rng.standard_normal(10)
    y = 2.0 * rng.standard_normal(10)
    y[[1, 4, 5]] = [np.nan, np.inf, np.nan]
    fit = identifier.fit(u, y, 0)
    assert fit.missing == 3
    for n, model in enumerate(models):
        assert fit.vm[n] == pytest.approx(cvxpy_fit(model, u, y, 2.0), rel=1e-6, abs=1e-8)
        lifted = model.lift(10)
        observed = np.isfinite(y)
        reproduced = lifted.F @ fit.x0s[n] + lifted.G @ u + lifted.H @ fit.disturbances[n]
        np.testing.assert_allclose(reproduced[observed], y[observed], rtol=1e-10, atol=1e-10)
        assert np.linalg.norm(fit.disturbances[n]) == pytest.approx(fit.vm[n], rel=1e-12)


def test_missing_samples_reduce_to_the_complete_fit_and_keep_noiseless_fits_exact():
    rng = np.random.default_rng(15)
    model = random_disturbance_model(rng, 3, "a")
    identifier = Identifier(ModelBank.from_models([model, pitch_actuator(*NORMAL, TS)]),
                            IdentificationSettings(10, 5.0))
    u = rng.standard_normal(10)
    x0 = rng.standard_normal(model.n_states)
    y, x_true = model.simulate(u, x0)
    y_gaps = y.copy()
    y_gaps[[0, 3, 7]] = np.nan
    fit = identifier.fit(u, y_gaps, 1)
    assert fit.vm[0] <= 1e-9 * np.linalg.norm(y) and fit.mode == 0 and fit.missing == 3
    np.testing.assert_allclose(fit.x_hats[0], x_true, rtol=1e-8, atol=1e-9)
    # The gap path with nothing missing is the triangular path.
    from afdmpc.identification import _fit_complete, _fit_with_gaps, _window_data

    noisy = y + 0.1 * rng.standard_normal(10)
    complete = _fit_complete(_window_data(model, 10), u, noisy, 5.0)
    gaps = _fit_with_gaps(model, 10, u, noisy, np.ones(10, dtype=bool), 5.0)
    assert gaps.vm == pytest.approx(complete.vm, rel=1e-12)
    np.testing.assert_allclose(gaps.x_hat, complete.x_hat, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(gaps.d, complete.d, rtol=1e-10, atol=1e-12)


def test_all_samples_missing():
    bank = paper_bank()
    identifier = Identifier(bank, IdentificationSettings(10, 50.0))
    u = np.linspace(-1, 1, 10)
    y = np.full(10, np.nan)
    fit = identifier.fit(u, y, current_mode=1)
    assert np.all(fit.vm == 0) and fit.mode == 1 and fit.missing == 10
    _, x_open_loop = bank.models[1].simulate(u)  # from x0 = 0 with d = 0
    np.testing.assert_allclose(fit.x_hat, x_open_loop, rtol=1e-12, atol=1e-14)
    previous = identifier.prior(1, x_hat=[0.2, 0.1])
    propagated = identifier.fit(u, y, current_mode=1, previous=previous)
    model = bank.models[1]
    np.testing.assert_allclose(propagated.x_hat, model.A @ [0.2, 0.1] + model.B * u[-1], rtol=1e-14)


# ---------------------------------------------------------------------- vicinities
def test_vicinity_converges_to_the_plant_parameters():
    family = pitch_actuator_family(TS)
    bank = ModelBank((Mode.vicinity("normal", family, NORMAL, 1.0),
                      Mode.vicinity("fault", family, FAULT, 1.0)))
    identifier = Identifier(bank, IdentificationSettings(10, 50.0))
    rng = np.random.default_rng(16)
    plant = pitch_actuator(0.55, 10.6, TS)
    T = 40
    u = np.clip(np.cumsum(rng.standard_normal(T)) * 0.3, -2, 2)  # a random input like a controller's
    y, _ = plant.simulate(u, [0.1, 0.0])
    nominal = Identifier(ModelBank.from_models(bank.models), identifier.settings)
    fit, mode = identifier.prior(), 0
    for t in range(1, T):
        L = min(10, t)
        fit = identifier.fit(u[t - L:t], y[t - L:t], mode, previous=fit)
        mode = fit.mode
        # The search never ends worse than the nominal models, and stays inside the balls.
        assert np.all(fit.vm <= nominal.fit(u[t - L:t], y[t - L:t], 0).vm + 1e-12)
        for n, mode_n in enumerate(bank.modes):
            assert np.linalg.norm(fit.thetas[n] - mode_n.theta) <= 1.0 * (1 + 1e-12)
    np.testing.assert_allclose(fit.theta_hat, [0.55, 10.6], atol=1e-3)
    assert fit.mode == 0 and fit.vm[0] < 1e-8
    assert fit.models[0].theta == pytest.approx((0.55, 10.6), abs=1e-3)
    _, x_true = plant.simulate(u[:T - 1], [0.1, 0.0])
    np.testing.assert_allclose(fit.x_hat, x_true, rtol=1e-5, atol=1e-6)


def test_vicinity_outside_plant_ends_on_the_boundary_and_never_raises():
    family = pitch_actuator_family(TS)
    # A ball reaching omega <= 0, where the family raises: the search must cope.
    bank = ModelBank((Mode.vicinity("slow", family, (0.5, 0.5), 1.0),
                      Mode.vicinity("fault", family, FAULT, 0.5)))
    identifier = Identifier(bank, IdentificationSettings(10, 50.0))
    rng = np.random.default_rng(17)
    plant = pitch_actuator(*NORMAL, TS)
    u = rng.uniform(-2, 2, 20)
    y, _ = plant.simulate(u, [0.1, 0.0])
    fit = identifier.prior()
    for t in range(10, 20):
        fit = identifier.fit(u[t - 10:t], y[t - 10:t], fit.mode, previous=fit)
        assert np.all(np.isfinite(fit.vm))
    assert np.linalg.norm(fit.thetas[1] - np.array(FAULT)) == pytest.approx(0.5, rel=1e-6)
    assert fit.thetas[0][1] > 0.0


def _vicinity_run(monkeypatch, cache_size, gaps=False):
    import afdmpc.identification as identification

    monkeypatch.setattr(identification, "_VICINITY_CACHE_SIZE", cache_size)
    family = pitch_actuator_family(TS)
    bank = ModelBank((Mode.vicinity("normal", family, NORMAL, 1.0),
                      Mode.vicinity("fault", family, FAULT, 0.8)))
    identifier = Identifier(bank, IdentificationSettings(10, 50.0))
    rng = np.random.default_rng(19)
    plant = pitch_actuator(0.55, 10.6, TS)
    u = np.clip(np.cumsum(rng.standard_normal(40)) * 0.3, -2, 2)
    y, _ = plant.simulate(u, [0.1, 0.0])
    y = y + 0.01 * rng.standard_normal(y.shape)
    if gaps:
        y[[12, 13, 25]] = np.nan
    fits, fit = [], identifier.prior()
    for t in range(1, 40):
        L = min(10, t)
        fit = identifier.fit(u[t - L:t], y[t - L:t], fit.mode, previous=fit)
        fits.append(fit)
    return identifier, fits


@pytest.mark.parametrize("gaps", [False, True])
def test_vicinity_cache_gives_the_old_path_exactly(monkeypatch, gaps):
    """The models and window data kept by theta change nothing: the same thetas, V_M and states
    as the search that lifts a new model at every evaluation (cache size 0)."""
    _, old = _vicinity_run(monkeypatch, 0, gaps)
    identifier, new = _vicinity_run(monkeypatch, 512, gaps)
    for a, b in zip(old, new, strict=True):
        np.testing.assert_array_equal(a.vm, b.vm)
        assert a.mode == b.mode
        for ta, tb in zip(a.thetas, b.thetas, strict=True):
            np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(a.x_hat, b.x_hat)
    caches = identifier.__dict__["_vicinity_caches"]
    assert len(caches) == 2 and all(0 < len(c.models) <= 512 for c in caches.values())


def test_vicinity_cache_is_bounded(monkeypatch):
    import afdmpc.identification as identification

    monkeypatch.setattr(identification, "_VICINITY_CACHE_SIZE", 3)
    identifier, fits = _vicinity_run(monkeypatch, 3)
    for cache in identifier.__dict__["_vicinity_caches"].values():
        assert len(cache.models) <= 3 and len(cache.data) <= 3


def test_finite_mode_with_family_and_zero_radius_is_not_searched():
    family = pitch_actuator_family(TS)
    bank = ModelBank((Mode.vicinity("normal", family, NORMAL, 0.0),
                      Mode("fault", pitch_actuator(*FAULT, TS))))
    identifier = Identifier(bank, IdentificationSettings(10, 50.0))
    u = np.linspace(-1, 1, 10)
    y, _ = pitch_actuator(0.55, 10.6, TS).simulate(u)
    fit = identifier.fit(u, y, 0)
    np.testing.assert_array_equal(fit.thetas[0], NORMAL)
    np.testing.assert_array_equal(fit.thetas[1], FAULT)
    assert fit.models[0] is bank.models[0]


def test_precomputed_path_equals_scratch_computation():
    rng = np.random.default_rng(18)
    model = random_disturbance_model(rng, 2, "a")
    identifier = Identifier(ModelBank.from_models([model]), IdentificationSettings(8, 0.5))
    u, y = rng.standard_normal(8), rng.standard_normal(8)
    fit = identifier.fit(u, y, 0)
    lifted = model.lift(8)
    W = scipy.linalg.solve_triangular(lifted.H, lifted.F, lower=True)
    e = scipy.linalg.solve_triangular(lifted.H, y - lifted.G @ u, lower=True)
    reference = ball_constrained_lsq(W, e, 0.5)
    assert fit.vm[0] == pytest.approx(reference.residual, rel=1e-12)
    np.testing.assert_allclose(fit.x0s[0], reference.x, rtol=1e-10, atol=1e-13)
