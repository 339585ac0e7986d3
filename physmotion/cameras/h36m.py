"""The Human3.6M cameras: their published calibration, read into a :class:`Camera`.

``resources/h36m/cameras.json`` holds the calibration as Human3.6M's metadata gives it, in the
form VideoPose3D republished it (``common/h36m_dataset.py``; resources/h36m/SOURCES.md): per
camera id (54138969, 55011271, 58860488, 60457274) the principal point ``center`` and
``focal_length`` (px), the radial ``k1 k2 k3`` and tangential ``p1 p2`` coefficients and the
image size; per subject and camera the ``orientation`` (quaternion w, x, y, z, camera to
world) and ``translation`` (the camera centre in the world frame, mm). Human3.6M's world frame
is z up, in millimetres, like ours in metres.

The lens is Human3.6M's own model (:class:`physmotion.cameras.lens.H36MLens`, not OpenCV's);
the camera frame is OpenCV's (x right, y down, z forward).

In our world (metres, the ground placed by ``ingest`` at z = ground_offset_m) a point is
``X_ours = X_h36m / 1000 + (0, 0, ground_shift_m)``, the shift the ingest artifact records, so
the camera centre moves by the same shift (:func:`h36m_camera`).
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from physmotion.body.rotations import as_tensor, quat_to_matrix
from physmotion.cameras.camera import Camera
from physmotion.cameras.fields import numeric_field
from physmotion.cameras.lens import H36MLens
from physmotion.errors import InputError

CAMERA_IDS: tuple[str, ...] = ("54138969", "55011271", "58860488", "60457274")
"""Human3.6M's four cameras, in the order of its metadata (VideoPose3D's camera index 0-3)."""

BUNDLED_CAMERAS = Path(__file__).resolve().parents[2] / "resources" / "h36m" / "cameras.json"
"""The bundled calibration (a repository checkout; datasets.<name>.cameras overrides it)."""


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
) -> Camera:
    """Camera ``camera_id`` of ``subject`` in our world frame: Human3.6M's world in metres,
    lifted by ``ground_shift_m`` (the ingest artifact's ``ground_shift_m``), with Human3.6M's
    lens model."""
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
    return Camera(
        K=K,
        R=R,
        t=-R @ centre,
        image_size=size,
        lens=H36MLens(radial=radial, tangential=tangential),
        name=f"{subject}/{camera_id}",
    )
