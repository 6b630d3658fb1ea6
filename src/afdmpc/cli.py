"""The ``afdmpc`` command line: thin — parse, call the library, write files.

Errors are one line on stderr with a non-zero exit code; ``--traceback`` shows the traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import AfdmpcError

__all__ = ["main"]


def _progress_bar(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, leave=False, file=sys.stderr)


def _parse_list(text: str | None, kind=float, name: str = "list") -> list:
    if text is None:
        return []
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            out.append(kind(part))
        except ValueError:
            raise AfdmpcError(f"{name}: {part!r} is not a valid {kind.__name__}") from None
    return out


def _cmd_scenarios(args) -> int:
    from .scenario import builtin_scenarios

    for name, description in builtin_scenarios().items():
        print(f"{name:24s} {description}")
    return 0


def _settings_from_args(scenario, args):
    changes = {}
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
    return scenario.controller.replace(**changes) if changes else scenario.controller


def _cmd_simulate(args) -> int:
    from . import plotting
    from .io import write_csv, write_json
    from .report import run_summary
    from .scenario import load_scenario
    from .simulation import simulate

    scenario = load_scenario(args.scenario)
    settings = _settings_from_args(scenario, args)
    steps = args.steps if args.steps is not None else scenario.steps
    out = Path(args.out)
    bar = _progress_bar(steps, f"simulate {scenario.name} ({settings.kind.value})",
                        not args.quiet and settings.kind.value != "plain")
    try:
        traj = simulate(scenario, settings, steps=steps, noise_sigma=args.noise, seed=args.seed,
                        progress=lambda k, n: bar.update(1))
    finally:
        bar.close()
    write_csv(out / "trajectory.csv", traj.columns())
    summary = run_summary(traj, scenario)
    write_json(out / "summary.json", summary)
    plotting.plot_trajectory(traj, out / "trajectory.png",
                             title=f"{scenario.name}: {settings.kind.value} controller")
    if not args.quiet:
        key = summary["figures"]
        print(f"wrote {out / 'trajectory.csv'}, {out / 'summary.json'}, {out / 'trajectory.png'}")
        for name, value in key.items():
            print(f"  {name:36s} {value}")
    return 0


def _cmd_reproduce(args) -> int:
    from .report import reproduce

    reproduce(Path(args.out), quiet=args.quiet, campaign_runs=args.campaign_runs)
    return 0


def _cmd_bench(args) -> int:
    from .bench import run_bench

    run_bench(json_path=args.json, repeats=args.repeats, quick=args.quick)
    return 0


def _cmd_campaign(args) -> int:
    from .campaign import CampaignSpec, run_campaign

    spec = CampaignSpec(
        scenario=args.scenario,
        runs=args.runs,
        noise=tuple(_parse_list(args.noise, float, "--noise")) or (0.0,),
        controllers=tuple(_parse_list(args.controllers, str, "--controllers")) or ("plain",),
        rho_j=tuple(_parse_list(args.rho_j, float, "--rho-j")),
        seed=args.seed,
        steps=args.steps,
        dither=args.dither,
    )
    result = run_campaign(spec, Path(args.out), workers=args.workers, scheduler=args.scheduler,
                          progress=not args.quiet)
    if not args.quiet:
        print(f"{result.executed} runs done, {result.skipped} already in {args.out}; "
              f"summary: {Path(args.out) / 'summary.md'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="afdmpc", description=__doc__.splitlines()[0])
    p.add_argument("--traceback", action="store_true", help="show the traceback of an error")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=_cmd_scenarios)

    s = sub.add_parser("simulate", help="run one scenario in closed loop")
    s.add_argument("scenario", help="a built-in name or a TOML file")
    s.add_argument("--controller", help="plain, hard-next, hard-all, soft-all, discriminating, dithered")
    s.add_argument("--method", help="sdr, refined or global (nonconvex controllers)")
    s.add_argument("--rho-j", type=float, dest="rho_j", help="weight of (13); default gamma_bar_1^2")
    s.add_argument("--draws", type=int, help="number of draws of Algorithm 1")
    s.add_argument("--sdp-solver", dest="sdp_solver", help="fast or clarabel")
    s.add_argument("--dither", type=float, help="dither amplitude (dithered controller)")
    s.add_argument("--noise", type=float, help="measurement noise standard deviation")
    s.add_argument("--seed", type=int, help="noise seed")
    s.add_argument("--steps", type=int, help="number of samples")
    s.add_argument("--out", default="out", help="output folder (default: out)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_simulate)

    s = sub.add_parser("reproduce", help="regenerate the paper's figures and their summary")
    s.add_argument("--out", default="results", help="output folder (default: results)")
    s.add_argument("--campaign-runs", type=int, default=None, dest="campaign_runs",
                   help="runs per noise level of the small campaign (0 skips it)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_reproduce)

    s = sub.add_parser("bench", help="time the control step: fast path against the reference path")
    s.add_argument("--json", help="also write the numbers to this JSON file")
    s.add_argument("--repeats", type=int, default=None, help="steps timed per size")
    s.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    s.set_defaults(func=_cmd_bench)

    s = sub.add_parser("campaign", help="Monte Carlo campaign on Dask")
    s.add_argument("scenario")
    s.add_argument("--runs", type=int, default=20)
    s.add_argument("--noise", default="0.005", help="comma-separated noise levels")
    s.add_argument("--controllers", default="plain,dithered,discriminating")
    s.add_argument("--rho-j", dest="rho_j", default=None, help="comma-separated rho_J values")
    s.add_argument("--dither", type=float, default=None, help="dither amplitude (default: tuned)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--steps", type=int, default=None)
    g = s.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None, help="local cluster size (default 2)")
    g.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    s.add_argument("--out", required=True)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_campaign)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # The per-step matrices are tiny: BLAS threads only add latency (and stall under load).
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    try:
        return int(args.func(args) or 0)
    except (AfdmpcError, OSError) as exc:
        if args.traceback:
            raise
        print(f"afdmpc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("afdmpc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
