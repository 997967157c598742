"""Benchmark of ``wisar calibrate`` on rendered rigs: time and accuracy against truth.json.

Usage::

    python benchmarks/calibration.py [--pairs 20] [--seeds 0,1,2] [--runs 3] [--work DIR]
    python benchmarks/calibration.py --acceptance [--pairs 10] [--seeds 0,1,2] [--work DIR]
    python benchmarks/calibration.py --mount b --pairs 16 [--seeds 0,1,2] [--runs 1] [--wire-degree 0]

``--mount a|b|widest`` renders with that mount preset (issue 12's Mount A and B, the widest
lens) *and* with render settings away from the defaults (supersampling, wire profile, noise,
gain, wire length, rigs pushed into corners; ``UNSEEN`` below), to test on rigs the
calibration was not tuned on.

For every seed it renders ``--pairs`` pairs (kept in ``--work`` so a second run
skips rendering), calibrates them ``--runs`` times and reports the median wall
time, beside a baseline measured in the same run: reading the images and the
Hough-only grid detection (no refinement, no calibration). Then the accuracy
table: crossings RMS (Hough-only and refined), focal lengths and principal
points against the true cameras, the mount rotation error, and the error of W
over the whole IR image (each beside the calibration's own standard error, the
jackknife of ``mount_uncertainty``), plus the share of pairs accepted.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stimuli.calibration.extract import GridNotFound, detect_grid  # noqa: E402
from stimuli.calibration.homography import rotation_angle_deg  # noqa: E402
from stimuli.calibration.pipeline import CalibrationOptions, calibrate_folder, find_pairs  # noqa: E402
from stimuli.synthetic.mount import mount_preset  # noqa: E402
from stimuli.synthetic.rig import PoseRange, RenderOptions, render_rig_set  # noqa: E402

#: mount -> (rows, cols, spacing_m, distance range m, corner_frac, RenderOptions)
UNSEEN = {
    "default": (7, 9, 0.1, (1.0, 2.2), 0.0, RenderOptions()),
    "a": (7, 9, 0.1, (1.0, 2.2), 0.4, RenderOptions(supersample_visible=3, supersample_ir=5, wire_profile="round",
                                                    noise_scale=1.4, visible_gain=0.8, ir_agc_percentiles=(0.5, 99.5),
                                                    wire_extension_frac=0.9)),
    "b": (8, 6, 0.07, (0.5, 1.1), 0.5, RenderOptions(supersample_visible=5, supersample_ir=4, wire_profile="gaussian",
                                                     noise_scale=0.7, visible_gain=1.2, ir_agc_percentiles=(2.0, 99.8),
                                                     wire_extension_frac=0.7)),
    "widest": (6, 8, 0.08, (0.6, 1.3), 0.4, RenderOptions(supersample_visible=3, supersample_ir=3,
                                                          wire_profile="round", noise_scale=1.2,
                                                          wire_extension_frac=0.8)),
}


def hough_only(folder: Path, rows: int, cols: int) -> None:
    for _, vis, ir in find_pairs(folder):
        for path, pol in ((vis, "auto"), (ir, "bright")):
            try:
                detect_grid(cv2.imread(str(path), cv2.IMREAD_UNCHANGED), rows=rows, cols=cols, polarity=pol)
            except GridNotFound:
                pass


def w_error_px(W: np.ndarray, W_true: np.ndarray, ir_size) -> float:
    xs, ys = np.meshgrid(np.linspace(0, ir_size[0] - 1, 33), np.linspace(0, ir_size[1] - 1, 25))
    P = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    a, b = W @ P, W_true @ P
    return float(np.linalg.norm(a[:2] / a[2] - b[:2] / b[2], axis=0).max())


ACCEPTANCE_CASES = (  # (label, rows, cols, spacing_m, distance range, max tilts)
    ("7x9 default poses", 7, 9, 0.1, (1.0, 2.2), (30.0, 30.0, 10.0)),
    ("7x9 far 2.2-3.0 m", 7, 9, 0.1, (2.2, 3.0), (30.0, 30.0, 10.0)),
    ("7x9 tilted 40 deg", 7, 9, 0.1, (1.0, 2.2), (40.0, 40.0, 15.0)),
    ("6x6 square, 0.12 m", 6, 6, 0.12, (1.0, 2.2), (30.0, 30.0, 10.0)),
    ("5x8", 5, 8, 0.1, (1.0, 2.2), (30.0, 30.0, 10.0)),
)


def acceptance(work: Path, pairs: int, seeds: list[int]) -> None:
    """Share of rendered pairs that calibrate_folder accepts, per rig size and pose range."""
    from stimuli.synthetic.rig import PoseRange

    print("| case | seeds | pairs accepted | reasons of rejections |")
    print("|---|---|---|---|")
    for label, rows, cols, spacing, dist, tilt in ACCEPTANCE_CASES:
        used = total = 0
        reasons = []
        for seed in seeds:
            folder = work / f"acc_{rows}x{cols}_{dist[0]}_{dist[1]}_{tilt[0]}_s{seed}_n{pairs}"
            if not (folder / "truth.json").is_file():
                render_rig_set(folder, pairs=pairs, seed=seed, rows=rows, cols=cols, spacing_m=spacing,
                               poses=PoseRange(distance_m=dist, tilt_deg=tilt))
            result = calibrate_folder(folder, rows=rows, cols=cols, spacing_m=spacing, show_progress=False)
            used += sum(p.used for p in result.pairs)
            total += len(result.pairs)
            reasons += [p.reason for p in result.pairs if not p.used]
        print(f"| {label} | {','.join(map(str, seeds))} | {used}/{total} ({100 * used / total:.0f} %) | "
              f"{'; '.join(reasons) or '-'} |", flush=True)


def estimator_criteria(rows: list[dict]) -> dict:
    """Print issue 26's criteria over the sets in ``rows`` (the JSON rows this script prints) and return them.

    The calibration is judged as an estimator: medians over the sets; per set the rotation within
    max(0.05 deg, 2.5 x its reported standard error), W within max(0.3 px, 2.5 x its standard
    error), >= 15/16 of the pairs used; the coverage of the reported uncertainty (true error within
    2 standard errors, the bar >= 90 % of the sets for the rotation and for W); and the W warning
    (standard error over 0.15 px) on every set whose W error is over 0.3 px.
    """
    def med(key):
        return statistics.median(r[key] for r in rows)

    medians = {"rotation_err_deg": (med("rotation_err_deg"), 0.025), "W_max_err_px": (med("W_max_err_px"), 0.15),
               "focal_err_pct": (statistics.median(max(r["visible_f_err_pct"], r["ir_f_err_pct"]) for r in rows), 0.1),
               "pp_err_px": (statistics.median(max(r["visible_pp_err_px"], r["ir_pp_err_px"]) for r in rows), 0.5),
               "visible_refined_rms_px": (med("visible_refined_rms_px"), 0.05),
               "ir_refined_rms_px": (med("ir_refined_rms_px"), 0.1)}
    print(f"\nissue 26's criteria over {len(rows)} sets")
    print("| median over the sets | value | bar | met |\n|---|---|---|---|")
    for k, (v, bar) in medians.items():
        print(f"| {k} | {v:.4f} | <= {bar:g} | {'yes' if v <= bar else 'NO'} |")
    per_set = {"rotation": lambda r: r["rotation_err_deg"] <= max(0.05, 2.5 * r["rotation_se_deg"]),
               "W": lambda r: r["W_max_err_px"] <= max(0.3, 2.5 * r["W_se_px"]),
               "pairs": lambda r: r["used"] >= 0.9375 * r["pairs"]}
    misses = {k: [f"{r.get('mount', '?')} seed {r['seed']}" for r in rows if not f(r)] for k, f in per_set.items()}
    print("\n| every set | bar | sets missing |\n|---|---|---|")
    print(f"| rotation | <= max(0.05 deg, 2.5 SE) | {', '.join(misses['rotation']) or 'none'} |")
    print(f"| W | <= max(0.3 px, 2.5 SE) | {', '.join(misses['W']) or 'none'} |")
    print(f"| pairs used | >= 15 of 16 | {', '.join(misses['pairs']) or 'none'} |")
    cover = {}
    print("\n| coverage (true error within k reported SE) | 1 SE | 2 SE | 2.5 SE | RMS of error / SE | bar (2 SE) |")
    print("|---|---|---|---|---|---|")
    for name, e, se in (("rotation", "rotation_err_deg", "rotation_se_deg"), ("W", "W_max_err_px", "W_se_px")):
        z = np.array([r[e] / r[se] for r in rows])
        cover[name] = float(np.mean(z <= 2))
        print(f"| {name} | {np.mean(z <= 1):.0%} | {cover[name]:.0%} | {np.mean(z <= 2.5):.0%} | "
              f"{np.sqrt(np.mean(z ** 2)):.2f} | >= 90 %: {'yes' if cover[name] >= 0.9 else 'NO'} |")
    unwarned = [f"{r.get('mount', '?')} seed {r['seed']}" for r in rows if r["W_max_err_px"] > 0.3 and r["W_se_px"] <= 0.15]
    print(f"\nsets with W error > 0.3 px and no W warning (SE <= 0.15 px): {', '.join(unwarned) or 'none'}")
    return {"medians": medians, "misses": misses, "coverage": cover, "unwarned": unwarned}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--acceptance", action="store_true",
                    help="instead: share of pairs accepted across rig sizes and pose ranges")
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--work", default=None, help="folder for the rendered sets (default: a temporary folder)")
    ap.add_argument("--mount", choices=tuple(UNSEEN), default="default",
                    help="mount preset with its unseen-rig render settings (default: the default mount and renderer)")
    ap.add_argument("--wire-degree", type=int, default=None,
                    help="IterativeOptions.wire_degree for the calibration (0: windows round each crossing; "
                         "default: the pipeline's default)")
    ap.add_argument("--summarise", nargs="+", metavar="FILE", default=None,
                    help="instead: read the JSON rows earlier runs printed (one file per mount) and print issue 26's "
                         "criteria over all their sets")
    args = ap.parse_args(argv)
    if args.summarise:
        rows = []
        for path in args.summarise:
            for line in Path(path).read_text().splitlines():
                if line.startswith("{"):
                    rows.append(json.loads(line))
        estimator_criteria(rows)
        return 0
    options = CalibrationOptions() if args.wire_degree is None else CalibrationOptions(
        iterative=replace(CalibrationOptions().iterative, wire_degree=args.wire_degree))
    work = Path(args.work or tempfile.mkdtemp(prefix="wisar-bench-"))
    if args.acceptance:
        acceptance(work, args.pairs, [int(s) for s in args.seeds.split(",")])
        return 0
    rows_out = []
    rows, cols, spacing, dist_m, corner, render = UNSEEN[args.mount]
    for seed in [int(s) for s in args.seeds.split(",")]:
        folder = work / (f"rig_seed{seed}_n{args.pairs}" if args.mount == "default" else
                         f"rig_{args.mount}_seed{seed}_n{args.pairs}")
        if not (folder / "truth.json").is_file():
            render_rig_set(folder, pairs=args.pairs, seed=seed, mount=mount_preset(args.mount), rows=rows, cols=cols,
                           spacing_m=spacing, render=render, poses=PoseRange(distance_m=dist_m, corner_frac=corner))
        truth = json.loads((folder / "truth.json").read_text())
        t_full, t_base, c_full, c_base = [], [], [], []
        for _ in range(args.runs):
            t0, c0 = time.perf_counter(), time.process_time()
            hough_only(folder, rows, cols)
            t_base.append(time.perf_counter() - t0)
            c_base.append(time.process_time() - c0)
            t0, c0 = time.perf_counter(), time.process_time()
            result = calibrate_folder(folder, rows=rows, cols=cols, spacing_m=spacing, show_progress=False,
                                      options=options)
            t_full.append(time.perf_counter() - t0)
            c_full.append(time.process_time() - c0)
        try:
            thesis = calibrate_folder(folder, rows=rows, cols=cols, spacing_m=spacing, show_progress=False,
                                      options=CalibrationOptions(mount_method="thesis"))
        except Exception as exc:  # the thesis' pipeline may find too few pairs on a wide lens
            print(f"thesis-only calibration failed: {exc}", flush=True)
            thesis = None
        cal = result.calibration
        m = truth["mount"]
        row = {"mount": args.mount, "seed": seed, "pairs": args.pairs, "used": sum(p.used for p in result.pairs),
               "calibrate_s": statistics.median(t_full), "hough_only_s": statistics.median(t_base),
               "calibrate_cpu_s": statistics.median(c_full), "hough_only_cpu_s": statistics.median(c_base)}
        for cam, c in (("visible", cal.visible), ("ir", cal.ir)):
            K = np.array(m[cam]["K"])
            row[f"{cam}_f_err_pct"] = float(100 * np.abs(np.diag(c.K)[:2] / np.diag(K)[:2] - 1).max())
            row[f"{cam}_pp_err_px"] = float(np.abs(c.K[:2, 2] - K[:2, 2]).max())
            h_err, r_err = [], []
            for p, tp in zip(result.pairs, truth["pairs"]):
                if p.used:
                    true = np.array(tp[f"points_{cam}"]).reshape(rows, cols, 2)
                    h_err.append(np.linalg.norm(getattr(p, f"hough_{cam}") - true, axis=2).ravel())
                    r_err.append(np.linalg.norm(getattr(p, f"refined_{cam}") - true, axis=2)[getattr(p, f"valid_{cam}")])
            row[f"{cam}_hough_rms_px"] = float(np.sqrt(np.mean(np.concatenate(h_err) ** 2)))
            row[f"{cam}_refined_rms_px"] = float(np.sqrt(np.mean(np.concatenate(r_err) ** 2)))
        row["rotation_err_deg"] = rotation_angle_deg(cal.R_ir_to_visible @ np.array(m["R_ir_to_visible"]).T)
        row["W_max_err_px"] = w_error_px(cal.W_ir_to_visible, np.array(m["W_ir_to_visible"]), cal.ir.image_size)
        tc = thesis.calibration if thesis is not None else cal
        row["thesis_used"] = sum(p.used for p in thesis.pairs) if thesis is not None else 0
        row["left_out_by_residual"] = cal.extra.get("pairs_left_out_by_residual", 0)
        row["rounds"] = cal.extra.get("control_point_rounds", 0)
        unc = cal.extra.get("mount_uncertainty", {})
        row["rotation_se_deg"] = unc.get("rotation_se_deg", float("nan"))  # the calibration's own estimate
        row["W_se_px"] = unc.get("W_se_px", float("nan"))
        row["thesis_rotation_err_deg"] = rotation_angle_deg(tc.R_ir_to_visible @ np.array(m["R_ir_to_visible"]).T)
        row["thesis_W_max_err_px"] = w_error_px(tc.W_ir_to_visible, np.array(m["W_ir_to_visible"]), tc.ir.image_size)
        for cam, c in (("visible", tc.visible), ("ir", tc.ir)):
            K = np.array(m[cam]["K"])
            row[f"thesis_{cam}_f_err_pct"] = float(100 * np.abs(np.diag(c.K)[:2] / np.diag(K)[:2] - 1).max())
        rows_out.append(row)
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
    print("\n| seed | used | calibrate wall s / CPU s (median) | hough-only wall s / CPU s | CPU ratio | "
          "vis RMS hough / refined px | IR RMS hough / refined px | f err % vis / IR | pp err px vis / IR | "
          "rot err / se deg | W max err / se px | thesis-only rot err deg / W max err px |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows_out:
        print(f"| {r['seed']} | {r['used']}/{r['pairs']} | {r['calibrate_s']:.2f} / {r['calibrate_cpu_s']:.2f} | "
              f"{r['hough_only_s']:.2f} / {r['hough_only_cpu_s']:.2f} | "
              f"{r['calibrate_cpu_s'] / r['hough_only_cpu_s']:.1f} | {r['visible_hough_rms_px']:.3f} / "
              f"{r['visible_refined_rms_px']:.3f} | {r['ir_hough_rms_px']:.3f} / {r['ir_refined_rms_px']:.3f} | "
              f"{r['visible_f_err_pct']:.3f} / {r['ir_f_err_pct']:.3f} | {r['visible_pp_err_px']:.2f} / "
              f"{r['ir_pp_err_px']:.2f} | {r['rotation_err_deg']:.3f} / {r['rotation_se_deg']:.3f} | "
              f"{r['W_max_err_px']:.2f} / {r['W_se_px']:.2f} | "
              f"{r['thesis_rotation_err_deg']:.3f} / {r['thesis_W_max_err_px']:.2f} |")
    if len(rows_out) > 1:
        estimator_criteria(rows_out)
        # issue 12's targets, and how many seeds miss each
        targets = {"visible_refined_rms_px": 0.05, "ir_refined_rms_px": 0.1, "visible_f_err_pct": 0.2,
                   "ir_f_err_pct": 0.2, "visible_pp_err_px": 1.0, "ir_pp_err_px": 1.0, "rotation_err_deg": 0.05,
                   "W_max_err_px": 0.3}
        rot = statistics.median(r["rotation_err_deg"] for r in rows_out)
        w_err = statistics.median(r["W_max_err_px"] for r in rows_out)
        print(f"\nover {len(rows_out)} seeds: rotation error median {rot:.3f} deg, W error median {w_err:.2f} px; "
              "seeds missing a target: "
              + ", ".join(f"{k} > {v:g}: {sum(r[k] > v for r in rows_out)}" for k, v in targets.items())
              + f", fewer than 15/16 pairs used: {sum(r['used'] < 0.9375 * r['pairs'] for r in rows_out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
