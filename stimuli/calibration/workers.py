"""The calibration's per-pair work on several cores, with the serial path's results bit for bit.

Finding a pair's grids (``pipeline._detect_pair``), refining its crossings on the rig plane
(``iterative.refine_in_rig_plane``) and each leave-one-out fit of the jackknife depend on that pair
(or that fit) alone, so :class:`PairWorkers` runs them in parallel: task ``k`` belongs to slot
``k % n``, slot 0 being the calling process and slots 1 .. n-1 helper processes (each a
``ProcessPoolExecutor`` of one process, so a task always goes to the process that owns it). A pair's
wire-weight images, made while its grids are found, stay in the process that owns the pair
(:data:`STORE` in a helper) for every refinement round, so only a few hundred numbers per pair and
round cross a pipe. The caller consumes the results in task order, so everything that follows (the
moves, the pairs rejected, the order of the points) happens as in the serial loop. Every process
runs OpenCV with one thread while the helpers work: the cores are the helpers', and OpenCV's own
pool on top of them would only oversubscribe them.

The helpers are started by the ``forkserver`` method where there is one (Linux; a fork of a small
server process that has imported the calibration once, never of the caller with its threads), else
``spawn``.
"""

from __future__ import annotations

from multiprocessing import forkserver
import os
import signal
import threading
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, Iterator, Sequence

from wisar_common.processes import ignoring_sigint, worker_context

#: In a helper process: what the pairs it owns keep between tasks (pair name -> {camera -> wire weights}).
STORE: dict[str, dict] = {}


def default_workers() -> int:
    """The processes a calibration uses by default: one per CPU this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _init_helper() -> None:
    import cv2

    cv2.setNumThreads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # only the calling process answers Ctrl-C (see _start)


def _context():
    # the server imports the calibration once; each helper is then a cheap fork of it
    return worker_context(["stimuli.calibration.pipeline"])


def start_early(n: int | None) -> None:
    """Start the fork server now, for a calibration of ``n`` processes (None: ``default_workers()``).

    Its imports (some 0.4 s of CPU, the calibration's own) then run on the second core while this
    process makes its own, instead of after them, when the first :meth:`PairWorkers.map` needs a
    helper: until the server is ready the helper's pairs wait (the pairs are the processes' by
    number, so this process cannot take them over). Nothing happens with one process or without
    the ``forkserver`` method. Call it before importing the calibration (this module imports no
    OpenCV or NumPy); the fork server stops with this process.
    """
    if (default_workers() if n is None else n) < 2:
        return
    ctx = _context()
    if ctx.get_start_method() == "forkserver":
        ignoring_sigint(forkserver.ensure_running)


class PairWorkers:
    """``n`` processes for the per-pair tasks of one calibration: this one and ``n - 1`` helpers.

    The helpers start with the first :meth:`map` that has work for them and stop at :meth:`close`
    (or the end of a ``with`` block). ``n = 1`` runs everything here, the serial path.

    Parameters
    ----------
    n : int
        Processes, at least 1.
    """

    def __init__(self, n: int):
        if n < 1:
            raise ValueError(f"PairWorkers needs at least 1 process, got {n}")
        self.n = int(n)
        self._helpers: list[ProcessPoolExecutor] = []
        self._threads: int | None = None
        self._submitter: threading.Thread | None = None  # starts the helpers (the first map with work for them)

    def is_local(self, k: int) -> bool:
        """Whether task (pair) ``k`` runs in this process."""
        return k % self.n == 0

    def _start(self, count: int) -> bool:
        """Make ready for ``count`` tasks' helpers; True when the helpers still have to be started
        (by :meth:`_spawn`, which may run in another thread: the fork server is running by then)."""
        want = min(self.n, count) - 1
        if len(self._helpers) >= want:
            return False
        import cv2  # here, not at the top: start_early runs before this process has imported OpenCV

        if self._threads is None:
            self._threads = cv2.getNumThreads()
            cv2.setNumThreads(1)
        ctx = _context()
        # Ctrl-C reaches every process of the terminal's group: the fork server and the helpers start
        # with it ignored (a process keeps an ignored SIGINT through exec and Python's start-up, and
        # the fork server gives its own to every helper it forks), so only this process stops, and
        # stops them (close)
        if ctx.get_start_method() == "forkserver":
            # only the fork and exec of the server here (nothing when start_early ran it); its imports
            # (some 0.6 s) run on their own while this process starts on its own tasks (the helpers
            # wait for them in _spawn)
            ignoring_sigint(forkserver.ensure_running)
            return True
        ignoring_sigint(lambda: self._spawn(want))  # spawn: every helper a new interpreter, Ctrl-C ignored
        return False

    def _spawn(self, want: int) -> None:
        ctx = _context()
        while len(self._helpers) < want:
            pool = ProcessPoolExecutor(1, mp_context=ctx, initializer=_init_helper)
            pool.submit(int).result()  # started before the next one (and before close can stop it)
            self._helpers.append(pool)

    def map(self, fn: Callable[..., Any], tasks: Sequence[tuple[int, tuple]]) -> Iterator[Any]:
        """``fn(*args)`` for every ``(k, args)`` of ``tasks``, in slot ``k % n``; the results in task order.

        ``fn`` must be a module-level function (the helpers get it by name) and ``args`` picklable.
        This process runs its own tasks while the helpers run theirs (and, the first time, while they
        start); a task's exception is raised when its result's turn comes. Consume the iterator fully
        (or close the workers) before the next map.
        """
        tasks = list(tasks)
        remote = [i for i, (k, _) in enumerate(tasks) if not self.is_local(k)]
        futures: dict[int, Any] = {}
        failed: list[BaseException] = []

        def submit() -> None:
            try:
                self._spawn(min(self.n, max(k for k, _ in tasks) + 1) - 1)
                for i in remote:
                    futures[i] = self._helpers[tasks[i][0] % self.n - 1].submit(fn, *tasks[i][1])
            except BaseException as exc:  # raised in this process at the first helper task's turn
                failed.append(exc)

        if remote and self._start(max(k for k, _ in tasks) + 1):
            # the helpers start (and get their tasks) in a thread while this process runs its own tasks
            self._submitter = threading.Thread(target=submit, name="wisar-calibration-helpers", daemon=True)
            self._submitter.start()
        else:
            submit()
        local = [i for i, (k, _) in enumerate(tasks) if self.is_local(k)]
        done: dict[int, tuple[bool, Any]] = {}
        nxt = 0  # the next local task not run yet

        def run_local(i: int) -> None:
            try:
                done[i] = (True, fn(*tasks[i][1]))
            except Exception as exc:  # raised at its turn, as the serial loop would
                done[i] = (False, exc)

        def waiting(i: int) -> bool:
            starting = self._submitter is not None and self._submitter.is_alive()
            return starting or not futures[i].done()

        for i in range(len(tasks)):
            if not self.is_local(tasks[i][0]):
                # this process's own later tasks while the helper still starts or works on this one
                while nxt < len(local) and not failed and waiting(i):
                    run_local(local[nxt])
                    nxt += 1
                self._join_submitter()
                if failed:
                    raise failed[0]
                yield futures.pop(i).result()
                continue
            while i not in done:
                run_local(local[nxt])
                nxt += 1
            ok, value = done.pop(i)
            if not ok:
                raise value
            yield value

    def _join_submitter(self) -> None:
        if self._submitter is not None:
            self._submitter.join()
            self._submitter = None

    def close(self) -> None:
        """Stop the helpers (what they keep goes with them) and give OpenCV back its threads."""
        self._join_submitter()
        for h in self._helpers:
            h.shutdown(wait=True, cancel_futures=True)
        self._helpers = []
        if self._threads is not None:
            import cv2

            cv2.setNumThreads(self._threads)
            self._threads = None

    def __enter__(self) -> "PairWorkers":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
