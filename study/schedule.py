"""Study schedules: the protocol's counterbalancing, the training passes and the tone times (thesis 3.4).

Everything here is a pure function of the run number, the seed, the
protocol and the stimulus set, in the manner of expyriment's
counterbalancing: the same run gives the same schedule, and nothing is kept
between calls. The design comes from the protocol
(:mod:`wisar_common.formats.protocol`; the thesis' study, the preset
``thesis2009``, by default), which the schedule carries a copy of.

How a run's schedule is made (``make_schedule``)
------------------------------------------------

1. ``table_row = run % block_size`` selects a row of the protocol's design
   table (in ``thesis2009`` Table 3.1, block size 4: "taking n modulus 4 to
   find the row of the lookup table").
2. Each study video's ``number`` (1..N) selects the column; the cell's code
   gives its display (a display level's code: ``S`` side-by-side, ``C``
   combined in the thesis) and its task (``H`` two tones, ``L`` one tone).
3. The order of the N videos follows the protocol's ``design.order``: a
   random permutation drawn from the seed (``random``, the thesis), the set's
   numbering (``fixed``), or a Latin-square / Williams order row
   (``latin``/``williams``, row ``(run // design rows) % order rows``);
   ``position`` 1..N is the order of viewing. In a balanced design (the
   protocol's check) every row holds each cell equally often and every
   column holds each cell equally often over a block: in the thesis each
   participant sees each display x task combination twice, and each video x
   display x task combination is seen once in every four consecutive runs.
4. Each trial gets a random tone schedule (:func:`make_tones`).

The seed defaults to the run number and is recorded in the schedule. Random
draws use NumPy's ``Generator`` (PCG64) seeded with ``SeedSequence([seed, 0])``
for the study trials and ``SeedSequence([seed, 1, k])`` for training pass
``k``, so a pass can be re-made alone. NumPy may change a ``Generator``
method's stream between major versions; the written ``schedule.json`` is the
record of what was shown, and a resumed session reads it rather than making
it again.

The file itself (its fields and codes, :class:`ToneConfig`, writing, reading
and validation) belongs to :mod:`wisar_common.formats.schedule`; this module
makes its content.

Tones (``ToneConfig``, ``tone_limits``: ``wisar_common.formats.schedule``; ``make_tones``)
------------------------------------------------------------------------------------------

Per trial a random number of tones (``count_min``..``count_max``) with onsets
uniformly distributed over the allowed window, at least ``min_gap_s`` apart
(onset to onset), none in the first ``margin_start_s`` seconds, and every tone
ending at least ``margin_end_s`` seconds before the end of the video. For a
video too short for these numbers (test videos of a few seconds) the margins
shrink to at most ``max_margin_fraction`` of the duration and the gap shrinks
just enough to fit ``count_min`` tones, never below twice the tone duration;
:func:`tone_limits` reports the values in force. The one-tone task plays only
``high`` tones; the two-tone task plays a random number of each pitch (at
least one of each) in random order: each tone is high or low with equal
chance, drawn again if all came out the same.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from stimuli.fusion.modes import read_protocol
from wisar_common.errors import InputError
from wisar_common.formats.protocol import Protocol
from wisar_common.formats.schedule import SCHEDULE_FORMAT, ToneConfig, schedule_protocol, tone_limits

#: SeedSequence stream keys: ``[seed, _STUDY_STREAM]`` and ``[seed, _TRAINING_STREAM, pass]``.
_STUDY_STREAM = 0
_TRAINING_STREAM = 1


def make_tones(duration_s: float, task: str, rng: np.random.Generator, *,
               config: ToneConfig = ToneConfig(), video_id: str = "video",
               protocol: Protocol | None = None) -> list[dict]:
    """A random tone schedule for one trial.

    Parameters
    ----------
    duration_s : float
        The video's duration (frames / fps), seconds.
    task : str
        A task level of ``protocol`` (``two_tone`` or ``one_tone`` in the thesis).
    rng : numpy.random.Generator
        Source of randomness (consumed).
    config : ToneConfig
    video_id : str
        For error messages.
    protocol : Protocol, optional
        Whose task levels say which pitches each task plays (default ``thesis2009``).

    Returns
    -------
    list of dict
        ``{"onset_s": float, "pitch": "high" | "low"}`` sorted by onset,
        seconds from the video's first frame. The count is uniform in the
        :func:`tone_limits` range; the onsets are uniform over all placements
        that keep the gap (n sorted uniform draws over the window shortened by
        ``(n - 1) * gap``, the i-th shifted by ``i * gap``). A task of one
        pitch (one-tone): all that pitch. Two pitches (two-tone): each tone
        ``high`` or ``low`` with probability 1/2, conditioned on both pitches
        occurring. A task without pitches: no tones (and no draws).
    """
    pitch_set = (protocol or read_protocol()).task(task).pitches
    if not pitch_set:
        return []
    lim = tone_limits(duration_s, config, video_id=video_id)
    n = int(rng.integers(lim.count_min, lim.count_max + 1))
    slack = (lim.last_onset_s - lim.first_onset_s) - (n - 1) * lim.min_gap_s
    u = np.sort(rng.uniform(0.0, max(slack, 0.0), n))
    onsets = lim.first_onset_s + u + lim.min_gap_s * np.arange(n)
    if len(pitch_set) == 1:
        pitches = [pitch_set[0]] * n
    else:
        # Each tone high or low with equal chance, drawn again if all came out the same pitch.
        while True:
            pitches = ["high" if h else "low" for h in rng.random(n) < 0.5]
            if len(set(pitches)) == 2:
                break
    return [{"onset_s": float(t), "pitch": str(p)} for t, p in zip(onsets, pitches)]


def _check_run(run: Any) -> int:
    if not isinstance(run, (int, np.integer)) or isinstance(run, bool) or run < 0:
        raise InputError(f"run: expected a non-negative whole run number, got {run!r}")
    return int(run)


def _check_seed(seed: Any) -> int:
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise InputError(f"seed: expected a non-negative integer, got {seed!r}")
    return int(seed)


def make_schedule(run: int, stimulus_set, *, seed: int | None = None,
                  tone_config: ToneConfig | None = None, protocol: Protocol | None = None) -> dict:
    """The schedule of one run: ``schedule.json`` content (``wisar-schedule/1``,
    :mod:`wisar_common.formats.schedule`, docs/formats.md).

    Parameters
    ----------
    run : int
        The run (participant) number, >= 0; design row = ``run % protocol.block_size``.
    stimulus_set : stimuli.stimulus_set.StimulusSet
        Must hold the protocol's study videos numbered 1..N and at least one training video.
    seed : int, optional
        Default: the run number. Recorded in the schedule.
    tone_config : ToneConfig, optional
        Default: the protocol's ``[tones]``.
    protocol : Protocol, optional
        The design (default: the preset ``thesis2009``). Copied into the schedule.

    Returns
    -------
    dict
        Keys ``format, run, seed, table_row, set {name, manifest_sha256},
        tone_config, training, trials, protocol``; ``training`` is pass 1
        (:func:`training_pass`), ``trials`` the N study trials in viewing
        order, each ``{position, video_id, number, code, display, task,
        tones}``; ``protocol`` is ``{name, sha256, text}``.

    Raises
    ------
    InputError
        For a bad run number or seed, a set without study videos 1..N or
        without training videos, or a video too short for the tones.
    """
    protocol = protocol or read_protocol()
    tone_config = protocol.tone_config if tone_config is None else tone_config
    run = _check_run(run)
    seed = run if seed is None else _check_seed(seed)
    study = stimulus_set.study_videos
    numbers = sorted(v.number for v in study)
    n = protocol.study_videos
    if numbers != list(range(1, n + 1)):
        raise InputError(f"{stimulus_set.manifest_path}: expected {n} study videos numbered 1-{n} "
                         f"(the columns of protocol {protocol.name!r}'s design), got numbers {numbers}; fix the "
                         "manifest's 'number' fields or use a protocol for this set (--protocol)")
    if not stimulus_set.training_videos:
        raise InputError(f"{stimulus_set.manifest_path}: no training videos (role 'training'); "
                         "the training section needs at least one")
    row = protocol.row(run)
    rng = np.random.default_rng(np.random.SeedSequence([seed, _STUDY_STREAM]))
    trials = []
    for position, video in enumerate(_study_order(run, study, protocol, rng), start=1):
        code = protocol.table[row][video.number - 1]
        cell = protocol.cell(code)
        display, task = cell.display, cell.task
        config = protocol.trial_tone_config(dict(cell.factors), tone_config) if cell.factors else tone_config
        tones = make_tones(video.duration_s, task, rng, config=config, video_id=video.id, protocol=protocol)
        trial = {"position": position, "video_id": video.id, "number": video.number, "code": code,
                 "display": display, "task": task, "tones": tones}
        if cell.factors:  # the extra factors' levels (a protocol with [[factors]]; the thesis has none)
            trial["factors"] = dict(cell.factors)
        trials.append(trial)
    schedule = {
        "format": SCHEDULE_FORMAT,
        "run": run,
        "seed": seed,
        "table_row": row,
        "set": {"name": stimulus_set.name, "manifest_sha256": stimulus_set.manifest_sha256()},
        "tone_config": tone_config.to_dict(),
        "training": [],
        "trials": trials,
        "protocol": protocol.to_record(),
    }
    schedule["training"] = training_pass(schedule, 1, stimulus_set, protocol=protocol)
    return schedule


def _study_order(run: int, study, protocol: Protocol, rng: np.random.Generator) -> list:
    """The study videos in viewing order under the protocol's ``design.order``.

    ``random`` draws a permutation from ``rng`` (the study stream: the thesis); ``fixed``,
    ``latin`` and ``williams`` take the order from the run (:meth:`Protocol.video_order`) and
    draw nothing, so the tones that follow are the stream's first draws.
    """
    numbers = protocol.video_order(run)
    if numbers is None:
        return [study[int(idx)] for idx in rng.permutation(len(study))]
    by_number = {v.number: v for v in study}
    return [by_number[n] for n in numbers]


def _training_videos(stimulus_set, protocol: Protocol, rng: np.random.Generator) -> list:
    """The training videos of one pass in viewing order, before repeating them to fill the pass.

    ``training.videos = "all"`` (the thesis) or a count ``k``: a permutation of the set's training
    videos (the first ``k`` of it); a list of ids: those videos, permuted.
    """
    videos = list(stimulus_set.training_videos)
    if not videos:
        raise InputError(f"{stimulus_set.manifest_path}: no training videos (role 'training')")
    chosen = protocol.training.videos
    if isinstance(chosen, tuple):
        by_id = {v.id: v for v in videos}
        unknown = [i for i in chosen if i not in by_id]
        if unknown:
            raise InputError(f"{stimulus_set.manifest_path}: protocol {protocol.name!r} training.videos names "
                             f"{unknown[0]!r}, which is not a training video of the set; its training videos are "
                             f"{sorted(by_id)}")
        videos = [by_id[i] for i in chosen]
    elif isinstance(chosen, int) and chosen > len(videos):
        raise InputError(f"{stimulus_set.manifest_path}: protocol {protocol.name!r} training.videos = {chosen}, but "
                         f"the set has {len(videos)} training videos; lower it or add training videos")
    shown = [videos[int(i)] for i in rng.permutation(len(videos))]
    return shown[:chosen] if isinstance(chosen, int) else shown


def training_pass(schedule: Mapping[str, Any], pass_index: int, stimulus_set, *,
                  protocol: Protocol | None = None) -> list[dict]:
    """Training pass ``pass_index`` (1, 2, ...) of a schedule, the same every time it is asked for.

    The protocol's training rule (``[training]``) says which videos, which
    cells and how many trials. The thesis' rule (``videos = "all"``, ``cells =
    "spread"``, no ``trials``): each pass shows every training video, every
    display level and every task level at least once (thesis 3.4: both display
    methods and both tone tasks), in random order: ``n = max(training videos,
    display levels, task levels)`` trials, the videos repeated in turn to fill
    them, display ``i % levels`` and task ``i % levels`` each shuffled. In the
    thesis (two training videos, two displays, two tasks) that is two trials,
    one per video, one with each display and one with each task. ``cells =
    "all"``: ``n >= cells`` trials, cell ``i % cells`` shuffled (displays and
    tasks together). ``trials = T``: ``n = T`` (at least the videos shown).

    Parameters
    ----------
    schedule : dict
        A schedule from :func:`make_schedule` or
        :func:`wisar_common.formats.schedule.load_schedule`
        (its ``seed``, ``tone_config`` and ``protocol`` are used).
    pass_index : int
        1 for the first pass.
    stimulus_set : StimulusSet
    protocol : Protocol, optional
        The schedule's protocol, when the caller has it parsed already (default: read from the schedule).

    Returns
    -------
    list of dict
        ``{"index": 1.., "video_id", "display", "task", "tones"}`` in viewing order.
    """
    if not isinstance(pass_index, (int, np.integer)) or isinstance(pass_index, bool) or pass_index < 1:
        raise InputError(f"pass_index: expected a training pass number 1, 2, ..., got {pass_index!r}")
    seed = _check_seed(schedule.get("seed"))
    config = ToneConfig.from_dict(schedule.get("tone_config", {}))
    protocol = protocol or schedule_protocol(schedule)
    displays, tasks, rule = protocol.display_keys, protocol.task_keys, protocol.training
    rng = np.random.default_rng(np.random.SeedSequence([seed, _TRAINING_STREAM, int(pass_index)]))
    shown = _training_videos(stimulus_set, protocol, rng)
    need = len(protocol.cells) if rule.cells == "all" else \
        max(len(displays), len(tasks), *(len(f.levels) for f in protocol.factors))
    if rule.trials is not None and rule.trials < len(shown):
        raise InputError(f"{stimulus_set.manifest_path}: protocol {protocol.name!r} training.trials = {rule.trials} "
                         f"cannot show the set's {len(shown)} training videos once per pass; raise it or name the "
                         "videos (training.videos)")
    n = rule.trials if rule.trials is not None else max(need, len(shown))
    if len(shown) < n:
        shown = shown * n
        shown = shown[:n]
    if rule.cells == "all":
        cells = [protocol.cells[i % len(protocol.cells)] for i in range(n)]
        cells = [cells[int(i)] for i in rng.permutation(n)]
        shown_displays, shown_tasks = [c.display for c in cells], [c.task for c in cells]
        shown_levels = [dict(c.factors) for c in cells]
    else:
        shown_displays = [displays[i % len(displays)] for i in range(n)]
        shown_tasks = [tasks[i % len(tasks)] for i in range(n)]
        shown_displays = [shown_displays[int(i)] for i in rng.permutation(n)]
        shown_tasks = [shown_tasks[int(i)] for i in rng.permutation(n)]
        shown_levels = [{} for _ in range(n)]
        for f in protocol.factors:  # each extra factor's levels spread evenly too, shuffled on their own
            keys = [f.levels[i % len(f.levels)].key for i in range(n)]
            for levels, i in zip(shown_levels, rng.permutation(n)):
                levels[f.key] = keys[int(i)]
    out = []
    for index, (video, display, task, levels) in enumerate(zip(shown, shown_displays, shown_tasks, shown_levels),
                                                           start=1):
        trial_config = protocol.trial_tone_config(levels, config) if levels else config
        tones = make_tones(video.duration_s, task, rng, config=trial_config, video_id=video.id, protocol=protocol)
        item = {"index": index, "video_id": video.id, "display": display, "task": task, "tones": tones}
        if levels:
            item["factors"] = levels
        out.append(item)
    return out


def schedule_summary(schedule: Mapping[str, Any]) -> str:
    """A schedule as a short text table, for people (``wisar schedule`` can print it beside the JSON).

    One header line (run, seed, design row, protocol, set), then one line per
    training trial of pass 1 and per study trial: position, video, study
    number, code, display, task, the tone counts per pitch and the onsets in
    seconds from the video's first frame.
    """
    s = schedule
    protocol = s.get("protocol", {}).get("name", "thesis2009")
    lines = [f"run {s['run']}  seed {s['seed']}  design row {s['table_row']}  protocol {protocol}  "
             f"set {s['set']['name']}"]

    def row(label: str, item: Mapping[str, Any]) -> str:
        tones = item["tones"]
        n_high = sum(t["pitch"] == "high" for t in tones)
        n_low = len(tones) - n_high
        onsets = " ".join(f"{t['onset_s']:.2f}{'H' if t['pitch'] == 'high' else 'L'}" for t in tones)
        code = item.get("code", "--")
        number = item.get("number") if item.get("number") is not None else "-"
        levels = "".join(f"{item.get('factors', {}).get(f, ''):<10}" for f in factor_keys)
        return (f"{label:<12}{item['video_id']:<10}{number!s:<4}{code:<5}{item['display']:<14}{item['task']:<10}"
                f"{levels}high {n_high} low {n_low}  at {onsets}")

    factor_keys = schedule_protocol(s).factor_keys if s.get("protocol") else ()
    lines.append(f"{'trial':<12}{'video':<10}{'no':<4}{'code':<5}{'display':<14}{'task':<10}"
                 + "".join(f"{f:<10}" for f in factor_keys) + "tones (s)")
    for item in s["training"]:
        lines.append(row(f"training {item['index']}", item))
    for item in s["trials"]:
        lines.append(row(f"study {item['position']}", item))
    return "\n".join(lines)
