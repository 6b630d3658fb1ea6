"""rho_J = "auto": the weight of (13) scheduled from the diagnosis (afdmpc.excitation), and
banks of several modes (pair plausibility, the default rho_J of the closest pair)."""

import math

import numpy as np
import pytest
from factories import diagnosis_record as _diagnosis

import afdmpc
from afdmpc.controller import Controller, _default_rho_j
from afdmpc.diagnosis import Diagnoser
from afdmpc.discrimination import Discriminator
from afdmpc.errors import SettingsError
from afdmpc.excitation import (
    PAIR_CUTOFF,
    ExcitationScheduler,
    ambiguity,
    excitation_weight,
    pair_plausibility,
)
from afdmpc.problems import discrimination_problem
from afdmpc.settings import ControllerSettings


def test_schedule_is_zero_for_a_certain_mode_and_full_at_full_ambiguity():
    certain = _diagnosis([0.999, 0.001], declared=0, stat=[5.0, 0.0])
    assert ambiguity(certain) == pytest.approx(0.002)
    assert excitation_weight(certain, 3.0) == 0.0  # below the cutoff: the plain QP's answer
    uniform = _diagnosis([0.5, 0.5])
    assert ambiguity(uniform) == 1.0 and excitation_weight(uniform, 3.0) == 3.0
    # a declared mode whose evidence collapsed excites even while its probability is high
    doubted = _diagnosis([0.95, 0.05], declared=0, stat=[2.5, 0.0])
    assert excitation_weight(doubted, 2.0) == pytest.approx(1.0)
    spread = _diagnosis([0.7, 0.3], declared=0, stat=[5.0, 0.0])
    assert excitation_weight(spread, 2.0) == pytest.approx(2.0 * 0.3 / 0.5)


def test_a_declared_mode_that_stops_fitting_excites_before_a_rival_fits_better():
    from afdmpc.excitation import misfit

    # certain probabilities and full CUSUM evidence, but the declared mode's own errors have grown
    doubted = _diagnosis([0.999, 0.001], declared=0, stat=[5.0, 0.0], misfit=0.6)
    assert misfit(doubted) == 0.6
    assert excitation_weight(doubted, 2.0) == pytest.approx(1.2)
    assert excitation_weight(_diagnosis([0.999, 0.001], declared=0, stat=[5.0, 0.0], misfit=0.004), 2.0) == 0.0
    assert misfit(_diagnosis([0.5, 0.5], misfit=float("nan"))) == 1.0


def test_budget_uses_the_curvature_of_the_premium_measured_at_its_own_weight():
    uniform = _diagnosis([0.5, 0.5])
    # a premium of 4 paid at the weight 1 means c = 4: the weight whose premium is 1 is 0.5
    assert excitation_weight(uniform, 2.0, budget=1.0, premium=4.0, premium_weight=1.0) == pytest.approx(0.5)
    # the same premium paid at the weight 2 means c = 1: the cap is 1
    assert excitation_weight(uniform, 2.0, budget=1.0, premium=4.0, premium_weight=2.0) == pytest.approx(1.0)
    sched = ExcitationScheduler(2.0, budget=1.0)
    assert sched.weight(uniform) == 2.0  # nothing measured yet
    sched.record(2.0, 40.0)  # c = 10, and the account (20 saved + 1) is overdrawn
    assert sched.weight(uniform) == 0.0
    sched.credit = 1.0
    assert sched.weight(uniform) == pytest.approx(math.sqrt(0.1))
    sched.reset()
    assert sched.weight(uniform) == 2.0
    with pytest.raises(SettingsError, match="^excitation_budget"):
        ExcitationScheduler(1.0, budget=-1.0)


def test_pair_plausibility_weighs_the_confusions_with_the_leading_mode():
    w = pair_plausibility(_diagnosis([0.97, 0.02, 0.01, 1e-6]))
    # pairs (0,1) (0,2) (0,3) (1,2) (1,3) (2,3)
    assert w[0] == 1.0 and w[1] == pytest.approx(0.5)
    assert w[3] < 0.02 and w[5] < PAIR_CUTOFF
    assert np.all(pair_plausibility(_diagnosis([np.nan, 0.5])) == 1.0)


def test_pair_weights_divide_the_terms_and_drop_the_implausible_pairs():
    sc = afdmpc.load_scenario("pitch-multifault")
    s = sc.controller.replace(kind="discriminating")
    disc = Discriminator(sc.bank.models, s.window, s.horizon, s.rho_x)
    ctrl = Controller(sc.bank, s.replace(n_draws=2))
    res = ctrl.step(None, 1.0)
    from afdmpc.problems import soft_output_steps, tracking_matrices

    mats = tracking_matrices(sc.bank.models[0], s)
    step, _ = next(soft_output_steps(mats, s, np.zeros(2), np.ones(s.horizon), 0.0))
    past = np.zeros(s.window - 1)
    plain = discrimination_problem(s.kind, step, disc, 20, past, 2.0, 2.0)
    weights = np.array([1.0, 0.5, 1e-5, 0.25, 1.0, 1.0])
    weighted = discrimination_problem(s.kind, step, disc, 20, past, 2.0, 2.0, weights)
    K = plain.terms.z.shape[0]
    assert weighted.terms.z.shape[0] == K - K // 6  # pair (0, 3) dropped in every window
    assert np.allclose(weighted.terms.M[1], plain.terms.M[1] / 0.5)
    assert np.allclose(weighted.terms.M[2], plain.terms.M[3] / 0.25)
    assert res.diagnosis is not None
    # one window is now 5 rows: the shift of the working set's hint counts the pairs kept
    assert plain.terms.shift == 6 and weighted.terms.shift == 5
    u = np.random.default_rng(5).uniform(-1, 1, s.horizon + 1)  # u(20) .. u(20 + T_f)
    later = discrimination_problem(s.kind, step, disc, 21, np.append(past[1:], u[0]), 2.0, 2.0, weights)
    np.testing.assert_allclose(weighted.terms.values(u[:-1])[:K - K // 6 - 5], later.terms.values(u[1:])[5:],
                               rtol=1e-9, atol=1e-9)


def test_default_rho_j_is_the_paper_s_for_two_modes_and_excites_the_closest_pair_for_more():
    sc = afdmpc.load_scenario("pitch-fault")
    s = sc.controller
    two = Discriminator(sc.bank.models, s.window, s.horizon, s.rho_x)
    assert _default_rho_j(two) == float(two.gamma_bar[0]) ** 2
    multi = afdmpc.load_scenario("pitch-multifault")
    four = Discriminator(multi.bank.models, s.window, s.horizon, s.rho_x)
    normalised = min(np.linalg.norm(g, 2) for g in four.Gamma_normalised)
    largest = max(np.linalg.norm(g, 2) for g in four.Gamma)
    rho = _default_rho_j(four)
    assert rho == pytest.approx((largest / normalised) ** 2)
    # the closest pair's term gets the curvature of the most distinct pair
    assert rho * normalised**2 == pytest.approx(largest**2)
    assert rho > 10 * float(four.gamma_bar.max()) ** 2


def test_settings_accept_auto_and_name_the_field_of_a_mistake():
    s = ControllerSettings(kind="discriminating", rho_j="AUTO", excitation_budget=0.5, rho_j_max=3.0)
    assert s.rho_j == "auto" and s.discrimination.rho_j == "auto"
    with pytest.raises(SettingsError, match="^rho_j: expected a number >= 0, None or 'auto'"):
        ControllerSettings(rho_j="automatic")
    with pytest.raises(SettingsError, match="^excitation_budget"):
        ControllerSettings(excitation_budget=0.0)
    with pytest.raises(SettingsError, match="^rho_j_max"):
        ControllerSettings(rho_j_max=-1.0)


# -- closed loop ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fault_free():
    """A long noiseless run of the normal mode only, plain and auto."""
    sc = afdmpc.load_scenario("pitch-fault")
    sc = sc.with_(plant=sc.plant[:1], steps=300)
    plain = afdmpc.simulate(sc, sc.controller)
    auto = afdmpc.simulate(sc, sc.controller.replace(kind="discriminating", rho_j="auto", n_draws=10))
    return plain, auto


def test_auto_applies_the_plain_inputs_once_the_diagnosis_is_certain(fault_free):
    plain, auto = fault_free
    assert np.all(auto.declared[15:] == 0)  # the true mode, from soon after the first window on
    rho = auto.extra["rho_j"]
    assert np.mean(rho[40:] == 0.0) >= 0.8  # mostly the plain QP's answer, no relaxation solved
    assert np.max(np.abs(auto.u[100:] - plain.u[100:])) < 0.02
    assert abs(np.sum((auto.y_true[100:] - 1.0) ** 2) - np.sum((plain.y_true[100:] - 1.0) ** 2)) < 1e-3
    # where the weight is zero, the step reports the requested method's answer (no fallback)
    zero = rho == 0.0
    assert np.all(np.asarray(auto.fallback, dtype=str)[zero] == "none")


@pytest.fixture(scope="module")
def switching():
    sc = afdmpc.load_scenario("pitch-fault")
    auto = afdmpc.simulate(sc, sc.controller.replace(kind="discriminating", rho_j="auto", n_draws=20),
                           noise_sigma=0.01, seed=0)
    return sc, auto


def test_after_a_switch_the_weight_rises_within_a_few_samples(switching):
    sc, auto = switching
    rho = auto.extra["rho_j"]
    rho_max = auto.meta["rho_j_max"]
    k_s = 50
    assert np.max(rho[40:k_s]) < 0.2 * rho_max  # certain before the fault: little excitation
    assert np.max(rho[k_s:k_s + 8]) >= 0.25 * rho_max  # the switch is doubted within a few samples
    assert np.all(auto.declared[k_s + 10:] == 1)  # and then declared


def test_the_budget_caps_the_tracking_cost():
    sc = afdmpc.load_scenario("pitch-multifault").with_(steps=120)
    base = sc.controller.replace(kind="discriminating", rho_j="auto", n_draws=10)
    free = afdmpc.simulate(sc, base, noise_sigma=0.005, seed=1)
    ctrl = Controller(sc.bank, base.replace(excitation_budget=1e-4))
    capped = afdmpc.simulate(sc, controller=ctrl, noise_sigma=0.005, seed=1)
    # the fault-free phase (after the warm-up, before the switch at 0.5 s): the price of probing
    cost = [float(np.sum((t.y_true[10:50] - t.r[10:50]) ** 2)) for t in (free, capped)]
    assert cost[1] <= cost[0]
    assert np.nanmean(capped.extra["rho_j"]) < np.nanmean(free.extra["rho_j"])
    # the account: the premiums paid sum to at most the budget per step, the saving allowed and
    # the one premium that overdrew it
    sched = ctrl.excitation
    assert sched is not None and sched.steps == 120 and sched.spent > 0
    assert sched.spent <= 1e-4 * (sched.steps + 20) + sched.largest + 1e-12


def test_the_step_never_raises_when_the_diagnosis_does(monkeypatch):
    sc = afdmpc.load_scenario("pitch-fault")
    ctrl = Controller(sc.bank, sc.controller)

    def broken(*args, **kwargs):
        raise FloatingPointError("boom")

    monkeypatch.setattr(ctrl.diagnoser, "update", broken)
    ctrl.step(None, 1.0)
    res = ctrl.step(1.0, 1.0)
    assert "diagnosis failed" in res.message and math.isfinite(res.u)
    assert res.diagnosis is not None and np.isclose(res.diagnosis.probabilities.sum(), 1.0)


def test_diagnoser_of_the_controller_is_reset():
    sc = afdmpc.load_scenario("pitch-fault")
    ctrl = Controller(sc.bank, sc.controller)
    y = None
    for _ in range(20):
        res = ctrl.step(y, 1.0)
        y = 0.1
    assert res.diagnosis is not None and res.diagnosis.sample == 18
    ctrl.reset()
    again = ctrl.step(None, 1.0)
    assert again.diagnosis is not None and again.diagnosis.sample == -1
    assert isinstance(ctrl.diagnoser, Diagnoser)
