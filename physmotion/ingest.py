"""The ingest stage: motion-capture file -> canonical skeleton at the working frame rate.

``parse (physmotion.io.bvh; Human3.6M positions: physmotion.h36m) -> retarget
(physmotion.retarget) -> resample local rotations and the root (physmotion.resample) -> forward
kinematics -> ground placement -> chunk``.

Ground placement (SPEC.md "Units and frames"): z = 0 is put under the bottoms of the foot boxes
during stance. A foot is in stance in a frame where its lowest contact point moves slower than
``ingest.stance_speed_mps``; per frame the ground candidate is the lowest contact point of the
feet in stance, and the ground is the median of the candidates over the sequence. The
dataset's ``ground_offset_m`` is then added to every height (the ground ends up at
``z = ground_offset_m``; 0 by default). A sequence with no stance frame at all falls back to the
lowest contact point over the whole sequence.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from physmotion import contacts
from physmotion.errors import InputError
from physmotion.io.artifacts import METADATA_KEYS, MOTION_UNITS, write_artifact
from physmotion.io.bvh import frame_rate, read_bvh, read_bvh_header
from physmotion.kinematics import forward_kinematics_np
from physmotion.resample import resample_motion, resample_signal, resampled_frame_count
from physmotion.retarget import RetargetOptions, RetargetResult, retarget

DEFAULT_LOWPASS_HZ = 12.0
DEFAULT_STANCE_SPEED_MPS = 0.2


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
    idx = lowest[..., None]
    low_z = np.take_along_axis(feet[..., 2], idx, axis=-1)[..., 0]  # (T, 2)
    low_speed = np.take_along_axis(speed, idx, axis=-1)[..., 0]
    stance = low_speed < stance_speed_mps
    candidate = np.where(stance, low_z, np.inf).min(axis=-1)  # (T,)
    has_stance = np.isfinite(candidate)
    if not has_stance.any():
        return float(low_z.min()), 0.0
    return float(np.median(candidate[has_stance])), float(has_stance.mean())


def retarget_source(
    path: str | os.PathLike,
    skeleton_options: Mapping[str, Any],
    ingest_config: Mapping[str, Any] | None,
) -> tuple[RetargetResult, str, dict[str, Any] | None]:
    """The sequence on the canonical skeleton at its source rate, the joint map's name and
    (TRC) what was filled and placed (:func:`physmotion.trajectories.retarget_trc`):
    a BVH file, a Human3.6M take where the options say ``format: h36m`` (their ``take``
    names it inside an npz archive; :func:`physmotion.h36m.source_options`), or an OpenSim
    TRC where they say ``format: trc`` (:func:`physmotion.trajectories.retarget_trc`)."""
    fmt = str(skeleton_options.get("format", "bvh"))
    if fmt == "h36m":
        from physmotion.h36m import retarget_h36m

        ret = retarget_h36m(path, str(skeleton_options.get("take", "")))
        return ret, ret.map_name, None
    if fmt == "trc":
        from physmotion.trajectories import retarget_trc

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
    ``ground_shift_m``, ``stance_fraction``.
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
    from physmotion.ground_reactions import measured_foot_forces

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
    attrs: dict[str, Any] = {k: str(metadata.get(k, "")) for k in METADATA_KEYS}
    attrs.update(
        {
            "chunk_start": start,
            "chunk_stop": stop,
            "sequence_frames": n,
            "source_file": str(source_path),
            "source_fps": float(seq["source_fps"]),
            "source_frames": int(seq["source_frames"]),
            "source_skeleton": seq["source_skeleton"],
            "joint_map": seq["joint_map"],
            "retarget_error_mm": float(seq["retarget_error_mm"]),
            "retarget_worst_joint": seq["retarget_worst_joint"],
            "ground_shift_m": float(seq["ground_shift_m"]),
            "stance_fraction": float(seq["stance_fraction"]),
        }
    )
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
    if seq.get("trc"):  # gaps filled, joints the layout lacks placed (physmotion.trajectories)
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
