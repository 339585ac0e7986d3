"""Exports of a fitted chunk for the people who use the motion (docs/report.md "Export").

* ``physfit.bvh``: the physics fit's motion as a BVH that Blender's importer opens with its
  default settings (Forward -Z, Up Y, Scale 1.0) upright and at true size:

  - **Y up, metres.** BVH has no unit field; Blender's importer takes one file unit as one
    Blender unit (1 m) at scale 1.0 and converts a Y-up file to its Z-up scene (Up Y, Forward
    -Z are its defaults). Our world (z up, metres) maps to the file as
    ``(x, y, z)_world -> (x, z, -y)_bvh`` (``WORLD_TO_BVH``, a rotation, no mirroring), and
    Blender's default import maps the file back by ``(x, y, z)_bvh -> (x, -z, y)``: in Blender
    the motion lands exactly in our world frame (x, y, z), z up, metres. The rest pose faces
    +Z in the file (world -y), as BVH characters usually do. ``length_unit: cm`` writes
    centimetres instead (for tools that expect them; Blender then needs Scale 0.01).
  - **Hierarchy**: the 24 joints of physmotion.body.skeleton with their names; every OFFSET is the
    fitted body's rest offset ``bone_length * REST_DIRECTION`` (skeleton.rest_offsets of the
    artifact's ``bone_lengths``) turned into the file's axes; the leaves (head, feet, hands)
    get an ``End Site`` half their own bone's offset further along it, so their bones have a
    length and a direction in Blender.
  - **Channels**: the root (pelvis) has ``Xposition Yposition Zposition`` (``root_pos``) and
    every joint three rotation channels in ``rotation_order`` (default ``Zrotation Xrotation
    Yrotation``, i.e. ``R = Rz Rx Ry``, the order written, as physmotion.io.bvh reads it),
    degrees; the local rotation of a joint is our ``local_quat`` (``root_quat`` for the
    pelvis) conjugated into the file's axes, ``C R C^T`` with ``C = WORLD_TO_BVH``, so the
    file's forward kinematics ``p_child = p_parent + R_parent @ OFFSET`` reproduce our joint
    positions turned by ``C``. Euler angles are unwrapped over time (no 360 deg jumps).
  - ``Frame Time`` = 1 / fps of the artifact (0.02 s at 50 fps); frame 0 is the chunk's first.

* ``contacts.csv``: one row per frame: ``frame``, ``time_s`` (frame / fps), then for each
  contact point of physmotion.body.contacts.CONTACT_NAMES (left foot's 4 bottom corners, then the
  right's): ``<name>_fx_N``, ``<name>_fy_N``, ``<name>_fz_N`` (``contact/forces``, N, in our
  world frame, z up, which is also Blender's frame after the default BVH import), ``<name>_c``
  (the contact variable ``contact/c`` of eq. 5, in [0, 1]) and ``<name>_contact`` (1 where
  c >= 0.5, else 0). Numbers are written with 17 significant digits, so they read back
  exactly.

* ``physfit.trc`` and ``physfit_grf.mot``: the physics fit for OpenSim (docs/forces.md
  "Export"), so that its users can load our results beside their own:

  - **Frame** (:class:`OpenSimFrame`, :func:`opensim_frame`): where the chunk comes from a TRC
    dataset (its ``ingest.h5`` has ``source_format`` ``trc``), the source's own frame: the
    ingest mapped a file position to our world by ``C @ (p_file * length_unit_m) + [0, 0,
    ground_shift_m]`` (``C = retarget.axis_conversion(up_axis)``, the dataset's
    ``skeleton_options``, the artifact's ``ground_shift_m``), and the export inverts that map:
    the TRC in the source's units, the .mot in metres, times on the source's clock. Otherwise
    OpenSim's default: y up, metres, ``p_file = C^T p_world`` with ``C =
    axis_conversion("y")``, i.e. ``(x, y, z)_world -> (x, z, -y)_file``, time 0 at frame 0.
  - ``physfit.trc``: the 24 joints of ``joints`` as markers named as in physmotion.body.skeleton
    (physmotion.io.trc.write_trc, full precision), ``DataRate`` = fps.
  - ``physfit_grf.mot``: per foot (left, then right) ``ground_force_l_vx/vy/vz`` (N),
    ``ground_force_l_px/py/pz`` (centre of pressure, m), ``ground_torque_l_x/y/z`` (N m):
    the foot's 4 contact forces (``contact/forces`` at ``contact/points``) reduced to their
    sum at the centre of pressure on our ground plane (world z = 0) plus a free torque about
    the vertical, an exact reduction (the moment about every point is kept;
    physmotion.datasets.forces.contact_foot_forces). Where a foot carries less than
    ``ground_reactions.MIN_LOAD_N`` (1 N) its CoP and torque are 0, as in OpenSim's files.
"""

from __future__ import annotations

import csv
import io
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from physmotion.body import skeleton
from physmotion.body.contacts import CONTACT_NAMES
from physmotion.datasets import forces as ground_reactions
from physmotion.datasets.retarget import axis_conversion
from physmotion.errors import InputError, reject_unknown_keys
from physmotion.io.artifacts import Artifact, ArtifactError
from physmotion.io.atomic import atomic_text
from physmotion.io.mot import write_mot
from physmotion.io.trc import write_trc

WORLD_TO_BVH = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""Our world (z up) to the BVH file's axes (Y up): ``v_bvh = WORLD_TO_BVH @ v_world``."""
ROTATION_ORDERS = ("ZXY", "ZYX", "XYZ", "XZY", "YXZ", "YZX")
LENGTH_UNITS = {"m": 1.0, "cm": 100.0}
"""File units per metre."""
END_SITE_FRACTION = 0.5
"""A leaf's End Site lies this fraction of its own bone's rest offset beyond it."""
CONTACT_THRESHOLD = 0.5
"""``<name>_contact`` is 1 where the contact variable c is at least this."""


@dataclass(frozen=True)
class ExportOptions:
    """The ``export:`` config section (config.yaml; schema in workflow/schemas)."""

    enabled: bool = True
    rotation_order: str = "ZXY"
    """BVH rotation channel order: ``ZXY`` writes ``Zrotation Xrotation Yrotation``."""
    length_unit: str = "m"
    """``m`` (Blender's default import scale) or ``cm``."""

    @classmethod
    def from_config(cls, config: Mapping[str, Any] | None) -> ExportOptions:
        given = dict(config or {})
        reject_unknown_keys(given, [f.name for f in fields(cls)], "export")
        opts = replace(cls(), **given)
        if opts.rotation_order not in ROTATION_ORDERS:
            raise InputError(
                f"config export.rotation_order: {opts.rotation_order!r}, expected one of "
                f"{', '.join(ROTATION_ORDERS)}"
            )
        if opts.length_unit not in LENGTH_UNITS:
            raise InputError(
                f"config export.length_unit: {opts.length_unit!r}, expected one of "
                f"{', '.join(LENGTH_UNITS)}"
            )
        return opts


# --- BVH --------------------------------------------------------------------------------------


def _quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 4) quaternions (w, x, y, z), normalised."""
    q = np.asarray(q, dtype=np.float64)
    return (
        Rotation.from_quat(q.reshape(-1, 4), scalar_first=True)
        .as_matrix()
        .reshape((*q.shape[:-1], 3, 3))
    )


def euler_degrees(rot: np.ndarray, order: str) -> np.ndarray:
    """(T, 3) Euler angles (degrees) of (T, 3, 3) rotations, ``R = R_a(e0) R_b(e1) R_c(e2)``
    for ``order = "abc"`` (intrinsic; the BVH channel order), unwrapped over T."""
    with warnings.catch_warnings():  # gimbal lock: scipy still returns an exact decomposition
        warnings.simplefilter("ignore", UserWarning)
        e = Rotation.from_matrix(rot).as_euler(order.upper(), degrees=True)
    return np.unwrap(e, period=360.0, axis=0)


def bvh_text(
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    local_quat: np.ndarray,
    bone_lengths: np.ndarray,
    fps: float,
    rotation_order: str = "ZXY",
    length_unit: str = "m",
) -> str:
    """The BVH file (as text) of one motion of the canonical skeleton (module docstring).

    Args:
        root_pos: (T, 3) pelvis positions (m, world); root_quat: (T, 4); local_quat:
            (T, 23, 4) (w, x, y, z); bone_lengths: (23,) m; fps: frames per second.
    """
    if rotation_order not in ROTATION_ORDERS:
        raise ValueError(f"rotation order {rotation_order!r}, expected one of {ROTATION_ORDERS}")
    unit = LENGTH_UNITS[length_unit]
    root_pos = np.asarray(root_pos, dtype=np.float64)
    t = root_pos.shape[0]
    quats = np.concatenate(
        [np.asarray(root_quat, dtype=np.float64)[:, None], np.asarray(local_quat, np.float64)], 1
    )
    if quats.shape != (t, skeleton.NUM_JOINTS, 4):
        raise ValueError(f"root_quat / local_quat give {quats.shape}, expected ({t}, 24, 4)")
    c = WORLD_TO_BVH
    local = c @ _quat_wxyz_to_matrix(quats) @ c.T  # (T, 24, 3, 3) in the file's axes
    offsets = skeleton.rest_offsets(bone_lengths) @ c.T * unit  # (24, 3)
    channels = " ".join(f"{a}rotation" for a in rotation_order)

    lines = ["HIERARCHY"]
    order: list[int] = []  # joints in file order (depth first): the channel columns

    def joint(j: int, depth: int) -> None:
        pad = "  " * depth
        head = "ROOT" if j == 0 else "JOINT"
        lines.append(f"{pad}{head} {skeleton.JOINT_NAMES[j]}")
        lines.append(f"{pad}{{")
        off = offsets[j]
        lines.append(f"{pad}  OFFSET {off[0]:.9f} {off[1]:.9f} {off[2]:.9f}")
        if j == 0:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition {channels}")
        else:
            lines.append(f"{pad}  CHANNELS 3 {channels}")
        order.append(j)
        kids = skeleton.children(j)
        for k in kids:
            joint(k, depth + 1)
        if not kids:
            end = offsets[j] * END_SITE_FRACTION
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET {end[0]:.9f} {end[1]:.9f} {end[2]:.9f}")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    joint(0, 0)
    euler = np.stack([euler_degrees(local[:, j], rotation_order) for j in order], axis=1)
    values = np.concatenate([(root_pos @ c.T) * unit, euler.reshape(t, -1)], axis=1)
    lines += ["MOTION", f"Frames: {t}", f"Frame Time: {1.0 / float(fps):.9f}"]
    buf = io.StringIO()
    np.savetxt(buf, values, fmt="%.6f", delimiter=" ")
    return "\n".join(lines) + "\n" + buf.getvalue()


def bvh_to_world(points_bvh: np.ndarray, length_unit: str = "m") -> np.ndarray:
    """(..., 3) positions in an exported BVH's axes and units back to our world (m, z up)."""
    return np.asarray(points_bvh, dtype=np.float64) @ WORLD_TO_BVH / LENGTH_UNITS[length_unit]


# --- contacts CSV -----------------------------------------------------------------------------


def contact_columns() -> list[str]:
    """The CSV's header: frame, time_s, then 5 columns per contact point."""
    cols = ["frame", "time_s"]
    for name in CONTACT_NAMES:
        cols += [f"{name}_fx_N", f"{name}_fy_N", f"{name}_fz_N", f"{name}_c", f"{name}_contact"]
    return cols


def contacts_csv_text(forces: np.ndarray, c: np.ndarray, fps: float) -> str:
    """The contacts CSV (module docstring) of (T, 8, 3) forces (N) and (T, 8) contact c."""
    f = np.asarray(forces, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    n = len(CONTACT_NAMES)
    if f.ndim != 3 or f.shape[1:] != (n, 3) or c.shape != f.shape[:2]:
        raise ValueError(f"contact forces {f.shape} / c {c.shape}, expected (T, {n}, 3) / (T, {n})")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(contact_columns())
    for i in range(f.shape[0]):
        row: list[str] = [str(i), f"{i / float(fps):.17g}"]
        for k in range(n):
            row += [f"{v:.17g}" for v in f[i, k]]
            row += [f"{c[i, k]:.17g}", "1" if c[i, k] >= CONTACT_THRESHOLD else "0"]
        w.writerow(row)
    return buf.getvalue()


# --- OpenSim: TRC + ground-reaction .mot ------------------------------------------------------

TRC_UNITS = {1.0: "m", 0.01: "cm", 0.001: "mm"}
"""TRC ``Units`` field of the source's metres per unit; any other unit is written in metres."""


@dataclass(frozen=True)
class OpenSimFrame:
    """The frame of the OpenSim exports: ``p_world = C @ (p_file * length_unit_m) + [0, 0,
    ground_shift_m]`` with ``C = axis_conversion(up_axis)``; time of frame k is
    ``start_time_s + k / fps``."""

    up_axis: str = "y"
    length_unit_m: float = 1.0
    """Metres per TRC unit (the .mot is always in metres)."""
    ground_shift_m: float = 0.0
    start_time_s: float = 0.0
    source: str = "default"
    """``trc``: the chunk's TRC source frame; ``default``: y up, metres, no shift."""

    @property
    def units(self) -> str:
        return TRC_UNITS[self.length_unit_m]

    def to_file(self, points_world: np.ndarray, unit_m: float | None = None) -> np.ndarray:
        """(..., 3) world positions (m) in the file's axes and units (``unit_m`` metres per
        unit; default the TRC's ``length_unit_m``)."""
        unit = self.length_unit_m if unit_m is None else unit_m
        p = np.asarray(points_world, dtype=np.float64) - np.array([0.0, 0.0, self.ground_shift_m])
        return p @ axis_conversion(self.up_axis) / unit  # row-vector form of C^T @ p

    def to_world(self, points_file: np.ndarray, unit_m: float | None = None) -> np.ndarray:
        """The inverse of :meth:`to_file`."""
        unit = self.length_unit_m if unit_m is None else unit_m
        p = np.asarray(points_file, dtype=np.float64) * unit @ axis_conversion(self.up_axis).T
        return p + np.array([0.0, 0.0, self.ground_shift_m])


def opensim_frame(ingest: str | os.PathLike | None, fps: float) -> OpenSimFrame:
    """The export frame of a chunk (module docstring): its TRC source's frame where its
    ``ingest.h5`` says ``source_format`` ``trc``, otherwise OpenSim's default (y up, m).

    A TRC chunk's times start at ``source_start_time_s`` (root attribute, the source's time of
    the sequence's frame 0; 0 if absent) plus ``chunk_start / fps``. Its unit is the
    ``skeleton_options`` key ``length_unit_m``, else the root attribute ``length_unit_m``, else
    metres; a unit other than m, cm or mm is written in metres."""
    if ingest is None:
        return OpenSimFrame()
    art = Artifact(ingest)
    if str(art.attrs.get("source_format", "")) != "trc":
        return OpenSimFrame()
    opts = art.config.get("skeleton_options", {})
    unit = float(opts.get("length_unit_m") or art.attrs.get("length_unit_m", 1.0))
    unit = next((u for u in TRC_UNITS if abs(u - unit) <= 1e-12 * u), 1.0)
    start = float(art.attrs.get("source_start_time_s", 0.0))
    start += int(art.attrs.get("chunk_start", 0)) / float(fps)
    return OpenSimFrame(
        up_axis=str(opts.get("up_axis", "y")),
        length_unit_m=unit,
        ground_shift_m=float(art.attrs.get("ground_shift_m", 0.0)),
        start_time_s=start,
        source="trc",
    )


def trc_positions(joints: np.ndarray, frame: OpenSimFrame) -> np.ndarray:
    """(T, 24, 3) world joints (m) as TRC marker positions in ``frame``'s axes and units."""
    return frame.to_file(joints)


def grf_mot_table(
    forces: np.ndarray, points: np.ndarray, fps: float, frame: OpenSimFrame
) -> tuple[list[str], np.ndarray]:
    """Columns and rows of ``physfit_grf.mot``: (T, 8, 3) contact forces (N) at their (T, 8, 3)
    points (m, world) as one resultant per foot at the CoP with the free torque, in the frame's
    axes, metres (module docstring)."""
    feet = ground_reactions.contact_foot_forces(forces, points, fps)
    times = frame.start_time_s + np.arange(feet.force.shape[0]) / float(fps)
    return ground_reactions.foot_forces_table(feet, times, frame.up_axis, frame.ground_shift_m)


# --- artifacts -> files -----------------------------------------------------------------------


def chunk_export(
    physfit: str | os.PathLike,
    out_bvh: str | os.PathLike,
    out_csv: str | os.PathLike,
    options: Mapping[str, Any] | ExportOptions | None = None,
    out_trc: str | os.PathLike | None = None,
    out_mot: str | os.PathLike | None = None,
    ingest: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Write one chunk's ``physfit.bvh`` and ``contacts.csv`` from its physics fit artifact,
    and, where given, ``physfit.trc`` and ``physfit_grf.mot`` in the frame of
    :func:`opensim_frame` of its ``ingest`` artifact (None: a chunk without one, e.g. video),
    each atomically; every array is read and checked first (ArtifactError naming the file)."""
    opts = options if isinstance(options, ExportOptions) else ExportOptions.from_config(options)
    art = Artifact(physfit)
    motion = {n: art.read(n) for n in ("root_pos", "root_quat", "local_quat", "bone_lengths")}
    t = motion["root_pos"].shape[0]
    forces, c = art.read("contact/forces"), art.read("contact/c")
    n = len(CONTACT_NAMES)
    if forces.shape != (t, n, 3) or c.shape != (t, n):
        raise ArtifactError(
            f"{art.path}: contact/forces {forces.shape} and contact/c {c.shape}, expected "
            f"({t}, {n}, 3) and ({t}, {n})"
        )
    bvh = bvh_text(
        fps=art.fps, rotation_order=opts.rotation_order, length_unit=opts.length_unit, **motion
    )
    table = contacts_csv_text(forces, c, art.fps)
    frame = opensim_frame(ingest, art.fps)
    if out_trc is not None:
        joints = art.read("joints")
        if joints.shape != (t, skeleton.NUM_JOINTS, 3):
            raise ArtifactError(f"{art.path}: joints {joints.shape}, expected ({t}, 24, 3)")
        markers = trc_positions(joints, frame)
    if out_mot is not None:
        points = art.read("contact/points")
        if points.shape != (t, n, 3):
            raise ArtifactError(
                f"{art.path}: contact/points {points.shape}, expected ({t}, {n}, 3)"
            )
        grf_columns, grf_rows = grf_mot_table(forces, points, art.fps, frame)
    with atomic_text(out_bvh) as fh:
        fh.write(bvh)
    with atomic_text(out_csv) as fh:
        fh.write(table)
    out: dict[str, Any] = {"frames": t, "fps": art.fps, "bvh": Path(out_bvh), "csv": Path(out_csv)}
    if out_trc is not None:
        write_trc(out_trc, skeleton.JOINT_NAMES, markers, art.fps, frame.units, frame.start_time_s)
        out["trc"] = Path(out_trc)
    if out_mot is not None:
        write_mot(out_mot, grf_columns, grf_rows, name="physfit_ground_reaction")
        out["mot"] = Path(out_mot)
    out["opensim_frame"] = frame
    return out
