"""Accuracy measures shared by the calibration tests."""

from __future__ import annotations

import numpy as np


def w_error_px(W: np.ndarray, W_true: np.ndarray, size: tuple[int, int] = (320, 240)) -> np.ndarray:
    """Distance, visible px, between where ``W`` and ``W_true`` (3x3, IR -> visible) put a 17x13 grid over
    an IR image of ``size`` (width, height) px; shape (221,)."""
    xs, ys = np.meshgrid(np.linspace(0, size[0] - 1, 17), np.linspace(0, size[1] - 1, 13))
    P = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    a, b = W @ P, W_true @ P
    return np.linalg.norm(a[:2] / a[2] - b[:2] / b[2], axis=0)


def assert_cameras_meet_the_targets(result, truth: dict, *, rows: int, cols: int, ir_rms_px: float = 0.1) -> None:
    """Each camera of a calibration against the renderer's truth: focal within 0.2 %, principal point within
    1 px, and the refined crossings of the pairs used within 0.05 px RMS (visible) and ``ir_rms_px`` (IR).

    ``result`` is a :class:`stimuli.calibration.pipeline.CalibrationResult`; ``truth`` the rig set's
    truth.json (its ``mount`` and per-pair ``points_visible`` / ``points_ir``, shape (rows*cols, 2)).
    """
    cal, m = result.calibration, truth["mount"]
    for cam, c, limit in (("visible", cal.visible, 0.05), ("ir", cal.ir, ir_rms_px)):
        K = np.array(m[cam]["K"])
        assert np.abs(np.diag(c.K)[:2] / np.diag(K)[:2] - 1).max() < 0.002, cam
        assert np.abs(c.K[:2, 2] - K[:2, 2]).max() < 1.0, cam
        err = np.concatenate([np.linalg.norm(getattr(p, f"refined_{cam}")
                                             - np.array(tp[f"points_{cam}"]).reshape(rows, cols, 2),
                                             axis=2)[getattr(p, f"valid_{cam}")]
                              for p, tp in zip(result.pairs, truth["pairs"]) if p.used])
        assert np.sqrt(np.mean(err ** 2)) <= limit, cam
