"""Key figures of a run, and ``afdmpc reproduce``: the paper's figures with their numbers."""

from __future__ import annotations

import math
import time
from collections import Counter
from pathlib import Path

import numpy as np

from .io import atomic_write_text, write_csv, write_json
from .trajectory import Trajectory

__all__ = ["run_summary", "key_figures", "reproduce", "SEPARATION_FROM"]

SEPARATION_FROM = 0.25  # s: the paper compares the two V_M "after time 0.25 s"


def _separation(traj: Trajectory, since: float = SEPARATION_FROM) -> float:
    """Median over ``t >= since`` of the gap between the best and the second-best ``V_M``."""
    sel = traj.t >= since - 1e-12
    if traj.vm.shape[1] < 2 or not sel.any():
        return float("nan")
    vm = np.sort(traj.vm[sel], axis=1)
    return float(np.median(vm[:, 1] - vm[:, 0]))


def _phase_accuracy(traj: Trajectory, settle: float = 0.1) -> list[dict]:
    """Share of samples with the true mode selected, per plant phase, ``settle`` s after its start."""
    starts = [0.0, *traj.switch_times]
    ends = [*traj.switch_times, float(traj.t[-1]) + traj.Ts if len(traj) > 1 else math.inf]
    out = []
    for a, b in zip(starts, ends, strict=True):
        sel = (traj.t >= a + settle - 1e-12) & (traj.t < b - 1e-12)
        truth = traj.true_mode[sel]
        if not sel.any() or truth[0] < 0:
            out.append({"from": a + settle, "to": b, "true_mode": None, "share_correct": None})
            continue
        out.append({
            "from": round(a + settle, 10), "to": round(b, 10),
            "true_mode": traj.mode_names[int(truth[0])],
            "share_correct": float(np.mean(traj.mode[sel] == truth)),
        })
    return out


def _reach_time(traj: Trajectory, band: float = 0.05) -> float:
    """First time the noise-free output comes within ``band`` (relative) of the reference."""
    err = np.abs(traj.y_true - traj.r)
    tol = band * np.maximum(np.abs(traj.r), 1e-12)
    hit = np.nonzero(err <= tol)[0]
    return float(traj.t[hit[0]]) if hit.size else float("nan")


def key_figures(traj: Trajectory) -> dict:
    """The run's key figures (what the paper's text says of its figures, in numbers)."""
    e = traj.y_true - traj.r
    finite_ms = traj.step_ms[np.isfinite(traj.step_ms)]
    figures = {
        "time_to_reach_reference_5pct_s": _reach_time(traj),
        "tracking_cost": float(np.sum(e**2)),
        "input_energy": float(np.sum(traj.u**2)),
        "u_min_applied": float(np.min(traj.u)),
        "u_max_applied": float(np.max(traj.u)),
        "input_within_bounds": bool(np.all(traj.u >= traj.u_min) and np.all(traj.u <= traj.u_max)),
        "median_vm_separation_after_0.25s": _separation(traj),
        "step_ms_median": float(np.median(finite_ms)) if finite_ms.size else float("nan"),
        "step_ms_p99": float(np.percentile(finite_ms, 99)) if finite_ms.size else float("nan"),
    }
    for ph in _phase_accuracy(traj):
        if ph["true_mode"] is not None:
            figures[f"share_{ph['true_mode']}_selected_{ph['from']:.2f}s_to_{ph['to']:.2f}s"] = ph[
                "share_correct"]
    ranks = traj.extra.get("rank")
    if ranks is not None and np.any(ranks >= 0):
        solved = ranks >= 0
        figures["share_steps_rank_one"] = float(np.mean(ranks[solved] == 1))
        lb, ob = traj.lower_bound, traj.objective
        ok = np.isfinite(lb) & np.isfinite(ob)
        if ok.any():
            rel = (ob[ok] - lb[ok]) / np.maximum(1.0, np.abs(ob[ok]))
            figures["median_relative_gap"] = float(np.median(rel))
            figures["max_relative_gap"] = float(np.max(rel))
    return figures


def run_summary(traj: Trajectory, scenario=None) -> dict:
    """``summary.json`` of ``afdmpc simulate``: scenario, controller, settings and key figures."""
    summary = {
        "scenario": traj.meta.get("scenario"),
        "description": getattr(scenario, "description", None),
        "controller": traj.meta.get("controller"),
        "settings": traj.meta.get("settings"),
        "rho_j": traj.meta.get("rho_j"),
        "noise_sigma": traj.meta.get("noise_sigma"),
        "seed": traj.meta.get("seed"),
        "steps": len(traj),
        "switch_times": list(traj.switch_times),
        "figures": key_figures(traj),
        "status_counts": dict(Counter(str(s) for s in traj.status)),
        "fallback_counts": dict(Counter(str(s) for s in traj.fallback)),
    }
    try:
        from .fdi import detection_metrics

        warmup = int(round(getattr(scenario, "warmup", 0.0) / traj.Ts)) if len(traj) > 1 else 0
        summary["detection"] = detection_metrics(traj, warmup=warmup).as_dict()
    except Exception as exc:  # noqa: BLE001 - a summary never hides the run itself
        summary["detection"] = {"error": repr(exc)}
    return summary


# ---------------------------------------------------------------------------------------------
def _fmt(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return f"{value:.4g}"
    return str(value)


def _comparison_rows(runs: dict[str, Trajectory]) -> list[dict]:
    rows = []
    for label, traj in runs.items():
        f = key_figures(traj)
        acc = _phase_accuracy(traj)
        before = next((a["share_correct"] for a in acc if a["from"] < 0.5 and a["true_mode"]), None)
        after = next((a["share_correct"] for a in acc if a["from"] >= 0.5 and a["true_mode"]), None)
        rows.append({
            "run": label,
            "controller": traj.meta.get("controller"),
            "tracking_cost": f["tracking_cost"],
            "input_energy": f["input_energy"],
            "median_vm_separation_after_0.25s": f["median_vm_separation_after_0.25s"],
            "correct_mode_before_fault": before,
            "correct_mode_after_fault": after,
            "step_ms_median": f["step_ms_median"],
        })
    return rows


def _markdown_table(rows: list[dict]) -> str:
    if not rows:
        return ""
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r[k]) for k in keys) + " |")
    return "\n".join(lines)


def reproduce(out: Path, quiet: bool = False, campaign_runs: int | None = None) -> dict:
    """Regenerate the paper's figures (PNG + CSV each) and a summary (Markdown and JSON)."""
    from . import plotting
    from .scenario import load_scenario
    from .simulation import simulate

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"figures": {}}
    md: list[str] = ["# afdmpc reproduce: the paper's figures in numbers", ""]
    t0 = time.perf_counter()

    def say(msg: str) -> None:
        if not quiet:
            print(msg, flush=True)

    # Figs. 1-2: the feasibility examples (Section 3)
    try:
        from . import feasibility

        for fig, data in feasibility.paper_figures().items():
            plotting.plot_feasibility(data.u_prev, data.intervals, out / f"{fig}.png", title=data.title,
                                      thresholds=data.thresholds)
            write_csv(out / f"{fig}.csv", data.columns())
            summary["figures"][fig] = data.summary()
            md += [f"## {fig}: {data.title}", "", *[f"- {k}: {_fmt(v)}" for k, v in data.summary().items()], ""]
            say(f"{fig}: {data.summary()}")
    except ImportError as exc:  # pragma: no cover - the module is part of the package
        summary["figures"]["fig1"] = {"error": repr(exc)}

    # Figs. 3-6: the example (Section 5)
    runs: dict[str, Trajectory] = {}
    specs = [
        ("fig3", "pitch-fault", "plain"),
        ("fig4", "pitch-fault", "discriminating"),
        ("fig5", "pitch-fault-mismatch", "plain"),
        ("fig6", "pitch-fault-mismatch", "discriminating"),
    ]
    for fig, scen_name, kind in specs:
        scenario = load_scenario(scen_name)
        settings = scenario.controller.replace(kind=kind)
        traj = simulate(scenario, settings)
        runs[fig] = traj
        write_csv(out / f"{fig}.csv", traj.columns())
        plotting.plot_trajectory(traj, out / f"{fig}.png", title=f"{fig}: {scen_name}, {kind} controller")
        figs = key_figures(traj)
        summary["figures"][fig] = {"scenario": scen_name, "controller": kind, **figs}
        md += [f"## {fig}: {scen_name}, {kind} controller", ""]
        md += [f"- {k}: {_fmt(v)}" for k, v in figs.items()]
        md.append("")
        say(f"{fig}: {scen_name} / {kind}: tracking cost {figs['tracking_cost']:.4g}, "
            f"V_M separation {figs['median_vm_separation_after_0.25s']:.3g}")
    rows = _comparison_rows(runs)
    summary["comparison"] = rows
    md += ["## Side by side", "", _markdown_table(rows), ""]
    plotting.plot_comparison(runs["fig3"], runs["fig4"], out / "fig3_vs_fig4.png",
                             labels=("plain (Fig. 3)", "discriminating (Fig. 4)"))

    # a small noisy campaign (issue 5)
    if campaign_runs is None or campaign_runs > 0:
        try:
            from .campaign import reproduce_campaign

            camp = reproduce_campaign(out / "campaign", runs=campaign_runs, progress=not quiet)
            summary["campaign"] = camp
            md += ["## Campaign under noise (pitch-fault)", "", camp.get("markdown", ""), ""]
        except ImportError:
            summary["campaign"] = None

    summary["elapsed_s"] = time.perf_counter() - t0
    write_json(out / "summary.json", summary)
    atomic_write_text(out / "summary.md", "\n".join(md) + "\n")
    say(f"wrote {out}/summary.md and summary.json in {summary['elapsed_s']:.1f} s")
    return summary
