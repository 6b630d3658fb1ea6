"""rho_J = "auto" with ``excitation_share``: the probing floor paid from a relative tracking budget
(afdmpc.excitation.ExcitationScheduler)."""

import math

import numpy as np
import pytest
from factories import diagnosis_record as _diagnosis

from afdmpc.errors import SettingsError
from afdmpc.excitation import FLOOR_STEP, WEIGHT_CUTOFF, ExcitationScheduler
from afdmpc.scenario import ScenarioError, loads_scenario
from afdmpc.settings import ControllerSettings

CERTAIN = _diagnosis([0.999, 0.001], declared=0, stat=[5.0, 0.0])  # reactive weight 0
UNDECIDED = _diagnosis([0.5, 0.5])  # reactive weight rho_max


def _run(scheduler, steps, curvature, plain_cost, diagnosis=CERTAIN):
    """Steps of a loop whose premium is exactly ``curvature * rho^2`` and plain cost constant."""
    weights = []
    for _ in range(steps):
        rho = scheduler.weight(diagnosis)
        weights.append(rho)
        if rho > 0.0:
            scheduler.record(rho, curvature * rho * rho, plain_cost)
    return np.asarray(weights)


def test_without_a_share_the_schedule_is_unchanged():
    plain = ExcitationScheduler(100.0)
    floor = ExcitationScheduler(100.0, share=None)
    for d in (UNDECIDED, CERTAIN, CERTAIN):
        assert plain.weight(d) == floor.weight(d)
        plain.record(1.0, 0.5, 2.0)
        floor.record(1.0, 0.5, 2.0)
    assert floor.weight(CERTAIN) == 0.0 and math.isnan(floor.floor)


def test_the_floor_settles_at_the_weight_whose_premium_is_the_share_of_the_plain_cost():
    c, j_plain, share, rho_max = 1e-6, 2.0, 0.05, 1e4
    s = ExcitationScheduler(rho_max, share=share)
    w = _run(s, 200, c, j_plain)
    # until it is measured, the floor probes at the least weight that is not zero
    assert w[0] == pytest.approx(WEIGHT_CUTOFF * rho_max)
    expected = math.sqrt(share * j_plain / c)  # c rho_f^2 = share J_plain
    assert s.floor == pytest.approx(expected, rel=1e-9)
    assert w[-1] == pytest.approx(expected, rel=1e-9)
    # the per-step move is bounded
    ratios = w[2:] / w[1:-1]
    assert np.all(ratios <= FLOOR_STEP * (1 + 1e-12)) and np.all(ratios >= 1 / FLOOR_STEP * (1 - 1e-12))
    # and the premiums paid at the floor are the share of the plain cost
    assert c * w[-1] ** 2 == pytest.approx(share * j_plain)


def test_the_floor_follows_the_share_and_is_capped_at_rho_max():
    floors = []
    for share in (0.01, 0.04, 0.16):
        s = ExcitationScheduler(1e4, share=share)
        _run(s, 200, 1e-6, 2.0)
        floors.append(s.floor)
    assert floors[1] == pytest.approx(2 * floors[0]) and floors[2] == pytest.approx(4 * floors[0])
    s = ExcitationScheduler(1e4, share=1e6)
    _run(s, 200, 1e-6, 2.0)
    assert s.floor == 1e4


def test_the_reactive_part_rides_on_the_floor():
    s = ExcitationScheduler(1e4, share=0.05)
    _run(s, 200, 1e-6, 2.0)
    floor = s.floor
    doubted = _diagnosis([0.7, 0.3], declared=0, stat=[5.0, 0.0])  # reactive 0.6 rho_max > floor
    assert s.weight(doubted) == pytest.approx(0.6e4)
    assert s.weight(CERTAIN) == pytest.approx(floor)


def test_the_floor_is_neither_paid_nor_measured_before_a_declaration():
    s = ExcitationScheduler(1e4, share=0.05)
    w = _run(s, 30, 1e-6, 5.0, diagnosis=UNDECIDED)
    assert np.all(w == 1e4) and math.isnan(s.floor)
    assert s.weight(CERTAIN) == pytest.approx(WEIGHT_CUTOFF * 1e4)  # measured from the declaration on


def test_a_start_transient_neither_sets_nor_keeps_the_floor():
    # large plain costs at the start (a transient) do not make the floor jump: it rises from the
    # least weight at most a factor FLOOR_STEP per step, and the median of the last steps' plain
    # costs forgets the transient once it is over
    s = ExcitationScheduler(1e4, share=0.05)
    w = _run(s, 5, 1e-6, 200.0)
    assert np.all(w <= WEIGHT_CUTOFF * 1e4 * FLOOR_STEP ** np.arange(5) * (1 + 1e-12))
    _run(s, 400, 1e-6, 2.0)
    assert s.floor == pytest.approx(math.sqrt(0.05 * 2.0 / 1e-6), rel=1e-9)


def test_the_budget_account_still_holds_the_total():
    s = ExcitationScheduler(1e4, budget=1e-3, share=10.0)
    w = _run(s, 400, 1e-6, 2.0)
    assert s.spent <= s.budget * (s.steps + 20) + s.largest
    assert np.any(w == 0.0)  # the account was overdrawn at times: the floor is not paid then


def test_reset_forgets_the_floor():
    s = ExcitationScheduler(1e4, share=0.05)
    _run(s, 50, 1e-6, 2.0)
    assert s.floor > 0
    s.reset()
    assert math.isnan(s.floor) and s.weight(UNDECIDED) == 1e4


def test_unusable_measurements_leave_the_floor_alone():
    s = ExcitationScheduler(1e4, share=0.05)
    s.weight(CERTAIN)
    for plain_cost in (None, float("nan"), 0.0, -1.0):
        s.record(100.0, 1e-2, plain_cost)
    assert math.isnan(s.floor)
    s.record(100.0, 0.0, 2.0)  # no premium yet: no curvature, the floor keeps probing
    assert math.isnan(s.floor) and s.weight(CERTAIN) == pytest.approx(WEIGHT_CUTOFF * 1e4)


def test_settings_and_scenario_files_take_the_share_and_name_its_mistakes():
    s = ControllerSettings(kind="discriminating", rho_j="auto", excitation_share=0.2)
    assert s.excitation_share == 0.2 and ControllerSettings().excitation_share is None
    for bad in (0.0, -0.1, float("inf"), "x", True):
        with pytest.raises(SettingsError, match="^excitation_share"):
            ControllerSettings(excitation_share=bad)
    with pytest.raises(SettingsError, match="^excitation_share"):
        ExcitationScheduler(1.0, share=0.0)
    from importlib import resources

    text = resources.files("afdmpc").joinpath("scenarios", "pitch-fault.toml").read_text()
    text = text.replace("[controller]\n", "[controller]\nrho_j = \"auto\"\nexcitation_share = 0.5\n", 1)
    sc = loads_scenario(text, "x.toml")
    assert sc.controller.excitation_share == 0.5
    with pytest.raises(ScenarioError, match=r"^controller\.excitation_share"):
        loads_scenario(text.replace("excitation_share = 0.5", "excitation_share = -1"), "x.toml")


def test_the_controller_runs_the_probing_floor_from_the_setting():
    import numpy as np

    from afdmpc import Controller
    from afdmpc.scenario import load_scenario
    from afdmpc.simulation import simulate

    scenario = load_scenario("pitch-fault").with_(steps=60)
    settings = scenario.controller.replace(kind="discriminating", rho_j="auto", excitation_share=50.0)
    ctrl = Controller(scenario.bank, settings)
    assert ctrl.excitation is not None and ctrl.excitation.share == 50.0
    with_floor = simulate(scenario, settings, noise_sigma=0.01, seed=0)
    without = simulate(scenario, settings.replace(excitation_share=None), noise_sigma=0.01, seed=0)
    rho_f = np.asarray(with_floor.extra["rho_j"])
    rho_0 = np.asarray(without.extra["rho_j"])
    declared = np.asarray(with_floor.declared)
    first = int(np.argmax(declared >= 0)) if np.any(declared >= 0) else len(declared)
    assert first < 40
    assert np.all(rho_f[first + 2:] > 0.0)  # the floor keeps probing once a mode is declared
    assert np.sum(rho_f > 0) > np.sum(rho_0 > 0)
