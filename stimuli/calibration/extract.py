"""Point extraction from a rig image (thesis 2.3.1, "Point Extraction").

Steps, for one image:

1. a ridge map of the wires (Hessian of the Gaussian-smoothed grey image;
   bright or dark wires), thresholded, keeping the largest connected
   component (the wires of the rig are connected through their crossings);
2. OpenCV's standard Hough transform on that mask;
3. duplicates merged: two Hough lines are the same wire when their positions
   agree across the rig (compared in the image, so that a near-vertical line
   reported as theta ~ 0 and as theta ~ pi with the opposite rho is one line);
3b. (``follow_wires``, the default) each merged line seeds a curve that follows
   its wire (``stimuli.calibration.wires``); curves that end on one wire merge,
   the wires are counted by their curves' support and crossed where the curves
   cross, so wires bent by a wide-angle lens are neither split nor missed;
4. the lines split into the horizontal-ish family (the ``rows`` wires) and the
   vertical-ish family (the ``cols`` wires), each sorted top-to-bottom or
   left-to-right, so point (i, j) is the crossing of horizontal wire i with
   vertical wire j in *every* camera of the mount;
5. every pair crossing at less than 45 degrees is refused; the crossings
   must lie inside the image and on the wires, and the lines of one family
   must not cross each other inside the rig: otherwise the image is rejected
   with the reason.

Pixel coordinates are (x, y) = (column, row); a Hough line (rho, theta) is the
set of points with x cos(theta) + y sin(theta) = rho.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np


class GridNotFound(Exception):
    """The rig grid could not be found in an image; ``str()`` is the reason shown to the user."""

    def __init__(self, reason: str, *, found: tuple[int, int] | None = None):
        super().__init__(reason)
        self.found = found  # (horizontal, vertical) wire counts found, when known


@dataclass(frozen=True)
class ExtractOptions:
    """Options of the grid extraction.

    Attributes
    ----------
    ridge_sigma_px : float
        Gaussian scale of the Hessian ridge filter, pixels.
    threshold_frac : float
        Ridge mask threshold as a fraction of the 99.8th percentile of the ridge map.
    hough_rho_px, hough_theta_deg : float
        Hough accumulator resolution.
    min_crossing_deg : float
        Smallest accepted angle between a horizontal and a vertical wire (thesis: 45).
    duplicate_frac : float
        Two lines closer than this fraction of the wire spacing everywhere across the rig are one wire.
    follow_wires : bool
        Follow each wire from its Hough line as a curve (``stimuli.calibration.wires``), so that
        wires bent by a wide-angle lens are counted once and their crossings found on them; False:
        straight Hough lines only (the thesis).
    faint_frac : float
        With ``follow_wires``: when the grid is not found, it is sought once more with the thinned
        ridge pixels above this fraction of the threshold inside the rig's box (grown by
        ``faint_grow_px``) as the Hough transform's and the followers' pixels, not only those of the
        largest connected structure above the threshold: a faint IR wire (a rig tilted towards a
        corner, on a bright background) breaks into pieces below the threshold that the rig's
        structure does not reach. Only a polarity refused otherwise is retried, and before the
        other polarity is tried (a visible rig of dark wires refused among its faint pieces gave,
        from its bright flanks, a grid 2.7 px RMS off the truth; the second try of the dark
        wires, 0.13 px), so no grid found without it in the stronger polarity changes (0: no
        second try).
    faint_grow_px : int
    """

    ridge_sigma_px: float = 1.0
    threshold_frac: float = 0.3
    hough_rho_px: float = 1.0
    hough_theta_deg: float = 0.5
    min_crossing_deg: float = 45.0
    duplicate_frac: float = 0.4
    follow_wires: bool = True
    faint_frac: float = 0.5
    faint_grow_px: int = 4


#: The wire follower seeds from the first 3 n + 6 merged Hough lines of a family of n wires.
_SEEDS_PER_WIRE, _SEEDS_EXTRA = 3, 6


@dataclass(frozen=True)
class Line:
    """An image line x cos(theta) + y sin(theta) = rho, with its Hough votes."""

    rho: float
    theta: float
    votes: float

    @property
    def normal(self) -> np.ndarray:
        return np.array([np.cos(self.theta), np.sin(self.theta)])

    @property
    def is_horizontal(self) -> bool:
        """True if the line runs within 45 degrees of the image x axis (normal near the y axis)."""
        return abs(math.sin(self.theta)) >= abs(math.cos(self.theta))  # math: called some 10^5 times

    def position(self, t: np.ndarray | float) -> np.ndarray:
        """y at x = t for a horizontal-ish line, x at y = t for a vertical-ish one."""
        c, s = np.cos(self.theta), np.sin(self.theta)
        t = np.asarray(t, dtype=np.float64)
        return (self.rho - t * c) / s if self.is_horizontal else (self.rho - t * s) / c


def intersect(a: Line, b: Line) -> np.ndarray:
    """Crossing point (x, y) of two lines (raises ``numpy.linalg.LinAlgError`` if parallel)."""
    A = np.array([a.normal, b.normal])
    return np.linalg.solve(A, np.array([a.rho, b.rho]))


def crossing_angle_deg(a: Line, b: Line) -> float:
    """Angle between two lines in degrees, in [0, 90]."""
    d = abs(float(np.cos(a.theta - b.theta)))
    return float(np.degrees(np.arccos(min(1.0, d))))


@dataclass
class GridDetection:
    """The rig grid found in one image.

    Attributes
    ----------
    points : ndarray, shape (rows, cols, 2)
        Crossing (i, j) of horizontal wire i (top to bottom) and vertical wire j
        (left to right), (x, y) pixels, from the Hough lines.
    horizontal, vertical : list of Line
        The wires, sorted.
    polarity : str
        ``"bright"`` or ``"dark"`` wires.
    weights : ndarray, shape (H, W), float32
        Wire intensity above the local background (grey top-hat or black-hat), for the refinement.
    """

    points: np.ndarray
    horizontal: list
    vertical: list
    polarity: str
    weights: np.ndarray = field(repr=False)


def to_grey(image: np.ndarray) -> np.ndarray:
    """8-bit or float image (H, W) or (H, W, 3) BGR -> float32 grey (H, W)."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.shape[2] == 3 else image[..., 0]
    return image.astype(np.float32)


def ridge_maps(grey: np.ndarray, sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Bright and dark ridge strength from the Hessian of the smoothed image.

    Returns
    -------
    bright, dark : ndarray, shape (H, W), float32
        ``max(0, -lambda_min)`` and ``max(0, lambda_max)`` of the Hessian (scale-normalised by sigma^2).
    """
    g = cv2.GaussianBlur(grey, (0, 0), sigma_px)
    dxx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3)
    dyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3)
    dxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3)
    half_tr = (dxx + dyy) / 2
    root = np.sqrt(((dxx - dyy) / 2) ** 2 + dxy ** 2)
    s2 = sigma_px ** 2
    return np.maximum(0, -(half_tr - root)) * s2, np.maximum(0, half_tr + root) * s2


def ridge_centre_mask(ridge: np.ndarray, within: np.ndarray | None = None) -> np.ndarray:
    """Non-maximum suppression across the ridge: True where ``ridge`` is a local maximum
    along the direction of its strongest curvature (the wire's normal), like Canny's thinning.

    Parameters
    ----------
    ridge : ndarray, shape (H, W)
    within : ndarray of bool, shape (H, W), optional
        Only these pixels can be True (the direction and the comparison are taken there only;
        the same answer there as without it).

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    # OpenCV has no public ridge NMS in the headless build; this is the 4-direction Canny scheme.
    g = cv2.GaussianBlur(ridge, (0, 0), 0.7)
    gxx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3)
    gyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3)
    gxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3)
    # pixel by pixel (only those ``within``): the direction of the most negative curvature of the
    # ridge map = across the wire
    ys, xs = np.nonzero(np.ones(g.shape, dtype=bool) if within is None else within)
    angle = 0.5 * np.arctan2(2 * gxy[ys, xs], gxx[ys, xs] - gyy[ys, xs]) + np.pi / 2
    sector = np.round(angle / (np.pi / 4)).astype(int) % 4  # 0: x, 1: diagonal, 2: y, 3: anti-diagonal
    p = np.pad(g, 1, mode="edge")
    # the two neighbours (dy, dx) along each sector's direction
    step = np.array([[(0, 1), (0, -1)], [(1, 1), (-1, -1)], [(1, 0), (-1, 0)], [(1, -1), (-1, 1)]])[sector]
    c = g[ys, xs]
    a = p[ys + 1 + step[:, 0, 0], xs + 1 + step[:, 0, 1]]
    b = p[ys + 1 + step[:, 1, 0], xs + 1 + step[:, 1, 1]]
    keep = np.zeros(g.shape, dtype=bool)
    keep[ys, xs] = (c >= a) & (c >= b)
    return keep


def wire_weights(grey: np.ndarray, polarity: str, *, wire_px: int = 4) -> np.ndarray:
    """Wire intensity above the local background: grey top-hat (bright) or black-hat (dark).

    The structuring element is a disk of radius ``wire_px``, wider than a wire, so the
    opening (closing) is the background under the wire.
    """
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * wire_px + 1, 2 * wire_px + 1))
    op = cv2.MORPH_TOPHAT if polarity == "bright" else cv2.MORPH_BLACKHAT
    return cv2.morphologyEx(grey, op, k)


def wire_weights_median(grey: np.ndarray, polarity: str, *, size_px: int = 9) -> np.ndarray:
    """Wire intensity above the local background, the background being the median of a square window.

    The top-hat of ``wire_weights`` takes the background from an opening (a minimum, then a
    maximum, over a disk), which follows a linear shading but not a curved one: where a wire
    crosses a warm patch of the scene (an IR background as bright as the wire), what the opening
    leaves of the patch's curvature tilts the wire's profile and pulls the fitted wire towards a
    pixel centre (measured on rendered IR rigs: crossings 0.07 px RMS off with no noise at all).
    The median of a ``size_px`` square, in which a wire of a few pixels is a minority, is the
    background under the wire with the curvature's error reduced (the IR crossings' RMS through the
    true camera model 0.074 -> 0.057 px on the default mount's seed-1 set). Hand-written rather
    than a morphology call: OpenCV has the median filter (``cv2.medianBlur``) but no weights from it.

    Parameters
    ----------
    grey : ndarray, shape (H, W)
        Grey image, float or 8-bit (grey levels 0-255; the median is taken of it rounded to 8 bits,
        as ``cv2.medianBlur`` needs for windows over 5 px).
    polarity : {"bright", "dark"}
    size_px : int
        Odd side of the median window, pixels (several wire widths, less than the wire spacing).

    Returns
    -------
    ndarray, shape (H, W), float32
        Non-negative weights.
    """
    if size_px < 3 or size_px % 2 == 0:
        raise ValueError(f"size_px must be an odd number >= 3, got {size_px}")
    g = grey.astype(np.float32)
    bg = cv2.medianBlur(np.clip(np.round(g), 0, 255).astype(np.uint8), size_px).astype(np.float32)
    return np.maximum(g - bg if polarity == "bright" else bg - g, 0.0)


def remove_line_offsets(grey: np.ndarray, weights: np.ndarray, *, axes: tuple = (0, 1), scale_px: float = 3.0,
                        wire_mads: float = 4.0, grow_px: int = 4, passes: int = 3) -> np.ndarray:
    """The image without the fixed-pattern offset of each column (and row) of the sensor.

    An IR (microbolometer) sensor adds a constant offset to every pixel of a column or row; along
    a wire that runs with the columns those offsets do not average out, so they move the wire
    (measured on rendered rigs: the IR principal point 0.6 px and the mount rotation 0.1 deg off).
    Each line's offset is the median, over its background pixels, of the image minus its
    smoothing across the lines (a Gaussian of ``scale_px`` along the other axis), so the scene's
    own shading stays. The wires (``weights`` more than ``wire_mads`` robust SD (1.4826 MAD) above
    their median, grown by ``grow_px``) are left out of the median and of the smoothing: a wire that runs along a column would be taken for
    its offset.

    Parameters
    ----------
    grey : ndarray, shape (H, W)
        Float or 8-bit grey image.
    weights : ndarray, shape (H, W)
        Wire intensity above the background (``wire_weights``).
    axes : tuple of int
        0: column offsets (constant down a column), 1: row offsets.
    passes : int
        Estimates per axis, each on the image corrected by the ones before (the smoothing across
        the lines averages the neighbouring lines' own offsets into each estimate; the next pass
        removes what is left of them).

    Returns
    -------
    ndarray, shape (H, W), float32
    """
    g = grey.astype(np.float32)
    med = float(np.median(weights))
    wire = (weights > med + wire_mads * 1.4826 * float(np.median(np.abs(weights - med)))).astype(np.uint8)
    if grow_px > 0:
        wire = cv2.dilate(wire, np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8))
    background = wire == 0
    for axis in [a for a in axes for _ in range(passes)]:
        # smoothing across the lines: along x for column offsets (axis 0), along y for row offsets
        sx, sy = (scale_px, 1e-3) if axis == 0 else (1e-3, scale_px)
        ksize = (2 * int(np.ceil(3 * scale_px)) + 1, 1) if axis == 0 else (1, 2 * int(np.ceil(3 * scale_px)) + 1)
        # the smoothing over the background pixels only (normalised convolution): a wire nearby
        # would otherwise lift the smoothed level and bias every line beside it
        bgf = background.astype(np.float32)
        num = cv2.GaussianBlur(g * bgf, ksize, sigmaX=sx, sigmaY=sy)
        den = cv2.GaussianBlur(bgf, ksize, sigmaX=sx, sigmaY=sy)
        d = g - num / np.maximum(den, 1e-3)
        use = background & (den > 0.2)
        counts = use.sum(axis=axis)
        off = _line_medians(np.where(use, d, np.inf), counts, axis=axis)
        off = np.where(counts >= 8, off, 0.0).astype(np.float32)  # too few background pixels: leave the line
        g = g - (off[None, :] if axis == 0 else off[:, None])
    return g


def _line_medians(values: np.ndarray, counts: np.ndarray, *, axis: int) -> np.ndarray:
    """The median of every line of ``values`` (columns for ``axis`` 0, rows for 1) over its first
    ``counts`` values in order, the others being +inf: ``np.nanmedian`` of the line with NaN for the
    inf, the same values (the middle value, or the two middle ones added and halved in the array's
    own dtype, as ``np.nanmedian`` takes them), without its masked-array path for lines under 600
    values (two thirds of ``remove_line_offsets``' time). A line with no value gets +inf.

    Parameters
    ----------
    values : ndarray, shape (H, W)
        Finite where used, +inf elsewhere.
    counts : ndarray of int, shape (W,) for axis 0 or (H,) for axis 1
        The finite values of each line.
    """
    srt = np.sort(values, axis=axis)
    if axis == 1:
        srt = srt.T
    h = counts // 2
    lo = np.take_along_axis(srt, np.where(counts % 2 == 1, h, np.maximum(h - 1, 0))[None, :], axis=0)[0]
    hi = np.take_along_axis(srt, np.minimum(h, srt.shape[0] - 1)[None, :], axis=0)[0]
    return (lo + hi) / values.dtype.type(2)


def _hough_rows(mask: np.ndarray, opts: ExtractOptions, min_votes: int) -> np.ndarray:
    """The Hough lines of ``mask`` as rows (rho, theta, votes), float64 shape (N, 3), by decreasing votes
    (ties in OpenCV's order), float64 as ``Line`` holds them; a ``Line`` is made only for the lines
    kept (of some 4000 per image most are merged away)."""
    res = cv2.HoughLinesWithAccumulator(mask, opts.hough_rho_px, np.deg2rad(opts.hough_theta_deg), min_votes)
    if res is None:
        return np.empty((0, 3))
    res = res.reshape(-1, 3)
    order = np.argsort(-res[:, 2], kind="stable")
    return res[order].astype(np.float64)


def _is_horizontal(theta: np.ndarray) -> np.ndarray:
    """``Line.is_horizontal`` of every angle of ``theta`` (radians, shape (N,)), bool (N,): by ``math`` on
    each distinct angle (a few hundred on the accumulator's grid), so the same answers bit for bit."""
    distinct, inverse = np.unique(theta, return_inverse=True)
    flags = np.array([abs(math.sin(t)) >= abs(math.cos(t)) for t in distinct.tolist()], dtype=bool)
    return flags[inverse.ravel()]


def merge_duplicates(lines: list[Line], *, span: tuple[float, float], min_gap_px: float) -> list[Line]:
    """Keep the strongest of every group of lines that are the same wire.

    Two lines of one family are the same wire when their positions (``Line.position``)
    at both ends and the middle of ``span`` differ by less than ``min_gap_px``. This is
    done in image coordinates, so the two Hough representations of one near-vertical
    line, (rho, ~0) and (-rho, ~pi), are recognised as one.

    Parameters
    ----------
    lines : list of Line
        Sorted by decreasing votes; all of one family.
    span : (float, float)
        Range of the other image coordinate over which the rig lies (x for
        horizontal lines, y for vertical ones), pixels.
    min_gap_px : float
    """
    if not lines:
        return []
    rows = np.array([[ln.rho, ln.theta, ln.votes] for ln in lines])
    return [lines[k] for k in _merge_duplicate_rows(rows, lines[0].is_horizontal, span=span, min_gap_px=min_gap_px)]


def _merge_duplicate_rows(rows: np.ndarray, horizontal: bool, *, span: tuple[float, float], min_gap_px: float,
                          limit: int | None = None) -> list[int]:
    """``merge_duplicates`` on Hough rows (rho, theta, votes), shape (N, 3), all of one family: the indices
    of the lines kept, in order; with ``limit``, only the first ``limit`` of them (the greedy choice of
    each depends only on those before it, so they are the same as without it)."""
    if len(rows) == 0:
        return []
    ts = np.array([span[0], (span[0] + span[1]) / 2, span[1]])
    rho = rows[:, 0][:, None]
    c = np.cos(rows[:, 1])[:, None]
    s = np.sin(rows[:, 1])[:, None]
    pos = (rho - ts[None, :] * c) / s if horizontal else (rho - ts[None, :] * s) / c
    # greedy, strongest first: keep the strongest remaining line, drop every line within the gap of it
    # (the remaining lines kept compacted, so each step compares only with those still in the running)
    kept: list[int] = []
    alive = np.arange(len(rows))
    while alive.size and (limit is None or len(kept) < limit):
        k = int(alive[0])
        kept.append(k)
        far = np.max(np.abs(pos[alive] - pos[k]), axis=1) >= min_gap_px
        alive = alive[far]
    return kept


def _choose_polarity(grey: np.ndarray, opts: ExtractOptions) -> list[tuple[str, np.ndarray, float]]:
    """Both polarities, the stronger first: (polarity, ridge map, its 99.8th percentile)."""
    bright, dark = ridge_maps(grey, opts.ridge_sigma_px)
    pb, pd = np.percentile(bright, 99.8), np.percentile(dark, 99.8)
    order = [("bright", bright, float(pb)), ("dark", dark, float(pd))]
    return order if pb >= pd else order[::-1]


def detect_grid(image: np.ndarray, *, rows: int, cols: int, polarity: str = "auto",
                opts: ExtractOptions = ExtractOptions()) -> GridDetection:
    """Find the rows x cols wire grid in one image.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        8-bit grey or BGR image.
    rows, cols : int
        Horizontal and vertical wires of the rig.
    polarity : {"auto", "bright", "dark"}
        Wire polarity; ``"auto"`` tries the stronger ridge polarity first, then the other.
    opts : ExtractOptions

    Returns
    -------
    GridDetection

    Raises
    ------
    GridNotFound
        With the reason (no rig, wrong number of wires, shallow crossings, ...).
    """
    grey = to_grey(image)
    if polarity == "auto":
        candidates = _choose_polarity(grey, opts)
    else:
        b, d = ridge_maps(grey, opts.ridge_sigma_px)
        candidates = [(polarity, b if polarity == "bright" else d, None)]
    first_error: GridNotFound | None = None
    for pol, ridge, peak in candidates:
        try:
            return _detect_with(grey, ridge, pol, rows=rows, cols=cols, opts=opts, peak=peak)
        except GridNotFound as exc:
            first_error = first_error or exc
    assert first_error is not None
    raise first_error


def _detect_with(grey: np.ndarray, ridge: np.ndarray, polarity: str, *, rows: int, cols: int,
                 opts: ExtractOptions, peak: float | None = None) -> GridDetection:
    """The grid in one polarity's ridge map; ``peak``: its 99.8th percentile when already taken."""
    h, w = grey.shape
    peak = float(np.percentile(ridge, 99.8)) if peak is None else peak
    if not peak > 0:
        raise GridNotFound("no wires found (the image is flat)")
    mask = (ridge > opts.threshold_frac * peak).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        raise GridNotFound("no wires found")
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    rig = labels == biggest
    mask = np.where(rig, 255, 0).astype(np.uint8)
    thin = np.where(ridge_centre_mask(ridge, within=rig), 255, 0).astype(np.uint8)
    x0, y0 = stats[biggest, cv2.CC_STAT_LEFT], stats[biggest, cv2.CC_STAT_TOP]
    bw, bh = stats[biggest, cv2.CC_STAT_WIDTH], stats[biggest, cv2.CC_STAT_HEIGHT]
    if bw < 3 * cols or bh < 3 * rows:
        raise GridNotFound(f"no rig found (largest wire structure is only {bw} x {bh} px)")
    min_votes = max(8, int(0.15 * min(bw, bh)))
    # wire spacing from the rig's extent; wires run half a spacing past the last crossing
    gap_h = opts.duplicate_frac * bh / rows
    gap_v = opts.duplicate_frac * bw / cols

    def seeds(pixels):
        # each family's merged lines (merge_duplicates), a Line made only for those kept; the wire
        # follower seeds from the first 3 n + 6 of them alone, so with it the merging stops there
        lines = _hough_rows(pixels, opts, min_votes)[:4000]
        out = []
        for flag, span, gap, n in ((True, (x0, x0 + bw), gap_h, rows), (False, (y0, y0 + bh), gap_v, cols)):
            fam = lines[_is_horizontal(lines[:, 1]) == flag]
            keep = _merge_duplicate_rows(fam, flag, span=span, min_gap_px=gap,
                                         limit=_SEEDS_PER_WIRE * n + _SEEDS_EXTRA if opts.follow_wires else None)
            out.append([Line(float(r), float(t), float(v)) for r, t, v in fam[keep]])
        return tuple(out)

    horiz, vert = seeds(thin)
    if opts.follow_wires:
        try:
            return _detect_curves(grey, ridge, thin, polarity, horiz, vert, rows=rows, cols=cols, opts=opts,
                                  box=(x0, y0, bw, bh), gaps=(gap_h, gap_v), peak=peak)
        except GridNotFound:
            if not opts.faint_frac > 0:
                raise
        # the second try: the faint pieces of wire in the rig's box too (ExtractOptions.faint_frac)
        g = opts.faint_grow_px
        faint = np.zeros_like(thin)
        box = (slice(max(0, y0 - g), y0 + bh + g), slice(max(0, x0 - g), x0 + bw + g))
        in_box = np.zeros(ridge.shape, dtype=bool)
        in_box[box] = True
        centre = ridge_centre_mask(ridge, within=in_box)
        faint[box] = np.where(centre[box] & (ridge[box] > opts.faint_frac * opts.threshold_frac * peak), 255, 0)
        return _detect_curves(grey, ridge, faint, polarity, *seeds(faint), rows=rows, cols=cols, opts=opts,
                              box=(x0, y0, bw, bh), gaps=(gap_h, gap_v), peak=peak)
    n_h, n_v = _count_strong(horiz, rows), _count_strong(vert, cols)
    if n_h != rows or n_v != cols:
        raise GridNotFound(f"found {n_h} horizontal and {n_v} vertical wires, expected {rows} and {cols}",
                           found=(n_h, n_v))
    horiz, vert = horiz[:rows], vert[:cols]
    xc, yc = x0 + bw / 2, y0 + bh / 2
    horiz.sort(key=lambda ln: float(ln.position(xc)))
    vert.sort(key=lambda ln: float(ln.position(yc)))
    for family, span in ((horiz, (x0, x0 + bw)), (vert, (y0, y0 + bh))):
        ends = np.array([[ln.position(span[0]), ln.position(span[1])] for ln in family])
        if np.any(np.diff(ends, axis=0) <= 0):
            raise GridNotFound("two wires of one direction cross inside the rig: not a grid")
    pts = np.empty((rows, cols, 2))
    for i, a in enumerate(horiz):
        for j, b in enumerate(vert):
            ang = crossing_angle_deg(a, b)
            if ang < opts.min_crossing_deg:
                raise GridNotFound(f"wires {i} and {j} cross at {ang:.0f} degrees (< {opts.min_crossing_deg:.0f})")
            pts[i, j] = intersect(a, b)
    _check_crossings(pts, ridge, threshold=0.5 * opts.threshold_frac * peak)
    weights = wire_weights(grey, polarity)
    return GridDetection(points=pts, horizontal=horiz, vertical=vert, polarity=polarity, weights=weights)


def _check_crossings(pts: np.ndarray, ridge: np.ndarray, *, threshold: float) -> None:
    """Refuse a grid whose crossings are not all finite, inside the image and on a wire.

    Parameters
    ----------
    pts : ndarray, (rows, cols, 2)
        Crossings (x, y) in pixels.
    ridge : ndarray, (H, W)
        Ridge strength; a crossing is on a wire when the mask ``ridge > threshold``
        (half the detection threshold) is set within 2 px of it. One crossing in 20 (at least
        one) may miss it: where two faint wires cross, the ridge filter, which looks for one
        line, answers weakly and the mask can leave a hole of 3 px around the junction
        (measured on rendered IR rigs); a grid that is not the rig misses at many crossings.
    """
    h, w = ridge.shape
    if not np.all(np.isfinite(pts)) or np.any(pts[..., 0] < 0) or np.any(pts[..., 0] > w - 1) \
            or np.any(pts[..., 1] < 0) or np.any(pts[..., 1] > h - 1):
        raise GridNotFound("a grid crossing falls outside the image: the rig must be fully in view")
    dil = cv2.dilate((ridge > threshold).astype(np.uint8), np.ones((5, 5), np.uint8))
    xi = np.clip(np.round(pts[..., 0]).astype(int), 0, w - 1)
    yi = np.clip(np.round(pts[..., 1]).astype(int), 0, h - 1)
    off = int(np.count_nonzero(dil[yi, xi] == 0))
    if off > max(1, pts.shape[0] * pts.shape[1] // 20):
        raise GridNotFound(f"{off} of {pts.shape[0] * pts.shape[1]} grid crossings are not on a wire: "
                           f"not the rig grid")


def _detect_curves(grey, ridge, thin, polarity, horiz, vert, *, rows, cols, opts, box, gaps, peak) -> GridDetection:
    """The grid from wires followed as curves (``wires.follow_wire``) seeded by the merged Hough lines."""
    from stimuli.calibration.wires import _horner
    from stimuli.calibration.wires import crossing_angle_deg as curve_angle_deg
    from stimuli.calibration.wires import curve_crossing, follow_wire, merge_curves, ridge_tangent

    h, w = grey.shape
    x0, y0, bw, bh = box
    ys, xs = np.nonzero(thin)
    strength = ridge[ys, xs].astype(np.float64)
    tangent = ridge_tangent(grey, opts.ridge_sigma_px, at=(ys, xs)).astype(np.float64)
    xs, ys = xs.astype(np.float64), ys.astype(np.float64)
    families = []
    for seeds, expected, gap in ((horiz, rows, gaps[0]), (vert, cols, gaps[1])):
        curves = [c for c in (follow_wire(ln, xs, ys, strength, tangent)
                              for ln in seeds[:_SEEDS_PER_WIRE * expected + _SEEDS_EXTRA])
                  if c is not None]
        curves = merge_curves(curves, min_gap_px=gap)
        families.append(_drop_crossing_curves(curves))
    horiz_c, vert_c = families
    n_h, n_v = _count_strong_support(horiz_c, rows), _count_strong_support(vert_c, cols)
    if n_h != rows or n_v != cols:
        raise GridNotFound(f"found {n_h} horizontal and {n_v} vertical wires, expected {rows} and {cols}",
                           found=(n_h, n_v))
    horiz_c, vert_c = horiz_c[:rows], vert_c[:cols]
    xc, yc = x0 + bw / 2, y0 + bh / 2
    horiz_c.sort(key=lambda c: float(c.position(xc)))
    vert_c.sort(key=lambda c: float(c.position(yc)))
    for family, span in ((horiz_c, (x0, x0 + bw)), (vert_c, (y0, y0 + bh))):
        ts = np.linspace(span[0], span[1], 9)
        pos = np.array([c.position(ts) for c in family])
        if np.any(np.diff(pos, axis=0) <= 0):
            raise GridNotFound("two wires of one direction cross inside the rig: not a grid")
    pts = np.empty((rows, cols, 2))
    for i, a in enumerate(horiz_c):
        for j, b in enumerate(vert_c):
            ya = _horner([float(c) for c in a.coeffs], float(xc) - float(a.s0))  # a.position(xc), b.position(ya)
            start = (_horner([float(c) for c in b.coeffs], ya - float(b.s0)), ya)
            pts[i, j] = curve_crossing(a, b, start)
            ang = curve_angle_deg(a, b, pts[i, j])
            if ang < opts.min_crossing_deg:
                raise GridNotFound(f"wires {i} and {j} cross at {ang:.0f} degrees (< {opts.min_crossing_deg:.0f})")
    _check_crossings(pts, ridge, threshold=0.5 * opts.threshold_frac * peak)
    return GridDetection(points=pts, horizontal=horiz_c, vertical=vert_c, polarity=polarity,
                         weights=wire_weights(grey, polarity))


def _drop_crossing_curves(curves: list) -> list:
    """The curves of one family without those that cross others of it where both have ridge support.

    Wires of one direction never cross, so of two curves that do, one is not a wire: typically a
    seed that ran diagonally from one wire onto its neighbour and collected both (it crosses the
    curves of both). The curve that crosses the most others goes first (the weaker one on a tie),
    until no two cross; only the stretch that both curves' ridge pixels cover is compared, so a
    short curve of a faint wire is not judged where its polynomial extrapolates.
    """
    curves = list(curves)

    def cross(a, b) -> bool:
        lo, hi = max(a.s_range[0], b.s_range[0]), min(a.s_range[1], b.s_range[1])
        if hi - lo < 4:
            return False
        ts = np.linspace(lo, hi, 9)
        d = a.position(ts) - b.position(ts)
        return bool(d.min() < 0 < d.max())

    # whether two curves cross does not change as others are dropped: each pair is judged once
    # (the judgement is symmetric), then the counts are taken over the curves left
    n = len(curves)
    crosses = np.zeros((n, n), dtype=bool)
    for a in range(n):
        for b in range(a + 1, n):
            crosses[a, b] = crosses[b, a] = cross(curves[a], curves[b])
    left = list(range(n))
    while len(left) > 1:
        counts = crosses[np.ix_(left, left)].sum(axis=1)
        worst = max(range(len(left)), key=lambda k: (counts[k], -curves[left[k]].support))
        if counts[worst] == 0:
            break
        left.pop(worst)
    return [curves[k] for k in left]


def _count_strong_support(curves: list, expected: int) -> int:
    """As :func:`_count_strong`, with the curves' ridge support for the votes (sorted in place, strongest first)."""
    curves.sort(key=lambda c: -c.support)
    if len(curves) <= expected:
        return len(curves)
    sup = np.array([c.support for c in curves])
    ref = float(np.median(sup[:expected]))
    if sup[expected] < 0.6 * ref:
        return expected
    return int(np.count_nonzero(sup >= 0.6 * ref))


def _count_strong(lines: list[Line], expected: int) -> int:
    """Number of wires among merged Hough lines sorted by votes.

    The ``expected`` strongest lines are the wires if the next line has less than
    0.6 of their median votes (diagonals through the crossings and clutter collect
    far fewer votes on the thinned ridge mask than a wire; the median tolerates the
    perspective shortening of the far wires). Otherwise the count reported is the
    number of lines with at least 0.6 of that median.
    """
    if len(lines) <= expected:
        return len(lines)
    votes = np.array([ln.votes for ln in lines])
    ref = float(np.median(votes[:expected]))
    if votes[expected] < 0.6 * ref:
        return expected
    return int(np.count_nonzero(votes >= 0.6 * ref))
