"""Benchmark (not CI): one simulated + tested study, old path vs new path, and the whole power curve.

Old path (the reference, ``wisar.simulation.driver.estimate_power``'s loop): the
agent's per-trial model functions (``wisar.simulation.fast.simulate_trials``) and
the REML fit (``analysis.mixed.fit_mixed``) of both default responses.
New path (``wisar power``): ``wisar.simulation.fast.draw_study`` (whole study at
once) and the closed-form test (``analysis.balanced``), both responses.

Both are timed in the same run, one core (``OMP_NUM_THREADS=1`` etc. are set
before numpy loads), and the ratio is printed with the load average, because
the machine may be shared.

Usage::

    python benchmarks/power_speed.py [--runs 32] [--repeat 7] [--curve] [--jobs 2]

``--curve`` also times ``wisar power --runs 8-64:4 --reps 1000`` (15 sizes x
1000 studies) through :func:`wisar.simulation.power.power_curve` with ``--jobs``.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402


def _loadavg() -> str:
    try:
        return open("/proc/loadavg").read().split()[0]
    except OSError:
        return "?"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=32)
    ap.add_argument("--repeat", type=int, default=7, help="timed studies per path (median reported)")
    ap.add_argument("--curve", action="store_true", help="also time the 15 x 1000 curve")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)

    import numpy as np

    from analysis.balanced import balanced_tests
    from analysis.mixed import fit_mixed
    from wisar.simulation.fast import draw_study, simulate_trials, study_design
    from wisar.simulation.params import load_params
    from wisar.simulation.power import power_curve
    from wisar.simulation.profiles import ProfileSet, schedule_trials, thesis_like_videos

    fixed, factors = "display * task + video + position", ["display", "task", "video", "position"]
    responses = ("false_positives", "miscounted_tones")
    params = load_params()
    videos = thesis_like_videos(duration_s=60.0)
    schedule = schedule_trials(ProfileSet(videos))
    runs = range(1, args.runs + 1)

    def old(rep):
        trials = simulate_trials(params, runs=range(1 + rep * args.runs, 1 + (rep + 1) * args.runs), seed=0,
                                 videos=videos, schedule=schedule)
        return [fit_mixed(trials, r, fixed, "run", factors=factors).anova() for r in responses]

    design = study_design(params, runs=runs, videos=videos, schedule=schedule)
    tests = balanced_tests(design.trials, fixed, "run", factors=factors)

    def new(rep):
        d = draw_study(design, np.random.default_rng(rep))
        return tests.ftest(np.column_stack([d[r] for r in responses]), "display")

    old(0), new(0)  # warm caches and imports
    t_old, t_new, loads = [], [], []
    for rep in range(args.repeat):
        loads.append(_loadavg())
        t0 = time.perf_counter()
        old(rep + 1)
        t_old.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for k in range(20):
            new(100 * rep + k)
        t_new.append((time.perf_counter() - t0) / 20)
    mo, mn = statistics.median(t_old), statistics.median(t_new)
    print(f"one study of {args.runs} participants, simulated and tested for {len(responses)} responses, one core:")
    print(f"  old path (simulate_trials + fit_mixed): median {mo * 1e3:.1f} ms of {args.repeat}")
    print(f"  new path (draw_study + closed form):     median {mn * 1e3:.2f} ms of {args.repeat} x 20")
    print(f"  ratio old / new: {mo / mn:.0f}x   (load average during the runs: {', '.join(loads)})")
    print("  design set-up once per N (study_design + balanced_tests): ", end="")
    t0 = time.perf_counter()
    d2 = study_design(params, runs=runs, videos=videos, schedule=schedule)
    balanced_tests(d2.trials, fixed, "run", factors=factors)
    print(f"{(time.perf_counter() - t0) * 1e3:.0f} ms")
    if args.curve:
        load0 = _loadavg()
        t0 = time.perf_counter()
        curve = power_curve(list(range(8, 65, 4)), reps=1000, jobs=args.jobs, show_progress=True)
        el = time.perf_counter() - t0
        print(f"whole curve 8-64:4 x 1000 studies, {args.jobs} jobs: {el:.1f} s "
              f"(load average {load0} -> {_loadavg()})")
        print(curve.smallest.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
