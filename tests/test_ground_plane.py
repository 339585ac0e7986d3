"""Camera pose relative to the floor from monocular detections: synthetic, noise-free views."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import bundled_skeleton_options, default_config

from physmotion.body import skeleton
from physmotion.body.kinematics import forward_kinematics_np
from physmotion.body.rotations import quat_from_yaw
from physmotion.cameras.camera import (
    Camera,
    camera_to_world,
    look_at_camera,
    mean_heading_yaw,
    project,
    world_to_camera,
    world_to_camera_direction,
)
from physmotion.cameras.ground_plane import (
    FOOT_CLEARANCE_M,
    FOOT_JOINTS,
    camera_from_floor,
    camera_tilt,
    estimate_camera_pose,
)
from physmotion.datasets.ingest import ingest_sequence
from physmotion.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
TURNING_WALK = ROOT / "resources" / "cmu" / "daz_retarget_24fps" / "16_17.bvh.gz"
#: what noise-free input declares about its noise (the defaults describe a BlazePose detector)
EXACT = {"point_noise_m": 1e-3, "depth_noise_fraction": 0.0}


def _stepping_motion() -> np.ndarray:
    """(T, 24, 3) the template body in its rest pose standing on five spots of the floor in
    turn (feet flat: soles at z = 0), turning between them; 50 fps."""
    spots = np.array([[0.0, 0.0], [1.2, 0.4], [0.6, 1.5], [-0.8, 1.1], [-1.0, -0.2]])
    yaws = np.array([0.0, 0.8, 2.0, -2.6, -1.2])
    hold, move = 16, 6
    pos, yaw = [], []
    for k in range(len(spots)):
        pos += [spots[k]] * hold
        yaw += [yaws[k]] * hold
        if k + 1 < len(spots):
            f = np.linspace(0.0, 1.0, move + 2)[1:-1, None]
            pos += list((1 - f) * spots[k] + f * spots[k + 1])
            yaw += list((1 - f[:, 0]) * yaws[k] + f[:, 0] * yaws[k + 1])
    T = len(pos)
    root_quat = quat_from_yaw(torch.as_tensor(np.array(yaw))).numpy()
    local = np.tile([1.0, 0.0, 0.0, 0.0], (T, skeleton.NUM_BONES, 1))
    lengths = skeleton.TEMPLATE_BONE_LENGTHS
    joints, _ = forward_kinematics_np(np.zeros((T, 3)), root_quat, local, lengths)
    ankle = joints[0, skeleton.JOINT_NAMES.index("left_ankle"), 2]
    shift = np.concatenate([np.array(pos), np.full((T, 1), FOOT_CLEARANCE_M[0] - ankle)], 1)
    return joints + shift[:, None, :]


def _rolled(cam: Camera, roll_deg: float) -> Camera:
    """``cam`` turned about its optical axis by ``roll_deg``."""
    a = math.radians(roll_deg)
    rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0, 0, 1]])
    return Camera(K=cam.K, R=rz @ cam.R, t=rz @ cam.t, image_size=cam.image_size)


def _detections(joints: np.ndarray, cam: Camera):
    k2 = project(joints, cam)
    k3 = world_to_camera_direction(joints - joints[:, :1], cam)
    return k2, k3, np.ones(joints.shape[:2])


def _check_estimate(est: Camera, diag: dict, cam: Camera, joints: np.ndarray, h_tol, deg_tol):
    pitch, roll = camera_tilt(cam.R[:, 2])
    assert diag["camera_height_m"] == pytest.approx(cam.center[2], abs=h_tol)
    assert diag["pitch_deg"] == pytest.approx(pitch, abs=deg_tol)
    assert diag["roll_deg"] == pytest.approx(roll, abs=deg_tol)
    # the estimated world differs from the true one by a turn about z and a floor shift only:
    # heights are preserved
    in_est = camera_to_world(world_to_camera(joints, cam), est)
    h_scale = h_tol + math.radians(deg_tol) * 8.0  # a tilt error grows with distance
    np.testing.assert_allclose(in_est[..., 2], joints[..., 2], atol=h_scale)
    # world frame rules: camera above the origin, world x = camera x on the floor
    np.testing.assert_allclose(est.center[:2], 0.0, atol=1e-9)
    np.testing.assert_allclose(est.R @ est.R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(est.R) == pytest.approx(1.0)
    n = est.R[:, 2]
    x_expected = np.array([1.0, 0.0, 0.0]) - n[0] * n
    np.testing.assert_allclose(est.R[:, 0], x_expected / np.linalg.norm(x_expected), atol=1e-12)


@pytest.mark.parametrize(
    ("azimuth", "distance", "height", "roll"),
    [(20.0, 4.5, 1.5, 0.0), (100.0, 3.5, 2.4, 7.0), (-150.0, 5.5, 1.0, -12.0)],
)
def test_noise_free_stepping_is_recovered_exactly(azimuth, distance, height, roll):
    joints = _stepping_motion()
    cam = look_at_camera(joints[:, 0].mean(0), 0.0, distance, height, azimuth, 1100.0, (1000, 1000))
    cam = _rolled(cam, roll)
    k2, k3, conf = _detections(joints, cam)
    est, diag = estimate_camera_pose(k2, k3, conf, cam.K, cam.image_size, fps=50.0, **EXACT)
    _check_estimate(est, diag, cam, joints, h_tol=1e-4, deg_tol=1e-3)
    assert diag["frames_used"] == joints.shape[0]
    # with the default (BlazePose-class) noise model the balance prior pulls a little
    est, diag = estimate_camera_pose(k2, k3, conf, cam.K, cam.image_size, fps=50.0)
    _check_estimate(est, diag, cam, joints, h_tol=0.03, deg_tol=0.6)


def test_mocap_turning_walk_is_recovered_within_a_centimetre():
    opts = dict(bundled_skeleton_options()["daz"], name="daz")
    motion = ingest_sequence(TURNING_WALK, opts, default_config()["ingest"], 50.0)
    joints = motion["joints"]
    heading = mean_heading_yaw(motion["root_quat"])
    cam = look_at_camera(joints[:, 0].mean(0), heading, 5.0, 1.5, 45.0, 1150.0, (1000, 1000))
    k2, k3, conf = _detections(joints, cam)
    est, diag = estimate_camera_pose(k2, k3, conf, cam.K, cam.image_size, fps=50.0, **EXACT)
    # mocap feet are not flat boxes: their stance heights scatter by about a centimetre
    _check_estimate(est, diag, cam, joints, h_tol=0.01, deg_tol=0.3)


def test_camera_tilt_signs():
    target = np.array([0.0, 0.0, 1.0])
    cam = look_at_camera(target, 0.0, 4.0, 3.0, 0.0, 1000.0, (800, 800))
    pitch, roll = camera_tilt(cam.R[:, 2])
    assert pitch == pytest.approx(math.degrees(math.atan2(2.0, 4.0)))
    assert roll == pytest.approx(0.0, abs=1e-9)
    # the camera turned counter-clockwise (seen from behind it): the world's up leans right
    _, roll = camera_tilt(_rolled(cam, 10.0).R[:, 2])
    assert roll == pytest.approx(10.0)


def test_camera_from_floor_puts_the_floor_at_zero():
    up = np.array([0.1, -0.9, -0.4])
    cam = camera_from_floor(up, 1.7, np.eye(3), (10, 10))
    floor_point_cam = np.array([0.3, 0.0, 2.0])
    floor_point_cam -= (floor_point_cam @ up / (up @ up) + 1.7 / np.linalg.norm(up)) * up
    assert camera_to_world(floor_point_cam, cam)[2] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(cam.center, [0.0, 0.0, 1.7], atol=1e-12)


def test_no_confident_foot_is_an_input_error():
    joints = _stepping_motion()[:20]
    cam = look_at_camera(joints[:, 0].mean(0), 0.0, 4.0, 1.5, 0.0, 1100.0, (1000, 1000))
    k2, k3, conf = _detections(joints, cam)
    conf[:, list(FOOT_JOINTS)] = 0.1
    with pytest.raises(InputError, match="no foot keypoint"):
        estimate_camera_pose(k2, k3, conf, cam.K, cam.image_size)
    with pytest.raises(InputError, match="keypoints3d"):
        estimate_camera_pose(k2, k3[:, :17], conf, cam.K, cam.image_size)
    with pytest.raises(InputError, match="unknown option"):
        estimate_camera_pose(k2, k3, conf, cam.K, cam.image_size, stance_margin=0.1)
