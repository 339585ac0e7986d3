"""Whole-body left/right flips of a monocular detector: found by temporal consistency, repaired.

BlazePose (and other per-frame detectors) sometimes takes a person facing the camera for one
facing away, for whole stretches and at full confidence: every left/right keypoint pair swaps
labels in the image, and the 3D pose is the true one mirrored in depth (measured on the
Pose2Sim views: 32 of 100 frames of cam02, with visibility 0.97). The keypoints stay where the
limbs are; only the labels swap, in the image and in 3D (against the triangulated views, the 3D
limb keypoints of the flipped frames of cam02 are 144 mm off with the labels swapped back, 536
mm as detected, 282 mm if also mirrored in depth). Nothing in one frame tells the two readings
apart (each is a valid body); across frames the wrong one jumps: at the start and end of a
flipped stretch the labelled 2D keypoints jump by the hip width and the 3D shoulder line turns
by close to 180 degrees between two frames.

:func:`detect_flips` labels each frame *kept* or *flipped* by a two-state Viterbi pass: the
cost of a path is, between consecutive frames, the mean robust (Geman-McClure) 2D displacement
of the limb keypoints in units of the person's height plus the change of the 3D facing
direction (in half-turns), plus ``flip_cost`` per flipped frame. The minimum-cost path is
global over the clip, so a flip of any length is found as long as its boundaries are sharper
than the motion. The reading that covers most frames is taken to be the right one.
:func:`repair_flips` swaps the labels of flipped frames back (2D, 3D and confidence).
"""

from __future__ import annotations

import numpy as np

from physmotion.keypoints.layouts import KeypointLayout

#: The limb keypoints whose motion is compared (present in every registered detector layout).
LIMB_KEYPOINTS: tuple[str, ...] = tuple(
    f"{side}_{part}"
    for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")
    for side in ("left", "right")
)


def _candidates(
    image: np.ndarray, world: np.ndarray, layout: KeypointLayout
) -> tuple[np.ndarray, np.ndarray]:
    """Both readings of every frame (as labelled, labels swapped): (T, 2, K, 2) image and
    (T, 2, K, 3) world keypoints."""
    mirror = np.array(layout.mirror)
    return (
        np.stack([image, image[:, mirror]], axis=1),
        np.stack([world, world[:, mirror]], axis=1),
    )


def _facing(world: np.ndarray, layout: KeypointLayout) -> np.ndarray:
    """(...,) the shoulder line's direction in the camera's x-z plane (radians)."""
    line = (
        world[..., layout.index("left_shoulder"), :] - world[..., layout.index("right_shoulder"), :]
    )
    return np.arctan2(line[..., 2], line[..., 0])


def detect_flips(
    image: np.ndarray,
    world: np.ndarray,
    layout: KeypointLayout,
    flip_cost: float = 0.05,
    facing_weight: float = 1.0,
    robust_scale: float = 0.05,
) -> np.ndarray:
    """(T,) bool: the frames whose left/right labels are swapped.

    Args:
        image: (T, K, 2) image keypoints (px), NaN where missing.
        world: (T, K, 3) 3D keypoints in camera-aligned axes (any origin), NaN where missing.
        layout: the detector's layout.
        flip_cost: cost of one flipped frame (keeps the labels where the evidence is flat).
        facing_weight: weight of the facing-direction change (per half-turn).
        robust_scale: Geman-McClure scale of the 2D displacement, in person heights.
    """
    T = image.shape[0]
    if T == 0:
        return np.zeros(0, dtype=bool)
    limbs = [layout.index(k) for k in LIMB_KEYPOINTS]
    cand2d, cand3d = _candidates(image, world, layout)
    seen = np.isfinite(image[..., 1]).any(axis=1)  # frames with a person
    if seen.any():
        ys = image[seen][..., 1]
        extent = np.nanmax(ys, axis=1) - np.nanmin(ys, axis=1)
        height = float(np.median(extent))
    else:
        height = 1.0
    height = height if np.isfinite(height) and height > 0 else 1.0
    facing = _facing(cand3d, layout)  # (T, 2)
    cost = np.array([0.0, flip_cost])
    back = np.zeros((T, 2), dtype=np.int64)
    for t in range(1, T):
        # [previous reading, current reading, keypoint] displacements
        step = cand2d[t][None, :, limbs] - cand2d[t - 1][:, None, limbs]
        d = np.linalg.norm(step, axis=-1) / height
        rho = d**2 / (d**2 + robust_scale**2)
        ok = np.isfinite(rho)
        # frames next to a missing one cost nothing to move: no evidence either way
        move = np.where(ok, rho, 0.0).sum(-1) / np.maximum(ok.sum(-1), 1)
        turn = np.abs(np.angle(np.exp(1j * (facing[t][None, :] - facing[t - 1][:, None])))) / np.pi
        total = cost[:, None] + np.nan_to_num(move) + facing_weight * np.nan_to_num(turn)
        back[t] = total.argmin(axis=0)
        cost = total.min(axis=0) + np.array([0.0, flip_cost])
    state = np.zeros(T, dtype=np.int64)
    state[-1] = int(cost.argmin())
    for t in range(T - 1, 0, -1):
        state[t - 1] = back[t, state[t]]
    flipped = state.astype(bool)
    if flipped.mean() > 0.5:  # the path is symmetric: the majority reading is the right one
        flipped = ~flipped
    return flipped


def repair_flips(
    image: np.ndarray,
    world: np.ndarray,
    confidence: np.ndarray,
    flipped: np.ndarray,
    layout: KeypointLayout,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Swap back the labels of the ``flipped`` frames (image, world and confidence); other
    frames unchanged. Returns new arrays."""
    mirror = np.array(layout.mirror)
    cand2d, cand3d = _candidates(image, world, layout)
    f = np.asarray(flipped, dtype=bool)
    pick = f.astype(np.int64)
    rows = np.arange(image.shape[0])
    conf = np.where(f[:, None], confidence[:, mirror], confidence)
    return cand2d[rows, pick], cand3d[rows, pick], conf


def find_and_repair_flips(
    image: np.ndarray,
    world: np.ndarray,
    confidence: np.ndarray,
    layout: KeypointLayout,
    repair: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`detect_flips` on the confident keypoints (confidence > 0; the others count as
    missing), then, if ``repair``, :func:`repair_flips`: the keypoints stage's flip repair for
    simulated and precomputed detections (``keypoints.repair_flips``).

    Args:
        image: (T, K, 2) image keypoints (px).
        world: (T, K, 3) 3D keypoints in camera axes (NaN, or all NaN for a 2D-only source: then
            only the 2D motion is compared).
        confidence: (T, K).
        layout: the keypoints' layout.

    Returns:
        image, world, confidence (repaired where ``repair``, else the inputs) and the (T,) bool
        frames found flipped.
    """
    seen = np.asarray(confidence) > 0
    flipped = detect_flips(
        np.where(seen[..., None], image, np.nan), np.where(seen[..., None], world, np.nan), layout
    )
    if repair and flipped.any():
        image, world, confidence = repair_flips(image, world, confidence, flipped, layout)
    return image, world, confidence, flipped
