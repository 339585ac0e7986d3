"""Cubic Hermite splines (physmotion/fitting/splines.py; paper section 3.2): knots, exactness,
Catmull-Rom initial tangents, continuity, gradients, trailing dimensions, rotation offsets."""

import math

import numpy as np
import pytest
import torch

from physmotion.body.rotations import quat_exp, quat_from_yaw, quat_mul, quat_normalize
from physmotion.fitting.smoothing import smooth_motion
from physmotion.fitting.splines import (
    HermiteSpline,
    catmull_rom_tangents,
    compose_rotation_offsets,
    evaluate,
    fit_knots,
    hermite_basis,
    knot_frames,
    moved_knots,
    root_rotation,
    unwrap_yaw,
)

F64 = torch.float64


def _cubic(t):
    return 0.002 * t**3 - 0.05 * t**2 + 0.3 * t - 1.0


def _dcubic(t):
    return 0.006 * t**2 - 0.1 * t + 0.3


def _quadratic(t):
    return 0.01 * t**2 - 0.4 * t + 2.0


def _frames(n):
    return torch.arange(n, dtype=F64)


@pytest.mark.parametrize(
    ("n", "expected"),
    [
        (49, [0, 8, 16, 24, 32, 40, 48]),
        (50, [0, 8, 16, 24, 32, 40, 48, 49]),
        (55, [0, 8, 16, 24, 32, 40, 48, 54]),
        (2, [0, 1]),
        (8, [0, 7]),
    ],
)
def test_knot_frames_cover_the_chunk(n, expected):
    assert knot_frames(n).tolist() == expected


def test_knot_frames_min_tail_merges_a_short_tail():
    assert knot_frames(50, min_tail=4).tolist() == [0, 8, 16, 24, 32, 40, 49]
    assert knot_frames(53, min_tail=4).tolist() == [0, 8, 16, 24, 32, 40, 48, 52]
    assert knot_frames(30, knot_every=10).tolist() == [0, 10, 20, 29]
    with pytest.raises(ValueError, match="at least 2 frames"):
        knot_frames(1)


@pytest.mark.parametrize("n", [49, 50, 55, 200])
def test_reproduces_knot_values_and_tangents_exactly(n):
    knots = knot_frames(n)
    gen = torch.Generator().manual_seed(0)
    values = torch.randn(len(knots), 3, generator=gen, dtype=F64)
    tangents = torch.randn(len(knots), 3, generator=gen, dtype=F64)
    at_knots = hermite_basis(knots, knots)
    assert torch.equal(evaluate(values, tangents, at_knots), values)
    slope = evaluate(values, tangents, hermite_basis(knots, knots, derivative=1))
    torch.testing.assert_close(slope, tangents, rtol=0, atol=1e-12)
    # The frame-by-frame module samples every frame; knot frames hold the knot values.
    spline = HermiteSpline(values, tangents, knots)
    out = spline()
    assert out.shape == (n, 3)
    assert torch.equal(out[torch.as_tensor(knots)], values)


@pytest.mark.parametrize("n", [49, 50, 61])
def test_reproduces_a_cubic_with_its_derivative_as_tangents(n):
    knots = knot_frames(n)
    kt = torch.as_tensor(knots, dtype=F64)
    t = _frames(n)
    out = evaluate(_cubic(kt), _dcubic(kt), hermite_basis(knots, t))
    torch.testing.assert_close(out, _cubic(t), rtol=0, atol=1e-12)
    # Off-grid times and the derivatives too.
    ts = torch.linspace(0, n - 1, 301, dtype=F64)
    for order, ref in ((0, _cubic(ts)), (1, _dcubic(ts)), (2, 0.012 * ts - 0.1)):
        got = evaluate(_cubic(kt), _dcubic(kt), hermite_basis(knots, ts, derivative=order))
        torch.testing.assert_close(got, ref, rtol=0, atol=1e-11)


def test_catmull_rom_exactness():
    """Which polynomials the Catmull-Rom initialisation reproduces (documented)."""
    n = 50  # knots 0, 8, ..., 48, 49: uniform with one short tail
    knots = knot_frames(n)
    kt = torch.as_tensor(knots, dtype=F64)
    t = _frames(n)
    basis = hermite_basis(knots, t)

    def err(f, end):
        values = f(kt)
        return (evaluate(values, catmull_rom_tangents(values, knots, end), basis) - f(t)).abs()

    line = lambda x: 0.7 * x - 3.0  # noqa: E731
    for end in ("quadratic", "linear"):
        assert err(line, end).max() < 1e-12
    # Quadratics: exact everywhere with quadratic (three-point) ends; with chord ends
    # ("linear"), exact on every segment between two interior knots, not on the end segments.
    assert err(_quadratic, "quadratic").max() < 1e-12
    lin = err(_quadratic, "linear")
    assert lin[8:41].max() < 1e-12
    assert lin[1:8].max() > 1e-3
    # On uniform knots the interior rule is Catmull-Rom's central difference.
    values = _quadratic(kt)
    cr = catmull_rom_tangents(values, knots)
    torch.testing.assert_close(cr[1:-2], (values[2:-1] - values[:-3]) / 16.0)
    torch.testing.assert_close(cr[0], (values[1] - values[0]) / 8.0)  # default: chord ends
    # Cubics are not reproduced (the test can fail).
    assert err(_cubic, "quadratic").max() > 1e-4


def test_fit_knots_sample_and_lstsq():
    n = 97
    t = _frames(n)
    # Periods of 120 and 90 frames (0.4 and 0.6 Hz at 50 fps).
    signal = torch.stack([torch.sin(2 * math.pi * t / 120), torch.cos(2 * math.pi * t / 90)], -1)
    kv, tg = fit_knots(signal)
    knots = knot_frames(n)
    assert kv.shape == tg.shape == (len(knots), 2)
    assert torch.equal(kv, signal[torch.as_tensor(knots)])
    basis = hermite_basis(knots, t)
    err = (evaluate(kv, tg, basis) - signal).abs()
    assert err[8:88].max() < 5e-3  # interior
    assert err.max() < 3e-2  # chord slopes at the ends
    kv_q, tg_q = fit_knots(signal, end="quadratic")
    assert (evaluate(kv_q, tg_q, basis) - signal).abs().max() < 0.3 * err.max()
    kv2, tg2 = fit_knots(signal, method="lstsq")
    err_lstsq = (evaluate(kv2, tg2, basis) - signal).abs().max()
    assert err_lstsq < 0.1 * err.max()
    # A cubic is in the spline space: least squares recovers it exactly.
    kv3, tg3 = fit_knots(_cubic(t), method="lstsq")
    torch.testing.assert_close(evaluate(kv3, tg3, basis), _cubic(t), rtol=0, atol=1e-9)


def test_c1_continuity_at_knots():
    n = 50
    knots = knot_frames(n)
    gen = torch.Generator().manual_seed(1)
    values = torch.randn(len(knots), generator=gen, dtype=F64)
    tangents = torch.randn(len(knots), generator=gen, dtype=F64)
    inner = torch.as_tensor(knots[1:-1], dtype=F64)
    eps = 1e-7
    for order, continuous in ((0, True), (1, True), (2, False)):
        left = evaluate(values, tangents, hermite_basis(knots, inner - eps, order))
        right = evaluate(values, tangents, hermite_basis(knots, inner + eps, order))
        jump = (left - right).abs()
        if continuous:
            assert jump.max() < 1e-5, order
        else:  # only C1: the second derivative jumps (so the check above is meaningful)
            assert jump.max() > 1e-2


def test_gradcheck_values_and_tangents():
    knots = knot_frames(21, knot_every=4)
    gen = torch.Generator().manual_seed(2)
    values = torch.randn(len(knots), 2, generator=gen, dtype=F64, requires_grad=True)
    tangents = torch.randn(len(knots), 2, generator=gen, dtype=F64, requires_grad=True)
    basis = hermite_basis(knots, torch.linspace(0, 20, 41, dtype=F64))
    assert torch.autograd.gradcheck(lambda v, m: evaluate(v, m, basis), (values, tangents))
    slope = hermite_basis(knots, torch.linspace(0, 20, 41, dtype=F64), derivative=1)
    assert torch.autograd.gradcheck(lambda v, m: evaluate(v, m, slope), (values, tangents))


def test_gradcheck_knot_time_offsets():
    knots = torch.as_tensor(knot_frames(29, knot_every=4), dtype=F64)
    gen = torch.Generator().manual_seed(3)
    values = torch.randn(len(knots), 2, generator=gen, dtype=F64, requires_grad=True)
    tangents = torch.randn(len(knots), 2, generator=gen, dtype=F64, requires_grad=True)
    u = (0.3 * torch.randn(len(knots) - 1, generator=gen, dtype=F64)).requires_grad_()
    frames = _frames(29)

    def run(v, m, u):
        return evaluate(v, m, hermite_basis(moved_knots(knots, u), frames))

    assert torch.autograd.gradcheck(run, (values, tangents, u))
    # Moved knots keep the ends and the order; u = 0 gives the default knots.
    tau = moved_knots(knots, u.detach())
    assert float(tau[0]) == 0.0
    assert abs(float(tau[-1]) - 28.0) < 1e-12
    assert bool((tau[1:] > tau[:-1]).all())
    torch.testing.assert_close(moved_knots(knots, torch.zeros_like(u)), knots, rtol=0, atol=0)
    # The module with time offsets: at u = 0 the same curve as without.
    spline = HermiteSpline(values, tangents, knots.long().numpy(), time_offsets=True)
    plain = HermiteSpline(values, tangents, knots.long().numpy())
    torch.testing.assert_close(spline(), plain(), rtol=0, atol=1e-12)
    spline().sum().backward()
    assert spline.interval_log_scale.grad is not None


def test_time_offsets_reproduce_a_cubic_at_moved_knots():
    n = 41
    spline = HermiteSpline.zeros(n, time_offsets=True)
    spline.interval_log_scale.data = torch.linspace(-0.4, 0.4, spline.n_knots - 1, dtype=F64)
    tau = spline.knot_times().detach()
    with torch.no_grad():
        spline.knot_values.copy_(_cubic(tau))
        spline.tangents.copy_(_dcubic(tau))
    torch.testing.assert_close(spline(), _cubic(_frames(n)), rtol=0, atol=1e-11)
    torch.testing.assert_close(spline(derivative=1), _dcubic(_frames(n)), rtol=0, atol=1e-11)


@pytest.mark.parametrize("shape", [(), (3,), (23, 3), (2, 4)])
def test_vectorised_over_trailing_dims(shape):
    n = 50
    knots = knot_frames(n)
    gen = torch.Generator().manual_seed(4)
    values = torch.randn(len(knots), *shape, generator=gen, dtype=F64)
    tangents = torch.randn(len(knots), *shape, generator=gen, dtype=F64)
    basis = hermite_basis(knots)
    out = evaluate(values, tangents, basis)
    assert out.shape == (n, *shape)
    flat_v = values.reshape(len(knots), -1)
    flat_m = tangents.reshape(len(knots), -1)
    for c in range(flat_v.shape[1]):
        one = evaluate(flat_v[:, c], flat_m[:, c], basis)
        torch.testing.assert_close(out.reshape(n, -1)[:, c], one, rtol=0, atol=1e-14)


def test_module_parameters_dtype_and_zero_offsets():
    spline = HermiteSpline.zeros(60, (23, 3), dtype=torch.float32)
    names = [name for name, _ in spline.named_parameters()]
    assert names == ["knot_values", "tangents"]
    out = spline()
    assert out.dtype == torch.float32
    assert out.shape == (60, 23, 3)
    assert torch.count_nonzero(out) == 0
    out.sum().backward()
    assert spline.knot_values.grad is not None
    # Each frame's weights sum to 1 on the values (a constant is reproduced).
    assert torch.allclose(spline.weights[:, :, 0].sum(-1), torch.ones(60))


def test_rotation_offsets_compose_on_the_right():
    gen = torch.Generator().manual_seed(5)
    q = quat_normalize(torch.randn(40, 23, 4, generator=gen, dtype=F64))
    zero = HermiteSpline.zeros(40, (23, 3))()
    torch.testing.assert_close(compose_rotation_offsets(q, zero), q, rtol=0, atol=0)
    off = 0.2 * torch.randn(40, 23, 3, generator=gen, dtype=F64)
    torch.testing.assert_close(compose_rotation_offsets(q, off), quat_mul(q, quat_exp(off)))
    # Differentiable at offset 0 (the initial state): gradient is finite.
    off0 = torch.zeros(5, 3, dtype=F64, requires_grad=True)
    compose_rotation_offsets(q[:5, 0], off0)[..., 1:].sum().backward()
    assert torch.isfinite(off0.grad).all()


def test_root_rotation_from_the_smooth_stage_representation():
    """yaw(cumsum(yaw_delta)) * xy_quat rebuilds the smoothed root, across several turns."""
    n = 150
    t = np.arange(n)
    yaw = 0.12 * t  # 2.9 turns: wraps past pi several times
    tilt = np.stack([0.1 * np.sin(t / 9), 0.05 * np.cos(t / 13), np.zeros(n)], -1)
    q = quat_mul(quat_from_yaw(torch.as_tensor(yaw)), quat_exp(torch.as_tensor(tilt)))
    local = np.tile([1.0, 0, 0, 0], (n, 23, 1))
    out = smooth_motion(np.zeros((n, 3)), q.numpy(), local)
    psi = unwrap_yaw(torch.as_tensor(out["yaw_delta"]))
    torch.testing.assert_close(psi, torch.as_tensor(out["yaw"]), rtol=0, atol=1e-9)
    assert float(psi[-1]) > 4 * math.pi  # unwrapped
    root = root_rotation(psi, torch.as_tensor(out["xy_quat"]))
    ref = torch.as_tensor(out["root_quat"])
    dots = (root * ref).sum(-1).abs()
    assert float((1 - dots).max()) < 1e-9
    # Offsets: a yaw offset adds to the heading, a tilt offset right-multiplies.
    d = torch.full((n,), 0.3, dtype=F64)
    turned = root_rotation(psi + d, torch.as_tensor(out["xy_quat"]))
    torch.testing.assert_close(turned, quat_mul(quat_from_yaw(d), root))
    o2 = torch.tensor([0.05, -0.02], dtype=F64).expand(n, 2)
    o3 = torch.cat([o2, torch.zeros(n, 1, dtype=F64)], -1)
    torch.testing.assert_close(
        root_rotation(psi, torch.as_tensor(out["xy_quat"]), o2),
        quat_mul(root, quat_exp(o3)),
    )


def test_errors_name_the_problem():
    knots = knot_frames(20)
    v = torch.zeros(len(knots), 3, dtype=F64)
    with pytest.raises(ValueError, match="differ in shape"):
        evaluate(v, torch.zeros(len(knots), 2, dtype=F64), hermite_basis(knots))
    with pytest.raises(ValueError, match="knot values for a basis"):
        evaluate(v[:-1], v[:-1], hermite_basis(knots))
    with pytest.raises(ValueError, match="end must be"):
        catmull_rom_tangents(v, knots, "natural")
    with pytest.raises(ValueError, match="derivative must be"):
        hermite_basis(knots, derivative=3)
