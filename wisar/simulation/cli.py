"""``wisar simulate`` (simulated sessions through the real runner) and ``wisar power`` (fast path, no
pixels): argument parsing only, the work is in :mod:`wisar.simulation.driver` and
:mod:`wisar.simulation.power`.

``wisar simulate --runs A-B --set SET --sessions DIR`` runs one session per run number with the
simulated participant through the real session runner, in parallel worker processes
(:func:`wisar.simulation.driver.simulate_sessions`). ``wisar power --runs 8-64:4`` draws a power
curve (:func:`wisar.simulation.power.power_curve`): for each study size, how often a simulated
study finds the display effect, from whole studies drawn from the participant model, not played
through the runner.

:func:`model_agent` is ``wisar run --agent model``: the application (:mod:`wisar.cli`) hands it to
the lab's run command, so the lab never imports the simulation. Like every module ``wisar --help`` imports, this one imports only
argparse and the shared layer at the top; the library is imported inside each command.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from wisar_common.argtypes import non_negative_int, positive_int, positive_number, window_size
from wisar_common.errors import InputError
from wisar_common.outputs import cli_errors


# --------------------------------------------------------------------------- argument parsing

def parse_runs(text: str) -> list[int]:
    """Run numbers from ``"A-B"`` (inclusive), ``"N"`` or a comma list of those (``"1-4,9"``).

    Raises
    ------
    InputError
        Naming the part that is not a run number or range.
    """
    runs: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
            else:
                a = b = int(part)
        except ValueError:
            raise InputError(f"--runs: expected run numbers like 1-32, 5 or 1-4,9, got {text!r} "
                             f"(the part {part!r} is not a number or range)") from None
        if a < 0 or b < a:
            raise InputError(f"--runs: a range A-B needs 0 <= A <= B, got {part!r}")
        runs.extend(range(a, b + 1))
    if len(set(runs)) != len(runs):
        raise InputError(f"--runs: {text!r} names a run twice; each run is one participant")
    return runs


class _JobsAction(argparse.Action):
    """Store --jobs and remember that it was given (it cannot be combined with --scheduler)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        namespace.jobs_given = True


# --------------------------------------------------------------------------- the commands

def model_agent(*, run: int, seed: int):
    """``wisar run --agent model``: the simulated participant with the default parameters."""
    from wisar.simulation.agent import make_model_agent

    return make_model_agent(run=run, seed=seed)


def _simulate(args: argparse.Namespace) -> int:
    from wisar.simulation.driver import simulate_sessions

    runs = parse_runs(args.runs)
    t0 = time.monotonic()
    results = simulate_sessions(runs, args.set, args.sessions, seed=args.seed, params_path=args.params,
                                jobs=args.jobs, window_size=args.window, show_progress=True,
                                draw_videos=args.draw_videos, protocol=args.protocol)
    failed = [r for r in results if not r[2] == "completed"]
    done = len(results) - len(failed)
    print(f"wisar simulate: {done} of {len(results)} sessions completed in {time.monotonic() - t0:.1f} s "
          f"-> {args.sessions}")
    for run, folder, status in failed:
        print(f"  run {run}: {status} {folder}".rstrip(), file=sys.stderr)
    if failed:
        print(f"wisar simulate: {len(failed)} sessions did not complete; a folder left 'running' can be "
              f"continued with 'wisar run --run N --set {args.set} --sessions {args.sessions} --agent model "
              f"--clock virtual --audio none --resume'", file=sys.stderr)
        return 1
    print(f"Analyse them with: wisar analyze {args.sessions} --set {args.set} --out REPORT_DIR")
    return 0


#: Run numbers of a simulated study go up to this (``--first-run`` + the largest size).
MAX_RUN = 1_000_000
#: Seconds of one simulated participant in one study on the fast path (measured: ``wisar power --runs 8-64:8
#: --reps 100 --jobs 1`` against ``--runs 8 --reps 10``, 2-core machine under load 10), for the estimate.
POWER_S_PER_PARTICIPANT = 1.5e-4
#: ``wisar power`` refuses a curve estimated to take longer than this (seconds).
POWER_MAX_S = 6 * 3600.0


def _duration(seconds: float) -> str:
    for unit, size in (("days", 86400), ("h", 3600), ("min", 60)):
        if seconds >= size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.0f} s"


def _check_out_folder(out: Path) -> None:
    """Refuse an --out that cannot become a folder, before any work and without creating anything."""
    from wisar_common.outputs import check_folder

    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} exists and is not a folder; give a folder for the CSV, PNG and HTML")
    parent = out if out.is_dir() else out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"--out {out}: {parent} is a file, not a folder; give a path whose folders are folders")
    check_folder(parent, option="--out", what="power curve")


def _power(args: argparse.Namespace) -> int:
    from wisar.simulation.fast import FAST_RESPONSES
    from wisar.simulation.power import (DEFAULT_RESPONSES, connect_scheduler, mean_columns, parse_effects,
                                        parse_study_sizes, power_curve, write_outputs)

    from stimuli.fusion.modes import read_protocol

    from stimuli.stimulus_set import load_set

    protocol = read_protocol(args.protocol, stimulus_set=load_set(args.set) if args.set else None)
    sizes = parse_study_sizes(args.runs, allow_unbalanced=args.allow_unbalanced, block_size=protocol.block_size)
    effects = parse_effects(args.effect, protocol)
    if not 0 < args.alpha < 1:
        raise InputError(f"--alpha: expected a significance level between 0 and 1, got {args.alpha}")
    if not 0 < args.target < 1:
        raise InputError(f"--target: expected a power between 0 and 1 (e.g. 0.8), got {args.target}")
    if not (math.isfinite(args.duration_s) and 3 <= args.duration_s <= 3600):
        raise InputError(f"--duration-s: expected a video length of 3-3600 seconds, got {args.duration_s:g}")
    if args.first_run + sizes[-1] > MAX_RUN:
        raise InputError(f"--first-run {args.first_run}: the runs would go up to {args.first_run + sizes[-1] - 1}; "
                         f"run numbers go up to {MAX_RUN}: give a smaller --first-run")
    estimate_s = POWER_S_PER_PARTICIPANT * sum(sizes) * args.reps / (1 if args.scheduler else args.jobs)
    if estimate_s > POWER_MAX_S:
        raise InputError(f"--runs {args.runs} --reps {args.reps}: {sum(sizes) * args.reps:.3g} simulated participants "
                         f"would take about {_duration(estimate_s)} here (~{POWER_S_PER_PARTICIPANT * 1e6:.0f} us each, "
                         f"{args.jobs} jobs); give fewer --reps or study sizes (e.g. --runs 8-64:4 --reps 1000)")
    if args.scheduler and args.jobs_given:
        raise InputError("--jobs and --scheduler: give one (--jobs runs local processes, --scheduler a Dask cluster)")
    responses = tuple(args.response) if args.response else DEFAULT_RESPONSES
    unknown = [r for r in responses if r not in FAST_RESPONSES]
    if unknown:
        raise InputError(f"--response: {unknown[0]!r} is not a simulated response; expected one of "
                         f"{', '.join(FAST_RESPONSES)}")
    if not args.out:
        raise InputError("--out: an empty folder name; give the folder for the power curve")
    out = Path(args.out)
    _check_out_folder(out)  # refuse an impossible --out before the simulation, without making it yet
    if estimate_s > 60:
        print(f"wisar power: {sum(sizes) * args.reps:.3g} simulated participants, about {_duration(estimate_s)}",
              file=sys.stderr)
    scheduler = None
    if args.scheduler:
        scheduler = connect_scheduler(args.scheduler)  # refuse an unreachable scheduler before any work
    try:
        curve = power_curve(sizes, reps=args.reps, params_path=args.params, set_path=args.set,
                            duration_s=args.duration_s, effects=effects, responses=responses, alpha=args.alpha,
                            target=args.target, seed=args.seed, first_run=args.first_run, jobs=args.jobs,
                            scheduler=scheduler, show_progress=True, protocol=protocol)
    finally:
        if scheduler is not None:
            scheduler.close()
    from wisar_common.outputs import staged_dir

    # written beside --out and moved in when all four files are complete: a failure leaves no folder
    with staged_dir(out, option="--out", replace_files=True, what="power curve") as stage:
        try:
            staged = write_outputs(curve, stage)
        except InputError as exc:  # named by the folder the user gave, not the hidden one beside it
            raise InputError(str(exc).replace(str(stage), str(out))) from None
    paths = {k: out / p.name for k, p in staged.items()}
    s = curve.settings
    effect_text = (", ".join(f"{k} x{v:g}" for k, v in effects.items()) if effects
                   else "the thesis' (parameter defaults)")
    print(f"Power of the display test at p < {s['alpha']:g}: {s['reps']} simulated studies per N, "
          f"effects {effect_text} (fast path: model draws, no runner, no pixels; {s['engine']}, "
          f"{s['elapsed_s']:.1f} s)")
    means, ratios = mean_columns(protocol)
    heads = [label.lower() for label in curve.display_labels.values()] + ratios
    # the first mean one space after the interval, the others two (the thesis' table: combined, side-by-side)
    widths = [max(9, len(h) + (1 if i == 0 else 2)) for i, h in enumerate(heads[:len(means)])]
    widths += [max(7, len(h) + 2) for h in heads[len(means):]]
    print(f"{'N':>4}  {'response':<22}{'power':>7}  {'95 % interval':<16}"
          + "".join(f"{h:>{w}}" for h, w in zip(heads, widths)))
    for r in curve.table.to_dict("records"):
        print(f"{r['n_runs']:>4}  {r['response']:<22}{r['power']:>7.3f}  [{r['ci_low']:.3f}, {r['ci_high']:.3f}]  "
              + "".join(f"{r[c]:>{w}.3f}" for c, w in zip(means + ratios, widths))
              + ("" if r['tested'] == r['reps'] else f"  ({r['reps'] - r['tested']} not tested: constant response)"))
    for r in curve.smallest.itertuples():
        if math.isnan(r.n_runs):
            print(f"{r.response}: no N in {sizes[0]}-{sizes[-1]} reaches power {r.target:g}")
        else:
            print(f"{r.response}: smallest N reaching power {r.target:g}: {int(r.n_runs)}"
                  + ("" if math.isnan(r.n_runs_ci) else f" ({int(r.n_runs_ci)} with the interval above it)"))
    print(f"Curve: {paths['csv']}  plot: {paths['png']}  page: {paths['html']}")
    return 0


# --------------------------------------------------------------------------- registration

def register(subparsers) -> None:
    """Add ``simulate`` and ``power``."""
    s = subparsers.add_parser(
        "simulate", help="run simulated participants through the real session runner",
        description="Run one session per run number with the simulated participant (wisar/simulation/, "
                    "parameters in wisar/simulation/participant_params.toml or --params) through the real runner -- "
                    "'wisar run --agent model --clock virtual --audio none' with the dummy video driver -- in "
                    "parallel processes. Each SESSIONS/run-NNNN folder has the same files as a person's "
                    "session. The set is checked once first. See docs/simulation.md.")
    s.add_argument("--runs", required=True, metavar="A-B", help="run numbers, e.g. 1-32 (or 5, or 1-4,9)")
    s.add_argument("--set", required=True, metavar="SET", help="stimulus set folder (manifest.json)")
    s.add_argument("--sessions", required=True, metavar="DIR", help="folder that receives the run-NNNN folders")
    s.add_argument("--params", metavar="FILE", default=None,
                   help="participant parameters (TOML; keys of wisar/simulation/participant_params.toml; "
                        "default: those)")
    s.add_argument("--jobs", type=positive_int, default=2, metavar="N", help="parallel processes (default 2)")
    s.add_argument("--seed", type=non_negative_int, default=0, metavar="S",
                   help="seed of the participant model (default 0); a session is a function of (seed, run)")
    s.add_argument("--window", type=window_size, default="640x480", metavar="WxH",
                   help="size of the (dummy) display window (default 640x480: the visible video unscaled, "
                        "the fastest)")
    s.add_argument("--draw-videos", action="store_true",
                   help="decode, compose and draw every video frame as a person's session does (each video "
                        "composed once and shared between the sessions); by default nobody sees the dummy "
                        "display, so the frames are skipped: the session files are the same either way")
    s.add_argument("--protocol", metavar="FILE", default=None,
                   help="the study's design (default: the preset thesis2009; docs/protocols.md); each of its levels "
                        "needs participant parameters ([levels.display.KEY] in --params for a new one)")
    s.set_defaults(func=cli_errors(_simulate))

    p = subparsers.add_parser(
        "power", help="power curve: how often studies of N participants find the display effect (fast path)",
        description="Power curve of the display effect: for each study size N of --runs, simulate --reps "
                    "studies and count how often the mixed-model ANOVA (display * task + video + position, run "
                    "random) finds the display effect at p < ALPHA, per response (default false positives and "
                    "miscounted tones), with a 95 % Monte Carlo interval; writes OUT/power_curve.csv, .png and "
                    ".html and prints the smallest N reaching --target. FAST PATH: the trial outcomes are drawn "
                    "from the participant model of 'wisar simulate' for whole studies at once, not played "
                    "through the runner, and no video is decoded. Without --set it uses a stand-in for the "
                    "thesis' eight videos (15 targets) of --duration-s seconds. See docs/simulation.md.")
    p.add_argument("--runs", required=True, metavar="SIZES",
                   help="study sizes: A-B:STEP (e.g. 8-64:4), A-B (step: the protocol's block size, 4), N, or a "
                        "list 8,16,32")
    p.add_argument("--reps", type=positive_int, default=1000, metavar="K",
                   help="simulated studies per size (default 1000)")
    p.add_argument("--target", type=positive_number, default=0.8, metavar="POWER",
                   help="power the smallest N must reach (default 0.8)")
    p.add_argument("--effect", action="append", metavar="RESPONSE[:LEVEL]=RATIO", default=None,
                   help="display effect as the ratio of the mean of display LEVEL over the reference level (the "
                        "first of the protocol's [analysis] display_order; thesis: side-by-side / combined), for "
                        "false_positives or miscounted_tones; LEVEL may be left out with two display levels "
                        "(repeatable; default: the effects in the parameters)")
    p.add_argument("--response", action="append", metavar="NAME", default=None,
                   help="response to test (repeatable; default false_positives and miscounted_tones; also hits, "
                        "misses, detection_rate, missed_reported, marked_all_confidence, tone_confidence)")
    p.add_argument("--params", metavar="FILE", default=None, help="participant parameters (TOML; default: the defaults)")
    p.add_argument("--set", metavar="SET", default=None,
                   help="use this stimulus set's study videos and schedules (targets, lengths, tones)")
    p.add_argument("--duration-s", type=positive_number, default=60.0, metavar="D",
                   help="video length without --set (default 60)")
    p.add_argument("--alpha", type=positive_number, default=0.05, help="significance level (default 0.05)")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="seed (default 0)")
    p.add_argument("--first-run", type=non_negative_int, default=1, metavar="R",
                   help="run number of the first participant (default 1: a study of N uses runs 1..N)")
    p.add_argument("--allow-unbalanced", action="store_true",
                   help="allow study sizes that are not multiples of the protocol's block size (4 in the thesis: "
                        "Table 3.1 rows used unequally)")
    p.add_argument("--protocol", metavar="FILE", default=None,
                   help="the study to plan (default: the preset thesis2009; docs/protocols.md): its schedules, "
                        "levels, block size and model")
    p.add_argument("--jobs", type=positive_int, default=2, metavar="N", action=_JobsAction,
                   help="local worker processes (default 2)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run on a Dask cluster (e.g. tcp://host:8786; needs pip install 'wisar-fusion[cluster]')")
    p.add_argument("--out", metavar="DIR", default="wisar-power",
                   help="folder for power_curve.csv/.png/.html and power_per_rep.csv (default ./wisar-power)")
    p.set_defaults(jobs_given=False)
    p.set_defaults(func=cli_errors(_power))
