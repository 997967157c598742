"""On-the-fly registration: a small correction of the calibration's IR-to-visible warp, estimated
from the two live images (the thesis' Future Work: "on-the-fly registration adjustments").

The IR frame is first aligned by the calibration (:meth:`stimuli.fusion.FramePipeline.aligned_ir`);
then OpenCV's ECC (``cv2.findTransformECC``, enhanced correlation coefficient, Evangelidis and
Psarakis 2008) finds the Euclidean motion M (a rotation and a shift, in visible pixels) that best
lines up the *gradient magnitudes* of the two images (visible and IR grey levels do not match, their
edges do). The corrected warp is ``W' = M^-1 W`` (the aligned IR then reads ``IR(W^-1 M p)``).

Guards, so the correction never makes the alignment worse than the calibration's:

- **bounded**: a shift above ``max_shift_px`` or a rotation above ``max_rotation_deg`` is refused;
- **confidence-gated**: the ECC correlation of the gradient images under the correction must beat
  the calibration's by ``min_gain`` on the frame it was measured on, and be at least ``min_cc``;
- **stable**: a correction is applied only when two consecutive estimates agree within
  ``agree_px`` (over the frame's corners), and the applied one moves towards them gradually.

The correction is always measured against the calibration (never against the previous correction),
so it cannot drift away from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from wisar_common.formats.calibration import Calibration


@dataclass(frozen=True)
class RefineConfig:
    """Options of :class:`Refiner`.

    Attributes
    ----------
    max_shift_px : float
        Largest correction shift, visible pixels.
    max_rotation_deg : float
        Largest correction rotation, degrees.
    min_gain : float
        The corrected gradient correlation must exceed the calibration's by this (0-1 scale).
    min_cc : float
        ... and be at least this.
    agree_px : float
        Two consecutive estimates must agree within this at the frame corners (visible pixels).
    analysis_width_px : int
        Images are reduced to about this width for ECC.
    smoothing : float
        Weight of a new agreed estimate in the applied correction (1 = jump to it).
    """

    max_shift_px: float = 24.0
    max_rotation_deg: float = 3.0
    min_gain: float = 0.02
    min_cc: float = 0.2
    agree_px: float = 1.5
    analysis_width_px: int = 320
    smoothing: float = 0.5

    def __post_init__(self) -> None:
        for name in ("max_shift_px", "max_rotation_deg", "agree_px", "smoothing"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RefineConfig.{name}: expected a positive number, got {v!r}")
        if self.smoothing > 1:
            raise ValueError(f"RefineConfig.smoothing: expected 0 < smoothing <= 1, got {self.smoothing!r}")


@dataclass(frozen=True)
class Correction:
    """A Euclidean correction M in visible pixels: p -> R(angle) p + (tx, ty), about the origin.

    Attributes
    ----------
    angle_deg, tx_px, ty_px : float
    """

    angle_deg: float = 0.0
    tx_px: float = 0.0
    ty_px: float = 0.0

    def matrix(self) -> np.ndarray:
        """(3, 3) float64 homogeneous matrix of M."""
        a = math.radians(self.angle_deg)
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, self.tx_px], [s, c, self.ty_px], [0.0, 0.0, 1.0]])

    @classmethod
    def from_matrix(cls, m: np.ndarray) -> "Correction":
        return cls(math.degrees(math.atan2(m[1, 0], m[0, 0])), float(m[0, 2]), float(m[1, 2]))

    def corner_shift_px(self, size: tuple[int, int], other: "Correction | None" = None) -> float:
        """Largest distance between where this and ``other`` (identity) send the frame's corners, pixels."""
        w, h = size
        pts = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float).T
        b = (other or Correction()).matrix()
        return float(np.max(np.hypot(*((self.matrix() @ pts) - (b @ pts))[:2])))


def corrected_calibration(cal: Calibration, correction: Correction) -> Calibration:
    """The calibration with ``W' = M^-1 W`` (module docstring)."""
    W = np.linalg.inv(correction.matrix()) @ np.asarray(cal.W_ir_to_visible, float)
    return replace(cal, W_ir_to_visible=W / W[2, 2])


def alignment_error_px(W_used: np.ndarray, W_true: np.ndarray, visible_size: tuple[int, int], *,
                       step_px: int = 16) -> float:
    """RMS distance, over a grid of visible pixels, between the IR pixels two warps read there.

    Parameters
    ----------
    W_used, W_true : (3, 3) array_like
        IR -> visible warps (undistorted pixels).
    visible_size : (W, H)

    Returns
    -------
    float
        RMS of ``|W_used^-1 p - W_true^-1 p|`` in IR pixels, p on a ``step_px`` grid.
    """
    w, h = visible_size
    ys, xs = np.mgrid[0:h:step_px, 0:w:step_px]
    p = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)]).astype(float)

    def back(W):
        q = np.linalg.inv(np.asarray(W, float)) @ p
        return q[:2] / q[2]

    return float(np.sqrt(np.mean(np.sum((back(W_used) - back(W_true)) ** 2, axis=0))))


def _gradient(grey: np.ndarray) -> np.ndarray:
    g = cv2.GaussianBlur(grey.astype(np.float32), (0, 0), 1.0)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    return cv2.magnitude(gx, gy)


@dataclass(frozen=True)
class RefineResult:
    """One refinement attempt.

    Attributes
    ----------
    estimate : Correction or None
        What ECC found (None when it did not converge).
    cc_calibration, cc_estimate : float
        Gradient correlation with the calibration alone and with the estimate (NaN when not measured).
    accepted : bool
        Whether the estimate passed the bounds and the confidence gate.
    reason : str
        Why it was refused ("" when accepted).
    """

    estimate: Correction | None
    cc_calibration: float
    cc_estimate: float
    accepted: bool
    reason: str = ""


class Refiner:
    """Estimates and keeps the correction; one instance on one thread (it owns a fusion pipeline).

    Parameters
    ----------
    pipeline : stimuli.fusion.FramePipeline
        A pipeline of the *calibration* (not of a corrected one): used for ``aligned_ir`` only.
    config : RefineConfig
    """

    def __init__(self, pipeline, config: RefineConfig = RefineConfig()) -> None:
        self.pipeline = pipeline
        self.config = config
        W, H = pipeline.visible_size
        self._factor = 1
        while W // (2 * self._factor) >= config.analysis_width_px:
            self._factor *= 2
        self.applied = Correction()
        self._last: Correction | None = None
        self.attempts = 0
        self.accepted = 0
        self.last_result: RefineResult | None = None

    def measure(self, visible: np.ndarray, ir_raw: np.ndarray) -> RefineResult:
        """ECC of this pair's gradients against the calibration's alignment (does not change :attr:`applied`)."""
        cfg = self.config
        f = self._factor
        vis = visible if visible.ndim == 2 else cv2.cvtColor(visible, cv2.COLOR_BGR2GRAY)
        aligned = self.pipeline.aligned_ir(ir_raw)
        seen = (cv2.remap(np.full(self.pipeline.ir_size[::-1], 255, np.uint8), *self.pipeline.maps,
                          cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0))
        size = (vis.shape[1] // f, vis.shape[0] // f)
        tv = _gradient(cv2.resize(vis, size, interpolation=cv2.INTER_AREA))
        ti = _gradient(cv2.resize(aligned, size, interpolation=cv2.INTER_AREA))
        mask = cv2.erode(cv2.resize(seen, size, interpolation=cv2.INTER_NEAREST), np.ones((5, 5), np.uint8))
        identity = np.eye(2, 3, dtype=np.float32)
        try:
            cc0 = float(cv2.computeECC(tv, ti, mask))
        except cv2.error:
            return RefineResult(None, math.nan, math.nan, False, "no texture to align on")
        warp = identity.copy()
        if self._last is not None:  # start from the last estimate (in analysis pixels)
            m = self._last.matrix()
            warp = np.array([[m[0, 0], m[0, 1], m[0, 2] / f], [m[1, 0], m[1, 1], m[1, 2] / f]], np.float32)
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-5)
        try:
            cc, warp = cv2.findTransformECC(tv, ti, warp, cv2.MOTION_EUCLIDEAN, criteria, mask, 5)
        except cv2.error:
            return RefineResult(None, cc0, math.nan, False, "ECC did not converge")
        m = np.vstack([warp.astype(float), [0, 0, 1]])
        m[:2, 2] *= f
        est = Correction.from_matrix(m)
        # ECC's own figure is on its smoothed images; measure both on the same ones
        cc1 = float(cv2.computeECC(tv, cv2.warpAffine(ti, warp, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP),
                                   mask))
        if math.hypot(est.tx_px, est.ty_px) > cfg.max_shift_px or abs(est.angle_deg) > cfg.max_rotation_deg:
            return RefineResult(est, cc0, cc1, False, f"beyond the bounds ({est.angle_deg:+.2f} deg, "
                                                      f"{math.hypot(est.tx_px, est.ty_px):.1f} px)")
        if not (cc1 >= cc0 + cfg.min_gain and cc1 >= cfg.min_cc):
            return RefineResult(est, cc0, cc1, False, f"not clearly better (correlation {cc0:.3f} -> {cc1:.3f})")
        return RefineResult(est, cc0, cc1, True)

    def update(self, visible: np.ndarray, ir_raw: np.ndarray) -> bool:
        """Measure this pair and move :attr:`applied` towards an agreed estimate; True when it changed."""
        res = self.measure(visible, ir_raw)
        self.attempts += 1
        self.last_result = res
        if not res.accepted:
            self._last = None
            return False
        size = self.pipeline.visible_size
        agreed = self._last is not None and res.estimate.corner_shift_px(size, self._last) <= self.config.agree_px
        self._last = res.estimate
        if not agreed:
            return False
        self.accepted += 1
        a = self.config.smoothing
        old = self.applied
        new = Correction(*(o + a * (e - o) for o, e in zip(
            (old.angle_deg, old.tx_px, old.ty_px),
            (res.estimate.angle_deg, res.estimate.tx_px, res.estimate.ty_px))))
        if new.corner_shift_px(size, old) < 0.1:
            return False
        self.applied = new
        return True

    def state(self) -> dict:
        """For the status line and the stats: the applied correction, attempts, acceptances, the last verdict."""
        r = self.last_result
        return {"applied": {"angle_deg": round(self.applied.angle_deg, 4), "tx_px": round(self.applied.tx_px, 3),
                            "ty_px": round(self.applied.ty_px, 3)},
                "attempts": self.attempts, "accepted": self.accepted,
                "last": None if r is None else {"accepted": r.accepted, "reason": r.reason,
                                                "cc_calibration": None if math.isnan(r.cc_calibration) else round(r.cc_calibration, 4),
                                                "cc_estimate": None if math.isnan(r.cc_estimate) else round(r.cc_estimate, 4)}}
