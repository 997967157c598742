"""Shared by tests/test_demo.py and tests/test_simulate.py (no tests here): the reduced demo, run once.

``wisar demo --runs 4 --duration-s 3 --rig-pairs 6`` as a subprocess (the
real command line, headless), in a temporary folder removed at exit. Its
simulated sessions are what the simulate tests inspect, so the whole chain
(rig -> calibrate -> synth -> check -> simulate -> analyze) runs once per
test process.
"""

from __future__ import annotations

import atexit
import functools
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

REDUCED_RUNS = 4
REDUCED_DURATION_S = 3.0
REDUCED_RIG_PAIRS = 6


@dataclass(frozen=True)
class DemoRun:
    out: Path
    returncode: int
    stdout: str
    stderr: str


def headless_env() -> dict:
    env = dict(os.environ)
    env.update(SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy", PYGAME_HIDE_SUPPORT_PROMPT="1", MPLBACKEND="Agg")
    return env


def wisar(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wisar.cli", *args], capture_output=True, text=True,
                          env=headless_env(), timeout=timeout)


@functools.lru_cache(maxsize=None)
def reduced_demo() -> DemoRun:
    base = Path(tempfile.mkdtemp(prefix="wisar-test-demo-"))
    atexit.register(shutil.rmtree, base, True)
    out = base / "demo"
    proc = wisar("demo", "--out", str(out), "--runs", str(REDUCED_RUNS), "--duration-s", str(REDUCED_DURATION_S),
                 "--rig-pairs", str(REDUCED_RIG_PAIRS))
    return DemoRun(out=out, returncode=proc.returncode, stdout=proc.stdout, stderr=proc.stderr)
