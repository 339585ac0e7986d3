"""The static camera: OpenCV projection, look-at placement, heading conventions."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from physmotion.cameras.camera import (
    camera_from_config,
    camera_to_world,
    camera_to_world_direction,
    forward_from_yaw,
    in_image,
    look_at_camera,
    mean_heading_yaw,
    project,
    world_to_camera,
    world_to_camera_direction,
    yaw_from_forward,
)
from physmotion.errors import InputError

TARGET = np.array([0.3, -1.2, 0.95])


def _yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """(w, x, y, z) rotations about +z, written out independently of physmotion.body.rotations."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=-1)


@pytest.mark.parametrize(
    ("yaw", "azimuth", "distance", "height"),
    [(0.0, 0.0, 4.5, 1.5), (0.7, 30.0, 4.0, 1.2), (-2.5, 200.0, 5.0, 2.0)],
)
def test_projection_matches_opencv(yaw, azimuth, distance, height):
    cam = look_at_camera(TARGET, yaw, distance, height, azimuth, 1150.0, (1000, 1000))
    rng = np.random.default_rng(1)
    pts = TARGET + rng.uniform(-1.0, 1.0, size=(200, 3))
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(pts, rvec, cam.t, cam.K, np.zeros(5))
    np.testing.assert_allclose(project(pts, cam), ref[:, 0], atol=1e-6)


@pytest.mark.parametrize(("yaw", "azimuth"), [(0.0, 0.0), (1.1, -45.0), (3.0, 90.0)])
def test_camera_looks_at_target_from_distance_and_height(yaw, azimuth):
    cam = look_at_camera(TARGET, yaw, 4.5, 1.5, azimuth, 1150.0, (1000, 800))
    # The target projects to the principal point, in front of the camera.
    np.testing.assert_allclose(project(TARGET, cam), [499.5, 399.5], atol=1e-9)
    assert world_to_camera(TARGET, cam)[2] > 0
    # Placement: horizontal distance, height above the ground.
    c = cam.center
    assert math.hypot(c[0] - TARGET[0], c[1] - TARGET[1]) == pytest.approx(4.5)
    assert c[2] == pytest.approx(1.5)
    # A proper rotation, no roll: image rows stay horizontal, y points down.
    np.testing.assert_allclose(cam.R @ cam.R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(cam.R) == pytest.approx(1.0)
    assert cam.R[0, 2] == pytest.approx(0.0, abs=1e-12)
    assert project(TARGET + np.array([0, 0, 0.5]), cam)[1] < 399.5


def test_azimuth_zero_is_in_front_of_the_subject():
    # Heading 0 faces -y: the camera stands on the -y side and sees the person's left (+x)
    # on the right of the image.
    cam = look_at_camera(TARGET, 0.0, 4.5, 1.5, 0.0, 1150.0, (1000, 1000))
    assert cam.center[1] == pytest.approx(TARGET[1] - 4.5)
    assert project(TARGET + np.array([0.4, 0, 0]), cam)[0] > 499.5
    # Azimuth 90: on the subject's left (+x for heading 0); 180: behind (+y).
    left = look_at_camera(TARGET, 0.0, 4.5, 1.5, 90.0, 1150.0, (1000, 1000))
    assert left.center[0] == pytest.approx(TARGET[0] + 4.5)
    back = look_at_camera(TARGET, 0.0, 4.5, 1.5, 180.0, 1150.0, (1000, 1000))
    assert back.center[1] == pytest.approx(TARGET[1] + 4.5)
    # A subject turned by yaw has the camera turned with it.
    turned = look_at_camera(TARGET, math.pi / 2, 4.5, 1.5, 0.0, 1150.0, (1000, 1000))
    np.testing.assert_allclose(turned.center[:2], TARGET[:2] + 4.5 * np.array([1.0, 0.0]))


def test_frame_conversions_round_trip():
    cam = look_at_camera(TARGET, 0.4, 4.5, 1.5, 20.0, 1150.0, (1000, 1000))
    p = np.random.default_rng(2).normal(size=(7, 3))
    np.testing.assert_allclose(camera_to_world(world_to_camera(p, cam), cam), p, atol=1e-12)
    v = world_to_camera_direction(p, cam)
    np.testing.assert_allclose(v, p @ cam.R.T)
    np.testing.assert_allclose(camera_to_world_direction(v, cam), p, atol=1e-12)
    # Offsets transform like directions (no translation).
    np.testing.assert_allclose(
        world_to_camera(p[1:], cam) - world_to_camera(p[:1], cam), v[1:] - v[:1], atol=1e-12
    )


def test_in_image_uses_pixel_extent():
    cam = look_at_camera(TARGET, 0.0, 4.5, 1.5, 0.0, 1150.0, (100, 50))
    px = np.array([[-0.5, 0.0], [99.5, 49.5], [-0.51, 10.0], [10.0, 49.6], [np.nan, 1.0]])
    assert in_image(px, cam).tolist() == [True, True, False, False, False]


def test_heading_conventions():
    for yaw in (0.0, 0.8, -2.0, 3.0):
        f = forward_from_yaw(yaw)
        # Rotating the rest forward (0, -1, 0) about +z by yaw, written out.
        np.testing.assert_allclose(f, [math.sin(yaw), -math.cos(yaw), 0.0], atol=1e-12)
        assert yaw_from_forward(f) == pytest.approx(yaw)
    yaws = np.array([0.5, 0.6, 0.7])
    assert mean_heading_yaw(_yaw_quat(yaws)) == pytest.approx(0.6, abs=1e-3)
    # Circular mean across the +-pi seam.
    assert abs(mean_heading_yaw(_yaw_quat(np.array([3.1, -3.1])))) == pytest.approx(math.pi)


def test_camera_from_config():
    n = 20
    root = np.tile(TARGET, (n, 1)) + np.linspace(0, 1, n)[:, None] * [0.0, -1.0, 0.0]
    cam = camera_from_config(root, _yaw_quat(np.zeros(n)), {"distance_m": 4.0})
    target = root.mean(axis=0)
    np.testing.assert_allclose(project(target, cam), [499.5, 499.5], atol=1e-9)
    assert cam.center[1] == pytest.approx(target[1] - 4.0)
    assert cam.K[0, 0] == 1150.0 and cam.image_size == (1000, 1000)
    with pytest.raises(InputError, match="focal"):
        camera_from_config(root, _yaw_quat(np.zeros(n)), {"focal": 1000})
    with pytest.raises(InputError, match="distance_m"):
        camera_from_config(root, _yaw_quat(np.zeros(n)), {"distance_m": 0})


def test_a_camera_without_a_calibrated_lens_has_no_distortion():
    cam = look_at_camera(np.zeros(3), distance_m=4.0, focal_px=1000.0, image_size=(800, 600))
    pts = np.array([[0.1, 0.2, 1.0], [-0.3, 0.1, 0.4]])
    np.testing.assert_allclose(cam.distort(pts), project(pts, cam), atol=1e-9)
    pix = np.array([[10.0, 20.0], [np.nan, 3.0]])
    np.testing.assert_array_equal(cam.undistort(pix), pix)
    np.testing.assert_array_equal(cam.distortion, np.zeros(4))
