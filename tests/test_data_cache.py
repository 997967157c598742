"""The shared store of generated test data (tests/helpers/cache.py) under pytest-xdist: one maker per run.

Two processes stand in for two xdist workers: each has its own :class:`DataCache` (its own test
session) on the same run root, and both ask for the same item at once.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from pathlib import Path

from tests.helpers.cache import DataCache, shared_root


class _Factory:
    """A stand-in for pytest's TempPathFactory of one xdist worker."""

    def __init__(self, base: Path) -> None:
        self.base = base

    def getbasetemp(self) -> Path:
        return self.base


def _make(folder: Path) -> dict:
    time.sleep(0.3)  # long enough that the other process asks while this one is making it
    (folder / "made-by").write_text(str(os.getpid()))
    return {"folder": folder, "pid": os.getpid()}


def _worker(run_root: str, worker: str, queue) -> None:
    os.environ["PYTEST_XDIST_WORKER"] = worker
    cache = DataCache(_Factory(Path(run_root) / f"popen-{worker}"))
    item = cache.get("item", _make, size=3)
    queue.put((worker, item["pid"], str(item["folder"]), list(cache.made)))


def _in_processes(target, args: list[tuple], timeout_s: float = 60) -> list:
    """Run ``target(*a, queue)`` for each ``a`` of ``args`` in forked processes at once; what each put in the queue."""
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    procs = [ctx.Process(target=target, args=(*a, queue)) for a in args]
    for p in procs:
        p.start()
    got = [queue.get(timeout=timeout_s) for _ in procs]
    for p in procs:
        p.join(timeout=30)
        assert p.exitcode == 0
    return got


def test_two_workers_asking_at_once_make_an_item_once_and_both_get_it(tmp_path):
    got = _in_processes(_worker, [(str(tmp_path), w) for w in ("gw0", "gw1")], timeout_s=30)
    makers = [w for w, _, _, made in got if made == ["item"]]
    assert len(makers) == 1  # one worker made it, the other waited and loaded it
    assert len({pid for _, pid, _, _ in got}) == 1 and len({folder for _, _, folder, _ in got}) == 1
    folder = Path(got[0][2])
    assert (folder / "made-by").read_text() == str(got[0][1])
    assert folder.is_relative_to(tmp_path / "data-cache")  # the run's root, not a worker's own folder


def _ray_map_worker(run_root: str, worker: str, queue) -> None:
    import numpy as np

    import stimuli.synthetic.rig as rig
    from stimuli.synthetic.mount import Camera
    from tests.helpers.rigsets import RayMapCache

    compute = getattr(rig._ray_map, "compute", rig._ray_map)  # the renderer's own, under the session's cache
    os.environ["PYTEST_XDIST_WORKER"] = worker
    cache = RayMapCache(compute, store=DataCache(_Factory(Path(run_root) / f"popen-{worker}")))
    K = np.array([[60.0, 0, 31.5], [0, 60, 23.5], [0, 0, 1]])
    rays = cache(Camera(image_size=(64, 48), K=K, dist=np.array([-0.3, 0.05, 0, 0, 0])), 3)
    queue.put((cache.computed, rays.tobytes(), rays.shape, rays.flags.writeable))


def test_two_workers_share_a_ray_map_one_computes_it_and_the_other_reads_the_same_array(tmp_path):
    import numpy as np

    import stimuli.synthetic.rig as rig
    from stimuli.synthetic.mount import Camera

    got = _in_processes(_ray_map_worker, [(str(tmp_path), w) for w in ("gw0", "gw1")])
    assert sorted(c for c, *_ in got) == [0, 1]  # one computed it, the other read what it wrote
    compute = getattr(rig._ray_map, "compute", rig._ray_map)
    K = np.array([[60.0, 0, 31.5], [0, 60, 23.5], [0, 0, 1]])
    oracle = compute(Camera(image_size=(64, 48), K=K, dist=np.array([-0.3, 0.05, 0, 0, 0])), 3)
    for _, data, shape, writeable in got:
        assert shape == oracle.shape and data == oracle.tobytes() and not writeable
    assert len(list((tmp_path / "data-cache").rglob("*.npy"))) == 1  # one map for both, in the run's cache


def test_other_parameters_are_another_item_and_a_repeat_request_is_not_made_again(tmp_path, monkeypatch):
    monkeypatch.delenv("PYTEST_XDIST_WORKER", raising=False)
    assert shared_root(_Factory(tmp_path)) == tmp_path  # no xdist: the session's own base folder
    cache = DataCache(_Factory(tmp_path))
    a = cache.get("item", lambda f: f, size=3)
    b = cache.get("item", lambda f: f, size=4)
    again = DataCache(_Factory(tmp_path)).get("item", lambda f: 1 / 0, size=3)  # loaded: the maker never runs
    assert a != b and again == a and cache.made == ["item", "item"]


def test_the_modules_run_first_exist_and_each_module_stays_in_one_piece(request):
    """conftest.LONGEST_FIRST names test modules that exist (a renamed module would silently lose its place),
    and the reordered collection keeps every module's tests together (xdist's --dist loadfile needs that)."""
    from tests import conftest

    here = Path(__file__).parent
    assert [m for m in conftest.LONGEST_FIRST if not (here / m).is_file()] == []
    assert len(set(conftest.LONGEST_FIRST)) == len(conftest.LONGEST_FIRST)
    modules = [item.nodeid.split("::", 1)[0] for item in request.session.items]
    runs = [m for k, m in enumerate(modules) if k == 0 or m != modules[k - 1]]
    assert len(runs) == len(set(runs)), "a module's tests are split"
    ranked = [m.rsplit("/", 1)[-1] for m in runs if m.rsplit("/", 1)[-1] in conftest.LONGEST_FIRST]
    assert ranked == [m for m in conftest.LONGEST_FIRST if any(r.endswith("/" + m) for r in runs)]
