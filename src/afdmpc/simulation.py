"""Closed-loop simulation: a plant whose model changes at given times, noise, a controller.

Timing (docs/conventions.rst, "Timing"): at sample ``k`` the controller computes ``u(k)`` from the window
ending at ``k-1``; ``u(k)`` is held until sample ``k+1``; the plant's output
``y(k) = C x(k) + D u(k) + D_d d(k)`` plus measurement noise is what the controller sees at its
next step.

Plant switches keep the physical state: when the plant changes model at sample ``k``, the state
``x(k)`` left by the old model is mapped by :func:`~afdmpc.models.carry_state` into the new
model's coordinates, so that the output and its zero-input continuation (the output's
derivatives) go on where the old model left them, whatever realisation each model was given in.
Models that label the same physical coordinates (every :func:`~afdmpc.models.pitch_actuator`)
keep the state vector as it is.  The scenario's ``x0`` is in the first phase model's coordinates.

With ``m`` inputs and ``p`` outputs the record holds rows: ``y``, ``y_true`` and ``r`` are
``(T, p)``, ``u`` is ``(T, m)``; the measurement noise has one standard deviation per output
(a number: the same for every output) and the disturbance ``d`` one per entry of ``d`` (as many
as the plant model's ``E`` has columns).  A lost sample loses every output.

Randomness: the measurement noise and the disturbance come from two streams spawned from the
scenario's seed and drawn for the whole run up front, so that runs with the same seed see the same
noise whatever the controller; the controller's own draws come from ``settings.seed``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Sequence
from typing import ParamSpec, TypeVar

import numpy as np

from .controller import Controller, StepResult
from .errors import ScenarioError
from .models import carry_state
from .scenario import MAX_MAGNITUDE, MAX_SEED, MAX_STEPS, Scenario
from .settings import ControllerSettings
from .trajectory import Trajectory

__all__ = ["simulate", "noise_streams"]


def _integer(value: object, name: str) -> int:
    if isinstance(value, float | np.floating) and float(value).is_integer():
        return int(value)
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or isinstance(value, np.timedelta64):
        raise ScenarioError(f"expected an integer, got {value!r}", field=name)
    return int(value)


def _real(value: object, name: str) -> float:
    if (isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating)
            or isinstance(value, np.timedelta64)):
        raise ScenarioError(f"expected a real number, got {value!r}", field=name)
    try:
        return float(value)
    except OverflowError:
        raise ScenarioError(f"must be finite, got {value!r}", field=name) from None


def noise_streams(seed: int, steps: int, noise_sigma: float | Sequence[float] | np.ndarray,
                  disturbance_sigma: float | Sequence[float] | np.ndarray, n_outputs: int = 1,
                  n_disturbances: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Measurement noise and disturbance sequences of a run (deterministic in ``seed``).

    One channel (the default): arrays ``(steps,)``.  Otherwise ``(steps, n_outputs)`` and
    ``(steps, n_disturbances)``, each column scaled by its own standard deviation (a number
    scales every column).
    """
    noise_seq, dist_seq = np.random.SeedSequence(int(seed)).spawn(2)
    if n_outputs == 1 and n_disturbances == 1 and np.ndim(noise_sigma) == 0 and np.ndim(disturbance_sigma) == 0:
        noise = noise_sigma * np.random.default_rng(noise_seq).standard_normal(steps)
        dist = disturbance_sigma * np.random.default_rng(dist_seq).standard_normal(steps)
        return noise, dist
    noise = np.asarray(noise_sigma, dtype=float) * np.random.default_rng(noise_seq).standard_normal((steps, n_outputs))
    dist = (np.asarray(disturbance_sigma, dtype=float)
            * np.random.default_rng(dist_seq).standard_normal((steps, n_disturbances)))
    return noise, dist


def _sigmas(value: object, name: str, count: int) -> float | np.ndarray:
    """A noise level: a number, or one per channel (``count``); a ScenarioError otherwise."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, list | tuple | np.ndarray):
        entries = [_real(v, f"{name}[{i}]") for i, v in enumerate(value)]
        if count == 1 and len(entries) == 1:  # one channel: its level is a number
            value = entries[0]
        elif len(entries) != count:
            raise ScenarioError(f"expected a number or a list of {count} numbers (one per channel), got "
                                f"{len(entries)}", field=name)
    if isinstance(value, list | tuple | np.ndarray):
        array = np.array(entries)
        if np.any(array < 0) or not np.all(np.isfinite(array)) or np.any(array > MAX_MAGNITUDE):
            raise ScenarioError(f"standard deviations must be finite, >= 0 and <= {MAX_MAGNITUDE:g}, got "
                                f"{array.tolist()}", field=name)
        return array
    sigma = _real(value, name)
    if sigma < 0 or not np.isfinite(sigma):
        raise ScenarioError(f"noise: standard deviations must be finite and >= 0, got {sigma}")
    if sigma > MAX_MAGNITUDE:
        raise ScenarioError(f"noise: standard deviations must be <= {MAX_MAGNITUDE:g}, got {sigma}")
    return sigma


def _bounds(settings: ControllerSettings, name: str, m: int) -> float | np.ndarray:
    """An input bound for the record: a float for one input, an array ``(m,)`` otherwise."""
    values = settings.channels(name, m)
    return float(values[0]) if m == 1 else np.asarray(values, dtype=float)


_P = ParamSpec("_P")
_R = TypeVar("_R")


def _one_blas_thread(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run ``fn`` with BLAS limited to one thread: the matrices of a control step are tiny, and on
    a loaded machine a multi-threaded BLAS turns a 3x3 ``expm`` from microseconds into milliseconds."""

    @functools.wraps(fn)
    def wrapper(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        from threadpoolctl import threadpool_limits

        with threadpool_limits(1):
            return fn(*args, **kwargs)

    return wrapper


@_one_blas_thread
def simulate(
    scenario: Scenario,
    settings: ControllerSettings | None = None,
    *,
    steps: int | None = None,
    noise_sigma: float | None = None,
    disturbance_sigma: float | None = None,
    seed: int | None = None,
    missing: Sequence[int] = (),
    progress: Callable[[int, int], None] | None = None,
    controller: Controller | None = None,
    on_step: Callable[[int, StepResult], None] | None = None,
) -> Trajectory:
    """Run ``scenario`` in closed loop and record every sample.

    Parameters
    ----------
    scenario
        The plant schedule, bank, reference, noise and default controller settings.
    settings
        Controller settings (default: the scenario's).
    steps, noise_sigma, disturbance_sigma, seed
        Override the scenario's values.
    missing
        Samples whose measurement is lost (the controller receives NaN).
    progress
        Called as ``progress(k, steps)`` after each sample.
    controller
        A ready controller (its settings then take precedence).
    on_step
        Called as ``on_step(k, result)`` with the :class:`~afdmpc.controller.StepResult` of each
        sample, before the plant moves (what the trajectory does not keep: the step's problem
        and the nonconvex solve's own result, its timings and its solver information).
    """
    settings = scenario.controller if settings is None else settings
    ctrl = Controller(scenario.bank, settings) if controller is None else controller
    settings = ctrl.settings
    ctrl.reset()
    steps = scenario.steps if steps is None else _integer(steps, "steps")
    if steps < 1:
        raise ScenarioError(f"steps: must be at least 1, got {steps}")
    if steps > MAX_STEPS:
        raise ScenarioError(f"steps: must be <= {MAX_STEPS}, got {steps}")
    plant0 = scenario.plant[0].model
    p_out, q_dist = plant0.n_outputs, plant0.matrices.E.shape[1]
    siso = plant0.is_siso
    sigma = _sigmas(scenario.noise_sigma if noise_sigma is None else noise_sigma, "noise_sigma", p_out)
    dsigma = _sigmas(scenario.disturbance_sigma if disturbance_sigma is None else disturbance_sigma,
                     "disturbance_sigma", q_dist)
    seed = scenario.seed if seed is None else _integer(seed, "seed")
    if not 0 <= seed <= MAX_SEED:
        raise ScenarioError(f"seed: must be in [0, {MAX_SEED}], got {seed}")
    noise, dist = (noise_streams(seed, steps, sigma, dsigma) if siso
                   else noise_streams(seed, steps, sigma, dsigma, p_out, q_dist))
    lost = np.zeros(steps, dtype=bool)
    try:
        if isinstance(missing, str | bytes) or not isinstance(missing, Iterable):
            raise TypeError
        indices = list(missing)
    except TypeError:  # not iterable, or in type only (a 0-d array)
        raise ScenarioError(f"expected a sequence of sample indices, got {missing!r}", field="missing") from None
    for index, k in enumerate(indices):
        k = _integer(k, f"missing[{index}]")
        if 0 <= k < steps:
            lost[k] = True

    bank = scenario.bank
    N = bank.N
    Ts = bank.Ts
    T_f = settings.horizon
    phases = scenario.plant
    x = np.array(scenario.x0, dtype=float)
    n_plant = phases[0].model.n_states
    for p in phases:
        if p.model.n_states != n_plant:
            raise ScenarioError("plant: every phase's model must have the same state dimension "
                                "(the state carries over at a switch)")
    true_index = [bank.index(p.true_mode) if p.true_mode is not None else -1 for p in phases]
    has_theta = any(m.family is not None for m in bank.modes)

    cols = {name: np.empty(steps) for name in ("t", "step_ms", "lower_bound", "objective", "ident_ms", "qp_ms",
                                                "solve_ms")}
    out_shape = (steps,) if siso else (steps, p_out)
    for name in ("r", "y", "y_true"):
        cols[name] = np.empty(out_shape)
    cols["u"] = np.empty((steps,) if siso else (steps, plant0.n_inputs))
    mode = np.empty(steps, dtype=int)
    true_mode = np.empty(steps, dtype=int)
    vm = np.empty((steps, N))
    status = np.empty(steps, dtype=object)
    fallback = np.empty(steps, dtype=object)
    rank = np.full(steps, -1, dtype=int)
    n_draws = np.zeros(steps, dtype=int)
    miss = np.zeros(steps, dtype=bool)
    probabilities = np.full((steps, N), np.nan)
    declared = np.full(steps, -1, dtype=int)
    rho_step = np.full(steps, np.nan)
    diagnosed = False
    theta_hat = None
    y_prev: float | np.ndarray | None = None
    current = 0
    for k in range(steps):
        ph = scenario.phase_at(k)
        model = phases[ph].model
        if ph != current:
            x = carry_state(phases[current].model, model, x)
            current = ph
        r_f = scenario.reference.values(k, T_f, Ts)
        if not siso and r_f.ndim == 1:  # one reference for every output
            r_f = np.repeat(r_f[:, None], p_out, axis=1)
        res = ctrl.step(y_prev, r_f)
        if on_step is not None:
            on_step(k, res)
        if siso:
            y_true, x = model.step(x, res.u, float(dist[k]))
            y_meas: float | np.ndarray = float("nan") if lost[k] else float(y_true + noise[k])
        else:
            y_true, x = model.step(x, res.u, dist[k])
            y_meas = np.full(p_out, np.nan) if lost[k] else y_true + noise[k]
        y_prev = y_meas

        cols["t"][k] = k * Ts
        cols["r"][k] = r_f[0]
        cols["y"][k] = y_meas
        cols["y_true"][k] = y_true
        cols["u"][k] = res.u
        timings = res.timings
        cols["step_ms"][k] = timings.total
        cols["ident_ms"][k] = timings.identification
        cols["qp_ms"][k] = timings.qp
        cols["solve_ms"][k] = timings.solve
        cols["lower_bound"][k] = res.lower_bound
        cols["objective"][k] = res.objective
        mode[k] = res.mode
        true_mode[k] = true_index[ph]
        vm[k] = res.identification.vm
        status[k] = res.status.value
        fallback[k] = res.fallback.value
        rank[k] = -1 if res.rank is None else res.rank
        n_draws[k] = res.n_draws
        miss[k] = res.missing
        rho_step[k] = res.rho_j
        if res.diagnosis is not None:
            diagnosed = True
            probabilities[k] = res.diagnosis.probabilities
            declared[k] = -1 if res.diagnosis.declared is None else res.diagnosis.declared
        if has_theta:
            th = res.identification.theta_hat
            if th is not None:
                th = np.asarray(th, dtype=float)
                if theta_hat is None:
                    theta_hat = np.full((steps, th.shape[0]), np.nan)
                if th.shape[0] == theta_hat.shape[1]:
                    theta_hat[k] = th
        if progress is not None:
            progress(k + 1, steps)

    meta = {
        "scenario": scenario.name,
        "controller": settings.kind.value,
        "settings": settings.as_dict(),
        "rho_j": settings.rho_j if settings.rho_j == "auto" else ctrl.rho_j,
        "rho_j_max": ctrl.rho_j,
        "noise_sigma": sigma if np.ndim(sigma) == 0 else np.asarray(sigma).tolist(),
        "disturbance_sigma": dsigma if np.ndim(dsigma) == 0 else np.asarray(dsigma).tolist(),
        "seed": seed,
        "steps": steps,
        "Ts": Ts,
        "u_prev": settings.u_prev,
    }
    return Trajectory(
        t=cols["t"], r=cols["r"], y=cols["y"], y_true=cols["y_true"], u=cols["u"], mode=mode,
        mode_names=tuple(bank.names), vm=vm, true_mode=true_mode, status=status, fallback=fallback,
        step_ms=cols["step_ms"], lower_bound=cols["lower_bound"], objective=cols["objective"],
        u_min=_bounds(settings, "u_min", plant0.n_inputs), u_max=_bounds(settings, "u_max", plant0.n_inputs),
        switch_times=tuple(scenario.switch_times()),
        theta_hat=theta_hat,
        probabilities=probabilities if diagnosed else None, declared=declared if diagnosed else None,
        extra={"rank": rank, "n_draws": n_draws, "missing": miss, "ident_ms": cols["ident_ms"],
               "qp_ms": cols["qp_ms"], "solve_ms": cols["solve_ms"], "rho_j": rho_step},
        meta=meta,
    )
