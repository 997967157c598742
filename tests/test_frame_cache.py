"""Simulated sessions without the per-participant pixel work: undrawn videos and the shared frame cache.

What is skipped (``run_session(draw_videos=False)``, the ``wisar simulate`` / ``wisar demo`` default):
on the virtual clock with SDL's dummy driver and no screenshots, a video's frames are not decoded,
composed or blitted and the display's ``flip`` does nothing while it plays; the presentation loop,
its waits and every row it writes are the same. The frame cache (``study.frame_cache``) composes a
video once for every drawn virtual-clock session. Oracle: the session files of the old path (every
trial decoded and composed by ``FrameSource``) and, for the analysis, its LS means.
"""

from __future__ import annotations

import multiprocessing as mp
import shutil

import numpy as np
import pandas as pd
import pytest

from stimuli.fusion import Flicker, FramePipeline
from stimuli.stimulus_set import load_set
from study.composer import frame_composer
from study.frame_cache import FrameCache
from study.presentation import FrameSource
from study.session import SessionConfig, run_session
from wisar.simulation.agent import ModelAgent
from wisar.simulation.driver import SIMULATION_WINDOW, simulate_sessions
from wisar_common.formats.calibration import load_calibration
from tests.helpers.demo import assert_same_session

pytestmark = pytest.mark.slow



def _session(stim, sessions, run, **kw):
    cfg = SessionConfig(run=run, set_path=stim, sessions_dir=sessions, audio="none", clock="virtual",
                        agent="model", check_set=False, window_size=SIMULATION_WINDOW)
    return run_session(cfg, agent=ModelAgent(run=run, seed=0), **kw)


def test_session_files_are_the_same_with_videos_drawn_or_undrawn(short_synth_set, tmp_path):
    # (the frame cache's sessions are compared with undrawn ones in the next test)
    drawn = _session(short_synth_set, tmp_path / "drawn", 3, draw_videos=True)  # every trial decoded + composed
    undrawn = _session(short_synth_set, tmp_path / "undrawn", 3, draw_videos=False)
    assert_same_session(drawn, undrawn)
    ev, resp = pd.read_csv(undrawn / "events.csv"), pd.read_csv(undrawn / "responses.csv")
    # the loop ran frame by frame: one flip row per frame shown, none dropped
    assert (ev["event"] == "flip").sum() == resp["frames_shown"].sum() > 500 and resp["frames_dropped"].eq(0).all()
    assert (ev["event"] == "key").any()


def test_the_study_and_its_ls_means_are_those_of_drawn_sessions(reduced_demo, tmp_path):
    # the reduced demo's sessions are undrawn (the default); the same runs drawn, with the frame cache
    from analysis.report import analyze_study

    assert reduced_demo.returncode == 0, reduced_demo.stderr[-3000:]
    set_path, undrawn = reduced_demo.out / "set", reduced_demo.out / "sessions"
    runs = sorted(int(p.name.split("-")[1]) for p in undrawn.glob("run-*"))
    results = simulate_sessions(runs, set_path, tmp_path / "drawn", seed=0, jobs=2, show_progress=False,
                                check=False, draw_videos=True, share_frames=True)
    assert [r[2] for r in results] == ["completed"] * len(runs)
    for r in runs:  # drawn from the frame cache (composed once, by the worker that showed a video first)
        assert_same_session(undrawn / f"run-{r:04d}", tmp_path / "drawn" / f"run-{r:04d}")
    analyze_study(tmp_path / "drawn", set_path, tmp_path / "report", show_progress=False)
    for name in ("lsmeans.csv", "anova.csv", "trials.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(reduced_demo.out / "report" / name),
                                      pd.read_csv(tmp_path / "report" / name))


def _composer(stim, mode):
    sset = load_set(stim)
    f = sset.fusion_settings()
    pipe = FramePipeline(load_calibration(sset.calibration), threshold=f.threshold, alpha=f.alpha,
                         hue_deg=f.hue_deg, ir_input=sset.ir_input_settings())
    return sset.video("v1"), frame_composer(mode, pipe, Flicker(f.flicker_on_s, f.flicker_off_s), fps=30.0,
                                            size=(640, 432), fit_only=True)


def _ask(stim, folder, queue):
    video, compose = _composer(stim, "combined")
    calls = []

    def counting(i, vis, ir):
        calls.append(i)
        return compose(i, vis, ir)

    cache = FrameCache(folder)
    key = cache.key(visible=video.visible, ir=video.ir, n_frames=video.frames, display="combined")
    frames = cache.frames(key, visible=video.visible, ir=video.ir, n_frames=video.frames, compose=counting)
    queue.put((len(calls), cache.composed, float(np.asarray(frames.get(video.frames - 1), float).sum())))


def test_two_processes_share_one_composed_video_equal_to_what_a_trial_composes(short_synth_set, tmp_path):
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_ask, args=(short_synth_set, tmp_path / "frames", queue)) for _ in range(2)]
    for p in procs:
        p.start()
    got = sorted(queue.get(timeout=120) for _ in procs)
    for p in procs:
        p.join(timeout=30)
    video, compose = _composer(short_synth_set, "combined")
    assert [g[:2] for g in got] == [(0, 0), (video.frames, 1)]  # one process composed, the other mapped it
    cache = FrameCache(tmp_path / "frames")
    key = cache.key(visible=video.visible, ir=video.ir, n_frames=video.frames, display="combined")
    cached = cache.frames(key, visible=video.visible, ir=video.ir, n_frames=video.frames, compose=None)
    source = FrameSource(video.visible, video.ir, compose=compose, n_frames=video.frames, reserve_cpu=False)
    try:
        for i in range(video.frames):
            assert np.array_equal(cached.get(i), source.get(i)), i
    finally:
        source.close()
    assert cached.get(video.frames) is None and got[0][2] == got[1][2]
    # another display method or window is another video in the cache
    assert key != cache.key(visible=video.visible, ir=video.ir, n_frames=video.frames, display="side_by_side")
    shutil.rmtree(tmp_path / "frames")
