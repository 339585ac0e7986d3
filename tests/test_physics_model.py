"""The physics fit's model (physmotion/fitting/physics_model.py; paper 3.3.1-3.3.3, eq. 1-6):
dynamic consistency at a dynamically consistent truth (a ballistic phase, standing still)
against an independent centre of mass, the initial and unilateral contact forces, the physics
terms' constants. The loss's gradients are tested in test_physfit_loss.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_kinfit import (
    FPS,
    _detections,
    _one_thread,  # noqa: F401 (the autouse fixture: imported, it applies here too)
    _shape_space,
)

from physmotion.body.contacts import contact_points
from physmotion.body.rotations import quat_conj, quat_exp, quat_rotate
from physmotion.dynamics.rnea import GRAVITY
from physmotion.fitting import inputs, kinematic_loss, motion_model, physics_model
from physmotion.fitting import kinfit as kf
from physmotion.fitting import physfit as pf
from physmotion.fitting.pose_prior import PRIOR_JOINTS, PosePrior
from physmotion.fitting.splines import evaluate, fit_knots, hermite_basis, knot_frames

F64 = torch.float64
E_Z = torch.tensor([0.0, 0.0, 1.0], dtype=F64)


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
        # the corners are on the ground to round-off (above), so is the penalty (1.5e-33 seen)
        assert float(terms["pen"]) < 1e-24 and float(terms["mu"]) < 1e-9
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
