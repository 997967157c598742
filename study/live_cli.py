"""``wisar live``: the fused display from two camera streams, as a search team watches it in the field.

    wisar live --visible SRC --ir SRC --calibration FILE [--record DIR] [--duration-s S] [--stats FILE]

SRC is a V4L2 device (``/dev/video0``), any URL FFmpeg reads (``udp://127.0.0.1:5000``, ``rtsp://...``)
or a video file replayed at its own rate. The engine is :mod:`stimuli.live` (no window); the window is
:mod:`study.live_window`. See docs/live.md.
"""

from __future__ import annotations

import argparse
import math
import sys

from wisar_common.argtypes import positive_int, positive_number, window_size
from wisar_common.errors import InputError

#: How long the command waits for each stream's first frame before it gives up (exit 2).
FIRST_FRAME_TIMEOUT_S = 3.0
MODES = ("combined", "side_by_side", "checkerboard", "visible", "ir")


def _lag_ms(text: str) -> float | None:
    if text.strip().lower() == "auto":
        return None
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and abs(v) <= 5000):
        raise argparse.ArgumentTypeError(f"expected 'auto' or milliseconds between -5000 and 5000, got {text!r}")
    return v


def register(subparsers) -> None:
    """Add the ``live`` sub-command."""
    from stimuli.fusion_cli import add_fusion_options  # the options of wisar fuse, with its texts
    from stimuli.fusion.settings import THESIS_FUSION

    p = subparsers.add_parser(
        "live", help="the fused display from two live camera streams (devices, UDP/RTSP URLs, replayed files)",
        description="Show two camera streams fused live, as wisar fuse fuses files: the heat overlay of thesis "
                    "Eq. 2.5/2.6 (flickered), side by side, checkerboard, visible or IR only, switched by keys "
                    "(h in the window lists them). Frames are stamped on arrival and paired by time with the IR "
                    "lag (--ir-lag-ms, or estimated live from the two streams' motion). A stream that stops is "
                    "shown frozen and marked, and reconnects by itself. See docs/live.md.")
    p.add_argument("--visible", required=True, metavar="SRC",
                   help="visible stream: /dev/videoN, a URL FFmpeg reads (udp://HOST:PORT, rtsp://...), or a video file")
    p.add_argument("--ir", required=True, metavar="SRC", help="IR stream, the same kinds")
    p.add_argument("--calibration", required=True, metavar="FILE", help="calibration.json of the mount")
    p.add_argument("--record", metavar="DIR", default=None,
                   help="also record both raw streams as they arrive (FFV1 segments + per-frame stamps; needs ffmpeg)")
    p.add_argument("--segment-s", type=positive_number, default=60.0, help="recording segment length, seconds (default 60)")
    p.add_argument("--duration-s", type=positive_number, default=None, help="stop after this many seconds (default: until q)")
    p.add_argument("--stats", metavar="FILE", default=None,
                   help="write the stats (frames received/paired/shown/skipped, latency, lag, refinement) as JSON at the end")
    p.add_argument("--mode", choices=MODES, default="combined", help="display mode at start (default combined)")
    t = THESIS_FUSION
    add_fusion_options(p, default_note=f"the thesis values ({t.threshold}, {t.alpha:g}, {t.hue_deg:g}, flicker "
                                       f"{t.flicker_on_s:g},{t.flicker_off_s:g})")
    p.add_argument("--ir-gain", metavar="auto|LO,HI", help="for 16-bit IR (a V4L2 Y16 device), as wisar fuse --ir-gain")
    p.add_argument("--ir-lag-ms", type=_lag_ms, default=None, metavar="MS|auto",
                   help="how much later the IR stream delivers a moment than the visible one, ms; "
                        "'auto' (default): estimated live from the two streams' motion, as wisar sync does")
    p.add_argument("--max-lag-ms", type=positive_number, default=1000.0, help="largest lag the estimate searches (default 1000)")
    p.add_argument("--refine", action="store_true",
                   help="correct the calibration's alignment on the fly (ECC on gradient images, bounded, applied only "
                        "when it clearly lines the edges up better); key r toggles it")
    p.add_argument("--squares", type=positive_int, default=8, metavar="N", help="checkerboard squares across the width (default 8)")
    p.add_argument("--undistort", action="store_true", help="show the visible frame undistorted too")
    p.add_argument("--fullscreen", action="store_true", help="start fullscreen (F11 toggles)")
    p.add_argument("--window-size", type=window_size, default=(1920, 1080), metavar="WxH",
                   help="window size (default 1920x1080)")
    from wisar_common.outputs import cli_errors

    p.set_defaults(func=cli_errors(run_live))


def _open_readers(args):
    """Both readers, started, each with its first frame: or InputError within a few seconds."""
    from stimuli.live.sources import SourceSpec, StreamReader, open_source

    specs = {"visible": SourceSpec.parse(args.visible), "ir": SourceSpec.parse(args.ir)}
    # one after the other: OpenCV's FFmpeg backend opens one capture at a time anyway, and a
    # failure of the first is then reported without waiting for the second's timeout
    caps = {}
    for name, spec in specs.items():
        try:
            caps[name] = open_source(spec, open_timeout_s=FIRST_FRAME_TIMEOUT_S)
        except OSError as exc:
            for cap in caps.values():
                cap.release()
            raise InputError(f"--{name} {exc}") from None
    readers = {n: StreamReader(specs[n], n, cap=caps[n]).start() for n in specs}
    firsts = {}
    for name, r in readers.items():
        firsts[name] = r.first_frame(FIRST_FRAME_TIMEOUT_S)
    missing = [n for n, f in firsts.items() if f is None]
    if missing:
        for r in readers.values():
            r.close(1.0)
        n = missing[0]
        raise InputError(f"--{n} {specs[n].text}: opened, but no frame came within {FIRST_FRAME_TIMEOUT_S:g} s; "
                         f"is the sender running?")
    return readers, firsts


def run_live(args: argparse.Namespace) -> int:
    import os
    import shutil

    # FFmpeg's decoder warnings (a UDP stream joined between key frames) would flood the terminal
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    import cv2

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # the failure is said in one line
    from pathlib import Path

    from wisar_common.formats.calibration import load_calibration
    from wisar_common.outputs import check_folder, check_output_file, write_json_atomic
    from stimuli.fusion import FramePipeline
    from stimuli.fusion.settings import THESIS_FUSION
    from stimuli.fusion_cli import _ir_gain_option, fusion_overrides
    from stimuli.ir_input import IrInput, palette_problem
    from stimuli.live.app import LiveApp, LiveOptions
    from stimuli.live.view import LiveSettings
    from stimuli.video import size_problem

    settings = THESIS_FUSION.replace(**fusion_overrides(args))
    if args.stats:
        # never onto a file the command reads (a replayed video, the calibration), a folder or a bad name
        check_output_file(args.stats, inputs=(args.visible, args.ir, args.calibration), option="--stats",
                          suffixes=(".json",), what="stats file")
    if args.record:
        if shutil.which("ffmpeg") is None:
            raise InputError("--record needs ffmpeg on the PATH (apt install ffmpeg); or leave --record out")
        rec = Path(args.record)
        if rec.exists() and not rec.is_dir():
            raise InputError(f"--record {rec}: is a file; give a folder (it is created if missing)")
        if (rec / "recording.json").exists():
            raise InputError(f"--record {rec}: already holds a recording (recording.json); give a new folder")
        check_folder(rec if rec.is_dir() else rec.parent, option="--record", what="recording")
    cal = load_calibration(args.calibration)
    ir_input = IrInput() if args.ir_gain is None else IrInput(gain=_ir_gain_option(args.ir_gain))
    try:
        pipeline = FramePipeline(cal, threshold=settings.threshold, alpha=settings.alpha, hue_deg=settings.hue_deg,
                                 undistort_visible=args.undistort, ir_input=ir_input)
    except ValueError as exc:
        raise InputError(f"--threshold: {exc}") from None

    readers, firsts = _open_readers(args)
    try:
        for name, cam in (("visible", cal.visible), ("ir", cal.ir)):
            img = firsts[name].image
            msg = size_problem((img.shape[1], img.shape[0]), cam.image_size, camera=name,
                               calibration=str(args.calibration))
            if msg:
                raise InputError(f"--{name} {readers[name].spec.text}: frames {msg}")
        refusal = palette_problem(firsts["ir"].image, readers["ir"].spec.text)
        if refusal:
            raise InputError(f"--ir {refusal}")
        recorder = None
        if args.record:
            from stimuli.live.record import Recorder

            streams = {}
            for name in ("visible", "ir"):
                img = firsts[name].image
                grey = img.ndim == 2 or name == "ir"  # the IR stream is grey (checked above): one channel kept
                streams[name] = ((img.shape[1], img.shape[0]), grey, readers[name].fps or 30.0)
            recorder = Recorder(args.record, streams, segment_s=args.segment_s)
        live = LiveSettings(mode=args.mode, threshold=settings.threshold, option_threshold=settings.threshold,
                            alpha=settings.alpha, hue_deg=settings.hue_deg, flicker_on_s=settings.flicker_on_s,
                            flicker_off_s=settings.flicker_off_s, flicker_enabled=settings.flicker_off_s > 0,
                            lag_s=0.0 if args.ir_lag_ms is None else args.ir_lag_ms / 1000.0,
                            lag_auto=args.ir_lag_ms is None, refine=args.refine, squares=args.squares,
                            fullscreen=args.fullscreen)
        app = LiveApp(readers["visible"], readers["ir"], pipeline, live,
                      LiveOptions(refine=args.refine, max_lag_s=args.max_lag_ms / 1000.0), recorder=recorder)
    except BaseException:
        for r in readers.values():
            r.close(1.0)
        raise
    from study.live_window import run_window

    for name, r in readers.items():
        img = firsts[name].image
        print(f"{name}: {r.spec.text} ({img.shape[1]}x{img.shape[0]}, {r.fps:g} fps)", file=sys.stdout)
    print("showing; press h in the window for the keys, q to quit", file=sys.stdout, flush=True)
    ended = "interrupted"
    try:
        ended = run_window(app, size=args.window_size, fullscreen=args.fullscreen, duration_s=args.duration_s)
    finally:
        app.close()
        stats = app.stats()
        stats["ended"] = ended
        if args.stats:
            write_json_atomic(args.stats, stats)
    _print_stats(stats)
    return 0


def _print_stats(stats: dict) -> None:
    for name, s in stats["streams"].items():
        lat = s["latency_ms"]
        print(f"{name}: {s['received']} frames received, {s['shown']} shown, {s['skipped']} skipped, "
              f"{s['reconnects']} reconnects; arrival to screen median {lat['median']} ms, p95 {lat['p95']} ms",
              file=sys.stdout)
    lag = stats["lag"]
    print(f"IR lag {lag['lag_ms']:+.1f} ms ({lag['mode']}, {lag['estimates']} estimates)", file=sys.stdout)
    if stats["refinement"]:
        r = stats["refinement"]
        print(f"registration: correction {r['applied']}, {r['accepted']} of {r['attempts']} estimates agreed",
              file=sys.stdout)
    if stats["recording"]:
        rec = stats["recording"]
        print("recorded to " + rec["folder"] + ": " + ", ".join(
            f"{n} {rec[n]['written']} frames ({rec[n]['dropped']} dropped)" for n in ("visible", "ir")), file=sys.stdout)
    for m in stats["messages"]:
        print(m, file=sys.stdout)
