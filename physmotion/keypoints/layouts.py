"""Keypoint layouts of pose detectors and their mapping to our 24 canonical joints.

One registry for every detector layout the project reads: ``physmotion24`` (our own joints,
what the simulator writes), ``blazepose33`` (MediaPipe BlazePose), ``coco17``, ``halpe26``
(as Pose2Sim writes it), ``h36m17`` (the 17 Human3.6M joints of most 3D lifters) and
``h36m32`` (the 32 joints of Human3.6M's motion capture, the ground truth of format ``h36m``).

A canonical joint is either *direct* (one detector keypoint names the same anatomical point)
or *derived*: a fixed weighted mean of detector keypoints (the pelvis as the mid-hip, the spine
joints on the hip-to-shoulder line, the hand as the mean of the knuckle keypoints). The weights
of the spine, neck and collar joints are read off our rest skeleton
(:mod:`physmotion.body.skeleton`), so a derived joint sits where our body has it when the detector's
keypoints sit where ours do. A derived joint's confidence is the minimum of its sources' times
``DERIVED_CONFIDENCE``: the fits trust a synthesised point less than a detected one. A canonical
joint that a layout cannot give (the feet of COCO-17) is NaN with confidence 0.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from physmotion.body import skeleton

#: Confidence factor of a derived canonical joint relative to its least confident source.
DERIVED_CONFIDENCE = 0.5


def _rest_joints() -> np.ndarray:
    lengths = skeleton.TEMPLATE_BONE_LENGTHS
    offsets = skeleton.rest_offsets(lengths)
    joints = np.zeros((skeleton.NUM_JOINTS, 3))
    for j in range(1, skeleton.NUM_JOINTS):
        joints[j] = joints[skeleton.PARENTS[j]] + offsets[j]
    return joints


def _fraction_along(point: str, start: np.ndarray, end: np.ndarray, rest: np.ndarray) -> float:
    """Where joint ``point`` of the rest skeleton projects on the segment ``start -> end``."""
    axis = end - start
    p = rest[skeleton.JOINT_NAMES.index(point)]
    return float(np.dot(p - start, axis) / np.dot(axis, axis))


def _spine_weights() -> dict[str, float]:
    rest = _rest_joints()
    idx = skeleton.JOINT_NAMES.index
    mid_hip = 0.5 * (rest[idx("left_hip")] + rest[idx("right_hip")])
    mid_shoulder = 0.5 * (rest[idx("left_shoulder")] + rest[idx("right_shoulder")])
    head = rest[idx("head")]
    out = {
        j: _fraction_along(j, mid_hip, mid_shoulder, rest)
        for j in ("pelvis", "spine1", "spine2", "spine3")
    }
    out["neck"] = _fraction_along("neck", mid_shoulder, head, rest)
    collar_end = rest[idx("left_collar")]
    neck = rest[idx("spine3")]
    # collar joint on the line spine3 -> shoulder, as a fraction of it
    out["collar"] = float(
        np.linalg.norm(collar_end - neck) / np.linalg.norm(rest[idx("left_shoulder")] - neck)
    )
    return out


Recipe = tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class KeypointLayout:
    """A detector's keypoint list and how our canonical joints are made from it.

    Attributes:
        name: registry name (config ``layout``).
        names: the detector's keypoint names, in its output order.
        recipes: canonical joint name -> ((keypoint name, weight), ...) with weights summing
            to 1; a single entry of weight 1 is a direct joint. Canonical joints not listed are
            missing.
        fallbacks: canonical joint name -> a second recipe, used (at derived confidence) in
            the frames where the first one's sources are missing (HALPE-26 as Pose2Sim's TRC
            files write it: no eyes or ears, so the head and neck come from its own head,
            nose and neck keypoints).
    """

    name: str
    names: tuple[str, ...]
    recipes: Mapping[str, Recipe]
    fallbacks: Mapping[str, Recipe] = field(default_factory=dict)

    @property
    def num_keypoints(self) -> int:
        return len(self.names)

    def index(self, keypoint: str) -> int:
        return self.names.index(keypoint)

    @property
    def mirror(self) -> tuple[int, ...]:
        """Left/right mirror: index i of a mirrored detection holds keypoint ``mirror[i]``."""
        swap = {"left": "right", "right": "left"}
        swapped = ["".join(swap.get(w, w) for w in _split_side(n)) for n in self.names]
        return tuple(self.names.index(n) if n in self.names else i for i, n in enumerate(swapped))

    def is_derived(self, joint: str) -> bool:
        recipe = self.recipes.get(joint)
        return recipe is not None and len(recipe) > 1

    def mapping_matrix(self) -> tuple[np.ndarray, np.ndarray]:
        """``(W, present)``: (24, K) weights with canonical = W @ keypoints, and (24,) bool."""
        W = np.zeros((skeleton.NUM_JOINTS, self.num_keypoints))
        present = np.zeros(skeleton.NUM_JOINTS, dtype=bool)
        for joint, recipe in self.recipes.items():
            j = skeleton.JOINT_NAMES.index(joint)
            present[j] = True
            for keypoint, weight in recipe:
                W[j, self.index(keypoint)] += weight
        return W, present


def _split_side(name: str) -> list[str]:
    """``left_eye_inner`` -> ["left", "_eye_inner"]; ``mouth_left`` -> ["mouth_", "left"]."""
    for side in ("left", "right"):
        if side in name:
            head, tail = name.split(side, 1)
            return [head, side, tail]
    return [name]


def to_canonical(
    points: np.ndarray, confidence: np.ndarray, layout: KeypointLayout
) -> tuple[np.ndarray, np.ndarray]:
    """Detector keypoints -> our 24 joints.

    Args:
        points: (T, K, D) keypoints in the layout's order (any D: 2D pixels or 3D metres); NaN
            where the detector gave nothing.
        confidence: (T, K) in [0, 1].
        layout: the detector's layout.

    Returns:
        ``(joints, joint_confidence)``: (T, 24, D) and (T, 24). A derived joint is the weighted
        mean of its sources with confidence ``DERIVED_CONFIDENCE * min(source confidences)``; a
        joint the layout lacks, or whose sources are not finite, is NaN with confidence 0.
    """
    points = np.asarray(points, dtype=np.float64)
    confidence = np.asarray(confidence, dtype=np.float64)
    if points.shape[1] != layout.num_keypoints or confidence.shape != points.shape[:2]:
        raise ValueError(
            f"layout {layout.name} has {layout.num_keypoints} keypoints; got points of shape "
            f"{points.shape} and confidence of shape {confidence.shape}"
        )
    T, _, D = points.shape
    joints = np.full((T, skeleton.NUM_JOINTS, D), np.nan)
    conf = np.zeros((T, skeleton.NUM_JOINTS))
    for joint, recipe in layout.recipes.items():
        j = skeleton.JOINT_NAMES.index(joint)
        idx = [layout.index(k) for k, _ in recipe]
        w = np.array([wt for _, wt in recipe])
        joints[:, j] = np.einsum("k,tkd->td", w, points[:, idx])
        c = confidence[:, idx].min(axis=1)
        conf[:, j] = c if len(recipe) == 1 else DERIVED_CONFIDENCE * c
    bad = ~np.isfinite(joints).all(axis=-1)
    joints[bad] = np.nan
    conf[bad] = 0.0
    for joint, recipe in layout.fallbacks.items():
        j = skeleton.JOINT_NAMES.index(joint)
        missing = bad[:, j]
        if not missing.any():
            continue
        idx = [layout.index(k) for k, _ in recipe]
        w = np.array([wt for _, wt in recipe])
        alt = np.einsum("k,tkd->td", w, points[missing][:, idx])
        ok = np.isfinite(alt).all(axis=-1)
        rows = np.flatnonzero(missing)[ok]
        joints[rows, j] = alt[ok]
        conf[rows, j] = DERIVED_CONFIDENCE * confidence[rows][:, idx].min(axis=1)
    return joints, np.clip(np.nan_to_num(conf, nan=0.0), 0.0, 1.0)


def _mean(*keypoints: str) -> Recipe:
    return tuple((k, 1.0 / len(keypoints)) for k in keypoints)


def _lerp(a: Recipe, b: Recipe, f: float) -> Recipe:
    """The point a fraction ``f`` of the way from ``a`` to ``b`` (each a recipe)."""
    out: dict[str, float] = {}
    for k, w in a:
        out[k] = out.get(k, 0.0) + (1.0 - f) * w
    for k, w in b:
        out[k] = out.get(k, 0.0) + f * w
    return tuple((k, w) for k, w in out.items() if abs(w) > 1e-12)


def _torso_recipes(
    left_hip: str,
    right_hip: str,
    left_shoulder: str,
    right_shoulder: str,
    head: Recipe,
) -> dict[str, Recipe]:
    """Pelvis, spine1-3, neck and collars from the hips, the shoulders and a head point."""
    f = _spine_weights()
    mid_hip = _mean(left_hip, right_hip)
    mid_shoulder = _mean(left_shoulder, right_shoulder)
    neck = _lerp(mid_shoulder, head, f["neck"])
    spine3 = _lerp(mid_hip, mid_shoulder, f["spine3"])
    return {
        # our pelvis joint lies above the hip joints, on the hip-to-shoulder line
        "pelvis": _lerp(mid_hip, mid_shoulder, f["pelvis"]),
        "spine1": _lerp(mid_hip, mid_shoulder, f["spine1"]),
        "spine2": _lerp(mid_hip, mid_shoulder, f["spine2"]),
        "spine3": spine3,
        "neck": neck,
        "left_collar": _lerp(spine3, ((left_shoulder, 1.0),), f["collar"]),
        "right_collar": _lerp(spine3, ((right_shoulder, 1.0),), f["collar"]),
    }


def _limb_recipes(names: Mapping[str, str]) -> dict[str, Recipe]:
    """Direct joints: canonical name -> detector keypoint name."""
    return {joint: ((keypoint, 1.0),) for joint, keypoint in names.items()}


_LIMBS = {
    f"{side}_{part}": f"{side}_{part}"
    for side in ("left", "right")
    for part in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")
}

BLAZEPOSE_NAMES: tuple[str, ...] = (
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
)

#: Ball of the foot (our foot joint) as a fraction of the way from heel to toe tip.
BALL_OF_FOOT = 0.7

COCO_NAMES: tuple[str, ...] = (
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
)

HALPE_NAMES: tuple[str, ...] = (
    *COCO_NAMES,
    "head",
    "neck",
    "hip",
    "left_big_toe",
    "right_big_toe",
    "left_small_toe",
    "right_small_toe",
    "left_heel",
    "right_heel",
)

H36M_NAMES: tuple[str, ...] = (
    "hip",
    "right_hip",
    "right_knee",
    "right_ankle",
    "left_hip",
    "left_knee",
    "left_ankle",
    "spine",
    "thorax",
    "neck_nose",
    "head",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
)


# The 32 joints of Human3.6M's motion-capture skeleton (its metadata's names, in the order of
# the D3_Positions files and of VideoPose3D's data_3d_h36m.npz), in snake case; the End Sites
# are named ``<parent>_end``. ``left_shoulder`` is the clavicle (at the thorax, like
# ``neck``), ``left_arm`` the shoulder joint, ``left_hand`` the wrist; ``left_hand_thumb``
# coincides with the wrist and ``left_wrist_end_end`` with ``left_wrist_end``.
H36M32_NAMES: tuple[str, ...] = (
    "hips",
    "right_up_leg",
    "right_leg",
    "right_foot",
    "right_toe_base",
    "right_toe_base_end",
    "left_up_leg",
    "left_leg",
    "left_foot",
    "left_toe_base",
    "left_toe_base_end",
    "spine",
    "spine1",
    "neck",
    "head",
    "head_end",
    "left_shoulder",
    "left_arm",
    "left_fore_arm",
    "left_hand",
    "left_hand_thumb",
    "left_hand_thumb_end",
    "left_wrist_end",
    "left_wrist_end_end",
    "right_shoulder",
    "right_arm",
    "right_fore_arm",
    "right_hand",
    "right_hand_thumb",
    "right_hand_thumb_end",
    "right_wrist_end",
    "right_wrist_end_end",
)


def _ear_layout_recipes() -> dict[str, Recipe]:
    """The limbs, the torso and the mid-ear head of a layout with ears, hips and shoulders
    (BlazePose, COCO, HALPE)."""
    recipes = _limb_recipes(_LIMBS)
    head = _mean("left_ear", "right_ear")
    recipes |= _torso_recipes("left_hip", "right_hip", "left_shoulder", "right_shoulder", head)
    recipes["head"] = head
    return recipes


def _blazepose() -> KeypointLayout:
    recipes = _ear_layout_recipes()
    for side in ("left", "right"):
        recipes[f"{side}_foot"] = _lerp(
            ((f"{side}_heel", 1.0),), ((f"{side}_foot_index", 1.0),), BALL_OF_FOOT
        )
        recipes[f"{side}_hand"] = _mean(f"{side}_index", f"{side}_pinky")
    return KeypointLayout("blazepose33", BLAZEPOSE_NAMES, recipes)


def _coco() -> KeypointLayout:
    return KeypointLayout("coco17", COCO_NAMES, _ear_layout_recipes())


def _halpe() -> KeypointLayout:
    # Halpe's `hip` is the mid-hip, below our pelvis: the torso line gives the pelvis instead
    recipes = _ear_layout_recipes()
    for side in ("left", "right"):
        toes = _mean(f"{side}_big_toe", f"{side}_small_toe")
        recipes[f"{side}_foot"] = _lerp(((f"{side}_heel", 1.0),), toes, BALL_OF_FOOT)
    # Pose2Sim's HALPE_26 TRC files have no eyes or ears: the head between the nose and the
    # head top instead, and the neck from it as the primary recipe builds it from the ears.
    head = _mean("nose", "head")
    torso = _torso_recipes("left_hip", "right_hip", "left_shoulder", "right_shoulder", head)
    fallbacks = {"head": head, "neck": torso["neck"]}
    return KeypointLayout("halpe26", HALPE_NAMES, recipes, fallbacks)


# Human3.6M geometry (both layouts): the hip joints sit 13 cm either side of the root at its
# height and the shoulders 15 cm either side of the thorax at about its height, where our
# (SMPL-like) rest skeleton has the hips 56 deg below the pelvis and the collars 56 deg above
# spine3. The two joints with several children (pelvis, spine3) would then be Kabsch fits of
# geometry they cannot match (several cm off at the hips). So our hips are put a fraction of the
# way out from the root, the pelvis up the root -> spine line, spine3 down the spine -> thorax
# line and the collars a fraction of the way out to the shoulders, where our rest directions
# have them (docs/retargeting.md "Human3.6M"; chosen on the published H36M skeleton).
H36M_HIP_FRACTION = 0.6
"""Our hip joint: this fraction of the way from the H36M root to its hip joint."""
H36M_PELVIS_FRACTION = 0.5
"""Our pelvis: this fraction of the way from the H36M root up to its spine joint."""
H36M_SPINE_FRACTIONS = (0.35, 0.7)
"""Our spine2 and spine3: these fractions of the way from the H36M spine joint to the thorax."""
H36M_COLLAR_FRACTION = 0.3
"""Our collar joints: this fraction of the way from the H36M thorax to the shoulder."""


def _h36m_recipes(root: str, spine: str, thorax: str, head: str, limbs: Mapping[str, str]) -> dict:
    """Our joints from Human3.6M keypoints (the 17-joint names or the 32-joint ones).

    ``root``, ``spine``, ``thorax``, ``head``: the names of H36M's pelvis (Hips), spine (Spine1),
    thorax (Neck) and head (Head, at the nose; not the head top); ``limbs``: canonical limb joint
    name -> keypoint name (hips, knees, ankles, shoulders, elbows, wrists, and feet and hands
    where the layout has them).
    """
    r, s, t = ((root, 1.0),), ((spine, 1.0),), ((thorax, 1.0),)
    recipes = _limb_recipes(limbs)
    for side in ("left", "right"):
        recipes[f"{side}_hip"] = _lerp(r, ((limbs[f"{side}_hip"], 1.0),), H36M_HIP_FRACTION)
        recipes[f"{side}_collar"] = _lerp(
            t, ((limbs[f"{side}_shoulder"], 1.0),), H36M_COLLAR_FRACTION
        )
    recipes |= {
        "pelvis": _lerp(r, s, H36M_PELVIS_FRACTION),
        "spine1": s,
        "spine2": _lerp(s, t, H36M_SPINE_FRACTIONS[0]),
        "spine3": _lerp(s, t, H36M_SPINE_FRACTIONS[1]),
        "neck": t,
        "head": ((head, 1.0),),
    }
    return recipes


def _h36m() -> KeypointLayout:
    recipes = _h36m_recipes("hip", "spine", "thorax", "neck_nose", _LIMBS)
    return KeypointLayout("h36m17", H36M_NAMES, recipes)


def _h36m32() -> KeypointLayout:
    limbs = {}
    for side in ("left", "right"):
        limbs |= {
            f"{side}_hip": f"{side}_up_leg",
            f"{side}_knee": f"{side}_leg",
            f"{side}_ankle": f"{side}_foot",
            f"{side}_foot": f"{side}_toe_base",  # the ball of the foot
            f"{side}_shoulder": f"{side}_arm",
            f"{side}_elbow": f"{side}_fore_arm",
            f"{side}_wrist": f"{side}_hand",
            f"{side}_hand": f"{side}_wrist_end",  # 10-14 cm past the wrist
        }
    recipes = _h36m_recipes("hips", "spine1", "neck", "head", limbs)
    return KeypointLayout("h36m32", H36M32_NAMES, recipes)


def _ours() -> KeypointLayout:
    return KeypointLayout(
        skeleton.SKELETON_NAME,
        skeleton.JOINT_NAMES,
        {n: ((n, 1.0),) for n in skeleton.JOINT_NAMES},
    )


LAYOUTS: dict[str, KeypointLayout] = {
    layout.name: layout for layout in (_ours(), _blazepose(), _coco(), _halpe(), _h36m(), _h36m32())
}


def get_layout(name: str) -> KeypointLayout:
    """The registered layout ``name``; an unknown name is a ``KeyError`` listing the known."""
    try:
        return LAYOUTS[name]
    except KeyError:
        raise KeyError(
            f"unknown keypoint layout '{name}' (known: {', '.join(sorted(LAYOUTS))})"
        ) from None
