"""The ``afdmpc`` command line: parse, call the library, write files.

Every failure is one line on stderr (``afdmpc: error: ...``) with a non-zero exit code and no
traceback (``--traceback`` shows it): a user's mistake (exit 2), a missing optional extra (the
message names it), a file system error, an interrupt (``afdmpc: interrupted``, exit 130) and
running out of memory; anything else is reported as an internal error, with a request to report it.
"""

from __future__ import annotations

import argparse
import math
import sys
import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from .errors import AfdmpcError, SettingsError

__all__ = ["main", "build_parser"]

DESCRIPTION = """\
Model predictive control that tells faults apart while it tracks a reference (Cheong and
Manchester): simulate a scenario in closed loop, regenerate the paper's figures, run Monte Carlo
campaigns of detection delay, isolation accuracy and tracking cost, and time the control step.
"""

EPILOG = """\
examples:
  afdmpc scenarios                                   list the built-in scenarios
  afdmpc scenarios --show pitch-fault > mine.toml    a template for your own scenario
  afdmpc simulate pitch-fault --controller discriminating --noise 0.005 --out run
  afdmpc campaign pitch-fault --runs 20 --noise 0.002,0.01 --out camp
  afdmpc reproduce --out results

optional parts (extras): campaigns need afdmpc[campaign], figures afdmpc[plots], the reference
path of bench afdmpc[bench]; afdmpc[all] installs everything.
"""

# settings fields and the flag a CLI user knows them by
_FLAGS = {"kind": "--controller", "method": "--method", "rho_j": "--rho-j", "n_draws": "--draws",
          "sdp_solver": "--sdp-solver", "dither_amplitude": "--dither", "steps": "--steps", "seed": "--seed",
          "noise": "--noise", "controllers": "--controllers", "runs": "--runs", "dither": "--dither",
          "workers": "--workers", "scheduler": "--scheduler", "out_dir": "--out", "noise_sigma": "--noise",
          "excitation_budget": "--excitation-budget", "excitation_floor": "--excitation-floor",
          "rho_j_max": "--rho-j-max",
          "dither_amplitudes": "--dither-amplitudes", "budgets": "--budgets", "floors": "--floors",
          "fault_free": "--fault-free"}
# the diagnosis's settings and their flags (diagnosis.<field> in an error)
_DIAGNOSIS_FLAGS = {"noise_sigma": "--diagnosis-sigma", "change_prior": "--change-prior",
                    "false_alarm_mtbf": "--false-alarm-mtbf", "min_evidence": "--min-evidence"}


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Shows each flag's default (unless its help says it), keeps the description's line breaks."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        hidden = default is None or default is False or default == argparse.SUPPRESS
        if "(default" in text or hidden or not action.option_strings:
            return text
        return text + " (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


# ----------------------------------------------------------------------------------- value types
def _int(minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    parse.__name__ = "integer"
    return parse


def _number(text: str) -> float:
    """A finite number >= 0."""
    try:
        value = float(text.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be finite and >= 0, got {text!r}")
    return value


def _rho(text: str) -> float | str:
    """A finite number >= 0, or ``auto``."""
    if text.strip().lower() == "auto":
        return "auto"
    return _number(text)


def _items(text: str, what: str) -> list[str]:
    parts = [p.strip() for p in text.split(",")]
    if not any(parts):
        raise argparse.ArgumentTypeError(f"needs at least one {what}, got {text!r}")
    if not all(parts):
        raise argparse.ArgumentTypeError(f"an empty item in {text!r} (comma-separated {what}s)")
    return parts


def _numbers(text: str) -> list[float]:
    return [_number(p) for p in _items(text, "number")]


def _rho_list(text: str) -> list[float | str]:
    return [_rho(p) for p in _items(text, "value")]


def _controller(text: str) -> str:
    from .settings import ControllerKind

    name = text.strip().lower().replace("_", "-")
    try:
        return ControllerKind(name).value
    except ValueError:
        allowed = ", ".join(k.value for k in ControllerKind)
        raise argparse.ArgumentTypeError(f"{text!r} is not a controller kind; choose one of {allowed}") from None


def _controllers(text: str) -> list[str]:
    return [_controller(p) for p in _items(text, "controller")]


def _method(text: str) -> str:
    from .settings import SolveMethod

    try:
        return SolveMethod(text.strip().lower()).value
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not one of {', '.join(m.value for m in SolveMethod)}") from None


def _sdp_solver(text: str) -> str:
    if text.strip() not in ("fast", "clarabel"):
        raise argparse.ArgumentTypeError(f"{text!r} is not 'fast' or 'clarabel'")
    return text.strip()


def _folder(text: str) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty path")
    if Path(text).exists() and not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a folder; name a folder (new or existing)")
    return text


def _scheduler(text: str) -> str:
    from .campaign.executors import parse_scheduler

    try:
        return parse_scheduler(text)
    except AfdmpcError as exc:
        raise argparse.ArgumentTypeError(exc.detail) from None


def _flag_error(exc: AfdmpcError) -> AfdmpcError:
    """A settings error re-homed under the flag the user typed (``kind`` -> ``--controller``)."""
    if exc.field is not None:
        head, dot, tail = exc.field.partition(".")
        if head == "diagnosis" and tail in _DIAGNOSIS_FLAGS:
            return type(exc)(exc.detail, field=_DIAGNOSIS_FLAGS[tail])
        if head in _FLAGS:
            return type(exc)(exc.detail, field=_FLAGS[head] + dot + tail)
    return exc


# ------------------------------------------------------------------------------------- commands
def _progress_bar(total: int, desc: str, enabled: bool):
    try:
        from tqdm import tqdm
    except ImportError:  # the core install: no bar
        enabled = False
    if not enabled:
        return _NoBar()
    return tqdm(total=total, desc=desc, leave=False, file=sys.stderr)


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _cmd_scenarios(args) -> int:
    from .scenario import builtin_scenarios

    if args.show is not None:
        from .campaign.spec import builtin_text

        text = builtin_text(args.show)
        if text is None:
            names = ", ".join(sorted(builtin_scenarios()))
            raise SettingsError(f"{args.show!r} is not a built-in scenario ({names})", field="--show")
        sys.stdout.write(text)
        return 0
    for name, description in builtin_scenarios().items():
        print(f"{name:24s} {description}")
    return 0


def _settings_from_args(scenario, args):
    changes: dict[str, Any] = {}
    if getattr(args, "controller", None):
        changes["kind"] = args.controller
    if getattr(args, "method", None):
        changes["method"] = args.method
    if getattr(args, "rho_j", None) is not None:
        changes["rho_j"] = args.rho_j
    if getattr(args, "draws", None) is not None:
        changes["n_draws"] = args.draws
    if getattr(args, "sdp_solver", None):
        changes["sdp_solver"] = args.sdp_solver
    if getattr(args, "dither", None) is not None:
        changes["dither_amplitude"] = args.dither
    for name in ("excitation_budget", "excitation_floor", "rho_j_max"):
        if getattr(args, name, None) is not None:
            changes[name] = getattr(args, name)
    diagnosis = _diagnosis_changes(args)
    try:
        if diagnosis:
            changes["diagnosis"] = scenario.controller.diagnosis.__class__(
                **{**scenario.controller.diagnosis.as_dict(), **diagnosis})
        return scenario.controller.replace(**changes) if changes else scenario.controller
    except AfdmpcError as exc:
        if exc.field is not None and exc.field in _DIAGNOSIS_FLAGS:
            exc = exc.under("diagnosis")
        raise _flag_error(exc) from None


def _diagnosis_changes(args) -> dict[str, Any]:
    """The diagnosis settings the flags change (``--diagnosis-sigma`` ...)."""
    out: dict[str, Any] = {}
    for name in _DIAGNOSIS_FLAGS:
        value = getattr(args, f"diagnosis_{name}", None)
        if value is not None:
            out[name] = value
    return out


def _add_diagnosis_flags(s: argparse.ArgumentParser, rho_max: bool = True) -> None:
    """The flags of the diagnosis (afdmpc.diagnosis) and of rho_J = auto (afdmpc.excitation)."""
    s.add_argument("--diagnosis-sigma", type=_number, dest="diagnosis_noise_sigma", default=None, metavar="SIGMA",
                   help="noise standard deviation the diagnosis assumes (default: the scenario's [diagnosis], "
                        "else estimated online from the fits' prediction errors)")
    s.add_argument("--change-prior", type=_number, dest="diagnosis_change_prior", default=None, metavar="Q",
                   help="prior probability of a mode change per sample, in (0, 1) (default: the scenario's "
                        "[diagnosis], else 1e-3)")
    s.add_argument("--false-alarm-mtbf", type=_number, dest="diagnosis_false_alarm_mtbf", default=None,
                   metavar="SAMPLES", help="target mean time between false alarms of the declared mode, in "
                                           "samples (default: the scenario's [diagnosis], else 1e4)")
    s.add_argument("--min-evidence", type=_int(1), dest="diagnosis_min_evidence", default=None, metavar="K",
                   help="least number of samples that can change a declaration (default: the scenario's "
                        "[diagnosis], else 2)")
    s.add_argument("--excitation-budget", type=_number, dest="excitation_budget", default=None,
                   help="with --rho-j auto: tracking premium per step, J(u) - J(u_plain), the excitation may "
                        "cost (default: the scenario's, else no cap)")
    if rho_max:  # a campaign sweeps rho_J and the floor itself (--floors)
        s.add_argument("--excitation-floor", type=_number, dest="excitation_floor", default=None,
                       help="with --rho-j auto: a probing floor under the scheduled weight once a mode is "
                            "declared, as a share of the weight at full ambiguity, in (0, 1] (default: the "
                            "scenario's, else none)")
        s.add_argument("--rho-j-max", type=_number, dest="rho_j_max", default=None,
                       help="with --rho-j auto: the weight at full ambiguity (default: the default rho_J)")


def _cmd_simulate(args) -> int:
    from .extras import require
    from .io import write_csv, write_json
    from .report import run_summary
    from .scenario import load_scenario
    from .simulation import simulate

    if not args.no_figure:
        require("plots", "the figure of simulate (or give --no-figure)")
    scenario = load_scenario(args.scenario)
    settings = _settings_from_args(scenario, args)
    steps = args.steps if args.steps is not None else scenario.steps
    out = Path(args.out)
    bar = _progress_bar(steps, f"simulate {scenario.name} ({settings.kind.value})",
                        not args.quiet and settings.kind.value != "plain")
    try:
        try:
            traj = simulate(scenario, settings, steps=steps, noise_sigma=args.noise, seed=args.seed,
                            progress=lambda k, n: bar.update(1))
        except AfdmpcError as exc:
            raise _flag_error(exc) from None
    finally:
        bar.close()
    written = [write_csv(out / "trajectory.csv", traj.columns())]
    summary = run_summary(traj, scenario)
    written.append(write_json(out / "summary.json", summary))
    if not args.no_figure:
        from . import plotting

        plotting.plot_trajectory(traj, out / "trajectory.png",
                                 title=f"{scenario.name}: {settings.kind.value} controller")
        written.append(out / "trajectory.png")
    if not args.quiet:
        print("wrote " + ", ".join(str(p) for p in written))
        for name, value in summary["figures"].items():
            print(f"  {name:36s} {value}")
        detection = summary.get("detection", {})
        if "false_alarms" in detection:
            rule = summary.get("decision_rule", "selected")
            print(f"  {'decision rule':36s} {rule}")
            for key in ("first_detection_delay", "post_detection_accuracy", "false_alarms", "missed_switches"):
                print(f"  {key:36s} {detection[key]}")
    return 0


def _cmd_reproduce(args) -> int:
    from .extras import require

    require("plots", "afdmpc reproduce (its figures)")
    if args.campaign_runs != 0:
        require("campaign", "the campaign of afdmpc reproduce (or give --campaign-runs 0)")
    from .report import reproduce

    reproduce(Path(args.out), quiet=args.quiet, campaign_runs=args.campaign_runs)
    return 0


def _cmd_bench(args) -> int:
    from .bench import CASES, run_bench

    cases = CASES
    if args.case:
        cases = tuple(c for c in CASES if any(k.lower() in c.name.lower() for k in args.case))
        if not cases:
            raise SettingsError(f"matches no case (the cases: {'; '.join(c.name for c in CASES)})", field="--case")
    run_bench(json_path=args.json, repeats=args.repeats, quick=args.quick, cases=cases,
              empty_cache=args.empty_cache)
    return 0


def _cmd_campaign(args) -> int:
    from .extras import require

    require("campaign", "afdmpc campaign", "pandas", "tqdm")
    if args.workers != 0 or args.scheduler is not None:
        require("campaign", "afdmpc campaign on Dask (or --workers 0: in this process)", "dask.distributed")
    from .campaign import CampaignSpec, run_campaign

    rho_j = args.rho_j or []
    try:
        spec = CampaignSpec(scenario=args.scenario, runs=args.runs, noise=tuple(args.noise),
                            controllers=tuple(args.controllers), rho_j=tuple(rho_j), seed=args.seed,
                            steps=args.steps, dither=args.dither, n_draws=args.draws,
                            diagnosis=_diagnosis_changes(args) or None,
                            excitation_budget=args.excitation_budget,
                            dither_amplitudes=tuple(args.dither_amplitudes or ()),
                            budgets=tuple(args.budgets or ()), floors=tuple(args.floors or ()),
                            fault_free=args.fault_free)
    except AfdmpcError as exc:
        raise _flag_error(exc) from None
    workers = None if args.scheduler is not None else args.workers
    try:
        result = run_campaign(spec, Path(args.out), workers=workers, scheduler=args.scheduler,
                              progress=not args.quiet)
    except AfdmpcError as exc:
        raise _flag_error(exc) from None
    if not args.quiet:
        print(f"{result.executed} runs done, {result.skipped} already in {args.out}; "
              f"summary: {Path(args.out) / 'summary.md'}")
    return 0


# --------------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="afdmpc", description=DESCRIPTION, epilog=EPILOG, formatter_class=_Formatter)
    p.add_argument("--version", action="version", version=f"afdmpc {__version__}")
    p.add_argument("--traceback", action="store_true", help="show the full traceback of an error")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help_: str, description: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help_, description=textwrap.fill(description, 88),
                              formatter_class=_Formatter)

    s = command("scenarios", "list the built-in scenarios, or print one",
                "List the built-in scenarios, or print one's TOML as a template for your own file.")
    s.add_argument("--show", metavar="NAME", default=None, help="print the TOML of this built-in scenario")
    s.set_defaults(func=_cmd_scenarios)

    s = command("simulate", "run one scenario in closed loop",
                "Run one scenario in closed loop; write trajectory.csv, summary.json and trajectory.png.")
    s.add_argument("scenario", help="a built-in scenario name (see 'afdmpc scenarios') or a TOML file")
    s.add_argument("--controller", type=_controller, default=None,
                   help="plain, hard-next, hard-all, soft-all, discriminating or dithered (default: the "
                        "scenario's)")
    s.add_argument("--method", type=_method, default=None,
                   help="sdr, refined or global, for the nonconvex controllers (default: the scenario's)")
    s.add_argument("--rho-j", type=_rho, dest="rho_j", default=None,
                   help="weight rho_J of the discrimination term (13), a number or 'auto' (default: the "
                        "scenario's, gamma_bar_1^2)")
    s.add_argument("--draws", type=_int(0), default=None, help="draws of Algorithm 1 (default: the scenario's)")
    s.add_argument("--sdp-solver", type=_sdp_solver, dest="sdp_solver", default=None,
                   help="fast or clarabel (default: the scenario's)")
    s.add_argument("--dither", type=_number, default=None,
                   help="dither amplitude of the dithered controller (default: the scenario's)")
    s.add_argument("--noise", type=_number, default=None,
                   help="measurement-noise standard deviation (default: the scenario's)")
    s.add_argument("--seed", type=_int(0), default=None, help="seed of the noise and draws (default: the scenario's)")
    s.add_argument("--steps", type=_int(1), default=None, help="samples to simulate (default: the scenario's)")
    _add_diagnosis_flags(s)
    s.add_argument("--out", type=_folder, default="out", help="output folder")
    s.add_argument("--no-figure", action="store_true", dest="no_figure",
                   help="write no trajectory.png (no matplotlib needed)")
    s.add_argument("--quiet", action="store_true", help="print nothing on success")
    s.set_defaults(func=_cmd_simulate)

    s = command("reproduce", "regenerate the paper's figures and their summary",
                "Regenerate the paper's figures, their numbers and a small campaign under noise.")
    s.add_argument("--out", type=_folder, default="results", help="output folder")
    s.add_argument("--campaign-runs", type=_int(0), default=None, dest="campaign_runs",
                   help="runs per noise level of the small campaign; 0 skips it (default: 40)")
    s.add_argument("--quiet", action="store_true", help="print nothing but errors")
    s.set_defaults(func=_cmd_reproduce)

    s = command("bench", "time the control step",
                "Time the control step per case (median, p99 and maximum, in ms), and the discriminating "
                "step against a reference path (CVXPY + Clarabel, needs afdmpc[bench]).")
    s.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    s.add_argument("--repeats", type=_int(1), default=None, help="closed-loop runs timed per case (default: 3)")
    s.add_argument("--quick", action="store_true", help="fewer steps and runs (a smoke test, not a measurement)")
    s.add_argument("--case", action="append", default=None, metavar="TEXT",
                   help="time only the cases whose name contains TEXT (repeatable; default: every case)")
    s.add_argument("--empty-cache", action="store_true", dest="empty_cache",
                   help="also time the fresh-process case with an empty compilation cache, as after a fresh "
                        "install (compiles every kernel: about a minute more)")
    s.set_defaults(func=_cmd_bench)

    s = command("campaign", "Monte Carlo campaign of several controllers under noise",
                "Run a scenario many times under measurement noise for several controllers (paired: run i "
                "of every controller sees the same noise), on a local or remote Dask cluster or in this "
                "process; resumable: the same command again runs only what is missing.")
    s.add_argument("scenario", help="a built-in scenario name or a TOML file (one without a fault phase is fine)")
    s.add_argument("--runs", type=_int(1), default=20, help="runs per controller and noise level")
    s.add_argument("--noise", type=_numbers, default="0.005", metavar="LIST",
                   help="comma-separated noise standard deviations")
    s.add_argument("--controllers", type=_controllers, default="plain,dithered,discriminating",
                   metavar="LIST", help="comma-separated controller kinds")
    s.add_argument("--rho-j", type=_rho_list, dest="rho_j", default=None, metavar="LIST",
                   help="comma-separated rho_J values of the discriminating controller (default: the "
                        "scenario's)")
    s.add_argument("--dither", type=_number, default=None,
                   help="dither amplitude of the dithered controller (default: tuned to the discriminating "
                        "controller's tracking cost)")
    s.add_argument("--dither-amplitudes", type=_numbers, dest="dither_amplitudes", default=None,
                   help="comma-separated dither amplitudes added to the tuned one: the dither's trade-off curve "
                        "(default: none)")
    s.add_argument("--budgets", type=_numbers, default=None,
                   help="comma-separated excitation budgets of rho_j=auto: auto's trade-off curve (needs "
                        "--rho-j auto) (default: none)")
    s.add_argument("--floors", type=_numbers, default=None,
                   help="comma-separated probing floors of rho_j=auto, shares of its weight at full ambiguity in "
                        "(0, 1]: auto's trade-off curve (needs --rho-j auto; not with --budgets) (default: none)")
    s.add_argument("--fault-free", action="store_true", dest="fault_free",
                   help="run only the first plant phase (fault-free runs, e.g. with --steps 5000, for false alarms)")
    s.add_argument("--draws", type=_int(0), default=None, help="draws of Algorithm 1 (default: the scenario's)")
    s.add_argument("--seed", type=_int(0), default=0, help="run i uses the seed SEED + i")
    _add_diagnosis_flags(s, rho_max=False)
    s.add_argument("--steps", type=_int(1), default=None, help="samples per run (default: the scenario's)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--workers", type=_int(0), default=2,
                   help="worker processes of a local Dask cluster on 127.0.0.1; 0 runs in this process")
    g.add_argument("--scheduler", type=_scheduler, default=None, metavar="tcp://HOST:PORT",
                   help="address of a running Dask scheduler instead of a local cluster")
    s.add_argument("--out", type=_folder, required=True, help="output folder (resumed when it holds this campaign)")
    s.add_argument("--quiet", action="store_true", help="no progress bars, nothing printed on success")
    s.set_defaults(func=_cmd_campaign)
    return p


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a one-line usage error
        return int(exc.code) if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    # The per-step matrices are tiny: BLAS threads only add latency (and stall under load).
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("afdmpc: interrupted", file=sys.stderr)
        return 130
    except AfdmpcError as exc:
        if args.traceback:
            raise
        print(f"afdmpc: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        if args.traceback:
            raise
        where = f" ({exc.filename})" if getattr(exc, "filename", None) and str(exc.filename) not in str(exc) else ""
        print(f"afdmpc: error: {_one_line(exc.strerror or exc)}{where}", file=sys.stderr)
        return 2
    except ImportError as exc:
        if args.traceback:
            raise
        print(f"afdmpc: error: a dependency failed to import ({_one_line(exc)}); reinstall afdmpc with the "
              f"extra this command needs", file=sys.stderr)
        return 2
    except MemoryError:
        if args.traceback:
            raise
        print("afdmpc: error: out of memory; try fewer steps, a smaller window or horizon", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - the last resort: one line, not a traceback
        if args.traceback:
            raise
        print(f"afdmpc: internal error: {type(exc).__name__}: {_one_line(exc)} (please report this, with the "
              f"command; --traceback shows where)", file=sys.stderr)
        return 70


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
