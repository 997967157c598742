"""Calibration on wide-angle lenses and rigs rendered unlike the defaults: the mount
presets, curved-wire grid detection, the rig-plane refinement, pairs left out by their residual,
and the targets on Mount B. Oracles: the renderer's truth.json and OpenCV's projection."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from stimuli.calibration.pipeline import CalibrationOptions, calibrate_folder
from stimuli.calibration.extract import ExtractOptions, GridNotFound, detect_grid, wire_weights, to_grey
from stimuli.calibration.homography import rotation_angle_deg
from stimuli.calibration.iterative import refine_in_rig_plane
from stimuli.calibration.refine import RefineOptions
from wisar_common.errors import InputError
from stimuli.synthetic.mount import MOUNT_PRESETS, mount_preset
from stimuli.synthetic.rig import PoseRange, RenderOptions, render_rig_set
from tests.helpers.calibration import assert_cameras_meet_the_targets, w_error_px


def test_presets_have_mounts_a_and_b_and_a_lens_of_f_0_65_width_and_k1_minus_0_4():
    a, b, widest = mount_preset("a"), mount_preset("b"), mount_preset("widest")
    assert a.visible.image_size == (640, 480) and a.visible.K[0, 0] == 700 and a.visible.dist[0] == -0.22
    assert a.ir.image_size == (320, 240) and a.ir.K[0, 0] == 382 and a.ir.dist[0] == -0.31
    assert b.visible.image_size == (800, 600) and b.visible.K[0, 0] == 560
    np.testing.assert_allclose(b.visible.dist[[0, 1, 4]], [-0.28, 0.11, -0.02])
    assert b.ir.image_size == (384, 288) and b.ir.K[0, 0] == 300 and list(b.ir.dist[:2]) == [-0.36, 0.17]
    for cam in (widest.visible, widest.ir):
        assert cam.K[0, 0] == pytest.approx(0.65 * cam.image_size[0]) and cam.dist[0] == -0.40
    with pytest.raises(ValueError, match="unknown mount 'c'; expected one of default, a, b, widest"):
        mount_preset("c")
    assert set(MOUNT_PRESETS) == {"default", "a", "b", "widest"}


@pytest.mark.parametrize("bad, match", [(dict(wire_profile="square"), "wire_profile must be one of"),
                                        (dict(supersample_ir=0), "supersampling must be at least 1"),
                                        (dict(ir_agc_percentiles=(50.0, 10.0)), "0 <= low < high <= 100")])
def test_render_options_refuse_bad_values_naming_the_field(bad, match):
    with pytest.raises(InputError, match=match):
        RenderOptions(**bad)


@pytest.mark.slow
def test_corner_poses_put_the_rig_against_an_image_corner(tmp_path):
    truth = render_rig_set(tmp_path, pairs=3, seed=4, mount=mount_preset("widest"), rows=5, cols=6,
                           spacing_m=0.08, poses=PoseRange(distance_m=(0.6, 1.2), corner_frac=1.0),
                           render=RenderOptions(supersample_visible=2, supersample_ir=2))
    for p in truth["pairs"]:
        near, off_centre = False, False
        for cam in ("visible", "ir"):
            w, h = truth["mount"][cam]["image_size"]
            pts = np.array(p[f"points_{cam}"])
            # pushed until the rig (with its wire ends and the 4 % margin) meets an image edge
            near |= min(pts[:, 0].min(), w - 1 - pts[:, 0].max()) < 0.12 * w
            near |= min(pts[:, 1].min(), h - 1 - pts[:, 1].max()) < 0.12 * h
            c = pts.mean(axis=0)
            off_centre |= abs(c[0] - w / 2) > 0.2 * w and abs(c[1] - h / 2) > 0.1 * h
        assert near and off_centre, p["name"]
    assert truth["poses"]["corner_frac"] == 1.0 and truth["render"]["supersample_ir"] == 2


@pytest.mark.slow
def test_wire_profiles_put_the_same_wires_in_the_same_place_with_different_shapes(tmp_path):
    images = {}
    for prof in ("flat", "round", "gaussian"):
        render_rig_set(tmp_path / prof, pairs=1, seed=9, render=RenderOptions(wire_profile=prof, noise_scale=0.0))
        images[prof] = {cam: cv2.imread(str(tmp_path / prof / f"pair00_{cam}.png"), cv2.IMREAD_GRAYSCALE).astype(float)
                        for cam in ("visible", "ir")}
    # the shapes differ (measured 25 and 13 grey levels at most in the visible image; in the IR image the
    # optics' blur of 0.7-1 px, applied before the pixels integrate, hides most of the shape of a wire under
    # a pixel wide: 20 and 5)
    for cam, least in (("visible", 8), ("ir", 3)):
        assert np.abs(images["flat"][cam] - images["round"][cam]).max() > least
        assert np.abs(images["flat"][cam] - images["gaussian"][cam]).max() > least
        # same geometry: the bright wire pixels largely coincide
        masks = {k: v[cam] > np.percentile(v[cam], 95) for k, v in images.items()}
        assert (masks["flat"] & masks["round"]).sum() > 0.7 * masks["flat"].sum()
        assert (masks["flat"] & masks["gaussian"]).sum() > 0.7 * masks["flat"].sum()


@pytest.fixture(scope="module")
def wide_set(unseen_rig_set):
    return unseen_rig_set(mount="b", pairs=16, seed=1, rows=8, cols=6, spacing_m=0.07,
                          distance_m=(0.5, 1.1), corner_frac=0.5, wire_profile="gaussian")


def _crossings_error(det, truth_pair, cam, rows, cols):
    true = np.array(truth_pair[f"points_{cam}"]).reshape(rows, cols, 2)
    return np.linalg.norm(det.points - true, axis=2)


def test_curved_wire_detection_finds_every_grid_and_crossings_near_the_truth(wide_set):
    folder, truth = wide_set
    straight_fail, err_curve = 0, []
    for p in truth["pairs"]:
        img = cv2.imread(str(folder / f"{p['name']}_visible.png"))
        det = detect_grid(img, rows=8, cols=6)
        err_curve.append(_crossings_error(det, p, "visible", 8, 6).max())
        try:
            straight = detect_grid(img, rows=8, cols=6, opts=ExtractOptions(follow_wires=False))
            straight_fail += _crossings_error(straight, p, "visible", 8, 6).max() > 1.0
        except GridNotFound:
            straight_fail += 1
    assert max(err_curve) < 1.5  # every crossing of every image within 1.5 px before any refinement
    assert straight_fail >= 3  # where straight Hough lines fail or land over a pixel off


def test_a_faint_widest_lens_ir_grid_tilted_towards_a_corner_is_found_by_the_second_try():
    """The widest lens, a rig 0.71 m away tilted 29 degrees towards the left (the pose of the benchmark's
    widest seed 4 pair09): its left vertical IR wires are faint on a warm background and break into pieces
    below the ridge threshold. Without the second try (``faint_frac=0``) the grid is refused with 7 of 8
    vertical wires; with it every crossing is found within 0.5 px of the truth (measured 0.16 px)."""
    from stimuli.synthetic.rig import RigGeometry, _ray_map, render_pair

    mount = mount_preset("widest")
    rig = RigGeometry(rows=6, cols=8, spacing_m=0.08, wire_extension_m=0.064, wire_width_visible_m=0.0024,
                      wire_width_ir_m=0.0032)
    R = np.array([[0.868132753009531, 0.18676151093938587, 0.4598539563641163],
                  [-0.06282790644449684, 0.9604022326165331, -0.2714409802461304],
                  [-0.49233949397127835, 0.20675514411210244, 0.8454904689346234]])
    pose = {"R": R, "t_m": np.array([-0.3465199640352242, -0.0693104575396822, 0.7952928403798893])}
    opts = RenderOptions(supersample_visible=1, supersample_ir=3, wire_profile="round", noise_scale=1.2,
                         wire_extension_frac=0.8)
    _, ir = render_pair(np.random.default_rng(0), mount, rig, pose, rays_visible=_ray_map(mount.visible, 1),
                        rays_ir=_ray_map(mount.ir, 3), supersample_visible=1, supersample_ir=3, dark_wires=False,
                        opts=opts)
    with pytest.raises(GridNotFound, match="found 6 horizontal and 7 vertical wires, expected 6 and 8"):
        detect_grid(ir, rows=6, cols=8, polarity="bright", opts=ExtractOptions(faint_frac=0.0))
    det = detect_grid(ir, rows=6, cols=8, polarity="bright")
    pts_ir = mount.visible_to_ir_points(rig.object_points().reshape(-1, 3) @ R.T + pose["t_m"])
    true = cv2.projectPoints(np.ascontiguousarray(pts_ir).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), mount.ir.K,
                             mount.ir.dist)[0].reshape(6, 8, 2)
    assert np.linalg.norm(det.points - true, axis=2).max() < 0.5


def test_rig_plane_refinement_recovers_the_crossings_from_a_model_that_is_pixels_off(wide_set):
    folder, truth = wide_set
    m = truth["mount"]["visible"]
    K, dist = np.array(m["K"]), np.array(m["dist"])
    obj = np.stack(list(np.meshgrid(np.arange(6) * 0.07, np.arange(8) * 0.07)) + [np.zeros((8, 6))], -1).reshape(-1, 3)
    p = max(truth["pairs"], key=lambda q: np.abs(np.array(q["points_visible"]) - [400, 300]).max())  # most cornered
    R = np.array(p["rig_to_visible"]["R"])
    rvec, tvec = cv2.Rodrigues(R)[0].ravel(), np.array(p["rig_to_visible"]["t_m"])
    wrong_K, wrong_dist = K.copy(), dist.copy()
    wrong_K[0, 2] += 1.5
    wrong_dist[0] += 0.01  # 1-2.5 px off at the rig's crossings
    off = np.linalg.norm(cv2.projectPoints(obj, rvec, tvec, wrong_K, wrong_dist)[0].reshape(-1, 2)
                         - np.array(p["points_visible"]), axis=1)
    assert off.max() > 1.0, off.max()
    weights = wire_weights(to_grey(cv2.imread(str(folder / f"{p['name']}_visible.png"))), p["visible_polarity"])
    pts, conv = refine_in_rig_plane(weights, wrong_K, wrong_dist, rvec, tvec, rows=8, cols=6, spacing_m=0.07,
                                    refine=RefineOptions(band_px=1.25))
    err = np.linalg.norm(pts - np.array(p["points_visible"]).reshape(8, 6, 2), axis=2)
    assert conv.mean() >= 0.9
    # one round from a model 1-3 px off: already a fraction of that; the loop in calibrate does the rest
    assert np.sqrt(np.mean(err[conv] ** 2)) < 0.35 * np.sqrt(np.mean(off ** 2))


@pytest.mark.slow
def test_wide_lens_mount_b_meets_the_targets(wide_set):
    folder, truth = wide_set
    result = calibrate_folder(folder, rows=8, cols=6, spacing_m=0.07, show_progress=False)
    cal, m = result.calibration, truth["mount"]
    assert sum(p.used for p in result.pairs) >= 15
    assert cal.extra["points_method"] == "iterative" and cal.extra["control_point_rounds"] >= 2
    assert_cameras_meet_the_targets(result, truth, rows=8, cols=6)
    # the accuracy on Mount B: rotation within 0.05 deg, W within 0.3 px (measured on this set: 0.026 deg,
    # 0.25 px)
    assert rotation_angle_deg(cal.R_ir_to_visible @ np.array(m["R_ir_to_visible"]).T) < 0.05
    W_err = w_error_px(cal.W_ir_to_visible, np.array(m["W_ir_to_visible"]), size=tuple(m["ir"]["image_size"]))
    assert W_err.max() <= 0.3


@pytest.mark.slow
def test_a_pair_whose_crossings_disagree_with_the_lens_model_is_left_out_with_the_reason(wide_set, tmp_path):
    folder, truth = wide_set
    for f in folder.glob("*.png"):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    # bend one visible image by a ripple (0.3 px, period 120 px) that no lens model or pose absorbs
    img = cv2.imread(str(tmp_path / "pair03_visible.png"))
    h, w = img.shape[:2]
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    mx = gx + 0.3 * np.sin(gy * 2 * np.pi / 120)
    my = gy + 0.3 * np.sin(gx * 2 * np.pi / 120)
    cv2.imwrite(str(tmp_path / "pair03_visible.png"), cv2.remap(img, mx, my, cv2.INTER_CUBIC))
    result = calibrate_folder(tmp_path, rows=8, cols=6, spacing_m=0.07, show_progress=False)
    # with the whole cubic wires of the default: the pairs are judged on the windows' crossings before them
    assert result.calibration.extra["wire_degree"] == 3
    bent = next(p for p in result.pairs if p.name == "pair03")
    assert not bent.used and bent.left_out_by_residual, [(p.name, p.used, p.rms_visible_px) for p in result.pairs]
    assert "px RMS off the fitted lens model" in bent.reason and "calibration redone" in bent.reason
    assert "left out by their residual" in result.summary().splitlines()[0]
    assert result.calibration.extra["pairs_left_out_by_residual"] >= 1
    listed = {d["name"]: d for d in result.calibration.pairs}
    assert listed["pair03"]["left_out_by_residual"] is True and not listed["pair03"]["used"]
    K = np.array(truth["mount"]["visible"]["K"])
    assert abs(result.calibration.visible.K[0, 0] / K[0, 0] - 1) < 0.002


def test_thesis_mount_method_keeps_the_thesis_points_and_lens_model():
    opts = CalibrationOptions(mount_method="thesis")
    assert opts.points_method == "image" and opts.dist_method == "k1k2"
    default = CalibrationOptions()
    assert default.points_method == "iterative" and default.dist_method == "auto"


def test_the_fast_line_fit_is_the_thesis_regression_of_refine_fit_line():
    from stimuli.calibration.iterative import _fit_line_fast
    from stimuli.calibration.refine import fit_line

    rng = np.random.default_rng(3)
    for slope in (0.02, -0.3, 0.9, 1.2, -4.0, 50.0):  # both formulations of Eq. 3.1
        t = rng.uniform(-10, 10, 200)
        x, y = (t, slope * t + 1.5) if abs(slope) <= 1 else (t / slope + 0.5, t)
        x, y = x + rng.normal(0, 0.3, 200), y + rng.normal(0, 0.3, 200)
        w = rng.uniform(0.1, 5.0, 200)
        ref = fit_line(x, y, w)
        got = np.array(_fit_line_fast(x, y, w))
        np.testing.assert_allclose(got * np.sign(got @ ref), ref, atol=1e-12)


def test_the_window_median_is_numpys_median_for_odd_even_and_tied_windows():
    from stimuli.calibration.iterative import _row_medians

    rng = np.random.default_rng(5)
    for shape in ((1, 1), (1, 2), (9, 9), (8, 9), (30, 31), (31, 31)):  # windows clipped at the border are even
        for a in (rng.normal(size=shape), np.maximum(rng.normal(size=shape), 0), rng.integers(0, 4, shape) * 1.0):
            assert _row_medians(a.reshape(1, -1))[0] == float(np.median(a))
        stack = rng.integers(0, 4, (7, *shape)) * 1.0  # seven windows of this size at once, as the rounds take them
        assert np.array_equal(_row_medians(stack.reshape(7, -1)), np.median(stack.reshape(7, -1), axis=1))


@pytest.mark.slow
@pytest.mark.parametrize("extension", [1.2, 2.0])
def test_wires_running_far_past_the_outer_crossings_still_give_the_grid(tmp_path, extension):
    truth = render_rig_set(tmp_path, pairs=3, seed=11, mount=mount_preset("a"),
                           poses=PoseRange(distance_m=(1.6, 2.4)),
                           render=RenderOptions(supersample_visible=3, supersample_ir=4, wire_extension_frac=extension))
    for p in truth["pairs"]:
        for cam, pol in (("visible", "auto"), ("ir", "bright")):
            img = cv2.imread(str(tmp_path / f"{p['name']}_{cam}.png"), cv2.IMREAD_UNCHANGED)
            det = detect_grid(img, rows=7, cols=9, polarity=pol)
            err = np.linalg.norm(det.points - np.array(p[f"points_{cam}"]).reshape(7, 9, 2), axis=2)
            assert err.max() < 1.0, (p["name"], cam, err.max())


@pytest.mark.parametrize("args, match", [
    (["--supersample", "3"], "--supersample: expected two comma-separated numbers like 1,2, got '3'"),
    (["--distance-m", "2,1"], "--distance-m: expected 0 < MIN <= MAX metres, got 2,1"),
    (["--corner-frac", "1.5"], "--corner-frac: expected a share between 0 and 1, got 1.5"),
    (["--wire-profile", "flat", "--ir-agc", "90,10"], "ir_agc_percentiles must be 0 <= low < high <= 100"),
])
def test_rig_render_refuses_bad_render_options_with_one_line_and_exit_2(tmp_path, capsys, args, match):
    from wisar.cli import main

    code = main(["rig", "render", str(tmp_path / "out"), "--pairs", "1"] + args)
    err = [line for line in capsys.readouterr().err.strip().splitlines() if "error" in line]
    assert code == 2 and len(err) == 1 and match in err[0]
    assert not (tmp_path / "out" / "truth.json").exists()


@pytest.mark.slow
def test_rig_render_cli_writes_a_wide_lens_corner_set_with_its_options(tmp_path, capsys):
    import json

    from wisar.cli import main

    out = tmp_path / "wide"
    code = main(["rig", "render", str(out), "--pairs", "1", "--mount", "widest", "--rows", "5", "--cols", "6",
                 "--spacing-m", "0.08", "--distance-m", "0.6,1.2", "--corner-frac", "1", "--supersample", "2,2",
                 "--wire-profile", "gaussian", "--noise-scale", "0.5", "--wire-extension", "1.0"])
    assert code == 0
    truth = json.loads((out / "truth.json").read_text())
    assert truth["mount"]["visible"]["K"][0][0] == pytest.approx(416.0)
    assert truth["render"]["wire_profile"] == "gaussian" and truth["render"]["supersample_visible"] == 2
    assert truth["rig"]["wire_extension_m"] == pytest.approx(0.08) and truth["poses"]["corner_frac"] == 1.0


def test_rig_plane_refinement_of_an_image_without_wires_converges_nowhere():
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    pts, conv = refine_in_rig_plane(np.zeros((480, 640), np.float32), K, np.zeros(5), np.zeros(3),
                                    np.array([-0.3, -0.2, 1.5]), rows=5, cols=6, spacing_m=0.1,
                                    refine=RefineOptions())
    assert pts.shape == (5, 6, 2) and not conv.any()


def _plane_wire_pixels(rows, cols, spacing_m, scale, offsets_h_px, offsets_v_px, sigma_px=0.8):
    """Pixels (a 1-px grid on the rig plane) of wires y = i s + p_i(x), x = j s + q_j(y) with Gaussian
    weights; the polynomials' coefficients are given in pixels (per power of x / span - 0.5)."""
    span_u, span_v = (cols - 1) * spacing_m, (rows - 1) * spacing_m

    def p(i, X):
        return i * spacing_m + sum(c * (X / span_u - 0.5) ** d for d, c in enumerate(offsets_h_px[i])) / scale

    def q(j, Y):
        return j * spacing_m + sum(c * (Y / span_v - 0.5) ** d for d, c in enumerate(offsets_v_px[j])) / scale

    ys, xs = np.mgrid[-0.5 * spacing_m:span_v + 0.5 * spacing_m:1 / scale,
                      -0.5 * spacing_m:span_u + 0.5 * spacing_m:1 / scale]
    X, Y = xs.ravel(), ys.ravel()
    w = (sum(np.exp(-((Y - p(i, X)) * scale) ** 2 / (2 * sigma_px ** 2)) for i in range(rows))
         + sum(np.exp(-((X - q(j, Y)) * scale) ** 2 / (2 * sigma_px ** 2)) for j in range(cols)))
    keep = w > 1e-4
    pool = [(np.flatnonzero(keep), X[keep], Y[keep], w[keep], np.full(int(keep.sum()), scale))]
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    cx, cy = jj * spacing_m + 0.0, ii * spacing_m + 0.0
    for _ in range(50):  # the true crossings, by fixed-point steps
        cy = np.array([[p(i, cx[i, j]) for j in range(cols)] for i in range(rows)])
        cx = np.array([[q(j, cy[i, j]) for j in range(cols)] for i in range(rows)])
    return pool, np.stack([jj * spacing_m, ii * spacing_m], axis=-1).astype(float), np.stack([cx, cy], axis=-1)


@pytest.mark.parametrize("degree", [1, 2])
def test_whole_wire_fit_finds_the_crossings_of_straight_and_bent_wires_from_a_start_pixels_off(degree):
    from stimuli.calibration.iterative import _whole_wire_crossings

    rows, cols, s, k = 4, 5, 0.1, 300.0  # 300 image pixels per metre on the rig
    rng = np.random.default_rng(5)
    oh, ov = rng.uniform(-2, 2, (rows, degree + 1)), rng.uniform(-2, 2, (cols, degree + 1))
    pool, start, true = _plane_wire_pixels(rows, cols, s, k, oh, ov)
    assert np.linalg.norm(start - true, axis=2).max() * k > 2.0
    got = _whole_wire_crossings(pool, start, np.ones((rows, cols), bool), rows=rows, cols=cols, spacing_m=s,
                                band_px=3.0, degree=degree, max_iter=30, tol_px=1e-6)
    # measured 0.034 px (straight) and 0.025 px (bent): the E step's share of the pixels where two
    # tilted wires overlap, as in the thesis' per-crossing E-M
    assert np.linalg.norm(got - true, axis=2).max() * k < 0.05


@pytest.fixture(scope="module")
def mount_a_set(unseen_rig_set):
    # benchmarks/calibration.py --mount a, seed 0 (the same render settings)
    return unseen_rig_set(mount="a", pairs=16, seed=0, noise_scale=1.4, visible_gain=0.8)


def _ir_pose(truth, p):
    R, t = np.array(p["rig_to_visible"]["R"]), np.array(p["rig_to_visible"]["t_m"])
    Rm, tm = np.array(truth["mount"]["R_ir_to_visible"]), np.array(truth["mount"]["t_ir_to_visible_m"])
    return cv2.Rodrigues(Rm.T @ R)[0].ravel(), Rm.T @ (t - tm)


def test_whole_wires_place_the_ir_crossings_closer_to_the_truth_than_windows_round_each_crossing(mount_a_set):
    from stimuli.calibration.iterative import IterativeOptions

    folder, truth = mount_a_set
    m = truth["mount"]["ir"]
    K, dist = np.array(m["K"]), np.array(m["dist"])
    err = {0: [], 1: []}
    for p in truth["pairs"][:4]:
        weights = wire_weights(to_grey(cv2.imread(str(folder / f"{p['name']}_ir.png"))), "bright")
        rvec, tvec = _ir_pose(truth, p)
        for degree in err:
            pts, conv = refine_in_rig_plane(weights, K, dist, rvec, tvec, rows=7, cols=9, spacing_m=0.1,
                                            refine=RefineOptions(band_px=1.75), capture=False,
                                            opts=IterativeOptions(wire_degree=degree))
            assert conv.mean() > 0.9
            err[degree].append(np.linalg.norm(pts - np.array(p["points_ir"]).reshape(7, 9, 2), axis=2)[conv])
    rms = {d: float(np.sqrt(np.mean(np.concatenate(e) ** 2))) for d, e in err.items()}
    # through the true model: the whole wires average the noise of a whole wire's pixels
    assert rms[1] < 0.8 * rms[0] and rms[1] < 0.08, rms  # measured 0.069 and 0.107 px


@pytest.mark.slow
def test_mount_a_ir_crossings_meet_the_target_with_whole_wires(mount_a_set):
    from stimuli.calibration.iterative import IterativeOptions

    folder, truth = mount_a_set
    result = calibrate_folder(folder, rows=7, cols=9, spacing_m=0.1, show_progress=False,
                              options=CalibrationOptions(iterative=IterativeOptions(wire_degree=3)))
    cal, m = result.calibration, truth["mount"]
    assert cal.extra["wire_degree"] == 3 and sum(p.used for p in result.pairs) >= 15
    # IR: 0.105 px with the per-crossing windows alone (wire_degree=0) on this set
    assert_cameras_meet_the_targets(result, truth, rows=7, cols=9)
    W_err = w_error_px(cal.W_ir_to_visible, np.array(m["W_ir_to_visible"]), size=tuple(m["ir"]["image_size"]))
    assert W_err.max() <= 0.3


def _striped_rig_image(columns, *, seed=4):
    """A 240 x 320 IR-like rig image: a shaded background, bright Gaussian wires every 26 px (vertical ones
    tilted 2 degrees, so a wire runs down nearly one column), pixel noise, plus ``columns`` (320,) added to
    each column, grey levels."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:240, 0:320].astype(np.float64)
    img = 40 + 0.05 * xx + 0.03 * yy + cv2.GaussianBlur(rng.normal(0, 40, (240, 320)), (0, 0), 15)
    for x0 in np.arange(30, 300, 26):
        img += 100 * np.exp(-((xx - x0 - np.tan(np.radians(2)) * (yy - 120)) ** 2) / (2 * 1.0 ** 2)) * (yy > 20) * (yy < 220)
    for y0 in np.arange(30, 220, 26):
        img += 100 * np.exp(-((yy - y0) ** 2) / (2 * 1.0 ** 2)) * (xx > 20) * (xx < 300)
    return (img + rng.normal(0, 4, img.shape) + columns[None, :]).astype(np.float32)


def _across_columns_high_pass(v):
    """What of a column pattern (320,) moves a wire: the pattern minus its Gaussian smoothing over 3 columns."""
    return (v - cv2.GaussianBlur(v.reshape(1, -1).astype(np.float64), (0, 0), sigmaX=3, sigmaY=1e-3).ravel())[10:-10]


def test_column_offsets_of_an_ir_sensor_are_recovered_from_the_background_between_the_wires():
    from stimuli.calibration.extract import remove_line_offsets

    rng = np.random.default_rng(7)
    columns = rng.normal(0, 3.5, 320)  # the renderer's column pattern at Mount A's noise, in grey levels
    img = _striped_rig_image(columns)
    est = np.median(img - remove_line_offsets(img, wire_weights(img, "bright"), axes=(0,)), axis=0)
    # the oracle is the pattern that was added; what a wire feels of it (its change from column to column)
    # is removed to a fifth (measured 0.57 of 2.95 grey levels; a smooth drift left over moves no wire)
    truth = _across_columns_high_pass(columns)
    assert _across_columns_high_pass(est - columns).std() < 0.25 * truth.std()
    # an image without the pattern gets only the estimate's own noise (measured 0.55 grey levels)
    clean = _striped_rig_image(np.zeros(320))
    change = np.median(clean - remove_line_offsets(clean, wire_weights(clean, "bright"), axes=(0,)), axis=0)
    assert _across_columns_high_pass(change).std() < 0.25 * truth.std()


def _centroid_errors_beside_a_warm_patch(weights_of):
    """Error, px, of the weighted centroid across a horizontal wire (Gaussian, sigma 0.9 px, 15 grey levels) lying
    6 px below the centre of a warm patch of the background (60 grey levels, sigma 10 px), 8-bit, at 11
    sub-pixel positions of the wire; the centroid of ``weights_of(image)`` over the 5 rows round the wire."""
    yy, xx = np.mgrid[0:64, 0:64].astype(float)
    out = []
    for y0 in np.linspace(30, 31, 11):
        bg = 120 + 60 * np.exp(-((yy - (y0 - 6)) ** 2 + (xx - 32) ** 2) / (2 * 10.0 ** 2))
        img = np.round(bg + 15 * np.exp(-(yy - y0) ** 2 / (2 * 0.9 ** 2))).astype(np.float32)
        rows = np.arange(int(round(y0)) - 2, int(round(y0)) + 3)
        col = weights_of(img)[rows][:, 24:40]
        out.append(float((col * rows[:, None]).sum() / col.sum() - y0))
    return np.array(out)


def test_a_median_background_moves_a_faint_wire_beside_a_warm_patch_less_than_the_top_hat():
    from stimuli.calibration.extract import wire_weights_median

    top_hat = _centroid_errors_beside_a_warm_patch(lambda g: wire_weights(g, "bright"))
    median = _centroid_errors_beside_a_warm_patch(lambda g: wire_weights_median(g, "bright"))
    # the oracle is where the wire was drawn; the top-hat's opening leaves part of the patch's curvature under
    # the wire and pulls it towards the patch (measured -0.11 px on average, -0.16 px at worst), the median
    # much less (+0.035 px, 0.09 px at worst)
    assert top_hat.mean() < -0.08
    assert abs(median.mean()) < 0.5 * abs(top_hat.mean()) and np.abs(median).max() < 0.75 * np.abs(top_hat).max()
    with pytest.raises(ValueError, match="odd number"):
        wire_weights_median(np.zeros((8, 8), np.float32), "bright", size_px=8)


def _thin_ir_wires_refined_through_the_true_model(image_of):
    """Refine the crossings of one widest-lens IR image of a rig 1.1 m away, drawn by ``image_of(rays, R, t,
    rig, S, f_px)``, through the true camera model; the crossings' error against OpenCV's projection of
    the rig, shape (rows * cols,), pixels."""
    from stimuli.calibration.iterative import IterativeOptions
    from stimuli.synthetic.rig import RigGeometry, _ray_map

    cam = mount_preset("widest").ir
    K, dist = np.asarray(cam.K, float), np.asarray(cam.dist, float)
    rows, cols, s, d = 6, 8, 0.08, 1.1
    rig = RigGeometry(rows=rows, cols=cols, spacing_m=s)
    # tilted, and turned only 0.4 degrees in the image: the wires run close to the pixel columns and rows
    R = cv2.Rodrigues(np.radians([8.0, -5.0, 0.4]))[0]
    t = np.array([0.0, 0.0, d]) - R @ np.array([(cols - 1) * s / 2, (rows - 1) * s / 2, 0.0])
    S = 8
    weights = 100.0 * image_of(_ray_map(cam, S), R, t, rig, S, float(K[0, 0]) / d)
    rvec = cv2.Rodrigues(R)[0].ravel()
    pts, conv = refine_in_rig_plane(weights, K, dist, rvec, t, rows=rows, cols=cols, spacing_m=s,
                                    refine=RefineOptions(band_px=1.75), opts=IterativeOptions(), capture=False)
    grid = np.stack(list(np.meshgrid(np.arange(cols) * s, np.arange(rows) * s)) + [np.zeros((rows, cols))], -1)
    true = cv2.projectPoints(grid.reshape(-1, 3), rvec, t, K, dist)[0].reshape(rows, cols, 2)
    assert conv.all()
    return np.linalg.norm(pts - true, axis=2).ravel()


@pytest.mark.slow  # over 1 s of CPU (CONTRIBUTING: the fast suite)
def test_thin_ir_wires_are_found_to_hundredths_when_the_image_holds_their_sub_pixel_position_not_when_averaged_first():
    from stimuli.synthetic.rig import wire_coverage

    def blur_then_pixels(rays, R, t, rig, S, px_per_m):
        # the renderer, as a lens: a wire 0.55 px wide blurred by the optics (0.85 px) at the sub-pixel
        # resolution, then each pixel's sensor averages its sub-pixels
        return wire_coverage(rays, R, t, rig, supersample=S, wire_width_m=0.55 / px_per_m, profile="flat",
                             psf_sigma_px=0.85)

    def pixels_then_blur(rays, R, t, rig, S, px_per_m):
        # the renderer's order until now: the same wire averaged into the pixels, the pixel image blurred after;
        # where the wire lies inside one pixel, its place in that pixel is gone from the image
        return cv2.GaussianBlur(wire_coverage(rays, R, t, rig, supersample=S, wire_width_m=0.55 / px_per_m,
                                              profile="flat"), (0, 0), 0.85)

    held = _thin_ir_wires_refined_through_the_true_model(blur_then_pixels)
    locked = _thin_ir_wires_refined_through_the_true_model(pixels_then_blur)
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))  # noqa: E731
    # measured 0.041 px RMS (0.083 px at worst; the 1.75 px band cuts the blurred wire's tails unevenly), and
    # 0.157 px RMS (0.37 px at worst) with the sub-pixel place gone (0.053 / 0.150 px RMS before the renderer
    # blurred the wire in closed form rather than its sub-pixel coverage)
    assert rms(held) < 0.07 and held.max() < 0.15
    assert rms(locked) > 2 * rms(held) and locked.max() > 0.2


@pytest.mark.slow
def test_thin_wires_along_the_pixel_rows_refine_without_a_sub_pixel_bias_once_the_band_holds_the_wire_and_the_junctions_are_left_out():
    """A fronto-parallel rig whose horizontal wires run exactly along the pixel rows, 0 to 0.45 px off the
    pixel centres (the same offset at every crossing, so the error does not average out along a wire),
    refined through the true, distortion-free model; the oracle is OpenCV's projection of the rig."""
    from stimuli.calibration.iterative import IterativeOptions
    from stimuli.synthetic.mount import Camera
    from stimuli.synthetic.rig import RigGeometry, _ray_map, wire_coverage

    rows, cols, s = 7, 9, 0.1
    rig = RigGeometry(rows=rows, cols=cols, spacing_m=s)
    grid = np.stack(list(np.meshgrid(np.arange(cols) * s, np.arange(rows) * s)) + [np.zeros((rows, cols))], -1)
    defaults = IterativeOptions()
    # images cut to the rig and 40 px round it (the rig with its wire ends spans x, y 40-400 px in the visible,
    # 50-230 px in the IR): the same sub-pixels on the rig as in 640x480 and 320x240 images, a third less to draw
    for cam_name, f, size, dist_m, width_m, psf, thesis_band, band in (
            ("ir", 382.0, (280, 232), 1.91, 0.004, 0.85, 1.75, defaults.band_ir_px),
            ("visible", 700.0, (448, 368), 1.75, 0.003, 0.45, 1.25, defaults.band_visible_px)):
        K = np.array([[f, 0, size[0] / 2 - 0.5], [0, f, size[1] / 2 - 0.5], [0, 0, 1.0]])
        rays = _ray_map(Camera(image_size=size, K=K, dist=np.zeros(5)), 6)
        err = {"nearer line, thesis band": [], "nearer line, wider band": [], "default": []}
        for phase in (0.0, 0.15, 0.3, 0.45):
            t = np.array([(60 - K[0, 2]) * dist_m / f, (60 + phase - K[1, 2]) * dist_m / f, dist_m])
            weights = 100 * wire_coverage(rays, np.eye(3), t, rig, supersample=6, wire_width_m=width_m,
                                          psf_sigma_px=psf)
            true = cv2.projectPoints(grid.reshape(-1, 3), np.zeros(3), t, K, np.zeros(5))[0].reshape(rows, cols, 2)
            for name, b, exclude in (("nearer line, thesis band", thesis_band, False),
                                     ("nearer line, wider band", band, False), ("default", band, True)):
                pts, conv = refine_in_rig_plane(weights, K, np.zeros(5), np.zeros(3), t, rows=rows, cols=cols,
                                                spacing_m=s, refine=RefineOptions(band_px=b), capture=False,
                                                opts=replace(defaults, exclude_junctions=exclude))
                assert conv.all()
                err[name].append(float(np.sqrt(np.mean(np.sum((pts - true) ** 2, axis=2)))))
        worst = {k: max(v) for k, v in err.items()}
        if cam_name == "visible":
            # measured 0.090 px RMS at worst with the thesis' 1.25 px band (0.3 px off a pixel centre: the band
            # ends just short of the next pixel on one side), 0.010 px with the default band
            assert worst["nearer line, thesis band"] > 0.06 and worst["default"] < 0.02, err
        else:
            # the IR wire is blurred wider: measured 0.050 / 0.063 / 0.032 px at worst and 0.032 / 0.041 /
            # 0.012 px on average; the bright pixels of the crossing wire inside the band carry the error
            assert np.mean(err["default"]) < 0.5 * min(np.mean(err["nearer line, thesis band"]),
                                                        np.mean(err["nearer line, wider band"])), err
            assert worst["default"] < 0.045, err


def test_in_the_whole_wire_rounds_a_crossing_whose_window_holds_no_wire_is_not_taken_from_the_neighbouring_wires():
    """The whole-wire rounds start from the model's prediction instead of a per-crossing E-M in each window;
    a window must still hold pixels of both of its wires. Oracle: OpenCV's projection of the rig."""
    from stimuli.synthetic.mount import Camera
    from stimuli.synthetic.rig import RigGeometry, _ray_map, wire_coverage

    rows, cols, s, f, dist_m = 7, 9, 0.1, 382.0, 1.91
    K = np.array([[f, 0, 159.5], [0, f, 119.5], [0, 0, 1.0]])
    t = np.array([(60.2 - K[0, 2]) * dist_m / f, (60.3 - K[1, 2]) * dist_m / f, dist_m])
    weights = 100 * wire_coverage(_ray_map(Camera(image_size=(320, 240), K=K, dist=np.zeros(5)), 6), np.eye(3), t,
                                  RigGeometry(rows=rows, cols=cols, spacing_m=s), supersample=6, wire_width_m=0.004,
                                  psf_sigma_px=0.85)
    grid = np.stack(list(np.meshgrid(np.arange(cols) * s, np.arange(rows) * s)) + [np.zeros((rows, cols))], -1)
    true = cv2.projectPoints(grid.reshape(-1, 3), np.zeros(3), t, K, np.zeros(5))[0].reshape(rows, cols, 2)
    x, y = np.rint(true[3, 4]).astype(int)
    weights[y - 17:y + 18, x - 17:x + 18] = 0  # the wires around crossing (3, 4) burnt out: its window (16 px) is blank
    pts, conv = refine_in_rig_plane(weights, K, np.zeros(5), np.zeros(3), t, rows=rows, cols=cols, spacing_m=s,
                                    refine=RefineOptions(band_px=2.25), capture=False)
    expected = np.ones((rows, cols), dtype=bool)
    expected[3, 4] = False
    assert np.array_equal(conv, expected)
    err = np.linalg.norm(pts - true, axis=2)[conv]
    # the other crossings, some with a blank stretch of their wires, as where no wire is blank (0.032 px: the
    # sub-pixel bias of the pixel-rows test above at this offset)
    assert err.max() < 0.045, err.max()


def test_every_windows_em_at_once_finds_known_crossings_and_stops_as_one_window_at_a_time():
    from stimuli.calibration.iterative import _em_axis_crossing, _em_axis_crossings

    rng = np.random.default_rng(11)
    truth = [(0.4, -0.3, 0.05, -0.08), (-1.1, 0.7, -0.2, 0.1), (0.0, 0.0, 0.0, 0.0),
             (5.5, 5.5, 0.0, 0.0),   # wires far off the start, outside the window's half size (4 px)
             (0.2, 0.1, 0.03, 0.02)]  # this one left with 3 points on a wire: not converged
    us, vs, ws, ks = [], [], [], []
    for k, (cu, cv, su, sv) in enumerate(truth):
        t = np.linspace(-8, 8, 161)
        n = 3 if k == 4 else t.size  # the u-wire's points (v = cv + su (u - cu)) and the v-wire's
        u = np.concatenate([t[:n], cu + sv * (t - cv)])
        v = np.concatenate([cv + su * (t[:n] - cu), t])
        us += [u]
        vs += [v]
        ws += [rng.uniform(0.5, 2.0, u.size)]
        ks += [np.full(u.size, k)]
    u, v, w, win = (np.concatenate(a) for a in (us, vs, ws, ks))
    half = np.full(len(truth), 4.0)
    c, ok = _em_axis_crossings(u, v, w, win, np.zeros((len(truth), 2)), np.ones(len(truth), bool), band_px=1.5,
                               half_px=half, max_iter=30, tol_px=1e-6)
    assert ok.tolist() == [True, True, True, False, False]
    for k, (cu, cv, _, _) in enumerate(truth[:3]):  # the two noise-free wires cross at (cu, cv)
        np.testing.assert_allclose(c[k], [cu, cv], atol=1e-9)
    for k in range(len(truth)):  # and where the window's own E-M stops, converged or not
        s = win == k
        ck, okk = _em_axis_crossing(u[s], v[s], w[s], np.zeros(2), band_px=1.5, half_px=4.0, max_iter=30,
                                    tol_px=1e-6)
        assert okk == ok[k]
        np.testing.assert_allclose(c[k], ck, atol=1e-9)


def test_a_remembered_ray_map_is_the_computed_one_read_only_and_renders_the_same_rig_images(tmp_path, monkeypatch):
    import stimuli.synthetic.rig as rig_module
    from stimuli.synthetic.mount import Camera
    from tests.helpers.rigsets import RayMapCache

    compute = rig_module._ray_map.compute  # the session's cache (tests/conftest.py) wraps the renderer's own
    cache = RayMapCache(compute, size=2)
    K = np.array([[60.0, 0, 31.5], [0, 60, 23.5], [0, 0, 1]])
    cams = [Camera(image_size=(64, 48), K=K, dist=np.array([d, 0.05, 0, 0, 0])) for d in (-0.3, -0.2, -0.1)]
    first = cache(cams[0], 2)
    assert cache(cams[0], 2) is first and cache.computed == 1
    np.testing.assert_array_equal(first, compute(cams[0], 2))  # the oracle: the renderer's own computation
    assert cache(cams[0], 3).shape == (144, 192, 2) and cache.computed == 2  # the supersampling is part of the key
    with pytest.raises(ValueError, match="read-only"):
        first[0, 0, 0] = 1.0
    cache(cams[1], 2), cache(cams[2], 2)  # two more: the least recently used two are dropped
    assert cache.computed == 4 and cache(cams[0], 2) is not first and cache.computed == 5
    # a rig set rendered with the remembered maps is, byte for byte, the one rendered with the computed maps
    from stimuli.synthetic.rig import DEFAULT_MOUNT

    session = rig_module._ray_map
    maps = session(DEFAULT_MOUNT.visible, 1), session(DEFAULT_MOUNT.ir, 2)  # remembered before the render
    render_rig_set(tmp_path / "remembered", pairs=1, seed=2, supersample_visible=1, supersample_ir=2)
    assert session(DEFAULT_MOUNT.visible, 1) is maps[0] and session(DEFAULT_MOUNT.ir, 2) is maps[1]
    monkeypatch.setattr(rig_module, "_ray_map", compute)
    render_rig_set(tmp_path / "computed", pairs=1, seed=2, supersample_visible=1, supersample_ir=2)
    for cam in ("visible", "ir"):
        assert ((tmp_path / "remembered" / f"pair00_{cam}.png").read_bytes()
                == (tmp_path / "computed" / f"pair00_{cam}.png").read_bytes())
