"""Precomputed detections: a pose network run elsewhere -> ``keypoints.h5`` (backend
``precomputed``; docs/detections.md has the file schema and a worked example).

Users who run their own 2D/3D pose network hand the workflow one detections file per sequence
(sample sheet column ``detections``) in place of our own keypoints stage. For one chunk:

1. read the file (:func:`read_detections`: HDF5, NPZ or JSON lines, one schema) and find its
   keypoint layout (a registered ``layout`` name, or ``keypoint_names`` matched by
   :func:`physmotion.keypoints.layouts.match_keypoint_names` /
   :func:`~physmotion.keypoints.layouts.guess_layout`);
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

:func:`detections_from_artifact` and :func:`write_detections` turn our own ``keypoints.h5`` into
the format (``scripts/convert_keypoints.py``).
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from physmotion.body import skeleton
from physmotion.cameras.camera import Camera, camera_artifact_datasets
from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact, write_artifact
from physmotion.keypoints.layouts import (
    KeypointLayout,
    detection_scale,
    get_layout,
    guess_layout,
    match_keypoint_names,
    place_missing_joints,
)

_LOG = logging.getLogger(__name__)

FORMATS: dict[str, str] = {".h5": "h5", ".hdf5": "h5", ".npz": "npz", ".jsonl": "jsonl"}
"""File suffix -> container of a detections file."""

_CAMERA_NAMES = {"h5": {"K": "camera/K", "R": "camera/R", "t": "camera/t",
                        "image_size": "camera/image_size"}}  # fmt: skip
"""Per container, where the camera fields live (NPZ and JSON lines: the bare names)."""


@dataclass
class DetectionsFile:
    """One sequence's detections as read from a file, in the layout's keypoint order.

    Attributes:
        path: the file.
        layout: the keypoint layout (registered in :mod:`physmotion.keypoints.layouts`).
        fps: the detections' frame rate.
        frames: frames of the sequence the detections were made on (rows may cover fewer).
        frame_index: (N,) increasing frame number of each row, in ``[0, frames)``.
        keypoints2d: (N, K, 2) pixels (undistorted, the pinhole ``K``); NaN where missing.
        keypoints3d: (N, K, 3) camera axes, root-relative, any scale; None for a 2D-only file.
        confidence: (N, K) in [0, 1]; 0 where the 2D is missing.
        K: (3, 3) intrinsics. R, t: world-to-camera, or None where unknown.
        image_size: (width, height) pixels, or None where the file does not say.
    """

    path: str
    layout: KeypointLayout
    fps: float
    frames: int
    frame_index: np.ndarray
    keypoints2d: np.ndarray
    keypoints3d: np.ndarray | None
    confidence: np.ndarray
    K: np.ndarray
    R: np.ndarray | None
    t: np.ndarray | None
    image_size: tuple[int, int] | None

    def full(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """``(keypoints2d, keypoints3d, confidence)`` with one row per frame of ``frames``:
        NaN and confidence 0 on the frames that have no row."""
        n, k = self.frames, self.layout.num_keypoints
        k2 = np.full((n, k, 2), np.nan)
        k2[self.frame_index] = self.keypoints2d
        conf = np.zeros((n, k))
        conf[self.frame_index] = self.confidence
        k3 = None
        if self.keypoints3d is not None:
            k3 = np.full((n, k, 3), np.nan)
            k3[self.frame_index] = self.keypoints3d
        return k2, k3, conf


# ---------------------------------------------------------------------------------------------
# Reading


def _as_str_list(value: Any) -> list[str]:
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str):
        value = json.loads(value) if value.lstrip().startswith("[") else [value]
    return [v.decode() if isinstance(v, bytes) else str(v) for v in np.asarray(value).ravel()]


def _scalar_str(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        value = value.item()
    return value.decode() if isinstance(value, bytes) else str(value)


def _read_h5(path: Path) -> dict[str, Any]:
    raw: dict[str, Any] = {}
    try:
        with h5py.File(path, "r") as f:
            for name in ("keypoints2d", "keypoints3d", "confidence", "frame_index"):
                if name in f:
                    raw[name] = f[name][()]
            for key, name in _CAMERA_NAMES["h5"].items():
                if name in f:
                    raw[key] = f[name][()]
            for key in ("fps", "frames", "layout", "keypoint_names"):
                if key in f.attrs:
                    raw[key] = f.attrs[key]
            if "keypoint_names" in f and "keypoint_names" not in raw:
                raw["keypoint_names"] = f["keypoint_names"][()]
    except OSError as exc:
        raise InputError(f"{path}: not a readable HDF5 file ({exc})") from exc
    return raw


def _read_npz(path: Path) -> dict[str, Any]:
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as exc:
        raise InputError(
            f"{path}: not a readable NPZ file of plain arrays ({exc}; object arrays are not "
            "read: store names as a string array)"
        ) from exc


def _json_array(value: Any, path: Path, line: int, field: str) -> np.ndarray:
    """A frame's JSON list as a float array: ``null`` for a coordinate or a whole keypoint is
    missing (NaN)."""
    width = {"keypoints2d": 2, "keypoints3d": 3}.get(field)
    try:
        if width is None:  # confidence: a flat list
            return np.array([np.nan if v is None else v for v in value], dtype=np.float64)
        rows = [[np.nan] * width if p is None else [np.nan if v is None else v for v in p]
                for p in value]  # fmt: skip
        arr = np.array(rows, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"{path}, line {line}: `{field}` is not a list of numbers ({exc})"
        ) from exc
    if arr.ndim != 2 or arr.shape[1] != width:
        raise InputError(
            f"{path}, line {line}: `{field}` must be a list of [{', '.join('xyz'[:width])}] "
            f"per keypoint, got shape {arr.shape}"
        )
    return arr


_HEADER_FIELDS = ("fps", "frames", "layout", "keypoint_names", "K", "R", "t", "image_size")
_PER_FRAME = ("keypoints2d", "keypoints3d", "confidence")


def _read_jsonl(path: Path) -> dict[str, Any]:
    """Line 1: a header object; then one object per frame (docs/detections.md)."""
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a readable text file ({exc})") from exc
    header: dict[str, Any] | None = None
    rows: dict[str, list] = {name: [] for name in _PER_FRAME}
    index: list[int] = []
    has: dict[str, bool] = {}  # which optional fields the frame lines carry (all or none)
    position = 0
    for number, text in enumerate(lines, start=1):
        if not text.strip():
            continue
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}, line {number}: not JSON ({exc})") from exc
        if not isinstance(obj, dict):
            raise InputError(f"{path}, line {number}: a JSON object is expected")
        if header is None:
            if "keypoints2d" in obj:
                raise InputError(
                    f"{path}, line {number}: the first line must be the header (fps, layout or "
                    "keypoint_names, K, ...), not a frame"
                )
            unknown = sorted(set(obj) - set(_HEADER_FIELDS) - {"format", "version", "comment"})
            if unknown:
                raise InputError(f"{path}, line {number}: unknown header field(s) {unknown}")
            header = obj
            continue
        person = obj.get("keypoints2d") not in (None, [])  # null or []: nobody in this frame
        for field in ("frame", *(_PER_FRAME[1:] if person else ())):
            if has.setdefault(field, field in obj) != (field in obj):
                raise InputError(
                    f"{path}, line {number}: `{field}` is on some frame lines but not on others"
                )
        frame = obj.get("frame", position)
        position += 1
        if not person:
            continue
        if not isinstance(frame, int):
            raise InputError(f"{path}, line {number}: `frame` must be an integer")
        index.append(frame)
        for field in _PER_FRAME:
            if field in obj:
                rows[field].append(_json_array(obj[field], path, number, field))
    if header is None:
        raise InputError(f"{path}: empty file (a header line and one line per frame expected)")
    if not index:
        raise InputError(f"{path}: no frame line has keypoints2d")
    raw: dict[str, Any] = dict(header)
    for field in _PER_FRAME:
        if rows[field]:
            if len({a.shape for a in rows[field]}) > 1:
                raise InputError(f"{path}: `{field}` has different lengths on different lines")
            raw[field] = np.stack(rows[field])
    raw["frame_index"] = np.asarray(index)
    return raw


_FIELDS = ("keypoints2d", "keypoints3d", "confidence", "frame_index", "fps", "frames", "layout",
           "keypoint_names", "K", "R", "t", "image_size")  # fmt: skip


def _array(raw: Mapping[str, Any], key: str, shape: tuple, path: Path, where: str) -> np.ndarray:
    arr = np.asarray(raw[key], dtype=np.float64)
    if arr.shape != shape:
        raise InputError(f"{path}: `{where}` has shape {arr.shape}, expected {shape}")
    return arr


def _layout(
    raw: Mapping[str, Any], n_columns: int, path: Path
) -> tuple[KeypointLayout, np.ndarray]:
    """The layout and, per layout keypoint, its column in the file (-1: absent)."""
    names = _as_str_list(raw["keypoint_names"]) if "keypoint_names" in raw else None
    if names is not None and len(names) != n_columns:
        raise InputError(f"{path}: {len(names)} keypoint_names for {n_columns} keypoints per frame")
    if "layout" in raw:
        name = _scalar_str(raw["layout"])
        try:
            layout = get_layout(name)
        except KeyError as exc:
            raise InputError(f"{path}: layout: {exc.args[0]}") from None
    elif names is not None:
        try:
            layout = guess_layout(names)
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None
    else:
        raise InputError(
            f"{path}: neither `layout` (a registered name: physmotion24, coco17, halpe26, "
            "h36m17, ...) nor `keypoint_names` is given: the keypoints cannot be identified"
        )
    if names is None:
        if n_columns != layout.num_keypoints:
            raise InputError(
                f"{path}: layout {layout.name} has {layout.num_keypoints} keypoints, the file "
                f"{n_columns} per frame (give `keypoint_names` if the columns are a subset)"
            )
        return layout, np.arange(n_columns)
    columns = match_keypoint_names(layout, names)
    if not (columns >= 0).any():
        raise InputError(f"{path}: none of keypoint_names is a keypoint of layout {layout.name}")
    return layout, columns


def _select(values: np.ndarray, columns: np.ndarray, fill: float) -> np.ndarray:
    """File columns -> layout order (absent keypoints ``fill``)."""
    out = values[:, np.maximum(columns, 0)]
    out[:, columns < 0] = fill
    return out


def _camera_fields(
    raw: Mapping[str, Any], path: Path, fmt: str
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, tuple[int, int] | None]:
    """``K``, ``R``, ``t`` (None where unknown) and the image size (None where not given)."""
    where = _CAMERA_NAMES.get(fmt, {})
    if "K" not in raw:
        raise InputError(
            f"{path}: no camera intrinsics `{where.get('K', 'K')}` (3x3, pixels): the 2D "
            "keypoints cannot be related to 3D without them"
        )
    K = _array(raw, "K", (3, 3), path, where.get("K", "K"))
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(f"{path}: `{where.get('K', 'K')}` needs positive finite focal lengths")
    if ("R" in raw) != ("t" in raw):
        raise InputError(f"{path}: give both camera R and t (world to camera), or neither")
    R = t = None
    if "R" in raw:
        R = _array(raw, "R", (3, 3), path, where.get("R", "R"))
        t = _array(raw, "t", (3,), path, where.get("t", "t"))
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
            raise InputError(
                f"{path}: `{where.get('R', 'R')}` is not a rotation matrix (orthonormal, det +1)"
            )
    image_size = None
    if "image_size" in raw:
        size = np.asarray(raw["image_size"]).ravel()
        if size.shape != (2,) or not (size > 0).all():
            raise InputError(f"{path}: `{where.get('image_size', 'image_size')}` must be [w, h]")
        image_size = (int(size[0]), int(size[1]))
    return K, R, t, image_size


def read_detections(path: str | os.PathLike, log: logging.Logger | None = None) -> DetectionsFile:
    """Read and check a detections file (HDF5 ``.h5``/``.hdf5``, ``.npz``, ``.jsonl``).

    Every problem is an ``InputError`` naming the file and the field. Non-finite coordinates
    become NaN with confidence 0; confidence is clipped to [0, 1] (absent: 1 where the 2D is
    finite).
    """
    log = log or _LOG
    path = Path(path)
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise InputError(
            f"{path}: unknown detections format '{path.suffix}' (known: "
            f"{', '.join(sorted(FORMATS))}; docs/detections.md)"
        )
    if not path.is_file():
        raise InputError(f"{path}: detections file not found")
    raw = {"h5": _read_h5, "npz": _read_npz, "jsonl": _read_jsonl}[fmt](path)
    if "keypoints2d" not in raw:
        raise InputError(f"{path}: no `keypoints2d` (frames, keypoints, 2) in pixels")
    k2 = np.asarray(raw["keypoints2d"], dtype=np.float64)
    if k2.ndim != 3 or k2.shape[2] != 2 or k2.shape[0] == 0:
        raise InputError(f"{path}: `keypoints2d` has shape {k2.shape}, expected (T, K, 2)")
    n, k = k2.shape[:2]
    k3 = (
        _array(raw, "keypoints3d", (n, k, 3), path, "keypoints3d") if "keypoints3d" in raw else None
    )
    if "confidence" in raw:
        conf = _array(raw, "confidence", (n, k), path, "confidence")
        if np.nanmax(conf, initial=0.0) > 1.0 + 1e-6:
            log.warning("%s: confidence up to %.3g, clipped to [0, 1]", path, np.nanmax(conf))
        conf = np.clip(np.nan_to_num(conf, nan=0.0), 0.0, 1.0)
    else:
        conf = np.ones((n, k))
    k2 = np.where(np.isfinite(k2), k2, np.nan)
    if k3 is not None:
        k3 = np.where(np.isfinite(k3), k3, np.nan)
    conf = np.where(np.isfinite(k2).all(-1), conf, 0.0)

    if "fps" not in raw:
        raise InputError(f"{path}: no `fps` (the detections' frame rate)")
    fps = float(np.asarray(raw["fps"]).item())
    if not (math.isfinite(fps) and fps > 0):
        raise InputError(f"{path}: fps {fps} must be positive")
    index = np.asarray(raw.get("frame_index", np.arange(n)))
    if index.shape != (n,) or (index.size and not np.all(index == np.round(index))):
        raise InputError(f"{path}: `frame_index` must be ({n},) integers, one per row")
    index = index.astype(np.int64)
    if index.min() < 0 or (np.diff(index) <= 0).any():
        raise InputError(f"{path}: `frame_index` must be non-negative and strictly increasing")
    frames = int(np.asarray(raw["frames"]).item()) if "frames" in raw else int(index[-1]) + 1
    if frames <= index[-1]:
        raise InputError(f"{path}: frame_index goes to {index[-1]}, beyond `frames` = {frames}")

    layout, columns = _layout(raw, k, path)
    K, R, t, image_size = _camera_fields(raw, path, fmt)
    _check_pixels(k2, image_size, path)
    return DetectionsFile(
        path=str(path),
        layout=layout,
        fps=fps,
        frames=frames,
        frame_index=index,
        keypoints2d=_select(k2, columns, np.nan),
        keypoints3d=None if k3 is None else _select(k3, columns, np.nan),
        confidence=_select(conf, columns, 0.0),
        K=K,
        R=R,
        t=t,
        image_size=image_size,
    )


def _check_pixels(k2: np.ndarray, image_size: tuple[int, int] | None, path: Path) -> None:
    """Normalised image coordinates (0..1) instead of pixels are a common export mistake."""
    finite = k2[np.isfinite(k2).all(-1)]
    if image_size is None or finite.size == 0 or max(image_size) <= 50:
        return
    if np.abs(finite).max() <= 2.0:
        raise InputError(
            f"{path}: every keypoints2d coordinate is within [-2, 2] for a {image_size[0]}x"
            f"{image_size[1]} image: they look normalised; give pixels"
        )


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


def check_span(det: DetectionsFile, clock: SequenceClock, sequence: str = "") -> None:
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
        from physmotion.io.video import probe_video

        info = probe_video(video_path)
        return SequenceClock(info.n_frames, info.fps, f"the video {video_path}")
    raise InputError("precomputed detections: neither a ground truth nor a video to check against")


def precomputed_keypoints(
    det: DetectionsFile,
    fps: float,
    start: int,
    stop: int,
    image_size: tuple[int, int] | None = None,
    ground_shift_m: float = 0.0,
    log: logging.Logger | None = None,
) -> dict[str, Any]:
    """Steps 3-5 of the module docstring for workflow frames ``[start, stop)`` at ``fps``.

    ``image_size``: the video's where the file gives none (else the principal point's double).
    ``ground_shift_m``: lifts the file's world frame into the ground truth's (Human3.6M).

    Returns the artifact's arrays (``keypoints2d``, ``keypoints3d``, ``keypoints3d_init``,
    ``confidence``), the ``camera`` (a :class:`~physmotion.cameras.camera.Camera`),
    ``camera_source``
    (``file`` or ``estimated``) and the floor estimate's ``ground`` diagnostics (or None).
    """
    from physmotion.keypoints.video import canonical_on_grid

    log = log or _LOG
    k2_all, k3_all, conf_all = det.full()
    src_t = np.arange(det.frames) / det.fps
    dst_t = np.arange(start, stop) / fps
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
        from physmotion.cameras.ground_plane import estimate_camera_pose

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
) -> dict[str, Any]:
    """The ``keypoints`` stage for one chunk of a dataset with ``backend: precomputed``.

    ``ingest_path``: the chunk's ground truth (datasets with one): its source clock, its chunk
    bounds and, for Human3.6M, its ground shift. ``video_path``: a video dataset's video (the
    clock and the image size); ``start``/``stop`` then give the chunk (frames at ``fps``).
    """
    log = log or _LOG
    fps = float(fps)
    det = read_detections(detections_path, log)
    ingest = Artifact(ingest_path) if ingest_path else None
    attrs = dict(metadata or {})
    sequence = "/".join(str(attrs[k]) for k in ("subject", "sequence") if attrs.get(k))
    check_span(det, sequence_clock(ingest, video_path), sequence)
    shift, image_size = 0.0, None
    if ingest is not None:
        start = int(ingest.attrs["chunk_start"]) if start is None else start
        stop = int(ingest.attrs["chunk_stop"]) if stop is None else stop
        if ingest.attrs.get("source_format") == "h36m":  # the file's camera: Human3.6M's frame
            shift = float(ingest.attrs.get("ground_shift_m", 0.0))
    if video_path:
        from physmotion.io.video import probe_video

        info = probe_video(video_path)
        image_size = (info.width, info.height)
    if start is None or stop is None:
        raise InputError(f"{detections_path}: the chunk's frames are unknown")
    out = precomputed_keypoints(det, fps, int(start), int(stop), image_size, shift, log)
    camera: Camera = out["camera"]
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
        "keypoints confident; %s; camera %s",
        detections_path, det.layout.name, len(det.frame_index), det.fps, start, stop - 1, fps,
        100 * seen, "2D + 3D" if out["has_3d"] else "2D only", out["camera_source"],
    )  # fmt: skip
    datasets = {
        "keypoints2d": (out["keypoints2d"], "px (undistorted)"),
        "keypoints3d": (out["keypoints3d"], "m (camera frame, root-relative, up to scale)"),
        "keypoints3d_init": (
            out["keypoints3d_init"],
            "camera frame, root-relative, detections' scale: complete 3D for the IK only",
        ),
        "confidence": (out["confidence"], "1"),
        **camera_artifact_datasets(camera),
    }
    write_artifact(
        out_path,
        stage="keypoints",
        fps=fps,
        datasets=datasets,
        config={
            "backend": "precomputed",
            "detections": os.fspath(detections_path),
            "layout": det.layout.name,
            "ground_estimate": out["ground"],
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
# Writing (our keypoints.h5 -> a detections file)


def detections_from_artifact(
    keypoints_path: str | os.PathLike, first_frame: int | None = None, frames: int | None = None
) -> dict[str, Any]:
    """The fields of a detections file (layout ``physmotion24``) from our ``keypoints.h5``.

    ``first_frame``: the sequence frame of the artifact's frame 0 (default: its ``chunk_start``
    attribute, else 0); ``frames``: the sequence's frame count (default: ``first_frame`` + its
    frames).
    """
    art = Artifact(keypoints_path)
    k2 = art.read("keypoints2d")
    first = int(art.attrs.get("chunk_start", 0)) if first_frame is None else int(first_frame)
    out: dict[str, Any] = {
        "keypoints2d": k2,
        "keypoints3d": art.read("keypoints3d"),
        "confidence": art.read("confidence"),
        "layout": skeleton.SKELETON_NAME,
        "fps": art.fps,
        "frames": first + len(k2) if frames is None else int(frames),
        "K": art.read("camera/K"),
        "R": art.read("camera/R"),
        "t": art.read("camera/t"),
        "image_size": art.read("camera/image_size").astype(np.int64),
    }
    if first or out["frames"] != len(k2):
        out["frame_index"] = first + np.arange(len(k2))
    return out


def _jsonable(arr: np.ndarray) -> Any:
    """NaN -> null; floats as Python floats (repr round-trips exactly)."""
    a = np.asarray(arr)
    if a.dtype.kind == "f":
        return [_jsonable(x) for x in a] if a.ndim else (None if not np.isfinite(a) else float(a))
    return a.tolist()


def write_detections(
    path: str | os.PathLike, fields: Mapping[str, Any], fmt: str | None = None
) -> Path:
    """Write ``fields`` (the names of :func:`read_detections`) as a detections file: ``h5``,
    ``npz`` or ``jsonl`` (default: from the suffix)."""
    path = Path(path)
    fmt = fmt or FORMATS.get(path.suffix.lower())
    if fmt not in ("h5", "npz", "jsonl"):
        raise InputError(f"{path}: unknown detections format {fmt!r} (h5, npz, jsonl)")
    unknown = sorted(set(fields) - set(_FIELDS))
    if unknown:
        raise InputError(f"detections fields {', '.join(unknown)} are not in the schema")
    per_frame = ("keypoints2d", "keypoints3d", "confidence", "frame_index")
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "npz":
        np.savez(path, **{k: np.asarray(v) for k, v in fields.items()})
    elif fmt == "h5":
        with h5py.File(path, "w") as f:
            for key, value in fields.items():
                if key in per_frame:
                    f.create_dataset(key, data=np.asarray(value))
                elif key in _CAMERA_NAMES["h5"]:
                    f.create_dataset(_CAMERA_NAMES["h5"][key], data=np.asarray(value))
                else:
                    f.attrs[key] = value if not isinstance(value, list) else json.dumps(value)
    else:
        header = {"format": "physmotion-detections", "version": 1}
        header |= {k: _jsonable(v) for k, v in fields.items() if k not in per_frame}
        index = np.asarray(fields.get("frame_index", np.arange(len(fields["keypoints2d"]))))
        with open(path, "w") as f:
            f.write(json.dumps(header) + "\n")
            for row, frame in enumerate(index):
                line = {"frame": int(frame)}
                for key in ("keypoints2d", "keypoints3d", "confidence"):
                    if key in fields:
                        line[key] = _jsonable(np.asarray(fields[key])[row])
                f.write(json.dumps(line) + "\n")
    return path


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
