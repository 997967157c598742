"""``wisar analyze``: score the sessions, fit the models, write the tables, figures and report."""

from __future__ import annotations

import argparse
import sys

from wisar_common.argtypes import lazy_choice, seconds
from wisar_common.outputs import cli_errors


def register(subparsers) -> None:
    """Add the ``analyze`` sub-command."""
    p = subparsers.add_parser(
        "analyze", help="score study sessions and write the thesis' tables, figures and report",
        description="Score every run-NNNN session folder in SESSIONS against the stimulus set SET "
        "(key presses vs. target ground truth, tone counts), fit the thesis' mixed-model ANOVA "
        "(display * task + video + position, run as random blocking factor) to each response, and write "
        "trials.csv, detections.csv, anova.csv, lsmeans.csv, figures/*.png, report.md and a "
        "self-contained report.html into --out. See docs/analysis.md.")
    p.add_argument("sessions", metavar="SESSIONS", help="folder holding the run-NNNN session folders")
    p.add_argument("--set", dest="set_root", required=True, metavar="SET",
                   help="the stimulus set the sessions were run on (folder with manifest.json)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder (created; its files are replaced, each only once it is complete)")
    p.add_argument("--strict", action="store_true",
                   help="stop at the first session that cannot be used (default: skip it, listing each skipped "
                        "session with its reason on the console, in sessions.csv and in the report)")
    p.add_argument("--include-incomplete", action="store_true",
                   help="also score sessions whose status is not 'completed' (their finished trials)")
    p.add_argument("--include-timing-failures", action="store_true",
                   help="also score trials the runner marked as past its timing limits (dropped or late "
                        "frames; left out by default, each with a note)")
    p.add_argument("--grace-s", type=seconds, default=1.0, metavar="S",
                   help="a press still hits a target that left view less than S seconds earlier (default 1.0)")
    p.add_argument("--ddf", type=lazy_choice("analysis.ddf", "DDF_METHODS"), default="satterthwaite",
                   metavar="METHOD",
                   help="denominator degrees of freedom of the F tests: satterthwaite (default) or kenward-roger")
    p.set_defaults(func=cli_errors(run_analyze))


def main_table(outputs) -> str:
    """The display LS means of false positives and miscounted tones with their p values, as text."""
    from analysis.tables import Levels, fmt_est, p_text

    levels = outputs.models.levels or Levels.default()
    cols = [("false_positives", "False positives"), ("miscounted_tones", "Miscounted tones")]
    width = 22
    lines = ["Display method".ljust(16) + "".join(label.ljust(width) for _, label in cols)]
    for disp in levels.display_order:
        cells = []
        for resp, _ in cols:
            if resp in outputs.models:
                d = outputs.models[resp].lsmeans["display"].set_index("display")
                cells.append(fmt_est(d.loc[disp, "lsmean"], d.loc[disp, "se"]) if disp in d.index else "")
            else:
                cells.append("(no model)")
        lines.append(levels.display_labels[disp].ljust(16) + "".join(c.ljust(width) for c in cells))
    ps = [p_text(outputs.models[r].p("display")) if r in outputs.models else "" for r, _ in cols]
    lines.append("p (display)".ljust(16) + "".join(c.ljust(width) for c in ps))
    return "\n".join(line.rstrip() for line in lines)


def run_analyze(args: argparse.Namespace) -> int:
    from pathlib import Path

    from analysis.report import fusion_settings_note, write_outputs
    from analysis.scoring import ScoringConfig, score_study
    from analysis.tables import p_text
    from wisar_common.outputs import staged_dir
    from stimuli.stimulus_set import load_set

    study_set = load_set(args.set_root)
    out = Path(args.out)
    # the outputs are written beside --out and moved in when all are done: a failure leaves the old report
    with staged_dir(out, option="--out", replace_files=True, what="analysis outputs",
                    inputs=[args.sessions, study_set.root]) as stage:
        scoring = score_study(args.sessions, study_set, show_progress=True,
                              config=ScoringConfig(grace_s=args.grace_s, include_incomplete=args.include_incomplete,
                                                   strict=args.strict,
                                                   include_timing_failures=args.include_timing_failures))
        for row in scoring.sessions.itertuples():
            if str(row.reason).startswith("skipped: "):
                print(f"wisar analyze: skipped {row.folder}: {row.reason[len('skipped: '):]}", file=sys.stderr)
        outputs = write_outputs(scoring, stage, ddf=args.ddf, set_name=study_set.name, grace_s=args.grace_s,
                                fusion_note=fusion_settings_note(scoring.sessions, study_set, args.sessions))
    s = {k: out / Path(v).relative_to(stage) for k, v in outputs.files.items() if v is not None}
    print("LS means (SE) by display method (Tables 2.1 and 2.2):")
    print(main_table(outputs))
    d = outputs.detection
    line = (f"Detection: {100 * d['rate']:.1f} % of {d['targets_shown']} target showings" if d["targets_shown"]
            else "Detection: the study videos have no targets")
    if "video_p" in d:
        line += f"; video effect F = {d['video_F']:.3f}, {p_text(d['video_p'])}"
    print(line)
    if not outputs.balance.ok:
        print("Schedule NOT balanced: " + "; ".join(outputs.balance.problems))
    for note in outputs.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"Report: {s['report_html']} (and {s['report_md'].name}; tables as CSV in {out})")
    return 0


__all__ = ["register", "run_analyze", "main_table"]
