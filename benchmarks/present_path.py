"""Benchmark (not CI): the cost of presenting one 1920x1080 frame in a real window, by present path.

``flip``: frame -> pygame Surface (``frombuffer``), blit to the display
surface, ``pygame.display.flip``, as ``study.display.Display`` does it, with
``SDL_FRAMEBUFFER_ACCELERATION=0`` (Display's default: the window surface
is X11 shared memory).
``flip-gl``: the same with ``SDL_FRAMEBUFFER_ACCELERATION=1`` (SDL 2's own
default on X11: the window surface is a texture of an OpenGL renderer; with
no GPU, as under Xvfb, Mesa's software rasteriser).
``renderer``: the frame uploaded to a streaming ``pygame._sdl2.video``
Texture, drawn and presented (on the GPU where there is one; here the
renderer SDL picks, software GL).

Reports the main thread's work before the present call and the present call
itself (median and p90 of 120 frames, one frame every 20 ms), and the CPU
time the X server spent per frame (from /proc, when its PID is given with
``--xserver-pid``).

Usage (one process per mode, fullscreen on $DISPLAY)::

    DISPLAY=:91 python benchmarks/present_path.py flip [--xserver-pid PID]
    DISPLAY=:91 python benchmarks/present_path.py flip-gl
    DISPLAY=:91 python benchmarks/present_path.py renderer
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np


def _cpu_s(pid: int | None) -> float:
    if pid is None:
        return float("nan")
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", choices=("flip", "flip-gl", "renderer"))
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--xserver-pid", type=int, default=None)
    args = ap.parse_args()
    os.environ["SDL_VIDEODRIVER"] = "x11"
    os.environ["SDL_FRAMEBUFFER_ACCELERATION"] = "1" if args.mode == "flip-gl" else "0"
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame
    from pygame._sdl2 import video

    pygame.display.init()
    w, h = 1920, 1080
    frames = [np.ascontiguousarray(np.random.default_rng(i).integers(0, 255, (h, w, 3), dtype=np.uint8))
              for i in range(4)]
    upload, present = [], []
    if args.mode == "renderer":
        win = video.Window("present_path", size=(w, h), fullscreen=True)
        ren = video.Renderer(win, accelerated=-1, vsync=False)
        tex = video.Texture(ren, (w, h), streaming=True)
    else:
        surf = pygame.display.set_mode((w, h), pygame.FULLSCREEN)
    x0 = _cpu_s(args.xserver_pid)
    for i in range(args.frames):
        t0 = time.perf_counter()
        s = pygame.image.frombuffer(frames[i % 4].data, (w, h), "BGR")
        if args.mode == "renderer":
            tex.update(s)
            ren.clear()
            tex.draw()
        else:
            surf.blit(s, (0, 0))
        t1 = time.perf_counter()
        if args.mode == "renderer":
            ren.present()
        else:
            pygame.display.flip()
        t2 = time.perf_counter()
        pygame.event.pump()
        upload.append(t1 - t0)
        present.append(t2 - t1)
        time.sleep(0.02)
    x_ms = 1e3 * (_cpu_s(args.xserver_pid) - x0) / args.frames
    print(f"{args.mode}: upload+draw ms {1e3 * statistics.median(upload):.2f} (p90 "
          f"{1e3 * np.percentile(upload, 90):.2f}), present ms {1e3 * statistics.median(present):.2f} (p90 "
          f"{1e3 * np.percentile(present, 90):.2f}), X server CPU ms per frame {x_ms:.2f}; "
          f"median of {args.frames}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
