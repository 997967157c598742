"""``wisar synth`` (the synthetic winter set) and ``wisar check`` (validate any stimulus set)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from wisar_common.outputs import cli_errors


def register(subparsers) -> None:
    """Add the ``synth`` and ``check`` sub-commands to the ``wisar`` parser."""
    p = subparsers.add_parser(
        "synth", help="write the synthetic winter flyover set (8 study + 2 training videos)",
        description="Render the embedded default stimulus set: 8 study videos (numbers 1-8, 15 targets: "
                    "8 people, 7 red circles) and 2 training videos of a mini-UAV flying at 60-100 m over "
                    "winter terrain, each as a visible 640x480 and an IR 320x240 video from the two cameras "
                    "of one mount, with targets CSVs, calibration.json and truth.json. Deterministic for a "
                    "seed. See docs/stimuli.md.")
    p.add_argument("out_set", metavar="OUT_SET", help="new folder for the set (must not exist or be empty)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0); the same seed gives the same set")
    p.add_argument("--duration-s", type=float, default=60.0,
                   help="length of every video in seconds, 3-600 (default 60)")
    p.add_argument("--calibration", metavar="C", default=None,
                   help="copy this calibration.json into the set instead of rendering rig images of the mount "
                        "and calibrating them (faster)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes rendering at once (default: the number of CPUs, at most 4)")
    p.set_defaults(func=cli_errors(_synth))

    c = subparsers.add_parser(
        "check", help="validate a stimulus set before a session uses it",
        description="Check a stimulus set (manifest.json, videos, targets CSVs, calibration) and list every "
                    "problem, each naming the file and the field. Exit 0 when the set is usable, 2 otherwise.")
    c.add_argument("set", metavar="SET", help="the stimulus set folder (with manifest.json)")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.add_argument("--record", action="store_true",
                   help="record the set's current content (hashes of every file) as its identity, after an "
                        "intended change; sessions run on the old content are then refused by the analysis")
    c.set_defaults(func=cli_errors(_check))


def _synth(args: argparse.Namespace) -> int:
    from wisar_common.errors import InputError
    from stimuli.synthetic.flyover import make_synthetic_set

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers: expected a positive number of processes, got {args.workers}")
    from wisar_common.outputs import staged_dir
    from stimuli.stimulus_set import load_set, record_identity

    start = time.monotonic()
    out = Path(args.out_set)
    # rendered beside OUT_SET and renamed into place when complete: a failure leaves no folder
    with staged_dir(out, option="OUT_SET", what="synthetic set",
                    inputs=[args.calibration] if args.calibration else []) as stage:
        make_synthetic_set(stage, seed=args.seed, duration_s=args.duration_s,
                           calibration=args.calibration, show_progress=True, workers=args.workers)
        made = load_set(stage)
        from stimuli.video import check_written

        for v in made.videos:  # OpenCV writes silently onto a full disk: read every video back
            for path in (v.visible, v.ir):
                check_written(path, v.frames)
        record_identity(made)  # the set's content as made: 'wisar check' verifies it
    print(f"wrote {out} ({time.monotonic() - start:.0f} s); check it with: wisar check {out}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from stimuli.check import check_set

    from wisar_common.formats.schedule import tone_task_problem  # what 'wisar run' will require of each video

    if args.record:
        from stimuli.stimulus_set import CACHE_NAME, load_set, record_identity

        recorded = record_identity(load_set(args.set))
        print(f"wisar check: recorded the content of {len(recorded['files'])} files as the identity of "
              f"{args.set} ({Path(args.set) / CACHE_NAME})", file=sys.stderr)
    problems = check_set(args.set, show_progress=not args.quiet, video_checks=(tone_task_problem,))
    for warning in _warnings(args.set):
        print(f"wisar check: warning: {warning}", file=sys.stderr)
    if not problems:
        _print_painted(args.set)
    if problems:
        for p in problems:
            print(f"wisar check: {p}", file=sys.stderr)
        print(f"wisar check: {args.set}: {len(problems)} problem{'s' if len(problems) != 1 else ''}; "
              f"the set is not usable until they are fixed", file=sys.stderr)
        return 2
    print(f"{args.set}: usable")
    return 0


def _print_painted(root) -> None:
    """Per video, the share of IR pixels the set's threshold paints; a warning where it shows nothing or too much."""
    from stimuli.check import threshold_tallies
    from stimuli.stimulus_set import load_set

    threshold = load_set(root).fusion_settings().threshold
    for vid, tally in threshold_tallies(root):
        print(f"{vid}: threshold {threshold} {tally.summary()}")
        for w in tally.warnings():
            print(f"wisar check: warning: video {vid}: {w}", file=sys.stderr)


def _warnings(root) -> list[str]:
    """Things that are allowed but probably a mistake (the set stays usable)."""
    from wisar_common.errors import InputError
    from stimuli.stimulus_set import duplicate_target_ids, load_set

    try:
        sset = load_set(root)
    except InputError:
        return []
    videos = [(v.id, v.targets) for v in sset.videos if v.targets.is_file()]
    return [f"{sset.manifest_path}: {w} (the analysis keys targets by video and id, so scores stay right, "
            f"but tables and figures name targets by id)" for w in duplicate_target_ids(videos)]
