"""How the discriminating control step grows with the bank size N, the horizon and the draws (issue 4).

Run ``python benchmarks/scaling.py [--steps 100] [--episodes 2] [--large] [--whole-sdp]
[--clarabel] [--sizes 4x20 8x10] [--json FILE]``.

Three tables, all on the paper's example extended to a bank of ``N`` pitch actuators
(:func:`afdmpc.bench.bank_scenario`, measurement noise 0.005, ``T_b = T_f = T``):

1. The relaxation (14) alone.  The problems a closed-loop run met are recorded, then each is
   relaxed and solved again: ``relax`` + ``solve_sdp(..., "fast")`` (constraint generation
   automatic), median, 99th percentile and maximum in ms, the iterations, the share of the solves that
   used constraint generation and its rounds, the statuses.  ``--whole-sdp`` adds the same
   solver without constraint generation and ``--clarabel`` adds Clarabel (both only up to
   ``K = 150`` terms, Clarabel only up to ``n = 20``, where their solves stay well below a
   second; the largest relative difference of the values to ``fast`` is shown).
2. The whole control step (identification of every model, problem data, relaxation,
   randomisation, refinement) by :func:`afdmpc.bench.bench_case` with ``reference_steps=0``:
   median and 99th percentile of the step in ms, and the median of the discrimination solve.
3. The number of draws of Algorithm 1: the whole step at ``N = 2, T = 10`` and ``N = 4, T = 20``
   for 10, 50 and 200 draws (the SDP does not depend on them).
4. Where the step goes: median, 99th percentile and maximum of the discrimination solve's parts
   (relaxation, randomisation, refinement; ``SolveTimings``) in one closed-loop run per size,
   without and with a :class:`~afdmpc.solvers.sdp_fast.WorkingSetMemory` kept across the steps.

Table 1 has a row ``fast-memory``: the same problems solved in their closed-loop order with one
:class:`~afdmpc.solvers.sdp_fast.WorkingSetMemory` (the working sets of constraint generation start
from the rows active at the previous step).

The default sweep is ``N = 2, 3, 4, 6, 8`` at ``T = 10``, ``T = 10, 20, 40`` at ``N = 2``, and
``N = 4, T = 20`` (the target of issue 4); it takes a few minutes.  ``--large`` adds
``N = 4, 6, 8`` at ``T = 20, 40``, whose runs take minutes each.  Times are wall clock on this
machine; the first calls (numba's compilation, caches) are outside the timed runs.  BLAS
threads are set to one unless the environment says otherwise.
"""

from __future__ import annotations

import os

# Small dense linear algebra: a multi-threaded BLAS only adds synchronisation.  Set before numpy
# is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from afdmpc.bench import BenchCase, bank_scenario, bench_case  # noqa: E402
from afdmpc.controller import Controller  # noqa: E402
from afdmpc.simulation import simulate  # noqa: E402
from afdmpc.solvers.discrimination_solver import solve_discrimination  # noqa: E402
from afdmpc.solvers.sdp import relax, solve_sdp  # noqa: E402
from afdmpc.solvers.sdp_fast import WorkingSetMemory  # noqa: E402

DEFAULT_SIZES = [(2, 10), (3, 10), (4, 10), (6, 10), (8, 10), (2, 20), (2, 40), (4, 20)]
LARGE_SIZES = [(6, 20), (8, 20), (4, 40), (6, 40), (8, 40)]
DRAWS = [10, 50, 200]
DRAW_SIZES = [(2, 10), (4, 20)]
# the reference solvers are skipped where one of their solves takes a second or more
REFERENCE_LIMIT_ROWS = 150
CLARABEL_LIMIT_N = 20


def recorded_problems(N: int, T: int, steps: int, seed: int = 0) -> list:
    """The discrimination problems of one closed-loop run (the last ``steps - 1`` steps)."""
    scenario = bank_scenario(N, T, T, steps=steps, noise=0.005)
    captured = []

    def recording(problem, **kw):
        captured.append(problem)
        return solve_discrimination(problem, **kw)

    controller = Controller(scenario.bank, scenario.controller, solve_fn=recording)
    simulate(scenario, controller=controller, seed=seed)
    return captured


def _time_solver(problems, solver: str, memory: bool = False, **options):
    solve_sdp(relax(problems[0]), solver, **options)  # compilation and imports outside the timing
    times, iterations, values, rounds = [], [], [], []
    statuses: dict[str, int] = {}
    if memory:
        options["memory"] = WorkingSetMemory()  # one closed loop: the problems in their order
    for problem in problems:
        start = time.perf_counter()
        sol = solve_sdp(relax(problem), solver, **options)
        times.append(1e3 * (time.perf_counter() - start))
        iterations.append(sol.iterations)
        values.append(sol.primal_objective)
        statuses[sol.status.value] = statuses.get(sol.status.value, 0) + 1
        if "constraint generation:" in sol.message:
            text = sol.message.split("constraint generation:")[1]
            rounds.append(int(text.split("rounds")[0]) + (1 if "whole SDP" in text else 0))
    return {"times": np.array(times), "iterations": np.array(iterations), "values": np.array(values),
            "statuses": statuses, "rounds": rounds}


def sdp_row(N: int, T: int, steps: int, whole: bool, clarabel: bool) -> dict:
    problems = recorded_problems(N, T, steps)
    problems = [p for p in problems if len(p.terms)]
    K = max(len(p.terms) for p in problems)
    row = {"N": N, "T": T, "n": problems[0].n, "K": K, "solves": len(problems)}
    fast = _time_solver(problems, "fast")
    row["fast"] = fast
    if fast["rounds"]:
        row["fast-memory"] = _time_solver(problems, "fast", memory=True)
    if whole and K <= REFERENCE_LIMIT_ROWS:
        row["fast-whole"] = _time_solver(problems, "fast", constraint_generation=False)
    if clarabel and K <= REFERENCE_LIMIT_ROWS and problems[0].n <= CLARABEL_LIMIT_N:
        row["clarabel"] = _time_solver(problems, "clarabel")
    return row


def _rel_diff(a, b) -> float:
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


def print_sdp_table(rows: list[dict]) -> None:
    print("Table 1: relax + solve_sdp on the problems of a closed-loop run (ms, wall clock)")
    head = (f"{'N':>2} {'T':>3} {'n':>3} {'K':>4} {'solver':<11} {'median':>8} {'p99':>8} {'max':>8} {'iters':>6} "
            f"{'CG share':>8} {'rounds':>7} {'rel diff':>9}  statuses")
    print(head)
    print("-" * len(head))
    for row in rows:
        for name in ("fast", "fast-memory", "fast-whole", "clarabel"):
            if name not in row:
                continue
            r = row[name]
            share = len(r["rounds"]) / len(r["times"])
            rounds = f"{np.mean(r['rounds']):7.2f}" if r["rounds"] else f"{'-':>7}"
            diff = f"{_rel_diff(r['values'], row['fast']['values']):9.1e}" if name != "fast" else f"{'':>9}"
            statuses = ", ".join(f"{k}: {v}" for k, v in sorted(r["statuses"].items()))
            print(f"{row['N']:>2} {row['T']:>3} {row['n']:>3} {row['K']:>4} {name:<11} "
                  f"{np.median(r['times']):8.3f} {np.percentile(r['times'], 99):8.3f} {np.max(r['times']):8.3f} "
                  f"{np.median(r['iterations']):6.1f} {share:8.2f} {rounds} {diff}  {statuses}")
    print("(K: terms at the full window; CG share: solves that used constraint generation; rounds:")
    print(" its mean number of subproblems; rel diff: largest relative difference of the value to fast)")


def step_rows(sizes, draws, episodes: int, steps: int) -> list[dict]:
    rows = []
    for N, T in sizes:
        for n_draws in draws:
            result = bench_case(BenchCase(N, T, T, n_draws), episodes=episodes, reference_steps=0,
                                steps=steps)
            rows.append(result)
            print(f"  measured {result['case']}: median {result['fast_median_ms']:.3f} ms", flush=True)
    return rows


def print_step_table(title: str, rows: list[dict]) -> None:
    print(title)
    head = (f"{'N':>2} {'T':>3} {'draws':>5} {'steps':>5} {'step median':>11} {'step p99':>9} "
            f"{'solve median':>12}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['N']:>2} {r['window']:>3} {r['n_draws']:>5} {r['fast_steps']:>5} "
              f"{r['fast_median_ms']:11.3f} {r['fast_p99_ms']:9.3f} {r['fast_solve_median_ms']:12.3f}")
    print("(ms per control step: identification, problem data, relaxation, randomisation, refinement)")


PARTS = ("sdp", "randomization", "refine")


def split_row(N: int, T: int, steps: int, memory: bool, seed: int = 0) -> dict:
    """The parts of the discrimination solve (ms) over one closed-loop run of the bank case."""
    scenario = bank_scenario(N, T, T, steps=steps, noise=0.005)
    simulate(scenario, steps=15, seed=seed + 1000)  # compilation and caches outside the timing
    shared = WorkingSetMemory() if memory else None
    parts: dict[str, list[float]] = {name: [] for name in (*PARTS, "total")}

    def recording(problem, **kw):
        res = solve_discrimination(problem, memory=shared, **kw)
        for name in parts:
            parts[name].append(float(getattr(res.timings, name) or 0.0))
        return res

    simulate(scenario, controller=Controller(scenario.bank, scenario.controller, solve_fn=recording), seed=seed)
    return {"N": N, "T": T, "memory": memory, **{name: np.array(v) for name, v in parts.items()}}


def print_split_table(rows: list[dict]) -> None:
    print("Table 4: the parts of the discrimination solve in a closed-loop run (ms: median / p99 / max)")
    head = f"{'N':>2} {'T':>3} {'memory':>6} " + " ".join(f"{name:>22}" for name in (*PARTS, "total"))
    print(head)
    print("-" * len(head))
    for r in rows:
        cells = " ".join(f"{np.median(r[k]):6.2f} /{np.percentile(r[k], 99):7.2f} /{np.max(r[k]):7.2f}"
                         for k in (*PARTS, "total"))
        print(f"{r['N']:>2} {r['T']:>3} {'yes' if r['memory'] else 'no':>6} {cells}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="samples per closed-loop run")
    parser.add_argument("--episodes", type=int, default=2,
                        help="closed-loop runs per size for the whole step")
    parser.add_argument("--large", action="store_true", help="add the sizes that take minutes each")
    parser.add_argument("--whole-sdp", action="store_true",
                        help="also the fast solver without constraint generation")
    parser.add_argument("--clarabel", action="store_true", help="also Clarabel (the general conic solver)")
    parser.add_argument("--no-step", action="store_true", help="only table 1")
    parser.add_argument("--json", help="write the numbers to this file")
    parser.add_argument("--sizes", nargs="+", metavar="NxT",
                        help="only these sizes, e.g. --sizes 4x20 8x10 (and no table 3)")
    args = parser.parse_args(argv)
    sizes = DEFAULT_SIZES + (LARGE_SIZES if args.large else [])
    if args.sizes:
        try:
            sizes = [(int(a), int(b)) for a, b in (item.lower().split("x") for item in args.sizes)]
        except ValueError:
            parser.error(f"--sizes: expected NxT items such as 4x20, got {' '.join(args.sizes)}")

    sdp_rows = []
    for N, T in sizes:
        sdp_rows.append(sdp_row(N, T, args.steps, args.whole_sdp, args.clarabel))
        print(f"  measured the SDP at N={N} T={T}", flush=True)
    print()
    print_sdp_table(sdp_rows)
    out = {"sdp": [{k: (v if not isinstance(v, dict) else {
        "median_ms": float(np.median(v["times"])), "p99_ms": float(np.percentile(v["times"], 99)),
        "max_ms": float(np.max(v["times"])), "iterations_median": float(np.median(v["iterations"])),
        "statuses": v["statuses"],
        "cg_share": len(v["rounds"]) / len(v["times"]),
        "cg_rounds_mean": float(np.mean(v["rounds"])) if v["rounds"] else None})
        for k, v in row.items()} for row in sdp_rows]}
    if not args.no_step:
        print()
        steps = step_rows(sizes, [50], args.episodes, args.steps)
        draws = [] if args.sizes else step_rows(DRAW_SIZES, DRAWS, args.episodes, args.steps)
        print()
        print_step_table("Table 2: the whole control step against N and T (50 draws)", steps)
        print()
        print_step_table("Table 3: the whole control step against the number of draws", draws)
        splits = [split_row(N, T, args.steps, memory) for N, T in sizes for memory in (False, True)]
        print()
        print_split_table(splits)
        out["step"] = steps
        out["draws"] = draws
        out["parts"] = [{"N": r["N"], "T": r["T"], "memory": r["memory"],
                         **{k: {"median_ms": float(np.median(r[k])), "p99_ms": float(np.percentile(r[k], 99)),
                                "max_ms": float(np.max(r[k]))} for k in (*PARTS, "total")}} for r in splits]
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(out, handle, indent=2)


if __name__ == "__main__":
    main()
