"""Physics losses of the physics fit (paper section 3.3.1, eq. 1-6, Table 2, Table 6).

``L_physics = w_dynamics L_dyn + w_e L_e + w_edot L_edot + w_pen L_pen + w_mu L_mu + w_cap
L_cap``, each term here *unweighted* (the fit applies the weights with
``losses.weighted_sum``), in SI units and averaged as the pose losses are (docs/losses.md):
**sum over the 8 contact points, mean over frames**; the dynamics residual **per unit body
mass**.

Contact forces are handled *scaled* (SPEC "Method constants", Table 2):
``f~ = f / (m g / 8)``, so a body standing on its 8 contact points has ``f~_z = 1`` at each.

* **Unilateral forces** (:func:`unilateral_forces`): the normal (world z) component is
  ``softplus`` of a free parameter, so it is positive at every frame, also between spline
  knots (a Hermite spline through positive knots can overshoot below zero).
* **Contact variable** (eq. 5, :func:`contact_variable`): ``c = (tanh(k1 |f~| - k2) + 1) / 2``
  with ``|f~| = sqrt(||f~||^2 + eps)`` (``k1 = 10``, ``k2 = 3``: ``c(0) = 0.0025``,
  ``c(0.3) = 0.5``, ``c(1) = 0.99999``), so the gradient exists at zero force.
* **Contact loss** (eq. 4, :func:`contact_terms`): ``L_e = mean_t sum_i c_i,t e_i,t^2`` with
  ``e`` the point's height above the ground, and ``L_edot = mean_t sum_i c_i,t ||e'_i,t||^2``
  with ``e'`` the point's full 3D velocity (slip and normal, m/s): a point that carries force
  must be on the ground and still.
* **Penetration** (eq. 6 with the sign made explicit, :func:`penetration_loss`):
  ``mean_t sum_i max(-d_i,t - k_margin, 0)^2`` with ``d`` the signed height (negative below).
* **Friction cone** without division (:func:`friction_loss`):
  ``mean_t sum_i max(||f~_t|| - mu f~_n, 0)^2`` (``mu = 1``).
* **Force cap** (:func:`force_cap_loss`): ``||f|| <= m g`` per point, i.e. ``||f~|| <= 8``:
  ``mean_t sum_i max(||f~|| - 8, 0)^2``.
* **Dynamics** (eq. 3, :func:`dynamics_loss`): the mean over frames of the squared root
  residual per kg, ``||F / m||^2 + ||N / m||^2`` (m^2/s^4 for the force part; N m/kg for the
  torque part), from ``physmotion.dynamics.rnea.root_residual``.

Everything is differentiable, vectorised over frames, and finite for any finite input,
including feet exactly on the ground and zero forces.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from physmotion.body.contacts import FRICTION_MU, NUM_CONTACTS
from physmotion.body.rotations import Tensor
from physmotion.dynamics.rnea import GRAVITY

K1 = 10.0
K2 = 3.0
FORCE_EPS = 1e-6
"""Added to squared force norms before the square root (scaled units^2)."""

CAP_SCALED = float(NUM_CONTACTS)
"""The force cap ``||f|| <= m g`` in scaled units (``f~ = f / (m g / 8)``)."""

PHYSICS_TERMS: tuple[str, ...] = ("dynamics", "e", "edot", "pen", "mu", "cap")
"""The physics fit's own loss terms, in the order they are reported."""

TERM_UNITS: dict[str, str] = {
    "dynamics": "m^2/s^4: squared root residual per kg (force N/kg and torque N m/kg), "
    "mean over frames 1..T-2",
    "e": "m^2: c-weighted squared contact-point height, sum over points, mean over frames",
    "edot": "m^2/s^2: c-weighted squared contact-point velocity, sum over points, mean over frames",
    "pen": "m^2: squared depth below ground beyond the margin, sum over points, mean over frames",
    "mu": "1: squared friction-cone violation in scaled force units, sum over points, mean "
    "over frames",
    "cap": "1: squared force-cap violation in scaled force units, sum over points, mean over "
    "frames",
}


def force_unit(total_mass: Tensor, gravity: float = GRAVITY) -> Tensor:
    """``m g / 8`` (N): the force of one contact point carrying an eighth of the body weight."""
    return total_mass * gravity / NUM_CONTACTS


def unilateral_forces(raw: Tensor) -> Tensor:
    """(..., 3) scaled forces from (..., 3) free parameters: x, y as they are, z = softplus."""
    return torch.cat([raw[..., :2], F.softplus(raw[..., 2:])], dim=-1)


def raw_from_scaled(scaled: Tensor, floor: float = 1e-4) -> Tensor:
    """The inverse of :func:`unilateral_forces` (normal components clamped to ``floor``)."""
    z = scaled[..., 2:].clamp_min(floor)
    inv = z + torch.log(-torch.expm1(-z))  # softplus^-1(z) = log(exp(z) - 1), stable
    return torch.cat([scaled[..., :2], inv], dim=-1)


def force_norm(scaled: Tensor, eps: float = FORCE_EPS) -> Tensor:
    """``sqrt(||f~||^2 + eps)`` over the last axis: finite gradient at zero force."""
    return torch.sqrt((scaled * scaled).sum(-1) + eps)


def contact_variable(scaled: Tensor, k1: float = K1, k2: float = K2) -> Tensor:
    """Eq. 5: ``c = (tanh(k1 |f~| - k2) + 1) / 2`` of (..., 3) scaled forces, shape (...)."""
    return 0.5 * (torch.tanh(k1 * force_norm(scaled) - k2) + 1.0)


def point_velocity(points: Tensor, fps: float) -> Tensor:
    """(T, N, 3) velocities (m/s) of (T, N, 3) points: forward differences, the last frame
    repeats the one before (so every frame has one)."""
    if points.shape[0] < 2:
        raise ValueError(f"velocities need at least 2 frames, got {points.shape[0]}")
    v = (points[1:] - points[:-1]) * float(fps)
    return torch.cat([v, v[-1:]], dim=0)


def contact_terms(points: Tensor, c: Tensor, fps: float) -> dict[str, Tensor]:
    """Eq. 4's two terms ``{"e": ..., "edot": ...}`` (unweighted).

    Args:
        points: (T, N, 3) world contact points (m; ground z = 0).
        c: (T, N) contact variable (:func:`contact_variable`).
    """
    height = points[..., 2]
    vel = point_velocity(points, fps)
    return {
        "e": (c * height * height).sum(-1).mean(),
        "edot": (c * (vel * vel).sum(-1)).sum(-1).mean(),
    }


def penetration_loss(points: Tensor, margin_m: float = 0.0) -> Tensor:
    """Eq. 6: ``mean_t sum_i max(-d - margin, 0)^2``, d the signed height (m) of (T, N, 3)."""
    depth = torch.relu(-points[..., 2] - float(margin_m))
    return (depth * depth).sum(-1).mean()


def friction_loss(scaled: Tensor, mu: float = FRICTION_MU, eps: float = FORCE_EPS) -> Tensor:
    """``mean_t sum_i max(||f~_t|| - mu f~_n, 0)^2`` for (T, N, 3) scaled forces (z normal)."""
    tangential = torch.sqrt((scaled[..., :2] ** 2).sum(-1) + eps)
    excess = torch.relu(tangential - float(mu) * scaled[..., 2])
    return (excess * excess).sum(-1).mean()


def force_cap_loss(scaled: Tensor, cap: float = CAP_SCALED) -> Tensor:
    """``mean_t sum_i max(||f~|| - cap, 0)^2``: ``||f|| <= m g`` per point (``cap = 8``)."""
    excess = torch.relu(force_norm(scaled) - float(cap))
    return (excess * excess).sum(-1).mean()


def dynamics_loss(residual_per_kg: Tensor) -> Tensor:
    """Eq. 3's loss: ``mean_t ||r_t||^2`` of the (T', 6) root residual per kg."""
    return (residual_per_kg * residual_per_kg).sum(-1).mean()
