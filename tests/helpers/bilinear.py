"""The bilinear warp written out in float64: the outside oracle for ``cv2.remap(..., INTER_LINEAR)`` of an IR
frame by the pipeline's maps (tests/test_fusion_pipeline.py) and the benchmark's per-pixel numpy baseline
(benchmarks/fusion.py)."""

from __future__ import annotations

import numpy as np


def bilinear(ir: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """The frame read bilinearly at the maps, 0 outside it, unrounded.

    Parameters
    ----------
    ir : ndarray, (h, w)
        Grey frame.
    map_x, map_y : ndarray, (H, W)
        Where each output pixel reads ``ir``: (x, y) pixel positions, origin at the centre of the
        top-left pixel.

    Returns
    -------
    ndarray, (H, W) float64
    """
    h, w = ir.shape
    mx, my = map_x.astype(np.float64), map_y.astype(np.float64)
    x0, y0 = np.floor(mx).astype(np.int64), np.floor(my).astype(np.int64)
    fx, fy = mx - x0, my - y0
    src = ir.astype(np.float64)

    def at(yy, xx):
        inside = (xx >= 0) & (xx < w) & (yy >= 0) & (yy < h)
        return np.where(inside, src[np.clip(yy, 0, h - 1), np.clip(xx, 0, w - 1)], 0.0)

    return ((1 - fx) * (1 - fy) * at(y0, x0) + fx * (1 - fy) * at(y0, x0 + 1)
            + (1 - fx) * fy * at(y0 + 1, x0) + fx * fy * at(y0 + 1, x0 + 1))
