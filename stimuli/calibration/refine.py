"""Sub-pixel refinement of the grid crossings (thesis 2.3.1 and 3.1).

For every crossing a small window is cut around it (smaller than the wire
spacing, so the lens distortion stays local). The two wires through the
crossing are first approximated from the neighbouring crossings of the grid;
then an E-M iteration alternates

- E: every window pixel near a line estimate is assigned to the nearer line
  (pixels farther than ``band_px`` from both are ignored);
- M: each line is re-fitted by weighted linear regression of its pixels
  (Eq. 3.1-3.3) with the pixel's wire intensity above the local background
  as its weight (wire polarity is handled by the caller's weight image:
  top-hat for bright wires, black-hat for dark ones);

and re-centres the window on the new crossing, until the crossing moves less
than ``tol_px``.

Which formulation of Eq. 3.1 is used: y = beta_y x + eps_y when the weighted
spread of the pixels along x is the larger (a line within 45 degrees of
horizontal), x = beta_x y + eps_x otherwise. The thesis says "the
formulation that has the largest beta"; read literally that would regress a
horizontal line's x on y, whose slope is undefined, so we read it as the
formulation whose slope is the best determined (|beta| <= 1). The means in
Eq. 3.2-3.3 are the weighted means, which makes the fit the weighted least
squares line (what ``numpy.polyfit(..., w=sqrt(w))`` computes).

Pixel coordinates are (x, y) = (column, row); pixel (r, c) of an image is at
(x, y) = (c, r).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _weighted_moments(x: np.ndarray, y: np.ndarray, w: np.ndarray):
    """Weighted means and centred second moments: (xm, ym, sxx, sxy, syy)."""
    sw = w.sum()
    xm, ym = (w @ x) / sw, (w @ y) / sw
    dx, dy = x - xm, y - ym
    wdx = w * dx
    return xm, ym, wdx @ dx, wdx @ dy, (w * dy) @ dy


def _regression(s_cross: float, s_in: float, mean_in: float, mean_out: float):
    """Slope and intercept of out = beta in + eps from the weighted moments."""
    beta = s_cross / s_in
    return beta, mean_out - beta * mean_in


def regress_y_on_x(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Weighted regression y = beta_y x + eps_y (Eq. 3.2).

    Parameters
    ----------
    x, y, w : ndarray, shape (N,)
        Pixel coordinates and non-negative weights.

    Returns
    -------
    beta_y, eps_y : float
    """
    xm, ym, sxx, sxy, _ = _weighted_moments(x, y, w)
    beta, eps = _regression(sxy, sxx, xm, ym)
    return float(beta), float(eps)


def regress_x_on_y(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Weighted regression x = beta_x y + eps_x (Eq. 3.3).

    Returns
    -------
    beta_x, eps_x : float
    """
    xm, ym, _, sxy, syy = _weighted_moments(x, y, w)
    beta, eps = _regression(sxy, syy, ym, xm)
    return float(beta), float(eps)


def fit_line(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted line fit choosing the formulation of Eq. 3.1 by the pixels' spread.

    The regression of y on x (:func:`regress_y_on_x`, Eq. 3.2) when the pixels spread more along x,
    else of x on y (:func:`regress_x_on_y`, Eq. 3.3); the moments are computed once for the choice
    and the fit.

    Returns
    -------
    ndarray, shape (3,)
        (a, b, c) with a x + b y = c and a^2 + b^2 = 1.
    """
    xm, ym, sxx, sxy, syy = _weighted_moments(x, y, w)
    if sxx >= syy:
        beta, eps = _regression(sxy, sxx, xm, ym)     # Eq. 3.2: y = beta x + eps
        line = np.array([-beta, 1.0, eps])
    else:
        beta, eps = _regression(sxy, syy, ym, xm)     # Eq. 3.3: x = beta y + eps
        line = np.array([1.0, -beta, eps])
    return line / np.hypot(line[0], line[1])


def line_through(point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(a, b, c) of the line through ``point`` (x, y) along ``direction`` (dx, dy), unit normal."""
    n = np.array([-direction[1], direction[0]], dtype=np.float64)
    n /= np.linalg.norm(n)
    return np.array([n[0], n[1], float(n @ point)])


def intersect_lines(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Crossing (x, y) of two lines given as (a, b, c)."""
    return np.linalg.solve(np.array([a[:2], b[:2]]), np.array([a[2], b[2]]))


@dataclass(frozen=True)
class RefineOptions:
    """Options of the crossing refinement.

    Attributes
    ----------
    window_frac : float
        Window half-size as a fraction of the distance to the nearest neighbouring crossing.
    window_px : tuple of float
        (min, max) window half-size, pixels.
    band_px : float
        Pixels farther than this from both line estimates are not used, pixels.
    max_iter : int
        E-M iterations at most.
    tol_px : float
        Convergence: the crossing moved less than this, pixels.
    """

    window_frac: float = 0.7
    window_px: tuple[float, float] = (4.0, 16.0)
    band_px: float = 1.5
    max_iter: int = 30
    tol_px: float = 1e-3


@dataclass(frozen=True)
class RefineResult:
    """Refined crossings of one image.

    Attributes
    ----------
    points : ndarray, shape (rows, cols, 2)
        (x, y) pixels.
    iterations : ndarray of int, shape (rows, cols)
    converged : ndarray of bool, shape (rows, cols)
    """

    points: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray


def refine_crossing(weights: np.ndarray, start: np.ndarray, dir_a: np.ndarray, dir_b: np.ndarray, *,
                    half_window_px: float, opts: RefineOptions = RefineOptions()) -> tuple[np.ndarray, int, bool]:
    """Refine one crossing of two wires by the E-M weighted regression.

    Parameters
    ----------
    weights : ndarray, shape (H, W)
        Wire intensity above the background (>= 0 on the wires).
    start : ndarray, shape (2,)
        First estimate (x, y) of the crossing.
    dir_a, dir_b : ndarray, shape (2,)
        First estimates of the two wire directions (dx, dy), e.g. from the neighbouring crossings.
    half_window_px : float
        Window half-size, pixels.

    Returns
    -------
    point : ndarray, shape (2,)
    iterations : int
    converged : bool
        False if it did not settle or ran away from the start by more than the window.
    """
    h_img, w_img = weights.shape
    line_a = line_through(start, dir_a)
    line_b = line_through(start, dir_b)
    c = np.asarray(start, dtype=np.float64)
    r = int(np.ceil(half_window_px))
    window = None
    floor = None
    for it in range(1, opts.max_iter + 1):
        cx, cy = int(round(c[0])), int(round(c[1]))
        if window is None or window[0] != (cx, cy):
            x0, x1 = max(cx - r, 0), min(cx + r, w_img - 1)
            y0, y1 = max(cy - r, 0), min(cy + r, h_img - 1)
            if x1 - x0 < 3 or y1 - y0 < 3:
                return c, it, False
            patch = weights[y0:y1 + 1, x0:x1 + 1].astype(np.float64).ravel()
            if floor is None:
                floor = float(np.median(patch))  # the background level of the window is weight 0
            ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1]
            wv = np.clip(patch - floor, 0, None)
            window = ((cx, cy), xs.ravel().astype(np.float64), ys.ravel().astype(np.float64), wv)
        _, xs, ys, wv = window
        da = np.abs(line_a[0] * xs + line_a[1] * ys - line_a[2])
        db = np.abs(line_b[0] * xs + line_b[1] * ys - line_b[2])
        sel_a = (da <= opts.band_px) & (da < db) & (wv > 0)
        sel_b = (db <= opts.band_px) & (db < da) & (wv > 0)
        if sel_a.sum() < 4 or sel_b.sum() < 4:
            return c, it, False
        line_a = fit_line(xs[sel_a], ys[sel_a], wv[sel_a])
        line_b = fit_line(xs[sel_b], ys[sel_b], wv[sel_b])
        try:
            new_c = intersect_lines(line_a, line_b)
        except np.linalg.LinAlgError:
            return c, it, False
        if np.linalg.norm(new_c - start) > half_window_px:
            return new_c, it, False
        moved = float(np.linalg.norm(new_c - c))
        c = new_c
        if moved < opts.tol_px:
            return c, it, True
    return c, opts.max_iter, False


def refine_grid(weights: np.ndarray, points: np.ndarray, *, opts: RefineOptions = RefineOptions()) -> RefineResult:
    """Refine every crossing of a detected grid.

    Parameters
    ----------
    weights : ndarray, shape (H, W)
        Wire intensity above the background.
    points : ndarray, shape (rows, cols, 2)
        Coarse crossings (x, y); (i, j) is horizontal wire i, vertical wire j.

    Returns
    -------
    RefineResult
    """
    rows, cols = points.shape[:2]
    out = np.empty_like(points, dtype=np.float64)
    iters = np.zeros((rows, cols), dtype=int)
    conv = np.zeros((rows, cols), dtype=bool)
    for i in range(rows):
        for j in range(cols):
            p = points[i, j]
            dir_h = points[i, min(j + 1, cols - 1)] - points[i, max(j - 1, 0)]
            dir_v = points[min(i + 1, rows - 1), j] - points[max(i - 1, 0), j]
            nb = [points[i + di, j + dj] for di, dj in ((0, 1), (0, -1), (1, 0), (-1, 0))
                  if 0 <= i + di < rows and 0 <= j + dj < cols]
            d_min = min(float(np.linalg.norm(q - p)) for q in nb)
            half = float(np.clip(opts.window_frac * d_min, *opts.window_px))
            out[i, j], iters[i, j], conv[i, j] = refine_crossing(weights, p, dir_h, dir_v,
                                                                half_window_px=half, opts=opts)
    return RefineResult(points=out, iterations=iters, converged=conv)


def _band_pixels(points: np.ndarray, u: np.ndarray, reach: int, half_band: int):
    """Pixel coordinates (n, 2R+1, 2B) along each line through ``points`` (n, 2) with direction ``u`` (n, 2):
    for every pixel column (row) within ``reach`` of the point, the ``2 half_band`` pixel rows (columns)
    around the line, each pixel once."""
    horiz = np.abs(u[:, 0]) >= np.abs(u[:, 1])
    along = np.arange(-reach, reach + 1, dtype=np.float64)
    across = np.arange(-half_band + 1, half_band + 1, dtype=np.float64)
    # along-axis coordinate a (x for a horizontal-ish line, y otherwise) and across-axis b
    pa = np.where(horiz, points[:, 0], points[:, 1])
    pb = np.where(horiz, points[:, 1], points[:, 0])
    slope = np.where(horiz, u[:, 1] / np.where(horiz, u[:, 0], 1.0), u[:, 0] / np.where(horiz, 1.0, u[:, 1]))
    a = np.round(pa)[:, None] + along[None, :]
    b_line = pb[:, None] + (a - pa[:, None]) * slope[:, None]
    b = np.floor(b_line)[:, :, None] + across[None, None, :]
    a = np.broadcast_to(a[:, :, None], b.shape)
    x = np.where(horiz[:, None, None], a, b)
    y = np.where(horiz[:, None, None], b, a)
    return x, y


def crossing_noise_var(weights: np.ndarray, points: np.ndarray, *, band_px: float, window_frac: float = 0.8,
                       window_px: tuple[float, float] = (4.0, 40.0)) -> tuple[np.ndarray, float]:
    """Expected squared error of each refined crossing from the noise of the image, px^2.

    Each wire in a crossing's window is placed by the weighted mean of its pixels' distances d_i
    across it (the M step, Eq. 3.1-3.3), delta = sum(w_i d_i) / sum(w_i). Noise of standard deviation
    sigma on every weight moves it by d delta / d w_i = (d_i - delta) / sum(w), so
    var(delta) = sigma^2 sum((d_i - delta)^2) / sum(w)^2 (the delta method), and the crossing of
    two wires with unit normals n_a, n_b moves by N^-1 (delta_a, delta_b), N = [n_a; n_b]. sigma comes
    from the image: away from the rig the weights are the background above its median, clipped at 0,
    so their mean square is sigma^2 / 2 (noise and what the median leaves of the scene's texture,
    which moves a wire as noise does). Written by
    hand: no library gives the noise of this estimator. Checked against the Monte-Carlo spread of
    :func:`refine_crossing` (``tests/test_calibration_noise.py``).

    Parameters
    ----------
    weights : ndarray, shape (H, W)
        Wire intensity above the background (as the refinement fits it).
    points : ndarray, shape (rows, cols, 2)
        The refined crossings (x, y), pixels.
    band_px : float
        The E-M band: pixels within it of a wire are that wire's.
    window_frac, window_px : float, (float, float)
        Window half-size: this fraction of the distance to the nearest crossing, clipped to
        ``window_px`` (min, max) pixels.

    Returns
    -------
    var : ndarray, shape (rows, cols)
        E |crossing error|^2, px^2 (both coordinates together).
    sigma : float
        The noise of the weights, grey levels.
    """
    w = np.asarray(weights, dtype=np.float32)
    h_img, w_img = w.shape
    P = np.asarray(points, dtype=np.float64)
    rows, cols = P.shape[:2]
    jn, jp = np.maximum(np.arange(cols) - 1, 0), np.minimum(np.arange(cols) + 1, cols - 1)
    i_n, ip = np.maximum(np.arange(rows) - 1, 0), np.minimum(np.arange(rows) + 1, rows - 1)
    dirs = (P[:, jp] - P[:, jn], P[ip] - P[i_n])  # along the horizontal, the vertical wire
    near = np.full((rows, cols), np.inf)  # distance to the nearest crossing, as refine_grid's windows
    d_h = np.linalg.norm(P[:, 1:] - P[:, :-1], axis=2)
    near[:, 1:], near[:, :-1] = np.minimum(near[:, 1:], d_h), np.minimum(near[:, :-1], d_h)
    d_v = np.linalg.norm(P[1:] - P[:-1], axis=2)
    near[1:], near[:-1] = np.minimum(near[1:], d_v), np.minimum(near[:-1], d_v)
    half = np.clip(window_frac * near, *window_px).ravel()
    c = P.reshape(-1, 2)
    normals = []
    for u in dirs:
        u = u.reshape(-1, 2)
        n = np.stack([-u[:, 1], u[:, 0]], axis=1)
        normals.append(n / np.linalg.norm(n, axis=1, keepdims=True))
    reach = int(np.ceil(half.max()))
    half_band = int(np.ceil(band_px * np.sqrt(2.0))) + 1  # the band's extent along a pixel axis
    # sigma from the image outside the rig (grown by the largest wire spacing): there the weights are
    # the background above its median, clipped at 0 (a tight grid's cells hold too few such pixels:
    # its wires lift the median of every cell)
    grow = float(max(np.nanmax(d_h), np.nanmax(d_v)))
    (x0, y0), (x1, y1) = c.min(axis=0) - grow, c.max(axis=0) + grow
    sub = w[::2, ::2]
    ys, xs = np.mgrid[0:h_img:2, 0:w_img:2]
    outside = (xs < x0) | (xs > x1) | (ys < y0) | (ys > y1)
    bg = (sub[outside] if outside.sum() >= 500 else sub.ravel()).astype(np.float64)
    sigma = float(np.sqrt(2.0 * np.mean(bg ** 2)))
    var = []
    for k, n in enumerate(normals):
        x, y = _band_pixels(c, dirs[k].reshape(-1, 2), reach, half_band)
        ok = (x >= 0) & (x < w_img) & (y >= 0) & (y < h_img)
        ok &= (np.abs(x - c[:, 0, None, None]) <= half[:, None, None]) & \
            (np.abs(y - c[:, 1, None, None]) <= half[:, None, None])
        dx, dy = x - c[:, 0, None, None], y - c[:, 1, None, None]
        d = n[:, 0, None, None] * dx + n[:, 1, None, None] * dy
        m = normals[1 - k]
        d_other = m[:, 0, None, None] * dx + m[:, 1, None, None] * dy
        ok &= (np.abs(d) <= band_px) & (np.abs(d) < np.abs(d_other))
        wv = np.where(ok, w[np.clip(y, 0, h_img - 1).astype(int), np.clip(x, 0, w_img - 1).astype(int)], 0.0)
        sw = np.maximum(wv.sum(axis=(1, 2)), 1e-9)
        mu = (wv * d).sum(axis=(1, 2)) / sw
        spread = (np.where(ok, (d - mu[:, None, None]) ** 2, 0.0)).sum(axis=(1, 2))
        var.append(sigma ** 2 * spread / sw ** 2)
    Ni = np.linalg.inv(np.stack(normals, axis=1))  # (n, 2, 2): crossing shift = N^-1 (delta_a, delta_b)
    total = np.einsum("nij,nj,nij->n", Ni, np.stack(var, axis=1), Ni)
    return total.reshape(rows, cols), sigma
