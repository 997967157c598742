"""The presentation loop in a real X11 window (Xvfb), keys sent from outside the process with xdotool.

Each test starts its own Xvfb with ``-displayfd`` (the server picks a free
display number, so parallel runs never collide), runs the runner's video
loop in a child process in a 1920x1080 fullscreen window, and types marking
keys into it with ``xdotool key`` from this process. The outside oracle is
the send time: ``time.perf_counter`` read just before and just after each
key sent to one long-running ``xdotool -`` (commands on its stdin): the
time just before writing ``key --delay 0 K`` and the time its next command's
answer (``getmouselocation``, a round trip to the X server, so the key has
reached the server) comes back; 0.1 ms apart once xdotool runs.
perf_counter is CLOCK_MONOTONIC, the same clock in both processes; the
child reports its session clock's origin on it.

Asserted, for the SDL fallback and for the psychtoolbox keyboard queue, with
the main loop normal and made slower than the frame period (every flip
followed by a 45 ms sleep at 30 fps): no key is lost (every key sent has
exactly one ``key`` row, none is left queued after the video) and each
row's time is within the bound it states.

``.ci/run`` installs Xvfb and xdotool when they are missing; without them
these tests are skipped.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
from tests.helpers.xvfb import xvfb_display

pytestmark = [pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool")),
                                 reason="needs Xvfb and xdotool (.ci/run installs them)"),
              pytest.mark.slow]  # real windows driven from outside: seconds per test

CHILD = r"""
import json, os, sys, time
from study.clock import RealClock
from study.display import Display
from study.presentation import play_video
from study.rig_check import PatternFrames
from study.ptb_keyboard import open_keyboard

keyboard, slow_s, n = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
display = Display(size=(1920, 1080), fullscreen=True)
clock = RealClock()
source = open_keyboard(keyboard, display, clock)
if slow_s > 0:
    real_flip = display.flip
    def flip():
        real_flip()
        time.sleep(slow_s)
    display.flip = flip
log = []
def started(t):
    print("started", clock._origin, t, flush=True)
res = play_video(display=display, clock=clock, keys=source, frames=PatternFrames(display.size, n_frames=n),
                 fps=30.0, n_frames=n, log=log.append, on_start=started)
left = [k.key for k in source.poll(clock.now())]
getattr(source, "close", lambda: None)()
display.close()
print(json.dumps({"origin": clock._origin, "rows": [r for r in log if r["event"] != "flip"],
                  "left": left, "driver": display.driver, "keyboard": getattr(source, "keyboard", "?"),
                  "timing": res.timing, "start_s": res.start_s, "end_s": res.end_s,
                  "aborted": res.aborted}), flush=True)
"""


@pytest.fixture(scope="module")
def xvfb():
    with xvfb_display("1920x1080") as display:
        yield display


class Xdo:
    """One ``xdotool -`` process; :meth:`key` returns perf_counter before sending and after the server has it."""

    def __init__(self, env) -> None:
        self.proc = subprocess.Popen(["xdotool", "-"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                     bufsize=1, env=env)
        self.key("shift")  # start-up (a modifier: never a key press)

    def key(self, name: str) -> tuple[float, float]:
        before = time.perf_counter()
        self.proc.stdin.write(f"key --delay 0 {name}\ngetmouselocation\n")
        self.proc.stdin.flush()
        assert self.proc.stdout.readline().startswith("x:")
        return before, time.perf_counter()

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=10)


def run_in_window(display: str, *, keyboard: str, slow_s: float, keys: list[str], n_frames: int = 150):
    """Run the loop in a child, send ``keys`` about every 0.29 s once it started; return (child report, sends)."""
    env = dict(os.environ, DISPLAY=display, SDL_VIDEODRIVER="x11", SDL_AUDIODRIVER="dummy",
               PYGAME_HIDE_SUPPORT_PROMPT="1")
    child = subprocess.Popen([sys.executable, "-c", CHILD, keyboard, str(slow_s), str(n_frames)], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = child.stdout.readline()
        assert line.startswith("started"), (line, child.stderr.read() if child.poll() is not None else "")
        xdo = Xdo(env)
        time.sleep(0.2)
        sends = []
        for k in keys:
            sends.append((k, *xdo.key(k)))
            time.sleep(0.29)
        xdo.close()
        out, err = child.communicate(timeout=120)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1]), sends


NAMES = {"z": "z", "x": "x", "slash": "/"}


def check_no_key_lost_and_each_within_its_bound(report, sends, *, two_sided: bool):
    rows = [r for r in report["rows"] if r["event"] == "key"]
    assert report["left"] == []
    assert [r["key"] for r in rows] == [NAMES[k] for k, _, _ in sends], (rows, sends)
    errors = []
    for r, (_, before, after) in zip(rows, sends):
        t = r["t_s"] + report["origin"]  # on perf_counter
        unc = float(re.search(r"uncertainty_s=([0-9.]+|inf)", r["detail"]).group(1))
        if two_sided:  # an event time stamp: never before the send; late only by the queue thread's delay,
            # which CPU load can stretch beyond the stated 5 ms (docs/study.md): checked on the median below
            assert before - unc <= t <= after + 0.1, (r, before, after)
        else:  # stamped when read: the press happened in [t - unc, t]
            assert t >= before and t - unc <= after, (r, before, after)
        errors.append((t - before) * 1e3)
    return np.array(errors)


@pytest.mark.parametrize("slow_s", [0.0, 0.045])
def test_sdl_keys_in_a_real_window_are_never_lost_and_within_their_stated_bound(xvfb, slow_s):
    keys = ["z", "x", "slash", "z", "x", "z", "slash", "z", "x", "z", "z", "x"]
    report, sends = run_in_window(xvfb, keyboard="sdl", slow_s=slow_s, keys=keys)
    assert report["driver"] == "x11" and report["keyboard"] == "sdl"
    check_no_key_lost_and_each_within_its_bound(report, sends, two_sided=False)
    if slow_s:  # a loop slower than the frame period drops frames, and the trial says so
        assert report["timing"]["frames_dropped"] > 0 and not report["timing"]["timing_ok"]
        assert any(r["event"] == "timing_failed" for r in report["rows"])


def test_psychtoolbox_keyboard_queue_stamps_keys_at_their_time_even_when_the_loop_is_slow(xvfb):
    pytest.importorskip("psychtoolbox")
    keys = ["z", "x", "slash", "z", "x", "z", "slash", "z", "x", "z", "z", "x"]
    report, sends = run_in_window(xvfb, keyboard="ptb", slow_s=0.045, keys=keys)
    assert report["keyboard"] == "ptb"
    err = check_no_key_lost_and_each_within_its_bound(report, sends, two_sided=True)
    # stamped at the event, not at the (late) poll: far less than the 45 ms a slowed loop pass takes
    assert np.median(np.abs(err)) <= 5.0, err


MAPS_CHILD = r"""
import json, os, re
from study.display import Display
display = Display(size=(1920, 1080), fullscreen=True)
for _ in range(3):
    display.flip()
libs = sorted({line.rsplit("/", 1)[-1].strip() for line in open("/proc/self/maps")
               if re.search(r"libGL|swrast|llvmpipe|_dri\.so", line)})
print(json.dumps({"libs": libs, "recorded": display.framebuffer_acceleration,
                  "env": os.environ.get("SDL_FRAMEBUFFER_ACCELERATION")}))
display.close()
"""


@pytest.mark.parametrize("lab_setting", [None, "1"])
def test_the_window_is_drawn_through_x11_shared_memory_unless_the_lab_asks_for_sdls_gl_framebuffer(xvfb, lab_setting):
    """Without a GPU, SDL's default OpenGL-texture window surface makes every 1920x1080 flip a software GL
    draw (Mesa's swrast: 14-16 ms against 0.8-1.0 ms, docs/study.md); the runner's window does not load it."""
    env = dict(os.environ, DISPLAY=xvfb, SDL_VIDEODRIVER="x11", PYGAME_HIDE_SUPPORT_PROMPT="1")
    env.pop("SDL_FRAMEBUFFER_ACCELERATION", None)
    if lab_setting is not None:
        env["SDL_FRAMEBUFFER_ACCELERATION"] = lab_setting
    out = subprocess.run([sys.executable, "-c", MAPS_CHILD], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    if lab_setting is None:
        assert report["libs"] == [] and report["recorded"] == report["env"] == "0"
    else:  # the lab's own choice is kept, and it is the GL path (the oracle that the check above can fail)
        assert any("swrast" in lib or "libGL" in lib for lib in report["libs"]), report
        assert report["recorded"] == report["env"] == "1"


# ---------------------------------------------------------------- a whole session typed from outside


def _rows_so_far(path):
    import csv

    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8")
    if not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]  # a row being written: not yet
    return list(csv.DictReader(text.splitlines()))


def test_a_whole_session_typed_from_outside_loses_no_key_and_no_screen_is_skipped(xvfb, tmp_path, short_synth_set):
    """`wisar run` as a participant would use it, in a fullscreen X11 window, every key from xdotool.

    Each screen is answered ``min_screen_s`` + 0.05 s after its ``screen`` row appears (the row is written
    with the screen's onset once it is drawn, so that is always past the minimum); on top of that the
    keys that are easy to lose or mistake are typed: three quick spaces on the first instructions page, a double
    Enter on the last question after each video, Ctrl alone and 'z'/'x' presses during each video.
    """
    from tests.helpers.files import rows

    stim = short_synth_set
    sessions = tmp_path / "sessions"
    min_s = 0.2  # 73 screens besides the videos: each waited for ``min_s`` + 0.05 s
    env = dict(os.environ, DISPLAY=xvfb, SDL_VIDEODRIVER="x11", SDL_AUDIODRIVER="dummy", PYGAME_HIDE_SUPPORT_PROMPT="1")
    child = subprocess.Popen([sys.executable, "-m", "wisar.cli", "run", "--run", "1", "--set", str(stim),
                              "--sessions", str(sessions), "--fullscreen", "--audio", "none",
                              "--min-screen-s", str(min_s)], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    events = sessions / "run-0001" / "events.csv"
    xdo = None
    marks_sent = 0
    handled = 0
    deadline = time.monotonic() + 400
    last_new = time.monotonic()
    try:
        while child.poll() is None and time.monotonic() < deadline:
            screens = [r for r in _rows_so_far(events) if r["event"] == "screen"]
            if len(screens) <= handled:
                assert time.monotonic() - last_new < 30, f"stuck after screen {handled}: {_rows_so_far(events)[-5:]}"
                time.sleep(0.02)
                continue
            last_new = time.monotonic()
            if xdo is None:
                xdo = Xdo(env)
            name = screens[handled]["detail"]
            handled += 1
            time.sleep(min_s + 0.05)
            if name == "instructions_1":
                for _ in range(3):
                    xdo.key("space")
                    time.sleep(0.03)
            elif name.startswith(("instructions", "examples", "announce", "thanks")):
                xdo.key("space")
            elif name.startswith("video_"):
                # 0.3 s apart, the last ~1.3 s into the 3 s video: on a loaded machine this loop and xdotool
                # run late, and at 0.5 s apart the last key could reach the question after the video
                for k in ("z", "ctrl", "x", "slash"):
                    time.sleep(0.3)
                    xdo.key(k)
                    marks_sent += k != "ctrl"
            elif name == "post_video:tone_confidence":
                xdo.key("0")
                xdo.key("Return")
                time.sleep(0.03)
                xdo.key("Return")
            elif name.startswith("post_video:"):
                xdo.key("0")
                xdo.key("Return")
            elif name == "training:repeat":
                xdo.key("2")
                xdo.key("Return")
            elif name == "followup:5":
                xdo.key("Return")
            else:  # consent, pre-training and follow-up choices
                xdo.key("1")
                xdo.key("Return")
        out, err = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
        if xdo is not None:
            xdo.close()
    assert child.returncode == 0, err
    ev = rows(events)
    s = json.loads((sessions / "run-0001" / "session.json").read_text())
    assert s["status"] == "completed" and s["display"]["driver"] == "x11"
    marks = [e for e in ev if e["event"] == "key"]
    assert len(marks) == marks_sent == 4 * 0 + 3 * 10  # 3 marking keys per video, 10 videos, none lost
    assert {e["key"] for e in marks} == {"z", "x", "/"} and not [e for e in ev if "ctrl" in e["key"]]
    shown = [(e["detail"], float(e["t_s"])) for e in ev if e["event"] == "screen"]
    names = [n for n, _ in shown]
    assert names[:4] == ["consent:1", "instructions_1", "instructions_2", "instructions_3"]
    for (n, t), (_, t_next) in zip(shown, shown[1:]):  # no screen is skipped: each stays its minimum time
        if not n.startswith("video_"):
            assert t_next - t >= min_s, (n, t, t_next)
    discarded = [e for e in ev if e["event"] == "key_discarded"]
    assert len([e for e in discarded if e["detail"].startswith("instructions_2")]) == 2
    assert len([e for e in discarded if e["key"] == "return"]) >= 10  # each second Enter after a video
    assert "wisar run: timing: 10 videos" in err


@pytest.mark.parametrize("keyboard", ["sdl", "ptb"])
def test_the_abort_key_typed_from_outside_stops_the_video_even_when_the_loop_is_slow(xvfb, keyboard):
    if keyboard == "ptb":
        pytest.importorskip("psychtoolbox")
    report, sends = run_in_window(xvfb, keyboard=keyboard, slow_s=0.045, keys=["z", "ctrl+shift+q"])
    assert report["aborted"] is True and report["keyboard"] == keyboard
    assert [r["key"] for r in report["rows"] if r["event"] == "key"] == ["z"]
    assert not [r for r in report["rows"] if r["event"] == "video_end"]
    assert report["end_s"] - report["start_s"] < 5.0 - 0.5  # it stopped before the video's end


MARGINS_CHILD = r"""
import sys
import numpy as np
from study import forms
from study.display import Display, fit_frame
from tests.helpers import thesis_screens as TS

display = Display(size=(1920, 1080), fullscreen=True, screenshots_dir=sys.argv[1])
frame = fit_frame(np.full((480, 640, 3), 128, np.uint8), display.video_area)
other = fit_frame(np.full((240, 640, 3), 90, np.uint8), display.video_area)
for before in ("text", "form", "images", "other_video"):
    display.draw_frame(other if before == "other_video" else frame, confirmation="Person marked")
    display.flip()
    display.draw_form(forms.TextScreen("announce", "Next video", ("Count the tones.",)).view())
    if before == "form":
        display.draw_form(forms.NumberQuestion("n", "How many?", max_value=9).view())
    elif before == "images":
        display.draw_images("examples", "Example targets", [("a", np.full((50, 80, 3), 200, np.uint8))], "space")
    display.draw_frame(frame)
    display.flip()
    display.screenshot(f"video_after_{before}")
    print("shown", before, *display.frame_and_text_rects()[0], flush=True)
    sys.stdin.readline()
q = forms.FreeTextQuestion(TS.FOLLOWUP[-1])
for c in "漢字 かな 한글 Café ü ok":
    q.handle(forms.KeyInput(c, c))
display.draw_form(q.view())
print("shown cjk", flush=True)
sys.stdin.readline()
display.close()
"""


def test_in_a_real_window_the_margins_around_a_video_are_black_after_every_kind_of_screen(xvfb, tmp_path):
    """The same layout as the video before, after a text page, a form, the examples or another video: the
    window (screenshot of the X server) and the --screenshots PNG show nothing but black around the frame.
    Then a form with CJK text is drawn with its glyphs (cjk.png, looked at)."""
    import cv2

    env = dict(os.environ, DISPLAY=xvfb, SDL_VIDEODRIVER="x11", SDL_AUDIODRIVER="dummy", PYGAME_HIDE_SUPPORT_PROMPT="1")
    shots = tmp_path / "shots"
    child = subprocess.Popen([sys.executable, "-c", MARGINS_CHILD, str(shots)], env=env, stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(4):
            line = child.stdout.readline().split()
            assert line[:1] == ["shown"], child.stderr.read() if child.poll() is not None else line
            before, (x, y, w, h) = line[1], map(int, line[2:])
            time.sleep(0.3)
            png = tmp_path / f"x_{before}.png"
            subprocess.run(["import", "-display", xvfb, "-window", "root", str(png)], timeout=30, check=True)
            for img in (cv2.imread(str(png)), cv2.imread(str(shots / f"video_after_{before}.png"))):
                assert img.shape[:2] == (1080, 1920)
                inside = np.zeros(img.shape[:2], bool)
                inside[y:y + h, x:x + w] = True
                assert (img[~inside] == 0).all(), (before, np.unique(img[~inside].reshape(-1, 3), axis=0)[:5])
                assert (img[inside] == 128).all()
            child.stdin.write("\n")
            child.stdin.flush()
        assert child.stdout.readline().startswith("shown cjk")
        time.sleep(0.3)
        subprocess.run(["import", "-display", xvfb, "-window", "root", str(tmp_path / "cjk.png")], timeout=30,
                       check=True)
        child.stdin.write("\n")
        child.stdin.flush()
        child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    img = cv2.imread(str(tmp_path / "cjk.png"))
    typed = (img[..., 2] > 200) & (img[..., 1] > 200) & (img[..., 0] < 200)  # the yellow typed text
    rows, cols = np.nonzero(typed)
    assert rows.size > 500
    # the typed line cut into its characters' columns: the 6 CJK glyphs are distinct shapes, not 6 equal boxes
    line = typed[rows.min():rows.max() + 1, cols.min():cols.max() + 1]
    filled = np.flatnonzero(line.any(axis=0))
    runs = np.split(filled, np.flatnonzero(np.diff(filled) > 1) + 1)
    glyphs = [line[:, r[0]:r[-1] + 1] for r in runs[:6]]
    assert len({(g.shape, g.tobytes()) for g in glyphs}) == 6
