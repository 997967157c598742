"""The ``wisar calibrate --from-points`` / ``--from-similarity`` options (see :mod:`stimuli.calibration.factory`)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from wisar_common.argtypes import positive_number
from wisar_common.errors import InputError


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        w = h = 0
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, e.g. 640x512, got {text!r}")
    return w, h


def _similarity(text: str) -> tuple[float, float, float]:
    try:
        scale, dx, dy = (float(v) for v in str(text).split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SCALE,DX,DY (visible pixels per IR pixel, offset in visible "
                                         f"pixels), e.g. 2.0,-12,8, got {text!r}") from None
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
    out = Path(args.out)
    if out.exists() and out.is_dir():
        raise InputError(f"--out {out}: is a folder; give the calibration.json file to write")
    if not out.parent.exists():
        raise InputError(f"--out {out}: folder {out.parent} does not exist; create it first")
    if args.from_points is not None:
        if not (math.isfinite(args.ransac_px) and args.ransac_px > 0):
            raise InputError(f"--ransac-px must be a positive number of pixels, got {args.ransac_px}")
        cal, fit = calibration_from_points(args.from_points, visible_size=args.visible_size, ir_size=args.ir_size,
                                           ransac_px=args.ransac_px)
        save_calibration(cal, out)
        print(fit.summary())
    else:
        scale, dx, dy = args.from_similarity
        try:
            cal = calibration_from_similarity(scale, dx, dy, visible_size=args.visible_size, ir_size=args.ir_size)
        except InputError as exc:
            raise InputError(f"{exc} (in --from-similarity {scale:g},{dx:g},{dy:g})") from None
        save_calibration(cal, out)
        print(f"similarity: scale {scale:g} visible px per IR px, offset ({dx:g}, {dy:g}) visible px")
    print(f"wrote {out} (made_by: {cal.extra['made_by']['method']}); check the alignment with "
          f"'wisar fuse ... --mode checkerboard'")
    return 0
