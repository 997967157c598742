"""Rendered rig sets shared by the calibration tests (rendered once per test session)."""

from __future__ import annotations

from pathlib import Path

_CACHE: dict[tuple, tuple[Path, dict]] = {}


def rendered_set(tmp_path_factory, *, pairs: int, seed: int, rows: int = 7, cols: int = 9,
                 spacing_m: float = 0.1, distance_m: tuple[float, float] | None = None) -> tuple[Path, dict]:
    """Render (or reuse) a rig set; returns (folder, truth dict)."""
    from stimuli.synthetic.rig import PoseRange, render_rig_set

    key = (pairs, seed, rows, cols, spacing_m, distance_m)
    if key not in _CACHE:
        out = tmp_path_factory.mktemp(f"rig_{rows}x{cols}_s{seed}")
        poses = PoseRange() if distance_m is None else PoseRange(distance_m=distance_m)
        truth = render_rig_set(out, pairs=pairs, seed=seed, rows=rows, cols=cols, spacing_m=spacing_m, poses=poses)
        _CACHE[key] = (out, truth)
    return _CACHE[key]
