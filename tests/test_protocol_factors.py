"""Extra factors (``[[factors]]``): a protocol's third (fourth, ...) factor crossed with display and task,
whose levels override per-trial settings (the combined display's fusion settings, the tone schedule).

Oracles: the definitions of a balanced design (each participant sees each cell equally often; over a
block each video is in each cell equally often), counted on the schedules ``make_schedule`` writes; the
protocol's own overrides read back from what the schedule and the composer get.
"""

from __future__ import annotations

import collections
import json
from pathlib import Path

import pytest

from stimuli.fusion.modes import COMPOSE_MODES
from stimuli.stimulus_set import load_set
from study.schedule import make_schedule, schedule_summary, training_pass
from wisar_common.errors import InputError
from wisar_common.formats.protocol import balance_text, describe, parse_protocol
from wisar_common.formats.schedule import validate_schedule
from tests.test_protocol_design import _set  # a manifest-only set of N study videos

DATA = Path(__file__).resolve().parent / "data"
OPACITY_TEXT = (DATA / "protocols" / "opacity.toml").read_text(encoding="utf-8")


def _parse(text, **kw):
    return parse_protocol(text, source="p.toml", modes=COMPOSE_MODES, **kw)


def _edit(old, new, text=OPACITY_TEXT):
    assert old in text, old
    return text.replace(old, new, 1)


@pytest.fixture(scope="module")
def eight(tmp_path_factory):
    return _set(tmp_path_factory.mktemp("eight") / "set", 8)


# ---------------------------------------------------------------------- the protocol

def test_a_factor_makes_cells_of_three_characters_and_the_williams_rows_run_over_the_product():
    p = _parse(OPACITY_TEXT)
    assert p.factor_keys == ("opacity",)
    assert [c.code for c in p.cells] == ["SHf", "SHs", "SLf", "SLs", "CHf", "CHs", "CLf", "CLs"]
    assert p.cell("CLs").factors == (("opacity", "strong"),)
    assert p.factor("opacity").level("faint").overrides == (("alpha", 0.25),)
    assert p.block_size == 8 and len(p.table) == 8
    bal = p.balance()
    assert bal.balanced
    assert all(set(r.values()) == {1} for r in bal.per_row) and all(set(c.values()) == {1} for c in bal.per_column)
    assert p.fixed == "display * task * opacity + video + position"


def test_a_latin_square_over_the_product_is_balanced_too():
    p = _parse(_edit('counterbalancing = "williams"', 'counterbalancing = "latin"'))
    assert p.counterbalancing == "latin" and p.block_size == 8 and p.balance().balanced
    assert p.table[1] == p.table[0][1:] + p.table[0][:1]  # the cyclic square


def test_an_explicit_table_takes_codes_with_a_character_per_factor():
    rows = [["SHf", "SHs", "SLf", "SLs", "CHf", "CHs", "CLf", "CLs"][k:] + ["SHf", "SHs", "SLf", "SLs", "CHf", "CHs",
                                                                            "CLf", "CLs"][:k] for k in range(8)]
    table = "table = [\n" + "".join(f"  {json.dumps(r)},\n" for r in rows) + "]\n"
    p = _parse(_edit('counterbalancing = "williams"', 'counterbalancing = "table"\n' + table))
    assert p.table[3][0] == "SLs" and p.block_size == 8 and p.balance().balanced
    with pytest.raises(InputError, match=r"design.table\[0\]\[0\]: unknown cell code 'SH'"):
        _parse(_edit('counterbalancing = "williams"', 'counterbalancing = "table"\n'
                     + table.replace('"SHf"', '"SH"', 1)))


def test_check_and_show_print_the_factor_per_participant_and_per_block():
    p = _parse(OPACITY_TEXT)
    text = balance_text(p)
    assert "2 displays x 2 tasks x 2 opacity = 8 cells" in text and "block size 8 runs" in text
    per_row = text.split("factor opacity per participant (row): how often each level is seen\n", 1)[1]
    lines = per_row.splitlines()
    assert lines[0].split() == ["row", "faint", "strong"]
    assert [ln.split() for ln in lines[1:9]] == [[str(i), "4", "4"] for i in range(8)]
    per_block = text.split("factor opacity per block of 8 runs: video x level counts\n", 1)[1].splitlines()
    assert [ln.split() for ln in per_block[1:9]] == [[str(v), "4", "4"] for v in range(1, 9)]
    shown = describe(p)
    assert "factor opacity (Overlay Opacity; the cell code's character 3):" in shown
    assert "f  faint           Faint               alpha 0.25" in shown


BAD = [
    ("key = \"opacity\"\nlabel", "key = \"display\"\nlabel", r"factors\[0\]\.key: expected a new name .* got 'display'"),
    ("code = \"s\"\nlabel = \"Strong\"", "code = \"f\"\nlabel = \"Strong\"",
     r"factors\[0\]\.levels\[1\]\.code: duplicate code 'f' \(also factors\[0\]\.levels\[0\]\)"),
    ("key = \"strong\"", "key = \"faint\"", r"factors\[0\]\.levels\[1\]\.key: duplicate key 'faint'"),
    ("overrides = { alpha = 0.25 }", "overrides = { opacity = 0.25 }",
     r"factors\[0\]\.levels\[0\]\.overrides\.opacity: unknown field; expected some of \['alpha'"),
    ("overrides = { alpha = 0.25 }", "overrides = { alpha = \"faint\" }",
     r"factors\[0\]\.levels\[0\]\.overrides\.alpha: expected a number, got 'faint'"),
    ("mode = \"combined\"", "mode = \"visible\"",
     r"factors\[0\]\.levels\[0\]\.overrides\.alpha: a fusion setting, but no display level has mode = \"combined\""),
    ("mode = \"combined\"", "mode = \"combined\"\nfusion = { alpha = 0.5 }",
     r"factors\[0\]\.levels\[0\]\.overrides\.alpha: also set by display level 'combined'"),
    ("overrides = { alpha = 0.9 }", "overrides = { count_min = 2.5 }",
     r"levels\[1\]\.overrides\.count_min: expected a whole number of tones >= 2"),
    ("overrides = { alpha = 0.25 }", "", r"no level of factor 'opacity' overrides anything|"),
    ("study_videos = 8", "study_videos = 4", r"design.study_videos: 4 videos are too few for the design's 8 cells"),
    ("study_videos = 8", "study_videos = 12", r"a Williams design over 8 cells needs a multiple of 8 videos, got 12"),
    # "kind" names the target kinds' parameter tables ([levels.kind.KIND]) and the detections' column
    ("key = \"opacity\"", "key = \"kind\"", r"factors\[0\]\.key: expected a new name .*got 'kind'"),
    ("[[factors.levels]]\nkey = \"strong\"", "[[factors.levelz]]\nkey = \"strong\"",
     r"factors\[0\]\.levelz: unknown field"),
]


@pytest.mark.parametrize("old,new,expected", BAD, ids=[b[2][:40] for b in BAD])
def test_a_bad_factor_is_refused_with_one_line_naming_the_field(old, new, expected):
    text = _edit(old, new)
    if old == "overrides = { alpha = 0.25 }" and new == "":
        text = _edit("overrides = { alpha = 0.9 }", "", text)
        expected = r"factors\[0\]\.levels: no level of factor 'opacity' overrides anything"
    with pytest.raises(InputError, match=expected) as info:
        _parse(text)
    assert "\n" not in str(info.value) and str(info.value).startswith("p.toml: ")


def test_a_post_video_question_with_a_factors_key_is_refused_naming_the_factor():
    # both would be a responses.csv column of the same name; [[questions]] is appended to the one list
    text = OPACITY_TEXT + '\n[[questions]]\nkey = "opacity"\ntext = "How strong was the overlay (0-4)?"\nmax = 4\n'
    with pytest.raises(InputError, match=r"^p.toml: factors\[0\]\.key: 'opacity' is also a post-video "
                                         r"question's key") as info:
        _parse(text)
    assert "\n" not in str(info.value)
    assert _parse(text.replace('key = "opacity"\ntext', 'key = "strength"\ntext')).questions[-1].key == "strength"


def test_a_factor_level_the_table_never_schedules_is_refused_naming_the_level():
    rows = [["SHf", "SLf", "CHf", "CLf"] * 2] * 2
    table = "table = [\n" + "".join(f"  {json.dumps(r)},\n" for r in rows) + "]\n"
    text = _edit('counterbalancing = "williams"', 'counterbalancing = "table"\nallow_unbalanced = true\n' + table)
    with pytest.raises(InputError, match=r"p.toml: factors\[0\]\.levels\[1\]: level 'strong' of factor 'opacity' "
                                         r"is never scheduled"):
        _parse(text)


def test_analysis_fixed_may_name_the_factor_and_refuses_an_unknown_term():
    p = _parse(OPACITY_TEXT + '\n[analysis]\nfixed = "display * task + opacity + video + position"\n')
    assert p.fixed == "display * task + opacity + video + position"
    with pytest.raises(InputError, match=r"analysis.fixed: unknown term 'opacty'; expected terms of display, task, "
                                         r"opacity, video, position"):
        _parse(OPACITY_TEXT + '\n[analysis]\nfixed = "display * task * opacty"\n')


# ---------------------------------------------------------------------- schedule.json

def test_every_trial_of_a_schedule_names_its_level_and_a_block_balances_the_factor(eight):
    p = _parse(OPACITY_TEXT)
    block = [make_schedule(run, eight, protocol=p) for run in range(p.block_size)]
    for s in block:
        validate_schedule(s, source="s")
        for t in s["trials"]:
            assert t["factors"] == dict(p.cell(t["code"]).factors)
        assert collections.Counter(t["factors"]["opacity"] for t in s["trials"]) == {"faint": 4, "strong": 4}
        assert {t["factors"]["opacity"] for t in s["training"]} == {"faint", "strong"}  # spread over training
    per_video = collections.Counter((t["number"], t["display"], t["task"], t["factors"]["opacity"])
                                    for s in block for t in s["trials"])
    assert len(per_video) == 8 * 8 and set(per_video.values()) == {1}
    assert "opacity" in schedule_summary(block[0]).splitlines()[1]


def test_the_schedule_refuses_a_trial_without_its_level_or_with_an_unknown_one(eight):
    p = _parse(OPACITY_TEXT)
    s = make_schedule(0, eight, protocol=p)
    bad = json.loads(json.dumps(s))
    bad["trials"][2]["factors"]["opacity"] = "medium"
    with pytest.raises(InputError, match=r"s: trials\[2\]: factors: level 'medium' is not a level of factor 'opacity'"):
        validate_schedule(bad, source="s")
    bad = json.loads(json.dumps(s))
    del bad["training"][0]["factors"]
    with pytest.raises(InputError, match=r"s: training\[0\] lacks 'factors'"):
        validate_schedule(bad, source="s")
    bad = json.loads(json.dumps(s))
    t = bad["trials"][0]
    t["factors"]["opacity"] = "strong" if t["factors"]["opacity"] == "faint" else "faint"
    with pytest.raises(InputError, match=r"s: trials\[0\]: code '...' is not the cell of display"):
        validate_schedule(bad, source="s")


def test_a_tone_override_sets_the_number_of_tones_of_that_levels_trials(eight):
    text = _edit("overrides = { alpha = 0.9 }", "overrides = { count_min = 2, count_max = 2 }")
    p = _parse(text)
    s = make_schedule(3, eight, protocol=p)
    for t in s["trials"] + s["training"]:
        if t["factors"]["opacity"] == "strong":
            assert len(t["tones"]) == 2
        else:
            assert 4 <= len(t["tones"]) <= 9
    assert p.trial_tone_config({"opacity": "strong"}).count_max == 2
    with pytest.raises(InputError, match="no level of factor 'opacity' given"):
        p.trial_tone_config({})


def test_training_cells_all_shows_every_cell_of_the_product(eight):
    p = _parse(OPACITY_TEXT + "\n[training]\ncells = \"all\"\n")
    s = make_schedule(0, eight, protocol=p)
    assert len(s["training"]) == 8
    assert {(t["display"], t["task"], t["factors"]["opacity"]) for t in s["training"]} == \
        {(c.display, c.task, dict(c.factors)["opacity"]) for c in p.cells}
    assert training_pass(s, 2, eight, protocol=p) == training_pass(s, 2, eight, protocol=p)


# ---------------------------------------------------------------------- the runner and the session files

def _first_shown(schedule, display, level):
    """The video of the first trial (training pass 1, then the study) shown at ``display`` and opacity ``level``."""
    for t in schedule["training"] + schedule["trials"]:
        if t["display"] == display and t["factors"]["opacity"] == level:
            return t["video_id"]
    raise AssertionError(f"no {display} trial at {level}")


def _composed_first_frame(stim, video_id, alpha, size):
    """Frame 0 of ``video_id`` as the combined display composes it at overlay opacity ``alpha``."""
    from stimuli.fusion import FramePipeline
    from study.composer import combined_settings, frame_composer
    from study.presentation import FrameSource
    from wisar_common.formats.calibration import load_calibration

    video = stim.video(video_id)
    fusion = combined_settings(stim, level_fusion=(("alpha", alpha),))
    pipe = FramePipeline(load_calibration(stim.calibration), ir_input=stim.ir_input_settings()).replace(
        threshold=fusion.threshold, alpha=fusion.alpha, hue_deg=fusion.hue_deg)
    from stimuli.fusion import Flicker
    compose = frame_composer("combined", pipe, Flicker(fusion.flicker_on_s, fusion.flicker_off_s), fps=video.fps,
                             size=size, fit_only=True)
    src = FrameSource(video.visible, video.ir, compose=compose, n_frames=video.frames, reserve_cpu=False)
    try:
        return src.get(0)
    finally:
        src.close()


def test_an_oracle_session_applies_each_trials_level_and_logs_it(short_synth_set, tmp_path):
    import cv2

    from study.agents import OracleAgent
    from study.display import confirmation_band_px
    from study.session import SessionConfig, run_session
    from tests.helpers.files import header, rows
    from wisar_common.formats import session as S

    path = tmp_path / "opacity.toml"
    path.write_text(OPACITY_TEXT, encoding="utf-8")
    shots = tmp_path / "shots"
    folder = run_session(SessionConfig(run=5, set_path=short_synth_set, sessions_dir=tmp_path / "s", audio="none",
                                       clock="virtual", window_size=(320, 240), protocol=str(path),
                                       screenshots_dir=shots), agent=OracleAgent())
    session = json.loads((folder / "session.json").read_text())
    assert session["status"] == "completed" and session["csv_version"] == S.CSV_VERSION == 3
    assert header(folder / "responses.csv")[7:10] == ["display", "task", "opacity"]
    sched = json.loads((folder / "schedule.json").read_text())
    study = [r for r in rows(folder / "responses.csv") if r["phase"] == "study"]
    by_position = {t["position"]: t for t in sched["trials"]}
    assert [r["opacity"] for r in study] == [by_position[int(r["trial"])]["factors"]["opacity"] for r in study]
    assert collections.Counter(r["opacity"] for r in study) == {"faint": 4, "strong": 4}
    # the combined display's screenshots at each level are the frames composed at that level's alpha, not the other's
    stim = load_set(short_synth_set)
    size = (320, 240 - confirmation_band_px(240))
    for level, alpha, other in (("faint", 0.25, 0.9), ("strong", 0.9, 0.25)):
        shot = cv2.imread(str(shots / f"video_combined_{level}.png"))
        video_id = _first_shown(sched, "combined", level)
        scores = {a: float(cv2.matchTemplate(shot, _composed_first_frame(stim, video_id, a, size),
                                             cv2.TM_SQDIFF_NORMED).min()) for a in (alpha, other)}
        assert scores[alpha] < 1e-4 < scores[other], (level, scores)
    assert (shots / "video_side_by_side_faint.png").is_file()
    # the table's level reached the composer: an unknown level in the schedule is an error naming it
    bad = json.loads((folder / "schedule.json").read_text())
    bad["trials"][0]["factors"]["opacity"] = "medium"
    with pytest.raises(InputError, match="level 'medium' is not a level of factor 'opacity'"):
        validate_schedule(bad, source="schedule.json")


def test_a_command_line_setting_the_factor_varies_is_refused_naming_the_option(short_synth_set, tmp_path):
    from study.agents import OracleAgent
    from study.session import SessionConfig, run_session

    path = tmp_path / "opacity.toml"
    path.write_text(OPACITY_TEXT, encoding="utf-8")
    with pytest.raises(InputError, match=r"--alpha: protocol 'opacity-2x2x2'\'s factor 'opacity' sets alpha per trial"):
        run_session(SessionConfig(run=0, set_path=short_synth_set, sessions_dir=tmp_path / "s", audio="none",
                                  clock="virtual", window_size=(320, 240), protocol=str(path), alpha=0.5),
                    agent=OracleAgent())


# ---------------------------------------------------------------------- the simulated participant

PARAMS = DATA / "params" / "opacity.toml"


def test_participant_parameters_per_factor_level_and_a_missing_level_refused_by_name(tmp_path):
    from wisar.simulation.params import check_levels, load_params

    p = _parse(OPACITY_TEXT)
    params = load_params(PARAMS)
    check_levels(params, p)
    strong = params.factor_level("opacity", "strong")
    assert (strong.detection_logit, strong.false_alarm_factor) == (0.8, 1.6)
    with pytest.raises(InputError, match=r"no parameters for level 'faint' of factor 'opacity'; add a "
                                         r"\[levels\.opacity\.faint\] table"):
        check_levels(load_params(), p)
    half = tmp_path / "half.toml"
    half.write_text(PARAMS.read_text().split("[levels.opacity.strong]")[0] + "[levels.opacity.strong]\n"
                    "detection_logit = 0.8\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"'levels.opacity.strong' lacks 'reaction_factor'"):
        load_params(half)


def _opacity_inputs():
    from wisar.simulation.profiles import ProfileSet, schedule_trials, thesis_like_videos

    videos = thesis_like_videos(duration_s=60.0, n_videos=8)
    return videos, schedule_trials(ProfileSet(videos), protocol=_parse(OPACITY_TEXT))


@pytest.mark.slow  # seconds of CPU: simulated studies
def test_the_models_per_trial_and_vectorised_paths_give_the_factors_effects_alike():
    # model.py's functions (simulate_trials, the agent's path) and fast.py's vectorised draws, per opacity level:
    # the same means within their standard errors, and the strong level's false alarms 1.6 x the faint's
    import numpy as np
    import pandas as pd

    from wisar.simulation.fast import draw_study, simulate_trials, study_design
    from wisar.simulation.params import load_params

    params = load_params(PARAMS)
    videos, schedule = _opacity_inputs()
    runs = range(8)
    agent = pd.concat([simulate_trials(params, runs=runs, seed=s, videos=videos, schedule=schedule)
                       for s in range(25)], ignore_index=True)
    design = study_design(params, runs=runs, videos=videos, schedule=schedule)
    assert list(design.trials.columns) == ["run", "video", "number", "position", "display", "task", "opacity"]
    assert (design.trials["opacity"].to_numpy() == agent.loc[:len(design.trials) - 1, "opacity"].to_numpy()).all()
    fast = pd.concat([design.trials.assign(**draw_study(design, np.random.default_rng([1, rep])))
                      for rep in range(25)], ignore_index=True)
    for resp in ("false_positives", "hits", "miscounted_tones"):
        for level in ("faint", "strong"):
            a = agent.loc[agent["opacity"] == level, resp]
            b = fast.loc[fast["opacity"] == level, resp]
            se = np.sqrt(a.var() / len(a) + b.var() / len(b))
            assert abs(a.mean() - b.mean()) < 4 * se, (resp, level)
    for frame in (agent, fast):
        fp = frame.groupby("opacity")["false_positives"].mean()
        assert 1.3 < fp["strong"] / fp["faint"] < 2.0  # 1.6 set
        hits = frame.groupby("opacity")["hits"].mean()
        assert hits["strong"] > hits["faint"]
    # the model's false-alarm rate of a trial is the display's x the task's x the level's, exactly
    from wisar.simulation.model import tone_error_probability
    from wisar.simulation.model import draw_subject

    subject = draw_subject(params, seed=0, run=0)
    base = tone_error_probability(display="combined", task="two_tone", subject=subject, params=params)
    strong = tone_error_probability(display="combined", task="two_tone", subject=subject, params=params,
                                    factors=(("opacity", "strong"),))
    assert strong == pytest.approx(min(base * 1.3, params.tones.max_prob))


def test_a_simulated_session_of_the_factor_protocol_through_the_runner(short_synth_set, tmp_path):
    from study.session import SessionConfig, run_session
    from tests.helpers.files import rows
    from wisar.simulation.agent import make_model_agent

    path = tmp_path / "opacity.toml"
    path.write_text(OPACITY_TEXT, encoding="utf-8")
    folder = run_session(SessionConfig(run=2, set_path=short_synth_set, sessions_dir=tmp_path / "s", audio="none",
                                       clock="virtual", window_size=(320, 240), protocol=str(path)),
                         agent=make_model_agent(run=2, seed=0, params_path=PARAMS),
                         draw_videos=False)  # undrawn: the same files (tests/test_frame_cache.py); the levels'
    # pixels are the oracle session's screenshots above
    study = [r for r in rows(folder / "responses.csv") if r["phase"] == "study"]
    assert len(study) == 8 and {r["opacity"] for r in study} == {"faint", "strong"}


# ---------------------------------------------------------------------- the analysis, power and the docs' example

def test_the_balance_check_and_the_levels_count_and_refuse_the_factors_levels():
    import pandas as pd

    from analysis.tables import Levels, balance_check

    p = _parse(OPACITY_TEXT)
    levels = Levels.of(p)
    sched = pd.DataFrame([{"run": r, "video": f"v{n}", "display": p.cell(code).display, "task": p.cell(code).task,
                           "opacity": dict(p.cell(code).factors)["opacity"]}
                          for r in range(8) for n, code in enumerate(p.table[r], start=1)])
    bal = balance_check(sched, levels)
    assert bal.ok and bal.cells.shape == (8, 8) and set(bal.cells.to_numpy().ravel()) == {1}
    assert "Combined / Two Tone / Strong" in bal.cells.columns
    short = balance_check(sched[sched["run"] < 5], levels)
    assert not short.ok and "video x display x task x opacity combinations seen unequally often" in short.problems[0]
    with pytest.raises(InputError, match="opacity 'medium' is not a level of protocol 'opacity-2x2x2'"):
        levels.check(sched.assign(opacity="medium"))
    with pytest.raises(InputError, match="no column 'opacity'"):
        levels.check(sched.drop(columns="opacity"))


def _docs_example():
    docs = (Path(__file__).resolve().parents[1] / "docs" / "protocols.md").read_text(encoding="utf-8")
    part = docs.split("#### Worked example: overlay opacity", 1)[1].split("\n## ", 1)[0]
    blocks = [b.split("```", 1)[0] for b in part.split("```toml\n")[1:]]
    commands = part.split("```sh\n", 1)[1].split("```", 1)[0].strip().splitlines()
    return blocks[0], blocks[1], commands


def test_the_docs_example_is_the_tests_protocol_and_parameters():
    protocol, params, _ = _docs_example()
    assert protocol == OPACITY_TEXT and params == PARAMS.read_text(encoding="utf-8")


@pytest.mark.slow
def test_the_docs_opacity_example_runs_as_written(tmp_path):
    # every command of docs/protocols.md's example, in order, from a new folder; only the set's videos are
    # 3 s long and use the mount's true calibration (the commands are otherwise as written), and the power
    # curve has fewer replications, so that the test takes a minute rather than ten. The commands run
    # in-process (wisar.cli.main, the same parser and exit status; fds 1 and 2 caught): what is proven is that
    # the commands as written work together, not the entry point, whose exit statuses real processes prove
    # (tests/test_promise.py's crash classes, tests/test_bad_input.py); ~1.5 CPU-s of imports saved per command
    import csv

    from stimuli.synthetic.flyover import calibration_from_mount
    from tests.helpers.env import wisar_in_process
    from wisar_common.formats.calibration import save_calibration

    protocol, params, commands = _docs_example()
    (tmp_path / "opacity.toml").write_text(protocol, encoding="utf-8")
    (tmp_path / "opacity_params.toml").write_text(params, encoding="utf-8")
    save_calibration(calibration_from_mount(), tmp_path / "cal.json")
    out = {}
    for line in commands:
        args = line.split()
        assert args[0] == "wisar", line
        # one process each for synth, simulate and power (--workers/--jobs 1): their files are the same for any
        # count (tests/test_power.py's curve for any process count, tests/test_frame_cache.py's sessions of 2
        # jobs, the short set's 2 synth workers prove the parallel paths); a spawned worker imports the
        # application again, 1-2 CPU-s each
        if args[1] == "synth":
            args = [a if a != "20" else "3" for a in args] + ["--calibration", "cal.json", "--workers", "1"]
        if args[1] == "simulate":
            args += ["--jobs", "1"]
        if args[1] == "power":
            args[args.index("--reps") + 1] = "4"
            args[args.index("--runs") + 1] = "8-16:8"
            args += ["--jobs", "1"]
        res = wisar_in_process(*args[1:], cwd=tmp_path, timeout_s=900)
        assert res.returncode == 0, (line, res.stderr[-2000:])
        out[args[1]] = res.stdout
    assert "2 displays x 2 tasks x 2 opacity = 8 cells" in out["protocol"] and "\nbalanced\n" in out["protocol"]
    assert "opacity" in out["schedule"].splitlines()[1] or '"factors"' in out["schedule"]
    with open(tmp_path / "oracle" / "run-0000" / "responses.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["opacity"] for r in rows if r["phase"] == "study"} == {"faint", "strong"}
    with open(tmp_path / "report" / "anova.csv", newline="") as fh:
        anova = list(csv.DictReader(fh))
    terms = {(r["response"], r["term"]) for r in anova}
    for term in ("opacity", "display:opacity", "task:opacity", "display:task:opacity"):
        assert ("false_positives", term) in terms, term
    report = (tmp_path / "report" / "report.md").read_text(encoding="utf-8")
    assert "## Factor: Overlay Opacity" in report and (tmp_path / "report" / "figures" / "factor_opacity.png").is_file()
    with open(tmp_path / "report" / "trials.csv", newline="") as fh:
        trials = list(csv.DictReader(fh))
    assert len(trials) == 64 and {r["opacity"] for r in trials} == {"faint", "strong"}
    with open(tmp_path / "power" / "power_curve.csv", newline="") as fh:
        curve = list(csv.DictReader(fh))
    assert sorted({int(r["n_runs"]) for r in curve}) == [8, 16]


@pytest.mark.slow  # seconds of CPU: simulated studies
def test_power_plans_a_factor_protocol_in_multiples_of_its_block(tmp_path):
    from wisar.simulation.power import power_curve

    p = _parse(OPACITY_TEXT)
    curve = power_curve([8, 16], reps=3, params_path=PARAMS, duration_s=20.0, protocol=p, show_progress=False)
    assert sorted(set(curve.table["n_runs"])) == [8, 16]
    assert curve.table["power"].between(0, 1).all()
    with pytest.raises(InputError, match="--runs: 12 is not a multiple of 8 \\(the protocol.s block size\\)"):
        from wisar.simulation.power import parse_study_sizes

        parse_study_sizes("8-20:4", block_size=p.block_size)


def test_the_analysis_of_a_three_factor_study_gives_rs_ls_means_and_anova():
    # analysis.tables.fit_responses with the protocol's default fixed terms on 16 simulated participants of the
    # opacity protocol, against lme4 + lmerTest + emmeans (tests/data/r_golden/make_golden_factors.R)
    import numpy as np
    import pandas as pd

    from analysis.tables import Levels, fit_responses, lsmeans_long

    gold = DATA / "r_golden"
    trials = pd.read_csv(gold / "study_opacity.csv")
    models = fit_responses(trials, responses=("false_positives", "miscounted_tones"),
                           levels=Levels.of(_parse(OPACITY_TEXT)))
    for resp in ("false_positives", "miscounted_tones"):
        golden = json.loads((gold / f"golden_study_opacity_{resp}.json").read_text())
        assert golden["fixed"] == models.fixed == "display * task * opacity + video + position"
        r_anova = pd.DataFrame(golden["anova"]["satterthwaite"]).set_index("term")
        ours = models[resp].anova.set_index("term")
        for term in ("opacity", "display:opacity", "task:opacity", "display:task:opacity"):
            np.testing.assert_allclose(ours.loc[term, ["F", "den_df", "p"]].to_numpy(float),
                                       r_anova.loc[term, ["F", "den_df", "p"]].to_numpy(float), rtol=1e-4)
        r_lsm = pd.DataFrame(golden["lsmeans"]["opacity"]["satterthwaite"]).set_index("opacity")
        ours = models[resp].lsmeans["opacity"].set_index("opacity")
        np.testing.assert_allclose(ours.loc[["faint", "strong"], ["lsmean", "se", "df"]].to_numpy(float),
                                   r_lsm.loc[["faint", "strong"], ["lsmean", "se", "df"]].to_numpy(float), rtol=1e-4)
        r_pairs = pd.DataFrame(golden["pairs"]["opacity"]["satterthwaite"])
        np.testing.assert_allclose(models[resp].pairs["opacity"][["estimate", "se", "p"]].to_numpy(float),
                                   r_pairs[["estimate", "se", "p"]].to_numpy(float), rtol=1e-4)
    long = lsmeans_long(models)
    assert "opacity" in long.columns and set(long["spec"]) >= {"opacity", "display:opacity"}


def test_a_factor_session_interrupted_mid_study_resumes_with_each_trials_level(short_synth_set, tmp_path):
    from study.agents import OracleAgent
    from study.session import SessionConfig, run_session
    from tests.helpers.files import rows

    class Interrupted(OracleAgent):
        def plan_video(self, trial):  # Ctrl+C before the fourth study video
            if trial.phase == "study" and trial.trial == 4:
                raise KeyboardInterrupt
            return super().plan_video(trial)

    path = tmp_path / "opacity.toml"
    path.write_text(OPACITY_TEXT, encoding="utf-8")
    cfg = SessionConfig(run=6, set_path=short_synth_set, sessions_dir=tmp_path / "s", audio="none", clock="virtual",
                        window_size=(320, 240), protocol=str(path))
    with pytest.raises(KeyboardInterrupt):  # undrawn videos: the same files (tests/test_frame_cache.py)
        run_session(cfg, agent=Interrupted(), draw_videos=False)
    folder = tmp_path / "s" / "run-0006"
    assert [r["opacity"] for r in rows(folder / "responses.csv") if r["phase"] == "study"]  # some rows before
    run_session(SessionConfig(**{**cfg.__dict__, "resume": True}), agent=OracleAgent(), draw_videos=False)
    sched = json.loads((folder / "schedule.json").read_text())
    level = {t["position"]: t["factors"]["opacity"] for t in sched["trials"]}
    study = [r for r in rows(folder / "responses.csv") if r["phase"] == "study"]
    assert sorted(int(r["trial"]) for r in study) == list(range(1, 9))
    assert all(r["opacity"] == level[int(r["trial"])] for r in study)
    session = json.loads((folder / "session.json").read_text())
    assert session["status"] == "completed" and session["csv_version"] == 3 and len(session["resumes"]) == 1
