"""The physics fit (paper sections 3.3.1-3.3.3, eq. 1-6, Table 2; Table 3 "Ours (dyn)").

The kinematic fit's motion (``kinfit.h5``) is refined by minimising, with a fresh L-BFGS
(memory cleared, SPEC "L-BFGS"; ``physmotion.fitting.lbfgs``) in float64, ::

    L = L_kin + w_dynamics L_dyn + w_e L_e + w_edot L_edot + w_pen L_pen + w_mu L_mu
        + w_cap L_cap

(``physmotion.fitting.physics_losses``; ``L_kin`` of ``physmotion.fitting.kinematic_loss``) over
the motion's spline offsets, ``beta``, ``s`` and the contact forces
(``physmotion.fitting.physics_model``: the model, the contact forces, the dynamics).

**Start** (``physmotion.fitting.starting_point``): a
:class:`physmotion.fitting.motion_model.KinematicModel` whose base motion is the kinematic fit's
result (offsets zero at the start, so the fit starts exactly where kinfit stopped) with the
``beta``, ``s``, shape prior centre and kinematic settings the kinematic fit chose, read from
``kinfit.h5`` (:class:`~physmotion.fitting.starting_point.KinfitChoices`); or, for the ablation
``init: smooth``, the kinematic fit's own starting point built from ``smooth.h5``
(``starting_point.prepare_fit``) with the config's ``kinfit`` section (kinfit.h5 is not read).
The kinematic terms weigh ``kinfit.weights`` overridden by ``physfit.kinematic_weights``. The
forces are first fitted alone (``force_warmup_iterations``, the motion held), then everything
together.

See docs/physfit.md.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from physmotion.body.contacts import FRICTION_MU, NUM_CONTACTS, contact_points_world
from physmotion.body.mass import BodyParams, body_params
from physmotion.body.rotations import Tensor
from physmotion.body.shape import ShapeSpace
from physmotion.dynamics.rnea import GRAVITY, tune_malloc
from physmotion.errors import InputError, check_values, reject_unknown_keys
from physmotion.fitting import physics_losses as pl
from physmotion.fitting.inputs import Detections, InitialMotion, check_fit_inputs, read_fit_inputs
from physmotion.fitting.kinematic_loss import TERMS as KINEMATIC_TERMS
from physmotion.fitting.kinematic_settings import KINFIT_WEIGHT_KEYS
from physmotion.fitting.kinematic_settings import resolve_config as resolve_kinfit_config
from physmotion.fitting.lbfgs import OptimResult, loss_datasets, run_lbfgs
from physmotion.fitting.losses import TERM_UNITS as KIN_TERM_UNITS
from physmotion.fitting.motion_model import FITTED_FLOAT64, fitted_motion_datasets, motion_arrays
from physmotion.fitting.physics_model import (
    ContactForces,
    PhysfitLoss,
    PhysicsModel,
    PhysicsState,
    initial_scaled_forces,
)
from physmotion.fitting.pose_prior import PosePrior
from physmotion.fitting.starting_point import KinfitChoices, prepare_fit, prepare_from_kinfit
from physmotion.io.artifacts import Artifact, camera_datasets, sequence_attrs, write_artifact

_LOG = logging.getLogger(__name__)

TERMS: tuple[str, ...] = KINEMATIC_TERMS + pl.PHYSICS_TERMS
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
    "mu": FRICTION_MU,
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


def kinematic_settings(
    cfg: Mapping[str, Any],
    kinfit_config: Mapping[str, Any] | None,
    kinfit: KinfitChoices | None,
) -> dict[str, Any]:
    """The kinematic settings of this fit: those the kinematic fit chose (``kinfit``, for
    ``init: kinfit``) or the resolved ``kinfit_config`` (``init: smooth``), with ``weights``
    overridden by ``cfg["kinematic_weights"]`` (``cfg``: a resolved ``physfit`` section)."""
    if cfg["init"] == "kinfit":
        if kinfit is None:
            raise ValueError("physfit: init 'kinfit' needs the kinematic fit's choices")
        if kinfit_config is not None:
            raise ValueError("physfit: init 'kinfit' takes its kinfit settings from kinfit.h5")
        kin_cfg = resolve_kinfit_config(kinfit.config)
    else:
        kin_cfg = resolve_kinfit_config(kinfit_config)
    kin_cfg["weights"] = {**kin_cfg["weights"], **cfg["kinematic_weights"]}
    return kin_cfg


def prepare_physics(
    start: InitialMotion,
    det: Detections,
    shape_space: ShapeSpace,
    pose_prior: PosePrior | None,
    fps: float,
    config: Mapping[str, Any] | None = None,
    kinfit_config: Mapping[str, Any] | None = None,
    *,
    kinfit: KinfitChoices | None = None,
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
    kin_cfg = kinematic_settings(cfg, kinfit_config, kinfit)
    n2d, n3d = check_fit_inputs(start, det, float(kin_cfg["min_confidence"]), desc, min_frames=3)
    if cfg["init"] == "smooth":
        setup = prepare_fit(start, det, shape_space, pose_prior, fps, kin_cfg, log, desc)
    else:
        assert kinfit is not None  # kinematic_settings checked it
        setup = prepare_from_kinfit(
            start, det, shape_space, pose_prior, fps, kinfit, kin_cfg, log, desc
        )
    with torch.no_grad():
        m0 = setup.model()
        body0 = body_params(m0.bone_lengths)
        points0 = contact_points_world(m0.joints, m0.global_quat, body0)
        init_scaled = initial_scaled_forces(
            points0,
            float(cfg["force_init_height_m"]),
            float(cfg["force_init_band_m"]),
            float(cfg["force_init_floor"]),
        )
    model = PhysicsModel(
        setup.model,
        ContactForces(init_scaled, int(cfg["force_knot_every"]), float(cfg["force_param_scale"])),
    )
    loss = PhysfitLoss(
        setup.loss,
        cfg["weights"],
        fps,
        float(cfg["k1"]),
        float(cfg["k2"]),
        float(cfg["mu"]),
        float(cfg["k_margin_m"]),
        str(cfg["fd_scheme"]),
    )
    info = {**setup.info, "counted_keypoints_2d": n2d, "counted_keypoints_3d": n3d}
    return PhysicsProblem(model, loss, cfg, body0, init_scaled, info)


def _lbfgs_options(cfg: Mapping[str, Any], log: logging.Logger) -> dict[str, Any]:
    """``run_lbfgs``'s keyword options of a resolved ``physfit`` section."""
    return {
        "history_size": int(cfg["history_size"]),
        "lr": float(cfg["lr"]),
        "tolerance_grad": float(cfg["tolerance_grad"]),
        "tolerance_change": float(cfg["tolerance_change"]),
        "progress": bool(cfg["progress"]),
        "log": log,
        "log_every": int(cfg["log_every"]),
        "term_names": TERMS,
    }


def _warm_up_forces(prob: PhysicsProblem, log: logging.Logger, desc: str) -> OptimResult | None:
    """The forces fitted alone, the motion held (``force_warmup_iterations``; None if 0): the
    dynamics residual is far more sensitive to the motion's spline parameters than to the
    forces', so a joint start would bend the motion to fit the initial forces
    (docs/physfit.md)."""
    n = int(prob.config["force_warmup_iterations"])
    if n <= 0:
        return None
    kin_model = prob.model.kin
    for p in kin_model.parameters():
        p.requires_grad_(False)
    # Only the forces change: the motion-only quantities are computed once.
    warmup = run_lbfgs(
        prob.model,
        prob.loss.held_motion(prob.model),
        n,
        desc=desc + " forces",
        **_lbfgs_options(prob.config, log),
    )
    for p in kin_model.parameters():
        p.requires_grad_(True)
    return warmup


def fit_physics(
    start: InitialMotion,
    det: Detections,
    shape_space: ShapeSpace,
    pose_prior: PosePrior | None,
    fps: float,
    config: Mapping[str, Any] | None = None,
    kinfit_config: Mapping[str, Any] | None = None,
    *,
    kinfit: KinfitChoices | None = None,
    log: logging.Logger | None = None,
    desc: str = "physfit",
) -> PhysfitResult:
    """Fit one chunk (module docstring).

    Args:
        start: the motion to start from: the kinematic fit's result (``init: kinfit``, with
            ``kinfit`` what that fit chose: ``beta``, ``s``, the shape prior's centre and its
            settings), or the smoothed motion (``init: smooth``: the kinematic fit's initial
            body and base are built from it with ``kinfit_config``).
        config: the ``physfit`` section (:data:`DEFAULT_CONFIG`). kinfit_config: the
            ``kinfit`` section, for ``init: smooth`` only.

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
        kinfit=kinfit,
        log=log,
        desc=desc,
    )
    model, loss = prob.model, prob.loss
    with torch.no_grad():
        initial_forces = (model.forces() * pl.force_unit(prob.body0.mass.sum())).numpy()
    log.info(
        "%s: %d frames, %d parameters, start %s; body %.1f kg; %.0f%% of frames with initial "
        "support",
        desc,
        start.n_frames,
        sum(p.numel() for p in model.parameters()),
        prob.config["init"],
        float(prob.body0.mass.sum()),
        100.0 * float((prob.initial_scaled[..., 2].sum(-1) > NUM_CONTACTS / 2).double().mean()),
    )
    warmup = _warm_up_forces(prob, log, desc)
    result = run_lbfgs(
        model,
        lambda: loss(model),
        int(prob.config["iterations"]),
        desc=desc,
        **_lbfgs_options(prob.config, log),
    )
    with torch.no_grad():
        st = loss.state(model)
    res = _fitted(prob, st, initial_forces, result, warmup, desc)
    log.info(
        "%s: %s; body %.1f kg; mean residual force %.3f N/kg",
        desc,
        result.summary(),
        res.body_mass_kg,
        float(np.linalg.norm(res.residual_per_kg[1:-1, :3], axis=-1).mean()),
    )
    return res


def _fitted(
    prob: PhysicsProblem,
    st: PhysicsState,
    initial_forces: np.ndarray,
    result: OptimResult,
    warmup: OptimResult | None,
    desc: str,
) -> PhysfitResult:
    """The result at the kept parameters (state ``st``).

    Raises:
        InputError: a non-finite value in the motion, forces, contacts, residual, beta or s.
    """
    kin_model = prob.model.kin
    n = st.motion.root_pos.shape[0]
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
    spline = prob.model.forces.spline
    return PhysfitResult(
        motion=motion,
        beta=beta,
        scale=scale,
        forces=arrays["forces"],
        points=arrays["points"],
        contact=arrays["contact"],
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


def read_start(
    start_path: str | os.PathLike,
    cfg: Mapping[str, Any],
    kinfit_config: Mapping[str, Any] | None,
    log: logging.Logger,
) -> tuple[KinfitChoices | None, dict[str, Any]]:
    """What the kinematic fit chose (``init: kinfit``; None for ``init: smooth``) and the
    resolved ``kinfit`` settings of this stage: kinfit.h5's, or ``kinfit_config`` (a given
    ``kinfit_config`` that differs from kinfit.h5's is logged and not used).

    Raises:
        InputError: the start artifact is not of the stage ``physfit.init`` needs, or a
            kinfit.h5 without the kinematic fit's choices.
    """
    src = Artifact(start_path)
    expected = "kinfit" if cfg["init"] == "kinfit" else "smooth"
    if src.attrs.get("stage") != expected:
        raise InputError(
            f"{start_path}: stage {src.attrs.get('stage')!r}, but physfit.init is "
            f"{cfg['init']!r} (needs a {expected}.h5)"
        )
    given = resolve_kinfit_config(kinfit_config)
    if cfg["init"] == "smooth":
        return None, given
    choices = KinfitChoices.read(src)
    differ = sorted(k for k in given if k in choices.config and given[k] != choices.config[k])
    if kinfit_config is not None and differ:
        log.warning(
            "%s: kinfit.%s differ from the settings it was made with; the physics fit uses "
            "kinfit.h5's (re-run kinfit to change them)",
            start_path,
            ", kinfit.".join(differ),
        )
    return choices, choices.config


def physfit_datasets(res: PhysfitResult) -> dict[str, tuple[np.ndarray, str]]:
    """The fit's datasets of ``physfit.h5`` but the camera's."""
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
    return datasets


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
    ``fit_seconds``, ``init``. With ``init: kinfit`` the kinematic settings, body, ``beta``, ``s``
    and shape prior centre are kinfit.h5's (:func:`read_start`); ``kinfit_config`` is then
    only compared with them.
    """
    log = log or _LOG
    cfg = resolve_config(physfit_config)
    tune_malloc()
    kinfit, kin_cfg = read_start(start_path, cfg, kinfit_config, log)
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
    res = fit_physics(
        inp.motion,
        inp.det,
        inp.shape_space,
        inp.pose_prior,
        inp.fps,
        cfg,
        kin_cfg if kinfit is None else None,
        kinfit=kinfit,
        log=log,
        desc=inp.desc,
    )
    datasets = physfit_datasets(res)
    datasets.update(camera_datasets(inp.camera_source))
    write_artifact(
        out_path,
        stage="physfit",
        fps=inp.fps,
        datasets=datasets,
        config={"physfit": cfg, "kinfit": kin_cfg},
        inputs=[str(p) for p in (start_path, keypoints_path, shape_space_path, pose_prior_path)],
        attrs={
            **sequence_attrs(inp.source, metadata),
            "init": cfg["init"],
            "body_mass_kg": res.body_mass_kg,
            "gravity_mps2": GRAVITY,
            **res.optim.attrs(),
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
