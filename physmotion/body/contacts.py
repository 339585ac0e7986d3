"""The contact model: foot boxes, their 8 contact points, and the friction cone.

Everything the fit, the metrics and the plots share about contact lives here, once:

* the points: 4 bottom corners per foot box, 8 in all (``NUM_CONTACTS``), left foot first
  (``CONTACT_NAMES``); their offsets in their ankle's frame (``contact_offsets``) and world
  positions (``contact_points``, ``contact_points_world``);
* which point belongs to which foot (``FOOT_OF_POINT``, ``CONTACT_ANKLE``, ``per_foot``);
* the friction coefficient ``FRICTION_MU`` (SPEC.md: mu = 1.0) and the friction pyramid's
  edges (``pyramid_edges``), whose non-negative combinations parametrise unilateral forces
  inside the cone.

Each foot box is rigidly attached to its ankle joint (left_ankle 7, right_ankle 8) and scaled
uniformly with the foot bone (ankle -> ball of the foot, length L). In the ankle's rest frame
(world axes: x left, -y forward, z up) the box spans

    x in [-0.35 L, 0.35 L]        (about 10 cm wide for L = 0.14 m)
    y in [-1.35 L, 0.50 L]        (toe tip 19 cm ahead of the ankle, heel 7 cm behind)
    z in [-0.58 L, 0.10 L]        (sole 8 cm below the ankle, 2.5 cm below the ball)

The body model's mass table (docs/body-model.md) uses the same box for the foot bodies.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch

from physmotion.body.rotations import Tensor, quat_rotate

ANKLES = (7, 8)
FOOT_BONES = (9, 10)  # bone index (child joint - 1) of left_foot and right_foot
BOX_X = (-0.35, 0.35)
BOX_Y = (-1.35, 0.50)
BOX_Z = (-0.58, 0.10)

NUM_FEET = 2
POINTS_PER_FOOT = 4
NUM_CONTACTS = NUM_FEET * POINTS_PER_FOOT
"""Contact points: 4 bottom corners per foot box, left foot first."""
FRICTION_MU = 1.0
"""Friction coefficient of the contact model (SPEC.md, Table 6: mu = 1.0)."""
PYRAMID_EDGES = 4
"""Default number of edges of the linearised friction cone (``pyramid_edges``)."""

FOOT_OF_POINT = np.repeat(np.arange(NUM_FEET), POINTS_PER_FOOT)
"""Foot (0 left, 1 right) of each of the 8 contact points."""
CONTACT_ANKLE: tuple[int, ...] = tuple(ANKLES[f] for f in FOOT_OF_POINT)
"""The ankle joint each contact point hangs from (left 4 on joint 7, right 4 on joint 8)."""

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
assert len(CONTACT_NAMES) == NUM_CONTACTS == len(_BOTTOM_CORNERS) * NUM_FEET


class _HasBoneLengths(Protocol):
    """Anything with the (23,) bone lengths of a body (physmotion.body.mass.BodyParams)."""

    bone_lengths: Tensor


def contact_offsets(bone_lengths: Tensor) -> Tensor:
    """(..., 8, 3) contact points in their ankle's frame, from (..., 23) bone lengths."""
    corners = torch.as_tensor(_BOTTOM_CORNERS, dtype=bone_lengths.dtype)
    left = bone_lengths[..., FOOT_BONES[0], None, None] * corners
    right = bone_lengths[..., FOOT_BONES[1], None, None] * corners
    return torch.cat([left, right], dim=-2)


def contact_points(joints: Tensor, global_quat: Tensor, bone_lengths: Tensor) -> Tensor:
    """(T, 8, 3) world positions of the 8 contact points (4 per foot, left first)."""
    off = contact_offsets(bone_lengths).expand(joints.shape[0], NUM_CONTACTS, 3)
    anchor = joints[:, list(CONTACT_ANKLE)]
    rot = global_quat[:, list(CONTACT_ANKLE)]
    return anchor + quat_rotate(rot, off)


def contact_points_world(joints: Tensor, global_quat: Tensor, body: _HasBoneLengths) -> Tensor:
    """(T, 8, 3) world positions of the contact points of a body model (``contact_points``
    with ``body.bone_lengths``; ``body`` a physmotion.body.mass.BodyParams)."""
    return contact_points(joints, global_quat, body.bone_lengths)


def per_foot(x: np.ndarray) -> np.ndarray:
    """(T, 8, ...) per-point values grouped by foot: (T, 2, 4, ...), left foot first."""
    x = np.asarray(x)
    return x.reshape(x.shape[0], NUM_FEET, POINTS_PER_FOOT, *x.shape[2:])


def pyramid_edges(mu: float = FRICTION_MU, n: int = PYRAMID_EDGES) -> np.ndarray:
    """(n, 3) edges (mu cos a, mu sin a, 1), a = 2 pi k / n, of the linearised friction cone.

    Non-negative combinations of the edges span a pyramid inscribed in the cone
    ||f_t|| <= mu f_z (for n = 4 the square |f_x| + |f_y| <= mu f_z), so every force they give
    is unilateral and satisfies the exact friction cone.
    """
    if n < 3:
        raise ValueError(f"a friction pyramid needs at least 3 edges, got {n}")
    a = 2.0 * np.pi * np.arange(n) / n
    return np.stack([mu * np.cos(a), mu * np.sin(a), np.ones(n)], axis=1)
