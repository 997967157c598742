"""Speed of ``wisar sync`` per 60 s pair and of a frame step in ``wisar annotate`` at 1920x1080; not run in CI.

    SDL_VIDEODRIVER=dummy python benchmarks/annotate_sync.py [--runs 3]

sync: for the fps pairs 30/30, 30/9 and 25/30, a 60 s rendered pair
(visible 640x480 mp4, IR 320x240 FFV1; tests/helpers/footage.py) is written, then
timed: ``sync_files`` (decode + phase correlation of every frame of both +
the correlation), against the baseline of only decoding both files
(``count_frames``, which grabs every frame) in the same run.

annotate: a 1920x1080 visible (mp4v) + 640x512 IR (FFV1) pair of 240
frames, a 1280x720 window (the SDL driver the environment gives; dummy by
default): the time from a Right / Left key event to the frame drawn and
flipped (``handle`` + ``render``), stepping forward through new frames and
back through the cache, and a jump (G nnn Enter) to frames not in the cache;
baseline: decoding one frame pair with ``cv2.VideoCapture.read``, and the
window without its read-ahead thread (``READ_AHEAD = 0``). "every 40 ms"
paces the steps like a held arrow key (the window's key repeat); "back-to-
back" sends the next step as soon as the last one is drawn.

``--pairs m3svd`` (the M3SVD clips of ../shared/real) or ``--pairs VIS,IR[,CALIBRATION]`` (repeatable)
times instead ``sync_files`` with every cue on recorded pairs, against decoding both files alone in two
threads (``iter_frames``, as sync reads them), interleaved run by run.

Medians of ``--runs`` runs; the 1-minute load average is printed with each.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from tests.helpers.footage import Camera, Flyover, Path2D, make_texture, write_video  # noqa: E402


def load() -> str:
    return open("/proc/loadavg").read().split()[0]


def bench_sync(tmp: Path, runs: int) -> None:
    from stimuli.sync import sync_files
    from stimuli.video import count_frames

    fly = Flyover(make_texture(seed=0), Path2D(seed=0))
    for fv, fi, off in ((30, 30, 7.3), (30, 9, -9.6), (25, 30, 3.05)):
        vis = Camera((640, 480), 1.0, start_s=12.0, fps=fv)
        ir = Camera((320, 240), 2.2, 3.0, start_s=12.0 + off, fps=fi, ir=True)
        pv, pi = tmp / f"v{fv}_{fi}.mp4", tmp / f"i{fv}_{fi}.mkv"
        write_video(pv, fly.frames(vis, 60 * fv), fps=fv, size=vis.size)
        write_video(pi, fly.frames(ir, 60 * fi), fps=fi, size=ir.size, colour=False)
        ts, tb, errs, loads, cpu = [], [], [], [], []
        for _ in range(runs):
            t0 = time.perf_counter()
            count_frames(pv), count_frames(pi)
            tb.append(time.perf_counter() - t0)
            t0, c0 = time.perf_counter(), time.process_time()
            r = sync_files(pv, pi)
            ts.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            errs.append(1000 * (r.offset_s - off))
            loads.append(load())
        s, b = statistics.median(ts), statistics.median(tb)
        print(f"sync {fv}/{fi} offset {off:+.2f} s: error {statistics.median(errs):+.1f} ms "
              f"(frame {1000 / max(fv, fi):.0f} ms), {s:.2f} s per pair (runs {', '.join(f'{t:.2f}' for t in ts)}), "
              f"CPU {statistics.median(cpu):.2f} s (both threads), decode-only baseline {b:.2f} s, ratio {s / b:.1f}x; "
              f"load {', '.join(loads)}")


def _decode_both(pv: Path, pi: Path) -> None:
    """The baseline of ``--pairs``: decode every frame of both recordings, in two threads as sync does."""
    from concurrent.futures import ThreadPoolExecutor

    from stimuli.video import iter_frames

    with ThreadPoolExecutor(max_workers=2) as pool:
        list(pool.map(lambda p: sum(1 for _ in iter_frames(p, grey=True)), (pv, pi)))


def bench_sync_pairs(pairs: list[tuple[str, Path, Path, Path | None]], runs: int) -> None:
    """``sync_files`` with every cue against decoding both files alone, interleaved, on recorded pairs."""
    from wisar_common.errors import InputError
    from wisar_common.formats.calibration import load_calibration
    from stimuli.sync import sync_files

    for name, pv, pi, cal in pairs:
        W = load_calibration(cal).W_ir_to_visible if cal else None
        ts, tb, loads = [], [], []
        verdict = ""
        for _ in range(runs):
            t0 = time.perf_counter()
            _decode_both(pv, pi)
            tb.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            try:
                r = sync_files(pv, pi, W_ir_to_visible=W)
                verdict = f"offset {r.offset_s:+.3f} s by {r.cue}"
            except InputError as exc:
                verdict = f"refused ({str(exc)[:40]}...)"
            ts.append(time.perf_counter() - t0)
            loads.append(load())
        s, b = statistics.median(ts), statistics.median(tb)
        print(f"sync {name}: {verdict}; {s:.2f} s per pair (runs {', '.join(f'{t:.2f}' for t in ts)}), "
              f"decode-only {b:.2f} s (runs {', '.join(f'{t:.2f}' for t in tb)}), ratio {s / b:.2f}x; "
              f"load {', '.join(loads)}")


def _pairs(spec: str) -> list[tuple[str, Path, Path, Path | None]]:
    """``--pairs``: M3SVD's clips in ../shared/real (``m3svd``), or VIS,IR[,CALIBRATION] files."""
    if spec == "m3svd":
        real = Path(__file__).resolve().parents[2] / "shared" / "real" / "video" / "m3svd"
        if not real.is_dir():
            raise SystemExit(f"--pairs m3svd needs {real} (../shared/real); it is absent")
        return [(c, real / "visible" / f"{c}.mp4", real / "infrared" / f"{c}.mp4", None)
                for c in ("0113_1714", "0117_1620", "0117_1605")]
    parts = [Path(x) for x in spec.split(",")]
    return [(f"{parts[0].name} + {parts[1].name}", parts[0], parts[1], parts[2] if len(parts) > 2 else None)]


def bench_annotate(tmp: Path, runs: int) -> None:
    import pygame

    from study.annotate import AnnotateConfig, Annotation, PairSource
    from study.annotate_window import AnnotateWindow

    rng = np.random.default_rng(0)
    tex = make_texture(shape=(2400, 9000), seed=1)
    fly = Flyover(tex, Path2D(seed=1, start=(1100, 1200)))
    vis = Camera((1920, 1080), 1.0, fps=30)
    ir = Camera((640, 512), 3.0, 2.0, fps=30, ir=True)
    n = 240
    pv, pi = tmp / "big_visible.mp4", tmp / "big_ir.mkv"
    write_video(pv, (cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in fly.frames(vis, n)), fps=30, size=vis.size)
    write_video(pi, fly.frames(ir, n), fps=30, size=ir.size, colour=False)
    right = pygame.event.Event(pygame.KEYDOWN, key=pygame.K_RIGHT, mod=0, unicode="")
    left = pygame.event.Event(pygame.KEYDOWN, key=pygame.K_LEFT, mod=0, unicode="")
    for run in range(runs):
        cap_v, cap_i = cv2.VideoCapture(str(pv)), cv2.VideoCapture(str(pi))
        dec = []
        for _ in range(60):
            t0 = time.perf_counter()
            cap_v.read(), cap_i.read()
            dec.append(time.perf_counter() - t0)
        cap_v.release(), cap_i.release()
        d = 1000 * statistics.median(dec)
        for ahead in (0, AnnotateWindow.READ_AHEAD):
            src = PairSource(pv, pi)
            AnnotateWindow.READ_AHEAD = ahead
            win = AnnotateWindow(src, Annotation(n, vis.size), tmp / "t.csv", config=AnnotateConfig(),
                                 size=(1280, 720))
            t = win.ann.new_target()
            win.ann.set_key(t, 0, (900, 500, 20, 12))
            win.ann.set_key(t, n - 1, (300, 520, 20, 12))
            win.render()

            def timed(ev_list, pause_s=0.0):
                time.sleep(pause_s)
                t0 = time.perf_counter()
                for ev in ev_list:
                    win.handle(ev)
                win.render()
                return 1000 * (time.perf_counter() - t0)

            # a held arrow key repeats every 40 ms in the window (pygame.key.set_repeat(300, 40))
            paced = [timed([right], 0.04) for _ in range(80)]
            burst = [timed([right]) for _ in range(60)]
            back = [timed([left]) for _ in range(40)]
            jumps = []
            for f in rng.integers(0, 100, 10):
                evs = [pygame.event.Event(pygame.KEYDOWN, key=pygame.K_g, mod=0, unicode="g")]
                evs += [pygame.event.Event(pygame.KEYDOWN, key=getattr(pygame, f"K_{c}"), mod=0, unicode=c)
                        for c in str(f)]
                evs.append(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_RETURN, mod=0, unicode="\r"))
                jumps.append(timed(evs, 0.04))
            med = statistics.median
            print(f"annotate 1920x1080 run {run + 1} ({pygame.display.get_driver()}), read-ahead {ahead}: step "
                  f"forward every 40 ms median {med(paced):.1f} ms (90th pct {np.percentile(paced, 90):.1f}), "
                  f"back-to-back {med(burst):.1f} ms, back (cached) {med(back):.1f} ms, jump {med(jumps):.1f} ms "
                  f"(max {max(jumps):.1f}); decode-one-pair baseline {d:.1f} ms, paced step/decode "
                  f"{med(paced) / d:.2f}x; load {load()}")
            win.close()
            src.close()
        AnnotateWindow.READ_AHEAD = 8


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--only", choices=("sync", "annotate"), default=None)
    ap.add_argument("--pairs", action="append", default=None, metavar="m3svd|VIS,IR[,CAL]",
                    help="instead: time sync with every cue on these recorded pairs against decoding them alone")
    args = ap.parse_args()
    if args.pairs:
        bench_sync_pairs([p for spec in args.pairs for p in _pairs(spec)], args.runs)
        return
    with tempfile.TemporaryDirectory() as d:
        if args.only in (None, "sync"):
            bench_sync(Path(d), args.runs)
        if args.only in (None, "annotate"):
            bench_annotate(Path(d), args.runs)


if __name__ == "__main__":
    main()
