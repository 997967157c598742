"""``wisar fuse``: write a fused, side-by-side or checkerboard video from a
visible + IR video pair and a calibration (thesis 2.3.2, Figs. 2.7, 3.1, 3.2).

Two ways to name the input::

    wisar fuse --visible V.mp4 --ir I.mp4 --calibration calibration.json --out fused.mp4
    wisar fuse SET VIDEO_ID --out fused.mp4          (paths from SET/manifest.json)

The fusion settings (threshold, alpha, hue, flicker) are the set's (its
manifest's ``fusion``; the thesis values for a set without one), or without a
set the thesis values with the overlay always on; each option overrides one.
The IR may be 8-bit video, 16-bit video or a folder of 16-bit frames (the set's
``ir_input`` says how counts become grey; ``--ir-gain`` without a set).
Palette-coloured IR is refused. See ``docs/fusion.md``.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

from wisar_common.argtypes import positive_int
from wisar_common.errors import InputError
from stimuli.fusion.settings import THESIS_FUSION  # standard library only: the help texts name the thesis values

MODES = ("fused", "side_by_side", "checkerboard")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``fuse`` sub-command."""
    p = subparsers.add_parser(
        "fuse", help="write a fused (or side-by-side, checkerboard) video from a visible + IR pair",
        description="Fuse a visible and an infrared video with the magenta heat overlay of thesis "
                    "Eq. 2.5/2.6 (or show them side by side, or as a checkerboard to judge the "
                    "alignment) and write the result as a video. Name the input either as a "
                    "stimulus set and a video id (SET VIDEO_ID) or with --visible, --ir and "
                    "--calibration. Prints the frames per second reached.")
    p.add_argument("set", nargs="?", metavar="SET", help="stimulus set folder (with manifest.json)")
    p.add_argument("video_id", nargs="?", metavar="VIDEO_ID", help="id of a video in SET's manifest")
    p.add_argument("--visible", metavar="FILE", help="visible video (instead of SET VIDEO_ID)")
    p.add_argument("--ir", metavar="FILE", help="infrared video, same frame count (instead of SET VIDEO_ID)")
    p.add_argument("--calibration", metavar="FILE", help="calibration.json of the mount (instead of SET VIDEO_ID)")
    p.add_argument("--out", required=True, metavar="FILE",
                   help="output video: .mp4 (small, lossy), .mkv (lossless FFV1) or .avi (MJPG)")
    p.add_argument("--mode", choices=MODES, default="fused",
                   help="fused: heat overlay on the visible frame (default); side_by_side: visible left, "
                        "IR right (Fig. 3.1); checkerboard: alternating squares of both, to judge alignment")
    t = THESIS_FUSION
    add_fusion_options(p, default_note=f"the set's manifest 'fusion', or without a set the thesis values "
                                       f"({t.threshold}, {t.alpha:g}, {t.hue_deg:g}) with the overlay always on")
    p.add_argument("--ir-gain", metavar="auto|LO,HI",
                   help="without a set, for 16-bit IR: 'auto' (per-frame 1st-99th percentile, the default) or "
                        "fixed raw counts LO,HI shown as black and white")
    p.add_argument("--squares", type=positive_int, default=8, metavar="N",
                   help="checkerboard squares across the width (default 8)")
    p.add_argument("--undistort", action="store_true",
                   help="show the visible frame undistorted too (default: as recorded)")
    from wisar_common.outputs import cli_errors

    p.set_defaults(func=cli_errors(run_fuse))


def add_fusion_options(p: argparse.ArgumentParser, *, default_note: str) -> None:
    """The options that override a set's fusion settings (``wisar fuse`` and ``wisar run``).

    Every default is None: the setting is the set's (or the thesis value, :data:`THESIS_FUSION`) unless given.
    """
    t = THESIS_FUSION
    p.add_argument("--threshold", default=None, metavar="T",
                   help=f"when an IR pixel is hot: a grey level 0-255 (thesis: {t.threshold}), 'otsu', a percentile "
                        "'pNN' (e.g. p99; saturated pixels stay hot), 'scene[:K[:N]]' (each pixel against its "
                        "surround, K spreads; for auto-gained real IR), 'global[:K[:N]]' (one level per frame: median "
                        "+ K spreads over N frames) or a temperature 'NNC' for radiometric IR (e.g. 30C); "
                        f"default: {default_note}")
    p.add_argument("--alpha", default=None, metavar="A", help=f"overlay opacity 0-1 (thesis: {t.alpha:g})")
    p.add_argument("--hue", default=None, metavar="DEG",
                   help=f"overlay hue in degrees 0-360 (thesis: {t.hue_deg:g}, magenta)")
    p.add_argument("--flicker", default=None, metavar="ON_S,OFF_S",
                   help="overlay on for ON_S seconds and off for OFF_S seconds, repeating (starts on at the "
                        f"first frame; thesis: {t.flicker_on_s:g},{t.flicker_off_s:g}); 'off' for always on")


def fusion_overrides(args: argparse.Namespace) -> dict:
    """The fusion options given on the command line, as FusionSettings field values (absent ones left out).

    Raises
    ------
    InputError
        One line naming the option, what came and what was expected.
    """
    from stimuli.fusion import Flicker, parse_threshold

    out: dict = {}
    if args.threshold is not None:
        try:
            out["threshold"] = parse_threshold(args.threshold)
        except ValueError as exc:
            raise InputError(f"--threshold: {exc}") from None
    if args.alpha is not None:
        out["alpha"] = _number(args.alpha, "--alpha", 0.0, 1.0,
                               f"an opacity between 0 and 1 (e.g. {THESIS_FUSION.alpha:g})")
    if args.hue is not None:
        out["hue_deg"] = _number(args.hue, "--hue", 0.0, 360.0,
                                 f"a hue in degrees between 0 and 360 (e.g. {THESIS_FUSION.hue_deg:g})")
    if args.flicker is not None:
        if args.flicker.strip().lower() in ("off", "none"):
            out["flicker_on_s"], out["flicker_off_s"] = 1.0, 0.0
        else:
            try:
                f = Flicker.parse(args.flicker)
            except ValueError as exc:
                raise InputError(f"--flicker: {exc} (or 'off')") from None
            out["flicker_on_s"], out["flicker_off_s"] = float(f.on_s), float(f.off_s)
    return out


def _ir_gain_option(text: str | None):
    from stimuli.ir_input import IrGain

    if text is None or text.strip().lower() == "auto":
        return IrGain("auto", percentiles=(1.0, 99.0))
    try:
        lo, hi = (float(v) for v in text.split(","))
        return IrGain("fixed", counts=(lo, hi))
    except ValueError:
        raise InputError(f"--ir-gain must be 'auto' or raw counts LO,HI with LO < HI (e.g. 2600,2750), "
                         f"got {text!r}") from None


def _number(text: str, option: str, lo: float, hi: float, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not lo <= value <= hi:
        raise InputError(f"{option} must be {what}, got {text!r}")
    return value


def _sources(args: argparse.Namespace) -> tuple[Path, Path, Path, object]:
    """(visible, ir, calibration, stimulus set or None) from SET VIDEO_ID or the three options."""
    named = [o for o in ("visible", "ir", "calibration") if getattr(args, o)]
    if args.set is not None:
        if named:
            raise InputError(f"give either SET VIDEO_ID or --visible/--ir/--calibration, not both "
                             f"(got SET {args.set!r} and --{', --'.join(named)})")
        if args.video_id is None:
            raise InputError(f"missing VIDEO_ID after SET {args.set!r}: say which video of the set to fuse "
                             f"('wisar check {args.set}' lists them)")
        from stimuli.stimulus_set import load_set

        sset = load_set(args.set)
        video = sset.video(args.video_id)
        args._set_files = [sset.manifest_path] + [p for v in sset.videos for p in (v.visible, v.ir, v.targets)]
        return video.visible, video.ir, sset.calibration, (sset, video)
    missing = [o for o in ("visible", "ir", "calibration") if not getattr(args, o)]
    if missing:
        raise InputError(f"missing --{', --'.join(missing)}: give --visible, --ir and --calibration, "
                         f"or a stimulus set and video id (wisar fuse SET VIDEO_ID --out FILE)")
    return Path(args.visible), Path(args.ir), Path(args.calibration), None


def run_fuse(args: argparse.Namespace) -> int:
    import numpy as np

    from wisar_common.formats.calibration import load_calibration
    from wisar_common.progress import progress
    from stimuli.fusion import FramePipeline
    from stimuli.ir_input import IrInput, check_frame_folder, ir_source_info, iter_ir_frames, palette_problem
    from stimuli.video import (FOURCC_BY_SUFFIX, VideoWriter, frame_count_problem, iter_frames, size_problem,
                               video_info)

    vis_path, ir_path, cal_path, from_set = _sources(args)
    overrides = fusion_overrides(args)
    if from_set is not None:
        if args.ir_gain is not None:
            raise InputError(f"--ir-gain is for IR named with --ir; the set {args.set} says how its IR is gained "
                             f"(manifest 'ir_input'); change it there")
        sset, entry = from_set
        base, ir_input = sset.fusion_settings(), sset.ir_input_settings()
    else:
        entry = None
        base, ir_input = THESIS_FUSION.replace(flicker_off_s=0.0), None
    settings = base.replace(**overrides)
    out_path = Path(args.out)
    if out_path.suffix.lower() not in FOURCC_BY_SUFFIX:
        raise InputError(f"--out {out_path}: unsupported video suffix {out_path.suffix!r}; "
                         f"use one of {', '.join(FOURCC_BY_SUFFIX)}")
    if not out_path.parent.is_dir():
        raise InputError(f"--out {out_path}: folder {out_path.parent} does not exist; create it first")
    from wisar_common.outputs import check_folder, refuse_inputs

    inputs = [vis_path, ir_path, cal_path, *getattr(args, "_set_files", [])]
    refuse_inputs(out_path, inputs)  # before any work: never write over the videos being read
    check_folder(out_path.parent, option="--out", what="video")

    cal = load_calibration(cal_path)
    vinfo, iinfo = video_info(vis_path, fps=entry.fps if entry else None), ir_source_info(ir_path)
    if ir_input is None:
        ir_input = IrInput(bits=16, gain=_ir_gain_option(args.ir_gain)) if iinfo.bits == 16 else (
            IrInput() if args.ir_gain is None else IrInput(gain=_ir_gain_option(args.ir_gain)))
    elif iinfo.bits != ir_input.bits:
        raise InputError(f"{ir_path}: holds {iinfo.bits}-bit frames but {sset.manifest_path} says ir_input bits "
                         f"{ir_input.bits}; fix 'ir_input' in the manifest (wisar check {args.set} lists it)")
    if iinfo.folder:
        check_frame_folder(ir_path)  # one size and bit depth, before anything is written
    first_ir = next(iter_ir_frames(ir_path), None)
    if first_ir is None:
        raise InputError(f"{ir_path}: no frame could be decoded; is it a video or a folder of frames?")
    refusal = palette_problem(first_ir, ir_path)
    if refusal:
        raise InputError(refusal)
    for path, size, cam, name in ((vis_path, vinfo.size, cal.visible, "visible"), (ir_path, iinfo.size, cal.ir, "ir")):
        msg = size_problem(size, cam.image_size, camera=name, calibration=str(cal_path))
        if msg:
            raise InputError(f"{path}: frames {msg}")
    msg = frame_count_problem(vinfo.frames, iinfo.frames)
    if msg:
        raise InputError(f"{vis_path}: {msg}")
    if vinfo.fps > 0 and iinfo.fps > 0 and abs(vinfo.fps - iinfo.fps) > 0.01:
        raise InputError(f"{vis_path} runs at {vinfo.fps:g} fps but {ir_path} at {iinfo.fps:g} fps; frame k of "
                         f"both must be taken at the same moment: resample one video to the other's frame rate "
                         f"(e.g. ffmpeg -i IN -r {vinfo.fps:g} OUT) before fusing")
    fps = vinfo.fps if vinfo.fps > 0 else (iinfo.fps if iinfo.fps > 0 else (entry.fps if entry else 0.0))
    if not fps > 0:
        raise InputError(f"{vis_path}: the container gives no frame rate; re-encode it with one")
    try:
        pipeline = FramePipeline(cal, threshold=settings.threshold, alpha=settings.alpha, hue_deg=settings.hue_deg,
                                 undistort_visible=args.undistort, ir_input=ir_input)
    except ValueError as exc:
        where = "--threshold" if "threshold" in overrides or from_set is None else \
            f"{sset.manifest_path}: field 'fusion.threshold'"
        raise InputError(f"{where}: {exc}") from None
    flicker = settings.flicker if settings.flicker_off_s > 0 else None
    W, H = pipeline.visible_size
    if args.mode == "side_by_side":
        w, h = pipeline.ir_size
        size = (W + max(1, int(round(w * H / h))), H)
    else:
        size = (W, H)

    from wisar_common.outputs import atomic_file

    source = ("the set's" if from_set else "thesis values") + (", with options" if overrides else "")
    used = f"{settings.describe()} ({source}); IR: {ir_input.describe()}"
    frames = 0
    fuse_s = 0.0
    from stimuli.fusion import PaintedTally

    tally = PaintedTally()  # what the threshold paints, for the warning after the video is written
    start = time.perf_counter()
    with atomic_file(out_path, inputs=inputs) as tmp:
        with VideoWriter(tmp, fps=fps, size=size, pad_odd=True) as writer:
            if writer.padding_note:
                used += f"; {writer.padding_note}"
            pairs = itertools.zip_longest(iter_frames(vis_path), iter_ir_frames(ir_path))
            for visible, ir in progress(pairs, total=vinfo.frames, desc=f"fuse {args.mode}"):
                if visible is None or ir is None:
                    short, other = (vis_path, ir_path) if visible is None else (ir_path, vis_path)
                    raise InputError(f"{short} ended after {frames} frames but {other} goes on; the visible and "
                                     f"IR videos must have the same number of frames (trim one)")
                t0 = time.perf_counter()
                if args.mode == "fused" and (flicker is None or flicker.frame_shows_overlay(frames, fps)):
                    # the threshold's statistics once per frame, for the overlay and the tally alike
                    frame, painted = pipeline.fused_painted(visible, ir, out=visible)
                    tally.add(*painted)
                else:  # no overlay on this frame: what it would paint, and the scene window moves on
                    tally.add(*pipeline.painted(ir, advance=True))
                    if args.mode == "fused":
                        frame = pipeline.shown_visible(visible)
                    elif args.mode == "side_by_side":
                        frame = pipeline.side_by_side(visible, ir)
                    else:
                        frame = pipeline.checkerboard(visible, ir, squares=args.squares)
                fuse_s += time.perf_counter() - t0
                writer.write(np.ascontiguousarray(frame))
                frames += 1
        if frames == 0:
            raise InputError(f"{vis_path}: no frame could be decoded; is it a video?")
        writer.verify()  # a full disk is silent in OpenCV: read the file back before it replaces --out
    total_s = time.perf_counter() - start
    stored = writer.stored_size
    print(f"wrote {out_path}: {frames} frames {stored[0]}x{stored[1]}, mode {args.mode}, "
          f"{frames / total_s:.1f} frames/s overall (decode + {args.mode} + encode), "
          f"{args.mode} alone {frames / max(fuse_s, 1e-9):.1f} frames/s", file=sys.stdout)
    print(f"settings: {used}", file=sys.stdout)
    print(f"threshold: {tally.summary()}", file=sys.stdout)
    for w in tally.warnings():
        print(f"wisar fuse: warning: {w}", file=sys.stderr)
    return 0
