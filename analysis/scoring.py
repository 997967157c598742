"""Scoring a study: key presses and tone counts against the stimulus set's ground truth.

This module turns session folders (``docs/formats.md``) and a stimulus set's
targets tables into ``trials.csv`` (one row per run x study trial) and a
per-target detections table. The rules below are the contract; the tests in
``tests/test_scoring.py`` prove each of them on hand-made session folders.

Which sessions
--------------
Every sub-folder ``run-NNNN`` of the sessions folder is a session. Its
``session.json`` must name the same stimulus set as the one given to the
analysis: ``set.manifest_sha256`` must equal the SHA-256 of the set's
``manifest.json``, ``set.calibration_sha256`` that of its calibration file,
and (sessions that record it) ``set.content.files`` the SHA-256 of every
file of the set (``stimuli.stimulus_set.identity``), because targets or videos of
another set would score the presses against the wrong ground truth. Only
sessions whose ``status`` is ``completed`` are scored, unless
``include_incomplete`` is set; the others are listed with their status in
the sessions table (and the report).

A session that cannot be used -- of another set or changed stimuli (the
changed file is named), no or a damaged session.json, an empty folder, a
missing file or column, a malformed value -- is **skipped**: its sessions row
has ``used`` False and ``reason`` ``"skipped: <the message, with what to
do>"``. The analysis stops (exit 2) only when no session can be used, or at
the first such session with ``ScoringConfig.strict`` (``--strict``).

A torn row (``wisar_common.formats.session.read_table``: fewer or more fields
than the header, a write cut off by a power loss) is left out of every file.
A torn row of responses.csv is not scored: a note names the file, line and
trial, the trial's answer columns stay empty, and the session's ``reason``
says how many torn rows it has.

Which attempt
-------------
A study trial (position 1-8 of ``schedule.json``) may have been shown more
than once when a session was resumed (``attempt`` 1, 2, ...). The trial is
scored on the **last attempt that has a** ``video_end`` **event**; a trial
with no ``video_end`` at all (the session stopped during or before it) is
not scored and gets no row. Key presses and tone onsets of other attempts
are ignored.

Key presses
-----------
The presses scored are the study-phase ``key`` events of the scored attempt
whose key is a marking key of the sessions' protocol (its ``[[targets]]`` keys; the thesis':
``z`` person, ``x`` or ``/`` red circle; compared case-insensitively) and that were
made while the video played: ``t_s`` between the attempt's ``video_start``
and ``video_end``. Other keys are ignored. The time of a press is the frame
that was on screen (the ``frame`` column; when it is empty,
``floor(video_t_s * fps)``).

A target is *in view* at frame ``f`` when its targets table has a row for
frame ``f``. A press at frame ``f`` *qualifies* for a target of its kind
(the protocol's key -> kind: ``z`` -> ``person``, ``x`` or ``/`` -> ``circle``) that is in view at ``f``,
or whose most recent frame in view ``L < f`` satisfies
``(f - L) / fps < grace_s`` (it left view less than the grace period
earlier; default 1.0 s, reaction time).

Presses are taken in time order. Each press goes to one qualifying target
that has not been hit yet:

1. a target in view, and among several the one that leaves view first
   (smallest last frame of its current stretch in view), then
2. a target within the grace period, and among several the one that left
   view most recently.

That target is *hit* (``hit_frame``, ``latency_s`` = seconds from the
target's first frame in view to the press). Each target is hit at most once:
a press that has no unhit qualifying target of its kind -- a second press on
a target already marked, a circle key on a person, a press on nothing -- is
a **false positive**. Targets never hit are **misses**.

Tones
-----
``tones_presented_high`` / ``_low`` count the ``tone_onset`` events (detail =
pitch) of the scored attempt: the tones actually played, not the schedule.
``tones_reported_*`` come from the trial's study-phase row of
``responses.csv`` (the row of the scored attempt; if the file has no attempt
for it, the last row of that trial). ``miscounted_tones`` is the sum over the
task's tone types of ``|reported - presented|``: high and low for the
two-tone task, high only for the one-tone task. A trial without a responses
row (a session that stopped between the video and its questions) keeps its
row with the answer columns empty.

Outputs
-------
:func:`score_study` returns a :class:`ScoringResult`; ``trials``,
``detections``, ``presses`` and ``sessions`` are written as CSV files by
``wisar analyze``. Their columns are :data:`TRIAL_COLUMNS`,
:data:`DETECTION_COLUMNS`, :data:`PRESS_COLUMNS` and
:data:`SESSION_COLUMNS`; ``docs/analysis.md`` describes each one.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np
import pandas as pd

from wisar_common.errors import InputError
from wisar_common.formats import session as F
from wisar_common.formats.protocol import Protocol, preset_targets
from wisar_common.formats.schedule import SCHEDULE_FORMAT, schedule_protocol
from wisar_common.inputs import read_versioned_json
from stimuli.stimulus_set import TARGET_KINDS, StimulusSet, diff_files, load_targets, set_identity


def scored_kinds(protocol: Protocol | None) -> tuple[str, ...]:
    """The target kinds ``trials.csv`` has columns for: the thesis' two (:data:`TARGET_KINDS`, always, so the
    preset's columns stay as they were), then the protocol's other ``[[targets]]`` kinds in its order."""
    extra = tuple(k for k in protocol.targets.kind_names if k not in TARGET_KINDS) if protocol is not None else ()
    return TARGET_KINDS + extra


def trial_columns(kinds: tuple[str, ...] = TARGET_KINDS) -> tuple[str, ...]:
    """The columns of ``trials.csv`` for the target kinds ``kinds`` (:func:`scored_kinds`): per kind its
    targets, hits, misses and false positives, each group followed by its total."""
    return (
        "run", "video", "number", "position", "display", "task", "attempt",
        *(f"{k}_targets" for k in kinds), "targets",
        *(c for k in kinds for c in (f"{k}_hits", f"{k}_misses")), "hits", "misses", "detection_rate",
        *(f"{k}_false_positives" for k in kinds), "false_positives",
        "tones_presented_high", "tones_presented_low", "tones_reported_high", "tones_reported_low",
        "miscounted_tones", "marked_all_confidence", "tone_confidence", "missed_reported",
    )


#: One row per run x study trial (``trials.csv``) of the thesis' kinds; a protocol with more kinds adds
#: their columns (:func:`trial_columns`).
TRIAL_COLUMNS = trial_columns()

#: One row per run x study trial x target (``detections.csv``).
DETECTION_COLUMNS = (
    "run", "video", "number", "position", "display", "task", "target_id", "kind", "variant",
    "detectable_in", "first_frame", "last_frame", "frames_in_view", "in_view_s", "hit", "hit_frame",
    "hit_video_t_s", "latency_s",
)

#: One row per scored marking key press (``presses.csv``).
PRESS_COLUMNS = (
    "run", "video", "position", "display", "task", "t_s", "frame", "video_t_s", "key", "kind",
    "outcome", "target_id",
)


def with_factor_columns(columns, protocol: Protocol | None) -> list[str]:
    """``columns`` with a column per extra factor of ``protocol`` (``[[factors]]``: the trial's level) after
    ``task``; unchanged without factors (the thesis)."""
    return list(F.with_factors(columns, protocol.factor_keys if protocol is not None else ()))


#: One row per session folder found (``sessions.csv``).
SESSION_COLUMNS = ("folder", "run", "status", "agent", "used", "reason", "trials_scored")

_RUN_FOLDER = re.compile(r"^run-(\d+)$")


@dataclass(frozen=True)
class ScoringConfig:
    """Options of the scoring rules.

    Attributes
    ----------
    grace_s : float
        A press still hits a target that left view less than this many
        seconds (video time) earlier. Default 1.0 s.
    include_incomplete : bool
        Also score sessions whose status is not ``completed``.
    strict : bool
        Stop (raise) at the first session that cannot be used, instead of
        skipping it with its reason (``wisar analyze --strict``).
    include_timing_failures : bool
        Also score trials whose video the runner marked as past its timing
        limits (a ``timing_failed`` event: too many dropped frames or a frame
        too late, ``study.presentation.TimingLimits``). By default they are
        left out, each with a note.
    """

    grace_s: float = 1.0
    include_incomplete: bool = False
    strict: bool = False
    include_timing_failures: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.grace_s, (int, float)) and math.isfinite(self.grace_s) and self.grace_s >= 0):
            raise InputError(f"grace_s: expected a non-negative number of seconds, got {self.grace_s!r}")


@dataclass(frozen=True)
class ScoringResult:
    """What :func:`score_study` found.

    Attributes
    ----------
    trials : DataFrame
        Columns :func:`trial_columns` of the protocol's kinds (:data:`TRIAL_COLUMNS` for the thesis'),
        one row per run x scored study trial.
    detections : DataFrame
        Columns :data:`DETECTION_COLUMNS`, one row per run x trial x target.
    presses : DataFrame
        Columns :data:`PRESS_COLUMNS`, one row per scored press.
    questionnaire : DataFrame
        ``questionnaire.csv`` of the used sessions, stacked
        (``wisar_common.formats.session.QUESTIONNAIRE_COLUMNS``).
    schedule : DataFrame
        The study trials of the used sessions' schedules: ``run, position,
        video, number, display, task`` (for the balance check).
    sessions : DataFrame
        Columns :data:`SESSION_COLUMNS`: every session folder, used or not.
    notes : tuple of str
        Things the reader of the report should know (trials not scored, ...).
    protocol : Protocol or None
        The design the used sessions followed, read from their schedule.json (the preset
        ``thesis2009`` for sessions from before protocols); None when no session was used.
    """

    trials: pd.DataFrame
    detections: pd.DataFrame
    presses: pd.DataFrame
    questionnaire: pd.DataFrame
    schedule: pd.DataFrame
    sessions: pd.DataFrame
    notes: tuple[str, ...] = field(default_factory=tuple)
    protocol: Protocol | None = None


# --------------------------------------------------------------------------- core rules


@dataclass(frozen=True)
class TargetTrack:
    """One target of a video: when it is in view.

    ``stretches`` are the runs of consecutive frames in view as
    ``(first, last)`` frame pairs (inclusive), in time order.
    """

    target_id: str
    kind: str
    variant: str
    detectable_in: str
    stretches: tuple[tuple[int, int], ...]
    frames_in_view: int

    @property
    def first_frame(self) -> int:
        return self.stretches[0][0]

    @property
    def last_frame(self) -> int:
        return self.stretches[-1][1]


def target_tracks(targets: pd.DataFrame) -> list[TargetTrack]:
    """The targets of a targets table (one row per target per frame in view), by ``target_id``."""
    tracks = []
    for tid, g in targets.groupby("target_id", sort=True):
        frames = np.unique(g["frame"].to_numpy(dtype=np.int64))
        breaks = np.flatnonzero(np.diff(frames) > 1)
        starts = np.concatenate(([0], breaks + 1))
        ends = np.concatenate((breaks, [frames.size - 1]))
        tracks.append(TargetTrack(target_id=str(tid), kind=str(g["kind"].iloc[0]), variant=str(g["variant"].iloc[0]),
                                  detectable_in=str(g["detectable_in"].iloc[0]),
                                  stretches=tuple((int(frames[a]), int(frames[b])) for a, b in zip(starts, ends)),
                                  frames_in_view=int(frames.size)))
    return tracks


def match_presses(frames, keys, tracks: list[TargetTrack], *, fps: float, grace_s: float,
                  kind_of_key: Mapping[str, str] | None = None) -> tuple[list[str], list[str], list[str], dict[str, int]]:
    """The matching rule of this module on plain sequences.

    Parameters
    ----------
    frames : sequence of int
        Frame on screen at each press, in time order.
    keys : sequence of str
        Each press's key (``z``, ``x``, ``/``; lower case).
    tracks : list of TargetTrack
    fps, grace_s : float
        Frame rate; grace period in seconds.
    kind_of_key : mapping of str to str, optional
        Marking key -> target kind: the protocol's (``Protocol.targets.kind_of_key``); None: the
        preset ``thesis2009``'s.

    Returns
    -------
    kinds, outcomes, target_ids : list of str
        Per press: ``person`` | ``circle``; ``hit`` | ``false_positive``; the
        target hit (``""`` for a false positive).
    hit_press : dict
        Target id -> index of the press that hit it.
    """
    # Written by hand rather than as a maximum bipartite matching (e.g. scipy's
    # linear_sum_assignment): the rule credits each press when it was made, to
    # what was on screen then, in time order -- how a person reading the log
    # would score it -- not the assignment that happens to maximise hits.
    # A trial has a handful of presses and targets, so the double loop is cheap.
    kind_of_key = preset_targets().kind_of_key if kind_of_key is None else kind_of_key
    grace_frames = grace_s * fps
    hit_press: dict[str, int] = {}
    kinds, outcomes, tids = [], [], []
    for i, (frame, key) in enumerate(zip(frames, keys)):
        kind = kind_of_key[key]
        frame = int(frame)
        in_view: list[tuple[int, str]] = []   # (last frame of the current stretch, id)
        in_grace: list[tuple[int, str]] = []  # (frames since it left view, id)
        for t in tracks:
            if t.kind != kind or t.target_id in hit_press:
                continue
            recent = None
            for first, last in t.stretches:
                if first <= frame <= last:
                    in_view.append((last, t.target_id))
                    break
                if last < frame:
                    recent = last
            else:
                if recent is not None and (frame - recent) < grace_frames:
                    in_grace.append((frame - recent, t.target_id))
        chosen = min(in_view)[1] if in_view else (min(in_grace)[1] if in_grace else None)
        kinds.append(kind)
        outcomes.append("false_positive" if chosen is None else "hit")
        tids.append(chosen or "")
        if chosen is not None:
            hit_press[chosen] = i
    return kinds, outcomes, tids, hit_press


_TARGET_RESULT_COLUMNS = ["target_id", "kind", "variant", "detectable_in", "first_frame", "last_frame",
                          "frames_in_view", "in_view_s", "hit", "hit_frame", "hit_video_t_s", "latency_s"]


def _target_rows(tracks: list[TargetTrack], hit_press: dict[str, int], frames, video_t_s, fps: float) -> list[dict]:
    rows = []
    for t in tracks:
        i = hit_press.get(t.target_id)
        hit = i is not None
        rows.append({
            "target_id": t.target_id, "kind": t.kind, "variant": t.variant, "detectable_in": t.detectable_in,
            "first_frame": t.first_frame, "last_frame": t.last_frame, "frames_in_view": t.frames_in_view,
            "in_view_s": t.frames_in_view / fps, "hit": int(hit),
            "hit_frame": float(frames[i]) if hit else math.nan,
            "hit_video_t_s": float(video_t_s[i]) if hit else math.nan,
            "latency_s": (float(frames[i]) - t.first_frame) / fps if hit else math.nan,
        })
    return rows


def score_presses(presses: pd.DataFrame, targets: pd.DataFrame, *, fps: float, grace_s: float = 1.0,
                  kind_of_key: Mapping[str, str] | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Match one trial's marking presses to its targets (the rules of this module).

    Parameters
    ----------
    presses : DataFrame
        One row per press with ``frame`` (int, the frame on screen) and
        ``key`` (``z``, ``x`` or ``/``); other columns (``t_s``,
        ``video_t_s``) are carried through. Any order: presses are taken by
        ``frame`` (then by their order in the table).
    targets : DataFrame
        The video's targets table (``stimuli.stimulus_set.TARGET_COLUMNS``):
        one row per target per frame in view.
    fps : float
        Frames per second of the video (converts frames to seconds).
    grace_s : float
        Grace period after a target leaves view, seconds.
    kind_of_key : mapping of str to str, optional
        As in :func:`match_presses`.

    Returns
    -------
    presses : DataFrame
        The input rows sorted by frame, plus ``kind`` (``person`` |
        ``circle``), ``outcome`` (``hit`` | ``false_positive``) and
        ``target_id`` (empty for a false positive).
    targets : DataFrame
        One row per target: ``target_id, kind, variant, detectable_in,
        first_frame, last_frame, frames_in_view, in_view_s, hit (0/1),
        hit_frame, hit_video_t_s, latency_s`` (NaN when not hit).
    """
    tracks = target_tracks(targets)
    presses = presses.copy()
    presses["_order"] = np.arange(len(presses))
    presses = presses.sort_values(["frame", "_order"], kind="stable").drop(columns="_order").reset_index(drop=True)
    frames = presses["frame"].to_numpy(dtype=float)
    keys = [str(k).lower() for k in presses["key"]]
    kinds, outcomes, tids, hit_press = match_presses(frames, keys, tracks, fps=fps, grace_s=grace_s,
                                                     kind_of_key=kind_of_key)
    presses["kind"], presses["outcome"], presses["target_id"] = kinds, outcomes, tids
    vt = presses["video_t_s"].to_numpy(dtype=float) if "video_t_s" in presses else np.full(len(presses), np.nan)
    return presses, pd.DataFrame(_target_rows(tracks, hit_press, frames, vt, fps), columns=_TARGET_RESULT_COLUMNS)


def miscounted_tones(task: str, *, presented_high: int, presented_low: int,
                     reported_high: float, reported_low: float, protocol: Protocol | None = None) -> float:
    """Sum over the task's tone pitches of ``|reported - presented|``.

    The task's pitches are the protocol's (default ``thesis2009``: the two-tone task counts high
    and low tones, the one-tone task high only); a task without tones miscounts none. Returns NaN
    when a needed report is missing; an unknown task is an :class:`InputError` naming it.
    """
    if protocol is None:
        from stimuli.fusion.modes import read_protocol  # the default design, only when none is given

        protocol = read_protocol()
    pitches = protocol.task(task).pitches
    counts = {"high": (reported_high, presented_high), "low": (reported_low, presented_low)}
    return float(sum(abs(counts[p][0] - counts[p][1]) for p in pitches))


# --------------------------------------------------------------------------- reading session files


def find_sessions(sessions_dir: str | Path) -> list[Path]:
    """The ``run-NNNN`` folders of a sessions folder, by run number.

    Raises
    ------
    InputError
        If the folder does not exist or holds no ``run-NNNN`` folder.
    """
    root = Path(sessions_dir)
    if not root.is_dir():
        raise InputError(f"{root}: not a folder; expected the sessions folder of 'wisar run --sessions DIR' "
                         "(it holds run-NNNN folders)")
    found = sorted((int(m.group(1)), p) for p in root.iterdir()
                   if p.is_dir() and (m := _RUN_FOLDER.match(p.name)))
    if not found:
        raise InputError(f"{root}: no run-NNNN session folders in it; give the folder that 'wisar run "
                         "--sessions' or 'wisar simulate --sessions' wrote into")
    return [p for _, p in found]


def _session_path(folder: Path, run: int) -> Path:
    """``folder/session.json``, or why the folder cannot be analysed, with what to do."""
    path = folder / "session.json"
    if path.is_file():
        try:
            import json

            json.loads(path.read_text(encoding="utf-8"))
        except ValueError as exc:
            raise InputError(f"{path}: damaged (not valid JSON: {exc}); 'wisar run --run {run} --resume' with "
                             f"its set rebuilds it and continues the session, or move {folder.name} out of the "
                             f"sessions folder") from None
        return path
    if not any(folder.iterdir()):
        raise InputError(f"{folder}: empty folder (a run that never started); remove it or move it out of the "
                         f"sessions folder")
    raise InputError(f"{folder}: no session.json (a start that failed, or an incomplete copy); "
                     f"'wisar run --run {run} --set SET --sessions {folder.parent}' clears or resumes it, or copy "
                     f"the whole run folder again")


def _schedule_trials(path: Path, schedule: dict, study_set: StimulusSet) -> list[dict]:
    protocol = schedule_protocol(schedule, source=str(path))
    trials = schedule.get("trials")
    if not isinstance(trials, list) or not trials:
        raise InputError(f"{path}: field 'trials' must be a non-empty list of study trials")
    ids = {v.id for v in study_set.study_videos}
    out = []
    for i, t in enumerate(trials):
        where = f"{path}: trials[{i}]"
        if not isinstance(t, dict):
            raise InputError(f"{where} must be an object")
        for key in ("position", "video_id", "display", "task"):
            if key not in t:
                raise InputError(f"{where}: field '{key}' is missing (docs/formats.md, schedule.json)")
        if t["video_id"] not in ids:
            raise InputError(f"{where}: video_id {t['video_id']!r} is not a study video of the set "
                             f"{study_set.root} ({', '.join(sorted(ids))}); was this session run on another set?")
        if t["display"] not in protocol.display_keys:
            raise InputError(f"{where}: display must be one of {list(protocol.display_keys)} (protocol "
                             f"{protocol.name!r}), got {t['display']!r}")
        if t["task"] not in protocol.task_keys:
            raise InputError(f"{where}: task must be one of {list(protocol.task_keys)} (protocol "
                             f"{protocol.name!r}), got {t['task']!r}")
        number = t.get("number", study_set.video(t["video_id"]).number)
        levels = protocol.factor_levels(t.get("factors")) if protocol.factors or "factors" in t else ()
        out.append({"position": int(t["position"]), "video": t["video_id"], "number": int(number),
                    "display": t["display"], "task": t["task"],
                    **{f.key: lv.key for f, lv in zip(protocol.factors, levels)}})
    return out


def _check_same_set(path: Path, session: dict, study_set: StimulusSet, hashes: dict[str, str]) -> None:
    recorded = session.get("set")
    if not isinstance(recorded, dict):
        raise InputError(f"{path}: field 'set' is missing; expected the stimulus set's name and hashes "
                         "(docs/formats.md, session.json)")
    for key, label in (("manifest_sha256", "manifest.json"), ("calibration_sha256", "calibration file")):
        if recorded.get(key) != hashes[key]:
            raise InputError(
                f"{path}: set.{key} is {recorded.get(key)!r} but the {label} of the set {study_set.root} "
                f"hashes to {hashes[key]!r}: this session was run on another stimulus set (or the set "
                "changed since); analyse it with --set pointing at the set it used, or move it out of the "
                "sessions folder")


def _score_session(folder: Path, schedule_path: Path, schedule: dict, session: dict, study_set: StimulusSet,
                   tracks: dict[str, list[TargetTrack]], config: ScoringConfig,
                   notes: list[str]) -> tuple[list[dict], list[dict], list[dict]]:
    """Trial rows, detection rows and press rows of one session (plain dicts; numpy masks, not
    per-trial DataFrame filtering, because events.csv has a row per frame flip)."""
    trials = _schedule_trials(schedule_path, schedule, study_set)
    protocol = schedule_protocol(schedule, source=str(schedule_path))
    run = int(schedule.get("run", session.get("run")))
    ev = F.read_table(folder / F.EVENTS_CSV.filename, F.EVENTS_CSV).rows
    ev = ev[(ev["phase"] == "study").to_numpy()]
    event = ev["event"].to_numpy(dtype=object)
    trial_no = ev["trial"].to_numpy(dtype=float)
    # A trial shown once may leave 'attempt' empty: treat empty as attempt 1.
    attempt_no = np.nan_to_num(ev["attempt"].to_numpy(dtype=float), nan=1.0)
    t_s = ev["t_s"].to_numpy(dtype=float)
    frame_col = ev["frame"].to_numpy(dtype=float)
    video_t = ev["video_t_s"].to_numpy(dtype=float)
    key_col = np.array([k.lower() for k in ev["key"].to_numpy(dtype=object)], dtype=object)
    detail = np.array([d.strip().lower() for d in ev["detail"].to_numpy(dtype=object)], dtype=object)
    is_end, is_start = event == "video_end", event == "video_start"
    kind_of_key = protocol.targets.kind_of_key
    kinds = scored_kinds(protocol)
    for t in trials:  # a target nobody had a key for would count as missed: refused, never scored so
        unmarkable = sorted({tr.kind for tr in tracks[t["video"]]} - set(protocol.targets.kind_names))
        if unmarkable:
            raise InputError(f"{schedule_path}: video {t['video']} has targets of kind {unmarkable[0]!r}, which the "
                             f"session's protocol {protocol.name!r} gives no key ([[targets]] kinds "
                             f"{list(protocol.targets.kind_names)}); score these sessions against a set whose "
                             "targets the protocol names")
    is_mark = (event == "key") & np.isin(key_col, list(kind_of_key))
    is_tone = event == "tone_onset"

    responses = F.read_table(folder / F.RESPONSES_CSV.filename, F.RESPONSES_CSV)
    resp = responses.rows
    torn_trials = set()
    for t in responses.torn:  # a row cut off by a power loss or a full disk: reported, never scored as blank answers
        trial = t.number("trial")
        where = "a row"
        if t.values.get("phase") == "study" and trial is not None:
            where = f"study trial {int(trial)}"
            torn_trials.add(int(trial))
        notes.append(f"run {run}: {folder.name}/responses.csv line {t.line} is torn ({t.fields} of {t.of} "
                     f"fields: the write was cut off, e.g. by a power loss or a full disk); the answers of "
                     f"{where} are not scored (left empty, not counted as blank answers)")
    resp = resp[(resp["phase"] == "study").to_numpy()]
    r_trial, r_attempt = resp["trial"].to_numpy(dtype=float), resp["attempt"].to_numpy(dtype=float)

    trial_rows, det_rows, press_rows = [], [], []
    for t in trials:
        pos = t["position"]
        in_trial = trial_no == pos
        ends = in_trial & is_end
        if not ends.any():
            notes.append(f"run {run}: study trial {pos} ({t['video']}) has no video_end; not scored")
            continue
        attempt = float(attempt_no[ends].max())
        this = in_trial & (attempt_no == attempt)
        t_start = float(t_s[this & is_start].min()) if (this & is_start).any() else -math.inf
        t_end = float(t_s[this & is_end].max())
        if (this & (event == "timing_failed")).any():  # the runner's timing limits failed (issue 10)
            why = "; ".join(sorted(set(detail[this & (event == "timing_failed")])))
            if not config.include_timing_failures:
                notes.append(f"run {run}: study trial {pos} ({t['video']}) failed the presentation timing "
                             f"limits ({why}); left out (--include-timing-failures scores it)")
                continue
            notes.append(f"run {run}: study trial {pos} ({t['video']}) failed the presentation timing "
                         f"limits ({why}); scored because of --include-timing-failures")
        video = study_set.video(t["video"])
        sel = np.flatnonzero(this & is_mark & (t_s >= t_start) & (t_s <= t_end))
        frames = frame_col[sel].copy()
        no_frame = np.isnan(frames)
        frames[no_frame] = np.floor(video_t[sel][no_frame] * video.fps)
        keep = ~np.isnan(frames)
        sel, frames = sel[keep], frames[keep]
        order = np.argsort(frames, kind="stable")
        sel, frames = sel[order], frames[order]
        keys = list(key_col[sel])
        kinds_pressed, outcomes, tids, hit_press = match_presses(frames, keys, tracks[t["video"]], fps=video.fps,
                                                                 grace_s=config.grace_s, kind_of_key=kind_of_key)
        targets = _target_rows(tracks[t["video"]], hit_press, frames, video_t[sel], video.fps)
        tones = detail[this & is_tone]
        presented_high, presented_low = int((tones == "high").sum()), int((tones == "low").sum())
        rsel = np.flatnonzero(r_trial == pos)
        if (r_attempt[rsel] == attempt).any():
            rsel = rsel[r_attempt[rsel] == attempt]
        answer = resp.iloc[int(rsel[-1])] if rsel.size else None
        if answer is None and pos in torn_trials:
            pass  # reported above as a torn row
        elif answer is None:
            notes.append(f"run {run}: study trial {pos} ({t['video']}) has no row in responses.csv; "
                         "its answer columns are empty")

        def ans(col: str) -> float:
            return float(answer[col]) if answer is not None else math.nan

        reported_high, reported_low = ans("high_tones_reported"), ans("low_tones_reported")
        if "low" not in protocol.task(t["task"]).pitches:
            reported_low = math.nan
        n = {k: 0 for k in kinds}
        h = {k: 0 for k in kinds}
        for tr in targets:
            n[tr["kind"]] += 1
            h[tr["kind"]] += tr["hit"]
        fp = {k: sum(1 for kd, o in zip(kinds_pressed, outcomes) if kd == k and o == "false_positive")
              for k in kinds}
        ident = {"run": run, **{k: t[k] for k in ("video", "number", "position", "display", "task",
                                                  *protocol.factor_keys)}}
        n_all, h_all = sum(n.values()), sum(h.values())
        trial_rows.append({
            **ident, "attempt": int(attempt),
            **{f"{k}_targets": n[k] for k in kinds}, "targets": n_all,
            **{c: v for k in kinds for c, v in ((f"{k}_hits", h[k]), (f"{k}_misses", n[k] - h[k]))},
            "hits": h_all, "misses": n_all - h_all, "detection_rate": h_all / n_all if targets else math.nan,
            **{f"{k}_false_positives": fp[k] for k in kinds}, "false_positives": sum(fp.values()),
            "tones_presented_high": presented_high, "tones_presented_low": presented_low,
            "tones_reported_high": reported_high, "tones_reported_low": reported_low,
            "miscounted_tones": miscounted_tones(t["task"], presented_high=presented_high,
                                                 presented_low=presented_low, reported_high=reported_high,
                                                 reported_low=reported_low, protocol=protocol),
            "marked_all_confidence": ans("marked_all_confidence"), "tone_confidence": ans("tone_confidence"),
            "missed_reported": ans("missed_reported"),
        })
        det_rows += [{**ident, **tr} for tr in targets]
        press_ident = {k: v for k, v in ident.items() if k != "number"}
        press_rows += [{**press_ident, "t_s": float(t_s[j]), "frame": int(f), "video_t_s": float(video_t[j]),
                        "key": k, "kind": kd, "outcome": o, "target_id": tid}
                       for j, f, k, kd, o, tid in zip(sel, frames, keys, kinds_pressed, outcomes, tids)]
    return trial_rows, det_rows, press_rows


def score_study(sessions_dir: str | Path, study_set: StimulusSet, *,
                config: ScoringConfig = ScoringConfig(), show_progress: bool = False) -> ScoringResult:
    """Score every session folder of ``sessions_dir`` against ``study_set``.

    Parameters
    ----------
    sessions_dir : path-like
        Folder holding ``run-NNNN`` session folders.
    study_set : StimulusSet
        The stimulus set the sessions were run on (``stimuli.stimulus_set.load_set``).
    config : ScoringConfig
        Grace period and which sessions to use.
    show_progress : bool
        Draw a progress bar on stderr.

    Returns
    -------
    ScoringResult

    Raises
    ------
    InputError
        Naming the file: a session of another set, a missing file or
        column, a malformed value.
    """
    from wisar_common.progress import progress

    folders = find_sessions(sessions_dir)
    if not study_set.calibration.is_file():
        raise InputError(f"{study_set.calibration}: calibration file of the set not found "
                         f"(manifest {study_set.manifest_path})")
    hashes = {"manifest_sha256": study_set.manifest_sha256(), "calibration_sha256": study_set.calibration_sha256()}
    tracks = {v.id: target_tracks(load_targets(v.targets)) for v in study_set.study_videos}
    notes: list[str] = []
    sessions, trial_rows, dets, presses, quests, sched = [], [], [], [], [], []
    iterable = progress(folders, desc="scoring sessions") if show_progress else folders
    identity = None
    protocols: dict[str, tuple[Protocol, list[int]]] = {}  # sha256 -> (protocol, runs)
    for folder in iterable:
        run = int(_RUN_FOLDER.match(folder.name).group(1))
        status, agent = "", ""
        try:
            session_path = _session_path(folder, run)
            session = read_versioned_json(session_path, F.SESSION_FORMAT)  # status checked after the set
            status, agent = session.get("status"), session.get("agent", "")
            _check_same_set(session_path, session, study_set, hashes)
            if isinstance(session.get("set"), dict) and isinstance(session["set"].get("content"), dict):
                identity = identity or set_identity(study_set)
                recorded = session["set"]["content"].get("files") or {}
                # only files present here are compared: the analysis needs the targets, not the videos
                absent = sorted(set(recorded) - set(identity["files"]))
                if absent and not any(n.startswith("not verified:") for n in notes):
                    notes.append(f"not verified: {len(absent)} files of the set are not in {study_set.root} "
                                 f"(e.g. {absent[0]}); the sessions were compared on the files present")
                changed = diff_files({k: v for k, v in recorded.items() if k in identity["files"]},
                                     identity["files"])
                if changed:
                    raise InputError(f"{session_path}: the stimuli this session showed differ from the set "
                                     f"{study_set.root}: {'; '.join(changed)}; analyse it with the set it was run "
                                     f"on, or move it out of the sessions folder")
            F.validate_session(session, session_path)
            run = int(session.get("run", run))
            used = status == "completed" or config.include_incomplete
            reason = "" if used else f"status {status} (use --include-incomplete to score it)"
            n_scored = 0
            if used:
                schedule_path = folder / "schedule.json"
                schedule = read_versioned_json(schedule_path, SCHEDULE_FORMAT)
                run = int(schedule.get("run", run))
                protocol = schedule_protocol(schedule, source=str(schedule_path))
                own_notes: list[str] = []
                rows, d, p = _score_session(folder, schedule_path, schedule, session, study_set, tracks, config,
                                            own_notes)
                q = F.read_table(folder / F.QUESTIONNAIRE_CSV.filename, F.QUESTIONNAIRE_CSV).rows
                q["run"] = float(run)
                sch = [{"run": run, **t} for t in _schedule_trials(schedule_path, schedule, study_set)]
                # all of the session read: only now is any of it added
                trial_rows += rows
                dets += d
                presses += p
                n_scored = len(rows)
                quests.append(q)
                sched += sch
                notes += own_notes
                protocols.setdefault(protocol.sha256, (protocol, []))[1].append(run)
                torn = [n for n in own_notes if " is torn " in n]
                if torn:
                    reason = f"{len(torn)} torn row(s) in responses.csv not scored"
        except InputError as exc:
            if config.strict:
                raise InputError(f"{exc} (--strict: stopped at the first session that cannot be used)") from None
            used, n_scored, reason = False, 0, f"skipped: {exc}"
        sessions.append({"folder": folder.name, "run": run, "status": status, "agent": agent,
                         "used": used, "reason": reason, "trials_scored": n_scored})
    if not any(s["used"] for s in sessions):
        skipped = [s for s in sessions if s["reason"].startswith("skipped: ")]
        if skipped:
            shown = "; ".join(f"{s['folder']}: {s['reason'][9:]}" for s in skipped[:3])
            more = f" (and {len(skipped) - 3} more)" if len(skipped) > 3 else ""
            raise InputError(f"{Path(sessions_dir)}: no session can be used ({len(skipped)} skipped): {shown}{more}")
    if len(protocols) > 1:
        named = "; ".join(f"{p.name} (sha256 {sha[:12]}...): runs {', '.join(map(str, runs))}"
                          for sha, (p, runs) in protocols.items())
        raise InputError(f"{Path(sessions_dir)}: sessions of {len(protocols)} different protocols in one analysis: "
                         f"{named}; analyse each protocol's sessions from their own folder")
    used_protocol = next(iter(protocols.values()))[0] if protocols else None
    trials = pd.DataFrame(trial_rows, columns=with_factor_columns(trial_columns(scored_kinds(used_protocol)),
                                                                  used_protocol))
    detections = pd.DataFrame(dets, columns=with_factor_columns(DETECTION_COLUMNS, used_protocol))
    press_df = pd.DataFrame(presses, columns=with_factor_columns(PRESS_COLUMNS, used_protocol))
    quest = (pd.concat(quests, ignore_index=True)[list(F.QUESTIONNAIRE_COLUMNS)] if quests
             else pd.DataFrame(columns=list(F.QUESTIONNAIRE_COLUMNS)))
    if len(quest):
        quest["run"] = quest["run"].astype(int)
    schedule_df = pd.DataFrame(sched, columns=with_factor_columns(
        ["run", "position", "video", "number", "display", "task"], used_protocol))
    return ScoringResult(trials=trials, detections=detections, presses=press_df, questionnaire=quest,
                         schedule=schedule_df, sessions=pd.DataFrame(sessions, columns=list(SESSION_COLUMNS)),
                         notes=tuple(notes), protocol=used_protocol)
