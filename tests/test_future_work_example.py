"""docs/protocols.md's "Worked example: the thesis' Future Work study" run as written, from a new folder.

The docs are the source: the protocol, the participant parameters, every command and every printed
output are read from the section, so a docs edit that breaks a command (or an output the commands no
longer print) fails here. What differs from the docs, and why:

- the set is made with the mount's true calibration (``--calibration cal.json --workers 2`` added to
  ``wisar synth``): rendering the rig images and calibrating them is a third of the set's CPU and is
  tested elsewhere (tests/test_synth.py, tests/test_calibration_*); the videos are 4 s long as written;
- the docs' ``Xvfb :123`` is this test's own Xvfb on a free display number (``-displayfd``), and every
  ``DISPLAY=:123`` is that display;
- ``docs/examples/type_session.py`` is copied into the new folder, so the command runs as written there;
- the power curve is of the two study sizes the docs' table shows, 6 and 36 (``--runs 6,36``), not of
  6-36:6: a size's replications have their own seeds, so its rows are the docs' rows; the four sizes
  between would add CPU and nothing the docs show.

Everything else runs as written (``wisar`` is this checkout's: ``bin/wisar`` in the new folder).
"""

from __future__ import annotations

import collections
import csv
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers.xvfb import xvfb_display
from tests.helpers.protocols import FUTURE, VISIBLE_PARAMS

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = "docs/examples/type_session.py"

X11_TOOLS = ("Xvfb", "xdotool", "import")


def _section() -> str:
    docs = (ROOT / "docs" / "protocols.md").read_text(encoding="utf-8")
    return docs.split("## Worked example: the thesis' Future Work study", 1)[1].split("\n## ", 1)[0]


def _blocks(text: str, lang: str) -> list[str]:
    """The fenced blocks of ``lang`` ("" for the plain ones) of ``text``, in order."""
    fences = text.split("```")
    # fences[1], fences[3], ... are the blocks' insides: their first line is the language
    return [b.split("\n", 1)[1] for b in fences[1::2] if b.split("\n", 1)[0] == lang]


def _visible_table() -> str:
    """The ``[levels.display.visible]`` table of "Simulating a new level" (the docs' visible.toml)."""
    docs = (ROOT / "docs" / "protocols.md").read_text(encoding="utf-8")
    part = docs.split("\n## Simulating a new level", 1)[1].split("\n## ", 1)[0]
    block = _blocks(part, "toml")[0]
    return "[levels.display.visible]" + block.split("[levels.display.visible]", 1)[1].split("\n\n", 1)[0] + "\n"


class Command:
    """One line of a ``sh`` block (backslash continuations joined): its words without the leading
    ``VAR=value`` settings, a trailing ``&`` or ``> FILE``; and the docs' ``# ...`` comments on it and on the
    lines after it, which show what it prints."""

    def __init__(self, line: str) -> None:
        self.line = line
        words = shlex.split(line, comments=True)
        self.env = {}
        while words and re.fullmatch(r"[A-Z_]+=\S*", words[0]):
            k, v = words.pop(0).split("=", 1)
            self.env[k] = v
        self.background = words[-1:] == ["&"]
        if self.background:
            words.pop()
        self.stdout_to = None
        if len(words) > 2 and words[-2] == ">":
            self.stdout_to = words.pop()
            words.pop()
        self.words = words
        self.shown: list[str] = []
        comment = re.search(r"\s#\s+(.*)$", line)
        if comment:
            self.shown.append(comment.group(1))

    def __repr__(self) -> str:
        return self.line


def _commands(block: str) -> list[Command]:
    commands, pending = [], ""
    for raw in block.splitlines():
        if raw.lstrip().startswith("#"):
            commands[-1].shown.append(raw.lstrip()[1:].strip())
            continue
        if raw.rstrip().endswith("\\"):
            pending += raw.rstrip()[:-1]
            continue
        line, pending = pending + raw, ""
        if line.strip():
            commands.append(Command(line))
    return commands


def _shown(lines: list[str]) -> list[str]:
    """The docs' shown output lines without the cuts ("..." lines, and a leading "... ")."""
    return [re.sub(r"^\.\.\.\s+", "", ln).strip() for ln in lines if ln.strip() not in ("", "...")]


def _assert_shows(shown: list[str], stdout: str, what) -> None:
    """Every line the docs show is a line of ``stdout``, in the docs' order."""
    out = [ln.strip() for ln in stdout.splitlines()]
    at = 0
    for ln in shown:
        assert ln in out[at:], (what, ln, stdout[-3000:])
        at = out.index(ln, at) + 1


def _env(extra: dict | None = None) -> dict:
    """Headless (SDL dummy, Agg) unless ``extra`` says otherwise; this checkout's code first on the path."""
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy", PYGAME_HIDE_SUPPORT_PROMPT="1",
               MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH"))
                                                              if p))
    env.update(extra or {})
    return env


def _wisar_command(bin_dir: Path) -> None:
    """``bin_dir/wisar``: this checkout's ``wisar`` command, a script as pip's entry point is (the window's X11
    class is the program's name, "wisar", as in the lab; with ``python -m wisar.cli`` it would be "cli.py")."""
    bin_dir.mkdir()
    path = bin_dir / "wisar"
    path.write_text(f"#!{sys.executable}\nimport sys\nfrom wisar.cli import main\n\n"
                    "if __name__ == '__main__':  # as pip's: multiprocessing's spawned workers import this file\n"
                    "    sys.exit(main())\n", encoding="utf-8")
    path.chmod(0o755)


def _argv(cmd: Command, cwd: Path) -> list[str]:
    program, *args = cmd.words
    if program == "wisar":
        return [str(cwd / "bin" / "wisar"), *args]
    assert program == "python", cmd
    return [sys.executable, *args]


def _run(cmd: Command, cwd: Path, *, timeout: float = 900) -> str:
    assert not cmd.background, cmd
    res = subprocess.run(_argv(cmd, cwd), cwd=cwd, capture_output=True, text=True, env=_env(cmd.env), timeout=timeout)
    assert res.returncode == 0, (cmd, res.stderr[-3000:])
    if cmd.stdout_to:
        (cwd / cmd.stdout_to).write_text(res.stdout, encoding="utf-8")
    return res.stdout


def _steps() -> dict[str, list[Command]]:
    """The ``sh`` blocks of the section by step number ("2" .. "6")."""
    steps = {}
    for part in _section().split("\n**")[1:]:
        number = part.split(".", 1)[0]
        sh = _blocks(part, "sh")
        if sh:
            steps[number] = [c for b in sh for c in _commands(b)]
    return steps


def _outputs(step: str) -> list[list[str]]:
    part = _section().split(f"\n**{step}. ", 1)[1].split("\n**", 1)[0]
    return [b.splitlines() for b in _blocks(part, "")]


def test_the_docs_protocol_and_parameters_are_the_tests_files():
    # not slow (milliseconds), so the fast suite catches a docs edit of them: the protocol block is
    # tests/data/protocols/future_work.toml byte for byte, visible.toml the tests' VISIBLE_PARAMS and a comment
    protocol = _blocks(_section(), "toml")[0]
    assert protocol == FUTURE.read_text(encoding="utf-8")
    table = _visible_table()
    assert [ln for ln in table.splitlines() if not ln.startswith("#")] == VISIBLE_PARAMS.strip().splitlines()
    steps = _steps()
    assert sorted(steps) == ["2", "3", "4", "5", "6"]
    assert [c.words[:2] for c in steps["5"]] == [["wisar", "simulate"], ["wisar", "analyze"]]


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """A new folder with future.toml, visible.toml, type_session.py, bin/wisar and step 2's set (``wisar synth``)."""
    from stimuli.synthetic.flyover import calibration_from_mount
    from wisar_common.formats.calibration import save_calibration

    folder = tmp_path_factory.mktemp("future_work")
    (folder / "future.toml").write_text(_blocks(_section(), "toml")[0], encoding="utf-8")
    (folder / "visible.toml").write_text(_visible_table(), encoding="utf-8")
    (folder / "docs" / "examples").mkdir(parents=True)
    shutil.copy(ROOT / SCRIPT, folder / SCRIPT)
    save_calibration(calibration_from_mount(), folder / "cal.json")
    _wisar_command(folder / "bin")
    synth = _steps()["2"][0]
    assert synth.words[:2] == ["wisar", "synth"] and "--duration-s" in synth.words, synth
    synth.words = synth.words + ["--calibration", "cal.json", "--workers", "2"]
    _run(synth, folder)
    return folder


@pytest.mark.slow  # the set, 12 simulated runs, their analysis, a power curve: a minute of CPU
def test_the_docs_future_work_example_runs_as_written(example):
    # steps 1-3, 5 and 6 and the closing `wisar status`, in the docs' order (step 4 is the next test)
    folder, steps = example, _steps()
    # 1. `wisar protocol check future.toml` prints what the docs show
    (shown,) = _outputs("1")
    assert shown[0] == "$ wisar protocol check future.toml"
    _assert_shows(_shown(shown[1:]), _run(Command(shown[0][2:]), folder), "protocol check")
    # 2. the set (made by the fixture), checked, and the protocol checked against it
    check, protocol_check = steps["2"][1:]
    assert check.words[:2] == ["wisar", "check"] and protocol_check.words[:3] == ["wisar", "protocol", "check"]
    out = _run(check, folder)
    assert "fw-set: usable" in out.splitlines()
    out = _run(protocol_check, folder)
    assert protocol_check.shown, protocol_check
    _assert_shows(_shown(protocol_check.shown), out, protocol_check)
    # 3. the schedule: each of the 6 cells twice (the Counter the docs show)
    schedule, count = steps["3"]
    assert schedule.stdout_to == "run0.json"
    _run(schedule, folder)
    trials = json.loads((folder / "run0.json").read_text())["trials"]
    assert collections.Counter(t["code"] for t in trials) == dict.fromkeys(("VH", "VL", "SH", "SL", "CH", "CL"), 2)
    assert _run(count, folder).strip() == count.shown[0]
    # 5. twelve simulated participants, analysed: three display levels, three Tukey pairs per response
    simulate, analyze = steps["5"]
    _run(simulate, folder)
    out = _run(analyze, folder)
    lsmeans, pairs = _outputs("5")
    _assert_shows(_shown(lsmeans), out, "analyze")
    report = (folder / "fw-report" / "report.md").read_text(encoding="utf-8")
    for quoted in re.findall(r'"([^"]+)"', _section().split("(4-s videos and 12 participants", 1)[1].split(")", 1)[0]):
        parts = [" ".join(p.split()) for p in quoted.split("...")]  # the docs' lines wrap
        line = next((ln for ln in report.splitlines() if ln.startswith(parts[0])), None)
        assert line is not None and all(p in line for p in parts), (quoted, line)
    with open(folder / "fw-report" / "pairs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert ",".join(rows[0]) == pairs[0]
    display = collections.defaultdict(set)
    for r in rows:
        if r["factor"] == "display":
            display[r["response"]].add(r["contrast"])
    three = {"combined - side_by_side", "combined - visible", "side_by_side - visible"}
    assert display and all(c == three for c in display.values()), dict(display)
    rounded = {(r["response"], r["factor"], r["contrast"]): r for r in rows}
    for ln in pairs[1:]:  # the docs' rows, rounded
        response, factor, contrast, *numbers = ln.split(",")
        ours = rounded[(response, factor, contrast)]
        for name, shown_value in zip(("estimate", "se", "df", "t", "p"), numbers):
            digits = len(shown_value.split(".")[1])
            assert round(float(ours[name]), digits) == float(shown_value), (ln, name, ours[name])
    # 6. the power curve of the docs' two shown sizes, 6 and 36, with the 200 replications as written (each size's
    # studies are drawn from their own seeds, so its rows are those of 6-36:6; the sizes between cost CPU only)
    (power,) = steps["6"]
    assert power.words[:2] == ["wisar", "power"] and power.words[power.words.index("--runs") + 1] == "6-36:6"
    power.words[power.words.index("--runs") + 1] = "6,36"
    out = _run(power, folder)
    (table,) = _outputs("6")
    _assert_shows(_shown(table), out, "power")
    with open(folder / "fw-power" / "power_curve.csv", newline="") as fh:
        curve = list(csv.DictReader(fh))
    assert sorted({int(r["n_runs"]) for r in curve}) == [6, 36]
    for column in ("mean_visible", "mean_side_by_side", "mean_combined"):
        assert column in curve[0], column
    # the closing `wisar status fw-sim --protocol future.toml`: balanced, 2 completed runs in each of the 6 rows
    closing = _section().rsplit("`wisar status", 1)[1].split("`", 1)[0]
    out = _run(Command("wisar status" + closing), folder)
    assert "balanced: every design row has the same number of completed runs" in out.splitlines()
    per_row = [ln.split() for ln in out.splitlines() if re.fullmatch(r"\d\s+\d+\s+\d+\s+\d+", ln.strip())]
    assert per_row == [[str(row), "2", "0", "0"] for row in range(6)], out
    assert "next run restoring balance: 0 (wisar run --next)" in out.splitlines()


def _magenta(image) -> int:
    """The largest ``min(R, B) - G`` of a BGR image: the combined display's heat overlay (magenta)."""
    import numpy as np

    im = image.astype(int)
    return int((np.minimum(im[..., 2], im[..., 0]) - im[..., 1]).max())


def _events(folder: Path) -> list[dict]:
    events = folder / "events.csv"
    if not events.is_file():
        return []
    text = events.read_text(encoding="utf-8")
    return list(csv.DictReader(text[:text.rfind("\n") + 1].splitlines()))  # the last line may be half-written


@pytest.mark.slow  # the set and a whole session (3 training and 12 study videos) in a real window, in real time
@pytest.mark.skipif(not all(shutil.which(p) for p in X11_TOOLS), reason="needs Xvfb, xdotool and ImageMagick's import")
def test_the_docs_future_work_session_in_a_real_window(example, tmp_path):
    # step 4 as written in this test's own Xvfb: `wisar run ... --fullscreen` and type_session.py typing every key
    import cv2

    folder = example
    xvfb, run, typist = _steps()["4"]
    assert xvfb.words[0] == "Xvfb" and xvfb.background
    size = xvfb.words[xvfb.words.index("-screen") + 2].rsplit("x", 1)[0]  # 1920x1080x24 -> 1920x1080
    assert run.words[:2] == ["wisar", "run"] and run.background and run.env["SDL_VIDEODRIVER"] == "x11"
    assert typist.words[:2] == ["python", SCRIPT] and not typist.background
    session = folder / typist.words[2]
    with xvfb_display(size) as display:
        assert run.env["DISPLAY"] == typist.env["DISPLAY"] == xvfb.words[1]  # the docs' one display ...
        env = {**run.env, "DISPLAY": display}  # ... is this test's
        child = subprocess.Popen(_argv(run, folder), cwd=folder, env=_env(env), stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        typing = subprocess.Popen(_argv(typist, folder), cwd=folder, env=_env({**typist.env, "DISPLAY": display}),
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        shot, shot_trial = tmp_path / "visible_only.png", None
        try:
            deadline = time.monotonic() + 600
            while typing.poll() is None and time.monotonic() < deadline:
                if shot_trial is None and (session / "schedule.json").is_file():
                    schedule = json.loads((session / "schedule.json").read_text())
                    # the first study trial of the visible-only display: the screen it shows is grabbed
                    shot_trial = next(t for t in schedule["trials"] if t["display"] == "visible")
                if shot_trial is not None and not shot.exists():
                    here = [e["event"] for e in _events(session) if e["phase"] == "study"
                            and e["trial"] == str(shot_trial["position"])]
                    if "video_start" in here:
                        time.sleep(0.5)  # into the 4-s video: its frames shown, 3.5 s before its end
                        win = subprocess.run(["xdotool", "search", "--class", "wisar"], env=_env(env),
                                             capture_output=True, text=True).stdout.split()
                        assert win, "no window of class wisar"
                        # the grab is when import starts (writing the PNG takes it seconds on a busy machine):
                        # the video still playing then, and the picture below is a video frame, not a form
                        assert "video_end" not in [e["event"] for e in _events(session) if e["phase"] == "study"
                                                   and e["trial"] == str(shot_trial["position"])]
                        subprocess.run(["import", "-display", display, "-window", "root", str(shot)], check=True,
                                       timeout=60)
                time.sleep(0.05)
            typed, typed_err = typing.communicate(timeout=60)
            out, err = child.communicate(timeout=120)
        finally:
            for proc in (typing, child):
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    assert typing.returncode == 0, (typed, typed_err[-2000:], err[-3000:])
    assert child.returncode == 0, err[-3000:]
    assert f"{typist.words[2]}: completed after" in typed
    # the session completes with 12 study trials, and responses.csv has the effort column
    assert json.loads((session / "session.json").read_text())["status"] == "completed"
    with open(session / "responses.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    study = [r for r in rows if r["phase"] == "study"]
    assert sorted(int(r["trial"]) for r in study) == list(range(1, 13))
    assert "effort" in rows[0] and {r["effort"] for r in study} == {"0"}  # type_session.py answers 0
    by_position = {t["position"]: t for t in schedule["trials"]}
    assert all(r["display"] == by_position[int(r["trial"])]["display"] for r in study)
    # the screenshot of the visible-only trial: the visible video alone (one 4:3 picture as high as the window
    # leaves above the confirmation line, not side-by-side's two panes at 8:3), and no overlay's magenta
    image = cv2.imread(str(shot))
    assert image.shape[:2] == tuple(int(v) for v in reversed(size.split("x")))
    assert _magenta(image) < 40, _magenta(image)
    lit = image.max(axis=2) > 16
    # the picture's rows and columns: most of them lit (the confirmation line's text lights a few)
    rows_lit, cols_lit = (lit.mean(axis=1) > 0.3).nonzero()[0], (lit.mean(axis=0) > 0.3).nonzero()[0]
    height, width = rows_lit[-1] - rows_lit[0] + 1, cols_lit[-1] - cols_lit[0] + 1
    assert abs(width / height - 4 / 3) < 0.02 and height > 0.8 * image.shape[0], (width, height)
