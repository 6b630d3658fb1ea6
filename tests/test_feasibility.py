"""Tests of afdmpc.feasibility: the exact sets of Figs. 1 and 2 and the thresholds the text quotes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from afdmpc.errors import SettingsError
from afdmpc.feasibility import (
    FIG1,
    FIG2,
    FeasibilityExample,
    current_window_set,
    feasible_intervals,
    feasible_region,
    infeasible_previous_inputs,
    next_window_set,
    paper_figures,
    thresholds,
    window_value,
)


def member(intervals, x):
    return any(lo <= x <= hi for lo, hi in intervals)


def brute_force(example: FeasibilityExample, n: int = 301, margin: float = 1e-9):
    """Dense check from the definitions: (v, a) on a grid, u(t+1) on a grid holding both bounds.

    Returns the grid, the feasibility of every pair, and a mask of pairs whose constraint values
    are not within ``margin`` of 1 (where membership is decided without round-off doubts).
    """
    # a grid offset from round numbers so that no point lands on a boundary by design
    v = np.linspace(example.u_min, example.u_max, n) + 1e-7 * (example.u_max - example.u_min)
    v = np.clip(v, example.u_min, example.u_max)
    a = v.copy()
    b = np.linspace(example.u_min, example.u_max, n)
    V, A = np.meshgrid(v, a, indexing="ij")
    current = window_value(example, V, A)  # V_D([u(t-1), u(t)])
    ok = current >= 1.0
    clear = np.abs(current - 1.0) > margin
    if example.constraint == "all":
        nxt = window_value(example, a[:, None], b[None, :]).max(axis=1)  # max over u(t+1)
        ok &= (nxt >= 1.0)[None, :]
        clear &= (np.abs(nxt - 1.0) > margin)[None, :]
    return v, a, ok, clear


def assert_sets(actual, expected, atol=1e-14):
    assert len(actual) == len(expected), (actual, expected)
    if expected:
        np.testing.assert_allclose(np.array(actual), np.array(expected), rtol=0, atol=atol)


def exact_membership(example, v, a):
    sets = feasible_intervals(example, v)
    return np.array([[member(s, x) for x in a] for s in sets])


# -- the values quoted in the text ------------------------------------------------------------------
def test_fig1_threshold():
    th = thresholds(FIG1)
    # max over u in [-1, 1] of 1.45 v^2 - 1.44 u v + 0.64 u^2 is 1.45 v^2 + 1.44 |v| + 0.64 = 1
    # at |v| = 0.6 / 2.9 = 6/29
    assert th.next_window_threshold == pytest.approx(0.2069, abs=1e-4)
    assert th.next_window_threshold == pytest.approx(6 / 29, abs=1e-14)
    assert len(th.infeasible_previous) == 1
    lo, hi = th.infeasible_previous[0]
    assert lo == pytest.approx(-6 / 29, abs=1e-14) and hi == pytest.approx(6 / 29, abs=1e-14)
    # |u(t-1)| < 0.2069: no feasible u(t); |u(t-1)| >= 0.2069: some
    for v in [-0.2068, -0.1, 0.0, 0.15, 0.2068]:
        assert feasible_intervals(FIG1, v) == [()]
    for v in [-1.0, -0.207, 0.207, 0.5, 1.0]:
        assert feasible_intervals(FIG1, v)[0] != ()


def test_fig1_with_constraint_12():
    ex = FIG1.with_constraint("all")
    th = thresholds(ex)
    assert th.next_window_threshold == pytest.approx(0.2069, abs=1e-4)
    lo_band, hi_band = th.next_window_set
    assert lo_band == pytest.approx((-1.0, -6 / 29), abs=1e-14)
    assert hi_band == pytest.approx((6 / 29, 1.0), abs=1e-14)
    # (12) imposes |u(t)| >= 0.2069, hence a feasible u(t+1) at the next step, for every
    # reachable u(t-1) (recursive feasibility of this example)
    for v in np.linspace(6 / 29, 1.0, 200):
        for s in (v, -v):
            sets = feasible_intervals(ex, s)[0]
            assert sets != ()
            assert all(abs(x) >= 6 / 29 - 1e-12 for iv in sets for x in iv)


def test_fig2_threshold():
    th = thresholds(FIG2)
    # V_D([u, 0]) = 3.06 u^2 >= 1 (u(t+1) = 0 maximises for u >= 0.3)
    assert th.next_window_threshold == pytest.approx(0.5717, abs=1e-4)
    assert th.next_window_threshold == pytest.approx(1 / math.sqrt(3.06), abs=1e-14)
    assert_sets(th.next_window_set, ((1 / math.sqrt(3.06), 1.0),))
    # choosing u(t) = 0.5717 leaves no feasible input at t + 1
    assert feasible_intervals(FIG2, 1 / math.sqrt(3.06))[0] == ()
    assert member(th.infeasible_previous, 0.5717)
    # the closed form of the dead zone: q(v, 0.5717) = 1 at 3.06 v^2 - 2.7*0.5717 v - (1 - 0.81*0.5717^2) = 0
    u1 = 1 / math.sqrt(3.06)
    c = 1 - 0.81 * u1**2
    v_star = (2.7 * u1 + math.sqrt((2.7 * u1) ** 2 + 4 * 3.06 * c)) / (2 * 3.06)
    assert_sets(th.infeasible_previous, ((0.0, v_star),), atol=1e-12)
    # every feasible u(t) satisfies u(t) >= 0.5717
    for v in np.linspace(0, 1, 101):
        for lo, _ in feasible_intervals(FIG2, v)[0]:
            assert lo >= 0.5717 - 1e-4


def test_fig2_examples_of_sets():
    # u(t-1) = 1: q(1, u) = 3.06 - 2.7 u + 0.81 u^2 >= 1 for every u <= 1.18, so [0.5717, 1]
    assert_sets(feasible_intervals(FIG2, 1.0)[0], ((1 / math.sqrt(3.06), 1.0),))
    # (11) alone with the same data: no band from the window u_{D,1}
    assert_sets(feasible_intervals(FIG2.with_constraint("next"), 1.0)[0], ((0.0, 1.0),))
    assert current_window_set(FIG2, 0.0) == ()


# -- membership against a dense brute force --------------------------------------------------------------
@pytest.mark.parametrize("example", [FIG1, FIG2, FIG1.with_constraint("all"), FIG2.with_constraint("next")],
                         ids=["fig1", "fig2", "fig1-12", "fig2-11"])
def test_exact_sets_agree_with_brute_force(example):
    v, a, ok, clear = brute_force(example)
    exact = exact_membership(example, v, a)
    assert clear.mean() > 0.99
    np.testing.assert_array_equal(exact[clear], ok[clear])
    # the dead zone: no feasible a on the whole grid row (decided rows only)
    dead = infeasible_previous_inputs(example)
    for j in range(v.size):
        if clear[j].all():
            assert (not ok[j].any()) == member(dead, v[j]), v[j]


matrices = st.lists(st.floats(-2.0, 2.0, allow_nan=False), min_size=4, max_size=4).filter(
    lambda x: abs(x[0]) + abs(x[2]) > 0.05 and abs(x[1]) + abs(x[3]) > 0.05
)


@settings(max_examples=30, deadline=None)
@given(
    entries=matrices,
    lo=st.floats(-1.5, 0.5),
    width=st.floats(0.2, 2.0),
    constraint=st.sampled_from(["next", "all"]),
)
def test_random_examples_agree_with_brute_force(entries, lo, width, constraint):
    example = FeasibilityExample("random", np.reshape(entries, (2, 2)), lo, lo + width, constraint)
    v, a, ok, clear = brute_force(example, n=81, margin=1e-8)
    exact = exact_membership(example, v, a)
    np.testing.assert_array_equal(exact[clear], ok[clear])
    # every set lies in the bounds, sorted and disjoint
    for sets in feasible_intervals(example, v):
        for (_, hi1), (lo2, _) in zip(sets, sets[1:], strict=False):
            assert hi1 < lo2
        for lo_i, hi_i in sets:
            assert example.u_min <= lo_i <= hi_i <= example.u_max
    for lo_i, hi_i in next_window_set(example):
        assert example.u_min <= lo_i <= hi_i <= example.u_max


# -- drawing data ------------------------------------------------------------------------------------
@pytest.mark.parametrize("example", [FIG1, FIG2])
def test_feasible_region_curves(example):
    region = feasible_region(example, n_points=401)
    assert region.u_prev.shape == (401,)
    assert region.u_prev[0] == example.u_min and region.u_prev[-1] == example.u_max
    assert region.lower.shape == region.upper.shape == (401, region.lower.shape[1])
    for j, sets in enumerate(region.intervals):
        finite = np.isfinite(region.lower[j])
        assert finite.sum() == len(sets)
        np.testing.assert_array_equal(region.lower[j, : len(sets)], [s[0] for s in sets])
        np.testing.assert_array_equal(region.upper[j, : len(sets)], [s[1] for s in sets])
    for root in (region.root_low, region.root_high):
        ok = np.isfinite(root)
        np.testing.assert_allclose(window_value(example, region.u_prev[ok], root[ok]), 1.0, atol=1e-12)
    # every finite boundary of a piece lies on a root curve, on a bound, or on the band of (12)
    bands = [x for iv in region.next_window_set for x in iv]
    for j in range(401):
        for x in np.r_[region.lower[j], region.upper[j]]:
            if np.isfinite(x):
                candidates = [example.u_min, example.u_max, region.root_low[j], region.root_high[j], *bands]
                assert np.nanmin(np.abs(np.array(candidates) - x)) < 1e-12


# -- validation -------------------------------------------------------------------------------------
def test_validation():
    with pytest.raises(SettingsError, match="^matrix"):
        FeasibilityExample("x", np.eye(3), -1, 1, "next")
    with pytest.raises(SettingsError, match="^matrix"):
        FeasibilityExample("x", [[1.0, 0.0], [1.0, 0.0]], -1, 1, "next")
    with pytest.raises(SettingsError, match="^u_min"):
        FeasibilityExample("x", np.eye(2), 1, 1, "next")
    with pytest.raises(SettingsError, match="^constraint"):
        FeasibilityExample("x", np.eye(2), -1, 1, "soft")
    with pytest.raises(SettingsError, match="^u_prev"):
        feasible_intervals(FIG1, [np.nan])
    with pytest.raises(SettingsError, match="^n_points"):
        feasible_region(FIG1, n_points=1)


def test_paper_figures_for_the_report():
    figures = paper_figures(n_points=101)
    assert set(figures) == {"fig1", "fig2"}
    fig1, fig2 = figures["fig1"], figures["fig2"]
    assert fig1.title.startswith("Fig. 1") and fig2.title.startswith("Fig. 2")
    np.testing.assert_allclose(sorted(fig1.thresholds.values()), [-6 / 29, 6 / 29], atol=1e-14)
    np.testing.assert_allclose(sorted(fig1.previous_thresholds.values()), [-6 / 29, 6 / 29], atol=1e-14)
    np.testing.assert_allclose(list(fig2.thresholds.values()), [1 / math.sqrt(3.06)], atol=1e-14)
    assert list(fig2.previous_thresholds.values()) == pytest.approx([0.8035], abs=1e-4)
    cols = fig2.columns()
    assert all(len(c) == 101 for c in cols.values())
    summary = fig1.summary()
    json.dumps(summary)
    assert summary["next_window_threshold"] == pytest.approx(0.2069, abs=1e-4)
    assert FIG1.with_constraint("all").title.startswith("fig1: feasible u(t) under (12)")
