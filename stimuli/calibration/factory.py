"""A ``calibration.json`` without a rig: from a factory alignment or from matched points.

Two ways, both writing a normal ``wisar-calibration/1`` file whose ``"made_by"``
records how it was made (``docs/calibration.md`` has the recipes):

``wisar calibrate --from-similarity SCALE,DX,DY --visible-size WxH --ir-size WxH``
    The factory alignment of a dual camera (FLIR MSX "Real2IR" + offset, DJI
    dual cameras): a visible pixel p_v and the IR pixel p_i seen there satisfy
    ``p_v = c_v + SCALE (p_i - c_i) + (DX, DY)``, with c the image centres
    ``((w - 1) / 2, (h - 1) / 2)``; SCALE is visible pixels per IR pixel (> 0),
    DX, DY visible pixels.

``wisar calibrate --from-points POINTS.csv --visible-size WxH --ir-size WxH``
    At least 4 matched pixel pairs (columns ``visible_x, visible_y, ir_x,
    ir_y``, optional ``name``), no three of four on one line: a homography
    IR -> visible fitted robustly (``cv2.findHomography`` with RANSAC at
    ``ransac_px`` pixels, then least squares on the inliers). The residual of
    every pair is reported and pairs farther than ``ransac_px`` are named as
    outliers (left out of the fit).

Both treat the frames as free of lens distortion (``dist`` zero) and the
scene as far away (one plane-at-infinity homography, thesis Eq. 2.4), which
is what a factory alignment assumes too. ``W_ir_to_visible`` is the fitted
map; the camera matrices are nominal (principal point at the centre, focal
length the image width) and ``R_ir_to_visible`` is the rotation nearest to
``K_vis^-1 W K_ir`` for them: fusion uses only W, so neither affects a frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from wisar_common.formats.calibration import Calibration, CameraCalibration
from wisar_common.errors import InputError
from wisar_common.inputs import sha256_file

POINT_COLUMNS = ("visible_x", "visible_y", "ir_x", "ir_y")
#: Default RANSAC inlier distance, visible pixels.
RANSAC_PX = 3.0
#: A fit of more than 4 pairs must explain at least this share of them, and at least 5: any 4 pairs fit a
#: homography exactly (residual 0), so a fit through only 4 of them says nothing about the others.
MIN_INLIER_SHARE = 0.75
MIN_INLIERS = 5


@dataclass(frozen=True)
class PointFit:
    """The homography fit of matched points.

    Attributes
    ----------
    W : ndarray, (3, 3)
        Undistorted IR pixel -> visible pixel.
    residuals_px : ndarray, (N,)
        Distance between each pair's visible point and its IR point mapped by W, visible pixels.
    inliers : ndarray, (N,) bool
    names : tuple of str
        Each pair's name (the CSV's ``name`` column, or ``row K`` with K its line in the file).
    """

    W: np.ndarray
    residuals_px: np.ndarray
    inliers: np.ndarray
    names: tuple[str, ...]

    @property
    def rms_px(self) -> float:
        """RMS residual of the inliers, visible pixels."""
        r = self.residuals_px[self.inliers]
        return float(np.sqrt(np.mean(r * r)))

    def summary(self) -> str:
        n, k = len(self.residuals_px), int(self.inliers.sum())
        lines = [f"homography from {n} point pairs: {k} inliers, residual RMS {self.rms_px:.2f} px, "
                 f"max {self.residuals_px[self.inliers].max():.2f} px (visible pixels)"]
        out = [f"{self.names[i]} ({self.residuals_px[i]:.1f} px)" for i in np.flatnonzero(~self.inliers)]
        lines.append("outliers (left out): " + ", ".join(out) if out else "outliers: none")
        return "\n".join(lines)


def _nominal_camera(size: tuple[int, int]) -> CameraCalibration:
    w, h = size
    K = np.array([[float(w), 0.0, (w - 1) / 2.0], [0.0, float(w), (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    return CameraCalibration(image_size=(int(w), int(h)), K=K, dist=np.zeros(5), rms_px=float("nan"))


def _nearest_rotation(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return R


def _calibration(W: np.ndarray, visible_size, ir_size, made_by: dict) -> Calibration:
    vis, ir = _nominal_camera(visible_size), _nominal_camera(ir_size)
    W = np.asarray(W, float) / float(W[2, 2])
    R = _nearest_rotation(np.linalg.inv(vis.K) @ W @ ir.K)
    return Calibration(visible=vis, ir=ir, R_ir_to_visible=R, W_ir_to_visible=W, rig={}, pairs=[],
                       extra={"made_by": made_by})


def _check_size(size, what: str) -> tuple[int, int]:
    if (not isinstance(size, (tuple, list)) or len(size) != 2
            or not all(isinstance(v, (int, np.integer)) and v > 0 for v in size)):
        raise InputError(f"{what}: expected (width, height) in pixels, got {size!r}")
    return int(size[0]), int(size[1])


def similarity_homography(scale: float, dx: float, dy: float, visible_size, ir_size) -> np.ndarray:
    """W of ``p_v = c_v + scale (p_i - c_i) + (dx, dy)``: (3, 3)."""
    (vw, vh), (iw, ih) = visible_size, ir_size
    cv, ci = np.array([(vw - 1) / 2, (vh - 1) / 2]), np.array([(iw - 1) / 2, (ih - 1) / 2])
    t = cv - scale * ci + np.array([dx, dy])
    return np.array([[scale, 0.0, t[0]], [0.0, scale, t[1]], [0.0, 0.0, 1.0]])


def calibration_from_similarity(scale: float, dx: float, dy: float, *, visible_size, ir_size) -> Calibration:
    """A calibration from a factory alignment: IR scaled by ``scale`` and shifted by (dx, dy) visible pixels.

    Parameters
    ----------
    scale : float
        Visible pixels per IR pixel, > 0 (FLIR: ``W_vis / (Real2IR * W_ir)``, see docs/calibration.md).
    dx, dy : float
        Offset of the IR image centre from the visible image centre, visible pixels.
    visible_size, ir_size : tuple of int
        (width, height) of the frames, pixels.

    Raises
    ------
    InputError
        A scale that is not a positive finite number, or an offset that is not finite.
    """
    visible_size, ir_size = _check_size(visible_size, "--visible-size"), _check_size(ir_size, "--ir-size")
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise InputError(f"--from-similarity: SCALE must be > 0 (visible pixels per IR pixel, e.g. 2.0 for a "
                         f"1280-wide visible frame over a 640-wide IR frame of the same field), got {scale!r}")
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (dx, dy)):
        raise InputError(f"--from-similarity: DX and DY must be finite numbers of visible pixels, got {dx!r}, {dy!r}")
    W = similarity_homography(float(scale), float(dx), float(dy), visible_size, ir_size)
    return _calibration(W, visible_size, ir_size, {
        "method": "similarity", "scale": float(scale), "dx_px": float(dx), "dy_px": float(dy),
        "model": "p_visible = c_visible + scale (p_ir - c_ir) + (dx, dy); c = ((w - 1) / 2, (h - 1) / 2)",
        "note": "no lens distortion; nominal K; R_ir_to_visible is the rotation nearest K_vis^-1 W K_ir (unused by fusion)"})


def read_points(path: str | Path) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Matched points from a CSV: (visible (N, 2), ir (N, 2), names).

    Raises
    ------
    InputError
        One line naming the file: missing, unreadable, missing columns, non-numbers, fewer than 4 pairs.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: points file not found; give a CSV with columns {', '.join(POINT_COLUMNS)}")
    try:
        df = pd.read_csv(path, skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a readable CSV ({str(exc).splitlines()[0]}); give columns "
                         f"{', '.join(POINT_COLUMNS)}") from None
    missing = [c for c in POINT_COLUMNS if c not in df.columns]
    if missing:
        raise InputError(f"{path}: missing columns {missing}; expected {list(POINT_COLUMNS)} (and optionally "
                         f"'name'), one row per matched visible/IR pixel pair")
    for c in POINT_COLUMNS:
        num = pd.to_numeric(df[c], errors="coerce")
        bad = num.isna() | ~np.isfinite(num.to_numpy(dtype=float, na_value=np.nan))
        if bad.any():
            r = int(np.flatnonzero(bad.to_numpy())[0])
            raise InputError(f"{path}: row {r + 2}, column '{c}': expected a pixel coordinate, got {df[c].iloc[r]!r}")
        df[c] = num.astype(float)
    if len(df) < 4:
        raise InputError(f"{path}: {len(df)} point pair{'s' if len(df) != 1 else ''}; a homography needs at least 4 "
                         f"matched visible/IR pairs (better 8 or more, spread over the frame)")
    names = tuple(str(n) for n in df["name"]) if "name" in df.columns else tuple(f"row {i + 2}" for i in range(len(df)))
    vis = df[["visible_x", "visible_y"]].to_numpy(float)
    ir = df[["ir_x", "ir_y"]].to_numpy(float)
    return vis, ir, names


def _degenerate(points: np.ndarray, *, tol: float) -> bool:
    """True when the points lie on one line (or coincide), within ``tol`` pixels of spread."""
    c = points - points.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    return bool(s[-1] / math.sqrt(len(points)) < tol)


def fit_points(vis: np.ndarray, ir: np.ndarray, names: tuple[str, ...], *, source: str = "points",
               ransac_px: float = RANSAC_PX) -> PointFit:
    """Fit W (IR -> visible) to matched points robustly.

    Parameters
    ----------
    vis, ir : ndarray, (N, 2)
        (x, y) pixel positions of the same scene points in the visible and the IR frame, N >= 4.
    ransac_px : float
        Inlier distance in visible pixels.

    Raises
    ------
    InputError
        ``source``: fewer than 4 pairs, the points (or 3 of 4) on one line, or no homography found.
    """
    n = len(vis)
    if n < 4:
        raise InputError(f"{source}: {n} point pairs; a homography needs at least 4")
    for pts, which in ((vis, "visible"), (ir, "IR")):
        if _degenerate(pts, tol=1.0):
            raise InputError(f"{source}: the {which} points lie on one line; a homography needs points spread "
                             f"over the frame (at least 4, no three of four on one line) - add points off that line")
        if n == 4:
            for drop in range(4):
                tri = np.delete(pts, drop, axis=0)
                if _degenerate(tri, tol=1.0):
                    raise InputError(f"{source}: three of the four {which} points ({', '.join(np.delete(np.array(names), drop))}) "
                                     f"lie on one line; with 4 pairs no three may - move one or add more pairs")
    src, dst = ir.reshape(-1, 1, 2).astype(np.float64), vis.reshape(-1, 1, 2).astype(np.float64)
    if n == 4:
        W, mask = cv2.findHomography(src, dst, 0)
        inliers = np.ones(n, bool)
    else:
        W, mask = cv2.findHomography(src, dst, cv2.RANSAC, ransac_px, maxIters=5000, confidence=0.999)
        inliers = mask.ravel().astype(bool) if mask is not None else np.zeros(n, bool)
        if W is not None and inliers.sum() >= 4:
            W, _ = cv2.findHomography(src[inliers], dst[inliers], 0)  # least squares (+ LM) on the inliers
    if W is None or not np.all(np.isfinite(W)) or abs(np.linalg.det(W)) < 1e-12:
        raise InputError(f"{source}: no homography fits these points; check that each row pairs the same scene "
                         f"point in both frames (columns {', '.join(POINT_COLUMNS)})")
    mapped = cv2.perspectiveTransform(src, W).reshape(-1, 2)
    residuals = np.hypot(*(mapped - vis).T)
    inliers = residuals <= ransac_px if n > 4 else inliers
    k = int(inliers.sum())
    if n > 4 and (k < MIN_INLIERS or k < MIN_INLIER_SHARE * n):
        out = np.flatnonzero(~inliers)
        named = ", ".join(f"{names[i]} ({residuals[i]:.0f} px)" for i in out[:8]) + (", ..." if len(out) > 8 else "")
        raise InputError(f"{source}: the best homography explains only {k} of {n} pairs within {ransac_px:g} px "
                         f"(needs {max(MIN_INLIERS, math.ceil(MIN_INLIER_SHARE * n))}: at least "
                         f"{MIN_INLIER_SHARE:.0%} and {MIN_INLIERS}); these disagree: {named}; check that each row "
                         f"pairs the same scene point in both frames, or remove the wrong rows")
    return PointFit(W=W / W[2, 2], residuals_px=residuals, inliers=inliers, names=names)


def calibration_from_points(path: str | Path, *, visible_size, ir_size,
                            ransac_px: float = RANSAC_PX) -> tuple[Calibration, PointFit]:
    """A calibration from matched visible/IR points in a CSV (see the module docstring)."""
    visible_size, ir_size = _check_size(visible_size, "--visible-size"), _check_size(ir_size, "--ir-size")
    vis, ir, names = read_points(path)
    for pts, (w, h), which in ((vis, visible_size, "visible"), (ir, ir_size, "ir")):
        # a matched pixel lies in its frame; a frame's size of margin keeps points just outside it (extrapolated
        # ones) and refuses coordinates no camera gives (1e300, a column of another unit)
        outside = ~((pts[:, 0] >= -w) & (pts[:, 0] <= 2 * w) & (pts[:, 1] >= -h) & (pts[:, 1] <= 2 * h))
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            raise InputError(f"{path}: {names[i]}: {which}_x, {which}_y = {pts[i, 0]:g}, {pts[i, 1]:g} lies far outside "
                             f"the {w}x{h} {'IR' if which == 'ir' else which} frame ({int(outside.sum())} of "
                             f"{len(pts)} pairs); give pixel positions in the frame, or check --{which}-size")
    fit = fit_points(vis, ir, names, source=str(path), ransac_px=ransac_px)
    cal = _calibration(fit.W, visible_size, ir_size, {
        "method": "points", "points_file": str(Path(path).name), "points_sha256": sha256_file(path),
        "pairs": len(names), "inliers": int(fit.inliers.sum()), "residual_rms_px": fit.rms_px,
        "residual_max_px": float(fit.residuals_px[fit.inliers].max()), "ransac_px": float(ransac_px),
        "outliers": [{"name": names[i], "residual_px": float(fit.residuals_px[i])} for i in np.flatnonzero(~fit.inliers)],
        "note": "no lens distortion; nominal K; R_ir_to_visible is the rotation nearest K_vis^-1 W K_ir (unused by fusion)"})
    return cal, fit
