"""Pairing the two live streams in time, counting what was shown, and estimating the IR lag live.

Conventions
-----------
Every frame carries its arrival stamp (``time.monotonic()``, seconds). ``lag_s`` is how much later
the IR stream delivers a moment than the visible stream does: the IR frame of the moment the visible
frame arriving at ``t`` shows arrives at ``t + lag_s`` (positive: the IR is late, as the thesis'
camera was).

The lag estimate is the method of ``wisar sync`` (:mod:`stimuli.sync`): the two streams' global
image motion (phase correlation of consecutive frames) cross-correlated over the last
``window_s`` seconds, over offsets of at most ``max_lag_s``; the frames' own arrival stamps give
the time base.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from wisar_common.errors import InputError
from stimuli.sync import MotionSignal, SyncConfig, _analysis_size, estimate_offset


def pair_indices(visible_stamps_s: np.ndarray, ir_stamps_s: np.ndarray, lag_s: float, *,
                 visible_stopped: bool = False, ir_stopped: bool = False) -> tuple[int, int]:
    """The newest pair of frames that show one moment: positions in the two stamp arrays.

    Parameters
    ----------
    visible_stamps_s, ir_stamps_s : array_like, (N,), (M,)
        Arrival stamps of the frames kept, oldest first, seconds (both non-empty).
    lag_s : float
        The IR lag (module docstring).
    visible_stopped, ir_stopped : bool
        A stopped stream's last frame is shown frozen and does not hold the other back.

    Returns
    -------
    (i, j) : int
        The moment shown is ``T = min(newest visible stamp, newest IR stamp - lag_s)`` (the newest
        moment both streams have delivered); ``i`` is the visible frame nearest ``T``, ``j`` the IR
        frame nearest ``T + lag_s``.
    """
    v = np.asarray(visible_stamps_s, float)
    r = np.asarray(ir_stamps_s, float)
    if len(v) == 0 or len(r) == 0:
        raise ValueError(f"both streams need a frame to pair, got {len(v)} visible and {len(r)} IR stamps")
    if ir_stopped and not visible_stopped:
        return len(v) - 1, len(r) - 1
    if visible_stopped and not ir_stopped:
        return len(v) - 1, len(r) - 1
    t = min(v[-1], r[-1] - lag_s)
    return _nearest(v, t), _nearest(r, t + lag_s)


def _nearest(stamps: np.ndarray, t: float) -> int:
    k = int(np.searchsorted(stamps, t))
    if k <= 0:
        return 0
    if k >= len(stamps):
        return len(stamps) - 1
    return k if stamps[k] - t < t - stamps[k - 1] else k - 1


@dataclass
class StreamCounts:
    """What became of one stream's frames on screen.

    Attributes
    ----------
    shown : int
        Distinct frames that reached the screen (a frozen frame counts once).
    latencies_s : list of float
        For each shown frame, arrival to the flip that first showed it, seconds.
    """

    shown: int = 0
    latencies_s: list = field(default_factory=list)
    #: (arrival of the frame shown, frames passed over just before it): where the skipped frames fall
    gaps: list = field(default_factory=list)
    #: arrival of the first frame shown (None before it)
    first_stamp_s: float | None = None
    _last: int = -1

    def showed(self, index: int, stamp_s: float, flip_s: float) -> None:
        """Record that the frame ``index`` (arrival ``stamp_s``) was on the flip at ``flip_s``."""
        if index > self._last:
            if self.first_stamp_s is None:
                self.first_stamp_s = stamp_s
            elif index > self._last + 1:
                self.gaps.append((stamp_s, index - self._last - 1))
            self._last = index
            self.shown += 1
            self.latencies_s.append(flip_s - stamp_s)

    def skipped_after_start(self, start_s: float = 1.0) -> int | None:
        """Frames passed over between shown frames that arrived more than ``start_s`` after the first one shown.

        A stream's decoder hands over what it buffered while it connected in one burst, of which only the
        newest can be live; this counts the frames skipped once the stream runs steadily (None before any).
        """
        if self.first_stamp_s is None:
            return None
        return int(sum(n for stamp, n in self.gaps if stamp > self.first_stamp_s + start_s))

    def latency_ms(self) -> dict:
        """``{"median", "p95"}`` of the capture-to-screen latency, milliseconds (None before any frame)."""
        if not self.latencies_s:
            return {"median": None, "p95": None}
        a = np.asarray(self.latencies_s) * 1000.0
        return {"median": round(float(np.median(a)), 2), "p95": round(float(np.percentile(a, 95)), 2)}


# ---------------------------------------------------------------------------------------------- the lag


@dataclass(frozen=True)
class StampedMotion(MotionSignal):
    """A :class:`~stimuli.sync.MotionSignal` whose frames have arrival stamps instead of a fixed rate.

    ``times_s`` (N,) are the frames' times minus the first (seconds, :meth:`MotionTrack.signal`);
    :meth:`velocity` puts each shift at the midpoint of its two frames' times and divides it by
    their interval, so a frame that never arrived keeps its place in time.
    """

    times_s: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def velocity(self) -> tuple[np.ndarray, np.ndarray]:
        t = 0.5 * (self.times_s[1:] + self.times_s[:-1])
        dt = np.maximum(np.diff(self.times_s), 1e-4)
        return t, self.shift_px / dt[:, None]


class MotionTrack:
    """The global image motion of one stream, frame by frame as it arrives (``wisar sync``'s measure).

    :meth:`add` (on the reader thread) phase-correlates the frame with the previous one at about
    ``analysis_width_px`` wide (a shift across a gap in the indices is spread over the gap's frames
    by :class:`StampedMotion`'s times); :meth:`signal` gives the last ``window_s`` seconds as a
    :class:`StampedMotion`.
    """

    def __init__(self, *, window_s: float = 12.0, analysis_width_px: int = 200, min_response: float = 0.02) -> None:
        self.window_s = float(window_s)
        self.analysis_width_px = int(analysis_width_px)
        self.min_response = float(min_response)
        self._lock = threading.Lock()
        self._rows: deque = deque()  # (stamp_s, dx, dy, response): the shift from the previous frame
        self._prev: np.ndarray | None = None
        self._window = None
        self._asize = None
        self._scale = 1.0
        self.size: tuple[int, int] | None = None

    def add(self, image: np.ndarray, stamp_s: float, index: int) -> None:
        if self.size is None:
            self.size = (image.shape[1], image.shape[0])
            self._asize = _analysis_size(self.size, self.analysis_width_px)
            self._scale = self.size[0] / self._asize[0]
            self._window = cv2.createHanningWindow(self._asize, cv2.CV_32F)
        grey = image
        if grey.ndim == 3:
            grey = cv2.cvtColor(grey, cv2.COLOR_BGR2GRAY)
        if grey.dtype != np.uint8:
            grey = cv2.normalize(grey, None, 0, 255, cv2.NORM_MINMAX, cv2.CV_8U)
        while grey.shape[1] > self._asize[0]:
            grey = cv2.pyrDown(grey)
        cur = grey.astype(np.float32)
        if self._prev is not None and self._prev.shape == cur.shape:
            (dx, dy), resp = cv2.phaseCorrelate(self._prev, cur, self._window)
            if resp < self.min_response or not (math.isfinite(dx) and math.isfinite(dy)):
                dx = dy = math.nan
            with self._lock:
                self._rows.append((stamp_s, dx * self._scale, dy * self._scale, float(resp), index))
                while self._rows and self._rows[-1][0] - self._rows[0][0] > self.window_s:
                    self._rows.popleft()
        self._prev = cur

    def frames(self) -> int:
        """Frame pairs in the window now."""
        with self._lock:
            return len(self._rows)

    def signal(self, fps: float) -> tuple[StampedMotion, float] | None:
        """(the last window's motion, the time of its first frame), or None with fewer than 3 frames.

        The frames' times are their arrival stamps fitted by a straight line against their arrival
        index (least squares): a camera takes frames at a steady rate, and the line keeps the mean
        arrival delay while removing the jitter of the network and the decoder, which would blur the
        frame-to-frame motion the correlation matches. A frame that never arrived leaves a gap in
        the index, so the times stay right across drops.
        """
        with self._lock:
            rows = list(self._rows)
        if len(rows) < 3:
            return None
        a = np.asarray(rows, float)
        idx = np.concatenate([[a[0, 4] - 1], a[:, 4]])
        stamps = np.concatenate([[np.nan], a[:, 0]])
        slope, icpt = np.polyfit(idx[1:], stamps[1:], 1)
        times = icpt + slope * idx
        return (StampedMotion(shift_px=a[:, 1:3], response=a[:, 3], fps=float(fps), size=self.size,
                              times_s=times - times[0]), float(times[0]))


@dataclass(frozen=True)
class LagEstimate:
    """One live estimate of the IR lag.

    Attributes
    ----------
    lag_s : float or None
        The lag (module docstring), None when there was no clear estimate.
    score, peak_ratio : float
        ``wisar sync``'s confidence figures (NaN without an estimate).
    reason : str
        Why there is no estimate ("" when there is one).
    """

    lag_s: float | None
    score: float = math.nan
    peak_ratio: float = math.nan
    reason: str = ""


def live_sync_config(*, max_lag_s: float = 1.0, window_s: float = 12.0) -> SyncConfig:
    """``wisar sync``'s configuration for a live window: short offsets, no clock-rate windows."""
    return SyncConfig(max_offset_s=max_lag_s, min_overlap_s=max(2.0, 0.6 * window_s), highpass_s=2.0,
                      exclusion_s=0.5, windows=0)


def estimate_lag(visible: MotionTrack, ir: MotionTrack, *, visible_fps: float, ir_fps: float,
                 config: SyncConfig | None = None) -> LagEstimate:
    """The IR lag from the two streams' recent motion (``stimuli.sync.estimate_offset`` on arrival stamps).

    ``estimate_offset`` gives O, the visible-stream time (from its first frame in the window) of the
    IR window's first frame's moment; that moment reached the visible stream at ``v0 + O`` and the IR
    stream at ``r0``, so the lag is ``r0 - v0 - O``.
    """
    config = config or live_sync_config(window_s=visible.window_s)
    a, b = visible.signal(visible_fps), ir.signal(ir_fps)
    if a is None or b is None:
        return LagEstimate(None, reason="not enough frames yet")
    (sv, v0), (si, r0) = a, b
    if min(sv.times_s[-1], si.times_s[-1]) < config.min_overlap_s:
        return LagEstimate(None, reason=f"collecting motion ({min(sv.times_s[-1], si.times_s[-1]):.0f} of "
                                        f"{config.min_overlap_s:.0f} s)")
    try:
        res = estimate_offset(sv, si, config)
    except InputError as exc:
        return LagEstimate(None, reason=str(exc).split(";")[0])
    return LagEstimate(r0 - v0 - res.offset_s, res.score, res.peak_ratio)
