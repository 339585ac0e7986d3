"""Pose and smoothness losses of the motion fit (paper section 3.3.2, eq. 7, supplementary A).

The pose loss (supplementary A) is ``L_pose = L_prior + L_pose2d + L_pose3d`` with

    L_prior  = w_beta ||beta||^2 + w_GMM sum_t -log p_GMM(theta_t)      (GMM: fitting.pose_prior)
    L_pose2d = w_2d rho(P p - x_pe,2D)                                   (robust reprojection)
    L_pose3d = w_3d ||R p_rel - s p_pe,rel||^2 + w_scale (s - 1)^2       (root-relative 3D)

and the smoothness loss (eq. 7) is ``(1 / n_joints) (w_thetaacc ||theta''_t||^2 + w_pacc
||p''_t||^2)``. The paper states neither units nor averaging; this module fixes them
(docs/losses.md has the table):

* SI units throughout: metres, seconds, radians; 2D residuals in pixels.
* Data terms (2D, 3D): per frame, the confidence-weighted **sum over keypoints**; then the
  **mean over frames** (the paper: "evaluated per frame and summed" over keypoints, "average
  over the entire sequence", section 3.3). A keypoint with zero confidence, or with a NaN / inf
  coordinate or confidence, contributes exactly zero loss and zero gradient: the inputs are
  masked with ``torch.where`` before any arithmetic, so NaN never reaches the graph.
* Smoothness: finite-difference accelerations (rad/s^2, m/s^2), the **mean over joints** (eq.
  7's ``1 / n_joints``) and the **mean over the T - 2 frames** that have one.
* Shape and scale priors: counted once per sequence (scale: the mean over frames if per frame).

Every function is differentiable, vectorised over frames, and computes in the dtype of its
first tensor argument (float32 or float64; the fit runs float64). Weights are *not* applied
here (except in :func:`smoothness_loss`): the fit collects unweighted terms by name and calls
:func:`weighted_sum` with the config's weights, whose defaults (:data:`DEFAULT_WEIGHTS`) are
Table 6's.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from physmotion.body.rotations import Tensor
from physmotion.dynamics.finite_differences import log_increments

ArrayLike = Tensor | np.ndarray | float

#: Table 6 of the paper, exactly as SPEC lists them (the loss weights; the contact stiffness
#: ``k1 = 10`` and the friction coefficient ``mu = 1`` are constants of the contact model, not
#: weights). The weight of term ``name`` is ``DEFAULT_WEIGHTS["w_" + name]``
#: (:func:`weighted_sum`). The paper states no units, so these are starting points for the
#: units and averaging of this module (docs/losses.md).
DEFAULT_WEIGHTS: dict[str, float] = {
    "w_dynamics": 50.0,
    "w_e": 200.0,
    "w_edot": 50.0,
    "w_mu": 1.0,
    "w_pen": 100.0,
    "w_2d": 1e-3,
    "w_3d": 0.5,
    "w_scale": 1e-3,
    "w_beta": 5e-3,
    "w_gmm": 2.5e-3,
    "w_pacc": 0.15,
    "w_thetaacc": 1e-4,
}

#: Units of the unweighted terms of this module (for the ``units`` attribute of ``loss/*``).
TERM_UNITS: dict[str, str] = {
    "2d": "px^2: robust squared reprojection error, confidence-weighted sum over keypoints, "
    "mean over frames",
    "3d": "m^2: squared root-relative 3D error, confidence-weighted sum over keypoints, "
    "mean over frames",
    "world3d": "m^2: squared world-frame 3D error, confidence-weighted sum over keypoints, "
    "mean over frames",
    "scale": "1: (s - 1)^2, mean over frames",
    "beta": "1: squared norm of beta (or of beta / prior_std), once per sequence",
    "pacc": "m^2/s^4: squared joint linear acceleration, mean over joints and frames",
    "thetaacc": "rad^2/s^4: squared joint angular acceleration, mean over joints and frames",
    "ground": "m^2: robust squared height of the lowest foot contact point, mean over frames",
}

GM_SIGMA_PX = 100.0
"""Default Geman-McClure scale (pixels), SMPLify's value (Bogo et al. 2016)."""

MIN_DEPTH_M = 1e-3
"""Depth (m) below which :func:`reprojection_loss` clamps a model joint's camera z."""


def _as(x: ArrayLike, like: Tensor) -> Tensor:
    """``x`` as a tensor with the dtype and device of ``like`` (keeps autograd history)."""
    if isinstance(x, Tensor):
        return x.to(dtype=like.dtype, device=like.device)
    return torch.as_tensor(np.asarray(x), dtype=like.dtype, device=like.device)


def _check_frames(name: str, x: Tensor, shape: tuple[int, ...]) -> None:
    if tuple(x.shape) != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {tuple(x.shape)}")


def keypoint_weights(
    keypoints: Tensor, confidence: Tensor, min_confidence: float = 0.0
) -> tuple[Tensor, Tensor]:
    """Per-keypoint weights (T, K) and NaN-free keypoints (T, K, D).

    The weight is the confidence where the keypoint counts, else exactly 0. A keypoint counts
    where its confidence is finite, positive and ``>= min_confidence`` and every coordinate is
    finite. Keypoints that do not count are replaced by 0 (their value is never used).

    The data terms call it on every evaluation unless given its result (``weighted`` of
    :func:`reprojection_loss` and :func:`root_relative_3d_loss`): a fit whose detections are
    constant computes it once.
    """
    finite = torch.isfinite(keypoints).all(-1)
    conf_ok = torch.isfinite(confidence) & (confidence > 0) & (confidence >= min_confidence)
    valid = finite & conf_ok
    weights = torch.where(valid, confidence, torch.zeros_like(confidence))
    safe = torch.where(valid[..., None], keypoints, torch.zeros_like(keypoints))
    return weights, safe


# ---------------------------------------------------------------------------------------------
# 2D: projection and the robust reprojection loss (L_pose2d)
# ---------------------------------------------------------------------------------------------


def project_points(
    points_world: Tensor,
    K: ArrayLike,
    R: ArrayLike,
    t: ArrayLike,
    min_depth: float | None = None,
) -> Tensor:
    """Pinhole projection ``P p`` of (..., 3) world points to (..., 2) pixels (torch).

    OpenCV convention (``physmotion.cameras.camera``): ``x_cam = R p + t`` (world-to-camera), then
    ``(u, v) = (K x_cam)[:2] / (K x_cam)[2]``, no distortion; the same as
    ``physmotion.cameras.camera.project`` and ``cv2.projectPoints``. Differentiable in the points
    and in ``K``, ``R``, ``t`` where those are tensors.

    Args:
        points_world: (..., 3) points, metres.
        K: (3, 3) intrinsics (px). R: (3, 3) world-to-camera rotation. t: (3,) translation (m).
        min_depth: if given, camera z is clamped to at least this (m), so points at or behind
            the camera plane give finite pixels and gradients (zero gradient in z there).
            ``None``: no clamp (such points give inf / mirrored pixels).
    """
    K_, R_, t_ = _as(K, points_world), _as(R, points_world), _as(t, points_world)
    cam = points_world @ R_.T + t_.reshape(3)
    if min_depth is not None:
        cam = torch.cat([cam[..., :2], cam[..., 2:].clamp_min(min_depth)], dim=-1)
    uvw = cam @ K_.T
    return uvw[..., :2] / uvw[..., 2:]


def geman_mcclure(residual_sq: Tensor, sigma: float = GM_SIGMA_PX) -> Tensor:
    """Geman-McClure robust function of a squared residual: ``sigma^2 r^2 / (sigma^2 + r^2)``.

    ``residual_sq`` is ``r^2`` (px^2 for the reprojection loss, ``sigma`` in px). About ``r^2``
    for ``r << sigma``, bounded by ``sigma^2`` (reached as ``r -> inf``), half of it at
    ``r = sigma``; elementwise, any shape.
    """
    s2 = float(sigma) ** 2
    return s2 * residual_sq / (s2 + residual_sq)


def reprojection_loss(
    joints_world: Tensor,
    keypoints2d: ArrayLike | None,
    confidence: ArrayLike | None,
    K: ArrayLike,
    R: ArrayLike,
    t: ArrayLike,
    sigma_px: float = GM_SIGMA_PX,
    min_confidence: float = 0.0,
    min_depth: float = MIN_DEPTH_M,
    *,
    weighted: tuple[Tensor, Tensor] | None = None,
) -> Tensor:
    """``L_pose2d`` (supplementary A) without its weight ``w_2d``: robust reprojection error.

    ``(1 / T) sum_t sum_k c_tk rho(||P p_tk - x_tk||^2)``, with ``P`` the true camera
    (:func:`project_points`), ``rho`` :func:`geman_mcclure` of the keypoint's squared pixel
    distance (scale ``sigma_px``), ``c`` the detector confidence (linear). Units: px^2; the
    mean over frames of the per-frame confidence-weighted sum over keypoints.

    Keypoints with confidence 0 (or below ``min_confidence``), or with a NaN / inf coordinate or
    confidence, contribute exactly zero loss and zero gradient (:func:`keypoint_weights`).
    Model joints closer to the camera plane than ``min_depth`` (m) are projected at that depth.

    Args:
        joints_world: (T, K, 3) model joints, metres, world frame (K = 24 for our skeleton).
        keypoints2d: (T, K, 2) detections, pixels. confidence: (T, K) in [0, 1].
        K, R, t: the camera (``x_cam = R x_world + t``).
        weighted: ``keypoint_weights(keypoints2d, confidence, min_confidence)`` computed
            beforehand (in the joints' dtype), for a caller that evaluates the loss many times
            on the same detections; ``keypoints2d``, ``confidence`` and ``min_confidence`` are
            then not used (they may be ``None``).
    """
    n = joints_world.shape[0]
    w, kp = _weighted_keypoints(
        "keypoints2d", keypoints2d, confidence, min_confidence, joints_world, 2, weighted
    )
    uv = project_points(joints_world, K, R, t, min_depth=min_depth)
    r2 = ((uv - kp) ** 2).sum(-1)
    # Redundant while min_depth keeps uv finite; keeps a masked keypoint's value exactly 0 if
    # a caller passes min_depth=None and a model joint is at the camera plane.
    r2 = torch.where(w > 0, r2, torch.zeros_like(r2))
    return (w * geman_mcclure(r2, sigma_px)).sum() / n


# ---------------------------------------------------------------------------------------------
# 3D: root-relative keypoints up to scale (L_pose3d) and the scale
# ---------------------------------------------------------------------------------------------


def _weighted_keypoints(
    name: str,
    keypoints: ArrayLike | None,
    confidence: ArrayLike | None,
    min_confidence: float,
    like: Tensor,
    dim: int,
    weighted: tuple[Tensor, Tensor] | None,
) -> tuple[Tensor, Tensor]:
    """:func:`keypoint_weights` of the raw inputs, or the given ``weighted`` pair, checked."""
    n, k = like.shape[:2]
    if weighted is None:
        kp = _as(keypoints, like)  # type: ignore[arg-type]
        conf = _as(confidence, like)  # type: ignore[arg-type]
        _check_frames(name, kp, (n, k, dim))
        _check_frames("confidence", conf, (n, k))
        return keypoint_weights(kp, conf, min_confidence)
    w, kp = weighted
    _check_frames(f"{name} (weighted)", kp, (n, k, dim))
    _check_frames("weights", w, (n, k))
    return w, kp


def _root_relative_cam(joints_world: Tensor, R: ArrayLike) -> Tensor:
    """``R (p - p_pelvis)``: pelvis-relative model joints in camera axes, (T, K, 3)."""
    return (joints_world - joints_world[:, :1]) @ _as(R, joints_world).T


def _frame_scale(scale: ArrayLike, like: Tensor, n: int) -> Tensor:
    s = _as(scale, like)
    if s.dim() == 0:
        return s.reshape(1, 1, 1)
    if tuple(s.shape) != (n,):
        raise ValueError(f"scale: expected a scalar or shape ({n},), got {tuple(s.shape)}")
    return s.reshape(n, 1, 1)


def root_relative_3d_loss(
    joints_world: Tensor,
    keypoints3d_cam: ArrayLike | None,
    confidence: ArrayLike | None,
    R: ArrayLike,
    scale: ArrayLike = 1.0,
    min_confidence: float = 0.0,
    *,
    weighted: tuple[Tensor, Tensor] | None = None,
) -> Tensor:
    """``L_pose3d``'s data part (supplementary A) without ``w_3d``: ``||R p_rel - s p_pe,rel||^2``.

    ``(1 / T) sum_t sum_k c_tk ||R (p_tk - p_t0) - s_t q_tk||^2`` with ``p`` the model's world
    joints (joint 0 the pelvis), ``R`` the camera's world-to-camera rotation and ``q`` the
    detector's camera-frame, pelvis-relative 3D keypoints (SPEC ``keypoints3d``; they are used
    as given, not re-centred, so their pelvis row should be 0). Units: m^2; the mean over frames
    of the per-frame confidence-weighted sum over keypoints.

    The detector's 3D is known up to scale: ``s`` (a scalar, or one value per frame) maps it to
    the model's body, i.e. ``s q`` is in metres of the current body. It is optimised jointly
    (paper: "the scale parameter s is jointly optimized with the motion"), pulled towards 1 by
    :func:`scale_prior`; start it from :func:`init_scale`. Masking as in
    :func:`reprojection_loss` (zero confidence or NaN: exactly zero loss and gradient).

    Args:
        joints_world: (T, K, 3) model joints, metres. keypoints3d_cam: (T, K, 3).
        confidence: (T, K). R: (3, 3). scale: () or (T,).
        weighted: ``keypoint_weights(keypoints3d_cam, confidence, min_confidence)`` computed
            beforehand, as in :func:`reprojection_loss`.
    """
    n = joints_world.shape[0]
    w, kp = _weighted_keypoints(
        "keypoints3d_cam", keypoints3d_cam, confidence, min_confidence, joints_world, 3, weighted
    )
    s = _frame_scale(scale, joints_world, n)
    diff = _root_relative_cam(joints_world, R) - s * kp
    d2 = (diff * diff).sum(-1)
    d2 = torch.where(w > 0, d2, torch.zeros_like(d2))
    return (w * d2).sum() / n


def world_3d_loss(
    joints_world: Tensor,
    keypoints_world: ArrayLike | None,
    confidence: ArrayLike | None,
    min_confidence: float = 0.0,
    *,
    weighted: tuple[Tensor, Tensor] | None = None,
) -> Tensor:
    """World-frame 3D data term (not in the paper): ``(1 / T) sum_t sum_k c_tk ||p_tk - q_tk||^2``.

    For 3D detections that have no camera (backend ``trajectory``: an OpenSim TRC's keypoints,
    metres, our world frame), absolute rather than root-relative and without a scale: they fix
    the root's position and the body's size as well as the pose. Units m^2, masking as in
    :func:`root_relative_3d_loss`.

    Args:
        joints_world: (T, K, 3) model joints. keypoints_world: (T, K, 3). confidence: (T, K).
        weighted: ``keypoint_weights(keypoints_world, confidence, min_confidence)`` computed
            beforehand.
    """
    n = joints_world.shape[0]
    w, kp = _weighted_keypoints(
        "keypoints_world", keypoints_world, confidence, min_confidence, joints_world, 3, weighted
    )
    diff = joints_world - kp
    d2 = (diff * diff).sum(-1)
    d2 = torch.where(w > 0, d2, torch.zeros_like(d2))
    return (w * d2).sum() / n


def init_scale(
    joints_world: Tensor,
    keypoints3d_cam: ArrayLike,
    confidence: ArrayLike,
    R: ArrayLike,
    per_frame: bool = False,
    min_confidence: float = 0.0,
) -> Tensor:
    """Closed-form least-squares ``s`` of :func:`root_relative_3d_loss` for given joints.

    ``s = sum c <R p_rel, q> / sum c <q, q>`` over the counted keypoints (of all frames, or of
    each frame with ``per_frame``): the minimiser of the 3D loss in ``s``, so ``s q`` matches
    the model body's size. Exact data ``q = R p_rel / s0`` gives ``s0``. A frame with no
    counted keypoint (``per_frame``) takes the sequence's value. Returns a () or (T,) tensor,
    differentiable in the joints (``.detach()`` it to start a leaf variable).

    Note the scale prior ``(s - 1)^2`` presumes detections of about metric size (the simulated
    detector's are, within a few per cent). For a detector of arbitrary scale, multiply its
    keypoints once by this ``s`` (computed against the initial body) and optimise ``s`` from 1,
    so that the prior pulls towards the initial body's size rather than towards the detector's
    units.
    """
    n, k = joints_world.shape[:2]
    kp = _as(keypoints3d_cam, joints_world)
    conf = _as(confidence, joints_world)
    _check_frames("keypoints3d_cam", kp, (n, k, 3))
    _check_frames("confidence", conf, (n, k))
    w, kp = keypoint_weights(kp, conf, min_confidence)
    a = _root_relative_cam(joints_world, R)
    num = (w * (a * kp).sum(-1)).sum(-1)  # (T,)
    den = (w * (kp * kp).sum(-1)).sum(-1)
    if float(den.sum()) <= 0.0:
        raise ValueError("init_scale: no keypoint with positive confidence and nonzero 3D")
    total = num.sum() / den.sum()
    if not per_frame:
        return total
    good = den > 0
    return torch.where(good, num / torch.where(good, den, torch.ones_like(den)), total)


def scale_prior(scale: Tensor) -> Tensor:
    """``(s - 1)^2`` (supplementary A, weight ``w_scale``); the mean over frames if per frame."""
    return ((scale - 1.0) ** 2).mean()


# ---------------------------------------------------------------------------------------------
# Shape prior (L_prior's beta part)
# ---------------------------------------------------------------------------------------------


def beta_prior(beta: Tensor, prior_std: ArrayLike | None = None) -> Tensor:
    """``||beta||^2`` (supplementary A, weight ``w_beta``), or ``||beta / prior_std||^2``.

    With ``prior_std`` (``ShapeSpace.prior_std``, (B,)) it is the Mahalanobis norm, twice
    ``ShapeSpace.prior_energy``: the analogue of the paper's term, since SMPL's betas are
    whitened PCA coefficients (unit prior variance) while ours are not (``beta[0]`` is a log
    size with std about 0.06). Recommended for the fit: pass the shape space's ``prior_std``
    (docs/losses.md). ``None`` (the default, as no shape space is needed for it) is the paper's
    formula applied literally to our unwhitened ``beta``. Counted once per sequence;
    dimensionless. ``beta``: (B,) or (..., B), summed over the last axis.
    """
    if prior_std is None:
        return (beta * beta).sum(-1)
    z = beta / _as(prior_std, beta)
    return (z * z).sum(-1)


# ---------------------------------------------------------------------------------------------
# Smoothness (eq. 7)
# ---------------------------------------------------------------------------------------------


def _check_fps(fps: float, frames: int) -> float:
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if frames < 3:
        raise ValueError(f"accelerations need at least 3 frames, got {frames}")
    return 1.0 / float(fps)


def linear_acceleration(points: Tensor, fps: float) -> Tensor:
    """(T - 2, ...) second differences ``(p_{t+1} - 2 p_t + p_{t-1}) / dt^2`` of (T, ...) points.

    Frames 1 .. T-2 (supplementary A's ``a_t = (v_{t+1} - v_t) / dt`` paired with ``v_t = (p_t -
    p_{t-1}) / dt``; the end frames have none). m/s^2 for metres.
    """
    dt = _check_fps(fps, points.shape[0])
    return (points[2:] - 2.0 * points[1:-1] + points[:-2]) / (dt * dt)


def angular_acceleration(quats: Tensor, fps: float, *, increments: Tensor | None = None) -> Tensor:
    """(T - 2, N, 3) body-frame angular accelerations (rad/s^2) of (T, N, 4) rotations.

    ``omega_t = log(q_t^* q_{t+1}) / dt`` is the body-frame angular velocity over step t -> t+1
    (supplementary A, SPEC "Finite differences"; the same increment as
    ``physmotion.dynamics.finite_differences``), and ``alpha = (omega_t - omega_{t-1}) / dt`` is
    assigned to frame t = 1 .. T-2. For local (parent-relative) rotations this is the joint's own
    angular acceleration relative to its parent. Invariant to quaternion sign flips (``quat_log``
    takes the short way) and exact for rotations about a fixed axis.

    ``increments``: ``finite_differences.log_increments(quats)`` (T-1, N, 3) if the caller
    already has it (the physics fit shares it with the finite differences); not recomputed.
    """
    dt = _check_fps(fps, quats.shape[0])
    if increments is None:
        increments = log_increments(quats)
    elif tuple(increments.shape) != (quats.shape[0] - 1, *quats.shape[1:-1], 3):
        raise ValueError(
            f"increments: expected shape {(quats.shape[0] - 1, *quats.shape[1:-1], 3)}, "
            f"got {tuple(increments.shape)}"
        )
    omega = increments / dt  # (T-1, N, 3)
    return (omega[1:] - omega[:-1]) / dt


def position_acceleration_loss(joints_world: Tensor, fps: float) -> Tensor:
    """Eq. 7's ``(1 / n_joints) ||p''_t||^2`` without ``w_pacc``, the mean over frames.

    ``p''`` the global linear acceleration of each joint (:func:`linear_acceleration`, m/s^2),
    squared norm, mean over the (T, J, 3) joints and over the T - 2 frames. Units m^2/s^4.
    """
    acc = linear_acceleration(joints_world, fps)
    return (acc * acc).sum(-1).mean()


def angle_acceleration_loss(
    quats: Tensor, fps: float, *, increments: Tensor | None = None
) -> Tensor:
    """Eq. 7's ``(1 / n_joints) ||theta''_t||^2`` without ``w_thetaacc``, the mean over frames.

    ``theta''`` the angular acceleration of each of the N rotations (T, N, 4)
    (:func:`angular_acceleration`, rad/s^2), squared norm, mean over rotations and over the
    T - 2 frames. Units rad^2/s^4. The fit passes the 23 local joint rotations; the root's
    orientation is not a joint angle (its motion is in the joints' global accelerations).

    Why the body-frame increment and not second differences of axis-angle vectors: it is the
    true angular acceleration, independent of the reference rotation, with no wrap at pi and
    no dependence on the distance from the identity (the exp map's differential is the
    identity only at 0); it is also what the dynamics loss differentiates.
    ``increments``: as in :func:`angular_acceleration`.
    """
    acc = angular_acceleration(quats, fps, increments=increments)
    return (acc * acc).sum(-1).mean()


def smoothness_terms(
    quats: Tensor,
    joints_world: Tensor,
    fps: float,
    *,
    increments: Tensor | None = None,
) -> dict[str, Tensor]:
    """The two unweighted terms of eq. 7: ``{"thetaacc": ..., "pacc": ...}``.

    ``increments``: ``finite_differences.log_increments(quats)`` if already computed
    (:func:`angular_acceleration`).
    """
    return {
        "thetaacc": angle_acceleration_loss(quats, fps, increments=increments),
        "pacc": position_acceleration_loss(joints_world, fps),
    }


def smoothness_loss(
    quats: Tensor,
    joints_world: Tensor,
    fps: float,
    weights: Mapping[str, float] | None = None,
) -> Tensor:
    """``L_smooth`` (eq. 7): ``w_thetaacc mean ||theta''||^2 + w_pacc mean ||p''||^2``.

    Means over joints (eq. 7's ``1 / n_joints``, each term over its own joints: N rotations,
    J positions) and over the T - 2 frames with an acceleration; SI units (rad/s^2, m/s^2).
    ``weights`` default :data:`DEFAULT_WEIGHTS` (keys ``w_thetaacc``, ``w_pacc``).

    Args:
        quats: (T, N, 4) rotations (the fit: ``local_quat``, (T, 23, 4)), unit, (w, x, y, z).
        joints_world: (T, J, 3) joint positions, metres.
        fps: frames per second (dt = 1 / fps).
    """
    total, _ = weighted_sum(smoothness_terms(quats, joints_world, fps), weights or DEFAULT_WEIGHTS)
    return total


# ---------------------------------------------------------------------------------------------
# Weighting
# ---------------------------------------------------------------------------------------------


def weighted_sum(
    terms: Mapping[str, Tensor], weights: Mapping[str, float]
) -> tuple[Tensor, dict[str, Tensor]]:
    """Total ``sum_name w_name * term`` and the weighted terms by name (for loss histories).

    The weight of term ``name`` is ``weights["w_" + name]`` (``"2d"`` -> ``"w_2d"``, as in
    :data:`DEFAULT_WEIGHTS`); a term without a weight is a ``KeyError`` naming it (no silent
    zero). Extra weights are ignored. ``terms`` must not be empty.
    """
    if not terms:
        raise ValueError("weighted_sum: no terms")
    missing = [name for name in terms if f"w_{name}" not in weights]
    if missing:
        raise KeyError(
            f"no weight for loss term(s) {', '.join(missing)} "
            f"(expected key(s) {', '.join('w_' + m for m in missing)})"
        )
    weighted = {name: float(weights[f"w_{name}"]) * value for name, value in terms.items()}
    values = list(weighted.values())
    total = values[0]
    for v in values[1:]:
        total = total + v
    return total, weighted
