"""``wisar live`` as a subprocess on real streams: ffmpeg sending the real registered M3SVD clips over
UDP on 127.0.0.1 (ports 42800-42899), headless (SDL's dummy driver; the real window is
test_live_x11.py). A stream killed and restarted, the recording read back by ``wisar sync``, a
SIGKILL during recording, a full disk, and bad input: exit 2, one line, quickly."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.helpers.env import headless_env, wisar_in_process
from tests.helpers.streams import as_sent, need_ffmpeg, need_m3svd, panned_pair, udp_pair_sender, udp_sender
from wisar.cli import main

pytestmark = pytest.mark.slow  # streams in real time: seconds per test


@pytest.fixture(scope="module")
def calibration(tmp_path_factory) -> Path:
    """The identity calibration of the registered M3SVD pairs, by the real command (in this process)."""
    out = tmp_path_factory.mktemp("cal") / "calibration.json"
    assert main(["calibrate", "--from-similarity", "1,0,0", "--visible-size", "640x480", "--ir-size", "640x480",
                 "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def panned(tmp_path_factory):
    """The real pair under one shaky pan, the IR 4 frames late (a known lag of 133 ms)."""
    need_ffmpeg()
    vis, ir = need_m3svd()
    return panned_pair(vis, ir, tmp_path_factory.mktemp("pan"), ir_delay_frames=4)


@pytest.fixture(scope="module")
def sent(tmp_path_factory) -> tuple[Path, Path]:
    """The real pair as the senders put it on the wire, encoded once for the module's streams
    (tests/helpers/streams.py ``as_sent``): the same streams as encoding them on the fly, for a tenth of the
    senders' CPU."""
    need_ffmpeg()
    out = tmp_path_factory.mktemp("sent")
    return tuple(as_sent(p, out / name) for p, name in zip(need_m3svd(), ("visible", "infrared")))


def live(*args: str, timeout: float = 120, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wisar.cli", "live", *args], capture_output=True, text=True,
                          env=env or headless_env(), timeout=timeout)


def live_here(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """``wisar live ARGS`` in this process (tests/helpers/env.py ``wisar_in_process``), for refusals whose
    message is the point: a real process' exit 2 and one line are test_an_unreachable_url_... and the
    streaming tests' (about 1 CPU-s of interpreter start and imports less each)."""
    return wisar_in_process("live", *args, timeout_s=timeout)


def one_line_error(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert lines[0].startswith("wisar live: error: ")
    return lines[0]


# ---------------------------------------------------------------------------------------------- bad input

def test_an_unreachable_url_exits_2_with_one_line_within_a_few_seconds(calibration):
    t = time.monotonic()
    res = live("--visible", "udp://127.0.0.1:42890", "--ir", "udp://127.0.0.1:42891", "--calibration",
               str(calibration), timeout=30)
    line = one_line_error(res)
    assert "udp://127.0.0.1:4289" in line and "no stream arrived" in line
    print(f"refused in {time.monotonic() - t:.1f} s (interpreter start included)")


def test_a_missing_device_exits_2_naming_it(calibration):
    vis, _ = need_m3svd()
    line = one_line_error(live_here("--visible", str(vis), "--ir", "/dev/video97", "--calibration",
                                    str(calibration), timeout=30))
    assert "/dev/video97" in line and "--ir" in line


def test_frames_of_another_size_than_the_calibration_exit_2(tmp_path):
    vis, ir = need_m3svd()
    cal = tmp_path / "cal.json"
    assert main(["calibrate", "--from-similarity", "2,0,0", "--visible-size", "640x480", "--ir-size", "320x240",
                 "--out", str(cal)]) == 0
    line = one_line_error(live_here("--visible", str(vis), "--ir", str(ir), "--calibration", str(cal), timeout=60))
    assert "--ir" in line and "640x480" in line and "320x240" in line


def test_a_palette_ir_stream_exits_2_saying_how_to_get_grey(tmp_path, calibration):
    vis, ir = need_m3svd()
    cap = cv2.VideoCapture(str(ir))
    out = tmp_path / "ironbow.avi"
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
    for _ in range(20):
        ok, frame = cap.read()
        writer.write(cv2.applyColorMap(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), cv2.COLORMAP_INFERNO))
    writer.release()
    line = one_line_error(live_here("--visible", str(vis), "--ir", str(out), "--calibration", str(calibration),
                                    timeout=60))
    assert "palette" in line.lower()


def test_bad_options_exit_2_with_one_line(calibration, capsys):
    # refused before any stream is opened: in this process (wisar.cli.main; argparse's refusals end it with
    # their code), the real process' exit 2 and one line being the tests above
    vis, ir = need_m3svd()
    for extra, word in ((["--threshold", "hot"], "--threshold"), (["--alpha", "2"], "--alpha"),
                        (["--ir-lag-ms", "soon"], "--ir-lag-ms"), (["--calibration", "/nonexistent/cal.json"], "cal.json")):
        capsys.readouterr()
        try:
            code = main(["live", "--visible", str(vis), "--ir", str(ir), "--calibration", str(calibration), *extra])
        except SystemExit as exc:
            code = exc.code
        err = capsys.readouterr().err
        assert code == 2 and word in err and len(err.strip().splitlines()) == 1, err


# ---------------------------------------------------------------------------------------------- real streams

def test_two_udp_streams_are_shown_and_a_killed_stream_reconnects_by_itself(tmp_path, calibration, sent):
    vis, ir = sent
    stats = tmp_path / "stats.json"
    with udp_sender(vis, 42810):
        ir_sender = udp_sender(ir, 42811)
        ir_sender.__enter__()
        app = subprocess.Popen([sys.executable, "-m", "wisar.cli", "live", "--visible", "udp://127.0.0.1:42810",
                                "--ir", "udp://127.0.0.1:42811", "--calibration", str(calibration),
                                "--duration-s", "12", "--ir-lag-ms", "0", "--stats", str(stats)],
                               env=headless_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            for _ in range(3):  # the two stream lines, then "showing": both streams are in
                assert app.stdout.readline(), app.stderr.read()
            time.sleep(3)
            ir_sender.__exit__(None, None, None)  # the IR sender dies mid-run
            time.sleep(4)
            with udp_sender(ir, 42811):  # ... and comes back
                out, err = app.communicate(timeout=90)
        finally:
            if app.poll() is None:
                app.kill()
    assert app.returncode == 0, err
    s = json.loads(stats.read_text())
    v, r = s["streams"]["visible"], s["streams"]["ir"]
    assert v["received"] > 100 and v["shown"] > 0.3 * v["received"]
    assert r["reconnects"] >= 1, s
    assert s["stopped_renders"]["ir"] > 0 and s["stopped_renders"]["visible"] == 0  # shown as stopped meanwhile
    assert r["received_after_reconnect"] > 20, s  # it came back by itself
    assert v["latency_ms"]["median"] is not None
    assert "ir:" in out and "reconnects" in out


def test_the_live_lag_estimate_finds_a_known_lag_of_a_replayed_real_pair(tmp_path, calibration, panned):
    # files replayed at their own rate (a reader that falls behind skips frames, so their times stay
    # right even on a loaded machine); the IR shows each moment 4 frames (133 ms) late
    pv, pi = panned
    stats = tmp_path / "stats.json"
    res = live("--visible", str(pv), "--ir", str(pi), "--calibration", str(calibration), "--duration-s", "16",
               "--stats", str(stats), timeout=120)
    assert res.returncode == 0, res.stderr
    s = json.loads(stats.read_text())
    print(f"live lag: {s['lag']}, {os.getloadavg()}")
    v = s["streams"]["visible"]
    if v["received"] < v["replay_skipped"]:
        # a reader that decodes less than half the frames measures the motion between frames that are
        # several apart, and differently in the two streams: no estimate is then possible, by design
        pytest.skip(f"the machine is too loaded to measure the lag: the reader decoded {v['received']} "
                    f"frames and skipped {v['replay_skipped']} to keep the replay's rate (load {os.getloadavg()[0]:.0f})")
    assert s["lag"]["estimates"] >= 1, s["lag"]
    assert abs(s["lag"]["last_estimate_ms"] - 4000 / 30) <= 1000 / 30, s["lag"]  # within one frame
    assert abs(s["lag"]["lag_ms"] - 4000 / 30) <= 1000 / 30, s["lag"]  # and the pairing uses it


def test_a_recording_of_two_udp_streams_is_read_back_by_wisar_sync(tmp_path, calibration, panned):
    pv, pi = panned
    rec, stats = tmp_path / "rec", tmp_path / "stats.json"
    # 15 fps and a small window: on a machine shared with other jobs, a 30 fps receiver that falls
    # behind loses UDP packets, and frames lost from both recordings blur their shared motion
    out = tmp_path / "sent"
    with udp_pair_sender(as_sent(pv, out, fps=15), as_sent(pi, out, fps=15), 42820, 42821):
        res = live("--visible", "udp://127.0.0.1:42820", "--ir", "udp://127.0.0.1:42821", "--calibration",
                   str(calibration), "--duration-s", "18", "--record", str(rec), "--segment-s", "60",
                   "--ir-lag-ms", "0", "--window-size", "640x480", "--stats", str(stats), timeout=120)
    assert res.returncode == 0, res.stderr
    s = json.loads(stats.read_text())
    meta = json.loads((rec / "recording.json").read_text())
    assert meta["format"] == "wisar-live-recording/1"
    seg_v, seg_i = rec / "visible_00000.mkv", rec / "ir_00000.mkv"
    stamps = {n: np.array([[float(x) for x in row] for row in list(csv.reader(open(rec / f"{n}_stamps.csv")))[1:]])
              for n in ("visible", "ir")}
    for n, seg in (("visible", seg_v), ("ir", seg_i)):
        frames = int(cv2.VideoCapture(str(seg)).get(cv2.CAP_PROP_FRAME_COUNT))
        assert frames == len(stamps[n]) == s["recording"][n]["written"] > 120, (n, frames, len(stamps[n]))
    out = tmp_path / "sync.json"
    # the two recorded streams move together: sync (in this process) finds them
    assert main(["sync", str(seg_v), str(seg_i), "--max-offset-s", "2", "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert got["score"] >= 0.5
    # what the stamps say: IR frame 0's moment reached the visible stream 133 ms before IR frame 0
    # arrived, i.e. that long after visible frame 0 did (on the visible recording's clock)
    sv, si = stamps["visible"][:, 2], stamps["ir"][:, 2]
    expected = si[0] - 4 / 30 - sv[0]
    fps = meta["streams"]["visible"]["fps"]
    assert abs(got["offset_s"] - expected) <= 2 / fps, (got["offset_s"], expected)


def test_a_sigkill_during_recording_leaves_readable_segments(tmp_path, calibration, sent):
    vis, ir = sent
    rec = tmp_path / "rec"
    with udp_pair_sender(vis, ir, 42830, 42831):
        app = subprocess.Popen([sys.executable, "-m", "wisar.cli", "live", "--visible", "udp://127.0.0.1:42830",
                                "--ir", "udp://127.0.0.1:42831", "--calibration", str(calibration),
                                "--record", str(rec), "--segment-s", "3"],
                               env=headless_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            for _ in range(300):
                if (rec / "visible_stamps.csv").exists() and len(open(rec / "visible_stamps.csv").readlines()) > 200:
                    break
                time.sleep(0.1)
            os.kill(app.pid, signal.SIGKILL)
            app.wait(30)
        finally:
            if app.poll() is None:
                app.kill()
    time.sleep(2)  # the encoders read their pipes to the end and close their segments
    for name in ("visible", "ir"):
        rows = len(open(rec / f"{name}_stamps.csv").readlines()) - 1
        segs = sorted(rec.glob(f"{name}_*.mkv"))
        decoded = sum(int(cv2.VideoCapture(str(p)).get(cv2.CAP_PROP_FRAME_COUNT)) for p in segs)
        counted = 0
        for p in segs:  # every segment decodes from start to end
            cap = cv2.VideoCapture(str(p))
            while cap.read()[0]:
                counted += 1
        assert len(segs) >= 2 and counted >= rows - 30, (name, rows, decoded, counted)  # at most 1 s lost


@pytest.mark.skipif(not (hasattr(os, "geteuid") and os.geteuid() == 0), reason="mounting a small tmpfs needs root")
def test_a_full_disk_stops_the_recording_not_the_display(tmp_path, calibration, sent):
    vis, ir = sent
    small = Path(tempfile.mkdtemp(prefix="wisar-live-full-"))
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(small)]).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    stats = tmp_path / "stats.json"
    try:
        with udp_pair_sender(vis, ir, 42840, 42841):
            res = live("--visible", "udp://127.0.0.1:42840", "--ir", "udp://127.0.0.1:42841", "--calibration",
                       str(calibration), "--record", str(small / "rec"), "--duration-s", "12", "--ir-lag-ms", "0",
                       "--stats", str(stats), timeout=120)
    finally:
        subprocess.run(["umount", "-l", str(small)])
        os.rmdir(small)
    assert res.returncode == 0, res.stderr
    s = json.loads(stats.read_text())
    errors = [s["recording"][n]["error"] for n in ("visible", "ir")]
    assert any("disk is full" in e for e in errors), s["recording"]
    assert any("disk is full" in m for m in s["messages"])
    v = s["streams"]["visible"]
    assert v["shown"] > 100  # the display went on
    assert "recording of" in res.stdout


def test_refine_corrects_a_moved_ir_stream_while_it_plays(tmp_path, calibration):
    # the real IR clip moved by 1.5 degrees and (6, -4) px, replayed; --refine must find the move
    from stimuli.live.refine import Correction, alignment_error_px
    from tests.test_live import _moved

    vis, ir = need_m3svd()
    cap = cv2.VideoCapture(str(ir))
    moved_path = tmp_path / "ir_moved.avi"
    writer = cv2.VideoWriter(str(moved_path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
    T = None
    for _ in range(560):
        ok, frame = cap.read()
        if not ok:
            break
        moved, T = _moved(frame, 1.5, (6.0, -4.0))
        writer.write(moved)
    writer.release()
    stats = tmp_path / "stats.json"
    res = live("--visible", str(vis), "--ir", str(moved_path), "--calibration", str(calibration), "--refine",
               "--ir-lag-ms", "0", "--duration-s", "14", "--window-size", "640x480", "--stats", str(stats),
               timeout=150)
    assert res.returncode == 0, res.stderr
    ref = json.loads(stats.read_text())["refinement"]
    assert ref["enabled"] and ref["attempts"] >= 3, ref
    applied = Correction(**ref["applied"])
    W_true = np.linalg.inv(T)  # the identity calibration's W for the moved IR
    before = alignment_error_px(np.eye(3), W_true, (640, 480))
    after = alignment_error_px(np.linalg.inv(applied.matrix()), W_true, (640, 480))
    print(f"refinement live: {before:.2f} -> {after:.2f} px, {ref}")
    assert after <= 0.5 * before, (before, after, ref)
    assert "registration" in res.stdout
