"""Speed of ``FramePipeline.fused`` (thesis Eq. 2.5/2.6 with the IR warp), not run in CI.

    python benchmarks/fusion.py                 # both sizes, 1 and 2 OpenCV threads
    python benchmarks/fusion.py --quick         # fewer frames
    python benchmarks/fusion.py --threads 2 --sizes 640x480

For each frame size and IR content it times, in the same process and on the
same frames (medians over many frames):

- ``fused``: ``FramePipeline.fused(visible, ir)`` returning a new frame, the
  warp included (the number the bars are about);
- ``fused in place``: ``fused(visible, ir, out=visible)``, what a player that
  owns the decoded frame can do;
- ``copy``: ``visible.copy()``, the floor;
- ``opencv full``: a straightforward OpenCV version (full-frame remap,
  cvtColor HSV->BGR, addWeighted, masked copy);
- ``numpy``: the straightforward per-pixel numpy implementation of the same
  equations (bilinear warp, HSV, blend in float64), fewer frames.

``--thresholds`` (issues 11, 25) times instead, on the real 640x512 aerial IR frame of
../shared/real/stills/flirpy with a 1280x1024 visible frame and on the real M3SVD 0117_1620 pair, the
whole ``fused`` call with fixed thresholds and with the adaptive ones (``global``, ``scene``, each
also over a 15-frame window), interleaved frame by frame so all see the same load, wall and CPU time
and their ratios to the fixed path; ``global``'s added time against the bar of 0.2 ms; plus each
threshold alone (:func:`bench_thresholds`).

The default run prints the ratios and the bars of issue 3 (640x480 + 320x240: <= 0.3 ms;
3840x2160 + 640x512: <= 12 ms with 5 % of the IR pixels hot, <= 35 ms with
all hot). "5 % hot (blobs)" are discs of hot pixels (people, animals, warm
rocks) covering 5 % of the IR frame; "5 % hot (scattered)" are single random
pixels, the worst layout for the same fraction (every tile becomes hot).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wisar_common.formats.calibration import Calibration, CameraCalibration  # noqa: E402
from stimuli.fusion import THESIS_FUSION, FramePipeline  # noqa: E402
from stimuli.synthetic.mount import DEFAULT_MOUNT  # noqa: E402
from tests.helpers.bilinear import bilinear  # noqa: E402

THRESHOLD = THESIS_FUSION.threshold
ALPHA = THESIS_FUSION.alpha
HUE_DEG = THESIS_FUSION.hue_deg


def thesis_calibration() -> Calibration:
    """The synthetic mount: visible 640x480, IR 320x240 (the thesis' cameras)."""
    m = DEFAULT_MOUNT
    return Calibration(visible=CameraCalibration(m.visible.image_size, m.visible.K, m.visible.dist),
                       ir=CameraCalibration(m.ir.image_size, m.ir.K, m.ir.dist),
                       R_ir_to_visible=m.R_ir_to_visible, W_ir_to_visible=m.W_ir_to_visible)


def drone_calibration() -> Calibration:
    """A current SAR drone: visible 3840x2160 (65 deg), IR 640x512 (67 deg, so it covers the whole frame)."""
    m = DEFAULT_MOUNT
    Kv = np.array([[3000.0, 0, 1919.5], [0, 3000.0, 1079.5], [0, 0, 1]])
    Ki = np.array([[480.0, 0, 319.5], [0, 480.0, 255.5], [0, 0, 1]])
    W = Kv @ m.R_ir_to_visible @ np.linalg.inv(Ki)
    return Calibration(visible=CameraCalibration((3840, 2160), Kv, m.visible.dist),
                       ir=CameraCalibration((640, 512), Ki, m.ir.dist),
                       R_ir_to_visible=m.R_ir_to_visible, W_ir_to_visible=W / W[2, 2])


def ir_frame(size: tuple[int, int], hot_fraction: float, layout: str, rng: np.random.Generator) -> np.ndarray:
    """A raw IR frame with ``hot_fraction`` of its pixels above the threshold."""
    w, h = size
    ir = cv2.GaussianBlur(rng.integers(40, THRESHOLD - 10, (h, w)).astype(np.uint8), (0, 0), 1.5)
    if hot_fraction >= 1:
        return rng.integers(THRESHOLD + 1, 256, (h, w)).astype(np.uint8)
    if layout == "scattered":
        hot = rng.random((h, w)) < hot_fraction
    else:
        mask = np.zeros((h, w), np.uint8)
        scale = w / 320
        while np.count_nonzero(mask) < hot_fraction * w * h:
            r = int(rng.integers(2, 16) * scale)
            cv2.circle(mask, (int(rng.integers(0, w)), int(rng.integers(0, h))), r, 1, -1)
        hot = mask.astype(bool)
    ir[hot] = rng.integers(THRESHOLD + 1, 256, int(hot.sum()))
    return ir


# ------------------------------------------------------------ the baselines

def numpy_fused(visible: np.ndarray, ir: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """Eq. 2.5/2.6 written straightforwardly per pixel in numpy (float64)."""
    i = np.rint(bilinear(ir, map_x, map_y))
    s = v = i / 255.0
    hh = (HUE_DEG % 360.0) / 60.0
    sector = int(hh) % 6
    f = hh - int(hh)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    r, g, b = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][sector]
    overlay = np.stack([b, g, r], axis=-1) * 255.0
    out = visible * (1 - ALPHA) + overlay * ALPHA
    return np.where((i > THRESHOLD)[..., None], np.clip(np.rint(out), 0, 255), visible).astype(np.uint8)


def opencv_full_frame(visible: np.ndarray, ir: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """A straightforward OpenCV version: warp everything, colour everything, blend, masked copy."""
    i = cv2.remap(ir, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    hsv = cv2.merge([np.full_like(i, int(HUE_DEG / 2)), i, i])
    overlay = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    blend = cv2.addWeighted(visible, 1 - ALPHA, overlay, ALPHA, 0.0)
    out = visible.copy()
    cv2.copyTo(blend, cv2.compare(i, THRESHOLD, cv2.CMP_GT), out)
    return out


# ------------------------------------------------------------ timing

def median_ms(fn, n: int, best: list | None = None) -> float:
    """Median wall time of ``fn(k)`` for k in range(n), ms; appends the fastest to ``best``."""
    times = []
    for k in range(n):
        t0 = time.perf_counter()
        fn(k)
        times.append(time.perf_counter() - t0)
    if best is not None:
        best.append(1e3 * min(times))
    return 1e3 * statistics.median(times)


def bench_size(name: str, cal: Calibration, *, frames: int, numpy_frames: int, threads: list[int],
               bars: dict[str, float], rng: np.random.Generator) -> list[str]:
    t0 = time.perf_counter()
    pipe = FramePipeline(cal, threshold=THRESHOLD, alpha=ALPHA, hue_deg=HUE_DEG)
    build_s = time.perf_counter() - t0
    W, H = pipe.visible_size
    w, h = pipe.ir_size
    mx, my = pipe.maps
    print(f"\n== {name}: visible {W}x{H}, IR {w}x{h}; maps built in {build_s:.2f} s; tiles {pipe._geo.tile}")
    n_distinct = 4
    visibles = [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(n_distinct)]
    scenarios = [("0 % hot", 0.0, "blobs"), ("5 % hot (blobs)", 0.05, "blobs"),
                 ("5 % hot (scattered)", 0.05, "scattered"), ("all hot", 1.0, "blobs")]
    failures = []
    for label, frac, layout in scenarios:
        irs = [ir_frame((w, h), frac, layout, rng) for _ in range(n_distinct)]
        area = np.mean([pipe.hot_region(i).mean() for i in irs])
        work = [v.copy() for v in visibles]
        ref = numpy_fused(visibles[0], irs[0], mx.astype(np.float64), my.astype(np.float64))
        diff = int(np.abs(pipe.fused(visibles[0], irs[0]).astype(int) - ref).max())
        print(f"-- {label}: region processed {100 * area:.1f} % of the frame; "
              f"max |fused - numpy float| = {diff} grey level(s)")
        for nt in threads:
            cv2.setNumThreads(nt)
            best: list[float] = []
            fused = median_ms(lambda k: pipe.fused(visibles[k % n_distinct], irs[k % n_distinct]), frames, best)
            inplace = median_ms(lambda k: pipe.fused(work[k % n_distinct], irs[k % n_distinct],
                                                     out=work[k % n_distinct]), frames, best)
            copy = median_ms(lambda k: visibles[k % n_distinct].copy(), frames, best)
            full = median_ms(lambda k: opencv_full_frame(visibles[k % n_distinct], irs[k % n_distinct], mx, my),
                             max(5, frames // 4))
            nump = median_ms(lambda k: numpy_fused(visibles[k % n_distinct], irs[k % n_distinct], mx, my),
                             numpy_frames)
            bar = bars.get(label)
            verdict = ""
            if bar is not None:
                ok = fused <= bar
                verdict = f"  bar <= {bar} ms: {'PASS' if ok else 'FAIL'}"
                if not ok:
                    failures.append(f"{name} {label} threads={nt}: {fused:.3f} ms > {bar} ms")
            print(f"   threads={nt}: fused {fused:8.3f} ms | in place {inplace:8.3f} | copy {copy:7.3f} | "
                  f"opencv full {full:8.3f} | numpy {nump:9.2f}  ->  fused/copy {fused / copy:5.1f}x, "
                  f"opencv full/fused {full / fused:5.1f}x, numpy/fused {nump / fused:6.1f}x{verdict}")
            print(f"              (fastest frame: fused {best[0]:.3f} ms, in place {best[1]:.3f}, "
                  f"copy {best[2]:.3f}; the median is the figure, the fastest shows the cost without contention)")
    return failures


def bench_thresholds(*, frames: int, threads: list[int], bar_ms: float = 0.2) -> list[str]:
    """Cost of the adaptive thresholds against a fixed one, per frame, in the same run (CPU and wall time).

    On the real 640x512 aerial IR frame with a 1280x1024 visible frame, and on the real M3SVD 0117_1620
    pair (640x480, registered, 60 frames), whole ``fused`` calls interleaved frame by frame so every
    variant sees the same load: a fixed threshold at the level ``global`` finds (the same pixels as
    ``global``: the difference is its statistics), the thesis' 150, ``global`` (bar: + ``bar_ms``),
    ``global:4:15``, ``scene`` and ``scene:4:15`` (no bar: their ratio to the fixed path), and each
    threshold's computation alone.
    """
    from stimuli.calibration.factory import calibration_from_similarity
    from stimuli.fusion import SCENE_K, local_hot_grey, threshold_for_frame
    from stimuli.video import iter_frames

    # the real frames live beside the project, never in it (../shared/real/README.md)
    real = Path(__file__).resolve().parents[2] / "shared" / "real"
    src = real / "stills" / "flirpy" / "baboons_aerial.jpg"
    ir = cv2.imread(str(src), cv2.IMREAD_GRAYSCALE)
    if ir is None:
        raise SystemExit(f"--thresholds needs the real aerial frame {src} (../shared/real); it is absent")
    assert ir.shape == (512, 640)
    sets = [("aerial still, IR 640x512, visible 1280x1024",
             calibration_from_similarity(2.0, 0.0, 0.0, visible_size=(1280, 1024), ir_size=(640, 512)),
             [np.random.default_rng(1).integers(0, 256, (1024, 1280, 3), dtype=np.uint8)], [ir])]
    clip = real / "video" / "m3svd"
    if (clip / "infrared" / "0117_1620.mp4").is_file():
        irs = [f for n, f in enumerate(iter_frames(clip / "infrared" / "0117_1620.mp4", grey=True)) if n % 10 == 0]
        vis = [f for n, f in enumerate(iter_frames(clip / "visible" / "0117_1620.mp4")) if n % 10 == 0]
        sets.append(("M3SVD 0117_1620, IR = visible 640x480", calibration_from_similarity(
            1.0, 0.0, 0.0, visible_size=(640, 480), ir_size=(640, 480)), vis, irs))
    failures = []
    for title, cal, vis_frames, ir_frames in sets:
        level = int(np.median([threshold_for_frame(f, "global") for f in ir_frames]))
        specs = {"fixed": level, "150": 150, "global": "global", "global:4:15": "global:4:15", "scene": "scene",
                 "scene:4:15": "scene:4:15"}
        pipes = {name: FramePipeline(cal, threshold=spec) for name, spec in specs.items()}
        print(f"\n== thresholds: {title}, {len(ir_frames)} frame(s); fixed = {level} (the level 'global' finds)")
        for nt in threads:
            cv2.setNumThreads(nt)
            wall: dict[str, list[float]] = {}
            cpu: dict[str, list[float]] = {}
            calls = {name: (lambda p: (lambda v, f: p.fused(v, f)))(pipe) for name, pipe in pipes.items()}
            calls["t global"] = lambda v, f: threshold_for_frame(f, "global")
            calls["t scene"] = lambda v, f: local_hot_grey(f, SCENE_K)
            for k in range(frames):  # interleaved: every variant sees the same moment's load
                v, f = vis_frames[k % len(vis_frames)], ir_frames[k % len(ir_frames)]
                for label, fn in calls.items():
                    t0, c0 = time.perf_counter(), time.thread_time()
                    fn(v, f)
                    wall.setdefault(label, []).append(time.perf_counter() - t0)
                    cpu.setdefault(label, []).append(time.thread_time() - c0)
            med = {k: 1e3 * statistics.median(v) for k, v in wall.items()}
            mcpu = {k: 1e3 * statistics.mean(v) for k, v in cpu.items()}  # thread_time ticks: the mean
            added = med["global"] - med["fixed"]
            ok = added <= bar_ms
            if not ok:
                failures.append(f"thresholds {title} threads={nt}: global adds {added:.3f} ms > {bar_ms} ms")
            line = " | ".join(f"{k} {med[k]:.3f} ms (x{med[k] / med['fixed']:.2f}; CPU {mcpu[k]:.3f} ms, "
                              f"x{mcpu[k] / mcpu['fixed']:.2f})" for k in specs)
            print(f"   threads={nt}: fused: {line}")
            print(f"   threads={nt}: threshold alone: global {med['t global']:.3f} ms (CPU {mcpu['t global']:.3f}), "
                  f"scene {med['t scene']:.3f} ms (CPU {mcpu['t scene']:.3f}); global adds +{added:.3f} ms, "
                  f"bar +{bar_ms} ms: {'PASS' if ok else 'FAIL'}")
    return failures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer frames")
    ap.add_argument("--threads", default="1,2", help="OpenCV thread counts to try (default 1,2)")
    ap.add_argument("--sizes", default="640x480,3840x2160", help="which of 640x480, 3840x2160 to run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--thresholds", action="store_true",
                    help="time the scene-relative threshold against a fixed one instead (issue 11)")
    args = ap.parse_args(argv)
    threads = [int(t) for t in args.threads.split(",")]
    rng = np.random.default_rng(args.seed)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}; numpy {np.__version__}, OpenCV {cv2.__version__}")
    failures: list[str] = []
    if args.thresholds:
        failures += bench_thresholds(frames=100 if args.quick else 600, threads=threads)
        print(f"\nload average at the end {os.getloadavg()[0]:.2f} (on {os.cpu_count()} CPUs)")
        if failures:
            print("over the bar:\n  " + "\n  ".join(failures))
        return 1 if failures else 0
    if "640x480" in args.sizes:
        failures += bench_size("thesis cameras", thesis_calibration(), frames=60 if args.quick else 400,
                               numpy_frames=5 if args.quick else 20, threads=threads,
                               bars={"5 % hot (blobs)": 0.3}, rng=rng)
    if "3840x2160" in args.sizes:
        failures += bench_size("SAR drone", drone_calibration(), frames=10 if args.quick else 40,
                               numpy_frames=2 if args.quick else 3, threads=threads,
                               bars={"5 % hot (blobs)": 12.0, "all hot": 35.0}, rng=rng)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f} (on {os.cpu_count()} CPUs; above that, "
          f"other processes share the cores and every figure is inflated)")
    if failures:
        print("over the bar:\n  " + "\n  ".join(failures))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
