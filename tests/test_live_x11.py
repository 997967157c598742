"""``wisar live`` in a real X11 window (a private Xvfb) on two real UDP streams, driven by xdotool:
the overlay seen in a screenshot, modes and the help overlay switched by keys, q to quit."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.helpers.streams import as_sent, need_m3svd, udp_pair_sender
from tests.helpers.xvfb import xvfb_display

pytestmark = [pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool") and shutil.which("import")),
                                 reason="needs Xvfb, xdotool and ImageMagick's import (.ci/run installs them)"),
              pytest.mark.slow]


def _xdo(display, *args):
    return subprocess.run(["xdotool", *map(str, args)], env={**os.environ, "DISPLAY": display},
                          capture_output=True, text=True, timeout=30)


def _shot(display, path) -> np.ndarray:
    """The screen, as ``path`` with the suffix .bmp: uncompressed 24-bit pixels, the same as a PNG's (a PNG
    of the full screen cost ``import`` about 0.5 CPU-s to compress, for pixels read back at once)."""
    import cv2

    path = Path(path).with_suffix(".bmp")
    subprocess.run(["import", "-window", "root", str(path)], env={**os.environ, "DISPLAY": display},
                   check=True, timeout=60)
    return cv2.imread(str(path))


def magenta_fraction(bgr: np.ndarray) -> float:
    """Pixels clearly magenta (red and blue well above green): the overlay's hue 300."""
    b, g, r = (bgr[:, :, k].astype(int) for k in range(3))
    return float(np.mean((r - g > 50) & (b - g > 50)))


def _registered_calibration(tmp_path) -> str:
    """The identity calibration of M3SVD's registered 640x480 pairs, written by ``wisar calibrate`` (in this
    process: the calibration is not what these tests are about)."""
    from wisar.cli import main

    cal = tmp_path / "cal.json"
    assert main(["calibrate", "--from-similarity", "1,0,0", "--visible-size", "640x480", "--ir-size", "640x480",
                 "--out", str(cal)]) == 0
    return str(cal)


@contextlib.contextmanager
def _live_window(display: str, port: int, cal: str, stats, threshold: str):
    """``wisar live`` of the UDP streams on ``port`` (visible) and ``port + 1`` (IR) with ``threshold``, flicker
    off, in the X11 ``display``, once its window is up: yields (the process, the window's id); killed at the
    end if still running (:func:`_quit` ends it as a viewer does)."""
    env = {**os.environ, "DISPLAY": display, "SDL_VIDEODRIVER": "x11"}
    args = ["--visible", f"udp://127.0.0.1:{port}", "--ir", f"udp://127.0.0.1:{port + 1}", "--calibration", cal,
            "--threshold", threshold, "--flicker", "off", "--ir-lag-ms", "0", "--duration-s", "120",
            "--stats", str(stats)]
    app = subprocess.Popen([sys.executable, "-m", "wisar.cli", "live", *args], env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    for _ in range(3):
        assert app.stdout.readline(), app.stderr.read()
    wid = ""
    for _ in range(150):
        res = _xdo(display, "search", "--pid", app.pid)
        wid = res.stdout.split()[0] if res.stdout.split() else ""
        if wid or app.poll() is not None:
            break
        time.sleep(0.2)
    try:
        assert wid, "no window"
        yield app, wid
    finally:
        if app.poll() is None:
            app.kill()


def _quit(display: str, wid: str, app: subprocess.Popen) -> tuple[str, str]:
    """Press q in the window: the process's (stdout, stderr) once it has ended."""
    _xdo(display, "key", "--window", wid, "q")
    return app.communicate(timeout=60)


def test_the_live_window_shows_the_overlay_and_obeys_keys(tmp_path):
    vis, ir = need_m3svd()
    cal, stats = _registered_calibration(tmp_path), tmp_path / "stats.json"
    # p97: the warmest 3 % of the IR painted on every frame, flicker off: the overlay in every screenshot
    # the clips encoded once as the sender puts them on the wire, then sent as they are (a tenth of its CPU)
    vis, ir = (as_sent(p, tmp_path / name) for p, name in ((vis, "visible"), (ir, "infrared")))
    with xvfb_display("1920x1080") as display, udp_pair_sender(vis, ir, 42860, 42861), \
            _live_window(display, 42860, cal, stats, "p97") as (app, wid):
        time.sleep(3)
        combined = _shot(display, tmp_path / "combined.png")
        _xdo(display, "key", "--window", wid, "4")  # visible only
        time.sleep(2)
        visible = _shot(display, tmp_path / "visible.png")
        _xdo(display, "key", "--window", wid, "2")  # side by side
        time.sleep(2)
        side = _shot(display, tmp_path / "side.png")
        _xdo(display, "key", "--window", wid, "1")
        _xdo(display, "key", "--window", wid, "h")  # the help overlay
        time.sleep(2)
        helped = _shot(display, tmp_path / "help.png")
        for _ in range(3):
            _xdo(display, "key", "--window", wid, "Right")  # opacity 0.5 -> 0.65
        _xdo(display, "key", "--window", wid, "h")
        out, err = _quit(display, wid, app)
    assert app.returncode == 0, err
    video = combined[:1000, 240:1680]  # the 640x480 picture fitted to 1440x1080, above the status line
    assert 0.01 < magenta_fraction(video) < 0.10, magenta_fraction(video)  # about the warmest 3 %
    assert magenta_fraction(visible[:1000, 240:1680]) < 0.002
    # side by side: two 640x480 halves fitted into 1920 wide: 960x720 each, IR (grey) on the right
    right = side[300:700, 1000:1900].astype(int)
    assert np.abs(right[:, :, 0] - right[:, :, 2]).mean() < 3 and right.std() > 10
    centre = helped[400:700, 700:1200].astype(float)
    assert centre.mean() < combined[400:700, 700:1200].astype(float).mean()  # the shaded help box
    s = json.loads(stats.read_text())
    assert s["settings"]["alpha"] == pytest.approx(0.65) and s["settings"]["mode"] == "combined"
    assert s["streams"]["visible"]["shown"] > 50
    assert s["ended"] == "closed by the viewer"


def test_up_and_down_step_the_scene_rules_k_in_the_live_window(tmp_path):
    # --threshold scene on frame 150 of M3SVD 0117_1620 (four people walking in smoke) streamed as a still:
    # Up four times (K 4 -> 6) paints less of the window, Down six times (K 6 -> 3) more, each a subset of
    # the next; the settings end at scene:3:1
    import cv2

    from stimuli.video import VideoWriter, iter_frames

    src_vis, src_ir = need_m3svd("0117_1620")
    frame = {name: next(f for n, f in enumerate(iter_frames(path)) if n == 150)
             for name, path in (("vis", src_vis), ("ir", src_ir))}
    vis, ir = tmp_path / "still_vis.mkv", tmp_path / "still_ir.mkv"
    for name, path in (("vis", vis), ("ir", ir)):
        with VideoWriter(path, fps=30, size=(640, 480)) as w:
            for _ in range(30):
                w.write(frame[name])
    vis, ir = as_sent(vis, tmp_path), as_sent(ir, tmp_path)  # 30 frames each, sent as they are
    cal, stats = _registered_calibration(tmp_path), tmp_path / "stats.json"
    with xvfb_display("1920x1080") as display, udp_pair_sender(vis, ir, 42870, 42871), \
            _live_window(display, 42870, cal, stats, "scene") as (app, wid):
        time.sleep(3)

        def painted(name):
            video = _shot(display, tmp_path / f"{name}.png")[:1000, 240:1680]
            b, g, r = (video[:, :, k].astype(int) for k in range(3))
            return (r - g > 50) & (b - g > 50)

        k4 = painted("k4")
        for _ in range(4):
            _xdo(display, "key", "--window", wid, "Up")
        time.sleep(2)
        k6 = painted("k6")
        for _ in range(6):
            _xdo(display, "key", "--window", wid, "Down")
        time.sleep(2)
        k3 = painted("k3")
        out, err = _quit(display, wid, app)
    assert app.returncode == 0, err
    assert 0 < k6.mean() < k4.mean() < k3.mean() < 0.05, (k6.mean(), k4.mean(), k3.mean())
    # each stricter K paints within what the looser one paints (2-pixel slack for the picture's scaling)
    grown = {name: cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0 for name, m in (("k4", k4), ("k3", k3))}
    assert (k6 & ~grown["k4"]).sum() <= 0.01 * k6.sum() and (k4 & ~grown["k3"]).sum() <= 0.01 * k4.sum()
    assert json.loads(stats.read_text())["settings"]["threshold"] == "scene:3:1"
