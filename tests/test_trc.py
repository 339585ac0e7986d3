"""OpenSim TRC in (physmotion.io.trc, physmotion.datasets.trc) and the `trajectory` backend
(physmotion.keypoints.trajectory).

Hand-read values are from the bundled trial (resources/grf, a copy of shared/data/grf), checked
with ``sed -n 7p resources/grf/joints_smpl24.trc`` and ``head -3`` of the files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from physmotion.body import skeleton
from physmotion.body.ik import ik_from_trajectory
from physmotion.body.kinematics import forward_kinematics_np
from physmotion.body.rotations import quat_exp, quat_from_yaw
from physmotion.datasets.trc import fill_gaps, place_missing_leaves, retarget_trc, trc_joints
from physmotion.errors import InputError
from physmotion.fitting.losses import world_3d_loss
from physmotion.io.trc import read_trc, trc_frame_count, trc_units, write_trc

GRF = Path(__file__).resolve().parents[1] / "resources" / "grf"
JOINTS_TRC = GRF / "joints_smpl24.trc"
MARKERS_TRC = GRF / "motion_capture_walk.trc"


def test_header_and_values_read_by_hand():
    trc = read_trc(JOINTS_TRC)
    assert trc.data_rate == 100.0 and trc.units == "mm" and trc.n_frames == 238
    assert trc.marker_names[:3] == ("pelvis", "left_hip", "right_hip")
    assert trc.marker_names == skeleton.JOINT_NAMES
    np.testing.assert_allclose(trc.positions[0, 0], [-620.283, 1020.202, -259.396])
    np.testing.assert_allclose(trc.positions[1, 0], [-608.437, 1022.152, -260.048])
    np.testing.assert_allclose(trc.times[:2], [0.0, 0.01])
    assert trc_frame_count(JOINTS_TRC) == (238, 100.0) and trc_units(JOINTS_TRC) == "mm"
    markers = read_trc(MARKERS_TRC)
    assert len(markers.marker_names) == 41 and markers.marker_names[0] == "R.Shoulder"
    np.testing.assert_allclose(markers.positions[0, 0], [-652.630, 1529.542, -94.520])


def test_millimetres_y_up_become_metres_z_up():
    tj = trc_joints(JOINTS_TRC, {"up_axis": "y", "layout": "physmotion24"})
    # (x, y, z)_file mm -> (x, -z, y) m: pelvis of frame 1 by hand
    np.testing.assert_allclose(tj.joints[0, 0], [-0.620283, 0.259396, 1.020202])
    assert tj.unit_m == 0.001 and tj.rate == 100.0 and tj.observed.all()
    # a z-up file in metres is kept as it is
    tz = trc_joints(JOINTS_TRC, {"up_axis": "z", "length_unit_m": 1.0, "layout": "physmotion24"})
    np.testing.assert_allclose(tz.joints[0, 0], [-620.283, 1020.202, -259.396])


def _write(path: Path, names, positions, rate=100.0, units="mm") -> Path:
    write_trc(path, list(names), positions, rate, units)
    return path


def test_write_read_round_trip_keeps_gaps(tmp_path):
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(12, 3, 3)) * 1000
    pos[4:6, 1] = np.nan
    back = read_trc(_write(tmp_path / "a.trc", ["a", "b", "c"], pos, 60.0))
    np.testing.assert_array_equal(back.positions, pos)  # NaN in the same places
    np.testing.assert_allclose(back.times, np.arange(12) / 60.0)
    assert back.data_rate == 60.0


def test_short_gap_is_interpolated_and_long_gap_is_an_error():
    joints = np.cumsum(np.ones((30, 24, 3)), axis=0)  # linear in time
    holed = joints.copy()
    holed[10:13, 5] = np.nan  # 3 frames at 100 Hz = 0.03 s
    filled, n = fill_gaps(holed, 100.0, 0.1, "x.trc")
    np.testing.assert_allclose(filled, joints)
    assert n == 3
    holed[10:25, 7] = np.nan  # 0.15 s
    with pytest.raises(InputError, match=r"x.trc: joint left_ankle .*frames 11-25.*max_gap_s"):
        fill_gaps(holed, 100.0, 0.1, "x.trc")


def test_gaps_in_a_trc_file_are_filled_by_ingest_mapping(tmp_path):
    trc = read_trc(JOINTS_TRC)
    pos = trc.positions[:40].copy()
    pos[20:23, 4] = np.nan  # left_knee, 3 frames
    path = _write(tmp_path / "gap.trc", trc.marker_names, pos)
    ret, tj, info = retarget_trc(path, {"layout": "physmotion24"})
    assert info["filled_entries"] == 3 and not tj.observed[20:23, 4].any()
    assert np.isfinite(ret.source_joints).all()
    clean_path = _write(tmp_path / "clean.trc", trc.marker_names, trc.positions[:40])
    clean, _, _ = retarget_trc(clean_path, {})
    # the filled knee follows the motion: the fit to the skeleton is as good as without the gap
    assert abs(ret.error_per_joint[4] - clean.error_per_joint[4]) < 0.002


def test_unknown_marker_layout_is_a_clear_error(tmp_path):
    path = _write(tmp_path / "odd.trc", ["foo", "bar", "baz"], np.zeros((5, 3, 3)))
    with pytest.raises(InputError, match=r"odd\.trc"):
        trc_joints(path, {"layout": "auto"})
    with pytest.raises(InputError, match="layout"):
        trc_joints(path, {"layout": "no_such_layout"})


def test_malformed_files_name_the_line(tmp_path):
    good = JOINTS_TRC.read_text().splitlines()
    bad = tmp_path / "bad.trc"
    bad.write_text("\n".join([*good[:6], good[6].replace("-620", "abc", 1), *good[7:]]))
    lines = [i for i, line in enumerate(bad.read_text().splitlines(), 1) if "abc" in line]
    with pytest.raises(InputError, match=rf"bad.trc, line {lines[0]}: field 'abc"):
        read_trc(bad)
    bad.write_text("hello\n")
    with pytest.raises(InputError, match="5-line header"):
        read_trc(bad)
    bad.write_text("\n".join(good[:6]))
    with pytest.raises(InputError, match="no data rows"):
        read_trc(bad)


def _walk(frames: int = 60, fps: float = 100.0):
    """FK of a body walking along +x with swinging legs (a heading the rest pose lacks)."""
    time = np.arange(frames) / fps
    aa = np.zeros((frames, 23, 3))
    for side, sign in ((0, 1.0), (1, -1.0)):  # hips (bones 0, 1) swing about x
        aa[:, side, 0] = sign * 0.4 * np.sin(2 * np.pi * time)
    local = quat_exp(torch.as_tensor(aa)).numpy()
    yaw = np.full(frames, np.pi / 2)  # rest faces -y; turned to face +x
    root_quat = quat_from_yaw(torch.as_tensor(yaw)).numpy()
    root_pos = np.stack([1.2 * time, np.zeros(frames), np.full(frames, 0.95)], -1)
    bones = skeleton.TEMPLATE_BONE_LENGTHS * 1.05
    joints, _ = forward_kinematics_np(root_pos, root_quat, local, bones)
    return joints, bones


def test_missing_leaf_joints_are_placed_along_the_parent_and_heading():
    joints, bones = _walk()
    leaves = [skeleton.JOINT_NAMES.index(n) for n in ("left_foot", "right_hand", "head")]
    holed = joints.copy()
    holed[:, leaves] = np.nan
    placed, names = place_missing_leaves(holed, "coco.trc")
    assert sorted(names) == sorted(skeleton.JOINT_NAMES[j] for j in leaves)
    for j in leaves:
        p = skeleton.PARENTS[j]
        length = np.linalg.norm(placed[:, j] - placed[:, p], axis=-1)
        np.testing.assert_allclose(length, bones[j - 1], rtol=0.02)  # the body's size
        truth = joints[:, j] - joints[:, p]
        got = placed[:, j] - placed[:, p]
        cos = (truth * got).sum(-1) / np.linalg.norm(truth, axis=-1) / np.linalg.norm(got, axis=-1)
        assert cos.min() > 0.85, skeleton.JOINT_NAMES[j]  # roughly where the true leaf is
    holed[:, skeleton.JOINT_NAMES.index("left_knee")] = np.nan
    with pytest.raises(InputError, match="left_knee"):
        place_missing_leaves(holed, "coco.trc")


def test_world_3d_loss_zero_at_truth_grows_and_matches_finite_differences():
    joints, _ = _walk(10)
    truth = torch.as_tensor(joints)
    conf = torch.ones(10, 24)
    conf[:, 3] = 0.0
    target = truth.clone()
    target[:, 3] = torch.nan  # masked: no NaN reaches the loss
    assert float(world_3d_loss(truth, target, conf)) == 0.0
    x = (truth + 0.01).requires_grad_(True)
    loss = world_3d_loss(x, target, conf)
    # 23 counted keypoints, each off by 0.01 in 3 axes: 23 * 3e-4 per frame
    np.testing.assert_allclose(float(loss.detach()), 23 * 3 * 1e-4)
    (grad,) = torch.autograd.grad(loss, x)
    eps = 1e-6
    bumped = x.detach().clone()
    bumped[2, 5, 1] += eps
    fd = (float(world_3d_loss(bumped, target, conf)) - float(loss.detach())) / eps
    np.testing.assert_allclose(float(grad[2, 5, 1]), fd, rtol=1e-4)
    assert float(grad[:, 3].abs().sum()) == 0.0


def test_ik_from_an_exact_trajectory_recovers_the_motion():
    joints, bones = _walk()
    K = np.array([[1000.0, 0, 500], [0, 1000, 500], [0, 0, 1]])
    out = ik_from_trajectory(joints, np.ones((60, 24)), K, np.eye(3), np.array([0, 0, 4.0]))
    np.testing.assert_allclose(out["bone_lengths"], bones, rtol=1e-6)
    np.testing.assert_allclose(out["joints"], joints, atol=1e-6)
    np.testing.assert_allclose(out["root_cam"], joints[:, 0] + [0, 0, 4.0])


POSE2SIM_HALPE_MARKERS = (  # Pose2Sim's HALPE_26 TRC marker list: no eyes or ears
    "Hip", "RHip", "RKnee", "RAnkle", "RBigToe", "RSmallToe", "RHeel", "LHip", "LKnee",
    "LAnkle", "LBigToe", "LSmallToe", "LHeel", "Neck", "Head", "Nose", "RShoulder", "RElbow",
    "RWrist", "LShoulder", "LElbow", "LWrist",
)  # fmt: skip


def test_a_pose2sim_halpe_trc_maps_by_name_with_head_fallback_and_placed_hands(tmp_path):
    trc = read_trc(JOINTS_TRC)
    j = {n: trc.positions[:60, i] for i, n in enumerate(trc.marker_names)}
    up = np.array([0.0, 1.0, 0.0])  # the file is y up, mm
    markers = {"Hip": 0.5 * (j["left_hip"] + j["right_hip"]), "Neck": j["neck"]}
    for side, s in (("left", "L"), ("right", "R")):
        for part in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist"):
            markers[s + part.capitalize()] = j[f"{side}_{part}"]
        foot, ankle = j[f"{side}_foot"], j[f"{side}_ankle"]
        markers[f"{s}BigToe"] = markers[f"{s}SmallToe"] = foot + 40.0 * (foot - ankle) / 150.0
        markers[f"{s}Heel"] = ankle - 0.35 * (foot - ankle) - 60.0 * up
    markers["Head"] = j["head"] + 100.0 * up
    markers["Nose"] = j["head"] - 100.0 * up
    names = list(POSE2SIM_HALPE_MARKERS)
    path = _write(tmp_path / "pose2sim.trc", names, np.stack([markers[n] for n in names], 1))
    ret, tj, info = retarget_trc(path, {"layout": "auto"})
    assert info["layout"] == "halpe26"
    assert sorted(info["placed_joints"]) == ["left_hand", "right_hand"]
    world = trc_joints(JOINTS_TRC, {"layout": "physmotion24"}).joints[:60]
    for name in ("left_knee", "right_wrist", "left_shoulder", "right_ankle"):
        k = skeleton.JOINT_NAMES.index(name)
        np.testing.assert_allclose(tj.joints[:, k], world[:, k], atol=1e-9)  # direct joints
    head = skeleton.JOINT_NAMES.index("head")
    np.testing.assert_allclose(tj.joints[:, head], world[:, head], atol=1e-9)  # nose/top mean
    assert np.isfinite(ret.joints).all()


def test_the_bundled_trial_ingests_with_forces_and_feeds_the_trajectory_backend(tmp_path):
    from physmotion.body.ik import make_ik_artifact
    from physmotion.datasets.ingest import sequence_frame_count, write_ingest_chunk
    from physmotion.io.artifacts import Artifact
    from physmotion.keypoints.trajectory import make_trajectory_keypoints_artifact
    from physmotion.workflow.dag import trc_options
    from tests.conftest import default_config

    cfg = default_config()
    options = trc_options({"format": "trc", "layout": "auto"}, str(JOINTS_TRC))
    assert options["length_unit_m"] == 0.001 and options["up_axis"] == "y"
    n = sequence_frame_count(JOINTS_TRC, options, 50.0)
    assert n == 119  # 238 frames at 100 Hz: 2.37 s
    ingest = tmp_path / "ingest.h5"
    meta = {"dataset": "grf", "subject": "addbio", "sequence": "walk", "chunk": "c00"}
    attrs = write_ingest_chunk(
        ingest, JOINTS_TRC, options, cfg["ingest"], 50.0, 0.0, 0, n, 50, meta,
        forces_path=GRF / "grf_walk.mot",
    )  # fmt: skip
    assert attrs["source_format"] == "trc" and attrs["trc_layout"] == "physmotion24"
    art = Artifact(ingest)
    force = art.read("grf/force")  # (T, 2, 3) N, left then right, z up
    assert force.shape == (n, 2, 3)
    # the right foot's vertical peak in the file is 943.4 N at 0.8315 s (awk); its 20 ms
    # frame mean, at frame 42 (0.84 s), is a little lower
    assert int(np.nanargmax(force[:, 1, 2])) == 42
    assert 900.0 < float(np.nanmax(force[:, 1, 2])) < 943.4
    # the vertical impulse over the frames (N s), against the file's right-foot total 944.37
    np.testing.assert_allclose(np.nansum(force[:, 1, 2]) / 50.0, 944.37, rtol=2e-3)
    # the trajectory backend: the TRC's points as world-frame 3D detections, and an IK on them
    keypoints = tmp_path / "keypoints.h5"
    det = make_trajectory_keypoints_artifact(ingest, keypoints, cfg["keypoints"], 50.0)
    np.testing.assert_allclose(det["trajectory3d"], art.read("source_joints"), atol=1e-6)
    assert np.isnan(det["keypoints2d"]).all() and (det["confidence"] == 1).all()
    ik = make_ik_artifact(keypoints, tmp_path / "ik.h5", cfg["ik"], 50.0)
    # the IK's rigid body reproduces the points about as well as the ingest's retargeting
    err = np.linalg.norm(ik["joints"] - art.read("source_joints"), axis=-1).mean()
    assert err < 1.5 * attrs["retarget_error_mm"] / 1000.0
