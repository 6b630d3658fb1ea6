"""The command line: files written, one-line errors, exit codes."""

import csv
import json

import pytest

from afdmpc.cli import main


def test_scenarios_lists_builtins(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert "pitch-fault" in out and "pitch-fault-mismatch" in out


def test_simulate_writes_trajectory_summary_and_plot(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["simulate", "pitch-fault", "--steps", "30", "--out", str(out), "--quiet"]) == 0
    with open(out / "trajectory.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 30
    for col in ("t", "r", "y", "u", "mode", "vm_normal", "vm_pressure_drop", "status", "step_ms",
                "lower_bound", "objective"):
        assert col in rows[0]
    assert rows[0]["mode"] == "normal"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "pitch-fault" and summary["controller"] == "plain"
    assert "figures" in summary
    assert (out / "trajectory.png").stat().st_size > 0


def test_simulate_discriminating_with_noise(tmp_path):
    out = tmp_path / "disc"
    code = main(["simulate", "pitch-fault", "--controller", "discriminating", "--noise", "0.005",
                 "--seed", "3", "--steps", "20", "--draws", "10", "--out", str(out), "--quiet"])
    assert code == 0
    with open(out / "trajectory.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert all(float(r["lower_bound"]) <= float(r["objective"]) + 1e-6 * (1 + abs(float(r["objective"])))
               for r in rows if r["lower_bound"] != "nan" and r["objective"] != "nan")


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["simulate", "no-such-scenario"], "no-such-scenario"),
        (["simulate", "pitch-fault", "--controller", "wizard"], "kind"),
        (["simulate", "pitch-fault", "--steps", "0"], "steps"),
    ],
)
def test_errors_are_one_line_with_nonzero_exit(argv, needle, capsys, tmp_path):
    code = main([*argv, "--out", str(tmp_path / "x")] if argv[0] == "simulate" else argv)
    assert code != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err


def test_bad_scenario_file_is_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text("[scenario]\nname = 'x'\nTs = 0.01\nsteps = 'many'\n")
    assert main(["simulate", str(path), "--out", str(tmp_path / "o")]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "afdmpc: error:" in err


# ------------------------------------------------------------------------------ help and version
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from afdmpc.cli import build_parser  # noqa: E402

HEAVY = ("dask", "distributed", "pandas", "pyarrow", "matplotlib", "tqdm", "control", "cvxpy")


def _run(code: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=timeout)


def _one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_version(capsys):
    import afdmpc

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"afdmpc {afdmpc.__version__}"


def test_every_flag_has_help_and_a_shown_default():
    parser = build_parser()
    assert "Traceback" not in parser.description and "thin" not in parser.description
    sub = next(a for a in parser._actions if isinstance(a, type(parser._subparsers._group_actions[0])))
    for name, command in sub.choices.items():
        text = command.format_help()
        for action in command._actions:
            if action.dest == "help":
                continue
            assert action.help, f"{name} {action.option_strings or action.dest} has no help"
            if action.option_strings and action.default not in (None, False):
                assert f"(default: {action.default})" in " ".join(text.split()), (name, action.dest)
            elif action.option_strings and action.default is None and action.type is not None \
                    and not action.required and name != "bench" \
                    and action.dest not in ("scheduler", "json", "show"):
                assert "(default" in action.help, (name, action.dest)


def test_scenarios_show_prints_a_loadable_template(capsys, tmp_path):
    from importlib import resources

    from afdmpc.scenario import load_scenario

    assert main(["scenarios", "--show", "pitch-fault"]) == 0
    out = capsys.readouterr().out
    assert out == (resources.files("afdmpc") / "scenarios" / "pitch-fault.toml").read_text(encoding="utf-8")
    (tmp_path / "mine.toml").write_text(out, encoding="utf-8")
    assert load_scenario(tmp_path / "mine.toml").name == "pitch-fault"
    assert main(["scenarios", "--show", "nope"]) == 2
    assert "--show" in _one_line_error(capsys.readouterr().err)


# ------------------------------------------------------------------------- one-line errors
@pytest.mark.parametrize(
    "argv, needle",
    [
        (["simulate", "pitch-fault", "--seed", "-1"], "--seed"),
        (["simulate", "pitch-fault", "--controller", "wizard"], "--controller"),
        (["simulate", "pitch-fault", "--noise", "abc"], "--noise"),
        (["simulate", "pitch-fault", "--noise", "nan"], "--noise"),
        (["simulate", "pitch-fault", "--rho-j", "-2"], "--rho-j"),
        (["simulate", "pitch-fault", "--method", "magic"], "--method"),
        (["simulate", "pitch-fault", "--out", ""], "--out"),
        (["campaign", "pitch-fault", "--noise", "", "--out", "x"], "--noise"),
        (["campaign", "pitch-fault", "--noise", "0.1,,0.2", "--out", "x"], "--noise"),
        (["campaign", "pitch-fault", "--controllers", ",,", "--out", "x"], "--controllers"),
        (["campaign", "pitch-fault", "--controllers", "plain,wizard", "--out", "x"], "--controllers"),
        (["campaign", "pitch-fault", "--out", ""], "--out"),
        (["campaign", "pitch-fault", "--seed", "-1", "--out", "x"], "--seed"),
        (["campaign", "pitch-fault", "--runs", "0", "--out", "x"], "--runs"),
        (["campaign", "pitch-fault", "--scheduler", "not a url", "--out", "x"], "--scheduler"),
        (["campaign", "pitch-fault", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1", "--out", "x"],
         "--scheduler"),
        (["campaign", "pitch-fault", "--rho-j", "1,auto,auto", "--out", "x"], "--rho-j"),
        (["campaign", "pitch-fault", "--noise", "0.1,0.1", "--out", "x"], "--noise"),
        (["reproduce", "--campaign-runs", "-1"], "--campaign-runs"),
        (["bench", "--repeats", "0"], "--repeats"),
        (["nonsense"], "invalid choice"),
    ],
)
def test_bad_values_are_one_line_naming_the_flag(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(argv)
    assert code == 2
    line = _one_line_error(capsys.readouterr().err)
    assert needle in line and line.startswith("afdmpc")


def test_rho_j_auto_runs_from_the_cli(tmp_path):
    assert main(["simulate", "pitch-fault", "--controller", "discriminating", "--rho-j", "auto",
                 "--out", str(tmp_path), "--no-figure"]) == 0
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert "rho_j" in header and "declared" in header


def test_out_naming_an_existing_file(tmp_path, capsys):
    f = tmp_path / "taken"
    f.write_text("x")
    for argv in (["simulate", "pitch-fault", "--out", str(f)], ["campaign", "pitch-fault", "--out", str(f)],
                 ["reproduce", "--out", str(f)]):
        assert main(argv) == 2
        line = _one_line_error(capsys.readouterr().err)
        assert "exists and is not a folder" in line and "Errno" not in line


@pytest.mark.parametrize(
    "exc, code, needle",
    [
        (KeyboardInterrupt(), 130, "afdmpc: interrupted"),
        (MemoryError(), 2, "out of memory"),
        (PermissionError(13, "Permission denied", "/x/y"), 2, "Permission denied"),
        (RuntimeError("boom\nsecond line"), 70, "please report"),
    ],
)
def test_the_top_level_handler(exc, code, needle, capsys, monkeypatch):
    import afdmpc.cli as cli

    def fail(args):
        raise exc

    monkeypatch.setattr(cli, "_cmd_scenarios", fail)
    assert cli.main(["scenarios"]) == code
    line = _one_line_error(capsys.readouterr().err)
    assert needle in line


def test_simulate_without_a_figure(tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", "pitch-fault", "--steps", "20", "--out", str(out), "--quiet", "--no-figure"]) == 0
    assert (out / "trajectory.csv").exists() and not (out / "trajectory.png").exists()


# ----------------------------------------------------------------------------------- extras
def test_import_afdmpc_loads_no_optional_package():
    code = ("import sys, afdmpc, afdmpc.cli, afdmpc.campaign, afdmpc.bench, afdmpc.extras\n"
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r}))")
    done = _run(code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


_SHIM = "import sys\nfor name in sys.argv[1].split(','):\n    sys.modules[name] = None\n" \
        "from afdmpc.cli import main\nsys.exit(main(sys.argv[2:]))\n"


@pytest.mark.parametrize(
    "blocked, argv, extra",
    [
        ("dask,dask.distributed,distributed", ["campaign", "pitch-fault", "--runs", "1", "--out", "{tmp}/c"],
         "campaign"),
        ("pandas", ["campaign", "pitch-fault", "--runs", "1", "--workers", "0", "--out", "{tmp}/c"], "campaign"),
        ("matplotlib", ["simulate", "pitch-fault", "--steps", "5", "--out", "{tmp}/s"], "plots"),
        ("matplotlib", ["reproduce", "--out", "{tmp}/r"], "plots"),
        ("pandas", ["reproduce", "--out", "{tmp}/r"], "campaign"),
    ],
)
def test_a_missing_extra_is_named(blocked, argv, extra, tmp_path):
    done = _run(_SHIM, blocked, *[a.format(tmp=tmp_path) for a in argv])
    assert done.returncode == 2, done.stderr
    line = _one_line_error(done.stderr)
    assert f'pip install "afdmpc[{extra}]"' in line


def test_simulate_runs_on_the_core_install(tmp_path):
    blocked = ",".join(["dask", "dask.distributed", "distributed", "pandas", "pyarrow", "matplotlib", "tqdm",
                        "control", "cvxpy"])
    done = _run(_SHIM, blocked, "simulate", "pitch-fault", "--controller", "discriminating", "--steps", "15",
                "--draws", "5", "--out", str(tmp_path / "s"), "--no-figure", "--quiet")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "s" / "trajectory.csv").exists()


# ---------------------------------------------------------------------------- the cluster path
def test_a_scheduler_that_is_not_dask_is_one_line_in_bounded_time(tmp_path, capsys):
    import socket
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    srv.settimeout(30)
    conns = []

    def serve():
        try:
            while True:
                conns.append(srv.accept()[0])
        except OSError:
            pass

    threading.Thread(target=serve, daemon=True).start()
    try:
        t0 = time.monotonic()
        code = main(["campaign", "pitch-fault", "--runs", "1", "--controllers", "plain", "--quiet",
                     "--scheduler", f"tcp://127.0.0.1:{srv.getsockname()[1]}", "--out", str(tmp_path / "c")])
        elapsed = time.monotonic() - t0
    finally:
        for c in conns:
            c.close()
        srv.close()
    assert code == 2 and elapsed < 20
    assert "not a Dask scheduler" in _one_line_error(capsys.readouterr().err)


def test_sigint_during_a_campaign_is_one_line(tmp_path):
    import os
    import signal

    out = tmp_path / "c"
    proc = subprocess.Popen(
        [sys.executable, "-m", "afdmpc.cli", "campaign", "pitch-fault", "--runs", "200", "--controllers",
         "plain,discriminating", "--draws", "5", "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "results.csv").exists() and len((out / "results.csv").read_text().splitlines()) > 2:
                break
            time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C at a terminal: the whole process group
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert err.strip() == "afdmpc: interrupted"


def test_a_campaign_in_this_process_needs_no_dask(tmp_path):
    done = _run(_SHIM, "dask,dask.distributed,distributed", "campaign", "pitch-fault", "--runs", "1",
                "--controllers", "plain", "--steps", "20", "--workers", "0", "--quiet", "--out", str(tmp_path / "c"))
    assert done.returncode == 0, done.stderr
    assert len((tmp_path / "c" / "results.csv").read_text().splitlines()) == 2


def test_campaign_sweep_and_fault_free_flags(tmp_path):
    out = tmp_path / "ff"
    assert main(["campaign", "pitch-fault", "--fault-free", "--steps", "120", "--runs", "1", "--noise", "0.01",
                 "--controllers", "plain,discriminating", "--rho-j", "auto", "--budgets", "0.001",
                 "--workers", "0", "--quiet", "--out", str(out)]) == 0
    spec = json.loads((out / "campaign.json").read_text())
    text = json.dumps(spec)
    assert "fault_free" in text and "0.001" in text


def test_campaign_sweep_flags_refuse_bad_lists(tmp_path, capsys):
    for argv in (["--budgets", "1,,2"], ["--dither-amplitudes", "x"], ["--floors", "0.5,x"],
                 ["--floors", "2", "--rho-j", "auto", "--controllers", "discriminating"]):
        assert main(["campaign", "pitch-fault", *argv, "--out", str(tmp_path / "x")]) == 2
        line = _one_line_error(capsys.readouterr().err)
        assert argv[0] in line
