"""Accuracy measure shared by the calibration tests."""

from __future__ import annotations

import numpy as np


def w_error_px(W: np.ndarray, W_true: np.ndarray, size: tuple[int, int] = (320, 240)) -> np.ndarray:
    """Distance, visible px, between where ``W`` and ``W_true`` (3x3, IR -> visible) put a 17x13 grid over
    an IR image of ``size`` (width, height) px; shape (221,)."""
    xs, ys = np.meshgrid(np.linspace(0, size[0] - 1, 17), np.linspace(0, size[1] - 1, 13))
    P = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    a, b = W @ P, W_true @ P
    return np.linalg.norm(a[:2] / a[2] - b[:2] / b[2], axis=0)
