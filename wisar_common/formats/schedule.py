"""``schedule.json``: what one run shows, in which order, with which tones (format ``wisar-schedule/1``).

This module is the one owner of the format: its version, the display, task
and pitch codes, the fields of a schedule, the tone task's parameters
(``tone_config``, :class:`ToneConfig`), writing, reading and validation.
How a run's schedule is *made* (Table 3.1 counterbalancing, the random order
and tone times) is ``study.schedule``; the runner writes the file before the
first screen, ``wisar schedule`` prints the same content, a resume and the
analysis read it.

Fields (``docs/formats.md`` has an example)::

    {
      "format": "wisar-schedule/1",
      "run": int >= 0, "seed": int >= 0, "table_row": run % 4,
      "set": {"name": str, "manifest_sha256": hex},
      "tone_config": {ToneConfig fields},
      "training": [{"index", "video_id", "display", "task", "tones"}, ...],   (training pass 1)
      "trials": [{"position", "video_id", "number", "code", "display", "task", "tones"}, ...]   (8)
    }

Each tone is ``{"onset_s": seconds from the video's first frame, "pitch":
"high" | "low"}``.

The tone task's requirement of a video (:func:`tone_limits`,
:func:`tone_task_problem`) lives here, beside :class:`ToneConfig`, because it
is what the recorded ``tone_config`` means for a video of a given length:
``wisar check`` (stage 1) applies it to a stimulus set without importing the
lab package, and ``study.schedule`` draws the tones within it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Mapping

from wisar_common.errors import InputError
from wisar_common.inputs import read_versioned_json
from wisar_common.outputs import write_json_atomic

SCHEDULE_FORMAT = "wisar-schedule/1"

#: Display methods (Table 3.1 'S' and 'C').
DISPLAYS = ("side_by_side", "combined")
#: Secondary tasks (Table 3.1 'H' = two tones, 'L' = one tone).
TASKS = ("two_tone", "one_tone")
DISPLAY_CODES = {"S": "side_by_side", "C": "combined"}
TASK_CODES = {"H": "two_tone", "L": "one_tone"}
#: Tone pitches; the one-tone task plays only "high".
PITCHES = ("high", "low")

#: The fields of a schedule, in the order they are written.
SCHEDULE_KEYS = ("format", "run", "seed", "table_row", "set", "tone_config", "training", "trials")
#: The fields of ``set``: the stimulus set the schedule was made for.
SET_KEYS = ("name", "manifest_sha256")
#: The fields of each study trial (``trials``), in viewing order ``position`` 1-8.
TRIAL_KEYS = ("position", "video_id", "number", "code", "display", "task", "tones")
#: The fields of each training trial (``training``, pass 1).
TRAINING_KEYS = ("index", "video_id", "display", "task", "tones")
#: The fields of each tone.
TONE_KEYS = ("onset_s", "pitch")


@dataclass(frozen=True)
class ToneConfig:
    """The tone task's parameters, recorded in ``schedule.json`` as ``tone_config``.

    The thesis gives none of these numbers ("The number of tones, frequency of
    occurrence, and order of the tones were all random"); the defaults suit
    videos of about a minute. Times are seconds on the video's timeline.

    Attributes
    ----------
    count_min, count_max : int
        Range (inclusive) of the number of tones per trial; ``count_min >= 2``
        so that the two-tone task can play both pitches. Default 4..9.
    min_gap_s : float
        Minimum time between consecutive onsets, default 2.0 s. Must exceed
        ``2 * tone_duration_s``.
    margin_start_s : float
        No onset in the first ``margin_start_s`` seconds of the video (3.0 s).
    margin_end_s : float
        Every tone ends at least ``margin_end_s`` before the video ends (3.0 s).
    max_margin_fraction : float
        For short videos each margin is at most this fraction of the video's
        duration (0.15), so a 3-s test video still gets tones.
    high_hz, low_hz : float
        The two pitches, 1200 Hz and 400 Hz (a factor of three, "easily
        discernable as one is a high pitch and the other is a low pitch",
        Appendix A).
    tone_duration_s : float
        Length of each tone including its ramps (0.2 s).
    ramp_s : float
        Raised-cosine fade-in and fade-out length (0.01 s), against clicks.
    level : float
        Peak amplitude, full scale = 1.0 (0.3).
    """

    count_min: int = 4
    count_max: int = 9
    min_gap_s: float = 2.0
    margin_start_s: float = 3.0
    margin_end_s: float = 3.0
    max_margin_fraction: float = 0.15
    high_hz: float = 1200.0
    low_hz: float = 400.0
    tone_duration_s: float = 0.2
    ramp_s: float = 0.01
    level: float = 0.3

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> None:
            raise InputError(f"ToneConfig.{name}: expected {expected}, got {getattr(self, name)!r}")

        for name in ("count_min", "count_max"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool):
                bad(name, "an integer")
        if self.count_min < 2:
            bad("count_min", "at least 2 (the two-tone task plays both pitches)")
        if self.count_max < self.count_min:
            bad("count_max", f"at least count_min = {self.count_min}")
        for name in ("min_gap_s", "high_hz", "low_hz", "tone_duration_s", "ramp_s", "level"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
                bad(name, "a positive number")
        for name in ("margin_start_s", "margin_end_s"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                bad(name, "a non-negative number of seconds")
        if not 0 <= self.max_margin_fraction < 0.5:
            bad("max_margin_fraction", "a fraction in [0, 0.5)")
        if self.level > 1:
            bad("level", "a peak amplitude in (0, 1] (1 = full scale)")
        if 2 * self.ramp_s > self.tone_duration_s:
            bad("ramp_s", f"at most half of tone_duration_s = {self.tone_duration_s}")
        if self.min_gap_s <= 2 * self.tone_duration_s:
            bad("min_gap_s", f"more than twice tone_duration_s = {self.tone_duration_s} "
                "(a tone-length silence between tones)")
        if abs(self.high_hz - self.low_hz) < 0.25 * min(self.high_hz, self.low_hz):
            bad("low_hz", f"a pitch clearly different from high_hz = {self.high_hz} (at least 25 % apart)")

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict (``schedule.json`` ``tone_config``)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ToneConfig":
        """Rebuild from ``schedule.json``'s ``tone_config``, refusing unknown fields."""
        if not isinstance(data, Mapping):
            raise InputError(f"tone_config: expected an object of ToneConfig fields, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"tone_config: unknown fields {unknown}; expected some of {sorted(known)}")
        return cls(**dict(data))


@dataclass(frozen=True)
class ToneLimits:
    """The tone constraints in force for one video (see :func:`tone_limits`).

    Attributes
    ----------
    first_onset_s : float
        Earliest allowed onset (the effective start margin), seconds.
    last_onset_s : float
        Latest allowed onset: duration - end margin - tone duration, seconds.
    min_gap_s : float
        Effective minimum onset-to-onset gap, seconds.
    count_min, count_max : int
        Range of the number of tones that fit.
    """

    first_onset_s: float
    last_onset_s: float
    min_gap_s: float
    count_min: int
    count_max: int


def tone_limits(duration_s: float, config: ToneConfig = ToneConfig(), *, video_id: str = "video") -> ToneLimits:
    """The margins, gap and count range that apply to a video of ``duration_s`` seconds.

    Each margin is ``min(configured margin, config.max_margin_fraction *
    duration_s)``; the gap is ``config.min_gap_s`` unless ``count_min`` tones
    would not fit, then the largest gap that fits them; ``count_max`` is
    lowered to what fits at that gap.

    Raises
    ------
    InputError
        If even ``count_min`` tones at a gap of twice the tone duration do
        not fit: the message names the video and the duration needed.
    """
    margin_start = min(config.margin_start_s, config.max_margin_fraction * duration_s)
    margin_end = min(config.margin_end_s, config.max_margin_fraction * duration_s)
    first = margin_start
    last = duration_s - margin_end - config.tone_duration_s
    window = last - first
    gap = config.min_gap_s
    if window < (config.count_min - 1) * gap:
        gap = window / (config.count_min - 1)
    floor_gap = 2 * config.tone_duration_s
    if gap < floor_gap:
        need = ((config.count_min - 1) * floor_gap + config.tone_duration_s) / (1 - 2 * config.max_margin_fraction)
        raise InputError(f"{video_id}: {duration_s:.2f} s is too short for the tone task "
                         f"({config.count_min} tones of {config.tone_duration_s} s at least "
                         f"{floor_gap:.2f} s apart need about {need:.2f} s); use a video of at least "
                         f"{need:.1f} s")
    # 1e-9: a window that is an exact multiple of the gap must not lose a tone to rounding.
    fit = int(math.floor(window / gap + 1e-9)) + 1
    return ToneLimits(first_onset_s=first, last_onset_s=last, min_gap_s=gap,
                      count_min=config.count_min, count_max=min(config.count_max, fit))


def tone_task_problem(video_id: str, duration_s: float, config: ToneConfig = ToneConfig()) -> str | None:
    """Why a video of ``duration_s`` seconds cannot carry the tone task (None when it can).

    The requirement :func:`tone_limits` applies when the schedule is made, as a check
    (``stimuli.check.check_set(video_checks=...)``: ``wisar check`` and ``wisar run``).
    """
    try:
        tone_limits(duration_s, config, video_id=video_id)
    except InputError as exc:
        return str(exc)
    return None


def write_schedule(path: str | Path, schedule: Mapping[str, Any]) -> None:
    """Write ``schedule.json`` atomically (write, fsync, rename)."""
    write_json_atomic(path, dict(schedule))


def load_schedule(path: str | Path) -> dict:
    """Read a ``schedule.json``, refusing another format version or a malformed one.

    Returns
    -------
    dict
        The schedule as written (fields :data:`SCHEDULE_KEYS`).

    Raises
    ------
    InputError
        Naming the file and the field that is wrong.
    """
    path = Path(path)
    data = read_versioned_json(path, SCHEDULE_FORMAT)
    validate_schedule(data, source=str(path))
    return data


def validate_schedule(data: Mapping[str, Any], *, source: str = "schedule") -> None:
    """Check a parsed schedule's fields; raise :class:`InputError` naming ``source`` and the first bad field.

    Checked: every field of :data:`SCHEDULE_KEYS` is present, ``tone_config``
    is a valid :class:`ToneConfig`, ``trials`` lists the 8 study trials, each
    study and training trial has its fields (:data:`TRIAL_KEYS`,
    :data:`TRAINING_KEYS`) with a known display and task, and each tone is
    ``{"onset_s": number, "pitch": one of PITCHES}``.
    """
    for key in SCHEDULE_KEYS[1:]:
        if key not in data:
            raise InputError(f"{source}: field '{key}' missing; expected a complete {SCHEDULE_FORMAT} schedule "
                             "(make it again with 'wisar schedule')")
    try:
        ToneConfig.from_dict(data["tone_config"])
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    trials = data["trials"]
    if not isinstance(trials, list) or len(trials) != 8:
        raise InputError(f"{source}: field 'trials' must list the 8 study trials, got "
                         f"{len(trials) if isinstance(trials, list) else type(trials).__name__}")
    for name, items, keys in (("trials", trials, TRIAL_KEYS), ("training", data["training"], TRAINING_KEYS)):
        if not isinstance(items, list):
            raise InputError(f"{source}: field '{name}' must be a list")
        for i, item in enumerate(items):
            missing = [k for k in keys if not isinstance(item, dict) or k not in item]
            if missing:
                raise InputError(f"{source}: {name}[{i}] lacks {missing}")
            if item["display"] not in DISPLAYS or item["task"] not in TASKS:
                raise InputError(f"{source}: {name}[{i}]: display/task must be one of {DISPLAYS} / {TASKS}, "
                                 f"got {item['display']!r} / {item['task']!r}")
            for j, tone in enumerate(item["tones"]):
                if not isinstance(tone, dict) or tone.get("pitch") not in PITCHES or \
                        not isinstance(tone.get("onset_s"), (int, float)):
                    raise InputError(f"{source}: {name}[{i}].tones[{j}]: expected "
                                     f"{{'onset_s': seconds, 'pitch': one of {PITCHES}}}, got {tone!r}")
