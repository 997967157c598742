"""Wires followed as curves (for lenses that bend them), from Hough lines as seeds.

A Hough line is straight; under a wide-angle lens a wire near the image corner
departs from any straight line by pixels, so one wire can give two Hough lines
(its two halves) and a crossing of two straight lines can lie pixels off the
wires. Here each Hough line seeds a curve that follows its wire: the thinned
ridge pixels within a band of the current curve are fitted by a weighted
polynomial (the across-wire coordinate as a function of the along-wire one:
y(x) for a horizontal-ish wire, x(y) for a vertical-ish one; ``numpy.polyfit``),
the band is re-applied around the new curve and the fit repeated, which walks
the curve out along the wire to its ends. Two seeds that end on the same wire
give the same curve and are merged; a diagonal through the crossings gathers
only the crossings' pixels and little support.

Pixel coordinates are (x, y) = (column, row).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class WireCurve:
    """One wire as a polynomial curve.

    Attributes
    ----------
    is_horizontal : bool
        True: y = poly(x); False: x = poly(y).
    coeffs : ndarray, shape (deg + 1,)
        ``numpy.polyval`` coefficients, highest power first, in the along-wire coordinate
        centred at ``s0`` (for conditioning).
    s0 : float
        Centre of the along-wire coordinate, pixels.
    s_range : tuple of float
        Extent of the ridge pixels that support the curve, along the wire, pixels.
    support : float
        Sum of the ridge strength of those pixels (a wire's "votes").
    """

    is_horizontal: bool
    coeffs: np.ndarray
    s0: float
    s_range: tuple[float, float]
    support: float

    def position(self, t: np.ndarray | float) -> np.ndarray:
        """y at x = t for a horizontal wire, x at y = t for a vertical one (as ``Line.position``)."""
        return _polyval(self.coeffs, np.asarray(t, dtype=np.float64) - self.s0)

    def slope(self, t: np.ndarray | float) -> np.ndarray:
        """d(position)/dt."""
        return _polyval(np.polyder(self.coeffs), np.asarray(t, dtype=np.float64) - self.s0)


def _polyval(coeffs: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``np.polyval(coeffs, x)`` for float64 ``x``: its Horner steps, the same operations in the same
    order (so bit for bit), without its wrapper's checks, which were half of its time over the
    some 3 x 10^4 calls of a calibration's wire following."""
    y = x * 0.0 + coeffs[0]  # np.polyval's first step, zeros_like(x) * x + coeffs[0]
    for c in coeffs[1:]:
        y = y * x + c
    return y


def _polyfit(x: np.ndarray, y: np.ndarray, deg: int, w: np.ndarray) -> np.ndarray:
    """``np.polyfit(x, y, deg, w=w)`` for 1-D float64 arrays: its steps (Vandermonde matrix weighted,
    columns scaled to unit norm, ``lstsq`` with its ``rcond``, the scale undone), so bit for bit,
    without its argument checks and copies, which were a third of its time over the some 5000 fits
    of a calibration's wire following. Warns as it does when the fit is rank-deficient.

    Returns
    -------
    ndarray, shape (deg + 1,)
        Coefficients, highest power first.
    """
    lhs = np.vander(x, deg + 1)
    lhs *= w[:, np.newaxis]
    scale = np.sqrt((lhs * lhs).sum(axis=0))
    lhs /= scale
    c, _, rank, _ = np.linalg.lstsq(lhs, y * w, len(x) * np.finfo(x.dtype).eps)
    if rank != deg + 1:
        warnings.warn("Polyfit may be poorly conditioned", np.exceptions.RankWarning, stacklevel=2)
    return c / scale


def ridge_tangent(grey: np.ndarray, sigma_px: float, at: tuple | None = None) -> np.ndarray:
    """Direction along the ridge at every pixel, radians in (-pi/2, pi/2]: the eigenvector of the
    smoothed image's Hessian with the eigenvalue of smaller magnitude (either wire polarity).

    ``at``: (rows, columns) index arrays, shape (N,) each: the direction at those pixels only (the
    same values as the whole map's there, without the work for every other pixel).

    Returns
    -------
    ndarray, shape (H, W) (or (N,) with ``at``), float32
    """
    g = cv2.GaussianBlur(grey, (0, 0), sigma_px)
    dxx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3)
    dyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3)
    dxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3)
    if at is not None:
        dxx, dyy, dxy = dxx[at], dyy[at], dxy[at]
    theta_max = 0.5 * np.arctan2(2 * dxy, dxx - dyy)  # eigenvector of the algebraically larger eigenvalue
    half_tr = (dxx + dyy) / 2
    root = np.sqrt(((dxx - dyy) / 2) ** 2 + dxy ** 2)
    larger_is_normal = np.abs(half_tr + root) > np.abs(half_tr - root)
    return np.where(larger_is_normal, theta_max + np.pi / 2, theta_max).astype(np.float32)


def follow_wire(line, xs: np.ndarray, ys: np.ndarray, strength: np.ndarray, tangent: np.ndarray | None = None, *,
                band_px: float = 2.5, max_angle_deg: float = 12.0, max_gap_px: float = 8.0, rounds: int = 6,
                max_degree: int = 3, corridor_px: float = 25.0) -> WireCurve | None:
    """Follow the wire a Hough line lies on.

    Parameters
    ----------
    line : extract.Line
        The seed.
    xs, ys, strength : ndarray, shape (N,)
        The thinned ridge pixels (x, y) and their ridge strength.
    tangent : ndarray, shape (N,), optional
        The ridge direction at those pixels (``ridge_tangent``), radians; a pixel whose ridge runs
        more than ``max_angle_deg`` from the curve's direction is not the wire's (a crossing wire).
    band_px : float
        Pixels within this distance (across the wire) of the curve are the wire's.
    max_angle_deg : float
    max_gap_px : float
        A gap longer than this along the wire ends the wire's run of pixels (its support).
    rounds : int
        Fit-and-reselect rounds.
    max_degree : int
        Highest polynomial degree (3: enough for the bending of k1 down to -0.4 across a rig).
    corridor_px : float
        Pixels farther than ``band_px`` plus this from the seed line are never the wire's.

    Returns
    -------
    WireCurve or None
        None when fewer than 10 pixels support it.
    """
    horiz = line.is_horizontal
    s_all, o_all = (xs, ys) if horiz else (ys, xs)
    o_pred = line.position(s_all)
    # only the pixels in a corridor around the seed can join (a lens bends a wire by a few pixels
    # from its Hough line; 20 px more than that): the rounds below then work on a few hundred
    # pixels rather than on every ridge pixel of the image
    corridor = np.flatnonzero(np.abs(o_all - o_pred) <= band_px + corridor_px)
    s_all, o_all, o_pred, strength = s_all[corridor], o_all[corridor], o_pred[corridor], strength[corridor]
    if tangent is not None:
        tangent = tangent[corridor]
    s0 = 0.0
    coeffs = None
    sin_max = np.sin(np.radians(max_angle_deg))

    def along(band, slope_at):
        """``band`` where the ridge runs within ``max_angle_deg`` of the curve's direction, whose slope
        ``slope_at(idx)`` gives at the pixels ``idx``; taken only at the pixels in the band (pixel by
        pixel the same numbers as over all of them, for a tenth of the work)."""
        if tangent is None:
            return band
        idx = np.flatnonzero(band)
        pred_slope = slope_at(idx)
        ang = np.arctan(pred_slope) if horiz else np.pi / 2 - np.arctan(pred_slope)
        out = np.zeros_like(band)
        out[idx] = np.abs(np.sin(tangent[idx] - ang)) <= sin_max
        return out

    c, sn = np.cos(line.theta), np.sin(line.theta)
    line_slope = -c / sn if horiz else -sn / c  # dy/dx or dx/dy of the Hough line
    sel = along(np.abs(o_all - o_pred) <= band_px, lambda idx: np.full(idx.shape, line_slope))
    for r in range(rounds):
        if np.count_nonzero(sel) < 10:
            return None
        s, o, w = s_all[sel], o_all[sel], strength[sel]
        lo, hi = s.min(), s.max()
        s0 = float(0.5 * (lo + hi))
        extent = float(hi - lo)
        # the degree rises by one per round up to max_degree (a short run stays straight); the loop
        # ends early only once that degree is reached, so a wire whose straight fit already picks
        # a stable set of pixels still gets its bend
        full = 1 if extent < 40 else max_degree
        deg = min(full, 1 + r)
        coeffs = _polyfit(s - s0, o, deg, np.sqrt(w))
        t_all = s_all - s0
        slope = coeffs[:-1] * np.arange(deg, 0, -1)  # np.polyder's product
        new_sel = along(np.abs(o_all - _polyval(coeffs, t_all)) <= band_px, lambda idx: _polyval(slope, t_all[idx]))
        if np.array_equal(new_sel, sel) and deg == full:
            break
        sel = new_sel
    s, w = s_all[sel], strength[sel]
    if s.size < 10:
        return None
    # the support is the longest unbroken run along the wire: a curve that strays across several
    # wires collects short pieces of each, with gaps between them
    order = np.argsort(s, kind="stable")
    s, w = s[order], w[order]
    breaks = np.flatnonzero(np.diff(s) > max_gap_px)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks + 1, [s.size]])
    sums = np.add.reduceat(w, starts)
    k = int(np.argmax(sums))
    run = slice(starts[k], ends[k])
    if ends[k] - starts[k] < 10:
        return None
    return WireCurve(is_horizontal=horiz, coeffs=coeffs, s0=s0, s_range=(float(s[run][0]), float(s[run][-1])),
                     support=float(sums[k]))


def merge_curves(curves: list[WireCurve], *, min_gap_px: float) -> list[WireCurve]:
    """Keep the best supported of every group of curves that are one wire.

    Two curves are one wire when their positions differ by less than ``min_gap_px`` at five
    points across the overlap of their extents.
    """
    order = sorted(range(len(curves)), key=lambda k: -curves[k].support)
    kept: list[WireCurve] = []
    # the comparison in Python floats: np.linspace's steps (i * step + lo, the last point hi) and
    # WireCurve.position's Horner steps, so the same numbers, without NumPy's per-call overhead
    # (some 4000 comparisons a calibration, two thirds of this function's time)
    plain = {}

    def position(c: WireCurve, t: float) -> float:
        coeffs, s0 = plain[id(c)]
        return _horner(coeffs, t - s0)

    for k in order:
        c = curves[k]
        plain[id(c)] = ([float(v) for v in c.coeffs], float(c.s0))
        same = False
        for q in kept:
            lo, hi = max(c.s_range[0], q.s_range[0]), min(c.s_range[1], q.s_range[1])
            if hi <= lo:
                continue
            step = (hi - lo) / 4
            diffs = [abs(position(c, t) - position(q, t)) for t in [i * step + lo for i in range(4)] + [hi]]
            if all(d == d for d in diffs) and max(diffs) < min_gap_px:  # a NaN: np.max's NaN, not the same
                same = True
                break
        if not same:
            kept.append(c)
    return kept


def _horner(coeffs, t: float) -> float:
    """``np.polyval(coeffs, t)`` for a scalar in Python floats: the same Horner steps (bit for bit) without
    NumPy's per-call overhead (this runs some 10^5 times per calibration on scalars)."""
    acc = 0.0
    for c in coeffs:
        acc = acc * t + c
    return acc


def curve_crossing(h: WireCurve, v: WireCurve, start: np.ndarray, *, iterations: int = 30) -> np.ndarray:
    """Crossing (x, y) of a horizontal curve y = h(x) and a vertical one x = v(y).

    Fixed-point iteration x <- v(y), y <- h(x) from ``start``; it contracts because both
    slopes are below 1 in magnitude (wires within 45 degrees of their axis).
    """
    ch, cv = [float(c) for c in h.coeffs], [float(c) for c in v.coeffs]
    h0, v0 = float(h.s0), float(v.s0)
    x, y = float(start[0]), float(start[1])
    for _ in range(iterations):
        x_new = _horner(cv, y - v0)
        y_new = _horner(ch, x_new - h0)
        if abs(x_new - x) < 1e-6 and abs(y_new - y) < 1e-6:
            return np.array([x_new, y_new])
        x, y = x_new, y_new
    return np.array([x, y])


def crossing_angle_deg(h: WireCurve, v: WireCurve, point: np.ndarray) -> float:
    """Angle between the two curves' tangents at ``point``, degrees in [0, 90].

    In Python floats (``WireCurve.slope``'s arithmetic; the angle to the last bits of NumPy's), as it
    runs for every crossing of every image."""
    def slope(c: WireCurve, t: float) -> float:
        n = len(c.coeffs) - 1
        return _horner([float(a) * (n - k) for k, a in enumerate(c.coeffs[:-1])], t - float(c.s0))  # np.polyder

    sh, sv = slope(h, float(point[0])), slope(v, float(point[1]))
    c = abs(sv + sh) / (math.sqrt(1.0 + sh * sh) * math.sqrt(sv * sv + 1.0))
    return math.degrees(math.acos(min(1.0, c)))
