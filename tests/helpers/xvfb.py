"""A private X server for the real-window tests (the runner, the annotate window).

Xvfb picks a free display number itself (``-displayfd``), so tests running at
the same time, or another X server on the machine, never collide.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import time
from typing import Iterator

import pytest


@contextlib.contextmanager
def xvfb_display(size: str = "1920x1080", *, start_timeout_s: float = 20.0) -> Iterator[str]:
    """Start ``Xvfb`` with one ``size``x24 screen and yield its display name (``":N"``); stop it after.

    Skips the test when the server does not report a display within ``start_timeout_s``.
    """
    r, w = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(w), "-screen", "0", f"{size}x24", "-nolisten", "tcp"],
                            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    number = b""
    deadline = time.monotonic() + start_timeout_s
    try:
        while not number.endswith(b"\n") and time.monotonic() < deadline:
            chunk = os.read(r, 16)
            if not chunk:
                break
            number += chunk
    finally:
        os.close(r)
    if not number.strip():
        proc.kill()
        proc.wait(timeout=10)
        pytest.skip("Xvfb did not start")
    try:
        yield f":{number.decode().strip()}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)
