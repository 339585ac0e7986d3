"""The canonical 24-joint skeleton (SMPL topology, our own rest geometry).

World frame: z up, metres. The rest pose is a T-pose standing upright, facing -y, with the
person's left side towards +x (the z-up image of the usual y-up BVH/SMPL rest pose, as AMASS
uses). Every joint's rest frame is aligned with the world axes, so a joint's global rotation
is the identity in the rest pose.

Bones are indexed by their child joint: bone ``j - 1`` runs from ``PARENTS[j]`` to joint ``j``
(``bone_lengths`` has shape (23,)). Rest offsets are ``REST_DIRECTIONS[j - 1] * length``.
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)
NUM_JOINTS = len(JOINT_NAMES)
NUM_BONES = NUM_JOINTS - 1
SKELETON_NAME = "physmotion24"

PARENTS: tuple[int, ...] = (
    -1,
    0,
    0,
    0,
    1,
    2,
    3,
    4,
    5,
    6,
    7,
    8,
    9,
    9,
    9,
    12,
    13,
    14,
    16,
    17,
    18,
    19,
    20,
    21,
)

# 15-joint evaluation skeleton (SPEC.md): pelvis, hips, knees, ankles, neck, head, shoulders,
# elbows, wrists; foot metrics use ankles and balls of the feet.
EVAL_JOINTS: tuple[int, ...] = (0, 1, 2, 4, 5, 7, 8, 12, 15, 16, 17, 18, 19, 20, 21)
FOOT_JOINTS: tuple[int, ...] = (7, 8, 10, 11)

# Left/right mirror: index i of a mirrored skeleton holds joint MIRROR[i] of the original.
MIRROR: tuple[int, ...] = tuple(
    JOINT_NAMES.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_"))
    for n in JOINT_NAMES
)

# Our canonical rest directions per bone (child joint 1..23), unit vectors in the world rest
# frame (x = person's left, -y = forward, z = up). Chosen from adult anthropometry; the lengths
# come from each subject (retargeting) or from the shape space.
_REST_DIRECTIONS_RAW = {
    "left_hip": (0.55, 0.05, -0.83),
    "right_hip": (-0.55, 0.05, -0.83),
    "spine1": (0.0, 0.05, 1.0),
    "left_knee": (0.0, 0.0, -1.0),
    "right_knee": (0.0, 0.0, -1.0),
    "spine2": (0.0, 0.0, 1.0),
    "left_ankle": (0.0, 0.04, -1.0),
    "right_ankle": (0.0, 0.04, -1.0),
    "spine3": (0.0, -0.03, 1.0),
    "left_foot": (0.0, -0.92, -0.40),
    "right_foot": (0.0, -0.92, -0.40),
    "neck": (0.0, 0.1, 1.0),
    "left_collar": (0.55, 0.1, 0.83),
    "right_collar": (-0.55, 0.1, 0.83),
    "head": (0.0, -0.2, 1.0),
    "left_shoulder": (0.95, 0.05, 0.3),
    "right_shoulder": (-0.95, 0.05, 0.3),
    "left_elbow": (1.0, 0.0, 0.0),
    "right_elbow": (-1.0, 0.0, 0.0),
    "left_wrist": (1.0, 0.0, 0.0),
    "right_wrist": (-1.0, 0.0, 0.0),
    "left_hand": (1.0, 0.0, 0.0),
    "right_hand": (-1.0, 0.0, 0.0),
}
REST_DIRECTIONS = np.array([_REST_DIRECTIONS_RAW[n] for n in JOINT_NAMES[1:]], dtype=np.float64)
REST_DIRECTIONS /= np.linalg.norm(REST_DIRECTIONS, axis=1, keepdims=True)

# A template adult (about 1.75 m) used wherever no subject body is known yet: the scale
# reference of the IK stage, tests. Metres, per bone (child joint 1..23).
_TEMPLATE_LENGTHS = {
    "left_hip": 0.11,
    "right_hip": 0.11,
    "spine1": 0.12,
    "left_knee": 0.40,
    "right_knee": 0.40,
    "spine2": 0.13,
    "left_ankle": 0.41,
    "right_ankle": 0.41,
    "spine3": 0.11,
    "left_foot": 0.14,
    "right_foot": 0.14,
    "neck": 0.17,
    "left_collar": 0.10,
    "right_collar": 0.10,
    "head": 0.10,
    "left_shoulder": 0.12,
    "right_shoulder": 0.12,
    "left_elbow": 0.27,
    "right_elbow": 0.27,
    "left_wrist": 0.25,
    "right_wrist": 0.25,
    "left_hand": 0.08,
    "right_hand": 0.08,
}
TEMPLATE_BONE_LENGTHS = np.array([_TEMPLATE_LENGTHS[n] for n in JOINT_NAMES[1:]], dtype=np.float64)


def children(joint: int) -> list[int]:
    """Direct children of ``joint``."""
    return [j for j, p in enumerate(PARENTS) if p == joint]


def depths() -> np.ndarray:
    """Depth of every joint in the tree (pelvis = 0)."""
    d = np.zeros(NUM_JOINTS, dtype=np.int64)
    for j in range(1, NUM_JOINTS):
        d[j] = d[PARENTS[j]] + 1
    return d


def levels() -> list[np.ndarray]:
    """Joints grouped by depth, root level first: the order for level-by-level tree walks."""
    d = depths()
    return [np.flatnonzero(d == k) for k in range(int(d.max()) + 1)]


def rest_offsets(bone_lengths: np.ndarray) -> np.ndarray:
    """(..., 24, 3) rest offsets of every joint from its parent (pelvis row zero)."""
    bone_lengths = np.asarray(bone_lengths, dtype=np.float64)
    off = bone_lengths[..., :, None] * REST_DIRECTIONS
    zero = np.zeros((*off.shape[:-2], 1, 3))
    return np.concatenate([zero, off], axis=-2)


def bone_lengths_from_joints(joints: np.ndarray) -> np.ndarray:
    """(..., 23) distances between every joint 1..23 and its parent."""
    joints = np.asarray(joints)
    parents = np.array(PARENTS[1:])
    return np.linalg.norm(joints[..., 1:, :] - joints[..., parents, :], axis=-1)


def symmetric_bone_lengths(bone_lengths: np.ndarray) -> np.ndarray:
    """Average each left bone with its right counterpart (central bones unchanged)."""
    bl = np.asarray(bone_lengths, dtype=np.float64)
    mirror_bones = np.array(MIRROR[1:]) - 1
    return 0.5 * (bl + bl[..., mirror_bones])
