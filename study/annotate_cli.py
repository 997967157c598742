"""``wisar annotate SET VIDEO_ID``: mark the targets of one video of a stimulus set in a window.

See :mod:`study.annotate` (the model, the CSV) and :mod:`study.annotate_window` (the window, the keys).
"""

from __future__ import annotations

import argparse

from wisar_common.argtypes import window_size


def register(subparsers) -> None:
    """Add the ``annotate`` sub-command to the ``wisar`` parser."""
    p = subparsers.add_parser(
        "annotate", help="mark the targets of one video of a stimulus set in a window",
        description="Open a window on one visible + IR pair of a stimulus set: step, scrub and play it, draw a "
                    "box around each target on a few key frames, set its kind and variant, mark where it "
                    "enters and leaves the view, fill the frames between (linear or tracked), and write the "
                    "video's targets CSV (atomically; an existing file is loaded for editing). detectable_in is "
                    "proposed from the IR pixels at the study threshold; you confirm what is visible by eye. "
                    "Every action has a key, listed in the window.")
    p.add_argument("set", metavar="SET", help="the stimulus set folder (with manifest.json)")
    p.add_argument("video_id", metavar="VIDEO_ID", help="the video's id in manifest.json, e.g. v1")
    p.add_argument("--size", type=window_size, default=(1280, 720), help="window size WIDTHxHEIGHT (default 1280x720)")
    p.add_argument("--protocol", metavar="FILE", help="the study's protocol, whose [[targets]] kinds the K key cycles "
                   "through (default: the one the set names, else the preset thesis2009: person, circle)")
    p.set_defaults(func=_annotate)


def open_annotation(set_dir, video_id: str, *, threshold: int | str | None = None, protocol: str | None = None):
    """Everything the window needs for one video: (source, annotation, targets path, pipeline, config).

    Parameters
    ----------
    protocol : str, optional
        A protocol file or preset name whose ``[[targets]]`` kinds the annotation marks; default the set's
        (``"protocol"`` of its manifest), else the preset ``thesis2009`` (``person``, ``circle``).
    threshold : int or str, optional
        When an IR pixel is hot for the ``detectable_in`` proposal (see
        :class:`study.annotate.AnnotateConfig`); default: the set's
        ``fusion.threshold`` (the thesis' 150 for a set without one).

    Raises
    ------
    InputError
        If the set, the video or the calibration cannot be read, or an existing targets CSV is malformed
        (it is then left untouched).
    """
    from wisar_common.formats.calibration import load_calibration
    from wisar_common.errors import InputError
    from stimuli.fusion import FramePipeline
    from stimuli.stimulus_set import load_set
    from study.annotate import AnnotateConfig, Annotation, PairSource

    from stimuli.fusion.modes import read_protocol

    s = load_set(set_dir)
    study_protocol = read_protocol(protocol, stimulus_set=s)
    kinds = study_protocol.targets.kind_names
    v = s.video(video_id)
    ir_input = s.ir_input_settings()
    if ir_input.bits != 8 or v.ir.is_dir():
        raise InputError(f"{s.manifest_path}: video {video_id}'s IR is {ir_input.bits}-bit"
                         f"{' frames in a folder' if v.ir.is_dir() else ''}; wisar annotate reads 8-bit grey IR "
                         f"video: annotate an 8-bit export of the same frames (the boxes are in visible pixels, "
                         f"so the targets CSV holds for the 16-bit set too)")
    if threshold is None:
        threshold = s.fusion_settings().threshold
    try:
        config = AnnotateConfig(threshold=threshold)
    except ValueError as exc:
        raise InputError(f"{s.manifest_path}: field 'fusion.threshold': {exc}") from None
    source = PairSource(v.visible, v.ir, cache_frames=config.cache_frames, fps=v.fps)
    cal = load_calibration(s.calibration)
    if tuple(cal.visible.image_size) != tuple(source.visible_size) or tuple(cal.ir.image_size) != tuple(source.ir_size):
        raise InputError(f"{s.calibration}: the calibration is for {cal.visible.image_size} / {cal.ir.image_size} "
                         f"frames, the videos of {video_id} are {source.visible_size} / {source.ir_size}; "
                         f"calibrate at the videos' resolution")
    pipeline = FramePipeline(cal, threshold=config.threshold)
    if v.targets.exists():
        from stimuli.check import targets_problems

        # the same checks as 'wisar check': a box outside the image or past the last frame, or a kind the
        # protocol does not declare, is refused, not loaded
        problems = targets_problems(v.targets, n_frames=v.frames, size=source.visible_size, label=f"{video_id}.targets",
                                    protocol=study_protocol)
        if problems:
            source.close()
            more = f" (and {len(problems) - 1} more; 'wisar check {set_dir}' lists them all)" if len(problems) > 1 else ""
            raise InputError(f"{problems[0]}{more}; the file is left as it is: fix it, or move it away to start afresh")
        ann = Annotation.from_csv(v.targets, n_frames=v.frames, image_size=source.visible_size, kinds=kinds)
    else:
        ann = Annotation(v.frames, source.visible_size, kinds=kinds)
    return source, ann, v.targets, pipeline, config


def _annotate(args: argparse.Namespace) -> int:
    from study.annotate_window import AnnotateWindow

    source, ann, path, pipeline, config = open_annotation(args.set, args.video_id, protocol=args.protocol)
    win = AnnotateWindow(source, ann, path, pipeline=pipeline, config=config, size=args.size,
                         title=f"wisar annotate {args.video_id}")
    try:
        win.run()
    finally:
        win.close()
        source.close()
    print(win.message)
    return 0
