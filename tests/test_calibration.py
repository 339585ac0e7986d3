"""Pose2Sim calibration files: parsing, projection with distortion, undistortion, errors."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from physmotion.cameras.calibration import calibrated_camera, read_pose2sim_toml
from physmotion.cameras.camera import intrinsics
from physmotion.errors import InputError

CALIBRATION = (
    Path(__file__).resolve().parents[1]
    / "resources"
    / "video"
    / "pose2sim_demo_singleperson_Calib_scene.toml"
)


def test_reads_every_camera_and_projects_like_opencv():
    cams = read_pose2sim_toml(CALIBRATION)
    assert {"int_cam01_img", "int_cam02_img", "int_cam03_img", "int_cam04_img"} <= set(cams)
    cam = cams["int_cam02_img"]
    assert cam.image_size == (1088, 1920)
    # the scene frame is z-up with the floor at 0: every camera is above the floor
    for c in ("int_cam01_img", "int_cam02_img", "int_cam03_img"):
        assert cams[c].center[2] > 0.3
    pts = np.array([[-1.0, 0.0, 0.0], [-1.0, 0.0, 1.7], [-0.8, 0.3, 0.9]])
    rvec = np.array([1.3578601662680128, 1.5796573692170839, -1.1822007045082419])
    t = np.array([-0.16526980322189794, 0.8084087327474073, 3.2044946004620805])
    ref, _ = cv2.projectPoints(pts, rvec, t, cam.K, cam.distortion)
    np.testing.assert_allclose(cam.distort(pts), ref.reshape(-1, 2), atol=1e-9)
    # undistorting the distorted projection gives the pinhole projection
    pin = (cam.K @ (cam.R @ pts.T + t[:, None])).T
    pin = pin[:, :2] / pin[:, 2:]
    np.testing.assert_allclose(cam.undistort(cam.distort(pts)), pin, atol=1e-3)
    assert np.isnan(cam.undistort(np.array([[np.nan, 1.0]]))).all()


def test_errors_name_the_file_and_the_fix(tmp_path):
    with pytest.raises(InputError, match="calibration file not found"):
        read_pose2sim_toml(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[cam]\nname = 'c'\nsize = [10.0, 10.0]\nmatrix = [[1.0, 0.0]]\n")
    with pytest.raises(InputError, match=r"bad\.toml \[cam\]: `matrix` has shape"):
        read_pose2sim_toml(bad)
    broken = tmp_path / "broken.toml"
    broken.write_text("[cam\n")
    with pytest.raises(InputError, match="not a valid TOML"):
        read_pose2sim_toml(broken)
    with pytest.raises(InputError, match=r"no camera 'cam9'.*int_cam01_img"):
        calibrated_camera(CALIBRATION, "cam9")


def test_intrinsics_guess_the_focal_length_from_the_larger_side():
    K = intrinsics((1920, 1080))
    np.testing.assert_allclose(K, [[1920, 0, 959.5], [0, 1920, 539.5], [0, 0, 1]])
    K = intrinsics((640, 480), focal_px=500.0)
    np.testing.assert_allclose(K, [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]])
