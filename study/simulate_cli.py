"""``wisar simulate`` (simulated sessions through the real runner) and ``wisar power`` (fast path, no pixels).

``wisar simulate --runs A-B --set SET --sessions DIR`` runs one session per
run number with the simulated participant (``study.participant.ModelAgent``)
through ``study.session.run_session`` -- the same schedule, state machine,
presentation loop and data files as a person's session, on the virtual clock
with no audio device and SDL's dummy video driver -- in parallel worker
processes.

``wisar power --runs 8-64:4`` draws a power curve (``study.power``): for each
study size, how often a simulated study finds the display effect. It does
**not** go through the runner: whole studies are drawn from the participant
model (``study.participant.draw_study``) and tested in closed form
(``analysis.balanced``). :func:`estimate_power` keeps the slower reference
route for one size: the agent's per-trial functions
(``study.participant.simulate_trials``) and the REML fit
(``analysis.mixed.fit_mixed``) of each simulated study.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from wisar_common.argtypes import non_negative_int, positive_int, window_size
from wisar_common.errors import InputError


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


# --------------------------------------------------------------------------- simulate

@dataclass(frozen=True)
class SimulationJob:
    """One simulated session (what a worker process needs; picklable)."""

    run: int
    set_path: str
    sessions_dir: str
    seed: int
    params_path: str | None
    window_size: tuple[int, int] = (640, 480)


#: Window of the simulated sessions' (dummy) display. At 640x480 the combined frame (the visible
#: camera's 640x480) is shown unscaled; the runner's 1280x720 default costs about 4 ms more per
#: frame to upscale, which is nearly half of a simulated session's time (nobody sees the pixels).
SIMULATION_WINDOW = (640, 480)


def _worker_init() -> None:
    # Headless: the dummy SDL video driver and no audio device, one OpenCV thread per process
    # (the workers already fill the cores).
    os.environ["SDL_VIDEODRIVER"] = "dummy"
    os.environ["SDL_AUDIODRIVER"] = "dummy"
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import cv2

    cv2.setNumThreads(1)


def run_one(job: SimulationJob) -> tuple[int, str, str]:
    """Run one simulated session; returns ``(run, folder or "", status or the error text)``.

    Runs in a worker process. The set was checked by the parent, so the
    session skips ``check_set`` (recorded as ``check_set: false`` in
    session.json's config).
    """
    from study.participant import ModelAgent, load_params
    from study.session import SessionConfig, run_session
    import json

    try:
        agent = ModelAgent(load_params(job.params_path), run=job.run, seed=job.seed)
        config = SessionConfig(run=job.run, set_path=Path(job.set_path), sessions_dir=Path(job.sessions_dir),
                               audio="none", clock="virtual", agent="model", check_set=False,
                               window_size=tuple(job.window_size))
        folder = run_session(config, agent=agent)
        status = json.loads((folder / "session.json").read_text(encoding="utf-8"))["status"]
        return job.run, str(folder), status
    except InputError as exc:
        return job.run, "", f"error: {exc}"
    except Exception as exc:  # reported per run by the parent; the other sessions go on
        import traceback

        return job.run, "", "error: " + "".join(traceback.format_exception_only(type(exc), exc)).strip()


def simulate_sessions(runs, set_path, sessions_dir, *, seed: int = 0, params_path=None, jobs: int = 2,
                      window_size: tuple[int, int] = SIMULATION_WINDOW, show_progress: bool = True,
                      check: bool = True) -> list[tuple[int, str, str]]:
    """Run simulated sessions in parallel processes.

    Parameters
    ----------
    runs : sequence of int
        Run numbers (one simulated participant each).
    set_path, sessions_dir : path-like
        Stimulus set; folder that receives ``run-NNNN/``.
    seed : int
        Seed of the participant model (the schedule's seed is the run number,
        as for ``wisar run``).
    params_path : path-like or None
        Participant parameters (TOML); None = defaults.
    jobs : int
        Worker processes.
    window_size : (int, int)
        Window (width, height) of the dummy display, pixels (default
        :data:`SIMULATION_WINDOW`; recorded in session.json's config).
    show_progress : bool
    check : bool
        Check the set with ``stimuli.check.check_set`` first (once, here).

    Returns
    -------
    list of (run, folder, status)
        In run order; status is ``completed`` (or ``aborted``/``interrupted``)
        or ``error: ...`` for a session that failed.

    Raises
    ------
    InputError
        Bad set, parameters, or a run whose folder already exists (before any
        session starts).
    """
    import multiprocessing as mp

    from wisar_common.progress import progress
    from stimuli.stimulus_set import load_set
    from wisar_common.formats.session import session_dir_name
    from study.participant import load_params

    runs = list(runs)
    load_params(params_path)  # refuse bad parameters before any work
    sset = load_set(set_path)
    if check:
        from stimuli.check import check_set

        problems = check_set(sset.root)
        if problems:
            more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
            raise InputError(f"{sset.root}: the stimulus set fails 'wisar check': "
                             + "; ".join(str(p) for p in problems[:3]) + more
                             + f"; run 'wisar check {sset.root}' for the full list")
    sessions_dir = Path(sessions_dir)
    if sessions_dir.exists() and not sessions_dir.is_dir():
        raise InputError(f"--sessions {sessions_dir}: is a file, not a folder; give the folder for the "
                         f"run-NNNN session folders")
    existing = [r for r in runs if (sessions_dir / session_dir_name(r)).exists()]
    if existing:
        shown = ", ".join(str(r) for r in existing[:8]) + (" ..." if len(existing) > 8 else "")
        raise InputError(f"{sessions_dir}: runs {shown} already have session folders; sessions are never "
                         f"overwritten: choose other --runs or another --sessions folder")
    from study.datalog import check_sessions_dir  # a file, read-only or full disk: one line, exit 2

    check_sessions_dir(sessions_dir)
    work = [SimulationJob(run=r, set_path=str(sset.root), sessions_dir=str(sessions_dir), seed=int(seed),
                          params_path=None if params_path is None else str(params_path),
                          window_size=tuple(window_size)) for r in runs]
    results: dict[int, tuple[int, str, str]] = {}
    ctx = mp.get_context("spawn")  # a clean interpreter per worker: no inherited pygame/SDL state
    pool = ctx.Pool(processes=max(1, min(int(jobs), len(work))), initializer=_worker_init)
    try:
        it = pool.imap_unordered(run_one, work)
        if show_progress:
            it = progress(it, total=len(work), desc=f"wisar simulate: {len(work)} sessions, {jobs} jobs")
        for res in it:
            results[res[0]] = res
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    return [results[r] for r in runs]


def _simulate(args: argparse.Namespace) -> int:
    runs = parse_runs(args.runs)
    t0 = time.monotonic()
    results = simulate_sessions(runs, args.set, args.sessions, seed=args.seed, params_path=args.params,
                                jobs=args.jobs, window_size=args.window, show_progress=True)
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


# --------------------------------------------------------------------------- power (fast path)

@dataclass(frozen=True)
class PowerResult:
    """Result of :func:`estimate_power`.

    Attributes
    ----------
    runs, reps : int
    alpha : float
    table : pandas.DataFrame
        One row per response: ``response, power, ci_low, ci_high, significant,
        fitted, mean_combined, mean_side_by_side, median_p`` (``power`` = the
        share of fitted replications with the display term's p < alpha,
        with a 95 % Wilson interval).
    per_rep : pandas.DataFrame
        ``rep, response, p, mean_combined, mean_side_by_side``.
    """

    runs: int
    reps: int
    alpha: float
    table: object
    per_rep: object


def estimate_power(*, runs: int, reps: int, params_path=None, set_path=None, duration_s: float = 60.0,
                   seed: int = 0, alpha: float = 0.05, first_run: int = 0,
                   responses=("false_positives", "miscounted_tones"), show_progress: bool = True) -> PowerResult:
    """How often a simulated study of ``runs`` participants finds the display effect (reference path, no pixels).

    The route ``wisar power`` took before the power curve (and the baseline its
    fast path is measured and checked against): per-trial model functions and
    a REML fit per study, about 0.5-0.8 s per study of 32 participants.

    Each replication ``k`` simulates participants with run numbers
    ``first_run + k * runs ... first_run + k * runs + runs - 1`` (so each replication has its own
    participants and schedules, and Table 3.1 rows stay balanced when
    ``runs`` is a multiple of 4) with :func:`study.participant.simulate_trials`
    -- the participant model's own functions, no runner, no pixels, a
    detected target taken as a hit and a false alarm as a false positive --
    and fits ``response ~ display * task + video + position + (1 | run)``
    (``analysis.tables.FIXED``) with ``analysis.mixed.fit_mixed``; the display
    effect is found when the Type III F test of ``display`` (Satterthwaite)
    has p < ``alpha``.

    Parameters
    ----------
    runs : int
        Participants per simulated study (>= 2).
    reps : int
        Simulated studies.
    params_path : path-like or None
        Participant parameters; None = defaults.
    set_path : path-like or None
        A stimulus set whose study videos (targets, durations) and schedules
        to use; None = :func:`study.participant.thesis_like_videos` of
        ``duration_s`` seconds (the thesis' 15 targets).
    duration_s : float
        Video length without a set.
    seed : int
    alpha : float
    first_run : int
        Run number of the first participant of the first replication.
    responses : sequence of str
        Columns of the trials table to test.
    show_progress : bool
    """
    import numpy as np
    import pandas as pd
    from scipy import stats

    from analysis.mixed import fit_mixed
    from analysis.tables import FACTORS, FIXED
    from wisar_common.progress import progress
    from study.participant import (ProfileSet, VideoProfile, load_params, schedule_trials, simulate_trials,
                                   thesis_like_videos)

    if runs < 2:
        raise InputError(f"--runs: a mixed model needs at least 2 participants, got {runs}")
    params = load_params(params_path)
    if set_path is not None:
        from stimuli.stimulus_set import load_set, load_targets

        sset = load_set(set_path)
        videos = [VideoProfile(v.id, v.number, v.duration_s, v.fps, load_targets(v.targets))
                  for v in sset.study_videos]
        schedule = schedule_trials(sset)
    else:
        videos = thesis_like_videos(duration_s=duration_s)
        schedule = schedule_trials(ProfileSet(videos))
    rows = []
    it = range(reps)
    if show_progress:
        it = progress(it, total=reps, desc=f"wisar power: {reps} simulated studies of {runs} participants")
    for rep in it:
        start = first_run + rep * runs
        trials = simulate_trials(params, runs=range(start, start + runs), seed=seed, videos=videos,
                                 schedule=schedule)
        for resp in responses:
            means = trials.groupby("display")[resp].mean()
            p = math.nan
            if trials[resp].nunique() > 1:
                try:
                    fit = fit_mixed(trials, resp, FIXED, "run", factors=list(FACTORS))
                    anova = fit.anova()
                    p = float(anova.loc[anova["term"] == "display", "p"].iloc[0])
                except (ValueError, np.linalg.LinAlgError):
                    p = math.nan  # counted as not fitted; the table reports how many were
            rows.append({"rep": rep, "response": resp, "p": p,
                         "mean_combined": float(means.get("combined", math.nan)),
                         "mean_side_by_side": float(means.get("side_by_side", math.nan))})
    per_rep = pd.DataFrame(rows)
    table = []
    z = stats.norm.ppf(0.975)
    for resp, g in per_rep.groupby("response", sort=False):
        fitted = g["p"].notna()
        n = int(fitted.sum())
        k = int((g.loc[fitted, "p"] < alpha).sum())
        if n:
            # Wilson score interval for a binomial proportion
            phat = k / n
            centre = (phat + z * z / (2 * n)) / (1 + z * z / n)
            half = z * math.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n)) / (1 + z * z / n)
            lo, hi = max(0.0, centre - half), min(1.0, centre + half)
        else:
            phat = lo = hi = math.nan
        table.append({"response": resp, "power": phat, "ci_low": lo, "ci_high": hi, "significant": k,
                      "fitted": n, "mean_combined": g["mean_combined"].mean(),
                      "mean_side_by_side": g["mean_side_by_side"].mean(),
                      "median_p": float(g["p"].median()) if n else math.nan})
    return PowerResult(runs=runs, reps=reps, alpha=alpha, table=pd.DataFrame(table), per_rep=per_rep)


def _power(args: argparse.Namespace) -> int:
    from study.power import DEFAULT_RESPONSES, parse_effects, parse_study_sizes, power_curve, write_outputs

    sizes = parse_study_sizes(args.runs, allow_unbalanced=args.allow_unbalanced)
    effects = parse_effects(args.effect)
    if not 0 < args.alpha < 1:
        raise InputError(f"--alpha: expected a significance level between 0 and 1, got {args.alpha}")
    if not 0 < args.target < 1:
        raise InputError(f"--target: expected a power between 0 and 1 (e.g. 0.8), got {args.target}")
    if not (math.isfinite(args.duration_s) and args.duration_s > 0):
        raise InputError(f"--duration-s: expected a video length in seconds > 0, got {args.duration_s}")
    if args.scheduler and args.jobs_given:
        raise InputError("--jobs and --scheduler: give one (--jobs runs local processes, --scheduler a Dask cluster)")
    responses = tuple(args.response) if args.response else DEFAULT_RESPONSES
    from study.participant import FAST_RESPONSES

    unknown = [r for r in responses if r not in FAST_RESPONSES]
    if unknown:
        raise InputError(f"--response: {unknown[0]!r} is not a simulated response; expected one of "
                         f"{', '.join(FAST_RESPONSES)}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} exists and is not a folder; give a folder for the CSV, PNG and HTML")
    scheduler = None
    if args.scheduler:
        from study.power import connect_scheduler

        scheduler = connect_scheduler(args.scheduler)  # refuse an unreachable scheduler before any work
    try:
        out.mkdir(parents=True, exist_ok=True)  # refuse an impossible --out before the simulation
    except OSError as exc:
        if scheduler is not None:
            scheduler.close()
        raise InputError(f"--out: cannot make the folder {out} ({exc.strerror or exc}); choose another") from None
    try:
        curve = power_curve(sizes, reps=args.reps, params_path=args.params, set_path=args.set,
                            duration_s=args.duration_s, effects=effects, responses=responses, alpha=args.alpha,
                            target=args.target, seed=args.seed, first_run=args.first_run, jobs=args.jobs,
                            scheduler=scheduler, show_progress=True)
    finally:
        if scheduler is not None:
            scheduler.close()
    paths = write_outputs(curve, out)
    s = curve.settings
    effect_text = (", ".join(f"{k} x{v:g}" for k, v in effects.items()) if effects
                   else "the thesis' (parameter defaults)")
    print(f"Power of the display test at p < {s['alpha']:g}: {s['reps']} simulated studies per N, "
          f"effects {effect_text} (fast path: model draws, no runner, no pixels; {s['engine']}, "
          f"{s['elapsed_s']:.1f} s)")
    print(f"{'N':>4}  {'response':<22}{'power':>7}  {'95 % interval':<16}{'combined':>9}{'side-by-side':>14}"
          f"{'ratio':>7}")
    for r in curve.table.itertuples():
        print(f"{r.n_runs:>4}  {r.response:<22}{r.power:>7.3f}  [{r.ci_low:.3f}, {r.ci_high:.3f}]  "
              f"{r.mean_combined:>9.3f}{r.mean_side_by_side:>14.3f}{r.ratio:>7.3f}"
              + ("" if r.tested == r.reps else f"  ({r.reps - r.tested} not tested: constant response)"))
    for r in curve.smallest.itertuples():
        if math.isnan(r.n_runs):
            print(f"{r.response}: no N in {sizes[0]}-{sizes[-1]} reaches power {r.target:g}")
        else:
            print(f"{r.response}: smallest N reaching power {r.target:g}: {int(r.n_runs)}"
                  + ("" if math.isnan(r.n_runs_ci) else f" ({int(r.n_runs_ci)} with the interval above it)"))
    print(f"Curve: {paths['csv']}  plot: {paths['png']}  page: {paths['html']}")
    return 0


class _JobsAction(argparse.Action):
    """Store --jobs and remember that it was given (it cannot be combined with --scheduler)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        namespace.jobs_given = True


# --------------------------------------------------------------------------- registration

def register(subparsers) -> None:
    """Add ``simulate`` and ``power``."""
    s = subparsers.add_parser(
        "simulate", help="run simulated participants through the real session runner",
        description="Run one session per run number with the simulated participant (study/participant.py, "
                    "parameters in study/participant_params.toml or --params) through the real runner -- "
                    "'wisar run --agent model --clock virtual --audio none' with the dummy video driver -- in "
                    "parallel processes. Each SESSIONS/run-NNNN folder has the same files as a person's "
                    "session. The set is checked once first. See docs/simulation.md.")
    s.add_argument("--runs", required=True, metavar="A-B", help="run numbers, e.g. 1-32 (or 5, or 1-4,9)")
    s.add_argument("--set", required=True, metavar="SET", help="stimulus set folder (manifest.json)")
    s.add_argument("--sessions", required=True, metavar="DIR", help="folder that receives the run-NNNN folders")
    s.add_argument("--params", metavar="FILE", default=None,
                   help="participant parameters (TOML; keys of study/participant_params.toml; default: those)")
    s.add_argument("--jobs", type=positive_int, default=2, metavar="N", help="parallel processes (default 2)")
    s.add_argument("--seed", type=non_negative_int, default=0, metavar="S",
                   help="seed of the participant model (default 0); a session is a function of (seed, run)")
    s.add_argument("--window", type=window_size, default="640x480", metavar="WxH",
                   help="size of the (dummy) display window (default 640x480: the visible video unscaled, "
                        "the fastest)")
    from wisar_common.outputs import cli_errors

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
                   help="study sizes: A-B:STEP (e.g. 8-64:4), A-B (step 4), N, or a list 8,16,32")
    p.add_argument("--reps", type=positive_int, default=1000, metavar="K",
                   help="simulated studies per size (default 1000)")
    p.add_argument("--target", type=float, default=0.8, metavar="POWER",
                   help="power the smallest N must reach (default 0.8)")
    p.add_argument("--effect", action="append", metavar="RESPONSE=RATIO", default=None,
                   help="display effect as the ratio side-by-side / combined of the mean, for false_positives "
                        "or miscounted_tones (repeatable; default: the thesis' effects in the parameters)")
    p.add_argument("--response", action="append", metavar="NAME", default=None,
                   help="response to test (repeatable; default false_positives and miscounted_tones; also hits, "
                        "misses, detection_rate, missed_reported, marked_all_confidence, tone_confidence)")
    p.add_argument("--params", metavar="FILE", default=None, help="participant parameters (TOML; default: the defaults)")
    p.add_argument("--set", metavar="SET", default=None,
                   help="use this stimulus set's study videos and schedules (targets, lengths, tones)")
    p.add_argument("--duration-s", type=float, default=60.0, metavar="D",
                   help="video length without --set (default 60)")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level (default 0.05)")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="seed (default 0)")
    p.add_argument("--first-run", type=non_negative_int, default=1, metavar="R",
                   help="run number of the first participant (default 1: a study of N uses runs 1..N)")
    p.add_argument("--allow-unbalanced", action="store_true",
                   help="allow study sizes that are not multiples of 4 (Table 3.1 rows used unequally)")
    p.add_argument("--jobs", type=positive_int, default=2, metavar="N", action=_JobsAction,
                   help="local worker processes (default 2)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run on a Dask cluster (e.g. tcp://host:8786; needs pip install 'wisar-fusion[cluster]')")
    p.add_argument("--out", metavar="DIR", default="wisar-power",
                   help="folder for power_curve.csv/.png/.html and power_per_rep.csv (default ./wisar-power)")
    p.set_defaults(jobs_given=False)
    p.set_defaults(func=_power)
