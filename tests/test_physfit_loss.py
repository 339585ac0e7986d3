"""The physics fit's loss (physmotion/fitting/physics_model.py ``PhysfitLoss``): finite
gradients and gradients against central differences, the held-motion warm-up loss against the
full loss, and the reduction to the kinematic loss with the physics weights at zero."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from test_kinfit import FPS, _base_motion, _detections, _ground_truth, _shape_space
from test_physics_model import (
    F64,
    _one_thread,  # noqa: F401 (the autouse fixture: imported, it applies here too)
    _prior,
    _set_raw_normal,
)

from physmotion.body.contacts import contact_points, contact_points_world
from physmotion.body.mass import body_params
from physmotion.fitting import kinematic_loss, lbfgs, motion_model, physics_model
from physmotion.fitting import kinfit as kf
from physmotion.fitting import physfit as pf
from physmotion.fitting import physics_losses as pl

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
