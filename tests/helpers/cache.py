"""The one store of generated test data: each item is made once per test run, shared by every worker.

Items are keyed by what they are made from (a name and the generator's
parameters). The first request anywhere in the run makes the item in a
folder under pytest's temporary root for the run, holding an exclusive file
lock (``fcntl.flock``) on the item while it is made, and stores the result
(e.g. the path of what it wrote there) beside it as a pickle; a later
request, in this process or in another pytest-xdist worker, waits for the
lock and loads the stored result. With xdist every worker has its own test
session and so its own session-scoped fixtures, but they share the run's
temporary root, so a rendered rig set or the reduced demo is still made once
per run. pytest removes the folders with its other temporary folders.

Session-scoped fixtures in ``tests/conftest.py`` are the only users: a test
asks for the fixture, never for the cache.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import pickle
import shutil
from pathlib import Path
from typing import Any, Callable, Hashable


def shared_root(tmp_path_factory) -> Path:
    """The temporary folder every process of this test run sees: the run's root under xdist, else the base.

    Under pytest-xdist a worker's base temporary folder is ``<run root>/popen-gwN``; its parent is the
    run's and the same for all the workers (``PYTEST_XDIST_WORKER`` says the process is a worker).
    """
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


class DataCache:
    """Generated data of one test run, made on first use by whichever process asks first.

    Parameters
    ----------
    tmp_path_factory : pytest.TempPathFactory
        Where the folders are made (:func:`shared_root`).
    """

    def __init__(self, tmp_path_factory) -> None:
        self.root = shared_root(tmp_path_factory) / "data-cache"
        self.root.mkdir(parents=True, exist_ok=True)
        self._items: dict[tuple, Any] = {}
        self.made: list[str] = []  # the items this process made (the others it loaded): for the cache's test

    def get(self, name: str, make: Callable[[Path], Any], **params: Hashable) -> Any:
        """The item ``name`` made with ``params``: ``make(folder)`` on the first request of the run, then the same.

        ``make`` receives a new empty folder (named after ``name``) and returns the item, which must
        pickle (paths, dicts, frozen dataclasses); ``params`` are only the key, ``make`` must already
        use them. Results are shared between tests and processes: tests copy a folder before changing it.
        """
        key = (name, tuple(sorted(params.items())))
        if key not in self._items:
            digest = hashlib.sha256(repr(key).encode("utf-8")).hexdigest()[:16]
            stem = self.root / f"{name}-{digest}"
            result = stem.with_suffix(".pickle")
            with open(stem.with_suffix(".lock"), "a+b") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)  # released on close, or when a crashed process exits
                if not result.exists():
                    folder = stem / name
                    if stem.exists():  # a maker that failed before: start again from an empty folder
                        shutil.rmtree(stem)
                    folder.mkdir(parents=True)
                    item = make(folder)
                    tmp = result.with_suffix(f".{os.getpid()}.tmp")
                    tmp.write_bytes(pickle.dumps(item))
                    os.replace(tmp, result)
                    self.made.append(name)
            self._items[key] = pickle.loads(result.read_bytes())
        return self._items[key]
