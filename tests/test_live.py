"""``wisar live``'s engine without a window or a network: pairing by stamps, keys, the live lag
estimate on a real pair moved and delayed by known amounts, the refinement on a real registered pair
shifted and rotated by a known amount (stimuli/live)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from stimuli.fusion import FramePipeline
from stimuli.fusion.settings import THESIS_FUSION
from stimuli.live.pairing import MotionTrack, StreamCounts, estimate_lag, pair_indices
from stimuli.live.refine import Correction, RefineConfig, Refiner, alignment_error_px, corrected_calibration
from stimuli.live.sources import SourceSpec
from stimuli.live.view import LiveSettings, apply_key, compose, status_line
from tests.helpers.streams import need_m3svd
from wisar_common.formats.calibration import calibration_from_dict


def identity_calibration(w: int = 640, h: int = 480):
    """The M3SVD pairs are registered: the calibration `wisar calibrate --from-similarity 1,0,0` makes."""
    K = [[float(w), 0.0, (w - 1) / 2], [0.0, float(w), (h - 1) / 2], [0.0, 0.0, 1.0]]
    cam = {"image_size": [w, h], "K": K, "dist": [0.0] * 5, "rms_px": 0.0}
    eye = np.eye(3).tolist()
    return calibration_from_dict({"format": "wisar-calibration/1", "visible": cam, "ir": cam,
                                  "R_ir_to_visible": eye, "W_ir_to_visible": eye, "rig": {}, "pairs": []})


# ---------------------------------------------------------------------------------------------- sources

@pytest.mark.parametrize("text, kind", [("udp://127.0.0.1:42800", "url"), ("rtsp://cam.local/live", "url"),
                                        ("/dev/video0", "device"), ("2", "device"), ("flight.mp4", "file")])
def test_a_source_is_a_url_a_device_or_a_file_by_its_spelling(text, kind):
    assert SourceSpec.parse(text).kind == kind
    assert SourceSpec.parse(text).is_live == (kind != "file")


# ---------------------------------------------------------------------------------------------- pairing

def test_the_newest_pair_shows_one_moment_given_the_ir_lag():
    vis = np.arange(10) / 30.0            # visible frames arriving at 30 fps
    ir = np.arange(10) / 30.0 + 0.1       # the IR delivers each moment 100 ms (3 frames) later
    i, j = pair_indices(vis, ir, 0.1)
    assert (i, j) == (9, 9)              # the newest moment both have: visible 9 with IR 9
    i, j = pair_indices(vis, ir, 0.0)    # lag 0: frames that arrived together, 3 frames apart in content
    assert (i, j) == (9, 6) and ir[j] == pytest.approx(vis[i])
    i, j = pair_indices(vis, ir[:7], 0.1)  # IR frames 7-9 not here yet: the visible waits for its partner
    assert (i, j) == (6, 6)


def test_a_stopped_stream_does_not_hold_the_other_back():
    vis = np.arange(20) / 30.0
    ir = np.arange(5) / 30.0  # the IR stopped after 5 frames
    assert pair_indices(vis, ir, 0.0) == (4, 4)
    assert pair_indices(vis, ir, 0.0, ir_stopped=True) == (19, 4)


def test_shown_frames_and_latency_are_counted_once_per_frame():
    c = StreamCounts()
    for index, stamp, flip in ((0, 1.00, 1.02), (0, 1.00, 1.05), (2, 1.066, 1.10), (1, 1.033, 1.12)):
        c.showed(index, stamp, flip)
    assert c.shown == 2  # frame 0 twice (frozen) counts once; frame 1 after frame 2 was never shown first
    assert c.latency_ms() == {"median": pytest.approx(27.0), "p95": pytest.approx(33.3, abs=0.1)}


# ---------------------------------------------------------------------------------------------- keys

def test_frames_skipped_in_the_start_up_burst_are_told_apart_from_those_skipped_later():
    c = StreamCounts()
    c.showed(0, 10.00, 10.01)
    c.showed(30, 10.05, 10.06)  # the decoder's burst on connecting: 29 frames passed over, 0.05 s after the first
    for k in range(31, 61):  # then steady at 30 fps, every frame shown
        c.showed(k, 10.05 + (k - 30) / 30, 10.06 + (k - 30) / 30)
    c.showed(63, 11.2, 11.21)  # two frames passed over 1.2 s after the first
    assert c.shown == 33 and c.skipped_after_start(1.0) == 2 and c.skipped_after_start(0.01) == 31
    assert StreamCounts().skipped_after_start() is None


def test_keys_switch_modes_and_step_every_setting_within_its_range():
    s = LiveSettings(threshold=150, option_threshold="scene:4:15")
    assert [apply_key(s, k).mode for k in "12345"] == ["combined", "side_by_side", "checkerboard", "visible", "ir"]
    assert apply_key(s, "up").threshold == 155 and apply_key(s, "down").threshold == 145
    assert apply_key(s, "a").threshold == "scene:4:15"
    frame_wide = LiveSettings(threshold="global")
    assert apply_key(frame_wide, "up", resolved_threshold=61).threshold == 66  # stepped from the level it gave
    # the per-pixel scene rule has no single level to step from: Up / Down step its K, the rule and N kept
    scene = LiveSettings(threshold="scene:4:15")
    assert apply_key(scene, "up", resolved_threshold=61).threshold == "scene:4.5:15"
    assert apply_key(apply_key(scene, "down"), "down").threshold == "scene:3:15"
    low = LiveSettings(threshold="scene:0.5")
    assert apply_key(low, "down").threshold == "scene:0.5:1" and apply_key(low, "a").threshold == 150
    line = status_line(scene, resolved_threshold=137, lag_note="", refine_note="", stopped=[], recording="")
    assert "threshold scene:4:15 (paints only above 137)" in line
    line = status_line(frame_wide, resolved_threshold=61, lag_note="", refine_note="", stopped=[], recording="")
    assert "threshold global:4:1 (= 61)" in line
    assert apply_key(LiveSettings(alpha=0.98), "right").alpha == 1.0
    assert apply_key(LiveSettings(hue_deg=350), ".").hue_deg == 5.0
    assert apply_key(s, "f").flicker_enabled is False
    fast = apply_key(s, "=")
    assert (fast.flicker_on_s, fast.flicker_off_s) == (0.4, 0.4)
    lag = apply_key(LiveSettings(lag_auto=True), "]")
    assert lag.lag_s == pytest.approx(0.01) and lag.lag_auto is False
    assert apply_key(lag, "l").lag_auto is True
    assert apply_key(s, "r").refine is False and apply_key(s, "r", refine_available=True).refine is True
    assert apply_key(s, "f11").fullscreen is True and apply_key(s, "h").help is True
    line = status_line(s, resolved_threshold=None, lag_note="", refine_note="", stopped=["ir"], recording="")
    assert "threshold 150" in line and "opacity 0.50" in line and "ir STOPPED" in line


def test_the_combined_view_is_wisar_fuse_s_overlay_and_flickers():
    cal = identity_calibration(64, 48)
    pipe = FramePipeline(cal)
    vis = np.full((48, 64, 3), 90, np.uint8)
    ir = np.zeros((48, 64), np.uint8)
    ir[10:20, 10:20] = 220
    s = LiveSettings(flicker_on_s=0.5, flicker_off_s=0.5)
    on = compose(pipe, s, vis, ir, 0.2)
    assert np.array_equal(on, pipe.fused(vis, ir))  # the same code as wisar fuse
    assert not np.array_equal(on, vis)
    assert np.array_equal(compose(pipe, s, vis, ir, 0.7), vis)  # flicker's off half
    assert compose(pipe, replace_mode(s, "side_by_side"), vis, ir, 0).shape == (48, 128, 3)
    assert np.array_equal(compose(pipe, replace_mode(s, "ir"), vis, ir, 0)[:, :, 1], pipe.aligned_ir(ir))


class _StillReader:
    """A stream that has delivered one frame and goes on (what LiveApp reads of a StreamReader)."""

    def __init__(self, image: np.ndarray, text: str) -> None:
        from stimuli.live.sources import Frame

        self.frames = [Frame(0, 0.0, image)]
        self.on_frame = None
        self.fps, self.received, self.reconnects, self.received_since_open, self.replay_skipped = 30.0, 1, 0, 1, 0
        self.spec = SourceSpec.parse(text)

    def history(self):
        return self.frames

    def newest_index(self) -> int:
        return 0

    def is_stopped(self, now_s=None) -> bool:
        return False

    def close(self) -> None:
        pass


def test_up_and_down_under_the_scene_rule_step_its_k_on_a_real_frame():
    # the live engine on M3SVD 0117_1620 frame 150 (four people walking in smoke) with --threshold scene:
    # Up makes the rule stricter (K 4 -> 4.5: fewer pixels painted, a subset), Down looser, 'a' back; the
    # status line says what t is, the frame is what wisar fuse paints at that K
    from stimuli.live.app import LiveApp, LiveOptions
    from stimuli.video import iter_frames

    vis_path, ir_path = need_m3svd("0117_1620")
    k = 150
    vis = next(f for n, f in enumerate(iter_frames(vis_path)) if n == k)
    ir = next(f for n, f in enumerate(iter_frames(ir_path, grey=True)) if n == k)
    base = FramePipeline(identity_calibration())
    settings = LiveSettings(threshold="scene", option_threshold="scene", flicker_off_s=0.0, lag_auto=False)
    app = LiveApp(_StillReader(vis, "v.mp4"), _StillReader(ir, "i.mp4"), base, settings, LiveOptions())
    try:
        painted = {}
        for key, spec in ((None, "scene:4:1"), ("up", "scene:4.5:1"), ("down", "scene:4:1"), ("down", "scene:3.5:1"),
                          ("a", "scene:4:1")):
            if key:
                app.key(key)
            frame, info = app.render()
            assert app.settings.threshold == spec
            expected = FramePipeline(identity_calibration(), threshold=spec)
            assert np.array_equal(frame, expected.fused(vis, ir))
            grey, t = expected.thresholded(ir)
            assert app.resolved_threshold == t and f"threshold {spec} (paints only above {t})" in info["status"]
            painted.setdefault(spec, np.any(frame != vis, axis=2))
        stricter, default, looser = painted["scene:4.5:1"], painted["scene:4:1"], painted["scene:3.5:1"]
        assert 0 < stricter.sum() < default.sum() < looser.sum()
        assert not (stricter & ~default).any() and not (default & ~looser).any()
        assert app.stats()["settings"]["threshold"] == "scene:4:1"
    finally:
        app.close()


def replace_mode(s: LiveSettings, mode: str) -> LiveSettings:
    from dataclasses import replace

    return replace(s, mode=mode)


# ---------------------------------------------------------------------------------------------- refinement

def test_a_correction_changes_the_warp_as_cv2_warpaffine_moves_the_image():
    cal = identity_calibration()
    c = Correction(1.0, 5.0, -3.0)
    W = corrected_calibration(cal, c).W_ir_to_visible
    # an IR point q is shown at W q = M^-1 q: the aligned IR is the IR image warped by M^-1
    q = np.array([100.0, 200.0, 1.0])
    m = c.matrix()
    assert np.allclose(W @ q / (W @ q)[2], np.linalg.solve(m, q))
    assert alignment_error_px(W, W, (640, 480)) == 0
    assert alignment_error_px(np.eye(3), np.linalg.inv(m), (640, 480)) > 4  # 5.8 px shift, 1 degree


def _real_pair():
    vis_path, ir_path = need_m3svd()
    cv, ci = cv2.VideoCapture(str(vis_path)), cv2.VideoCapture(str(ir_path))
    for _ in range(30):
        cv.read()
        ci.read()
    return cv.read()[1], ci.read()[1]


def _moved(ir: np.ndarray, angle_deg: float, shift: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    h, w = ir.shape[:2]
    T = np.vstack([cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), -angle_deg, 1.0), [0, 0, 1]])
    T[:2, 2] += shift
    return cv2.warpAffine(ir, T[:2], (w, h), flags=cv2.INTER_LINEAR), T


def test_refinement_removes_most_of_a_known_shift_and_rotation_of_a_real_registered_pair():
    visible, ir = _real_pair()
    cal = identity_calibration()
    moved, T = _moved(ir, 1.5, (6.0, -4.0))
    W_true = cal.W_ir_to_visible @ np.linalg.inv(T)  # the moved IR's pixel q came from T^-1 q
    before = alignment_error_px(cal.W_ir_to_visible, W_true, (640, 480))
    ref = Refiner(FramePipeline(cal))
    for _ in range(6):
        ref.update(visible, moved)
    after = alignment_error_px(corrected_calibration(cal, ref.applied).W_ir_to_visible, W_true, (640, 480))
    assert before > 8
    assert after <= 0.5 * before and after < 1.5, (before, after, ref.state())


def test_refinement_leaves_the_calibration_alone_on_the_unmoved_real_pair():
    visible, ir = _real_pair()
    cal = identity_calibration()
    ref = Refiner(FramePipeline(cal))
    for _ in range(6):
        ref.update(visible, ir)
    err = alignment_error_px(corrected_calibration(cal, ref.applied).W_ir_to_visible, cal.W_ir_to_visible, (640, 480))
    assert err < 0.3, ref.state()
    r = ref.last_result
    assert not r.accepted or r.cc_estimate >= r.cc_calibration  # never worse on the frame it measured


def test_refinement_refuses_a_correction_beyond_its_bounds():
    visible, ir = _real_pair()
    moved, _ = _moved(ir, 1.5, (6.0, -4.0))
    ref = Refiner(FramePipeline(identity_calibration()), RefineConfig(max_shift_px=3.0))
    for _ in range(3):
        ref.update(visible, moved)
    assert ref.applied == Correction()
    assert "beyond the bounds" in ref.last_result.reason


# ---------------------------------------------------------------------------------------------- the lag

def _panned(frames: list[np.ndarray], seed: int) -> list[np.ndarray]:
    """Crops of 576x432 following a known shaky path (slow sway + jitter), scaled to 640x480."""
    rng = np.random.default_rng(seed)
    out = []
    for k, f in enumerate(frames):
        t = k / 30.0
        x = int(32 + 20 * math.sin(2 * math.pi * 0.37 * t) + 10 * rng.random())
        y = int(24 + 14 * math.sin(2 * math.pi * 0.53 * t + 1) + 10 * rng.random())
        out.append(cv2.resize(f[y:y + 432, x:x + 576], (640, 480), interpolation=cv2.INTER_LINEAR))
    return out


@pytest.fixture(scope="module")
def panned_real_pair():
    """The first 330 frames of the real pair under one camera pan, seen by both (decoded and panned once for
    both delays below: the frames do not depend on the delay; read-only, so a test cannot spoil the next)."""
    vis_path, ir_path = need_m3svd()
    from stimuli.video import iter_frames

    n = 330
    vis = [f for f, _ in zip(iter_frames(vis_path), range(n))]
    ir = [f for f, _ in zip(iter_frames(ir_path), range(n))]
    path_seed = 3
    pair = _panned(vis, path_seed), _panned(ir, path_seed)  # one camera pan, seen by both
    for frames in pair:
        for f in frames:
            f.setflags(write=False)
    return pair


@pytest.mark.slow
@pytest.mark.parametrize("delay_frames", [0, 4])
def test_the_live_lag_estimate_finds_a_known_delay_of_a_real_pair_within_one_frame(delay_frames, panned_real_pair):
    vis, ir = panned_real_pair
    n = len(vis)
    tv, ti = MotionTrack(), MotionTrack()
    rng = np.random.default_rng(0)
    for k in range(n):  # arrival stamps with 5 ms of jitter; the IR delivers moment k delay frames later
        tv.add(vis[k], 50.0 + k / 30.0 + rng.normal(0, 0.005), k)
        ti.add(ir[k], 50.0 + (k + delay_frames) / 30.0 + rng.normal(0, 0.005), k)
    est = estimate_lag(tv, ti, visible_fps=30.0, ir_fps=30.0)
    assert est.lag_s is not None, est.reason
    assert abs(est.lag_s - delay_frames / 30.0) <= 1 / 30.0, est


def test_thesis_defaults_reach_the_live_settings():
    s = LiveSettings()
    t = THESIS_FUSION
    assert (s.threshold, s.alpha, s.hue_deg, s.flicker_on_s, s.flicker_off_s) == (
        t.threshold, t.alpha, t.hue_deg, t.flicker_on_s, t.flicker_off_s)
