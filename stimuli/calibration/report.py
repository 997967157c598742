"""The ``--report DIR`` figures of ``wisar calibrate`` (PNG files written with OpenCV).

For every pair ``<name>``:

- ``<name>_grid.png`` (thesis Fig. 2.4): the visible and the IR image side by
  side (IR scaled to the visible height), the refined crossings drawn as
  crosses, wire (0, 0) marked, the row and column order shown by lines, and
  a red banner with the reason when the pair was rejected. Look at these to
  find a bad detection, then leave the pair out with ``--exclude NAME``.

For every used pair:

- ``<name>_undistort.png`` (Fig. 2.5): each image before (top) and after
  (bottom) removing the lens distortion (``cv2.undistort``): the wires must
  become straight.
- ``<name>_checker.png`` (Fig. 2.7): a checkerboard composite of the visible
  and the IR image before calibration (IR simply resized to the visible
  frame) and after (both undistorted, IR warped by W_ir_to_visible): edges
  must continue across the tiles. The rig is close to the cameras, so the
  baseline shifts it by a few pixels even after calibration (W is exact only
  for far scenes such as the ground seen from 60-100 m).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from wisar_common.progress import progress


def _bgr(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return img.copy()


def draw_grid(image: np.ndarray, points: np.ndarray | None, valid: np.ndarray | None, *, scale: float = 1.0) -> np.ndarray:
    """Draw the crossings (rows, cols, 2) (x, y) on a BGR copy of ``image`` scaled by ``scale``.

    Row lines are drawn in blue, column lines in green, crossings as yellow crosses
    (red: not used), crossing (0, 0) circled.
    """
    out = _bgr(image)
    if scale != 1.0:
        out = cv2.resize(out, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
    if points is None:
        return out
    sh = 4  # fixed-point bits for sub-pixel drawing
    p = np.round(points * scale * (1 << sh)).astype(np.int32)
    for row in p:
        cv2.polylines(out, [row.reshape(-1, 1, 2)], False, (255, 128, 0), 1, cv2.LINE_AA, sh)
    for col in p.transpose(1, 0, 2):
        cv2.polylines(out, [np.ascontiguousarray(col).reshape(-1, 1, 2)], False, (0, 200, 0), 1, cv2.LINE_AA, sh)
    rows, cols = points.shape[:2]
    for i in range(rows):
        for j in range(cols):
            ok = True if valid is None else bool(valid[i, j])
            colour = (0, 255, 255) if ok else (0, 0, 255)
            cv2.drawMarker(out, tuple(int(v) for v in np.round(points[i, j] * scale)), colour,
                           cv2.MARKER_CROSS, 7, 1, cv2.LINE_AA)
    cv2.circle(out, tuple(int(v) for v in np.round(points[0, 0] * scale)), 6, (0, 0, 255), 1, cv2.LINE_AA)
    return out


def checkerboard(a: np.ndarray, b: np.ndarray, *, tile_px: int = 40) -> np.ndarray:
    """Checkerboard composite of two BGR images of one size: tile (r, c) from ``a`` if r + c is even."""
    h, w = a.shape[:2]
    rr, cc = np.mgrid[0:h, 0:w]
    mask = ((rr // tile_px + cc // tile_px) % 2 == 0)[..., None]
    return np.where(mask, a, b)


def _banner(img: np.ndarray, text: str, colour) -> np.ndarray:
    out = img.copy()
    cv2.rectangle(out, (0, 0), (out.shape[1], 22), colour, -1)
    cv2.putText(out, text[:110], (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _imwrite(path: Path, image: np.ndarray) -> None:
    """cv2.imwrite, which returns False instead of raising on a full or read-only disk."""
    if not cv2.imwrite(str(path), image):
        import errno

        raise OSError(errno.EIO, "OpenCV could not write the image (is the disk full?)", str(path))


def write_report(result, report_dir, *, show_progress: bool = True) -> list[Path]:
    """Write the report figures of a :class:`~stimuli.calibration.pipeline.CalibrationResult`.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(report_dir)
    out.mkdir(parents=True, exist_ok=True)
    cal = result.calibration
    Kv, dv, Ki, di = cal.visible.K, cal.visible.dist, cal.ir.K, cal.ir.dist
    wv, hv = cal.visible.image_size
    written: list[Path] = []
    items = progress(result.pairs, desc="writing report") if show_progress else result.pairs
    for p in items:
        vis = cv2.imread(str(p.visible_path), cv2.IMREAD_COLOR)
        ir = cv2.imread(str(p.ir_path), cv2.IMREAD_COLOR)
        scale = hv / ir.shape[0]
        left = draw_grid(vis, p.refined_visible, p.valid_visible)
        right = draw_grid(ir, p.refined_ir, p.valid_ir, scale=scale)
        grid = np.hstack([left, right])
        grid = _banner(grid, f"{p.name}: used" if p.used else f"{p.name}: REJECTED - {p.reason}",
                       (0, 140, 0) if p.used else (0, 0, 200))
        path = out / f"{p.name}_grid.png"
        _imwrite(path, grid)
        written.append(path)
        if not p.used:
            continue
        und_v = cv2.undistort(vis, Kv, dv)
        und_i = cv2.undistort(ir, Ki, di)
        top = np.hstack([vis, cv2.resize(ir, (int(round(ir.shape[1] * scale)), hv))])
        bottom = np.hstack([und_v, cv2.resize(und_i, (int(round(ir.shape[1] * scale)), hv))])
        path = out / f"{p.name}_undistort.png"
        _imwrite(path, np.vstack([_banner(top, "before undistortion", (80, 80, 80)),
                                  _banner(bottom, "after undistortion", (0, 140, 0))]))
        written.append(path)
        before = checkerboard(vis, cv2.resize(ir, (wv, hv)))
        after = checkerboard(und_v, cv2.warpPerspective(und_i, cal.W_ir_to_visible, (wv, hv)))
        path = out / f"{p.name}_checker.png"
        _imwrite(path, np.hstack([_banner(before, "uncalibrated", (80, 80, 80)),
                                  _banner(after, "calibrated (undistorted, IR warped by W)", (0, 140, 0))]))
        written.append(path)
    return written
