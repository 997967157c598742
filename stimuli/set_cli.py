"""``wisar synth`` (the synthetic winter set) and ``wisar check`` (validate any stimulus set)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from wisar_common.argtypes import non_negative_int, positive_int, positive_number
from wisar_common.outputs import cli_errors


def register(subparsers) -> None:
    """Add the ``synth`` and ``check`` sub-commands to the ``wisar`` parser."""
    p = subparsers.add_parser(
        "synth", help="write the synthetic winter flyover set (8 study + 2 training videos)",
        description="Render the embedded default stimulus set: 8 study videos (numbers 1-8, 15 targets: "
                    "8 people, 7 red circles) and 2 training videos of a mini-UAV flying at 60-100 m over "
                    "winter terrain, each as a visible 640x480 and an IR 320x240 video from the two cameras "
                    "of one mount, with targets CSVs, calibration.json and truth.json. Deterministic for a "
                    "seed. --study-videos N makes a set for a protocol of N study videos. See docs/stimuli.md.")
    p.add_argument("out_set", metavar="OUT_SET", help="new folder for the set (must not exist or be empty)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="random seed (default 0); the same seed gives the same set")
    p.add_argument("--duration-s", type=positive_number, default=60.0,
                   help="length of every video in seconds, 3-600 (default 60)")
    p.add_argument("--calibration", metavar="C", default=None,
                   help="copy this calibration.json into the set instead of rendering rig images of the mount "
                        "and calibrating them (faster)")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="processes rendering at once (default: the number of CPUs, at most 4)")
    p.add_argument("--study-videos", type=positive_int, default=None, metavar="N",
                   help="number of study videos (default: the protocol's, 8 in the thesis preset); beyond 8 the "
                        "eight videos' targets are flown again over new ground")
    p.add_argument("--protocol", metavar="FILE",
                   help="make the set for this protocol's number of study videos, and name the protocol in the "
                        "manifest (a file is copied into the set as protocol.toml), so that every later command "
                        "uses it without --protocol (docs/protocols.md)")
    p.set_defaults(func=cli_errors(_synth))

    c = subparsers.add_parser(
        "check", help="validate a stimulus set before a session uses it",
        description="Check a stimulus set (manifest.json, videos, targets CSVs, calibration) and list every "
                    "problem, each naming the file and the field. Exit 0 when the set is usable, 2 otherwise.")
    c.add_argument("set", metavar="SET", help="the stimulus set folder (with manifest.json)")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.add_argument("--protocol", metavar="FILE",
                   help="the study's design the set is for (its number of study videos, its tone settings; "
                        "default: the preset thesis2009)")
    c.add_argument("--record", action="store_true",
                   help="record the set's current content (hashes of every file) as its identity, after an "
                        "intended change; sessions run on the old content are then refused by the analysis")
    c.set_defaults(func=cli_errors(_check))


def _synth(args: argparse.Namespace) -> int:
    from wisar_common.errors import InputError
    from stimuli.fusion.modes import read_protocol
    from stimuli.synthetic.flyover import make_synthetic_set, study_plans

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers: expected a positive number of processes, got {args.workers}")
    wanted = read_protocol(args.protocol).study_videos
    if args.study_videos is not None and args.protocol is not None and args.study_videos != wanted:
        raise InputError(f"--study-videos {args.study_videos}: the protocol {args.protocol} has {wanted} study "
                         "videos; give one of the two")
    plans = study_plans(args.study_videos or wanted)
    from wisar_common.outputs import staged_dir
    from stimuli.stimulus_set import load_set, record_identity

    start = time.monotonic()
    out = Path(args.out_set)
    # rendered beside OUT_SET and renamed into place when complete: a failure leaves no folder
    with staged_dir(out, option="OUT_SET", what="synthetic set",
                    inputs=[args.calibration] if args.calibration else []) as stage:
        make_synthetic_set(stage, seed=args.seed, duration_s=args.duration_s,
                           calibration=args.calibration, show_progress=True, workers=args.workers, plans=plans)
        made = load_set(stage)
        from stimuli.video import check_written

        for v in made.videos:  # OpenCV writes silently onto a full disk: read every video back
            for path in (v.visible, v.ir):
                check_written(path, v.frames)
        if args.protocol is not None:
            _name_protocol(stage, args.protocol)
            made = load_set(stage)
        record_identity(made)  # the set's content as made: 'wisar check' verifies it
    print(f"wrote {out} ({time.monotonic() - start:.0f} s); check it with: wisar check {out}")
    return 0


def _name_protocol(set_dir: Path, spec: str) -> None:
    """Name the protocol in the set's manifest (``protocol``): a preset by name, a file copied in as protocol.toml."""
    import json

    from wisar_common.formats.protocol import PRESETS, protocol_text
    from wisar_common.outputs import write_json_atomic

    mpath = set_dir / "manifest.json"
    manifest = json.loads(mpath.read_text(encoding="utf-8"))
    if spec in PRESETS:
        manifest["protocol"] = spec
    else:
        (set_dir / "protocol.toml").write_text(protocol_text(spec)[0], encoding="utf-8")
        manifest["protocol"] = "protocol.toml"
    write_json_atomic(mpath, manifest)  # strict JSON, a crash leaves the old or the new manifest


def _check(args: argparse.Namespace) -> int:
    from stimuli.check import check_set
    from stimuli.fusion.modes import read_protocol

    from wisar_common.formats.schedule import tone_task_problem  # what 'wisar run' will require of each video

    from wisar_common.errors import InputError
    from stimuli.stimulus_set import load_set as _load

    try:
        protocol = read_protocol(args.protocol, stimulus_set=_load(args.set))
    except InputError:
        # a manifest that does not load: check_set lists its problems (the set's protocol among them)
        protocol = read_protocol(args.protocol) if args.protocol else None

    tones = (protocol or read_protocol()).tone_config
    problems = check_set(args.set, show_progress=not args.quiet, protocol=protocol,
                         video_checks=(lambda vid, dur: tone_task_problem(vid, dur, tones),))
    if args.record:
        from stimuli.stimulus_set import CACHE_NAME, load_set, record_identity

        # the content that changed is what --record accepts; any other problem keeps the old identity
        problems = [p for p in problems if p.field != "content"]
        if not problems:
            recorded = record_identity(load_set(args.set))
            print(f"wisar check: recorded the content of {len(recorded['files'])} files as the identity of "
                  f"{args.set} ({Path(args.set) / CACHE_NAME})", file=sys.stderr)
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
