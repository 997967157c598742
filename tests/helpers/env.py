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
