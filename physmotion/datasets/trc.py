"""3D keypoint trajectories (OpenSim TRC) as ground truth (docs/datasets.md "Format trc"); the
keypoints backend ``trajectory`` that uses them as 3D detections is
physmotion.keypoints.trajectory.

A TRC holds marker positions, not rotations. ``trc -> metres, z up (the dataset's ``up_axis``,
OpenSim's y by default) -> our 24 joints through a keypoint layout (physmotion.keypoints.layouts:
our own joint names, or Pose2Sim's HALPE_26 / COCO_17 names) -> short gaps filled -> missing leaf
joints placed -> physmotion.datasets.retarget.retarget_positions`` gives the same
:class:`RetargetResult` as a BVH source, so the ingest stage resamples, grounds and chunks it like
motion capture.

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
