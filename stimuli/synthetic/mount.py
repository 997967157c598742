"""The synthetic visible + IR camera mount: one set of true parameters shared by
the rig renderer and the flyover generator, so the calibration that the rig
images give is the one that aligns the flyover videos.

Conventions (the same as ``calibration.json``, see ``docs/formats.md``):

- Pixel coordinates are (x, y) = (column, row), origin at the centre of the
  top-left pixel, as OpenCV uses them.
- ``K`` is the 3x3 pinhole matrix, ``dist`` the OpenCV distortion vector
  (k1, k2, p1, p2, k3).
- A point X_ir in IR camera coordinates (metres) is X_vis = R X_ir + t in
  visible camera coordinates: ``R_ir_to_visible`` and ``t_ir_to_visible_m``.
- ``W_ir_to_visible = K_vis R K_ir^-1`` maps an undistorted IR pixel to an
  undistorted visible pixel for scene points far away (the plane at infinity),
  which is what the thesis uses at 60-100 m altitude (Eq. 2.4).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


def rotation_from_euler_deg(rx: float, ry: float, rz: float) -> np.ndarray:
    """Rotation matrix R = Rz @ Ry @ Rx from angles about x, y, z in degrees."""
    ax, ay, az = np.deg2rad([rx, ry, rz])
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


@dataclass(frozen=True)
class Camera:
    """One camera of the mount.

    Attributes
    ----------
    image_size : tuple of int
        (width, height) in pixels.
    K : ndarray, shape (3, 3)
        Intrinsic matrix, pixels.
    dist : ndarray, shape (5,)
        OpenCV distortion coefficients k1, k2, p1, p2, k3.
    """

    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project points given in this camera's coordinates (metres).

        Parameters
        ----------
        points_cam : ndarray, shape (N, 3)
            Points with z > 0.

        Returns
        -------
        ndarray, shape (N, 2)
            Distorted pixel positions (x, y).
        """
        pts = np.ascontiguousarray(points_cam, dtype=np.float64).reshape(-1, 1, 3)
        img, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.dist)
        return img.reshape(-1, 2)


def _visible_default() -> Camera:
    return Camera(
        image_size=(640, 480),
        K=np.array([[615.0, 0.0, 322.5], [0.0, 612.0, 238.0], [0.0, 0.0, 1.0]]),
        dist=np.array([-0.11, 0.06, 0.0006, -0.0004, 0.0]),
    )


def _ir_default() -> Camera:
    return Camera(
        image_size=(320, 240),
        K=np.array([[338.0, 0.0, 163.0], [0.0, 336.0, 118.5], [0.0, 0.0, 1.0]]),
        dist=np.array([-0.24, 0.13, -0.0010, 0.0008, 0.0]),
    )


@dataclass(frozen=True)
class Mount:
    """A visible + IR camera pair on one rigid mount (the truth of a synthetic set).

    Attributes
    ----------
    visible, ir : Camera
        The two cameras.
    R_ir_to_visible : ndarray, shape (3, 3)
        Rotation from IR camera to visible camera coordinates.
    t_ir_to_visible_m : ndarray, shape (3,)
        Position of the IR camera centre in visible camera coordinates, metres.
    """

    visible: Camera = field(default_factory=_visible_default)
    ir: Camera = field(default_factory=_ir_default)
    R_ir_to_visible: np.ndarray = field(default_factory=lambda: rotation_from_euler_deg(1.2, -2.1, 0.7))
    t_ir_to_visible_m: np.ndarray = field(default_factory=lambda: np.array([0.055, 0.008, 0.004]))

    @property
    def W_ir_to_visible(self) -> np.ndarray:
        """K_vis R K_ir^-1 (Eq. 2.4), normalised so that W[2, 2] = 1."""
        W = self.visible.K @ self.R_ir_to_visible @ np.linalg.inv(self.ir.K)
        return W / W[2, 2]

    def visible_to_ir_points(self, points_vis: np.ndarray) -> np.ndarray:
        """Express points given in visible camera coordinates in IR camera coordinates.

        Parameters
        ----------
        points_vis : ndarray, shape (N, 3)

        Returns
        -------
        ndarray, shape (N, 3)
        """
        p = np.asarray(points_vis, dtype=np.float64).reshape(-1, 3)
        return (p - self.t_ir_to_visible_m) @ self.R_ir_to_visible  # R^T (p - t), row-wise

    def to_truth_dict(self) -> dict:
        """The mount as plain JSON-ready data (used in ``truth.json``)."""
        return {
            "visible": {"image_size": list(self.visible.image_size), "K": self.visible.K.tolist(),
                        "dist": self.visible.dist.tolist()},
            "ir": {"image_size": list(self.ir.image_size), "K": self.ir.K.tolist(),
                   "dist": self.ir.dist.tolist()},
            "R_ir_to_visible": self.R_ir_to_visible.tolist(),
            "t_ir_to_visible_m": self.t_ir_to_visible_m.tolist(),
            "W_ir_to_visible": self.W_ir_to_visible.tolist(),
        }


DEFAULT_MOUNT = Mount()
