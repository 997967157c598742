"""The contracts between stages: calibration.json, manifest.json, targets CSV, and the mount truth."""

import json

import cv2
import numpy as np
import pytest

from wisar_common.formats.calibration import (Calibration, CameraCalibration, calibration_from_dict, load_calibration, save_calibration)
from wisar_common.errors import InputError
from stimuli.stimulus_set import TARGET_COLUMNS, load_set, load_targets, parse_manifest
from stimuli.synthetic.mount import DEFAULT_MOUNT, rotation_from_euler_deg


def _truth_calibration() -> Calibration:
    m = DEFAULT_MOUNT
    return Calibration(
        visible=CameraCalibration(m.visible.image_size, m.visible.K, m.visible.dist, 0.05),
        ir=CameraCalibration(m.ir.image_size, m.ir.K, m.ir.dist, 0.07),
        R_ir_to_visible=m.R_ir_to_visible, W_ir_to_visible=m.W_ir_to_visible,
        rig={"rows": 7, "cols": 9, "spacing_m": 0.1}, pairs=[{"name": "p0", "used": True, "reason": ""}],
        extra={"rotation_spread_deg": 0.01})


def test_mount_W_maps_far_ir_pixels_onto_their_visible_pixels():
    # Oracle: project points 80 m away through both true cameras with OpenCV.
    m = DEFAULT_MOUNT
    rng = np.random.default_rng(0)
    pts_vis = np.c_[rng.uniform(-30, 30, 50), rng.uniform(-20, 20, 50), np.full(50, 1e5)]
    ir_px = cv2.projectPoints(m.visible_to_ir_points(pts_vis).reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                              m.ir.K, None)[0].reshape(-1, 2)
    vis_px = cv2.projectPoints(pts_vis.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), m.visible.K, None)[0].reshape(-1, 2)
    h = np.c_[ir_px, np.ones(50)] @ m.W_ir_to_visible.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], vis_px, atol=1e-3)


def test_rotation_from_euler_is_a_proper_rotation_matching_rodrigues_for_one_axis():
    R = rotation_from_euler_deg(0, 0, 30)
    expected, _ = cv2.Rodrigues(np.array([0, 0, np.deg2rad(30)]))
    np.testing.assert_allclose(R, expected, atol=1e-12)
    R = rotation_from_euler_deg(3, -4, 5)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_calibration_round_trips_through_json_keeping_extra_fields(tmp_path):
    path = tmp_path / "calibration.json"
    save_calibration(_truth_calibration(), path)
    data = json.loads(path.read_text())
    assert data["format"] == "wisar-calibration/1" and data["rotation_spread_deg"] == 0.01
    back = load_calibration(path)
    np.testing.assert_allclose(back.W_ir_to_visible, DEFAULT_MOUNT.W_ir_to_visible)
    np.testing.assert_allclose(back.ir.dist, DEFAULT_MOUNT.ir.dist)
    assert back.visible.image_size == (640, 480) and back.pairs[0]["name"] == "p0"


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["visible"].pop("K"), r"'visible\.K': missing; expected a numeric array of shape \(3, 3\)"),
    (lambda d: d["ir"].__setitem__("image_size", [320]), r"'ir\.image_size' must be \[width, height\]"),
    (lambda d: d.__setitem__("R_ir_to_visible", np.diag([1, 1, -1]).tolist()), "not a proper rotation"),
    (lambda d: d.__setitem__("W_ir_to_visible", np.zeros((3, 3)).tolist()), "not invertible"),
    (lambda d: d["visible"].__setitem__("dist", [0.1, 0.2, 0.3]), r"'visible\.dist' must be OpenCV distortion"),
])
def test_bad_calibration_fields_are_named(mutate, message):
    data = _truth_calibration().to_dict()
    mutate(data)
    with pytest.raises(InputError, match=message):
        calibration_from_dict(data, source="cal.json")


def _write_set(root, videos):
    root.mkdir(exist_ok=True)
    (root / "manifest.json").write_text(json.dumps(
        {"format": "wisar-stimuli/1", "name": "t", "calibration": "calibration.json", "videos": videos}))


def _video(i, role="study"):
    return {"id": f"v{i}", "role": role, "number": i if role == "study" else None, "visible": f"v{i}_vis.mp4",
            "ir": f"v{i}_ir.mp4", "fps": 30.0, "frames": 90, "targets": f"v{i}.csv"}


def test_a_well_formed_manifest_loads_with_absolute_paths(tmp_path):
    _write_set(tmp_path / "s", [_video(i) for i in (2, 1)] + [_video(9, "training")])
    s = load_set(tmp_path / "s")
    assert [v.id for v in s.study_videos] == ["v1", "v2"]
    assert [v.id for v in s.training_videos] == ["v9"]
    assert s.video("v2").visible == (tmp_path / "s" / "v2_vis.mp4").resolve()
    assert s.video("v1").duration_s == pytest.approx(3.0)
    with pytest.raises(InputError, match="no video with id 'v7'"):
        s.video("v7")


def test_manifest_problems_are_all_listed_naming_the_field(tmp_path):
    bad = _video(1)
    bad.update(number=9, fps=-1)
    dup = _video(2)
    dup["id"] = "v1"
    _write_set(tmp_path / "s", [bad, dup, _video(3)])
    _, problems = parse_manifest(tmp_path / "s")
    text = "\n".join(problems)
    assert "videos[0] (v1).number' must be an integer 1-8" in text
    assert "videos[0] (v1).fps' must be a positive number" in text
    assert "videos[1].id' 'v1' is used twice" in text
    assert "at least one training video" in text
    with pytest.raises(InputError):
        load_set(tmp_path / "s")


def test_manifest_of_another_version_is_refused(tmp_path):
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "wisar-stimuli/0"}))
    with pytest.raises(InputError, match="regenerate it with this version"):
        load_set(tmp_path)


def test_targets_csv_is_parsed_and_bad_values_name_row_and_column(tmp_path):
    good = tmp_path / "t.csv"
    good.write_text(",".join(TARGET_COLUMNS) + "\nP1,person,blanket,ir,12,100.5,80,14,30\n")
    df = load_targets(good)
    assert df.loc[0, "frame"] == 12 and df.loc[0, "x"] == 100.5 and df.loc[0, "kind"] == "person"
    bad = tmp_path / "b.csv"
    bad.write_text(",".join(TARGET_COLUMNS) + "\nP1,person,x,ir,1,1,1,1,1\nC1,square,x,both,2,1,1,1,1\n")
    with pytest.raises(InputError, match=r"row 3, column 'kind'.*'square'"):
        load_targets(bad)
    short = tmp_path / "s.csv"
    short.write_text("target_id,kind\nP1,person\n")
    with pytest.raises(InputError, match="missing columns"):
        load_targets(short)
