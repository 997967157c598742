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

And ``index.html``: every figure of the calibration with its +/- (the jackknife
standard error of ``pipeline.mount_uncertainty``), what to do when one is too
large (how many more pairs, and where to put the rig), the pairs with their
residuals or the reason they were left out, and links to the figures above.
"""

from __future__ import annotations

import html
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
    path = out / "index.html"
    path.write_text(report_html(result), encoding="utf-8")
    written.append(path)
    return written


def report_html(result) -> str:
    """The report's ``index.html``: the figures with their +/-, the advice, the pairs, links to the PNGs."""
    cal = result.calibration
    unc = cal.extra.get("mount_uncertainty", {})
    e = html.escape

    def pm(key, i=None, fmt=".2f", unit=""):
        if key not in unc:
            return "not estimated"
        v = unc[key] if i is None else unc[key][i]
        return f"&plusmn; {v:{fmt}} {unit}".strip()

    rows = []
    for cam, c in (("visible", cal.visible), ("ir", cal.ir)):
        label = "visible" if cam == "visible" else "IR"
        rows += [(f"{label} focal length fx, fy (px)", f"{c.K[0, 0]:.2f}, {c.K[1, 1]:.2f}",
                  f"{pm(f'{cam}_focal_se_pct', 0, '.3f', '%')}, {pm(f'{cam}_focal_se_pct', 1, '.3f', '%')}"),
                 (f"{label} principal point cx, cy (px)", f"{c.K[0, 2]:.2f}, {c.K[1, 2]:.2f}",
                  f"{pm(f'{cam}_principal_point_se_px', 0)}, {pm(f'{cam}_principal_point_se_px', 1)} px"),
                 (f"{label} reprojection RMS (px)", f"{c.rms_px:.3f}", "")]
    rows += [("mount rotation IR &rarr; visible (deg)", f"{cal.extra.get('rotation_deg', float('nan')):.3f}",
              pm("rotation_se_deg", fmt=".3f", unit="deg")),
             ("W, at worst over the IR image (visible px)", "", pm("W_se_px", unit="px"))]
    advice = unc.get("advice", [])  # pipeline.uncertainty_advice's sentences, as in the summary
    used = [p for p in result.pairs if p.used]
    parts = ["<!DOCTYPE html>", "<html><head><meta charset='utf-8'><title>wisar calibrate: report</title>",
             "<style>body{font-family:sans-serif;max-width:70em;margin:1em auto}td,th{padding:2px 8px;"
             "text-align:left}table{border-collapse:collapse}tr:nth-child(even){background:#eee}</style>",
             "</head><body>", "<h1>Calibration report</h1>",
             f"<p>{len(used)} of {len(result.pairs)} pairs used. Uncertainty: {e(unc.get('method', 'not estimated'))}"
             f" ({unc.get('pairs', len(used))} pairs); &plusmn; is one standard error, and the true value lies within "
             f"two of them on about 9 calibrations in 10 (docs/calibration.md).</p>",
             "<table><tr><th>figure</th><th>value</th><th>&plusmn; (standard error)</th></tr>"]
    parts += [f"<tr><td>{a}</td><td>{b}</td><td>{c}</td></tr>" for a, b, c in rows]
    parts.append("</table>")
    parts.append("<h2>What to do</h2>")
    parts.append("<ul>" + "".join(f"<li>{e(t)}</li>" for t in advice) + "</ul>" if advice else
                 "<p>Nothing: every standard error is within its target.</p>")
    parts.append("<h2>Pairs</h2><table><tr><th>pair</th><th>used</th><th>RMS visible / IR px</th>"
                 "<th>reason</th><th>figures</th></tr>")
    for p in result.pairs:
        links = [f"<a href='{e(p.name)}_grid.png'>grid</a>"]
        if p.used:
            links += [f"<a href='{e(p.name)}_undistort.png'>undistortion</a>",
                      f"<a href='{e(p.name)}_checker.png'>checkerboard</a>"]
        rms = f"{p.rms_visible_px:.3f} / {p.rms_ir_px:.3f}" if p.used or p.left_out_by_residual else ""
        parts.append(f"<tr><td>{e(p.name)}</td><td>{'yes' if p.used else 'no'}</td><td>{rms}</td>"
                     f"<td>{e(p.reason)}</td><td>{' '.join(links)}</td></tr>")
    parts += ["</table>", "</body></html>", ""]
    return "\n".join(parts)
