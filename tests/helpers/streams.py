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


#: How the senders put a stream on the wire: MPEG-2 video (quality 3, a key frame every 10 frames, no B frames)
#: in MPEG-TS.
WIRE_CODEC = ("-c:v", "mpeg2video", "-q:v", "3", "-g", "10", "-bf", "0", "-f", "mpegts")


def as_sent(path: Path, out: Path, *, fps: float | None = None) -> Path:
    """``path`` encoded once as a sender puts it on the wire (:data:`WIRE_CODEC`; ``fps``: at this rate,
    frames dropped or repeated by ffmpeg), as a ``.ts`` file in ``out``.

    A sender given such a file copies its packets (``-c copy``) instead of encoding every frame again in
    real time: the same stream on the wire for about a tenth of the sender's CPU (0.2 instead of 1.3 CPU-s
    for 10 s of a pair), which a test's ``wisar live`` and the other tests running meanwhile get instead.
    """
    out.mkdir(parents=True, exist_ok=True)
    ts = out / f"{path.stem}{'' if fps is None else f'_{fps:g}fps'}.ts"
    ffmpeg("-i", str(path), "-an", *(["-r", f"{fps:g}"] if fps else []), *WIRE_CODEC, str(ts))
    return ts


def _wire(path: Path, scale: str | None = None, fps: float | None = None) -> list[str]:
    """The output options sending ``path``: its packets as they are for a :func:`as_sent` file, else encoded."""
    if Path(path).suffix == ".ts":
        assert scale is None and fps is None, "a .ts made by as_sent is sent as it is: scale or fps it there"
        return ["-c:v", "copy", "-f", "mpegts"]
    return (["-vf", f"scale={scale}"] if scale else []) + (["-r", f"{fps:g}"] if fps else []) + list(WIRE_CODEC)


@contextlib.contextmanager
def udp_sender(path: Path, port: int, *, loop: bool = True, scale: str | None = None) -> Iterator[subprocess.Popen]:
    """ffmpeg sending ``path`` at its own rate as MPEG-TS over UDP to 127.0.0.1:``port`` (looping); a ``.ts``
    made by :func:`as_sent` as it is, any other video encoded on the fly (:data:`WIRE_CODEC`)."""
    assert port in PORTS, f"live tests use ports {PORTS.start}-{PORTS.stop - 1}, got {port}"
    cmd = [need_ffmpeg(), "-hide_banner", "-loglevel", "error", "-re"]
    if loop:
        cmd += ["-stream_loop", "-1"]
    cmd += ["-i", str(path), "-an", *_wire(path, scale), f"udp://127.0.0.1:{port}?pkt_size=1316"]
    with _running(cmd) as proc:
        yield proc


@contextlib.contextmanager
def udp_pair_sender(vis: Path, ir: Path, port_visible: int, port_ir: int, *,
                    ir_scale: str | None = None, vis_scale: str | None = None,
                    fps: float | None = None) -> Iterator[subprocess.Popen]:
    """One ffmpeg sending both clips at their own rate to two UDP ports (looping), so the two streams
    start together as two cameras of one mount do: the IR's content lag is exactly the clips' own.
    ``fps``: send at this rate instead (frames dropped or repeated by ffmpeg). ``.ts`` files made by
    :func:`as_sent` are sent as they are (their rate and size chosen there)."""
    for port in (port_visible, port_ir):
        assert port in PORTS, f"live tests use ports {PORTS.start}-{PORTS.stop - 1}, got {port}"
    cmd = [need_ffmpeg(), "-hide_banner", "-loglevel", "error",
           "-re", "-stream_loop", "-1", "-i", str(vis), "-re", "-stream_loop", "-1", "-i", str(ir)]
    for k, (path, port, scale) in enumerate(((vis, port_visible, vis_scale), (ir, port_ir, ir_scale))):
        cmd += ["-map", f"{k}:v", *_wire(path, scale, fps), f"udp://127.0.0.1:{port}?pkt_size=1316"]
    with _running(cmd) as proc:
        yield proc
