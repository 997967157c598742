"""Worker processes of the stages that use several cores: forks of a fork server where there is one.

A worker must be a clean process: no window, SDL or audio state, no threads of the process that asks
for it (OpenCV's, a progress bar's), so no plain ``fork`` of the caller. ``spawn`` gives that, but each
spawned worker is a new interpreter that imports the stage's modules again (numpy, OpenCV, pandas and
the stage's own: 0.5-2 s of CPU a worker, as much as a short job's work). The ``forkserver`` method
gives it too, for the price of one import: its server is a new interpreter that imports the modules
named here once, and each worker is a fork of that small single-threaded process.

One fork server serves a whole process: its modules are those of the first stage that starts it (the
others' workers import what they lack, as spawned ones would). A worker inherits the server's
environment variables, not the caller's current ones; the stages give their workers what they need as
arguments (and set what they need in the worker's initializer). Where there is no ``forkserver``
(Windows): ``spawn``.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.context
import signal
import threading
from typing import Any, Callable


def worker_context(preload: list[str]) -> multiprocessing.context.BaseContext:
    """The start method of a stage's worker processes, with ``preload`` imported once by the fork server.

    Parameters
    ----------
    preload : list of str
        Modules the workers run (``"stimuli.calibration.pipeline"``); the fork server imports them when it
        starts (only the first call's list counts while no server runs yet in this process).

    Returns
    -------
    multiprocessing context
        ``forkserver`` where available, else ``spawn``.
    """
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(preload))
    return ctx


def ignoring_sigint(start: Callable[[], Any]) -> Any:
    """``start()`` with Ctrl-C ignored (in the main thread), so the processes it starts inherit the ignored SIGINT.

    Ctrl-C reaches every process of the terminal's group; a process started while SIGINT is ignored keeps
    it ignored (Python leaves an ignored SIGINT alone at start-up, and a fork server's workers get the
    server's), so only the calling process answers it and stops its workers. Outside the main thread
    (where signals cannot be set) ``start()`` runs as it is.
    """
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        return start()
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def start_worker_server(preload: list[str]) -> None:
    """Start this process's fork server now, importing ``preload``, with Ctrl-C ignored in it and its workers.

    For a command that runs several stages' workers (``wisar demo``: the calibration's helpers, the
    renderer's and the runner's workers): the server imports every stage's modules once, while this
    process goes on (on another core), so no worker imports them again. Nothing happens without
    ``forkserver``, or when a fork server already runs.
    """
    from multiprocessing import forkserver

    if worker_context(preload).get_start_method() == "forkserver":
        ignoring_sigint(forkserver.ensure_running)
