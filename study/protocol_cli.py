"""``wisar protocol init|check|show`` and ``wisar status``: the study's design (docs/protocols.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from wisar_common.errors import InputError
from wisar_common.outputs import cli_errors


def register(subparsers) -> None:
    """Add ``protocol`` (with ``init``, ``check``, ``show``) and ``status``."""
    p = subparsers.add_parser(
        "protocol", help="the study's design as a protocol file: init, check, show",
        description="A protocol file (wisar-protocol/1, TOML) declares the study's design: the display and "
                    "task conditions, the number of study videos, the counterbalancing, training, post-video "
                    "questions and the analysis' terms. Every stage takes --protocol FILE (default: the thesis' "
                    "study, the preset thesis2009). See docs/protocols.md.")
    sub = p.add_subparsers(dest="protocol_command", metavar="ACTION")
    sub.required = True
    i = sub.add_parser("init", help="write a preset as an editable, commented protocol file",
                       description="Write the preset's text (with its comments) to FILE, to edit.")
    i.add_argument("file", metavar="FILE", help="the new protocol file (must not exist)")
    i.add_argument("--from", dest="preset", default="thesis2009", metavar="PRESET",
                   help="the preset to copy (default thesis2009)")
    i.set_defaults(func=cli_errors(_init))
    c = sub.add_parser("check", help="validate a protocol; print its balance table and block size",
                       description="Validate FILE and print the design table, per participant how often each "
                                   "cell is seen, per block the video x cell counts, and the block size. With "
                                   "--set, also check that the set's study videos are the design's 1..N. An "
                                   "unbalanced design fails unless --allow-unbalanced (which says what is "
                                   "unbalanced).")
    c.add_argument("file", metavar="FILE", help="protocol file, or a preset name")
    c.add_argument("--set", metavar="SET", help="a stimulus set to check against the design")
    c.add_argument("--allow-unbalanced", action="store_true",
                   help="accept an unbalanced design (listing what is unbalanced); the other stages accept it "
                        "only when the file says design.allow_unbalanced = true")
    c.set_defaults(func=cli_errors(_check))
    s = sub.add_parser("show", help="print the design readably")
    s.add_argument("file", metavar="FILE", help="protocol file, or a preset name")
    s.set_defaults(func=cli_errors(_show))

    st = subparsers.add_parser(
        "status", help="runs completed, aborted and in progress, and which design rows are short",
        description="List the run folders of SESSIONS with their status and design row, count per design row "
                    "the runs completed, in progress and aborted, name the rows that are short, and say which "
                    "run number restores the balance (what 'wisar run --next' uses).")
    st.add_argument("sessions", metavar="SESSIONS", help="folder of session folders")
    st.add_argument("--protocol", metavar="FILE", help="the study's protocol (default: the preset thesis2009)")
    st.set_defaults(func=cli_errors(_status))


def _init(args: argparse.Namespace) -> int:
    from wisar_common.formats.protocol import PRESETS
    from wisar_common.outputs import atomic_file

    if args.preset not in PRESETS:
        raise InputError(f"--from: unknown preset {args.preset!r}; expected one of {sorted(PRESETS)}")
    out = Path(args.file)
    if out.exists():
        raise InputError(f"{out}: already exists; give a new file name (a protocol is never overwritten)")
    with atomic_file(out, option="FILE") as tmp:
        tmp.write_text(PRESETS[args.preset].read_text(encoding="utf-8"), encoding="utf-8")
    print(f"wrote {out} (preset {args.preset}); edit it, then 'wisar protocol check {out}'")
    return 0


def _check(args: argparse.Namespace) -> int:
    from stimuli.fusion.modes import COMPOSE_MODES
    from wisar_common.formats.protocol import balance_text, parse_protocol, protocol_text

    text, source = protocol_text(args.file)
    protocol = parse_protocol(text, source=source, modes=COMPOSE_MODES, allow_unbalanced=args.allow_unbalanced)
    print(balance_text(protocol))
    if args.set:
        from stimuli.check import check_set

        # the design's videos, and target kinds of the set that the protocol gives no keys
        problems = [p for p in check_set(args.set, protocol=protocol) if p.field in ("videos", "kind")]
        if problems:
            raise InputError("; ".join(str(p) for p in problems))
        print(f"set {args.set}: its study videos are the design's 1-{protocol.study_videos}, and the protocol "
              f"has keys for every target kind of its videos")
        from stimuli.stimulus_set import load_set
        from study.schedule import make_schedule

        # run 0's schedule: the training rule against the set's training videos (named ones, a count,
        # trials per pass) and the tones against the videos' lengths
        shown = make_schedule(0, load_set(args.set), protocol=protocol)["training"]
        print(f"set {args.set}: a training pass shows {len(shown)} trials of "
              f"{', '.join(sorted({t['video_id'] for t in shown}))}")
    return 0


def _show(args: argparse.Namespace) -> int:
    from stimuli.fusion.modes import read_protocol
    from wisar_common.formats.protocol import describe

    print(describe(read_protocol(args.file)))
    return 0


def _status(args: argparse.Namespace) -> int:
    from stimuli.fusion.modes import read_protocol
    from study.status import status_text, study_status

    print(status_text(study_status(args.sessions, read_protocol(args.protocol))))
    return 0
