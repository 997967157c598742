"""The parameters of the simulated participant: the dataclasses, the parameter-file validator and
:func:`load_params`.

The shipped defaults, one comment per key, are ``participant_params.toml`` beside this module
(``wisar simulate --params FILE`` takes a file with any subset of its keys). Every field of
:class:`ParticipantParams` is a key of that file (tests/test_participant.py checks it); the few
numbers of the model that are not parameters are listed, with the reason, at the end of the file.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wisar_common.errors import InputError

#: The documented default parameters (shipped with the package).
DEFAULT_PARAMS_PATH = Path(__file__).with_name("participant_params.toml")


@dataclass(frozen=True)
class SubjectParams:
    """Spread of the per-participant random effects (section ``[subject]``)."""

    detection_logit_sd: float
    false_alarm_log_sd: float
    tone_error_log_sd: float
    reaction_log_sd: float
    confidence_sd: float
    circle_key_x_prob: float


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
    min_press_window_s: float


@dataclass(frozen=True)
class FalseAlarmParams:
    """False alarms (section ``[false_alarms]``)."""

    per_min_side_by_side: float
    per_min_combined: float
    two_tone_factor: float
    trial_cv: float
    person_share: float
    clear_s: float
    edge_s: float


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
class DisplayLevelParams:
    """What one display level does to the simulated participant (per level, see :meth:`ParticipantParams.display_level`).

    Attributes
    ----------
    detection_visible, detection_ir, detection_both : float
        Notice log-odds shift of a target detectable in the visible video, the IR video, or both.
    reaction_factor : float
        Multiplies the median reaction time.
    false_alarms_per_min : float
        False-alarm rate before the task's and the subject's factors.
    tone_error_factor : float
        Multiplies the probability of mis-handling a tone.
    tone_confidence_base : tuple of (task, float)
        Base of the tone-count confidence per task level.
    """

    detection_visible: float
    detection_ir: float
    detection_both: float
    reaction_factor: float
    false_alarms_per_min: float
    tone_error_factor: float
    tone_confidence_base: tuple[tuple[str, float], ...]

    def shift(self, where: str) -> float:
        return float(getattr(self, f"detection_{where}"))

    def tone_base(self, task: str, *, display: str = "") -> float:
        base = dict(self.tone_confidence_base)
        if task not in base:
            raise InputError(f"participant parameters: display level {display!r} has no tone_confidence_base for "
                             f"task {task!r}; add it to [levels.display.{display}] (docs/simulation.md)")
        return float(base[task])


@dataclass(frozen=True)
class TaskLevelParams:
    """What one secondary-task level does to the simulated participant.

    Attributes
    ----------
    detection_logit : float
        Notice log-odds shift (attention the task takes).
    reaction_factor : float
        Multiplies the median reaction time.
    false_alarm_factor : float
        Multiplies the false-alarm rate.
    tone_error_prob : float
        Probability of mis-handling one tone, before the display's and the subject's factors.
    """

    detection_logit: float
    reaction_factor: float
    false_alarm_factor: float
    tone_error_prob: float


@dataclass(frozen=True)
class FactorLevelParams:
    """What one level of an extra factor (a protocol's ``[[factors]]``) does to the simulated participant.

    A table ``[levels.<factor>.<level>]`` of the ``--params`` file; the effects of a trial's levels
    combine with the display's and the task's (shifts add, factors multiply).

    Attributes
    ----------
    detection_logit : float
        Notice log-odds shift of every target (0: none).
    reaction_factor : float
        Multiplies the median reaction time (1: none).
    false_alarm_factor : float
        Multiplies the false-alarm rate (1: none).
    tone_error_factor : float
        Multiplies the probability of mis-handling a tone (1: none).
    """

    detection_logit: float
    reaction_factor: float
    false_alarm_factor: float
    tone_error_factor: float


@dataclass(frozen=True)
class KindParams:
    """What one target kind does to the simulated participant (``[levels.kind.<kind>]``, :meth:`ParticipantParams.kind_level`).

    Attributes
    ----------
    detection_logit : float
        Notice log-odds shift of a target of this kind (0 for the thesis' person and red circle).
    reaction_factor : float
        Multiplies the median reaction time to a target of this kind (1 for the thesis' kinds).
    false_alarm_share : float
        Weight of this kind among the false-alarm presses: a false alarm is of kind k with probability
        share_k / (sum of the shares of person, circle and the protocol's other kinds); the thesis' person
        has ``false_alarms.person_share``, its circle ``1 - person_share``.
    """

    detection_logit: float
    reaction_factor: float
    false_alarm_share: float


#: The keys of ``[levels.display.<key>]``, ``[levels.task.<key>]`` (levels beyond the thesis') and
#: ``[levels.kind.<kind>]`` (target kinds beyond the thesis' person and circle); any other
#: ``[levels.<factor>.<key>]`` is a level of an extra factor (:class:`FactorLevelParams`).
_LEVEL_FIELDS = {"display": DisplayLevelParams, "task": TaskLevelParams, "kind": KindParams}


@dataclass(frozen=True)
class ParticipantParams:
    """All parameters of the simulated participant (``participant_params.toml``).

    Make one with :func:`load_params`; change one value with
    ``dataclasses.replace(p, tones=dataclasses.replace(p.tones, side_by_side_factor=1.0))``.

    The thesis' levels (displays ``side_by_side``, ``combined``; tasks ``two_tone``, ``one_tone``)
    take their parameters from the sections' named keys; any other level of a protocol needs its
    own ``[levels.display.<key>]`` or ``[levels.task.<key>]`` table (``levels``), and a level with
    neither is refused by name (:meth:`display_level`, :meth:`task_level`, :func:`check_levels`).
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
    levels: tuple[tuple[str, str, Any], ...] = ()

    def _own_level(self, kind: str, key: str):
        for k, name, value in self.levels:
            if k == kind and name == key:
                return value
        return None

    def display_level(self, key: str) -> DisplayLevelParams:
        """The parameters of display level ``key``; :class:`InputError` naming a level without any."""
        own = self._own_level("display", key)
        if own is not None:
            return own
        d, r, fa, t, c = self.detection, self.reaction, self.false_alarms, self.tones, self.confidence
        if key == "combined":
            # the thesis' reference display: factors of 1 (no change), its own rate and confidences
            return DisplayLevelParams(d.combined_visible, d.combined_ir, d.combined_both, 1.0, fa.per_min_combined,
                                      1.0, (("two_tone", c.tone_base_combined_two_tone),
                                            ("one_tone", c.tone_base_combined_one_tone)))
        if key == "side_by_side":
            return DisplayLevelParams(d.side_by_side_visible, d.side_by_side_ir, d.side_by_side_both,
                                      r.side_by_side_factor, fa.per_min_side_by_side, t.side_by_side_factor,
                                      (("two_tone", c.tone_base_side_by_side_two_tone),
                                       ("one_tone", c.tone_base_side_by_side_one_tone)))
        raise InputError(f"participant parameters: no parameters for display level {key!r}; add a "
                         f"[levels.display.{key}] table with {', '.join(f.name for f in dataclasses.fields(DisplayLevelParams))} "
                         "to the --params file (docs/simulation.md)")

    def factor_level(self, factor: str, key: str) -> FactorLevelParams:
        """The parameters of level ``key`` of the extra factor ``factor``; :class:`InputError` naming a level
        without any (extra factors have no defaults)."""
        own = self._own_level(factor, key)
        if own is None:
            raise InputError(f"participant parameters: no parameters for level {key!r} of factor {factor!r}; add a "
                             f"[levels.{factor}.{key}] table with "
                             f"{', '.join(f.name for f in dataclasses.fields(FactorLevelParams))} to the --params file "
                             "(docs/simulation.md)")
        return own

    def factor_effect(self, levels) -> FactorLevelParams:
        """The combined effect of a trial's extra-factor ``levels`` (``(factor, level)`` pairs): the
        detection shifts summed, the factors multiplied, in the given order."""
        shift, reaction, fa, tone = 0.0, 1.0, 1.0, 1.0
        for factor, key in levels:
            lv = self.factor_level(factor, key)
            shift += lv.detection_logit
            reaction *= lv.reaction_factor
            fa *= lv.false_alarm_factor
            tone *= lv.tone_error_factor
        return FactorLevelParams(shift, reaction, fa, tone)

    def task_level(self, key: str) -> TaskLevelParams:
        """The parameters of task level ``key``; :class:`InputError` naming a level without any."""
        own = self._own_level("task", key)
        if own is not None:
            return own
        d, r, fa, t = self.detection, self.reaction, self.false_alarms, self.tones
        if key == "two_tone":
            return TaskLevelParams(d.two_tone_logit, r.two_tone_factor, fa.two_tone_factor, t.error_prob_two_tone)
        if key == "one_tone":
            # the thesis' reference task: no shift, factors of 1
            return TaskLevelParams(0.0, 1.0, 1.0, t.error_prob_one_tone)
        raise InputError(f"participant parameters: no parameters for task level {key!r}; add a "
                         f"[levels.task.{key}] table with {', '.join(f.name for f in dataclasses.fields(TaskLevelParams))} "
                         "to the --params file (docs/simulation.md)")

    def kind_level(self, kind: str) -> KindParams:
        """The parameters of target kind ``kind``; :class:`InputError` naming a kind without any."""
        own = self._own_level("kind", kind)
        if own is not None:
            return own
        share = self.false_alarms.person_share
        if kind == "person":
            return KindParams(0.0, 1.0, share)
        if kind == "circle":
            return KindParams(0.0, 1.0, 1.0 - share)
        raise InputError(f"participant parameters: no parameters for target kind {kind!r}; add a "
                         f"[levels.kind.{kind}] table with {', '.join(f.name for f in dataclasses.fields(KindParams))} "
                         "to the --params file (docs/simulation.md)")


def check_levels(params: ParticipantParams, protocol) -> None:
    """Refuse a protocol with a display or task level, or a target kind, the parameters have nothing for
    (naming it)."""
    for kind in protocol.targets.kind_names:
        params.kind_level(kind)
    for task in protocol.task_keys:
        params.task_level(task)
    for display in protocol.display_keys:
        level = params.display_level(display)
        for task in protocol.task_keys:
            level.tone_base(task, display=display)
    for factor in getattr(protocol, "factors", ()):
        for lv in factor.levels:
            params.factor_level(factor.key, lv.key)


def _levels(data: Any, path: Path) -> tuple[tuple[str, str, Any], ...]:
    """``[levels.display.<key>]`` / ``[levels.task.<key>]`` of a parameter file."""
    if not isinstance(data, dict):
        raise InputError(f"{path}: 'levels' must be a table [levels.display.<key>] / [levels.task.<key>], got {data!r}")
    out = []
    for kind, tables in data.items():
        if not isinstance(tables, dict) or not all(isinstance(v, dict) for v in tables.values()):
            raise InputError(f"{path}: [levels.{kind}] must hold level tables: expected [levels.display.<key>], "
                             "[levels.task.<key>], [levels.kind.<kind>] or [levels.<factor>.<level>] (a "
                             "protocol's extra factor)")
        cls = _LEVEL_FIELDS.get(kind, FactorLevelParams)
        names = [f.name for f in dataclasses.fields(cls)]
        for key, values in tables.items():
            where = f"levels.{kind}.{key}"
            if not isinstance(values, dict):
                raise InputError(f"{path}: '{where}' must be a table, got {values!r}")
            extra = sorted(set(values) - set(names))
            missing = [n for n in names if n not in values]
            if extra or missing:
                raise InputError(f"{path}: '{where}' " + (f"has unknown key '{extra[0]}'" if extra else
                                                         f"lacks '{missing[0]}'") + f"; expected {', '.join(names)}")
            kwargs = {}
            for n in names:
                v = values[n]
                if n == "tone_confidence_base":
                    if not isinstance(v, dict) or not v:
                        raise InputError(f"{path}: '{where}.{n}' must be a table task = base, got {v!r}")
                    kwargs[n] = tuple((str(t), _coerce(where, f"{n}.{t}", float, b, path)) for t, b in sorted(v.items()))
                else:
                    kwargs[n] = _coerce(where, n, float, v, path)
                    if n == "tone_error_prob" and not 0.0 <= kwargs[n] <= 1.0:
                        raise InputError(f"{path}: '{where}.{n}' is a probability and must be in 0-1, got {kwargs[n]}")
                    if n.endswith("factor") and not kwargs[n] > 0 or \
                            n in ("false_alarms_per_min", "false_alarm_share") and kwargs[n] < 0:
                        raise InputError(f"{path}: '{where}.{n}' must be {'> 0' if n.endswith('factor') else '>= 0'}, "
                                         f"got {kwargs[n]}")
            out.append((kind, str(key), cls(**kwargs)))
    return tuple(out)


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
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a parameter file; give a TOML file like {DEFAULT_PARAMS_PATH}")
    if not path.is_file():
        raise InputError(f"{path}: parameter file not found; expected a TOML file like "
                         f"{DEFAULT_PARAMS_PATH} (copy it and edit it)")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc}); fix the line it names") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start}); TOML files are UTF-8: save it as UTF-8") from None
    except RecursionError:
        raise InputError(f"{path}: nested too deeply to be a parameter file; is this the right file?") from None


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
        if not isinstance(value, list) or not all(isinstance(v, str) and v.isidentifier() for v in value):
            raise InputError(f"{where} must be a list of target kinds (\"person\", \"circle\" or a kind of the "
                             f"protocol's [[targets]]), got {value!r}")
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
                  "error_prob_one_tone", "error_prob_two_tone", "circle_key_x_prob"}
_POSITIVE = {"distractor_max_view_s", "reference_size_px", "half_view_s", "median_s", "side_by_side_factor", "two_tone_factor",
             "max_passes", "view_slope_per_log"}
_NON_NEGATIVE = {"detection_logit_sd", "false_alarm_log_sd", "tone_error_log_sd", "reaction_log_sd",
                 "confidence_sd", "log_sd", "late_limit_s", "per_min_side_by_side", "per_min_combined",
                 "clear_s", "trial_cv", "marked_noise_sd", "tone_noise_sd", "phantom_per_video",
                 "min_press_window_s", "edge_s"}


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
    levels: tuple = ()
    if path is not None:
        source = Path(path)
        user = _read_toml(source)
        levels = _levels(user.pop("levels", {}), source)
        data = _merge_checked(defaults, user, source)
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
    params = ParticipantParams(**sections, levels=levels)
    t = params.tones
    if abs(t.miss_share + t.double_share + t.confusion_share - 1.0) > 1e-6:
        raise InputError(f"{source}: tones.miss_share + double_share + confusion_share must sum to 1, got "
                         f"{t.miss_share + t.double_share + t.confusion_share:.6g}")
    return params
