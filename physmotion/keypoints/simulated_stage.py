"""The ``keypoints`` stage with backend ``simulated``: ``ingest.h5`` -> ``keypoints.h5``.

Places the camera (the virtual one around the motion, or a calibrated one), simulates the
detections (:func:`physmotion.keypoints.simulated.simulate_keypoints`, seeded by the chunk's
name), repairs their whole-body left/right flips as every backend does
(:func:`physmotion.keypoints.flips.find_and_repair_flips`, ``keypoints.repair_flips``) and writes
the artifact (docs/keypoints.md "Artifact").
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from physmotion.cameras.calibration import calibrated_camera
from physmotion.cameras.camera import (
    DEFAULT_CAMERA,
    Camera,
    camera_artifact_datasets,
    camera_from_config,
)
from physmotion.errors import InputError, reject_unknown_keys
from physmotion.io.artifacts import Artifact, artifact_fps, sequence_attrs, write_artifact
from physmotion.keypoints.flips import find_and_repair_flips
from physmotion.keypoints.layouts import get_layout
from physmotion.keypoints.noise import noise_params
from physmotion.keypoints.random_processes import sequence_rng
from physmotion.keypoints.simulated import simulate_keypoints

_LOG = logging.getLogger(__name__)

BACKENDS: tuple[str, ...] = ("simulated",)


@dataclass
class KeypointsConfig:
    """The ``keypoints`` config section, checked (unknown keys are an ``InputError``)."""

    backend: str = "simulated"
    seed: int = 0
    camera: dict[str, Any] = field(default_factory=dict)
    preset: str = "hmr"
    noise: dict[str, Any] = field(default_factory=dict)
    # find and undo whole-body left/right flips before the detections are written
    repair_flips: bool = True
    # detectors on real video (physmotion.keypoints.video; a video dataset's `backend` key)
    video: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | None) -> KeypointsConfig:
        cfg = dict(cfg or {})
        reject_unknown_keys(cfg, (f.name for f in dataclasses.fields(cls)), "keypoints")
        out = cls(**cfg)
        if out.backend not in BACKENDS:
            raise InputError(
                f"keypoints.backend: unknown backend '{out.backend}' (available: "
                f"{', '.join(BACKENDS)}; the video detectors 'blazepose'/'onnx' are chosen by a "
                "video dataset's `backend` key)"
            )
        out.camera = dict(out.camera or {})
        out.noise = dict(out.noise or {})
        return out


def _stage_camera(
    camera_config: Mapping[str, Any], gt: Mapping[str, np.ndarray], ground_shift_m: float
) -> tuple[Camera, dict[str, Any]]:
    """The camera of ``keypoints.camera`` and the settings recorded for it: a calibrated camera
    moved by the ingest's ``ground_shift_m`` where the section names one (Human3.6M), else the
    virtual one placed around the motion ``gt``."""
    if "calibration" in camera_config:  # a real, calibrated camera (Human3.6M)
        reject_unknown_keys(camera_config, ("calibration", "name"), "keypoints.camera")
        name = camera_config["name"]
        camera = calibrated_camera(camera_config["calibration"], name, ground_shift_m)
        return camera, dict(camera_config)
    camera = camera_from_config(gt["root_pos"], gt["root_quat"], camera_config)
    return camera, {**DEFAULT_CAMERA, **camera_config}


def _artifact_datasets(
    det: Mapping[str, np.ndarray], camera: Camera
) -> dict[str, tuple[np.ndarray, str]]:
    """The datasets of the simulated ``keypoints.h5``, with units: the keypoints, ``camera/*``
    and the noise diagnostics under ``noise/*``."""
    return {
        "keypoints2d": (det["keypoints2d"], "px"),
        "keypoints3d": (det["keypoints3d"], "m (camera frame, root-relative, up to scale)"),
        "confidence": (det["confidence"], "1"),
        **camera_artifact_datasets(camera),
        "noise/clean2d": (det["clean2d"], "px"),
        "noise/clean3d": (det["clean3d"], "m (camera frame, root-relative)"),
        "noise/outlier": (det["outlier"], "bool"),
        "noise/flip": (det["flip"], "bool"),
        "flips/repaired": (det["flips_repaired"], "bool: left/right labels swapped back"),
        "noise/visible": (det["visible"], "bool"),
        "noise/scale": (det["scale"], "1"),
        "noise/dropout": (det["dropout"], "bool"),
        "noise/limb_depth_flip": (det["limb_depth_flip"], "bool (left/right arm, left/right leg)"),
        "noise/bone_lengths": (det["bone_lengths"], "m"),
        "noise/person_height_px": (det["person_height_px"], "px"),
        "noise/person_height_m": (det["person_height_m"], "m"),
    }


def _repair_flips(det: dict[str, np.ndarray], repair: bool) -> None:
    """Whole-body left/right flips found and, where ``repair``, undone in place; the repaired
    frames as ``det["flips_repaired"]``."""
    det["keypoints2d"], det["keypoints3d"], det["confidence"], found = find_and_repair_flips(
        det["keypoints2d"], det["keypoints3d"], det["confidence"], get_layout("physmotion24"),
        repair=repair,
    )  # fmt: skip
    det["flips_repaired"] = found & repair


def _log_detections(
    log: logging.Logger, det: Mapping[str, np.ndarray], cfg: KeypointsConfig, rng_name: str
) -> None:
    log.info(
        "keypoints: %d frames, preset %s, seed %d (%s), person %.0f px high, %.1f%% keypoints "
        "visible, %.2f%% outliers, %.2f%% flipped frames (%d repaired, %d of them flipped)",
        det["keypoints2d"].shape[0], cfg.preset, cfg.seed, rng_name, det["person_height_px"],
        100 * float((det["confidence"] > 0).mean()), 100 * det["outlier"].mean(),
        100 * det["flip"].mean(), int(det["flips_repaired"].sum()),
        int((det["flips_repaired"] & det["flip"]).sum()),
    )  # fmt: skip


def make_keypoints_artifact(
    ingest_path: str | os.PathLike,
    out_path: str | os.PathLike,
    keypoints_config: Mapping[str, Any] | None = None,
    fps: float | None = None,
    metadata: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
) -> dict[str, np.ndarray]:
    """The ``keypoints`` stage: ``ingest.h5`` -> ``keypoints.h5`` (backend ``simulated``).

    Places the camera (:func:`physmotion.cameras.camera.camera_from_config`: aimed at the mean
    pelvis position, in front of the mean heading), or, where ``keypoints.camera`` is
    ``{calibration: <file>, name: <camera>}`` (the workflow gives Human3.6M chunks their subject's
    real camera so), that calibrated camera moved into the ingest artifact's frame by its
    ``ground_shift_m`` (:func:`physmotion.cameras.calibration.calibrated_camera`); simulates the
    detections with the preset and overrides of ``keypoints_config`` and a generator seeded by
    ``seed`` and the chunk's name ``dataset/subject/sequence/chunk``, and writes the artifact
    atomically. The detections are ideal pinhole pixels of the camera's ``K, R, t`` (as undistorted
    detections are): a real camera's lens distortion plays no part.

    Args:
        ingest_path: the ground-truth artifact of the chunk.
        out_path: the ``keypoints.h5`` to write.
        keypoints_config: the ``keypoints`` config section.
        fps: the workflow's rate; the ingest artifact's own ``fps`` is authoritative (a
            mismatch is logged).
        metadata: sequence attributes (dataset, subject, sequence, chunk, ...) overriding those
            copied from the ingest artifact.

    Returns:
        The output of :func:`simulate_keypoints` plus ``camera/*`` arrays.
    """
    log = log or _LOG
    cfg = KeypointsConfig.from_mapping(keypoints_config)
    params = noise_params(cfg.preset, cfg.noise)
    art = Artifact(ingest_path)
    in_fps = artifact_fps(art, fps, log)
    gt = {name: art.read(name) for name in ("joints", "root_pos", "root_quat")}
    camera, camera_config = _stage_camera(
        cfg.camera, gt, float(art.attrs.get("ground_shift_m", 0.0))
    )
    attrs = sequence_attrs(art, metadata)
    rng_name = "/".join(str(attrs.get(k, "")) for k in ("dataset", "subject", "sequence", "chunk"))
    det = simulate_keypoints(gt, camera, in_fps, params, sequence_rng(cfg.seed, rng_name))
    _repair_flips(det, cfg.repair_flips)
    _log_detections(log, det, cfg, rng_name)
    det["camera/K"] = camera.K
    det["camera/R"] = camera.R
    det["camera/t"] = camera.t
    det["camera/image_size"] = np.asarray(camera.image_size, dtype=np.int64)
    write_artifact(
        out_path,
        stage="keypoints",
        fps=in_fps,
        datasets=_artifact_datasets(det, camera),
        config={
            "backend": cfg.backend,
            "seed": cfg.seed,
            "camera": camera_config,
            "preset": cfg.preset,
            "noise": cfg.noise,
            "repair_flips": cfg.repair_flips,
        },
        inputs=[str(ingest_path)],
        attrs={
            **attrs,
            "backend": cfg.backend,
            "preset": cfg.preset,
            "seed": int(cfg.seed),
            "rng_name": rng_name,
            "noise_params": json.dumps(params.to_dict()),
        },
    )
    return det
