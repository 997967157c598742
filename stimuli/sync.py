"""Time offset between a visible and an IR recording of one flight, and cutting the aligned pair.

The two cameras sit on one rigid mount, so they turn and move together: the
*global image motion* of each stream (how far the whole picture shifts from
one frame to the next) is the same signal in both, up to the cameras' scale
(focal length, resolution) and a fixed rotation between their image axes.
:func:`motion_signal` measures it per frame with OpenCV's phase correlation
(``cv2.phaseCorrelate``: the shift of the whole frame, sub-pixel, with a
response that says how well defined the shift was); :func:`estimate_offset`
turns both into velocities in pixels per second at the true time of each
frame pair, resamples them onto one time base, removes the slow part (the
mean flight speed says nothing about time), and cross-correlates them.

Conventions
-----------
``offset_s`` is the time on the visible recording's clock at which the IR
recording's first frame was taken: IR frame ``j`` was taken at visible time
``offset_s + j / ir_fps`` (visible frame ``k`` at ``k / visible_fps``). A
positive offset means the IR camera started later.

The score at a lag is the best correlation between the two 2-D velocity
signals over any rotation or mirror of one image's axes (the nuclear norm of
their normalised 2x2 cross-covariance; 1 = the same motion up to a rotation
and a scale). The *confidence* figures of a result are that score at the peak
and how far the peak stands above the best lag more than
:data:`SyncConfig.exclusion_s` away from it.

:func:`cut_pair` writes the aligned pair: for each output frame ``n`` (at
``out_fps``) the visible and IR frames taken nearest to visible time
``start_s + n / out_fps`` (frames are repeated or dropped, never blended, so
grey levels stay those the camera recorded). Write the IR video as ``.mkv``
(FFV1, lossless: the threshold is applied to its grey levels); the visible
one as ``.mkv`` or ``.mp4`` (mp4v, lossy, 10-100x smaller).

``wisar sync --json FILE`` writes the result as ``"format": "wisar-sync/1"``:
``offset_s``, ``visible_fps``, ``ir_fps`` (the containers'),
``ir_fps_measured`` (the IR rate on the visible clock; ``wisar cut --sync``
uses it), ``score``, ``peak_ratio``, ``overlap_s``, ``visible_frames``,
``ir_frames``, ``window_offsets_s`` (null where a window had no clear
peak), ``window_centres_s``, and the two input paths ``visible``, ``ir``.
``wisar cut --sync`` refuses a file of another format or version.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import cv2
import numpy as np

from wisar_common.errors import InputError

SYNC_FORMAT = "wisar-sync/1"


@dataclass(frozen=True)
class SyncConfig:
    """Options of :func:`estimate_offset`.

    Attributes
    ----------
    max_offset_s : float
        Search offsets in ``-max_offset_s .. +max_offset_s`` seconds.
    rate_hz : float
        The common time base both velocity signals are resampled to.
    highpass_s : float
        Motion slower than this period (seconds) is removed before the
        correlation (the mean flight speed and slow drifts).
    min_overlap_s : float
        Lags at which the two recordings overlap for less than this are not
        considered.
    exclusion_s : float
        The second-best peak is searched at least this far from the best one.
    min_score : float
        Below this peak score the result is refused (no usable shared motion).
        Recordings of two different rendered flights peak at 0.24-0.34 over
        +-15 s; the same flight at 0.9-0.98.
    min_peak_ratio : float
        Below this ratio of best to second-best peak the result is refused
        (ambiguous: periodic or featureless motion).
    analysis_width_px : int
        Frames are reduced to this width (keeping aspect) before the phase
        correlation; global motion needs no fine detail.
    windows : int
        Number of windows in which the offset is measured again to estimate a
        clock-rate difference (0 to skip).
    """

    max_offset_s: float = 30.0
    rate_hz: float = 100.0
    highpass_s: float = 4.0
    min_overlap_s: float = 10.0
    exclusion_s: float = 0.5
    min_score: float = 0.5
    min_peak_ratio: float = 1.15
    analysis_width_px: int = 200
    windows: int = 4

    def __post_init__(self) -> None:
        for name in ("max_offset_s", "rate_hz", "highpass_s", "min_overlap_s", "exclusion_s", "min_peak_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SyncConfig.{name}: expected a positive number, got {v!r}")
        if self.analysis_width_px < 32:
            raise ValueError(f"SyncConfig.analysis_width_px: expected >= 32, got {self.analysis_width_px}")


@dataclass(frozen=True)
class MotionSignal:
    """Global image motion of one recording.

    Attributes
    ----------
    shift_px : ndarray, (N - 1, 2) float64
        (dx, dy) shift of frame k + 1 relative to frame k, in pixels of the
        original frame; NaN where the phase correlation found no clear shift.
    response : ndarray, (N - 1,) float64
        The phase correlation's peak response per frame pair (0-1).
    fps : float
        Frame rate the recording's timestamps use.
    size : (int, int)
        (width, height) of the original frames.
    """

    shift_px: np.ndarray
    response: np.ndarray
    fps: float
    size: tuple[int, int]

    @property
    def frames(self) -> int:
        return len(self.shift_px) + 1

    @property
    def duration_s(self) -> float:
        return self.frames / self.fps

    def velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Times (s, the midpoint of each frame pair) and velocities (px/s), (N - 1,) and (N - 1, 2)."""
        t = (np.arange(len(self.shift_px)) + 0.5) / self.fps
        return t, self.shift_px * self.fps


@dataclass(frozen=True)
class SyncResult:
    """What :func:`estimate_offset` found.

    Attributes
    ----------
    offset_s : float
        Visible-clock time of the IR recording's first frame (see the module docstring).
    visible_fps, ir_fps : float
        Frame rates of the two recordings as their containers give them.
    ir_fps_measured : float
        The IR frame rate on the visible camera's clock, from the change of
        the offset along the recording (equals ``ir_fps`` when the windows
        agree within a frame); :func:`cut_pair` uses this one.
    score : float
        Peak correlation, 0-1.
    peak_ratio : float
        Best peak over the best lag at least ``exclusion_s`` from it.
    window_offsets_s : tuple of float
        Offset measured in each window (NaN where a window had no clear peak).
    window_centres_s : tuple of float
        The windows' centres on the visible clock, seconds.
    visible_frames, ir_frames : int
        Frames of each recording.
    lags_s, scores : ndarray
        The correlation curve (for the plot).
    overlap_s : float
        How long both recordings run at once, at the found offset.
    """

    offset_s: float
    visible_fps: float
    ir_fps: float
    ir_fps_measured: float
    score: float
    peak_ratio: float
    window_offsets_s: tuple[float, ...]
    window_centres_s: tuple[float, ...]
    overlap_s: float
    visible_frames: int
    ir_frames: int
    lags_s: np.ndarray = field(repr=False)
    scores: np.ndarray = field(repr=False)

    def ir_time_to_visible(self, ir_frame: np.ndarray | float) -> np.ndarray:
        """Visible-clock time (s) of IR frame index/indices."""
        return self.offset_s + np.asarray(ir_frame, float) / self.ir_fps_measured

    def to_json(self) -> dict:
        return {"format": SYNC_FORMAT, "offset_s": self.offset_s, "visible_fps": self.visible_fps,
                "ir_fps": self.ir_fps, "ir_fps_measured": self.ir_fps_measured, "score": self.score,
                "peak_ratio": self.peak_ratio, "overlap_s": self.overlap_s,
                "visible_frames": self.visible_frames, "ir_frames": self.ir_frames,
                "window_offsets_s": [None if not math.isfinite(v) else v for v in self.window_offsets_s],
                "window_centres_s": list(self.window_centres_s)}


# ---------------------------------------------------------------------------------------------- motion


def _analysis_size(size: tuple[int, int], width: int) -> tuple[int, int]:
    """The size after halving (pyrDown) while the frame is at least twice ``width`` wide."""
    w, h = size
    while w >= 2 * width and h >= 32:
        w, h = (w + 1) // 2, (h + 1) // 2
    return w, h


def motion_signal(frames: Iterable[np.ndarray], *, fps: float, analysis_width_px: int = 200,
                  min_response: float = 0.02) -> MotionSignal:
    """Global image motion per frame pair, by phase correlation.

    Parameters
    ----------
    frames : iterable of ndarray
        The recording's frames, (H, W) grey or (H, W, 3) BGR uint8.
    fps : float
        Its frame rate.
    analysis_width_px : int
        Frames are halved (pyrDown) while at least twice this wide; shifts
        are returned in original pixels.
    min_response : float
        Pairs whose phase-correlation response is below this get NaN (no
        shift found: a blank or blown-out frame).

    Returns
    -------
    MotionSignal
    """
    shifts: list[tuple[float, float]] = []
    responses: list[float] = []
    prev = None
    window = None
    size = None
    scale = 1.0
    for frame in frames:
        if size is None:
            size = (frame.shape[1], frame.shape[0])
            asize = _analysis_size(size, analysis_width_px)
            scale = size[0] / asize[0]
            window = cv2.createHanningWindow(asize, cv2.CV_32F)
        grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
        # halve with pyrDown (anti-aliased, a third of the cost of INTER_AREA at a non-integer factor);
        # no resampling by other factors: it lowered the match of a 320x240 IR stream (0.97 -> 0.86)
        while grey.shape[1] > asize[0]:
            grey = cv2.pyrDown(grey)
        cur = grey.astype(np.float32)
        if prev is not None:
            (dx, dy), resp = cv2.phaseCorrelate(prev, cur, window)
            if resp < min_response or not (math.isfinite(dx) and math.isfinite(dy)):
                shifts.append((math.nan, math.nan))
            else:
                shifts.append((dx * scale, dy * scale))
            responses.append(float(resp))
        prev = cur
    if size is None or len(shifts) < 2:
        raise InputError(f"a recording has {0 if size is None else len(shifts) + 1} frames; at least 3 are "
                         f"needed to measure its motion")
    return MotionSignal(shift_px=np.asarray(shifts, float), response=np.asarray(responses, float),
                        fps=float(fps), size=size)


def motion_signal_of_file(path: str | Path, *, analysis_width_px: int = 200,
                          show_progress: bool = False) -> MotionSignal:
    """:func:`motion_signal` of a video file (its container's fps)."""
    from wisar_common.progress import progress
    from stimuli.video import iter_frames, video_info

    info = video_info(path)
    if not (info.fps > 0 and math.isfinite(info.fps)):
        raise InputError(f"{path}: the container gives no frame rate ({info.fps!r}); re-encode it with one")
    frames: Iterable[np.ndarray] = iter_frames(path, grey=True)
    if show_progress:
        frames = progress(frames, total=info.frames or None, desc=f"motion of {Path(path).name}")
    try:
        return motion_signal(frames, fps=info.fps, analysis_width_px=analysis_width_px)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


# ---------------------------------------------------------------------------------------------- correlation


def _resample(sig: MotionSignal, rate_hz: float, highpass_s: float,
              lowpass_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (px/s) on a uniform grid from t = 0, band-passed, and a validity mask. (M, 2), (M,)."""
    from scipy.signal import butter, sosfiltfilt

    t, v = sig.velocity()
    ok = np.isfinite(v).all(axis=1)
    if ok.sum() < 3:
        raise InputError("the phase correlation found no clear shift between frames (blank or featureless "
                         "video?); no usable motion to synchronise on")
    grid = np.arange(0.0, t[-1] + 0.5 / sig.fps, 1.0 / rate_hz)
    out = np.empty((len(grid), 2))
    for c in range(2):
        out[:, c] = np.interp(grid, t[ok], v[ok, c])
    valid = (grid >= t[0]) & (grid <= t[-1])
    # Remove the part slower than highpass_s (the mean speed of flight says nothing about time) and the
    # part faster than the slower camera can see (above its Nyquist rate), so both streams carry one band.
    low = min(1.0 / highpass_s, 0.2 * rate_hz)
    high = min(lowpass_hz, 0.45 * rate_hz)
    sos = butter(2, [low, high], btype="bandpass", fs=rate_hz, output="sos") if high > 2 * low else \
        butter(2, low, btype="highpass", fs=rate_hz, output="sos")
    if len(grid) > 60:
        out = sosfiltfilt(sos, out, axis=0)
    else:
        out = out - out.mean(axis=0)
    return out, valid


def _lagged_scores(a: np.ndarray, b: np.ndarray, lags: np.ndarray, min_overlap: int) -> np.ndarray:
    """Score (0-1) at each integer lag L (samples): a[i] against b[i - L], over their overlap.

    a, b : (Na, 2), (Nb, 2) signals (zero where invalid). Computed with FFT
    correlations for the 2x2 cross terms and cumulative sums for the energies.
    """
    from scipy.signal import correlate

    na, nb = len(a), len(b)
    # cross[L] = sum_i a[i] b[i - L]^T ; correlate(x, y, 'full')[k] = sum_n x[n + k - (nb - 1)] y[n]
    # so with k = L + (nb - 1): sum_n a[n + L] b[n] = sum_i a[i] b[i - L]
    cross = np.empty((na + nb - 1, 2, 2))
    for i in range(2):
        for j in range(2):
            cross[:, i, j] = correlate(a[:, i], b[:, j], mode="full", method="fft")
    ea = np.concatenate([[0.0], np.cumsum((a ** 2).sum(axis=1))])
    eb = np.concatenate([[0.0], np.cumsum((b ** 2).sum(axis=1))])
    scores = np.full(len(lags), np.nan)
    for n, L in enumerate(lags):
        i0, i1 = max(0, L), min(na, nb + L)  # a indices overlapping b[i - L]
        if i1 - i0 < min_overlap:
            continue
        energy = (ea[i1] - ea[i0]) * (eb[i1 - L] - eb[i0 - L])
        if energy <= 0:
            continue
        m = cross[L + nb - 1] / math.sqrt(energy)
        # nuclear norm of a 2x2 matrix: the best match over rotations and mirrors of one signal's axes
        scores[n] = math.sqrt(max(0.0, (m ** 2).sum() + 2.0 * abs(np.linalg.det(m))))
    return scores


def _peak(lags_s: np.ndarray, scores: np.ndarray) -> tuple[float, float, int]:
    """Sub-sample position (s) and height of the highest score (parabola through the top three)."""
    k = int(np.nanargmax(scores))
    pos, height = float(lags_s[k]), float(scores[k])
    if 0 < k < len(scores) - 1 and np.isfinite(scores[k - 1:k + 2]).all():
        y0, y1, y2 = scores[k - 1:k + 2]
        den = y0 - 2 * y1 + y2
        if den < 0:
            d = 0.5 * (y0 - y2) / den
            step = lags_s[1] - lags_s[0]
            pos += d * step
            height = y1 - 0.25 * (y0 - y2) * d
    return pos, height, k


def estimate_offset(visible: MotionSignal, ir: MotionSignal, config: SyncConfig = SyncConfig()) -> SyncResult:
    """The IR recording's start on the visible clock, from the two motion signals.

    Parameters
    ----------
    visible, ir : MotionSignal
        From :func:`motion_signal` (any frame rates, any sizes).
    config : SyncConfig

    Returns
    -------
    SyncResult

    Raises
    ------
    InputError
        When there is no usable shared motion (a static camera, a featureless
        recording, or two recordings of different flights): the peak score
        is below ``config.min_score`` or the peak is not clearly the best.
    """
    rate = config.rate_hz
    lowpass = 0.4 * min(visible.fps, ir.fps)
    a, va = _resample(visible, rate, config.highpass_s, lowpass)
    b, vb = _resample(ir, rate, config.highpass_s, lowpass)
    a = np.where(va[:, None], a, 0.0)
    b = np.where(vb[:, None], b, 0.0)
    for name, sig in (("visible", a), ("IR", b)):
        if not np.any(np.abs(sig) > 1e-6):
            raise InputError(f"the {name} recording shows no camera motion (the picture does not move); "
                             f"sync needs both recordings to move together, e.g. during a flight")
    # a[i] at visible time i/rate; b[j] at IR time j/rate = visible time offset + j/rate.
    # At offset O (L = O * rate samples), a[i] matches b[i - L].
    max_lag = int(round(config.max_offset_s * rate))
    lags = np.arange(-max_lag, max_lag + 1)
    min_overlap = int(config.min_overlap_s * rate)
    if min(len(a), len(b)) < min_overlap:
        raise InputError(f"the recordings last {len(a) / rate:.1f} s and {len(b) / rate:.1f} s; sync needs at "
                         f"least {config.min_overlap_s:g} s of both; use longer recordings or lower "
                         f"--min-overlap-s")
    scores = _lagged_scores(a, b, lags, min_overlap)
    lags_s = lags / rate
    if not np.isfinite(scores).any():
        raise InputError(f"the recordings never overlap for {config.min_overlap_s:g} s within offsets of "
                         f"+-{config.max_offset_s:g} s; raise --max-offset-s or lower --min-overlap-s")
    offset, score, k = _peak(lags_s, scores)
    far = np.abs(lags_s - lags_s[k]) > config.exclusion_s
    second = float(np.nanmax(scores[far])) if np.isfinite(scores[far]).any() else 0.0
    ratio = score / second if second > 0 else math.inf
    if score < config.min_score:
        raise InputError(f"no usable shared motion: the best match of the two recordings' image motion scores "
                         f"{score:.2f} (needs >= {config.min_score:g}); are both from the same flight and mount, "
                         f"and does the camera move (turns, wobble) while both record?")
    if ratio < config.min_peak_ratio:
        raise InputError(f"no clear offset: the best match ({score:.2f} at {offset:+.3f} s) is hardly better than "
                         f"{second:.2f} elsewhere (ratio {ratio:.2f}, needs >= {config.min_peak_ratio:g}); "
                         f"the motion may be too regular; use a stretch with turns or gusts")

    # clock-rate difference: the offset measured again in windows along the visible recording
    vis_end = len(a) / rate
    ir_fps_measured = ir.fps
    win_off: list[float] = []
    win_mid: list[float] = []
    t0 = max(0.0, offset)
    t1 = min(vis_end, offset + len(b) / rate)
    # windows of at least 10 s (and two high-pass periods): enough motion for a peak of their own
    n_win = min(config.windows, int((t1 - t0) // max(10.0, 2 * config.highpass_s)))
    if n_win >= 2:
        edges = np.linspace(t0, t1, n_win + 1)
        search = max(2.0 / min(visible.fps, ir.fps), 0.2)
        local_lags = np.arange(int(round((offset - search) * rate)), int(round((offset + search) * rate)) + 1)
        for w0, w1 in zip(edges[:-1], edges[1:]):
            i0, i1 = int(w0 * rate), int(w1 * rate)
            # a[i0 + i] against b[i0 + i - L] = b[i - (L - i0)]: the window alone, lags shifted by i0
            s = _lagged_scores(a[i0:i1], b, local_lags - i0, int(0.9 * (i1 - i0)))
            if np.isfinite(s).any() and np.nanmax(s) >= config.min_score:
                o, _, _ = _peak(local_lags / rate, s)
                win_off.append(o)
            else:
                win_off.append(math.nan)
            win_mid.append(0.5 * (w0 + w1))
        good = np.isfinite(win_off)
        if good.sum() >= 3:
            mids, offs = np.asarray(win_mid)[good], np.asarray(win_off)[good]
            slope, c0 = np.polyfit(mids, offs, 1)
            resid = float(np.std(offs - (c0 + slope * mids), ddof=2)) if good.sum() > 3 else 0.0
            # The offset seen at visible time t is L(t) = c0 + slope * t: the IR clock runs at a rate
            # (1 + slope) of its nominal one on the visible clock. Trust it when the drift over the overlap
            # is more than half a frame of the faster camera and well above the scatter of the windows.
            drift_s = abs(slope) * (t1 - t0)
            if drift_s > 0.5 / max(visible.fps, ir.fps) and drift_s > 4 * resid:
                ir_fps_measured = ir.fps / (1.0 + slope)
                offset = c0 / (1.0 - slope)  # L(offset) = offset: the visible time of IR frame 0
    overlap = max(0.0, min(vis_end, offset + len(b) / rate) - max(0.0, offset))
    return SyncResult(offset_s=float(offset), visible_fps=visible.fps, ir_fps=ir.fps,
                      ir_fps_measured=float(ir_fps_measured), score=float(score), peak_ratio=float(ratio),
                      window_offsets_s=tuple(float(v) for v in win_off),
                      window_centres_s=tuple(float(v) for v in win_mid), overlap_s=float(overlap),
                      visible_frames=visible.frames, ir_frames=ir.frames, lags_s=lags_s, scores=scores)


def sync_files(visible_path: str | Path, ir_path: str | Path, config: SyncConfig = SyncConfig(), *,
               show_progress: bool = False) -> SyncResult:
    """:func:`estimate_offset` of two video files."""
    from concurrent.futures import ThreadPoolExecutor

    # the two recordings in two threads: OpenCV decodes and correlates without holding the GIL
    with ThreadPoolExecutor(max_workers=2) as pool:
        jobs = [pool.submit(motion_signal_of_file, p, analysis_width_px=config.analysis_width_px,
                            show_progress=show_progress and i == 0) for i, p in enumerate((visible_path, ir_path))]
        vis, ir = (j.result() for j in jobs)
    return estimate_offset(vis, ir, config)


def plot_correlation(result: SyncResult, path: str | Path) -> None:
    """Write a PNG of the correlation curve, the peak, and the per-window offsets."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), gridspec_kw={"width_ratios": [3, 2]})
    ax = axes[0]
    ax.plot(result.lags_s, result.scores, lw=0.8, color="0.25")
    ax.axvline(result.offset_s, color="tab:red", lw=1)
    ax.set_xlabel("offset: visible time of the IR recording's first frame (s)")
    ax.set_ylabel("motion correlation (0-1)")
    ax.set_title(f"offset {result.offset_s:+.3f} s, score {result.score:.2f}, peak ratio {result.peak_ratio:.2f}")
    ax.set_ylim(0, 1.02)
    ax = axes[1]
    near = np.abs(result.lags_s - result.offset_s) <= 1.0
    ax.plot(result.lags_s[near], result.scores[near], lw=1, color="0.25")
    ax.axvline(result.offset_s, color="tab:red", lw=1)
    for k in (-1, 1):
        ax.axvline(result.offset_s + k / max(result.visible_fps, result.ir_fps), color="tab:red", lw=0.5, ls=":")
    ax.set_xlabel("offset (s), +-1 s around the peak; dotted: one frame")
    ax.set_title("windows: " + ", ".join("-" if not math.isfinite(o) else f"{o:+.3f}"
                                         for o in result.window_offsets_s))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- cut


def cut_indices(*, offset_s: float, visible_fps: float, ir_fps: float, start_s: float, frames: int,
                out_fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Source frame indices of each output frame of an aligned cut.

    Output frame ``n`` is at visible time ``start_s + n / out_fps``; it takes
    the visible frame ``round(t * visible_fps)`` and the IR frame
    ``round((t - offset_s) * ir_fps)`` (the frames taken nearest to it).

    Returns
    -------
    visible_idx, ir_idx : ndarray, (frames,) int64
    """
    t = start_s + np.arange(frames) / out_fps
    vis = np.floor(t * visible_fps + 0.5 + 1e-9).astype(np.int64)
    ir = np.floor((t - offset_s) * ir_fps + 0.5 + 1e-9).astype(np.int64)
    return vis, ir


def _frames_at(path: Path, wanted: np.ndarray, grey: bool) -> Iterator[np.ndarray]:
    """Yield the frames of ``path`` with the (non-decreasing) indices ``wanted``, repeating as needed."""
    from stimuli.video import open_capture

    cap, _ = open_capture(path)
    try:
        first = int(wanted[0])
        if first > 0:
            cap.set(cv2.CAP_PROP_POS_FRAMES, first)
            pos = int(round(cap.get(cv2.CAP_PROP_POS_FRAMES)))
            if pos != first:  # a container that cannot seek exactly: decode from the start
                cap.release()
                cap, _ = open_capture(path)
                pos = 0
        else:
            pos = 0
        frame = None
        for idx in wanted.tolist():
            while pos <= idx:
                ok, frame = cap.read()
                if not ok:
                    raise InputError(f"{path}: ends at frame {pos}, the cut needs frame {idx}; choose an earlier "
                                     f"start or a shorter length")
                pos += 1
            out = frame
            if grey and out.ndim == 3:
                out = cv2.cvtColor(out, cv2.COLOR_BGR2GRAY)  # the luminance: v itself where R = G = B = v
            yield out
    finally:
        cap.release()


#: Largest difference between colour channels of a frame still taken as grey, grey levels: a grey recording
#: in a lossy colour codec decodes with its channels a few levels apart (3 in every frame of the real grey IR
#: mp4s of ../shared/real, m3svd; 49-174 in their visible videos).
GREY_TOLERANCE = 4


def _is_grey(frame: np.ndarray) -> bool:
    if frame.ndim == 2:
        return True
    f = frame.astype(np.int16)
    return bool(np.abs(f[:, :, 0] - f[:, :, 1]).max() <= GREY_TOLERANCE
                and np.abs(f[:, :, 1] - f[:, :, 2]).max() <= GREY_TOLERANCE)


def cut_pair(visible_path: str | Path, ir_path: str | Path, *, offset_s: float, ir_fps: float | None = None,
             start_s: float, length_s: float, out_visible: str | Path, out_ir: str | Path,
             out_fps: float | None = None, show_progress: bool = False) -> int:
    """Write the aligned pair: the same frame count and fps, frame k of both taken at the same moment.

    Parameters
    ----------
    visible_path, ir_path : path-like
        The raw recordings.
    offset_s : float
        From :func:`estimate_offset` (visible time of the IR's first frame).
    ir_fps : float or None
        The IR frame rate on the visible clock (``SyncResult.ir_fps_measured``);
        None: the container's.
    start_s, length_s : float
        The cut on the visible clock, seconds.
    out_visible, out_ir : path-like
        New files; the codec follows the suffix (:mod:`stimuli.video`):
        ``.mkv`` FFV1 (lossless; use it for the IR), ``.mp4`` mp4v, ``.avi`` MJPG.
        Each is written beside its final name and renamed when complete.
    out_fps : float or None
        Frame rate of both outputs; None: the visible recording's.
    show_progress : bool
        Draw a progress bar on stderr.

    Returns
    -------
    int
        The number of frames written to each file.

    Raises
    ------
    InputError
        If the cut reaches beyond either recording.
    """
    import os

    from wisar_common.outputs import fsync_dir
    from wisar_common.progress import progress
    from stimuli.video import VideoWriter, video_info

    visible_path, ir_path = Path(visible_path), Path(ir_path)
    vinfo, iinfo = video_info(visible_path), video_info(ir_path)
    ir_fps = float(iinfo.fps if ir_fps is None else ir_fps)
    out_fps = float(vinfo.fps if out_fps is None else out_fps)
    if not (length_s > 0 and math.isfinite(length_s)):
        raise InputError(f"--length-s: expected a positive number of seconds, got {length_s!r}")
    frames = int(round(length_s * out_fps))
    if frames < 1:
        raise InputError(f"--length-s {length_s:g} at {out_fps:g} fps is less than one frame")
    vis_idx, ir_idx = cut_indices(offset_s=offset_s, visible_fps=vinfo.fps, ir_fps=ir_fps, start_s=start_s,
                                  frames=frames, out_fps=out_fps)
    for name, idx, n, fps, first_t in (("visible", vis_idx, vinfo.frames, vinfo.fps, 0.0),
                                       ("IR", ir_idx, iinfo.frames, ir_fps, offset_s)):
        last_t = first_t + (n - 1) / fps
        if idx[0] < 0 or idx[-1] >= n:
            raise InputError(f"the cut {start_s:g}-{start_s + length_s:g} s (visible clock) needs {name} frames "
                             f"{idx[0]}-{idx[-1]}, but the {name} recording has frames 0-{n - 1} "
                             f"({first_t:.2f}-{last_t:.2f} s on the visible clock); choose a start and length "
                             f"inside both")
    outs = [Path(out_visible), Path(out_ir)]
    for o in outs:
        if o.exists():
            raise InputError(f"{o}: exists; the cut writes new files (remove it or choose another name)")
        if not o.parent.is_dir():
            raise InputError(f"{o.parent}: folder not found; create it first")
    from wisar_common.outputs import temp_name

    tmps = [temp_name(o) for o in outs]  # hidden, beside the output, the output's suffix (the codec)
    first = _frames_at(ir_path, ir_idx[:1], grey=False)
    ir_grey = _is_grey(next(first))  # a grey IR recording is written as one grey channel
    first.close()
    try:
        with VideoWriter(tmps[0], fps=out_fps, size=vinfo.size) as wv, \
                VideoWriter(tmps[1], fps=out_fps, size=iinfo.size, is_color=not ir_grey) as wi:
            pairs: Iterable = zip(_frames_at(visible_path, vis_idx, grey=False),
                                  _frames_at(ir_path, ir_idx, grey=ir_grey))
            if show_progress:
                pairs = progress(pairs, total=frames, desc=f"cutting {frames} frames")
            for fv, fi in pairs:
                wv.write(fv)
                wi.write(fi)
        from stimuli.video import check_written

        for t, o in zip(tmps, outs):
            try:
                check_written(t, frames)  # OpenCV does not report a write that failed (a full disk)
                with open(t, "rb+") as fh:
                    os.fsync(fh.fileno())
            except OSError as exc:  # named by the user's path, not the hidden temporary file
                raise OSError(exc.errno, exc.strerror, str(o)) from None
        for t, o in zip(tmps, outs):
            os.replace(t, o)
        for o in outs:
            fsync_dir(o.parent)
    finally:
        for t in tmps:
            if t.exists():
                t.unlink()
    return frames
