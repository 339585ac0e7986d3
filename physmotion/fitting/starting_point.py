"""Where a fit's kinematic model starts (paper section 3.1, "Initial body").

**The kinematic fit's start** (:func:`prepare_fit`, ``beta_init: detections``): the IK built the
motion at the template body's size (section 3.1: "the global scale of the person is
approximated using the mean bone length"), while the simulated (and most real) 3D detections
are close to metric. The initial ``beta`` is the shape-space projection of the detections'
confidence-weighted median bone lengths, clipped to ``beta_init_max_std`` prior standard
deviations, and the base motion is scaled about the camera centre by the resulting size ratio
``k`` (camera-frame root times ``k``), which leaves every 2D projection unchanged.
``beta_init: zero`` starts from the mean body (and moves the root likewise). The shape prior is
centred on the initial ``beta`` (``beta_prior_center: detections``) or on the mean body
(``mean``, the paper's). ``s`` starts at the closed-form least-squares value
(``losses.init_scale``) against the initial body. The base is the least-squares spline
approximation of the moved motion (``base: spline``, the default: the whole motion is then a
spline with a knot every 8 frames, as in the paper), or that motion itself (``base: smooth``).
The physics fit's ablation ``init: smooth`` starts the same way.

**What the kinematic fit chose** (:class:`KinfitChoices`, :func:`prepare_from_kinfit`): the
physics fit (``init: kinfit``) starts from the kinematic fit's result with its ``beta``, ``s``,
shape prior centre and settings, all read from ``kinfit.h5`` (docs/artifacts.md), not
recomputed.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from physmotion.body import skeleton
from physmotion.body.contacts import contact_points
from physmotion.body.kinematics import forward_kinematics, rest_offsets
from physmotion.body.rotations import Tensor, quat_normalize
from physmotion.body.shape import ShapeSpace
from physmotion.errors import InputError
from physmotion.fitting.ground_prior import ground_depth_factor, loaded_feet
from physmotion.fitting.inputs import DTYPE, Detections, InitialMotion, count_keypoints
from physmotion.fitting.kinematic_loss import KinematicLoss, kinematic_loss
from physmotion.fitting.kinematic_settings import resolve_config
from physmotion.fitting.losses import init_scale
from physmotion.fitting.motion_model import KinematicModel
from physmotion.fitting.pose_prior import PosePrior
from physmotion.fitting.splines import root_rotation, spline_approximation
from physmotion.io.artifacts import Artifact

_LOG = logging.getLogger(__name__)

PRIOR_CENTER = "shape/beta_prior_center"
"""The ``kinfit.h5`` dataset of the shape prior's centre the kinematic fit used."""


# ---------------------------------------------------------------------------------------------
# The initial body
# ---------------------------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------------------------
# The kinematic fit's start
# ---------------------------------------------------------------------------------------------


@dataclass
class FitSetup:
    """A model at a fit's starting point and its kinematic loss (:func:`prepare_fit`,
    :func:`prepare_from_kinfit`)."""

    model: KinematicModel
    loss: KinematicLoss
    base: InitialMotion
    info: dict[str, Any]


def moved_base(
    init: InitialMotion, bones0: Tensor, det: Detections, knot_every: int, base: str
) -> tuple[InitialMotion, float]:
    """The base motion for the initial body ``bones0`` (23,) and the size ratio ``k``: the root
    moved about the camera by ``k`` (:func:`rescale_about_camera`), then for ``base: spline``
    the least-squares spline of every part (module docstring)."""
    ratio = float(torch.exp(torch.log(bones0 / init.bone_lengths).mean()))
    root0 = rescale_about_camera(init.root_pos, ratio, det.R, det.t)
    moved = InitialMotion(root0, init.yaw, init.xy_quat, init.local_quat, init.bone_lengths)
    if base == "spline":
        moved = InitialMotion(
            spline_approximation(moved.root_pos, knot_every),
            spline_approximation(moved.yaw, knot_every),
            quat_normalize(spline_approximation(moved.xy_quat, knot_every)),
            quat_normalize(spline_approximation(moved.local_quat, knot_every)),
            moved.bone_lengths,
        )
    return moved, ratio


def initial_scale(
    base: InitialMotion,
    bones0: Tensor,
    det: Detections,
    min_conf: float,
    log: logging.Logger,
    desc: str,
) -> tuple[float, Tensor]:
    """``s0``, the detector scale's closed form against the initial body (1 without counted
    3D keypoints or where unusable), and the base motion's joints (T, 24, 3) at that body."""
    with torch.no_grad():
        q0 = root_rotation(base.yaw, base.xy_quat)
        j0, _ = forward_kinematics(base.root_pos, q0, base.local_quat, rest_offsets(bones0))
        if count_keypoints(det, min_conf)[1] > 0:
            scale0 = float(init_scale(j0, det.keypoints3d, det.confidence, det.R, False, min_conf))
        else:
            scale0 = 1.0
    if not math.isfinite(scale0) or scale0 <= 0:
        log.warning("%s: initial scale %.4g unusable; starting from 1", desc, scale0)
        scale0 = 1.0
    return scale0, j0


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
    (module docstring); ``cfg`` a resolved ``kinfit`` config (its ``weights`` those of
    ``L_kin``)."""
    knot_every = int(cfg["knot_every"])
    min_conf = float(cfg["min_confidence"])
    n2d, n3d = count_keypoints(det, min_conf)
    beta0 = initial_body_beta(det, shape_space, cfg, log, desc)
    bones0 = shape_space.bone_lengths(beta0)
    base, ratio = moved_base(init, bones0, det, knot_every, str(cfg["base"]))
    scale0, j0 = initial_scale(base, bones0, det, min_conf, log, desc)
    depth = 1.0
    if cfg["depth_init"] == "ground" and float(cfg["weights"]["w_ground"]) > 0:
        depth = ground_depth_start(base, bones0, det, fps, cfg, log, desc)
    if depth != 1.0:  # the body scaled about the camera: same 2D, feet on the floor
        root = rescale_about_camera(base.root_pos, depth, det.R, det.t)
        base = InitialMotion(root, base.yaw, base.xy_quat, base.local_quat, base.bone_lengths)
        beta0 = beta0.clone()
        beta0[0] += math.log(depth)
        bones0 = shape_space.bone_lengths(beta0)
        scale0, j0 = initial_scale(base, bones0, det, min_conf, log, desc)
    model = KinematicModel(base, shape_space, beta0, scale0, knot_every)
    center = beta0.clone() if cfg["beta_prior_center"] == "detections" else None
    loss = kinematic_loss(det, cfg, fps, shape_space, pose_prior, center, j0, log, desc)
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
    info = {
        "size_ratio_init": ratio,
        "depth_factor_init": depth,
        "beta_init": beta0.numpy().tolist(),
        "scale_init": scale0,
        "counted_keypoints_2d": n2d,
        "counted_keypoints_3d": n3d,
    }
    return FitSetup(model, loss, base, info)


def ground_depth_start(
    base: InitialMotion,
    bones0: Tensor,
    det: Detections,
    fps: float,
    cfg: Mapping[str, Any],
    log: logging.Logger,
    desc: str,
) -> float:
    """``kinfit.depth_init: ground``: the factor by which to scale the start (root about the
    camera, body size alike; no 2D projection changes) so that its feet best meet the ground
    prior (``ground_prior.ground_depth_factor``, the prior's own points, scale and gate).

    Why: the start's depth is the IK's, times the detected-to-IK size ratio; a detector whose
    3D bones are short (BlazePose: arms 13-18 %) puts the start 10-12 % too near, with the feet
    so far above the floor that the saturating ground prior barely pulls them down
    (docs/kinfit.md "A start the ground agrees with")."""
    mode = str(cfg["ground_points"])
    with torch.no_grad():
        q0 = root_rotation(base.yaw, base.xy_quat)
        j0, glob = forward_kinematics(base.root_pos, q0, base.local_quat, rest_offsets(bones0))
        points = contact_points(j0, glob, bones0)
    mask = None
    if mode.startswith("loaded"):
        mask = loaded_feet(det, j0, fps, cfg, float(cfg["min_confidence"]))
    center = -(det.R.T @ det.t)
    lam, best, at_one = ground_depth_factor(
        points,
        center,
        float(cfg["ground_sigma_m"]),
        mode,
        mask,
        float(cfg["depth_init_max_change"]),
    )
    log.info(
        "%s: ground-consistent start: body and root scaled about the camera by %.4f "
        "(ground loss %.3g -> %.3g)",
        desc,
        lam,
        at_one,
        best,
    )
    return lam


def prior_center(loss: KinematicLoss) -> np.ndarray:
    """(B,) the shape prior's centre of ``loss`` (the mean body, 0, where it has none)."""
    if loss.beta_center is None:
        return np.zeros(loss.shape_space.n_components)
    return loss.beta_center.detach().numpy().copy()


# ---------------------------------------------------------------------------------------------
# What the kinematic fit chose
# ---------------------------------------------------------------------------------------------


@dataclass
class KinfitChoices:
    """What the kinematic fit chose, as the physics fit starts from it (``init: kinfit``).

    Attributes:
        beta: (B,) the fitted shape. scale: the fitted detector scale ``s``.
        beta_prior_center: (B,) the shape prior's centre the kinematic fit used (0: the mean
            body). config: its resolved ``kinfit`` settings.
    """

    beta: Tensor
    scale: float
    beta_prior_center: Tensor
    config: dict[str, Any]

    @classmethod
    def read(cls, art: Artifact) -> KinfitChoices:
        """From a ``kinfit.h5`` (``shape/beta``, ``scale``, ``shape/beta_prior_center``, the
        ``config`` attribute).

        Raises:
            InputError: a kinfit.h5 without the prior centre (written before it was stored).
        """
        if PRIOR_CENTER not in art:
            raise InputError(
                f"{art.path}: no {PRIOR_CENTER} (a kinfit.h5 written before the physics fit read "
                "the kinematic fit's choices from it); re-run the kinfit stage"
            )
        return cls(
            beta=torch.as_tensor(art.read("shape/beta"), dtype=DTYPE),
            scale=float(art.read("scale")),
            beta_prior_center=torch.as_tensor(art.read(PRIOR_CENTER), dtype=DTYPE),
            config=resolve_config(art.config),
        )


def prepare_from_kinfit(
    start: InitialMotion,
    det: Detections,
    shape_space: ShapeSpace,
    pose_prior: PosePrior | None,
    fps: float,
    choices: KinfitChoices,
    cfg: Mapping[str, Any],
    log: logging.Logger | None = None,
    desc: str = "fit",
) -> FitSetup:
    """The model at the kinematic fit's result ``start`` (offsets zero) with its ``beta`` and
    ``s``, and ``L_kin`` with its shape prior centre; ``cfg`` the kinematic settings (the
    ``weights`` those of this ``L_kin``). The ground prior's gate is measured on ``start``."""
    model = KinematicModel(
        start, shape_space, choices.beta, float(choices.scale), int(cfg["knot_every"])
    )
    joints = model().joints.detach()
    center = choices.beta_prior_center
    loss = kinematic_loss(det, cfg, fps, shape_space, pose_prior, center, joints, log, desc)
    info = {"scale_init": float(choices.scale), "beta_init": choices.beta.numpy().tolist()}
    return FitSetup(model, loss, start, info)
