"""One run of a campaign (executed on the workers)."""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import socket
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..fdi import declared_modes
from ..settings import ControllerKind
from .columns import cell, metric_values
from .spec import AUTO, RunParams, fault_free_scenario, load, merged_diagnosis

__all__ = ["run_one"]


@functools.lru_cache(maxsize=1)
def _controller_fields() -> frozenset[str]:
    from ..settings import ControllerSettings

    return frozenset(f.name for f in dataclasses.fields(ControllerSettings))


def _default_curve(p: RunParams) -> str:
    if p.controller == ControllerKind.DISCRIMINATING.value:
        if p.rho_j != AUTO:
            return "rho_j"
        return "auto-budget" if p.excitation_budget is not None and p.excitation_floor is None else "auto"
    return p.controller


class _Declared:
    """A trajectory seen through given declared modes (the metrics then need no bank and no replay)."""

    def __init__(self, traj: Any, declared: np.ndarray) -> None:
        self._traj = traj
        self.declared = declared

    def __getattr__(self, name: str) -> Any:
        return getattr(self._traj, name)

    def __len__(self) -> int:
        return len(self._traj)


def run_one(params: RunParams | Mapping[str, Any]) -> dict[str, Any]:
    """Simulate one run and return its metrics with its parameters.

    A pure function of ``params`` (one entry of :meth:`CampaignSpec.run_list`): it loads the
    scenario itself (by name, or from the TOML text in ``params.scenario_text``), runs
    :func:`afdmpc.simulation.simulate` with the run's seed for the noise and for the controller,
    and computes :func:`afdmpc.fdi.detection_metrics` with the scenario's warm-up on the modes
    the diagnosis declares (:data:`afdmpc.fdi.DecisionKind.DIAGNOSIS`, with the run's diagnosis
    settings): the controller's own declarations where it runs the diagnosis in the loop, else
    the diagnosis replayed from the trajectory (:func:`afdmpc.diagnosis.diagnose`).  The row has
    the columns :data:`~afdmpc.campaign.RESULT_COLUMNS` plus ``worker`` and ``elapsed_s``.
    """
    from ..fdi import DecisionKind, DecisionRule, detection_metrics, switch_metrics
    from ..simulation import simulate

    p = RunParams.from_mapping(params)
    start = time.perf_counter()
    scenario = load(p.scenario, p.scenario_text)
    if p.fault_free:
        scenario = fault_free_scenario(scenario)
    steps = scenario.steps if p.steps is None else int(p.steps)
    if steps != scenario.steps:
        scenario = scenario.with_(steps=steps)
    changes: dict[str, Any] = {
        "kind": p.controller,
        "seed": int(p.seed),
        "dither_amplitude": float(p.dither_amplitude),
        "dither_kind": p.dither_kind,
    }
    if p.rho_j is not None:
        changes["rho_j"] = p.rho_j if isinstance(p.rho_j, str) else float(p.rho_j)
    if p.n_draws is not None:
        changes["n_draws"] = int(p.n_draws)
    diagnosis = merged_diagnosis(scenario, p.diagnosis)
    known = _controller_fields()
    in_loop = "diagnosis" in known
    if in_loop:
        changes["diagnosis"] = diagnosis
    if p.excitation_budget is not None:
        changes["excitation_budget"] = float(p.excitation_budget)
    if p.excitation_floor is not None:
        changes["excitation_floor"] = float(p.excitation_floor)
    settings = scenario.controller.replace(**changes)
    traj = simulate(scenario, settings, steps=steps, noise_sigma=float(p.noise), seed=int(p.seed))
    warmup = int(round(scenario.warmup / scenario.Ts))
    recorded = in_loop and (getattr(traj, "declared", None) is not None
                            or (traj.extra and traj.extra.get("declared") is not None))
    # recorded: the controller's declarations, made with these settings; else replayed with them
    rule = DecisionRule(DecisionKind.DIAGNOSIS, diagnosis=None if recorded else diagnosis)
    declared = declared_modes(traj, rule, bank=scenario.bank)
    given = _Declared(traj, declared)
    fixed = DecisionRule(DecisionKind.DIAGNOSIS)
    metrics = metric_values(detection_metrics(given, fixed, warmup=warmup))  # type: ignore[arg-type]
    switches = switch_metrics(given, fixed)  # type: ignore[arg-type]
    rho = traj.meta.get("rho_j")
    is_disc = p.controller == ControllerKind.DISCRIMINATING.value
    rho_value = float(rho) if is_disc and isinstance(rho, (int, float)) else math.nan
    curve = p.curve or _default_curve(p)
    if curve in ("dithered", "dither"):
        curve_value = float(p.dither_amplitude)
    elif curve == "rho_j":
        curve_value = rho_value
    elif curve == "auto":
        curve_value = math.nan if p.excitation_floor is None else float(p.excitation_floor)
    elif curve == "auto-budget":
        curve_value = math.nan if p.excitation_budget is None else float(p.excitation_budget)
    else:
        curve_value = math.nan
    row: dict[str, Any] = {
        "key": p.key,
        "controller": p.controller,
        "rho_j": rho_value,
        "noise": float(p.noise),
        "run": int(p.run),
        "seed": int(p.seed),
        "steps": int(steps),
        "dither_amplitude": float(p.dither_amplitude),
        "curve": curve,
        "curve_value": curve_value,
        "excitation_budget": math.nan if p.excitation_budget is None else float(p.excitation_budget),
        "excitation_floor": math.nan if p.excitation_floor is None else float(p.excitation_floor),
        **metrics,
        "switch_modes": cell([sw.mode for sw in switches]),
        "switch_delays": cell([sw.detection_delay for sw in switches]),
        "switch_accuracies": cell([sw.accuracy_after_detection for sw in switches]),
        "fallback_steps": int(np.sum(np.asarray(traj.fallback, dtype=str) != "none")),
    }
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["elapsed_s"] = time.perf_counter() - start
    return row
