"""How close to the global optimum each method gets along a closed-loop run (issue 3).

Runs a scenario with the discriminating controller, records the problem (13) of every step, and
solves each recorded problem with ``sdr`` (the paper's method), ``refined`` and ``global`` (SCIP).
Prints, per method: the share of steps within 1e-4 relative of the global optimum, the worst
relative gap to it, the share certified optimal by its own bound, and the median solve time.

    python benchmarks/closed_loop_quality.py [--scenario pitch-fault] [--draws 50] [--time-limit 20]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from afdmpc.controller import Controller  # noqa: E402
from afdmpc.scenario import load_scenario  # noqa: E402
from afdmpc.simulation import simulate  # noqa: E402
from afdmpc.solvers.discrimination_solver import solve_discrimination  # noqa: E402
from afdmpc.solvers.problem import SolveStatus  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="pitch-fault")
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--time-limit", type=float, default=20.0, help="SCIP time limit per problem (s)")
    ap.add_argument("--noise", type=float, default=0.0)
    ap.add_argument("--tol", type=float, default=1e-4)
    args = ap.parse_args()

    scenario = load_scenario(args.scenario)
    settings = scenario.controller.replace(kind="discriminating", n_draws=args.draws)
    problems = []

    def recording(problem, **kw):
        problems.append(problem)
        return solve_discrimination(problem, **kw)

    ctrl = Controller(scenario.bank, settings, solve_fn=recording)
    simulate(scenario, controller=ctrl, noise_sigma=args.noise)
    print(f"{args.scenario}: {len(problems)} steps recorded; solving each with sdr, refined, global")

    rows = {m: {"obj": [], "ms": [], "certified": []} for m in ("sdr", "refined")}
    glob, glob_proved = [], []
    for k, problem in enumerate(problems):
        for m in rows:
            t0 = time.perf_counter()
            r = solve_discrimination(problem, method=m, n_draws=args.draws, seed=k)
            rows[m]["ms"].append(1e3 * (time.perf_counter() - t0))
            rows[m]["obj"].append(r.objective if r.u is not None else np.nan)
            rows[m]["certified"].append(r.status is SolveStatus.OPTIMAL)
        g = solve_discrimination(problem, method="global", global_time_limit_s=args.time_limit)
        glob.append(g.objective if g.u is not None else np.nan)
        glob_proved.append(g.status is SolveStatus.OPTIMAL)
    glob = np.array(glob)
    best = np.fmin(glob, np.fmin(np.array(rows["sdr"]["obj"]), np.array(rows["refined"]["obj"])))
    print(f"global (SCIP, {args.time_limit:g} s limit): proved optimal on {np.mean(glob_proved):.2f} of steps")
    print("reference optimum per step = best of global, sdr and refined (SCIP's points may violate by ~1e-8)")
    print(f"{'method':8s} {'within ' + format(args.tol, 'g'):>12s} {'worst gap':>10s} {'certified':>10s} "
          f"{'median ms':>10s} {'p95 ms':>8s}")
    for m, r in rows.items():
        obj = np.array(r["obj"])
        gap = (obj - best) / np.maximum(1.0, np.abs(best))
        print(f"{m:8s} {np.mean(gap <= args.tol):12.2f} {np.nanmax(gap):10.2e} {np.mean(r['certified']):10.2f} "
              f"{np.median(r['ms']):10.3f} {np.percentile(r['ms'], 95):8.3f}")


if __name__ == "__main__":
    main()
