"""Scoring rules (analysis.scoring) on hand-made session folders with known key times.

The folders are written by tests/helpers/sessions.py exactly as
docs/formats.md describes them (schedule.json, session.json, events.csv,
responses.csv, questionnaire.csv), so the expected counts below are the ground truth, worked out by hand from
the targets table and the press frames.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.scoring import ScoringConfig, miscounted_tones, score_presses, score_study
from wisar_common.errors import InputError
from stimuli.stimulus_set import load_set
from wisar.cli import main
from tests.helpers.sessions import FPS, make_session, make_set, write_targets


# --------------------------------------------------------------------------- fixtures


@pytest.fixture()
def study(tmp_path):
    set_root = make_set(tmp_path / "set")
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    return set_root, sessions


def _v1_trial(**extra):
    # v1 is at position 1 when order is 1..8.
    presses = [(15, "z"),   # P1 in view (10-19): hit
               (16, "z"),   # P1 again: already hit -> false positive
               (35, "x"),   # C1 in view (30-39): hit
               (55, "x"),   # circle key while only person P2 is in view -> false positive
               (68, "z"),   # P2 left after frame 59: (68-59)/10 = 0.9 s < 1.0 s grace -> hit
               (119, "z")]  # P3 left after frame 109: (119-109)/10 = 1.0 s, not < 1.0 s -> false positive
    return {1: {"attempts": [{"presses": presses, "tones": []}], **extra}}


# --------------------------------------------------------------------------- rules


def test_hits_grace_double_press_wrong_key_and_misses_match_hand_count(study):
    set_root, sessions = study
    make_session(sessions, set_root, 0, trials=_v1_trial())
    res = score_study(sessions, load_set(set_root))
    row = res.trials.set_index("position").loc[1]
    assert row["video"] == "v1" and row["display"] == "side_by_side" and row["task"] == "two_tone"
    assert (row["person_hits"], row["person_misses"]) == (2, 1)          # P1, P2 hit; P3 missed
    assert (row["circle_hits"], row["circle_misses"]) == (1, 0)
    assert (row["hits"], row["misses"]) == (3, 1)
    assert (row["person_false_positives"], row["circle_false_positives"], row["false_positives"]) == (2, 1, 3)
    assert row["detection_rate"] == pytest.approx(0.75)
    det = res.detections[(res.detections["run"] == 0) & (res.detections["video"] == "v1")].set_index("target_id")
    assert det["hit"].to_dict() == {"C1": 1, "P1": 1, "P2": 1, "P3": 0}
    assert det.loc["P2", "hit_frame"] == 68
    assert det.loc["P2", "latency_s"] == pytest.approx((68 - 50) / FPS)
    assert det.loc["P1", "in_view_s"] == pytest.approx(1.0)
    pr = res.presses[res.presses["position"] == 1]
    assert pr["outcome"].tolist() == ["hit", "false_positive", "hit", "false_positive", "hit", "false_positive"]
    assert pr["target_id"].tolist() == ["P1", "", "C1", "", "P2", ""]
    # Other trials: no presses -> every target missed, no false positives (form keys and training ignored).
    others = res.trials[res.trials["position"] != 1]
    assert (others["hits"] == 0).all() and (others["misses"] == 2).all() and (others["false_positives"] == 0).all()


def test_grace_period_is_configurable(study):
    set_root, sessions = study
    make_session(sessions, set_root, 0, trials=_v1_trial())
    wide = score_study(sessions, load_set(set_root), config=ScoringConfig(grace_s=1.05))
    row = wide.trials.set_index("position").loc[1]
    # Now frame 119 is 1.0 s < 1.05 s after P3 left: a hit, one false positive fewer.
    assert (row["person_hits"], row["person_misses"], row["false_positives"]) == (3, 0, 2)
    none = score_study(sessions, load_set(set_root), config=ScoringConfig(grace_s=0.0))
    row = none.trials.set_index("position").loc[1]
    # Without grace the press at 68 (P2 gone since 59) is a false positive too.
    assert (row["person_hits"], row["false_positives"]) == (1, 4)


def test_press_goes_to_target_in_view_first_then_the_most_recently_left():
    frames = {"A": (0, 9), "B": (5, 30), "C": (12, 40), "D": (0, 14)}
    tg = pd.DataFrame([{"target_id": k, "kind": "person", "variant": "", "detectable_in": "both", "frame": f,
                        "x": 0.0, "y": 0.0, "w": 1.0, "h": 1.0}
                       for k, (a, b) in frames.items() for f in range(a, b + 1)])
    # Frame 16: B and C in view (B leaves first, at 30), A left 7 frames ago, D 2 frames ago (grace 10 frames).
    presses = pd.DataFrame({"frame": [16, 16, 16, 16, 16], "key": ["z"] * 5, "video_t_s": [1.6] * 5})
    out, tgt = score_presses(presses, tg, fps=10.0, grace_s=1.0)
    assert out["target_id"].tolist() == ["B", "C", "D", "A", ""]
    assert out["outcome"].tolist() == ["hit"] * 4 + ["false_positive"]
    assert tgt.set_index("target_id")["hit"].sum() == 4


def test_target_that_reenters_view_is_in_view_again_and_graced_from_its_latest_stretch():
    tg = pd.DataFrame([{"target_id": "P", "kind": "person", "variant": "", "detectable_in": "ir", "frame": f,
                        "x": 0.0, "y": 0.0, "w": 1.0, "h": 1.0} for f in list(range(0, 5)) + list(range(50, 55))])
    # Frame 30: 2.6 s after the first stretch -> not a hit; frame 60: 0.6 s after the second -> hit.
    out, tgt = score_presses(pd.DataFrame({"frame": [30, 60], "key": ["z", "z"]}), tg, fps=10.0, grace_s=1.0)
    assert out["outcome"].tolist() == ["false_positive", "hit"]
    assert tgt.loc[0, "frames_in_view"] == 10 and tgt.loc[0, "in_view_s"] == pytest.approx(1.0)


def test_miscounted_tones_sum_of_absolute_errors_per_task(study):
    set_root, sessions = study
    # Run 0, order 1..8: position 1 = v1 SH (two tones), position 2 = v2 SL (one tone).
    trials = {1: {"attempts": [{"tones": ["high", "low", "high", "low", "high"]}],   # 3 high, 2 low
                  "response": {"high": 4, "low": 1}},                                  # |4-3| + |1-2| = 2
              2: {"attempts": [{"tones": ["high", "high", "high"]}],                  # 3 high
                  "response": {"high": 1, "tone_confidence": 3}}}                      # |1-3| = 2
    make_session(sessions, set_root, 0, trials=trials)
    tr = score_study(sessions, load_set(set_root)).trials.set_index("position")
    assert tr.loc[1, ["tones_presented_high", "tones_presented_low", "tones_reported_high",
                      "tones_reported_low", "miscounted_tones"]].tolist() == [3, 2, 4, 1, 2]
    assert tr.loc[2, "miscounted_tones"] == 2 and tr.loc[2, "tone_confidence"] == 3
    assert tr.loc[2, "task"] == "one_tone" and np.isnan(tr.loc[2, "tones_reported_low"])
    assert miscounted_tones("two_tone", presented_high=5, presented_low=0, reported_high=2,
                            reported_low=3) == 6
    assert miscounted_tones("one_tone", presented_high=5, presented_low=0, reported_high=7,
                            reported_low=float("nan")) == 2


def test_last_attempt_with_video_end_is_scored(study):
    set_root, sessions = study
    trials = {3: {"attempts": [
        {"presses": [(25, "z")], "tones": ["high", "low"]},                        # attempt 1: complete, superseded
        {"presses": [(25, "z"), (26, "z"), (125, "x")], "tones": ["high"] * 4 + ["low"] * 3},  # attempt 2
        {"presses": [(30, "x"), (31, "x")], "tones": ["high"], "ended": False},    # attempt 3: interrupted
    ], "response": {"high": 4, "low": 3}}}
    make_session(sessions, set_root, 0, trials=trials)
    row = score_study(sessions, load_set(set_root)).trials.set_index("position").loc[3]
    assert row["attempt"] == 2
    assert (row["hits"], row["misses"], row["false_positives"]) == (2, 0, 1)
    assert (row["tones_presented_high"], row["tones_presented_low"], row["miscounted_tones"]) == (4, 3, 0)


def test_incomplete_sessions_are_listed_and_scored_only_on_request(study):
    set_root, sessions = study
    make_session(sessions, set_root, 0)
    trials = {pos: {"attempts": [{"presses": [], "ended": False}], "response": None} for pos in range(5, 9)}
    make_session(sessions, set_root, 1, status="interrupted", trials=trials)
    s = load_set(set_root)
    res = score_study(sessions, s)
    assert sorted(res.trials["run"].unique()) == [0]
    listed = res.sessions.set_index("run")
    assert not listed.loc[1, "used"] and listed.loc[1, "status"] == "interrupted"
    assert "--include-incomplete" in listed.loc[1, "reason"]
    res = score_study(sessions, s, config=ScoringConfig(include_incomplete=True))
    got = res.trials[res.trials["run"] == 1]
    assert sorted(got["position"]) == [1, 2, 3, 4]          # trials without video_end get no row
    assert any("run 1: study trial 5" in n for n in res.notes)


# --------------------------------------------------------------------------- bad input


def _run_cli(sessions, set_root, out, *extra):
    return main(["analyze", str(sessions), "--set", str(set_root), "--out", str(out), *extra])


def test_session_from_another_set_exits_2_naming_session_json(study, tmp_path, capsys):
    set_root, sessions = study
    folder = make_session(sessions, set_root, 0)
    data = json.loads((folder / "session.json").read_text())
    data["set"]["manifest_sha256"] = "0" * 64
    (folder / "session.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match="session.json: set.manifest_sha256"):
        score_study(sessions, load_set(set_root))
    assert _run_cli(sessions, set_root, tmp_path / "out") == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(err) == 1 and err[0].startswith("wisar analyze: error: ")
    assert "run-0000/session.json" in err[0] and "another stimulus set" in err[0]


def test_missing_file_exits_2_naming_it(study, tmp_path, capsys):
    set_root, sessions = study
    folder = make_session(sessions, set_root, 0)
    (folder / "responses.csv").unlink()
    assert _run_cli(sessions, set_root, tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert "run-0000/responses.csv: file not found" in err


def test_missing_column_exits_2_naming_file_and_column(study, tmp_path, capsys):
    set_root, sessions = study
    folder = make_session(sessions, set_root, 0)
    ev = pd.read_csv(folder / "events.csv", dtype=str, keep_default_na=False).drop(columns=["frame"])
    ev.to_csv(folder / "events.csv", index=False)
    assert _run_cli(sessions, set_root, tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert "run-0000/events.csv: missing columns ['frame']" in err


def test_sessions_folder_without_runs_exits_2(study, tmp_path, capsys):
    set_root, sessions = study
    assert _run_cli(sessions, set_root, tmp_path / "out") == 2
    assert "no run-NNNN session folders" in capsys.readouterr().err


def test_torn_last_row_is_ignored_and_a_bad_number_is_named(study, tmp_path, capsys):
    set_root, sessions = study
    folder = make_session(sessions, set_root, 0, trials=_v1_trial())
    s = load_set(set_root)
    before = score_study(sessions, s).trials
    with open(folder / "events.csv", "a", encoding="utf-8") as fh:
        fh.write("999.5,key,study,1,,1,v1,17")          # torn by a power loss: no key, no newline
    after = score_study(sessions, s).trials
    pd.testing.assert_frame_equal(before, after)
    text = (folder / "events.csv").read_text().replace(",15,1.5,z,", ",fifteen,1.5,z,")
    (folder / "events.csv").write_text(text)
    assert _run_cli(sessions, set_root, tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert "run-0000/events.csv: row" in err and "column 'frame': expected a number or empty, got 'fifteen'" in err


@pytest.mark.slow
def test_include_incomplete_and_kenward_roger_options_reach_the_report(study, tmp_path, capsys):
    set_root, sessions = study
    rng = np.random.default_rng(1)
    for run in range(8):
        trials = {pos: {"attempts": [{"presses": [(int(rng.integers(20, 40)), "z")] * int(rng.integers(1, 3)),
                                      "tones": ["high"] * int(rng.integers(2, 5))}],
                        "response": {"high": int(rng.integers(2, 5)), "low": int(rng.integers(0, 3)),
                                     "tone_confidence": int(rng.integers(0, 5))}} for pos in range(1, 9)}
        make_session(sessions, set_root, run, trials=trials, order=[int(x) for x in rng.permutation(8) + 1],
                     status="completed" if run < 7 else "interrupted")
    out = tmp_path / "out"
    assert _run_cli(sessions, set_root, out, "--include-incomplete", "--ddf", "kenward-roger") == 0, \
        capsys.readouterr().err
    assert sorted(pd.read_csv(out / "trials.csv")["run"].unique()) == list(range(8))
    assert set(pd.read_csv(out / "anova.csv")["ddf"]) == {"kenward-roger"}
    assert "Kenward Roger degrees of freedom" in (out / "report.md").read_text()


# --------------------------------------------------------------------------- the real runner


def _tiny_real_set(root: Path) -> Path:
    """A stimulus set with real (tiny, 3 s, 10 fps) videos and the true mount calibration, that the runner plays."""
    from wisar_common.formats.calibration import Calibration, CameraCalibration, save_calibration
    from stimuli.synthetic.mount import DEFAULT_MOUNT
    from stimuli.video import VideoWriter

    root.mkdir(parents=True)
    targets = {"P1": ("person", 3, 9), "C1": ("circle", 15, 22)}   # 0.3-0.9 s and 1.5-2.2 s
    videos = []
    for vid, role, number in [(f"v{n}", "study", n) for n in range(1, 9)] + [("t1", "training", None)]:
        write_targets(root / f"{vid}_targets.csv", targets)
        for key, size in (("visible", (640, 480)), ("ir", (320, 240))):
            w = VideoWriter(root / f"{vid}_{key}.avi", fps=10.0, size=size)
            for i in range(30):
                w.write(np.full((size[1], size[0], 3), 40 + 3 * i, np.uint8))
            w.close()
        videos.append({"id": vid, "role": role, "number": number, "visible": f"{vid}_visible.avi",
                       "ir": f"{vid}_ir.avi", "fps": 10.0, "frames": 30, "targets": f"{vid}_targets.csv"})
    m = DEFAULT_MOUNT
    save_calibration(Calibration(
        visible=CameraCalibration(image_size=m.visible.image_size, K=m.visible.K, dist=m.visible.dist, rms_px=0.0),
        ir=CameraCalibration(image_size=m.ir.image_size, K=m.ir.K, dist=m.ir.dist, rms_px=0.0),
        R_ir_to_visible=m.R_ir_to_visible, W_ir_to_visible=m.W_ir_to_visible,
        rig={"rows": 7, "cols": 9, "spacing_m": 0.1}, pairs=[]), root / "calibration.json")
    (root / "manifest.json").write_text(json.dumps({"format": "wisar-stimuli/1", "name": "tiny-real",
                                                    "calibration": "calibration.json", "videos": videos}))
    return root


@pytest.mark.slow
def test_a_session_played_by_the_real_runner_scores_as_its_key_times_say(tmp_path):
    """The runner's own files (study.session, virtual clock, headless): known presses give known scores."""
    session_mod = pytest.importorskip("study.session")
    agents = pytest.importorskip("study.agents")
    from study.agent_api import KeyPress

    class Scripted(agents.OracleAgent):
        """The oracle's answers, with these presses in every video."""

        def plan_video(self, trial):
            return [KeyPress(0.5, "z"),    # P1 in view (frames 3-9): hit
                    KeyPress(0.65, "z"),   # P1 again: false positive
                    KeyPress(1.2, "x"),    # no circle yet (C1 from frame 15): false positive
                    KeyPress(2.85, "/")]   # C1 left after frame 22, 0.6-0.7 s ago: hit within the grace period

    set_root = _tiny_real_set(tmp_path / "set")
    # undrawn videos: the same session files (tests/test_frame_cache.py)
    folder = session_mod.run_session(session_mod.SessionConfig(
        run=2, set_path=set_root, sessions_dir=tmp_path / "sessions", audio="none", clock="virtual",
        window_size=(320, 240)), agent=Scripted(), draw_videos=False)
    tr = score_study(tmp_path / "sessions", load_set(set_root)).trials
    assert len(tr) == 8 and (tr["run"] == 2).all()
    assert (tr["hits"] == 2).all() and (tr["misses"] == 0).all()
    assert (tr["person_false_positives"] == 1).all() and (tr["circle_false_positives"] == 1).all()
    # The oracle reports the tones it was told were played: nothing miscounted; the schedule's tones were played.
    assert (tr["miscounted_tones"] == 0).all() and (tr["tone_confidence"] == 0).all()
    sched = json.loads((folder / "schedule.json").read_text())
    planned = {t["position"]: sum(1 for x in t["tones"] if x["pitch"] == "high") for t in sched["trials"]}
    assert tr.set_index("position")["tones_presented_high"].to_dict() == planned
