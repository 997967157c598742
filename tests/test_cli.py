"""The wisar dispatcher: every command has --help, bad options and bad input exit 2 with one line."""

import subprocess
import sys

import pytest

from wisar.cli import build_parser, main

COMMANDS = [["rig", "render"], ["calibrate"], ["synth"], ["check"], ["fuse"], ["schedule"], ["run"],
            ["simulate"], ["power"], ["analyze"], ["demo"]]
COMMANDS += [["sync"], ["cut"], ["annotate"]]  # the real-footage commands
COMMANDS += [["live"]]  # the field display from two camera streams


def test_every_command_of_the_design_is_registered():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) == {"rig", "calibrate", "synth", "check", "fuse", "schedule", "run", "simulate",
                                "power", "analyze", "demo"} | {"sync", "cut", "annotate"} | {"protocol", "status"} | {"live"}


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
    out = subprocess.run([sys.executable, "-m", "wisar.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("wisar-fusion ")


def test_shared_option_types_accept_good_values_and_name_bad_ones():
    import argparse

    from wisar_common.argtypes import non_negative_int, positive_int, seconds, window_size

    assert positive_int("3") == 3 and non_negative_int("0") == 0
    assert seconds("1.5") == 1.5 and window_size("640x480") == (640, 480)
    for parse, bad, message in ((positive_int, "0", ">= 1"), (positive_int, "x", ">= 1"),
                                (non_negative_int, "-1", ">= 0"), (seconds, "nan", "seconds"),
                                (seconds, "-2", "seconds"), (window_size, "100x100", "at least 160x120"),
                                (window_size, "big", "WIDTHxHEIGHT")):
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            parse(bad)


def test_number_types_accept_finite_numbers_in_range_and_name_bad_ones():
    import argparse

    from wisar_common.argtypes import finite_number, non_negative_number, positive_number

    assert positive_number("0.25") == 0.25 and non_negative_number("0") == 0.0 and finite_number("-3") == -3.0
    for parse, bad, message in ((positive_number, "0", "expected a number > 0, got '0'"),
                                (positive_number, "inf", "expected a number > 0, got 'inf'"),
                                (non_negative_number, "-0.5", "expected a number >= 0, got '-0.5'"),
                                (non_negative_number, "lots", "expected a number >= 0, got 'lots'"),
                                (finite_number, "nan", "expected a finite number, got 'nan'")):
        with pytest.raises(argparse.ArgumentTypeError) as exc:
            parse(bad)
        assert str(exc.value) == message


@pytest.mark.parametrize("argv, option, expected", [
    (["rig", "render", "out", "--spacing-m", "0"], "--spacing-m", "a number > 0"),
    (["rig", "render", "out", "--noise-scale", "-1"], "--noise-scale", "a number >= 0"),
    (["rig", "render", "out", "--pairs", "0"], "--pairs", "a whole number >= 1"),
    (["schedule", "--run", "-1", "--set", "s"], "--run", "a whole number >= 0"),
    (["demo", "--jobs", "x"], "--jobs", "a whole number >= 1"),
    (["analyze", "s", "--set", "x", "--out", "o", "--ddf", "bogus"], "--ddf", "one of satterthwaite, kenward-roger"),
])
def test_a_bad_number_option_exits_2_with_one_line_naming_it(capsys, argv, option, expected):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"argument {option}: expected {expected}, got" in err[0]


def test_a_bad_window_size_exits_2_with_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--run", "1", "--set", "s", "--window", "10x10"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--window" in err[0] and "at least 160x120" in err[0]


def test_output_piped_into_a_reader_that_stops_early_ends_without_a_traceback():
    # `wisar schedule ... | head -2`: the reader closes the pipe while wisar is still writing. The
    # command here prints 1 MB, far more than a pipe buffer, so the write must fail with EPIPE.
    code = ("import sys, wisar.cli, study.run_cli\n"
            "study.run_cli._schedule = lambda args: [print('x' * 999) for _ in range(1000)]\n"
            "sys.exit(wisar.cli.main(['schedule', '--run', '1', '--set', 'unused']))\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0)
    assert proc.stdout.read(10) == b"x" * 10
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 1
    assert "Traceback" not in err and "BrokenPipe" not in err
