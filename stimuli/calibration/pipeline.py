"""Calibrate a folder of rig image pairs (thesis 2.3.1): grid extraction, refinement,
intrinsics per camera (OpenCV's calibrateCamera, the Bouguet model), the mount
rotation from the per-pair homographies, and W = K_vis R K_ir^-1 (Eq. 2.4).

The input folder holds pairs ``<name>_visible.<ext>`` + ``<name>_ir.<ext>``
(``docs/formats.md``); the result is a :class:`CalibrationResult` whose
``calibration`` goes to ``save_calibration``.
"""

from __future__ import annotations

import re
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from statistics import NormalDist

import cv2
import numpy as np

from wisar_common import __version__
from stimuli.calibration.extract import (ExtractOptions, GridNotFound, detect_grid, remove_line_offsets, to_grey,
                                        wire_weights, wire_weights_median)
from wisar_common.formats.calibration import Calibration, CameraCalibration
from stimuli.calibration.homography import (decompose_homography, rotation_angle_deg, rotation_mean,
                                            select_solution)
from stimuli.calibration.iterative import IterativeOptions, refine_in_rig_plane
from stimuli.calibration.refine import RefineOptions, crossing_noise_var, refine_grid
from stimuli.calibration.workers import STORE, PairWorkers, default_workers
from wisar_common.errors import InputError
from wisar_common.progress import progress

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg")
_PAIR_RE = re.compile(r"^(?P<name>.+)_(?P<cam>visible|ir)$", re.IGNORECASE)
MIN_PAIRS = 3


@dataclass(frozen=True)
class CalibrationOptions:
    """Options of :func:`calibrate_folder` beyond the rig geometry.

    Attributes
    ----------
    extract : ExtractOptions
    refine_visible, refine_ir : RefineOptions
        The IR wires are wider (heat and softer optics), so their pixel band is wider.
    max_bad_frac : float
        A pair is rejected when more than this fraction of its crossings in either image
        failed to refine or disagree with the fitted lens model.
    outlier_px : float
        A crossing farther than max(outlier_px, 5 x RMS) from its reprojection is dropped.
    mount_method : {"refined", "thesis"}
        ``"thesis"``: the mount rotation is the mean of the per-pair homography
        decompositions and the intrinsics those of ``calibrateCamera`` (thesis 2.3.1).
        ``"refined"`` (default): the same, then a joint least-squares refinement of both
        cameras' intrinsics and the mount pose over all pairs (``cv2.stereoCalibrate``,
        starting from the per-camera intrinsics); the decomposition mean is kept in the
        summary as a check. On rendered rigs this brings W from about 1 px to about
        0.1-0.2 px of the truth (see docs/calibration.md).
    points : {"auto", "iterative", "image"}
        How the crossings are refined. ``"image"``: the thesis' E-M weighted regression in the
        image, from the Hough crossings (thesis 2.3.1). ``"iterative"``: that first, then the same
        regression in the rig's fronto-parallel view through the current camera model, and
        recalibration, until the points stop moving (``stimuli.calibration.iterative``; holds on
        wide-angle lenses). ``"auto"`` (default): ``"image"`` with ``mount_method="thesis"``
        (the thesis' own result), ``"iterative"`` otherwise.
    dist_model : {"auto", "k1k2", "k1k2k3"}
        ``"k1k2"``: k1, k2, p1, p2 (the Bouguet toolbox default, k3 = 0; the thesis).
        ``"k1k2k3"``: also k3. ``"auto"`` (default): k3 is freed for a camera when that lowers its
        reprojection RMS by more than ``k3_gain`` (a strongly curved wide-angle lens); with
        ``mount_method="thesis"`` it is ``"k1k2"``.
    k3_gain : float
        Relative drop of the RMS that justifies k3 under ``dist_model="auto"``.
    iterative : IterativeOptions
    pair_noise_alpha : float
        A pair is left out when its per-pair RMS in either camera is improbably far above what the
        noise of its own images predicts (``refine.crossing_noise_var``, scaled by the fit's own
        chi-square over the other pairs): with this false-alarm probability over all the pairs and
        both cameras (Bonferroni), ...
    pair_noise_model_sd : float
        ... allowing for the noise prediction's own error, the standard deviation of
        log(RMS / prediction) over good pairs (0.20 measured on 400 pair-cameras of the benchmark's
        widest and Mount A sets, both cameras), on top of the chi-square spread of the RMS ...
    pair_rms_floor_px : float
        ... and above this absolute RMS, pixels (a pair 0.05 px off when the others are 0.02 px
        off does the calibration no harm).
    ir_line_offsets : tuple of int
        With the iterative points: the IR sensor's fixed-pattern offsets removed from the IR image
        before its wire weights are taken (``extract.remove_line_offsets``; 0: columns, 1: rows;
        ``()``: none). A column offset runs the length of a vertical wire, so the whole-wire fit
        cannot average it out (on Mount A seed 1 it moved the IR principal point 0.25 px and the
        mount rotation 0.04 deg).
    ir_background_px : int
        With the iterative points: the IR wire weights are the image above the median of a square
        of this many pixels (``extract.wire_weights_median``) rather than the top-hat (0), which
        follows a curved warm background badly.
    visible_background_px : int
        The same for the visible camera (0: the top-hat).
    uncertainty : bool
        Estimate the standard errors of the mount rotation and of W by the jackknife over the pairs
        used (``mount_uncertainty``; one more mount fit per pair: 0.5-1 s for 16-20 pairs).
    w_uncertainty_warn_px : float
        The summary warns, with the number of pairs that would bring it there, when the standard
        error of W exceeds this, visible pixels at worst over the IR image (0: never). 0.15 px: an
        error of W within two standard errors then stays within 0.3 px.
    rotation_uncertainty_warn_deg : float
        The same for the mount rotation, degrees (0: never). 0.025 deg: within two standard errors
        the rotation then stays within 0.05 deg.
    """

    extract: ExtractOptions = ExtractOptions()
    refine_visible: RefineOptions = RefineOptions(band_px=1.25)
    refine_ir: RefineOptions = RefineOptions(band_px=1.75)
    max_bad_frac: float = 0.1
    outlier_px: float = 0.5
    mount_method: str = "refined"
    points: str = "auto"
    dist_model: str = "auto"
    k3_gain: float = 0.1
    iterative: IterativeOptions = IterativeOptions()
    pair_noise_alpha: float = 0.01
    pair_noise_model_sd: float = 0.2
    pair_rms_floor_px: float = 0.1
    ir_line_offsets: tuple = (0,)
    ir_background_px: int = 9
    visible_background_px: int = 9
    uncertainty: bool = True
    w_uncertainty_warn_px: float = 0.15
    rotation_uncertainty_warn_deg: float = 0.025

    @property
    def points_method(self) -> str:
        """``"iterative"`` or ``"image"``, with ``"auto"`` resolved."""
        if self.points == "auto":
            return "image" if self.mount_method == "thesis" else "iterative"
        return self.points

    @property
    def dist_method(self) -> str:
        """``"auto"``, ``"k1k2"`` or ``"k1k2k3"``, with the thesis mount method meaning ``"k1k2"``."""
        if self.dist_model == "auto" and self.mount_method == "thesis":
            return "k1k2"
        return self.dist_model


@dataclass
class PairResult:
    """What happened to one image pair.

    ``hough_*`` and ``refined_*`` are (rows, cols, 2) crossings (x, y) pixels, or None when not
    found; ``valid_*`` (rows, cols) bool marks the crossings used.
    """

    name: str
    visible_path: Path
    ir_path: Path
    used: bool = False
    reason: str = ""
    found: dict = field(default_factory=dict)
    hough_visible: np.ndarray | None = None
    hough_ir: np.ndarray | None = None
    refined_visible: np.ndarray | None = None
    refined_ir: np.ndarray | None = None
    valid_visible: np.ndarray | None = None
    valid_ir: np.ndarray | None = None
    rms_visible_px: float = float("nan")
    rms_ir_px: float = float("nan")
    rotation: np.ndarray | None = None
    rotation_deviation_deg: float = float("nan")
    left_out_by_residual: bool = False
    weights: dict = field(default_factory=dict, repr=False)  # cam -> wire weight image, while calibrating
    poses: dict = field(default_factory=dict, repr=False)  # cam -> (rvec, tvec) of the last calibration

    def to_dict(self) -> dict:
        d = {"name": self.name, "used": self.used, "reason": self.reason}
        if self.left_out_by_residual:
            d.update({"left_out_by_residual": True, "rms_visible_px": round(float(self.rms_visible_px), 4),
                      "rms_ir_px": round(float(self.rms_ir_px), 4)})
        if self.used:
            d.update({"points_visible": int(self.valid_visible.sum()), "points_ir": int(self.valid_ir.sum()),
                      "rms_visible_px": round(float(self.rms_visible_px), 4),
                      "rms_ir_px": round(float(self.rms_ir_px), 4),
                      "rotation_deviation_deg": round(float(self.rotation_deviation_deg), 4)})
        return d


@dataclass
class CalibrationResult:
    """Result of :func:`calibrate_folder`.

    Attributes
    ----------
    calibration : Calibration
        Ready for ``save_calibration``.
    pairs : list of PairResult
    rotation_spread_deg : dict
        ``rms`` and ``max`` angle between each pair's rotation and the mean, degrees.
    w_uncertainty_warn_px : float
        The summary warns when the standard error of W (``mount_uncertainty``) exceeds this, pixels.
    """

    calibration: Calibration
    pairs: list
    rotation_spread_deg: dict
    w_uncertainty_warn_px: float = 0.15
    rotation_uncertainty_warn_deg: float = 0.0

    def summary(self) -> str:
        """Human-readable summary: pairs used and rejected, RMS per camera, the mount rotation."""
        cal = self.calibration
        used = [p for p in self.pairs if p.used]
        rejected = [p for p in self.pairs if not p.used]
        rvec = cv2.Rodrigues(cal.R_ir_to_visible)[0].ravel()
        euler = _euler_xyz_deg(cal.R_ir_to_visible)
        by_res = sum(p.left_out_by_residual for p in self.pairs)
        lines = [f"pairs: {len(used)} used, {len(rejected)} rejected (of {len(self.pairs)}); "
                 f"{by_res} left out by their residual"]
        lines += [f"  rejected {p.name}: {p.reason}" for p in rejected]
        for cam, c in (("visible", cal.visible), ("ir", cal.ir)):
            lines.append(f"{cam:8s} {c.image_size[0]}x{c.image_size[1]}: fx {c.K[0, 0]:.2f} fy {c.K[1, 1]:.2f} "
                         f"cx {c.K[0, 2]:.2f} cy {c.K[1, 2]:.2f} px, dist "
                         f"[{', '.join(f'{v:.4f}' for v in c.dist)}], RMS {c.rms_px:.3f} px")
        lines.append(f"mount rotation IR->visible: {np.degrees(np.linalg.norm(rvec)):.3f} deg "
                     f"(about x {euler[0]:.3f}, y {euler[1]:.3f}, z {euler[2]:.3f} deg)")
        lines.append(f"spread of per-pair rotations: RMS {self.rotation_spread_deg['rms']:.3f} deg, "
                     f"max {self.rotation_spread_deg['max']:.3f} deg")
        if cal.extra.get("mount_method") == "refined":
            lines.append(f"  (joint refinement of both cameras and the mount; the mean of the per-pair "
                         f"decompositions differs from it by {cal.extra['rotation_decomposition_vs_refined_deg']:.3f} deg)")
        else:
            lines.append("  (mount rotation: mean of the per-pair homography decompositions, thesis 2.3.1)")
        unc = cal.extra.get("mount_uncertainty")
        if unc and "rotation_se_deg" not in unc:
            lines.append(f"uncertainty: {unc['method']} ({unc['pairs']} used)")
        elif unc:
            how = unc["method"].replace("the pairs", f"the {unc['pairs']} pairs")
            lines.append(f"uncertainty ({how}): mount rotation +/- "
                         f"{unc['rotation_se_deg']:.3f} deg, W +/- {unc['W_se_px']:.2f} px at worst over the IR image"
                         + (f", IR principal point +/- {max(unc['ir_principal_point_se_px']):.2f} px"
                            if "ir_principal_point_se_px" in unc else "")
                         + (f", visible principal point +/- {max(unc['visible_principal_point_se_px']):.2f} px, "
                            f"focal length +/- {max(unc['visible_focal_se_pct']):.3f} % visible, "
                            f"{max(unc['ir_focal_se_pct']):.3f} % IR" if "visible_focal_se_pct" in unc else ""))
            lines += [f"  {t}" for t in uncertainty_advice(unc, w_warn_px=self.w_uncertainty_warn_px,
                                                            rotation_warn_deg=self.rotation_uncertainty_warn_deg)]
        return "\n".join(lines)


_CELL_NAMES = (("top-left corner", "top edge", "top-right corner"), ("left edge", "centre", "right edge"),
               ("bottom-left corner", "bottom edge", "bottom-right corner"))


def _where(xy, size) -> str:
    """Name of the ninth of an image of ``size`` (width, height) that holds the point ``xy`` (x, y)."""
    col = min(2, max(0, int(3 * xy[0] / size[0])))
    row = min(2, max(0, int(3 * xy[1] / size[1])))
    return _CELL_NAMES[row][col]


def uncertainty_advice(unc: dict, *, w_warn_px: float, rotation_warn_deg: float) -> list[str]:
    """What the user should do about a standard error that is too large, one sentence per figure.

    The standard errors fall as 1 / sqrt(pairs), so n pairs with a standard error se reach the
    target T with about n (se / T)^2 pairs. Where to put them comes from ``unc``'s ``coverage``
    (``pair_coverage``): the part of the IR image where W is least certain and the parts without
    crossings, at the distances of the pairs used.

    Parameters
    ----------
    unc : dict
        ``mount_uncertainty``'s result (with ``coverage`` when the pipeline added it).
    w_warn_px, rotation_warn_deg : float
        The targets of W (visible pixels) and of the rotation (degrees); 0: no advice on that figure.

    Returns
    -------
    list of str
        Empty when every standard error is within its target (or none was estimated).
    """
    if "rotation_se_deg" not in unc:
        return []
    n = unc["pairs"]
    cov = unc.get("coverage", {})
    parts = []
    if "W_se_worst_at_ir_px" in unc and "ir_image_size" in cov:
        parts.append(f"{_where(unc['W_se_worst_at_ir_px'], cov['ir_image_size'])} (where W is least certain)")
    if cov.get("ir_parts_without_crossings"):
        parts.append(f"{', '.join(cov['ir_parts_without_crossings'])} (no crossing there yet)")
    place = "; add them with the rig tilted"
    place += (" and in the IR image's " + ", and ".join(parts)) if parts else " and in the corners"
    if "distance_m" in cov:
        place += f", at {cov['distance_m'][0]:.1f}-{cov['distance_m'][1]:.1f} m as the pairs used"
    out = []
    for key, target, what, unit, fmt in (("W_se_px", w_warn_px, "W", "px", ".2f"),
                                         ("rotation_se_deg", rotation_warn_deg, "the mount rotation", "deg", ".3f")):
        se = unc[key]
        if 0 < target < se:
            need = int(np.ceil(n * (se / target) ** 2))
            out.append(f"{what[0].upper() + what[1:]} is uncertain by more than {target:{fmt}} {unit}: about {need} "
                       f"pairs would bring it there (the uncertainty falls as 1 / sqrt(pairs), {need - n} more "
                       f"than the {n} used{place})")
    return out


def pair_coverage(used: list, obj: np.ndarray, ir_size: tuple[int, int]) -> dict:
    """Where the used pairs put the rig: the distance range and the ninths of the IR image without a crossing.

    Returns
    -------
    dict
        ``distance_m`` [min, max] of the rig centre from the visible camera (metres, from the last
        calibration's poses), ``ir_parts_without_crossings`` (names as "top-left corner", ...),
        ``ir_crossings_per_part`` (3 x 3 counts, rows top to bottom) and ``ir_image_size``.
    """
    centre = obj.reshape(-1, 3).mean(axis=0)
    dists = []
    counts = np.zeros((3, 3), dtype=int)
    for p in used:
        if "visible" in p.poses:
            rvec, tvec = p.poses["visible"]
            dists.append(float(np.linalg.norm(cv2.Rodrigues(rvec)[0] @ centre + tvec)))
        pts = p.refined_ir[p.valid_ir]
        col = np.clip((3 * pts[:, 0] / ir_size[0]).astype(int), 0, 2)
        row = np.clip((3 * pts[:, 1] / ir_size[1]).astype(int), 0, 2)
        np.add.at(counts, (row, col), 1)
    out = {"ir_image_size": [int(ir_size[0]), int(ir_size[1])],
           "ir_crossings_per_part": counts.tolist(),
           "ir_parts_without_crossings": [_CELL_NAMES[r][c] for r in range(3) for c in range(3) if counts[r, c] == 0]}
    if dists:
        out["distance_m"] = [round(min(dists), 3), round(max(dists), 3)]
    return out


def _euler_xyz_deg(R: np.ndarray) -> np.ndarray:
    """Angles (rx, ry, rz) in degrees with R = Rz Ry Rx (as ``mount.rotation_from_euler_deg``)."""
    ry = np.arcsin(-np.clip(R[2, 0], -1, 1))
    rx = np.arctan2(R[2, 1], R[2, 2])
    rz = np.arctan2(R[1, 0], R[0, 0])
    return np.degrees([rx, ry, rz])


def find_pairs(rig_dir: str | Path) -> list[tuple[str, Path, Path]]:
    """The image pairs of a rig folder, sorted by name.

    Raises
    ------
    InputError
        Folder missing, no pairs, or an image without its partner.
    """
    root = Path(rig_dir)
    if not root.is_dir():
        raise InputError(f"{root}: not a folder; expected a folder of <name>_visible.png + <name>_ir.png pairs")
    found: dict[str, dict[str, Path]] = {}
    for path in sorted(root.iterdir()):
        if not path.is_file() or path.suffix.lower() not in IMAGE_SUFFIXES:
            continue
        m = _PAIR_RE.match(path.stem)
        if not m:
            continue
        slot = found.setdefault(m.group("name"), {})
        cam = m.group("cam").lower()
        if cam in slot:
            raise InputError(f"{path}: a second {cam} image for pair '{m.group('name')}' (also {slot[cam].name}); "
                             f"keep one of them")
        slot[cam] = path
    if not found:
        raise InputError(f"{root}: no rig image pairs found; expected files <name>_visible.png and <name>_ir.png "
                         f"(render a synthetic set with 'wisar rig render {root}')")
    pairs = []
    for name, slot in sorted(found.items()):
        for cam, other in (("visible", "ir"), ("ir", "visible")):
            if cam in slot and other not in slot:
                raise InputError(f"{slot[cam]}: no matching {other} image ({name}_{other}{slot[cam].suffix}); "
                                 f"add it or remove this file")
        pairs.append((name, slot["visible"], slot["ir"]))
    return pairs


def _read_image(path: Path) -> np.ndarray:
    from wisar_common.inputs import opencv_path

    img = cv2.imread(opencv_path(path, what="rig image"), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise InputError(f"{path}: unreadable image; expected an 8-bit grey or colour image OpenCV can read "
                         f"(re-export it as PNG, or remove the pair)")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX)
    return img


def _object_points(rows: int, cols: int, spacing_m: float) -> np.ndarray:
    j, i = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.stack([j * spacing_m, i * spacing_m, np.zeros_like(i, dtype=float)], axis=-1).astype(np.float64)


def _calibrate_camera(pairs: list[PairResult], cam: str, obj: np.ndarray, size: tuple[int, int], *,
                      dist_model: str = "k1k2", k3_gain: float = 0.1):
    """``cv2.calibrateCamera`` over the valid crossings of ``pairs``; sets each pair's pose.

    Returns (rms, K, dist (5,), per-pair residual arrays, k3_used).
    """
    objs, imgs = [], []
    for p in pairs:
        pts, valid = getattr(p, f"refined_{cam}"), getattr(p, f"valid_{cam}")
        objs.append(obj[valid].astype(np.float32).reshape(-1, 1, 3))
        imgs.append(pts[valid].astype(np.float32).reshape(-1, 1, 2))
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    if dist_model == "k1k2k3":  # k3 free, without the fit "auto" compares it with
        fit, k3 = cv2.calibrateCamera(objs, imgs, size, None, None, flags=0, criteria=crit), True
    else:
        # the Bouguet toolbox default: k1, k2, p1, p2 (no 6th-order term)
        fit = cv2.calibrateCamera(objs, imgs, size, None, None, flags=cv2.CALIB_FIX_K3, criteria=crit)
        k3 = False
        if dist_model == "auto":
            free = cv2.calibrateCamera(objs, imgs, size, None, None, flags=0, criteria=crit)
            if free[0] < (1.0 - k3_gain) * fit[0]:
                fit, k3 = free, True
    rms, K, dist, rvecs, tvecs = fit
    residuals = []
    for p, o, im, rv, tv in zip(pairs, objs, imgs, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o.astype(np.float64), rv, tv, K, dist)
        residuals.append(np.linalg.norm(proj.reshape(-1, 2) - im.reshape(-1, 2), axis=1))
        p.poses[cam] = (np.asarray(rv, np.float64).ravel(), np.asarray(tv, np.float64).ravel())
    return float(rms), K, dist.ravel()[:5], residuals, k3


def _normalised(points: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    return cv2.undistortPoints(points.reshape(-1, 1, 2).astype(np.float64), K, dist, criteria=crit).reshape(-1, 2)


def _detect_pair(p: PairResult, vis: np.ndarray, ir: np.ndarray, rows: int, cols: int,
                 opts: CalibrationOptions) -> None:
    iterative = opts.points_method == "iterative"
    # the thesis' points: straight Hough lines; the iterative method follows the wires as curves
    ext = opts.extract if iterative else replace(opts.extract, follow_wires=False)
    for cam, img, pol, ropts in (("visible", vis, "auto", opts.refine_visible), ("ir", ir, "bright", opts.refine_ir)):
        try:
            det = detect_grid(img, rows=rows, cols=cols, polarity=pol, opts=ext)
        except GridNotFound as exc:
            p.reason = f"{cam}: {exc}"
            if exc.found:
                p.found[cam] = exc.found
            return
        setattr(p, f"hough_{cam}", det.points)
        if iterative:
            # the first calibration takes the crossings of the followed wires as they are; the
            # rig-plane rounds then refine every crossing with the E-M regression
            setattr(p, f"refined_{cam}", det.points.copy())
            setattr(p, f"valid_{cam}", np.ones((rows, cols), dtype=bool))
            p.weights[cam] = det.weights
            offsets = opts.ir_line_offsets if cam == "ir" else ()
            median_px = opts.ir_background_px if cam == "ir" else opts.visible_background_px
            if offsets or median_px:
                # the weights the rig-plane E-M fits: without the sensor's column offsets, and above a
                # median background
                grey = to_grey(img)
                if offsets:
                    grey = remove_line_offsets(grey, det.weights, axes=tuple(offsets))
                p.weights[cam] = (wire_weights_median(grey, det.polarity, size_px=median_px)
                                  if median_px else wire_weights(grey, det.polarity))
            continue
        p.weights[cam] = det.weights  # for the residual rule's noise (cleared after the calibration)
        ref = refine_grid(det.weights, det.points, opts=ropts)
        setattr(p, f"refined_{cam}", ref.points)
        setattr(p, f"valid_{cam}", ref.converged.copy())
        bad = int((~ref.converged).sum())
        if bad > opts.max_bad_frac * rows * cols:
            p.reason = f"{cam}: refinement failed at {bad} of {rows * cols} crossings (wires too faint or blurred)"
            return
    p.used = True


def _read_and_detect(p: PairResult, rows: int, cols: int, opts: CalibrationOptions, detect: bool,
                     local: bool) -> tuple[PairResult, tuple, Exception | None]:
    """One pair's first task (``workers.PairWorkers``): read both images and, when ``detect``, find the grids.

    Returns the pair, its image sizes ((width, height) visible, IR; the caller checks them in pair
    order, as the serial loop did before detecting) and the exception detection raised, if any (raised
    by the caller after that check). In a helper process (not ``local``) the pair's wire weights stay
    in ``workers.STORE`` for the rig-plane rounds instead of travelling back.
    """
    vis, ir = _read_image(p.visible_path), _read_image(p.ir_path)
    shapes = ((vis.shape[1], vis.shape[0]), (ir.shape[1], ir.shape[0]))
    failure = None
    if detect:
        try:
            _detect_pair(p, vis, ir, rows, cols, opts)
        except Exception as exc:  # noqa: BLE001 - raised by the caller at this pair's turn
            failure = exc
    if not local:
        STORE[p.name], p.weights = p.weights, {}
    return p, shapes, failure


def _refine_task(name: str, weights: np.ndarray | None, cam: str, K, dist, rvec, tvec, kwargs: dict):
    """``refine_in_rig_plane`` on one image of a pair, with its wire weights from ``workers.STORE`` when
    ``weights`` is None (the pair is owned by this helper process)."""
    w = STORE[name][cam] if weights is None else weights
    return refine_in_rig_plane(w, K, dist, rvec, tvec, **kwargs)


def calibrate_folder(rig_dir, *, rows: int = 7, cols: int = 9, spacing_m: float = 0.1, exclude=(),
                     report_dir=None, show_progress: bool = True,
                     options: CalibrationOptions = CalibrationOptions(), workers: int | None = None
                     ) -> CalibrationResult:
    """Calibrate the visible + IR mount from a folder of rig image pairs.

    Parameters
    ----------
    rig_dir : path-like
        Folder of ``<name>_visible.png`` + ``<name>_ir.png`` pairs (other files are ignored).
    rows, cols : int
        Horizontal and vertical wires of the rig.
    spacing_m : float
        Wire spacing, metres.
    exclude : iterable of str
        Pair names to leave out (after looking at the report).
    report_dir : path-like, optional
        Write the report figures there (see ``stimuli.calibration.report``).
    show_progress : bool
        Progress bar on stderr.
    options : CalibrationOptions
    workers : int, optional
        Processes for the per-pair work (finding the grids, the rig-plane rounds, the jackknife;
        ``stimuli.calibration.workers``): default one per CPU, 1 the serial path. The result is
        the same, bit for bit, with any number.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    InputError
        Empty folder, unmatched or unreadable image, unknown excluded name, images of
        different sizes, or fewer than 3 usable pairs (e.g. wrong --rows/--cols), or ``workers``
        not a whole number >= 1.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InputError(f"--workers must be a whole number of processes, 1 or more, got {workers!r}; "
                         f"1 calibrates in this process alone")
    with PairWorkers(default_workers() if workers is None else workers) as pool:
        return _calibrate_folder(rig_dir, rows=rows, cols=cols, spacing_m=spacing_m, exclude=exclude,
                                 report_dir=report_dir, show_progress=show_progress, options=options, pool=pool)


def _calibrate_folder(rig_dir, *, rows: int, cols: int, spacing_m: float, exclude, report_dir, show_progress: bool,
                      options: CalibrationOptions, pool: PairWorkers) -> CalibrationResult:
    if rows < 3 or cols < 3:
        raise InputError(f"--rows and --cols must be at least 3, got {rows} x {cols}")
    if not spacing_m > 0:
        raise InputError(f"--spacing-m must be a positive length in metres, got {spacing_m}")
    found = find_pairs(rig_dir)
    names = {n for n, _, _ in found}
    exclude = [e for e in (x.strip() for x in exclude) if e]
    unknown = [e for e in exclude if e not in names]
    if unknown:
        raise InputError(f"--exclude: no pair named {', '.join(unknown)} in {rig_dir}; "
                         f"pairs are {', '.join(sorted(names))}")
    pairs = [PairResult(n, v, i) for n, v, i in found]
    sizes: dict[str, tuple[int, int]] = {}
    # every pair read and its grids found by the process that owns it; the results taken in pair order
    items = pool.map(_read_and_detect, [(k, (p, rows, cols, options, p.name not in exclude, pool.is_local(k)))
                                        for k, p in enumerate(pairs)])
    items = progress(items, total=len(pairs), desc="detecting rig grids") if show_progress else items
    for k, (p, shapes, failure) in enumerate(items):
        pairs[k] = p
        for cam, size, path in (("visible", shapes[0], p.visible_path), ("ir", shapes[1], p.ir_path)):
            if sizes.setdefault(cam, size) != size:
                raise InputError(f"{path}: image is {size[0]}x{size[1]} but the first {cam} image is "
                                 f"{sizes[cam][0]}x{sizes[cam][1]}; all {cam} images must come from one camera")
        if p.name in exclude:
            p.reason = "excluded by --exclude"
            continue
        if failure is not None:
            raise failure

    if options.mount_method not in ("refined", "thesis"):
        raise InputError(f"mount_method must be 'refined' or 'thesis', got {options.mount_method!r}")
    if options.points not in ("auto", "iterative", "image"):
        raise InputError(f"points must be 'auto', 'iterative' or 'image', got {options.points!r}")
    if options.dist_model not in ("auto", "k1k2", "k1k2k3"):
        raise InputError(f"dist_model must be 'auto', 'k1k2' or 'k1k2k3', got {options.dist_model!r}")
    obj = _object_points(rows, cols, spacing_m)
    cams = _fit_cameras(pairs, obj, sizes, rows, cols, rig_dir, options,
                        reject=options.points_method != "iterative")
    rounds = 0
    it = options.iterative
    if options.points_method == "iterative":
        # the pairs are judged on the per-window crossings: a whole wire (a cubic over the rig) would
        # smooth away a local bend that no lens makes and hide a bad pair from the residual rule
        rounds = _iterate_control_points(pairs, obj, sizes, rows, cols, spacing_m, rig_dir, options, cams,
                                         it=replace(it, wire_degree=0, final_wire_degree=0,
                                                    tol_px=max(it.tol_px, it.window_tol_px) if it.wire_degree > 0
                                                    else it.tol_px), capture_first=True,
                                         show_progress=show_progress, pool=pool)
        cams = _fit_cameras(pairs, obj, sizes, rows, cols, rig_dir, options)
    cams = _leave_out_by_residual(pairs, obj, sizes, rows, cols, rig_dir, options, cams, pool)
    if options.points_method == "iterative" and it.wire_degree > 0:
        # then the whole wires, on the pairs kept, from the converged windows' model
        rounds += _iterate_control_points(pairs, obj, sizes, rows, cols, spacing_m, rig_dir, options, cams, it=it,
                                          capture_first=False, show_progress=show_progress, pool=pool)
        cams = _fit_cameras(pairs, obj, sizes, rows, cols, rig_dir, options)
    for p in pairs:
        p.weights.clear()
    used = _require_pairs(pairs, rows, cols, rig_dir)

    (rms_v, K_v, dist_v), (rms_i, K_i, dist_i) = cams["visible"][:3], cams["ir"][:3]
    rotations = []
    for p in used:
        both = (p.valid_visible & p.valid_ir).ravel()
        pv = _normalised(p.refined_visible.reshape(-1, 2)[both], K_v, dist_v)
        qi = _normalised(p.refined_ir.reshape(-1, 2)[both], K_i, dist_i)
        # p' ~ H q'. Fitted as the map visible -> IR and inverted: OpenCV's least squares
        # minimises the error in the destination image, and the IR crossings are the noisier.
        H_vis_to_ir, _ = cv2.findHomography(pv, qi, 0)
        H = np.linalg.inv(H_vis_to_ir)
        try:
            R, _, _ = select_solution(decompose_homography(H))
        except (ValueError, np.linalg.LinAlgError) as exc:
            p.used, p.reason = False, f"mount: homography decomposition failed ({exc})"
            continue
        p.rotation = R
        rotations.append(R)
    used = _require_pairs(pairs, rows, cols, rig_dir)
    R_mean = rotation_mean(rotations)
    devs = []
    for p in used:
        p.rotation_deviation_deg = rotation_angle_deg(p.rotation @ R_mean.T)
        devs.append(p.rotation_deviation_deg)
    spread = {"rms": float(np.sqrt(np.mean(np.square(devs)))), "max": float(np.max(devs))}
    extra = {"rotation_deg": float(rotation_angle_deg(R_mean)), "rotation_spread_deg": spread,
             "mount_method": options.mount_method, "software": f"wisar-fusion {__version__}",
             "points_method": options.points_method, "control_point_rounds": rounds,
             "wire_degree": options.iterative.wire_degree if options.points_method == "iterative" else 0,
             "k3_visible": bool(cams["visible"][3]), "k3_ir": bool(cams["ir"][3]),
             "pairs_left_out_by_residual": int(sum(p.left_out_by_residual for p in pairs))}
    R_mount = R_mean
    if options.mount_method == "refined":
        R_mount, K_v, dist_v, K_i, dist_i, rms_v, rms_i, t_m = _joint_refinement(
            used, obj, K_v, dist_v, K_i, dist_i, sizes, k3=bool(cams["visible"][3] or cams["ir"][3]))
        extra.update({"rotation_deg": float(rotation_angle_deg(R_mount)),
                      "rotation_decomposition_mean": R_mean.tolist(),
                      "rotation_decomposition_vs_refined_deg": rotation_angle_deg(R_mean @ R_mount.T),
                      "baseline_m_at_rig": [float(v) for v in t_m]})
    W = K_v @ R_mount @ np.linalg.inv(K_i)
    W = W / W[2, 2]
    if options.uncertainty:
        if len(used) < 4:
            extra["mount_uncertainty"] = {"method": "not estimated: the jackknife needs 4 pairs or more",
                                          "pairs": len(used)}
        else:
            try:
                unc = mount_uncertainty(used, obj, sizes, R_mount, K_v, dist_v, K_i, dist_i,
                                        method=options.mount_method, k3=bool(cams["visible"][3] or cams["ir"][3]),
                                        pool=pool)
                unc["coverage"] = pair_coverage(used, obj.reshape(-1, 3), sizes["ir"])
                unc["advice"] = uncertainty_advice(unc, w_warn_px=options.w_uncertainty_warn_px,
                                                   rotation_warn_deg=options.rotation_uncertainty_warn_deg)
                extra["mount_uncertainty"] = unc
            except cv2.error as exc:  # a leave-one-out fit OpenCV refuses; the calibration itself stands
                text = str(exc).strip()
                last = text.splitlines()[-1] if text else type(exc).__name__
                extra["mount_uncertainty"] = {"method": f"not estimated: a leave-one-out fit failed ({last})",
                                              "pairs": len(used)}
    cal = Calibration(
        visible=CameraCalibration(image_size=sizes["visible"], K=K_v, dist=dist_v, rms_px=rms_v),
        ir=CameraCalibration(image_size=sizes["ir"], K=K_i, dist=dist_i, rms_px=rms_i),
        R_ir_to_visible=R_mount, W_ir_to_visible=W,
        rig={"rows": rows, "cols": cols, "spacing_m": spacing_m},
        pairs=[p.to_dict() for p in pairs], extra=extra)
    result = CalibrationResult(calibration=cal, pairs=pairs, rotation_spread_deg=spread,
                               w_uncertainty_warn_px=options.w_uncertainty_warn_px,
                               rotation_uncertainty_warn_deg=options.rotation_uncertainty_warn_deg)
    if report_dir is not None:
        from stimuli.calibration.report import write_report

        write_report(result, report_dir, show_progress=show_progress)
    return result


def _joint_refinement(used: list[PairResult], obj: np.ndarray, K_v, dist_v, K_i, dist_i, sizes, *, k3=False,
                      with_rms=True):
    """Refine both cameras and the mount pose together over all pairs (``cv2.stereoCalibrate``).

    Camera 1 is the IR camera and camera 2 the visible one, so OpenCV's R maps IR camera
    coordinates to visible camera coordinates (X_vis = R X_ir + T), our R_ir_to_visible.
    Returns the rotation, both refined intrinsics, each camera's reprojection RMS with
    its refined intrinsics (pose per pair by ``solvePnP``; NaN unless ``with_rms``), and T (metres).
    """
    O, A, B = [], [], []
    for p in used:
        both = p.valid_visible & p.valid_ir
        O.append(obj[both].astype(np.float32).reshape(-1, 1, 3))
        A.append(p.refined_visible[both].astype(np.float32).reshape(-1, 1, 2))
        B.append(p.refined_ir[both].astype(np.float32).reshape(-1, 1, 2))
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | (0 if k3 else cv2.CALIB_FIX_K3)
    out = cv2.stereoCalibrate(O, B, A, K_i.copy(), dist_i.copy(), K_v.copy(), dist_v.copy(), sizes["ir"],
                              flags=flags, criteria=crit)
    _, K_i2, d_i2, K_v2, d_v2, R, T = out[:7]
    d_i2, d_v2 = d_i2.ravel()[:5], d_v2.ravel()[:5]

    def rms(K, d, imgs):
        sq = []
        for o, im in zip(O, imgs):
            _, rv, tv = cv2.solvePnP(o.astype(np.float64), im.astype(np.float64), K, d)
            proj, _ = cv2.projectPoints(o.astype(np.float64), rv, tv, K, d)
            sq.append(np.sum((proj.reshape(-1, 2) - im.reshape(-1, 2)) ** 2, axis=1))
        return float(np.sqrt(np.mean(np.concatenate(sq))))

    U, _, Vt = np.linalg.svd(R)  # guard the last bits of orthonormality
    R = U @ Vt
    if not with_rms:
        return R, K_v2, d_v2, K_i2, d_i2, float("nan"), float("nan"), T.ravel()
    return R, K_v2, d_v2, K_i2, d_i2, rms(K_v2, d_v2, A), rms(K_i2, d_i2, B), T.ravel()


def student_t_975(dof: int) -> float:
    """The 0.975 quantile of Student's t with ``dof`` degrees of freedom.

    Abramowitz and Stegun 26.7.5, the expansion in 1 / dof about the normal quantile z, to the fourth
    order: within 0.12 % of the exact quantile at 3 degrees of freedom, 5e-7 at 15. Written out
    because ``scipy.stats`` takes 0.8 s of CPU to import, a fifth of the calibration's time budget.
    """
    z = NormalDist().inv_cdf(0.975)
    g = ((z ** 3 + z) / 4, (5 * z ** 5 + 16 * z ** 3 + 3 * z) / 96,
         (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / 384,
         (79 * z ** 9 + 776 * z ** 7 + 1482 * z ** 5 - 1920 * z ** 3 - 945 * z) / 92160)
    return float(z + sum(gk / dof ** (k + 1) for k, gk in enumerate(g)))


def _leave_one_out_fit(used: list[PairResult], k: int, obj: np.ndarray, K_v, dist_v, K_i, dist_i, sizes: dict,
                       k3: bool):
    """The joint refinement without pair ``k`` of ``used`` (one jackknife fit, a task of ``workers.PairWorkers``)."""
    return _joint_refinement(used[:k] + used[k + 1:], obj, K_v, dist_v, K_i, dist_i, sizes, k3=k3, with_rms=False)


def mount_uncertainty(used: list[PairResult], obj: np.ndarray, sizes: dict, R: np.ndarray, K_v, dist_v, K_i, dist_i,
                      *, method: str = "refined", k3: bool = False, grid: tuple[int, int] = (17, 13),
                      pool: PairWorkers | None = None) -> dict:
    """Standard errors of the mount rotation and of W, by the jackknife over the pairs.

    The mount is fitted again with each pair left out in turn (``"refined"``: the joint refinement of
    both cameras and the mount from the final crossings, started from the full fit; ``"thesis"``: the
    mean of the other pairs' decomposed rotations with the cameras fixed). With n pairs and the n
    leave-one-out estimates theta_k, the jackknife variance is (n - 1) / n * sum |theta_k - mean|^2
    (Efron and Tibshirani, "An Introduction to the Bootstrap", ch. 11). Written out rather than taken
    from a library: neither OpenCV's ``stereoCalibrate`` nor scipy reports the uncertainty of this fit.

    The jackknife's variance is itself estimated from the n pairs, so the error over it follows
    Student's t with n - 1 degrees of freedom (Tukey's jackknife interval), not the normal
    distribution a reader of "+/- 2 standard errors" assumes. Every standard error reported is
    therefore the jackknife's times t(0.975, n - 1) / z(0.975) (``small_sample_factor``: 1.09 for 16
    pairs, 1.15 for 10, 1.04 for 30), so that 2 reported standard errors hold the 95 % they promise
    with few pairs too; the plain jackknife's are kept (``jackknife_rotation_se_deg``,
    ``jackknife_W_se_px``).

    Measured against the Monte-Carlo spread of the joint fit over 30 draws of independent crossing
    noise (Mount A, 10 pairs): the rotation's standard error 1.05 times the spread, W's 1.44 times
    (on the safe side). On the 28 rendered benchmark sets (``benchmarks/calibration.py``, four
    mounts, seeds 0-6), whose crossings' errors are not independent, the error over its reported
    standard error (with the small-sample factor) has an RMS of 0.80 (rotation) and 1.01 (W), and
    is within 2 of them on 27 of the 28 sets for each (docs/calibration.md, "Judged as an
    estimator").

    Parameters
    ----------
    used : list of PairResult
        The pairs of the final fit (n >= 4), with their refined crossings.
    obj : ndarray, shape (rows * cols, 3)
        Rig points, metres.
    sizes : dict
        ``"visible"`` and ``"ir"`` image sizes (width, height), pixels.
    R, K_v, dist_v, K_i, dist_i : ndarray
        The full fit: rotation IR -> visible (3, 3), each camera's K (3, 3) and dist (5,).
    method : {"refined", "thesis"}
    k3 : bool
        The joint refinement frees k3 (as in the full fit).
    grid : (int, int)
        Points across and down the IR image where W's error is taken.
    pool : PairWorkers, optional
        Processes for the leave-one-out fits (default: this one alone; the same numbers either way).

    Returns
    -------
    dict
        ``method``, ``pairs`` (n), ``rotation_se_deg`` (the angle, all three axes together),
        ``W_se_px`` (visible pixels, at worst over the IR image) and, for ``"refined"``,
        ``ir_principal_point_se_px`` [cx, cy] (a shift of the IR principal point moves the IR image
        much as a rotation of the mount does, so the two errors go together), with
        ``visible_principal_point_se_px`` [cx, cy] and ``visible_focal_se_pct``, ``ir_focal_se_pct``
        [fx, fy] (per cent of the focal length); ``W_se_worst_at_ir_px`` [x, y] is the IR pixel
        where W's standard error is largest.
    """
    n = len(used)
    xs, ys = np.meshgrid(np.linspace(0, sizes["ir"][0] - 1, grid[0]), np.linspace(0, sizes["ir"][1] - 1, grid[1]))
    P = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    rvecs, mapped, pps, vis_pps, focals = [], [], [], [], []
    if method == "refined":
        fits = (pool or PairWorkers(1)).map(_leave_one_out_fit, [(k, (used, k, obj, K_v, dist_v, K_i, dist_i, sizes,
                                                                     k3)) for k in range(n)])
    for k in range(n):
        rest = used[:k] + used[k + 1:]
        if method == "refined":
            R_k, K_vk, _, K_ik, *_ = next(fits)
        else:
            R_k, K_vk, K_ik = rotation_mean([p.rotation for p in rest]), K_v, K_i
        rvecs.append(np.degrees(cv2.Rodrigues(R_k @ R.T)[0].ravel()))
        q = K_vk @ R_k @ np.linalg.inv(K_ik) @ P
        mapped.append(q[:2] / q[2])
        pps.append(K_ik[:2, 2])
        vis_pps.append(K_vk[:2, 2])
        focals.append(100 * np.concatenate([np.diag(K_vk)[:2] / np.diag(K_v)[:2], np.diag(K_ik)[:2] / np.diag(K_i)[:2]]))

    def se(samples: np.ndarray) -> np.ndarray:
        # the jackknife standard error of samples (n, d, ...), the variance summed over the n
        # leave-one-out fits and the d coordinates: (n, 3, 1) rotations -> (1,), (n, 2, P) points -> (P,)
        dev = samples - samples.mean(axis=0)
        return np.sqrt((n - 1) / n * np.sum(dev ** 2, axis=(0, 1)))

    factor = student_t_975(n - 1) / NormalDist().inv_cdf(0.975)  # Student's t with n - 1 degrees of freedom
    w_se = se(np.array(mapped))
    worst = int(np.argmax(w_se))
    rot_se = float(se(np.array(rvecs)[..., None])[0])
    out = {"method": "jackknife over the pairs used", "pairs": n,
           "rotation_se_deg": factor * rot_se, "W_se_px": factor * float(w_se[worst]),
           "W_se_worst_at_ir_px": [float(P[0, worst]), float(P[1, worst])],
           "small_sample_factor": factor, "jackknife_rotation_se_deg": rot_se,
           "jackknife_W_se_px": float(w_se[worst])}
    if method == "refined":
        def per_coordinate(samples) -> list[float]:
            d = np.array(samples) - np.mean(samples, axis=0)
            return [float(factor * v) for v in np.sqrt((n - 1) / n * np.sum(d ** 2, axis=0))]

        out["ir_principal_point_se_px"] = per_coordinate(pps)
        out["visible_principal_point_se_px"] = per_coordinate(vis_pps)
        f_se = per_coordinate(focals)  # fx, fy of the visible camera, then of the IR camera, % of the focal length
        out["visible_focal_se_pct"], out["ir_focal_se_pct"] = f_se[:2], f_se[2:]
    return out


def _fit_cameras(pairs, obj, sizes, rows, cols, rig_dir, options: CalibrationOptions, *, reject: bool = True,
                 models: dict | None = None) -> dict:
    """Calibrate both cameras, drop crossings off the lens model, reject pairs with too many of them
    (unless ``reject`` is False: the first fit before the fronto-parallel rounds), and again (at most
    four fits). ``models`` (cam -> "k1k2" or "k1k2k3") fixes a camera's lens model instead of
    ``options.dist_method`` (the rounds between the first and the last fit keep the first choice).
    Returns cam -> (rms, K, dist, k3_used)."""
    cams: dict[str, tuple] = {}
    for attempt in range(4):
        used = _require_pairs(pairs, rows, cols, rig_dir)
        changed = False
        final = attempt == 3  # the last round only calibrates
        # the two cameras' fits at once: each reads and sets only its own camera's crossings and
        # poses, and OpenCV lets go of the GIL while it fits (the same numbers as one after the other)
        with ThreadPoolExecutor(2) as threads:
            fits = list(threads.map(lambda cam: _calibrate_camera(used, cam, obj, sizes[cam], dist_model=(
                models or {}).get(cam, options.dist_method), k3_gain=options.k3_gain), ("visible", "ir")))
        for cam, (rms, K, dist, residuals, k3) in zip(("visible", "ir"), fits):
            cams[cam] = (rms, K, dist, k3)
            limit = max(options.outlier_px, 5 * rms)
            for p, res in zip(used, residuals):
                valid = getattr(p, f"valid_{cam}")
                idx = np.flatnonzero(valid.ravel())
                off = idx[res > limit]
                if off.size and not final:
                    valid.flat[off] = False
                    changed = True
                kept = res[res <= limit]
                setattr(p, f"rms_{cam}_px", float(np.sqrt(np.mean(kept ** 2))) if kept.size else float("nan"))
                if reject and (~valid).sum() > options.max_bad_frac * rows * cols and p.used:
                    p.used = False
                    p.reason = (f"{cam}: {int((~valid).sum())} of {rows * cols} crossings off the lens model by "
                                f"more than {limit:.2f} px (mis-detected grid? see the report)")
        if not changed:
            break
    return cams


def _iterate_control_points(pairs, obj, sizes, rows, cols, spacing_m, rig_dir, options: CalibrationOptions,
                            cams: dict, *, it: IterativeOptions, capture_first: bool,
                            show_progress: bool = False, pool: PairWorkers | None = None) -> int:
    """Fronto-parallel refinement rounds (``stimuli.calibration.iterative``) with the options ``it``
    (its ``wire_degree``: 0 windows round each crossing, > 0 whole wires) until the crossings move
    less than ``it.tol_px`` (RMS), then one round with whole wires of ``it.final_wire_degree`` when
    that is > 0; ``capture_first``: the first round starts with the wide capture band (the model
    may still be pixels off); ``pool``: the processes that own the pairs (default: this one).
    Returns the number of rounds."""
    # each camera's E-M options in these rounds: its own, with the rig-plane band when one is set
    refine = {cam: replace(ropts, band_px=band) if band > 0 else ropts
              for cam, ropts, band in (("visible", options.refine_visible, it.band_visible_px),
                                       ("ir", options.refine_ir, it.band_ir_px))}
    fin = replace(it, wire_degree=it.final_wire_degree)
    rnd, final = 0, False
    while True:
        rnd += 1
        moved = []
        used = _require_pairs(pairs, rows, cols, rig_dir)
        # every image refined by the process that owns its pair (pool), the results taken in pair order
        tasks = [(k, (p.name, p.weights.get(cam), cam, cams[cam][1], cams[cam][2], *p.poses[cam],
                      dict(rows=rows, cols=cols, spacing_m=spacing_m, refine=ropts, capture=capture_first and rnd == 1,
                           opts=fin if final and cam in it.final_wire_cameras else it)))
                 for k, p in enumerate(pairs) if p.used for cam, ropts in refine.items()]
        results = (pool or PairWorkers(1)).map(_refine_task, tasks)
        for p in (progress(used, desc=f"refining on the rig plane, round {rnd}") if show_progress else used):
            for cam in refine:
                old = getattr(p, f"refined_{cam}")
                new, conv = next(results)
                moved.append(np.linalg.norm(new - old, axis=2)[conv])
                setattr(p, f"refined_{cam}", np.where(conv[..., None], new, old))
                setattr(p, f"valid_{cam}", conv.copy())
                bad = int((~conv).sum())
                if bad > options.max_bad_frac * rows * cols and p.used:
                    p.used = False
                    p.reason = (f"{cam}: refinement failed at {bad} of {rows * cols} crossings in the rig's "
                                f"fronto-parallel view (wires too faint or blurred)")
        models = {cam: "k1k2k3" if cams[cam][3] else "k1k2" for cam in ("visible", "ir")}
        cams.update(_fit_cameras(pairs, obj, sizes, rows, cols, rig_dir, options, models=models))
        if final:
            return rnd
        step = np.concatenate(moved) if moved else np.zeros(1)
        if float(np.sqrt(np.mean(step ** 2))) < it.tol_px or rnd >= it.max_rounds:
            if it.final_wire_degree <= 0:
                return rnd
            final = True


def _noise_task(name: str, weights: np.ndarray | None, cam: str, crossings: np.ndarray, kwargs: dict) -> np.ndarray:
    """``refine.crossing_noise_var`` on one image of a pair, with its wire weights from ``workers.STORE``
    when ``weights`` is None (the pair is owned by this helper process)."""
    w = STORE[name][cam] if weights is None else weights
    return crossing_noise_var(w, crossings, **kwargs)[0]


def _pair_noise(pairs, options: CalibrationOptions, pool: PairWorkers | None = None) -> dict:
    """Each used pair's expected squared crossing error from its images' noise, cam -> (rows, cols) px^2,
    keyed by the pair's name (``refine.crossing_noise_var`` with the band and windows of the rounds
    that refined the crossings), computed by the process that owns the pair's wire weights (``pool``)."""
    it = options.iterative
    kws = {}
    for cam, ropts, band in (("visible", options.refine_visible, it.band_visible_px),
                             ("ir", options.refine_ir, it.band_ir_px)):
        if options.points_method == "iterative":
            kws[cam] = {"band_px": band if band > 0 else ropts.band_px, "window_frac": it.window_frac,
                        "window_px": (ropts.window_px[0], it.max_window_px)}
        else:
            kws[cam] = {"band_px": ropts.band_px, "window_frac": ropts.window_frac, "window_px": ropts.window_px}
    keys = [(p.name, cam) for p in pairs if p.used for cam in kws]
    tasks = [(k, (p.name, p.weights.get(cam), cam, getattr(p, f"refined_{cam}"), kws[cam]))
             for k, p in enumerate(pairs) if p.used for cam in kws]
    out: dict = {}
    for (name, cam), var in zip(keys, (pool or PairWorkers(1)).map(_noise_task, tasks)):
        out.setdefault(name, {})[cam] = var
    return out


def residual_noise_limit(n_crossings: int, n_pairs: int, *, alpha: float, model_sd: float) -> float:
    """How many times its predicted noise a pair's RMS may be before the rule leaves it out.

    Under the noise model a pair's sum of squared residuals over n crossings is the predicted variance
    times a chi-square of 2 n - 6 degrees of freedom (two coordinates per crossing, the pose's six
    taken by the fit), so log(RMS / prediction) has the standard deviation 1 / sqrt(2 (2 n - 6)); the
    prediction's own error adds ``model_sd`` to it. The limit is exp(z sd) with z the standard normal's
    1 - alpha / (2 n_pairs) quantile (both cameras of every pair tested at once).

    Returns
    -------
    float
        The largest accepted RMS / predicted RMS.
    """
    dof = max(1, 2 * n_crossings - 6)
    z = NormalDist().inv_cdf(1.0 - alpha / (2 * max(1, n_pairs)))
    return float(np.exp(z * np.sqrt(model_sd ** 2 + 1.0 / (2.0 * dof))))


def residual_noise_rule(rms: np.ndarray, n: np.ndarray, expected: np.ndarray, *, alpha: float,
                        model_sd: float) -> tuple[np.ndarray, np.ndarray]:
    """Each pair's predicted RMS and how many times that its RMS may be (the residual rule of one camera).

    The prediction of pair k is its images' noise (``expected``, the sum of its crossings' predicted
    squared errors) scaled by the fit's own chi-square over the *other* pairs,
    c^2 = sum_j!=k n_j rms_j^2 / sum_j!=k expected_j, so a bad pair does not raise the yardstick it
    is judged by; the limit is ``residual_noise_limit``.

    Parameters
    ----------
    rms : ndarray, shape (m,)
        Each pair's RMS off the fitted lens model, pixels.
    n : ndarray of int, shape (m,)
        Its crossings.
    expected : ndarray, shape (m,)
        Sum over its crossings of the predicted squared error, px^2 (``refine.crossing_noise_var``).
    alpha, model_sd : float
        As ``residual_noise_limit``.

    Returns
    -------
    predicted : ndarray, shape (m,)
        Pixels.
    limits : ndarray, shape (m,)
        The largest accepted rms / predicted.
    """
    rms, n, expected = np.asarray(rms, float), np.asarray(n), np.asarray(expected, float)
    ssr = n * rms ** 2
    scale = np.sqrt((np.nansum(ssr) - ssr) / (expected.sum() - expected))
    predicted = scale * np.sqrt(expected / np.maximum(n, 1))
    limits = np.array([residual_noise_limit(int(k), rms.size, alpha=alpha, model_sd=model_sd) for k in n])
    return predicted, limits


def _leave_out_by_residual(pairs, obj, sizes, rows, cols, rig_dir, options: CalibrationOptions, cams: dict,
                           pool: PairWorkers | None = None) -> dict:
    """Leave out the pairs whose per-pair RMS, in either camera, is improbably far above the noise of
    its own images (``_pair_noise``; the noise's scale is the fit's chi-square over the other pairs,
    the limit ``residual_noise_limit``) and above ``pair_rms_floor_px``, one worst pair at a time,
    recalibrating after each. Returns the cameras of the last fit."""
    noise = _pair_noise(pairs, options, pool)
    for _ in range(len(pairs)):
        used = _require_pairs(pairs, rows, cols, rig_dir)
        if len(used) <= MIN_PAIRS:
            break
        worst, worst_score, why = None, 1.0, ""
        for cam in ("visible", "ir"):
            n = np.array([int(getattr(p, f"valid_{cam}").sum()) for p in used])
            rms = np.array([getattr(p, f"rms_{cam}_px") for p in used])
            expected = np.array([float(noise[p.name][cam][getattr(p, f"valid_{cam}")].sum()) for p in used])
            predicted, limits = residual_noise_rule(rms, n, expected, alpha=options.pair_noise_alpha,
                                                    model_sd=options.pair_noise_model_sd)
            for p, v, pred, limit in zip(used, rms, predicted, limits):
                score = v / (limit * pred)
                if v > options.pair_rms_floor_px and score > worst_score:
                    worst, worst_score = p, score
                    why = (f"{cam}: its crossings are {v:.3f} px RMS off the fitted lens model, {v / pred:.1f} times "
                           f"what the noise of its images predicts ({pred:.3f} px; the limit is {limit:.1f} times, "
                           f"a false alarm rate of {options.pair_noise_alpha:g} over the pairs, and "
                           f"{options.pair_rms_floor_px:g} px); left out and the calibration redone")
        if worst is None:
            break
        worst.used, worst.reason, worst.left_out_by_residual = False, why, True
        cams = _fit_cameras(pairs, obj, sizes, rows, cols, rig_dir, options)
    return cams


def _require_pairs(pairs: list[PairResult], rows: int, cols: int, rig_dir) -> list[PairResult]:
    used = [p for p in pairs if p.used]
    if len(used) >= MIN_PAIRS:
        return used
    counts = Counter(f for p in pairs for f in p.found.values())
    hint = "take more pairs with the whole rig in view of both cameras, or check the report (--report DIR)"
    if counts:
        (h, v), n = counts.most_common(1)[0]
        if n >= max(1, len([p for p in pairs if not p.used]) // 2) and (h, v) != (rows, cols):
            hint = (f"the images show {h} horizontal and {v} vertical wires, not {rows} x {cols}: "
                    f"try --rows {h} --cols {v}")
    reasons = "; ".join(f"{p.name}: {p.reason}" for p in pairs if not p.used)[:400]
    raise InputError(f"{rig_dir}: only {len(used)} usable rig pairs, at least {MIN_PAIRS} are needed ({reasons}); "
                     f"{hint}")
