"""The environment of subprocesses the tests start, and the command line as a subprocess."""

from __future__ import annotations

import os
import signal
import subprocess
import sys


def headless_env() -> dict:
    """This process' environment with SDL's dummy video and audio drivers and matplotlib's Agg backend."""
    env = dict(os.environ)
    env.update(SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy", PYGAME_HIDE_SUPPORT_PROMPT="1", MPLBACKEND="Agg")
    return env


def ctrl_c_as_in_a_terminal() -> None:
    """``preexec_fn`` for a child that a test stops with Ctrl-C (SIGINT to its process group): SIGINT at
    its default, as in a terminal. A shell's background job (``cmd &``, ``nohup ... &``) starts with
    SIGINT ignored, its children inherit that, and Python then installs no KeyboardInterrupt handler:
    the test would see the command run to its end."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wisar(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """``python -m wisar.cli ARGS`` headless, output captured as text."""
    return subprocess.run([sys.executable, "-m", "wisar.cli", *args], capture_output=True, text=True,
                          env=headless_env(), timeout=timeout)


def wisar_in_process(*args, cwd=None, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    """``wisar ARGS`` run by ``wisar.cli.main`` in this process, its fds 1 and 2 caught, as a CompletedProcess.

    About 0.5-2 CPU-s cheaper than :func:`wisar` (no interpreter start, no imports). For what a real process
    is the point of (the entry point's exit status, signals, crashes, full disks) use :func:`wisar`.
    """
    from contextlib import redirect_stderr, redirect_stdout
    from pathlib import Path

    from tests.helpers.promise_runner import run_case

    argv = list(map(str, args))
    # pytest's capture replaces sys.stdout/sys.stderr: point them back at fds 1 and 2, which run_case catches
    with open(1, "w", closefd=False) as out, open(2, "w", closefd=False) as err, redirect_stdout(out), \
            redirect_stderr(err):
        r = run_case(argv, Path.cwd() if cwd is None else Path(cwd), timeout_s=timeout_s)
    return subprocess.CompletedProcess(["wisar", *argv], r["rc"], r["stdout"], r["stderr"])


def worker_state(modules: list[str]) -> dict:
    """In a worker process: which of ``modules`` it has imported, whether it ignores Ctrl-C, its parent's pid."""
    return {"imported": [m for m in modules if m in sys.modules],
            "sigint_ignored": signal.getsignal(signal.SIGINT) == signal.SIG_IGN, "ppid": os.getppid()}
