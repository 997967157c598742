"""A cheap flyover renderer for the sync and annotate tests: ground truth by construction.

The "ground" is one large grey texture (blurred noise at several scales, in
texture pixels). A camera flies over it: at true time t its image centre
looks at ground point ``centre(t)`` with the image turned by ``angle(t)``;
a frame is one ``cv2.warpAffine`` of the texture. The visible and the IR
camera share the path (a rigid mount) but differ in size, scale (ground
pixels per image pixel), a fixed rotation of their image axes, start time,
frame rate and grey-level mapping (the IR is an inverted, contrast-changed
version with noise). Targets are small rectangles on the ground, bright
(hot) in the IR when ``hot``; their true boxes in any frame come from the
same affine map.

This is much faster than :mod:`stimuli.synthetic` (about 1 ms a frame) and
exact, which is what the tests need: known offsets, frame rates and boxes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class Path2D:
    """A camera path over the texture: centre (ground px) and image rotation (rad) at time t (s).

    ``wobble_px`` / ``wobble_deg`` scale smoothed random noise (Gaussian,
    sigma ``wobble_smooth_s``, unit RMS; the roll/pitch/yaw wobble of a small
    UAV in turbulence), defined for t in -20 .. 280 s;
    ``curve_px`` is one slow sideways swing over ``curve_period_s``.
    """

    speed_px_s: float = 40.0
    start: tuple[float, float] = (300.0, 600.0)
    wobble_px: float = 6.0
    wobble_deg: float = 1.0
    curve_px: float = 0.0
    curve_period_s: float = 80.0
    wobble_smooth_s: float = 0.25
    seed: int = 0
    _spline: object = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from scipy.interpolate import CubicSpline
        from scipy.ndimage import gaussian_filter1d

        rng = np.random.default_rng(self.seed)
        rate = 20.0
        t = np.arange(-20.0, 280.0, 1 / rate)
        n = gaussian_filter1d(rng.standard_normal((len(t), 3)), self.wobble_smooth_s * rate, axis=0, mode="wrap")
        n /= n.std(axis=0)
        object.__setattr__(self, "_spline", CubicSpline(t, n, axis=0))

    def _wob(self, c: int, t: np.ndarray) -> np.ndarray:
        return self._spline(np.asarray(t, float))[..., c]

    def centre(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        x = self.start[0] + self.speed_px_s * t + self.wobble_px * self._wob(0, t)
        y = (self.start[1] + self.wobble_px * self._wob(1, t)
             + self.curve_px * np.sin(2 * np.pi * t / self.curve_period_s))
        return np.stack([x, y], axis=-1)

    def angle(self, t) -> np.ndarray:
        return np.deg2rad(self.wobble_deg) * self._wob(2, np.asarray(t, float))


@dataclass(frozen=True)
class Camera:
    """One camera of the mount: image size, ground px per image px, axis rotation (deg), start, fps."""

    size: tuple[int, int]
    scale: float
    mount_deg: float = 0.0
    start_s: float = 0.0
    fps: float = 30.0
    ir: bool = False

    def time(self, k) -> np.ndarray:
        return self.start_s + np.asarray(k, float) / self.fps

    def image_to_ground(self, path: Path2D, t: float) -> np.ndarray:
        """2x3 affine: image pixel (x, y) -> ground (texture) pixel at time t."""
        a = float(path.angle(t)) + math.radians(self.mount_deg)
        c, s = math.cos(a), math.sin(a)
        R = np.array([[c, -s], [s, c]]) * self.scale
        w, h = self.size
        centre = path.centre(t)
        off = centre - R @ np.array([(w - 1) / 2.0, (h - 1) / 2.0])
        return np.hstack([R, off[:, None]])


@dataclass(frozen=True)
class GroundTarget:
    """A rectangle on the ground (texture px): centre, size; bright in the visible, hot in IR if ``hot``."""

    target_id: str
    centre: tuple[float, float]
    size: tuple[float, float] = (14.0, 9.0)
    kind: str = "person"
    variant: str = "white_blanket"
    hot: bool = True
    visible_grey: int = 235


def make_texture(shape=(1400, 5200), seed: int = 0) -> np.ndarray:
    """(H, W) uint8 ground: blurred noise at several scales (features for phase correlation)."""
    rng = np.random.default_rng(seed)
    h, w = shape
    acc = np.zeros(shape, np.float32)
    for sigma, weight in ((40, 1.0), (12, 0.8), (4, 0.6), (1.2, 0.35)):
        small = (max(8, h // max(1, int(sigma))), max(8, w // max(1, int(sigma))))
        n = rng.standard_normal(small).astype(np.float32)
        n = cv2.resize(n, (w, h), interpolation=cv2.INTER_CUBIC)
        acc += weight * cv2.GaussianBlur(n, (0, 0), max(0.8, sigma / 4))
    acc = (acc - acc.mean()) / (acc.std() + 1e-6)
    return np.clip(128 + 40 * acc, 0, 255).astype(np.uint8)


class Flyover:
    """Renders frames of one camera over a texture with targets.

    Parameters
    ----------
    texture : (H, W) uint8
    path : Path2D
    targets : sequence of GroundTarget
    noise_seed : int
    """

    def __init__(self, texture: np.ndarray, path: Path2D, targets=(), noise_seed: int = 1) -> None:
        self.path = path
        self.targets = tuple(targets)
        self.vis_tex = texture.copy()
        # the IR sees another grey mapping of the same ground: inverted, compressed to 40-140
        self.ir_tex = (40 + (255 - texture.astype(np.float32)) * 100 / 255).astype(np.uint8)
        for tg in self.targets:
            cx, cy = tg.centre
            w, h = tg.size
            x0, y0, x1, y1 = int(round(cx - w / 2)), int(round(cy - h / 2)), int(round(cx + w / 2)), int(round(cy + h / 2))
            self.vis_tex[y0:y1, x0:x1] = tg.visible_grey
            self.ir_tex[y0:y1, x0:x1] = 230 if tg.hot else 60
        self._rng = np.random.default_rng(noise_seed)
        self._noise: dict[tuple[int, int], list[np.ndarray]] = {}

    def frame(self, cam: Camera, k: int, *, noise: float = 2.0) -> np.ndarray:
        """Frame k of camera ``cam``, (h, w) uint8."""
        t = float(cam.time(k))
        M = cam.image_to_ground(self.path, t)
        tex = self.ir_tex if cam.ir else self.vis_tex
        out = cv2.warpAffine(tex, M, cam.size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_REFLECT)
        if noise:
            # eight noise fields per size, picked at random: cheaper than new noise every frame
            fields = self._noise.get(out.shape)
            if fields is None:
                fields = [self._rng.normal(0, 1, out.shape).astype(np.float32) for _ in range(8)]
                self._noise[out.shape] = fields
            n = fields[int(self._rng.integers(8))]
            out = cv2.add(out.astype(np.float32), n * noise).clip(0, 255).astype(np.uint8)
        return out

    def frames(self, cam: Camera, n: int, **kw):
        for k in range(n):
            yield self.frame(cam, k, **kw)

    def box(self, cam: Camera, target: GroundTarget, k: int) -> tuple[float, float, float, float]:
        """True (x, y, w, h) of ``target`` in frame k of ``cam`` (bounding box of its projected corners)."""
        t = float(cam.time(k))
        M = np.vstack([cam.image_to_ground(self.path, t), [0, 0, 1]])
        inv = np.linalg.inv(M)
        cx, cy = target.centre
        w, h = target.size
        corners = np.array([[cx - w / 2, cy - h / 2, 1], [cx + w / 2, cy - h / 2, 1],
                            [cx + w / 2, cy + h / 2, 1], [cx - w / 2, cy + h / 2, 1]]).T
        p = (inv @ corners)[:2]
        x0, y0 = p.min(axis=1)
        x1, y1 = p.max(axis=1)
        return float(x0), float(y0), float(x1 - x0), float(y1 - y0)

    def in_view(self, cam: Camera, target: GroundTarget, k: int, margin: float = 2.0) -> bool:
        x, y, w, h = self.box(cam, target, k)
        W, H = cam.size
        return x >= margin and y >= margin and x + w <= W - margin and y + h <= H - margin


def write_video(path, frames, *, fps: float, size: tuple[int, int], colour: bool = True) -> int:
    """Write (h, w) grey frames to a video file (suffix picks the codec); the number written."""
    from stimuli.video import VideoWriter

    n = 0
    with VideoWriter(path, fps=fps, size=size, is_color=colour) as w:
        for f in frames:
            w.write(f)
            n += 1
    return n


def mount_calibration(vis: Camera, ir: Camera, *, f_ir: float = 500.0):
    """The :class:`wisar_common.formats.calibration.Calibration` of two renderer cameras (no distortion).

    Visible pixel offsets from the centre are ``(ir.scale / vis.scale) R(mount) (p_ir - c_ir)``: a pinhole
    pair turned about the optical axis, ``W = K_vis R K_ir^-1`` with ``f_vis = f_ir ir.scale / vis.scale``.
    """
    from wisar_common.formats.calibration import Calibration, CameraCalibration

    def K(f, size):
        return np.array([[f, 0, (size[0] - 1) / 2], [0, f, (size[1] - 1) / 2], [0, 0, 1.0]])

    a = math.radians(ir.mount_deg - vis.mount_deg)
    R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])
    Kv, Ki = K(f_ir * ir.scale / vis.scale, vis.size), K(f_ir, ir.size)
    return Calibration(visible=CameraCalibration(vis.size, Kv, np.zeros(5), 0.0),
                       ir=CameraCalibration(ir.size, Ki, np.zeros(5), 0.0),
                       R_ir_to_visible=R, W_ir_to_visible=Kv @ R @ np.linalg.inv(Ki))


def write_footage_set(root, fly: Flyover, vis: Camera, ir: Camera, *, frames: int, write_targets: bool = False):
    """A stimulus set (8 study + 1 training entries, all on one rendered pair) whose targets CSVs are not written.

    Entry ``v1`` is the one to annotate; the others get header-only targets CSVs so ``wisar check`` can pass
    once v1's is written (with ``write_targets`` all are written). Returns the set folder.
    """
    import json
    from pathlib import Path

    from wisar_common.formats.calibration import save_calibration
    from stimuli.stimulus_set import TARGET_COLUMNS

    root = Path(root)
    (root / "videos").mkdir(parents=True)
    (root / "targets").mkdir()
    write_video(root / "videos/v1_visible.mp4", (cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in fly.frames(vis, frames)),
                fps=vis.fps, size=vis.size)
    write_video(root / "videos/v1_ir.mkv", fly.frames(ir, frames, noise=1.0), fps=ir.fps, size=ir.size, colour=False)
    save_calibration(mount_calibration(vis, ir), root / "calibration.json")
    videos = []
    for n in range(1, 10):
        vid = f"v{n}" if n <= 8 else "t1"
        videos.append({"id": vid, "role": "study" if n <= 8 else "training", "number": n if n <= 8 else None,
                       "visible": "videos/v1_visible.mp4", "ir": "videos/v1_ir.mkv", "fps": float(vis.fps),
                       "frames": frames, "targets": f"targets/{vid}_targets.csv"})
        if vid != "v1" or write_targets:
            (root / f"targets/{vid}_targets.csv").write_text(",".join(TARGET_COLUMNS) + "\n")
    (root / "manifest.json").write_text(json.dumps({"format": "wisar-stimuli/1", "name": "footage-test",
                                                    "calibration": "calibration.json", "videos": videos}, indent=1))
    return root
