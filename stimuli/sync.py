"""Time offset between a visible and an IR recording of one flight, and cutting the aligned pair.

Every cue the two recordings share is measured at every candidate offset,
and the one that stands out decides (:func:`estimate_offset`):

- **global motion**: the two cameras sit on one rigid mount, so they turn
  and move together; the shift of the whole picture from one frame to the
  next (:func:`motion_signal`, OpenCV's phase correlation) is the same signal
  in both, up to the cameras' scale and a fixed rotation of their image axes.
  Both are turned into velocities at the true time of each frame pair,
  resampled onto one time base, band-passed (the mean flight speed says
  nothing about time) and cross-correlated.
- **local motion**: for a still or hand-held mount, where the picture hardly
  moves but people do: the mean absolute frame difference in each region of
  a common grid (8 regions across), band-passed and correlated region by
  region, pooled. Without a calibration the two fields are taken to be the
  same (co-boresighted cameras, or a registered pair).
- **appearance** (with a calibration): the IR warped by W onto the visible's
  grid; the correlation of the two gradient magnitudes (edges, whatever
  their polarity in each band) of frames taken at the same moment under the
  candidate offset. A steady survey flight, whose global motion is one
  constant, still looks like itself only at the right offset.

A cue *decides* when its peak is high enough, stands clear of the next
separate peak and of the spread of its curve, and each half of the overlap
on its own peaks there too (:class:`SyncConfig`); the decisive cue with the
clearest peak gives the offset, refined by global motion's own peak nearby
when there is one (the most precise where the camera moves). Deciding cues
that disagree by more than two frames, or no cue deciding, are refused with
each cue's reason. Recordings of 4 s and more.

Conventions
-----------
``offset_s`` is the time on the visible recording's clock at which the IR
recording's first frame was taken: IR frame ``j`` was taken at visible time
``offset_s + j / ir_fps`` (visible frame ``k`` at ``k / visible_fps``). A
positive offset means the IR camera started later.

Global motion's score at a lag is the best correlation between the two 2-D
velocity signals over any rotation or mirror of one image's axes (the nuclear
norm of their normalised 2x2 cross-covariance; 1 = the same motion up to a
rotation and a scale). The *confidence* of a result is the deciding cue's
name, its score at the peak and how far the peak stands above the next
separate peak more than :data:`SyncConfig.exclusion_s` away from it.

Frame sequences (a folder of numbered PNG/TIFF frames, or a pattern such as
``seq/%04dv.png``, :func:`stimuli.video.frame_files`) are read as recordings,
with the frame rate given.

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
peak), ``window_centres_s``, ``cue`` (the deciding cue), ``refined_by``,
``cues`` (each cue tried: ``cue``, ``offset_s``, ``score``, ``peak_ratio``,
``z``, ``decided``, ``note``), and the two input paths ``visible``, ``ir``.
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
        Lags at which the two recordings overlap for less than this, or for
        less than ``min_overlap_fraction`` of the shorter one, are not considered.
    exclusion_s : float
        The second-best peak is searched at least this far from the best one.
    min_score : float
        Below this peak score global motion does not decide. Recordings of two
        different rendered flights peak at 0.24-0.34 over +-15 s; the same
        flight at 0.9-0.98; hand-held M3SVD clips of different scenes up to 0.57.
    min_peak_ratio : float
        Below this ratio of the best to the next separate peak global motion
        does not decide (ambiguous: periodic or featureless motion, a steady flight).
    analysis_width_px : int
        Frames are halved (pyrDown) while at least twice this wide before the
        phase correlation; global motion needs no fine detail. 100 (a 640 x 480
        frame correlated at 160 x 120): sync of M3SVD 0113_1714 took 2.15x its
        decoding alone, against 4.66x at 200 (320 x 240), medians of 3 in one run,
        load 12.8; the flyover cuts of issue 25 within 8-25 ms (12, 5, 1 ms at 200).
    windows : int
        Number of windows in which the offset is measured again to estimate a
        clock-rate difference (0 to skip).
    min_overlap_fraction : float
        See ``min_overlap_s``.
    min_length_s : float
        Shorter recordings are refused.
    local_min_score, local_min_peak_ratio : float
        As ``min_score`` and ``min_peak_ratio``, for local motion (the pooled
        correlation of the regions' frame-difference energy). The M3SVD clips
        cut against themselves peak at 0.18-0.54; different clips up to 0.24.
    appearance_min_score, appearance_min_peak_ratio : float
        The same for appearance (the mean correlation of the two gradient
        magnitudes on the grid); a 20 s rendered flight peaks at 0.63-0.66.
    min_z : float
        Every cue: the peak must stand this many robust standard deviations
        (1.4826 MAD) above the rest of its curve. True M3SVD cuts: 6.2-12.9
        (local motion); different clips up to 7.8, which the halves test refuses.

    Every cue must also peak at the same offset (within two frames) in each
    half of the overlap on its own: a true offset holds all along, a chance
    match is one coincidence in one stretch (M3SVD: 19 of the 20 pairings of
    different clips fail this, none of the true cuts).
    """

    max_offset_s: float = 30.0
    rate_hz: float = 100.0
    highpass_s: float = 4.0
    min_overlap_s: float = 3.0
    exclusion_s: float = 0.5
    min_score: float = 0.5
    min_peak_ratio: float = 1.15
    analysis_width_px: int = 100
    windows: int = 4
    min_overlap_fraction: float = 0.5
    min_length_s: float = 4.0
    local_min_score: float = 0.15
    local_min_peak_ratio: float = 1.15
    appearance_min_score: float = 0.1
    appearance_min_peak_ratio: float = 1.15
    min_z: float = 5.0

    def __post_init__(self) -> None:
        for name in ("max_offset_s", "rate_hz", "highpass_s", "min_overlap_s", "exclusion_s", "min_peak_ratio"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SyncConfig.{name}: expected a positive number, got {v!r}")
        for name in ("min_overlap_fraction", "min_length_s", "min_z", "local_min_score", "local_min_peak_ratio",
                     "appearance_min_score", "appearance_min_peak_ratio"):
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
        The deciding cue's curve (for the plot).
    cue : str
        The cue that decided (``global motion``, ``local motion`` or ``appearance``).
    cues : tuple of CueResult
        Every cue tried, with its peak and why it did not decide.
    refined_by : str
        The cue whose own peak near the deciding cue's gave the final offset
        (``global motion``), or empty.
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
    cue: str = "global motion"
    cues: tuple[CueResult, ...] = field(default=(), repr=False)
    refined_by: str = ""

    def ir_time_to_visible(self, ir_frame: np.ndarray | float) -> np.ndarray:
        """Visible-clock time (s) of IR frame index/indices."""
        return self.offset_s + np.asarray(ir_frame, float) / self.ir_fps_measured

    def to_json(self) -> dict:
        return {"format": SYNC_FORMAT, "offset_s": self.offset_s, "visible_fps": self.visible_fps,
                "ir_fps": self.ir_fps, "ir_fps_measured": self.ir_fps_measured, "score": self.score,
                "peak_ratio": self.peak_ratio, "overlap_s": self.overlap_s,
                "visible_frames": self.visible_frames, "ir_frames": self.ir_frames,
                "window_offsets_s": [None if not math.isfinite(v) else v for v in self.window_offsets_s],
                "window_centres_s": list(self.window_centres_s), "cue": self.cue, "refined_by": self.refined_by,
                "cues": [c.to_json() for c in self.cues]}


# ---------------------------------------------------------------------------------------------- motion


def _analysis_size(size: tuple[int, int], width: int) -> tuple[int, int]:
    """The size after halving (pyrDown) while the frame is at least twice ``width`` wide."""
    w, h = size
    while w >= 2 * width and h >= 32:
        w, h = (w + 1) // 2, (h + 1) // 2
    return w, h


#: The local-motion grid: regions across x down y of the grid frames, each REGION_PX square.
REGIONS_X = 8
REGION_PX = 16
#: Width of the appearance grid (half the local-motion grid's), pixels.
APPEARANCE_WIDTH_PX = REGIONS_X * REGION_PX // 2


@dataclass(frozen=True)
class SceneSignal:
    """What a recording shows on a grid common to both cameras (the visible frame, reduced).

    Attributes
    ----------
    energy : ndarray, (N - 1, R) float64
        Mean absolute grey-level change between consecutive frames in each of
        R regions of the grid (:data:`REGIONS_X` across, :data:`REGION_PX`
        grid pixels square); NaN in regions this camera covers less than half of.
    appearance : ndarray, (N, F) float32, or None
        Gradient magnitude (Sobel) of each frame on the appearance grid, flattened (None: not measured).
    coverage : ndarray, (F,) bool
        Appearance-grid pixels this camera sees (the IR's field of view through W).
    fps : float
    """

    energy: np.ndarray
    appearance: np.ndarray | None
    coverage: np.ndarray
    fps: float


@dataclass(frozen=True)
class RecordingCues:
    """Everything :func:`estimate_offset` can use of one recording: its global motion and, on the
    common grid, its local motion and appearance (``scene``; None: global motion only)."""

    motion: MotionSignal
    scene: SceneSignal | None


def grid_size(visible_size: tuple[int, int]) -> tuple[int, int]:
    """(width, height) of the common grid for a visible frame of ``visible_size``: 128 wide, whole regions."""
    w, h = visible_size
    gw = REGIONS_X * REGION_PX
    rows = max(1, int(round(gw * h / w / REGION_PX)))
    return gw, rows * REGION_PX


def to_grid_matrix(size: tuple[int, int], visible_size: tuple[int, int],
                   W_ir_to_visible: np.ndarray | None = None) -> np.ndarray:
    """3x3 map from a camera's pixels to the common grid's.

    The visible camera (``W_ir_to_visible`` None and ``size == visible_size``)
    and an IR camera without a calibration are scaled onto the grid (the two
    cameras assumed to see the same field); an IR camera with one goes
    through W (undistorted IR px -> undistorted visible px; lens distortion is
    ignored at the grid's 128-pixel width) and then the visible's scale.
    """
    gw, gh = grid_size(visible_size)
    to_grid = np.diag([gw / visible_size[0], gh / visible_size[1], 1.0])
    if W_ir_to_visible is None:
        return np.diag([gw / size[0], gh / size[1], 1.0])
    return to_grid @ np.asarray(W_ir_to_visible, float)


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
    return recording_cues(frames, fps=fps, analysis_width_px=analysis_width_px, min_response=min_response).motion


def recording_cues(frames: Iterable[np.ndarray], *, fps: float, analysis_width_px: int = 200,
                   min_response: float = 0.02, to_grid: np.ndarray | None = None,
                   grid: tuple[int, int] | None = None, appearance: bool = True) -> RecordingCues:
    """Global motion (as :func:`motion_signal`) and, with ``to_grid`` and ``grid``, local motion and appearance.

    Parameters
    ----------
    frames, fps, analysis_width_px, min_response
        As :func:`motion_signal`.
    to_grid : ndarray, (3, 3), optional
        This camera's pixels -> the common grid's (:func:`to_grid_matrix`).
    grid : (int, int), optional
        (width, height) of the common grid (:func:`grid_size`).
    appearance : bool
        Measure the appearance too (needs ``to_grid`` from a calibration to mean anything across bands).

    Returns
    -------
    RecordingCues
    """
    shifts: list[tuple[float, float]] = []
    responses: list[float] = []
    energy: list[np.ndarray] = []
    appearance_rows: list[np.ndarray] = []
    prev = None
    prev_grid = None
    window = None
    size = None
    scale = 1.0
    want_scene = to_grid is not None and grid is not None
    for frame in frames:
        if size is None:
            size = (frame.shape[1], frame.shape[0])
            asize = _analysis_size(size, analysis_width_px)
            scale = size[0] / asize[0]
            window = cv2.createHanningWindow(asize, cv2.CV_32F)
            if want_scene:
                # analysis pixels -> original pixels -> grid pixels (pixel centres: x_orig + 0.5 = s (x_a + 0.5))
                sx, sy = size[0] / asize[0], size[1] / asize[1]
                up = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])
                warp = np.asarray(to_grid, float) @ up
                seen = cv2.warpPerspective(np.ones(asize[::-1], np.float32), warp, grid, flags=cv2.INTER_LINEAR)
                regions = seen.reshape(grid[1] // REGION_PX, REGION_PX, REGIONS_X, REGION_PX).mean(axis=(1, 3))
                region_ok = regions.ravel() >= 0.5
                # appearance pixels well inside the field (the Sobel of the field's edge is no scene edge)
                inner = cv2.erode((seen > 0.99).astype(np.uint8), np.ones((5, 5), np.uint8))
                coverage = cv2.resize(inner, (grid[0] // 2, grid[1] // 2), interpolation=cv2.INTER_NEAREST) > 0
                seen_sum = np.maximum(seen.reshape(grid[1] // REGION_PX, REGION_PX, REGIONS_X, REGION_PX)
                                      .sum(axis=(1, 3)).ravel(), 1e-6)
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
        if want_scene:
            g = cv2.warpPerspective(cur, warp, grid, flags=cv2.INTER_LINEAR)
            if prev_grid is not None:
                d = cv2.absdiff(g, prev_grid)
                sums = d.reshape(grid[1] // REGION_PX, REGION_PX, REGIONS_X, REGION_PX).sum(axis=(1, 3)).ravel()
                energy.append(np.where(region_ok, sums / seen_sum, np.nan))
            prev_grid = g
            if not appearance:
                continue
            small = cv2.pyrDown(g)
            gx = cv2.Sobel(small, cv2.CV_32F, 1, 0, ksize=3)
            gy = cv2.Sobel(small, cv2.CV_32F, 0, 1, ksize=3)
            appearance_rows.append(cv2.magnitude(gx, gy).ravel())
    if size is None or len(shifts) < 2:
        raise InputError(f"a recording has {0 if size is None else len(shifts) + 1} frames; at least 3 are "
                         f"needed to measure its motion")
    motion = MotionSignal(shift_px=np.asarray(shifts, float), response=np.asarray(responses, float),
                          fps=float(fps), size=size)
    scene = None
    if want_scene:
        scene = SceneSignal(energy=np.asarray(energy, float),
                            appearance=np.asarray(appearance_rows, np.float32) if appearance else None,
                            coverage=coverage.ravel(), fps=float(fps))
    return RecordingCues(motion=motion, scene=scene)


def motion_signal_of_file(path: str | Path, *, analysis_width_px: int = 200,
                          show_progress: bool = False) -> MotionSignal:
    """:func:`motion_signal` of a video file (its container's fps)."""
    return cues_of_file(path, analysis_width_px=analysis_width_px, show_progress=show_progress).motion


def cues_of_file(path: str | Path, *, analysis_width_px: int = 200, show_progress: bool = False,
                 to_grid: np.ndarray | None = None, grid: tuple[int, int] | None = None,
                 fps: float | None = None, appearance: bool = True) -> RecordingCues:
    """:func:`recording_cues` of a recording (a video file, or a frame sequence with ``fps``)."""
    from wisar_common.progress import progress
    from stimuli.video import iter_frames, video_info

    info = video_info(path, fps=fps)
    if not (info.fps > 0 and math.isfinite(info.fps)):
        from stimuli.video import is_sequence

        what = "a frame sequence has" if is_sequence(path) else "the container gives"
        raise InputError(f"{path}: {what} no frame rate; give it (--visible-fps / --ir-fps)")
    frames: Iterable[np.ndarray] = iter_frames(path, grey=True, fps=fps)
    if show_progress:
        frames = progress(frames, total=info.frames or None, desc=f"cues of {Path(path).name}")
    try:
        return recording_cues(frames, fps=info.fps, analysis_width_px=analysis_width_px, to_grid=to_grid, grid=grid,
                              appearance=appearance)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


# ---------------------------------------------------------------------------------------------- correlation


def _resample(sig: MotionSignal, rate_hz: float, highpass_s: float,
              lowpass_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (px/s) on a uniform grid from t = 0, band-passed, and a validity mask. (M, 2), (M,)."""
    t, v = sig.velocity()
    if np.isfinite(v).all(axis=1).sum() < 3:
        raise InputError("the phase correlation found no clear shift between frames (blank or featureless "
                         "video?); no usable motion to synchronise on")
    return _band_series(t, v, fps=sig.fps, rate_hz=rate_hz, highpass_s=highpass_s, lowpass_hz=lowpass_hz)


def _band_series(t: np.ndarray, v: np.ndarray, *, fps: float, rate_hz: float, highpass_s: float,
                 lowpass_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples ``v`` (N, C) at times ``t`` (N,) on a uniform grid from t = 0, band-passed; (M, C) and (M,) valid."""
    from scipy.signal import butter, sosfiltfilt

    ok = np.isfinite(v).all(axis=1)
    grid = np.arange(0.0, t[-1] + 0.5 / fps, 1.0 / rate_hz)
    out = np.zeros((len(grid), v.shape[1]))
    if ok.sum() < 3:
        return out, np.zeros(len(grid), bool)
    for c in range(v.shape[1]):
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


def _pooled_scores(a: np.ndarray, b: np.ndarray, lags: np.ndarray, min_overlap: int) -> np.ndarray:
    """Pooled normalised correlation at each integer lag L: sum_c a[i, c] b[i - L, c] over the overlap,
    over the square root of both energies there. a, b : (Na, C), (Nb, C), zero where invalid."""
    from scipy.signal import fftconvolve

    na, nb = len(a), len(b)
    cross = fftconvolve(a, b[::-1], mode="full", axes=0).sum(axis=1)  # cross[L + nb - 1] = sum_i a[i] b[i - L]
    ea = np.concatenate([[0.0], np.cumsum((a ** 2).sum(axis=1))])
    eb = np.concatenate([[0.0], np.cumsum((b ** 2).sum(axis=1))])
    scores = np.full(len(lags), np.nan)
    for n, L in enumerate(lags):
        i0, i1 = max(0, L), min(na, nb + L)
        if i1 - i0 < min_overlap:
            continue
        energy = (ea[i1] - ea[i0]) * (eb[i1 - L] - eb[i0 - L])
        if energy > 0:
            scores[n] = cross[L + nb - 1] / math.sqrt(energy)
    return scores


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


@dataclass(frozen=True)
class CueResult:
    """One cue's measurement of the offset.

    Attributes
    ----------
    name : str
        ``global motion``, ``local motion`` or ``appearance``.
    offset_s : float
        Where its curve peaks (NaN when it could not be measured).
    score : float
        The peak's height (its own scale: 0-1 correlations).
    peak_ratio : float
        The peak over the next separate peak at least ``exclusion_s`` away.
    decided : bool
        Score, ratio and z at or above the cue's minimums, and both halves of the overlap agree.
    note : str
        Why it did not decide (for the refusal), or empty.
    lags_s, scores : ndarray
        Its curve.
    z : float
        The peak's height above the curve's median in robust standard deviations (1.4826 MAD).
    """

    name: str
    offset_s: float
    score: float
    peak_ratio: float
    decided: bool
    note: str
    lags_s: np.ndarray = field(repr=False)
    scores: np.ndarray = field(repr=False)
    z: float = math.nan

    def to_json(self) -> dict:
        def num(v: float):
            return v if math.isfinite(v) else None
        return {"cue": self.name, "offset_s": num(self.offset_s), "score": num(self.score),
                "peak_ratio": num(self.peak_ratio), "z": num(self.z), "decided": self.decided, "note": self.note}


def _second_peak(lags_s: np.ndarray, scores: np.ndarray, k: int, exclusion_s: float) -> float:
    """The highest separate peak of the curve more than ``exclusion_s`` from index ``k``.

    A peak is a local maximum or the end of a measured stretch (a peak the
    search range cut); the main peak's own slopes are no rival, so a single
    broad hump (appearance on a steady flight) stands alone.
    """
    finite = np.isfinite(scores)
    s = np.where(finite, scores, -np.inf)
    left = np.concatenate([[-np.inf], s[:-1]])
    right = np.concatenate([s[1:], [-np.inf]])
    peak = finite & (s >= left) & (s >= right)
    far = np.abs(lags_s - lags_s[k]) > exclusion_s
    cand = peak & far
    return float(s[cand].max()) if cand.any() else 0.0


def _halves_agree(a: np.ndarray, b: np.ndarray, offset_s: float, lags: np.ndarray, rate: float, scorer,
                  tolerance_s: float) -> tuple[bool, tuple[float, float]]:
    """Whether each half of the overlap, on its own, peaks at ``offset_s`` (within ``tolerance_s``).

    A true offset holds all along the recordings; a chance match of two unrelated
    signals is one coincidence in one stretch. a, b : (Na, C), (Nb, C) as for
    the cue's ``scorer`` (:func:`_pooled_scores` or :func:`_lagged_scores`).
    """
    L = int(round(offset_s * rate))
    i0, i1 = max(0, L), min(len(a), len(b) + L)
    mid = (i0 + i1) // 2
    peaks = []
    for h0, h1 in ((i0, mid), (mid, i1)):
        if h1 - h0 < 4:
            return False, (math.nan, math.nan)
        # a[h0 + i] against b[h0 + i - L']: the half alone, lags shifted by h0
        sc = scorer(a[h0:h1], b, lags - h0, int(0.9 * (h1 - h0)))
        if not np.isfinite(sc).any():
            return False, (math.nan, math.nan)
        peaks.append(float(lags[int(np.nanargmax(sc))] / rate))
    return all(abs(p - offset_s) <= tolerance_s for p in peaks), (peaks[0], peaks[1])


def _peak_z(scores: np.ndarray, score: float) -> float:
    """How many robust standard deviations (1.4826 MAD) the peak stands above the curve's median."""
    s = scores[np.isfinite(scores)]
    if len(s) < 10:
        return math.nan
    med = float(np.median(s))
    mad = 1.4826 * float(np.median(np.abs(s - med)))
    return (score - med) / mad if mad > 0 else math.inf


def _cue(name: str, lags_s: np.ndarray, scores: np.ndarray, *, min_score: float, min_ratio: float,
         min_z: float, exclusion_s: float, halves=None, note: str = "") -> CueResult:
    """One cue's verdict on its curve: it decides when the peak is high enough (``min_score``), stands
    clear of the next separate peak (``min_ratio``) and of the curve's spread (``min_z``), and each half
    of the overlap on its own peaks there too (``halves(offset) -> (agree, (first, second))``)."""
    nan = math.nan
    if note or not np.isfinite(scores).any():
        return CueResult(name, nan, nan, nan, False, note or "never measured", lags_s, scores)
    offset, score, k = _peak(lags_s, scores)
    finite = np.flatnonzero(np.isfinite(scores))
    second = _second_peak(lags_s, scores, k, exclusion_s)
    ratio = score / second if second > 0 else math.inf
    z = _peak_z(scores, score)
    at = f"best {score:.2f} at {offset:+.3f} s"
    why = ""
    if score < min_score:
        why = f"{at}, needs >= {min_score:g}"
    elif lags_s[finite[0]] > offset - exclusion_s or lags_s[finite[-1]] < offset + exclusion_s:
        why = f"{at}, but too few other offsets could be compared (recordings too short for the search)"
    elif ratio < min_ratio:
        why = f"{at}, only {ratio:.2f}x the next peak (needs >= {min_ratio:g})"
    elif not z >= min_z:
        why = f"{at}, only {z:.1f} spreads above the other offsets (needs >= {min_z:g})"
    elif halves is not None:
        agree, (h1, h2) = halves(offset)
        if not agree:
            why = f"{at}, but the two halves of the overlap peak at {h1:+.3f} and {h2:+.3f} s"
    return CueResult(name, float(offset), float(score), float(ratio), not why, why, lags_s, scores, z=float(z))


def _local_motion_scores(visible: SceneSignal, ir: SceneSignal, lags: np.ndarray, rate: float, min_overlap: int,
                         config: SyncConfig) -> tuple[np.ndarray, str, list | None]:
    """The local-motion curve (pooled correlation of the regions' frame-difference energy), or a note why not."""
    both = np.isfinite(visible.energy).all(axis=0) & np.isfinite(ir.energy).all(axis=0)
    if both.sum() == 0:
        return np.full(len(lags), np.nan), "the cameras share no region of the grid"
    lowpass = 0.4 * min(visible.fps, ir.fps)
    series = []
    for sig in (visible, ir):
        t = (np.arange(len(sig.energy)) + 0.5) / sig.fps
        out, valid = _band_series(t, sig.energy[:, both], fps=sig.fps, rate_hz=rate, highpass_s=config.highpass_s,
                                  lowpass_hz=lowpass)
        series.append(np.where(valid[:, None], out, 0.0))
    for name, sig in zip(("visible", "IR"), series):
        if not np.any(np.abs(sig) > 1e-6):
            return np.full(len(lags), np.nan), f"nothing moves in the {name} recording", None
    return _pooled_scores(series[0], series[1], lags, min_overlap), "", series


def _appearance_scores(visible: SceneSignal, ir: SceneSignal, lags_s: np.ndarray, min_overlap_s: float,
                       tolerance_s: float, samples: int = 400) -> tuple[np.ndarray, str, object]:
    """Mean normalised correlation of the two cameras' gradient magnitudes on the grid, at each offset.

    Visible frame ``k`` (up to ``samples`` of them, evenly spread) is compared
    with the IR at its moment under each offset, interpolated linearly
    between the two IR frames either side (the similarities, not the images).
    Returns the curve, a note why it was not measured (or empty), and the
    halves test for :func:`_cue`.
    """
    if visible.appearance is None or ir.appearance is None:
        return np.full(len(lags_s), np.nan), "not tried (needs the calibration: --calibration)", None
    mask = visible.coverage & ir.coverage
    if mask.sum() < 64:
        return np.full(len(lags_s), np.nan), "the IR's field covers too little of the visible's", None

    def unit(x: np.ndarray) -> np.ndarray:
        x = x[:, mask].astype(np.float32)
        x -= x.mean(axis=1, keepdims=True)
        n = np.linalg.norm(x, axis=1, keepdims=True)
        return np.divide(x, n, out=np.zeros_like(x), where=n > 1e-6)

    nv, ni = len(visible.appearance), len(ir.appearance)
    ks = np.unique(np.linspace(0, nv - 1, min(samples, nv)).round().astype(int))
    sim = unit(visible.appearance[ks]) @ unit(ir.appearance).T  # (len(ks), ni)
    tv = ks / visible.fps

    def curve(lags: np.ndarray, use: np.ndarray, need_s: float) -> np.ndarray:
        pos = (tv[None, use] - lags[:, None]) * ir.fps  # IR frame position of each sample under each offset
        inside = (pos >= 0) & (pos <= ni - 1)
        j0 = np.clip(np.floor(pos).astype(int), 0, max(ni - 2, 0))
        frac = np.clip(pos - j0, 0.0, 1.0)
        rows = np.broadcast_to(np.flatnonzero(use), pos.shape)
        j1 = np.minimum(j0 + 1, ni - 1)
        val = (1 - frac) * sim[rows, j0] + frac * sim[rows, j1]
        count = inside.sum(axis=1)
        span = np.where(inside, tv[None, use], np.nan)
        with np.errstate(invalid="ignore"):
            covered = np.nanmax(span, axis=1, initial=-np.inf) - np.nanmin(span, axis=1, initial=np.inf)
        return np.where((count >= 3) & (covered >= need_s - 1.0 / visible.fps),
                        np.where(inside, val, 0.0).sum(axis=1) / np.maximum(count, 1), np.nan)

    def halves(offset_s: float) -> tuple[bool, tuple[float, float]]:
        t0, t1 = max(0.0, offset_s), min(nv / visible.fps, offset_s + ni / ir.fps)
        mid = 0.5 * (t0 + t1)
        peaks = []
        for h0, h1 in ((t0, mid), (mid, t1)):
            use = (tv >= h0) & (tv < h1)
            sc = curve(lags_s, use, 0.9 * (h1 - h0)) if use.sum() >= 3 else np.full(len(lags_s), np.nan)
            if not np.isfinite(sc).any():
                return False, (math.nan, math.nan)
            peaks.append(float(lags_s[int(np.nanargmax(sc))]))
        return all(abs(p - offset_s) <= tolerance_s for p in peaks), (peaks[0], peaks[1])

    return curve(lags_s, np.ones(len(tv), bool), min_overlap_s), "", halves


def estimate_offset(visible: MotionSignal | RecordingCues, ir: MotionSignal | RecordingCues,
                    config: SyncConfig = SyncConfig()) -> SyncResult:
    """The IR recording's start on the visible clock, from every cue the two recordings carry.

    Parameters
    ----------
    visible, ir : MotionSignal or RecordingCues
        From :func:`motion_signal` (global motion only) or :func:`recording_cues`
        (any frame rates, any sizes; local motion and appearance when both
        carry a ``scene`` on the same grid).
    config : SyncConfig

    Returns
    -------
    SyncResult
        ``cue`` names the cue that decided; ``cues`` holds every cue's measurement.

    Raises
    ------
    InputError
        When no cue decides (each one's reason in the message), the deciding
        cues disagree, or the recordings are shorter than the overlap needed.
    """
    vc = visible if isinstance(visible, RecordingCues) else RecordingCues(visible, None)
    ic = ir if isinstance(ir, RecordingCues) else RecordingCues(ir, None)
    vm, im = vc.motion, ic.motion
    rate = config.rate_hz
    vis_len_s, ir_len_s = vm.frames / vm.fps, im.frames / im.fps
    min_overlap_s = max(config.min_overlap_s, config.min_overlap_fraction * min(vis_len_s, ir_len_s))
    min_overlap_s = min(min_overlap_s, min(vis_len_s, ir_len_s))
    if min(vis_len_s, ir_len_s) < config.min_length_s:
        raise InputError(f"the recordings last {vis_len_s:.1f} s and {ir_len_s:.1f} s; sync needs at "
                         f"least {config.min_length_s:g} s of both; use longer recordings")
    max_lag = int(round(config.max_offset_s * rate))
    lags = np.arange(-max_lag, max_lag + 1)
    lags_s = lags / rate
    min_overlap = int(min_overlap_s * rate * 0.999)
    cues: list[CueResult] = []

    # global motion: the whole picture's shift, as the two cameras of one rigid mount turn together
    lowpass = 0.4 * min(vm.fps, im.fps)
    a = b = None
    note = ""
    try:
        a, va = _resample(vm, rate, config.highpass_s, lowpass)
        b, vb = _resample(im, rate, config.highpass_s, lowpass)
    except InputError as exc:
        note = str(exc)
    if a is not None:
        a = np.where(va[:, None], a, 0.0)
        b = np.where(vb[:, None], b, 0.0)
        for name, sig in (("visible", a), ("IR", b)):
            if not note and not np.any(np.abs(sig) > 1e-6):
                note = f"the {name} picture does not move"
    frame_s = 1.0 / max(vm.fps, im.fps)
    tol = 2 * frame_s

    def halves_of(x: np.ndarray, y: np.ndarray, scorer):
        return lambda offset: _halves_agree(x, y, offset, lags, rate, scorer, tol)

    g_scores = np.full(len(lags), np.nan) if note else _lagged_scores(a, b, lags, min_overlap)
    cues.append(_cue("global motion", lags_s, g_scores, min_score=config.min_score, min_ratio=config.min_peak_ratio,
                     min_z=config.min_z, exclusion_s=config.exclusion_s, note=note,
                     halves=None if note else halves_of(a, b, _lagged_scores)))
    # local motion and appearance: on the common grid
    if vc.scene is not None and ic.scene is not None:
        l_scores, note, series = _local_motion_scores(vc.scene, ic.scene, lags, rate, min_overlap, config)
        cues.append(_cue("local motion", lags_s, l_scores, min_score=config.local_min_score,
                         min_ratio=config.local_min_peak_ratio, min_z=config.min_z, exclusion_s=config.exclusion_s,
                         note=note, halves=None if note else halves_of(series[0], series[1], _pooled_scores)))
        ap_scores, note, ap_halves = _appearance_scores(vc.scene, ic.scene, lags_s, min_overlap_s, tol)
        cues.append(_cue("appearance", lags_s, ap_scores, min_score=config.appearance_min_score,
                         min_ratio=config.appearance_min_peak_ratio, min_z=config.min_z,
                         exclusion_s=config.exclusion_s, note=note, halves=ap_halves))
    decided = [c for c in cues if c.decided]
    if not decided:
        tried = "; ".join(f"{c.name}: {c.note}" for c in cues)
        missing = "" if len(cues) > 1 else " (local motion and appearance need the recordings' frames)"
        raise InputError(f"no cue decides the offset ({tried}){missing}; are both recordings of the same "
                         f"scene at the same time, and does something move (the camera, or people in view)?")
    offs = [c.offset_s for c in decided]
    if max(offs) - min(offs) > 2 * frame_s:
        raise InputError("the cues disagree: " + "; ".join(f"{c.name} {c.offset_s:+.3f} s" for c in decided)
                         + "; check that both recordings are of the same scene, or cut the stretch where they agree")
    best = max(decided, key=lambda c: (c.peak_ratio, c.score))
    offset = best.offset_s
    # refine with global motion where it has a peak of its own near the deciding cue's: when the camera
    # moves it is precise to a fraction of a frame even where its peak alone was not clear (a steady flight),
    # while appearance (a broad hump) and local motion (frame differences of a moving camera) are coarser
    g = cues[0]
    refined_by = ""
    if best is not g and np.isfinite(g.scores).any():
        near = np.flatnonzero(np.abs(lags_s - offset) <= max(0.15, 3 * frame_s))
        seg = g.scores[near]
        if np.isfinite(seg).all():
            k = int(np.argmax(seg))
            if 0 < k < len(seg) - 1 and seg[k] >= config.min_score:
                offset, _, _ = _peak(lags_s[near], seg)
                refined_by = g.name
    ir_fps_measured = im.fps
    win_off: list[float] = []
    win_mid: list[float] = []
    vis_end = vis_len_s
    if a is not None and not cues[0].note:
        offset, ir_fps_measured, win_off, win_mid = _clock_rate(a, b, offset, vm, im, config)
    overlap = max(0.0, min(vis_end, offset + ir_len_s) - max(0.0, offset))
    return SyncResult(offset_s=float(offset), visible_fps=vm.fps, ir_fps=im.fps,
                      ir_fps_measured=float(ir_fps_measured), score=float(best.score),
                      peak_ratio=float(best.peak_ratio),
                      window_offsets_s=tuple(float(v) for v in win_off),
                      window_centres_s=tuple(float(v) for v in win_mid), overlap_s=float(overlap),
                      visible_frames=vm.frames, ir_frames=im.frames, lags_s=best.lags_s, scores=best.scores,
                      cue=best.name, cues=tuple(cues), refined_by=refined_by)


def _clock_rate(a: np.ndarray, b: np.ndarray, offset: float, visible: MotionSignal, ir: MotionSignal,
                config: SyncConfig) -> tuple[float, float, list[float], list[float]]:
    """The offset measured again in windows along the visible recording, for a clock-rate difference.

    Returns the offset, the IR frame rate on the visible clock, and the windows' offsets and centres.
    """
    rate = config.rate_hz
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
    return offset, ir_fps_measured, win_off, win_mid


def sync_files(visible_path: str | Path, ir_path: str | Path, config: SyncConfig = SyncConfig(), *,
               show_progress: bool = False, W_ir_to_visible: np.ndarray | None = None,
               visible_fps: float | None = None, ir_fps: float | None = None) -> SyncResult:
    """:func:`estimate_offset` of two recordings (video files or frame sequences), with every cue.

    Parameters
    ----------
    W_ir_to_visible : ndarray, (3, 3), optional
        The calibration's IR -> visible homography; without it the IR is
        taken to see the visible's field (a registered pair) for local motion,
        and the appearance cue is not tried.
    visible_fps, ir_fps : float, optional
        Frame rates of frame sequences (a video's container rate otherwise).
    """
    from concurrent.futures import ThreadPoolExecutor

    from stimuli.video import video_info

    vsize = video_info(visible_path, fps=visible_fps).size
    isize = video_info(ir_path, fps=ir_fps).size
    grid = grid_size(vsize)
    to_grids = (to_grid_matrix(vsize, vsize), to_grid_matrix(isize, vsize, W_ir_to_visible))
    # the two recordings in two threads: OpenCV decodes and correlates without holding the GIL
    with ThreadPoolExecutor(max_workers=2) as pool:
        # without a calibration the grids line up only roughly (exactly for a registered pair): local motion
        # per region tolerates that, the appearance of two bands is compared only through W
        jobs = [pool.submit(cues_of_file, p, analysis_width_px=config.analysis_width_px, fps=f,
                            show_progress=show_progress and i == 0, to_grid=m, grid=grid,
                            appearance=W_ir_to_visible is not None)
                for i, (p, f, m) in enumerate(((visible_path, visible_fps, to_grids[0]),
                                               (ir_path, ir_fps, to_grids[1])))]
        vis, ir = (j.result() for j in jobs)
    return estimate_offset(vis, ir, config)


def plot_correlation(result: SyncResult, path: str | Path) -> None:
    """Write a PNG of the correlation curve, the peak, and the per-window offsets."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), gridspec_kw={"width_ratios": [3, 2]})
    ax = axes[0]
    for c in result.cues or ():
        if c.name != result.cue and np.isfinite(c.scores).any():
            ax.plot(c.lags_s, c.scores, lw=0.6, alpha=0.6, label=c.name)
    ax.plot(result.lags_s, result.scores, lw=0.8, color="0.25", label=f"{result.cue} (decided)")
    ax.axvline(result.offset_s, color="tab:red", lw=1)
    ax.set_xlabel("offset: visible time of the IR recording's first frame (s)")
    ax.set_ylabel("correlation (0-1)")
    ax.legend(loc="upper right", fontsize=7)
    ax.set_title(f"offset {result.offset_s:+.3f} s by {result.cue}, score {result.score:.2f}, "
                 f"peak ratio {result.peak_ratio:.2f}", fontsize=9)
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
             visible_fps: float | None = None, start_s: float, length_s: float, out_visible: str | Path,
             out_ir: str | Path,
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
        None: the container's (an IR frame sequence needs it).
    visible_fps : float or None
        The frame rate of a visible frame sequence (None: the container's).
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
    vinfo, iinfo = video_info(visible_path, fps=visible_fps), video_info(ir_path)
    ir_fps = float(iinfo.fps if ir_fps is None else ir_fps)
    for name, fps, opt in (("visible", vinfo.fps, "--visible-fps"), ("IR", ir_fps, "--ir-fps")):
        if not (fps > 0 and math.isfinite(fps)):
            raise InputError(f"the {name} recording has no frame rate of its own (a frame sequence); give it "
                             f"with {opt}")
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
