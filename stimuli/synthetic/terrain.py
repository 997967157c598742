"""Procedural winter ground for the synthetic flyovers: one scene model, two renderings.

The ground is the world plane z = 0. It is drawn once per video as two
textures over the same rectangle of ground:

- ``visible``: BGRA uint8 reflectance as the visible camera sees it (snow with
  low-frequency relief shading, conifers with long winter shadows, rocks,
  ski and snowmobile tracks, the targets);
- ``ir_code``: the apparent temperature as uint8 codes, ``T_c = code *
  IR_CODE_STEP_C + IR_CODE_MIN_C``, at half the resolution of ``visible``
  (the IR camera sees the ground at roughly twice the visible ground sample
  distance). Sun-warmed rocks and sunlit tree crowns are warm distractors.

Texture coordinates: the textures are stored with rows along world x.
Texture pixel (col, row) = (c, r) of ``visible`` has its centre at world
(x, y) = (x0 + r * res_m, y0 + c * res_m) metres. The IR texture pixel
(c', r') averages visible pixels 2c'..2c'+1, 2r'..2r'+1, so its centre is at
(x0 + (2r' + 0.5) res_m, y0 + (2c' + 0.5) res_m).
:meth:`GroundTextures.texture_from_world` gives the matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Temperature of IR code 0, degrees Celsius.
IR_CODE_MIN_C = -20.0
#: Degrees Celsius per IR code step.
IR_CODE_STEP_C = 0.25

SNOW_BGR = np.array([236.0, 233.0, 229.0])
SNOW_T_C = -5.0


@dataclass(frozen=True)
class TargetSpec:
    """One target laid on the ground (a person lying down, or a red circle).

    Attributes
    ----------
    target_id : str
    kind : str
        ``person`` or ``circle``.
    variant : str
        A key of :data:`VARIANTS`.
    centre_m : tuple of float
        World (x, y) of the target's centre, metres.
    heading_deg : float
        Direction of a person's body (head end), degrees from the world x axis.
    """

    target_id: str
    kind: str
    variant: str
    centre_m: tuple[float, float]
    heading_deg: float = 0.0

    @property
    def traits(self) -> "VariantTraits":
        return VARIANTS[self.variant]

    def outline_m(self) -> np.ndarray:
        """World outline of what is drawn, shape (N, 3), metres, z = 0.

        The polygon encloses every texture pixel the target changes (the
        body with its head and its blanket, or the disc), so its projection
        bounds the target in an image.
        """
        cx, cy = self.centre_m
        if self.kind == "circle":
            r = CIRCLE_RADIUS_M + 0.05
            a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            pts = np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1)
        else:
            half_l, half_w = PERSON_EXTENT_M
            th = np.deg2rad(self.heading_deg)
            u = np.array([np.cos(th), np.sin(th)])
            v = np.array([-np.sin(th), np.cos(th)])
            corners = [(sl, sw) for sl, sw in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
            pts = np.array([[cx, cy] + sl * half_l * u + sw * half_w * v for sl, sw in corners])
        return np.column_stack([pts, np.zeros(len(pts))])


@dataclass(frozen=True)
class VariantTraits:
    """What a target variant looks like to each camera.

    Attributes
    ----------
    kind : str
    detectable_in : str
        ``visible``, ``ir`` or ``both`` (the stimulus-set column).
    hot : bool
        True when it shows above the study's threshold (150) in the IR video.
    temperature_c : float
        Apparent temperature of its warm part, degrees Celsius.
    """

    kind: str
    detectable_in: str
    hot: bool
    temperature_c: float


#: The thesis' target kinds (3.4).
VARIANTS: dict[str, VariantTraits] = {
    # a person under a white blanket: masked in the visible video, hot in the IR
    "white_blanket": VariantTraits("person", "ir", True, 31.0),
    # dark shirt and pants warmed by the sun: visible and hot
    "dark_warm": VariantTraits("person", "both", True, 31.0),
    # dark shirt and pants cooled off: visible, not hot
    "dark_cold": VariantTraits("person", "visible", False, -4.5),
    # red circles are always visible in colour; some are warmed by the sun
    "red_warm": VariantTraits("circle", "both", True, 29.0),
    "red_cold": VariantTraits("circle", "visible", False, -4.5),
}

#: Half length and half width of a person target's drawn extent (body + blanket), metres.
PERSON_EXTENT_M = (1.15, 0.65)
#: Radius of a red circle, metres.
CIRCLE_RADIUS_M = 0.6


@dataclass(frozen=True)
class GroundTextures:
    """The two textures of one video's ground (see the module docstring for coordinates).

    Attributes
    ----------
    visible : ndarray, shape (n_x, n_y, 4), uint8
        BGRA (alpha 255, unused; 4 channels render faster); rows along world
        x, columns along world y.
    ir_code : ndarray, shape (n_x // 2, n_y // 2), uint8
        Temperature codes, the same layout.
    origin_m : tuple of float
        World (x, y) of the centre of visible texture pixel (0, 0).
    res_m : float
        Metres per visible texture pixel.
    """

    visible: np.ndarray
    ir_code: np.ndarray
    origin_m: tuple[float, float]
    res_m: float

    def texture_from_world(self, *, ir: bool) -> np.ndarray:
        """3x3 matrix mapping world (x, y, 1) to texture (col, row, 1)."""
        x0, y0 = self.origin_m
        r = self.res_m
        # world (x, y) of texture (col, row): x from the row, y from the column (stored transposed)
        if ir:
            A = np.array([[0, 2 * r, x0 + 0.5 * r], [2 * r, 0, y0 + 0.5 * r], [0, 0, 1.0]])
        else:
            A = np.array([[0, r, x0], [r, 0, y0], [0, 0, 1.0]])
        return np.linalg.inv(A)


def temperature_to_code(t_c: np.ndarray) -> np.ndarray:
    """Degrees Celsius to uint8 IR codes (saturating)."""
    return np.clip(np.rint((np.asarray(t_c) - IR_CODE_MIN_C) / IR_CODE_STEP_C), 0, 255).astype(np.uint8)


def _fractal_noise(shape: tuple[int, int], *, res_m: float, scales_m: tuple[float, ...],
                   rng: np.random.Generator) -> np.ndarray:
    """Sum of smooth random fields (value noise) at the given scales, float32 (rows, cols), about 0 +- 1.

    Each octave is a small random grid enlarged with bicubic interpolation
    (cv2.resize), which is far faster than per-pixel Perlin noise and looks
    the same from 60-100 m.
    """
    rows, cols = shape
    out = np.zeros(shape, np.float32)
    weight = 1.0
    total = 0.0
    for s in scales_m:
        gr = max(2, int(np.ceil(rows * res_m / s)) + 2)
        gc = max(2, int(np.ceil(cols * res_m / s)) + 2)
        grid = rng.standard_normal((gr, gc)).astype(np.float32)
        out += weight * cv2.resize(grid, (cols, rows), interpolation=cv2.INTER_CUBIC)
        total += weight
        weight *= 0.55
    return out / total


def _far_from(points: np.ndarray, keep_out: np.ndarray, radius_m: float) -> np.ndarray:
    """Boolean mask of ``points`` (N, 2) farther than ``radius_m`` from every ``keep_out`` (M, 2)."""
    if len(keep_out) == 0 or len(points) == 0:
        return np.ones(len(points), bool)
    d2 = ((points[:, None, :] - keep_out[None, :, :]) ** 2).sum(-1)
    return d2.min(axis=1) > radius_m ** 2


def make_ground(*, x_range_m: tuple[float, float], y_range_m: tuple[float, float],
                targets: tuple[TargetSpec, ...], rng: np.random.Generator, res_m: float = 0.1,
                sun_azimuth_deg: float = 200.0, tree_density_per_ha: float = 40.0,
                rock_density_per_ha: float = 12.0, keep_out_m: float = 7.0,
                include_targets: bool = True, optical_blur_m: float = 0.0) -> GroundTextures:
    """Draw one video's ground: snow, relief, trees, rocks, shadows, tracks and the targets.

    Parameters
    ----------
    x_range_m, y_range_m : tuple of float
        The rectangle of ground to cover, world metres.
    targets : tuple of TargetSpec
        Drawn last; no tree or rock is placed within ``keep_out_m`` of one, so
        a cold target is never next to a warm distractor.
    rng : numpy Generator
        The only source of randomness (the same generator state gives the
        same ground).
    res_m : float
        Metres per visible texture pixel.
    sun_azimuth_deg : float
        Direction the sun shines from, degrees from the world x axis; shadows
        fall the other way.
    include_targets : bool
        False draws the same ground without the targets (tests use it to see
        exactly which pixels a target changes).
    optical_blur_m : float
        The visible camera's optical blur as a Gaussian sigma on the ground,
        metres. It is applied here, once, to the finished visible texture
        (with a 0.6-pixel anti-aliasing blur) rather than to every frame:
        for a camera looking straight down from a nearly constant height the
        two are the same, and this saves a blur per frame.

    Returns
    -------
    GroundTextures
    """
    x0, x1 = x_range_m
    y0, y1 = y_range_m
    cols = int(np.ceil((x1 - x0) / res_m)) // 2 * 2 + 2
    rows = int(np.ceil((y1 - y0) / res_m)) // 2 * 2 + 2
    area_ha = (x1 - x0) * (y1 - y0) / 1e4
    sun = np.deg2rad(sun_azimuth_deg)
    shadow_dir = -np.array([np.cos(sun), np.sin(sun)])  # shadows fall away from the sun

    def px(xy: np.ndarray) -> np.ndarray:
        return (np.asarray(xy) - [x0, y0]) / res_m

    # Relief: a height field at 1 m, shaded by the low winter sun.
    relief_rows, relief_cols = max(4, rows // 10), max(4, cols // 10)
    height = _fractal_noise((relief_rows, relief_cols), res_m=res_m * 10, scales_m=(60.0, 20.0, 8.0), rng=rng)
    gy, gx = np.gradient(height * 3.0)
    shade = 1.0 + 0.35 * (gx * np.cos(sun) + gy * np.sin(sun))
    shade = cv2.resize(shade.astype(np.float32), (cols, rows), interpolation=cv2.INTER_LINEAR)
    grain = _fractal_noise((rows, cols), res_m=res_m, scales_m=(3.0, 0.8, 0.3), rng=rng)
    lum = np.clip(shade + 0.025 * grain, 0.7, 1.08)
    vis = np.empty((rows, cols, 3), np.float32)
    for ch in range(3):
        vis[..., ch] = SNOW_BGR[ch] * lum
    # colder in hollows that face away from the sun
    temp = (SNOW_T_C + 3.0 * (shade - 1.0) + 0.3 * grain).astype(np.float32)
    del shade, grain

    keep = np.array([t.centre_m for t in targets], float).reshape(-1, 2)

    # Tracks: skis (two thin lines) and snowmobiles (two wider ruts), smooth curves.
    for _ in range(int(rng.integers(2, 5))):
        n = 30
        t = np.linspace(0, 1, n)
        ya = rng.uniform(y0, y1)
        yb = rng.uniform(y0, y1)
        wob = rng.uniform(3, 12) * np.sin(2 * np.pi * (rng.uniform(0.5, 2) * t + rng.uniform()))
        xs = x0 + t * (x1 - x0)
        ys = ya + (yb - ya) * t + wob
        snowmobile = rng.uniform() < 0.5
        gauge = 1.0 if snowmobile else 0.25
        width_px = max(1, int(round((0.35 if snowmobile else 0.12) / res_m)))
        normal = np.stack([-np.gradient(ys), np.gradient(xs)], 1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        for side in (-0.5, 0.5):
            line = np.stack([xs, ys], 1) + side * gauge * normal
            pts = np.rint(px(line) * 8).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(vis, [pts], False, (205, 198, 192), width_px, cv2.LINE_AA, shift=3)
            cv2.polylines(temp, [pts], False, SNOW_T_C - 0.8, width_px, cv2.LINE_AA, shift=3)

    # Trees in clusters: shadows first (on the snow), crowns over them.
    n_trees = int(tree_density_per_ha * area_ha)
    n_clusters = max(1, n_trees // 12)
    centres = np.column_stack([rng.uniform(x0, x1, n_clusters), rng.uniform(y0, y1, n_clusters)])
    trees = centres[rng.integers(0, n_clusters, n_trees)] + rng.normal(0, 9.0, (n_trees, 2))
    trees = trees[_far_from(trees, keep, keep_out_m)]
    radii = rng.uniform(1.0, 2.6, len(trees))
    shadow_mask = np.zeros((rows, cols), np.float32)
    for (tx, ty), r in zip(trees, radii):
        c = px(np.array([tx, ty]) + shadow_dir * 2.2 * r)
        cv2.ellipse(shadow_mask, (int(c[0] * 8), int(c[1] * 8)), (int(2.6 * r / res_m * 8), int(0.9 * r / res_m * 8)),
                    float(np.degrees(np.arctan2(shadow_dir[1], shadow_dir[0]))), 0, 360, 1.0, -1, cv2.LINE_AA, shift=3)
    # rocks: polygons with a shadow on the far side
    n_rocks = int(rock_density_per_ha * area_ha)
    rocks = np.column_stack([rng.uniform(x0, x1, n_rocks), rng.uniform(y0, y1, n_rocks)])
    rocks = rocks[_far_from(rocks, keep, keep_out_m)]
    rock_polys = []
    for rx, ry in rocks:
        k = int(rng.integers(5, 9))
        ang = np.linspace(0, 2 * np.pi, k, endpoint=False) + rng.uniform(-0.25, 0.25, k)
        rad = rng.uniform(0.6, 1.8) * rng.uniform(0.75, 1.0, k)
        poly = np.column_stack([rx + rad * np.cos(ang), ry + rad * np.sin(ang)])
        rock_polys.append(poly)
        sh = np.rint(px(poly + shadow_dir * rad.mean() * 1.2) * 8).astype(np.int32)
        cv2.fillPoly(shadow_mask, [sh], 1.0, cv2.LINE_AA, shift=3)
    shadow_mask = cv2.GaussianBlur(shadow_mask, (0, 0), 0.25 / res_m)
    shadow_tint = np.array([0.80, 0.72, 0.66], np.float32)  # blue-grey shadows on snow
    for ch in range(3):
        vis[..., ch] *= 1.0 - (1.0 - shadow_tint[ch]) * shadow_mask
    temp -= 3.0 * shadow_mask
    del shadow_mask

    for poly in rock_polys:
        p = np.rint(px(poly) * 8).astype(np.int32)
        g = rng.uniform(70, 120)
        colour = (g * 0.95, g, g * 1.05)
        cv2.fillPoly(vis, [p], colour, cv2.LINE_AA, shift=3)
        # about half the rocks are sun-warmed well above the snow: IR distractors
        warm = rng.uniform() < 0.5
        t_rock = rng.uniform(16.0, 24.0) if warm else rng.uniform(-2.0, 6.0)
        cv2.fillPoly(temp, [p], t_rock, cv2.LINE_AA, shift=3)
        # a snow cap on some
        if rng.uniform() < 0.4:
            cap = poly.mean(0) + 0.5 * (poly - poly.mean(0)) - shadow_dir * 0.15
            cv2.fillPoly(vis, [np.rint(px(cap) * 8).astype(np.int32)], tuple(SNOW_BGR * 0.95), cv2.LINE_AA, shift=3)

    crown_dark = np.array([38.0, 62.0, 34.0])
    for (tx, ty), r in zip(trees, radii):
        c = px(np.array([tx, ty]))
        centre = (int(c[0] * 8), int(c[1] * 8))
        rad = int(r / res_m * 8)
        jitter = rng.uniform(0.8, 1.25)
        cv2.circle(vis, centre, rad, tuple(crown_dark * jitter), -1, cv2.LINE_AA, shift=3)
        lit = px(np.array([tx, ty]) - shadow_dir * 0.35 * r)
        cv2.circle(vis, (int(lit[0] * 8), int(lit[1] * 8)), int(rad * 0.55), tuple(crown_dark * jitter * 1.5), -1,
                   cv2.LINE_AA, shift=3)
        sunlit = rng.uniform() < 0.12
        t_tree = rng.uniform(10.0, 16.0) if sunlit else rng.uniform(-2.0, 3.0)
        cv2.circle(temp, centre, rad, t_tree, -1, cv2.LINE_AA, shift=3)
    if include_targets:
        for target in targets:
            _draw_target(vis, temp, target, px=px, res_m=res_m, shadow_dir=shadow_dir)
    vis = cv2.GaussianBlur(vis, (0, 0), float(np.hypot(0.6, optical_blur_m / res_m)))
    vis_u8 = np.clip(vis, 0, 255).astype(np.uint8)
    temp_half = cv2.resize(temp, (cols // 2, rows // 2), interpolation=cv2.INTER_AREA)
    # Stored transposed (rows along world x): the cameras' image rows run across the flight line, so
    # rendering then reads the texture along its rows (several times faster than across them).
    # BGRA: OpenCV remaps 4-channel images about twice as fast as 3-channel ones
    vis_u8 = cv2.cvtColor(vis_u8, cv2.COLOR_BGR2BGRA)
    return GroundTextures(visible=np.ascontiguousarray(vis_u8.transpose(1, 0, 2)),
                          ir_code=np.ascontiguousarray(temperature_to_code(temp_half).T),
                          origin_m=(x0, y0), res_m=res_m)


def _draw_target(vis: np.ndarray, temp: np.ndarray, target: TargetSpec, *, px, res_m: float,
                 shadow_dir: np.ndarray) -> None:
    """Draw one target into the visible (BGR float) and temperature (degrees C) textures."""
    traits = target.traits
    c = np.array(target.centre_m, float)

    def ipts(poly_m: np.ndarray) -> np.ndarray:
        return np.rint(px(poly_m) * 8).astype(np.int32)

    if target.kind == "circle":
        centre = tuple(int(v) for v in np.rint(px(c) * 8))
        rad = int(CIRCLE_RADIUS_M / res_m * 8)
        cv2.circle(vis, centre, rad, (38.0, 35.0, 196.0), -1, cv2.LINE_AA, shift=3)
        cv2.circle(temp, centre, rad, traits.temperature_c, -1, cv2.LINE_AA, shift=3)
        return

    th = np.deg2rad(target.heading_deg)
    u = np.array([np.cos(th), np.sin(th)])
    v = np.array([-np.sin(th), np.cos(th)])

    def rect(a0: float, a1: float, half_w: float) -> np.ndarray:
        return np.array([c + a0 * u - half_w * v, c + a1 * u - half_w * v, c + a1 * u + half_w * v,
                         c + a0 * u + half_w * v])

    head = c + 0.78 * u
    if target.variant == "white_blanket":
        # a blanket over a body: near-snow white, a faint shadow on the far side
        blanket = np.array([c + a * u + b * v for a, b in
                            ((0.95, 0.0), (0.8, 0.4), (-0.8, 0.42), (-0.95, 0.0), (-0.8, -0.42), (0.8, -0.4))])
        cv2.fillPoly(vis, [ipts(blanket + shadow_dir * 0.18)], (196.0, 188.0, 182.0), cv2.LINE_AA, shift=3)
        cv2.fillPoly(vis, [ipts(blanket)], (228.0, 229.0, 231.0), cv2.LINE_AA, shift=3)
        # the body warms the blanket, most over the torso
        cv2.fillPoly(temp, [ipts(blanket)], traits.temperature_c - 8.0, cv2.LINE_AA, shift=3)
        cv2.fillPoly(temp, [ipts(rect(-0.6, 0.75, 0.3))], traits.temperature_c, cv2.LINE_AA, shift=3)
        return
    # dark shirt and pants, a head
    shirt, pants = (62.0, 40.0, 30.0), (34.0, 32.0, 36.0)
    cv2.fillPoly(vis, [ipts(rect(0.0, 0.62, 0.24))], shirt, cv2.LINE_AA, shift=3)
    cv2.fillPoly(vis, [ipts(rect(-0.92, 0.0, 0.18))], pants, cv2.LINE_AA, shift=3)
    hc = tuple(int(x) for x in np.rint(px(head) * 8))
    cv2.circle(vis, hc, int(0.12 / res_m * 8), (120.0, 150.0, 190.0), -1, cv2.LINE_AA, shift=3)
    cv2.fillPoly(temp, [ipts(rect(-0.92, 0.62, 0.24))], traits.temperature_c, cv2.LINE_AA, shift=3)
    cv2.circle(temp, hc, int(0.12 / res_m * 8), traits.temperature_c if traits.hot else 2.0, -1,
               cv2.LINE_AA, shift=3)
