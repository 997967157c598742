"""The ``wisar calibrate --from-points`` / ``--from-similarity`` options (see :mod:`stimuli.calibration.factory`)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from wisar_common.argtypes import positive_number
from wisar_common.errors import InputError


#: The largest frame side --visible-size / --ir-size take (a 16K frame is 15360 wide).
MAX_SIDE_PX = 20000
#: --from-similarity's SCALE (visible pixels per IR pixel) range: a factor of 1000 either way is no camera pair.
SCALE_RANGE = (1e-3, 1e3)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        w = h = 0
    if not (1 <= w <= MAX_SIDE_PX and 1 <= h <= MAX_SIDE_PX):
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels (1-{MAX_SIDE_PX} each), e.g. 640x512, "
                                         f"got {text!r}")
    return w, h


def _similarity(text: str) -> tuple[float, float, float]:
    try:
        scale, dx, dy = (float(v) for v in str(text).split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SCALE,DX,DY (visible pixels per IR pixel, offset in visible "
                                         f"pixels), e.g. 2.0,-12,8, got {text!r}") from None
    if not all(math.isfinite(v) for v in (scale, dx, dy)):
        raise argparse.ArgumentTypeError(f"SCALE,DX,DY must be finite numbers (no nan or inf), got {text!r}")
    if not SCALE_RANGE[0] <= scale <= SCALE_RANGE[1]:
        raise argparse.ArgumentTypeError(f"SCALE must be > 0, from {SCALE_RANGE[0]:g} to {SCALE_RANGE[1]:g} visible "
                                         f"pixels per IR pixel (e.g. 2.0), got {scale:g}")
    return scale, dx, dy


def add_factory_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("calibration without a rig (docs/calibration.md)")
    g.add_argument("--from-points", metavar="POINTS.csv",
                   help="matched pixel pairs, columns visible_x,visible_y,ir_x,ir_y (optional name); at least 4, "
                        "not on one line: a robust homography IR -> visible, residual printed, outliers named")
    g.add_argument("--from-similarity", metavar="SCALE,DX,DY", type=_similarity,
                   help="a factory alignment (FLIR MSX Real2IR + offset, DJI dual camera): visible = centre + "
                        "SCALE x (IR - IR centre) + (DX, DY), SCALE visible pixels per IR pixel")
    g.add_argument("--visible-size", metavar="WxH", type=_size, help="visible frame size (with --from-*)")
    g.add_argument("--ir-size", metavar="WxH", type=_size, help="IR frame size (with --from-*)")
    g.add_argument("--ransac-px", type=positive_number, default=3.0, metavar="PX",
                   help="with --from-points: pairs farther than this from the fit are outliers (default 3)")


def run_factory(args: argparse.Namespace) -> int:
    """Write calibration.json from --from-points or --from-similarity; nothing is written on bad input."""
    from stimuli.calibration.factory import calibration_from_points, calibration_from_similarity
    from wisar_common.formats.calibration import save_calibration

    if args.from_points is not None and args.from_similarity is not None:
        raise InputError("give --from-points or --from-similarity, not both")
    if args.rig_dir is not None:
        raise InputError(f"RIG_DIR {args.rig_dir!r} is for a rig calibration; leave it out with --from-points or "
                         f"--from-similarity")
    missing = [o for o, v in (("--visible-size", args.visible_size), ("--ir-size", args.ir_size)) if v is None]
    if missing:
        raise InputError(f"missing {' and '.join(missing)}: give the frame sizes, e.g. --visible-size 1280x1024 "
                         f"--ir-size 640x512")
    from wisar_common.inputs import input_file
    from wisar_common.outputs import atomic_file, check_output_file

    inputs = [input_file(args.from_points, option="--from-points", what="points CSV")] if args.from_points else []
    out = check_output_file(args.out, inputs=inputs, option="--out", what="calibration.json")  # before the fit
    vw, vh = args.visible_size
    if args.from_points is not None:
        if not (math.isfinite(args.ransac_px) and 0 < args.ransac_px <= max(vw, vh) / 4):
            raise InputError(f"--ransac-px {args.ransac_px:g}: expected a positive number of pixels up to a quarter of "
                             f"the visible frame ({max(vw, vh) / 4:g}); the default is 3")
        cal, fit = calibration_from_points(args.from_points, visible_size=args.visible_size, ir_size=args.ir_size,
                                           ransac_px=args.ransac_px)
        with atomic_file(out, inputs=inputs) as tmp:
            save_calibration(cal, tmp)
        print(fit.summary())
    else:
        scale, dx, dy = args.from_similarity
        if max(abs(dx), abs(dy)) > 10 * max(vw, vh):
            raise InputError(f"--from-similarity {scale:g},{dx:g},{dy:g}: the offset DX, DY is more than 10 visible "
                             f"frames ({10 * max(vw, vh)} px); give it in visible pixels (e.g. -12,8)")
        try:
            cal = calibration_from_similarity(scale, dx, dy, visible_size=args.visible_size, ir_size=args.ir_size)
        except InputError as exc:
            raise InputError(f"{exc} (in --from-similarity {scale:g},{dx:g},{dy:g})") from None
        with atomic_file(out) as tmp:
            save_calibration(cal, tmp)
        print(f"similarity: scale {scale:g} visible px per IR px, offset ({dx:g}, {dy:g}) visible px")
    print(f"wrote {out} (made_by: {cal.extra['made_by']['method']}); check the alignment with "
          f"'wisar fuse ... --mode checkerboard'")
    return 0
