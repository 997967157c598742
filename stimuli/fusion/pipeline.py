"""Fusion of a visible and an infrared frame (thesis 2.3.2): the heat overlay
(Eq. 2.5), the fused frame (Eq. 2.6), flicker, and the other presentation
frames (side-by-side, Fig. 3.1; checkerboard composite, Fig. 2.7).

Definitions
-----------
All images are numpy arrays, uint8. Colour frames are BGR, shape (H, W, 3);
IR frames are grey, shape (H, W) (a BGR-decoded IR frame (H, W, 3) is turned
into grey with ``cv2.COLOR_BGR2GRAY``). Pixel positions are (x, y) =
(column, row), origin at the centre of the top-left pixel (OpenCV's
convention, see ``docs/formats.md``).

- Overlay, Eq. 2.5: ``O(x, y) = HSV(H, I/255, I/255)`` where ``I(x, y) > t``
  and black elsewhere, rounded to the nearest grey level (BGR uint8).
  The hue ``H`` is in degrees (0-360; 300 is the thesis' magenta; OpenCV's
  8-bit hue scale would call it 150).
- Fused frame, Eq. 2.6: ``F = V (1 - alpha) + O alpha`` where ``I > t``,
  ``F = V`` elsewhere; the threshold is strict. Computed per channel in
  floating point from the uint8 overlay and rounded to nearest
  (``cv2.addWeighted``): within 1 grey level of the exact real-valued
  Eq. 2.5/2.6 (tested against ``colorsys`` for every (V, I) pair).
- Aligned IR: the raw IR frame resampled onto the visible frame as shown, with
  ``cv2.remap(ir, map_x, map_y, cv2.INTER_LINEAR, borderMode=BORDER_CONSTANT,
  borderValue=0)`` and float32 maps. For a visible pixel p the map holds the
  raw IR pixel seen there: undistort p with the visible camera's K and dist,
  apply ``W_ir_to_visible`` inverted (thesis Eq. 2.4, the plane at infinity),
  and distort with the IR camera's K and dist. With
  ``undistort_visible=True`` the visible frame is undistorted too
  (``cv2.initUndistortRectifyMap``) and the IR map targets the undistorted
  visible frame. Visible pixels whose ray the IR camera does not see get 0
  (never hot).
- :meth:`FramePipeline.fused` is exactly ``fuse(visible,
  pipeline.aligned_ir(ir_raw))``, bit for bit, but it only resamples the IR
  frame where it can be hot (see "Speed" below).

Thresholds
----------
``threshold`` (t of Eq. 2.5, strict: a pixel is hot when ``I > t``) is one of:

- an int 0-255, the fixed grey level (the thesis uses 150 on its 8-bit IR);
- ``"otsu"``: Otsu's threshold of the frame's grey-level histogram
  (``cv2.THRESH_OTSU``);
- ``"pNN"`` such as ``"p99"`` or ``"p99.5"``: the NN-th percentile grey level
  g of the frame, numpy's ``inverted_cdf`` definition (the lowest level with
  at least NN % of the pixels at or below it), so that at most 100 - NN % of
  the pixels are hot. **Tie rule for saturated pixels:** when g is 255 (the
  camera's gain clipped more than 100 - NN % of the pixels to white), t is
  254, so the saturated pixels are hot (a strict ``I > 255`` would hide the
  hottest target of the frame). This is the only case where more than
  100 - NN % of the pixels are painted: exactly the pixels at 255.
- ``"scene"``, ``"scene:K"`` or ``"scene:K:N"``: relative to the scene,
  ``t = floor(m + K * s)`` with m the median grey level and
  ``s = 1.4826 * max(MAD, 1)`` the robust standard deviation (MAD, the
  median absolute deviation from m, is at least one grey level so a flat
  frame does not paint its noise); both from the frame's 256-bin histogram
  (the lower median, ``inverted_cdf``). K defaults to
  :data:`SCENE_K` = 4 (measured on real frames, ``docs/fusion.md``). With N > 1
  frames, m and s are the medians of the last N frames' values (a
  :class:`FramePipeline` keeps them; call :meth:`FramePipeline.reset` at the
  start of each video), so a flicker of the camera's gain does not flash the
  overlay. t is at most 254 (the tie rule above: a saturated pixel is hot).
- ``"NNC"`` such as ``"30C"`` or ``"36.5C"``: a temperature in degrees
  Celsius, for radiometric IR input only (``stimuli.ir_input``): a pixel is
  hot when its temperature exceeds it (resolved per frame to the grey level
  of that temperature under the frame's gain, within one grey level).

The pipeline decides an adaptive threshold on the raw IR frame (its own
pixels); :func:`fuse` and :func:`heat_overlay` on the IR frame they are given.

Speed
-----
The overlay changes only hot pixels, and whether a visible pixel can be hot
is decided at IR resolution: a bilinear sample is never brighter than its
four source pixels, so a visible pixel can be hot only if one of the IR
pixels around its map position is. The pipeline splits the visible frame into
tiles, precomputes for each tile the IR pixel box its map reads from, and per
frame counts hot IR pixels in each box (an integral image of the thresholded
raw IR frame). Only the hot tiles are remapped and blended, stacked into
one image so that each step is one OpenCV call (the cv2.remap of a pixel does
not depend on where it sits, so the result is the full remap's); the rest of
the frame is a plain copy, or untouched when fusing in place. The tiles'
visible pixels are gathered and scattered as whole tile rows (one numpy
take/put of opaque tw-pixel items). When most tiles are hot, one full-frame
pass is cheaper and is used instead.
``benchmarks/fusion.py`` measures it; OpenCV's thread count
(``cv2.setNumThreads``) is process-wide and left to the caller.
"""

from __future__ import annotations

import math
import re
import statistics
from collections import deque
from dataclasses import dataclass, fields, replace as _dc_replace
from fractions import Fraction
from typing import TYPE_CHECKING, Union

import cv2
import numpy as np

from wisar_common.formats.calibration import Calibration

if TYPE_CHECKING:  # only for annotations: stimuli.ir_input imports this module
    from stimuli.ir_input import IrInput

#: A threshold option: a grey level 0-255, ``"otsu"``, ``"pNN"``, ``"scene:K:N"`` or ``"NNC"``.
ThresholdSpec = Union[int, str]

_PERCENTILE_RE = re.compile(r"^p(\d+(?:\.\d+)?)$")
_SCENE_RE = re.compile(r"^scene(?::(\d+(?:\.\d+)?))?(?::(\d+))?$")
_CELSIUS_RE = re.compile(r"^(-?\d+(?:\.\d+)?)\s*(?:c|degc|°c)$")
#: Default K of the scene-relative threshold (median + K robust standard deviations), from the real
#: frames of tests/data/thermal (docs/fusion.md): K = 4 paints 6 of the 7 baboons of the aerial frame and
#: 0.07 % of it; K = 3 paints 1.5 % (ground texture), K = 5 only 3 baboons.
SCENE_K = 4.0
#: Robust standard deviation per unit of MAD for normal data (1 / Phi^-1(3/4)).
MAD_TO_SIGMA = 1.4826
#: Frames with at least this many pixels have their scene statistics counted on every second row.
SCENE_SUBSAMPLE_PIXELS = 65536
#: Longest temporal window of the scene-relative threshold, frames.
SCENE_MAX_WINDOW = 600
#: Map value for visible pixels the IR camera does not see: far outside the
#: IR frame, so the bilinear footprint reads only the constant border (0).
_OUTSIDE = np.float32(-1000.0)
#: Pixels per band of the full-frame pass (intermediates of ~0.5 MB stay in cache).
_BAND_PIXELS = 65536
#: Pixels of stacked hot tiles processed at once.
_STACK_PIXELS = 131072
#: Stacked tiles of up to this many pixels are remapped on one thread, as one-row images of at most
#: _REMAP_ROW_PIXELS (cv2.remap needs fewer than SHRT_MAX columns); larger stacks as one image that
#: OpenCV may split between threads.
_SERIAL_REMAP_PIXELS = 65536
_REMAP_ROW_PIXELS = 32000
#: Most tiles stacked into one image (cv2.remap needs fewer than SHRT_MAX rows).
_MAX_STACK_ROWS = 32000


# ---------------------------------------------------------------- validation

def parse_threshold(value: object) -> ThresholdSpec:
    """Check a threshold option and return it in canonical form.

    Parameters
    ----------
    value : int or str
        A grey level 0-255 (an int, or a string of digits such as ``"150"``),
        ``"otsu"``, ``"pNN"`` with 0 <= NN <= 100 (``"p99"``, ``"p99.5"``),
        ``"scene"`` / ``"scene:K"`` / ``"scene:K:N"`` (K > 0 robust standard
        deviations above the median, over N >= 1 frames), or a temperature
        ``"NNC"`` (degrees Celsius, e.g. ``"30C"``; radiometric input only).

    Returns
    -------
    int or str
        The grey level as an int, or the lower-case adaptive option
        (``"scene:4:1"``, ``"30C"``: K, N and the temperature spelled out).

    Raises
    ------
    ValueError
        Naming what came and what was expected.
    """
    expected = ("a grey level 0-255 (e.g. 150), 'otsu', a percentile 'pNN' (e.g. 'p99'), "
                "'scene[:K[:N]]' (e.g. 'scene:4:15') or a temperature 'NNC' (e.g. '30C')")
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"threshold must be {expected}, got {value!r}")
    if isinstance(value, (int, np.integer)):
        if not 0 <= int(value) <= 255:
            raise ValueError(f"threshold must be {expected}, got {value!r} (outside 0-255)")
        return int(value)
    if isinstance(value, str):
        text = value.strip().lower()
        if text.isdigit():
            return parse_threshold(int(text))
        if text == "otsu":
            return "otsu"
        m = _PERCENTILE_RE.match(text)
        if m and 0 <= float(m.group(1)) <= 100:
            return "p" + m.group(1)
        m = _SCENE_RE.match(text)
        if m:
            k = float(m.group(1)) if m.group(1) else SCENE_K
            n = int(m.group(2)) if m.group(2) else 1
            if k > 0 and 1 <= n <= SCENE_MAX_WINDOW:
                return f"scene:{k:g}:{n}"
            raise ValueError(f"threshold must be {expected}, got {value!r} (K must be > 0 and N 1-{SCENE_MAX_WINDOW})")
        m = _CELSIUS_RE.match(text)
        if m and -273.15 < float(m.group(1)) < 2000:
            return f"{float(m.group(1)):g}C"
    raise ValueError(f"threshold must be {expected}, got {value!r}")


def scene_parameters(threshold: ThresholdSpec) -> tuple[float, int] | None:
    """(K, N) of a scene-relative threshold, None for another kind."""
    spec = parse_threshold(threshold)
    if isinstance(spec, str) and spec.startswith("scene:"):
        _, k, n = spec.split(":")
        return float(k), int(n)
    return None


def celsius_threshold(threshold: ThresholdSpec) -> float | None:
    """The temperature (degrees Celsius) of a temperature threshold, None for another kind."""
    spec = parse_threshold(threshold)
    if isinstance(spec, str) and spec.endswith("C"):
        return float(spec[:-1])
    return None


def _check_hue(hue_deg: object) -> float:
    if (isinstance(hue_deg, (bool, np.bool_)) or not isinstance(hue_deg, (int, float, np.integer, np.floating))
            or not math.isfinite(float(hue_deg)) or not 0.0 <= float(hue_deg) <= 360.0):
        raise ValueError(f"hue_deg must be a number of degrees in 0-360 (300 is magenta), got {hue_deg!r}")
    return float(hue_deg)


def _check_alpha(alpha: object) -> float:
    if (isinstance(alpha, (bool, np.bool_)) or not isinstance(alpha, (int, float, np.integer, np.floating))
            or not math.isfinite(float(alpha)) or not 0.0 <= float(alpha) <= 1.0):
        raise ValueError(f"alpha (overlay opacity) must be a number in 0-1 (0.5 is 50 %), got {alpha!r}")
    return float(alpha)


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

def heat_colour_table(hue_deg: float = 300.0) -> np.ndarray:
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
    """The 256-bin histogram of a (H, W) uint8 frame, (256,) int64 (``cv2.calcHist``, ~5x numpy's bincount)."""
    return cv2.calcHist([ir], [0], None, [256], [0, 256]).ravel().astype(np.int64)


def scene_statistics(ir: np.ndarray) -> tuple[int, float]:
    """(m, s) of the scene-relative threshold: the median grey level and the robust standard deviation.

    Parameters
    ----------
    ir : ndarray, (H, W) uint8

    Returns
    -------
    median : int
        The lower median (lowest level with at least half the pixels at or below it).
    sigma : float
        ``1.4826 * max(MAD, 1)`` grey levels, MAD the (lower) median of ``|I - median|``.

    Notes
    -----
    Both come from one histogram, O(pixels) + O(256): the MAD's histogram of
    deviations d is ``hist[m + d] + hist[m - d]``. ``np.median`` on the frame
    gives the same median for odd pixel counts (tested). Frames of
    :data:`SCENE_SUBSAMPLE_PIXELS` pixels or more are counted on every second
    row (the histogram is most of the cost: 0.07 instead of 0.18 ms for
    640x512, loaded machine); on the four real frames of tests/data/thermal
    both statistics are the same as the whole frame's (tested).
    """
    sample = ir[::2] if ir.size >= SCENE_SUBSAMPLE_PIXELS else ir
    hist = grey_histogram(sample)
    need = (int(sample.size) + 1) // 2
    med = int(np.searchsorted(np.cumsum(hist), need))
    dev = np.zeros(256, np.int64)
    dev[: 256 - med] += hist[med:]
    dev[1: med + 1] += hist[med - 1::-1] if med > 0 else 0
    mad = int(np.searchsorted(np.cumsum(dev), need))
    return med, MAD_TO_SIGMA * max(mad, 1)


def scene_threshold(median: float, sigma: float, k: float) -> int:
    """t = floor(median + k sigma), at most 254 (a saturated pixel is hot), at least 0."""
    return int(min(254, max(0, math.floor(median + k * sigma))))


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


def heat_overlay(ir_aligned: np.ndarray, *, hue_deg: float = 300.0, threshold: ThresholdSpec = 150) -> np.ndarray:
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
    ir = as_grey(ir_aligned, "ir_aligned")
    t = threshold_for_frame(ir, threshold)
    table = heat_colour_table(hue_deg)
    table[: t + 1] = 0
    return cv2.LUT(cv2.cvtColor(ir, cv2.COLOR_GRAY2BGR), table.reshape(256, 1, 3))


def _packed_table(hue_deg: float) -> np.ndarray:
    """:func:`heat_colour_table` packed as one int32 per level (bytes B, G, R, 0).

    ``cv2.LUT`` with a 3-channel table is slow (no SIMD path); a single
    channel LUT into int32 followed by ``COLOR_BGRA2BGR`` gives the same
    bytes about 4x faster.
    """
    table = np.zeros((256, 4), np.uint8)
    table[:, :3] = heat_colour_table(hue_deg)
    return table.view(np.int32).ravel()


def _overlay_colours(ir: np.ndarray, packed_table: np.ndarray, scratch: "_Scratch | None" = None) -> np.ndarray:
    """The overlay colour of every pixel of ``ir`` (h, w): (h, w, 3) uint8, threshold not applied."""
    h, w = ir.shape
    packed = cv2.LUT(ir, packed_table, dst=None if scratch is None else scratch.packed)
    bgra = packed.view(np.uint8).reshape(h, w, 4)
    return cv2.cvtColor(bgra, cv2.COLOR_BGRA2BGR, dst=None if scratch is None else scratch.colour)


def _blend(base: np.ndarray, ir: np.ndarray, t: int, alpha: float, packed_table: np.ndarray, out: np.ndarray,
           scratch: "_Scratch | None" = None) -> bool:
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


def fuse(visible: np.ndarray, ir_aligned: np.ndarray, *, threshold: ThresholdSpec = 150, alpha: float = 0.5,
         hue_deg: float = 300.0, out: np.ndarray | None = None) -> np.ndarray:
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
    t = threshold_for_frame(ir, threshold)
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


def _tile_grid(frame: np.ndarray, g: "_Geometry") -> np.ndarray:
    """A (nty, th, ntx, tw, 3) view of the whole tiles of a (H, W, 3) frame: tile (ty, tx) is [ty, :, tx]."""
    (tw, th), (ntx, nty) = g.tile, g.tiles
    s0, s1, s2 = frame.strides
    return np.lib.stride_tricks.as_strided(frame, shape=(nty, th, ntx, tw, 3),
                                           strides=(th * s0, s0, tw * s1, s1, s2))


def _prepare_out(out: np.ndarray | None, like: np.ndarray) -> np.ndarray:
    if out is None:
        return np.empty_like(like)
    if not isinstance(out, np.ndarray) or out.shape != like.shape or out.dtype != np.uint8:
        raise ValueError(f"out must be a uint8 array of shape {like.shape}, got "
                         f"{getattr(out, 'shape', type(out).__name__)} {getattr(out, 'dtype', '')}")
    return out


# ------------------------------------------------------------------- flicker

@dataclass(frozen=True)
class Flicker:
    """Turning the overlay on and off at a user-set rate (2.3.2).

    The overlay is shown for ``on_s`` seconds, then the plain visible frame
    for ``off_s`` seconds, and so on. Phase convention: time ``t_s`` = 0 (the
    video's first frame) starts an *on* phase; the overlay is shown for
    ``k P <= t_s - phase_s < k P + on_s`` with period ``P = on_s + off_s``.
    A frame falling exactly on a boundary belongs to the phase that starts
    there (within 1e-9 s, so frame times ``n / fps`` are not split by
    rounding).

    Attributes
    ----------
    on_s : float
        Seconds with the overlay, > 0.
    off_s : float
        Seconds without, >= 0 (0: always on).
    phase_s : float
        Shift of the pattern: the first on phase starts at ``phase_s``.
    """

    on_s: float
    off_s: float
    phase_s: float = 0.0

    def __post_init__(self) -> None:
        for name, lo in (("on_s", 0.0), ("off_s", 0.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(float(v)) or float(v) < lo or (name == "on_s" and float(v) <= 0):
                need = "> 0" if name == "on_s" else ">= 0"
                raise ValueError(f"Flicker.{name} must be a number of seconds {need}, got {v!r}")
        if not isinstance(self.phase_s, (int, float, np.integer, np.floating)) or not math.isfinite(self.phase_s):
            raise ValueError(f"Flicker.phase_s must be a finite number of seconds, got {self.phase_s!r}")

    @classmethod
    def parse(cls, text: str) -> "Flicker":
        """From ``"ON_S,OFF_S"`` (e.g. ``"0.5,0.25"``)."""
        parts = str(text).split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            on_s, off_s = float(parts[0]), float(parts[1])
        except ValueError:
            raise ValueError(f"flicker must be ON_S,OFF_S in seconds (e.g. 0.5,0.5), got {text!r}") from None
        return cls(on_s, off_s)

    @property
    def period_s(self) -> float:
        return float(self.on_s) + float(self.off_s)

    def shows_overlay(self, t_s: float) -> bool:
        """True when the frame shown at ``t_s`` seconds carries the overlay."""
        if self.off_s == 0:
            return True
        eps = 1e-9
        x = float(t_s) - float(self.phase_s)
        k = math.floor((x + eps) / self.period_s)
        return x - k * self.period_s + eps < self.on_s

    def frame_shows_overlay(self, frame: int, fps: float) -> bool:
        """:meth:`shows_overlay` of frame number ``frame`` (0-based) at ``fps``."""
        return self.shows_overlay(frame / float(fps))


# ------------------------------------------------------------ the settings

@dataclass(frozen=True)
class FusionSettings:
    """The combined display's parameters: Eq. 2.5/2.6 and flicker (thesis 2.3.2, 2.4).

    The defaults are the thesis' values (:data:`THESIS_FUSION`): threshold
    150 on 8-bit IR, opacity 50 %, hue 300 degrees (magenta), flicker 0.5 s on
    and 0.5 s off. A stimulus set carries its own (``manifest.json``
    ``"fusion"``, format ``wisar-stimuli/2``); ``wisar run`` and ``wisar fuse``
    use them unless an option overrides them.

    Attributes
    ----------
    threshold : int or str
        t of Eq. 2.5, any form :func:`parse_threshold` accepts (stored canonical).
    alpha : float
        Overlay opacity, 0-1.
    hue_deg : float
        Overlay hue, degrees 0-360.
    flicker_on_s, flicker_off_s : float
        Overlay on / off durations, seconds (``flicker_off_s`` 0: always on).
    """

    threshold: ThresholdSpec = 150
    alpha: float = 0.5
    hue_deg: float = 300.0
    flicker_on_s: float = 0.5
    flicker_off_s: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "threshold", parse_threshold(self.threshold))
        object.__setattr__(self, "alpha", _check_alpha(self.alpha))
        object.__setattr__(self, "hue_deg", _check_hue(self.hue_deg))
        f = Flicker(self.flicker_on_s, self.flicker_off_s)  # validates both
        object.__setattr__(self, "flicker_on_s", float(f.on_s))
        object.__setattr__(self, "flicker_off_s", float(f.off_s))

    @property
    def flicker(self) -> "Flicker":
        return Flicker(self.flicker_on_s, self.flicker_off_s)

    def replace(self, **changes) -> "FusionSettings":
        """A copy with some fields changed (None values are ignored)."""
        return _dc_replace(self, **{k: v for k, v in changes.items() if v is not None})

    def to_dict(self) -> dict:
        """The manifest / session.json form: ``{"threshold", "alpha", "hue_deg", "flicker_on_s", "flicker_off_s"}``."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def describe(self) -> str:
        """One line for reports: ``threshold 150, alpha 0.5, hue 300 deg, flicker 0.5 s on / 0.5 s off``."""
        flick = "always on" if self.flicker_off_s == 0 else f"{self.flicker_on_s:g} s on / {self.flicker_off_s:g} s off"
        return f"threshold {self.threshold}, alpha {self.alpha:g}, hue {self.hue_deg:g} deg, flicker {flick}"

    @classmethod
    def from_dict(cls, data: object, *, source: str = "fusion") -> "FusionSettings":
        """From the manifest's ``"fusion"`` object; missing fields take the thesis values.

        Raises
        ------
        ValueError
            ``"<source>: field 'fusion.<name>' ..."``: naming the field, what was expected and what came.
        """
        if not isinstance(data, dict):
            raise ValueError(f"{source}: field 'fusion' must be an object with threshold, alpha, hue_deg, "
                             f"flicker_on_s, flicker_off_s, got {data!r:.80}")
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ValueError(f"{source}: field 'fusion' has unknown keys {unknown}; expected some of {names}")
        kwargs = {}
        for name in names:
            if name in data:
                try:
                    _dc_replace(THESIS_FUSION, **{name: data[name]})
                except ValueError as exc:
                    raise ValueError(f"{source}: field 'fusion.{name}' {exc}") from None
                kwargs[name] = data[name]
        return cls(**kwargs)


#: The thesis' combined display: threshold 150, alpha 0.5, hue 300, flicker 0.5 s / 0.5 s.
THESIS_FUSION = FusionSettings()


# ------------------------------------------------------------------ geometry

def _distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV's distortion model on normalized coordinates (N, 2) -> (N, 2).

    Written out in numpy because ``cv2.projectPoints`` is ~10x slower on the
    millions of points of a 4K map. Covers 4, 5 and 8 coefficients (k1 k2 p1
    p2 [k3 [k4 k5 k6]]); the test checks it against ``cv2.projectPoints``.
    """
    d = np.zeros(8)
    d[: dist.size] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def _project_normalized(xy: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalized undistorted coordinates (N, 2) -> distorted pixels (N, 2)."""
    if dist.size in (4, 5, 8):
        d = _distort_normalized(xy, dist)
        return np.stack([K[0, 0] * d[:, 0] + K[0, 1] * d[:, 1] + K[0, 2], K[1, 1] * d[:, 1] + K[1, 2]], axis=-1)
    pts = np.concatenate([xy, np.ones((len(xy), 1))], axis=1).reshape(-1, 1, 3)
    img, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, dist)
    return img.reshape(-1, 2)


def _max_valid_radius(K: np.ndarray, dist: np.ndarray, size: tuple[int, int]) -> float:
    """Largest normalized radius the IR lens model maps one-to-one, with a margin.

    Rays far outside the field of view can fold back into the image under a
    polynomial lens model; they are cut at 1.2 x the radius of the image
    corners, or where the radial model stops increasing if that comes first.
    """
    w, h = size
    edge = np.concatenate([np.stack([np.linspace(0, w - 1, 64), np.full(64, y)], -1) for y in (0, h - 1)]
                          + [np.stack([np.full(64, x), np.linspace(0, h - 1, 64)], -1) for x in (0, w - 1)])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    n = cv2.undistortPoints(edge.reshape(-1, 1, 2), K, dist, None, None, None, crit).reshape(-1, 2)
    r_edge = float(np.hypot(n[:, 0], n[:, 1]).max())
    r = np.linspace(0, 2 * r_edge, 2001)
    rd = np.hypot(*_distort_normalized(np.stack([r, np.zeros_like(r)], -1), dist[:8]).T) if dist.size >= 4 else r
    falling = np.nonzero(np.diff(rd) <= 0)[0]
    r_fold = float(r[falling[0]]) if falling.size else math.inf
    return min(1.2 * r_edge, r_fold)


def _shown_to_ir(points_xy: np.ndarray, cal: Calibration, undistort_visible: bool, r_max: float) -> np.ndarray:
    """Raw IR pixel (x, y) seen at each shown visible pixel (x, y): (N, 2) -> (N, 2), NaN if unseen.

    Undistort with the visible K and dist (unless the frame is shown
    undistorted), apply W_ir_to_visible inverted, distort with the IR model.
    """
    Kv, dv = np.asarray(cal.visible.K, float), np.asarray(cal.visible.dist, float).ravel()
    Ki, di = np.asarray(cal.ir.K, float), np.asarray(cal.ir.dist, float).ravel()
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if not undistort_visible:
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-10)
        p = cv2.undistortPoints(p.reshape(-1, 1, 2), Kv, dv, None, None, Kv, crit).reshape(-1, 2)
    # undistorted visible pixel -> normalized undistorted IR coordinates
    A = np.linalg.inv(Ki) @ np.linalg.inv(np.asarray(cal.W_ir_to_visible, float))
    # written out: numpy's matmul of an (N, 2) by a (2, 3) is ~7x slower here
    x, y = p[:, 0], p[:, 1]
    z = A[2, 0] * x + A[2, 1] * y + A[2, 2]
    ok = z > 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        n = np.stack([(A[0, 0] * x + A[0, 1] * y + A[0, 2]) / z, (A[1, 0] * x + A[1, 1] * y + A[1, 2]) / z], -1)
    ok &= np.hypot(n[:, 0], n[:, 1]) <= r_max
    out = np.full((len(p), 2), np.nan)
    if ok.any():
        out[ok] = _project_normalized(n[ok], Ki, di)
    return out


@dataclass(frozen=True)
class _Geometry:
    """Maps and tiles of one calibration (shared by pipelines that differ in options)."""

    vis_size: tuple[int, int]
    ir_size: tuple[int, int]
    undistort_visible: bool
    map_x: np.ndarray          # (H, W) float32, raw IR x of each visible pixel
    map_y: np.ndarray
    vis_map_x: np.ndarray | None   # visible undistortion maps (undistort_visible only)
    vis_map_y: np.ndarray | None
    ir_undist_x: np.ndarray | None  # IR undistortion maps for side_by_side (undistort_visible only)
    ir_undist_y: np.ndarray | None
    tile: tuple[int, int]      # (tw, th): tile width and height, visible pixels
    tiles: tuple[int, int]     # (ntx, nty): whole tiles across and down, from the top-left corner
    tile_map_x: np.ndarray     # (ntx * nty, th * tw) float32: map_x cut into tiles, row-major tile order
    tile_map_y: np.ndarray     # (CV_32FC1 maps: cv2.remap is ~15 % slower on one interleaved CV_32FC2 map)
    tile_rows: np.ndarray      # (ntx * nty, th) intp: index of each pixel row of each tile in the frame seen as
                               # a 1-D array of tile rows (items of tw pixels; H * ntx of them, row-major)
    strips: tuple[tuple[int, int, int, int], ...]  # (x0, y0, x1, y1) of the right/bottom remainder
    box_index: np.ndarray      # (4, n_tiles + n_strips): flat (h+1)(w+1) integral-image indices of
                               # the IR box each tile (then each strip) reads from
    calibration: Calibration


class _Scratch:
    """Per-pipeline work buffers, so a frame allocates little.

    ``ir``, ``mask``, ``colour``, ``packed`` are frame-sized (or views into
    frame-sized buffers); ``tile_mx``/``tile_my`` hold stacked tile maps, ``tile_idx``
    their pixel rows' indices and ``tile_vis`` their visible pixels.
    """

    def __init__(self, vis_size: tuple[int, int], tile: tuple[int, int] = (1, 1), n_tiles: int = 0) -> None:
        W, H = vis_size
        self.ir = np.empty((H, W), np.uint8)
        self.mask = np.empty((H, W), np.uint8)
        self.colour = np.empty((H, W, 3), np.uint8)
        self.packed = np.empty((H, W), np.int32)
        tw, th = tile
        rows = n_tiles  # tiles stacked at most per chunk
        self.tile_mx = np.empty((rows, th * tw), np.float32)
        self.tile_my = np.empty((rows, th * tw), np.float32)
        self.tile_idx = np.empty((rows, th), np.intp)
        self.tile_vis = np.empty((rows, th * tw, 3), np.uint8)
        self.stacked = _Stack(np.empty((rows, th * tw), np.uint8), np.empty((rows, th * tw), np.uint8),
                              np.empty((rows, th * tw, 3), np.uint8), np.empty((rows, th * tw), np.int32))

    def view(self, y0: int, y1: int, x0: int, x1: int) -> "_Scratch":
        """Views of the frame buffers on a rectangle (end exclusive)."""
        v = object.__new__(_Scratch)
        v.ir = self.ir[y0:y1, x0:x1]
        v.mask = self.mask[y0:y1, x0:x1]
        v.colour = self.colour[y0:y1, x0:x1]
        v.packed = self.packed[y0:y1, x0:x1]
        return v

    def stack(self, rows: int) -> "_Stack":
        """Contiguous buffers for ``rows`` stacked tiles, one tile per row."""
        s = self.stacked
        return _Stack(s.ir[:rows], s.mask[:rows], s.colour[:rows], s.packed[:rows])


class _Stack:
    """Work buffers of stacked tiles (a plain class: created every frame, so cheap)."""

    __slots__ = ("ir", "mask", "colour", "packed")

    def __init__(self, ir: np.ndarray, mask: np.ndarray, colour: np.ndarray, packed: np.ndarray) -> None:
        self.ir, self.mask, self.colour, self.packed = ir, mask, colour, packed


def _build_geometry(cal: Calibration, undistort_visible: bool, tile_ir_px: tuple[int, int] = (8, 4)) -> _Geometry:
    if not isinstance(cal, Calibration):
        raise ValueError(f"calibration must be a wisar_common.formats.calibration.Calibration "
                         f"(load one with load_calibration), got {type(cal).__name__}")
    W, H = (int(v) for v in cal.visible.image_size)
    w, h = (int(v) for v in cal.ir.image_size)
    Kv, dv = np.asarray(cal.visible.K, float), np.asarray(cal.visible.dist, float).ravel()
    Ki, di = np.asarray(cal.ir.K, float), np.asarray(cal.ir.dist, float).ravel()
    Wm = np.asarray(cal.W_ir_to_visible, float)
    r_max = _max_valid_radius(Ki, di, (w, h))
    map_x = np.empty((H, W), np.float32)
    map_y = np.empty((H, W), np.float32)
    xs = np.arange(W, dtype=np.float64)
    rows_per_chunk = max(1, 262144 // W)
    for y0 in range(0, H, rows_per_chunk):
        y1 = min(H, y0 + rows_per_chunk)
        gx, gy = np.meshgrid(xs, np.arange(y0, y1, dtype=np.float64))
        q = _shown_to_ir(np.stack([gx.ravel(), gy.ravel()], axis=-1), cal, undistort_visible, r_max)
        q[~np.isfinite(q).all(axis=1)] = _OUTSIDE
        map_x[y0:y1] = q[:, 0].reshape(y1 - y0, W)
        map_y[y0:y1] = q[:, 1].reshape(y1 - y0, W)
    vmx = vmy = imx = imy = None
    if undistort_visible:
        vmx, vmy = cv2.initUndistortRectifyMap(Kv, dv, None, Kv, (W, H), cv2.CV_32FC1)
        imx, imy = cv2.initUndistortRectifyMap(Ki, di, None, Ki, (w, h), cv2.CV_32FC1)

    # Tiles of about 8 x 4 IR pixels (the fastest in benchmarks/fusion.py), whole tiles from the top-left corner,
    # the rest of the frame (if the sizes do not divide) in two strips.
    tw, th = _tile_side(W, w, tile_ir_px[0]), _tile_side(H, h, tile_ir_px[1])
    ntx, nty = W // tw, H // th
    strips = []
    if ntx * tw < W:
        strips.append((ntx * tw, 0, W, H))
    if nty * th < H:
        strips.append((0, nty * th, ntx * tw, H))
    inside = (map_x > -1) & (map_x < w) & (map_y > -1) & (map_y < h)

    def cut(m: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(m[: nty * th, : ntx * tw].reshape(nty, th, ntx, tw).transpose(0, 2, 1, 3)
                                    .reshape(nty * ntx, th * tw))

    # For each tile and strip, the box of IR pixels its bilinear samples read
    # with a non-zero weight: floor(x) and floor(x) + 1. (If the remap rounds
    # x up to the next integer, that pixel gets weight 1 and the one after it
    # weight 0, so the box still holds every contribution.)
    ins = cut(inside)
    boxes = []
    for m, lim in ((map_x, w), (map_y, h)):
        lo = np.where(ins, cut(m), np.inf).min(axis=1)
        hi = np.where(ins, cut(m), -np.inf).max(axis=1)
        for x0, y0, x1, y1 in strips:
            sub, sub_in = m[y0:y1, x0:x1], inside[y0:y1, x0:x1]
            lo = np.append(lo, np.where(sub_in, sub, np.inf).min())
            hi = np.append(hi, np.where(sub_in, sub, -np.inf).max())
        empty = ~np.isfinite(lo)
        b0 = np.clip(np.floor(np.where(empty, 0, lo)), 0, lim).astype(np.int64)
        b1 = np.clip(np.floor(np.where(empty, 0, hi)) + 2, 0, lim).astype(np.int64)
        b1[empty] = b0[empty]
        boxes.append((b0, b1))
    (x0, x1), (y0, y1) = boxes
    stride = w + 1
    # Pixel row r of tile (ty, tx) is frame row ty * th + r, columns tx * tw .. (tx + 1) * tw.
    tile_rows = ((np.arange(nty)[:, None, None] * th + np.arange(th)) * ntx
                 + np.arange(ntx)[None, :, None]).reshape(nty * ntx, th).astype(np.intp)
    box_index = np.stack([y0 * stride + x0, y0 * stride + x1, y1 * stride + x0, y1 * stride + x1]).astype(np.intp)
    return _Geometry(vis_size=(W, H), ir_size=(w, h), undistort_visible=undistort_visible, map_x=map_x, map_y=map_y,
                     vis_map_x=vmx, vis_map_y=vmy, ir_undist_x=imx, ir_undist_y=imy, tile=(tw, th),
                     tiles=(ntx, nty), tile_map_x=cut(map_x), tile_map_y=cut(map_y), tile_rows=tile_rows,
                     strips=tuple(strips),
                     box_index=box_index, calibration=cal)


def _tile_side(n_vis: int, n_ir: int, ir_pixels: int = 8) -> int:
    """Tile side in visible pixels covering about ``ir_pixels`` IR pixels; a divisor of ``n_vis`` if one is near."""
    target = max(4.0, ir_pixels * n_vis / n_ir)
    divisors = [d for d in range(max(2, int(target / 2)), int(target * 2) + 1) if n_vis % d == 0]
    if divisors:
        return min(divisors, key=lambda d: abs(math.log(d / target)))
    return min(n_vis, int(round(target)))


# ------------------------------------------------------------------ pipeline

class FramePipeline:
    """Presentation frames of a calibrated visible + IR mount, fast enough for 30 fps.

    Parameters
    ----------
    calibration : wisar_common.formats.calibration.Calibration
        The mount. Frames must have its image sizes (visible (W, H) =
        ``calibration.visible.image_size``, IR ``calibration.ir.image_size``).
    threshold : int or str
        t of Eq. 2.5 (strict: I > t), 0-255, or ``"otsu"`` / ``"pNN"``
        decided per frame on the raw IR frame.
    alpha : float
        Overlay opacity, 0-1.
    hue_deg : float
        Overlay hue in degrees, 0-360.
    undistort_visible : bool
        False (default): frames are shown as the visible camera recorded them,
        only the IR frame is resampled. True: both are shown undistorted (a
        full-frame remap of the visible frame, slower).
    ir_input : stimuli.ir_input.IrInput, optional
        How raw IR frames become the 8-bit grey of Eq. 2.5 (gain from 16-bit
        counts) and, for radiometric cameras, degrees Celsius. Needed for
        16-bit frames and temperature thresholds.

    Notes
    -----
    The maps are computed once, here (about 0.1 s for 640x480, a few seconds
    for 4K). A pipeline keeps work buffers: use one pipeline per thread.
    Methods accept the raw IR frame as (h, w) grey or (h, w, 3) BGR uint8,
    or (h, w) uint16 counts with ``ir_input``. A scene threshold over N > 1
    frames keeps the last N frames' statistics, updated by :meth:`fused`
    (one call per shown frame); :meth:`reset` forgets them (a new video).
    """

    def __init__(self, calibration: Calibration, *, threshold: ThresholdSpec = 150, alpha: float = 0.5,
                 hue_deg: float = 300.0, undistort_visible: bool = False,
                 ir_input: "IrInput | None" = None) -> None:
        self._threshold = parse_threshold(threshold)
        self._alpha = _check_alpha(alpha)
        self._hue_deg = _check_hue(hue_deg)
        self._ir_input = ir_input
        self._check_threshold_input()
        self._geo = _build_geometry(calibration, bool(undistort_visible))
        self._init_runtime()

    def _check_threshold_input(self) -> None:
        if celsius_threshold(self._threshold) is not None and (
                self._ir_input is None or not self._ir_input.radiometric):
            raise ValueError(f"threshold {self._threshold!r} is a temperature: it needs radiometric IR input "
                             f"(an ir_input with 'planck' or 'linear' counts -> degrees C); use a grey level, "
                             f"'scene' or 'pNN' otherwise")

    def _init_runtime(self) -> None:
        self._table = _packed_table(self._hue_deg)
        g = self._geo
        # tiles stacked per chunk: about _STACK_PIXELS pixels, so intermediates stay in cache
        self._stack_tiles = max(1, min(_MAX_STACK_ROWS, _STACK_PIXELS // (g.tile[0] * g.tile[1])))
        self._scratch = _Scratch(g.vis_size, g.tile, min(g.tiles[0] * g.tiles[1], self._stack_tiles))
        w, h = g.ir_size
        self._ir_hot = np.empty((h, w), np.uint8)            # per frame: the thresholded raw IR frame
        self._ir_hot_sum = np.empty((h + 1, w + 1), np.int32)  # and its integral image
        self._checker_masks: dict[int, np.ndarray] = {}
        scene = scene_parameters(self._threshold)
        self._scene_window: deque | None = deque(maxlen=scene[1]) if scene and scene[1] > 1 else None

    def replace(self, *, threshold: ThresholdSpec | None = None, alpha: float | None = None,
                hue_deg: float | None = None) -> "FramePipeline":
        """A pipeline with other options that shares this one's maps (no recomputation)."""
        new = object.__new__(FramePipeline)
        new._threshold = parse_threshold(self._threshold if threshold is None else threshold)
        new._alpha = _check_alpha(self._alpha if alpha is None else alpha)
        new._hue_deg = _check_hue(self._hue_deg if hue_deg is None else hue_deg)
        new._ir_input = self._ir_input
        new._check_threshold_input()
        new._geo = self._geo
        new._init_runtime()
        return new

    def reset(self) -> None:
        """Forget the scene threshold's window of past frames (call at the start of each video)."""
        if self._scene_window is not None:
            self._scene_window.clear()

    def _grey(self, ir_raw: np.ndarray, name: str = "ir_raw") -> np.ndarray:
        """The raw IR frame as (h, w) uint8 grey: through ``ir_input``'s gain if there is one."""
        if self._ir_input is not None:
            return self._ir_input.to_grey(ir_raw, name=name, size=self._geo.ir_size)
        if isinstance(ir_raw, np.ndarray) and ir_raw.dtype == np.uint16:
            raise ValueError(f"{name} is 16-bit (raw counts) but this pipeline has no ir_input to bring it to "
                             f"8-bit grey; give ir_input (a stimulus set's 'ir_input' with a gain)")
        return as_grey(ir_raw, name, self._geo.ir_size)

    def _frame_threshold(self, ir: np.ndarray, ir_raw: np.ndarray, *, update: bool) -> tuple[np.ndarray, int]:
        """(grey frame, t) for this frame: t fixed, adaptive on ``ir``, over the scene window, or a temperature's.

        For a temperature the grey frame is :meth:`stimuli.ir_input.IrInput.temperature_grey`'s, whose
        ``I > t`` is exactly the pixels warmer than it.
        """
        spec = self._threshold
        if type(spec) is int:
            return ir, spec
        celsius = celsius_threshold(spec)
        if celsius is not None:
            return self._ir_input.temperature_grey(ir, ir_raw, celsius)
        return ir, self._scene_or_adaptive(ir, spec, update=update)

    def _scene_or_adaptive(self, ir: np.ndarray, spec: ThresholdSpec, *, update: bool) -> int:
        if self._scene_window is not None:
            k, _ = scene_parameters(spec)
            stats = scene_statistics(ir)
            window = list(self._scene_window) + [stats]
            if update:
                self._scene_window.append(stats)
            if len(window) == 1:
                return scene_threshold(stats[0], stats[1], k)
            # statistics.median: a few microseconds for a short window, np.median's call overhead is ~10x that
            med = float(statistics.median(m for m, _ in window))
            sigma = float(statistics.median(v for _, v in window))
            return scene_threshold(med, sigma, k)
        return threshold_for_frame(ir, spec)

    # read-only options
    calibration = property(lambda self: self._geo.calibration)
    threshold = property(lambda self: self._threshold)
    ir_input = property(lambda self: self._ir_input)
    alpha = property(lambda self: self._alpha)
    hue_deg = property(lambda self: self._hue_deg)
    undistort_visible = property(lambda self: self._geo.undistort_visible)
    visible_size = property(lambda self: self._geo.vis_size, doc="(W, H) of the visible frames, pixels.")
    ir_size = property(lambda self: self._geo.ir_size, doc="(w, h) of the raw IR frames, pixels.")

    @property
    def maps(self) -> tuple[np.ndarray, np.ndarray]:
        """(map_x, map_y), each (H, W) float32: the raw IR (x, y) read at each shown visible pixel.

        Pixels the IR camera does not see hold -1000. Read-only views.
        """
        mx, my = self._geo.map_x.view(), self._geo.map_y.view()
        mx.flags.writeable = False
        my.flags.writeable = False
        return mx, my

    def ir_coordinates(self, points_xy: np.ndarray) -> np.ndarray:
        """Raw IR pixel positions of visible pixel positions, by the same model as the maps.

        Parameters
        ----------
        points_xy : array_like, (N, 2)
            (x, y) positions in the visible frame as shown (distorted, or
            undistorted with ``undistort_visible``).

        Returns
        -------
        ndarray, (N, 2) float64
            (x, y) in the raw IR frame; NaN where the IR camera does not see.
        """
        g = self._geo
        cal = g.calibration
        r_max = _max_valid_radius(np.asarray(cal.ir.K, float), np.asarray(cal.ir.dist, float).ravel(), g.ir_size)
        return _shown_to_ir(points_xy, cal, g.undistort_visible, r_max)

    # ------------------------------------------------------------ frames

    def _inputs(self, visible: np.ndarray, ir_raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = self._geo
        return _check_bgr(visible, "visible", g.vis_size), self._grey(ir_raw)

    def _base(self, visible: np.ndarray, out: np.ndarray | None) -> np.ndarray:
        """The visible frame as shown, written into ``out`` (or a new array)."""
        g = self._geo
        if g.undistort_visible:
            shown = cv2.remap(visible, g.vis_map_x, g.vis_map_y, cv2.INTER_LINEAR,
                              dst=None if out is None or out is visible else out,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            if out is visible:  # remap cannot work in place
                np.copyto(out, shown)
                return out
            return shown
        if out is visible:
            return out
        if out is None:
            return visible.copy()
        np.copyto(out, visible)
        return out

    def shown_visible(self, visible: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
        """The visible frame as this pipeline shows it, without overlay (flicker's off frames).

        Returns
        -------
        ndarray, (H, W, 3) uint8
            A copy of ``visible`` (undistorted with ``undistort_visible``),
            or ``out`` filled with it.
        """
        visible = _check_bgr(visible, "visible", self._geo.vis_size)
        return self._base(visible, None if out is None else _prepare_out(out, visible))

    def resolve_threshold(self, ir_raw: np.ndarray) -> int:
        """The grey level t :meth:`fused` would use for this raw IR frame now (the window is not updated)."""
        return self._frame_threshold(self._grey(ir_raw), ir_raw, update=False)[1]

    def aligned_ir(self, ir_raw: np.ndarray) -> np.ndarray:
        """The raw IR frame resampled onto the visible frame as shown.

        Returns
        -------
        ndarray, (H, W) uint8
            0 where the IR camera does not see.
        """
        ir = self._grey(ir_raw)
        return cv2.remap(ir, self._geo.map_x, self._geo.map_y, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def hot_region(self, ir_raw: np.ndarray) -> np.ndarray:
        """The visible pixels :meth:`fused` resamples and blends for this IR frame.

        Every visible pixel whose aligned IR value is above the threshold is
        in it (tiles whose IR footprint holds a hot IR pixel).

        Returns
        -------
        ndarray, (H, W) bool
        """
        g = self._geo
        ir = self._grey(ir_raw)
        tiles, strips = self._hot_tiles(*self._frame_threshold(ir, ir_raw, update=False))
        W, H = g.vis_size
        (tw, th), (ntx, _) = g.tile, g.tiles
        region = np.zeros((H, W), bool)
        for i in tiles.tolist():
            ty, tx = divmod(i, ntx)
            region[ty * th:(ty + 1) * th, tx * tw:(tx + 1) * tw] = True
        for x0, y0, x1, y1 in strips:
            region[y0:y1, x0:x1] = True
        return region

    def _hot_tiles(self, ir: np.ndarray, t: int) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
        """Indices of the whole tiles (row-major) and the strips that can hold hot pixels."""
        g = self._geo
        if t >= 255:
            return np.empty(0, np.intp), []
        hot = cv2.compare(ir, t, cv2.CMP_GT, dst=self._ir_hot)
        if not cv2.countNonZero(hot):
            return np.empty(0, np.intp), []
        hot_sum = cv2.integral(hot, sum=self._ir_hot_sum, sdepth=cv2.CV_32S)
        a, b, c, d = hot_sum.ravel().take(g.box_index)  # (n,) each
        # the box sum d - b - c + a is non-zero where d - b != c - a (one subtraction fewer)
        hot_boxes = np.flatnonzero(np.not_equal(d - b, c - a))
        n_tiles = g.tiles[0] * g.tiles[1]
        split = int(np.searchsorted(hot_boxes, n_tiles))
        strips = [g.strips[i - n_tiles] for i in hot_boxes[split:].tolist()]
        return hot_boxes[:split], strips

    def _remap_tiles(self, ir: np.ndarray, chunk: np.ndarray, sc: _Scratch) -> np.ndarray:
        """The aligned IR of the tiles ``chunk`` (k,), stacked: (k, th * tw) uint8, a view of scratch."""
        g = self._geo
        k = int(chunk.size)
        mx = g.tile_map_x.take(chunk, axis=0, out=sc.tile_mx[:k])
        my = g.tile_map_y.take(chunk, axis=0, out=sc.tile_my[:k])
        dst = sc.stacked.ir[:k]
        if k * mx.shape[1] > _SERIAL_REMAP_PIXELS:
            return cv2.remap(ir, mx, my, cv2.INTER_LINEAR, dst=dst, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        # A small remap: cv2.remap of a pixel does not depend on the image's shape, so the stacked tiles
        # are remapped as images of one row (at most _REMAP_ROW_PIXELS wide, as cv2.remap needs fewer than
        # SHRT_MAX columns). OpenCV splits a remap between threads by rows, and for a remap this small the
        # hand-off to a second thread costs more than it saves (fused 640x480, 5 % hot, was ~10 % slower
        # with 2 threads than with 1); one row is also a little faster on one thread than 128-pixel rows.
        per = max(1, _REMAP_ROW_PIXELS // mx.shape[1])
        for i in range(0, k, per):
            j = min(k, i + per)
            cv2.remap(ir, mx[i:j].reshape(1, -1), my[i:j].reshape(1, -1), cv2.INTER_LINEAR,
                      dst=dst[i:j].reshape(1, -1), borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return dst

    def fused(self, visible: np.ndarray, ir_raw: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
        """Eq. 2.6 on the visible frame and the raw IR frame, aligned by the calibration.

        Parameters
        ----------
        visible : ndarray, (H, W, 3) uint8
            BGR visible frame as recorded.
        ir_raw : ndarray, (h, w) or (h, w, 3) uint8
            Raw IR frame as recorded.
        out : ndarray, (H, W, 3) uint8, optional
            Where to write the frame; may be ``visible`` itself (or a view of
            all of it): fused in place, only hot pixels are touched, the
            fastest way.

        Returns
        -------
        ndarray, (H, W, 3) uint8
            Equal to ``fuse(base, self.aligned_ir(ir_raw), threshold=t)``
            with t = :meth:`resolve_threshold` and base the visible frame
            (undistorted with ``undistort_visible``).
        """
        visible, ir = self._inputs(visible, ir_raw)
        if out is not None:
            out = _same_or_separate(_prepare_out(out, visible), visible)
        g = self._geo
        ir, t = self._frame_threshold(ir, ir_raw, update=True)
        tiles, strips = self._hot_tiles(ir, t)
        n = int(tiles.size)
        (tw, th), (ntx, nty) = g.tile, g.tiles
        sc = self._scratch
        if n > 0.6 * ntx * nty:
            # Mostly hot: one full-frame pass (and no preliminary copy).
            src = self._base(visible, None) if g.undistort_visible else visible
            if out is None:
                out = src if g.undistort_visible else np.empty_like(visible)
            # In bands of rows, so the intermediate images stay in the CPU
            # cache (the full-frame version is memory bound at 4K).
            W, H = g.vis_size
            rows = max(1, _BAND_PIXELS // W)
            for y0 in range(0, H, rows):
                y1 = min(H, y0 + rows)
                band = sc.view(0, y1 - y0, 0, W)
                ir_v = cv2.remap(ir, g.map_x[y0:y1], g.map_y[y0:y1], cv2.INTER_LINEAR, dst=band.ir,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                o = _overlay_colours(ir_v, self._table, band)
                src_b, out_b = src[y0:y1], out[y0:y1]
                if out is src:
                    cv2.addWeighted(src_b, 1.0 - self._alpha, o, self._alpha, 0.0, dst=o)
                    cv2.copyTo(o, cv2.compare(ir_v, t, cv2.CMP_GT, dst=band.mask), out_b)
                else:
                    cv2.addWeighted(src_b, 1.0 - self._alpha, o, self._alpha, 0.0, dst=out_b)
                    cv2.copyTo(src_b, cv2.compare(ir_v, t, cv2.CMP_LE, dst=band.mask), out_b)
            return out
        step = self._stack_tiles
        # The tiles are read from the frame as shown. When they fit in one chunk (640x480) and the frame is
        # shown as recorded, they are read from `visible` and the output copy is made after the blend, just
        # before the scatter into it, which then finds the output in the cache (~5 % faster); with several
        # chunks (4K) copying first measured ~3 % faster.
        base = None if n and n <= step and not g.undistort_visible else self._base(visible, out)
        src = visible if base is None else base
        if n:
            # The hot tiles stacked as the rows of one (n, th * tw) image, so
            # each step is one OpenCV call however many tiles are hot (in
            # chunks of about _STACK_PIXELS, so the intermediates stay in cache).
            rows_view = src.flags.c_contiguous and ntx * tw == g.vis_size[0]
            if rows_view:
                # The frame seen as a 1-D array of tile rows (tw pixels each, one opaque item): a 1-D
                # take/put gathers and scatters the tiles' pixel rows about twice as fast as numpy's
                # 2-index fancy indexing grid[ty, :, tx] (OpenCV has no call for either).
                row_item = np.dtype((np.void, 3 * tw))
                src_items = src.reshape(-1).view(row_item)
            for start in range(0, n, step):
                chunk = tiles[start:start + step]
                k = int(chunk.size)
                ir_v = self._remap_tiles(ir, chunk, sc)
                flat = sc.tile_vis[:k]                                  # (k, th * tw, 3)
                if rows_view:
                    rows = g.tile_rows.take(chunk, axis=0, out=sc.tile_idx[:k]).reshape(-1)
                    src_items.take(rows, out=flat.reshape(-1).view(row_item))
                else:
                    ty, tx = np.divmod(chunk, ntx)
                    flat.reshape(k, th, tw, 3)[...] = _tile_grid(src, g)[ty, :, tx]
                if not _blend(flat, ir_v, t, self._alpha, self._table, flat, sc.stack(k)):
                    continue
                if base is None:
                    base = self._base(visible, out)
                if rows_view and base.flags.c_contiguous:
                    base.reshape(-1).view(row_item).put(rows, flat.reshape(-1).view(row_item))
                else:
                    ty, tx = np.divmod(chunk, ntx)
                    _tile_grid(base, g)[ty, :, tx] = flat.reshape(k, th, tw, 3)
        if base is None:
            base = self._base(visible, out)
        for x0, y0, x1, y1 in strips:
            view = sc.view(y0, y1, x0, x1)
            ir_v = cv2.remap(ir, g.map_x[y0:y1, x0:x1], g.map_y[y0:y1, x0:x1], cv2.INTER_LINEAR, dst=view.ir,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            block = base[y0:y1, x0:x1]
            _blend(block, ir_v, t, self._alpha, self._table, block, view)
        return base

    def side_by_side(self, visible: np.ndarray, ir_raw: np.ndarray) -> np.ndarray:
        """Fig. 3.1: visible on the left, IR on the right, at one height, aspect kept.

        Returns
        -------
        ndarray, (H, W + w * H / h rounded, 3) uint8
            The IR frame (grey, as BGR) scaled with ``cv2.INTER_LINEAR`` to
            the visible height. With ``undistort_visible`` both are undistorted.
        """
        visible, ir = self._inputs(visible, ir_raw)
        g = self._geo
        base = self._base(visible, None) if g.undistort_visible else visible
        if g.undistort_visible:
            ir = cv2.remap(ir, g.ir_undist_x, g.ir_undist_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        W, H = g.vis_size
        w, h = g.ir_size
        width = max(1, int(round(w * H / h)))
        right = cv2.cvtColor(cv2.resize(ir, (width, H), interpolation=cv2.INTER_LINEAR), cv2.COLOR_GRAY2BGR)
        return cv2.hconcat([base, right])

    def checkerboard(self, visible: np.ndarray, ir_raw: np.ndarray, squares: int = 8) -> np.ndarray:
        """Fig. 2.7: squares of the visible frame and of the aligned IR frame, alternating.

        Parameters
        ----------
        squares : int
            Squares across the frame width (square side ``ceil(W / squares)``
            pixels); the top-left square shows the visible frame.

        Returns
        -------
        ndarray, (H, W, 3) uint8
            Misalignment shows as edges that break at square borders.
        """
        if isinstance(squares, bool) or not isinstance(squares, (int, np.integer)) or squares < 1:
            raise ValueError(f"squares must be a positive int (squares across the width), got {squares!r}")
        visible, ir = self._inputs(visible, ir_raw)
        W, H = self._geo.vis_size
        mask = self._checker_masks.get(int(squares))
        if mask is None:
            side = -(-W // int(squares))
            yy, xx = np.mgrid[0:H, 0:W]
            mask = np.where(((yy // side) + (xx // side)) % 2 == 1, 255, 0).astype(np.uint8)
            self._checker_masks[int(squares)] = mask
        out = self._base(visible, None)
        ir_bgr = cv2.cvtColor(self.aligned_ir(ir), cv2.COLOR_GRAY2BGR)
        cv2.copyTo(ir_bgr, mask, out)
        return out
