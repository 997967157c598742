"""The stimulus set format (``wisar-stimuli/2``): one owner for the manifest, the targets tables and
the set's identity.

A stimulus set is a folder of paired visible + IR videos, their targets CSVs,
a ``calibration.json`` and ``manifest.json``; docs/formats.md describes every
field. Every stage reads a set through this package: ``stimuli.check`` and
``wisar check`` (stage 1), the runner (``study``), the analysis.

- :mod:`~stimuli.stimulus_set.manifest`: the manifest and targets formats
  (:data:`FORMAT`, :data:`TARGET_COLUMNS`, :data:`DETECTABLE_IN`, ...),
  :class:`StimulusSet`, :class:`VideoEntry`, :func:`parse_manifest`,
  :func:`load_set`, :func:`load_targets`.
- :mod:`~stimuli.stimulus_set.identity`: the set's content identity, the
  SHA-256 of every file it names, cached in ``SET/.wisar-content.json``
  (:func:`set_identity`, :func:`compare_identity`, :func:`record_identity`,
  :func:`verify_recorded`) and the rule that manifest paths stay inside the
  set (:func:`path_problem`).
- :mod:`~stimuli.stimulus_set.checks`: validation that lists every problem
  rather than the first (:func:`calibration_problems`,
  :func:`targets_value_problems`, :func:`duplicate_target_ids`), for
  ``wisar check``.

This file only gathers the public names; the submodules import one another
(``manifest`` uses ``identity.path_problem``, ``checks`` uses ``manifest``),
never this file.
"""

from stimuli.stimulus_set.checks import calibration_problems, duplicate_target_ids, targets_value_problems
from stimuli.stimulus_set.identity import (CACHE_FORMAT, CACHE_NAME, combined_sha256, compare_identity,
                                           content_hashes, diff_files, path_problem, record_identity, set_files,
                                           set_identity, verify_recorded)
from stimuli.stimulus_set.manifest import (DETECTABLE_IN, FORMAT, FORMAT_V1, ROLES, TARGET_COLUMNS, TARGET_KINDS,
                                           StimulusSet, VideoEntry, load_set, load_targets, parse_manifest)

__all__ = [
    "CACHE_FORMAT", "CACHE_NAME", "DETECTABLE_IN", "FORMAT", "FORMAT_V1", "ROLES", "TARGET_COLUMNS",
    "TARGET_KINDS", "StimulusSet", "VideoEntry", "calibration_problems", "combined_sha256", "compare_identity",
    "content_hashes", "diff_files", "duplicate_target_ids", "load_set", "load_targets", "parse_manifest",
    "path_problem", "record_identity", "set_files", "set_identity", "targets_value_problems", "verify_recorded",
]
