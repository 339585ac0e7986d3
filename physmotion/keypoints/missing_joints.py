"""Joints a layout lacks (the feet and hands of COCO-17), placed for a complete skeleton: the
3D that the IK starts from (precomputed detections, TRC trajectories), never a fit term."""

from __future__ import annotations

import numpy as np

from physmotion.body import skeleton
from physmotion.errors import InputError


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, 3, 3) the smallest rotations taking unit vectors ``a`` onto ``b`` (T, 3)."""
    v = np.cross(a, b)
    c = np.einsum("ti,ti->t", a, b)
    vx = np.zeros((len(a), 3, 3))
    vx[:, 0, 1], vx[:, 0, 2], vx[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    vx[:, 1, 0], vx[:, 2, 0], vx[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    out = np.eye(3) + vx + vx @ vx / np.maximum(1.0 + c, 1e-9)[:, None, None]
    flip = c < -1.0 + 1e-9  # opposite: half a turn about any axis normal to a
    if flip.any():
        axis = _unit(
            np.cross(a[flip], np.where(np.abs(a[flip, :1]) < 0.9, [[1, 0, 0]], [[0, 1, 0]]))
        )
        out[flip] = 2.0 * axis[:, :, None] * axis[:, None, :] - np.eye(3)
    return out


def detection_scale(points: np.ndarray) -> float:
    """A body's size relative to the template: the median over frames and bones of its bone
    length / the template's (1 where no bone is finite)."""
    ratio = skeleton.bone_lengths_from_joints(points) / skeleton.TEMPLATE_BONE_LENGTHS
    ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
    return float(np.median(ratio)) if ratio.size else 1.0


def place_missing_joints(points: np.ndarray, scale: float, where: str = "") -> np.ndarray:
    """(T, 24, 3) ``points`` with the joints that are never finite (those a layout lacks: the
    feet and hands of COCO-17) placed from their parent with zero rotation relative to the
    parent bone: the template bone times ``scale``, turned as the parent bone is turned from
    its rest direction in the torso's frame (hips and spine; any axes: camera or world). The
    hand continues the forearm; the foot keeps its rest angle to the shank. The pelvis, hips
    and spine3 must be finite in every frame (InputError naming ``where`` otherwise).
    """
    out = np.array(points, dtype=np.float64, copy=True)
    idx = skeleton.JOINT_NAMES.index
    torso = [0, idx("left_hip"), idx("right_hip"), idx("spine3")]
    if not np.isfinite(out[:, torso]).all():
        raise InputError(
            f"{where}: the detections never give the hips and shoulders (our pelvis and spine): "
            "there is no body to fit"
        )
    left = _unit(out[:, torso[1]] - out[:, torso[2]])
    up = out[:, torso[3]] - out[:, 0]
    up = _unit(up - np.einsum("ti,ti->t", up, left)[:, None] * left)
    # the torso frame: columns are our rest axes (x = left, y = back, z = up) in the points' axes
    frame = np.stack([left, np.cross(up, left), up], axis=-1)
    lengths = scale * skeleton.TEMPLATE_BONE_LENGTHS
    for j in range(1, skeleton.NUM_JOINTS):  # parents first: a placed joint can be a parent
        if np.isfinite(out[:, j]).all():
            continue
        p = skeleton.PARENTS[j]
        rest = frame @ skeleton.REST_DIRECTIONS[j - 1]
        if p > 0:  # turn as the parent bone is turned from its rest direction
            g = skeleton.PARENTS[p]
            turn = _rotation_between(
                _unit(frame @ skeleton.REST_DIRECTIONS[p - 1]), _unit(out[:, p] - out[:, g])
            )
            rest = np.einsum("tij,tj->ti", turn, rest)
        out[:, j] = out[:, p] + lengths[j - 1] * rest
    return out
