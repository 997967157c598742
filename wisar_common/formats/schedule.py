"""``schedule.json``: what one run shows, in which order, with which tones (format ``wisar-schedule/1``).

This module is the one owner of the format: its version, the fields of a
schedule, writing, reading and validation. The design a schedule follows (its
display and task levels, cell codes, number of study videos, the tone task's
parameters :class:`ToneConfig`) is the protocol's
(:mod:`wisar_common.formats.protocol`), whose text the schedule carries in
``protocol``; a schedule is validated against that copy. How a run's schedule
is *made* (counterbalancing, the random order and tone times) is
``study.schedule``; the runner writes the file before the first screen,
``wisar schedule`` prints the same content, a resume and the analysis read it.

Fields (``docs/formats.md`` has an example)::

    {
      "format": "wisar-schedule/1",
      "run": int >= 0, "seed": int >= 0, "table_row": run % (the protocol's block size; 4 in thesis2009),
      "set": {"name": str, "manifest_sha256": hex},
      "tone_config": {ToneConfig fields},
      "training": [{"index", "video_id", "display", "task", "tones"}, ...],   (training pass 1)
      "trials": [{"position", "video_id", "number", "code", "display", "task", "tones"}, ...],  (N study videos)
                (with the protocol's [[factors]], every training and study trial also has
                 "factors": {factor key: level key, ...})
      "protocol": {"name": str, "sha256": hex, "text": the protocol file's text}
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from wisar_common.errors import InputError
from wisar_common.formats.protocol import PITCHES, Protocol, ToneConfig, protocol_from_record
from wisar_common.inputs import read_versioned_json
from wisar_common.outputs import write_json_atomic

SCHEDULE_FORMAT = "wisar-schedule/1"

#: The fields of a schedule, in the order they are written. ``protocol`` (the design it was made
#: with: ``{"name", "sha256", "text"}``) is absent from schedules written before protocols existed,
#: which were made with the thesis' design (the preset ``thesis2009``).
SCHEDULE_KEYS = ("format", "run", "seed", "table_row", "set", "tone_config", "training", "trials", "protocol")
#: The fields of ``set``: the stimulus set the schedule was made for.
SET_KEYS = ("name", "manifest_sha256")
#: The fields of each study trial (``trials``), in viewing order ``position`` 1..N (N = the protocol's study videos).
TRIAL_KEYS = ("position", "video_id", "number", "code", "display", "task", "tones")
#: The fields of each training trial (``training``, pass 1).
TRAINING_KEYS = ("index", "video_id", "display", "task", "tones")
#: The field of each training and study trial of a protocol with extra factors (``[[factors]]``): factor key ->
#: level key. Absent from the trials of a protocol without them (the thesis).
FACTORS_KEY = "factors"
#: The fields of each tone.
TONE_KEYS = ("onset_s", "pitch")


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
                         f"{need:.1f} s, or ask for fewer or shorter tones ([tones] count_min and "
                         f"tone_duration_s of the study's protocol file: wisar protocol init, docs/protocols.md)")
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


def schedule_protocol(data: Mapping[str, Any], *, source: str = "schedule") -> Protocol:
    """The protocol a schedule was made with: its ``protocol`` copy, or the preset ``thesis2009`` for a
    schedule written before protocols existed (which carries none)."""
    return protocol_from_record(data.get("protocol"), source=source)


def validate_schedule(data: Mapping[str, Any], *, source: str = "schedule") -> None:
    """Check a parsed schedule's fields; raise :class:`InputError` naming ``source`` and the first bad field.

    Checked: every field of :data:`SCHEDULE_KEYS` is present (``protocol`` may be absent: an
    older schedule, made with the thesis' design), ``tone_config`` is a valid :class:`ToneConfig`,
    ``trials`` lists the protocol's study trials, each study and training trial has its fields
    (:data:`TRIAL_KEYS`, :data:`TRAINING_KEYS`) with a display and task of the protocol, and
    each tone is ``{"onset_s": number, "pitch": one of PITCHES}``.
    """
    for key in SCHEDULE_KEYS[1:]:
        if key not in data and key != "protocol":
            raise InputError(f"{source}: field '{key}' missing; expected a complete {SCHEDULE_FORMAT} schedule "
                             "(make it again with 'wisar schedule')")
    protocol = schedule_protocol(data, source=source)
    try:
        ToneConfig.from_dict(data["tone_config"])
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    trials = data["trials"]
    n = protocol.study_videos
    if not isinstance(trials, list) or len(trials) != n:
        raise InputError(f"{source}: field 'trials' must list the {n} study trials of protocol {protocol.name!r}, "
                         f"got {len(trials) if isinstance(trials, list) else type(trials).__name__}")
    displays, tasks = protocol.display_keys, protocol.task_keys
    for name, items, keys in (("trials", trials, TRIAL_KEYS), ("training", data["training"], TRAINING_KEYS)):
        if not isinstance(items, list):
            raise InputError(f"{source}: field '{name}' must be a list")
        for i, item in enumerate(items):
            missing = [k for k in keys if not isinstance(item, dict) or k not in item]
            if missing:
                raise InputError(f"{source}: {name}[{i}] lacks {missing}")
            if item["display"] not in displays or item["task"] not in tasks:
                raise InputError(f"{source}: {name}[{i}]: display/task must be one of {displays} / {tasks} "
                                 f"(protocol {protocol.name!r}), got {item['display']!r} / {item['task']!r}")
            _check_factors(item, protocol, f"{source}: {name}[{i}]")
            for j, tone in enumerate(item["tones"]):
                if not isinstance(tone, dict) or tone.get("pitch") not in PITCHES or \
                        not isinstance(tone.get("onset_s"), (int, float)):
                    raise InputError(f"{source}: {name}[{i}].tones[{j}]: expected "
                                     f"{{'onset_s': seconds, 'pitch': one of {PITCHES}}}, got {tone!r}")


def _check_factors(item: Mapping[str, Any], protocol: Protocol, where: str) -> None:
    """A trial's ``factors``: exactly the protocol's extra factors, each at one of its levels; and a study
    trial's ``code`` is the cell of its display, task and levels."""
    levels = item.get(FACTORS_KEY)
    if not protocol.factors:
        if levels is not None:
            raise InputError(f"{where}: has 'factors' {levels!r}, but protocol {protocol.name!r} has no [[factors]]")
        return
    if not isinstance(levels, dict):
        raise InputError(f"{where} lacks 'factors' (protocol {protocol.name!r} has the factors "
                         f"{list(protocol.factor_keys)}: expected {{factor: level, ...}}), got {levels!r}")
    try:
        protocol.factor_levels(levels)
    except InputError as exc:
        raise InputError(f"{where}: factors: {exc}") from None
    if "code" in item:
        cell = protocol.cell(item["code"]) if item["code"] in {c.code for c in protocol.cells} else None
        if cell is None or (cell.display, cell.task, dict(cell.factors)) != (item["display"], item["task"], levels):
            raise InputError(f"{where}: code {item['code']!r} is not the cell of display {item['display']!r}, task "
                             f"{item['task']!r} and factors {levels!r} (protocol {protocol.name!r})")
