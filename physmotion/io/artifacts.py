"""HDF5 artifacts: the files stages exchange (SPEC.md "Artifacts").

Every artifact is written atomically: to a temporary file in the same folder, renamed into
place only after it is complete and closed, so a failed stage leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from physmotion import __version__
from physmotion.body import skeleton
from physmotion.io.atomic import atomic_path

METADATA_KEYS: tuple[str, ...] = ("dataset", "subject", "sequence", "action", "split", "chunk")
"""Sequence metadata every per-chunk artifact carries as root attributes."""
CAMERA_KEYS: tuple[str, ...] = ("camera/K", "camera/R", "camera/t", "camera/image_size")

MOTION_UNITS: dict[str, str] = {
    "joints": "m",
    "root_pos": "m",
    "root_quat": "quaternion wxyz",
    "local_quat": "quaternion wxyz",
    "global_quat": "quaternion wxyz",
    "bone_lengths": "m",
}
"""The motion datasets every motion-bearing stage writes (SPEC.md), with their units."""


def motion_datasets(motion: Mapping[str, np.ndarray]) -> dict[str, tuple[np.ndarray, str]]:
    """``write_artifact`` entries for the motion arrays of ``motion`` (all of MOTION_UNITS)."""
    return {name: (motion[name], units) for name, units in MOTION_UNITS.items()}


class ArtifactError(ValueError):
    """An artifact is missing, corrupt or lacks a field; the message names file and field."""


@contextlib.contextmanager
def atomic_h5(path: str | os.PathLike) -> Iterator[h5py.File]:
    """Open ``path`` for writing through a temporary sibling; rename into place on success."""
    with atomic_path(path, suffix=".tmp.h5") as tmp, h5py.File(tmp, "w") as f:
        yield f


def write_artifact(
    path: str | os.PathLike,
    stage: str,
    fps: float,
    datasets: Mapping[str, tuple[np.ndarray, str]],
    config: Mapping[str, Any] | None = None,
    inputs: Sequence[str] = (),
    attrs: Mapping[str, Any] | None = None,
    float64: Sequence[str] = (),
) -> None:
    """Write one stage artifact.

    Args:
        datasets: name -> (array, units). Names may contain ``/`` for groups. Float arrays are
            stored as float32 unless they are float64 already and listed in ``float64``.
        config: the stage's own settings (stored as JSON).
        attrs: extra root attributes (sequence metadata).
    """
    frames = None
    for name, (arr, _) in datasets.items():
        if name in ("joints", "keypoints2d", "root_pos"):
            frames = int(np.asarray(arr).shape[0])
            break
    with atomic_h5(path) as f:
        f.attrs["stage"] = stage
        f.attrs["fps"] = float(fps)
        f.attrs["frames"] = -1 if frames is None else frames
        f.attrs["skeleton"] = skeleton.SKELETON_NAME
        f.attrs["joint_names"] = json.dumps(list(skeleton.JOINT_NAMES))
        f.attrs["physmotion_version"] = __version__
        f.attrs["config"] = json.dumps(dict(config or {}), sort_keys=True, default=str)
        f.attrs["inputs"] = json.dumps([str(p) for p in inputs])
        for key, value in (attrs or {}).items():
            f.attrs[key] = value if not isinstance(value, (dict, list)) else json.dumps(value)
        for name, (arr, units) in datasets.items():
            arr = np.asarray(arr)
            if arr.dtype.kind == "f":
                arr = arr.astype(np.float64 if name in float64 else np.float32)
            ds = f.create_dataset(name, data=arr)
            ds.attrs["units"] = units


class Artifact:
    """Read access to an artifact with errors that name the file and the missing field."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise ArtifactError(f"{self.path}: artifact not found")
        try:
            with h5py.File(self.path, "r") as f:
                self.attrs = {k: _decode(v) for k, v in f.attrs.items()}
                self._names: list[str] = []
                f.visititems(
                    lambda n, o: self._names.append(n) if isinstance(o, h5py.Dataset) else None
                )
        except OSError as exc:
            raise ArtifactError(f"{self.path}: not a readable HDF5 file ({exc})") from exc

    @property
    def fps(self) -> float:
        return float(self.attrs["fps"])

    @property
    def config(self) -> dict:
        return json.loads(self.attrs.get("config", "{}"))

    def __contains__(self, name: str) -> bool:
        return name in self._names

    def names(self) -> list[str]:
        return list(self._names)

    def read(self, name: str, dtype: type = np.float64) -> np.ndarray:
        """Dataset ``name`` as an array (floats cast to ``dtype``)."""
        if name not in self._names:
            raise ArtifactError(
                f"{self.path}: no dataset '{name}' (stage '{self.attrs.get('stage')}'; "
                f"has {', '.join(sorted(self._names))})"
            )
        with h5py.File(self.path, "r") as f:
            arr = f[name][()]
        if isinstance(arr, np.ndarray) and arr.dtype.kind == "f":
            arr = arr.astype(dtype)
        return arr

    def units(self, name: str) -> str:
        with h5py.File(self.path, "r") as f:
            return _decode(f[name].attrs.get("units", ""))


def _decode(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def sequence_attrs(art: Artifact, metadata: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The sequence metadata attributes of ``art`` (dataset, subject, ...), plus ``metadata``."""
    attrs = {k: art.attrs[k] for k in METADATA_KEYS if k in art.attrs}
    attrs.update({k: v for k, v in (metadata or {}).items() if v is not None})
    return attrs


def chunk_title(art: Artifact) -> str:
    """``dataset/subject/sequence/chunk (action, split)`` from an artifact's metadata (the title
    of a chunk's figures and renders)."""
    a = art.attrs
    path = "/".join(str(a.get(k, "?")) for k in ("dataset", "subject", "sequence", "chunk"))
    return f"{path} ({a.get('action', '?')}, {a.get('split', '?')})"


def camera_datasets(art: Artifact) -> dict[str, tuple[np.ndarray, str]]:
    """``camera/*`` datasets of ``art`` with their units, to copy into a downstream artifact."""
    out = {}
    for name in CAMERA_KEYS:
        if name in art:
            out[name] = (art.read(name), art.units(name))
    return out


def artifact_fps(art: Artifact, fps: float | None, log: logging.Logger) -> float:
    """The artifact's ``fps`` (authoritative); a different workflow ``fps`` is logged."""
    in_fps = art.fps
    if fps is not None and abs(float(fps) - in_fps) > 1e-9:
        log.warning(
            "%s: artifact fps %g differs from the workflow fps %g; using the artifact's",
            art.path,
            in_fps,
            float(fps),
        )
    return in_fps


def check_split(art: Artifact, split: str | None, fitted: str) -> None:
    """Raise unless ``art`` belongs to ``split`` (the fitted priors use train subjects only)."""
    actual = art.attrs.get("split")
    if split is not None and actual != split:
        raise ArtifactError(
            f"{art.path}: split '{actual}', but {fitted} is fitted on '{split}' sequences only"
        )
