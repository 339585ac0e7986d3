"""Camera calibration files in: Pose2Sim's TOML, and which reader a file needs.

Pose2Sim's calibration TOML (the format Pose2Sim, Sports2D and OpenCap-style tools write) has
one table per camera with ``name``, ``size`` ([width, height] px), ``matrix`` (3x3 K),
``distortions`` (OpenCV k1, k2, p1, p2), ``rotation`` (a Rodrigues vector) and ``translation``
(metres), mapping world to camera as ``x_cam = R x_world + t``; a ``[metadata]`` table is not
a camera. Its world frame is z-up with the floor at z = 0 when the calibration was done on the
scene (``..._Calib_scene.toml``), as ours (SPEC.md). A Human3.6M camera file (``.json``) is
read by :mod:`physmotion.cameras.h36m`. Both give a :class:`~physmotion.cameras.camera.Camera`
with its lens.
"""

from __future__ import annotations

import os
import tomllib

import cv2
import numpy as np

from physmotion.cameras.camera import Camera
from physmotion.cameras.fields import numeric_field
from physmotion.cameras.h36m import h36m_camera
from physmotion.cameras.lens import OpenCVLens
from physmotion.errors import InputError


def read_pose2sim_toml(path: str | os.PathLike) -> dict[str, Camera]:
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
    cams: dict[str, Camera] = {}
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
        cam = Camera(
            K=K,
            R=R,
            t=t,
            image_size=(int(size[0]), int(size[1])),
            lens=OpenCVLens(dist),
            name=str(table.get("name", table_name)),
        )
        cams[table_name] = cam
        cams.setdefault(cam.name, cam)
    if not cams:
        raise InputError(f"{path}: no camera table in this calibration file")
    return cams


def calibrated_camera(path: str | os.PathLike, name: str, ground_shift_m: float = 0.0) -> Camera:
    """Camera ``name`` of a Pose2Sim TOML; an unknown name lists the file's cameras. A
    Human3.6M camera file (``.json``, :mod:`physmotion.cameras.h36m`) names its cameras
    ``<subject>/<camera id>`` (``S9/54138969``) and is lifted by ``ground_shift_m`` into the
    frame of the ingest stage's ground placement."""
    if os.fspath(path).endswith(".json"):
        subject, _, camera_id = name.partition("/")
        return h36m_camera(path, subject, camera_id, ground_shift_m)
    cams = read_pose2sim_toml(path)
    if name not in cams:
        raise InputError(
            f"{os.fspath(path)}: no camera '{name}' (has: {', '.join(sorted(set(cams)))}); fix "
            "the sample sheet's `camera` column"
        )
    return cams[name]
