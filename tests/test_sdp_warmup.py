"""After the warm-up, a run compiles (or loads from the cache) no kernel (issue 10.1).

Each check runs in a new interpreter: in the test session, kernels compiled by earlier tests would
hide a specialisation the warm-up misses.  The controller is built (its warm-up runs) before the
compiled kernels are listed; then the whole run must add no specialisation to any of them.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from numba.core.registry import CPUDispatcher

import afdmpc
from afdmpc import identification_kernels
from afdmpc.solvers import multistart, randomization, refine, warm_start
from afdmpc.solvers.sdp_fast import certificate, clock, generation, ipm, layout, linalg, operators

MODULES = (randomization, refine, multistart, warm_start, identification_kernels, ipm, certificate, generation, linalg,
           operators, layout, clock)


def signatures() -> dict[tuple[str, str], set[str]]:
    return {(m.__name__, name): set(map(str, f.signatures))
            for m in MODULES for name, f in vars(m).items() if isinstance(f, CPUDispatcher)}


def _assert_nothing_new(before: dict[tuple[str, str], set[str]]) -> None:
    after = signatures()
    new = {key: sigs - before.get(key, set()) for key, sigs in after.items() if sigs - before.get(key, set())}
    assert not new, f"compiled inside the loop: {new}"


def check_run(name: str, steps: int, **controller) -> None:
    from afdmpc.controller import Controller

    scenario = afdmpc.load_scenario(name).with_(steps=steps)
    settings = scenario.controller.replace(**controller)
    built = Controller(scenario.bank, settings)
    before = signatures()
    afdmpc.simulate(scenario, controller=built)
    _assert_nothing_new(before)


def check_constraint_generation() -> None:
    from afdmpc.bench import bank_scenario
    from afdmpc.controller import Controller
    from afdmpc.solvers.discrimination_solver import WorkingSetMemory, solve_discrimination

    scenario = bank_scenario(4, 10, 10, steps=40, noise=0.005)
    afdmpc.simulate(scenario, steps=3)  # the controller's own warm-up, and the first steps
    before = signatures()
    memory = WorkingSetMemory()
    messages = []

    def with_memory(problem, **kw):
        res = solve_discrimination(problem, memory=memory, **kw)
        messages.append(res.info.sdp_message or "")
        return res

    afdmpc.simulate(scenario)
    afdmpc.simulate(scenario, controller=Controller(scenario.bank, scenario.controller, solve_fn=with_memory))
    _assert_nothing_new(before)
    assert sum("constraint generation" in m for m in messages) > 20


def _in_new_process(call: str) -> None:
    code = f"import runpy; runpy.run_path({str(Path(__file__))!r}, run_name='warmup_check')[{call.split('(')[0]!r}]" \
           f"({call.split('(', 1)[1]}"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-4000:]


@pytest.mark.parametrize("call", [
    "check_run('pitch-fault', 100, kind='discriminating')",  # k = 18, 32 and 60 took new paths
    "check_run('pitch-fault', 60, kind='discriminating', time_budget_ms=8.0, branch_bound='always')",
    "check_run('pitch-fault-vicinity', 40, kind='discriminating')",
    "check_run('pitch-multifault', 80)",
    "check_run('quadruple-tank', 30)",
])
def test_no_kernel_is_compiled_inside_a_run(call):
    _in_new_process(call)


def test_no_kernel_is_compiled_by_constraint_generation_after_the_warm_up():
    """A bank of four models (K = 60 terms): the working sets, the checkpoint and the resumed
    subproblem, with and without the memory of active rows, reuse the warm-up's kernels."""
    _in_new_process("check_constraint_generation()")


def check_heap_frozen() -> None:
    import gc

    from afdmpc.controller import Controller

    scenario = afdmpc.load_scenario("pitch-fault")
    assert gc.get_freeze_count() == 0
    Controller(scenario.bank, scenario.controller.replace(kind="discriminating"))
    assert gc.get_freeze_count() > 10_000  # imports and warm-up in the permanent generation


def test_the_warm_up_freezes_the_heap_so_a_full_collection_stays_short():
    _in_new_process("check_heap_frozen()")
