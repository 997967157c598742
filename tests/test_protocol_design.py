"""The protocol's design rules: the order rule (random, fixed, Latin-square and Williams positions), the
training rule (which videos, which cells, how many trials) and ``wisar power``'s effects and mean columns
named by the protocol's display levels.

Oracles: the definitions of a Latin square (each video at each position equally often over a block) and
of a Williams design (each ordered pair of consecutive videos equally often; Williams 1949), counted on
the schedules ``make_schedule`` writes; the thesis preset's schedules (tests/test_protocol.py's golden
runs 0-63) for the default rules.
"""

from __future__ import annotations

import collections
import json
from pathlib import Path

import pytest

from stimuli.fusion.modes import COMPOSE_MODES, read_protocol
from stimuli.stimulus_set import load_set
from study.schedule import make_schedule, training_pass
from study.status import next_run, study_status
from wisar_common.errors import InputError
from wisar_common.formats.protocol import PRESETS, TrainingRule, balance_text, describe, parse_protocol
from tests.helpers.protocols import VISIBLE_PARAMS  # the visible-only level's parameters of docs/protocols.md

DATA = Path(__file__).resolve().parent / "data"
FUTURE_TEXT = (DATA / "protocols" / "future_work.toml").read_text(encoding="utf-8")
PRESET_TEXT = PRESETS["thesis2009"].read_text(encoding="utf-8")


def _parse(text):
    return parse_protocol(text, source="p.toml", modes=COMPOSE_MODES)


def _edit(old, new, text=PRESET_TEXT):
    assert old in text, old
    return text.replace(old, new, 1)


def _with_order(order, text=PRESET_TEXT):
    return _edit('order = "random"', f'order = "{order}"', text) if 'order = "random"' in text else \
        _edit("[design]\n", f'[design]\norder = "{order}"\n', text)


def _training(extra, text=PRESET_TEXT):
    if "[training]\n" not in text:
        return text + "\n[training]\n" + extra + "\n"
    return _edit("[training]\n", "[training]\n" + extra + "\n", text).replace('videos = "all"\ncells = "spread"\n', "")


def _set(root: Path, n_study: int, n_training: int = 2) -> Path:
    videos = [{"id": f"v{n}", "role": "study", "number": n, "visible": f"v{n}_vis.mp4", "ir": f"v{n}_ir.mp4",
               "fps": 30.0, "frames": 1800, "targets": f"v{n}.csv"} for n in range(1, n_study + 1)]
    videos += [{"id": f"t{k}", "role": "training", "number": None, "visible": f"t{k}_vis.mp4", "ir": f"t{k}_ir.mp4",
                "fps": 30.0, "frames": 900, "targets": f"t{k}.csv"} for k in range(1, n_training + 1)]
    root.mkdir(parents=True)
    (root / "manifest.json").write_text(json.dumps({"format": "wisar-stimuli/1", "name": "design",
                                                    "calibration": "calibration.json", "videos": videos}))
    return load_set(root)


@pytest.fixture(scope="module")
def eight(tmp_path_factory):
    return _set(tmp_path_factory.mktemp("eight") / "set", 8)


# ---------------------------------------------------------------------- the order rule

def _block(protocol, stim):
    return [make_schedule(run, stim, protocol=protocol) for run in range(protocol.block_size)]


def _position_counts(schedules):
    video_pos = collections.Counter((t["number"], t["position"]) for s in schedules for t in s["trials"])
    cell_pos = collections.Counter((t["code"], t["position"]) for s in schedules for t in s["trials"])
    pairs = collections.Counter()
    for s in schedules:
        order = [t["number"] for t in s["trials"]]
        pairs.update(zip(order, order[1:]))
    return video_pos, cell_pos, pairs


def test_the_preset_keeps_the_random_order_and_the_thesis_training_rule():
    p = read_protocol()
    assert p.order == "random" and p.order_rows == () and p.video_order(5) is None
    assert p.training == TrainingRule() and p.block_size == 4 and p.block_row(7) == p.row(7) == 3


@pytest.mark.parametrize("order, rows", [("williams", 8), ("latin", 8)])
def test_a_latin_or_williams_order_puts_each_video_at_each_position_equally_often_over_a_block(eight, order, rows):
    protocol = _parse(_with_order(order))
    assert len(protocol.order_rows) == rows and protocol.block_size == 4 * rows
    schedules = _block(protocol, eight)
    video_pos, cell_pos, pairs = _position_counts(schedules)
    # Latin square over a block of 32 runs: each of the 8 videos at each of the 8 positions 32 / 8 times
    assert len(video_pos) == 64 and set(video_pos.values()) == {4}
    # every design-table row meets every order row: each of the 4 cells at each position 8 times
    assert len(cell_pos) == 32 and set(cell_pos.values()) == {8}
    if order == "williams":
        # Williams: each of the 8 x 7 ordered pairs of consecutive videos equally often (first-order carryover)
        assert len(pairs) == 56 and set(pairs.values()) == {4}
    else:
        # the cyclic square always follows video n by video n + 1: not carryover balanced
        assert len(pairs) == 8 and set(pairs.values()) == {28}
    for s in schedules:
        # each participant still sees each display x task cell twice, and the design row is run % 4
        assert set(collections.Counter(t["code"] for t in s["trials"]).values()) == {2}
        assert s["table_row"] == s["run"] % 4
    # reproducible: the same run gives the same schedule
    assert make_schedule(13, eight, protocol=protocol) == schedules[13]


def test_an_odd_number_of_videos_takes_the_williams_square_and_its_mirror(tmp_path):
    # three displays x one task over 9 videos: an odd number of videos
    text = _edit('[[tasks]]\nkey = "one_tone"\ncode = "L"\nlabel = "Single Tone"\npitches = ["high"]\n', "",
                 _edit("study_videos = 12", "study_videos = 9", FUTURE_TEXT))
    protocol = _parse(_with_order("williams", text))
    stim = _set(tmp_path / "set", 9)
    n = protocol.study_videos
    # a Williams design over 3 cells (odd) has 6 rows too: a block of 6 x 18 runs
    assert len(protocol.table) == 6 and len(protocol.order_rows) == 2 * n and protocol.block_size == 6 * 2 * n
    video_pos, _, pairs = _position_counts(_block(protocol, stim))
    assert len(video_pos) == n * n and len(set(video_pos.values())) == 1
    assert len(pairs) == n * (n - 1) and len(set(pairs.values())) == 1


def test_a_fixed_order_shows_the_sets_numbering_and_refuses_a_model_with_video_and_position(eight):
    with pytest.raises(InputError, match=r"^p.toml: analysis.fixed: has both 'video' and 'position'.*design.order"):
        _parse(_with_order("fixed"))
    protocol = _parse(_edit('fixed = "display * task + video + position"', 'fixed = "display * task + video"',
                            _with_order("fixed")))
    for run in (0, 5):
        trials = make_schedule(run, eight, protocol=protocol)["trials"]
        assert [t["number"] for t in trials] == list(range(1, 9))
        assert [t["position"] for t in trials] == list(range(1, 9))


def test_protocol_check_prints_the_position_balance_and_the_block_size():
    text = balance_text(_parse(_with_order("williams")))
    assert "block size 32 = 4 design rows x 8 order rows" in text
    assert "each video at each position 4 time(s) per block" in text
    assert "every ordered pair adjacent 4 time(s) per block (first-order carryover balanced)" in text
    assert "each cell at each position 8 time(s) per block" in text
    latin = balance_text(_parse(_with_order("latin")))
    assert "carryover not balanced" in latin
    assert "random per participant" in balance_text(_parse(PRESET_TEXT))
    assert "video positions rotated per run by a Williams design" in describe(_parse(_with_order("williams")))


def test_status_and_next_run_count_the_rows_of_the_whole_block(tmp_path):
    protocol = _parse(_with_order("latin"))
    status = study_status(tmp_path / "none", protocol, missing_ok=True)
    assert len(status.per_row) == 32
    for run in (0, 1, 2, 3, 4):
        (tmp_path / "s" / f"run-{run:04d}").mkdir(parents=True)
    # runs 0-4 hold block rows 0-4; the lowest free run of an empty row is 5 (block row 5, not table row 1)
    assert next_run(study_status(tmp_path / "s", protocol)) == 5


@pytest.mark.parametrize("text, expected", [
    (_with_order("sorted"), "design.order: expected one of ['random', 'fixed', 'latin', 'williams']"),
    (_training('cells = "some"'), "training.cells: expected one of ['spread', 'all']"),
    (_training("trials = 1"), "training.trials: 1 trials cannot show each display and task level once per pass"),
    (_training('cells = "all"\ntrials = 3'), "training.trials: 3 trials cannot show each display x task cell"),
    (_training("videos = 0"), "training.videos: expected \"all\", a number of videos >= 1"),
    (_training('videos = ["t1", "t1"]'), "training.videos: names 't1' twice"),
    (_training('videos = ["t1", "t2", "t3"]\ntrials = 2'), "training.trials: 2 trials cannot show the 3 training"),
    (_training("trials = 2.5"), "training.trials: expected a whole number >= 1"),
])
def test_a_bad_order_or_training_rule_is_refused_with_one_line_naming_the_field(text, expected):
    with pytest.raises(InputError) as info:
        _parse(text)
    message = str(info.value)
    assert message.startswith("p.toml: ") and expected in message and "\n" not in message, message


# ---------------------------------------------------------------------- the training rule

def test_training_cells_all_shows_every_display_x_task_cell_each_pass(tmp_path):
    protocol = _parse(_training('cells = "all"', FUTURE_TEXT))
    stim = _set(tmp_path / "set", 12)
    schedule = make_schedule(3, stim, protocol=protocol)
    for k in (1, 2):
        trials = training_pass(schedule, k, stim, protocol=protocol)
        assert len(trials) == 6
        assert collections.Counter((t["display"], t["task"]) for t in trials) == \
            collections.Counter((c.display, c.task) for c in protocol.cells)
        assert collections.Counter(t["video_id"] for t in trials) == {"t1": 3, "t2": 3}


def test_training_videos_and_trials_choose_what_a_pass_shows(eight):
    named = _parse(_training('videos = ["t2"]\ntrials = 3'))
    trials = make_schedule(0, eight, protocol=named)["training"]
    assert [t["video_id"] for t in trials] == ["t2"] * 3
    assert {t["display"] for t in trials} == {"side_by_side", "combined"}
    assert {t["task"] for t in trials} == {"two_tone", "one_tone"}
    one = _parse(_training("videos = 1"))
    schedule = make_schedule(0, eight, protocol=one)
    passes = [training_pass(schedule, k, eight, protocol=one) for k in range(1, 9)]
    # one video per pass, shown in both trials (two levels per factor), drawn anew each pass
    assert all(len(p) == 2 and p[0]["video_id"] == p[1]["video_id"] for p in passes)
    assert {p[0]["video_id"] for p in passes} == {"t1", "t2"}


@pytest.mark.parametrize("extra, expected", [
    ('videos = ["t9"]', "training.videos names 't9', which is not a training video of the set; its training "
                        "videos are ['t1', 't2']"),
    ("videos = 3", "training.videos = 3, but the set has 2 training videos"),
])
def test_training_videos_the_set_lacks_are_refused_by_name(eight, extra, expected):
    with pytest.raises(InputError, match=expected.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")):
        make_schedule(0, eight, protocol=_parse(_training(extra)))


def test_training_trials_fewer_than_the_sets_training_videos_are_refused(tmp_path):
    stim = _set(tmp_path / "set", 8, n_training=3)
    with pytest.raises(InputError, match="training.trials = 2 cannot show the set's 3 training videos"):
        make_schedule(0, stim, protocol=_parse(_training("trials = 2")))


# ---------------------------------------------------------------------- power: effects and means by level

@pytest.fixture(scope="module")
def future_params(tmp_path_factory):
    from wisar.simulation.params import load_params

    path = tmp_path_factory.mktemp("params") / "visible.toml"
    path.write_text(VISIBLE_PARAMS)
    return load_params(path)


def test_effects_are_named_by_the_protocols_display_levels_against_the_reference(future_params):
    from wisar.simulation.power import apply_effects, parse_effects

    future = _parse(FUTURE_TEXT)  # display_order: the file's, visible first (the reference)
    effects = parse_effects(["false_positives:combined=0.5", "miscounted_tones:side_by_side=2"], future)
    assert effects == {"false_positives:combined": 0.5, "miscounted_tones:side_by_side": 2.0}
    q = apply_effects(future_params, effects, future)
    visible = future_params.display_level("visible")
    assert q.display_level("combined").false_alarms_per_min == pytest.approx(0.5 * visible.false_alarms_per_min)
    assert q.display_level("side_by_side").tone_error_factor == pytest.approx(2.0 * visible.tone_error_factor)
    assert q.display_level("visible") == visible
    assert q.display_level("combined").tone_error_factor == future_params.display_level("combined").tone_error_factor
    for items, expected in [
        (["false_positives=2"], "has 3 display levels; name the level as false_positives:LEVEL=RATIO (LEVEL / "
                                "visible), LEVEL one of side_by_side, combined"),
        (["false_positives:visibl=2"], "'visibl' is not a display level of the protocol; the ratio is LEVEL / "
                                       "visible (the first of [analysis] display_order), LEVEL one of side_by_side, combined"),
        (["false_positives:visible=2"], "'visible' is the reference level"),
        (["hits:combined=2"], "the display effect can be set for false_positives, miscounted_tones"),
        (["false_positives:combined=2", "false_positives:combined=3"], "given twice"),
    ]:
        with pytest.raises(InputError) as info:
            parse_effects(items, future)
        assert str(info.value).startswith("--effect: ") and expected in str(info.value), str(info.value)
    # the thesis: the level may be left out (side-by-side / combined), or named
    assert parse_effects(["false_positives:side_by_side=1.5"]) == {"false_positives:side_by_side": 1.5}


def test_the_power_table_has_a_mean_per_display_level_and_ratios_to_the_reference(future_params):
    from wisar.simulation.power import power_curve

    future = _parse(FUTURE_TEXT)
    curve = power_curve([12], reps=20, params=future_params, duration_s=60.0, jobs=1, show_progress=False,
                        protocol=future, effects={"false_positives:combined": 0.5}, responses=("false_positives",))
    t = curve.table.iloc[0]
    assert [c for c in curve.table.columns if c.startswith(("mean_", "ratio"))] == \
        ["mean_visible", "mean_side_by_side", "mean_combined", "ratio_side_by_side", "ratio_combined"]
    assert t["ratio_combined"] == t["mean_combined"] / t["mean_visible"]
    # the set effect: combined false alarms at half the visible rate (Monte Carlo: 20 studies x 12 x 4 trials)
    assert t["ratio_combined"] == pytest.approx(0.5, rel=0.2)
    assert {"mean_visible", "mean_side_by_side", "mean_combined"} <= set(curve.per_rep.columns)
    assert list(curve.display_labels) == ["visible", "side_by_side", "combined"]


# ---------------------------------------------------------------------- the docs' example of a varied display

def test_the_docs_flicker_example_is_three_display_levels_with_their_own_fusion_settings(tmp_path):
    docs = (Path(__file__).resolve().parents[1] / "docs" / "protocols.md").read_text(encoding="utf-8")
    text = docs.split("### More factors", 1)[1].split("```toml\n", 1)[1].split("```", 1)[0]
    protocol = _parse(text)
    assert protocol.display("combined_steady").fusion == (("flicker_off_s", 0.0),)
    assert protocol.display("combined").mode == protocol.display("combined_steady").mode == "combined"
    assert protocol.block_size == 6 and len(protocol.cells) == 6
    stim = _set(tmp_path / "set", 12)
    from study.composer import combined_settings

    steady = combined_settings(stim, level_fusion=protocol.display("combined_steady").fusion)
    assert steady.flicker_off_s == 0.0 and combined_settings(stim).flicker_off_s > 0  # the set's own flickers
    schedule = make_schedule(0, stim, protocol=protocol)
    assert set(collections.Counter((t["display"], t["task"]) for t in schedule["trials"]).values()) == {2}


def test_protocol_check_with_a_set_checks_the_training_rule_against_its_training_videos(tmp_path, capsys):
    from wisar.cli import main

    root = _set(tmp_path / "set", 8).root
    good, bad = tmp_path / "good.toml", tmp_path / "bad.toml"
    good.write_text(_training('videos = ["t2"]\ntrials = 3'), encoding="utf-8")
    bad.write_text(_training('videos = ["t3"]'), encoding="utf-8")
    assert main(["protocol", "check", str(good), "--set", str(root)]) == 0
    assert "a training pass shows 3 trials of t2" in capsys.readouterr().out
    assert main(["protocol", "check", str(bad), "--set", str(root)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "training.videos names 't3', which is not a training video of the set" in err[0]
