"""Physics losses (physmotion/fitting/physics_losses.py): each term zero inside its feasible set and
positive outside, the contact variable's limits, finite gradients on the boundary (feet exactly
on the ground, zero forces), and gradients against finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from physmotion.fitting import physics_losses as pl

F64 = torch.float64


def _rand(*shape: int, seed: int = 0) -> torch.Tensor:
    return torch.as_tensor(np.random.default_rng(seed).normal(size=shape), dtype=F64)


def test_contact_variable_limits_and_monotonicity():
    zero = torch.zeros(1, 3, dtype=F64)
    c0 = float(pl.contact_variable(zero))
    # c(0) = (tanh(-3) + 1) / 2 = 0.00247 (SPEC); eps moves it by ~1e-5.
    assert c0 == pytest.approx((math.tanh(-3.0) + 1) / 2, abs=1e-4)
    standing = torch.tensor([[0.0, 0.0, 1.0]], dtype=F64)  # f~ = 1: an eighth of body weight
    assert float(pl.contact_variable(standing)) > 0.9999
    half = torch.tensor([[0.0, 0.0, 0.3]], dtype=F64)  # k1 |f~| = k2
    assert float(pl.contact_variable(half)) == pytest.approx(0.5, abs=1e-3)
    mags = torch.linspace(0, 3, 50, dtype=F64)
    c = pl.contact_variable(torch.stack([mags * 0.6, mags * 0.0, mags * 0.8], -1))
    assert (c[1:] >= c[:-1]).all() and (c >= 0).all() and (c <= 1).all()
    # the direction does not matter, only the magnitude
    tangential = torch.tensor([[0.3, 0.0, 0.0]], dtype=F64)
    assert float(pl.contact_variable(tangential)) == pytest.approx(float(pl.contact_variable(half)))


def test_unilateral_forces_are_non_negative_and_invertible():
    raw = _rand(50, 8, 3) * 2  # normal parameters down to about -7: forces above the floor
    f = pl.unilateral_forces(raw)
    assert (f[..., 2] > 0).all()
    assert torch.equal(f[..., :2], raw[..., :2])
    back = pl.raw_from_scaled(f)
    assert torch.allclose(back, raw, atol=1e-8)
    # a zero normal force maps to the floor's parameter (finite)
    tiny = pl.raw_from_scaled(torch.zeros(3, dtype=F64))
    assert torch.isfinite(tiny).all()
    assert float(pl.unilateral_forces(tiny)[2]) == pytest.approx(1e-4, rel=1e-6)


def test_penetration_is_zero_above_the_ground_and_quadratic_below():
    pts = torch.zeros(4, 8, 3, dtype=F64)
    pts[..., 2] = 0.01
    assert float(pl.penetration_loss(pts)) == 0.0
    pts[..., 2] = 0.0  # exactly on the ground: feasible
    assert float(pl.penetration_loss(pts)) == 0.0
    pts[1, 3, 2] = -0.02  # one point 2 cm below ground in one of 4 frames
    assert float(pl.penetration_loss(pts)) == pytest.approx(0.02**2 / 4)
    # a margin of 1 cm tolerates 1 cm
    assert float(pl.penetration_loss(pts, margin_m=0.01)) == pytest.approx(0.01**2 / 4)
    assert float(pl.penetration_loss(pts, margin_m=0.03)) == 0.0


def test_friction_is_zero_inside_the_cone_and_positive_outside():
    inside = torch.tensor([[[0.3, 0.4, 1.0]]], dtype=F64)  # |f_t| = 0.5 < mu f_n = 1
    on_edge = torch.tensor([[[0.6, 0.8, 1.0]]], dtype=F64)  # |f_t| = 1 = mu f_n
    outside = torch.tensor([[[1.2, 1.6, 1.0]]], dtype=F64)  # |f_t| = 2
    assert float(pl.friction_loss(inside)) == 0.0
    assert float(pl.friction_loss(on_edge)) == pytest.approx(0.0, abs=1e-5)
    assert float(pl.friction_loss(outside)) == pytest.approx(1.0, abs=1e-5)  # (2 - 1)^2
    assert float(pl.friction_loss(outside, mu=2.0)) == pytest.approx(0.0, abs=1e-5)


def test_force_cap_is_zero_below_body_weight_per_point():
    ok = torch.tensor([[[0.0, 0.0, 7.9]]], dtype=F64)
    over = torch.tensor([[[0.0, 6.0, 8.0]]], dtype=F64)  # |f~| = 10 > 8
    assert float(pl.force_cap_loss(ok)) == 0.0
    assert float(pl.force_cap_loss(over)) == pytest.approx(4.0, abs=1e-5)


def test_contact_terms_weight_height_and_velocity_by_the_contact_variable():
    fps = 50.0
    t = 6
    pts = torch.zeros(t, 8, 3, dtype=F64)
    pts[..., 2] = 0.02  # every point 2 cm up
    pts[:, 0, 0] = torch.arange(t, dtype=F64) * 0.01  # point 0 slides 1 cm per frame
    c = torch.zeros(t, 8, dtype=F64)
    c[:, 0] = 1.0  # only the sliding point is in contact
    terms = pl.contact_terms(pts, c, fps)
    assert float(terms["e"]) == pytest.approx(0.02**2)
    assert float(terms["edot"]) == pytest.approx((0.01 * fps) ** 2)
    # a point without force costs nothing, wherever it is
    terms = pl.contact_terms(pts, torch.zeros(t, 8, dtype=F64), fps)
    assert float(terms["e"]) == 0.0 and float(terms["edot"]) == 0.0


def test_dynamics_loss_is_the_mean_squared_residual():
    r = torch.zeros(5, 6, dtype=F64)
    assert float(pl.dynamics_loss(r)) == 0.0
    r[2] = torch.tensor([3.0, 4.0, 0.0, 0.0, 0.0, 0.0])
    assert float(pl.dynamics_loss(r)) == pytest.approx(25.0 / 5)


def test_gradients_are_finite_on_the_boundary():
    """Feet exactly on the ground, zero forces, forces exactly on the cone: finite gradients."""
    pts = torch.zeros(5, 8, 3, dtype=F64, requires_grad=True)
    raw = torch.zeros(5, 8, 3, dtype=F64)
    raw[..., 2] = -40.0  # softplus(-40) ~ 4e-18: zero normal force
    raw.requires_grad_(True)
    f = pl.unilateral_forces(raw)
    c = pl.contact_variable(f)
    total = (
        sum(pl.contact_terms(pts, c, 50.0).values())
        + pl.penetration_loss(pts)
        + pl.friction_loss(f)
        + pl.force_cap_loss(f)
    )
    total.backward()
    assert torch.isfinite(pts.grad).all() and torch.isfinite(raw.grad).all()
    exact_zero = torch.zeros(2, 8, 3, dtype=F64, requires_grad=True)
    (pl.contact_variable(exact_zero).sum() + pl.friction_loss(exact_zero)).backward()
    assert torch.isfinite(exact_zero.grad).all()


def test_gradients_match_finite_differences():
    """gradcheck away from the hinge points of the max(., 0) terms."""
    rng = np.random.default_rng(4)
    pts = torch.tensor(rng.normal(0, 0.05, (6, 8, 3)), dtype=F64, requires_grad=True)
    raw = torch.tensor(rng.normal(0, 1.5, (6, 8, 3)), dtype=F64, requires_grad=True)

    def contact(p, r):
        f = pl.unilateral_forces(r)
        terms = pl.contact_terms(p, pl.contact_variable(f), 50.0)
        return terms["e"] + terms["edot"]

    assert torch.autograd.gradcheck(contact, (pts, raw))
    assert torch.autograd.gradcheck(lambda p: pl.penetration_loss(p, 0.01), (pts,))
    assert torch.autograd.gradcheck(lambda r: pl.friction_loss(pl.unilateral_forces(r)), (raw,))
    big = (raw * 4).detach().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda r: pl.force_cap_loss(pl.unilateral_forces(r)), (big,))
