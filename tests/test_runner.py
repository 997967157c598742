"""The session runner end to end, headless: oracle session, key timing, abort, bad input, schedule.

Outside oracles: the schedule (make_schedule, the tones it scheduled), the
targets CSVs of the synthetic set (ground truth of when each target enters
view), hashlib for the recorded hashes, the csv module for the files.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import subprocess
import sys

import pytest

from stimuli.stimulus_set import load_set, load_targets
from study.agents import OracleAgent, ScriptedSource
from study.agent_api import KeyPress
from study.clock import VirtualClock
from wisar_common.formats.session import EVENT_COLUMNS, QUESTIONNAIRE_COLUMNS, RESPONSE_COLUMNS
from study.schedule import make_schedule
from study.session import SessionConfig, run_session
from tests.helpers.env import headless_env
from tests.helpers.files import header, rows

WINDOW = (320, 240)


@pytest.fixture(scope="module")
def stim(short_synth_set):
    return short_synth_set


def config(stim, sessions, run, **kw):
    return SessionConfig(run=run, set_path=stim, sessions_dir=sessions, audio="none", clock="virtual",
                         window_size=WINDOW, **kw)


@pytest.fixture(scope="module")
def oracle_session(stim, tmp_path_factory):
    base = tmp_path_factory.mktemp("oracle")
    folder = run_session(config(stim, base / "sessions", 6, screenshots_dir=base / "shots"), agent=OracleAgent())
    return folder, base / "shots"


def test_oracle_session_writes_every_file_with_the_documented_columns(oracle_session, stim):
    folder, _ = oracle_session
    assert folder.name == "run-0006"
    assert header(folder / "events.csv") == list(EVENT_COLUMNS)
    assert header(folder / "responses.csv") == list(RESPONSE_COLUMNS)
    assert header(folder / "questionnaire.csv") == list(QUESTIONNAIRE_COLUMNS)
    s = json.loads((folder / "session.json").read_text())
    assert s["format"] == "wisar-session/1" and s["status"] == "completed"
    assert (s["agent"], s["clock"], s["audio"], s["run"]) == ("oracle", "virtual", "none", 6)
    assert s["set"]["manifest_sha256"] == hashlib.sha256((stim / "manifest.json").read_bytes()).hexdigest()
    assert s["set"]["calibration_sha256"] == hashlib.sha256((stim / "calibration.json").read_bytes()).hexdigest()
    assert s["config"]["run"] == 6 and s["config"]["threshold"] is None  # None: the set's settings, recorded:
    assert s["fusion"] == {"threshold": 150, "alpha": 0.5, "hue_deg": 300.0, "flicker_on_s": 0.5, "flicker_off_s": 0.5}
    assert s["started_at"] and s["ended_at"] and s["resumes"] == [] and s["software_version"]


def test_the_schedule_written_is_the_runs_schedule_and_is_the_order_shown(oracle_session, stim):
    folder, _ = oracle_session
    sched = json.loads((folder / "schedule.json").read_text())
    assert sched == json.loads(json.dumps(make_schedule(6, load_set(stim))))
    study = [r for r in rows(folder / "responses.csv") if r["phase"] == "study"]
    assert [(int(r["trial"]), r["video_id"], r["display"], r["task"]) for r in study] == \
        [(t["position"], t["video_id"], t["display"], t["task"]) for t in sched["trials"]]
    training = [r for r in rows(folder / "responses.csv") if r["phase"] == "training"]
    assert [(r["video_id"], r["display"], r["task"]) for r in training] == \
        [(t["video_id"], t["display"], t["task"]) for t in sched["training"]]


def test_questionnaire_has_consent_appendix_b_and_c_rows(oracle_session):
    folder, _ = oracle_session
    got = [(r["form"], r["item"], r["answer"]) for r in rows(folder / "questionnaire.csv")]
    assert got[0] == ("consent", "1", "I agree")
    assert [g[:2] for g in got[1:7]] == [("pre_training", str(i)) for i in range(1, 7)]
    assert got[1][2] == "No" and got[2][2] == "Expert"
    assert [g[:2] for g in got[7:]] == [("followup", str(i)) for i in range(1, 6)]


def test_tones_play_at_the_scheduled_times_and_the_oracle_reports_their_counts(oracle_session):
    folder, _ = oracle_session
    sched = json.loads((folder / "schedule.json").read_text())
    ev = rows(folder / "events.csv")
    resp = {(r["phase"], r["trial"]): r for r in rows(folder / "responses.csv")}
    for t in sched["trials"]:
        mine = [e for e in ev if e["phase"] == "study" and e["trial"] == str(t["position"])]
        start = float(next(e for e in mine if e["event"] == "video_start")["t_s"])
        onsets = [(e["detail"], float(e["t_s"]) - start) for e in mine if e["event"] == "tone_onset"]
        want = sorted((x["pitch"], x["onset_s"]) for x in t["tones"])
        assert len(onsets) == len(want)
        for (p, got_s), (wp, want_s) in zip(sorted(onsets, key=lambda o: o[1]), sorted(want, key=lambda w: w[1])):
            assert p == wp and got_s == pytest.approx(want_s, abs=1e-5)
        r = resp[("study", str(t["position"]))]
        assert int(r["high_tones_reported"]) == sum(x["pitch"] == "high" for x in t["tones"])
        if t["task"] == "one_tone":
            assert r["low_tones_reported"] == ""
        else:
            assert int(r["low_tones_reported"]) == sum(x["pitch"] == "low" for x in t["tones"])
        assert (r["missed_reported"], r["marked_all_confidence"], r["tone_confidence"]) == ("0", "0", "0")


def test_every_frame_is_flipped_once_and_the_oracle_keys_land_half_a_second_after_each_target(oracle_session, stim):
    folder, _ = oracle_session
    sset = load_set(stim)
    ev = rows(folder / "events.csv")
    for t in json.loads((folder / "schedule.json").read_text())["trials"]:
        video = sset.video(t["video_id"])
        mine = [e for e in ev if e["phase"] == "study" and e["trial"] == str(t["position"])]
        flips = [int(e["frame"]) for e in mine if e["event"] == "flip"]
        assert flips == list(range(video.frames))
        assert not [e for e in mine if e["event"] == "frame_drop"]
        end = next(e for e in mine if e["event"] == "video_end")
        assert float(end["video_t_s"]) == pytest.approx(video.frames / video.fps, abs=1e-5)
        targets = load_targets(video.targets)
        first = targets.groupby("target_id").agg(frame=("frame", "min"), kind=("kind", "first"))
        want = sorted((min(f / video.fps + 0.5, video.frames / video.fps - 0.5 / video.fps),
                       "z" if k == "person" else "x") for f, k in zip(first["frame"], first["kind"]))
        keys = sorted((float(e["video_t_s"]), e["key"], int(e["frame"])) for e in mine if e["event"] == "key")
        assert [(round(a, 5), b) for a, b, _ in keys] == [(round(a, 5), b) for a, b in want]
        for vt, _, frame in keys:
            assert frame == min(video.frames - 1, math.floor(vt * video.fps + 1e-3))  # t_s is logged to 1 us
    times = [float(e["t_s"]) for e in ev]
    assert times == sorted(times)  # one monotonic clock


def test_screenshots_cover_every_distinct_screen(oracle_session):
    _, shots = oracle_session
    names = {p.stem for p in shots.glob("*.png")}
    want = {"consent_1", "instructions_1", "instructions_2", "instructions_3", "examples", "announce_one_tone",
            "announce_two_tone", "video_combined", "video_side_by_side", "video_combined_confirmation",
            "video_side_by_side_confirmation", "post_video_missed_reported", "post_video_low_tones_reported",
            "training_repeat", "thanks"} | {f"pre_training_{i}" for i in range(1, 7)} \
        | {f"followup_{i}" for i in range(1, 6)}
    assert want <= names


class _TimedAgent(OracleAgent):
    """Presses given keys at given video times in every video."""

    name = "timed"

    def __init__(self, presses):
        super().__init__()
        self.presses = presses

    def plan_video(self, trial):
        return [KeyPress(t, k) for t, k in self.presses]


def test_keys_posted_at_known_video_times_land_on_the_frame_on_screen(stim, tmp_path):
    from study.display import Display, scale_to_window
    from study.presentation import FrameSource, play_video

    video = load_set(stim).video("v1")
    fps = video.fps
    # inside a frame, exactly at a flip, and just before one
    plan = [((3 + 0.5) / fps, "z"), (10 / fps, "x"), (17 / fps - 1e-4, "/"), (40.25 / fps, "z")]
    source = ScriptedSource(_TimedAgent(plan))
    source.on_video(None)
    display = Display(size=WINDOW)
    frames = FrameSource(video.visible, video.ir, compose=lambda i, v, ir: scale_to_window(v, WINDOW),
                         n_frames=video.frames)
    log = []
    try:
        res = play_video(display=display, clock=VirtualClock(offset_s=12.0), keys=source, frames=frames, fps=fps,
                         n_frames=video.frames, log=log.append, on_start=source.on_video_start)
    finally:
        frames.close()
        display.close()
    keys = [r for r in log if r["event"] == "key"]
    assert [(r["key"], r["frame"]) for r in keys] == [("z", 3), ("x", 10), ("/", 16), ("z", 40)]
    for r, (t, _) in zip(keys, plan):
        assert r["video_t_s"] == pytest.approx(t, abs=1e-9) and r["t_s"] == pytest.approx(12.0 + t, abs=1e-9)
    assert res.frames_shown == video.frames and res.frames_dropped == 0


class _AbortingAgent(OracleAgent):
    name = "aborter"

    def plan_video(self, trial):
        if trial.phase == "study" and trial.trial == 2:
            return [KeyPress(0.5, "z"), KeyPress(1.0, "ctrl+shift+q")]
        return super().plan_video(trial)


def test_abort_key_ends_the_session_as_aborted_and_keeps_the_data(stim, tmp_path):
    # undrawn videos: the same session files (tests/test_frame_cache.py)
    folder = run_session(config(stim, tmp_path / "s", 2), agent=_AbortingAgent(), draw_videos=False)
    s = json.loads((folder / "session.json").read_text())
    assert s["status"] == "aborted"
    ev = rows(folder / "events.csv")
    assert [e["event"] for e in ev[-2:]] == ["abort", "session_end"]
    trial2 = [e for e in ev if e["phase"] == "study" and e["trial"] == "2"]
    assert [e["key"] for e in trial2 if e["event"] == "key"] == ["z"]
    assert not [e for e in trial2 if e["event"] == "video_end"]
    assert [(r["phase"], r["trial"]) for r in rows(folder / "responses.csv")] == \
        [("training", "1"), ("training", "2"), ("study", "1")]


def _cli(args, env=None):
    return subprocess.run([sys.executable, "-m", "wisar.cli", *args], capture_output=True, text=True,
                          env=env or headless_env(), timeout=120)


def test_bad_inputs_exit_2_before_any_screen(stim, tmp_path):
    from wisar.cli import main

    sessions = tmp_path / "sessions"
    base = ["run", "--run", "3", "--sessions", str(sessions), "--agent", "oracle", "--clock", "virtual",
            "--audio", "none", "--window", "320x240"]
    broken = tmp_path / "broken"
    shutil.copytree(stim, broken)
    (broken / "videos" / "v4_ir.mp4").unlink()
    assert main(base + ["--set", str(broken)]) == 2
    assert not sessions.exists() or not any(sessions.iterdir())
    assert main(base + ["--set", str(tmp_path / "nowhere")]) == 2
    assert main(base + ["--set", str(stim), "--resume"]) == 2  # nothing to resume
    assert main(["run", "--run", "3", "--set", str(stim), "--clock", "virtual"]) == 2  # a person needs real time
    assert not sessions.exists() or not any(sessions.iterdir())
    # a display that cannot open: one line, exit 2, no session folder
    env = headless_env()
    env["SDL_VIDEODRIVER"] = "no-such-driver"
    p = _cli(base + ["--set", str(stim)], env=env)
    assert p.returncode == 2, p.stderr
    assert "cannot open the display" in p.stderr and len(p.stderr.strip().splitlines()) <= 2
    assert not (sessions / "run-0003").exists()


def test_a_second_run_with_the_same_number_refuses(stim, tmp_path, oracle_session):
    from wisar_common.errors import InputError

    folder, _ = oracle_session
    before = (folder / "events.csv").read_bytes()
    with pytest.raises(InputError, match="--resume"):
        run_session(config(stim, folder.parent, 6), agent=OracleAgent())
    assert (folder / "events.csv").read_bytes() == before
    with pytest.raises(InputError, match="already completed"):
        run_session(config(stim, folder.parent, 6, resume=True), agent=OracleAgent())


def test_schedule_command_prints_the_runs_schedule(stim, capsys):
    from wisar.cli import main

    assert main(["schedule", "--run", "11", "--set", str(stim)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(json.dumps(make_schedule(11, load_set(stim))))
    assert printed["table_row"] == 3


class _SlowSource:
    """Test pattern frames; fetching frame ``slow_at`` takes ``delay_frames`` frame periods of session time."""

    def __init__(self, clock, *, fps, slow_at, delay_frames, n):
        from study.rig_check import PatternFrames

        self.pattern = PatternFrames(WINDOW, n_frames=n)
        self.clock, self.fps, self.slow_at, self.delay = clock, fps, slow_at, delay_frames

    def get(self, i):
        if i == self.slow_at:
            self.clock.advance(self.delay / self.fps)
        return self.pattern.get(i)


class _NoKeys:
    def poll(self, now_s):
        return []

    def next_due_s(self):
        return None


def test_a_late_frame_is_skipped_and_logged_and_later_frames_keep_their_times():
    from study.display import Display
    from study.presentation import play_video

    fps, n = 30.0, 40
    clock = VirtualClock()
    display = Display(size=WINDOW)
    log = []
    try:
        res = play_video(display=display, clock=clock, keys=_NoKeys(), n_frames=n, fps=fps, log=log.append,
                         frames=_SlowSource(clock, fps=fps, slow_at=10, delay_frames=3.5, n=n))
    finally:
        display.close()
    drops = [r for r in log if r["event"] == "frame_drop"]
    # fetching frame 10 (due at 10/fps, asked for after the flip of 9) ends at 9/fps + 3.5/fps:
    # frames 10 and 11 have passed, frame 12 is due, so 2 frames are dropped
    assert [(r["frame"], r["detail"]) for r in drops] == [(12, "2")]
    flips = [(r["frame"], r["video_t_s"]) for r in log if r["event"] == "flip"]
    assert [f for f, _ in flips] == [f for f in range(n) if f not in (10, 11)]
    for f, vt in flips:
        if f != 12:  # 12 is shown as soon as it is ready; every other frame on its own time: no drift
            assert vt == pytest.approx(f / fps, abs=1e-9)
    assert res.frames_dropped == 2 and res.frames_shown == n - 2


def test_keyboard_events_become_the_key_names_the_forms_use():
    import pygame

    from study.display import Display

    display = Display(size=WINDOW)
    try:
        display.poll_keys(0.0)
        post = lambda key, mod=0, char="": pygame.event.post(  # noqa: E731
            pygame.event.Event(pygame.KEYDOWN, key=key, mod=mod, unicode=char, scancode=0))
        post(pygame.K_z, char="z")
        post(pygame.K_SLASH, char="/")
        post(pygame.K_KP3, char="3")
        post(pygame.K_KP_ENTER, char="\r")
        post(pygame.K_q, mod=pygame.KMOD_LCTRL | pygame.KMOD_LSHIFT, char="\x11")
        got = [(k.key, k.char, k.t_s) for k in display.poll_keys(4.5)]
    finally:
        display.close()
    assert got == [("z", "z", 4.5), ("/", "/", 4.5), ("3", "3", 4.5), ("return", "\r", 4.5),
                   ("ctrl+shift+q", "\x11", 4.5)]


def test_rig_check_reports_the_measured_frame_timing(capsys):
    from wisar.cli import main

    code = main(["run", "--check", "--audio", "none", "--check-seconds", "0.5", "--window", "320x240"])
    report = json.loads(capsys.readouterr().out)
    assert code == (0 if report["ok"] else 1)
    assert report["frames_shown"] + report["frames_dropped"] == 15 and report["fps"] == 30.0
    assert report["audio"] is None and report["display"]["driver"] == "dummy"
    assert math.isfinite(report["interval_sd_ms"])


def test_example_images_crop_each_target_kind_and_show_its_heat_overlay(stim):
    import colorsys

    import numpy as np

    from wisar_common.formats.calibration import load_calibration
    from stimuli.fusion import FramePipeline
    from study.session import example_images

    sset = load_set(stim)
    images = example_images(sset, FramePipeline(load_calibration(sset.calibration)))
    # labelled from the target's variant: the crops prefer targets detectable in both videos (the warm ones)
    assert [label for label, _ in images] == ["A person in dark clothes, warm\nin the visible video",
                                            "A person in dark clothes, warm\nin the combined display",
                                            "A red circle, warm\nin the visible video",
                                            "A red circle, warm\nin the combined display"]
    for (_, vis), (_, fused) in (images[0:2], images[2:4]):
        assert vis.shape == fused.shape and min(vis.shape[:2]) >= 32
        changed = np.any(vis != fused, axis=2)
        assert changed.any()  # the training sets hold targets detectable in both videos
        b, g, r = (fused[changed].astype(float) / 255).T
        hues = np.array([colorsys.rgb_to_hsv(*px)[0] * 360 for px in zip(r, g, b)])
        # changed pixels are blended toward the 300 degree (magenta) overlay: their hue moves there
        assert np.median(np.abs(((hues - 300) + 180) % 360 - 180)) < 60


def test_rig_check_with_a_set_plays_its_first_study_video_in_the_sessions_combined_display(stim, capsys):
    from wisar.cli import main

    code = main(["run", "--check", "--set", str(stim), "--audio", "none", "--check-seconds", "0.5",
                 "--window", "320x240"])
    report = json.loads(capsys.readouterr().out)
    assert code == (0 if report["ok"] else 1)
    assert report["frames_shown"] + report["frames_dropped"] == 15
    assert report["source"] == f"{load_set(stim).study_videos[0].id} (combined)"


def test_rig_check_fails_a_set_whose_threshold_paints_nothing(stim, tmp_path, capsys):
    from wisar.cli import main

    root = tmp_path / "set"
    shutil.copytree(stim, root)
    data = json.loads((root / "manifest.json").read_text())
    data["format"] = "wisar-stimuli/2"
    data.setdefault("fusion", {})["threshold"] = 255   # above every grey level: no heat on the display
    (root / "manifest.json").write_text(json.dumps(data))
    assert main(["check", str(root), "--record", "--quiet"]) == 0
    capsys.readouterr()
    code = main(["run", "--check", "--set", str(root), "--audio", "none", "--check-seconds", "0.5",
                 "--window", "320x240"])
    report = json.loads(capsys.readouterr().out)
    assert code == 1 and report["ok"] is False
    hits = [f for f in report["failed"] if f.startswith("threshold of video ")]
    assert len(hits) == len(load_set(root).videos) and all("paints nothing on any of the" in f for f in hits)


def test_frame_composer_flickers_the_fused_frame_and_scales_both_modes(stim):
    import numpy as np

    from wisar_common.formats.calibration import load_calibration
    from stimuli.fusion import Flicker, FramePipeline
    from stimuli.video import iter_frames
    from study.display import scale_to_window
    from study.composer import frame_composer

    sset = load_set(stim)
    video = sset.study_videos[0]
    pipe = FramePipeline(load_calibration(sset.calibration))
    vis = next(iter_frames(video.visible))
    ir = np.full(pipe.ir_size[::-1], 255, np.uint8)  # all hot, so fused and plain frames differ
    assert not np.array_equal(pipe.fused(vis, ir), vis)
    compose = frame_composer("combined", pipe, Flicker(0.5, 0.5), fps=30.0, size=(320, 240))
    np.testing.assert_array_equal(compose(0, vis, ir), scale_to_window(pipe.fused(vis, ir), (320, 240)))
    np.testing.assert_array_equal(compose(20, vis, ir), scale_to_window(vis, (320, 240)))  # 0.67 s: overlay off
    side = frame_composer("side_by_side", pipe, Flicker(0.5, 0.5), fps=30.0, size=(320, 240))
    np.testing.assert_array_equal(side(0, vis, ir), scale_to_window(pipe.side_by_side(vis, ir), (320, 240)))
