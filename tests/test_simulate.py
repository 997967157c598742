"""``wisar simulate`` and ``wisar power``.

The simulated sessions are those of the reduced demo (tests/helpers/demo.py).
Outside oracle: the analysis' scorer (``analysis.scoring.score_study``) reads
the session folders and must find exactly what the participant model meant
to do (its hits, false alarms and answers), which proves the presses went
through the runner onto the right frames.
"""

from __future__ import annotations

import json

import pandas as pd
import pytest

from analysis.scoring import score_study
from wisar_common.errors import InputError
from stimuli.stimulus_set import load_set, load_targets
from study.agent_api import TrialContext
from wisar_common.formats.session import EVENT_COLUMNS, QUESTIONNAIRE_COLUMNS, RESPONSE_COLUMNS
from wisar.simulation.agent import ModelAgent
from wisar.simulation.cli import parse_runs
from wisar.simulation.driver import estimate_power, simulate_sessions
from wisar.simulation.params import load_params
from tests.helpers.demo import REDUCED_RUNS, assert_same_session
from tests.helpers.env import wisar, wisar_in_process


@pytest.fixture(scope="module")
def demo(reduced_demo):
    run = reduced_demo
    assert run.returncode == 0, run.stderr[-3000:]
    return run


def header(path):
    return path.read_text(encoding="utf-8").splitlines()[0].split(",")


def test_simulated_session_folders_have_the_form_of_a_persons(demo):
    for run in range(1, REDUCED_RUNS + 1):
        folder = demo.out / "sessions" / f"run-{run:04d}"
        assert sorted(p.name for p in folder.iterdir() if not p.name.startswith(".")) == [
            "events.csv", "questionnaire.csv", "responses.csv", "schedule.json", "session.json"]
        session = json.loads((folder / "session.json").read_text())
        assert session["format"] == "wisar-session/1"
        assert (session["status"], session["agent"], session["clock"], session["audio"]) == (
            "completed", "model", "virtual", "none")
        assert header(folder / "events.csv") == list(EVENT_COLUMNS)
        assert header(folder / "responses.csv") == list(RESPONSE_COLUMNS)
        assert header(folder / "questionnaire.csv") == list(QUESTIONNAIRE_COLUMNS)
        q = pd.read_csv(folder / "questionnaire.csv", keep_default_na=False)
        assert list(q.groupby("form").size().reindex(["consent", "pre_training", "followup"])) == [1, 6, 5]


def test_the_scorer_finds_what_the_model_meant_to_do(demo):
    sset = load_set(demo.out / "set")
    trials = score_study(demo.out / "sessions", sset).trials
    assert len(trials) == REDUCED_RUNS * 8
    params = load_params()
    checked = 0
    for run, group in trials.groupby("run"):
        agent = ModelAgent(params, run=int(run), seed=0)
        schedule = json.loads((demo.out / "sessions" / f"run-{int(run):04d}" / "schedule.json").read_text())
        for spec in schedule["trials"]:
            video = sset.video(spec["video_id"])
            ctx = TrialContext(phase="study", trial=int(spec["position"]), training_pass=None, video_id=video.id,
                               number=video.number, display=spec["display"], task=spec["task"], fps=video.fps,
                               frames=video.frames, targets=load_targets(video.targets),
                               tones=tuple(spec["tones"]))
            plan = agent._plan(ctx)
            row = group[group["position"] == int(spec["position"])].iloc[0]
            assert row["hits"] == plan.n_detected, (run, spec["position"])
            assert row["false_positives"] == len(plan.false_alarm_s), (run, spec["position"])
            presented = {"high": int(row["tones_presented_high"]), "low": int(row["tones_presented_low"])}
            answers = agent.post_video(ctx, presented)
            assert row["missed_reported"] == answers.missed_reported
            assert row["tone_confidence"] == answers.tone_confidence
            assert row["tones_reported_high"] == answers.high_tones_reported
            checked += 1
    assert checked == REDUCED_RUNS * 8


def test_a_session_is_a_function_of_seed_and_run(demo, tmp_path):
    set_path = demo.out / "set"
    results = simulate_sessions([2], set_path, tmp_path / "again", seed=0, jobs=1, show_progress=False, check=False)
    assert results[0][2] == "completed"
    cols = ["t_s", "event", "phase", "trial", "frame", "key", "detail"]
    ev_old = pd.read_csv(demo.out / "sessions" / "run-0002" / "events.csv")
    ev_new = pd.read_csv(tmp_path / "again" / "run-0002" / "events.csv")
    keys_old = ev_old[ev_old["event"].isin(["key", "tone_onset"])][cols].reset_index(drop=True)
    keys_new = ev_new[ev_new["event"].isin(["key", "tone_onset"])][cols].reset_index(drop=True)
    pd.testing.assert_frame_equal(keys_old, keys_new)
    for name in ("responses.csv", "questionnaire.csv"):
        a = pd.read_csv(demo.out / "sessions" / "run-0002" / name)
        b = pd.read_csv(tmp_path / "again" / "run-0002" / name)
        pd.testing.assert_frame_equal(a, b)


def test_workers_forked_from_the_runners_fork_server_write_the_sessions_spawned_ones_write(demo, tmp_path,
                                                                                         monkeypatch):
    # the workers are forks of a server that imported the runner once (Linux); spawned interpreters, each
    # importing it, write the same session files (the demo's are the fork server's)
    import multiprocessing as mp

    from wisar.simulation import driver

    assert driver._context().get_start_method() == "forkserver"
    monkeypatch.setattr(driver, "_context", lambda: mp.get_context("spawn"))
    runs = [1, 2]
    results = simulate_sessions(runs, demo.out / "set", tmp_path / "spawned", seed=0, jobs=2, show_progress=False,
                                check=False)
    assert [r[2] for r in results] == ["completed"] * len(runs)
    for r in runs:
        assert_same_session(demo.out / "sessions" / f"run-{r:04d}", tmp_path / "spawned" / f"run-{r:04d}")


def test_existing_run_folders_are_refused_before_any_session(demo, tmp_path):
    sessions = tmp_path / "s"
    (sessions / "run-0003").mkdir(parents=True)
    with pytest.raises(InputError, match=r"runs 3 already have session folders"):
        simulate_sessions([2, 3], demo.out / "set", sessions, jobs=1, show_progress=False, check=False)
    assert sorted(p.name for p in sessions.iterdir()) == ["run-0003"]


def test_simulate_cli_bad_input_exits_2_with_one_line(demo, tmp_path):
    proc = wisar("simulate", "--runs", "3-1", "--set", str(demo.out / "set"), "--sessions", str(tmp_path), timeout=60)
    assert proc.returncode == 2 and "--runs" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    bad = tmp_path / "p.toml"
    bad.write_text("[tones]\nnot_a_key = 1\n")
    proc = wisar_in_process("simulate", "--runs", "1", "--set", demo.out / "set", "--sessions", tmp_path / "x",
                            "--params", bad, cwd=tmp_path)  # one real process above is enough for the exit status
    assert proc.returncode == 2 and "tones.not_a_key" in proc.stderr
    assert not (tmp_path / "x").exists()


def test_parse_runs_ranges_and_lists():
    assert parse_runs("1-4") == [1, 2, 3, 4]
    assert parse_runs("7") == [7]
    assert parse_runs("1-3,9") == [1, 2, 3, 9]
    for bad in ("a-b", "4-1", "1-3,2", ""):
        with pytest.raises(InputError, match="--runs"):
            parse_runs(bad)


# --------------------------------------------------------------------------- power (fast path)

@pytest.mark.slow
def test_power_finds_a_large_display_effect_and_not_a_null_one(tmp_path):
    strong = tmp_path / "strong.toml"
    strong.write_text("[false_alarms]\nper_min_side_by_side = 8.0\nper_min_combined = 1.0\ntrial_cv = 0.0\n"
                      "[tones]\nside_by_side_factor = 3.0\ntrial_cv = 0.0\n")
    res = estimate_power(runs=8, reps=4, params_path=strong, duration_s=60.0, show_progress=False)
    t = res.table.set_index("response")
    assert t.loc["false_positives", "power"] == 1.0 and t.loc["miscounted_tones", "power"] == 1.0
    assert t.loc["false_positives", "mean_combined"] < t.loc["false_positives", "mean_side_by_side"]
    null = tmp_path / "null.toml"
    null.write_text("[false_alarms]\nper_min_side_by_side = 2.0\nper_min_combined = 2.0\n"
                    "[tones]\nside_by_side_factor = 1.0\n")
    res0 = estimate_power(runs=8, reps=6, params_path=null, duration_s=60.0, show_progress=False)
    # with no effect the display term is significant about alpha of the time (6 or more of 12: p < 1e-5)
    assert (res0.per_rep["p"] < 0.05).sum() < 6
    assert res0.per_rep["p"].between(0, 1).all()


@pytest.mark.slow
def test_power_cli_prints_its_table_and_says_it_is_the_fast_path(tmp_path):
    # in-process: tests/test_power.py runs 'wisar power' as a real process
    proc = wisar_in_process("power", "--runs", "4", "--reps", "2", "--jobs", "1", "--out", tmp_path / "pw",
                            cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "fast path" in proc.stdout and "false_positives" in proc.stdout and "miscounted_tones" in proc.stdout
    per_rep = pd.read_csv(tmp_path / "pw" / "power_per_rep.csv")
    assert len(per_rep) == 4 and set(per_rep["response"]) == {"false_positives", "miscounted_tones"}
    help_text = wisar_in_process("power", "--help", cwd=tmp_path).stdout
    assert "FAST PATH" in help_text


def test_the_fast_path_draws_the_same_trials_as_the_runner(demo):
    # wisar power's fast path (no runner, no pixels) must be the same model with the same seeds:
    # on the demo's set and participants it gives exactly the scored hits, false positives and tone errors
    from wisar.simulation.fast import simulate_trials
    from wisar.simulation.profiles import VideoProfile, schedule_trials

    sset = load_set(demo.out / "set")
    scored = score_study(demo.out / "sessions", sset).trials
    videos = [VideoProfile(v.id, v.number, v.duration_s, v.fps, load_targets(v.targets)) for v in sset.study_videos]
    fast = simulate_trials(load_params(), runs=range(1, REDUCED_RUNS + 1), seed=0, videos=videos,
                           schedule=schedule_trials(sset))
    cols = ["run", "position", "video", "display", "task", "hits", "false_positives", "miscounted_tones",
            "tone_confidence", "marked_all_confidence", "missed_reported"]
    a = scored[cols].sort_values(["run", "position"]).reset_index(drop=True)
    b = fast[cols].sort_values(["run", "position"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b, check_dtype=False)


def test_the_power_curves_design_of_a_set_is_the_agents_trials(demo):
    # the vectorised fast path flattens the same schedules, targets and presented tones as simulate_trials
    from wisar.simulation.fast import simulate_trials, study_design
    from wisar.simulation.power import power_curve
    from wisar.simulation.profiles import VideoProfile, schedule_trials

    sset = load_set(demo.out / "set")
    videos = [VideoProfile(v.id, v.number, v.duration_s, v.fps, load_targets(v.targets)) for v in sset.study_videos]
    runs = range(1, REDUCED_RUNS + 1)
    agent = simulate_trials(load_params(), runs=runs, seed=0, videos=videos, schedule=schedule_trials(sset))
    design = study_design(load_params(), runs=runs, videos=videos, schedule=schedule_trials(sset))
    cols = ["run", "video", "number", "position", "display", "task"]
    pd.testing.assert_frame_equal(design.trials[cols], agent[cols], check_dtype=False)
    assert (design.n_targets == agent["targets"].to_numpy()).all()
    assert ((design.n_high + design.n_low) == agent["tones_presented"].to_numpy()).all()
    curve = power_curve([4], reps=3, set_path=demo.out / "set", show_progress=False)
    assert set(curve.table["response"]) == {"false_positives", "miscounted_tones"}
    assert curve.settings["set"] == str(demo.out / "set")
