"""``wisar rig render`` and ``wisar calibrate`` (registered by ``wisar.cli``)."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

from wisar_common.argtypes import (finite_number, lazy_choice, non_negative_int, non_negative_number, positive_int,
                                   positive_number)
from wisar_common.errors import InputError
from wisar_common.outputs import atomic_file, check_folder, cli_errors, staged_dir


def register(subparsers) -> None:
    rig = subparsers.add_parser("rig", help="synthetic calibration rig images",
                                description="Synthetic images of the heated-wire calibration rig.")
    rig_sub = rig.add_subparsers(dest="rig_command", metavar="SUBCOMMAND", parser_class=type(rig))
    rig.set_defaults(func=lambda args: (rig.print_help(), 2)[1])
    render = rig_sub.add_parser(
        "render", help="render rig image pairs with ground truth",
        description="Render <name>_visible.png + <name>_ir.png pairs of the rig, seen by the synthetic "
                    "visible + IR mount, and truth.json with the true cameras, mount and crossings.")
    render.add_argument("out", metavar="OUT", help="output folder (created)")
    render.add_argument("--pairs", type=positive_int, default=20, help="number of image pairs (default 20)")
    render.add_argument("--seed", type=non_negative_int, default=0, help="random seed (default 0)")
    _rig_geometry_options(render)
    _render_options(render)
    render.set_defaults(func=cli_errors(_render))

    cal = subparsers.add_parser(
        "calibrate", help="calibrate the visible + IR mount from rig images",
        description="Find the wire grid in every rig image pair, calibrate both cameras and the mount "
                    "rotation, write calibration.json and print a summary.")
    cal.add_argument("rig_dir", metavar="RIG_DIR", nargs="?",
                     help="folder of <name>_visible.png + <name>_ir.png pairs (not with --from-points/--from-similarity)")
    cal.add_argument("--out", required=True, help="calibration.json to write")
    _rig_geometry_options(cal)
    cal.add_argument("--report", metavar="DIR", default=None,
                     help="write the detected grid of every pair and before/after figures to DIR")
    cal.add_argument("--exclude", metavar="NAME,...", default="",
                     help="comma-separated pair names to leave out (e.g. pair03,pair11)")
    cal.add_argument("--mount-method", choices=("refined", "thesis"), default="refined",
                     help="thesis: mount rotation = mean of the per-pair homography decompositions; "
                          "refined (default): then refine both cameras and the mount jointly over all pairs")
    cal.add_argument("--points", choices=("auto", "iterative", "image"), default="auto",
                     help="crossing refinement: iterative = the E-M regression on the rig plane through the "
                          "current camera model, recalibrating until the points settle (wide-angle lenses); "
                          "image = in the image only, from the Hough crossings (the thesis); auto (default): "
                          "image with --mount-method thesis, iterative otherwise")
    cal.add_argument("--dist-model", choices=("auto", "k1k2", "k1k2k3"), default="auto",
                     help="lens model: k1k2 (Bouguet default), k1k2k3, or auto (default: k3 only when it "
                          "lowers a camera's RMS by over 10 %%; k1k2 with --mount-method thesis)")
    cal.add_argument("--workers", type=positive_int, default=None, metavar="N",
                     help="processes for the per-pair work (default: one per CPU; 1: all in this process); the "
                          "result is the same with any number")
    from stimuli.calibration.factory_cli import add_factory_options

    add_factory_options(cal)
    cal.set_defaults(func=cli_errors(_calibrate))


def _rig_geometry_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rows", type=positive_int, default=7, help="horizontal wires of the rig (default 7)")
    p.add_argument("--cols", type=positive_int, default=9, help="vertical wires of the rig (default 9)")
    p.add_argument("--spacing-m", type=positive_number, default=0.1, help="wire spacing in metres (default 0.1)")


def _render_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mount", type=lazy_choice("stimuli.synthetic.mount", "MOUNT_PRESETS"), default="default",
                   help="true cameras: default (the synthetic sets' mount), a, b (wide lens, f 0.7 x width) "
                        "or widest (f 0.65 x width, k1 -0.40); see docs/calibration.md")
    p.add_argument("--supersample", metavar="V,IR", default="4,6",
                   help="sub-pixels per pixel side, visible,IR (default 4,6)")
    p.add_argument("--wire-profile", type=lazy_choice("stimuli.synthetic.rig", "WIRE_PROFILES"), default="flat",
                   help="across-wire intensity: flat band, round cylinder or gaussian (default flat)")
    p.add_argument("--noise-scale", type=non_negative_number, default=1.0,
                   help="multiplies the sensor noise (default 1)")
    p.add_argument("--visible-gain", type=positive_number, default=1.0,
                   help="visible contrast about the mean (default 1)")
    p.add_argument("--ir-agc", metavar="LO,HI", default="1,99.9",
                   help="percentiles the IR automatic gain stretches (default 1,99.9)")
    p.add_argument("--wire-extension", type=non_negative_number, default=0.5,
                   help="how far the wires run past the outer crossings, in spacings (default 0.5)")
    p.add_argument("--corner-frac", type=finite_number, default=0.0,
                   help="share of pairs with the rig pushed into an image corner (default 0)")
    p.add_argument("--distance-m", metavar="MIN,MAX", default="1.0,2.2",
                   help="rig distance range, metres (default 1.0,2.2)")


def _two_numbers(text: str, flag: str, kind=float) -> tuple:
    parts = [t.strip() for t in text.split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        return kind(parts[0]), kind(parts[1])
    except ValueError:
        raise InputError(f"{flag}: expected two comma-separated numbers like 1,2, got {text!r}") from None


def _render(args) -> int:
    from stimuli.synthetic.mount import mount_preset
    from stimuli.synthetic.rig import PoseRange, RenderOptions, render_rig_set

    ss_v, ss_i = _two_numbers(args.supersample, "--supersample", int)
    d_lo, d_hi = _two_numbers(args.distance_m, "--distance-m")
    if not 0 < d_lo <= d_hi:
        raise InputError(f"--distance-m: expected 0 < MIN <= MAX metres, got {args.distance_m}")
    if not 0 <= args.corner_frac <= 1:
        raise InputError(f"--corner-frac: expected a share between 0 and 1, got {args.corner_frac}")
    render = RenderOptions(supersample_visible=ss_v, supersample_ir=ss_i, wire_profile=args.wire_profile,
                           noise_scale=args.noise_scale, visible_gain=args.visible_gain,
                           ir_agc_percentiles=_two_numbers(args.ir_agc, "--ir-agc"),
                           wire_extension_frac=args.wire_extension)
    # built beside OUT and moved into place when complete: never a half-rendered or mixed folder
    with staged_dir(args.out, option="OUT", what="rig images") as stage:
        truth = render_rig_set(stage, pairs=args.pairs, seed=args.seed, rows=args.rows, cols=args.cols,
                               spacing_m=args.spacing_m, mount=mount_preset(args.mount), render=render,
                               poses=PoseRange(distance_m=(d_lo, d_hi), corner_frac=args.corner_frac),
                               show_progress=True)
    print(f"wrote {len(truth['pairs'])} rig pairs and truth.json to {args.out}")
    return 0


def _calibrate(args) -> int:
    if args.rig_dir is not None and args.from_points is None and args.from_similarity is None:
        from stimuli.calibration.workers import start_early

        start_early(args.workers)  # the helpers' imports beside this process's own
    from stimuli.calibration.factory_cli import run_factory
    from wisar_common.formats.calibration import save_calibration
    from stimuli.calibration.pipeline import CalibrationOptions, calibrate_folder

    if args.from_points is not None or args.from_similarity is not None:
        return run_factory(args)
    if args.rig_dir is None:
        raise InputError("wisar calibrate needs RIG_DIR (a folder of rig image pairs), or --from-points POINTS.csv "
                         "or --from-similarity SCALE,DX,DY with --visible-size and --ir-size")

    out = Path(args.out)
    if out.exists() and out.is_dir():
        raise InputError(f"--out {out}: is a folder; give the calibration.json file to write")
    if not out.parent.exists():
        raise InputError(f"--out {out}: folder {out.parent} does not exist; create it first")
    check_folder(out.parent, option="--out", what="calibration")  # before the calibration, not after it
    rig_dir = Path(args.rig_dir)
    inputs = sorted(rig_dir.iterdir()) if rig_dir.is_dir() else []
    from wisar_common.outputs import refuse_inputs

    refuse_inputs(out, inputs)
    if args.report:
        refuse_inputs(args.report, [rig_dir], option="--report")  # report figures never go among the rig images
        # the figures are drawn beside --report and each moved in when all are done (an existing report
        # folder keeps its other files): a failed calibration or a full disk leaves the old report whole
        report = staged_dir(args.report, option="--report", replace_files=True, what="report figures",
                            inputs=[rig_dir, out])
    else:
        report = contextlib.nullcontext(None)
    with report as report_stage:
        result = calibrate_folder(args.rig_dir, rows=args.rows, cols=args.cols, spacing_m=args.spacing_m,
                                  exclude=[e for e in args.exclude.split(",") if e.strip()],
                                  report_dir=report_stage, show_progress=True,
                                  options=CalibrationOptions(mount_method=args.mount_method, points=args.points,
                                                             dist_model=args.dist_model),
                                  workers=args.workers)
        with atomic_file(out, inputs=inputs) as tmp:
            save_calibration(result.calibration, tmp)
    print(result.summary())
    print(f"wrote {out}" + (f"; report figures in {args.report}" if args.report else ""))
    return 0
