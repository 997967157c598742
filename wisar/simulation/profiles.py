"""Study videos without files, for the fast paths: :class:`VideoProfile`, the thesis-like stand-in
(:func:`thesis_like_videos`), :class:`ProfileSet` and the real schedules of either
(:func:`schedule_trials`).

The fast paths need a study's schedules, which ``study.schedule.make_schedule`` makes from a
stimulus set. It reads only what :class:`SchedulableSet` declares, so :class:`ProfileSet` gives
exactly that for profiles that have no files, with an identity of its own: its
``manifest_sha256()`` is the SHA-256 of :meth:`ProfileSet.manifest_text`, a canonical JSON text of
the profiles (ids, numbers, lengths, frame rates and every targets row), so two profile sets have
the same hash exactly when they describe the same videos.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol, Sequence, runtime_checkable

import pandas as pd

from wisar_common.formats.schedule import ToneConfig
from wisar_common.outputs import dumps_json
from stimuli.fusion.modes import read_protocol
from stimuli.stimulus_set import StimulusSet, load_set, load_targets
from study.schedule import make_schedule


@dataclass(frozen=True)
class VideoProfile:
    """What the fast path needs of a study video: its number, length, fps and targets CSV rows."""

    video_id: str
    number: int
    duration_s: float
    fps: float
    targets: pd.DataFrame


def set_profiles(stimulus_set: StimulusSet) -> list[VideoProfile]:
    """The study videos of a loaded stimulus set as :class:`VideoProfile` s (their targets CSVs read)."""
    return [VideoProfile(v.id, v.number, v.duration_s, v.fps, load_targets(v.targets))
            for v in stimulus_set.study_videos]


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


def thesis_like_videos(*, duration_s: float = 60.0, fps: float = 30.0, size_px: float = 16.0,
                       n_videos: int = 8) -> list[VideoProfile]:
    """:data:`THESIS_LIKE_LAYOUT` as :class:`VideoProfile` s (targets CSV rows at a fixed box size).

    Parameters
    ----------
    duration_s : float
        Length of every video; the targets enter at the layout's fraction of it.
    fps : float
    size_px : float
        Side of every target's box in visible pixels.
    n_videos : int
        Study videos (a protocol's ``design.study_videos``); beyond 8, video ``k`` has the layout of
        video ``(k - 1) % 8 + 1`` (as ``wisar synth --study-videos`` repeats the eight videos' targets).
    """
    videos = []
    side = int(round(size_px))
    n_frames = int(round(duration_s * fps))
    layouts = list(THESIS_LIKE_LAYOUT.values())
    for number in range(1, n_videos + 1):
        layout = layouts[(number - 1) % len(layouts)]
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



# --------------------------------------------------------------------------- schedules of profiles

@runtime_checkable
class ScheduledVideo(Protocol):
    """What ``study.schedule.make_schedule`` reads of one video of a set."""

    id: str
    number: int | None
    duration_s: float


@runtime_checkable
class SchedulableSet(Protocol):
    """What ``study.schedule.make_schedule`` reads of a stimulus set (``stimuli.stimulus_set.StimulusSet`` has it).

    ``name`` and ``manifest_sha256()`` are recorded in the schedule's ``set``
    field; ``manifest_path`` names the set in error messages; the videos give
    the trials (study videos 1-8) and the training pass.
    """

    name: str
    manifest_path: Path

    @property
    def study_videos(self) -> Sequence[ScheduledVideo]: ...

    @property
    def training_videos(self) -> Sequence[ScheduledVideo]: ...

    def manifest_sha256(self) -> str: ...


@dataclass(frozen=True)
class _ProfileVideo:
    id: str
    number: int | None
    duration_s: float


class ProfileSet:
    """A :class:`SchedulableSet` of :class:`VideoProfile` s, which have no files.

    The fast path uses it to make real schedules (Table 3.1, the video order,
    the tones) for the profiles. Its one training video, ``t1``, is as long as
    the longest study video (the schedule's training pass needs one; the fast
    paths simulate only study trials).

    Parameters
    ----------
    videos : sequence of VideoProfile
        The study videos (numbers 1-8 for ``make_schedule``).
    name : str
        Recorded as the schedule's set name.
    """

    def __init__(self, videos: Sequence[VideoProfile], *, name: str = "profile") -> None:
        self.name = name
        self.manifest_path = Path(f"<{name}: no files>")
        self.study_videos = tuple(sorted((_ProfileVideo(v.video_id, v.number, v.duration_s) for v in videos),
                                         key=lambda v: v.number))
        self.training_videos = (_ProfileVideo("t1", None, max(v.duration_s for v in videos)),)
        self._manifest_text = _profiles_text(name, videos, self.training_videos)

    def manifest_text(self) -> str:
        """The set's identity as text: canonical JSON of the name, the videos and their targets rows."""
        return self._manifest_text

    def manifest_sha256(self) -> str:
        """SHA-256 (hex) of :meth:`manifest_text`, the profiles' stand-in for the manifest file's hash."""
        return hashlib.sha256(self._manifest_text.encode("utf-8")).hexdigest()


def _profiles_text(name: str, videos: Sequence[VideoProfile], training: Sequence[_ProfileVideo]) -> str:
    def targets_rows(df: pd.DataFrame) -> list:
        # every row of the targets CSV in its own order; numpy scalars as Python values, so json
        # writes floats exactly (repr) rather than rounded
        return [[x.item() if hasattr(x, "item") else x for x in row] for row in df.itertuples(index=False)]

    doc = {"name": name,
           "study": [{"id": v.video_id, "number": int(v.number), "duration_s": float(v.duration_s),
                      "fps": float(v.fps), "columns": [str(c) for c in v.targets.columns],
                      "targets": targets_rows(v.targets)}
                     for v in sorted(videos, key=lambda v: (v.number, v.video_id))],
           "training": [{"id": v.id, "duration_s": float(v.duration_s)} for v in training]}
    return dumps_json(doc, sort_keys=True, separators=(",", ":"))


def schedule_trials(stimulus_set: SchedulableSet, *, tone_config: ToneConfig | None = None,
                    protocol=None) -> Callable[[int], list[dict]]:
    """``schedule(run)`` for the fast paths: the study trials of ``study.schedule.make_schedule``.

    ``stimulus_set`` is a loaded ``StimulusSet`` or a :class:`ProfileSet`; ``protocol`` the design
    (default the preset ``thesis2009``), whose ``[tones]`` apply unless ``tone_config`` is given.
    """
    protocol = protocol or read_protocol()
    config = protocol.tone_config if tone_config is None else tone_config

    def schedule(run: int) -> list[dict]:
        return make_schedule(run, stimulus_set, tone_config=config, protocol=protocol)["trials"]

    return schedule


def study_inputs(*, set_path=None, duration_s: float = 60.0, protocol=None):
    """``(videos, schedule)`` for the fast paths: a stimulus set's study videos, or the thesis-like stand-in.

    Parameters
    ----------
    set_path : path-like, optional
        A stimulus set folder; None: :func:`thesis_like_videos` of ``duration_s`` seconds in a
        :class:`ProfileSet`.
    duration_s : float
        Video length without a set.
    protocol : Protocol, optional
        The design (default ``thesis2009``); without a set, its number of study videos.

    Returns
    -------
    (list of VideoProfile, callable)
        The study videos and ``schedule(run)`` (:func:`schedule_trials`).
    """
    protocol = protocol or read_protocol()
    if set_path is not None:
        sset = load_set(set_path)
        return set_profiles(sset), schedule_trials(sset, protocol=protocol)
    videos = thesis_like_videos(duration_s=duration_s, n_videos=protocol.study_videos)
    return videos, schedule_trials(ProfileSet(videos), protocol=protocol)
