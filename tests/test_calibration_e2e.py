"""End to end on rendered rigs: accuracy against truth.json and acceptance of pairs."""

import json

import cv2
import numpy as np
import pytest

from stimuli.calibration.pipeline import CalibrationOptions, calibrate_folder
from wisar_common.formats.calibration import load_calibration
from stimuli.calibration.extract import GridNotFound, detect_grid
from stimuli.calibration.homography import rotation_angle_deg
from stimuli.calibration.refine import refine_grid
from wisar.cli import main
from tests.helpers.calibration import w_error_px


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory, rig_set):
    folder, truth = rig_set(pairs=8, seed=21)
    out = tmp_path_factory.mktemp("cal") / "calibration.json"
    report = out.parent / "report"
    # the command's own result (its summary and pairs), kept as it returns: one calibration, not a second
    # calibrate_folder run beside the command's
    import stimuli.calibration.pipeline as pipeline

    results, calibrate = [], pipeline.calibrate_folder

    def keep(*args, **kwargs):
        results.append(calibrate(*args, **kwargs))
        return results[-1]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pipeline, "calibrate_folder", keep)
        code = main(["calibrate", str(folder), "--out", str(out), "--report", str(report)])
    assert code == 0 and len(results) == 1
    return folder, truth, out, report, results[0]


def _point_errors(result, truth, cam, kind):
    errs = []
    for p, tp in zip(result.pairs, truth["pairs"]):
        assert p.name == tp["name"]
        if p.used:
            true = np.array(tp[f"points_{cam}"]).reshape(7, 9, 2)
            err = np.linalg.norm(getattr(p, f"{kind}_{cam}") - true, axis=2)
            errs.append(err[p.valid_visible & p.valid_ir] if kind == "refined" else err.ravel())
    return np.concatenate(errs)


def test_all_rendered_pairs_are_used(calibrated):
    _, _, _, _, result = calibrated
    assert sum(p.used for p in result.pairs) >= 8 * 0.95


def test_refined_crossings_reach_a_tenth_of_a_pixel_visible_and_0_15_ir(calibrated):
    _, truth, _, _, result = calibrated
    for cam, limit in (("visible", 0.10), ("ir", 0.15)):
        refined = np.sqrt(np.mean(_point_errors(result, truth, cam, "refined") ** 2))
        hough = np.sqrt(np.mean(_point_errors(result, truth, cam, "hough") ** 2))
        assert refined <= limit
        assert hough > 2 * refined  # the refinement is what gets there


def test_intrinsics_match_the_true_cameras(calibrated):
    _, truth, out, _, _ = calibrated
    cal = load_calibration(out)
    for cam, c in (("visible", cal.visible), ("ir", cal.ir)):
        K = np.array(truth["mount"][cam]["K"])
        assert abs(c.K[0, 0] / K[0, 0] - 1) < 0.005 and abs(c.K[1, 1] / K[1, 1] - 1) < 0.005
        assert np.abs(c.K[:2, 2] - K[:2, 2]).max() < 2.0
        assert tuple(c.image_size) == tuple(truth["mount"][cam]["image_size"])


def test_mount_rotation_within_a_tenth_of_a_degree(calibrated):
    _, truth, out, _, _ = calibrated
    cal = load_calibration(out)
    R_true = np.array(truth["mount"]["R_ir_to_visible"])
    assert rotation_angle_deg(cal.R_ir_to_visible @ R_true.T) < 0.1


def test_W_maps_the_whole_ir_image_close_to_the_true_W(calibrated):
    # With a full set (20 pairs) W is within 0.5 visible px (about 0.1-0.3 px, see the benchmark and
    # test_calibration_full_set.py); this set has only 8 pairs, where about 0.6 px is reached.
    _, truth, out, _, _ = calibrated
    cal = load_calibration(out)
    err = w_error_px(cal.W_ir_to_visible, np.array(truth["mount"]["W_ir_to_visible"]))
    assert err.max() < 1.0
    assert np.median(err) < 0.5


def test_thesis_mount_method_agrees_with_the_refined_one(calibrated):
    folder, truth, out, _, _ = calibrated
    refined = load_calibration(out)
    thesis = calibrate_folder(folder, show_progress=False, options=CalibrationOptions(mount_method="thesis"))
    R_true = np.array(truth["mount"]["R_ir_to_visible"])
    assert rotation_angle_deg(thesis.calibration.R_ir_to_visible @ R_true.T) < 0.15
    assert rotation_angle_deg(thesis.calibration.R_ir_to_visible @ refined.R_ir_to_visible.T) < 0.2
    assert thesis.calibration.extra["mount_method"] == "thesis"
    # the decomposition mean alone leaves W a few px off at the IR image border with 8 pairs
    assert w_error_px(thesis.calibration.W_ir_to_visible, np.array(truth["mount"]["W_ir_to_visible"])).max() < 3.0


def test_calibration_json_lists_every_pair_and_the_summary_the_rotation(calibrated):
    folder, truth, out, _, result = calibrated
    data = json.loads(out.read_text())
    assert [p["name"] for p in data["pairs"]] == [p["name"] for p in truth["pairs"]]
    assert all(set(p) >= {"name", "used", "reason"} for p in data["pairs"])
    assert data["rig"] == {"rows": 7, "cols": 9, "spacing_m": 0.1}
    text = result.summary()
    assert "8 used, 0 rejected" in text and "mount rotation" in text and "spread" in text
    assert "RMS" in text


def test_calibration_json_and_the_summary_carry_the_mounts_uncertainty_and_the_truth_lies_within_it(calibrated):
    folder, truth, out, report, result = calibrated
    unc = json.loads(out.read_text())["mount_uncertainty"]
    assert unc["pairs"] == 8 and unc["method"] == "jackknife over the pairs used"
    # every figure's +/-, where the pairs put the rig, and the advice (the same sentences as the summary's)
    assert len(unc["visible_focal_se_pct"]) == 2 and len(unc["ir_focal_se_pct"]) == 2
    assert len(unc["visible_principal_point_se_px"]) == 2 and len(unc["W_se_worst_at_ir_px"]) == 2
    assert sum(map(sum, unc["coverage"]["ir_crossings_per_part"])) == sum(p.valid_ir.sum() for p in result.pairs)
    lo, hi = unc["coverage"]["distance_m"]
    true_d = [p["distance_m"] for p in truth["pairs"]]
    assert abs(lo - min(true_d)) < 0.02 and abs(hi - max(true_d)) < 0.02  # the renderer's distances
    assert all(f"  {t}" in result.summary().splitlines() for t in unc["advice"])
    page = (report / "index.html").read_text()
    assert f"&plusmn; {unc['rotation_se_deg']:.3f} deg" in page and f"&plusmn; {unc['W_se_px']:.2f} px" in page
    assert all(f"href='{p['name']}_grid.png'" in page for p in truth["pairs"])
    assert load_calibration(out).extra["mount_uncertainty"] == unc
    m = truth["mount"]
    cal = result.calibration
    rot_err = rotation_angle_deg(cal.R_ir_to_visible @ np.array(m["R_ir_to_visible"]).T)
    w_err = w_error_px(cal.W_ir_to_visible, np.array(m["W_ir_to_visible"]), size=tuple(m["ir"]["image_size"])).max()
    # the true mount within three standard errors (the oracle: the renderer's truth)
    assert 0 < rot_err < 3 * unc["rotation_se_deg"] and 0 < w_err < 3 * unc["W_se_px"], (rot_err, w_err, unc)
    assert f"mount rotation +/- {unc['rotation_se_deg']:.3f} deg" in result.summary()


@pytest.fixture(scope="module")
def three_pairs(calibrated):
    """The set calibrated on its first three pairs, the other five excluded as ``--exclude`` does."""
    return calibrate_folder(calibrated[0], exclude=("pair03", "pair04", "pair05", "pair06", "pair07"),
                            show_progress=False)


def test_with_three_pairs_the_summary_says_the_uncertainty_needs_four(three_pairs):
    result = three_pairs
    assert result.calibration.extra["mount_uncertainty"] == {
        "method": "not estimated: the jackknife needs 4 pairs or more", "pairs": 3}
    assert "uncertainty: not estimated: the jackknife needs 4 pairs or more (3 used)" in result.summary()


def test_a_leave_one_out_fit_that_opencv_refuses_leaves_the_calibration_standing(calibrated, monkeypatch):
    import stimuli.calibration.pipeline as pipeline

    def refuse(*args, **kwargs):
        raise cv2.error("OpenCV(5.1.0) calibration.cpp:1: error: (-215:Assertion failed) ok in function 'f'")

    monkeypatch.setattr(pipeline, "mount_uncertainty", refuse)
    # four pairs: the fewest the jackknife is tried with
    result = calibrate_folder(calibrated[0], exclude=("pair04", "pair05", "pair06", "pair07"), show_progress=False)
    assert sum(p.used for p in result.pairs) == 4
    assert "uncertainty: not estimated: a leave-one-out fit failed (OpenCV(5.1.0)" in result.summary()


def test_report_has_grid_undistortion_and_checkerboard_figures(calibrated):
    _, truth, _, report, _ = calibrated
    for p in truth["pairs"]:
        for kind in ("grid", "undistort", "checker"):
            img = cv2.imread(str(report / f"{p['name']}_{kind}.png"))
            assert img is not None and img.shape[0] >= 480


def test_excluded_pair_is_listed_as_rejected(three_pairs):
    rec = {p["name"]: p for p in three_pairs.calibration.pairs}
    for name in ("pair03", "pair04", "pair05", "pair06", "pair07"):
        assert rec[name] == {"name": name, "used": False, "reason": "excluded by --exclude"}
    assert sum(p["used"] for p in rec.values()) == 3 and len(rec) == 8


@pytest.mark.parametrize("rows, cols, spacing_m, distance_m, seed", [
    (6, 6, 0.12, None, 31),          # square rig: rows and columns told apart by direction
    (5, 8, 0.1, None, 32),
    (7, 9, 0.1, (2.2, 3.0), 33),     # far rig: about 12 px between IR wires
])
def test_at_least_95_percent_of_images_are_detected_across_sizes_and_poses(rig_set, rows, cols,
                                                                           spacing_m, distance_m, seed):
    folder, truth = rig_set(pairs=4, seed=seed, rows=rows, cols=cols, spacing_m=spacing_m, distance_m=distance_m)
    ok = 0
    total = 0
    for p in truth["pairs"]:
        for cam in ("visible", "ir"):
            total += 1
            img = cv2.imread(str(folder / f"{p['name']}_{cam}.png"), cv2.IMREAD_UNCHANGED)
            try:
                det = detect_grid(img, rows=rows, cols=cols, polarity="auto" if cam == "visible" else "bright")
            except GridNotFound:
                continue
            ref = refine_grid(det.weights, det.points)
            true = np.array(p[f"points_{cam}"]).reshape(rows, cols, 2)
            err = np.linalg.norm(ref.points - true, axis=2)
            if np.median(err) < 0.3:  # found, in the right (i, j) order
                ok += 1
    assert ok >= 0.95 * total
