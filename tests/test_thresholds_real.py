"""Thresholds on real thermal frames (../shared/real/stills/flirpy, see its README for the sources).

Outside oracles: numpy's median and percentile (``inverted_cdf``) for the
statistics, the frames' own content for what must be painted (the baboon
group of the aerial frame lies in the box BABOONS, found by eye and checked
in the README's figure), and the camera's Planck constants (exiftool's print
of the FFF file, ../shared/real/stills/flirpy/README.md) for temperatures.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.helpers.real import real_path
from stimuli.fusion import (GLOBAL_K, SCENE_K, FramePipeline, hot_grey, parse_threshold, scene_statistics,
                            threshold_for_frame)
from stimuli.ir_input import IrGain, IrInput, Planck

def _data() -> Path:
    return real_path("stills", "flirpy")
#: (x0, y0, x1, y1) around the 7 baboons of baboons_aerial.jpg, pixels.
BABOONS = (375, 170, 435, 235)
#: Planck constants of the two FFF files (exiftool -Planck*; the Duo Pro R values also in flirpy's frame_000000.txt).
DUO_PRO_R = Planck(R1=364058.0, B=1428.0, F=1.0, O=-228.0, R2=1.0)
T420 = Planck(R1=16125.7880859375, B=1420.0999755859375, F=1.0, O=-5588.0, R2=0.010903412476181984)


def grey(name: str) -> np.ndarray:
    return cv2.imread(str(_data() / name), cv2.IMREAD_GRAYSCALE)


def raw(name: str) -> np.ndarray:
    img = cv2.imread(str(_data() / name), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.dtype == np.uint16
    return img


def painted(ir: np.ndarray, threshold) -> np.ndarray:
    grey, t = hot_grey(ir, threshold)
    return grey > t


def gained(counts: np.ndarray, lo_pct: float, hi_pct: float) -> np.ndarray:
    return IrInput(bits=16, gain=IrGain("auto", percentiles=(lo_pct, hi_pct))).to_grey(counts)


# ------------------------------------------------------------------ the statistics

@pytest.mark.parametrize("name", ["baboons_aerial.jpg"])
def test_scene_statistics_are_numpys_median_and_the_larger_of_mad_and_the_warm_tail(name):
    ir = grey(name)
    med, sigma = scene_statistics(ir)
    assert med == int(np.percentile(ir, 50, method="inverted_cdf"))
    mad = np.percentile(np.abs(ir.astype(int) - med), 50, method="inverted_cdf")
    q90 = np.percentile(ir, 90, method="inverted_cdf")
    # the warm tail's spread: (Q90 - median) / Phi^-1(0.9), Phi^-1 from the standard library
    from statistics import NormalDist
    assert sigma == pytest.approx(max(1.4826 * max(mad, 1), (q90 - med) / NormalDist().inv_cdf(0.9)), rel=1e-6)
    odd = np.ascontiguousarray(ir[:201, :301])  # an odd pixel count below the subsampling size
    assert odd.size % 2 == 1 and odd.size < 65536 and scene_statistics(odd)[0] == np.median(odd)


def test_scene_statistics_of_every_second_row_are_the_whole_frames_on_real_frames():
    gain = IrInput(bits=16, gain=IrGain("auto", percentiles=(0, 100)))
    frames = [grey("baboons_aerial.jpg")] + [gain.to_grey(raw(n)) for n in
                                             ("duo_pro_r_raw.png", "t420_raw.png", "radiometric_16bit.png")]
    for ir in frames:
        assert ir.size >= 65536  # so scene_statistics counts every second row
        med = int(np.percentile(ir, 50, method="inverted_cdf"))
        mad = np.percentile(np.abs(ir.astype(int) - med), 50, method="inverted_cdf")
        q90 = np.percentile(ir, 90, method="inverted_cdf")
        assert scene_statistics(ir) == (med, pytest.approx(max(1.4826 * max(mad, 1), (q90 - med) / 1.2815516)))


# ------------------------------------------------------------ painted fractions

def test_scene_threshold_paints_the_baboons_and_under_5_percent_of_the_aerial_frame():
    ir = grey("baboons_aerial.jpg")
    hot = painted(ir, "scene")
    x0, y0, x1, y1 = BABOONS
    n, labels = cv2.connectedComponents(hot.astype(np.uint8))
    in_box = {int(v) for v in np.unique(labels[y0:y1, x0:x1])} - {0}
    assert len(in_box) >= 5                      # 5 of the 7 baboons (two are cooler, see docs/fusion.md)
    assert hot.mean() < 0.05 and hot.mean() < 0.002  # measured 0.05 % (0.05 % with 'global' too)
    assert hot[y0:y1, x0:x1].sum() >= 35            # measured 41 (41)


def test_fixed_and_otsu_thresholds_paint_the_ground_of_an_auto_gained_frame():
    """On frames no one here made, the fixed 150 and Otsu paint the ground of auto-gained IR: they mean
    nothing there."""
    duo = gained(raw("duo_pro_r_raw.png"), 0, 100)   # a featureless 21-23 C scene, min-max gained
    assert painted(duo, 150).mean() > 0.5            # measured 69 %
    assert painted(duo, "otsu").mean() > 0.5         # 64 %
    assert painted(duo, "scene").mean() < 0.001      # nothing stands out: nothing painted
    assert painted(grey("baboons_aerial.jpg"), "otsu").mean() > 0.3   # 41 %


def test_scene_threshold_on_a_radiometric_frame_paints_the_hot_spot_only():
    ir = gained(raw("t420_raw.png"), 0, 100)
    hot = painted(ir, "scene")
    assert 0 < hot.mean() < 0.05                     # 0.16 % measured (the lamp; 'global' 0.09 %)
    ys, xs = np.nonzero(ir == ir.max())
    assert hot[ys, xs].all()                         # the hottest pixels are painted


# ------------------------------------------------------------- the tie rule

def test_percentile_threshold_keeps_pixels_the_gain_saturated():
    ir = gained(raw("t420_raw.png"), 1, 99)          # the 1 %-99 % gain clips the hot spot at 255
    saturated = ir == 255
    assert saturated.mean() > 0.01                   # more than 1 % at 255: p99's level is 255
    assert int(np.percentile(ir, 99, method="inverted_cdf")) == 255
    hot = painted(ir, "p99")
    assert np.array_equal(hot, saturated)            # the strict I > 255 would paint nothing
    assert painted(ir, "p99.9").sum() == saturated.sum()
    assert painted(ir, "scene")[saturated].all()     # the scene threshold is at most 254 as well


def test_percentile_below_the_top_level_paints_at_most_its_share():
    ir = grey("baboons_aerial.jpg")
    for q in (95, 99, 99.9):
        assert painted(ir, f"p{q}").mean() <= 1 - q / 100 + 1e-12


# ---------------------------------------------------------------- the window

def test_global_window_keeps_a_gain_flicker_from_flashing_the_overlay(tmp_path):
    """One frame in 10 with a brighter gain (+40 levels): per frame its own threshold follows it,
    but a 1-frame threshold on the steady frames' statistics would paint a third of the frame."""
    from stimuli.synthetic.flyover import calibration_from_mount

    base = grey("baboons_aerial.jpg")
    ir = cv2.resize(base, (320, 240), interpolation=cv2.INTER_AREA)
    cal = calibration_from_mount()
    vis = np.zeros((cal.visible.image_size[1], cal.visible.image_size[0], 3), np.uint8)
    flash = cv2.add(ir, 40)
    window = FramePipeline(cal, threshold="global:4:15")
    steady_t = window.resolve_threshold(ir)
    for _ in range(10):
        window.fused(vis, ir)
    t_flash = window.resolve_threshold(flash)
    # the window's median statistics barely move: the flash frame gets (nearly) the steady threshold ...
    assert abs(t_flash - steady_t) <= 5
    # ... while the flash's own statistics would have moved it by the full 40 levels
    assert abs(threshold_for_frame(flash, "global") - threshold_for_frame(ir, "global")) >= 35
    window.reset()
    assert window.resolve_threshold(flash) == threshold_for_frame(flash, "global")


def test_scene_rule_paints_the_same_pixels_through_a_gain_step_without_a_window():
    # the per-pixel rule compares each pixel with its own background, which the gain moves with it: the
    # flash frame (+40 levels) paints the steady frame's pixels, with a window of frames or without
    base = cv2.resize(grey("baboons_aerial.jpg"), (320, 240), interpolation=cv2.INTER_AREA)
    flash = cv2.add(base, 40)
    assert flash.max() < 255                     # no pixel clipped by the step
    steady = painted(base, "scene")
    assert steady.sum() >= 10
    for spec in ("scene", "scene:4:15"):
        pipe = FramePipeline(calibration_from_similarity_1(base), threshold=spec)
        for _ in range(10):
            pipe.painted(base, advance=True)
        grey_f, t = pipe.thresholded(flash)
        assert np.array_equal(grey_f > t, steady), spec


def calibration_from_similarity_1(ir: np.ndarray):
    """The identity calibration of a registered pair of ``ir``'s size."""
    from stimuli.calibration.factory import calibration_from_similarity

    size = (ir.shape[1], ir.shape[0])
    return calibration_from_similarity(1.0, 0.0, 0.0, visible_size=size, ir_size=size)


def test_parse_threshold_scene_and_temperature_forms():
    assert parse_threshold("scene") == f"scene:{SCENE_K:g}:1"
    assert parse_threshold("SCENE:3.5") == "scene:3.5:1"
    assert parse_threshold("scene:4:15") == "scene:4:15"
    assert parse_threshold("30C") == "30C" and parse_threshold("36.5 c") == "36.5C"
    assert parse_threshold("global") == f"global:{GLOBAL_K:g}:1" and parse_threshold("Global:3:5") == "global:3:5"
    for bad in ("scene:0", "scene:4:0", "scene:-1", "scene:4:100000", "global:0", "global:4:0", "C", "30F"):
        with pytest.raises(ValueError, match="threshold must be"):
            parse_threshold(bad)


# ------------------------------------------------------------- temperatures

def test_planck_constants_give_the_scene_temperatures_and_invert():
    duo = raw("duo_pro_r_raw.png")
    t = DUO_PRO_R.celsius(duo)
    # the FFF records 20 C air and reflected temperature for this overcast scene: 20.8-23.2 C apparent
    assert 20.0 < t.min() < t.max() < 24.0
    for c in (2623.0, 2700.0, 2739.0):
        assert DUO_PRO_R.counts(float(DUO_PRO_R.celsius(c))) == pytest.approx(c, abs=1e-6)


def test_temperature_threshold_paints_the_pixels_warmer_than_it():
    counts = raw("t420_raw.png")
    celsius = T420.celsius(counts)
    from stimuli.synthetic.flyover import calibration_from_mount
    from stimuli.calibration.factory import calibration_from_similarity

    cal = calibration_from_similarity(1.0, 0.0, 0.0, visible_size=(320, 240), ir_size=(320, 240))
    truth = celsius > 70.0
    assert truth.sum() > 20 and 0 < truth.mean() < 0.05
    vis = np.zeros((240, 320, 3), np.uint8)
    for gain in (IrGain("auto", percentiles=(0, 100)), IrGain("auto", percentiles=(1, 99))):
        ir_input = IrInput(bits=16, gain=gain, planck=T420)
        pipe = FramePipeline(cal, threshold="70C", ir_input=ir_input, hue_deg=0.0)
        fused = pipe.fused(vis, counts)
        # exactly the pixels warmer than 70 C are painted (red on black), even where the 1-99 % gain
        # clipped the hot spot (70 C is above its 99th percentile there)
        assert np.array_equal(fused[:, :, 2] > 0, truth)
    with pytest.raises(ValueError, match="radiometric"):
        FramePipeline(calibration_from_mount(), threshold="30C")


# ------------------------------------------------------- real recordings (../shared/real/video)

#: (x0, y0, x1, y1) of the walking person in frame 10 of two TNO sequences and of the group of people in
#: frame 295 of M3SVD 0117_1620's IR, pixels, found by eye (docs/fusion.md).
PEOPLE = {("tno_fel/Nato_camp_sequence/thermal", 10): (260, 120, 290, 175),
          ("tno_fel/Duine_sequence/thermal", 10): (155, 185, 185, 230),
          ("m3svd/infrared/0117_1620.mp4", 295): (130, 150, 360, 400)}


def _recording(rel: str) -> list[np.ndarray]:
    from stimuli.video import iter_frames

    return list(iter_frames(real_path("video", *rel.split("/")), grey=True))


def _tally(rel: str, threshold: str):
    """(frames, PaintedTally) of a real recording fused with ``threshold`` by a registered pipeline."""
    from stimuli.fusion import PaintedTally
    from stimuli.calibration.factory import calibration_from_similarity

    frames = _recording(rel)
    size = (frames[0].shape[1], frames[0].shape[0])
    pipe = FramePipeline(calibration_from_similarity(1.0, 0.0, 0.0, visible_size=size, ir_size=size),
                         threshold=threshold)
    tally = PaintedTally()
    for f in frames:
        tally.add(*pipe.painted(f))
    return frames, tally


@pytest.mark.slow
@pytest.mark.parametrize("rel, k", list(PEOPLE))
def test_global_threshold_paints_the_people_of_three_real_frames_and_little_else(rel, k):
    # the frame-wide rule (the scene rule before issue 25) where it works: the three frames below
    ir = _recording(rel)[k]
    hot = painted(ir, "global")
    x0, y0, x1, y1 = PEOPLE[(rel, k)]
    inside = int(hot[y0:y1, x0:x1].sum())
    assert inside >= 50                       # the people are painted (measured 102, 69 and 8439 pixels)
    assert inside >= 0.8 * hot.sum()          # and hardly anything else (measured 100 %, 99 %, 84 %)


@pytest.mark.slow
@pytest.mark.parametrize("rel, mean_pct, max_pct", [
    ("tno_fel/Nato_camp_sequence/thermal", 0.2, 0.5), ("tno_fel/Duine_sequence/thermal", 0.2, 0.5),
    ("tno_fel/Tree_sequence/thermal", 0.4, 0.5), ("m3svd/infrared/0113_1714.mp4", 0.1, 0.1),
    ("m3svd/infrared/0117_1605.mp4", 2.0, 3.5), ("m3svd/infrared/0117_1620.mp4", 3.5, 5.0),
    ("m3svd/infrared/1230_1202.mp4", 0.1, 0.5)])
def test_global_threshold_paints_at_most_the_measured_share_of_every_frame_of_real_recordings(rel, mean_pct, max_pct):
    # docs/fusion.md's table: the old median + 4 MAD rule painted 9-15 % of these M3SVD frames (the
    # skewed warm tail of walls and smoke), the warm-tail spread at most 4.7 %
    _, tally = _tally(rel, "global")
    assert 100 * tally.mean_share <= mean_pct and 100 * tally.max_share <= max_pct, tally.summary()
    assert not [w for w in tally.warnings() if "more than" in w]


@pytest.mark.slow
def test_global_threshold_paints_close_up_people_whole_over_the_promised_share_and_is_warned_about():
    # M3SVD 0111_1716: people climbing stairs a few metres from the camera cover 4-6 % of the frame; the
    # frame-wide rule paints them whole, is warned about, and the scene rule paints 0.67-1.75 % (below)
    _, tally = _tally("m3svd/infrared/0111_1716.mp4", "global")
    assert tally.mean_share > 0.05
    assert any("more than 5 %" in w for w in tally.warnings())


@pytest.mark.parametrize("rule", ["scene", "global"])
def test_the_t420_solar_panel_frame_asks_for_a_threshold_above_every_grey_level_and_warns(rule):
    # the FLIR T420 frame of FLIR8383.jpg, min-max gained: 'global' asks for median + 4 sigma = 353 grey
    # levels, 'scene' for at least 270 everywhere (its lowest per-pixel threshold), so only the pixels the gain
    # put at 255 are painted; the tally says so
    from stimuli.fusion import PaintedTally, local_threshold_map

    ir = cv2.imread(str(real_path("stills", "flir_ir8_autogain.png")), cv2.IMREAD_GRAYSCALE)
    pipe = FramePipeline(calibration_from_similarity_1(ir), threshold=rule)
    share, t, wanted = pipe.painted(ir)
    if rule == "global":
        med, sigma = scene_statistics(ir)
        assert wanted == pytest.approx(med + GLOBAL_K * sigma)
    else:  # every pixel's threshold is clamped to the top level: the map is 254 everywhere
        assert (local_threshold_map(ir, SCENE_K) == 254).all()
    assert t == 254 and wanted > 255
    assert share == pytest.approx((ir == 255).mean())
    tally = PaintedTally()
    tally.add(share, t, wanted)
    (w,) = tally.warnings()
    assert f"asked for up to {wanted:.0f} (above every grey level)" in w and "only saturated pixels" in w


def test_a_threshold_that_paints_nothing_is_warned_about():
    from stimuli.fusion import PaintedTally

    duo = gained(raw("duo_pro_r_raw.png"), 0, 100)   # featureless: a fixed 255 paints nothing
    tally = PaintedTally()
    for _ in range(3):
        tally.add(float((duo > 255).mean()), 255, 255.0)
    assert tally.blank_frames == 3
    assert any("paints nothing on any of the 3 frames" in w for w in tally.warnings())


@pytest.mark.slow
def test_fusion_of_a_registered_real_pair_paints_the_people_and_leaves_the_rest_visible():
    # M3SVD is registered by its rig (IR warped onto the visible): the identity calibration lines them up
    from stimuli.calibration.factory import calibration_from_similarity
    from stimuli.video import iter_frames

    k = 295
    vis = list(iter_frames(real_path("video", "m3svd", "visible", "0117_1620.mp4")))[k]
    ir = _recording("m3svd/infrared/0117_1620.mp4")[k]
    pipe = FramePipeline(calibration_from_similarity(1.0, 0.0, 0.0, visible_size=(640, 480), ir_size=(640, 480)),
                         threshold="scene")
    fused = pipe.fused(vis.copy(), ir)
    changed = np.any(fused != vis, axis=2)
    hot = painted(ir, "scene")
    x0, y0, x1, y1 = PEOPLE[("m3svd/infrared/0117_1620.mp4", k)]
    # the overlay lies where the IR is hot (bilinear warp of an identity: the same pixels, up to edges)
    assert (changed & ~hot).mean() < 0.002 and (hot & ~changed).mean() < 0.002
    assert changed[y0:y1, x0:x1].sum() > 0.6 * changed.sum()   # measured 70 % (the rest: the window grille)


@pytest.mark.slow
def test_wisar_fuse_warns_when_the_threshold_asks_for_more_than_every_grey_level(tmp_path):
    # the case: the T420 solar-panel frame fused with 'scene' wrote a video without heat, silently
    import subprocess
    import sys

    from wisar_common.formats.calibration import save_calibration
    from stimuli.calibration.factory import calibration_from_similarity
    from stimuli.video import VideoWriter

    ir = cv2.imread(str(real_path("stills", "flir_ir8_autogain.png")), cv2.IMREAD_GRAYSCALE)
    vis = cv2.resize(cv2.imread(str(real_path("stills", "flir_vis_small.png"))), (ir.shape[1], ir.shape[0]))
    size = (ir.shape[1], ir.shape[0])
    with VideoWriter(tmp_path / "v.mkv", fps=10, size=size) as wv, \
            VideoWriter(tmp_path / "i.mkv", fps=10, size=size, is_color=False) as wi:
        for _ in range(5):
            wv.write(vis)
            wi.write(ir)
    save_calibration(calibration_from_similarity(1.0, 0.0, 0.0, visible_size=size, ir_size=size),
                     tmp_path / "c.json")
    res = subprocess.run([sys.executable, "-m", "wisar.cli", "fuse", "--visible", tmp_path / "v.mkv", "--ir",
                          tmp_path / "i.mkv", "--calibration", tmp_path / "c.json", "--threshold", "scene",
                          "--out", tmp_path / "f.mp4"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "threshold: paints 0.50 % of the IR pixels on average" in res.stdout
    warn = [ln for ln in res.stderr.splitlines() if ln.startswith("wisar fuse: warning: ")]
    assert len(warn) == 1 and "above every grey level" in warn[0] and "on 5 of 5 frames" in warn[0]


# ------------------------------------------- the scene rule on real recordings (../shared/real/video)

#: People boxes (x0, y0, x1, y1), IR pixels, judged by eye on the IR frames (with a 10-pixel grid drawn over
#: them) and checked against the visible frames; every warm person of the frame in view. 0113_1714: four
#: of the people walking on the pier in front of the bright skyline; 0117_1605: three people in the smoke;
#: 0117_1620: four people walking, and the group of frame 295; 1230_1202: the person by the warm wall;
#: 0111_1716: the person climbing close to the camera and the group at the top of the stairs.
LOCAL_PEOPLE = {
    ("m3svd/infrared/0113_1714.mp4", 280): [(52, 200, 76, 278), (104, 205, 126, 276), (157, 204, 174, 270),
                                            (217, 203, 234, 268)],
    ("m3svd/infrared/0117_1605.mp4", 203): [(0, 125, 55, 340), (90, 125, 175, 325), (255, 120, 330, 320)],
    ("m3svd/infrared/0117_1620.mp4", 150): [(100, 170, 190, 340), (290, 150, 350, 345), (405, 150, 495, 355),
                                            (515, 150, 600, 390)],
    ("m3svd/infrared/0117_1620.mp4", 295): [PEOPLE[("m3svd/infrared/0117_1620.mp4", 295)]],
    ("m3svd/infrared/1230_1202.mp4", 50): [(555, 200, 615, 305)],
    ("m3svd/infrared/0111_1716.mp4", 75): [(200, 115, 305, 370), (195, 40, 375, 150)],
    ("tno_fel/Nato_camp_sequence/thermal", 10): [PEOPLE[("tno_fel/Nato_camp_sequence/thermal", 10)]],
    ("tno_fel/Duine_sequence/thermal", 10): [PEOPLE[("tno_fel/Duine_sequence/thermal", 10)]],
}
#: Frames with nobody in view (looked at, IR and visible): 0117_1605 frame 0 (the warm strip of building,
#: lamp posts, a scooter's warm wheel), 0117_1620 frame 50 (the warm window grille), 1230_1202 frames 100
#: and 150 (the warm wall, a door frame, a parked scooter).
PERSON_FREE = [("m3svd/infrared/0117_1605.mp4", 0), ("m3svd/infrared/0117_1620.mp4", 50),
               ("m3svd/infrared/1230_1202.mp4", 100), ("m3svd/infrared/1230_1202.mp4", 150)]
#: The promise of docs/fusion.md for 'scene' on these recordings: at most this share of any frame painted,
#: and of a frame without a person, %.
LOCAL_MAX_PCT = 3.0
LOCAL_PERSON_FREE_MAX_PCT = 0.45


def _local_hot(ir: np.ndarray) -> np.ndarray:
    return painted(ir, "scene")


@pytest.mark.slow
@pytest.mark.parametrize("rel, k", list(LOCAL_PEOPLE))
def test_scene_threshold_paints_every_person_of_the_annotated_real_frames(rel, k):
    ir = _recording(rel)[k]
    hot = _local_hot(ir)
    inside = np.zeros_like(hot)
    for x0, y0, x1, y1 in LOCAL_PEOPLE[(rel, k)]:
        inside[y0:y1, x0:x1] = True
        assert hot[y0:y1, x0:x1].sum() >= 20, (x0, y0, x1, y1)   # measured 35-2244 pixels a person
    assert hot[inside].sum() >= 0.4 * hot.sum()                  # much of what is painted (46-100 %)
    assert hot[~inside].mean() < 0.006                           # the rest: under 0.6 % of the frame


@pytest.mark.slow
@pytest.mark.parametrize("rel, k", PERSON_FREE)
def test_scene_threshold_paints_almost_nothing_on_real_frames_without_a_person(rel, k):
    import cv2 as _cv2

    ir = _recording(rel)[k]
    hot = _local_hot(ir)
    assert 100 * hot.mean() <= LOCAL_PERSON_FREE_MAX_PCT          # measured 0.09-0.40 %
    n, _, stats, _ = _cv2.connectedComponentsWithStats(hot.astype(np.uint8), connectivity=8)
    assert n == 1 or stats[1:, _cv2.CC_STAT_AREA].max() < 0.0016 * hot.size  # no wall: the largest 472 px
    # the frame-wide rule paints the warm building strip and the grille (2.4 % and 1.3 % measured)
    if "1230_1202" not in rel:
        assert painted(ir, "global").mean() > 2 * hot.mean()


@pytest.mark.slow
@pytest.mark.parametrize("rel", ["m3svd/infrared/0111_1716.mp4", "m3svd/infrared/0113_1714.mp4",
                                 "m3svd/infrared/0117_1605.mp4", "m3svd/infrared/0117_1620.mp4",
                                 "m3svd/infrared/1230_1202.mp4", "tno_fel/Nato_camp_sequence/thermal",
                                 "tno_fel/Duine_sequence/thermal", "tno_fel/Tree_sequence/thermal"])
def test_scene_threshold_paints_at_most_the_promised_share_of_every_frame_of_real_recordings(rel):
    frames, tally = _tally(rel, "scene")
    assert tally.frames == len(frames)
    assert tally.total_share == pytest.approx(sum(float(_local_hot(f).mean()) for f in frames))  # the equations'
    assert 100 * tally.max_share <= LOCAL_MAX_PCT, tally.summary()   # measured at most 2.85 % (0117_1620)
    assert tally.blank_frames < tally.frames and not tally.warnings(), tally.summary()


def test_scene_threshold_paints_the_baboons_and_nothing_on_the_featureless_stills():
    ir = grey("baboons_aerial.jpg")
    hot = _local_hot(ir)
    x0, y0, x1, y1 = BABOONS
    n, labels = cv2.connectedComponents(hot.astype(np.uint8))
    assert len({int(v) for v in np.unique(labels[y0:y1, x0:x1])} - {0}) >= 5   # 5 of the 7, as 'scene'
    assert hot.mean() < 0.002                                                 # measured 0.05 %
    for name in ("duo_pro_r_raw.png", "radiometric_16bit.png"):               # featureless, min-max gained:
        flat = gained(raw(name), 0, 100)                                      # only the one pixel the gain
        assert np.array_equal(_local_hot(flat), flat == 255) and (flat == 255).sum() == 1  # put at 255
    t420 = gained(raw("t420_raw.png"), 0, 100)
    hot = _local_hot(t420)
    ys, xs = np.nonzero(t420 == t420.max())
    assert hot[ys, xs].all() and hot.mean() < 0.005                          # the lamp: 0.17 %
    clipped = gained(raw("t420_raw.png"), 1, 99)
    assert _local_hot(clipped)[clipped == 255].all()                         # the tie rule: saturated is hot


#: The seven people of LLVIP Train 010004 (IR 1280x1024, a night street seen from above), boxes (x0, y0, x1, y1)
#: in IR pixels from the blobs above grey level 150, looked at: the walker at the top right, the two on the
#: left, the pair, the one beside them and the crouching one at the bottom.
LLVIP_010004_PEOPLE = [(1128, 0, 1231, 141), (250, 140, 350, 356), (177, 360, 280, 635), (956, 420, 1130, 748),
                       (848, 500, 926, 770), (290, 830, 445, 1024)]


def _llvip(name: str) -> np.ndarray:
    return cv2.imread(str(real_path("stills", "llvip", name)), cv2.IMREAD_GRAYSCALE)


def test_scene_threshold_paints_the_people_of_a_night_street_whose_mad_is_its_range():
    # LLVIP 010004: a dark street and a lit plinth; the frame's 1.4826 MAD (44 grey levels) is their
    # difference, not noise: a spread floored at it hid all seven people ('global' still does), the scene
    # rule's floor at most 8 times the frame's typical texture paints every one and nothing else
    ir = _llvip("Train_LLVIP_ir/010004.jpg")
    assert 1.4826 * np.median(np.abs(ir.astype(int) - np.median(ir))) > 40
    hot = painted(ir, "scene")
    inside = np.zeros_like(hot)
    for x0, y0, x1, y1 in LLVIP_010004_PEOPLE:
        inside[y0:y1, x0:x1] = True
        assert hot[y0:y1, x0:x1].sum() >= 100, (x0, y0, x1, y1)   # measured 301-2706 pixels a box
    assert hot[~inside].sum() <= 0.01 * hot.sum() and 0 < hot.mean() < 0.005  # on the people: 99.5 % of 0.40 %
    assert not painted(ir, "global").any()


def test_scene_threshold_paints_something_on_every_llvip_still_and_little():
    # every LLVIP frame has pedestrians (the data set's selection); 'global' paints nothing on 31 of the 44
    from pathlib import Path as _P

    files = sorted(_P(real_path("stills", "llvip")).glob("*_ir/*.jpg"))
    assert len(files) == 44
    shares = [float(painted(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), "scene").mean()) for f in files]
    assert min(shares) > 0 and max(shares) < 0.01                   # measured 0.003-0.52 %, mean 0.15 %
