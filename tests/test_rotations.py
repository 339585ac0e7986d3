"""Quaternion utilities and forward kinematics against scipy and hand-made cases."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from physmotion.body import kinematics, skeleton
from physmotion.body.rotations import (
    heading_yaw,
    kabsch,
    matrix_to_quat,
    quat_between,
    quat_exp,
    quat_from_yaw,
    quat_log,
    quat_make_continuous,
    quat_mul,
    quat_normalize,
    quat_rotate,
    quat_to_matrix,
    split_yaw,
)


@pytest.fixture
def quats():
    g = torch.Generator().manual_seed(0)
    return quat_normalize(torch.randn(200, 4, dtype=torch.float64, generator=g))


def _scipy(q):
    return Rotation.from_quat(q[..., [1, 2, 3, 0]].numpy())


def _same(a, b):
    return torch.minimum((a - b).abs().amax(-1), (a + b).abs().amax(-1)).max().item()


def test_matrix_rotate_and_product_match_scipy(quats):
    v = torch.randn(200, 3, dtype=torch.float64)
    np.testing.assert_allclose(quat_to_matrix(quats).numpy(), _scipy(quats).as_matrix(), atol=1e-9)
    np.testing.assert_allclose(
        quat_rotate(quats, v).numpy(), _scipy(quats).apply(v.numpy()), atol=1e-9
    )
    prod = quat_mul(quats, quats.flip(0))
    ref = (_scipy(quats) * _scipy(quats.flip(0))).as_matrix()
    np.testing.assert_allclose(quat_to_matrix(prod).numpy(), ref, atol=1e-9)
    assert _same(matrix_to_quat(quat_to_matrix(quats)), quats) < 1e-9


def test_exp_log_match_scipy_and_are_safe_at_zero(quats):
    np.testing.assert_allclose(quat_log(quats).numpy(), _scipy(quats).as_rotvec(), atol=1e-9)
    assert _same(quat_exp(quat_log(quats)), quats) < 1e-9
    tiny = torch.tensor(
        [[1e-9, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64, requires_grad=True
    )
    q = quat_exp(tiny)
    q.sum().backward()
    assert torch.isfinite(tiny.grad).all()
    np.testing.assert_allclose(quat_log(q).detach().numpy(), tiny.detach().numpy(), atol=1e-15)


def test_between_and_yaw():
    a = torch.randn(50, 3, dtype=torch.float64)
    b = torch.randn(50, 3, dtype=torch.float64)
    rot = quat_rotate(quat_between(a, b), a / a.norm(dim=-1, keepdim=True))
    np.testing.assert_allclose(rot.numpy(), (b / b.norm(dim=-1, keepdim=True)).numpy(), atol=1e-9)
    anti = quat_between(torch.tensor([0.0, 0, 1]), torch.tensor([0.0, 0, -1]))
    np.testing.assert_allclose(
        quat_rotate(anti, torch.tensor([0.0, 0, 1])).numpy(), [0, 0, -1], atol=1e-12
    )
    yaw = torch.linspace(-3.0, 3.0, 13, dtype=torch.float64)
    np.testing.assert_allclose(heading_yaw(quat_from_yaw(yaw)).numpy(), yaw.numpy(), atol=1e-12)
    tilt = quat_exp(torch.tensor([0.3, -0.2, 0.0], dtype=torch.float64)).expand(13, 4)
    psi, q_xy = split_yaw(quat_mul(quat_from_yaw(yaw), tilt))
    assert np.abs(heading_yaw(q_xy).numpy()).max() < 1e-12
    assert _same(quat_mul(quat_from_yaw(psi), q_xy), quat_mul(quat_from_yaw(yaw), tilt)) < 1e-12


def test_continuity_and_kabsch(quats):
    signs = torch.where(torch.rand(200, 1) < 0.5, -1.0, 1.0).double()
    smooth = quat_normalize(torch.cumsum(0.01 * torch.randn(200, 4, dtype=torch.float64), 0) + 1.0)
    flipped = quat_make_continuous(smooth * signs)
    assert ((flipped[1:] * flipped[:-1]).sum(-1) > 0).all()
    pts = torch.randn(10, 3, dtype=torch.float64)
    r = quat_to_matrix(quats[0])
    np.testing.assert_allclose(kabsch(pts, pts @ r.T).numpy(), r.numpy(), atol=1e-9)


def test_forward_kinematics_against_a_chain_by_hand():
    bl = torch.as_tensor(skeleton.TEMPLATE_BONE_LENGTHS)
    t = 3
    local = quat_exp(torch.zeros(t, 23, 3, dtype=torch.float64))
    # Bend the left knee (joint 4) by 90 degrees about x: only the shin and below turn.
    local[:, 3] = quat_exp(torch.tensor([np.pi / 2, 0.0, 0.0], dtype=torch.float64))
    root = torch.tensor([[0.0, 0.0, 1.0]] * t, dtype=torch.float64)
    joints, _ = kinematics.forward_kinematics(root, local[:, 0], local, kinematics.rest_offsets(bl))
    d = skeleton.REST_DIRECTIONS
    knee = root[0].numpy() + bl[0].item() * d[0] + bl[3].item() * d[3]
    shin_dir = Rotation.from_rotvec([np.pi / 2, 0, 0]).apply(d[6])
    np.testing.assert_allclose(joints[0, 4].numpy(), knee, atol=1e-12)
    np.testing.assert_allclose(joints[0, 7].numpy(), knee + bl[6].item() * shin_dir, atol=1e-12)
