"""The generative model of the simulated participant: pure functions from parameters and random
generators to what a person does in the study.

:class:`wisar.simulation.agent.ModelAgent` plays these functions through the real session runner;
:mod:`wisar.simulation.fast` draws them without the runner. The parameters and their defaults are
documented in ``wisar/simulation/participant_params.toml`` (:mod:`wisar.simulation.params`);
``docs/simulation.md`` explains the model:

- **Subject.** Each run is one participant with random effects drawn once
  (:func:`draw_subject`): a detection skill, a false-alarm factor, a tone-error
  factor, a reaction-time factor and a confidence bias. These are the
  "subject" variance the mixed model of the analysis estimates.
- **Detection.** For each target of a video (:func:`target_table` summarises
  the targets CSV), P(detect) = P(notice) x P(enough time) x (1 - P(distracted))
  (:func:`detection_probabilities`). P(notice) depends on where the target
  shows (``detectable_in``: visible, ir, both), the display (the combined
  display shows both modalities in one place, side-by-side splits attention
  over two screens), the tone task, the target's size, its ``variant`` and the
  subject's skill; P(enough time) on how long it is in view; distraction on
  another target appearing briefly while it is in view (:func:`distracted`).
- **Reaction times.** A detected target's key is pressed a lognormal time
  after the frame it enters view, truncated so the press is no later than
  ``late_limit_s`` after it leaves view (:func:`reaction_times_s`).
- **False alarms.** A negative binomial number per video (Poisson at a rate
  per minute that is higher side-by-side, times a per-trial gamma factor) at
  times clear of targets of the pressed kind (:func:`false_alarm_presses`).
- **Tones.** Each tone played is mis-handled (missed, counted twice, or
  confused with the other pitch) with a probability that rises with the
  two-tone task and with side-by-side, times a per-trial gamma factor
  (:func:`tone_reports`).
- **Post-video answers and confidences** (0-4, 0 = most confident) follow from
  what happened in the trial (:func:`post_video_answers`); the questionnaire
  answers follow the proportions of Tables 3.4-3.6 (:func:`answer_item`);
  training is repeated with a set probability (:func:`training_passes`).

Everything is deterministic from ``(seed, run)``: every decision draws from
its own ``numpy.random.Generator`` seeded from ``(seed, run, stream, keys)``
(:func:`wisar.simulation.streams.rng_for`), so a resumed session, a trial
played twice, or the per-trial fast path
(:func:`wisar.simulation.fast.simulate_trials`, which draws trial outcomes from
these same functions without any pixels) get the same draws.

Times are seconds from the first frame of the video (``video_t_s``); frames
are 0-based indices as in the targets CSV; sizes are visible-frame pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import pandas as pd
from scipy.special import ndtr, ndtri

from wisar_common.errors import InputError
from stimuli.stimulus_set import DETECTABLE_IN
from study.agent_api import FormAnswer, FormItem, KeyPress, PostVideoAnswers
from wisar_common.formats.protocol import preset_targets
from wisar.simulation.params import ParticipantParams
from wisar.simulation.streams import STREAM_FORM, STREAM_SUBJECT, STREAM_TRAINING, rng_for


# --------------------------------------------------------------------------- the subject

@dataclass(frozen=True)
class SubjectTraits:
    """One simulated participant's random effects.

    Attributes
    ----------
    detection_logit : float
        Added to the log-odds of noticing every target.
    false_alarm_factor, tone_error_factor : float
        Multipliers (lognormal with mean 1) of the false-alarm rate and the
        tone-error probability.
    reaction_factor : float
        Multiplier (lognormal with median 1) of reaction times.
    confidence_bias : float
        Added to both latent confidences (positive = less confident).
    second_key : bool
        Whether this participant presses a target kind's second key where the protocol gives it two
        (the thesis' red circle: '/' rather than 'x'; probability ``1 - subject.circle_key_x_prob``).
    training_passes : int
        How many times the participant goes through training (>= 1).
    """

    detection_logit: float
    false_alarm_factor: float
    tone_error_factor: float
    reaction_factor: float
    confidence_bias: float
    second_key: bool
    training_passes: int

    def key_for(self, kind: str, keys: Mapping[str, Sequence[str]]) -> str | None:
        """The key this participant presses for ``kind`` (``keys``: the protocol's kind -> keys), None for a
        kind without keys."""
        ks = tuple(keys.get(kind, ()))
        if not ks:
            return None
        return ks[1] if self.second_key and len(ks) > 1 else ks[0]


def training_passes(params: ParticipantParams, rng: np.random.Generator) -> int:
    """Number of training passes: 1, then one more with ``repeat_prob`` each time, up to ``max_passes``."""
    passes = 1
    while passes < params.training.max_passes and rng.random() < params.training.repeat_prob:
        passes += 1
    return passes


def draw_subject(params: ParticipantParams, *, seed: int, run: int) -> SubjectTraits:
    """Draw the random effects of participant ``run`` (deterministic from ``(seed, run)``)."""
    s = params.subject
    rng = rng_for(seed, run, STREAM_SUBJECT)
    z = rng.standard_normal(5)
    second = not rng.random() < params.subject.circle_key_x_prob
    passes = training_passes(params, rng_for(seed, run, STREAM_TRAINING))
    return SubjectTraits(
        detection_logit=float(s.detection_logit_sd * z[0]),
        false_alarm_factor=float(math.exp(s.false_alarm_log_sd * z[1] - s.false_alarm_log_sd ** 2 / 2)),
        tone_error_factor=float(math.exp(s.tone_error_log_sd * z[2] - s.tone_error_log_sd ** 2 / 2)),
        reaction_factor=float(math.exp(s.reaction_log_sd * z[3])),
        confidence_bias=float(s.confidence_sd * z[4]),
        second_key=second,
        training_passes=passes,
    )


def _preset_keys() -> dict[str, tuple[str, ...]]:
    """The preset ``thesis2009``'s target kind -> keys (person 'z', red circle 'x' or '/')."""
    return {k.kind: k.keys for k in preset_targets().kinds}


#: The average participant (all random effects at their medians), for tests and expectations.
AVERAGE_SUBJECT = SubjectTraits(0.0, 1.0, 1.0, 1.0, 0.0, False, 1)


# --------------------------------------------------------------------------- targets and detection

def target_table(targets: pd.DataFrame, *, fps: float) -> pd.DataFrame:
    """One row per target of a video, with what the model needs.

    Parameters
    ----------
    targets : DataFrame
        A targets CSV (``stimuli.stimulus_set.TARGET_COLUMNS``): one row per
        target per frame in view, boxes ``x, y, w, h`` in visible pixels.
    fps : float
        Frames per second of the video.

    Returns
    -------
    DataFrame
        Indexed 0..n-1, columns ``target_id, kind, variant, detectable_in,
        first_frame, last_frame, enter_s, leave_s, view_s, size_px``:
        ``enter_s = first_frame / fps`` (the time that frame is shown),
        ``leave_s = (last_frame + 1) / fps``, ``view_s`` the number of frames
        in view / fps and ``size_px`` the square root of the mean box area.
    """
    cols = ["target_id", "kind", "variant", "detectable_in", "first_frame", "last_frame",
            "enter_s", "leave_s", "view_s", "size_px"]
    if targets is None or len(targets) == 0:
        return pd.DataFrame({c: pd.Series(dtype=object) for c in cols})
    area = targets["w"].astype(float) * targets["h"].astype(float)
    g = targets.assign(_area=area).groupby("target_id", sort=True)
    table = pd.DataFrame({
        "target_id": list(g.groups.keys()),
        "kind": g["kind"].first().to_numpy(),
        "variant": g["variant"].first().astype(str).to_numpy(),
        "detectable_in": g["detectable_in"].first().to_numpy(),
        "first_frame": g["frame"].min().to_numpy().astype(int),
        "last_frame": g["frame"].max().to_numpy().astype(int),
        "n_frames": g["frame"].nunique().to_numpy().astype(int),
        "size_px": np.sqrt(g["_area"].mean().to_numpy()),
    })
    table["enter_s"] = table["first_frame"] / fps
    table["leave_s"] = (table["last_frame"] + 1) / fps
    table["view_s"] = table["n_frames"] / fps
    return table[cols].reset_index(drop=True)


def distracted(table: pd.DataFrame, *, distractor_max_view_s: float,
               distractor_kinds: tuple[str, ...] = ("person", "circle")) -> np.ndarray:
    """Which targets are distracted: another target *appears briefly* while they are in view.

    Target A is distracted when some other target B of a kind in
    ``distractor_kinds`` enters view (its first frame) after A's first frame
    and no later than A's last frame, and B is in view for at most
    ``distractor_max_view_s`` seconds (a sudden, brief appearance draws the
    eye, as the red circle of the thesis' Fig. 3.4). Shape (n_targets,), bool.
    """
    if len(table) == 0:
        return np.zeros(0, bool)
    first = table["first_frame"].to_numpy()
    last = table["last_frame"].to_numpy()
    brief = ((table["view_s"].to_numpy(float) <= distractor_max_view_s)
             & table["kind"].isin(distractor_kinds).to_numpy())
    enters_during = (first[None, :] > first[:, None]) & (first[None, :] <= last[:, None])
    return (enters_during & brief[None, :]).any(axis=1)


def logistic(x: np.ndarray) -> np.ndarray:
    """``1 / (1 + exp(-x))``, elementwise (written out so the agent and the vectorised fast path share it)."""
    return 1.0 / (1.0 + np.exp(-x))


def detection_probabilities(table: pd.DataFrame, *, display: str, task: str,
                            subject: SubjectTraits, params: ParticipantParams, factors=()) -> np.ndarray:
    """P(detect) of each target of :func:`target_table`, shape (n_targets,).

    P = logistic(notice logit) x logistic(view_slope * ln(view_s / half_view_s))
    x (1 - P(distracted)); the terms are described in ``participant_params.toml``.
    """
    if len(table) == 0:
        return np.zeros(0)
    logit, p_time, p_distract = detection_terms(table, display=display, task=task, params=params, factors=factors)
    return logistic(logit + subject.detection_logit) * p_time * (1.0 - p_distract)


def detection_terms(table: pd.DataFrame, *, display: str, task: str,
                    params: ParticipantParams, factors=()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The parts of :func:`detection_probabilities` that do not depend on the subject.

    ``factors``: the trial's levels of the protocol's extra factors, ``(factor, level)`` pairs
    (``TrialContext.factors``); their ``detection_logit`` shifts add to the display's and the task's
    (:meth:`~wisar.simulation.params.ParticipantParams.factor_effect`). The same holds for the
    ``factors`` of the reaction, false-alarm and tone functions below (their factors multiply).

    Returns ``(logit, p_time, p_distract)``, each shape (n_targets,): the
    notice log-odds without the subject's skill, P(enough time) and
    P(distracted), so ``P(detect) = logistic(logit + skill) * p_time * (1 - p_distract)``
    (the fast path of ``wisar power`` adds each simulated subject's skill to
    ``logit``).
    """
    d = params.detection
    n = len(table)
    if n == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    where = table["detectable_in"].to_numpy()
    bad = [w for w in where if w not in DETECTABLE_IN]
    if bad:
        raise InputError(f"targets: detectable_in {bad[0]!r} is not one of {', '.join(DETECTABLE_IN)}")
    level = params.display_level(display)
    logit = np.array([d.base_logit(w) + level.shift(w) for w in where])
    logit += np.array([d.variant_shift(v) for v in table["variant"]])
    logit += d.size_logit_per_log * np.log(np.maximum(table["size_px"].to_numpy(float), 1e-3) / d.reference_size_px)
    logit += params.task_level(task).detection_logit
    if factors:
        logit += params.factor_effect(factors).detection_logit
    # the kind's shift last: 0.0 for the thesis' kinds, so their sums are what they were
    logit += np.array([params.kind_level(str(k)).detection_logit for k in table["kind"]])
    view_s = np.maximum(table["view_s"].to_numpy(float), 1e-6)
    p_time = logistic(d.view_slope_per_log * np.log(view_s / d.half_view_s))
    hot = np.isin(where, ("ir", "both"))
    p_distract = np.where(distracted(table, distractor_max_view_s=d.distractor_max_view_s,
                                     distractor_kinds=d.distractor_kinds),
                          d.distraction_prob * np.where(hot, d.distraction_hot_factor, 1.0), 0.0)
    return logit, p_time, p_distract


def reaction_times_s(n: int, *, display: str, task: str, limit_s: np.ndarray, subject: SubjectTraits,
                     params: ParticipantParams, rng: np.random.Generator, factors=(),
                     kinds: Sequence[str] | None = None) -> np.ndarray:
    """Lognormal reaction times (seconds after the target enters view), truncated at ``limit_s``.

    Drawn by inverse CDF from the lognormal restricted to ``(0, limit_s]``, so
    every press lands while the scorer still counts it as a hit: with
    ``mu = ln(median)``, ``F(x) = Phi((ln x - mu) / log_sd)`` and
    ``rt = exp(mu + log_sd * Phi^-1(u F(limit)))``, u uniform. (Written with
    ``scipy.special.ndtr``/``ndtri`` rather than ``scipy.stats.lognorm``,
    whose frozen distributions cost about a millisecond each to build, which
    the fast path of ``wisar power`` would pay per trial.) Shape (n,);
    ``limit_s`` shape (n,), > 0. ``kinds``: each target's kind (shape (n,)), whose
    ``reaction_factor`` multiplies its median (:meth:`ParticipantParams.kind_level`); None: factors of 1.
    """
    r = params.reaction
    median = r.median_s * subject.reaction_factor
    median *= params.display_level(display).reaction_factor
    median *= params.task_level(task).reaction_factor
    if factors:
        median *= params.factor_effect(factors).reaction_factor
    mu, sd = math.log(median), max(r.log_sd, 1e-9)
    if kinds is not None:  # ln(1) = 0 exactly: the thesis' kinds keep their draws
        mu = mu + np.log(np.array([params.kind_level(str(k)).reaction_factor for k in kinds], float))
    limit_s = np.asarray(limit_s, float)
    top = ndtr((np.log(limit_s) - mu) / sd)
    u = rng.random(n)
    rt = np.exp(mu + sd * ndtri(np.clip(u * top, 1e-300, 1.0)))
    return np.minimum(rt, limit_s)


@dataclass(frozen=True)
class TrialPlan:
    """What the participant does during one video.

    Attributes
    ----------
    targets : DataFrame
        :func:`target_table` plus ``p_detect``, ``detected`` (bool) and
        ``press_s`` (seconds from the first frame; NaN when not detected).
    false_alarm_s : tuple of float
        Times of the false-alarm presses.
    false_alarm_keys : tuple of str
    presses : tuple of KeyPress
        All presses in time order (hits and false alarms).
    """

    targets: pd.DataFrame
    false_alarm_s: tuple[float, ...]
    false_alarm_keys: tuple[str, ...]
    presses: tuple[KeyPress, ...]

    @property
    def n_detected(self) -> int:
        return int(self.targets["detected"].sum()) if len(self.targets) else 0

    @property
    def n_missed(self) -> int:
        return len(self.targets) - self.n_detected


def trial_factor(cv: float, rng: np.random.Generator) -> float:
    """A gamma-distributed multiplier with mean 1 and coefficient of variation ``cv`` (1.0 when cv = 0).

    Shape 1 / cv^2, scale cv^2: one draw per trial makes the trial's counts
    over-dispersed (some trials go badly), beyond the subject's random effect.
    """
    if cv <= 0:
        return 1.0
    return float(rng.gamma(1.0 / cv ** 2, cv ** 2))


#: Times a false alarm is redrawn while it falls near a target of its kind; after that the last draw
#: is kept. Not a parameter: a cap on the loop, reached only when such targets fill nearly the whole
#: video (participant_params.toml, "Fixed numbers").
FALSE_ALARM_REDRAWS = 50


def false_alarm_presses(table: pd.DataFrame, *, display: str, task: str, duration_s: float,
                        subject: SubjectTraits, params: ParticipantParams, rng: np.random.Generator,
                        keys: Mapping[str, Sequence[str]] | None = None,
                        factors=()) -> tuple[list[float], list[str]]:
    """False-alarm presses of one video: times (seconds) and keys.

    The number is Poisson with mean rate_per_min x duration_s / 60 (rate by
    display, times the two-tone factor, the subject's factor and a per-trial
    gamma factor of mean 1 and coefficient of variation ``trial_cv``: a
    negative binomial count, as over-dispersed as the thesis' data); each press
    is of a target kind drawn with the kinds' ``false_alarm_share`` (:func:`false_alarm_kinds`: the
    thesis' person with ``person_share``, else its circle); its time is uniform over the
    video less ``edge_s`` at each end (less a quarter at each end of a video
    shorter than ``4 * edge_s``), redrawn (up to :data:`FALSE_ALARM_REDRAWS`
    times) while it falls within ``clear_s`` of the in-view span of a target of
    the same kind, so the scorer cannot take it for a hit. ``keys``: the protocol's kind -> keys
    (:meth:`SubjectTraits.key_for`; None: the preset's); a press of a kind without keys is not made.
    """
    keys_of = _preset_keys() if keys is None else keys
    fa = params.false_alarms
    rate = params.display_level(display).false_alarms_per_min
    rate *= params.task_level(task).false_alarm_factor
    if factors:
        rate *= params.factor_effect(factors).false_alarm_factor
    lam = rate * subject.false_alarm_factor * duration_s / 60.0
    lam *= trial_factor(fa.trial_cv, rng)
    n = int(rng.poisson(lam))
    times: list[float] = []
    pressed: list[str] = []
    kinds = table["kind"].to_numpy()
    enter = table["enter_s"].to_numpy(float) - fa.clear_s
    leave = table["leave_s"].to_numpy(float) + fa.clear_s
    candidates, cum = false_alarm_kinds(params, keys_of)
    spans = {kind: (enter[kinds == kind], leave[kinds == kind]) for kind in candidates}
    lo, hi = min(fa.edge_s, duration_s / 4), max(duration_s - fa.edge_s, duration_s * 3 / 4)
    for _ in range(n):
        u = rng.random()
        kind = next((k for k, c in zip(candidates, cum) if u < c), candidates[-1])
        a, b = spans[kind]
        t = float(rng.uniform(lo, hi))
        for _attempt in range(FALSE_ALARM_REDRAWS):
            if not np.any((a <= t) & (t <= b)):
                break
            t = float(rng.uniform(lo, hi))
        key = subject.key_for(kind, keys_of)
        if key is not None:
            times.append(t)
            pressed.append(key)
    return times, pressed


def false_alarm_kinds(params: ParticipantParams,
                      keys: Mapping[str, Sequence[str]]) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """The kinds a false alarm can be of and their cumulative probabilities.

    The thesis' person and circle, then the protocol's other kinds (``keys``: kind -> keys), each with
    its ``false_alarm_share`` (:meth:`ParticipantParams.kind_level`) over the sum of all of them. A
    false alarm of a kind without keys is not pressed (a protocol that drops the circle keeps its
    share unpressed, as before kinds were the protocol's). With the thesis' two the first threshold
    is ``person_share`` exactly (``a + (1 - a)`` is 1 in floating point), so the draws are as they were.
    """
    candidates = tuple(dict.fromkeys(("person", "circle", *keys)))
    shares = np.array([params.kind_level(k).false_alarm_share for k in candidates], float)
    total = float(shares.sum())
    if not total > 0:
        raise InputError("participant parameters: the false_alarm_share of every target kind is 0; give one "
                         "kind a share > 0 ([levels.kind.<kind>], false_alarms.person_share)")
    return candidates, tuple(float(c) for c in np.cumsum(shares) / total)


def keyed_false_alarm_share(params: ParticipantParams, keys: Mapping[str, Sequence[str]]) -> float:
    """The share of false alarms that are pressed: of the kinds :func:`false_alarm_kinds` draws, those with keys
    (exactly 1.0 when every one has keys, as in the thesis' protocol; what :func:`false_alarm_presses`
    keeps, for the vectorised fast path)."""
    candidates, cum = false_alarm_kinds(params, keys)
    if all(keys.get(k) for k in candidates):
        return 1.0
    probs = np.diff(np.concatenate(([0.0], cum)))
    return float(sum(p for k, p in zip(candidates, probs) if keys.get(k)))


#: Presses are due at least this long before the video ends (seconds). Not a parameter: the runner
#: delivers an agent's press only while the video plays, so a later one would be lost and the scorer
#: would disagree with the model (participant_params.toml, "Fixed numbers").
PRESS_END_MARGIN_S = 0.05


def press_windows_s(table: pd.DataFrame, *, duration_s: float, params: ParticipantParams) -> np.ndarray:
    """Longest reaction time of each target that still counts, seconds after it enters view.

    ``min(leave_s + late_limit_s, duration_s - PRESS_END_MARGIN_S) - enter_s``, shape
    (n_targets,): the press must come no later than ``reaction.late_limit_s`` after the target
    leaves view and before the video ends (:data:`PRESS_END_MARGIN_S`).
    """
    enter = table["enter_s"].to_numpy(float)
    end_s = duration_s - PRESS_END_MARGIN_S
    return np.minimum(table["leave_s"].to_numpy(float) + params.reaction.late_limit_s, end_s) - enter


def pressable(window_s: np.ndarray, params: ParticipantParams) -> np.ndarray:
    """Which targets can be pressed at all: a window of :func:`press_windows_s` longer than
    ``reaction.min_press_window_s`` (a target entering in the video's last moments counts as missed).
    Shape as ``window_s``, bool."""
    return window_s > params.reaction.min_press_window_s


def plan_trial(table: pd.DataFrame, *, display: str, task: str, duration_s: float,
               subject: SubjectTraits, params: ParticipantParams, rng: np.random.Generator,
               keys: Mapping[str, Sequence[str]] | None = None, factors=()) -> TrialPlan:
    """Draw what the participant does during one video (detections, presses, false alarms).

    Parameters
    ----------
    table : DataFrame
        :func:`target_table` of the video.
    display : {"side_by_side", "combined"}
    task : {"two_tone", "one_tone"}
    duration_s : float
        Length of the video (frames / fps).
    subject : SubjectTraits
    params : ParticipantParams
    rng : numpy.random.Generator
    keys : mapping of str to sequence of str, optional
        The protocol's target kind -> marking keys (``TrialContext.target_keys``); None: the preset's.
    factors : sequence of (str, str), optional
        The trial's levels of the protocol's extra factors (``TrialContext.factors``).
    """
    keys = _preset_keys() if keys is None else keys
    p = detection_probabilities(table, display=display, task=task, subject=subject, params=params, factors=factors)
    detected = rng.random(len(table)) < p
    enter = table["enter_s"].to_numpy(float)
    kinds = table["kind"].to_numpy()
    limit = press_windows_s(table, duration_s=duration_s, params=params)
    detected &= pressable(limit, params)
    press = np.full(len(table), np.nan)
    idx = np.flatnonzero(detected)
    if len(idx):
        rt = reaction_times_s(len(idx), display=display, task=task, limit_s=limit[idx], subject=subject,
                              params=params, rng=rng, factors=factors, kinds=kinds[idx])
        press[idx] = enter[idx] + rt
    fa_s, fa_keys = false_alarm_presses(table, display=display, task=task, duration_s=duration_s,
                                        subject=subject, params=params, rng=rng, keys=keys, factors=factors)
    presses = [KeyPress(float(t), subject.key_for(kind, keys)) for t, kind in zip(press[idx], kinds[idx])
               if subject.key_for(kind, keys) is not None]
    presses += [KeyPress(t, k) for t, k in zip(fa_s, fa_keys)]
    presses.sort(key=lambda kp: kp.video_t_s)
    table = table.assign(p_detect=p, detected=detected, press_s=press)
    return TrialPlan(table, tuple(fa_s), tuple(fa_keys), tuple(presses))


# --------------------------------------------------------------------------- tones

@dataclass(frozen=True)
class ToneOutcome:
    """Reported tone counts of one trial.

    ``reported`` maps pitch -> count reported (``low`` absent for the one-tone
    task); ``errors`` is the number of tones the participant mis-handled;
    ``miscounted`` = sum over pitches of |reported - presented|, the scorer's
    measure.
    """

    reported: dict[str, int]
    errors: int
    miscounted: int


def tone_error_probability(*, display: str, task: str, subject: SubjectTraits, params: ParticipantParams,
                           factor: float = 1.0, factors=()) -> float:
    """Probability that one tone is mis-handled (see ``[tones]`` in the parameters).

    ``factor`` is the trial's multiplier (:func:`trial_factor`); the result is
    capped at ``max_prob``.
    """
    t = params.tones
    p = params.task_level(task).tone_error_prob
    p *= params.display_level(display).tone_error_factor
    if factors:
        p *= params.factor_effect(factors).tone_error_factor
    return float(min(p * subject.tone_error_factor * factor, t.max_prob))


def scheduled_pitches(tones) -> tuple[str, ...]:
    """The pitches a trial's schedule plays, high first (a task's pitches: the schedule plays each of them)."""
    played = {str(t["pitch"]) for t in tones}
    return tuple(p for p in ("high", "low") if p in played)


def tone_reports(presented: Mapping[str, int], *, display: str, task: str, subject: SubjectTraits,
                 params: ParticipantParams, rng: np.random.Generator,
                 pitches: tuple[str, ...] | None = None, factors=()) -> ToneOutcome:
    """Draw the counts reported after a trial from the tones actually presented.

    The trial's error probability is :func:`tone_error_probability` with a
    per-trial gamma factor (mean 1, coefficient of variation ``trial_cv``: a
    trial where attention lapsed); given it, each tone of each pitch is,
    independently, counted right, missed, counted twice, or (two-tone task)
    counted as the other pitch.

    ``pitches`` are the task's (the protocol's task level's pitches, or those its schedule plays;
    default: the pitches ``presented`` counts); with two pitches a tone can be confused for the other.
    """
    t = params.tones
    p_err = tone_error_probability(display=display, task=task, subject=subject, params=params,
                                   factor=trial_factor(t.trial_cv, rng), factors=factors)
    if pitches is None:
        pitches = tuple(p for p in ("high", "low") if p in presented)
    if len(pitches) == 2:
        shares = (t.miss_share, t.double_share, t.confusion_share)
    else:
        shares = (t.miss_share + t.confusion_share, t.double_share, 0.0)
    probs = [1.0 - p_err, p_err * shares[0], p_err * shares[1], p_err * shares[2]]
    reported = {p: 0 for p in pitches}
    errors = 0
    for pitch in pitches:
        n = int(presented.get(pitch, 0))
        right, missed, double, confused = (int(v) for v in rng.multinomial(n, probs))
        reported[pitch] += right + 2 * double
        if confused:
            other = "low" if pitch == "high" else "high"
            reported[other] += confused
        errors += missed + double + confused
    miscounted = sum(abs(reported[p] - int(presented.get(p, 0))) for p in pitches)
    # a one-tone task playing low tones would be a schedule error; count them as presented-and-missed
    return ToneOutcome(reported, errors, miscounted)


# --------------------------------------------------------------------------- post-video answers

def _rating(latent: float) -> int:
    return int(np.clip(np.rint(latent), 0, 4))


def post_video_answers(plan: TrialPlan, tones: ToneOutcome, *, display: str, task: str, position: int,
                       subject: SubjectTraits, params: ParticipantParams,
                       rng: np.random.Generator, questions=()) -> PostVideoAnswers:
    """The post-video answers following from what happened in the trial.

    ``position`` is the study position 1..N (1 for training). Missed targets
    are each noticed with ``awareness`` (plus Poisson phantoms); the
    confidences are rounded latent values as described in ``[confidence]``.
    A protocol's own questions (``questions``: ``(key, max)``, scales 0..max) are answered
    with the marked-all confidence's latent value rescaled from 0-4 to 0..max: the simulated
    participant has no model of what such a question asks, so it answers as uncertain as it is
    about its marking (no random draws of its own, so the thesis' answers stay the same).
    """
    c = params.confidence
    rm = params.reported_misses
    noticed = int(rng.binomial(plan.n_missed, rm.awareness)) if plan.n_missed else 0
    missed_reported = noticed + int(rng.poisson(rm.phantom_per_video))
    unnoticed = plan.n_missed - noticed
    trend = c.position_slope * (position - 1)
    marked = (c.marked_base + c.marked_per_reported_miss * missed_reported + c.marked_per_unnoticed_miss * unnoticed
              + trend + subject.confidence_bias + c.marked_noise_sd * rng.standard_normal())
    tone = (params.display_level(display).tone_base(task, display=display) + c.tone_per_error * tones.errors + trend + subject.confidence_bias
            + c.tone_noise_sd * rng.standard_normal())
    return PostVideoAnswers(
        missed_reported=missed_reported,
        marked_all_confidence=_rating(marked),
        high_tones_reported=int(tones.reported.get("high", 0)),
        low_tones_reported=int(tones.reported["low"]) if "low" in tones.reported else None,
        tone_confidence=_rating(tone),
        extra=tuple((key, int(np.clip(np.rint(marked * top / 4.0), 0, top))) for key, top in questions),
    )


# --------------------------------------------------------------------------- questionnaires

def _draw_option(options: Sequence[str], weights: Sequence[float] | None, rng: np.random.Generator) -> int:
    if weights is None:
        return int(rng.integers(len(options)))
    return int(rng.choice(len(options), p=np.asarray(weights, float) / float(np.sum(weights))))


#: The follow-up item whose answer ``followup_4_follows_2`` copies, by the item that copies it (the keys of
#: thesis Appendix C: item 4, preference in a real search, follows item 2, easiest to find objects in).
FOLLOWS = {"4": "2"}


def copied_items(screens, params: ParticipantParams) -> dict[str, str]:
    """Which follow-up items of a protocol copy another's answer: ``{"4": "2"}`` or ``{}``.

    ``followup_4_follows_2`` is the share of participants whose answer to follow-up item 4 is their
    answer to item 2 (thesis 3.5). It applies to a protocol's ``screens`` (``Screens``) when its
    follow-up questionnaire has both items with options (choice or Likert) and as many options each;
    a protocol without an item 4 with options has nothing to copy (``{}``).

    Raises
    ------
    InputError
        With ``followup_4_follows_2 > 0``, an item 4 with options and no item 2 to copy, or one of
        another type or number of options (naming both items and the parameter to set to 0).
    """
    items = {i.key: i for i in screens.questionnaire("followup").items}
    out = {}
    for key, source in FOLLOWS.items():
        item = items.get(key)
        if item is None or item.type not in ("choice", "likert") or params.questionnaire.followup_4_follows_2 == 0:
            continue
        other = items.get(source)
        if other is None or other.type != item.type or len(other.options) != len(item.options):
            what = ("the protocol's follow-up questionnaire has no item " + repr(source) if other is None else
                    f"item {source!r} is a {other.type} item of {len(other.options)} options and item {key!r} a "
                    f"{item.type} item of {len(item.options)}")
            raise InputError(f"participant parameters: questionnaire.followup_4_follows_2 = "
                             f"{params.questionnaire.followup_4_follows_2:g} copies the answer to follow-up item "
                             f"{source!r} to item {key!r}, but {what}; set followup_4_follows_2 = 0 in the --params "
                             "file (docs/simulation.md)")
        out[key] = source
    return out


def answer_item(item: FormItem, *, seed: int, run: int, params: ParticipantParams,
                follows: Mapping[str, str] | None = None) -> FormAnswer:
    """The participant's answer to one questionnaire item.

    Consent: its one option, the protocol's ``screens.consent.agree``. Items of
    ``[questionnaire.pre_training]`` / ``[questionnaire.followup]``: drawn with
    those proportions (which must have one value per option on screen);
    a follow-up item of ``follows`` (:func:`copied_items` of the protocol; None: the thesis',
    :data:`FOLLOWS`) copies the answer to the item it names with ``followup_4_follows_2``. Other items
    with options (choice, Likert): uniform; a Likert answer is its point's number. Number items:
    uniform over their range. Free-text items: one of ``comments``. The free text
    of a "Yes, explain" choice: one of ``explain_texts``.
    """
    q = params.questionnaire
    rng = rng_for(seed, run, STREAM_FORM, item.form, item.item)
    if item.kind == "number":
        return FormAnswer(answer=str(int(rng.integers(item.minimum, item.maximum + 1))))
    if item.free_text or not item.options:
        return FormAnswer(answer="", text=str(q.comments[int(rng.integers(len(q.comments)))]))
    if item.form == "consent":
        return FormAnswer(answer=item.options[0])
    weights = q.proportions(item.form, item.item)
    if weights is not None and len(weights) != len(item.options):
        raise InputError(f"participant parameters: questionnaire.{item.form}.{item.item} has {len(weights)} "
                         f"proportions but the form shows {len(item.options)} options "
                         f"({', '.join(item.options)}); give one proportion per option")
    choice = _draw_option(item.options, weights, rng)
    follows = FOLLOWS if follows is None else follows
    if item.form == "followup" and str(item.item) in follows:
        source = follows[str(item.item)]
        if rng.random() < q.followup_4_follows_2:
            # the answer to the copied item: its own draw again (its proportions, its stream)
            item2 = q.proportions("followup", source)
            if item2 is not None and len(item2) == len(item.options):
                choice = _draw_option(item.options, item2, rng_for(seed, run, STREAM_FORM, "followup", source))
    answer = (item.values or item.options)[choice]
    text = ""
    if item.text_option is not None and item.options[choice] == item.text_option:
        text = str(q.explain_texts[int(rng.integers(len(q.explain_texts)))])
    return FormAnswer(answer=answer, text=text)

