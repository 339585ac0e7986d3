"""Evaluation against the video reference: resampling in time, metrics, flip scores."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from physmotion.errors import InputError
from physmotion.evaluation.video_reference import (
    VideoReference,
    evaluate_against_reference,
    flip_detection_scores,
    interpolate_in_time,
    labels_in_time,
    read_reference,
    stance_labels,
)

REF_FPS = 60.0
FIT_FPS = 50.0


def _reference_motion(n_frames=61, fps=REF_FPS):
    """(T, 24, 3) joints moving linearly in time (so linear interpolation is exact), the feet
    at fixed heights: left ball 2 cm, right ball 5 cm, ankles 8 cm."""
    t = np.arange(n_frames) / fps
    rng = np.random.default_rng(0)
    body = rng.uniform(-0.3, 0.3, size=(24, 3)) + np.array([0.0, 0.0, 1.0])
    body[[7, 8], 2] = 0.08
    body[10, 2], body[11, 2] = 0.02, 0.05
    velocity = np.array([0.5, -0.2, 0.0])
    return body + t[:, None, None] * velocity, velocity


def _reference(n_frames=61):
    joints, _ = _reference_motion(n_frames)
    stance = np.zeros((n_frames, 2), dtype=bool)
    stance[:, 0] = True  # left foot always in stance
    stance[20:41, 1] = True  # right foot from 1/3 s to 2/3 s
    return VideoReference(
        joints=joints,
        fps=REF_FPS,
        stance=stance,
        flips=np.zeros((n_frames, 3), dtype=bool),
        views=("a", "b", "c"),
    )


def _fit_from_reference(n_fit=51):
    """The reference motion sampled at the fit's times (exactly, it is linear in time)."""
    joints, velocity = _reference_motion(1)
    t = np.arange(n_fit) / FIT_FPS
    return joints[0] + t[:, None, None] * velocity


def test_exact_fit_has_zero_errors():
    ref = _reference()
    out = evaluate_against_reference(_fit_from_reference(), FIT_FPS, ref)
    assert out["frames_evaluated"] == 51
    assert out["frames_outside_reference"] == 0
    assert out["mpjpe_mm"] == pytest.approx(0.0, abs=1e-9)
    assert out["root_err_mm"] == pytest.approx(0.0, abs=1e-9)
    assert out["body_pos_err_mm"] == pytest.approx(0.0, abs=1e-9)


def test_known_offset_gives_known_root_error_and_no_mpjpe():
    ref = _reference()
    offset = np.array([0.03, -0.04, 0.0])  # 50 mm
    out = evaluate_against_reference(_fit_from_reference() + offset, FIT_FPS, ref)
    assert out["root_err_mm"] == pytest.approx(50.0)
    assert out["body_pos_err_mm"] == pytest.approx(50.0)
    assert out["mpjpe_mm"] == pytest.approx(0.0, abs=1e-9)  # pelvis-aligned


def test_stance_foot_heights():
    ref = _reference()
    out = evaluate_against_reference(_fit_from_reference(), FIT_FPS, ref)
    # left: the ball at 2 cm in every frame; right: the ball at 5 cm in frames whose both
    # neighbouring video frames are in stance: fit times k/50 within [20/60, 40/60] s
    t = np.arange(51) / FIT_FPS
    right = int(((t >= 20 / 60 - 1e-9) & (t <= 40 / 60 + 1e-9)).sum())
    assert out["stance_foot_frames"] == 51 + right
    expected_mean = (51 * 20.0 + right * 50.0) / (51 + right)
    assert out["stance_foot_height_mean_mm"] == pytest.approx(expected_mean)
    assert out["stance_foot_height_max_mm"] == pytest.approx(50.0)
    assert out["stance_foot_within_target"] == pytest.approx(51 / (51 + right))


def test_fit_frames_past_the_video_are_left_out():
    ref = _reference(31)  # 0.5 s of video
    out = evaluate_against_reference(_fit_from_reference(40), FIT_FPS, ref)
    assert out["frames_evaluated"] == 26  # k / 50 <= 0.5 s
    assert out["frames_outside_reference"] == 14
    assert out["root_err_mm"] == pytest.approx(0.0, abs=1e-9)


def test_interpolation_and_labels_in_time():
    values = np.arange(7, dtype=float)[:, None] * np.array([1.0, -2.0])
    times = np.array([0.0, 0.25, 1.0 / 3.0, 0.9, 1.0])
    np.testing.assert_allclose(interpolate_in_time(values, 6.0, times)[:, 0], times * 6.0)
    labels = np.array([True, True, False, True, True, True, False])
    got = labels_in_time(labels, 6.0, np.array([0.0, 1 / 12, 2 / 12, 3 / 12, 0.5, 0.75, 1.0]))
    np.testing.assert_array_equal(got, [True, True, True, False, True, True, False])


def test_flip_detection_scores():
    reference = np.zeros(20, dtype=bool)
    reference[5:10] = True  # 5 flipped frames
    detected = np.zeros(20, dtype=bool)
    detected[[6, 7, 8, 15]] = True  # 3 hits, 1 false alarm
    assert flip_detection_scores(detected, reference) == pytest.approx((0.75, 0.6))
    assert flip_detection_scores(reference, reference) == (1.0, 1.0)
    p, r = flip_detection_scores(np.zeros(20, bool), np.zeros(20, bool))
    assert np.isnan(p) and np.isnan(r)
    with pytest.raises(InputError, match="shape"):
        flip_detection_scores(detected[:5], reference)


def test_reference_file_round_trip_and_errors(tmp_path):
    ref = _reference()
    path = tmp_path / "reference.h5"
    with h5py.File(path, "w") as f:
        f["joints"] = ref.joints
        f["fps"] = ref.fps
        f["stance"] = ref.stance
        f["flips"] = ref.flips
        f["views"] = np.array(ref.views, dtype="S")
    out = evaluate_against_reference(_fit_from_reference() + 0.01, FIT_FPS, path)
    assert out["root_err_mm"] == pytest.approx(10.0 * np.sqrt(3))
    assert read_reference(path).views == ("a", "b", "c")
    with pytest.raises(InputError, match="not found"):
        read_reference(tmp_path / "missing.h5")
    with h5py.File(tmp_path / "bad.h5", "w") as f:
        f["joints"] = ref.joints
    with pytest.raises(InputError, match="stance"):
        read_reference(tmp_path / "bad.h5")
    with pytest.raises(InputError, match="expected"):
        evaluate_against_reference(np.zeros((5, 17, 3)), FIT_FPS, ref)


def test_stance_labels_follow_height_and_speed():
    fps = 60.0
    T = 120
    t = np.arange(T) / fps
    sole = np.zeros((T, 2, 2, 3))  # two feet, heel and toe
    sole[:, :, 1, 1] = 0.2  # toe 20 cm ahead of the heel
    sole[:, :, :, 2] = 0.01  # on the floor
    # right foot: lifted to 6 cm (slower than 0.2 m/s) in the middle second
    lift = np.clip(np.sin(np.pi * (t - 0.5)), 0.0, None) * (t > 0.5) * (t < 1.5)
    sole[:, 1, :, 2] += 0.05 * lift[:, None]
    # left foot: slides at 1 m/s on the floor during the last half second
    sole[:, 0, :, 0] += np.clip(t - 1.5, 0.0, None)[:, None] * 1.0
    labels = stance_labels(sole, fps, height_m=0.03, speed_mps=0.2)
    assert labels[: int(1.4 * fps), 0].all() and not labels[int(1.6 * fps) + 5 :, 0].any()
    low = 0.01 + 0.05 * lift < 0.03
    assert (labels[:, 1] == low)[5:-5].all()
    sole[10, 1] = np.nan
    assert not stance_labels(sole, fps, height_m=0.03, speed_mps=0.2)[10, 1]
