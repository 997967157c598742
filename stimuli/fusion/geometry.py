"""Where each visible pixel reads the IR frame: the lens models, the remap maps and the tile layout
of one calibration, computed once per :class:`~stimuli.fusion.FramePipeline`.

Pixel positions are (x, y) = (column, row), origin at the centre of the top-left pixel (OpenCV's
convention, see ``docs/formats.md``).

Aligned IR: the raw IR frame resampled onto the visible frame as shown, with
``cv2.remap(ir, map_x, map_y, cv2.INTER_LINEAR, borderMode=BORDER_CONSTANT,
borderValue=0)`` and float32 maps. For a visible pixel p the map holds the
raw IR pixel seen there: undistort p with the visible camera's K and dist,
apply ``W_ir_to_visible`` inverted (thesis Eq. 2.4, the plane at infinity),
and distort with the IR camera's K and dist. With
``undistort_visible=True`` the visible frame is undistorted too
(``cv2.initUndistortRectifyMap``) and the IR map targets the undistorted
visible frame. Visible pixels whose ray the IR camera does not see get 0
(never hot).

Tiles: the visible frame is cut into whole tiles of about 4 x 4 IR pixels
from the top-left corner (the rest, if the sizes do not divide, into two
strips); for each tile and strip :class:`_Geometry` keeps the box of IR
pixels its bilinear samples read, which :mod:`stimuli.fusion.tiles` uses to
skip the tiles that cannot be hot.
"""

from __future__ import annotations

import hashlib
import math
import threading
from dataclasses import dataclass

import cv2
import numpy as np

from wisar_common.formats.calibration import Calibration

#: Map value for visible pixels the IR camera does not see: far outside the
#: IR frame, so the bilinear footprint reads only the constant border (0).
_OUTSIDE = np.float32(-1000.0)
#: Tile size in IR pixels (x, y): the fastest in benchmarks/fusion.py.
_TILE_IR_PIXELS = (4, 4)
#: Visible pixels whose map is computed at once (bounds the float64 intermediates).
_MAP_CHUNK_PIXELS = 262144


# ---------------------------------------------------------------- lens models

def _distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """OpenCV's distortion model on normalized coordinates (N, 2) -> (N, 2).

    Written out in numpy because ``cv2.projectPoints`` is much slower on the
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


def _ir_max_radius(cal: Calibration) -> float:
    """:func:`_max_valid_radius` of the calibration's IR camera."""
    return _max_valid_radius(np.asarray(cal.ir.K, float), np.asarray(cal.ir.dist, float).ravel(),
                             tuple(int(v) for v in cal.ir.image_size))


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
    # written out: numpy's matmul of an (N, 2) by a (2, 3) is much slower here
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


# ---------------------------------------------------------------- the geometry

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
    tile_map_y: np.ndarray     # (separate CV_32FC1 maps: cv2.remap is slower on one interleaved CV_32FC2 map)
    tile_rows: np.ndarray      # (ntx * nty, th) intp: index of each pixel row of each tile in the frame seen as
                               # a 1-D array of tile rows (items of tw pixels; H * ntx of them, row-major)
    strips: tuple[tuple[int, int, int, int], ...]  # (x0, y0, x1, y1) of the right/bottom remainder
    box_index: np.ndarray      # (4, n_tiles + n_strips): flat (h+1)(w+1) integral-image indices of
                               # the IR box each tile (then each strip) reads from
    calibration: Calibration


def _build_geometry(cal: Calibration, undistort_visible: bool,
                    tile_ir_px: tuple[int, int] = _TILE_IR_PIXELS) -> _Geometry:
    """The maps, the undistortion maps and the tile layout of ``cal``.

    Raises
    ------
    ValueError
        If ``cal`` is not a :class:`~wisar_common.formats.calibration.Calibration`.
    """
    if not isinstance(cal, Calibration):
        raise ValueError(f"calibration must be a wisar_common.formats.calibration.Calibration "
                         f"(load one with load_calibration), got {type(cal).__name__}")
    W, H = (int(v) for v in cal.visible.image_size)
    w, h = (int(v) for v in cal.ir.image_size)
    map_x, map_y = _ir_maps(cal, undistort_visible)
    vmx = vmy = imx = imy = None
    if undistort_visible:
        Kv, dv = np.asarray(cal.visible.K, float), np.asarray(cal.visible.dist, float).ravel()
        Ki, di = np.asarray(cal.ir.K, float), np.asarray(cal.ir.dist, float).ravel()
        vmx, vmy = cv2.initUndistortRectifyMap(Kv, dv, None, Kv, (W, H), cv2.CV_32FC1)
        imx, imy = cv2.initUndistortRectifyMap(Ki, di, None, Ki, (w, h), cv2.CV_32FC1)
    tw, th = _tile_side(W, w, tile_ir_px[0]), _tile_side(H, h, tile_ir_px[1])
    ntx, nty = W // tw, H // th
    strips = []
    if ntx * tw < W:
        strips.append((ntx * tw, 0, W, H))
    if nty * th < H:
        strips.append((0, nty * th, ntx * tw, H))

    def cut(m: np.ndarray) -> np.ndarray:
        """(H, W) -> (nty * ntx, th * tw): the whole tiles of ``m``, one per row, row-major tile order."""
        return np.ascontiguousarray(m[: nty * th, : ntx * tw].reshape(nty, th, ntx, tw).transpose(0, 2, 1, 3)
                                    .reshape(nty * ntx, th * tw))

    # Pixel row r of tile (ty, tx) is frame row ty * th + r, columns tx * tw .. (tx + 1) * tw.
    tile_rows = ((np.arange(nty)[:, None, None] * th + np.arange(th)) * ntx
                 + np.arange(ntx)[None, :, None]).reshape(nty * ntx, th).astype(np.intp)
    box_index = _box_index(map_x, map_y, (w, h), cut, strips)
    return _Geometry(vis_size=(W, H), ir_size=(w, h), undistort_visible=undistort_visible, map_x=map_x, map_y=map_y,
                     vis_map_x=vmx, vis_map_y=vmy, ir_undist_x=imx, ir_undist_y=imy, tile=(tw, th),
                     tiles=(ntx, nty), tile_map_x=cut(map_x), tile_map_y=cut(map_y), tile_rows=tile_rows,
                     strips=tuple(strips), box_index=box_index, calibration=cal)


#: Geometries this process has built, by what they are made of (:func:`_geometry_key`), the most recently
#: used last. A geometry is only read once built (its arrays are made read-only), so pipelines of the same
#: cameras and W share one: a session's threshold tallies and its display, the many sessions of one
#: simulation. The maps take 0.1-0.3 s for 640x480 (cv2.undistortPoints over every visible pixel), a few
#: seconds for 4K. At most :data:`_GEOMETRIES_KEPT` are kept (about 6 MB each at 640x480, some 150 MB at
#: 4K): a live window's base mount and its latest refinement. The lock guards the dict (a live window
#: refines in a thread of its own); a geometry is built outside it.
_GEOMETRIES: dict[bytes, _Geometry] = {}
_GEOMETRIES_KEPT = 2
_GEOMETRIES_LOCK = threading.Lock()


def _geometry_key(cal: Calibration, undistort_visible: bool, tile_ir_px: tuple[int, int]) -> bytes:
    """What a geometry is made of: both cameras' size, K and distortion, W, the undistortion and the tiles."""
    parts = [repr((tuple(int(v) for v in cal.visible.image_size), tuple(int(v) for v in cal.ir.image_size),
                   bool(undistort_visible), tuple(int(v) for v in tile_ir_px))).encode()]
    for a in (cal.visible.K, cal.visible.dist, cal.ir.K, cal.ir.dist, cal.W_ir_to_visible):
        a = np.asarray(a, dtype=np.float64)
        parts += [repr(a.shape).encode(), a.tobytes()]
    return hashlib.sha256(b"|".join(parts)).digest()


def geometry_for(cal: Calibration, undistort_visible: bool,
                 tile_ir_px: tuple[int, int] = _TILE_IR_PIXELS) -> _Geometry:
    """:func:`_build_geometry` of ``cal`` (which raises its ValueError for anything but a Calibration), built
    once per process for the same cameras and W (:data:`_GEOMETRIES`); its arrays are read-only."""
    if not isinstance(cal, Calibration):
        return _build_geometry(cal, undistort_visible, tile_ir_px)  # its error message
    key = _geometry_key(cal, undistort_visible, tile_ir_px)
    with _GEOMETRIES_LOCK:
        geo = _GEOMETRIES.pop(key, None)
        if geo is not None:
            _GEOMETRIES[key] = geo  # the most recently used
            return geo
    geo = _build_geometry(cal, undistort_visible, tile_ir_px)
    for a in (geo.map_x, geo.map_y, geo.vis_map_x, geo.vis_map_y, geo.ir_undist_x, geo.ir_undist_y,
              geo.tile_map_x, geo.tile_map_y, geo.tile_rows, geo.box_index):
        if a is not None:
            a.setflags(write=False)
    with _GEOMETRIES_LOCK:
        _GEOMETRIES.pop(key, None)  # another thread may have built it meanwhile: keep one
        while _GEOMETRIES and len(_GEOMETRIES) >= _GEOMETRIES_KEPT:
            _GEOMETRIES.pop(next(iter(_GEOMETRIES)))
        _GEOMETRIES[key] = geo
    return geo


def _ir_maps(cal: Calibration, undistort_visible: bool) -> tuple[np.ndarray, np.ndarray]:
    """(map_x, map_y), each (H, W) float32: the raw IR (x, y) seen at each shown visible pixel, or
    :data:`_OUTSIDE` where the IR camera does not see."""
    W, H = (int(v) for v in cal.visible.image_size)
    r_max = _ir_max_radius(cal)
    map_x = np.empty((H, W), np.float32)
    map_y = np.empty((H, W), np.float32)
    xs = np.arange(W, dtype=np.float64)
    rows_per_chunk = max(1, _MAP_CHUNK_PIXELS // W)
    for y0 in range(0, H, rows_per_chunk):
        y1 = min(H, y0 + rows_per_chunk)
        gx, gy = np.meshgrid(xs, np.arange(y0, y1, dtype=np.float64))
        q = _shown_to_ir(np.stack([gx.ravel(), gy.ravel()], axis=-1), cal, undistort_visible, r_max)
        q[~np.isfinite(q).all(axis=1)] = _OUTSIDE
        map_x[y0:y1] = q[:, 0].reshape(y1 - y0, W)
        map_y[y0:y1] = q[:, 1].reshape(y1 - y0, W)
    return map_x, map_y


def _box_index(map_x: np.ndarray, map_y: np.ndarray, ir_size: tuple[int, int], cut,
               strips: list[tuple[int, int, int, int]]) -> np.ndarray:
    """(4, n_tiles + n_strips) intp: the flat integral-image indices (a, b, c, d) of the IR box of each tile,
    then of each strip, in an integral image of (h + 1, w + 1).

    The box holds the IR pixels the tile's bilinear samples read with a non-zero weight: floor(x) and
    floor(x) + 1. (If the remap rounds x up to the next integer, that pixel gets weight 1 and the one after
    it weight 0, so the box still holds every contribution.) An empty box (a tile the IR camera does not
    see) has a zero sum.
    """
    w, h = ir_size
    inside = (map_x > -1) & (map_x < w) & (map_y > -1) & (map_y < h)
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
    return np.stack([y0 * stride + x0, y0 * stride + x1, y1 * stride + x0, y1 * stride + x1]).astype(np.intp)


def _tile_side(n_vis: int, n_ir: int, ir_pixels: int = 8) -> int:
    """Tile side in visible pixels covering about ``ir_pixels`` IR pixels; a divisor of ``n_vis`` if one is near."""
    target = max(4.0, ir_pixels * n_vis / n_ir)
    divisors = [d for d in range(max(2, int(target / 2)), int(target * 2) + 1) if n_vis % d == 0]
    if divisors:
        return min(divisors, key=lambda d: abs(math.log(d / target)))
    return min(n_vis, int(round(target)))


def _tile_grid(frame: np.ndarray, g: _Geometry) -> np.ndarray:
    """A (nty, th, ntx, tw, 3) view of the whole tiles of a (H, W, 3) frame: tile (ty, tx) is [ty, :, tx]."""
    (tw, th), (ntx, nty) = g.tile, g.tiles
    s0, s1, s2 = frame.strides
    return np.lib.stride_tricks.as_strided(frame, shape=(nty, th, ntx, tw, 3),
                                           strides=(th * s0, s0, tw * s1, s1, s2))


# ---------------------------------------------------------------- the visible frame as shown

def _shown(g: _Geometry, visible: np.ndarray, out: np.ndarray | None) -> np.ndarray:
    """The visible frame as shown (undistorted with ``undistort_visible``), written into ``out``
    (which may be ``visible`` itself) or a new array."""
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
