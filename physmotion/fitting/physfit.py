"""The physics fit (paper sections 3.3.1-3.3.3, eq. 1-6, Table 2; Table 3 "Ours (dyn)").

The kinematic fit's motion (``kinfit.h5``) is refined by minimising, with a fresh L-BFGS
(memory cleared, SPEC "L-BFGS") in float64, ::

    L = L_kin + w_dynamics L_dyn + w_e L_e + w_edot L_edot + w_pen L_pen + w_mu L_mu
        + w_cap L_cap

(``physmotion.fitting.physics_losses``; ``L_kin`` of ``physmotion.fitting.kinfit``) over the
motion's spline
offsets, ``beta``, ``s`` and the contact forces.

**Motion**: a :class:`physmotion.fitting.kinfit.KinematicModel` whose base motion is the kinematic
fit's result (offsets zero at the start, so the fit starts exactly where kinfit stopped), or,
for the ablation ``init: smooth``, the kinematic fit's own starting point built from
``smooth.h5`` (``kinfit.prepare_fit``).

**Contact forces** (:class:`ContactForces`; Table 2): the scaled forces ``f~ = f / (m g / 8)``
of the 8 foot contact points in the world frame, as a Hermite spline (a knot every
``force_knot_every`` frames; 8 points x 3 components), the normal component through a softplus
(``physics_losses.unilateral_forces``), so it is positive at every frame. The spline's
parameters are multiplied by ``force_param_scale`` before the softplus: the dynamics residual
is hundreds of times more sensitive to the motion's spline parameters than to unit force
parameters, and L-BFGS (not invariant to such scaling) would otherwise bend the motion rather
than move the forces. Initial forces (:func:`initial_scaled_forces`): the body weight shared by
the points near the ground, plus a small floor everywhere. The forces are first fitted alone
(``force_warmup_iterations``, the motion held), then everything together.

**Dynamics** (eq. 3): generalised velocities and accelerations of the spline motion by
supplementary A's finite differences (``physmotion.dynamics.finite_differences``, frames 1..T-2),
the
body of the current ``beta`` (``physmotion.body.mass``, the mass model of supplementary B), the
root residual of ``physmotion.dynamics.rnea.root_residual`` per unit body mass.

See docs/physfit.md.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from physmotion.body.mass import BodyParams, body_params, contact_points_world
from physmotion.body.rotations import Tensor
from physmotion.body.shape import ShapeSpace
from physmotion.dynamics.finite_differences import (
    MotionDerivatives,
    finite_differences,
    log_increments,
)
from physmotion.dynamics.rnea import GRAVITY, root_residual, tune_malloc
from physmotion.errors import InputError, check_values, reject_unknown_keys
from physmotion.fitting import physics_losses as pl
from physmotion.fitting.kinfit import (
    DTYPE,
    FITTED_FLOAT64,
    KINFIT_WEIGHT_KEYS,
    Detections,
    InitialMotion,
    KinematicModel,
    KinfitLoss,
    Motion,
    OptimResult,
    check_fit_inputs,
    fitted_motion_datasets,
    initial_body_beta,
    loaded_feet,
    loss_datasets,
    motion_arrays,
    prepare_fit,
    read_fit_inputs,
    run_lbfgs,
)
from physmotion.fitting.kinfit import TERMS as KINFIT_TERMS
from physmotion.fitting.kinfit import resolve_config as resolve_kinfit_config
from physmotion.fitting.losses import TERM_UNITS as KIN_TERM_UNITS
from physmotion.fitting.losses import weighted_sum
from physmotion.fitting.pose_prior import PosePrior
from physmotion.fitting.splines import HermiteSpline, fit_knots, knot_frames
from physmotion.io.artifacts import camera_datasets, sequence_attrs, write_artifact

_LOG = logging.getLogger(__name__)

TERMS: tuple[str, ...] = KINFIT_TERMS + pl.PHYSICS_TERMS
"""Every loss term of the physics fit, in the order they are reported."""

PHYSFIT_WEIGHT_KEYS: tuple[str, ...] = tuple(f"w_{t}" for t in pl.PHYSICS_TERMS)

DEFAULT_PHYSICS_WEIGHTS: dict[str, float] = {
    "w_dynamics": 0.5,
    "w_e": 200.0,
    "w_edot": 1.0,
    "w_pen": 1000.0,
    "w_mu": 1.0,
    "w_cap": 0.1,
}
"""The physics weights tuned on the default run's ``train`` chunks (docs/physfit.md): with
SI units per kg, Table 6's ``w_dynamics`` (50) and ``w_edot`` (50) bend the motion to fit the
forces (``w_edot`` 5 -> 1 once the kinematic fit has the gated ground prior: a loaded foot box
held still while the real foot rolls pulled the root along the walk); ``w_pen`` x 10 keeps the
mean penetration under 5 mm."""

DEFAULT_KINEMATIC_WEIGHTS: dict[str, float] = {"w_ground": 0.0}
"""The physics fit's overrides of ``kinfit.weights``: the ground prior is off (the contact and
penetration terms hold the feet to the ground instead); the other kinematic terms weigh what
they weighed in the kinematic fit."""

DEFAULT_CONFIG: dict[str, Any] = {
    "init": "kinfit",
    "iterations": 500,
    "history_size": 100,
    "lr": 1.0,
    "tolerance_grad": 1e-7,
    "tolerance_change": 1e-9,
    "force_knot_every": 8,
    "force_param_scale": 30.0,
    "force_warmup_iterations": 100,
    "k1": pl.K1,
    "k2": pl.K2,
    "mu": pl.MU,
    "k_margin_m": 0.0,
    "force_init_height_m": 0.25,
    "force_init_band_m": 0.05,
    "force_init_floor": 0.05,
    "fd_scheme": "paper",
    "progress": True,
    "log_every": 50,
    "weights": dict(DEFAULT_PHYSICS_WEIGHTS),
    "kinematic_weights": dict(DEFAULT_KINEMATIC_WEIGHTS),
}
"""Defaults of the ``physfit`` config section (the same values as config.yaml).
``kinematic_weights`` overrides ``kinfit.weights`` for this stage (keys not given: the same)."""

_INITS = ("kinfit", "smooth")


def resolve_config(config: Mapping[str, Any] | None) -> dict[str, Any]:
    """``DEFAULT_CONFIG`` updated by ``config`` (the two weight maps merged key by key), checked.

    Raises:
        InputError: an unknown key or weight, or a value out of range, naming ``physfit.<key>``.
    """
    config = dict(config or {})
    reject_unknown_keys(config, DEFAULT_CONFIG, "physfit")
    cfg = {
        **DEFAULT_CONFIG,
        **{k: v for k, v in config.items() if k not in ("weights", "kinematic_weights")},
        "weights": dict(DEFAULT_CONFIG["weights"]),
        "kinematic_weights": dict(DEFAULT_CONFIG["kinematic_weights"]),
    }
    sections = (("weights", PHYSFIT_WEIGHT_KEYS), ("kinematic_weights", KINFIT_WEIGHT_KEYS))
    for section, known in sections:
        given = config.get(section) or {}
        reject_unknown_keys(given, known, f"physfit.{section}")
        for wk, wv in given.items():
            if not (isinstance(wv, (int, float)) and math.isfinite(wv) and wv >= 0):
                raise InputError(f"config physfit.{section}.{wk} must be >= 0, got {wv!r}")
            cfg[section][wk] = float(wv)
    checks = {
        "init": lambda v: v in _INITS,
        "iterations": lambda v: int(v) >= 0,
        "history_size": lambda v: int(v) >= 1,
        "lr": lambda v: float(v) > 0,
        "tolerance_grad": lambda v: float(v) >= 0,
        "tolerance_change": lambda v: float(v) >= 0,
        "force_knot_every": lambda v: int(v) >= 1,
        "force_param_scale": lambda v: float(v) > 0,
        "force_warmup_iterations": lambda v: int(v) >= 0,
        "k1": lambda v: float(v) > 0,
        "k2": lambda v: math.isfinite(float(v)),
        "mu": lambda v: float(v) >= 0,
        "k_margin_m": lambda v: float(v) >= 0,
        "force_init_height_m": lambda v: float(v) >= 0,
        "force_init_band_m": lambda v: float(v) >= 0,
        "force_init_floor": lambda v: float(v) > 0,
        "fd_scheme": lambda v: v in ("paper", "central"),
    }
    check_values(cfg, checks, "physfit")
    return cfg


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
    fz = floor + pl.N_CONTACTS * share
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

    kin_loss: KinfitLoss
    weights: Mapping[str, float]
    fps: float
    k1: float = pl.K1
    k2: float = pl.K2
    mu: float = pl.MU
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
            wrench0, jacobian = _residual_affine_map(fd, held.body)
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


def _residual_affine_map(fd: MotionDerivatives, body: BodyParams) -> tuple[Tensor, Tensor]:
    """``(r0, J)`` with ``root_residual(..., forces).wrench = r0 + J forces`` for the held
    motion: r0 (T', 6) the wrench without forces, J (T', 6, 24) its derivative in the frame's
    (8, 3) forces (exact: the residual is affine in the forces; one forward and 6 backward
    passes of ``dynamics.root_residual``, whose frames are independent)."""
    shape = (fd.v.shape[0], pl.N_CONTACTS, 3)
    zero = torch.zeros(shape, dtype=fd.v.dtype, device=fd.v.device, requires_grad=True)
    with torch.enable_grad():
        wrench = root_residual(
            fd.root_pos, fd.root_quat, fd.local_quat, fd.v, fd.a, zero, body, validate=False
        ).wrench
        rows = [
            torch.autograd.grad(wrench[:, c].sum(), zero, retain_graph=c < 5)[0] for c in range(6)
        ]
    jacobian = torch.stack([r.reshape(r.shape[0], -1) for r in rows], dim=1)
    return wrench.detach(), jacobian.detach()


# ---------------------------------------------------------------------------------------------
# The fit of one chunk
# ---------------------------------------------------------------------------------------------


@dataclass
class PhysfitResult:
    """The fitted motion and forces (float64 numpy) and the fit's record."""

    motion: dict[str, np.ndarray]
    beta: np.ndarray
    scale: float
    forces: np.ndarray  # (T, 8, 3) N
    points: np.ndarray  # (T, 8, 3) m
    contact: np.ndarray  # (T, 8)
    residual_per_kg: np.ndarray  # (T, 6), NaN at frames 0 and T-1
    body_mass_kg: float
    initial_forces: np.ndarray  # (T, 8, 3) N at the start
    force_spline: tuple[np.ndarray, np.ndarray]
    knots: np.ndarray
    optim: OptimResult
    info: dict[str, Any]


@dataclass
class PhysicsProblem:
    """The physics fit at its starting point (:func:`prepare_physics`)."""

    model: PhysicsModel
    loss: PhysfitLoss
    config: dict[str, Any]  # the resolved physfit section
    body0: BodyParams  # the starting body
    initial_scaled: Tensor  # (T, 8, 3) initial scaled forces
    info: dict[str, Any]


def prepare_physics(
    start: InitialMotion,
    det: Detections,
    shape_space: ShapeSpace,
    pose_prior: PosePrior | None,
    fps: float,
    config: Mapping[str, Any] | None = None,
    kinfit_config: Mapping[str, Any] | None = None,
    *,
    beta0: Tensor | None = None,
    scale0: float | None = None,
    log: logging.Logger | None = None,
    desc: str = "physfit",
) -> PhysicsProblem:
    """The model (motion + contact forces at their initial values) and ``L`` of one chunk,
    as :func:`fit_physics` starts from them (arguments as there).

    Raises:
        InputError: mismatched frames, fewer than 3 frames, no counted keypoint.
    """
    log = log or _LOG
    cfg = resolve_config(config)
    kin_cfg = resolve_kinfit_config(kinfit_config)
    kin_cfg["weights"] = {**kin_cfg["weights"], **cfg["kinematic_weights"]}
    min_conf = float(kin_cfg["min_confidence"])
    n2d, n3d = check_fit_inputs(start, det, min_conf, desc, min_frames=3)
    if cfg["init"] == "smooth":
        setup = prepare_fit(start, det, shape_space, pose_prior, fps, kin_cfg, log, desc)
        kin_model, kin_loss, info = setup.model, setup.loss, dict(setup.info)
    else:
        if beta0 is None or scale0 is None:
            raise ValueError("physfit: init 'kinfit' needs beta0 and scale0 of the kinematic fit")
        kin_model = KinematicModel(
            start, shape_space, beta0, float(scale0), int(kin_cfg["knot_every"])
        )
        kin_loss = KinfitLoss(
            det,
            kin_cfg["weights"],
            fps,
            shape_space,
            pose_prior,
            min_conf,
            float(kin_cfg["sigma_px"]),
            str(kin_cfg["gmm_approximation"]),
            # the shape prior's centre as the kinematic fit chose it
            initial_body_beta(det, shape_space, kin_cfg, log, desc)
            if kin_cfg["beta_prior_center"] == "detections"
            else None,
            ground_sigma_m=float(kin_cfg["ground_sigma_m"]),
            ground_points=str(kin_cfg["ground_points"]),
            ground_mask=loaded_feet(det, kin_model().joints.detach(), fps, kin_cfg, min_conf)
            if str(kin_cfg["ground_points"]).startswith("loaded")
            else None,
        )
        info = {"scale_init": float(scale0), "beta_init": beta0.numpy().tolist()}
    with torch.no_grad():
        m0 = kin_model()
        body0 = body_params(m0.bone_lengths)
        points0 = contact_points_world(m0.joints, m0.global_quat, body0)
        init_scaled = initial_scaled_forces(
            points0,
            float(cfg["force_init_height_m"]),
            float(cfg["force_init_band_m"]),
            float(cfg["force_init_floor"]),
        )
    model = PhysicsModel(
        kin_model,
        ContactForces(init_scaled, int(cfg["force_knot_every"]), float(cfg["force_param_scale"])),
    )
    loss = PhysfitLoss(
        kin_loss,
        cfg["weights"],
        fps,
        float(cfg["k1"]),
        float(cfg["k2"]),
        float(cfg["mu"]),
        float(cfg["k_margin_m"]),
        str(cfg["fd_scheme"]),
    )
    info.update(counted_keypoints_2d=n2d, counted_keypoints_3d=n3d)
    return PhysicsProblem(model, loss, cfg, body0, init_scaled, info)


def fit_physics(
    start: InitialMotion,
    det: Detections,
    shape_space: ShapeSpace,
    pose_prior: PosePrior | None,
    fps: float,
    config: Mapping[str, Any] | None = None,
    kinfit_config: Mapping[str, Any] | None = None,
    *,
    beta0: Tensor | None = None,
    scale0: float | None = None,
    log: logging.Logger | None = None,
    desc: str = "physfit",
) -> PhysfitResult:
    """Fit one chunk (module docstring).

    Args:
        start: the motion to start from: the kinematic fit's result (``init: kinfit``, with
            ``beta0`` and ``scale0`` its shape and scale), or the smoothed motion
            (``init: smooth``: the kinematic fit's initial body and base are built from it).
        config: the ``physfit`` section (:data:`DEFAULT_CONFIG`). kinfit_config: the
            ``kinfit`` section (the kinematic loss's options and weights).

    Raises:
        InputError: mismatched frames, fewer than 3 frames, no counted keypoint, a non-finite
            initial loss or result.
    """
    log = log or _LOG
    prob = prepare_physics(
        start,
        det,
        shape_space,
        pose_prior,
        fps,
        config,
        kinfit_config,
        beta0=beta0,
        scale0=scale0,
        log=log,
        desc=desc,
    )
    cfg, model, kin_model, loss = prob.config, prob.model, prob.model.kin, prob.loss
    n = start.n_frames
    with torch.no_grad():
        initial_forces = (model.forces() * pl.force_unit(prob.body0.mass.sum())).numpy()
    log.info(
        "%s: %d frames, %d parameters, start %s; body %.1f kg; %.0f%% of frames with initial "
        "support",
        desc,
        n,
        sum(p.numel() for p in model.parameters()),
        cfg["init"],
        float(prob.body0.mass.sum()),
        100.0 * float((prob.initial_scaled[..., 2].sum(-1) > pl.N_CONTACTS / 2).double().mean()),
    )
    lbfgs_options = {
        "history_size": int(cfg["history_size"]),
        "lr": float(cfg["lr"]),
        "tolerance_grad": float(cfg["tolerance_grad"]),
        "tolerance_change": float(cfg["tolerance_change"]),
        "progress": bool(cfg["progress"]),
        "log": log,
        "log_every": int(cfg["log_every"]),
        "term_names": TERMS,
    }
    warmup = None
    if int(cfg["force_warmup_iterations"]) > 0:
        # The forces alone first, the motion held: the dynamics residual is far more sensitive
        # to the motion's spline parameters than to the forces', so a joint start would bend
        # the motion to fit the initial forces (docs/physfit.md).
        for p in kin_model.parameters():
            p.requires_grad_(False)
        # Only the forces change: the motion-only quantities are computed once.
        warmup = run_lbfgs(
            model,
            loss.held_motion(model),
            int(cfg["force_warmup_iterations"]),
            desc=desc + " forces",
            **lbfgs_options,
        )
        for p in kin_model.parameters():
            p.requires_grad_(True)
    result = run_lbfgs(
        model, lambda: loss(model), int(cfg["iterations"]), desc=desc, **lbfgs_options
    )
    with torch.no_grad():
        st = loss.state(model)
    motion = motion_arrays(st.motion)
    beta = kin_model.beta.detach().numpy().copy()
    scale = float(kin_model.scale.detach())
    residual = np.full((n, 6), np.nan)
    residual[1:-1] = st.residual_per_kg.numpy()
    arrays = {
        **motion,
        "forces": st.forces.numpy(),
        "points": st.points.numpy(),
        "contact": st.contact.numpy(),
    }
    bad = [k for k, v in arrays.items() if not np.isfinite(v).all()]
    if not np.isfinite(residual[1:-1]).all():
        bad.append("residual")
    if bad or not np.isfinite(beta).all() or not math.isfinite(scale):
        raise InputError(f"{desc}: the fit produced non-finite values ({', '.join(bad)})")
    h = result.history["total"]
    log.info(
        "%s: %d iterations, %d evaluations, %.1f s (%s); loss %.6g -> %.6g (best iteration %d); "
        "body %.1f kg; mean residual force %.3f N/kg",
        desc,
        result.iterations,
        result.evaluations,
        result.seconds,
        result.stop_reason,
        h[0],
        h[result.best_iteration],
        result.best_iteration,
        float(st.body.mass.sum()),
        float(np.linalg.norm(residual[1:-1, :3], axis=-1).mean()),
    )
    spline = model.forces.spline
    return PhysfitResult(
        motion=motion,
        beta=beta,
        scale=scale,
        forces=st.forces.numpy(),
        points=st.points.numpy(),
        contact=st.contact.numpy(),
        residual_per_kg=residual,
        body_mass_kg=float(st.body.mass.sum()),
        initial_forces=initial_forces,
        force_spline=(
            spline.knot_values.detach().numpy().copy(),
            spline.tangents.detach().numpy().copy(),
        ),
        knots=spline.knots.numpy().astype(np.int64),
        optim=result,
        info={
            **prob.info,
            "warmup_iterations": warmup.iterations if warmup else 0,
            "warmup_evaluations": warmup.evaluations if warmup else 0,
        },
    )


# ---------------------------------------------------------------------------------------------
# The stage
# ---------------------------------------------------------------------------------------------


def make_physfit_artifact(
    start_path: str | os.PathLike,
    keypoints_path: str | os.PathLike,
    shape_space_path: str | os.PathLike,
    pose_prior_path: str | os.PathLike | None,
    out_path: str | os.PathLike,
    physfit_config: Mapping[str, Any] | None = None,
    kinfit_config: Mapping[str, Any] | None = None,
    fps: float | None = None,
    metadata: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
) -> PhysfitResult:
    """The ``physfit`` stage: ``kinfit.h5`` (or ``smooth.h5`` for ``init: smooth``) +
    ``keypoints.h5`` + priors -> ``physfit.h5``.

    Writes the motion datasets and ``root/*`` (as kinfit), ``shape/beta``, ``scale``,
    ``contact/forces`` (T, 8, 3) N world, ``contact/points`` (T, 8, 3) m world,
    ``contact/c`` (T, 8), ``contact/initial_forces``, ``dynamics/root_residual`` (T, 6) per kg
    (root frame, NaN at the end frames), ``spline/knots`` and ``spline/forces/*`` (the raw
    force parameters), ``loss/*`` per iteration, ``camera/*``; root attributes
    ``body_mass_kg``, ``iterations``, ``evaluations``, ``best_iteration``, ``stop_reason``,
    ``fit_seconds``, ``init``.
    """
    log = log or _LOG
    cfg = resolve_config(physfit_config)
    kin_cfg = resolve_kinfit_config(kinfit_config)
    tune_malloc()
    inp = read_fit_inputs(
        start_path,
        keypoints_path,
        shape_space_path,
        pose_prior_path,
        "physfit",
        fps,
        log,
        body=str(kin_cfg["body"]),
    )
    src = inp.source
    expected = "kinfit" if cfg["init"] == "kinfit" else "smooth"
    if src.attrs.get("stage") != expected:
        raise InputError(
            f"{start_path}: stage {src.attrs.get('stage')!r}, but physfit.init is "
            f"{cfg['init']!r} (needs a {expected}.h5)"
        )
    beta0 = scale0 = None
    if cfg["init"] == "kinfit":
        beta0 = torch.as_tensor(src.read("shape/beta"), dtype=DTYPE)
        scale0 = float(src.read("scale"))
    res = fit_physics(
        inp.motion,
        inp.det,
        inp.shape_space,
        inp.pose_prior,
        inp.fps,
        cfg,
        kin_cfg,
        beta0=beta0,
        scale0=scale0,
        log=log,
        desc=inp.desc,
    )
    datasets = {
        **fitted_motion_datasets(res.motion, res.beta, res.scale),
        "contact/forces": (res.forces, "N: world frame, z normal to the ground"),
        "contact/points": (res.points, "m: world frame"),
        "contact/c": (res.contact, "1: contact variable (tanh(k1 |f~| - k2) + 1) / 2"),
        "contact/initial_forces": (res.initial_forces, "N: world frame, at the start"),
        "dynamics/root_residual": (
            res.residual_per_kg,
            "N/kg (force, 0:3) and N m/kg (torque about the root, 3:6), root frame; "
            "NaN at frames 0 and T-1",
        ),
        "spline/knots": (res.knots, "frame"),
        "spline/forces/knot_values": (res.force_spline[0], "1: raw scaled force (z softplus)"),
        "spline/forces/tangents": (res.force_spline[1], "1/frame"),
    }
    datasets.update(loss_datasets(res.optim.history, {**KIN_TERM_UNITS, **pl.TERM_UNITS}))
    datasets.update(camera_datasets(inp.camera_source))
    write_artifact(
        out_path,
        stage="physfit",
        fps=inp.fps,
        datasets=datasets,
        config={"physfit": cfg, "kinfit": kin_cfg},
        inputs=[str(p) for p in (start_path, keypoints_path, shape_space_path, pose_prior_path)],
        attrs={
            **sequence_attrs(src, metadata),
            "init": cfg["init"],
            "body_mass_kg": res.body_mass_kg,
            "gravity_mps2": GRAVITY,
            "iterations": res.optim.iterations,
            "evaluations": res.optim.evaluations,
            "best_iteration": res.optim.best_iteration,
            "stop_reason": res.optim.stop_reason,
            "fit_seconds": res.optim.seconds,
            "warmup_iterations": res.info["warmup_iterations"],
            "warmup_evaluations": res.info["warmup_evaluations"],
        },
        float64=[
            *FITTED_FLOAT64,
            "spline/forces/knot_values",
            "spline/forces/tangents",
            *(f"loss/{n}" for n in res.optim.history),
        ],
    )
    return res
