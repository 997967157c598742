"""``wisar power``: the vectorised fast path, the power curve, its engines and its command line.

Oracles: the agent's own model path (``wisar.simulation.fast.simulate_trials``, which
tests/test_simulate.py proves draw for draw equal to what the runner records)
for the distribution of the vectorised draws; binomial error rates under a null
effect; the same seed on 1 process, 2 processes and a Dask LocalCluster.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from wisar_common.errors import InputError
from wisar.simulation.fast import draw_study, simulate_trials, study_design
from wisar.simulation.params import load_params
from wisar.simulation.power import apply_effects, parse_effects, parse_study_sizes, power_curve, write_outputs
from wisar.simulation.profiles import ProfileSet, schedule_trials, thesis_like_videos
from tests.helpers.env import wisar, wisar_in_process

RUNS = range(1, 9)
COMPARED = ("false_positives", "miscounted_tones", "hits", "missed_reported", "marked_all_confidence",
            "tone_confidence")


@pytest.fixture(scope="module")
def inputs():
    videos = thesis_like_videos(duration_s=60.0)
    return videos, schedule_trials(ProfileSet(videos))


def _agent_path(params, inputs, seeds):
    videos, schedule = inputs
    return pd.concat([simulate_trials(params, runs=RUNS, seed=s, videos=videos, schedule=schedule) for s in seeds],
                     ignore_index=True)


def _fast_path(params, inputs, reps, seed=0):
    videos, schedule = inputs
    design = study_design(params, runs=RUNS, videos=videos, schedule=schedule)
    frames = []
    for rep in range(reps):
        d = draw_study(design, np.random.default_rng([seed, rep]))
        frames.append(design.trials.assign(**{k: d[k] for k in COMPARED}))
    return pd.concat(frames, ignore_index=True)


def _same_distribution_p(a, b):
    """Smallest p over responses x display of a chi-square test of equal distributions (two samples)."""
    worst = 1.0
    for resp in COMPARED:
        for display in ("combined", "side_by_side"):
            x = a.loc[a["display"] == display, resp].to_numpy()
            y = b.loc[b["display"] == display, resp].to_numpy()
            # bins: the values, the tail pooled so every expected count is >= 5
            values = np.sort(np.unique(np.concatenate([x, y])))
            cx = np.array([(x == v).sum() for v in values])
            cy = np.array([(y == v).sum() for v in values])
            keep = []
            acc = np.zeros(2)
            for i in range(len(values)):
                acc += (cx[i], cy[i])
                if acc.sum() >= 40 or i == len(values) - 1:
                    keep.append(acc.copy())
                    acc[:] = 0
            table = np.array(keep)
            if len(table) > 1 and table[-1].sum() < 40:
                table[-2] += table[-1]
                table = table[:-1]
            if len(table) < 2:
                continue
            from scipy import stats  # imported here, not at collection: scipy.stats takes about 1 s to import

            worst = min(worst, stats.chi2_contingency(table.T)[1])
    return worst


@pytest.mark.slow
def test_vectorised_draws_have_the_distribution_of_the_agents_model(inputs):
    params = load_params()
    agent = _agent_path(params, inputs, seeds=range(60))  # 60 studies x 8 runs x 8 trials
    fast = _fast_path(params, inputs, reps=60)
    # 24 tests at fixed seeds; with equal laws each p is uniform, so 1e-3 is a loose, fixed tolerance
    assert _same_distribution_p(agent, fast) > 1e-3
    for resp in COMPARED:
        ma, mf = agent[resp].mean(), fast[resp].mean()
        se = np.sqrt(agent[resp].var() / len(agent) + fast[resp].var() / len(fast))
        assert abs(ma - mf) < 4 * se, resp
    # the comparison has power: a 60 % change of one (very over-dispersed) rate is caught
    changed = dataclasses.replace(params, false_alarms=dataclasses.replace(
        params.false_alarms, per_min_combined=params.false_alarms.per_min_combined * 1.6))
    moved = _fast_path(changed, inputs, reps=60)
    a, b = agent.loc[agent["display"] == "combined", "false_positives"], moved.loc[
        moved["display"] == "combined", "false_positives"]
    assert b.mean() - a.mean() > 4 * np.sqrt(a.var() / len(a) + b.var() / len(b))
    assert _same_distribution_p(agent, moved) < 0.05


@pytest.mark.slow
def test_the_curve_is_the_same_for_a_seed_whatever_the_process_count_and_chunking():
    kw = dict(reps=12, seed=3, duration_s=20.0, show_progress=False, responses=("false_positives", "hits"))
    one = power_curve([8, 12], jobs=1, chunk_reps=5, **kw)
    two = power_curve([8, 12], jobs=2, chunk_reps=7, **kw)
    pd.testing.assert_frame_equal(one.per_rep, two.per_rep)
    pd.testing.assert_frame_equal(one.table, two.table)
    other = power_curve([8, 12], jobs=1, **{**kw, "seed": 4})
    assert not np.allclose(other.per_rep["p"], one.per_rep["p"], equal_nan=True)


@pytest.mark.slow
def test_a_dask_cluster_gives_the_same_curve_as_local_processes():
    distributed = pytest.importorskip("distributed", reason="dask.distributed is the optional extra "
                                                             "wisar-fusion[cluster]; not installed")
    kw = dict(reps=10, seed=5, duration_s=20.0, show_progress=False)
    local = power_curve([8, 12], jobs=1, chunk_reps=4, **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        remote = power_curve([8, 12], scheduler=client, chunk_reps=3, **kw)
    pd.testing.assert_frame_equal(local.per_rep, remote.per_rep)
    assert remote.settings["engine"] == "dask"


@pytest.mark.slow
def test_power_cli_runs_on_a_dask_scheduler_by_address(tmp_path):
    distributed = pytest.importorskip("distributed", reason="dask.distributed is the optional extra "
                                                             "wisar-fusion[cluster]; not installed")
    local = power_curve([8], reps=6, seed=2, duration_s=20.0, show_progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        proc = wisar("power", "--runs", "8", "--reps", "6", "--seed", "2", "--duration-s", "20",
                     "--scheduler", cluster.scheduler_address, "--out", str(tmp_path / "pw"), timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "dask" in proc.stdout
    remote = pd.read_csv(tmp_path / "pw" / "power_per_rep.csv")
    np.testing.assert_allclose(remote["p"], local.per_rep["p"], rtol=1e-12)


@pytest.mark.slow
def test_a_large_effect_is_found_and_a_null_effect_keeps_the_error_rate_near_alpha():
    big = power_curve([16], reps=30, effects={"false_positives": 4.0, "miscounted_tones": 4.0}, duration_s=60.0,
                      show_progress=False)
    t = big.table.set_index("response")
    assert (t["power"] > 0.6).all(), t["power"]
    assert t.loc["false_positives", "ratio"] == pytest.approx(4.0, rel=0.15)
    null = power_curve([8, 16], reps=150, effects={"false_positives": 1.0, "miscounted_tones": 1.0},
                       duration_s=60.0, show_progress=False, responses=("false_positives", "miscounted_tones",
                                                                        "hits"))
    # 900 tests at alpha 0.05: the count is Binomial(900, 0.05) if the test holds its level; 75 is p < 1e-4
    sig = int(null.table["significant"].sum())
    assert 15 <= sig <= 75, sig
    assert null.table["closed_form"].sum() == null.table["tested"].sum()  # the balanced design's closed form


@pytest.mark.slow
def test_smallest_n_is_the_first_size_whose_power_reaches_the_target():
    curve = power_curve([4, 8, 16], reps=20, effects={"false_positives": 2.5}, responses=("false_positives",),
                        target=0.5, show_progress=False)
    t = curve.table.sort_values("n_runs")
    reached = t.loc[t["power"] >= 0.5, "n_runs"]
    expected = int(reached.iloc[0]) if len(reached) else None
    got = curve.smallest.iloc[0]["n_runs"]
    assert (expected is None and np.isnan(got)) or got == expected


def test_effects_set_the_display_parameters():
    p = load_params()
    q = apply_effects(p, {"false_positives": 1.5, "miscounted_tones": 1.2})
    # what the model reads: the side-by-side level's parameters (the thesis' reference, combined, is kept)
    assert q.display_level("side_by_side").false_alarms_per_min == pytest.approx(1.5 * p.false_alarms.per_min_combined)
    assert q.display_level("combined") == p.display_level("combined")
    assert q.display_level("side_by_side").tone_error_factor == 1.2
    assert parse_effects(["false_positives=1.32"]) == {"false_positives": 1.32}
    for bad in (["false_positives"], ["hits=2"], ["false_positives=0"], ["false_positives=x"],
                ["miscounted_tones=2", "miscounted_tones=3"]):
        with pytest.raises(InputError, match="--effect"):
            parse_effects(bad)


def test_study_sizes_ranges_lists_and_refusals():
    assert parse_study_sizes("8-64:4") == list(range(8, 65, 4))
    assert parse_study_sizes("8-16") == [8, 12, 16]
    assert parse_study_sizes("32,8") == [8, 32]
    assert parse_study_sizes("6-10:2", allow_unbalanced=True) == [6, 8, 10]
    for bad in ("3-2", "8-16:0", "10", "a", "8,8", "2", "8:4"):
        with pytest.raises(InputError, match="--runs"):
            parse_study_sizes(bad)


@pytest.mark.slow
def test_outputs_are_csv_png_and_an_html_page_showing_the_plot(tmp_path):
    curve = power_curve([8, 12], reps=6, duration_s=20.0, show_progress=False)
    paths = write_outputs(curve, tmp_path / "out")
    table = pd.read_csv(paths["csv"])
    assert list(table["n_runs"].unique()) == [8, 12]
    assert {"power", "ci_low", "ci_high", "mean_combined", "mean_side_by_side"} <= set(table.columns)
    assert (table["ci_low"] <= table["power"]).all() and (table["power"] <= table["ci_high"]).all()
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page = paths["html"].read_text()
    assert 'src="power_curve.png"' in page and "Smallest study" in page
    assert not list((tmp_path / "out").glob("*.part*"))


@pytest.mark.slow
def test_power_cli_writes_the_curve_and_names_the_smallest_n(tmp_path):
    out = tmp_path / "pw"
    proc = wisar("power", "--runs", "8-12:4", "--reps", "8", "--duration-s", "20", "--jobs", "1",
                 "--effect", "false_positives=3", "--response", "false_positives", "--out", str(out), timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "fast path" in proc.stdout and "smallest N" in proc.stdout or "no N in" in proc.stdout
    assert (out / "power_curve.csv").is_file() and (out / "power_curve.png").is_file()
    assert (out / "power_curve.html").is_file()


@pytest.mark.parametrize("args, word, process", [
    (["--runs", "3-2"], "--runs", True),  # one real process: the entry point's exit status
    (["--runs", "8-16:0"], "step", False),  # the others in-process (tests/helpers/env.py wisar_in_process)
    (["--runs", "10"], "--allow-unbalanced", False),
    (["--runs", "8", "--effect", "hits=2"], "--effect", False),
    (["--runs", "8", "--response", "colour"], "--response", False),
    (["--runs", "8", "--target", "1.5"], "--target", False),
    (["--runs", "8", "--scheduler", "tcp://127.0.0.1:9"], "--scheduler", False),
])
@pytest.mark.slow
def test_power_cli_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, args, word, process):
    out = tmp_path / "pw"
    argv = ["power", *args, "--reps", "2", "--out", str(out)]
    proc = wisar(*argv, timeout=120) if process else wisar_in_process(*argv, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wisar power: error:") and word in lines[0], proc.stderr
    assert not out.exists()


@pytest.mark.slow
def test_power_cli_on_a_full_disk_exits_2_with_one_line_and_leaves_no_part_file(tmp_path):
    import os
    import shutil
    import subprocess

    disk = tmp_path / "disk"
    disk.mkdir()
    if not (os.geteuid() == 0 and shutil.which("mount")) or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=24k", "tmpfs", str(disk)], capture_output=True).returncode:
        pytest.skip("needs root to mount a small tmpfs (the curve's PNG does not fit in 24 KB)")
    try:
        out = disk / "pw"
        proc = wisar("power", "--runs", "4", "--reps", "2", "--jobs", "1", "--out", str(out), timeout=120)
        assert proc.returncode == 2, proc.stderr
        last = proc.stderr.strip().splitlines()[-1]
        assert "--out" in last and "space" in last.lower() and "Traceback" not in proc.stderr
        assert str(out) in last and ".tmp-" not in last  # the folder given, not the one it was built in
        assert list(disk.iterdir()) == []  # no folder, no part file: the curve is written whole or not at all
    finally:
        subprocess.run(["umount", str(disk)], check=False)


@pytest.mark.slow
def test_power_cli_refuses_an_out_folder_it_cannot_make(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    proc = wisar_in_process("power", "--runs", "4", "--reps", "2", "--jobs", "1", "--out", blocker / "pw", cwd=tmp_path)
    assert proc.returncode == 2 and "--out" in proc.stderr.strip().splitlines()[-1]
    assert "Traceback" not in proc.stderr
