"""Estimation metrics (SPEC.md "Metrics"; paper section 4.2, eq. 8-12, supplementary Table 7).

All functions take predicted and ground-truth joint positions (T, 24, 3) in metres in the world
frame and return millimetres. Joint subsets are the canonical ones of ``physmotion.body.skeleton``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from physmotion.body import skeleton

_EVAL = list(skeleton.EVAL_JOINTS)
_FEET = list(skeleton.FOOT_JOINTS)


def _check(pred: np.ndarray, gt: np.ndarray) -> None:
    if pred.shape != gt.shape:
        raise ValueError(f"prediction shape {pred.shape} != ground-truth shape {gt.shape}")


def mpjpe_mm(pred: np.ndarray, gt: np.ndarray, joints: Sequence[int] = _EVAL) -> float:
    """Mean per-joint position error after aligning the roots (pelvis), no Procrustes."""
    _check(pred, gt)
    p = pred[:, joints] - pred[:, :1]
    g = gt[:, joints] - gt[:, :1]
    return float(np.linalg.norm(p - g, axis=-1).mean() * 1000.0)


def root_err_mm(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean error of the global root (pelvis) position."""
    _check(pred, gt)
    return float(np.linalg.norm(pred[:, 0] - gt[:, 0], axis=-1).mean() * 1000.0)


def smoothness_errors_mm(
    pred: np.ndarray, gt: np.ndarray, joints: Sequence[int] = _EVAL
) -> np.ndarray:
    """Per (frame, joint) | ||p^_t - p^_{t-1}|| - ||p_t - p_{t-1}|| | (eq. 8-10), (T-1, J)."""
    _check(pred, gt)
    jit_pred = np.linalg.norm(np.diff(pred[:, joints], axis=0), axis=-1)
    jit_gt = np.linalg.norm(np.diff(gt[:, joints], axis=0), axis=-1)
    return np.abs(jit_pred - jit_gt) * 1000.0


def e_smooth_mm(pred: np.ndarray, gt: np.ndarray, joints: Sequence[int] = _EVAL) -> float:
    """Mean over frames and joints of the joint-speed magnitude error (PhysCap's e_smooth)."""
    return float(smoothness_errors_mm(pred, gt, joints).mean())


def sigma_smooth_mm(pred: np.ndarray, gt: np.ndarray, joints: Sequence[int] = _EVAL) -> float:
    """Standard deviation of the per-(frame, joint) values behind ``e_smooth_mm``."""
    return float(smoothness_errors_mm(pred, gt, joints).std())


def foot_z_err_mm(pred: np.ndarray, gt: np.ndarray, joints: Sequence[int] = _FEET) -> float:
    """Mean |z^_foot - z_foot| over the foot joints (eq. 11): floating and sinking feet."""
    _check(pred, gt)
    return float(np.abs(pred[:, joints, 2] - gt[:, joints, 2]).mean() * 1000.0)


def foot_vxy_err_mm(pred: np.ndarray, gt: np.ndarray, joints: Sequence[int] = _FEET) -> float:
    """Mean ||Δxy^_foot - Δxy_foot|| per frame (eq. 12): foot sliding, mm per frame."""
    _check(pred, gt)
    dp = np.diff(pred[:, joints, :2], axis=0)
    dg = np.diff(gt[:, joints, :2], axis=0)
    return float(np.linalg.norm(dp - dg, axis=-1).mean() * 1000.0)


def global_pos_err_mm(pred: np.ndarray, gt: np.ndarray, joints: Sequence[int]) -> float:
    """Mean global (not root-aligned) position error over ``joints``."""
    _check(pred, gt)
    return float(np.linalg.norm(pred[:, joints] - gt[:, joints], axis=-1).mean() * 1000.0)


def estimation_metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Every estimation metric of SPEC.md, keyed by its table name."""
    return {
        "mpjpe_mm": mpjpe_mm(pred, gt),
        "root_err_mm": root_err_mm(pred, gt),
        "e_smooth_mm": e_smooth_mm(pred, gt),
        "sigma_smooth_mm": sigma_smooth_mm(pred, gt),
        "foot_z_err_mm": foot_z_err_mm(pred, gt),
        "foot_vxy_err_mm": foot_vxy_err_mm(pred, gt),
        "feet_pos_err_mm": global_pos_err_mm(pred, gt, _FEET),
        "body_pos_err_mm": global_pos_err_mm(pred, gt, _EVAL),
    }


METRIC_NAMES: tuple[str, ...] = tuple(
    estimation_metrics(np.zeros((2, 24, 3)), np.zeros((2, 24, 3)))
)
