"""Target kinds beyond the thesis' person and red circle (issue 23, "targets and keys").

A protocol declares a third kind (here ``vehicle``, key ``v``) in ``[[targets]]``; a stimulus set holds
ground truth of it; ``wisar check`` refuses a kind its protocol does not declare, naming it; the
runner, the scoring, the analysis and the simulated participant handle the kind as they handle the
thesis' two. The thesis preset stays as it was (tests/test_protocol.py's golden files).
"""

from __future__ import annotations

import functools
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from stimuli.fusion.modes import COMPOSE_MODES
from wisar_common.errors import InputError
from wisar_common.formats.protocol import PRESETS, parse_protocol

PRESET_TEXT = PRESETS["thesis2009"].read_text(encoding="utf-8")

#: The [[targets]] block docs/protocols.md adds for a third kind.
VEHICLE_BLOCK = ('[[targets]]\nkind = "vehicle"\nname = "Vehicle"\nexample = "a vehicle"\nkeys = ["v"]\n'
                 'confirmation = "Vehicle marked"\n\n')


def vehicle_protocol_text(text: str = PRESET_TEXT) -> str:
    """The preset with a vehicle kind (key 'v') after its two, and its own name (as docs/protocols.md edits it)."""
    assert "\n[keys]" in text and 'name = "thesis2009"' in text
    return (text.replace("\n[keys]", "\n" + VEHICLE_BLOCK + "[keys]", 1)
            .replace('name = "thesis2009"', 'name = "thesis-with-vehicles"', 1))


@functools.lru_cache(maxsize=8)
def _parse(text: str):
    return parse_protocol(text, source="p.toml", modes=COMPOSE_MODES)


def _targets_csv(path: Path, kinds) -> Path:
    rows = [{"target_id": f"t{i}", "kind": k, "variant": "", "detectable_in": "both", "frame": 3, "x": 1.0,
             "y": 2.0, "w": 5.0, "h": 5.0} for i, k in enumerate(kinds)]
    pd.DataFrame(rows).to_csv(path, index=False)
    return path


# ---------------------------------------------------------------------- the protocol declares the kind

def test_a_protocol_declares_a_third_kind_with_its_key_words_and_confirmation():
    t = _parse(vehicle_protocol_text()).targets
    assert t.kind_names == ("person", "circle", "vehicle")
    assert t.kind_of_key == {"z": "person", "x": "circle", "/": "circle", "v": "vehicle"}
    assert t.confirmations["v"] == "Vehicle marked" and t.keys_of("vehicle") == ("v",)


@pytest.mark.parametrize("old, new, message", [
    ('kind = "vehicle"', 'kind = "blue car"', "targets[2].kind: expected the kind as the targets CSVs name it"),
    ('kind = "vehicle"', 'kind = "person"', "targets[2].kind: duplicate kind 'person' (also targets[0])"),
    ('keys = ["v"]', 'keys = ["z"]', "targets[2].keys[0]: key 'z' marks two kinds: 'vehicle' and 'person'"),
    ('keys = ["v"]', 'keys = ["q"]', "targets[2].keys[0]: key 'q' is part of the abort chord"),
    ('keys = ["v"]', 'keys = ["V"]', "targets[2].keys[0]: expected one lower-case character"),
])
def test_a_bad_third_kind_is_refused_with_one_line_naming_the_field(old, new, message):
    text = vehicle_protocol_text()
    block = VEHICLE_BLOCK.replace(old, new)
    with pytest.raises(InputError) as exc:
        parse_protocol(text.replace(VEHICLE_BLOCK, block), source="p.toml", modes=COMPOSE_MODES)
    assert message in str(exc.value) and "\n" not in str(exc.value)


# ---------------------------------------------------------------------- the stimulus set holds it

def test_a_targets_csv_holds_any_kind_name_and_refuses_what_cannot_be_one(tmp_path):
    from stimuli.stimulus_set import load_targets, targets_value_problems

    ok = load_targets(_targets_csv(tmp_path / "ok.csv", ["person", "vehicle", "back_pack2"]))
    assert list(ok["kind"]) == ["person", "vehicle", "back_pack2"]
    bad = _targets_csv(tmp_path / "bad.csv", ["person", "red circle", "2cv"])
    with pytest.raises(InputError, match=r"row 3, column 'kind': expected a kind name.*got 'red circle'"):
        load_targets(bad)
    [(col, msg)] = targets_value_problems(bad)
    assert col == "kind" and "2 rows (3, 4)" in msg and "'2cv', 'red circle'" in msg
    # a caller that knows the protocol's kinds refuses any other by name
    with pytest.raises(InputError, match=r"row 3, column 'kind': expected one of \('person', 'circle'\), got 'vehicle'"):
        load_targets(_targets_csv(tmp_path / "v.csv", ["person", "vehicle"]), kinds=("person", "circle"))


@pytest.fixture()
def vehicle_set(short_synth_set, tmp_path):
    """A copy of the short synthetic set whose v1 has a vehicle (hand-written ground truth, docs/stimuli.md)."""
    s = tmp_path / "set"
    shutil.copytree(short_synth_set, s)
    add_vehicle(s, "v1")
    # the ground truth edited as docs/stimuli.md says: then 'wisar check --record' (the shared set may carry
    # a recorded identity from another test's check, which the edit would otherwise contradict)
    from stimuli.stimulus_set import load_set
    from stimuli.stimulus_set.identity import record_identity
    record_identity(load_set(s))
    return s


def add_vehicle(set_dir: Path, video_id: str, *, first: int = 20, last: int = 60) -> pd.DataFrame:
    """Append a vehicle seen in frames first..last of ``video_id`` to its targets CSV; return its rows."""
    import json

    manifest = json.loads((set_dir / "manifest.json").read_text())
    entry = next(v for v in manifest["videos"] if v["id"] == video_id)
    path = set_dir / entry["targets"]
    rows = pd.DataFrame({"target_id": f"{video_id}_veh1", "kind": "vehicle", "variant": "blue_car",
                         "detectable_in": "visible", "frame": range(first, last + 1), "x": 40.0, "y": 50.0,
                         "w": 24.0, "h": 12.0})
    pd.concat([pd.read_csv(path, keep_default_na=False, dtype={"variant": str}), rows]).to_csv(path, index=False)
    return rows


@pytest.mark.slow
def test_check_refuses_a_kind_the_protocol_does_not_declare_by_name_and_accepts_it_once_declared(vehicle_set):
    from stimuli.check import check_set

    problems = check_set(vehicle_set, protocol=_parse(PRESET_TEXT))
    assert [(p.field, "kind 'vehicle'" in p.message and "thesis2009" in p.message) for p in problems] == \
        [("kind", True)], problems
    assert "41 rows" in problems[0].message and "kind = 'vehicle'" in problems[0].message
    assert check_set(vehicle_set, protocol=_parse(vehicle_protocol_text())) == []


# ---------------------------------------------------------------------- the documented example, end to end

#: docs/stimuli.md's parameter file for the simulated participant's vehicles.
VEHICLE_PARAMS = "[levels.kind.vehicle]\ndetection_logit = 0.5\nreaction_factor = 1.2\nfalse_alarm_share = 0.2\n"


@pytest.mark.slow
def test_the_documented_vehicle_example_runs_from_protocol_to_report(short_synth_set, tmp_path):
    """docs/protocols.md "Adding a target kind" and docs/stimuli.md "A target kind of your own", as written:
    protocol init + the [[targets]] block, the set's hand-written ground truth, check, protocol check --set,
    schedule, a headless oracle session pressing 'v', simulated participants, analyze."""
    import json

    from tests.helpers.env import wisar, wisar_in_process as in_process

    # the commands in-process (wisar.cli.main: the same parser, files and exit status, ~1.5 CPU-s of imports
    # fewer each); the first refusal stays a real process, whose exit status 2 is the entry point's
    os_chdir = tmp_path
    proto = os_chdir / "vehicles.toml"
    assert in_process("protocol", "init", str(proto), "--from", "thesis2009").returncode == 0
    proto.write_text(vehicle_protocol_text(proto.read_text(encoding="utf-8")), encoding="utf-8")
    vset = tmp_path / "vset"
    shutil.copytree(short_synth_set, vset)
    truth = {v: add_vehicle(vset, v, first=f, last=l) for v, f, l in (("v1", 10, 70), ("v2", 5, 40), ("v3", 30, 80))}

    refused = wisar("check", str(vset), "--quiet")  # the set's default protocol, thesis2009, has no vehicles
    assert refused.returncode == 2 and "kind 'vehicle'" in refused.stderr and "thesis2009" in refused.stderr
    checked = in_process("check", str(vset), "--protocol", str(proto), "--record")
    assert checked.returncode == 0 and checked.stdout.strip().endswith("usable"), checked.stderr
    pc = in_process("protocol", "check", str(proto), "--set", str(vset))
    assert pc.returncode == 0 and "has keys for every target kind" in pc.stdout, pc.stderr
    sched = in_process("schedule", "--run", "0", "--set", str(vset), "--protocol", str(proto))
    assert sched.returncode == 0 and json.loads(sched.stdout)["protocol"]["name"] == "thesis-with-vehicles"

    sessions = tmp_path / "sessions"
    run = in_process("run", "--run", "0", "--set", str(vset), "--protocol", str(proto), "--agent", "oracle",
                     "--audio", "none", "--clock", "virtual", "--sessions", str(sessions))
    assert run.returncode == 0, run.stderr
    ev = pd.read_csv(sessions / "run-0000" / "events.csv", keep_default_na=False)
    assert {"z", "v"} <= set(ev.loc[ev["event"] == "key", "key"])

    no_params = in_process("simulate", "--runs", "1-3", "--set", str(vset), "--sessions", str(sessions),
                           "--protocol", str(proto))
    assert no_params.returncode == 2 and "target kind 'vehicle'" in no_params.stderr
    assert "[levels.kind.vehicle]" in no_params.stderr and len(no_params.stderr.strip().splitlines()) == 1
    (tmp_path / "vehicle_params.toml").write_text(VEHICLE_PARAMS, encoding="utf-8")
    sim = in_process("simulate", "--runs", "1-3", "--set", str(vset), "--sessions", str(sessions), "--protocol",
                     str(proto), "--params", str(tmp_path / "vehicle_params.toml"), "--jobs", "1")  # the same
    # sessions for any --jobs (tests/test_frame_cache.py runs 2); one spawned worker rather than two
    assert sim.returncode == 0, sim.stderr

    report = tmp_path / "report"
    an = in_process("analyze", str(sessions), "--set", str(vset), "--out", str(report))
    assert an.returncode == 0, an.stderr
    trials = pd.read_csv(report / "trials.csv")
    oracle = trials[trials["run"] == 0].set_index("video")
    n_vehicle = {v: 1 if v in truth else 0 for v in oracle.index}
    # the oracle hits every target of the ground truth, vehicles included, and presses nothing else
    assert oracle["vehicle_targets"].to_dict() == n_vehicle and oracle["vehicle_hits"].to_dict() == n_vehicle
    assert (oracle["vehicle_misses"] == 0).all() and (oracle["false_positives"] == 0).all()
    assert (trials["targets"] == trials["person_targets"] + trials["circle_targets"] + trials["vehicle_targets"]).all()
    assert (trials["false_positives"] == trials[["person_false_positives", "circle_false_positives",
                                                 "vehicle_false_positives"]].sum(axis=1)).all()
    kinds = pd.read_csv(report / "kinds.csv").set_index("kind")
    assert list(kinds.index) == ["person", "circle", "vehicle"]
    det = pd.read_csv(report / "detections.csv")
    veh = det[det["kind"] == "vehicle"]
    assert kinds.loc["vehicle", "target_showings"] == len(veh) == 4 * 3  # 4 runs x 3 videos with a vehicle
    assert kinds.loc["vehicle", "hits"] == veh["hit"].sum()
    assert kinds.loc["vehicle", "mean_latency_s"] == pytest.approx(veh["latency_s"].mean())
    assert kinds.loc["vehicle", "false_positives"] == trials["vehicle_false_positives"].sum()
    lsm = pd.read_csv(report / "lsmeans.csv")
    md = (report / "report.md").read_text(encoding="utf-8")
    for response in ("vehicle_detection_rate", "vehicle_false_positives"):  # modelled, or the notes say why not
        assert response in set(lsm["response"]) or f"{response}: no model (" in md, response
    assert "Detection by target kind" in md and "| vehicle " in md and ", vehicle " in md, \
        [ln for ln in md.splitlines() if "vehicle" in ln.lower()]
    presses = pd.read_csv(report / "presses.csv")
    assert set(presses.loc[presses["key"] == "v", "kind"]) == {"vehicle"}


# ---------------------------------------------------------------------- the simulated participant, per kind

def _kind_params(text: str, tmp_path: Path):
    from wisar.simulation.params import load_params

    path = tmp_path / "p.toml"
    path.write_text(text, encoding="utf-8")
    return load_params(path)


def test_the_thesis_kinds_have_their_parameters_and_a_third_kind_without_any_is_refused_by_name(tmp_path):
    from wisar.simulation.model import false_alarm_kinds
    from wisar.simulation.params import check_levels, load_params

    params = load_params()
    share = params.false_alarms.person_share
    assert (params.kind_level("person").false_alarm_share, params.kind_level("circle").false_alarm_share) == \
        (share, 1.0 - share)
    # with the thesis' two kinds the draw's threshold is person_share itself: the draws are as before
    assert false_alarm_kinds(params, {"person": ("z",), "circle": ("x", "/")}) == (("person", "circle"), (share, 1.0))
    with pytest.raises(InputError) as exc:
        check_levels(params, _parse(vehicle_protocol_text()))
    assert "target kind 'vehicle'" in str(exc.value) and "[levels.kind.vehicle]" in str(exc.value)
    assert "detection_logit, reaction_factor, false_alarm_share" in str(exc.value)
    check_levels(_kind_params(VEHICLE_PARAMS, tmp_path), _parse(vehicle_protocol_text()))
    with pytest.raises(InputError, match=r"levels.kind.vehicle' lacks 'false_alarm_share'"):
        _kind_params("[levels.kind.vehicle]\ndetection_logit = 0.5\nreaction_factor = 1.2\n", tmp_path)
    with pytest.raises(InputError, match=r"levels.kind.vehicle.false_alarm_share' must be >= 0"):
        _kind_params(VEHICLE_PARAMS.replace("= 0.2", "= -0.2"), tmp_path)


def test_a_kind_s_parameters_shift_its_notice_odds_stretch_its_reactions_and_take_its_false_alarm_share(tmp_path):
    from wisar.simulation.model import (AVERAGE_SUBJECT, detection_terms, false_alarm_presses, reaction_times_s,
                                        target_table)

    params = _kind_params("[levels.kind.vehicle]\ndetection_logit = -2.0\nreaction_factor = 2.0\n"
                          "false_alarm_share = 0.45\n", tmp_path)
    rows = [{"target_id": tid, "kind": kind, "variant": "", "detectable_in": "both", "frame": f, "x": 10.0,
             "y": 10.0, "w": 16.0, "h": 16.0} for tid, kind in (("a", "person"), ("b", "vehicle"))
            for f in range(30, 120)]
    table = target_table(pd.DataFrame(rows), fps=30.0)
    logit, _, _ = detection_terms(table, display="combined", task="one_tone", params=params)
    assert logit[1] - logit[0] == pytest.approx(-2.0)  # the same target but for its kind
    rng = np.random.default_rng(0)
    n = 4000
    rt = reaction_times_s(n, display="combined", task="one_tone", limit_s=np.full(n, 1e6), subject=AVERAGE_SUBJECT,
                          params=params, rng=rng, kinds=np.array(["person", "vehicle"] * (n // 2)))
    ratio = np.median(rt[1::2]) / np.median(rt[::2])
    assert 1.85 < ratio < 2.15  # median reaction time x 2 (lognormal medians, 2000 draws each)
    keys = {"person": ("z",), "circle": ("x",), "vehicle": ("v",)}
    pressed = []
    for seed in range(200):
        _, k = false_alarm_presses(table, display="side_by_side", task="two_tone", duration_s=60.0,
                                   subject=AVERAGE_SUBJECT, params=params, rng=np.random.default_rng(seed), keys=keys)
        pressed += k
    share = np.mean(np.array(pressed) == "v")  # 0.45 / (0.55 + 0.45 + 0.45)
    assert len(pressed) > 400 and abs(share - 0.45 / 1.45) < 4 * np.sqrt(0.31 * 0.69 / len(pressed))


@pytest.mark.slow
def test_the_fast_path_draws_a_kind_as_the_agents_model_does():
    """hits and false positives of wisar power's vectorised path against the agent's per-trial path, for a
    protocol whose kinds are person and vehicle (the thesis' circles relabelled, no circle key: its share
    of false alarms is never pressed)."""
    import dataclasses

    from wisar.simulation.fast import draw_study, simulate_trials, study_design
    from wisar.simulation.params import KindParams, load_params
    from wisar.simulation.profiles import ProfileSet, schedule_trials, thesis_like_videos

    videos = [dataclasses.replace(v, targets=v.targets.replace({"kind": {"circle": "vehicle"}}))
              for v in thesis_like_videos(duration_s=60.0)]
    schedule = schedule_trials(ProfileSet(videos))
    keys = {"person": ("z",), "vehicle": ("v",)}
    base = load_params()
    runs = range(1, 9)

    def both(vehicle: KindParams):
        params = dataclasses.replace(base, levels=base.levels + (("kind", "vehicle", vehicle),))
        agent = pd.concat([simulate_trials(params, runs=runs, seed=s, videos=videos, schedule=schedule, keys=keys)
                           for s in range(25)], ignore_index=True)
        design = study_design(params, runs=runs, videos=videos, schedule=schedule, keys=keys)
        fast = pd.concat([pd.DataFrame({k: v for k, v in draw_study(design, np.random.default_rng([7, r])).items()
                                        if k in ("hits", "false_positives")}) for r in range(25)], ignore_index=True)
        return agent, fast

    agent, fast = both(KindParams(-3.0, 1.0, 0.3))
    for resp in ("hits", "false_positives"):
        se = np.sqrt(agent[resp].var() / len(agent) + fast[resp].var() / len(fast))
        assert abs(agent[resp].mean() - fast[resp].mean()) < 4 * se, resp
    easy, _ = both(KindParams(0.0, 1.0, 0.3))
    se = np.sqrt(agent["hits"].var() / len(agent) + easy["hits"].var() / len(easy))
    assert easy["hits"].mean() - agent["hits"].mean() > 4 * se  # the comparison sees the kind's parameter


# ---------------------------------------------------------------------- making a set: wisar annotate

def test_the_annotation_s_kind_key_cycles_through_the_protocol_s_kinds_and_saves_them(tmp_path):
    from stimuli.stimulus_set import load_targets
    from study.annotate import Annotation

    ann = Annotation(90, (320, 240), kinds=("person", "circle", "vehicle"))
    assert [ann.next_kind(k) for k in ("person", "circle", "vehicle")] == ["circle", "vehicle", "person"]
    t = ann.new_target(ann.next_kind("circle"))
    assert (t.target_id, t.kind, t.variant) == ("v1", "vehicle", "vehicle")
    ann.set_key(t, 10, (20.0, 30.0, 24.0, 12.0))
    ann.set_key(t, 20, (40.0, 30.0, 24.0, 12.0))
    t.visible, t.ir_hot = True, False
    assert ann.save(tmp_path / "v1_targets.csv") == 11
    back = Annotation.from_csv(tmp_path / "v1_targets.csv", n_frames=90, image_size=(320, 240))
    assert back.kinds == ("person", "circle", "vehicle")  # a loaded kind is kept among the ones K offers
    df = load_targets(tmp_path / "v1_targets.csv", kinds=("person", "circle", "vehicle"))
    assert set(df["kind"]) == {"vehicle"} and df["x"].tolist()[5] == pytest.approx(30.0)
    # the thesis' kinds by default, as before
    assert Annotation(90, (320, 240)).kinds == ("person", "circle")


# ---------------------------------------------------------------------- a real X11 window

@pytest.mark.slow
@pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool")), reason="needs Xvfb and xdotool")
def test_in_a_real_window_the_new_kind_s_key_marks_and_shows_its_confirmation(tmp_path):
    import os
    import subprocess
    import sys
    import time
    import json

    import cv2

    from tests.helpers.xvfb import xvfb_display

    proto = tmp_path / "vehicles.toml"
    proto.write_text(vehicle_protocol_text(), encoding="utf-8")
    # the child of test_protocol_screens' real-window test: play_video with the protocol's keys, the log printed
    from tests.test_protocol_screens import _WINDOW_CHILD

    with xvfb_display("1280x720") as name:
        env = dict(os.environ, DISPLAY=name, SDL_VIDEODRIVER="x11", SDL_AUDIODRIVER="dummy")
        cmd = [sys.executable, "-c", _WINDOW_CHILD, str(proto), str(tmp_path / "shots")]
        with subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as child:
            started = child.stdout.readline()
            if started.startswith("started"):
                time.sleep(0.5)
                subprocess.run(["xdotool", "key", "v"], env=env, check=True, timeout=30)  # the vehicle's key
            try:
                out, err = child.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                child.kill()
                raise
    assert started.startswith("started"), err
    assert json.loads(out.strip().splitlines()[-1]) == [["key", "v"]], err
    shot = cv2.imread(str(tmp_path / "shots" / "video_confirmation.png"))
    assert ((shot[600:] > 200).all(axis=2)).sum() > 300  # "Vehicle marked": white text in the band under the video


# ---------------------------------------------------------------------- the analysis' per-kind responses and table

@pytest.mark.slow
def test_a_kind_s_responses_are_derived_from_the_protocol_and_their_ls_means_are_the_balanced_means():
    from analysis import tables as T
    from tests.helpers.study_tables import model_fit, synthetic_study

    assert T.kind_responses(_parse(PRESET_TEXT)) == ()  # the preset's responses are the thesis' only
    vehicles = _parse(vehicle_protocol_text())
    assert T.kind_responses(vehicles) == ("vehicle_detection_rate", "vehicle_false_positives")
    assert T.response_label("vehicle_false_positives") == "False Positives (vehicle)"
    trials = synthetic_study()[0]
    rng = np.random.default_rng(3)
    comb = (trials["display"] == "combined").to_numpy()
    hits = (rng.random(len(trials)) < np.where(comb, 0.9, 0.55)).astype(int)
    trials = trials.assign(vehicle_targets=1, vehicle_hits=hits, vehicle_misses=1 - hits,
                           vehicle_false_positives=rng.poisson(np.where(comb, 0.3, 0.8)))
    trials.loc[trials.index[:5], "vehicle_targets"] = 0  # trials without a vehicle: no rate, left out
    trials.loc[trials.index[:5], ["vehicle_hits", "vehicle_misses"]] = 0
    data = T.with_kind_rates(trials, ["vehicle"])
    assert data["vehicle_detection_rate"].isna().sum() == 5
    models = T.fit_responses(data, responses=T.kind_responses(vehicles), fit=model_fit())
    assert set(models.models) == {"vehicle_detection_rate", "vehicle_false_positives"}
    for resp in ("vehicle_false_positives",):  # balanced (Table 3.1, cyclic orders): LS means = plain means
        lsm = models[resp].lsmeans["display"].set_index("display")["lsmean"]
        plain = data.groupby("display")[resp].mean()
        assert lsm.to_dict() == pytest.approx(plain.to_dict(), abs=1e-9)
    assert models["vehicle_detection_rate"].p("display") < 1e-3  # the planted 0.9 vs 0.55


def test_the_kind_table_counts_each_kind_s_hits_misses_reaction_times_and_false_positives():
    from analysis import tables as T

    det = pd.DataFrame({"kind": ["person", "vehicle", "vehicle", "vehicle"], "display": ["combined"] * 2 +
                        ["side_by_side"] * 2, "hit": [1, 1, 0, 1], "latency_s": [0.5, 0.8, np.nan, 1.4]})
    trials = pd.DataFrame({"person_false_positives": [1, 0], "circle_false_positives": [0, 0],
                           "vehicle_false_positives": [2, 1]})
    table = T.detection_by_kind(trials, det, _parse(vehicle_protocol_text()).targets).set_index("kind")
    assert list(table.index) == ["person", "circle", "vehicle"]
    v = table.loc["vehicle"]
    assert (v["name"], v["target_showings"], v["hits"], v["misses"]) == ("Vehicle", 3, 2, 1)
    assert (v["rate_combined"], v["rate_side_by_side"]) == (1.0, 0.5)
    assert (v["mean_latency_s"], v["median_latency_s"]) == pytest.approx((1.1, 1.1))
    assert (v["false_positives"], v["false_positives_per_trial"]) == (3, 1.5)
    assert table.loc["circle", "target_showings"] == 0 and np.isnan(table.loc["circle", "rate"])
