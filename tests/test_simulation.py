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


@pytest.mark.parametrize("scenario", ["pitch-fault", "pitch-fault-mismatch"])
def test_discriminating_mpc_as_in_figs_4_and_6(runs, scenario):
    """Fig. 4/6 and issue 3: the mode is clear before 0.5 s and after 0.6 s, the V_M stay apart."""
    traj = runs[scenario, "discriminating"]
    assert _share(traj, "normal", 0.1, 0.5) >= 0.95
    assert _share(traj, "pressure_drop", 0.6, 1.0) >= 0.95
    assert _separation(traj) >= 10 * _separation(runs[scenario, "plain"])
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
