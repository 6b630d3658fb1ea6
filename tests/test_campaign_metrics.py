"""Campaign metrics on the diagnosis's declared modes: per switch, false alarms, sweeps, trade-off plots."""

from __future__ import annotations

import math

import numpy as np
import pytest

pd = pytest.importorskip("pandas")
pytest.importorskip("tqdm")

from afdmpc.campaign import (  # noqa: E402
    CampaignSpec,
    combine_campaigns,
    delay_quantile,
    detection_summary,
    poisson_rate_interval,
    report_campaign,
    run_campaign,
    run_key,
    run_one,
    switch_summary,
    wilson_interval,
)
from afdmpc.diagnosis import DiagnosisSettings, diagnose  # noqa: E402
from afdmpc.errors import SettingsError  # noqa: E402
from afdmpc.fdi import DecisionKind, DecisionRule, switch_metrics  # noqa: E402


def test_wilson_interval_matches_statsmodels_values():
    # reference values of the Wilson score interval (e.g. statsmodels proportion_confint(method="wilson"))
    share, low, high = wilson_interval(0, 100)
    assert share == 0.0 and low == 0.0 and high == pytest.approx(0.036995, abs=1e-5)
    share, low, high = wilson_interval(6, 20)
    assert share == 0.3 and (low, high) == pytest.approx((0.14548, 0.51903), abs=1e-4)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_poisson_interval_is_garwood():
    rate, low, high = poisson_rate_interval(0, 1e5)
    assert rate == 0.0 and low == 0.0 and high == pytest.approx(1e4 * 3.688879 / 1e5, rel=1e-5)
    rate, low, high = poisson_rate_interval(4, 2e4)
    assert rate == 2.0 and (low, high) == pytest.approx((0.5 * 1.089865, 0.5 * 10.241589), rel=1e-5)
    assert all(math.isnan(v) for v in poisson_rate_interval(3, 0.0))


def test_delay_quantile_counts_a_missed_switch_as_infinite():
    assert delay_quantile([3, 1, 2, 4], 0.5) == 2.0
    assert delay_quantile([3, 1, 2, 4], 0.9) == 4.0
    assert delay_quantile([1, 2, np.nan, np.nan], 0.5) == 2.0
    assert delay_quantile([1, np.nan, np.nan, np.nan], 0.5) == math.inf
    assert delay_quantile([1.0] * 9 + [np.nan], 0.9) == 1.0
    assert delay_quantile([1.0] * 8 + [np.nan] * 2, 0.9) == math.inf
    assert math.isnan(delay_quantile([], 0.5))


def _rows():
    rows = []
    for controller, curve, value in (("plain", "plain", math.nan), ("dithered", "dither", 0.1),
                                     ("dithered", "dither", 0.3), ("discriminating", "rho_j", 1.0)):
        for run in range(4):
            scale = {"plain": 1.0, "dither": 1.0 + value, "rho_j": 2.0}[curve]
            delays = "nan;5.0" if (controller == "plain" and run == 0) else f"{run + 1}.0;{run + 2}.0"
            rows.append({
                "controller": controller, "curve": curve, "curve_value": value,
                "rho_j": value if curve == "rho_j" else math.nan, "noise": 0.01, "run": run,
                "dither_amplitude": value if curve == "dither" else 0.0,
                "false_alarm": controller == "plain" and run < 2, "false_alarms": 2 if controller == "plain" and run < 2
                else 0, "n_fault_free": 40, "missed_detection": False, "detection_delay": 1.0,
                "switch_modes": "1.0;2.0", "switch_delays": delays,
                "switch_accuracies": "nan;1.0" if delays.startswith("nan") else "0.9;1.0",
                "tracking_cost": scale * (1.0 + run), "tracking_cost_nominal": scale * (0.5 + run),
            })
    return pd.DataFrame(rows)


def test_detection_summary_per_cell():
    det = detection_summary(_rows(), false_alarm_mtbf=1e4)
    assert list(det["curve"]) == ["plain", "dither", "dither", "rho_j"]
    plain = det.iloc[0]
    assert plain["false_alarm_runs"] == 2 and plain["false_alarm_share"] == 0.5
    assert (plain["false_alarm_ci_low"], plain["false_alarm_ci_high"]) == pytest.approx(wilson_interval(2, 4)[1:])
    # 4 alarms in 160 fault-free samples
    assert plain["false_alarms"] == 4 and plain["fault_free_samples"] == 160
    assert plain["false_alarms_per_10k"] == pytest.approx(250.0) and plain["target_per_10k"] == 1.0
    assert plain["switches"] == 8 and plain["missed"] == 1
    # delays 5, 2,3, 3,4, 4,5 and one missed: sorted 2 3 3 4 4 5 5 inf
    assert plain["delay_median"] == 4.0 and plain["delay_p90"] == math.inf
    assert plain["accuracy_after_delay_mean"] == pytest.approx(6.7 / 7)  # the 7 detected switches
    assert plain["tracking_cost_to_plain"] == 1.0
    disc = det.iloc[3]
    assert disc["tracking_cost_to_plain"] == pytest.approx(2.0) and disc["tracking_cost_nominal_to_plain"] == 2.0
    assert disc["false_alarm_runs"] == 0 and disc["missed"] == 0 and disc["delay_median"] == 3.0
    assert det.iloc[1]["tracking_cost_to_plain"] == pytest.approx(1.1)


def test_switch_summary_per_switch():
    sw = switch_summary(_rows())
    plain = sw[sw["curve"] == "plain"]
    assert list(plain["switch"]) == [1, 2] and list(plain["mode"]) == [1.0, 2.0]
    first = plain.iloc[0]
    assert first["missed"] == 1 and first["switches"] == 4 and first["delay_median"] == 3.0
    assert first["accuracy_after_delay_mean"] == pytest.approx(0.9)
    assert plain.iloc[1]["missed"] == 0 and plain.iloc[1]["delay_median"] == 4.0


def test_spec_sweeps_have_their_own_runs_and_keys():
    spec = CampaignSpec(scenario="pitch-fault", runs=2, noise=(0.01,), controllers=("plain", "dithered"),
                        dither=0.2, dither_amplitudes=(0.1, 0.4), diagnosis={"false_alarm_mtbf": 1e3})
    runs = spec.run_list({0.01: 0.2})
    keys = [p.key for p in runs]
    assert len(keys) == len(set(keys)) == 2 * 4
    assert "dithered/amplitude=0.4/noise=0.01/run=1" in keys and "dithered/noise=0.01/run=0" in keys
    assert {p.curve for p in runs} == {"plain", "dithered", "dither"}
    assert {p.dither_amplitude for p in runs if p.curve == "dither"} == {0.1, 0.4}
    assert all(dict(p.diagnosis) == {"false_alarm_mtbf": 1e3} for p in runs)
    assert spec.as_dict()["diagnosis"] == {"false_alarm_mtbf": 1000.0}
    key = run_key("discriminating", "auto", 0.01, 0, budget=0.5)
    assert key == "discriminating/rho_j=auto/budget=0.5/noise=0.01/run=0"
    with pytest.raises(SettingsError, match=r"^diagnosis\.false_alarm_mtbf:"):
        CampaignSpec(scenario="pitch-fault", runs=1, diagnosis={"false_alarm_mtbf": 0.5})
    with pytest.raises(SettingsError, match=r"^diagnosis\.often:"):
        CampaignSpec(scenario="pitch-fault", runs=1, diagnosis={"often": 1})
    with pytest.raises(SettingsError, match=r"^dither_amplitudes:"):
        CampaignSpec(scenario="pitch-fault", runs=1, controllers=("plain",), dither_amplitudes=(0.1,))
    with pytest.raises(SettingsError, match=r"^budgets:"):
        CampaignSpec(scenario="pitch-fault", runs=1, controllers=("discriminating",), budgets=(0.1,))


def test_auto_sweeps_its_probing_floor_on_its_own_curve():
    spec = CampaignSpec(scenario="pitch-fault", runs=2, noise=(0.01,), controllers=("plain", "discriminating"),
                        rho_j=(0.5, "auto"), floors=(0.25, 0.5))
    runs = spec.run_list()
    auto = [p for p in runs if p.rho_j == "auto"]
    assert len(auto) == 4 and {p.excitation_floor for p in auto} == {0.25, 0.5}
    assert {p.curve for p in auto} == {"auto"}
    assert "discriminating/rho_j=auto/floor=0.25/noise=0.01/run=1" in {p.key for p in auto}
    assert len({p.key for p in runs}) == len(runs)
    # one floor for every auto run: a point of the auto curve; a budget alone: the budget's curve
    one = CampaignSpec(scenario="pitch-fault", runs=1, controllers=("discriminating",), rho_j=("auto",),
                       excitation_floor=0.3).run_list()
    assert [(p.excitation_floor, p.curve) for p in one] == [(0.3, "auto")]
    capped = CampaignSpec(scenario="pitch-fault", runs=1, controllers=("discriminating",), rho_j=("auto",),
                          budgets=(0.1,)).run_list()
    assert [(p.excitation_budget, p.curve) for p in capped] == [(0.1, "auto-budget")]
    for bad in ((0.0,), (1.5,), (-0.1,)):
        with pytest.raises(SettingsError, match=r"^floors:"):
            CampaignSpec(scenario="pitch-fault", runs=1, controllers=("discriminating",), rho_j=("auto",),
                         floors=bad)
    with pytest.raises(SettingsError, match=r"^floors:"):
        CampaignSpec(scenario="pitch-fault", runs=1, controllers=("discriminating",), floors=(0.5,))
    with pytest.raises(SettingsError, match=r"^floors:"):
        CampaignSpec(scenario="pitch-fault", runs=1, controllers=("discriminating",), rho_j=("auto",),
                     floors=(0.5,), budgets=(0.1,))
    with pytest.raises(SettingsError, match=r"^excitation_floor:"):
        CampaignSpec(scenario="pitch-fault", runs=1, excitation_floor=2.0)


def test_a_floor_run_applies_its_floor_and_is_labelled_by_it():
    from afdmpc.campaign.report import cell_label

    spec = CampaignSpec(scenario="pitch-fault", runs=1, noise=(0.01,), controllers=("discriminating",),
                        rho_j=("auto",), floors=(0.5,), steps=40, n_draws=10)
    row = run_one(spec.run_list()[0])
    assert row["curve"] == "auto" and row["curve_value"] == 0.5 and row["excitation_floor"] == 0.5
    assert math.isnan(row["excitation_budget"])
    assert cell_label(row) == "discriminating (auto, floor=0.5)"
    assert cell_label({"controller": "discriminating", "curve": "auto-budget", "curve_value": 0.1}) == \
        "discriminating (auto, budget=0.1)"
    assert cell_label({"controller": "discriminating", "curve": "auto", "curve_value": math.nan}) == \
        "discriminating (auto)"


def test_run_one_judges_the_diagnosis_declared_modes():
    from afdmpc.scenario import load_scenario
    from afdmpc.simulation import simulate

    spec = CampaignSpec(scenario="pitch-multifault", runs=1, noise=(0.005,), controllers=("plain",),
                        diagnosis={"false_alarm_mtbf": 1e3})
    row = run_one(spec.run_list()[0])
    sc = load_scenario("pitch-multifault")
    traj = simulate(sc, sc.controller.replace(seed=0), noise_sigma=0.005, seed=0)
    settings = DiagnosisSettings(false_alarm_mtbf=1e3)
    rule = DecisionRule(DecisionKind.DIAGNOSIS, diagnosis=settings)
    expected = switch_metrics(traj, rule, bank=sc.bank)
    assert len(expected) == 2 and row["n_switches"] == 2
    assert row["switch_delays"] == ";".join(repr(float(sw.detection_delay)) if math.isfinite(sw.detection_delay)
                                            else "nan" for sw in expected)
    assert row["switch_modes"] == ";".join(str(sw.mode) for sw in expected)
    declared = diagnose(traj, sc.bank, settings).declared
    assert row["first_detection_delay"] == expected[0].detection_delay
    assert int(np.count_nonzero(declared >= 0)) > 0
    assert row["curve"] == "plain" and math.isnan(row["curve_value"])


def test_fault_free_campaign_of_long_runs_is_cheap_and_reports_the_rate(tmp_path):
    spec = CampaignSpec(scenario="pitch-fault", runs=2, noise=(0.01,), controllers=("plain",), steps=2000,
                        fault_free=True)
    result = run_campaign(spec, tmp_path / "ff", workers=0, progress=False)
    df = result.results
    assert (df["n_switches"] == 0).all() and (df["switch_sample"] == -1).all()
    assert (df["n_fault_free"] == 2000 - 10).all()
    det = result.detection.iloc[0]
    assert det["fault_free_samples"] == 2 * 1990 and det["switches"] == 0
    assert det["target_per_10k"] == 1.0
    md = (tmp_path / "ff" / "summary.md").read_text(encoding="utf-8")
    assert "fault-free runs: the scenario's first plant phase only" in md
    assert "false alarms per 10k" in md and "![Tracking cost against false alarms](tradeoff_false_alarms.png)" in md


def test_campaign_writes_detection_tables_and_tradeoff_figures(tmp_path):
    spec = CampaignSpec(scenario="pitch-fault", runs=2, noise=(0.005, 0.02), controllers=("plain", "dithered"),
                        dither=0.2, dither_amplitudes=(0.5,), steps=80)
    out = tmp_path / "c"
    result = run_campaign(spec, out, workers=0, progress=False)
    assert result.plot_errors == {}
    for name in ("tradeoff.png", "tradeoff_false_alarms.png", "detection.csv", "switches.csv"):
        assert (out / name).exists(), name
    md = (out / "summary.md").read_text(encoding="utf-8")
    assert "| dithered (a=0.5) | 0.005 |" in md and "| dithered (a=0.2) | 0.02 |" in md
    assert md.count("![") == 5
    # the report is rebuilt from the folder alone
    (out / "summary.md").unlink()
    again = report_campaign(out)
    assert (out / "summary.md").read_text(encoding="utf-8") == again.markdown
    for column in ("runs", "missed", "switches", "false_alarms", "delay_median"):
        assert list(again.detection[column]) == list(result.detection[column]), column


def test_tradeoff_plots_one_colour_per_controller_and_curves():
    from afdmpc import plotting

    df = _rows()
    for function in (plotting.plot_tradeoff, plotting.plot_tradeoff_false_alarms):
        fig = function(df)
        colours: dict[str, set] = {}
        for ax in fig.axes:
            for line in ax.get_lines():
                label = str(line.get_label())
                for controller in ("plain", "dithered", "discriminating"):
                    if label.startswith(controller):
                        colours.setdefault(controller, set()).add(line.get_color())
        assert {k: len(v) for k, v in colours.items()} == {"plain": 1, "dithered": 1, "discriminating": 1}
        labels = {t.get_text() for t in fig.legends[0].get_texts()}
        assert "dithered, over amplitude (labels: amplitude)" in labels


def test_combine_campaigns_pairs_folders_of_the_same_seeds(tmp_path):
    from afdmpc.errors import AfdmpcError

    base = {"scenario": "pitch-fault", "runs": 2, "noise": (0.01,), "steps": 70}
    a = run_campaign(CampaignSpec(**base, controllers=("plain",)), tmp_path / "a", workers=0, progress=False)
    b = run_campaign(CampaignSpec(**base, controllers=("discriminating",), rho_j=(1e4,)), tmp_path / "b",
                     workers=0, progress=False)
    both = combine_campaigns([tmp_path / "a", tmp_path / "b"], tmp_path / "ab")
    assert len(both.results) == len(a.results) + len(b.results) == 4
    det = both.detection.set_index("curve")
    assert det.loc["plain", "tracking_cost_to_plain"] == 1.0
    # the ratio to plain is paired on the run index across the folders
    disc = b.results.set_index("run")["tracking_cost"] / a.results.set_index("run")["tracking_cost"]
    assert det.loc["rho_j", "tracking_cost_to_plain"] == pytest.approx(float(np.median(disc)))
    assert (tmp_path / "ab" / "summary.md").exists() and report_campaign(tmp_path / "ab").markdown == both.markdown
    run_campaign(CampaignSpec(**{**base, "seed": 5}, controllers=("plain",)), tmp_path / "c", workers=0,
                 progress=False)
    with pytest.raises(AfdmpcError, match=r"^seed: .* not paired"):
        combine_campaigns([tmp_path / "a", tmp_path / "c"], tmp_path / "ac")


def test_run_one_takes_the_controller_declarations_without_a_replay(monkeypatch):
    import afdmpc.diagnosis
    import afdmpc.fdi

    def no_replay(*args, **kwargs):
        raise AssertionError("the diagnosis was replayed")

    monkeypatch.setattr(afdmpc.fdi, "diagnose", no_replay)
    monkeypatch.setattr(afdmpc.diagnosis, "diagnose", no_replay)
    spec = CampaignSpec(scenario="pitch-fault", runs=1, noise=(0.01,), controllers=("plain",), fault_free=True,
                        steps=300, diagnosis={"false_alarm_mtbf": 500.0})
    row = run_one(spec.run_list()[0])
    assert row["n_fault_free"] == 290 and row["n_switches"] == 0
