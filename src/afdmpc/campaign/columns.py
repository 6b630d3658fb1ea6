"""The columns of ``results.csv``, taken from :class:`afdmpc.fdi.DetectionMetrics`.

Each field of :class:`~afdmpc.fdi.DetectionMetrics` becomes a column of the results, in the
order of the dataclass, between the run's parameters and ``fallback_steps``; each of its
floating-point fields is summarised (mean, interval, median).  A field added to the dataclass
flows into ``results.csv``, ``summary.csv`` and ``summary.md`` with no change here.  A field whose
type is a sequence (for instance one delay per switch) is stored as its values joined by ``;``
and is not summarised.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Mapping, Sequence
from dataclasses import fields
from typing import Any

import numpy as np

from ..fdi import DetectionMetrics

__all__ = ["metric_fields", "metric_values", "METRIC_FIELDS", "METRICS", "RESULT_COLUMNS", "TIMING_COLUMNS",
           "COLUMN_KINDS", "SWITCH_COLUMNS", "cell", "parse_cell", "split_cell"]


def _kind(annotation: Any) -> str:
    if annotation is bool:
        return "bool"
    if annotation is int:
        return "int"
    if annotation is float:
        return "float"
    return "text"


def metric_fields(metrics_class: type = DetectionMetrics) -> dict[str, str]:
    """Every field of a metrics dataclass, in order, with its kind: ``float``, ``int``, ``bool`` or ``text``."""
    hints = typing.get_type_hints(metrics_class)
    return {f.name: _kind(hints.get(f.name)) for f in fields(metrics_class)}


# Every field of DetectionMetrics, in order, with its kind.
METRIC_FIELDS: dict[str, str] = metric_fields()

# The metrics that are summarised (means and intervals): the floating-point fields.
METRICS: tuple[str, ...] = tuple(name for name, kind in METRIC_FIELDS.items() if kind == "float")

_PARAMETER_COLUMNS: dict[str, str] = {
    "key": "text", "controller": "text", "rho_j": "float", "noise": "float", "run": "int", "seed": "int",
    "steps": "int", "dither_amplitude": "float", "curve": "text", "curve_value": "float",
    "excitation_budget": "float", "excitation_floor": "float",
}

# Per switch of the run, in the order of the switches (values joined by ";"): the mode switched
# to, the delay to the first correct declaration (NaN: missed) and the share of correct
# declarations from it to the end of the switch's phase (:class:`afdmpc.fdi.SwitchMetrics`).
SWITCH_COLUMNS: dict[str, str] = {"switch_modes": "text", "switch_delays": "text",
                                  "switch_accuracies": "text"}

# Kind of every column of results.csv, in order.  Only quantities that are deterministic in the
# run's parameters: an interrupted and resumed campaign must end with the same file.
COLUMN_KINDS: dict[str, str] = {**_PARAMETER_COLUMNS, **METRIC_FIELDS,
                                **{k: v for k, v in SWITCH_COLUMNS.items() if k not in METRIC_FIELDS},
                                "fallback_steps": "int"}
RESULT_COLUMNS: tuple[str, ...] = tuple(COLUMN_KINDS)
TIMING_COLUMNS: tuple[str, ...] = ("key", "worker", "elapsed_s")


def cell(value: Any) -> str:
    """The text of one value in a results file (floats round-trip exactly)."""
    if isinstance(value, (bool, np.bool_)):
        return "True" if value else "False"
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else str(v))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, str):
        return ";".join(cell(v) for v in value)
    return str(value)


def parse_cell(text: str, kind: str) -> Any:
    """The value of one cell of kind ``kind``; ValueError when the text is not one."""
    if kind == "text":
        return text
    if kind == "bool":
        if text in ("True", "False"):
            return text == "True"
        raise ValueError(f"{text!r} is not True or False")
    if kind == "int":
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"{text!r} is not an integer") from None
    if text == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a number") from None


def metric_values(metrics: DetectionMetrics | Mapping[str, Any]) -> dict[str, Any]:
    """The metric columns of one run."""
    data = metrics.as_dict() if isinstance(metrics, DetectionMetrics) else dict(metrics)
    return {name: data[name] for name in METRIC_FIELDS}


def split_cell(value: Any) -> list[float]:
    """The numbers of a per-switch cell (``"3.0;nan"`` -> ``[3.0, nan]``; empty text -> ``[]``)."""
    if isinstance(value, (list, tuple, np.ndarray)):
        return [float(v) for v in value]
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return []
    text = str(value).strip()
    return [float(v) for v in text.split(";")] if text else []
