"""How close to the global optimum the controller's own solves get, in the closed loop.

``benchmarks/closed_loop_quality.py`` solves recorded problems cold, one by one; this script
judges the solves the controller actually ran, with everything it carries from step to step
(the certified warm start, the gap it expects after a loose step, the working-set memory).
Per scenario it runs the discriminating controller with the warm start on and off (the same
noise and seed), and on every step whose certified gap stayed open (above ``--tol``) it computes
a reference optimum: the better of the step's own point and a branch and bound of
``--reference-ms`` started from it.  It prints the share of those steps whose point is within
``--tol`` (relative) of the reference, the worst relative gap to it, the median certified gap
the step reported, the mean interior-point iterations of those steps' relaxations, and the
median and 99th percentile of the step times of the run.  (A step whose own bound is within
``--tol`` is at the optimum by proof and is not counted.)

    python benchmarks/loop_quality.py [--scenario pitch-fault pitch-fault-mismatch] [--steps 300]
        [--noise 0.005] [--reference-ms 300]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from afdmpc.scenario import load_scenario  # noqa: E402
from afdmpc.simulation import simulate  # noqa: E402
from afdmpc.solvers.branch_bound import BranchBoundSettings, branch_and_bound  # noqa: E402
from afdmpc.solvers.branch_bound import warm_up as warm_up_bb  # noqa: E402


def rel(value: float, reference: float) -> float:
    return (value - reference) / max(1.0, abs(reference))


def run(name: str, warm_start: bool, args) -> str:
    scenario = load_scenario(name).with_(steps=args.steps)
    settings = scenario.controller.replace(kind="discriminating", warm_start=warm_start)
    steps = []
    traj = simulate(scenario, settings, noise_sigma=args.noise, seed=args.seed,
                    on_step=lambda k, r: steps.append(r))
    open_gaps, to_reference, iterations = [], [], []
    for k, step in enumerate(steps):
        d = step.discrimination
        if d is None or d.u is None or d.relative_gap is None or d.relative_gap <= args.tol:
            continue
        bb = branch_and_bound(step.problem, d.u, deadline=time.perf_counter() + 1e-3 * args.reference_ms,
                              settings=BranchBoundSettings(gap=args.tol / 10, max_nodes=10**6), rng=k)
        reference = min(d.objective, bb.objective)
        open_gaps.append(d.relative_gap)
        to_reference.append(rel(d.objective, reference))
        iterations.append(d.info.get("sdp_iterations") or 0)
    ms = np.asarray(traj.step_ms)
    gaps = np.asarray(to_reference)
    at = f"{np.mean(gaps <= args.tol):.3f}" if gaps.size else "-"
    worst = f"{gaps.max():.1e}" if gaps.size else "-"
    own = f"{np.median(open_gaps):.1e}" if open_gaps else "-"
    its = f"{np.mean(iterations):.1f}" if iterations else "-"
    return (f"{name:22s} {'on' if warm_start else 'off':>4s} {len(gaps):>6d} {at:>10s} {worst:>9s} {own:>9s} "
            f"{its:>7s} {np.median(ms):>9.3f} {np.percentile(ms, 99):>8.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["pitch-fault", "pitch-fault-mismatch"])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--noise", type=float, default=0.005)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reference-ms", type=float, default=300.0, help="branch and bound per open step")
    ap.add_argument("--tol", type=float, default=1e-4)
    args = ap.parse_args()
    warm_up_bb()
    head = (f"{'scenario':22s} {'warm':>4s} {'open':>6s} {'at optimum':>10s} {'worst gap':>9s} {'own gap':>9s} "
            f"{'SDP its':>7s} {'median ms':>9s} {'p99 ms':>8s}")
    print(head)
    print("-" * len(head))
    for name in args.scenario:
        for warm_start in (True, False):
            print(run(name, warm_start, args), flush=True)
    print(f"(open: steps whose certified gap stayed above {args.tol:g}; at optimum: their share within {args.tol:g} "
          f"of the better of their point and a {args.reference_ms:g} ms branch and bound from it; own gap: the "
          "median certified gap they reported; SDP its: mean iterations of their relaxations)")


if __name__ == "__main__":
    main()
