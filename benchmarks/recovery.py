"""Benchmark (not CI): the analysis recovers the direction of the simulated display effects.

A larger simulated study than the demo goes through every stage -- synthetic
set, simulated participants through the real runner (``wisar simulate``),
scoring and the mixed model (``wisar analyze``) -- and the display LS means
must come out in the direction the participant model was given: fewer false
positives and fewer miscounted tones with the combined display. It also
prints the fast path's answer for the same participants (``wisar power``'s
model draws; it must equal the runner's, since it is the same model with the
same seeds) and, from 200 fast-path studies of the same design, how often the
direction is recovered at all, to judge a failure: with the thesis' effect
sizes the false-positive effect is small (thesis p = 0.15), so even a correct
pipeline misses its direction in some studies.

Usage::

    python benchmarks/recovery.py [--runs 64] [--duration-s 20] [--jobs 2] [--params FILE] [--out DIR] [--keep]

Exit status 0 when both directions are recovered, 1 otherwise. The default
(64 participants, 20 s videos) takes about 10-15 minutes on a 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=64, help="simulated participants (default 64)")
    ap.add_argument("--params", default=None, help="participant parameters (TOML; default: the defaults)")
    ap.add_argument("--duration-s", type=float, default=20.0, help="video length, seconds (default 20)")
    ap.add_argument("--jobs", type=int, default=2, help="parallel processes (default 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    args = ap.parse_args(argv)
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    os.environ.setdefault("MPLBACKEND", "Agg")

    from analysis.cli import main_table
    from analysis.report import analyze_study
    from wisar_common.formats.calibration import save_calibration
    from stimuli.synthetic.flyover import calibration_from_mount, make_synthetic_set
    from wisar.simulation.driver import estimate_power, simulate_sessions

    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="wisar-recovery-"))
    base.mkdir(parents=True, exist_ok=True)
    times = {}
    try:
        t = time.monotonic()
        cal = base / "true_calibration.json"
        save_calibration(calibration_from_mount(), cal)  # the calibration stage is not what is measured here
        set_path = make_synthetic_set(base / "set", seed=args.seed, duration_s=args.duration_s, calibration=cal,
                                      workers=args.jobs)
        times["synth"] = time.monotonic() - t
        t = time.monotonic()
        results = simulate_sessions(range(1, args.runs + 1), set_path, base / "sessions", seed=args.seed,
                                    params_path=args.params, jobs=args.jobs)
        times["simulate"] = time.monotonic() - t
        failed = [r for r in results if r[2] != "completed"]
        if failed:
            print(f"{len(failed)} sessions failed, first: {failed[0]}", file=sys.stderr)
            return 1
        t = time.monotonic()
        outputs = analyze_study(base / "sessions", set_path, base / "report")
        times["analyze"] = time.monotonic() - t
        t = time.monotonic()
        fast = estimate_power(runs=args.runs, reps=1, set_path=set_path, seed=args.seed, first_run=1,
                              params_path=args.params, show_progress=False)
        times["fast path (1 study)"] = time.monotonic() - t
        t = time.monotonic()
        many = estimate_power(runs=args.runs, reps=200, set_path=set_path, seed=args.seed,
                              first_run=1 + args.runs, params_path=args.params, show_progress=False).per_rep
        many["recovered"] = many["mean_combined"] < many["mean_side_by_side"]
        times["fast path (200 studies)"] = time.monotonic() - t

        print(f"Simulated study through the runner: {args.runs} participants, videos of {args.duration_s:g} s")
        print(main_table(outputs))
        ok = True
        for response in ("false_positives", "miscounted_tones"):
            ls = outputs.models[response].lsmeans["display"].set_index("display")["lsmean"]
            direction = ls["combined"] < ls["side_by_side"]
            ok &= bool(direction)
            print(f"{response}: combined {ls['combined']:.4f} < side-by-side {ls['side_by_side']:.4f}: "
                  f"{'recovered' if direction else 'NOT recovered'}")
        print("Fast path (model draws, same set and participants):")
        print(fast.per_rep.to_string(index=False))
        print("Share of 200 fast-path studies of this design that recover the direction (and power at p < .05):")
        for response, g in many.groupby("response"):
            print(f"  {response}: direction {g['recovered'].mean():.2f}, power {(g['p'] < 0.05).mean():.2f}")
        print("Stage times: " + ", ".join(f"{k} {v:.1f} s" for k, v in times.items()))
        print(f"Work folder: {base}" + ("" if args.keep or args.out else " (removed)"))
        return 0 if ok else 1
    finally:
        if not (args.keep or args.out):
            shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
