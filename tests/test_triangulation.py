"""Multi-view DLT triangulation and the per-view left/right label choice, on synthetic views."""

from __future__ import annotations

import numpy as np
import pytest

from physmotion.cameras.camera import look_at_camera, project
from physmotion.cameras.triangulation import triangulate, triangulate_with_flips
from physmotion.errors import InputError
from physmotion.keypoints.layouts import get_layout

LAYOUT = get_layout("blazepose33")
TARGET = np.array([0.2, -0.4, 1.0])


def _cameras():
    """Three cameras around the target, at different distances, heights and focal lengths."""
    return [
        look_at_camera(TARGET, 0.0, 4.0, 1.6, 10.0, 1100.0, (1000, 1000)),
        look_at_camera(TARGET, 0.0, 3.5, 2.2, 95.0, 1500.0, (1080, 1920)),
        look_at_camera(TARGET, 0.0, 5.0, 1.2, -120.0, 900.0, (800, 600)),
    ]


def _points(n_frames=12, seed=0):
    """(T, 33, 3) person-sized points around the target, moving a little from frame to frame."""
    rng = np.random.default_rng(seed)
    base = TARGET + rng.uniform([-0.4, -0.3, -0.95], [0.4, 0.3, 0.75], size=(33, 3))
    drift = np.linspace(0.0, 0.3, n_frames)[:, None, None] * np.array([1.0, 0.5, 0.0])
    return base + drift + rng.normal(scale=0.01, size=(n_frames, 33, 3))


def _observe(points, cams):
    pixels = np.stack([project(points, c) for c in cams])
    return pixels, np.ones(pixels.shape[:3])


def test_noise_free_points_are_recovered():
    cams = _cameras()
    pts = _points()
    pixels, conf = _observe(pts, cams)
    np.testing.assert_allclose(triangulate(pixels, conf, cams), pts, atol=1e-6)
    out = triangulate_with_flips(pixels, conf, cams, LAYOUT.mirror)
    np.testing.assert_allclose(out.points, pts, atol=1e-6)
    assert not out.flips.any()
    assert np.nanmax(out.reprojection_error_px) < 1e-5
    assert (out.views_used == 3).all()


def test_two_views_suffice_and_one_view_gives_nan():
    cams = _cameras()
    pts = _points(3)
    pixels, conf = _observe(pts, cams)
    conf[2, :, :5] = 0.0  # keypoints 0-4 seen by two views only
    conf[1, :, 0] = 0.0  # keypoint 0 by one view only
    pixels[0, 0, 6] = np.nan  # a missing detection is as unseen
    X = triangulate(pixels, conf, cams)
    assert np.isnan(X[:, 0]).all()
    np.testing.assert_allclose(X[:, 1:], pts[:, 1:], atol=1e-6)


def test_weights_down_weight_a_noisy_view():
    cams = _cameras()
    pts = _points(4)
    pixels, conf = _observe(pts, cams)
    pixels[2] += np.random.default_rng(3).normal(scale=20.0, size=pixels[2].shape)
    equal = np.linalg.norm(triangulate(pixels, conf, cams) - pts, axis=-1).mean()
    conf[2] = 0.01
    weighted = np.linalg.norm(triangulate(pixels, conf, cams) - pts, axis=-1).mean()
    assert weighted < 0.2 * equal


def test_swapped_view_labels_are_found_and_undone():
    cams = _cameras()
    pts = _points(12)
    pixels, conf = _observe(pts, cams)
    mirror = np.array(LAYOUT.mirror)
    swapped = np.zeros((12, 3), dtype=bool)
    swapped[3:7, 1] = True  # view 1 flips for four frames
    swapped[9, 2] = True  # view 2 for one frame
    swapped[[0, 8], 0] = True  # even view 0 (the majority outvotes it)
    for t, v in zip(*np.nonzero(swapped), strict=True):
        pixels[v, t] = pixels[v, t, mirror]
        conf[v, t] = conf[v, t, mirror]
    out = triangulate_with_flips(pixels, conf, cams, mirror)
    np.testing.assert_array_equal(out.flips, swapped)
    np.testing.assert_allclose(out.points, pts, atol=1e-6)
    assert np.nanmax(out.keypoint_error_px) < 1e-5


def test_first_view_rule_keeps_view_zero_labels():
    cams = _cameras()
    pts = _points(4)
    pixels, conf = _observe(pts, cams)
    mirror = np.array(LAYOUT.mirror)
    pixels[0, 2] = pixels[0, 2, mirror]  # only view 0 flips in frame 2
    out = triangulate_with_flips(pixels, conf, cams, mirror, global_labels="first")
    expected = np.zeros((4, 3), dtype=bool)
    expected[2, 1:] = True  # relative to view 0 the other two are swapped
    np.testing.assert_array_equal(out.flips, expected)
    np.testing.assert_allclose(out.points[2], pts[2, mirror], atol=1e-6)


def test_bad_inputs_are_input_errors():
    cams = _cameras()
    pixels, conf = _observe(_points(2), cams)
    with pytest.raises(InputError, match="at least 2"):
        triangulate(pixels[:1], conf[:1], cams[:1])
    with pytest.raises(InputError, match="one detection array per"):
        triangulate_with_flips(pixels[:2], conf[:2], cams, LAYOUT.mirror)
    with pytest.raises(InputError, match="global_labels"):
        triangulate_with_flips(pixels, conf, cams, LAYOUT.mirror, global_labels="last")
