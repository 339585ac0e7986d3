"""Evaluation of a fit on the Pose2Sim video against the multi-view reference (reference.h5).

The reference (``scripts/video_reference.py``) is BlazePose triangulated from three calibrated
views: independent of the monocular pipeline's 3D, though not motion capture (its own error is
about a centimetre, and biases shared by all views are invisible to it). It is at the video's
rate (60 fps), in the calibration's world frame (z up, floor at z = 0).

Timing: frame ``i`` of the video is at ``i / fps`` s, frame ``k`` of the fit at
``k / fit_fps`` s (both from the first video frame). The reference is resampled to the fit's
times by linear interpolation in time; fit frames after the last video frame are left out (and
counted). A stance label holds at a fit time where it holds at both neighbouring video frames
(at the frame itself where the times coincide).

Metrics (millimetres; names as in physmotion.evaluation.metrics where they are the same quantity):

* ``mpjpe_mm``: the 15 evaluation joints after aligning the pelvis (``metrics.mpjpe_mm``).
* ``root_err_mm``: global pelvis position error in the world frame (``metrics.root_err_mm``).
* ``body_pos_err_mm``: global (not root-aligned) error of the 15 evaluation joints.
* ``stance_foot_height_mean_mm`` / ``_max_mm``: over the frames where the reference has a foot
  in stance, the height above z = 0 of the fit's lowest joint of that foot (ankle or ball of
  the foot; on our body the ball sits 2.5 cm above the sole of a flat foot); the target is a
  height within ``foot_height_target_m`` (3 cm) of the floor: ``stance_foot_within_target``
  is the fraction of stance foot-frames with ``|height| <= target``.
* ``frames_evaluated``, ``frames_outside_reference``, ``stance_foot_frames``.

:func:`flip_detection_scores` compares detected left/right flip frames with reference labels.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np

from physmotion.body import skeleton
from physmotion.errors import InputError
from physmotion.evaluation import metrics
from physmotion.fitting.smoothing import butter_lowpass
from physmotion.signal.resample import resample_linear

#: Reference stance rule on triangulated BlazePose sole keypoints (heel, toe tip): one of
#: them lower than this (m) and slower than this (m/s). Looser than SPEC.md's 3 cm / 0.2 m/s
#: for motion-capture contact points: BlazePose's heel keypoint sits 3-8 cm above the sole, a
#: planted toe tip triangulates 1-5 cm high on the Pose2Sim views, and triangulation noise
#: makes a planted foot move 0.1-0.3 m/s even after the low-pass.
DEFAULT_STANCE_HEIGHT_M = 0.07
DEFAULT_STANCE_SPEED_MPS = 0.3
#: Low-pass (Hz) of the triangulated sole keypoints before their speed is taken.
DEFAULT_STANCE_LOWPASS_HZ = 6.0
#: A fit foot joint counts as on the floor during stance within this height (m).
DEFAULT_FOOT_HEIGHT_TARGET_M = 0.03
#: (left, right) foot joints whose lowest gives the fit's foot height.
FOOT_SIDES: tuple[tuple[int, int], tuple[int, int]] = ((7, 10), (8, 11))
_TIME_TOLERANCE_S = 1e-6


@dataclass(frozen=True)
class VideoReference:
    """The parts of reference.h5 that the evaluation uses.

    Attributes:
        joints: (T, 24, 3) canonical joints, world frame, metres (NaN where not triangulated).
        fps: the video's frame rate.
        stance: (T, 2) bool, left and right foot in stance.
        flips: (T, V) bool per-view left/right label swaps (the triangulation's labels).
        views: the V view names.
    """

    joints: np.ndarray
    fps: float
    stance: np.ndarray
    flips: np.ndarray
    views: tuple[str, ...]


def read_reference(path: str | os.PathLike) -> VideoReference:
    """Read a reference.h5; ``InputError`` naming the file and the missing field."""
    path = os.fspath(path)
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        raise InputError(
            f"{path}: reference not found (build it with scripts/video_reference.py)"
        ) from None
    except OSError as exc:
        raise InputError(f"{path}: not a readable HDF5 reference ({exc})") from None
    with f:
        missing = [k for k in ("joints", "fps", "stance", "flips", "views") if k not in f]
        if missing:
            raise InputError(
                f"{path}: missing dataset(s) {', '.join(missing)}: rebuild it with "
                "scripts/video_reference.py"
            )
        views = tuple(v.decode() if isinstance(v, bytes) else str(v) for v in f["views"][()])
        return VideoReference(
            joints=np.asarray(f["joints"][()], dtype=np.float64),
            fps=float(f["fps"][()]),
            stance=np.asarray(f["stance"][()], dtype=bool),
            flips=np.asarray(f["flips"][()], dtype=bool),
            views=views,
        )


def reference_times(n_frames: int, fps: float) -> np.ndarray:
    """(T,) times (s) of the video frames, ``i / fps``."""
    return np.arange(n_frames) / float(fps)


def interpolate_in_time(values: np.ndarray, fps: float, times: np.ndarray) -> np.ndarray:
    """(T, ...) samples at ``i / fps`` -> (len(times), ...) by linear interpolation in time.

    ``times`` must lie within the samples' span. NaN samples
    make the interpolated values next to them NaN.
    """
    values = np.asarray(values, dtype=np.float64)
    src = reference_times(values.shape[0], fps)
    return resample_linear(values, src, np.asarray(times, dtype=np.float64))


def labels_in_time(labels: np.ndarray, fps: float, times: np.ndarray) -> np.ndarray:
    """(T, ...) bool labels at ``i / fps`` -> at ``times``: true where both neighbouring
    frames are true (the frame itself where a time coincides with one)."""
    labels = np.asarray(labels, dtype=bool)
    pos = np.clip(np.asarray(times, dtype=np.float64) * float(fps), 0.0, labels.shape[0] - 1)
    lo = np.floor(pos + 1e-9).astype(np.int64)
    on_frame = np.abs(pos - np.round(pos)) < 1e-9
    hi = np.where(on_frame, lo, np.minimum(lo + 1, labels.shape[0] - 1))
    return labels[lo] & labels[hi]


def _finite_frames(pred: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Frames where every evaluation joint of both is finite."""
    joints = list(skeleton.EVAL_JOINTS)
    return np.isfinite(pred[:, joints]).all(axis=(1, 2)) & np.isfinite(ref[:, joints]).all(
        axis=(1, 2)
    )


def evaluate_against_reference(
    fit_joints: np.ndarray,
    fit_fps: float,
    reference: VideoReference | str | os.PathLike,
    foot_height_target_m: float = DEFAULT_FOOT_HEIGHT_TARGET_M,
    start_s: float = 0.0,
    foot_heights: np.ndarray | None = None,
) -> dict[str, Any]:
    """Metrics of a fit's world joints against the video reference (module docstring).

    Args:
        fit_joints: (T', 24, 3) the fit's joints, world frame (the calibration's), metres.
        fit_fps: the fit's frame rate (the workflow's 50 fps).
        reference: a :class:`VideoReference` or the path of a reference.h5.
        foot_height_target_m: the stance foot height counted as on the floor.
        start_s: the video time (s) of the fit's frame 0 (a chunk's start).
        foot_heights: optional (T', 2) height of each foot's sole (its lowest contact point,
            left and right); default: the lowest of each foot's joints (ankle, ball).

    Returns:
        a dict of the metrics (floats; NaN where there is nothing to average).
    """
    ref = read_reference(reference) if not isinstance(reference, VideoReference) else reference
    fit = np.asarray(fit_joints, dtype=np.float64)
    if fit.ndim != 3 or fit.shape[1:] != (skeleton.NUM_JOINTS, 3):
        raise InputError(
            f"video evaluation: fit joints have shape {fit.shape}, expected (T, 24, 3) in the "
            "world frame"
        )
    if fit_fps <= 0:
        raise InputError(f"video evaluation: fit fps must be > 0, got {fit_fps}")
    times_all = float(start_s) + np.arange(fit.shape[0]) / float(fit_fps)
    span = (ref.joints.shape[0] - 1) / float(ref.fps)
    inside = (times_all >= -1e-9) & (times_all <= span + 1e-9)
    times = times_all[inside]
    pred = fit[inside]
    gt = interpolate_in_time(ref.joints, ref.fps, times)
    ok = _finite_frames(pred, gt)
    out: dict[str, Any] = {
        "frames_evaluated": int(ok.sum()),
        "frames_outside_reference": int((~inside).sum()),
    }
    if ok.any():
        out["mpjpe_mm"] = metrics.mpjpe_mm(pred[ok], gt[ok])
        out["root_err_mm"] = metrics.root_err_mm(pred[ok], gt[ok])
        out["body_pos_err_mm"] = metrics.global_pos_err_mm(
            pred[ok], gt[ok], list(skeleton.EVAL_JOINTS)
        )
    else:
        out.update(mpjpe_mm=np.nan, root_err_mm=np.nan, body_pos_err_mm=np.nan)

    stance = labels_in_time(ref.stance, ref.fps, times)  # (T'', 2)
    if foot_heights is not None:
        heights = np.asarray(foot_heights, dtype=np.float64)[inside]
    else:  # (T'', 2) lowest joint of each foot
        heights = np.stack(
            [np.nanmin(pred[:, list(side), 2], axis=1) for side in FOOT_SIDES], axis=1
        )
    h = heights[stance & np.isfinite(heights)]
    out["stance_foot_frames"] = int(h.size)
    if h.size:
        out["stance_foot_height_mean_mm"] = float(h.mean() * 1000.0)
        out["stance_foot_height_max_mm"] = float(h.max() * 1000.0)
        out["stance_foot_within_target"] = float((np.abs(h) <= foot_height_target_m).mean())
    else:
        out.update(
            stance_foot_height_mean_mm=np.nan,
            stance_foot_height_max_mm=np.nan,
            stance_foot_within_target=np.nan,
        )
    return out


def flip_detection_scores(detected: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """``(precision, recall)`` of detected flip frames against reference labels.

    precision = true positives / detected frames, recall = true positives / reference flip
    frames; each is NaN where its denominator is 0 (nothing detected / nothing to find).
    """
    d = np.asarray(detected, dtype=bool)
    r = np.asarray(reference, dtype=bool)
    if d.shape != r.shape:
        raise InputError(
            f"flip scores: detected labels of shape {d.shape} vs reference of shape {r.shape}"
        )
    tp = float((d & r).sum())
    precision = tp / d.sum() if d.any() else float("nan")
    recall = tp / r.sum() if r.any() else float("nan")
    return float(precision), float(recall)


def stance_labels(
    sole_points: np.ndarray,
    fps: float,
    height_m: float = DEFAULT_STANCE_HEIGHT_M,
    speed_mps: float = DEFAULT_STANCE_SPEED_MPS,
    lowpass_hz: float = DEFAULT_STANCE_LOWPASS_HZ,
) -> np.ndarray:
    """(T, F) bool stance labels of F feet from their sole keypoints (T, F, P, 3), world frame.

    Rule (as SPEC.md's ground-truth contact labels, with thresholds for triangulated BlazePose
    keypoints: :data:`DEFAULT_STANCE_HEIGHT_M`): a foot is in stance in a frame where at least
    one of its P sole keypoints (BlazePose: heel and toe tip) is lower than ``height_m`` above
    z = 0 and slower than ``speed_mps``. Speeds are central
    differences of the trajectories after a zero-phase Butterworth low-pass at ``lowpass_hz``
    (frame-to-frame triangulation noise of a centimetre would otherwise read as 0.6 m/s at
    60 fps); heights are the unfiltered ones. Missing (NaN) keypoints are interpolated in time
    for the filter and never count as in contact.
    """
    pts = np.asarray(sole_points, dtype=np.float64)
    if pts.ndim != 4 or pts.shape[-1] != 3:
        raise InputError(f"stance labels: sole points of shape {pts.shape}, expected (T, F, P, 3)")
    T = pts.shape[0]
    finite = np.isfinite(pts).all(-1)
    if T < 3 or not finite.any():
        return np.zeros(pts.shape[:2], dtype=bool)
    flat = pts.reshape(T, -1)
    filled = np.empty_like(flat)
    frames = np.arange(T)
    for i in range(flat.shape[1]):
        ok = np.isfinite(flat[:, i])
        filled[:, i] = np.interp(frames, frames[ok], flat[ok, i]) if ok.any() else 0.0
    smooth = butter_lowpass(filled, fps, lowpass_hz, axis=0).reshape(pts.shape)
    speed = np.linalg.norm(np.gradient(smooth, axis=0), axis=-1) * float(fps)
    with np.errstate(invalid="ignore"):
        contact = finite & (pts[..., 2] < height_m) & (speed < speed_mps)
    return contact.any(axis=-1)
