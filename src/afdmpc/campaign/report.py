"""The Markdown of a campaign: ``summary.md`` and its tables."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .columns import METRICS
from .spec import CampaignSpec
from .stats import PAIRED_METRICS

__all__ = ["summary_table", "paired_table", "detection_table", "switch_table", "summary_markdown", "cell_label",
           "FIGURES", "METRIC_DEFINITIONS"]


def _fmt(x: Any, digits: int = 4) -> str:
    if x is None:
        return "-"
    if isinstance(x, (float, np.floating)):
        return "-" if not math.isfinite(x) else f"{float(x):.{digits}g}"
    return str(x)


def _fmt_ci(mean: float, low: float, high: float) -> str:
    if not math.isfinite(mean):
        return "-"
    if not (math.isfinite(low) and math.isfinite(high)):
        return _fmt(mean)
    return f"{_fmt(mean)} [{_fmt(low)}, {_fmt(high)}]"


def _label(controller: str, rho: float) -> str:
    if controller == "discriminating" and not math.isfinite(rho):
        return f"{controller} (rho_J=auto)"  # the one discriminating group whose rho_J is no number
    return controller if not math.isfinite(rho) else f"{controller} (rho_J={rho:.4g})"


def cell_label(row: Mapping[str, Any]) -> str:
    """The name of a cell's setting: ``plain``, ``dithered (a=0.2)`` (tuned or given), ``dithered (a=0.1)``,
    ``discriminating (rho_J=0.3)``, ``discriminating (auto)``, ``discriminating (auto, budget=0.5)``,
    ``discriminating (auto, floor=0.25)``."""
    controller = str(row.get("controller", ""))
    curve = str(row.get("curve", "") or controller)
    value = row.get("curve_value", math.nan)
    value = float(value) if isinstance(value, (int, float, np.floating, np.integer)) else math.nan
    if curve == "dithered":  # the amplitude tuned per noise level, or given
        return f"{controller} (a={value:.3g})" if math.isfinite(value) else controller
    if curve == "dither":
        return f"{controller} (a={value:.3g})"
    if curve == "rho_j":
        return f"{controller} (rho_J={value:.3g})" if math.isfinite(value) else controller
    if curve == "auto":
        return f"{controller} (auto, floor={value:.3g})" if math.isfinite(value) else f"{controller} (auto)"
    if curve == "auto-budget":
        return f"{controller} (auto, budget={value:.3g})" if math.isfinite(value) else f"{controller} (auto)"
    return controller


def _share_ci(count: Any, n: Any, low: Any, high: Any) -> str:
    if not n:
        return "-"
    return f"{int(count)}/{int(n)} [{_fmt(float(low), 2)}, {_fmt(float(high), 2)}]"


def _delay(x: Any) -> str:
    x = float(x)
    if math.isnan(x):
        return "-"
    return "missed" if math.isinf(x) else f"{x:g}"


#: The definition of every metric of ``summary.md``, once.
METRIC_DEFINITIONS = (
    ("declared mode", "the mode the diagnosis declares at a sample (`afdmpc.diagnosis`: CUSUM of the fits' "
                      "one-step prediction errors, threshold from the target mean time between false alarms); "
                      "undecided until it declares one"),
    ("switch", "a change of the plant's mode (a phase of the scenario after the first); the detection "
               "metrics are per switch, over all switches of the cell's runs"),
    ("fault-free phase", "the samples after the warm-up and before the first switch (the whole run after the "
                         "warm-up for a run without a switch)"),
    ("runs with a false alarm", "runs whose fault-free phase declares a wrong mode at least once, with a 95% "
                                "Wilson interval on the share"),
    ("false alarms per 10k", "wrong declarations started in the fault-free phases, per 10,000 fault-free "
                             "samples, pooled over the runs, with a 95% exact Poisson interval; the target is "
                             "10,000 / `false_alarm_mtbf` of the diagnosis"),
    ("delay", "samples from a switch to the first declaration of the new mode; median and 90th percentile "
              "over the switches (empirical quantiles, a missed switch counting as an infinite delay: "
              "`missed` when the quantile falls on one)"),
    ("missed", "switches whose new mode is never declared before the next switch or the end of the run"),
    ("accuracy after delay", "per detected switch, the share of samples from the first correct declaration to "
                             "the end of the phase that declare the right mode; mean over the detected "
                             "switches with a 95% Student-t interval"),
    ("nominal cost / plain", "`tracking_cost_nominal` (sum of (y_true - r)^2 over the fault-free phase) "
                             "divided by the plain controller's on the same run (same noise draws); median "
                             "over the runs"),
    ("cost / plain", "the same for `tracking_cost`, the sum over the whole run after the warm-up"),
)

#: The figures of ``summary.md``: file stem, title, and how to read it.
FIGURES = (
    ("tradeoff", "Tracking cost against detection delay",
     "Each panel is a noise level (rows) and a tracking cost (left: the fault-free phase, right: the whole "
     "run), both relative to the plain controller on the same runs; x is the median delay over the switches. "
     "Lower left is better: a curve is one way of buying detection with tracking (constant rho_J over its "
     "values, the dither over its amplitude, auto over its floor or budget), a point is a single setting."),
    ("tradeoff_false_alarms", "Tracking cost against false alarms",
     "The same costs against the false alarms per 10,000 fault-free samples (symlog axis: 0 is drawn); the "
     "dashed line is the diagnosis's target. Left of the line, the diagnosis keeps its promise."),
    ("delay_vs_noise", "Detection delay and missed detections against noise",
     "Mean delay of the first switch over the detected runs with 95% intervals (top) and the share of runs "
     "that miss it (bottom), one line per controller setting."),
    ("accuracy_vs_noise", "Isolation accuracy against noise",
     "The share of samples after the warm-up that declare the true mode (undecided counts as wrong), mean "
     "with 95% intervals; the axis is fitted to the data."),
    ("delay_distribution", "Distribution of the detection delay",
     "Box plots of the first switch's delay over the detected runs, per setting and noise level; the tick "
     "labels count the missed runs."),
)


def detection_table(detection, mode_names: Sequence[str] = ()) -> str:
    """The detection per cell (:func:`~afdmpc.campaign.stats.detection_summary`) as a Markdown table."""
    if detection is None or len(detection) == 0:
        return "(no runs)"
    heads = ["setting", "noise", "runs", "runs with a false alarm", "false alarms per 10k (target)",
             "missed", "median delay", "p90 delay", "accuracy after delay", "nominal cost / plain",
             "cost / plain"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for _, r in detection.iterrows():
        rate = _fmt_ci(r["false_alarms_per_10k"], r["false_alarms_per_10k_ci_low"], r["false_alarms_per_10k_ci_high"])
        if math.isfinite(float(r["target_per_10k"])):
            rate += f" ({_fmt(float(r['target_per_10k']))})"
        cells = [cell_label(r), _fmt(float(r["noise"])), str(int(r["runs"])),
                 _share_ci(r["false_alarm_runs"], r["runs"], r["false_alarm_ci_low"], r["false_alarm_ci_high"]),
                 rate,
                 _share_ci(r["missed"], r["switches"], r["missed_ci_low"], r["missed_ci_high"]),
                 _delay(r["delay_median"]), _delay(r["delay_p90"]),
                 _fmt_ci(r["accuracy_after_delay_mean"], r["accuracy_after_delay_ci_low"],
                         r["accuracy_after_delay_ci_high"]),
                 _fmt(float(r["tracking_cost_nominal_to_plain"]), 3), _fmt(float(r["tracking_cost_to_plain"]), 3)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def switch_table(switches, mode_names: Sequence[str] = ()) -> str:
    """The detection per cell and switch (:func:`~afdmpc.campaign.stats.switch_summary`) as a Markdown table."""
    if switches is None or len(switches) == 0:
        return "(no switches)"
    heads = ["setting", "noise", "switch", "to mode", "runs", "missed", "median delay", "p90 delay",
             "accuracy after delay"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for _, r in switches.iterrows():
        mode = float(r["mode"])
        name = mode_names[int(mode)] if math.isfinite(mode) and 0 <= int(mode) < len(mode_names) else _fmt(mode)
        cells = [cell_label(r), _fmt(float(r["noise"])), str(int(r["switch"])), name, str(int(r["switches"])),
                 _share_ci(r["missed"], r["switches"], r["missed_ci_low"], r["missed_ci_high"]),
                 _delay(r["delay_median"]), _delay(r["delay_p90"]),
                 _fmt_ci(r["accuracy_after_delay_mean"], r["accuracy_after_delay_ci_low"],
                         r["accuracy_after_delay_ci_high"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_table(summary, metrics: Sequence[str] = METRICS) -> str:
    """The summary as a Markdown table: mean [95% interval] per metric."""
    if summary is None or len(summary) == 0:
        return "(no runs)"
    metrics = [m for m in metrics if f"{m}_mean" in summary.columns]
    heads = ["controller", "noise", "runs", "missed", *metrics, "median tracking_cost", "dither"]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for _, r in summary.iterrows():
        cells = [_label(r["controller"], float(r["rho_j"])), _fmt(float(r["noise"])), str(int(r["runs"])),
                 str(int(r["missed_detections"]))]
        cells += [_fmt_ci(r[f"{m}_mean"], r[f"{m}_ci_low"], r[f"{m}_ci_high"]) for m in metrics]
        cells.append(_fmt(float(r["tracking_cost_median"])))
        cells.append(_fmt(float(r["dither_amplitude"])) if r["controller"] == "dithered" else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paired_table(paired, metrics: Sequence[str] = PAIRED_METRICS) -> str:
    """Paired differences as a Markdown table: mean [95% interval] of ``controller - baseline``."""
    if paired is None or len(paired) == 0:
        return "(no plain or dithered runs to pair with)"
    metrics = [m for m in metrics if f"{m}_diff_mean" in paired.columns]
    heads = ["controller - baseline", "noise", "pairs", *metrics]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for _, r in paired.iterrows():
        cells = [f"{_label(r['controller'], float(r['rho_j']))} - {r['baseline']}", _fmt(float(r["noise"])),
                 str(int(r["pairs"]))]
        cells += [_fmt_ci(r[f"{m}_diff_mean"], r[f"{m}_diff_ci_low"], r[f"{m}_diff_ci_high"])
                  for m in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_markdown(spec: CampaignSpec, scenario, summary, paired, dither: Mapping[float, Mapping[str, Any]],
                     sessions: Sequence[Mapping[str, Any]], planned: int, finished: int,
                     timings=None, *, detection=None, switches=None, figures: Sequence[str] = ()) -> str:
    """The text of ``summary.md``.

    ``detection`` and ``switches`` are the frames of :func:`~afdmpc.campaign.stats.detection_summary`
    and :func:`~afdmpc.campaign.stats.switch_summary` (their tables come first); ``figures`` the
    stems of the plots drawn next to it (embedded with a sentence each, :data:`FIGURES`).
    """
    lines = [f"# Campaign: {scenario.name}", ""]
    lines.append(f"- runs per controller and noise level: {spec.runs} (seeds {spec.seed} .. "
                 f"{spec.seed + spec.runs - 1}, the same noise for every controller: paired)")
    lines.append(f"- finished runs: {finished} of {planned}"
                 + ("" if finished == planned else " (INCOMPLETE)"))
    lines.append(f"- steps per run: {spec.steps if spec.steps is not None else scenario.steps}; "
                 f"warm-up left out of the metrics: {scenario.warmup:g} s; Ts = {scenario.Ts:g} s")
    lines.append(f"- n_draws: {spec.n_draws if spec.n_draws is not None else scenario.controller.n_draws}")
    diagnosis = spec.diagnosis_settings(scenario)
    given = ", ".join(f"{k} = {v!r}" for k, v in (spec.diagnosis or {}).items()) or "the scenario's settings"
    lines.append(f"- decisions: the diagnosis's declared modes ({given}; target mean time between false alarms "
                 f"{diagnosis.false_alarm_mtbf:g} samples, i.e. {1e4 / diagnosis.false_alarm_mtbf:.3g} per 10,000)")
    if spec.fault_free:
        lines.append("- fault-free runs: the scenario's first plant phase only")
    if detection is not None and len(detection):
        lines += ["", "## Detection per setting and noise level", ""]
        lines += [f"- **{name}**: {text}" for name, text in METRIC_DEFINITIONS]
        lines += ["", detection_table(detection), ""]
        if switches is not None and len(switches) and int(switches["switch"].max()) > 1:
            lines += ["## Detection per switch", "", switch_table(switches, tuple(scenario.bank.names)), ""]
    drawn = [f for f in FIGURES if f[0] in figures]
    if drawn:
        lines += ["## Figures", ""]
        for stem, title, text in drawn:
            lines += [f"### {title}", "", f"![{title}]({stem}.png)", "", text, ""]
    lines += ["", "## Metrics: mean [95% Student-t interval of the mean]", "",
              "Detection delay in samples, averaged over the detected runs; `missed` counts the runs "
              "whose fault was never declared for good.", "", summary_table(summary), "",
              "## Paired differences (same noise sequence per run): to plain, and to dithered", "",
              "Mean [95% Student-t interval] of the per-run difference; the delay's over the runs "
              "that both controllers detected.", "",
              paired_table(paired), ""]
    if "dithered" in spec.controllers:
        lines += ["## Dither amplitude", ""]
        for s, v in dither.items():
            if v.get("source") == "tuned":
                lines.append(f"- noise {s:g}: amplitude {_fmt(v['amplitude'])} (pilot tracking cost "
                             f"{_fmt(v['cost'])}, target {_fmt(v['target'])} = the discriminating "
                             f"controller's {v.get('statistic', 'mean')} over {v['pilot_runs']} pilot "
                             f"runs; plain {_fmt(v['cost_at_zero'])})")
            else:
                lines.append(f"- noise {s:g}: amplitude {_fmt(v['amplitude'])} (given)")
        lines.append("")
    lines += ["## Throughput", "",
              "Per call of `run_campaign`: wall time split into cluster start-up, dither tuning "
              "(pilot runs) and the runs; runs/s/worker = campaign runs finished in the run phase / "
              "its wall time / worker threads.", "",
              "| call | runs executed | simulations | wall (s) | start-up (s) | tuning (s) | runs (s) "
              "| worker threads | runs/s/worker |",
              "|---|---|---|---|---|---|---|---|---|"]
    for j, sess in enumerate(sessions):
        lines.append(f"| {j + 1} | {sess['executed']} | {sess.get('simulations', '-')} | "
                     f"{_fmt(sess['wall_time_s'])} | {_fmt(sess.get('startup_s'))} | "
                     f"{_fmt(sess.get('tuning_s'))} | {_fmt(sess.get('runs_s'))} | {sess['workers']} | "
                     f"{_fmt(sess['runs_per_second_per_worker'])} |")
    if timings is not None and len(timings):
        lines += ["", "Mean wall time of one run on a worker, per controller:", ""]
        for controller, sub in timings.groupby("controller", sort=False):
            lines.append(f"- {controller}: {_fmt(float(sub['elapsed_s'].mean()))} s "
                         f"({len(sub)} runs)")
    lines.append("")
    return "\n".join(lines)
