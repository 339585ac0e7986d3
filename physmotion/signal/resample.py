"""Resampling motion to the working frame rate with C2-continuous interpolation (SPEC.md).

Positions and sign-continuous quaternions are interpolated with cubic splines (C2: continuous
accelerations; piecewise-linear or slerp upsampling from 24 or 12 fps would make accelerations
that are zero between source frames and spike at them, which corrupts the dynamics), and
quaternions are renormalised afterwards. When the source rate is higher than the target rate
(CMU's 120 Hz -> 50 fps), a zero-phase Butterworth low-pass (``ingest.source_lowpass_hz``,
default 12 Hz) is applied first, so nothing above the target Nyquist rate aliases.

The target grid is ``t_k = k / dst_fps`` for every ``k >= 0`` with ``t_k`` within the source
span ``[0, (n_src - 1) / src_fps]``: no extrapolation. :func:`resampled_frame_count` gives its
length; the workflow DAG uses it to know chunk counts from file headers alone.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import butter, sosfiltfilt

# A grid time may exceed the source span by this much (seconds) before it is dropped: BVH
# frame times are rounded to about 1e-7 s.
_TIME_TOLERANCE = 1e-6
LOWPASS_ORDER = 4


def resampled_frame_count(n_src: int, src_fps: float, dst_fps: float) -> int:
    """Number of frames on the grid ``k / dst_fps`` within ``[0, (n_src - 1) / src_fps]``."""
    if n_src < 1:
        return 0
    duration = (n_src - 1) / float(src_fps)
    return math.floor((duration + _TIME_TOLERANCE) * float(dst_fps)) + 1


def resample_times(n_src: int, src_fps: float, dst_fps: float) -> np.ndarray:
    """(T,) target sample times in seconds (source frame 0 at t = 0)."""
    return np.arange(resampled_frame_count(n_src, src_fps, dst_fps)) / float(dst_fps)


def lowpass(x: np.ndarray, fps: float, cutoff_hz: float, order: int = LOWPASS_ORDER) -> np.ndarray:
    """Zero-phase Butterworth low-pass of ``x`` along axis 0 (time).

    Signals too short for the default padding get the longest padding they allow; a cut-off at
    or above the Nyquist rate returns ``x`` unchanged.
    """
    x = np.asarray(x, dtype=np.float64)
    if cutoff_hz >= 0.5 * fps or x.shape[0] < 2:
        return x.copy()
    sos = butter(order, cutoff_hz, btype="low", fs=fps, output="sos")
    padlen = min(3 * (2 * len(sos) + 1), x.shape[0] - 1)
    return sosfiltfilt(sos, x, axis=0, padlen=padlen)


def needs_lowpass(src_fps: float, dst_fps: float, lowpass_hz: float | None) -> bool:
    """Whether resampling from ``src_fps`` to ``dst_fps`` low-passes first."""
    return lowpass_hz is not None and lowpass_hz > 0 and src_fps > dst_fps * (1 + 1e-9)


def resample_signal(
    x: np.ndarray, src_fps: float, dst_fps: float, lowpass_hz: float | None = None
) -> np.ndarray:
    """Resample ``x`` (N, ...) from ``src_fps`` to ``dst_fps`` along axis 0 with a cubic spline.

    ``lowpass_hz`` is applied (zero-phase) only when the source rate is the higher one.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    if n < 2:
        raise ValueError(f"resampling needs at least 2 samples, got {n}")
    if needs_lowpass(src_fps, dst_fps, lowpass_hz):
        assert lowpass_hz is not None
        x = lowpass(x, src_fps, lowpass_hz)
    t_src = np.arange(n) / float(src_fps)
    t_dst = resample_times(n, src_fps, dst_fps)
    t_dst = np.minimum(t_dst, t_src[-1])  # within the tolerance: clamp instead of extrapolating
    if src_fps == dst_fps:
        return x[: len(t_dst)].copy()
    spline = CubicSpline(t_src, x, axis=0, bc_type="not-a-knot")
    return spline(t_dst)


def make_quaternions_continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs along axis 0 so consecutive quaternions have a non-negative dot product."""
    q = np.asarray(q, dtype=np.float64).copy()
    if q.shape[0] < 2:
        return q
    # Each sign flip changes the sign of every later product: a running product of the flips.
    dots = (q[1:] * q[:-1]).sum(-1)
    signs = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    q[1:] *= signs[..., None]
    return q


def resample_quaternions(
    q: np.ndarray, src_fps: float, dst_fps: float, lowpass_hz: float | None = None
) -> np.ndarray:
    """Resample unit quaternions (N, ..., 4): sign-continuous, filtered, splined, renormalised."""
    q = make_quaternions_continuous(q)
    out = resample_signal(q, src_fps, dst_fps, lowpass_hz)
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    return out


def resample_motion(
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    local_quat: np.ndarray,
    src_fps: float,
    dst_fps: float,
    lowpass_hz: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample a motion given as root position (N, 3), root rotation (N, 4) and local joint
    rotations (N, J, 4); joint positions follow by forward kinematics afterwards."""
    return (
        resample_signal(root_pos, src_fps, dst_fps, lowpass_hz),
        resample_quaternions(root_quat, src_fps, dst_fps, lowpass_hz),
        resample_quaternions(local_quat, src_fps, dst_fps, lowpass_hz),
    )


def resample_linear(values: np.ndarray, src_times: np.ndarray, dst_times: np.ndarray) -> np.ndarray:
    """Linear interpolation of (N, ...) ``values`` sampled at increasing ``src_times`` onto
    ``dst_times`` (clamped to the source span; no extrapolation). A NaN in either neighbour
    gives NaN, except at a time that falls on a source sample, which takes that sample. For
    noisy detections, where the cubic spline of :func:`resample_signal` would overshoot."""
    values = np.asarray(values, dtype=np.float64)
    idx = np.clip(np.searchsorted(src_times, dst_times, side="right") - 1, 0, len(src_times) - 1)
    nxt = np.minimum(idx + 1, len(src_times) - 1)
    span = np.where(nxt > idx, src_times[nxt] - src_times[idx], 1.0)
    w = np.clip((dst_times - src_times[idx]) / span, 0.0, 1.0)
    w = w.reshape((-1,) + (1,) * (values.ndim - 1))
    exact = w == 0.0  # on a source frame: its value alone (a NaN neighbour does not matter)
    mixed = (1.0 - w) * values[idx] + w * values[nxt]
    return np.where(exact, values[idx], mixed)
