"""The camera's pose relative to the floor, from one person's monocular detections alone.

For a video with intrinsics ``K`` but no extrinsics, :func:`estimate_camera_pose` finds the
floor in camera coordinates (the world's up direction ``n`` and the camera's height ``h``
above the floor) and returns a :class:`~physmotion.cameras.camera.Camera` with a world frame that
follows SPEC.md: z up, metres, floor at z = 0.

**World frame chosen** (everything but the floor is arbitrary for a single camera, so it is
fixed by rule): the origin is the floor point straight below the camera centre (the camera sits
at ``(0, 0, h)``); world +x is the camera's x axis (image right) projected on the floor; world
+z is up; world +y = z x x is then the viewing direction projected on the floor. (A camera
rolled 90 degrees, whose x axis is vertical, takes its optical axis projected on the floor as
+y instead.) So ``R = [x_w | y_w | n]`` (columns: world axes in camera coordinates) and
``t = -h n``.

**Inputs**: our 24 canonical joints (:func:`physmotion.keypoints.layouts.to_canonical`), with the
2D in
*undistorted* pixels, the 3D root-relative (pelvis at 0) in metres in camera-aligned axes (x
right, y down, z away from the camera), left/right flips already repaired
(:mod:`physmotion.keypoints.flips`).

**Method**:

1. Per frame, the pelvis's camera-frame position: the confidence-weighted linear least squares
   of the reprojection of the 3D keypoints (:func:`physmotion.body.ik.solve_root_translation`).
   Joints in the camera frame: ``P = keypoints3d + t_c``. The metric scale is the detector's
   3D scale: a body the detector makes 5% small puts the floor (and the camera height) 5% low.
2. *Floor candidates*: each confident foot joint (ankles, balls of the feet) moved down by its
   height above the sole of a flat foot on our body (``FOOT_CLEARANCE_M``: ankle 8.1 cm, ball
   2.5 cm, from :mod:`physmotion.body.contacts`' foot box), so that the plane is the floor under the
   soles, not the plane of the lowest joints (SPEC.md "Units and frames").
3. *Support points* of a frame, for the current up direction ``n``: its candidates within
   ``stance_margin_m`` of its lowest one, if the foot moves slower than ``stance_speed_mps``
   (the 2D speed in the image, in metres at the pelvis's depth: the 3D depth is far noisier
   than the 2D); a frame whose low candidates all move keeps its lowest one.
4. *Plane term*: ``sum_i w_i (n . P_i + h)^2 / sigma_i^2`` over the support points, with a
   fixed noise model of the detector: ``sigma_i^2 = point_noise_m^2 + (depth_noise_fraction
   * depth_i * |n . ray_i|)^2`` (a monocular root depth is uncertain by a few per cent, and a
   depth error moves a point along its viewing ray), and robust Tukey weights ``w_i`` at
   ``robust_k sigma_i`` from the previous plane's residuals. The noise model is fixed on
   purpose: a scale estimated from the residuals collapses, because a plane through the
   camera that contains the viewing rays of the feet fits depth-only errors perfectly.
5. *Balance prior*: a person standing or walking keeps the centre of mass above the support on
   average, so the vector ``b_t`` from the mid-foot (halfway between ankle and ball) of the
   support feet to the centre of mass (a joint-only proxy: the body model's masses on the
   template body, :func:`physmotion.body.mass.joints_center_of_mass`) points up, per frame
   within a few degrees. It adds ``sum_t |n x b_t|^2 / balance_sigma_rad^2``: one independent
   measurement of ``n`` per frame. Both terms are quadratic forms in ``n`` once ``h`` is
   eliminated (``h = -n . weighted mean``): the minimiser is the eigenvector of the smallest
   eigenvalue of a 3x3 matrix.

   Which term decides the tilt depends on the motion: a person who stays in one place gives
   the plane no leverage (the support points span a few decimetres, with depth errors of a
   decimetre), so the prior decides; a person who walks about spreads the support points over
   metres, and the plane decides across the directions of travel. A straight walk constrains
   only the tilt along it. Exact input (synthetic tests) should say so with small
   ``point_noise_m`` and ``depth_noise_fraction = 0``; with the defaults the prior's few
   degrees of bias (the centre of mass is not exactly above the mid-foot) leak in by a
   fraction of a degree.
6. Steps 3-5 repeat, from ``n`` = the mean balance vector over both feet, until ``n`` moves
   less than 1e-9 rad (or 1e-6 rad with an unchanged support set) or ``max_iterations``.

The height error is about the horizontal distance to the person times the tilt error (5 cm
per degree at 3 m), so the tilt is what matters; and the metric scale is the detector's: a body
the detector makes 5% small puts the camera 5% low. On the three Pose2Sim views (BlazePose,
100 frames of a person balancing on a treadmill) the errors against the scene calibration are
+7.7 / -6.5 / -37.5 cm in height, +2.1 / +0.2 / -4.9 degrees in pitch and -0.7 / +0.1 / -6.6
degrees in roll (cam03: BlazePose's 3D body leans 6 degrees sideways in that view).

**Diagnostics** (the second return value): ``camera_height_m``, ``pitch_deg`` (the optical
axis below the horizontal, positive looking down), ``roll_deg`` (see :func:`camera_tilt`),
``frames_used`` (frames with a support point of positive weight), ``points_used``,
``plane_rms_m`` (weighted RMS residual), ``balance_tilt_deg`` (the mean balance vector's
angle to the estimated up), ``plane_only_tilt_deg`` (the plane term's own minimiser's angle to
it: large where the plane has no leverage), ``root_valid_frames``, ``iterations``,
``up_camera`` (n in camera coordinates, as a list).
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import numpy as np
import torch

from physmotion.body import contacts, skeleton
from physmotion.body import mass as body
from physmotion.body.ik import solve_root_translation
from physmotion.cameras.camera import Camera
from physmotion.errors import InputError

_J = {name: i for i, name in enumerate(skeleton.JOINT_NAMES)}
#: Foot joints that give floor candidates: left/right ankle and ball of the foot.
FOOT_JOINTS: tuple[int, ...] = (
    _J["left_ankle"],
    _J["right_ankle"],
    _J["left_foot"],
    _J["right_foot"],
)


def _foot_clearances() -> tuple[float, float]:
    """Heights (m) of the ankle and of the ball of the foot above the sole of a flat foot on
    the template body: the foot box of physmotion.body.contacts hangs ``-BOX_Z[0] L`` below the
    ankle, and the ball sits ``L * dir_z`` below it (``L`` the foot bone)."""
    foot_bone = _J["left_foot"] - 1
    length = float(skeleton.TEMPLATE_BONE_LENGTHS[foot_bone])
    sole = -contacts.BOX_Z[0] * length
    ball_drop = -float(skeleton.REST_DIRECTIONS[foot_bone][2]) * length
    return sole, sole - ball_drop


_ANKLE_CLEARANCE, _BALL_CLEARANCE = _foot_clearances()
#: Height above the floor of each of ``FOOT_JOINTS`` in flat-foot stance (metres).
FOOT_CLEARANCE_M: tuple[float, ...] = (
    _ANKLE_CLEARANCE,
    _ANKLE_CLEARANCE,
    _BALL_CLEARANCE,
    _BALL_CLEARANCE,
)

#: Options of :func:`estimate_camera_pose`. The noise model (``point_noise_m``,
#: ``depth_noise_fraction``, ``balance_sigma_rad``) describes a BlazePose-class detector:
#: about 10 px of 2D error, monocular root depths off by 2-4% (measured against the
#: triangulation of the Pose2Sim views: 8-13 cm at 3.5-4.5 m), the 3D body's tilt 5-7 degrees.
DEFAULTS: dict[str, float] = {
    "min_confidence": 0.3,
    "stance_margin_m": 0.03,
    "stance_speed_mps": 0.3,
    "robust_k": 3.0,
    "point_noise_m": 0.03,
    "depth_noise_fraction": 0.03,
    "balance_sigma_rad": 0.1,
    "max_iterations": 20,
}


@functools.cache
def _template_body() -> body.BodyParams:
    """The body model of the template skeleton (float64), the proxy's masses and fractions."""
    return body.body_params(torch.as_tensor(skeleton.TEMPLATE_BONE_LENGTHS, dtype=torch.float64))


def centre_of_mass_proxy(joints: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """(T, 3) an approximate centre of mass from (T, 24, 3) joints: the body model's
    joints-only form (``physmotion.body.mass.joints_center_of_mass``) on the template body; a
    body with a missing (NaN or zero-confidence) end joint is left out (masses renormalised).
    NaN where no body is usable."""
    joints = np.asarray(joints, dtype=np.float64)
    seen = np.isfinite(joints).all(-1) & (np.asarray(confidence) > 0)
    return body.joints_center_of_mass(joints, _template_body(), seen)


def camera_tilt(up_camera: np.ndarray) -> tuple[float, float]:
    """``(pitch_deg, roll_deg)`` of a camera from the world's up direction in its coordinates.

    pitch: the optical axis's angle below the horizontal (positive = looking down),
    ``asin(-n_z)``. roll: the angle about the optical axis from the image's up (-y) to the
    world's up projected on the image plane, ``atan2(n_x, -n_y)``, positive where the world's
    up leans to the image's right (+x).
    """
    n = np.asarray(up_camera, dtype=np.float64)
    n = n / np.linalg.norm(n)
    pitch = math.degrees(math.asin(float(np.clip(-n[2], -1.0, 1.0))))
    roll = math.degrees(math.atan2(float(n[0]), float(-n[1])))
    return pitch, roll


def camera_from_floor(
    up_camera: np.ndarray, height_m: float, K: np.ndarray, image_size: tuple[int, int]
) -> Camera:
    """The camera of the world frame described in the module docstring: z up along
    ``up_camera`` (camera coordinates), the floor at z = 0 ``height_m`` below the camera, the
    camera above the origin, world x = the camera's x projected on the floor."""
    n = np.asarray(up_camera, dtype=np.float64)
    n = n / np.linalg.norm(n)
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(x) < 1e-6:  # camera x vertical: the optical axis gives world +y
        y = np.array([0.0, 0.0, 1.0]) - n[2] * n
        y /= np.linalg.norm(y)
        x = np.cross(y, n)
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    R = np.stack([x, y, n], axis=1)
    w, h = (int(s) for s in image_size)
    return Camera(K=np.asarray(K, dtype=np.float64), R=R, t=-float(height_m) * n, image_size=(w, h))


def _check_inputs(
    keypoints2d: np.ndarray, keypoints3d: np.ndarray, confidence: np.ndarray, K: np.ndarray
) -> None:
    T = keypoints2d.shape[0]
    J = skeleton.NUM_JOINTS
    expected = {"keypoints2d": (T, J, 2), "keypoints3d": (T, J, 3), "confidence": (T, J)}
    got = {"keypoints2d": keypoints2d, "keypoints3d": keypoints3d, "confidence": confidence}
    for name, shape in expected.items():
        if got[name].shape != shape:
            raise InputError(
                f"ground plane: `{name}` has shape {got[name].shape}, expected {shape} (our 24 "
                "canonical joints: map detector keypoints with "
                "physmotion.keypoints.layouts.to_canonical)"
            )
    if K.shape != (3, 3):
        raise InputError(f"ground plane: `K` has shape {K.shape}, expected (3, 3)")
    if T < 2:
        raise InputError(f"ground plane: {T} frame(s); at least 2 are needed")


def _support(
    candidates: np.ndarray, cand_ok: np.ndarray, speed: np.ndarray, n: np.ndarray, opt: dict
) -> np.ndarray:
    """(T, 4) bool: the floor candidates in support for up direction ``n``: within
    ``stance_margin_m`` of their frame's lowest, and slower than ``stance_speed_mps`` (a frame
    whose low candidates all move keeps its lowest one: the robust weights judge it)."""
    heights = np.where(cand_ok, candidates @ n, np.inf)  # up to the unknown offset h
    lowest = heights.min(axis=1, keepdims=True)
    near = cand_ok & (heights <= lowest + opt["stance_margin_m"])
    use = near & (speed < opt["stance_speed_mps"])
    none = ~use.any(axis=1) & cand_ok.any(axis=1)
    return use | (none[:, None] & cand_ok & (heights == lowest))


def _point_sigma(points: np.ndarray, n: np.ndarray, opt: dict) -> np.ndarray:
    """(M,) standard deviation (m) of the plane residual of each support point: the lateral
    noise ``point_noise_m`` and the depth noise ``depth_noise_fraction * depth`` along the
    point's viewing ray, seen along ``n``."""
    depth = np.linalg.norm(points, axis=1)
    along = np.abs(points @ n) / np.maximum(depth, 1e-9)  # |n . ray direction|
    var = opt["point_noise_m"] ** 2 + (opt["depth_noise_fraction"] * depth * along) ** 2
    return np.sqrt(np.maximum(var, 1e-12))


def _balance_vectors(com: np.ndarray, midfoot: np.ndarray, sides: np.ndarray) -> np.ndarray:
    """(F, 3) unit vectors from the mean mid-foot of the ``sides`` (T, 2) feet to the centre
    of mass, for the frames with at least one such foot."""
    count = sides.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        base = (np.nan_to_num(midfoot) * sides[..., None]).sum(axis=1) / count[:, None]
    b = com - base
    norm = np.linalg.norm(b, axis=1)
    ok = (count > 0) & np.isfinite(norm) & (norm > 1e-6)
    return b[ok] / norm[ok, None]


def _mean_direction(vectors: np.ndarray) -> np.ndarray | None:
    if vectors.shape[0] == 0:
        return None
    m = vectors.mean(axis=0)
    norm = float(np.linalg.norm(m))
    return m / norm if norm > 1e-9 else None


def _plane_with_prior(
    points: np.ndarray,
    weights: np.ndarray,
    balance: np.ndarray,
    balance_sigma: float,
    reference: np.ndarray,
) -> tuple[np.ndarray, float]:
    """Unit ``n`` and ``h`` minimising ``sum_i w_i (n.p_i + h)^2 + sum_t |n x b_t|^2 / s_b^2``
    (``w_i`` = robust weight / sigma_i^2). ``reference`` fixes the sign (n . reference > 0)."""
    wsum = weights.sum()
    mean = (weights[:, None] * points).sum(0) / wsum
    d = points - mean
    scatter = np.einsum("i,ij,ik->jk", weights, d, d)
    if balance.shape[0] and np.isfinite(balance_sigma):
        # sum_t |n x b_t|^2 = n^T (sum_t (I - b_t b_t^T)) n for unit b_t
        prior = (balance.shape[0] * np.eye(3) - balance.T @ balance) / balance_sigma**2
    else:
        prior = np.zeros((3, 3))
    _, vecs = np.linalg.eigh(scatter + prior)
    n = vecs[:, 0]
    if n @ reference < 0:
        n = -n
    return n, float(-n @ mean)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def _usable_feet(
    kp2: np.ndarray, kp3: np.ndarray, conf: np.ndarray, min_confidence: float
) -> np.ndarray:
    """(T, 4) True where a foot keypoint (:data:`FOOT_JOINTS`) is confident and finite in 2D
    and 3D; ``InputError`` where none is."""
    feet = list(FOOT_JOINTS)
    foot_ok = (
        (conf[:, feet] >= min_confidence)
        & np.isfinite(kp2[:, feet]).all(-1)
        & np.isfinite(kp3[:, feet]).all(-1)
    )
    if not foot_ok.any():
        names = ", ".join(skeleton.JOINT_NAMES[j] for j in feet)
        raise InputError(
            f"ground plane: no foot keypoint ({names}) has confidence >= "
            f"{min_confidence} in any of the {kp2.shape[0]} frames: the floor cannot be "
            "found; film the whole body including the feet, or give the camera's extrinsics "
            "(a calibration file)"
        )
    return foot_ok


class _FloorFit(NamedTuple):
    """The floor ``n . x + h = 0`` (camera frame, ``n`` up) and what it was fitted to: the
    support ``points`` with their robust ``weights``, their ``frames``, the ``balance`` vectors
    of the prior, the number of ``iterations``."""

    n: np.ndarray
    h: float
    points: np.ndarray
    weights: np.ndarray
    frames: np.ndarray
    balance: np.ndarray
    iterations: int


def _fit_floor(
    feet_cam: np.ndarray,
    foot_ok: np.ndarray,
    speed: np.ndarray,
    com: np.ndarray,
    midfoot: np.ndarray,
    side_ok: np.ndarray,
    opt: dict,
) -> _FloorFit:
    """Steps 3-6 of the module docstring on the foot joints ``feet_cam`` (T, 4, 3, camera
    frame): support points for the current up direction, the plane with robust weights and the
    balance prior, repeated from the mean balance vector until the normal stops moving."""
    clearance = np.array(FOOT_CLEARANCE_M)
    # start: the balance vector over both feet (no stance selection yet)
    n = _mean_direction(_balance_vectors(com, midfoot, side_ok))
    if n is None:
        n = np.array([0.0, -1.0, 0.0])
    reference = np.array([0.0, -1.0, 0.0])
    h = None
    iterations = 0
    previous_support = None
    for iteration in range(1, int(opt["max_iterations"]) + 1):
        iterations = iteration
        candidates = feet_cam - clearance[None, :, None] * n
        support = _support(candidates, foot_ok, speed, n, opt)
        same_support = previous_support is not None and np.array_equal(support, previous_support)
        previous_support = support
        frames, joints = np.nonzero(support)
        points = candidates[frames, joints]
        sigma = _point_sigma(points, n, opt)
        if h is None:
            weights = np.ones(points.shape[0])
        else:
            u = (points @ n + h) / (opt["robust_k"] * sigma)
            weights = np.where(np.abs(u) < 1.0, (1.0 - u**2) ** 2, 0.0)
            if weights.sum() <= 0:
                weights = np.ones(points.shape[0])
        support_side = np.stack([support[:, [0, 2]].any(1), support[:, [1, 3]].any(1)], 1)
        balance = _balance_vectors(com, midfoot, side_ok & support_side)
        if not np.isfinite(opt["balance_sigma_rad"]):
            balance = np.zeros((0, 3))
        n_new, h = _plane_with_prior(
            points, weights / sigma**2, balance, opt["balance_sigma_rad"], reference
        )
        moved = math.acos(min(1.0, float(n_new @ n)))
        n = n_new
        if moved < 1e-9 or (same_support and moved < 1e-6):
            break
    return _FloorFit(n, h, points, weights, frames, balance, iterations)


def _diagnostics(fit: _FloorFit, root_valid_frames: int) -> dict[str, Any]:
    """The estimate's **Diagnostics** (module docstring)."""
    n, h, points, weights = fit.n, fit.h, fit.points, fit.weights
    residual = points @ n + h
    pitch, roll = camera_tilt(n)
    w_ok = weights > 0
    plane_only, _ = _plane_with_prior(points, np.maximum(weights, 1e-12), fit.balance, np.inf, n)
    mean_balance = _mean_direction(fit.balance)
    return {
        "camera_height_m": float(h),
        "pitch_deg": pitch,
        "roll_deg": roll,
        "frames_used": int(np.unique(fit.frames[w_ok]).size),
        "points_used": int(w_ok.sum()),
        "plane_rms_m": float(np.sqrt((weights * residual**2).sum() / max(weights.sum(), 1e-12))),
        "balance_tilt_deg": _angle_deg(mean_balance, n) if mean_balance is not None else None,
        "plane_only_tilt_deg": _angle_deg(plane_only, n),
        "root_valid_frames": root_valid_frames,
        "iterations": fit.iterations,
        "up_camera": n.tolist(),
    }


def estimate_camera_pose(
    keypoints2d: np.ndarray,
    keypoints3d: np.ndarray,
    confidence: np.ndarray,
    K: np.ndarray,
    image_size: tuple[int, int],
    fps: float = 50.0,
    **options: float,
) -> tuple[Camera, dict[str, Any]]:
    """The camera's pose relative to the floor from one person's detections (module docstring).

    Args:
        keypoints2d: (T, 24, 2) undistorted pixels, NaN where missing.
        keypoints3d: (T, 24, 3) metres, camera-aligned axes, root-relative (pelvis at 0).
        confidence: (T, 24) in [0, 1].
        K: (3, 3) intrinsics of the undistorted pixels.
        image_size: (width, height) pixels.
        fps: the detections' frame rate (for the foot speeds).
        **options: overrides of :data:`DEFAULTS`: ``min_confidence`` (of a foot keypoint),
            ``stance_margin_m``, ``stance_speed_mps``, ``robust_k``, ``point_noise_m``,
            ``depth_noise_fraction``, ``balance_sigma_rad`` (``inf`` disables the balance
            prior), ``max_iterations``.

    Returns:
        ``(camera, diagnostics)``; camera: world z up, floor z = 0, camera at (0, 0, h), world
        x = the camera's x on the floor.

    Raises:
        InputError: wrong shapes, no confident foot keypoint, no frame with a root position.
    """
    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise InputError(
            f"ground plane: unknown option(s) {', '.join(unknown)} (known: {', '.join(DEFAULTS)})"
        )
    opt = {**DEFAULTS, **options}
    kp2 = np.asarray(keypoints2d, dtype=np.float64)
    kp3 = np.asarray(keypoints3d, dtype=np.float64)
    conf = np.nan_to_num(np.asarray(confidence, dtype=np.float64))
    K = np.asarray(K, dtype=np.float64)
    _check_inputs(kp2, kp3, conf, K)

    feet = list(FOOT_JOINTS)
    foot_ok = _usable_feet(kp2, kp3, conf, opt["min_confidence"])

    root, root_valid = solve_root_translation(kp2, kp3, conf, K)
    joints_cam = kp3 + root[:, None, :]
    # 2D foot speed in metres per second at the pelvis's depth
    px_speed = np.linalg.norm(np.gradient(kp2[:, feet], axis=0), axis=-1) * fps
    speed = np.nan_to_num(px_speed * root[:, None, 2] / K[0, 0], nan=np.inf)
    com = centre_of_mass_proxy(kp3, conf)

    midfoot = 0.5 * (kp3[:, [feet[0], feet[1]]] + kp3[:, [feet[2], feet[3]]])  # (T, 2, 3)
    side_ok = np.stack([foot_ok[:, [0, 2]].all(1), foot_ok[:, [1, 3]].all(1)], 1)
    side_ok &= np.isfinite(midfoot).all(-1)
    fit = _fit_floor(joints_cam[:, feet], foot_ok, speed, com, midfoot, side_ok, opt)
    n, h = fit.n, fit.h

    if h <= 0:
        raise InputError(
            f"ground plane: the floor found is {-h:.2f} m above the camera: the detections do "
            "not show a person standing on a floor below the camera (check the intrinsics and "
            "that the feet are detected)"
        )
    return camera_from_floor(n, h, K, image_size), _diagnostics(fit, int(root_valid.sum()))
