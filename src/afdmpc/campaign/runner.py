"""Running a campaign: the run list through an executor into the store, then the summary and plots."""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import AfdmpcError, SettingsError
from ..io import atomic_write_bytes, atomic_write_text, to_jsonable, write_json
from .columns import RESULT_COLUMNS, TIMING_COLUMNS, cell
from .executors import Executor, SerialExecutor, dask_executor
from .report import paired_table, summary_markdown, summary_table
from .run import run_one
from .spec import REPRODUCE_CONTROLLERS, REPRODUCE_NOISE, REPRODUCE_RUNS, CampaignSpec, RunParams, integer
from .stats import all_paired, detection_summary, summarize, switch_summary
from .store import (
    RESULTS_FILE,
    SPEC_FILE,
    TIMINGS_FILE,
    Appender,
    check_out_dir,
    folder_lock,
    header,
    parse_results,
    read_results,
    read_timings,
    results_frame,
)
from .tuning import tune_dither

__all__ = ["CampaignResult", "RunsFailedError", "run_campaign", "reproduce_campaign", "report_campaign",
           "combine_campaigns"]


class RunsFailedError(AfdmpcError, RuntimeError):
    """Some runs of a campaign raised; the others are stored, and the same call again retries these."""

PLOTS = ("tradeoff", "tradeoff_false_alarms", "accuracy_vs_noise", "delay_vs_noise", "delay_distribution")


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
    detection, switches
        DataFrames of :func:`~afdmpc.campaign.stats.detection_summary` (per cell) and
        :func:`~afdmpc.campaign.stats.switch_summary` (per cell and switch).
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
    detection: Any = None
    switches: Any = None
    plot_errors: dict[str, str] = field(default_factory=dict)


def _progress(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", disable=not enabled, leave=False, file=sys.stderr)


def _dither_record(dither: Mapping[float, Mapping[str, Any]]) -> dict[str, Any]:
    return {repr(float(s)): dict(v) for s, v in dither.items()}


def _dither_from_record(record: Mapping[str, Any] | None) -> dict[float, dict[str, Any]] | None:
    if not record:
        return None
    return {float(k): dict(v) for k, v in record.items()}


class _Session:
    """One call of :func:`run_campaign` on one folder: the known rows, the counts, the files it appends to."""

    def __init__(self, spec: CampaignSpec, out: Path, max_runs: int | None, progress: bool) -> None:
        self.spec = spec
        self.out = out
        self.max_runs = max_runs
        self.progress = progress
        self.record = check_out_dir(spec, out)
        write_json(out / SPEC_FILE, self.record)
        self.results_path = out / RESULTS_FILE
        self.done = read_results(self.results_path)
        parse_results(self.done.values(), self.results_path)  # a bad value: refused before anything runs
        read_timings(out)  # repairs a cut line
        self.skipped = len(self.done)
        self.executed = 0  # campaign runs stored by this call
        self.simulations = 0  # every run_one call, pilots included
        self.failures: list[tuple[str, BaseException]] = []
        self.timing = {"startup_s": 0.0, "tuning_s": 0.0, "runs_s": 0.0}
        self.runs_in_phase = 0
        self.workers = 0
        self.dither = self._known_dither()
        self.run_list: list[RunParams] = self._run_list() if self.dither is not None else []
        self._results: Appender | None = None
        self._timings: Appender | None = None

    # ------------------------------------------------------------------ plan
    def _known_dither(self) -> dict[float, dict[str, Any]] | None:
        """The dither amplitudes stored by an earlier call, given, unused, or None: to be tuned."""
        spec = self.spec
        dither = _dither_from_record(self.record.get("dither"))
        if dither is not None and set(dither) != set(spec.noise):
            dither = None
        if dither is None and not spec.needs_tuning:
            dither = {s: {"amplitude": spec.dither if spec.dither is not None else 0.0,
                          "source": "given" if spec.dither is not None else "unused"} for s in spec.noise}
            self.record["dither"] = _dither_record(dither)
            write_json(self.out / SPEC_FILE, self.record)
        return dither

    def _run_list(self) -> list[RunParams]:
        assert self.dither is not None
        return self.spec.run_list({s: v["amplitude"] for s, v in self.dither.items()})

    def pending(self) -> list[RunParams]:
        """The runs not done yet, run index first so that a partial campaign stays paired."""
        order = {p.key: j for j, p in enumerate(self.run_list)}
        noise = self.spec.noise
        todo = sorted((p for p in self.run_list if p.key not in self.done),
                      key=lambda p: (p.run, noise.index(p.noise), order[p.key]))
        return todo if self.max_runs is None else todo[:self.max_runs]

    @property
    def nothing_to_run(self) -> bool:
        return self.dither is not None and not self.pending()

    # ------------------------------------------------------------------ execution
    @contextlib.contextmanager
    def appending(self) -> Iterator[None]:
        self._results = Appender(self.results_path, RESULT_COLUMNS)
        self._timings = Appender(self.out / TIMINGS_FILE, TIMING_COLUMNS)
        try:
            yield
        finally:
            self._results.close()
            self._timings.close()

    def store(self, row: Mapping[str, Any]) -> None:
        assert self._results is not None and self._timings is not None
        self.done[row["key"]] = self._results.append(row)
        self._timings.append(row)
        self.executed += 1

    def gather(self, executor: Executor, params: Sequence[RunParams], bar) -> list[Mapping[str, Any]]:
        """Run pilot runs; those that are campaign runs are stored (or taken when stored already)."""
        rows: list[Mapping[str, Any] | None] = [None] * len(params)
        waiting = []
        for j, p in enumerate(params):
            if p.campaign_run and p.key in self.done:
                rows[j] = parse_results([self.done[p.key]], self.results_path)[0]
            else:
                waiting.append(j)
        bar.update(len(params) - len(waiting))
        for index, row, error in executor.map_unordered(run_one, [params[j] for j in waiting]):
            j = waiting[index]
            if error is not None:
                raise error
            assert row is not None
            self.simulations += 1
            if params[j].campaign_run:
                self.store(row)
            rows[j] = row
            bar.update(1)
        return [r for r in rows if r is not None]

    def tune(self, executor: Executor) -> None:
        spec = self.spec
        t0 = time.perf_counter()
        pilots = spec.pilot_runs * len(spec.noise) * (3 + spec.tune_iterations)
        with _progress(pilots, "tuning the dither", self.progress) as bar:
            self.dither = tune_dither(spec, spec.load_scenario(), lambda ps: self.gather(executor, ps, bar))
        self.record["dither"] = _dither_record(self.dither)
        write_json(self.out / SPEC_FILE, self.record)
        self.run_list = self._run_list()
        self.timing["tuning_s"] = time.perf_counter() - t0

    def run(self, executor: Executor, name: str) -> list[RunParams]:
        todo = self.pending()
        t0 = time.perf_counter()
        before = self.executed
        with _progress(len(todo), f"campaign {name}", self.progress) as bar:
            for index, row, error in executor.map_unordered(run_one, todo):
                self.simulations += 1
                if error is not None:
                    self.failures.append((todo[index].key, error))
                else:
                    assert row is not None
                    self.store(row)
                bar.update(1)
        self.timing["runs_s"] = time.perf_counter() - t0
        self.runs_in_phase = self.executed - before
        return todo


def run_campaign(
    spec: CampaignSpec,
    out_dir: str | os.PathLike,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    *,
    max_runs: int | None = None,
    executor: Executor | None = None,
) -> CampaignResult:
    """Run (or resume) a campaign and write its results, summary and plots to ``out_dir``.

    Parameters
    ----------
    spec
        What to run.
    out_dir
        Folder of ``campaign.json``, ``results.csv`` (one row per run, appended as runs finish),
        ``timings.csv``, ``results.parquet``, ``summary.csv``, ``summary.md`` and the plots.
        A folder holding a campaign of the same spec is resumed: only the missing runs are done.
        While the call runs, it holds the folder's lock ``campaign.lock``; a second campaign on
        the same folder is refused.
    workers
        Size of the local Dask cluster (single-threaded worker processes on 127.0.0.1, no
        dashboard); default 2.  ``0``: run in this process, without Dask.
    scheduler
        Address ``tcp://host:port`` of a running Dask scheduler instead (its workers need afdmpc
        installed); reached within a few seconds or refused with a clear error.
    progress
        A progress bar on stderr.
    max_runs
        Execute at most this many runs of the run list in this call (a campaign in parts; the
        pilot runs of the dither tuning are not counted).  None: all.
    executor
        Run on this :class:`~afdmpc.campaign.executors.Executor` instead (``workers`` and
        ``scheduler`` then unused; the caller owns it).

    Raises
    ------
    AfdmpcError
        ``out_dir`` holds a campaign of another spec, is in use by another campaign, or its
        ``results.csv`` holds a value that does not parse; the scheduler cannot be reached.
    MissingExtraError
        The ``campaign`` extra (pandas, tqdm; dask for a cluster) is not installed.
    RunsFailedError
        (an AfdmpcError and a RuntimeError) Some runs raised (the others are stored; running the
        same call again retries them).
    """
    from ..extras import require

    if not isinstance(spec, CampaignSpec):
        raise SettingsError(f"expected a CampaignSpec, got {type(spec).__name__}", field="spec")
    if max_runs is not None:
        max_runs = integer("max_runs", max_runs, 0)
    if workers is not None:
        workers = integer("workers", workers, 0)
    require("campaign", "a campaign", "pandas", "tqdm")
    if isinstance(out_dir, str) and not out_dir.strip():
        raise SettingsError("expected a folder, got an empty path", field="out_dir")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise AfdmpcError(f"{out} exists and is not a folder", field="out_dir")
    out.mkdir(parents=True, exist_ok=True)
    with folder_lock(out):
        return _run_locked(spec, out, workers, scheduler, progress, max_runs, executor)


def _executor(workers: int | None, scheduler: str | None, given: Executor | None):
    if given is not None:
        return contextlib.nullcontext(given)
    if workers == 0 and scheduler is None:
        return contextlib.nullcontext(SerialExecutor())
    return dask_executor(workers, scheduler)


def _run_locked(spec: CampaignSpec, out: Path, workers: int | None, scheduler: str | None, progress: bool,
                max_runs: int | None, given: Executor | None) -> CampaignResult:

    t_start = time.perf_counter()
    session = _Session(spec, out, max_runs, progress)
    scenario = spec.load_scenario()
    todo: list[RunParams] = []
    if not session.nothing_to_run:  # else: no cluster
        with session.appending(), _executor(workers, scheduler, given) as executor:
            session.workers = int(executor.workers)
            session.timing["startup_s"] = time.perf_counter() - t_start
            if session.dither is None:
                session.tune(executor)
            todo = session.run(executor, scenario.name)
    wall = time.perf_counter() - t_start

    # the canonical order, the record, the summary
    run_list = session.run_list
    known = [session.done[p.key] for p in run_list if p.key in session.done]
    results_path = session.results_path
    atomic_write_text(results_path, header(RESULT_COLUMNS) + "".join(known))
    timing = session.timing
    rate = math.nan
    if todo and session.workers and timing["runs_s"] > 0 and session.runs_in_phase:
        rate = session.runs_in_phase / timing["runs_s"] / session.workers
    record = session.record
    call = {"executed": session.executed, "skipped": session.skipped, "simulations": session.simulations,
            "wall_time_s": wall, **timing, "workers": session.workers,
            "runs_per_second_per_worker": rate,
            "scheduler": scheduler or ("local" if given is None and workers != 0 else "in-process"),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    record.setdefault("sessions", []).append(call)
    record["planned_runs"] = len(run_list)
    record["complete"] = len(known) == len(run_list)
    write_json(out / SPEC_FILE, record)
    if session.failures:
        key, exc = session.failures[0]
        raise RunsFailedError(f"{len(session.failures)} of {len(todo)} runs raised (first: {key}: {exc!r}); the "
                              f"finished runs are in {results_path}: the same call again retries the others",
                              field="runs") from exc

    dither = session.dither or {}
    df = results_frame(known, results_path)
    paths = {"campaign": out / SPEC_FILE, "results": results_path, "timings": out / TIMINGS_FILE}
    report = _write_report(spec, scenario, df, out, paths, dither, record["sessions"], len(run_list), len(known))
    return CampaignResult(
        out_dir=out, spec=spec, results=df, summary=report["summary"], paired=report["paired"], dither=dither,
        planned=len(run_list), executed=session.executed, skipped=session.skipped, complete=record["complete"],
        wall_time_s=wall, workers=session.workers, runs_per_second_per_worker=rate, markdown=report["markdown"],
        timing=timing, paths=paths, plot_errors=report["plot_errors"], detection=report["detection"],
        switches=report["switches"],
    )


def _write_report(spec: CampaignSpec, scenario, df, out: Path, paths: dict[str, Path],
                  dither: Mapping[float, Mapping[str, Any]], sessions: Sequence[Mapping[str, Any]], planned: int,
                  finished: int) -> dict[str, Any]:
    """Summaries, plots and ``summary.md`` of the results ``df`` (written to ``out``)."""
    import pandas as pd

    mtbf = spec.diagnosis_settings(scenario).false_alarm_mtbf
    summary = summarize(df) if len(df) else pd.DataFrame()
    paired = all_paired(df) if len(df) else pd.DataFrame()
    detection = detection_summary(df, false_alarm_mtbf=mtbf) if len(df) else pd.DataFrame()
    switches = switch_summary(df) if len(df) else pd.DataFrame()
    if len(df):
        buf = io.BytesIO()
        try:
            df.to_parquet(buf, index=False)
            paths["parquet"] = atomic_write_bytes(out / "results.parquet", buf.getvalue())
        except ImportError:  # pyarrow missing: Parquet is optional
            pass
    paths["summary_csv"] = _write_frame(out / "summary.csv", summary)
    paths["paired_csv"] = _write_frame(out / "paired.csv", paired)
    paths["detection_csv"] = _write_frame(out / "detection.csv", detection)
    paths["switches_csv"] = _write_frame(out / "switches.csv", switches)
    plot_errors = _plots(df, out, paths, mtbf) if len(df) else {}
    drawn = [name for name in PLOTS if name in paths]
    markdown = summary_markdown(spec, scenario, summary, paired, dither, sessions, planned=planned,
                                finished=finished, timings=_timings_frame(out, df), detection=detection,
                                switches=switches, figures=drawn)
    paths["summary_md"] = atomic_write_text(out / "summary.md", markdown)
    return {"summary": summary, "paired": paired, "detection": detection, "switches": switches,
            "markdown": markdown, "plot_errors": plot_errors}


def report_campaign(out_dir: str | os.PathLike) -> CampaignResult:
    """Rewrite the summaries, plots and ``summary.md`` of a campaign folder from its ``results.csv``.

    Runs nothing and does not check that the spec or the scenario file are unchanged (unlike a
    resume with :func:`run_campaign`): use it to redraw the report of a finished campaign, for
    instance after an upgrade of afdmpc.  The spec is read from ``campaign.json`` (fields this
    version does not know are ignored).
    """

    from ..extras import require

    require("campaign", "a campaign report", "pandas")
    out = Path(out_dir)
    record, spec = _read_record(out)
    df = _read_any_results(out / RESULTS_FILE)
    dither = _dither_from_record(record.get("dither")) or {}
    paths = {"campaign": out / SPEC_FILE, "results": out / RESULTS_FILE, "timings": out / TIMINGS_FILE}
    planned = int(record.get("planned_runs", len(df)))
    report = _write_report(spec, spec.load_scenario(), df, out, paths, dither, record.get("sessions", []),
                           planned, len(df))
    return CampaignResult(
        out_dir=out, spec=spec, results=df, summary=report["summary"], paired=report["paired"], dither=dither,
        planned=planned, executed=0, skipped=len(df), complete=len(df) == planned, wall_time_s=0.0, workers=0,
        runs_per_second_per_worker=math.nan, markdown=report["markdown"], paths=paths,
        plot_errors=report["plot_errors"], detection=report["detection"], switches=report["switches"],
    )


def _read_record(out: Path) -> tuple[dict[str, Any], CampaignSpec]:
    """The record of a campaign folder and its spec (fields this version does not know are ignored)."""
    import json
    from dataclasses import fields as dataclass_fields

    try:
        record = json.loads((out / SPEC_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise AfdmpcError(f"{out / SPEC_FILE} cannot be read ({exc})", field="out_dir") from None
    known_fields = {f.name for f in dataclass_fields(CampaignSpec)}
    raw = {k: v for k, v in record.get("spec", {}).items() if k in known_fields}
    try:
        return record, CampaignSpec(**raw)
    except AfdmpcError as exc:
        raise exc.under(str(out / SPEC_FILE)) from None


def combine_campaigns(out_dirs: Sequence[str | os.PathLike], into: str | os.PathLike) -> CampaignResult:
    """One report over several campaign folders of the same scenario and seeds (a campaign in parts).

    Run ``i`` of every folder used the seed ``seed + i``, so when the folders share the scenario,
    the seed, the steps, the diagnosis settings and ``fault_free``, their runs are paired across
    folders (the same noise draws): for instance the plain and dithered controllers in one folder
    and ``rho_j="auto"`` in another, run later.  The results are put together (a key found in
    two folders is taken from the first) and ``into`` receives ``results.csv``, the summaries,
    the plots and ``summary.md``, as :func:`report_campaign` writes them, and a ``campaign.json``
    naming the folders.

    Raises
    ------
    AfdmpcError
        The folders differ in one of the fields above (the error names it), or one cannot be read.
    """
    from ..extras import require

    require("campaign", "a campaign report", "pandas")
    import pandas as pd

    folders = [Path(p) for p in out_dirs]
    if not folders:
        raise SettingsError("needs at least one campaign folder", field="out_dirs")
    records = [_read_record(f) for f in folders]
    first = records[0][1]
    for folder, (_, spec) in zip(folders[1:], records[1:], strict=True):
        for name in ("scenario", "seed", "steps", "diagnosis", "fault_free", "n_draws", "dither_kind"):
            if getattr(spec, name) != getattr(first, name):
                raise AfdmpcError(f"{folder} has {name} = {getattr(spec, name)!r}, {folders[0]} has "
                                  f"{getattr(first, name)!r}: their runs are not paired", field=name)
        if spec.scenario_hash() != first.scenario_hash():
            raise AfdmpcError(f"{folder} ran another version of the scenario file", field="scenario")
    frames = [_read_any_results(f / RESULTS_FILE) for f in folders]
    df = pd.concat([f for f in frames if len(f)], ignore_index=True) if any(len(f) for f in frames) \
        else pd.DataFrame(columns=list(RESULT_COLUMNS))
    df = df.drop_duplicates(subset="key", keep="first").reset_index(drop=True)

    def union(values):
        out: list[Any] = []
        for v in values:
            if v not in out:
                out.append(v)
        return tuple(out)

    specs = [spec for _, spec in records]
    merged = CampaignSpec(
        scenario=first.scenario, runs=max(s.runs for s in specs), noise=union(n for s in specs for n in s.noise),
        controllers=union(c for s in specs for c in s.controllers), rho_j=union(r for s in specs for r in s.rho_j),
        seed=first.seed, steps=first.steps, dither_kind=first.dither_kind, n_draws=first.n_draws,
        diagnosis=first.diagnosis, fault_free=first.fault_free,
        dither_amplitudes=union(a for s in specs for a in s.dither_amplitudes),
        budgets=union(b for s in specs for b in s.budgets), floors=union(f for s in specs for f in s.floors))
    dither: dict[float, dict[str, Any]] = {}
    for record, spec in records:
        if "dithered" in spec.controllers:
            for level, value in (_dither_from_record(record.get("dither")) or {}).items():
                dither.setdefault(level, value)
    out = Path(into)
    out.mkdir(parents=True, exist_ok=True)
    sessions = [s for record, _ in records for s in record.get("sessions", [])]
    planned = sum(int(record.get("planned_runs", 0)) for record, _ in records)
    write_json(out / SPEC_FILE, {"spec": merged.as_dict(), "scenario_sha256": first.scenario_hash(),
                                 "combined_from": [str(f) for f in folders], "dither": _dither_record(dither),
                                 "sessions": sessions, "planned_runs": planned,
                                 "complete": len(df) == planned})
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(list(df.columns))
    for row in df.itertuples(index=False):
        writer.writerow([cell(v) for v in row])
    atomic_write_text(out / RESULTS_FILE, buf.getvalue())
    paths = {"campaign": out / SPEC_FILE, "results": out / RESULTS_FILE}
    report = _write_report(merged, merged.load_scenario(), df, out, paths, dither, sessions, planned, len(df))
    return CampaignResult(
        out_dir=out, spec=merged, results=df, summary=report["summary"], paired=report["paired"], dither=dither,
        planned=planned, executed=0, skipped=len(df), complete=len(df) == planned, wall_time_s=0.0, workers=0,
        runs_per_second_per_worker=math.nan, markdown=report["markdown"], paths=paths,
        plot_errors=report["plot_errors"], detection=report["detection"], switches=report["switches"],
    )


def _read_any_results(path: Path):
    """The results of a folder as a typed DataFrame, whatever the version that wrote them: the
    columns of the file's own header, typed as :data:`~afdmpc.campaign.columns.COLUMN_KINDS` says
    (unknown columns as text); incomplete lines are left out."""

    import pandas as pd

    from .columns import COLUMN_KINDS, parse_cell

    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise AfdmpcError(f"{path} cannot be read ({exc})", field="out_dir") from None
    lines = text.split("\n")
    complete = lines[:-1] if lines and lines[-1] != "" else lines[:-1] if lines else []
    reader = list(csv.reader(complete))
    if not reader:
        return pd.DataFrame()
    head, body = reader[0], [r for r in reader[1:] if len(r) == len(reader[0])]
    rows = []
    for j, cells in enumerate(body):
        row = {}
        for column, value in zip(head, cells, strict=True):
            try:
                row[column] = parse_cell(value, COLUMN_KINDS.get(column, "text"))
            except ValueError as exc:
                raise AfdmpcError(f"line {j + 2}, column {column}: {exc}", field=path.name) from None
        rows.append(row)
    return pd.DataFrame(rows, columns=head)


def _timings_frame(out: Path, results):
    """timings.csv joined with the controller of each run (None when unreadable)."""
    import pandas as pd

    try:
        timings = pd.read_csv(out / TIMINGS_FILE)
    except (OSError, ValueError):
        return None
    if timings.empty or results is None or not len(results):
        return None
    return timings.merge(results[["key", "controller"]], on="key", how="inner")


def _write_frame(path: Path, df) -> Path:
    buf = io.StringIO()
    df.to_csv(buf, index=False, float_format="%.17g", lineterminator="\n")
    return atomic_write_text(path, buf.getvalue())


def _plots(df, out: Path, paths: dict[str, Path], false_alarm_mtbf: float | None = None) -> dict[str, str]:
    """The campaign plots; a plot that fails (or matplotlib missing) is reported, never loses the results."""
    errors: dict[str, str] = {}
    try:
        from .. import plotting
    except ImportError as exc:
        return {"all": f"{exc!r}; the plots need the 'plots' extra: pip install \"afdmpc[plots]\""}
    for name in PLOTS:
        func = getattr(plotting, f"plot_{name}", None)
        if func is None:
            errors[name] = f"afdmpc.plotting has no plot_{name}"
            continue
        try:
            if name == "tradeoff_false_alarms":
                func(df, out / f"{name}.png", false_alarm_mtbf=false_alarm_mtbf)
            else:
                func(df, out / f"{name}.png")
            paths[name] = out / f"{name}.png"
        except Exception as exc:  # noqa: BLE001 - a plot never hides the campaign's results
            errors[name] = repr(exc)
    return errors


def reproduce_campaign(out_dir: str | os.PathLike, runs: int | None = None, progress: bool = True) -> dict:
    """The small campaign of ``afdmpc reproduce``: ``pitch-fault`` under noise, three controllers.

    Noise levels :data:`REPRODUCE_NOISE`, controllers plain, dithered (amplitude tuned) and
    discriminating at rho_J = gamma_bar_1^2, a quarter and four times that, ``runs`` per noise
    level (default :data:`REPRODUCE_RUNS`), seed 0, on a local cluster of 2 workers.  Returns
    ``{"rows": ..., "paired": ..., "markdown": the summary table, "dither": amplitudes,
    "throughput": ..., "out_dir": ...}``.
    """
    from ..discrimination import Discriminator
    from ..scenario import load_scenario

    if runs is not None:
        runs = integer("campaign_runs", runs, 1)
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
