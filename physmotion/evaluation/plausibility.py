"""Physical-plausibility metrics of a motion and its contact forces (SPEC.md "Metrics").

Checks of the physics the paper's method enforces (section 3.3: eq. 3's root residual, eq. 4's
contacts, eq. 6's penetration, the friction cone and the unilateral normal force of Table 2),
scored on any motion-bearing stage and on the ground truth itself (docs/metrics.md):

* ``root_residual_N_per_kg`` / ``root_residual_torque_Nm_per_kg``: how far the motion is from
  being explained by its contact forces and gravity (the unactuated root wrench of eq. 3,
  physmotion.dynamics.rnea, per kg). A stage without forces gets the residual with the *best*
  forces the feet could have exerted (``best_nonnegative_forces``): non-negative normal force,
  inside the friction pyramid, only at points near the ground.
* ``penetration_mm`` / ``penetration_max_mm`` / ``penetration_frac``: contact points below the
  ground.
* ``foot_skate_mm``: horizontal contact-point motion while the ground truth has the point in
  contact (``gt_contact_labels``).
* force checks, for stages with estimated forces (physmotion.evaluation.force_checks):
  ``normal_force_min_N``, ``friction_violation_*``, ``force_cap_violation_*``,
  ``swing_load_frac_bw`` and ``cop_inside_support_frac``.

Arrays are numpy float64 in SI units, world frame, z up, the ground the plane ``z = ground_z``
(0 unless a dataset sets ``ground_offset_m``). Contact points and forces are (T, 8, 3) in the
order of physmotion.body.contacts (left foot's 4 corners, then the right's). Every metric returns
NaN where it does not apply (no forces, no contact frames, ...); tables print that as n/a.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from scipy.optimize import nnls

from physmotion.body import contacts
from physmotion.body.contacts import (
    FRICTION_MU,
    NUM_CONTACTS,
    PYRAMID_EDGES,
    pyramid_edges,
)
from physmotion.body.kinematics import forward_kinematics
from physmotion.body.mass import BodyParams, body_params
from physmotion.body.rotations import as_tensor, quat_normalize, quat_to_matrix
from physmotion.dynamics import rnea as dynamics
from physmotion.dynamics.finite_differences import Scheme, finite_differences
from physmotion.evaluation.force_checks import (
    VIOLATION_TOL_BW,
    cop_inside_support,
    cop_inside_support_frac,
    force_cap_violation_frac,
    force_cap_violation_max_N,
    friction_violation_frac,
    friction_violation_max_N,
    normal_force_min_N,
    swing_load_frac_bw,
)

GRAVITY = dynamics.GRAVITY

# Defaults (config keys under ``evaluate:``; docs/metrics.md).
CONTACT_HEIGHT_M = 0.03
CONTACT_SPEED_MPS = 0.2
BEST_FORCES_MAX_HEIGHT_M = 0.1

PLAUSIBILITY_NAMES: tuple[str, ...] = (
    "root_residual_N_per_kg",
    "root_residual_torque_Nm_per_kg",
    "penetration_mm",
    "penetration_max_mm",
    "penetration_frac",
    "foot_skate_mm",
    "gt_contact_frac",
    "normal_force_min_N",
    "friction_violation_frac",
    "friction_violation_max_N",
    "force_cap_violation_frac",
    "force_cap_violation_max_N",
    "swing_load_frac_bw",
    "cop_inside_support_frac",
    "cop_frames",
)
"""Every column ``plausibility_metrics`` returns, in table order."""
FORCE_CHECK_NAMES: tuple[str, ...] = PLAUSIBILITY_NAMES[7:]
"""The columns that need estimated contact forces (NaN for stages without them)."""


# --- motion -> body, contact points, residual -------------------------------------------------


def _motion_tensors(
    root_pos: np.ndarray, root_quat: np.ndarray, local_quat: np.ndarray
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """float64 tensors, quaternions renormalised (artifacts store float32)."""
    return (
        as_tensor(root_pos),
        quat_normalize(as_tensor(root_quat)),
        quat_normalize(as_tensor(local_quat)),
    )


def body_of(bone_lengths: np.ndarray) -> BodyParams:
    """The mass model (physmotion.body.mass, supplementary B) of (23,) bone lengths, float64."""
    return body_params(as_tensor(bone_lengths))


def contact_points_from_motion(
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    local_quat: np.ndarray,
    bone_lengths: np.ndarray,
) -> np.ndarray:
    """(T, 8, 3) world foot contact points of a motion: forward kinematics of its rotations
    with its own bone lengths, then the foot-box corners (physmotion.body.contacts)."""
    rp, rq, lq = _motion_tensors(root_pos, root_quat, local_quat)
    bl = as_tensor(bone_lengths)
    body = body_params(bl)
    joints, glob = forward_kinematics(rp, rq, lq, body.offsets)
    return contacts.contact_points(joints, glob, bl).numpy()


def root_residual_per_kg(
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    local_quat: np.ndarray,
    bone_lengths: np.ndarray,
    fps: float,
    forces: np.ndarray | None = None,
    *,
    scheme: Scheme = "paper",
    body: BodyParams | None = None,
) -> np.ndarray:
    """(T, 6) root residual of eq. 3 per kg, [force N/kg, torque N m/kg] in the root frame.

    Velocities and accelerations by physmotion.dynamics.finite_differences (``scheme``); the
    residual
    by physmotion.dynamics.rnea.root_residual (``method="composite"``, torch float64: the evaluation
    does not depend on the optional C kernel) with the world contact forces
    ``forces`` (T, 8, 3) N, or none. Frames 0 and T-1 (no finite differences) are NaN.
    """
    t = np.asarray(root_pos).shape[0]
    out = np.full((t, 6), np.nan)
    if t < 3:
        return out
    rp, rq, lq = _motion_tensors(root_pos, root_quat, local_quat)
    body = body if body is not None else body_of(bone_lengths)
    d = finite_differences(rp, rq, lq, fps, scheme=scheme)
    f = None if forces is None else as_tensor(forces)[1:-1]
    res = dynamics.root_residual(
        d.root_pos, d.root_quat, d.local_quat, d.v, d.a, f, body, method="composite"
    )
    out[1:-1] = res.per_kg.numpy()
    return out


# --- the best non-negative forces ------------------------------------------------------------


class BestForces(NamedTuple):
    """``best_nonnegative_forces``' result.

    Attributes:
        forces: (T, 8, 3) world contact forces, N (NaN at frames 0 and T-1).
        residual_per_kg: (T, 6) the root residual with them, per kg, root frame (NaN at the
            end frames).
        allowed: (T, 8) the points that were allowed to push (near the ground).
    """

    forces: np.ndarray
    residual_per_kg: np.ndarray
    allowed: np.ndarray


def best_nonnegative_forces(
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    local_quat: np.ndarray,
    bone_lengths: np.ndarray,
    fps: float,
    *,
    mu: float = FRICTION_MU,
    max_height_m: float | None = BEST_FORCES_MAX_HEIGHT_M,
    ground_z: float = 0.0,
    edges: int = PYRAMID_EDGES,
    scheme: Scheme = "paper",
) -> BestForces:
    """The contact forces that best explain a motion that has none (e.g. the ground truth).

    Per frame, the forces f_i at the 8 contact points that minimise the root residual of
    eq. 3 per kg, ||r0 - B f||^2 with r0 the residual without contact (gravity and the
    motion's momentum rate, physmotion.dynamics.rnea.root_residual) and

        B f = (1 / m) [R_0^T sum_i f_i ; R_0^T sum_i (x_i - p_0) x f_i]

    (the composite formula's contact terms: force, and torque about the root joint p_0, in
    the root frame). Force and torque rows are weighted as they come, in N/kg and N m/kg.
    Each f_i = m g sum_k lambda_ik e_k with lambda >= 0 over the ``edges`` edges of the
    friction pyramid (``pyramid_edges``: unilateral, inside the cone ||f_t|| <= mu f_z), so
    the problem is a non-negative least-squares problem of 6 rows and 8 x ``edges`` columns,
    solved exactly per frame by scipy.optimize.nnls (Lawson-Hanson active set).

    Restriction: only points at most ``max_height_m`` above the ground (``z - ground_z``)
    may push; a foot far above the ground cannot carry load, and without the restriction a
    foot in flight would "explain" a jump (None: every point may push). Points below the
    ground may push. No force cap is imposed (the metric asks what the feet could do at
    best). The minimiser of the residual is unique, the forces are not (6 equations): NNLS
    returns a vertex solution (at most 6 active edges per frame), so the force distribution
    over the points is arbitrary; only the resultant wrench is meaningful.

    Args:
        root_pos, root_quat, local_quat, bone_lengths: the motion (artifact datasets).
        fps: frames per second of the motion.
        mu: friction coefficient of the pyramid.
        max_height_m: height above the ground up to which a point may push (m), or None.
        ground_z: height of the ground plane.
        edges: number of pyramid edges (4: the square pyramid of mu = 1 in the brief).
        scheme: finite-difference scheme (physmotion.dynamics.finite_differences).

    Returns:
        BestForces (forces (T, 8, 3) N world, residual per kg (T, 6), allowed (T, 8)).
    """
    t = np.asarray(root_pos).shape[0]
    forces = np.full((t, NUM_CONTACTS, 3), np.nan)
    allowed = np.zeros((t, NUM_CONTACTS), dtype=bool)
    if t < 3:
        return BestForces(forces, np.full((t, 6), np.nan), allowed)
    rp, rq, lq = _motion_tensors(root_pos, root_quat, local_quat)
    bl = as_tensor(bone_lengths)
    body = body_params(bl)
    weight = float(body.total_mass) * GRAVITY
    r0 = root_residual_per_kg(root_pos, root_quat, local_quat, bone_lengths, fps, body=body)
    joints, glob = forward_kinematics(rp, rq, lq, body.offsets)
    points = contacts.contact_points(joints, glob, bl).numpy()
    e = pyramid_edges(mu, edges)  # (K, 3)
    height = points[..., 2] - ground_z
    allowed = np.ones_like(height, dtype=bool) if max_height_m is None else height <= max_height_m
    allowed[[0, -1]] = False
    columns = _pyramid_columns(points, rp.numpy(), quat_to_matrix(rq).numpy(), e)
    lam = _nnls_per_frame(columns, r0, allowed)
    forces[1:-1] = weight * np.einsum("tik,kc->tic", lam[1:-1], e)
    residual = root_residual_per_kg(
        root_pos, root_quat, local_quat, bone_lengths, fps, forces=np.nan_to_num(forces), body=body
    )
    return BestForces(forces, residual, allowed)


def _pyramid_columns(
    points: np.ndarray, root_pos: np.ndarray, rot0: np.ndarray, edges: np.ndarray
) -> np.ndarray:
    """(T, 8, K, 6) the root residual's change per kg per unit ``lambda_ik``.

    A force f = m g e_k at point i changes the residual per kg by
    -(m g / m) [R_0^T e_k ; R_0^T ((x_i - p_0) x e_k)] (the composite formula's contact
    terms); the columns are that without the sign, so the residual with forces is
    ``r0 - columns . lambda``. ``points`` (T, 8, 3) and ``root_pos`` (T, 3) world, ``rot0``
    (T, 3, 3) the root orientation R_0, ``edges`` (K, 3) of ``pyramid_edges``.
    """
    arm = points - np.asarray(root_pos)[:, None]  # (T, 8, 3) x_i - p_0, world
    moment = np.cross(arm[:, :, None, :], edges[None, None])  # (T, 8, K, 3)
    col_f = np.einsum("tba,kb->tka", rot0, edges) * GRAVITY  # (T, K, 3) R^T e_k, same for all i
    col_m = np.einsum("tba,tikb->tika", rot0, moment) * GRAVITY  # (T, 8, K, 3)
    return np.concatenate([np.broadcast_to(col_f[:, None], col_m.shape), col_m], axis=-1)


def _nnls_per_frame(columns: np.ndarray, r0: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """(T, 8, K) lambda >= 0 minimising ||r0_t - A_t lambda_t|| at every frame 1..T-2, with
    A_t the ``columns`` (T, 8, K, 6) of the ``allowed`` (T, 8) points (the others 0)."""
    t, n_points, k, _ = columns.shape
    lam = np.zeros((t, n_points, k))
    for i in range(1, t - 1):
        ok = np.flatnonzero(allowed[i])
        if ok.size == 0:
            continue
        a = columns[i, ok].reshape(-1, 6).T  # (6, n_ok * K)
        x, _ = nnls(a, r0[i], maxiter=50 * a.shape[1])
        lam[i, ok] = x.reshape(ok.size, k)
    return lam


# --- residual metrics -------------------------------------------------------------------------


def _finite_rows(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return x[np.isfinite(x.reshape(x.shape[0], -1)).all(axis=1)]


def root_residual_N_per_kg(residual_per_kg: np.ndarray) -> float:
    """Mean over the frames with a residual (1 .. T-2) of ||residual force|| per kg (N/kg)."""
    r = _finite_rows(residual_per_kg)
    return float(np.linalg.norm(r[:, :3], axis=-1).mean()) if len(r) else float("nan")


def root_residual_torque_Nm_per_kg(residual_per_kg: np.ndarray) -> float:
    """Mean over the frames with a residual of ||residual torque about the root|| per kg."""
    r = _finite_rows(residual_per_kg)
    return float(np.linalg.norm(r[:, 3:], axis=-1).mean()) if len(r) else float("nan")


# --- penetration ------------------------------------------------------------------------------


def penetration_depths(points: np.ndarray, ground_z: float = 0.0) -> np.ndarray:
    """(T, 8) depth below the ground (m, positive below, 0 above) of every contact point."""
    return np.maximum(ground_z - np.asarray(points, dtype=float)[..., 2], 0.0)


def penetration_mm(points: np.ndarray, ground_z: float = 0.0) -> float:
    """Mean depth (mm) over the point-frames below the ground; 0 if none penetrates."""
    d = penetration_depths(points, ground_z)
    below = d > 0
    return float(d[below].mean() * 1000.0) if below.any() else 0.0


def penetration_max_mm(points: np.ndarray, ground_z: float = 0.0) -> float:
    """Deepest penetration (mm) of any contact point in any frame; 0 if none penetrates."""
    d = penetration_depths(points, ground_z)
    return float(d.max() * 1000.0) if d.size else 0.0


def penetration_frac(points: np.ndarray, ground_z: float = 0.0) -> float:
    """Fraction of the point-frames with the point below the ground."""
    d = penetration_depths(points, ground_z)
    return float((d > 0).mean()) if d.size else float("nan")


# --- contact labels and foot skate ------------------------------------------------------------


def point_speeds(points: np.ndarray, fps: float) -> np.ndarray:
    """(T, 8) 3D speed (m/s) of every point: central differences, one-sided at the ends."""
    p = np.asarray(points, dtype=float)
    if p.shape[0] < 2:
        return np.zeros(p.shape[:-1])
    return np.linalg.norm(np.gradient(p, axis=0), axis=-1) * fps


def gt_contact_labels(
    points: np.ndarray,
    fps: float,
    height_m: float = CONTACT_HEIGHT_M,
    speed_mps: float = CONTACT_SPEED_MPS,
    ground_z: float = 0.0,
) -> np.ndarray:
    """(T, 8) bool: the ground truth has point i in contact at frame t (SPEC.md).

    In contact where the point's height above the ground is under ``height_m`` (points below
    the ground included) and its 3D speed (``point_speeds``) under ``speed_mps``.
    """
    p = np.asarray(points, dtype=float)
    return (p[..., 2] - ground_z < height_m) & (point_speeds(p, fps) < speed_mps)


def gt_ground_labels(
    points: np.ndarray, height_m: float = CONTACT_HEIGHT_M, ground_z: float = 0.0
) -> np.ndarray:
    """(T, 8) bool: the ground-truth point is within ``height_m`` of the ground (no speed test).

    The swing check uses these: a foot is in swing when all 4 of its points are higher. The
    speed test of ``gt_contact_labels`` suits foot skate (a still contact) but not swing: the
    corners of a rolling stance foot move faster than 0.2 m/s while it carries the body (on the
    bundled walking takes the ground truth's own best forces put 35-65 % of body weight on
    feet labelled swing by ``gt_contact_labels``, 2-9 % by these).
    """
    p = np.asarray(points, dtype=float)
    return p[..., 2] - ground_z < height_m


def foot_skate_mm(points: np.ndarray, labels: np.ndarray) -> float:
    """Mean horizontal displacement (mm per frame) of contact points while in GT contact.

    Over the frame pairs (t-1, t) where ``labels`` has the point in contact at both frames,
    the mean of ||xy_t - xy_(t-1)|| of ``points`` (the estimate's own contact points). NaN if
    the ground truth has no such pair.
    """
    p = np.asarray(points, dtype=float)
    lab = np.asarray(labels, dtype=bool)
    both = lab[1:] & lab[:-1]
    if not both.any():
        return float("nan")
    step = np.linalg.norm(np.diff(p[..., :2], axis=0), axis=-1)
    return float(step[both].mean() * 1000.0)


def gt_contact_frac(labels: np.ndarray) -> float:
    """Fraction of the point-frames the ground truth has in contact."""
    lab = np.asarray(labels, dtype=bool)
    return float(lab.mean()) if lab.size else float("nan")


# --- everything at once -----------------------------------------------------------------------


def plausibility_metrics(
    points: np.ndarray,
    residual_per_kg: np.ndarray,
    gt_labels: np.ndarray,
    body_mass_kg: float,
    *,
    forces: np.ndarray | None = None,
    mu: float = FRICTION_MU,
    ground_z: float = 0.0,
    score_cop: bool = False,
    ground_labels: np.ndarray | None = None,
    reference_forces: np.ndarray | None = None,
) -> dict[str, float]:
    """Every column of PLAUSIBILITY_NAMES for one motion (docs/metrics.md).

    Args:
        points: (T, 8, 3) the motion's own contact points.
        residual_per_kg: (T, 6) its root residual per kg (with its forces or the best ones).
        gt_labels: (T, 8) ground-truth contact labels (``gt_contact_labels``).
        body_mass_kg: the body mass the force checks scale with (weight m g).
        forces: (T, 8, 3) estimated world contact forces, or None (force checks NaN).
        mu: friction coefficient of the friction check.
        ground_z: ground height.
        score_cop: score the centre of pressure (the evaluation does for standing sequences);
            otherwise ``cop_inside_support_frac`` is NaN and ``cop_frames`` 0.
        ground_labels: (T, 8) ``gt_ground_labels`` for the swing check (None: ``gt_labels``).
        reference_forces: for a motion without estimated forces (the ground truth), forces
            whose swing load is reported as a reference (its best non-negative forces).
    """
    swing_labels = gt_labels if ground_labels is None else ground_labels
    out = {
        "root_residual_N_per_kg": root_residual_N_per_kg(residual_per_kg),
        "root_residual_torque_Nm_per_kg": root_residual_torque_Nm_per_kg(residual_per_kg),
        "penetration_mm": penetration_mm(points, ground_z),
        "penetration_max_mm": penetration_max_mm(points, ground_z),
        "penetration_frac": penetration_frac(points, ground_z),
        "foot_skate_mm": foot_skate_mm(points, gt_labels),
        "gt_contact_frac": gt_contact_frac(gt_labels),
    }
    nan = float("nan")
    out.update(dict.fromkeys(FORCE_CHECK_NAMES, nan))
    out["cop_frames"] = 0.0
    if forces is None:
        if reference_forces is not None:
            out["swing_load_frac_bw"] = swing_load_frac_bw(
                np.nan_to_num(reference_forces), swing_labels, body_mass_kg * GRAVITY
            )
        return out
    weight = body_mass_kg * GRAVITY
    tol = VIOLATION_TOL_BW * weight
    out.update(
        normal_force_min_N=normal_force_min_N(forces),
        friction_violation_frac=friction_violation_frac(forces, mu, tol),
        friction_violation_max_N=friction_violation_max_N(forces, mu),
        force_cap_violation_frac=force_cap_violation_frac(forces, weight, tol),
        force_cap_violation_max_N=force_cap_violation_max_N(forces, weight),
        swing_load_frac_bw=swing_load_frac_bw(forces, swing_labels, weight),
    )
    if score_cop:
        inside = cop_inside_support(forces, points, swing_labels, weight)
        out["cop_inside_support_frac"] = cop_inside_support_frac(inside)
        out["cop_frames"] = float(np.isfinite(inside).sum())
    return out
