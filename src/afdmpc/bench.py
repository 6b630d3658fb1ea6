"""``afdmpc bench``: the discriminating control step, fast path against a reference path.

The fast path is :meth:`afdmpc.Controller.step` as the library runs it (identification of every
model, problem data, relaxation by the built-in dense SDP solver, vectorised randomisation,
refinement).  The reference path is the same step written the obvious way: the SDP (14) built
through CVXPY afresh and solved by Clarabel, and Algorithm 1 as a per-draw Python loop
(:func:`~afdmpc.solvers.randomization.randomize_reference`).  Both solve the very problems the
closed loop met (they are recorded during the fast run), so the ratio is measured, not
remembered: ``reference step = fast step - fast solve + reference solve``.

Agreement: the relative difference of the SDP values (fast certified bound against CVXPY's
optimum) and the share of steps where the fast objective is no worse than the reference's.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import numpy as np

from .controller import Controller
from .models import ModelBank, pitch_actuator
from .scenario import PlantPhase, Reference, Scenario
from .settings import ControllerSettings
from .simulation import simulate
from .solvers.discrimination_solver import solve_discrimination
from .solvers.problem import DiscriminationProblem
from .solvers.randomization import randomize_reference

__all__ = ["BenchCase", "example_bank", "bank_scenario", "cvxpy_relaxation", "bench_case", "run_bench"]

TS = 0.01


@dataclass(frozen=True)
class BenchCase:
    N: int
    window: int
    horizon: int
    n_draws: int = 50

    @property
    def label(self) -> str:
        return f"N={self.N} T_b={self.window} T_f={self.horizon} draws={self.n_draws}"


def example_bank(N: int) -> ModelBank:
    """``N`` pitch actuators from the normal (0.6, 11.11) to the fault (0.45, 5.73) parameters."""
    zetas = np.linspace(0.6, 0.45, N)
    omegas = np.linspace(11.11, 5.73, N)
    names = ["normal"] + [f"mode{j}" for j in range(1, N - 1)] + ["pressure_drop"]
    return ModelBank.from_models(
        [pitch_actuator(z, w, TS, name=nm) for z, w, nm in zip(zetas, omegas, names, strict=True)]
    )


def bank_scenario(N: int, window: int, horizon: int, steps: int = 100, noise: float = 0.0) -> Scenario:
    """The paper's example with a bank of ``N`` models (``N = 2`` is the paper's)."""
    bank = example_bank(N)
    plant = (
        PlantPhase(0.0, bank.models[0], bank.names[0]),
        PlantPhase(0.5, bank.models[-1], bank.names[-1]),
    )
    settings = ControllerSettings(kind="discriminating", window=window, horizon=horizon)
    return Scenario(name=f"bench-N{N}", description="benchmark", bank=bank, plant=plant,
                    x0=np.array([0.1, 0.0]), reference=Reference(kind="constant", value=1.0),
                    steps=steps, noise_sigma=noise, controller=settings)


def cvxpy_relaxation(problem: DiscriminationProblem):
    """The SDP (14) of ``problem`` built through CVXPY and solved by Clarabel (the reference)."""
    import cvxpy as cp

    n = problem.n
    U = cp.Variable((n + 1, n + 1), symmetric=True)
    C = np.block([[problem.Q_J, problem.q_J[:, None]], [problem.q_J[None, :], np.zeros((1, 1))]])
    cons = [U >> 0, U[n, n] == 1]
    objective = cp.trace(C @ U)
    if len(problem.terms):
        s = cp.Variable()
        T = problem.terms
        for k in range(len(T)):
            Tk = np.block([[T.M[k], T.m[k][:, None]], [T.m[k][None, :], np.array([[T.z[k]]])]])
            cons.append(cp.trace(Tk @ U) >= s)
        objective = objective - s
    for j in range(problem.Q_c.shape[0]):
        h = np.concatenate([problem.Q_c[j], [problem.q_c[j]]])
        cons.append(h @ U @ h <= 1)
    S = problem.separation
    for l in range(len(S)):
        Sl = np.block([[S.M[l], S.m[l][:, None]], [S.m[l][None, :], np.array([[S.z[l]]])]])
        cons.append(cp.trace(Sl @ U) >= 1)
    prob = cp.Problem(cp.Minimize(objective), cons)
    prob.solve(solver=cp.CLARABEL)
    return np.asarray(U.value), float(prob.value)


def _percentile(x, q) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.percentile(x, q)) if x.size else float("nan")


def bench_case(case: BenchCase, episodes: int = 3, reference_steps: int = 60, seed: int = 0,
               steps: int = 100) -> dict:
    """Time one size: fast path over ``episodes`` closed-loop runs, reference on a subset."""
    scenario = bank_scenario(case.N, case.window, case.horizon, steps=steps, noise=0.005)
    settings = scenario.controller.replace(n_draws=case.n_draws)
    captured: list[tuple] = []

    def recording(problem, **kw):
        t0 = time.perf_counter()
        res = solve_discrimination(problem, **kw)
        captured.append((problem, res, 1e3 * (time.perf_counter() - t0)))
        return res

    # compile and warm the caches outside the timed runs
    simulate(scenario, settings, steps=15, seed=seed + 1000)
    step_ms: list[float] = []
    solve_ms: list[float] = []
    for e in range(episodes):
        captured.clear()
        ctrl = Controller(scenario.bank, settings, solve_fn=recording)
        traj = simulate(scenario, controller=ctrl, seed=seed + e)
        step_ms.extend(traj.step_ms.tolist())
        solve_ms.extend([c[2] for c in captured])
        last_episode = list(captured)
    fast_solve = np.array([c[2] for c in last_episode])
    fast_step_last = np.array(traj.step_ms)[-len(last_episode):] if len(last_episode) else np.array([])
    # the reference path on evenly spaced steps of the last episode
    n_ref = min(reference_steps, len(last_episode))
    idx = np.unique(np.linspace(0, len(last_episode) - 1, n_ref).astype(int)) if n_ref > 0 else []
    rng = np.random.default_rng(seed)
    ref_step, sdp_rel, not_worse = [], [], []
    for i in idx:
        problem, res, _ = last_episode[i]
        t0 = time.perf_counter()
        U, value = cvxpy_relaxation(problem)
        ref = randomize_reference(problem, U, case.n_draws, rng)
        ref_ms = 1e3 * (time.perf_counter() - t0)
        ref_step.append(fast_step_last[i] - fast_solve[i] + ref_ms)
        if res.lower_bound is not None and np.isfinite(value):
            sdp_rel.append(abs(res.lower_bound - value) / max(1.0, abs(value)))
        ref_obj = getattr(ref, "objective", np.nan)
        if res.u is not None and np.isfinite(ref_obj):
            not_worse.append(res.objective <= ref_obj + 1e-7 * (1 + abs(ref_obj)))
    fast_med = _percentile(step_ms, 50)
    ref_med = _percentile(ref_step, 50)
    return {
        "case": case.label, "N": case.N, "window": case.window, "horizon": case.horizon,
        "n_draws": case.n_draws, "fast_steps": len(step_ms), "reference_steps": len(ref_step),
        "fast_median_ms": fast_med, "fast_p99_ms": _percentile(step_ms, 99),
        "fast_solve_median_ms": _percentile(solve_ms, 50),
        "reference_median_ms": ref_med, "reference_p99_ms": _percentile(ref_step, 99),
        "speedup_median": ref_med / fast_med if fast_med > 0 else float("nan"),
        "sdp_max_rel_diff": float(np.max(sdp_rel)) if sdp_rel else float("nan"),
        "share_objective_not_worse": float(np.mean(not_worse)) if not_worse else float("nan"),
    }


def bench_plain(episodes: int = 5, seed: int = 0) -> dict:
    """The plain controller (4) on the example: identification, QP and whole step, in ms."""
    scenario = bank_scenario(2, 10, 10, noise=0.005)
    settings = scenario.controller.replace(kind="plain")
    simulate(scenario, settings, steps=15, seed=seed + 1000)
    ident, qp, total = [], [], []
    for e in range(episodes):
        traj = simulate(scenario, settings, seed=seed + e)
        ident.extend(traj.extra["ident_ms"].tolist())
        qp.extend(traj.extra["qp_ms"].tolist())
        total.extend(traj.step_ms.tolist())
    return {
        "steps": len(total),
        "identification_median_ms": _percentile(ident, 50), "identification_p99_ms": _percentile(ident, 99),
        "qp_median_ms": _percentile(qp, 50), "qp_p99_ms": _percentile(qp, 99),
        "step_median_ms": _percentile(total, 50), "step_p99_ms": _percentile(total, 99),
    }


def format_table(rows: list[dict]) -> str:
    head = (f"{'size':34s} {'fast med':>9s} {'fast p99':>9s} {'ref med':>9s} {'ref p99':>9s} "
            f"{'ratio':>7s} {'SDP rel diff':>12s} {'obj<=ref':>8s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['case']:34s} {r['fast_median_ms']:8.3f}m {r['fast_p99_ms']:8.3f}m "
            f"{r['reference_median_ms']:8.1f}m {r['reference_p99_ms']:8.1f}m {r['speedup_median']:7.1f} "
            f"{r['sdp_max_rel_diff']:12.2e} {r['share_objective_not_worse']:8.2f}"
        )
    lines.append("(times in ms per control step; ratio = reference median / fast median)")
    return "\n".join(lines)


def run_bench(json_path: str | None = None, repeats: int | None = None, quick: bool = False) -> list[dict]:
    cases = [BenchCase(2, 10, 10), BenchCase(4, 20, 20)]
    episodes = 1 if quick else (repeats or 3)
    ref_steps = 20 if quick else 60
    plain = bench_plain(episodes=2 if quick else 5)
    print(f"plain controller (N=2, T_b=T_f=10, {plain['steps']} steps): "
          f"identification {plain['identification_median_ms']:.3f} ms median / "
          f"{plain['identification_p99_ms']:.3f} p99; QP {plain['qp_median_ms']:.3f} / {plain['qp_p99_ms']:.3f}; "
          f"whole step {plain['step_median_ms']:.3f} / {plain['step_p99_ms']:.3f}", flush=True)
    rows = []
    for case in cases:
        rows.append(bench_case(case, episodes=episodes, reference_steps=ref_steps))
        print(format_table(rows[-1:]).splitlines()[-2], flush=True)
    print()
    print(format_table(rows))
    if json_path:
        from .io import atomic_write_text

        atomic_write_text(json_path, json.dumps({"plain": plain, "discriminating": rows}, indent=2) + "\n")
    return rows
