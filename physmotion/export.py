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
  - **Hierarchy**: the 24 joints of physmotion.skeleton with their names; every OFFSET is the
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
  contact point of physmotion.contacts.CONTACT_NAMES (left foot's 4 bottom corners, then the
  right's): ``<name>_fx_N``, ``<name>_fy_N``, ``<name>_fz_N`` (``contact/forces``, N, in our
  world frame, z up, which is also Blender's frame after the default BVH import), ``<name>_c``
  (the contact variable ``contact/c`` of eq. 5, in [0, 1]) and ``<name>_contact`` (1 where
  c >= 0.5, else 0). Numbers are written with 17 significant digits, so they read back
  exactly.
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

from physmotion import skeleton
from physmotion.contacts import CONTACT_NAMES
from physmotion.errors import InputError, reject_unknown_keys
from physmotion.io.artifacts import Artifact, ArtifactError
from physmotion.io.atomic import atomic_text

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


# --- artifacts -> files -----------------------------------------------------------------------


def chunk_export(
    physfit: str | os.PathLike,
    out_bvh: str | os.PathLike,
    out_csv: str | os.PathLike,
    options: Mapping[str, Any] | ExportOptions | None = None,
) -> dict[str, Any]:
    """Write one chunk's ``physfit.bvh`` and ``contacts.csv`` from its physics fit artifact,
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
    with atomic_text(out_bvh) as fh:
        fh.write(bvh)
    with atomic_text(out_csv) as fh:
        fh.write(table)
    return {"frames": t, "fps": art.fps, "bvh": Path(out_bvh), "csv": Path(out_csv)}
