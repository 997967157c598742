"""Headless test setup (SDL's dummy video and audio drivers, no real devices) and the shared generated data.

Every generated data set the test modules share is a session-scoped fixture
here, made on first use through the one :class:`tests.helpers.cache.DataCache`
(under pytest's temporary folder). They are shared: copy a folder before
changing it. Tests that use the expensive ones are marked ``slow``
(:data:`SLOW_DATA`).
"""

import os

import pytest

from tests.helpers.cache import DataCache

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


#: Shared data that take many seconds to make: every test using one of them (directly or through another
#: fixture) is marked ``slow``, so the fast suite (``pytest -m "not slow"``) never makes them.
SLOW_DATA = ("short_synth_set", "reduced_demo", "rig_set", "unseen_rig_set")


#: The modules that take longest in the whole suite, longest first (their summed test durations under
#: ``-n auto --dist loadfile``). They run first so that the workers finish together: xdist hands out whole
#: modules, and a long module handed out last (xdist's own order is "most tests first", which put the
#: real-window and live modules of one to three tests at the end) keeps one worker busy while the other has
#: nothing left. The other modules follow in their usual order. Re-measure with ``--durations=0`` when a
#: module grows or shrinks a lot; a module missing here is only scheduled later, never left out.
LONGEST_FIRST = (
    "test_future_work_example.py", "test_live_stream.py", "test_sync.py", "test_calibration_e2e.py", "test_calibration_wide.py", "test_power.py",
    "test_bad_input.py", "test_simulate.py", "test_synth.py", "test_promise.py", "test_protocol_factors.py",
    "test_annotate.py", "test_xvfb_runner.py", "test_calibration_full_set.py", "test_input_timing.py",
    "test_annotate_x11.py", "test_factors_x11.py", "test_target_kinds.py", "test_runner.py", "test_live_x11.py", "test_calibration_uncertainty.py",
    "test_runner_resume.py", "test_frame_cache.py", "test_check.py",
)


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one worker more than the usable cores.

    About a third of the whole suite's worker time is spent waiting on a real clock, not computing: the
    sessions in a real X11 window play their videos in real time and wait for the keys typed into them, and
    the live tests wait on their streams (measured on 2 cores: 1055 worker-seconds of tests for 763 CPU-seconds).
    With one worker per core the core of a waiting worker stands idle; one worker more keeps both busy. The
    real-time tests hold with it, as they must on any loaded machine: the runner's loop sleeps between frames
    and the scheduler wakes a sleeper ahead of the CPU-bound workers. The fast suite (``-m "not slow"``) has
    none of those and keeps one worker per core (a worker more would only collect the suite once more).
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    fast_only = "not slow" in (config.getoption("markexpr", "") or "")  # the fast suite waits on no real clock
    return cores if fast_only else cores + 1


def pytest_configure(config):
    if hasattr(config.option, "loadscopereorder"):  # pytest-xdist: keep the order below, not "most tests first"
        config.option.loadscopereorder = False


def _module_rank(item) -> int:
    name = item.nodeid.split("::", 1)[0].rsplit("/", 1)[-1]
    return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if any(name in item.fixturenames for name in SLOW_DATA):
            item.add_marker(pytest.mark.slow)
    items.sort(key=_module_rank)  # stable: each module's tests keep their order and stay together


@pytest.fixture(scope="session", autouse=True)
def _remembered_ray_maps(data_cache):
    """Every in-process rig render of the run reuses the cameras' ray maps (tests/helpers/rigsets.py
    ``RayMapCache``: the same arrays, computed once per camera and supersampling in the whole run and
    shared by the workers through the data cache)."""
    import stimuli.synthetic.rig as rig
    from tests.helpers.rigsets import RayMapCache

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(rig, "_ray_map", RayMapCache(rig._ray_map, store=data_cache))
        yield rig._ray_map


@pytest.fixture(scope="session")
def data_cache(tmp_path_factory) -> DataCache:
    return DataCache(tmp_path_factory)


@pytest.fixture(scope="session")
def short_synth_set(data_cache):
    """Folder of the 10-video x 3 s synthetic set with the true calibration (tests/helpers/synth.py)."""
    from tests.helpers.synth import SHORT_DURATION_S, SHORT_SEED, make_short_set

    return data_cache.get("synth-set", make_short_set, seed=SHORT_SEED, duration_s=SHORT_DURATION_S)


@pytest.fixture(scope="session")
def reduced_demo(data_cache):
    """The reduced ``wisar demo`` run (tests/helpers/demo.py): a DemoRun with its folder and output."""
    from tests.helpers.demo import REDUCED_DURATION_S, REDUCED_JOBS, REDUCED_RIG_PAIRS, REDUCED_RUNS, run_reduced_demo

    return data_cache.get("demo", run_reduced_demo, runs=REDUCED_RUNS, duration_s=REDUCED_DURATION_S,
                          rig_pairs=REDUCED_RIG_PAIRS, jobs=REDUCED_JOBS)


@pytest.fixture(scope="session")
def rig_set(data_cache):
    """``rig_set(pairs=, seed=, rows=7, cols=9, spacing_m=0.1, distance_m=None)``: (folder, truth) of a
    rendered rig set (tests/helpers/rigsets.py ``render_set``)."""
    from tests.helpers.rigsets import render_set

    def get(*, pairs, seed, rows=7, cols=9, spacing_m=0.1, distance_m=None):
        params = dict(pairs=pairs, seed=seed, rows=rows, cols=cols, spacing_m=spacing_m, distance_m=distance_m)
        return data_cache.get(f"rig_{rows}x{cols}_s{seed}", lambda out: render_set(out, **params), **params)

    return get


@pytest.fixture(scope="session")
def unseen_rig_set(data_cache):
    """``unseen_rig_set(mount=, pairs=, seed=, ..., **render)``: (folder, truth) of a rig set rendered unlike
    the defaults (tests/helpers/rigsets.py ``render_unseen_set``)."""
    from tests.helpers.rigsets import render_unseen_set

    def get(*, mount, pairs, seed, rows=7, cols=9, spacing_m=0.1, distance_m=(1.0, 2.2), corner_frac=0.4,
            **render):
        params = dict(mount=mount, pairs=pairs, seed=seed, rows=rows, cols=cols, spacing_m=spacing_m,
                      distance_m=distance_m, corner_frac=corner_frac, render=tuple(sorted(render.items())))
        return data_cache.get(f"rig_{mount}_{rows}x{cols}_s{seed}", lambda out: render_unseen_set(out, **params),
                              **params)

    return get
