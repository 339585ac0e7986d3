"""Resampling: grid length, spline accuracy, C2 smoothness, unit quaternions, anti-alias filter."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from physmotion.signal.resample import (
    lowpass,
    make_quaternions_continuous,
    resample_motion,
    resample_quaternions,
    resample_signal,
    resample_times,
    resampled_frame_count,
)


@pytest.mark.parametrize(
    ("n_src", "src", "dst", "expect"),
    [
        (25, 24.0, 50.0, 51),  # exactly 1 s: both ends on the grid
        (316, 120.0, 50.0, 132),  # 2.625 s -> k = 0..131
        (2, 24.0, 50.0, 3),  # 1/24 s = 0.0417 s -> t = 0, 0.02, 0.04
        (1, 24.0, 50.0, 1),
        (100, 50.0, 50.0, 100),
        (13, 12.0, 50.0, 51),
    ],
)
def test_resampled_frame_count(n_src, src, dst, expect):
    assert resampled_frame_count(n_src, src, dst) == expect
    t = resample_times(n_src, src, dst)
    assert len(t) == expect and t[-1] <= (n_src - 1) / src + 1e-9


def test_frame_count_matches_the_resampler():
    for n, src in [(95, 24.0), (317, 120.0), (994, 120.0), (2, 12.0)]:
        x = np.random.default_rng(0).normal(size=(n, 2))
        assert resample_signal(x, src, 50.0, 12.0).shape == (resampled_frame_count(n, src, 50), 2)


def _sine(t, f=1.3):
    return np.sin(2 * np.pi * f * t + 0.4)


def test_sinusoid_from_24_fps_reproduced():
    n = 97
    x = _sine(np.arange(n) / 24.0)
    y = resample_signal(x, 24.0, 50.0, lowpass_hz=12.0)  # upsampling: no low-pass applied
    t = resample_times(n, 24.0, 50.0)
    interior = (t > 0.2) & (t < t[-1] - 0.2)
    np.testing.assert_allclose(y[interior], _sine(t[interior]), atol=2e-4)
    np.testing.assert_allclose(y, _sine(t), atol=3e-3)


def test_no_acceleration_spikes_unlike_linear_interpolation():
    n = 97
    x = _sine(np.arange(n) / 24.0)
    t = resample_times(n, 24.0, 50.0)
    dt = 1 / 50.0
    true_acc = -((2 * np.pi * 1.3) ** 2) * _sine(t)[1:-1] * dt**2
    spline_acc = np.diff(resample_signal(x, 24.0, 50.0), 2)
    linear_acc = np.diff(np.interp(t, np.arange(n) / 24.0, x), 2)
    inner = slice(10, -10)
    peak = np.abs(true_acc[inner]).max()
    # The spline's second differences follow the true acceleration everywhere ...
    assert np.abs(spline_acc[inner] - true_acc[inner]).max() < 0.05 * peak
    # ... linear interpolation's are zero within a source interval and spike where a window
    # straddles a knot (at 24 -> 50 fps almost every window straddles one).
    assert np.abs(linear_acc[inner] - true_acc[inner]).max() > 0.5 * peak
    assert np.abs(linear_acc[inner]).max() > 1.4 * peak


def test_rotations_stay_unit_and_close():
    rng = np.random.default_rng(1)
    n = 60
    t = np.arange(n) / 24.0
    rotvec = np.stack([np.sin(1.1 * t), 0.5 * np.cos(0.7 * t), 0.8 * t], axis=-1)
    xyzw = Rotation.from_rotvec(rotvec).as_quat()
    q = xyzw[:, [3, 0, 1, 2]]
    q *= np.where(rng.random(n) < 0.5, -1.0, 1.0)[:, None]  # random sign flips
    out = resample_quaternions(q, 24.0, 50.0)
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-12)
    assert ((out[1:] * out[:-1]).sum(-1) > 0.99).all()  # continuous, no sign jumps
    t_out = resample_times(n, 24.0, 50.0)
    truth = Rotation.from_rotvec(
        np.stack([np.sin(1.1 * t_out), 0.5 * np.cos(0.7 * t_out), 0.8 * t_out], axis=-1)
    )
    got = Rotation.from_quat(out[:, [1, 2, 3, 0]])
    assert np.degrees((truth.inv() * got).magnitude()).max() < 0.1


def test_make_quaternions_continuous():
    q = np.array([[1.0, 0, 0, 0], [-0.99, -0.1, 0, 0], [0.98, 0.2, 0, 0], [0.97, 0.24, 0, 0]])
    out = make_quaternions_continuous(q)
    assert ((out[1:] * out[:-1]).sum(-1) > 0).all()
    np.testing.assert_allclose(np.abs(out), np.abs(q))


def test_lowpass_before_downsampling_120_to_50():
    n = 600
    t = np.arange(n) / 120.0
    slow = np.sin(2 * np.pi * 2.0 * t)
    fast = np.sin(2 * np.pi * 20.0 * t)
    out_fast = resample_signal(fast, 120.0, 50.0, lowpass_hz=12.0)
    out_slow = resample_signal(slow, 120.0, 50.0, lowpass_hz=12.0)
    t_out = resample_times(n, 120.0, 50.0)
    mid = slice(25, -25)
    assert np.abs(out_fast[mid]).max() < 0.05  # a 20 Hz tone is gone (-36 dB)
    np.testing.assert_allclose(out_slow[mid], np.sin(2 * np.pi * 2.0 * t_out[mid]), atol=5e-3)
    # Without the filter the 20 Hz tone survives.
    assert np.abs(resample_signal(fast, 120.0, 50.0)[mid]).max() > 0.5


def test_lowpass_short_signal_and_nyquist():
    x = np.linspace(0, 1, 5)[:, None]
    assert lowpass(x, 120.0, 12.0).shape == x.shape  # shorter than the default padding
    np.testing.assert_array_equal(lowpass(x, 20.0, 12.0), x)  # cut-off above Nyquist: no-op


def test_resample_motion_shapes_and_identity_rate():
    n = 40
    rp = np.random.default_rng(2).normal(size=(n, 3))
    rq = np.tile([1.0, 0, 0, 0], (n, 1))
    lq = np.tile([1.0, 0, 0, 0], (n, 23, 1))
    a, b, c = resample_motion(rp, rq, lq, 24.0, 50.0, 12.0)
    m = resampled_frame_count(n, 24.0, 50.0)
    assert a.shape == (m, 3) and b.shape == (m, 4) and c.shape == (m, 23, 4)
    a, _, _ = resample_motion(rp, rq, lq, 50.0, 50.0, 12.0)
    np.testing.assert_array_equal(a, rp)
