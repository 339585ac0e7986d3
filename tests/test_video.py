"""Video decoding and frame timing; clear errors on unusable files."""

import cv2
import numpy as np
import pytest

from physmotion.errors import InputError
from physmotion.io.video import iter_frames, probe_video


def _write_video(path, n, fps=25.0, size=(64, 48)):
    """An MJPG AVI whose frame i is a uniform grey of level 10 * i (lossy but close)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for i in range(n):
        writer.write(np.full((size[1], size[0], 3), 10 * i, dtype=np.uint8))
    writer.release()


def test_probe_and_frames_in_order(tmp_path):
    path = tmp_path / "grey.avi"
    _write_video(path, 12, fps=25.0)
    info = probe_video(path)
    assert (info.n_frames, info.width, info.height) == (12, 64, 48)
    assert info.fps == pytest.approx(25.0)
    np.testing.assert_allclose(info.frame_times(), np.arange(12) / 25.0)
    assert info.duration_s == pytest.approx(12 / 25.0)
    frames = list(iter_frames(path, start=3, stop=9))
    assert [i for i, _ in frames] == list(range(3, 9))
    levels = [float(img.mean()) for _, img in frames]
    np.testing.assert_allclose(levels, 10.0 * np.arange(3, 9), atol=3.0)
    assert frames[0][1].shape == (48, 64, 3) and frames[0][1].dtype == np.uint8


def test_missing_corrupt_and_truncated_videos(tmp_path):
    with pytest.raises(InputError, match=r"nothere\.mp4: video file not found"):
        probe_video(tmp_path / "nothere.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match=r"junk\.mp4"):
        probe_video(junk)
    with pytest.raises(InputError, match=r"junk\.mp4"):
        list(iter_frames(junk))
    short = tmp_path / "short.avi"
    _write_video(short, 5)
    with pytest.raises(InputError, match=r"short\.avi: decoding stopped at frame 5 of 8"):
        list(iter_frames(short, stop=8))
