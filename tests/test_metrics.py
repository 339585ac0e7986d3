"""Metric functions on hand-made cases with known answers."""

import numpy as np
import pytest

from physmotion.body import skeleton
from physmotion.evaluation import metrics


def _still(t: int = 10, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pose = rng.normal(size=(24, 3))
    return np.repeat(pose[None], t, axis=0)


def test_mpjpe_ignores_a_global_shift_but_root_error_sees_it():
    gt = _still()
    pred = gt + np.array([0.3, -0.4, 0.0])  # 0.5 m shift
    assert metrics.mpjpe_mm(pred, gt) == pytest.approx(0.0, abs=1e-9)
    assert metrics.root_err_mm(pred, gt) == pytest.approx(500.0)
    assert metrics.global_pos_err_mm(pred, gt, skeleton.EVAL_JOINTS) == pytest.approx(500.0)


def test_mpjpe_of_one_displaced_joint():
    gt = _still()
    pred = gt.copy()
    pred[:, 20] += [0.0, 0.0, 0.015]  # left wrist 15 mm up: one of 15 evaluation joints
    assert metrics.mpjpe_mm(pred, gt) == pytest.approx(15.0 / 15.0)
    pred[:, 22] += 1.0  # left hand is not an evaluation joint
    assert metrics.mpjpe_mm(pred, gt) == pytest.approx(1.0)


def test_e_smooth_of_jitter_on_a_still_pose():
    gt = _still(t=5)
    pred = gt.copy()
    pred[1::2] += np.array([0.004, 0.0, 0.0])  # every joint jumps 4 mm back and forth
    # Every frame-to-frame displacement is 4 mm while the ground truth is still.
    assert metrics.e_smooth_mm(pred, gt) == pytest.approx(4.0)
    assert metrics.sigma_smooth_mm(pred, gt) == pytest.approx(0.0, abs=1e-9)


def test_e_smooth_is_zero_for_same_speed_motion_in_another_direction():
    t = np.arange(6)[:, None, None]
    gt = _still(t=6) + t * np.array([0.01, 0.0, 0.0])
    pred = _still(t=6) + t * np.array([0.0, 0.01, 0.0])
    assert metrics.e_smooth_mm(pred, gt) == pytest.approx(0.0, abs=1e-9)
    assert metrics.foot_vxy_err_mm(pred, gt) == pytest.approx(np.sqrt(2) * 10.0)


def test_sigma_smooth_of_half_jittering_joints():
    gt = _still(t=3)
    pred = gt.copy()
    joints = list(skeleton.EVAL_JOINTS)
    pred[1, joints[:5]] += [0.0, 0.0, 0.006]  # 5 of 15 joints move 6 mm out and back
    vals = metrics.smoothness_errors_mm(pred, gt)
    assert vals.shape == (2, 15)
    expected = np.r_[np.full(5, 6.0), np.zeros(10)]
    assert metrics.e_smooth_mm(pred, gt) == pytest.approx(expected.mean())
    assert metrics.sigma_smooth_mm(pred, gt) == pytest.approx(expected.std())


def test_foot_height_error():
    gt = _still()
    pred = gt.copy()
    pred[:, 7, 2] += 0.02  # left ankle floats 2 cm
    pred[:, 11, 2] -= 0.04  # right ball of foot sinks 4 cm
    assert metrics.foot_z_err_mm(pred, gt) == pytest.approx((20 + 40) / 4)
    assert metrics.estimation_metrics(pred, gt)["feet_pos_err_mm"] == pytest.approx(15.0)


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="shape"):
        metrics.mpjpe_mm(np.zeros((3, 24, 3)), np.zeros((4, 24, 3)))
