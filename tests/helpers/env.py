"""The environment of subprocesses the tests start, and the command line as a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys


def headless_env() -> dict:
    """This process' environment with SDL's dummy video and audio drivers and matplotlib's Agg backend."""
    env = dict(os.environ)
    env.update(SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy", PYGAME_HIDE_SUPPORT_PROMPT="1", MPLBACKEND="Agg")
    return env


def wisar(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """``python -m wisar.cli ARGS`` headless, output captured as text."""
    return subprocess.run([sys.executable, "-m", "wisar.cli", *args], capture_output=True, text=True,
                          env=headless_env(), timeout=timeout)
