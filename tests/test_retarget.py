"""Retargeting: joint maps against the bundled files, error bounds, bone directions, twist."""

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import bundled_skeleton_options
from scipy.spatial.transform import Rotation

from physmotion.body import contacts, skeleton
from physmotion.body.rotations import quat_identity
from physmotion.datasets.retarget import (
    JOINT_MAPS,
    RetargetOptions,
    axis_conversion,
    resolve_joint_map,
    retarget,
)
from physmotion.errors import InputError
from physmotion.io.bvh import read_bvh

RES = Path(__file__).resolve().parents[1] / "resources" / "cmu"
FILES = {
    "daz": RES / "daz_retarget_24fps" / "16_15.bvh.gz",
    "cmu_mb": RES / "mb_120fps" / "09_11.bvh.gz",
    "cmu_max": RES / "max_120fps" / "131_01.bvh.gz",
}
OPTIONS = bundled_skeleton_options()
INGEST = {"ball_foot_offset": {"forward_m": 0.13, "down_m": 0.05}}


@pytest.fixture(scope="module")
def bvhs():
    return {k: read_bvh(p) for k, p in FILES.items()}


@pytest.fixture(scope="module")
def results(bvhs):
    return {
        k: retarget(b, RetargetOptions.from_config(OPTIONS[k], INGEST)) for k, b in bvhs.items()
    }


def test_maps_cover_the_canonical_joints_and_the_files(bvhs):
    for kind, jm in JOINT_MAPS.items():
        assert set(jm) == set(skeleton.JOINT_NAMES), kind
        points = resolve_joint_map(bvhs[kind], RetargetOptions.from_config(OPTIONS[kind]))
        assert len(points) == skeleton.NUM_JOINTS


def test_axis_conversion_is_a_proper_rotation():
    c = axis_conversion("y")
    np.testing.assert_allclose(c @ c.T, np.eye(3))
    assert np.isclose(np.linalg.det(c), 1.0)
    np.testing.assert_array_equal(c @ [0, 1, 0], [0, 0, 1])  # up -> +z
    np.testing.assert_array_equal(c @ [0, 0, 1], [0, -1, 0])  # BVH facing +z -> -y
    np.testing.assert_array_equal(c @ [1, 0, 0], [1, 0, 0])  # left stays +x
    np.testing.assert_array_equal(axis_conversion("z"), np.eye(3))


@pytest.mark.parametrize("kind", list(FILES))
def test_retargeting_error_and_bones_plausible(results, kind):
    r = results[kind]
    # GT = FK of the subject skeleton; mapped source positions are approximated within a few cm.
    err = np.linalg.norm(r.joints - r.source_joints, axis=-1)
    np.testing.assert_allclose(err.mean(axis=0), r.error_per_joint, rtol=1e-9)
    assert r.error_mean_m < 0.025, (kind, r.error_mean_m)
    assert r.error_per_joint.max() < 0.04, (kind, r.worst_joint)
    assert r.error_per_joint[0] < 1e-9  # the pelvis is the root position itself
    # Bone lengths: every bone a few cm to 60 cm, left/right within 12% (but the CMU hand
    # bones, the end of the fingers bone, differ by up to 30% between sides).
    bl = r.bone_lengths
    assert bl.min() > 0.02 and bl.max() < 0.6, bl
    mirror = np.array(skeleton.MIRROR[1:]) - 1
    tolerance = np.full(23, 0.12)
    tolerance[[21, 22]] = 0.3
    assert np.all(np.abs(bl - bl[mirror]) <= tolerance * bl), bl
    # Head joint of the rest pose 1.3-1.8 m above the soles (statures ~1.5-1.9 m).
    off = skeleton.rest_offsets(bl)
    pos = np.zeros((24, 3))
    for j in range(1, 24):
        pos[j] = pos[skeleton.PARENTS[j]] + off[j]
    cp = contacts.contact_points(
        torch.as_tensor(pos[None]), quat_identity(1, 24), torch.as_tensor(bl)
    )[0].numpy()
    assert 1.3 < pos[15, 2] - cp[:, 2].min() < 1.8


@pytest.mark.parametrize("kind", list(FILES))
def test_single_child_bones_follow_the_source_exactly(results, kind):
    r = results[kind]
    for j in range(skeleton.NUM_JOINTS):
        kids = skeleton.children(j)
        if len(kids) != 1:
            continue
        c = kids[0]
        fk = r.joints[:, c] - r.joints[:, j]
        src = r.source_joints[:, c] - r.source_joints[:, j]
        fk_dir = fk / np.linalg.norm(fk, axis=-1, keepdims=True)
        src_dir = src / np.linalg.norm(src, axis=-1, keepdims=True)
        np.testing.assert_allclose(fk_dir, src_dir, atol=1e-6, err_msg=skeleton.JOINT_NAMES[c])
    # Limb bones are rigid in the source: their lengths are the source distances in every frame.
    for name in ("left_knee", "left_ankle", "right_elbow", "right_wrist"):
        c = skeleton.JOINT_NAMES.index(name)
        p = skeleton.PARENTS[c]
        d = np.linalg.norm(r.source_joints[:, c] - r.source_joints[:, p], axis=-1)
        np.testing.assert_allclose(d, r.bone_lengths[c - 1], atol=1e-6)


def test_world_frame_semantics_on_the_daz_tpose(bvhs):
    # Keep frame 0 (the synthetic T-pose): person's left is +x, up is +z, facing -y.
    opts = dict(OPTIONS["daz"], drop_first_frame=False)
    r = retarget(bvhs["daz"], RetargetOptions.from_config(opts, INGEST))
    s = r.source_joints[0]
    name = skeleton.JOINT_NAMES.index
    assert s[name("left_wrist"), 0] > 0.5 and s[name("right_wrist"), 0] < -0.5
    assert s[name("head"), 2] - s[name("pelvis"), 2] > 0.4
    # Ball of the foot: the configured 13 cm forward (-y) and 5 cm down from the ankle.
    for side in ("left", "right"):
        np.testing.assert_allclose(
            s[name(f"{side}_foot")] - s[name(f"{side}_ankle")], [0.0, -0.13, -0.05], atol=1e-3
        )
    # Pelvis rule: 58% of the way from the root `hip` to `abdomen` (read from the file).
    b = bvhs["daz"]
    hip = b.frames[0, :3]
    abdomen_off = b.offsets[b.joint_index("abdomen")]
    c = axis_conversion("y")
    np.testing.assert_allclose(s[0], c @ (hip + 0.58 * abdomen_off) * 0.01, atol=1e-3)


def test_source_twist_is_kept(bvhs):
    """A twist of the source forearm about its own bone turns our elbow by the same angle
    about the canonical forearm direction, and moves no joint above the wrist."""
    b = bvhs["cmu_mb"]
    twisted = copy.deepcopy(b)
    j = b.joint_index("RightForeArm")
    axis = b.offsets[b.joint_index("RightHand")]
    axis = axis / np.linalg.norm(axis)
    start = int(b.channel_start[j])
    assert b.channels[j] == ["Zrotation", "Yrotation", "Xrotation"]
    angle = 0.7
    local = Rotation.from_euler("ZYX", b.frames[:, start : start + 3], degrees=True)
    new = local * Rotation.from_rotvec(angle * axis)
    twisted.frames[:, start : start + 3] = new.as_euler("ZYX", degrees=True)

    opts = RetargetOptions.from_config(OPTIONS["cmu_mb"], INGEST)
    r0, r1 = retarget(b, opts), retarget(twisted, opts)
    elbow = skeleton.JOINT_NAMES.index("right_elbow")
    wrist = skeleton.JOINT_NAMES.index("right_wrist")
    unmoved = [k for k in range(24) if k not in (wrist + 2,)]  # right_hand (23) may move
    np.testing.assert_allclose(r1.joints[:, unmoved], r0.joints[:, unmoved], atol=1e-9)
    q0 = r0.global_quat[:, elbow][:, [1, 2, 3, 0]]
    q1 = r1.global_quat[:, elbow][:, [1, 2, 3, 0]]
    rel = (Rotation.from_quat(q0).inv() * Rotation.from_quat(q1)).as_rotvec()
    expect = angle * skeleton.REST_DIRECTIONS[wrist - 1]
    np.testing.assert_allclose(rel, np.broadcast_to(expect, rel.shape), atol=1e-6)


def test_map_naming_a_missing_joint(bvhs):
    jm = dict(JOINT_MAPS["cmu_mb"], left_knee="LeftKneeCap")
    opts = RetargetOptions.from_config({"joint_map": jm, "name": "mymap", "length_unit_m": 0.05})
    with pytest.raises(
        InputError,
        match=r"09_11\.bvh\.gz: joint map 'mymap' maps left_knee "
        r"to source joint 'LeftKneeCap', which the file does not have",
    ):
        retarget(bvhs["cmu_mb"], opts)


def test_map_errors():
    with pytest.raises(InputError, match="joint_map 'nope' is not a built-in map"):
        RetargetOptions.from_config({"joint_map": "nope"})
    jm = {k: v for k, v in JOINT_MAPS["daz"].items() if k != "head"}
    b = read_bvh(FILES["daz"])
    with pytest.raises(InputError, match=r"no entry for canonical joint.*head"):
        retarget(b, RetargetOptions.from_config({"joint_map": jm}))
    with pytest.raises(InputError, match="up_axis must be 'y' or 'z'"):
        RetargetOptions.from_config({"joint_map": "daz", "up_axis": "x"})


def test_too_few_frames(tmp_path, bvhs):
    b = bvhs["daz"].drop_frames(bvhs["daz"].n_frames - 2)  # two frames left, one after the drop
    with pytest.raises(InputError, match=r"1 usable frame.*at least 2"):
        retarget(b, RetargetOptions.from_config(OPTIONS["daz"]))
