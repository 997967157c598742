"""The ``wisar`` command line.

Each stage module that offers commands has a ``register(subparsers)``
function that adds its sub-commands and sets ``func`` on them (a callable
taking the parsed ``argparse.Namespace`` and returning an exit code). The
modules are imported only when the command line is built, one per stage, so
``wisar --help`` lists everything and a command's heavy imports stay inside
its ``func``.

Exit codes: 0 success, 2 bad input (one line on stderr that says what was
wrong and what to do), 1 an unexpected failure (traceback).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from wisar_common import __version__
from wisar_common.errors import InputError

#: Modules that register sub-commands, in the order of the data flow.
COMMAND_MODULES = (
    "stimuli.calibration.cli",   # rig render, calibrate
    "stimuli.set_cli",           # synth, check
    "stimuli.sync_cli",          # sync, cut
    "stimuli.fusion_cli",        # fuse
    "study.protocol_cli",        # protocol init/check/show, status
    "study.run_cli",             # schedule, run
    "study.annotate_cli",        # annotate
    "study.live_cli",            # live
    "wisar.simulation.cli",      # simulate (and power)
    "analysis.cli",              # analyze
    "wisar.demo",                # demo
)


class _Parser(argparse.ArgumentParser):
    """argparse that exits 2 with one line (not the whole usage) on bad options."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="wisar", description="Combined visible and infrared video for wilderness "
                     "search and rescue: calibrate, fuse, run the user study, analyse it.")
    parser.add_argument("--version", action="version", version=f"wisar-fusion {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        if name == "study.run_cli":
            module.register(sub, agents=run_agents())
        else:
            module.register(sub)
    return parser


def run_agents() -> dict:
    """Programs above the lab that can play the participant in ``wisar run --agent NAME``.

    The lab knows only its own agents (``human``, ``oracle``); the application hands it these, so
    the lab never imports the layer above it. ``model``: the simulated participant
    (:func:`wisar.simulation.cli.model_agent`, which loads the simulation only when called).
    """
    from wisar.simulation.cli import model_agent

    return {"model": model_agent}


def _unreadable_argument(argv: list[str]) -> str:
    """The one-line refusal of an argument with bytes that are not UTF-8 (empty when there is none).

    Paths reach OpenCV, which crashes on such a name (see
    :func:`wisar_common.inputs.path_text_problem`), and the messages and
    outputs that repeat a path could not print it: refused before anything runs.
    """
    from wisar_common.inputs import path_text_problem, shown

    for arg in argv:
        why = path_text_problem(arg)
        if why:
            return f"argument '{shown(arg)}': {why}"
    return ""


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    bad = _unreadable_argument(sys.argv[1:] if argv is None else list(argv))
    if bad:
        print(f"wisar: error: {bad}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"wisar {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"wisar {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (e.g. `wisar schedule ... | head`): stop quietly, and point
        # stdout at devnull so the interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
