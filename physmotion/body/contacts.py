"""Foot boxes and their contact points (4 bottom corners per foot, 8 in all).

Each foot box is rigidly attached to its ankle joint (left_ankle 7, right_ankle 8) and scaled
uniformly with the foot bone (ankle -> ball of the foot, length L). In the ankle's rest frame
(world axes: x left, -y forward, z up) the box spans

    x in [-0.35 L, 0.35 L]        (about 10 cm wide for L = 0.14 m)
    y in [-1.35 L, 0.50 L]        (toe tip 19 cm ahead of the ankle, heel 7 cm behind)
    z in [-0.58 L, 0.10 L]        (sole 8 cm below the ankle, 2.5 cm below the ball)

The body model's mass table (docs/body-model.md) uses the same box for the foot bodies.
"""

from __future__ import annotations

import numpy as np
import torch

from physmotion.body.rotations import Tensor, quat_rotate

NUM_CONTACTS = 8
"""Contact points: the 4 bottom corners of each foot box."""
FRICTION_MU = 1.0
"""The friction coefficient of the contact model (paper Table 6: ``mu = 1.0``)."""

ANKLES = (7, 8)
FOOT_BONES = (9, 10)  # bone index (child joint - 1) of left_foot and right_foot
BOX_X = (-0.35, 0.35)
BOX_Y = (-1.35, 0.50)
BOX_Z = (-0.58, 0.10)

# Bottom corners in units of the foot length: toe-outer, toe-inner, heel-outer, heel-inner
# order does not matter to the losses; fixed here so plots can name them.
_BOTTOM_CORNERS = np.array(
    [
        [BOX_X[1], BOX_Y[0], BOX_Z[0]],
        [BOX_X[0], BOX_Y[0], BOX_Z[0]],
        [BOX_X[1], BOX_Y[1], BOX_Z[0]],
        [BOX_X[0], BOX_Y[1], BOX_Z[0]],
    ]
)
CONTACT_NAMES = tuple(
    f"{side}_{corner}"
    for side in ("left", "right")
    for corner in ("toe_a", "toe_b", "heel_a", "heel_b")
)


def contact_offsets(bone_lengths: Tensor) -> Tensor:
    """(..., 8, 3) contact points in their ankle's frame, from (..., 23) bone lengths."""
    corners = torch.as_tensor(_BOTTOM_CORNERS, dtype=bone_lengths.dtype)
    left = bone_lengths[..., FOOT_BONES[0], None, None] * corners
    right = bone_lengths[..., FOOT_BONES[1], None, None] * corners
    return torch.cat([left, right], dim=-2)


def contact_points(joints: Tensor, global_quat: Tensor, bone_lengths: Tensor) -> Tensor:
    """(T, 8, 3) world positions of the 8 contact points (4 per foot, left first)."""
    off = contact_offsets(bone_lengths).expand(joints.shape[0], 8, 3)
    anchor = torch.cat([joints[:, [ANKLES[0]] * 4], joints[:, [ANKLES[1]] * 4]], dim=1)
    rot = torch.cat([global_quat[:, [ANKLES[0]] * 4], global_quat[:, [ANKLES[1]] * 4]], dim=1)
    return anchor + quat_rotate(rot, off)
