"""The ground prior of the kinematic fit (not in the paper's kinematic loss; docs/kinfit.md
"Ground prior", "Ground prior gated by the detections").

Monocular depth is ambiguous up to the body's size; the calibrated camera sees the ground, and
a person touches it in most frames. :func:`ground_contact_loss` puts chosen foot contact
points on the floor with a robust cost; with ``ground_points: loaded*`` only the feet that
:func:`loaded_feet` finds nearly still in the 2D detections count (a gate measured once, before
the fit, so the loss stays a fixed function of the motion).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from physmotion.body.rotations import Tensor
from physmotion.fitting.inputs import Detections

GROUND_SIGMA_M = 0.05
"""Default scale (m) above which a lifted foot point stops pulling (flight phases); the
kinematic fit's ``kinfit.ground_sigma_m``, tuned on the ``train`` chunks with
``ground_points: loaded_flat`` (docs/kinfit.md "Ground prior gated by the detections")."""


GROUND_POINTS: tuple[str, ...] = ("lowest", "foot_flat", "per_foot", "loaded", "loaded_flat")
"""Which foot points the ground prior puts on the floor (``kinfit.ground_points``; see
:func:`ground_contact_loss`)."""


def _ground_rho(h: Tensor, sigma_m: float) -> Tensor:
    """``h^2`` below the floor, Geman-McClure ``sigma^2 h^2 / (h^2 + sigma^2)`` above it."""
    h2 = h * h
    above = sigma_m**2 * h2 / (h2 + sigma_m**2)
    return torch.where(h < 0, h2, above)


def ground_contact_loss(
    points: Tensor,
    sigma_m: float = GROUND_SIGMA_M,
    mode: str = "lowest",
    loaded: Tensor | None = None,
) -> Tensor:
    """Robust squared height of foot points on the floor, mean over frames (m^2).

    ``points``: (T, P, 3) world contact points (z up, ground z = 0), e.g.
    ``contacts.contact_points``. Each chosen height ``h`` costs ``rho(h)``: below the ground
    ``h^2``; above it Geman-McClure, ``sigma^2 h^2 / (h^2 + sigma^2)``: both ``h^2`` to first
    order at 0, and saturating at ``sigma^2`` so that frames with both feet in the air
    (running, jumping) pull little. Minima are hard (a soft one would sit ``temperature log
    P`` below the lowest point and so bias the feet up). ``mode`` chooses the heights:

    * ``lowest``: each frame's lowest point (any ``P``). Met by tipping one foot onto a corner.
    * ``foot_flat``: per foot, the mean of ``rho`` of its toe pair's and of its heel pair's
      minimum; per frame, the smaller of the two feet's: the best-placed foot must be flat
      (heel and toe down), not on one corner; a foot in heel strike or toe-off has its other
      end saturate past ``sigma``, and a swing foot costs nothing.
    * ``per_foot``: each foot's lowest point, mean over the two feet (a swing foot well above
      ``sigma`` costs about ``sigma^2`` and pulls little).
    * ``loaded`` / ``loaded_flat``: only the feet that ``loaded`` (T, 2) bool, a constant mask
      from the detections (:func:`loaded_feet`), calls loaded: per frame the best-placed
      loaded foot's cost (its lowest point; or, ``_flat``, the mean of its toe pair's and heel
      pair's); a frame with no loaded foot costs 0 (the sum is still divided by all frames, so
      with every foot loaded these equal ``per_foot``'s best foot / ``foot_flat``).

    The last two need ``P = 8`` in ``contacts.CONTACT_NAMES`` order: the left foot's 4 points,
    then the right's, each ``toe_a, toe_b, heel_a, heel_b``. Each is per-frame mean of ``rho``
    over its heights, so it is 0 with the chosen points on the floor and equals ``lowest`` for
    a flat foot at one height.

    Why: monocular depth is ambiguous up to the body's size, and the kinematic loss has no cue
    to it but the detected size (docs/kinfit.md "Ground prior"). The calibrated camera sees the
    ground, and a person touches it in most frames.
    """
    if not sigma_m > 0:
        raise ValueError(f"ground_contact_loss: sigma_m must be > 0, got {sigma_m}")
    if mode not in GROUND_POINTS:
        raise ValueError(f"ground_contact_loss: mode must be one of {GROUND_POINTS}, got {mode!r}")
    z = points[..., 2]
    if mode == "lowest":
        return _ground_rho(z.amin(dim=-1), sigma_m).mean()
    if z.shape[-1] != 8:
        raise ValueError(f"ground_contact_loss: mode {mode!r} needs 8 points, got {z.shape[-1]}")
    feet = z.reshape(*z.shape[:-1], 2, 4)
    toe = feet[..., :2].amin(dim=-1)  # (T, 2): per foot
    heel = feet[..., 2:].amin(dim=-1)
    if mode in ("loaded", "loaded_flat"):
        if loaded is None or tuple(loaded.shape) != tuple(toe.shape):
            raise ValueError(f"ground_contact_loss: mode {mode!r} needs a (T, 2) loaded mask")
        if mode == "loaded":
            cost = _ground_rho(torch.minimum(toe, heel), sigma_m)
        else:
            cost = 0.5 * (_ground_rho(toe, sigma_m) + _ground_rho(heel, sigma_m))
        best = torch.where(loaded, cost, torch.full_like(cost, float("inf"))).amin(dim=-1)
        best = torch.where(loaded.any(dim=-1), best, torch.zeros_like(best))
        return best.sum() / z.shape[0]
    if mode == "per_foot":
        return _ground_rho(torch.minimum(toe, heel), sigma_m).mean()
    # each foot's flatness cost; the frame's is the smaller (the best-placed foot): continuous,
    # unlike that of the foot with the lowest point, which jumps when the feet swap
    flat = 0.5 * (_ground_rho(toe, sigma_m) + _ground_rho(heel, sigma_m))
    return flat.amin(dim=-1).mean()


# ---------------------------------------------------------------------------------------------
# The gate: which feet are loaded
# ---------------------------------------------------------------------------------------------

GROUND_POINTS_DEFAULT = "loaded_flat"
"""``kinfit.ground_points``: the ground prior only on feet the 2D detections show still
(:func:`loaded_feet`), the best-placed one's toe and heel on the floor. The ungated
``lowest`` (each frame's lowest foot point) made the fit tip a foot onto a corner and failed
val chunks; ``foot_flat`` failed the running chunk (docs/kinfit.md)."""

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


# ---------------------------------------------------------------------------------------------
# The depth the ground says: a start for the fit (``kinfit.depth_init: ground``)
# ---------------------------------------------------------------------------------------------

DEPTH_INIT_MAX_CHANGE = 0.25
"""``kinfit.depth_init_max_change``: the ground-consistent start scales the body about the
camera by a factor in ``[1 / (1 + this), 1 + this]``."""


def ground_depth_factor(
    points: Tensor,
    camera_center: Tensor,
    sigma_m: float,
    mode: str,
    loaded: Tensor | None,
    max_change: float = DEPTH_INIT_MAX_CHANGE,
    steps: int = 401,
) -> tuple[float, float, float]:
    """The factor ``lam`` by which scaling the whole body about the camera centre puts its
    feet best on the floor: the minimiser of ``ground_contact_loss(c + lam (points - c))`` over
    a log-spaced grid of ``steps`` values in ``[1 / (1 + max_change), 1 + max_change]``.

    Scaling about the camera centre ``c`` (root and bone lengths alike) changes no 2D
    projection, so this is the one-parameter family of bodies the image cannot tell apart;
    a grid, not a gradient, because the robust ``rho`` is flat where a start's feet are far
    off the floor. ``points``: (T, P, 3) world contact points; ``camera_center``: (3,).
    Returns ``(lam, loss at lam, loss at 1)``; ``lam = 1`` where no grid value beats 1
    (e.g. no loaded foot).
    """
    c = camera_center.to(points.dtype)
    lim = math.log1p(float(max_change))
    lams = torch.exp(torch.linspace(-lim, lim, int(steps), dtype=points.dtype))
    lams = torch.cat([torch.ones(1, dtype=points.dtype), lams])
    with torch.no_grad():
        losses = torch.stack(
            [ground_contact_loss(c + lam * (points - c), sigma_m, mode, loaded) for lam in lams]
        )
    best = int(torch.argmin(losses))  # ties keep 1 (index 0)
    return float(lams[best]), float(losses[best]), float(losses[0])
