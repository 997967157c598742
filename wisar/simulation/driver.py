"""The simulation driver: simulated sessions through the real runner (:func:`simulate_sessions`,
``wisar simulate``) and the reference power estimate (:func:`estimate_power`).

:func:`simulate_sessions` runs one session per run number with the simulated participant
(:class:`wisar.simulation.agent.ModelAgent`) through ``study.session.run_session`` -- the same
schedule, state machine, presentation loop and data files as a person's session, on the virtual
clock with no audio device and SDL's dummy video driver -- in parallel worker processes.

:func:`estimate_power` is the slow reference route of ``wisar power`` for one study size: the
agent's per-trial functions (:func:`wisar.simulation.fast.simulate_trials`) and the REML fit
(``analysis.mixed.fit_mixed``) of each simulated study. The power curve itself is
:func:`wisar.simulation.power.power_curve`.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.mixed import fit_mixed
from analysis.tables import FACTORS
from wisar_common.errors import InputError
from wisar_common.processes import worker_context
from wisar_common.progress import progress
from stimuli.check import check_set
from stimuli.stimulus_set import load_set
from wisar_common.formats.session import session_dir_name
from study.datalog import check_sessions_dir
from wisar.simulation.agent import ModelAgent
from wisar.simulation.fast import simulate_trials
from wisar.simulation.params import check_levels, load_params
from wisar.simulation.profiles import study_inputs


@dataclass(frozen=True)
class SimulationJob:
    """One simulated session (what a worker process needs; picklable)."""

    run: int
    set_path: str
    sessions_dir: str
    seed: int
    params_path: str | None
    window_size: tuple[int, int] = (640, 480)
    frame_cache: str | None = None
    draw_videos: bool = False
    protocol: str | None = None  # a protocol file (None: the preset thesis2009)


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
    # imported here, in the worker, after _worker_init has made the process headless
    from study.frame_cache import FrameCache
    from study.session import SessionConfig, run_session

    try:
        agent = ModelAgent(load_params(job.params_path), run=job.run, seed=job.seed)
        config = SessionConfig(run=job.run, set_path=Path(job.set_path), sessions_dir=Path(job.sessions_dir),
                               audio="none", clock="virtual", agent="model", check_set=False,
                               window_size=tuple(job.window_size), protocol=job.protocol)
        cache = None if job.frame_cache is None else FrameCache(job.frame_cache)
        folder = run_session(config, agent=agent, frame_cache=cache, draw_videos=job.draw_videos)
        status = json.loads((folder / "session.json").read_text(encoding="utf-8"))["status"]
        return job.run, str(folder), status
    except InputError as exc:
        return job.run, "", f"error: {exc}"
    except Exception as exc:  # reported per run by the parent; the other sessions go on
        return job.run, "", "error: " + "".join(traceback.format_exception_only(type(exc), exc)).strip()


def simulate_sessions(runs, set_path, sessions_dir, *, seed: int = 0, params_path=None, jobs: int = 2,
                      window_size: tuple[int, int] = SIMULATION_WINDOW, show_progress: bool = True,
                      check: bool = True, draw_videos: bool = False,
                      share_frames: bool = True, protocol=None) -> list[tuple[int, str, str]]:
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
    draw_videos : bool
        False (default): nobody sees the dummy display, so the sessions' video frames are neither
        decoded, composed nor drawn (``study.session.run_session(draw_videos=False)``); the session
        files are the same either way.
    share_frames : bool
        With ``draw_videos``: compose each video once for all the sessions (``study.frame_cache``,
        in a temporary folder removed at the end) instead of once per trial; the files are the same.
    protocol : path-like or None
        The study's protocol file (None: the preset ``thesis2009``); every level of it needs
        participant parameters.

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
    runs = list(runs)
    from stimuli.fusion.modes import read_protocol

    sset = load_set(set_path)
    design = read_protocol(protocol, stimulus_set=sset)
    check_levels(load_params(params_path), design)  # refuse bad parameters, or a level without any, before any work
    if check:
        problems = check_set(sset.root, protocol=design)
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
    check_sessions_dir(sessions_dir)  # a file, read-only or full disk: one line, exit 2
    with tempfile.TemporaryDirectory(prefix="wisar-frames-") as cache:
        work = [SimulationJob(run=r, set_path=str(sset.root), sessions_dir=str(sessions_dir), seed=int(seed),
                              params_path=None if params_path is None else str(params_path),
                              window_size=tuple(window_size), draw_videos=bool(draw_videos),
                              frame_cache=cache if share_frames and draw_videos else None,
                              protocol=None if protocol is None else str(protocol))
                for r in runs]
        results = _run_jobs(work, jobs=jobs, show_progress=show_progress)
    return [results[r] for r in runs]


def _context():
    """The workers' start method (``wisar_common.processes``): forks of a fork server that imported the
    runner once, where there is one (each spawned interpreter would import it again, about 1.3 s of CPU)."""
    return worker_context([__name__])


def _run_jobs(work: list[SimulationJob], *, jobs: int, show_progress: bool) -> dict[int, tuple[int, str, str]]:
    """Run the jobs in ``jobs`` worker processes (:func:`_context`); run -> (run, folder, status)."""
    results: dict[int, tuple[int, str, str]] = {}
    ctx = _context()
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
    return results


@dataclass(frozen=True)
class PowerResult:
    """Result of :func:`estimate_power`.

    Attributes
    ----------
    runs, reps : int
    alpha : float
    table : pandas.DataFrame
        One row per response: ``response, power, ci_low, ci_high, significant,
        fitted, mean_<level>..., median_p, ratio...`` (``power`` = the
        share of fitted replications with the display term's p < alpha,
        with a 95 % Wilson interval; a mean per display level of the protocol's ``[analysis]
        display_order`` and the ratios over the first, named as ``wisar power``'s,
        :func:`wisar.simulation.power.mean_columns`; the thesis: ``mean_combined,
        mean_side_by_side``, ``ratio`` = side-by-side / combined).
    per_rep : pandas.DataFrame
        ``rep, response, p, mean_<level>...`` (the thesis: ``mean_combined, mean_side_by_side``).
    """

    runs: int
    reps: int
    alpha: float
    table: object
    per_rep: object


def estimate_power(*, runs: int, reps: int, params_path=None, set_path=None, duration_s: float = 60.0,
                   seed: int = 0, alpha: float = 0.05, first_run: int = 0,
                   responses=("false_positives", "miscounted_tones"), show_progress: bool = True,
                   protocol=None) -> PowerResult:
    """How often a simulated study of ``runs`` participants finds the display effect (reference path, no pixels).

    The route ``wisar power`` took before the power curve (and the baseline its
    fast path is measured and checked against): per-trial model functions and
    a REML fit per study, about 0.5-0.8 s per study of 32 participants.

    Each replication ``k`` simulates participants with run numbers
    ``first_run + k * runs ... first_run + k * runs + runs - 1`` (so each replication has its own
    participants and schedules, and Table 3.1 rows stay balanced when
    ``runs`` is a multiple of 4) with :func:`wisar.simulation.fast.simulate_trials`
    -- the participant model's own functions, no runner, no pixels, a
    detected target taken as a hit and a false alarm as a false positive --
    and fits ``response ~ display * task + video + position + (1 | run)``
    (the protocol's ``[analysis] fixed``; the thesis preset's here) with ``analysis.mixed.fit_mixed``; the display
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
        to use; None = :func:`wisar.simulation.profiles.thesis_like_videos` of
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
    protocol : Protocol or None
        The design (levels, schedules, model); None: the preset ``thesis2009``. Each of its levels
        needs participant parameters (refused by name otherwise).
    """
    if runs < 2:
        raise InputError(f"--runs: a mixed model needs at least 2 participants, got {runs}")
    params = load_params(params_path)
    from stimuli.fusion.modes import read_protocol
    from wisar.simulation.power import mean_columns

    protocol = read_protocol() if protocol is None else protocol
    check_levels(params, protocol)
    mean_cols, ratio_cols = mean_columns(protocol)
    videos, schedule = study_inputs(set_path=set_path, duration_s=duration_s, protocol=protocol)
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
                    fit = fit_mixed(trials, resp, protocol.fixed, "run", factors=list(FACTORS))
                    anova = fit.anova()
                    p = float(anova.loc[anova["term"] == "display", "p"].iloc[0])
                except (ValueError, np.linalg.LinAlgError):
                    p = math.nan  # counted as not fitted; the table reports how many were
            rows.append({"rep": rep, "response": resp, "p": p,
                         **{c: float(means.get(c[len("mean_"):], math.nan)) for c in mean_cols}})
    per_rep = pd.DataFrame(rows)
    table = []
    from scipy import stats  # imported here: about 1 s at import time, for every `wisar` command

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
                      "fitted": n, **{c: g[c].mean() for c in mean_cols},
                      "median_p": float(g["p"].median()) if n else math.nan})
    table = pd.DataFrame(table)
    for ratio, level in zip(ratio_cols, mean_cols[1:]):  # each level over the reference, as wisar power's
        table[ratio] = table[level] / table[mean_cols[0]]
    return PowerResult(runs=runs, reps=reps, alpha=alpha, table=table, per_rep=per_rep)
