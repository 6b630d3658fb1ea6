"""Tests of afdmpc.diagnosis: prediction variances, probabilities, decisions, noise estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import afdmpc
from afdmpc.diagnosis import (
    Diagnoser,
    DiagnosisSettings,
    cusum_threshold,
    diagnose,
    prediction_variance,
)
from afdmpc.errors import ProblemError, SettingsError
from afdmpc.fdi import DecisionRule, detection_metrics
from afdmpc.identification import IdentificationSettings, Identifier
from afdmpc.models import LTIModel, ModelBank

TS = 0.01
NORMAL = afdmpc.pitch_actuator(0.6, 11.11, TS, name="normal")
FAULT = afdmpc.pitch_actuator(0.45, 5.73, TS, name="pressure_drop")
BANK = ModelBank.from_models([NORMAL, FAULT])


def closed_loop(plant_schedule, steps, sigma=0.0, seed=0, missing=(), outliers=(), kind="plain",
                reference=1.0):
    """Drive afdmpc.Controller in closed loop; return (identification, y, u) per sample.

    ``plant_schedule(k)`` is the plant model at sample k (its state carries over at a switch).
    """
    ctrl = afdmpc.Controller(BANK, afdmpc.ControllerSettings(kind=kind))
    rng = np.random.default_rng(seed)
    x = np.array([0.1, 0.0])
    y_prev = None
    rows = []
    lost = set(missing)
    for k in range(steps):
        r = reference(k) if callable(reference) else reference
        res = ctrl.step(y_prev, r)
        y_true, x = plant_schedule(k).step(x, res.u)
        y = y_true + sigma * rng.standard_normal() + (outliers[k] if k in outliers else 0.0)
        if k in lost:
            y = float("nan")
        rows.append((res.identification, y, res.u))
        y_prev = y
    return rows


def run_diagnoser(rows, diag_settings=None):
    dg = Diagnoser(BANK, diag_settings, window=10)
    return [dg.update(ident, y, u) for ident, y, u in rows]


# -- the prediction variance -------------------------------------------------------------------------
@pytest.mark.parametrize("observed", [None, np.array([1, 1, 0, 1, 1, 0, 1, 1], dtype=bool)])
def test_prediction_variance_matches_monte_carlo(observed):
    model = LTIModel(A=np.array([[0.9, 0.2], [-0.1, 0.8]]), B=np.array([0.0, 1.0]), C=np.array([1.0, 0.5]),
                     D=0.2, E=np.array([0.3, -0.2]), D_d=0.7, Ts=TS)
    L = 8
    bank = ModelBank.from_models([model.with_name("a")])
    ident = Identifier(bank, IdentificationSettings(window=L, rho_x=1e9))
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(3000):
        u, d, x0 = rng.standard_normal(L + 1), rng.standard_normal(L + 1), rng.standard_normal(2)
        y, _ = model.simulate(u, x0, d)
        window = y[:L].copy()
        if observed is not None:
            window[~observed] = np.nan
        fit = ident.fit(u[:L], window, 0)
        errors.append(y[L] - model.C @ fit.x_hats[0] - model.D * u[L])
    q = prediction_variance(model, L, observed)
    assert np.var(errors) == pytest.approx(q, rel=0.08)  # 3000 draws: 2.6 % standard error
    assert q > model.D_d**2  # the fitted state adds its leverage


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_prediction_variance_of_an_identity_disturbance_is_the_general_formula_bit_for_bit(n):
    # H_L = I (E = 0, D_d = 1) with a complete window takes a shortcut (no QR of H_L, no lifting of
    # G_L and H_L); an all-true mask takes the general formula: the same value, bit for bit
    rng = np.random.default_rng(n)
    models = [afdmpc.pitch_actuator(rng.uniform(0.05, 2.0), rng.uniform(1.0, 40.0), TS) for _ in range(20)]
    models += [LTIModel(rng.normal(size=(n, n)) * rng.uniform(0.1, 1.5) / math.sqrt(n), rng.normal(size=n),
                        rng.normal(size=n), 0.0, np.zeros(n), 1.0, 0.1) for _ in range(40)]
    for model in models:
        for L in (1, 2, 3, 5, 10, 20):
            assert prediction_variance(model, L) == prediction_variance(model, L, np.ones(L, dtype=bool))


def test_prediction_variance_is_infinite_without_the_state():
    assert prediction_variance(NORMAL, 1) == math.inf  # one sample cannot fix two states
    assert math.isfinite(prediction_variance(NORMAL, 2))
    assert prediction_variance(NORMAL, 4, [True, False, False, False]) == math.inf
    # the leverage falls as the window grows
    q = [prediction_variance(NORMAL, L) for L in range(2, 11)]
    assert all(a > b for a, b in zip(q, q[1:], strict=False)) and q[-1] > 1.0
    with pytest.raises(ProblemError, match="^observed"):
        prediction_variance(NORMAL, 4, [True, False])


# -- settings -----------------------------------------------------------------------------------------
def test_settings_validation():
    s = DiagnosisSettings(min_evidence=3.0, noise_window=100.0)
    assert s.min_evidence == 3 and s.noise_window == 100
    bad = [("noise_sigma", -1.0), ("noise_sigma", math.inf), ("noise_sigma", "high"),
           ("change_prior", 0.0), ("change_prior", 1.0), ("false_alarm_mtbf", 1.0),
           ("false_alarm_mtbf", math.inf), ("min_evidence", 0), ("min_evidence", 1.5),
           ("initial_mode", -1), ("noise_window", 0), ("noise_min_samples", 1), ("noise_floor", 0.0),
           ("change_prior", True)]
    for name, value in bad:
        with pytest.raises(SettingsError) as err:
            DiagnosisSettings(**{name: value})
        assert err.value.field == name
    with pytest.raises(SettingsError) as err:
        Diagnoser(BANK, DiagnosisSettings(initial_mode=2), window=10)
    assert err.value.field == "initial_mode"
    with pytest.raises(SettingsError, match="^window"):
        Diagnoser(BANK, window=0)
    assert cusum_threshold(2, 1e4) == pytest.approx(math.log(1e4))
    assert cusum_threshold(4, 1e4) == pytest.approx(math.log(3e4))
    assert cusum_threshold(1, 1e4) == math.inf


# -- probabilities ------------------------------------------------------------------------------------
@settings(max_examples=12, deadline=None)
@given(missing=st.sets(st.integers(0, 59), max_size=30), seed=st.integers(0, 1000),
       sigma=st.sampled_from([0.0, 0.01, 0.1]), given_sigma=st.booleans())
def test_probabilities_sum_to_one_under_missing_samples(missing, seed, sigma, given_sigma):
    rows = closed_loop(lambda k: NORMAL if k < 30 else FAULT, 60, sigma, seed, missing=missing)
    diag = DiagnosisSettings(noise_sigma=sigma if given_sigma else None)
    for k, d in enumerate(run_diagnoser(rows, diag)):
        p = d.probabilities
        assert p.shape == (2,) and np.all(np.isfinite(p)) and np.all(p >= 0.0)
        assert p.sum() == pytest.approx(1.0, abs=1e-12)
        assert np.all(np.isfinite(d.statistics))
        if k in missing:
            assert not d.updated  # a missing sample brings no evidence
        assert d.declared in (None, 0, 1)


def test_a_missing_sample_takes_the_prior_step_only():
    rows = closed_loop(lambda k: NORMAL, 30, 0.01, 3)
    dg = Diagnoser(BANK, DiagnosisSettings(change_prior=0.1), window=10)
    for ident, y, u in rows[:20]:
        before = dg.update(ident, y, u)
    after = dg.update(rows[20][0], float("nan"), rows[20][2])
    q = 0.1
    expected = before.probabilities * (1 - q) + (1 - before.probabilities) * q
    np.testing.assert_allclose(after.probabilities, expected, rtol=1e-12)
    np.testing.assert_array_equal(after.statistics, before.statistics)
    assert not after.updated and np.all(np.isnan(after.prediction_errors))


# -- decisions ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("plant, true", [(NORMAL, 0), (FAULT, 1)])
@pytest.mark.parametrize("kind", ["plain", "discriminating"])
def test_noiseless_run_declares_the_true_mode_after_the_first_window(plant, true, kind):
    steps = 40 if kind == "plain" else 25
    rows = closed_loop(lambda k: plant, steps, kind=kind)
    results = run_diagnoser(rows)
    # the diagnosis that has seen y(0) .. y(T_b - 1): the first full window
    for d in results[9:]:
        assert d.declared == true
        assert d.probabilities[true] > 0.99
    assert results[-1].noise_sigma <= 1e-8  # the floor, not round-off read as noise


def test_noiseless_switch_is_detected_within_a_window():
    rows = closed_loop(lambda k: NORMAL if k < 40 else FAULT, 70)
    results = run_diagnoser(rows)
    assert results[39].declared == 0
    switched = [k for k, d in enumerate(results) if d.declared == 1]
    assert switched and 40 <= switched[0] <= 50
    assert all(d.declared == 1 for d in results[switched[0]:])


def test_misfit_variance_solves_its_equation():
    from afdmpc.diagnosis import misfit_variance

    for q, window, outputs in [(1e-3, 10, 1), (0.05, 10, 1), (1e-3, 20, 2), (1e-6, 5, 1)]:
        v = misfit_variance(q, window, outputs)
        assert v > 1.0
        assert 0.5 * outputs * (v - 1.0 - math.log(v)) * window == pytest.approx(math.log((1 - q) / q), rel=1e-9)
    # a likelier change, a longer window or more outputs: a smaller increase is worth a look
    assert misfit_variance(1e-2, 10) < misfit_variance(1e-3, 10)
    assert misfit_variance(1e-3, 20) < misfit_variance(1e-3, 10)
    assert misfit_variance(1e-3, 10, 2) < misfit_variance(1e-3, 10)


def test_misfit_rises_when_the_declared_mode_stops_explaining_the_data():
    outside = afdmpc.pitch_actuator(0.2, 25.0, TS, name="outside")  # in no mode of the bank
    square = lambda k: 1.0 if (k // 15) % 2 == 0 else 0.5  # noqa: E731 - a reference that excites
    rows = closed_loop(lambda k: NORMAL if k < 60 else outside, 90, sigma=0.005, seed=3, reference=square)
    results = run_diagnoser(rows, DiagnosisSettings(noise_sigma=0.005))
    before = [d.misfit for d in results[20:60]]
    assert all(d.declared == 0 for d in results[20:60])
    assert np.median(before) < 0.05 and max(before) < 0.5
    assert max(d.misfit for d in results[60:75]) > 0.5
    assert all(0.0 <= d.misfit <= 1.0 for d in results)


def test_misfit_restarts_with_a_new_declaration():
    rows = closed_loop(lambda k: NORMAL if k < 40 else FAULT, 70, sigma=0.005, seed=1)
    results = run_diagnoser(rows, DiagnosisSettings(noise_sigma=0.005))
    new = [k for k in range(1, len(results)) if results[k].declared != results[k - 1].declared]
    assert new
    for k in new:
        assert results[k].misfit == 0.0
    undecided = Diagnoser(BANK, window=10).current()
    assert undecided.declared is None and undecided.misfit == 0.0


def test_online_noise_estimate_converges():
    sigma = 0.01
    rng = np.random.default_rng(5)
    outliers = {int(k): float(v) for k, v in zip(rng.integers(0, 2000, 40), rng.choice([-1.0, 1.0], 40),
                                                strict=True)}
    missing = set(rng.integers(0, 2000, 100).tolist()) - set(outliers)
    rows = closed_loop(lambda k: NORMAL, 2000, sigma, seed=7, missing=missing, outliers=outliers,
                       reference=lambda k: 1.0 if (k // 100) % 2 == 0 else 0.5)
    results = run_diagnoser(rows)
    assert results[-1].noise_sigma == pytest.approx(sigma, rel=0.10)
    assert results[-1].declared == 0


def test_stricter_false_alarm_target_never_gives_more_false_alarms():
    rows = closed_loop(lambda k: NORMAL, 800, 0.02, seed=11,
                       reference=lambda k: 1.0 if (k // 50) % 2 == 0 else 0.0)
    counts = []
    for mtbf in (1.5, 2.0, 3.0, 5.0, 10.0, 30.0, 100.0, 1e4):
        declared = [d.declared for d in run_diagnoser(rows, DiagnosisSettings(false_alarm_mtbf=mtbf))]
        onsets = sum(1 for k, m in enumerate(declared) if m == 1 and (k == 0 or declared[k - 1] != 1))
        counts.append(onsets)
    assert counts[0] > 0  # the data do hold false alarms at the laxest target
    assert all(a >= b for a, b in zip(counts, counts[1:], strict=False)), counts
    # and the measured rate keeps the promise (Lorden's bound is conservative)
    mtbfs = (1.5, 2.0, 3.0, 5.0, 10.0, 30.0, 100.0, 1e4)
    assert all(c <= len(rows) / m for c, m in zip(counts, mtbfs, strict=True)), counts


def test_one_outlier_cannot_change_the_declaration():
    rows = closed_loop(lambda k: NORMAL, 60, 0.01, seed=2, outliers={45: 5.0})
    results = run_diagnoser(rows, DiagnosisSettings(noise_sigma=0.01, false_alarm_mtbf=10.0))
    assert all(d.declared == 0 for d in results[30:])


def test_initial_mode_and_reset():
    rows = closed_loop(lambda k: NORMAL, 20, 0.01)
    dg = Diagnoser(BANK, DiagnosisSettings(initial_mode=1, change_prior=0.01), window=10)
    first = dg.current()
    assert first.declared == 1 and first.declared_since == -1
    np.testing.assert_allclose(first.probabilities, [0.01, 0.99])
    last = [dg.update(*row) for row in rows][-1]
    assert last.declared == 0 and last.declared_since >= 0
    dg.reset()
    assert dg.current().declared == 1 and dg.current().sample == -1


def test_feedthrough_needs_the_input():
    model = LTIModel(A=np.array([[0.5]]), B=np.array([1.0]), C=np.array([1.0]), D=0.3, E=np.array([0.0]),
                     D_d=1.0, Ts=TS)
    bank = ModelBank.from_models([model.with_name("a"), model.with_name("b")])
    dg = Diagnoser(bank, window=4)
    assert dg.uses_input
    ident = Identifier(bank, IdentificationSettings(window=4, rho_x=10.0)).prior()
    with pytest.raises(ProblemError, match="^u"):
        dg.update(ident, 1.0)
    assert not Diagnoser(BANK, window=10).uses_input


# -- offline replay and the fdi rule -------------------------------------------------------------------
def test_offline_diagnosis_of_a_trajectory_matches_the_online_loop():
    scenario = afdmpc.load_scenario("pitch-fault")
    traj = afdmpc.simulate(scenario, noise_sigma=0.01, seed=4)
    trace = diagnose(traj, scenario.bank)
    assert len(trace) == len(traj) and trace.probabilities.shape == (len(traj), 2)
    # online: the controller's fits, each taken with the measurement that follows it
    ctrl = afdmpc.Controller(scenario.bank, scenario.controller)
    dg = Diagnoser(scenario.bank, window=scenario.controller.window)
    y_prev = None
    online = [-1]
    for k in range(len(traj)):
        res = ctrl.step(y_prev, 1.0)
        assert res.u == pytest.approx(traj.u[k], abs=1e-12)
        d = dg.update(res.identification, traj.y[k], res.u)
        online.append(-1 if d.declared is None else d.declared)
        y_prev = traj.y[k]
    np.testing.assert_array_equal(trace.declared, online[:-1])
    m = detection_metrics(traj, DecisionRule("diagnosis"), warmup=10, bank=scenario.bank)
    assert m.false_alarms == 0 and not m.missed_detection
    assert m.post_detection_accuracy == 1.0
    with pytest.raises(SettingsError, match="^bank"):
        diagnose(traj, BANK.from_models([NORMAL.with_name("x"), FAULT.with_name("y")]))


# -- the excitation schedule ---------------------------------------------------------------------
def test_excitation_weight_follows_the_evidence_deficit():
    from afdmpc.excitation import evidence_deficit, excitation_weight

    rows = closed_loop(lambda k: NORMAL if k < 40 else FAULT, 70)
    results = run_diagnoser(rows)
    assert evidence_deficit(results[0]) == 1.0  # undecided
    assert excitation_weight(results[0], 2.0) == 2.0
    certain = results[35]
    assert certain.declared == 0 and excitation_weight(certain, 2.0) == 0.0  # certain and fitting
    weights = [excitation_weight(d, 2.0) for d in results[40:50]]
    assert max(weights) > 1.0  # the switch makes the declared mode's evidence collapse
    assert all(0.0 <= w <= 2.0 for w in weights)
    # the budget: a premium above it scales the weight down to meet it (premium ~ rho^2)
    assert excitation_weight(results[0], 2.0, budget=1.0, premium=4.0) == pytest.approx(1.0)
    assert excitation_weight(results[0], 2.0, budget=1.0, premium=0.5) == 2.0
    with pytest.raises(SettingsError, match="^rho_max"):
        excitation_weight(results[0], -1.0)
    with pytest.raises(SettingsError, match="^budget"):
        excitation_weight(results[0], 1.0, budget=0.0)


def test_four_mode_bank_isolates_every_phase():
    # the pitch benchmark's four hydraulic modes (every one with unit DC gain)
    modes = [afdmpc.pitch_actuator(z, w, TS, name=n) for z, w, n in
             [(0.6, 11.11, "normal"), (0.45, 5.73, "high_air"), (0.75, 7.27, "pump_wear"), (0.9, 3.42, "leak")]]
    bank = ModelBank.from_models(modes)
    ctrl = afdmpc.Controller(bank, afdmpc.ControllerSettings())
    dg = Diagnoser(bank, window=10)
    assert dg.threshold == pytest.approx(math.log(3 * 1e4))
    x, y_prev, declared = np.array([0.1, 0.0]), None, []
    for k in range(90):
        plant = modes[0] if k < 30 else modes[2] if k < 60 else modes[3]
        res = ctrl.step(y_prev, 1.0 if k < 45 else 0.5)
        y, x = plant.step(x, res.u)
        declared.append(dg.update(res.identification, y, res.u).declared)
        y_prev = y
    assert all(m == 0 for m in declared[10:30])
    assert all(m == 2 for m in declared[45:60])
    assert all(m == 3 for m in declared[75:])


def test_a_young_noise_estimate_does_not_lock_out_the_true_level():
    """The outlier gate of the online estimate uses the Student-t quantile of the estimate's degrees
    of freedom: when the first errors happen to be small, the later ones at the true level are not
    all rejected as outliers (with a fixed 5-sigma gate, some runs in a hundred kept an estimate
    several times too small for 4 T_b samples, and read the true level as a misfit)."""
    sigma = 0.005
    worst = 1.0
    for seed in range(60):
        rows = closed_loop(lambda k: NORMAL, 40, sigma, seed=seed)
        results = run_diagnoser(rows)
        worst = min(worst, results[-1].noise_sigma / sigma, 1.0 / (results[-1].noise_sigma / sigma))
    assert worst > 0.5


def test_a_fault_free_run_whose_first_errors_are_small_reads_no_misfit():
    """The misfit test compares with the upper confidence bound of a young estimated level: over
    100 fault-free runs at sigma = 0.005 none reaches a misfit of 0.5 (against the estimate
    itself, 11 of the same 100 did, their first errors small by chance)."""
    worst = 0.0
    for seed in range(100):
        rows = closed_loop(lambda k: NORMAL, 80, 0.005, seed=seed)
        worst = max(worst, max(r.misfit for r in run_diagnoser(rows)))
    assert worst < 0.5


@pytest.mark.parametrize("switch", [60, 150])
def test_the_misfit_still_sees_a_plant_outside_the_bank_with_an_estimated_level(switch):
    """With the level estimated (and compared through its upper bound), a plant in no mode of the
    bank still raises the misfit within a few samples of the switch."""
    outside = afdmpc.pitch_actuator(0.2, 25.0, TS, name="outside")
    square = lambda k: 1.0 if (k // 15) % 2 == 0 else 0.5  # noqa: E731 - a reference that excites
    rows = closed_loop(lambda k: NORMAL if k < switch else outside, switch + 30, 0.005, seed=3, reference=square)
    results = run_diagnoser(rows)
    assert max(r.misfit for r in results[20:switch]) < 0.05
    assert max(r.misfit for r in results[switch:switch + 5]) > 0.5


def test_misfit_level_factors_bound_the_level_at_their_confidence():
    from afdmpc.diagnosis import MISFIT_LEVEL_CONFIDENCE, misfit_level_factors

    c = misfit_level_factors(2000)
    assert np.all(c[:2] == 1.0) and 1.0 < c[-1] < 1.1
    assert np.all(np.diff(c[2::2]) < 0.0) and np.all(np.diff(c[3::2]) < 0.0)  # even and odd n apart
    rng = np.random.default_rng(11)
    for n in (5, 14, 15, 51, 200):
        sigma_hat = np.median(np.abs(rng.standard_normal((40_000, n))), axis=1) / 0.6744897501960817
        missed = float(np.mean(c[n] * sigma_hat < 1.0))  # the true level (1) above the bound
        assert missed <= 1.0 - MISFIT_LEVEL_CONFIDENCE + 0.003
        if n % 2:  # exact for an odd n (a conservative order statistic for an even one)
            assert missed > 1.0 - MISFIT_LEVEL_CONFIDENCE - 0.003


def test_outlier_thresholds_are_student_quantiles_of_the_normal_tail():
    import scipy.stats

    from afdmpc.diagnosis import outlier_thresholds

    t = outlier_thresholds(500)
    assert np.all(np.isinf(t[:2]))
    assert np.all(np.diff(t[2:]) < 0) and t[-1] > 5.0
    tail = 2 * scipy.stats.norm.sf(5.0)
    for n in (3, 11, 101, 500):
        assert 2 * scipy.stats.t.sf(t[n], n - 1) == pytest.approx(tail, rel=1e-6)
