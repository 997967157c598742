"""The pre-session rig check (``wisar run --check``): frame timing on this display and both tones.

:func:`rig_check` plays a few seconds of video through the session's own
presentation loop (:func:`study.presentation.play_video`): the first study
video of a stimulus set in the combined display exactly as a session shows
it (:mod:`study.composer`), or :class:`PatternFrames` without a set; then
measures the flips (:func:`study.presentation.flip_stats`) while the high
and the low tone play through the session's audio stream, in turn every
0.6 s (:func:`check_tones`: the stream's load on the machine is part of
what is measured, as in a session), and names each limit that failed (:func:`rig_failures`; docs/study.md, "Timing").
The keys are the protocol's (``[[targets]]`` marking keys and their confirmations, ``[keys]`` abort),
so the experimenter tries on this keyboard the keys the participant will press.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np

from wisar_common.formats.calibration import load_calibration
from wisar_common.formats.protocol import preset_targets
from wisar_common.formats.protocol_screens import Targets
from stimuli.fusion import Flicker, FramePipeline
from stimuli.stimulus_set import load_set
from study.agents import KeyboardSource
from study.audio import open_sink, wait_for_tones
from study.clock import RealClock
from study.composer import combined_settings, frame_composer
from study.display import Display, describe_display
from study.forms import TextScreen
from study.interfaces import Clock
from study.presentation import FrameSource, TimingLimits, flip_stats, play_video


class PatternFrames:
    """A moving test pattern in place of a :class:`FrameSource` (the rig check without a stimulus set)."""

    def __init__(self, window_size: tuple[int, int], *, n_frames: int) -> None:
        self._size = window_size
        self._n = n_frames

    def get(self, index: int) -> np.ndarray | None:
        if index >= self._n:
            return None
        w, h = self._size
        img = np.full((h, w, 3), 40, np.uint8)
        x = int((index * 8) % w)
        img[:, max(0, x - 20):x + 20] = 230  # a bar sweeping right: judder is easy to see
        cv2.putText(img, f"frame {index}", (20, h // 2), cv2.FONT_HERSHEY_SIMPLEX, 1.5, (255, 255, 255), 2)
        return img

    def close(self) -> None:
        pass


#: Rig check limits (docs/study.md, "Timing"): no dropped frame, flip-interval SD at most 1 ms.
RIG_MAX_DROPPED = 0
RIG_MAX_INTERVAL_SD_MS = 1.0


def rig_failures(stats: dict, tone: dict | None, *, fps: float) -> list[str]:
    """One sentence per rig-check limit that failed, naming the limit and by how much it was missed."""
    failed = []
    if stats["frames_dropped"] > RIG_MAX_DROPPED:
        failed.append(f"dropped frames: {stats['frames_dropped']} > limit {RIG_MAX_DROPPED} "
                      f"(by {stats['frames_dropped'] - RIG_MAX_DROPPED})")
    sd = stats["interval_sd_ms"]
    if not (sd <= RIG_MAX_INTERVAL_SD_MS):
        failed.append(f"flip interval SD: {sd:.2f} ms > limit {RIG_MAX_INTERVAL_SD_MS:g} ms "
                      f"(by {sd - RIG_MAX_INTERVAL_SD_MS:.2f} ms)" if math.isfinite(sd) else
                      "flip interval SD: not measurable (fewer than 3 frames shown)")
    late_limit = TimingLimits().max_late_periods * 1e3 / fps
    if stats["late_max_ms"] > late_limit:
        failed.append(f"max lateness: {stats['late_max_ms']:.1f} ms > limit {late_limit:.1f} ms "
                      f"(by {stats['late_max_ms'] - late_limit:.1f} ms)")
    if tone is not None and tone.get("missing"):
        failed.append(f"tones: {tone['missing']} did not play")
    return failed


def _tones_line(tone: dict) -> str:
    played = tone["tones"]
    pitches = ", ".join(f"{p} {f:g} Hz" for p, f in dict.fromkeys((t["pitch"], t["frequency_hz"]) for t in played))
    err = max((abs(t["error_ms"]) for t in played), default=math.nan)
    return (f"{len(played)} played during the video ({pitches}), onset error at most {err:.1f} ms"
            + (f"; MISSING {', '.join(tone['missing'])}" if tone["missing"] else ""))


def check_tones(video_s: float, *, gap_s: float = 0.6) -> list[dict]:
    """The rig check's tones: high and low in turn every ``gap_s`` seconds through a ``video_s`` video
    (at least one of each), ``{"onset_s", "pitch"}`` as a trial's schedule."""
    n = max(2, int((video_s - 0.5) // gap_s))
    return [{"onset_s": 0.2 + i * gap_s, "pitch": ("high", "low")[i % 2]} for i in range(n)]


def rig_check(*, set_path: str | Path | None = None, fullscreen: bool = False,
              window_size: tuple[int, int] = (1280, 720), audio: str = "auto", seconds: float = 5.0,
              clock: Clock | None = None,
              screen_size: tuple[int, int] = (1920, 1080), targets: Targets | None = None) -> dict:
    """The pre-session rig check (``wisar run --check``).

    Shows ``seconds`` of video at its frame rate on this display (the first
    study video of ``set_path`` in the combined display, or a test pattern
    at 30 fps) while the high and the low tone play through the session's
    audio path (:func:`check_tones`), measures the flip timing and the tones'
    onsets, and shows the numbers on screen. A press of a marking key of ``targets`` (the protocol's
    ``[[targets]]``; None: the preset's) shows its confirmation as in a session, and is reported; its
    abort chord (``[keys]``) ends the video.

    Returns
    -------
    dict
        :func:`flip_stats` fields, ``display`` (driver, size), ``audio`` (the
        :func:`study.audio.wait_for_tones` report of the tones played during the video, or None for
        ``none``), and
        ``keys`` (the marking keys pressed during the video: ``{"key", "kind", "video_t_s"}``; also
        on screen), ``aborted`` (the abort chord ended the video),
        ``failed`` (one sentence per failed limit: which limit, the measured
        value, by how much; also on screen), ``limits`` and ``ok`` (nothing
        failed: no dropped frame, flip-interval SD <= 1 ms, no frame more
        than 2 periods late, every tone played).
    """
    clock = clock or RealClock()
    targets = preset_targets() if targets is None else targets
    display = Display(size=window_size, fullscreen=fullscreen, screen_size=screen_size)
    try:
        if set_path is not None:
            sset = load_set(set_path)
            video = sset.study_videos[0] if sset.study_videos else sset.videos[0]
            study = combined_settings(sset)  # what a session without fusion options shows
            pipe = FramePipeline(load_calibration(sset.calibration), threshold=study.threshold,
                                 alpha=study.alpha, hue_deg=study.hue_deg, ir_input=sset.ir_input_settings())
            fps = video.fps
            n = min(video.frames, int(round(seconds * fps)))
            frames = FrameSource(video.visible, video.ir, n_frames=n,
                                 compose=frame_composer("combined", pipe,
                                                        Flicker(study.flicker_on_s, study.flicker_off_s),
                                                        fps=fps, size=display.video_area, fit_only=True))
            source_name = f"{video.id} (combined)"
        else:
            fps = 30.0
            n = int(round(seconds * fps))
            frames = PatternFrames(display.size, n_frames=n)
            source_name = "test pattern"
        keys = KeyboardSource(display)
        # the tones play during the video, as in a session: the audio stream's load is in the timing measured
        sink = open_sink(audio, now=clock.now)
        tones = check_tones(n / fps)
        pressed: list[dict] = []
        kind_of = targets.kind_of_key
        try:
            sink.start()
            res = play_video(display=display, clock=clock, keys=keys, frames=frames, fps=fps, n_frames=n,
                             log=lambda row: pressed.append({"key": row["key"], "kind": kind_of[row["key"]],
                                                             "video_t_s": row["video_t_s"]})
                             if row["event"] == "key" else None, sink=sink, tones=tones,
                             confirmations=targets.confirmations, marking_keys=targets.marking_keys,
                             abort_keys=targets.abort_keys)
            tone = None
            if audio != "none":
                scheduled = [(p, res.start_s + t) for t, p in sorted((d["onset_s"], d["pitch"]) for d in tones)]
                tone = wait_for_tones(sink, scheduled, res.tone_onsets, now=clock.now)
        finally:
            frames.close()
            sink.close()
        stats = flip_stats(res, fps=fps)
        stats.update({"source": source_name, "display": describe_display(display)})
        stats["audio"] = tone
        stats["keys"] = pressed
        stats["aborted"] = bool(res.aborted)
        if tone is not None:  # the tones that sounded while the video was on screen (all of them)
            tone["during_video"] = sum(res.start_s <= t["logged_s"] <= res.end_s for t in tone["tones"])
        failed = rig_failures(stats, tone, fps=fps)
        if set_path is not None:  # a threshold that shows nothing, or the background, fails the check too
            from stimuli.check import threshold_tallies

            failed += [f"threshold of video {vid}: {w}" for vid, t in threshold_tallies(set_path) for w in t.warnings()]
        stats["failed"] = failed
        stats["limits"] = {"max_frames_dropped": RIG_MAX_DROPPED, "max_interval_sd_ms": RIG_MAX_INTERVAL_SD_MS,
                           "max_late_ms": TimingLimits().max_late_periods * 1e3 / fps}
        stats["ok"] = not failed
        lines = (f"Video: {source_name}, {stats['frames_shown']} frames at {fps:g} fps, "
                 f"{stats['frames_dropped']} dropped.",
                 f"Flip interval: mean {stats['interval_mean_ms']:.2f} ms, SD {stats['interval_sd_ms']:.3f} ms, "
                 f"max {stats['interval_max_ms']:.2f} ms.",
                 "Tones: " + ("none (--audio none)" if tone is None else _tones_line(tone)),
                 "Keys: " + (", ".join(f"{p['key']} ({p['kind']})" for p in pressed) or "no marking key pressed")
                 + (f"; the video was stopped with {targets.abort}" if res.aborted else ""),
                 f"Lateness: median {stats['late_median_ms']:.2f} ms, max {stats['late_max_ms']:.2f} ms.") + \
            (("RIG OK",) if stats["ok"] else
             tuple(f"FAILED: {f}" for f in failed) + ("RIG NOT OK: see docs/study.md, 'Timing'",))
        screen = TextScreen("rig_check", "Rig check", lines, hint="Press the space bar to close.")
        display.draw_form(screen.view())
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not any(screen.handle(k) for k in keys.poll(clock.now())):
            time.sleep(0.01)
            if display.driver == "dummy":
                break
        return stats
    finally:
        display.close()
