"""The golden LS means of tests/test_protocol.py: a small fixed simulated study (16 participants of the
thesis-like stand-in videos, the participant model's per-trial path wisar.simulation.fast.simulate_trials)
analysed with analysis.tables.fit_responses. Written by commit f917ad9 (before the protocol file):

    PYTHONPATH=<a checkout of f917ad9> python tests/data/protocol_golden/fast_lsmeans.py OUT_DIR

(writes OUT_DIR/fast_lsmeans.csv, and OUT_DIR/power_per_rep.csv: every replication of a small power
curve, wisar.simulation.power.power_curve for 8 and 12 participants, 30 studies each, through the
vectorised fast path).

It goes through the schedule (Table 3.1, tones), the participant parameters and model, and the
analysis' models and tables, without stage 1 (no rendering, no calibration), so it checks what the
protocol changed and nothing else.
"""

import sys
from pathlib import Path

from analysis.tables import fit_responses, lsmeans_long
from wisar.simulation.fast import simulate_trials
from wisar.simulation.params import load_params
from wisar.simulation.profiles import ProfileSet, schedule_trials, thesis_like_videos


def fast_study_lsmeans():
    videos = thesis_like_videos(duration_s=30.0)
    trials = simulate_trials(load_params(), runs=range(1, 17), seed=3, videos=videos,
                             schedule=schedule_trials(ProfileSet(videos)))
    return lsmeans_long(fit_responses(trials, responses=("false_positives", "miscounted_tones", "tone_confidence",
                                                         "marked_all_confidence")))


def power_per_rep():
    from wisar.simulation.power import power_curve

    return power_curve([8, 12], reps=30, jobs=1, show_progress=False, duration_s=30.0).per_rep


if __name__ == "__main__":
    out = Path(sys.argv[1])
    fast_study_lsmeans().to_csv(out / "fast_lsmeans.csv", index=False)
    power_per_rep().to_csv(out / "power_per_rep.csv", index=False)
