"""wisar annotate in a real X11 window (Xvfb), driven from outside the process with xdotool.

Starts its own Xvfb with ``-displayfd`` (the server picks a free display
number, so parallel runs never collide), runs ``wisar annotate`` as a
subprocess with SDL's x11 driver, draws two key-frame boxes of one target
with real mouse drags, sets enter/leave and saves with keys, and checks the
CSV against the boxes drawn. A screenshot of the window is kept in the
test's tmp folder (annotate_x11.png).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from tests.helpers.footage import Camera, Flyover, GroundTarget, Path2D, make_texture, write_footage_set
from tests.helpers.xvfb import xvfb_display

pytestmark = [pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool")),
                                 reason="needs Xvfb and xdotool (.ci/run installs them)"),
              pytest.mark.slow]  # real windows driven from outside: seconds per test

VIS = Camera((640, 480), 1.0, 0.0, fps=30)
IR = Camera((320, 240), 2.2, 3.0, fps=30, ir=True)


@pytest.fixture
def xvfb():
    with xvfb_display("1280x800") as display:
        yield display


def _xdo(display, *args):
    return subprocess.run(["xdotool", *map(str, args)], env={**os.environ, "DISPLAY": display},
                          capture_output=True, text=True, timeout=30)


def _window_of(app, xvfb, said) -> str:
    """The X window id of the ``wisar annotate`` process ``app`` (``said()``: its output, for the failure)."""
    wid = ""
    for _ in range(300):  # up to 60 s: a loaded machine starts Python slowly
        res = _xdo(xvfb, "search", "--pid", app.pid)  # (--name misses SDL2 windows: no WM here)
        wid = res.stdout.split()[0] if res.stdout.split() else ""
        if wid or app.poll() is not None:
            break
        time.sleep(0.2)
    assert wid, f"no window; app said: {said()}"
    time.sleep(1.0)
    return wid


def _drag(xvfb, wid, a, b) -> None:
    """A mouse drag in window ``wid`` from window pixel ``a`` to ``b``, through their middle."""
    _xdo(xvfb, "mousemove", "--window", wid, *a)
    _xdo(xvfb, "mousedown", 1)
    _xdo(xvfb, "mousemove", "--window", wid, (a[0] + b[0]) // 2, (a[1] + b[1]) // 2)
    _xdo(xvfb, "mousemove", "--window", wid, *b)
    _xdo(xvfb, "mouseup", 1)


def _keys(xvfb, wid, *names) -> None:
    for n in names:
        _xdo(xvfb, "key", "--window", wid, n)
        time.sleep(0.05)


def test_boxes_drawn_with_the_mouse_in_a_real_window_end_up_in_the_csv(tmp_path, xvfb):
    from study.annotate_window import layout

    fly = Flyover(make_texture(seed=6), Path2D(wobble_px=0, wobble_deg=0, seed=6),
                  [GroundTarget("p1", (450, 620), (15, 9))])
    root = write_footage_set(tmp_path / "s", fly, VIS, IR, frames=150)
    env = {**os.environ, "DISPLAY": xvfb, "SDL_VIDEODRIVER": "x11"}
    app = subprocess.Popen([sys.executable, "-m", "wisar.cli", "annotate", str(root), "v1", "--size", "1280x720"],
                           env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wid = _window_of(app, xvfb, lambda: app.stderr.read() if app.poll() is not None else "")
        lay = layout((1280, 720), VIS.size, IR.size)
        drawn = {}

        def box_at(frame):
            x, y, w, h = fly.box(VIS, fly.targets[0], frame)
            a = [int(round(v)) for v in lay.to_window((x, y))]
            b = [int(round(v)) for v in lay.to_window((x + w, y + h))]
            _drag(xvfb, wid, a, b)
            drawn[frame] = [*lay.to_image(a), *(np.subtract(lay.to_image(b), lay.to_image(a)))]

        def keys(*names):
            _keys(xvfb, wid, *names)

        keys(*"g20", "Return")
        time.sleep(0.3)
        box_at(20)
        keys(*"g120", "Return")
        time.sleep(0.3)
        box_at(120)
        keys(*"g10", "Return", "bracketleft", *"g130", "Return", "bracketright", "v")  # V: visible by eye
        time.sleep(0.3)
        subprocess.run(["import", "-display", xvfb, "-window", "root", str(tmp_path / "annotate_x11.png")],
                       timeout=30, check=False)
        keys("q")
        out, err = app.communicate(timeout=60)
    finally:
        if app.poll() is None:
            app.kill()
    assert app.returncode == 0, err
    assert "saved" in out
    df = pd.read_csv(root / "targets/v1_targets.csv")
    assert sorted(df["frame"]) == list(range(10, 131))
    rows = df.set_index("frame")
    for f, box in drawn.items():  # key frames: exactly the drawn boxes (to the 0.01 px the CSV keeps)
        assert np.allclose(rows.loc[f, ["x", "y", "w", "h"]].to_numpy(float), box, atol=0.01)
    mid = rows.loc[70, ["x", "y", "w", "h"]].to_numpy(float)  # halfway: the mean of the two key boxes
    assert np.allclose(mid, (np.array(drawn[20]) + np.array(drawn[120])) / 2, atol=0.02)
    assert rows["detectable_in"].iloc[0] == "both"  # hot in the IR (proposed on save) and V: visible by eye
    assert (tmp_path / "annotate_x11.png").stat().st_size > 10000


def test_holding_t_with_key_repeat_on_tracks_once_while_the_window_keeps_working(tmp_path, xvfb):
    """T held down for 1.5 s (the X server repeats it, as a person's keyboard does) starts one tracker, off the
    event loop: the window steps a frame meanwhile, shows the progress, and Esc on a second run cancels it."""
    big = Camera((1280, 720), 1.0, 0.0, fps=30)
    fly = Flyover(make_texture(seed=7), Path2D(wobble_px=0, wobble_deg=0, seed=7),
                  [GroundTarget("p1", (700, 420), (30, 18))])
    root = write_footage_set(tmp_path / "s", fly, big, IR, frames=240)
    env = {**os.environ, "DISPLAY": xvfb, "SDL_VIDEODRIVER": "x11"}
    err_path = tmp_path / "stderr.txt"
    with open(err_path, "w") as err_file:
        app = subprocess.Popen([sys.executable, "-m", "wisar.cli", "annotate", str(root), "v1", "--size", "1280x720"],
                               env=env, stdout=subprocess.PIPE, stderr=err_file, text=True)
    try:
        wid = _window_of(app, xvfb, err_path.read_text)
        from study.annotate_window import layout

        lay = layout((1280, 720), big.size, IR.size)

        def keys(*names):
            _keys(xvfb, wid, *names)

        def box_at(frame):
            x, y, w, h = fly.box(big, fly.targets[0], frame)
            _drag(xvfb, wid, [int(round(v)) for v in lay.to_window((x, y))],
                  [int(round(v)) for v in lay.to_window((x + w, y + h))])

        keys(*"g10", "Return")
        time.sleep(0.3)
        box_at(10)
        keys(*"g230", "Return")
        time.sleep(0.3)
        box_at(230)
        keys("bracketright", *"g10", "Return", "bracketleft", "v")  # in view 10-230, visible by eye
        _xdo(xvfb, "keydown", "t")  # held: the server's autorepeat sends it again and again
        time.sleep(1.5)
        keys("Right")  # the window still answers while the tracker runs
        subprocess.run(["import", "-display", xvfb, "-window", "root", str(tmp_path / "tracking.png")],
                       timeout=30, check=False)
        _xdo(xvfb, "keyup", "t")
        deadline = time.monotonic() + 120
        while "tracked" not in err_path.read_text() and time.monotonic() < deadline and app.poll() is None:
            time.sleep(0.2)
        time.sleep(1.0)  # any repeat still queued would start a second run now
        keys("t")  # a second run, cancelled at once
        keys("Escape")
        deadline = time.monotonic() + 60
        while "cancelled" not in err_path.read_text() and err_path.read_text().count("tracked") < 2 and \
                time.monotonic() < deadline:
            time.sleep(0.2)
        subprocess.run(["import", "-display", xvfb, "-window", "root", str(tmp_path / "after.png")],
                       timeout=30, check=False)
        keys("q")
        out, _ = app.communicate(timeout=60)
    finally:
        if app.poll() is None:
            app.kill()
    err = err_path.read_text()
    assert app.returncode == 0, err
    done = [line for line in err.splitlines() if "tracked" in line]
    assert len(done) == 1 and "tracked 219 frames" in done[0], err  # held with key repeat on: one run
    assert "cancelled" in err or err.count("tracked") == 2, err
    assert "saved" in out
