"""Camera and sensor models of the synthetic flyovers: ground -> image, then sensor traits.

:class:`GroundProjector` renders the ground plane into one camera of the
mount with the lens distortion exact and a single interpolation.

:class:`VisibleSensor` adds what a small colour camera does (auto white
balance and gain drifting slowly, vignetting, noise, slight blur);
:class:`IRSensor` what an uncooled thermal camera does (thesis 1.1.2, 4.1):
low resolution (the 320x240 camera), optical blur, a slower response than
the visible sensor (first-order lag), adaptive gain (range tracking with a
time constant) and noise with fixed column pattern.

Both sensors are deterministic: all randomness comes from the generator
given to them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stimuli.synthetic.mount import Camera
from stimuli.synthetic.terrain import IR_CODE_MIN_C, IR_CODE_STEP_C

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 40, 1e-10)


def plane_homography(R_world_to_cam: np.ndarray, t_world_to_cam_m: np.ndarray) -> np.ndarray:
    """3x3 H with normalised image point ~ H (x, y, 1) for ground points (x, y, 0).

    Parameters
    ----------
    R_world_to_cam : ndarray, shape (3, 3)
    t_world_to_cam_m : ndarray, shape (3,)
        X_cam = R X_world + t.
    """
    R = np.asarray(R_world_to_cam, float)
    return np.column_stack([R[:, 0], R[:, 1], np.asarray(t_world_to_cam_m, float).ravel()])


#: The rays of the cameras this process rendered last, by (image size, K, distortion): every video of a set
#: is seen by the same two cameras, and undistorting each pixel was 8 % of rendering a 4-s video.
_RAYS: dict[tuple, np.ndarray] = {}


def _rays_of(camera: Camera) -> np.ndarray:
    """The undistorted normalised ray of every distorted pixel of ``camera``, read-only float64 (h*w, 1, 2)."""
    K, dist = np.asarray(camera.K, np.float64), np.asarray(camera.dist, np.float64)
    key = (tuple(camera.image_size), K.tobytes(), dist.tobytes())
    rays = _RAYS.get(key)
    if rays is None:
        w, h = camera.image_size
        xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pix = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
        rays = cv2.undistortPoints(pix, camera.K, camera.dist, criteria=_UNDISTORT_CRITERIA)
        rays.setflags(write=False)  # shared by every projector of this camera
        if len(_RAYS) >= 4:  # the two cameras of a mount, and of the one rendered before it
            _RAYS.pop(next(iter(_RAYS)))
        _RAYS[key] = rays
    return rays


class GroundProjector:
    """Render the ground plane z = 0 into one camera, lens distortion included.

    For every *distorted* output pixel the undistorted normalised ray is
    computed once per camera and process (``cv2.undistortPoints``, iterated to convergence); a frame
    is then one perspective transform of those rays onto the ground texture
    (``cv2.perspectiveTransform``) and one ``cv2.remap``: the distortion is
    exact and there is a single interpolation.

    Parameters
    ----------
    camera : Camera
        Intrinsics and distortion; the output has ``camera.image_size`` (w, h).
    """

    def __init__(self, camera: Camera) -> None:
        self.camera = camera
        w, h = camera.image_size
        self._rays = _rays_of(camera)
        self._shape = (h, w)

    def maps(self, texture_from_ground: np.ndarray, R_world_to_cam: np.ndarray,
             t_world_to_cam_m: np.ndarray) -> np.ndarray:
        """Texture coordinates (col, row) of every output pixel, float32 (h, w, 2)."""
        H = plane_homography(R_world_to_cam, t_world_to_cam_m)
        G = texture_from_ground @ np.linalg.inv(H)
        m = cv2.perspectiveTransform(self._rays, G)
        return m.reshape(self._shape[0], self._shape[1], 2).astype(np.float32)

    def render(self, texture: np.ndarray, texture_from_ground: np.ndarray, R_world_to_cam: np.ndarray,
               t_world_to_cam_m: np.ndarray) -> np.ndarray:
        """The camera's view of ``texture`` laid on the ground: same dtype and channels, (h, w[, c]).

        Parameters
        ----------
        texture : ndarray, (rows, cols[, c])
            4 channels render about twice as fast as 3 (OpenCV's vectorised path).
        texture_from_ground : ndarray, shape (3, 3)
            World (x, y, 1) on the ground -> texture (col, row, 1).
        R_world_to_cam, t_world_to_cam_m : ndarray
            X_cam = R X_world + t.
        """
        return cv2.remap(texture, self.maps(texture_from_ground, R_world_to_cam, t_world_to_cam_m), None,
                         cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def _smooth_walk(rng: np.random.Generator, n: int, *, fps: float, period_s: float, sigma: float) -> np.ndarray:
    """A smooth random signal of ``n`` samples: sum of three sinusoids around ``period_s``, std about ``sigma``."""
    t = np.arange(n) / fps
    out = np.zeros(n)
    for k in range(3):
        p = period_s * rng.uniform(0.6, 1.6)
        out += np.sin(2 * np.pi * t / p + rng.uniform(0, 2 * np.pi)) * rng.uniform(0.5, 1.0)
    return out * sigma / np.sqrt(3 * 0.5 * 0.58)


@dataclass(frozen=True)
class VisibleSensorConfig:
    """Traits of the visible camera.

    Attributes
    ----------
    awb_drift : float
        Standard deviation of each channel's white-balance gain around 1.
    gain_drift : float
        Standard deviation of the auto-gain around ``exposure``.
    exposure : float
        Mean gain applied to the scene reflectance (snow saturates above ~1.08).
    noise_sigma : float
        Temporal noise, grey levels.
    vignetting : float
        Relative fall-off at the image corner.
    blur_sigma_px : float
        Optical blur, pixels.
    """

    awb_drift: float = 0.025
    gain_drift: float = 0.03
    exposure: float = 0.97
    noise_sigma: float = 2.2
    vignetting: float = 0.12
    blur_sigma_px: float = 0.55


class VisibleSensor:
    """Turns rendered BGR views into visible video frames (stateful over one video)."""

    def __init__(self, camera: Camera, n_frames: int, *, fps: float, rng: np.random.Generator,
                 config: VisibleSensorConfig = VisibleSensorConfig(), blur: bool = True) -> None:
        w, h = camera.image_size
        self.config = config
        self._blur = blur and config.blur_sigma_px > 0  # False when the ground texture already has it
        self._gains = np.stack([1.0 + _smooth_walk(rng, n_frames, fps=fps, period_s=9.0, sigma=config.awb_drift)
                                for _ in range(3)], axis=1)
        self._gains *= (config.exposure * (1.0 + _smooth_walk(rng, n_frames, fps=fps, period_s=6.0,
                                                                sigma=config.gain_drift)))[:, None]
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - camera.K[0, 2]) ** 2 + (yy - camera.K[1, 2]) ** 2) / float((w / 2) ** 2 + (h / 2) ** 2)
        self._vignette = np.repeat((1.0 - config.vignetting * r2).astype(np.float32)[..., None], 3, axis=2)
        # A bank of noise frames, cropped at random offsets: cheaper than fresh noise per frame
        # and, at 2 grey levels, indistinguishable from it.
        self._noise = np.rint(rng.standard_normal((4, h + 16, w + 16, 3), dtype=np.float32)
                              * config.noise_sigma).astype(np.int16)
        self._rng = rng
        self._size = (h, w)

    def frame(self, i: int, view_bgr: np.ndarray) -> np.ndarray:
        """Frame ``i`` from the rendered view (uint8 BGR or BGRA), uint8 (h, w, 3) BGR."""
        c = self.config
        img = cv2.GaussianBlur(view_bgr, (0, 0), c.blur_sigma_px) if self._blur else view_bgr
        h, w = self._size
        k = int(self._rng.integers(0, len(self._noise)))
        oy, ox = (int(v) for v in self._rng.integers(0, 16, 2))
        # OpenCV's saturating uint8 arithmetic: about 3x faster than the same in float numpy
        if img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)  # (cv2.transform with a 3x4 matrix is ~10x slower)
        img = cv2.transform(img, np.diag(self._gains[i]).astype(np.float32))
        img = cv2.multiply(img, self._vignette, dtype=cv2.CV_8U)
        return cv2.add(img, self._noise[k, oy:oy + h, ox:ox + w], dtype=cv2.CV_8U)


@dataclass(frozen=True)
class IRSensorConfig:
    """Traits of the IR camera.

    Attributes
    ----------
    blur_sigma_px : float
        Optical blur, IR pixels.
    lag : float
        First-order response: each frame keeps ``lag`` of the previous output
        (0 = as fast as the visible sensor). 0.4 at 30 fps is a time
        constant of about 36 ms: a moving hot spot leaves a short trail.
    agc_time_constant_s : float
        How fast the adaptive gain follows the scene's temperature range.
    agc_span_c : tuple of float
        Smallest and largest temperature span mapped onto 0-255, degrees C.
    agc_low_percentile, agc_high_percentile : float
        The range the gain tracks.
    noise_sigma : float
        Temporal noise, grey levels.
    column_noise_sigma : float
        Fixed column pattern, grey levels.
    """

    blur_sigma_px: float = 0.6
    lag: float = 0.4
    agc_time_constant_s: float = 0.8
    agc_span_c: tuple[float, float] = (26.0, 32.0)
    agc_low_percentile: float = 1.0
    agc_high_percentile: float = 99.9
    noise_sigma: float = 1.8
    column_noise_sigma: float = 1.2


class IRSensor:
    """Turns rendered temperature codes into IR video frames (stateful over one video)."""

    def __init__(self, camera: Camera, *, fps: float, rng: np.random.Generator,
                 config: IRSensorConfig = IRSensorConfig()) -> None:
        w, h = camera.image_size
        self.config = config
        self._fps = fps
        self._rng = rng
        self._column = rng.normal(0.0, config.column_noise_sigma, (1, w)).astype(np.float32)
        self._noise = rng.standard_normal((4, h + 16, w + 16), dtype=np.float32) * config.noise_sigma
        self._size = (h, w)
        self._state: np.ndarray | None = None
        self._lo: float | None = None
        self._span: float | None = None

    def temperature(self, view_code: np.ndarray) -> np.ndarray:
        """Degrees C of a rendered code view, float32 (h, w)."""
        return view_code.astype(np.float32) * IR_CODE_STEP_C + IR_CODE_MIN_C

    def frame(self, view_code: np.ndarray) -> np.ndarray:
        """The next IR frame from the rendered view, uint8 (h, w); frames must come in order."""
        c = self.config
        t = self.temperature(view_code)
        if c.blur_sigma_px > 0:
            t = cv2.GaussianBlur(t, (0, 0), c.blur_sigma_px)
        if self._state is None:
            self._state = t
        else:  # slow response: first-order lag behind the scene
            self._state = c.lag * self._state + (1.0 - c.lag) * t
        sample = self._state[::3, ::3].ravel()
        lo_now, hi_now = np.percentile(sample, [c.agc_low_percentile, c.agc_high_percentile])
        span_now = float(np.clip(hi_now - lo_now, *c.agc_span_c))
        if self._lo is None:
            self._lo, self._span = float(lo_now), span_now
        else:  # adaptive gain follows the range with a time constant
            a = float(np.exp(-1.0 / (self._fps * c.agc_time_constant_s)))
            self._lo = a * self._lo + (1 - a) * float(lo_now)
            self._span = a * self._span + (1 - a) * span_now
        h, w = self._size
        k = int(self._rng.integers(0, len(self._noise)))
        oy, ox = (int(v) for v in self._rng.integers(0, 16, 2))
        out = (self._state - self._lo) * (255.0 / self._span) + self._column + self._noise[k, oy:oy + h, ox:ox + w]
        return np.clip(out, 0, 255).astype(np.uint8)

    @property
    def gain_state(self) -> tuple[float, float]:
        """(low end, span) of the current adaptive gain, degrees C."""
        return (float(self._lo), float(self._span))
