"""The physics fit (physmotion/fitting/physfit.py, physics_model.py; paper 3.3.1-3.3.3, eq. 1-6):
dynamic consistency at a dynamically consistent truth (a ballistic phase, standing still)
against an independent centre of mass, the initial and unilateral contact forces, gradients
(finite, and against central differences), the stage artifact and what it reads from
kinfit.h5, the ``init: smooth`` ablation, the config, bad detections, and the reduction to the
kinematic loss with the physics weights at zero."""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import shutil

import h5py
import numpy as np
import pytest
import torch
import yaml
from conftest import REPO
from test_kinfit import (
    FPS,
    _base_motion,
    _detections,
    _ground_truth,
    _shape_space,
    _write_inputs,
)

from physmotion.body.contacts import contact_points
from physmotion.body.kinematics import forward_kinematics_np
from physmotion.body.mass import body_params, contact_points_world
from physmotion.body.rotations import quat_conj, quat_exp, quat_rotate
from physmotion.dynamics.rnea import GRAVITY
from physmotion.errors import InputError
from physmotion.fitting import (
    inputs,
    kinematic_loss,
    kinematic_settings,
    lbfgs,
    motion_model,
    physics_model,
    starting_point,
)
from physmotion.fitting import kinfit as kf
from physmotion.fitting import physfit as pf
from physmotion.fitting import physics_losses as pl
from physmotion.fitting.pose_prior import PRIOR_JOINTS, PosePrior
from physmotion.fitting.splines import evaluate, fit_knots, hermite_basis, knot_frames
from physmotion.io.artifacts import Artifact

F64 = torch.float64
E_Z = torch.tensor([0.0, 0.0, 1.0], dtype=F64)


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One torch thread, as in the workflow's jobs (small ops are slower on more threads)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# --- helpers -----------------------------------------------------------------------------------


def _static_base(n: int, root_pos, yaw: float, tilt, local: torch.Tensor) -> inputs.InitialMotion:
    """A motion that holds one pose: root ``root_pos`` (3,), heading ``yaw``, tilt ``tilt``
    (axis-angle about x, y), joint rotations ``local`` (23, 4) at every frame."""
    ss = _shape_space()
    xy = quat_exp(torch.tensor([[tilt[0], tilt[1], 0.0]], dtype=F64))
    return inputs.InitialMotion(
        root_pos=torch.as_tensor(root_pos, dtype=F64).expand(n, 3).clone(),
        yaw=torch.full((n,), float(yaw), dtype=F64),
        xy_quat=xy.expand(n, 4).clone(),
        local_quat=local.expand(n, 23, 4).clone(),
        bone_lengths=torch.as_tensor(ss.mean, dtype=F64),
    )


def _kin_loss(model: motion_model.KinematicModel) -> kinematic_loss.KinematicLoss:
    """A KinfitLoss (default weights) against exact detections of the model's motion."""
    with torch.no_grad():
        joints = model().joints
    return kinematic_loss.KinematicLoss(
        _detections(joints, confidence=0.9), kf.DEFAULT_CONFIG["weights"], FPS, model.shape_space
    )


def _prior() -> PosePrior:
    d = 3 * len(PRIOR_JOINTS)
    return PosePrior(
        means=np.zeros((2, d)),
        covariances=np.stack([np.eye(d) * 0.2, np.eye(d) * 0.5]),
        weights=np.array([0.5, 0.5]),
    )


def _set_raw_normal(forces: physics_model.ContactForces, raw: float) -> None:
    """Make the forces' spline constant: tangential 0, normal parameter ``raw`` (softplus)."""
    with torch.no_grad():
        forces.spline.knot_values.zero_()
        forces.spline.knot_values[..., 2] = raw / forces.param_scale
        forces.spline.tangents.zero_()


def _centre_of_mass(st: physics_model.PhysicsState) -> torch.Tensor:
    """(T, 3) world COM from the body's masses and COMs and the motion's joints/rotations."""
    m = st.motion
    t = m.joints.shape[0]
    com_world = m.joints + quat_rotate(m.global_quat, st.body.com.expand(t, 24, 3))
    return (st.body.mass[:, None] * com_world).sum(1) / st.body.mass.sum()


def _to_root(st: physics_model.PhysicsState, world: torch.Tensor) -> torch.Tensor:
    """(T, 3) world vectors in the root frame, frames 1..T-2 (the residual's frames)."""
    return quat_rotate(quat_conj(st.motion.root_quat), world)[1:-1]


# --- 1. dynamic consistency at the truth -------------------------------------------------------


def _ballistic(gravity: float, scheme: str, n: int = 17):
    """A fixed pose (random joints, tilted, turned) whose root follows
    ``p0 + v0 t - gravity t^2 / 2 e_z`` through the root-offset spline, 2-3 m up."""
    ss = _shape_space()
    local = quat_exp(torch.as_tensor(np.random.default_rng(0).normal(0, 0.3, (23, 3)), dtype=F64))
    p0 = torch.tensor([0.3, -0.2, 3.0], dtype=F64)
    base = _static_base(n, p0, 0.7, (0.1, -0.05), local)
    model = motion_model.KinematicModel(base, ss, torch.tensor([0.02, 0.05], dtype=F64), 1.0, 8)
    t = torch.arange(n, dtype=F64) / FPS
    v0 = torch.tensor([0.5, 0.2, 1.5], dtype=F64)
    path = v0 * t[:, None] - 0.5 * gravity * (t * t)[:, None] * E_Z
    kv, tg = fit_knots(path, 8, method="lstsq")
    with torch.no_grad():
        model.root_offset.knot_values.copy_(kv)
        model.root_offset.tangents.copy_(tg)
        root = model().root_pos
    # Cubic Hermite splines hold a parabola exactly.
    assert (root - p0 - path).abs().max() < 1e-12
    forces = physics_model.ContactForces(torch.zeros(n, 8, 3, dtype=F64), 8, 30.0)
    phys = physics_model.PhysicsModel(model, forces)
    loss = physics_model.PhysfitLoss(
        _kin_loss(model), pf.DEFAULT_PHYSICS_WEIGHTS, FPS, fd_scheme=scheme
    )
    return phys, loss


@pytest.mark.parametrize("scheme", ["paper", "central"])
def test_a_ballistic_phase_has_zero_residual_and_a_glide_without_gravity_has_g(scheme):
    phys, loss = _ballistic(GRAVITY, scheme)
    with torch.no_grad():
        st = loss.state(phys)
    assert st.points[..., 2].min() > 1.5  # feet far above the ground
    # The zero initial force is the softplus floor, 1e-4 scaled per point: 8 x 1e-4 x m g / 8
    # upward in all, so the residual force is -1e-4 g e_z (root frame) and nothing else.
    floor_force = 1e-4 * GRAVITY * _to_root(st, E_Z.expand(17, 3))
    assert (st.residual_per_kg[:, :3] + floor_force).abs().max() < 1e-9
    assert st.residual_per_kg.abs().max() < 2e-3
    # With the normal force parameters far negative the forces are ~0 and so is the residual.
    _set_raw_normal(phys.forces, -40.0)
    with torch.no_grad():
        st = loss.state(phys)
        terms = loss.physics_terms(st)
    assert st.forces.abs().max() < 1e-12
    assert st.residual_per_kg.shape == (15, 6)
    assert st.residual_per_kg.abs().max() < 1e-9
    assert float(terms["dynamics"]) < 1e-18
    assert float(terms["pen"]) == 0.0

    # The same motion without gravity's parabola (a straight line at constant velocity): the
    # body is not accelerating, so the root must carry its weight: F / m = g e_z, and the
    # torque about the root is that of the weight at the centre of mass, (c - p) x g e_z.
    phys, loss = _ballistic(0.0, scheme)
    _set_raw_normal(phys.forces, -40.0)
    with torch.no_grad():
        st = loss.state(phys)
        terms = loss.physics_terms(st)
    res = st.residual_per_kg
    np.testing.assert_allclose(res[:, :3].norm(dim=-1).numpy(), GRAVITY, rtol=1e-12)
    assert (res[:, :3] - GRAVITY * _to_root(st, E_Z.expand(17, 3))).abs().max() < 1e-9
    lever = _centre_of_mass(st) - st.motion.root_pos
    torque = torch.linalg.cross(lever, GRAVITY * E_Z.expand(17, 3), dim=-1)
    assert torque[1:-1].norm(dim=-1).min() > 0.1  # a real check: the COM is off the root
    assert (res[:, 3:] - _to_root(st, torque)).abs().max() < 1e-9
    expected_loss = float((res * res).sum(-1).mean())
    assert float(terms["dynamics"]) == pytest.approx(expected_loss, rel=1e-12)
    assert float(terms["dynamics"]) > GRAVITY**2


def _standing(n: int = 12):
    """Standing still: legs straight (feet flat), the upper body in a random pose, turned,
    the soles exactly on the ground."""
    ss = _shape_space()
    rng = np.random.default_rng(5)
    aa = rng.normal(0, 0.1, (23, 3))
    legs = [1, 2, 4, 5, 7, 8, 10, 11]  # hips, knees, ankles, feet: joint j is row j - 1
    aa[[j - 1 for j in legs]] = 0.0
    local = quat_exp(torch.as_tensor(aa, dtype=F64))
    base = _static_base(n, [0.4, 0.1, 1.0], -0.6, (0.0, 0.0), local)
    model = motion_model.KinematicModel(base, ss, torch.tensor([-0.03, 0.1], dtype=F64), 1.0, 8)
    with torch.no_grad():
        m = model()
        body_points = contact_points(m.joints, m.global_quat, m.bone_lengths)
        model.base_root_pos[:, 2] -= body_points[..., 2].min()
    return model


def _support_through_com(st: physics_model.PhysicsState) -> torch.Tensor:
    """(8,) vertical forces (N) at frame 0's points: sum m g, resultant through the COM (the
    minimum-norm solution of sum f = m g and zero torque about the COM's x and y axes)."""
    points = st.points[0]
    com = _centre_of_mass(st)[0]
    mass = st.body.mass.sum()
    a = torch.stack([torch.ones(8, dtype=F64), points[:, 0] - com[0], points[:, 1] - com[1]])
    b = torch.stack([mass * GRAVITY, mass * 0.0, mass * 0.0])
    fz = a.T @ torch.linalg.solve(a @ a.T, b)
    assert torch.allclose(a @ fz, b, atol=1e-9) and (fz > 0).all(), fz
    return fz


def test_standing_still_with_the_weight_through_the_centre_of_mass_has_zero_residual():
    n = 12
    model = _standing(n)
    probe = physics_model.PhysicsModel(
        model, physics_model.ContactForces(torch.zeros(n, 8, 3, dtype=F64), 8)
    )
    loss = physics_model.PhysfitLoss(_kin_loss(model), pf.DEFAULT_PHYSICS_WEIGHTS, FPS)
    with torch.no_grad():
        st = loss.state(probe)
    assert st.points[..., 2].abs().max() < 1e-12  # the 8 sole corners on the ground
    mass = float(st.body.mass.sum())
    fz = _support_through_com(st)
    assert (fz > 0.02 * mass * GRAVITY / 8).all(), fz  # the COM is well inside the support
    scaled = torch.zeros(n, 8, 3, dtype=F64)
    scaled[..., 2] = fz / (mass * GRAVITY / 8)
    for knot_every in (1, 8):  # constant in time: the spline is exact either way
        phys = physics_model.PhysicsModel(
            model, physics_model.ContactForces(scaled, knot_every, 30.0)
        )
        with torch.no_grad():
            st = loss.state(phys)
            terms = loss.physics_terms(st)
        assert (st.forces[..., 2] - fz).abs().max() < 1e-9
        assert st.residual_per_kg.abs().max() < 1e-9, st.residual_per_kg.abs().max()
        assert float(terms["dynamics"]) < 1e-18
        # eq. 5 on the loaded points: every point carries more than 0.3 of its share, c > 1/2
        expected_c = 0.5 * (
            np.tanh(10.0 * np.sqrt(scaled[0, :, 2].numpy() ** 2 + 1e-6) - 3.0) + 1.0
        )
        np.testing.assert_allclose(
            st.contact.numpy(), np.broadcast_to(expected_c, (n, 8)), atol=1e-12
        )
        assert (st.contact > 0.5).all()
        assert float(terms["e"]) < 1e-24 and float(terms["edot"]) < 1e-24
        assert float(terms["pen"]) == 0.0 and float(terms["mu"]) < 1e-9
        assert float(terms["cap"]) == 0.0

    # The same weight shared equally (resultant through the centroid of the corners, not the
    # COM): the residual torque is the weight's moment about the root minus the forces'.
    equal = torch.zeros(n, 8, 3, dtype=F64)
    equal[..., 2] = 1.0
    phys = physics_model.PhysicsModel(model, physics_model.ContactForces(equal, 8, 30.0))
    with torch.no_grad():
        st = loss.state(phys)
    root = st.motion.root_pos
    weight = torch.linalg.cross(_centre_of_mass(st) - root, GRAVITY * E_Z.expand(n, 3), dim=-1)
    push = torch.linalg.cross(st.points - root[:, None], st.forces, dim=-1).sum(1) / mass
    assert (st.residual_per_kg[:, :3]).abs().max() < 1e-9
    expected = _to_root(st, weight - push)
    assert expected.norm(dim=-1).min() > 1e-3
    assert (st.residual_per_kg[:, 3:] - expected).abs().max() < 1e-9


@pytest.mark.parametrize("scheme", ["paper", "central"])
def test_a_bounce_with_forces_varying_in_time_has_zero_residual_at_every_frame(scheme):
    """The standing support scaled by s_t = 1 + 0.5 sin(...) per frame: the root (the pose held)
    accelerates by (s_t - 1) g, frame by frame (the supplementary A pairing: frame n's
    acceleration is (p_(n+1) - 2 p_n + p_(n-1)) / dt^2). A force spline with a knot at every
    frame holds the forces exactly; forces one frame off would leave (s_(t+1) - s_t) g."""
    n = 24
    model = _standing(n)
    loss = physics_model.PhysfitLoss(
        _kin_loss(model), pf.DEFAULT_PHYSICS_WEIGHTS, FPS, fd_scheme=scheme
    )
    probe = physics_model.PhysicsModel(
        model, physics_model.ContactForces(torch.zeros(n, 8, 3, dtype=F64), 8)
    )
    with torch.no_grad():
        st = loss.state(probe)
        fz = _support_through_com(st)
    s = 1.0 + 0.5 * torch.sin(2 * math.pi * torch.arange(n, dtype=F64) / 12)
    dt = 1.0 / FPS
    z = torch.zeros(n, dtype=F64)
    z[1] = 0.3 * dt
    for t in range(1, n - 1):
        z[t + 1] = 2 * z[t] - z[t - 1] + (s[t] - 1.0) * GRAVITY * dt * dt
    with torch.no_grad():
        model.base_root_pos[:, 2] += z
    mass = float(st.body.mass.sum())
    scaled = torch.zeros(n, 8, 3, dtype=F64)
    scaled[..., 2] = s[:, None] * fz / (mass * GRAVITY / 8)
    phys = physics_model.PhysicsModel(model, physics_model.ContactForces(scaled, 1, 30.0))
    with torch.no_grad():
        st = loss.state(phys)
    assert (st.scaled_forces - scaled).abs().max() < 1e-9
    assert st.residual_per_kg.abs().max() < 1e-8, st.residual_per_kg.abs().max()
    # The check has teeth: the forces one frame late leave (s_t - s_(t-1)) g, up to 0.25 g.
    late = torch.cat([scaled[:1], scaled[:-1]])
    with torch.no_grad():
        st = loss.state(
            physics_model.PhysicsModel(model, physics_model.ContactForces(late, 1, 30.0))
        )
    np.testing.assert_allclose(
        st.residual_per_kg[:, :3].norm(dim=-1).numpy(),
        (GRAVITY * (s[1:-1] - s[:-2]).abs()).numpy(),
        atol=1e-8,
    )


# --- 2. initial forces ---------------------------------------------------------------------


@pytest.mark.parametrize("floor", [0.05, 1e-3])
def test_initial_forces_share_the_weight_among_the_points_near_the_ground(floor):
    """The points below the height limit share 8 (scaled: m g) with weights
    exp(-(z - z_min) / band), every point gets the floor on top; flight: the floor only."""
    height, band = 0.25, 0.03
    z = np.array(
        [
            [0.0, 0.01, 0.02, 0.05, 0.1, 0.3, 0.0, 0.029],  # the lowest carry most
            [0.3, 0.31, 0.4, 0.5, 0.35, 0.6, 0.3, 0.32],  # flight: lowest above the limit
            [0.2, 0.22, 0.26, 0.4, 0.5, 0.5, 0.5, 0.5],  # only 2 points below the limit
            [-0.02] * 8,  # all 8 equally (below ground too)
            [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.249],  # one point alone
        ]
    )
    rng = np.random.default_rng(2)
    pts = np.concatenate([rng.normal(0, 0.3, (len(z), 8, 2)), z[..., None]], -1)
    f = physics_model.initial_scaled_forces(
        torch.as_tensor(pts, dtype=F64), height, band, floor
    ).numpy()
    assert f.shape == (len(z), 8, 3)
    assert (f[..., :2] == 0).all()
    for t, zt in enumerate(z):
        w = np.array([math.exp(-(zi - zt.min()) / band) if zi <= height else 0.0 for zi in zt])
        expected = floor + (8.0 * w / w.sum() if w.sum() > 0 else 0.0)
        np.testing.assert_allclose(f[t, :, 2], expected, rtol=1e-12, err_msg=f"frame {t}")
    support = np.array([1, 0, 1, 1, 1])
    np.testing.assert_allclose(f[..., 2].sum(-1), 8.0 * support + 8 * floor, rtol=1e-12)
    loaded = f[..., 2] > floor + 1e-9
    assert loaded.sum(-1).tolist() == [7, 0, 2, 8, 1]
    np.testing.assert_allclose(f[3, :, 2], 1.0 + floor, rtol=1e-12)
    np.testing.assert_allclose(f[4, 7, 2], 8.0 + floor, rtol=1e-12)
    # A point 5 cm above the lowest gets exp(-5/3) of the lowest's share.
    ratio = (f[0, 3, 2] - floor) / (f[0, 0, 2] - floor)
    assert ratio == pytest.approx(math.exp(-0.05 / band), rel=1e-12)


# --- 3. contact forces ---------------------------------------------------------------------


def test_contact_forces_are_unilateral_for_any_parameters():
    n = 40
    step = torch.zeros(n, 8, 3, dtype=F64)
    step[:19, :, 2] = 1.0  # stance, then the foot lifts off
    # A Hermite spline through the stance-to-swing step overshoots below zero ...
    kv, tg = fit_knots(step, 8, method="lstsq")
    plain = evaluate(kv, tg, hermite_basis(knot_frames(n, 8)))
    assert plain[..., 2].min() < -0.05
    # ... the contact forces (softplus of the spline) do not, here and for any parameters.
    forces = physics_model.ContactForces(step, 8, 30.0)
    with torch.no_grad():
        assert (forces()[..., 2] >= 0).all()
        rng = np.random.default_rng(7)
        for scale in (1.0, 30.0):
            for _ in range(3):
                forces.spline.knot_values.copy_(
                    torch.as_tensor(rng.normal(0, 20.0 / scale, forces.spline.knot_values.shape))
                )
                forces.spline.tangents.copy_(
                    torch.as_tensor(rng.normal(0, 20.0 / scale, forces.spline.tangents.shape))
                )
                raw = forces.spline()
                f = forces()
                assert (raw[..., 2] < 0).any()  # the parameter itself goes negative
                assert (f[..., 2] >= 0).all() and torch.isfinite(f).all()
                assert torch.equal(f[..., :2], raw[..., :2] * forces.param_scale)


def test_contact_forces_reproduce_smooth_initial_forces_for_any_parameter_scale():
    n = 40
    t = torch.arange(n, dtype=F64)
    smooth = torch.zeros(n, 8, 3, dtype=F64)
    smooth[..., 2] = (1 + 0.5 * torch.sin(2 * math.pi * t / n))[:, None] * torch.linspace(
        0.5, 1.5, 8, dtype=F64
    )
    smooth[..., 0] = 0.1 * torch.cos(2 * math.pi * t / n)[:, None]
    smooth[..., 1] = -0.05
    unit = physics_model.ContactForces(smooth, 8, 1.0)
    scaled = physics_model.ContactForces(smooth, 8, 30.0)
    with torch.no_grad():
        f1, f30 = unit(), scaled()
    assert (f1 - smooth).abs().max() < 5e-3  # 5 knots per period of the sine
    assert (f30 - f1).abs().max() < 1e-12  # the scale changes the parametrisation only
    sk, uk = scaled.spline.knot_values.detach(), unit.spline.knot_values.detach()
    assert torch.allclose(sk * 30.0, uk, atol=1e-12)
    assert torch.allclose(scaled.spline.tangents.detach() * 30.0, unit.spline.tangents, atol=1e-12)
    # A constant force is held exactly.
    const = torch.zeros(n, 8, 3, dtype=F64)
    const[..., 2] = torch.linspace(0.2, 2.0, 8, dtype=F64)
    const[..., 0] = 0.3
    with torch.no_grad():
        assert (physics_model.ContactForces(const, 8, 30.0)() - const).abs().max() < 1e-12


def test_the_physics_terms_see_scaled_forces_and_the_configured_constants():
    """Analytic values on a standing body: friction and cap in scaled units (f~ = 1 per point
    standing), c with the configured k1, k2, penetration with the configured margin."""
    n = 12
    model = _standing(n)
    with torch.no_grad():
        model.base_root_pos[:, 2] -= 0.03  # every sole corner 3 cm below the ground
    scaled = torch.zeros(n, 8, 3, dtype=F64)
    scaled[..., 0] = 1.2  # tangential 1.2 against mu f_n = 0.5 x 2 = 1
    scaled[..., 2] = 2.0
    scaled[:, 0] = torch.tensor([0.0, 6.0, 8.0], dtype=F64)  # |f~| = 10 > 8 (the cap)
    scaled[:, 4:] = torch.tensor([0.02, 0.0, 0.1], dtype=F64)  # light, inside the cone
    phys = physics_model.PhysicsModel(model, physics_model.ContactForces(scaled, 8, 30.0))
    weights = {k: 1.0 for k in pf.PHYSFIT_WEIGHT_KEYS}
    loss = physics_model.PhysfitLoss(
        _kin_loss(model), weights, FPS, k1=5.0, k2=1.0, mu=0.5, k_margin_m=0.01
    )
    with torch.no_grad():
        st = loss.state(phys)
        terms = loss.physics_terms(st)
    mass = float(st.body.mass.sum())
    assert (st.forces - scaled * mass * GRAVITY / 8).abs().max() < 1e-9
    norm = np.sqrt((scaled[0].numpy() ** 2).sum(-1) + 1e-6)
    np.testing.assert_allclose(st.contact[0].numpy(), 0.5 * (np.tanh(5 * norm - 1) + 1), atol=1e-12)
    assert (st.contact[:, 4:] < 0.4).all()  # k1 |f~| - k2 < 0 for the light points
    assert float(terms["pen"]) == pytest.approx(8 * 0.02**2, rel=1e-9)
    tangential = math.sqrt(1.2**2 + 1e-6)
    cone = 3 * (tangential - 1.0) ** 2 + (math.sqrt(36 + 1e-6) - 0.5 * 8) ** 2  # point 0: 6 > 4
    assert float(terms["mu"]) == pytest.approx(cone, rel=1e-9)
    assert float(terms["cap"]) == pytest.approx((math.sqrt(100 + 1e-6) - 8) ** 2, rel=1e-9)
    assert float(terms["e"]) == pytest.approx(float((st.contact * 0.03**2).sum(-1).mean()))
    assert float(terms["edot"]) < 1e-24


# --- 4. gradients --------------------------------------------------------------------------


def _tiny_fit(n: int = 12, on_ground: bool = False, zero_forces: bool = False, seed: int = 0):
    """A 12-frame physics model with random spline offsets and forces, and its loss with every
    term on (the pose prior too)."""
    ss = _shape_space()
    base = _base_motion(n, seed)
    gt = _ground_truth(base, ss, np.array([0.02, 0.05]), seed=seed + 1)
    beta0 = torch.tensor([0.01, -0.02], dtype=F64)
    if on_ground:
        with torch.no_grad():
            m = motion_model.KinematicModel(base, ss, beta0, 1.0)()
            lowest = contact_points(m.joints, m.global_quat, m.bone_lengths)[..., 2].min(-1)
        base.root_pos[:, 2] -= lowest.values
    model = motion_model.KinematicModel(base, ss, beta0, 1.05)
    rng = np.random.default_rng(seed + 10)
    if not on_ground:  # random spline offsets (on the ground: the base motion itself)
        with torch.no_grad():
            for name, p in model.named_parameters():
                if "offset" in name:
                    p.add_(torch.as_tensor(rng.normal(0, 0.01, p.shape)))
    with torch.no_grad():
        m = model()
        points = contact_points_world(m.joints, m.global_quat, body_params(m.bone_lengths))
    init = physics_model.initial_scaled_forces(points, 0.25, 0.03)
    forces = physics_model.ContactForces(init, 4, 30.0)
    if zero_forces:
        _set_raw_normal(forces, -1000.0)  # softplus underflows: exactly zero
    else:
        with torch.no_grad():
            for p in forces.parameters():
                p.add_(torch.as_tensor(rng.normal(0, 0.5 / 30.0, p.shape)))
    # world-frame 3D detections as well (backend trajectory), so that term is on too
    det = dataclasses.replace(
        _detections(gt.joints, confidence=0.9), trajectory3d=torch.as_tensor(gt.joints) + 0.01
    )
    # every term on, the (default-off) ground prior too, so each one's gradient is checked
    kin_weights = {**kf.DEFAULT_CONFIG["weights"], "w_ground": 1000.0}
    kin_loss = kinematic_loss.KinematicLoss(det, kin_weights, FPS, ss, _prior())
    weights = {k: 1.0 + v for k, v in pf.DEFAULT_PHYSICS_WEIGHTS.items()}
    return physics_model.PhysicsModel(model, forces), physics_model.PhysfitLoss(
        kin_loss, weights, FPS
    )


@pytest.mark.parametrize(
    "on_ground, zero_forces", [(False, False), (True, False), (True, True), (False, True)]
)
def test_the_total_loss_has_finite_gradients_for_every_parameter(on_ground, zero_forces):
    model, loss = _tiny_fit(on_ground=on_ground, zero_forces=zero_forces)
    with torch.no_grad():
        st = loss.state(model)
    if on_ground:
        lowest = st.points[..., 2].min(-1).values
        assert lowest.abs().max() < 1e-12  # a point exactly on the ground at every frame
    if zero_forces:
        assert (st.forces == 0).all()
    total, weighted = loss(model)
    assert set(weighted) == set(pf.TERMS)
    assert torch.isfinite(total)
    total.backward()
    names = dict(model.named_parameters())
    assert {"forces.spline.knot_values", "forces.spline.tangents", "kin.beta"} <= set(names)
    for name, p in names.items():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
    assert names["forces.spline.knot_values"].grad.abs().max() > 0


def _directional_check(model, loss_fn, params, rng, h: float = 1e-5) -> tuple[float, float]:
    """(central difference, autograd) of ``loss_fn`` along a random unit direction in
    ``params`` (the others held)."""
    for p in model.parameters():
        p.grad = None
    total, _ = loss_fn(model)
    total.backward()
    d = [torch.as_tensor(rng.normal(size=p.shape), dtype=F64) for p in params]
    norm = math.sqrt(sum(float((x * x).sum()) for x in d))
    d = [x / norm for x in d]
    grads = [torch.zeros_like(p) if p.grad is None else p.grad for p in params]  # s: no 3D term
    analytic = sum(float((g * x).sum()) for g, x in zip(grads, d, strict=True))
    values = []
    with torch.no_grad():
        for sign in (1.0, -1.0):
            for p, x in zip(params, d, strict=True):
                p.add_(sign * h * x)
            values.append(float(loss_fn(model)[0]))
            for p, x in zip(params, d, strict=True):
                p.sub_(sign * h * x)
    return (values[0] - values[1]) / (2 * h), analytic


def test_the_gradient_matches_central_differences_along_random_directions():
    """The whole loss, and the physics terms alone (the kinematic weights 0), along random
    directions in all parameters, in the forces' only and in the motion's only (float64;
    h = 1e-5 agrees to ~1e-9 here)."""
    model, loss = _tiny_fit(seed=3)
    no_kin = {k: 0.0 for k in loss.kin_loss.weights}
    physics_only = physics_model.PhysfitLoss(
        dataclasses.replace(loss.kin_loss, weights=no_kin), loss.weights, FPS
    )
    groups = {
        "all": list(model.parameters()),
        "forces": list(model.forces.parameters()),
        "motion": list(model.kin.parameters()),
    }
    rng = np.random.default_rng(11)
    for loss_name, loss_fn in (("total", loss), ("physics", physics_only)):
        for group, params in groups.items():
            numeric, analytic = _directional_check(model, loss_fn, params, rng)
            assert abs(analytic) > 1e-3, (loss_name, group, analytic)
            assert numeric == pytest.approx(analytic, rel=1e-6), (loss_name, group, numeric)
    _, weighted = physics_only(model)
    assert set(weighted) == set(pl.PHYSICS_TERMS)


def _held_and_full(seed: int, scheme: str, overrides=None):
    """A tiny fit with the motion's parameters frozen, its loss (physics weights updated by
    ``overrides``) and the held-motion loss."""
    model, loss = _tiny_fit(seed=seed)
    weights = {**loss.weights, **(overrides or {})}
    loss = dataclasses.replace(loss, fd_scheme=scheme, weights=weights)
    for p in model.kin.parameters():
        p.requires_grad_(False)
    return model, loss, loss.held_motion(model)


@pytest.mark.parametrize("scheme", ["paper", "central"])
@pytest.mark.parametrize("w_dynamics", [None, 0.0])
def test_the_held_motion_loss_equals_the_full_loss_in_value_and_force_gradient(scheme, w_dynamics):
    """The force warm-up's cached loss (motion-only quantities computed once, the residual
    through its affine map in the forces) at random force parameters: every weighted term and
    the forces' gradient equal the full loss's to round-off; the motion is not touched."""
    overrides = None if w_dynamics is None else {"w_dynamics": w_dynamics}
    model, loss, held = _held_and_full(5, scheme, overrides)
    motion_before = [p.detach().clone() for p in model.kin.parameters()]
    params = list(model.forces.parameters())
    rng = np.random.default_rng(4)
    for trial in range(3):
        if trial:
            with torch.no_grad():
                for p in params:
                    p.add_(torch.as_tensor(rng.normal(0, 0.3 / 30.0, p.shape)))
        results = []
        for fn in (held, lambda: loss(model)):
            for p in params:
                p.grad = None
            total, weighted = fn()
            total.backward()
            results.append((total.detach(), weighted, [p.grad.clone() for p in params]))
        (t_h, w_h, g_h), (t_f, w_f, g_f) = results
        assert list(w_h) == list(w_f)
        assert float(t_h) == pytest.approx(float(t_f), rel=1e-12, abs=1e-14)
        for name in w_f:
            value = float(w_f[name].detach())
            assert float(w_h[name].detach()) == pytest.approx(value, rel=1e-11, abs=1e-14)
        for a, b in zip(g_h, g_f, strict=True):
            assert float((a - b).abs().max()) <= 1e-11 * max(float(b.abs().max()), 1.0)
        assert w_dynamics == 0.0 or float(w_f["dynamics"].detach()) > 0
    for p, q in zip(model.kin.parameters(), motion_before, strict=True):
        assert torch.equal(p, q) and p.grad is None


def test_the_cached_force_warmup_gives_the_uncached_warmup_result():
    """L-BFGS on the held-motion loss and on the full loss with the motion frozen (as
    fit_physics ran its warm-up before the cache): the same forces, loss history and
    iteration counts to 1e-10."""
    runs = []
    for cached in (True, False):
        model, loss, held = _held_and_full(7, "paper")
        fn = held if cached else (lambda loss=loss, model=model: loss(model))
        res = lbfgs.run_lbfgs(model, fn, 15, term_names=pf.TERMS)
        runs.append((res, [p.detach().clone() for p in model.forces.parameters()]))
    (r_c, p_c), (r_u, p_u) = runs
    assert r_c.iterations == r_u.iterations == 15
    assert r_c.evaluations == r_u.evaluations
    assert r_c.stop_reason == r_u.stop_reason
    assert r_c.history["total"][-1] < 0.5 * r_c.history["total"][0]
    for name, values in r_u.history.items():
        np.testing.assert_allclose(r_c.history[name], values, rtol=1e-10, atol=1e-12)
    for a, b in zip(p_c, p_u, strict=True):
        assert float((a - b).abs().max()) < 1e-10


def test_fit_physics_warms_up_with_the_held_motion_loss(monkeypatch):
    """fit_physics runs its force warm-up on ``PhysfitLoss.held_motion`` (the cached loss)."""
    calls = []
    original = physics_model.PhysfitLoss.held_motion

    def spy(self, model):
        calls.append(model)
        return original(self, model)

    monkeypatch.setattr(physics_model.PhysfitLoss, "held_motion", spy)
    ss = _shape_space()
    base = _base_motion(12, 0)
    gt = _ground_truth(base, ss, np.array([0.02, 0.05]), seed=1)
    det = _detections(gt.joints, confidence=0.9)
    beta0 = torch.tensor([0.01, -0.02], dtype=F64)
    cfg = {"iterations": 2, "force_warmup_iterations": 3, "progress": False}
    kin_cfg = kinematic_settings.resolve_config({"progress": False})
    choices = starting_point.KinfitChoices(beta0, 1.0, beta0.clone(), kin_cfg)
    res = pf.fit_physics(base, det, ss, _prior(), FPS, cfg, kinfit=choices)
    assert len(calls) == 1
    assert res.info["warmup_iterations"] == 3


# --- 9. the physics weights at zero ----------------------------------------------------------


def test_with_the_physics_weights_at_zero_the_loss_is_the_kinematic_loss():
    model, loss = _tiny_fit(seed=1)
    zero = {k: 0.0 for k in pf.PHYSFIT_WEIGHT_KEYS}
    assert zero["w_dynamics"] == 0.0 and len(zero) == len(pl.PHYSICS_TERMS)
    physics = physics_model.PhysfitLoss(loss.kin_loss, zero, FPS)
    with torch.no_grad():
        total, weighted = physics(model)
        kin_total, kin_weighted = loss.kin_loss(model.kin)
    assert set(weighted) == set(kin_weighted)
    assert not set(weighted) & set(pl.PHYSICS_TERMS)
    assert float(total) == pytest.approx(float(kin_total), rel=1e-12, abs=1e-12)
    # The forces do not enter it.
    assert float(kin_total) > 0
    with torch.no_grad():
        st = physics.state(model)
    assert physics.physics_terms(st) == {}


# --- 5. the stage --------------------------------------------------------------------------

PHYSFIT_FAST = {"iterations": 10, "force_warmup_iterations": 5, "progress": False}
KINFIT_FAST = {"iterations": 10, "progress": False}
N_FRAMES = 40


@pytest.fixture(scope="module")
def stage(tmp_path_factory):
    """A synthetic chunk's inputs, its kinfit.h5 and physfit.h5 (few iterations)."""
    tmp = tmp_path_factory.mktemp("stage")
    paths, _ = _write_inputs(tmp, n=N_FRAMES)
    paths["kinfit"] = tmp / "kinfit.h5"
    kf.make_kinfit_artifact(
        paths["smooth"], paths["keypoints"], paths["ss"], paths["prior"], paths["kinfit"],
        KINFIT_FAST,
    )  # fmt: skip
    paths["physfit"] = tmp / "physfit.h5"
    res = pf.make_physfit_artifact(
        paths["kinfit"], paths["keypoints"], paths["ss"], paths["prior"], paths["physfit"],
        PHYSFIT_FAST, KINFIT_FAST,
    )  # fmt: skip
    return paths, res


def _physfit(paths, start, out, physfit_config=None, keypoints=None):
    return pf.make_physfit_artifact(
        start, keypoints or paths["keypoints"], paths["ss"], paths["prior"], out,
        {**PHYSFIT_FAST, **(physfit_config or {})}, KINFIT_FAST,
    )  # fmt: skip


DOCUMENTED = (
    "joints", "root_pos", "root_quat", "local_quat", "global_quat", "bone_lengths",
    "root/yaw_delta", "root/xy_quat", "shape/beta", "scale", "contact/forces",
    "contact/points", "contact/c", "contact/initial_forces", "dynamics/root_residual",
    "spline/knots", "spline/forces/knot_values", "spline/forces/tangents",
    "camera/K", "camera/R", "camera/t", "camera/image_size",
)  # fmt: skip


def _check_physfit_artifact(path, n: int, init: str):
    art = Artifact(path)
    assert art.attrs["stage"] == "physfit" and art.attrs["init"] == init
    for name in DOCUMENTED:
        assert name in art, name
    assert art.read("joints").shape == (n, 24, 3)
    for name in ("contact/forces", "contact/points", "contact/initial_forces"):
        assert art.read(name).shape == (n, 8, 3), name
    assert art.read("contact/c").shape == (n, 8)
    res = art.read("dynamics/root_residual")
    assert res.shape == (n, 6)
    assert np.isnan(res[[0, -1]]).all() and np.isfinite(res[1:-1]).all()
    forces = art.read("contact/forces")
    assert (forces[..., 2] >= 0).all()
    it = int(art.attrs["iterations"])
    assert 0 < it <= PHYSFIT_FAST["iterations"]
    assert int(art.attrs["evaluations"]) >= it
    assert int(art.attrs["warmup_iterations"]) == PHYSFIT_FAST["force_warmup_iterations"]
    mass = float(art.attrs["body_mass_kg"])
    assert 40 < mass < 150
    for term in (*pf.TERMS, "total"):
        assert art.read(f"loss/{term}").shape == (it + 1,), term
    total = art.read("loss/total")
    assert total[-1] < total[0]
    assert np.isclose(total[int(art.attrs["best_iteration"])], total.min())
    # The dynamics and contact terms were on: their histories are not all zero (friction,
    # penetration and cap may be inside their feasible sets).
    for term in ("dynamics", "e", "edot"):
        assert np.abs(art.read(f"loss/{term}")).max() > 0, term
    # The joints are the forward kinematics of the stored motion; points and c follow.
    joints, glob = forward_kinematics_np(
        art.read("root_pos"), art.read("root_quat"), art.read("local_quat"),
        art.read("bone_lengths"),
    )  # fmt: skip
    assert np.abs(joints - art.read("joints")).max() < 1e-5
    pts = contact_points(
        torch.as_tensor(joints), torch.as_tensor(glob), torch.as_tensor(art.read("bone_lengths"))
    ).numpy()
    assert np.abs(pts - art.read("contact/points")).max() < 1e-5
    scaled = torch.as_tensor(forces / (mass * GRAVITY / 8))
    c = pl.contact_variable(scaled).numpy()
    assert np.abs(c - art.read("contact/c")).max() < 1e-5
    return art


def test_stage_writes_forces_contacts_residual_and_loss_history(stage):
    paths, res = stage
    art = _check_physfit_artifact(paths["physfit"], N_FRAMES, "kinfit")
    assert art.attrs["iterations"] == res.optim.iterations
    assert art.attrs["evaluations"] == res.optim.evaluations
    assert art.attrs["stop_reason"] == res.optim.stop_reason
    assert art.attrs["subject"] == "s1"
    n_knots = len(knot_frames(N_FRAMES, pf.DEFAULT_CONFIG["force_knot_every"]))
    assert art.read("spline/forces/knot_values").shape == (n_knots, 8, 3)
    # It started where kinfit stopped: after the force warm-up (motion held) the kinematic
    # terms whose weights this stage keeps are kinfit's at its kept iterate (the shape
    # prior's centre included).
    kin = Artifact(paths["kinfit"])
    kept = int(kin.attrs["best_iteration"])
    for term in ("2d", "3d", "scale", "beta", "gmm"):
        start, end = art.read(f"loss/{term}")[0], kin.read(f"loss/{term}")[kept]
        assert start == pytest.approx(end, rel=1e-5, abs=1e-9), term
    # The motion itself was fitted (not only the forces: the warm-up released it).
    moved = np.linalg.norm(art.read("joints") - kin.read("joints"), axis=-1)
    assert moved.max() > 1e-4 and moved.mean() < 0.05
    # Initial forces: the body weight on the lowest points where a frame has support.
    init = art.read("contact/initial_forces")
    supported = init[..., 2].sum(-1) > 0
    assert np.isfinite(init).all()
    if supported.any():
        total = init[supported, :, 2].sum(-1) / (float(art.attrs["body_mass_kg"]) * GRAVITY)
        assert np.median(total) == pytest.approx(1.0, abs=0.2)


def _beta_term(kinfit_path, ss_path, center, w_beta):
    """The weighted shape prior at physfit's start, in closed form: kinfit's beta against
    ``center`` in units of the shape space's prior standard deviations."""
    beta = Artifact(kinfit_path).read("shape/beta")
    std = Artifact(ss_path).read("shape/prior_std")
    return w_beta * float((((beta - center) / std) ** 2).sum())


def _kinfit_copy(paths, tmp_path, **datasets):
    """A copy of the stage's kinfit.h5 with ``datasets`` replaced (None: deleted)."""
    copy = tmp_path / "kinfit.h5"
    shutil.copy(paths["kinfit"], copy)
    with h5py.File(copy, "r+") as f:
        for name, value in datasets.items():
            if value is None:
                del f[name]
            else:
                f[name][...] = value
    return copy


def test_physfit_takes_the_shape_prior_centre_from_kinfit_h5(stage, tmp_path):
    """The start's beta term is measured from the stored centre, not recomputed: a planted
    centre moves it exactly as the closed form says."""
    paths, _ = stage
    w_beta = kinematic_settings.DEFAULT_CONFIG["weights"]["w_beta"]
    stored = Artifact(paths["kinfit"]).read("shape/beta_prior_center")
    start = Artifact(paths["physfit"]).read("loss/beta")[0]
    assert start == pytest.approx(_beta_term(paths["kinfit"], paths["ss"], stored, w_beta), 1e-9)
    planted = stored + np.array([0.05, -0.1])
    out = tmp_path / "physfit.h5"
    _physfit(paths, _kinfit_copy(paths, tmp_path, **{"shape/beta_prior_center": planted}), out)
    start = Artifact(out).read("loss/beta")[0]
    assert start == pytest.approx(_beta_term(paths["kinfit"], paths["ss"], planted, w_beta), 1e-9)


def test_physfit_uses_kinfit_h5s_settings_and_warns_about_other_ones(stage, tmp_path, caplog):
    paths, _ = stage
    out = tmp_path / "physfit.h5"
    other = {**KINFIT_FAST, "weights": {"w_beta": 7.0}}
    with caplog.at_level(logging.WARNING):
        pf.make_physfit_artifact(
            paths["kinfit"], paths["keypoints"], paths["ss"], paths["prior"], out, PHYSFIT_FAST,
            other, log=logging.getLogger("test_physfit"),
        )  # fmt: skip
    assert "kinfit.weights differ" in caplog.text
    art = Artifact(out)
    assert art.config["kinfit"] == Artifact(paths["kinfit"]).config  # the settings it used
    w_beta = kinematic_settings.DEFAULT_CONFIG["weights"]["w_beta"]
    stored = Artifact(paths["kinfit"]).read("shape/beta_prior_center")
    assert art.read("loss/beta")[0] == pytest.approx(
        _beta_term(paths["kinfit"], paths["ss"], stored, w_beta), rel=1e-9
    )


def test_a_kinfit_h5_without_the_prior_centre_asks_for_a_kinfit_rerun(stage, tmp_path):
    paths, _ = stage
    old = _kinfit_copy(paths, tmp_path, **{"shape/beta_prior_center": None})
    out = tmp_path / "physfit.h5"
    with pytest.raises(InputError, match=r"shape/beta_prior_center.*re-run the kinfit stage"):
        _physfit(paths, old, out)
    assert not out.exists()


# --- 6. the ablation init: smooth and mismatched inputs -------------------------------------


def _leftovers(folder) -> list[str]:
    return [f for f in os.listdir(folder) if "tmp" in f]


def test_init_smooth_starts_from_the_smoothed_motion(stage, tmp_path):
    paths, _ = stage
    out = tmp_path / "physfit.h5"
    _physfit(paths, paths["smooth"], out, {"init": "smooth"})
    _check_physfit_artifact(out, N_FRAMES, "smooth")


@pytest.mark.parametrize(
    "start, init, needs", [("kinfit", "smooth", "smooth"), ("smooth", "kinfit", "kinfit")]
)
def test_a_start_of_the_wrong_stage_is_an_input_error(stage, tmp_path, start, init, needs):
    paths, _ = stage
    out = tmp_path / "physfit.h5"
    with pytest.raises(InputError) as err:
        _physfit(paths, paths[start], out, {"init": init})
    msg = str(err.value)
    assert str(paths[start]) in msg and "physfit.init" in msg and f"{needs}.h5" in msg, msg
    assert not out.exists() and not _leftovers(tmp_path)


# --- 7. configuration ----------------------------------------------------------------------


def test_config_errors_name_the_key():
    bad = [
        ({"iterationz": 3}, r"physfit: unknown config key\(s\) iterationz"),
        ({"weights": {"w_foo": 1.0}}, r"physfit\.weights: unknown config key\(s\) w_foo"),
        ({"weights": {"w_2d": 1.0}}, r"physfit\.weights: unknown .* w_2d"),
        (
            {"kinematic_weights": {"w_dynamics": 1.0}},
            r"physfit\.kinematic_weights: unknown .* w_dynamics",
        ),
        ({"weights": {"w_e": -1.0}}, r"physfit\.weights\.w_e must be >= 0"),
        ({"weights": {"w_mu": float("nan")}}, r"physfit\.weights\.w_mu must be >= 0"),
        ({"kinematic_weights": {"w_pacc": -0.1}}, r"physfit\.kinematic_weights\.w_pacc"),
        ({"init": "smoothed"}, r"physfit\.init: invalid value 'smoothed'"),
        ({"fd_scheme": "forward"}, r"physfit\.fd_scheme: invalid value"),
        ({"iterations": -1}, r"physfit\.iterations: invalid value"),
        ({"force_param_scale": 0.0}, r"physfit\.force_param_scale: invalid value"),
    ]
    for config, pattern in bad:
        with pytest.raises(InputError, match=pattern):
            pf.resolve_config(config)
    before = {k: dict(v) if isinstance(v, dict) else v for k, v in pf.DEFAULT_CONFIG.items()}
    cfg = pf.resolve_config({"weights": {"w_e": 3.0}, "kinematic_weights": {"w_2d": 0.5}})
    assert cfg["weights"] == {**pf.DEFAULT_PHYSICS_WEIGHTS, "w_e": 3.0}
    assert cfg["kinematic_weights"] == {**pf.DEFAULT_KINEMATIC_WEIGHTS, "w_2d": 0.5}
    assert pf.DEFAULT_CONFIG == before  # merging does not write into the defaults


@pytest.mark.parametrize("config", [{"iterations": "ten"}, {"lr": None}])
def test_a_value_of_the_wrong_type_is_an_input_error_naming_the_key(config):
    (key,) = config
    with pytest.raises(InputError, match=rf"physfit\.{key}"):
        pf.resolve_config(config)


def test_config_yaml_schema_and_defaults_have_the_same_physfit_keys():
    config = yaml.safe_load((REPO / "config.yaml").read_text())["physfit"]
    schema = yaml.safe_load((REPO / "workflow/schemas/config.schema.yaml").read_text())
    props = schema["properties"]["physfit"]["properties"]
    assert set(config) == set(pf.DEFAULT_CONFIG) == set(props)
    assert (
        set(config["weights"])
        == set(pf.DEFAULT_CONFIG["weights"])
        == set(props["weights"]["properties"])
        == set(pf.PHYSFIT_WEIGHT_KEYS)
    )
    assert set(config["kinematic_weights"]) == set(pf.DEFAULT_CONFIG["kinematic_weights"])
    # The schema allows overriding any kinfit weight.
    assert set(props["kinematic_weights"]["properties"]) == set(
        kinematic_settings.KINFIT_WEIGHT_KEYS
    )
    assert set(props["init"]["enum"]) == {"kinfit", "smooth"}
    assert set(props["fd_scheme"]["enum"]) == {"paper", "central"}
    assert pf.resolve_config(config) == pf.resolve_config({})


# --- 8. bad detections ---------------------------------------------------------------------


def test_partly_nan_detections_give_a_finite_physfit(tmp_path):
    def holes(kp2d, kp3d, conf):
        kp2d, kp3d, conf = kp2d.copy(), kp3d.copy(), conf.copy()
        kp2d[::3, :10] = np.nan
        kp3d[5:20, 4:] = np.nan
        conf[30:] = np.nan
        conf[:, 23] = 0.0
        return kp2d, kp3d, conf

    paths, _ = _write_inputs(tmp_path, n=N_FRAMES, kp_mutate=holes)
    kinfit = tmp_path / "kinfit.h5"
    kf.make_kinfit_artifact(
        paths["smooth"], paths["keypoints"], paths["ss"], paths["prior"], kinfit, KINFIT_FAST
    )
    out = tmp_path / "physfit.h5"
    _physfit(paths, kinfit, out)
    with h5py.File(out) as f:
        names = []
        f.visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        for name in names:
            values = f[name][()]
            if values.dtype.kind != "f":
                continue
            if name == "dynamics/root_residual":
                values = values[1:-1]
            assert np.isfinite(values).all(), name
    assert (h5py.File(out)["contact/forces"][..., 2] >= 0).all()


@pytest.mark.parametrize("init", ["kinfit", "smooth"])
def test_all_low_confidence_detections_are_a_clear_error_and_write_nothing(stage, tmp_path, init):
    def low(kp2d, kp3d, conf):
        return kp2d, kp3d, np.full_like(conf, 0.1)

    paths, _ = stage
    low_paths, _ = _write_inputs(tmp_path, n=N_FRAMES, kp_mutate=low)
    out = tmp_path / "physfit.h5"
    start = paths["kinfit"] if init == "kinfit" else low_paths["smooth"]
    with pytest.raises(InputError, match=r"no keypoint has confidence >= 0\.3"):
        _physfit(paths, start, out, {"init": init}, keypoints=low_paths["keypoints"])
    assert not out.exists() and not _leftovers(tmp_path)


def test_too_few_or_mismatched_frames_are_input_errors(stage, tmp_path):
    paths, _ = stage
    short, _ = _write_inputs(tmp_path / "short", n=2)
    other, _ = _write_inputs(tmp_path / "other", n=N_FRAMES - 1)
    out = tmp_path / "physfit.h5"
    with pytest.raises(InputError, match="at least 3 frames, got 2"):
        _physfit(short, short["smooth"], out, {"init": "smooth"})
    with pytest.raises(InputError, match=f"{N_FRAMES - 1} detection frames for a {N_FRAMES}-frame"):
        _physfit(paths, paths["kinfit"], out, keypoints=other["keypoints"])
    assert not out.exists() and not _leftovers(tmp_path)
