"""The ground prior (physmotion.fitting.ground_prior): the robust foot-height cost in closed
form, its modes on hand-built feet, gradients against finite differences (gradcheck)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from physmotion.fitting import ground_prior


def _foot_points(lowest: np.ndarray, spread: float = 0.07) -> torch.Tensor:
    """(T, 8, 3) points whose lowest height per frame is ``lowest`` (the others higher)."""
    t = len(lowest)
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(t, 8, 3))
    pts[..., 2] = lowest[:, None] + spread * (1 + rng.random((t, 8)))
    pts[np.arange(t), rng.integers(0, 8, t), 2] = lowest
    return torch.tensor(pts, dtype=torch.float64)


def test_ground_contact_loss_zero_on_the_floor_and_closed_form_off_it():
    on_floor = _foot_points(np.zeros(6))
    assert ground_prior.ground_contact_loss(on_floor).item() == 0.0
    sigma = 0.02
    h = np.array([-0.01, -0.002, 0.004, 0.02, 0.3, 0.0])
    # hand-computed: h^2 below the ground, sigma^2 h^2 / (h^2 + sigma^2) above
    expected = np.where(h < 0, h**2, sigma**2 * h**2 / (h**2 + sigma**2)).mean()
    got = ground_prior.ground_contact_loss(_foot_points(h), sigma_m=sigma).item()
    assert got == pytest.approx(expected, rel=1e-12)
    # a frame in flight pulls less than sigma^2, a penetrating one grows without bound
    assert ground_prior.ground_contact_loss(_foot_points(np.array([1.0])), sigma).item() < sigma**2
    assert (
        ground_prior.ground_contact_loss(_foot_points(np.array([-0.1])), sigma).item()
        > 10 * sigma**2
    )


def test_ground_contact_loss_gradcheck_and_only_the_lowest_point_moves():
    pts = _foot_points(np.array([-0.01, 0.005, 0.03, 0.2])).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: ground_prior.ground_contact_loss(p, 0.02), (pts,))
    ground_prior.ground_contact_loss(pts, 0.02).backward()
    grad = pts.grad.numpy()
    assert np.all(grad[..., :2] == 0)  # heights only
    assert np.all((grad[..., 2] != 0).sum(-1) == 1)  # one point per frame: the lowest
    with pytest.raises(ValueError, match="sigma_m"):
        ground_prior.ground_contact_loss(pts, 0.0)


def _two_feet(left_pitch: float, right_lift: float, left_drop: float = 0.0) -> torch.Tensor:
    """(1, 8, 3) contact points (``contacts.contact_points``) of a left foot pitched by
    ``left_pitch`` rad about the lateral axis and lowered until its lowest corner is
    ``left_drop`` below the floor, and a flat right foot ``right_lift`` m up."""
    from physmotion.body.contacts import BOX_Z, FOOT_BONES, contact_points

    bones = torch.full((1, 23), 0.14, dtype=torch.float64)
    quat = torch.zeros(1, 24, 4, dtype=torch.float64)
    quat[..., 0] = 1.0
    quat[0, 7] = torch.tensor([np.cos(left_pitch / 2), np.sin(left_pitch / 2), 0.0, 0.0])
    joints = torch.zeros(1, 24, 3, dtype=torch.float64)
    joints[0, 8] = torch.tensor([-0.2, 0.0, 0.0])
    pts = contact_points(joints, quat, bones)
    assert bones[0, FOOT_BONES[0]] == 0.14 and np.ptp(pts[0, 4:, 2].numpy()) < 1e-12
    assert pts[0, 4:, 2].mean() == pytest.approx(BOX_Z[0] * 0.14, abs=1e-8)
    pts[:, :4, 2] -= pts[:, :4, 2].min() + left_drop
    pts[:, 4:, 2] = right_lift
    return pts


@pytest.mark.parametrize("mode", ground_prior.GROUND_POINTS)
def test_ground_contact_loss_modes_zero_for_flat_feet_on_the_floor(mode):
    flat = _two_feet(0.0, 0.0)
    assert flat[..., 2].abs().max() == 0
    mask = torch.ones(1, 2, dtype=torch.bool) if mode.startswith("loaded") else None
    assert ground_prior.ground_contact_loss(flat, 0.05, mode, mask).item() == pytest.approx(
        0.0, abs=1e-24
    )
    # every mode equals `lowest` for a flat foot (both feet, both loaded) at one height
    for h in (-0.01, 0.03):
        lifted = flat.clone()
        lifted[..., 2] += h
        assert ground_prior.ground_contact_loss(lifted, 0.05, mode, mask).item() == pytest.approx(
            ground_prior.ground_contact_loss(lifted, 0.05, "lowest").item(), rel=1e-12
        )
    if mode.startswith("loaded"):
        with pytest.raises(ValueError, match="loaded mask"):
            ground_prior.ground_contact_loss(flat, 0.05, mode)
    with pytest.raises(ValueError, match="mode"):
        ground_prior.ground_contact_loss(flat, 0.05, "all")
    if mode != "lowest":
        with pytest.raises(ValueError, match="8 points"):
            ground_prior.ground_contact_loss(flat[:, :6], 0.05, mode, mask)


def test_ground_contact_loss_foot_flat_costs_a_foot_on_one_corner():
    sigma = 0.05
    flat = _two_feet(0.0, 0.3)  # left foot flat on the floor, right foot 30 cm up (swing)
    assert ground_prior.ground_contact_loss(flat, sigma, "foot_flat").item() == pytest.approx(
        0.0, abs=1e-24
    )
    costs = []
    for pitch in (0.05, 0.1, 0.2, 0.4):  # toe down, heel up (toe-off)
        tipped = _two_feet(pitch, 0.3)
        z = tipped[0, :4, 2].numpy()
        assert z.min() == pytest.approx(0.0, abs=1e-12) and z[2:].min() > 0.005
        # `lowest` is met by the corner; `foot_flat` asks the heel down too, rho(heel) / 2
        assert ground_prior.ground_contact_loss(tipped, sigma, "lowest").item() == pytest.approx(
            0.0, abs=1e-24
        )
        heel = float(z[2:].min())
        expected = 0.5 * sigma**2 * heel**2 / (heel**2 + sigma**2)
        got = ground_prior.ground_contact_loss(tipped, sigma, "foot_flat").item()
        assert got == pytest.approx(expected, rel=1e-10)
        costs.append(got)
    assert np.all(np.diff(costs) > 0) and costs[-1] < sigma**2 / 2  # grows, saturates
    # per_foot: the swing foot 30 cm up costs about sigma^2 / 2 and pulls little
    pts = flat.clone().requires_grad_(True)
    loss = ground_prior.ground_contact_loss(pts, sigma, "per_foot")
    assert loss.item() == pytest.approx(0.5 * sigma**2 * 0.09 / (0.09 + sigma**2), rel=1e-10)
    (g,) = torch.autograd.grad(loss, pts)
    h = 0.3
    assert g[0, 4:, 2].sum().item() == pytest.approx(
        0.5 * 2 * sigma**4 * h / (h * h + sigma**2) ** 2, rel=1e-10
    )
    assert 0 < g[0, 4:, 2].sum().item() < 0.01 * 2 * h  # < 1 % of a quadratic's pull
    # foot_flat takes the better-placed foot (here the flat right one, 5 mm in the floor), and
    # is continuous as the feet swap (the foot with the lowest point would jump)
    low_right = _two_feet(0.2, -0.005)
    loss = ground_prior.ground_contact_loss(low_right, sigma, "foot_flat").item()
    assert loss == pytest.approx(0.005**2, rel=1e-10)
    lifts = np.linspace(0.0, 0.02, 201)
    curve = [
        ground_prior.ground_contact_loss(_two_feet(0.2, h), sigma, "foot_flat").item()
        for h in lifts
    ]
    assert np.abs(np.diff(curve)).max() < 2 * sigma**2 * (lifts[1] - lifts[0]) / sigma


@pytest.mark.parametrize("mode", ["foot_flat", "per_foot"])
def test_ground_contact_loss_modes_gradcheck_and_nan_free(mode):
    rng = np.random.default_rng(5)
    pts = torch.tensor(rng.normal(scale=0.05, size=(5, 8, 3)), requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda p: ground_prior.ground_contact_loss(p, 0.05, mode), (pts,)
    )
    # ties and exact zeros (a flat foot on the floor, both feet equal) stay finite
    flat = torch.zeros(3, 8, 3, dtype=torch.float64, requires_grad=True)
    loss = ground_prior.ground_contact_loss(flat, 0.05, mode)
    (g,) = torch.autograd.grad(loss, flat)
    assert loss.item() == 0.0 and torch.isfinite(g).all() and g.abs().max() == 0
    far = torch.full((2, 8, 3), 1e6, dtype=torch.float64, requires_grad=True)
    loss = ground_prior.ground_contact_loss(far, 0.05, mode)
    (g,) = torch.autograd.grad(loss, far)
    assert torch.isfinite(loss) and torch.isfinite(g).all()
    # heights only
    pts.grad = None
    ground_prior.ground_contact_loss(pts, 0.05, mode).backward()
    assert np.all(pts.grad.numpy()[..., :2] == 0)


def test_ground_contact_loss_loaded_counts_only_loaded_feet():
    sigma = 0.05
    # left foot 4 cm up, right foot 30 cm up: only what the mask calls loaded costs anything
    pts = _two_feet(0.0, 0.3, left_drop=-0.04)
    rho = sigma**2 * 0.04**2 / (0.04**2 + sigma**2)  # the left foot's cost, by hand
    both = torch.tensor([[True, True]])
    left = torch.tensor([[True, False]])
    right = torch.tensor([[False, True]])
    none = torch.tensor([[False, False]])
    for mode in ("loaded", "loaded_flat"):
        assert ground_prior.ground_contact_loss(pts, sigma, mode, left).item() == pytest.approx(rho)
        # the best-placed loaded foot: the left one, whatever the right (30 cm up) costs
        assert ground_prior.ground_contact_loss(pts, sigma, mode, both).item() == pytest.approx(rho)
        r = sigma**2 * 0.3**2 / (0.3**2 + sigma**2)
        assert ground_prior.ground_contact_loss(pts, sigma, mode, right).item() == pytest.approx(r)
        assert ground_prior.ground_contact_loss(pts, sigma, mode, none).item() == 0.0
    # two frames, one unloaded: the loaded frame's cost over both frames
    two = torch.cat([pts, pts])
    mask = torch.tensor([[True, False], [False, False]])
    assert ground_prior.ground_contact_loss(two, sigma, "loaded", mask).item() == pytest.approx(
        rho / 2
    )


@pytest.mark.parametrize("true_factor", [0.88, 1.0, 1.13])
def test_ground_depth_factor_recovers_a_body_scaled_about_the_camera(true_factor):
    # Feet flat on the floor (toe and heel pairs at z = 0) 4-5 m in front of a camera 1.5 m up;
    # the whole scene scaled about the camera centre by 1 / true_factor (same image) lifts or
    # sinks them; the factor that puts them back is true_factor.
    rng = np.random.default_rng(0)
    t = 30
    feet = np.zeros((t, 8, 3))
    feet[..., 0] = rng.uniform(-0.5, 0.5, (t, 1)) + rng.uniform(-0.1, 0.1, (t, 8))
    feet[..., 1] = rng.uniform(4.0, 5.0, (t, 1)) + rng.uniform(-0.1, 0.1, (t, 8))
    c = torch.tensor([0.0, 0.0, 1.5], dtype=torch.float64)
    pts = torch.tensor(feet, dtype=torch.float64)
    moved = c + (pts - c) / true_factor
    loaded = torch.ones((t, 2), dtype=torch.bool)
    lam, best, at_one = ground_prior.ground_depth_factor(moved, c, 0.05, "loaded_flat", loaded)
    assert lam == pytest.approx(true_factor, rel=2e-3)  # the grid's step is 0.11 %
    assert best <= at_one
    back = c + lam * (moved - c)
    assert back[..., 2].abs().max().item() < 0.01
    # no loaded foot: nothing to say, the start stays
    none = torch.zeros((t, 2), dtype=torch.bool)
    assert ground_prior.ground_depth_factor(moved, c, 0.05, "loaded_flat", none)[0] == 1.0
