"""Rendered rig sets of the calibration tests (made once per test session by the ``rig_set`` and
``unseen_rig_set`` fixtures, tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

#: Render options of an "unseen" set, away from the renderer's defaults (``RenderOptions``).
UNSEEN_RENDER = dict(supersample_visible=3, supersample_ir=5, wire_profile="round", noise_scale=1.3,
                     visible_gain=0.85, ir_agc_percentiles=(0.5, 99.5), wire_extension_frac=0.9)


def render_set(out: Path, *, pairs: int, seed: int, rows: int = 7, cols: int = 9, spacing_m: float = 0.1,
               distance_m: tuple[float, float] | None = None) -> tuple[Path, dict]:
    """Render a rig set into ``out``; returns (folder, truth dict)."""
    from stimuli.synthetic.rig import PoseRange, render_rig_set

    poses = PoseRange() if distance_m is None else PoseRange(distance_m=distance_m)
    truth = render_rig_set(out, pairs=pairs, seed=seed, rows=rows, cols=cols, spacing_m=spacing_m, poses=poses)
    return out, truth


def render_unseen_set(out: Path, *, mount: str, pairs: int, seed: int, rows: int = 7, cols: int = 9,
                      spacing_m: float = 0.1, distance_m: tuple[float, float] = (1.0, 2.2),
                      corner_frac: float = 0.4, render: tuple = ()) -> tuple[Path, dict]:
    """A rig set the calibration was not tuned on: a mount preset (``mount_preset``), rigs pushed
    into the corners, and supersampling, wire profile, noise, gain and wire length away from the
    renderer's defaults (``render``: (name, value) pairs overriding :data:`UNSEEN_RENDER`)."""
    from stimuli.synthetic.mount import mount_preset
    from stimuli.synthetic.rig import PoseRange, RenderOptions, render_rig_set

    opts = {**UNSEEN_RENDER, **dict(render)}
    truth = render_rig_set(out, pairs=pairs, seed=seed, mount=mount_preset(mount), rows=rows, cols=cols,
                           spacing_m=spacing_m, render=RenderOptions(**opts),
                           poses=PoseRange(distance_m=distance_m, corner_frac=corner_frac))
    return out, truth


class RayMapCache:
    """``stimuli.synthetic.rig._ray_map`` remembered per (camera, supersampling) for the test run.

    Every ``render_rig_set`` call computes the undistorted ray of every sub-pixel of both cameras first
    (``cv2.undistortPoints`` over 2-5 million points: 1-2 s of CPU for the default mount), and the tests
    render many small sets with the same cameras. The map depends on the camera's size, K and distortion
    and on the supersampling alone, so the same array serves every later call; it is handed out read-only
    (a caller that wrote into it would fail, not change the next render). At most ``size`` maps are kept
    in memory (the largest are about 40 MB), the least recently used dropped first.

    With ``store`` (the run's :class:`tests.helpers.cache.DataCache`, which every worker sees) a map is
    made once in the whole run: the first worker to ask computes it and saves it as ``.npy`` through the
    cache (under its file lock), the others read that file (about 20 ms for the largest) instead.
    """

    def __init__(self, compute, size: int = 6, store=None) -> None:
        self.compute, self.size, self.store = compute, size, store
        self.maps: dict[tuple, object] = {}
        self.computed = 0  # maps made by this process (the others were remembered or read): for the cache's test

    def _make(self, key: tuple, camera, supersample: int):
        if self.store is None:
            self.computed += 1
            return self.compute(camera, supersample)
        import numpy as np

        def save(folder: Path) -> Path:
            self.computed += 1
            np.save(folder / "rays.npy", self.compute(camera, supersample))
            return folder / "rays.npy"

        return np.load(self.store.get("ray-map", save, key=key))

    def __call__(self, camera, supersample: int):
        import numpy as np

        key = (tuple(camera.image_size), np.asarray(camera.K, float).tobytes(),
               np.asarray(camera.dist, float).tobytes(), int(supersample))
        rays = self.maps.pop(key, None)
        if rays is None:
            rays = self._make(key, camera, supersample)
            rays.setflags(write=False)
            while len(self.maps) >= self.size:
                self.maps.pop(next(iter(self.maps)))
        self.maps[key] = rays  # last: the most recently used
        return rays
