"""``wisar sync`` (time offset of a visible and an IR recording) and ``wisar cut`` (the aligned pair).

See :mod:`stimuli.sync` for the method and docs/stimuli.md for the recipe.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from wisar_common.argtypes import seconds
from wisar_common.errors import InputError
from wisar_common.outputs import cli_errors


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}")
    return value


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


#: The largest --max-offset-s: two cameras of one flight started within a day of each other.
MAX_OFFSET_S = 86400.0


def _max_offset(text: str) -> float:
    value = _positive(text)
    if value > MAX_OFFSET_S:
        raise argparse.ArgumentTypeError(f"expected at most {MAX_OFFSET_S:g} s (a day), got {text!r}")
    return value


def _add_cut_args(p: argparse.ArgumentParser, *, required: bool) -> None:
    p.add_argument("--start-s", type=seconds, required=required, default=None,
                   help="start of the cut on the visible recording's clock, seconds")
    p.add_argument("--length-s", type=_positive, required=required, default=None, help="length of the cut, seconds")
    p.add_argument("--out-visible", metavar="FILE", required=required, default=None,
                   help="new visible video (.mkv = FFV1 lossless, .mp4 = mp4v, .avi = MJPG)")
    p.add_argument("--out-ir", metavar="FILE", required=required, default=None,
                   help="new IR video; use .mkv (FFV1, lossless: keeps the IR grey levels the threshold reads)")
    p.add_argument("--fps", type=_positive, default=None,
                   help="frame rate of both outputs (default: the visible recording's)")


def register(subparsers) -> None:
    """Add the ``sync`` and ``cut`` sub-commands to the ``wisar`` parser."""
    p = subparsers.add_parser(
        "sync", help="find the time offset between a visible and an IR recording of one flight",
        description="Measure every cue the two recordings share, each against every offset: the global image "
                    "motion (the two cameras of one rigid mount turn together), the local motion (frame "
                    "differences per region: people moving before a still or hand-held mount) and, with "
                    "--calibration, the appearance (the IR warped onto the visible: edges that agree). Prints "
                    "the offset (the visible-clock time of the IR recording's first frame), the frame rates, "
                    "and the confidence: which cue decided, its peak score and how far it stands above the next "
                    "best offset. Refuses (exit 2) when no cue decides, naming each cue and why. Recordings or "
                    "frame sequences of at least 4 s. With --cut, also writes the aligned pair (see 'wisar cut').")
    p.add_argument("visible", metavar="VISIBLE", help="the visible recording (any video OpenCV reads)")
    p.add_argument("ir", metavar="IR", help="the IR recording")
    p.add_argument("--max-offset-s", type=_max_offset, default=30.0,
                   help=f"search offsets within +- this many seconds (default 30, at most {MAX_OFFSET_S:g}; offsets "
                        f"beyond both recordings together are not searched)")
    p.add_argument("--min-overlap-s", type=_positive, default=None,
                   help="the least time both recordings must run together at an offset for it to count (default "
                        "3 s, or half the shorter recording if longer)")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="calibration.json of the mount: adds the appearance cue (the IR warped by W against the "
                        "visible's edges), which finds the offset of a steady survey flight")
    p.add_argument("--visible-fps", type=_positive, default=None,
                   help="frame rate of a visible frame sequence (a folder of numbered PNG/TIFF or a pattern such "
                        "as seq/%%04dv.png); a video's own rate otherwise")
    p.add_argument("--ir-fps", type=_positive, default=None, help="frame rate of an IR frame sequence")
    p.add_argument("--plot", metavar="PNG", default=None, help="write the correlation curve to this PNG")
    p.add_argument("--json", metavar="FILE", default=None,
                   help="write the result as JSON (wisar-sync/1; 'wisar cut --sync FILE' reads it)")
    p.add_argument("--cut", action="store_true", help="also write the aligned pair (needs --start-s, --length-s, "
                                                      "--out-visible, --out-ir)")
    _add_cut_args(p, required=False)
    p.set_defaults(func=cli_errors(_sync))

    c = subparsers.add_parser(
        "cut", help="write the aligned visible + IR pair for a start and length",
        description="Write two videos with the same frame count and frame rate in which frame k of both was "
                    "taken at the same moment: for each output frame the visible and the IR frame taken "
                    "nearest to it (frames are repeated or dropped, never blended). The offset comes from "
                    "'wisar sync' (--offset-s, or --sync FILE from 'wisar sync --json'). Write the IR as .mkv: "
                    "FFV1 is lossless, so the IR grey levels the study threshold reads stay as recorded.")
    c.add_argument("visible", metavar="VISIBLE", help="the visible recording")
    c.add_argument("ir", metavar="IR", help="the IR recording")
    g = c.add_mutually_exclusive_group(required=True)
    g.add_argument("--offset-s", type=_finite, default=None,
                   help="visible-clock time of the IR recording's first frame (from 'wisar sync')")
    g.add_argument("--sync", metavar="FILE", default=None, help="the JSON written by 'wisar sync --json'")
    c.add_argument("--ir-fps", type=_positive, default=None,
                   help="the IR frame rate on the visible clock (default: from --sync, else the container's; "
                        "needed for an IR frame sequence)")
    c.add_argument("--visible-fps", type=_positive, default=None,
                   help="frame rate of a visible frame sequence (folder of numbered frames or a %%04d pattern)")
    _add_cut_args(c, required=True)
    c.set_defaults(func=cli_errors(_cut))


def _print_result(r, visible: str, ir: str) -> None:
    win = [o for o in r.window_offsets_s if math.isfinite(o)]
    spread = f"; {len(win)} windows agree within {1000 * (max(win) - min(win)):.0f} ms" if len(win) >= 2 else ""
    print(f"offset: {r.offset_s:+.3f} s (IR frame j was taken at visible time {r.offset_s:+.3f} + j / "
          f"{r.ir_fps_measured:.4g} s)")
    print(f"frame rates: visible {r.visible_fps:.4g} fps ({r.visible_frames} frames, "
          f"{r.visible_frames / r.visible_fps:.1f} s), IR {r.ir_fps:.4g} fps ({r.ir_frames} frames, "
          f"{r.ir_frames / r.ir_fps:.1f} s)"
          + ("" if r.ir_fps_measured == r.ir_fps else f"; IR clock measured at {r.ir_fps_measured:.5g} fps"))
    refined = f", refined by {r.refined_by}" if r.refined_by else ""
    print(f"confidence: {r.cue} decided{refined}: score {r.score:.2f} (0-1), peak {r.peak_ratio:.2f}x the next "
          f"best offset{spread}")
    for c in r.cues:
        if c.name != r.cue:
            print(f"  {c.name}: " + (f"agrees ({c.offset_s:+.3f} s)" if c.decided else c.note))
    t0 = max(0.0, r.offset_s)
    t1 = min(r.visible_frames / r.visible_fps, r.offset_s + r.ir_frames / r.ir_fps_measured)
    print(f"both record from {t0:.2f} s to {t1:.2f} s on the visible clock ({r.overlap_s:.1f} s)")
    start = math.ceil(t0 * 10) / 10
    length = math.floor((t1 - start - 1.0 / r.visible_fps) * 10) / 10
    if length > 0:
        print(f"cut: wisar cut {visible} {ir} --offset-s {r.offset_s:.4f} --ir-fps {r.ir_fps_measured:.6g} "
              f"--start-s {start:g} --length-s {length:g} --out-visible V.mp4 --out-ir I.mkv")


#: What --plot can write (matplotlib's formats that need nothing beyond it).
PLOT_SUFFIXES = (".png", ".pdf", ".svg")
#: --ir-fps (or the sync file's ir_fps_measured) may differ from the IR container's rate by this factor at most:
#: a camera clock is off by a fraction of a percent; a container that gives 30 for a 9 Hz camera is 3.3x off.
IR_FPS_FACTOR = 5.0


def _recording(path, *, option: str) -> Path:
    """Check a recording before it is read: a video file, or a frame sequence (a folder or a %04d pattern)."""
    from wisar_common.inputs import input_file, path_text_problem, shown
    from stimuli.video import frame_files, is_sequence

    if not is_sequence(path):
        return input_file(path, option=option, what="video file")
    why = path_text_problem(Path(path))
    if why:
        raise InputError(f"{option} {shown(Path(path))}: cannot read it: {why}")
    frame_files(path)  # a folder without numbered frames, or a pattern that names none: one line saying so
    return Path(path)


def _inputs_and_outputs(args: argparse.Namespace, *, cut: bool) -> list:
    """Check every input and output path before anything is decoded; the inputs (for refuse_inputs)."""
    from wisar_common.inputs import input_file
    from wisar_common.outputs import check_output_file, distinct_outputs
    from stimuli.video import FOURCC_BY_SUFFIX

    inputs = [_recording(args.visible, option="VISIBLE"), _recording(args.ir, option="IR")]
    if getattr(args, "sync", None):
        inputs.append(input_file(args.sync, option="--sync", what="sync JSON file"))
    outputs = []
    if getattr(args, "json", None) is not None:
        outputs.append(("--json", check_output_file(args.json, inputs=inputs, option="--json", what="sync JSON")))
    if getattr(args, "plot", None) is not None:
        outputs.append(("--plot", check_output_file(args.plot, inputs=inputs, option="--plot", suffixes=PLOT_SUFFIXES,
                                                    what="correlation plot")))
    if cut:
        for option, path in (("--out-visible", args.out_visible), ("--out-ir", args.out_ir)):
            check_output_file(path, inputs=inputs, option=option, suffixes=FOURCC_BY_SUFFIX, what="video")
            if Path(path).exists():
                raise InputError(f"{option} {path}: exists; the cut writes new files (remove it or choose another "
                                 f"name)")
            outputs.append((option, path))
    distinct_outputs(outputs)
    return inputs


def _cut_numbers(args: argparse.Namespace, *, offset_s: float | None, ir_fps: float | None,
                 offset_from: str = "--offset-s", fps_from: str = "--ir-fps") -> None:
    """Refuse a cut that cannot be made before a frame is decoded: beyond the recordings, or above their rates.

    ``offset_s`` None: not known yet (``sync --cut`` measures it), only the visible recording is checked.
    """
    from stimuli.video import video_info

    # a frame sequence has no rate of its own: the one given (--visible-fps / --ir-fps, or the measured IR rate)
    from stimuli.video import is_sequence

    vinfo = video_info(args.visible, fps=getattr(args, "visible_fps", None) if is_sequence(args.visible) else None)
    iinfo = video_info(args.ir, fps=(getattr(args, "ir_fps", None) or ir_fps) if is_sequence(args.ir) else None)
    for name, info in (("VISIBLE", vinfo), ("IR", iinfo)):
        if not (math.isfinite(info.fps) and info.fps > 0) or info.frames < 1:
            raise InputError(f"{name} {getattr(args, name.lower())}: the container gives {info.frames} frames at "
                             f"{info.fps!r} fps; re-encode it with a frame rate (e.g. ffmpeg -r)")
    v_len = vinfo.frames / vinfo.fps
    if args.start_s is not None and args.start_s >= v_len:
        raise InputError(f"--start-s {args.start_s:g}: the visible recording lasts {v_len:.2f} s; start inside it")
    if args.length_s is not None and args.length_s > v_len:
        raise InputError(f"--length-s {args.length_s:g}: longer than the visible recording ({v_len:.2f} s, "
                         f"{vinfo.frames} frames); give a length inside it")
    top = max(vinfo.fps, iinfo.fps)
    if args.fps is not None and args.fps > top + 1e-9:
        raise InputError(f"--fps {args.fps:g}: above the recordings' frame rates (visible {vinfo.fps:g}, IR "
                         f"{iinfo.fps:g} fps); a higher rate only repeats frames: give at most {top:g}")
    if ir_fps is not None and not (iinfo.fps / IR_FPS_FACTOR <= ir_fps <= iinfo.fps * IR_FPS_FACTOR):
        raise InputError(f"{fps_from} {ir_fps:g}: the IR container says {iinfo.fps:g} fps; a clock {ir_fps / iinfo.fps:.3g}x "
                         f"off is not a camera's drift (allowed {1 / IR_FPS_FACTOR:g}x-{IR_FPS_FACTOR:g}x): check "
                         f"the value ('wisar sync' measures it)")
    if offset_s is not None:
        i_len = iinfo.frames / (ir_fps or iinfo.fps)
        if not -i_len < offset_s < v_len:
            raise InputError(f"{offset_from} {offset_s:+g} s: the recordings would not overlap (visible 0-{v_len:.2f} s, "
                             f"IR {i_len:.2f} s long, so the offset must be between {-i_len:+.2f} and {v_len:+.2f} s); "
                             f"measure it with 'wisar sync'")


def _sync(args: argparse.Namespace) -> int:
    from wisar_common.outputs import atomic_file
    from stimuli.sync import SyncConfig, plot_correlation, sync_files
    from stimuli.video import video_info

    if args.cut:
        missing = [o for o, v in (("--start-s", args.start_s), ("--length-s", args.length_s),
                                  ("--out-visible", args.out_visible), ("--out-ir", args.out_ir)) if v is None]
        if missing:
            raise InputError(f"--cut needs {', '.join(missing)} as well")
    else:
        given = [o for o, v in (("--start-s", args.start_s), ("--length-s", args.length_s),
                                ("--out-visible", args.out_visible), ("--out-ir", args.out_ir), ("--fps", args.fps))
                 if v is not None]
        if given:
            raise InputError(f"{', '.join(given)}: only with --cut (add --cut to write the aligned pair)")
    inputs = _inputs_and_outputs(args, cut=args.cut)  # every output checked before the analysis
    if args.cut:
        _cut_numbers(args, offset_s=None, ir_fps=None)
    W = None
    if args.calibration:
        from wisar_common.formats.calibration import load_calibration

        W = load_calibration(args.calibration).W_ir_to_visible
    # offsets beyond both recordings' lengths together cannot overlap: searching them finds nothing more
    total = sum(i.frames / i.fps for i in (video_info(args.visible, fps=args.visible_fps),
                                           video_info(args.ir, fps=args.ir_fps)) if i.fps > 0)
    max_offset_s = min(args.max_offset_s, max(total, 1.0))
    overlap = {} if args.min_overlap_s is None else {"min_overlap_s": args.min_overlap_s}
    result = sync_files(args.visible, args.ir, SyncConfig(max_offset_s=max_offset_s, **overlap),
                        show_progress=sys.stderr.isatty(),  # a bar on a terminal only: logs keep one error line
                        W_ir_to_visible=W, visible_fps=args.visible_fps, ir_fps=args.ir_fps)
    _print_result(result, args.visible, args.ir)
    if args.plot:
        with atomic_file(args.plot, inputs=inputs, option="--plot") as tmp:
            plot_correlation(result, tmp)
        print(f"wrote {args.plot}")
    if args.json:
        from wisar_common.outputs import dumps_json

        data = result.to_json()
        data.update({"visible": str(Path(args.visible)), "ir": str(Path(args.ir))})
        with atomic_file(args.json, inputs=inputs, option="--json") as tmp:
            tmp.write_text(dumps_json(data, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    if args.cut:
        _cut_numbers(args, offset_s=result.offset_s, ir_fps=result.ir_fps_measured, offset_from="the measured offset",
                     fps_from="the measured IR rate")
        _do_cut(args, offset_s=result.offset_s, ir_fps=result.ir_fps_measured)
    return 0


def _do_cut(args: argparse.Namespace, *, offset_s: float, ir_fps: float | None) -> None:
    from stimuli.sync import cut_pair

    n = cut_pair(args.visible, args.ir, offset_s=offset_s, ir_fps=ir_fps, visible_fps=args.visible_fps,
                 start_s=args.start_s,
                 length_s=args.length_s, out_visible=args.out_visible, out_ir=args.out_ir, out_fps=args.fps,
                 show_progress=True)
    print(f"wrote {args.out_visible} and {args.out_ir}: {n} frames each, the same frame rate")


def _cut(args: argparse.Namespace) -> int:
    from wisar_common.inputs import finite_field, read_versioned_json
    from stimuli.sync import SYNC_FORMAT

    _inputs_and_outputs(args, cut=True)
    offset, ir_fps = args.offset_s, args.ir_fps
    offset_from, fps_from = "--offset-s", "--ir-fps"
    if args.sync:
        data = read_versioned_json(args.sync, SYNC_FORMAT)
        offset = finite_field(data.get("offset_s"), name="offset_s", source=args.sync, lo=-1e6, hi=1e6,
                              what="seconds on the visible clock")
        offset_from = f"{args.sync}: field 'offset_s'"
        if ir_fps is None:
            ir_fps = finite_field(data.get("ir_fps_measured"), name="ir_fps_measured", source=args.sync, lo=0.0,
                                  hi=10000.0, lo_open=True, what="frames per second")
            fps_from = f"{args.sync}: field 'ir_fps_measured'"
    _cut_numbers(args, offset_s=offset, ir_fps=ir_fps, offset_from=offset_from, fps_from=fps_from)
    _do_cut(args, offset_s=offset, ir_fps=ir_fps)
    return 0
