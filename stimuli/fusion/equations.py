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

from stimuli.fusion.settings import THESIS_FUSION, ThresholdSpec, _check_alpha, _check_hue, local_parameter, \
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


def _median_and_mad(ir: np.ndarray) -> tuple[np.ndarray, int, int]:
    """(histogram, lower median, MAD) of a (H, W) uint8 frame, counted on every second row of a large one.

    The MAD's histogram of deviations d is ``hist[m + d] + hist[m - d]``: O(pixels) + O(256).
    """
    sample = ir[::2] if ir.size >= SCENE_SUBSAMPLE_PIXELS else ir
    hist = grey_histogram(sample)
    need = (int(sample.size) + 1) // 2
    med = int(np.searchsorted(np.cumsum(hist), need))
    dev = np.zeros(256, np.int64)
    dev[: 256 - med] += hist[med:]
    dev[1: med + 1] += hist[med - 1::-1] if med > 0 else 0
    return hist, med, int(np.searchsorted(np.cumsum(dev), need))


def scene_statistics(ir: np.ndarray) -> tuple[int, float]:
    """(m, s) of the scene-relative threshold: the median grey level and the background's spread on its warm side.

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


def local_threshold_map(ir: np.ndarray, k: float, work: dict | None = None) -> np.ndarray:
    """The local rule's threshold of every pixel: ``max(B + k max(s, s_local), m + k/2 s_scene)``, (H, W) uint8.

    Parameters
    ----------
    ir : ndarray, (H, W) uint8
    k : float
        Spreads above the local background (> 0).
    work : dict, optional
        Work buffers kept between calls (a :class:`FramePipeline` keeps one): the frame-size
        arrays are written into them instead of allocated (allocating and freeing a few frames'
        worth of memory every frame made the fused frame several times slower, measured).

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
    absolute deviation from B, times sqrt(pi/2) (a standard deviation for
    normal data): the background's own texture, so that the bright windows of
    a warm facade or a grille are not painted where a person on smooth ground
    is. And a hot pixel must be warm for the frame too: above the frame-wide
    ``scene`` rule at K / 2 (m the median, s_scene :func:`scene_statistics`'
    spread), so that a pole or a door frame only a little warmer than the dark
    ground beside it is not painted (on M3SVD 1230_1202's frames without a
    person this cut the painted share from 0.35 % to 0.08 %, docs/fusion.md).
    At most 254 (the tie rule). T is computed on the grid, clipped to 0-254 and floored (I is an
    integer, so ``I > T`` is unchanged), then resized bilinearly
    (``cv2.INTER_LINEAR``, rounded). The grid covers the largest part of the
    frame that is a whole number of cells (``cv2.INTER_AREA``'s fast path);
    the last ``H mod 4`` rows and ``W mod 16`` columns take the threshold of
    their neighbours (``cv2.BORDER_REPLICATE``). ``benchmarks/fusion.py
    --thresholds`` gives its cost against ``scene`` (docs/fusion.md).
    """
    h, w = ir.shape
    gw, gh = max(1, w // LOCAL_STEP[0]), max(1, h // LOCAL_STEP[1])
    cw, ch = min(w, gw * LOCAL_STEP[0]), min(h, gh * LOCAL_STEP[1])
    core = ir[:ch, :cw]
    small = cv2.resize(core, (gw, gh), interpolation=cv2.INTER_AREA)
    bg_small = cv2.medianBlur(small, LOCAL_KSIZE)
    bg = cv2.resize(bg_small, (cw, ch), dst=_work(work, "bg", (ch, cw)), interpolation=cv2.INTER_LINEAR)
    dev = cv2.resize(cv2.absdiff(core, bg, dst=bg), (gw, gh), interpolation=cv2.INTER_AREA)
    s_local = cv2.medianBlur(dev, LOCAL_KSIZE).astype(np.float32) * np.float32(MEAN_ABS_TO_SIGMA)
    hist, med, mad = _median_and_mad(ir)
    spread = np.maximum(s_local, np.float32(MAD_TO_SIGMA * max(mad, 1)))
    floor = med + k / 2 * _scene_sigma(hist, med, mad)  # the frame-wide rule at K / 2
    t_small = np.floor(np.minimum(np.maximum(bg_small + np.float32(k) * spread, np.float32(floor)),
                                  254.0)).astype(np.uint8)
    t = cv2.resize(t_small, (cw, ch), dst=_work(work, "t", (ch, cw)), interpolation=cv2.INTER_LINEAR)
    if (cw, ch) != (w, h):
        t = cv2.copyMakeBorder(t, 0, h - ch, 0, w - cw, cv2.BORDER_REPLICATE)
    return t


def local_hot_grey(ir: np.ndarray, k: float, work: dict | None = None) -> tuple[np.ndarray, int]:
    """(grey, t) of the local rule: ``grey > t`` is exactly the pixels with ``ir > local_threshold_map(ir, k)``.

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
    level = local_threshold_map(ir, k, work)
    hot = cv2.compare(ir, level, cv2.CMP_GT, dst=_work(work, "hot", ir.shape))
    grey = _work(work, "grey", ir.shape)
    if not cv2.countNonZero(hot):
        t = int(cv2.minMaxLoc(level)[0])
        return cv2.min(ir, t, dst=grey), t
    t = int(cv2.minMaxLoc(ir, hot)[0]) - 1
    grey = cv2.min(ir, t, dst=grey)
    cv2.copyTo(ir, hot, grey)
    return grey, t


def hot_grey(ir: np.ndarray, threshold: ThresholdSpec, work: dict | None = None) -> tuple[np.ndarray, int]:
    """(grey frame, t) such that ``grey > t`` is the pixels ``threshold`` makes hot on ``ir`` (H, W) uint8.

    ``ir`` itself and :func:`threshold_for_frame` for a frame-wide grey level;
    :func:`local_hot_grey`'s for the per-pixel ``"local:K"`` (with ``work``, its buffers).
    """
    k = None if type(threshold) is int else local_parameter(threshold)
    if k is not None:
        return local_hot_grey(ir, k, work)
    return ir, threshold_for_frame(ir, threshold)


def threshold_for_frame(ir: np.ndarray, threshold: ThresholdSpec) -> int:
    """The grey level t of Eq. 2.5 for one frame (pixels with I > t are hot).

    Parameters
    ----------
    ir : ndarray, (H, W) uint8
        The frame an adaptive threshold is computed on.
    threshold : int or str
        See :func:`parse_threshold`. A scene threshold uses this frame alone
        (its window N is applied by :class:`FramePipeline`); a temperature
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
    if spec.startswith("scene:"):
        k, _ = scene_parameters(spec)
        return scene_threshold(*scene_statistics(ir), k)
    if spec.startswith("local:"):
        raise ValueError(f"threshold {spec!r} is per pixel (the local rule has no single grey level); "
                         f"use hot_grey(ir, {spec!r}) for the frame whose > t is the hot pixels")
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
        t (strict, I > t), or ``"otsu"`` / ``"pNN"`` computed on ``ir_aligned``.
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

