"""Live streams for the ``wisar live`` tests: ffmpeg sending real clips over UDP on 127.0.0.1, and
real registered pairs made to move (a known camera pan) and to lag (a known number of frames).

Ports: 42800-42899 only (the range this project's live tests own on a shared machine).
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
from pathlib import Path
from typing import Iterator

import pytest

M3SVD = Path(__file__).resolve().parents[2].parent / "shared" / "real" / "video" / "m3svd"
PORTS = range(42800, 42900)
#: A shaky pan over a 576x432 window of a 640x480 clip (a slow sway plus per-frame jitter, as a
#: hand-held or wind-shaken camera), scaled back to 640x480: shared motion for the lag estimate.
PAN = ("crop=576:432:x='32+20*sin(2*PI*t*0.37)+10*random(0)':y='24+14*sin(2*PI*t*0.53+1)+10*random(1)',"
       "scale=640:480")


def need_m3svd(clip: str = "0113_1714") -> tuple[Path, Path]:
    """(visible, IR) of an M3SVD clip, or skip the test saying why."""
    vis, ir = M3SVD / "visible" / f"{clip}.mp4", M3SVD / "infrared" / f"{clip}.mp4"
    if not (vis.is_file() and ir.is_file()):
        pytest.skip(f"the real M3SVD clips are not at {M3SVD} (../shared/real is absent)")
    return vis, ir


def need_ffmpeg() -> str:
    exe = shutil.which("ffmpeg")
    if exe is None:
        pytest.skip("ffmpeg is not installed")
    return exe


def ffmpeg(*args: str) -> None:
    subprocess.run([need_ffmpeg(), "-hide_banner", "-loglevel", "error", "-y", *args], check=True, timeout=300)


def panned_pair(vis: Path, ir: Path, out: Path, *, ir_delay_frames: int = 0, size: str = "640x480") -> tuple[Path, Path]:
    """The clip pair under one shaky pan (:data:`PAN`), the IR ``ir_delay_frames`` late (its first frame
    repeated), both cut to the visible clip's frame count; mpeg4 files in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    w, h = size.split("x")
    pan = PAN.replace("scale=640:480", f"scale={w}:{h}")
    pv, pi = out / f"pan_visible_{size}.mp4", out / f"pan_ir_{size}_lag{ir_delay_frames}.mp4"
    import cv2

    frames = int(cv2.VideoCapture(str(vis)).get(cv2.CAP_PROP_FRAME_COUNT))
    ffmpeg("-i", str(vis), "-vf", pan, "-frames:v", str(frames), "-c:v", "mpeg4", "-q:v", "2", str(pv))
    delay = f",tpad=start={ir_delay_frames}:start_mode=clone" if ir_delay_frames else ""
    ffmpeg("-i", str(ir), "-vf", pan + delay, "-frames:v", str(frames), "-c:v", "mpeg4", "-q:v", "2", str(pi))
    return pv, pi


@contextlib.contextmanager
def _running(cmd: list[str]) -> Iterator[subprocess.Popen]:
    """A quiet process for the duration of the block, terminated (then killed) after it."""
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)


@contextlib.contextmanager
def udp_sender(path: Path, port: int, *, loop: bool = True, scale: str | None = None) -> Iterator[subprocess.Popen]:
    """ffmpeg sending ``path`` at its own rate as MPEG-TS over UDP to 127.0.0.1:``port`` (looping)."""
    assert port in PORTS, f"live tests use ports {PORTS.start}-{PORTS.stop - 1}, got {port}"
    cmd = [need_ffmpeg(), "-hide_banner", "-loglevel", "error", "-re"]
    if loop:
        cmd += ["-stream_loop", "-1"]
    cmd += ["-i", str(path), "-an"]
    if scale:
        cmd += ["-vf", f"scale={scale}"]
    cmd += ["-c:v", "mpeg2video", "-q:v", "3", "-g", "10", "-bf", "0", "-f", "mpegts",
            f"udp://127.0.0.1:{port}?pkt_size=1316"]
    with _running(cmd) as proc:
        yield proc


@contextlib.contextmanager
def udp_pair_sender(vis: Path, ir: Path, port_visible: int, port_ir: int, *,
                    ir_scale: str | None = None, vis_scale: str | None = None,
                    fps: float | None = None) -> Iterator[subprocess.Popen]:
    """One ffmpeg sending both clips at their own rate to two UDP ports (looping), so the two streams
    start together as two cameras of one mount do: the IR's content lag is exactly the clips' own.
    ``fps``: send at this rate instead (frames dropped or repeated by ffmpeg)."""
    for port in (port_visible, port_ir):
        assert port in PORTS, f"live tests use ports {PORTS.start}-{PORTS.stop - 1}, got {port}"
    cmd = [need_ffmpeg(), "-hide_banner", "-loglevel", "error",
           "-re", "-stream_loop", "-1", "-i", str(vis), "-re", "-stream_loop", "-1", "-i", str(ir)]
    for k, (port, scale) in enumerate(((port_visible, vis_scale), (port_ir, ir_scale))):
        cmd += ["-map", f"{k}:v"] + (["-vf", f"scale={scale}"] if scale else []) + (
            ["-r", f"{fps:g}"] if fps else []) + [
            "-c:v", "mpeg2video", "-q:v", "3", "-g", "10", "-bf", "0", "-f", "mpegts",
            f"udp://127.0.0.1:{port}?pkt_size=1316"]
    with _running(cmd) as proc:
        yield proc
