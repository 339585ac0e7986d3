"""Keypoint layouts: the mapping of each detector layout to our 24 joints."""

import numpy as np
import pytest

from physmotion import skeleton
from physmotion.layouts import DERIVED_CONFIDENCE, LAYOUTS, get_layout, to_canonical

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
