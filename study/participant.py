"""The simulated participant: a statistical model of a person doing the study, and
:class:`ModelAgent`, which plays it through the real session runner.

The model (its parameters and their defaults are documented in
``study/participant_params.toml``; ``docs/simulation.md`` explains it):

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
(:func:`rng_for`), so a resumed session, a trial played twice, or the fast
path of ``wisar power`` (:func:`simulate_trials`, which draws trial outcomes
from these same functions without any pixels) get the same draws.

Times are seconds from the first frame of the video (``video_t_s``); frames
are 0-based indices as in the targets CSV; sizes are visible-frame pixels.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from wisar_common.errors import InputError
from stimuli.stimulus_set import DETECTABLE_IN
from study.agent_api import FormAnswer, FormItem, KeyPress, PostVideoAnswers, TrialContext

#: The documented default parameters (shipped with the package).
DEFAULT_PARAMS_PATH = Path(__file__).with_name("participant_params.toml")

#: Random streams of :func:`rng_for` (one per kind of decision).
STREAM_SUBJECT = 1
STREAM_FORM = 2
STREAM_TRIAL = 3
STREAM_POST = 4
STREAM_TRAINING = 5
STREAM_TONES = 6

PHASE_CODES = {"training": 1, "study": 2}


# --------------------------------------------------------------------------- parameters

@dataclass(frozen=True)
class SubjectParams:
    """Spread of the per-participant random effects (section ``[subject]``)."""

    detection_logit_sd: float
    false_alarm_log_sd: float
    tone_error_log_sd: float
    reaction_log_sd: float
    confidence_sd: float


@dataclass(frozen=True)
class DetectionParams:
    """Detection of targets (section ``[detection]``).

    ``variant_logit`` is a tuple of ``(variant, logit shift)`` pairs.
    """

    logit_visible: float
    logit_ir: float
    logit_both: float
    combined_visible: float
    combined_ir: float
    combined_both: float
    side_by_side_visible: float
    side_by_side_ir: float
    side_by_side_both: float
    two_tone_logit: float
    size_logit_per_log: float
    reference_size_px: float
    half_view_s: float
    view_slope_per_log: float
    distraction_prob: float
    distraction_hot_factor: float
    distractor_max_view_s: float
    distractor_kinds: tuple[str, ...] = ("circle",)
    variant_logit: tuple[tuple[str, float], ...] = ()

    def base_logit(self, where: str) -> float:
        return float(getattr(self, f"logit_{where}"))

    def display_shift(self, display: str, where: str) -> float:
        return float(getattr(self, f"{display}_{where}"))

    def variant_shift(self, variant: str) -> float:
        return dict(self.variant_logit).get(str(variant), 0.0)


@dataclass(frozen=True)
class ReactionParams:
    """Reaction times of detected targets (section ``[reaction]``)."""

    median_s: float
    log_sd: float
    side_by_side_factor: float
    two_tone_factor: float
    late_limit_s: float


@dataclass(frozen=True)
class FalseAlarmParams:
    """False alarms (section ``[false_alarms]``)."""

    per_min_side_by_side: float
    per_min_combined: float
    two_tone_factor: float
    trial_cv: float
    person_share: float
    clear_s: float


@dataclass(frozen=True)
class ToneParams:
    """Tone-count errors (section ``[tones]``)."""

    error_prob_one_tone: float
    error_prob_two_tone: float
    side_by_side_factor: float
    trial_cv: float
    max_prob: float
    miss_share: float
    double_share: float
    confusion_share: float


@dataclass(frozen=True)
class ConfidenceParams:
    """The two post-video confidences, 0-4, 0 = most confident (section ``[confidence]``)."""

    marked_base: float
    marked_per_reported_miss: float
    marked_per_unnoticed_miss: float
    marked_noise_sd: float
    tone_base_combined_two_tone: float
    tone_base_combined_one_tone: float
    tone_base_side_by_side_two_tone: float
    tone_base_side_by_side_one_tone: float
    tone_per_error: float
    tone_noise_sd: float
    position_slope: float

    def tone_base(self, display: str, task: str) -> float:
        return float(getattr(self, f"tone_base_{display}_{task}"))


@dataclass(frozen=True)
class ReportedMissParams:
    """"How many objects do you feel you did not mark?" (section ``[reported_misses]``)."""

    awareness: float
    phantom_per_video: float


@dataclass(frozen=True)
class TrainingParams:
    """Repeats of the training section (section ``[training]``)."""

    repeat_prob: float
    max_passes: int


@dataclass(frozen=True)
class QuestionnaireParams:
    """Questionnaire answers (section ``[questionnaire]``).

    ``pre_training`` and ``followup`` are tuples of ``(item, proportions)``
    pairs, the proportions in the order of the options on the form.
    """

    followup_4_follows_2: float
    explain_texts: tuple[str, ...]
    comments: tuple[str, ...]
    pre_training: tuple[tuple[str, tuple[float, ...]], ...]
    followup: tuple[tuple[str, tuple[float, ...]], ...]

    def proportions(self, form: str, item: str) -> tuple[float, ...] | None:
        table = {"pre_training": self.pre_training, "followup": self.followup}.get(form, ())
        return dict(table).get(str(item))


@dataclass(frozen=True)
class ParticipantParams:
    """All parameters of the simulated participant (``participant_params.toml``).

    Make one with :func:`load_params`; change one value with
    ``dataclasses.replace(p, tones=dataclasses.replace(p.tones, side_by_side_factor=1.0))``.
    """

    subject: SubjectParams
    detection: DetectionParams
    reaction: ReactionParams
    false_alarms: FalseAlarmParams
    tones: ToneParams
    confidence: ConfidenceParams
    reported_misses: ReportedMissParams
    training: TrainingParams
    questionnaire: QuestionnaireParams


_SECTIONS: dict[str, type] = {
    "subject": SubjectParams, "detection": DetectionParams, "reaction": ReactionParams,
    "false_alarms": FalseAlarmParams, "tones": ToneParams, "confidence": ConfidenceParams,
    "reported_misses": ReportedMissParams, "training": TrainingParams,
    "questionnaire": QuestionnaireParams,
}
#: Sub-tables whose keys are free (variant names) or item ids.
_TABLE_FIELDS = {("detection", "variant_logit"), ("questionnaire", "pre_training"),
                 ("questionnaire", "followup")}


def _read_toml(path: Path) -> dict:
    if not path.is_file():
        raise InputError(f"{path}: parameter file not found; expected a TOML file like "
                         f"{DEFAULT_PARAMS_PATH} (copy it and edit it)")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc}); fix the line it names") from None


def _merge_checked(defaults: dict, user: dict, path: Path) -> dict:
    """Overlay ``user`` on ``defaults``, refusing keys the defaults do not have."""
    merged = {k: (dict(v) if isinstance(v, dict) else v) for k, v in defaults.items()}
    for section, values in user.items():
        if section not in defaults:
            raise InputError(f"{path}: unknown section [{section}]; expected one of "
                             f"{', '.join(defaults)}")
        if not isinstance(values, dict):
            raise InputError(f"{path}: '{section}' must be a table [{section}], got {type(values).__name__}")
        for key, value in values.items():
            if key not in defaults[section]:
                raise InputError(f"{path}: unknown key '{section}.{key}'; expected one of "
                                 f"{', '.join(defaults[section])} (see {DEFAULT_PARAMS_PATH})")
            if (section, key) in _TABLE_FIELDS:
                if not isinstance(value, dict):
                    raise InputError(f"{path}: '{section}.{key}' must be a table, got {value!r}")
                allowed = None if key == "variant_logit" else set(defaults[section][key])
                for sub in value:
                    if allowed is not None and sub not in allowed:
                        raise InputError(f"{path}: unknown key '{section}.{key}.{sub}'; expected "
                                         f"one of {', '.join(sorted(allowed))}")
                merged[section][key] = {**defaults[section][key], **value}
            else:
                merged[section][key] = value
    return merged


def _coerce(section: str, name: str, kind: Any, value: Any, path: Path) -> Any:
    where = f"{path}: '{section}.{name}'"
    if kind in (float, "float"):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(f"{where} must be a number, got {value!r}")
        return float(value)
    if kind in (int, "int"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{where} must be an integer, got {value!r}")
        return int(value)
    if name in ("explain_texts", "comments"):
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise InputError(f"{where} must be a non-empty list of strings, got {value!r}")
        return tuple(value)
    if name == "distractor_kinds":
        if not isinstance(value, list) or not all(v in ("person", "circle") for v in value):
            raise InputError(f"{where} must be a list of target kinds (\"person\", \"circle\"), got {value!r}")
        return tuple(value)
    if name == "variant_logit":
        return tuple((str(k), _coerce(section, f"{name}.{k}", float, v, path)) for k, v in sorted(value.items()))
    if name in ("pre_training", "followup"):
        items = []
        for k, v in sorted(value.items(), key=lambda kv: int(kv[0])):
            if (not isinstance(v, list) or not v
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and x >= 0 for x in v)):
                raise InputError(f"{where}.{k} must be a list of proportions >= 0, got {v!r}")
            if abs(sum(v) - 1.0) > 1e-6:
                raise InputError(f"{where}.{k}: proportions must sum to 1, got {sum(v):.6g}")
            items.append((str(k), tuple(float(x) for x in v)))
        return tuple(items)
    raise AssertionError(f"no coercion for {section}.{name}")  # a field added without a rule


_PROBABILITIES = {"distraction_prob", "distraction_hot_factor", "person_share", "max_prob", "miss_share",
                  "double_share", "confusion_share", "awareness", "repeat_prob", "followup_4_follows_2",
                  "error_prob_one_tone", "error_prob_two_tone"}
_POSITIVE = {"distractor_max_view_s", "reference_size_px", "half_view_s", "median_s", "side_by_side_factor", "two_tone_factor",
             "max_passes", "view_slope_per_log"}
_NON_NEGATIVE = {"detection_logit_sd", "false_alarm_log_sd", "tone_error_log_sd", "reaction_log_sd",
                 "confidence_sd", "log_sd", "late_limit_s", "per_min_side_by_side", "per_min_combined",
                 "clear_s", "trial_cv", "marked_noise_sd", "tone_noise_sd", "phantom_per_video"}


def _check_range(section: str, name: str, value: Any, path: Path) -> None:
    where = f"{path}: '{section}.{name}'"
    if name in _PROBABILITIES and not 0.0 <= value <= 1.0:
        raise InputError(f"{where} is a probability and must be in 0-1, got {value}")
    if name in _POSITIVE and not value > 0:
        raise InputError(f"{where} must be > 0, got {value}")
    if name in _NON_NEGATIVE and value < 0:
        raise InputError(f"{where} must be >= 0, got {value}")


def load_params(path: str | Path | None = None) -> ParticipantParams:
    """Read the participant parameters.

    Parameters
    ----------
    path : path-like, optional
        A TOML file with any subset of the keys of ``participant_params.toml``;
        the keys it leaves out keep their defaults. None: the defaults.

    Returns
    -------
    ParticipantParams

    Raises
    ------
    InputError
        If the file is missing or not TOML, has a key or section that is not
        a parameter (the message names it), a value of the wrong type or out of
        range, or miss/double/confusion shares that do not sum to 1.
    """
    defaults = _read_toml(DEFAULT_PARAMS_PATH)
    source = DEFAULT_PARAMS_PATH
    data = defaults
    if path is not None:
        source = Path(path)
        data = _merge_checked(defaults, _read_toml(source), source)
    sections = {}
    for section, cls in _SECTIONS.items():
        values = data[section]
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name not in values:
                if f.name == "variant_logit":
                    kwargs[f.name] = ()
                    continue
                raise InputError(f"{source}: missing key '{section}.{f.name}'")
            kind = {"float": float, "int": int}.get(str(f.type), f.type)
            value = _coerce(section, f.name, kind, values[f.name], source)
            _check_range(section, f.name, value, source)
            kwargs[f.name] = value
        sections[section] = cls(**kwargs)
    params = ParticipantParams(**sections)
    t = params.tones
    if abs(t.miss_share + t.double_share + t.confusion_share - 1.0) > 1e-6:
        raise InputError(f"{source}: tones.miss_share + double_share + confusion_share must sum to 1, got "
                         f"{t.miss_share + t.double_share + t.confusion_share:.6g}")
    return params


# --------------------------------------------------------------------------- randomness

def _key_int(key: Any) -> int:
    if key is None:
        return 0
    if isinstance(key, (int, np.integer)):
        return int(key) & 0xFFFFFFFF
    return zlib.crc32(str(key).encode("utf-8"))


def rng_for(seed: int, run: int, stream: int, *keys: Any) -> np.random.Generator:
    """The generator of one decision: seeded from ``(seed, run, stream, *keys)``.

    Strings among ``keys`` are hashed with CRC-32 (stable across processes,
    unlike ``hash``), None counts as 0.
    """
    return np.random.default_rng([_key_int(seed), _key_int(run), int(stream), *(_key_int(k) for k in keys)])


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
    circle_key : str
        The circle key this participant uses, ``x`` or ``/``.
    training_passes : int
        How many times the participant goes through training (>= 1).
    """

    detection_logit: float
    false_alarm_factor: float
    tone_error_factor: float
    reaction_factor: float
    confidence_bias: float
    circle_key: str
    training_passes: int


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
    key = "x" if rng.random() < 0.7 else "/"
    passes = training_passes(params, rng_for(seed, run, STREAM_TRAINING))
    return SubjectTraits(
        detection_logit=float(s.detection_logit_sd * z[0]),
        false_alarm_factor=float(math.exp(s.false_alarm_log_sd * z[1] - s.false_alarm_log_sd ** 2 / 2)),
        tone_error_factor=float(math.exp(s.tone_error_log_sd * z[2] - s.tone_error_log_sd ** 2 / 2)),
        reaction_factor=float(math.exp(s.reaction_log_sd * z[3])),
        confidence_bias=float(s.confidence_sd * z[4]),
        circle_key=key,
        training_passes=passes,
    )


#: The average participant (all random effects at their medians), for tests and expectations.
AVERAGE_SUBJECT = SubjectTraits(0.0, 1.0, 1.0, 1.0, 0.0, "x", 1)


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


def _logistic(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def detection_probabilities(table: pd.DataFrame, *, display: str, task: str,
                            subject: SubjectTraits, params: ParticipantParams) -> np.ndarray:
    """P(detect) of each target of :func:`target_table`, shape (n_targets,).

    P = logistic(notice logit) x logistic(view_slope * ln(view_s / half_view_s))
    x (1 - P(distracted)); the terms are described in ``participant_params.toml``.
    """
    if len(table) == 0:
        return np.zeros(0)
    logit, p_time, p_distract = detection_terms(table, display=display, task=task, params=params)
    return _logistic(logit + subject.detection_logit) * p_time * (1.0 - p_distract)


def detection_terms(table: pd.DataFrame, *, display: str, task: str,
                    params: ParticipantParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The parts of :func:`detection_probabilities` that do not depend on the subject.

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
    logit = np.array([d.base_logit(w) + d.display_shift(display, w) for w in where])
    logit += np.array([d.variant_shift(v) for v in table["variant"]])
    logit += d.size_logit_per_log * np.log(np.maximum(table["size_px"].to_numpy(float), 1e-3) / d.reference_size_px)
    if task == "two_tone":
        logit += d.two_tone_logit
    view_s = np.maximum(table["view_s"].to_numpy(float), 1e-6)
    p_time = _logistic(d.view_slope_per_log * np.log(view_s / d.half_view_s))
    hot = np.isin(where, ("ir", "both"))
    p_distract = np.where(distracted(table, distractor_max_view_s=d.distractor_max_view_s,
                                     distractor_kinds=d.distractor_kinds),
                          d.distraction_prob * np.where(hot, d.distraction_hot_factor, 1.0), 0.0)
    return logit, p_time, p_distract


def reaction_times_s(n: int, *, display: str, task: str, limit_s: np.ndarray, subject: SubjectTraits,
                     params: ParticipantParams, rng: np.random.Generator) -> np.ndarray:
    """Lognormal reaction times (seconds after the target enters view), truncated at ``limit_s``.

    Drawn by inverse CDF from the lognormal restricted to ``(0, limit_s]``, so
    every press lands while the scorer still counts it as a hit: with
    ``mu = ln(median)``, ``F(x) = Phi((ln x - mu) / log_sd)`` and
    ``rt = exp(mu + log_sd * Phi^-1(u F(limit)))``, u uniform. (Written with
    ``scipy.special.ndtr``/``ndtri`` rather than ``scipy.stats.lognorm``,
    whose frozen distributions cost about a millisecond each to build, which
    the fast path of ``wisar power`` would pay per trial.) Shape (n,);
    ``limit_s`` shape (n,), > 0.
    """
    from scipy.special import ndtr, ndtri

    r = params.reaction
    median = r.median_s * subject.reaction_factor
    if display == "side_by_side":
        median *= r.side_by_side_factor
    if task == "two_tone":
        median *= r.two_tone_factor
    mu, sd = math.log(median), max(r.log_sd, 1e-9)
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


def false_alarm_presses(table: pd.DataFrame, *, display: str, task: str, duration_s: float,
                        subject: SubjectTraits, params: ParticipantParams,
                        rng: np.random.Generator) -> tuple[list[float], list[str]]:
    """False-alarm presses of one video: times (seconds) and keys.

    The number is Poisson with mean rate_per_min x duration_s / 60 (rate by
    display, times the two-tone factor, the subject's factor and a per-trial
    gamma factor of mean 1 and coefficient of variation ``trial_cv``: a
    negative binomial count, as over-dispersed as the thesis' data); each press
    is on the person key with ``person_share``; its time is uniform over the
    video, redrawn (up to 50 times) while it falls within ``clear_s`` of the
    in-view span of a target of the same kind, so the scorer cannot take it
    for a hit.
    """
    fa = params.false_alarms
    rate = fa.per_min_side_by_side if display == "side_by_side" else fa.per_min_combined
    if task == "two_tone":
        rate *= fa.two_tone_factor
    lam = rate * subject.false_alarm_factor * duration_s / 60.0
    lam *= trial_factor(fa.trial_cv, rng)
    n = int(rng.poisson(lam))
    times: list[float] = []
    keys: list[str] = []
    kinds = table["kind"].to_numpy()
    enter = table["enter_s"].to_numpy(float) - fa.clear_s
    leave = table["leave_s"].to_numpy(float) + fa.clear_s
    spans = {kind: (enter[kinds == kind], leave[kinds == kind]) for kind in ("person", "circle")}
    lo, hi = min(0.2, duration_s / 4), max(duration_s - 0.2, duration_s * 3 / 4)
    for _ in range(n):
        kind = "person" if rng.random() < fa.person_share else "circle"
        a, b = spans[kind]
        t = float(rng.uniform(lo, hi))
        for _attempt in range(50):
            if not np.any((a <= t) & (t <= b)):
                break
            t = float(rng.uniform(lo, hi))
        times.append(t)
        keys.append("z" if kind == "person" else subject.circle_key)
    return times, keys


def plan_trial(table: pd.DataFrame, *, display: str, task: str, duration_s: float,
               subject: SubjectTraits, params: ParticipantParams, rng: np.random.Generator) -> TrialPlan:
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
    """
    p = detection_probabilities(table, display=display, task=task, subject=subject, params=params)
    detected = rng.random(len(table)) < p
    enter = table["enter_s"].to_numpy(float)
    kinds = table["kind"].to_numpy()
    end_s = duration_s - 0.05
    limit = np.minimum(table["leave_s"].to_numpy(float) + params.reaction.late_limit_s, end_s) - enter
    detected &= limit > 0.02  # a target entering in the last frames cannot be pressed in time
    press = np.full(len(table), np.nan)
    idx = np.flatnonzero(detected)
    if len(idx):
        rt = reaction_times_s(len(idx), display=display, task=task, limit_s=limit[idx], subject=subject,
                              params=params, rng=rng)
        press[idx] = enter[idx] + rt
    fa_s, fa_keys = false_alarm_presses(table, display=display, task=task, duration_s=duration_s,
                                        subject=subject, params=params, rng=rng)
    presses = [KeyPress(float(t), "z" if kind == "person" else subject.circle_key)
               for t, kind in zip(press[idx], kinds[idx])]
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
                           factor: float = 1.0) -> float:
    """Probability that one tone is mis-handled (see ``[tones]`` in the parameters).

    ``factor`` is the trial's multiplier (:func:`trial_factor`); the result is
    capped at ``max_prob``.
    """
    t = params.tones
    p = t.error_prob_two_tone if task == "two_tone" else t.error_prob_one_tone
    if display == "side_by_side":
        p *= t.side_by_side_factor
    return float(min(p * subject.tone_error_factor * factor, t.max_prob))


def tone_reports(presented: Mapping[str, int], *, display: str, task: str, subject: SubjectTraits,
                 params: ParticipantParams, rng: np.random.Generator) -> ToneOutcome:
    """Draw the counts reported after a trial from the tones actually presented.

    The trial's error probability is :func:`tone_error_probability` with a
    per-trial gamma factor (mean 1, coefficient of variation ``trial_cv``: a
    trial where attention lapsed); given it, each tone of each pitch is,
    independently, counted right, missed, counted twice, or (two-tone task)
    counted as the other pitch.
    """
    t = params.tones
    p_err = tone_error_probability(display=display, task=task, subject=subject, params=params,
                                   factor=trial_factor(t.trial_cv, rng))
    pitches = ("high", "low") if task == "two_tone" else ("high",)
    if task == "two_tone":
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
                       rng: np.random.Generator) -> PostVideoAnswers:
    """The post-video answers following from what happened in the trial.

    ``position`` is the study position 1-8 (1 for training). Missed targets
    are each noticed with ``awareness`` (plus Poisson phantoms); the
    confidences are rounded latent values as described in ``[confidence]``.
    """
    c = params.confidence
    rm = params.reported_misses
    noticed = int(rng.binomial(plan.n_missed, rm.awareness)) if plan.n_missed else 0
    missed_reported = noticed + int(rng.poisson(rm.phantom_per_video))
    unnoticed = plan.n_missed - noticed
    trend = c.position_slope * (position - 1)
    marked = (c.marked_base + c.marked_per_reported_miss * missed_reported + c.marked_per_unnoticed_miss * unnoticed
              + trend + subject.confidence_bias + c.marked_noise_sd * rng.standard_normal())
    tone = (c.tone_base(display, task) + c.tone_per_error * tones.errors + trend + subject.confidence_bias
            + c.tone_noise_sd * rng.standard_normal())
    return PostVideoAnswers(
        missed_reported=missed_reported,
        marked_all_confidence=_rating(marked),
        high_tones_reported=int(tones.reported.get("high", 0)),
        low_tones_reported=int(tones.reported["low"]) if task == "two_tone" else None,
        tone_confidence=_rating(tone),
    )


# --------------------------------------------------------------------------- questionnaires

def _draw_option(options: Sequence[str], weights: Sequence[float] | None, rng: np.random.Generator) -> int:
    if weights is None:
        return int(rng.integers(len(options)))
    return int(rng.choice(len(options), p=np.asarray(weights, float) / float(np.sum(weights))))


def answer_item(item: FormItem, *, seed: int, run: int, params: ParticipantParams) -> FormAnswer:
    """The participant's answer to one questionnaire item.

    Consent: the option containing "agree" (else the first). Items of
    ``[questionnaire.pre_training]`` / ``[questionnaire.followup]``: drawn with
    those proportions (which must have one value per option on screen);
    follow-up item 4 copies item 2 with ``followup_4_follows_2``. Other items
    with options: uniform. Free-text items: one of ``comments``. The free text
    of a "Yes, explain" choice: one of ``explain_texts``.
    """
    q = params.questionnaire
    rng = rng_for(seed, run, STREAM_FORM, item.form, item.item)
    if item.free_text or not item.options:
        return FormAnswer(answer="", text=str(q.comments[int(rng.integers(len(q.comments)))]))
    if item.form == "consent":
        agree = [o for o in item.options if "agree" in o.lower()]
        return FormAnswer(answer=agree[0] if agree else item.options[0])
    weights = q.proportions(item.form, item.item)
    if weights is not None and len(weights) != len(item.options):
        raise InputError(f"participant parameters: questionnaire.{item.form}.{item.item} has {len(weights)} "
                         f"proportions but the form shows {len(item.options)} options "
                         f"({', '.join(item.options)}); give one proportion per option")
    choice = _draw_option(item.options, weights, rng)
    if item.form == "followup" and str(item.item) == "4":
        if rng.random() < q.followup_4_follows_2:
            item2 = q.proportions("followup", "2")
            if item2 is not None and len(item2) == len(item.options):
                choice = _draw_option(item.options, item2, rng_for(seed, run, STREAM_FORM, "followup", "2"))
    answer = item.options[choice]
    text = ""
    if item.text_option is not None and answer == item.text_option:
        text = str(q.explain_texts[int(rng.integers(len(q.explain_texts)))])
    return FormAnswer(answer=answer, text=text)


# --------------------------------------------------------------------------- the agent

def _trial_keys(trial: TrialContext) -> tuple:
    return (PHASE_CODES.get(trial.phase, 0), trial.training_pass or 0, trial.trial, trial.video_id)


class ModelAgent:
    """The simulated participant as an :class:`study.agent_api.Agent` for the session runner.

    Parameters
    ----------
    params : ParticipantParams, optional
        Default: :func:`load_params` ``()``.
    run : int or None
        The run number (the participant). None counts as 0 (for callers that
        only pass ``seed``); ``wisar simulate`` passes the run number.
    seed : int
        Seed of the participant model; the agent's every decision is a
        function of ``(seed, run)`` and the trial or item it concerns.

    The runner calls :meth:`plan_video` before a video and :meth:`post_video`
    after it; the plan of the trial is kept (and recomputed if the session was
    resumed between the two) so the answers follow from what happened.
    """

    name = "model"

    def __init__(self, params: ParticipantParams | None = None, *, run: int | None = None, seed: int = 0) -> None:
        self.params = load_params() if params is None else params
        self.run = 0 if run is None else int(run)
        self.seed = int(seed)
        self.subject = draw_subject(self.params, seed=self.seed, run=self.run)
        self._plans: dict[tuple, TrialPlan] = {}

    def answer_form(self, item: FormItem) -> FormAnswer:
        return answer_item(item, seed=self.seed, run=self.run, params=self.params)

    def _plan(self, trial: TrialContext) -> TrialPlan:
        key = _trial_keys(trial)
        if key not in self._plans:
            table = target_table(trial.targets, fps=trial.fps)
            rng = rng_for(self.seed, self.run, STREAM_TRIAL, *key)
            self._plans[key] = plan_trial(table, display=trial.display, task=trial.task,
                                          duration_s=trial.frames / trial.fps, subject=self.subject,
                                          params=self.params, rng=rng)
        return self._plans[key]

    def plan_video(self, trial: TrialContext) -> Sequence[KeyPress]:
        return list(self._plan(trial).presses)

    def post_video(self, trial: TrialContext, tones_presented: dict[str, int]) -> PostVideoAnswers:
        plan = self._plan(trial)
        key = _trial_keys(trial)
        tones = tone_reports(tones_presented, display=trial.display, task=trial.task, subject=self.subject,
                             params=self.params, rng=rng_for(self.seed, self.run, STREAM_TONES, *key))
        position = trial.trial if trial.phase == "study" else 1
        return post_video_answers(plan, tones, display=trial.display, task=trial.task, position=position,
                                  subject=self.subject, params=self.params,
                                  rng=rng_for(self.seed, self.run, STREAM_POST, *key))

    def repeat_training(self, passes_done: int) -> bool:
        return passes_done < self.subject.training_passes


def make_model_agent(*, run: int, seed: int = 0, params_path: str | Path | None = None) -> ModelAgent:
    """A :class:`ModelAgent` with the parameters of ``params_path`` (default: the shipped defaults)."""
    return ModelAgent(load_params(params_path), run=run, seed=seed)


# --------------------------------------------------------------------------- fast path (no pixels)

@dataclass(frozen=True)
class VideoProfile:
    """What the fast path needs of a study video: its number, length, fps and targets CSV rows."""

    video_id: str
    number: int
    duration_s: float
    fps: float
    targets: pd.DataFrame


def simulate_trials(params: ParticipantParams, *, runs: Sequence[int], seed: int,
                    videos: Sequence[VideoProfile],
                    schedule: Callable[[int], Sequence[Mapping[str, Any]]]) -> pd.DataFrame:
    """Simulated study trials drawn straight from the model, without the runner or any pixels.

    This is the fast path of ``wisar power``: the same functions
    :class:`ModelAgent` uses (:func:`draw_subject`, :func:`plan_trial`,
    :func:`tone_reports`, :func:`post_video_answers`) with the same seeds, but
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
            plan = plan_trial(tables[vid.video_id], display=display, task=task, duration_s=vid.duration_s,
                              subject=subject, params=params, rng=rng_for(seed, run, STREAM_TRIAL, *key))
            presented = {"high": 0, "low": 0}
            for tone in trial["tones"]:
                if float(tone["onset_s"]) < vid.duration_s:
                    presented[tone["pitch"]] += 1
            if task == "one_tone":
                presented.pop("low")
            tones = tone_reports(presented, display=display, task=task, subject=subject, params=params,
                                 rng=rng_for(seed, run, STREAM_TONES, *key))
            answers = post_video_answers(plan, tones, display=display, task=task, position=int(trial["position"]),
                                         subject=subject, params=params, rng=rng_for(seed, run, STREAM_POST, *key))
            rows.append({
                "run": run, "video": vid.video_id, "number": vid.number, "position": int(trial["position"]),
                "display": display, "task": task, "targets": len(plan.targets), "hits": plan.n_detected,
                "misses": plan.n_missed, "false_positives": len(plan.false_alarm_s),
                "tones_presented": sum(presented.values()), "miscounted_tones": tones.miscounted,
                "missed_reported": answers.missed_reported,
                "marked_all_confidence": answers.marked_all_confidence,
                "tone_confidence": answers.tone_confidence,
            })
    return pd.DataFrame(rows)


#: A stand-in for the thesis' eight study videos (3.4, 3.5), for the fast path
#: when no stimulus set is given: per video number, targets as ``(kind,
#: variant, detectable_in, enter fraction of the video, view_s)``. 15 targets,
#: 8 people and 7 red circles; video 4 holds the person in view for 2/3 s
#: (Fig. 3.3), video 5 the cold person with a red circle appearing in the same
#: frames (Fig. 3.4).
THESIS_LIKE_LAYOUT: dict[int, tuple[tuple[str, str, str, float, float], ...]] = {
    1: (("person", "blanket", "ir", 0.3, 3.5), ("circle", "warm", "both", 0.7, 3.0)),
    2: (("person", "warm_clothes", "both", 0.4, 4.0), ("circle", "cold", "visible", 0.6, 3.0)),
    3: (("person", "cold_clothes", "visible", 0.2, 3.5), ("circle", "warm", "both", 0.5, 2.5)),
    4: (("person", "warm_clothes", "both", 0.5, 2.0 / 3.0), ("circle", "cold", "visible", 0.25, 3.0)),
    5: (("person", "cold_clothes", "visible", 0.4, 6.0), ("circle", "cold", "visible", 0.45, 1.5)),
    6: (("person", "blanket", "ir", 0.6, 3.0),),
    7: (("person", "warm_clothes", "both", 0.3, 4.0), ("circle", "warm", "both", 0.7, 3.0)),
    8: (("person", "blanket", "ir", 0.5, 3.5),),
}


def thesis_like_videos(*, duration_s: float = 60.0, fps: float = 30.0, size_px: float = 16.0) -> list[VideoProfile]:
    """:data:`THESIS_LIKE_LAYOUT` as :class:`VideoProfile` s (targets CSV rows at a fixed box size).

    Parameters
    ----------
    duration_s : float
        Length of every video; the targets enter at the layout's fraction of it.
    fps : float
    size_px : float
        Side of every target's box in visible pixels.
    """
    videos = []
    side = int(round(size_px))
    n_frames = int(round(duration_s * fps))
    for number, layout in THESIS_LIKE_LAYOUT.items():
        rows = []
        for k, (kind, variant, where, enter_frac, view_s) in enumerate(layout):
            first = int(round(enter_frac * n_frames))
            count = max(1, int(round(view_s * fps)))
            for frame in range(first, min(first + count, n_frames)):
                rows.append((f"v{number}_{kind}{k}", kind, variant, where, frame, 300, 200, side, side))
        videos.append(VideoProfile(video_id=f"v{number}", number=number, duration_s=duration_s, fps=fps,
                                   targets=pd.DataFrame(rows, columns=["target_id", "kind", "variant",
                                                                       "detectable_in", "frame", "x", "y",
                                                                       "w", "h"])))
    return videos


@dataclass(frozen=True)
class _ProfileVideo:
    id: str
    number: int | None
    duration_s: float


class ProfileSet:
    """Just enough of a :class:`stimuli.stimulus_set.StimulusSet` for ``study.schedule.make_schedule``.

    The fast path uses it to make real schedules (Table 3.1, the video order,
    the tones) for :class:`VideoProfile` s that have no files.
    """

    def __init__(self, videos: Sequence[VideoProfile], *, name: str = "profile") -> None:
        self.name = name
        self.manifest_path = Path(f"<{name}: no files>")
        self.study_videos = tuple(sorted((_ProfileVideo(v.video_id, v.number, v.duration_s) for v in videos),
                                         key=lambda v: v.number))
        self.training_videos = (_ProfileVideo("t1", None, max(v.duration_s for v in videos)),)

    def manifest_sha256(self) -> str:
        return "0" * 64  # there is no manifest file; the schedule's set hash is not used by the fast path


def schedule_trials(stimulus_set, *, tone_config=None) -> Callable[[int], list[dict]]:
    """``schedule(run)`` for :func:`simulate_trials`: the study trials of ``study.schedule.make_schedule``."""
    from wisar_common.formats.schedule import ToneConfig
    from study.schedule import make_schedule

    config = ToneConfig() if tone_config is None else tone_config

    def schedule(run: int) -> list[dict]:
        return make_schedule(run, stimulus_set, tone_config=config)["trials"]

    return schedule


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
    side_by_side, two_tone : ndarray of bool, shape (n_trials,)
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
    side_by_side: np.ndarray
    two_tone: np.ndarray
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
                 schedule: Callable[[int], Sequence[Mapping[str, Any]]]) -> StudyDesign:
    """Flatten the schedules of ``runs`` into a :class:`StudyDesign` (arguments as :func:`simulate_trials`)."""
    by_id = {v.video_id: v for v in videos}
    tables = {v.video_id: target_table(v.targets, fps=v.fps) for v in videos}
    cache: dict[tuple, tuple] = {}
    rows, run_idx, sbs, two, pos, ntar, nh, nl, dur = [], [], [], [], [], [], [], [], []
    p_trial, p_logit, p_time, p_dis, p_ok = [], [], [], [], []
    for i, run in enumerate(runs):
        for trial in schedule(int(run)):
            vid = by_id[trial["video_id"]]
            display, task = trial["display"], trial["task"]
            t = len(rows)
            rows.append((int(run), vid.video_id, vid.number, int(trial["position"]), display, task))
            run_idx.append(i)
            sbs.append(display == "side_by_side")
            two.append(task == "two_tone")
            pos.append(int(trial["position"]))
            dur.append(vid.duration_s)
            high = sum(1 for tone in trial["tones"] if tone["pitch"] == "high" and float(tone["onset_s"]) < vid.duration_s)
            low = sum(1 for tone in trial["tones"] if tone["pitch"] == "low" and float(tone["onset_s"]) < vid.duration_s)
            nh.append(high)
            nl.append(low if task == "two_tone" else 0)
            key = (vid.video_id, display, task)
            if key not in cache:
                table = tables[vid.video_id]
                logit, pt, pd_ = detection_terms(table, display=display, task=task, params=params)
                enter = table["enter_s"].to_numpy(float)
                limit = (np.minimum(table["leave_s"].to_numpy(float) + params.reaction.late_limit_s,
                                    vid.duration_s - 0.05) - enter)
                cache[key] = (logit, pt, pd_, limit > 0.02)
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
        trials=pd.DataFrame(rows, columns=["run", "video", "number", "position", "display", "task"]),
        trial_run=np.asarray(run_idx, int), side_by_side=np.asarray(sbs, bool), two_tone=np.asarray(two, bool),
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

    The same model as :func:`simulate_trials` and the :class:`ModelAgent`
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
    p = (_logistic(design.pair_logit + skill[tr[design.pair_trial]]) * design.pair_p_time
         * (1.0 - design.pair_p_distract))
    detected = (rng.random(len(p)) < p) & design.pair_pressable
    hits = np.bincount(design.pair_trial[detected], minlength=n_trials)
    misses = design.n_targets - hits
    # false alarms: Poisson given the subject's factor and a per-trial gamma factor
    fa = prm.false_alarms
    rate = np.where(design.side_by_side, fa.per_min_side_by_side, fa.per_min_combined)
    rate = rate * np.where(design.two_tone, fa.two_tone_factor, 1.0)
    lam = rate * fa_factor[tr] * design.duration_s / 60.0 * _gamma_factors(fa.trial_cv, n_trials, rng)
    false_positives = rng.poisson(lam)
    # tones (tone_error_probability and tone_reports, per trial)
    t = prm.tones
    p_err = np.where(design.two_tone, t.error_prob_two_tone, t.error_prob_one_tone)
    p_err = p_err * np.where(design.side_by_side, t.side_by_side_factor, 1.0)
    p_err = np.minimum(p_err * tone_factor[tr] * _gamma_factors(t.trial_cv, n_trials, rng), t.max_prob)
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
    tone_base = np.where(design.side_by_side,
                         np.where(design.two_tone, c.tone_base_side_by_side_two_tone, c.tone_base_side_by_side_one_tone),
                         np.where(design.two_tone, c.tone_base_combined_two_tone, c.tone_base_combined_one_tone))
    tone_conf = tone_base + c.tone_per_error * errors + trend + bias[tr] + c.tone_noise_sd * noise[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        rate_det = np.where(design.n_targets > 0, hits / np.maximum(design.n_targets, 1), np.nan)
    return {
        "false_positives": false_positives.astype(float), "miscounted_tones": miscounted.astype(float),
        "hits": hits.astype(float), "misses": misses.astype(float), "detection_rate": rate_det,
        "missed_reported": missed_reported.astype(float),
        "marked_all_confidence": np.clip(np.rint(marked), 0, 4),
        "tone_confidence": np.clip(np.rint(tone_conf), 0, 4),
    }
