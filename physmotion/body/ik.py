"""Analytical inverse kinematics: joint positions -> joint rotations (paper section 3.2).

Swing-twist decomposition as in HybrIK (Li et al. 2021): each joint with one child gets the
minimal *swing* that turns its rest bone direction onto the observed one; the *twist* about the
bone is free in positions, so it is taken from a reference rotation when one is known
(retargeting from mocap keeps the source's twist) or set to zero relative to the parent (the
paper's initialisation, optimised later). Joints with several children (pelvis, spine3) get the
least-squares rotation (Kabsch) of their rest child offsets onto the observed ones; that is also
the root orientation. Leaf joints (head, hands, balls of the feet) keep the reference rotation,
or their parent's.

All joints are vectorised over time.

The IK *stage* (:func:`ik_from_keypoints`, :func:`make_ik_artifact`) turns one chunk's 2D/3D
keypoints into this representation: world frame, the person's scale from the mean bone
length (section 3.1), zero-twist rotations (section 3.2) and a root translation from the 2D
reprojection. See docs/ik-and-smoothing.md.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from physmotion.body import skeleton
from physmotion.body.kinematics import forward_kinematics_np, local_from_global
from physmotion.body.rotations import (
    Tensor,
    kabsch,
    matrix_to_quat,
    quat_between,
    quat_conj,
    quat_make_continuous,
    quat_mul,
    quat_rotate,
)
from physmotion.errors import InputError
from physmotion.io.artifacts import (
    CAMERA_KEYS,
    Artifact,
    artifact_fps,
    camera_datasets,
    motion_datasets,
    sequence_attrs,
    write_artifact,
)

_CHILDREN = [skeleton.children(j) for j in range(skeleton.NUM_JOINTS)]


def solve_global_rotations(
    joints: Tensor, bone_lengths: Tensor, twist_reference: Tensor | None = None
) -> Tensor:
    """Global joint rotations (T, 24, 4) that reproduce the bone directions of ``joints``.

    Args:
        joints: (T, 24, 3) joint positions.
        bone_lengths: (23,) lengths that weight the Kabsch fits (rest offsets = dir * length).
        twist_reference: optional (T, 24, 4) global rotations whose twist about each bone is
            kept (and which leaf joints copy); ``None`` means zero twist relative to the parent.
    """
    dtype = joints.dtype
    dirs = torch.as_tensor(skeleton.REST_DIRECTIONS, dtype=dtype)
    t = joints.shape[0]
    glob: list[Tensor | None] = [None] * skeleton.NUM_JOINTS
    for level in skeleton.levels():
        for j in level.tolist():
            kids = _CHILDREN[j]
            parent = skeleton.PARENTS[j]
            base = _base_rotation(j, parent, glob, twist_reference, t, dtype)
            if len(kids) >= 2:
                rest = dirs[[c - 1 for c in kids]] * bone_lengths[[c - 1 for c in kids], None]
                observed = joints[:, kids] - joints[:, [j]]
                rot = kabsch(rest.expand(t, -1, -1), observed)
                glob[j] = matrix_to_quat(rot)
            elif len(kids) == 1:
                c = kids[0]
                observed = joints[:, c] - joints[:, j]
                current = quat_rotate(base, dirs[c - 1].expand(t, 3))
                glob[j] = quat_mul(quat_between(current, observed), base)
            else:
                glob[j] = base
    out = torch.stack(glob, dim=1)
    return quat_make_continuous(out, dim=0)


def _base_rotation(
    j: int,
    parent: int,
    glob: list[Tensor | None],
    twist_reference: Tensor | None,
    t: int,
    dtype: torch.dtype,
) -> Tensor:
    if twist_reference is not None:
        return twist_reference[:, j]
    if parent < 0:
        q = torch.zeros(t, 4, dtype=dtype)
        q[:, 0] = 1.0
        return q
    return glob[parent]


def solve_local_rotations(
    joints: Tensor, bone_lengths: Tensor, twist_reference: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Root rotation (T, 4) and local rotations (T, 23, 4) from joint positions."""
    glob = solve_global_rotations(joints, bone_lengths, twist_reference)
    local = quat_make_continuous(local_from_global(glob), dim=0)
    return glob[:, 0], local


def relative_rotation(a: Tensor, b: Tensor) -> Tensor:
    """Rotation ``a^-1 b``."""
    return quat_mul(quat_conj(a), b)


# ---------------------------------------------------------------------------------------------
# The IK stage: keypoints of one chunk -> an initial motion (paper sections 3.1-3.2).
# ---------------------------------------------------------------------------------------------

DEFAULT_MIN_CONFIDENCE = 0.3
"""Keypoints (and bones whose two ends are) below this confidence are ignored by the fits."""

DEFAULT_MIN_ROOT_KEYPOINTS = 4
"""Fewest confident keypoints a frame needs for its own root-translation solve."""

_BONE_PARENTS = np.array(skeleton.PARENTS[1:])

_LOG = logging.getLogger(__name__)


def reference_mean_bone_length(ik_config: Mapping[str, Any] | None = None) -> float:
    """The person's scale (paper 3.1): ``ik.mean_bone_length_m``, or the template body's."""
    value = (ik_config or {}).get("mean_bone_length_m")
    if value is None:
        return float(skeleton.TEMPLATE_BONE_LENGTHS.mean())
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise InputError(
            f"config ik.mean_bone_length_m must be a positive length in m, got {value}"
        )
    return value


def estimate_bone_lengths(
    joints: np.ndarray,
    confidence: np.ndarray,
    reference_mean: float,
    min_confidence: float = DEFAULT_MIN_CONFIDENCE,
    max_iterations: int = 20,
    log: logging.Logger | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-sequence body and per-frame scale from 3D keypoints known up to a per-frame scale.

    Paper section 3.1: "the global scale of the person is approximated using the mean bone
    length". A bone counts in a frame when both of its joints have confidence
    ``>= min_confidence``. Vectorised over frames:

    1. ``L_b`` = median over the bone's confident frames of its detected length ``l_tb``.
    2. Alternate (at most ``max_iterations`` times, until the proportions stop changing):
       per-frame scale ``s_t = sum_b w_tb L_b / sum_b w_tb l_tb`` (confidence weights ``w``
       over the confident bones of frame t: a ratio of like-for-like bones), and
       ``L_b`` = median over confident frames of ``s_t l_tb``. This removes the estimator's
       per-frame scale jitter from the proportions, also for bones seen in only some frames
       (a plain median of raw lengths mixes the scales of different frame subsets).

    ``L`` is left/right symmetrised and rescaled so that its mean is ``reference_mean``; the
    per-frame scale is then recomputed against that body.

    Args:
        joints: (T, 24, 3) joint positions up to a per-frame scale (any frame orientation).
        confidence: (T, 24) keypoint confidences in [0, 1].
        reference_mean: the body's mean bone length (m).

    Returns:
        bone_lengths (23,) in m and scale (T,): multiply frame t's keypoints by ``scale[t]``
        to bring them to that body. Frames without a confident bone get the scale of their
        neighbours (linear interpolation in time).
    """
    log = log or _LOG
    lengths = skeleton.bone_lengths_from_joints(joints)  # (T, 23)
    weight = np.minimum(confidence[:, 1:], confidence[:, _BONE_PARENTS])
    ok = (weight >= min_confidence) & np.isfinite(lengths) & (lengths > 0)
    never = ~ok.any(axis=0)
    if never.any():
        names = [skeleton.JOINT_NAMES[b + 1] for b in np.flatnonzero(never)]
        log.warning(
            "bones with no confident frame (confidence < %.2f); their length is the median "
            "over all frames: %s",
            min_confidence,
            ", ".join(names),
        )
        ok[:, never] = np.isfinite(lengths[:, never])
    weight = np.where(ok, np.maximum(weight, 1e-6), 0.0)

    def masked_median(values: np.ndarray) -> np.ndarray:
        return np.nanmedian(np.where(ok, values, np.nan), axis=0)

    def frame_scale(body: np.ndarray, what: str | None) -> np.ndarray:
        num = (weight * body).sum(axis=1)
        den = (weight * np.where(ok, lengths, 0.0)).sum(axis=1)
        good = den > 1e-12
        return _interpolate_invalid(num / np.where(good, den, 1.0), good, what, log)

    body = masked_median(lengths)
    for _ in range(max_iterations):
        refined = masked_median(frame_scale(body, None)[:, None] * lengths)
        refined = refined * (body.mean() / refined.mean())  # fix the free overall scale
        change = np.abs(refined - body).max() / body.mean()
        body = refined
        if change < 1e-12:
            break
    body = skeleton.symmetric_bone_lengths(body)
    body = body * (reference_mean / body.mean())
    return body, frame_scale(body, "per-frame scale: no confident bone")


def solve_root_translation(
    keypoints2d: np.ndarray,
    joints_cam: np.ndarray,
    confidence: np.ndarray,
    K: np.ndarray,
    min_confidence: float = DEFAULT_MIN_CONFIDENCE,
    min_keypoints: int = DEFAULT_MIN_ROOT_KEYPOINTS,
    refine_iterations: int = 2,
    log: logging.Logger | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame pelvis positions ``t_c`` (T, 3) from 2D keypoints and root-relative 3D.

    Minimises, per frame, the confidence-weighted reprojection error
    ``sum_k c_k ||pi(K (X_k + t_c)) - u_k||^2`` of the root-relative camera-frame joints
    ``X_k`` (paper 3.1: absolute root position from the 2D and 3D pose). Multiplying out the
    pinhole division gives two linear equations per keypoint (DLT style), with
    ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` and ``(X, Y, Z) = X_k``::

        fx tx + s ty + (cx - u) tz = (u - cx) Z - fx X - s Y
                fy ty + (cy - v) tz = (v - cy) Z - fy Y

    whose residuals are pixel errors times the depth ``Z + tz``. The weighted normal equations
    (3x3 per frame) are solved for all frames at once; ``refine_iterations`` re-solves divide
    each equation by the previous depth estimate (relative to the pelvis's, clipped to
    [0.5, 2]), so the minimised residual is the pixel error itself (exact data is recovered
    exactly either way).

    Keypoints with ``c < min_confidence`` get zero weight. Frames with fewer than
    ``min_keypoints`` confident keypoints (or a singular system) take the linear interpolation
    of their valid neighbours in time (held constant beyond the ends), with a warning.

    Returns:
        t_c (T, 3) and valid (T,) (False where interpolated).
    """
    log = log or _LOG
    uv = np.asarray(keypoints2d, dtype=np.float64)
    x = np.asarray(joints_cam, dtype=np.float64)
    c = np.asarray(confidence, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    w = np.where((c >= min_confidence) & np.isfinite(uv).all(-1) & np.isfinite(x).all(-1), c, 0.0)
    uv = np.nan_to_num(uv)
    x = np.nan_to_num(x)
    a_mat, b_vec = _reprojection_equations(uv, x, K)
    valid = (w > 0).sum(axis=1) >= min_keypoints
    eq_w = w
    t_c = np.zeros((uv.shape[0], 3))
    for it in range(1 + max(0, refine_iterations)):
        if it > 0:
            # Reweight: linear residual / depth = pixel residual. Depths relative to the
            # pelvis's (a per-frame constant does not change the minimiser), clipped to
            # [0.5, 2] so that a keypoint estimated near or behind the camera cannot dominate.
            tz = t_c[:, None, 2]
            ratio = np.where(tz > 1e-6, (x[..., 2] + tz) / np.where(tz > 1e-6, tz, 1.0), 1.0)
            eq_w = w / np.clip(ratio, 0.5, 2.0) ** 2
        normal = np.einsum("tk,tkri,tkrj->tij", eq_w, a_mat, a_mat)
        rhs = np.einsum("tk,tkri,tkr->ti", eq_w, a_mat, b_vec)
        if it == 0:
            cond = np.linalg.cond(np.where(valid[:, None, None], normal, np.eye(3)))
            valid &= np.isfinite(cond) & (cond < 1e12)
            if not valid.any():
                raise InputError(
                    f"root translation: no frame has {min_keypoints} keypoints with confidence "
                    f">= {min_confidence} in a non-degenerate configuration"
                )
        normal = np.where(valid[:, None, None], normal, np.eye(3))
        t_c = np.linalg.solve(normal, rhs[..., None])[..., 0]
    if not valid.all():
        _warn_invalid_root_frames(log, valid, min_keypoints)
    t_c = np.stack([_interpolate_invalid(t_c[:, i], valid, None, log) for i in range(3)], -1)
    return t_c, valid


def _reprojection_equations(
    uv: np.ndarray, x: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``solve_root_translation``'s linear system: A (T, K, 2, 3) and b (T, K, 2), two
    equations ``A t_c = b`` per keypoint from pixels ``uv`` (T, K, 2) and root-relative
    camera-frame joints ``x`` (T, K, 3) (both finite) under the intrinsics ``K``."""
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    du, dv = uv[..., 0] - cx, uv[..., 1] - cy  # (T, K)
    zero, one = np.zeros_like(du), np.ones_like(du)
    a_mat = np.stack(
        [np.stack([fx * one, s * one, -du], -1), np.stack([zero, fy * one, -dv], -1)], -2
    )
    b_vec = np.stack(
        [du * x[..., 2] - fx * x[..., 0] - s * x[..., 1], dv * x[..., 2] - fy * x[..., 1]], -1
    )
    return a_mat, b_vec


def _warn_invalid_root_frames(log: logging.Logger, valid: np.ndarray, min_keypoints: int) -> None:
    bad = np.flatnonzero(~valid)
    log.warning(
        "root translation: %d of %d frames have fewer than %d confident keypoints (or a "
        "degenerate system); interpolated from neighbours (frames %s%s)",
        bad.size,
        valid.size,
        min_keypoints,
        ", ".join(map(str, bad[:10])),
        ", ..." if bad.size > 10 else "",
    )


def _interpolate_invalid(
    values: np.ndarray, valid: np.ndarray, what: str | None, log: logging.Logger
) -> np.ndarray:
    """Replace ``values[~valid]`` by linear interpolation in time of the valid ones."""
    if valid.all():
        return values
    if not valid.any():
        raise InputError(f"{what or 'values'}: no valid frame to interpolate from")
    if what is not None:
        log.warning("%s in %d of %d frames: interpolated", what, int((~valid).sum()), valid.size)
    frames = np.arange(values.shape[0])
    return np.interp(frames, frames[valid], values[valid])


def ik_from_keypoints(
    keypoints2d: np.ndarray,
    keypoints3d: np.ndarray,
    confidence: np.ndarray,
    K: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    reference_mean_bone_length: float,
    min_confidence: float = DEFAULT_MIN_CONFIDENCE,
    min_root_keypoints: int = DEFAULT_MIN_ROOT_KEYPOINTS,
    log: logging.Logger | None = None,
) -> dict[str, np.ndarray]:
    """Initial motion of one chunk from its 2D/3D keypoints (paper sections 3.1-3.2).

    1. The camera-frame, pelvis-relative 3D keypoints are rotated to the world frame
       (``R^T p``; ``R`` is world-to-camera).
    2. The body: confidence-aware per-sequence median bone lengths, symmetrised, scaled to
       ``reference_mean_bone_length`` (:func:`estimate_bone_lengths`); every frame's keypoints
       are rescaled to it.
    3. Rotations: analytical swing-twist IK with zero twist relative to the parent (section
       3.2, :func:`solve_local_rotations`); the root orientation is the Kabsch fit to the
       pelvis's children. The IK uses all 24 keypoints whatever their confidence (it needs
       every position); confidence enters the body and root fits here and the kinematic fit
       later.
    4. Root translation: the camera-frame pelvis ``t_c`` from the 2D keypoints and the
       rotated-to-camera joints of the fitted body (:func:`solve_root_translation`); world
       root ``R^T (t_c - t)``.

    Args:
        keypoints2d: (T, 24, 2) pixels. keypoints3d: (T, 24, 3) camera frame, pelvis-relative,
        up to a per-frame scale. confidence: (T, 24). K, R: (3, 3); t: (3,).

    Returns:
        dict of float64 arrays: ``root_pos`` (T, 3) m world, ``root_quat`` (T, 4),
        ``local_quat`` (T, 23, 4), ``global_quat`` (T, 24, 4), ``bone_lengths`` (23,) m,
        ``joints`` (T, 24, 3) m world (forward kinematics of the above), ``scale`` (T,) the
        per-frame factor applied to ``keypoints3d``, ``keypoints3d_world`` (T, 24, 3) m the
        rescaled world-frame pelvis-relative detections, ``root_cam`` (T, 3) m camera-frame
        pelvis, ``root_valid`` (T,) bool (False where the root was interpolated).
    """
    log = log or _LOG
    kp2d = np.asarray(keypoints2d, dtype=np.float64)
    kp3d = np.asarray(keypoints3d, dtype=np.float64)
    conf = np.asarray(confidence, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    _check_keypoints(kp2d, kp3d, conf)
    n = kp3d.shape[0]

    rel_world = (kp3d - kp3d[:, :1]) @ R  # rows: R^T p
    bone_lengths, scale = estimate_bone_lengths(
        rel_world, conf, reference_mean_bone_length, min_confidence, log=log
    )
    rel_world = rel_world * scale[:, None, None]

    root_quat, local_quat = solve_local_rotations(
        torch.as_tensor(rel_world), torch.as_tensor(bone_lengths)
    )
    root_quat_np = root_quat.numpy()
    local_np = local_quat.numpy()
    body_rel, _ = forward_kinematics_np(np.zeros((n, 3)), root_quat_np, local_np, bone_lengths)

    root_cam, valid = solve_root_translation(
        kp2d, body_rel @ R.T, conf, K, min_confidence, min_root_keypoints, log=log
    )
    root_pos = (root_cam - t) @ R  # rows: R^T (t_c - t)
    joints, global_quat = forward_kinematics_np(root_pos, root_quat_np, local_np, bone_lengths)
    return {
        "root_pos": root_pos,
        "root_quat": root_quat_np,
        "local_quat": local_np,
        "global_quat": global_quat,
        "bone_lengths": bone_lengths,
        "joints": joints,
        "scale": scale,
        "keypoints3d_world": rel_world,
        "root_cam": root_cam,
        "root_valid": valid,
    }


def _check_keypoints(kp2d: np.ndarray, kp3d: np.ndarray, conf: np.ndarray) -> None:
    """InputError unless the shapes are (T, 24, 2), (T, 24, 3), (T, 24) and the 3D finite."""
    n = kp3d.shape[0]
    expect = {
        "keypoints2d": (kp2d, (n, 24, 2)),
        "keypoints3d": (kp3d, (n, 24, 3)),
        "confidence": (conf, (n, 24)),
    }
    for name, (arr, shape) in expect.items():
        if arr.shape != shape:
            raise InputError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.isfinite(kp3d).all():
        raise InputError("keypoints3d: contains NaN or inf (the IK needs every 3D keypoint)")


def ik_from_trajectory(
    trajectory3d: np.ndarray,
    confidence: np.ndarray,
    K: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    min_confidence: float = DEFAULT_MIN_CONFIDENCE,
    log: logging.Logger | None = None,
) -> dict[str, np.ndarray]:
    """Initial motion from world-frame 3D detections in metres (backend ``trajectory``).

    As :func:`ik_from_keypoints` but nothing is up to scale or depth: the body keeps the
    detections' own size (their confidence-aware median bone lengths, symmetrised; per-frame
    scale 1) and the root is the detected pelvis. Same outputs (``root_cam`` the pelvis in the
    virtual camera's frame, ``root_valid`` all True).
    """
    log = log or _LOG
    traj = np.asarray(trajectory3d, dtype=np.float64)
    conf = np.asarray(confidence, dtype=np.float64)
    n = traj.shape[0]
    if traj.shape != (n, 24, 3) or conf.shape != (n, 24):
        raise InputError(
            f"trajectory3d/confidence: expected shapes ({n}, 24, 3) and ({n}, 24), got "
            f"{traj.shape} and {conf.shape}"
        )
    if not np.isfinite(traj).all():
        raise InputError("trajectory3d: contains NaN or inf (the IK needs every 3D keypoint)")
    rel_world = traj - traj[:, :1]
    size = float(np.median(skeleton.bone_lengths_from_joints(rel_world).mean(axis=1)))
    bone_lengths, _ = estimate_bone_lengths(rel_world, conf, size, min_confidence, log=log)
    root_quat, local_quat = solve_local_rotations(
        torch.as_tensor(rel_world), torch.as_tensor(bone_lengths)
    )
    root_pos = traj[:, 0].copy()
    root_quat_np, local_np = root_quat.numpy(), local_quat.numpy()
    joints, global_quat = forward_kinematics_np(root_pos, root_quat_np, local_np, bone_lengths)
    R = np.asarray(R, dtype=np.float64)
    return {
        "root_pos": root_pos,
        "root_quat": root_quat_np,
        "local_quat": local_np,
        "global_quat": global_quat,
        "bone_lengths": bone_lengths,
        "joints": joints,
        "scale": np.ones(n),
        "keypoints3d_world": rel_world,
        "root_cam": root_pos @ R.T + np.asarray(t, dtype=np.float64).reshape(3),
        "root_valid": np.ones(n, dtype=bool),
    }


def ik_keypoints3d(art: Artifact) -> np.ndarray:
    """The 3D keypoints the IK starts from: ``keypoints3d``, and where it is missing (NaN:
    precomputed detections without that joint, frame or any 3D) the artifact's complete
    ``keypoints3d_init`` (:mod:`physmotion.keypoints.precomputed`), which no fit term uses."""
    kp3d = art.read("keypoints3d")
    if "keypoints3d_init" in art:
        kp3d = np.where(np.isfinite(kp3d), kp3d, art.read("keypoints3d_init"))
    return kp3d


def make_ik_artifact(
    keypoints_path: str | os.PathLike,
    out_path: str | os.PathLike,
    ik_config: Mapping[str, Any] | None = None,
    fps: float | None = None,
    metadata: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
) -> dict[str, np.ndarray]:
    """The ``ik`` stage: ``keypoints.h5`` -> ``ik.h5`` (see :func:`ik_from_keypoints`).

    Config keys (section ``ik``): ``mean_bone_length_m`` (null: the template body's mean bone
    length), ``min_confidence`` (default :data:`DEFAULT_MIN_CONFIDENCE`). ``fps``: the
    workflow's rate; the input artifact's own ``fps`` is authoritative (a mismatch is logged).
    ``metadata`` adds to or overrides the sequence attributes copied from the input.
    """
    log = log or _LOG
    cfg = dict(ik_config or {})
    art = Artifact(keypoints_path)
    in_fps = artifact_fps(art, fps, log)
    min_conf = float(cfg.get("min_confidence", DEFAULT_MIN_CONFIDENCE))
    if not 0.0 <= min_conf <= 1.0:
        raise InputError(f"config ik.min_confidence must be in [0, 1], got {min_conf}")
    camera = {name: art.read(name) for name in CAMERA_KEYS}
    if "trajectory3d" in art:  # backend trajectory: world-frame metres, no camera
        result = ik_from_trajectory(
            art.read("trajectory3d"),
            art.read("confidence"),
            camera["camera/K"],
            camera["camera/R"],
            camera["camera/t"],
            min_confidence=min_conf,
            log=log,
        )
    else:
        result = ik_from_keypoints(
            art.read("keypoints2d"),
            ik_keypoints3d(art),
            art.read("confidence"),
            camera["camera/K"],
            camera["camera/R"],
            camera["camera/t"],
            reference_mean_bone_length(cfg),
            min_confidence=min_conf,
            log=log,
        )
    log.info(
        "ik: %d frames, mean bone length %.4f m, scale median %.3f, %d root frames interpolated",
        result["joints"].shape[0],
        result["bone_lengths"].mean(),
        np.median(result["scale"]),
        int((~result["root_valid"]).sum()),
    )
    datasets = {
        **motion_datasets(result),
        "scale": (result["scale"], "1"),
        "keypoints3d_world": (result["keypoints3d_world"], "m"),
        "root_cam": (result["root_cam"], "m"),
        "root_valid": (result["root_valid"], "bool"),
    }
    datasets.update(camera_datasets(art))
    write_artifact(
        out_path,
        stage="ik",
        fps=in_fps,
        datasets=datasets,
        config={**cfg, "min_confidence": min_conf},
        inputs=[str(keypoints_path)],
        attrs=sequence_attrs(art, metadata),
    )
    return result
