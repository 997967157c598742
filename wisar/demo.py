"""``wisar demo``: the whole study end to end on the embedded default, in one folder.

Stages (each writes files the next one reads, as in ``DESIGN.md``)::

    OUT/rig/               synthetic rig image pairs of the default mount (+ truth.json)
    OUT/calibration.json   calibrated from them (wisar calibrate)
    OUT/set/               synthetic winter flyover set (8 study + 2 training videos), with that
                           calibration.json copied in (wisar synth --calibration), then checked (wisar check)
    OUT/sessions/          32 simulated participants through the real runner (wisar simulate)
    OUT/report/            scored and analysed (wisar analyze): report.html, report.md, tables, figures

It prints where the report is and the main table: the display LS means of
false positives and miscounted tones with their p values (Tables 2.1, 2.2),
and the time of each stage.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from wisar_common.errors import InputError

#: Defaults chosen so the demo finishes within a minute on a 2-core machine (docs/simulation.md).
DEFAULT_OUT = "wisar-demo"
DEFAULT_DURATION_S = 5.0
DEFAULT_RUNS = 32
DEFAULT_RIG_PAIRS = 12
#: Sub-pixels per pixel side of the rendered rig images (visible, IR): (2, 3) instead of the renderer's
#: (4, 6) renders five times faster and calibrates as well (RMS 0.025 / 0.088 px either way on 4 pairs).
RIG_SUPERSAMPLE = (2, 3)


@dataclass(frozen=True)
class DemoOptions:
    """Options of :func:`run_demo` (the ``wisar demo`` options).

    Attributes
    ----------
    out : Path
        A new or empty folder for everything.
    duration_s : float
        Length of every synthetic video, seconds (>= 3).
    runs : int
        Simulated participants (run numbers 1..runs).
    jobs : int
        Parallel processes for the videos and the sessions.
    seed : int
        Seed of the synthetic set, the rig images and the participant model.
    rig_pairs : int
        Rig image pairs to render and calibrate from.
    params : Path or None
        Participant parameters (TOML); None = the defaults.
    """

    out: Path = Path(DEFAULT_OUT)
    duration_s: float = DEFAULT_DURATION_S
    runs: int = DEFAULT_RUNS
    jobs: int = 2
    seed: int = 0
    rig_pairs: int = DEFAULT_RIG_PAIRS
    params: Path | None = None


@dataclass
class DemoResult:
    """What :func:`run_demo` made: the folders, the analysis outputs and each stage's seconds."""

    out: Path
    set_path: Path
    sessions: Path
    report: Path
    calibration: Path
    outputs: object = None
    stage_s: dict = field(default_factory=dict)
    main_table: str = ""


def _check_options(opt: DemoOptions) -> None:
    if not (isinstance(opt.duration_s, (int, float)) and math.isfinite(opt.duration_s) and opt.duration_s >= 3.0):
        raise InputError(f"--duration-s: expected a video length of at least 3 seconds, got {opt.duration_s!r}")
    if opt.runs < 2:
        raise InputError(f"--runs: the mixed model needs at least 2 participants, got {opt.runs}")
    if opt.jobs < 1:
        raise InputError(f"--jobs: expected at least 1 process, got {opt.jobs}")
    if opt.rig_pairs < 4:
        raise InputError(f"--rig-pairs: the calibration needs at least 4 image pairs, got {opt.rig_pairs}")
    out = Path(opt.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: is a file, not a folder; the demo writes a new folder: give another --out")
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out}: already exists and is not empty; the demo writes a new folder: remove it or "
                         f"give another --out")


def run_demo(opt: DemoOptions, *, log=print) -> DemoResult:
    """Run every stage of the demo; see the module docstring for the folder layout.

    Raises
    ------
    InputError
        Bad options, an output folder that is not empty, a set that fails the
        check, or a simulated session that did not complete.
    """
    from analysis.cli import main_table
    from analysis.report import analyze_study
    from stimuli.calibration.pipeline import calibrate_folder
    from wisar_common.formats.calibration import save_calibration
    from stimuli.check import check_set
    from stimuli.synthetic.flyover import make_synthetic_set
    from stimuli.synthetic.rig import render_rig_set
    from wisar.simulation.driver import simulate_sessions
    from wisar.simulation.params import load_params

    _check_options(opt)
    load_params(opt.params)  # refuse bad parameters before any work
    from wisar_common.processes import start_worker_server

    # one fork server for the calibration's helpers and the renderer's and the runner's workers, importing
    # all three once while the rig images render here (wisar_common.processes)
    start_worker_server(["stimuli.calibration.pipeline", "stimuli.synthetic.flyover", "wisar.simulation.driver"])
    out = Path(opt.out)
    out.mkdir(parents=True, exist_ok=True)
    res = DemoResult(out=out, set_path=out / "set", sessions=out / "sessions", report=out / "report",
                     calibration=out / "calibration.json")
    t_all = time.monotonic()

    def stage(name: str):
        start = time.monotonic()

        def done() -> None:
            res.stage_s[name] = time.monotonic() - start
            log(f"[{name}: {res.stage_s[name]:.1f} s]", file=sys.stderr)
        return done

    done = stage("rig images")
    log(f"1/5 rendering {opt.rig_pairs} rig image pairs of the synthetic mount -> {out / 'rig'}", file=sys.stderr)
    render_rig_set(out / "rig", pairs=opt.rig_pairs, seed=opt.seed, show_progress=True,
                   supersample_visible=RIG_SUPERSAMPLE[0], supersample_ir=RIG_SUPERSAMPLE[1])
    done()

    done = stage("calibrate")
    log(f"2/5 calibrating the mount from them -> {res.calibration}", file=sys.stderr)
    cal = calibrate_folder(out / "rig", show_progress=True)
    save_calibration(cal.calibration, res.calibration)
    log(cal.summary(), file=sys.stderr)
    done()

    done = stage("synthetic set")
    log(f"3/5 rendering the synthetic set (8 study + 2 training videos x {opt.duration_s:g} s) -> {res.set_path}",
        file=sys.stderr)
    make_synthetic_set(res.set_path, seed=opt.seed, duration_s=float(opt.duration_s), calibration=res.calibration,
                       show_progress=True, workers=opt.jobs)
    problems = check_set(res.set_path, show_progress=False)
    if problems:
        raise InputError(f"{res.set_path}: the synthetic set fails 'wisar check' (a bug; please report it): "
                         + "; ".join(str(p) for p in problems[:3]))
    log(f"    wisar check {res.set_path}: OK", file=sys.stderr)
    done()

    done = stage("simulate")
    log(f"4/5 {opt.runs} simulated participants through the session runner -> {res.sessions}", file=sys.stderr)
    results = simulate_sessions(range(1, opt.runs + 1), res.set_path, res.sessions, seed=opt.seed,
                                params_path=opt.params, jobs=opt.jobs, show_progress=True, check=False)
    failed = [r for r in results if r[2] != "completed"]
    if failed:
        raise InputError(f"{res.sessions}: {len(failed)} simulated sessions did not complete (first: run "
                         f"{failed[0][0]}: {failed[0][2]})")
    done()

    done = stage("analyze")
    log(f"5/5 scoring and analysing -> {res.report}", file=sys.stderr)
    res.outputs = analyze_study(res.sessions, res.set_path, res.report, show_progress=True)
    res.main_table = main_table(res.outputs)
    done()
    res.stage_s["total"] = time.monotonic() - t_all
    return res


def _demo(args: argparse.Namespace) -> int:
    opt = DemoOptions(out=Path(args.out), duration_s=args.duration_s, runs=args.runs, jobs=args.jobs, seed=args.seed,
                      rig_pairs=args.rig_pairs, params=Path(args.params) if args.params else None)
    res = run_demo(opt, log=print)
    print()
    print(f"wisar demo: {opt.runs} simulated participants, 8 study videos of {opt.duration_s:g} s, "
          f"in {res.stage_s['total']:.0f} s (" + ", ".join(f"{k} {v:.0f} s" for k, v in res.stage_s.items()
                                                        if k != "total") + ")")
    print("LS means (SE) by display method (thesis Tables 2.1 and 2.2: combined 1.85 vs side-by-side 2.44 "
          "false positives, p = 0.15; 0.91 vs 1.35 miscounted tones, p = 0.04):")
    print(res.main_table)
    files = getattr(res.outputs, "files", {})
    report = files.get("report_html", res.report / "report.html")
    print(f"Report: {report}")
    print(f"Everything is in {res.out}: rig/ calibration.json set/ sessions/ report/")
    return 0


def register(subparsers) -> None:
    """Add ``demo``."""
    from wisar_common.argtypes import non_negative_int, positive_int, seconds

    p = subparsers.add_parser(
        "demo", help="the whole study end to end on synthetic data, in one folder (under a minute)",
        description="Render rig images of the synthetic camera mount and calibrate it; render the synthetic "
                    "winter flyover set (8 study + 2 training videos) with that calibration and check it; run "
                    f"{DEFAULT_RUNS} simulated participants through the real session runner; score and analyse "
                    "them. Everything goes under --out; prints where the report is and the display LS means of "
                    "false positives and miscounted tones with their p values. The videos are short "
                    f"({DEFAULT_DURATION_S:g} s, --duration-s) so that it finishes in under a minute on 2 cores; "
                    "the thesis' effects are clearer with longer videos (e.g. --duration-s 30). "
                    "See docs/simulation.md.")
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"new or empty output folder (default ./{DEFAULT_OUT})")
    p.add_argument("--duration-s", type=seconds, default=DEFAULT_DURATION_S, metavar="D",
                   help=f"length of every video, seconds, >= 3 (default {DEFAULT_DURATION_S:g})")
    p.add_argument("--runs", type=positive_int, default=DEFAULT_RUNS, metavar="N",
                   help=f"simulated participants (default {DEFAULT_RUNS}, as in the thesis)")
    p.add_argument("--jobs", type=positive_int, default=2, metavar="N", help="parallel processes (default 2)")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="seed of everything (default 0)")
    p.add_argument("--rig-pairs", type=positive_int, default=DEFAULT_RIG_PAIRS, metavar="N",
                   help=f"rig image pairs to calibrate from (default {DEFAULT_RIG_PAIRS})")
    p.add_argument("--params", metavar="FILE", default=None, help="participant parameters (TOML; default: the defaults)")
    from wisar_common.outputs import cli_errors

    p.set_defaults(func=cli_errors(_demo))
