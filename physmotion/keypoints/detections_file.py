"""The detections file (docs/detections.md): one sequence's keypoints from a pose network run
elsewhere, in HDF5, NPZ or JSON lines with one schema; read and checked into
:class:`PrecomputedKeypoints` (:func:`read_detections`), and written from our own
``keypoints.h5`` (:func:`detections_from_artifact`, :func:`write_detections`,
``scripts/convert_keypoints.py``). The stage that uses it: :mod:`physmotion.keypoints.precomputed`.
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
from physmotion.errors import InputError
from physmotion.io.artifacts import Artifact
from physmotion.keypoints.layout_names import guess_layout, match_keypoint_names
from physmotion.keypoints.layouts import KeypointLayout, get_layout

_LOG = logging.getLogger(__name__)

FORMATS: dict[str, str] = {".h5": "h5", ".hdf5": "h5", ".npz": "npz", ".jsonl": "jsonl"}
"""File suffix -> container of a detections file."""

_CAMERA_NAMES = {"h5": {"K": "camera/K", "R": "camera/R", "t": "camera/t",
                        "image_size": "camera/image_size"}}  # fmt: skip
"""Per container, where the camera fields live (NPZ and JSON lines: the bare names)."""


@dataclass
class PrecomputedKeypoints:
    """One sequence's keypoints as read from a detections file, in the layout's keypoint order.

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


def read_detections(
    path: str | os.PathLike, log: logging.Logger | None = None
) -> PrecomputedKeypoints:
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
    return PrecomputedKeypoints(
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
