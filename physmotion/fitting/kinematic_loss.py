"""The kinematic loss ``L_kin`` both fits minimise (paper section 3.3.2-3.3.3, supplementary A)::

    L_kin = L_pose + L_smooth
          = w_2d L_2d + w_3d L_3d + w_scale (s - 1)^2 + w_beta ||(beta - beta_c) / std||^2
            + w_gmm mean_t -log p_GMM(theta_t) + w_thetaacc mean ||theta''||^2
            + w_pacc mean ||p''||^2 [+ w_world3d L_world3d + w_ground L_ground]

of a :class:`physmotion.fitting.motion_model.KinematicModel` against one chunk's detections:
the terms of ``physmotion.fitting.losses``, the GMM of ``physmotion.fitting.pose_prior`` and the
ground prior of ``physmotion.fitting.ground_prior``; ``beta_c`` the shape prior's centre. The
kinematic fit minimises it alone; the physics fit adds ``L_physics`` (with its own weights,
``physfit.kinematic_weights``). :func:`kinematic_loss` builds it from a resolved ``kinfit``
config section.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from physmotion.body.contacts import contact_points
from physmotion.body.rotations import Tensor
from physmotion.body.shape import ShapeSpace
from physmotion.fitting.ground_prior import GROUND_SIGMA_M, ground_contact_loss, loaded_feet
from physmotion.fitting.inputs import Detections
from physmotion.fitting.losses import (
    GM_SIGMA_PX,
    beta_prior,
    keypoint_weights,
    reprojection_loss,
    root_relative_3d_loss,
    scale_prior,
    smoothness_terms,
    weighted_sum,
    world_3d_loss,
)
from physmotion.fitting.motion_model import KinematicModel, Motion
from physmotion.fitting.pose_prior import PosePrior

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
"""The terms of ``L_kin``, in the order they are reported (the physics fit's follow them)."""


@dataclass
class KinematicLoss:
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


def kinematic_loss(
    det: Detections,
    cfg: Mapping[str, Any],
    fps: float,
    shape_space: ShapeSpace,
    pose_prior: PosePrior | None,
    beta_center: Tensor | None,
    gate_joints: Tensor,
    log: logging.Logger | None = None,
    desc: str = "fit",
) -> KinematicLoss:
    """``L_kin`` with the options and ``weights`` of ``cfg`` (a resolved ``kinfit`` section;
    the physics fit passes its merged kinematic weights), the shape prior centred on
    ``beta_center`` (``None``: the mean body); for ``ground_points: loaded*`` the feet's gate
    (:func:`physmotion.fitting.ground_prior.loaded_feet`) is measured once against
    ``gate_joints`` (T, 24, 3), the motion the fit starts from, and logged to ``log``."""
    min_conf = float(cfg["min_confidence"])
    mask = None
    if str(cfg["ground_points"]).startswith("loaded"):
        mask = loaded_feet(det, gate_joints, fps, cfg, min_conf)
        if log is not None:
            log.info(
                "%s: ground prior gate: loaded fraction left %.2f, right %.2f",
                desc,
                *mask.double().mean(0).tolist(),
            )
    return KinematicLoss(
        det,
        cfg["weights"],
        fps,
        shape_space,
        pose_prior,
        min_conf,
        float(cfg["sigma_px"]),
        str(cfg["gmm_approximation"]),
        beta_center,
        ground_sigma_m=float(cfg["ground_sigma_m"]),
        ground_points=str(cfg["ground_points"]),
        ground_mask=mask,
    )
