"""Closed-loop runs of the paper's example (Section 5): what the text says of Figs. 3-6."""

from pathlib import Path

import numpy as np
import pytest

from afdmpc.report import key_figures
from afdmpc.scenario import load_scenario
from afdmpc.simulation import noise_streams, simulate

GOLDEN = Path(__file__).parent / "data" / "pitch_fault_plain.csv"


@pytest.fixture(scope="module")
def runs():
    out = {}
    for name in ("pitch-fault", "pitch-fault-mismatch"):
        sc = load_scenario(name)
        for kind in ("plain", "discriminating"):
            out[name, kind] = simulate(sc, sc.controller.replace(kind=kind))
    return out


def _separation(traj, since=0.25):
    sel = traj.t >= since - 1e-12
    return float(np.median(np.abs(traj.vm[sel, 0] - traj.vm[sel, 1])))


def _separation_between(traj, t0, t1):
    """Median |V_M(normal) - V_M(pressure_drop)| over t0 <= t < t1."""
    sel = (traj.t >= t0 - 1e-12) & (traj.t < t1 - 1e-12)
    return float(np.median(np.abs(traj.vm[sel, 0] - traj.vm[sel, 1])))


def _declared_share(traj, name, t0, t1):
    sel = (traj.t >= t0 - 1e-12) & (traj.t < t1 - 1e-12)
    return float(np.mean(traj.declared_name[sel] == name))


def _share(traj, name, t0, t1):
    sel = (traj.t >= t0 - 1e-12) & (traj.t < t1 - 1e-12)
    return float(np.mean(traj.mode_name[sel] == name))


@pytest.mark.parametrize("scenario", ["pitch-fault", "pitch-fault-mismatch"])
def test_plain_mpc_as_in_figs_3_and_5(runs, scenario):
    """Fig. 3/5: the output reaches 1 quickly, |u| <= 2, and the two V_M stay close after 0.25 s."""
    traj = runs[scenario, "plain"]
    f = key_figures(traj)
    assert f["time_to_reach_reference_5pct_s"] <= 0.2
    assert np.all(np.abs(traj.y_true[30:] - 1.0) < 0.1)
    assert np.all(traj.u >= -2.0) and np.all(traj.u <= 2.0)
    assert _separation(traj) < 1e-3
    # after the fault too, not only pooled over the run
    assert _separation_between(traj, 0.6, 1.0) < 1e-3
    assert _declared_share(traj, "normal", 0.1, 0.5) == 1.0


def test_plain_mpc_after_the_fault_declares_as_the_fits_allow(runs):
    """Noiseless, the plant in the bank: even the plain MPC's tiny separation declares the fault;
    with the plant outside the bank (Fig. 5) it never does: the fits do not tell the modes apart."""
    assert _declared_share(runs["pitch-fault", "plain"], "pressure_drop", 0.6, 1.0) == 1.0
    assert _declared_share(runs["pitch-fault-mismatch", "plain"], "pressure_drop", 0.5, 1.0) == 0.0


@pytest.mark.parametrize("scenario", ["pitch-fault", "pitch-fault-mismatch"])
def test_discriminating_mpc_as_in_figs_4_and_6(runs, scenario):
    """Fig. 4/6 and issue 3: the mode is clear before 0.5 s and after 0.6 s, the V_M stay apart."""
    traj = runs[scenario, "discriminating"]
    assert _share(traj, "normal", 0.1, 0.5) >= 0.95
    assert _share(traj, "pressure_drop", 0.6, 1.0) >= 0.95
    assert _separation(traj) >= 10 * _separation(runs[scenario, "plain"])
    plain = runs[scenario, "plain"]
    # separated before the fault and after it, each phase on its own
    assert _separation_between(traj, 0.25, 0.5) >= 5 * _separation_between(plain, 0.25, 0.5)
    assert _separation_between(traj, 0.6, 1.0) >= 10 * _separation_between(plain, 0.6, 1.0)
    assert _separation_between(traj, 0.6, 1.0) >= 0.02
    # the diagnosis declares the true mode in each phase
    assert _declared_share(traj, "normal", 0.1, 0.5) == 1.0
    assert _declared_share(traj, "pressure_drop", 0.6, 1.0) == 1.0
    assert np.all(traj.u >= -2.0) and np.all(traj.u <= 2.0)
    ok = np.isfinite(traj.lower_bound) & np.isfinite(traj.objective)
    assert ok.mean() > 0.9
    assert np.all(traj.lower_bound[ok] <= traj.objective[ok] + 1e-7 * (1 + np.abs(traj.objective[ok])))
    # robust tracking at some cost: the output still ends near the reference
    assert abs(np.mean(traj.y_true[-20:]) - 1.0) < 0.2


def test_plain_run_is_deterministic(runs):
    sc = load_scenario("pitch-fault")
    again = simulate(sc, sc.controller.replace(kind="plain"))
    ref = runs["pitch-fault", "plain"]
    for a, b in ((again.u, ref.u), (again.y, ref.y), (again.vm, ref.vm), (again.mode, ref.mode)):
        assert np.array_equal(a, b)


def test_plain_run_matches_the_stored_trajectory(runs):
    """The same on every machine: the inputs and outputs match a stored run to 1e-8."""
    stored = np.genfromtxt(GOLDEN, delimiter=",", names=True)
    traj = runs["pitch-fault", "plain"]
    assert np.allclose(traj.u, stored["u"], rtol=0, atol=1e-8)
    assert np.allclose(traj.y, stored["y"], rtol=0, atol=1e-8)


def test_discriminating_run_is_reproducible_with_its_seed(runs):
    sc = load_scenario("pitch-fault")
    again = simulate(sc, sc.controller.replace(kind="discriminating"), steps=40)
    assert np.array_equal(again.u, runs["pitch-fault", "discriminating"].u[:40])


def test_noise_is_seeded_and_shared_across_controllers():
    a = noise_streams(3, 50, 0.01, 0.002)
    b = noise_streams(3, 50, 0.01, 0.002)
    c = noise_streams(4, 50, 0.01, 0.002)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    sc = load_scenario("pitch-fault")
    plain = simulate(sc, sc.controller, noise_sigma=0.01, seed=3, steps=30)
    disc = simulate(sc, sc.controller.replace(kind="discriminating", n_draws=5), noise_sigma=0.01,
                    seed=3, steps=30)
    # the same noise draws: measured minus true output is identical
    assert np.allclose(plain.y - plain.y_true, disc.y - disc.y_true, atol=1e-14)


def test_missing_samples_are_recorded_and_survived():
    sc = load_scenario("pitch-fault")
    traj = simulate(sc, sc.controller, steps=40, missing=[10, 11, 25])
    assert np.isnan(traj.y[[10, 11, 25]]).all()
    assert traj.extra["missing"][11:13].any()
    assert np.all(np.isfinite(traj.u))


# ---------------------------------------------------------------------------- plant switches keep the state
def _tf_bank_scenario(steps=70):
    from afdmpc.models import ModelBank, from_continuous_tf
    from afdmpc.scenario import PlantPhase, Reference, Scenario

    Ts = 0.01
    a = from_continuous_tf([60.0], [1.0, 12.0, 47.0, 60.0], Ts, name="a")  # poles -3, -4, -5
    b = from_continuous_tf([24.0], [1.0, 9.0, 26.0, 24.0], Ts, name="b")  # poles -2, -3, -4
    bank = ModelBank.from_models([a, b])
    return Scenario("tf", "", bank, (PlantPhase(0.0, a, "a"), PlantPhase(0.5, b, "b")), np.zeros(3),
                    Reference(value=1.0), steps=steps)


def test_a_transfer_function_bank_switch_is_continuous_in_y():
    from afdmpc.models import carry_state

    scenario = _tf_bank_scenario()
    traj = simulate(scenario)
    old, new = scenario.plant[0].model, scenario.plant[1].model
    k = 50
    # the old model's state at the switch, from the inputs the plant received
    _, x_old = old.simulate(traj.u[:k], scenario.x0)
    x_new = carry_state(old, new, x_old)
    # the next samples equal the old model's zero-input prediction (output and its derivatives)
    np.testing.assert_allclose(new.lift(3).F @ x_new, old.lift(3).F @ x_old, rtol=0, atol=1e-12)
    # and the plant's output at the switch is the old model's (D = 0): no jump
    assert traj.y_true[k] == pytest.approx(float(old.C @ x_old), abs=1e-12)
    steps_ = np.abs(np.diff(traj.y_true[40:60]))
    assert steps_.max() < 0.05  # was 0.59 -> 0.24 in one sample before the mapping
    # the rest of the run is the new model driven from the mapped state
    y_new, _ = new.simulate(traj.u[k:], x_new)
    np.testing.assert_allclose(traj.y_true[k:], y_new, rtol=0, atol=1e-12)


def test_carry_state_between_realisations_orders_and_labels():
    from afdmpc.models import carry_state, from_continuous_ss, from_discrete_ss, from_discrete_tf, pitch_actuator

    Ts = 0.01
    rng = np.random.default_rng(3)
    # the same system in two coordinates: the mapping is the change of coordinates
    A = np.array([[0.9, 0.2], [-0.1, 0.7]])
    B, C = np.array([0.0, 1.0]), np.array([1.0, 0.5])
    T = np.array([[2.0, 1.0], [0.5, -1.0]])
    Ti = np.linalg.inv(T)
    m1 = from_discrete_ss(A, B, C, 0.0, Ts)
    m2 = from_discrete_ss(T @ A @ Ti, T @ B, C @ Ti, 0.0, Ts)
    x = rng.standard_normal(2)
    np.testing.assert_allclose(carry_state(m1, m2, x), T @ x, atol=1e-12)
    # a lower order: least squares on max(n_old, n_new) samples
    low = from_discrete_tf([0.0, 0.3], [1.0, -0.7], Ts)
    x3 = carry_state(m1, low, x)
    O_old, O_new = m1.lift(2).F, low.lift(2).F
    expected, *_ = np.linalg.lstsq(O_new, O_old @ x, rcond=None)
    np.testing.assert_allclose(x3, expected, atol=1e-14)
    # a higher order: exact on n_new samples
    high = from_discrete_tf([0.0, 0.0, 0.1, 0.05], [1.0, -1.5, 0.7, -0.1], Ts)
    x4 = carry_state(low, high, np.array([0.4]))
    np.testing.assert_allclose(high.lift(3).F @ x4, low.lift(3).F @ np.array([0.4]), atol=1e-12)
    # unobservable new model: the unobservable part starts at 0 (minimum norm), the output continues
    unobs = from_discrete_ss(np.diag([0.9, 0.5]), [1.0, 1.0], [1.0, 0.0], 0.0, Ts)
    x5 = carry_state(m1, unobs, x)
    assert x5[1] == pytest.approx(0.0, abs=1e-14)
    expected, *_ = np.linalg.lstsq(unobs.lift(2).F, m1.lift(2).F @ x, rcond=None)
    np.testing.assert_allclose(x5, expected, atol=1e-14)
    # ... and exact when the old output is one the new model can produce
    x_seen = np.array([0.7, 0.0])
    old_diag = from_discrete_ss(np.diag([0.9, 0.2]), [1.0, 1.0], [1.0, 0.0], 0.0, Ts, coordinates="a")
    np.testing.assert_allclose(carry_state(old_diag, unobs, x_seen), x_seen, atol=1e-14)
    # same physical coordinates: as is, bit for bit (pitch actuators, user-labelled state spaces)
    p1, p2 = pitch_actuator(0.6, 11.11, Ts), pitch_actuator(0.45, 5.73, Ts)
    assert p1.coordinates == p2.coordinates == "y, dy/dt"
    np.testing.assert_array_equal(carry_state(p1, p2, x), x)
    s1 = from_continuous_ss([[0.0, 1.0], [-4.0, -1.0]], [0.0, 4.0], [1.0, 0.0], 0.0, Ts, coordinates="pos, vel")
    s2 = from_continuous_ss([[0.0, 1.0], [-9.0, -2.0]], [0.0, 9.0], [1.0, 0.0], 0.0, Ts, coordinates="pos, vel")
    np.testing.assert_array_equal(carry_state(s1, s2, x), x)
    # labels that differ, or none: the mapping (here exact, both observable)
    np.testing.assert_allclose(p2.lift(2).F @ carry_state(m1, p2, x), m1.lift(2).F @ x, atol=1e-12)


def test_pitch_banks_carry_the_state_as_is():
    """pitch_actuator models share their physical coordinates: today's trajectories, bit for bit."""
    scenario = load_scenario("pitch-fault")
    old, new = scenario.plant[0].model, scenario.plant[1].model
    x = np.array([0.3, -1.2])
    from afdmpc.models import carry_state

    np.testing.assert_array_equal(carry_state(old, new, x), x)


# ---------------------------------------------------------------------------- Trajectory.to_dataframe
def test_trajectory_to_dataframe_has_the_csv_columns_in_order():
    pd = pytest.importorskip("pandas")
    scenario = load_scenario("pitch-fault")
    traj = simulate(scenario, steps=20)
    frame = traj.to_dataframe()
    assert isinstance(frame, pd.DataFrame)
    assert list(frame.columns) == list(traj.columns()) == [
        "t", "r", "y", "y_true", "u", "mode", "vm_normal", "vm_pressure_drop", "true_mode", "status", "fallback",
        "step_ms", "lower_bound", "objective", "p_normal", "p_pressure_drop", "declared", "rank", "n_draws",
        "missing", "ident_ms", "qp_ms", "solve_ms", "rho_j"]
    assert set(frame["declared"]) <= {"", "normal", "pressure_drop"} and frame["declared"].iloc[-1] == "normal"
    np.testing.assert_allclose(frame["p_normal"] + frame["p_pressure_drop"], 1.0)
    assert len(frame) == 20
    np.testing.assert_array_equal(frame["y"].to_numpy(), traj.y)
    np.testing.assert_array_equal(frame["vm_pressure_drop"].to_numpy(), traj.vm[:, 1])
    assert list(frame["mode"]) == list(traj.mode_name)
    assert frame.attrs["scenario"] == "pitch-fault"


def test_trajectory_to_dataframe_without_pandas_names_the_extra(monkeypatch):
    import builtins

    from afdmpc.errors import MissingExtraError

    real_import = builtins.__import__

    def no_pandas(name, *args, **kwargs):
        if name == "pandas" or name.startswith("pandas."):
            raise ImportError("No module named 'pandas'")
        return real_import(name, *args, **kwargs)

    traj = simulate(load_scenario("pitch-fault"), steps=3)
    monkeypatch.setattr(builtins, "__import__", no_pandas)
    with pytest.raises(MissingExtraError, match=r'pip install "afdmpc\[campaign\]"') as info:
        traj.to_dataframe()
    assert info.value.extra == "campaign"


def test_on_step_sees_each_step_with_its_problem_and_solver_result():
    from afdmpc.scenario import load_scenario

    scenario = load_scenario("pitch-fault").with_(steps=6)
    seen = []
    traj = simulate(scenario, scenario.controller.replace(kind="discriminating", n_draws=5), steps=6,
                    on_step=lambda k, step: seen.append((k, step)))
    assert [k for k, _ in seen] == list(range(6))
    for k, step in seen:
        assert step.u == traj.u[k] and step.problem is not None and step.discrimination is not None
        if step.fallback.value == "none" and step.discrimination.lower_bound is not None:
            assert step.lower_bound == step.discrimination.lower_bound
        assert step.problem.n == scenario.controller.horizon
    plain = simulate(scenario, scenario.controller.replace(kind="plain"), steps=2,
                     on_step=lambda k, step: seen.append((k, step)))
    assert len(plain.u) == 2 and all(s.problem is None and s.discrimination is None for _, s in seen[-2:])
