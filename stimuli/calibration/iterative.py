"""Iterative refinement of the control points in the rig's plane (after Datta,
Kim and Kanade 2009, "Accurate camera calibration using iterative refinement
of control points").

The E-M weighted regression of ``refine.py`` (thesis Eq. 3.1-3.3) fits a
straight line to each wire inside a small window. Under a wide-angle lens the
wires bend within that window, and when the first guess (the Hough crossing)
is pixels away the regression settles on a biased crossing. Datta et al.
unwarp each image to the pattern's fronto-parallel view through the current
camera model, where the wires are straight, refine there, map the points
back and recalibrate until the parameters stop changing. Resampling the image
would add an interpolation bias of a few hundredths of a pixel to wires only
two pixels wide, so here the *pixel coordinates* are unwarped instead of the
intensities: every pixel of a window around the crossing the model predicts is
mapped through the inverse lens model (``cv2.undistortPoints``) and the rig
pose onto the rig plane, keeping its own weight (the wire intensity above the
background), and the thesis' E-M regression fits the two wires there, where
they are straight lines along the rig axes. The crossing found on the plane
is projected back through the same model (which undoes the mapping exactly,
whatever the model's error), both cameras are recalibrated from the new points,
and the loop repeats until the points move less than ``tol_px``.

Coordinates: image pixels (x, y) = (column, row), origin at the centre of the
top-left pixel (OpenCV). On the rig plane, near crossing (i, j) the E-M works
in (u, v) = ((X - j s) k, (Y - i s) k) with s the wire spacing (metres) and k
the local image scale (image pixels per metre), so bands and tolerances keep
their meaning in image pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stimuli.calibration.refine import RefineOptions


@dataclass(frozen=True)
class IterativeOptions:
    """Options of the fronto-parallel refinement loop.

    Attributes
    ----------
    max_rounds : int
        Map-refine-recalibrate rounds at most.
    tol_px : float
        Stop when the RMS movement of the control points between rounds is below this, pixels.
    window_frac : float
        Half-size of the window around a crossing, fraction of the distance to its nearest
        grid neighbour (the neighbouring parallel wires stay outside).
    max_window_px : float
        Upper bound of that half-size, image pixels.
    capture_band_factor : float
        The first E-M pass at each crossing uses a band this many times wider (it starts from
        the model's prediction, which may be pixels off in the first round); the second pass
        uses the camera's own band from its ``RefineOptions``.
    capture_reach_px : float
        In that first pass, pixels farther than the band plus this from the predicted wires are
        not mapped at all (the later rounds allow 1.5 px: the model is then hundredths off).
    wire_degree : int
        In the whole-wire rounds each crossing is where two *whole* wires meet: the thesis' E-M
        (assign each pixel within the band to the nearer wire, weighted regression per wire) runs
        over the pixels of every window along a wire at once, each wire a polynomial of this degree
        on the rig plane (``_whole_wire_crossings``). A wire then averages some 10 times the
        pixels of one window, which is what the noise-limited IR crossings need (Mount A's IR
        crossings 0.105 -> 0.091 px RMS; through the true model 0.107 -> 0.069 px with degree 1).
        Degree 3 rather than 1: a straight line locks in the current model's distortion (a wire
        that the model maps onto a slightly bent curve is forced straight, so the recalibration
        sees no curvature to correct), which left the IR principal point and the mount rotation
        worse on Mount A; a cubic keeps the bend a k1 error makes and still averages the noise.
        3 (default); 0: the per-crossing windows only. ``calibrate_folder`` runs the window rounds
        first, judges the pairs by their residual on those crossings, and only then the rounds with
        whole wires, on the pairs kept: a cubic along a whole wire also smooths away a local bend
        that no lens makes (the rippled image of
        ``test_a_pair_whose_crossings_disagree_with_the_lens_model_is_left_out_with_the_reason``
        shows 0.072 px RMS with whole wires, under the 0.1 px floor of the residual rule).
    window_tol_px : float
        When whole-wire rounds follow (``wire_degree`` > 0), the window rounds stop once the points
        move less than this, pixels RMS: they only have to bring the model close enough to judge
        the pairs and to start the whole wires, which then converge to ``tol_px`` on their own.
        1 px (default): in practice the first window round only (it moves the followed wires'
        crossings 0.1-0.3 px), since its second round (0.007 px on the default 20-pair set) left
        the whole wires' result as it was: on the benchmark's 12 sets (``--mount
        default|a|b|widest --pairs 16 --seeds 0,1,2``) every figure within 2.6 % of 0.02 px's
        (204 of 228 identical), for a round less (3 rather than 4; about a tenth of the CPU).
    final_wire_degree : int
        When > 0, one more round after convergence with whole wires of this degree, for the
        cameras in ``final_wire_cameras`` (measured with 1: the crossings' RMS drops but the
        rotation and W get worse, for the reason above; kept for such measurements).
    final_wire_cameras : tuple of str
    band_visible_px, band_ir_px : float
        The E-M band of each camera in these rounds, image pixels (0: the camera's
        ``RefineOptions.band_px``, that of the thesis' refinement in the image). Wider than there:
        a band that ends about one pixel from the wire cuts off the next pixel's share of a thin
        blurred wire on one side only, unless the wire sits centred on a pixel; along a wire that
        runs with the pixel rows that error is the same at every crossing (a visible wire 0.3 px off
        a pixel centre: 0.09 px RMS with 1.25 px, 0.008 px with 1.75 px). Not wider still: the band's
        extra pixels carry noise only (2.25 rather than 2.75 px for IR on the 28 benchmark sets).
    exclude_junctions : bool
        In the whole-wire rounds, a pixel within the band of both a horizontal and a vertical wire
        is left out of both fits rather than given to the nearer one. Near a crossing the other
        wire's bright pixels lie inside the band, and which of them fall in it depends on where the
        crossing sits within its pixel; off a wire the nearer-line rule of the thesis' E-M is kept.
        (Measured through the true model on noise-free thin IR wires along the pixel rows, 0 to
        0.45 px off the pixel centres: 0.012-0.062 px RMS with the nearer-line rule, 0-0.033 px
        without the junctions; on the 28 benchmark sets, with the bands above, the median rotation
        error fell from 0.022 to 0.016 deg and the median W error from 0.17 to 0.14 px.)
    """

    max_rounds: int = 6
    tol_px: float = 0.005
    window_frac: float = 0.8
    max_window_px: float = 40.0
    capture_band_factor: float = 2.0
    capture_reach_px: float = 4.0
    wire_degree: int = 3
    window_tol_px: float = 1.0
    final_wire_degree: int = 0
    final_wire_cameras: tuple = ("ir",)
    band_visible_px: float = 1.75
    band_ir_px: float = 2.25
    exclude_junctions: bool = True


def _neighbour_distances(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and smallest distance from each crossing to its grid neighbours, shapes (rows, cols), pixels."""
    rows, cols = points.shape[:2]
    dh = np.linalg.norm(np.diff(points, axis=1), axis=2)
    dv = np.linalg.norm(np.diff(points, axis=0), axis=2)
    tot, cnt = np.zeros((rows, cols)), np.zeros((rows, cols))
    low = np.full((rows, cols), np.inf)
    for d, a, b in ((dh, (slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                    (dv, (slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        for sl in (a, b):
            tot[sl] += d
            cnt[sl] += 1
            low[sl] = np.minimum(low[sl], d)
    return tot / cnt, low


def _horner(coef: np.ndarray, t: np.ndarray) -> np.ndarray:
    """sum_d coef[..., d] t^d by Horner's rule (coefficients lowest power first), shape of ``t``."""
    acc = coef[..., -1].copy()
    for d in range(coef.shape[-1] - 2, -1, -1):
        acc = acc * t + coef[..., d]
    return acc


def _row_medians(a: np.ndarray) -> np.ndarray:
    """``np.median(a, axis=1)`` of a (G, n) array by one ``np.partition``: the same values, without the
    wrapper's overhead, which dominated for the few hundred pixels of a window (some 10^4 windows a
    calibration, taken a size at a time)."""
    n = a.shape[1]
    m = n // 2
    if n % 2:
        return np.partition(a, m, axis=1)[:, m]
    part = np.partition(a, (m - 1, m), axis=1)
    return 0.5 * (part[:, m - 1] + part[:, m])


def _fit_line_fast(u: np.ndarray, v: np.ndarray, w: np.ndarray) -> tuple[float, float, float]:
    """``refine.fit_line`` (Eq. 3.1-3.3, the formulation by the pixels' spread) in Python floats.

    The same arithmetic, written out because it runs some 10^5 times per calibration on a few
    hundred points, where NumPy's per-call overhead dominates (tested equal to ``fit_line``).
    """
    sw = float(w.sum())
    um, vm = float(w @ u) / sw, float(w @ v) / sw
    du, dv = u - um, v - vm
    wdu = w * du
    suu, suv, svv = float(wdu @ du), float(wdu @ dv), float((w * dv) @ dv)
    if suu >= svv:
        beta = suv / suu                      # Eq. 3.2: v = beta u + eps
        a, b, c = -beta, 1.0, vm - beta * um
    else:
        beta = suv / svv                      # Eq. 3.3: u = beta v + eps
        a, b, c = 1.0, -beta, um - beta * vm
    n = (a * a + b * b) ** 0.5
    return a / n, b / n, c / n


def _em_axis_crossing(u: np.ndarray, v: np.ndarray, w: np.ndarray, start: np.ndarray, *, band_px: float,
                      half_px: float, max_iter: int, tol_px: float) -> tuple[np.ndarray, bool]:
    """The thesis' E-M (refine.py) on scattered points, for two wires near the u and v axes.

    E: each point within ``band_px`` of a line estimate goes to the nearer line; M: each line is
    the weighted regression of its points (Eq. 3.1-3.3, ``_fit_line_fast``). Starts from the
    axis-parallel lines through ``start``. Returns the crossing and whether it settled within
    ``half_px`` of the origin.
    """
    la = (0.0, 1.0, float(start[1]))  # along u: v = start_v
    lb = (1.0, 0.0, float(start[0]))  # along v: u = start_u
    cx, cy = float(start[0]), float(start[1])
    for _ in range(max_iter):
        da = np.abs(la[0] * u + la[1] * v - la[2])
        db = np.abs(lb[0] * u + lb[1] * v - lb[2])
        sel_a = (da <= band_px) & (da < db)
        sel_b = (db <= band_px) & (db < da)
        if np.count_nonzero(sel_a) < 4 or np.count_nonzero(sel_b) < 4:
            return np.array([cx, cy]), False
        la = _fit_line_fast(u[sel_a], v[sel_a], w[sel_a])
        lb = _fit_line_fast(u[sel_b], v[sel_b], w[sel_b])
        det = la[0] * lb[1] - la[1] * lb[0]
        if abs(det) < 1e-12:
            return np.array([cx, cy]), False
        nx = (la[2] * lb[1] - la[1] * lb[2]) / det  # Cramer's rule for the 2 x 2 system
        ny = (la[0] * lb[2] - la[2] * lb[0]) / det
        if (nx * nx + ny * ny) ** 0.5 > half_px:
            return np.array([nx, ny]), False
        moved = ((nx - cx) ** 2 + (ny - cy) ** 2) ** 0.5
        cx, cy = nx, ny
        if moved < tol_px:
            return np.array([cx, cy]), True
    return np.array([cx, cy]), False


def _em_axis_crossings(u: np.ndarray, v: np.ndarray, w: np.ndarray, win: np.ndarray, start: np.ndarray,
                       todo: np.ndarray, *, band_px: float, half_px: np.ndarray, max_iter: int,
                       tol_px: float) -> tuple[np.ndarray, np.ndarray]:
    """``_em_axis_crossing`` on every window at once: the same E-M steps and stopping rules per window,
    its sums by ``np.bincount`` over all windows' points (a different order of the additions than
    one window's dot products, so the same crossings to the last bits; a loop over the windows
    paid some 15 NumPy calls per window and iteration).

    Parameters
    ----------
    u, v, w : ndarray, shape (N,)
        Every window's points in its own (u, v) (image pixels from its predicted crossing) and weights.
    win : ndarray of int, shape (N,)
        The window of each point, 0 .. M - 1.
    start : ndarray, shape (M, 2)
        Each window's starting crossing, (u, v) pixels.
    todo : ndarray of bool, shape (M,)
        The windows to run (the others are returned as not converged, at ``start``).
    band_px : float
    half_px : ndarray, shape (M,)
        Each window's half size: a crossing farther from its origin has not converged.
    max_iter : int
    tol_px : float

    Returns
    -------
    crossings : ndarray, shape (M, 2)
        (u, v) pixels: where each window's E-M stopped (as ``_em_axis_crossing`` returns it).
    converged : ndarray of bool, shape (M,)
    """
    m = len(start)
    c = np.array(start, dtype=np.float64)
    # each window's two lines a u + b v = c as three arrays of coefficients each (one gather per
    # coefficient below rather than of (N, 3) rows: a third of this function's time went there)
    la = [np.zeros(m), np.ones(m), c[:, 1].copy()]  # along u: v = start_v
    lb = [np.ones(m), np.zeros(m), c[:, 0].copy()]  # along v: u = start_u
    ok = np.zeros(m, dtype=bool)
    active = todo.copy()
    for _ in range(max_iter):
        if not active.any():
            break
        on = active[win]
        # every point still in the running (the first iterations): the arrays as they are, not copies
        if on.all():
            pu, pv, pw, pk = u, v, w, win
        else:
            at = np.flatnonzero(on)
            pu, pv, pw, pk = u[at], v[at], w[at], win[at]
        da = np.abs(la[0][pk] * pu + la[1][pk] * pv - la[2][pk])
        db = np.abs(lb[0][pk] * pu + lb[1][pk] * pv - lb[2][pk])
        sels = ((da <= band_px) & (da < db), (db <= band_px) & (db < da))
        lines = []
        enough = active.copy()
        for sel in sels:
            at = np.flatnonzero(sel)
            k, uu, vv, ww = pk[at], pu[at], pv[at], pw[at]
            enough &= np.bincount(k, minlength=m) >= 4
            with np.errstate(invalid="ignore", divide="ignore"):
                sw = np.bincount(k, ww, m)
                um, vm = np.bincount(k, ww * uu, m) / sw, np.bincount(k, ww * vv, m) / sw
                du, dv = uu - um[k], vv - vm[k]
                suu, suv, svv = (np.bincount(k, ww * du * du, m), np.bincount(k, ww * du * dv, m),
                                 np.bincount(k, ww * dv * dv, m))
                by_u = suu >= svv  # Eq. 3.2 (v = beta u + eps) where u spreads more, else Eq. 3.3
                beta = np.where(by_u, suv / suu, suv / svv)
                a = np.where(by_u, -beta, 1.0)
                b = np.where(by_u, 1.0, -beta)
                cc = np.where(by_u, vm - beta * um, um - beta * vm)
                n = np.sqrt(a * a + b * b)
            lines.append((a / n, b / n, cc / n))
        active &= enough  # too few points on a line: not converged, at the last crossing
        new_a, new_b = lines
        with np.errstate(invalid="ignore", divide="ignore"):
            det = new_a[0] * new_b[1] - new_a[1] * new_b[0]
            singular = np.abs(det) < 1e-12
            active &= ~singular
            nx = (new_a[2] * new_b[1] - new_a[1] * new_b[2]) / det
            ny = (new_a[0] * new_b[2] - new_a[2] * new_b[0]) / det
        step = np.where(active)[0]
        for line, new_line in ((la, new_a), (lb, new_b)):
            for q in range(3):
                line[q][step] = new_line[q][step]
        nxy = np.stack([nx, ny], axis=1)[step]
        out = np.hypot(nxy[:, 0], nxy[:, 1]) > half_px[step]
        moved = np.hypot(nxy[:, 0] - c[step, 0], nxy[:, 1] - c[step, 1])
        c[step] = nxy
        settled = ~out & (moved < tol_px)
        ok[step[settled]] = True
        active[step[out | settled]] = False
    return c, ok


def _whole_wire_crossings(pool, found, conv, *, rows, cols, spacing_m, band_px, degree, max_iter, tol_px,
                          exclude_junctions=False):
    """The thesis' E-M weighted regression on the pixels of whole wires, on the rig plane.

    E: every pixel (each once, from the windows whose crossing converged) within ``band_px``
    (image pixels, through the local scale) of the nearest horizontal or vertical wire estimate
    goes to the nearer of the two (with ``exclude_junctions``: only when it is outside the band of
    the other; a pixel within both bands is left out); M: each wire is the weighted least-squares
    fit of its pixels, Y = i s + p_i(X) for horizontal wire i and X = j s + q_j(Y) for vertical wire j, with p and q
    polynomials of ``degree`` (1: the straight line of Eq. 3.2/3.3 in the formulation whose slope
    is the best determined, as on the rig plane the wires run along the axes). The crossings are
    the intersections of the fitted wires. Starts from the per-crossing estimates ``found``.

    Parameters
    ----------
    pool : list of tuple
        Per converged window: pixel keys (N,) int, rig-plane X, Y (N,) metres, weights (N,),
        local image scale (N,) pixels per metre.
    found : ndarray, shape (rows, cols, 2)
        Per-crossing estimates on the rig plane, metres.
    conv : ndarray of bool, shape (rows, cols)

    Returns
    -------
    ndarray, shape (rows, cols, 2)
        Crossings on the rig plane, metres (``found`` where not ``conv``).
    """
    keys = np.concatenate([q[0] for q in pool])
    _, first = np.unique(keys, return_index=True)  # a pixel in two windows counts once
    X, Y, w, k = (np.concatenate([q[n] for q in pool])[first] for n in (1, 2, 3, 4))
    span_u, span_v = max(cols - 1, 1) * spacing_m, max(rows - 1, 1) * spacing_m
    nd = degree + 1
    fams = []  # per family: (wire index per pixel, offset from the wire's nominal line, powers, weighted powers, count)
    for along, across, span, n_w in ((X, Y, span_u, rows), (Y, X, span_v, cols)):
        idx = np.clip(np.rint(across / spacing_m), 0, n_w - 1).astype(np.intp)
        # (2 deg + 1, N) powers by repeated products: an array ** array goes through pow() per element,
        # which was 40 % of this function's time
        powers = np.empty((2 * degree + 1, len(along)))
        powers[0] = 1.0
        t = along / span - 0.5
        for n in range(1, 2 * degree + 1):
            powers[n] = powers[n - 1] * t
        fams.append((idx, across - idx * spacing_m, powers, w * powers, n_w))
    # start: each wire through its per-crossing estimates (a lower degree when it has few of them)
    coef = [np.zeros((rows, nd)), np.zeros((cols, nd))]
    for m in range(rows):
        ok = conv[m]
        d = min(degree, int(ok.sum()) - 1)
        if d >= 0:
            coef[0][m, :d + 1] = np.polyfit(found[m, ok, 0] / span_u - 0.5, found[m, ok, 1] - m * spacing_m, d)[::-1]
    for m in range(cols):
        ok = conv[:, m]
        d = min(degree, int(ok.sum()) - 1)
        if d >= 0:
            coef[1][m, :d + 1] = np.polyfit(found[ok, m, 1] / span_v - 0.5, found[ok, m, 0] - m * spacing_m, d)[::-1]
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    pairs_pq = np.add.outer(np.arange(nd), np.arange(nd))
    cross = found.copy()
    k_median = float(np.median(k))  # the pixels' local scale, the same in every iteration
    for _ in range(max_iter):
        res = [(off - np.einsum("dn,nd->n", pw[:nd], c[idx])) * k for (idx, off, pw, _, _), c in zip(fams, coef)]
        a0, a1 = np.abs(res[0]), np.abs(res[1])
        if exclude_junctions:
            sel = [(a0 <= band_px) & (a1 > band_px), (a1 <= band_px) & (a0 > band_px)]
        else:
            sel = [(a0 <= band_px) & (a0 < a1), (a1 <= band_px) & (a1 < a0)]
        for (idx, off, pw, wpw, n_w), c, s in zip(fams, coef, sel):
            # every wire's weighted least squares at once, by its normal equations (a bincount per
            # moment rather than a solver call per wire: this runs some 10^3 times a calibration)
            at = np.flatnonzero(s)
            i_s, wpw_s, off_s = idx[at], wpw[:, at], off[at]  # the pixels taken, selected once
            mom = np.stack([np.bincount(i_s, weights=q, minlength=n_w) for q in wpw_s], axis=1)
            rhs = np.stack([np.bincount(i_s, weights=q * off_s, minlength=n_w) for q in wpw_s[:nd]], axis=1)
            enough = np.bincount(i_s, minlength=n_w) > 4 * nd
            if enough.any():
                c[enough] = np.linalg.solve(mom[enough][:, pairs_pq], rhs[enough][..., None])[..., 0]
        # crossings: X = j s + q_j(Y), Y = i s + p_i(X), by fixed-point steps (the slopes are small)
        cx, cy = cross[..., 0], cross[..., 1]
        ch, cv = coef[0][ii], coef[1][jj]  # (rows, cols, nd): each crossing's two wires
        for _ in range(4):
            cy = ii * spacing_m + _horner(ch, cx / span_u - 0.5)
            cx = jj * spacing_m + _horner(cv, cy / span_v - 0.5)
        new = np.stack([cx, cy], axis=-1)
        moved = float(np.abs(new - cross).max()) * k_median
        cross = new
        if moved < tol_px:
            break
    return np.where(conv[..., None], cross, found)


def _window_pixels(weights: np.ndarray, pred: np.ndarray, half: np.ndarray,
                   reach: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The pixels of every crossing's window that can enter the E-M, with their weights.

    Window (i, j) is the square of half-size ``ceil(half[i, j])`` about the rounded prediction
    ``pred[i, j]``, clipped to the image (none when under 4 pixels across); its weights are the
    image's above the window's median (the background level is weight 0), and only pixels of positive
    weight within ``reach`` pixels of either predicted wire (taken as straight through the window,
    along the direction to the neighbouring predictions; a wide lens bends them by a few tenths of a
    pixel over it) are kept. The windows of one size are taken together (a stack of patches, one
    ``np.partition`` for their medians), pixel by pixel the arithmetic of a loop over the windows,
    so the same numbers in the same order (a loop paid some 15 NumPy calls per window).

    Returns
    -------
    xs, ys : ndarray of int, shape (N,)
        The pixels, window by window in row-major order (i, j), row-major within a window.
    w : ndarray, shape (N,)
        Their weights, float64.
    counts : ndarray of int, shape (rows * cols,)
        Pixels per window.
    """
    h_img, w_img = weights.shape
    rows, cols = pred.shape[:2]
    rad = np.ceil(half).astype(int).ravel()
    centre = np.rint(pred).astype(int).reshape(-1, 2)  # round half to even, as round()
    ic, jc = np.arange(cols), np.arange(rows)
    d_h = (pred[:, np.minimum(ic + 1, cols - 1)] - pred[:, np.maximum(ic - 1, 0)]).reshape(-1, 2)
    d_v = (pred[np.minimum(jc + 1, rows - 1)] - pred[np.maximum(jc - 1, 0)]).reshape(-1, 2)
    lim_h = reach * np.hypot(d_h[:, 0], d_h[:, 1])
    lim_v = reach * np.hypot(d_v[:, 0], d_v[:, 1])
    x0, x1 = np.maximum(centre[:, 0] - rad, 0), np.minimum(centre[:, 0] + rad, w_img - 1)
    y0, y1 = np.maximum(centre[:, 1] - rad, 0), np.minimum(centre[:, 1] + rad, h_img - 1)
    ww, hh = x1 - x0 + 1, y1 - y0 + 1
    flat = pred.reshape(-1, 2)
    n_win = rows * cols
    taken = np.flatnonzero((ww >= 4) & (hh >= 4))  # x1 - x0 >= 3 and y1 - y0 >= 3: 4 pixels across or more
    shape_key = hh[taken] * (w_img + 1) + ww[taken]
    parts = []
    for key in np.unique(shape_key):
        g = taken[shape_key == key]
        h, w = int(hh[g[0]]), int(ww[g[0]])
        yy = y0[g, None] + np.arange(h)  # (G, h)
        xx = x0[g, None] + np.arange(w)  # (G, w)
        patch = weights[yy[:, :, None], xx[:, None, :]].astype(np.float64)  # (G, h, w)
        wv = patch - _row_medians(patch.reshape(len(g), h * w))[:, None, None]
        dx = (xx - flat[g, 0:1])[:, None, :]  # (G, 1, w)
        dy = (yy - flat[g, 1:2])[:, :, None]  # (G, h, 1)
        hx, hy = d_h[g, 0, None, None], d_h[g, 1, None, None]
        vx, vy = d_v[g, 0, None, None], d_v[g, 1, None, None]
        near = (wv > 0) & ((np.abs(hx * dy - hy * dx) <= lim_h[g, None, None])
                           | (np.abs(vx * dy - vy * dx) <= lim_v[g, None, None]))
        k, ys, xs = np.nonzero(near)
        parts.append((g[k], xs + x0[g][k], ys + y0[g][k], wv[k, ys, xs]))
    if not parts:
        return (np.empty(0, dtype=np.intp), np.empty(0, dtype=np.intp), np.empty(0), np.zeros(n_win, dtype=np.intp))
    win, xs, ys, wt = (np.concatenate(q) for q in zip(*parts))
    order = np.argsort(win, kind="stable")  # window order, each window's pixels in their own order
    return xs[order], ys[order], wt[order], np.bincount(win, minlength=n_win)


def refine_in_rig_plane(weights: np.ndarray, K: np.ndarray, dist: np.ndarray, rvec: np.ndarray, tvec: np.ndarray,
                        *, rows: int, cols: int, spacing_m: float, refine: RefineOptions,
                        opts: IterativeOptions = IterativeOptions(),
                        capture: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Refine every crossing of one image on the rig plane, through the current camera model.

    Parameters
    ----------
    weights : ndarray, shape (H, W)
        Wire intensity above the background (``extract.wire_weights``).
    K, dist : ndarray, shapes (3, 3) and (5,)
        Current camera model (OpenCV).
    rvec, tvec : ndarray, shape (3,)
        Current rig pose in this image (as ``cv2.calibrateCamera`` returns it).
    rows, cols : int
    spacing_m : float
    refine : RefineOptions
        The camera's E-M options (``band_px``, ``max_iter``, ``tol_px``, image pixels).
    opts : IterativeOptions
    capture : bool
        Run the wide-band capture pass first (needed while the model may be pixels off; the
        later rounds start within hundredths of a pixel and skip it). Without it and with
        ``opts.wire_degree`` > 0 (the whole-wire rounds) no window runs its own E-M: the whole
        wires start from the model's prediction, a window takes part when it holds four pixels
        in the band of each of its predicted wires (what that E-M needs to start), and a crossing
        converges when the whole wires put it inside its window (on the 28 benchmark sets: the
        same pairs used, rotation errors within 0.004 deg and W within 0.023 px of those with a
        per-window E-M first, medians unchanged; 8 % less time for 20 pairs).

    Returns
    -------
    points : ndarray, shape (rows, cols, 2)
        Refined crossings in the image, (x, y) pixels; the model's prediction where not converged.
    converged : ndarray of bool, shape (rows, cols)
    """
    h_img, w_img = weights.shape
    rvec = np.asarray(rvec, np.float64).reshape(3)
    tvec = np.asarray(tvec, np.float64).reshape(3)
    R = cv2.Rodrigues(rvec)[0]
    to_rig = np.linalg.inv(np.column_stack([R[:, 0], R[:, 1], tvec]))  # normalised image -> rig plane (X, Y, 1)
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    grid = np.stack([jj * spacing_m, ii * spacing_m, np.zeros((rows, cols))], axis=-1)
    pred = cv2.projectPoints(grid.reshape(-1, 1, 3), rvec, tvec, K, dist)[0].reshape(rows, cols, 2)
    mean_d, min_d = _neighbour_distances(pred)
    half = np.clip(opts.window_frac * min_d, 4.0, opts.max_window_px)
    # every window's pixels, mapped onto the rig plane in one call
    band_first = refine.band_px * (opts.capture_band_factor if capture else 1.0)
    reach = band_first + (opts.capture_reach_px if capture else 1.5)
    # every window's pixels near its two predicted wires, for all windows of one size at once
    xs_all, ys_all, wts_all, counts = _window_pixels(weights, pred, half, reach)
    # OpenCV's iterative inverse; 20 rounds bring k1 = -0.4 at the image corner to 1e-8 of a pixel
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 20, 1e-10)
    allpts = np.stack([xs_all, ys_all], axis=1).astype(np.float64).reshape(-1, 1, 2)
    if len(allpts) == 0:  # no wire anywhere near the prediction (a blank or foreign image)
        return pred, np.zeros((rows, cols), dtype=bool)
    # a pixel in the overlap of neighbouring windows (a third of them) is mapped once: undistortPoints
    # treats every point on its own, so the same numbers for a third less of its time
    _, first, inverse = np.unique(allpts[:, 0, 1] * w_img + allpts[:, 0, 0], return_index=True, return_inverse=True)
    und = cv2.undistortPoints(allpts[first], K, dist, criteria=crit).reshape(-1, 2)[inverse.ravel()]
    hom = np.column_stack([und, np.ones(len(und))]) @ to_rig.T
    plane = hom[:, :2] / hom[:, 2:3]
    out = pred.copy()
    conv = np.zeros((rows, cols), dtype=bool)
    found = np.zeros((rows, cols, 2))
    whole = opts.wire_degree > 0 and not capture
    # every window's pixels in the window's own (u, v) at once (pixel by pixel the arithmetic of a
    # loop over the windows, so the same numbers, without some 20 NumPy calls per window)
    win = np.repeat(np.arange(len(counts)), counts)  # the window of every mapped pixel
    w_i, w_j = np.divmod(win, cols)
    scale_px = (mean_d / spacing_m).ravel()[win]  # image pixels per metre on the rig, at its window
    u_all = (plane[:, 0] - w_j * spacing_m) * scale_px
    v_all = (plane[:, 1] - w_i * spacing_m) * scale_px
    lim = (0.8 * mean_d).ravel()[win]
    keep = (np.abs(u_all) <= lim) & (np.abs(v_all) <= lim)
    if whole:
        # the whole wires start from the model's prediction (hundredths of a pixel off by now):
        # a window only has to hold what the per-crossing E-M would need to start, four pixels
        # in the band of each predicted wire; whether the crossing holds is judged on the
        # whole wires' result below
        da, db = np.abs(v_all), np.abs(u_all)
        n_a = np.bincount(win[keep & (da <= refine.band_px) & (da < db)], minlength=rows * cols)
        n_b = np.bincount(win[keep & (db <= refine.band_px) & (db < da)], minlength=rows * cols)
        ok = ((n_a >= 4) & (n_b >= 4)).reshape(rows, cols)
        found[ok] = np.stack([(jj * spacing_m)[ok], (ii * spacing_m)[ok]], axis=-1)
        conv[ok] = True
        sel = keep & ok.ravel()[win]  # the pixels of the windows taken, in window order
        pool = [((allpts[:, 0, 1] * w_img + allpts[:, 0, 0])[sel], plane[sel, 0], plane[sel, 1], wts_all[sel],
                 scale_px[sel])]
    else:
        # every window's E-M at once (the capture pass first when asked), on its points in the window
        n_win = rows * cols
        pts = keep & (np.asarray(counts)[win] > 0)
        u, v, wk, kw = u_all[pts], v_all[pts], wts_all[pts], win[pts]
        c, ok = np.zeros((n_win, 2)), np.asarray(counts) > 0
        half_w = half.ravel()
        if capture:
            c, ok = _em_axis_crossings(u, v, wk, kw, c, ok, band_px=refine.band_px * opts.capture_band_factor,
                                       half_px=half_w, max_iter=refine.max_iter, tol_px=refine.tol_px)
        c, ok = _em_axis_crossings(u, v, wk, kw, c, ok, band_px=refine.band_px, half_px=half_w,
                                   max_iter=refine.max_iter, tol_px=refine.tol_px)
        scale_w = (mean_d / spacing_m).ravel()
        ok = ok.reshape(rows, cols)
        cs = (c / scale_w[:, None]).reshape(rows, cols, 2)
        found[ok] = np.stack([(jj * spacing_m)[ok] + cs[..., 0][ok], (ii * spacing_m)[ok] + cs[..., 1][ok]], axis=-1)
        conv[ok] = True
    if whole and conv.any():
        found = _whole_wire_crossings(pool, found, conv, rows=rows, cols=cols, spacing_m=spacing_m,
                                      band_px=refine.band_px, degree=opts.wire_degree, max_iter=refine.max_iter,
                                      tol_px=refine.tol_px, exclude_junctions=opts.exclude_junctions)
        # as the per-crossing E-M does: a crossing that left its window has not converged
        moved = np.linalg.norm(found - grid[..., :2], axis=2) * mean_d / spacing_m
        conv &= moved <= half
    if conv.any():
        obj = np.concatenate([found[conv], np.zeros((int(conv.sum()), 1))], axis=1).reshape(-1, 1, 3)
        out[conv] = cv2.projectPoints(obj, rvec, tvec, K, dist)[0].reshape(-1, 2)
    return out, conv
