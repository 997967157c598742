"""Schedules: Table 3.1 counterbalancing, training passes and tone times (thesis 3.4), and the
schedule.json format (wisar_common.formats.schedule)."""

import itertools
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from wisar_common.errors import InputError
from stimuli.stimulus_set import load_set
from stimuli.fusion.modes import read_protocol
from wisar_common.formats.schedule import ToneConfig, load_schedule, tone_limits, write_schedule
from study.schedule import make_schedule, make_tones, training_pass

# The thesis preset's design (wisar_common/formats/protocols/thesis2009.toml), checked below against the thesis.
THESIS2009 = read_protocol("thesis2009")
TABLE_3_1 = THESIS2009.table
DISPLAY_CODES = {d.code: d.key for d in THESIS2009.displays}
TASK_CODES = {t.code: t.key for t in THESIS2009.tasks}

# Table 3.1 as printed in the thesis (spec/thesis.txt, section 3.4), copied verbatim.
THESIS_TABLE_3_1 = """\
\t1\t2\t3\t4\t5\t6\t7\t8
0\tSH\tSL\tCH\tCL\tSH\tSL\tCH\tCL
1\tSL\tCH\tCL\tSH\tSL\tCH\tCL\tSH
2\tCH\tCL\tSH\tSL\tCH\tCL\tSH\tSL
3\tCL\tSH\tSL\tCH\tCL\tSH\tSL\tCH
"""
THESIS = Path(__file__).resolve().parents[2] / "shared" / "spec" / "thesis.txt"
ALL_CODES = {"SH", "SL", "CH", "CL"}


def _parse_table(text: str) -> dict[tuple[int, int], str]:
    lines = [ln.split() for ln in text.strip("\n").splitlines()]
    header = [int(c) for c in lines[0]]
    return {(int(row[0]), col): code for row in lines[1:] for col, code in zip(header, row[1:])}


def _write_set(root: Path, *, study_frames=1800, training_frames=900, fps=30.0, n_study=8, n_training=2) -> Path:
    videos = [{"id": f"v{n}", "role": "study", "number": n, "visible": f"v{n}_vis.mp4", "ir": f"v{n}_ir.mp4",
               "fps": fps, "frames": study_frames, "targets": f"v{n}.csv"} for n in range(1, n_study + 1)]
    videos += [{"id": f"t{k}", "role": "training", "number": None, "visible": f"t{k}_vis.mp4", "ir": f"t{k}_ir.mp4",
                "fps": fps, "frames": training_frames, "targets": f"t{k}.csv"} for k in range(1, n_training + 1)]
    root.mkdir(parents=True, exist_ok=True)
    (root / "manifest.json").write_text(json.dumps({"format": "wisar-stimuli/1", "name": "test-set",
                                                    "calibration": "calibration.json", "videos": videos}))
    return root


@pytest.fixture(scope="module")
def stim_set(tmp_path_factory):
    return load_set(_write_set(tmp_path_factory.mktemp("set")))


@pytest.fixture(scope="module")
def short_set(tmp_path_factory):
    # 3-second videos at 10 fps: the configured 3-s margins cannot apply.
    return load_set(_write_set(tmp_path_factory.mktemp("short"), study_frames=30, training_frames=30, fps=10.0))


def _check_tones(tones, task, duration_s, lim):
    onsets = np.array([t["onset_s"] for t in tones])
    pitches = [t["pitch"] for t in tones]
    assert lim.count_min <= len(tones) <= lim.count_max
    assert np.all(np.diff(onsets) >= lim.min_gap_s - 1e-9)
    assert onsets[0] >= lim.first_onset_s - 1e-9
    # The last tone ends at least the end margin before the video ends.
    assert onsets[-1] <= lim.last_onset_s + 1e-9
    assert lim.last_onset_s + ToneConfig().tone_duration_s <= duration_s - min(3.0, 0.15 * duration_s) + 1e-9
    if task == "one_tone":
        assert set(pitches) == {"high"}
    else:
        assert set(pitches) == {"high", "low"}


def test_table_3_1_matches_the_thesis_cell_by_cell():
    cells = _parse_table(THESIS_TABLE_3_1)
    assert len(cells) == 32
    for (row, col), code in cells.items():
        assert TABLE_3_1[row][col - 1] == code, (row, col)
    assert len(TABLE_3_1) == 4 and all(len(r) == 8 for r in TABLE_3_1)


@pytest.mark.skipif(not THESIS.is_file(), reason="thesis text not on this machine")
def test_table_3_1_matches_the_thesis_file_itself():
    text = THESIS.read_text(encoding="utf-8")
    start = text.index("\t1\t2\t3\t4\t5\t6\t7\t8")
    block = "\n".join(text[start:].splitlines()[:5])
    assert _parse_table(block) == _parse_table(THESIS_TABLE_3_1)


def test_trials_take_display_and_task_from_row_run_mod_4_and_column_video_number(stim_set):
    for run in range(12):
        sch = make_schedule(run, stim_set)
        assert sch["table_row"] == run % 4
        for trial in sch["trials"]:
            code = TABLE_3_1[run % 4][trial["number"] - 1]
            assert trial["code"] == code
            assert trial["display"] == DISPLAY_CODES[code[0]]
            assert trial["task"] == TASK_CODES[code[1]]
            assert trial["video_id"] == f"v{trial['number']}"


def test_each_participant_sees_each_display_task_combination_twice(stim_set):
    for run in range(16):
        counts = Counter(t["code"] for t in make_schedule(run, stim_set)["trials"])
        assert counts == {"SH": 2, "SL": 2, "CH": 2, "CL": 2}


def test_each_video_display_task_combination_once_in_every_four_consecutive_runs(stim_set):
    schedules = [make_schedule(run, stim_set) for run in range(23)]
    for first in range(20):
        seen = Counter((t["number"], t["code"]) for s in schedules[first:first + 4] for t in s["trials"])
        assert set(seen) == set(itertools.product(range(1, 9), ALL_CODES))
        assert set(seen.values()) == {1}


def test_video_order_is_a_permutation_that_varies_between_runs(stim_set):
    orders = []
    for run in range(40):
        trials = make_schedule(run, stim_set)["trials"]
        assert [t["position"] for t in trials] == list(range(1, 9))
        assert sorted(t["number"] for t in trials) == list(range(1, 9))
        orders.append(tuple(t["number"] for t in trials))
    assert len(set(orders)) == 40
    # Every video comes first in some run: the order is not tied to the number.
    assert {o[0] for o in orders} == set(range(1, 9))


def test_same_run_gives_the_same_schedule_and_the_seed_is_recorded(stim_set, tmp_path):
    a, b = make_schedule(7, stim_set), make_schedule(7, stim_set)
    assert a == b
    assert a["seed"] == 7 and a["run"] == 7 and a["format"] == "wisar-schedule/1"
    assert a["set"] == {"name": "test-set", "manifest_sha256": stim_set.manifest_sha256()}
    c = make_schedule(7, stim_set, seed=12345)
    assert c["seed"] == 12345 and c["table_row"] == 3
    assert [t["number"] for t in c["trials"]] != [t["number"] for t in a["trials"]]
    assert c == make_schedule(7, stim_set, seed=12345)
    write_schedule(tmp_path / "schedule.json", a)
    assert load_schedule(tmp_path / "schedule.json") == a
    assert ToneConfig.from_dict(a["tone_config"]) == ToneConfig()


def test_tones_keep_count_gap_margins_and_pitches_per_task(stim_set):
    cfg = ToneConfig()
    duration = 60.0
    lim = tone_limits(duration, cfg)
    assert (lim.first_onset_s, lim.min_gap_s, lim.count_min, lim.count_max) == (3.0, 2.0, 4, 9)
    assert lim.last_onset_s == pytest.approx(60.0 - 3.0 - 0.2)
    counts = Counter()
    first, last = [], []
    for run in range(60):
        for trial in make_schedule(run, stim_set)["trials"]:
            _check_tones(trial["tones"], trial["task"], duration, lim)
            counts[len(trial["tones"])] += 1
            first.append(trial["tones"][0]["onset_s"])
            last.append(trial["tones"][-1]["onset_s"])
    assert set(counts) == set(range(4, 10))  # every count in the range happens
    assert min(first) < lim.first_onset_s + 1.0 and max(last) > lim.last_onset_s - 1.0


@pytest.mark.slow  # over 1 s of CPU (CONTRIBUTING: the fast suite)
def test_two_tone_pitches_are_fair_coin_flips_with_both_present():
    rng = np.random.default_rng(3)
    splits, orders = Counter(), set()
    for _ in range(400):
        tones = make_tones(60.0, "two_tone", rng)
        n_high = sum(t["pitch"] == "high" for t in tones)
        assert 1 <= n_high <= len(tones) - 1
        splits[(len(tones), n_high)] += 1
        orders.add(tuple(t["pitch"] for t in tones))
    assert {h for (n, h) in splits if n == 4} == {1, 2, 3}
    # Oracle: a fair coin per tone, conditioned on both pitches: P(high) = 1/2 overall.
    n_tones = sum(n * c for (n, h), c in splits.items())
    n_high_all = sum(h * c for (n, h), c in splits.items())
    assert abs(n_high_all / n_tones - 0.5) < 4 * math.sqrt(0.25 / n_tones)
    # For n = 4: P(2 high | both present) = 6/14.
    four = {h: c for (n, h), c in splits.items() if n == 4}
    p2 = four.get(2, 0) / sum(four.values())
    assert abs(p2 - 6 / 14) < 4 * math.sqrt((6 / 14) * (8 / 14) / sum(four.values()))
    assert ("low", "high", "high", "high") in orders and ("high", "high", "high", "low") in orders


def test_short_videos_still_get_tones_with_scaled_margins(short_set):
    cfg = ToneConfig()
    lim = tone_limits(3.0, cfg)
    assert lim.first_onset_s == pytest.approx(0.45)   # 15 % of 3 s instead of 3 s
    assert lim.last_onset_s == pytest.approx(3.0 - 0.45 - 0.2)
    assert lim.min_gap_s == pytest.approx((2.35 - 0.45) / 3)  # shrunk to fit count_min = 4
    assert lim.min_gap_s >= 2 * cfg.tone_duration_s
    assert lim.count_max >= lim.count_min == 4
    for run in range(8):
        sch = make_schedule(run, short_set)
        for trial in sch["trials"] + sch["training"]:
            _check_tones(trial["tones"], trial["task"], 3.0, lim)


def test_a_video_too_short_for_the_tones_is_refused_naming_it(tmp_path):
    s = load_set(_write_set(tmp_path, study_frames=10, fps=10.0))
    with pytest.raises(InputError, match=r"v\d: 1.00 s is too short for the tone task"):
        make_schedule(1, s)


@pytest.mark.slow  # over 1 s of CPU (CONTRIBUTING: the fast suite)
def test_training_passes_show_each_video_display_and_task_once_in_random_order(stim_set):
    sch = make_schedule(5, stim_set)
    assert sch["training"] == training_pass(sch, 1, stim_set)
    arrangements = Counter()
    lim = tone_limits(30.0)
    for k in range(1, 201):
        p = training_pass(sch, k, stim_set)
        assert p == training_pass(sch, k, stim_set)
        assert [t["index"] for t in p] == [1, 2]
        assert sorted(t["video_id"] for t in p) == ["t1", "t2"]
        assert sorted(t["display"] for t in p) == ["combined", "side_by_side"]
        assert sorted(t["task"] for t in p) == ["one_tone", "two_tone"]
        for t in p:
            _check_tones(t["tones"], t["task"], 30.0, lim)
        arrangements[tuple((t["video_id"], t["display"], t["task"]) for t in p)] += 1
    # 2 video orders x 2 display assignments x 2 task assignments, all used, none dominant.
    assert len(arrangements) == 8
    assert max(arrangements.values()) < 50


def test_training_with_one_video_shows_it_twice_with_both_displays_and_tasks(tmp_path):
    s = load_set(_write_set(tmp_path, n_training=1))
    p = training_pass(make_schedule(2, s), 3, s)
    assert [t["video_id"] for t in p] == ["t1", "t1"]
    assert {t["display"] for t in p} == {"combined", "side_by_side"}
    assert {t["task"] for t in p} == {"one_tone", "two_tone"}


def test_a_set_without_study_videos_1_to_8_is_refused(tmp_path):
    s = load_set(_write_set(tmp_path, n_study=7))
    with pytest.raises(InputError, match=r"expected 8 study videos numbered 1-8.*\[1, 2, 3, 4, 5, 6, 7\]"):
        make_schedule(1, s)


def test_bad_run_and_seed_are_refused(stim_set):
    with pytest.raises(InputError, match="run: expected a non-negative"):
        make_schedule(-1, stim_set)
    with pytest.raises(InputError, match="seed: expected a non-negative integer, got 1.5"):
        make_schedule(1, stim_set, seed=1.5)


def test_load_schedule_refuses_another_version_and_incomplete_files(stim_set, tmp_path):
    path = tmp_path / "schedule.json"
    data = make_schedule(1, stim_set)
    write_schedule(path, {**data, "format": "wisar-schedule/2"})
    with pytest.raises(InputError, match=r"schedule.json: format is 'wisar-schedule/2', expected 'wisar-schedule/1'"):
        load_schedule(path)
    broken = dict(data)
    del broken["trials"]
    write_schedule(path, broken)
    with pytest.raises(InputError, match="field 'trials' missing"):
        load_schedule(path)
    bad_tone = json.loads(json.dumps(data))
    bad_tone["trials"][2]["tones"][0]["pitch"] = "middle"
    write_schedule(path, bad_tone)
    with pytest.raises(InputError, match=r"trials\[2\].tones\[0\]"):
        load_schedule(path)


def test_tone_config_validates_each_field_by_name():
    with pytest.raises(InputError, match="ToneConfig.count_min: expected at least 2"):
        ToneConfig(count_min=1)
    with pytest.raises(InputError, match="ToneConfig.count_max: expected at least count_min"):
        ToneConfig(count_min=5, count_max=4)
    with pytest.raises(InputError, match="ToneConfig.min_gap_s: expected more than twice"):
        ToneConfig(min_gap_s=0.3)
    with pytest.raises(InputError, match="ToneConfig.low_hz: expected a pitch clearly different"):
        ToneConfig(low_hz=1100.0)
    with pytest.raises(InputError, match=r"unknown fields \['pitch_hz'\]"):
        ToneConfig.from_dict({"pitch_hz": 3})
    cfg = ToneConfig(count_min=2, count_max=3, high_hz=1500.0)
    assert ToneConfig.from_dict(cfg.to_dict()) == cfg


def test_summary_lists_every_trial_with_its_code_and_tone_counts(stim_set):
    from study.schedule import schedule_summary

    sch = make_schedule(6, stim_set)
    lines = schedule_summary(sch).splitlines()
    assert lines[0] == "run 6  seed 6  design row 2  protocol thesis2009  set test-set"
    assert len(lines) == 2 + len(sch["training"]) + 8
    for line, trial in zip(lines[-8:], sch["trials"]):
        n_high = sum(t["pitch"] == "high" for t in trial["tones"])
        assert line.startswith(f"study {trial['position']}")
        assert f" {trial['code']} " in line and f"high {n_high} low {len(trial['tones']) - n_high}" in line
        for t in trial["tones"]:
            assert f"{t['onset_s']:.2f}{t['pitch'][0].upper()}" in line
