"""The random streams of the simulated participant: every decision draws from its own generator.

:func:`rng_for` seeds a ``numpy.random.Generator`` from ``(seed, run, stream, *keys)``, so a
resumed session, a trial played twice, or the per-trial fast path
(:func:`wisar.simulation.fast.simulate_trials`) get the same draws. The stream numbers below are
part of the seeds: changing one changes every simulated result of that kind.
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np

#: Random streams of :func:`rng_for` (one per kind of decision).
STREAM_SUBJECT = 1
STREAM_FORM = 2
STREAM_TRIAL = 3
STREAM_POST = 4
STREAM_TRAINING = 5
STREAM_TONES = 6
#: Seed stream of the power replications (:func:`wisar.simulation.power.replication_rng`).
STREAM_POWER = 7

#: Phase of a trial in the keys of its streams.
PHASE_CODES = {"training": 1, "study": 2}


def _key_int(key: Any) -> int:
    if key is None:
        return 0
    if isinstance(key, (int, np.integer)):
        return int(key) & 0xFFFFFFFF
    return zlib.crc32(str(key).encode("utf-8"))


def rng_for(seed: int, run: int, stream: int, *keys: Any) -> np.random.Generator:
    """The generator of one decision: seeded from ``(seed, run, stream, *keys)``.

    Strings among ``keys`` are hashed with CRC-32 (stable across processes,
    unlike ``hash``), None counts as 0.
    """
    return np.random.default_rng([_key_int(seed), _key_int(run), int(stream), *(_key_int(k) for k in keys)])
