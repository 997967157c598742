"""``wisar schedule`` and ``wisar run``: the lab commands (docs/study.md is the lab manual)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Mapping

from wisar_common.argtypes import non_negative_int, seconds, window_size
from wisar_common.errors import InputError
from wisar_common.outputs import cli_errors, dump_json

if TYPE_CHECKING:  # annotations only: the command line loads nothing heavy when it is built
    from study.interfaces import Agent


def register(subparsers, *, agents: Mapping[str, Callable[..., Agent]] | None = None) -> None:
    """Add ``schedule`` and ``run``.

    ``agents`` maps more ``--agent`` names to factories ``f(*, run, seed)`` of an agent, beyond the
    lab's own (``human``, ``oracle``): programs that live above the lab, such as the simulated
    participant (``model``), are handed in by the application (``wisar.cli``), so the lab never
    imports them.
    """
    agents = dict(agents or {})
    p = subparsers.add_parser(
        "schedule", help="print a run's schedule (the protocol's displays/tasks, video order, tones)",
        description="Print the schedule.json content of run N for stimulus set SET: the protocol's design row "
                    "(N mod its block size; Table 3.1's row N mod 4 in the thesis preset), the random video "
                    "order, display and tone task of each study trial, the first training pass and every tone "
                    "time. The same run always gives the same schedule.")
    p.add_argument("--run", type=non_negative_int, required=True, metavar="N", help="run (participant) number, >= 0")
    p.add_argument("--set", required=True, metavar="SET", help="stimulus set folder (manifest.json)")
    p.add_argument("--seed", type=non_negative_int, default=None, help="schedule seed (default: the run number)")
    p.add_argument("--protocol", metavar="FILE", help="the study's design (default: the preset thesis2009; "
                                                      "docs/protocols.md)")
    p.set_defaults(func=cli_errors(_schedule))

    r = subparsers.add_parser(
        "run", help="run one participant's session (or --check the rig)",
        description="Run the user study session of run N: consent, instructions, pre-training questionnaire, "
                    "examples, training, the 8 study trials, follow-up questions. Data go to "
                    "SESSIONS/run-NNNN/ (schedule.json, session.json, events.csv, responses.csv, "
                    "questionnaire.csv), every row written to disk at once. The experimenter's abort key is "
                    "Ctrl+Shift+Q. After a crash, run the same command with --resume. Exit status: 0 completed, "
                    "3 aborted by the experimenter, 130 interrupted (Ctrl+C; resume it), 2 bad input.")
    r.add_argument("--run", type=non_negative_int, metavar="N", help="run (participant) number, >= 0")
    r.add_argument("--next", action="store_true",
                   help="instead of --run: the lowest unused run number whose design row is short in SESSIONS "
                        "(see 'wisar status'), so that drop-outs are replaced and the design stays balanced")
    r.add_argument("--protocol", metavar="FILE",
                   help="the study's design (default: the preset thesis2009; a --resume follows its schedule's)")
    r.add_argument("--set", metavar="SET", help="stimulus set folder (checked with 'wisar check' first)")
    r.add_argument("--sessions", default="sessions", metavar="DIR", help="folder of session folders (default: sessions)")
    r.add_argument("--fullscreen", action="store_true", help="use the whole screen (do this for participants)")
    r.add_argument("--window", type=window_size, default="1280x720", metavar="WxH", help="window size when not fullscreen (1280x720)")
    r.add_argument("--audio", choices=("auto", "sounddevice", "none"), default="auto",
                   help="tone output: auto/sounddevice need PortAudio and a device; none = no sound "
                        "(pilot runs; recorded in session.json)")
    r.add_argument("--resume", action="store_true",
                   help="continue an interrupted session of this run (same schedule; an interrupted video "
                        "restarts from its beginning)")
    r.add_argument("--agent", choices=("human", "oracle", *agents), default="human",
                   help="who plays: a person (default), the oracle (presses the right key 0.5 s after each "
                        "target appears, answers the truth), or the simulated participant")
    r.add_argument("--clock", choices=("real", "virtual"), default="real",
                   help="virtual: time advances only while the runner waits (agents only; faster than real time)")
    r.add_argument("--virtual-real-s-per-s", type=seconds, default=None, metavar="R",
                   help="with --clock virtual: real seconds slept per virtual second (0 = full speed; "
                        "tests use e.g. 0.3 to have time to interrupt a video)")
    r.add_argument("--screenshots", metavar="DIR", help="save a PNG of every distinct screen in DIR")
    r.add_argument("--seed", type=non_negative_int, default=None,
                   help="schedule seed for a new session (default: the run number)")
    r.add_argument("--check", action="store_true",
                   help="pre-session rig check: show a video at its frame rate and report the measured frame "
                        "timing, then play the two tones")
    r.add_argument("--check-seconds", type=seconds, default=5.0, metavar="S", help="length of the --check video (5 s)")
    r.add_argument("--keyboard", type=_keyboard, default="auto", metavar="SOURCE",
                   help="the participant's keyboard: ptb (psychtoolbox keyboard queue: each press time-stamped "
                        "when it happens), sdl (SDL's event queue: stamped when read, with the time since the "
                        "previous read as its uncertainty), auto (ptb on an X11 window if it opens, else sdl)")
    r.add_argument("--screen-size", type=window_size, default=(1920, 1080), metavar="WxH",
                   help="size of a --fullscreen window under SDL's dummy driver, for headless --screenshots "
                        "(1920x1080, the lab screen); a real display's fullscreen takes the screen's size")
    r.add_argument("--min-screen-s", type=seconds, default=0.5, metavar="S",
                   help="minimum time each screen is shown before its advance key (space/Enter) counts (0.5 s)")
    from stimuli.fusion_cli import add_fusion_options

    add_fusion_options(r, default_note="the set's manifest 'fusion' (thesis values for a set without one)")
    r.set_defaults(func=cli_errors(_run), agent_factories=agents)


def _keyboard(text: str) -> str:
    from study.ptb_keyboard import KEYBOARDS

    if text not in KEYBOARDS:
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(KEYBOARDS)}, got {text!r}")
    return text


def _schedule(args: argparse.Namespace) -> int:
    from stimuli.stimulus_set import load_set
    from study.schedule import make_schedule

    from stimuli.fusion.modes import read_protocol

    sset = load_set(args.set)
    sched = make_schedule(args.run, sset, seed=args.seed, protocol=read_protocol(args.protocol, stimulus_set=sset))
    dump_json(sched, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


def _run(args: argparse.Namespace) -> int:
    if args.virtual_real_s_per_s is not None and args.clock != "virtual":
        raise InputError(f"--virtual-real-s-per-s {args.virtual_real_s_per_s:g} only applies with --clock virtual "
                         f"(the real clock always runs at real speed); drop it or add --clock virtual")
    if args.check:
        extra = [opt for opt, given in (("--run", args.run is not None), ("--next", args.next),
                                        ("--agent", args.agent != "human"),
                                        ("--resume", args.resume), ("--clock", args.clock != "real"))
                 if given]
        if extra:
            raise InputError(f"--check is the rig check alone and runs no session; drop {', '.join(extra)} (run the "
                             f"session with its own 'wisar run' command after the check)")
        return _rig_check(args)
    if args.next:
        if args.run is not None or args.resume:
            raise InputError("--next picks the run number itself; drop --run / --resume (resume a run with "
                             "--run N --resume)")
        args.run = _next_run(args)
        print(f"wisar run --next: run {args.run} restores the balance of {args.sessions}", file=sys.stderr)
    if args.run is None or args.set is None:
        raise InputError("wisar run needs --run N (or --next) and --set SET (or --check for the rig check)")
    if args.clock == "virtual" and args.agent == "human":
        raise InputError("--clock virtual only makes sense with a program playing (--agent oracle or model); "
                         "a person needs --clock real")
    from stimuli.fusion_cli import fusion_overrides
    from study.agents import make_agent
    from study.session import SessionConfig, run_session

    overrides = fusion_overrides(args)
    config = SessionConfig(**overrides, run=args.run, set_path=Path(args.set), sessions_dir=Path(args.sessions),
                           fullscreen=args.fullscreen, window_size=args.window, audio=args.audio,
                           clock=args.clock, resume=args.resume,
                           screenshots_dir=Path(args.screenshots) if args.screenshots else None,
                           agent=args.agent, seed=args.seed,
                           virtual_real_s_per_s=args.virtual_real_s_per_s or 0.0,
                           show_progress=True, keyboard=args.keyboard, screen_size=args.screen_size,
                           min_screen_s=args.min_screen_s, protocol=args.protocol)
    agent = make_agent(args.agent, run=args.run, seed=args.seed, factories=args.agent_factories)
    print(f"wisar run: run {args.run}, set {args.set}, agent {args.agent}, clock {args.clock}, audio {args.audio}"
          f"{' (resume)' if args.resume else ''}", file=sys.stderr)
    folder = run_session(config, agent=agent)
    status = json.loads((folder / "session.json").read_text())["status"]
    print(f"{folder} {status}")
    from study.session import EXIT_ABORTED, EXIT_COMPLETED

    return EXIT_ABORTED if status == "aborted" else EXIT_COMPLETED


def _next_run(args: argparse.Namespace) -> int:
    from stimuli.fusion.modes import read_protocol
    from study.status import next_run, study_status

    return next_run(study_status(args.sessions, read_protocol(args.protocol), missing_ok=True))


def _rig_check(args: argparse.Namespace) -> int:
    from stimuli.fusion.modes import read_protocol
    from stimuli.stimulus_set import load_set
    from study.rig_check import rig_check

    # the protocol's keys (its [[targets]] and [keys]; the set's protocol without --protocol)
    protocol = read_protocol(args.protocol, stimulus_set=load_set(args.set) if args.set else None)
    report = rig_check(set_path=Path(args.set) if args.set else None, fullscreen=args.fullscreen,
                       window_size=args.window, audio=args.audio, seconds=args.check_seconds,
                       screen_size=args.screen_size, targets=protocol.targets)
    if args.audio == "none":
        # the study needs its tones: a check that played none has not checked the rig
        report["ok"] = False
        report["not_checked"] = ["tones: --audio none played no tone, but every study trial plays high and low "
                                 "tones; run the check with --audio auto to hear them"]
        report.setdefault("failed", []).append("tones: not checked (--audio none)")  # ok is False iff failed
        print("wisar run --check: tones not checked (--audio none); the rig is not known to be ready",
              file=sys.stderr)
    dump_json(report, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0 if report["ok"] else 1
