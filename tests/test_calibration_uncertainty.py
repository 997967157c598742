"""The mount's uncertainty: the jackknife over the pairs (``pipeline.mount_uncertainty``) against the
Monte-Carlo spread of the joint fit on crossings with known noise, and how the summary reports it."""

import cv2
import numpy as np
import pytest

from stimuli.calibration.homography import rotation_angle_deg
from stimuli.calibration.pipeline import (CalibrationResult, PairResult, _joint_refinement, _object_points,
                                          mount_uncertainty)
from stimuli.synthetic.mount import mount_preset
from stimuli.synthetic.rig import PoseRange, RigGeometry, sample_pose
from wisar_common.formats.calibration import Calibration, CameraCalibration


def _noisy_pairs(rng, mount, poses, obj, rows, cols, sigma_vis, sigma_ir):
    """Pairs whose crossings are the true projections plus independent Gaussian noise (pixels per axis)."""
    pairs = []
    for k, pose in enumerate(poses):
        p = PairResult(name=f"p{k}", visible_path=None, ir_path=None, used=True)
        pts_vis = obj @ pose["R"].T + pose["t_m"]
        for cam, pts, sigma in (("visible", pts_vis, sigma_vis),
                                ("ir", mount.visible_to_ir_points(pts_vis), sigma_ir)):
            c = getattr(mount, cam)
            img = cv2.projectPoints(np.ascontiguousarray(pts, np.float64).reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                    c.K, c.dist)[0].reshape(rows, cols, 2)
            setattr(p, f"refined_{cam}", img + rng.normal(0, sigma, img.shape))
            setattr(p, f"valid_{cam}", np.ones((rows, cols), dtype=bool))
        pairs.append(p)
    return pairs


@pytest.mark.slow
def test_the_jackknife_standard_errors_of_rotation_and_w_match_their_monte_carlo_spread():
    """Mount A's cameras, 10 rig poses, crossings with 0.02 px (visible) and 0.04 px (IR) of independent
    noise: over 30 noise draws the mean jackknife standard error is close to the spread the draws actually
    show (the oracle), for the rotation and for W at worst over the IR image."""
    rows, cols, s = 7, 9, 0.1
    mount = mount_preset("a")
    rng = np.random.default_rng(12)
    poses = [sample_pose(rng, mount, RigGeometry(rows=rows, cols=cols, spacing_m=s),
                         PoseRange(distance_m=(1.0, 2.2), corner_frac=0.4)) for _ in range(10)]
    obj = _object_points(rows, cols, s)
    sizes = {"visible": mount.visible.image_size, "ir": mount.ir.image_size}
    xs, ys = np.meshgrid(np.linspace(0, sizes["ir"][0] - 1, 17), np.linspace(0, sizes["ir"][1] - 1, 13))
    P = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    rvecs, maps, rot_se, w_se = [], [], [], []
    for _ in range(30):
        pairs = _noisy_pairs(rng, mount, poses, obj, rows, cols, 0.02, 0.04)
        R, K_v, d_v, K_i, d_i, *_ = _joint_refinement(pairs, obj, mount.visible.K, mount.visible.dist,
                                                      mount.ir.K, mount.ir.dist, sizes)
        unc = mount_uncertainty(pairs, obj, sizes, R, K_v, d_v, K_i, d_i)
        assert unc["pairs"] == 10 and unc["method"] == "jackknife over the pairs used"
        rvecs.append(np.degrees(cv2.Rodrigues(R @ mount.R_ir_to_visible.T)[0].ravel()))
        q = K_v @ R @ np.linalg.inv(K_i) @ P
        maps.append(q[:2] / q[2])
        rot_se.append(unc["jackknife_rotation_se_deg"])  # the jackknife itself, before the small-sample factor
        w_se.append(unc["jackknife_W_se_px"])
    mc_rot = float(np.sqrt(np.sum(np.var(rvecs, axis=0))))
    mc_w = float(np.sqrt(np.sum(np.var(maps, axis=0), axis=0)).max())
    print("jackknife / Monte Carlo: rotation", np.mean(rot_se) / mc_rot, "W", np.mean(w_se) / mc_w)
    assert 0.7 < np.mean(rot_se) / mc_rot < 1.4, (np.mean(rot_se), mc_rot)
    # the jackknife errs on the safe side for W (measured 1.44: 1.26 per point of the grid, and the largest
    # of a noisy field is larger still); a mistake in its factor (n - 1) / n or a missing square root is
    # off by 3 or more
    assert 0.8 < np.mean(w_se) / mc_w < 1.7, (np.mean(w_se), mc_w)


def test_the_thesis_mount_method_takes_its_uncertainty_from_the_other_pairs_rotations():
    """With the cameras fixed the jackknife of the mean rotation is the spread of the pairs' rotations over
    sqrt(n) (the textbook standard error of a mean, the oracle here)."""
    rng = np.random.default_rng(4)
    base = cv2.Rodrigues(np.radians([1.0, -2.0, 0.5]))[0]
    pairs = []
    for k in range(12):
        p = PairResult(name=f"p{k}", visible_path=None, ir_path=None, used=True)
        p.rotation = cv2.Rodrigues(np.radians(rng.normal(0, 0.05, 3)))[0] @ base
        pairs.append(p)
    K = np.array([[400.0, 0, 160], [0, 400, 120], [0, 0, 1]])
    R = cv2.Rodrigues(np.mean([cv2.Rodrigues(p.rotation @ base.T)[0].ravel() for p in pairs], axis=0))[0] @ base
    unc = mount_uncertainty(pairs, np.zeros((1, 3)), {"visible": (320, 240), "ir": (320, 240)}, R, K, np.zeros(5),
                            K, np.zeros(5), method="thesis")
    devs = np.degrees([cv2.Rodrigues(p.rotation @ base.T)[0].ravel() for p in pairs])
    expected = np.sqrt(np.sum(np.var(devs, axis=0, ddof=1)) / len(pairs))
    assert unc["jackknife_rotation_se_deg"] == pytest.approx(expected, rel=0.02)
    # reported: times t(0.975, 11) / z(0.975) = 2.2010 / 1.9600 (the tables' values), so that 2 reported
    # standard errors hold 95 % with 12 pairs
    assert unc["small_sample_factor"] == pytest.approx(2.2010 / 1.9600, abs=1e-4)
    assert unc["rotation_se_deg"] == pytest.approx(2.2010 / 1.9600 * expected, rel=0.02)
    assert "ir_principal_point_se_px" not in unc  # the cameras are not refitted
    assert rotation_angle_deg(R @ base.T) < 0.1


def _result(w_se_px, warn_px, pairs=16):
    cam = CameraCalibration(image_size=(320, 240), K=np.array([[400.0, 0, 160], [0, 400, 120], [0, 0, 1]]),
                            dist=np.zeros(5), rms_px=0.04)
    cal = Calibration(visible=cam, ir=cam, R_ir_to_visible=np.eye(3), W_ir_to_visible=np.eye(3),
                      extra={"mount_method": "thesis",
                             "mount_uncertainty": {"method": "jackknife over the pairs used", "pairs": pairs,
                                                   "rotation_se_deg": 0.034, "W_se_px": w_se_px,
                                                   "ir_principal_point_se_px": [0.16, 0.15]}})
    return CalibrationResult(calibration=cal, pairs=[], rotation_spread_deg={"rms": 0.0, "max": 0.0},
                             w_uncertainty_warn_px=warn_px)


def test_the_summary_gives_the_uncertainty_and_warns_with_the_pairs_that_would_bring_w_under_the_limit():
    text = _result(0.30, 0.15).summary()
    assert ("uncertainty (jackknife over the 16 pairs used): mount rotation +/- 0.034 deg, W +/- 0.30 px" in text
            and "IR principal point +/- 0.16 px" in text)
    # 16 x (0.30 / 0.15)^2 = 64 pairs
    assert "W is uncertain by more than 0.15 px: about 64 pairs would bring it there" in text
    quiet = _result(0.12, 0.15).summary()
    assert "W +/- 0.12 px" in quiet and "uncertain by more than" not in quiet
    assert "uncertain by more than" not in _result(0.30, 0.0).summary()  # 0 turns the warning off


def test_the_advice_gives_the_pairs_needed_and_where_to_put_the_rig_for_each_figure_over_its_target():
    from stimuli.calibration.pipeline import uncertainty_advice

    unc = {"method": "jackknife over the pairs used", "pairs": 16, "rotation_se_deg": 0.05, "W_se_px": 0.30,
           "W_se_worst_at_ir_px": [5.0, 230.0],
           "coverage": {"ir_image_size": [320, 240], "ir_parts_without_crossings": ["top-right corner"],
                        "distance_m": [1.04, 2.13]}}
    w, rot = uncertainty_advice(unc, w_warn_px=0.15, rotation_warn_deg=0.025)
    # 16 x (0.30 / 0.15)^2 = 64 pairs, 48 more; 16 x (0.05 / 0.025)^2 = 64 as well
    assert w.startswith("W is uncertain by more than 0.15 px: about 64 pairs would bring it there")
    assert "48 more than the 16 used" in w
    assert "bottom-left corner (where W is least certain)" in w and "top-right corner (no crossing there yet)" in w
    assert "at 1.0-2.1 m as the pairs used" in w
    assert rot.startswith("The mount rotation is uncertain by more than 0.025 deg: about 64 pairs")
    assert uncertainty_advice(unc, w_warn_px=0.35, rotation_warn_deg=0.0) == []  # within target, or off
    assert uncertainty_advice({"method": "not estimated", "pairs": 3}, w_warn_px=0.15, rotation_warn_deg=0.025) == []


def test_pair_coverage_counts_the_ir_crossings_per_ninth_of_the_image_and_the_rig_distances():
    from stimuli.calibration.pipeline import pair_coverage

    obj = np.array([[0.0, 0, 0], [0.2, 0, 0], [0, 0.2, 0], [0.2, 0.2, 0]])  # centre (0.1, 0.1, 0)
    p = PairResult(name="p", visible_path=None, ir_path=None, used=True)
    p.refined_ir = np.array([[[10.0, 10.0], [300.0, 10.0]], [[160.0, 120.0], [319.0, 239.0]]])
    p.valid_ir = np.array([[True, True], [True, False]])
    p.poses["visible"] = (np.zeros(3), np.array([-0.1, -0.1, 1.5]))  # the centre 1.5 m straight ahead
    cov = pair_coverage([p], obj, (320, 240))
    assert cov["ir_crossings_per_part"] == [[1, 0, 1], [0, 1, 0], [0, 0, 0]]  # (319, 239) not valid
    assert cov["distance_m"] == [1.5, 1.5]
    assert cov["ir_parts_without_crossings"] == ["top edge", "left edge", "right edge", "bottom-left corner",
                                                 "bottom edge", "bottom-right corner"]


@pytest.mark.parametrize("dof", [3, 4, 9, 15, 19, 29, 200])
def test_the_small_sample_factors_t_quantile_is_scipys(dof):
    """The expansion of Student's t quantile (Abramowitz and Stegun 26.7.5) against scipy's exact one: within
    0.15 % at 3 degrees of freedom (the fewest the jackknife allows: 4 pairs), 1e-6 from 15 on."""
    from scipy.stats import t

    from stimuli.calibration.pipeline import student_t_975

    assert student_t_975(dof) == pytest.approx(t.ppf(0.975, dof), rel=1.5e-3 if dof < 15 else 1e-6)
