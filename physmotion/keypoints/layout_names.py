"""A file's keypoint names -> a registered layout (:mod:`physmotion.keypoints.layouts`): the
columns of each layout keypoint (:func:`match_keypoint_names`) and, where a file names its
keypoints but not its layout (a TRC's markers, a detector's JSON), the layout they fit best
(:func:`guess_layout`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from physmotion.body import skeleton
from physmotion.errors import InputError
from physmotion.keypoints.layouts import LAYOUTS, KeypointLayout, Recipe, get_layout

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
