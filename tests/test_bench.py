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


def _small_cases():
    from afdmpc.bench import StepCase, _bank, _builtin

    return (StepCase("plain, pitch-fault", _builtin("pitch-fault", "plain"), steps=20, quick_steps=20),
            StepCase("discriminating, N=2 T=10", _bank(2, 10, 10), steps=20, quick_steps=20,
                     reference=BenchCase(2, 10, 10, n_draws=5)))


def test_each_row_is_printed_once_in_ms(tmp_path):
    import json

    from afdmpc.bench import run_bench

    lines: list[str] = []
    rows = run_bench(json_path=str(tmp_path / "b.json"), quick=True, cases=_small_cases(),
                     out=lambda text, flush=False: lines.append(text))
    assert len(rows) == 2
    assert sum("plain, pitch-fault" in line for line in lines) == 1
    assert sum("N=2 T=10" in line for line in lines) == 1
    assert "median ms" in lines[0] and "p99 ms" in lines[0] and "max ms" in lines[0]
    for r in rows:
        assert r["median_ms"] <= r["p99_ms"] <= r["max_ms"]
    assert rows[1]["sdp_max_rel_diff"] < 1e-6
    assert json.loads((tmp_path / "b.json").read_text())["rows"][0]["case"] == "plain, pitch-fault"


def test_without_cvxpy_the_fast_rows_run_then_the_extra_is_named(monkeypatch):
    import sys

    import pytest

    from afdmpc.bench import run_bench
    from afdmpc.errors import MissingExtraError

    monkeypatch.setitem(sys.modules, "cvxpy", None)
    lines: list[str] = []
    with pytest.raises(MissingExtraError, match=r'afdmpc\[bench\]'):
        run_bench(quick=True, cases=_small_cases(), out=lambda text, flush=False: lines.append(text))
    assert any("N=2 T=10" in line for line in lines)  # the fast path of the reference case ran


def test_the_default_cases():
    from afdmpc.bench import CASES

    names = [c.name for c in CASES]
    assert names[0].startswith("plain") and any(c.fresh_process for c in CASES)
    assert "discriminating, pitch-fault-vicinity" in names
    assert {(c.reference.N, c.reference.window) for c in CASES if c.reference} == {(4, 20), (8, 10)}


def test_an_empty_compilation_cache_is_a_new_directory_and_the_default_is_untouched(monkeypatch):
    import subprocess

    from afdmpc import bench

    seen = []

    def fake_run(cmd, env=None, **kw):
        seen.append(env)

        class Done:
            returncode = 0
            stdout = "[[1.0], [2.0]]\n"
            stderr = ""
        if env is not None:
            import os
            assert os.path.isdir(env["NUMBA_CACHE_DIR"]) and not os.listdir(env["NUMBA_CACHE_DIR"])
        return Done()

    monkeypatch.setattr(subprocess, "run", fake_run)
    assert bench._fresh_process_runs("x", 3) == [[1.0], [2.0]]
    assert bench._fresh_process_runs("x", 3, empty_cache=True) == [[1.0], [2.0]]
    assert seen[0] is None and "NUMBA_CACHE_DIR" in seen[1]


def test_bench_case_filter_names_the_cases_when_nothing_matches(capsys):
    from afdmpc.cli import main

    assert main(["bench", "--case", "no such case"]) == 2
    err = capsys.readouterr().err
    assert "--case" in err and "plain, pitch-fault" in err and "Traceback" not in err
