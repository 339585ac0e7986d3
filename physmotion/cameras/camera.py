"""The camera type (OpenCV convention), its projection, and its placement around a subject.

One :class:`Camera` serves the simulated, the calibrated (Pose2Sim TOML,
:mod:`physmotion.cameras.calibration`) and the Human3.6M (:mod:`physmotion.cameras.h36m`) paths:
intrinsics ``K``, world-to-camera ``R``, ``t``, the image size and the lens model
(:mod:`physmotion.cameras.lens`; no distortion unless a calibration gives one).

Conventions (SPEC.md "Units and frames"): camera axes x right, y down, z forward (the optical
axis); ``R`` and ``t`` map world points to camera coordinates, ``x_cam = R x_world + t``; ``K``
is the pinhole intrinsic matrix; keypoints are ideal pinhole pixels of ``K`` (undistorted), and
the lens maps them to the pixels of the real image and back. Pixel coordinates are OpenCV's:
the centre of the top-left pixel is (0, 0), so an image of ``w x h`` pixels spans
[-0.5, w - 0.5] x [-0.5, h - 0.5] and its centre (the default principal point) is
((w - 1) / 2, (h - 1) / 2).

The default placement imitates a Human3.6M camera: about 1000 x 1000 px, focal length about
1150 px, 4-5 m from the subject horizontally, 1.5 m above the ground, aimed at the subject.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from physmotion.cameras.lens import Lens, OpenCVLens
from physmotion.errors import InputError, reject_unknown_keys

#: Defaults of the ``keypoints.camera`` config section (config.yaml).
DEFAULT_CAMERA: dict[str, Any] = {
    "image_size": (1000, 1000),
    "focal_px": 1150.0,
    "distance_m": 4.5,
    "height_m": 1.5,
    "azimuth_deg": 0.0,
}

#: The focal length guess for an uncalibrated video, in units of the larger image side (a 53
#: degree field of view across it; phone and webcam main cameras are 50-70 degrees).
DEFAULT_FOCAL_PER_SIDE = 1.0

_WORLD_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Camera:
    """A static camera: a pinhole ``K``, ``R``, ``t`` and a lens model.

    Attributes:
        K: (3, 3) intrinsic matrix (pixels).
        R: (3, 3) world-to-camera rotation.
        t: (3,) world-to-camera translation (metres): ``x_cam = R x_world + t``.
        image_size: (width, height) in pixels.
        lens: the lens model (:mod:`physmotion.cameras.lens`); the default has no distortion.
        name: the calibration's name of the camera (``int_cam02_img``, ``S9/54138969``), or "".
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size: tuple[int, int]
    lens: Lens = dataclasses.field(default_factory=OpenCVLens)
    name: str = ""

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates, ``-R^T t``."""
        return -self.R.T @ self.t

    @property
    def focal_px(self) -> float:
        """Mean of the two focal lengths (pixels)."""
        return 0.5 * float(self.K[0, 0] + self.K[1, 1])

    @property
    def distortion(self) -> np.ndarray:
        """The lens as OpenCV ``k1 k2 p1 p2 [k3]`` (the artifact's ``camera/distortion``)."""
        return self.lens.opencv_coefficients

    def distort(self, points_world: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 2) pixels of the real (distorted) image."""
        return self.lens.distort(world_to_camera(points_world, self), self.K)

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """(..., 2) pixels of the real image -> the ideal pinhole pixels of ``K``; NaN stays."""
        return self.lens.undistort(pixels, self.K)


def camera_artifact_datasets(cam: Camera) -> dict[str, tuple[np.ndarray, str]]:
    """The ``camera/*`` datasets of an artifact (SPEC "Artifacts") for ``cam``, with units."""
    return {
        "camera/K": (cam.K, "px"),
        "camera/R": (cam.R, "1"),
        "camera/t": (cam.t, "m"),
        "camera/image_size": (np.asarray(cam.image_size, dtype=np.int64), "px"),
    }


def world_to_camera(points_world: np.ndarray, cam: Camera) -> np.ndarray:
    """(..., 3) world points to camera coordinates ``R p + t`` (metres)."""
    return np.asarray(points_world, dtype=np.float64) @ cam.R.T + cam.t


def camera_to_world(points_cam: np.ndarray, cam: Camera) -> np.ndarray:
    """(..., 3) camera-frame points back to world coordinates ``R^T (p - t)``."""
    return (np.asarray(points_cam, dtype=np.float64) - cam.t) @ cam.R


def world_to_camera_direction(vectors_world: np.ndarray, cam: Camera) -> np.ndarray:
    """(..., 3) world directions (or root-relative offsets) to camera axes: ``R v``."""
    return np.asarray(vectors_world, dtype=np.float64) @ cam.R.T


def camera_to_world_direction(vectors_cam: np.ndarray, cam: Camera) -> np.ndarray:
    """(..., 3) camera-frame directions (or root-relative offsets) to world axes: ``R^T v``."""
    return np.asarray(vectors_cam, dtype=np.float64) @ cam.R


def project_camera(points_cam: np.ndarray, cam: Camera) -> np.ndarray:
    """(..., 3) camera-frame points to (..., 2) ideal pinhole pixels (the lens plays no part:
    :meth:`Camera.distort` gives the real image's pixels).

    Points at or behind the camera plane (z <= 0) give non-finite or mirrored pixels; callers
    that care check ``z > 0`` first.
    """
    p = np.asarray(points_cam, dtype=np.float64)
    uvw = p @ cam.K.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return uvw[..., :2] / uvw[..., 2:3]


def project(points_world: np.ndarray, cam: Camera) -> np.ndarray:
    """(..., 3) world points to (..., 2) ideal pinhole pixel coordinates."""
    return project_camera(world_to_camera(points_world, cam), cam)


def in_image(pixels: np.ndarray, cam: Camera) -> np.ndarray:
    """(...,) True where a (..., 2) pixel lies inside the image (OpenCV pixel extent)."""
    w, h = cam.image_size
    u, v = pixels[..., 0], pixels[..., 1]
    with np.errstate(invalid="ignore"):
        return (u >= -0.5) & (u <= w - 0.5) & (v >= -0.5) & (v <= h - 0.5)


def intrinsics(image_size: tuple[int, int], focal_px: float | None = None) -> np.ndarray:
    """(3, 3) ``K`` with square pixels and the principal point at the image centre; the focal
    length ``focal_px``, or where none is given (an uncalibrated video) the guess
    ``DEFAULT_FOCAL_PER_SIDE * max(width, height)``."""
    w, h = image_size
    f = float(focal_px) if focal_px else DEFAULT_FOCAL_PER_SIDE * max(w, h)
    return np.array([[f, 0.0, 0.5 * (w - 1)], [0.0, f, 0.5 * (h - 1)], [0.0, 0.0, 1.0]])


def look_at_rotation(center: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-to-camera rotation of a camera at ``center`` looking at ``target``, no roll.

    The camera's x axis stays horizontal (image rows parallel to the ground) and its y axis
    points down in the image, towards the ground.
    """
    z = np.asarray(target, dtype=np.float64) - np.asarray(center, dtype=np.float64)
    z /= np.linalg.norm(z)
    x = np.cross(z, _WORLD_UP)
    nx = np.linalg.norm(x)
    if nx < 1e-9:
        raise InputError("camera looks straight up or down: its roll is undefined")
    x /= nx
    y = np.cross(z, x)
    return np.stack([x, y, z])


def forward_from_yaw(heading_yaw: float) -> np.ndarray:
    """(3,) horizontal facing direction for a heading yaw (rotation about +z of rest -y)."""
    return np.array([math.sin(heading_yaw), -math.cos(heading_yaw), 0.0])


def yaw_from_forward(forward: np.ndarray) -> np.ndarray:
    """Heading yaw (radians) of (..., 3) facing directions: the inverse of ``forward_from_yaw``."""
    f = np.asarray(forward, dtype=np.float64)
    return np.arctan2(f[..., 0], -f[..., 1])


def look_at_camera(
    target_world: np.ndarray,
    heading_yaw: float = 0.0,
    distance_m: float = DEFAULT_CAMERA["distance_m"],
    height_m: float = DEFAULT_CAMERA["height_m"],
    azimuth_deg: float = DEFAULT_CAMERA["azimuth_deg"],
    focal_px: float = DEFAULT_CAMERA["focal_px"],
    image_size: tuple[int, int] = DEFAULT_CAMERA["image_size"],
) -> Camera:
    """A static camera placed around a subject and aimed at ``target_world``.

    Args:
        target_world: (3,) point the optical axis passes through (the subject's mean position).
        heading_yaw: the subject's mean heading, radians about +z; 0 = facing -y (rest pose).
        distance_m: horizontal distance from the target to the camera centre.
        height_m: height of the camera centre above the ground (z = 0).
        azimuth_deg: camera position about the vertical through the target, counter-clockwise
            seen from above, relative to the subject's facing direction: 0 = in front of the
            subject (seeing its face), 90 = on the subject's left, 180 = behind.
        focal_px: focal length (pixels, square pixels).
        image_size: (width, height) pixels; the principal point is the image centre.
    """
    if distance_m <= 0:
        raise InputError(f"keypoints.camera.distance_m must be > 0, got {distance_m}")
    if focal_px <= 0:
        raise InputError(f"keypoints.camera.focal_px must be > 0, got {focal_px}")
    w, h = (int(s) for s in image_size)
    if w < 1 or h < 1:
        raise InputError(f"keypoints.camera.image_size must be positive, got {image_size}")
    target = np.asarray(target_world, dtype=np.float64).reshape(3)
    direction = forward_from_yaw(heading_yaw + math.radians(azimuth_deg))
    center = np.array(
        [target[0] + distance_m * direction[0], target[1] + distance_m * direction[1], height_m]
    )
    R = look_at_rotation(center, target)
    return Camera(K=intrinsics((w, h), float(focal_px)), R=R, t=-R @ center, image_size=(w, h))


def mean_heading_yaw(root_quat: np.ndarray) -> float:
    """Circular mean heading (radians) of (T, 4) root rotations (w, x, y, z)."""
    q = np.asarray(root_quat, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    # Rotated rest forward (0, -1, 0): minus the second column of the rotation matrix.
    fx = -2.0 * (x * y - w * z)
    fy = -(1.0 - 2.0 * (x * x + z * z))
    mean = np.array([fx.mean(), fy.mean(), 0.0])
    if np.linalg.norm(mean[:2]) < 1e-6:
        return float(yaw_from_forward(np.array([fx[0], fy[0], 0.0])))
    return float(yaw_from_forward(mean))


def camera_from_config(
    root_pos: np.ndarray, root_quat: np.ndarray, camera_config: Mapping[str, Any] | None = None
) -> Camera:
    """The ``keypoints.camera`` placement around a motion: aimed at the mean pelvis position,
    in front of (``azimuth_deg`` from) the mean heading.

    Unknown keys are an ``InputError`` naming them.
    """
    cfg = dict(DEFAULT_CAMERA)
    given = dict(camera_config or {})
    reject_unknown_keys(given, DEFAULT_CAMERA, "keypoints.camera")
    cfg.update(given)
    size = tuple(int(s) for s in cfg["image_size"])
    if len(size) != 2:
        raise InputError(f"keypoints.camera.image_size must be [width, height], got {size}")
    target = np.asarray(root_pos, dtype=np.float64).reshape(-1, 3).mean(axis=0)
    return look_at_camera(
        target,
        heading_yaw=mean_heading_yaw(root_quat),
        distance_m=float(cfg["distance_m"]),
        height_m=float(cfg["height_m"]),
        azimuth_deg=float(cfg["azimuth_deg"]),
        focal_px=float(cfg["focal_px"]),
        image_size=(size[0], size[1]),
    )
