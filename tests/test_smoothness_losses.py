"""The smoothness losses of eq. 7 (physmotion.fitting.losses): finite-difference accelerations
against closed forms (constant velocity, parabolas, fixed-axis rotations), frame invariance,
weights, gradients, and the log increments the physics fit shares with them."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_losses import FPS, _motion

from physmotion.body.rotations import quat_exp, quat_mul
from physmotion.fitting import losses
from physmotion.fitting.losses import (
    DEFAULT_WEIGHTS,
    angle_acceleration_loss,
    angular_acceleration,
    position_acceleration_loss,
    smoothness_loss,
    smoothness_terms,
)


def _times(frames: int) -> torch.Tensor:
    return torch.arange(frames, dtype=torch.float64) / FPS


def test_linear_acceleration_constant_velocity_and_parabola():
    t = _times(20)[:, None, None]
    rng = np.random.default_rng(0)
    p0 = torch.as_tensor(rng.normal(size=(1, 5, 3)))
    v = torch.as_tensor(rng.normal(size=(1, 5, 3)))
    a = torch.as_tensor(rng.normal(scale=5.0, size=(1, 5, 3)))
    assert position_acceleration_loss(p0 + v * t, FPS).item() < 1e-18
    parabola = p0 + v * t + 0.5 * a * t**2
    acc = losses.linear_acceleration(parabola, FPS)
    assert acc.shape == (18, 5, 3)
    torch.testing.assert_close(acc, a.expand(18, 5, 3), rtol=1e-8, atol=1e-8)
    expected = (a**2).sum(-1).mean().item()  # mean over joints of ||a||^2, every frame alike
    assert position_acceleration_loss(parabola, FPS).item() == pytest.approx(expected, rel=1e-8)


def test_angular_acceleration_fixed_axis_rotations():
    frames = 15
    t = _times(frames)
    axes = torch.nn.functional.normalize(
        torch.as_tensor(np.random.default_rng(1).normal(size=(4, 3))), dim=-1
    )
    # constant angular velocity: zero acceleration, also through the identity and past pi
    w = torch.tensor([0.0, 3.0, 12.0, -20.0], dtype=torch.float64)
    const = quat_exp((w[None, :] * t[:, None])[..., None] * axes)
    assert angle_acceleration_loss(const, FPS).item() < 1e-16
    # angle = alpha t^2 / 2 (plus a constant offset): acceleration alpha about the axis
    alpha = torch.tensor([2.0, -7.0, 15.0, 100.0], dtype=torch.float64)
    angle = 0.3 + 0.5 * alpha[None, :] * t[:, None] ** 2
    quats = quat_exp(angle[..., None] * axes)
    acc = angular_acceleration(quats, FPS)
    torch.testing.assert_close(acc, (alpha[:, None] * axes).expand(frames - 2, 4, 3), rtol=1e-7,
                               atol=1e-7)  # fmt: skip
    assert angle_acceleration_loss(quats, FPS).item() == pytest.approx(
        (alpha**2).mean().item(), rel=1e-7
    )
    # quaternion sign flips change nothing
    flips = torch.where(torch.rand(frames, 4, 1, generator=torch.Generator().manual_seed(0)) < 0.5,
                        -1.0, 1.0).to(torch.float64)  # fmt: skip
    torch.testing.assert_close(angular_acceleration(quats * flips, FPS), acc)


def test_angular_acceleration_is_body_frame_and_reference_invariant():
    # Left-multiplying every rotation by a fixed rotation (a different parent frame) leaves the
    # body-frame increments unchanged; right-multiplying by a fixed rotation conjugates them
    # (same norms).
    g = torch.Generator().manual_seed(3)
    q = quat_exp(torch.cumsum(0.05 * torch.randn(10, 3, 3, generator=g, dtype=torch.float64), 0))
    fixed = quat_exp(torch.tensor([[1.0, -0.5, 2.0]], dtype=torch.float64))
    acc = angular_acceleration(q, FPS)
    torch.testing.assert_close(angular_acceleration(quat_mul(fixed, q), FPS), acc)
    right = angular_acceleration(quat_mul(q, fixed), FPS)
    torch.testing.assert_close(right.norm(dim=-1), acc.norm(dim=-1))


def test_smoothness_loss_weights_and_terms():
    m = _motion(frames=8, seed=5)
    terms = smoothness_terms(m["local_quat"], m["joints"], FPS)
    total = smoothness_loss(m["local_quat"], m["joints"], FPS)
    expected = (
        DEFAULT_WEIGHTS["w_thetaacc"] * terms["thetaacc"]
        + DEFAULT_WEIGHTS["w_pacc"] * terms["pacc"]
    )
    assert total.item() == pytest.approx(expected.item(), rel=1e-14)
    custom = smoothness_loss(m["local_quat"], m["joints"], FPS, {"w_thetaacc": 2.0, "w_pacc": 0})
    assert custom.item() == pytest.approx(2.0 * terms["thetaacc"].item(), rel=1e-14)
    assert terms["pacc"].item() > 0 and terms["thetaacc"].item() > 0


def test_smoothness_gradcheck_and_finite_gradient_at_rest():
    g = torch.Generator().manual_seed(7)
    q = quat_exp(0.3 * torch.randn(5, 3, 3, generator=g, dtype=torch.float64)).requires_grad_(True)
    p = torch.randn(5, 4, 3, generator=g, dtype=torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda qq, pp: smoothness_loss(qq, pp, 10.0), (q, p))
    # identity rotations (zero increments: the log map at 0) give a finite, zero gradient
    ident = torch.zeros(6, 3, 4, dtype=torch.float64)
    ident[..., 0] = 1.0
    ident.requires_grad_(True)
    angle_acceleration_loss(ident, FPS).backward()
    assert torch.isfinite(ident.grad).all() and ident.grad.abs().max().item() < 1e-12


def test_smoothness_needs_three_frames_and_positive_fps():
    with pytest.raises(ValueError, match="3 frames"):
        position_acceleration_loss(torch.zeros(2, 24, 3), FPS)
    with pytest.raises(ValueError, match="fps"):
        angle_acceleration_loss(torch.zeros(5, 2, 4), 0.0)


def test_smoothness_with_shared_log_increments_equals_the_plain_call():
    """``increments=log_increments(q)`` (what the physics fit shares with its finite
    differences) gives exactly the plain values and gradients; a wrong shape is an error."""
    from physmotion.dynamics.finite_differences import finite_differences, log_increments

    m = _motion(frames=9, seed=4)
    q = m["local_quat"].clone().requires_grad_(True)
    p = m["joints"].clone().requires_grad_(True)

    def plain():
        return smoothness_terms(q, p, FPS)["thetaacc"]

    def shared():
        inc = log_increments(q)
        fd = finite_differences(m["root_pos"], m["root_quat"], q, FPS, local_increments=inc)
        return smoothness_terms(q, p, FPS, increments=inc)["thetaacc"], fd

    v_plain = plain()
    (g_plain,) = torch.autograd.grad(v_plain, q)
    v_shared, fd = shared()
    (g_shared,) = torch.autograd.grad(v_shared, q)
    assert torch.equal(v_plain, v_shared) and torch.equal(g_plain, g_shared)
    ref = finite_differences(m["root_pos"], m["root_quat"], q, FPS)
    assert torch.equal(fd.v, ref.v) and torch.equal(fd.a, ref.a)
    inc = log_increments(m["local_quat"])
    torch.testing.assert_close(
        angular_acceleration(m["local_quat"], FPS, increments=inc),
        angular_acceleration(m["local_quat"], FPS),
        rtol=0,
        atol=0,
    )
    with pytest.raises(ValueError, match="increments"):
        angular_acceleration(m["local_quat"], FPS, increments=inc[1:])
    with pytest.raises(ValueError, match="local_increments"):
        finite_differences(
            m["root_pos"], m["root_quat"], m["local_quat"], FPS, local_increments=inc[:, :5]
        )
