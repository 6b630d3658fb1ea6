"""The spec of a campaign (:class:`CampaignSpec`) and the parameters of one run (:class:`RunParams`)."""

from __future__ import annotations

import functools
import hashlib
import math
import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import SettingsError
from ..io import to_jsonable
from ..settings import ControllerKind

__all__ = ["CampaignSpec", "RunParams", "Group", "CURVES", "run_key", "STATISTICS", "REPRODUCE_NOISE",
           "REPRODUCE_CONTROLLERS", "REPRODUCE_RUNS"]

STATISTICS: dict[str, Callable[..., Any]] = {"median": np.median, "mean": np.mean}

# The noise levels, controllers and run count of `afdmpc reproduce`'s campaign (reproduce_campaign).
REPRODUCE_NOISE = (0.002, 0.005, 0.01)
REPRODUCE_CONTROLLERS = ("plain", "dithered", "discriminating")
REPRODUCE_RUNS = 40


def float_tuple(name: str, values: Any, minimum: float = 0.0, allow_empty: bool = False) -> tuple[float, ...]:
    """A tuple of distinct finite numbers ``>= minimum`` (errors name ``name``)."""
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        raise SettingsError(f"expected a sequence of numbers, got {values!r}", field=name)
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise SettingsError(f"expected numbers, got {v!r}", field=name)
        v = float(v)
        if not math.isfinite(v) or v < minimum:
            raise SettingsError(f"every value must be finite and >= {minimum:g}, got {v!r}", field=name)
        out.append(v)
    if not out and not allow_empty:
        raise SettingsError("needs at least one value", field=name)
    if len(set(out)) != len(out):
        raise SettingsError(f"values must be distinct, got {out}", field=name)
    return tuple(out)


#: Most runs per controller and noise level (every run is a row of results.csv): a limit checked
#: before the campaign lists its runs.
MAX_RUNS = 1_000_000


def integer(name: str, value: Any, minimum: int, maximum: int | None = None) -> int:
    """An integer in ``[minimum, maximum]`` (a float with an integer value is accepted; errors name ``name``)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or isinstance(value, np.timedelta64):
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            value = int(value)
        else:
            raise SettingsError(f"expected an integer, got {value!r}", field=name)
    if value < minimum:
        raise SettingsError(f"must be at least {minimum}, got {value}", field=name)
    if maximum is not None and value > maximum:
        raise SettingsError(f"must be at most {maximum} (the documented limit), got {value}", field=name)
    return int(value)


def builtin_text(name: str) -> str | None:
    """The TOML text of a built-in scenario, or None when ``name`` is not one."""
    if "/" in name or "\\" in name or not name:
        return None
    entry = resources.files("afdmpc") / "scenarios" / f"{name}.toml"
    if not entry.is_file():
        return None
    return entry.read_text(encoding="utf-8")


@functools.lru_cache(maxsize=8)
def load(scenario: str, text: str | None):
    """The scenario of a run: a built-in by name, or parsed from the TOML text shipped with the run."""
    from ..scenario import load_scenario, loads_scenario

    return load_scenario(scenario) if text is None else loads_scenario(text, origin=scenario)


def fault_free_scenario(scenario):
    """The scenario with its first plant phase only: no switch, nothing to detect."""
    return scenario if len(scenario.plant) == 1 else scenario.with_(plant=tuple(scenario.plant[:1]))


AUTO = "auto"


def auto_rho_supported() -> bool:
    """True when the controller settings accept ``rho_j="auto"``."""
    from ..settings import ControllerSettings

    try:
        auto: Any = AUTO
        ControllerSettings(kind=ControllerKind.DISCRIMINATING, rho_j=auto)
    except (SettingsError, TypeError, ValueError):
        return False
    return True


def rho_tuple(values: Any) -> tuple[float | str, ...]:
    """The rho_J values of a spec: distinct numbers ``>= 0``, or ``"auto"`` where the settings accept it."""
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        raise SettingsError(f"expected a sequence of numbers or 'auto', got {values!r}", field="rho_j")
    values = list(values)
    autos = [v for v in values if isinstance(v, str) and v.strip().lower() == AUTO]
    numbers = float_tuple("rho_j", [v for v in values if not (isinstance(v, str) and v.strip().lower() == AUTO)],
                          allow_empty=True)
    if autos and not auto_rho_supported():
        raise SettingsError("'auto' (rho_J chosen from the models) is not available in this version; give numbers "
                            ">= 0", field="rho_j")
    if len(autos) > 1:
        raise SettingsError("'auto' given more than once", field="rho_j")
    out: list[float | str] = []
    numbers_iter = iter(numbers)
    for v in values:
        out.append(AUTO if isinstance(v, str) and v.strip().lower() == AUTO else next(numbers_iter))
    return tuple(out)


def budget_supported() -> bool:
    """True when the controller settings have an ``excitation_budget`` (the budget of ``rho_j="auto"``)."""
    from ..settings import ControllerSettings

    return "excitation_budget" in {f.name for f in fields(ControllerSettings)}


def diagnosis_mapping(value: Any) -> dict[str, Any]:
    """The diagnosis settings of a spec as a plain dict of :class:`~afdmpc.diagnosis.DiagnosisSettings` fields.

    Accepts None (the defaults), a DiagnosisSettings, or a mapping of some of its fields; the
    values are checked by DiagnosisSettings (errors name ``diagnosis.<field>``).  Only the fields
    given (or differing from the default) are kept, so that ``campaign.json`` records what the
    user chose.
    """
    from ..diagnosis import DiagnosisSettings

    if value is None:
        return {}
    if isinstance(value, DiagnosisSettings):
        default = DiagnosisSettings().as_dict()
        return {k: v for k, v in value.as_dict().items() if v != default[k]}
    if not isinstance(value, Mapping):
        raise SettingsError(f"expected a mapping of diagnosis settings or DiagnosisSettings, got {value!r}",
                            field="diagnosis")
    known = {f.name for f in fields(DiagnosisSettings)}
    for key in value:
        if key not in known:
            raise SettingsError(f"not a diagnosis setting (known: {', '.join(sorted(known))})",
                                field=f"diagnosis.{key}")
    try:
        checked = DiagnosisSettings(**dict(value)).as_dict()
    except SettingsError as exc:
        raise exc.under("diagnosis") from None
    return {k: checked[k] for k in sorted(value)}


def merged_diagnosis(scenario, overrides: Mapping[str, Any] | Iterable[tuple[str, Any]]):
    """:class:`~afdmpc.diagnosis.DiagnosisSettings` of a run: the scenario controller's (where the
    settings have a ``diagnosis``), else the defaults, with ``overrides`` applied."""
    from ..diagnosis import DiagnosisSettings

    base = getattr(scenario.controller, "diagnosis", None)
    values = base.as_dict() if isinstance(base, DiagnosisSettings) else {}
    return DiagnosisSettings(**{**values, **dict(overrides)})


def run_key(controller: str, rho_j: float | str | None, noise: float, run: int, *,
            amplitude: float | None = None, budget: float | None = None, floor: float | None = None) -> str:
    """The stable key of a run, e.g. ``discriminating/rho_j=default/noise=0.005/run=3``.

    A run of the dither sweep has ``dithered/amplitude=0.1/...``, a run of ``rho_j="auto"`` with
    an excitation budget ``discriminating/rho_j=auto/budget=0.5/...``, with a probing floor
    ``discriminating/rho_j=auto/floor=0.25/...``.
    """
    parts = [str(controller)]
    if controller == ControllerKind.DISCRIMINATING.value:
        text = "default" if rho_j is None else (AUTO if rho_j == AUTO else repr(float(rho_j)))
        parts.append("rho_j=" + text)
        if budget is not None:
            parts.append(f"budget={float(budget)!r}")
        if floor is not None:
            parts.append(f"floor={float(floor)!r}")
    if controller == ControllerKind.DITHERED.value and amplitude is not None:
        parts.append(f"amplitude={float(amplitude)!r}")
    parts += [f"noise={float(noise)!r}", f"run={int(run)}"]
    return "/".join(parts)


#: The trade-off curves a run can belong to (column ``curve`` of the results): the plain point, the
#: tuned dither (a point of the dither curve), the dither sweep over its amplitude, constant rho_J
#: over its value, ``rho_j="auto"`` over its probing floor (``auto``; a point without one) and
#: over its excitation budget where it has a budget and no floor (``auto-budget``).  Other
#: controllers are points named after themselves.
CURVES = ("plain", "dithered", "dither", "rho_j", "auto", "auto-budget")


@dataclass(frozen=True)
class Group:
    """One set of runs of a campaign (one per noise level): a controller with one setting.

    Attributes
    ----------
    controller
        The controller kind.
    rho_j
        rho_J of the discriminating controller (a number, ``"auto"`` or None: the scenario's).
    amplitude
        The dither amplitude of a run of the dither sweep (None: the tuned or given amplitude).
    budget
        The excitation budget of ``rho_j="auto"`` (None: none).
    floor
        The probing floor of ``rho_j="auto"``, a share of ``rho_j_max`` (None: none).
    """

    controller: str
    rho_j: float | str | None = None
    amplitude: float | None = None
    budget: float | None = None
    floor: float | None = None

    @property
    def curve(self) -> str:
        """The trade-off curve of the group (:data:`CURVES`)."""
        if self.controller == ControllerKind.DISCRIMINATING.value:
            if self.rho_j != AUTO:
                return "rho_j"
            return "auto-budget" if self.budget is not None and self.floor is None else "auto"
        if self.controller == ControllerKind.DITHERED.value:
            return "dithered" if self.amplitude is None else "dither"
        return self.controller


@dataclass(frozen=True)
class RunParams:
    """Everything one run needs, sent to the worker that executes it (:func:`~afdmpc.campaign.run_one`).

    Attributes
    ----------
    key
        The run's stable key (:func:`run_key`).
    scenario, scenario_text
        The scenario's name or path, and its TOML text (None for a built-in: loaded by name).
    controller
        The controller kind (a value of :class:`afdmpc.settings.ControllerKind`).
    rho_j
        rho_J of the discriminating controller (a number, or ``"auto"``); None: the scenario's.
    noise
        Measurement-noise standard deviation.
    run, seed
        The run index ``i`` and its seed ``spec.seed + i``.
    steps
        Samples; None: the scenario's.
    dither_amplitude, dither_kind
        The dither of the dithered controller (0 for the others).
    n_draws
        Draws of Algorithm 1; None: the scenario's.
    campaign_run
        A pilot run of the dither tuning that is also a campaign run (stored in the results).
    curve
        The trade-off curve of the run's group (:data:`CURVES`; empty: from the controller).
    excitation_budget
        The excitation budget of ``rho_j="auto"`` (None: none).
    excitation_floor
        The probing floor of ``rho_j="auto"`` (None: none).
    diagnosis
        The diagnosis settings (pairs of :class:`~afdmpc.diagnosis.DiagnosisSettings` field and
        value; empty: the defaults).
    fault_free
        Run the scenario's first plant phase only (no switch).

    For code written against the run dicts of earlier versions, ``params["key"]`` reads a field.
    """

    key: str
    scenario: str
    scenario_text: str | None
    controller: str
    rho_j: float | str | None
    noise: float
    run: int
    seed: int
    steps: int | None = None
    dither_amplitude: float = 0.0
    dither_kind: str = "prbs"
    n_draws: int | None = None
    campaign_run: bool = False
    curve: str = ""
    excitation_budget: float | None = None
    excitation_floor: float | None = None
    diagnosis: tuple[tuple[str, Any], ...] = ()
    fault_free: bool = False

    def __getitem__(self, name: str) -> Any:
        if name not in _RUN_FIELDS:
            raise KeyError(name)
        return getattr(self, name)

    def get(self, name: str, default: Any = None) -> Any:
        return getattr(self, name) if name in _RUN_FIELDS else default

    def keys(self) -> Iterator[str]:
        return iter(_RUN_FIELDS)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_mapping(cls, params: RunParams | Mapping[str, Any]) -> RunParams:
        """A RunParams from a run dict (the keys of its fields; unknown keys are ignored)."""
        if isinstance(params, RunParams):
            return params
        missing = [n for n in ("key", "scenario", "controller", "noise", "run", "seed") if n not in params]
        if missing:
            raise SettingsError(f"missing {', '.join(missing)}", field="params")
        return cls(**{n: params[n] for n in _RUN_FIELDS if n in params})


_RUN_FIELDS = tuple(f.name for f in fields(RunParams))


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign runs (checked at construction; errors name the field).

    Attributes
    ----------
    scenario
        A built-in scenario name (see :func:`afdmpc.scenario.builtin_scenarios`) or a TOML file.
        A file's text is sent to the workers, so a remote cluster need not see the file.  A
        scenario without a fault phase (one plant phase) is fine: its runs have nothing to detect
        and measure false alarms and tracking.
    runs
        Runs per controller (and rho_J) and noise level, ``>= 1``.
    noise
        Measurement-noise standard deviations, distinct, ``>= 0``.
    controllers
        Controller kinds (``plain``, ``dithered``, ``discriminating``, ``hard-next``, ...), distinct.
    rho_j
        Values of rho_J for the discriminating controller, one set of runs each; empty: the
        scenario's rho_J (by default the paper's ``gamma_bar_1**2``).  ``"auto"`` is accepted
        where the controller settings accept it.
    seed
        Run ``i`` uses the seed ``seed + i`` (noise, disturbance and the controller's draws).
    steps
        Samples per run; None: the scenario's.
    dither
        Dither amplitude of the dithered controller; None: tuned per noise level (see
        :mod:`afdmpc.campaign.tuning`).
    dither_kind
        ``"prbs"`` or ``"gaussian"``.
    n_draws
        Draws of Algorithm 1 for the nonconvex controllers; None: the scenario's.
    pilot_runs, tune_iterations
        Pilot runs per noise level and bisection steps of the dither tuning.
    tune_statistic
        ``"median"`` (default) or ``"mean"``: the statistic of the pilot runs' tracking costs that
        the tuning matches.
    diagnosis
        Settings of the diagnosis that declares the modes the metrics judge: a mapping of some
        fields of :class:`~afdmpc.diagnosis.DiagnosisSettings` (e.g. ``{"false_alarm_mtbf": 1e4}``)
        that override the scenario's (its ``[diagnosis]`` table where the scenario has one, else
        the defaults), or a DiagnosisSettings; empty or None: the scenario's.  The controller runs
        the diagnosis with them where it runs one in the loop; otherwise the run's diagnosis is
        replayed from its trajectory (:func:`afdmpc.diagnosis.diagnose`): the same decisions.
    excitation_budget
        The excitation budget of every ``rho_j="auto"`` run when ``budgets`` is empty (the
        controller setting ``excitation_budget``); None: the scenario's.
    excitation_floor
        The probing floor of every ``rho_j="auto"`` run when ``floors`` is empty (the controller
        setting ``excitation_floor``, a share of ``rho_j_max`` in ``(0, 1]``); None: the scenario's.
    dither_amplitudes
        A sweep of the dithered controller over its amplitude, one set of runs per value (in
        addition to the tuned or given amplitude ``dither``); needs ``"dithered"`` among the
        controllers.  The points of the dither curve of the trade-off plots.
    budgets
        A sweep of ``rho_j="auto"`` over its excitation budget (the controller setting
        ``excitation_budget``), one set of runs per value instead of one unbudgeted set; needs
        ``"auto"`` in ``rho_j``.  The points of the auto curve of the trade-off plots (unless
        ``floors`` is given).
    floors
        A sweep of ``rho_j="auto"`` over its probing floor (the controller setting
        ``excitation_floor``), one set of runs per value; needs ``"auto"`` in ``rho_j``.  The
        points of the auto curve of the trade-off plots.  Not together with ``budgets``.
    fault_free
        Run only the scenario's first plant phase (a fault-free run: it measures false alarms
        and tracking).  With ``steps``, a campaign of long fault-free runs of any scenario.
    """

    scenario: str
    runs: int
    noise: tuple[float, ...] = (0.005,)
    controllers: tuple[str, ...] = REPRODUCE_CONTROLLERS
    rho_j: tuple[float | str, ...] = ()
    seed: int = 0
    steps: int | None = None
    dither: float | None = None
    dither_kind: str = "prbs"
    n_draws: int | None = None
    diagnosis: Mapping[str, Any] | None = None
    excitation_budget: float | None = None
    excitation_floor: float | None = None
    pilot_runs: int = 8
    tune_iterations: int = 12
    tune_statistic: str = "median"
    dither_amplitudes: tuple[float, ...] = ()
    budgets: tuple[float, ...] = ()
    floors: tuple[float, ...] = ()
    fault_free: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        scenario: Any = self.scenario
        if isinstance(scenario, os.PathLike):
            scenario = os.fspath(scenario)
        if not isinstance(scenario, str) or not scenario:
            raise SettingsError(f"expected a built-in scenario name or a TOML path, got {scenario!r}",
                                field="scenario")
        if builtin_text(scenario) is None and not Path(scenario).is_file():
            from ..scenario import builtin_scenarios

            known = ", ".join(sorted(builtin_scenarios()))
            raise SettingsError(f"{scenario!r} is neither a built-in scenario ({known}) nor an existing "
                                f"TOML file", field="scenario")
        set_(self, "scenario", scenario)
        set_(self, "runs", integer("runs", self.runs, 1, MAX_RUNS))
        set_(self, "noise", float_tuple("noise", self.noise))
        controllers: Any = self.controllers
        if isinstance(controllers, str) or not isinstance(controllers, Iterable):
            raise SettingsError(f"expected a sequence of controller names, got {controllers!r}",
                                field="controllers")
        names: list[str] = []
        allowed = ", ".join(repr(k.value) for k in ControllerKind)
        for c in controllers:
            try:
                names.append(ControllerKind(c).value)
            except ValueError:
                raise SettingsError(f"{c!r} is not one of {allowed}", field="controllers") from None
        if not names:
            raise SettingsError("needs at least one controller", field="controllers")
        if len(set(names)) != len(names):
            raise SettingsError(f"names must be distinct, got {names}", field="controllers")
        set_(self, "controllers", tuple(names))
        set_(self, "rho_j", rho_tuple(self.rho_j))
        set_(self, "seed", integer("seed", self.seed, 0))
        if self.steps is not None:
            set_(self, "steps", integer("steps", self.steps, 1))
        if self.dither is not None:
            d: Any = self.dither
            if isinstance(d, bool) or not isinstance(d, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(d) or d < 0:
                raise SettingsError(f"expected a finite amplitude >= 0 or None (tuned), got {d!r}", field="dither")
            set_(self, "dither", float(d))
        if self.dither_kind not in ("prbs", "gaussian"):
            raise SettingsError(f"{self.dither_kind!r} is not 'prbs' or 'gaussian'", field="dither_kind")
        if self.n_draws is not None:
            set_(self, "n_draws", integer("n_draws", self.n_draws, 0))
        set_(self, "pilot_runs", integer("pilot_runs", self.pilot_runs, 1))
        set_(self, "tune_iterations", integer("tune_iterations", self.tune_iterations, 0))
        if self.tune_statistic not in STATISTICS:
            raise SettingsError(f"{self.tune_statistic!r} is not 'median' or 'mean'", field="tune_statistic")
        set_(self, "diagnosis", diagnosis_mapping(self.diagnosis))
        set_(self, "dither_amplitudes", float_tuple("dither_amplitudes", self.dither_amplitudes, allow_empty=True))
        if self.dither_amplitudes and ControllerKind.DITHERED.value not in self.controllers:
            raise SettingsError("a sweep of dither amplitudes needs 'dithered' among the controllers",
                                field="dither_amplitudes")
        set_(self, "budgets", float_tuple("budgets", self.budgets, allow_empty=True))
        if any(b <= 0 for b in self.budgets):
            raise SettingsError(f"every budget must be positive, got {list(self.budgets)}", field="budgets")
        if self.budgets:
            if AUTO not in self.rho_j or ControllerKind.DISCRIMINATING.value not in self.controllers:
                raise SettingsError("a sweep of excitation budgets needs 'auto' in rho_j and 'discriminating' "
                                    "among the controllers", field="budgets")
            if not budget_supported():
                raise SettingsError("the controller settings have no excitation_budget in this version",
                                    field="budgets")
        if self.excitation_budget is not None:
            b: Any = self.excitation_budget
            if isinstance(b, bool) or not isinstance(b, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(b) or b <= 0:
                raise SettingsError(f"expected a positive finite number or None, got {b!r}", field="excitation_budget")
            if not budget_supported():
                raise SettingsError("the controller settings have no excitation_budget in this version",
                                    field="excitation_budget")
            set_(self, "excitation_budget", float(b))
        set_(self, "floors", float_tuple("floors", self.floors, allow_empty=True))
        if any(not 0.0 < f <= 1.0 for f in self.floors):
            raise SettingsError(f"every floor must be in (0, 1] (a share of rho_j_max), got {list(self.floors)}",
                                field="floors")
        if self.floors:
            if AUTO not in self.rho_j or ControllerKind.DISCRIMINATING.value not in self.controllers:
                raise SettingsError("a sweep of probing floors needs 'auto' in rho_j and 'discriminating' "
                                    "among the controllers", field="floors")
            if self.budgets:
                raise SettingsError("sweep either the excitation budget or the probing floor of auto, not both",
                                    field="floors")
        if self.excitation_floor is not None:
            f: Any = self.excitation_floor
            if isinstance(f, bool) or not isinstance(f, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(f) or not 0.0 < f <= 1.0:
                raise SettingsError(f"expected a number in (0, 1] or None, got {f!r}", field="excitation_floor")
            set_(self, "excitation_floor", float(f))
        if not isinstance(self.fault_free, (bool, np.bool_)):
            raise SettingsError(f"expected True or False, got {self.fault_free!r}", field="fault_free")
        set_(self, "fault_free", bool(self.fault_free))

    # ------------------------------------------------------------------ derived
    def as_dict(self) -> dict[str, Any]:
        """The spec as plain JSON types (what ``campaign.json`` stores)."""
        return to_jsonable({f.name: getattr(self, f.name) for f in fields(self)})

    @property
    def rho_values(self) -> tuple[float | str | None, ...]:
        """rho_J values of the discriminating controller (None: the scenario's default)."""
        return self.rho_j if self.rho_j else (None,)

    @property
    def needs_tuning(self) -> bool:
        return "dithered" in self.controllers and self.dither is None

    def diagnosis_settings(self, scenario=None):
        """The diagnosis settings of the runs: the scenario's, overridden by ``diagnosis``."""

        scenario = self.load_scenario() if scenario is None else scenario
        return merged_diagnosis(scenario, self.diagnosis or {})

    def scenario_text(self) -> str | None:
        """The TOML text sent to the workers (None for a built-in scenario: they load it by name)."""
        if builtin_text(self.scenario) is not None:
            return None
        return Path(self.scenario).read_text(encoding="utf-8")

    def scenario_hash(self) -> str:
        """SHA-256 of the scenario's TOML text (a changed file makes a resume refuse)."""
        text = builtin_text(self.scenario)
        if text is None:
            text = Path(self.scenario).read_text(encoding="utf-8")
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    def load_scenario(self):
        """The scenario of the runs (:class:`afdmpc.scenario.Scenario`; its first phase only when ``fault_free``)."""
        scenario = load(self.scenario, self.scenario_text())
        return fault_free_scenario(scenario) if self.fault_free else scenario

    def groups(self) -> list[Group]:
        """Every set of runs (:class:`Group`), in the canonical order: controllers as given; the
        discriminating controller per rho_J (``"auto"`` per budget); the dithered controller at its
        tuned (or given) amplitude, then per amplitude of the sweep."""
        out: list[Group] = []
        for c in self.controllers:
            if c == ControllerKind.DISCRIMINATING.value:
                for r in self.rho_values:
                    if r != AUTO:
                        out.append(Group(c, r))
                        continue
                    budgets = self.budgets or (self.excitation_budget,)
                    floors = self.floors or (self.excitation_floor,)
                    out.extend(Group(c, r, budget=b, floor=f) for b in budgets for f in floors)
            elif c == ControllerKind.DITHERED.value:
                out.append(Group(c))
                out.extend(Group(c, amplitude=a) for a in self.dither_amplitudes)
            else:
                out.append(Group(c))
        return out

    def run_list(self, dither_amplitudes: Mapping[float, float] | None = None) -> list[RunParams]:
        """The parameters of every run, in the canonical order (controller, rho_J, noise, run).

        ``dither_amplitudes`` maps each noise level to the dithered controller's amplitude
        (required when ``"dithered"`` is among the controllers).
        """
        text = self.scenario_text()
        out = []
        for group in self.groups():
            for noise in self.noise:
                amplitude = 0.0
                if group.amplitude is not None:
                    amplitude = group.amplitude
                elif group.controller == ControllerKind.DITHERED.value:
                    if dither_amplitudes is None or noise not in dither_amplitudes:
                        raise SettingsError(f"no amplitude for the noise level {noise!r}", field="dither")
                    amplitude = float(dither_amplitudes[noise])
                for i in range(self.runs):
                    out.append(self.params(group.controller, group.rho_j, noise, i, amplitude, text, group=group))
        return out

    def params(self, controller: str, rho: float | str | None, noise: float, run: int, amplitude: float,
               text: str | None, campaign_run: bool = False, group: Group | None = None) -> RunParams:
        """The parameters of one run (``group``: its set of runs; default: the controller's plain one)."""
        group = Group(controller, rho) if group is None else group
        return RunParams(
            key=run_key(controller, rho, noise, run, amplitude=group.amplitude, budget=group.budget,
                        floor=group.floor),
            scenario=self.scenario, scenario_text=text,
            controller=controller, rho_j=rho, noise=float(noise), run=int(run), seed=self.seed + int(run),
            steps=self.steps, dither_amplitude=float(amplitude), dither_kind=self.dither_kind,
            n_draws=self.n_draws, campaign_run=campaign_run, curve=group.curve, excitation_budget=group.budget,
            excitation_floor=group.floor,
            diagnosis=tuple((self.diagnosis or {}).items()), fault_free=self.fault_free,
        )
