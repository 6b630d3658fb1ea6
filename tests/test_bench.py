"""The benchmark's two paths (fast and CVXPY + Clarabel + per-draw loop) agree; no timing asserted."""

import numpy as np

from afdmpc.bench import BenchCase, bench_case, example_bank


def test_example_bank_spans_normal_to_fault():
    bank = example_bank(4)
    assert bank.N == 4 and bank.names[0] == "normal" and bank.names[-1] == "pressure_drop"
    assert np.allclose(bank.models[0].theta, (0.6, 11.11)) and np.allclose(bank.models[-1].theta, (0.45, 5.73))


def test_fast_and_reference_paths_agree():
    row = bench_case(BenchCase(2, 10, 10, n_draws=10), episodes=1, reference_steps=4, steps=25)
    assert row["reference_steps"] == 4
    assert row["sdp_max_rel_diff"] < 1e-6
    assert row["share_objective_not_worse"] == 1.0
