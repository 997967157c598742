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
