"""Butterworth smoothing of the initial motion and the root-yaw representation (paper 3.2)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from physmotion.body.rotations import quat_exp, quat_from_yaw, quat_mul, quat_rotate, split_yaw
from physmotion.errors import InputError
from physmotion.fitting.smoothing import (
    butter_lowpass,
    filter_quaternions,
    smooth_motion,
    yaw_deltas,
)

FPS = 50.0


def _tone(freq_hz: float, frames: int = 500) -> np.ndarray:
    return np.sin(2 * np.pi * freq_hz * np.arange(frames) / FPS + 0.3)


def _same_rotation(a: np.ndarray, b: np.ndarray) -> float:
    """Largest deviation of |<a, b>| from 1 (quaternions up to sign)."""
    return float(np.abs(np.abs((a * b).sum(-1)) - 1.0).max())


def test_filter_attenuates_above_cutoff_and_passes_below():
    high = butter_lowpass(_tone(15.0), FPS, 6.0, 4)
    low = butter_lowpass(_tone(1.0), FPS, 6.0, 4)
    # 15 Hz: |H|^2 = 6.5e-4 away from the ends (odd padding pins the end frames' values).
    assert np.abs(high[25:-25]).max() < 0.01
    assert np.allclose(high[[0, -1]], _tone(15.0)[[0, -1]], atol=1e-6)
    assert np.abs(low[25:-25]).max() == pytest.approx(1.0, abs=0.01)
    assert np.abs(low - _tone(1.0)).max() < 0.01  # zero phase: no lag, ends included
    # Several channels at once, filtered along the chosen axis.
    both = butter_lowpass(np.stack([_tone(15.0), _tone(1.0)]), FPS, 6.0, 4, axis=1)
    assert np.allclose(both, np.stack([high, low]))


def test_filter_keeps_constants_and_ramps_and_handles_short_chunks():
    ramp = 0.3 + 0.02 * np.arange(50)
    assert np.abs(butter_lowpass(ramp, FPS) - ramp).max() < 1e-6  # odd padding: no end droop
    const = np.full((50, 3), 1.7)
    assert np.abs(butter_lowpass(const, FPS) - const).max() < 1e-12
    assert butter_lowpass(np.ones(10), FPS).shape == (10,)  # shorter than the default padding
    with pytest.raises(InputError, match="cutoff_hz"):
        butter_lowpass(ramp, FPS, cutoff_hz=30.0)
    with pytest.raises(InputError, match="order"):
        butter_lowpass(ramp, FPS, order=0)


def test_quaternion_filter_is_sign_invariant_and_unit():
    rng = np.random.default_rng(0)
    aa = np.cumsum(rng.normal(scale=0.05, size=(200, 5, 3)), axis=0)  # noisy random walk
    q = quat_exp(torch.as_tensor(aa)).numpy()
    flipped = q * rng.choice([-1.0, 1.0], size=(200, 5, 1))
    a, b = filter_quaternions(q, FPS), filter_quaternions(flipped, FPS)
    assert np.allclose(np.linalg.norm(a, axis=-1), 1.0, atol=1e-12)
    assert _same_rotation(a, b) < 1e-10
    assert _same_rotation(a, q) < 0.01  # a smoothed version of the same rotations


def _turning_root(frames: int = 400, turns: float = 3.0):
    time = np.arange(frames) / FPS
    yaw = 0.4 + 2 * np.pi * turns * time / time[-1]  # three full circles, then some
    # Zero-heading tilt: roll about the forward axis (y), then pitch about x.
    x_axis, y_axis = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    pitch = quat_exp(torch.as_tensor(0.2 * np.sin(time)[:, None] * x_axis))
    roll = quat_exp(torch.as_tensor(0.15 * np.cos(2 * time)[:, None] * y_axis))
    tilt = quat_mul(pitch, roll)
    root = quat_mul(quat_from_yaw(torch.as_tensor(yaw)), tilt).numpy()
    return yaw, root


def test_split_heading_recovers_yaw_and_a_zero_heading_tilt():
    yaw, root = _turning_root(50, turns=0.9)
    psi, tilt = split_yaw(torch.as_tensor(root))
    wrapped = (yaw + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(psi.numpy() - wrapped).max() < 1e-12
    forward = quat_rotate(tilt, torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64).expand(50, 3))
    assert np.abs(forward[:, 0].numpy()).max() < 1e-12 and (forward[:, 1] < 0).all()
    again = quat_mul(quat_from_yaw(psi), tilt).numpy()
    assert _same_rotation(again, root) < 1e-12


def test_yaw_deltas_accumulate_to_unwrapped_yaw_over_several_turns():
    yaw, root = _turning_root()
    wrapped, _ = split_yaw(torch.as_tensor(root))
    deltas = yaw_deltas(wrapped.numpy())
    assert np.abs(np.diff(wrapped.numpy())).max() > 6.0  # the raw heading jumps by 2 pi
    assert np.abs(np.cumsum(deltas) - yaw).max() < 1e-9
    out = smooth_motion(np.zeros((400, 3)), root, np.tile([1.0, 0, 0, 0], (400, 23, 1)), FPS)
    assert out["yaw_delta"][0] == pytest.approx(yaw[0], abs=1e-6)
    assert np.abs(out["yaw_delta"][1:]).max() < 0.1  # no 2 pi jumps
    assert np.abs(np.cumsum(out["yaw_delta"]) - yaw).max() < 1e-3
    assert np.allclose(np.cumsum(out["yaw_delta"]), out["yaw"])
    recomposed = quat_mul(
        quat_from_yaw(torch.as_tensor(np.cumsum(out["yaw_delta"]))),
        torch.as_tensor(out["xy_quat"]),
    ).numpy()
    assert _same_rotation(recomposed, out["root_quat"]) < 1e-10
    assert _same_rotation(out["root_quat"], root) < 1e-3
    # The stored tilt has zero heading.
    assert np.abs(split_yaw(torch.as_tensor(out["xy_quat"]))[0].numpy()).max() < 1e-9


def test_smoothing_constant_motion_returns_it_unchanged():
    rng = np.random.default_rng(1)
    local = quat_exp(torch.as_tensor(rng.normal(size=(1, 23, 3)))).numpy().repeat(80, 0)
    root = quat_exp(torch.as_tensor(rng.normal(size=(1, 3)))).numpy().repeat(80, 0)
    pos = np.tile([0.3, -1.2, 0.9], (80, 1))
    out = smooth_motion(pos, root, local, FPS, 6.0, 4)
    assert np.abs(out["local_quat"] - local).max() < 1e-12
    assert _same_rotation(out["root_quat"], root) < 1e-12
    assert np.abs(out["root_pos"] - pos).max() < 1e-12


def test_smoothing_removes_jitter_and_outputs_unit_quaternions():
    rng = np.random.default_rng(2)
    frames = 200
    time = np.arange(frames) / FPS
    clean_aa = 0.5 * np.sin(2 * np.pi * 0.8 * time)[:, None, None] * np.ones((1, 23, 3))
    noisy_aa = clean_aa + rng.normal(scale=0.05, size=clean_aa.shape)
    clean = quat_exp(torch.as_tensor(clean_aa)).numpy()
    noisy = quat_exp(torch.as_tensor(noisy_aa)).numpy()
    _, root = _turning_root(frames, turns=1.0)
    pos = np.stack([time, 0 * time, 0.9 + 0 * time], -1)
    out = smooth_motion(pos + rng.normal(scale=0.01, size=pos.shape), root, noisy, FPS)
    for key in ("local_quat", "root_quat", "xy_quat"):
        assert np.allclose(np.linalg.norm(out[key], axis=-1), 1.0, atol=1e-12), key
    err_noisy = np.abs(np.abs((noisy * clean).sum(-1)) - 1).mean()
    err_smooth = np.abs(np.abs((out["local_quat"] * clean).sum(-1)) - 1).mean()
    assert err_smooth < 0.25 * err_noisy
    assert np.abs(out["root_pos"] - pos).mean() < 0.005
