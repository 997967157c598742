"""``wisar sync`` (time offset of a visible and an IR recording) and ``wisar cut`` (the aligned pair).

See :mod:`stimuli.sync` for the method and docs/stimuli.md for the recipe.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from wisar_common.argtypes import seconds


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
    p.add_argument("--max-offset-s", type=_positive, default=30.0,
                   help="search offsets within +- this many seconds (default 30)")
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
    p.set_defaults(func=_sync)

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
    c.set_defaults(func=_cut)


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


def _sync(args: argparse.Namespace) -> int:
    from wisar_common.errors import InputError
    from wisar_common.outputs import write_json_atomic
    from stimuli.sync import SyncConfig, plot_correlation, sync_files

    if args.cut:
        missing = [o for o, v in (("--start-s", args.start_s), ("--length-s", args.length_s),
                                  ("--out-visible", args.out_visible), ("--out-ir", args.out_ir)) if v is None]
        if missing:
            raise InputError(f"--cut needs {', '.join(missing)} as well")
    W = None
    if args.calibration:
        from wisar_common.formats.calibration import load_calibration

        W = load_calibration(args.calibration).W_ir_to_visible
    result = sync_files(args.visible, args.ir, SyncConfig(max_offset_s=args.max_offset_s),
                        show_progress=sys.stderr.isatty(),  # a bar on a terminal only: logs keep one error line
                        W_ir_to_visible=W, visible_fps=args.visible_fps, ir_fps=args.ir_fps)
    _print_result(result, args.visible, args.ir)
    if args.plot:
        plot_correlation(result, args.plot)
        print(f"wrote {args.plot}")
    if args.json:
        data = result.to_json()
        data.update({"visible": str(Path(args.visible)), "ir": str(Path(args.ir))})
        write_json_atomic(args.json, data)
        print(f"wrote {args.json}")
    if args.cut:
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
    from wisar_common.inputs import read_versioned_json
    from stimuli.sync import SYNC_FORMAT

    offset, ir_fps = args.offset_s, args.ir_fps
    if args.sync:
        data = read_versioned_json(args.sync, SYNC_FORMAT)
        offset = float(data["offset_s"])
        if ir_fps is None:
            ir_fps = float(data["ir_fps_measured"])
    _do_cut(args, offset_s=offset, ir_fps=ir_fps)
    return 0
