"""``calibration.json``: the calibrated visible + IR mount (format ``wisar-calibration/1``).

Fields (all matrices as nested lists, row-major)::

    {
      "format": "wisar-calibration/1",
      "visible": {"image_size": [w, h], "K": 3x3, "dist": [k1, k2, p1, p2, k3], "rms_px": float},
      "ir":      {... the same ...},
      "R_ir_to_visible": 3x3 rotation, IR camera -> visible camera coordinates,
      "W_ir_to_visible": 3x3, K_vis R K_ir^-1: undistorted IR pixel -> undistorted visible pixel,
      "rig": {"rows": int, "cols": int, "spacing_m": float},
      "pairs": [{"name": str, "used": bool, "reason": str, ...}, ...],
      ... other keys are kept but not interpreted (e.g. "rotation_spread_deg", "software")
    }

Pixel coordinates are (x, y) = (column, row), OpenCV's convention.
``docs/formats.md`` has the full description.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wisar_common.errors import InputError
from wisar_common.inputs import read_versioned_json
from wisar_common.outputs import write_json_atomic

FORMAT = "wisar-calibration/1"


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics of one camera.

    Attributes
    ----------
    image_size : tuple of int
        (width, height), pixels.
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (5,)
        OpenCV order k1, k2, p1, p2, k3.
    rms_px : float
        Reprojection RMS of the intrinsic fit, pixels.
    """

    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    rms_px: float = float("nan")

    def to_dict(self) -> dict:
        return {"image_size": [int(v) for v in self.image_size], "K": np.asarray(self.K).tolist(),
                "dist": np.asarray(self.dist).ravel().tolist(), "rms_px": float(self.rms_px)}


@dataclass(frozen=True)
class Calibration:
    """A calibrated mount, as read from or written to ``calibration.json``."""

    visible: CameraCalibration
    ir: CameraCalibration
    R_ir_to_visible: np.ndarray
    W_ir_to_visible: np.ndarray
    rig: dict = field(default_factory=dict)
    pairs: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        out: dict[str, Any] = {"format": FORMAT, "visible": self.visible.to_dict(), "ir": self.ir.to_dict(),
                               "R_ir_to_visible": np.asarray(self.R_ir_to_visible).tolist(),
                               "W_ir_to_visible": np.asarray(self.W_ir_to_visible).tolist(),
                               "rig": dict(self.rig), "pairs": list(self.pairs)}
        for k, v in self.extra.items():
            out.setdefault(k, v)
        return out


def save_calibration(cal: Calibration, path: str | Path) -> None:
    """Write ``cal`` to ``path`` atomically (validated first)."""
    validate_calibration_dict(cal.to_dict(), source=str(path))
    write_json_atomic(path, cal.to_dict())


def load_calibration(path: str | Path) -> Calibration:
    """Read and validate a ``calibration.json``.

    Raises
    ------
    InputError
        Naming the file and the field when something is missing or wrong.
    """
    data = read_versioned_json(path, FORMAT)
    return calibration_from_dict(data, source=str(path))


def _float_or_nan(v) -> float:
    """A number of the file, or NaN for one absent or ``null`` (not measured: strict JSON holds no NaN)."""
    return float("nan") if v is None else float(v)


def calibration_from_dict(data: dict, *, source: str = "calibration") -> Calibration:
    """Build a :class:`Calibration` from parsed JSON, validating every field."""
    validate_calibration_dict(data, source=source)

    def cam(d: dict) -> CameraCalibration:
        return CameraCalibration(image_size=(int(d["image_size"][0]), int(d["image_size"][1])),
                                 K=np.array(d["K"], dtype=np.float64),
                                 dist=np.array(d["dist"], dtype=np.float64).ravel(),
                                 rms_px=_float_or_nan(d.get("rms_px")))

    known = {"format", "visible", "ir", "R_ir_to_visible", "W_ir_to_visible", "rig", "pairs"}
    return Calibration(visible=cam(data["visible"]), ir=cam(data["ir"]),
                       R_ir_to_visible=np.array(data["R_ir_to_visible"], dtype=np.float64),
                       W_ir_to_visible=np.array(data["W_ir_to_visible"], dtype=np.float64),
                       rig=dict(data.get("rig", {})), pairs=list(data.get("pairs", [])),
                       extra={k: v for k, v in data.items() if k not in known})


def _matrix(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    if value is None:
        raise InputError(f"{where}: missing; expected a numeric array of shape {shape}")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected a numeric array of shape {shape}, got {value!r:.80}") from None
    if arr.shape != shape:
        raise InputError(f"{where}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{where}: contains NaN or infinity")
    return arr


def validate_calibration_dict(data: dict, *, source: str = "calibration") -> None:
    """Check every field of a parsed calibration; raise :class:`InputError` on the first problem."""
    for cam in ("visible", "ir"):
        d = data.get(cam)
        if not isinstance(d, dict):
            raise InputError(f"{source}: field '{cam}' missing or not an object")
        size = d.get("image_size")
        if (not isinstance(size, list) or len(size) != 2
                or not all(isinstance(v, int) and v > 0 for v in size)):
            raise InputError(f"{source}: field '{cam}.image_size' must be [width, height] in pixels, got {size!r}")
        K = _matrix(d.get("K"), (3, 3), f"{source}: field '{cam}.K'")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[2, 2] - 1) > 1e-9 or np.any(K[2, :2] != 0) or K[1, 0] != 0:
            raise InputError(f"{source}: field '{cam}.K' is not a camera matrix "
                             f"[[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        dist = np.array(d.get("dist", []), dtype=np.float64).ravel()
        if dist.shape not in ((4,), (5,), (8,), (12,), (14,)) or not np.all(np.isfinite(dist)):
            raise InputError(f"{source}: field '{cam}.dist' must be OpenCV distortion coefficients "
                             f"(k1, k2, p1, p2[, k3 ...]), got {d.get('dist')!r:.80}")
    R = _matrix(data.get("R_ir_to_visible"), (3, 3), f"{source}: field 'R_ir_to_visible'")
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise InputError(f"{source}: field 'R_ir_to_visible' is not a proper rotation (R R^T = I, det R = +1)")
    W = _matrix(data.get("W_ir_to_visible"), (3, 3), f"{source}: field 'W_ir_to_visible'")
    if abs(np.linalg.det(W)) < 1e-12 or np.linalg.cond(W) > 1e12:
        raise InputError(f"{source}: field 'W_ir_to_visible' is not invertible; recalibrate the mount")
