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
