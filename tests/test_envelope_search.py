"""The line search along the upper envelope (many pieces): afdmpc.solvers.randomization._search_envelope.

The walk must find the minimum of the pairwise search (every crossing of two pieces), which is
exact, on lines with many pieces; its value is always the true value at its point.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numba.core.event import install_recorder

from afdmpc.solvers import randomization
from afdmpc.solvers.problem import DiscriminationProblem

R: Any = randomization  # the compiled kernels (numba's dispatchers take any arguments)
SEP_TOL = R.SEPARATION_TOL


def random_line(rng, K, L, kind):
    """Coefficients of K pieces and L separation constraints along one line, and a finite interval."""
    if kind in ("mixed", "convex", "concave"):
        if kind == "mixed":
            alpha = rng.standard_normal(K)
        elif kind == "convex":
            alpha = np.abs(rng.standard_normal(K))
        else:  # mostly concave, a few convex
            alpha = -np.abs(rng.standard_normal(K)) + 0.3 * (rng.uniform(size=K) < 0.2)
        beta = 3.0 * rng.standard_normal(K)
        gamma = rng.standard_normal(K)
    elif kind == "common":  # every piece through one point (many-fold crossings), half of them twice
        c = rng.uniform(-1.0, 1.0)
        alpha = rng.integers(-3, 4, K).astype(float)
        slope = rng.integers(-5, 6, K).astype(float)
        alpha[K // 2:] = alpha[:K - K // 2]
        slope[K // 2:] = slope[:K - K // 2]
        beta = slope - 2.0 * alpha * c
        gamma = alpha * c * c - slope * c + 1.0
    else:  # small integers: exact ties, tangencies, linear differences
        alpha = rng.integers(-2, 3, K).astype(float)
        beta = rng.integers(-4, 5, K).astype(float)
        gamma = rng.integers(-3, 4, K).astype(float)
    sigma = rng.standard_normal(L)
    tau = rng.standard_normal(L)
    omega = rng.uniform(0.0, 2.0, L)
    return alpha, beta, gamma, -rng.uniform(0.1, 3.0), rng.uniform(0.1, 3.0), sigma, tau, omega


def work(K):
    return np.empty(K), np.empty(K), np.empty(K)


def grid_minimum(alpha, beta, gamma, a_lo, a_hi, sigma, tau, omega, points=20_001):
    a = np.linspace(a_lo, a_hi, points)[:, None]
    f = ((alpha[None] * a + beta[None]) * a + gamma[None]).max(axis=1)
    if sigma.size:
        feasible = np.all((sigma[None] * a + tau[None]) * a + omega[None] >= 1.0 - SEP_TOL, axis=1)
        f = np.where(feasible, f, np.inf)
    return float(f.min())


@pytest.mark.parametrize("K", [80, 200, 400])
@pytest.mark.parametrize("L", [0, 3])
def test_envelope_walk_finds_the_pairwise_minimum(K, L):
    rng = np.random.default_rng(1000 * K + L)
    kinds = ("mixed", "convex", "concave", "common", "integer")
    equal = total = 0
    for kind in kinds:
        for _ in range(12):
            line = random_line(rng, K, L, kind)
            a_env, f_env = R._search_envelope(*line, SEP_TOL, *work(K))
            a_pair, f_pair = R._search_one(*line, SEP_TOL, *work(K))
            total += 1
            if f_pair == np.inf:
                assert f_env == np.inf
                equal += 1
                continue
            # the walk's value is f at its point, exactly
            assert f_env == R._value(a_env, line[3], line[4], *line[:3], *line[5:], SEP_TOL)
            scale = max(1.0, abs(f_pair))
            # the pairwise search is exact: nothing feasible is lower
            assert f_env >= f_pair - 1e-12 * scale
            equal += abs(f_env - f_pair) <= 1e-12 * scale
            # and no point of a dense grid is lower than the walk's minimum
            assert grid_minimum(*line) >= f_env - 1e-12 * scale
    assert equal == total


def test_minimum_at_a_separation_root_is_found():
    # convex pieces all lowest near 0; a^2 >= 1 cuts out (-1, 1): the minimum is at a = -1 or a = 1
    rng = np.random.default_rng(3)
    K = 60
    alpha = rng.uniform(0.5, 2.0, K)
    beta = 0.1 * rng.standard_normal(K)
    gamma = rng.standard_normal(K)
    sigma, tau, omega = np.array([1.0]), np.array([0.0]), np.array([0.0])
    a, f = R._search_envelope(alpha, beta, gamma, -3.0, 2.5, sigma, tau, omega, SEP_TOL, *work(K))
    assert abs(a) == pytest.approx(1.0, abs=1e-12)
    assert f == R._value(a, -3.0, 2.5, alpha, beta, gamma, sigma, tau, omega, SEP_TOL)
    assert (a, f) == R._search_one(alpha, beta, gamma, -3.0, 2.5, sigma, tau, omega, SEP_TOL, *work(K))


def test_minimum_at_a_breakpoint_and_at_a_stationary_point():
    # 0.2 |a - 0.3| as the maximum of 41 lines through (0.3, 0): the minimum is their kink at 0.3
    slopes = np.linspace(-0.2, 0.2, 41)
    none = np.zeros(0)
    a, f = R._search_envelope(np.zeros(41), slopes, -0.3 * slopes, -3.0, 3.0, none, none, none, SEP_TOL, *work(41))
    assert a == pytest.approx(0.3, abs=1e-12) and abs(f) < 1e-12
    # (a + 1.2)^2 + 1 above all of them: the minimum is its stationary point
    alpha = np.concatenate([np.zeros(41), [1.0]])
    beta = np.concatenate([slopes, [2.4]])
    gamma = np.concatenate([-0.3 * slopes, [2.44]])
    a, f = R._search_envelope(alpha, beta, gamma, -3.0, 3.0, none, none, none, SEP_TOL, *work(42))
    assert a == pytest.approx(-1.2, abs=1e-12) and f == pytest.approx(1.0, abs=1e-12)
    assert (a, f) == R._search_one(alpha, beta, gamma, -3.0, 3.0, none, none, none, SEP_TOL, *work(42))


@pytest.mark.parametrize("a_lo, a_hi", [(-np.inf, 2.0), (-1.0, np.inf), (-np.inf, np.inf)])
def test_infinite_interval_falls_back_to_the_pairwise_search(a_lo, a_hi):
    rng = np.random.default_rng(5)
    K = 50
    alpha = np.abs(rng.standard_normal(K))  # convex: the minimum exists on an infinite interval
    beta = rng.standard_normal(K)
    gamma = rng.standard_normal(K)
    args = (alpha, beta, gamma, a_lo, a_hi, np.zeros(0), np.zeros(0), np.zeros(0), SEP_TOL)
    a, f = R._search_envelope(*args, *work(K))
    assert np.isfinite(f)
    assert (a, f) == R._search_one(*args, *work(K))


def test_non_finite_coefficients_and_empty_interval():
    rng = np.random.default_rng(6)
    K = 50
    alpha, beta, gamma = rng.standard_normal((3, K))
    beta[7] = np.nan
    args = (alpha, beta, gamma, -1.0, 1.0, np.zeros(0), np.zeros(0), np.zeros(0), SEP_TOL)
    assert R._search_envelope(*args, *work(K)) == R._search_one(*args, *work(K))
    empty = (alpha, beta, gamma, 1.0, -1.0, np.zeros(0), np.zeros(0), np.zeros(0), SEP_TOL)
    assert R._search_envelope(*empty, *work(K)) == (0.0, np.inf)


def test_search_dispatches_on_the_number_of_pieces():
    rng = np.random.default_rng(7)
    for K in (R.ENVELOPE_MIN_PIECES, R.ENVELOPE_MIN_PIECES + 1):
        line = random_line(rng, K, 2, "mixed")
        expected = (R._search_envelope if K > R.ENVELOPE_MIN_PIECES else R._search_one)(*line, SEP_TOL, *work(K))
        assert R._search(*line, SEP_TOL, *work(K)) == expected


def bank_problem(rng, n=4, K=60, L=0):
    """A random problem with many terms (as a bank of models gives)."""
    M = rng.standard_normal((n, n))
    terms = []
    for _ in range(K):
        B = rng.standard_normal((n, n))
        terms.append((B.T @ B * rng.uniform(0.2, 2.0), rng.standard_normal(n), rng.standard_normal()))
    separation = []
    for _ in range(L):
        B = rng.standard_normal((n, n))
        separation.append((B.T @ B, 0.1 * rng.standard_normal(n), rng.uniform(-1.0, 0.5)))
    return DiscriminationProblem(Q_J=M.T @ M, q_J=rng.standard_normal(n), terms=terms, Q_c=np.eye(n) / 1.5,
                                 q_c=rng.uniform(-0.3, 0.3, n), separation=separation)


def relaxation(rng, n):
    phi = rng.uniform(-0.5, 0.5, n)
    F = rng.standard_normal((n, 3)) * 0.5
    U = np.empty((n + 1, n + 1))
    U[:n, :n] = np.outer(phi, phi) + F @ F.T
    U[:n, n] = phi
    U[n, :n] = phi
    U[n, n] = 1.0
    return U


@pytest.mark.parametrize("L", [0, 2])
def test_randomize_with_many_terms_agrees_with_the_reference(L):
    rng = np.random.default_rng(11 + L)
    problem = bank_problem(rng, K=60, L=L)
    U = relaxation(rng, problem.n)
    fast = R.randomize(problem, U, 12, 3)
    slow = R.randomize_reference(problem, U, 12, 3)
    assert fast.n_feasible_draws == slow.n_feasible_draws
    assert np.allclose(fast.objectives, slow.objectives, rtol=1e-12, atol=1e-12)
    assert fast.objective == pytest.approx(slow.objective, rel=1e-12, abs=1e-12)


def test_the_envelope_path_is_compiled_with_the_small_one():
    """A warm-up on a small problem (as the controller's) compiles the walk too: a first call
    with many pieces compiles nothing."""
    rng = np.random.default_rng(13)
    small = bank_problem(rng, K=3)
    R.randomize(small, relaxation(rng, small.n), 3, 0)
    R.LineData(small).line_minimum(np.zeros(small.n), np.ones(small.n))
    big = bank_problem(rng, K=R.ENVELOPE_MIN_PIECES + 20)
    kernels = (R._search_lines, R._line_minimum_at, R._search, R._search_envelope, R._search_one)
    before = [len(k.overloads) for k in kernels]
    with install_recorder("numba:compile") as recorder:
        R.randomize(big, relaxation(rng, big.n), 5, 0)
        R.LineData(big).line_minimum(np.zeros(big.n), np.ones(big.n))
    assert not recorder.buffer
    assert [len(k.overloads) for k in kernels] == before


def test_the_order_of_two_pieces_is_never_both_ways():
    # h_j above h_k just right of a, and h_k above h_j: never both (the walk could not settle)
    rng = np.random.default_rng(17)
    for _ in range(20_000):
        c2, c1, c0 = rng.standard_normal(3) * rng.choice([0.0, 1e-16, 1.0], 3)
        a = rng.choice([0.0, rng.standard_normal()])
        above, x = R._overtakes(c2, c1, c0, a)
        below, y = R._overtakes(-c2, -c1, -c0, a)
        assert not (above and below)
        assert above or np.isnan(x) or x > a
        assert below or np.isnan(y) or y > a


def test_a_line_flat_to_rounding_with_ties_at_its_start():
    # a refinement's step near convergence (numbers of a bank of 4 models): at a = 0 the concave
    # piece 0 and the convex piece 1 agree to an ulp (1 above) and their slopes to rounding (0's
    # larger); 1 stays above 0 (their difference has no root) and its minimum near a = 1 is the
    # line's.  A walk that took 0 on top by its slope missed it and returned a = 0.
    rng = np.random.default_rng(19)
    K = 40
    alpha = np.concatenate([[-4.137089490668435e-07, 1.0382190038394073e-07, 0.0], 1e-7 * rng.standard_normal(K - 3)])
    beta = np.concatenate([[-2.0764514446190718e-07, -2.0764514536096997e-07, 5.163388184368683e-04],
                           1e-4 * rng.standard_normal(K - 3)])
    gamma = np.concatenate([[-1.7730139902066646, -1.7730139902066644, -1.786018509657604],
                            -3.0 + 0.1 * rng.standard_normal(K - 3)])
    none = np.zeros(0)
    args = (alpha, beta, gamma, -0.0, 457.18958757751454, none, none, none, SEP_TOL)
    a_env, f_env = R._search_envelope(*args, *work(K))
    a_pair, f_pair = R._search_one(*args, *work(K))
    assert a_pair == pytest.approx(1.0, abs=1e-3)
    assert f_pair < gamma[1] - 1e-7
    assert f_env == pytest.approx(f_pair, rel=1e-15, abs=0.0)
    assert a_env == pytest.approx(a_pair, abs=1e-3)
    assert f_env == R._value(a_env, *args[3:5], *args[:3], *args[5:8], SEP_TOL)
