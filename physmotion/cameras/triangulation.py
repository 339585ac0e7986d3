"""Multi-view triangulation of detector keypoints, with per-view left/right label choice.

Input: V calibrated static cameras (:class:`physmotion.cameras.camera.Camera`; their pinhole
``K``, ``R``, ``t``, the lens plays no part) and per view the keypoints of one person in
*undistorted* pixels (undistort real detections first with
:meth:`physmotion.cameras.camera.Camera.undistort`), NaN where missing, with a
weight per keypoint (the detector's visibility; 0 drops the keypoint from that view).

**Triangulation** (:func:`triangulate_dlt`): the weighted direct linear transform. Per point,
in normalised image coordinates ``x = K^-1 u`` of each view with extrinsics ``[R | t]``, the two
rows ``x P3 - P1`` and ``y P3 - P2`` of every view, times its weight, are stacked and the
homogeneous least-squares solution is the right singular vector of the smallest singular value
(exact on exact data). The algebraic residual of a view is its pixel error times
``depth / focal``, so ``refine_iterations`` re-solves weight each view's rows by
``focal / depth`` of the previous estimate: the minimised quantity is then the weighted squared
*pixel* error, to first order. A point seen (weight > 0, finite) by fewer than two views is NaN.

**Left/right labels** (:func:`triangulate_with_flips`): a monocular detector sometimes swaps
every left/right keypoint pair of a frame (:mod:`physmotion.keypoints.flips`). Per frame, every
combination of *swapped / kept* labels of views 1..V-1 relative to view 0 (2^(V-1)
combinations) is triangulated, and the combination with the lowest weighted mean pixel
reprojection error (over all keypoints and views, on the robust Geman-McClure scale
``robust_scale_px``, so that one bad keypoint cannot outvote a whole swapped view) is kept.
That fixes the labels of the views *relative to each other*; which of the two consistent
readings is the true one is then decided per frame by the **majority**: the reading in which
fewer views are swapped wins, a tie goes to view 0's labels (with 3 views a single view that
flips alone is always caught; two views flipping in the same frame would outvote the third).
``global_labels="first"`` instead trusts view 0's labels in every frame.

The keypoint mirror (``mirror[i]`` = the keypoint that index i holds in a swapped detection) is
the layout's, :attr:`physmotion.keypoints.layouts.KeypointLayout.mirror`.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from physmotion.cameras.camera import Camera, project
from physmotion.errors import InputError

#: Geman-McClure scale (pixels) of the reprojection error that chooses the label combination.
DEFAULT_ROBUST_SCALE_PX = 30.0


@dataclass(frozen=True)
class Triangulation:
    """Result of :func:`triangulate_with_flips`.

    Attributes:
        points: (T, K, 3) world points (NaN where fewer than two views saw the keypoint), in the
            labels of the *true* reading (after the global left/right choice).
        flips: (T, V) True where view v's detection of frame t has its left/right labels swapped
            relative to the chosen reading.
        reprojection_error_px: (T, V) weighted mean over keypoints of each view's pixel
            reprojection error (NaN where the view contributed nothing).
        keypoint_error_px: (T, V, K) pixel reprojection error per keypoint, in the detector's
            own (unrepaired) labels mapped to the chosen reading; NaN where not used.
        views_used: (T, K) number of views that contributed to each point.
    """

    points: np.ndarray
    flips: np.ndarray
    reprojection_error_px: np.ndarray
    keypoint_error_px: np.ndarray
    views_used: np.ndarray


def _extrinsics(cameras: Sequence[Camera]) -> np.ndarray:
    """(V, 3, 4) ``[R | t]`` of each camera."""
    return np.stack([np.hstack([c.R, np.asarray(c.t, dtype=np.float64)[:, None]]) for c in cameras])


def _normalise(pixels: np.ndarray, cameras: Sequence[Camera]) -> np.ndarray:
    """(V, ..., 2) pixels -> normalised image coordinates ``K^-1 [u, v, 1]`` (first two)."""
    out = np.empty_like(pixels, dtype=np.float64)
    for v, cam in enumerate(cameras):
        k_inv = np.linalg.inv(cam.K)
        uv1 = np.concatenate([pixels[v], np.ones((*pixels[v].shape[:-1], 1))], axis=-1)
        xyz = uv1 @ k_inv.T
        out[v] = xyz[..., :2] / xyz[..., 2:3]
    return out


def triangulate_dlt(
    normalised: np.ndarray,
    weights: np.ndarray,
    extrinsics: np.ndarray,
    focal_px: np.ndarray | None = None,
    refine_iterations: int = 2,
) -> np.ndarray:
    """Weighted DLT triangulation of points seen in several views.

    Args:
        normalised: (V, ..., 2) normalised image coordinates (``K^-1 u``), NaN where missing.
        weights: (V, ...) non-negative weights (0 = not seen in that view).
        extrinsics: (V, 3, 4) world-to-camera ``[R | t]``.
        focal_px: (V,) focal lengths, so that the refinement weighs pixel errors (default 1).
        refine_iterations: re-solves with each view's rows weighted by ``focal / depth``.

    Returns:
        (..., 3) world points; NaN where fewer than two views have a positive weight.
    """
    x = np.asarray(normalised, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    P = np.asarray(extrinsics, dtype=np.float64)
    n_views = x.shape[0]
    if w.shape != x.shape[:-1] or P.shape != (n_views, 3, 4):
        raise ValueError(
            f"triangulate_dlt: points {x.shape}, weights {w.shape} and extrinsics {P.shape} "
            "disagree (expected (V, ..., 2), (V, ...), (V, 3, 4))"
        )
    batch = x.shape[1:-1]
    x = x.reshape(n_views, -1, 2)
    w = w.reshape(n_views, -1)
    ok = np.isfinite(x).all(-1) & np.isfinite(w) & (w > 0)
    w = np.where(ok, w, 0.0)
    x = np.where(ok[..., None], x, 0.0)
    f = np.ones(n_views) if focal_px is None else np.asarray(focal_px, dtype=np.float64)
    # rows (V, N, 2, 4): x P3 - P1, y P3 - P2
    rows = x[..., None] * P[:, None, 2:3, :] - P[:, None, :2, :]
    row_w = w * f[:, None]
    enough = ok.sum(axis=0) >= 2
    X = np.full((x.shape[1], 3), np.nan)
    if not enough.any():
        return X.reshape((*batch, 3))
    rows = rows[:, enough]
    for it in range(1 + max(0, refine_iterations)):
        if it > 0:
            homog = np.concatenate([X[enough], np.ones((int(enough.sum()), 1))], axis=-1)
            depth = np.einsum("vj,nj->vn", P[:, 2], homog)
            scale = np.where(depth > 1e-9, 1.0 / np.where(depth > 1e-9, depth, 1.0), 0.0)
            eq_w = row_w[:, enough] * scale
            # a point estimated behind a camera keeps its algebraic weight there
            eq_w = np.where(depth > 1e-9, eq_w, row_w[:, enough])
        else:
            eq_w = row_w[:, enough]
        a = (rows * eq_w[..., None, None]).transpose(1, 0, 2, 3).reshape(-1, 2 * n_views, 4)
        _, _, vt = np.linalg.svd(a)
        h = vt[:, -1]
        with np.errstate(divide="ignore", invalid="ignore"):
            X[enough] = h[:, :3] / h[:, 3:4]
    return X.reshape((*batch, 3))


def triangulate(
    pixels: np.ndarray,
    weights: np.ndarray,
    cameras: Sequence[Camera],
    refine_iterations: int = 2,
) -> np.ndarray:
    """Weighted DLT of (V, ..., 2) undistorted pixels in ``cameras`` -> (..., 3) world points.

    ``weights`` (V, ...) are the per-view confidences (0 = unseen); see :func:`triangulate_dlt`.
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    _check_views(pixels, cameras)
    focal = np.array([c.focal_px for c in cameras])
    return triangulate_dlt(
        _normalise(pixels, cameras), weights, _extrinsics(cameras), focal, refine_iterations
    )


def reprojection_errors(
    points: np.ndarray, pixels: np.ndarray, cameras: Sequence[Camera]
) -> np.ndarray:
    """(V, ...) pixel distance between each view's projection of (..., 3) ``points`` and its
    (V, ..., 2) ``pixels``; NaN where either is missing or the point is behind the camera."""
    out = np.full(pixels.shape[:-1], np.nan)
    for v, cam in enumerate(cameras):
        depth = (np.asarray(points) @ cam.R.T + cam.t)[..., 2]
        with np.errstate(invalid="ignore"):
            err = np.linalg.norm(project(points, cam) - pixels[v], axis=-1)
            out[v] = np.where(depth > 0, err, np.nan)
    return out


def _check_views(pixels: np.ndarray, cameras: Sequence[Camera]) -> None:
    if len(cameras) < 2:
        raise InputError(f"triangulation needs at least 2 calibrated views, got {len(cameras)}")
    if pixels.shape[0] != len(cameras) or pixels.shape[-1] != 2:
        raise InputError(
            f"triangulation: keypoints of shape {pixels.shape} for {len(cameras)} cameras "
            "(expected (V, T, K, 2), one detection array per calibrated view)"
        )


def _weighted_mean(
    values: np.ndarray, weights: np.ndarray, axis: int | tuple[int, ...]
) -> np.ndarray:
    """Weighted mean over ``axis`` ignoring NaN values; NaN where no weight."""
    ok = np.isfinite(values) & (weights > 0)
    wsum = np.where(ok, weights, 0.0).sum(axis=axis)
    total = np.where(ok, values * weights, 0.0).sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(wsum > 0, total / np.where(wsum > 0, wsum, 1.0), np.nan)


def _check_flip_inputs(
    pixels: np.ndarray,
    weights: np.ndarray,
    cameras: Sequence[Camera],
    mirror: Sequence[int],
    global_labels: str,
) -> np.ndarray:
    """``InputError`` for inputs :func:`triangulate_with_flips` cannot use; the mirror as an
    index array."""
    _check_views(pixels, cameras)
    n_kp = pixels.shape[2]
    if weights.shape != pixels.shape[:3]:
        raise InputError(
            f"triangulation: confidences of shape {weights.shape} for keypoints of shape "
            f"{pixels.shape} (expected (V, T, K))"
        )
    mirror = np.asarray(mirror, dtype=np.int64)
    if mirror.shape != (n_kp,) or sorted(mirror.tolist()) != list(range(n_kp)):
        raise InputError(f"triangulation: mirror must be a permutation of {n_kp} keypoints")
    if global_labels not in ("majority", "first"):
        raise InputError(
            f"triangulation: global_labels must be 'majority' or 'first', got {global_labels!r}"
        )
    return mirror


def _best_relative_labels(
    pixels: np.ndarray,
    weights: np.ndarray,
    cameras: Sequence[Camera],
    mirror: np.ndarray,
    robust_scale_px: float,
    refine_iterations: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per frame, the combination of views swapped relative to view 0 whose triangulation has
    the least robust reprojection cost: ``(relative (T, V) bool, points (T, K, 3), errors
    (T, V, K) px, weights used (T, V, K))``, in view 0's labels."""
    n_views, n_frames = pixels.shape[:2]
    focal = np.array([c.focal_px for c in cameras])
    extr = _extrinsics(cameras)
    normalised = _normalise(pixels, cameras)
    swapped_px = pixels[:, :, mirror]
    swapped_norm = normalised[:, :, mirror]
    swapped_w = weights[:, :, mirror]

    combos = [(False, *c) for c in itertools.product((False, True), repeat=n_views - 1)]
    best_cost = np.full(n_frames, np.inf)
    best = np.zeros(n_frames, dtype=np.int64)
    results = []
    for ci, combo in enumerate(combos):
        sel = np.array(combo)[:, None, None]
        px = np.where(sel[..., None], swapped_px, pixels)
        nm = np.where(sel[..., None], swapped_norm, normalised)
        wt = np.where(sel, swapped_w, weights)
        X = triangulate_dlt(nm, wt, extr, focal, refine_iterations)
        err = reprojection_errors(X, px, cameras)  # (V, T, K)
        rho = err**2 / (err**2 + robust_scale_px**2)
        cost = _weighted_mean(rho.transpose(1, 0, 2), wt.transpose(1, 0, 2), axis=(1, 2))  # (T,)
        cost = np.where(np.isfinite(cost), cost, np.inf)
        better = cost < best_cost - 1e-12
        best = np.where(better, ci, best)
        best_cost = np.where(better, cost, best_cost)
        results.append((X, err, wt))

    frames = np.arange(n_frames)
    relative = np.array(combos)[best]  # (T, V) swapped relative to view 0
    points = np.stack([results[ci][0][t] for t, ci in zip(frames, best, strict=True)])
    errors = np.stack([results[ci][1][:, t] for t, ci in zip(frames, best, strict=True)])
    used_w = np.stack([results[ci][2][:, t] for t, ci in zip(frames, best, strict=True)])
    return relative, points, errors, used_w


def triangulate_with_flips(
    pixels: np.ndarray,
    weights: np.ndarray,
    cameras: Sequence[Camera],
    mirror: Sequence[int],
    global_labels: str = "majority",
    robust_scale_px: float = DEFAULT_ROBUST_SCALE_PX,
    refine_iterations: int = 2,
) -> Triangulation:
    """Triangulate a person seen in V views, choosing each view's left/right labels per frame.

    Args:
        pixels: (V, T, K, 2) undistorted pixel keypoints per view, in the detector's labels.
        weights: (V, T, K) confidences (0 = unseen).
        cameras: the V calibrated cameras (world to camera, pinhole ``K``).
        mirror: (K,) the layout's left/right mirror permutation.
        global_labels: ``"majority"`` (per frame, the reading in which fewer views are swapped;
            ties go to view 0) or ``"first"`` (view 0's labels are right).
        robust_scale_px: Geman-McClure scale of the error that ranks label combinations.
        refine_iterations: see :func:`triangulate_dlt`.

    Returns:
        a :class:`Triangulation`.
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    mirror = _check_flip_inputs(pixels, weights, cameras, mirror, global_labels)
    n_views, n_frames = pixels.shape[:2]
    weights = np.where(np.isfinite(pixels).all(-1), np.nan_to_num(weights), 0.0)
    relative, points, errors, used_w = _best_relative_labels(
        pixels, weights, cameras, mirror, robust_scale_px, refine_iterations
    )

    if global_labels == "majority":
        # The other reading swaps every view: take it where it swaps fewer views.
        n_swapped = relative.sum(axis=1)
        take_other = n_swapped > n_views - n_swapped
    else:
        take_other = np.zeros(n_frames, dtype=bool)
    flips = relative ^ take_other[:, None]
    points = np.where(take_other[:, None, None], points[:, mirror], points)
    errors = np.where(take_other[:, None, None], errors[:, :, mirror], errors)
    used_w = np.where(take_other[:, None, None], used_w[:, :, mirror], used_w)
    errors = np.where(used_w > 0, errors, np.nan)
    per_view = _weighted_mean(errors, used_w, axis=2)  # (T, V)
    views_used = (used_w > 0).sum(axis=1)
    return Triangulation(
        points=points,
        flips=flips,
        reprojection_error_px=per_view,
        keypoint_error_px=errors,
        views_used=views_used,
    )
