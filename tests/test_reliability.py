"""Reliability of the control step: whatever comes in, a finite input inside the hard bounds comes out.

The promise of :meth:`afdmpc.controller.Controller.step`: whatever the measurement (NaN, +-inf,
huge values, None, not a number at all) and whatever the solvers do (raise, panic, return NaN,
infeasible points, bounds above the objective, wrong shapes, None, garbage, sleep past the time
budget, write into their input), ``step`` returns an input that is finite, inside
``[u_min, u_max]`` exactly (the controller clips), within the rate bound ``du_max`` (to a few ulps:
``u(t-1) + du_max - u(t-1)`` need not equal ``du_max`` in floating point), with a status and a
fallback from their fixed enums, and raises nothing.  Property tests on random banks and settings
check it (``benchmarks/fuzz.py`` runs the same kind of campaign at length); regular tests pin the
failures the fuzzing found.  Last, interrupted atomic writes (:mod:`afdmpc.io`).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from afdmpc import io as afd_io
from afdmpc.controller import Y_LIMIT, Controller, Fallback
from afdmpc.errors import AfdmpcError, SettingsError
from afdmpc.models import LTIModel, ModelBank, from_discrete_tf, pitch_actuator
from afdmpc.settings import ControllerKind, ControllerSettings
from afdmpc.solvers.discrimination_solver import solve_discrimination
from afdmpc.solvers.problem import DiscriminationProblem, DiscriminationResult, SolveStatus
from afdmpc.solvers.qp import QPResult, QPStatus, solve_tracking_qp

TS = 0.01
KINDS = tuple(k.value for k in ControllerKind)
BAD_MEASUREMENTS = (None, math.nan, math.inf, -math.inf, 1e12, -1e12)
PROPERTY = settings(max_examples=30, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


# ------------------------------------------------------------------------------------------------
# strategies
@st.composite
def transfer_function_models(draw, name: str) -> LTIModel:
    """A random discrete model of order 1-3: stable poles, or one just outside the unit circle."""
    order = draw(st.integers(1, 3))
    poles: list[complex] = []
    while len(poles) < order:
        if order - len(poles) >= 2 and draw(st.booleans()):
            radius, angle = draw(st.floats(0.05, 0.95)), draw(st.floats(0.1, 3.0))
            poles += [radius * np.exp(1j * angle), radius * np.exp(-1j * angle)]
        else:
            poles.append(draw(st.floats(-0.95, 0.95)))
    if draw(st.integers(0, 4)) == 0:  # mildly unstable
        poles[0] *= draw(st.floats(1.0, 1.08)) / max(abs(poles[0]), 1e-3)
        if np.iscomplex(poles[0]):
            poles[1] = np.conj(poles[0])
    den = np.real(np.poly(poles))
    num_degree = draw(st.integers(0, order))
    num = np.array(draw(st.lists(st.floats(-2.0, 2.0), min_size=num_degree + 1, max_size=num_degree + 1)))
    num[0] = math.copysign(abs(num[0]) + 0.1, num[0])
    if draw(st.integers(0, 2)) == 0:  # a non-identity, minimum-phase H
        gain = draw(st.floats(0.5, 2.0))
        num_h = gain * np.array([1.0, draw(st.floats(-0.8, 0.8))])
        den_h = np.array([1.0, draw(st.floats(-0.8, 0.8))])
        return from_discrete_tf(num, den, TS, num_h=num_h, den_h=den_h, name=name)
    return from_discrete_tf(num, den, TS, name=name)


@st.composite
def banks(draw) -> ModelBank:
    N = draw(st.integers(2, 3))
    return ModelBank.from_models([draw(transfer_function_models(f"m{i}")) for i in range(N)])


@st.composite
def controller_settings(draw, N: int) -> ControllerSettings:
    window = draw(st.integers(2, 4))
    horizon = draw(st.integers(window, 6))
    u_min = draw(st.floats(-3.0, 1.0))
    u_max = u_min + draw(st.floats(0.1, 4.0))
    y_shape = draw(st.sampled_from(["none", "both", "lower", "upper"]))
    y_lo = draw(st.floats(-3.0, 1.0))
    y_hi = y_lo + draw(st.floats(0.05, 3.0))
    return ControllerSettings(
        kind=draw(st.sampled_from(KINDS)), window=window, horizon=horizon,
        rho_x=draw(st.floats(0.1, 100.0)), rho_u=draw(st.sampled_from([0.0, 0.05, 1.0])),
        u_min=u_min, u_max=u_max, u_prev=draw(st.floats(u_min, u_max)),
        du_max=draw(st.none() | st.floats(0.01, 3.0)),
        y_min=y_lo if y_shape in ("both", "lower") else None,
        y_max=y_hi if y_shape in ("both", "upper") else None,
        output_bounds=draw(st.sampled_from(["soft", "hard"])),
        vd_form=draw(st.sampled_from(["min", "weighted"])),
        method=draw(st.sampled_from(["sdr", "refined"])), n_draws=draw(st.integers(0, 6)),
        sdp_solver=draw(st.sampled_from(["fast", "clarabel"])),
        time_budget_ms=draw(st.none() | st.floats(0.05, 20.0)),
        seed=draw(st.integers(0, 2**16)), prior_mode=draw(st.integers(0, N - 1)),
        dither_amplitude=draw(st.floats(0.0, 0.5)), dither_kind=draw(st.sampled_from(["prbs", "gaussian"])),
    )


def measurements(size: int):
    """Per step: a clean value (or the plant's output, in closed loop) or a corrupted one."""
    clean = st.floats(-10.0, 10.0).map(lambda v: ("clean", v))
    corrupt = st.sampled_from(BAD_MEASUREMENTS).map(lambda v: ("bad", v))
    return st.lists(st.one_of(clean, clean, corrupt), min_size=size, max_size=size)


def _controller_or_skip(bank, s, **solvers) -> Controller:
    try:
        return Controller(bank, s, **solvers)
    except AfdmpcError:  # e.g. two models with the same input response over the window
        assume(False)
        raise


# ------------------------------------------------------------------------------------------------
# the checks of the promise
def _rate_ok(u: float, u_prev: float, du_max: float | None) -> bool:
    if du_max is None:
        return True
    return abs(u - u_prev) <= du_max + 8.0 * np.finfo(float).eps * max(abs(u), abs(u_prev), du_max)


def _run_and_check(ctrl: Controller, stream, closed_loop: bool, plant: LTIModel, x0, r: float) -> list:
    """Run ``ctrl`` over ``stream`` and assert the promise at every step."""
    s = ctrl.settings
    u_prev = s.u_prev
    x = np.array(x0, dtype=float)
    y = None
    results = []
    for k, (tag, value) in enumerate(stream):
        res = ctrl.step(y, r)
        results.append(res)
        u = res.u
        assert isinstance(u, float) and math.isfinite(u), (k, u)
        assert s.u_min <= u <= s.u_max, (k, u, s.u_min, s.u_max)
        assert _rate_ok(u, u_prev, s.du_max), (k, u, u_prev, s.du_max)
        assert isinstance(res.status, SolveStatus) and isinstance(res.fallback, Fallback)
        assert res.plan.shape == (s.horizon,) and np.all(np.isfinite(res.plan))
        if k > 0 and (y is None or not math.isfinite(y)):
            assert res.missing
        u_prev = u
        if tag == "bad":
            y = value
        elif closed_loop:
            y_true, x = plant.step(x, u)
            if not np.all(np.isfinite(x)) or abs(y_true) > 1e100:  # an unstable plant ran away
                x = np.zeros(plant.n_states)
            y = float(y_true + 0.01 * value)
        else:
            y = value
    return results


# Degenerate draws (poles of 1e-131, say) make the fit (2) overflow: identification.py warns, and
# the controller keeps the previous fit.  The warnings are expected here.
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@PROPERTY
@given(data=st.data())
def test_step_keeps_its_promise_whatever_the_measurement(data):
    bank = data.draw(banks(), label="bank")
    s = data.draw(controller_settings(bank.N), label="settings")
    ctrl = _controller_or_skip(bank, s)
    steps = data.draw(st.integers(10, 15), label="steps")
    stream = data.draw(measurements(steps), label="measurements")
    closed_loop = data.draw(st.booleans(), label="closed_loop")
    plant = bank.models[data.draw(st.integers(0, bank.N - 1), label="plant")]
    x0 = data.draw(st.lists(st.floats(-1.0, 1.0), min_size=plant.n_states, max_size=plant.n_states))
    _run_and_check(ctrl, stream, closed_loop, plant, x0, data.draw(st.floats(-2.0, 2.0), label="r"))


# ------------------------------------------------------------------------------------------------
# solvers that misbehave
DISCRIMINATION_MISBEHAVIOURS = (
    "ok", "raise", "panic", "nan_u", "infeasible_u", "bound_above_objective", "wrong_shape", "none",
    "sleep", "garbage", "string_u", "complex_u", "optimal_without_u", "scribble",
)
QP_MISBEHAVIOURS = (
    "ok", "raise", "panic", "nan_u", "out_of_box", "wrong_shape", "none", "sleep", "garbage",
    "string_u", "spurious_infeasible", "optimal_without_u",
)


class FakePanic(BaseException):
    """What a Rust panic inside a compiled solver raises: no ``Exception`` (pyo3's PanicException)."""


class ScriptedDiscrimination:
    """The real solver, spoiled call by call as the script says (cyclically)."""

    def __init__(self, script):
        self.script, self.calls = list(script), 0

    def __call__(self, problem, **kwargs):
        what = self.script[self.calls % len(self.script)]
        self.calls += 1
        n = problem.n
        if what == "raise":
            raise RuntimeError("solver exploded")
        if what == "panic":
            raise FakePanic("Eigval error")
        if what == "none":
            return None
        if what == "sleep":
            time.sleep(3e-3)  # well past a budget of 1 ms
            return DiscriminationResult(None, math.nan, None, SolveStatus.TIME_LIMIT, "sdr")
        if what == "scribble":
            for array in (problem.Q_J, problem.q_J, problem.Q_c, problem.q_c):
                try:
                    array[...] = np.nan
                except ValueError:  # read-only: refused
                    pass
        res = solve_discrimination(problem, **kwargs)
        u = np.zeros(n) if res.u is None else np.array(res.u)
        if what in ("ok", "scribble"):
            return res
        if what == "nan_u":
            return DiscriminationResult(np.full(n, np.nan), 0.0, None, SolveStatus.OPTIMAL, "sdr")
        if what == "infeasible_u":
            u = u + 100.0
            return DiscriminationResult(u, float(problem.objective(u)), None, SolveStatus.SUBOPTIMAL, "sdr")
        if what == "bound_above_objective":
            obj = float(problem.objective(u))
            return DiscriminationResult(u, obj, obj + 10.0, SolveStatus.OPTIMAL, "sdr")
        if what == "wrong_shape":
            return DiscriminationResult(np.append(u, 0.0), res.objective, None, SolveStatus.SUBOPTIMAL, "sdr")
        if what == "garbage":
            return DiscriminationResult(u, "low", [1.0], "optimal-ish", "sdr", rank="one", n_draws=None)
        if what == "string_u":
            return DiscriminationResult("u", 0.0, None, SolveStatus.SUBOPTIMAL, "sdr")
        if what == "complex_u":
            return DiscriminationResult(u + 1j, res.objective, None, SolveStatus.SUBOPTIMAL, "sdr")
        assert what == "optimal_without_u"
        return DiscriminationResult(None, 0.0, 0.0, SolveStatus.OPTIMAL, "sdr")


class ScriptedQP:
    def __init__(self, script):
        self.script, self.calls = list(script), 0

    def __call__(self, step):
        what = self.script[self.calls % len(self.script)]
        self.calls += 1
        n = step.Q_J.shape[0]
        if what == "raise":
            raise ZeroDivisionError("qp exploded")
        if what == "panic":
            raise FakePanic("qp panic")
        if what == "none":
            return None
        if what == "spurious_infeasible":
            return QPResult(None, math.nan, QPStatus.INFEASIBLE, 0, 0.0, -1)
        if what == "optimal_without_u":
            return QPResult(None, 0.0, QPStatus.OPTIMAL, 0, 0.0, 1)
        if what == "sleep":
            time.sleep(3e-3)
        res = solve_tracking_qp(step)
        u = np.zeros(n) if res.u is None else res.u
        if what in ("ok", "sleep"):
            return res
        if what == "nan_u":
            return QPResult(np.full(n, np.nan), 0.0, QPStatus.OPTIMAL, 0, 0.0, 1)
        if what == "out_of_box":
            return QPResult(u + 1e3, 0.0, QPStatus.OPTIMAL, 0, 0.0, 1)
        if what == "wrong_shape":
            return QPResult(u[1:], 0.0, QPStatus.OPTIMAL, 0, 0.0, 1)
        if what == "garbage":
            return QPResult(u, "zero", "optimal", None, "fast", 1.5)
        assert what == "string_u"
        return QPResult("garbage", 0.0, QPStatus.OPTIMAL, 0, 0.0, 1)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@PROPERTY
@given(data=st.data())
def test_step_keeps_its_promise_whatever_the_solvers_do(data):
    bank = data.draw(banks(), label="bank")
    s = data.draw(controller_settings(bank.N), label="settings")
    s = s.replace(time_budget_ms=1.0)
    solve_script = data.draw(st.lists(st.sampled_from(DISCRIMINATION_MISBEHAVIOURS), min_size=1, max_size=6))
    qp_script = data.draw(st.lists(st.sampled_from(QP_MISBEHAVIOURS), min_size=1, max_size=6))
    ctrl = _controller_or_skip(bank, s, solve_fn=ScriptedDiscrimination(solve_script),
                               qp_fn=ScriptedQP(qp_script))
    steps = data.draw(st.integers(10, 12), label="steps")
    stream = data.draw(measurements(steps), label="measurements")
    plant = bank.models[0]
    _run_and_check(ctrl, stream, True, plant, np.zeros(plant.n_states), 1.0)


# ------------------------------------------------------------------------------------------------
# the failures the fuzzing found, pinned
@pytest.fixture(scope="module")
def bank():
    return ModelBank.from_models([pitch_actuator(0.6, 11.11, TS, name="normal"),
                                  pitch_actuator(0.45, 5.73, TS, name="fault")])


def _closed_loop(ctrl, plant, steps, corrupt=None):
    x = np.array([0.1, 0.0])
    y = None
    out = []
    for k in range(steps):
        res = ctrl.step(y, 1.0)
        out.append(res)
        y, x = plant.step(x, res.u)
        if corrupt is not None and k in corrupt:
            y = corrupt[k]
    return out


def test_a_rust_panic_in_clarabel_does_not_escape(bank):
    # fuzz seed 2842938094 (benchmarks/fuzz.py): the hard-next problem below has only constant
    # separation terms below 1, so it is infeasible ("fast" says so); Clarabel panics in Rust
    # ("Eigval error: Eigen(1)"), which reaches Python as pyo3's PanicException, a BaseException
    # that ``except Exception`` let through the control loop.
    panicking = DiscriminationProblem(
        Q_J=np.diag([1.0848930785622612, 0.0, 0.0]), q_J=np.array([283.8026742956017, 0.0, 0.0]),
        Q_c=np.vstack([0.5232534833657202 * np.eye(3),
                       0.36705291632879106 * (np.eye(3) - np.eye(3, k=-1))]),
        q_c=np.array([0.2282357648711386] * 3 + [-0.5413787432434811, 0.0, 0.0]),
        separation=[(np.zeros((3, 3)), np.zeros(3), c)
                    for c in (0.06508546990728112, 0.1805629350925393, 0.0)],
    )

    def clarabel_on_the_reproducer(problem, **kwargs):
        return solve_discrimination(panicking, method="sdr", n_draws=2, sdp_solver="clarabel",
                                    sdp_fallback=None)

    s = ControllerSettings(kind="hard-next", n_draws=2, du_max=0.5)
    ctrl = Controller(bank, s, solve_fn=clarabel_on_the_reproducer)
    for res in _closed_loop(ctrl, bank.models[0], 4):
        assert res.fallback in (Fallback.PLAIN_QP, Fallback.SHIFTED_PLAN, Fallback.HOLD_LAST)
        assert res.status in (SolveStatus.FAILED, SolveStatus.INFEASIBLE)
        assert -2.0 <= res.u <= 2.0


@pytest.mark.parametrize("where", ["solve_fn", "qp_fn"])
def test_base_exceptions_from_solvers_are_survived_but_interrupts_pass(bank, where):
    def panics(*args, **kwargs):
        raise FakePanic("boom")

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    s = ControllerSettings(kind="discriminating" if where == "solve_fn" else "plain", n_draws=3)
    res = Controller(bank, s, **{where: panics}).step(None, 1.0)
    assert res.status is SolveStatus.FAILED and -2.0 <= res.u <= 2.0
    with pytest.raises(KeyboardInterrupt):
        Controller(bank, s, **{where: interrupted}).step(None, 1.0)


@pytest.mark.parametrize("result", [
    DiscriminationResult(np.zeros(10), "low", None, SolveStatus.SUBOPTIMAL, "sdr"),
    DiscriminationResult(np.zeros(10), 0.0, "high", SolveStatus.SUBOPTIMAL, "sdr"),
    DiscriminationResult(np.zeros(10), 0.0, None, "optimal-ish", "sdr"),
    DiscriminationResult(np.zeros(10), 0.0, None, None, "sdr", rank="one", n_draws=None),
    DiscriminationResult("not an array", 0.0, None, SolveStatus.SUBOPTIMAL, "sdr"),
    DiscriminationResult(np.zeros(10) + 1j, 0.0, None, SolveStatus.SUBOPTIMAL, "sdr"),
    DiscriminationResult([[0.0], [0.0, 1.0]], 0.0, None, SolveStatus.SUBOPTIMAL, "sdr"),
], ids=["str objective", "str bound", "str status", "None status", "str u", "complex u", "ragged u"])
def test_garbage_fields_of_a_discrimination_result_fall_back(bank, result):
    # Each of these raised (AttributeError, TypeError, ValueError) inside step before the fix.
    ctrl = Controller(bank, ControllerSettings(kind="discriminating", n_draws=3),
                      solve_fn=lambda problem, **kwargs: result)
    plain = Controller(bank, ControllerSettings(kind="plain"))
    for res, ref in zip(_closed_loop(ctrl, bank.models[0], 3), _closed_loop(plain, bank.models[0], 3),
                        strict=True):
        assert res.fallback is Fallback.PLAIN_QP and isinstance(res.status, SolveStatus)
        assert res.rank is None or isinstance(res.rank, int)
        assert res.u == pytest.approx(ref.u, abs=1e-9)


@pytest.mark.parametrize("result", [
    QPResult("garbage", 0.0, QPStatus.OPTIMAL, 0, 0.0, 1),
    QPResult(np.zeros(10, dtype=complex), 0.0, QPStatus.OPTIMAL, 0, 0.0, 1),
    QPResult(np.zeros(10), "zero", "optimal", None, "fast", 1.5),
    QPResult(None, 0.0, QPStatus.OPTIMAL, 0, 0.0, 1),
], ids=["str u", "complex u", "str fields", "optimal without u"])
def test_garbage_fields_of_a_qp_result_fall_back(bank, result):
    s = ControllerSettings(kind="plain", du_max=0.3, u_prev=0.2)
    res = Controller(bank, s, qp_fn=lambda step: result).step(None, 1.0)
    assert res.fallback is Fallback.HOLD_LAST and res.status is SolveStatus.FAILED and res.u == 0.2
    assert isinstance(res.objective, float)


def test_a_bad_reference_leaves_the_history_alone(bank):
    # Before the fix the measurement was stored before r_f was checked: after one bad r_f the
    # histories of u and y were misaligned by one sample for the rest of the run.
    s = ControllerSettings(kind="plain", window=4, horizon=4)
    clean, hit = Controller(bank, s), Controller(bank, s)
    plant = bank.models[0]
    x = np.array([0.1, 0.0])
    y = None
    for k in range(12):
        if k == 3:
            with pytest.raises(SettingsError, match="r_f"):
                hit.step(y, np.ones(7))
            with pytest.raises(SettingsError, match="r_f"):
                hit.step(y, "one")
            with pytest.raises(SettingsError, match="r_f"):
                hit.step(y, math.nan)
        a, b = clean.step(y, 1.0), hit.step(y, 1.0)
        assert a.u == b.u and a.mode == b.mode
        np.testing.assert_array_equal(a.identification.vm, b.identification.vm)
        y, x = plant.step(x, a.u)


@pytest.mark.parametrize("y", ["0.5", [1.0, 2.0], 1 + 2j, True, object()])
def test_a_measurement_that_is_no_number_is_a_missing_sample(bank, y):
    ctrl = Controller(bank, ControllerSettings(kind="plain"))
    ctrl.step(None, 1.0)
    res = ctrl.step(y, 1.0)
    assert res.missing and "not a number" in res.message
    assert res.fallback is Fallback.NONE and res.status is SolveStatus.OPTIMAL


def test_numpy_measurements_are_numbers(bank):
    a, b = Controller(bank, ControllerSettings()), Controller(bank, ControllerSettings())
    a.step(None, 1.0)
    b.step(None, 1.0)
    for y in (np.float64(0.3), np.float32(0.25), np.array(0.2), np.array([0.1]), np.int64(0)):
        ra, rb = a.step(y, 1.0), b.step(float(np.asarray(y).reshape(())), 1.0)
        assert not ra.missing and ra.u == rb.u


def test_an_absurd_measurement_is_a_missing_sample_not_a_broken_window(bank):
    # fuzz seed 4159512309: a finite y = -1e300 in the window made the fit (2) overflow, and the
    # plain QP answered "infeasible" for T_b steps (shifted plans only).  Beyond Y_LIMIT a value
    # is now a missing sample.
    s = ControllerSettings(kind="plain")
    res = _closed_loop(Controller(bank, s), bank.models[0], 20, corrupt={4: -1e300, 9: 1e200})
    assert res[5].missing and res[10].missing and "treated as a missing sample" in res[5].message
    assert all(r.status is SolveStatus.OPTIMAL and r.fallback is Fallback.NONE for r in res)
    assert Y_LIMIT >= 1e12
    big = _closed_loop(Controller(bank, s), bank.models[0], 8, corrupt={3: 1e12})
    assert not big[4].missing  # 1e12 is huge, but a number the fit can take


def test_a_solver_writing_into_its_problem_does_not_poison_later_steps(bank):
    # The per-mode matrices (Q_J, ...) are shared by every step and handed to the solvers as they
    # are: a solver that wrote into them corrupted all later steps of that mode.  They are
    # read-only now, so the scribbling raises inside the solver (caught) and nothing leaks.
    def first_call(action):
        calls = {"n": 0}

        def solver(problem, **kwargs):
            calls["n"] += 1
            if calls["n"] == 1:
                action(problem)
            return solve_discrimination(problem, **kwargs)

        return solver

    def scribble(problem):
        problem.Q_J[...] = np.nan

    def fail(problem):  # the same failure without the scribbling: the same draws follow
        raise ValueError("no")

    s = ControllerSettings(kind="discriminating", n_draws=5)
    hit = _closed_loop(Controller(bank, s, solve_fn=first_call(scribble)), bank.models[0], 6)
    clean = _closed_loop(Controller(bank, s, solve_fn=first_call(fail)), bank.models[0], 6)
    assert hit[0].status is SolveStatus.FAILED and hit[0].fallback is Fallback.PLAIN_QP
    for a, b in zip(hit[1:], clean[1:], strict=True):
        assert a.u == b.u and a.status is b.status


def test_a_failing_identification_keeps_the_last_fit(bank, monkeypatch):
    ctrl = Controller(bank, ControllerSettings(kind="discriminating", n_draws=3))
    first = _closed_loop(ctrl, bank.models[0], 3)

    def broken(*args, **kwargs):
        raise FloatingPointError("overflow in the secular equation")

    monkeypatch.setattr(ctrl.identifier, "fit", broken)
    res = ctrl.step(0.2, 1.0)
    assert "identification failed" in res.message
    assert res.identification is first[-1].identification
    assert math.isfinite(res.u) and -2.0 <= res.u <= 2.0


def test_a_failing_tracking_step_falls_back_to_the_shifted_plan(bank, monkeypatch):
    import afdmpc.problems as problems_module  # the step data are built there

    ctrl = Controller(bank, ControllerSettings(kind="plain"))
    previous = ctrl.step(None, 1.0)

    def broken(*args, **kwargs):
        raise ValueError("array must not contain infs or NaNs")

    monkeypatch.setattr(problems_module, "tracking_step", broken)
    res = ctrl.step(0.1, 1.0)
    assert res.status is SolveStatus.FAILED and res.fallback is Fallback.SHIFTED_PLAN
    assert res.u == previous.plan[1] and "step failed" in res.message


def test_infinite_input_bounds_of_the_plain_controller(bank):
    s = ControllerSettings(kind="plain", u_min=-math.inf, u_max=math.inf, du_max=0.5)
    res = _closed_loop(Controller(bank, s), bank.models[0], 10, corrupt={2: 1e12, 3: math.nan})
    u = [0.0] + [r.u for r in res]
    assert all(math.isfinite(v) and _rate_ok(v, w, 0.5) for v, w in zip(u[1:], u[:-1], strict=True))


# ------------------------------------------------------------------------------------------------
# atomic writes
def _leftovers(directory) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


def test_an_interrupted_replace_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "result.json"
    afd_io.write_json(target, {"version": 1})
    before = target.read_bytes()

    def no_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(afd_io.os, "replace", no_replace)
    with pytest.raises(OSError, match="disk full"):
        afd_io.write_json(target, {"version": 2})
    assert target.read_bytes() == before and _leftovers(tmp_path) == []


@pytest.mark.parametrize("interrupt", [OSError("I/O error"), KeyboardInterrupt()])
def test_a_write_interrupted_midway_leaves_the_old_file_and_no_temp(tmp_path, monkeypatch, interrupt):
    target = tmp_path / "table.csv"
    afd_io.write_csv(target, {"a": np.arange(3.0)})
    before = target.read_bytes()
    real_fsync = os.fsync

    def fsync_after_half(fd):  # the bytes are (partly) in the temp file, then the write dies
        raise interrupt

    monkeypatch.setattr(afd_io.os, "fsync", fsync_after_half)
    with pytest.raises(type(interrupt)):
        afd_io.write_csv(target, {"a": np.arange(1000.0), "b": np.ones(1000)})
    monkeypatch.setattr(afd_io.os, "fsync", real_fsync)
    assert target.read_bytes() == before and _leftovers(tmp_path) == []
    afd_io.write_csv(target, {"a": np.arange(2.0)})  # and the next write goes through
    assert target.read_text().splitlines() == ["a", "0.0", "1.0"] and _leftovers(tmp_path) == []


def test_a_failing_data_write_leaves_no_new_file(tmp_path, monkeypatch):
    target = tmp_path / "new.bin"
    real_fdopen = os.fdopen

    class HalfWriter:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()
            return False

        def write(self, data):
            self.fh.write(data[: len(data) // 2])
            raise OSError("no space left on device")

    monkeypatch.setattr(afd_io.os, "fdopen", lambda fd, mode: HalfWriter(real_fdopen(fd, mode)))
    with pytest.raises(OSError, match="no space"):
        afd_io.atomic_write_bytes(target, b"x" * 4096)
    assert not target.exists() and list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------------------
# issue 14, round two: one property test per class of failure
from afdmpc.errors import ProblemError, SolverUnavailableError  # noqa: E402
from afdmpc.settings import MAX_DRAWS, MAX_HORIZON, MAX_WINDOW, RHO_X_MIN  # noqa: E402

_HOSTILE = (st.integers(min_value=-10**500, max_value=10**500) | st.floats(allow_nan=True, allow_infinity=True)
            | st.text(max_size=5) | st.complex_numbers() | st.booleans() | st.none()
            | st.just(np.timedelta64(1, "s")) | st.just(np.datetime64("2020-01-01")) | st.just(object())
            | st.lists(st.floats(), max_size=3) | st.just(np.float32(0.5)) | st.just(np.int8(3)))


@PROPERTY
@given(ys=st.lists(_HOSTILE, min_size=1, max_size=6))
def test_the_step_never_raises_on_a_measurement(bank, ys):
    ctrl = Controller(bank, ControllerSettings(kind="plain", du_max=0.5))
    ctrl.step(None, 1.0)
    u_prev = ctrl.u_prev
    for y in ys:
        res = ctrl.step(y, 1.0)
        assert -2.0 <= res.u <= 2.0 and abs(res.u - u_prev) <= 0.5 + 1e-12
        u_prev = res.u


@PROPERTY
@given(r=st.integers(min_value=10**309, max_value=10**500) | st.text(min_size=1, max_size=5)
       | st.booleans() | st.complex_numbers() | st.just(object()) | st.just(np.timedelta64(1, "s"))
       | st.just(["1.0"] * 10) | st.just([10**400] * 10))
def test_a_reference_that_is_no_real_number_names_r_f(bank, r):
    ctrl = Controller(bank, ControllerSettings(kind="plain"))
    with pytest.raises(SettingsError) as info:
        ctrl.step(None, r)
    assert info.value.field == "r_f"
    assert ctrl.t == 0  # nothing changed


@PROPERTY
@given(name=st.sampled_from(["window", "horizon", "n_draws"]),
       value=st.integers(min_value=MAX_DRAWS + 1, max_value=2**64) | st.just(9223372036854775808))
def test_sizes_beyond_their_limit_are_refused_before_allocating(name, value):
    with pytest.raises(SettingsError) as info:
        ControllerSettings(**{name: value})
    assert info.value.field == name and "limit" in info.value.detail
    assert MAX_WINDOW < 10**6 and MAX_HORIZON <= MAX_WINDOW


@PROPERTY
@given(value=st.sampled_from([np.int64(7), np.int32(7), np.uint16(7), np.float64(7.0)]),
       number=st.sampled_from([np.float32(3.5), np.float64(3.5), np.int16(3), np.float16(3.5)]))
def test_numpy_scalars_are_accepted_for_integer_and_number_settings(value, number):
    s = ControllerSettings(window=value, horizon=value, n_draws=value, rho_x=number, u_max=number)
    assert s.window == 7 and type(s.window) is int and s.rho_x == float(number) and type(s.rho_x) is float


def test_accepted_then_disabled_settings_are_refused_or_honoured(bank):
    # rho_x below the floor used to break the fit on every step; inf for the budget disabled the
    # discriminating controller (every step fell back)
    with pytest.raises(SettingsError) as info:
        ControllerSettings(rho_x=1e-150)
    assert info.value.field == "rho_x"
    assert ControllerSettings(rho_x=RHO_X_MIN).rho_x == RHO_X_MIN
    s = ControllerSettings(kind="discriminating", n_draws=5, time_budget_ms=math.inf)
    assert s.time_budget_ms is None
    res = _closed_loop(Controller(bank, s), bank.models[0], 4)
    assert all(r.fallback is Fallback.NONE for r in res)


def test_a_tiny_budget_gives_a_bounded_admissible_input_with_time_limit(bank):
    s = ControllerSettings(kind="discriminating", n_draws=20, du_max=0.3, time_budget_ms=1e-6)
    plain = _closed_loop(Controller(bank, s.replace(kind="plain", time_budget_ms=None)), bank.models[0], 8)
    hurried = _closed_loop(Controller(bank, s), bank.models[0], 8)
    u_prev = 0.0
    for res, ref in zip(hurried, plain, strict=True):
        assert res.status is SolveStatus.TIME_LIMIT and res.fallback is Fallback.PLAIN_QP
        assert -2.0 <= res.u <= 2.0 and abs(res.u - u_prev) <= 0.3 + 1e-12
        assert res.u == ref.u  # the plain QP's plan: the best admissible plan the step has
        u_prev = res.u


def test_the_whole_step_deadline_reaches_the_solver(bank):
    seen = []

    def solver(problem, *, settings, rng, deadline):
        seen.append(deadline)
        return solve_discrimination(problem, settings, rng, deadline=deadline)

    s = ControllerSettings(kind="discriminating", n_draws=5, time_budget_ms=500.0)
    before = time.perf_counter()
    Controller(bank, s, solve_fn=solver).step(None, 1.0)
    assert len(seen) == 1 and before < seen[0] <= time.perf_counter() + 0.5


def test_the_solve_deadline_keeps_a_learned_reserve_for_the_rest_of_the_step(bank):
    from afdmpc.controller import TAIL_RESERVE_MAX_SHARE, TAIL_RESERVE_SHARE

    seen, late = [], [0.003]

    def solver(problem, *, settings, rng, deadline):
        seen.append(deadline)
        while time.perf_counter() < deadline + late[0]:  # runs past its deadline by `late`
            time.sleep(1e-4)
        return DiscriminationResult(None, math.nan, None, SolveStatus.TIME_LIMIT, "sdr")

    budget = 0.1
    s = ControllerSettings(kind="discriminating", n_draws=5, time_budget_ms=1e3 * budget)
    ctrl = Controller(bank, s, solve_fn=solver)
    starts = []
    for k in range(3):
        starts.append(time.perf_counter())
        res = ctrl.step(None if k == 0 else 0.0, 1.0)
        assert res.status is SolveStatus.TIME_LIMIT and res.fallback is Fallback.PLAIN_QP
    # the first solve keeps the initial share; the later ones keep at least what the step needed
    slack = 5e-4  # the step reads its clock a little after the test does
    assert seen[0] <= starts[0] + budget * (1 - TAIL_RESERVE_SHARE) + slack
    for k in (1, 2):
        assert seen[k] <= starts[k] + budget - late[0] + slack
    late[0] = 3 * budget  # a solve far too late: the reserve is capped
    ctrl.step(0.0, 1.0)
    late[0] = 0.0
    starts.append(time.perf_counter())
    ctrl.step(0.0, 1.0)
    assert seen[-1] >= starts[-1] + budget * (1 - TAIL_RESERVE_MAX_SHARE) - 1e-9


def test_a_budget_free_controller_keeps_no_reserve(bank):
    seen = []

    def solver(problem, *, settings, rng, deadline):
        seen.append(deadline)
        return DiscriminationResult(None, math.nan, None, SolveStatus.TIME_LIMIT, "sdr")

    ctrl = Controller(bank, ControllerSettings(kind="discriminating", n_draws=5), solve_fn=solver)
    ctrl.step(None, 1.0)
    assert seen == [None] and ctrl._reserve_s == 0.0


def test_global_is_refused_without_scip_and_constructs_quickly(bank, monkeypatch):
    import afdmpc.solvers.global_ as global_module

    def no_scip():
        raise SolverUnavailableError("method: 'global' needs SCIP through pyscipopt")

    s = ControllerSettings(kind="discriminating", method="global")
    monkeypatch.setattr(global_module, "_import_scip", no_scip)
    with pytest.raises(SolverUnavailableError) as info:
        Controller(bank, s)
    assert info.value.field == "method"
    monkeypatch.undo()
    pytest.importorskip("pyscipopt")

    def never(*args, **kwargs):
        raise AssertionError("construction must not solve")

    monkeypatch.setattr(global_module, "solve_global", never)
    Controller(bank, s)  # no warm-up steps: SCIP compiles nothing


@pytest.mark.parametrize("bad, field", [
    ({"Q_J": [[0.0 + 1j]], "q_J": [1.0]}, "Q_J"),
    ({"Q_J": [[1.0]], "q_J": [1.0 + 0j * 1j + 2j]}, "q_J"),
    ({"Q_J": [[1.0]], "q_J": [1.0], "Q_c": 1.0}, "Q_c"),
    ({"Q_J": [[1.0]], "q_J": [1.0], "terms": None}, "terms"),
    ({"Q_J": [[1.0]], "q_J": [1.0], "separation": "abc"}, "separation"),
    ({"Q_J": np.eye(2), "q_J": [1.0, 0.0], "terms": [(np.eye(2), np.zeros(2), 0.0), (np.eye(3), np.zeros(3), 0.0)]},
     "terms[1]"),
    ({"Q_J": [[1.0]], "q_J": [10**400]}, "q_J"),
    ({"Q_J": [["a"]], "q_J": [1.0]}, "Q_J"),
])
def test_malformed_problem_data_name_their_field(bad, field):
    with pytest.raises(ProblemError) as info:
        DiscriminationProblem(**bad)
    assert info.value.field == field


def test_an_unbounded_problem_is_unbounded():
    res = solve_discrimination(DiscriminationProblem(Q_J=[[0.0]], q_J=[1.0]))
    assert res.status is SolveStatus.UNBOUNDED and res.u is None


@PROPERTY
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([1e-3, 1.0, 1e4, 1e8]))
def test_a_returned_point_passes_the_librarys_own_check(seed, scale):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 4))
    A = rng.normal(size=(n, n))
    R = rng.normal(size=(n, n)) * scale
    J = int(rng.integers(0, 2 * n + 1))
    problem = DiscriminationProblem(
        Q_J=A @ A.T * scale, q_J=rng.normal(size=n) * scale, terms=[(R + R.T, rng.normal(size=n) * scale, 0.0)],
        Q_c=rng.normal(size=(J, n)), q_c=rng.normal(size=J),
        separation=[(np.eye(n), np.zeros(n), float(rng.normal()))] if rng.random() < 0.5 else ())
    res = solve_discrimination(problem, method="sdr", n_draws=8)
    if res.u is not None:
        assert problem.constraint_violation(res.u) <= 1e-7 and problem.is_feasible(res.u)
    else:
        assert res.status is not SolveStatus.OPTIMAL and res.status is not SolveStatus.SUBOPTIMAL


@PROPERTY
@given(prior=st.text(max_size=3) | st.just([1.0]) | st.just([[0.0, 0.0, 0.0]]) | st.just([math.nan, 0.0])
       | st.just(object()) | st.just([10**400, 0]))
def test_malformed_constructor_arguments_name_their_field(bank, prior):
    with pytest.raises(SettingsError) as info:
        Controller(bank, ControllerSettings(), x_hat_prior=prior)
    assert info.value.field == "x_hat_prior"
    with pytest.raises(SettingsError) as info:
        Controller(list(bank.models), ControllerSettings())
    assert info.value.field == "bank"


def test_a_problem_too_large_for_memory_is_refused_before_allocating(bank):
    from afdmpc.discrimination import MAX_DISCRIMINATION_BYTES, discrimination_bytes

    s = ControllerSettings(kind="discriminating", window=1000, horizon=1000)
    assert discrimination_bytes(1000, 1000, 1) > MAX_DISCRIMINATION_BYTES
    start = time.perf_counter()
    with pytest.raises(SettingsError) as info:
        Controller(bank, s)
    assert info.value.field == "horizon" and "GiB" in info.value.detail
    assert time.perf_counter() - start < 30.0  # refused, not computed
    with pytest.raises(SettingsError) as info:
        ControllerSettings(kind="discriminating", n_draws=MAX_DRAWS, horizon=100)
    assert info.value.field == "n_draws"
    with pytest.raises(SettingsError) as info:
        solve_discrimination(DiscriminationProblem(Q_J=np.eye(100), q_J=np.zeros(100)), n_draws=MAX_DRAWS)
    assert info.value.field == "n_draws"


def test_a_ray_of_unbounded_descent_is_recognised_and_only_then():
    from afdmpc.solvers.discrimination_solver import unbounded_ray

    # J(u) = 2 u_1, with |u_2| <= 1: unbounded along -e_1, bounded below along +e_1 (no descent)
    problem = DiscriminationProblem(Q_J=np.zeros((2, 2)), q_J=[1.0, 0.0], Q_c=[[0.0, 1.0]], q_c=[0.0])
    assert unbounded_ray(problem, np.array([-5.0, 0.5]))
    assert not unbounded_ray(problem, np.array([5.0, 0.5]))
    # a box bounds every ray
    boxed = DiscriminationProblem(Q_J=np.zeros((2, 2)), q_J=[1.0, 0.0], Q_c=np.eye(2), q_c=[0.0, 0.0])
    assert not unbounded_ray(boxed, np.array([-1.0, 0.0]))
    # a separation constraint the ray leaves refutes it: u_1^2 >= 1 holds along -e_1 from -5, not
    # u_2-ish constraints that fail at the start
    sep = DiscriminationProblem(Q_J=np.zeros((2, 2)), q_J=[1.0, 0.0], Q_c=[[0.0, 1.0]], q_c=[0.0],
                                separation=[(np.diag([1.0, 0.0]), np.zeros(2), 0.0)])
    assert unbounded_ray(sep, np.array([-5.0, 0.0]))
    leaving = DiscriminationProblem(Q_J=np.zeros((2, 2)), q_J=[1.0, 0.0], Q_c=[[0.0, 1.0]], q_c=[0.0],
                                    separation=[(-np.diag([1.0, 0.0]), np.zeros(2), 30.0)])
    assert not unbounded_ray(leaving, np.array([-5.0, 0.0]))
    res = solve_discrimination(problem)
    assert res.status is SolveStatus.UNBOUNDED and res.u is None
