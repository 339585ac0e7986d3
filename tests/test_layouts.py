"""Keypoint layouts: the mapping of each detector layout to our 24 joints."""

import numpy as np
import pytest

from physmotion.body import skeleton
from physmotion.errors import InputError
from physmotion.keypoints.layout_names import guess_layout, match_keypoint_names
from physmotion.keypoints.layouts import DERIVED_CONFIDENCE, LAYOUTS, get_layout, to_canonical

J = skeleton.JOINT_NAMES.index


def _rest_joints():
    offsets = skeleton.rest_offsets(skeleton.TEMPLATE_BONE_LENGTHS)
    joints = np.zeros((skeleton.NUM_JOINTS, 3))
    for j in range(1, skeleton.NUM_JOINTS):
        joints[j] = joints[skeleton.PARENTS[j]] + offsets[j]
    return joints


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_mirror_swaps_left_and_right_names(name):
    layout = LAYOUTS[name]
    mirror = np.array(layout.mirror)
    assert sorted(mirror.tolist()) == list(range(layout.num_keypoints))
    assert (mirror[mirror] == np.arange(layout.num_keypoints)).all()
    for i, n in enumerate(layout.names):
        other = layout.names[mirror[i]]
        if "left" in n:
            assert other == n.replace("left", "right")
        elif "right" in n:
            assert other == n.replace("right", "left")
        else:
            assert other == n


@pytest.mark.parametrize("name", sorted(LAYOUTS))
def test_weights_sum_to_one_and_name_real_keypoints(name):
    W, present = LAYOUTS[name].mapping_matrix()
    np.testing.assert_allclose(W[present].sum(axis=1), 1.0, atol=1e-12)
    assert not W[~present].any()


def test_our_layout_is_the_identity():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(5, 24, 3))
    conf = rng.uniform(size=(5, 24))
    out, c = to_canonical(pts, conf, get_layout(skeleton.SKELETON_NAME))
    np.testing.assert_array_equal(out, pts)
    np.testing.assert_array_equal(c, conf)


def _blazepose_from_rest(rest):
    """BlazePose keypoints placed on our rest skeleton: limbs on our joints, ears either side of
    the head, heel and toe tip on the line through the ball of the foot."""
    layout = get_layout("blazepose33")
    pts = np.full((layout.num_keypoints, 3), np.nan)
    for side in ("left", "right"):
        for part in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist"):
            pts[layout.index(f"{side}_{part}")] = rest[J(f"{side}_{part}")]
        sign = 1.0 if side == "left" else -1.0
        pts[layout.index(f"{side}_ear")] = rest[J("head")] + [sign * 0.07, 0.0, 0.0]
        ball = rest[J(f"{side}_foot")]
        heel = ball + np.array([0.0, 0.14, 0.0])
        pts[layout.index(f"{side}_heel")] = heel
        # the ball at 0.7 of the way from heel to toe tip
        pts[layout.index(f"{side}_foot_index")] = heel + (ball - heel) / 0.7
        pts[layout.index(f"{side}_index")] = rest[J(f"{side}_hand")] + [0.0, 0.02, 0.0]
        pts[layout.index(f"{side}_pinky")] = rest[J(f"{side}_hand")] - [0.0, 0.02, 0.0]
    return pts


def test_blazepose_on_our_rest_skeleton_gives_our_joints():
    """Every canonical joint, direct or derived, lands where our rest skeleton has it (the
    torso joints to within what our slightly curved spine is off the hip-shoulder line)."""
    rest = _rest_joints()
    pts = _blazepose_from_rest(rest)
    conf = np.where(np.isfinite(pts).all(-1), 0.9, 0.0)
    out, c = to_canonical(pts[None], conf[None], get_layout("blazepose33"))
    err = np.linalg.norm(out[0] - rest, axis=-1)
    limbs = [J(f"{s}_{p}") for s in ("left", "right") for p in ("hip", "knee", "ankle", "wrist")]
    assert err[limbs].max() < 1e-12
    for joint in ("left_foot", "right_foot", "left_hand", "right_hand", "head"):
        assert err[J(joint)] < 1e-12, joint
    # derived torso joints sit on the hip-shoulder line at our rest heights (< 3 cm off it)
    for joint in ("pelvis", "spine1", "spine2", "spine3", "neck"):
        assert err[J(joint)] < 0.03, (joint, err[J(joint)])
        assert abs(out[0, J(joint), 2] - rest[J(joint), 2]) < 1e-3, joint
    assert c[0, J("left_knee")] == pytest.approx(0.9)
    assert c[0, J("pelvis")] == pytest.approx(DERIVED_CONFIDENCE * 0.9)


def test_missing_joints_and_non_finite_sources():
    coco = get_layout("coco17")
    pts = np.random.default_rng(1).normal(size=(3, 17, 2))
    pts[1, coco.index("left_ankle")] = np.nan
    conf = np.full((3, 17), 0.8)
    out, c = to_canonical(pts, conf, coco)
    for joint in ("left_foot", "right_foot", "left_hand", "right_hand"):  # COCO has none
        assert np.isnan(out[:, J(joint)]).all() and (c[:, J(joint)] == 0).all()
    assert np.isnan(out[1, J("left_ankle")]).all() and c[1, J("left_ankle")] == 0
    assert np.isfinite(out[0, J("left_ankle")]).all() and c[0, J("left_ankle")] == 0.8
    # the pelvis is the mean-hip point pushed up the torso: finite, derived confidence
    assert np.isfinite(out[:, J("pelvis")]).all()
    np.testing.assert_allclose(c[:, J("pelvis")], DERIVED_CONFIDENCE * 0.8)


def test_wrong_shapes_and_unknown_layout():
    with pytest.raises(ValueError, match="33 keypoints"):
        to_canonical(np.zeros((2, 17, 2)), np.zeros((2, 17)), get_layout("blazepose33"))
    with pytest.raises(KeyError, match="known: "):
        get_layout("openpose25")


# Pose2Sim's marker names (its skeletons.py): HALPE_26 and COCO_17 as its TRC files list them.
POSE2SIM_HALPE26 = ["Hip", "RHip", "RKnee", "RAnkle", "RBigToe", "RSmallToe", "RHeel", "LHip",
                    "LKnee", "LAnkle", "LBigToe", "LSmallToe", "LHeel", "Neck", "Head", "Nose",
                    "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist"]  # fmt: skip
POSE2SIM_COCO17 = ["RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "Nose", "RShoulder",
                   "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist"]  # fmt: skip


def test_match_keypoint_names_reads_pose2sim_spelling():
    idx = match_keypoint_names("halpe26", POSE2SIM_HALPE26)
    halpe = get_layout("halpe26")
    expect = {"hip": 0, "right_hip": 1, "right_big_toe": 4, "right_small_toe": 5, "right_heel": 6,
              "left_hip": 7, "left_small_toe": 11, "neck": 13, "head": 14, "nose": 15,
              "right_shoulder": 16, "left_wrist": 21}  # fmt: skip
    for name, i in expect.items():
        assert idx[halpe.index(name)] == i, name
    # Pose2Sim's HALPE_26 has no eyes or ears
    for name in ("left_eye", "right_eye", "left_ear", "right_ear"):
        assert idx[halpe.index(name)] == -1
    assert (idx >= 0).sum() == 22


def test_match_keypoint_names_snake_case_mixed_case_and_first_duplicate():
    names = ["RIGHT_KNEE", "left hip", "Left_Hip", "lknee", "x"]
    idx = match_keypoint_names(get_layout("coco17"), names)
    coco = get_layout("coco17")
    assert idx[coco.index("right_knee")] == 0
    assert idx[coco.index("left_hip")] == 1  # the first of two names for it
    assert idx[coco.index("left_knee")] == 3
    assert (idx >= 0).sum() == 3
    # BlazePose's toe tip is Pose2Sim's BigToe; VideoPose3D's ankle is RFoot
    assert match_keypoint_names("blazepose33", ["LBigToe"])[
        get_layout("blazepose33").index("left_foot_index")] == 0  # fmt: skip
    assert match_keypoint_names("h36m17", ["a", "RFoot"])[
        get_layout("h36m17").index("right_ankle")] == 1  # fmt: skip


def test_keypoint_keys_are_unique_within_each_layout():
    from physmotion.keypoints.layout_names import _keypoint_keys

    for name, layout in LAYOUTS.items():
        seen: dict[str, str] = {}
        for keypoint in layout.names:
            for key in _keypoint_keys(name, keypoint):
                assert seen.setdefault(key, keypoint) == keypoint, (name, key)


# fmt: off
VIDEOPOSE3D_H36M17 = ["Hip", "RHip", "RKnee", "RFoot", "LHip", "LKnee", "LFoot", "Spine", "Thorax",
                      "Neck/Nose", "Head", "LShoulder", "LElbow", "LWrist", "RShoulder", "RElbow",
                      "RWrist"]
BLAZEPOSE_PART = ["nose", "left_eye_inner", "left_eye", "left_ear", "right_ear", "mouth_left",
                  "left_shoulder", "right_shoulder", *POSE2SIM_COCO17[:6], "left_heel",
                  "right_heel", "left_foot_index"]
# fmt: on


@pytest.mark.parametrize(
    ("names", "expected"),
    [
        (POSE2SIM_HALPE26, "halpe26"),
        (POSE2SIM_COCO17, "coco17"),  # also in HALPE and BlazePose: the smaller layout wins
        (list(skeleton.JOINT_NAMES), "physmotion24"),
        (VIDEOPOSE3D_H36M17, "h36m17"),
        (BLAZEPOSE_PART, "blazepose33"),
    ],
)
def test_guess_layout(names, expected):
    assert guess_layout(names).name == expected


def test_guess_layout_names_the_problem():
    with pytest.raises(InputError, match=r"LHip, RHip, marker1.*coco17.*LHip"):
        guess_layout(["LHip", "RHip", "marker1"])  # hips but too few joints
    with pytest.raises(InputError, match="both hips"):
        guess_layout([*POSE2SIM_COCO17[:2], *POSE2SIM_COCO17[4:]])  # no LHip: no pelvis
