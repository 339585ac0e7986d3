"""The ingest stage: motion-capture file -> canonical skeleton at the working frame rate.

``parse (physmotion.io.bvh; Human3.6M positions: physmotion.datasets.h36m) -> retarget
(physmotion.datasets.retarget) -> resample local rotations and the root
(physmotion.signal.resample) -> forward
kinematics -> ground placement -> chunk``.

Ground placement (SPEC.md "Units and frames"): z = 0 is put under the bottoms of the foot boxes
during stance. A foot is in stance in a frame where its lowest contact point moves slower than
``ingest.stance_speed_mps``; per frame the ground candidate is the lowest contact point of the
feet in stance, and the ground is the median of the candidates over the sequence. The
dataset's ``ground_offset_m`` is then added to every height (the ground ends up at
``z = ground_offset_m``; 0 by default). A sequence with no stance frame at all falls back to the
lowest contact point over the whole sequence.

Floor levelling (BVH sources; ``ingest.level_floor``): some motion-capture takes have a floor
that is not level in the file's frame (CMU 07_01: the stance feet 6 cm lower at the far end of
a 3.2 m walk). Our ground is the plane z = 0, so before the ground is placed the sequence is
turned about a horizontal axis through the stance candidates' mean until the plane through
them is level (:func:`floor_normal`, :func:`level_floor`). Only tilts the candidates can
measure are removed: along each horizontal direction in which they spread at least
``level_min_span_m``, and only up to ``level_max_tilt_deg`` (a steeper fit is a ramp or
stairs: left as it is). The attributes ``floor_tilt_deg`` and ``floor_levelled`` record what
was measured and done. Human3.6M (its calibrated cameras see the floor in the file's frame)
and TRC sources (a calibrated lab floor, force plates in that frame) are not levelled.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from physmotion.body import contacts
from physmotion.body.kinematics import forward_kinematics_np
from physmotion.body.rotations import quat_between, quat_mul, quat_to_matrix
from physmotion.datasets.retarget import RetargetOptions, RetargetResult, retarget
from physmotion.errors import InputError
from physmotion.io.artifacts import METADATA_KEYS, MOTION_UNITS, write_artifact
from physmotion.io.bvh import frame_rate, read_bvh, read_bvh_header
from physmotion.signal.resample import resample_motion, resample_signal, resampled_frame_count

DEFAULT_LOWPASS_HZ = 12.0
DEFAULT_STANCE_SPEED_MPS = 0.2
DEFAULT_LEVEL_MIN_SPAN_M = 1.0
DEFAULT_LEVEL_MAX_TILT_DEG = 5.0


def _source_frames(n_frames: int, skeleton_options: Mapping[str, Any], path: Any) -> int:
    drop = 1 if skeleton_options.get("drop_first_frame", False) else 0
    n = n_frames - drop
    if n < 2:
        raise InputError(
            f"{path}: {n_frames} frame(s) in the file"
            + (" (frame 0, a T-pose, is dropped)" if drop else "")
            + f", {max(n, 0)} usable; at least 2 source frames are needed"
        )
    return n


def sequence_frame_count(
    path: str | os.PathLike, skeleton_options: Mapping[str, Any], fps: float
) -> int:
    """Frames :func:`ingest_sequence` produces at ``fps``, from the file header alone."""
    if skeleton_options.get("format") == "trc":
        from physmotion.io.trc import trc_frame_count

        n, rate = trc_frame_count(path)
        return resampled_frame_count(_source_frames(n, {}, path), rate, fps)
    n_frames, frame_time = read_bvh_header(path)
    n = _source_frames(n_frames, skeleton_options, path)
    return resampled_frame_count(n, frame_rate(frame_time), fps)


def stance_candidates(
    joints: np.ndarray,
    global_quat: np.ndarray,
    bone_lengths: np.ndarray,
    fps: float,
    stance_speed_mps: float = DEFAULT_STANCE_SPEED_MPS,
) -> tuple[np.ndarray, np.ndarray]:
    """Per frame the ground candidate (module docstring): (T, 3) the lowest contact point of the
    feet in stance (NaN in a frame without a stance foot), and (T, 3) the lowest contact point
    of the frame (the fallback of a sequence without stance).

    Args:
        joints: (T, 24, 3) world joint positions; global_quat: (T, 24, 4); bone_lengths: (23,).
    """
    points = contacts.contact_points(
        torch.as_tensor(joints, dtype=torch.float64),
        torch.as_tensor(global_quat, dtype=torch.float64),
        torch.as_tensor(bone_lengths, dtype=torch.float64),
    ).numpy()
    t = points.shape[0]
    feet = points.reshape(t, 2, 4, 3)  # left, right
    lowest = np.argmin(feet[..., 2], axis=-1)  # (T, 2) index of each foot's lowest corner
    if t >= 2:
        speed = np.linalg.norm(np.gradient(feet, axis=0), axis=-1) * fps  # (T, 2, 4)
    else:
        speed = np.zeros(feet.shape[:-1])
    low = np.take_along_axis(feet, lowest[..., None, None], axis=2)[:, :, 0]  # (T, 2, 3)
    low_speed = np.take_along_axis(speed, lowest[..., None], axis=-1)[..., 0]  # (T, 2)
    stance = low_speed < stance_speed_mps
    z = np.where(stance, low[..., 2], np.inf)
    foot = np.argmin(z, axis=-1)  # (T,) the lower stance foot
    candidate = low[np.arange(t), foot]
    candidate[~np.isfinite(z.min(axis=-1))] = np.nan
    frame_lowest = low[np.arange(t), np.argmin(low[..., 2], axis=-1)]
    return candidate, frame_lowest


def place_ground(
    joints: np.ndarray,
    global_quat: np.ndarray,
    bone_lengths: np.ndarray,
    fps: float,
    stance_speed_mps: float = DEFAULT_STANCE_SPEED_MPS,
) -> tuple[float, float]:
    """Height of the ground under the foot boxes, and the fraction of frames with a stance foot.

    Args:
        joints: (T, 24, 3) world joint positions; global_quat: (T, 24, 4); bone_lengths: (23,).
    """
    candidate, frame_lowest = stance_candidates(
        joints, global_quat, bone_lengths, fps, stance_speed_mps
    )
    has_stance = np.isfinite(candidate[:, 2])
    if not has_stance.any():
        return float(frame_lowest[:, 2].min()), 0.0
    return float(np.median(candidate[has_stance, 2])), float(has_stance.mean())


def floor_normal(
    points: np.ndarray, min_span_m: float = DEFAULT_LEVEL_MIN_SPAN_M
) -> tuple[np.ndarray, int]:
    """The up normal of the floor under ground points (N, 3), and in how many horizontal
    directions (0-2) they constrain its tilt.

    The points' horizontal principal directions whose extent (5th to 95th percentile) is at
    least ``min_span_m`` get a slope each: ``z = c + sum_k a_k u_k . (xy - mean)`` by least
    squares, refitted once without the points more than 3 robust standard deviations (1.4826
    MAD, at least 5 mm) off the first fit (a foot box's corner dipping in push-off). A walk in a
    straight line constrains the tilt along it only; a person standing still none (normal
    ``(0, 0, 1)``).
    """
    p = np.asarray(points, dtype=np.float64)
    p = p[np.isfinite(p).all(axis=1)]
    up = np.array([0.0, 0.0, 1.0])
    if len(p) < 3:
        return up, 0
    xy = p[:, :2] - p[:, :2].mean(axis=0)
    _, _, axes = np.linalg.svd(xy, full_matrices=False)  # rows: principal directions
    coords = xy @ axes.T  # (N, 2)
    extent = np.percentile(coords, 95, axis=0) - np.percentile(coords, 5, axis=0)
    used = [k for k in range(2) if extent[k] >= min_span_m]
    if not used:
        return up, 0
    design = np.column_stack([np.ones(len(p)), coords[:, used]])
    keep = np.ones(len(p), dtype=bool)
    for _ in range(2):
        coef = np.linalg.lstsq(design[keep], p[keep, 2], rcond=None)[0]
        residual = p[:, 2] - design @ coef
        mad = np.median(np.abs(residual[keep] - np.median(residual[keep])))
        keep = np.abs(residual) <= max(3.0 * 1.4826 * mad, 0.005)
    gradient = axes[used].T @ coef[1:]  # dz/dx, dz/dy
    normal = np.array([-gradient[0], -gradient[1], 1.0])
    return normal / np.linalg.norm(normal), len(used)


def level_floor(
    motion: dict[str, np.ndarray],
    fps: float,
    stance_speed_mps: float,
    min_span_m: float = DEFAULT_LEVEL_MIN_SPAN_M,
    max_tilt_deg: float = DEFAULT_LEVEL_MAX_TILT_DEG,
) -> dict[str, Any]:
    """Turn ``motion`` (``root_pos``, ``root_quat``, ``local_quat``, ``bone_lengths``,
    ``source_joints``; ``joints`` and ``global_quat`` are recomputed) in place so that the plane
    through its stance candidates is level (module docstring). Returns what was done:
    ``floor_tilt_deg`` (the tilt measured) and ``floor_levelled`` (whether it was removed)."""
    candidate, _ = stance_candidates(
        motion["joints"], motion["global_quat"], motion["bone_lengths"], fps, stance_speed_mps
    )
    normal, directions = floor_normal(candidate, min_span_m)
    tilt = float(np.degrees(np.arccos(np.clip(normal[2], -1.0, 1.0))))
    done = {"floor_tilt_deg": tilt, "floor_levelled": False}
    if directions == 0 or tilt == 0.0 or tilt > max_tilt_deg:
        return done
    q = quat_between(torch.as_tensor(normal), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    pivot = np.nanmean(candidate, axis=0)
    turn = quat_to_matrix(q).numpy()
    for name in ("root_pos", "source_joints"):
        motion[name] = (motion[name] - pivot) @ turn.T + pivot
    motion["root_quat"] = quat_mul(
        q.expand(motion["root_quat"].shape), torch.as_tensor(motion["root_quat"])
    ).numpy()
    motion["joints"], motion["global_quat"] = forward_kinematics_np(
        motion["root_pos"], motion["root_quat"], motion["local_quat"], motion["bone_lengths"]
    )
    done["floor_levelled"] = True
    return done


def retarget_source(
    path: str | os.PathLike,
    skeleton_options: Mapping[str, Any],
    ingest_config: Mapping[str, Any] | None,
) -> tuple[RetargetResult, str, dict[str, Any] | None]:
    """The sequence on the canonical skeleton at its source rate, the joint map's name and
    (TRC) what was filled and placed (:func:`physmotion.datasets.trc.retarget_trc`):
    a BVH file, a Human3.6M take where the options say ``format: h36m`` (their ``take``
    names it inside an npz archive; :func:`physmotion.datasets.h36m.source_options`), or an OpenSim
    TRC where they say ``format: trc`` (:func:`physmotion.datasets.trc.retarget_trc`)."""
    fmt = str(skeleton_options.get("format", "bvh"))
    if fmt == "h36m":
        from physmotion.datasets.h36m import retarget_h36m

        ret = retarget_h36m(path, str(skeleton_options.get("take", "")))
        return ret, ret.map_name, None
    if fmt == "trc":
        from physmotion.datasets.trc import retarget_trc

        ret, _, info = retarget_trc(path, skeleton_options)
        return ret, ret.map_name, info
    if fmt != "bvh":
        raise InputError(f"{path}: the ingest stage reads formats bvh, h36m and trc, not '{fmt}'")
    options = RetargetOptions.from_config(skeleton_options, ingest_config)
    bvh = read_bvh(path)
    _source_frames(bvh.n_frames, skeleton_options, path)
    return retarget(bvh, options), options.map_name, None


def ingest_sequence(
    path: str | os.PathLike,
    skeleton_options: Mapping[str, Any],
    ingest_config: Mapping[str, Any] | None,
    fps: float,
    ground_offset_m: float = 0.0,
) -> dict[str, Any]:
    """Parse, retarget, resample and ground one whole sequence (a BVH file or a Human3.6M
    take: :func:`retarget_source`).

    Returns arrays (world frame, metres, ``fps``): ``joints`` (T, 24, 3) GT joint positions,
    ``root_pos`` (T, 3), ``root_quat`` (T, 4), ``local_quat`` (T, 23, 4), ``global_quat``
    (T, 24, 4), ``bone_lengths`` (23,), ``source_joints`` (T, 24, 3) mapped source positions,
    ``retarget_error`` (24,) mean FK-vs-source distance per joint at the source rate; and
    metadata: ``fps``, ``source_fps``, ``source_frames``, ``sequence_frames``,
    ``source_skeleton``, ``joint_map``, ``retarget_error_mm``, ``retarget_worst_joint``,
    ``ground_shift_m``, ``stance_fraction``, ``floor_tilt_deg``, ``floor_levelled``.
    """
    ingest_config = ingest_config or {}
    ret, map_name, source_info = retarget_source(path, skeleton_options, ingest_config)

    lowpass_hz = float(ingest_config.get("source_lowpass_hz", DEFAULT_LOWPASS_HZ))
    root_pos, root_quat, local_quat = resample_motion(
        ret.root_pos, ret.root_quat, ret.local_quat, ret.fps, fps, lowpass_hz
    )
    source_joints = resample_signal(ret.source_joints, ret.fps, fps, lowpass_hz)
    joints, global_quat = forward_kinematics_np(root_pos, root_quat, local_quat, ret.bone_lengths)

    stance_speed = float(ingest_config.get("stance_speed_mps", DEFAULT_STANCE_SPEED_MPS))
    floor: dict[str, Any] = {"floor_tilt_deg": 0.0, "floor_levelled": False}
    if str(skeleton_options.get("format", "bvh")) == "bvh" and ingest_config.get(
        "level_floor", True
    ):
        motion = {
            "joints": joints,
            "global_quat": global_quat,
            "root_pos": root_pos,
            "root_quat": root_quat,
            "local_quat": local_quat,
            "bone_lengths": ret.bone_lengths,
            "source_joints": source_joints,
        }
        floor = level_floor(
            motion,
            fps,
            stance_speed,
            float(ingest_config.get("level_min_span_m", DEFAULT_LEVEL_MIN_SPAN_M)),
            float(ingest_config.get("level_max_tilt_deg", DEFAULT_LEVEL_MAX_TILT_DEG)),
        )
        joints, global_quat, root_pos, root_quat, source_joints = (
            motion[k] for k in ("joints", "global_quat", "root_pos", "root_quat", "source_joints")
        )
    ground, stance_fraction = place_ground(joints, global_quat, ret.bone_lengths, fps, stance_speed)
    shift = float(ground_offset_m) - ground
    for arr in (joints, root_pos, source_joints):
        arr[..., 2] += shift

    return {
        "joints": joints,
        "root_pos": root_pos,
        "root_quat": root_quat,
        "local_quat": local_quat,
        "global_quat": global_quat,
        "bone_lengths": ret.bone_lengths,
        "source_joints": source_joints,
        "retarget_error": ret.error_per_joint,
        "fps": float(fps),
        "source_fps": ret.fps,
        "source_frames": ret.n_frames,
        "sequence_frames": int(joints.shape[0]),
        "source_skeleton": str(skeleton_options.get("name", map_name)),
        "joint_map": map_name,
        "retarget_error_mm": 1000.0 * ret.error_mean_m,
        "retarget_worst_joint": ret.worst_joint,
        "ground_shift_m": shift,
        "stance_fraction": stance_fraction,
        "floor_tilt_deg": float(floor["floor_tilt_deg"]),
        "floor_levelled": bool(floor["floor_levelled"]),
        "trc": source_info,
    }


GRF_DATASETS = {
    "grf/force": "N: measured ground reaction per foot (left, right), world frame, z up",
    "grf/cop": "m: measured centre of pressure per foot, world frame (NaN: foot unloaded)",
    "grf/torque": "N m: measured free torque per foot, world frame",
}
"""Arrays of an ingest artifact whose sequence has measured forces (NaN outside the file)."""


def measured_grf(
    forces_path: str | os.PathLike,
    source_path: str | os.PathLike,
    seq: Mapping[str, Any],
    skeleton_options: Mapping[str, Any],
    fps: float,
) -> dict[str, Any]:
    """A sequence's measured ground reactions on its frames (docs/forces.md).

    Frame i of the ingested sequence is at ``t0 + i / fps`` on the force file's clock, with
    ``t0`` the source's first time (a TRC's ``Time`` column; 0 for other sources). Forces and
    centres of pressure are turned into our world frame like the motion (the source's up axis,
    the ground shift); plates, if the file is per plate, go to the nearer foot (the mean of the
    foot's contact points).
    """
    from physmotion.datasets.forces import measured_foot_forces

    t0 = 0.0
    if skeleton_options.get("format") == "trc":
        from physmotion.io.trc import read_trc

        t0 = float(read_trc(source_path).times[0])
    n = int(seq["sequence_frames"])
    points = contacts.contact_points(
        torch.as_tensor(seq["joints"], dtype=torch.float64),
        torch.as_tensor(seq["global_quat"], dtype=torch.float64),
        torch.as_tensor(seq["bone_lengths"], dtype=torch.float64),
    ).numpy()
    feet = points.reshape(n, 2, 4, 3).mean(axis=2)  # (T, 2, 3) left, right
    measured = measured_foot_forces(
        forces_path,
        t0 + np.arange(n) / float(fps),
        feet,
        up_axis=str(skeleton_options.get("up_axis", "y")),
        ground_shift_m=float(seq["ground_shift_m"]),
        cop_unit_m=float(skeleton_options.get("forces_cop_unit_m", 1.0)),
    )
    return {
        "grf/force": measured.force,
        "grf/cop": measured.cop,
        "grf/torque": measured.torque,
        "grf_file": str(forces_path),
        "grf_per_foot": bool(measured.per_foot),
        "grf_source_rate_hz": float(measured.source_rate_hz),
    }


# Arrays of the ingest artifact: name -> units.
INGEST_DATASETS = {
    **MOTION_UNITS,
    "source_joints": "m",
    "retarget_error": "m",
}
_PER_FRAME = ("joints", "root_pos", "root_quat", "local_quat", "global_quat", "source_joints")


def _chunk_attrs(
    seq: Mapping[str, Any],
    metadata: Mapping[str, Any],
    source_path: str | os.PathLike,
    start: int,
    stop: int,
) -> dict[str, Any]:
    """The root attributes every ingest chunk has: the sequence metadata (METADATA_KEYS), the
    chunk's frames, and what ``ingest_sequence`` found (source, retargeting, ground, floor)."""
    attrs: dict[str, Any] = {k: str(metadata.get(k, "")) for k in METADATA_KEYS}
    attrs.update(
        {
            "chunk_start": start,
            "chunk_stop": stop,
            "sequence_frames": seq["sequence_frames"],
            "source_file": str(source_path),
            "source_fps": float(seq["source_fps"]),
            "source_frames": int(seq["source_frames"]),
            "source_skeleton": seq["source_skeleton"],
            "joint_map": seq["joint_map"],
            "retarget_error_mm": float(seq["retarget_error_mm"]),
            "retarget_worst_joint": seq["retarget_worst_joint"],
            "ground_shift_m": float(seq["ground_shift_m"]),
            "stance_fraction": float(seq["stance_fraction"]),
            "floor_tilt_deg": float(seq["floor_tilt_deg"]),
            "floor_levelled": bool(seq["floor_levelled"]),
        }
    )
    return attrs


def write_ingest_chunk(
    out_path: str | os.PathLike,
    source_path: str | os.PathLike,
    skeleton_options: Mapping[str, Any],
    ingest_config: Mapping[str, Any] | None,
    fps: float,
    ground_offset_m: float,
    chunk_start: int,
    chunk_stop: int,
    min_frames: int,
    metadata: Mapping[str, Any],
    forces_path: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Ingest ``source_path`` and write frames ``[chunk_start, chunk_stop)`` to ``out_path``.

    The whole sequence is ingested (so ground placement and filtering do not depend on the
    chunking) and then cut. Raises InputError, writing nothing, for a sequence shorter than
    ``min_frames`` or a chunk outside it. Returns the root attributes written.

    ``forces_path``: the sequence's measured ground reactions (an OpenSim .mot, sheet column
    ``forces``): written as ``grf/force``, ``grf/cop``, ``grf/torque`` (T, 2, 3) per foot (left,
    right), world frame (:func:`measured_grf`).
    """
    seq = ingest_sequence(source_path, skeleton_options, ingest_config, fps, ground_offset_m)
    if forces_path:
        seq |= measured_grf(forces_path, source_path, seq, skeleton_options, fps)
    n = seq["sequence_frames"]
    if n < int(min_frames):
        raise InputError(
            f"{source_path}: the sequence has {n} frames at {fps:g} fps, fewer than "
            f"min_frames = {min_frames}"
        )
    start, stop = int(chunk_start), int(chunk_stop)
    if not 0 <= start < stop <= n:
        raise InputError(
            f"{source_path}: chunk [{start}, {stop}) is outside the sequence's {n} frames"
        )
    datasets = {
        name: (seq[name][start:stop] if name in _PER_FRAME else seq[name], units)
        for name, units in INGEST_DATASETS.items()
    }
    if forces_path:
        datasets |= {name: (seq[name][start:stop], units) for name, units in GRF_DATASETS.items()}
    attrs = _chunk_attrs(seq, metadata, source_path, start, stop)
    config = {
        "skeleton_options": dict(skeleton_options),
        "ingest": dict(ingest_config or {}),
        "fps": float(fps),
        "ground_offset_m": float(ground_offset_m),
        "chunk_start": start,
        "chunk_stop": stop,
        "min_frames": int(min_frames),
    }
    if "format" in skeleton_options:  # Human3.6M, TRC (BVH artifacts keep their attributes)
        attrs["source_format"] = str(skeleton_options["format"])
    if seq.get("trc"):  # gaps filled, joints the layout lacks placed (physmotion.datasets.trc)
        attrs |= {
            "source_start_time_s": float(seq["trc"]["start_time_s"]),
            "trc_layout": seq["trc"]["layout"],
            "trc_filled_entries": int(seq["trc"]["filled_entries"]),
            "trc_placed_joints": json.dumps(seq["trc"]["placed_joints"]),
        }
    if forces_path:
        attrs |= {k: seq[k] for k in ("grf_file", "grf_per_foot", "grf_source_rate_hz")}
        config["forces"] = str(forces_path)
    write_artifact(
        Path(out_path),
        stage="ingest",
        fps=fps,
        datasets=datasets,
        config=config,
        inputs=[str(source_path), *([str(forces_path)] if forces_path else [])],
        attrs=attrs,
    )
    return attrs
