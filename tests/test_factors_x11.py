"""A session of a protocol with an extra factor in a real X11 window (Xvfb): each trial shows its level.

``wisar run --agent oracle --clock real`` of ``tests/data/protocols/opacity.toml`` (overlay opacity
alpha 0.25 "faint" vs 0.9 "strong") in a window found from outside with ``xdotool search --class
wisar``; while each video plays the window is grabbed from outside (ImageMagick ``import``), and the
session saves its own screenshot of each level's first combined frame. The outside oracle is the
overlay equation's blend: a hot pixel is ``(1 - alpha) * visible + alpha * magenta``, so the largest
``min(R, B) - G`` of a combined frame (magenta over the grey-white snow and green trees) is
``255 * alpha`` plus ``(1 - alpha)`` times the visible pixel's own (a few units: bluish snow): 64-76 at the
faint level, 230-231 at the strong one; side-by-side frames have none.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import time

import numpy as np
import pytest

from tests.helpers.xvfb import xvfb_display
from tests.test_protocol_factors import OPACITY_TEXT

pytestmark = [pytest.mark.skipif(not all(shutil.which(p) for p in ("Xvfb", "xdotool", "import", "wisar")),
                                 reason="needs Xvfb, xdotool, ImageMagick's import and the wisar command"),
              pytest.mark.slow]

ALPHA = {"faint": 0.25, "strong": 0.9}


def _magenta(path) -> int:
    """The largest ``min(R, B) - G`` of an image (the overlay's magenta strength)."""
    import cv2

    im = cv2.imread(str(path)).astype(int)
    return int((np.minimum(im[..., 2], im[..., 0]) - im[..., 1]).max())


def _video_starts(events):
    if not events.is_file():
        return []
    with open(events, newline="") as fh:
        lines = fh.read().splitlines()
    rows = list(csv.DictReader(lines[:1] + [ln for ln in lines[1:-1]]))  # the last line may be half-written
    return [r for r in rows if r["event"] == "video_start"]


def test_each_trial_in_a_real_window_shows_its_levels_overlay_opacity(tmp_path, short_synth_set):
    protocol = tmp_path / "opacity.toml"
    protocol.write_text(OPACITY_TEXT, encoding="utf-8")
    sessions, own = tmp_path / "sessions", tmp_path / "own"
    grabs = []
    with xvfb_display("1280x800") as display:
        env = dict(os.environ, DISPLAY=display, SDL_VIDEODRIVER="x11", SDL_AUDIODRIVER="dummy",
                   PYGAME_HIDE_SUPPORT_PROMPT="1")
        # the `wisar` command a lab runs (its window's class is the program's name, "wisar"); --min-screen-s 0:
        # the oracle answers the screens before, between and after the videos at once rather than after 0.5 s each
        # (about 35 s of waiting; what is looked at is only the videos, which play at their own speed)
        child = subprocess.Popen([shutil.which("wisar"), "run", "--run", "3", "--set", str(short_synth_set),
                                  "--protocol", str(protocol), "--agent", "oracle", "--clock", "real", "--audio",
                                  "none", "--sessions", str(sessions), "--window", "960x720", "--screenshots",
                                  str(own), "--min-screen-s", "0"], env=env, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        events = sessions / "run-0003" / "events.csv"
        deadline = time.monotonic() + 400
        try:
            while child.poll() is None and time.monotonic() < deadline:
                starts = _video_starts(events)
                if len(starts) > len(grabs):
                    start = starts[len(grabs)]
                    time.sleep(0.3)  # into the video (3 s long), its first frames shown
                    win = subprocess.run(["xdotool", "search", "--class", "wisar"], env=env, capture_output=True,
                                         text=True).stdout.split()
                    assert win, "no window of class wisar"
                    path = tmp_path / f"grab_{len(grabs)}.png"
                    subprocess.run(["import", "-window", win[0], str(path)], env=env, check=True, timeout=30)
                    grabs.append((start["phase"], start["trial"], start["pass"], path))
                time.sleep(0.05)
            out, err = child.communicate(timeout=60)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
    assert child.returncode == 0, err[-2000:]
    schedule = json.loads((sessions / "run-0003" / "schedule.json").read_text())
    trial_of = {("training", str(t["index"])): t for t in schedule["training"]}
    trial_of.update({("study", str(t["position"])): t for t in schedule["trials"]})
    # the session's own screenshot of each level's first combined frame: exactly the level's alpha
    for level, alpha in ALPHA.items():
        assert -6 <= _magenta(own / f"video_combined_{level}.png") - 255 * alpha <= 12, level
    # the grabs from outside: no overlay on side-by-side; on a combined trial at most the level's alpha, and at
    # each level one grab at it (the set's overlay flickers, so a grab may fall in an off phase)
    seen = {level: [] for level in ALPHA}
    assert len(grabs) == len(trial_of)
    for phase, trial, _pass, path in grabs:
        t = trial_of[(phase, trial)]
        m = _magenta(path)
        if t["display"] == "side_by_side":
            assert m < 40, (phase, trial, m)
        else:
            level = t["factors"]["opacity"]
            assert m <= 255 * ALPHA[level] + 12, (phase, trial, level, m)
            seen[level].append(m)
    for level, alpha in ALPHA.items():
        assert any(-6 <= m - 255 * alpha <= 12 for m in seen[level]), (level, seen[level])
