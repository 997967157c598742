"""Synthetic images of the heated-wire calibration rig, with ground truth (thesis 2.3.1).

``render_rig_set`` photographs a ``rows x cols`` grid of wires with both
cameras of a :class:`~stimuli.synthetic.mount.Mount` (by default
``DEFAULT_MOUNT``, the mount of every synthetic flyover set) and writes

- ``<name>_visible.png`` (colour, 8-bit) and ``<name>_ir.png`` (grey, 8-bit)
  for each pair, in the rig-folder format of ``docs/formats.md``;
- ``truth.json`` (``"format": "wisar-rig-truth/1"``)::

    {"format": "wisar-rig-truth/1",
     "mount": Mount.to_truth_dict(),       # K, dist, R_ir_to_visible, t, W of both cameras
     "rig": {"rows", "cols", "spacing_m", "wire_extension_m", "wire_width_visible_m", "wire_width_ir_m"},
     "seed": int, "supersample": {"visible": int, "ir": int},
     "pairs": [{"name": "pair00",
                "rig_to_visible": {"R": 3x3, "t_m": [3]},   # X_vis = R @ (x, y, 0) + t
                "distance_m": float, "tilt_deg": [rx, ry, rz], "visible_polarity": "dark"|"bright",
                "points_visible": rows*cols x [x, y],       # true distorted pixel position,
                "points_ir": rows*cols x [x, y]}]}          # point (i, j) at index i*cols + j

How the images are made (nothing is drawn at the answer): every image pixel is
split into ``S x S`` sub-pixels; each sub-pixel centre is un-distorted through
the camera's true lens model (OpenCV's iterative inverse, run to convergence),
its ray is intersected with the rig plane, and the fraction of the sub-pixel's
footprint on the plane covered by each wire (a band of the wire's width around
its centre line) is computed analytically. As in a camera, the optics blur
(a Gaussian point spread) comes before the sensor integrates: the sub-pixel
coverage is blurred at the sub-pixel resolution and only then averaged down
to the image pixel (area sampling), so the pixel values keep the sub-pixel
position of a wire narrower than a pixel. Averaging first and blurring the
pixel image afterwards would give the same pixels wherever such a wire sits
inside its pixel ("pixel locking"), which no lens does. The visible camera
blurs a little, and sees a textured, unevenly lit background and sensor
noise, with wires darker or brighter than the background (chosen per pair).
The IR camera sees warm wires on a smooth cooler background, blurs more, adds
more noise and a faint column pattern, and applies an automatic gain
(percentile stretch) as IR cameras do. The smooth backgrounds are blurred at
the pixel resolution with the same point spread.

Pixel coordinates are (x, y) = (column, row) with the origin at the centre of
the top-left pixel. Rig point (i, j) (i: horizontal wire from the top, j:
vertical wire from the left) is at (j * spacing_m, i * spacing_m, 0) in the
rig frame, as in ``docs/formats.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from scipy.special import erf

from wisar_common.errors import InputError
from wisar_common.progress import progress
from wisar_common.outputs import write_json_atomic
from stimuli.synthetic.mount import DEFAULT_MOUNT, Camera, Mount, rotation_from_euler_deg

TRUTH_FORMAT = "wisar-rig-truth/1"


@dataclass(frozen=True)
class RigGeometry:
    """The physical rig.

    Attributes
    ----------
    rows, cols : int
        Number of horizontal and vertical wires.
    spacing_m : float
        Distance between neighbouring wires, metres.
    wire_extension_m : float
        How far each wire runs past the outermost crossing, metres.
    wire_width_visible_m : float
        Wire diameter as the visible camera sees it, metres.
    wire_width_ir_m : float
        Width of the warm band the IR camera sees, metres.
    """

    rows: int = 7
    cols: int = 9
    spacing_m: float = 0.1
    wire_extension_m: float = 0.05
    wire_width_visible_m: float = 0.003
    wire_width_ir_m: float = 0.004

    def object_points(self) -> np.ndarray:
        """Crossings in the rig frame, shape (rows*cols, 3), point (i, j) at index i*cols + j."""
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.stack([j.ravel() * self.spacing_m, i.ravel() * self.spacing_m,
                         np.zeros(self.rows * self.cols)], axis=1)

    def outline(self) -> np.ndarray:
        """Corners of the wire ends' bounding rectangle in the rig frame, shape (4, 3)."""
        e = self.wire_extension_m
        w = (self.cols - 1) * self.spacing_m
        h = (self.rows - 1) * self.spacing_m
        return np.array([[-e, -e, 0], [w + e, -e, 0], [w + e, h + e, 0], [-e, h + e, 0]], dtype=np.float64)


@dataclass(frozen=True)
class PoseRange:
    """Where the rig may be put in front of the mount.

    Attributes
    ----------
    distance_m : tuple of float
        (min, max) distance of the rig centre from the visible camera, metres. The default
        keeps the rig large in the IR image, as a calibrator would (farther rigs, up to 3 m,
        calibrate too but the homography decomposition is noisier; see docs/calibration.md).
    tilt_deg : tuple of float
        Maximum absolute rotation about the camera x, y and z axes, degrees.
    margin_frac : float
        The whole rig must stay this fraction of the image size inside both images.
    corner_frac : float
        Share of the pairs whose rig is pushed as far as it fits towards a random image corner
        (where a wide lens bends the wires most); 0 keeps the rig near the centre.
    offset_frac : tuple of float
        Largest sideways (x, y) offset of the rig centre as a fraction of its distance.
    """

    distance_m: tuple[float, float] = (1.0, 2.2)
    tilt_deg: tuple[float, float, float] = (30.0, 30.0, 10.0)
    margin_frac: float = 0.04
    corner_frac: float = 0.0
    offset_frac: tuple[float, float] = (0.25, 0.2)


WIRE_PROFILES = ("flat", "round", "gaussian")


@dataclass(frozen=True)
class RenderOptions:
    """How the cameras see the rig, beyond the mount and the poses (vary these to test the
    calibration on rigs it has not been tuned on).

    Attributes
    ----------
    supersample_visible, supersample_ir : int
        Sub-pixels per pixel side.
    wire_profile : {"flat", "round", "gaussian"}
        Across-wire intensity: ``flat`` a uniform band of the wire's width (area-sampled
        analytically), ``round`` a cylinder (chord length, sqrt(1 - (2d/w)^2)), ``gaussian`` a
        Gaussian of FWHM the wire's width (a heated wire's warm halo); the last two are point-sampled
        at the sub-pixel centres.
    noise_scale : float
        Multiplies the sensor noise of both cameras (1: the defaults).
    visible_gain : float
        Contrast of the visible image about its mean grey (1: as rendered).
    ir_agc_percentiles : tuple of float
        (low, high) percentiles the IR automatic gain stretches to grey 15 and 240.
    wire_extension_frac : float
        How far the wires run past the outer crossings, in wire spacings.
    """

    supersample_visible: int = 4
    supersample_ir: int = 6
    wire_profile: str = "flat"
    noise_scale: float = 1.0
    visible_gain: float = 1.0
    ir_agc_percentiles: tuple[float, float] = (1.0, 99.9)
    wire_extension_frac: float = 0.5

    def __post_init__(self):
        if self.wire_profile not in WIRE_PROFILES:
            raise InputError(f"wire_profile must be one of {', '.join(WIRE_PROFILES)}, got {self.wire_profile!r}")
        if self.supersample_visible < 1 or self.supersample_ir < 1:
            raise InputError(f"supersampling must be at least 1, got {self.supersample_visible}, {self.supersample_ir}")
        if not (self.noise_scale >= 0 and self.visible_gain > 0 and self.wire_extension_frac >= 0):
            raise InputError("noise_scale and wire_extension_frac must be >= 0 and visible_gain > 0, got "
                             f"{self.noise_scale}, {self.wire_extension_frac}, {self.visible_gain}")
        lo, hi = self.ir_agc_percentiles
        if not 0 <= lo < hi <= 100:
            raise InputError(f"ir_agc_percentiles must be 0 <= low < high <= 100, got {lo}, {hi}")

    def to_dict(self) -> dict:
        return {"supersample_visible": self.supersample_visible, "supersample_ir": self.supersample_ir,
                "wire_profile": self.wire_profile, "noise_scale": self.noise_scale,
                "visible_gain": self.visible_gain, "ir_agc_percentiles": list(self.ir_agc_percentiles),
                "wire_extension_frac": self.wire_extension_frac}


def _ray_map(camera: Camera, supersample: int) -> np.ndarray:
    """Normalised undistorted ray (x/z, y/z) of every sub-pixel centre.

    Returns
    -------
    ndarray, shape (H*S, W*S, 2), float32
        For sub-pixel (r, c), its centre is at image (x, y) =
        (-0.5 + (c + 0.5) / S, -0.5 + (r + 0.5) / S).
    """
    w, h = camera.image_size
    s = supersample
    xs = -0.5 + (np.arange(w * s) + 0.5) / s
    ys = -0.5 + (np.arange(h * s) + 0.5) / s
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-9)
    und = cv2.undistortPoints(pts, camera.K, camera.dist, criteria=crit)
    # float32 is ample here (1e-7 of a metre on the rig) and halves the memory traffic
    return und.reshape(h * s, w * s, 2).astype(np.float32)


def _band_coverage(d: np.ndarray, footprint: np.ndarray, width: float) -> np.ndarray:
    """Fraction of a 1-D footprint [d - f/2, d + f/2] inside the band [-width/2, width/2]."""
    half = np.float32(width / 2)
    lo = np.maximum(d - footprint / 2, -half)
    hi = np.minimum(d + footprint / 2, half)
    return np.clip(hi - lo, 0.0, None) / footprint


def _profile_value(d: np.ndarray, footprint: np.ndarray, width: float, profile: str) -> np.ndarray:
    """Wire intensity in [0, 1] of a sub-pixel at distance ``d`` from the wire's centre line, seen by a
    perfect lens (no blur): ``flat`` area-sampled over the sub-pixel's footprint, the others point-sampled."""
    if profile == "flat":
        return _band_coverage(d, footprint, width)
    if profile == "round":
        return np.sqrt(np.clip(1.0 - (2.0 * d / np.float32(width)) ** 2, 0.0, None))
    sigma = np.float32(width / 2.3548)  # FWHM = width
    return np.exp(-0.5 * (d / sigma) ** 2)


#: Gauss-Chebyshev (second kind) nodes and weights for the integral of sqrt(1 - x^2) f(x) over [-1, 1]
_CHEBYSHEV_N = 12
_CHEBYSHEV_X = np.cos(np.arange(1, _CHEBYSHEV_N + 1) * np.pi / (_CHEBYSHEV_N + 1))
_CHEBYSHEV_W = np.pi / (_CHEBYSHEV_N + 1) * np.sin(np.arange(1, _CHEBYSHEV_N + 1) * np.pi / (_CHEBYSHEV_N + 1)) ** 2


def _blurred_profile(d: np.ndarray, sigma: np.ndarray, width: float, profile: str) -> np.ndarray:
    """Wire intensity at distance ``d`` from the centre line after the optics' Gaussian point spread.

    The wire is straight over the point spread's extent, so the 2-D Gaussian of the lens acts across the
    wire as a 1-D Gaussian of standard deviation ``sigma`` (both in rig-plane metres): the value is the
    profile convolved with it, in closed form for ``flat`` (a difference of error functions) and
    ``gaussian`` (a wider Gaussian), by 12-node Gauss-Chebyshev quadrature over the chord for ``round``
    (no closed form; exact to 1e-4 for the blurs rendered here, a sigma of at least a tenth of the width).
    scipy's erf is used for the error function (numpy has none).

    Parameters
    ----------
    d, sigma : ndarray, same shape, float32
        Distance from the centre line and the point spread across the wire, metres.
    width : float
        Wire width, metres (the band, the cylinder's diameter, or the Gaussian's FWHM).
    profile : {"flat", "round", "gaussian"}

    Returns
    -------
    ndarray, same shape, float32, in [0, 1]
    """
    half = np.float32(width / 2)
    if profile == "flat":
        k = 1.0 / (np.float32(np.sqrt(2.0)) * sigma)
        return (0.5 * (erf((d + half) * k) - erf((d - half) * k))).astype(np.float32)
    if profile == "gaussian":
        var = np.float32(width / 2.3548) ** 2 + sigma ** 2
        return np.sqrt(np.float32(width / 2.3548) ** 2 / var) * np.exp(-0.5 * d * d / var)
    out = np.zeros_like(d)
    norm = 1.0 / (np.float32(np.sqrt(2.0 * np.pi)) * sigma)
    inv2var = 0.5 / (sigma * sigma)
    for x, w in zip(_CHEBYSHEV_X, _CHEBYSHEV_W):
        r = d - np.float32(x) * half
        out += np.float32(w) * np.exp(-r * r * inv2var)
    return out * (half * norm)


def _blurred_span(c: np.ndarray, sigma: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Share of a Gaussian of standard deviation ``sigma`` around ``c`` inside [lo, hi] (a wire's ends, blurred)."""
    k = 1.0 / (np.float32(np.sqrt(2.0)) * sigma)
    return (0.5 * (erf((np.float32(hi) - c) * k) - erf((np.float32(lo) - c) * k))).astype(np.float32)


def wire_coverage(rays: np.ndarray, R_rig: np.ndarray, t_rig: np.ndarray, rig: RigGeometry,
                  *, supersample: int, wire_width_m: float, profile: str = "flat",
                  psf_sigma_px: float = 0.0) -> np.ndarray:
    """Area fraction of every image pixel covered by the wires, seen through the optics' blur.

    Parameters
    ----------
    rays : ndarray, shape (H*S, W*S, 2)
        Output of the camera's ray map (normalised undistorted coordinates).
    R_rig, t_rig : ndarray, shapes (3, 3) and (3,)
        Pose of the rig in this camera's frame: X_cam = R_rig @ X_rig + t_rig.
    rig : RigGeometry
    supersample : int
        S, the sub-pixels per pixel side used by ``rays``.
    wire_width_m : float
        Width of each wire, metres.
    profile : {"flat", "round", "gaussian"}
        Across-wire intensity (see :class:`RenderOptions`).
    psf_sigma_px : float
        Standard deviation of the optics' Gaussian point spread, image pixels. The lens blurs the
        wires before the pixels integrate them: each sub-pixel centre takes the blurred wire's value
        there (the profile convolved with the point spread mapped onto the rig plane across the wire,
        in closed form), and each pixel averages its S x S sub-pixels. Nothing of a wire's place is
        rounded to the pixel or sub-pixel grid before the blur. 0: a perfect lens, each sub-pixel
        takes the ``flat`` band's share of its footprint (the others: their value at its centre).

    Returns
    -------
    ndarray, shape (H, W), float32
        Coverage in [0, 1], (row, col) indexing.
    """
    R_rig = np.asarray(R_rig, dtype=np.float32)
    t_rig = np.asarray(t_rig, dtype=np.float32)
    S = supersample
    H, W = rays.shape[:2]
    # Written by hand in bands of rows (not one numpy pass over the whole image per step): the twenty-odd
    # element-wise steps below then work on arrays that stay in the CPU's cache (a band of 16 pixel rows is
    # at most a few MB) rather than streaming 20-40 MB arrays from memory for each. Every sub-pixel's value
    # is computed by the same operations as over the whole image (the row gradient's neighbours come from
    # a one-row halo), so the coverage is bit for bit the same whatever the band height.
    band = S * _BAND_PIXEL_ROWS
    cov = np.empty((H // S, W // S), dtype=np.float32)
    for r0 in range(0, H, band):
        r1 = min(H, r0 + band)
        h0, h1 = max(0, r0 - 1), min(H, r1 + 1)
        part = _coverage_rows(rays[h0:h1], R_rig, t_rig, rig, wire_width_m=wire_width_m, profile=profile,
                              psf_sigma_px=psf_sigma_px, supersample=S)[r0 - h0:r0 - h0 + (r1 - r0)]
        cov[r0 // S:r1 // S] = part.reshape((r1 - r0) // S, S, W // S, S).mean(axis=(1, 3))
    return cov


#: Pixel rows of one band of :func:`wire_coverage`.
_BAND_PIXEL_ROWS = 16


def _coverage_rows(rays: np.ndarray, R_rig: np.ndarray, t_rig: np.ndarray, rig: RigGeometry, *,
                   wire_width_m: float, profile: str, psf_sigma_px: float, supersample: int) -> np.ndarray:
    """Wire coverage of every sub-pixel of ``rays`` (rows of the ray map, shape (h, W*S, 2)), float32 (h, W*S).

    The first and last rows take their row gradient one-sided (as at an image's edge): the caller passes a
    row more on each side than it keeps, except at the image's own edges.
    """
    n = R_rig[:, 2]
    dx, dy = rays[..., 0], rays[..., 1]
    denom = n[0] * dx + n[1] * dy + n[2]
    lam = float(n @ t_rig) / denom  # depth along each ray to the plane
    px = lam * dx - t_rig[0]
    py = lam * dy - t_rig[1]
    pz = lam - t_rig[2]
    # rig-frame coordinates: R^T (X - t)
    u = R_rig[0, 0] * px + R_rig[1, 0] * py + R_rig[2, 0] * pz
    v = R_rig[0, 1] * px + R_rig[1, 1] * py + R_rig[2, 1] * pz
    del px, py, pz, lam
    # how u and v change from one sub-pixel to the next (the local affine map of the image onto the rig)
    du_r, du_c = np.gradient(u)
    dv_r, dv_c = np.gradient(v)
    s = np.float32(rig.spacing_m)
    e = np.float32(rig.wire_extension_m)
    ju = np.clip(np.round(u / s), 0, rig.cols - 1)
    iv = np.clip(np.round(v / s), 0, rig.rows - 1)
    v_lo, v_hi = -e, (rig.rows - 1) * s + e
    u_lo, u_hi = -e, (rig.cols - 1) * s + e
    S = supersample
    if psf_sigma_px > 0:
        # a Gaussian of sigma px in the image is, through the affine map, a Gaussian of sigma * |grad u| on u
        k = np.float32(psf_sigma_px * S)
        sig_u = k * np.sqrt(du_r * du_r + du_c * du_c) + np.float32(1e-9)
        sig_v = k * np.sqrt(dv_r * dv_r + dv_c * dv_c) + np.float32(1e-9)
        del du_r, du_c, dv_r, dv_c
        reach = np.float32(wire_width_m / 2)
        cov_vertical, cov_horizontal = np.zeros_like(u), np.zeros_like(u)
        for cov_f, d, along, sig_d, sig_a, lo, hi in ((cov_vertical, u - ju * s, v, sig_u, sig_v, v_lo, v_hi),
                                                        (cov_horizontal, v - iv * s, u, sig_v, sig_u, u_lo, u_hi)):
            # only the sub-pixels within 7 point spreads of a wire get anything (exp(-24.5) beyond)
            near = np.flatnonzero((np.abs(d) <= reach + 7 * sig_d) & (along >= lo - 7 * sig_a)
                                  & (along <= hi + 7 * sig_a))
            dn, an, sdn, san = (a.ravel()[near] for a in (d, along, sig_d, sig_a))
            cov_f.ravel()[near] = (_blurred_profile(dn, sdn, wire_width_m, profile)
                                   * _blurred_span(an, san, lo, hi))
    else:
        # footprint of one sub-pixel projected on each rig axis (its extent across a wire)
        fu = np.abs(du_r) + np.abs(du_c) + np.float32(1e-9)
        fv = np.abs(dv_r) + np.abs(dv_c) + np.float32(1e-9)
        del du_r, du_c, dv_r, dv_c
        cov_vertical = _profile_value(u - ju * s, fu, wire_width_m, profile) * ((v >= v_lo) & (v <= v_hi))
        cov_horizontal = _profile_value(v - iv * s, fv, wire_width_m, profile) * ((u >= u_lo) & (u <= u_hi))
    # the wires in front of each other: where they cross the blurred bands multiply (for wires crossing at
    # right angles in the image the product of the two blurred bands is the blurred crossing exactly)
    return cov_vertical + cov_horizontal - cov_vertical * cov_horizontal


def _smooth_noise(rng: np.random.Generator, size: tuple[int, int], scale_px: float) -> np.ndarray:
    """Zero-mean, unit-std smooth noise of shape (h, w) with features of about ``scale_px``."""
    w, h = size
    gw, gh = max(2, int(w / scale_px) + 2), max(2, int(h / scale_px) + 2)
    small = rng.standard_normal((gh, gw)).astype(np.float32)
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    big -= big.mean()
    return big / (big.std() + 1e-9)


def _visible_image(rng: np.random.Generator, cov: np.ndarray, *, dark_wires: bool, psf_sigma_px: float,
                   opts: RenderOptions = RenderOptions()) -> np.ndarray:
    """Visible BGR image from the wires' blurred coverage ``cov`` (H, W) (see ``wire_coverage``)."""
    h, w = cov.shape
    # a photographer puts the rig in front of a background that contrasts with the wires
    base = rng.uniform(100, 165) if dark_wires else rng.uniform(70, 125)
    texture = (18 * _smooth_noise(rng, (w, h), 40) + 8 * _smooth_noise(rng, (w, h), 8)
               + 4 * _smooth_noise(rng, (w, h), 2))
    gx, gy = np.meshgrid(np.linspace(-1, 1, w), np.linspace(-1, 1, h))
    light = 1.0 + rng.uniform(-0.2, 0.2) * gx + rng.uniform(-0.2, 0.2) * gy
    background = (base + texture) * light
    wire_level = rng.uniform(10, 40) if dark_wires else rng.uniform(220, 250)
    background = cv2.GaussianBlur(background.astype(np.float32), (0, 0), psf_sigma_px)
    optics = background * (1 - cov) + wire_level * cov
    tint = np.array([rng.uniform(0.9, 1.05), 1.0, rng.uniform(0.9, 1.1)], dtype=np.float32)  # B, G, R gains
    img = optics[..., None] * tint[None, None, :]
    if opts.visible_gain != 1.0:
        img = (img - img.mean()) * np.float32(opts.visible_gain) + img.mean()
    img += rng.normal(0, rng.uniform(1.0, 2.5) * opts.noise_scale, img.shape).astype(np.float32)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _ir_image(rng: np.random.Generator, cov: np.ndarray, *, psf_sigma_px: float,
              opts: RenderOptions = RenderOptions()) -> np.ndarray:
    """IR grey image from the wires' blurred coverage ``cov`` (h, w) (see ``wire_coverage``)."""
    h, w = cov.shape
    scene = 20.0 + 1.5 * _smooth_noise(rng, (w, h), 60) + 0.4 * _smooth_noise(rng, (w, h), 15)  # degrees C
    wire_temp = scene.mean() + rng.uniform(6, 12)
    scene = cv2.GaussianBlur(scene.astype(np.float32), (0, 0), psf_sigma_px)
    optics = scene * (1 - cov) + wire_temp * cov
    columns = rng.normal(0, 0.08, (1, w)).astype(np.float32)  # fixed-pattern column offsets
    noisy = optics + opts.noise_scale * (columns + rng.normal(0, rng.uniform(0.12, 0.22), (h, w)).astype(np.float32))
    lo, hi = np.percentile(noisy, list(opts.ir_agc_percentiles))  # automatic gain control
    img = (noisy - lo) / max(hi - lo, 1e-6) * 225 + 15
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def _in_view(camera: Camera, pts_cam: np.ndarray, margin_frac: float) -> bool:
    if np.any(pts_cam[:, 2] <= 0.1):
        return False
    xy = camera.project(pts_cam)
    w, h = camera.image_size
    mx, my = margin_frac * w, margin_frac * h
    return bool(np.all((xy[:, 0] >= mx) & (xy[:, 0] <= w - 1 - mx) & (xy[:, 1] >= my) & (xy[:, 1] <= h - 1 - my)))


def sample_pose(rng: np.random.Generator, mount: Mount, rig: RigGeometry, poses: PoseRange) -> dict:
    """Draw a rig pose that keeps the whole rig inside both images.

    Returns
    -------
    dict
        ``R`` (3, 3) and ``t_m`` (3,) with X_vis = R @ X_rig + t, ``distance_m``, ``tilt_deg``.
    """
    centre = np.array([(rig.cols - 1) * rig.spacing_m / 2, (rig.rows - 1) * rig.spacing_m / 2, 0.0])
    outline = rig.outline()
    # sample the edges of the outline densely: a distorted straight edge bulges between corners
    edge = np.concatenate([np.linspace(outline[k], outline[(k + 1) % 4], 12) for k in range(4)])

    def fits(t, R):
        pts_vis = edge @ R.T + t
        return _in_view(mount.visible, pts_vis, poses.margin_frac) and \
            _in_view(mount.ir, mount.visible_to_ir_points(pts_vis), poses.margin_frac)

    corner = bool(rng.random() < poses.corner_frac) if poses.corner_frac > 0 else False
    sx, sy = (rng.choice([-1.0, 1.0]), rng.choice([-1.0, 1.0])) if corner else (0.0, 0.0)
    for _ in range(200):
        dist = rng.uniform(*poses.distance_m)  # draw the distance first, then a pose that fits at it
        for _ in range(30):
            tilt = [rng.uniform(-a, a) for a in poses.tilt_deg]
            R = rotation_from_euler_deg(*tilt)
            ox, oy = poses.offset_frac
            offset = np.array([rng.uniform(-ox, ox) * dist, rng.uniform(-oy, oy) * dist, 0.0])
            t = np.array([0.0, 0.0, dist]) + offset - R @ centre
            if not fits(t, R):
                continue
            if corner:
                # push the rig towards the corner as far as it fits (bisection on the step):
                # diagonally, then along x and along y until it meets both edges of the corner
                for step in (np.array([sx, 0.75 * sy, 0.0]), np.array([sx, 0.0, 0.0]), np.array([0.0, sy, 0.0])):
                    step = step * dist
                    lo, hi = 0.0, 1.0
                    for _ in range(14):
                        mid = (lo + hi) / 2
                        lo, hi = (mid, hi) if fits(t + mid * step, R) else (lo, mid)
                    t = t + lo * rng.uniform(0.95, 1.0) * step
            return {"R": R, "t_m": t, "distance_m": float(np.linalg.norm(R @ centre + t)), "tilt_deg": tilt}
    raise InputError(f"rig of {rig.rows} x {rig.cols} wires at {rig.spacing_m} m spacing does not fit in both "
                     f"images at {poses.distance_m[0]}-{poses.distance_m[1]} m; use a smaller --spacing-m or "
                     f"fewer --rows/--cols")


def render_pair(rng: np.random.Generator, mount: Mount, rig: RigGeometry, pose: dict, *,
                rays_visible: np.ndarray, rays_ir: np.ndarray, supersample_visible: int,
                supersample_ir: int, dark_wires: bool,
                opts: RenderOptions = RenderOptions()) -> tuple[np.ndarray, np.ndarray]:
    """Render one visible (H, W, 3) BGR and one IR (h, w) grey 8-bit image of the rig at ``pose``."""
    R, t = pose["R"], pose["t_m"]
    sigma_vis, sigma_ir = rng.uniform(0.35, 0.6), rng.uniform(0.7, 1.0)  # the lenses' point spreads, pixels
    cov_vis = wire_coverage(rays_visible, R, t, rig, supersample=supersample_visible,
                            wire_width_m=rig.wire_width_visible_m, profile=opts.wire_profile,
                            psf_sigma_px=sigma_vis)
    R_ir = mount.R_ir_to_visible.T @ R
    t_ir = mount.R_ir_to_visible.T @ (t - mount.t_ir_to_visible_m)
    cov_ir = wire_coverage(rays_ir, R_ir, t_ir, rig, supersample=supersample_ir, wire_width_m=rig.wire_width_ir_m,
                           profile=opts.wire_profile, psf_sigma_px=sigma_ir)
    return (_visible_image(rng, cov_vis, dark_wires=dark_wires, psf_sigma_px=sigma_vis, opts=opts),
            _ir_image(rng, cov_ir, psf_sigma_px=sigma_ir, opts=opts))


def render_rig_set(out_dir, *, pairs: int = 20, seed: int = 0, mount: Mount = DEFAULT_MOUNT, rows: int = 7,
                   cols: int = 9, spacing_m: float = 0.1, poses: PoseRange = PoseRange(),
                   supersample_visible: int | None = None, supersample_ir: int | None = None,
                   render: RenderOptions = RenderOptions(), show_progress: bool = False) -> dict:
    """Render ``pairs`` rig image pairs and their ``truth.json`` into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Created if missing; existing pair files of the same names are replaced.
    pairs : int
        Number of image pairs, named ``pair00``, ``pair01``, ...
    seed : int
        Seed of every random choice (poses, textures, noise); the same seed gives the same files.
    mount : Mount
        The true cameras (default: the mount of every synthetic set).
    rows, cols : int
        Horizontal and vertical wires of the rig (at least 3 each).
    spacing_m : float
        Wire spacing, metres.
    poses : PoseRange
        Distances and tilts to draw from.
    supersample_visible, supersample_ir : int, optional
        Sub-pixels per pixel side; override those of ``render``.
    render : RenderOptions
        Supersampling, wire profile, noise, gain and wire length.
    show_progress : bool
        Draw a progress bar on stderr.

    Returns
    -------
    dict
        The content of ``truth.json`` (see the module docstring).
    """
    if pairs < 1:
        raise InputError(f"--pairs must be at least 1, got {pairs}")
    if rows < 3 or cols < 3:
        raise InputError(f"--rows and --cols must be at least 3, got {rows} x {cols}")
    if not spacing_m > 0:
        raise InputError(f"--spacing-m must be positive, got {spacing_m}")
    if supersample_visible is not None or supersample_ir is not None:
        render = replace(render, supersample_visible=supersample_visible or render.supersample_visible,
                         supersample_ir=supersample_ir or render.supersample_ir)
    supersample_visible, supersample_ir = render.supersample_visible, render.supersample_ir
    rig = RigGeometry(rows=rows, cols=cols, spacing_m=spacing_m,
                      wire_extension_m=render.wire_extension_frac * spacing_m,
                      wire_width_visible_m=0.03 * spacing_m, wire_width_ir_m=0.04 * spacing_m)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    rays_vis = _ray_map(mount.visible, supersample_visible)
    rays_ir = _ray_map(mount.ir, supersample_ir)
    obj = rig.object_points()
    records = []
    names = [f"pair{k:02d}" for k in range(pairs)]
    items = progress(names, desc="rendering rig pairs") if show_progress else names
    for name in items:
        pose = sample_pose(rng, mount, rig, poses)
        dark = bool(rng.random() < 0.5)
        vis, ir = render_pair(rng, mount, rig, pose, rays_visible=rays_vis, rays_ir=rays_ir,
                              supersample_visible=supersample_visible, supersample_ir=supersample_ir,
                              dark_wires=dark, opts=render)
        for path, img in ((out / f"{name}_visible.png", vis), (out / f"{name}_ir.png", ir)):
            if not cv2.imwrite(str(path), img):
                raise InputError(f"{path}: could not write the image; is the folder writable?")
        pts_vis_cam = obj @ pose["R"].T + pose["t_m"]
        records.append({
            "name": name,
            "rig_to_visible": {"R": pose["R"].tolist(), "t_m": pose["t_m"].tolist()},
            "distance_m": pose["distance_m"], "tilt_deg": [float(a) for a in pose["tilt_deg"]],
            "visible_polarity": "dark" if dark else "bright",
            "points_visible": mount.visible.project(pts_vis_cam).tolist(),
            "points_ir": mount.ir.project(mount.visible_to_ir_points(pts_vis_cam)).tolist(),
        })
    truth = {"format": TRUTH_FORMAT, "mount": mount.to_truth_dict(),
             "rig": {"rows": rows, "cols": cols, "spacing_m": spacing_m,
                     "wire_extension_m": rig.wire_extension_m,
                     "wire_width_visible_m": rig.wire_width_visible_m, "wire_width_ir_m": rig.wire_width_ir_m},
             "seed": seed, "supersample": {"visible": supersample_visible, "ir": supersample_ir},
             "render": render.to_dict(),
             "poses": {"distance_m": list(poses.distance_m), "tilt_deg": list(poses.tilt_deg),
                       "margin_frac": poses.margin_frac, "corner_frac": poses.corner_frac,
                       "offset_frac": list(poses.offset_frac)},
             "pairs": records}
    write_json_atomic(out / "truth.json", truth)
    return truth
