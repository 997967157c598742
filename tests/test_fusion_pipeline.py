"""FramePipeline: the IR-to-visible map against the true synthetic mount
(cv2.projectPoints of far scene points), the sparse fused frame against
fuse() on the full remap and, on real frames, against Eq. 2.5/2.6 computed
exactly (bilinear warp in float64, colorsys HSV), and the presentation frames."""

import colorsys
import dataclasses

import cv2
import numpy as np
import pytest

from wisar_common.formats.calibration import Calibration, CameraCalibration
from stimuli.fusion import FramePipeline, fuse
from stimuli.fusion.geometry import _distort_normalized
from stimuli.synthetic.mount import DEFAULT_MOUNT, Mount, Camera
from tests.helpers.bilinear import bilinear
from tests.helpers.real import real_path


def calibration_of(mount: Mount) -> Calibration:
    """The calibration a perfect calibration stage would write for ``mount``."""
    return Calibration(
        visible=CameraCalibration(tuple(mount.visible.image_size), mount.visible.K, mount.visible.dist, 0.0),
        ir=CameraCalibration(tuple(mount.ir.image_size), mount.ir.K, mount.ir.dist, 0.0),
        R_ir_to_visible=mount.R_ir_to_visible, W_ir_to_visible=mount.W_ir_to_visible)


@pytest.fixture(scope="module")
def pipeline() -> FramePipeline:
    return FramePipeline(calibration_of(DEFAULT_MOUNT))


def far_points(mount: Mount, *, depth_m: float = 5000.0, n: int = 15) -> np.ndarray:
    """Scene points (N, 3) in visible camera coordinates spread over the visible frame."""
    W, H = mount.visible.image_size
    K = mount.visible.K
    xs, ys = np.meshgrid(np.linspace(0.03 * W, 0.97 * W, n), np.linspace(0.03 * H, 0.97 * H, n))
    rays = np.stack([(xs.ravel() - K[0, 2]) / K[0, 0], (ys.ravel() - K[1, 2]) / K[1, 1], np.ones(xs.size)], -1)
    return rays * depth_m


def ir_frame_with_spots(points_ir: np.ndarray, size: tuple[int, int], sigma_px: float = 1.6) -> np.ndarray:
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    img = np.zeros((h, w))
    for x, y in points_ir:
        img = np.maximum(img, np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma_px ** 2)))
    return np.rint(40 + 215 * img).astype(np.uint8)


def test_ir_coordinates_match_the_projection_of_far_points(pipeline):
    X = far_points(DEFAULT_MOUNT)
    p_vis = DEFAULT_MOUNT.visible.project(X)
    p_ir = DEFAULT_MOUNT.ir.project(DEFAULT_MOUNT.visible_to_ir_points(X))
    w, h = DEFAULT_MOUNT.ir.image_size
    seen = (p_ir[:, 0] > 0) & (p_ir[:, 0] < w - 1) & (p_ir[:, 1] > 0) & (p_ir[:, 1] < h - 1)
    assert seen.sum() > 100
    got = pipeline.ir_coordinates(p_vis)
    # parallax of the 5.5 cm baseline at 5 km is < 0.005 IR px
    assert np.abs(got[seen] - p_ir[seen]).max() < 0.01


def test_maps_hold_ir_coordinates_of_every_visible_pixel(pipeline):
    mx, my = pipeline.maps
    rng = np.random.default_rng(0)
    W, H = pipeline.visible_size
    px = np.stack([rng.integers(0, W, 200), rng.integers(0, H, 200)], -1)
    expect = pipeline.ir_coordinates(px.astype(float))
    got = np.stack([mx[px[:, 1], px[:, 0]], my[px[:, 1], px[:, 0]]], -1).astype(float)
    seen = np.isfinite(expect).all(axis=1)
    assert seen.sum() > 150
    assert np.abs(got[seen] - expect[seen]).max() < 1e-3       # float32 maps
    assert np.all(got[~seen] == -1000)


def test_aligned_ir_puts_ir_spots_on_the_visible_pixels_of_the_same_points(pipeline):
    X = far_points(DEFAULT_MOUNT, n=7)
    p_vis = DEFAULT_MOUNT.visible.project(X)
    p_ir = DEFAULT_MOUNT.ir.project(DEFAULT_MOUNT.visible_to_ir_points(X))
    w, h = DEFAULT_MOUNT.ir.image_size
    keep = (p_ir[:, 0] > 8) & (p_ir[:, 0] < w - 8) & (p_ir[:, 1] > 8) & (p_ir[:, 1] < h - 8)
    aligned = pipeline.aligned_ir(ir_frame_with_spots(p_ir[keep], (w, h))).astype(float) - 40
    errors = []
    for x, y in p_vis[keep]:
        x0, y0 = int(round(x)) - 6, int(round(y)) - 6
        win = aligned[y0:y0 + 13, x0:x0 + 13]
        yy, xx = np.mgrid[y0:y0 + 13, x0:x0 + 13]
        errors.append(np.hypot((win * xx).sum() / win.sum() - x, (win * yy).sum() / win.sum() - y))
    assert len(errors) > 20 and max(errors) < 0.2


def test_undistort_visible_shows_the_pinhole_image_and_aligns_ir_to_it():
    cal = calibration_of(DEFAULT_MOUNT)
    p = FramePipeline(cal, undistort_visible=True)
    X = far_points(DEFAULT_MOUNT)
    K = DEFAULT_MOUNT.visible.K
    p_pinhole = (X[:, :2] / X[:, 2:]) @ K[:2, :2].T + K[:2, 2]
    p_ir = DEFAULT_MOUNT.ir.project(DEFAULT_MOUNT.visible_to_ir_points(X))
    got = p.ir_coordinates(p_pinhole)
    seen = np.isfinite(got).all(axis=1) & (p_ir[:, 0] > 0) & (p_ir[:, 0] < 319) & (p_ir[:, 1] > 0) & (p_ir[:, 1] < 239)
    assert seen.sum() > 100 and np.abs(got[seen] - p_ir[seen]).max() < 0.01
    rng = np.random.default_rng(1)
    vis = cv2.GaussianBlur(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), (0, 0), 2)
    # the visible frame is what cv2.undistort makes of it (the outside oracle)
    diff = np.abs(p.shown_visible(vis).astype(int) - cv2.undistort(vis, K, DEFAULT_MOUNT.visible.dist).astype(int))
    assert diff[4:-4, 4:-4].max() <= 1


def random_ir(rng, size, layout: str, threshold: int = 150) -> np.ndarray:
    w, h = size
    ir = rng.integers(0, threshold + 1, (h, w)).astype(np.uint8)
    if layout == "none":
        return ir
    if layout == "all":
        return rng.integers(threshold + 1, 256, (h, w)).astype(np.uint8)
    if layout == "scattered":
        hot = rng.random((h, w)) < 0.05
    elif layout == "edges":
        hot = np.zeros((h, w), bool)
        hot[:, :3] = hot[:, -3:] = hot[:3] = hot[-3:] = True
    else:
        hot = np.zeros((h, w), np.uint8)
        for _ in range(12):
            cv2.circle(hot, (int(rng.integers(0, w)), int(rng.integers(0, h))), int(rng.integers(1, 15)), 1, -1)
        hot = hot.astype(bool)
    ir[hot] = rng.integers(threshold + 1, 256, hot.sum())
    return ir


@pytest.mark.parametrize("layout", ["none", "blobs", "scattered", "edges", "all"])
def test_fused_is_fuse_of_the_full_aligned_ir_bit_for_bit(pipeline, layout):
    rng = np.random.default_rng(hash(layout) % 2**32)
    for _ in range(3):
        vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
        ir = random_ir(rng, (320, 240), layout)
        expected = fuse(vis, pipeline.aligned_ir(ir), threshold=150, alpha=0.5, hue_deg=300.0)
        assert np.array_equal(pipeline.fused(vis, ir), expected)
        # the same in place, and into a caller's buffer
        out = np.empty_like(vis)
        assert pipeline.fused(vis, ir, out=out) is out and np.array_equal(out, expected)
        inplace = vis.copy()
        pipeline.fused(inplace, ir, out=inplace)
        assert np.array_equal(inplace, expected)


@pytest.mark.parametrize("threshold", [0, 100, 254, 255, "otsu", "p95"])
def test_fused_with_other_options_is_fuse_of_the_aligned_ir(pipeline, threshold):
    p = pipeline.replace(threshold=threshold, alpha=0.3, hue_deg=45.0)
    assert p.maps[0] is not None and p.threshold == threshold and p.alpha == 0.3 and p.hue_deg == 45.0
    rng = np.random.default_rng(11)
    vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    ir = random_ir(rng, (320, 240), "blobs")
    t = p.resolve_threshold(ir)
    expected = fuse(vis, p.aligned_ir(ir), threshold=t, alpha=0.3, hue_deg=45.0)
    assert np.array_equal(p.fused(vis, ir), expected)


def test_hot_region_covers_every_hot_aligned_pixel_and_little_more(pipeline):
    rng = np.random.default_rng(12)
    for _ in range(5):
        ir = random_ir(rng, (320, 240), "blobs")
        region = pipeline.hot_region(ir)
        hot = pipeline.aligned_ir(ir) > 150
        assert hot.any() and not (hot & ~region).any()
        assert region.mean() < 4 * hot.mean() + 0.02


def test_sizes_that_do_not_divide_into_tiles_use_strips_and_stay_exact():
    # A 643 x 481 visible camera (prime-ish sizes) and a 317 x 239 IR camera.
    vis_cam = Camera((643, 481), DEFAULT_MOUNT.visible.K + np.array([[0, 0, 1.5], [0, 0, 0.5], [0, 0, 0]]),
                     DEFAULT_MOUNT.visible.dist)
    ir_cam = Camera((317, 239), DEFAULT_MOUNT.ir.K, DEFAULT_MOUNT.ir.dist)
    p = FramePipeline(calibration_of(Mount(visible=vis_cam, ir=ir_cam)))
    assert p._geo.strips  # the case under test
    rng = np.random.default_rng(13)
    for layout in ("blobs", "edges", "all"):
        vis = rng.integers(0, 256, (481, 643, 3), dtype=np.uint8)
        ir = random_ir(rng, (317, 239), layout)
        assert np.array_equal(p.fused(vis, ir), fuse(vis, p.aligned_ir(ir)))
        assert not ((p.aligned_ir(ir) > 150) & ~p.hot_region(ir)).any()


def test_undistorted_fused_is_fuse_on_the_undistorted_frame():
    p = FramePipeline(calibration_of(DEFAULT_MOUNT), undistort_visible=True)
    rng = np.random.default_rng(14)
    vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    for layout in ("blobs", "all"):
        ir = random_ir(rng, (320, 240), layout)
        expected = fuse(p.shown_visible(vis), p.aligned_ir(ir))
        assert np.array_equal(p.fused(vis, ir), expected)
        inplace = vis.copy()
        assert np.array_equal(p.fused(inplace, ir, out=inplace), expected)


def test_bgr_ir_frames_are_their_grey_conversion(pipeline):
    rng = np.random.default_rng(15)
    vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    grey = random_ir(rng, (320, 240), "blobs")
    bgr = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    assert np.array_equal(pipeline.fused(vis, bgr), pipeline.fused(vis, grey))
    assert np.array_equal(pipeline.aligned_ir(bgr), pipeline.aligned_ir(grey))


def test_side_by_side_is_visible_left_and_ir_scaled_to_its_height(pipeline):
    rng = np.random.default_rng(16)
    vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    ir = rng.integers(0, 256, (240, 320), dtype=np.uint8)
    sbs = pipeline.side_by_side(vis, ir)
    assert sbs.shape == (480, 640 + 640, 3)
    assert np.array_equal(sbs[:, :640], vis)
    right = cv2.resize(ir, (640, 480), interpolation=cv2.INTER_LINEAR)
    assert np.array_equal(sbs[:, 640:], cv2.cvtColor(right, cv2.COLOR_GRAY2BGR))


def test_checkerboard_alternates_visible_and_aligned_ir_squares(pipeline):
    rng = np.random.default_rng(17)
    vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    ir = rng.integers(0, 256, (240, 320), dtype=np.uint8)
    board = pipeline.checkerboard(vis, ir, squares=8)     # 80 px squares
    aligned = cv2.cvtColor(pipeline.aligned_ir(ir), cv2.COLOR_GRAY2BGR)
    for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1), (5, 7), (2, 3)]:
        sl = np.s_[i * 80:(i + 1) * 80, j * 80:(j + 1) * 80]
        assert np.array_equal(board[sl], vis[sl] if (i + j) % 2 == 0 else aligned[sl])
    with pytest.raises(ValueError, match="squares must be a positive int"):
        pipeline.checkerboard(vis, ir, squares=0)


def test_pipeline_refuses_frames_of_another_size_or_type(pipeline):
    vis = np.zeros((480, 640, 3), np.uint8)
    with pytest.raises(ValueError, match=r"ir_raw is 640x480, expected 320x240"):
        pipeline.fused(vis, np.zeros((480, 640), np.uint8))
    with pytest.raises(ValueError, match=r"visible is 320x240, expected 640x480"):
        pipeline.fused(np.zeros((240, 320, 3), np.uint8), np.zeros((240, 320), np.uint8))
    with pytest.raises(ValueError, match=r"ir_raw must be .*got shape \(240, 320, 2\)"):
        pipeline.aligned_ir(np.zeros((240, 320, 2), np.uint8))
    with pytest.raises(ValueError, match=r"calibration must be a .*Calibration.*got dict"):
        FramePipeline({"visible": {}})
    with pytest.raises(ValueError, match=r"alpha .*got 2"):
        FramePipeline(calibration_of(DEFAULT_MOUNT), alpha=2)


def test_numpy_distortion_model_is_opencvs():
    rng = np.random.default_rng(18)
    xy = rng.uniform(-0.6, 0.6, (500, 2))
    K = np.eye(3)
    for dist in (np.array([-0.24, 0.13, -0.001, 0.0008, 0.0]), np.array([0.1, -0.05, 0.002, 0.001]),
                 np.array([-0.2, 0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.003])):
        ref, _ = cv2.projectPoints(np.c_[xy, np.ones(len(xy))].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)
        assert np.abs(_distort_normalized(xy, dist) - ref.reshape(-1, 2)).max() < 1e-12


def test_many_hot_tiles_are_processed_in_chunks_exactly(monkeypatch):
    import stimuli.fusion.tiles as tiles

    monkeypatch.setattr(tiles, "_MAX_STACK_ROWS", 7)   # cv2.remap's row limit, made small
    p = FramePipeline(calibration_of(DEFAULT_MOUNT))
    rng = np.random.default_rng(19)
    vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    ir = random_ir(rng, (320, 240), "blobs")
    assert p.hot_region(ir).mean() > 7 * 16 * 8 / (640 * 480)   # more than one chunk
    assert np.array_equal(p.fused(vis, ir), fuse(vis, p.aligned_ir(ir)))


@pytest.mark.parametrize("mount", ["default", "widest"])
def test_every_visible_pixel_reads_only_ir_pixels_inside_its_tiles_box(mount):
    # Hot IR pixels on a lattice of step 7, over all 49 offsets, so that every
    # IR pixel is hot once: wherever the remap gives a visible pixel any of its
    # heat, that pixel's tile must be in the region the pipeline processes. The
    # widest lens has tiles at its edges whose boxes are larger than the others'.
    from stimuli.fusion.tiles import _tile_windows
    from stimuli.synthetic.mount import mount_preset

    any_heat = FramePipeline(calibration_of(mount_preset(mount)), threshold=0)
    g = any_heat._geo
    extra = _tile_windows(g.box_index[:, : g.tiles[0] * g.tiles[1]], g.ir_size)[2]
    assert (extra.size > 0) == (mount == "widest")
    w, h = any_heat.ir_size
    for dx in range(7):
        for dy in range(7):
            ir = np.zeros((h, w), np.uint8)
            ir[dy::7, dx::7] = 255
            reached = any_heat.aligned_ir(ir) > 0
            assert reached.any() and not (reached & ~any_heat.hot_region(ir)).any()


def test_out_that_is_a_view_of_the_visible_frame_fuses_in_place(pipeline):
    rng = np.random.default_rng(20)
    vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    for layout in ("blobs", "all"):
        ir = random_ir(rng, (320, 240), layout)
        expected = pipeline.fused(vis, ir)
        frame = vis.copy()
        pipeline.fused(frame, ir, out=frame[:])
        assert np.array_equal(frame, expected)
    with pytest.raises(ValueError, match="overlaps visible only in part"):
        big = np.zeros((481, 640, 3), np.uint8)
        pipeline.fused(big[:480], ir, out=big[1:])


def test_strided_frames_and_outputs_fuse_exactly(pipeline):
    # Frames that are views into larger buffers (not C-contiguous) take the
    # strided gather/scatter path; the result must still be fuse() of the aligned IR.
    rng = np.random.default_rng(21)
    ir = random_ir(rng, (320, 240), "blobs")
    big_vis = rng.integers(0, 256, (480, 700, 3), dtype=np.uint8)
    vis = big_vis[:, 30:670]
    assert not vis.flags.c_contiguous
    expected = fuse(np.ascontiguousarray(vis), pipeline.aligned_ir(ir))
    assert np.array_equal(pipeline.fused(vis, ir), expected)
    big_out = np.zeros((480, 700, 3), np.uint8)
    out = big_out[:, 50:690]
    assert pipeline.fused(np.ascontiguousarray(vis), ir, out=out) is out
    assert np.array_equal(out, expected)
    assert not big_out[:, :50].any() and not big_out[:, 690:].any()


def test_stacked_tiles_remapped_in_several_pieces_stay_exact(monkeypatch):
    import stimuli.fusion.tiles as tiles

    monkeypatch.setattr(tiles, "_REMAP_ROW_PIXELS", 1000)   # a few tiles per cv2.remap call
    p = FramePipeline(calibration_of(DEFAULT_MOUNT))
    rng = np.random.default_rng(22)
    vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    ir = random_ir(rng, (320, 240), "blobs")
    assert p.hot_region(ir).mean() > 1000 / (640 * 480)   # more than one piece
    assert np.array_equal(p.fused(vis, ir), fuse(vis, p.aligned_ir(ir)))


def exact_fused(visible: np.ndarray, level: np.ndarray, *, threshold: int, alpha: float,
                hue_deg: float) -> np.ndarray:
    """Eq. 2.5/2.6 of an aligned IR image of grey levels without OpenCV: the overlay from colorsys, the blend
    unrounded, (H, W, 3) float64."""
    colour = np.array([[255 * c for c in colorsys.hsv_to_rgb((hue_deg % 360) / 360, g / 255, g / 255)][::-1]
                       for g in range(256)])
    v = visible.astype(np.float64)
    return np.where((level > threshold)[..., None], v * (1 - alpha) + colour[level] * alpha, v)


def real_pairs():
    """(name, visible BGR, raw IR, calibration) of real frames at the thesis' and at a current drone's sizes."""
    from stimuli.calibration.factory import calibration_from_similarity

    # FLIR T420: its own visible image (resized to the thesis' 640x480) and its raw IR with min-max gain (320x240)
    vis = cv2.resize(cv2.imread(str(real_path("stills", "flir_vis_small.png"))), (640, 480),
                     interpolation=cv2.INTER_AREA)
    ir = cv2.imread(str(real_path("stills", "flir_ir8_autogain.png")), cv2.IMREAD_GRAYSCALE)
    yield "flir_t420", vis, ir, calibration_of(DEFAULT_MOUNT)
    # LLVIP: a registered night street pair, the IR (decoded as BGR) halved to 640x512 under a 1280x1024 visible
    llvip = real_path("stills", "llvip")
    vis = cv2.imread(str(llvip / "Train_LLVIP_vi" / "010001.jpg"))
    ir = cv2.resize(cv2.imread(str(llvip / "Train_LLVIP_ir" / "010001.jpg")), (640, 512), interpolation=cv2.INTER_AREA)
    yield "llvip", vis, ir, calibration_from_similarity(2.0, 3.5, -2.25, visible_size=(1280, 1024), ir_size=(640, 512))
    # the aerial baboons (IR 640x512) under the same street's visible frame: a small hot share
    aerial = cv2.imread(str(real_path("stills", "flirpy", "baboons_aerial.jpg")), cv2.IMREAD_GRAYSCALE)
    yield "aerial", vis, aerial, calibration_from_similarity(2.0, 0.0, 0.0, visible_size=(1280, 1024),
                                                             ir_size=(640, 512))


@pytest.mark.slow  # over 1 s of CPU (CONTRIBUTING: the fast suite)
@pytest.mark.parametrize("threshold", [150, "scene", "global", "p90"])
def test_fused_real_frames_are_the_exact_equations_within_one_grey_level_and_fuse_bit_for_bit(threshold):
    for name, vis, ir_raw, cal in real_pairs():
        p = FramePipeline(cal, threshold=threshold)
        # the frame the threshold applies to: the IR frame's grey itself, or for the per-pixel scene rule
        # that grey with the pixels it leaves cool lowered to t
        grey, t = p.thresholded(ir_raw)
        assert t == p.resolve_threshold(ir_raw)
        aligned = p.aligned_ir(grey)
        expected = fuse(vis, aligned, threshold=t)
        share = (aligned > t).mean()
        assert 0.0001 < share < 0.95, (name, threshold, share)   # something is painted, and not all
        got = p.fused(vis, ir_raw)
        assert np.array_equal(got, expected), name
        inplace = vis.copy()
        assert p.fused(inplace, ir_raw, out=inplace) is inplace and np.array_equal(inplace, expected), name
        out = np.empty_like(vis)
        assert p.fused(vis, ir_raw, out=out) is out and np.array_equal(out, expected), name
        # the warp: the exact bilinear value rounded to nearest (a half either way; OpenCV computes in float32)
        assert np.abs(aligned - bilinear(grey, *p.maps)).max() <= 0.5 + 1e-4, name
        # Eq. 2.5/2.6 on it: within one grey level of the real-valued equations
        err = np.abs(got - exact_fused(vis, aligned, threshold=t, alpha=p.alpha, hue_deg=p.hue_deg))
        assert err.max() <= 1.0 and err.mean() < 0.3, (name, threshold, err.max(), err.mean())


def test_painted_with_advance_is_painted_then_advance_and_sees_the_window_fused_uses(pipeline):
    # a scene window of 5 frames over a sequence whose gain drifts: painted(advance=True) gives what
    # painted() gives and leaves the window as advance() does, and its t is the one fused then uses
    rng = np.random.default_rng(23)
    frames = [np.clip(random_ir(rng, (320, 240), "blobs").astype(int) + 12 * k - 30, 0, 255).astype(np.uint8)
              for k in range(8)]
    one, two, fusing = (pipeline.replace(threshold="scene:3:5") for _ in range(3))
    vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    ts = set()
    for ir in frames:
        got = one.painted(ir, advance=True)
        assert got == two.painted(ir)
        two.advance(ir)
        t = fusing.resolve_threshold(ir)
        assert got[1] == t
        fusing.fused(vis, ir)
        ts.add(t)
    assert len(ts) > 1   # the window moved t
    assert list(one._scene_window) == list(two._scene_window) == list(fusing._scene_window)


@pytest.mark.parametrize("threshold", ["scene:3:5", "global:3:5", "scene", 150, "p90"])
def test_fused_painted_is_painted_then_fused_from_one_computation_of_the_threshold(pipeline, threshold):
    # what wisar fuse calls once per frame: the frame fused() gives and the (share, t, wanted) painted()
    # gives before it, the window advanced once
    rng = np.random.default_rng(29)
    frames = [np.clip(random_ir(rng, (320, 240), "blobs").astype(int) + 12 * k - 30, 0, 255).astype(np.uint8)
              for k in range(6)]
    both, apart = (pipeline.replace(threshold=threshold) for _ in range(2))
    vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    for ir in frames:
        frame, got = both.fused_painted(vis, ir)
        grey, t = apart.thresholded(ir)  # before fused() adds this frame to the window
        assert got[0] == pytest.approx((grey > t).mean()) and got[1] == t
        assert got == apart.painted(ir)
        assert np.array_equal(frame, apart.fused(vis, ir))
    if both._scene_window is not None:
        assert list(both._scene_window) == list(apart._scene_window) and len(both._scene_window) == 5


def test_a_hot_pixel_in_the_far_corner_of_a_box_larger_than_the_kernel_makes_its_tile_hot():
    # The widest lens: tiles at the edges read IR boxes larger than the dilation's kernel; a single hot
    # pixel at the far corner of such a box, outside the kernel's window at its near corner, must still
    # put the tile into the region (its further windows).
    from stimuli.fusion.tiles import _tile_windows
    from stimuli.synthetic.mount import mount_preset

    p = FramePipeline(calibration_of(mount_preset("widest")), threshold=0)
    g = p._geo
    (tw, th), (ntx, nty) = g.tile, g.tiles
    w, h = g.ir_size
    kernel, _, _, extra_tile = _tile_windows(g.box_index[:, : ntx * nty], g.ir_size)
    big = np.unique(extra_tile)
    assert big.size >= 4
    for i in big[:: max(1, big.size // 12)].tolist():
        a, b, c, _ = g.box_index[:, i]
        y0, x0 = divmod(int(a), w + 1)
        x1, y1 = int(b) % (w + 1), int(c) // (w + 1)
        assert x1 - x0 > kernel.shape[1] or y1 - y0 > kernel.shape[0]
        ir = np.zeros((h, w), np.uint8)
        ir[y1 - 1, x1 - 1] = 255
        ty, tx = divmod(i, ntx)
        assert p.hot_region(ir)[ty * th:(ty + 1) * th, tx * tw:(tx + 1) * tw].all(), i


def test_pipelines_of_the_same_cameras_share_one_read_only_geometry_that_fuses_as_a_new_one(monkeypatch):
    import stimuli.fusion.geometry as geometry
    from stimuli.synthetic.mount import mount_preset

    monkeypatch.setattr(geometry, "_GEOMETRIES", {})
    first, second = calibration_of(DEFAULT_MOUNT), calibration_of(DEFAULT_MOUNT)  # equal, not the same object
    second.extra["note"] = "another file of the same mount"
    a, b = FramePipeline(first), FramePipeline(second, threshold=200, alpha=0.5)
    assert a._geo is b._geo and len(geometry._GEOMETRIES) == 1
    assert a.calibration is first and b.calibration is second and b.replace(alpha=0.2).calibration is second
    with pytest.raises(ValueError, match="read-only"):
        a._geo.map_x[0, 0] = 0.0
    # another W, another undistortion or other cameras: geometries of their own
    moved = dataclasses.replace(first, W_ir_to_visible=first.W_ir_to_visible @ np.array([[1, 0, 0.5], [0, 1, 0],
                                                                                           [0, 0, 1.0]]))
    others = [FramePipeline(moved), FramePipeline(first, undistort_visible=True),
              FramePipeline(calibration_of(mount_preset("widest")))]
    assert len({id(p._geo) for p in [a, *others]}) == 4
    assert not np.array_equal(others[0]._geo.map_x, a._geo.map_x)
    # the oracle: a geometry built anew for each pipeline (no sharing) gives the same frames, bit for bit
    rng = np.random.default_rng(31)
    vis = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    ir = random_ir(rng, (320, 240), "blobs")
    shared = [(p.fused(vis, ir), p.aligned_ir(ir)) for p in (a, b, others[0])]
    fresh = []
    for cal, options in ((first, {}), (second, dict(threshold=200, alpha=0.5)), (moved, {})):
        monkeypatch.setattr(geometry, "_GEOMETRIES", {})  # nothing remembered: this pipeline builds its own
        fresh.append(FramePipeline(cal, **options))
    assert fresh[0]._geo is not a._geo
    for (fused, aligned), p in zip(shared, fresh):
        assert np.array_equal(fused, p.fused(vis, ir)) and np.array_equal(aligned, p.aligned_ir(ir))
