"""Whether a step under ``time_budget_ms`` ends by its deadline.

Run ``python benchmarks/deadline.py [--steps 300] [--budgets 8 3 1] [--scenarios pitch-fault
quadruple-tank pitch-multifault]``.

For each built-in scenario (the discriminating controller; ``rho_j = "auto"`` on
``pitch-multifault``, as its guide runs it) and each budget, one closed-loop run after a short
warm-up run: the step time's median, 99th percentile and maximum in ms, the largest overrun of
the budget (the maximum less the budget; negative when every step ended in time), the share of
the steps that ended past the budget, and the share whose nonconvex solve was cut
(``time_limit``).  Set ``OPENBLAS_NUM_THREADS=1`` (small dense matrices).
"""

from __future__ import annotations

import argparse

import numpy as np
from threadpoolctl import threadpool_limits

from afdmpc.scenario import load_scenario
from afdmpc.simulation import simulate

RHO_J = {"pitch-multifault": "auto"}


def run(name: str, budget_ms: float, steps: int, seed: int = 1) -> dict:
    scenario = load_scenario(name).with_(steps=steps)
    settings = scenario.controller.replace(kind="discriminating", time_budget_ms=budget_ms)
    if name in RHO_J:
        settings = settings.replace(rho_j=RHO_J[name])
    simulate(scenario, settings, steps=20, seed=seed + 1000)  # compile and warm the caches
    traj = simulate(scenario, settings, steps=steps, seed=seed)
    t = np.asarray(traj.step_ms, dtype=float)
    cut = float(np.mean(np.asarray(traj.status) == "time_limit"))
    return {"scenario": name, "budget_ms": budget_ms, "median_ms": float(np.median(t)),
            "p99_ms": float(np.percentile(t, 99)), "max_ms": float(t.max()),
            "overrun_ms": float(t.max() - budget_ms), "late_share": float(np.mean(t > budget_ms)),
            "cut_share": float(cut)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--budgets", type=float, nargs="+", default=[8.0, 3.0, 1.0])
    parser.add_argument("--scenarios", nargs="+", default=["pitch-fault", "quadruple-tank", "pitch-multifault"])
    args = parser.parse_args(argv)
    head = (f"{'scenario':18s} {'budget ms':>9s} {'median ms':>9s} {'p99 ms':>8s} {'max ms':>8s} "
            f"{'overrun ms':>10s} {'late':>6s} {'cut':>6s}")
    print(head)
    print("-" * len(head))
    with threadpool_limits(1):
        for name in args.scenarios:
            for budget in args.budgets:
                r = run(name, budget, args.steps)
                print(f"{name:18s} {budget:9.2f} {r['median_ms']:9.3f} {r['p99_ms']:8.3f} {r['max_ms']:8.3f} "
                      f"{r['overrun_ms']:10.3f} {r['late_share']:6.3f} {r['cut_share']:6.3f}", flush=True)
    print("(one closed-loop run per row; late = share of steps past the budget, cut = share of steps whose "
          "nonconvex solve the deadline cut)")


if __name__ == "__main__":
    main()
