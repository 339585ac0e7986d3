"""The seeded random processes of the detection simulator (:mod:`physmotion.keypoints.simulated`).

A sequence generator seeded by the config seed and a stable hash of the chunk name
(:func:`sequence_rng`), stationary AR(1) processes with optional jump innovations
(:func:`ar1_process`), two-state on/off bursts (:func:`burst_mask`) and small helpers
(parent/child mixing of per-joint noise, Gaussian draws that draw nothing at zero size,
random unit vectors, axis-angle rotation matrices).
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
from scipy.signal import lfilter

from physmotion.body import skeleton

_PARENTS = np.array(skeleton.PARENTS)


def sequence_rng(seed: int, name: str) -> np.random.Generator:
    """A generator seeded by the config ``seed`` and a stable hash of a sequence/chunk name."""
    digest = hashlib.sha256(name.encode("utf-8")).digest()
    return np.random.default_rng([int(seed), int.from_bytes(digest[:8], "little")])


def ar1_rho(tau_s: float, fps: float) -> float:
    """Lag-1 autocorrelation ``exp(-dt / tau)`` of an AR(1) process; 0 for tau <= 0 (white)."""
    return math.exp(-1.0 / (fps * tau_s)) if tau_s > 0 else 0.0


def ar1_process(
    rng: np.random.Generator,
    shape: tuple[int, ...],
    sigma: float | np.ndarray,
    tau_s: float,
    fps: float,
    jump_rate_hz: float = 0.0,
    jump_fraction: float = 0.0,
) -> np.ndarray:
    """A stationary AR(1) process along axis 0, ``x_t = rho x_(t-1) + e_t``.

    ``rho = exp(-1 / (fps tau_s))``; the stationary standard deviation is ``sigma`` (which may
    broadcast against the trailing dimensions). The innovations are a mixture: with
    probability ``p = 1 - exp(-jump_rate_hz / fps)`` per element a rare large jump that carries
    ``jump_fraction`` of the innovation variance, otherwise a small Gaussian step: mostly smooth
    with occasional jumps (heavy-tailed increments), as measured for BlazePose. ``x_0`` is drawn
    from the stationary variance, so the process is stationary from frame 0. Draws nothing when
    ``sigma`` is zero; the Gaussian part uses the same draws with or without jumps.
    """
    sigma = np.asarray(sigma, dtype=np.float64)
    if not np.any(sigma > 0) or shape[0] == 0:
        return np.zeros(shape)
    z = rng.standard_normal(shape)
    rho = ar1_rho(tau_s, fps)
    var_innov = 1.0 - rho * rho
    p = 1.0 - math.exp(-jump_rate_hz / fps) if jump_rate_hz > 0 and jump_fraction > 0 else 0.0
    if p > 0:
        small = math.sqrt((1.0 - jump_fraction) * var_innov / (1.0 - p))
        big = math.sqrt(jump_fraction * var_innov / p)
        u = rng.random(shape)
        zj = rng.standard_normal(shape)
        e = np.where(u < p, big * zj, small * z)
    else:
        e = math.sqrt(var_innov) * z
    e[0] = z[0]
    x = lfilter([1.0], [1.0, -rho], e, axis=0) if rho > 0 else e
    return sigma * x


def burst_mask(
    rng: np.random.Generator, n_frames: int, n_channels: int, mean_on: float, mean_off: float
) -> tuple[np.ndarray, np.ndarray]:
    """Alternating on/off episodes per channel (a two-state renewal process), vectorised.

    Episode lengths are geometric: "on" with mean ``mean_on`` frames (at least 1), "off" with
    mean ``mean_off`` frames; the first state is drawn with the stationary on-probability.

    Returns:
        mask (T, C) bool and episode (T, C) int: a running index of the on-episode (unique over
        all channels), -1 where off.
    """
    mask = np.zeros((n_frames, n_channels), dtype=bool)
    episode = np.full((n_frames, n_channels), -1, dtype=np.int64)
    if mean_on <= 0 or n_frames == 0:
        return mask, episode
    mean_on = max(1.0, float(mean_on))
    mean_off = max(0.0, float(mean_off))
    p_on = mean_on / (mean_on + mean_off)
    cycles = math.ceil(1.5 * n_frames / (mean_on + mean_off)) + 8
    next_id = 0
    for c in range(n_channels):
        while True:
            on = rng.geometric(1.0 / mean_on, size=cycles)
            off = rng.geometric(1.0 / (mean_off + 1.0), size=cycles) - 1
            if rng.random() < p_on:  # start inside an episode
                off[0] = 0
            lengths = np.stack([off, on], axis=1).ravel()
            if lengths.sum() >= n_frames:
                break
            cycles *= 2
        ids = np.stack([np.full(cycles, -1), next_id + np.arange(cycles)], axis=1).ravel()
        episode[:, c] = np.repeat(ids, lengths)[:n_frames]
        next_id += cycles
    mask = episode >= 0
    return mask, episode


def _adjacent_mix(noise: np.ndarray, corr: float) -> np.ndarray:
    """Mix each joint's noise (axis 1) with its parent's: correlation ``corr``, same variance."""
    if corr <= 0:
        return noise
    k = (1.0 - math.sqrt(1.0 - 4.0 * corr * corr)) / (2.0 * corr)
    out = noise.copy()
    out[:, 1:] = (noise[:, 1:] + k * noise[:, _PARENTS[1:]]) / math.sqrt(1.0 + k * k)
    return out


def _normal(rng: np.random.Generator, shape: tuple[int, ...], sigma: float) -> np.ndarray:
    """``sigma`` times standard normal draws; zeros (and no draws) when ``sigma`` is 0."""
    return sigma * rng.standard_normal(shape) if sigma > 0 else np.zeros(shape)


def _random_unit(rng: np.random.Generator, shape: tuple[int, ...], dim: int) -> np.ndarray:
    v = rng.standard_normal((*shape, dim))
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _rotvec_matrix(rotvec: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix of an axis-angle vector (Rodrigues)."""
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-12:
        return np.eye(3)
    k = rotvec / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * (kx @ kx)
