"""Every command keeps the promise on bad input: the registry of tests/helpers/promise.py, run.

For each case (hand-written per command, and generated: every number option
of every registered command with each value no number option takes):

- exit status 2,
- no traceback, and one error line, the last line of stderr, that holds the
  case's expected text (the option or field it is about),
- nothing from FFmpeg on stderr,
- the workspace unchanged: no file added (no output, no temporary file, no
  empty folder), none removed, none changed.

The cases run in two processes at once through tests/helpers/promise_runner.py,
which calls the command line's ``main`` in-process for each (a subprocess per
case would take minutes); the cases marked ``subprocess`` (names that are not
UTF-8: OpenCV crashes the process on them) run as real subprocesses as well.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from tests.helpers.env import ctrl_c_as_in_a_terminal, headless_env
from tests.helpers.promise import REGISTRY, all_cases, leaf_commands, make_workspace, number_cases, subparser
from tests.helpers.promise_runner import diff, snapshot


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    base = tmp_path_factory.mktemp("promise")
    w = make_workspace(base / "ws")
    shutil.copytree(w.root, base / "pristine", symlinks=True)
    return w


@pytest.fixture(scope="module")
def parser():
    from wisar.cli import build_parser

    return build_parser()


def _cases(workspace, parser):
    cases = all_cases(workspace) + number_cases(workspace, parser)
    ids = [c.id for _, c in cases]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    assert not dup, f"case ids used twice: {dup}"
    return cases


def _run_batches(workspace, batches: list[list]) -> dict[str, dict]:
    """Run each batch of cases in its own runner process (in parallel), each on its own copy of the workspace."""
    base = workspace.root.parent
    env = headless_env()

    def run(k: int, batch: list) -> list[dict]:
        root = base / f"ws-{k}"
        if root.exists():
            shutil.rmtree(root)
        shutil.copytree(base / "pristine", root, symlinks=True)
        old, new = str(workspace.root), str(root)
        spec = {"root": new, "pristine": str(base / "pristine"),
                "cases": [{"id": c.id, "argv": [str(a).replace(old, new, 1) for a in c.argv]} for _, c in batch]}
        cases_file, results_file = base / f"cases-{k}.json", base / f"results-{k}.json"
        cases_file.write_text(json.dumps(spec))
        proc = subprocess.run([sys.executable, "-m", "tests.helpers.promise_runner", str(cases_file), str(results_file)],
                              env=env, capture_output=True, text=True, timeout=600)
        results = json.loads(results_file.read_text()) if results_file.exists() else []
        if proc.returncode != 0 or len(results) != len(batch):
            last = results[-1]["id"] if results else "(none)"
            pytest.fail(f"the runner died (exit {proc.returncode}) in case {last}: {proc.stderr[-2000:]}")
        return results

    with ThreadPoolExecutor(max_workers=len(batches)) as pool:
        done = list(pool.map(run, range(len(batches)), batches))
    return {r["id"]: r for rs in done for r in rs}


def kept_promise(result: dict, expect: str, *, listing: str = "") -> str:
    """'' when the result keeps the promise, else what broke it."""
    err = result["stderr"]
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if result["rc"] != 2:
        return f"exit {result['rc']}"
    if "Traceback" in err:
        return "traceback"
    if not lines:
        return "no message"
    errors = [ln for ln in lines if "error" in ln.lower()]
    if listing:  # 'wisar check' lists every problem, one line each, then how many
        if not all(ln.startswith(f"wisar {listing}: ") for ln in lines) or not (
                "problem" in lines[-1] or "error: " in lines[-1]):
            return "not a list of problems"
    elif len(errors) != 1 or errors[0] != lines[-1]:
        return f"{len(errors)} error lines"
    if any(ln.startswith("[") for ln in lines) or "moov atom not found" in err:
        return "FFmpeg output"
    if expect and expect not in lines[-1]:
        return f"message lacks {expect!r}"
    if any(result["changes"].values()):
        return f"workspace changed: {result['changes']}"
    return ""


def test_every_command_of_the_parser_is_registered(parser):
    missing = [name for name in leaf_commands(parser) if name not in REGISTRY]
    assert not missing, (f"sub-commands without bad-input cases: {missing}; register them in tests/helpers/promise.py "
                         f"with @command(NAME, base=...)")
    for name in REGISTRY:
        subparser(parser, name)  # a registered name that is no longer a command fails here


def test_every_option_of_the_named_commands_has_a_case(workspace, parser):
    """sync, cut, annotate, calibrate's --from-*, power and fuse: each option is on at least one case's line."""
    cases = _cases(workspace, parser)
    rig_only = {"--rows", "--cols", "--spacing-m", "--report", "--exclude", "--mount-method", "--points",
                "--dist-model"}  # calibrate's rig options: tests/test_bad_input.py
    for name in ("sync", "cut", "annotate", "calibrate", "power", "fuse", "check"):
        used = {str(a) for n, c in cases if n == name for a in c.argv}
        options = {a.option_strings[-1] for a in subparser(parser, name)._actions
                   if a.option_strings and a.option_strings[-1] not in ("--help", "-h")}
        if name == "calibrate":
            options -= rig_only
        missing = sorted(o for o in options if o not in used)
        assert not missing, f"wisar {name}: options without a bad-input case: {missing}"


@pytest.mark.slow
def test_every_bad_input_exits_2_with_one_line_and_leaves_nothing(workspace, parser):
    cases = _cases(workspace, parser)
    batches = [cases[0::2], cases[1::2]]
    results = _run_batches(workspace, batches)
    broken = {c.id: why for name, c in cases
              if (why := kept_promise(results[c.id], c.expect, listing=REGISTRY[name].listing))}
    report = "\n".join(f"{cid}: {why}: {results[cid]['stderr'].strip().splitlines()[-1:] or results[cid]['stdout'][-200:]}"
                       for cid, why in broken.items())
    print(f"{len(cases) - len(broken)} of {len(cases)} bad inputs keep the promise")
    slowest = sorted(results.values(), key=lambda r: -r.get("seconds", 0))[:15]
    print("slowest:", ", ".join(f"{r['id']} {r.get('seconds', 0):.1f} s" for r in slowest))
    assert not broken, f"{len(broken)} of {len(cases)} cases break the promise:\n{report}"


@pytest.mark.slow
def test_crash_classes_as_real_subprocesses(workspace, parser, tmp_path):
    """Names that are not UTF-8 (OpenCV segfaults on them): a real process exits 2 with one line, leaves nothing."""
    cases = [(name, c) for name, c in _cases(workspace, parser) if c.subprocess]
    assert len(cases) >= 8
    root = tmp_path / "ws"
    shutil.copytree(workspace.root.parent / "pristine", root, symlinks=True)
    old = str(workspace.root)

    def run(item):
        case = item[1]
        argv = [os.fsencode(str(a).replace(old, str(root), 1)) for a in case.argv]
        return subprocess.run([sys.executable, "-m", "wisar.cli", *argv], env=headless_env(), capture_output=True,
                              timeout=300)

    before = snapshot(root)
    with ThreadPoolExecutor(max_workers=2) as pool:
        procs = list(pool.map(run, cases))
    broken = {}
    for (name, case), proc in zip(cases, procs):
        result = {"rc": proc.returncode, "stderr": proc.stderr.decode("utf-8", "replace"), "changes": {}}
        if why := kept_promise(result, case.expect, listing=REGISTRY[name].listing):
            broken[case.id] = f"{why}: {result['stderr'][-300:]}"
    assert not broken, broken
    changes = diff(before, snapshot(root))
    assert not any(changes.values()), changes


# ------------------------------------------------------------------------------------------------ disks


def _mount(path: Path, size: str, ro: bool = False) -> bool:
    if not (hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("mount")):
        return False
    path.mkdir(parents=True, exist_ok=True)
    opts = f"size={size}" + (",ro" if ro else "")
    return subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)], capture_output=True).returncode == 0


def _wisar(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "wisar.cli", *map(str, args)], env=headless_env(), capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """14 s of a rendered flyover seen by both cameras (sync finds the offset), 320x240 visible, 160x120 IR at 15 fps."""
    from tests.helpers.footage import Camera, Flyover, Path2D, make_texture, write_video

    d = tmp_path_factory.mktemp("flight")
    fly = Flyover(make_texture(seed=0), Path2D(seed=0))
    vis = Camera((320, 240), 2.0, 0.0, start_s=12.0, fps=15)
    ir = Camera((160, 120), 4.4, 3.0, start_s=12.5, fps=15, ir=True)
    write_video(d / "v.mp4", fly.frames(vis, 210), fps=15, size=vis.size)
    write_video(d / "i.mkv", fly.frames(ir, 210), fps=15, size=ir.size, colour=False)
    return d / "v.mp4", d / "i.mkv"


@pytest.mark.slow
@pytest.mark.parametrize("how", ["cut", "sync --cut", "sync --json read-only", "sync --plot read-only"])
def test_a_full_or_read_only_disk_fails_with_one_line_and_no_frames_claimed(flight, tmp_path, how):
    """cut and sync --cut onto a 48 KB disk (the lossless IR alone needs far more): one line, no "wrote N frames"."""
    vis, ir = flight
    disk = tmp_path / "disk"
    read_only = how.endswith("read-only")
    if not _mount(disk, "48k", ro=read_only):
        pytest.skip("needs root to mount a small tmpfs")
    try:
        outs = ["--start-s", "1", "--length-s", "10", "--out-visible", disk / "v.mkv", "--out-ir", disk / "i.mkv"]
        if how == "cut":
            proc = _wisar("cut", vis, ir, "--offset-s", "0.5", *outs)
        elif how == "sync --cut":
            proc = _wisar("sync", vis, ir, "--cut", *outs)
        else:
            proc = _wisar("sync", vis, ir, "--json" if "json" in how else "--plot", disk / "s.png")
        result = {"rc": proc.returncode, "stderr": proc.stderr, "changes": {}}
        assert not kept_promise(result, "read-only" if read_only else "the disk is full"), proc.stderr
        assert "frames each" not in proc.stdout
        assert ".tmp-" not in proc.stderr and ".part" not in proc.stderr  # the user's path, not our temporary file
        if read_only:
            assert "offset:" not in proc.stdout  # refused before the analysis, not after it
        else:
            assert str(disk / "v.mkv") in proc.stderr or str(disk / "i.mkv") in proc.stderr
        assert list(disk.iterdir()) == []
    finally:
        subprocess.run(["umount", str(disk)], check=False)


# ------------------------------------------------------------------------------------------------ power


def _children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (Linux /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
        except (OSError, IndexError, ValueError):
            pass
    return out


@pytest.mark.slow
def test_power_interrupted_leaves_no_out_folder_and_no_worker_traceback(tmp_path):
    out = tmp_path / "pw"
    proc = subprocess.Popen([sys.executable, "-m", "wisar.cli", "power", "--runs", "8-64:4", "--reps", "400", "--jobs",
                             "2", "--out", str(out)], env=headless_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=ctrl_c_as_in_a_terminal)
    deadline = time.monotonic() + 120
    while not _children(proc.pid) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert _children(proc.pid), "no worker process started"
    time.sleep(2)  # the workers are importing or running
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group, as from a terminal
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    assert not out.exists()
