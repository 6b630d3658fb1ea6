r"""Scenarios: a bank of modes, a plant that switches model, a reference, noise and a controller.

A :class:`Scenario` is everything a closed-loop run needs (see :mod:`afdmpc.simulation`): the bank
``Theta`` the controller knows (Section 2), the plant's schedule of models (:class:`PlantPhase`,
the state carries over at a switch, docs/conventions.rst, "Timing"), the plant's initial state,
the reference ``r(t)`` of the cost (4), the measurement and disturbance noise, the number of
samples and the :class:`~afdmpc.settings.ControllerSettings`.

Scenarios are written as TOML files and loaded with :func:`load_scenario`, which accepts a path
or the name of a built-in scenario (:func:`builtin_scenarios`: ``pitch-fault`` and
``pitch-fault-mismatch``, the example of Section 5, Figs. 3-6, ``pitch-fault-vicinity``,
``pitch-multifault``, the four hydraulic pitch modes of the wind-turbine fault-tolerant-control
benchmark with two faults in a row, and ``quadruple-tank``, Johansson's two-input two-output
process with a clogged valve that changes its cross-coupling).

TOML format
-----------
Times are in seconds, indices in error messages count from 0, every key not listed here is an
error, and the sampling time is given once::

    [scenario]
    name = "pitch-fault"             # optional; defaults to the file's stem
    description = "..."              # optional
    Ts = 0.01                        # sampling time (s) of every model, required
    steps = 100                      # samples to simulate, required
    seed = 0                         # seed of the noise (optional, default 0)
    warmup = 0.1                     # seconds excluded from detection metrics (default 0.1)

    [models.normal]                  # one table per model; the table's name is the model's name
    type = "pitch_actuator"          # omega^2 / (s^2 + 2 zeta omega s + omega^2), x = [y, dy/dt], ZOH
    zeta = 0.6
    omega = 11.11

    [models.pressure_drop]
    type = "pitch_actuator"
    zeta = 0.45
    omega = 5.73
    # the other types and their keys (H = identity unless said otherwise):
    # type = "continuous_tf": num, den (num(s) / den(s), descending powers of s), ZOH
    # type = "continuous_ss": A = [[..], ..], B = [..], C = [..], optional D (0), ZOH
    #                         optional coordinates = "label" (below)
    # type = "discrete_tf":   num, den (G(z), descending powers of z), optional h_num, h_den
    #                         (H(z), proper with a nonzero direct feedthrough; default identity)
    # type = "discrete_ss":   A, B, C, optional D (0), E (zeros), D_d (1), coordinates
    # with m inputs and p outputs (ss types): B = [[..], ..] n x m, C p x n, D p x m (or 0),
    # E n x p, D_d p x p invertible (a number: that number times the identity)

    [bank]
    modes = ["normal", "pressure_drop"]   # the modes, named after their models; the first is nominal

    [[bank.vicinity]]                # optional, at most one per mode: Theta_n is a ball in a family
    mode = "normal"
    family = "pitch_actuator"        # theta = [zeta, omega]
    radius = 0.5                     # rho_theta >= 0
    theta = [0.6, 11.11]             # optional; defaults to the model's own [zeta, omega]

    [plant]                          # at a switch the state is mapped so that y continues (below)
    x0 = [0.1, 0.0]                  # initial state in the first phase model's coordinates (default 0)

    [[plant.phase]]                  # in increasing order of start; the first starts at 0
    start = 0.0                      # the phase is active from the first sample k with k Ts >= start
    model = "normal"                 # any model under [models], in the bank or not (model mismatch)
    true_mode = "normal"             # mode counted as true; defaults to the model's name when that
                                     # is a mode of the bank, else none; "" means none
    [[plant.phase]]
    start = 0.5
    model = "pressure_drop"

    [reference]                      # one of:
    kind = "constant"                #   value
    value = 1.0
    # kind = "steps":    times = [0.0, 0.3], levels = [1.0, -1.0]   (times increasing, first 0)
    # kind = "sine":     amplitude, frequency (Hz), optional phase (rad, 0) and offset (0)
    # kind = "sequence": samples = [r(0), r(1), ...], held at the last sample past the end
    # p outputs: value, amplitude, frequency, phase, offset a number or a list of p numbers;
    # levels = [[..p..], ..] and samples = [[..p..], ..] a list per entry; a reference
    # without a list is the same for every output

    [noise]                          # optional
    sigma = 0.0                      # std of the measurement noise added to y (or one per output)
    disturbance_sigma = 0.0          # std of d, entering through the plant model's H (E, D_d),
                                     # or one per entry of d

    [controller]                     # optional: any field of ControllerSettings; a field left
                                     # out keeps its default (None where the setting allows it)
    kind = "plain"                   # plain, hard-next, hard-all, soft-all, discriminating, dithered
    window = 10                      # T_b
    horizon = 10                     # T_f
    rho_x = 50.0
    rho_u = 0.0
    u_min = -2.0                     # u_min, u_max, du_max, u_prev: a number or one per input;
    u_max = 2.0                      # y_min, y_max, output_weights: a number or one per output
    prior_mode = "normal"            # a mode's name or its index
    # rho_j = "auto"                 # (13)'s weight scheduled from the diagnosis (afdmpc.excitation),
    # excitation_budget = 0.01       #   at most rho_j_max, its tracking premium within this budget;
    # excitation_floor = 0.25        #   and at least 0.25 rho_j_max once a mode is declared

    [diagnosis]                      # optional: any field of afdmpc.diagnosis.DiagnosisSettings
    noise_sigma = 0.005              # noise std of the diagnosis (left out: estimated online)
    change_prior = 1e-3              # prior probability of a mode change per sample
    false_alarm_mtbf = 1e4           # target mean time between false alarms (samples)
    min_evidence = 2                 # least number of samples that can change a declaration
    # initial_mode = "normal"        # declared before any evidence (a name or an index)

Every mistake raises :class:`~afdmpc.errors.ScenarioError` with one message that starts with the
key's path, for example ``plant.phase[1].start: expected a number, got "half"`` or
``controller.windw: unknown key (did you mean 'window'?)``.

Plant switches keep the physical state (see :func:`afdmpc.models.carry_state`): at a switch the
state is mapped into the new model's coordinates so that the output and its zero-input
continuation go on, whatever realisation each model has.  Models that label the same physical
``coordinates`` keep the state as it is: every ``pitch_actuator`` (``"y, dy/dt"``), and state-space
models given the same ``coordinates = "..."`` key.  Every phase's model has the state dimension of
the first.

Ranges
------
The arithmetic of a run (sample indices ``t / Ts``, the zero-order hold ``expm(A Ts)``, the
lifted powers ``A^k`` of (2), squares in the cost (4)) stays finite when every number of a file
lies in these ranges; a number outside its range is a :class:`~afdmpc.errors.ScenarioError` on
its key:

- every number (model coefficients, ``zeta``, ``omega``, ``x0``, reference values, noise levels,
  ``radius``, ``theta``, numbers under ``[controller]``): magnitude at most ``MAX_MAGNITUDE =
  1e12`` (the controller's ``seed``: at most ``MAX_SEED``);
- ``Ts``: between ``MIN_TS = 1e-9`` s and ``MAX_TIME = 1e9`` s; times (``start``, ``times``,
  ``warmup``): between 0 and ``MAX_TIME`` (so that a sample index ``t / Ts`` stays below
  ``1e18``, inside a 64-bit integer);
- ``steps``: at most ``MAX_STEPS = 1_000_000`` samples (a trajectory takes about 200 bytes per
  sample); ``seed``: between 0 and ``MAX_SEED = 2**63 - 1``;
- a sine's ``frequency``: magnitude at most ``MAX_FREQUENCY = 1e9`` Hz;
- a model, once sampled: finite ``expm(A Ts)`` and a finite realisation of every transfer
  function (a leading denominator coefficient tiny next to the others is refused), and every
  pole (eigenvalue of the sampled ``A``) of modulus at most ``MAX_POLE = 1e3``; the disturbance's
  direct feedthrough ``D_d`` (``h_num[0] / h_den[0]`` of a ``discrete_tf``) of magnitude at least
  ``MIN_DISTURBANCE_FEEDTHROUGH = 1e-12``, so that ``H^-1`` of (2) stays finite.

An ``OverflowError``, ``FloatingPointError`` or ``LinAlgError`` raised while a model is built from
the file's numbers becomes a :class:`~afdmpc.errors.ScenarioError` naming the model.
"""

from __future__ import annotations

import difflib
import functools
import json
import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .diagnosis import DiagnosisSettings
from .errors import AfdmpcError, ScenarioError
from .models import (
    LTIModel,
    Mode,
    ModelBank,
    ModelFamily,
    from_continuous_ss,
    from_continuous_tf,
    from_discrete_ss,
    from_discrete_tf,
    pitch_actuator,
    pitch_actuator_family,
)
from .settings import ControllerSettings

__all__ = [
    "PlantPhase",
    "Reference",
    "Scenario",
    "REFERENCE_KINDS",
    "MODEL_TYPES",
    "FAMILIES",
    "load_scenario",
    "loads_scenario",
    "scenario_from_dict",
    "builtin_scenarios",
    "MAX_MAGNITUDE",
    "MIN_TS",
    "MAX_TIME",
    "MAX_STEPS",
    "MAX_SEED",
    "MAX_FREQUENCY",
    "MAX_POLE",
    "MIN_DISTURBANCE_FEEDTHROUGH",
]

REFERENCE_KINDS = ("constant", "steps", "sine", "sequence")

# A start time within this many samples below a sampling instant counts as that instant, so that
# 0.5 s with Ts = 0.01 s is sample 50 despite 0.5 / 0.01 = 49.99999999999999.
_SAMPLE_TOL = 1e-9


# The documented ranges of the numbers of a scenario (module docstring, "Ranges").
MAX_MAGNITUDE = 1e12
MIN_TS = 1e-9
MAX_TIME = 1e9
MAX_STEPS = 1_000_000
MAX_SEED = 2**63 - 1
MAX_FREQUENCY = 1e9
MAX_POLE = 1e3
MIN_DISTURBANCE_FEEDTHROUGH = 1e-12


def _first_sample_at_or_after(time: float, Ts: float) -> int:
    """The first sample ``k`` with ``k Ts >= time`` (up to round-off).

    Saturates at ``2**62`` (a sample no run reaches) for a time far beyond any run.
    """
    quotient = time / Ts - _SAMPLE_TOL
    if not quotient < 2.0**62:
        return 2**62
    return max(0, math.ceil(quotient))


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


def _is_finite(value: Any) -> bool:
    """``math.isfinite`` that takes integers of any size (``math.isfinite(10**400)`` overflows)."""
    return isinstance(value, int | np.integer) or math.isfinite(value)


def _is_integer(value: Any) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, int | np.integer):
        return True
    return isinstance(value, float) and value.is_integer()


def _show(value: Any) -> str:
    """A value as the user would have written it in TOML (strings in double quotes)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list | tuple):
        text = "[" + ", ".join(_show(v) for v in value[:6]) + (", ...]" if len(value) > 6 else "]")
        return text
    return str(value)


def _suggest(word: str, choices) -> str:
    choices = list(choices)
    close = difflib.get_close_matches(word, choices, n=1, cutoff=0.6)
    if not close and word:
        close = [c for c in choices if c.startswith(word)][:1]
    if close:
        return f"did you mean {close[0]!r}?"
    return "expected one of: " + ", ".join(repr(c) for c in choices)


# ---------------------------------------------------------------------------- data classes
@dataclass(frozen=True, eq=False)
class PlantPhase:
    """One phase of the plant's schedule.

    Attributes
    ----------
    start : float
        Start time in seconds; the phase is active from the first sample ``k`` with
        ``k Ts >= start``.  The first phase of a scenario starts at 0.
    model : LTIModel
        The plant's model in this phase.  At a switch the state carries over, mapped into the
        new model's coordinates (:func:`~afdmpc.models.carry_state`); every phase of one
        scenario has the same state dimension.
    true_mode : str or None
        The name of the bank's mode that counts as true in this phase (None: none does, e.g. a
        plant far from every mode).
    """

    start: float
    model: LTIModel
    true_mode: str | None = None

    def __post_init__(self) -> None:
        if not _is_number(self.start) or not _is_finite(self.start) or not 0 <= self.start <= MAX_TIME:
            raise ScenarioError(f"start: expected a time in [0, {MAX_TIME:g}] s, got {_show(self.start)}")
        object.__setattr__(self, "start", float(self.start))
        if not isinstance(self.model, LTIModel):
            raise ScenarioError(f"model: expected an LTIModel, got {type(self.model).__name__}")
        if self.true_mode is not None and not isinstance(self.true_mode, str):
            raise ScenarioError(f"true_mode: expected a mode's name or None, got {_show(self.true_mode)}")


# The parameters each kind of reference uses (the other fields must keep their defaults).
_REFERENCE_FIELDS = {
    "constant": ("value",),
    "steps": ("times", "levels"),
    "sine": ("amplitude", "frequency", "phase", "offset"),
    "sequence": ("samples",),
}


@dataclass(frozen=True, eq=False)
class Reference:
    r"""The reference ``r(t)`` of the tracking cost (4), sampled at ``t = k Ts``.

    Attributes
    ----------
    kind : {"constant", "steps", "sine", "sequence"}
        ``constant``: ``r = value``.  ``steps``: ``r = levels[j]`` from ``times[j]`` on (times
        increasing, the first 0; a step at a time between samples takes effect at the next
        sample).  ``sine``: ``r = offset + amplitude sin(2 pi frequency t + phase)``.
        ``sequence``: ``r(k) = samples[k]``, held at the last sample past the end.
    value, times, levels, amplitude, frequency, phase, offset, samples
        The parameters of the kind; those of other kinds keep their defaults.

    Per output (a plant with ``p`` outputs): ``value``, ``amplitude``, ``frequency``, ``phase``
    and ``offset`` may be lists of ``p`` numbers, and every entry of ``levels`` or ``samples`` a
    list of ``p`` numbers (``levels[j]`` is the vector from ``times[j]`` on, ``samples[k]`` is
    ``r(k)``); a number is then the same for every output.  :meth:`values` returns
    ``(length, p)``; a reference without a per-output parameter is one for every output
    (:attr:`n_outputs` None) and returns ``(length,)``.
    """

    kind: str = "constant"
    value: float = 0.0
    times: tuple[float, ...] = ()
    levels: tuple[float, ...] = ()
    amplitude: float = 0.0
    frequency: float = 0.0
    phase: float = 0.0
    offset: float = 0.0
    samples: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.kind not in REFERENCE_KINDS:
            raise ScenarioError(f"kind: {_show(self.kind)} is not a reference kind "
                                f"({_suggest(str(self.kind), REFERENCE_KINDS)})")
        channels = self._per_output()
        set_(self, "_channels", channels)
        if channels is not None:
            return
        for name in ("value", "amplitude", "frequency", "phase", "offset"):
            value = getattr(self, name)
            if not _is_number(value) or not _is_finite(value):
                raise ScenarioError(f"{name}: expected a finite number, got {_show(value)}")
            limit = MAX_FREQUENCY if name == "frequency" else MAX_MAGNITUDE
            if abs(value) > limit:
                raise ScenarioError(f"{name}: must be at most {limit:g} in magnitude, got {value}")
            set_(self, name, float(value))
        for name in ("times", "levels", "samples"):
            value = getattr(self, name)
            try:
                raw = np.asarray(value)
                if np.iscomplexobj(raw) or raw.dtype.kind not in "biuf":
                    raise TypeError
                array = np.asarray(raw, dtype=float)
            except (TypeError, ValueError, OverflowError):
                raise ScenarioError(f"{name}: expected a list of numbers, got {_show(value)}") from None
            if array.ndim != 1 or not np.all(np.isfinite(array)):
                raise ScenarioError(f"{name}: expected a list of finite numbers, got {_show(value)}")
            limit = MAX_TIME if name == "times" else MAX_MAGNITUDE
            if array.size and float(np.max(np.abs(array))) > limit:
                raise ScenarioError(f"{name}: every entry must be at most {limit:g} in magnitude, "
                                    f"got {_show(list(value))}")
            set_(self, name, tuple(float(v) for v in array))
        defaults = Reference.__dataclass_fields__
        for name in ("value", "times", "levels", "amplitude", "frequency", "phase", "offset", "samples"):
            if name not in _REFERENCE_FIELDS[self.kind] and getattr(self, name) != defaults[name].default:
                used = ", ".join(_REFERENCE_FIELDS[self.kind])
                raise ScenarioError(f"{name}: not used by a {self.kind!r} reference (its parameters: {used})")
        if self.kind == "steps":
            if not self.times:
                raise ScenarioError("times: a 'steps' reference needs at least one step, e.g. times = [0.0]")
            if len(self.levels) != len(self.times):
                raise ScenarioError(f"levels: expected one level per step time ({len(self.times)}), "
                                    f"got {len(self.levels)}")
            if self.times[0] != 0.0:
                raise ScenarioError(f"times: the first step must be at 0 s (it sets r(0)), "
                                    f"got {self.times[0]}")
            if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
                raise ScenarioError(f"times: must be strictly increasing, got {_show(list(self.times))}")
        if self.kind == "sequence" and not self.samples:
            raise ScenarioError("samples: a 'sequence' reference needs at least one sample")
        # per-Ts arrays, built on first use so that values() is a lookup in the control loop
        set_(self, "_cache", {})

    def _per_output(self) -> tuple[Reference, ...] | None:
        """One scalar reference per output when a parameter is given per output, else None."""
        sizes: dict[str, int] = {}
        for name in _CHANNEL_SCALARS:
            if _is_sequence(getattr(self, name)):
                sizes[name] = len(getattr(self, name))
        for name in _CHANNEL_ROWS:
            rows = getattr(self, name)
            if not _is_sequence(rows) or not any(_is_sequence(entry) for entry in rows):
                continue
            for index, entry in enumerate(rows):
                if not _is_sequence(entry):
                    raise ScenarioError(f"expected a list of numbers (one per output), as {name}[0] is, got "
                                        f"{_show(entry)}", field=f"{name}[{index}]")
            lengths = sorted({len(entry) for entry in rows})
            if len(lengths) > 1:
                raise ScenarioError(f"every entry needs one number per output, got lists of lengths {lengths}",
                                    field=name)
            sizes[name] = lengths[0]
        if not sizes:
            return None
        if len(set(sizes.values())) > 1:
            shown = ", ".join(f"{name} {count}" for name, count in sizes.items())
            raise ScenarioError(f"the per-output parameters need one entry per output each, got {shown}",
                                field=next(iter(sizes)))
        p = next(iter(sizes.values()))
        if p < 1:
            raise ScenarioError("expected at least one output, got an empty list", field=next(iter(sizes)))
        channels = []
        for j in range(p):
            parameters: dict[str, Any] = {"kind": self.kind, "times": self.times}
            for name in _CHANNEL_SCALARS:
                value = getattr(self, name)
                parameters[name] = value[j] if name in sizes else value
            for name in _CHANNEL_ROWS:
                rows = getattr(self, name)
                parameters[name] = tuple(entry[j] for entry in rows) if name in sizes else rows
            try:
                channels.append(Reference(**parameters))
            except ScenarioError as exc:
                raise ScenarioError(f"output {j + 1}: {exc.detail}", field=exc.field) from None
        for name in _CHANNEL_SCALARS:
            object.__setattr__(self, name, tuple(getattr(c, name) for c in channels) if name in sizes
                               else getattr(channels[0], name))
        for name in _CHANNEL_ROWS:
            object.__setattr__(self, name, tuple(zip(*(getattr(c, name) for c in channels), strict=True))
                               if name in sizes else getattr(channels[0], name))
        object.__setattr__(self, "times", channels[0].times)
        return tuple(channels)

    @property
    def n_outputs(self) -> int | None:
        """The number of outputs a per-output reference is for; None: one reference for every output."""
        channels = self.__dict__.get("_channels")
        return None if channels is None else len(channels)

    def values(self, start: int, length: int, Ts: float) -> np.ndarray:
        """``r(start) .. r(start + length - 1)`` at ``t = k Ts``: shape ``(length,)``, or
        ``(length, p)`` for a per-output reference.

        Parameters
        ----------
        start : int
            First sample (>= 0).
        length : int
            Number of samples (>= 0), e.g. ``T_f`` for the ``r_f`` of (4).
        Ts : float
            Sampling time in seconds.
        """
        channels = self.__dict__.get("_channels")
        if channels is not None:
            return np.column_stack([channel.values(start, length, Ts) for channel in channels])
        k = np.arange(start, start + length)
        if self.kind == "constant":
            return np.full(length, self.value)
        if self.kind == "steps":
            cached = self._cache.get(Ts)  # type: ignore[attr-defined]
            if cached is None:
                cached = (np.array([_first_sample_at_or_after(t, Ts) for t in self.times], dtype=np.int64),
                          np.asarray(self.levels, dtype=float))
                self._cache[Ts] = cached  # type: ignore[attr-defined]
            step_samples, levels = cached
            index = np.searchsorted(step_samples, k, side="right") - 1
            return levels[np.clip(index, 0, None)]
        if self.kind == "sine":
            return self.offset + self.amplitude * np.sin(2.0 * np.pi * self.frequency * k * Ts + self.phase)
        samples = np.asarray(self.samples, dtype=float)
        return samples[np.clip(k, 0, samples.size - 1)]


# The parameters that may be given per output: numbers, and lists whose entries may be rows.
_CHANNEL_SCALARS = ("value", "amplitude", "frequency", "phase", "offset")
_CHANNEL_ROWS = ("levels", "samples")


def _is_sequence(value: Any) -> bool:
    return isinstance(value, list | tuple) or (isinstance(value, np.ndarray) and value.ndim > 0)


# Field names of Scenario -> their path in a TOML file (for the loader's messages).
_FIELD_TO_TOML = {
    "name": "scenario.name",
    "description": "scenario.description",
    "steps": "scenario.steps",
    "seed": "scenario.seed",
    "warmup": "scenario.warmup",
    "x0": "plant.x0",
    "noise_sigma": "noise.sigma",
    "disturbance_sigma": "noise.disturbance_sigma",
    "plant": "plant.phase",
}


@dataclass(frozen=True, eq=False)
class Scenario:
    """A closed-loop experiment: bank, plant schedule, initial state, reference, noise, controller.

    Attributes
    ----------
    name, description : str
    bank : ModelBank
        The modes the controller knows (``Theta`` of Section 2).
    plant : tuple of PlantPhase
        The plant's schedule, starts strictly increasing from 0 (at most one start per sample).
    x0 : ndarray, shape (n,)
        Plant initial state in the first phase model's coordinates (read-only).
    reference : Reference
    steps : int
        Samples to simulate (``t = 0 .. (steps - 1) Ts``).
    noise_sigma : float or tuple of float
        Standard deviation of the measurement noise added to ``y``: a number (every output) or
        one per output.
    disturbance_sigma : float or tuple of float
        Standard deviation of the disturbance ``d`` of eq. (1), entering through the plant
        model's ``H`` (``E``, ``D_d``): a number (every entry of ``d``) or one per entry.
    seed : int
        Seed of the noise.
    controller : ControllerSettings
    warmup : float
        Seconds at the start excluded from the detection metrics.
    """

    name: str
    description: str
    bank: ModelBank
    plant: tuple[PlantPhase, ...]
    x0: np.ndarray
    reference: Reference
    steps: int
    noise_sigma: float | tuple[float, ...] = 0.0
    disturbance_sigma: float | tuple[float, ...] = 0.0
    seed: int = 0
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    warmup: float = 0.1

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("name", "description"):
            if not isinstance(getattr(self, name), str):
                raise ScenarioError(f"{name}: expected a string, got {_show(getattr(self, name))}")
        if not self.name:
            raise ScenarioError("name: must not be empty")
        if not isinstance(self.bank, ModelBank):
            raise ScenarioError(f"bank: expected a ModelBank, got {type(self.bank).__name__}")
        if not isinstance(self.reference, Reference):
            raise ScenarioError(f"reference: expected a Reference, got {type(self.reference).__name__}")
        if not isinstance(self.controller, ControllerSettings):
            raise ScenarioError(f"controller: expected ControllerSettings, "
                                f"got {type(self.controller).__name__}")
        self._check_plant()
        n = self.plant[0].model.n_states
        try:
            if np.iscomplexobj(self.x0):
                raise TypeError
            x0 = np.array(self.x0, dtype=float).reshape(-1)
        except (TypeError, ValueError, OverflowError):
            raise ScenarioError(f"x0: expected a list of {n} numbers, got {_show(self.x0)}") from None
        if x0.shape != (n,):
            raise ScenarioError(f"x0: expected {n} entries (the state dimension of the first phase's "
                                f"model {self.plant[0].model.name!r}), got {x0.size}")
        if not np.all(np.isfinite(x0)):
            raise ScenarioError(f"x0: all entries must be finite, got {x0.tolist()}")
        if x0.size and float(np.max(np.abs(x0))) > MAX_MAGNITUDE:
            raise ScenarioError(f"x0: every entry must be at most {MAX_MAGNITUDE:g} in magnitude, got {x0.tolist()}")
        x0.setflags(write=False)
        set_(self, "x0", x0)
        for name in ("steps", "seed"):
            value = getattr(self, name)
            if not _is_integer(value):
                raise ScenarioError(f"{name}: expected an integer, got {_show(value)}")
            set_(self, name, int(value))
        if self.steps < 1:
            raise ScenarioError(f"steps: must be at least 1, got {self.steps}")
        if self.steps > MAX_STEPS:
            raise ScenarioError(f"steps: must be <= {MAX_STEPS}, got {self.steps}")
        if self.seed < 0:
            raise ScenarioError(f"seed: must be >= 0, got {self.seed}")
        if self.seed > MAX_SEED:
            raise ScenarioError(f"seed: must be <= {MAX_SEED}, got {self.seed}")
        for name in ("noise_sigma", "disturbance_sigma"):
            value = getattr(self, name)
            if _is_sequence(value):
                entries = list(value)
                for index, entry in enumerate(entries):
                    if not _is_number(entry) or not _is_finite(entry) or not 0 <= entry <= MAX_MAGNITUDE:
                        raise ScenarioError(f"{name}[{index}]: expected a finite number in [0, {MAX_MAGNITUDE:g}], "
                                            f"got {_show(entry)}")
                set_(self, name, tuple(float(entry) for entry in entries))
        for name in ("noise_sigma", "disturbance_sigma", "warmup"):
            value = getattr(self, name)
            if _is_sequence(value):
                continue
            if not _is_number(value) or not _is_finite(value) or value < 0:
                raise ScenarioError(f"{name}: expected a finite number >= 0, got {_show(value)}")
            limit = MAX_TIME if name == "warmup" else MAX_MAGNITUDE
            if value > limit:
                raise ScenarioError(f"{name}: must be <= {limit:g}, got {value}")
            set_(self, name, float(value))
        self._check_controller()

    def _check_plant(self) -> None:
        phases = tuple(self.plant) if isinstance(self.plant, list | tuple) else None
        if not phases:
            raise ScenarioError("plant: expected a non-empty sequence of PlantPhase")
        for index, phase in enumerate(phases):
            if not isinstance(phase, PlantPhase):
                raise ScenarioError(f"plant[{index}]: expected a PlantPhase, got {type(phase).__name__}")
        object.__setattr__(self, "plant", phases)
        Ts = self.bank.Ts
        if not MIN_TS <= Ts <= MAX_TIME:
            raise ScenarioError(f"bank: the sampling time Ts = {Ts} s is outside [{MIN_TS:g}, {MAX_TIME:g}] s")
        if phases[0].start != 0.0:
            raise ScenarioError(f"plant[0].start: the first phase must start at 0 s, got {phases[0].start}")
        n = phases[0].model.n_states
        samples: list[int] = []
        for index, phase in enumerate(phases):
            if not math.isclose(phase.model.Ts, Ts, rel_tol=1e-12, abs_tol=0.0):
                raise ScenarioError(f"plant[{index}].model: Ts = {phase.model.Ts} differs from the bank's "
                                    f"Ts = {Ts}; plant and bank must share one sampling time")
            sizes = (phase.model.n_inputs, phase.model.n_outputs)
            if sizes != (self.bank.n_inputs, self.bank.n_outputs):
                raise ScenarioError(
                    f"plant[{index}].model: {sizes[0]} inputs and {sizes[1]} outputs, but the bank's models have "
                    f"{self.bank.n_inputs} and {self.bank.n_outputs}")
            if phase.model.n_states != n:
                raise ScenarioError(
                    f"plant[{index}].model: {phase.model.n_states} states, but the first phase's model has "
                    f"{n}; the state carries over at a switch, so every phase needs the same dimension")
            if phase.true_mode is not None and phase.true_mode not in self.bank.names:
                raise ScenarioError(f"plant[{index}].true_mode: {phase.true_mode!r} is not a mode of the "
                                    f"bank ({_suggest(phase.true_mode, self.bank.names)})")
            sample = _first_sample_at_or_after(phase.start, Ts)
            if index > 0 and phase.start <= phases[index - 1].start:
                raise ScenarioError(f"plant[{index}].start: phases must start in increasing order, but "
                                    f"{phase.start} s <= {phases[index - 1].start} s of phase {index - 1}")
            if index > 0 and sample == samples[-1]:
                raise ScenarioError(f"plant[{index}].start: {phase.start} s falls in the same sample "
                                    f"({sample}) as the start of phase {index - 1}; at most one switch "
                                    f"per sample (Ts = {Ts} s)")
            samples.append(sample)
        object.__setattr__(self, "_phase_samples", np.asarray(samples, dtype=np.int64))

    def _check_channels(self) -> None:
        """The per-channel parameters against the plant's inputs ``m``, outputs ``p`` and disturbances."""
        model = self.plant[0].model
        m, p, q = model.n_inputs, model.n_outputs, model.matrices.E.shape[1]
        for name, count, what in (("noise_sigma", p, "output"), ("disturbance_sigma", q, "disturbance")):
            value = getattr(self, name)
            if isinstance(value, tuple) and len(value) != count:
                raise ScenarioError(f"expected a number or a list of {count} numbers (one per {what}), got "
                                    f"{len(value)}", field=name)
        n_ref = self.reference.n_outputs
        if n_ref is not None and n_ref != p:
            raise ScenarioError(f"a per-output reference for {n_ref} outputs, but the models have {p}",
                                field="reference")
        try:
            self.controller.check_channels(m, p)
        except AfdmpcError as exc:
            raise ScenarioError(exc.detail, field=f"controller.{exc.field}" if exc.field else "controller") from None

    def _check_controller(self) -> None:
        self._check_channels()
        settings = self.controller
        if settings.prior_mode >= self.bank.N:
            raise ScenarioError(f"controller.prior_mode: {settings.prior_mode} is not a mode index of a bank "
                                f"of {self.bank.N} modes (0 .. {self.bank.N - 1})")
        pairs = self.bank.N * (self.bank.N - 1) // 2
        if settings.weights is not None and len(settings.weights) != pairs:
            raise ScenarioError(f"controller.weights: expected one weight per pair of modes ({pairs} for "
                                f"{self.bank.N} modes), got {len(settings.weights)}")

    # ------------------------------------------------------------------ queries
    @property
    def Ts(self) -> float:
        """The sampling time (the bank's)."""
        return self.bank.Ts

    @property
    def duration(self) -> float:
        """``steps * Ts`` in seconds."""
        return self.steps * self.Ts

    @property
    def phase_samples(self) -> np.ndarray:
        """The first sample of every phase (``[0, ...]``)."""
        samples: np.ndarray = self.__dict__["_phase_samples"]
        return samples

    def phase_at(self, k: int) -> int:
        """The index of the plant phase active at sample ``k``."""
        return max(0, int(np.searchsorted(self.phase_samples, k, side="right")) - 1)

    def switch_times(self) -> tuple[float, ...]:
        """The start times (s) of the phases after the first, in order."""
        return tuple(phase.start for phase in self.plant[1:])

    def true_mode_indices(self) -> np.ndarray:
        """Index into ``bank.names`` of the true mode at each of the ``steps`` samples (-1: none)."""
        per_phase = np.array([-1 if p.true_mode is None else self.bank.names.index(p.true_mode)
                              for p in self.plant], dtype=np.int64)
        k = np.arange(self.steps)
        return per_phase[np.searchsorted(self.phase_samples, k, side="right") - 1]

    def with_(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated again), e.g. ``with_(noise_sigma=0.01)``."""
        names = [f.name for f in fields(self)]
        for key in changes:
            if key not in names:
                raise ScenarioError(f"{key}: not a field of Scenario ({_suggest(key, names)})")
        return replace(self, **changes)


# ---------------------------------------------------------------------------- TOML reading
_REQUIRED = object()


class _Reader:
    """Typed access to one TOML table, with the table's path for messages and a check of unknown keys."""

    def __init__(self, table: Any, path: str, origin: str, allowed: tuple[str, ...]):
        self.path = path
        self.origin = origin
        if not isinstance(table, Mapping):
            raise self.error(path, f"expected a table, got {_show(table)}")
        self.table = table
        for key in table:
            if key not in allowed:
                raise self.error(self.key_path(key), f"unknown key ({_suggest(key, allowed)})")

    def key_path(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, path: str, message: str) -> ScenarioError:
        return _error(path, message, self.origin)

    def raw(self, key: str, default: Any = _REQUIRED) -> Any:
        if key in self.table:
            return self.table[key]
        if default is _REQUIRED:
            raise self.error(self.key_path(key), "missing")
        return default

    def number(self, key: str, default: Any = _REQUIRED, minimum: float | None = None,
               positive: bool = False, maximum: float | None = None) -> float:
        value = self.raw(key, default)
        if value is default and key not in self.table:
            return value
        path = self.key_path(key)
        if not _is_number(value):
            raise self.error(path, f"expected a number, got {_show(value)}")
        if not _is_finite(value):
            raise self.error(path, f"expected a finite number, got {value}")
        if positive and not value > 0:
            raise self.error(path, f"must be > 0, got {value}")
        if minimum is not None and value < minimum:
            raise self.error(path, f"must be >= {minimum:g}, got {value}")
        if maximum is not None and value > maximum:
            raise self.error(path, f"must be <= {maximum:g}, got {value}")
        _check_magnitude(value, path, self.origin)
        return float(value)

    def integer(self, key: str, default: Any = _REQUIRED, minimum: int | None = None,
                maximum: int | None = None) -> int:
        value = self.raw(key, default)
        if value is default and key not in self.table:
            return value
        path = self.key_path(key)
        if not _is_integer(value):
            raise self.error(path, f"expected an integer, got {_show(value)}")
        if minimum is not None and value < minimum:
            raise self.error(path, f"must be >= {minimum}, got {int(value)}")
        if maximum is not None and value > maximum:
            raise self.error(path, f"must be <= {maximum}, got {int(value)}")
        return int(value)

    def string(self, key: str, default: Any = _REQUIRED) -> str:
        value = self.raw(key, default)
        if value is default and key not in self.table:
            return value
        if not isinstance(value, str):
            raise self.error(self.key_path(key), f"expected a string, got {_show(value)}")
        return value

    def numbers(self, key: str, default: Any = _REQUIRED, non_empty: bool = True) -> list[float]:
        value = self.raw(key, default)
        if value is default and key not in self.table:
            return value
        path = self.key_path(key)
        if not isinstance(value, list):
            raise self.error(path, f"expected a list of numbers, got {_show(value)}")
        if non_empty and not value:
            raise self.error(path, "expected a non-empty list of numbers, got []")
        for index, entry in enumerate(value):
            if not _is_number(entry) or not _is_finite(entry):
                raise self.error(f"{path}[{index}]", f"expected a finite number, got {_show(entry)}")
            _check_magnitude(entry, f"{path}[{index}]", self.origin)
        return [float(v) for v in value]

    def matrix(self, key: str, default: Any = _REQUIRED) -> list[list[float]]:
        value = self.raw(key, default)
        if value is default and key not in self.table:
            return value
        path = self.key_path(key)
        if not isinstance(value, list) or not value or not all(isinstance(row, list) for row in value):
            raise self.error(path, f"expected a matrix as a list of rows, e.g. [[0.0, 1.0], [-1.0, -0.5]], "
                                   f"got {_show(value)}")
        width = len(value[0])
        for i, row in enumerate(value):
            if len(row) != width:
                raise self.error(f"{path}[{i}]", f"expected {width} entries like row 0, got {len(row)}")
            for j, entry in enumerate(row):
                if not _is_number(entry) or not _is_finite(entry):
                    raise self.error(f"{path}[{i}][{j}]", f"expected a finite number, got {_show(entry)}")
                _check_magnitude(entry, f"{path}[{i}][{j}]", self.origin)
        return [[float(v) for v in row] for row in value]

    def vector_or_matrix(self, key: str, default: Any = _REQUIRED):
        """A list of numbers, or a column/row written as a matrix."""
        value = self.raw(key, default)
        if value is default and key not in self.table:
            return value
        if isinstance(value, list) and value and all(isinstance(row, list) for row in value):
            return self.matrix(key)
        return self.numbers(key)

    def number_or_matrix(self, key: str, default: Any = _REQUIRED) -> Any:
        """A number, or a matrix written as a list of rows (``D``, ``D_d`` of a MIMO model)."""
        value = self.raw(key, default)
        if value is default and key not in self.table:
            return value
        if isinstance(value, list):
            return self.vector_or_matrix(key)
        return self.number(key)

    def channels(self, key: str, default: Any = _REQUIRED, minimum: float | None = None,
                 maximum: float | None = None) -> Any:
        """A number (every channel) or a list of numbers (one per channel)."""
        value = self.raw(key, default)
        if value is default and key not in self.table:
            return value
        if isinstance(value, list):
            entries = self.numbers(key)
            for index, entry in enumerate(entries):
                if minimum is not None and entry < minimum:
                    raise self.error(f"{self.key_path(key)}[{index}]", f"must be >= {minimum:g}, got {entry}")
                if maximum is not None and entry > maximum:
                    raise self.error(f"{self.key_path(key)}[{index}]", f"must be <= {maximum:g}, got {entry}")
            return entries
        return self.number(key, minimum=minimum, maximum=maximum)

    def rows(self, key: str) -> Any:
        """A list of numbers, or a list of rows of numbers (one number per output in each row)."""
        value = self.raw(key)
        if isinstance(value, list) and value and any(isinstance(entry, list) for entry in value):
            path = self.key_path(key)
            for index, entry in enumerate(value):
                if not isinstance(entry, list):
                    raise self.error(f"{path}[{index}]", f"expected a list of numbers (one per output), as "
                                                         f"{path}[0] is, got {_show(entry)}")
            return self.matrix(key)
        return self.numbers(key)

    def tables(self, key: str) -> list[Any]:
        """An array of tables (``[[key]]``); empty if absent."""
        value = self.raw(key, [])
        if not isinstance(value, list) or not all(isinstance(entry, Mapping) for entry in value):
            raise self.error(self.key_path(key), f"expected an array of tables ([[{self.key_path(key)}]]), "
                                                 f"got {_show(value)}")
        return value


def _check_magnitude(value: Any, path: str, origin: str) -> None:
    if abs(value) > MAX_MAGNITUDE:
        raise _error(path, f"must be at most {MAX_MAGNITUDE:g} in magnitude, got {value}", origin)


def _where(origin: str) -> str:
    return f" (in {origin})" if origin else ""


def _error(path: str, message: str, origin: str) -> ScenarioError:
    """A :class:`ScenarioError` about the key at ``path`` (``""``: about the whole file)."""
    return ScenarioError(f"{message}{_where(origin)}", field=path or None)


def _moved(exc: AfdmpcError, origin: str) -> ScenarioError:
    """``exc`` (already re-homed) as a ScenarioError with the file's name appended."""
    return ScenarioError(f"{exc.detail}{_where(origin)}", field=exc.field)


def _rethrow(exc: AfdmpcError, path: str, origin: str, keys: Mapping[str, str]) -> ScenarioError:
    """A constructor's error re-homed under the table at ``path``.

    ``keys`` maps the constructor's argument names to the table's keys (``""``: the table
    itself).  An error about an argument the table has no key for (or about no field) is
    reported on the table as a whole, with its own text.
    """
    head = _field_head(exc.field)
    if head is not None and head in keys:
        return _moved(exc.under(path, ScenarioError, rename=dict(keys)), origin)
    return _error(path, str(exc), origin)


def _field_head(field_path: str | None) -> str | None:
    """The first name of a field's path: ``"theta"`` of ``"theta[1]"``, ``"u_min"`` of ``"u_min, u_max"``."""
    if not field_path:
        return None
    return re.split(r"[.\[,]", field_path, maxsplit=1)[0].strip()


# ---------------------------------------------------------------------------- models
def _pitch_actuator(reader: _Reader, Ts: float, name: str) -> LTIModel:
    return pitch_actuator(reader.number("zeta"), reader.number("omega"), Ts, name=name)


def _continuous_tf(reader: _Reader, Ts: float, name: str) -> LTIModel:
    return from_continuous_tf(reader.numbers("num"), reader.numbers("den"), Ts, name=name)


def _continuous_ss(reader: _Reader, Ts: float, name: str) -> LTIModel:
    return from_continuous_ss(reader.matrix("A"), reader.vector_or_matrix("B"), reader.vector_or_matrix("C"),
                              reader.number_or_matrix("D", 0.0), Ts, name=name, coordinates=_coordinates(reader))


def _discrete_tf(reader: _Reader, Ts: float, name: str) -> LTIModel:
    h_num = reader.numbers("h_num", None)
    h_den = reader.numbers("h_den", None)
    if (h_num is None) != (h_den is None):
        missing = "h_den" if h_den is None else "h_num"
        raise reader.error(reader.key_path(missing),
                           "missing (give both h_num and h_den, or neither for H = 1)")
    return from_discrete_tf(reader.numbers("num"), reader.numbers("den"), Ts, num_h=h_num, den_h=h_den,
                            name=name)


def _discrete_ss(reader: _Reader, Ts: float, name: str) -> LTIModel:
    E = reader.vector_or_matrix("E", None)
    return from_discrete_ss(reader.matrix("A"), reader.vector_or_matrix("B"), reader.vector_or_matrix("C"),
                            reader.number_or_matrix("D", 0.0), Ts, E=E, D_d=reader.number_or_matrix("D_d", 1.0),
                            name=name, coordinates=_coordinates(reader))


def _coordinates(reader: _Reader) -> str | None:
    label = reader.string("coordinates", None)
    if label == "":
        raise reader.error(reader.key_path("coordinates"), "must not be empty (leave the key out for none)")
    return label


@dataclass(frozen=True)
class _ModelType:
    keys: tuple[str, ...]
    build: Callable[[_Reader, float, str], LTIModel]
    # constructor argument names -> TOML keys, to re-raise a ModelError under the right key
    aliases: Mapping[str, str] = field(default_factory=dict)


MODEL_TYPES: dict[str, _ModelType] = {
    "pitch_actuator": _ModelType(("zeta", "omega"), _pitch_actuator, {"A": ""}),
    "continuous_tf": _ModelType(("num", "den"), _continuous_tf, {"A": ""}),
    "continuous_ss": _ModelType(("A", "B", "C", "D", "coordinates"), _continuous_ss),
    "discrete_tf": _ModelType(("num", "den", "h_num", "h_den"), _discrete_tf,
                              {"num_g": "num", "den_g": "den", "num_h": "h_num", "den_h": "h_den"}),
    "discrete_ss": _ModelType(("A", "B", "C", "D", "E", "D_d", "coordinates"), _discrete_ss),
}

# Model families a vicinity can use: name -> (constructor from Ts, the model type whose own keys
# give the nominal parameter theta, or None).
FAMILIES: dict[str, tuple[Callable[[float], ModelFamily], str | None]] = {
    "pitch_actuator": (pitch_actuator_family, "pitch_actuator"),
}


def _build_model(name: str, table: Any, Ts: float, origin: str) -> tuple[LTIModel, str]:
    path = f"models.{name}"
    if not isinstance(table, Mapping):
        raise _error(path, f"expected a table ([{path}] with a type key), got {_show(table)}", origin)
    if "type" not in table:
        types = ", ".join(repr(t) for t in MODEL_TYPES)
        raise _error(f"{path}.type", f"missing (one of {types})", origin)
    kind = table["type"]
    if not isinstance(kind, str) or kind not in MODEL_TYPES:
        raise _error(f"{path}.type",
                     f"{_show(kind)} is not a model type ({_suggest(str(kind), MODEL_TYPES)})", origin)
    spec = MODEL_TYPES[kind]
    reader = _Reader(table, path, origin, ("type", *spec.keys))
    aliases = {key: key for key in spec.keys} | dict(spec.aliases) | {"Ts": ""}
    try:
        model = spec.build(reader, Ts, name)
    except ScenarioError:
        raise
    except AfdmpcError as exc:
        raise _rethrow(exc, path, origin, aliases) from None
    except _NUMERICAL_ERRORS as exc:
        raise _error(path, _numerical(exc), origin) from None
    _check_poles(model, path, origin)
    # the smallest singular value of D_d (|D_d| of a single output)
    feedthrough = float(np.linalg.svd(model.matrices.D_d, compute_uv=False)[-1])
    if feedthrough < MIN_DISTURBANCE_FEEDTHROUGH:
        key = "D_d" if "D_d" in spec.keys else ("h_num" if "h_num" in spec.keys else "")
        shown = f"D_d = {model.D_d:.3g}" if model.is_siso else f"the smallest singular value of D_d, {feedthrough:.3g},"
        raise _error(f"{path}.{key}" if key else path,
                     f"the disturbance's direct feedthrough {shown} is below "
                     f"{MIN_DISTURBANCE_FEEDTHROUGH:g} in magnitude: H is too close to singular for "
                     "H^-1 in (2)", origin)
    return model, kind


# What numpy and scipy raise when a model's numbers are too large or too ill-conditioned.
_NUMERICAL_ERRORS = (OverflowError, FloatingPointError, ZeroDivisionError, np.linalg.LinAlgError)


def _numerical(exc: BaseException) -> str:
    return f"the model cannot be built from these numbers ({type(exc).__name__}: {exc})"


def _check_poles(model: LTIModel, path: str, origin: str) -> None:
    """Refuse a discretised model with a pole of modulus above :data:`MAX_POLE` (module docstring)."""
    try:
        with np.errstate(all="ignore"):
            radius = float(np.max(np.abs(np.linalg.eigvals(model.A))))
    except _NUMERICAL_ERRORS as exc:
        raise _error(path, _numerical(exc), origin) from None
    if not radius <= MAX_POLE:
        raise _error(path, f"a pole of the sampled model has modulus {radius:.3g} > {MAX_POLE:g} (the output "
                           f"would grow by that factor every sample; check the coefficients and Ts)", origin)


# ---------------------------------------------------------------------------- the loader
_TOP_KEYS = ("scenario", "models", "bank", "plant", "reference", "noise", "controller", "diagnosis")
_SCENARIO_KEYS = ("name", "description", "Ts", "steps", "seed", "warmup")
# the diagnosis has a table of its own, [diagnosis]
_CONTROLLER_KEYS = tuple(f.name for f in fields(ControllerSettings) if f.name != "diagnosis")
_DIAGNOSIS_KEYS = tuple(f.name for f in fields(DiagnosisSettings))


def scenario_from_dict(data: Mapping[str, Any], origin: str = "") -> Scenario:
    """A :class:`Scenario` from the parsed TOML (see the module docstring for the format).

    Parameters
    ----------
    data : mapping
        The document as :func:`tomllib.loads` returns it.
    origin : str
        Where it came from (a file name); appended to error messages and the default name.

    Raises
    ------
    ScenarioError
        On any mistake, with a message that starts with the key's path.
    """
    top = _Reader(data, "", origin, _TOP_KEYS)
    for key in ("scenario", "models", "bank", "plant"):
        top.raw(key)
    head = _Reader(data["scenario"], "scenario", origin, _SCENARIO_KEYS)
    Ts = head.number("Ts", positive=True, minimum=MIN_TS, maximum=MAX_TIME)
    default_name = Path(origin).stem if origin else "scenario"
    name = head.string("name", default_name)
    if not name:
        raise head.error("scenario.name", "must not be empty")
    description = head.string("description", "")
    steps = head.integer("steps", minimum=1, maximum=MAX_STEPS)
    seed = head.integer("seed", 0, minimum=0, maximum=MAX_SEED)
    warmup = head.number("warmup", 0.1, minimum=0.0, maximum=MAX_TIME)

    # models
    model_tables = data["models"]
    if not isinstance(model_tables, Mapping) or not model_tables:
        raise _error("models", "expected at least one [models.<name>] table", origin)
    models: dict[str, LTIModel] = {}
    model_kinds: dict[str, str] = {}
    for model_name, table in model_tables.items():
        models[model_name], model_kinds[model_name] = _build_model(model_name, table, Ts, origin)

    def model_named(value: Any, path: str) -> LTIModel:
        if not isinstance(value, str):
            raise _error(path, f"expected a model's name (a string), got {_show(value)}", origin)
        if value not in models:
            raise _error(path, f"{value!r} is not a model defined under [models] "
                               f"({_suggest(value, list(models))})", origin)
        return models[value]

    # bank
    bank_reader = _Reader(data["bank"], "bank", origin, ("modes", "vicinity"))
    mode_names = bank_reader.raw("modes")
    if not isinstance(mode_names, list) or not mode_names:
        raise _error("bank.modes", f"expected a non-empty list of model names, got {_show(mode_names)}",
                     origin)
    for index, mode_name in enumerate(mode_names):
        model_named(mode_name, f"bank.modes[{index}]")
        if mode_name in mode_names[:index]:
            raise _error(f"bank.modes[{index}]", f"{mode_name!r} is listed twice; each mode once", origin)
    vicinities: dict[str, tuple[int, Mapping[str, Any]]] = {}
    for index, table in enumerate(bank_reader.tables("vicinity")):
        path = f"bank.vicinity[{index}]"
        reader = _Reader(table, path, origin, ("mode", "family", "radius", "theta"))
        mode_name = reader.string("mode")
        if mode_name not in mode_names:
            raise _error(f"{path}.mode",
                         f"{mode_name!r} is not in bank.modes ({_suggest(mode_name, mode_names)})", origin)
        if mode_name in vicinities:
            raise _error(f"{path}.mode", f"{mode_name!r} already has a vicinity (bank.vicinity"
                                         f"[{vicinities[mode_name][0]}]); one per mode", origin)
        vicinities[mode_name] = (index, table)
    modes = []
    for mode_name in mode_names:
        if mode_name in vicinities:
            modes.append(_vicinity_mode(mode_name, *vicinities[mode_name], models, model_kinds, Ts, origin))
        else:
            modes.append(Mode(mode_name, models[mode_name]))
    try:
        bank = ModelBank(tuple(modes))
    except AfdmpcError as exc:
        raise _rethrow(exc, "bank", origin, {"modes": "modes"}) from None

    # plant
    plant_reader = _Reader(data["plant"], "plant", origin, ("x0", "phase"))
    phase_tables = plant_reader.tables("phase")
    if not phase_tables:
        raise _error("plant.phase", "missing (at least one [[plant.phase]] with start, model, true_mode)",
                     origin)
    phases = []
    for index, table in enumerate(phase_tables):
        path = f"plant.phase[{index}]"
        reader = _Reader(table, path, origin, ("start", "model", "true_mode"))
        start = reader.number("start", minimum=0.0, maximum=MAX_TIME)
        model = model_named(reader.raw("model"), f"{path}.model")
        default_true = table["model"] if table["model"] in bank.names else ""
        true_mode = reader.string("true_mode", default_true)
        if true_mode and true_mode not in bank.names:
            raise _error(f"{path}.true_mode", f"{true_mode!r} is not a mode of the bank "
                                              f"({_suggest(true_mode, bank.names)}; \"\" for none)", origin)
        phases.append(PlantPhase(start, model, true_mode or None))
    n = phases[0].model.n_states
    x0 = plant_reader.numbers("x0", [0.0] * n)
    if len(x0) != n:
        raise _error("plant.x0", f"expected {n} entries (the state dimension of the first phase's model "
                                 f"{phases[0].model.name!r}), got {len(x0)}", origin)

    reference = _reference(data.get("reference", _REQUIRED), origin)
    noise = _Reader(data.get("noise", {}), "noise", origin, ("sigma", "disturbance_sigma"))
    noise_sigma = noise.channels("sigma", 0.0, minimum=0.0)
    disturbance_sigma = noise.channels("disturbance_sigma", 0.0, minimum=0.0)
    controller = _controller(data.get("controller", {}), bank, origin)
    if "diagnosis" in data:
        controller = controller.replace(diagnosis=_diagnosis(data["diagnosis"], bank, origin))

    try:
        return Scenario(name=name, description=description, bank=bank, plant=tuple(phases), x0=np.array(x0),
                        reference=reference, steps=steps,
                        noise_sigma=tuple(noise_sigma) if isinstance(noise_sigma, list) else noise_sigma,
                        disturbance_sigma=(tuple(disturbance_sigma) if isinstance(disturbance_sigma, list)
                                           else disturbance_sigma),
                        seed=seed, controller=controller, warmup=warmup)
    except ScenarioError as exc:
        raise _error(_toml_path(exc.field), exc.detail, origin) from None


def _toml_path(field_path: str | None) -> str:
    """The TOML key's path of a :class:`Scenario` field's path (``plant[1].start`` -> ``plant.phase[1].start``)."""
    if not field_path:
        return ""
    match = re.fullmatch(r"plant\[(\d+)\](.*)", field_path)
    if match:
        return f"plant.phase[{match.group(1)}]{match.group(2)}"
    return _FIELD_TO_TOML.get(field_path, field_path)


def _vicinity_mode(mode_name: str, index: int, table: Mapping[str, Any], models: Mapping[str, LTIModel],
                   model_kinds: Mapping[str, str], Ts: float, origin: str) -> Mode:
    path = f"bank.vicinity[{index}]"
    reader = _Reader(table, path, origin, ("mode", "family", "radius", "theta"))
    family_name = reader.string("family")
    if family_name not in FAMILIES:
        raise _error(f"{path}.family",
                     f"{family_name!r} is not a model family ({_suggest(family_name, FAMILIES)})", origin)
    make_family, own_type = FAMILIES[family_name]
    radius = reader.number("radius", minimum=0.0)
    family = make_family(Ts)
    model = models[mode_name]
    theta = reader.numbers("theta", None)
    if theta is None:
        if model_kinds[mode_name] != own_type or model.theta is None:
            names = ", ".join(family.parameter_names)
            raise _error(f"{path}.theta", f"missing: the model {mode_name!r} is not of type {own_type!r}, "
                                          f"so give the nominal parameter theta = [{names}]", origin)
        theta = list(model.theta)
    if len(theta) != family.n_parameters:
        raise _error(f"{path}.theta", f"expected {family.n_parameters} entries "
                                      f"[{', '.join(family.parameter_names)}], got {len(theta)}", origin)
    try:
        mode = Mode.vicinity(mode_name, family, theta, radius)
    except AfdmpcError as exc:
        raise _rethrow(exc, path, origin, {"radius": "radius", "theta": "theta", "zeta": "theta",
                                           "omega": "theta", "A": "theta"}) from None
    except _NUMERICAL_ERRORS as exc:
        raise _error(f"{path}.theta", _numerical(exc), origin) from None
    _check_poles(mode.model, f"{path}.theta", origin)
    return mode


def _reference(table: Any, origin: str) -> Reference:
    if table is _REQUIRED:
        raise _error("reference", "missing (e.g. [reference] kind = \"constant\", value = 1.0)", origin)
    if not isinstance(table, Mapping):
        raise _error("reference", f"expected a table, got {_show(table)}", origin)
    kind = table.get("kind", _REQUIRED)
    if kind is _REQUIRED:
        raise _error("reference.kind", "missing (one of " + ", ".join(repr(k) for k in REFERENCE_KINDS) + ")",
                     origin)
    if not isinstance(kind, str) or kind not in REFERENCE_KINDS:
        raise _error("reference.kind", f"{_show(kind)} is not a reference kind "
                                       f"({_suggest(str(kind), REFERENCE_KINDS)})", origin)
    keys = _REFERENCE_FIELDS[kind]
    for key in table:
        owners = [k for k, fields_ in _REFERENCE_FIELDS.items() if key in fields_ and k != kind]
        if key != "kind" and key not in keys and owners:
            raise _error(f"reference.{key}", f"not used by a {kind!r} reference (it belongs to "
                                             f"{owners[0]!r}; {kind!r} takes: {', '.join(keys)})", origin)
    reader = _Reader(table, "reference", origin, ("kind", *keys))
    parameters: dict[str, Any]
    if kind == "constant":
        parameters = {"value": reader.channels("value")}
    elif kind == "steps":
        parameters = {"times": reader.numbers("times"), "levels": reader.rows("levels")}
        for index, time in enumerate(parameters["times"]):
            if time > MAX_TIME:
                raise _error(f"reference.times[{index}]", f"must be <= {MAX_TIME:g}, got {time}", origin)
    elif kind == "sine":
        parameters = {"amplitude": reader.channels("amplitude"),
                      "frequency": reader.channels("frequency", minimum=-MAX_FREQUENCY, maximum=MAX_FREQUENCY),
                      "phase": reader.channels("phase", 0.0), "offset": reader.channels("offset", 0.0)}
    else:
        parameters = {"samples": reader.rows("samples")}
    try:
        return Reference(kind=kind, **parameters)
    except ScenarioError as exc:
        raise _rethrow(exc, "reference", origin, {key: key for key in keys}) from None


def _controller(table: Any, bank: ModelBank, origin: str) -> ControllerSettings:
    reader = _Reader(table, "controller", origin, _CONTROLLER_KEYS)
    values = dict(reader.table)
    for key, value in values.items():
        limit = MAX_SEED if key == "seed" else MAX_MAGNITUDE
        if _is_number(value) and _is_finite(value) and abs(value) > limit:
            raise _error(f"controller.{key}", f"must be at most {limit:g} in magnitude, got {value}", origin)
        if isinstance(value, list):  # a per-channel setting (u_min = [..], ...)
            for index, entry in enumerate(value):
                if _is_number(entry) and _is_finite(entry) and abs(entry) > limit:
                    raise _error(f"controller.{key}[{index}]", f"must be at most {limit:g} in magnitude, got "
                                                               f"{entry}", origin)
    if "weights" in values:
        values["weights"] = tuple(reader.numbers("weights"))
    prior = values.get("prior_mode")
    if isinstance(prior, str):
        if prior not in bank.names:
            raise _error("controller.prior_mode", f"{prior!r} is not a mode of the bank "
                                                  f"({_suggest(prior, bank.names)})", origin)
        values["prior_mode"] = bank.names.index(prior)
    try:
        return ControllerSettings(**values)
    except AfdmpcError as exc:
        field_path, detail = exc.field, exc.detail
        if field_path is None:
            field_path, detail = _settings_field(detail)
        if _field_head(field_path) in _CONTROLLER_KEYS:
            raise _moved(ScenarioError(detail, field=field_path).under("controller"), origin) from None
        raise _error("controller", str(exc), origin) from None
    except (TypeError, ValueError, ArithmeticError) as exc:  # a settings check that let a value through unconverted
        raise _error("controller", f"invalid settings ({type(exc).__name__}: {exc})", origin) from None


def _diagnosis(table: Any, bank: ModelBank, origin: str) -> DiagnosisSettings:
    """The ``[diagnosis]`` table: any field of :class:`~afdmpc.diagnosis.DiagnosisSettings`."""
    reader = _Reader(table, "diagnosis", origin, _DIAGNOSIS_KEYS)
    values = dict(reader.table)
    for key, value in values.items():
        if _is_number(value) and _is_finite(value) and abs(value) > MAX_MAGNITUDE:
            raise _error(f"diagnosis.{key}", f"must be at most {MAX_MAGNITUDE:g} in magnitude, got {value}", origin)
    initial = values.get("initial_mode")
    if isinstance(initial, str):
        if initial not in bank.names:
            raise _error("diagnosis.initial_mode", f"{initial!r} is not a mode of the bank "
                                                   f"({_suggest(initial, bank.names)})", origin)
        values["initial_mode"] = bank.names.index(initial)
    if isinstance(values.get("initial_mode"), int) and not 0 <= values["initial_mode"] < bank.N:
        raise _error("diagnosis.initial_mode", f"{values['initial_mode']} is not a mode index of a bank of "
                                               f"{bank.N} modes (0 .. {bank.N - 1})", origin)
    try:
        return DiagnosisSettings(**values)
    except AfdmpcError as exc:
        if exc.field is not None and _field_head(exc.field) in _DIAGNOSIS_KEYS:
            raise _moved(ScenarioError(exc.detail, field=exc.field).under("diagnosis"), origin) from None
        raise _error("diagnosis", str(exc), origin) from None
    except (TypeError, ValueError, ArithmeticError) as exc:
        raise _error("diagnosis", f"invalid settings ({type(exc).__name__}: {exc})", origin) from None


def _settings_field(detail: str) -> tuple[str | None, str]:
    """The fields of a settings error that names several of them (``"u_min, u_max: need ..."``).

    An :class:`~afdmpc.errors.AfdmpcError` splits off a single field's name on its own; an error
    about a pair of fields that was raised without ``field=`` keeps the pair in its detail.
    """
    names, sep, rest = detail.partition(": ")
    if sep and all(name.strip() in _CONTROLLER_KEYS for name in names.split(",")):
        return names, rest
    return None, detail


# ---------------------------------------------------------------------------- entry points
def loads_scenario(text: str, origin: str = "") -> Scenario:
    """A :class:`Scenario` from TOML text (see the module docstring for the format)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        # tomllib's messages end with "(at line L, column C)".
        raise ScenarioError(f"TOML syntax error: {exc}", field=origin or "<string>") from None
    return scenario_from_dict(data, origin)


def _builtin_files() -> dict[str, Any]:
    folder = resources.files("afdmpc") / "scenarios"
    return {entry.name[: -len(".toml")]: entry for entry in folder.iterdir() if entry.name.endswith(".toml")}


@functools.cache
def _builtin_descriptions() -> tuple[tuple[str, str], ...]:
    out = []
    for name, entry in sorted(_builtin_files().items()):
        data = tomllib.loads(entry.read_text(encoding="utf-8"))
        out.append((name, data.get("scenario", {}).get("description", "")))
    return tuple(out)


def builtin_scenarios() -> dict[str, str]:
    """The built-in scenarios: name -> description (files ``afdmpc/scenarios/*.toml``)."""
    return dict(_builtin_descriptions())


def load_scenario(source: str | os.PathLike[str]) -> Scenario:
    """Load a scenario: a built-in name (see :func:`builtin_scenarios`) or a path to a TOML file.

    Raises
    ------
    ScenarioError
        When ``source`` is neither, or the file is malformed (the message starts with the key's path).
    """
    builtins = _builtin_files()
    if isinstance(source, str) and source in builtins:
        return loads_scenario(builtins[source].read_text(encoding="utf-8"), origin=f"{source}.toml")
    path = Path(source)
    if not path.is_file():
        raise ScenarioError(f"neither a built-in scenario ({_suggest(str(source), sorted(builtins))}) "
                            "nor an existing TOML file", field=str(source))
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"cannot read the file ({exc})", field=str(source)) from None
    return loads_scenario(text, origin=str(path))
