"""Precomputed detections: a pose network run elsewhere -> ``keypoints.h5`` (backend
``precomputed``; docs/detections.md has the file schema and a worked example).

Users who run their own 2D/3D pose network hand the workflow one detections file per sequence
(sample sheet column ``detections``) in place of our own keypoints stage. For one chunk:

1. read the file (:func:`physmotion.keypoints.detections_file.read_detections`: HDF5, NPZ or
   JSON lines, one schema) and find its keypoint layout (a registered ``layout`` name, or
   ``keypoint_names`` matched by
   :func:`physmotion.keypoints.layout_names.match_keypoint_names` /
   :func:`~physmotion.keypoints.layout_names.guess_layout`);
2. check its clock against the sequence (:func:`check_span`): the ground truth's source
   duration (ingest artifact) or the video's; a mismatch beyond one frame is an error naming
   the file and the fix;
3. map the layout to our 24 joints and interpolate onto the workflow's grid ``k / fps``
   (:func:`physmotion.keypoints.video.canonical_on_grid`, as for video); frames the file lacks
   and NaN keypoints get confidence 0;
4. complete the 3D for the IK's initial pose only (:func:`initial_keypoints3d`, dataset
   ``keypoints3d_init``): ``keypoints3d`` keeps only what was detected (NaN elsewhere), so no
   fit term sees an invented point;
5. the camera: the file's ``K, R, t`` (Human3.6M: moved into the ground truth's frame by the
   ingest's ground shift), or ``R, t`` estimated from the floor under the detected feet as for
   an uncalibrated video (:func:`physmotion.cameras.ground_plane.estimate_camera_pose`).

:mod:`physmotion.keypoints.detections_file` reads the file and turns our own ``keypoints.h5``
into the format (``scripts/convert_keypoints.py``).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from physmotion.body import skeleton
from physmotion.cameras.camera import Camera, camera_artifact_datasets
from physmotion.cameras.ground_plane import estimate_camera_pose
from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact, write_artifact
from physmotion.io.video import probe_video
from physmotion.keypoints.detections_file import PrecomputedKeypoints, read_detections
from physmotion.keypoints.flips import LIMB_KEYPOINTS, find_and_repair_flips
from physmotion.keypoints.missing_joints import detection_scale, place_missing_joints
from physmotion.keypoints.video import canonical_on_grid

_LOG = logging.getLogger(__name__)

# ---------------------------------------------------------------------------------------------
# The sequence's clock


@dataclass(frozen=True)
class SequenceClock:
    """What a sequence's detections must span: ``frames`` source frames at ``fps`` (frame 0 at
    t = 0), of the file ``source`` (the motion capture or the video)."""

    frames: int
    fps: float
    source: str

    @property
    def duration_s(self) -> float:
        return (self.frames - 1) / self.fps


def check_span(det: PrecomputedKeypoints, clock: SequenceClock, sequence: str = "") -> None:
    """InputError unless the detections span the sequence: their duration ``(frames - 1) /
    fps`` within one frame (of the coarser of the two clocks) of the source's."""
    got = (det.frames - 1) / det.fps
    tolerance = max(1.0 / det.fps, 1.0 / clock.fps) + 1e-6
    if abs(got - clock.duration_s) <= tolerance:
        return
    implied = (det.frames - 1) / clock.duration_s if clock.duration_s > 0 else math.nan
    at_fps = round(clock.duration_s * det.fps) + 1
    raise InputError(
        f"{det.path}: the detections span {det.frames} frames at {det.fps:g} fps = {got:.3f} s, "
        f"but {'sequence ' + sequence + ' ' if sequence else ''}({clock.source}) spans "
        f"{clock.frames} frames at {clock.fps:g} fps = {clock.duration_s:.3f} s. Check the "
        f"file's `fps` (its {det.frames} frames would fit at {implied:.4g} fps) and that it has "
        f"one row per frame of the whole sequence, frame 0 = the sequence's first frame (at "
        f"{det.fps:g} fps that is {at_fps} frames; `frames` and `frame_index` say which rows "
        "are missing)"
    )


# ---------------------------------------------------------------------------------------------
# 3D for the IK's initial pose


def planar_lift(keypoints2d: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(T, 24, 3) pelvis-relative camera-frame 3D from 2D alone, for the IK's start only: the
    keypoints back-projected onto the plane at the pelvis's depth (a flat body, the pose seen in
    the image), that depth chosen so that the body has the template's size (the median over
    frames and bones of template length / length on the unit-depth plane). NaN where the 2D
    keypoint or the frame's pelvis is missing."""
    uv = np.asarray(keypoints2d, dtype=np.float64)
    homog = np.concatenate([uv, np.ones((*uv.shape[:-1], 1))], axis=-1)
    rays = homog @ np.linalg.inv(np.asarray(K, dtype=np.float64)).T  # (T, 24, 3), z = 1
    flat = rays - rays[:, :1]  # pelvis-relative on the unit-depth plane (z = 0)
    unit_lengths = skeleton.bone_lengths_from_joints(flat)
    ok = np.isfinite(unit_lengths) & (unit_lengths > 1e-9)
    ratio = (skeleton.TEMPLATE_BONE_LENGTHS / np.where(ok, unit_lengths, 1.0))[ok]
    depth = float(np.median(ratio)) if ratio.size else 1.0
    return flat * depth


def _fill_in_time(values: np.ndarray) -> np.ndarray:
    """Per joint, frames with a non-finite 3D point linearly interpolated from the others
    (held at the ends); joints never finite stay NaN."""
    out = values.copy()
    frames = np.arange(values.shape[0])
    for j in range(values.shape[1]):
        ok = np.isfinite(values[:, j]).all(-1)
        if ok.any() and not ok.all():
            for d in range(values.shape[2]):
                out[:, j, d] = np.interp(frames, frames[ok], values[ok, j, d])
    return out


def initial_keypoints3d(
    keypoints2d: np.ndarray, keypoints3d: np.ndarray | None, K: np.ndarray, path: str = ""
) -> np.ndarray:
    """(T, 24, 3) finite 3D keypoints for the IK's initial pose (the IK needs every position).

    The detected 3D (a 2D-only file: :func:`planar_lift`) with missing frames interpolated in
    time, and the joints that are never detected (the feet and hands of COCO-17) placed from
    their parent with zero rotation relative to the parent bone: the template bone, scaled to
    the detections, turned as the parent bone is turned from its rest direction in the torso's
    frame (hips and spine). The hand continues the forearm; the foot keeps its rest angle to the
    shank.
    """
    k3 = planar_lift(keypoints2d, K) if keypoints3d is None else np.asarray(keypoints3d, float)
    return place_missing_joints(_fill_in_time(k3), detection_scale(k3), path)


# ---------------------------------------------------------------------------------------------
# The stage


def sequence_clock(ingest: Artifact | None, video_path: str | os.PathLike | None) -> SequenceClock:
    """The source clock: the ingest artifact's motion file, or the video's header."""
    if ingest is not None:
        return SequenceClock(
            int(ingest.attrs["source_frames"]),
            float(ingest.attrs["source_fps"]),
            f"the motion file {ingest.attrs.get('source_file', ingest.path)}",
        )
    if video_path:
        info = probe_video(video_path)
        return SequenceClock(info.n_frames, info.fps, f"the video {video_path}")
    raise InputError("precomputed detections: neither a ground truth nor a video to check against")


def precomputed_keypoints(
    det: PrecomputedKeypoints,
    fps: float,
    start: int,
    stop: int,
    image_size: tuple[int, int] | None = None,
    ground_shift_m: float = 0.0,
    log: logging.Logger | None = None,
    repair_flips: bool = True,
) -> dict[str, Any]:
    """Steps 3-5 of the module docstring for workflow frames ``[start, stop)`` at ``fps``.

    ``image_size``: the video's where the file gives none (else the principal point's double).
    ``ground_shift_m``: lifts the file's world frame into the ground truth's (Human3.6M).
    ``repair_flips``: find whole-body left/right flips over the whole file and swap their labels
    back (:func:`~physmotion.keypoints.flips.find_and_repair_flips`) before the mapping.

    Returns the artifact's arrays (``keypoints2d``, ``keypoints3d``, ``keypoints3d_init``,
    ``confidence``), the ``camera`` (a :class:`~physmotion.cameras.camera.Camera`),
    ``camera_source`` (``file`` or ``estimated``), the floor estimate's ``ground`` diagnostics
    (or None) and ``flipped`` (T,) bool: the chunk's frames whose labels were swapped back.
    """
    log = log or _LOG
    k2_all, k3_all, conf_all = det.full()
    k2_all, k3_all, conf_all, flipped_src = _repaired(det, k2_all, k3_all, conf_all, repair_flips)
    src_t = np.arange(det.frames) / det.fps
    dst_t = np.arange(start, stop) / fps
    nearest = np.clip(np.rint(dst_t * det.fps).astype(np.int64), 0, det.frames - 1)
    k2, k3, conf = canonical_on_grid(
        k2_all, k3_all, conf_all, det.layout, src_t, dst_t, need_3d=False
    )
    if not (conf > 0).any():
        raise InputError(
            f"{det.path}: no keypoint with confidence > 0 in frames {start}..{stop - 1} at "
            f"{fps:g} fps: nothing to fit in this chunk"
        )
    if k3 is None:
        k3 = np.full((*k2.shape[:2], 3), np.nan)
        has_3d = False
    else:
        has_3d = bool(np.isfinite(k3).any())
    init = initial_keypoints3d(k2, k3 if has_3d else None, det.K, det.path)
    size = det.image_size or image_size
    if size is None:  # the principal point at the image centre
        size = (round(2 * det.K[0, 2] + 1), round(2 * det.K[1, 2] + 1))
    ground = None
    if det.R is not None:
        # world_ours = world_file + (0, 0, shift): x_cam = R (X - shift e_z) + t
        t = det.t - ground_shift_m * det.R[:, 2]
        camera = Camera(det.K, det.R, t, size)
        source = "file"
    else:
        if not has_3d:
            raise InputError(
                f"{det.path}: a 2D-only file needs the camera's R and t: the floor cannot be "
                "estimated without 3D keypoints (add camera R, t or keypoints3d)"
            )
        metric = k3 / detection_scale(k3)  # the floor estimate works in metres
        camera, ground = estimate_camera_pose(k2, metric, conf, det.K, size, fps=fps)
        source = "estimated"
    return {
        "keypoints2d": k2,
        "keypoints3d": k3,
        "keypoints3d_init": init,
        "confidence": conf,
        "camera": camera,
        "camera_source": source,
        "has_3d": has_3d,
        "ground": ground,
        "flipped": flipped_src[nearest],
    }


def _repaired(
    det: PrecomputedKeypoints,
    k2: np.ndarray,
    k3: np.ndarray | None,
    conf: np.ndarray,
    repair: bool,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """The file's keypoints (its own layout and rate) with whole-body flips repaired where
    ``repair`` and the layout has the limb keypoints the detection compares; the flipped frames."""
    none = np.zeros(det.frames, dtype=bool)
    if not repair or not set(LIMB_KEYPOINTS) <= set(det.layout.names):
        return k2, k3, conf, none
    world = k3 if k3 is not None else np.full((*k2.shape[:2], 3), np.nan)
    k2, world, conf, flipped = find_and_repair_flips(k2, world, conf, det.layout)
    return k2, (world if k3 is not None else None), conf, flipped


def _video_size(video_path: str | os.PathLike | None) -> tuple[int, int] | None:
    """The video's (width, height), or None without a video."""
    if not video_path:
        return None
    info = probe_video(video_path)
    return (info.width, info.height)


def _artifact_datasets(out: Mapping[str, Any]) -> dict[str, tuple[np.ndarray, str]]:
    """The datasets of the precomputed ``keypoints.h5`` (from :func:`precomputed_keypoints`'s
    output), with units."""
    return {
        "keypoints2d": (out["keypoints2d"], "px (undistorted)"),
        "keypoints3d": (out["keypoints3d"], "m (camera frame, root-relative, up to scale)"),
        "keypoints3d_init": (
            out["keypoints3d_init"],
            "camera frame, root-relative, detections' scale: complete 3D for the IK only",
        ),
        "confidence": (out["confidence"], "1"),
        **camera_artifact_datasets(out["camera"]),
        "flips/repaired": (out["flipped"], "bool: left/right labels swapped back"),
    }


def make_precomputed_keypoints_artifact(
    detections_path: str | os.PathLike,
    out_path: str | os.PathLike,
    fps: float,
    ingest_path: str | os.PathLike | None = None,
    video_path: str | os.PathLike | None = None,
    start: int | None = None,
    stop: int | None = None,
    metadata: Mapping[str, Any] | None = None,
    log: logging.Logger | None = None,
    repair_flips: bool = True,
) -> dict[str, Any]:
    """The ``keypoints`` stage for one chunk of a dataset with ``backend: precomputed``.

    ``ingest_path``: the chunk's ground truth (datasets with one): its source clock, its chunk
    bounds and, for Human3.6M, its ground shift. ``video_path``: a video dataset's video (the
    clock and the image size); ``start``/``stop`` then give the chunk (frames at ``fps``).
    ``repair_flips``: ``keypoints.repair_flips`` (whole-body left/right flips found and undone).
    """
    log = log or _LOG
    fps = float(fps)
    det = read_detections(detections_path, log)
    ingest = Artifact(ingest_path) if ingest_path else None
    attrs = dict(metadata or {})
    sequence = "/".join(str(attrs[k]) for k in ("subject", "sequence") if attrs.get(k))
    check_span(det, sequence_clock(ingest, video_path), sequence)
    shift = 0.0
    if ingest is not None:
        start = int(ingest.attrs["chunk_start"]) if start is None else start
        stop = int(ingest.attrs["chunk_stop"]) if stop is None else stop
        if ingest.attrs.get("source_format") == "h36m":  # the file's camera: Human3.6M's frame
            shift = float(ingest.attrs.get("ground_shift_m", 0.0))
    image_size = _video_size(video_path)
    if start is None or stop is None:
        raise InputError(f"{detections_path}: the chunk's frames are unknown")
    out = precomputed_keypoints(
        det, fps, int(start), int(stop), image_size, shift, log, repair_flips=repair_flips
    )
    if ingest is not None and out["camera_source"] == "estimated":
        log.warning(
            "%s: no camera R, t: the fits run in the frame of the floor estimated under the "
            "feet, not the ground truth's; the estimation metrics compare different frames "
            "(give R, t in the ground truth's world frame, docs/detections.md)",
            detections_path,
        )
    seen = float((out["confidence"] > 0).mean())
    log.info(
        "keypoints: %s, layout %s, %d rows at %g fps -> frames %d..%d at %g fps; %.0f%% of "
        "keypoints confident; %s; camera %s; %d flipped frames repaired",
        detections_path, det.layout.name, len(det.frame_index), det.fps, start, stop - 1, fps,
        100 * seen, "2D + 3D" if out["has_3d"] else "2D only", out["camera_source"],
        int(out["flipped"].sum()),
    )  # fmt: skip
    write_artifact(
        out_path,
        stage="keypoints",
        fps=fps,
        datasets=_artifact_datasets(out),
        config={
            "backend": "precomputed",
            "detections": os.fspath(detections_path),
            "layout": det.layout.name,
            "ground_estimate": out["ground"],
            "repair_flips": bool(repair_flips),
        },
        inputs=[os.fspath(p) for p in (detections_path, ingest_path, video_path) if p],
        attrs={
            **attrs,
            "backend": "precomputed",
            "detections_path": os.fspath(detections_path),
            "detections_fps": det.fps,
            "layout": det.layout.name,
            "camera_source": out["camera_source"],
            "has_keypoints3d": out["has_3d"],
            "chunk_start": int(start),
            "chunk_stop": int(stop),
        },
        float64=["camera/K", "camera/R", "camera/t"],
    )
    return out


# ---------------------------------------------------------------------------------------------
# Start-up checks


def check_detections_listed(config: Mapping[str, Any], chunks: Any) -> None:
    """InputError at start-up for a dataset with ``backend: precomputed`` whose sequences lack
    a detections file (sheet column ``detections``; Human3.6M: the dataset's ``detections``
    pattern)."""
    for name, dataset in config["datasets"].items():
        if dataset.get("backend") != "precomputed" or not dataset.get("enabled", True):
            continue
        rows = chunks[(chunks["dataset"] == name) & (chunks["chunk"] == "c00")]
        missing = rows[rows["detections"] == ""]
        if missing.empty:
            continue
        names = ", ".join((missing["subject"] + "/" + missing["sequence"]).head(5))
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        where = (
            f"give the dataset a `detections` pattern such as '{H36M_DETECTIONS_EXAMPLE}'"
            if dataset["format"] == "h36m"
            else f"add a column `detections` to the sheet {dataset.get('sheet')} naming each "
            "sequence's file relative to the root"
        )
        raise InputError(
            f"dataset {name} (backend precomputed): no detections file for {names}{more}: {where}"
            " (docs/detections.md)"
        )


H36M_DETECTIONS_EXAMPLE = "{subject}/Detections/{take}.{camera}.h5"
"""An example of an h36m dataset's ``detections`` pattern (relative to the root)."""


def h36m_detections_path(
    pattern: str, root: str | os.PathLike, subject: str, take: str, sequence: str, camera: str
) -> str:
    """A Human3.6M take's detections file: the dataset's ``detections`` pattern (fields
    ``{subject}``, ``{take}`` as the files name it, ``{sequence}`` our spelling, ``{camera}``)
    under the root; InputError naming the file if it is missing."""
    try:
        rel = pattern.format(subject=subject, take=take, sequence=sequence, camera=camera)
    except (KeyError, IndexError, ValueError) as exc:
        raise InputError(
            f"h36m: the dataset's detections pattern '{pattern}' has an unknown field ({exc}); "
            "fields: {subject}, {take}, {sequence}, {camera}"
        ) from None
    path = Path(root) / rel
    if not path.is_file():
        raise InputError(
            f"h36m: no detections file for {subject} '{take}' (camera {camera}): looked for "
            f"{path} (the dataset's `detections` pattern '{pattern}')"
        )
    return str(path)
