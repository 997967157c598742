"""The synthetic rig renderer: truth.json, geometry of the rendered wires, area sampling."""

import json

import cv2
import numpy as np
import pytest

from stimuli.synthetic.mount import DEFAULT_MOUNT, Camera
from stimuli.synthetic.rig import RigGeometry, _ray_map, render_rig_set, wire_coverage


@pytest.fixture(scope="module")
def small_set(rig_set):
    return rig_set(pairs=8, seed=21)


def test_truth_json_has_the_format_mount_and_every_crossing(small_set):
    folder, truth = small_set
    on_disk = json.loads((folder / "truth.json").read_text())
    assert on_disk["format"] == "wisar-rig-truth/1"
    assert on_disk["mount"] == json.loads(json.dumps(DEFAULT_MOUNT.to_truth_dict()))
    assert on_disk["rig"]["rows"] == 7 and on_disk["rig"]["cols"] == 9
    assert len(on_disk["pairs"]) == 8
    for p in on_disk["pairs"]:
        assert (folder / f"{p['name']}_visible.png").is_file() and (folder / f"{p['name']}_ir.png").is_file()
        assert np.array(p["points_visible"]).shape == (63, 2) and np.array(p["points_ir"]).shape == (63, 2)
        assert 1.0 <= p["distance_m"] <= 3.0


def test_truth_points_are_the_true_projection_of_the_rig_pose(small_set):
    _, truth = small_set
    obj = RigGeometry().object_points()
    for p in truth["pairs"]:
        R, t = np.array(p["rig_to_visible"]["R"]), np.array(p["rig_to_visible"]["t_m"])
        X = obj @ R.T + t
        rv, _ = cv2.Rodrigues(R)
        ref, _ = cv2.projectPoints(obj, rv, t, DEFAULT_MOUNT.visible.K, DEFAULT_MOUNT.visible.dist)
        np.testing.assert_allclose(p["points_visible"], ref.reshape(-1, 2), atol=1e-9)
        ir = DEFAULT_MOUNT.ir.project(DEFAULT_MOUNT.visible_to_ir_points(X))
        np.testing.assert_allclose(p["points_ir"], ir, atol=1e-9)
        for cam, key in ((DEFAULT_MOUNT.visible, "points_visible"), (DEFAULT_MOUNT.ir, "points_ir")):
            xy = np.array(p[key])
            w, h = cam.image_size
            assert xy[:, 0].min() > 0 and xy[:, 0].max() < w - 1 and xy[:, 1].min() > 0 and xy[:, 1].max() < h - 1


def test_rendered_ir_wires_are_brightest_at_the_true_crossings(small_set):
    folder, truth = small_set
    for p in truth["pairs"][:4]:
        ir = cv2.GaussianBlur(cv2.imread(str(folder / f"{p['name']}_ir.png"), cv2.IMREAD_GRAYSCALE).astype(float),
                              (0, 0), 1.0)
        for x, y in np.array(p["points_ir"]):
            xi, yi = int(round(x)), int(round(y))
            win = ir[yi - 3:yi + 4, xi - 3:xi + 4]
            r, c = np.unravel_index(np.argmax(win), win.shape)
            assert abs(xi - 3 + c - x) <= 1.5 and abs(yi - 3 + r - y) <= 1.5


def test_visible_wire_polarity_is_as_recorded(small_set):
    folder, truth = small_set
    polarities = {p["visible_polarity"] for p in truth["pairs"]}
    assert polarities == {"dark", "bright"}  # both occur in 8 pairs of seed 21
    for p in truth["pairs"]:
        g = cv2.imread(str(folder / f"{p['name']}_visible.png"), cv2.IMREAD_GRAYSCALE).astype(float)
        pts = np.round(np.array(p["points_visible"])).astype(int)
        at_wire = g[pts[:, 1], pts[:, 0]].mean()
        # centres of the grid cells: the background between the wires
        cells = np.round((np.array(p["points_visible"]).reshape(7, 9, 2)[:-1, :-1]
                          + np.array(p["points_visible"]).reshape(7, 9, 2)[1:, 1:]) / 2).astype(int).reshape(-1, 2)
        background = g[cells[:, 1], cells[:, 0]].mean()
        assert (at_wire < background - 30) if p["visible_polarity"] == "dark" else (at_wire > background + 30)


def test_area_sampling_conserves_the_wire_area():
    # a lens without distortion and a rig facing it: the wires cover exactly their area in pixels
    cam = Camera(image_size=(320, 240), K=np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]]),
                 dist=np.zeros(5))
    rig = RigGeometry(rows=5, cols=6, spacing_m=0.1, wire_extension_m=0.05, wire_width_ir_m=0.004)
    z = 2.0
    t = np.array([-0.25, -0.2, z])
    cov = wire_coverage(_ray_map(cam, 4), np.eye(3), t, rig, supersample=4, wire_width_m=0.004)
    px_per_m = 300.0 / z
    w = 0.004
    length_v = (rig.rows - 1) * rig.spacing_m + 2 * rig.wire_extension_m
    length_h = (rig.cols - 1) * rig.spacing_m + 2 * rig.wire_extension_m
    area_m2 = rig.cols * length_v * w + rig.rows * length_h * w - rig.rows * rig.cols * w * w
    assert cov.sum() == pytest.approx(area_m2 * px_per_m ** 2, rel=0.01)
    assert cov.max() <= 1.0 and cov.min() >= 0.0


@pytest.mark.slow
def test_same_seed_gives_the_same_images(tmp_path):
    a = render_rig_set(tmp_path / "a", pairs=1, seed=5)
    b = render_rig_set(tmp_path / "b", pairs=1, seed=5)
    assert a["pairs"] == b["pairs"]
    for suffix in ("_visible.png", "_ir.png"):
        ia = cv2.imread(str(tmp_path / "a" / f"pair00{suffix}"), cv2.IMREAD_UNCHANGED)
        ib = cv2.imread(str(tmp_path / "b" / f"pair00{suffix}"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(ia, ib)


def _wire_centroids(render, profile: str, S: int, width_px: float, psf_px: float) -> np.ndarray:
    """Rendered minus true column of one vertical wire 0-0.95 px off a pixel centre (20 steps), by the
    centroid of the noise-free rendered profile along rows far from every other wire and wire end;
    the truth is the pinhole projection of the wire's centre line."""
    f, z = 300.0, 2.0
    cam = Camera(image_size=(96, 96), K=np.array([[f, 0, 47.5], [0, f, 47.5], [0, 0, 1]]), dist=np.zeros(5))
    rig = RigGeometry(rows=3, cols=3, spacing_m=0.1, wire_extension_m=0.05)
    rays = _ray_map(cam, S)
    err = []
    for k in range(20):
        x_true = 40.0 + k / 20
        t = np.array([(x_true - 47.5) * z / f - 0.1, (20.0 - 47.5) * z / f, z])  # wire j=1 at x_true
        cov = render(rays, t, rig, S, width_px * z / f, profile, psf_px)
        row = cov[28:33, 30:51].mean(axis=0)  # between horizontal wires i=0 (y=20) and i=1 (y=35)
        err.append(float((row * np.arange(30, 51)).sum() / row.sum() - x_true))
    return np.array(err)


def _lens_then_pixels(rays, t, rig, S, width_m, profile, psf_px):
    return wire_coverage(rays, np.eye(3), t, rig, supersample=S, wire_width_m=width_m, profile=profile,
                         psf_sigma_px=psf_px)


def _sub_pixels_then_blur(rays, t, rig, S, width_m, profile, psf_px):
    # the order before: each sub-pixel takes its share of the band (or the profile at its centre), the
    # sub-pixel image is blurred, then the pixels average it; a wire narrower than a sub-pixel or two is
    # rounded to the sub-pixel grid before the blur
    sub = wire_coverage(rays, np.eye(3), t, rig, supersample=1, wire_width_m=width_m, profile=profile)
    sub = cv2.GaussianBlur(sub, (0, 0), psf_px * S, borderType=cv2.BORDER_REPLICATE)
    H, W = sub.shape
    return sub.reshape(H // S, S, W // S, S).mean(axis=(1, 3))


@pytest.mark.parametrize("profile", ["flat", "round", "gaussian"])
def test_a_thin_wire_keeps_its_sub_pixel_position_through_the_render(profile):
    # a wire half a pixel wide, 3 sub-pixels per pixel (the widest preset's IR), the IR lens' 0.7 px blur
    held = _wire_centroids(_lens_then_pixels, profile, 3, 0.5, 0.7)
    # measured 0.0008, 0.0008 and 0.0011 px at worst: the centroid follows the wire to a thousandth
    assert np.abs(held).max() < 0.002, held
    if profile != "gaussian":  # a Gaussian wire is smooth already; point-sampling it loses nothing
        # rounded to the sub-pixel grid first: measured 0.028 px (flat) and 0.083 px (round) at worst
        locked = _wire_centroids(_sub_pixels_then_blur, profile, 3, 0.5, 0.7)
        assert np.abs(locked).max() > 0.02, locked


@pytest.mark.parametrize("profile", ["flat", "round", "gaussian"])
def test_the_blurred_wire_profile_is_the_profile_convolved_with_the_point_spread(profile):
    from scipy.signal import fftconvolve

    from stimuli.synthetic.rig import _blurred_profile, _profile_value

    width, sigma = 1.0, 0.3  # the narrowest blur against the width that the renderer draws (0.35 px, 1.8 px)
    fine = np.linspace(-4, 4, 80001, dtype=np.float64)
    step = fine[1] - fine[0]
    # oracle: the unblurred profile on a fine grid, convolved numerically with the sampled Gaussian
    prof = _profile_value(fine.astype(np.float32), np.full(fine.shape, np.float32(step)), width, profile)
    gauss = np.exp(-0.5 * (fine / sigma) ** 2)
    # by FFT: the same sums as np.convolve to 1e-15, in 0.04 s instead of its 6.4e9 products (tens of s)
    numeric = fftconvolve(prof.astype(np.float64), gauss / gauss.sum(), mode="same")
    d = np.linspace(-1.5, 1.5, 61)
    expect = np.interp(d, fine, numeric)
    got = _blurred_profile(d.astype(np.float32), np.full(d.shape, np.float32(sigma)), width, profile)
    assert np.abs(got - expect).max() < 2e-4


@pytest.mark.parametrize("k1, profile, psf, S", [(-0.11, "flat", 0.5, 4), (-0.24, "round", 0.9, 6),
                                                 (-0.4, "gaussian", 0.6, 3), (-0.22, "flat", 0.0, 5),
                                                 (0.0, "round", 0.0, 1)])
def test_coverage_in_bands_of_rows_is_bit_for_bit_the_whole_image_computation(monkeypatch, k1, profile, psf, S):
    # the oracle: one band holding the whole image, which is the element-wise computation over the whole
    # image at once (no halo rows, np.gradient's own one-sided edges); a small camera (120 rows: 8 bands of
    # 16) with the barrel distortion of the mount presets, the rig tilted on all three axes
    import stimuli.synthetic.rig as rig
    from stimuli.synthetic.mount import rotation_from_euler_deg

    cam = Camera(image_size=(160, 120), K=np.array([[150.0, 0, 79.5], [0, 150, 59.5], [0, 0, 1]]),
                 dist=np.array([k1, 0.4 * abs(k1), 0.0005, -0.0004, 0.0]))
    geometry = RigGeometry(wire_extension_m=0.05, wire_width_visible_m=0.006, wire_width_ir_m=0.008)
    R = rotation_from_euler_deg(12.0, -18.0, 6.0)
    t = np.array([0.0, 0.0, 1.4]) - R @ np.array([0.4, 0.3, 0.0])  # the rig's centre 1.4 m ahead
    rays = _ray_map(cam, S)
    banded = wire_coverage(rays, R, t, geometry, supersample=S, wire_width_m=0.006, profile=profile,
                           psf_sigma_px=psf)
    monkeypatch.setattr(rig, "_BAND_PIXEL_ROWS", 10 ** 6)
    whole = wire_coverage(rays, R, t, geometry, supersample=S, wire_width_m=0.006, profile=profile,
                          psf_sigma_px=psf)
    assert banded.dtype == whole.dtype == np.float32 and banded.shape == whole.shape == (120, 160)
    assert whole.max() > 0.3 and (whole > 0.05).mean() > 0.02  # the wires are there
    assert np.array_equal(banded.view(np.uint32), whole.view(np.uint32))
