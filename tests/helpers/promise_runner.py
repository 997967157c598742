"""Run many command lines of ``wisar`` in one process and report how each ended (the fuzz test's engine).

``python -m tests.helpers.promise_runner CASES.json RESULTS.json``: CASES.json is
``{"root": WORKSPACE, "pristine": COPY, "cases": [{"id": ..., "argv": [...]}, ...]}``.
For each case the runner calls :func:`wisar.cli.main` with the case's argv,
with file descriptors 1 and 2 sent to files (so FFmpeg's and OpenCV's own
output is caught too), and records the exit status, what reached stderr, a
traceback if the command raised, and every file the case added, removed or
changed under the workspace. A case that changed the workspace is undone from
the pristine copy before the next one runs, so one broken case cannot spoil
the others. Results are written after every case: if the process dies (a
segmentation fault), the results name the case it died in.

Running cases in-process is ~100x faster than a subprocess each (the imports
of OpenCV, pandas and matplotlib happen once); the crash classes that can kill
a process are run as real subprocesses by the test as well.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
import traceback
from pathlib import Path


def snapshot(root: Path) -> dict[str, tuple]:
    """Every file and folder under ``root``: (is folder, size, mtime_ns); symbolic links are not followed.

    By hand with ``os.scandir`` rather than ``os.walk`` and ``Path`` objects: the same entries (a folder
    that cannot be listed is left out, as ``os.walk`` does) in a quarter of the time, about 4 ms against 16
    for the fuzz test's workspace, which is snapshot after each of its ~700 cases.
    """
    out = {}
    stack = [(os.fspath(root), "")]
    while stack:
        path, rel = stack.pop()
        try:
            entries = os.scandir(path)
        except OSError:
            continue
        with entries:
            for e in entries:
                key = f"{rel}{os.sep}{e.name}" if rel else e.name
                st = e.stat(follow_symlinks=False)
                d = e.is_dir(follow_symlinks=False)
                out[os.fsdecode(key)] = (d, 0 if d else st.st_size, 0 if d else st.st_mtime_ns)
                if d:
                    stack.append((e.path, key))
    return out


def diff(before: dict, after: dict) -> dict[str, list[str]]:
    return {"new": sorted(set(after) - set(before)), "gone": sorted(set(before) - set(after)),
            "changed": sorted(k for k in before if k in after and before[k] != after[k])}


def _restore(root: Path, pristine: Path) -> None:
    shutil.rmtree(root)
    shutil.copytree(pristine, root, symlinks=True)


def _cache_the_parser() -> None:
    """Build ``wisar``'s parser once for all cases (15 ms each time otherwise; argparse parsers are reusable)."""
    import functools

    import wisar.cli

    wisar.cli.build_parser = functools.lru_cache(maxsize=1)(wisar.cli.build_parser)


class CaseTimeout(BaseException):
    """A case ran past its time (a window waiting for keys, a simulation that should have been refused)."""


def _alarm(signum, frame):
    raise CaseTimeout()


def run_case(argv: list[str], cwd: Path, *, timeout_s: float = 60.0) -> dict:
    """Run ``wisar argv`` in this process; exit status, stdout, stderr and a traceback if it raised.

    A case still running after ``timeout_s`` is stopped (SIGALRM) and reported with exit status -1.
    """
    import signal

    from wisar.cli import main

    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        tb = ""
        here = os.getcwd()
        previous = signal.signal(signal.SIGALRM, _alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout_s)
        try:
            os.chdir(cwd)
            rc = main(argv)
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except CaseTimeout:
            tb = f"(still running after {timeout_s:g} s: stopped)\n"
            rc = -1
        except BaseException:  # what a user would see as a traceback
            tb = traceback.format_exc()
            rc = 1
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
            os.chdir(here)
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
        out.seek(0)
        err.seek(0)
        return {"rc": rc, "stdout": out.read().decode("utf-8", "replace"),
                "stderr": err.read().decode("utf-8", "replace") + tb}


def main(cases_path: str, results_path: str) -> int:
    spec = json.loads(Path(cases_path).read_text())
    root, pristine = Path(spec["root"]), Path(spec["pristine"])
    _cache_the_parser()
    clean = snapshot(root)  # the workspace before every case: a case that changes it is undone
    results = []
    for case in spec["cases"]:
        results.append({"id": case["id"], "started": True})
        Path(results_path).write_text(json.dumps(results))
        t0 = time.monotonic()
        argv = [os.fsdecode(os.fsencode(a)) if isinstance(a, str) else a for a in case["argv"]]
        r = run_case(argv, root, timeout_s=float(spec.get("timeout_s", 60.0)))
        changes = diff(clean, snapshot(root))
        if any(changes.values()):
            _restore(root, pristine)
            clean = snapshot(root)
        results[-1] = {"id": case["id"], **r, "changes": changes, "seconds": time.monotonic() - t0}
        Path(results_path).write_text(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
