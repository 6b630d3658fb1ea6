"""Tests of afdmpc.models: eq. (1) in state space, the lifting (2), ZOH, constructors, banks."""

from __future__ import annotations

import math
import pickle
import warnings

import control
import numpy as np
import pytest
import scipy.signal as signal
from hypothesis import given, settings
from hypothesis import strategies as st

from afdmpc.errors import ModelError
from afdmpc.models import (
    LTIModel,
    Mode,
    ModelBank,
    ModelFamily,
    NumericalWarning,
    from_continuous_ss,
    from_continuous_tf,
    from_control,
    from_discrete_ss,
    from_discrete_tf,
    from_scipy,
    pitch_actuator,
    pitch_actuator_family,
)

TS = 0.01
NORMAL = (0.6, 11.11)
FAULT = (0.45, 5.73)


def random_model(rng: np.random.Generator, n: int, disturbance: bool = True, name: str = "rand") -> LTIModel:
    """A random stable model with a dynamic disturbance channel (E != 0, D_d != 1)."""
    A = rng.standard_normal((n, n))
    A *= 0.9 / max(1e-12, np.max(np.abs(np.linalg.eigvals(A))))
    E = rng.standard_normal(n) if disturbance else np.zeros(n)
    D_d = rng.uniform(0.5, 2.0) * rng.choice([-1.0, 1.0]) if disturbance else 1.0
    return LTIModel(A, rng.standard_normal(n), rng.standard_normal(n), float(rng.standard_normal()),
                    E, D_d, TS, name=name)


# ---------------------------------------------------------------------- construction and validation
def test_pitch_actuator_matches_spec_realisation():
    zeta, omega = NORMAL
    model = pitch_actuator(zeta, omega, TS)
    Ac = np.array([[0.0, 1.0], [-omega**2, -2 * zeta * omega]])
    Bc = np.array([[0.0], [omega**2]])
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((Ac, Bc, np.array([[1.0, 0.0]]), np.zeros((1, 1))), TS, "zoh")
    np.testing.assert_allclose(model.A, Ad, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.B, Bd.ravel(), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(model.C, [1.0, 0.0])
    assert model.D == 0.0 and model.D_d == 1.0 and not np.any(model.E)
    assert model.disturbance_is_identity and model.theta == NORMAL and model.Ts == TS
    assert model.n_states == 2


def test_zoh_keeps_the_step_response_at_the_samples():
    # The analytic step response of omega^2 / (s^2 + 2 zeta omega s + omega^2), underdamped.
    for zeta, omega in (NORMAL, FAULT):
        model = pitch_actuator(zeta, omega, TS)
        y, _ = model.simulate(np.ones(100))
        t = TS * np.arange(100)
        omega_d = omega * math.sqrt(1 - zeta**2)
        exact = 1 - np.exp(-zeta * omega * t) / math.sqrt(1 - zeta**2) * np.sin(omega_d * t + math.acos(zeta))
        np.testing.assert_allclose(y, exact, rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_zoh_matches_python_control_and_scipy(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 5))
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, 1))
    C = rng.standard_normal((1, n))
    D = rng.standard_normal((1, 1))
    Ts = float(rng.uniform(0.01, 0.5))
    model = from_continuous_ss(A, B, C, D, Ts)
    reference = control.c2d(control.ss(A, B, C, D), Ts, method="zoh")
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), Ts, method="zoh")
    references = ((reference.A, reference.B, reference.C, reference.D), (Ad, Bd, Cd, Dd))
    for A_ref, B_ref, C_ref, D_ref in references:
        np.testing.assert_allclose(model.A, A_ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(model.B, np.ravel(B_ref), rtol=0, atol=1e-10)
        np.testing.assert_allclose(model.C, np.ravel(C_ref), rtol=0, atol=1e-10)
        assert abs(model.D - float(np.ravel(D_ref)[0])) <= 1e-10


def test_arrays_are_readonly_copies():
    A = np.array([[0.5]])
    model = LTIModel(A, [1.0], [1.0], 0.0, [0.0], 1.0, TS)
    A[0, 0] = 0.9
    assert model.A[0, 0] == 0.5
    for name in ("A", "B", "C", "E"):
        with pytest.raises(ValueError):
            getattr(model, name)[0] = 1.0
    with pytest.raises(AttributeError):
        model.D = 1.0  # frozen


def test_column_and_row_vectors_are_accepted():
    model = LTIModel(np.eye(2) * 0.5, [[1.0], [2.0]], [[1.0, 0.0]], np.array([[0.0]]), [[0.0], [0.0]],
                     1.0, TS)
    assert model.B.shape == (2,) and model.C.shape == (2,) and model.E.shape == (2,)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"A": [[np.nan]]}, "A"),
        ({"A": [[1.0, 0.0]]}, "A"),
        ({"A": np.zeros((0, 0)), "B": [], "C": [], "E": []}, "A"),
        ({"B": [1.0, 2.0]}, "B"),
        ({"B": [np.inf]}, "B"),
        ({"C": [[1.0], [2.0]]}, "C"),
        ({"E": [1.0, 0.0]}, "E"),
        ({"D": np.nan}, "D"),
        ({"D": [1.0, 2.0]}, "D"),
        ({"D_d": 0.0}, "D_d"),
        ({"D_d": np.inf}, "D_d"),
        ({"Ts": 0.0}, "Ts"),
        ({"Ts": -0.1}, "Ts"),
        ({"Ts": np.nan}, "Ts"),
        ({"theta": (1.0, np.nan)}, "theta"),
    ],
)
def test_construction_errors_name_the_field(kwargs, field):
    arguments = {"A": [[0.5]], "B": [1.0], "C": [1.0], "D": 0.0, "E": [0.0], "D_d": 1.0, "Ts": TS}
    arguments.update(kwargs)
    with pytest.raises(ModelError) as info:
        LTIModel(**arguments)
    assert str(info.value).startswith(f"{field}:")


def test_zero_disturbance_feedthrough_says_h_not_invertible():
    with pytest.raises(ModelError, match="H is not invertible"):
        LTIModel([[0.5]], [1.0], [1.0], 0.0, [0.0], 0.0, TS)


def test_pitch_actuator_rejects_bad_parameters():
    with pytest.raises(ModelError, match="^omega:"):
        pitch_actuator(0.5, 0.0, TS)
    with pytest.raises(ModelError, match="^zeta:"):
        pitch_actuator(np.nan, 1.0, TS)
    with pytest.raises(ModelError, match="^Ts:"):
        pitch_actuator(0.5, 1.0, 0.0)


# ---------------------------------------------------------------------- lifting, eq. (2)
def test_lift_entries_are_the_markov_parameters():
    rng = np.random.default_rng(3)
    model = random_model(rng, 3)
    lifted = model.lift(5)
    A, B, C, E = model.A, model.B, model.C, model.E
    for i in range(5):
        np.testing.assert_allclose(lifted.F[i], C @ np.linalg.matrix_power(A, i), rtol=1e-14, atol=1e-15)
        for j in range(5):
            if j > i:
                expected_g = expected_h = 0.0
            elif j == i:
                expected_g, expected_h = model.D, model.D_d
            else:
                power = np.linalg.matrix_power(A, i - j - 1)
                expected_g, expected_h = C @ power @ B, C @ power @ E
            assert lifted.G[i, j] == pytest.approx(expected_g, rel=1e-13, abs=1e-15)
            assert lifted.H[i, j] == pytest.approx(expected_h, rel=1e-13, abs=1e-15)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 5), L=st.integers(1, 15))
def test_lift_matches_direct_simulation(seed, n, L):
    rng = np.random.default_rng(seed)
    model = random_model(rng, n)
    x0, u, d = rng.standard_normal(n), rng.standard_normal(L), rng.standard_normal(L)
    y, _ = model.simulate(u, x0, d)
    lifted = model.lift(L)
    np.testing.assert_allclose(lifted.F @ x0 + lifted.G @ u + lifted.H @ d, y, rtol=1e-11, atol=1e-11)
    assert np.allclose(np.triu(lifted.H, 1), 0) and np.all(np.diag(lifted.H) == model.D_d)


def test_lift_cache_and_empty_window():
    model = pitch_actuator(*NORMAL, TS)
    assert model.lift(10) is model.lift(10)
    empty = model.lift(0)
    assert empty.F.shape == (0, 2) and empty.G.shape == (0, 0) and empty.H.shape == (0, 0)
    with pytest.raises(ModelError, match="^L:"):
        model.lift(-1)
    with pytest.raises(ModelError, match="^L:"):
        model.lift(2.5)


def test_simulate_and_step_agree():
    rng = np.random.default_rng(4)
    model = random_model(rng, 3)
    x0, u, d = rng.standard_normal(3), rng.standard_normal(7), rng.standard_normal(7)
    y, x_final = model.simulate(u, x0, d)
    x = x0
    for k in range(7):
        y_k, x = model.step(x, u[k], d[k])
        assert y_k == pytest.approx(y[k], rel=1e-14, abs=1e-14)
    np.testing.assert_allclose(x, x_final, rtol=1e-14, atol=1e-14)
    with pytest.raises(ModelError, match="^x0:"):
        model.simulate(u, np.zeros(2))
    with pytest.raises(ModelError, match="^d:"):
        model.simulate(u, x0, np.zeros(3))


def test_unstable_model_warns_about_conditioning():
    unstable = LTIModel([[2.0]], [1.0], [1.0], 0.0, [0.0], 1.0, TS, name="unstable")
    with pytest.warns(NumericalWarning, match="unstable"):
        unstable.lift(40)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        unstable.lift(10)  # 2^10: harmless
        pitch_actuator(*NORMAL, TS).lift(200)


def test_nonminimum_phase_disturbance_warns_about_conditioning():
    # H(z) = (z - 3) / z: its inverse is unstable and cond(H_L) grows like 3^L.
    model = from_discrete_tf([1.0], [1.0, -0.5], TS, num_h=[1.0, -3.0], den_h=[1.0, 0.0])
    with pytest.warns(NumericalWarning, match="ill-conditioned"):
        model.lift(40)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.lift(8)


def test_models_pickle():
    model = pitch_actuator(*NORMAL, TS)
    model.lift(5)
    clone = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(clone.A, model.A)
    np.testing.assert_array_equal(clone.lift(5).G, model.lift(5).G)
    family = pitch_actuator_family(TS)
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(family))(NORMAL).A, model.A)


# ---------------------------------------------------------------------- constructors
def impulse_responses(model: LTIModel, L: int = 25) -> tuple[np.ndarray, np.ndarray]:
    return model.markov(L)


def test_every_constructor_gives_the_same_input_output_behaviour():
    zeta, omega = NORMAL
    num, den = [omega**2], [1.0, 2 * zeta * omega, omega**2]
    reference, _ = impulse_responses(pitch_actuator(zeta, omega, TS))
    tf_c = control.tf(num, den)
    discrete_num, discrete_den, _ = signal.cont2discrete((num, den), TS, "zoh")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", signal.BadCoefficients)  # cont2discrete's 0 leading coefficient
        scipy_dlti = signal.dlti(np.ravel(discrete_num), discrete_den, dt=TS)
    candidates = {
        "control tf continuous": from_control(tf_c, Ts=TS),
        "control ss continuous": from_control(control.ss(tf_c), Ts=TS),
        "control tf discrete": from_control(control.c2d(tf_c, TS)),
        "control ss discrete": from_control(control.c2d(control.ss(tf_c), TS), Ts=TS),
        "scipy lti tf": from_scipy(signal.lti(num, den), Ts=TS),
        "scipy lti ss": from_scipy(signal.lti(num, den).to_ss(), Ts=TS),
        "scipy lti zpk": from_scipy(signal.lti(num, den).to_zpk(), Ts=TS),
        "scipy dlti tf": from_scipy(scipy_dlti),
        "scipy dlti ss": from_scipy(scipy_dlti.to_ss()),
        "scipy dlti zpk": from_scipy(scipy_dlti.to_zpk(), Ts=TS),
        "continuous tf": from_continuous_tf(num, den, TS),
        "discrete tf": from_discrete_tf(np.ravel(discrete_num), discrete_den, TS),
    }
    for label, model in candidates.items():
        g, h = impulse_responses(model)
        np.testing.assert_allclose(g, reference, rtol=0, atol=1e-12, err_msg=label)
        assert h[0] == 1.0 and not np.any(h[1:]), label
        assert model.Ts == TS, label


def test_discrete_tf_with_disturbance_model():
    num_g, den_g = [0.5, 0.2], [1.0, -1.1, 0.3]
    num_h, den_h = [2.0, -0.4, 0.1], [1.0, 0.2, -0.15]
    model = from_discrete_tf(num_g, den_g, 0.1, num_h=num_h, den_h=den_h)
    assert model.n_states == 4 and model.D_d == 2.0 and model.D == 0.0
    impulse = np.zeros(30)
    impulse[0] = 1.0

    def filtered(num, den):  # num/den in descending powers of z: pad num to den's length for lfilter
        return signal.lfilter(np.concatenate([np.zeros(len(den) - len(num)), num]), den, impulse)

    g, h = model.markov(30)
    np.testing.assert_allclose(g, filtered(num_g, den_g), rtol=0, atol=1e-12)
    np.testing.assert_allclose(h, filtered(num_h, den_h), rtol=0, atol=1e-12)
    # The two channels of the stacked state act independently.
    rng = np.random.default_rng(5)
    u, d = rng.standard_normal(30), rng.standard_normal(30)
    y, _ = model.simulate(u, d=d)
    np.testing.assert_allclose(y, np.convolve(g, u)[:30] + np.convolve(h, d)[:30], rtol=1e-11, atol=1e-11)


def test_static_gains_get_one_dummy_state():
    model = from_discrete_tf([2.0], [1.0], TS, num_h=[3.0], den_h=[1.0])
    assert model.n_states == 1 and model.D == 2.0 and model.D_d == 3.0
    assert from_control(control.tf(2.0, 1.0), Ts=TS).D == 2.0
    g, h = from_continuous_tf([1.0, 0.0], [1.0, 1.0], TS).markov(2)  # s / (s + 1): D = 1
    assert g[0] == pytest.approx(1.0)


def test_transfer_function_errors():
    with pytest.raises(ModelError, match="^num:.*improper"):
        from_continuous_tf([1.0, 0.0, 0.0], [1.0, 1.0], TS)
    with pytest.raises(ModelError, match="^num_g:.*improper"):
        from_discrete_tf([1.0, 0.0], [1.0], TS)
    with pytest.raises(ModelError, match="^num_h:.*H is not invertible"):
        from_discrete_tf([1.0], [1.0, -0.5], TS, num_h=[1.0], den_h=[1.0, -0.2])
    with pytest.raises(ModelError, match="^num_h:.*improper"):
        from_discrete_tf([1.0], [1.0, -0.5], TS, num_h=[1.0, 0.0, 1.0], den_h=[1.0, -0.2])
    with pytest.raises(ModelError, match="^den_h:"):
        from_discrete_tf([1.0], [1.0, -0.5], TS, num_h=[1.0])
    with pytest.raises(ModelError, match="^den:"):
        from_continuous_tf([1.0], [0.0], TS)
    with pytest.raises(ModelError, match="^num_g:"):
        from_discrete_tf([[1.0, 2.0], [3.0, 4.0]], [1.0, 0.5, 0.1], TS)


def test_system_conversion_errors():
    tf_c = control.tf([1.0], [1.0, 1.0])
    with pytest.raises(ModelError, match="^Ts:"):
        from_control(tf_c)
    with pytest.raises(ModelError, match="^Ts:.*does not match"):
        from_control(control.c2d(tf_c, 0.1), Ts=0.2)
    with pytest.raises(ModelError, match="^Ts:"):
        from_control(control.tf([1.0], [1.0, 0.5], True))  # discrete, unspecified dt
    assert from_control(control.tf([1.0], [1.0, 0.5], True), Ts=0.3).Ts == 0.3
    mimo = from_control(control.ss(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2))), Ts=TS)
    assert (mimo.n_inputs, mimo.n_outputs) == (2, 2)  # MIMO systems are accepted (issue 13)
    with pytest.raises(ModelError, match="^sys:"):
        from_control("not a system", Ts=TS)
    with pytest.raises(ModelError, match="^Ts:"):
        from_scipy(signal.lti([1.0], [1.0, 1.0]))
    with pytest.raises(ModelError, match="^Ts:.*does not match"):
        from_scipy(signal.dlti([1.0], [1.0, 0.5], dt=0.1), Ts=0.2)
    mimo = from_scipy(signal.StateSpace(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2))), Ts=TS)
    assert (mimo.n_inputs, mimo.n_outputs) == (2, 2)
    simo = from_scipy(signal.lti([[1.0], [2.0]], [1.0, 1.0]), Ts=TS)
    assert (simo.n_inputs, simo.n_outputs) == (1, 2)
    with pytest.raises(ModelError, match="^sys:"):
        from_scipy(tf_c, Ts=TS)


def test_from_discrete_ss_with_disturbance():
    model = from_discrete_ss([[0.5, 0.1], [0.0, 0.3]], [[1.0], [0.0]], [[1.0, 1.0]], [[0.2]], 0.1,
                             E=[0.0, 1.0], D_d=-2.0, name="ss")
    assert model.name == "ss" and model.D == 0.2 and model.D_d == -2.0 and not model.disturbance_is_static
    assert model.with_name("other").name == "other"


# ---------------------------------------------------------------------- families, modes, banks
def test_family_builds_models_with_their_parameter():
    family = pitch_actuator_family(TS)
    model = family(np.array(FAULT))
    assert model.theta == FAULT and family.parameter_names == ("zeta", "omega")
    np.testing.assert_array_equal(model.A, pitch_actuator(*FAULT, TS).A)
    with pytest.raises(ModelError, match="^theta:"):
        family([0.5])
    with pytest.raises(ModelError, match="^theta:"):
        family([0.5, np.nan])
    with pytest.raises(ModelError, match="^builder:"):
        ModelFamily(lambda theta: "not a model", ("a",))([1.0])
    with pytest.raises(ModelError, match="^parameter_names:"):
        ModelFamily(pitch_actuator, ())


def test_family_model_is_the_checked_constructors_field_by_field():
    # the pitch family builds its models without the constructor's checks: the same model
    family = pitch_actuator_family(TS, name="pitch")
    for theta in (FAULT, NORMAL, (1.7, 30.0), (0.05, 2.0)):
        fast = family(np.array(theta))
        point = family.builder.point(np.array(theta))
        checked = LTIModel(point.A, point.B, point.C, point.D, point.E, point.D_d, TS, name="pitch",
                           theta=tuple(theta), coordinates=fast.coordinates)
        for name in ("A", "B", "C", "E"):
            a, b = getattr(fast, name), getattr(checked, name)
            assert a.shape == b.shape and a.dtype == b.dtype and not a.flags.writeable
            np.testing.assert_array_equal(a, b)
        for a, b in zip(fast.matrices, checked.matrices, strict=True):
            assert a.shape == b.shape and not a.flags.writeable
            np.testing.assert_array_equal(a, b)
        for name in ("D", "D_d", "Ts", "name", "theta", "coordinates"):
            assert getattr(fast, name) == getattr(checked, name)
            assert type(getattr(fast, name)) is type(getattr(checked, name))
        assert fast.matrices.A is fast.A and fast.is_siso and fast.disturbance_is_identity
        lifted, reference = fast.lift(6), checked.lift(6)
        np.testing.assert_array_equal(lifted.F, reference.F)
        np.testing.assert_array_equal(lifted.G, reference.G)


def test_mode_validation():
    family = pitch_actuator_family(TS)
    vicinity = Mode.vicinity("normal", family, NORMAL, 1.0)
    assert vicinity.is_vicinity and vicinity.theta == NORMAL and vicinity.model.name == "normal"
    finite = Mode("fault", pitch_actuator(*FAULT, TS))
    assert not finite.is_vicinity and finite.theta == FAULT and finite.radius == 0.0
    with pytest.raises(ModelError, match="^radius:"):
        Mode.vicinity("normal", family, NORMAL, -0.1)
    with pytest.raises(ModelError, match="^radius:"):
        Mode("normal", pitch_actuator(*NORMAL, TS), family=family, radius=np.nan)
    with pytest.raises(ModelError, match="^theta:"):
        Mode("normal", pitch_actuator(*NORMAL, TS), family=family, theta=(0.6, 11.0, 1.0), radius=1.0)
    with pytest.raises(ModelError, match="^family:"):
        Mode("normal", pitch_actuator(*NORMAL, TS), radius=1.0)
    with pytest.raises(ModelError, match="^model:"):
        Mode("normal", "model")
    with pytest.raises(ModelError, match="^name:"):
        Mode("", pitch_actuator(*NORMAL, TS))


def test_bank_validation():
    normal = pitch_actuator(*NORMAL, TS, name="normal")
    fault = pitch_actuator(*FAULT, TS, name="fault")
    bank = ModelBank.from_models([normal, fault])
    assert bank.names == ("normal", "fault") and bank.N == 2 and len(bank) == 2 and bank.Ts == TS
    assert bank.models == (normal, fault) and bank.index("fault") == 1 and bank[1].model is fault
    with pytest.raises(ModelError, match="^name:"):
        bank.index("missing")
    with pytest.raises(ModelError) as info:
        ModelBank.from_models([normal, pitch_actuator(*FAULT, 0.02, name="slow")])
    message = str(info.value)
    assert message.startswith("modes:") and "'slow'" in message and "0.02" in message and "0.01" in message
    with pytest.raises(ModelError, match="^modes:.*duplicate"):
        ModelBank.from_models([normal, normal])
    with pytest.raises(ModelError, match="^modes:"):
        ModelBank(())
    with pytest.raises(ModelError, match=r"^modes\[1\]:"):
        ModelBank((Mode("normal", normal), normal))
    with pytest.raises(ModelError, match=r"^models\[0\]:"):
        ModelBank.from_models(["normal"])


# ---------------------------------------------------------------------- hostile data: errors naming their argument
@pytest.mark.parametrize("build, field", [
    (lambda: from_discrete_ss([[0.5j]], [1.0], [1.0], 0.0, TS), "A"),
    (lambda: from_discrete_ss([[0.5]], [1.0 + 1e-3j], [1.0], 0.0, TS), "B"),
    (lambda: from_discrete_tf([1.0], np.array([1.0, -0.5], dtype=complex), TS), "den_g"),
    (lambda: pitch_actuator(0.6, 11.11, 0.01 + 0j), "Ts"),
    (lambda: LTIModel(np.eye(1), [1.0], [1.0], 0.0, [0.0], 1.0, TS, theta=(1j,)), "theta"),
    (lambda: pitch_actuator(0.6, 11.11, TS).simulate([1.0, 2j]), "u"),
    (lambda: pitch_actuator(0.6, 11.11, TS).step([0.0, 0.0], 1j), "u"),
    (lambda: pitch_actuator_family(TS)([0.6 + 1j, 11.0]), "theta"),
])
def test_complex_data_is_refused_not_cast(build, field):
    with pytest.raises(ModelError) as info:
        build()
    assert info.value.field == field
    assert "complex" in info.value.detail


@pytest.mark.parametrize("build, field", [
    (lambda: ModelBank.from_models(None), "models"),
    (lambda: ModelBank.from_models(3), "models"),
    (lambda: ModelBank.from_models({"a": 1}), "models"),
    (lambda: ModelBank.from_models([None]), "models[0]"),
    (lambda: ModelBank("ab"), "modes"),
    (lambda: ModelBank(None), "modes[0]"),
    (lambda: Mode.vicinity("m", pitch_actuator_family(TS), "ab", 0.1), "theta"),
    (lambda: Mode.vicinity("m", None, (0.6, 11.0), 0.1), "family"),
    (lambda: Mode("m", pitch_actuator(0.6, 11.11, TS), theta="ab"), "theta"),
    (lambda: pitch_actuator(0.6, 11.11, TS).simulate("abc"), "u"),
    (lambda: pitch_actuator(0.6, 11.11, TS).simulate([1.0], x0="ab"), "x0"),
    (lambda: pitch_actuator(0.6, 11.11, TS).step("ab", 1.0), "x"),
    (lambda: from_discrete_ss([[10**400]], [1.0], [1.0], 0.0, TS), "A"),
    (lambda: pitch_actuator(0.5, 2e154, TS), "omega"),
    (lambda: pitch_actuator(-1e6, 1e6, TS), "A"),
    (lambda: from_discrete_tf([0.0, 1.0], [1.0, 0.5], TS, num_h=[1.0, 1.0], den_h=[1e-300, 1.0]), "den_h"),
])
def test_bad_arguments_give_a_model_error_naming_the_argument(build, field):
    with pytest.raises(ModelError) as info:
        build()
    assert info.value.field == field, str(info.value)


def test_a_single_model_is_a_bank_of_one():
    bank = ModelBank.from_models(pitch_actuator(0.6, 11.11, TS, name="only"))
    assert bank.names == ("only",)


@settings(max_examples=300, deadline=None)
@given(st.floats(0.01, 2.0), st.floats(0.1, 300.0), st.floats(1e-4, 0.2), st.integers(0, 2**32 - 1))
def test_the_family_exponential_is_scipys_bit_for_bit(zeta, omega, Ts, seed):
    """The pitch family's exponential skips SciPy's wrapper, not its kernels: the augmented 3 x 3
    matrix (with and without squarings) and a 9 x 9 block matrix of the derivative path."""
    import scipy.linalg

    from afdmpc.models import _EXPM_KERNELS, _generic_expm

    assert _EXPM_KERNELS is not None  # this SciPy has the kernels (else expm itself runs)
    X = np.zeros((3, 3))
    X[0, 1], X[1, 0], X[1, 1], X[1, 2] = Ts, -omega**2 * Ts, -2.0 * zeta * omega * Ts, omega**2 * Ts
    assert np.array_equal(_generic_expm(X), scipy.linalg.expm(X))
    block = np.kron(np.eye(3), X)
    block[:3, 3:] = np.random.default_rng(seed).standard_normal((3, 6)) * omega * Ts
    assert np.array_equal(_generic_expm(block), scipy.linalg.expm(block))
    triangular = np.triu(X) + np.eye(3)  # not the generic case: SciPy's own path
    assert np.array_equal(_generic_expm(triangular), scipy.linalg.expm(triangular))
