"""The wisar dispatcher: every command has --help, bad options and bad input exit 2 with one line."""

import subprocess
import sys

import pytest

from study.cli import build_parser, main

COMMANDS = [["rig", "render"], ["calibrate"], ["synth"], ["check"], ["fuse"], ["schedule"], ["run"],
            ["simulate"], ["power"], ["analyze"], ["demo"]]


def test_every_command_of_the_design_is_registered():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) == {"rig", "calibrate", "synth", "check", "fuse", "schedule", "run", "simulate",
                                "power", "analyze", "demo"}


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c))
def test_every_command_has_help_and_exits_0(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main(command + ["--help"])
    assert exc.value.code == 0
    assert "usage: wisar " + " ".join(command) in capsys.readouterr().out


def test_an_unknown_option_exits_2_with_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["check", str(tmp_path), "--no-such-option"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unrecognized arguments: --no-such-option" in err[0]


def test_bad_input_exits_2_with_one_line_naming_the_file(tmp_path, capsys):
    missing = tmp_path / "no-such-set"
    assert main(["schedule", "--run", "1", "--set", str(missing)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(missing) in err[0] and err[0].startswith("wisar schedule: error:")


def test_the_console_entry_point_runs_as_a_module():
    out = subprocess.run([sys.executable, "-m", "study.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("wisar-fusion ")
