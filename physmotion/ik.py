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
"""

from __future__ import annotations

import torch

from physmotion import skeleton
from physmotion.kinematics import local_from_global
from physmotion.rotations import (
    Tensor,
    kabsch,
    matrix_to_quat,
    quat_between,
    quat_conj,
    quat_make_continuous,
    quat_mul,
    quat_rotate,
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
