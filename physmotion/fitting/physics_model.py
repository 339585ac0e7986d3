"""The physics fit's model and loss (paper sections 3.3.1-3.3.3, eq. 1-6, Table 2).

:class:`PhysicsModel`: a :class:`physmotion.fitting.motion_model.KinematicModel` plus the contact
forces; :class:`PhysfitLoss`: ``L_kin + L_physics`` of it, the physics terms of
``physmotion.fitting.physics_losses``.

**Contact forces** (:class:`ContactForces`; Table 2): the scaled forces ``f~ = f / (m g / 8)``
of the 8 foot contact points in the world frame, as a Hermite spline (a knot every
``force_knot_every`` frames; 8 points x 3 components), the normal component through a softplus
(``physics_losses.unilateral_forces``), so it is positive at every frame. The spline's
parameters are multiplied by ``force_param_scale`` before the softplus: the dynamics residual
is hundreds of times more sensitive to the motion's spline parameters than to unit force
parameters, and L-BFGS (not invariant to such scaling) would otherwise bend the motion rather
than move the forces. Initial forces (:func:`initial_scaled_forces`): the body weight shared by
the points near the ground, plus a small floor everywhere.

**Dynamics** (eq. 3): generalised velocities and accelerations of the spline motion by
supplementary A's finite differences (``physmotion.dynamics.finite_differences``, frames
1..T-2), the body of the current ``beta`` (``physmotion.body.mass``, the mass model of
supplementary B), the root residual of ``physmotion.dynamics.rnea.root_residual`` per unit body
mass.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch

from physmotion.body.contacts import FRICTION_MU, NUM_CONTACTS, contact_points_world
from physmotion.body.mass import BodyParams, body_params
from physmotion.body.rotations import Tensor
from physmotion.dynamics.finite_differences import (
    MotionDerivatives,
    finite_differences,
    log_increments,
)
from physmotion.dynamics.rnea import root_residual, root_residual_affine
from physmotion.fitting import physics_losses as pl
from physmotion.fitting.inputs import DTYPE
from physmotion.fitting.kinematic_loss import KinematicLoss
from physmotion.fitting.losses import weighted_sum
from physmotion.fitting.motion_model import KinematicModel, Motion
from physmotion.fitting.splines import HermiteSpline, fit_knots, knot_frames

# ---------------------------------------------------------------------------------------------
# Contact forces
# ---------------------------------------------------------------------------------------------


def initial_scaled_forces(
    points: Tensor, height_m: float, band_m: float, floor: float = 0.05
) -> Tensor:
    """(T, 8, 3) vertical scaled forces carrying the body weight on the points near the ground.

    At each frame, the points below ``height_m`` share ``m g`` (scaled: 8 in all) with
    weights ``exp(-(z - z_min) / band_m)`` (``z_min`` the frame's lowest point), so the
    lowest points carry most and a foot a little higher still some; every point also gets
    ``floor`` (scaled), so that no force starts deep in the softplus's flat tail, where its
    gradient vanishes and a point could never take load. A frame with no point below
    ``height_m`` (flight) gets only the floor.
    """
    z = points[..., 2]
    below = z <= height_m
    w = torch.exp(-(z - z.min(-1, keepdim=True).values) / max(band_m, 1e-6)) * below
    total = w.sum(-1, keepdim=True)
    share = torch.where(total > 0, w / total.clamp_min(1e-12), torch.zeros_like(w))
    fz = floor + NUM_CONTACTS * share
    zero = torch.zeros_like(fz)
    return torch.stack([zero, zero, fz], dim=-1)


class ContactForces(torch.nn.Module):
    """The scaled contact forces as a spline of free parameters (module docstring)."""

    def __init__(self, initial_scaled: Tensor, knot_every: int, param_scale: float = 1.0):
        super().__init__()
        self.param_scale = float(param_scale)
        raw = pl.raw_from_scaled(initial_scaled.to(DTYPE)) / self.param_scale
        kv, tg = fit_knots(raw, knot_every, method="lstsq")
        self.spline = HermiteSpline(kv, tg, knot_frames(raw.shape[0], knot_every))

    def forward(self) -> Tensor:
        """(T, 8, 3) scaled forces ``f~`` (normal >= 0 at every frame)."""
        return pl.unilateral_forces(self.spline() * self.param_scale)


# ---------------------------------------------------------------------------------------------
# The model and its loss
# ---------------------------------------------------------------------------------------------


class PhysicsModel(torch.nn.Module):
    """The kinematic model plus the contact forces."""

    def __init__(self, kin: KinematicModel, forces: ContactForces):
        super().__init__()
        self.kin = kin
        self.forces = forces


@dataclass
class PhysicsState:
    """Everything the physics terms see at the current parameters (for the artifact too)."""

    motion: Motion
    body: BodyParams
    scaled_forces: Tensor  # (T, 8, 3)
    forces: Tensor  # (T, 8, 3) N, world
    points: Tensor  # (T, 8, 3) m, world
    contact: Tensor  # (T, 8)
    residual_per_kg: Tensor  # (T - 2, 6), frames 1..T-2


@dataclass
class PhysfitLoss:
    """``L_kin + L_physics`` of a :class:`PhysicsModel` (module docstring)."""

    kin_loss: KinematicLoss
    weights: Mapping[str, float]
    fps: float
    k1: float = pl.K1
    k2: float = pl.K2
    mu: float = FRICTION_MU
    k_margin_m: float = 0.0
    fd_scheme: str = "paper"

    def _state(self, model: PhysicsModel) -> tuple[PhysicsState, MotionDerivatives, Tensor]:
        """The state, the finite differences and the local rotations' log increments (the
        latter shared by the finite differences and the smoothness term ``thetaacc``)."""
        motion = model.kin()
        body = body_params(motion.bone_lengths)
        unit = pl.force_unit(body.mass.sum())
        scaled = model.forces()
        forces = scaled * unit
        points = contact_points_world(motion.joints, motion.global_quat, body)
        contact = pl.contact_variable(scaled, self.k1, self.k2)
        increments = log_increments(motion.local_quat)
        fd = finite_differences(
            motion.root_pos,
            motion.root_quat,
            motion.local_quat,
            self.fps,
            scheme=self.fd_scheme,  # type: ignore[arg-type]
            local_increments=increments,
        )
        res = root_residual(
            fd.root_pos,
            fd.root_quat,
            fd.local_quat,
            fd.v,
            fd.a,
            forces[1:-1],
            body,
            validate=False,
        )
        st = PhysicsState(motion, body, scaled, forces, points, contact, res.per_kg)
        return st, fd, increments

    def state(self, model: PhysicsModel) -> PhysicsState:
        return self._state(model)[0]

    def physics_terms(self, st: PhysicsState) -> dict[str, Tensor]:
        """The unweighted physics terms with a nonzero weight."""
        w = self.weights
        out: dict[str, Tensor] = {}
        if w["w_dynamics"] > 0:
            out["dynamics"] = pl.dynamics_loss(st.residual_per_kg)
        if w["w_e"] > 0 or w["w_edot"] > 0:
            ct = pl.contact_terms(st.points, st.contact, self.fps)
            for name in ("e", "edot"):
                if w[f"w_{name}"] > 0:
                    out[name] = ct[name]
        if w["w_pen"] > 0:
            out["pen"] = pl.penetration_loss(st.points, self.k_margin_m)
        if w["w_mu"] > 0:
            out["mu"] = pl.friction_loss(st.scaled_forces, self.mu)
        if w["w_cap"] > 0:
            out["cap"] = pl.force_cap_loss(st.scaled_forces)
        return out

    def __call__(self, model: PhysicsModel) -> tuple[Tensor, dict[str, Tensor]]:
        """Total loss and the weighted terms by name."""
        st, _, increments = self._state(model)
        terms = self.kin_loss.terms(
            st.motion, model.kin.scale, model.kin.beta, local_increments=increments
        )
        terms.update(self.physics_terms(st))
        return weighted_sum(terms, {**self.kin_loss.weights, **self.weights})

    def held_motion(self, model: PhysicsModel) -> Callable[[], tuple[Tensor, dict[str, Tensor]]]:
        """The loss as a function of the contact forces alone, the motion held (the warm-up).

        Everything that depends on the motion alone (the motion, body, contact points, finite
        differences, the kinematic terms) is computed once, now, at ``model.kin``'s current
        parameters; each call of the returned function evaluates only the forces and the
        terms that depend on them (contact variable, e / edot / pen, friction, cap, dynamics).
        The root residual is affine in the forces (``tau - J^T f``, J of the motion alone), so
        it is the residual without forces plus the forces' part through its Jacobian, both
        taken once from ``dynamics.root_residual``. The values equal :meth:`__call__`'s to
        round-off as long as the motion's parameters are not changed; the gradient reaches
        the forces' parameters only.
        """
        w = self.weights
        with torch.no_grad():
            held, fd, increments = self._state(model)
            kin_terms = self.kin_loss.terms(
                held.motion, model.kin.scale, model.kin.beta, local_increments=increments
            )
            unit = pl.force_unit(held.body.mass.sum())
            mass = held.body.mass.sum()
        wrench0 = jacobian = None
        if w["w_dynamics"] > 0:
            wrench0, jacobian = root_residual_affine(fd, held.body)
        weights = {**self.kin_loss.weights, **self.weights}

        def loss() -> tuple[Tensor, dict[str, Tensor]]:
            scaled = model.forces()
            forces = scaled * unit
            residual = held.residual_per_kg
            if wrench0 is not None and jacobian is not None:
                f = forces[1:-1].reshape(forces.shape[0] - 2, -1, 1)
                wrench = wrench0 + torch.bmm(jacobian, f)[..., 0]
                residual = wrench / mass.to(wrench.dtype)
            st = PhysicsState(
                held.motion,
                held.body,
                scaled,
                forces,
                held.points,
                pl.contact_variable(scaled, self.k1, self.k2),
                residual,
            )
            terms = dict(kin_terms)
            terms.update(self.physics_terms(st))
            return weighted_sum(terms, weights)

        return loss
