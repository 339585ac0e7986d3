"""Synthesis metrics of the DLow protocol (paper section 4.3, Table 5; docs/synthesis.md).

Every function reads only the pose columns 0..41 of its arrays (the 14 pelvis-relative joints
of physmotion.synthesis.windows, metres); the pelvis-velocity columns 42..44 of a 45-column
window are ignored. A pose is the flattened 42-vector; the distance between two poses is its
Euclidean norm, in metres:

* ``apd``: mean distance between the K sampled futures of one history over all K (K - 1) / 2
  pairs, each future flattened to one F * 42 vector (diversity; 0 for one sample);
* ``ade`` / ``fde``: the best of K samples (the least) of the mean over future frames / of the
  last future frame of the per-frame pose distance to the ground truth;
* ``mmade`` / ``mmfde``: the same against each future of the multimodal ground truth, the
  futures of every window whose last history pose is closer than ``threshold`` (0.5) to its
  own (itself included), averaged over those futures.

``evaluate_samples`` takes the mean of each over the windows.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist, pdist

from physmotion.synthesis.windows import FEATURE_DIM, FUTURE, POSE_DIMS

MULTIMODAL_THRESHOLD = 0.5
"""Pose distance (m, flattened 42-vector) under which two histories' last poses count as
alike (DLow's Human3.6M threshold)."""
METRIC_NAMES: tuple[str, ...] = ("apd", "ade", "fde", "mmade", "mmfde")
_BLOCK = 64
"""Targets compared at once in ``_best_of_k`` (bounds the (K, block, F, 42) differences)."""


def pose_columns(x: np.ndarray) -> np.ndarray:
    """The pose columns 0..41 of (..., 42) or (..., 45) arrays, as float64."""
    a = np.asarray(x, dtype=np.float64)
    if a.shape[-1] not in (POSE_DIMS, FEATURE_DIM):
        raise ValueError(f"last dimension {a.shape[-1]}, expected {POSE_DIMS} or {FEATURE_DIM}")
    return a[..., :POSE_DIMS]


def apd(samples: np.ndarray) -> float:
    """Average pairwise distance (m) of (K, F, D) sampled futures, each flattened to F * 42."""
    s = pose_columns(samples)
    if s.ndim != 3:
        raise ValueError(f"samples {s.shape}, expected (K, F, D)")
    if len(s) < 2:
        return 0.0
    return float(pdist(s.reshape(len(s), -1)).mean())


def _best_of_k(samples: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per target future of (M, F, 42): the least over the (K, F, 42) samples of the mean
    per-frame pose distance, and of the last frame's; ((M,), (M,)) in metres."""
    ade, fde = [], []
    for i in range(0, len(targets), _BLOCK):
        diff = samples[:, None] - targets[None, i : i + _BLOCK]  # (K, m, F, 42)
        dist = np.linalg.norm(diff, axis=-1)  # (K, m, F) pose distance per frame
        ade.append(dist.mean(axis=2).min(axis=0))
        fde.append(dist[:, :, -1].min(axis=0))
    return np.concatenate(ade), np.concatenate(fde)


def _check_future(samples: np.ndarray, future: np.ndarray) -> None:
    if samples.ndim != 3 or future.shape[-2:] != samples.shape[1:]:
        raise ValueError(
            f"samples {samples.shape} (K, F, D) do not match the future {future.shape}"
        )


def ade(samples: np.ndarray, gt_future: np.ndarray) -> float:
    """Best-of-K average displacement error (m): min over samples of the mean over frames of
    ||y^_t - y_t|| ((K, F, D) samples, (F, D) ground truth)."""
    s, g = pose_columns(samples), pose_columns(gt_future)
    _check_future(s, g)
    return float(_best_of_k(s, g[None])[0][0])


def fde(samples: np.ndarray, gt_future: np.ndarray) -> float:
    """Best-of-K final displacement error (m): min over samples of ||y^_F - y_F||."""
    s, g = pose_columns(samples), pose_columns(gt_future)
    _check_future(s, g)
    return float(_best_of_k(s, g[None])[1][0])


def mmade(samples: np.ndarray, gt_futures: np.ndarray) -> float:
    """Multimodal ADE (m): ``ade`` against each of the (M, F, D) multimodal ground-truth
    futures, averaged over them."""
    s, g = pose_columns(samples), pose_columns(gt_futures)
    _check_future(s, g)
    return float(_best_of_k(s, g)[0].mean())


def mmfde(samples: np.ndarray, gt_futures: np.ndarray) -> float:
    """Multimodal FDE (m): ``fde`` against each multimodal ground-truth future, averaged."""
    s, g = pose_columns(samples), pose_columns(gt_futures)
    _check_future(s, g)
    return float(_best_of_k(s, g)[1].mean())


def multimodal_indices(
    last_poses: np.ndarray, threshold: float = MULTIMODAL_THRESHOLD
) -> list[np.ndarray]:
    """Per window of (N, D) last history poses, the indices of the windows (itself included)
    whose last history pose is closer than ``threshold`` (m, flattened 42-vector)."""
    p = pose_columns(last_poses)
    if p.ndim != 2:
        raise ValueError(f"last poses {p.shape}, expected (N, D)")
    out: list[np.ndarray] = []
    for i in range(0, len(p), 1024):  # row blocks: an (N, N) matrix would not fit for large N
        close = cdist(p[i : i + 1024], p) < threshold
        out += [np.flatnonzero(row) for row in close]
    return out


def multimodal_ground_truth(
    last_poses: np.ndarray, futures: np.ndarray, threshold: float = MULTIMODAL_THRESHOLD
) -> list[np.ndarray]:
    """Per window, the (M_i, F, D) futures of the windows ``multimodal_indices`` picks."""
    f = np.asarray(futures)
    if len(f) != len(last_poses):
        raise ValueError(f"{len(last_poses)} last poses but {len(f)} futures")
    return [f[idx] for idx in multimodal_indices(last_poses, threshold)]


def evaluate_samples(
    samples: np.ndarray, val_windows: np.ndarray, threshold: float = MULTIMODAL_THRESHOLD
) -> dict[str, float | int]:
    """Means over windows of every metric of (N, K, F, D) sampled futures against the (N,
    H + F, D) ground-truth val windows they continue (H = the windows' length minus F).

    Returns ``apd ade fde mmade mmfde`` (m), ``windows`` N, ``samples`` K and
    ``multimodal_futures`` (the mean number of multimodal ground-truth futures per window).
    """
    s, w = pose_columns(samples), pose_columns(val_windows)
    if s.ndim != 4 or w.ndim != 3 or len(s) != len(w) or len(s) == 0:
        raise ValueError(f"samples {s.shape} (N, K, F, D) and windows {w.shape} (N, H + F, D)")
    frames = s.shape[2]
    history = w.shape[1] - frames
    if history < 1:
        raise ValueError(f"windows of {w.shape[1]} frames have no history before {frames}")
    futures = w[:, history:]
    groups = multimodal_indices(w[:, history - 1], threshold)
    per = np.zeros((len(s), len(METRIC_NAMES)))
    for i, group in enumerate(groups):
        one_ade, one_fde = _best_of_k(s[i], futures[i][None])
        mm_ade, mm_fde = _best_of_k(s[i], futures[group])
        per[i] = (apd(s[i]), one_ade[0], one_fde[0], mm_ade.mean(), mm_fde.mean())
    out: dict[str, float | int] = dict(zip(METRIC_NAMES, per.mean(axis=0).tolist(), strict=True))
    out["windows"] = len(s)
    out["samples"] = int(s.shape[1])
    out["multimodal_futures"] = float(np.mean([len(g) for g in groups]))
    return out


def zero_velocity_baseline(history: np.ndarray, future: int = FUTURE) -> np.ndarray:
    """(N, 1, F, D) futures that hold the last pose of (N, H, D) histories still (velocity
    columns, where present, zero): one sample, so its APD is 0."""
    h = np.asarray(history)
    if h.ndim != 3 or h.shape[1] < 1:
        raise ValueError(f"history {h.shape}, expected (N, H >= 1, D)")
    out = np.repeat(h[:, None, -1:, :], future, axis=2)
    out[..., POSE_DIMS:] = 0.0  # the pelvis stands still
    return out


def zero_velocity_metrics(
    val_windows: np.ndarray, future: int = FUTURE, threshold: float = MULTIMODAL_THRESHOLD
) -> dict[str, float | int]:
    """``evaluate_samples`` of the zero-velocity baseline on (N, H + F, D) val windows."""
    w = np.asarray(val_windows)
    history = w.shape[1] - future
    return evaluate_samples(zero_velocity_baseline(w[:, :history], future), w, threshold)
