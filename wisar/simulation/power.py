"""Power curves: how often a study of N participants finds the display effect, for a range of N.

``wisar power --runs 8-64:4`` simulates ``--reps`` studies for every N with
the vectorised fast path (:func:`wisar.simulation.fast.draw_study`: the
participant model of ``wisar simulate``, drawn for whole studies at once, no
runner and no pixels) and tests each with the analysis' model,
``response ~ display * task + video + position + (1 | run)``: the Type III F
test of ``display`` at p < alpha. The study's design is subject-balanced (each
run sees every video and position once and each display x task twice), so the
test is the closed form of :mod:`analysis.balanced`, which gives the REML
fit's F and p (to 1e-8; tests/test_balanced.py); a design or response that is
not balanced and complete falls back to :func:`analysis.mixed.fit_mixed`.

Randomness: replication ``k`` of study size ``N`` draws from
``numpy.random.default_rng(SeedSequence([seed, STREAM_POWER, N, k]))``, so
its result does not depend on which process, machine or chunk runs it: the
curve is the same for a seed with ``--jobs 1``, ``--jobs 8`` or a Dask cluster
(``--scheduler ADDRESS``, the optional extra ``wisar-fusion[cluster]``).

The study of size N uses the schedules of runs ``first_run .. first_run + N - 1``
(the schedules that study would really get: Table 3.1 row ``run % 4``, its
video order and tones); each replication draws new participants for them.
"""

from __future__ import annotations

import dataclasses
import html
import math
import os
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from analysis.balanced import BalancedTests, balanced_tests
from analysis.mixed import fit_mixed
from wisar_common.errors import InputError
from wisar_common.outputs import dumps_json
from wisar_common.processes import ignoring_sigint, worker_context
from wisar_common.progress import progress
from wisar.simulation.fast import FAST_RESPONSES, StudyDesign, draw_study, study_design
from wisar.simulation.params import ParticipantParams, check_levels, load_params
from wisar.simulation.profiles import study_inputs
from wisar.simulation.streams import STREAM_POWER

#: The responses of the thesis' Tables 2.1 and 2.2 (the default curves).
DEFAULT_RESPONSES = ("false_positives", "miscounted_tones")

#: Responses whose display effect ``--effect`` can set, and the display level parameter it sets
#: (LEVEL's value = RATIO x the reference level's; in the thesis LEVEL is side_by_side, the reference combined).
EFFECT_PARAMETERS = {
    "false_positives": "false_alarms_per_min",
    "miscounted_tones": "tone_error_factor",
}

_FACTORS = ("display", "task", "video", "position")


# --------------------------------------------------------------------------- arguments

#: The largest study size and the most sizes ``--runs`` may ask for (a curve needs a few dozen points).
MAX_STUDY_SIZE = 10_000
MAX_STUDY_SIZES = 200
#: The largest display effect ratio ``--effect`` takes (and its inverse the smallest): a factor of 100
#: between the two displays is far beyond any effect a study would look for.
MAX_EFFECT_RATIO = 100.0


def parse_study_sizes(text: str, *, allow_unbalanced: bool = False, block_size: int = 4) -> list[int]:
    """Study sizes from ``"8-64:4"`` (A to B in steps of S), ``"8-64"`` (step 4), ``"32"`` or a list ``"8,16,32"``.

    Raises
    ------
    InputError
        A part that is not a size or range, a range with B < A, a step < 1,
        a size < ``block_size``, a size named twice, or (without ``allow_unbalanced``) a
        size that is not a multiple of ``block_size`` (the protocol's block: 4 in the thesis,
        whose Table 3.1 has 4 rows; only multiples give every video x condition pairing equally
        often). A range without a step steps by ``block_size``.
    """
    sizes: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part:
                span, _, step_text = part.partition(":")
                a, b = (int(x) for x in span.split("-", 1))
                step = int(step_text) if step_text else block_size
            else:
                if ":" in part:
                    raise ValueError
                a = b = int(part)
                step = 1
        except ValueError:
            raise InputError(f"--runs: expected study sizes like 8-64:4 (from 8 to 64 in steps of 4), 32 or "
                             f"8,16,32, got {text!r} (the part {part!r} is not one)") from None
        if step < 1:
            raise InputError(f"--runs: the step of {part!r} must be >= 1, got {step}")
        if b < a:
            raise InputError(f"--runs: a range A-B needs A <= B, got {part!r}; write e.g. {b}-{a}")
        if b > MAX_STUDY_SIZE:
            raise InputError(f"--runs: a study of {b} participants is beyond what the simulation is for (at most "
                             f"{MAX_STUDY_SIZE}); the thesis' study had 32: give sizes like 8-64:4")
        if len(sizes) + len(range(a, b + 1, step)) > MAX_STUDY_SIZES:
            raise InputError(f"--runs: {text!r} makes more than {MAX_STUDY_SIZES} study sizes; a curve needs a few "
                             f"dozen: use a larger step (e.g. 8-400:8)")
        sizes.extend(range(a, b + 1, step))
    if not sizes:
        raise InputError(f"--runs: no study sizes in {text!r}")
    small = [n for n in sizes if n < block_size]
    if small:
        raise InputError(f"--runs: a study needs at least {block_size} participants (one per row of the "
                         f"protocol's design), got {small[0]}")
    if len(set(sizes)) != len(sizes):
        raise InputError(f"--runs: {text!r} names a study size twice")
    if not allow_unbalanced:
        odd = [n for n in sizes if n % block_size]
        if odd:
            raise InputError(f"--runs: {odd[0]} is not a multiple of {block_size} (the protocol's block size), so "
                             f"the design's rows would not be used equally often; use multiples of {block_size} "
                             f"(e.g. {2 * block_size}-{8 * block_size}:{block_size}) or pass --allow-unbalanced")
    return sorted(sizes)


def _default_protocol(protocol):
    from stimuli.fusion.modes import read_protocol  # the default design only when none is given

    return protocol or read_protocol()


def effect_target(name: str, protocol) -> tuple[str, str, str]:
    """``"RESPONSE"`` or ``"RESPONSE:LEVEL"`` -> ``(response, level, reference)``.

    The reference is the first display level of the protocol's ``[analysis] display_order``
    (the thesis: ``combined``); ``RESPONSE`` alone names the one other level and needs a protocol
    of two display levels (the thesis: ``side_by_side``).

    Raises
    ------
    InputError
        One line starting ``--effect:`` naming the responses or the display levels it knows.
    """
    response, _, level = str(name).partition(":")
    response, level = response.strip(), level.strip()
    if response not in EFFECT_PARAMETERS:
        raise InputError(f"--effect: the display effect can be set for {', '.join(EFFECT_PARAMETERS)}, "
                         f"got {response!r}; other responses follow --params")
    reference, *others = protocol.display_order
    if not level:
        if len(others) != 1:
            raise InputError(f"--effect: {response}: protocol {protocol.name!r} has {len(protocol.display_order)} "
                             f"display levels; name the level as {response}:LEVEL=RATIO (LEVEL / {reference}), "
                             f"LEVEL one of {', '.join(others) or '(none: one display level has no display effect)'}")
        level = others[0]
    if level not in others:
        known = ", ".join(others) or "(none)"
        what = "the reference level" if level == reference else "not a display level of the protocol"
        raise InputError(f"--effect: {response}:{level}: {level!r} is {what}; the ratio is LEVEL / {reference} "
                         f"(the first of [analysis] display_order), LEVEL one of {known}")
    return response, level, reference


def parse_effects(items: Sequence[str] | None, protocol=None) -> dict[str, float]:
    """``["false_positives=1.5", "miscounted_tones:visible=2", ...]`` -> ``{name: ratio}``.

    Each name is ``RESPONSE`` or ``RESPONSE:LEVEL`` (:func:`effect_target`); the ratio is the mean
    of LEVEL over the mean of the reference display level (the thesis: side-by-side / combined).
    ``protocol`` default: the preset ``thesis2009``.

    Raises
    ------
    InputError
        A malformed item, a response whose effect cannot be set, an unknown or reference level, a
        ratio that is not a number > 0, or an effect named twice.
    """
    protocol = _default_protocol(protocol) if items else protocol
    out: dict[str, float] = {}
    targets: dict[tuple[str, str], str] = {}
    for item in items or ():
        name, sep, value = str(item).partition("=")
        name = name.strip()
        if not sep:
            raise InputError(f"--effect: expected RESPONSE=RATIO or RESPONSE:LEVEL=RATIO such as "
                             f"false_positives=1.32, got {item!r}")
        response, level, reference = effect_target(name, protocol)
        try:
            ratio = float(value)
        except ValueError:
            ratio = math.nan
        if not (math.isfinite(ratio) and 1 / MAX_EFFECT_RATIO <= ratio <= MAX_EFFECT_RATIO):
            raise InputError(f"--effect: {name}: expected a ratio {level} / {reference} from "
                             f"{1 / MAX_EFFECT_RATIO:g} to {MAX_EFFECT_RATIO:g} (1 = no effect), got {value!r}")
        if (response, level) in targets:
            again = name if targets[response, level] == name else f"as {targets[response, level]} and {name}"
            raise InputError(f"--effect: {response} of {level} given twice ({again})")
        targets[response, level] = name
        out[name] = ratio
    return out


def apply_effects(params: ParticipantParams, effects: Mapping[str, float], protocol=None) -> ParticipantParams:
    """Participant parameters with the display effects of ``effects`` (see :data:`EFFECT_PARAMETERS`).

    ``false_positives[:LEVEL]=R``: LEVEL's false-alarm rate is R times the reference level's (which
    is kept), so the mean false positives per video differ by exactly that ratio.
    ``miscounted_tones[:LEVEL]=R``: each tone is mis-handled R times as often with LEVEL as with the
    reference; the ratio of the mean miscounted tones comes out a little smaller where the
    per-trial error probability reaches its cap ``tones.max_prob``. The changed level is kept as
    its own ``levels`` entry (:meth:`ParticipantParams.display_level` reads it first).
    """
    protocol = _default_protocol(protocol) if effects else protocol
    for name, ratio in effects.items():
        response, level, reference = effect_target(name, protocol)
        field_name = EFFECT_PARAMETERS[response]
        changed = dataclasses.replace(params.display_level(level),
                                      **{field_name: ratio * getattr(params.display_level(reference), field_name)})
        levels = tuple(e for e in params.levels if (e[0], e[1]) != ("display", level))
        params = dataclasses.replace(params, levels=levels + (("display", level, changed),))
    return params


def mean_columns(protocol) -> tuple[list[str], list[str]]:
    """The power table's mean and ratio columns of a protocol's display levels.

    Means: ``mean_<level>`` per level of ``[analysis] display_order``. Ratios over the first
    (reference) level: ``ratio`` when there are two levels (the thesis: side-by-side / combined),
    else ``ratio_<level>`` per other level.
    """
    order = list(protocol.display_order)
    ratios = ["ratio"] if len(order) == 2 else [f"ratio_{d}" for d in order[1:]]
    return [f"mean_{d}" for d in order], ratios


# --------------------------------------------------------------------------- one chunk of replications

@dataclass(frozen=True)
class PowerChunk:
    """Replications ``start .. stop - 1`` of study size ``design.n_runs`` (what a worker needs; picklable)."""

    design: StudyDesign
    tests: BalancedTests | None
    responses: tuple[str, ...]
    seed: int
    start: int
    stop: int
    fixed: str  # the model's fixed part (the protocol's [analysis] fixed)
    levels: tuple[str, ...]  # the display levels whose means are kept ([analysis] display_order)
    factors: tuple[str, ...] = _FACTORS  # the model's factor columns (and the protocol's extra factors)


def replication_rng(seed: int, n_runs: int, rep: int) -> np.random.Generator:
    """The generator of replication ``rep`` of study size ``n_runs`` (independent of the engine)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), STREAM_POWER, int(n_runs), int(rep)]))


def run_chunk(chunk: PowerChunk) -> dict:
    """Simulate and test the replications of ``chunk``.

    Returns
    -------
    dict
        ``n_runs, start, stop`` and arrays of shape (reps, n_responses):
        ``p``, ``F``, ``den_df``, ``mean_<level>`` per display level of ``chunk.levels``,
        ``closed_form`` (bool: the closed-form test was used, else the REML
        fit). ``p`` is NaN for a response that is constant in a study.
    """
    design = chunk.design
    reps = chunk.stop - chunk.start
    k = len(chunk.responses)
    means = [f"mean_{d}" for d in chunk.levels]
    out = {name: np.full((reps, k), np.nan) for name in ("p", "F", "den_df", *means)}
    out["closed_form"] = np.zeros((reps, k), bool)
    displays = design.trials["display"].to_numpy()
    shown = [displays == d for d in chunk.levels]
    for i, rep in enumerate(range(chunk.start, chunk.stop)):
        draws = draw_study(design, replication_rng(chunk.seed, design.n_runs, rep))
        y = np.column_stack([draws[r] for r in chunk.responses])
        for name, mask in zip(means, shown):
            out[name][i] = np.nanmean(y[mask], axis=0)
        varies = np.nanmax(y, axis=0) > np.nanmin(y, axis=0)
        complete = ~np.isnan(y).any(axis=0)
        fast = varies & complete & (chunk.tests is not None)
        if fast.any():
            res = chunk.tests.ftest(y[:, fast], "display")
            out["p"][i, fast], out["F"][i, fast], out["den_df"][i, fast] = res["p"], res["F"], res["den_df"]
            out["closed_form"][i, fast] = True
        for j in np.flatnonzero(varies & ~fast):
            p, f, den = _reml_display_test(design.trials, y[:, j], chunk.fixed, chunk.factors)
            out["p"][i, j], out["F"][i, j], out["den_df"][i, j] = p, f, den
    out.update(n_runs=design.n_runs, start=chunk.start, stop=chunk.stop)
    return out


def _reml_display_test(trials: pd.DataFrame, y: np.ndarray, fixed: str,
                       factors=_FACTORS) -> tuple[float, float, float]:
    """p, F, df of the display term from the REML fit (the general path)."""
    data = trials.assign(__y=y)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = fit_mixed(data, "__y", fixed, "run", factors=list(factors))
            row = fit.anova().set_index("term").loc["display"]
        return float(row["p"]), float(row["F"]), float(row["den_df"])
    except (ValueError, np.linalg.LinAlgError, RuntimeError):
        return math.nan, math.nan, math.nan


# --------------------------------------------------------------------------- engines

def _run_local(chunks, jobs: int, show_progress: bool, desc: str) -> list[dict]:
    if jobs <= 1 or len(chunks) <= 1:
        it = map(run_chunk, chunks)
        if show_progress:
            it = progress(it, total=len(chunks), desc=desc)
        return list(it)
    results = []
    # forks of a fork server that imported this module once (wisar_common.processes), started in
    # _submit_ignoring_interrupt with Ctrl-C ignored like the workers
    with ProcessPoolExecutor(max_workers=int(jobs), mp_context=worker_context([__name__])) as pool:
        futures = _submit_ignoring_interrupt(pool, chunks)
        it = as_completed(futures)
        if show_progress:
            it = progress(it, total=len(futures), desc=desc)
        try:
            for fut in it:
                results.append(fut.result())
        except BaseException:  # Ctrl-C or a failed chunk: the chunks not started never start
            workers = list((getattr(pool, "_processes", None) or {}).values())  # (shutdown forgets them)
            pool.shutdown(wait=False, cancel_futures=True)
            # and the running ones stop now: their results are not wanted, and the pool would otherwise be
            # waited for at exit (a chunk takes up to half a minute: Ctrl-C returned only then). A worker
            # ignores SIGINT (below); SIGTERM ends it without a traceback
            for proc in workers:
                proc.terminate()
            raise
    return results


def _submit_ignoring_interrupt(pool, chunks) -> list:
    """Submit every chunk, the worker processes starting with Ctrl-C ignored.

    Ctrl-C reaches every process of the terminal's group: the workers would
    each print a traceback (even one still importing). A process started
    while SIGINT is ignored keeps it ignored (Python leaves an ignored SIGINT
    alone at start-up), so only this process stops, cancelling the rest.
    """
    return ignoring_sigint(lambda: [pool.submit(run_chunk, c) for c in chunks])


#: The address schemes of dask.distributed's communication layers.
DASK_SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")


def connect_scheduler(address: str, *, timeout_s: float = 5.0):
    """A ``dask.distributed.Client`` on the scheduler at ``address``.

    Raises
    ------
    InputError
        dask.distributed is not installed (install the ``cluster`` extra) or
        the scheduler cannot be reached within ``timeout_s``.
    """
    try:
        from distributed import Client
    except ImportError:
        raise InputError("--scheduler needs dask.distributed, which is not installed; install it with "
                         "pip install 'wisar-fusion[cluster]' (or drop --scheduler to use --jobs)") from None
    import re
    import threading

    scheme = address.split("://", 1)[0] if "://" in address else "tcp"
    if scheme not in DASK_SCHEMES or not re.fullmatch(r"(\w+://)?[^\s/:]+(:\d{1,5})?/?", address):
        raise InputError(f"--scheduler {address!r}: not a Dask scheduler address; expected e.g. tcp://host:8786 "
                         f"(schemes {', '.join(DASK_SCHEMES)})")
    # The client is made in a thread with a deadline of our own: a service that accepts the connection but
    # does not speak Dask's protocol (a web server, ssh) can keep Client() waiting far past its timeout.
    box: dict = {}

    def connect() -> None:
        try:
            box["client"] = Client(address, timeout=f"{timeout_s}s")
        except BaseException as exc:  # reported below as one line: any failure to connect is the address's
            box["error"] = exc

    worker = threading.Thread(target=connect, name="wisar-dask-connect", daemon=True)
    worker.start()
    worker.join(timeout_s + 1.0)
    hint = "start one (dask scheduler; dask worker ADDRESS) or drop --scheduler"
    if worker.is_alive():
        raise InputError(f"--scheduler: {address!r} did not answer as a Dask scheduler within {timeout_s + 1:g} s "
                         f"(is it another service?); {hint}")
    if "error" in box:
        exc = box["error"]
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"--scheduler: cannot reach a Dask scheduler at {address!r} within {timeout_s:g} s "
                         f"({msg}); {hint}")
    return box["client"]


def _run_dask(chunks, address, show_progress: bool, desc: str) -> list[dict]:
    from distributed import as_completed as dask_completed  # the optional extra wisar-fusion[cluster]

    client = address if hasattr(address, "submit") else connect_scheduler(str(address))
    try:
        futures = client.map(run_chunk, chunks, pure=False)
        it = dask_completed(futures)
        if show_progress:
            it = progress(it, total=len(futures), desc=desc)
        return [f.result() for f in it]
    finally:
        if client is not address:
            client.close()


# --------------------------------------------------------------------------- the curve

@dataclass(frozen=True)
class PowerCurve:
    """Result of :func:`power_curve`.

    Attributes
    ----------
    table : DataFrame
        One row per study size x response: ``n_runs, response, power, ci_low,
        ci_high`` (95 % Wilson interval of the Monte Carlo estimate),
        ``significant, tested, reps, closed_form`` (replications tested with
        the closed form), ``mean_<level>`` per display level and ``ratio``
        (or ``ratio_<level>``: :func:`mean_columns`; the thesis: ``mean_combined,
        mean_side_by_side, ratio`` = side-by-side / combined, the simulated effect), ``median_p``.
    per_rep : DataFrame
        ``n_runs, rep, response, p, F, den_df, closed_form, mean_<level>...``.
    smallest : DataFrame
        Per response: ``response, target, n_runs`` (smallest simulated N whose
        estimated power reaches the target; NaN if none) and ``n_runs_ci``
        (smallest N whose interval's lower end reaches it).
    settings : dict
        What was simulated (reps, alpha, seed, effects, target, engine...).
    display_labels : dict
        Display level key -> label, in ``[analysis] display_order`` (the first is the reference of
        the ratios); the columns ``mean_<key>`` of ``table``.
    """

    table: pd.DataFrame
    per_rep: pd.DataFrame
    smallest: pd.DataFrame
    settings: dict = field(default_factory=dict)
    display_labels: dict = field(default_factory=dict)


def wilson_interval(k: np.ndarray, n: np.ndarray, *, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval of a binomial proportion ``k / n`` (arrays; NaN where n = 0)."""
    from scipy import stats  # imported here: about 1 s at import time, for every `wisar` command

    z = stats.norm.ppf(0.5 + level / 2)
    k, n = np.asarray(k, float), np.asarray(n, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        phat = k / n
        centre = (phat + z * z / (2 * n)) / (1 + z * z / n)
        half = z * np.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    lo = np.where(k == 0, 0.0, np.clip(centre - half, 0, 1))  # exact ends (no rounding residue)
    hi = np.where(k == n, 1.0, np.clip(centre + half, 0, 1))
    return lo, hi


def power_curve(sizes: Sequence[int], *, reps: int = 1000, params=None, params_path=None, set_path=None,
                duration_s: float = 60.0, effects: Mapping[str, float] | None = None,
                responses: Sequence[str] = DEFAULT_RESPONSES, alpha: float = 0.05, target: float = 0.8,
                seed: int = 0, first_run: int = 1, jobs: int = 1, scheduler=None, chunk_reps: int | None = None,
                show_progress: bool = True, protocol=None) -> PowerCurve:
    """Power of the display test for each study size in ``sizes``.

    Parameters
    ----------
    sizes : sequence of int
        Participants per study (>= 4; multiples of 4 keep Table 3.1 balanced).
    reps : int
        Simulated studies per size.
    params : ParticipantParams, optional
        Overrides ``params_path``.
    params_path, set_path, duration_s
        Participant parameters (TOML; None = defaults), stimulus set (None =
        :func:`wisar.simulation.profiles.thesis_like_videos` of ``duration_s`` s).
    effects : mapping, optional
        ``{"RESPONSE[:LEVEL]": ratio}``, see :func:`apply_effects`; None/empty = the
        parameters' (the thesis') effects.
    responses : sequence of str
        Columns of :data:`wisar.simulation.fast.FAST_RESPONSES` to test.
    alpha, target : float
        Significance level; the power the smallest N must reach.
    seed, first_run : int
    jobs : int
        Local worker processes (1 = in this process).
    scheduler : str or distributed.Client, optional
        Run the chunks on this Dask cluster instead of local processes.
    chunk_reps : int, optional
        Replications per unit of work (default: about 4 units per worker).
    show_progress : bool
    protocol : Protocol, optional
        The study's design (default the preset ``thesis2009``): its schedules, its levels (each needs
        participant parameters), its model's fixed terms.
    """
    sizes = [int(n) for n in sizes]
    if not sizes or min(sizes) < 2:
        raise InputError(f"--runs: study sizes must be >= 2, got {sizes}")
    responses = tuple(dict.fromkeys(responses))
    bad = [r for r in responses if r not in FAST_RESPONSES]
    if bad:
        raise InputError(f"--response: {bad[0]!r} is not a simulated response; expected one of "
                         f"{', '.join(FAST_RESPONSES)}")
    if not 0 < alpha < 1:
        raise InputError(f"--alpha: expected a significance level between 0 and 1, got {alpha}")
    if not 0 < target < 1:
        raise InputError(f"--target: expected a power between 0 and 1, got {target}")
    effects = dict(effects or {})
    base = load_params(params_path) if params is None else params
    protocol = _default_protocol(protocol)
    prm = apply_effects(base, effects, protocol)
    check_levels(prm, protocol)
    mean_cols, ratio_cols = mean_columns(protocol)
    videos, schedule = study_inputs(set_path=set_path, duration_s=duration_s, protocol=protocol)
    t0 = time.monotonic()
    chunks = []
    engine_workers = 1 if scheduler is not None else max(1, int(jobs))
    if chunk_reps is None:
        chunk_reps = max(10, min(250, math.ceil(reps * len(sizes) / (4 * max(engine_workers, 2)) / len(sizes))))
    factors = (*_FACTORS, *protocol.factor_keys)  # the model's factor columns, the protocol's extra ones included
    keys = {k.kind: k.keys for k in protocol.targets.kinds}
    for n in sizes:
        design = study_design(prm, runs=range(first_run, first_run + n), videos=videos, schedule=schedule, keys=keys)
        tests = balanced_tests(design.trials, protocol.fixed, "run", factors=list(factors))
        for start in range(0, reps, chunk_reps):
            chunks.append(PowerChunk(design, tests, responses, int(seed), start, min(reps, start + chunk_reps),
                                     protocol.fixed, tuple(protocol.display_order), factors))
    desc = f"wisar power: {len(sizes)} study sizes x {reps} studies"
    if scheduler is not None:
        results = _run_dask(chunks, scheduler, show_progress, desc)
        engine = "dask"
    else:
        results = _run_local(chunks, int(jobs), show_progress, desc)
        engine = "local" if int(jobs) > 1 else "in-process"
    results.sort(key=lambda r: (r["n_runs"], r["start"]))
    frames = []
    for r in results:
        reps_idx = np.arange(r["start"], r["stop"])
        for j, resp in enumerate(responses):
            frames.append(pd.DataFrame({"n_runs": r["n_runs"], "rep": reps_idx, "response": resp,
                                        "p": r["p"][:, j], "F": r["F"][:, j], "den_df": r["den_df"][:, j],
                                        "closed_form": r["closed_form"][:, j],
                                        **{c: r[c][:, j] for c in mean_cols}}))
    per_rep = pd.concat(frames, ignore_index=True)
    per_rep["response"] = pd.Categorical(per_rep["response"], categories=list(responses))
    per_rep = per_rep.sort_values(["n_runs", "response", "rep"], kind="stable").reset_index(drop=True)
    per_rep["response"] = per_rep["response"].astype(str)
    rows = []
    for (n, resp), g in per_rep.groupby(["n_runs", "response"], sort=False):
        tested = int(g["p"].notna().sum())
        sig = int((g["p"] < alpha).sum())
        rows.append({"n_runs": int(n), "response": resp, "power": sig / tested if tested else math.nan,
                     "significant": sig, "tested": tested, "reps": len(g), "closed_form": int(g["closed_form"].sum()),
                     **{c: float(g[c].mean()) for c in mean_cols},
                     "median_p": float(g["p"].median()) if tested else math.nan})
    table = pd.DataFrame(rows)
    lo, hi = wilson_interval(table["significant"], table["tested"])
    table.insert(3, "ci_low", lo)
    table.insert(4, "ci_high", hi)
    for ratio, level in zip(ratio_cols, mean_cols[1:]):
        table[ratio] = table[level] / table[mean_cols[0]]
    small = []
    for resp in responses:
        t = table[table["response"] == resp].sort_values("n_runs")
        hit = t.loc[t["power"] >= target, "n_runs"]
        hit_ci = t.loc[t["ci_low"] >= target, "n_runs"]
        small.append({"response": resp, "target": target,
                      "n_runs": int(hit.iloc[0]) if len(hit) else math.nan,
                      "n_runs_ci": int(hit_ci.iloc[0]) if len(hit_ci) else math.nan})
    settings = {"sizes": sizes, "reps": reps, "alpha": alpha, "target": target, "seed": seed,
                "first_run": first_run, "effects": effects, "responses": list(responses),
                "set": None if set_path is None else str(set_path),
                "duration_s": None if set_path is not None else duration_s,
                "params": None if params_path is None else str(params_path), "engine": engine,
                "protocol": protocol.name,
                "jobs": engine_workers if scheduler is None else None,
                "elapsed_s": time.monotonic() - t0}
    return PowerCurve(table=table, per_rep=per_rep, smallest=pd.DataFrame(small), settings=settings,
                      display_labels={d: protocol.display(d).label for d in protocol.display_order})


# --------------------------------------------------------------------------- outputs

def write_outputs(curve: PowerCurve, out_dir) -> dict[str, Path]:
    """Write ``power_curve.csv``, ``power_per_rep.csv``, ``power_curve.png`` and ``power_curve.html`` into ``out_dir``.

    Files are written under a temporary name and renamed, so an interrupted
    run leaves no half-written file.
    """
    # matplotlib only here: the worker processes of the curve, which import this module, never plot
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out: cannot make the folder {out} ({exc.strerror or exc}); choose another") from None
    paths = {"csv": out / "power_curve.csv", "per_rep": out / "power_per_rep.csv",
             "png": out / "power_curve.png", "html": out / "power_curve.html"}

    def replace(tmp: Path, final: Path) -> None:
        os.replace(tmp, final)

    try:
        return _write_all(curve, out, paths, replace, plt)
    except OSError as exc:
        for part in out.glob("*.part*"):
            part.unlink(missing_ok=True)
        raise InputError(f"--out: cannot write the power curve into {out} ({exc.strerror or exc}); "
                         f"free some space or choose another folder") from None


def _write_all(curve, out, paths, replace, plt):

    tmp = paths["csv"].with_suffix(".csv.part")
    curve.table.to_csv(tmp, index=False)
    replace(tmp, paths["csv"])
    tmp = paths["per_rep"].with_suffix(".csv.part")
    curve.per_rep.to_csv(tmp, index=False)
    replace(tmp, paths["per_rep"])

    s = curve.settings
    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=110)
    for resp, g in curve.table.groupby("response", sort=False):
        g = g.sort_values("n_runs")
        line, = ax.plot(g["n_runs"], g["power"], marker="o", ms=3.5, label=resp.replace("_", " "))
        ax.fill_between(g["n_runs"], g["ci_low"], g["ci_high"], color=line.get_color(), alpha=0.2, lw=0)
    ax.axhline(s["target"], color="0.4", ls="--", lw=1)
    ax.text(ax.get_xlim()[0], s["target"] + 0.01, f" target {s['target']:g}", color="0.3", fontsize=8, va="bottom")
    ax.set_xlabel("participants (runs)")
    ax.set_ylabel(f"power (display effect, p < {s['alpha']:g})")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"Power of the display test, {s['reps']} simulated studies per N (95 % Monte Carlo interval)",
                 fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    tmp = paths["png"].with_name("power_curve.part.png")
    fig.savefig(tmp)
    plt.close(fig)
    replace(tmp, paths["png"])

    def fmt(v, spec):
        return "" if (isinstance(v, float) and math.isnan(v)) else format(v, spec)

    labels = curve.display_labels
    keys = list(labels)
    value_cols = [f"mean_{d}" for d in keys] + (["ratio"] if len(keys) == 2 else [f"ratio_{d}" for d in keys[1:]])
    rows = "".join(
        f"<tr><td>{r['n_runs']}</td><td>{html.escape(r['response'])}</td><td>{fmt(r['power'], '.3f')}</td>"
        f"<td>[{fmt(r['ci_low'], '.3f')}, {fmt(r['ci_high'], '.3f')}]</td>"
        + "".join(f"<td>{fmt(r[c], '.3f')}</td>" for c in value_cols)
        + f"<td>{fmt(r['median_p'], '.4f')}</td><td>{r['tested']}</td></tr>"
        for r in curve.table.to_dict("records"))
    ratio_heads = (["ratio"] if len(keys) == 2 else
                   [f"ratio {labels[d].lower()} / {labels[keys[0]].lower()}" for d in keys[1:]])
    heads = "".join(f"<th>{html.escape(h)}</th>" for h in [f"mean {labels[d].lower()}" for d in keys] + ratio_heads)
    small = "".join(
        f"<li><b>{html.escape(r.response)}</b>: "
        + (f"N = {int(r.n_runs)} reaches power {r.target:g}" if not math.isnan(r.n_runs)
           else f"no simulated N reaches power {r.target:g}")
        + ("" if math.isnan(r.n_runs_ci) else f" (N = {int(r.n_runs_ci)} with the interval's lower end above it)")
        + "</li>" for r in curve.smallest.itertuples())
    effects = s["effects"] or {}
    effect_text = (", ".join(_effect_words(k, labels) + f" = {v:g}" for k, v in effects.items())
                   if effects else "the thesis' (the participant parameters' defaults)")
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>wisar power: power curve</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 8px;text-align:right}}</style></head><body>
<h1>Power of the display test</h1>
<p>{s['reps']} simulated studies per study size (fast path: the participant model of <code>wisar simulate</code>,
no runner, no pixels); each is tested with <code>response ~ display * task + video + position + (1 | run)</code>,
Type III F test of display at p &lt; {s['alpha']:g}. Effects: {html.escape(effect_text)}. Seed {s['seed']}.
See docs/simulation.md for how to read the curve and what the model assumes.</p>
<img src="power_curve.png" alt="power curve" style="max-width:100%">
<h2>Smallest study reaching the target</h2><ul>{small}</ul>
<h2>Table</h2>
<table><tr><th>N</th><th>response</th><th>power</th><th>95 % interval</th>{heads}<th>median p</th><th>tested</th></tr>{rows}</table>
<p>Settings: <code>{html.escape(dumps_json({k: v for k, v in s.items() if k != 'elapsed_s'}))}</code></p>
</body></html>
"""
    tmp = paths["html"].with_suffix(".html.part")
    tmp.write_text(page, encoding="utf-8")
    replace(tmp, paths["html"])
    return paths


def _effect_words(name: str, labels: Mapping[str, str]) -> str:
    """``false_positives`` -> ``false_positives side-by-side / combined`` (the level / the reference, by label)."""
    keys = list(labels)
    response, _, level = name.partition(":")
    level = level or keys[1]
    return f"{response} {labels[level].lower()} / {labels[keys[0]].lower()}"
