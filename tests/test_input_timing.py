"""Input never waits on drawing, screen-onset hygiene, timing accounting, exit codes, headless.

Outside oracles: the times at which a second thread posted each key into
SDL's queue (``time.perf_counter`` read just before posting), the frame
period, and the files the runner wrote. The real X11 window tests are in
``test_xvfb_runner.py``.
"""

from __future__ import annotations

import json
import re
import threading
import time

import numpy as np
import pytest

from study.clock import RealClock, VirtualClock
from study.forms import KeyInput
from tests.helpers import thesis_screens as TS
from tests.helpers.files import rows

WINDOW = (320, 240)


def _uncertainty(row) -> float:
    m = re.search(r"uncertainty_s=([0-9.]+|inf)", row["detail"])
    assert m, row
    return float(m.group(1))


def _play_with_slow_flips(flip_s: float, key_video_s=(1.0, 2.0, 3.0), n=120, fps=30.0):
    """A 120-frame test pattern with Display.flip taking ``flip_s``; a thread posts 'z' at ``key_video_s``."""
    import pygame

    from study.agents import KeyboardSource
    from study.display import Display
    from study.presentation import play_video
    from study.rig_check import PatternFrames

    display = Display(size=WINDOW)
    clock = RealClock()
    real_flip = display.flip

    def slow_flip():
        real_flip()
        time.sleep(flip_s)

    display.flip = slow_flip
    display.poll_keys(0.0)
    posted: list[float] = []
    log: list[dict] = []
    start = {}

    def poster():
        while "t" not in start:
            time.sleep(0.001)
        for vt in key_video_s:
            while clock.now() < start["t"] + vt:
                time.sleep(0.0005)
            posted.append(clock.now())
            display.post_key("z", "z")

    th = threading.Thread(target=poster, daemon=True)
    th.start()
    try:
        res = play_video(display=display, clock=clock, keys=KeyboardSource(display), frames=PatternFrames(WINDOW, n_frames=n),
                         fps=fps, n_frames=n, log=log.append, on_start=lambda t: start.setdefault("t", t))
        th.join(timeout=5)
        left = pygame.event.get(pygame.KEYDOWN)
    finally:
        display.close()
    return res, log, posted, left


@pytest.mark.slow
@pytest.mark.parametrize("flip_s", [0.040, 0.020])
def test_keys_during_a_video_are_all_logged_within_their_bound_even_when_flips_are_slower_than_a_frame(flip_s):
    res, log, posted, left = _play_with_slow_flips(flip_s)
    keys = [r for r in log if r["event"] == "key"]
    assert len(posted) == 3 and len(keys) == 3, (posted, keys)
    assert left == []  # nothing handed to the next screen
    end = next(r for r in log if r["event"] == "video_end")
    for r, sent in zip(keys, posted):
        unc = _uncertainty(r)
        # the press happened in [t_s - uncertainty, t_s]: the posting time must lie in it
        assert r["t_s"] >= sent and r["t_s"] - unc <= sent + 1e-6, (r, sent)
        assert unc < 0.5  # a loop pass, not the rest of the video (the reported bug: 7 keys stamped 9.79 s)
        assert r["t_s"] <= end["t_s"]
        assert "source=sdl" in r["detail"]


@pytest.mark.slow  # 4 s of real-clock playback
def test_slow_flips_drop_frames_and_the_trial_is_marked_past_the_timing_limits():
    res, log, _, _ = _play_with_slow_flips(0.040, key_video_s=())
    assert res.frames_dropped > 0
    assert res.timing["frames_shown"] == res.frames_shown and res.timing["frames_dropped"] == res.frames_dropped
    assert res.timing["timing_ok"] is False
    failed = next(r for r in log if r["event"] == "timing_failed")
    assert "dropped frames" in failed["detail"] and "> limit 1 %" in failed["detail"]
    end = next(r for r in log if r["event"] == "video_end")
    assert f"dropped={res.frames_dropped}" in end["detail"] and "timing_ok=0" in end["detail"]


def test_trial_timing_names_each_failed_limit_and_by_how_much():
    from study.presentation import PlaybackResult, TimingLimits, trial_timing

    fps = 30.0
    res = PlaybackResult(start_s=10.0, frames_shown=98, frames_dropped=2)
    res.flips = [(i, 10.0 + i / fps) for i in range(98)]
    res.flips[50] = (50, 10.0 + 50 / fps + 0.080)  # 80 ms late: 2.4 periods
    t = trial_timing(res, fps=fps, n_frames=100, limits=TimingLimits())
    assert t["late_max_ms"] == pytest.approx(80.0, abs=1e-6)
    assert t["timing_ok"] is False and len(t["failed"]) == 2
    assert "2.0 % > limit 1 %" in t["failed"][0] and "by 1.0 points" in t["failed"][0]
    assert "80.0 ms > limit 66.7 ms" in t["failed"][1] and "by 13.3 ms" in t["failed"][1]
    res.flips[50] = (50, 10.0 + 50 / fps + 0.010)
    res.frames_dropped = 1
    ok = trial_timing(res, fps=fps, n_frames=100)
    assert ok["timing_ok"] is True and ok["failed"] == []


def test_modifier_keys_alone_are_not_key_presses_and_the_first_poll_has_no_finite_bound():
    import pygame

    from study.agents import KeyboardSource
    from study.display import Display

    display = Display(size=WINDOW)
    try:
        display.poll_keys(0.0)
        for code in (pygame.K_LCTRL, pygame.K_RSHIFT, pygame.K_LALT, pygame.K_CAPSLOCK):
            pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=code, mod=0, unicode="", scancode=0))
        pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_z, mod=pygame.KMOD_LSHIFT,
                                             unicode="Z", scancode=0))
        src = KeyboardSource(display)
        got = src.poll(5.0)
        assert [(k.key, k.source) for k in got] == [("z", "sdl")] and got[0].uncertainty_s == float("inf")
        display.post_key("x", "x")
        got = src.poll(5.25)
        assert [(k.key, k.t_s, k.uncertainty_s) for k in got] == [("x", 5.25, pytest.approx(0.25))]
    finally:
        display.close()


# ---------------------------------------------------------------- screen-onset hygiene


class _StampedKeys:
    """Key presses with their own times (like the psychtoolbox source), returned once their time has come."""

    keyboard = "test"

    def __init__(self, presses):
        self.presses = sorted(presses, key=lambda k: k.t_s)

    def poll(self, now_s):
        out = [k for k in self.presses if k.t_s <= now_s]
        self.presses = [k for k in self.presses if k.t_s > now_s]
        return out

    def hold_until(self, t_s):
        pass

    def next_due_s(self):
        return self.presses[0].t_s if self.presses else None

    def stuck(self):
        return False

    def on_text_screen(self, name):
        pass


class _Events:
    def __init__(self):
        self.rows = []

    def write(self, row):
        self.rows.append(dict(row))


def _runner(presses, *, min_screen_s=0.5, start_s=10.0):
    from stimuli.fusion.modes import read_protocol
    from study.display import Display
    from study.session import SessionConfig, _Runner

    r = _Runner(SessionConfig(run=1, set_path="unused", min_screen_s=min_screen_s))
    r.protocol = read_protocol()  # the preset's screens (prepare() reads the set's)
    r.display = Display(size=WINDOW)
    r.clock = VirtualClock(offset_s=start_s)
    r.source = _StampedKeys(presses)
    r.agent_name = "test"
    r.logs = {"events": _Events()}
    return r


def test_keys_before_a_screen_and_advance_keys_inside_its_minimum_time_never_act_on_it():
    # queued during the screen before (9.99 s), then inside this screen's first 0.5 s, then one
    # that counts, then a second one in the same poll batch (a double press)
    presses = [KeyInput("space", " ", 9.99), KeyInput("space", " ", 10.1), KeyInput("return", "\r", 10.3),
               KeyInput("space", " ", 10.6), KeyInput("space", " ", 10.6)]
    r = _runner(presses)
    try:
        r.clock.advance(0.0)
        r.text_screen("instructions_1", "instructions", "Instructions (1 of 3)", ("text",))
        left_at = r.clock.now()
    finally:
        r.display.close()
    ev = r.logs["events"].rows
    discarded = [(e["key"], round(e["t_s"], 3), e["detail"].split(";")[0]) for e in ev if e["event"] == "key_discarded"]
    assert left_at == pytest.approx(10.6)
    assert discarded == [("space", 9.99, "instructions_1: pressed before the screen was drawn"),
                         ("space", 10.1, "instructions_1: advance key within the screen's first 0.5 s"),
                         ("return", 10.3, "instructions_1: advance key within the screen's first 0.5 s"),
                         ("space", 10.6, "instructions_1: pressed after the screen was answered")]
    assert [e["event"] for e in ev].index("screen") == 1  # the stale key is discarded before the screen is shown


def test_a_double_enter_on_a_form_does_not_skip_the_next_screen():
    from study import forms

    presses = [KeyInput("3", "3", 10.7), KeyInput("return", "\r", 10.8), KeyInput("return", "\r", 10.8),
               KeyInput("space", " ", 12.0)]
    r = _runner(presses)
    try:
        q = forms.NumberQuestion("post_video:high_tones_reported", "How many?", max_value=99)
        r._run_form(q, "study")
        assert q.value == 3
        r.clock.advance(0.05)
        r.text_screen("announce_one_tone", "study", "Next video", ("one tone",), hint=TS.SCREENS.announce_hint)
        assert r.clock.now() == pytest.approx(12.0)  # the announcement waited for its own space
    finally:
        r.display.close()
    d = [e for e in r.logs["events"].rows if e["event"] == "key_discarded"]
    assert [(e["key"], e["detail"].split(";")[0]) for e in d] == [
        ("return", "post_video:high_tones_reported: pressed after the screen was answered")]


def test_an_enter_on_an_empty_number_field_shows_its_message_even_inside_the_minimum_time():
    from study import forms

    presses = [KeyInput("return", "\r", 10.1), KeyInput("4", "4", 10.8), KeyInput("return", "\r", 10.9)]
    r = _runner(presses)
    shown = []
    real_draw = r.display.draw_form
    r.display.draw_form = lambda view: (shown.append(view.message), real_draw(view))
    try:
        q = forms.NumberQuestion("post_video:missed_reported", "How many?", max_value=99)
        r._run_form(q, "study")
    finally:
        r.display.close()
    assert q.value == 4
    assert shown[:2] == ["", "Please type a number first."]  # the first (early) Enter already says why
    (row,) = [e for e in r.logs["events"].rows if e["event"] == "key_discarded"]  # and is logged as not acting
    assert row["key"] == "return" and "refused: Please type a number first." in row["detail"]


def test_instruction_pages_can_be_paged_back_with_backspace():
    presses = [KeyInput("space", " ", 11.0), KeyInput("backspace", "", 12.0), KeyInput("space", " ", 13.0),
               KeyInput("space", " ", 14.0), KeyInput("space", " ", 15.0)]
    r = _runner(presses)
    r.form_item = lambda item: None  # stop after the instructions

    class _Stop(Exception):
        pass

    def stop():
        raise _Stop

    r.examples = stop
    r.answered = set()
    r.progress = lambda **kw: None
    try:
        with pytest.raises(_Stop):
            r.run()
    finally:
        r.display.close()
    shown = [e["detail"] for e in r.logs["events"].rows if e["event"] == "screen"]
    assert shown == ["instructions_1", "instructions_2", "instructions_1", "instructions_2", "instructions_3"]


# ---------------------------------------------------------------- session files, CLI


@pytest.fixture(scope="module")
def stim(short_synth_set):
    return short_synth_set


def test_responses_and_session_json_carry_each_trials_timing(stim, tmp_path):
    from study.agents import OracleAgent
    from wisar_common.formats.session import RESPONSE_COLUMNS
    from study.session import SessionConfig, run_session

    # undrawn videos: the same session files (tests/test_frame_cache.py)
    folder = run_session(SessionConfig(run=4, set_path=stim, sessions_dir=tmp_path, audio="none", clock="virtual",
                                       window_size=WINDOW), agent=OracleAgent(), draw_videos=False)
    resp = rows(folder / "responses.csv")
    assert list(resp[0]) == list(RESPONSE_COLUMNS)
    s = json.loads((folder / "session.json").read_text())
    assert len(s["timing"]) == len(resp)
    for r, t in zip(resp, s["timing"]):
        assert (r["phase"], r["trial"]) == (t["phase"], str(t["trial"]))
        assert int(r["frames_shown"]) == t["frames_shown"] > 0 and int(r["frames_dropped"]) == 0
        assert r["timing_ok"] == "1" and t["failed"] == []
    assert s["keyboard"] == "script"


def test_analysis_leaves_out_a_trial_that_failed_the_timing_limits_unless_told(stim, tmp_path):
    from analysis.scoring import ScoringConfig, score_study
    from stimuli.stimulus_set import load_set
    from study.agents import OracleAgent
    from wisar_common.formats.session import EVENT_COLUMNS, CsvLog
    from study.session import SessionConfig, run_session

    folder = run_session(SessionConfig(run=5, set_path=stim, sessions_dir=tmp_path / "s", audio="none",
                                       clock="virtual", window_size=WINDOW), agent=OracleAgent(),
                         draw_videos=False)  # undrawn: the same files (tests/test_frame_cache.py)
    ev = rows(folder / "events.csv")
    end = next(e for e in ev if e["event"] == "video_end" and e["phase"] == "study" and e["trial"] == "3")
    log = CsvLog(folder / "events.csv", EVENT_COLUMNS)
    log.write({**end, "event": "timing_failed", "detail": "dropped frames 9 of 90 = 10.0 % > limit 1 %"})
    log.close()
    sset = load_set(stim)
    out = score_study(tmp_path / "s", sset)
    assert sorted(out.trials["position"]) == [1, 2, 4, 5, 6, 7, 8]
    assert any("trial 3" in n and "timing" in n and "left out" in n for n in out.notes)
    both = score_study(tmp_path / "s", sset, config=ScoringConfig(include_timing_failures=True))
    assert sorted(both.trials["position"]) == list(range(1, 9))


def test_an_aborted_session_exits_3_and_a_completed_one_0(stim, tmp_path, monkeypatch, capsys):
    import study.session as S
    from wisar.cli import main

    def fake(status):
        def run_session(config, agent=None):
            f = tmp_path / status
            f.mkdir()
            (f / "session.json").write_text(json.dumps({"status": status}))
            return f
        return run_session

    base = ["run", "--run", "1", "--set", str(stim), "--agent", "oracle", "--clock", "virtual", "--audio", "none"]
    monkeypatch.setattr(S, "run_session", fake("aborted"))
    assert main(base) == S.EXIT_ABORTED == 3
    monkeypatch.setattr(S, "run_session", fake("completed"))
    assert main(base) == 0


@pytest.mark.parametrize("bad", [["--screen-size", "0x0"], ["--keyboard", "joystick"], ["--min-screen-s", "-1"]])
def test_bad_screen_size_keyboard_or_minimum_time_exit_2_with_one_line(stim, tmp_path, bad):
    import subprocess
    import sys

    from tests.helpers.env import headless_env

    p = subprocess.run([sys.executable, "-m", "wisar.cli", "run", "--run", "1", "--set", str(stim), "--sessions",
                        str(tmp_path), "--agent", "oracle", "--clock", "virtual", "--audio", "none", *bad],
                       capture_output=True, text=True, env=headless_env(), timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert bad[0] in p.stderr and not any(tmp_path.iterdir())


def test_a_headless_fullscreen_window_takes_the_screen_size(stim, tmp_path, monkeypatch):
    from study.agent_api import KeyPress
    from study.agents import OracleAgent
    from wisar.cli import main

    # the size is the point, not the videos: the oracle aborts (the experimenter's keys) 0.1 s into the first
    # video, after every screen before it was drawn and shot at 1600x900 (a whole session of videos drawn at
    # that size and saved is some 7 CPU-s)
    monkeypatch.setattr(OracleAgent, "plan_video", lambda self, trial: [KeyPress(0.1, "ctrl+shift+q")])
    shots = tmp_path / "shots"
    code = main(["run", "--run", "2", "--set", str(stim), "--sessions", str(tmp_path / "s"), "--agent", "oracle",
                 "--clock", "virtual", "--audio", "none", "--fullscreen", "--screen-size", "1600x900",
                 "--screenshots", str(shots)])
    assert code == 3  # aborted by the experimenter
    import cv2

    img = cv2.imread(str(shots / "consent_1.png"))
    assert img.shape[:2] == (900, 1600)
    s = json.loads((tmp_path / "s" / "run-0002" / "session.json").read_text())
    assert s["display"]["size"] == [1600, 900]


# ---------------------------------------------------------------- looks


def test_the_confirmation_sits_right_under_the_video_in_both_display_methods_and_covers_none_of_it(stim):
    from wisar_common.formats.calibration import load_calibration
    from stimuli.fusion import Flicker, FramePipeline
    from stimuli.stimulus_set import load_set
    from study.display import Display
    from study.composer import frame_composer

    import cv2

    sset = load_set(stim)
    v = sset.study_videos[0]
    vis = cv2.VideoCapture(str(v.visible)).read()[1]
    ir = cv2.cvtColor(cv2.VideoCapture(str(v.ir)).read()[1], cv2.COLOR_BGR2GRAY)
    pipe = FramePipeline(load_calibration(sset.calibration))
    display = Display(size=(1920, 1080))
    gaps = {}
    try:
        for mode in ("side_by_side", "combined"):
            frame = frame_composer(mode, pipe, Flicker(0.5, 0.5), fps=v.fps, size=display.video_area,
                                   fit_only=True)(0, vis, ir)
            display.draw_frame(frame, confirmation="Person marked")
            (fx, fy, fw, fh), (cx, cy, cw, ch) = display.frame_and_text_rects()
            assert cy >= fy + fh and cy + ch <= 1080  # below the video, on the screen
            gaps[mode] = cy - (fy + fh)
            if mode == "side_by_side":
                row = frame[fh // 2]
                grey = np.flatnonzero((row == 128).all(axis=1))
                assert grey.size >= 4 and np.all(np.diff(grey[:4]) == 1)  # a divider at least 4 px wide
    finally:
        display.close()
    assert gaps["side_by_side"] == gaps["combined"]


def test_a_form_keeps_its_layout_when_the_warning_line_or_the_explanation_box_appears():
    from study import forms
    from study.display import Display

    display = Display(size=(1280, 720))
    try:
        q = forms.ChoiceQuestion(TS.PRE_TRAINING[0])
        h0 = display._layout(q.view(), 27)[1]
        q.handle(KeyInput("return", "\r"))  # refused: the warning line appears
        assert q.view().message
        h1 = display._layout(q.view(), 27)[1]
        q.handle(KeyInput("2", "2"))  # "Yes, Explain": the text box opens and the hint says digits type there
        assert "digits" in q.view().hint and q.view().show_text
        h2 = display._layout(q.view(), 27)[1]
    finally:
        display.close()
    assert h0 == h1
    assert abs(h2 - h0) <= 27 * 1.25  # the box's place was reserved (at most its first line's wrap differs)


def test_announcement_and_instruction_wording():
    from study import forms

    title, paras = forms.tone_announcement(TS.SCREENS, ("high", "low"))
    text = " ".join(paras)
    assert "space bar" not in text and TS.SCREENS.announce_hint.startswith("Press the space bar when you are ready")
    assert "at any time during the study" not in TS.INSTRUCTIONS[0]
    assert "already agreed to the Consent Form" in TS.INSTRUCTIONS[5]


def test_a_decoder_behind_skips_composing_the_frames_the_player_has_dropped(stim):
    from stimuli.stimulus_set import load_set
    from study.presentation import FrameSource

    v = load_set(stim).study_videos[0]
    composed = []

    def compose(i, vis, ir):
        composed.append(i)
        return vis

    src = FrameSource(v.visible, v.ir, compose=compose, n_frames=v.frames, ahead=2)
    try:
        first = src.get(0)
        src.skip_to(60)  # the player is at frame 60's time: 1-59 will be dropped
        f60 = src.get(60)
        import cv2

        cap = cv2.VideoCapture(str(v.visible))
        cap.set(cv2.CAP_PROP_POS_FRAMES, 60)
        want = cap.read()[1]
        cap.release()
    finally:
        src.close()
    assert first is not None and np.array_equal(f60, want)  # the right frame after skipping (OpenCV seek)
    assert len([i for i in composed if 0 < i < 60]) <= 4  # at most the few decoded ahead before the hint
    assert src.skipped >= 50


def test_example_labels_come_from_the_sets_own_descriptions_then_the_variant_then_the_kind(stim, tmp_path):
    import shutil

    from wisar_common.errors import InputError
    from stimuli.stimulus_set import load_set
    from study.session import target_descriptions, target_label

    own = tmp_path / "set"
    shutil.copytree(stim, own)
    m = json.loads((own / "manifest.json").read_text())
    m["target_descriptions"] = {"dark_warm": "a hiker in a dark jacket"}
    (own / "manifest.json").write_text(json.dumps(m))
    d = target_descriptions(load_set(own))
    assert target_label("person", "dark_warm", default="a person lying down", descriptions=d) == \
        "A hiker in a dark jacket"
    assert target_label("person", "white_blanket", default="a person lying down", descriptions=d) == \
        "A person under a white blanket"
    assert target_label("circle", "blue_tarp", default="a red circle") == "A red circle (blue tarp)"
    assert target_label("person", "person_in_smoke", default="a person") == "Person in smoke"  # not "lying down"
    m["target_descriptions"] = ["not", "an", "object"]
    (own / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(InputError, match="target_descriptions"):
        target_descriptions(load_set(own))


def test_psychtoolbox_key_codes_become_the_key_names_the_forms_use():
    from study.ptb_keyboard import key_name

    # (X key code, CookedKey) pairs as psychtoolbox reported them under Xvfb for keys sent by xdotool
    assert key_name(52, 122) == ("z", "z") and key_name(61, 47) == ("/", "/")
    assert key_name(36, 13) == ("return", "\r") and key_name(104, 13) == ("return", "\r")  # keypad Enter
    assert key_name(65, 32) == ("space", " ") and key_name(22, 8) == ("backspace", "\b")
    assert key_name(111, 0) == ("up", "") and key_name(116, 0) == ("down", "")
    assert key_name(10, 49) == ("1", "1") and key_name(89, 51) == ("3", "3")  # a keypad digit: its digit
    assert key_name(24, 17, ctrl=True, shift=True) == ("ctrl+shift+q", "\x11")
    assert key_name(52, 90, shift=True) == ("z", "Z")
    for modifier in (37, 105, 50, 62, 64, 108, 133, 66):  # Ctrl, Shift, Alt, Super, Caps Lock on their own
        assert key_name(modifier, 0) is None


def test_an_unusable_keyboard_source_is_one_clear_error_and_auto_falls_back_to_sdl():
    from wisar_common.errors import InputError
    from study.display import Display
    from study.ptb_keyboard import open_keyboard

    display = Display(size=WINDOW)
    try:
        with pytest.raises(InputError, match="--keyboard must be one of"):
            open_keyboard("joystick", display, RealClock())
        with pytest.raises(InputError, match="needs the real clock"):
            open_keyboard("ptb", display, VirtualClock())
        assert open_keyboard("auto", display, RealClock()).keyboard == "sdl"  # the dummy driver is not X11
    finally:
        display.close()


def test_the_rig_check_names_each_failed_limit_and_by_how_much(capsys):
    from wisar.cli import main
    from study.rig_check import rig_failures

    stats = {"frames_dropped": 3, "interval_sd_ms": 2.31, "late_max_ms": 80.0}
    failed = rig_failures(stats, {"missing": ["low"]}, fps=30.0)
    assert failed == ["dropped frames: 3 > limit 0 (by 3)", "flip interval SD: 2.31 ms > limit 1 ms (by 1.31 ms)",
                      "max lateness: 80.0 ms > limit 66.7 ms (by 13.3 ms)", "tones: ['low'] did not play"]
    assert rig_failures({"frames_dropped": 0, "interval_sd_ms": 0.4, "late_max_ms": 3.0}, None, fps=30.0) == []
    code = main(["run", "--check", "--audio", "none", "--check-seconds", "0.5", "--window", "320x240"])
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] == (report["failed"] == []) and code == (0 if report["ok"] else 1)
    assert report["limits"]["max_late_ms"] == pytest.approx(2000 / 30)
    assert report["display"]["framebuffer_acceleration"] == "0"  # the X11 shared-memory surface (docs/study.md)


@pytest.mark.slow  # over 1 s of CPU (CONTRIBUTING: the fast suite)
def test_a_video_waits_for_its_decoding_lead_before_the_first_flip_and_discards_keys_meanwhile():
    """A frame source that is slow to warm up (a loaded machine) delays the start instead of dropping frames."""
    from study.display import Display
    from study.presentation import play_video
    from study.rig_check import PatternFrames

    class WarmingUp(PatternFrames):
        """Frames come 20 ms apart until 12 are ready (threads starting under load), then as fast as asked."""

        def __init__(self, size, n_frames, t0):
            super().__init__(size, n_frames=n_frames)
            self.t0 = t0

        def filled(self):
            return time.perf_counter() - self.t0 >= 0.24

        def ready(self):
            return True

    display = Display(size=WINDOW)
    clock = RealClock()
    t0 = clock.now()
    early = KeyInput("z", "z", t0 + 0.05, uncertainty_s=0.001, source="test")  # during the pre-roll
    log: list[dict] = []
    try:
        res = play_video(display=display, clock=clock, keys=_StampedKeys([early]),
                         frames=WarmingUp(WINDOW, 30, time.perf_counter()), fps=30.0, n_frames=30, log=log.append)
    finally:
        display.close()
    assert res.start_s >= t0 + 0.24  # the first flip came after the lead was there
    # (frames are ready at once after the pre-roll, so drops could only come from a loaded machine's
    # real clock, which is not what this tests: they are only accounted for)
    assert res.frames_shown + res.frames_dropped == 30 and res.keys == []
    discarded = [r for r in log if r["event"] == "key_discarded"]
    assert len(discarded) == 1 and discarded[0]["t_s"] == early.t_s and "first frame" in discarded[0]["detail"]


def test_resize_frame_halves_exactly_like_opencv_area_and_stays_close_to_it_at_other_factors():
    import cv2

    from study.display import resize_frame

    rng = np.random.default_rng(3)
    frame = cv2.GaussianBlur(rng.integers(0, 256, (480, 1280, 3), dtype=np.uint8), (0, 0), 2.0)
    half = resize_frame(frame, (640, 240))
    assert np.array_equal(half, cv2.resize(frame, (640, 240), interpolation=cv2.INTER_AREA))
    for size in ((634, 238), (640, 430), (1500, 560)):  # a side-by-side pair into a video area; mild; upscale
        ours = resize_frame(frame, size).astype(int)
        ref = cv2.resize(frame, size, interpolation=cv2.INTER_AREA if size[0] < 1280 else cv2.INTER_LINEAR)
        assert ours.shape == ref.shape and np.abs(ours - ref.astype(int)).mean() < 2.0


def test_the_wait_sleeps_between_input_polls_and_spins_only_on_its_last_step():
    """Spinning (RealClock.sleep_until's last 0.2 ms) at every 0.5 ms poll held the GIL and a core for 40 % of
    each wait; now only the final step to the target goes through the clock, the polls in between sleep."""
    from study.presentation import wait_for

    class CountingClock(RealClock):
        def __init__(self):
            super().__init__()
            self.waits: list[float] = []

        def sleep_until(self, t_s):
            self.waits.append(t_s)
            super().sleep_until(t_s)

    clock = CountingClock()
    polls: list[float] = []
    target = clock.now() + 0.03
    assert wait_for(clock, target, poll=lambda now: polls.append(now) or True, poll_interval_s=0.0005)
    assert clock.now() >= target
    # at most one spin-ended step, at the target (none if a sleep woke past it); the old loop made ~60 of them
    assert clock.waits in ([], [target])
    assert polls and all(p < target for p in polls)  # (how many depends on the scheduler, not asserted)
    assert all(b > a for a, b in zip(polls, polls[1:]))
    # a poll that says stop (the abort key) ends the wait at once, before the target
    stop_clock = CountingClock()
    far = stop_clock.now() + 10.0
    assert not wait_for(stop_clock, far, poll=lambda now: False)
    assert stop_clock.now() < far and stop_clock.waits == []
    # a virtual clock jumps to the next scripted key press, then to the target, without sleeping
    v = VirtualClock()
    seen: list[float] = []
    dues = iter([0.25, None])
    assert wait_for(v, 1.0, poll=lambda now: seen.append(now) or True, next_due_s=lambda: next(dues, None))
    assert seen == [0.0, 0.25] and v.now() == 1.0


def test_the_decoding_threads_keep_off_one_cpu_for_the_presenting_thread_and_the_display_server(monkeypatch, stim):
    import os

    import cv2

    from stimuli.stimulus_set import load_set
    from study import presentation
    from study.presentation import FrameSource, worker_cpus

    for allowed, want in (({0, 1, 2, 3}, {1, 2, 3}), ({2, 7}, {7}), ({5}, None)):
        monkeypatch.setattr(presentation.os, "sched_getaffinity", lambda pid, a=allowed: set(a))
        assert worker_cpus() == (None if want is None else frozenset(want))
    monkeypatch.undo()
    mine = os.sched_getaffinity(0)
    if len(mine) < 2:
        pytest.skip("one CPU: nothing to reserve")
    v = load_set(stim).study_videos[0]
    threads_before = cv2.getNumThreads()
    seen = {}
    for reserve in (True, False):
        src = FrameSource(v.visible, v.ir, compose=lambda i, vis, ir: vis, n_frames=v.frames, ahead=2,
                          reserve_cpu=reserve)
        try:
            src.get(3)  # both threads have started and work
            seen[reserve] = [os.sched_getaffinity(t.native_id) for t in (src._thread, src._composer)]
            threads = cv2.getNumThreads()
        finally:
            src.close()
        if reserve:
            assert src.cpus == frozenset(mine - {min(mine)})
            assert seen[True] == [set(src.cpus)] * 2 and threads == len(src.cpus)  # OpenCV's own pool too
            cv2.setNumThreads(threads_before)
        else:
            assert src.cpus is None and seen[False] == [mine] * 2 and threads == threads_before
    assert os.sched_getaffinity(0) == mine  # the calling (presenting) thread keeps every CPU


def test_a_simulated_session_on_the_virtual_clock_leaves_the_cpus_and_opencvs_threads_alone(monkeypatch, stim, tmp_path):
    import cv2

    from study.agents import OracleAgent
    from study.session import SessionConfig, run_session

    calls = []
    monkeypatch.setattr(cv2, "setNumThreads", lambda n: calls.append(n))
    folder = run_session(SessionConfig(run=1, set_path=stim, sessions_dir=tmp_path, audio="none", clock="virtual",
                                       window_size=WINDOW), agent=OracleAgent())
    s = json.loads((folder / "session.json").read_text())
    assert calls == [] and s["status"] == "completed"
    assert s["display"]["framebuffer_acceleration"] == "0"


def test_a_sandbox_that_forbids_pinning_threads_still_decodes_the_video_unpinned(monkeypatch, stim):
    from stimuli.stimulus_set import load_set
    from study import presentation
    from study.presentation import FrameSource

    if presentation.worker_cpus() is None:
        pytest.skip("one CPU or no affinity calls: nothing is pinned")

    def forbidden(pid, cpus):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(presentation.os, "sched_setaffinity", forbidden)
    v = load_set(stim).study_videos[0]
    src = FrameSource(v.visible, v.ir, compose=lambda i, vis, ir: vis, n_frames=v.frames, ahead=2)
    try:
        frames = [src.get(i) for i in range(5)]
    finally:
        src.close()
    import cv2

    cap = cv2.VideoCapture(str(v.visible))
    first = cap.read()[1]
    cap.release()
    assert all(f is not None for f in frames) and np.array_equal(frames[0], first) and src.error is None
    assert src.cpus is None
