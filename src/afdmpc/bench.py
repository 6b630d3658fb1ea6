"""``afdmpc bench``: the time of a control step per case, and the discriminating step against a reference path.

Each case of :data:`CASES` is a closed-loop run (a scenario, a controller, a number of steps);
its row gives the step time's median, 99th percentile and maximum, in milliseconds.  The first
discriminating run in a fresh process includes the compilation of the kernels, so the
``pitch-fault`` run is timed twice in a new process: the first run and the second.  A case for
another set-up is one more entry of :data:`CASES`: the larger banks, and the MIMO plant
``quadruple-tank`` (2 inputs, 2 outputs, 3 modes, ``T_b = T_f = 10``).

The fast path is :meth:`afdmpc.Controller.step` as the library runs it (identification of every
model, problem data, relaxation by the built-in dense SDP solver, vectorised randomisation,
refinement).  The reference path is the same step written the obvious way: the SDP (14) built
through CVXPY afresh and solved by Clarabel, and Algorithm 1 as a per-draw Python loop
(:func:`~afdmpc.solvers.randomization.randomize_reference`).  Both solve the very problems the
closed loop met (they are recorded during the fast run), so the ratio is measured, not
remembered: ``reference step = fast step - fast solve + reference solve``.

Agreement: the relative difference of the SDP values (fast certified bound against CVXPY's
optimum) and the share of steps where the fast objective is no worse than the reference's.
Steps that follow a loose one have their relaxation solved to a share of the expected gap
(``info["sdp_tol"]``, at most ``1e-5``): their difference is reported apart, below the table.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .controller import Controller, StepResult
from .models import ModelBank, pitch_actuator
from .scenario import PlantPhase, Reference, Scenario
from .settings import ControllerKind, ControllerSettings
from .simulation import simulate
from .solvers.problem import DiscriminationProblem
from .solvers.randomization import randomize_reference

__all__ = ["BenchCase", "StepCase", "CASES", "example_bank", "bank_scenario", "cvxpy_relaxation", "bench_case",
           "time_case", "run_bench", "format_table"]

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
    settings = ControllerSettings(kind=ControllerKind.DISCRIMINATING, window=window, horizon=horizon)
    return Scenario(name=f"bench-N{N}", description="benchmark", bank=bank, plant=plant,
                    x0=np.array([0.1, 0.0]), reference=Reference(kind="constant", value=1.0),
                    steps=steps, noise_sigma=noise, controller=settings)


def cvxpy_relaxation(problem: DiscriminationProblem):
    """The SDP (14) of ``problem`` built through CVXPY and solved by Clarabel (the reference)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import cvxpy as cp

    n = problem.n
    U = cp.Variable((n + 1, n + 1), symmetric=True)
    C = np.block([[problem.Q_J, problem.q_J[:, None]], [problem.q_J[None, :], np.zeros((1, 1))]])
    cons = [U >> 0, U[n, n] == 1]
    objective = cp.trace(C @ U)
    if len(problem.terms):
        s = cp.Variable()
        T: Any = problem.terms
        for k in range(len(T)):
            Tk = np.block([[T.M[k], T.m[k][:, None]], [T.m[k][None, :], np.array([[T.z[k]]])]])
            cons.append(cp.trace(Tk @ U) >= s)
        objective = objective - s
    Q_c, q_c = np.asarray(problem.Q_c), np.asarray(problem.q_c)
    for j in range(Q_c.shape[0]):
        h = np.concatenate([Q_c[j], [q_c[j]]])
        cons.append(h @ U @ h <= 1)
    S: Any = problem.separation
    for l in range(len(S)):
        Sl = np.block([[S.M[l], S.m[l][:, None]], [S.m[l][None, :], np.array([[S.z[l]]])]])
        cons.append(cp.trace(Sl @ U) >= 1)
    prob = cp.Problem(cp.Minimize(objective), cons)
    with warnings.catch_warnings():  # CVXPY's advice on inaccurate solutions is not the benchmark's output
        warnings.simplefilter("ignore")
        prob.solve(solver=cp.CLARABEL)
    return np.asarray(U.value), float(prob.value)


def bench_case(case: BenchCase, episodes: int = 3, reference_steps: int = 60, seed: int = 0,
               steps: int = 100) -> dict:
    """Time one size: fast path over ``episodes`` closed-loop runs, reference on a subset.

    The reference path needs CVXPY (the ``bench`` extra); without it (or with ``reference_steps
    = 0``) its columns are NaN.
    """
    from .extras import available

    if not available("cvxpy"):
        reference_steps = 0
    scenario = bank_scenario(case.N, case.window, case.horizon, steps=steps, noise=0.005)
    settings = scenario.controller.replace(n_draws=case.n_draws)
    captured: list[tuple] = []

    def record(k: int, step: StepResult) -> None:
        """The step's problem and the solver's own result for it, with its wall time (ms)."""
        res = step.discrimination
        total = None if res is None else res.timings.get("total")
        if step.problem is not None and res is not None and total is not None:
            captured.append((step.problem, res, float(total), k))

    # compile and warm the caches outside the timed runs
    simulate(scenario, settings, steps=15, seed=seed + 1000)
    step_ms: list[float] = []
    solve_ms: list[float] = []
    for e in range(episodes):
        captured.clear()
        ctrl = Controller(scenario.bank, settings)
        traj = simulate(scenario, controller=ctrl, seed=seed + e, on_step=record)
        step_ms.extend(traj.step_ms.tolist())
        solve_ms.extend([c[2] for c in captured])
        last_episode = list(captured)
    fast_solve = np.array([c[2] for c in last_episode])
    fast_step_last = np.array([traj.step_ms[c[3]] for c in last_episode])
    # the reference path on evenly spaced steps of the last episode
    n_ref = min(reference_steps, len(last_episode))
    idx: Any = np.unique(np.linspace(0, len(last_episode) - 1, n_ref).astype(int)) if n_ref > 0 else []
    rng = np.random.default_rng(seed)
    ref_step: list[float] = []
    sdp_rel: list[float] = []
    sdp_rel_loosened: list[float] = []
    not_worse: list[bool] = []
    for i in idx:
        problem, res, _, _ = last_episode[i]
        t0 = time.perf_counter()
        U, value = cvxpy_relaxation(problem)
        ref = randomize_reference(problem, U, case.n_draws, rng)
        ref_ms = 1e3 * (time.perf_counter() - t0)
        ref_step.append(fast_step_last[i] - fast_solve[i] + ref_ms)
        if res.lower_bound is not None and np.isfinite(value):
            # a relaxation solved to a share of the gap expected after a loose step (info["sdp_tol"])
            # differs by that tolerance: kept apart from the agreement at the default tolerance
            loosened = res.info.get("sdp_tol") is not None
            (sdp_rel_loosened if loosened else sdp_rel).append(abs(res.lower_bound - value) / max(1.0, abs(value)))
        ref_obj = getattr(ref, "objective", np.nan)
        if res.u is not None and np.isfinite(ref_obj):
            not_worse.append(res.objective <= ref_obj + 1e-7 * (1 + abs(ref_obj)))
    fast_med = _percentile(step_ms, 50)
    fast_max = float(np.max(step_ms)) if step_ms else math.nan
    ref_med = _percentile(ref_step, 50)
    return {
        "case": case.label, "N": case.N, "window": case.window, "horizon": case.horizon,
        "n_draws": case.n_draws, "fast_steps": len(step_ms), "reference_steps": len(ref_step),
        "fast_median_ms": fast_med, "fast_p99_ms": _percentile(step_ms, 99), "fast_max_ms": fast_max,
        "fast_solve_median_ms": _percentile(solve_ms, 50),
        "reference_median_ms": ref_med, "reference_p99_ms": _percentile(ref_step, 99),
        "reference_max_ms": float(np.max(ref_step)) if ref_step else math.nan,
        "speedup_median": ref_med / fast_med if fast_med > 0 else float("nan"),
        "sdp_max_rel_diff": float(np.max(sdp_rel)) if sdp_rel else float("nan"),
        "sdp_loosened_steps": len(sdp_rel_loosened),
        "sdp_max_rel_diff_loosened": float(np.max(sdp_rel_loosened)) if sdp_rel_loosened else float("nan"),
        "share_objective_not_worse": float(np.mean(not_worse)) if not_worse else float("nan"),
    }


def _percentile(x, q) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.percentile(x, q)) if x.size else float("nan")


def _stats(step_ms) -> dict[str, float]:
    x = np.asarray(step_ms, dtype=float)
    return {"median_ms": _percentile(x, 50), "p99_ms": _percentile(x, 99),
            "max_ms": float(x.max()) if x.size else math.nan, "steps": int(x.size)}


# ------------------------------------------------------------------------------------- the cases
def _builtin(name: str, kind: str) -> Callable[[int], tuple[Scenario, ControllerSettings]]:
    def build(steps: int) -> tuple[Scenario, ControllerSettings]:
        from .scenario import load_scenario

        scenario = load_scenario(name).with_(steps=steps)
        return scenario, scenario.controller.replace(kind=kind)

    return build


def _bank(N: int, window: int, horizon: int) -> Callable[[int], tuple[Scenario, ControllerSettings]]:
    def build(steps: int) -> tuple[Scenario, ControllerSettings]:
        scenario = bank_scenario(N, window, horizon, steps=steps, noise=0.005)
        return scenario, scenario.controller

    return build


@dataclass(frozen=True)
class StepCase:
    """One row of the benchmark.

    Attributes
    ----------
    name
        The row's label.
    build
        ``steps -> (scenario, controller settings)``.
    steps, quick_steps
        Samples of a timed run (and with ``--quick``).
    fresh_process
        Time the first and the second run in a new Python process (two rows: compilation included
        in the first).
    reference
        Also time the reference path (:func:`bench_case`; a bank case ``(N, T_b, T_f)``).
    """

    name: str
    build: Callable[[int], tuple[Scenario, ControllerSettings]]
    steps: int = 1000
    quick_steps: int = 150
    fresh_process: bool = False
    reference: BenchCase | None = None
    tags: dict[str, Any] = field(default_factory=dict)


CASES: tuple[StepCase, ...] = (
    StepCase("plain, pitch-fault", _builtin("pitch-fault", "plain")),
    StepCase("discriminating, pitch-fault", _builtin("pitch-fault", "discriminating"), fresh_process=True),
    StepCase("discriminating, pitch-fault-vicinity", _builtin("pitch-fault-vicinity", "discriminating"),
             steps=300, quick_steps=100),
    StepCase("discriminating, N=4 T=20", _bank(4, 20, 20), steps=100, quick_steps=40,
             reference=BenchCase(4, 20, 20)),
    StepCase("discriminating, N=8 T=10", _bank(8, 10, 10), steps=100, quick_steps=40,
             reference=BenchCase(8, 10, 10)),
    # MIMO: 2 inputs, 2 outputs, 3 modes, T_b = T_f = 10 (the decision vector has m T_f = 20 entries)
    StepCase("discriminating, quadruple-tank m=2 p=2 N=3 T=10", _builtin("quadruple-tank", "discriminating"),
             steps=300, quick_steps=60),
)


def time_case(case: StepCase, steps: int, seed: int = 0) -> list[float]:
    """The step times (ms) of one closed-loop run of ``case``."""
    scenario, settings = case.build(steps)
    traj = simulate(scenario, settings, steps=steps, seed=seed)
    return [float(v) for v in traj.step_ms]


def _fresh_process_runs(name: str, steps: int, empty_cache: bool = False) -> list[list[float]]:
    """Two runs of the case ``name`` in a new process: the step times of the first and the second.

    With ``empty_cache`` the process compiles every kernel afresh (numba's cache directory is a new,
    empty one, as after a fresh install); the cache the library normally uses is left untouched.
    """
    import os
    import tempfile

    code = ("import json, sys; from threadpoolctl import threadpool_limits; threadpool_limits(1); "
            "from afdmpc import bench; case = {c.name: c for c in bench.CASES}[sys.argv[1]]; "
            "n = int(sys.argv[2]); print(json.dumps([bench.time_case(case, n), bench.time_case(case, n)]))")
    with tempfile.TemporaryDirectory(prefix="afdmpc-numba-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache} if empty_cache else None
        done = subprocess.run([sys.executable, "-c", code, name, str(steps)], capture_output=True, text=True,
                              timeout=3600, check=False, env=env)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"the fresh-process run of {name!r} failed: {last}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _row(name: str, step_ms, **extra) -> dict[str, Any]:
    return {"case": name, **_stats(step_ms), **extra}


#: Width of the table's first column.
CASE_WIDTH = 70

HEAD = (f"{'case':{CASE_WIDTH}s} {'steps':>6s} {'median ms':>10s} {'p99 ms':>9s} {'max ms':>9s} "
        f"{'ref median ms':>14s} {'ratio':>6s} {'SDP rel diff':>12s} {'obj<=ref':>8s}")


def format_row(r: dict[str, Any]) -> str:
    """One line of the table (reference columns blank where there is no reference)."""
    def num(key: str, fmt: str, width: int) -> str:
        v = r.get(key)
        return f"{v:{width}{fmt}}" if isinstance(v, (int, float)) and math.isfinite(v) else f"{'-':>{width}s}"

    return (f"{r['case']:{CASE_WIDTH}s} {r['steps']:6d} {num('median_ms', '.3f', 10)} {num('p99_ms', '.3f', 9)} "
            f"{num('max_ms', '.3f', 9)} {num('reference_median_ms', '.1f', 14)} {num('speedup_median', '.1f', 6)} "
            f"{num('sdp_max_rel_diff', '.2e', 12)} {num('share_objective_not_worse', '.2f', 8)}")


def format_table(rows: list[dict]) -> str:
    """The rows as a table (times in ms per control step)."""
    return "\n".join([HEAD, "-" * len(HEAD), *(format_row(r) for r in rows)])


#: Most closed-loop runs timed per case.
MAX_REPEATS = 10_000


def run_bench(json_path: str | None = None, repeats: int | None = None, quick: bool = False,
              cases: tuple[StepCase, ...] = CASES, out=print, empty_cache: bool = False) -> list[dict]:
    """Time every case and print one line per row as it finishes; returns the rows.

    With ``empty_cache`` a case timed in a fresh process is also timed in a process whose
    compilation cache is empty (two more rows: the first run then includes every compilation).

    Raises
    ------
    MissingExtraError
        CVXPY (the ``bench`` extra) is missing: after the fast rows, which ran and were printed.
    """
    from .errors import MissingExtraError
    from .extras import available

    if repeats is not None:
        from .settings import integer_setting

        repeats = integer_setting("repeats", repeats, 1, MAX_REPEATS)
    has_cvxpy = available("cvxpy")
    episodes = 1 if quick else (repeats or 3)
    rows: list[dict] = []
    out(HEAD, flush=True)
    out("-" * len(HEAD), flush=True)

    def emit(row: dict[str, Any]) -> None:
        rows.append(row)
        out(format_row(row), flush=True)

    for case in cases:
        steps = case.quick_steps if quick else case.steps
        if case.fresh_process:
            first, second = _fresh_process_runs(case.name, steps)
            emit(_row(f"{case.name}, first run in a fresh process", first))
            emit(_row(f"{case.name}, second run", second))
            if empty_cache:
                first, second = _fresh_process_runs(case.name, steps, empty_cache=True)
                emit(_row(f"{case.name}, first run, empty compilation cache", first))
                emit(_row(f"{case.name}, second run, empty compilation cache", second))
        elif case.reference is not None:
            ref = case.reference
            r = bench_case(ref, episodes=episodes, reference_steps=(20 if quick else 60) if has_cvxpy else 0,
                           steps=steps)
            emit({**r, "case": case.name, "steps": r["fast_steps"], "median_ms": r["fast_median_ms"],
                  "p99_ms": r["fast_p99_ms"], "max_ms": r["fast_max_ms"]})
        else:
            time_case(case, 15, seed=1000)  # compile and warm the caches outside the timed runs
            step_ms: list[float] = []
            for e in range(episodes):
                step_ms.extend(time_case(case, steps, seed=e))
            emit(_row(case.name, step_ms))
    out("(times in ms per control step, all runs of a case pooled; ratio = reference median / fast median; "
        "the reference path is CVXPY + Clarabel and a per-draw loop; SDP rel diff: the fast bound against "
        "CVXPY's optimum on the compared steps solved to the default tolerance)", flush=True)
    for r in rows:
        if r.get("sdp_loosened_steps"):
            out(f"({r['case']}: {r['sdp_loosened_steps']} compared steps followed a loose one and had their "
                f"relaxation solved to a share of its gap: bound within {r['sdp_max_rel_diff_loosened']:.1e} of "
                "CVXPY's optimum)", flush=True)
    if json_path:
        from .io import atomic_write_text

        atomic_write_text(json_path, json.dumps({"rows": rows}, indent=2, default=float) + "\n")
    if not has_cvxpy and any(c.reference is not None for c in cases):
        raise MissingExtraError("the reference path of afdmpc bench (the fast rows above ran)", "bench")
    return rows
