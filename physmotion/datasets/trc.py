"""3D keypoint trajectories (OpenSim TRC) as ground truth and as 3D detections (docs/datasets.md
"Format trc").

A TRC holds marker positions, not rotations. ``trc -> metres, z up (the dataset's ``up_axis``,
OpenSim's y by default) -> our 24 joints through a keypoint layout (physmotion.keypoints.layouts:
our own
joint names, or Pose2Sim's HALPE_26 / COCO_17 names) -> short gaps filled -> missing leaf joints
placed -> physmotion.datasets.retarget.retarget_positions`` gives the same :class:`RetargetResult`
as a
BVH source, so the ingest stage resamples, grounds and chunks it like motion capture.

Documented fallbacks:

* **Gaps** (NaN or empty fields: a marker not seen): filled by linear interpolation in time
  where the gap lasts at most ``max_gap_s`` (default 0.1 s); a longer gap, or a joint missing
  at the first or last frame for longer than that, is an InputError naming the joint, the
  frames and the fix (fill it in your capture software, cut the trial, or raise
  ``max_gap_s``).
* **Joints the layout lacks** (COCO-17 has no feet or hands, HALPE-26 no hands): only leaf
  joints (head, feet, hands) may be missing. Each is placed with zero rotation relative to its
  parent bone (``missing_joints.place_missing_joints``, shared with the precomputed backend): the
  template bone, scaled by the body's size, turned as the parent bone is turned from its rest
  direction in the torso's frame. A missing non-leaf joint is an InputError.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from physmotion.body import skeleton
from physmotion.datasets.retarget import RetargetResult, axis_conversion, retarget_positions
from physmotion.errors import InputError
from physmotion.io.trc import Trc, read_trc, unit_to_m
from physmotion.keypoints.layout_names import guess_layout, match_keypoint_names
from physmotion.keypoints.layouts import KeypointLayout, get_layout, to_canonical
from physmotion.keypoints.missing_joints import detection_scale, place_missing_joints

DEFAULT_MAX_GAP_S = 0.1
"""Longest marker gap (s) that is filled by interpolation."""

LEAF_JOINTS: tuple[str, ...] = tuple(
    skeleton.JOINT_NAMES[j] for j in range(skeleton.NUM_JOINTS) if not skeleton.children(j)
)


@dataclass(frozen=True)
class TrcJoints:
    """A TRC's points on our 24 joints, world frame (z up, metres), at the file's rate.

    Attributes:
        joints: (F, 24, 3), NaN where a joint is missing or not seen. observed: (F, 24) bool
            (the layout has the joint and the file has it in that frame). times: (F,) s.
        rate: Hz. layout: the layout's name. unit_m: metres per file unit. axes: (3, 3) file
            axes -> world.
    """

    joints: np.ndarray
    observed: np.ndarray
    times: np.ndarray
    rate: float
    layout: str
    unit_m: float
    axes: np.ndarray


def trc_layout(trc: Trc, name: str | None) -> KeypointLayout:
    """The layout a TRC's markers follow: the given name, or the best match of the names."""
    if name and name != "auto":
        return get_layout(name)
    return guess_layout(trc.marker_names)


def trc_joints(path: str | os.PathLike, options: Mapping[str, Any]) -> TrcJoints:
    """Read a TRC and map its markers onto our joints (module docstring).

    Options (the dataset's trc keys): ``up_axis`` (y | z; default y, OpenSim's),
    ``length_unit_m`` (metres per file unit; default from the file's ``Units``), ``layout``
    (a registered layout name or ``auto``; default auto).
    """
    trc = read_trc(path)
    unit = options.get("length_unit_m")
    unit_m = float(unit) if unit else unit_to_m(trc.units, trc.path)
    axes = axis_conversion(str(options.get("up_axis", "y")))
    try:
        layout = trc_layout(trc, options.get("layout"))
    except KeyError as exc:
        raise InputError(f"{trc.path}: {exc.args[0]} (dataset key `layout`)") from None
    except InputError as exc:
        raise InputError(f"{trc.path}: {exc} (or set the dataset's `layout`)") from None
    index = match_keypoint_names(layout, trc.marker_names)
    if (index < 0).all():
        raise InputError(
            f"{trc.path}: none of the markers ({', '.join(trc.marker_names[:8])}, ...) is a "
            f"keypoint of layout {layout.name}; set the dataset's `layout`"
        )
    points = np.full((trc.n_frames, layout.num_keypoints, 3), np.nan)
    points[:, index >= 0] = trc.positions[:, index[index >= 0]]
    points = (points * unit_m) @ axes.T
    confidence = np.isfinite(points).all(axis=-1).astype(np.float64)
    joints, conf = to_canonical(points, confidence, layout)
    return TrcJoints(joints, conf > 0, trc.times.copy(), trc.data_rate, layout.name, unit_m, axes)


def fill_gaps(
    joints: np.ndarray, rate: float, max_gap_s: float, where: str
) -> tuple[np.ndarray, int]:
    """Linear interpolation over gaps of at most ``max_gap_s`` per joint (module docstring).

    Joints with no observed frame at all are left NaN (the layout lacks them). Returns the
    filled joints and the number of filled (frame, joint) entries.
    """
    out = np.array(joints, dtype=np.float64, copy=True)
    seen = np.isfinite(out).all(axis=-1)  # (F, 24)
    frames = np.arange(out.shape[0])
    max_gap = int(np.floor(max_gap_s * rate + 1e-9))
    filled = 0
    for j in range(out.shape[1]):
        ok = seen[:, j]
        if ok.all() or not ok.any():
            continue
        missing = ~ok
        starts = np.flatnonzero(missing & ~np.r_[False, missing[:-1]])
        stops = np.flatnonzero(missing & ~np.r_[missing[1:], False]) + 1
        longest = int((stops - starts).max())
        if longest > max_gap:  # (a gap at either end is held at the nearest seen value)
            s, e = next((s, e) for s, e in zip(starts, stops, strict=True) if e - s == longest)
            raise InputError(
                f"{where}: joint {skeleton.JOINT_NAMES[j]} is missing in frames {s + 1}-{e} "
                f"({(e - s) / rate:.3g} s), longer than max_gap_s = {max_gap_s:g} s: fill the "
                "gap in your capture software, cut the trial, or raise the dataset's "
                "`max_gap_s`"
            )
        for d in range(3):
            out[missing, j, d] = np.interp(frames[missing], frames[ok], out[ok, j, d])
        filled += int(missing.sum())
    return out, filled


def place_missing_leaves(joints: np.ndarray, where: str) -> tuple[np.ndarray, list[str]]:
    """Place the leaf joints a layout lacks (module docstring); InputError for other joints."""
    present = np.isfinite(joints).all(axis=-1).all(axis=0)  # (24,)
    missing = [skeleton.JOINT_NAMES[j] for j in np.flatnonzero(~present)]
    not_leaf = [n for n in missing if n not in LEAF_JOINTS]
    if not_leaf:
        raise InputError(
            f"{where}: the layout gives no {', '.join(not_leaf)}; a TRC used as motion needs "
            f"every joint but the leaves ({', '.join(LEAF_JOINTS)}): use a layout with those "
            "markers (docs/datasets.md 'Format trc')"
        )
    if not missing:
        return joints, []
    return place_missing_joints(joints, detection_scale(joints), where), missing


def retarget_trc(
    path: str | os.PathLike, options: Mapping[str, Any]
) -> tuple[RetargetResult, TrcJoints, dict[str, Any]]:
    """A TRC on the canonical skeleton at its own rate (for the ingest stage), the mapped
    joints, and what was done (``filled_entries``, ``placed_joints``, ``layout``) and the
    file's first time (``start_time_s``)."""
    where = os.fspath(path)
    tj = trc_joints(path, options)
    max_gap = float(options.get("max_gap_s", DEFAULT_MAX_GAP_S))
    joints, filled = fill_gaps(tj.joints, tj.rate, max_gap, where)
    joints, placed = place_missing_leaves(joints, where)
    ret = retarget_positions(joints, tj.rate, f"trc:{tj.layout}", where)
    info = {
        "filled_entries": filled,
        "placed_joints": placed,
        "layout": tj.layout,
        "start_time_s": float(tj.times[0]),
    }
    return ret, tj, info


# ---------------------------------------------------------------------------------------------
# Backend `trajectory`: the TRC's trajectories as 3D detections
# ---------------------------------------------------------------------------------------------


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
    from physmotion.cameras.camera import (
        DEFAULT_CAMERA,
        camera_artifact_datasets,
        camera_from_config,
        world_to_camera,
    )
    from physmotion.io.artifacts import Artifact, artifact_fps, sequence_attrs, write_artifact
    from physmotion.keypoints.simulated import KeypointsConfig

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
