"""The ``keypoints`` stage on real video: a pose detector's output -> ``keypoints.h5``.

For one chunk of a ``video`` dataset (docs/video.md):

1. run the detector (backend ``blazepose`` or ``onnx``,
   :mod:`physmotion.keypoints.detectors.registry`) on the video frames that cover the chunk's
   time span (frame ``i`` at ``i / video_fps`` seconds);
2. find the whole-body left/right flips and repair them (:mod:`physmotion.keypoints.flips`);
3. undistort the 2D keypoints with the calibration (the fits use an ideal pinhole camera);
4. map the detector's layout to our 24 joints (:mod:`physmotion.keypoints.layouts`); the 3D
   keypoints become pelvis-relative;
5. interpolate linearly in time (:func:`physmotion.signal.resample.resample_linear`) onto the
   workflow's grid ``k / fps`` (a keypoint missing in either neighbouring video frame is
   missing, confidence 0);
6. the camera: the calibration's ``K, R, t`` where the dataset has a calibration file (its world
   frame must be z-up with the floor at z = 0, as Pose2Sim's scene calibration is), else ``K``
   from ``focal_px`` or the image-size guess and ``R, t`` from the floor estimated under the
   detected feet (:mod:`physmotion.cameras.ground_plane`).

The artifact has the same datasets as the simulated backend's (``keypoints2d``,
``keypoints3d``, ``confidence``, ``camera/*``) plus the raw detections at the video rate under
``video/*`` (for the overlay and the reference checks).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
from tqdm import tqdm

from physmotion.cameras.calibration import calibrated_camera
from physmotion.cameras.camera import Camera, camera_artifact_datasets, intrinsics
from physmotion.cameras.ground_plane import estimate_camera_pose
from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact, write_artifact
from physmotion.io.video import VideoInfo, probe_video
from physmotion.keypoints.detectors.base import VideoLandmarks, detect_video
from physmotion.keypoints.detectors.registry import VIDEO_BACKENDS, make_detector
from physmotion.keypoints.flips import detect_flips, repair_flips
from physmotion.keypoints.layouts import KeypointLayout, get_layout, to_canonical
from physmotion.signal.resample import resample_linear, resampled_frame_count

_LOG = logging.getLogger(__name__)

#: A calibration's image size may exceed the video's by this much (codec block padding).
CODEC_PADDING_PX = 16


def video_frame_count(path: str | os.PathLike, fps: float) -> int:
    """Frames of a video on the workflow grid ``k / fps`` (within its span; no extrapolation)."""
    info = probe_video(path)
    return resampled_frame_count(info.n_frames, info.fps, fps)


def video_span(info: VideoInfo, fps: float, start: int, stop: int) -> tuple[int, int]:
    """The video frames ``[first, last)`` whose times cover workflow frames ``[start, stop)``."""
    first = math.floor(start / fps * info.fps + 1e-9)
    last = min(info.n_frames, math.ceil((stop - 1) / fps * info.fps - 1e-9) + 1)
    return first, max(last, first + 1)


def _camera(dataset: Mapping[str, Any], camera_name: str, info: VideoInfo) -> Camera | None:
    """The calibrated camera of a sequence, or None where the dataset has no calibration
    (``dataset["ground_shift_from"]``: an ingest artifact whose ``ground_shift_m`` lifts the
    calibration's world into the ground truth's frame, Human3.6M)."""
    calibration = dataset.get("calibration")
    if not calibration:
        return None
    if not camera_name:
        raise InputError(
            f"{info.path}: the dataset has a calibration file ({calibration}) but the sheet row "
            "has no `camera` column value naming this video's camera in it"
        )
    shift = 0.0
    if dataset.get("ground_shift_from"):  # Human3.6M: the ground truth's ground placement
        shift = float(Artifact(dataset["ground_shift_from"]).attrs.get("ground_shift_m", 0.0))
    cam = calibrated_camera(calibration, camera_name, shift)
    cal_w, cal_h = cam.image_size
    if (cal_w, cal_h) == (info.width, info.height):
        return cam
    if abs(cal_w - info.width) <= CODEC_PADDING_PX and abs(cal_h - info.height) <= CODEC_PADDING_PX:
        # H.264 codes frames in 16-px macroblocks: a calibration made on the coded size (1088
        # for a 1080 video) has the same pixel grid, padded at the right and bottom
        _LOG.warning(
            "%s: video %dx%d, camera '%s' calibrated at %dx%d: taken as codec padding",
            info.path, info.width, info.height, camera_name, cal_w, cal_h,
        )  # fmt: skip
        return dataclasses.replace(cam, image_size=(info.width, info.height))
    raise InputError(
        f"{info.path}: the video is {info.width}x{info.height} px but camera '{camera_name}' "
        f"of {calibration} is calibrated for {cam.image_size[0]}x"
        f"{cam.image_size[1]}: wrong camera name or calibration file"
    )


def canonical_on_grid(
    image: np.ndarray,
    world: np.ndarray | None,
    confidence: np.ndarray,
    layout: KeypointLayout,
    src_t: np.ndarray,
    dst_t: np.ndarray,
    need_3d: bool = True,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Steps 4-5 of the module docstring, shared with the precomputed detections
    (:mod:`physmotion.keypoints.precomputed`): a detector's keypoints at times ``src_t`` -> our 24
    joints on the times ``dst_t`` (clamped to the source span), 3D pelvis-relative.

    ``world`` None: 2D only (the returned 3D is None). A keypoint whose 2D (and, with
    ``need_3d``, 3D) is missing in either neighbouring source frame is missing: NaN
    coordinates are kept, its confidence is 0.
    """
    k2_src, c_src = to_canonical(image, confidence, layout)
    ok = np.isfinite(k2_src).all(-1)
    k3_src = None
    if world is not None:
        k3_src, _ = to_canonical(world, confidence, layout)
        k3_src = k3_src - k3_src[:, :1]
        if need_3d:
            ok &= np.isfinite(k3_src).all(-1)
    c_src = np.where(ok, c_src, np.nan)
    k2 = resample_linear(k2_src, src_t, dst_t)
    c2 = resample_linear(c_src, src_t, dst_t)
    missing = ~np.isfinite(c2) | ~np.isfinite(k2).all(-1)
    k3 = None
    if k3_src is not None:
        k3 = resample_linear(k3_src, src_t, dst_t)
        if need_3d:
            missing |= ~np.isfinite(k3).all(-1)
    return k2, k3, np.where(missing, 0.0, c2)


def video_keypoints(
    detections: VideoLandmarks,
    fps: float,
    start: int,
    stop: int,
    calibrated: Camera | None,
    focal_px: float | None = None,
    repair: bool = True,
) -> dict[str, Any]:
    """Steps 2-6 of the module docstring on detections of the frames covering ``[start, stop)``.

    Returns the artifact's arrays (``keypoints2d`` ...), the ``camera`` (a ``Camera``), the
    ``flipped`` frames (video rate) and the ground estimate's ``ground`` diagnostics (or None).
    """
    layout = get_layout(detections.layout)
    image, world, conf = detections.image, detections.world, detections.confidence
    flipped = detect_flips(image, world, layout)
    if repair and flipped.any():
        image, world, conf = repair_flips(image, world, conf, flipped, layout)
    if calibrated is not None:
        image = calibrated.undistort(image)
    src_t = detections.frames / detections.fps
    dst_t = np.arange(start, stop) / fps
    if dst_t[0] < src_t[0] - 1e-9 or dst_t[-1] > src_t[-1] + 1e-9:
        raise ValueError(
            f"frames [{start}, {stop}) at {fps} fps lie outside the detected video frames "
            f"{detections.frames[0]}..{detections.frames[-1]}"
        )
    k2, k3, c2 = canonical_on_grid(image, world, conf, layout, src_t, dst_t)
    ground = None
    width, height = detections.image_size
    if calibrated is not None:
        camera = calibrated
    else:
        K = intrinsics((width, height), focal_px)
        camera, ground = estimate_camera_pose(k2, k3, c2, K, (width, height), fps=fps)
    return {
        "keypoints2d": k2,
        "keypoints3d": k3,
        "confidence": c2,
        "camera": camera,
        "flipped": flipped,
        "ground": ground,
    }


def _artifact_datasets(
    out: Mapping[str, Any], dets: VideoLandmarks
) -> dict[str, tuple[np.ndarray, str]]:
    """The datasets of the video ``keypoints.h5``, with units: :func:`video_keypoints`'s
    output, the camera with its lens, and the raw detections under ``video/*``."""
    camera: Camera = out["camera"]
    distortion = camera.distortion  # no distortion where the floor gave the camera
    # Human3.6M's cameras: the 5-coefficient OpenCV approximation of their model
    distortion_units = "OpenCV k1 k2 p1 p2" + (" k3" if len(distortion) == 5 else "")
    return {
        "keypoints2d": (out["keypoints2d"], "px (undistorted)"),
        "keypoints3d": (out["keypoints3d"], "m (camera frame, root-relative, up to scale)"),
        "confidence": (out["confidence"], "1"),
        **camera_artifact_datasets(camera),
        "camera/distortion": (np.asarray(distortion, dtype=np.float64), distortion_units),
        "video/frames": (dets.frames, "video frame index"),
        "video/image": (dets.image, "px (distorted, detector labels)"),
        "video/world": (dets.world, "m (detector's 3D, camera-aligned axes)"),
        "video/confidence": (dets.confidence, "1"),
        "video/flipped": (out["flipped"], "bool"),
    }


def make_video_keypoints_artifact(
    video_path: str | os.PathLike,
    out_path: str | os.PathLike,
    keypoints_config: Mapping[str, Any],
    dataset: Mapping[str, Any],
    camera_name: str,
    fps: float,
    start: int,
    stop: int,
    metadata: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
) -> dict[str, Any]:
    """The ``keypoints`` stage for one chunk of a video dataset (module docstring)."""
    log = log or _LOG
    backend = str(dataset.get("backend") or keypoints_config.get("backend"))
    if backend not in VIDEO_BACKENDS:
        raise InputError(
            f"{video_path}: a video dataset needs a video keypoints backend "
            f"({', '.join(VIDEO_BACKENDS)}) in its `backend` key, not '{backend}'"
        )
    options = dict((keypoints_config.get("video") or {}).get(backend) or {})
    info = probe_video(video_path)
    calibrated = _camera(dataset, camera_name, info)
    first, last = video_span(info, fps, start, stop)
    detector = make_detector(backend, options)
    try:
        with tqdm(total=last - first, desc=f"{backend} {os.path.basename(video_path)}") as bar:
            dets = detect_video(detector, video_path, first, last, progress=lambda n: bar.update(1))
    finally:
        detector.close()
    repair = bool(
        (keypoints_config.get("video") or {}).get(
            "repair_flips", keypoints_config.get("repair_flips", True)
        )
    )
    out = video_keypoints(dets, fps, start, stop, calibrated, dataset.get("focal_px"), repair)
    found = float((dets.confidence.max(axis=1) > 0).mean())
    log.info(
        "keypoints: %s, frames %d..%d of %d at %.3g fps -> %d frames at %g fps; person found in "
        "%.0f%% of frames; %d flipped frames repaired; camera %s",
        video_path, first, last - 1, info.n_frames, info.fps, stop - start, fps, 100 * found,
        int(out["flipped"].sum()) if repair else 0,
        "calibrated" if calibrated is not None else "estimated from the floor",
    )  # fmt: skip
    config = {
        "backend": backend,
        "layout": dets.layout,
        "options": options,
        "repair_flips": repair,
        "calibration": dataset.get("calibration"),
        "camera_name": camera_name,
        "focal_px": dataset.get("focal_px"),
        "ground_estimate": out["ground"],
    }
    write_artifact(
        out_path,
        stage="keypoints",
        fps=fps,
        datasets=_artifact_datasets(out, dets),
        config=config,
        inputs=[os.fspath(video_path)],
        attrs={
            **dict(metadata or {}),
            "video_path": os.fspath(video_path),
            "video_fps": info.fps,
            "chunk_start": start,
            "chunk_stop": stop,
        },
        float64=["camera/K", "camera/R", "camera/t", "camera/distortion"],
    )
    return out
