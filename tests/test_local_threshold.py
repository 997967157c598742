"""The scene-relative threshold (``scene:K:N``, ``local:K`` before issue 25 made it the scene rule): warmer
than its own surround, per pixel (docs/fusion.md).

Outside oracles: synthetic frames whose warm bodies and warm structures are drawn here (their pixels are
the ground truth), numpy's median for the frame's spread, and the synthetic stimulus set's own warm
people (hot at the thesis' 150 on the thesis' fixed 8-bit IR). The real recordings are in
tests/test_thresholds_real.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from stimuli.fusion import (SCENE_K, FramePipeline, as_grey, fuse, heat_overlay, hot_grey, local_hot_grey,
                            local_threshold_map, parse_threshold, threshold_for_frame)


def _background(shape=(480, 640), level=60, noise=2.0, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.clip(np.rint(rng.normal(level, noise, shape)), 0, 255).astype(np.uint8)


#: A warm strip of building (300 x 24 px, wider than the 80 x 20 px window) and two people (12 x 30 px).
STRIP = (100, 80, 400, 104)
PEOPLE = [(200, 300, 212, 330), (450, 250, 462, 280)]


def _street() -> np.ndarray:
    ir = _background()
    x0, y0, x1, y1 = STRIP
    ir[y0:y1, x0:x1] = np.clip(ir[y0:y1, x0:x1].astype(int) + 120, 0, 255)
    for x0, y0, x1, y1 in PEOPLE:
        ir[y0:y1, x0:x1] = np.clip(ir[y0:y1, x0:x1].astype(int) + 110, 0, 255)  # cooler than the strip
    return ir


def test_local_paints_the_compact_warm_bodies_and_not_the_wider_warm_strip():
    ir = _street()
    grey, t = local_hot_grey(ir, SCENE_K)
    hot = grey > t
    for x0, y0, x1, y1 in PEOPLE:
        assert hot[y0:y1, x0:x1].mean() > 0.9            # each person, nearly whole
    x0, y0, x1, y1 = STRIP
    assert hot[y0 + 4:y1 - 4, x0 + 40:x1 - 40].sum() == 0  # the strip's inside is its own background
    elsewhere = np.ones_like(hot)
    elsewhere[y0 - 4:y1 + 4, x0 - 4:x1 + 4] = False      # the strip and 4 px around it: its edges are painted
    for px0, py0, px1, py1 in PEOPLE:
        elsewhere[py0:py1, px0:px1] = False
    assert hot[elsewhere].mean() < 1e-4                  # and nothing else but the noise's 4-sigma tail
    # a frame-wide threshold cannot: the strip is warmer than the people, so either both or the strip alone
    scene = ir > threshold_for_frame(ir, "global")
    assert scene[y0:y1, x0:x1].mean() > 0.9


def test_local_paints_nothing_on_a_featureless_frame_and_follows_the_gain():
    flat = _background(noise=3.0, seed=1)
    g, t = local_hot_grey(flat, SCENE_K)
    # Gaussian noise: only its 4-sigma tail (P(z > 4) = 3.2e-5 of the pixels), as the frame-wide rule
    assert (g > t).mean() < 1e-4 and (flat > threshold_for_frame(flat, "global")).mean() < 1e-4
    quantised = np.full((480, 640), 80, np.uint8) + (np.arange(640) % 3).astype(np.uint8)  # 80-82, no tail
    g, t = local_hot_grey(quantised, SCENE_K)
    assert not (g > t).any()
    ir = _street()
    brighter = (ir.astype(int) + 40).clip(0, 255).astype(np.uint8)  # a gain step: every pixel 40 levels up
    g1, t1 = local_hot_grey(ir, SCENE_K)
    g2, t2 = local_hot_grey(brighter, SCENE_K)
    # the same pixels, without a window of frames, except by the strip's edges, where the raised threshold hit
    # its top (254) on the grid and the upsampling spreads that (7 of 2658 pixels)
    x0, y0, x1, y1 = STRIP
    differ = (g1 > t1) != (g2 > t2)
    assert differ.sum() <= 0.005 * (g1 > t1).sum() and not differ[:y0 - 4].any() and not differ[y1 + 4:].any()
    assert t2 == t1 + 40


def test_scene_paints_warm_people_on_a_frame_whose_mad_is_its_range_not_its_noise():
    # ground that runs smoothly from grey level 0 to 130 across the frame (the bulk of an auto-gained night
    # street, as on the LLVIP stills), noise 2 grey levels, warm people (190, 12 x 30 px): the frame's robust
    # standard deviation 1.4826 MAD is about 48, the ramp and not the noise, so a spread floored at it asks
    # for B + 4 x 48 > 190 everywhere and hides them; the floor is at most SCENE_NOISE_TEXTURES times the
    # frame's typical local texture
    from stimuli.fusion.equations import SCENE_NOISE_TEXTURES, frame_statistics

    ramp = np.broadcast_to(np.linspace(0, 130, 640), (480, 640))
    ir = np.clip(np.rint(ramp + np.random.default_rng(3).normal(0, 2.0, (480, 640))), 0, 255).astype(np.uint8)
    people = [(100, 300, 112, 330), (300, 100, 312, 130), (420, 350, 432, 380)]
    for x0, y0, x1, y1 in people:
        ir[y0:y1, x0:x1] = 190
    sigma = 1.4826 * np.median(np.abs(ir.astype(int) - np.median(ir)))
    assert sigma > 45 and frame_statistics(ir)[1] == pytest.approx(sigma, abs=2)
    assert not (ir > np.minimum(254, ramp + 4 * sigma)).any()    # the frame's MAD as the floor: nothing
    grey, t = local_hot_grey(ir, SCENE_K)
    hot = grey > t
    for x0, y0, x1, y1 in people:
        assert hot[y0:y1, x0:x1].mean() > 0.9
        hot[y0:y1, x0:x1] = False
    assert hot.mean() < 1e-4                                    # and the ground: only its noise's tail
    assert SCENE_NOISE_TEXTURES == 8


def test_local_threshold_map_is_the_median_background_plus_k_spreads_on_a_flat_frame():
    # a frame of one level with no texture: B = the level, s = 1.4826 (MAD floor 1), T = floor(B + 4 s)
    ir = np.full((100, 160), 90, np.uint8)
    assert (local_threshold_map(ir, 4.0) == int(np.floor(90 + 4 * 1.4826))).all()
    assert (local_threshold_map(np.full((100, 160), 250, np.uint8), 4.0) == 254).all()  # at most 254
    # frames that are not whole cells (16 x 4 px) and tiny ones keep their size
    for shape in [(1, 1), (3, 5), (270, 360), (479, 641)]:
        assert local_threshold_map(_background(shape), 4.0).shape == shape


def test_local_grey_keeps_the_hot_pixels_and_their_colours():
    ir = _street()
    grey, t = local_hot_grey(ir, SCENE_K)
    hot = ir > local_threshold_map(ir, SCENE_K)
    assert np.array_equal(grey > t, hot) and np.array_equal(grey[hot], ir[hot])
    assert t == int(ir[hot].min()) - 1                   # the frame-wide level below which nothing is painted
    vis = np.full(ir.shape + (3,), 100, np.uint8)
    out = fuse(vis, ir, threshold="scene")
    assert np.array_equal(np.any(out != vis, axis=2), hot)
    assert np.array_equal(out, fuse(vis, grey, threshold=t))
    assert np.array_equal(heat_overlay(ir, threshold="scene"), heat_overlay(grey, threshold=t))
    assert hot_grey(ir, 150)[1] == 150 and hot_grey(ir, 150)[0] is ir
    with pytest.raises(ValueError, match="per pixel"):
        threshold_for_frame(ir, "scene")


def test_pipeline_paints_with_local_what_the_equations_do():
    from stimuli.calibration.factory import calibration_from_similarity

    ir = _street()
    cal = calibration_from_similarity(1.0, 0.0, 0.0, visible_size=(640, 480), ir_size=(640, 480))
    pipe = FramePipeline(cal, threshold="scene:4")
    grey, t = local_hot_grey(ir, 4.0)
    share, level, wanted = pipe.painted(ir)
    assert share == pytest.approx((grey > t).mean()) and level == t == pipe.resolve_threshold(ir)
    assert int(np.floor(wanted)) == int(local_threshold_map(ir, 4.0).min())  # the rule's lowest value, unclamped
    g2, t2 = pipe.thresholded(ir)
    assert t2 == t and np.array_equal(g2, grey)
    vis = np.full((480, 640, 3), 100, np.uint8)
    assert np.array_equal(pipe.fused(vis, ir), fuse(vis, ir, threshold="scene"))
    # through a warp (IR at half the visible resolution) the boundary is a fixed threshold's on the lowered frame
    half = calibration_from_similarity(2.0, 0.0, 0.0, visible_size=(1280, 960), ir_size=(640, 480))
    big = np.full((960, 1280, 3), 100, np.uint8)
    p2 = FramePipeline(half, threshold="scene")
    assert np.array_equal(p2.fused(big, ir), FramePipeline(half, threshold=t).fused(big, grey))


def test_parse_threshold_reads_the_old_local_name_as_the_scene_rule():
    assert parse_threshold("local") == f"scene:{SCENE_K:g}:1"
    assert parse_threshold(" LOCAL:3.5 ") == "scene:3.5:1"
    for bad in ("local:0", "local:-1", "local:4:15", "local:x"):
        with pytest.raises(ValueError, match="threshold must be"):
            parse_threshold(bad)


@pytest.mark.slow
def test_local_paints_the_warm_people_of_the_synthetic_set_and_little_else(short_synth_set):
    """Warm people on snow (the synthetic set, its targets tables the ground truth): local paints each
    person seen in IR on nearly every frame, and less of the frame than the frame-wide ``global`` rule."""
    from wisar_common.formats.calibration import load_calibration
    from stimuli.ir_input import iter_ir_frames
    from stimuli.stimulus_set import load_set, load_targets

    sset = load_set(short_synth_set)
    pipe = FramePipeline(load_calibration(sset.calibration))
    seen = found = 0
    for v in sset.study_videos[:4]:
        rows = load_targets(v.targets)
        rows = rows[(rows["kind"] == "person") & (rows["detectable_in"] != "visible")]
        painted = scene = 0
        for k, f in enumerate(iter_ir_frames(v.ir)):
            if k % 5:
                continue
            f = as_grey(f)
            g, t = hot_grey(f, "scene")
            hot = g > t
            painted += int(hot.sum())
            scene += int((f > threshold_for_frame(f, "global")).sum())
            for r in rows[rows["frame"] == k].itertuples():
                corners = np.array([(r.x, r.y), (r.x + r.w, r.y), (r.x, r.y + r.h), (r.x + r.w, r.y + r.h)], float)
                ir_xy = pipe.ir_coordinates(corners)
                if not np.isfinite(ir_xy).all():
                    continue
                (x0, y0), (x1, y1) = np.floor(ir_xy.min(axis=0)).astype(int), np.ceil(ir_xy.max(axis=0)).astype(int)
                box = hot[max(0, y0 - 1):max(0, y1 + 2), max(0, x0 - 1):max(0, x1 + 2)]
                seen += 1
                found += bool(box.any())
        assert painted < scene, v.id      # measured 25-43 % of the frame-wide rule's pixels
    assert seen >= 20 and found >= 0.9 * seen, (found, seen)


def test_the_texture_median_is_numpys_median():
    from stimuli.fusion.equations import _median

    rng = np.random.default_rng(5)
    for shape in [(120, 40), (3, 5), (1, 1), (2, 1)]:
        a = rng.integers(0, 4000, shape).astype(np.uint16)
        assert _median(a) == float(np.median(a)), shape
