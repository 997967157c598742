"""Benchmark (not CI): one 60 s 640x480 combined trial at real-time pacing, headless.

Measures, for the runner's presentation loop (``study.presentation.play_video``
with background decoding, fusion with flicker, the real clock):

- dropped frames,
- the SD of the flip intervals (ms),
- key-press timestamp error: a thread posts key presses into the pygame
  event queue at known times; error = logged ``t_s`` - time of posting (ms),

against a naive baseline measured in the same run: ``time.sleep(1 / fps)``
after each frame (no common start time) with keys read once per frame.

Usage::

    SDL_VIDEODRIVER=dummy python benchmarks/presentation.py [--duration-s 60] [--window 640x480] [--runs 3]

Real window (issue 10): ``--real-window`` runs in a fullscreen window on
``$DISPLAY`` (e.g. an Xvfb at 1920x1080) with the SDL x11 driver and, in the
same run, measures beside the runner the **floor**: a bare loop that only
presents prepared window-sized frames at the video's rate from one start
time. For the runner it also reports the main thread's work per frame
(fetching the ready frame and drawing it, i.e. everything but the present
call and the wait), and key times against ``xdotool key`` send times for
the SDL source and, with ``--keyboard ptb``, the psychtoolbox queue. With
``--floor-keys`` the floor's window gets the same key presses (the X server
and the sending thread then do the same work in both)::

    DISPLAY=:91 python benchmarks/presentation.py --real-window --duration-s 10 --runs 3 [--keyboard ptb]

The floor waits with the runner's own ``study.presentation.wait_for``, so
the two differ only in what the runner does besides waiting and presenting.
Each result also gives the present call's duration (``flip_call_ms_*``) and,
for the runner, how often the loop found no composed frame ready
(``decoder_behind_polls``), which tells a slow X server from slow workers.
``--variant OPTS`` (repeatable) measures several runner variants beside one
floor per run: FrameSource options (``ahead=36``), ``prepared=1`` (the
runner's loop on composed frames from memory, no worker threads) or
``oldwait=1`` (the wait as it was before: a 0.2 ms spin at every poll), ``batch=1``
(the worker threads under ``SCHED_BATCH``), ``reserve_cpu=0`` (the worker threads free to use every
CPU, as before) or ``switch_us=N`` (the interpreter's GIL switch interval during the video)::

    DISPLAY=:91 python benchmarks/presentation.py --real-window --duration-s 10 --runs 3 --keyboard ptb \
        --variant ahead=12 --variant oldwait=1

The 60 s video pair is made once (in --work, default /tmp/wisar-bench-presentation)
by rendering one synthetic flyover of 10 s (``stimuli.synthetic.flyover``)
and writing it 6 times over, so decoding and fusion costs are those of
real synthetic stimuli.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import sys
import threading
import time
from pathlib import Path

if "--real-window" in sys.argv:
    os.environ["SDL_VIDEODRIVER"] = "x11"
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402


def make_video(work: Path, duration_s: float) -> tuple[Path, Path, float, int, Path]:
    """A visible + IR pair of ``duration_s`` seconds and its calibration (cached in ``work``)."""
    from stimuli.synthetic.flyover import DEFAULT_PLANS, render_video_files
    from stimuli.video import VideoWriter, iter_frames

    work.mkdir(parents=True, exist_ok=True)
    vis_out, ir_out = work / f"bench_{duration_s:g}s_visible.mp4", work / f"bench_{duration_s:g}s_ir.mp4"
    cal = work / "calibration.json"
    if not cal.exists():
        from wisar_common.formats.calibration import save_calibration
        from stimuli.synthetic.flyover import calibration_from_mount

        save_calibration(calibration_from_mount(), cal)  # the true mount of the synthetic videos
    if not (vis_out.exists() and ir_out.exists()):
        src = work / "src"
        src.mkdir(exist_ok=True)
        entry = render_video_files(DEFAULT_PLANS[0], src, seed=1, duration_s=10.0)["entry"]
        vis = list(iter_frames(src / entry["visible"]))
        ir = list(iter_frames(src / entry["ir"]))
        fps = float(entry["fps"])
        n = int(round(duration_s * fps))
        with VideoWriter(vis_out, fps=fps, size=(vis[0].shape[1], vis[0].shape[0])) as wv, \
                VideoWriter(ir_out, fps=fps, size=(ir[0].shape[1], ir[0].shape[0])) as wi:
            for i in range(n):
                j = i % (2 * len(vis) - 2)  # play forwards then backwards: no jump at the seam
                j = j if j < len(vis) else 2 * len(vis) - 2 - j
                wv.write(vis[j])
                wi.write(ir[j])
    from stimuli.video import video_info

    info = video_info(vis_out)
    return vis_out, ir_out, info.fps, info.frames, cal


def make_big_video(work: Path, duration_s: float) -> tuple[Path, Path, float, int, Path]:
    """The drone-camera case: the synthetic pair rescaled to a 1920x1080 visible + 640x512 IR pair.

    The calibration is the true mount's with each camera matrix scaled by the
    same factors (``K' = diag(sx, sy, 1) K``; W = K_vis R K_ir^-1 rebuilt), so
    fusion works as for a real pair of those sizes. Decoding, fusion and
    composition costs are those of real 1080p frames.
    """
    import cv2

    from wisar_common.formats.calibration import CameraCalibration, load_calibration, save_calibration
    from stimuli.video import VideoWriter, iter_frames

    vis, ir, fps, n, cal = make_video(work, duration_s)
    big_vis, big_ir, big_cal = (work / f"big_{duration_s:g}s_visible.mp4", work / f"big_{duration_s:g}s_ir.mp4",
                                work / "calibration_big.json")
    if not (big_vis.exists() and big_ir.exists() and big_cal.exists()):
        c = load_calibration(cal)

        def scaled(cam, size):
            sx, sy = size[0] / cam.image_size[0], size[1] / cam.image_size[1]
            return CameraCalibration(image_size=tuple(size), K=np.diag([sx, sy, 1.0]) @ np.asarray(cam.K),
                                     dist=np.asarray(cam.dist).copy(), rms_px=cam.rms_px)

        v2, i2 = scaled(c.visible, (1920, 1080)), scaled(c.ir, (640, 512))
        W = v2.K @ np.asarray(c.R_ir_to_visible) @ np.linalg.inv(i2.K)
        save_calibration(type(c)(visible=v2, ir=i2, R_ir_to_visible=np.asarray(c.R_ir_to_visible), W_ir_to_visible=W,
                                 rig={}, pairs=[], extra={"source": "benchmark: true mount rescaled"}), big_cal)
        with VideoWriter(big_vis, fps=fps, size=(1920, 1080)) as wv:
            for f in iter_frames(vis):
                wv.write(cv2.resize(f, (1920, 1080), interpolation=cv2.INTER_LINEAR))
        with VideoWriter(big_ir, fps=fps, size=(640, 512)) as wi:
            for f in iter_frames(ir):
                wi.write(cv2.resize(f, (640, 512), interpolation=cv2.INTER_LINEAR))
    return big_vis, big_ir, fps, n, big_cal


class _KeyPoster(threading.Thread):
    """Posts a key press into the pygame queue every ``every_s`` (jittered), recording when."""

    def __init__(self, display, clock, *, start_s: float, end_s: float, every_s: float = 0.37) -> None:
        super().__init__(daemon=True)
        self.display, self.clock = display, clock
        self.start_s, self.end_s, self.every_s = start_s, end_s, every_s
        self.posted: list[float] = []

    def run(self) -> None:
        rng = np.random.default_rng(0)
        t = self.start_s
        while t < self.end_s:
            self.clock.sleep_until(t)
            self.posted.append(self.clock.now())
            self.display.post_key("z", "z")
            t += self.every_s * (0.5 + rng.random())


def run_ours(display, vis: Path, ir: Path, fps: float, n: int, cal: Path) -> dict:
    from wisar_common.formats.calibration import load_calibration
    from stimuli.fusion import Flicker, FramePipeline
    from study.agents import KeyboardSource
    from study.clock import RealClock
    from study.display import scale_to_window
    from study.presentation import FrameSource, flip_stats, play_video

    pipe = FramePipeline(load_calibration(cal), threshold=150, alpha=0.5, hue_deg=300.0)
    flicker = Flicker(0.5, 0.5)
    size = display.size
    frames = FrameSource(vis, ir, n_frames=n, compose=lambda i, v, r: scale_to_window(
        pipe.fused(v, r) if flicker.shows_overlay(i / fps) else v, size))
    clock = RealClock()
    display.poll_keys(0.0)
    poster = _KeyPoster(display, clock, start_s=clock.now() + 0.5, end_s=clock.now() + n / fps - 0.5)
    rows: list[dict] = []
    poster.start()
    try:
        res = play_video(display=display, clock=clock, keys=KeyboardSource(display), frames=frames, fps=fps,
                         n_frames=n, log=rows.append)
    finally:
        frames.close()
    poster.join()
    logged = [r["t_s"] for r in rows if r["event"] == "key"]
    err = [1e3 * (a - b) for a, b in zip(logged, poster.posted)]
    out = flip_stats(res, fps=fps)
    out.update(keys_posted=len(poster.posted), keys_logged=len(logged),
               key_error_median_ms=statistics.median(err), key_error_max_ms=max(err))
    return out


def run_baseline(display, vis: Path, ir: Path, fps: float, n: int, cal: Path) -> dict:
    """Naive loop: decode+fuse, draw, flip, ``time.sleep(1/fps)``; keys read once per frame."""
    import cv2

    from wisar_common.formats.calibration import load_calibration
    from stimuli.fusion import Flicker, FramePipeline
    from study.clock import RealClock
    from study.display import scale_to_window

    pipe = FramePipeline(load_calibration(cal), threshold=150, alpha=0.5, hue_deg=300.0)
    flicker = Flicker(0.5, 0.5)
    cv, ci = cv2.VideoCapture(str(vis)), cv2.VideoCapture(str(ir))
    clock = RealClock()
    display.poll_keys(0.0)
    poster = _KeyPoster(display, clock, start_s=clock.now() + 0.5, end_s=clock.now() + n / fps - 0.5)
    poster.start()
    flips, logged = [], []
    for i in range(n):
        ok1, v = cv.read()
        ok2, r = ci.read()
        if not (ok1 and ok2):
            break
        r = cv2.cvtColor(r, cv2.COLOR_BGR2GRAY)
        frame = scale_to_window(pipe.fused(v, r) if flicker.shows_overlay(i / fps) else v, display.size)
        logged += [k.t_s for k in display.poll_keys(clock.now())]
        display.draw_frame(frame)
        display.flip()
        flips.append(clock.now())
        time.sleep(1.0 / fps)
    poster.join()
    logged += [k.t_s for k in display.poll_keys(clock.now())]
    cv.release()
    ci.release()
    iv = np.diff(flips) * 1e3
    drift = (flips[-1] - flips[0]) - (len(flips) - 1) / fps
    err = [1e3 * (a - b) for a, b in zip(logged, poster.posted)]
    return {"frames_shown": len(flips), "interval_mean_ms": float(iv.mean()), "interval_sd_ms": float(iv.std(ddof=1)),
            "interval_max_ms": float(iv.max()), "drift_ms": 1e3 * drift,
            "key_error_median_ms": statistics.median(err), "key_error_max_ms": max(err)}


class _XdoPoster(threading.Thread):
    """Sends 'z' through one ``xdotool -`` about every ``every_s``: perf_counter before sending, and after the
    X server has it (the answer of the next command, ``getmouselocation``, a round trip)."""

    def __init__(self, *, duration_s: float, every_s: float = 0.37, started: threading.Event | None = None) -> None:
        super().__init__(daemon=True)
        self.duration_s, self.every_s = duration_s, every_s
        self.started = started  # sending begins when this is set (the video's first flip), so no key hits the pre-roll
        self.sent: list[tuple[float, float]] = []

    def run(self) -> None:
        import subprocess

        rng = np.random.default_rng(0)
        xdo = subprocess.Popen(["xdotool", "-"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        xdo.stdin.write("getmouselocation\n")
        xdo.stdin.flush()
        xdo.stdout.readline()
        if self.started is not None:
            self.started.wait(timeout=5.0)
        t_end = time.perf_counter() + self.duration_s
        time.sleep(0.5)
        while time.perf_counter() < t_end - 0.5:
            before = time.perf_counter()
            xdo.stdin.write("key --delay 0 z\ngetmouselocation\n")
            xdo.stdin.flush()
            xdo.stdout.readline()
            self.sent.append((before, time.perf_counter()))
            time.sleep(self.every_s * (0.5 + rng.random()))
        xdo.stdin.close()
        xdo.wait()


def _time_flips(display) -> list:
    """Wrap ``display.flip`` (an instance attribute; ``del display.flip`` undoes it): durations in ms."""
    real = type(display).flip.__get__(display)
    out: list[float] = []

    def flip():
        t0 = time.perf_counter()
        real()
        out.append(1e3 * (time.perf_counter() - t0))

    display.flip = flip
    return out


def _flip_call_stats(flip_ms: list, res=None, fps: float | None = None) -> dict:
    """The present call's duration and, given the playback, how late the loop reached it (ms).

    A flip's lateness is the wake-up's (``wake_late``: the loop reaching the present call after the
    frame's time) plus the present call's own duration, so the two tell a late wake-up (CPU, GIL)
    from a slow X server.
    """
    out = {"flip_call_ms_median": statistics.median(flip_ms), "flip_call_ms_p90": float(np.percentile(flip_ms, 90)),
           "flip_call_ms_p99": float(np.percentile(flip_ms, 99))}
    if res is not None and len(res.flips) == len(flip_ms):
        wake = [1e3 * (t - res.start_s - i / fps) - d for (i, t), d in zip(res.flips[1:], flip_ms[1:])]
        out.update(wake_late_ms_median=statistics.median(wake), wake_late_ms_p99=float(np.percentile(wake, 99)))
    return out


def run_floor(display, frames: list, fps: float, n: int, *, keys: bool = False) -> dict:
    """The bare loop: prepared pygame Surfaces, blit + flip at ``start + i / fps``; nothing else.

    It waits with the runner's own wait (``study.presentation.wait_for``, polling nothing), so the two
    differ only in what the runner does besides waiting and presenting. With ``keys`` the same
    ``xdotool`` key presses as the runner gets are sent to the window meanwhile (the X server and the
    sending thread then do the same work as in the runner's run; the loop reads none of them).
    """
    from study.clock import RealClock
    from study.presentation import PlaybackResult, flip_stats, wait_for

    clock = RealClock()
    surf = display.surface
    res = PlaybackResult()
    flip_ms = _time_flips(display)
    poster = None
    if keys:
        started = threading.Event()
        poster = _XdoPoster(duration_s=n / fps, started=started)
        poster.start()
    surf.blit(frames[0], (0, 0))
    display.flip()
    res.start_s = clock.now()
    if poster is not None:
        started.set()
    res.flips.append((0, res.start_s))
    res.frames_shown = 1
    i = 1
    while i < n:
        now = clock.now()
        due = int((now - res.start_s) * fps)
        if due > i:  # the same skip rule as the runner, so drops are comparable
            res.frames_dropped += due - i
            i = due
            if i >= n:
                break
        surf.blit(frames[i % len(frames)], (0, 0))
        wait_for(clock, res.start_s + i / fps, poll=lambda now: True)
        display.flip()
        res.flips.append((i, clock.now()))
        res.frames_shown += 1
        i += 1
    del display.flip
    if poster is not None:
        poster.join()
        display.poll_keys(clock.now())  # the presses the bare loop did not read
    out = flip_stats(res, fps=fps)
    out.update(_flip_call_stats(flip_ms, res, fps))
    return out


def _old_wait_for(clock, target_s, *, poll, poll_interval_s=0.0005, next_due_s=lambda: None) -> bool:
    """The runner's wait before this benchmark's round of fixes: every 0.5 ms poll step went through
    ``clock.sleep_until``, which spins its last 0.2 ms (for comparison only)."""
    while True:
        now = clock.now()
        if now >= target_s:
            return True
        if not poll(now):
            return False
        clock.sleep_until(min(target_s, now + poll_interval_s))


_COMPOSED: dict = {}


def _composed_frames(display, vis: Path, ir: Path, fps: float, cal: Path, count: int = 60) -> list:
    """The first ``count`` frames as the runner composes them (combined, fit to the video area), cached."""
    import cv2

    from wisar_common.formats.calibration import load_calibration
    from stimuli.fusion import Flicker, FramePipeline
    from stimuli.video import iter_frames
    from study.session import frame_composer

    if vis not in _COMPOSED:
        pipe = FramePipeline(load_calibration(cal), threshold=150, alpha=0.5, hue_deg=300.0)
        compose = frame_composer("combined", pipe, Flicker(0.5, 0.5), fps=fps, size=display.video_area,
                                 fit_only=True)
        out = []
        for i, (v, r) in enumerate(zip(iter_frames(vis), iter_frames(ir))):
            if i >= count:
                break
            out.append(compose(i, v, cv2.cvtColor(r, cv2.COLOR_BGR2GRAY) if r.ndim == 3 else r))
        _COMPOSED[vis] = out
    return _COMPOSED[vis]


class _PreparedFrames:
    """A FrameSource stand-in serving composed frames from memory (the presentation loop without workers)."""

    def __init__(self, frames: list, n: int) -> None:
        self._frames, self._n = frames, n

    def get(self, index: int):
        return self._frames[index % len(self._frames)] if index < self._n else None

    def ready(self) -> bool:
        return True

    def filled(self) -> bool:
        return True

    def skip_to(self, index: int) -> None:
        pass

    def close(self) -> None:
        pass


def run_runner_real(display, vis: Path, ir: Path, fps: float, n: int, cal: Path, *, keyboard: str,
                    source_options: dict | None = None) -> dict:
    """The session's own combined display (fit to the video area) in the real window, keys from xdotool.

    ``source_options`` go to :class:`study.presentation.FrameSource` (a variant: ``ahead``, ``reserve_cpu``),
    except the benchmark's own ``oldwait``, ``prepared``, ``batch`` and ``switch_us`` (module docstring).
    """
    from wisar_common.formats.calibration import load_calibration
    from stimuli.fusion import Flicker, FramePipeline
    from study.clock import RealClock
    from study.presentation import FrameSource, flip_stats, play_video
    from study.ptb_keyboard import open_keyboard
    from study.composer import frame_composer

    options = dict(source_options or {})
    import study.presentation as presentation

    cv2.setNumThreads(_CV2_THREADS)  # a reserve_cpu=1 run before left OpenCV at one thread per worker CPU

    real_wait = presentation.wait_for
    if options.pop("oldwait", 0):  # the wait this loop had before: clock.sleep_until (and its spin) at every poll
        presentation.wait_for = _old_wait_for
    switch_us = options.pop("switch_us", 0)  # trial: the interpreter's GIL switch interval during the video
    old_switch = sys.getswitchinterval()
    if switch_us:
        sys.setswitchinterval(switch_us * 1e-6)
    if options.pop("prepared", 0):  # the runner's loop alone: composed frames ready in memory, no worker threads
        frames = _PreparedFrames(_composed_frames(display, vis, ir, fps, cal), n)
    else:
        pipe = FramePipeline(load_calibration(cal), threshold=150, alpha=0.5, hue_deg=300.0)
        batch = options.pop("batch", 0)
        real_runs = FrameSource._run, FrameSource._run_compose
        if batch:  # trial: the worker threads under SCHED_BATCH (no wake-up preemption; same weight, so no inversion)
            def batched(run):
                def wrapper(self):
                    os.sched_setscheduler(threading.get_native_id(), os.SCHED_BATCH, os.sched_param(0))
                    return run(self)
                return wrapper
            FrameSource._run, FrameSource._run_compose = batched(real_runs[0]), batched(real_runs[1])
        try:
            frames = FrameSource(vis, ir, n_frames=n, compose=frame_composer(
                "combined", pipe, Flicker(0.5, 0.5), fps=fps, size=display.video_area, fit_only=True), **options)
        finally:
            FrameSource._run, FrameSource._run_compose = real_runs
    clock = RealClock()
    source = open_keyboard(keyboard, display, clock)
    work: list[float] = []
    real_draw, real_get = display.draw_frame, frames.get

    def draw(frame, **kw):  # main-thread work per frame: fetch + draw (not the present call, not the wait)
        t0 = time.perf_counter()
        real_draw(frame, **kw)
        work.append(time.perf_counter() - t0)

    def get(i):
        t0 = time.perf_counter()
        f = real_get(i)
        work.append(-(time.perf_counter() - t0))  # negative: a fetch, added to the next draw below
        return f

    behind = [0, 0.0]  # passes that found no frame ready, and the time from the first such pass to the fetch
    real_ready = getattr(frames, "ready", None)

    def ready():
        r = real_ready()
        if not r:
            behind[0] += 1
        return r

    if real_ready is not None:
        frames.ready = ready
    display.draw_frame, frames.get = draw, get
    flip_ms = _time_flips(display)
    source.poll(clock.now())
    started = threading.Event()
    poster = _XdoPoster(duration_s=n / fps, started=started)
    rows: list[dict] = []
    poster.start()
    gc_pauses: list[tuple[int, float]] = []  # (generation, ms) of each garbage collection during the video
    gc_t0 = [0.0]

    def on_gc(phase, info):
        if phase == "start":
            gc_t0[0] = time.perf_counter()
        else:
            gc_pauses.append((info["generation"], 1e3 * (time.perf_counter() - gc_t0[0])))

    gc.callbacks.append(on_gc)
    try:
        res = play_video(display=display, clock=clock, keys=source, frames=frames, fps=fps, n_frames=n,
                         log=rows.append, on_start=lambda t: started.set())
    finally:
        gc.callbacks.remove(on_gc)
        presentation.wait_for = real_wait
        sys.setswitchinterval(old_switch)
        frames.close()
        display.draw_frame = real_draw
        del display.flip
        getattr(source, "close", lambda: None)()
    poster.join()
    per_frame, pending = [], 0.0
    for w in work:
        if w < 0:
            pending += -w
        else:
            per_frame.append(1e3 * (w + pending))
            pending = 0.0
    keys = [r for r in rows if r["event"] == "key"]
    origin = clock._origin
    err = [1e3 * (r["t_s"] + origin - b) for r, (b, _) in zip(keys, poster.sent)]
    out = flip_stats(res, fps=fps)
    out.update(keyboard=getattr(source, "keyboard", keyboard), keys_sent=len(poster.sent), keys_logged=len(keys),
               keys_discarded=sum(r["event"] == "key_discarded" for r in rows),
               key_error_median_ms=statistics.median(err) if err else float("nan"),
               key_error_p99_ms=float(np.percentile(err, 99)) if err else float("nan"),
               main_thread_ms_median=statistics.median(per_frame[1:]),
               main_thread_ms_p99=float(np.percentile(per_frame[1:], 99)),
               gc_collections=len(gc_pauses), gc_pause_ms_max=max((ms for _, ms in gc_pauses), default=0.0),
               decoder_behind_polls=behind[0], skipped_unseen=getattr(frames, "skipped", 0),
               **_flip_call_stats(flip_ms, res, fps))
    return out


#: OpenCV's thread count as the process started (restored before each runner variant)
_CV2_THREADS = cv2.getNumThreads()


def _variant_options(text: str) -> dict:
    """``"ahead=24,batch=1"`` -> FrameSource (and benchmark) options (integers where they are digits)."""
    out = {}
    for part in filter(None, text.split(",")):
        key, _, value = part.partition("=")
        value = value.strip()
        out[key.strip()] = int(value) if value.lstrip("-").isdigit() else value
    return out


def main_real(args) -> int:
    import pygame

    from study.display import Display, scale_to_window
    from stimuli.video import iter_frames

    vis, ir, fps, n, cal = (make_big_video if args.big else make_video)(Path(args.work), args.duration_s)
    display = Display(fullscreen=True)
    prepared = []
    for j, f in enumerate(iter_frames(vis)):
        if j >= 60:
            break
        img = scale_to_window(f, display.size)
        prepared.append(pygame.image.frombuffer(img.tobytes(), display.size, "BGR").convert())
    variants = {("runner" if len(args.variant) <= 1 else f"runner[{v}]"): _variant_options(v)
                for v in (args.variant or [""])}
    results = {"floor": [], **{name: [] for name in variants}}
    loads = []
    try:
        for k in range(args.runs):
            loads.append(open("/proc/loadavg").read().split()[0])
            results["floor"].append(run_floor(display, prepared, fps, n, keys=args.floor_keys))
            print("floor", k + 1, json.dumps(results["floor"][-1]), file=sys.stderr)
            for name, options in variants.items():
                results[name].append(run_runner_real(display, vis, ir, fps, n, cal, keyboard=args.keyboard,
                                                     source_options=options))
                print(name, k + 1, json.dumps(results[name][-1]), file=sys.stderr)
    finally:
        display.close()
    summary = {"video": {"frames": n, "fps": fps, "window": list(display.size), "driver": display.driver,
                         "pair": "1920x1080 + 640x512" if args.big else "640x480 + 640x480"},
               "runs": args.runs, "loadavg_1min_at_each_run": loads}
    for name, rs in results.items():
        summary[name] = {key: (statistics.median(r[key] for r in rs) if isinstance(rs[0][key], (int, float))
                               else rs[0][key]) for key in rs[0]}
    f = summary["floor"]
    for name in variants:
        r = summary[name]
        summary[f"ratio_{name}_over_floor"] = {k: r[k] / max(f[k], 1e-9) for k in ("interval_sd_ms", "late_median_ms")}
    print(json.dumps(summary, indent=2))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--window", default="640x480")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--work", default="/tmp/wisar-bench-presentation")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--real-window", action="store_true", help="fullscreen on $DISPLAY; the bare-loop floor beside")
    ap.add_argument("--keyboard", default="sdl", choices=("sdl", "ptb"), help="with --real-window")
    ap.add_argument("--big", action="store_true", help="with --real-window: a 1920x1080 + 640x512 pair")
    ap.add_argument("--floor-keys", action="store_true",
                    help="with --real-window: the floor's window gets the runner's xdotool key presses too")
    ap.add_argument("--variant", action="append", default=[],
                    help="with --real-window: FrameSource options of one runner variant, e.g. ahead=24 "
                         "(or prepared=1: composed frames from memory, no workers; oldwait=1: the old spinning wait; "
                         "batch=1: worker threads under SCHED_BATCH); "
                         "repeat to measure several variants beside the one floor in each run")
    args = ap.parse_args()
    if args.real_window:
        return main_real(args)
    from study.display import Display

    vis, ir, fps, n, cal = make_video(Path(args.work), args.duration_s)
    w, h = (int(x) for x in args.window.split("x"))
    display = Display(size=(w, h))
    results = {"ours": [], "baseline": []}
    try:
        for k in range(args.runs):
            results["ours"].append(run_ours(display, vis, ir, fps, n, cal))
            print("ours", k + 1, json.dumps(results["ours"][-1]), file=sys.stderr)
            if not args.no_baseline:
                results["baseline"].append(run_baseline(display, vis, ir, fps, n, cal))
                print("baseline", k + 1, json.dumps(results["baseline"][-1]), file=sys.stderr)
    finally:
        display.close()
    summary = {"video": {"frames": n, "fps": fps, "window": [w, h], "driver": os.environ.get("SDL_VIDEODRIVER")},
               "runs": args.runs}
    for name, rs in results.items():
        if rs:
            summary[name] = {key: statistics.median(r[key] for r in rs) for key in rs[0]}
    if results["baseline"]:
        o, b = summary["ours"], summary["baseline"]
        summary["ratio_baseline_over_ours"] = {
            "interval_sd": b["interval_sd_ms"] / max(o["interval_sd_ms"], 1e-9),
            "key_error_median": b["key_error_median_ms"] / max(o["key_error_median_ms"], 1e-9)}
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
