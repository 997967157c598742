"""Type a whole `wisar run` session from outside the window with xdotool (docs/protocols.md, worked example).

    DISPLAY=:123 python docs/examples/type_session.py SESSIONS/run-NNNN

Start `wisar run ... --min-screen-s 0.3` in the X display first. This script follows the session's
events.csv: for every new screen it waits the minimum screen time and answers it as a participant
would -- the first option of a choice (1, Enter), 0 for a number (0, Enter), space on text pages,
Enter on a free-text question, "no" to repeating the training, and a mark of every target kind of
the session's protocol during every video (its first key: 'z' for a person, 'x' for a red circle in
the thesis' protocol, 'v' for the vehicle of docs/stimuli.md). It ends when the session's status is no longer "running" (exit 0 when it
completed). Needs xdotool and a running X server in DISPLAY.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

MIN_SCREEN_S = 0.3


def key(*names: str) -> None:
    subprocess.run(["xdotool", "key", *names], check=True)


def screens(events: Path) -> list[str]:
    if not events.is_file():
        return []
    text = events.read_text(encoding="utf-8")
    text = text[:text.rfind("\n") + 1]  # a row being written is not there yet
    return [r["detail"] for r in csv.DictReader(text.splitlines()) if r["event"] == "screen"]


def marking_keys(folder: Path) -> tuple[str, ...]:
    """The first key of each target kind of the protocol the session's schedule.json carries."""
    import tomllib

    try:
        record = json.loads((folder / "schedule.json").read_text(encoding="utf-8")).get("protocol") or {}
        targets = tomllib.loads(record["text"]).get("targets")
    except (OSError, ValueError, KeyError):
        targets = None
    return tuple(t["keys"][0] for t in targets) if targets else ("z", "x")  # no [[targets]]: the thesis' kinds


def status(folder: Path) -> str:
    try:
        return json.loads((folder / "session.json").read_text(encoding="utf-8"))["status"]
    except (OSError, ValueError, KeyError):
        return "running"  # not written yet, or being replaced


def main(folder: Path, timeout_s: float = 900.0) -> int:
    events, handled, deadline = folder / "events.csv", 0, time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        shown = screens(events)
        if len(shown) <= handled:
            if handled and status(folder) != "running":
                break
            time.sleep(0.05)
            continue
        name = shown[handled]
        handled += 1
        time.sleep(MIN_SCREEN_S + 0.1)
        if name.startswith(("instructions", "examples", "announce", "thanks")):
            key("space")
        elif name.startswith("video_"):
            for k in marking_keys(folder):
                time.sleep(0.4)
                key(k)
        elif name.startswith("post_video:"):
            key("0", "Return")
        elif name == "training:repeat":
            key("2", "Return")
        elif name == "followup:5":  # the free-text comment: left empty
            key("Return")
        else:  # consent, pre-training and follow-up choices
            key("1", "Return")
    final = status(folder)
    print(f"{folder}: {final} after {handled} screens")
    return 0 if final == "completed" else 1


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1])))
