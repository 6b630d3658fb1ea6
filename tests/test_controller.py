"""The control step: plain MPC behaviour, the fallback chain, missing measurements."""

import time

import numpy as np
import pytest

from afdmpc.controller import Controller, Fallback
from afdmpc.errors import SettingsError
from afdmpc.models import ModelBank, pitch_actuator
from afdmpc.settings import ControllerSettings
from afdmpc.solvers.problem import DiscriminationResult, SolveStatus
from afdmpc.solvers.qp import QPResult, QPStatus

TS = 0.01


@pytest.fixture(scope="module")
def bank():
    return ModelBank.from_models([
        pitch_actuator(0.6, 11.11, TS, name="normal"),
        pitch_actuator(0.45, 5.73, TS, name="pressure_drop"),
    ])


def _run(ctrl, plant, steps, x0=(0.1, 0.0), noise=None):
    x = np.array(x0, dtype=float)
    y = None
    results = []
    for k in range(steps):
        res = ctrl.step(y, 1.0)
        results.append(res)
        y, x = plant.step(x, res.u)
        if noise is not None:
            y = noise[k] if noise[k] is None or not np.isfinite(noise[k]) else y + noise[k]
    return results


def test_plain_step_within_bounds_and_tracks(bank):
    ctrl = Controller(bank, ControllerSettings(kind="plain"))
    res = _run(ctrl, bank.models[0], 40)
    u = np.array([r.u for r in res])
    assert np.all(u >= -2) and np.all(u <= 2)
    assert all(r.fallback is Fallback.NONE and r.status is SolveStatus.OPTIMAL for r in res)
    x = np.array([0.1, 0.0])
    for r in res:
        yk, x = bank.models[0].step(x, r.u)
    assert abs(yk - 1.0) < 1e-3


def test_first_step_uses_the_prior(bank):
    ctrl = Controller(bank, ControllerSettings(kind="plain", prior_mode=1))
    res = ctrl.step(None, 1.0)
    assert res.mode == 1 and np.all(res.identification.vm == 0)


def _failing_solver(*args, **kwargs):
    raise RuntimeError("solver exploded")


def _garbage_solver(problem, **kwargs):
    u = np.full(problem.n, np.nan)
    return DiscriminationResult(u, 0.0, 1.0, SolveStatus.OPTIMAL, "sdr")


def _infeasible_point_solver(problem, **kwargs):
    u = np.full(problem.n, 100.0)  # far outside |u| <= 2
    return DiscriminationResult(u, float(problem.objective(u)), None, SolveStatus.SUBOPTIMAL, "sdr")


def _bound_above_objective_solver(problem, **kwargs):
    u = np.zeros(problem.n)
    obj = float(problem.objective(u))
    return DiscriminationResult(u, obj, obj + 10.0, SolveStatus.SUBOPTIMAL, "sdr")


def _slow_solver(problem, time_budget_ms=None, **kwargs):
    time.sleep(0.002)  # over its budget: a solver that honours the budget gives up without a point
    return DiscriminationResult(None, float("nan"), None, SolveStatus.TIME_LIMIT, "sdr")


@pytest.mark.parametrize("solver", [_failing_solver, _garbage_solver, _infeasible_point_solver,
                                    _bound_above_objective_solver, _slow_solver])
def test_nonconvex_failures_fall_back_to_plain_qp(bank, solver):
    s = ControllerSettings(kind="discriminating", n_draws=5, time_budget_ms=1.0)
    ctrl = Controller(bank, s, solve_fn=solver)
    plain = Controller(bank, s.replace(kind="plain"))
    res = _run(ctrl, bank.models[0], 12)
    ref = _run(plain, bank.models[0], 12)
    for r, p in zip(res, ref, strict=True):
        assert r.fallback is Fallback.PLAIN_QP
        assert r.status in set(SolveStatus)
        assert r.u == pytest.approx(p.u, abs=1e-9)


def _failing_qp(step):
    return QPResult(None, float("nan"), QPStatus.FAILED, 0, 0.0, -99)


def test_everything_failing_holds_or_shifts(bank):
    s = ControllerSettings(kind="discriminating", n_draws=5, du_max=0.5, u_prev=0.25)
    ctrl = Controller(bank, s, solve_fn=_failing_solver, qp_fn=_failing_qp)
    first = ctrl.step(None, 1.0)
    assert first.fallback is Fallback.HOLD_LAST and first.u == 0.25
    second = ctrl.step(0.1, 1.0)
    assert second.fallback in (Fallback.SHIFTED_PLAN, Fallback.HOLD_LAST)
    assert abs(second.u - first.u) <= 0.5 + 1e-12


def test_shifted_plan_is_used_when_the_solvers_stop_working(bank):
    s = ControllerSettings(kind="plain")
    calls = {"n": 0}

    from afdmpc.solvers.qp import solve_tracking_qp

    def qp_failing_later(step):
        calls["n"] += 1
        return solve_tracking_qp(step) if calls["n"] <= 3 else _failing_qp(step)

    ctrl = Controller(bank, s, qp_fn=qp_failing_later)
    res = _run(ctrl, bank.models[0], 5)
    assert [r.fallback for r in res[:3]] == [Fallback.NONE] * 3
    assert res[3].fallback is Fallback.SHIFTED_PLAN
    assert res[3].u == pytest.approx(res[2].plan[1])


def test_missing_measurements_keep_the_loop_running(bank):
    ctrl = Controller(bank, ControllerSettings(kind="discriminating", n_draws=10))
    noise = [0.0] * 30
    for k in (5, 6, 12, 20):
        noise[k] = float("nan")
    noise[25] = float("inf")
    res = _run(ctrl, bank.models[0], 30, noise=noise)
    assert any(r.missing for r in res)
    assert all(np.isfinite(r.u) and -2 <= r.u <= 2 for r in res)


def test_rate_bounds_hold(bank):
    s = ControllerSettings(kind="discriminating", n_draws=10, du_max=0.3)
    res = _run(Controller(bank, s), bank.models[0], 25)
    u = np.array([0.0] + [r.u for r in res])
    assert np.all(np.abs(np.diff(u)) <= 0.3 + 1e-9)


def test_construction_errors(bank):
    with pytest.raises(SettingsError, match="prior_mode"):
        Controller(bank, ControllerSettings(prior_mode=5))
    single = ModelBank.from_models([bank.models[0]])
    with pytest.raises(SettingsError, match="kind"):
        Controller(single, ControllerSettings(kind="discriminating"))
    with pytest.raises(SettingsError, match="x_hat_prior"):
        Controller(bank, ControllerSettings(), x_hat_prior=[1.0, np.nan])
    ctrl = Controller(bank, ControllerSettings())
    with pytest.raises(SettingsError, match="r_f"):
        ctrl.step(None, np.ones(3))


def test_a_reference_array_is_read_not_kept(bank):
    """The fast path of a float reference copies it: changing the caller's array afterwards
    changes nothing, and a non-finite entry is refused before the history changes."""
    s = ControllerSettings(kind="plain", horizon=6, window=4)
    a, b = Controller(bank, s), Controller(bank, s)
    r = np.ones(6)
    y = None
    for _ in range(5):
        ra = a.step(y, r)
        r[:] = 5.0  # after the step
        rb = b.step(y, np.ones(6))
        r[:] = 1.0
        assert ra.u == rb.u
        y = 0.5
    bad = np.ones(6)
    bad[2] = np.nan
    t = a.t
    with pytest.raises(SettingsError, match="r_f"):
        a.step(y, bad)
    assert a.t == t


def test_a_fitted_models_matrices_are_kept_while_the_fit_gives_the_same_model():
    from afdmpc.scenario import load_scenario

    sc = load_scenario("pitch-fault-vicinity")
    ctrl = Controller(sc.bank, sc.controller.replace(kind="plain"))
    mode = 0
    family, theta = sc.bank.modes[mode].family, np.array(sc.bank.modes[mode].theta)
    fitted = family(1.05 * theta)
    first = ctrl._fitted_matrices(mode, fitted)
    assert ctrl._fitted_matrices(mode, fitted) is first  # the same model: the same matrices
    np.testing.assert_array_equal(first.G, fitted.lift(ctrl.settings.horizon).G)
    assert first.bounds is ctrl._tracking[mode].bounds  # no output bounds: the mode's own
    assert ctrl._fitted_matrices(mode, family(0.95 * theta)) is not first
