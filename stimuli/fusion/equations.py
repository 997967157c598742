"""Thesis Eq. 2.5 and 2.6 on frames that are already aligned: the overlay colour table, the heat
overlay, the fused frame, and the grey level t a threshold option resolves to on a frame.

Definitions
-----------
All images are numpy arrays, uint8. Colour frames are BGR, shape (H, W, 3);
IR frames are grey, shape (H, W) (a BGR-decoded IR frame (H, W, 3) is turned
into grey with ``cv2.COLOR_BGR2GRAY``).

- Overlay, Eq. 2.5: ``O(x, y) = HSV(H, I/255, I/255)`` where ``I(x, y) > t``
  and black elsewhere, rounded to the nearest grey level (BGR uint8).
  The hue ``H`` is in degrees (0-360; 300 is the thesis' magenta; OpenCV's
  8-bit hue scale would call it 150).
- Fused frame, Eq. 2.6: ``F = V (1 - alpha) + O alpha`` where ``I > t``,
  ``F = V`` elsewhere; the threshold is strict. Computed per channel in
  floating point from the uint8 overlay and rounded to nearest
  (``cv2.addWeighted``): within 1 grey level of the exact real-valued
  Eq. 2.5/2.6 (tested against ``colorsys`` for every (V, I) pair).

The threshold options are described in :mod:`stimuli.fusion.settings`;
:func:`fuse` and :func:`heat_overlay` decide an adaptive one on the IR frame
they are given. The defaults are :data:`~stimuli.fusion.settings.THESIS_FUSION`'s.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Protocol

import cv2
import numpy as np

from stimuli.fusion.settings import THESIS_FUSION, ThresholdSpec, _check_alpha, _check_hue, global_parameters, \
    parse_threshold, scene_parameters


class _BlendBuffers(Protocol):
    """Work buffers :func:`_blend` may write into instead of allocating (``stimuli.fusion.tiles._Scratch``
    is one): ``mask`` (h, w) uint8, ``packed`` (h, w) int32 and ``colour`` (h, w, 3) uint8, each the shape
    of the block blended. A protocol, so this module needs nothing from the tile accelerator above it."""

    mask: np.ndarray
    packed: np.ndarray
    colour: np.ndarray


#: Robust standard deviation per unit of MAD for normal data (1 / Phi^-1(3/4)).
MAD_TO_SIGMA = 1.4826
#: Frames with at least this many pixels have their scene statistics counted on every second row.
SCENE_SUBSAMPLE_PIXELS = 65536
#: The scene threshold's upper-tail quantile, and its distance from the median in standard deviations of a
#: normal distribution (Phi^-1(0.9) = 1.2816): the background's spread on its warm side.
SCENE_TAIL_QUANTILE = 0.9
SCENE_TAIL_Z = 1.2815516
#: The local threshold's reduced grid: one cell per LOCAL_STEP = (x, y) IR pixels, and its median window
#: LOCAL_KSIZE cells square, i.e. 80 x 20 IR pixels: wider than a person but at the closest range of the
#: real recordings (docs/fusion.md), so a wall, a roof or a strip of building is background; low, so that a
#: person, taller than wide, does not fill it either. Whole cells, so cv2.INTER_AREA takes its fast path,
#: and a 5-cell median, cv2.medianBlur's fast one (a 7-cell or a 15-cell one took 1.5-10x as long, measured).
LOCAL_STEP = (16, 4)
LOCAL_KSIZE = 5
#: Standard deviation per unit of mean absolute deviation for normal data (sqrt(pi / 2)).
MEAN_ABS_TO_SIGMA = 1.2533141
#: The scene rule's spread is at least the frame's robust standard deviation, or this many times the frame's
#: median local texture where that is less (measured on the real stills and recordings, docs/fusion.md).
SCENE_NOISE_TEXTURES = 8.0
#: Sub-levels per grey level of the scene rule's texture (its deviations are averaged as 16-bit integers).
_TEXTURE_SCALE = 16
#: The scene rule's frame-wide statistics are counted on every n-th row and column, n the largest with at
#: least this many pixels left (640x480: every 4th, 19200 pixels; 360x270: every 2nd).
SCENE_SAMPLE_PIXELS = 16384


# ---------------------------------------------------------------- frames

def _check_bgr(frame: object, name: str, size: tuple[int, int] | None = None) -> np.ndarray:
    """``frame`` must be a (H, W, 3) uint8 array, of (W, H) == ``size`` if given."""
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"{name} must be a numpy array (H, W, 3) uint8 BGR, got {type(frame).__name__}")
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ValueError(f"{name} must be (H, W, 3) uint8 BGR, got shape {frame.shape} dtype {frame.dtype}")
    if size is not None and (frame.shape[1], frame.shape[0]) != tuple(size):
        raise ValueError(f"{name} is {frame.shape[1]}x{frame.shape[0]}, expected {size[0]}x{size[1]} "
                         f"(the calibrated image size)")
    return frame


def as_grey(frame: object, name: str = "ir", size: tuple[int, int] | None = None) -> np.ndarray:
    """An IR frame as (H, W) uint8 grey.

    Parameters
    ----------
    frame : ndarray, (H, W) or (H, W, 1) or (H, W, 3) BGR, uint8
        A BGR frame (as decoded from a video file) is converted with
        ``cv2.COLOR_BGR2GRAY``.
    name : str
        Used in error messages.
    size : tuple of int, optional
        Expected (width, height).

    Raises
    ------
    ValueError
        On another shape, dtype or size.
    """
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"{name} must be a numpy array (H, W) or (H, W, 3) uint8, got {type(frame).__name__}")
    if frame.dtype != np.uint8 or not (frame.ndim == 2 or (frame.ndim == 3 and frame.shape[2] in (1, 3))):
        raise ValueError(f"{name} must be (H, W) grey or (H, W, 3) BGR uint8, "
                         f"got shape {frame.shape} dtype {frame.dtype}")
    if size is not None and (frame.shape[1], frame.shape[0]) != tuple(size):
        raise ValueError(f"{name} is {frame.shape[1]}x{frame.shape[0]}, expected {size[0]}x{size[1]} "
                         f"(the calibrated image size)")
    if frame.ndim == 3:
        frame = frame[:, :, 0] if frame.shape[2] == 1 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    return frame


# ------------------------------------------------------------- the equations

def heat_colour_table(hue_deg: float = THESIS_FUSION.hue_deg) -> np.ndarray:
    """The overlay colour of every IR grey level: ``HSV(H, I/255, I/255)``.

    Parameters
    ----------
    hue_deg : float
        Hue in degrees, 0-360 (360 is the same as 0).

    Returns
    -------
    ndarray, shape (256, 3), uint8
        Row I is the BGR colour of grey level I, rounded to nearest (the
        threshold is not applied here).
    """
    hue = _check_hue(hue_deg) % 360.0
    level = np.arange(256, dtype=np.float32) / np.float32(255.0)
    hsv = np.stack([np.full(256, hue, dtype=np.float32), level, level], axis=-1).reshape(1, 256, 3)
    bgr = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)  # float input: H in degrees, S and V in 0-1
    return np.clip(np.rint(bgr.reshape(256, 3) * 255.0), 0, 255).astype(np.uint8)


def grey_histogram(ir: np.ndarray) -> np.ndarray:
    """The 256-bin histogram of a (H, W) uint8 frame, (256,) int64 (``cv2.calcHist``, faster than numpy's bincount)."""
    return cv2.calcHist([ir], [0], None, [256], [0, 256]).ravel().astype(np.int64)


def _median_and_mad(ir: np.ndarray, subsample: bool = True) -> tuple[np.ndarray, int, int]:
    """(histogram, lower median, MAD) of a (H, W) uint8 frame, counted on every second row of a large one
    (with ``subsample``; else on every pixel).

    The MAD's histogram of deviations d is ``hist[m + d] + hist[m - d]``: O(pixels) + O(256).
    """
    sample = ir[::2] if subsample and ir.size >= SCENE_SUBSAMPLE_PIXELS else ir
    hist = grey_histogram(sample)
    need = (int(sample.size) + 1) // 2
    med = int(np.searchsorted(np.cumsum(hist), need))
    dev = np.zeros(256, np.int64)
    dev[: 256 - med] += hist[med:]
    dev[1: med + 1] += hist[med - 1::-1] if med > 0 else 0
    return hist, med, int(np.searchsorted(np.cumsum(dev), need))


def scene_statistics(ir: np.ndarray) -> tuple[int, float]:
    """(m, s) of the frame-wide ``global`` threshold: the median grey level and the background's spread on its warm side.

    Parameters
    ----------
    ir : ndarray, (H, W) uint8

    Returns
    -------
    median : int
        The lower median (lowest level with at least half the pixels at or below it).
    sigma : float
        The larger of the robust standard deviation ``1.4826 * max(MAD, 1)``
        (MAD the lower median of ``|I - median|``) and the warm tail's
        ``(Q90 - median) / 1.2816`` (Q90 the lower 90th percentile), in grey levels.

    Notes
    -----
    For a symmetric background both are the standard deviation. Real scenes
    are often skewed: auto-gained IR of a street or of smoke (M3SVD) has a
    dark bulk and a long warm tail of walls, windows and sunlit ground that
    the MAD, set by the bulk, does not see; the tail's own quantile does, so
    that the threshold sits above the background's warm side rather than
    inside it (docs/fusion.md gives what each measured on which clip).

    All come from one histogram, O(pixels) + O(256): the MAD's histogram of
    deviations d is ``hist[m + d] + hist[m - d]``. ``np.median`` on the frame
    gives the same median for odd pixel counts (tested). Frames of
    :data:`SCENE_SUBSAMPLE_PIXELS` pixels or more are counted on every second
    row (the histogram is most of the cost); on the four real frames of
    ../shared/real/stills/flirpy the statistics are the same as the whole frame's
    (tested).
    """
    hist, med, mad = _median_and_mad(ir)
    return med, _scene_sigma(hist, med, mad)


def _scene_sigma(hist: np.ndarray, med: int, mad: int) -> float:
    """The larger of the MAD's robust standard deviation and the warm tail's, from the frame's histogram."""
    q_tail = int(np.searchsorted(np.cumsum(hist), math.ceil(SCENE_TAIL_QUANTILE * int(hist.sum()))))
    return max(MAD_TO_SIGMA * max(mad, 1), (q_tail - med) / SCENE_TAIL_Z)


def scene_threshold(median: float, sigma: float, k: float) -> int:
    """t = floor(median + k sigma), at most 254 (a saturated pixel is hot), at least 0."""
    return int(min(254, max(0, math.floor(median + k * sigma))))


def _work(work: dict | None, name: str, shape: tuple[int, ...]) -> np.ndarray | None:
    """A reusable uint8 buffer of ``shape`` from ``work`` (None without one: OpenCV allocates)."""
    if work is None:
        return None
    buf = work.get(name)
    if buf is None or buf.shape != shape:
        buf = work[name] = np.empty(shape, np.uint8)
    return buf


def frame_statistics(ir: np.ndarray) -> tuple[int, float, float]:
    """(m, s, s_warm) of a (H, W) uint8 frame for the scene rule: the lower median grey level, the robust
    standard deviation ``1.4826 * max(MAD, 1)`` and the larger of s and the warm tail's
    ``(Q90 - median) / 1.2816`` (:func:`scene_statistics`' spread), grey levels, from a regular sample.

    The sample is every n-th row and column, n the largest that leaves at least
    :data:`SCENE_SAMPLE_PIXELS` pixels (every 4th at 640x480): a regular grid is an unbiased sample
    of the grey levels, and its 256-bin histogram costs a tenth of the whole frame's.
    """
    n = max(1, math.isqrt(int(ir.size) // SCENE_SAMPLE_PIXELS))
    sample = np.ascontiguousarray(ir[::n, ::n]) if n > 1 else ir
    hist, med, mad = _median_and_mad(sample, subsample=False)
    return med, MAD_TO_SIGMA * max(mad, 1), _scene_sigma(hist, med, mad)


def _scene_hot(ir: np.ndarray, k: float, work: dict | None = None,
               stats: tuple[float, float, float] | None = None) -> tuple[np.ndarray, int, int, float]:
    """The scene rule on one frame: (grey, t, painted pixels, the rule's lowest value before the clamp).

    ``stats``: (m, s, s_warm) to use instead of the frame's own :func:`frame_statistics` (a window of
    frames). See :func:`local_threshold_map` and :func:`local_hot_grey`.
    """
    level, wanted, lowest = _scene_level(ir, k, work, stats, skip_if_cool=True)
    if level is None:  # no pixel above the lowest threshold of the frame: nothing hot, no full-size map
        return ir, lowest, 0, wanted
    hot = cv2.compare(ir, level, cv2.CMP_GT, dst=_work(work, "hot", ir.shape))
    grey = _work(work, "grey", ir.shape)
    count = cv2.countNonZero(hot)
    if not count:
        t = int(cv2.minMaxLoc(level)[0])
        return cv2.min(ir, t, dst=grey), t, 0, wanted
    t = int(cv2.minMaxLoc(ir, hot)[0]) - 1
    grey = cv2.min(ir, t, dst=grey)
    cv2.copyTo(ir, hot, grey)
    return grey, t, count, wanted


def _scene_level(ir: np.ndarray, k: float, work: dict | None, stats: tuple[float, float, float] | None,
                 skip_if_cool: bool = False) -> tuple[np.ndarray | None, float, int]:
    """(T, wanted, lowest): :func:`local_threshold_map`, the lowest value of the rule before its 0-254 clamp,
    and the lowest threshold of the frame; T is None with ``skip_if_cool`` when no pixel is above that."""
    h, w = ir.shape
    sx, sy = LOCAL_STEP
    gw, gh = max(1, w // sx), max(1, h // sy)
    cw, ch = min(w, gw * sx), min(h, gh * sy)
    core = ir[:ch, :cw]
    if cw == gw * sx and ch == gh * sy:
        # Background and texture from every second pixel of every second row (cv2.INTER_NEAREST at half
        # size): the cells are whole there too, the four full-size passes cost a quarter, and a pixel's
        # deviation from its background is the frame's own (2 x 2 means would halve a white noise's).
        fine = cv2.resize(core, (cw // 2, ch // 2), interpolation=cv2.INTER_NEAREST)
    else:  # a frame smaller than one cell: its own pixels
        fine = core
    small = cv2.resize(fine, (gw, gh), interpolation=cv2.INTER_AREA)
    bg_small = cv2.medianBlur(small, LOCAL_KSIZE)
    bg = cv2.resize(bg_small, (fine.shape[1], fine.shape[0]), interpolation=cv2.INTER_LINEAR)
    # the deviations in 1/16 grey levels (16-bit), so that the cells' mean keeps a texture of 1-2 levels
    # from rounding to a whole level (a white noise of 2 levels has a mean deviation of 1.6)
    dev16 = cv2.multiply(cv2.absdiff(fine, bg, dst=bg), _TEXTURE_SCALE, dtype=cv2.CV_16U)
    dev = cv2.resize(dev16, (gw, gh), interpolation=cv2.INTER_AREA)
    texture = cv2.medianBlur(dev, LOCAL_KSIZE)
    s_local = texture.astype(np.float32) * np.float32(MEAN_ABS_TO_SIGMA / _TEXTURE_SCALE)
    med, sigma, sigma_warm = frame_statistics(ir) if stats is None else stats
    # The spread's floor: the frame's robust standard deviation, but at most SCENE_NOISE_TEXTURES times the
    # frame's typical local texture: the MAD of a frame of a few large regions at different levels (a
    # dark street and a lit wall, LLVIP) is their difference, not the noise, and hid every person there.
    typical = _median(texture) * MEAN_ABS_TO_SIGMA / _TEXTURE_SCALE
    noise = max(MAD_TO_SIGMA, min(sigma, SCENE_NOISE_TEXTURES * typical))
    floor = np.float32(med + k / 2 * sigma_warm)  # the frame-wide rule at K / 2
    rule = np.maximum(bg_small + np.float32(k) * np.maximum(s_local, np.float32(noise)), floor)
    wanted = float(rule.min())
    t_small = np.floor(np.minimum(rule, np.float32(254.0))).astype(np.uint8)
    # the bilinear upsampling never goes below the grid's lowest level
    lowest = int(min(254.0, math.floor(wanted)))
    if skip_if_cool and int(cv2.minMaxLoc(ir)[1]) <= lowest:
        return None, wanted, lowest
    t = cv2.resize(t_small, (cw, ch), dst=_work(work, "t", (ch, cw)), interpolation=cv2.INTER_LINEAR)
    if (cw, ch) != (w, h):
        t = cv2.copyMakeBorder(t, 0, h - ch, 0, w - cw, cv2.BORDER_REPLICATE)
    return t, wanted, lowest


def _median(values: np.ndarray) -> float:
    """``np.median`` of a small array from one partition (np.median's own checks cost more than its work here)."""
    flat = values.reshape(-1)
    k = flat.size // 2
    if flat.size % 2:
        return float(np.partition(flat, k)[k])
    part = np.partition(flat, (k - 1, k))
    return (float(part[k - 1]) + float(part[k])) / 2


def local_threshold_map(ir: np.ndarray, k: float, work: dict | None = None,
                        stats: tuple[float, float, float] | None = None) -> np.ndarray:
    """The scene rule's threshold of every pixel: ``max(B + k max(s, s_local), m + k/2 s_warm)``, (H, W) uint8.

    Parameters
    ----------
    ir : ndarray, (H, W) uint8
    k : float
        Spreads above the local background (> 0).
    work : dict, optional
        Work buffers kept between calls (a :class:`FramePipeline` keeps one): the frame-size
        arrays are written into them instead of allocated (allocating and freeing a few frames'
        worth of memory every frame made the fused frame several times slower, measured).
    stats : tuple of float, optional
        (m, s, s_warm) instead of the frame's own :func:`frame_statistics` (the medians of a window
        of frames, ``scene:K:N``).

    Returns
    -------
    ndarray, (H, W) uint8
        T: a pixel is hot when ``I > T`` (one of ``work``'s buffers when given).

    Notes
    -----
    On a grid of one cell per :data:`LOCAL_STEP` pixels (``cv2.INTER_AREA``
    means): the background B is the median over :data:`LOCAL_KSIZE` cells
    square (``cv2.medianBlur``; 80 x 20 IR pixels), a robust local level that
    a compact warm body covering less than half the window does not move,
    while a wall or a strip of building wider than the window is its own
    background. s is the frame's robust standard deviation
    ``1.4826 max(MAD, 1)`` (the floor keeps a flat frame from painting its
    noise); s_local is the median, over the same window, of the cells' mean
    absolute deviation from B (measured on the frame at half resolution), times
    sqrt(pi/2) (a standard deviation for normal data): the background's own
    texture, so that the bright windows of a warm facade or a grille are not
    painted where a person on smooth ground is. And a hot pixel must be warm for
    the frame too: above the frame-wide ``global`` rule at K / 2 (m the median,
    s_warm :func:`scene_statistics`' warm-side spread; m, s and s_warm from
    :func:`frame_statistics`' sample), so that a pole or a door frame only a
    little warmer than the dark ground beside it is not painted (on M3SVD
    1230_1202's frames without a person this cut the painted share from 0.35 % to
    0.08 %, docs/fusion.md). At most 254 (the tie rule). T is computed on the
    grid, clipped to 0-254 and floored (I is an integer, so ``I > T`` is
    unchanged), then resized bilinearly (``cv2.INTER_LINEAR``, rounded). The grid
    covers the largest part of the frame that is a whole number of cells
    (``cv2.INTER_AREA``'s fast path); the last ``H mod 4`` rows and ``W mod 16``
    columns take the threshold of their neighbours (``cv2.BORDER_REPLICATE``).
    ``benchmarks/fusion.py --thresholds`` gives its cost against a fixed
    threshold (docs/fusion.md).
    """
    return _scene_level(ir, k, work, stats)[0]


def local_hot_grey(ir: np.ndarray, k: float, work: dict | None = None) -> tuple[np.ndarray, int]:
    """(grey, t) of the scene rule: ``grey > t`` is exactly the pixels with ``ir > local_threshold_map(ir, k)``.

    ``work``: as :func:`local_threshold_map`'s (``grey`` is then one of its buffers, valid until the
    next call).

    Returns
    -------
    grey : ndarray, (H, W) uint8
        ``ir`` at the hot pixels (their own colour in Eq. 2.5), ``min(ir, t)`` elsewhere.
    t : int
        One less than the coolest hot pixel's grey level (when nothing is hot, the lowest threshold
        of the frame, 254 only if the rule asks for the top level everywhere): the frame-wide grey
        level below which the rule paints nothing. Only the pixels the rule leaves cool are
        lowered to it, so a bilinear warp of ``grey`` crosses t between a hot pixel and its cool
        neighbour, as it crosses a fixed threshold (a cool pixel of 0 would paint a fringe).
    """
    grey, t, _, _ = _scene_hot(ir, k, work)
    return grey, t


def hot_grey(ir: np.ndarray, threshold: ThresholdSpec, work: dict | None = None) -> tuple[np.ndarray, int]:
    """(grey frame, t) such that ``grey > t`` is the pixels ``threshold`` makes hot on ``ir`` (H, W) uint8.

    ``ir`` itself and :func:`threshold_for_frame` for a frame-wide grey level;
    :func:`local_hot_grey`'s for the per-pixel ``"scene:K:N"`` (on this frame alone; with ``work``,
    its buffers).
    """
    scene = None if type(threshold) is int else scene_parameters(threshold)
    if scene is not None:
        return local_hot_grey(ir, scene[0], work)
    return ir, threshold_for_frame(ir, threshold)


def threshold_for_frame(ir: np.ndarray, threshold: ThresholdSpec) -> int:
    """The grey level t of Eq. 2.5 for one frame (pixels with I > t are hot).

    Parameters
    ----------
    ir : ndarray, (H, W) uint8
        The frame an adaptive threshold is computed on.
    threshold : int or str
        See :func:`parse_threshold`. A ``global`` threshold uses this frame alone
        (its window N is applied by :class:`FramePipeline`); the per-pixel
        ``scene`` rule has no single grey level (:func:`hot_grey`), and a temperature
        threshold cannot be resolved here (it needs the IR input's gain, see
        :meth:`stimuli.ir_input.IrInput.grey_threshold`).

    Returns
    -------
    int
        0-255. 255 means nothing is hot.
    """
    if type(threshold) is int and 0 <= threshold <= 255:
        return threshold
    spec = parse_threshold(threshold)
    if isinstance(spec, int):
        return spec
    if spec == "otsu":
        t, _ = cv2.threshold(ir, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        return int(t)
    if spec.startswith("global:"):
        k, _ = global_parameters(spec)
        return scene_threshold(*scene_statistics(ir), k)
    if spec.startswith("scene:"):
        raise ValueError(f"threshold {spec!r} is per pixel (the scene rule has no single grey level); "
                         f"use hot_grey(ir, {spec!r}) for the frame whose > t is the hot pixels, or 'global' "
                         f"for one grey level per frame")
    if spec.endswith("C"):
        raise ValueError(f"threshold {spec!r} is a temperature: it needs radiometric IR input (a stimulus set "
                         f"with an 'ir_input' that has 'planck' or 'linear'); use a grey level, 'scene' or 'pNN' "
                         f"for 8-bit IR")
    # Percentile from the histogram (exact for uint8, and O(N) unlike a sort):
    # the lowest level g with count(I <= g) >= ceil(n * NN / 100), as numpy's
    # 'inverted_cdf'; at most 254, so that saturated pixels stay hot (the tie rule).
    q = Fraction(spec[1:])
    hist = grey_histogram(ir)
    n = int(ir.size)
    need = max(1, math.ceil(Fraction(n) * q / 100))
    return min(254, int(np.searchsorted(np.cumsum(hist), need)))


def heat_overlay(ir_aligned: np.ndarray, *, hue_deg: float = THESIS_FUSION.hue_deg,
                 threshold: ThresholdSpec = THESIS_FUSION.threshold) -> np.ndarray:
    """Eq. 2.5: the heat overlay of an IR frame.

    Parameters
    ----------
    ir_aligned : ndarray, (H, W) uint8, or (H, W, 3) BGR uint8
        IR frame (normally aligned to the visible frame).
    hue_deg : float
        Overlay hue in degrees, 0-360.
    threshold : int or str
        t of Eq. 2.5 (strict: I > t is hot), or ``"otsu"`` / ``"pNN"``
        computed on this frame.

    Returns
    -------
    ndarray, (H, W, 3) uint8
        BGR: ``HSV(H, I/255, I/255)`` where I > t, black elsewhere.
    """
    ir, t = hot_grey(as_grey(ir_aligned, "ir_aligned"), threshold)
    table = heat_colour_table(hue_deg)
    table[: t + 1] = 0
    return cv2.LUT(cv2.cvtColor(ir, cv2.COLOR_GRAY2BGR), table.reshape(256, 1, 3))


def _packed_table(hue_deg: float) -> np.ndarray:
    """:func:`heat_colour_table` packed as one int32 per level (bytes B, G, R, 0).

    ``cv2.LUT`` with a 3-channel table is slow (no SIMD path); a single
    channel LUT into int32 followed by ``COLOR_BGRA2BGR`` gives the same
    bytes several times faster.
    """
    table = np.zeros((256, 4), np.uint8)
    table[:, :3] = heat_colour_table(hue_deg)
    return table.view(np.int32).ravel()


def _overlay_colours(ir: np.ndarray, packed_table: np.ndarray, scratch: "_BlendBuffers | None" = None) -> np.ndarray:
    """The overlay colour of every pixel of ``ir`` (h, w): (h, w, 3) uint8, threshold not applied."""
    h, w = ir.shape
    packed = cv2.LUT(ir, packed_table, dst=None if scratch is None else scratch.packed)
    bgra = packed.view(np.uint8).reshape(h, w, 4)
    return cv2.cvtColor(bgra, cv2.COLOR_BGRA2BGR, dst=None if scratch is None else scratch.colour)


def _blend(base: np.ndarray, ir: np.ndarray, t: int, alpha: float, packed_table: np.ndarray, out: np.ndarray,
           scratch: "_BlendBuffers | None" = None) -> bool:
    """Eq. 2.6 on one block: write the fused pixels where ``ir > t`` into ``out``.

    ``base`` (h, w, 3), ``ir`` (h, w), ``out`` (h, w, 3) may be views into
    larger frames; ``out`` must already hold ``base`` where nothing is hot
    (it may be ``base`` itself). Returns False when nothing was hot.
    """
    mask = cv2.compare(ir, t, cv2.CMP_GT, dst=None if scratch is None else scratch.mask)
    if not cv2.countNonZero(mask):
        return False
    o = _overlay_colours(ir, packed_table, scratch)
    o = cv2.addWeighted(base, 1.0 - alpha, o, alpha, 0.0, dst=o)
    cv2.copyTo(o, mask, out)
    return True


def fuse(visible: np.ndarray, ir_aligned: np.ndarray, *, threshold: ThresholdSpec = THESIS_FUSION.threshold,
         alpha: float = THESIS_FUSION.alpha, hue_deg: float = THESIS_FUSION.hue_deg,
         out: np.ndarray | None = None) -> np.ndarray:
    """Eq. 2.6: the fused frame of a visible frame and an IR frame aligned to it.

    Parameters
    ----------
    visible : ndarray, (H, W, 3) uint8
        BGR visible frame V.
    ir_aligned : ndarray, (H, W) uint8, or (H, W, 3) BGR uint8
        IR frame I, already aligned to ``visible`` (same H and W).
    threshold : int or str
        t (strict, I > t), or ``"otsu"`` / ``"pNN"`` / ``"global"`` / ``"scene"`` computed on ``ir_aligned``.
    alpha : float
        Overlay opacity, 0-1.
    hue_deg : float
        Overlay hue in degrees, 0-360.
    out : ndarray, (H, W, 3) uint8, optional
        Where to write the result (may be ``visible`` itself, to fuse in place).

    Returns
    -------
    ndarray, (H, W, 3) uint8
        F: ``V (1 - alpha) + O alpha`` where I > t, V elsewhere.
    """
    visible = _check_bgr(visible, "visible")
    h, w = visible.shape[:2]
    ir = as_grey(ir_aligned, "ir_aligned", size=(w, h))
    alpha = _check_alpha(alpha)
    ir, t = hot_grey(ir, threshold)
    table = _packed_table(hue_deg)
    out = _prepare_out(out, visible)
    if out is not visible:
        out = _same_or_separate(out, visible)
    if out is not visible:
        np.copyto(out, visible)
    _blend(visible, ir, t, alpha, table, out)
    return out


def _same_or_separate(out: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """``visible`` itself if ``out`` is a view of exactly its pixels; ``out`` if it shares none of them."""
    if out is visible or not np.may_share_memory(out, visible):
        return out
    if (out.__array_interface__["data"][0] == visible.__array_interface__["data"][0]
            and out.strides == visible.strides):
        return visible
    raise ValueError("out overlaps visible only in part; pass visible itself to fuse in place, "
                     "or a separate array")


def _prepare_out(out: np.ndarray | None, like: np.ndarray) -> np.ndarray:
    if out is None:
        return np.empty_like(like)
    if not isinstance(out, np.ndarray) or out.shape != like.shape or out.dtype != np.uint8:
        raise ValueError(f"out must be a uint8 array of shape {like.shape}, got "
                         f"{getattr(out, 'shape', type(out).__name__)} {getattr(out, 'dtype', '')}")
    return out

