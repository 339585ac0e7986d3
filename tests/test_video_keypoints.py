"""The keypoints stage on real video frames (BlazePose, the bundled Pose2Sim view cam03)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from physmotion.cameras.calibration import calibrated_camera
from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact
from physmotion.io.video import iter_frames
from physmotion.keypoints.video import make_video_keypoints_artifact, video_frame_count

ROOT = Path(__file__).resolve().parents[1]
VIDEO = ROOT / "resources" / "video" / "pose2sim_demo_singleperson_cam03.mp4"
CALIBRATION = ROOT / "resources" / "video" / "pose2sim_demo_singleperson_Calib_scene.toml"
DATASET = {"backend": "blazepose", "calibration": str(CALIBRATION), "focal_px": None}
EMPTY = (4, 5, 6)  # video frames with nobody in them


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """12 frames of cam03 at 60 fps, frames 4-6 replaced by a uniform grey (no person)."""
    path = tmp_path_factory.mktemp("video") / "clip.avi"
    writer = None
    for i, rgb in iter_frames(VIDEO, 20, 32):
        k = i - 20
        if writer is None:
            h, w = rgb.shape[:2]
            writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 60.0, (w, h))
        frame = np.full_like(rgb, 128) if k in EMPTY else rgb
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def test_frames_without_a_person_get_zero_confidence(clip, tmp_path):
    n = video_frame_count(clip, 50.0)
    assert n == 10  # 11/60 s at 50 fps: frames 0..9
    out = tmp_path / "keypoints.h5"
    make_video_keypoints_artifact(
        clip, out, {"video": {"repair_flips": True}}, DATASET, "int_cam03_img", 50.0, 0, n
    )
    art = Artifact(out)
    conf = art.read("confidence")
    k2 = art.read("keypoints2d")
    raw = art.read("video/confidence")
    assert (raw[list(EMPTY)] == 0).all() and (raw[[0, 1, 2, 3, 7, 8]].max(axis=1) > 0.5).all()
    # workflow frame k at k/50 s is interpolated from video frames floor(1.2 k) and the next
    pos = np.arange(n) / 50.0 * 60.0
    lo = np.floor(pos + 1e-9).astype(int)
    uses_next = pos - lo > 1e-9
    empty = np.isin(lo, EMPTY) | (uses_next & np.isin(lo + 1, EMPTY))
    touches_empty = np.isin(lo, EMPTY) | np.isin(lo + 1, EMPTY)
    assert (conf[empty] == 0).all()
    assert np.isnan(k2[empty]).all()
    good = ~touches_empty
    assert (conf[good].max(axis=1) > 0.5).all() and np.isfinite(k2[good][conf[good] > 0]).all()
    cam = calibrated_camera(CALIBRATION, "int_cam03_img")
    np.testing.assert_allclose(art.read("camera/R"), cam.R, atol=1e-12)
    np.testing.assert_allclose(art.read("camera/K"), cam.K, atol=1e-12)
    # the 3D keypoints are pelvis-relative
    k3 = art.read("keypoints3d")
    assert np.nanmax(np.abs(k3[good][:, 0])) < 1e-6


def test_wrong_camera_or_backend_is_a_clear_error(clip, tmp_path):
    out = tmp_path / "k.h5"
    with pytest.raises(InputError, match="no camera 'cam9'"):
        make_video_keypoints_artifact(clip, out, {}, DATASET, "cam9", 50.0, 0, 5)
    with pytest.raises(InputError, match="`camera` column"):
        make_video_keypoints_artifact(clip, out, {}, DATASET, "", 50.0, 0, 5)
    with pytest.raises(InputError, match="video keypoints backend"):
        make_video_keypoints_artifact(
            clip, out, {}, {**DATASET, "backend": "simulated"}, "int_cam03_img", 50.0, 0, 5
        )
    assert not out.exists()


def test_without_a_calibration_the_floor_is_estimated(clip, tmp_path):
    """No calibration: K from focal_px, the camera pose from the floor under the feet (cam03's
    calibrated camera is 2.02 m above the floor; the estimate's accuracy is measured in
    docs/video.md and tested on synthetic cases in tests/test_ground_plane.py); here, from 12
    frames: a proper rotation and a camera between 0.5 and 4 m above the floor."""
    out = tmp_path / "keypoints.h5"
    dataset = {"backend": "blazepose", "calibration": None, "focal_px": 1678.0}
    make_video_keypoints_artifact(clip, out, {}, dataset, "", 50.0, 0, 10)
    art = Artifact(out)
    R, t = art.read("camera/R"), art.read("camera/t")
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    centre = -R.T @ t
    assert 0.5 < centre[2] < 4.0
    assert art.read("camera/K")[0, 0] == pytest.approx(1678.0)
    assert art.config["ground_estimate"]["frames_used"] > 0
