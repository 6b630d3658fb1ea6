r"""Monte Carlo campaigns, resumable, with paired noise, in this process or on a Dask cluster.

A campaign (:class:`CampaignSpec`) runs one scenario many times under measurement noise, for
several controllers, and summarises the detection metrics of :mod:`afdmpc.fdi` per controller
and noise level.  The package needs the ``campaign`` extra (pandas, tqdm; dask for a cluster);
importing it imports none of them.

The run list
------------
Every ``(controller [x setting], noise level, run index i)``, ``i = 0 .. runs-1``.  Run ``i`` uses the
seed ``seed + i`` for the measurement noise (and the disturbance) of
:func:`afdmpc.simulation.simulate` *and* for the controller's own draws (Algorithm 1, the dither):
at a given noise level and ``i`` every controller sees the same noise sequence, so the
comparison between controllers is *paired* (see :func:`paired_differences`).  The discriminating
controller runs once per value of ``rho_j`` (an empty tuple: the scenario's rho_J, by default the
paper's ``gamma_bar_1**2``); the other controllers ignore ``rho_j``.  Each run is a
:class:`RunParams` with a stable key, e.g. ``discriminating/rho_j=default/noise=0.005/run=3``
(:func:`run_key`).

The parts
---------
- :mod:`~afdmpc.campaign.spec`: :class:`CampaignSpec` and :class:`RunParams`;
- :mod:`~afdmpc.campaign.columns`: the columns of ``results.csv``, one per field of
  :class:`afdmpc.fdi.DetectionMetrics` (a new field flows into the results and the summary);
- :mod:`~afdmpc.campaign.run`: :func:`run_one`, one simulation and its metrics;
- :mod:`~afdmpc.campaign.store`: ``results.csv`` (append + fsync, repair, resume) and the
  folder's spec record and lock;
- :mod:`~afdmpc.campaign.executors`: :class:`SerialExecutor` and :class:`DaskExecutor`;
- :mod:`~afdmpc.campaign.tuning`: the dither amplitude of the dithered baseline;
- :mod:`~afdmpc.campaign.stats`: means, intervals and paired differences (also for the plots);
- :mod:`~afdmpc.campaign.report`: ``summary.md``;
- :mod:`~afdmpc.campaign.runner`: :func:`run_campaign`, :func:`reproduce_campaign`,
  :func:`report_campaign` and :func:`combine_campaigns`.

Decisions
---------
Every run is judged on the modes the diagnosis declares (:mod:`afdmpc.diagnosis`; the spec's
``diagnosis`` settings override the scenario's): the controller's own declarations where it
runs the diagnosis in the loop, else the diagnosis replayed from the trajectory.  Per switch of
the plant's mode, the results hold the delay to the first correct declaration and the share of
correct declarations after it (``switch_delays``, ``switch_accuracies``); before the first
switch, the false alarms.

Settings and curves
-------------------
A cell is a controller with one setting at one noise level: constant rho_J (one per value of
``rho_j``), ``rho_j="auto"`` (one per value of ``floors``, or of ``budgets``), the dithered controller at its tuned
(or given) amplitude and at every amplitude of ``dither_amplitudes``.  The columns ``curve`` and
``curve_value`` place each run on its trade-off curve (:data:`CURVES`).  ``fault_free=True``
runs only the scenario's first phase: with ``steps``, long fault-free runs that measure the
false-alarm rate.

Summary
-------
``summary.md`` defines every metric once, then gives per cell the runs with a false alarm (95%
Wilson interval), the false alarms per 10,000 fault-free samples (pooled, 95% exact Poisson
interval) against the diagnosis's target, the missed switches, the median and 90th-percentile
delay over the switches (a missed switch counting as infinite), the post-delay accuracy (95%
Student-t interval) and the tracking cost relative to the plain controller on the same runs
(:func:`detection_summary`, ``detection.csv``); per switch the same (:func:`switch_summary`,
``switches.csv``); the figures with a sentence each (the trade-off curves of tracking cost
against delay and against false alarms, delay and accuracy against noise, the delay's
distribution); then each metric's mean and interval (:func:`summarize`, ``summary.csv``), the
paired differences to the plain and the dithered controllers (:func:`paired_differences`),
the tuned dither amplitudes and the throughput.  :func:`report_campaign` redraws a folder's
report from its results; :func:`combine_campaigns` reports several folders of the same
scenario and seeds together (their runs are paired).
"""

from __future__ import annotations

from .columns import METRIC_FIELDS, METRICS, RESULT_COLUMNS, TIMING_COLUMNS
from .executors import DaskExecutor, Executor, SerialExecutor, parse_scheduler
from .report import paired_table, summary_markdown, summary_table
from .run import run_one
from .runner import (
    CampaignResult,
    RunsFailedError,
    combine_campaigns,
    report_campaign,
    reproduce_campaign,
    run_campaign,
)
from .spec import (
    CURVES,
    REPRODUCE_CONTROLLERS,
    REPRODUCE_NOISE,
    REPRODUCE_RUNS,
    CampaignSpec,
    Group,
    RunParams,
    run_key,
)
from .stats import (
    PAIRED_METRICS,
    delay_quantile,
    detection_summary,
    mean_interval,
    paired_differences,
    poisson_rate_interval,
    summarize,
    switch_summary,
    wilson_interval,
)
from .store import LOCK_FILE, RESULTS_FILE, SPEC_FILE, TIMINGS_FILE, parse_results, read_results, results_frame
from .tuning import tune_amplitudes

__all__ = [
    "METRICS",
    "METRIC_FIELDS",
    "PAIRED_METRICS",
    "RESULT_COLUMNS",
    "TIMING_COLUMNS",
    "RESULTS_FILE",
    "TIMINGS_FILE",
    "SPEC_FILE",
    "LOCK_FILE",
    "CampaignSpec",
    "CampaignResult",
    "RunsFailedError",
    "RunParams",
    "Executor",
    "SerialExecutor",
    "DaskExecutor",
    "parse_scheduler",
    "run_key",
    "run_one",
    "read_results",
    "parse_results",
    "results_frame",
    "mean_interval",
    "summarize",
    "paired_differences",
    "tune_amplitudes",
    "summary_table",
    "paired_table",
    "summary_markdown",
    "run_campaign",
    "reproduce_campaign",
    "report_campaign",
    "combine_campaigns",
    "detection_summary",
    "switch_summary",
    "wilson_interval",
    "poisson_rate_interval",
    "delay_quantile",
    "Group",
    "CURVES",
    "REPRODUCE_NOISE",
    "REPRODUCE_CONTROLLERS",
    "REPRODUCE_RUNS",
]
