"""Forward kinematics of the canonical skeleton, batched over frames, walked level by level."""

from __future__ import annotations

import numpy as np
import torch

from physmotion.body import skeleton
from physmotion.body.rotations import Tensor, as_tensor, quat_mul, quat_rotate

_LEVELS = [torch.as_tensor(lv) for lv in skeleton.levels()]
_PARENTS = torch.as_tensor(skeleton.PARENTS)


def rest_offsets(bone_lengths: Tensor) -> Tensor:
    """(..., 24, 3) rest offsets from (..., 23) bone lengths (differentiable)."""
    dirs = torch.as_tensor(skeleton.REST_DIRECTIONS, dtype=bone_lengths.dtype)
    off = bone_lengths[..., :, None] * dirs
    return torch.cat([torch.zeros_like(off[..., :1, :]), off], dim=-2)


def forward_kinematics(
    root_pos: Tensor, root_quat: Tensor, local_quat: Tensor, offsets: Tensor
) -> tuple[Tensor, Tensor]:
    """Global joint positions and rotations.

    Args:
        root_pos: (T, 3) pelvis position.
        root_quat: (T, 4) pelvis global rotation.
        local_quat: (T, 23, 4) rotation of joints 1..23 relative to their parent.
        offsets: (24, 3) or (T, 24, 3) rest offsets from the parent (row 0 ignored).

    Returns:
        joints (T, 24, 3) and global rotations (T, 24, 4).
    """
    t = root_pos.shape[0]
    offsets = offsets.expand(t, skeleton.NUM_JOINTS, 3)
    quats = torch.cat([root_quat[:, None], local_quat], dim=1)
    glob_q = [None] * skeleton.NUM_JOINTS
    glob_p = [None] * skeleton.NUM_JOINTS
    # One level of the tree at a time: all joints of one depth in a single batched call.
    level0 = _LEVELS[0]
    gq = quats[:, level0]
    gp = root_pos[:, None]
    for j_i, j in enumerate(level0.tolist()):
        glob_q[j], glob_p[j] = gq[:, j_i], gp[:, j_i]
    for level in _LEVELS[1:]:
        par = _PARENTS[level]
        pq = torch.stack([glob_q[p] for p in par.tolist()], dim=1)
        pp = torch.stack([glob_p[p] for p in par.tolist()], dim=1)
        gq = quat_mul(pq, quats[:, level])
        gp = pp + quat_rotate(pq, offsets[:, level])
        for j_i, j in enumerate(level.tolist()):
            glob_q[j], glob_p[j] = gq[:, j_i], gp[:, j_i]
    return torch.stack(glob_p, dim=1), torch.stack(glob_q, dim=1)


def forward_kinematics_np(
    root_pos: np.ndarray, root_quat: np.ndarray, local_quat: np.ndarray, bone_lengths: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """NumPy convenience wrapper: joints (T, 24, 3) and global quaternions (T, 24, 4)."""
    off = rest_offsets(as_tensor(bone_lengths))
    joints, glob = forward_kinematics(
        as_tensor(root_pos), as_tensor(root_quat), as_tensor(local_quat), off
    )
    return joints.numpy(), glob.numpy()


def local_from_global(global_quat: Tensor) -> Tensor:
    """(T, 23, 4) local rotations of joints 1..23 from (T, 24, 4) global rotations."""
    from physmotion.body.rotations import quat_conj

    par = _PARENTS[1:]
    return quat_mul(quat_conj(global_quat[:, par]), global_quat[:, 1:])
