"""``wisar live`` measured: frames shown, capture-to-screen latency, the live lag estimate, refinement.

    python benchmarks/live.py [--runs 3] [--duration-s 20] [--skip-window]

1. Two 640x480 30 fps UDP streams (ffmpeg sending the real M3SVD clip 0113_1714 on 127.0.0.1) fused at
   1920x1080 in a real Xvfb window (its own server): fraction of the frames received that were shown,
   arrival-to-flip latency median / p95 in frame periods. Baseline in the same run: the same streams in
   the "visible only" mode (no fusion, same window and scaling).
2. The same with a 1920x1080 visible stream and a 640x512 IR stream.
3. The live lag estimate on the real pair under one shaky pan with the IR 4 frames (133 ms) late,
   replayed at its own rate: the error in frames.
4. Refinement on real registered pairs (4 M3SVD clips, frame 30) with the IR moved by 1.5 degrees and
   (6, -4) px: the alignment error (RMS over the frame, IR pixels) without and with it, and on the
   unmoved pair.

Prints the load average (``os.getloadavg``) with every figure: the machine may be shared.
Latency is measured from a frame's arrival in the reader (its stamp) to the flip that first showed it,
so it is the delay the display adds beyond the stream's own (encoder, network, decoder).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def load() -> str:
    return "load %.1f %.1f %.1f" % os.getloadavg()


def wisar(*args, env=None, timeout=600):
    return subprocess.run([sys.executable, "-m", "wisar.cli", *args], capture_output=True, text=True,
                          env=env or os.environ, timeout=timeout)


def one_live_run(display: str, cal: Path, ports, mode: str, duration_s: float, out: Path) -> dict:
    env = {**os.environ, "DISPLAY": display, "SDL_VIDEODRIVER": "x11"}
    res = wisar("live", "--visible", f"udp://127.0.0.1:{ports[0]}", "--ir", f"udp://127.0.0.1:{ports[1]}",
                "--calibration", str(cal), "--mode", mode, "--ir-lag-ms", "0", "--duration-s", str(duration_s),
                "--window-size", "1920x1080", "--stats", str(out), env=env, timeout=duration_s + 120)
    if res.returncode != 0:
        raise SystemExit(f"wisar live failed: {res.stderr}")
    return json.loads(out.read_text())


def summarise(s: dict, fps: float) -> dict:
    period_ms = 1000.0 / fps
    out = {}
    for name, st in s["streams"].items():
        steady = st.get("skipped_after_first_s")
        out[name] = {"shown_%": 100.0 * st["shown"] / max(1, st["received"]), "received": st["received"],
                     "skipped_after_first_s": steady,
                     "median_periods": st["latency_ms"]["median"] / period_ms,
                     "p95_periods": st["latency_ms"]["p95"] / period_ms,
                     "median_ms": st["latency_ms"]["median"], "p95_ms": st["latency_ms"]["p95"]}
    return out


def window_case(title: str, tmp: Path, vis: Path, ir: Path, cal: Path, ports, runs: int, duration_s: float,
                vis_scale=None, ir_scale=None) -> None:
    from tests.helpers.streams import udp_pair_sender
    from tests.helpers.xvfb import xvfb_display

    print(f"\n## {title}")
    rows = {"combined": [], "visible": []}
    with xvfb_display("1920x1080") as display:
        for k in range(runs):
            for mode in ("combined", "visible"):  # interleaved: the fused run and its baseline see the same load
                with udp_pair_sender(vis, ir, *ports, vis_scale=vis_scale, ir_scale=ir_scale):
                    before = load()
                    s = one_live_run(display, cal, ports, mode, duration_s, tmp / f"st_{mode}_{k}.json")
                    after = load()
                summ = summarise(s, 30.0)
                rows[mode].append(summ)
                print(f"run {k + 1} {mode:9s}: " + "; ".join(
                    f"{n} shown {v['shown_%']:.1f} % of {v['received']} ({v['skipped_after_first_s']} skipped after "
                    f"the first second), latency median {v['median_ms']:.1f} ms "
                    f"({v['median_periods']:.2f} periods) p95 {v['p95_ms']:.1f} ms ({v['p95_periods']:.2f})"
                    for n, v in summ.items()) + f"  [{before} -> {after}]")
    for n in ("visible", "ir"):
        med = {m: statistics.median(r[n]["median_ms"] for r in rows[m]) for m in rows}
        p95 = {m: statistics.median(r[n]["p95_ms"] for r in rows[m]) for m in rows}
        shown = {m: statistics.median(r[n]["shown_%"] for r in rows[m]) for m in rows}
        print(f"median of {runs} runs, {n}: combined shown {shown['combined']:.1f} %, latency median "
              f"{med['combined']:.1f} ms = {med['combined'] / 33.33:.2f} periods, p95 {p95['combined']:.1f} ms = "
              f"{p95['combined'] / 33.33:.2f} periods; baseline (visible only) shown {shown['visible']:.1f} %, "
              f"median {med['visible']:.1f} ms, p95 {p95['visible']:.1f} ms; ratio combined/baseline median "
              f"{med['combined'] / med['visible']:.2f}, p95 {p95['combined'] / p95['visible']:.2f}")


def lag_case(tmp: Path, vis: Path, ir: Path, cal: Path, runs: int) -> None:
    from tests.helpers.streams import panned_pair

    print("\n## live lag estimate, real pair panned, IR 4 frames (133.3 ms) late, replayed at its rate")
    pv, pi = panned_pair(vis, ir, tmp / "pan", ir_delay_frames=4)
    errs = []
    for k in range(runs):
        out = tmp / f"lag_{k}.json"
        before = load()
        res = wisar("live", "--visible", str(pv), "--ir", str(pi), "--calibration", str(cal), "--duration-s", "16",
                    "--window-size", "640x480", "--stats", str(out),
                    env={**os.environ, "SDL_VIDEODRIVER": "dummy"}, timeout=200)
        if res.returncode != 0:
            raise SystemExit(res.stderr)
        lag = json.loads(out.read_text())["lag"]
        est = lag["last_estimate_ms"]
        errs.append(None if est is None else (est - 4000 / 30) / (1000 / 30))
        print(f"run {k + 1}: estimate {est} ms ({lag['estimates']} estimates; {lag['note']}), error "
              f"{'n/a' if est is None else f'{errs[-1]:+.2f} frames'}  [{before} -> {load()}]")


def refine_case() -> None:
    import cv2
    import numpy as np

    from stimuli.fusion import FramePipeline
    from stimuli.live.refine import Refiner, alignment_error_px, corrected_calibration
    from tests.helpers.streams import M3SVD
    from tests.test_live import _moved, identity_calibration

    print("\n## refinement on real registered pairs (IR moved 1.5 deg and (6, -4) px), error RMS IR px")
    cal = identity_calibration()
    for clip in ("0113_1714", "0111_1716", "1230_1202", "0117_1620"):
        cv, ci = cv2.VideoCapture(str(M3SVD / "visible" / f"{clip}.mp4")), cv2.VideoCapture(str(M3SVD / "infrared" / f"{clip}.mp4"))
        for _ in range(30):
            cv.read()
            ci.read()
        v, i = cv.read()[1], ci.read()[1]
        moved, T = _moved(i, 1.5, (6.0, -4.0))
        W_true = cal.W_ir_to_visible @ np.linalg.inv(T)
        line = [clip]
        for name, ir_img, Wt in (("moved", moved, W_true), ("unmoved", i, cal.W_ir_to_visible)):
            ref = Refiner(FramePipeline(cal))
            t = time.perf_counter()
            for _ in range(6):
                ref.update(v, ir_img)
            ms = (time.perf_counter() - t) / 6 * 1000
            before = alignment_error_px(cal.W_ir_to_visible, Wt, (640, 480))
            after = alignment_error_px(corrected_calibration(cal, ref.applied).W_ir_to_visible, Wt, (640, 480))
            line.append(f"{name}: {before:.2f} -> {after:.2f} px ({ms:.0f} ms per estimate"
                        f"{'' if ref.last_result.accepted else '; last refused: ' + ref.last_result.reason})")
        print("  " + "; ".join(line) + f"  [{load()}]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--skip-window", action="store_true", help="only the lag and refinement figures")
    args = ap.parse_args()

    m3 = ROOT.parent / "shared" / "real" / "video" / "m3svd"
    vis, ir = m3 / "visible" / "0113_1714.mp4", m3 / "infrared" / "0113_1714.mp4"
    if not vis.is_file():
        raise SystemExit(f"the M3SVD clips are not at {m3}")
    print(f"wisar live benchmark, {os.cpu_count()} CPUs, {load()}")
    with tempfile.TemporaryDirectory(prefix="wisar-live-bench-") as d:
        tmp = Path(d)
        cal = tmp / "cal.json"
        wisar("calibrate", "--from-similarity", "1,0,0", "--visible-size", "640x480", "--ir-size", "640x480",
              "--out", str(cal))
        refine_case()
        lag_case(tmp, vis, ir, cal, args.runs)
        if not args.skip_window:
            window_case("two 640x480 30 fps UDP streams, 1920x1080 Xvfb window", tmp, vis, ir, cal, (42870, 42871),
                        args.runs, args.duration_s)
            cal_hd = tmp / "cal_hd.json"
            # 1920x1080 visible, 640x512 IR: the IR seen 2.109 visible pixels per IR pixel (1080 / 512)
            wisar("calibrate", "--from-similarity", f"{1080 / 512:.4f},0,0", "--visible-size", "1920x1080",
                  "--ir-size", "640x512", "--out", str(cal_hd))
            window_case("1920x1080 visible + 640x512 IR, 30 fps UDP, 1920x1080 Xvfb window", tmp, vis, ir, cal_hd,
                        (42872, 42873), max(1, args.runs - 1), args.duration_s, vis_scale="1920:1080",
                        ir_scale="640:512")
    print(f"\ndone, {load()}")


if __name__ == "__main__":
    main()
