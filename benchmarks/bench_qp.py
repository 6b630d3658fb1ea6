"""Choosing the tracking-QP solver by measurement (issue 2): DAQP against Clarabel and SciPy.

Records the tracking QPs (4)-(7) that the plain controller meets on ``pitch-fault`` (with a rate
bound and output bounds added, so that every constraint kind is present), solves each with every
backend, and prints median/p99 solve times and the largest disagreement in the objective.

    python benchmarks/bench_qp.py [--repeats 20]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402

import clarabel  # noqa: E402
import numpy as np  # noqa: E402
from scipy import sparse  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

from afdmpc.controller import Controller  # noqa: E402
from afdmpc.scenario import load_scenario  # noqa: E402
from afdmpc.simulation import simulate  # noqa: E402
from afdmpc.solvers.qp import _hessian, solve_tracking_qp  # noqa: E402


def clarabel_qp(step):
    n = step.Q_J.shape[0]
    P = sparse.csc_matrix(np.triu(_hessian(step.Q_J)))
    rows = [np.eye(n), -np.eye(n)]
    rhs = [step.u_hi, -step.u_lo]
    if step.A.shape[0]:
        rows += [step.A, -step.A]
        rhs += [step.upper, -step.lower]
    A = np.vstack(rows)
    b = np.concatenate(rhs)
    keep = np.isfinite(b)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    solver = clarabel.DefaultSolver(P, 2.0 * step.q_J, sparse.csc_matrix(A[keep]), b[keep],
                                    [clarabel.NonnegativeConeT(int(keep.sum()))], settings)
    sol = solver.solve()
    return np.asarray(sol.x)


def scipy_qp(step):
    H = _hessian(step.Q_J)
    f = 2.0 * step.q_J
    cons = []
    if step.A.shape[0]:
        fin_u, fin_l = np.isfinite(step.upper), np.isfinite(step.lower)
        cons.append({"type": "ineq", "fun": lambda u: (step.upper - step.A @ u)[fin_u],
                     "jac": lambda u: -step.A[fin_u]})
        cons.append({"type": "ineq", "fun": lambda u: (step.A @ u - step.lower)[fin_l],
                     "jac": lambda u: step.A[fin_l]})
    res = minimize(lambda u: 0.5 * u @ H @ u + f @ u, np.clip(np.zeros(len(f)), step.u_lo, step.u_hi),
                   jac=lambda u: H @ u + f, bounds=list(zip(step.u_lo, step.u_hi, strict=True)),
                   constraints=cons, method="SLSQP", options={"ftol": 1e-12, "maxiter": 500})
    return res.x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    sc = load_scenario("pitch-fault")
    settings = sc.controller.replace(du_max=1.5, y_min=-0.5, y_max=1.3)
    steps = []

    def recording(step):
        steps.append(step)
        return solve_tracking_qp(step)

    simulate(sc, controller=Controller(sc.bank, settings, qp_fn=recording))
    backends = {"daqp": lambda s: solve_tracking_qp(s).u, "clarabel": clarabel_qp, "scipy-slsqp": scipy_qp}
    ref = [solve_tracking_qp(s) for s in steps]
    print(f"{len(steps)} tracking QPs (T_f = {settings.horizon}; input, rate and output bounds)")
    print(f"{'solver':12s} {'median us':>10s} {'p99 us':>10s} {'max rel obj diff':>17s}")
    for name, fn in backends.items():
        times, diffs = [], []
        for s, r in zip(steps, ref, strict=True):
            for _ in range(args.repeats if name != "scipy-slsqp" else 2):
                t0 = time.perf_counter()
                u = fn(s)
                times.append(1e6 * (time.perf_counter() - t0))
            obj = float(u @ s.Q_J @ u + 2 * s.q_J @ u)
            diffs.append(abs(obj - r.objective) / max(1.0, abs(r.objective)))
        print(f"{name:12s} {np.median(times):10.1f} {np.percentile(times, 99):10.1f} {max(diffs):17.2e}")


if __name__ == "__main__":
    main()
