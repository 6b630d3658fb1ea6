r"""Figures: closed-loop runs (the paper's Figs. 3-6), feasible regions (Figs. 1-2) and campaigns.

This is the only module of afdmpc that imports matplotlib.  It never touches pyplot's global
state: every function builds a :class:`matplotlib.figure.Figure` directly, writes it as a PNG
(through the Agg renderer that ``Figure.savefig`` picks for ``.png``) and returns it.  The
functions read result objects only (:class:`~afdmpc.trajectory.Trajectory`, plain arrays, a
:class:`pandas.DataFrame` of per-run metrics); nothing here computes a control quantity.

* :func:`plot_trajectory`: output ``y`` with the reference ``r``; input ``u`` with its bounds
  (6); ``V_M(theta_n, t)`` of every mode (eq. 3, log scale); the selected and the true mode.
  Switch times of the plant are vertical lines in every panel.
* :func:`plot_comparison`: two runs side by side (Fig. 3 against Fig. 4).
* :func:`plot_feasibility`: the hatched feasible set of ``u(t)`` against ``u(t-1)`` (Figs. 1-2).
* :func:`plot_accuracy_vs_noise`, :func:`plot_delay_vs_noise`, :func:`plot_tradeoff`,
  :func:`plot_delay_distribution`: Monte Carlo campaigns, with 95% confidence intervals of the
  mean (Student's t) as error bars.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from .errors import AfdmpcError
from .trajectory import Trajectory

__all__ = [
    "VM_FLOOR",
    "plot_trajectory",
    "plot_comparison",
    "plot_feasibility",
    "plot_accuracy_vs_noise",
    "plot_delay_vs_noise",
    "plot_tradeoff",
    "plot_delay_distribution",
]

# V_M is exactly 0 for a noiseless fit inside the ball (e.g. while the window is shorter than the
# state); a log axis cannot show 0, so values below the floor are drawn at the floor.
VM_FLOOR = 1e-16

_DPI = 120
_SWITCH_STYLE = {"color": "0.35", "linestyle": ":", "linewidth": 1.2}
_BOUND_STYLE = {"color": "0.3", "linestyle": "--", "linewidth": 1.0}

PathLike = str | os.PathLike[str]


def _save(fig: Figure, path: PathLike) -> Figure:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI, format="png")
    return fig


# ---------------------------------------------------------------------------- trajectories
def _mark_switches(ax, switch_times: Sequence[float], label: bool) -> None:
    for index, time in enumerate(switch_times):
        ax.axvline(time, label="plant switch" if (label and index == 0) else None, **_SWITCH_STYLE)


def _trajectory_axes(fig: Figure, gridspec, column: int, share_with: list | None = None) -> list:
    """Four axes in one column (y, u, V_M, mode), sharing x; rows 0-2 share y with ``share_with``."""
    axes: list = []
    for row in range(4):
        sharex = axes[0] if axes else None
        sharey = share_with[row] if share_with is not None and row < 3 else None
        axes.append(fig.add_subplot(gridspec[row, column], sharex=sharex, sharey=sharey))
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    return axes


def _draw_trajectory(axes: Sequence, traj: Trajectory, label: str | None, legend: bool) -> None:
    ax_y, ax_u, ax_v, ax_m = axes
    t = np.asarray(traj.t, dtype=float)
    y = np.asarray(traj.y, dtype=float)
    y_true = np.asarray(traj.y_true, dtype=float)
    switches = tuple(traj.switch_times)

    # output and reference (top panel of Figs. 3-6)
    ax_y.plot(t, traj.r, color="k", linestyle="--", linewidth=1.0, label="reference r")
    ax_y.plot(t, y, color="C0", linewidth=1.4, label="output y (measured)")
    if not np.allclose(y, y_true, equal_nan=True):
        ax_y.plot(t, y_true, color="C1", linewidth=0.9, alpha=0.8, label="y (noise-free)")
    _mark_switches(ax_y, switches, label=True)
    ax_y.set_ylabel("y")
    if label:
        ax_y.set_title(label)

    # input with its hard bounds (6); u(k) is held until k+1, hence the steps
    ax_u.step(t, traj.u, where="post", color="C2", linewidth=1.4, label="input u")
    bound_label = "input bounds"
    for bound in (traj.u_min, traj.u_max):
        if bound is not None and math.isfinite(bound):
            ax_u.axhline(bound, label=bound_label, **_BOUND_STYLE)
            bound_label = None
    fallback = np.asarray(traj.fallback, dtype=object)
    used = np.array([str(f) not in ("none", "Fallback.NONE") for f in fallback], dtype=bool)
    if used.any():
        ax_u.plot(t[used], np.asarray(traj.u, dtype=float)[used], linestyle="none", marker="x",
                  color="C3", markersize=5, label="fallback input")
    _mark_switches(ax_u, switches, label=False)
    ax_u.set_ylabel("u")

    # V_M of every mode (eq. 3), log scale with a floor for exact zeros
    vm = np.asarray(traj.vm, dtype=float).reshape(len(t), -1)
    for j, name in enumerate(traj.mode_names):
        values = vm[:, j]
        shown = np.where(np.isfinite(values), np.maximum(values, VM_FLOOR), np.nan)
        ax_v.plot(t, shown, color=f"C{j % 10}", linewidth=1.3, label=f"V_M({name})")
    ax_v.set_yscale("log")
    ax_v.set_ylabel(f"V_M (log; < {VM_FLOOR:g} drawn at {VM_FLOOR:g})", fontsize="small")
    _mark_switches(ax_v, switches, label=False)

    # selected and true mode
    names = tuple(traj.mode_names)
    true_mode = np.asarray(traj.true_mode, dtype=float)
    true_mode = np.where(true_mode >= 0, true_mode, np.nan)
    if np.isfinite(true_mode).any():
        ax_m.step(t, true_mode, where="post", color="0.6", linewidth=6, alpha=0.5, label="true mode",
                  solid_capstyle="butt")
    ax_m.step(t, np.asarray(traj.mode, dtype=float), where="post", color="C4", linewidth=1.4,
              label="selected mode")
    ax_m.set_yticks(range(len(names)))
    ax_m.set_yticklabels(names, fontsize="small")
    ax_m.set_ylim(-0.5, len(names) - 0.5)
    _mark_switches(ax_m, switches, label=False)
    ax_m.set_xlabel("t (s)")
    if len(t):
        ax_m.set_xlim(t[0], t[-1])

    if legend:
        for ax in axes:
            ax.legend(loc="best", fontsize="x-small", framealpha=0.8)
    for ax in axes:
        ax.grid(True, alpha=0.3)


def plot_trajectory(traj: Trajectory, path: PathLike, title: str | None = None) -> Figure:
    """The paper's layout of Figs. 3-6 for one run, written as a PNG.

    Panels, top to bottom: output ``y`` with the reference ``r`` (and the noise-free output when
    it differs); input ``u`` with the bounds ``u_min, u_max`` (dashed) and crosses where a
    fallback produced the input; ``V_M(theta_n, t)`` of every mode on a log scale (values below
    :data:`VM_FLOOR`, e.g. exact zeros, are drawn at the floor, as the axis label says); a strip
    of the selected mode over the true one.  The plant's switch times are dotted vertical lines.

    Parameters
    ----------
    traj : Trajectory
    path : str or path-like
        Where to write the PNG (parent folders are created).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(7.5, 8.5), layout="constrained")
    grid = fig.add_gridspec(4, 1, height_ratios=[3, 3, 3, 1.3])
    axes = _trajectory_axes(fig, grid, 0)
    _draw_trajectory(axes, traj, None, legend=True)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_comparison(traj_a: Trajectory, traj_b: Trajectory, path: PathLike,
                    labels: Sequence[str] = ("a", "b")) -> Figure:
    """Two runs side by side (e.g. Fig. 3 against Fig. 4), same panels as :func:`plot_trajectory`.

    The output, input and ``V_M`` panels share their y axes across the two columns so that the
    runs compare at a glance.
    """
    if len(labels) != 2:
        raise AfdmpcError(f"labels: expected two labels, one per trajectory, got {len(labels)}")
    fig = Figure(figsize=(13.0, 8.5), layout="constrained")
    grid = fig.add_gridspec(4, 2, height_ratios=[3, 3, 3, 1.3])
    left = _trajectory_axes(fig, grid, 0)
    right = _trajectory_axes(fig, grid, 1, share_with=left)
    _draw_trajectory(left, traj_a, str(labels[0]), legend=True)
    _draw_trajectory(right, traj_b, str(labels[1]), legend=False)
    return _save(fig, path)


# ---------------------------------------------------------------------------- feasibility
def _lines(values: Mapping[str, float] | Sequence[float] | None,
           axis_name: str) -> list[tuple[str | None, float]]:
    if values is None:
        return []
    if isinstance(values, Mapping):
        items = [(str(k), v) for k, v in values.items()]
    elif isinstance(values, int | float | np.floating | np.integer):
        items = [(None, values)]
    elif isinstance(values, Sequence | np.ndarray):
        items = [(None, v) for v in values]
    else:
        raise AfdmpcError(f"{axis_name}: expected a mapping label -> value or a sequence of values, "
                          f"got {type(values).__name__}")
    out = []
    for label, value in items:
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise AfdmpcError(f"{axis_name}: expected numbers (or a mapping label -> number), "
                              f"got {value!r}") from None
        if math.isfinite(number):
            out.append((label, number))
    return out


def plot_feasibility(
    u_prev: Any,
    intervals: Sequence[Sequence[tuple[float, float]]],
    path: PathLike,
    title: str | None = None,
    thresholds: Mapping[str, float] | Sequence[float] | None = None,
    previous_thresholds: Mapping[str, float] | Sequence[float] | None = None,
    u_bounds: tuple[float, float] | None = None,
) -> Figure:
    """The feasible values of ``u(t)`` against ``u(t-1)`` as hatched areas (the paper's Figs. 1-2).

    Parameters
    ----------
    u_prev : array_like, shape (n,)
        Increasing grid of ``u(t-1)``.
    intervals : sequence of n sequences of (lo, hi)
        At each grid value, the feasible set of ``u(t)`` as disjoint closed intervals (an empty
        sequence: nothing is feasible).  Runs of grid values with the same number of intervals
        are drawn as ``fill_between`` patches, each extended half a grid step to its neighbours.
    path : str or path-like
        Where to write the PNG.
    title : str, optional
    thresholds : mapping label -> value, or sequence of values, optional
        Values of ``u(t)`` drawn as dashed horizontal lines (e.g. Fig. 1's ``+-0.2069``).
    previous_thresholds : mapping or sequence, optional
        Values of ``u(t-1)`` drawn as dashed vertical lines.
    u_bounds : (lo, hi), optional
        Input bounds; they set both axes' limits (default: the data's range).
    """
    grid = np.asarray(u_prev, dtype=float).reshape(-1)
    if grid.size != len(intervals):
        raise AfdmpcError(f"intervals: expected one interval set per value of u_prev ({grid.size}), "
                          f"got {len(intervals)}")
    if grid.size == 0 or not np.all(np.isfinite(grid)) or np.any(np.diff(grid) <= 0):
        raise AfdmpcError("u_prev: expected a non-empty, finite, strictly increasing grid")
    sets = []
    for j, pieces in enumerate(intervals):
        pairs = []
        for piece in pieces:
            lo, hi = (float(v) for v in piece)
            if math.isnan(lo) or math.isnan(hi) or lo > hi:
                raise AfdmpcError(f"intervals[{j}]: expected (lo, hi) with lo <= hi, got {piece!r}")
            pairs.append((lo, hi))
        sets.append(sorted(pairs))
    finite = [v for s in sets for pair in s for v in pair if math.isfinite(v)]
    if u_bounds is not None:
        y_lo, y_hi = float(u_bounds[0]), float(u_bounds[1])
        x_lo, x_hi = y_lo, y_hi
    else:
        y_lo, y_hi = (min(finite), max(finite)) if finite else (-1.0, 1.0)
        x_lo, x_hi = float(grid[0]), float(grid[-1])
    span = max(y_hi - y_lo, 1e-12)

    # Boundaries between grid values: midpoints, and the grid's ends.
    edges = np.concatenate([[grid[0]], 0.5 * (grid[1:] + grid[:-1]), [grid[-1]]])
    fig = Figure(figsize=(6.0, 5.0), layout="constrained")
    ax = fig.add_subplot()
    counts = np.array([len(s) for s in sets])
    start = 0
    labelled = False
    while start < grid.size:
        stop = start
        while stop + 1 < grid.size and counts[stop + 1] == counts[start]:
            stop += 1
        if counts[start]:
            # x: the run's grid values, widened to the run's outer edges (half a step each side)
            xs = np.concatenate([[edges[start]], grid[start:stop + 1], [edges[stop + 1]]])
            for p in range(counts[start]):
                lo = np.array([sets[j][p][0] for j in range(start, stop + 1)])
                hi = np.array([sets[j][p][1] for j in range(start, stop + 1)])
                lo = np.clip(np.concatenate([[lo[0]], lo, [lo[-1]]]), y_lo - span, y_hi + span)
                hi = np.clip(np.concatenate([[hi[0]], hi, [hi[-1]]]), y_lo - span, y_hi + span)
                ax.fill_between(xs, lo, hi, facecolor="none", edgecolor="C0", hatch="///", linewidth=0.0,
                                label=None if labelled else "feasible u(t)")
                ax.plot(xs, lo, color="C0", linewidth=0.9)
                ax.plot(xs, hi, color="C0", linewidth=0.9)
                labelled = True
        start = stop + 1
    for index, (label, value) in enumerate(_lines(thresholds, "thresholds")):
        ax.axhline(value, color="C3", linestyle="--", linewidth=1.1,
                   label=label if label is not None else (f"u(t) = {value:.4g}" if index < 4 else None))
    for index, (label, value) in enumerate(_lines(previous_thresholds, "previous_thresholds")):
        ax.axvline(value, color="C2", linestyle="--", linewidth=1.1,
                   label=label if label is not None else (f"u(t-1) = {value:.4g}" if index < 4 else None))
    ax.set_xlim(x_lo, x_hi)
    pad = 0.05 * span
    ax.set_ylim(y_lo - pad, y_hi + pad)
    ax.set_xlabel("u(t-1)")
    ax.set_ylabel("u(t)")
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small", framealpha=0.9)
    if title:
        ax.set_title(title)
    return _save(fig, path)


# ---------------------------------------------------------------------------- campaigns
def _require(df, columns: Sequence[str]) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise AfdmpcError(f"df: missing column(s) {', '.join(repr(c) for c in missing)}; "
                          f"has {', '.join(repr(c) for c in df.columns)}")


def _mean_ci(values: Any) -> tuple[float, float, int]:
    """Mean, half-width of its 95% confidence interval (Student's t), and the count of finite values."""
    from scipy import stats

    data = np.asarray(values, dtype=float)
    data = data[np.isfinite(data)]
    n = data.size
    if n == 0:
        return math.nan, math.nan, 0
    mean = float(data.mean())
    if n == 1:
        return mean, 0.0, 1
    half = float(stats.t.ppf(0.975, n - 1) * data.std(ddof=1) / math.sqrt(n))
    return mean, half, n


def _rho_values(df) -> np.ndarray:
    if "rho_j" not in df.columns:
        return np.full(len(df), np.nan)
    return np.asarray(df["rho_j"], dtype=float)


def _groups(df) -> list[tuple[str, Any]]:
    """(label, sub-frame) per controller and value of rho_J, in a stable order."""
    rho = _rho_values(df)
    frame = df.assign(_rho=rho)
    out = []
    for controller in sorted(frame["controller"].astype(str).unique()):
        sub = frame[frame["controller"].astype(str) == controller]
        finite = sub["_rho"].to_numpy(dtype=float)
        if np.isfinite(finite).any():
            for value in sorted(set(finite[np.isfinite(finite)])):
                out.append((f"{controller} (rho_J = {value:.3g})", sub[sub["_rho"] == value]))
            rest = sub[~np.isfinite(finite)]
            if len(rest):
                out.append((controller, rest))
        else:
            out.append((controller, sub))
    return out


def _missed(sub) -> np.ndarray:
    """Missed detections per run: the ``missed_detection`` column if present, else a NaN delay."""
    if "missed_detection" in sub.columns:
        return np.asarray(sub["missed_detection"], dtype=bool)
    return ~np.isfinite(np.asarray(sub["detection_delay"], dtype=float))


def _noise_levels(df) -> list[float]:
    return sorted(float(v) for v in np.unique(np.asarray(df["noise"], dtype=float)))


def _errorbar_vs_noise(ax, df, column: str) -> None:
    for index, (label, sub) in enumerate(_groups(df)):
        levels = _noise_levels(sub)
        stats = [_mean_ci(sub[np.asarray(sub["noise"], dtype=float) == level][column]) for level in levels]
        means = [s[0] for s in stats]
        halves = [s[1] for s in stats]
        ax.errorbar(levels, means, yerr=halves, marker="o", markersize=4, capsize=3, linewidth=1.2,
                    color=f"C{index % 10}", label=label)


def plot_accuracy_vs_noise(df, path: PathLike) -> Figure:
    """Mean isolation accuracy against the noise level, one line per controller (and rho_J).

    ``df`` has one row per run with columns ``controller``, ``noise``, ``isolation_accuracy`` and
    optionally ``rho_j`` (NaN where it does not apply); error bars are 95% intervals of the mean.
    """
    _require(df, ("controller", "noise", "isolation_accuracy"))
    fig = Figure(figsize=(7.0, 4.5), layout="constrained")
    ax = fig.add_subplot()
    _errorbar_vs_noise(ax, df, "isolation_accuracy")
    ax.set_xlabel("measurement noise sigma")
    ax.set_ylabel("isolation accuracy")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    ax.set_title("Isolation accuracy against noise (95% intervals)")
    return _save(fig, path)


def plot_delay_vs_noise(df, path: PathLike) -> Figure:
    """Mean detection delay (detected runs) and the share of missed detections against the noise.

    Columns: ``controller``, ``noise``, ``detection_delay`` (NaN when not detected), optionally
    ``rho_j`` and ``missed_detection`` (else a NaN delay counts as missed).
    """
    _require(df, ("controller", "noise", "detection_delay"))
    fig = Figure(figsize=(7.0, 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 1, height_ratios=[3, 2])
    ax_delay = fig.add_subplot(grid[0])
    ax_missed = fig.add_subplot(grid[1], sharex=ax_delay)
    _errorbar_vs_noise(ax_delay, df, "detection_delay")
    for index, (label, sub) in enumerate(_groups(df)):
        noise = np.asarray(sub["noise"], dtype=float)
        missed = _missed(sub)
        levels = _noise_levels(sub)
        share = [float(missed[noise == level].mean()) for level in levels]
        ax_missed.plot(levels, share, marker="o", markersize=4, linewidth=1.2, color=f"C{index % 10}",
                       label=label)
    ax_delay.set_ylabel("detection delay (samples)\nmean over detected runs")
    ax_delay.tick_params(labelbottom=False)
    ax_delay.legend(loc="best", fontsize="small")
    ax_delay.set_title("Detection delay against noise (95% intervals)")
    ax_missed.set_ylabel("missed detections")
    ax_missed.set_ylim(-0.02, 1.02)
    ax_missed.set_xlabel("measurement noise sigma")
    for ax in (ax_delay, ax_missed):
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def _panel_grid(fig: Figure, count: int) -> list:
    columns = min(3, max(1, count))
    rows = math.ceil(count / columns)
    return [fig.add_subplot(rows, columns, i + 1) for i in range(count)]


def plot_tradeoff(df, path: PathLike) -> Figure:
    """Tracking cost against detection delay: the price of discrimination (one panel per noise level).

    Controllers with a finite ``rho_j`` are drawn as a curve over rho_J (points in increasing
    rho_J, each labelled); the others (``rho_j`` NaN) as single points.  Both coordinates are
    means with 95% intervals as error bars; the delay is averaged over the detected runs.
    Columns: ``controller``, ``noise``, ``detection_delay``, ``tracking_cost``, optionally ``rho_j``.
    """
    _require(df, ("controller", "noise", "detection_delay", "tracking_cost"))
    levels = _noise_levels(df)
    columns = min(3, max(1, len(levels)))
    rows = math.ceil(len(levels) / columns)
    fig = Figure(figsize=(5.2 * columns, 4.4 * rows), layout="constrained")
    axes = _panel_grid(fig, len(levels))
    rho_all = _rho_values(df)
    noise_all = np.asarray(df["noise"], dtype=float)
    for ax, level in zip(axes, levels, strict=True):
        at_level = df[noise_all == level]
        rho = rho_all[noise_all == level]
        controllers = sorted(at_level["controller"].astype(str).unique())
        for index, controller in enumerate(controllers):
            is_controller = np.asarray(at_level["controller"].astype(str) == controller)
            color = f"C{index % 10}"
            curve_values = sorted(set(rho[is_controller & np.isfinite(rho)]))
            if curve_values:
                points = []
                for value in curve_values:
                    sub = at_level[is_controller & (rho == value)]
                    d, d_half, _ = _mean_ci(sub["detection_delay"])
                    c, c_half, _ = _mean_ci(sub["tracking_cost"])
                    points.append((value, d, d_half, c, c_half))
                _, d, d_half, c, c_half = (np.array(v) for v in zip(*points, strict=True))
                ax.errorbar(d, c, xerr=d_half, yerr=c_half, marker="o", markersize=4, capsize=3,
                            linewidth=1.2, color=color, label=f"{controller} (over rho_J)")
                for value, x, _, y, _ in points:
                    if math.isfinite(x) and math.isfinite(y):
                        ax.annotate(f"{value:.3g}", (x, y), textcoords="offset points", xytext=(4, 4),
                                    fontsize="x-small", color=color)
            baseline = at_level[is_controller & ~np.isfinite(rho)]
            if len(baseline):
                d, d_half, _ = _mean_ci(baseline["detection_delay"])
                c, c_half, _ = _mean_ci(baseline["tracking_cost"])
                ax.errorbar([d], [c], xerr=[d_half], yerr=[c_half], marker="s", markersize=6, capsize=3,
                            linestyle="none", color=color, label=controller)
        ax.set_title(f"noise sigma = {level:g}")
        ax.set_xlabel("detection delay (samples, detected runs)")
        ax.set_ylabel("tracking cost")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="x-small")
    fig.suptitle("Tracking cost against detection delay (95% intervals; labels: rho_J)")
    return _save(fig, path)


def plot_delay_distribution(df, path: PathLike) -> Figure:
    """Box plots of the detection delay per controller (and rho_J), one panel per noise level.

    Only detected runs enter a box; each tick label says how many runs missed the detection.
    Columns: ``controller``, ``noise``, ``detection_delay``, optionally ``rho_j``, ``missed_detection``.
    """
    _require(df, ("controller", "noise", "detection_delay"))
    levels = _noise_levels(df)
    columns = min(3, max(1, len(levels)))
    rows = math.ceil(len(levels) / columns)
    groups_all = _groups(df)
    width = max(5.2, 0.9 * len(groups_all) + 2.0)
    fig = Figure(figsize=(width * columns, 4.6 * rows), layout="constrained")
    axes = _panel_grid(fig, len(levels))
    for ax, level in zip(axes, levels, strict=True):
        labels, data, positions = [], [], []
        for index, (label, sub) in enumerate(groups_all):
            sub = sub[np.asarray(sub["noise"], dtype=float) == level]
            if not len(sub):
                continue
            delays = np.asarray(sub["detection_delay"], dtype=float)
            finite = delays[np.isfinite(delays)]
            missed = int(_missed(sub).sum())
            labels.append(f"{label}\nmissed {missed}/{len(sub)}")
            positions.append(index)
            data.append(finite)
        drawn = [i for i, values in enumerate(data) if values.size]
        if drawn:
            ax.boxplot([data[i] for i in drawn], positions=[positions[i] for i in drawn], widths=0.6,
                       showmeans=True)
        ax.set_xticks(positions)
        ax.set_xticklabels(labels, fontsize="x-small", rotation=20, ha="right")
        if positions:
            ax.set_xlim(min(positions) - 0.7, max(positions) + 0.7)
        ax.set_ylabel("detection delay (samples)")
        ax.set_title(f"noise sigma = {level:g}")
        ax.grid(True, axis="y", alpha=0.3)
    fig.suptitle("Distribution of the detection delay (detected runs)")
    return _save(fig, path)
