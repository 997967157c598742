"""Synthetic winter flyovers: the embedded default stimulus set (thesis 2.4, 3.4).

A mini UAV (a five-foot flying wing) flies a straight line at 60-100 m over
procedural winter ground with the mount of :data:`DEFAULT_MOUNT` looking
straight down, image "up" being the direction of flight. One scene model
(the ground textures of :mod:`stimuli.synthetic.terrain`) is rendered into
both cameras from their own poses: the IR camera's pose is the visible
camera's composed with the mount (``R_ir_to_visible``, ``t_ir_to_visible_m``),
so the two videos differ exactly by the mount, and the set's calibration
(made from rig images of the same mount) aligns them.

World frame: x along the flight line, y to its left, z up; the ground is
z = 0; metres. Camera frames are OpenCV's (x right, y down, z forward).

Ground truth is geometric and exact: a targets row is written for every
frame in which the whole target (its drawn outline, see
:meth:`~stimuli.synthetic.terrain.TargetSpec.outline_m`) projects inside both
the visible and the IR image, at least :data:`VIEW_MARGIN_PX` pixels from the
border; its box is the bounding box of the outline's projection in the
visible frame, grown by :data:`BOX_GROWTH_PX` pixels for the optical blur. After rendering,
every row of a hot target is checked to be above the study threshold (150)
in the IR frame and every row of a cold one to be at or below it; the
generator refuses to write a set where that fails.

The default set follows the study (3.4): 8 study videos with 15 targets
(8 people, 7 red circles) and 2 training videos with the same kinds.
Video 4 has a person in view for about two-thirds of a second (Fig. 3.3),
video 5 a cold person with a red circle appearing briefly in the same frames
(Fig. 3.4). Brief appearances are made the way they happen in flight: the
target lies just beyond the edge of the view and a roll gust swings the
view over it; its distance from the track is solved so that it is in view
for the wanted time whatever the video's duration.
"""

from __future__ import annotations

import os
import queue as queue_mod
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np
import pandas as pd

from wisar_common.errors import InputError
from wisar_common.progress import progress
from wisar_common.outputs import write_json_atomic
from stimuli.stimulus_set import FORMAT as STIMULI_FORMAT, TARGET_COLUMNS
from stimuli.synthetic.mount import DEFAULT_MOUNT, Camera, Mount, rotation_from_euler_deg
from stimuli.synthetic.sensors import (GroundProjector, IRSensor, IRSensorConfig, VisibleSensor,
                                       VisibleSensorConfig)
from stimuli.synthetic.terrain import VARIANTS, GroundTextures, TargetSpec, make_ground

TRUTH_FORMAT = "wisar-synthetic-truth/1"
#: The study's IR threshold (thesis 3.4): hot targets are above it in the IR video.
STUDY_THRESHOLD = 150
#: A target counts as in view when its outline is at least this far inside both images, pixels.
VIEW_MARGIN_PX = 2.0
#: Boxes are the outline's projection grown by this much for the optical blur, pixels.
BOX_GROWTH_PX = 2
FPS = 30.0
MIN_DURATION_S = 3.0
MAX_DURATION_S = 600.0

# camera axes in the world for a level aircraft: image x = -y (right of track), image y = -x
# (behind), optical axis = -z (down)
_R_CAM_TO_WORLD_LEVEL = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class TargetPlan:
    """Where a target goes in a video, relative to the flight.

    Attributes
    ----------
    variant : str
        A key of :data:`stimuli.synthetic.terrain.VARIANTS`.
    t_frac : float
        When the camera passes over it, as a fraction of the video (0-1).
    lateral_m : float
        Distance left (+) or right (-) of the ground track, metres. For a
        brief target only its sign is used (the side).
    brief_s : float or None
        If set, the target is in view for about this long (it lies beyond
        the edge of the view; a roll gust brings it in).
    """

    variant: str
    t_frac: float
    lateral_m: float = 0.0
    brief_s: float | None = None


@dataclass(frozen=True)
class VideoPlan:
    """One video of a synthetic set.

    Attributes
    ----------
    video_id : str
    role : str
        ``study`` or ``training``.
    number : int or None
        1..N for study videos (the protocol's design column).
    altitude_m : float
        Height above the ground, metres (60-100).
    speed_mps : float
        Ground speed, m/s.
    targets : tuple of TargetPlan
    sun_azimuth_deg : float
        Where the sun shines from (sets shadows).
    """

    video_id: str
    role: str
    number: int | None
    altitude_m: float
    speed_mps: float
    targets: tuple[TargetPlan, ...]
    sun_azimuth_deg: float = 200.0


T = TargetPlan
#: The default set: 8 study videos holding 8 people and 7 red circles, 2 training videos.
DEFAULT_PLANS: tuple[VideoPlan, ...] = (
    VideoPlan("v1", "study", 1, 70.0, 15.0, (T("white_blanket", 0.3, -6.0), T("red_warm", 0.7, 8.0)), 205.0),
    VideoPlan("v2", "study", 2, 85.0, 16.0, (T("dark_warm", 0.35, 5.0), T("red_cold", 0.7, -10.0)), 150.0),
    VideoPlan("v3", "study", 3, 95.0, 14.5, (T("dark_cold", 0.3, 3.0), T("red_warm", 0.65, -6.0)), 230.0),
    # Fig. 3.3: a person in view for only two-thirds of a second
    VideoPlan("v4", "study", 4, 80.0, 15.5, (T("white_blanket", 0.5, 1.0, brief_s=2 / 3),
                                             T("red_cold", 0.8, -5.0)), 190.0),
    # Fig. 3.4: a cold person, and a red circle appearing quickly in the same frames
    VideoPlan("v5", "study", 5, 75.0, 15.0, (T("dark_cold", 0.5, -4.0),
                                             T("red_warm", 0.52, 1.0, brief_s=1.0)), 215.0),
    VideoPlan("v6", "study", 6, 65.0, 14.0, (T("dark_warm", 0.3, -7.0), T("red_cold", 0.7, 4.0)), 170.0),
    VideoPlan("v7", "study", 7, 90.0, 16.5, (T("white_blanket", 0.35, 8.0), T("red_warm", 0.7, -3.0)), 240.0),
    VideoPlan("v8", "study", 8, 100.0, 15.0, (T("dark_warm", 0.5, -2.0),), 160.0),
    VideoPlan("t1", "training", None, 75.0, 15.0, (T("white_blanket", 0.3, 4.0), T("red_cold", 0.6, -6.0),
                                                    T("dark_cold", 0.85, 2.0)), 200.0),
    VideoPlan("t2", "training", None, 85.0, 15.5, (T("dark_warm", 0.35, -5.0), T("red_warm", 0.7, 6.0)), 185.0),
)
del T


def study_plans(n_study: int) -> tuple[VideoPlan, ...]:
    """The plans of a synthetic set with ``n_study`` study videos (numbered 1..n) and the 2 training videos.

    Up to 8: the first ``n_study`` of :data:`DEFAULT_PLANS` (8 is the default set). Beyond 8, video
    ``k`` repeats the targets of video ``(k - 1) % 8 + 1`` over new ground and a new flight (its own id
    ``v<k>`` seeds its scene), with the sun turned 40 degrees per repeat, for a protocol of more study
    videos (``wisar synth --study-videos 12``, docs/protocols.md).

    Raises
    ------
    InputError
        For fewer than 1 study video.
    """
    if not isinstance(n_study, int) or isinstance(n_study, bool) or n_study < 1:
        raise InputError(f"--study-videos: expected a whole number of study videos >= 1, got {n_study!r}")
    base = [p for p in DEFAULT_PLANS if p.role == "study"]
    training = tuple(p for p in DEFAULT_PLANS if p.role == "training")
    out = []
    for k in range(1, n_study + 1):
        src = base[(k - 1) % len(base)]
        turn = 40.0 * ((k - 1) // len(base))
        out.append(src if k <= len(base) else
                   VideoPlan(f"v{k}", "study", k, src.altitude_m, src.speed_mps, src.targets,
                             (src.sun_azimuth_deg + turn) % 360.0))
    return tuple(out) + training


@dataclass(frozen=True)
class Poses:
    """The visible camera's pose in every frame.

    Attributes
    ----------
    R_world_to_visible : ndarray, shape (N, 3, 3)
    t_world_to_visible_m : ndarray, shape (N, 3)
        X_vis = R X_world + t.
    centre_m : ndarray, shape (N, 3)
        Camera centre in the world, metres.
    roll_pitch_yaw_deg : ndarray, shape (N, 3)
        The aircraft attitude that made R.
    """

    R_world_to_visible: np.ndarray
    t_world_to_visible_m: np.ndarray
    centre_m: np.ndarray
    roll_pitch_yaw_deg: np.ndarray

    def for_ir(self, mount: Mount) -> tuple[np.ndarray, np.ndarray]:
        """World -> IR camera (R (N, 3, 3), t (N, 3)) through the mount: X_ir = R^T (X_vis - t_mount)."""
        Rm = mount.R_ir_to_visible
        R = np.einsum("ji,njk->nik", Rm, self.R_world_to_visible)
        t = (self.t_world_to_visible_m - mount.t_ir_to_visible_m) @ Rm
        return R, t


def _smooth(rng: np.random.Generator, t_s: np.ndarray, *, period_s: float, amplitude: float) -> np.ndarray:
    out = np.zeros_like(t_s)
    for _ in range(3):
        p = period_s * rng.uniform(0.5, 1.5)
        out += rng.uniform(0.4, 1.0) * np.sin(2 * np.pi * t_s / p + rng.uniform(0, 2 * np.pi))
    return out * amplitude / 2.0


def _gust(t_s: np.ndarray, *, centre_s: float, duration_s: float, peak: float) -> np.ndarray:
    """A raised-cosine bump of height ``peak`` lasting ``duration_s`` around ``centre_s``."""
    x = (t_s - centre_s) / duration_s
    return np.where(np.abs(x) < 0.5, peak * 0.5 * (1 + np.cos(2 * np.pi * x)), 0.0)


def gust_duration_s(duration_s: float) -> float:
    """How long a roll gust lasts in a video of ``duration_s`` seconds: 2 s, or 60 % of a shorter video."""
    return min(2.0, 0.6 * duration_s)


def flight_poses(plan: VideoPlan, *, n_frames: int, fps: float, rng: np.random.Generator,
                 gusts: tuple[tuple[float, float], ...] = ()) -> Poses:
    """The flight: straight and level on average, with the small-wing wobble.

    Parameters
    ----------
    gusts : tuple of (centre_s, roll_deg)
        Roll gusts (each lasting :func:`gust_duration_s`).
    """
    t = np.arange(n_frames) / fps
    duration = n_frames / fps
    speed = plan.speed_mps * (1 + _smooth(rng, t, period_s=12.0, amplitude=0.04))
    x = np.concatenate([[0.0], np.cumsum(speed[1:] / fps)])
    y = _smooth(rng, t, period_s=15.0, amplitude=2.0)
    h = plan.altitude_m + _smooth(rng, t, period_s=10.0, amplitude=1.5)
    roll = _smooth(rng, t, period_s=1.8, amplitude=1.0)
    for centre_s, roll_deg in gusts:
        roll = roll + _gust(t, centre_s=centre_s, duration_s=gust_duration_s(duration), peak=roll_deg)
    pitch = _smooth(rng, t, period_s=2.5, amplitude=0.7)
    yaw = _smooth(rng, t, period_s=7.0, amplitude=1.5)
    Rs = np.empty((n_frames, 3, 3))
    ts = np.empty((n_frames, 3))
    C = np.column_stack([x, y, h])
    for i in range(n_frames):
        # attitude about the world axes: roll about x (the flight line), pitch about y, yaw about z
        R_c2w = rotation_from_euler_deg(roll[i], pitch[i], yaw[i]) @ _R_CAM_TO_WORLD_LEVEL
        Rs[i] = R_c2w.T
        ts[i] = -R_c2w.T @ C[i]
    return Poses(Rs, ts, C, np.column_stack([roll, pitch, yaw]))


def project_world(points_m: np.ndarray, R: np.ndarray, t: np.ndarray, camera: Camera) -> np.ndarray:
    """Project world points into every frame.

    Parameters
    ----------
    points_m : ndarray, shape (P, 3)
    R : ndarray, shape (N, 3, 3)
    t : ndarray, shape (N, 3)
        World -> camera.
    camera : Camera

    Returns
    -------
    ndarray, shape (N, P, 2)
        Distorted pixel positions (x, y) (``cv2.projectPoints``).
    """
    cam = np.einsum("nij,pj->npi", R, np.asarray(points_m, float)) + t[:, None, :]
    return camera.project(cam.reshape(-1, 3)).reshape(len(R), len(points_m), 2)


def _inside(px: np.ndarray, camera: Camera, margin: float) -> np.ndarray:
    """(N, P, 2) -> (N,) True when all P points are inside the image with ``margin``."""
    w, h = camera.image_size
    ok = (px[..., 0] >= margin) & (px[..., 0] <= w - 1 - margin) & (px[..., 1] >= margin) & (px[..., 1] <= h - 1 - margin)
    return ok.all(axis=1)


def in_view(outline_m: np.ndarray, poses: Poses, mount: Mount) -> np.ndarray:
    """Frames (bool, (N,)) where the whole outline is inside both the visible and the IR image."""
    vis = project_world(outline_m, poses.R_world_to_visible, poses.t_world_to_visible_m, mount.visible)
    R_ir, t_ir = poses.for_ir(mount)
    ir = project_world(outline_m, R_ir, t_ir, mount.ir)
    return _inside(vis, mount.visible, VIEW_MARGIN_PX) & _inside(ir, mount.ir, VIEW_MARGIN_PX)


def _solve_brief_lateral(make_target: Callable[[float], TargetSpec], poses: Poses, mount: Mount, *,
                         frames_wanted: int, side: float, max_m: float) -> float:
    """Distance from the track (signed by ``side``) at which a target is in view for ``frames_wanted`` frames.

    The count of frames in view falls as the target moves away from the
    track; bisection finds the farthest distance that still gives at least
    ``frames_wanted`` frames.
    """
    def count(d: float) -> int:
        return int(in_view(make_target(side * d).outline_m(), poses, mount).sum())

    lo, hi = 0.0, max_m
    if count(hi) >= frames_wanted:
        raise RuntimeError("brief target: still in view at the far end of the search")
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if count(mid) >= frames_wanted:
            lo = mid
        else:
            hi = mid
    return side * lo


@dataclass
class FlyoverScene:
    """Everything that makes one video: the flight, the targets, the ground and the sensors.

    Build it with :meth:`build`; iterate :meth:`frames` to render.
    """

    plan: VideoPlan
    fps: float
    n_frames: int
    mount: Mount
    poses: Poses
    targets: tuple[TargetSpec, ...]
    ground: GroundTextures
    seed: int
    visible_config: VisibleSensorConfig = field(default_factory=VisibleSensorConfig)
    ir_config: IRSensorConfig = field(default_factory=IRSensorConfig)

    @classmethod
    def build(cls, plan: VideoPlan, *, seed: int, duration_s: float, fps: float = FPS,
              mount: Mount = DEFAULT_MOUNT, include_targets: bool = True) -> "FlyoverScene":
        """Lay out one video (deterministic for ``seed`` and ``plan``).

        Parameters
        ----------
        include_targets : bool
            False renders the same video without the targets drawn (the rows
            and poses are unchanged); tests use it to see which pixels a
            target changes.
        """
        n = int(round(duration_s * fps))
        index = sum(ord(ch) * 31 ** k for k, ch in enumerate(plan.video_id)) % (2 ** 31)
        ss = np.random.SeedSequence([int(seed), index])
        flight_ss, target_ss, ground_ss, sensor_ss = ss.spawn(4)
        t_rng = np.random.default_rng(target_ss)
        headings = t_rng.uniform(0, 360, len(plan.targets))
        gusts = []
        for tp in plan.targets:
            if tp.brief_s is not None:
                gusts.append((tp.t_frac * n / fps, 9.0 * (1.0 if tp.lateral_m >= 0 else -1.0)))
        poses = flight_poses(plan, n_frames=n, fps=fps, rng=np.random.default_rng(flight_ss), gusts=tuple(gusts))
        targets = []
        for k, (tp, heading) in enumerate(zip(plan.targets, headings)):
            traits = VARIANTS[tp.variant]
            i = min(n - 1, int(round(tp.t_frac * (n - 1))))
            cx, cy = poses.centre_m[i, 0], poses.centre_m[i, 1]
            tid = f"{plan.video_id}_{traits.kind[0]}{k + 1}"

            def make(lat: float, *, _tid=tid, _kind=traits.kind, _var=tp.variant, _h=float(heading),
                     _cx=cx, _cy=cy) -> TargetSpec:
                return TargetSpec(_tid, _kind, _var, (float(_cx), float(_cy + lat)), _h)

            if tp.brief_s is None:
                targets.append(make(tp.lateral_m))
            else:
                lat = _solve_brief_lateral(make, poses, mount, frames_wanted=int(round(tp.brief_s * fps)),
                                           side=1.0 if tp.lateral_m >= 0 else -1.0, max_m=1.2 * plan.altitude_m)
                targets.append(make(lat))
        x_range, y_range = _ground_extent(poses, mount)
        vis_cfg = VisibleSensorConfig()
        ground = make_ground(x_range_m=x_range, y_range_m=y_range, targets=tuple(targets),
                             rng=np.random.default_rng(ground_ss), sun_azimuth_deg=plan.sun_azimuth_deg,
                             include_targets=include_targets,
                             optical_blur_m=vis_cfg.blur_sigma_px * plan.altitude_m / mount.visible.K[0, 0])
        return cls(plan=plan, fps=fps, n_frames=n, mount=mount, poses=poses, targets=tuple(targets),
                   ground=ground, seed=int(sensor_ss.generate_state(1)[0]), visible_config=vis_cfg)

    # -- ground truth -------------------------------------------------------------------------

    def target_rows(self) -> pd.DataFrame:
        """The targets table (columns ``TARGET_COLUMNS``): one row per target per frame in view."""
        parts = []
        for tg in self.targets:
            outline = tg.outline_m()
            view = in_view(outline, self.poses, self.mount)
            frames = np.flatnonzero(view)
            if len(frames) == 0:
                continue
            px = project_world(outline, self.poses.R_world_to_visible[frames],
                               self.poses.t_world_to_visible_m[frames], self.mount.visible)
            g = BOX_GROWTH_PX
            x0 = np.maximum(0, np.floor(px[..., 0].min(1)) - g)
            y0 = np.maximum(0, np.floor(px[..., 1].min(1)) - g)
            x1 = np.minimum(self.mount.visible.image_size[0], np.ceil(px[..., 0].max(1)) + 1 + g)
            y1 = np.minimum(self.mount.visible.image_size[1], np.ceil(px[..., 1].max(1)) + 1 + g)
            parts.append(pd.DataFrame({"target_id": tg.target_id, "kind": tg.kind, "variant": tg.variant,
                                       "detectable_in": tg.traits.detectable_in, "frame": frames,
                                       "x": x0, "y": y0, "w": x1 - x0, "h": y1 - y0}))
        if not parts:
            return pd.DataFrame({c: [] for c in TARGET_COLUMNS})
        return pd.concat(parts, ignore_index=True)[list(TARGET_COLUMNS)].sort_values(
            ["frame", "target_id"], kind="stable").reset_index(drop=True)

    def ir_boxes(self, rows: pd.DataFrame) -> np.ndarray:
        """IR-image boxes (x0, y0, x1, y1) (inclusive ints, (len(rows), 4)) of the outline of each row's target."""
        out = np.zeros((len(rows), 4), int)
        R_ir, t_ir = self.poses.for_ir(self.mount)
        by_id = {t.target_id: t for t in self.targets}
        for tid, idx in rows.groupby("target_id").groups.items():
            frames = rows.loc[idx, "frame"].to_numpy()
            px = project_world(by_id[tid].outline_m(), R_ir[frames], t_ir[frames], self.mount.ir)
            out[np.asarray(idx)] = np.column_stack([np.floor(px[..., 0].min(1)), np.floor(px[..., 1].min(1)),
                                                    np.ceil(px[..., 0].max(1)), np.ceil(px[..., 1].max(1))])
        return out

    # -- rendering ----------------------------------------------------------------------------

    def frames(self) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
        """Render the video: yields (frame index, visible BGR uint8 (480, 640, 3), IR uint8 (240, 320))."""
        rng = np.random.default_rng(self.seed)
        vis_proj = GroundProjector(self.mount.visible)
        ir_proj = GroundProjector(self.mount.ir)
        # the optical blur is in the ground texture already (see make_ground)
        vsens = VisibleSensor(self.mount.visible, self.n_frames, fps=self.fps, rng=rng, config=self.visible_config,
                              blur=False)
        isens = IRSensor(self.mount.ir, fps=self.fps, rng=rng, config=self.ir_config)
        A_vis = self.ground.texture_from_world(ir=False)
        A_ir = self.ground.texture_from_world(ir=True)
        R_ir, t_ir = self.poses.for_ir(self.mount)
        for i in range(self.n_frames):
            view = vis_proj.render(self.ground.visible, A_vis, self.poses.R_world_to_visible[i],
                                   self.poses.t_world_to_visible_m[i])
            ir_view = ir_proj.render(self.ground.ir_code, A_ir, R_ir[i], t_ir[i])
            yield i, vsens.frame(i, view), isens.frame(ir_view)

    def truth_dict(self, rows: pd.DataFrame, ir_peaks: np.ndarray | None = None) -> dict:
        """What was rendered, as JSON-ready data (one video's entry of ``truth.json``)."""
        p = self.poses
        rvecs = np.array([cv2.Rodrigues(R)[0].ravel() for R in p.R_world_to_visible])
        targets = []
        for tg in self.targets:
            sel = (rows["target_id"] == tg.target_id).to_numpy()
            fr = rows.loc[sel, "frame"].to_numpy()
            entry = {"target_id": tg.target_id, "kind": tg.kind, "variant": tg.variant,
                     "detectable_in": tg.traits.detectable_in, "hot": tg.traits.hot,
                     "temperature_c": tg.traits.temperature_c, "centre_m": list(tg.centre_m) + [0.0],
                     "heading_deg": tg.heading_deg, "outline_m": tg.outline_m().tolist(),
                     "frames_in_view": int(sel.sum()),
                     "first_frame": int(fr.min()) if len(fr) else None,
                     "last_frame": int(fr.max()) if len(fr) else None}
            if ir_peaks is not None and len(fr):
                entry["ir_peak_min"] = int(ir_peaks[sel].min())
                entry["ir_peak_max"] = int(ir_peaks[sel].max())
            targets.append(entry)
        return {"plan": asdict(self.plan), "fps": self.fps, "frames": self.n_frames,
                "ground": {"origin_m": list(self.ground.origin_m), "res_m": self.ground.res_m,
                           "visible_texture_size": [self.ground.visible.shape[1], self.ground.visible.shape[0]]},
                "sensors": {"visible": asdict(self.visible_config), "ir": asdict(self.ir_config)},
                "targets": targets,
                "poses": {"rvec_world_to_visible": np.round(rvecs, 9).tolist(),
                          "tvec_world_to_visible_m": np.round(p.t_world_to_visible_m, 6).tolist(),
                          "camera_centre_m": np.round(p.centre_m, 6).tolist(),
                          "roll_pitch_yaw_deg": np.round(p.roll_pitch_yaw_deg, 6).tolist()}}


def _ground_extent(poses: Poses, mount: Mount, margin_m: float = 12.0) -> tuple[tuple[float, float],
                                                                                  tuple[float, float]]:
    """World x and y range that the two cameras see over the whole video, with a margin."""
    pts = []
    for cam, (R, t) in ((mount.visible, (poses.R_world_to_visible, poses.t_world_to_visible_m)),
                        (mount.ir, poses.for_ir(mount))):
        w, h = cam.image_size
        corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1], [w / 2, 0], [w / 2, h - 1],
                            [0, h / 2], [w - 1, h / 2]], float).reshape(-1, 1, 2)
        rays = cv2.undistortPoints(corners, cam.K, cam.dist).reshape(-1, 2)
        rays = np.column_stack([rays, np.ones(len(rays))])
        for k in np.unique(np.linspace(0, len(R) - 1, min(len(R), 200)).astype(int)):
            # ray X = C + s R^T d hits z = 0
            C = -R[k].T @ t[k]
            d = rays @ R[k]  # rows: R^T d
            s = -C[2] / d[:, 2]
            pts.append(C[:2] + s[:, None] * d[:, :2])
    pts = np.concatenate(pts)
    return ((float(pts[:, 0].min() - margin_m), float(pts[:, 0].max() + margin_m)),
            (float(pts[:, 1].min() - margin_m), float(pts[:, 1].max() + margin_m)))


def ir_peaks(ir_frame: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Largest IR value inside each (x0, y0, x1, y1) box grown by one pixel, (len(boxes),) int."""
    h, w = ir_frame.shape[:2]
    out = np.zeros(len(boxes), int)
    for k, (x0, y0, x1, y1) in enumerate(boxes):
        xa, ya = max(0, x0 - 1), max(0, y0 - 1)
        xb, yb = min(w, x1 + 2), min(h, y1 + 2)
        out[k] = int(ir_frame[ya:yb, xa:xb].max()) if xb > xa and yb > ya else 0
    return out


# -- writing a set ------------------------------------------------------------------------------

#: Storage of both streams: MPEG-4 part 2 (mp4v). See docs/stimuli.md for the sizes and errors
#: that led to it (FFV1 would be exact but about 100x larger).
VIDEO_SUFFIX = ".mp4"


def render_video_files(plan: VideoPlan, out_dir: str | Path, *, seed: int, duration_s: float,
                       report: Callable[[int], None] | None = None) -> dict:
    """Render one video pair and its targets CSV into ``out_dir``; return its manifest entry and truth.

    Returns
    -------
    dict
        ``{"entry": manifest video entry, "truth": truth dict}``.

    Raises
    ------
    RuntimeError
        If a rendered frame breaks the ground truth (a hot target not above
        the threshold in IR, or a cold one above it).
    """
    from stimuli.video import VideoWriter

    out_dir = Path(out_dir)
    scene = FlyoverScene.build(plan, seed=seed, duration_s=duration_s)
    rows = scene.target_rows()
    boxes = scene.ir_boxes(rows)
    by_frame = rows.groupby("frame").indices
    peaks = np.zeros(len(rows), int)
    vis_rel = f"videos/{plan.video_id}_visible{VIDEO_SUFFIX}"
    ir_rel = f"videos/{plan.video_id}_ir{VIDEO_SUFFIX}"
    tgt_rel = f"targets/{plan.video_id}_targets.csv"
    (out_dir / "videos").mkdir(parents=True, exist_ok=True)
    (out_dir / "targets").mkdir(parents=True, exist_ok=True)
    vw, vh = scene.mount.visible.image_size
    iw, ih = scene.mount.ir.image_size
    pending = 0
    with VideoWriter(out_dir / vis_rel, fps=scene.fps, size=(vw, vh)) as wv, \
            VideoWriter(out_dir / ir_rel, fps=scene.fps, size=(iw, ih), is_color=False) as wi:
        for i, vis, ir in scene.frames():
            wv.write(vis)
            wi.write(ir)
            idx = by_frame.get(i)
            if idx is not None:
                peaks[idx] = ir_peaks(ir, boxes[idx])
            pending += 1
            if report is not None and pending >= 15:
                report(pending)
                pending = 0
    if report is not None and pending:
        report(pending)
    hot = rows["target_id"].map({t.target_id: t.traits.hot for t in scene.targets}).to_numpy(bool)
    bad_hot = hot & (peaks <= STUDY_THRESHOLD)
    bad_cold = ~hot & (peaks > STUDY_THRESHOLD)
    if bad_hot.any() or bad_cold.any():
        k = int(np.flatnonzero(bad_hot | bad_cold)[0])
        raise RuntimeError(f"synthetic video {plan.video_id}: target {rows.at[k, 'target_id']} frame "
                           f"{rows.at[k, 'frame']} has IR peak {peaks[k]} on the wrong side of the threshold "
                           f"{STUDY_THRESHOLD}; this is a bug in the generator (seed {seed})")
    tmp = out_dir / (tgt_rel + ".tmp")
    rows.to_csv(tmp, index=False, float_format="%.0f")
    os.replace(tmp, out_dir / tgt_rel)
    entry = {"id": plan.video_id, "role": plan.role, "number": plan.number, "visible": vis_rel, "ir": ir_rel,
             "fps": scene.fps, "frames": scene.n_frames, "targets": tgt_rel}
    return {"entry": entry, "truth": scene.truth_dict(rows, peaks)}


def calibration_from_mount(mount: Mount = DEFAULT_MOUNT):
    """The mount's *true* parameters as a :class:`~wisar_common.formats.calibration.Calibration`.

    For tests and quick demos that pass ``calibration=`` to
    :func:`make_synthetic_set`; a real set's calibration comes from rig
    images (``wisar calibrate``).
    """
    from wisar_common.formats.calibration import Calibration, CameraCalibration

    def cam(c: Camera) -> CameraCalibration:
        return CameraCalibration(image_size=tuple(c.image_size), K=c.K.copy(), dist=c.dist.copy(), rms_px=0.0)

    return Calibration(visible=cam(mount.visible), ir=cam(mount.ir), R_ir_to_visible=mount.R_ir_to_visible.copy(),
                       W_ir_to_visible=mount.W_ir_to_visible, rig={}, pairs=[],
                       extra={"source": "true synthetic mount (not calibrated)"})


def _make_calibration(out_path: str, seed: int, pairs: int = 12) -> str:
    """Calibrate the synthetic mount the honest way: render rig images, run the calibration on them."""
    from stimuli.calibration.pipeline import calibrate_folder
    from wisar_common.formats.calibration import save_calibration
    from stimuli.synthetic.rig import render_rig_set

    with tempfile.TemporaryDirectory(prefix="wisar-rig-") as tmp:
        render_rig_set(tmp, pairs=pairs, seed=seed)
        result = calibrate_folder(tmp, show_progress=False)
        save_calibration(result.calibration, out_path)
    return out_path


def _worker_init() -> None:
    cv2.setNumThreads(1)


def _worker_render(plan: VideoPlan, out_dir: str, seed: int, duration_s: float, q) -> dict:
    def report(n: int) -> None:
        q.put(n)
    return render_video_files(plan, out_dir, seed=seed, duration_s=duration_s, report=report)


def make_synthetic_set(out_dir: str | Path, *, seed: int = 0, duration_s: float = 60.0,
                       calibration: str | Path | None = None, show_progress: bool = True,
                       workers: int | None = None, plans: tuple[VideoPlan, ...] = DEFAULT_PLANS) -> Path:
    """Write the default synthetic stimulus set (8 study + 2 training flyovers).

    Parameters
    ----------
    out_dir : path-like
        A new (or empty) folder.
    seed : int
        Everything (flight, ground, targets' headings, sensor noise, the rig
        images) follows from it: the same seed gives the same set.
    duration_s : float
        Length of every video, seconds (3-600). All targets appear whatever the length.
    calibration : path-like or None
        An existing ``calibration.json`` to copy in (saves the calibration's
        time). None renders rig images of the same mount and calibrates them
        (``stimuli.synthetic.rig.render_rig_set`` + ``stimuli.calibration.calibrate_folder``).
    show_progress : bool
        Progress bar on stderr.
    workers : int or None
        Processes rendering videos at once (default: the number of CPUs, at most 4). With more than
        one, the videos are rendered in worker processes (``wisar_common.processes``), so a script that calls this function
        must do so under ``if __name__ == "__main__":`` (the ``wisar`` command does); ``workers=1``
        renders in this process.
    plans : tuple of VideoPlan
        The videos (default :data:`DEFAULT_PLANS`).

    Returns
    -------
    pathlib.Path
        The set folder (with ``manifest.json``, ``calibration.json``,
        ``truth.json``, ``videos/``, ``targets/``).

    Raises
    ------
    InputError
        If ``out_dir`` is not empty, ``duration_s`` is out of range, or ``calibration`` is not a valid file.
    """
    from wisar_common.formats.calibration import load_calibration

    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out}: already exists and is not empty; give a new folder for the synthetic set "
                         f"(sets are written once, never edited)")
    if not (isinstance(duration_s, (int, float)) and MIN_DURATION_S <= duration_s <= MAX_DURATION_S):
        raise InputError(f"--duration-s: expected {MIN_DURATION_S:g} to {MAX_DURATION_S:g} seconds, got {duration_s!r}")
    if calibration is not None:
        load_calibration(calibration)  # refuse a bad file before any work
    out.mkdir(parents=True, exist_ok=True)
    n_workers = workers or min(4, os.cpu_count() or 1)
    total = sum(int(round(duration_s * FPS)) for _ in plans)
    results: dict[str, dict] = {}
    cal_path = out / "calibration.json"
    if n_workers == 1:  # in this process: no pool, no __main__ guard needed
        if calibration is None:
            _make_calibration(str(cal_path), int(seed))
        else:
            shutil.copyfile(calibration, cal_path)
        bar = progress(iter(range(total)), total=total, desc=f"wisar synth: {len(plans)} videos x {duration_s:g} s") \
            if show_progress else iter(range(total))

        def advance(n: int) -> None:
            for _ in range(n):
                next(bar, None)

        for p in plans:
            results[p.video_id] = render_video_files(p, out, seed=int(seed), duration_s=float(duration_s),
                                                     report=advance)
        next(bar, None)  # finish the bar
    else:
        _render_in_pool(plans, out, seed=int(seed), duration_s=float(duration_s), calibration=calibration,
                        cal_path=cal_path, n_workers=n_workers, total=total, show_progress=show_progress,
                        results=results)
    return _write_set_files(out, plans, results, seed=int(seed), duration_s=float(duration_s),
                            calibration=calibration)


def _render_in_pool(plans, out: Path, *, seed: int, duration_s: float, calibration, cal_path: Path,
                    n_workers: int, total: int, show_progress: bool, results: dict) -> None:
    """Render the videos (and the calibration) in ``n_workers`` worker processes, with one progress bar.

    The workers are forks of a fork server that imported this module once (OpenCV, the renderer), where
    there is one (``wisar_common.processes``).
    """
    import concurrent.futures as cf

    from wisar_common.processes import worker_context

    ctx = worker_context([__name__])
    with ctx.Manager() as manager:
        q = manager.Queue()
        with cf.ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx, initializer=_worker_init) as pool:
            cal_future = None
            if calibration is None:
                cal_future = pool.submit(_make_calibration, str(cal_path), int(seed))
            else:
                shutil.copyfile(calibration, cal_path)
            futures = {pool.submit(_worker_render, p, str(out), int(seed), float(duration_s), q): p.video_id
                       for p in plans}

            def ticks() -> Iterator[None]:
                done = 0
                while done < total:
                    try:
                        n = q.get(timeout=0.5)
                    except queue_mod.Empty:
                        failed = [f for f in futures if f.done() and f.exception() is not None]
                        if failed:
                            raise failed[0].exception()
                        if all(f.done() for f in futures):
                            return
                        continue
                    for _ in range(n):
                        done += 1
                        yield None

            it = ticks()
            if show_progress:
                it = progress(it, total=total, desc=f"wisar synth: {len(plans)} videos x {duration_s:g} s")
            try:
                for _ in it:
                    pass
                for f, vid in futures.items():
                    results[vid] = f.result()
                if cal_future is not None:
                    cal_future.result()
            except BaseException:
                # do not wait for the other videos; the folder is left without manifest.json
                pool.shutdown(wait=False, cancel_futures=True)
                raise


def _write_set_files(out: Path, plans, results: dict, *, seed: int, duration_s: float, calibration) -> Path:
    """truth.json, then manifest.json (last: a set without a manifest is an unfinished one)."""
    mount = DEFAULT_MOUNT
    truth = {"format": TRUTH_FORMAT, "seed": int(seed), "duration_s": float(duration_s),
             "threshold": STUDY_THRESHOLD, "world": "x along the flight line, y left, z up; ground z = 0; metres",
             "mount": mount.to_truth_dict(),
             "calibration_source": "copied" if calibration is not None else "calibrated from rendered rig images",
             "videos": {p.video_id: results[p.video_id]["truth"] for p in plans}}
    write_json_atomic(out / "truth.json", truth)
    manifest = {"format": STIMULI_FORMAT, "name": "winter-synthetic", "calibration": "calibration.json",
                "synthetic": {"seed": int(seed), "duration_s": float(duration_s), "truth": "truth.json"},
                "videos": [results[p.video_id]["entry"] for p in plans]}
    write_json_atomic(out / "manifest.json", manifest)
    return out
