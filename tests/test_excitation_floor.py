"""rho_J = "auto" with ``excitation_floor``: a probing floor under the scheduled weight once a mode
is declared (afdmpc.excitation.ExcitationScheduler)."""

import math

import numpy as np
import pytest
from factories import diagnosis_record as _diagnosis

from afdmpc.errors import SettingsError
from afdmpc.excitation import ExcitationScheduler, excitation_weight
from afdmpc.scenario import ScenarioError, loads_scenario
from afdmpc.settings import ControllerSettings

CERTAIN = _diagnosis([0.999, 0.001], declared=0, stat=[5.0, 0.0])  # reactive weight 0
UNDECIDED = _diagnosis([0.5, 0.5])  # reactive weight rho_max


def test_without_a_floor_the_schedule_is_the_reactive_one():
    plain = ExcitationScheduler(100.0)
    floor = ExcitationScheduler(100.0, floor=None)
    for d in (UNDECIDED, CERTAIN, CERTAIN):
        assert plain.weight(d) == floor.weight(d) == excitation_weight(d, 100.0)
        plain.record(1.0, 0.5)
        floor.record(1.0, 0.5)
    assert floor.weight(CERTAIN) == 0.0 and floor.floor is None


@pytest.mark.parametrize("f", (0.01, 0.25, 1.0))
def test_a_certain_diagnosis_probes_at_the_floor(f):
    s = ExcitationScheduler(1e4, floor=f)
    assert s.weight(CERTAIN) == pytest.approx(f * 1e4)
    assert s.weight(UNDECIDED) == 1e4  # undecided: full weight, with or without a floor


def test_the_reactive_part_rides_on_the_floor():
    s = ExcitationScheduler(1e4, floor=0.25)
    spread = _diagnosis([0.7, 0.3], declared=0, stat=[5.0, 0.0])  # reactive 0.6 rho_max > floor
    assert s.weight(spread) == pytest.approx(0.6e4)
    faint = _diagnosis([0.95, 0.05], declared=0, stat=[5.0, 0.0])  # reactive 0.1 rho_max < floor
    assert s.weight(faint) == pytest.approx(0.25e4)
    assert s.weight(CERTAIN) == pytest.approx(0.25e4)


def test_the_floor_is_not_paid_before_a_declaration_nor_while_the_account_is_overdrawn():
    # undeclared but almost certain probabilities: the reactive weight is small, no floor
    undeclared = _diagnosis([0.999, 0.001], declared=None, stat=[0.0, 0.0], threshold=0.0)
    s = ExcitationScheduler(1e4, floor=0.5)
    assert s.weight(undeclared) == 0.0
    s = ExcitationScheduler(1e4, budget=1.0, memory=1, floor=0.5)
    assert s.weight(CERTAIN) == pytest.approx(5e3)
    s.record(5e3, 10.0)  # a premium far above the budget: the account is overdrawn
    assert s.weight(CERTAIN) == 0.0
    weights = []
    for _ in range(20):
        weights.append(s.weight(CERTAIN))
    assert weights[-1] == pytest.approx(5e3)  # paid again once the account is back in credit


def test_the_budget_account_holds_the_total_floor_included():
    s = ExcitationScheduler(1e4, budget=1e-3, floor=0.5)
    for _ in range(400):
        rho = s.weight(CERTAIN)
        if rho > 0.0:
            s.record(rho, 1e-6 * rho * rho)  # the floor's premium is 25 times the budget
    assert s.spent <= s.budget * (s.steps + 20) + s.largest
    assert s.spent > 0.0


def test_reset_keeps_the_floor_setting():
    s = ExcitationScheduler(1e4, floor=0.3)
    s.weight(CERTAIN)
    s.record(3e3, 1.0)
    s.reset()
    assert s.floor == 0.3 and s.weight(UNDECIDED) == 1e4 and math.isnan(s.premium)


def test_settings_and_scenario_files_take_the_floor_and_name_its_mistakes():
    s = ControllerSettings(kind="discriminating", rho_j="auto", excitation_floor=0.2)
    assert s.excitation_floor == 0.2 and ControllerSettings().excitation_floor is None
    for bad in (0.0, -0.1, 1.5, float("inf"), float("nan"), "x", True):
        with pytest.raises(SettingsError, match="^excitation_floor"):
            ControllerSettings(excitation_floor=bad)
    for bad in (0.0, 2.0):
        with pytest.raises(SettingsError, match="^excitation_floor"):
            ExcitationScheduler(1.0, floor=bad)
    from importlib import resources

    text = resources.files("afdmpc").joinpath("scenarios", "pitch-fault.toml").read_text()
    text = text.replace("[controller]\n", "[controller]\nrho_j = \"auto\"\nexcitation_floor = 0.5\n", 1)
    sc = loads_scenario(text, "x.toml")
    assert sc.controller.excitation_floor == 0.5
    for bad in ("-1", "1.5"):
        with pytest.raises(ScenarioError, match=r"^controller\.excitation_floor"):
            loads_scenario(text.replace("excitation_floor = 0.5", f"excitation_floor = {bad}"), "x.toml")


def test_the_controller_probes_at_the_floor_once_a_mode_is_declared():
    from afdmpc import Controller
    from afdmpc.scenario import load_scenario
    from afdmpc.simulation import simulate

    scenario = load_scenario("pitch-fault").with_(steps=60)
    settings = scenario.controller.replace(kind="discriminating", rho_j="auto", excitation_floor=0.25, n_draws=20)
    ctrl = Controller(scenario.bank, settings)
    assert ctrl.excitation is not None and ctrl.excitation.floor == 0.25
    with_floor = simulate(scenario, settings, noise_sigma=0.01, seed=0)
    without = simulate(scenario, settings.replace(excitation_floor=None), noise_sigma=0.01, seed=0)
    rho_f = np.asarray(with_floor.extra["rho_j"])
    rho_0 = np.asarray(without.extra["rho_j"])
    rho_max = with_floor.meta["rho_j_max"]
    declared = np.asarray(with_floor.declared)
    assert np.any(declared >= 0)
    first = int(np.argmax(declared >= 0))
    assert first < 40
    # the weight of a step is scheduled from the diagnosis before it, declared at the step before
    assert np.all(rho_f[first + 1:] >= 0.25 * rho_max * (1 - 1e-12))
    assert np.sum(rho_f > 0) > np.sum(rho_0 > 0)
