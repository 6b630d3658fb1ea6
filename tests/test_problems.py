"""Tracking problem data (eqs. 4-7) and the tracking QP (DAQP) against their definitions and CVXPY."""

import cvxpy as cp
import numpy as np
import pytest

from afdmpc.models import from_discrete_tf, pitch_actuator
from afdmpc.problems import difference_matrix, tracking_matrices, tracking_step
from afdmpc.settings import ControllerSettings
from afdmpc.solvers.qp import QPStatus, least_output_widening, solve_tracking_qp


def _random_model(rng, n):
    den = np.poly(rng.uniform(-0.9, 0.9, n))
    num = rng.normal(size=n + 1)
    return from_discrete_tf(num, den, 0.01, name="m")


def _cost(model, settings, x, u, r, u_prev):
    lifted = model.lift(settings.horizon)
    y = lifted.F @ x + lifted.G @ u
    du = difference_matrix(settings.horizon) @ u
    du[0] -= u_prev
    return float(np.sum((y - r) ** 2) + settings.rho_u * np.sum(du**2))


@pytest.mark.parametrize("seed", range(5))
def test_tracking_cost_matches_definition(seed):
    rng = np.random.default_rng(seed)
    model = _random_model(rng, 1 + seed % 3)
    s = ControllerSettings(horizon=6, window=4, rho_u=rng.uniform(0, 2), du_max=0.5, y_min=-1, y_max=2)
    mats = tracking_matrices(model, s)
    x = rng.normal(size=model.n_states)
    r = rng.normal(size=6)
    u_prev = rng.uniform(-1, 1)
    step = tracking_step(mats, s, x, r, u_prev)
    for _ in range(5):
        u = rng.uniform(-2, 2, 6)
        direct = _cost(model, s, x, u, r, u_prev)
        assert np.isclose(u @ step.Q_J @ u + 2 * step.q_J @ u + step.constant, direct, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("seed", range(5))
def test_infinity_norm_rows_match_bounds(seed):
    """``||Q_c u + q_c||_inf <= 1`` holds exactly when (5)-(7) hold (Section 3's Q_O, Q_I, Q_DI)."""
    rng = np.random.default_rng(seed)
    model = pitch_actuator(0.6, 11.11, 0.01)
    s = ControllerSettings(horizon=5, window=5, du_max=0.7, y_min=-0.5, y_max=1.5, u_min=-1, u_max=3)
    mats = tracking_matrices(model, s)
    x = rng.normal(size=2) * 0.2
    u_prev = 0.3
    step = tracking_step(mats, s, x, np.ones(5), u_prev)
    for _ in range(200):
        u = rng.uniform(-1.5, 3.5, 5)
        y = mats.F @ x + mats.G @ u
        du = np.diff(np.concatenate([[u_prev], u]))
        inside = (np.all(u >= -1) and np.all(u <= 3) and np.all(np.abs(du) <= 0.7)
                  and np.all(y >= -0.5) and np.all(y <= 1.5))
        assert (np.max(np.abs(step.Q_c @ u + step.q_c)) <= 1) == inside


def test_one_sided_output_bound_is_exact():
    model = pitch_actuator(0.6, 11.11, 0.01)
    s = ControllerSettings(horizon=5, window=5, y_max=0.05)
    mats = tracking_matrices(model, s)
    rng = np.random.default_rng(1)
    step = tracking_step(mats, s, np.zeros(2), np.ones(5), 0.0)
    for _ in range(300):
        u = rng.uniform(-2, 2, 5)
        y = mats.G @ u
        assert (np.max(np.abs(step.Q_c @ u + step.q_c)) <= 1) == bool(np.all(y <= 0.05))


@pytest.mark.parametrize("seed", range(8))
def test_qp_agrees_with_cvxpy(seed):
    rng = np.random.default_rng(seed)
    model = _random_model(rng, 2)
    s = ControllerSettings(horizon=8, window=4, rho_u=rng.uniform(0.01, 1), du_max=0.8,
                           y_min=-3.0, y_max=3.0, u_min=-1.5, u_max=1.5)
    mats = tracking_matrices(model, s)
    x = rng.normal(size=2)
    r = rng.normal(size=8)
    u_prev = rng.uniform(-1, 1)
    step = tracking_step(mats, s, x, r, u_prev)
    res = solve_tracking_qp(step)
    u = cp.Variable(8)
    y = mats.F @ x + mats.G @ u
    du = cp.hstack([u[0] - u_prev, u[1:] - u[:-1]])
    obj = cp.sum_squares(y - r) + s.rho_u * cp.sum_squares(du)
    cons = [u >= -1.5, u <= 1.5, cp.abs(du) <= 0.8, y >= -3, y <= 3]
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver=cp.CLARABEL)
    if prob.status == "infeasible":
        assert res.status is QPStatus.INFEASIBLE
        return
    assert res.status is QPStatus.OPTIMAL
    assert np.isclose(res.objective + step.constant, prob.value, rtol=1e-6, atol=1e-7)
    assert np.allclose(res.u, u.value, atol=1e-4)


def test_soft_output_bounds_widen_least():
    model = pitch_actuator(0.6, 11.11, 0.01)
    # the output cannot reach 1.0 within 3 samples from rest with |u| <= 2: bound y >= 0.9 is infeasible
    s = ControllerSettings(horizon=3, window=3, y_min=0.9, y_max=5.0)
    mats = tracking_matrices(model, s)
    step = tracking_step(mats, s, np.zeros(2), np.ones(3), 0.0)
    assert solve_tracking_qp(step).status is QPStatus.INFEASIBLE
    eps = least_output_widening(step)
    # the least violation: the first output is y(t) = C x = 0 whatever u (D = 0), so eps = 0.9
    assert np.isclose(eps, 0.9, rtol=1e-6)
    widened = tracking_step(mats, s, np.zeros(2), np.ones(3), 0.0, output_widen=eps)
    assert solve_tracking_qp(widened).status is QPStatus.OPTIMAL


def test_soft_output_steps_try_hard_then_the_least_widening():
    from afdmpc.problems import soft_output_steps

    model = pitch_actuator(0.6, 11.11, 0.01)
    # an output band the input box cannot reach from this state: the hard step is infeasible
    s = ControllerSettings(horizon=5, window=5, y_min=5.0, y_max=6.0)
    mats = tracking_matrices(model, s)
    steps = soft_output_steps(mats, s, np.zeros(2), np.ones(5), 0.0)
    hard, note = next(steps)
    assert note == "" and solve_tracking_qp(hard).status is QPStatus.INFEASIBLE
    widened, note = next(steps)
    assert note.startswith("output bounds widened by")
    widen = least_output_widening(hard)
    np.testing.assert_allclose(widened.lower[-5:], hard.lower[-5:] - widen)
    assert solve_tracking_qp(widened).status is QPStatus.OPTIMAL
    assert next(steps, None) is None
    # without output bounds there is only the first step
    free = ControllerSettings(horizon=5, window=5)
    assert len(list(soft_output_steps(tracking_matrices(model, free), free, np.zeros(2), np.ones(5), 0.0))) == 1


@pytest.mark.parametrize("kind", ["discriminating", "soft-all", "hard-next", "hard-all"])
def test_discrimination_problem_of_each_kind(kind):
    from afdmpc.discrimination import Discriminator
    from afdmpc.problems import discrimination_problem
    from afdmpc.settings import ControllerKind

    models = [pitch_actuator(0.6, 11.11, 0.01, name="a"), pitch_actuator(0.45, 5.73, 0.01, name="b")]
    s = ControllerSettings(kind=kind, horizon=6, window=4)
    disc = Discriminator(models, 4, 6, s.rho_x)
    step = tracking_step(tracking_matrices(models[0], s), s, np.zeros(2), np.ones(6), 0.0)
    u_past = np.array([0.1, -0.2, 0.3])
    problem = discrimination_problem(ControllerKind(kind), step, disc, 5, u_past, rho_j=2.0, soft_penalty=3.0)
    u = np.linspace(-1, 1, 6)
    bar_vd = disc.terms(5, u_past).values(u).min()  # bar V_D(u) of (12)
    J = u @ step.Q_J @ u + 2 * step.q_J @ u
    if kind == "discriminating":  # (13): J - rho_J bar V_D
        assert problem.objective(u) == pytest.approx(J - 2.0 * bar_vd, rel=1e-12)
    elif kind == "soft-all":  # J + mu max(0, 1 - bar V_D), without its constant mu
        assert problem.objective(u) == pytest.approx(J + 3.0 * max(0.0, 1.0 - bar_vd) - 3.0, rel=1e-12)
    else:  # (11)/(12): hard separation rows, J alone
        assert len(problem.terms) == 0 and len(problem.separation) > 0
        assert problem.objective(u) == pytest.approx(J, rel=1e-12)
    np.testing.assert_array_equal(problem.Q_c, step.Q_c)
    # the hint of constraint generation: one pair a window, but (11)'s single window carries none
    shifts = {"discriminating": (1, 0), "soft-all": (1, 0), "hard-next": (0, 0), "hard-all": (0, 1)}
    assert (problem.terms.shift, problem.separation.shift) == shifts[kind]


@pytest.mark.parametrize("bounds", [
    {},  # the input box only
    {"du_max": 0.4},
    {"du_max": 0.4, "y_min": -0.5, "y_max": 1.5},  # two-sided output rows: Q_c is fixed
    {"y_max": 1.5},  # one-sided: the missing side moves with the free response
    {"u_min": -np.inf, "u_max": np.inf, "y_min": -1.0},  # the plain controller's unbounded box
])
def test_bounds_built_once_give_the_step_built_afresh(bounds):
    """The constant part of the constraints, built with the matrices (StepBounds), gives the same
    step, bit for bit, as bounds built for a copy of the settings; it is shared and read-only."""
    from afdmpc.problems import step_bounds, tracking_hessian

    model = pitch_actuator(0.6, 11.11, 0.01)
    s = ControllerSettings(horizon=5, window=5, rho_u=0.3, **bounds)
    with np.errstate(invalid="ignore"):  # an unbounded box: NaN rows (the plain controller's)
        mats = tracking_matrices(model, s)
    assert mats.bounds is not None and mats.bounds.settings is s
    np.testing.assert_array_equal(mats.H, tracking_hessian(mats.Q_J))
    copy = s.replace()  # equal settings, another object: its bounds are built for the step
    assert copy is not s
    rng = np.random.default_rng(7)
    with np.errstate(invalid="ignore", divide="ignore"):
        for _ in range(3):
            x, r, u_prev = rng.normal(size=2), rng.normal(size=5), float(rng.uniform(-1, 1))
            cached = tracking_step(mats, s, x, r, u_prev)
            fresh = tracking_step(mats, copy, x, r, u_prev)
            for name in ("q_J", "constant", "u_lo", "u_hi", "A", "lower", "upper", "Q_c", "q_c"):
                np.testing.assert_array_equal(getattr(cached, name), getattr(fresh, name), err_msg=name)
            assert cached.u_lo is mats.bounds.u_lo and cached.A is mats.bounds.A
            for shared in (cached.u_lo, cached.u_hi, cached.A, mats.H, mats.bounds.Qc_box):
                assert not shared.flags.writeable
            # the QP copies what DAQP may write into: the shared Hessian is unchanged by a solve
            H = mats.H.copy()
            assert solve_tracking_qp(cached).status is not QPStatus.FAILED
            np.testing.assert_array_equal(mats.H, H)
        widened = step_bounds(mats, s, output_widen=0.25)
        if widened.outputs is not None:
            step = tracking_step(mats, s, np.zeros(2), np.ones(5), 0.0, output_widen=0.25)
            np.testing.assert_array_equal(step.upper[-5:], widened.outputs.hi - step.free_response)


def test_bounds_of_other_settings_are_not_taken_from_the_cache():
    model = pitch_actuator(0.6, 11.11, 0.01)
    narrow = ControllerSettings(horizon=4, window=4, u_min=-1.0, u_max=1.0)
    wide = narrow.replace(u_min=-3.0, u_max=3.0, du_max=0.5)
    mats = tracking_matrices(model, narrow)
    step = tracking_step(mats, wide, np.zeros(2), np.ones(4), 0.0)
    np.testing.assert_array_equal(step.u_lo, np.full(4, -3.0))
    assert step.A.shape == (4, 4)  # the rate rows of the other settings


@pytest.mark.parametrize("bounds", [{}, {"du_max": 0.4, "y_min": -0.5, "y_max": 1.5}, {"y_max": 1.5}])
@pytest.mark.parametrize("kind", ["discriminating", "hard-all"])
def test_the_solvers_see_the_same_array_kinds_on_every_path(bounds, kind):
    """The compiled kernels are specialised on whether an array is read-only: the problem of a
    step holds its own writable polytope and term arrays whether the step's rows were shared
    (built once) or built for the step, so that no step compiles a second specialisation."""
    from afdmpc.discrimination import Discriminator
    from afdmpc.problems import discrimination_problem
    from afdmpc.settings import ControllerKind

    models = [pitch_actuator(0.6, 11.11, 0.01, name="a"), pitch_actuator(0.45, 5.73, 0.01, name="b")]
    s = ControllerSettings(kind=kind, horizon=6, window=4, **bounds)
    disc = Discriminator(models, 4, 6, s.rho_x)
    step = tracking_step(tracking_matrices(models[0], s), s, np.zeros(2), np.ones(6), 0.0)
    problem = discrimination_problem(ControllerKind(kind), step, disc, 5, np.array([0.1, -0.2, 0.3]),
                                     rho_j=2.0, soft_penalty=3.0)
    for array in (problem.Q_c, problem.q_c, problem.q_J, problem.terms.M, problem.terms.m, problem.terms.z,
                  problem.separation.M, problem.separation.m, problem.separation.z):
        assert array.flags.writeable
    assert not problem.Q_J.flags.writeable  # shared by every step, as it has always been
    np.testing.assert_array_equal(problem.Q_c, step.Q_c)
    np.testing.assert_array_equal(problem.q_c, step.q_c)


def test_bounds_that_do_not_depend_on_the_model_are_taken_from_another_model():
    """``bounds_from``: without output bounds the box and rate rows depend on the settings
    alone, so a fitted model of a family takes its mode's; with output bounds they are built."""
    a, b = pitch_actuator(0.6, 11.11, 0.01), pitch_actuator(0.45, 5.73, 0.01)
    s = ControllerSettings(horizon=5, window=5, du_max=0.4)
    nominal = tracking_matrices(a, s)
    fitted = tracking_matrices(b, s, bounds_from=nominal)
    assert fitted.bounds is nominal.bounds
    alone = tracking_matrices(b, s)
    x, r = np.array([0.1, -0.2]), np.ones(5)
    for name in ("q_J", "u_lo", "A", "lower", "upper", "Q_c", "q_c"):
        np.testing.assert_array_equal(getattr(tracking_step(fitted, s, x, r, 0.2), name),
                                      getattr(tracking_step(alone, s, x, r, 0.2), name), err_msg=name)
    bounded = s.replace(y_max=1.5)
    assert tracking_matrices(b, bounded, bounds_from=tracking_matrices(a, bounded)).bounds.outputs is not None
    assert tracking_matrices(b, bounded, bounds_from=tracking_matrices(a, bounded)).bounds is not \
        tracking_matrices(a, bounded).bounds
    other = s.replace(du_max=0.2)  # other settings: their own bounds
    assert tracking_matrices(b, other, bounds_from=nominal).bounds.settings is other
