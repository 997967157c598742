"""Showing one video: frame pacing, background decoding, drops, flips, key presses, tone onsets.

Timing model (all times from one :class:`study.interfaces.Clock`, session seconds):

- The first frame is flipped as soon as it is decoded; the time after that
  flip is the video's start ``start_s``, and ``video_t_s`` of anything is its
  session time minus ``start_s``.
- Frame ``i`` is due at ``start_s + i / fps`` (always from the one start
  time, so errors never accumulate into drift). The loop waits for it while
  polling the input every ``poll_interval_s`` (0.5 ms: a key press is
  stamped at most that late; on a virtual clock the loop jumps straight to
  the next due key or frame).
- If, when a frame is ready to be shown, the clock has already reached the
  next frame's time, the late frames are skipped (not shown late, which
  would shift the rest of the video) and a ``frame_drop`` row gives how many.
- Every flip is logged (``flip``, frame shown, its session time).
- Input never waits on drawing: the input source is read on every pass of
  the loop (after each flip, while waiting for a frame's time, while the
  decoder is behind) and once more after the last frame, so no key press
  is lost or left for the next screen. A marking key's ``key`` row carries
  its time and, in ``detail``, ``uncertainty_s=...`` (the press happened in
  ``[t_s - uncertainty_s, t_s]``) and the keyboard source; its ``frame`` is
  the frame on screen at ``t_s``. Other keys are ``key_other`` rows;
  presses stamped before the video's first flip are ``key_discarded``.
- Timing is accounted per trial (:func:`trial_timing`): frames shown and
  dropped, the largest lateness, and whether the trial passed
  :class:`TimingLimits` (default: at most 1 % of the frames dropped and no
  frame more than 2 frame periods late).

Frames are decoded in one background thread and composed (side-by-side, or
fused with flicker) and scaled to the window in another
(:class:`FrameSource`), a few frames ahead and on every CPU but one
(:func:`worker_cpus`), so the main thread only blits and flips (measured:
1.0-1.8 ms per 1920x1080 frame besides the present call, docs/study.md). When
decoding falls behind, the frames the player has already dropped are
skipped unseen (grabbed, not decoded into arrays or composed).
"""

from __future__ import annotations

import bisect
import math
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import cv2
import numpy as np

from wisar_common.errors import InputError
from stimuli.ir_input import iter_ir_frames
from wisar_common.formats.protocol import preset_targets
from study.forms import KeyInput
from study.interfaces import Clock, Display, Frames, KeySource, ToneSink

_END = object()


class FrameSource:
    """Decode a visible + IR video pair in one background thread and compose each frame in another.

    Parameters
    ----------
    visible_path, ir_path : path-like
    compose : callable (index, visible, ir) -> ndarray
        Builds the frame to show from frame ``index`` of both videos (BGR
        uint8, shapes as decoded); should return it scaled to the window.
    n_frames : int
        Frames to read (the manifest's count).
    ahead : int
        Frames decoded ahead of the one shown.
    grey_ir : bool
        Convert IR frames to (H, W) grey before ``compose``.
    reserve_cpu : bool
        Keep both threads off one CPU (:func:`worker_cpus`), so the presenting
        thread and the display server always find a core our own decoding is
        not using. Linux only (elsewhere, and on a one-CPU machine, it does
        nothing).

    Attributes
    ----------
    cpus : frozenset of int or None
        The CPUs the two threads run on (None: not restricted).
    """

    def __init__(self, visible_path: str | Path, ir_path: str | Path, *,
                 compose: Callable[[int, np.ndarray, np.ndarray], np.ndarray], n_frames: int,
                 ahead: int = 12, grey_ir: bool = True, reserve_cpu: bool = True) -> None:
        self._paths = (Path(visible_path), Path(ir_path))
        for p in self._paths:
            if not (p.is_file() or (p == self._paths[1] and p.is_dir())):  # IR may be a folder of frames
                raise InputError(f"{p}: video file not found; run 'wisar check' on the stimulus set")
        self._compose = compose
        self._n = int(n_frames)
        self._grey_ir = grey_ir
        self.ahead = max(1, int(ahead))
        self._q: queue.Queue = queue.Queue(maxsize=self.ahead)
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._next = 0
        self._want = 0  # the lowest frame the player still wants: frames below it are skipped, not composed
        self.skipped = 0
        self.cpus = worker_cpus() if reserve_cpu else None
        # two threads: decoding (OpenCV releases the GIL) and composing (fusion, scaling) overlap, on the
        # CPUs in self.cpus (on a 2-CPU machine they share one: about 8 ms per 1920x1080 + 640x512 frame)
        self._raw: queue.Queue = queue.Queue(maxsize=3)
        self._thread = threading.Thread(target=self._run, name="decode", daemon=True)
        self._composer = threading.Thread(target=self._run_compose, name="compose", daemon=True)
        self._thread.start()
        self._composer.start()

    def _put(self, item, q: queue.Queue | None = None) -> bool:
        q = self._q if q is None else q
        while not self._stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def _pin(self) -> None:
        if self.cpus is None:
            return
        try:
            os.sched_setaffinity(0, self.cpus)  # pid 0: this thread only (and the threads it starts)
        except OSError:  # a sandbox that forbids it: run unrestricted rather than fail the trial
            self.cpus = None
            return
        # OpenCV's own worker threads (resize, remap) were likely started unpinned, by the main thread:
        # asking for one per allowed CPU makes OpenCV start them anew from the thread that calls next
        # (a pinned one, so they inherit its CPUs; one CPU: no worker threads, the calling thread works)
        cv2.setNumThreads(len(self.cpus))

    def _run_compose(self) -> None:
        try:
            self._pin()
            while not self._stop.is_set():
                try:
                    item = self._raw.get(timeout=0.05)
                except queue.Empty:
                    continue
                if item is _END:
                    return
                i, vis, ir = item
                if i < self._want:  # dropped by the player while it waited here
                    self.skipped += 1
                    continue
                if not self._put((i, self._compose(i, vis, ir))):
                    return
        except BaseException as exc:  # handed to the main thread by get()
            self.error = exc
        finally:
            self._put(_END)

    def _run(self) -> None:
        caps, ir_frames = [], None
        try:
            self._pin()  # before opening the decoder, so the threads FFmpeg starts inherit it
            from stimuli.video import open_capture

            caps.append(open_capture(self._paths[0])[0])  # a video file or a folder of numbered frames
            ir_frames = iter_ir_frames(self._paths[1])  # 8-bit video, 16-bit video or a folder of frames, as recorded
            for p, c in zip(self._paths, caps):
                if not c.isOpened():
                    raise InputError(f"{p}: OpenCV cannot open this video")
            for i in range(self._n):
                if self._stop.is_set():
                    return
                if i < self._want:
                    # the player has dropped this frame already: advance both videos without decoding
                    # the picture into an array (grab) or composing it, so a decoder that fell behind
                    # catches up instead of composing frames nobody will see
                    # (the IR source may be a frame folder or 16-bit video read through iter_ir_frames:
                    # its frame is read and discarded, which at IR sizes is cheap)
                    if not caps[0].grab() or next(ir_frames, None) is None:
                        break
                    self.skipped += 1
                    continue
                ok_v, vis = caps[0].read()
                ir = next(ir_frames, None)
                if not ok_v or ir is None:
                    break  # shorter than the manifest says: end here (wisar check reports it)
                if self._grey_ir and ir.ndim == 3:
                    ir = cv2.cvtColor(ir, cv2.COLOR_BGR2GRAY)
                if not self._put((i, vis, ir), self._raw):
                    return
        except BaseException as exc:  # handed to the main thread by get()
            self.error = exc
        finally:
            for c in caps:
                c.release()
            if ir_frames is not None:
                ir_frames.close()
            self._put(_END, self._raw)

    def get(self, index: int) -> np.ndarray | None:
        """Frame ``index`` (frames before it are discarded); None past the end of the video."""
        self._want = max(self._want, int(index))
        while True:
            item = self._q.get()
            if item is _END:
                self._q.put(_END)
                if self.error is not None:
                    raise self.error
                return None
            i, frame = item
            if i >= index:
                self._next = i + 1
                return frame

    def skip_to(self, index: int) -> None:
        """Tell the decoder that frames before ``index`` will not be shown (it skips composing them)."""
        self._want = max(self._want, int(index))

    def ready(self) -> bool:
        """True when a decoded frame (or the end) is waiting, so :meth:`get` will not block."""
        return not self._q.empty()

    def filled(self) -> bool:
        """True when the frames ahead are all composed (or the video ended, or a thread stopped).

        The player waits for this before the first flip (its pre-roll), so a
        video starts with :attr:`ahead` frames of lead instead of one.
        """
        return self._q.full() or not (self._thread.is_alive() and self._composer.is_alive())

    def close(self) -> None:
        self._stop.set()
        for q in (self._q, self._raw):
            while True:
                try:
                    q.get_nowait()
                except queue.Empty:
                    break
        self._thread.join(timeout=2.0)
        self._composer.join(timeout=2.0)


def worker_cpus() -> frozenset[int] | None:
    """The CPUs for the decoding and composing threads: all this process may use but the lowest one.

    Measured in a real 1920x1080 window (Xvfb, 2 cores, the 1920x1080 +
    640x512 pair, 5 runs, docs/study.md "Timing"): with the threads free to
    use both cores, a present call now and then waited for a core (p99
    over 10 ms in 2 of 5 runs, against at most 4.3 ms pinned) and the
    flip-interval SD was 1.48x the bare loop's; pinned, 1.00x. Returns
    None where it cannot apply: no ``os.sched_setaffinity`` (not Linux) or
    a single CPU.
    """
    if not hasattr(os, "sched_getaffinity"):
        return None
    cpus = os.sched_getaffinity(0)
    if len(cpus) < 2:
        return None
    return frozenset(cpus - {min(cpus)})


def wait_for(clock, target_s: float, *, poll: Callable[[float], bool], poll_interval_s: float = 0.0005,
             next_due_s: Callable[[], float | None] = lambda: None) -> bool:
    """Wait until session time ``target_s``, calling ``poll(now)`` about every ``poll_interval_s`` meanwhile.

    The presentation loop's one wait (the benchmark's bare loop uses it too,
    so the two are compared on the same waiting). Between polls the thread
    sleeps in ``time.sleep``; only the last step, when the target is less
    than one poll interval away, goes through ``clock.sleep_until`` and so
    spins its last fraction of a millisecond (:class:`study.clock.RealClock`
    ``spin_s``) for a precise wake-up. Spinning at every poll instead (as
    this loop once did) held the GIL and a core for 40 % of every wait: on a
    loaded machine that is CPU the decoding threads and the X server lack.
    A virtual clock jumps straight to the target or to ``next_due_s()``
    (the next scripted key press), whichever is first.

    Parameters
    ----------
    clock : study.clock.Clock
    target_s : float
        Session seconds.
    poll : callable(now_s) -> bool
        Reads the input; returning False stops the wait (e.g. the abort key).
    poll_interval_s : float
        Seconds between polls on a real clock.
    next_due_s : callable() -> float or None

    Returns
    -------
    bool
        True when ``target_s`` was reached, False when ``poll`` stopped the wait.
    """
    virtual = getattr(clock, "name", "") == "virtual"
    while True:
        now = clock.now()
        if now >= target_s:
            return True
        if not poll(now):
            return False
        due = next_due_s()
        if virtual:
            clock.sleep_until(due if due is not None and now < due < target_s else target_s)
        elif due is not None and now < due < min(target_s, now + poll_interval_s):
            clock.sleep_until(due)
        elif target_s - now <= poll_interval_s:
            clock.sleep_until(target_s)  # the last step: sleep, then spin to the target
        else:  # not past the start of the last step: a late wake-up there still leaves the spin to the target
            time.sleep(min(poll_interval_s, target_s - now - poll_interval_s))


@dataclass
class PlaybackResult:
    """What happened while one video was shown.

    Attributes
    ----------
    start_s, end_s : float
        Session times of the first flip and of the end of the last frame.
    frames_shown, frames_dropped : int
    flips : list of (frame, t_s)
    keys : list of (t_s, key, frame)
        Marking key presses (the protocol's ``[[targets]]`` keys) and the frame on screen at each.
    discarded : list of (t_s, key)
        Presses stamped before the first flip (not counted).
    timing : dict
        :func:`trial_timing` of a video played to its end (empty if aborted).
    tone_onsets : list of (pitch, t_s)
    aborted : bool
        The experimenter pressed the abort key (or closed the window).
    """

    start_s: float = math.nan
    end_s: float = math.nan
    frames_shown: int = 0
    frames_dropped: int = 0
    flips: list = field(default_factory=list)
    keys: list = field(default_factory=list)
    tone_onsets: list = field(default_factory=list)
    aborted: bool = False
    discarded: list = field(default_factory=list)
    timing: dict = field(default_factory=dict)


def play_video(**options) -> "PlaybackResult":
    """Show a video (see :func:`_play_video` for the parameters), with a short GIL switch interval.

    While playing, Python's thread switch interval is lowered from 5 ms to
    0.2 ms so the decoding thread cannot keep the main thread from its flip
    for long; it is restored afterwards.
    """
    old = sys.getswitchinterval()
    sys.setswitchinterval(min(old, 0.0002))
    try:
        return _play_video(**options)
    finally:
        sys.setswitchinterval(old)


def key_detail(k: KeyInput) -> str:
    """The ``detail`` of a key row: ``uncertainty_s=<s> source=<name>`` (docs/study.md, "Key times")."""
    unc = k.uncertainty_s
    return f"uncertainty_s={unc:.6f} source={k.source or 'unknown'}" if math.isfinite(unc) else \
        f"uncertainty_s=inf source={k.source or 'unknown'}"


def _play_video(*, display: Display, clock: Clock, keys: KeySource, frames: Frames, fps: float, n_frames: int,
               log: Callable[[dict], None], sink: ToneSink | None = None, tones: Sequence[Mapping] = (),
               confirmations: Mapping[str, str] | None = None, confirmation_s: float = 1.0,
               poll_interval_s: float = 0.0005, limits: "TimingLimits | None" = None,
               abort_keys: Sequence[str] | None = None,
               on_start: Callable[[float], None] | None = None, screenshot_name: str | None = None,
               log_flips: bool = True, marking_keys: Sequence[str] | None = None,
               preroll_s: float = 1.0) -> PlaybackResult:
    """Show ``n_frames`` frames at ``fps`` from one start time, logging flips, drops, keys and tones.

    Parameters
    ----------
    display : study.interfaces.Display
    clock : study.interfaces.Clock
    keys : study.interfaces.KeySource
    frames : study.interfaces.Frames
        A :class:`FrameSource` (or the rig check's test pattern); yields BGR frames: window-sized, or fitted to ``display.video_area``
        (``study.display.fit_frame``; the confirmation then goes under them).
    fps : float
    n_frames : int
    log : callable(dict)
        Receives one dict per event with ``t_s, event, frame, video_t_s,
        key, detail`` (the caller adds phase/trial/... and writes events.csv).
    sink : study.interfaces.ToneSink or None
        ``schedule_trial(tones, video_start_s)`` is called right after the
        first flip; its ``poll_onsets()`` are logged as ``tone_onset``.
    tones : sequence of {"onset_s", "pitch"}
    confirmation_s : float
        How long the confirmation text stays at the bottom, seconds.
    on_start : callable(start_s) or None
        Called right after the first flip (the scripted input uses it to
        place its key presses on the video's time line).
    screenshot_name : str or None
        Save a screenshot of the first frame under this name, and one with
        the confirmation text under ``<name>_confirmation``.
    limits : TimingLimits or None
        When the trial counts as past its timing limits (default :class:`TimingLimits`).
    confirmations : mapping of str to str, optional
        Marking key -> the text shown after it; ``marking_keys``: the keys logged as ``key`` rows
        (others: ``key_other``); ``abort_keys``: what stops the video. The protocol's
        (``Protocol.targets``); None: the preset ``thesis2009``'s ('z', 'x', '/'; Ctrl+Shift+Q, quit).
    preroll_s : float
        On a real clock, wait at most this long before the first flip for
        ``frames`` to fill its queue (``frames.filled()``), so the video
        starts with its decoding lead and a loaded machine does not drop the
        first frames while the threads warm up. Keys pressed meanwhile are
        logged as ``key_discarded`` (the video is not on screen yet); the
        abort key still stops it.

    Returns
    -------
    PlaybackResult
    """
    res = PlaybackResult()
    limits = limits or TimingLimits()
    preset = preset_targets()
    confirmations = preset.confirmations if confirmations is None else confirmations
    marking_keys = preset.marking_keys if marking_keys is None else marking_keys
    abort_keys = preset.abort_keys if abort_keys is None else abort_keys
    fps = float(fps)
    virtual = getattr(clock, "name", "") == "virtual"
    frame = frames.get(0)
    if frame is None:
        raise InputError("the video has no frames; run 'wisar check' on the stimulus set")
    confirm_text: str | None = None
    confirm_until = -math.inf
    shown = 0
    shot_confirm = False

    def emit(event: str, t_s: float, **kw) -> None:
        row = {"t_s": t_s, "event": event}
        row.update(kw)
        log(row)

    def handle_tones() -> None:
        if sink is not None:
            for pitch, onset_s in sink.poll_onsets():
                res.tone_onsets.append((pitch, onset_s))
                emit("tone_onset", onset_s, video_t_s=onset_s - res.start_s, detail=pitch)

    flip_times: list[float] = []
    flip_frames: list[int] = []

    def frame_at(t_s: float) -> int:
        """The frame on screen at session time ``t_s`` (the last flip at or before it)."""
        j = bisect.bisect_right(flip_times, t_s) - 1
        return flip_frames[j] if j >= 0 else 0

    def handle_input(now: float) -> None:
        nonlocal confirm_text, confirm_until
        handle_tones()  # onsets up to now first, so rows stay in time order
        for k in keys.poll(now):
            if k.key in abort_keys:
                res.aborted = True
                return
            vt = k.t_s - res.start_s
            if k.t_s < res.start_s:  # pressed before the video was on screen: it does not mark anything
                res.discarded.append((k.t_s, k.key))
                emit("key_discarded", k.t_s, video_t_s=vt, key=k.key,
                     detail=f"before the video's first frame; {key_detail(k)}")
                continue
            f = frame_at(k.t_s)
            if k.key not in marking_keys:
                emit("key_other", k.t_s, frame=f, video_t_s=vt, key=k.key, detail=key_detail(k))
                continue
            res.keys.append((k.t_s, k.key, f))
            emit("key", k.t_s, frame=f, video_t_s=vt, key=k.key, detail=key_detail(k))
            if k.key in confirmations:
                confirm_text = confirmations[k.key]
                confirm_until = k.t_s + confirmation_s

    def wait_until(target: float) -> None:
        def poll(now: float) -> bool:
            handle_input(now)
            return not res.aborted

        if wait_for(clock, target, poll=poll, poll_interval_s=poll_interval_s, next_due_s=keys.next_due_s):
            # tones up to now are logged before the flip (rows stay in time
            # order); keys due exactly at a flip are read after it: frame i
            # is on screen during [start + i / fps, start + (i + 1) / fps)
            handle_tones()

    # pre-roll: let the decoder and the composer get their lead before the video's clock starts
    filled = None if virtual else getattr(frames, "filled", None)
    if filled is not None:
        give_up = clock.now() + float(preroll_s)
        while not filled() and clock.now() < give_up and not res.aborted:
            for k in keys.poll(clock.now()):
                if k.key in abort_keys:
                    res.aborted = True  # the first frame is still shown once; the loop below then ends
                    break
                res.discarded.append((k.t_s, k.key))
                emit("key_discarded", k.t_s, key=k.key, detail=f"before the video's first frame; {key_detail(k)}")
            time.sleep(poll_interval_s)

    # first frame: shown as soon as it is ready; its flip defines the start
    display.draw_frame(frame)
    display.flip()
    res.start_s = clock.now()
    emit("video_start", res.start_s, frame=0, video_t_s=0.0)
    if log_flips:
        emit("flip", res.start_s, frame=0, video_t_s=0.0)
    res.flips.append((0, res.start_s))
    flip_times.append(res.start_s)
    flip_frames.append(0)
    res.frames_shown = 1
    if screenshot_name:
        display.screenshot(screenshot_name)
    if on_start is not None:
        on_start(res.start_s)
    if sink is not None:
        sink.schedule_trial(list(tones), res.start_s)

    ready = None if virtual else getattr(frames, "ready", None)
    i = 1
    while i < n_frames and not res.aborted:
        handle_input(clock.now())  # every pass reads the input, whether or not a frame is due
        if res.aborted:
            break
        if ready is not None:
            skip_to = getattr(frames, "skip_to", None)
            while not ready() and not res.aborted:  # decoding fell behind: keep reading keys meanwhile
                now = clock.now()
                handle_input(now)
                if skip_to is not None:  # frames whose time has passed will be dropped: do not compose them
                    skip_to(min(int(math.floor((now - res.start_s) * fps + 1e-9)), n_frames - 1))
                time.sleep(poll_interval_s)
            if res.aborted:
                break
        frame = frames.get(i)
        if frame is None:
            break
        now = clock.now()
        due = int(math.floor((now - res.start_s) * fps + 1e-9))
        if due > i and i < n_frames - 1:
            # frame i's slot has passed: skip to the frame due now rather than show the rest late
            target_i = min(due, n_frames - 1)
            emit("frame_drop", now, frame=target_i, video_t_s=now - res.start_s, detail=str(target_i - i))
            res.frames_dropped += target_i - i
            frame = frames.get(target_i)
            if frame is None:
                break
            i = target_i
        # draw into the back buffer now; at the frame's time only the flip is left
        show_confirm = confirm_text if clock.now() < confirm_until else None
        display.draw_frame(frame, confirmation=show_confirm)
        wait_until(res.start_s + i / fps)
        if res.aborted:
            break
        display.flip()
        t = clock.now()
        shown = i
        flip_times.append(t)
        flip_frames.append(i)
        res.flips.append((i, t))
        res.frames_shown += 1
        if log_flips:
            emit("flip", t, frame=i, video_t_s=t - res.start_s)
        if show_confirm and screenshot_name and not shot_confirm:
            display.screenshot(f"{screenshot_name}_confirmation")
            shot_confirm = True
        i += 1
    if not res.aborted:
        wait_until(res.start_s + n_frames / fps)  # the last frame's full duration
    if not res.aborted:
        handle_input(clock.now())  # presses up to the end belong to this video, not to the next screen
    res.end_s = clock.now()
    if not res.aborted:
        res.timing = trial_timing(res, fps=fps, n_frames=n_frames, limits=limits)
        emit("video_end", res.end_s, frame=shown, video_t_s=res.end_s - res.start_s,
             detail=f"shown={res.frames_shown} dropped={res.frames_dropped} "
                    f"late_max_ms={res.timing['late_max_ms']:.2f} timing_ok={int(res.timing['timing_ok'])}")
        if not res.timing["timing_ok"]:
            emit("timing_failed", res.end_s, frame=shown, video_t_s=res.end_s - res.start_s,
                 detail="; ".join(res.timing["failed"]))
    return res


@dataclass(frozen=True)
class TimingLimits:
    """When a trial's presentation timing counts as failed (docs/study.md, "Timing").

    Attributes
    ----------
    max_dropped_fraction : float
        Largest fraction of the video's frames that may be dropped (0.01 = 1 %).
    max_late_periods : float
        Largest lateness of any shown frame's flip, in frame periods (2).
    """

    max_dropped_fraction: float = 0.01
    max_late_periods: float = 2.0


def trial_timing(result: "PlaybackResult", *, fps: float, n_frames: int,
                 limits: TimingLimits = TimingLimits()) -> dict:
    """Frames shown and dropped, largest lateness, and which :class:`TimingLimits` failed and by how much.

    Returns
    -------
    dict
        ``frames_shown``, ``frames_dropped``, ``dropped_fraction``,
        ``late_max_ms`` (largest flip time minus ``start + frame / fps``),
        ``timing_ok`` (bool) and ``failed`` (one sentence per failed limit,
        saying the limit and the measured value).
    """
    flips = np.array(result.flips, dtype=float).reshape(-1, 2)
    late_ms = ((flips[:, 1] - (result.start_s + flips[:, 0] / fps)) * 1e3) if len(flips) else np.zeros(1)
    late_max = float(late_ms.max())
    frac = result.frames_dropped / max(1, int(n_frames))
    failed = []
    if frac > limits.max_dropped_fraction:
        failed.append(f"dropped frames {result.frames_dropped} of {n_frames} = {100 * frac:.1f} % > limit "
                      f"{100 * limits.max_dropped_fraction:g} % (by {100 * (frac - limits.max_dropped_fraction):.1f} "
                      f"points)")
    limit_ms = limits.max_late_periods * 1e3 / fps
    if late_max > limit_ms:
        failed.append(f"max lateness {late_max:.1f} ms > limit {limit_ms:.1f} ms ({limits.max_late_periods:g} "
                      f"frame periods; by {late_max - limit_ms:.1f} ms)")
    return {"frames_shown": int(result.frames_shown), "frames_dropped": int(result.frames_dropped),
            "dropped_fraction": float(frac), "late_max_ms": late_max, "timing_ok": not failed, "failed": failed}


def flip_stats(result: PlaybackResult, *, fps: float) -> dict:
    """Timing of one playback: dropped frames, flip-interval spread, lateness against the schedule.

    Returns
    -------
    dict
        ``frames_shown``, ``frames_dropped``, ``interval_mean_ms``,
        ``interval_sd_ms`` (sample SD of the intervals between consecutive
        flips of consecutive frames), ``interval_max_ms``, ``late_median_ms``
        ``late_p99_ms``, ``late_max_ms`` (flip time minus ``start + frame / fps``).
    """
    flips = np.array(result.flips, dtype=float).reshape(-1, 2)
    frames, t = flips[:, 0], flips[:, 1]
    consecutive = np.diff(frames) == 1
    iv = np.diff(t)[consecutive] * 1e3
    late = (t - (result.start_s + frames / fps)) * 1e3
    return {"frames_shown": int(result.frames_shown), "frames_dropped": int(result.frames_dropped),
            "fps": float(fps),
            "interval_mean_ms": float(iv.mean()) if iv.size else float("nan"),
            "interval_sd_ms": float(iv.std(ddof=1)) if iv.size > 1 else float("nan"),
            "interval_max_ms": float(iv.max()) if iv.size else float("nan"),
            "late_median_ms": float(np.median(late)), "late_p99_ms": float(np.percentile(late, 99)),
            "late_max_ms": float(late.max())}
