"""Pose and smoothness losses (physmotion.fitting.losses): zero at the truth, growing away from it,
gradients against finite differences, NaN/zero-confidence masking, analytic references.

Ground truth: forward kinematics of random rotations on the template body, filmed by a
look-at camera; 2D keypoints are the exact projections (checked against OpenCV), 3D keypoints
the exact camera-frame pelvis-relative joints (``R (p - p_pelvis)``, written out here).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from physmotion.body import skeleton
from physmotion.body.kinematics import forward_kinematics, rest_offsets
from physmotion.body.rotations import quat_exp, quat_mul
from physmotion.body.shape import ShapeSpace
from physmotion.cameras.camera import look_at_camera, project
from physmotion.fitting import losses
from physmotion.fitting.losses import (
    DEFAULT_WEIGHTS,
    beta_prior,
    geman_mcclure,
    init_scale,
    project_points,
    reprojection_loss,
    root_relative_3d_loss,
    scale_prior,
    weighted_sum,
)

FPS = 50.0
J = skeleton.NUM_JOINTS


def _motion(frames: int = 6, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random rotations (up to ~0.6 rad per joint) on the template body, standing near (0, 0)."""
    g = torch.Generator().manual_seed(seed)
    root_pos = torch.tensor([0.1, -0.2, 0.95], dtype=torch.float64) + 0.05 * torch.randn(
        frames, 3, generator=g, dtype=torch.float64
    )
    root_quat = quat_exp(0.4 * torch.randn(frames, 3, generator=g, dtype=torch.float64))
    local_quat = quat_exp(0.35 * torch.randn(frames, J - 1, 3, generator=g, dtype=torch.float64))
    off = rest_offsets(torch.as_tensor(skeleton.TEMPLATE_BONE_LENGTHS))
    joints, _ = forward_kinematics(root_pos, root_quat, local_quat, off)
    return {"root_pos": root_pos, "root_quat": root_quat, "local_quat": local_quat,
            "offsets": off, "joints": joints}  # fmt: skip


@pytest.fixture(scope="module")
def scene():
    m = _motion()
    cam = look_at_camera(np.array([0.1, -0.2, 0.95]), heading_yaw=0.3, azimuth_deg=20.0)
    joints = m["joints"].numpy()
    kp2d = project(joints, cam)  # exact projection (numpy, physmotion.cameras.camera)
    kp3d = (joints - joints[:, :1]) @ cam.R.T  # exact camera-frame pelvis-relative 3D
    rng = np.random.default_rng(3)
    conf = rng.uniform(0.5, 1.0, size=joints.shape[:2])
    return {**m, "cam": cam, "kp2d": kp2d, "kp3d": kp3d, "conf": conf}


def _cam_args(cam):
    return cam.K, cam.R, cam.t


# ---------------------------------------------------------------------------------------------
# projection
# ---------------------------------------------------------------------------------------------


def test_project_points_matches_opencv_and_camera_module(scene):
    cam = scene["cam"]
    pts = scene["joints"]  # (T, 24, 3) float64
    uv = project_points(pts, *_cam_args(cam))
    rvec, _ = cv2.Rodrigues(cam.R)
    flat = pts.reshape(-1, 3).numpy()
    ref, _ = cv2.projectPoints(flat, rvec, cam.t, cam.K, np.zeros(5))
    np.testing.assert_allclose(uv.reshape(-1, 2).numpy(), ref[:, 0], atol=1e-6)
    np.testing.assert_allclose(uv.numpy(), project(pts.numpy(), cam), rtol=0, atol=1e-9)
    # float32 in, float32 out, same pixels to float32 precision
    uv32 = project_points(pts.float(), *_cam_args(cam))
    assert uv32.dtype == torch.float32
    np.testing.assert_allclose(uv32.numpy(), uv.numpy(), atol=2e-3)


def test_project_points_general_intrinsics_and_tensor_camera():
    rng = np.random.default_rng(0)
    K = np.array([[900.0, 0.0, 310.0], [0.0, 950.0, 250.0], [0.0, 0.0, 1.0]])
    rvec = rng.normal(size=3) * 0.5
    R = cv2.Rodrigues(rvec)[0]
    t = np.array([0.2, -0.1, 4.0])
    pts = rng.normal(size=(50, 3))
    ref, _ = cv2.projectPoints(pts, rvec, t, K, None)
    uv = project_points(torch.as_tensor(pts), torch.as_tensor(K), torch.as_tensor(R), t)
    np.testing.assert_allclose(uv.numpy(), ref[:, 0], atol=1e-6)
    # a skewed K (which cv2.projectPoints ignores): u = (fx x + s y) / z + cx, by hand
    K[0, 1] = 3.0
    cam = (R @ pts.T).T + t
    u = (900.0 * cam[:, 0] + 3.0 * cam[:, 1]) / cam[:, 2] + 310.0
    uv = project_points(torch.as_tensor(pts), K, R, t)
    np.testing.assert_allclose(uv[:, 0].numpy(), u, rtol=1e-12)


def test_project_points_min_depth_keeps_points_behind_camera_finite():
    K, R, t = np.eye(3), np.eye(3), np.zeros(3)
    pts = torch.tensor([[0.5, 0.2, -1.0], [0.5, 0.2, 0.0], [0.5, 0.2, 2.0]], requires_grad=True)
    uv = project_points(pts, K, R, t, min_depth=0.1)
    assert torch.isfinite(uv).all()
    np.testing.assert_allclose(uv[2].detach().numpy(), [0.25, 0.1])
    uv.sum().backward()
    assert torch.isfinite(pts.grad).all()
    assert not torch.isfinite(project_points(pts.detach(), K, R, t)[1]).all()


# ---------------------------------------------------------------------------------------------
# Geman-McClure
# ---------------------------------------------------------------------------------------------


def test_geman_mcclure_quadratic_near_zero_and_saturating():
    sigma = 100.0
    r = torch.tensor([0.0, 0.1, 1.0, 10.0, 100.0, 1e3, 1e5, 1e8], dtype=torch.float64)
    rho = geman_mcclure(r**2, sigma)
    assert rho[0] == 0.0
    # ~ r^2 for r << sigma (relative error r^2 / sigma^2)
    np.testing.assert_allclose(rho[1:4].numpy(), (r[1:4] ** 2).numpy(), rtol=0.011)
    # half of sigma^2 at r = sigma, bounded by sigma^2 and approaching it
    assert rho[4].item() == pytest.approx(0.5 * sigma**2)
    assert (rho <= sigma**2).all()
    assert rho[-1].item() == pytest.approx(sigma**2, rel=1e-10)
    assert (rho[1:] > rho[:-1]).all()  # monotone
    # the default scale is SMPLify's 100 px
    assert geman_mcclure(torch.tensor(1e12)).item() == pytest.approx(losses.GM_SIGMA_PX**2)


def test_geman_mcclure_gradcheck():
    r2 = torch.tensor([0.0, 3.0, 50.0, 2e4, 1e6], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: geman_mcclure(x, 30.0), (r2,))


# ---------------------------------------------------------------------------------------------
# reprojection loss (L_pose2d)
# ---------------------------------------------------------------------------------------------


def test_reprojection_loss_zero_at_truth_and_grows(scene):
    cam = scene["cam"]
    j = scene["joints"].clone()
    assert reprojection_loss(j, scene["kp2d"], scene["conf"], *_cam_args(cam)).item() < 1e-18
    prev = 0.0
    direction = torch.randn(j.shape, generator=torch.Generator().manual_seed(1), dtype=j.dtype)
    for eps in (0.002, 0.01, 0.05):
        val = reprojection_loss(j + eps * direction, scene["kp2d"], scene["conf"], *_cam_args(cam))
        assert val.item() > prev
        prev = val.item()


def test_reprojection_loss_equals_hand_computed_value(scene):
    cam = scene["cam"]
    rng = np.random.default_rng(5)
    noisy = scene["kp2d"] + rng.normal(scale=40.0, size=scene["kp2d"].shape)
    val = reprojection_loss(scene["joints"], noisy, scene["conf"], *_cam_args(cam), sigma_px=50.0)
    r2 = ((project(scene["joints"].numpy(), cam) - noisy) ** 2).sum(-1)
    expected = (scene["conf"] * 2500.0 * r2 / (2500.0 + r2)).sum() / r2.shape[0]
    assert val.item() == pytest.approx(expected, rel=1e-12)


def test_reprojection_loss_gradcheck():
    m = _motion(frames=2, seed=4)
    cam = look_at_camera(np.array([0.1, -0.2, 0.95]))
    kp = project(m["joints"].numpy(), cam) + np.random.default_rng(0).normal(
        scale=30.0, size=(2, J, 2)
    )
    conf = np.random.default_rng(1).uniform(0.2, 1.0, size=(2, J))
    joints = m["joints"].clone().requires_grad_(True)
    t = torch.as_tensor(cam.t).clone().requires_grad_(True)

    def f(jw, tt):
        return reprojection_loss(jw, kp, conf, cam.K, cam.R, tt, sigma_px=40.0)

    assert torch.autograd.gradcheck(f, (joints, t))


def _with_bad_keypoints(kp: np.ndarray, conf: np.ndarray, seed: int = 0):
    """Copies with scattered NaN keypoints (any confidence) and zero-confidence keypoints, and
    the same with those keypoints replaced by finite junk at zero confidence ("absent")."""
    rng = np.random.default_rng(seed)
    n, k = conf.shape
    nan_mask = rng.random((n, k)) < 0.15
    zero_mask = (rng.random((n, k)) < 0.15) & ~nan_mask
    kp_bad = kp.copy()
    conf_bad = conf.copy()
    kp_bad[nan_mask, rng.integers(0, kp.shape[-1])] = np.nan
    conf_bad[zero_mask] = 0.0
    conf_bad[nan_mask & (rng.random((n, k)) < 0.5)] = np.nan  # NaN confidence too
    kp_junk = kp.copy()
    kp_junk[nan_mask | zero_mask] = 1e3 * rng.normal(
        size=((nan_mask | zero_mask).sum(), kp.shape[-1])
    )
    conf_junk = conf.copy()
    conf_junk[nan_mask | zero_mask] = 0.0
    return kp_bad, conf_bad, kp_junk, conf_junk, nan_mask | zero_mask


def _loss_and_grad(fn, joints: torch.Tensor, *extra: torch.Tensor):
    leaves = [joints.detach().clone().requires_grad_(True)] + [
        e.detach().clone().requires_grad_(True) for e in extra
    ]
    val = fn(*leaves)
    grads = torch.autograd.grad(val, leaves)
    return val.detach(), [g.detach() for g in grads]


def test_reprojection_loss_masks_nan_and_zero_confidence_exactly(scene):
    cam = scene["cam"]
    rng = np.random.default_rng(2)
    kp = scene["kp2d"] + rng.normal(scale=15.0, size=scene["kp2d"].shape)
    kp_bad, conf_bad, kp_junk, conf_junk, bad = _with_bad_keypoints(kp, scene["conf"])
    assert np.isnan(kp_bad).any() and np.isnan(conf_bad).any()
    t = torch.as_tensor(cam.t)

    def make(kp_, conf_):
        return lambda jw, tt: reprojection_loss(jw, kp_, conf_, cam.K, cam.R, tt)

    joints = scene["joints"] + 0.01
    v_bad, g_bad = _loss_and_grad(make(kp_bad, conf_bad), joints, t)
    v_junk, g_junk = _loss_and_grad(make(kp_junk, conf_junk), joints, t)
    assert torch.isfinite(v_bad) and all(torch.isfinite(g).all() for g in g_bad)
    assert torch.equal(v_bad, v_junk)
    for a, b in zip(g_bad, g_junk, strict=True):
        assert torch.equal(a, b)
    # the masked joints get exactly zero gradient
    assert (g_bad[0][torch.as_tensor(bad)] == 0).all()
    assert (g_bad[0][torch.as_tensor(~bad)] != 0).any()


def test_reprojection_loss_masked_column_equals_removed_column(scene):
    cam = scene["cam"]
    rng = np.random.default_rng(8)
    kp = scene["kp2d"] + rng.normal(scale=15.0, size=scene["kp2d"].shape)
    conf = scene["conf"].copy()
    gone = [4, 15, 22]
    kp[:, gone[0]] = np.nan
    conf[:, gone[1]] = 0.0
    kp[:, gone[2], 1] = np.inf
    keep = [k for k in range(J) if k not in gone]
    joints = scene["joints"] + 0.02

    def full(jw):
        return reprojection_loss(jw, kp, conf, *_cam_args(cam))

    def removed(jw):
        return reprojection_loss(jw[:, keep], kp[:, keep], conf[:, keep], *_cam_args(cam))

    v_full, (g_full,) = _loss_and_grad(full, joints)
    v_rem, (g_rem,) = _loss_and_grad(removed, joints)
    assert v_full.item() == pytest.approx(v_rem.item(), rel=1e-14)
    torch.testing.assert_close(g_full, g_rem, rtol=1e-13, atol=0)
    assert (g_full[:, gone] == 0).all()


def test_reprojection_loss_min_confidence_drops_low_confidence(scene):
    cam = scene["cam"]
    kp = scene["kp2d"] + 10.0
    conf = scene["conf"].copy()
    conf[:, :5] = 0.1
    thresholded = reprojection_loss(scene["joints"], kp, conf, *_cam_args(cam), min_confidence=0.3)
    conf0 = conf.copy()
    conf0[:, :5] = 0.0
    plain = reprojection_loss(scene["joints"], kp, conf0, *_cam_args(cam))
    assert thresholded.item() == pytest.approx(plain.item(), rel=1e-14)


def test_reprojection_loss_float32(scene):
    cam = scene["cam"]
    j32 = scene["joints"].float().requires_grad_(True)
    val = reprojection_loss(j32, scene["kp2d"] + 5.0, scene["conf"], *_cam_args(cam))
    val.backward()
    assert val.dtype == torch.float32 and j32.grad.dtype == torch.float32
    ref = reprojection_loss(scene["joints"], scene["kp2d"] + 5.0, scene["conf"], *_cam_args(cam))
    assert val.item() == pytest.approx(ref.item(), rel=1e-3)


def test_reprojection_loss_rejects_wrong_shapes(scene):
    cam = scene["cam"]
    with pytest.raises(ValueError, match="keypoints2d"):
        reprojection_loss(scene["joints"], scene["kp2d"][:, :10], scene["conf"], *_cam_args(cam))


# ---------------------------------------------------------------------------------------------
# root-relative 3D loss (L_pose3d), scale and its initialisation
# ---------------------------------------------------------------------------------------------


def test_root_relative_3d_loss_zero_at_truth_and_grows(scene):
    R = scene["cam"].R
    j = scene["joints"]
    assert root_relative_3d_loss(j, scene["kp3d"], scene["conf"], R, 1.0).item() < 1e-28
    # a global translation of the motion changes nothing (root-relative)
    shifted = j + torch.tensor([1.0, -2.0, 0.3], dtype=j.dtype)
    assert root_relative_3d_loss(shifted, scene["kp3d"], scene["conf"], R).item() < 1e-26
    prev = 0.0
    for ds in (0.01, 0.05, 0.2):  # wrong scale
        val = root_relative_3d_loss(j, scene["kp3d"], scene["conf"], R, 1.0 + ds).item()
        assert val > prev
        prev = val
    # wrong rotations of the joints (not just translation)
    m = _motion(seed=0)
    bent_local = quat_mul(m["local_quat"], quat_exp(torch.full_like(m["local_quat"][..., 1:], 0.1)))
    bent, _ = forward_kinematics(m["root_pos"], m["root_quat"], bent_local, m["offsets"])
    assert root_relative_3d_loss(bent, scene["kp3d"], scene["conf"], R).item() > 1e-3


def test_root_relative_3d_loss_equals_hand_computed_value(scene):
    R = scene["cam"].R
    rng = np.random.default_rng(6)
    kp = scene["kp3d"] + rng.normal(scale=0.05, size=scene["kp3d"].shape)
    s = np.array([0.9, 1.0, 1.1, 1.2, 0.95, 1.05])
    val = root_relative_3d_loss(scene["joints"], kp, scene["conf"], R, torch.as_tensor(s))
    joints = scene["joints"].numpy()
    rel = np.einsum("ij,tkj->tki", R, joints - joints[:, :1])
    d2 = ((rel - s[:, None, None] * kp) ** 2).sum(-1)
    assert val.item() == pytest.approx((scene["conf"] * d2).sum() / 6.0, rel=1e-12)


def test_root_relative_3d_loss_gradcheck():
    m = _motion(frames=2, seed=2)
    cam = look_at_camera(np.array([0.1, -0.2, 0.95]), heading_yaw=1.0)
    rng = np.random.default_rng(0)
    joints_np = m["joints"].numpy()
    kp = (joints_np - joints_np[:, :1]) @ cam.R.T + rng.normal(scale=0.03, size=(2, J, 3))
    conf = rng.uniform(0.2, 1.0, size=(2, J))
    joints = m["joints"].clone().requires_grad_(True)
    s_scalar = torch.tensor(1.1, dtype=torch.float64, requires_grad=True)
    s_frame = torch.tensor([0.9, 1.2], dtype=torch.float64, requires_grad=True)
    for s in (s_scalar, s_frame):
        assert torch.autograd.gradcheck(
            lambda jw, ss: root_relative_3d_loss(jw, kp, conf, cam.R, ss), (joints, s)
        )


def test_root_relative_3d_loss_masks_nan_and_zero_confidence_exactly(scene):
    R = scene["cam"].R
    rng = np.random.default_rng(4)
    kp = scene["kp3d"] * 0.9 + rng.normal(scale=0.02, size=scene["kp3d"].shape)
    kp_bad, conf_bad, kp_junk, conf_junk, _ = _with_bad_keypoints(kp, scene["conf"], seed=1)
    s = torch.full((6,), 1.07, dtype=torch.float64)

    def make(kp_, conf_):
        return lambda jw, ss: root_relative_3d_loss(jw, kp_, conf_, R, ss)

    v_bad, g_bad = _loss_and_grad(make(kp_bad, conf_bad), scene["joints"], s)
    v_junk, g_junk = _loss_and_grad(make(kp_junk, conf_junk), scene["joints"], s)
    assert torch.isfinite(v_bad) and all(torch.isfinite(g).all() for g in g_bad)
    assert torch.equal(v_bad, v_junk)
    for a, b in zip(g_bad, g_junk, strict=True):
        assert torch.equal(a, b)
    # whole columns masked == columns removed (pelvis kept: it is the root of p_rel)
    conf = scene["conf"].copy()
    kp_c = kp.copy()
    kp_c[:, 7] = np.nan
    conf[:, 20] = 0.0
    keep = [k for k in range(J) if k not in (7, 20)]
    v_full, g_full = _loss_and_grad(make(kp_c, conf), scene["joints"], s)
    v_rem, g_rem = _loss_and_grad(
        lambda jw, ss: root_relative_3d_loss(jw[:, keep], kp_c[:, keep], conf[:, keep], R, ss),
        scene["joints"],
        s,
    )
    assert v_full.item() == pytest.approx(v_rem.item(), rel=1e-14)
    for a, b in zip(g_full, g_rem, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-13, atol=1e-18)


def test_init_scale_recovers_known_scale_exactly(scene):
    R = scene["cam"].R
    s_true = 1.37
    kp = scene["kp3d"] / s_true  # detector of the wrong size
    s = init_scale(scene["joints"], kp, scene["conf"], R)
    assert s.shape == () and s.item() == pytest.approx(s_true, rel=1e-13)
    assert root_relative_3d_loss(scene["joints"], kp, scene["conf"], R, s).item() < 1e-26
    # per frame, with a different scale in every frame, NaN keypoints and a frame with none
    s_frames = np.array([0.8, 1.0, 1.25, 1.5, 0.6, 2.0])
    kp_f = scene["kp3d"] / s_frames[:, None, None]
    kp_f[1, 3] = np.nan
    conf = scene["conf"].copy()
    conf[4] = 0.0
    s_f = init_scale(scene["joints"], kp_f, conf, R, per_frame=True)
    keep = np.array([0, 1, 2, 3, 5])
    np.testing.assert_allclose(s_f.numpy()[keep], s_frames[keep], rtol=1e-13)
    whole = init_scale(scene["joints"], kp_f, conf, R)
    assert s_f[4].item() == whole.item()


def test_init_scale_is_the_loss_minimiser(scene):
    R = scene["cam"].R
    rng = np.random.default_rng(9)
    kp = 0.8 * scene["kp3d"] + rng.normal(scale=0.03, size=scene["kp3d"].shape)
    for per_frame in (False, True):
        s = init_scale(scene["joints"], kp, scene["conf"], R, per_frame=per_frame)
        s = s.detach().requires_grad_(True)
        val = root_relative_3d_loss(scene["joints"], kp, scene["conf"], R, s)
        (grad,) = torch.autograd.grad(val, s)
        assert grad.abs().max().item() < 1e-12
        for ds in (-0.01, 0.01):
            assert root_relative_3d_loss(scene["joints"], kp, scene["conf"], R, s + ds) > val


def test_init_scale_without_any_keypoint_is_an_error(scene):
    with pytest.raises(ValueError, match="init_scale"):
        init_scale(scene["joints"], scene["kp3d"], np.zeros((6, J)), scene["cam"].R)


def test_scale_prior():
    assert scale_prior(torch.tensor(1.0)).item() == 0.0
    assert scale_prior(torch.tensor(1.3, dtype=torch.float64)).item() == pytest.approx(0.09)
    assert scale_prior(torch.tensor([0.9, 1.2], dtype=torch.float64)).item() == pytest.approx(
        0.5 * (0.01 + 0.04)
    )
    s = torch.tensor([0.7, 1.4], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(scale_prior, (s,))


# ---------------------------------------------------------------------------------------------
# shape prior
# ---------------------------------------------------------------------------------------------


def test_beta_prior_plain_and_normalised():
    beta = torch.tensor([0.06, -0.02, 0.5], dtype=torch.float64, requires_grad=True)
    assert beta_prior(torch.zeros(3)).item() == 0.0
    assert beta_prior(beta).item() == pytest.approx(0.06**2 + 0.02**2 + 0.25)
    std = np.array([0.06, 0.01, 0.5])
    assert beta_prior(beta, std).item() == pytest.approx(1.0 + 4.0 + 1.0)
    space = ShapeSpace(
        mean=skeleton.TEMPLATE_BONE_LENGTHS.copy(),
        basis=np.eye(3, 23),
        prior_std=std,
    )
    assert beta_prior(beta, space.prior_std).item() == pytest.approx(
        2.0 * space.prior_energy(beta).item()
    )
    assert torch.autograd.gradcheck(lambda b: beta_prior(b, std), (beta,))
    assert beta_prior(beta.float(), std).dtype == torch.float32


# ---------------------------------------------------------------------------------------------
# weights
# ---------------------------------------------------------------------------------------------


def test_default_weights_are_table_6():
    assert DEFAULT_WEIGHTS == {
        "w_dynamics": 50.0, "w_e": 200.0, "w_edot": 50.0, "w_mu": 1.0, "w_pen": 100.0,
        "w_2d": 1e-3, "w_3d": 0.5, "w_scale": 1e-3, "w_beta": 5e-3, "w_gmm": 2.5e-3,
        "w_pacc": 0.15, "w_thetaacc": 1e-4,
    }  # fmt: skip
    # every unweighted term of this module has a weight and stated units, except the ground
    # prior and the world-frame 3D term, which are not in the paper (their default weights
    # are the kinematic fit's)
    extra = ("ground", "world3d")
    assert all(f"w_{name}" in DEFAULT_WEIGHTS for name in losses.TERM_UNITS if name not in extra)
    assert all(n in losses.TERM_UNITS and f"w_{n}" not in DEFAULT_WEIGHTS for n in extra)


def test_weighted_sum_keeps_terms_by_name():
    x = torch.tensor(2.0, dtype=torch.float64, requires_grad=True)
    terms = {"2d": x**2, "3d": 3.0 * x, "beta": torch.tensor(4.0, dtype=torch.float64)}
    total, weighted = weighted_sum(terms, DEFAULT_WEIGHTS)
    assert set(weighted) == {"2d", "3d", "beta"}
    assert weighted["2d"].item() == pytest.approx(4e-3)
    assert weighted["3d"].item() == pytest.approx(3.0)
    assert total.item() == pytest.approx(4e-3 + 3.0 + 2e-2)
    total.backward()
    assert x.grad.item() == pytest.approx(1e-3 * 4.0 + 0.5 * 3.0)
    with pytest.raises(KeyError, match="w_bogus"):
        weighted_sum({"bogus": x}, DEFAULT_WEIGHTS)
    with pytest.raises(ValueError):
        weighted_sum({}, DEFAULT_WEIGHTS)


# ---------------------------------------------------------------------------------------------
# Precomputed inputs (a fit computes them once): keypoint weights, log increments
# ---------------------------------------------------------------------------------------------


def test_data_terms_with_precomputed_keypoint_weights_equal_the_raw_inputs(scene):
    """``weighted=keypoint_weights(...)`` gives bit-for-bit the value and gradient of the raw
    (NaN, zero-confidence, below-threshold) inputs; the raw arguments are then unused."""
    cam = scene["cam"]
    rng = np.random.default_rng(12)
    kp2 = scene["kp2d"] + rng.normal(scale=15.0, size=scene["kp2d"].shape)
    kp3 = scene["kp3d"] + rng.normal(scale=0.02, size=scene["kp3d"].shape)
    kp2, conf, *_ = _with_bad_keypoints(kp2, scene["conf"])
    kp3 = np.where(np.isnan(kp2[..., :1]), np.nan, kp3)
    conf = np.where(np.arange(J) < 3, 0.2, conf)  # below min_confidence
    joints = scene["joints"] + 0.01
    like = joints.to(torch.float64)
    w2 = losses.keypoint_weights(losses._as(kp2, like), losses._as(conf, like), 0.3)
    w3 = losses.keypoint_weights(losses._as(kp3, like), losses._as(conf, like), 0.3)
    s = torch.tensor(1.1, dtype=torch.float64)
    pairs = [
        (
            lambda jw: reprojection_loss(jw, kp2, conf, *_cam_args(cam), min_confidence=0.3),
            lambda jw: reprojection_loss(jw, None, None, *_cam_args(cam), weighted=w2),
        ),
        (
            lambda jw: root_relative_3d_loss(jw, kp3, conf, cam.R, s, min_confidence=0.3),
            lambda jw: root_relative_3d_loss(jw, None, None, cam.R, s, weighted=w3),
        ),
    ]
    for raw, cached in pairs:
        v_raw, (g_raw,) = _loss_and_grad(raw, joints)
        v_cached, (g_cached,) = _loss_and_grad(cached, joints)
        assert v_raw.item() > 0 and torch.isfinite(g_raw).all()
        assert torch.equal(v_raw, v_cached)
        assert torch.equal(g_raw, g_cached)
    with pytest.raises(ValueError, match="weights"):
        reprojection_loss(joints, None, None, *_cam_args(cam), weighted=(w2[0][:, :5], w2[1]))
    with pytest.raises(ValueError, match="keypoints3d_cam"):
        root_relative_3d_loss(joints[:, :5], None, None, cam.R, s, weighted=w3)
