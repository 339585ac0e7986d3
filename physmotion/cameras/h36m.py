"""The Human3.6M cameras: their published calibration and Human3.6M's lens model.

``resources/h36m/cameras.json`` holds the calibration as Human3.6M's metadata gives it, in the
form VideoPose3D republished it (``common/h36m_dataset.py``; resources/h36m/SOURCES.md): per
camera id (54138969, 55011271, 58860488, 60457274) the principal point ``center`` and
``focal_length`` (px), the radial ``k1 k2 k3`` and tangential ``p1 p2`` coefficients and the
image size; per subject and camera the ``orientation`` (quaternion w, x, y, z, camera to
world) and ``translation`` (the camera centre in the world frame, mm). Human3.6M's world frame
is z up, in millimetres, like ours in metres.

Projection (Human3.6M's own model, as in its MATLAB code and VideoPose3D's ``project_to_2d``):
``X_cam = R_c2w^T (X - C)``, ``(x, y) = X_cam[:2] / X_cam[2]``, ``r2 = x^2 + y^2``,

    d = (x, y) (1 + k1 r2 + k2 r2^2 + k3 r2^3 + p1 x + p2 y) + (p1, p2) r2,
    pixel = f * d + c.

The tangential part is not OpenCV's (``2 p1 x y + p2 (r2 + 2 x^2)``, ...); no OpenCV
coefficients reproduce it exactly. The camera frame is OpenCV's (x right, y down, z forward).

In our world (metres, the ground placed by ``ingest`` at z = ground_offset_m) a point is
``X_ours = X_h36m / 1000 + (0, 0, ground_shift_m)``, the shift the ingest artifact records, so
the camera centre moves by the same shift (:func:`h36m_camera`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from physmotion.body.rotations import as_tensor, quat_to_matrix
from physmotion.cameras.calibration import CalibratedCamera, numeric_field
from physmotion.cameras.camera import Camera
from physmotion.errors import InputError

CAMERA_IDS: tuple[str, ...] = ("54138969", "55011271", "58860488", "60457274")
"""Human3.6M's four cameras, in the order of its metadata (VideoPose3D's camera index 0-3)."""

BUNDLED_CAMERAS = Path(__file__).resolve().parents[2] / "resources" / "h36m" / "cameras.json"
"""The bundled calibration (a repository checkout; datasets.<name>.cameras overrides it)."""

UNDISTORT_ITERATIONS = 20


def _factor_and_r2(xy: np.ndarray, k: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``1 + k1 r2 + k2 r2^2 + k3 r2^3 + p1 x + p2 y`` and ``r2``, each (..., 1)."""
    r2 = np.sum(xy**2, axis=-1, keepdims=True)
    tangential = np.sum(p * xy, axis=-1, keepdims=True)
    return 1.0 + k[0] * r2 + k[1] * r2**2 + k[2] * r2**3 + tangential, r2


def distort_normalized(xy: np.ndarray, radial: np.ndarray, tangential: np.ndarray) -> np.ndarray:
    """(..., 2) ideal normalised image coordinates ``X/Z, Y/Z`` -> distorted ones (the model
    of the module docstring)."""
    xy = np.asarray(xy, dtype=np.float64)
    p = np.asarray(tangential, dtype=np.float64)
    factor, r2 = _factor_and_r2(xy, np.asarray(radial, dtype=np.float64), p)
    return xy * factor + p * r2


def undistort_normalized(
    xy_distorted: np.ndarray, radial: np.ndarray, tangential: np.ndarray
) -> np.ndarray:
    """The inverse of :func:`distort_normalized` by fixed-point iteration (as OpenCV inverts
    its model); sub-0.01-px within the Human3.6M images."""
    xy_d = np.asarray(xy_distorted, dtype=np.float64)
    k = np.asarray(radial, dtype=np.float64)
    p = np.asarray(tangential, dtype=np.float64)
    xy = xy_d.copy()
    for _ in range(UNDISTORT_ITERATIONS):
        factor, r2 = _factor_and_r2(xy, k, p)
        xy = (xy_d - p * r2) / factor
    return xy


def opencv_approximation(radial: np.ndarray, tangential: np.ndarray) -> np.ndarray:
    """OpenCV ``k1 k2 p1 p2 k3`` closest to the Human3.6M model: the radial terms are the same;
    OpenCV's ``p1 = p2_h36m / 2``, ``p2 = p1_h36m / 2`` match every tangential term but a
    ``(p1, p2) r2 / 2`` (under 0.3 px in these images). For OpenCV functions only (the render's
    undistorted video background); keypoints use the exact model."""
    k = np.asarray(radial, dtype=np.float64)
    p = np.asarray(tangential, dtype=np.float64)
    return np.array([k[0], k[1], 0.5 * p[1], 0.5 * p[0], k[2]])


@dataclass(frozen=True)
class H36MCamera(CalibratedCamera):
    """A Human3.6M camera in our world frame (metres): the pinhole ``camera`` (K, R, t),
    Human3.6M's lens model (``radial`` k1 k2 k3, ``tangential`` p1 p2) for :meth:`distort` and
    :meth:`undistort`, and ``distortion`` = its OpenCV approximation for OpenCV functions."""

    radial: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    tangential: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(2))

    def distort(self, points_world: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 2) pixels of the real (distorted) image."""
        cam = self.camera
        x_cam = np.asarray(points_world, dtype=np.float64) @ cam.R.T + cam.t
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = x_cam[..., :2] / x_cam[..., 2:3]
        d = distort_normalized(xy, self.radial, self.tangential)
        return d * np.array([cam.K[0, 0], cam.K[1, 1]]) + cam.K[:2, 2]

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """(..., 2) distorted pixels -> the ideal pinhole pixels of ``camera.K``; NaN stays."""
        K = self.camera.K
        f, c = np.array([K[0, 0], K[1, 1]]), K[:2, 2]
        xy = undistort_normalized(
            (np.asarray(pixels, dtype=np.float64) - c) / f, self.radial, self.tangential
        )
        return xy * f + c


@functools.lru_cache(maxsize=8)
def _read(path: str, mtime_ns: int) -> dict[str, Any]:
    try:
        with open(path) as fh:
            doc = json.load(fh)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not a valid JSON camera file ({exc})") from None
    if not isinstance(doc, dict) or "intrinsics" not in doc or "extrinsics" not in doc:
        raise InputError(
            f"{path}: a Human3.6M camera file needs `intrinsics` and `extrinsics` tables (as "
            "resources/h36m/cameras.json)"
        )
    return doc


def read_cameras(path: str | os.PathLike) -> dict[str, Any]:
    """The camera file's tables (``intrinsics``, ``extrinsics``), checked for their keys."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(
            f"{path}: Human3.6M camera file not found (the bundled one is "
            f"{BUNDLED_CAMERAS}; datasets.<name>.cameras names another)"
        )
    return _read(path, os.stat(path).st_mtime_ns)


def _vector(table: Mapping[str, Any], key: str, n: int, where: str) -> np.ndarray:
    return numeric_field(table, key, (n,), where)


def h36m_camera(
    path: str | os.PathLike, subject: str, camera_id: str, ground_shift_m: float = 0.0
) -> H36MCamera:
    """Camera ``camera_id`` of ``subject`` in our world frame: Human3.6M's world in metres,
    lifted by ``ground_shift_m`` (the ingest artifact's ``ground_shift_m``)."""
    doc = read_cameras(path)
    path = os.fspath(path)
    camera_id = str(camera_id)
    intrinsics = doc["intrinsics"].get(camera_id)
    if intrinsics is None:
        raise InputError(
            f"{path}: no camera '{camera_id}' (has: {', '.join(sorted(doc['intrinsics']))}); "
            "fix the dataset's `camera` key"
        )
    ext = (doc["extrinsics"].get(subject) or {}).get(camera_id)
    if not ext:
        raise InputError(
            f"{path}: no extrinsics for subject {subject}, camera {camera_id} (subjects with "
            f"cameras: {', '.join(s for s, c in doc['extrinsics'].items() if c)})"
        )
    where = f"{path} [{subject} {camera_id}]"
    center_px = _vector(intrinsics, "center", 2, where)
    focal = _vector(intrinsics, "focal_length", 2, where)
    radial = _vector(intrinsics, "radial_distortion", 3, where)
    tangential = _vector(intrinsics, "tangential_distortion", 2, where)
    q = _vector(ext, "orientation", 4, where)
    centre = _vector(ext, "translation", 3, where) / 1000.0 + np.array([0.0, 0.0, ground_shift_m])
    r_c2w = quat_to_matrix(as_tensor(q / np.linalg.norm(q))).numpy()
    R = r_c2w.T
    K = np.array([[focal[0], 0.0, center_px[0]], [0.0, focal[1], center_px[1]], [0.0, 0.0, 1.0]])
    size = (int(intrinsics["res_w"]), int(intrinsics["res_h"]))
    return H36MCamera(
        name=f"{subject}/{camera_id}",
        camera=Camera(K=K, R=R, t=-R @ centre, image_size=size),
        distortion=opencv_approximation(radial, tangential),
        radial=radial,
        tangential=tangential,
    )
