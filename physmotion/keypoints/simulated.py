"""Simulated monocular pose detections: ground-truth motion -> what a pose network outputs.

The ``keypoints`` stage with backend ``simulated`` (paper section 3.1: a per-frame network gives
2D keypoints in pixels and 3D keypoints in camera coordinates, root-relative and up to scale).
A static virtual camera (:mod:`physmotion.cameras.camera`) looks at the ground-truth motion and a
seeded noise model turns the exact projection into detections. Every component is a parameter
of :class:`~physmotion.keypoints.noise.NoiseParams` (:mod:`physmotion.keypoints.noise`); zero
disables it. Presets (see docs/keypoints.md for the tables and the calibration):

* ``hmr``: an HMR-class per-frame network with the error structure of one network making
  both the 2D and the 3D (paper 3.1, 2.5D heatmaps), calibrated (benchmarks/
  calibrate_keypoints.py) so that the smoothed input has an MPJPE of about 80 mm (81.4) and the
  kinematic fit gains 5-20 % (12.4 %; paper Table 3: HMR 78.9 -> 73.6 mm, 7 %).
* ``blazepose``: derived from the measured model ``resources/noise/blazepose_noise_model.json``
  (BlazePose on the Pose2Sim demo, by the shared data team) by
  :func:`physmotion.keypoints.noise.blazepose_params`, with the error structure on top.

Noise model, per component (2D in units of the person's image height ``h``, 3D in metres):

* 2D, per keypoint and image coordinate: a per-sequence bias, an AR(1) drift (correlation
  time, stationary sigma, Gaussian/jump mixture innovations), white jitter; a common-mode share
  of the slow part, correlation between a keypoint and its parent; per-joint multipliers.
  ``shared_2d`` adds that share of the 3D error: the projection of the noisy 3D (below, without
  scale and outliers) placed at the true root, so the 2D and the 3D err together and a fit
  reprojecting into the 2D cannot undo it; the 2D terms above are then the independent part.
* 3D: per-sequence bone-length bias (left/right symmetric; equivalent to FK of the GT rotations
  with biased lengths); a per-sequence, per-bone compression/stretch of each bone's
  camera-depth component, its length kept (``depth_compression``, ``depth_stretch_sigma``:
  the bones pointing at the camera err most); limb-direction perturbations of every bone, a
  bias plus an AR(1) drift, applied along the kinematic chain so bone lengths stay exact;
  depth-sign episodes per limb (arm / leg mirrored in depth about the shoulder / hip); per-joint
  drift and white noise; the depth (camera z) component of all 3D noise multiplied by
  ``depth_factor_3d``; a constant per-sequence rotation of the 3D frame; a per-frame scale
  error (AR(1)).
* Outliers / occlusions: bursts per keypoint (a two-state renewal process) in which the
  keypoint is displaced (2D and 3D) and its confidence is low.
* Dropouts: bursts per keypoint with confidence 0 (the detector lost the keypoint).
* Whole-body left/right label flips (rate per second, duration): left and right keypoints swap
  (``skeleton.MIRROR``) in 2D, 3D and confidence, with their normal (high) confidence.
* Confidence: high (``confidence_range``) and mildly anti-correlated with the error (the 2D
  error, which carries the shared part, plus ``confidence_error_3d_weight`` times the 3D error);
  0 for keypoints outside the image or behind the camera and in dropouts.

Each component draws from its own random stream (``_STREAMS``; later components appended), so
switching one on or off leaves the draws of all others unchanged.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping

import numpy as np

from physmotion.body import skeleton
from physmotion.cameras.camera import (
    Camera,
    in_image,
    project_camera,
    world_to_camera,
    world_to_camera_direction,
)
from physmotion.errors import InputError
from physmotion.keypoints.noise import NoiseParams
from physmotion.keypoints.random_processes import (
    _adjacent_mix,
    _normal,
    _random_unit,
    _rotvec_matrix,
    ar1_process,
    burst_mask,
)

_LOG = logging.getLogger(__name__)

_PARENTS = np.array(skeleton.PARENTS)
_MIRROR = np.array(skeleton.MIRROR)
_J = skeleton.NUM_JOINTS
_B = skeleton.NUM_BONES


# ---------------------------------------------------------------------------------------------
# The simulator
# ---------------------------------------------------------------------------------------------

# Independent random streams, one per component (spawned from the sequence generator in this
# order), so enabling or changing one component leaves the draws of the others unchanged.
_STREAMS = (
    "bias2d", "drift2d", "white2d", "common2d_bias", "common2d_drift", "bones", "dir_bias",
    "dir_drift", "joint3d_drift", "joint3d_white", "frame", "scale_bias", "scale_drift",
    "outliers", "flips", "confidence", "confidence_outlier",
    # appended (later components), so the streams above draw as before
    "depth_stretch", "limb_depth_flips", "dropouts",
)  # fmt: skip


def person_height_px(clean2d: np.ndarray, valid: np.ndarray | None = None) -> float:
    """The person's image height ``h``: median over frames of the joints' vertical extent."""
    v = clean2d[..., 1]
    if valid is not None:
        keep = valid.all(axis=1)
        v = v[keep] if keep.any() else v
    extent = np.nanmax(v, axis=1) - np.nanmin(v, axis=1)
    return float(np.nanmedian(extent))


def _error_2d(
    streams: Mapping[str, np.random.Generator], p: NoiseParams, n: int, fps: float
) -> np.ndarray:
    """(n, 24, 2) 2D error in units of ``h`` before outliers: per-sequence bias plus AR(1) drift
    (with its common-mode share, mixed with the parent's), white jitter, per-joint multipliers."""
    mult2d = np.asarray(p.joint_multiplier_2d)[None, :, None]
    bias2d = _normal(streams["bias2d"], (1, _J, 2), p.bias_2d_h)
    drift2d = ar1_process(
        streams["drift2d"], (n, _J, 2), p.drift_2d_h, p.drift_tau_2d_s, fps,
        p.drift_jump_rate_2d_hz, p.drift_jump_fraction_2d,
    )  # fmt: skip
    slow = bias2d + drift2d
    if p.common_mode_2d > 0:
        common = _normal(streams["common2d_bias"], (1, 1, 2), p.bias_2d_h) + ar1_process(
            streams["common2d_drift"], (n, 1, 2), p.drift_2d_h, p.drift_tau_2d_s, fps,
            p.drift_jump_rate_2d_hz, p.drift_jump_fraction_2d,
        )  # fmt: skip
        slow = math.sqrt(1.0 - p.common_mode_2d) * slow + math.sqrt(p.common_mode_2d) * common
    slow = _adjacent_mix(slow, p.adjacent_corr_2d)
    white2d = _normal(streams["white2d"], (n, _J, 2), p.white_2d_h)
    return mult2d * (slow + white2d)


def _outlier_bursts(
    g: np.random.Generator, p: NoiseParams, n: int, fps: float, h_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outlier / occlusion bursts per keypoint, a displacement constant over each burst: the
    (n, 24) mask, the 2D displacement (units of ``h``) and the 3D one (m)."""
    outlier = np.zeros((n, _J), dtype=bool)
    out2d = np.zeros((n, _J, 2))
    out3d = np.zeros((n, _J, 3))
    if p.outlier_rate > 0:
        mean_on = max(1.0, p.outlier_burst_s * fps)
        outlier, episode = burst_mask(
            g, n, _J, mean_on, mean_on * (1.0 - p.outlier_rate) / p.outlier_rate
        )
        n_ep = int(episode.max()) + 1
        if n_ep > 0:
            # Log-normal magnitudes with the given median and 90th percentile (z_0.9 = 1.2816).
            ratio = p.outlier_p90_h / p.outlier_median_h if p.outlier_median_h > 0 else 1.0
            mag = p.outlier_median_h * np.exp(math.log(ratio) / 1.2815516 * g.standard_normal(n_ep))
            dir2 = _random_unit(g, (n_ep,), 2)
            dir3 = _random_unit(g, (n_ep,), 3)
            ep = np.where(outlier, episode, 0)
            out2d = np.where(outlier[..., None], (mag[:, None] * dir2)[ep], 0.0)
            out3d = np.where(outlier[..., None], (h_m * mag[:, None] * dir3)[ep], 0.0)
    return outlier, out2d, out3d


#: The limbs whose depth sign a monocular network can get wrong (``limb_depth_flip_*``): the
#: bones (child joints) of each arm and leg below the shoulder / hip.
LIMB_BONES: tuple[tuple[str, ...], ...] = tuple(
    tuple(f"{side}_{j}" for j in chain)
    for chain in (("elbow", "wrist", "hand"), ("knee", "ankle", "foot"))
    for side in ("left", "right")
)


def _biased_bones(
    streams: Mapping[str, np.random.Generator], p: NoiseParams, joints: np.ndarray, camera: Camera
) -> tuple[np.ndarray, np.ndarray]:
    """The GT bone vectors in camera axes scaled by the per-sequence length ratios (n, 23, 3)
    and their lengths (n, 23, 1); with ``depth_stretch_*``, each bone's camera-depth component
    times its per-sequence factor, the length kept (the bone turns towards or away from the
    image plane, most where it points along the optical axis)."""
    g = streams["bones"]
    ratio = np.asarray(p.bone_ratio_mean) * (1.0 + _normal(g, (_B,), p.bone_ratio_sigma))
    ratio = 0.5 * (ratio + ratio[_MIRROR[1:] - 1])  # left/right symmetric
    ratio = np.maximum(ratio, 0.05)
    bone_vec = world_to_camera_direction(joints[:, 1:] - joints[:, _PARENTS[1:]], camera)
    bone_vec = bone_vec * ratio[None, :, None]
    bone_len = np.linalg.norm(bone_vec, axis=-1, keepdims=True)
    if p.depth_compression > 0 or p.depth_stretch_sigma > 0:
        factor = (1.0 - p.depth_compression) * (
            1.0 + _normal(streams["depth_stretch"], (_B,), p.depth_stretch_sigma)
        )
        stretched = bone_vec * np.where(np.arange(3) == 2, np.maximum(factor, 0.0)[:, None], 1.0)
        norm = np.linalg.norm(stretched, axis=-1, keepdims=True)
        bone_vec = np.where(norm > 1e-12, stretched * bone_len / np.maximum(norm, 1e-12), bone_vec)
    return bone_vec, bone_len


def limb_depth_flips(g: np.random.Generator, p: NoiseParams, n: int, fps: float) -> np.ndarray:
    """(n, 4) True where a limb of :data:`LIMB_BONES` is mirrored in depth (episodes)."""
    if p.limb_depth_flip_rate_hz <= 0:
        return np.zeros((n, len(LIMB_BONES)), dtype=bool)
    mean_on = max(1.0, p.limb_depth_flip_s * fps)
    mean_off = max(0.0, fps / p.limb_depth_flip_rate_hz - mean_on)
    return burst_mask(g, n, len(LIMB_BONES), mean_on, mean_off)[0]


def _keypoints_3d(
    streams: Mapping[str, np.random.Generator],
    p: NoiseParams,
    joints: np.ndarray,
    camera: Camera,
    fps: float,
    out3d: np.ndarray,
) -> dict[str, np.ndarray]:
    """The noisy 3D keypoints ``kp3d`` (camera frame, pelvis-relative, times the scale), the
    biased bone lengths ``bone_len`` (n, 23, 1), the per-frame ``scale`` (n,), the limbs'
    ``depth_flip`` (n, 4) and ``metric``: ``kp3d`` without the scale and the outliers, the
    pose the shared 2D error projects (module docstring, "3D")."""
    n = joints.shape[0]
    axis_scale = np.array([1.0, 1.0, p.depth_factor_3d])
    bone_vec, bone_len = _biased_bones(streams, p, joints, camera)
    dir_mult = np.asarray(p.dir_multiplier)[None, :, None] * axis_scale
    dir_err = _normal(streams["dir_bias"], (1, _B, 3), p.dir_bias_rad) + ar1_process(
        streams["dir_drift"], (n, _B, 3), p.dir_drift_rad, p.dir_tau_s, fps,
        p.dir_jump_rate_hz, p.dir_jump_fraction,
    )  # fmt: skip
    unit = bone_vec / np.maximum(bone_len, 1e-12) + dir_mult * dir_err
    unit /= np.maximum(np.linalg.norm(unit, axis=-1, keepdims=True), 1e-12)
    bone_vec = np.where(bone_len > 1e-12, bone_len * unit, bone_vec)
    depth_flip = limb_depth_flips(streams["limb_depth_flips"], p, n, fps)
    for limb, bones in enumerate(LIMB_BONES):  # the limb mirrored about its root's depth
        if not depth_flip[:, limb].any():
            continue
        idx = [skeleton.JOINT_NAMES.index(b) - 1 for b in bones]
        bone_vec[:, idx, 2] = np.where(depth_flip[:, limb, None], -1.0, 1.0) * bone_vec[:, idx, 2]
    kp3d = np.zeros((n, _J, 3))
    for j in range(1, _J):  # parents precede children: one pass down the tree
        kp3d[:, j] = kp3d[:, _PARENTS[j]] + bone_vec[:, j - 1]
    jitter = ar1_process(
        streams["joint3d_drift"], (n, _J, 3), p.joint_drift_3d_m * axis_scale, p.joint_tau_3d_s, fps
    )
    jitter = jitter + _normal(streams["joint3d_white"], (n, _J, 3), p.joint_white_3d_m)
    own = out3d.copy()
    own[:, 0] = 0.0
    jitter = jitter + out3d
    jitter[:, 0] = 0.0  # the output is pelvis-relative
    kp3d += jitter
    # Out-of-plane tilts (about camera x and y) are ambiguous, the in-plane roll is fixed by
    # the image: the roll's sigma is divided by the depth factor.
    frame_rot = _rotvec_matrix(
        _normal(streams["frame"], (3,), math.radians(p.frame_rotation_sigma_deg))
        / np.array([1.0, 1.0, max(1.0, p.depth_factor_3d)])
    )
    kp3d = kp3d @ frame_rot.T
    metric = kp3d - own @ frame_rot.T
    scale = (1.0 + _normal(streams["scale_bias"], (), p.scale_bias_sigma)) * (
        1.0 + ar1_process(streams["scale_drift"], (n,), p.scale_sigma, p.scale_tau_s, fps)
    )
    kp3d *= scale[:, None, None]
    return {
        "kp3d": kp3d, "bone_len": bone_len, "scale": scale, "metric": metric,
        "depth_flip": depth_flip,
    }  # fmt: skip


def _keypoints_2d(
    p: NoiseParams,
    camera: Camera,
    cam_joints: np.ndarray,
    clean2d: np.ndarray,
    metric: np.ndarray,
    own2d_px: np.ndarray,
    h_px: float,
    h_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The 2D keypoints: the exact projection plus ``shared_2d`` times the projected 3D error
    (the noisy 3D ``metric`` placed at the true root) plus the 2D model's own error
    ``own2d_px``; and the (n, 24) error the confidence tracks, in units of ``h``: the 2D
    error, plus ``confidence_error_3d_weight`` times the 3D error in person heights."""
    if p.shared_2d > 0:
        shared = project_camera(metric + cam_joints[:, :1], camera) - clean2d
        kp2d = clean2d + p.shared_2d * shared + own2d_px
    else:
        kp2d = clean2d + own2d_px
    err_h = np.linalg.norm(kp2d - clean2d, axis=-1) / h_px
    if p.confidence_error_3d_weight > 0:
        err3d = np.linalg.norm(metric - (cam_joints - cam_joints[:, :1]), axis=-1)
        err_h = err_h + p.confidence_error_3d_weight * err3d / max(h_m, 1e-6)
    return kp2d, err_h


def _confidence(
    streams: Mapping[str, np.random.Generator],
    p: NoiseParams,
    err_h: np.ndarray,
    outlier: np.ndarray,
) -> np.ndarray:
    """(n, 24) confidence from each keypoint's own 2D error ``err_h`` (units of ``h``), before
    label flips; outliers get the low ``outlier_confidence`` range."""
    g = streams["confidence"]
    lo, hi = p.confidence_range
    conf = np.clip(
        hi - p.confidence_error_slope * err_h + _normal(g, err_h.shape, p.confidence_sigma), lo, hi
    )
    olo, ohi = p.outlier_confidence
    if outlier.any():
        u = streams["confidence_outlier"].random(err_h.shape)
        conf = np.where(outlier, olo + (ohi - olo) * u, conf)
    return conf


def _flip_frames(g: np.random.Generator, p: NoiseParams, n: int, fps: float) -> np.ndarray:
    """(n,) True on the frames whose left/right labels are swapped (bursts of frames)."""
    flip = np.zeros(n, dtype=bool)
    if p.flip_rate_hz > 0:
        mean_on = max(1.0, p.flip_duration_s * fps)
        mean_off = fps / p.flip_rate_hz - mean_on
        if mean_off < 0:
            raise InputError(
                "keypoints.noise: flip_rate_hz x flip_duration_s must be < 1 "
                f"(got {p.flip_rate_hz} x {p.flip_duration_s})"
            )
        flip = burst_mask(g, n, 1, mean_on, mean_off)[0][:, 0]
    return flip


def _dropouts(g: np.random.Generator, p: NoiseParams, n: int, fps: float) -> np.ndarray:
    """(n, 24) True in a keypoint's dropout bursts (confidence 0: the detector lost it)."""
    if p.dropout_rate <= 0:
        return np.zeros((n, _J), dtype=bool)
    mean_on = max(1.0, p.dropout_burst_s * fps)
    return burst_mask(g, n, _J, mean_on, mean_on * (1.0 - p.dropout_rate) / p.dropout_rate)[0]


def _swap_labels(flip: np.ndarray, *arrays: np.ndarray) -> list[np.ndarray]:
    """Copies of the per-keypoint ``arrays`` (n, 24, ...) with the left/right labels of the
    ``flip`` frames swapped (``skeleton.MIRROR``)."""
    out = [a.copy() for a in arrays]
    if flip.any():
        for a in out:
            a[flip] = a[flip][:, _MIRROR]
    return out


def _checked_joints(gt: Mapping[str, np.ndarray], fps: float) -> np.ndarray:
    """The ground truth's (T, 24, 3) ``joints`` as float64; ``InputError`` for a missing or
    misshapen dataset or a rate that is not positive."""
    if "joints" not in gt:
        raise InputError("ground truth: no 'joints' dataset")
    joints = np.asarray(gt["joints"], dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (_J, 3):
        raise InputError(f"ground truth joints: expected (T, {_J}, 3), got {joints.shape}")
    if fps <= 0:
        raise InputError(f"fps must be > 0, got {fps}")
    return joints


def simulate_keypoints(
    gt: Mapping[str, np.ndarray],
    camera: Camera,
    fps: float,
    params: NoiseParams,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """Simulated 2D/3D keypoints with confidences for a ground-truth motion.

    Args:
        gt: ground truth with ``joints`` (T, 24, 3) world positions (m). Other fields of the
            ingest artifact (``root_quat``, ``local_quat``, ``bone_lengths``) are accepted and
            not needed: the biased skeleton scales each GT bone vector by its length ratio,
            which equals FK of the GT rotations with the biased lengths.
        camera: the static camera.
        fps: frame rate (sets the AR(1) correlations and the burst/flip rates).
        params: the noise model.
        rng: the sequence's generator (:func:`sequence_rng`).

    Returns:
        ``keypoints2d`` (T, 24, 2) px; ``keypoints3d`` (T, 24, 3) camera frame, pelvis-relative,
        m, times the per-frame ``scale``; ``confidence`` (T, 24) in [0, 1]; diagnostics:
        ``clean2d`` (T, 24, 2) the exact projection, ``clean3d`` (T, 24, 3) ``R (joints -
        pelvis)``, ``outlier`` (T, 24) bool, ``flip`` (T,) bool, ``scale`` (T,),
        ``visible`` (T, 24) bool (inside the image and in front of the camera),
        ``bone_lengths`` (23,) the biased GT bone lengths (median over frames), and scalars
        ``person_height_px``, ``person_height_m``. Every per-keypoint output is in output-label
        order (after flips).
    """
    joints = _checked_joints(gt, fps)
    n = joints.shape[0]
    streams = dict(zip(_STREAMS, rng.spawn(len(_STREAMS)), strict=True))

    # Exact camera-frame joints and projection.
    cam_joints = world_to_camera(joints, camera)
    clean2d = project_camera(cam_joints, camera)
    in_front = cam_joints[..., 2] > 1e-6
    h_px = person_height_px(clean2d, in_front)
    if not (math.isfinite(h_px) and h_px > 1.0):
        raise InputError(
            f"the person is not in view of the camera (image height {h_px:.3g} px); "
            "check keypoints.camera (distance_m, height_m, azimuth_deg)"
        )
    h_m = float(np.median(joints[..., 2].max(axis=1) - joints[..., 2].min(axis=1)))

    err2d_h = _error_2d(streams, params, n, fps)
    outlier, out2d, out3d = _outlier_bursts(streams["outliers"], params, n, fps, h_m)
    d3 = _keypoints_3d(streams, params, joints, camera, fps, out3d)
    kp3d = d3["kp3d"]
    kp2d, err_h = _keypoints_2d(
        params, camera, cam_joints, clean2d, d3["metric"], h_px * (err2d_h + out2d), h_px, h_m
    )
    conf = _confidence(streams, params, err_h, outlier)
    dropout = _dropouts(streams["dropouts"], params, n, fps)

    # Whole-body left/right label flips.
    flip = _flip_frames(streams["flips"], params, n, fps)
    kp2d, kp3d, conf, outlier, front = _swap_labels(flip, kp2d, kp3d, conf, outlier, in_front)
    conf = np.where(dropout, 0.0, conf)  # dropouts: output-label order, after the flips

    # Keypoints outside the image, or joints behind the camera, have confidence 0.
    visible = in_image(kp2d, camera) & front & np.isfinite(kp2d).all(axis=-1)
    return {
        "keypoints2d": kp2d,
        "keypoints3d": kp3d,
        "confidence": np.where(visible, conf, 0.0),
        "clean2d": clean2d,
        "clean3d": cam_joints - cam_joints[:, :1],
        "outlier": outlier,
        "flip": flip,
        "visible": visible,
        "dropout": dropout,
        "limb_depth_flip": d3["depth_flip"],
        "scale": d3["scale"],
        "bone_lengths": np.median(d3["bone_len"][..., 0], axis=0),
        "person_height_px": np.float64(h_px),
        "person_height_m": np.float64(h_m),
    }
