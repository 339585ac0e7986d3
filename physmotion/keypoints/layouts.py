"""Keypoint layouts of pose detectors and their mapping to our 24 canonical joints.

One registry for every detector layout the project reads: ``physmotion24`` (our own joints,
what the simulator writes), ``blazepose33`` (MediaPipe BlazePose), ``coco17``, ``halpe26``
(as Pose2Sim writes it), ``h36m17`` (the 17 Human3.6M joints of most 3D lifters) and
``h36m32`` (the 32 joints of Human3.6M's motion capture, the ground truth of format ``h36m``).

A canonical joint is either *direct* (one detector keypoint names the same anatomical point)
or *derived*: a fixed weighted mean of detector keypoints (the pelvis as the mid-hip, the spine
joints on the hip-to-shoulder line, the hand as the mean of the knuckle keypoints). The weights
of the spine, neck and collar joints are read off our rest skeleton
(:mod:`physmotion.body.skeleton`),
so a derived joint sits where our body has it when the detector's keypoints sit where ours do.
A derived joint's confidence is the minimum of its sources' times ``DERIVED_CONFIDENCE``: the
fits trust a synthesised point less than a detected one. A canonical joint that a layout cannot
give (the feet of COCO-17) is NaN with confidence 0.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from physmotion.body import skeleton
from physmotion.errors import InputError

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


# Keypoint names as other tools write them. Pose2Sim (its skeletons.py, and so its TRC marker
# names and JSON outputs) spells our ``left_hip`` as ``LHip`` and ``right_big_toe`` as
# ``RBigToe``; OpenPose's mid-hip is ``CHip`` or ``MidHip``; VideoPose3D writes Human3.6M's
# ankle as ``RFoot`` and Pose2Sim BlazePose's toe tip as ``RBigToe``. A name matches a layout
# keypoint when its key (lower case, letters and digits only) equals one of the keypoint's keys:
# the name itself, its one-letter-side form (``left_`` -> ``l``) and the aliases below.
_ALIASES: dict[str, dict[str, tuple[str, ...]]] = {
    "*": {"hip": ("chip", "midhip")},
    "blazepose33": {"left_foot_index": ("left_big_toe",), "right_foot_index": ("right_big_toe",)},
    "h36m17": {"left_ankle": ("left_foot",), "right_ankle": ("right_foot",)},
}

MIN_GUESS_JOINTS = 12
"""guess_layout: the fewest of our 24 joints the matched names must give (and the pelvis)."""


def _name_key(name: str) -> str:
    return "".join(ch for ch in str(name).lower() if ch.isalnum())


def _keypoint_keys(layout_name: str, keypoint: str) -> set[str]:
    """Every key under which ``keypoint`` of layout ``layout_name`` is recognised."""
    names = [keypoint]
    for table in (_ALIASES["*"], _ALIASES.get(layout_name, {})):
        names += list(table.get(keypoint, ()))
    keys = set()
    for name in names:
        keys.add(_name_key(name))
        for side in ("left", "right"):
            if name.startswith(side + "_"):  # LHip, RBigToe: the side as one capital letter
                keys.add(side[0] + _name_key(name[len(side) :]))
    return keys


def match_keypoint_names(layout: KeypointLayout | str, names: Sequence[str]) -> np.ndarray:
    """Where each keypoint of ``layout`` is in ``names`` (a file's own keypoint list).

    Accepts our snake_case names (``left_hip``, ``right_big_toe``) and Pose2Sim's CamelCase
    spelling (``LHip``, ``RBigToe``, ``Nose``, ``Hip``, ``Neck``, ``Head``, ``LSmallToe``,
    ``RHeel``), case-insensitively and ignoring separators, plus the aliases of ``_ALIASES``.
    Where several names match one keypoint the first is taken.

    Returns:
        (K,) int: for each of the layout's keypoints, in its order, the index into ``names``,
        or -1 where ``names`` lacks it.
    """
    if isinstance(layout, str):
        layout = get_layout(layout)
    first: dict[str, int] = {}
    for i, name in enumerate(names):
        first.setdefault(_name_key(name), i)
    out = np.full(layout.num_keypoints, -1, dtype=np.int64)
    for k, keypoint in enumerate(layout.names):
        hits = [first[key] for key in _keypoint_keys(layout.name, keypoint) if key in first]
        if hits:
            out[k] = min(hits)
    return out


def available_joints(layout: KeypointLayout, present: np.ndarray) -> list[str]:
    """Our joints that ``layout`` gives when only the keypoints with ``present`` (K,) bool are
    there (a recipe needs all its sources)."""

    def gives(recipe: Recipe | None) -> bool:
        return recipe is not None and all(present[layout.index(k)] for k, _ in recipe)

    return [
        joint
        for joint in skeleton.JOINT_NAMES
        if gives(layout.recipes.get(joint)) or gives(layout.fallbacks.get(joint))
    ]


def guess_layout(names: Sequence[str]) -> KeypointLayout:
    """The registered layout that matches the most of ``names`` (a file that lists its keypoint
    names but not its layout: a TRC's markers, a detector's JSON).

    Ties go to the layout that gives more of our joints, then to the smaller layout (COCO-17's
    names are also in HALPE-26 and BlazePose-33). The match must give our pelvis (the hips) and
    at least :data:`MIN_GUESS_JOINTS` of our 24 joints; otherwise an ``InputError`` lists the
    names and the known layouts.
    """
    scored = []
    for order, layout in enumerate(LAYOUTS.values()):
        present = match_keypoint_names(layout, names) >= 0
        joints = available_joints(layout, present)
        scored.append((int(present.sum()), len(joints), -layout.num_keypoints, -order, layout))
    matched, n_joints, _, _, best = max(scored, key=lambda s: s[:4])
    if matched and "pelvis" in available_joints(best, match_keypoint_names(best, names) >= 0):
        if n_joints >= MIN_GUESS_JOINTS:
            return best
    known = "; ".join(f"{n} ({', '.join(lay.names[:4])}, ...)" for n, lay in LAYOUTS.items())
    raise InputError(
        f"keypoint names {', '.join(map(str, names)) or '(none)'}: no known keypoint layout "
        f"matches them (best: {best.name}, {matched} names matched, {n_joints} of our 24 joints; "
        f"needed: both hips and at least {MIN_GUESS_JOINTS} joints). Known layouts: {known}; "
        "names may be snake_case (left_hip) or Pose2Sim's CamelCase (LHip)"
    )


# ---------------------------------------------------------------------------------------------
# Joints a layout lacks, placed for a complete skeleton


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
