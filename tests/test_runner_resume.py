"""Crash and resume: SIGKILL in the middle of a trial, then --resume; an interruption inside a questionnaire."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from wisar_common.errors import InputError
from study.agents import OracleAgent
from study.session import SessionConfig, run_session
from tests.helpers.env import headless_env, wisar_in_process
from tests.helpers.files import rows


@pytest.fixture(scope="module")
def stim(short_synth_set):
    return short_synth_set


def _study_trial_events(text, trial):
    import csv
    import io

    return [r for r in csv.DictReader(io.StringIO(text)) if r["phase"] == "study" and r["trial"] == str(trial)]


def test_sigkill_in_the_middle_of_a_trial_then_resume_keeps_every_row_and_completes(stim, tmp_path):
    sessions = tmp_path / "sessions"
    folder = sessions / "run-0009"
    cmd = [sys.executable, "-m", "wisar.cli", "run", "--run", "9", "--set", str(stim), "--sessions", str(sessions),
           "--agent", "oracle", "--clock", "virtual", "--audio", "none", "--window", "320x240"]
    proc = subprocess.Popen(cmd + ["--virtual-real-s-per-s", "0.25"], env=headless_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    killed_text = None
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                text = (folder / "events.csv").read_text()
            except FileNotFoundError:
                text = ""
            mine = _study_trial_events(text, 3)
            if sum(r["event"] == "flip" for r in mine) >= 15:  # half a second into study trial 3
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait()
                break
            time.sleep(0.01)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
    killed = {name: (folder / name).read_bytes() for name in ("events.csv", "responses.csv", "questionnaire.csv")}
    mine = _study_trial_events(killed["events.csv"].decode(), 3)
    assert not [r for r in mine if r["event"] == "video_end"], "the kill came after the video; slow the clock more"
    assert killed["events.csv"].endswith(b"\n")  # no torn row
    assert json.loads((folder / "session.json").read_text())["status"] == "running"
    last_t = max(float(r["t_s"]) for r in rows(folder / "events.csv"))

    # the resume in-process (wisar.cli.main, the same files and exit status; ~1.5 CPU-s of imports fewer): the
    # kill is what needs a real process
    done = wisar_in_process(*cmd[3:], "--resume")
    assert done.returncode == 0, done.stderr
    for name, before in killed.items():
        assert (folder / name).read_bytes().startswith(before), f"{name}: rows written before the kill changed"
    ev = rows(folder / "events.csv")
    resume = next(e for e in ev if e["event"] == "session_resume")
    assert float(resume["t_s"]) > last_t  # the session clock continues
    trial3 = [e for e in ev if e["phase"] == "study" and e["trial"] == "3"]
    interrupted = [e for e in trial3 if e["event"] == "trial_interrupted"]
    assert len(interrupted) == 1 and interrupted[0]["attempt"] == "1"
    assert [e["attempt"] for e in trial3 if e["event"] == "video_start"] == ["1", "2"]
    assert [e["attempt"] for e in trial3 if e["event"] == "video_end"] == ["2"]
    second = [int(e["frame"]) for e in trial3 if e["event"] == "flip" and e["attempt"] == "2"]
    assert second == list(range(len(second))) and len(second) == 90  # shown again from the first frame
    resp = rows(folder / "responses.csv")
    assert [(r["phase"], r["trial"]) for r in resp] == [("training", "1"), ("training", "2")] + \
        [("study", str(i)) for i in range(1, 9)]
    assert next(r for r in resp if r["trial"] == "3" and r["phase"] == "study")["attempt"] == "2"
    q = rows(folder / "questionnaire.csv")
    assert [(r["form"], r["item"]) for r in q].count(("consent", "1")) == 1 and len(q) == 12
    s = json.loads((folder / "session.json").read_text())
    assert s["status"] == "completed" and len(s["resumes"]) == 1 and s["resumes"][0]["previous_status"] == "running"


class _Interrupted(OracleAgent):
    """Dies (Ctrl+C) when asked follow-up item 3."""

    def answer_form(self, item):
        if item.form == "followup" and item.item == "3":
            raise KeyboardInterrupt
        return super().answer_form(item)


def test_resume_continues_at_the_questionnaire_item_where_it_stopped(stim, tmp_path):
    cfg = SessionConfig(run=4, set_path=stim, sessions_dir=tmp_path, audio="none", clock="virtual",
                        window_size=(320, 240))
    with pytest.raises(KeyboardInterrupt):
        run_session(cfg, agent=_Interrupted(), draw_videos=False)  # undrawn: the same files (tests/test_frame_cache.py)
    folder = tmp_path / "run-0004"
    assert json.loads((folder / "session.json").read_text())["status"] == "interrupted"
    n_video_starts = sum(e["event"] == "video_start" for e in rows(folder / "events.csv"))
    run_session(SessionConfig(**{**cfg.__dict__, "resume": True}), agent=OracleAgent(), draw_videos=False)
    q = [(r["form"], r["item"]) for r in rows(folder / "questionnaire.csv")]
    assert q == [("consent", "1")] + [("pre_training", str(i)) for i in range(1, 7)] + \
        [("followup", str(i)) for i in range(1, 6)]
    ev = rows(folder / "events.csv")
    assert sum(e["event"] == "video_start" for e in ev) == n_video_starts  # no video shown again
    after = ev[[e["event"] for e in ev].index("session_resume") + 1:]
    assert [e["detail"] for e in after if e["event"] == "screen"][0] == "followup:3"
    assert json.loads((folder / "session.json").read_text())["status"] == "completed"
    with pytest.raises(InputError, match="already completed"):
        run_session(SessionConfig(**{**cfg.__dict__, "resume": True}), agent=OracleAgent())
