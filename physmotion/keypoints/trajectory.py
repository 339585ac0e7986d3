"""The keypoints stage's backend ``trajectory`` (docs/datasets.md "Format trc"): a TRC's own 3D
points as the detections.

The ingest stage has already mapped the TRC's markers onto our joints
(physmotion.datasets.trc) and stored them, resampled like the motion, as the ingest artifact's
``source_joints``; this backend turns them into a ``keypoints.h5``.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from physmotion.body import skeleton
from physmotion.cameras.camera import (
    DEFAULT_CAMERA,
    camera_artifact_datasets,
    camera_from_config,
    world_to_camera,
)
from physmotion.io.artifacts import Artifact, artifact_fps, sequence_attrs, write_artifact
from physmotion.keypoints.simulated_stage import KeypointsConfig


def make_trajectory_keypoints_artifact(
    ingest_path: str | os.PathLike,
    out_path: str | os.PathLike,
    keypoints_config: Mapping[str, Any] | None = None,
    fps: float | None = None,
    metadata: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
) -> dict[str, np.ndarray]:
    """The ``keypoints`` stage with backend ``trajectory``: ``ingest.h5`` -> ``keypoints.h5``.

    The 3D detections are the TRC's own points on our joints (the ingest artifact's
    ``source_joints``: world frame, metres, with the TRC's noise, resampled like the motion) as
    ``trajectory3d``, confidence 1 (0 for joints the layout lacks, which the ingest placed).
    A TRC has no camera: the fits use the world-frame 3D term (``kinfit.weights.w_world3d``)
    and the root-relative 3D term of the same points seen from the virtual camera the
    simulated backend would place (``keypoints.camera``), which also serves the renders; there
    are no 2D detections (``keypoints2d`` NaN).
    """
    log = log or logging.getLogger(__name__)
    cfg = KeypointsConfig.from_mapping({**(keypoints_config or {}), "backend": "simulated"})
    art = Artifact(ingest_path)
    in_fps = artifact_fps(art, fps, log)
    points = art.read("source_joints").astype(np.float64)  # (T, 24, 3) world
    n = points.shape[0]
    camera = camera_from_config(art.read("root_pos"), art.read("root_quat"), cfg.camera)
    config = json.loads(art.attrs.get("config", "{}"))
    placed = [str(p) for p in json.loads(str(art.attrs.get("trc_placed_joints", "[]")))]
    confidence = np.ones((n, skeleton.NUM_JOINTS))
    for name in placed:
        confidence[:, skeleton.JOINT_NAMES.index(name)] = 0.0
    cam = world_to_camera(points, camera)
    keypoints3d = cam - cam[:, :1]
    datasets = {
        "keypoints2d": (np.full((n, skeleton.NUM_JOINTS, 2), np.nan), "px (none: 3D only)"),
        "keypoints3d": (keypoints3d, "m (camera frame, root-relative)"),
        "trajectory3d": (points, "m (world frame: the TRC's points on our joints)"),
        "confidence": (confidence, "1"),
        **camera_artifact_datasets(camera),
    }
    write_artifact(
        out_path,
        stage="keypoints",
        fps=in_fps,
        datasets=datasets,
        config={"backend": "trajectory", "camera": {**DEFAULT_CAMERA, **cfg.camera}},
        inputs=[str(ingest_path)],
        attrs={
            **sequence_attrs(art, metadata),
            "backend": "trajectory",
            "source_file": str(art.attrs.get("source_file", config.get("source", ""))),
        },
    )
    log.info(
        "keypoints (trajectory): %d frames of %s; %d joints placed by the ingest (confidence 0)",
        n,
        art.attrs.get("source_file", ingest_path),
        len(placed),
    )
    return {name: value for name, (value, _) in datasets.items()}
