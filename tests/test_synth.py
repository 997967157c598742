"""The synthetic winter flyovers: the set's structure, and ground truth checked on rendered frames."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from stimuli.stimulus_set import load_set, load_targets
from stimuli.synthetic.flyover import (DEFAULT_PLANS, FPS, STUDY_THRESHOLD, FlyoverScene,
                                       calibration_from_mount, make_synthetic_set)
from stimuli.synthetic.mount import DEFAULT_MOUNT
from stimuli.synthetic.sensors import GroundProjector, IRSensor
from stimuli.synthetic.terrain import VARIANTS
from stimuli.video import count_frames, iter_frames
from tests.helpers.synth import SHORT_DURATION_S, SHORT_SEED

PLAN = {p.video_id: p for p in DEFAULT_PLANS}


@pytest.fixture(scope="module")
def set_root(short_synth_set):
    return short_synth_set


@pytest.fixture(scope="module")
def all_targets(set_root):
    s = load_set(set_root)
    return {v.id: load_targets(v.targets) for v in s.videos}


def test_default_set_has_the_studys_videos_and_15_targets(set_root, all_targets):
    s = load_set(set_root)
    assert sorted(v.number for v in s.study_videos) == list(range(1, 9))
    assert len(s.training_videos) == 2
    study = pd.concat([all_targets[v.id] for v in s.study_videos])
    per_target = study.groupby("target_id")["kind"].first()
    assert len(per_target) == 15
    assert (per_target == "person").sum() == 8 and (per_target == "circle").sum() == 7
    # every kind of the thesis, some needing the visible video and some the IR
    assert set(study["variant"]) == set(VARIANTS)
    assert {"visible", "ir", "both"} == set(study["detectable_in"])
    for v in s.training_videos:  # training videos show the same kinds
        assert set(all_targets[v.id]["kind"]) == {"person", "circle"}


def test_every_planned_target_appears_even_in_a_3_s_video(set_root, all_targets):
    truth = json.loads((set_root / "truth.json").read_text())
    for vid, plan in PLAN.items():
        assert all_targets[vid]["target_id"].nunique() == len(plan.targets), vid
        for t in truth["videos"][vid]["targets"]:
            assert t["frames_in_view"] > 0, (vid, t["target_id"])
    assert truth["duration_s"] == SHORT_DURATION_S


def test_video_4_person_is_in_view_about_two_thirds_of_a_second(all_targets):
    t = all_targets["v4"]
    person = t[t["kind"] == "person"]
    frames = np.sort(person["frame"].to_numpy())
    assert 16 <= len(frames) <= 24  # 2/3 s at 30 fps = 20 frames
    assert np.all(np.diff(frames) == 1)  # one uninterrupted appearance


def test_video_5_cold_person_and_a_red_circle_share_frames(all_targets):
    t = all_targets["v5"]
    person = t[t["kind"] == "person"]
    circle = t[t["kind"] == "circle"]
    assert set(person["variant"]) == {"dark_cold"}
    shared = set(person["frame"]) & set(circle["frame"])
    assert len(shared) == circle["frame"].nunique()  # the circle appears only while the person is in view
    assert circle["frame"].nunique() < person["frame"].nunique() / 2  # ... and quickly


def test_decoder_reads_back_the_declared_frame_count(set_root):
    s = load_set(set_root)
    v = s.video("v1")
    assert count_frames(v.visible) == v.frames == count_frames(v.ir) == round(SHORT_DURATION_S * FPS)


@pytest.mark.slow
def test_same_seed_gives_the_same_video_and_another_seed_does_not():
    plan = PLAN["v2"]
    a = FlyoverScene.build(plan, seed=11, duration_s=3)
    b = FlyoverScene.build(plan, seed=11, duration_s=3)
    c = FlyoverScene.build(plan, seed=12, duration_s=3)
    pd.testing.assert_frame_equal(a.target_rows(), b.target_rows())
    fa, fb, fc = (next(x.frames()) for x in (a, b, c))
    assert np.array_equal(fa[1], fb[1]) and np.array_equal(fa[2], fb[2])
    assert not np.array_equal(fa[1], fc[1])


def _map_visible_to_ir(points_vis: np.ndarray, cal) -> np.ndarray:
    """Visible (distorted) pixels -> IR (distorted) pixels through the calibration (W at infinity)."""
    und = cv2.undistortPoints(points_vis.reshape(-1, 1, 2).astype(np.float64), cal.visible.K, cal.visible.dist,
                              P=cal.visible.K).reshape(-1, 2)
    ir_und = cv2.perspectiveTransform(und.reshape(-1, 1, 2), np.linalg.inv(cal.W_ir_to_visible)).reshape(-1, 2)
    rays = cv2.undistortPoints(ir_und.reshape(-1, 1, 2), cal.ir.K, np.zeros(5)).reshape(-1, 2)
    pts = np.column_stack([rays, np.ones(len(rays))])
    img, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), cal.ir.K, cal.ir.dist)
    return img.reshape(-1, 2)


@pytest.mark.slow
@pytest.mark.parametrize("video_id", ["t1", "t2"])  # together: all five variants
def test_boxes_hold_the_targets_and_ir_heat_matches_hot_and_cold(video_id):
    """On frames rendered with and without the targets: each row's box holds every pixel the target
    changes in the visible frame, and, mapped into IR through the calibration, a hot target is above the
    study threshold there and a cold one is not."""
    plan = PLAN[video_id]
    with_t = FlyoverScene.build(plan, seed=SHORT_SEED, duration_s=3)
    without = FlyoverScene.build(plan, seed=SHORT_SEED, duration_s=3, include_targets=False)
    rows = with_t.target_rows()
    by_frame = rows.groupby("frame").indices
    hot = {t.target_id: t.traits.hot for t in with_t.targets}
    cal = calibration_from_mount(DEFAULT_MOUNT)
    checked = 0
    for (i, vis, ir), (_, vis0, _) in zip(with_t.frames(), without.frames()):
        # same noise in both renderings, so any difference is the target; 1-2 grey levels are the far
        # tails of the optical blur (below the sensor noise, sigma 2.2) and not counted
        changed = np.abs(vis.astype(int) - vis0).max(axis=2) > 2
        idx = by_frame.get(i, [])
        for k in idx:
            x, y, w, h = (int(rows.at[k, c]) for c in "xywh")
            assert changed[y:y + h, x:x + w].sum() >= 4, (i, rows.at[k, "target_id"])  # the target is there
            # outside the box, within 12 px of it, nothing of this target
            ya, xa = max(0, y - 12), max(0, x - 12)
            around = changed[ya:y + h + 12, xa:x + w + 12].copy()
            around[y - ya:y - ya + h, x - xa:x - xa + w] = False
            assert not around.any(), (i, rows.at[k, "target_id"])
            # IR through the mount
            c_ir = _map_visible_to_ir(np.array([[x + w / 2, y + h / 2]]), cal)[0]
            r = int(np.ceil(max(w, h) * cal.ir.K[0, 0] / cal.visible.K[0, 0] / 2)) + 1
            cx, cy = int(round(c_ir[0])), int(round(c_ir[1]))
            peak = int(ir[max(0, cy - r):cy + r + 1, max(0, cx - r):cx + r + 1].max())
            tid = rows.at[k, "target_id"]
            if hot[tid]:
                assert peak > STUDY_THRESHOLD, (i, tid, peak)
            else:
                assert peak <= STUDY_THRESHOLD, (i, tid, peak)
            checked += 1
    assert checked == len(rows) > 0


def test_ir_and_visible_differ_exactly_by_the_mount():
    """Render the same ground (the visible texture, grey) through both cameras: warping the visible view
    into the IR image with the mount's W and distortion models reproduces the IR camera's view."""
    scene = FlyoverScene.build(PLAN["v2"], seed=1, duration_s=3, include_targets=False)
    grey = cv2.cvtColor(scene.ground.visible, cv2.COLOR_BGRA2GRAY)
    A = scene.ground.texture_from_world(ir=False)
    k = 40
    vis_view = GroundProjector(DEFAULT_MOUNT.visible).render(grey, A, scene.poses.R_world_to_visible[k],
                                                             scene.poses.t_world_to_visible_m[k])
    R_ir, t_ir = scene.poses.for_ir(DEFAULT_MOUNT)
    ir_view = GroundProjector(DEFAULT_MOUNT.ir).render(grey, A, R_ir[k], t_ir[k]).astype(np.float32)
    cal = calibration_from_mount(DEFAULT_MOUNT)
    w, h = DEFAULT_MOUNT.ir.image_size
    # For every IR pixel: undistort, W to the visible undistorted pixel, distort into the visible image.
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    ir_und = cv2.undistortPoints(np.stack([xs.ravel(), ys.ravel()], 1).reshape(-1, 1, 2), cal.ir.K, cal.ir.dist,
                                 P=cal.ir.K, criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 40, 1e-10))

    def warp(W: np.ndarray) -> np.ndarray:
        vis_und = cv2.perspectiveTransform(ir_und, W).reshape(-1, 2)
        rays = np.column_stack([(vis_und - cal.visible.K[:2, 2]) / np.diag(cal.visible.K)[:2], np.ones(len(vis_und))])
        img, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), cal.visible.K, cal.visible.dist)
        m = img.reshape(h, w, 2).astype(np.float32)
        return cv2.remap(vis_view, m, None, cv2.INTER_LINEAR).astype(np.float32)

    core = (slice(20, h - 20), slice(20, w - 20))
    good = warp(cal.W_ir_to_visible)
    shift, _ = cv2.phaseCorrelate(good[core], ir_view[core])
    assert np.hypot(*shift) < 0.25  # pixels
    err_good = np.abs(good[core] - ir_view[core]).mean()
    W_wrong = DEFAULT_MOUNT.visible.K @ np.linalg.inv(DEFAULT_MOUNT.ir.K)  # the mount without its rotation
    err_wrong = np.abs(warp(W_wrong)[core] - ir_view[core]).mean()
    assert err_good < 0.25 * err_wrong


def test_ir_sensor_lags_behind_a_step_and_adapts_its_gain():
    """A hot patch appearing at once reaches its level only over several frames (slower response than the
    visible sensor), and the adaptive gain darkens a fixed patch when a hotter object enters the scene."""
    rng = np.random.default_rng(0)
    sensor = IRSensor(DEFAULT_MOUNT.ir, fps=FPS, rng=rng)
    cold = np.full((240, 320), 60, np.uint8)  # -5 C
    warm = cold.copy()
    warm[100:140, 100:140] = 140  # +15 C
    for _ in range(60):
        sensor.frame(warm)
    steady = float(sensor.frame(warm)[110:130, 110:130].mean())
    sensor2 = IRSensor(DEFAULT_MOUNT.ir, fps=FPS, rng=np.random.default_rng(0))
    for _ in range(60):
        sensor2.frame(cold)
    first = float(sensor2.frame(warm)[110:130, 110:130].mean())
    background = float(sensor2.frame(cold)[10:30, 10:30].mean())
    assert first - background < 0.8 * (steady - background)  # not there in one frame
    # gain: add a much hotter object and wait; the warm patch's grey level drops
    hotter = warm.copy()
    hotter[0:60, 200:320] = 250  # +42 C, a large hot roof
    before = float(sensor.frame(warm)[110:130, 110:130].mean())
    for _ in range(90):
        after_frame = sensor.frame(hotter)
    assert float(after_frame[110:130, 110:130].mean()) < before - 10


def test_decoded_ir_keeps_targets_on_their_side_of_the_threshold(set_root, all_targets):
    """The stored (lossy mp4v) IR video still puts every hot target above 150 and every cold one below."""
    s = load_set(set_root)
    truth = json.loads((set_root / "truth.json").read_text())
    cal = calibration_from_mount(DEFAULT_MOUNT)
    for vid in ("v4", "v5"):
        rows = all_targets[vid]
        hot = {t["target_id"]: t["hot"] for t in truth["videos"][vid]["targets"]}
        by_frame = rows.groupby("frame").indices
        for i, ir in enumerate(iter_frames(s.video(vid).ir, grey=True)):
            for k in by_frame.get(i, []):
                x, y, w, h = (float(rows.at[k, c]) for c in "xywh")
                cx, cy = np.rint(_map_visible_to_ir(np.array([[x + w / 2, y + h / 2]]), cal)[0]).astype(int)
                r = int(np.ceil(max(w, h) * 0.55 / 2)) + 1
                peak = int(ir[max(0, cy - r):cy + r + 1, max(0, cx - r):cx + r + 1].max())
                assert (peak > STUDY_THRESHOLD) == hot[rows.at[k, "target_id"]], (vid, i, peak)


def test_synth_refuses_a_non_empty_folder_and_a_bad_duration(tmp_path):
    from wisar_common.errors import InputError

    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        make_synthetic_set(tmp_path / "x", duration_s=3, show_progress=False)
    with pytest.raises(InputError, match="duration"):
        make_synthetic_set(tmp_path / "y", duration_s=1.0, show_progress=False)
    from wisar.cli import main
    assert main(["synth", str(tmp_path / "z"), "--duration-s", "0.5"]) == 2


@pytest.mark.slow
def test_set_without_calibration_argument_is_calibrated_from_rendered_rig_images(tmp_path):
    """calibration=None renders rig images of the same mount and calibrates them; the resulting W maps
    IR pixels onto the visible pixels the true mount gives (within half a visible pixel)."""
    from wisar_common.formats.calibration import load_calibration
    from stimuli.check import check_set

    root = make_synthetic_set(tmp_path / "set", seed=2, duration_s=3, show_progress=False, workers=1,
                              plans=(PLAN["v1"], PLAN["t1"]))
    cal = load_calibration(root / "calibration.json")
    assert cal.pairs and all("name" in p for p in cal.pairs)  # made by the calibration, not copied
    grid = np.array([[x, y] for x in range(20, 320, 40) for y in range(20, 240, 40)], float).reshape(-1, 1, 2)
    got = cv2.perspectiveTransform(grid, cal.W_ir_to_visible)
    want = cv2.perspectiveTransform(grid, DEFAULT_MOUNT.W_ir_to_visible)
    assert np.abs(got - want).max() < 0.5
    # a 2-video set is not a usable study set: check says why (numbers 2-8 missing), nothing else
    problems = check_set(root)
    assert len(problems) == 1 and "missing" in problems[0].message


def test_projectors_of_one_camera_share_its_read_only_rays_which_are_opencvs_undistorted_pixels():
    # every video of a set renders through the same two cameras: their rays are computed once per process
    import dataclasses

    from stimuli.synthetic import sensors

    cam = DEFAULT_MOUNT.ir
    a, b = GroundProjector(cam), GroundProjector(dataclasses.replace(cam, K=cam.K.copy(), dist=cam.dist.copy()))
    assert a._rays is b._rays and not a._rays.flags.writeable
    w, h = cam.image_size
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    want = cv2.undistortPoints(np.stack([xs.ravel(), ys.ravel()], 1).reshape(-1, 1, 2), cam.K, cam.dist,
                               criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 40, 1e-10))
    assert np.array_equal(a._rays, want)
    # another lens is another entry, not the first camera's rays
    other = dataclasses.replace(cam, dist=cam.dist * 0.5)
    c = GroundProjector(other)
    assert c._rays is not a._rays and not np.array_equal(c._rays, a._rays)
    assert len(sensors._RAYS) <= 4
