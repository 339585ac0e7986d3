"""Camera calibration files in: Pose2Sim's TOML, and the default guess from the image size.

Pose2Sim's calibration TOML (the format Pose2Sim, Sports2D and OpenCap-style tools write) has
one table per camera with ``name``, ``size`` ([width, height] px), ``matrix`` (3x3 K),
``distortions`` (OpenCV k1, k2, p1, p2), ``rotation`` (a Rodrigues vector) and ``translation``
(metres), mapping world to camera as ``x_cam = R x_world + t``; a ``[metadata]`` table is not
a camera. Its world frame is z-up with the floor at z = 0 when the calibration was done on the
scene (``..._Calib_scene.toml``), as ours (SPEC.md).
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from physmotion.cameras.camera import Camera
from physmotion.errors import InputError

#: The default focal length guess, in units of the larger image side (a 53 degree field of
#: view across it; phone and webcam main cameras are 50-70 degrees).
DEFAULT_FOCAL_PER_SIDE = 1.0


@dataclass(frozen=True)
class CalibratedCamera:
    """A calibrated camera: the pinhole ``camera`` and its lens ``distortion`` (k1, k2, p1, p2[,
    k3]); ``has_extrinsics`` is False where only intrinsics are known (R, t are then a
    placeholder that the ground-plane estimate replaces)."""

    name: str
    camera: Camera
    distortion: np.ndarray
    has_extrinsics: bool = True

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """(..., 2) distorted pixel coordinates -> the ideal pinhole pixels of ``camera.K``.
        NaN stays NaN."""
        pixels = np.asarray(pixels, dtype=np.float64)
        if not np.any(self.distortion):
            return pixels.copy()
        flat = pixels.reshape(-1, 2)
        out = np.full_like(flat, np.nan)
        ok = np.isfinite(flat).all(axis=1)
        if ok.any():
            K = self.camera.K
            und = cv2.undistortPoints(flat[ok].reshape(-1, 1, 2), K, self.distortion, P=K)
            out[ok] = und.reshape(-1, 2)
        return out.reshape(pixels.shape)

    def distort(self, points_world: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 2) pixels of the real (distorted) image."""
        pts = np.asarray(points_world, dtype=np.float64)
        rvec, _ = cv2.Rodrigues(self.camera.R)
        uv, _ = cv2.projectPoints(
            pts.reshape(-1, 1, 3), rvec, self.camera.t, self.camera.K, self.distortion
        )
        return uv.reshape((*pts.shape[:-1], 2))


def numeric_field(table: Any, key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    """``table[key]`` as a float64 array of ``shape``; ``InputError`` naming ``where`` and the
    key if it is missing, not numeric or of another shape (calibration files)."""
    try:
        value = np.asarray(table[key], dtype=np.float64)
    except KeyError:
        raise InputError(f"{where}: missing `{key}`") from None
    except (TypeError, ValueError):
        raise InputError(f"{where}: `{key}` is not numeric") from None
    if value.shape != shape:
        raise InputError(f"{where}: `{key}` has shape {value.shape}, expected {shape}")
    return value


def read_pose2sim_toml(path: str | os.PathLike) -> dict[str, CalibratedCamera]:
    """All cameras of a Pose2Sim calibration TOML, by table name (e.g. ``int_cam02_img``) and
    by ``name``; ``InputError`` naming the file and the table for anything malformed."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise InputError(f"{path}: calibration file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not a valid TOML calibration ({exc})") from None
    cams: dict[str, CalibratedCamera] = {}
    for table_name, table in doc.items():
        if table_name == "metadata" or not isinstance(table, dict):
            continue
        where = f"{path} [{table_name}]"
        size = numeric_field(table, "size", (2,), where)
        K = numeric_field(table, "matrix", (3, 3), where)
        dist = np.asarray(table.get("distortions", [0.0, 0.0, 0.0, 0.0]), dtype=np.float64)
        rvec = numeric_field(table, "rotation", (3,), where)
        t = numeric_field(table, "translation", (3,), where)
        if table.get("fisheye", False):
            raise InputError(f"{where}: fisheye calibrations are not supported")
        R, _ = cv2.Rodrigues(rvec)
        cam = CalibratedCamera(
            name=str(table.get("name", table_name)),
            camera=Camera(K=K, R=R, t=t, image_size=(int(size[0]), int(size[1]))),
            distortion=dist,
        )
        cams[table_name] = cam
        cams.setdefault(cam.name, cam)
    if not cams:
        raise InputError(f"{path}: no camera table in this calibration file")
    return cams


def calibrated_camera(
    path: str | os.PathLike, name: str, ground_shift_m: float = 0.0
) -> CalibratedCamera:
    """Camera ``name`` of a Pose2Sim TOML; an unknown name lists the file's cameras. A
    Human3.6M camera file (``.json``, :mod:`physmotion.cameras.h36m`) names its cameras
    ``<subject>/<camera id>`` (``S9/54138969``) and is lifted by ``ground_shift_m`` into the
    frame of the ingest stage's ground placement."""
    if os.fspath(path).endswith(".json"):
        from physmotion.cameras.h36m import h36m_camera

        subject, _, camera_id = name.partition("/")
        return h36m_camera(path, subject, camera_id, ground_shift_m)
    cams = read_pose2sim_toml(path)
    if name not in cams:
        raise InputError(
            f"{os.fspath(path)}: no camera '{name}' (has: {', '.join(sorted(set(cams)))}); fix "
            "the sample sheet's `camera` column"
        )
    return cams[name]


def default_intrinsics(width: int, height: int, focal_px: float | None = None) -> np.ndarray:
    """K for an uncalibrated video: focal ``DEFAULT_FOCAL_PER_SIDE * max(width, height)``
    unless given, square pixels, principal point at the image centre."""
    f = float(focal_px) if focal_px else DEFAULT_FOCAL_PER_SIDE * max(width, height)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
