r"""Figures: closed-loop runs (the paper's Figs. 3-6), feasible regions (Figs. 1-2) and campaigns.

This is the only module of afdmpc that imports matplotlib.  It never touches pyplot's global
state: every function builds a :class:`matplotlib.figure.Figure` directly and returns it; given a
``path``, it also renders the figure to PNG bytes (Agg) and writes them atomically
(:func:`afdmpc.io.atomic_write_bytes`).  The functions read result objects only
(:class:`~afdmpc.trajectory.Trajectory`, plain arrays, a :class:`pandas.DataFrame` of per-run
metrics); nothing here computes a control quantity.

* :func:`plot_trajectory`: output ``y`` with the reference ``r``; input ``u`` with its bounds
  (6); ``V_M(theta_n, t)`` of every mode (eq. 3) on a linear axis; the margin between the best
  and the second-best fit; the mode probabilities when the run has them (columns ``p_<mode>``);
  the selected, declared and true mode.  Switch times of the plant are vertical lines in every
  panel.  A run with ``p`` outputs and ``m`` inputs gets a panel per output (``y_1 .. y_p``, each
  with its reference) and per input (``u_1 .. u_m``, each with its bounds).
* :func:`plot_comparison`: two runs side by side (Fig. 3 against Fig. 4).
* :func:`plot_feasibility`: the hatched feasible set of ``u(t)`` against ``u(t-1)`` (Figs. 1-2).
* :func:`plot_accuracy_vs_noise`, :func:`plot_delay_vs_noise`, :func:`plot_delay_distribution`:
  Monte Carlo campaigns, with 95% confidence intervals of the mean (Student's t) as error bars;
  :func:`plot_tradeoff` and :func:`plot_tradeoff_false_alarms`: the trade-off curves of a
  campaign, tracking cost against detection delay and against false alarms (medians).

Every controller has one colour in every figure (:func:`controller_color`), legends sit outside
the axes, and the axes are fitted to the data.  Values that cannot be drawn (non-finite, or
larger than :data:`DRAW_LIMIT` in magnitude) are left out, and the axes say how many were.
"""

from __future__ import annotations

import io
import math
import os
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from .errors import AfdmpcError
from .io import atomic_write_bytes
from .trajectory import Trajectory

__all__ = [
    "CONTROLLER_COLORS",
    "DRAW_LIMIT",
    "controller_color",
    "plot_trajectory",
    "plot_comparison",
    "plot_feasibility",
    "plot_accuracy_vs_noise",
    "plot_delay_vs_noise",
    "plot_tradeoff",
    "plot_tradeoff_false_alarms",
    "plot_delay_distribution",
]

#: Values larger than this in magnitude are not drawn (the same limit beyond which the controller
#: treats a measurement as missing); matplotlib cannot lay out axes that span such ranges.
DRAW_LIMIT = 1e100

#: The colour of each built-in controller, the same in every figure of a run or a campaign.
CONTROLLER_COLORS: Mapping[str, str] = {
    "plain": "#1f77b4",           # blue
    "discriminating": "#d62728",  # red
    "dithered": "#2ca02c",        # green
    "soft-all": "#ff7f0e",        # orange
    "hard-next": "#9467bd",       # purple
    "hard-all": "#8c564b",        # brown
}
_OTHER_COLORS = ("#e377c2", "#17becf", "#bcbd22", "#7f7f7f", "#393b79", "#637939", "#8c6d31", "#843c39")
_MODE_COLORS = ("#0072b2", "#e69f00", "#009e73", "#cc79a7", "#56b4e9", "#d55e00", "#f0e442", "#000000")
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
_LINESTYLES = ("-", "--", "-.", ":")

_DPI = 120
_SWITCH_STYLE = {"color": "0.35", "linestyle": ":", "linewidth": 1.2}
_BOUND_STYLE = {"color": "0.3", "linestyle": "--", "linewidth": 1.0}
_LEGEND = {"fontsize": "x-small", "framealpha": 0.9, "loc": "upper left", "bbox_to_anchor": (1.01, 1.0),
           "borderaxespad": 0.0}

PathLike = str | os.PathLike[str]


def controller_color(name: object) -> str:
    """The colour of a controller in every figure.

    Built-in controllers have a fixed colour (:data:`CONTROLLER_COLORS`); any other name gets one
    of a second palette, chosen from a checksum of the name, so it too is the same in every
    figure and every process.  A trailing ``" (rho_J = ...)"`` is ignored: the values of rho_J of
    one controller share its colour and differ by marker and line style.
    """
    key = str(name).split(" (", 1)[0].strip()
    if key.startswith("ControllerKind."):
        key = key.split(".", 1)[1].lower().replace("_", "-")
    if key in CONTROLLER_COLORS:
        return CONTROLLER_COLORS[key]
    return _OTHER_COLORS[zlib.crc32(key.encode("utf-8")) % len(_OTHER_COLORS)]


def _mode_color(index: int) -> str:
    return _MODE_COLORS[index % len(_MODE_COLORS)]


def _save(fig: Figure, path: PathLike | None) -> Figure:
    """Render ``fig`` to PNG bytes, then write them atomically (nothing is written without a path)."""
    if path is not None:
        buffer = io.BytesIO()
        fig.savefig(buffer, dpi=_DPI, format="png")
        atomic_write_bytes(Path(path), buffer.getvalue())
    return fig


def _drawable(values: Any) -> tuple[np.ndarray, int]:
    """``values`` as floats with NaN where they cannot be drawn, and how many were blanked."""
    data = np.array(values, dtype=float, copy=True).reshape(-1)
    bad = ~np.isfinite(data) | (np.abs(np.nan_to_num(data, nan=0.0)) > DRAW_LIMIT)
    # NaN already means "no value" (a missing sample): count only what was there and is not drawn
    blanked = int(np.count_nonzero(bad & ~np.isnan(data)))
    data[bad] = np.nan
    return data, blanked


def _note_skipped(ax, count: int) -> None:
    if count:
        ax.text(0.01, 0.02, f"{count} value(s) not drawn (non-finite or |v| > {DRAW_LIMIT:g})",
                transform=ax.transAxes, fontsize="x-small", color="C3", ha="left", va="bottom",
                bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.0})


def _legend_outside(ax) -> None:
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, **_LEGEND)


def _figure_legend(fig: Figure, axes: Sequence) -> None:
    """One legend for the whole figure, right of the axes: the union of the axes' entries."""
    seen: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(label, handle)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="outside right upper", fontsize="small")


# ---------------------------------------------------------------------------- trajectories
def _mark_switches(ax, switch_times: Sequence[float], label: bool) -> None:
    for index, time in enumerate(switch_times):
        ax.axvline(time, label="plant switch" if (label and index == 0) else None, **_SWITCH_STYLE)


def _probabilities(traj: Trajectory) -> np.ndarray | None:
    """The mode probabilities, (T, N): ``traj.probabilities``, else the columns ``p_<mode>`` of
    ``traj.extra`` when there is one for every mode; None without them."""
    recorded = getattr(traj, "probabilities", None)
    if recorded is not None:
        return np.asarray(recorded, dtype=float).reshape(len(traj.t), -1)
    extra = traj.extra or {}
    if not traj.mode_names or not all(f"p_{name}" in extra for name in traj.mode_names):
        return None
    return np.column_stack([np.asarray(extra[f"p_{name}"], dtype=float) for name in traj.mode_names])


def _declared(traj: Trajectory) -> np.ndarray | None:
    """The declared mode per sample (-1 undecided): ``traj.declared``, else ``traj.extra["declared"]``."""
    recorded = getattr(traj, "declared", None)
    if recorded is None:
        recorded = (traj.extra or {}).get("declared")
    return None if recorded is None else np.asarray(recorded)


def _channel_panels(values: np.ndarray, name: str) -> list[str]:
    """``[name]`` for one channel, ``[name_1, .., name_k]`` for ``k`` columns."""
    array = np.asarray(values)
    return [name] if array.ndim < 2 else [f"{name}_{j + 1}" for j in range(array.shape[1])]


def _channel(values: Any, panel: str) -> np.ndarray:
    """The column of ``values`` a panel ``y_2`` (or ``u_1``) draws; all of it for ``y`` or ``u``."""
    array = np.asarray(values)
    if array.ndim < 2:
        return array
    return array[:, int(panel.rsplit("_", 1)[1]) - 1]


def _bound(value: Any, panel: str) -> float | None:
    """The input bound of a panel ``u_j`` (a per-input array) or ``u`` (a number)."""
    if value is None:
        return None
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.size == 1:
        return float(array[0])
    index = int(panel.rsplit("_", 1)[1]) - 1 if "_" in panel else 0
    return float(array[index]) if index < array.size else None


def _panels(traj: Trajectory) -> list[str]:
    panels = [*_channel_panels(traj.y, "y"), *_channel_panels(traj.u, "u"), "vm", "margin"]
    if _probabilities(traj) is not None:
        panels.append("probability")
    panels.append("mode")
    return panels


_HEIGHTS = {"y": 3.0, "u": 2.6, "vm": 2.6, "margin": 1.8, "probability": 1.8, "mode": 1.3}


def _height(panel: str) -> float:
    """The height ratio of a panel (``y_2`` as ``y``)."""
    return _HEIGHTS.get(panel, _HEIGHTS.get(panel.split("_", 1)[0], 2.0))


def _trajectory_axes(fig: Figure, gridspec, column: int, panels: Sequence[str],
                     share_with: list | None = None) -> list:
    """One axis per panel in one column, sharing x; the value panels share y with ``share_with``."""
    axes: list = []
    for row, panel in enumerate(panels):
        sharex = axes[0] if axes else None
        sharey = share_with[row] if share_with is not None and panel not in ("mode",) else None
        axes.append(fig.add_subplot(gridspec[row, column], sharex=sharex, sharey=sharey))
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    return axes


def _draw_trajectory(axes: Sequence, panels: Sequence[str], traj: Trajectory, label: str | None,
                     legend: bool) -> None:
    ax_of = dict(zip(panels, axes, strict=True))
    t = np.asarray(traj.t, dtype=float)
    switches = tuple(traj.switch_times)
    controller = traj.meta.get("controller") if traj.meta else None
    color = controller_color(controller) if controller is not None else CONTROLLER_COLORS["plain"]

    # output and reference (top panel of Figs. 3-6), one panel per output
    for panel in [name for name in panels if name == "y" or name.startswith("y_")]:
        _draw_output(ax_of[panel], panel, traj, t, color, switches, label if panel in ("y", "y_1") else None)
    # input with its hard bounds (6), one panel per input
    for panel in [name for name in panels if name == "u" or name.startswith("u_")]:
        _draw_input(ax_of[panel], panel, traj, t, color, switches)
    _draw_fits(ax_of, traj, t, color, switches)

    if legend:
        for ax in axes:
            _legend_outside(ax)
    for ax in axes:
        ax.grid(True, alpha=0.3)


def _draw_output(ax_y, panel: str, traj: Trajectory, t: np.ndarray, color: str, switches: tuple[float, ...],
                 label: str | None) -> None:
    """An output with its reference (and the noise-free output when it differs)."""
    y, skipped_y = _drawable(_channel(traj.y, panel))
    y_true, skipped_true = _drawable(_channel(traj.y_true, panel))
    r, skipped_r = _drawable(_channel(traj.r, panel))
    ax_y.plot(t, r, color="k", linestyle="--", linewidth=1.0, label="reference r")
    ax_y.plot(t, y, color=color, linewidth=1.4, label="output y (measured)")
    if np.allclose(y, y_true, equal_nan=True):
        skipped_true = 0  # not drawn: the same curve as y
    else:
        ax_y.plot(t, y_true, color="0.45", linewidth=0.9, alpha=0.9, label="y (noise-free)")
    _mark_switches(ax_y, switches, label=True)
    _note_skipped(ax_y, skipped_y + skipped_true + skipped_r)
    ax_y.set_ylabel(panel)
    if label:
        ax_y.set_title(label)


def _draw_input(ax_u, panel: str, traj: Trajectory, t: np.ndarray, color: str,
                switches: tuple[float, ...]) -> None:
    """An input with its hard bounds (6); u(k) is held until k+1, hence the steps."""
    u, skipped_u = _drawable(_channel(traj.u, panel))
    ax_u.step(t, u, where="post", color=color, linewidth=1.4, label="input u")
    bound_label: str | None = "input bounds"
    for bound in (_bound(traj.u_min, panel), _bound(traj.u_max, panel)):
        if bound is not None and math.isfinite(bound) and abs(bound) <= DRAW_LIMIT:
            ax_u.axhline(bound, label=bound_label, **_BOUND_STYLE)
            bound_label = None
    fallback = np.asarray(traj.fallback, dtype=object)
    used = np.array([str(f) not in ("none", "Fallback.NONE") for f in fallback], dtype=bool)
    if used.any():
        ax_u.plot(t[used], u[used], linestyle="none", marker="x", color="k", markersize=5,
                  label="fallback input")
    _mark_switches(ax_u, switches, label=False)
    _note_skipped(ax_u, skipped_u)
    ax_u.set_ylabel(panel)


def _draw_fits(ax_of: Mapping[str, Any], traj: Trajectory, t: np.ndarray, color: str,
               switches: tuple[float, ...]) -> None:
    """The fits, their margin, the probabilities and the modes (the panels below the signals)."""
    # V_M of every mode (eq. 3), linear: what the fits are, not how many decades apart
    ax_v = ax_of["vm"]
    vm = np.asarray(traj.vm, dtype=float).reshape(len(t), -1)
    skipped_v = 0
    drawn = np.full(vm.shape, np.nan)
    for j, name in enumerate(traj.mode_names):
        drawn[:, j], blanked = _drawable(vm[:, j])
        skipped_v += blanked
        ax_v.plot(t, drawn[:, j], color=_mode_color(j), linewidth=1.3, label=f"V_M({name})")
    ax_v.set_ylabel("V_M (fit)")
    _mark_switches(ax_v, switches, label=False)
    _note_skipped(ax_v, skipped_v)

    # the margin between the best and the second-best fit: how clearly the best mode wins
    ax_d = ax_of["margin"]
    if vm.shape[1] >= 2:
        ordered = np.sort(np.where(np.isfinite(drawn), drawn, np.inf), axis=1)
        with np.errstate(invalid="ignore"):
            margin = ordered[:, 1] - ordered[:, 0]
        margin[~np.isfinite(margin)] = np.nan
        ax_d.plot(t, margin, color="k", linewidth=1.2, label="second-best minus best V_M")
        ax_d.axhline(0.0, color="0.6", linewidth=0.8)
    else:
        ax_d.text(0.5, 0.5, "one mode: no margin", transform=ax_d.transAxes, ha="center", va="center",
                  fontsize="small", color="0.4")
    ax_d.set_ylabel("V_M margin")
    _mark_switches(ax_d, switches, label=False)

    # mode probabilities (columns p_<mode>), when the run has them
    if "probability" in ax_of:
        ax_p = ax_of["probability"]
        probabilities = _probabilities(traj)
        assert probabilities is not None  # the panel exists only with them
        for j, name in enumerate(traj.mode_names):
            p, _ = _drawable(probabilities[:, j])
            ax_p.plot(t, p, color=_mode_color(j), linewidth=1.3, label=f"P({name})")
        ax_p.set_ylabel("probability")
        _mark_switches(ax_p, switches, label=False)

    # selected, declared and true mode
    ax_m = ax_of["mode"]
    names = tuple(traj.mode_names)
    true_mode = np.asarray(traj.true_mode, dtype=float)
    true_mode = np.where(true_mode >= 0, true_mode, np.nan)
    if np.isfinite(true_mode).any():
        ax_m.step(t, true_mode, where="post", color="0.6", linewidth=6, alpha=0.5, label="true mode",
                  solid_capstyle="butt")
    ax_m.step(t, np.asarray(traj.mode, dtype=float), where="post", color=color, linewidth=1.4,
              label="selected mode")
    declared = _declared(traj)
    if declared is not None:
        if declared.dtype.kind not in "iuf":  # mode names, "" while undecided
            index = {name: j for j, name in enumerate(names)}
            declared = np.array([index.get(str(v), -1) for v in declared])
        values = np.asarray(declared, dtype=float)
        ax_m.step(t, np.where(values >= 0, values, np.nan), where="post", color="k", linewidth=1.0,
                  linestyle="--", label="declared mode (gaps: undecided)")
    ax_m.set_yticks(range(len(names)))
    ax_m.set_yticklabels(names, fontsize="small")
    ax_m.set_ylim(-0.5, len(names) - 0.5)
    _mark_switches(ax_m, switches, label=False)
    ax_m.set_xlabel("t (s)")
    if len(t):
        ax_m.set_xlim(t[0], t[-1])


def plot_trajectory(traj: Trajectory, path: PathLike | None = None, title: str | None = None) -> Figure:
    """The paper's layout of Figs. 3-6 for one run.

    Panels, top to bottom: output ``y`` with the reference ``r`` (and the noise-free output when
    it differs); input ``u`` with the bounds ``u_min, u_max`` (dashed) and crosses where a
    fallback produced the input; ``V_M(theta_n, t)`` of every mode (eq. 3) on a linear axis; the
    margin between the second-best and the best ``V_M`` (how clearly the selected mode wins: in
    the paper's Fig. 3 it stays near zero after 0.25 s); the mode probabilities of the diagnosis
    (``traj.probabilities``, or a column ``p_<mode>`` for every mode in ``traj.extra``); a strip
    of the selected mode (and the declared one, ``traj.declared`` or ``traj.extra["declared"]``)
    over the true one.  The plant's
    switch times are dotted vertical lines.  The run's controller sets the colour of ``y`` and
    ``u`` (:func:`controller_color`).

    Parameters
    ----------
    traj : Trajectory
    path : str or path-like, optional
        Where to write the PNG (parent folders are created); nothing is written without it.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    panels = _panels(traj)
    fig = Figure(figsize=(9.0, 1.9 * len(panels) + 0.8), layout="constrained")
    grid = fig.add_gridspec(len(panels), 1, height_ratios=[_height(p) for p in panels])
    axes = _trajectory_axes(fig, grid, 0, panels)
    _draw_trajectory(axes, panels, traj, None, legend=True)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_comparison(traj_a: Trajectory, traj_b: Trajectory, path: PathLike | None = None,
                    labels: Sequence[str] = ("a", "b")) -> Figure:
    """Two runs side by side (e.g. Fig. 3 against Fig. 4), same panels as :func:`plot_trajectory`.

    The value panels share their y axes across the two columns so that the runs compare at a
    glance: on the paper's example the plain run's ``V_M`` margin is a flat line at zero next to
    the discriminating run's.  The legends are right of the second column.
    """
    if len(labels) != 2:
        raise AfdmpcError(f"labels: expected two labels, one per trajectory, got {len(labels)}")
    panels_a, panels_b = _panels(traj_a), _panels(traj_b)
    panels = panels_a if len(panels_a) >= len(panels_b) else panels_b
    fig = Figure(figsize=(14.0, 1.9 * len(panels) + 0.8), layout="constrained")
    grid = fig.add_gridspec(len(panels), 2, height_ratios=[_height(p) for p in panels])
    left = _trajectory_axes(fig, grid, 0, panels)
    right = _trajectory_axes(fig, grid, 1, panels, share_with=left)
    for axes, traj, label, legend in ((left, traj_a, labels[0], False), (right, traj_b, labels[1], True)):
        own = _panels(traj)
        _draw_trajectory([axes[panels.index(p)] for p in own], own, traj, str(label), legend=legend)
        for p in panels:
            if p not in own:
                axes[panels.index(p)].set_visible(False)
    return _save(fig, path)


# ---------------------------------------------------------------------------- feasibility
def _lines(values: Mapping[str, float] | Sequence[float] | None,
           axis_name: str) -> list[tuple[str | None, float]]:
    items: list[tuple[str | None, Any]]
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
    path: PathLike | None = None,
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
    path : str or path-like, optional
        Where to write the PNG; nothing is written without it.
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
                lows = np.array([sets[j][p][0] for j in range(start, stop + 1)])
                highs = np.array([sets[j][p][1] for j in range(start, stop + 1)])
                lows = np.clip(np.concatenate([[lows[0]], lows, [lows[-1]]]), y_lo - span, y_hi + span)
                highs = np.clip(np.concatenate([[highs[0]], highs, [highs[-1]]]), y_lo - span, y_hi + span)
                ax.fill_between(xs, lows, highs, facecolor="none", edgecolor="C0", hatch="///", linewidth=0.0,
                                label=None if labelled else "feasible u(t)")
                ax.plot(xs, lows, color="C0", linewidth=0.9)
                ax.plot(xs, highs, color="C0", linewidth=0.9)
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
    _legend_outside(ax)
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
    with np.errstate(over="ignore", invalid="ignore"):  # huge values give an infinite mean: not drawn
        mean = float(data.mean())
        if n == 1:
            return mean, 0.0, 1
        half = float(stats.t.ppf(0.975, n - 1) * data.std(ddof=1) / math.sqrt(n))
    return mean, half, n


def _rho_values(df) -> np.ndarray:
    if "rho_j" not in df.columns:
        return np.full(len(df), np.nan)
    return np.asarray(df["rho_j"], dtype=float)


def _groups(df) -> list[tuple[str, Any, str, int]]:
    """(label, sub-frame, controller, style index) per controller setting, in a stable order.

    A setting is a value of rho_J, or with the campaign's ``curve`` and ``curve_value`` columns
    one point of a trade-off curve (the tuned dither, an amplitude of the dither sweep, ``auto``
    at a budget).  The style index numbers the settings of one controller (0 for the first or
    none): the colour comes from the controller, the marker and line style from the index.
    """
    if "curve" in df.columns:
        from .campaign.report import cell_label
        from .campaign.stats import _curves

        curve, value = _curves(df)
        frame = df.assign(_curve=curve, _value=value)
        out = []
        for controller in sorted(frame["controller"].astype(str).unique()):
            sub = frame[frame["controller"].astype(str) == controller]
            # NaN (no value) as inf in the set: every NaN is a distinct element
            # NaN (no value) as inf in the set: every NaN is a distinct element; the dithered
            # controller's own amplitude (tuned per noise level, or given) is one setting
            keys = sorted({(str(k), math.inf if k == "dithered" or math.isnan(float(v)) else float(v))
                           for k, v in zip(sub["_curve"], sub["_value"], strict=True)})
            for index, (k, v) in enumerate(keys):
                v = math.nan if math.isinf(v) else v
                same = sub["_curve"] == k
                if k != "dithered":
                    same &= np.isnan(sub["_value"]) if math.isnan(v) else (sub["_value"] == v)
                label = cell_label({"controller": controller, "curve": k, "curve_value": v})
                out.append((label, sub[same], controller, index))
        return out
    rho = _rho_values(df)
    frame = df.assign(_rho=rho)
    out = []
    for controller in sorted(frame["controller"].astype(str).unique()):
        sub = frame[frame["controller"].astype(str) == controller]
        finite = sub["_rho"].to_numpy(dtype=float)
        if np.isfinite(finite).any():
            index = 0
            for value in sorted(set(finite[np.isfinite(finite)])):
                out.append((f"{controller} (rho_J = {value:.3g})", sub[sub["_rho"] == value], controller, index))
                index += 1
            rest = sub[~np.isfinite(finite)]
            if len(rest):
                out.append((controller, rest, controller, index))
        else:
            out.append((controller, sub, controller, 0))
    return out


def _delay_column(df) -> str:
    """The delay the campaign plots show: to the first correct declaration of the first switch
    (``first_detection_delay``) where the results have it, else ``detection_delay``."""
    return "first_detection_delay" if "first_detection_delay" in df.columns else "detection_delay"


def _style(controller: str, index: int) -> dict[str, Any]:
    return {"color": controller_color(controller), "marker": _MARKERS[index % len(_MARKERS)],
            "linestyle": _LINESTYLES[index % len(_LINESTYLES)]}


def _missed(sub) -> np.ndarray:
    """Missed detections of the first switch per run: a NaN ``first_detection_delay`` in a run with a
    switch where the results have it, else the ``missed_detection`` column, else a NaN delay."""
    if "first_detection_delay" in sub.columns:
        missed = ~np.isfinite(np.asarray(sub["first_detection_delay"], dtype=float))
        if "n_switches" in sub.columns:
            missed &= np.asarray(sub["n_switches"], dtype=float) > 0
        return missed
    if "missed_detection" in sub.columns:
        return np.asarray(sub["missed_detection"], dtype=bool)
    return ~np.isfinite(np.asarray(sub["detection_delay"], dtype=float))


def _noise_levels(df) -> list[float]:
    levels, _ = _drawable(np.unique(np.asarray(df["noise"], dtype=float)))
    return sorted(float(v) for v in levels if math.isfinite(v))


def _points(xs: Sequence[float], means: Sequence[float], halves: Sequence[float]) -> tuple[np.ndarray, ...]:
    """The drawable (x, mean, half-width) triples; a half-width that cannot be drawn becomes 0."""
    x, bad_x = _drawable(xs)
    m, bad_m = _drawable(means)
    h, _ = _drawable(halves)
    keep = np.isfinite(x) & np.isfinite(m)
    h = np.where(np.isfinite(h), h, 0.0)
    return x[keep], m[keep], h[keep], np.array(bad_x + bad_m)


def _errorbar_vs_noise(ax, df, column: str) -> int:
    skipped = 0
    for label, sub, controller, index in _groups(df):
        noise = np.asarray(sub["noise"], dtype=float)
        levels = _noise_levels(sub)
        stats = [_mean_ci(sub[noise == level][column]) for level in levels]
        x, m, h, bad = _points(levels, [st[0] for st in stats], [st[1] for st in stats])
        skipped += int(bad)
        if x.size:
            ax.errorbar(x, m, yerr=h, markersize=4, capsize=3, linewidth=1.2, label=label,
                        **_style(controller, index))
    return skipped


def _fit_share_axis(ax) -> None:
    """Fit a share axis (accuracy, missed detections) to the data, never beyond [0, 1]."""
    ax.relim()
    ax.autoscale_view()
    low, high = ax.get_ylim()
    pad = 0.05 * max(high - low, 1e-3)
    ax.set_ylim(max(low - pad, -0.02), min(high + pad, 1.02))


def plot_accuracy_vs_noise(df, path: PathLike | None = None) -> Figure:
    """Mean isolation accuracy against the noise level, one line per controller (and rho_J).

    ``df`` has one row per run with columns ``controller``, ``noise``, ``isolation_accuracy`` and
    optionally ``rho_j`` (NaN where it does not apply); error bars are 95% intervals of the mean.
    The accuracy axis is fitted to the data (within 0-1).
    """
    _require(df, ("controller", "noise", "isolation_accuracy"))
    fig = Figure(figsize=(8.5, 4.5), layout="constrained")
    ax = fig.add_subplot()
    _note_skipped(ax, _errorbar_vs_noise(ax, df, "isolation_accuracy"))
    ax.set_xlabel("measurement noise sigma")
    ax.set_ylabel("isolation accuracy")
    _fit_share_axis(ax)
    ax.grid(True, alpha=0.3)
    _legend_outside(ax)
    ax.set_title("Isolation accuracy against noise (95% intervals)")
    return _save(fig, path)


def plot_delay_vs_noise(df, path: PathLike | None = None) -> Figure:
    """Mean detection delay (detected runs) and the share of missed detections against the noise.

    Columns: ``controller``, ``noise``, ``detection_delay`` (NaN when not detected), optionally
    ``rho_j`` and ``missed_detection`` (else a NaN delay counts as missed).  Campaign results
    (with ``first_detection_delay``) show the delay of the first switch to the first correct
    declaration, and a run misses when it never declares the new mode.
    """
    if "first_detection_delay" not in df.columns:
        _require(df, ("controller", "noise", "detection_delay"))
    _require(df, ("controller", "noise"))
    fig = Figure(figsize=(8.5, 6.5), layout="constrained")
    grid = fig.add_gridspec(2, 1, height_ratios=[3, 2])
    ax_delay = fig.add_subplot(grid[0])
    ax_missed = fig.add_subplot(grid[1], sharex=ax_delay)
    _note_skipped(ax_delay, _errorbar_vs_noise(ax_delay, df, _delay_column(df)))
    for label, sub, controller, index in _groups(df):
        noise = np.asarray(sub["noise"], dtype=float)
        missed = _missed(sub)
        levels = _noise_levels(sub)
        share = [float(missed[noise == level].mean()) for level in levels]
        ax_missed.plot(levels, share, markersize=4, linewidth=1.2, label=label, **_style(controller, index))
    ax_delay.set_ylabel("detection delay (samples)\nmean over detected runs")
    ax_delay.tick_params(labelbottom=False)
    _legend_outside(ax_delay)
    ax_delay.set_title("Detection delay against noise (95% intervals)")
    ax_missed.set_ylabel("share of runs\nwith a missed detection")
    _fit_share_axis(ax_missed)
    ax_missed.set_xlabel("measurement noise sigma")
    for ax in (ax_delay, ax_missed):
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def _panel_grid(fig: Figure, count: int) -> list:
    columns = min(3, max(1, count))
    rows = math.ceil(count / columns)
    return [fig.add_subplot(rows, columns, i + 1) for i in range(count)]


_CURVE_STYLE: Mapping[str, dict[str, Any]] = {
    "rho_j": {"marker": "o", "linestyle": "-", "what": "constant rho_J", "value": "rho_J"},
    "auto": {"marker": "^", "linestyle": "--", "what": "auto", "value": "floor"},
    "auto-budget": {"marker": "v", "linestyle": "--", "what": "auto over its budget", "value": "budget"},
    "dither": {"marker": "s", "linestyle": "-", "what": "over amplitude", "value": "amplitude"},
}


def _curve_order(cell: Mapping[str, Any]) -> tuple[bool, float]:
    """The order of a curve's points: by value; auto without a floor first (a floor of 0), any other
    point without a value (no cap) last."""
    value = float(cell["curve_value"])
    if math.isnan(value):
        return (cell["curve"] != "auto", 0.0)
    return (False, value)


def _tradeoff_cells(df) -> list[dict[str, Any]]:
    """Per cell (controller, curve, value, noise): the medians the trade-off plots draw.

    ``delay``: the median delay over every switch of the cell's runs (``switch_delays``, else
    ``detection_delay``; a missed switch counts as infinite); ``alarms``: false alarms per 10,000
    fault-free samples, pooled; ``cost`` and ``cost_nominal``: the median over the runs of the
    ratio to the plain controller's run with the same noise draws (when the plain controller and
    a ``run`` column are there; else the medians themselves).
    """
    from .campaign.columns import split_cell
    from .campaign.stats import _curves, cells_of, delay_quantile

    curve_all, _ = _curves(df)
    plain = df[(df["controller"].astype(str) == "plain") & (curve_all == "plain")]
    relative = len(plain) > 0 and "run" in df.columns
    out = []
    for labels, sub in cells_of(df):
        curve = labels["curve"]
        if curve == labels["controller"] == "discriminating":
            curve = "rho_j" if math.isfinite(labels["curve_value"]) else "discriminating"
        if curve == "dithered" and "curve" not in df.columns:
            curve = "dithered"
        if "switch_delays" in sub.columns:
            delays = [d for v in sub["switch_delays"] for d in split_cell(v)]
        else:
            delays = list(np.asarray(sub["detection_delay"], dtype=float))
        cell: dict[str, Any] = {**labels, "curve": curve, "delay": delay_quantile(delays, 0.5)}
        if "false_alarms" in sub.columns and "n_fault_free" in sub.columns:
            exposure = float(np.nansum(np.asarray(sub["n_fault_free"], dtype=float)))
            events = float(np.nansum(np.asarray(sub["false_alarms"], dtype=float)))
            cell["alarms"] = 1e4 * events / exposure if exposure > 0 else math.nan
        else:
            cell["alarms"] = math.nan
        base = plain[np.asarray(plain["noise"], dtype=float) == labels["noise"]]
        for key, column in (("cost", "tracking_cost"), ("cost_nominal", "tracking_cost_nominal")):
            if column not in sub.columns:
                cell[key] = math.nan
                continue
            if relative and len(base):
                merged = sub[["run", column]].merge(base[["run", column]], on="run", suffixes=("", "_base"))
                a = np.asarray(merged[column], dtype=float)
                b = np.asarray(merged[f"{column}_base"], dtype=float)
                with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                    keep = np.isfinite(a) & np.isfinite(b) & (b > 0) & (np.abs(a) <= DRAW_LIMIT)
                    cell[key] = float(np.median(a[keep] / b[keep])) if keep.any() else math.nan
            else:
                values, _ = _drawable(sub[column])
                finite = values[np.isfinite(values)]
                cell[key] = float(np.median(finite)) if finite.size else math.nan
        out.append(cell)
    return out


def _tradeoff(df, path: PathLike | None, x_key: str, false_alarm_mtbf: float | None) -> Figure:
    _require(df, ("controller", "noise", "tracking_cost") + (() if x_key == "alarms" or "switch_delays" in df.columns
                                                               else ("detection_delay",)))
    if x_key == "alarms":
        _require(df, ("false_alarms", "n_fault_free"))
    cells = _tradeoff_cells(df)
    levels = _noise_levels(df)
    cost_keys = [("cost_nominal", "fault-free phase"), ("cost", "whole run")] \
        if "tracking_cost_nominal" in df.columns else [("cost", "whole run")]
    from .campaign.stats import _curves

    curve_all, _ = _curves(df)
    relative = bool(((df["controller"].astype(str) == "plain") & (curve_all == "plain")).any()) and "run" in df.columns
    rows, columns = max(1, len(levels)), len(cost_keys)
    fig = Figure(figsize=(4.4 * columns + 3.2, 3.3 * rows + 0.6), layout="constrained")
    axes = [[fig.add_subplot(rows, columns, i * columns + j + 1) for j in range(columns)] for i in range(rows)]
    for i, level in enumerate(levels):
        at_level = [c for c in cells if c["noise"] == level]
        for j, (cost_key, cost_name) in enumerate(cost_keys):
            ax = axes[i][j]
            skipped = 0
            families: dict[tuple[str, str], list[dict[str, Any]]] = {}
            for c in at_level:
                families.setdefault((c["controller"], c["curve"]), []).append(c)
            dither_points = [c for key, cs in families.items() if key[1] in ("dither", "dithered") for c in cs]
            drawn_dither = False
            for (controller, curve), members in families.items():
                color = controller_color(controller)
                if curve in ("dither", "dithered"):
                    if drawn_dither:
                        continue
                    drawn_dither = True
                    members = dither_points
                    curve = "dither" if len(members) > 1 else "dithered"
                style = _CURVE_STYLE.get(curve)
                members = sorted(members, key=_curve_order)
                xs, bad_x = _drawable([c[x_key] for c in members])
                ys, bad_y = _drawable([c[cost_key] for c in members])
                skipped += bad_x + bad_y
                keep = np.isfinite(xs) & np.isfinite(ys)
                if not keep.any():
                    continue
                if style is not None and len(members) > 1:
                    label = f"{controller}, {style['what']} (labels: {style['value']})"
                    ax.plot(xs[keep], ys[keep], color=color, marker=style["marker"], linestyle=style["linestyle"],
                            markersize=5, linewidth=1.3, label=label)
                    for c, x, y in zip([m for m, k in zip(members, keep, strict=True) if k], xs[keep], ys[keep],
                                       strict=True):
                        if math.isfinite(c["curve_value"]) or c["curve"] in ("auto", "auto-budget"):
                            text = ("no floor" if c["curve"] == "auto" else "no cap") \
                                if not math.isfinite(c["curve_value"]) else \
                                f"{c['curve_value']:.3g}" + (" (tuned)" if c["curve"] == "dithered" else "")
                            ax.annotate(text, (x, y), textcoords="offset points", xytext=(4, 3),
                                        fontsize="xx-small", color=color)
                else:
                    marker = {"plain": "D", "dithered": "s"}.get(curve, (style or {}).get("marker", "o"))
                    name = controller if curve in (controller, "plain") else \
                        f"{controller}, {curve}" if style is None else f"{controller}, {style['what']}"
                    if curve == "dithered":
                        name = f"{controller} (tuned)"
                    for c, x, y in zip([m for m, k in zip(members, keep, strict=True) if k], xs[keep], ys[keep],
                                       strict=True):
                        ax.plot([x], [y], color=color, marker=marker, markersize=7, linestyle="none", label=name)
                        if style is not None and math.isfinite(c["curve_value"]):
                            ax.annotate(f"{c['curve_value']:.3g}", (x, y), textcoords="offset points",
                                        xytext=(4, 3), fontsize="xx-small", color=color)
            if x_key == "alarms":
                ax.set_xscale("symlog", linthresh=1.0)
                if false_alarm_mtbf:
                    ax.axvline(1e4 / false_alarm_mtbf, color="0.3", linestyle="--", linewidth=1.0,
                               label="target of the diagnosis")
                ax.set_xlabel("false alarms per 10,000 fault-free samples")
            else:
                ax.set_xlabel("median detection delay (samples, all switches)")
            ax.set_ylabel(f"tracking cost, {cost_name}" + ("\n(median ratio to plain)" if relative else "\n(median)"))
            ax.set_title(f"noise sigma = {level:g}: {cost_name}", fontsize="small")
            ax.grid(True, alpha=0.3)
            ax.relim()
            ax.autoscale_view()
            ys_all = np.array([y for line in ax.get_lines() for y in np.asarray(line.get_ydata(), dtype=float)])
            ys_all = ys_all[np.isfinite(ys_all) & (ys_all > 0)]
            if ys_all.size and ys_all.max() > 10 * ys_all.min():  # a spread of decades: a log axis shows them all
                ax.set_yscale("log")
            if x_key == "alarms":
                xs_all = np.array([x for line in ax.get_lines() for x in np.asarray(line.get_xdata(), dtype=float)])
                xs_all = xs_all[np.isfinite(xs_all)]
                target = 1e4 / false_alarm_mtbf if false_alarm_mtbf else 1.0
                high = 1.5 * max(float(xs_all.max()) if xs_all.size else 0.0, 2.0 * target)
                ax.set_xlim(-0.1, high)
                ticks = [t for t in (0, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000) if t <= high]
                ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
            _note_skipped(ax, skipped)
    _figure_legend(fig, [ax for row in axes for ax in row])
    what = "false alarms" if x_key == "alarms" else "detection delay"
    fig.suptitle(f"Tracking cost against {what}: lower left is better")
    return _save(fig, path)


def plot_tradeoff(df, path: PathLike | None = None) -> Figure:
    """Tracking cost against the median detection delay, one row of panels per noise level (eq. 13's price).

    Left: the tracking cost of the fault-free phase (``tracking_cost_nominal``, when the column
    is there); right: of the whole run after the warm-up (``tracking_cost``); both as the median
    over the runs of the ratio to the plain controller's run with the same noise draws (when the
    plain controller ran; else the medians).  The delay is the median over every switch of the
    cell's runs (``switch_delays``, else ``detection_delay``), a missed switch counting as
    infinite (a cell missing more than half is not drawn).  Curves: constant rho_J over its
    values, ``auto`` over its excitation budget, the dither over its amplitude (the tuned point
    included); each point is labelled with its value.  Other settings are single points.  One
    colour per controller (:func:`controller_color`), the curve's kind in the marker and line.
    A panel whose costs spread over more than a decade has a log cost axis.
    """
    return _tradeoff(df, path, "delay", None)


def plot_tradeoff_false_alarms(df, path: PathLike | None = None, false_alarm_mtbf: float | None = None) -> Figure:
    """Tracking cost against false alarms per 10,000 fault-free samples (pooled), per noise level.

    As :func:`plot_tradeoff`, with the false-alarm rate on a symlog axis (0 is drawn); with
    ``false_alarm_mtbf``, a dashed line at the diagnosis's target ``1e4 / false_alarm_mtbf``.
    Columns: ``controller``, ``noise``, ``tracking_cost``, ``false_alarms``, ``n_fault_free``.
    """
    return _tradeoff(df, path, "alarms", false_alarm_mtbf)


def plot_delay_distribution(df, path: PathLike | None = None) -> Figure:
    """Box plots of the detection delay per controller (and rho_J), one panel per noise level.

    Only detected runs enter a box; each tick label says how many runs missed the detection.
    Columns: ``controller``, ``noise``, ``detection_delay``, optionally ``rho_j``, ``missed_detection``
    (campaign results: ``first_detection_delay``, as in :func:`plot_delay_vs_noise`).
    """
    if "first_detection_delay" not in df.columns:
        _require(df, ("controller", "noise", "detection_delay"))
    _require(df, ("controller", "noise"))
    column = _delay_column(df)
    levels = _noise_levels(df)
    columns = min(3, max(1, len(levels)))
    rows = math.ceil(len(levels) / columns)
    groups_all = _groups(df)
    width = max(5.2, 0.9 * len(groups_all) + 2.0)
    fig = Figure(figsize=(width * columns, 4.6 * rows), layout="constrained")
    axes = _panel_grid(fig, len(levels))
    for ax, level in zip(axes, levels, strict=True):
        labels, data, positions, colors = [], [], [], []
        skipped = 0
        for position, (label, sub, controller, _) in enumerate(groups_all):
            sub = sub[np.asarray(sub["noise"], dtype=float) == level]
            if not len(sub):
                continue
            delays, bad = _drawable(sub[column])
            skipped += bad
            missed = int(_missed(sub).sum())
            labels.append(f"{label}\nmissed {missed}/{len(sub)}")
            positions.append(position)
            data.append(delays[np.isfinite(delays)])
            colors.append(controller_color(controller))
        drawn = [i for i, values in enumerate(data) if values.size]
        if drawn:
            boxes = ax.boxplot([data[i] for i in drawn], positions=[positions[i] for i in drawn], widths=0.6,
                               showmeans=True, patch_artist=True)
            for patch, i in zip(boxes["boxes"], drawn, strict=True):
                patch.set_facecolor(colors[i])
                patch.set_alpha(0.35)
                patch.set_edgecolor(colors[i])
        ax.set_xticks(positions)
        ax.set_xticklabels(labels, fontsize="x-small", rotation=20, ha="right")
        if positions:
            ax.set_xlim(min(positions) - 0.7, max(positions) + 0.7)
        _note_skipped(ax, skipped)
        ax.set_ylabel("detection delay (samples)")
        ax.set_title(f"noise sigma = {level:g}")
        ax.grid(True, axis="y", alpha=0.3)
    fig.suptitle("Distribution of the detection delay (detected runs)")
    return _save(fig, path)
