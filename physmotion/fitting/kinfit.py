"""The kinematic fit (paper sections 3.2-3.3.3, Table 2, supplementary A; Table 3 "Ours (kin)").

One chunk's smoothed motion (``smooth.h5``) is refined against its detections
(``keypoints.h5``) by minimising, with torch L-BFGS in float64::

    L_kin = L_pose + L_smooth
          = w_2d L_2d + w_3d L_3d + w_scale (s - 1)^2 + w_beta ||(beta - beta_c) / std||^2
            + w_gmm mean_t -log p_GMM(theta_t) + w_thetaacc mean ||theta''||^2
            + w_pacc mean ||p''||^2

(``physmotion.fitting.losses``; the GMM of ``physmotion.fitting.pose_prior``; ``beta_c`` the shape
prior's
centre, the detected body by default, below). The physics fit later adds ``L_physics`` to the
same model.

**Motion model** (:class:`KinematicModel`; Table 2, SPEC "Splines", "Rotations"): cubic
Hermite splines with a knot every ``knot_every`` (8) frames carry *offsets* from a fixed base
motion, all zero at the start, tangents optimised:

* root position ``p_t = base_p_t + o_p(t)`` (m);
* heading ``psi_t = base_psi_t + o_psi(t)`` (rad; the base is the unwrapped sum of the smooth
  stage's ``root/yaw_delta``);
* root tilt ``q_xy_t = base_xy_t exp(o_xy(t))`` (2 components, about the root's own x and
  y axes), root ``q_t = yaw(psi_t) q_xy_t`` (``splines.root_rotation``);
* joint rotations ``q_j,t = base_j,t exp(o_j(t))`` (axis-angle, 23 joints);
* the shape ``beta`` (``physmotion.body.shape``: ``bone_lengths = mean exp(beta @ basis)``), one
  per chunk, and the detector scale ``s`` (one per chunk).

The base is the least-squares spline approximation of the smoothed motion (``base: spline``,
the default: the whole motion is then a spline with a knot every 8 frames, as in the paper),
or the smoothed motion itself (``base: smooth``). Its root is moved for the initial body
(below).

**Initial body** (``beta_init: detections``): the IK built the motion at the template body's
size (section 3.1: "the global scale of the person is approximated using the mean bone
length"), while the simulated (and most real) 3D detections are close to metric. The initial
``beta`` is the shape-space projection of the detections' confidence-weighted median bone
lengths, clipped to ``beta_init_max_std`` prior standard deviations, and the base motion is
scaled about the camera centre by the resulting size ratio ``k`` (camera-frame root times
``k``), which leaves every 2D projection unchanged. ``beta_init: zero`` starts from the mean
body (and moves the root likewise). The shape prior is centred on the initial ``beta``
(``beta_prior_center: detections``) or on the mean body (``mean``, the paper's). ``s`` starts
at the closed-form least-squares value (``losses.init_scale``) against the initial body.

**Optimiser** (:func:`run_lbfgs`; SPEC "L-BFGS"): ``torch.optim.LBFGS`` with history 100,
``lr = 1``, strong-Wolfe line search, stepped one iteration at a time so that each iteration's
loss terms are recorded (the closure caches recent evaluations, so the re-evaluation at the
start of each step costs nothing). It stops after ``iterations`` iterations, or early on
torch's own tolerances (``tolerance_grad`` on the gradient's max-norm, ``tolerance_change`` on
the loss change and on the step), and keeps the best iterate: a non-finite loss or a loss
increase ends the run and restores it. The iterations and function evaluations actually run
are returned.

See docs/kinfit.md for the measurements behind the defaults.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from physmotion.body import skeleton
from physmotion.body.contacts import contact_points
from physmotion.body.kinematics import forward_kinematics, rest_offsets
from physmotion.body.rotations import (
    Tensor,
    quat_make_continuous,
    quat_normalize,
    split_yaw,
)
from physmotion.body.shape import ShapeSpace, personal_shape_space
from physmotion.errors import InputError, check_values
from physmotion.fitting.losses import (
    DEFAULT_WEIGHTS,
    GM_SIGMA_PX,
    GROUND_POINTS,
    GROUND_SIGMA_M,
    TERM_UNITS,
    beta_prior,
    ground_contact_loss,
    init_scale,
    keypoint_weights,
    reprojection_loss,
    root_relative_3d_loss,
    scale_prior,
    smoothness_terms,
    weighted_sum,
    world_3d_loss,
)
from physmotion.fitting.pose_prior import PosePrior
from physmotion.fitting.splines import (
    KNOT_EVERY,
    HermiteSpline,
    compose_rotation_offsets,
    evaluate,
    fit_knots,
    hermite_basis,
    knot_frames,
    root_rotation,
    unwrap_yaw,
)
from physmotion.io.artifacts import (
    CAMERA_KEYS,
    Artifact,
    artifact_fps,
    camera_datasets,
    motion_datasets,
    sequence_attrs,
    write_artifact,
)

_LOG = logging.getLogger(__name__)

_MAX_LS = 25
"""Most loss evaluations one strong-Wolfe line search may use (torch's ``max_ls``)."""

DTYPE = torch.float64
"""The fit runs in float64 (SPEC: float32 stalls on this problem)."""

TERMS: tuple[str, ...] = (
    "2d",
    "3d",
    "world3d",
    "scale",
    "beta",
    "gmm",
    "thetaacc",
    "pacc",
    "ground",
)
"""The loss terms of the kinematic fit, in the order they are reported."""

KINFIT_WEIGHT_KEYS: tuple[str, ...] = tuple(f"w_{t}" for t in TERMS)

TUNED_WEIGHTS: dict[str, float] = {"w_beta": 0.5, "w_pacc": 1e-3, "w_ground": 1000.0}
"""Where the kinematic fit's weights differ from Table 6 (``losses.DEFAULT_WEIGHTS``), tuned
on the ``train`` chunks of the default run (docs/kinfit.md): ``w_pacc`` 0.15 -> 1e-3 (with SI
accelerations the paper's value dominates the data terms and shrinks the body), ``w_beta``
5e-3 -> 0.5 (the shape prior is centred on the detected body and holds the size against the
3D term's shrinkage). ``w_ground`` 1000, a ground prior not in the paper
(``losses.ground_contact_loss`` with ``GROUND_POINTS_DEFAULT``): monocular depth is ambiguous
up to the body's size, and without it the fit's root drifts off on 2 of 13 chunks (root error
worse than smooth's; docs/kinfit.md "Ground prior gated by the detections")."""

GROUND_POINTS_DEFAULT = "loaded_flat"
"""``kinfit.ground_points``: the ground prior only on feet the 2D detections show still
(:func:`loaded_feet`), the best-placed one's toe and heel on the floor. The ungated
``lowest`` (each frame's lowest foot point) made the fit tip a foot onto a corner and failed
val chunks; ``foot_flat`` failed the running chunk (docs/kinfit.md)."""

WORLD_3D_WEIGHT = 100.0
"""``w_world3d``, the world-frame 3D term of 3D detections without a camera (backend
``trajectory``; absent elsewhere, so the weight changes nothing for other detections): with
it, 1 cm of error on every one of 24 keypoints costs 0.24, as much as joint accelerations of
about 15 m/s^2 cost the ``pacc`` prior; chosen by that reasoning, not tuned (there is one
force-plate trial)."""

GATE_SPEED = 0.3
"""``kinfit.ground_gate_speed``: a foot is loaded (``ground_points: loaded*``) where its ankle and
ball-of-foot 2D keypoints move slower than this many person-heights per second (0.006 of the
image height per frame at 50 fps; the detections' jitter alone is about 0.01 per frame, hence
the span)."""
GATE_SPAN_S = 0.06
"""``kinfit.ground_gate_span_s``: the gate's speed is measured over +-this (3 frames at 50 fps)."""
GATE_LOWER_M = 0.05
"""``kinfit.ground_gate_lower_m``: and only a foot within this of the base motion's lower foot
(a swing foot still for a moment at its turning point in the image is not loaded); 0: off."""

DEFAULT_CONFIG: dict[str, Any] = {
    "iterations": 250,
    "history_size": 100,
    "lr": 1.0,
    "tolerance_grad": 1e-7,
    "tolerance_change": 1e-9,
    "knot_every": KNOT_EVERY,
    "base": "spline",
    "body": "shape_space",
    "beta_init": "detections",
    "beta_init_max_std": 3.0,
    "beta_prior_center": "detections",
    "min_confidence": 0.3,
    "sigma_px": GM_SIGMA_PX,
    "gmm_approximation": "exact",
    "progress": True,
    "log_every": 50,
    "ground_sigma_m": GROUND_SIGMA_M,
    "ground_points": GROUND_POINTS_DEFAULT,
    "ground_gate_speed": GATE_SPEED,
    "ground_gate_span_s": GATE_SPAN_S,
    "ground_gate_lower_m": GATE_LOWER_M,
    "weights": {k: DEFAULT_WEIGHTS[k] for k in KINFIT_WEIGHT_KEYS if k in DEFAULT_WEIGHTS}
    | TUNED_WEIGHTS
    | {"w_world3d": WORLD_3D_WEIGHT},
}
"""Defaults of the ``kinfit`` config section (the same values as config.yaml)."""

_BASES = ("smooth", "spline")
_BETA_INITS = ("detections", "zero")
_BODIES = ("shape_space", "detected")
"""``kinfit.body``: the learned shape space, or one body: the input motion's proportions with a
free size (:func:`physmotion.body.shape.personal_shape_space`; for metric 3D detections, e.g. a TRC,
whose subject the shape space cannot reproduce)."""
_BETA_CENTERS = ("detections", "mean")


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------


def resolve_config(config: Mapping[str, Any] | None) -> dict[str, Any]:
    """``DEFAULT_CONFIG`` updated by ``config`` (weights merged key by key), checked.

    Raises:
        InputError: an unknown key or weight, or a value out of range, naming ``kinfit.<key>``.
    """
    cfg = {**DEFAULT_CONFIG, "weights": dict(DEFAULT_CONFIG["weights"])}
    for key, value in (config or {}).items():
        if key not in DEFAULT_CONFIG:
            raise InputError(
                f"config kinfit.{key}: unknown key (known: {', '.join(sorted(DEFAULT_CONFIG))})"
            )
        if key == "weights":
            for wk, wv in (value or {}).items():
                if wk not in KINFIT_WEIGHT_KEYS:
                    raise InputError(
                        f"config kinfit.weights.{wk}: unknown weight "
                        f"(known: {', '.join(KINFIT_WEIGHT_KEYS)})"
                    )
                if not (isinstance(wv, (int, float)) and math.isfinite(wv) and wv >= 0):
                    raise InputError(f"config kinfit.weights.{wk} must be >= 0, got {wv!r}")
                cfg["weights"][wk] = float(wv)
        else:
            cfg[key] = value
    checks = {
        "iterations": lambda v: int(v) >= 0,
        "history_size": lambda v: int(v) >= 1,
        "lr": lambda v: float(v) > 0,
        "knot_every": lambda v: int(v) >= 1,
        "base": lambda v: v in _BASES,
        "body": lambda v: v in _BODIES,
        "beta_init": lambda v: v in _BETA_INITS,
        "beta_init_max_std": lambda v: float(v) >= 0,
        "beta_prior_center": lambda v: v in _BETA_CENTERS,
        "min_confidence": lambda v: 0.0 <= float(v) <= 1.0,
        "sigma_px": lambda v: float(v) > 0,
        "ground_sigma_m": lambda v: float(v) > 0,
        "ground_points": lambda v: v in GROUND_POINTS,
        "ground_gate_speed": lambda v: float(v) > 0,
        "ground_gate_span_s": lambda v: float(v) > 0,
        "ground_gate_lower_m": lambda v: float(v) >= 0,
        "gmm_approximation": lambda v: v in ("exact", "max"),
        "tolerance_grad": lambda v: float(v) >= 0,
        "tolerance_change": lambda v: float(v) >= 0,
    }
    check_values(cfg, checks, "kinfit")
    return cfg


# ---------------------------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------------------------


@dataclass
class Detections:
    """One chunk's detections and camera as float64 tensors (SPEC "Artifacts").

    Attributes:
        keypoints2d: (T, 24, 2) px. keypoints3d: (T, 24, 3) camera frame, pelvis-relative, up
            to scale. confidence: (T, 24). K, R: (3, 3); t: (3,). trajectory3d: (T, 24, 3)
            world-frame 3D detections in metres (backend ``trajectory``), or None. NaN entries
            are allowed (masked by the losses).
    """

    keypoints2d: Tensor
    keypoints3d: Tensor
    confidence: Tensor
    K: Tensor
    R: Tensor
    t: Tensor
    trajectory3d: Tensor | None = None

    @property
    def n_frames(self) -> int:
        return int(self.keypoints2d.shape[0])

    @classmethod
    def from_arrays(cls, **arrays: np.ndarray | None) -> Detections:
        """From numpy arrays named like the fields (``trajectory3d`` may be None)."""
        return cls(
            **{
                k: None if v is None else torch.as_tensor(np.asarray(v), dtype=DTYPE)
                for k, v in arrays.items()
            }
        )


@dataclass
class InitialMotion:
    """The smooth stage's motion in the fit's root parametrisation (float64 tensors).

    Attributes:
        root_pos: (T, 3) m. yaw: (T,) unwrapped heading (rad). xy_quat: (T, 4) root tilt.
        local_quat: (T, 23, 4). bone_lengths: (23,) m, the body the motion was built for.
    """

    root_pos: Tensor
    yaw: Tensor
    xy_quat: Tensor
    local_quat: Tensor
    bone_lengths: Tensor

    @property
    def n_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @classmethod
    def from_arrays(
        cls,
        root_pos: np.ndarray,
        local_quat: np.ndarray,
        bone_lengths: np.ndarray,
        yaw_delta: np.ndarray | None = None,
        xy_quat: np.ndarray | None = None,
        root_quat: np.ndarray | None = None,
    ) -> InitialMotion:
        """From the smooth stage's arrays: ``root/yaw_delta`` + ``root/xy_quat``, or (if those
        are absent) the yaw split of ``root_quat``."""
        if yaw_delta is not None and xy_quat is not None:
            yaw = unwrap_yaw(torch.as_tensor(np.asarray(yaw_delta), dtype=DTYPE))
            xy = quat_normalize(torch.as_tensor(np.asarray(xy_quat), dtype=DTYPE))
        elif root_quat is not None:
            yaw_w, xy = split_yaw(torch.as_tensor(np.asarray(root_quat), dtype=DTYPE))
            yaw = torch.as_tensor(np.unwrap(yaw_w.numpy()), dtype=DTYPE)
        else:
            raise ValueError("kinfit: need root/yaw_delta and root/xy_quat, or root_quat")
        local = quat_normalize(torch.as_tensor(np.asarray(local_quat), dtype=DTYPE))
        return cls(
            root_pos=torch.as_tensor(np.asarray(root_pos), dtype=DTYPE),
            yaw=yaw,
            xy_quat=quat_make_continuous(xy, dim=0),
            local_quat=quat_make_continuous(local, dim=0),
            bone_lengths=torch.as_tensor(np.asarray(bone_lengths), dtype=DTYPE),
        )


def check_fit_inputs(
    init: InitialMotion, det: Detections, min_confidence: float, desc: str, min_frames: int
) -> tuple[int, int]:
    """The counted keypoints (2D, 3D) of a chunk a fit can use.

    Raises:
        InputError: detection and motion frame counts differ, fewer than ``min_frames``
            frames, or no keypoint counts.
    """
    n = init.n_frames
    if det.n_frames != n:
        raise InputError(f"{desc}: {det.n_frames} detection frames for a {n}-frame motion")
    if n < min_frames:
        raise InputError(f"{desc}: need at least {min_frames} frames, got {n}")
    n2d, n3d = count_keypoints(det, min_confidence)
    if n2d == 0 and n3d == 0:
        raise InputError(
            f"{desc}: no keypoint has confidence >= {min_confidence} and finite coordinates; "
            "nothing to fit (lower kinfit.min_confidence or check the detections)"
        )
    return n2d, n3d


def count_keypoints(det: Detections, min_confidence: float) -> tuple[int, int]:
    """Counted keypoints (confidence >= ``min_confidence``, finite) in 2D and in 3D."""
    w2, _ = keypoint_weights(det.keypoints2d, det.confidence, min_confidence)
    w3, _ = keypoint_weights(det.keypoints3d, det.confidence, min_confidence)
    return int((w2 > 0).sum()), int((w3 > 0).sum())


def detection_bone_lengths(det: Detections, min_confidence: float) -> np.ndarray | None:
    """(23,) the detections' body (m): per bone, the confidence-weighted median over frames of
    the 3D keypoints' bone length (both ends counted), left/right symmetrised.

    The 3D keypoints are "up to scale", but the simulated detector's (and metric networks')
    are metric within a few per cent. Bones never seen take the template's proportions,
    scaled by the median ratio of the seen ones. ``None`` when no bone is seen.
    """
    kp = det.keypoints3d.numpy()
    conf = np.nan_to_num(det.confidence.numpy(), nan=0.0)
    parents = np.array(skeleton.PARENTS[1:])
    with np.errstate(invalid="ignore"):
        lengths = skeleton.bone_lengths_from_joints(kp)  # (T, 23)
    w = np.minimum(conf[:, 1:], conf[:, parents])
    ok = (w >= max(min_confidence, 1e-9)) & np.isfinite(lengths) & (lengths > 0)
    if not ok.any():
        return None
    out = np.full(skeleton.NUM_BONES, np.nan)
    for b in range(skeleton.NUM_BONES):
        if ok[:, b].any():
            out[b] = _weighted_median(lengths[ok[:, b], b], w[ok[:, b], b])
    seen = np.isfinite(out)
    template = skeleton.TEMPLATE_BONE_LENGTHS
    ratio = float(np.median(out[seen] / template[seen]))
    out = np.where(seen, out, template * ratio)
    return skeleton.symmetric_bone_lengths(out)


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    order = np.argsort(values)
    cw = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cw, 0.5 * cw[-1])])


def initial_beta(
    shape_space: ShapeSpace,
    target_lengths: np.ndarray | None,
    max_std: float = 3.0,
) -> Tensor:
    """(B,) the shape-space projection of ``target_lengths`` (``None``: 0, the mean body),
    each coefficient clipped to ``max_std`` prior standard deviations."""
    b = shape_space.n_components
    if target_lengths is None:
        return torch.zeros(b, dtype=DTYPE)
    beta = shape_space.beta_from_bone_lengths(torch.as_tensor(target_lengths, dtype=DTYPE))
    lim = torch.as_tensor(shape_space.prior_std, dtype=DTYPE) * float(max_std)
    return torch.maximum(torch.minimum(beta, lim), -lim)


def initial_body_beta(
    det: Detections,
    shape_space: ShapeSpace,
    cfg: Mapping[str, Any],
    log: logging.Logger | None = None,
    desc: str = "kinfit",
) -> Tensor:
    """(B,) the kinematic fit's initial ``beta`` (``kinfit.beta_init``): the detections' body
    (:func:`detection_bone_lengths` -> :func:`initial_beta`), or the mean body when
    ``beta_init`` is ``zero`` or no 3D bone is confident; also the shape prior's centre when
    ``beta_prior_center`` is ``detections``. ``cfg``: a resolved ``kinfit`` config."""
    min_conf = float(cfg["min_confidence"])
    lengths = None
    if cfg["beta_init"] == "detections" and count_keypoints(det, min_conf)[1] > 0:
        lengths = detection_bone_lengths(det, min_conf)
        if lengths is None:
            (log or _LOG).warning("%s: no confident 3D bone; starting from the mean body", desc)
    return initial_beta(shape_space, lengths, float(cfg["beta_init_max_std"]))


def rescale_about_camera(root_pos: Tensor, ratio: float, R: Tensor, t: Tensor) -> Tensor:
    """(T, 3) world root positions of the motion scaled by ``ratio`` about the camera centre.

    With the body's bone lengths also scaled by ``ratio`` (same rotations), every joint's
    camera-frame position is scaled by ``ratio``: the 2D projections are unchanged.
    """
    cam = root_pos @ R.T + t
    return (ratio * cam - t) @ R


def spline_approximation(values: Tensor, knot_every: int) -> Tensor:
    """(T, ...) the least-squares spline (``fit_knots(method="lstsq")``) of (T, ...) values."""
    kv, tg = fit_knots(values, knot_every, method="lstsq")
    basis = hermite_basis(knot_frames(values.shape[0], knot_every), dtype=values.dtype)
    return evaluate(kv, tg, basis)


# ---------------------------------------------------------------------------------------------
# The motion model
# ---------------------------------------------------------------------------------------------


@dataclass
class Motion:
    """The model's motion at its current parameters (tensors, differentiable)."""

    root_pos: Tensor
    root_quat: Tensor
    yaw: Tensor
    xy_quat: Tensor
    local_quat: Tensor
    bone_lengths: Tensor
    joints: Tensor
    global_quat: Tensor


class KinematicModel(torch.nn.Module):
    """Spline offsets from a base motion, plus ``beta`` and ``s`` (module docstring).

    Args:
        base: the base motion (its root already moved for the initial body).
        shape_space: the shape space (``bone_lengths(beta)``).
        beta0: (B,) initial shape. scale0: initial detector scale ``s``.
        knot_every: frames between spline knots.
    """

    def __init__(
        self,
        base: InitialMotion,
        shape_space: ShapeSpace,
        beta0: Tensor,
        scale0: float,
        knot_every: int = KNOT_EVERY,
    ):
        super().__init__()
        n = base.n_frames
        self.shape_space = shape_space
        self.register_buffer("base_root_pos", base.root_pos.detach().clone())
        self.register_buffer("base_yaw", base.yaw.detach().clone())
        self.register_buffer("base_xy_quat", base.xy_quat.detach().clone())
        self.register_buffer("base_local_quat", base.local_quat.detach().clone())
        self.root_offset = HermiteSpline.zeros(n, (3,), knot_every, dtype=DTYPE)
        self.yaw_offset = HermiteSpline.zeros(n, (), knot_every, dtype=DTYPE)
        self.xy_offset = HermiteSpline.zeros(n, (2,), knot_every, dtype=DTYPE)
        self.joint_offset = HermiteSpline.zeros(n, (skeleton.NUM_BONES, 3), knot_every, dtype=DTYPE)
        self.beta = torch.nn.Parameter(beta0.detach().clone().to(DTYPE))
        self.scale = torch.nn.Parameter(torch.tensor(float(scale0), dtype=DTYPE))

    @property
    def splines(self) -> dict[str, HermiteSpline]:
        """The offset splines by artifact name."""
        return {
            "root_pos": self.root_offset,
            "yaw": self.yaw_offset,
            "root_xy": self.xy_offset,
            "joints": self.joint_offset,
        }

    def forward(self) -> Motion:
        """The motion at the current parameters."""
        root_pos = self.base_root_pos + self.root_offset()
        yaw = self.base_yaw + self.yaw_offset()
        xy = compose_rotation_offsets(self.base_xy_quat, _tilt(self.xy_offset()))
        root_quat = root_rotation(yaw, xy)
        local = compose_rotation_offsets(self.base_local_quat, self.joint_offset())
        bones = self.shape_space.bone_lengths(self.beta)
        joints, glob = forward_kinematics(root_pos, root_quat, local, rest_offsets(bones))
        return Motion(root_pos, root_quat, yaw, xy, local, bones, joints, glob)


def motion_arrays(m: Motion) -> dict[str, np.ndarray]:
    """A model motion as numpy arrays for the artifact (quaternions sign-continuous)."""
    return {
        "root_pos": m.root_pos.detach().numpy(),
        "root_quat": quat_make_continuous(m.root_quat.detach(), dim=0).numpy(),
        "local_quat": quat_make_continuous(m.local_quat.detach(), dim=0).numpy(),
        "global_quat": quat_make_continuous(m.global_quat.detach(), dim=0).numpy(),
        "bone_lengths": m.bone_lengths.detach().numpy(),
        "joints": m.joints.detach().numpy(),
        "yaw": m.yaw.detach().numpy(),
        "xy_quat": quat_make_continuous(m.xy_quat.detach(), dim=0).numpy(),
    }


def _tilt(offset_xy: Tensor) -> Tensor:
    return torch.cat([offset_xy, torch.zeros_like(offset_xy[..., :1])], dim=-1)


# ---------------------------------------------------------------------------------------------
# The loss
# ---------------------------------------------------------------------------------------------


@dataclass
class KinfitLoss:
    """``L_kin`` of a model: unweighted terms, weights, masks; callable on a model.

    Terms whose weight is 0 are not computed (reported as 0); without a pose prior there is no
    ``gmm`` term. ``beta_center``: the shape prior's centre (``None``: the mean body).

    The detections are constant: their keypoint weights and NaN-free keypoints
    (``losses.keypoint_weights``) are computed once, on first use, per dtype and device, not
    on every evaluation (replace ``det`` by ``dataclasses.replace``, not by assignment).
    """

    det: Detections
    weights: Mapping[str, float]
    fps: float
    shape_space: ShapeSpace
    pose_prior: PosePrior | None = None
    min_confidence: float = 0.3
    sigma_px: float = GM_SIGMA_PX
    gmm_approximation: str = "exact"
    beta_center: Tensor | None = None
    ground_sigma_m: float = GROUND_SIGMA_M
    ground_points: str = "lowest"
    ground_mask: Tensor | None = None
    _weighted: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def weighted_keypoints(self, like: Tensor) -> dict[str, tuple[Tensor, Tensor]]:
        """``{"2d": ..., "3d": ...}``: ``keypoint_weights`` of the detections in the dtype and
        on the device of ``like`` (cached)."""
        key = (like.dtype, str(like.device), float(self.min_confidence))
        if key not in self._weighted:
            d = self.det
            conf = d.confidence.to(dtype=like.dtype, device=like.device)
            pairs = [("2d", d.keypoints2d), ("3d", d.keypoints3d)]
            if d.trajectory3d is not None:
                pairs.append(("world3d", d.trajectory3d))
            self._weighted[key] = {
                name: keypoint_weights(
                    kp.to(dtype=like.dtype, device=like.device), conf, self.min_confidence
                )
                for name, kp in pairs
            }
        return self._weighted[key]

    def terms(
        self,
        motion: Motion,
        scale: Tensor,
        beta: Tensor,
        *,
        local_increments: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """The unweighted terms (``TERMS``) with a nonzero weight.

        ``local_increments``: ``finite_differences.log_increments(motion.local_quat)`` if the
        caller has it already (the physics fit shares it with its finite differences).
        """
        w = self.weights
        d = self.det
        out: dict[str, Tensor] = {}
        world = d.trajectory3d is not None and w["w_world3d"] > 0
        if w["w_2d"] > 0 or w["w_3d"] > 0 or world:
            weighted = self.weighted_keypoints(motion.joints)
        if w["w_2d"] > 0:
            out["2d"] = reprojection_loss(
                motion.joints,
                None,
                None,
                d.K,
                d.R,
                d.t,
                sigma_px=self.sigma_px,
                weighted=weighted["2d"],
            )
        if w["w_3d"] > 0:
            out["3d"] = root_relative_3d_loss(
                motion.joints, None, None, d.R, scale, weighted=weighted["3d"]
            )
        if world:
            out["world3d"] = world_3d_loss(motion.joints, None, None, weighted=weighted["world3d"])
        if w["w_scale"] > 0:
            out["scale"] = scale_prior(scale)
        if w["w_beta"] > 0:
            centred = beta if self.beta_center is None else beta - self.beta_center
            out["beta"] = beta_prior(centred, self.shape_space.prior_std)
        if w["w_gmm"] > 0 and self.pose_prior is not None:
            feats = self.pose_prior.features_from_quat(motion.local_quat)
            out["gmm"] = self.pose_prior.negative_log_likelihood(
                feats,
                self.gmm_approximation,  # type: ignore[arg-type]
            ).mean()
        if (w["w_thetaacc"] > 0 or w["w_pacc"] > 0) and motion.joints.shape[0] >= 3:
            smooth = smoothness_terms(
                motion.local_quat, motion.joints, self.fps, increments=local_increments
            )
            for name in ("thetaacc", "pacc"):
                if w[f"w_{name}"] > 0:
                    out[name] = smooth[name]
        if w["w_ground"] > 0:
            points = contact_points(motion.joints, motion.global_quat, motion.bone_lengths)
            out["ground"] = ground_contact_loss(
                points, self.ground_sigma_m, self.ground_points, self.ground_mask
            )
        return out

    def __call__(self, model: KinematicModel) -> tuple[Tensor, dict[str, Tensor]]:
        """Total loss and the weighted terms by name."""
        motion = model()
        terms = self.terms(motion, model.scale, model.beta)
        if not terms:
            zero = model.scale * 0.0
            return zero, {}
        return weighted_sum(terms, self.weights)


# ---------------------------------------------------------------------------------------------
# L-BFGS
# ---------------------------------------------------------------------------------------------


@dataclass
class OptimResult:
    """What :func:`run_lbfgs` did.

    Attributes:
        iterations: L-BFGS iterations run (each accepted line-search step counts once).
        evaluations: loss-and-gradient evaluations (closure calls that computed).
        history: ``{"total": [...], term: [...]}`` weighted values at the start (entry 0) and
            after each iteration (float lists of length ``iterations + 1``; a term absent
            from the loss is 0).
        best_iteration: the iteration whose parameters were kept.
        stop_reason: ``iterations``, ``tolerance_grad``, ``tolerance_change``, ``diverged``.
        seconds: wall time of the loop.
    """

    iterations: int
    evaluations: int
    history: dict[str, list[float]]
    best_iteration: int
    stop_reason: str
    seconds: float
    messages: list[str] = field(default_factory=list)


class _CachedClosure:
    """An L-BFGS closure that caches its last few evaluations by parameter values.

    ``torch.optim.LBFGS.step`` starts by evaluating the loss at the current parameters,
    which, when stepping one iteration at a time, is the point the previous line search
    accepted: usually already evaluated. A cache hit restores the gradient and returns the
    stored loss without recomputing.
    """

    def __init__(
        self,
        params: list[torch.nn.Parameter],
        loss_fn: Callable[[], tuple[Tensor, dict[str, Tensor]]],
        size: int = 32,
    ):
        self.params = params
        self.loss_fn = loss_fn
        self.size = size
        self.cache: list[tuple[Tensor, Tensor, float, dict[str, float]]] = []
        self.evaluations = 0
        self.last: tuple[float, dict[str, float]] = (math.nan, {})

    def _flat(self) -> Tensor:
        return torch.cat([p.detach().reshape(-1) for p in self.params])

    def lookup(self, x: Tensor) -> tuple[Tensor, float, dict[str, float]] | None:
        for cx, grad, loss, terms in reversed(self.cache):
            if torch.equal(cx, x):
                return grad, loss, terms
        return None

    def __call__(self) -> Tensor:
        x = self._flat()
        hit = self.lookup(x)
        if hit is not None:
            grad, loss, terms = hit
            offset = 0
            for p in self.params:
                n = p.numel()
                p.grad = grad[offset : offset + n].view_as(p).clone()
                offset += n
            self.last = (loss, terms)
            return torch.tensor(loss, dtype=DTYPE)
        for p in self.params:
            p.grad = None
        total, weighted = self.loss_fn()
        if total.requires_grad:
            total.backward()
        grads = []
        for p in self.params:
            g = p.grad if p.grad is not None else torch.zeros_like(p)
            p.grad = g
            grads.append(g.reshape(-1))
        loss = float(total.detach())
        terms = {k: float(v.detach()) for k, v in weighted.items()}
        grad = torch.cat(grads).detach().clone()
        if not math.isfinite(loss) or not bool(torch.isfinite(grad).all()):
            # A non-finite value must not poison the L-BFGS history: report +inf, zero grad.
            for p in self.params:
                p.grad = torch.zeros_like(p)
            loss = math.inf
        self.evaluations += 1
        self.cache.append((x, grad, loss, terms))
        if len(self.cache) > self.size:
            self.cache.pop(0)
        self.last = (loss, terms)
        return torch.tensor(loss, dtype=DTYPE)


def run_lbfgs(
    model: torch.nn.Module,
    loss_fn: Callable[[], tuple[Tensor, dict[str, Tensor]]],
    iterations: int,
    *,
    history_size: int = 100,
    lr: float = 1.0,
    tolerance_grad: float = 1e-7,
    tolerance_change: float = 1e-9,
    term_names: tuple[str, ...] = TERMS,
    progress: bool = False,
    desc: str = "kinfit",
    log: logging.Logger | None = None,
    log_every: int = 50,
) -> OptimResult:
    """Minimise ``loss_fn()`` over ``model``'s parameters with L-BFGS (strong Wolfe), keeping
    the best iterate (module docstring). ``model`` ends at the kept parameters.

    Raises:
        InputError: if the loss at the start is not finite.
    """
    log = log or _LOG
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.LBFGS(
        params,
        lr=lr,
        max_iter=1,
        # One iteration per step; the line search may use up to _MAX_LS evaluations (torch's
        # default max_ls; with max_eval left at None it would be max_iter * 5 // 4 = 1).
        max_eval=1 + _MAX_LS,
        tolerance_grad=tolerance_grad,
        tolerance_change=tolerance_change,
        history_size=history_size,
        line_search_fn="strong_wolfe",
    )
    closure = _CachedClosure(params, loss_fn)
    start = time.perf_counter()
    closure()
    loss0, terms0 = closure.last
    if not math.isfinite(loss0):
        raise InputError(f"{desc}: the loss at the initial motion is not finite ({loss0})")
    history: dict[str, list[float]] = {"total": [loss0]}
    for name in term_names:
        history[name] = [terms0.get(name, 0.0)]
    best_loss, best_iter = loss0, 0
    best_params = [p.detach().clone() for p in params]
    prev_loss = loss0
    stop = "iterations"
    done = 0
    bar = tqdm(
        total=iterations,
        desc=desc,
        file=sys.stderr,
        disable=not progress,
        mininterval=1.0,
        dynamic_ncols=True,
    )
    try:
        for it in range(1, iterations + 1):
            grad = torch.cat([p.grad.reshape(-1) for p in params])
            if float(grad.abs().max()) <= tolerance_grad:
                stop = "tolerance_grad"
                break
            opt.step(closure)
            # The point the line search accepted (evaluated during the search: a cache hit).
            closure()
            loss, terms = closure.last
            done = it
            history["total"].append(loss)
            for name in term_names:
                history[name].append(terms.get(name, 0.0) if math.isfinite(loss) else math.nan)
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.6g}", refresh=False)
            if log_every and it % log_every == 0:
                log.info("%s: iteration %d, loss %.6g", desc, it, loss)
            if not math.isfinite(loss) or loss > prev_loss:
                stop = "diverged"
                log.warning(
                    "%s: iteration %d: loss %.6g after %.6g (%s); keeping iteration %d",
                    desc,
                    it,
                    loss,
                    prev_loss,
                    "not finite" if not math.isfinite(loss) else "increase",
                    best_iter,
                )
                break
            if loss < best_loss:
                best_loss, best_iter = loss, it
                best_params = [p.detach().clone() for p in params]
            state = opt.state[params[0]]
            step = state.get("d")
            t = state.get("t")
            if abs(prev_loss - loss) < tolerance_change or (
                step is not None
                and t is not None
                and float(step.abs().max()) * t <= tolerance_change
            ):
                stop = "tolerance_change"
                prev_loss = loss
                break
            prev_loss = loss
    finally:
        bar.close()
    with torch.no_grad():
        for p, b in zip(params, best_params, strict=True):
            p.copy_(b)
    return OptimResult(
        iterations=done,
        evaluations=closure.evaluations,
        history=history,
        best_iteration=best_iter,
        stop_reason=stop,
        seconds=time.perf_counter() - start,
    )


# ---------------------------------------------------------------------------------------------
# The fit of one chunk
# ---------------------------------------------------------------------------------------------


@dataclass
class KinfitResult:
    """The fitted motion (float64 numpy) and the fit's record."""

    motion: dict[str, np.ndarray]
    beta: np.ndarray
    scale: float
    splines: dict[str, tuple[np.ndarray, np.ndarray]]
    knots: np.ndarray
    base_root_pos: np.ndarray
    optim: OptimResult
    info: dict[str, Any]


@dataclass
class FitSetup:
    """A model at the fit's starting point and its kinematic loss (:func:`prepare_fit`)."""

    model: KinematicModel
    loss: KinfitLoss
    base: InitialMotion
    info: dict[str, Any]


def _span_speed(points: np.ndarray, k: int) -> np.ndarray:
    """(T,) per frame the largest over the (T, n, D) points of |p(t+k) - p(t-k)| / (2k) (per
    frame; clipped at the ends); NaN points are ignored (all NaN: NaN)."""
    n = points.shape[0]
    idx = np.arange(n)
    a, b = np.clip(idx + k, 0, n - 1), np.clip(idx - k, 0, n - 1)
    d = np.linalg.norm(points[a] - points[b], axis=-1) / np.maximum(a - b, 1)[:, None]
    return np.where(np.isnan(d).all(axis=1), np.nan, np.nanmax(np.nan_to_num(d, nan=-1.0), 1))


def loaded_feet(
    det: Detections, base_joints: Tensor, fps: float, cfg: Mapping[str, Any], min_conf: float
) -> Tensor:
    """(T, 2) bool: the left / right foot is loaded, i.e. nearly still in the image (the gate of
    ``ground_points: loaded``, ``loaded_flat``; docs/kinfit.md "Ground prior gated by the
    detections").

    A foot's speed is the larger of its ankle's and ball-of-foot's 2D keypoint speeds over
    +-``ground_gate_span_s``, in person-heights per second (the median over frames of the
    detections' vertical extent); keypoints under ``min_conf`` are unknown, and a foot with
    neither is unloaded. Loaded: slower than ``ground_gate_speed`` and, where
    ``ground_gate_lower_m`` > 0, within that height of the base motion's lower foot.
    """
    k = max(1, round(float(cfg["ground_gate_span_s"]) * fps))
    kp = det.keypoints2d.numpy().copy()
    kp[~(det.confidence.numpy() >= min_conf)] = np.nan
    ys = kp[..., 1]
    finite = np.isfinite(ys).any(axis=1)
    if not finite.any():
        return torch.zeros((kp.shape[0], 2), dtype=torch.bool)
    height = float(np.median(np.nanmax(ys[finite], 1) - np.nanmin(ys[finite], 1)))
    feet = ((7, 10), (8, 11))  # (ankle, ball of the foot) left, right
    speeds = np.stack([_span_speed(kp[:, list(f)], k) for f in feet], 1)
    speeds = np.nan_to_num(speeds * fps / max(height, 1e-9), nan=np.inf)
    loaded = speeds < float(cfg["ground_gate_speed"])
    lower = float(cfg["ground_gate_lower_m"])
    if lower > 0:
        j = base_joints.detach().numpy()
        z = np.stack([j[:, list(f), 2].min(1) for f in feet], 1)
        loaded &= z <= z.min(1, keepdims=True) + lower
    return torch.as_tensor(loaded)


def prepare_fit(
    init: InitialMotion,
    det: Detections,
    shape_space: ShapeSpace,
    pose_prior: PosePrior | None,
    fps: float,
    cfg: Mapping[str, Any],
    log: logging.Logger,
    desc: str,
) -> FitSetup:
    """The initial body, the base motion moved for it, ``s0``, the model and ``L_kin``
    (module docstring, "Initial body"); ``cfg`` a resolved ``kinfit`` config."""
    knot_every = int(cfg["knot_every"])
    min_conf = float(cfg["min_confidence"])
    n2d, n3d = count_keypoints(det, min_conf)

    # Initial body and the base motion moved for it.
    beta0 = initial_body_beta(det, shape_space, cfg, log, desc)
    bones0 = shape_space.bone_lengths(beta0)
    ratio = float(torch.exp(torch.log(bones0 / init.bone_lengths).mean()))
    root0 = rescale_about_camera(init.root_pos, ratio, det.R, det.t)
    base = InitialMotion(root0, init.yaw, init.xy_quat, init.local_quat, init.bone_lengths)
    if cfg["base"] == "spline":
        base = InitialMotion(
            spline_approximation(base.root_pos, knot_every),
            spline_approximation(base.yaw, knot_every),
            quat_normalize(spline_approximation(base.xy_quat, knot_every)),
            quat_normalize(spline_approximation(base.local_quat, knot_every)),
            base.bone_lengths,
        )
    # The scale's closed form against the initial body.
    with torch.no_grad():
        q0 = root_rotation(base.yaw, base.xy_quat)
        j0, _ = forward_kinematics(base.root_pos, q0, base.local_quat, rest_offsets(bones0))
        if n3d > 0:
            scale0 = float(init_scale(j0, det.keypoints3d, det.confidence, det.R, False, min_conf))
        else:
            scale0 = 1.0
    if not math.isfinite(scale0) or scale0 <= 0:
        log.warning("%s: initial scale %.4g unusable; starting from 1", desc, scale0)
        scale0 = 1.0

    model = KinematicModel(base, shape_space, beta0, scale0, knot_every)
    loss = KinfitLoss(
        det,
        cfg["weights"],
        fps,
        shape_space,
        pose_prior,
        min_conf,
        float(cfg["sigma_px"]),
        str(cfg["gmm_approximation"]),
        beta0.clone() if cfg["beta_prior_center"] == "detections" else None,
        ground_sigma_m=float(cfg["ground_sigma_m"]),
        ground_points=str(cfg["ground_points"]),
        ground_mask=loaded_feet(det, j0, fps, cfg, min_conf)
        if str(cfg["ground_points"]).startswith("loaded")
        else None,
    )
    if loss.ground_mask is not None:
        log.info(
            "%s: ground prior gate: loaded fraction left %.2f, right %.2f",
            desc,
            *loss.ground_mask.double().mean(0).tolist(),
        )
    log.info(
        "%s: %d frames, %d knots, %d parameters; initial body: mean bone %.4f m (IK %.4f m, "
        "size ratio %.4f), s0 %.4f; counted keypoints 2D %d, 3D %d",
        desc,
        init.n_frames,
        model.root_offset.n_knots,
        sum(p.numel() for p in model.parameters()),
        float(bones0.mean()),
        float(init.bone_lengths.mean()),
        ratio,
        scale0,
        n2d,
        n3d,
    )
    return FitSetup(
        model,
        loss,
        base,
        {
            "size_ratio_init": ratio,
            "beta_init": beta0.numpy().tolist(),
            "scale_init": scale0,
            "counted_keypoints_2d": n2d,
            "counted_keypoints_3d": n3d,
        },
    )


def fit_kinematics(
    init: InitialMotion,
    det: Detections,
    shape_space: ShapeSpace,
    pose_prior: PosePrior | None,
    fps: float,
    config: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
    desc: str = "kinfit",
) -> KinfitResult:
    """Fit one chunk (module docstring). ``config``: the ``kinfit`` section (see
    :data:`DEFAULT_CONFIG`).

    Raises:
        InputError: detections with no counted keypoint, mismatched frame counts, a
            non-finite initial loss, or a non-finite result (nothing is returned then).
    """
    log = log or _LOG
    cfg = resolve_config(config)
    check_fit_inputs(init, det, float(cfg["min_confidence"]), desc, min_frames=2)
    setup = prepare_fit(init, det, shape_space, pose_prior, fps, cfg, log, desc)
    model, loss = setup.model, setup.loss
    result = run_lbfgs(
        model,
        lambda: loss(model),
        int(cfg["iterations"]),
        history_size=int(cfg["history_size"]),
        lr=float(cfg["lr"]),
        tolerance_grad=float(cfg["tolerance_grad"]),
        tolerance_change=float(cfg["tolerance_change"]),
        progress=bool(cfg["progress"]),
        desc=desc,
        log=log,
        log_every=int(cfg["log_every"]),
    )
    with torch.no_grad():
        m = model()
    motion = motion_arrays(m)
    beta = model.beta.detach().numpy().copy()
    scale = float(model.scale.detach())
    bad = [k for k, v in motion.items() if not np.isfinite(v).all()]
    if bad or not np.isfinite(beta).all() or not math.isfinite(scale):
        raise InputError(f"{desc}: the fit produced non-finite values ({', '.join(bad)})")
    h = result.history["total"]
    log.info(
        "%s: %d iterations, %d evaluations, %.1f s (%s); loss %.6g -> %.6g (best iteration %d); "
        "mean bone %.4f m, s %.4f",
        desc,
        result.iterations,
        result.evaluations,
        result.seconds,
        result.stop_reason,
        h[0],
        h[result.best_iteration],
        result.best_iteration,
        float(m.bone_lengths.mean()),
        scale,
    )
    splines = {
        name: (s.knot_values.detach().numpy().copy(), s.tangents.detach().numpy().copy())
        for name, s in model.splines.items()
    }
    return KinfitResult(
        motion=motion,
        beta=beta,
        scale=scale,
        splines=splines,
        knots=model.root_offset.knots.numpy().astype(np.int64),
        base_root_pos=setup.base.root_pos.numpy(),
        optim=result,
        info=setup.info,
    )


# ---------------------------------------------------------------------------------------------
# The stage
# ---------------------------------------------------------------------------------------------


@dataclass
class FitInputs:
    """What a fit stage reads: its start motion's artifact, the detections, the priors."""

    source: Artifact
    fps: float
    motion: InitialMotion
    det: Detections
    camera_source: Artifact
    shape_space: ShapeSpace
    pose_prior: PosePrior | None
    desc: str


def read_fit_inputs(
    motion_path: str | os.PathLike,
    keypoints_path: str | os.PathLike,
    shape_space_path: str | os.PathLike,
    pose_prior_path: str | os.PathLike | None,
    stage: str,
    fps: float | None = None,
    log: logging.Logger | None = None,
    body: str = "shape_space",
) -> FitInputs:
    """A fit's inputs: the motion (smooth.h5 or kinfit.h5, with ``root/yaw_delta`` and
    ``root/xy_quat`` where present), the detections with the camera (the motion artifact's,
    else the keypoints'), the shape space and pose prior; ``desc`` names the chunk.

    ``body: detected`` (``kinfit.body``): the shape space is replaced by the one-body space of
    the motion artifact's ``shape/personal_mean`` (a kinfit.h5 made so) or else its
    ``bone_lengths`` (:func:`physmotion.body.shape.personal_shape_space`).

    Raises:
        InputError: the two artifacts' frame rates differ.
    """
    src = Artifact(motion_path)
    kp = Artifact(keypoints_path)
    in_fps = artifact_fps(src, fps, log or _LOG)
    if abs(kp.fps - in_fps) > 1e-9:
        raise InputError(f"{keypoints_path}: fps {kp.fps} differs from {motion_path}'s {in_fps}")
    motion = InitialMotion.from_arrays(
        src.read("root_pos"),
        src.read("local_quat"),
        src.read("bone_lengths"),
        yaw_delta=src.read("root/yaw_delta") if "root/yaw_delta" in src else None,
        xy_quat=src.read("root/xy_quat") if "root/xy_quat" in src else None,
        root_quat=src.read("root_quat"),
    )
    camera_src = src if all(k in src for k in CAMERA_KEYS[:3]) else kp
    det = Detections.from_arrays(
        keypoints2d=kp.read("keypoints2d"),
        keypoints3d=kp.read("keypoints3d"),
        confidence=kp.read("confidence"),
        K=camera_src.read("camera/K"),
        R=camera_src.read("camera/R"),
        t=camera_src.read("camera/t").reshape(3),
        trajectory3d=kp.read("trajectory3d") if "trajectory3d" in kp else None,
    )
    chunk = "/".join(str(src.attrs[k]) for k in ("subject", "sequence", "chunk") if k in src.attrs)
    shape_space = ShapeSpace.load(shape_space_path)
    if body == "detected":
        name = "shape/personal_mean" if "shape/personal_mean" in src else "bone_lengths"
        shape_space = personal_shape_space(shape_space, src.read(name))
    return FitInputs(
        source=src,
        fps=in_fps,
        motion=motion,
        det=det,
        camera_source=camera_src,
        shape_space=shape_space,
        pose_prior=PosePrior.load(pose_prior_path) if pose_prior_path is not None else None,
        desc=f"{stage} {chunk}".strip(),
    )


FITTED_FLOAT64: tuple[str, ...] = ("root/yaw_delta", "shape/beta", "shape/personal_mean", "scale")
"""The datasets of :func:`fitted_motion_datasets` kept in float64."""


def fitted_motion_datasets(
    motion: Mapping[str, np.ndarray], beta: np.ndarray, scale: float
) -> dict[str, tuple[np.ndarray, str]]:
    """A fit's motion datasets: those of every motion stage, ``root/yaw_delta`` and
    ``root/xy_quat`` (as the smooth stage, so a later fit can start from it), ``shape/beta``
    and ``scale``."""
    yaw = motion["yaw"]
    return {
        **motion_datasets(motion),
        "root/yaw_delta": (np.concatenate([yaw[:1], np.diff(yaw)]), "rad"),
        "root/xy_quat": (motion["xy_quat"], "1"),
        "shape/beta": (beta, "1: shape-space coefficients (beta[0] log size)"),
        "scale": (np.asarray(scale), "1: detector 3D scale s"),
    }


def loss_datasets(
    history: Mapping[str, Sequence[float]], term_units: Mapping[str, str]
) -> dict[str, tuple[np.ndarray, str]]:
    """``loss/<term>`` and ``loss/total`` (float64) from an :class:`OptimResult` history,
    each with its unit: ``w_<term> x (<the unweighted term's unit>)``."""
    out = {}
    for name, values in history.items():
        if name == "total":
            unit = "weighted loss"
        elif name == "gmm":
            unit = "w_gmm x (nats: -log p_GMM, mean over frames)"
        else:
            unit = f"w_{name} x ({term_units.get(name, '')})"
        out[f"loss/{name}"] = (np.asarray(values, dtype=np.float64), unit)
    return out


_SPLINE_UNITS = {
    "root_pos": ("m", "m/frame"),
    "yaw": ("rad", "rad/frame"),
    "root_xy": ("rad: axis-angle about the root's x, y", "rad/frame"),
    "joints": ("rad: axis-angle, right-multiplied", "rad/frame"),
}


def make_kinfit_artifact(
    smooth_path: str | os.PathLike,
    keypoints_path: str | os.PathLike,
    shape_space_path: str | os.PathLike,
    pose_prior_path: str | os.PathLike | None,
    out_path: str | os.PathLike,
    kinfit_config: Mapping[str, Any] | None = None,
    fps: float | None = None,
    metadata: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
) -> KinfitResult:
    """The ``kinfit`` stage: ``smooth.h5`` + ``keypoints.h5`` + priors -> ``kinfit.h5``.

    Writes the motion datasets (``joints``, ``root_pos``, ``root_quat``, ``local_quat``,
    ``global_quat``, ``bone_lengths``), ``root/yaw_delta`` and ``root/xy_quat`` (as the smooth
    stage, so a later fit can start from this one), ``shape/beta``, ``scale``,
    ``spline/knots`` and ``spline/<name>/knot_values|tangents`` (offsets from
    ``spline/base_root_pos`` and the input's rotations), ``loss/<term>`` and ``loss/total``
    (weighted, per iteration, entry 0 the start), ``camera/*``; root attributes
    ``iterations``, ``evaluations``, ``best_iteration``, ``stop_reason``, ``fit_seconds``.
    """
    log = log or _LOG
    cfg = resolve_config(kinfit_config)
    inp = read_fit_inputs(
        smooth_path,
        keypoints_path,
        shape_space_path,
        pose_prior_path,
        "kinfit",
        fps,
        log,
        body=str(cfg["body"]),
    )
    res = fit_kinematics(
        inp.motion, inp.det, inp.shape_space, inp.pose_prior, inp.fps, cfg, log, inp.desc
    )
    datasets = {
        **fitted_motion_datasets(res.motion, res.beta, res.scale),
        "spline/knots": (res.knots, "frame"),
        "spline/base_root_pos": (res.base_root_pos, "m"),
    }
    for name, (values, tangents) in res.splines.items():
        vu, tu = _SPLINE_UNITS[name]
        datasets[f"spline/{name}/knot_values"] = (values, vu)
        datasets[f"spline/{name}/tangents"] = (tangents, tu)
    datasets.update(loss_datasets(res.optim.history, TERM_UNITS))
    datasets.update(camera_datasets(inp.camera_source))
    if cfg["body"] == "detected":  # the one-body space beta is relative to (for physfit)
        datasets["shape/personal_mean"] = (inp.shape_space.mean, "m: kinfit.body detected")
    spline_keys = [k for k in datasets if k.startswith("spline/") and k != "spline/knots"]
    write_artifact(
        out_path,
        stage="kinfit",
        fps=inp.fps,
        datasets=datasets,
        config=cfg,
        inputs=[str(p) for p in (smooth_path, keypoints_path, shape_space_path, pose_prior_path)],
        attrs={
            **sequence_attrs(inp.source, metadata),
            "iterations": res.optim.iterations,
            "evaluations": res.optim.evaluations,
            "best_iteration": res.optim.best_iteration,
            "stop_reason": res.optim.stop_reason,
            "fit_seconds": res.optim.seconds,
            "spline_base": cfg["base"],
            "size_ratio_init": res.info["size_ratio_init"],
            "scale_init": res.info["scale_init"],
        },
        float64=[
            *FITTED_FLOAT64,
            *spline_keys,
            *(f"loss/{n}" for n in res.optim.history),
        ],
    )
    return res
