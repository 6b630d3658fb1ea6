"""Run the benchmark commands and write ``docs/benchmarks.md`` from what they print.

Usage::

    python benchmarks/write_benchmarks_page.py [--quick] [--out docs/benchmarks.md]

Each command runs in a fresh process with one BLAS thread.  The page states the machine (CPU
model, cores, load average before and after), the Python version, the versions of the packages
that matter, and the commands, followed by each command's output as it printed it.  ``--quick``
runs smaller versions of the same commands (the page says which).  Nothing in the page is
written by hand: run the script again to bring it up to date.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("afdmpc", "numpy", "scipy", "numba", "daqp", "clarabel", "cvxpy", "threadpoolctl")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "not installed"


def _load() -> str:
    try:
        return ", ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "unknown"


def _commands(quick: bool, bench_json: Path) -> list[tuple[str, list[str]]]:
    py = sys.executable
    bench = [py, "-m", "afdmpc.cli", "bench", "--json", str(bench_json)] + (["--quick"] if quick else [])
    return [
        ("Control step: fast path against the reference path", bench),
        ("Tracking QP (4)-(7): DAQP, Clarabel, SciPy",
         [py, "benchmarks/bench_qp.py", "--repeats", "5" if quick else "20"]),
        ("Relaxation (14) alone: built-in solver and Clarabel",
         [py, "benchmarks/bench_sdp.py", "--no-cvxpy", "--instances", "40" if quick else "200",
          "--large", "4" if quick else "20"]),
        ("Scaling of the whole step with N, T and the number of draws",
         [py, "benchmarks/scaling.py", "--episodes", "1"] + ([] if quick else ["--large"])),
        ("Steps under a budget: the step times and the overrun of the deadline",
         [py, "benchmarks/deadline.py", "--steps", "150" if quick else "300"]),
        ("The controller's own solves in the loop: the open steps against a branch and bound",
         [py, "benchmarks/loop_quality.py", "--scenario", "pitch-fault", "pitch-fault-mismatch", "pitch-multifault",
          "--steps", "150" if quick else "300", "--reference-ms", "100" if quick else "300"]),
    ]


def _display(argv: list[str], bench_json: Path) -> str:
    shown = ["python" if a == sys.executable else a for a in argv]
    return " ".join("FILE.json" if a == str(bench_json) else a for a in shown)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="smaller runs of the same commands")
    parser.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"), help="page to write")
    args = parser.parse_args(argv)

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    src = str(ROOT / "src")
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    load_before = _load()
    sections = []
    with tempfile.TemporaryDirectory() as tmp:
        bench_json = Path(tmp) / "bench.json"
        for title, command in _commands(args.quick, bench_json):
            start = time.perf_counter()
            done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, check=False)
            elapsed = time.perf_counter() - start
            output = done.stdout.rstrip()
            if done.returncode:
                output += f"\n\n(exit status {done.returncode})\n" + done.stderr.strip()[-2000:]
            sections.append((title, _display(command, bench_json), output, elapsed))
        bench_data = json.loads(bench_json.read_text()) if bench_json.is_file() else None
    load_after = _load()

    lines = [
        "# Benchmarks",
        "",
        "Written by `python benchmarks/write_benchmarks_page.py"
        + (" --quick" if args.quick else "") + "`, which runs the commands below and copies what"
        " they print; run it again to bring this page up to date.  No test asserts a time: the"
        " tests assert that the fast paths and the general solvers agree.",
        "",
        "## Machine and versions",
        "",
        "| | |",
        "|---|---|",
        f"| date (UTC) | {_dt.datetime.now(_dt.UTC).strftime('%Y-%m-%d %H:%M')} |",
        f"| CPU | {_cpu_model()} |",
        f"| cores | {os.cpu_count()} |",
        f"| load average (1, 5, 15 min) before / after | {load_before} / {load_after} |",
        f"| OS | {platform.system()} {platform.release()} |",
        f"| Python | {platform.python_version()} ({platform.python_implementation()}) |",
    ]
    lines += [f"| {p} | {_version(p)} |" for p in PACKAGES]
    lines += [
        "| BLAS threads | 1 (`OPENBLAS_NUM_THREADS=1`) |",
        "",
        "A load average above the number of cores means other work shared the machine: medians are"
        " then reliable to a few per cent, tails (p99) are not.",
        "",
    ]
    if args.quick:
        lines += ["These are the `--quick` versions of the commands (fewer instances and episodes).", ""]
    rows = bench_data.get("rows", []) if isinstance(bench_data, dict) else []
    if rows:
        lines += [
            "## Summary of the control step",
            "",
            "| case | steps | median (ms) | p99 (ms) | max (ms) |",
            "|---|---|---|---|---|",
        ]
        for row in rows:
            values = [row.get(key) for key in ("median_ms", "p99_ms", "max_ms")]
            if all(isinstance(v, (int, float)) for v in values):
                cells = " | ".join(f"{v:.3f}" for v in values)
                lines.append(f"| {row.get('case', '')} | {row.get('steps', '')} | {cells} |")
        lines += ["", "The worst step (max) is stated apart from the tail (p99): under load, a single"
                  " descheduling of the process lands there.", ""]
    for title, command, output, elapsed in sections:
        lines += [f"## {title}", "", f"`{command}` ({elapsed:.0f} s)", "", "```text", output, "```", ""]
    Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
