r"""Monte Carlo campaigns on a local or remote Dask cluster, resumable, with paired noise.

A campaign (:class:`CampaignSpec`) runs one scenario many times under measurement noise, for
several controllers, and summarises the detection metrics of :mod:`afdmpc.fdi` per controller
and noise level.  Only this module imports dask.

The run list
------------
Every ``(controller [x rho_J], noise level, run index i)``, ``i = 0 .. runs-1``.  Run ``i`` uses the
seed ``seed + i`` for the measurement noise (and the disturbance) of
:func:`afdmpc.simulation.simulate` *and* for the controller's own draws (Algorithm 1, the dither):
at a given noise level and ``i`` every controller sees the same noise sequence, so the
comparison between controllers is *paired* (see :func:`paired_differences`).  The discriminating
controller runs once per value of ``rho_j`` (an empty tuple: the scenario's rho_J, by default the
paper's ``gamma_bar_1**2``); the other controllers ignore ``rho_j``.  Each run has a stable key,
e.g. ``discriminating/rho_j=default/noise=0.005/run=3`` (:func:`run_key`).

Dither tuning
-------------
The dithered baseline is the plain MPC (4) plus a dither on its input (PRBS by default).  Its
amplitude is chosen, per noise level, so that its tracking cost matches the discriminating
controller's, so that the two are compared at the same price in tracking:

1. the target is the median (``tune_statistic``; or the mean) of the tracking costs of the
   discriminating controller (at the first value of ``rho_j``, or the default rho_J) over
   ``pilot_runs`` pilot runs with the seeds ``seed + 0 .. seed + pilot_runs - 1`` (default 8; the
   pilot runs with an index below ``runs`` are campaign runs of the discriminating controller:
   they are stored in the results and not run again);
2. ``f(a)``, the same statistic of the dithered controller's tracking costs with amplitude ``a``
   over the same pilot seeds (common random numbers: the same noise and the same dither signs for
   every ``a``, so ``f`` is a deterministic function of ``a``), is evaluated at ``a = 0`` (the plain
   MPC) and at ``a = u_max - u_min`` (above which the clipped input cannot move further);
3. if the target lies below ``f(0)`` the amplitude is 0, if above ``f(u_max - u_min)`` it is
   ``u_max - u_min``; otherwise ``tune_iterations`` bisection steps on ``f(a) - target`` shrink the
   bracket, and the amplitude is the evaluated point whose cost is closest to the target.

Why the median by default: under noise the tracking cost is heavy-tailed (a few runs in a
hundred lose track for a while and cost ten times the typical run), so the mean of a handful of
pilot runs is dominated by whether one of them is such a run.  In a 500-run campaign of
``pitch-fault`` at noise 0.02, the mean over 8 pilot runs of the discriminating controller was
0.55 against 0.29 over all 500 runs (one pilot run cost 3.1), and a dither matched to it cost
twice as much as the discriminating controller; the median of the pilots is not thrown off
like that.

The tuned amplitudes, the targets and the costs reached are written to ``campaign.json`` and to
``summary.md``.  A given ``dither`` skips the tuning.  The tuning is in-sample on the pilot seeds,
and a statistic of a few runs is itself noisy: the campaign's means and medians of the two
controllers' tracking costs (in the summary) show how well the match holds over all runs.

Resuming
--------
Each finished run's row is appended to ``results.csv`` at once (a fixed header written when the
file is created; one line per run, flushed and fsync'ed).  On start, the file is read back, a
truncated last line (an interruption mid-write) or a malformed line is dropped (the file is then
rewritten atomically), and runs whose key is already there are skipped.  The rows hold only
quantities that are deterministic in the run's parameters (the wall times go to ``timings.csv``),
and the file is rewritten in the canonical order of the run list at the end of every call, so a
campaign stopped and started again with the same command ends with the same ``results.csv`` as
an uninterrupted one.  ``campaign.json`` stores the spec and a hash of the scenario file; another
spec in the same folder is refused.

Summary
-------
``summary.csv`` and ``summary.md`` hold, per controller (and rho_J) and noise level, each metric's
mean over the runs where it is finite and a 95% Student-t interval on that mean
(:func:`mean_interval`; the detection delay is averaged over the detected runs only), the count
of missed detections, and the paired differences to the plain controller and to the dithered
one (:func:`paired_differences`).  ``summary.md`` also gives the tuned dither amplitudes and the
throughput (runs per second per worker thread).  The plots of :mod:`afdmpc.plotting` are drawn
from the results.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import hashlib
import io
import json
import math
import os
import socket
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .errors import AfdmpcError, SettingsError
from .io import atomic_write_bytes, atomic_write_text, to_jsonable, write_json
from .settings import ControllerKind

__all__ = [
    "METRICS",
    "RESULT_COLUMNS",
    "CampaignSpec",
    "CampaignResult",
    "run_key",
    "run_one",
    "mean_interval",
    "summarize",
    "paired_differences",
    "tune_amplitudes",
    "run_campaign",
    "reproduce_campaign",
    "REPRODUCE_RUNS",
]

# Metrics of afdmpc.fdi.DetectionMetrics that are summarised (means and intervals).
METRICS = ("detection_delay", "isolation_accuracy", "false_alarm_rate", "tracking_cost", "input_energy",
           "max_input_move")

# Columns of results.csv, in order.  Only quantities that are deterministic in the run's
# parameters: an interrupted and resumed campaign must end with the same file.
RESULT_COLUMNS = (
    "key", "controller", "rho_j", "noise", "run", "seed", "steps", "dither_amplitude",
    "detection_delay", "isolation_accuracy", "false_alarm_rate", "missed_detection",
    "tracking_cost", "input_energy", "max_input_move", "n_samples", "switch_sample", "fallback_steps",
)
TIMING_COLUMNS = ("key", "worker", "elapsed_s")

RESULTS_FILE = "results.csv"
TIMINGS_FILE = "timings.csv"
SPEC_FILE = "campaign.json"

_INTEGER_COLUMNS = ("run", "seed", "steps", "n_samples", "switch_sample", "fallback_steps")
_BOOL_COLUMNS = ("missed_detection",)
_STRING_COLUMNS = ("key", "controller")
_STATISTICS = {"median": np.median, "mean": np.mean}

# The noise levels, controllers and run count of `afdmpc reproduce`'s campaign (reproduce_campaign).
REPRODUCE_NOISE = (0.002, 0.005, 0.01)
REPRODUCE_CONTROLLERS = ("plain", "dithered", "discriminating")
REPRODUCE_RUNS = 40


# ---------------------------------------------------------------------------------------------- spec
def _float_tuple(name: str, values: Any, minimum: float = 0.0,
                 allow_empty: bool = False) -> tuple[float, ...]:
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        raise SettingsError(f"{name}: expected a sequence of numbers, got {values!r}")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise SettingsError(f"{name}: expected numbers, got {v!r}")
        v = float(v)
        if not math.isfinite(v) or v < minimum:
            raise SettingsError(f"{name}: every value must be finite and >= {minimum:g}, got {v!r}")
        out.append(v)
    if not out and not allow_empty:
        raise SettingsError(f"{name}: needs at least one value")
    if len(set(out)) != len(out):
        raise SettingsError(f"{name}: values must be distinct, got {out}")
    return tuple(out)


def _integer(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise SettingsError(f"{name}: expected an integer, got {value!r}")
    if value < minimum:
        raise SettingsError(f"{name}: must be at least {minimum}, got {value}")
    return int(value)


def _builtin_text(name: str) -> str | None:
    """The TOML text of a built-in scenario, or None when ``name`` is not one."""
    entry = resources.files("afdmpc") / "scenarios" / f"{name}.toml"
    if "/" in name or "\\" in name or not entry.is_file():
        return None
    return entry.read_text(encoding="utf-8")


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign runs (checked at construction; errors name the field).

    Attributes
    ----------
    scenario
        A built-in scenario name (see :func:`afdmpc.scenario.builtin_scenarios`) or a TOML file.
        A file's text is sent to the workers, so a remote cluster need not see the file.
    runs
        Runs per controller (and rho_J) and noise level, ``>= 1``.
    noise
        Measurement-noise standard deviations, distinct, ``>= 0``.
    controllers
        Controller kinds (``plain``, ``dithered``, ``discriminating``, ``hard-next``, ...), distinct.
    rho_j
        Values of rho_J for the discriminating controller, one set of runs each; empty: the
        scenario's rho_J (by default the paper's ``gamma_bar_1**2``).
    seed
        Run ``i`` uses the seed ``seed + i`` (noise, disturbance and the controller's draws).
    steps
        Samples per run; None: the scenario's.
    dither
        Dither amplitude of the dithered controller; None: tuned per noise level (module docstring).
    dither_kind
        ``"prbs"`` or ``"gaussian"``.
    n_draws
        Draws of Algorithm 1 for the nonconvex controllers; None: the scenario's.
    pilot_runs, tune_iterations
        Pilot runs per noise level and bisection steps of the dither tuning.
    tune_statistic
        ``"median"`` (default) or ``"mean"``: the statistic of the pilot runs' tracking costs that
        the tuning matches (module docstring).
    """

    scenario: str
    runs: int
    noise: tuple[float, ...] = (0.005,)
    controllers: tuple[str, ...] = REPRODUCE_CONTROLLERS
    rho_j: tuple[float, ...] = ()
    seed: int = 0
    steps: int | None = None
    dither: float | None = None
    dither_kind: str = "prbs"
    n_draws: int | None = None
    pilot_runs: int = 8
    tune_iterations: int = 12
    tune_statistic: str = "median"

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        scenario = self.scenario
        if isinstance(scenario, os.PathLike):
            scenario = os.fspath(scenario)
        if not isinstance(scenario, str) or not scenario:
            raise SettingsError(f"scenario: expected a built-in scenario name or a TOML path, "
                                f"got {scenario!r}")
        if _builtin_text(scenario) is None and not Path(scenario).is_file():
            from .scenario import builtin_scenarios

            names = ", ".join(sorted(builtin_scenarios()))
            raise SettingsError(f"scenario: {scenario!r} is neither a built-in scenario ({names}) "
                                f"nor an existing TOML file")
        set_(self, "scenario", scenario)
        set_(self, "runs", _integer("runs", self.runs, 1))
        set_(self, "noise", _float_tuple("noise", self.noise))
        controllers = self.controllers
        if isinstance(controllers, str) or not isinstance(controllers, Iterable):
            raise SettingsError(f"controllers: expected a sequence of controller names, got {controllers!r}")
        names = []
        allowed = ", ".join(repr(k.value) for k in ControllerKind)
        for c in controllers:
            try:
                names.append(ControllerKind(c).value)
            except ValueError:
                raise SettingsError(f"controllers: {c!r} is not one of {allowed}") from None
        if not names:
            raise SettingsError("controllers: needs at least one controller")
        if len(set(names)) != len(names):
            raise SettingsError(f"controllers: names must be distinct, got {names}")
        set_(self, "controllers", tuple(names))
        set_(self, "rho_j", _float_tuple("rho_j", self.rho_j, allow_empty=True))
        set_(self, "seed", _integer("seed", self.seed, 0))
        if self.steps is not None:
            set_(self, "steps", _integer("steps", self.steps, 1))
        if self.dither is not None:
            d = self.dither
            if isinstance(d, bool) or not isinstance(d, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(d) or d < 0:
                raise SettingsError(f"dither: expected a finite amplitude >= 0 or None (tuned), got {d!r}")
            set_(self, "dither", float(d))
        if self.dither_kind not in ("prbs", "gaussian"):
            raise SettingsError(f"dither_kind: {self.dither_kind!r} is not 'prbs' or 'gaussian'")
        if self.n_draws is not None:
            set_(self, "n_draws", _integer("n_draws", self.n_draws, 0))
        set_(self, "pilot_runs", _integer("pilot_runs", self.pilot_runs, 1))
        set_(self, "tune_iterations", _integer("tune_iterations", self.tune_iterations, 0))
        if self.tune_statistic not in _STATISTICS:
            raise SettingsError(f"tune_statistic: {self.tune_statistic!r} is not 'median' or 'mean'")

    # ------------------------------------------------------------------ derived
    def as_dict(self) -> dict[str, Any]:
        """The spec as plain JSON types (what ``campaign.json`` stores)."""
        return to_jsonable({f.name: getattr(self, f.name) for f in fields(self)})

    @property
    def rho_values(self) -> tuple[float | None, ...]:
        """rho_J values of the discriminating controller (None: the scenario's default)."""
        return self.rho_j if self.rho_j else (None,)

    @property
    def needs_tuning(self) -> bool:
        return "dithered" in self.controllers and self.dither is None

    def scenario_text(self) -> str | None:
        """The TOML text sent to the workers (None for a built-in scenario: they load it by name)."""
        if _builtin_text(self.scenario) is not None:
            return None
        return Path(self.scenario).read_text(encoding="utf-8")

    def scenario_hash(self) -> str:
        """SHA-256 of the scenario's TOML text (a changed file makes a resume refuse)."""
        text = _builtin_text(self.scenario)
        if text is None:
            text = Path(self.scenario).read_text(encoding="utf-8")
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    def groups(self) -> list[tuple[str, float | None]]:
        """(controller, rho_J setting) of every set of runs, in the canonical order."""
        out: list[tuple[str, float | None]] = []
        for c in self.controllers:
            if c == ControllerKind.DISCRIMINATING.value:
                out.extend((c, r) for r in self.rho_values)
            else:
                out.append((c, None))
        return out

    def run_list(self, dither_amplitudes: Mapping[float, float] | None = None) -> list[dict[str, Any]]:
        """The parameters of every run, in the canonical order (controller, rho_J, noise, run).

        ``dither_amplitudes`` maps each noise level to the dithered controller's amplitude
        (required when ``"dithered"`` is among the controllers).
        """
        text = self.scenario_text()
        out = []
        for controller, rho in self.groups():
            for noise in self.noise:
                amplitude = 0.0
                if controller == ControllerKind.DITHERED.value:
                    if dither_amplitudes is None or noise not in dither_amplitudes:
                        raise SettingsError(f"dither: no amplitude for the noise level {noise!r}")
                    amplitude = float(dither_amplitudes[noise])
                for i in range(self.runs):
                    out.append(self._params(controller, rho, noise, i, amplitude, text))
        return out

    def _params(self, controller: str, rho: float | None, noise: float, run: int, amplitude: float,
                text: str | None) -> dict[str, Any]:
        return {
            "key": run_key(controller, rho, noise, run),
            "scenario": self.scenario,
            "scenario_text": text,
            "controller": controller,
            "rho_j": rho,
            "noise": float(noise),
            "run": int(run),
            "seed": self.seed + int(run),
            "steps": self.steps,
            "dither_amplitude": float(amplitude),
            "dither_kind": self.dither_kind,
            "n_draws": self.n_draws,
        }


def run_key(controller: str, rho_j: float | None, noise: float, run: int) -> str:
    """The stable key of a run, e.g. ``discriminating/rho_j=default/noise=0.005/run=3``."""
    parts = [str(controller)]
    if controller == ControllerKind.DISCRIMINATING.value:
        parts.append("rho_j=" + ("default" if rho_j is None else repr(float(rho_j))))
    parts += [f"noise={float(noise)!r}", f"run={int(run)}"]
    return "/".join(parts)


# ------------------------------------------------------------------------------------------ one run
@functools.lru_cache(maxsize=8)
def _load(scenario: str, text: str | None):
    from .scenario import load_scenario, loads_scenario

    return load_scenario(scenario) if text is None else loads_scenario(text, origin=scenario)


def run_one(params: Mapping[str, Any]) -> dict[str, Any]:
    """Simulate one run and return its metrics with its parameters (executed on the workers).

    A pure function of ``params`` (one entry of :meth:`CampaignSpec.run_list`): it loads the
    scenario itself (by name, or from the TOML text in ``params["scenario_text"]``), runs
    :func:`afdmpc.simulation.simulate` with the run's seed for the noise and for the controller,
    and computes :func:`afdmpc.fdi.detection_metrics` with the scenario's warm-up.  The row has
    the columns :data:`RESULT_COLUMNS` plus ``worker`` and ``elapsed_s``.
    """
    from .fdi import detection_metrics
    from .simulation import simulate

    start = time.perf_counter()
    scenario = _load(params["scenario"], params.get("scenario_text"))
    steps = scenario.steps if params.get("steps") is None else int(params["steps"])
    if steps != scenario.steps:
        scenario = scenario.with_(steps=steps)
    changes: dict[str, Any] = {
        "kind": params["controller"],
        "seed": int(params["seed"]),
        "dither_amplitude": float(params.get("dither_amplitude", 0.0)),
        "dither_kind": params.get("dither_kind", "prbs"),
    }
    if params.get("rho_j") is not None:
        changes["rho_j"] = float(params["rho_j"])
    if params.get("n_draws") is not None:
        changes["n_draws"] = int(params["n_draws"])
    settings = scenario.controller.replace(**changes)
    traj = simulate(scenario, settings, steps=steps, noise_sigma=float(params["noise"]),
                    seed=int(params["seed"]))
    warmup = int(round(scenario.warmup / scenario.Ts))
    metrics = detection_metrics(traj, warmup=warmup).as_dict()
    rho = traj.meta.get("rho_j")
    is_disc = params["controller"] == ControllerKind.DISCRIMINATING.value
    row = {
        "key": params["key"],
        "controller": params["controller"],
        "rho_j": float(rho) if is_disc and rho is not None else math.nan,
        "noise": float(params["noise"]),
        "run": int(params["run"]),
        "seed": int(params["seed"]),
        "steps": int(steps),
        "dither_amplitude": float(params.get("dither_amplitude", 0.0)),
        **{k: metrics[k] for k in ("detection_delay", "isolation_accuracy", "false_alarm_rate",
                                   "missed_detection", "tracking_cost", "input_energy", "max_input_move",
                                   "n_samples", "switch_sample")},
        "fallback_steps": int(np.sum(np.asarray(traj.fallback, dtype=str) != "none")),
    }
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["elapsed_s"] = time.perf_counter() - start
    return row


# -------------------------------------------------------------------------------- results file
def _cell(value: Any) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "True" if value else "False"
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else str(v))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return str(value)


def _line(row: Mapping[str, Any], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_cell(row[c]) for c in columns])
    return buf.getvalue()


def _header(columns: Sequence[str]) -> str:
    return ",".join(columns) + "\n"


def read_results(path: str | os.PathLike, columns: Sequence[str] = RESULT_COLUMNS,
                 repair: bool = True) -> dict[str, str]:
    """The complete rows of a results file, as ``key -> line`` (in file order).

    A last line without its newline (a write cut by an interruption), a line with the wrong
    number of fields and a repeated key are dropped; with ``repair`` the file is then rewritten
    atomically with the rows kept, so that later appends start on a fresh line.  A missing file
    gives no rows.  A file whose header is not ``columns`` raises :class:`AfdmpcError`.
    """
    path = Path(path)
    if not path.exists():
        return {}
    text = path.read_bytes().decode("utf-8", errors="replace")
    header = _header(columns)
    if not text.startswith(header):
        if header.startswith(text):  # only part of the header was written
            if repair:
                atomic_write_text(path, header)
            return {}
        first = text.split("\n", 1)[0]
        raise AfdmpcError(f"{path.name}: unexpected header {first!r} (expected {header.strip()!r}); "
                          f"this folder holds results of another kind: use another out dir")
    body = text[len(header):]
    pieces = body.split("\n")
    complete, tail = pieces[:-1], pieces[-1]
    dropped = bool(tail)
    rows: dict[str, str] = {}
    for piece in complete:
        fields_ = next(csv.reader([piece]), [])
        if len(fields_) != len(columns) or not fields_[0] or fields_[0] in rows:
            dropped = True
            continue
        rows[fields_[0]] = piece + "\n"
    if dropped and repair:
        atomic_write_text(path, header + "".join(rows.values()))
    return rows


class _Appender:
    """Appends one line per row to a CSV file: write, flush, fsync (a row on disk is a row done)."""

    def __init__(self, path: Path, columns: Sequence[str]):
        self.path = path
        self.columns = tuple(columns)
        if not path.exists():
            atomic_write_text(path, _header(self.columns))
        self._fh = open(path, "a", encoding="utf-8", newline="")  # noqa: SIM115 - closed in close()

    def append(self, row: Mapping[str, Any]) -> str:
        line = _line(row, self.columns)
        self._fh.write(line)
        self._fh.flush()
        os.fsync(self._fh.fileno())
        return line

    def close(self) -> None:
        self._fh.close()


def _results_frame(lines: Iterable[str]):
    """A DataFrame with typed columns from result lines."""
    import pandas as pd

    text = _header(RESULT_COLUMNS) + "".join(lines)
    df = pd.read_csv(io.StringIO(text), dtype={c: str for c in _STRING_COLUMNS},
                     keep_default_na=False, na_values=["nan", "NaN", ""])
    for c in _BOOL_COLUMNS:
        df[c] = df[c].astype(str).map({"True": True, "False": False}).astype(bool)
    for c in _INTEGER_COLUMNS:
        df[c] = df[c].astype(np.int64)
    for c in RESULT_COLUMNS:
        if c not in _BOOL_COLUMNS + _INTEGER_COLUMNS + _STRING_COLUMNS:
            df[c] = df[c].astype(float)
    return df


# ---------------------------------------------------------------------------- statistics
def mean_interval(values: Iterable[float], level: float = 0.95) -> tuple[float, float, float, int]:
    r"""Mean and Student-t confidence interval of the mean, over the finite values.

    .. math:: \bar x \pm t_{(1+\text{level})/2,\; n-1}\, s / \sqrt{n},
       \qquad s^2 = \frac{1}{n-1} \sum_i (x_i - \bar x)^2

    Returns ``(mean, low, high, n)``; NaN bounds when ``n < 2``, all NaN when ``n = 0``.  NaN and
    infinite values (e.g. the delay of a missed detection) are left out.
    """
    from scipy import stats

    if not 0 < level < 1:
        raise SettingsError(f"level: must lie in (0, 1), got {level}")
    x = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=float).ravel()
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return math.nan, math.nan, math.nan, 0
    mean = float(x.mean())
    if n == 1:
        return mean, math.nan, math.nan, 1
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return mean, mean - half, mean + half, n


def _groups_of(df) -> list[tuple[str, float, float, Any]]:
    """(controller, rho_J, noise, sub-frame) in order of first appearance (NaN rho_J kept)."""
    out = []
    rho = df["rho_j"].to_numpy(dtype=float)
    noise = df["noise"].to_numpy(dtype=float)
    controller = df["controller"].astype(str).to_numpy()
    seen: list[tuple[str, float, float]] = []
    for c, r, s in zip(controller, rho, noise, strict=True):
        key = (c, r, s)
        if not any(k[0] == c and k[2] == s and (k[1] == r or (math.isnan(k[1]) and math.isnan(r)))
                   for k in seen):
            seen.append(key)
    for c, r, s in seen:
        same_rho = np.isnan(rho) if math.isnan(r) else (rho == r)
        out.append((c, r, s, df[(controller == c) & same_rho & (noise == s)]))
    return out


def summarize(results, level: float = 0.95):
    """Per controller, rho_J and noise level: runs, missed detections, mean and interval of each metric.

    ``results`` is a DataFrame (or a sequence of row dicts) with the columns ``controller``,
    ``rho_j`` (NaN where it does not apply), ``noise``, ``missed_detection``, ``dither_amplitude``
    and the :data:`METRICS`.  Returns a DataFrame with one row per group, in the order the groups
    first appear, and the columns ``controller, rho_j, noise, runs, missed_detections,
    dither_amplitude`` then ``<metric>_mean, <metric>_ci_low, <metric>_ci_high, <metric>_median``
    per metric (:func:`mean_interval`; the finite values only: the delay's are the detected runs).
    """
    import pandas as pd

    df = results if isinstance(results, pd.DataFrame) else pd.DataFrame(list(results))
    rows = []
    for c, r, s, sub in _groups_of(df):
        row: dict[str, Any] = {
            "controller": c, "rho_j": r, "noise": s, "runs": int(len(sub)),
            "missed_detections": int(np.asarray(sub["missed_detection"], dtype=bool).sum()),
            "dither_amplitude": float(np.asarray(sub["dither_amplitude"], dtype=float).max())
            if "dither_amplitude" in sub else math.nan,
        }
        for m in METRICS:
            values = sub[m].to_numpy(dtype=float)
            mean, low, high, _ = mean_interval(values, level)
            row[f"{m}_mean"], row[f"{m}_ci_low"], row[f"{m}_ci_high"] = mean, low, high
            finite = values[np.isfinite(values)]
            row[f"{m}_median"] = float(np.median(finite)) if finite.size else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


PAIRED_METRICS = ("isolation_accuracy", "detection_delay", "false_alarm_rate", "tracking_cost")


def paired_differences(results, baseline: str = "plain", metrics: Sequence[str] = PAIRED_METRICS,
                       level: float = 0.95):
    """Mean and interval of the per-run difference ``controller - baseline`` at each noise level.

    Runs are paired on ``(noise, run)``: the same noise sequence.  A difference is taken only where
    both values are finite (for the delay: runs detected by both).  Returns a DataFrame with
    ``controller, rho_j, baseline, noise, pairs`` and ``<metric>_diff_mean, _diff_ci_low,
    _diff_ci_high``; empty when the baseline has no runs.
    """
    import pandas as pd

    df = results if isinstance(results, pd.DataFrame) else pd.DataFrame(list(results))
    base = df[df["controller"].astype(str) == baseline]
    rows = []
    if base.empty:
        return pd.DataFrame(rows)
    for c, r, s, sub in _groups_of(df):
        if c == baseline:
            continue
        ref = base[base["noise"].to_numpy(dtype=float) == s]
        merged = sub.merge(ref, on="run", suffixes=("", "_base"))
        row: dict[str, Any] = {"controller": c, "rho_j": r, "baseline": baseline, "noise": s,
                               "pairs": int(len(merged))}
        for m in metrics:
            diff = merged[m].to_numpy(dtype=float) - merged[f"{m}_base"].to_numpy(dtype=float)
            mean, low, high, _ = mean_interval(diff, level)
            row[f"{m}_diff_mean"], row[f"{m}_diff_ci_low"], row[f"{m}_diff_ci_high"] = mean, low, high
        rows.append(row)
    return pd.DataFrame(rows)


def _all_paired(df):
    """Paired differences to the plain controller, and of the other controllers to the dithered one."""
    import pandas as pd

    to_plain = paired_differences(df, "plain")
    to_dithered = paired_differences(df[df["controller"].astype(str) != "plain"], "dithered")
    frames = [f for f in (to_plain, to_dithered) if len(f)]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


# ------------------------------------------------------------------------------ dither tuning
def tune_amplitudes(
    evaluate: Callable[[Mapping[float, float]], Mapping[float, float]],
    targets: Mapping[float, float],
    upper: float,
    iterations: int,
) -> dict[float, dict[str, Any]]:
    """Bisection on the amplitude, for every noise level at once (step 2-3 of the module docstring).

    Parameters
    ----------
    evaluate
        ``{level: amplitude} -> {level: mean tracking cost}`` (one batch of pilot runs per call,
        so the levels are tuned in parallel).
    targets
        ``{level: target cost}`` (the discriminating controller's pilot mean).
    upper
        The largest amplitude, ``u_max - u_min``.
    iterations
        Bisection steps after the two end points.

    Returns
    -------
    ``{level: {"amplitude", "target", "cost", "cost_at_zero", "cost_at_upper", "evaluations"}}``
    with ``cost`` the pilot mean at the chosen amplitude.
    """
    levels = list(targets)
    if not levels:
        return {}
    tried: dict[float, list[tuple[float, float]]] = {s: [] for s in levels}

    def run(amplitudes: Mapping[float, float]) -> dict[float, float]:
        costs = evaluate(dict(amplitudes))
        for s, a in amplitudes.items():
            tried[s].append((float(a), float(costs[s])))
        return {s: float(costs[s]) for s in amplitudes}

    at_zero = run({s: 0.0 for s in levels})
    at_upper = run({s: float(upper) for s in levels})
    low = {s: 0.0 for s in levels}
    high = {s: float(upper) for s in levels}
    bracketed = [s for s in levels if at_zero[s] < targets[s] < at_upper[s]]
    for _ in range(iterations if bracketed else 0):
        mids = {s: 0.5 * (low[s] + high[s]) for s in bracketed}
        costs = run(mids)
        for s in bracketed:
            if costs[s] < targets[s]:
                low[s] = mids[s]
            else:
                high[s] = mids[s]
    out = {}
    for s in levels:
        target = targets[s]
        if not target > at_zero[s]:
            amplitude, cost = 0.0, at_zero[s]
        elif not target < at_upper[s]:
            amplitude, cost = float(upper), at_upper[s]
        else:
            # the evaluated point closest to the target; ties to the smaller amplitude
            amplitude, cost = min(tried[s], key=lambda p: (abs(p[1] - target), p[0]))
        out[s] = {"amplitude": amplitude, "target": target, "cost": cost, "cost_at_zero": at_zero[s],
                  "cost_at_upper": at_upper[s], "evaluations": len(tried[s])}
    return out


# ------------------------------------------------------------------------------------- cluster
@contextlib.contextmanager
def _dask_client(workers: int | None, scheduler: str | None):
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        if workers is not None:
            raise SettingsError("workers: give either workers (a local cluster) or scheduler, not both")
        with Client(scheduler) as client:
            yield client
        return
    n = 2 if workers is None else _integer("workers", workers, 1)
    # No dashboard; the scheduler's bare HTTP server (health, metrics) on a free loopback port, so
    # that nothing listens beyond 127.0.0.1 and a second cluster on the machine does not clash.
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                      ) as cluster, Client(cluster) as client:
        yield client


def _progress(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", disable=not enabled, leave=False, file=sys.stderr)


@dataclass
class CampaignResult:
    """What :func:`run_campaign` did and wrote.

    Attributes
    ----------
    out_dir, spec
    results
        DataFrame of every finished run (columns :data:`RESULT_COLUMNS`), canonical order.
    summary, paired
        DataFrames of :func:`summarize` and :func:`paired_differences`.
    dither
        Per noise level, the dithered controller's amplitude and how it was chosen.
    planned, executed, skipped
        Runs in the run list, runs executed by this call (pilot runs that are campaign runs
        included), runs found already done.
    complete
        Every planned run is in the results.
    wall_time_s, workers, runs_per_second_per_worker
        This call's wall time (cluster start-up and tuning included), worker threads (0 when
        nothing was left to run and no cluster was started), and the throughput of its run phase:
        campaign runs finished there / its wall time / worker threads.
    timing
        This call's wall time per phase: ``startup_s``, ``tuning_s``, ``runs_s``.
    markdown
        The text of ``summary.md``.
    paths
        Files written, by name.
    plot_errors
        Plots that could not be drawn (name -> message).
    """

    out_dir: Path
    spec: CampaignSpec
    results: Any
    summary: Any
    paired: Any
    dither: dict[float, dict[str, Any]]
    planned: int
    executed: int
    skipped: int
    complete: bool
    wall_time_s: float
    workers: int
    runs_per_second_per_worker: float
    markdown: str
    timing: dict[str, float] = field(default_factory=dict)
    paths: dict[str, Path] = field(default_factory=dict)
    plot_errors: dict[str, str] = field(default_factory=dict)


def _spec_differences(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    names = sorted(set(old) | set(new))
    return [f"{n}: {old.get(n)!r} -> {new.get(n)!r}" for n in names if old.get(n) != new.get(n)]


def _check_out_dir(spec: CampaignSpec, out: Path) -> dict[str, Any]:
    """The campaign record of ``out`` (new or matching ``spec``); a different spec raises."""
    new_spec = json.loads(json.dumps(spec.as_dict()))
    record_path = out / SPEC_FILE
    if record_path.exists():
        try:
            record = json.loads(record_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise AfdmpcError(f"out_dir: {record_path} cannot be read ({exc}); use another out dir") from None
        differences = _spec_differences(record.get("spec", {}), new_spec)
        if record.get("scenario_sha256") != spec.scenario_hash():
            differences.append("the scenario file's contents")
        if differences:
            raise AfdmpcError(
                f"out_dir: {out} holds a campaign with another spec ({'; '.join(differences)}); "
                f"use another out dir (or remove this one) to run this spec")
        return record
    if (out / RESULTS_FILE).exists():
        raise AfdmpcError(f"out_dir: {out} holds a {RESULTS_FILE} but no {SPEC_FILE}; use another out dir")
    from . import __version__ as version

    return {"spec": new_spec, "scenario_sha256": spec.scenario_hash(), "afdmpc_version": version,
            "dither": None, "sessions": []}


def _dither_record(dither: Mapping[float, Mapping[str, Any]]) -> dict[str, Any]:
    return {repr(float(s)): dict(v) for s, v in dither.items()}


def _dither_from_record(record: Mapping[str, Any] | None) -> dict[float, dict[str, Any]] | None:
    if not record:
        return None
    return {float(k): dict(v) for k, v in record.items()}


def run_campaign(
    spec: CampaignSpec,
    out_dir: str | os.PathLike,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    *,
    max_runs: int | None = None,
) -> CampaignResult:
    """Run (or resume) a campaign on Dask and write its results, summary and plots to ``out_dir``.

    Parameters
    ----------
    spec
        What to run.
    out_dir
        Folder of ``campaign.json``, ``results.csv`` (one row per run, appended as runs finish),
        ``timings.csv``, ``results.parquet``, ``summary.csv``, ``summary.md`` and the plots.
        A folder holding a campaign of the same spec is resumed: only the missing runs are done.
    workers
        Size of the local cluster (``LocalCluster`` of single-threaded worker processes on
        127.0.0.1, no dashboard); default 2.
    scheduler
        Address of an existing Dask scheduler instead (its workers need afdmpc installed).
    progress
        A progress bar on stderr.
    max_runs
        Execute at most this many runs of the run list in this call (a campaign in parts; the
        pilot runs of the dither tuning are not counted).  None: all.

    Raises
    ------
    AfdmpcError
        ``out_dir`` holds a campaign of another spec.
    RuntimeError
        Some runs raised (the others are stored; running the same call again retries them).
    """
    import pandas as pd
    from dask.distributed import as_completed

    if not isinstance(spec, CampaignSpec):
        raise SettingsError(f"spec: expected a CampaignSpec, got {type(spec).__name__}")
    if max_runs is not None:
        max_runs = _integer("max_runs", max_runs, 0)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    record = _check_out_dir(spec, out)
    write_json(out / SPEC_FILE, record)
    results_path = out / RESULTS_FILE
    done = read_results(results_path)
    read_results(out / TIMINGS_FILE, TIMING_COLUMNS)  # repairs a cut line
    skipped_before = len(done)
    executed = 0
    failures: list[tuple[str, BaseException]] = []
    scenario = _load(spec.scenario, spec.scenario_text())
    t_start = time.perf_counter()
    timing = {"startup_s": 0.0, "tuning_s": 0.0, "runs_s": 0.0}
    simulations = 0  # every run_one call, pilots included
    n_workers = 0

    # the dither amplitudes: stored by an earlier call, given, unused, or to be tuned
    dither = _dither_from_record(record.get("dither"))
    if dither is not None and set(dither) != set(spec.noise):
        dither = None
    if dither is None and not spec.needs_tuning:
        dither = {s: {"amplitude": spec.dither if spec.dither is not None else 0.0,
                      "source": "given" if spec.dither is not None else "unused"} for s in spec.noise}
        record["dither"] = _dither_record(dither)
        write_json(out / SPEC_FILE, record)

    def pending() -> list[dict[str, Any]]:
        """The runs not done yet, run index first so that a partial campaign stays paired."""
        order = {p["key"]: j for j, p in enumerate(run_list)}
        todo = sorted((p for p in run_list if p["key"] not in done),
                      key=lambda p: (p["run"], spec.noise.index(p["noise"]), order[p["key"]]))
        return todo if max_runs is None else todo[:max_runs]

    run_list = spec.run_list({s: v["amplitude"] for s, v in dither.items()}) if dither is not None else []
    todo = pending() if dither is not None else None
    if todo == []:  # nothing to run: no cluster
        n_workers = 0
    else:
        results_file = _Appender(results_path, RESULT_COLUMNS)
        timings_file = _Appender(out / TIMINGS_FILE, TIMING_COLUMNS)
        try:
            with _dask_client(workers, scheduler) as client:
                n_workers = int(sum(client.nthreads().values()))
                timing["startup_s"] = time.perf_counter() - t_start

                def store(row: dict[str, Any]) -> None:
                    nonlocal executed
                    done[row["key"]] = results_file.append(row)
                    timings_file.append(row)
                    executed += 1

                def gather(params_list: list[dict[str, Any]], bar) -> list[dict[str, Any]]:
                    """Run pilot runs; those that are campaign runs are stored (or taken if stored)."""
                    nonlocal simulations
                    rows: list[dict[str, Any] | None] = [None] * len(params_list)
                    waiting = []
                    for j, p in enumerate(params_list):
                        if p.get("campaign_run") and p["key"] in done:
                            rows[j] = _results_frame([done[p["key"]]]).iloc[0].to_dict()
                        else:
                            waiting.append(j)
                    bar.update(len(params_list) - len(waiting))
                    futures = {client.submit(run_one, params_list[j], pure=False): j for j in waiting}
                    for fut in as_completed(futures):
                        row = fut.result()
                        j = futures[fut]
                        simulations += 1
                        if params_list[j].get("campaign_run"):
                            store(row)
                        rows[j] = row
                        bar.update(1)
                    return rows  # type: ignore[return-value]

                if dither is None:
                    t_tune = time.perf_counter()
                    pilots = spec.pilot_runs * len(spec.noise) * (3 + spec.tune_iterations)
                    with _progress(pilots, "tuning the dither", progress) as bar:
                        dither = _tune(spec, scenario, lambda params: gather(params, bar))
                    record["dither"] = _dither_record(dither)
                    write_json(out / SPEC_FILE, record)
                    run_list = spec.run_list({s: v["amplitude"] for s, v in dither.items()})
                    todo = pending()
                    timing["tuning_s"] = time.perf_counter() - t_tune

                t_runs = time.perf_counter()
                runs_before = executed
                futures = {client.submit(run_one, p, pure=False): p["key"] for p in todo}
                with _progress(len(futures), f"campaign {scenario.name}", progress) as bar:
                    for fut in as_completed(futures):
                        simulations += 1
                        if fut.status == "error":
                            failures.append((futures[fut], fut.exception()))
                        else:
                            store(fut.result())
                        bar.update(1)
                timing["runs_s"] = time.perf_counter() - t_runs
                runs_in_phase = executed - runs_before
        finally:
            results_file.close()
            timings_file.close()
    wall = time.perf_counter() - t_start

    # the canonical order, the record, the summary
    known = [done[p["key"]] for p in run_list if p["key"] in done]
    atomic_write_text(results_path, _header(RESULT_COLUMNS) + "".join(known))
    rate = math.nan
    if todo and n_workers and timing["runs_s"] > 0 and runs_in_phase:
        rate = runs_in_phase / timing["runs_s"] / n_workers
    session = {"executed": executed, "skipped": skipped_before, "simulations": simulations,
               "wall_time_s": wall, **timing, "workers": n_workers,
               "runs_per_second_per_worker": rate, "scheduler": scheduler or "local",
               "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    record.setdefault("sessions", []).append(session)
    record["planned_runs"] = len(run_list)
    record["complete"] = len(known) == len(run_list)
    write_json(out / SPEC_FILE, record)
    if failures:
        key, exc = failures[0]
        raise RuntimeError(f"{len(failures)} of {len(todo)} runs raised (first: {key}: {exc!r}); the "
                           f"finished runs are in {results_path}: the same call again retries the others"
                           ) from exc

    df = _results_frame(known)
    summary = summarize(df) if len(df) else pd.DataFrame()
    paired = _all_paired(df) if len(df) else pd.DataFrame()
    paths = {"campaign": out / SPEC_FILE, "results": results_path, "timings": out / TIMINGS_FILE}
    if len(df):
        buf = io.BytesIO()
        try:
            df.to_parquet(buf, index=False)
            paths["parquet"] = atomic_write_bytes(out / "results.parquet", buf.getvalue())
        except ImportError:  # pragma: no cover - pyarrow is a dependency; Parquet is optional
            pass
    paths["summary_csv"] = _write_frame(out / "summary.csv", summary)
    paths["paired_csv"] = _write_frame(out / "paired.csv", paired)
    markdown = summary_markdown(spec, scenario, summary, paired, dither, record["sessions"],
                                planned=len(run_list), finished=len(known),
                                timings=_timings_frame(out / TIMINGS_FILE, df))
    paths["summary_md"] = atomic_write_text(out / "summary.md", markdown)
    plot_errors = _plots(df, out, paths) if len(df) else {}
    return CampaignResult(
        out_dir=out, spec=spec, results=df, summary=summary, paired=paired, dither=dither,
        planned=len(run_list), executed=executed, skipped=skipped_before, complete=record["complete"],
        wall_time_s=wall, workers=n_workers, runs_per_second_per_worker=rate, markdown=markdown,
        timing=timing, paths=paths, plot_errors=plot_errors,
    )


def _tune(spec: CampaignSpec, scenario, gather) -> dict[float, dict[str, Any]]:
    """Dither amplitudes per noise level (module docstring, "Dither tuning")."""
    text = spec.scenario_text()
    rho = spec.rho_values[0]
    pilots = range(spec.pilot_runs)
    disc_params = []
    for s in spec.noise:
        for i in pilots:
            p = spec._params(ControllerKind.DISCRIMINATING.value, rho, s, i, 0.0, text)
            p["campaign_run"] = "discriminating" in spec.controllers and i < spec.runs
            disc_params.append(p)
    disc_rows = gather(disc_params)
    statistic = _STATISTICS[spec.tune_statistic]
    targets = {s: float(statistic([r["tracking_cost"] for r in disc_rows if r["noise"] == s]))
               for s in spec.noise}

    def evaluate(amplitudes: Mapping[float, float]) -> dict[float, float]:
        params = [spec._params(ControllerKind.DITHERED.value, None, s, i, a, text)
                  for s, a in amplitudes.items() for i in pilots]
        rows = gather(params)
        return {s: float(statistic([r["tracking_cost"] for r in rows if r["noise"] == s]))
                for s in amplitudes}

    settings = scenario.controller
    tuned = tune_amplitudes(evaluate, targets, settings.u_max - settings.u_min, spec.tune_iterations)
    for v in tuned.values():
        v["source"] = "tuned"
        v["pilot_runs"] = spec.pilot_runs
        v["statistic"] = spec.tune_statistic
        v["rho_j"] = "default" if rho is None else rho
    return tuned


def _timings_frame(path: Path, results):
    """timings.csv joined with the controller of each run (None when unreadable)."""
    import pandas as pd

    try:
        timings = pd.read_csv(path)
    except (OSError, ValueError):
        return None
    if timings.empty or results is None or not len(results):
        return None
    return timings.merge(results[["key", "controller"]], on="key", how="inner")


def _write_frame(path: Path, df) -> Path:
    buf = io.StringIO()
    df.to_csv(buf, index=False, float_format="%.17g", lineterminator="\n")
    return atomic_write_text(path, buf.getvalue())


def _plots(df, out: Path, paths: dict[str, Path]) -> dict[str, str]:
    """The four campaign plots; a plot that fails is reported, never loses the results."""
    errors: dict[str, str] = {}
    try:
        from . import plotting
    except ImportError as exc:  # pragma: no cover - matplotlib is a dependency
        return {"all": repr(exc)}
    for name in ("accuracy_vs_noise", "delay_vs_noise", "tradeoff", "delay_distribution"):
        func = getattr(plotting, f"plot_{name}", None)
        if func is None:
            errors[name] = f"afdmpc.plotting has no plot_{name}"
            continue
        try:
            func(df, out / f"{name}.png")
            paths[name] = out / f"{name}.png"
        except Exception as exc:  # noqa: BLE001 - a plot never hides the campaign's results
            errors[name] = repr(exc)
    return errors


# ---------------------------------------------------------------------------------- markdown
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
    return controller if not math.isfinite(rho) else f"{controller} (rho_J={rho:.4g})"


def summary_table(summary, metrics: Sequence[str] = METRICS) -> str:
    """The summary as a Markdown table: mean [95% interval] per metric."""
    if summary is None or len(summary) == 0:
        return "(no runs)"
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
                     timings=None) -> str:
    """The text of ``summary.md``."""
    lines = [f"# Campaign: {scenario.name}", ""]
    lines.append(f"- runs per controller and noise level: {spec.runs} (seeds {spec.seed} .. "
                 f"{spec.seed + spec.runs - 1}, the same noise for every controller: paired)")
    lines.append(f"- finished runs: {finished} of {planned}"
                 + ("" if finished == planned else " (INCOMPLETE)"))
    lines.append(f"- steps per run: {spec.steps if spec.steps is not None else scenario.steps}; "
                 f"warm-up left out of the metrics: {scenario.warmup:g} s; Ts = {scenario.Ts:g} s")
    lines.append(f"- n_draws: {spec.n_draws if spec.n_draws is not None else scenario.controller.n_draws}")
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


# ---------------------------------------------------------------------------------- reproduce
def reproduce_campaign(out_dir: str | os.PathLike, runs: int | None = None, progress: bool = True) -> dict:
    """The small campaign of ``afdmpc reproduce``: ``pitch-fault`` under noise, three controllers.

    Noise levels :data:`REPRODUCE_NOISE`, controllers plain, dithered (amplitude tuned) and
    discriminating at rho_J = gamma_bar_1^2, a quarter and four times that, ``runs`` per noise
    level (default :data:`REPRODUCE_RUNS`), seed 0, on a local cluster of 2 workers.  Returns
    ``{"rows": ..., "paired": ..., "markdown": the summary table, "dither": amplitudes,
    "throughput": ..., "out_dir": ...}``.
    """
    from .discrimination import Discriminator
    from .scenario import load_scenario

    # the trade-off curve over rho_J: the paper's gamma_bar_1^2 first (the dither is tuned to it),
    # then a quarter and four times that
    sc = load_scenario("pitch-fault")
    s = sc.controller
    paper = float(Discriminator(sc.bank.models, s.window, s.horizon, s.rho_x).default_rho_j)
    spec = CampaignSpec(scenario="pitch-fault", runs=REPRODUCE_RUNS if runs is None else runs,
                        noise=REPRODUCE_NOISE, controllers=REPRODUCE_CONTROLLERS, seed=0,
                        rho_j=(paper, paper / 4.0, paper * 4.0))
    result = run_campaign(spec, out_dir, progress=progress)
    return {
        "out_dir": str(result.out_dir),
        "runs": spec.runs,
        "noise": list(spec.noise),
        "rows": to_jsonable(result.summary.to_dict(orient="records")),
        "paired": to_jsonable(result.paired.to_dict(orient="records")),
        "dither": {repr(s): to_jsonable(v) for s, v in result.dither.items()},
        "throughput": {"wall_time_s": result.wall_time_s, "workers": result.workers,
                       "runs_per_second_per_worker": result.runs_per_second_per_worker,
                       "executed": result.executed},
        "markdown": summary_table(result.summary) + "\n\nPaired differences (same noise per run):\n\n"
        + paired_table(result.paired),
    }
