"""After the warm-up, a discriminating run compiles (or loads from the cache) no kernel (issue 10.1)."""

from __future__ import annotations

from numba.core.registry import CPUDispatcher

import afdmpc
from afdmpc.solvers import randomization, refine, sdp_fast
from afdmpc.solvers.sdp_fast import certificate, clock, ipm, layout, linalg, operators

MODULES = (randomization, refine, ipm, certificate, linalg, operators, layout, clock)


def signatures() -> dict[tuple[str, str], set[str]]:
    return {(m.__name__, name): set(map(str, f.signatures))
            for m in MODULES for name, f in vars(m).items() if isinstance(f, CPUDispatcher)}


def test_no_kernel_is_compiled_inside_a_discriminating_run():
    sdp_fast.warm_up()
    before = signatures()
    scenario = afdmpc.load_scenario("pitch-fault").with_(steps=100)  # k = 18, 32 and 60 took new paths
    afdmpc.simulate(scenario, scenario.controller.replace(kind="discriminating"))
    after = signatures()
    new = {key: sigs - before.get(key, set()) for key, sigs in after.items() if sigs - before.get(key, set())}
    assert not new, f"compiled inside the loop: {new}"


def test_no_kernel_is_compiled_by_constraint_generation_after_the_warm_up():
    """A bank of four models (K = 60 terms): the working sets, the checkpoint and the resumed
    subproblem, with and without the memory of active rows, reuse the warm-up's kernels."""
    from afdmpc.bench import bank_scenario
    from afdmpc.controller import Controller
    from afdmpc.solvers.discrimination_solver import WorkingSetMemory, solve_discrimination

    sdp_fast.warm_up()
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
    after = signatures()
    new = {key: sigs - before.get(key, set()) for key, sigs in after.items() if sigs - before.get(key, set())}
    assert not new, f"compiled inside the loop: {new}"
    assert sum("constraint generation" in m for m in messages) > 20
