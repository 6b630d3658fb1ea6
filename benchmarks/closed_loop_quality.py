"""How close to the global optimum each method gets along a closed-loop run (issues 3 and 10).

Runs each scenario with the discriminating controller (noiseless and with measurement noise),
records the problem (13) of every step, and solves each recorded problem with

* ``sdr`` (the paper's method: relaxation (14) and Algorithm 1),
* ``refined-vs0``: ``sdr`` and the convex-concave refinement from the best draws alone,
* ``refined`` (the library's default): the same, then, on a step whose certified gap is still
  above :data:`~afdmpc.solvers.multistart.VERTEX_GAP`, the refinement from the best
  ``--vs-starts`` box vertices (default 2, as the library) with at most two switches
  (:func:`afdmpc.solvers.multistart.multi_start`; deterministic, no deadline),
* ``refined+bb``: ``solve_discrimination`` with a deadline ``--budget-ms`` after its start (or, with
  ``--nodes N``, with at most N nodes and no deadline: independent of the load):
  ``refined``, then, while the certified gap is above ``--tol``, the branch and bound of
  :mod:`afdmpc.solvers.branch_bound` (the step's own relaxation as its root; it starts with the
  vertex starts first) until the deadline.

The reference optimum of a step is the best point of all these and of a long branch and bound
(``--reference-ms``; optionally SCIP too, ``--scip``), and it is *certified* when a lower bound
(the long branch and bound's, or SCIP's proof) is within ``--tol`` of it.  Per scenario and
noise level it prints: the share of steps whose optimum is certified; per method the share of
steps at the reference (relative gap at most ``--tol``), the share of certified-optimal steps it
reaches, the worst gap to the reference, its own certified gaps that remain (the steps where
its certificate is still above ``--tol``), and the median, 99th percentile and maximum wall time of
the solve (the nonconvex part of a step, relaxation included; the rest of a control step adds to
it), with the median and 99th percentile of its CPU time (less sensitive to a loaded machine).

    python benchmarks/closed_loop_quality.py [--scenario pitch-fault pitch-fault-mismatch]
        [--noise 0 0.01] [--draws 50] [--budget-ms 5 | --nodes 8] [--reference-ms 2000] [--scip]
        [--vs-starts 4]

Times are wall times of one process; on a loaded machine they are noisy (compare the shares).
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
from afdmpc.solvers.branch_bound import BranchBoundSettings, branch_and_bound  # noqa: E402
from afdmpc.solvers.branch_bound import warm_up as warm_up_bb  # noqa: E402
from afdmpc.solvers.discrimination_solver import solve_discrimination, warm_up  # noqa: E402
from afdmpc.solvers.multistart import warm_up as warm_up_vertices  # noqa: E402
from afdmpc.solvers.problem import DiscriminationProblem, SolveStatus  # noqa: E402

METHODS = ("sdr", "refined-vs0", "refined", "refined+bb")


def record(name: str, noise: float, draws: int) -> list[DiscriminationProblem]:
    """The problem (13) of every step of a discriminating closed-loop run."""
    scenario = load_scenario(name)
    settings = scenario.controller.replace(kind="discriminating", n_draws=draws)
    problems: list[DiscriminationProblem] = []

    def recording(problem, **kw):
        problems.append(problem)
        return solve_discrimination(problem, **kw)

    simulate(scenario, controller=Controller(scenario.bank, settings, solve_fn=recording), noise_sigma=noise)
    return problems


def rel(value: float, reference: float) -> float:
    return (value - reference) / max(1.0, abs(reference))


def solve_with_budget(problem, draws, seed, budget_ms, tol, nodes_cap=None):
    """``solve_discrimination`` with a deadline ``budget_ms`` after the start: ``refined``, then (on a
    step whose certified gap is above ``tol``) its branch and bound until the deadline.

    With ``nodes_cap``: no deadline, at most that many nodes (``branch_bound="always"``): the
    result does not depend on the machine's load.  Returns (objective, certified gap, ms, CPU ms, nodes).
    """
    t0, c0 = time.perf_counter(), time.thread_time()
    if nodes_cap is not None:  # deterministic: at most nodes_cap nodes, no deadline
        r = solve_discrimination(problem, method="refined", n_draws=draws, seed=seed, bb_gap=tol,
                                 branch_bound="always", bb_max_nodes=nodes_cap)
    else:
        r = solve_discrimination(problem, method="refined", n_draws=draws, seed=seed, bb_gap=tol,
                                 bb_max_nodes=10**6, deadline=t0 + 1e-3 * budget_ms)
    ms, cpu = 1e3 * (time.perf_counter() - t0), 1e3 * (time.thread_time() - c0)
    gap = r.relative_gap
    nodes = r.info.get("nodes") or 0
    return (r.objective if r.u is not None else np.inf), gap, ms, cpu, nodes


def study(name: str, noise: float, args) -> None:
    problems = record(name, noise, args.draws)
    rows: dict[str, dict[str, list]] = {m: {"obj": [], "gap": [], "ms": [], "cpu": [], "nodes": []}
                                        for m in METHODS}
    reference, certified = [], []
    for k, problem in enumerate(problems):
        for m, options in (("sdr", {"method": "sdr"}), ("refined-vs0", {"method": "refined", "vertex_starts": 0}),
                           ("refined", {"method": "refined", "vertex_starts": args.vs_starts})):
            t0, c0 = time.perf_counter(), time.thread_time()
            r = solve_discrimination(problem, n_draws=args.draws, seed=k, **options)
            ms, cpu = 1e3 * (time.perf_counter() - t0), 1e3 * (time.thread_time() - c0)
            rows[m]["ms"].append(ms)
            rows[m]["cpu"].append(cpu)
            rows[m]["obj"].append(r.objective if r.u is not None else np.inf)
            rows[m]["gap"].append(r.relative_gap if r.relative_gap is not None else np.inf)
            rows[m]["nodes"].append(0)
        obj, gap, ms, cpu, nodes = solve_with_budget(problem, args.draws, k, args.budget_ms, args.tol, args.nodes)
        for key, value in (("obj", obj), ("gap", np.inf if gap is None else gap), ("ms", ms), ("cpu", cpu),
                           ("nodes", nodes)):
            rows["refined+bb"][key].append(value)
        # the reference: a long branch and bound (and SCIP), certified by a bound within tol
        start = min(rows[m]["obj"][-1] for m in METHODS)
        long_run = branch_and_bound(problem, None, deadline=time.perf_counter() + 1e-3 * args.reference_ms,
                                    settings=BranchBoundSettings(gap=args.tol / 10, max_nodes=10**6), rng=k)
        best = min(start, long_run.objective)
        bounds = [long_run.lower_bound] if long_run.lower_bound is not None else []
        if args.scip:
            g = solve_discrimination(problem, method="global", global_time_limit_s=args.time_limit)
            if g.u is not None:
                best = min(best, g.objective)
            if g.status is SolveStatus.OPTIMAL and g.lower_bound is not None:
                bounds.append(g.lower_bound)
        reference.append(best)
        certified.append(bool(bounds) and rel(best, max(bounds)) <= args.tol)
    reference_arr = np.array(reference)
    cert = np.array(certified)
    steps = len(problems)
    print(f"\n== {name}, noise {noise:g}: {steps} steps; optimum certified on {cert.mean():.2f} of them "
          f"(long branch and bound {args.reference_ms:g} ms{', SCIP' if args.scip else ''}) ==")
    head = (f"{'method':11s} {'at optimum':>10s} {'of certif.':>10s} {'worst gap':>10s} {'open gaps':>9s} "
            f"{'median ms':>9s} {'p99 ms':>8s} {'max ms':>8s} {'cpu med':>8s} {'cpu p99':>8s} {'max nodes':>9s}")
    print(head)
    print("-" * len(head))
    for m in METHODS:
        row = rows[m]
        gaps = np.array([rel(o, ref) for o, ref in zip(row["obj"], reference_arr, strict=True)])
        at = gaps <= args.tol
        own = np.array(row["gap"])
        print(f"{m:11s} {at.mean():10.2f} {at[cert].mean() if cert.any() else np.nan:10.2f} {np.max(gaps):10.2e} "
              f"{int(np.sum(own > args.tol)):9d} {np.median(row['ms']):9.2f} {np.percentile(row['ms'], 99):8.2f} "
              f"{np.max(row['ms']):8.2f} {np.median(row['cpu']):8.2f} {np.percentile(row['cpu'], 99):8.2f} "
              f"{int(np.max(row['nodes'])):9d}")
    open_gaps = [(k, g) for k, g in enumerate(rows["refined+bb"]["gap"]) if g > args.tol]
    if open_gaps:
        print("refined+bb: certified gaps left above tol (step: gap): "
              + ", ".join(f"{k}: {g:.2e}" for k, g in open_gaps))
    print(f"(at optimum: relative gap to the reference <= {args.tol:g}; of certif.: the same share among the "
          f"steps with a certified optimum; open gaps: steps whose own certified gap is above tol; "
          + (f"refined+bb: at most {args.nodes} nodes, no deadline)" if args.nodes is not None
             else f"budget of refined+bb: {args.budget_ms:g} ms per step)"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["pitch-fault", "pitch-fault-mismatch"])
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.01])
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--budget-ms", type=float, default=5.0, help="total step budget of refined+bb")
    ap.add_argument("--reference-ms", type=float, default=2000.0, help="budget of the reference branch and bound")
    ap.add_argument("--nodes", type=int, default=None,
                    help="refined+bb with at most this many nodes and no deadline (deterministic) "
                         "instead of --budget-ms")
    ap.add_argument("--scip", action="store_true", help="also run SCIP for the reference")
    ap.add_argument("--time-limit", type=float, default=20.0, help="SCIP time limit per problem (s)")
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--vs-starts", type=int, default=2,
                    help="refined: refinements from the best box vertices on a loose step (vertex_starts)")
    args = ap.parse_args()
    warm_up()
    warm_up_bb()  # compile the node paths outside the timings
    warm_up_vertices()
    for name in args.scenario:
        for noise in args.noise:
            study(name, noise, args)


if __name__ == "__main__":
    main()
