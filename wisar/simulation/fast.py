"""The fast paths of ``wisar power``: simulated trials without the runner or any pixels.

- :func:`simulate_trials`: the per-trial path, the same model functions and seeds as
  :class:`wisar.simulation.agent.ModelAgent` (so the same draws as a session through the runner;
  tests/test_simulate.py checks it), one trial at a time.
- :func:`study_design` and :func:`draw_study`: whole studies at once, vectorised over
  participants, trials and targets (equal in distribution to the agent, not draw for draw).

Videos are :class:`wisar.simulation.profiles.VideoProfile` s and a schedule is ``schedule(run)``
(:func:`wisar.simulation.profiles.schedule_trials`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from wisar.simulation.model import (_preset_keys, detection_terms, draw_subject, keyed_false_alarm_share, logistic,
                                    plan_trial, post_video_answers, press_windows_s, pressable, scheduled_pitches,
                                    target_table, tone_reports)
from wisar.simulation.params import ParticipantParams
from wisar.simulation.profiles import VideoProfile
from wisar.simulation.streams import PHASE_CODES, STREAM_POST, STREAM_TONES, STREAM_TRIAL, rng_for


def simulate_trials(params: ParticipantParams, *, runs: Sequence[int], seed: int,
                    videos: Sequence[VideoProfile],
                    schedule: Callable[[int], Sequence[Mapping[str, Any]]],
                    keys: Mapping[str, Sequence[str]] | None = None) -> pd.DataFrame:
    """Simulated study trials drawn straight from the model, without the runner or any pixels.

    The per-trial fast path (the reference :func:`wisar.simulation.driver.estimate_power`
    uses): the functions :class:`wisar.simulation.agent.ModelAgent` uses
    (:func:`draw_subject`, :func:`plan_trial`, :func:`tone_reports`,
    :func:`post_video_answers`) with the same seeds, but
    a press is taken as scored the way the model meant it (a detected target
    is a hit, a false alarm a false positive) instead of going through
    ``events.csv`` and the scorer.

    Parameters
    ----------
    params : ParticipantParams
    runs : sequence of int
        Run numbers (participants).
    seed : int
    videos : sequence of VideoProfile
        The study videos.
    schedule : callable
        ``schedule(run)`` -> the run's study trials in viewing order, each a
        mapping with ``position, video_id, display, task, tones`` (``tones`` a
        list of ``{"onset_s", "pitch"}``), as in ``schedule.json``.
    keys : mapping of str to sequence of str, optional
        The protocol's target kind -> marking keys (``Protocol.targets``); None: the preset's.

    Returns
    -------
    DataFrame
        One row per run x trial (columns named as in ``trials.csv``): ``run, video, number, position, display,
        task, targets, hits, misses, false_positives, tones_presented,
        miscounted_tones, missed_reported, marked_all_confidence,
        tone_confidence``.
    """
    by_id = {v.video_id: v for v in videos}
    tables = {v.video_id: target_table(v.targets, fps=v.fps) for v in videos}
    rows = []
    for run in runs:
        subject = draw_subject(params, seed=seed, run=run)
        for trial in schedule(run):
            vid = by_id[trial["video_id"]]
            key = (PHASE_CODES["study"], 0, int(trial["position"]), vid.video_id)
            display, task = trial["display"], trial["task"]
            factors = tuple(trial.get("factors", {}).items())  # the extra factors' levels, the protocol's order
            plan = plan_trial(tables[vid.video_id], display=display, task=task, duration_s=vid.duration_s,
                              subject=subject, params=params, rng=rng_for(seed, run, STREAM_TRIAL, *key),
                              factors=factors, keys=keys)
            pitches = scheduled_pitches(trial["tones"])
            presented = {p: 0 for p in pitches}
            for tone in trial["tones"]:
                if float(tone["onset_s"]) < vid.duration_s:
                    presented[tone["pitch"]] += 1
            tones = tone_reports(presented, display=display, task=task, subject=subject, params=params,
                                 rng=rng_for(seed, run, STREAM_TONES, *key), pitches=pitches, factors=factors)
            answers = post_video_answers(plan, tones, display=display, task=task, position=int(trial["position"]),
                                         subject=subject, params=params, rng=rng_for(seed, run, STREAM_POST, *key))
            rows.append({
                "run": run, "video": vid.video_id, "number": vid.number, "position": int(trial["position"]),
                "display": display, "task": task, **dict(factors), "targets": len(plan.targets),
                "hits": plan.n_detected,
                "misses": plan.n_missed, "false_positives": len(plan.false_alarm_s),
                "tones_presented": sum(presented.values()), "miscounted_tones": tones.miscounted,
                "missed_reported": answers.missed_reported,
                "marked_all_confidence": answers.marked_all_confidence,
                "tone_confidence": answers.tone_confidence,
            })
    return pd.DataFrame(rows)



# --------------------------------------------------------------------------- vectorised fast path (whole studies)

@dataclass(frozen=True)
class StudyDesign:
    """One planned study for :func:`draw_study`: its runs' schedules, flattened into arrays.

    Everything that does not depend on the random draws is computed once
    (from the same model functions the agent uses: :func:`target_table`,
    :func:`detection_terms`), so a simulated study is a few dozen numpy
    calls. Make one with :func:`study_design`.

    Attributes
    ----------
    params : ParticipantParams
    runs : ndarray, shape (n_runs,)
        Run numbers (participants), in order.
    trials : DataFrame, shape (n_trials, 6)
        ``run, video, number, position, display, task``, one row per run x
        study trial (runs in order, trials in viewing order).
    trial_run : ndarray, shape (n_trials,)
        Index into ``runs`` of each trial.
    two_tone : ndarray of bool, shape (n_trials,)
        Whether the trial's task plays two pitches (then a tone can be confused for the other).
    fa_rate, tone_error_prob, tone_base : ndarray of float, shape (n_trials,)
        The trial's display and task levels' false-alarm rate per minute (display rate x task
        factor x the share of false alarms on kinds with keys, 1 in the thesis:
        :func:`~wisar.simulation.model.keyed_false_alarm_share`), tone-error probability (task probability x display factor) and tone-confidence
        base (:meth:`~wisar.simulation.params.ParticipantParams.display_level`, ``task_level``).
    position, n_targets, n_high, n_low : ndarray of int, shape (n_trials,)
        ``n_high``/``n_low``: tones presented (onset before the video's end;
        ``n_low`` is 0 for the one-tone task).
    duration_s : ndarray, shape (n_trials,)
    pair_trial : ndarray of int, shape (n_pairs,)
        Trial of each (trial, target) pair.
    pair_logit, pair_p_time, pair_p_distract : ndarray, shape (n_pairs,)
        :func:`detection_terms` of the pair's target on its trial.
    pair_pressable : ndarray of bool, shape (n_pairs,)
        False for a target entering too late to be pressed (counted missed,
        as :func:`plan_trial` does).
    """

    params: ParticipantParams
    runs: np.ndarray
    trials: pd.DataFrame
    trial_run: np.ndarray
    two_tone: np.ndarray
    fa_rate: np.ndarray
    tone_error_prob: np.ndarray
    tone_base: np.ndarray
    position: np.ndarray
    n_targets: np.ndarray
    n_high: np.ndarray
    n_low: np.ndarray
    duration_s: np.ndarray
    pair_trial: np.ndarray
    pair_logit: np.ndarray
    pair_p_time: np.ndarray
    pair_p_distract: np.ndarray
    pair_pressable: np.ndarray

    @property
    def n_runs(self) -> int:
        return int(len(self.runs))


#: Responses :func:`draw_study` returns (columns of ``trials.csv``).
FAST_RESPONSES = ("false_positives", "miscounted_tones", "hits", "misses", "detection_rate",
                  "missed_reported", "marked_all_confidence", "tone_confidence")


def study_design(params: ParticipantParams, *, runs: Sequence[int], videos: Sequence[VideoProfile],
                 schedule: Callable[[int], Sequence[Mapping[str, Any]]],
                 keys: Mapping[str, Sequence[str]] | None = None) -> StudyDesign:
    """Flatten the schedules of ``runs`` into a :class:`StudyDesign` (arguments as :func:`simulate_trials`)."""
    keyed = keyed_false_alarm_share(params, _preset_keys() if keys is None else keys)
    by_id = {v.video_id: v for v in videos}
    tables = {v.video_id: target_table(v.targets, fps=v.fps) for v in videos}
    cache: dict[tuple, tuple] = {}
    rows, run_idx, two, pos, ntar, nh, nl, dur = [], [], [], [], [], [], [], []
    factor_keys: tuple[str, ...] = ()
    fa_rate, tone_p, tone_base = [], [], []
    p_trial, p_logit, p_time, p_dis, p_ok = [], [], [], [], []
    for i, run in enumerate(runs):
        for trial in schedule(int(run)):
            vid = by_id[trial["video_id"]]
            display, task = trial["display"], trial["task"]
            factors = tuple(trial.get("factors", {}).items())  # the extra factors' levels, the protocol's order
            factor_keys = tuple(k for k, _ in factors)
            t = len(rows)
            rows.append((int(run), vid.video_id, vid.number, int(trial["position"]), display, task,
                         *(lv for _, lv in factors)))
            run_idx.append(i)
            d_level, t_level = params.display_level(display), params.task_level(task)
            two_pitches = len(scheduled_pitches(trial["tones"])) == 2
            two.append(two_pitches)
            # the same products, in the same order, as false_alarm_presses and tone_error_probability
            # without extra factors the effect's factors are 1.0, and x * 1.0 is x exactly: the thesis' rates as before
            effect = params.factor_effect(factors)
            fa_rate.append(d_level.false_alarms_per_min * t_level.false_alarm_factor * keyed * effect.false_alarm_factor)
            tone_p.append(t_level.tone_error_prob * d_level.tone_error_factor * effect.tone_error_factor)
            tone_base.append(d_level.tone_base(task, display=display))
            pos.append(int(trial["position"]))
            dur.append(vid.duration_s)
            high = sum(1 for tone in trial["tones"] if tone["pitch"] == "high" and float(tone["onset_s"]) < vid.duration_s)
            low = sum(1 for tone in trial["tones"] if tone["pitch"] == "low" and float(tone["onset_s"]) < vid.duration_s)
            nh.append(high)
            nl.append(low if two_pitches else 0)
            key = (vid.video_id, display, task, factors)
            if key not in cache:
                table = tables[vid.video_id]
                logit, pt, pd_ = detection_terms(table, display=display, task=task, params=params, factors=factors)
                window = press_windows_s(table, duration_s=vid.duration_s, params=params)
                cache[key] = (logit, pt, pd_, pressable(window, params))
            logit, pt, pd_, ok = cache[key]
            ntar.append(len(logit))
            p_trial.append(np.full(len(logit), t))
            p_logit.append(logit)
            p_time.append(pt)
            p_dis.append(pd_)
            p_ok.append(ok)
    cat = (lambda parts, dtype: np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype))
    return StudyDesign(
        params=params, runs=np.asarray(list(runs), dtype=int),
        trials=pd.DataFrame(rows, columns=["run", "video", "number", "position", "display", "task", *factor_keys]),
        trial_run=np.asarray(run_idx, int), two_tone=np.asarray(two, bool), fa_rate=np.asarray(fa_rate, float),
        tone_error_prob=np.asarray(tone_p, float), tone_base=np.asarray(tone_base, float),
        position=np.asarray(pos, int), n_targets=np.asarray(ntar, int), n_high=np.asarray(nh, int),
        n_low=np.asarray(nl, int), duration_s=np.asarray(dur, float),
        pair_trial=cat(p_trial, int), pair_logit=cat(p_logit, float), pair_p_time=cat(p_time, float),
        pair_p_distract=cat(p_dis, float), pair_pressable=cat(p_ok, bool))


def _gamma_factors(cv: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` draws of :func:`trial_factor` (gamma, mean 1, coefficient of variation ``cv``)."""
    if cv <= 0:
        return np.ones(n)
    return rng.gamma(1.0 / cv ** 2, cv ** 2, n)


def _chain_multinomial(n: np.ndarray, probs: Sequence[np.ndarray], rng: np.random.Generator) -> list[np.ndarray]:
    """Vectorised ``multinomial(n, [1 - sum(probs), *probs])`` as a chain of binomials.

    Returns the counts of the categories of ``probs`` (the first, "right",
    category is what is left). ``multinomial(n, p)`` has the same law as
    ``k_1 ~ Bin(n, p_1)``, ``k_2 ~ Bin(n - k_1, p_2 / (1 - p_1))``, ...; numpy's
    ``Generator.multinomial`` takes one probability vector per call, which
    would mean a Python loop over trials.
    """
    left = n.astype(np.int64)
    rest = np.ones_like(probs[0])
    out = []
    for p in probs:
        with np.errstate(divide="ignore", invalid="ignore"):
            q = np.where(rest > 0, np.clip(p / rest, 0.0, 1.0), 0.0)
        k = rng.binomial(left, q)
        out.append(k)
        left = left - k
        rest = rest - p
    return out


def draw_study(design: StudyDesign, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """One simulated study of ``design``: every participant and trial drawn at once.

    The same model as :func:`simulate_trials` and the :class:`~wisar.simulation.agent.ModelAgent`
    (the same distributions, parameters and per-trial structure), vectorised
    over participants, trials and (trial, target) pairs; the draws come from
    the one generator ``rng`` instead of a generator per decision, so the
    outcomes are equal in distribution to the agent's, not draw for draw
    (tests/test_power.py compares the two). Reaction and false-alarm *times*
    are not drawn: they do not change what is scored for the model's presses
    (a detected target is a hit, a false alarm a false positive).

    Parameters
    ----------
    design : StudyDesign
    rng : numpy.random.Generator

    Returns
    -------
    dict of str -> ndarray, shape (n_trials,)
        :data:`FAST_RESPONSES`, rows in ``design.trials`` order.
    """
    prm = design.params
    s = prm.subject
    n_runs, n_trials = design.n_runs, len(design.trial_run)
    z = rng.standard_normal((n_runs, 5))
    skill = s.detection_logit_sd * z[:, 0]
    fa_factor = np.exp(s.false_alarm_log_sd * z[:, 1] - s.false_alarm_log_sd ** 2 / 2)
    tone_factor = np.exp(s.tone_error_log_sd * z[:, 2] - s.tone_error_log_sd ** 2 / 2)
    bias = s.confidence_sd * z[:, 4]
    tr = design.trial_run
    # detection
    p = (logistic(design.pair_logit + skill[tr[design.pair_trial]]) * design.pair_p_time
         * (1.0 - design.pair_p_distract))
    detected = (rng.random(len(p)) < p) & design.pair_pressable
    hits = np.bincount(design.pair_trial[detected], minlength=n_trials)
    misses = design.n_targets - hits
    # false alarms: Poisson given the subject's factor and a per-trial gamma factor
    fa = prm.false_alarms
    lam = design.fa_rate * fa_factor[tr] * design.duration_s / 60.0 * _gamma_factors(fa.trial_cv, n_trials, rng)
    false_positives = rng.poisson(lam)
    # tones (tone_error_probability and tone_reports, per trial)
    t = prm.tones
    p_err = np.minimum(design.tone_error_prob * tone_factor[tr] * _gamma_factors(t.trial_cv, n_trials, rng), t.max_prob)
    miss_sh = np.where(design.two_tone, t.miss_share, t.miss_share + t.confusion_share)
    conf_sh = np.where(design.two_tone, t.confusion_share, 0.0)
    probs = [p_err * miss_sh, p_err * t.double_share, p_err * conf_sh]
    mh, dh, ch = _chain_multinomial(design.n_high, probs, rng)
    ml, dl, cl = _chain_multinomial(design.n_low, probs, rng)
    rep_high = design.n_high - mh - ch + dh + cl
    rep_low = design.n_low - ml - cl + dl + ch
    miscounted = np.abs(rep_high - design.n_high) + np.where(design.two_tone, np.abs(rep_low - design.n_low), 0)
    errors = mh + dh + ch + ml + dl + cl
    # post-video answers (post_video_answers)
    c, rm = prm.confidence, prm.reported_misses
    noticed = rng.binomial(misses, rm.awareness)
    missed_reported = noticed + rng.poisson(rm.phantom_per_video, n_trials)
    unnoticed = misses - noticed
    trend = c.position_slope * (design.position - 1)
    noise = rng.standard_normal((2, n_trials))
    marked = (c.marked_base + c.marked_per_reported_miss * missed_reported + c.marked_per_unnoticed_miss * unnoticed
              + trend + bias[tr] + c.marked_noise_sd * noise[0])
    tone_conf = design.tone_base + c.tone_per_error * errors + trend + bias[tr] + c.tone_noise_sd * noise[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        rate_det = np.where(design.n_targets > 0, hits / np.maximum(design.n_targets, 1), np.nan)
    return {
        "false_positives": false_positives.astype(float), "miscounted_tones": miscounted.astype(float),
        "hits": hits.astype(float), "misses": misses.astype(float), "detection_rate": rate_det,
        "missed_reported": missed_reported.astype(float),
        "marked_all_confidence": np.clip(np.rint(marked), 0, 4),
        "tone_confidence": np.clip(np.rint(tone_conf), 0, 4),
    }

