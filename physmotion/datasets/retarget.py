"""Retargeting motion capture onto the canonical 24-joint skeleton (SPEC.md "Retargeting").

Method, per source skeleton (see docs/retargeting.md for the maps and the measured errors):

1. **Joint map.** Every canonical joint is a point rigidly attached to one source joint (its
   *anchor*): the source joint itself (a name; ``End Site``s are named ``<parent>_End``; a list
   of names means the first one the file has), or a rule:

   * ``{"between": [a, b], "fraction": f}``: the point at ``a + f (b - a)`` in the source rest
     pose, fixed in ``a``'s frame (it rotates with ``a``). Used for spine2 and spine3 on
     two-spine skeletons, for collars that coincide with the chest in the source, and to lift
     the Daz root, which sits below the hip joints, to a pelvis centre.
   * ``{"offset_from": a, "forward_m": x, "down_m": y}`` (or ``"up_m"``): ``x`` metres along
     ``a``'s forward axis and ``y`` metres down, in ``a``'s rest frame. Used for the ball of
     the foot on toeless sources (missing numbers default to config
     ``ingest.ball_foot_offset``) and to place the pelvis relative to the CMU root.

2. **Axes and units.** Source coordinates are converted to the world frame (z up, the rest
   pose facing -y, the person's left +x, metres): y-up sources (BVH: facing +z, left +x) map
   as ``world = (x, -z, y) * length_unit_m`` (a proper rotation); z-up sources are taken as
   already facing -y.

3. **Subject skeleton.** Bone lengths are the distances between mapped joints in the source
   rest pose (every channel zero); each point is rigid in its anchor, so bones within one
   source segment keep their length in every frame (across a source joint, within
   millimetres). Rest directions are the canonical ones
   (:data:`physmotion.body.skeleton.REST_DIRECTIONS`).

4. **Rotations.** Global rotations come from :func:`physmotion.body.ik.solve_global_rotations` on
   the mapped positions. Its twist reference for a joint with one child is the world rotation
   of the source joint that carries that bone times the fixed rest alignment ``A_j`` (the
   minimal rotation taking our rest direction onto the source rest bone direction), so the
   source's twist about every bone is kept; leaves copy their anchor's rotation (``A = I``);
   joints with several children (pelvis, spine3) get a least-squares (Kabsch) fit.

5. **Ground truth.** GT joints are the forward kinematics of (mapped pelvis, IK root rotation,
   local rotations, subject rest offsets); the retargeting error is their distance to the
   mapped source positions. Bones of single-child joints are reproduced exactly, so the error
   comes only from the multi-child joints, whose children's relative geometry differs from the
   canonical rest directions, and is carried rigidly down the limbs below them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from physmotion.body import skeleton
from physmotion.body.ik import solve_global_rotations
from physmotion.body.kinematics import forward_kinematics, local_from_global, rest_offsets
from physmotion.body.rotations import (
    as_tensor,
    matrix_to_quat,
    quat_between,
    quat_make_continuous,
    quat_mul,
)
from physmotion.errors import InputError
from physmotion.io.bvh import BVH, bvh_forward_kinematics, rest_positions

JointRule = str | list[str] | Mapping[str, Any]

# Defaults of the ball-of-foot rule (config ``ingest.ball_foot_offset``).
BALL_FOOT_FORWARD_M = 0.13
BALL_FOOT_DOWN_M = 0.05


def _sided(template: Mapping[str, Any], left: Mapping[str, str], right: Mapping[str, str]) -> dict:
    """Expand ``{side}`` placeholders of a map template for both sides."""

    def fill(value: Any, names: Mapping[str, str]) -> Any:
        if isinstance(value, str):
            return value.format(**names)
        if isinstance(value, list):
            return [fill(v, names) for v in value]
        if isinstance(value, Mapping):
            return {k: fill(v, names) for k, v in value.items()}
        return value

    out: dict[str, Any] = {}
    for key, value in template.items():
        if "{side}" in key:
            out[key.format(side="left")] = fill(value, left)
            out[key.format(side="right")] = fill(value, right)
        else:
            out[key] = value
    return out


# The rule numbers below were chosen on the bundled files (resources/cmu) to bring the source
# geometry around the two multi-child joints (pelvis, spine3) close to the canonical rest
# directions, so that the least-squares fits there leave little error (docs/retargeting.md has
# the measured errors); single-child bones are reproduced exactly whatever the numbers.

# --- Daz-style avatar (cgspeed "Daz-friendly" release, retargeted by the Unity library) ------
# The root ``hip`` sits 2.6 cm *below* the thigh joints: the pelvis is lifted to 12 cm above it
# on the hip -> abdomen bone (9 cm above the hip joints, hips 47 deg below horizontal as in
# SMPL). ``chest`` carries the neck and both collars, but its collars start only 3 cm below the
# neck: spine3 is placed half-way up the chest -> neck bone, spine2 on ``chest``, and the
# collars 30% of the way out to the shoulder. ``lButtock`` is folded into the pelvis. The
# avatar has no toes: the ball of the foot is an offset from ``lFoot``/``rFoot`` (config
# ``ingest.ball_foot_offset``, 13 cm forward and 5 cm down: the ankle -> ball direction then
# pitches 24 deg down in stance, as the canonical foot does, so the foot box sits flat).
_DAZ_SIDE = {
    "{side}_hip": "{s}Thigh",
    "{side}_knee": "{s}Shin",
    "{side}_ankle": "{s}Foot",
    "{side}_foot": {"offset_from": "{s}Foot"},
    "{side}_collar": {"between": ["{s}Collar", "{s}Shldr"], "fraction": 0.3},
    "{side}_shoulder": "{s}Shldr",
    "{side}_elbow": "{s}ForeArm",
    "{side}_wrist": "{s}Hand",
    "{side}_hand": "{s}Mid1",
}
DAZ_MAP = _sided(
    {
        "pelvis": {"between": ["hip", "abdomen"], "fraction": 0.58},
        "spine1": "abdomen",
        "spine2": "chest",
        "spine3": {"between": ["chest", "neck"], "fraction": 0.5},
        "neck": "neck",
        "head": "head",
        **_DAZ_SIDE,
    },
    {"s": "l"},
    {"s": "r"},
)

# --- Original CMU skeletons, cgspeed MotionBuilder-friendly names ------------------------------
# ASF names: Hips=root, LeftUpLeg=femur, LeftLeg=tibia, LeftFoot=foot, LeftToeBase=toes,
# LowerBack/Spine/Spine1 = lowerback/upperback/thorax, Neck/Neck1 = lower/upper neck,
# LeftShoulder=clavicle (zero offset: it starts at Spine1), LeftArm=humerus, LeftForeArm=radius,
# LeftHand=wrist, LeftFingerBase=hand, LeftHandIndex1=fingers. LHipJoint, LowerBack, Neck and
# LeftFingerBase have zero offsets and are folded into their parents.
# CMU's hip joints are 4.8 cm in front of the root and only 43 deg below it: the pelvis is placed
# 2.5 cm forward of and 2 cm above ``Hips``. The thorax end (Spine1) is at collar height, so
# spine3 sits 30% of the way down the Spine1 -> Spine bone (fixed in the thorax) and spine2 35%
# up from Spine; the collars sit 20% of the way from the clavicle root to the shoulder. The hand
# is the end of the fingers bone (8 cm past the wrist on the left of 07_01).
_CMU_MB_SIDE = {
    "{side}_hip": "{S}UpLeg",
    "{side}_knee": "{S}Leg",
    "{side}_ankle": "{S}Foot",
    "{side}_foot": "{S}ToeBase",
    "{side}_collar": {"between": ["{S}Shoulder", "{S}Arm"], "fraction": 0.2},
    "{side}_shoulder": "{S}Arm",
    "{side}_elbow": "{S}ForeArm",
    "{side}_wrist": "{S}Hand",
    "{side}_hand": ["{S}HandIndex1_End", "{F}Fingers_End"],  # LFingers in 01_01
}
_CMU_PELVIS = {"forward_m": 0.025, "up_m": 0.02}
CMU_MB_MAP = _sided(
    {
        "pelvis": {"offset_from": "Hips", **_CMU_PELVIS},
        "spine1": "Spine",
        "spine2": {"between": ["Spine", "Spine1"], "fraction": 0.35},
        "spine3": {"between": ["Spine1", "Spine"], "fraction": 0.3},
        "neck": "Neck1",
        "head": "Head",
        **_CMU_MB_SIDE,
    },
    {"S": "Left", "F": "L"},
    {"S": "Right", "F": "R"},
)

# --- Original CMU skeletons, cgspeed 3dsMax-friendly names -------------------------------------
# The same ASF bones under other names (rules as for cmu_mb): LeftHip=femur, LeftKnee=tibia,
# LeftAnkle=foot, LeftToe=toes, lowerback/Chest/Chest2, lowerneck/Neck, LeftCollar=clavicle
# (zero offset, starts at Chest2), LeftShoulder=humerus, LeftElbow=radius, LeftWrist=wrist,
# lhand (zero offset), LFingers. The rest pose has the arms hanging down and the legs splayed;
# that only changes the rest alignments, not the map.
_CMU_MAX_SIDE = {
    "{side}_hip": "{S}Hip",
    "{side}_knee": "{S}Knee",
    "{side}_ankle": "{S}Ankle",
    "{side}_foot": "{S}Toe",
    "{side}_collar": {"between": ["{S}Collar", "{S}Shoulder"], "fraction": 0.2},
    "{side}_shoulder": "{S}Shoulder",
    "{side}_elbow": "{S}Elbow",
    "{side}_wrist": "{S}Wrist",
    "{side}_hand": "{F}Fingers_End",
}
CMU_MAX_MAP = _sided(
    {
        "pelvis": {"offset_from": "Hips", **_CMU_PELVIS},
        "spine1": "Chest",
        "spine2": {"between": ["Chest", "Chest2"], "fraction": 0.35},
        "spine3": {"between": ["Chest2", "Chest"], "fraction": 0.3},
        "neck": "Neck",
        "head": "Head",
        **_CMU_MAX_SIDE,
    },
    {"S": "Left", "F": "L"},
    {"S": "Right", "F": "R"},
)

JOINT_MAPS: dict[str, dict[str, JointRule]] = {
    "daz": DAZ_MAP,
    "cmu_mb": CMU_MB_MAP,
    "cmu_max": CMU_MAX_MAP,
}


# ----------------------------------------------------------------------------------------------
# Options


@dataclass(frozen=True)
class RetargetOptions:
    """How to read one source skeleton (a dataset's ``skeletons.<name>`` option set)."""

    joint_map: Mapping[str, JointRule]
    map_name: str = "inline"
    length_unit_m: float = 0.01
    up_axis: str = "y"
    drop_first_frame: bool = False
    ball_foot_forward_m: float = BALL_FOOT_FORWARD_M
    ball_foot_down_m: float = BALL_FOOT_DOWN_M

    @classmethod
    def from_config(
        cls, skeleton_options: Mapping[str, Any], ingest_config: Mapping[str, Any] | None = None
    ) -> RetargetOptions:
        """Options from a resolved skeleton option set and the config's ``ingest`` section."""
        jm = skeleton_options.get("joint_map")
        if isinstance(jm, str):
            if jm not in JOINT_MAPS:
                raise InputError(
                    f"joint_map '{jm}' is not a built-in map (built-in: {', '.join(JOINT_MAPS)})"
                )
            joint_map, name = JOINT_MAPS[jm], jm
        elif isinstance(jm, Mapping):
            joint_map = dict(jm)
            name = str(skeleton_options.get("name", "inline"))
        else:
            raise InputError(
                f"joint_map must be a built-in map name or a mapping, got {type(jm).__name__}"
            )
        up = str(skeleton_options.get("up_axis", "y"))
        if up not in ("y", "z"):
            raise InputError(f"up_axis must be 'y' or 'z', got {up!r}")
        unit = float(skeleton_options.get("length_unit_m", 0.01))
        if not unit > 0:
            raise InputError(f"length_unit_m must be > 0, got {unit}")
        ball = dict((ingest_config or {}).get("ball_foot_offset") or {})
        return cls(
            joint_map=joint_map,
            map_name=name,
            length_unit_m=unit,
            up_axis=up,
            drop_first_frame=bool(skeleton_options.get("drop_first_frame", False)),
            ball_foot_forward_m=float(ball.get("forward_m", BALL_FOOT_FORWARD_M)),
            ball_foot_down_m=float(ball.get("down_m", BALL_FOOT_DOWN_M)),
        )


def axis_conversion(up_axis: str) -> np.ndarray:
    """(3, 3) rotation from source axes to world axes (z up, rest facing -y, left +x)."""
    if up_axis == "y":
        # (x, y, z) -> (x, -z, y): +y (up) -> +z, +z (BVH facing) -> -y; det = +1.
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    if up_axis == "z":
        return np.eye(3)
    raise InputError(f"up_axis must be 'y' or 'z', got {up_axis!r}")


# ----------------------------------------------------------------------------------------------
# Mapped points


@dataclass(frozen=True)
class MappedPoint:
    """A canonical joint as a point fixed in one source joint's frame.

    Attributes:
        anchor: source joint whose global frame carries the point.
        local: (3,) offset from the anchor in the anchor's frame, source units.
        carrier: source joint whose rotation moves the point relative to the rest of the
            chain above it (the anchor for a rule point, the parent for a plain joint): the
            twist reference of the bone that ends at this point.
    """

    anchor: int
    local: np.ndarray
    carrier: int


def resolve_joint_map(bvh: BVH, options: RetargetOptions) -> list[MappedPoint]:
    """The 24 canonical joints as points of ``bvh``'s skeleton (checks every name)."""
    jm = options.joint_map
    missing = [n for n in skeleton.JOINT_NAMES if n not in jm]
    extra = [n for n in jm if n not in skeleton.JOINT_NAMES]
    if missing or extra:
        raise InputError(
            f"joint map '{options.map_name}': "
            + (f"no entry for canonical joint(s) {', '.join(missing)}" if missing else "")
            + ("; " if missing and extra else "")
            + (f"unknown canonical joint(s) {', '.join(extra)}" if extra else "")
        )
    rest = rest_positions(bvh)
    conv = axis_conversion(options.up_axis)

    def index(name: Any, canonical: str) -> int:
        if not isinstance(name, str) or name not in bvh.names:
            raise InputError(
                f"{bvh.path}: joint map '{options.map_name}' maps {canonical} to source joint "
                f"{name!r}, which the file does not have (its joints: {', '.join(bvh.names)})"
            )
        return bvh.names.index(name)

    points = []
    for canonical in skeleton.JOINT_NAMES:
        rule = jm[canonical]
        if isinstance(rule, (list, tuple)):
            # Alternative names (files of one release differ): the first one the file has.
            present = [n for n in rule if isinstance(n, str) and n in bvh.names]
            if not present:
                raise InputError(
                    f"{bvh.path}: joint map '{options.map_name}' maps {canonical} to one of "
                    f"{', '.join(map(repr, rule))}, none of which the file has (its joints: "
                    f"{', '.join(bvh.names)})"
                )
            rule = present[0]
        if isinstance(rule, str):
            j = index(rule, canonical)
            parent = int(bvh.parents[j])
            points.append(MappedPoint(j, np.zeros(3), parent if parent >= 0 else j))
        elif isinstance(rule, Mapping) and "between" in rule:
            ab = rule["between"]
            if not (isinstance(ab, (list, tuple)) and len(ab) == 2):
                raise InputError(
                    f"joint map '{options.map_name}', {canonical}: 'between' needs two joint "
                    f"names, got {ab!r}"
                )
            a, b = index(ab[0], canonical), index(ab[1], canonical)
            f = float(rule.get("fraction", 0.5))
            points.append(MappedPoint(a, f * (rest[b] - rest[a]), a))
        elif isinstance(rule, Mapping) and "offset_from" in rule:
            a = index(rule["offset_from"], canonical)
            fwd = float(rule.get("forward_m", options.ball_foot_forward_m))
            if "up_m" in rule:
                down = -float(rule["up_m"]) + float(rule.get("down_m", 0.0))
            else:
                down = float(rule.get("down_m", options.ball_foot_down_m))
            world = np.array([0.0, -fwd, -down])  # forward = -y, down = -z in the world frame
            points.append(MappedPoint(a, conv.T @ world / options.length_unit_m, a))
        else:
            raise InputError(
                f"joint map '{options.map_name}', {canonical}: expected a source joint name, "
                f"{{'between': [a, b], 'fraction': f}} or {{'offset_from': a, 'forward_m': x, "
                f"'down_m': y}}, got {rule!r}"
            )
    return points


def mapped_positions(
    points: list[MappedPoint], src_pos: np.ndarray, src_rot: np.ndarray
) -> np.ndarray:
    """(F, 24, 3) canonical joint positions from source FK (source units and axes)."""
    anchors = np.array([p.anchor for p in points])
    local = np.stack([p.local for p in points])
    return src_pos[:, anchors] + np.einsum("fjab,jb->fja", src_rot[:, anchors], local)


# ----------------------------------------------------------------------------------------------
# Retargeting


@dataclass
class RetargetResult:
    """Motion on the canonical skeleton at the source frame rate (world frame, metres).

    ``joints`` is the ground truth (FK of the rotations); ``source_joints`` the mapped source
    positions it approximates; ``error_per_joint`` their mean distance per joint (m).
    """

    fps: float
    root_pos: np.ndarray  # (F, 3)
    root_quat: np.ndarray  # (F, 4)
    local_quat: np.ndarray  # (F, 23, 4)
    global_quat: np.ndarray  # (F, 24, 4)
    bone_lengths: np.ndarray  # (23,)
    joints: np.ndarray  # (F, 24, 3)
    source_joints: np.ndarray  # (F, 24, 3)
    error_per_joint: np.ndarray  # (24,)
    map_name: str

    @property
    def n_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def error_mean_m(self) -> float:
        return float(self.error_per_joint.mean())

    @property
    def worst_joint(self) -> str:
        return skeleton.JOINT_NAMES[int(np.argmax(self.error_per_joint))]


def retarget(bvh: BVH, options: RetargetOptions) -> RetargetResult:
    """Retarget a parsed BVH onto the canonical skeleton (see the module docstring)."""
    if options.drop_first_frame:
        bvh = bvh.drop_frames(1)
    if bvh.n_frames < 2:
        raise InputError(
            f"{bvh.path}: {bvh.n_frames} usable frame(s)"
            + (" after dropping the T-pose frame 0" if options.drop_first_frame else "")
            + "; at least 2 are needed"
        )
    points = resolve_joint_map(bvh, options)
    conv = axis_conversion(options.up_axis)
    unit = options.length_unit_m

    src_pos, src_rot = bvh_forward_kinematics(bvh)
    rest_src = rest_positions(bvh)
    rest = mapped_positions(
        points, rest_src[None], np.broadcast_to(np.eye(3), (1, *rest_src.shape, 3))
    )[0]
    rest_w = rest @ conv.T * unit
    target = mapped_positions(points, src_pos, src_rot) @ conv.T * unit

    parents = np.array(skeleton.PARENTS[1:])
    bone_vec = rest_w[1:] - rest_w[parents]
    bone_lengths = np.linalg.norm(bone_vec, axis=-1)
    _check_bones(bone_lengths, f"{bvh.path}: joint map '{options.map_name}'")

    # Source global rotations in world axes: C R C^T.
    rot_w = np.einsum("ab,fjbc,dc->fjad", conv, src_rot, conv)
    twist_ref = _twist_reference(points, rot_w, bone_vec)
    return _fit_subject_skeleton(target, bone_lengths, twist_ref, bvh.fps, options.map_name)


def retarget_positions(
    joints: np.ndarray, fps: float, map_name: str, source: str
) -> RetargetResult:
    """Retarget canonical joint positions of a source without rotations (Human3.6M's 3D
    positions, ``physmotion.datasets.h36m``) onto the canonical skeleton.

    Args:
        joints: (F, 24, 3) the source's points mapped to our joints (world frame, metres; e.g.
            by a :mod:`physmotion.keypoints.layouts` layout).
        fps: their frame rate; map_name: the map's name (reported); source: the file, for
            error messages.

    The subject's bone lengths are the median over frames of the mapped joints' distances
    (exact for bones between points of one rigid source segment); rotations come from the
    swing-twist IK with zero twist relative to the parent (positions carry no twist); GT =
    forward kinematics, as for BVH sources (module docstring, steps 3-5).
    """
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.NUM_JOINTS, 3):
        raise InputError(f"{source}: expected (frames, 24, 3) joints, got {joints.shape}")
    if joints.shape[0] < 2:
        raise InputError(f"{source}: {joints.shape[0]} frame(s); at least 2 are needed")
    if not np.isfinite(joints).all():
        bad = np.flatnonzero(~np.isfinite(joints).all(axis=(1, 2)))
        raise InputError(
            f"{source}: non-finite joint positions in {bad.size} frame(s) (first: frame "
            f"{bad[0]}); the file is corrupt or incomplete"
        )
    bone_lengths = np.median(skeleton.bone_lengths_from_joints(joints), axis=0)
    _check_bones(bone_lengths, f"{source}: joint map '{map_name}'")
    return _fit_subject_skeleton(joints, bone_lengths, None, fps, map_name)


def _check_bones(bone_lengths: np.ndarray, where: str) -> None:
    short = [skeleton.JOINT_NAMES[i + 1] for i in np.flatnonzero(bone_lengths < 1e-4)]
    if short:
        raise InputError(
            f"{where} gives zero-length bone(s) ending at {', '.join(short)} (two canonical "
            "joints on the same source point)"
        )


def _fit_subject_skeleton(
    target: np.ndarray,
    bone_lengths: np.ndarray,
    twist_ref: np.ndarray | None,
    fps: float,
    map_name: str,
) -> RetargetResult:
    """Steps 4-5 of the module docstring: IK rotations of ``target`` (F, 24, 3) on the subject
    skeleton ``bone_lengths``, GT = their forward kinematics, and its error."""
    joints_t = as_tensor(target)
    twist = None if twist_ref is None else as_tensor(twist_ref)
    glob = solve_global_rotations(joints_t, as_tensor(bone_lengths), twist)
    local = quat_make_continuous(local_from_global(glob), dim=0)
    root_pos = joints_t[:, 0]
    fk_joints, fk_glob = forward_kinematics(
        root_pos, glob[:, 0], local, rest_offsets(as_tensor(bone_lengths))
    )
    fk = fk_joints.numpy()
    error = np.linalg.norm(fk - target, axis=-1).mean(axis=0)
    return RetargetResult(
        fps=fps,
        root_pos=target[:, 0].copy(),
        root_quat=glob[:, 0].numpy(),
        local_quat=local.numpy(),
        global_quat=quat_make_continuous(fk_glob, dim=0).numpy(),
        bone_lengths=bone_lengths,
        joints=fk,
        source_joints=target,
        error_per_joint=error,
        map_name=map_name,
    )


def _twist_reference(
    points: list[MappedPoint], rot_w: np.ndarray, bone_vec: np.ndarray
) -> np.ndarray:
    """(F, 24, 4) reference global rotations for the swing-twist IK.

    Joint j with one child c: R_carrier(c)(t) A_j, with A_j the minimal rotation taking the
    canonical rest direction of bone c onto the source rest bone direction (so that at the
    source rest pose the reference turns our rest bone onto the source's). Other joints: their
    anchor's rotation (A = I).
    """
    dirs = torch.as_tensor(skeleton.REST_DIRECTIONS)
    carrier = np.array([p.anchor for p in points])
    align = torch.zeros(skeleton.NUM_JOINTS, 4, dtype=torch.float64)
    align[:, 0] = 1.0
    for j in range(skeleton.NUM_JOINTS):
        kids = skeleton.children(j)
        if len(kids) == 1:
            c = kids[0]
            carrier[j] = points[c].carrier
            align[j] = quat_between(dirs[c - 1], torch.as_tensor(bone_vec[c - 1]))
    ref = matrix_to_quat(torch.as_tensor(rot_w[:, carrier]))
    return quat_mul(ref, align.expand_as(ref)).numpy()
