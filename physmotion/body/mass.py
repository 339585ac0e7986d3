"""The rigid-body human model: one body per canonical joint (paper supplementary B).

Body ``j`` is rigidly attached to joint ``j``: its frame has its origin at the joint and the
joint's global orientation (identity in the rest pose, so body axes are world axes at rest:
x = the person's left, -y = forward, z = up). Its primitive (box, cylinder or sphere) spans the
bone from joint ``j`` to its child, or, for leaves (head, hands, balls of the feet), extends
past the joint; the table is in docs/body-model.md.

``BodyParams`` is the per-evaluation state the dynamics needs; everything in it is a
differentiable function of the bone lengths (``body_params``), hence of the shape
coefficients ``beta`` (``body_params_from_beta``).
The project's one centre-of-mass model is this one: ``center_of_mass`` of a posed body, and
``joints_center_of_mass``, its form for joint positions alone (detections).

The mass model follows supplementary B: "Mass and inertial properties are calculated assuming
constant density of 1000 kg/m^3"; box and sphere primitives of the feet, torso and head are
"scaled uniformly in all 3d dimensions", limb cylinders "only in the length-wise direction"
with "a constant thickness". Every primitive dimension here is a linear function of the bone
lengths (a constant for the limb radii), so the whole model is homogeneous: scaling all bones
by ``k`` scales every box and sphere body's mass by ``k^3`` and every limb's by ``k``.

Where the paper scales a torso or head primitive "in proportion to the distance to the next
child joint", this model takes the primitive's extent *along* its bone from that bone, and
its cross-section (and the head sphere's radius) from the leg length (the mean thigh + shank
length, a stable measure of body size): retargeted skeletons from different sources split the
trunk very differently (the spine1 -> spine2 bone is 4 cm in the CMU subject skeletons and
12 cm on the Daz avatar), and a per-bone uniform scale would make the spine1 body 26 times
heavier on the Daz avatar than on CMU subject 131, and the spine-chest-neck stack of the
fitted mean body a quarter of the template's (docs/body-model.md). The trunk still scales
uniformly (``k^3``) with the body. Feet (the contact box of ``physmotion.body.contacts``), toes and
hands scale uniformly with their own bone.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from physmotion.body import contacts, skeleton
from physmotion.body.kinematics import forward_kinematics, rest_offsets
from physmotion.body.rotations import Tensor, quat_identity, quat_rotate

DENSITY = 1000.0
"""kg/m^3, supplementary B."""

BOX, CYLINDER, SPHERE = "box", "cylinder", "sphere"

# --- dimensions (docs/body-model.md) --------------------------------------------------------
# Limb cylinders: constant radius (m), length = the bone.
THIGH_RADIUS = 0.090
SHANK_RADIUS = 0.048
UPPER_ARM_RADIUS = 0.047
FOREARM_RADIUS = 0.042
# Trunk, neck and head: cross-section (width along x, depth along y) in units of the leg length.
PELVIS_SECTION = (0.39, 0.245)
SPINE_SECTION = (0.34, 0.22)
CHEST_SECTION = (0.39, 0.255)
COLLAR_SECTION = (0.12, 0.12)
NECK_SECTION = (0.13, 0.13)
HEAD_RADIUS = 0.124  # sphere radius in leg lengths (0.10 m for a 0.81 m leg)
HEAD_RAISE = 0.5  # sphere centre this many radii above the head joint
# Hands in units of the hand bone (wrist -> hand joint): palm box spanning the bone (width across
# the palm, thickness), finger box past the hand joint (width, thickness, length along the bone).
PALM_BOX = (1.10, 0.45)
FINGER_BOX = (1.00, 0.35, 1.10)
# Toes in units of the foot bone: a box from the ball of the foot to the tip of the foot box,
# this wide and this thick (lying inside the front of the foot box, on its sole).
TOE_HALF_WIDTH = 0.30
TOE_THICKNESS = 0.20

_NB = skeleton.NUM_BONES
_NJ = skeleton.NUM_JOINTS
_J = {n: i for i, n in enumerate(skeleton.JOINT_NAMES)}


def _e(joint: int) -> np.ndarray:
    """(23,) linear form picking the bone ending at ``joint``."""
    v = np.zeros(_NB)
    v[joint - 1] = 1.0
    return v


def _dir(joint: int) -> np.ndarray:
    return skeleton.REST_DIRECTIONS[joint - 1]


_LEG = 0.5 * sum(_e(_J[n]) for n in ("left_knee", "right_knee", "left_ankle", "right_ankle"))
"""Linear form of the leg length (mean over sides of thigh + shank), the trunk's size scale."""


def leg_length(bone_lengths: Tensor) -> Tensor:
    """(...,) mean thigh + shank length: the size scale of the trunk, neck and head."""
    return bone_lengths @ torch.as_tensor(_LEG, dtype=bone_lengths.dtype)


def _frame(axis: np.ndarray, hint: np.ndarray) -> np.ndarray:
    """Rotation (columns = primitive axes in the body frame): local z along ``axis``, local x
    along ``hint`` made orthogonal to it (a world-axis ``hint`` along the axis is replaced by
    the next world axis)."""
    z = axis / np.linalg.norm(axis)
    if np.linalg.norm(np.cross(hint, z)) < 0.5:  # hint (nearly) along the axis: next world axis
        hint = np.roll(hint, 1)
    x = hint - (hint @ z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


@dataclass(frozen=True)
class _Spec:
    """One primitive: dimensions and centre as linear forms of the bone lengths."""

    body: int
    name: str
    kind: str
    size_a: np.ndarray  # (3, 23): full extents along the primitive's local x, y, z
    size_c: np.ndarray  # (3,) constant part (limb diameters)
    center_a: np.ndarray  # (3, 23): centre in the body frame
    rotation: np.ndarray  # (3, 3) primitive axes in the body frame


_X, _Y, _Z = np.eye(3)


def _along_bone(
    body: int,
    child: int,
    name: str,
    kind: str,
    section: tuple[np.ndarray, np.ndarray],
    size_c: np.ndarray,
    hint: np.ndarray,
) -> _Spec:
    """A primitive spanning the bone from ``body`` to ``child`` (local z along the bone, local x
    along ``hint``); ``section``: its local x and y extents as linear forms."""
    e = _e(child)
    return _Spec(
        body=body,
        name=name,
        kind=kind,
        size_a=np.stack([section[0], section[1], e]),
        size_c=size_c,
        center_a=0.5 * np.outer(_dir(child), e),
        rotation=_frame(_dir(child), hint),
    )


def _trunk_box(body: int, child: int, name: str, section: tuple[float, float]) -> _Spec:
    sec = (section[0] * _LEG, section[1] * _LEG)
    return _along_bone(body, child, name, BOX, sec, np.zeros(3), _X)


def _limb(body: int, child: int, name: str, radius: float) -> _Spec:
    zero = np.zeros(_NB)
    return _along_bone(
        body, child, name, CYLINDER, (zero, zero), np.array([2 * radius, 2 * radius, 0.0]), _X
    )


def _palm(body: int, child: int, name: str) -> _Spec:
    """The palm spans the hand bone: width across it along body y (palm down in the T-pose)."""
    e = _e(child)
    return _along_bone(body, child, name, BOX, (PALM_BOX[0] * e, PALM_BOX[1] * e), np.zeros(3), _Y)


def _axis_box(body: int, name: str, lo: np.ndarray, hi: np.ndarray) -> _Spec:
    """An axis-aligned box with corners ``lo``/``hi`` given as (3, 23) linear forms."""
    return _Spec(body, name, BOX, hi - lo, np.zeros(3), 0.5 * (lo + hi), np.eye(3))


def _build_specs() -> list[_Spec]:
    j = _J
    specs: list[_Spec] = []
    # Pelvis (0, children hips and spine1): a box from the hips' mid-point up to spine1.
    hip_mid = 0.5 * (np.outer(_dir(j["left_hip"]), _e(1)) + np.outer(_dir(j["right_hip"]), _e(2)))
    sp1 = np.outer(_dir(j["spine1"]), _e(j["spine1"]))
    lo = np.stack([-0.5 * PELVIS_SECTION[0] * _LEG, -0.5 * PELVIS_SECTION[1] * _LEG, hip_mid[2]])
    hi = np.stack([0.5 * PELVIS_SECTION[0] * _LEG, 0.5 * PELVIS_SECTION[1] * _LEG, sp1[2]])
    y_mid = 0.5 * (hip_mid[1] + sp1[1])
    lo[1] += y_mid
    hi[1] += y_mid
    specs.append(_axis_box(0, "pelvis box", lo, hi))
    specs.append(_trunk_box(j["spine1"], j["spine2"], "abdomen box", SPINE_SECTION))
    specs.append(_trunk_box(j["spine2"], j["spine3"], "lower chest box", SPINE_SECTION))
    # spine3 (9, children neck and collars): the thorax up to the neck joint.
    specs.append(_trunk_box(j["spine3"], j["neck"], "thorax box", CHEST_SECTION))
    specs.append(_trunk_box(j["neck"], j["head"], "neck box", NECK_SECTION))
    for side in ("left", "right"):
        specs.append(
            _trunk_box(j[f"{side}_collar"], j[f"{side}_shoulder"], "shoulder box", COLLAR_SECTION)
        )
    # Head (15, leaf): a sphere above the head joint.
    r = HEAD_RADIUS * _LEG
    specs.append(
        _Spec(
            body=j["head"],
            name="head sphere",
            kind=SPHERE,
            size_a=np.stack([2 * r, 2 * r, 2 * r]),
            size_c=np.zeros(3),
            center_a=np.stack([0 * r, 0 * r, HEAD_RAISE * r]),
            rotation=np.eye(3),
        )
    )
    for side in ("left", "right"):
        specs.append(_limb(j[f"{side}_hip"], j[f"{side}_knee"], "thigh cylinder", THIGH_RADIUS))
        specs.append(_limb(j[f"{side}_knee"], j[f"{side}_ankle"], "shank cylinder", SHANK_RADIUS))
        specs.append(
            _limb(j[f"{side}_shoulder"], j[f"{side}_elbow"], "upper arm cylinder", UPPER_ARM_RADIUS)
        )
        specs.append(
            _limb(j[f"{side}_elbow"], j[f"{side}_wrist"], "forearm cylinder", FOREARM_RADIUS)
        )
        specs.append(_palm(j[f"{side}_wrist"], j[f"{side}_hand"], "palm box"))
        # Fingers (hand joint, leaf): a box past the hand joint along the hand bone.
        hand = j[f"{side}_hand"]
        e = _e(hand)
        specs.append(
            _Spec(
                body=hand,
                name="finger box",
                kind=BOX,
                size_a=np.stack([FINGER_BOX[0] * e, FINGER_BOX[1] * e, FINGER_BOX[2] * e]),
                size_c=np.zeros(3),
                center_a=0.5 * FINGER_BOX[2] * np.outer(_dir(hand), e),
                rotation=_frame(_dir(hand), _Y),
            )
        )
        # Foot (ankle): exactly the contact box of physmotion.body.contacts, uniform in the foot
        # bone.
        foot = j[f"{side}_foot"]
        e = _e(foot)
        box_lo = np.outer([contacts.BOX_X[0], contacts.BOX_Y[0], contacts.BOX_Z[0]], e)
        box_hi = np.outer([contacts.BOX_X[1], contacts.BOX_Y[1], contacts.BOX_Z[1]], e)
        specs.append(_axis_box(j[f"{side}_ankle"], "foot box", box_lo, box_hi))
        # Toes (ball of the foot, leaf): from the ball to the foot box's tip, on its sole; in the
        # ball's frame (ankle frame minus the ball's rest offset).
        ball = np.outer(_dir(foot), e)
        toe_lo = (
            np.stack([-TOE_HALF_WIDTH * e, contacts.BOX_Y[0] * e, contacts.BOX_Z[0] * e]) - ball
        )
        toe_hi = (
            np.stack([TOE_HALF_WIDTH * e, ball[1], (contacts.BOX_Z[0] + TOE_THICKNESS) * e]) - ball
        )
        specs.append(_axis_box(foot, "toe box", toe_lo, toe_hi))
    specs.sort(key=lambda s: s.body)
    return specs


_SPECS = _build_specs()
PRIMITIVE_BODY: tuple[int, ...] = tuple(s.body for s in _SPECS)
PRIMITIVE_NAMES: tuple[str, ...] = tuple(s.name for s in _SPECS)
PRIMITIVE_KINDS: tuple[str, ...] = tuple(s.kind for s in _SPECS)
_SIZE_A = np.stack([s.size_a for s in _SPECS])  # (P, 3, 23)
_SIZE_C = np.stack([s.size_c for s in _SPECS])  # (P, 3)
_CENTER_A = np.stack([s.center_a for s in _SPECS])  # (P, 3, 23)
_ROTATION = np.stack([s.rotation for s in _SPECS])  # (P, 3, 3)
assert sorted(set(PRIMITIVE_BODY)) == list(range(_NJ)), "every body needs a primitive"

SEGMENTS: dict[str, tuple[int, ...]] = {
    "head_neck": (_J["neck"], _J["head"]),
    "trunk": (0, _J["spine1"], _J["spine2"], _J["spine3"], _J["left_collar"], _J["right_collar"]),
    "thigh": (_J["left_hip"], _J["right_hip"]),
    "shank": (_J["left_knee"], _J["right_knee"]),
    "foot": (_J["left_ankle"], _J["right_ankle"], _J["left_foot"], _J["right_foot"]),
    "upper_arm": (_J["left_shoulder"], _J["right_shoulder"]),
    "forearm": (_J["left_elbow"], _J["right_elbow"]),
    "hand": (_J["left_wrist"], _J["right_wrist"], _J["left_hand"], _J["right_hand"]),
}
"""Anthropometric segments (de Leva 1996) as groups of bodies; bilateral ones hold both sides
(``BodyParams.segment_fractions``; docs/body-model.md compares them with de Leva's)."""


@dataclass
class BodyParams:
    """Mass properties and geometry of the 24 bodies, in each body's own (joint) frame.

    Attributes:
        offsets: (24, 3) rest offset of each joint from its parent (row 0 zero), metres.
        bone_lengths: (23,) metres.
        mass: (24,) kg.
        com: (24, 3) centre of mass of each body in its frame, metres.
        inertia: (24, 3, 3) inertia tensor of each body about its centre of mass, in its
            frame, kg m^2.
        contact_offsets: (8, 3) the foot contact points in their ankle's frame (left 4, then
            right 4; physmotion.body.contacts).
    """

    offsets: Tensor
    bone_lengths: Tensor
    mass: Tensor
    com: Tensor
    inertia: Tensor
    contact_offsets: Tensor

    @property
    def total_mass(self) -> Tensor:
        return self.mass.sum(-1)

    def segment_masses(self) -> dict[str, Tensor]:
        """Mass (kg) of each anthropometric segment of ``SEGMENTS`` (bilateral: per side)."""
        out = {}
        for name, bodies in SEGMENTS.items():
            per_side = 2 if name not in ("head_neck", "trunk") else 1
            out[name] = self.mass[..., list(bodies)].sum(-1) / per_side
        return out

    def segment_fractions(self) -> dict[str, Tensor]:
        """``segment_masses`` as fractions of the total mass (docs/body-model.md)."""
        total = self.total_mass
        return {k: v / total for k, v in self.segment_masses().items()}


@dataclass
class Primitives:
    """The geometric primitives of the body model (one row per primitive, ``P`` in all).

    Attributes:
        body: (P,) the body (joint) each primitive belongs to.
        kind: (P,) ``"box"``, ``"cylinder"`` (axis along local z) or ``"sphere"``.
        size: (..., P, 3) full extents along the primitive's local x, y, z (metres; a
            cylinder's are diameter, diameter, length; a sphere's its diameter three times).
        center: (..., P, 3) the primitive's centre in its body's frame.
        rotation: (P, 3, 3) the primitive's axes (columns) in its body's frame.
    """

    body: tuple[int, ...]
    kind: tuple[str, ...]
    size: Tensor
    center: Tensor
    rotation: Tensor

    def mass_properties(self, density: float = DENSITY) -> tuple[Tensor, Tensor, Tensor]:
        """Mass (..., P), centre of mass (..., P, 3) and inertia about it in the body frame
        (..., P, 3, 3), from the closed forms of ``primitive_inertia``."""
        mass, local = primitive_inertia(self.kind, self.size, density)
        rot = self.rotation.to(self.size.dtype)
        inertia = rot @ local @ rot.transpose(-1, -2)
        return mass, self.center, inertia


def primitive_inertia(
    kind: Sequence[str], size: Tensor, density: float = DENSITY
) -> tuple[Tensor, Tensor]:
    """Mass (..., P) and inertia about the centre in the primitive's own axes (..., P, 3, 3).

    Closed forms: box m (b^2 + c^2) / 12, ...; solid cylinder of radius r, length h along z:
    m r^2 / 2 about its axis, m (3 r^2 + h^2) / 12 across; solid sphere 2/5 m r^2.
    """
    codes = torch.tensor([{BOX: 0, CYLINDER: 1, SPHERE: 2}[k] for k in kind])
    is_box = (codes == 0).to(size.device)
    is_cyl = (codes == 1).to(size.device)
    sx, sy, sz = size.unbind(-1)
    r = 0.5 * sx
    vol = torch.where(
        is_box,
        sx * sy * sz,
        torch.where(is_cyl, torch.pi * r * r * sz, 4.0 / 3.0 * torch.pi * r**3),
    )
    m = density * vol
    box = torch.stack([sy * sy + sz * sz, sx * sx + sz * sz, sx * sx + sy * sy], -1) / 12.0
    across = (3.0 * r * r + sz * sz) / 12.0
    cyl = torch.stack([across, across, 0.5 * r * r], -1)
    sph = (0.4 * r * r)[..., None].expand_as(box)
    per_mass = torch.where(is_box[:, None], box, torch.where(is_cyl[:, None], cyl, sph))
    return m, torch.diag_embed(m[..., None] * per_mass)


def combine_primitives(
    mass: Tensor, com: Tensor, inertia: Tensor, owner: Sequence[int], n_bodies: int
) -> tuple[Tensor, Tensor, Tensor]:
    """Merge primitives into bodies with the parallel-axis theorem.

    Args:
        mass: (..., P); com: (..., P, 3); inertia: (..., P, 3, 3) about each primitive's own
            centre of mass, all in the owning body's frame.
        owner: (P,) body index of each primitive; every body in ``range(n_bodies)`` needs one.

    Returns:
        mass (..., n), centre of mass (..., n, 3), inertia about it (..., n, 3, 3).
    """
    own = torch.as_tensor(list(owner))
    sel = torch.nn.functional.one_hot(own, n_bodies).T.to(mass.dtype)  # (n, P)
    body_mass = mass @ sel.T
    body_com = torch.einsum("jp,...pk->...jk", sel, mass[..., None] * com) / body_mass[..., None]
    r = com - body_com[..., own, :]
    eye = torch.eye(3, dtype=mass.dtype)
    shift = mass[..., None, None] * (
        (r * r).sum(-1)[..., None, None] * eye - r[..., :, None] * r[..., None, :]
    )
    body_inertia = torch.einsum("jp,...pkl->...jkl", sel, inertia + shift)
    return body_mass, body_com, body_inertia


def body_primitives(bone_lengths: Tensor) -> Primitives:
    """The model's primitives for (..., 23) bone lengths (table in docs/body-model.md)."""
    dt = bone_lengths.dtype
    size = torch.einsum("pkb,...b->...pk", torch.as_tensor(_SIZE_A, dtype=dt), bone_lengths)
    size = size + torch.as_tensor(_SIZE_C, dtype=dt)
    center = torch.einsum("pkb,...b->...pk", torch.as_tensor(_CENTER_A, dtype=dt), bone_lengths)
    return Primitives(
        body=PRIMITIVE_BODY,
        kind=PRIMITIVE_KINDS,
        size=size,
        center=center,
        rotation=torch.as_tensor(_ROTATION, dtype=dt),
    )


def body_params(bone_lengths: Tensor, density: float = DENSITY) -> BodyParams:
    """Mass model of supplementary B for (..., 23) bone lengths (m); differentiable.

    Computed in the dtype of ``bone_lengths`` (float32 or float64).
    """
    prims = body_primitives(bone_lengths)
    mass, com, inertia = combine_primitives(*prims.mass_properties(density), prims.body, _NJ)
    return BodyParams(
        offsets=rest_offsets(bone_lengths),
        bone_lengths=bone_lengths,
        mass=mass,
        com=com,
        inertia=inertia,
        contact_offsets=contacts.contact_offsets(bone_lengths),
    )


def body_params_from_beta(shape_space, beta: Tensor, density: float = DENSITY) -> BodyParams:
    """``body_params`` of the bone lengths ``shape_space.bone_lengths(beta)``
    (physmotion.body.shape)."""
    return body_params(shape_space.bone_lengths(beta), density)


# --- the whole body's centre of mass ----------------------------------------------------------


def center_of_mass(joints: Tensor, global_quat: Tensor, body: BodyParams) -> Tensor:
    """(T, 3) whole-body centre of mass of the posed body model: ``sum_j m_j (p_j + R_j c_j) /
    sum_j m_j`` with body j's mass m_j and centre of mass c_j (its frame), at joint p_j
    (``joints`` (T, 24, 3)) with orientation R_j (``global_quat`` (T, 24, 4)). Differentiable;
    in the dtype of ``joints``."""
    dt = joints.dtype
    com = body.com.to(dt).expand(joints.shape[0], _NJ, 3)
    mass = body.mass.to(dt)
    return (mass[:, None] * (joints + quat_rotate(global_quat, com))).sum(-2) / mass.sum()


def _com_line(joint: int) -> tuple[int, int]:
    """The joints (a, b) whose line carries body ``joint``'s centre of mass in the joints-only
    form: the joint and its child (of several, the one above it: spine1 of the pelvis, the
    neck of spine3); for a leaf (head, balls of the feet, hands) its parent and itself."""
    kids = skeleton.children(joint)
    if not kids:
        return skeleton.PARENTS[joint], joint
    return joint, max(kids, key=lambda c: skeleton.REST_DIRECTIONS[c - 1][2])


COM_LINES: tuple[tuple[int, int], ...] = tuple(_com_line(j) for j in range(_NJ))
"""Per body, the joints (a, b) of ``joint_com_fractions``' line."""


def joint_com_fractions(body: BodyParams) -> Tensor:
    """(24,) where each body's centre of mass sits on its ``COM_LINES`` line a -> b, as a
    fraction s of the way from a to b (past b above 1): the projection of the centre of mass
    on the line in the rest pose. Exact where the centre lies on the line (the limbs'
    cylinders, s = 0.5); elsewhere it drops the offset across the line (the pelvis box's
    depth, the foot box below the ankle -> ball line: a few mm to a few cm)."""
    off = body.offsets
    root = torch.zeros(1, 3, dtype=off.dtype)
    pos = forward_kinematics(  # the rest pose: identity rotations
        root, quat_identity(1, dtype=off.dtype), quat_identity(1, _NB, dtype=off.dtype), off
    )[0][0]
    a, b = (list(x) for x in zip(*COM_LINES, strict=True))
    line = pos[b] - pos[a]
    return ((pos + body.com - pos[a]) * line).sum(-1) / (line * line).sum(-1)


def joints_center_of_mass(
    joints: np.ndarray, body: BodyParams, valid: np.ndarray | None = None
) -> np.ndarray:
    """(T, 3) whole-body centre of mass from (T, 24, 3) joint positions alone (no rotations):
    each body's mass m_j at ``(1 - s_j) p_a + s_j p_b`` on its ``COM_LINES`` line
    (``joint_com_fractions``), the mass-weighted mean.

    ``valid``: (T, 24) bool, the joints that were seen (None: all); a body with an unseen end
    joint is left out and the others' masses renormalised, NaN where no body is usable.
    """
    p = np.asarray(joints, dtype=np.float64)
    a, b = (list(x) for x in zip(*COM_LINES, strict=True))
    s = joint_com_fractions(body).detach().double().numpy()[None, :, None]
    points = (1.0 - s) * p[:, a] + s * p[:, b]  # (T, 24, 3) the bodies' centres
    ok = np.ones(p.shape[:2], dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    ok = ok[:, a] & ok[:, b] & np.isfinite(points).all(-1)
    w = body.mass.detach().double().numpy()[None] * ok  # (T, 24)
    total = w.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        com = (w[..., None] * np.nan_to_num(points)).sum(1) / total[:, None]
    return np.where(total[:, None] > 0, com, np.nan)
