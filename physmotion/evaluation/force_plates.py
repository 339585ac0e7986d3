"""Estimated vs measured ground reaction forces (issue 11; docs/forces.md "Evaluation against
force plates").

The paper (section 3.3, eq. 3-5) estimates contact forces at 8 foot points but compares them
with no measurement. Where a sequence has force plates (``ingest.h5``: ``grf/force`` (T, 2, 3)
N per foot, left then right, world frame z up; NaN outside the force file's span), this module
scores the physics fit's forces against them, beside a kinematic baseline:

* ``center_of_mass``: whole-body centre of mass of an artifact's motion, from the body model
  the fits use (physmotion.body.mass: its bone lengths, joints and rotations);
* ``com_acceleration``: its acceleration by central second differences (optionally low-passed);
* ``plate_mass_kg``: the body mass the plates imply, least squares of the measured total
  vertical force against ``m (g + a_com_z)`` over the valid frames;
* ``valid_frames``: the frames where the feet stand on measured plates only;
* ``kinematic_baseline``: ``m (g + a_com_z)`` split between the feet in kinematic contact by
  their distance to the centre of mass's ground projection (in body weights: mass cancels);
* ``force_metrics`` (physmotion.evaluation.grf_metrics): per-foot and total vertical force
  RMSE in body weights, peaks, and stance detection agreement;
* ``compare_chunk`` reads one chunk's artifacts and returns the metric rows and the series
  physmotion.report.force_plates_plot.grf_figure draws; ``summarize_chunks`` /
  ``grf_markdown`` make the per-dataset table.

Arrays are numpy float64, SI units, world frame z up. Body weights (BW): a force divided by
``m g``, the estimate by its own fitted mass (physfit ``body_mass_kg``), the measurement by the
plate mass.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import torch

from physmotion.body import contacts
from physmotion.body import mass as mass_model
from physmotion.evaluation import plausibility as pl
from physmotion.evaluation.feet import contact_forces_and_weight, foot_vertical_forces
from physmotion.evaluation.grf_metrics import (
    METRIC_COLUMNS,
    STANCE_NAMES,
    force_metrics,
    stance_scores,
)
from physmotion.fitting.smoothing import butter_lowpass
from physmotion.io.artifacts import METADATA_KEYS, Artifact, ArtifactError, chunk_title
from physmotion.io.sheet import split_order_key
from physmotion.io.tables import markdown_table

GRAVITY = pl.GRAVITY

# --- centre of mass ---------------------------------------------------------------------------


def center_of_mass(art: Artifact) -> np.ndarray:
    """(T, 3) whole-body centre of mass of an artifact's motion: the body model of its bone
    lengths (physmotion.body.mass, the fit's) posed by its joints and global rotations
    (``physmotion.body.mass.center_of_mass``)."""
    joints, glob, bl = (
        torch.as_tensor(art.read(n), dtype=torch.float64)
        for n in ("joints", "global_quat", "bone_lengths")
    )
    return mass_model.center_of_mass(joints, glob, mass_model.body_params(bl)).numpy()


def com_acceleration(com: np.ndarray, fps: float, lowpass_hz: float | None = None) -> np.ndarray:
    """(T, 3) centre-of-mass acceleration (m/s^2): central second differences
    ``(c_(t+1) - 2 c_t + c_(t-1)) fps^2`` at frames 1..T-2, NaN at frames 0 and T-1.

    ``lowpass_hz``: first a zero-phase 4th-order Butterworth low-pass of the positions
    (physmotion.fitting.smoothing.butter_lowpass; None or 0: none)."""
    c = np.asarray(com, dtype=np.float64)
    if lowpass_hz and c.shape[0] >= 3:
        c = butter_lowpass(c, fps, float(lowpass_hz))
    acc = np.full(c.shape, np.nan)
    if c.shape[0] >= 3:
        acc[1:-1] = (c[2:] - 2.0 * c[1:-1] + c[:-2]) * float(fps) ** 2
    return acc


# --- plate mass, valid frames -----------------------------------------------------------------


def plate_mass_kg(
    total_vertical_N: np.ndarray,
    com_acc_z: np.ndarray,
    valid: np.ndarray,
    gravity: float = GRAVITY,
) -> float:
    """The body mass the plates imply: the least-squares ``m`` of ``F_t = m (g + a_t)`` over the
    ``valid`` frames, ``m = sum F (g + a) / sum (g + a)^2`` (no intercept). NaN without a
    valid frame."""
    f = np.asarray(total_vertical_N, dtype=np.float64)
    x = float(gravity) + np.asarray(com_acc_z, dtype=np.float64)
    v = np.asarray(valid, dtype=bool) & np.isfinite(f) & np.isfinite(x)
    den = float((x[v] ** 2).sum())
    if not v.any() or den <= 0:
        return float("nan")
    return float((f[v] * x[v]).sum() / den)


def foot_ground_contact(
    points: np.ndarray,
    fps: float,
    height_m: float = pl.CONTACT_HEIGHT_M,
    speed_mps: float = pl.CONTACT_SPEED_MPS,
    ground_z: float = 0.0,
) -> np.ndarray:
    """(T, 2) bool kinematic contact per foot (left, right): the foot's lowest contact point
    is less than ``height_m`` above the ground (below it included) and moves slower than
    ``speed_mps`` (its 3D speed by central differences, one-sided at the ends, as
    ``physmotion.datasets.ingest.place_ground`` and ``plausibility.point_speeds``)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 3 or p.shape[1:] != (contacts.NUM_CONTACTS, 3):
        raise ValueError(f"contact points {p.shape}, expected (T, {contacts.NUM_CONTACTS}, 3)")
    t = p.shape[0]
    feet = p.reshape(t, 2, 4, 3)
    speed = pl.point_speeds(p, fps).reshape(t, 2, 4)
    lowest = np.argmin(feet[..., 2], axis=-1)[..., None]
    low_z = np.take_along_axis(feet[..., 2], lowest, axis=-1)[..., 0]
    low_speed = np.take_along_axis(speed, lowest, axis=-1)[..., 0]
    return (low_z - ground_z < height_m) & (low_speed < speed_mps)


def valid_frames(
    measured_fz: np.ndarray,
    on_ground: np.ndarray,
    stance_force_N: float,
) -> np.ndarray:
    """(T,) bool: the frames where the feet touch measured plates (and nothing else).

    Valid where both feet's measured vertical forces are finite, their sum exceeds
    ``stance_force_N``, and no foot that is on the ground (``on_ground`` (T, 2), from the
    ground-truth motion) measures ``stance_force_N`` or less: such a foot stands on ground
    that is not a plate, and the plates miss its load."""
    f = np.asarray(measured_fz, dtype=np.float64)
    g = np.asarray(on_ground, dtype=bool)
    if f.ndim != 2 or f.shape[1] != 2 or g.shape != f.shape:
        raise ValueError(f"measured forces {f.shape} and ground labels {g.shape}: expected (T, 2)")
    finite = np.isfinite(f).all(axis=1)
    with np.errstate(invalid="ignore"):
        loaded = np.nansum(f, axis=1) > stance_force_N
        unmeasured = (g & ~(f > stance_force_N)).any(axis=1)
    return finite & loaded & ~unmeasured


# --- the kinematic baseline -------------------------------------------------------------------


def foot_centers_xy(points: np.ndarray) -> np.ndarray:
    """(T, 2, 2) ground position (x, y) of each foot: the mean of its 4 contact points."""
    p = np.asarray(points, dtype=np.float64)
    return p[..., :2].reshape(p.shape[0], 2, 4, 2).mean(axis=2)


def baseline_split(com_xy: np.ndarray, feet_xy: np.ndarray, in_contact: np.ndarray) -> np.ndarray:
    """(T, 2) share of the total vertical force carried by each foot (left, right).

    Both feet in contact: ``w_left = d_right / (d_left + d_right)`` with ``d`` a foot's
    horizontal distance to the centre of mass (the nearer foot carries more; 0.5 each if both
    distances are 0); one foot: 1 on it; none: 0."""
    c = np.asarray(com_xy, dtype=np.float64)
    fx = np.asarray(feet_xy, dtype=np.float64)
    on = np.asarray(in_contact, dtype=bool)
    d = np.linalg.norm(fx - c[:, None, :], axis=-1)  # (T, 2)
    total = d.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        two = np.where(total[:, None] > 0, d[:, ::-1] / total[:, None], 0.5)
    w = np.where(on, 1.0, 0.0)
    both = on.all(axis=1)
    w[both] = two[both]
    return w


def kinematic_baseline(
    com: np.ndarray,
    points: np.ndarray,
    in_contact: np.ndarray,
    fps: float,
    lowpass_hz: float | None = None,
    gravity: float = GRAVITY,
) -> np.ndarray:
    """(T, 2) per-foot vertical force in body weights from the motion's kinematics alone.

    Total ``(g + a_com_z) / g`` (``m (g + a_com_z)`` in units of ``m g``: the mass cancels),
    with the centre of mass ``com`` (T, 3) (``center_of_mass``) and its acceleration
    (``com_acceleration``, NaN at the end frames), split by ``baseline_split`` between the
    feet ``in_contact`` (T, 2) at their ``foot_centers_xy`` of ``points`` (T, 8, 3)."""
    acc = com_acceleration(com, fps, lowpass_hz)
    total = (float(gravity) + acc[:, 2]) / float(gravity)
    w = baseline_split(com[:, :2], foot_centers_xy(points), in_contact)
    return total[:, None] * w


# --- one chunk --------------------------------------------------------------------------------

GRF_DEFAULTS: dict[str, float] = {
    "stance_force_N": 20.0,
    "contact_height_m": pl.BEST_FORCES_MAX_HEIGHT_M,
    "contact_speed_mps": 1.0,
    "com_lowpass_hz": 6.0,
}
"""Settings of the comparison (docs/forces.md "Evaluation against force plates"): a measured
foot is in stance above ``stance_force_N``; a motion's foot is in kinematic contact when its
lowest contact point is under ``contact_height_m`` above the ground and slower than
``contact_speed_mps`` (the valid-frame rule on the ground truth, and the baselines);
``com_lowpass_hz`` low-passes the centre of mass before its second differences (0: none)."""
MEASURED = "measured"
BASELINE_KINFIT, BASELINE_GT = "baseline_kinfit", "baseline_gt"
PHYSFIT = "physfit"


def _options(options: Mapping[str, Any] | None) -> dict[str, float]:
    opts = dict(GRF_DEFAULTS)
    opts.update({k: float(v) for k, v in (options or {}).items() if k in GRF_DEFAULTS})
    return opts


def _contact_points(art: Artifact) -> np.ndarray:
    """(T, 8, 3) foot-box corners of an artifact's motion (its joints, global rotations and
    bone lengths; physmotion.body.contacts)."""
    t = [torch.as_tensor(art.read(n)) for n in ("joints", "global_quat", "bone_lengths")]
    return contacts.contact_points(*t).numpy()


def physics_stance(c: np.ndarray) -> np.ndarray:
    """(T, 2) bool stance of a physics fit per foot: the largest contact variable ``c`` (eq. 5)
    of the foot's 4 points exceeds 0.5 (a foot is in contact where any of its points is, as in
    the plots)."""
    c = np.asarray(c, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != contacts.NUM_CONTACTS:
        raise ValueError(f"contact variable {c.shape}, expected (T, {contacts.NUM_CONTACTS})")
    return c.reshape(c.shape[0], 2, 4).max(axis=2) > 0.5


@dataclass
class ChunkGRF:
    """One chunk's comparison: the per-frame series the figure draws and the metric rows.

    ``estimates``: method -> (T, 2) vertical force per foot in BW; ``stance``: method -> (T, 2)
    detected stance; ``measured_bw`` (T, 2) in BW of ``plate_mass_kg``; ``valid`` (T,)."""

    fps: float
    title: str
    valid: np.ndarray
    measured_bw: np.ndarray
    measured_stance: np.ndarray
    plate_mass_kg: float
    estimates: dict[str, np.ndarray]
    stance: dict[str, np.ndarray]
    rows: pd.DataFrame


def _physics_estimate(art: Artifact, frames: int) -> tuple[np.ndarray, np.ndarray, float]:
    forces, mass, gravity = contact_forces_and_weight(art, frames)
    est = foot_vertical_forces(forces) / (mass * gravity)
    return est, physics_stance(art.read("contact/c")), mass


def compare_chunk(
    ingest: str | os.PathLike,
    kinfit: str | os.PathLike,
    physfit: str | os.PathLike,
    ablations: Mapping[str, str | os.PathLike] | None = None,
    options: Mapping[str, Any] | None = None,
) -> ChunkGRF:
    """Compare one chunk's estimated vertical ground reaction forces with the measured ones.

    Args:
        ingest: ``ingest.h5`` with the ground-truth motion and ``grf/force`` (T, 2, 3) N.
        kinfit: ``kinfit.h5``, the physics fit's input motion (its kinematic baseline).
        physfit: ``physfit.h5`` (``contact/forces``, ``contact/c``, ``body_mass_kg``).
        ablations: name -> artifact of further physics fits scored like ``physfit``.
        options: settings (``GRF_DEFAULTS`` keys).

    Rows (``rows``): one per method, ``physfit``, the ablations, ``baseline_kinfit``,
    ``baseline_gt``, and a row ``measured`` with the measured peaks; every metric over the
    valid frames (``valid_frames`` with the ground truth's kinematic contact, and frames 1..T-2
    where the centre-of-mass acceleration exists).
    """
    opts = _options(options)
    gt = Artifact(ingest)
    fps = gt.fps
    frames = int(gt.read("joints").shape[0])
    paths = {BASELINE_KINFIT: kinfit, PHYSFIT: physfit, **(ablations or {})}
    arts = _matching_artifacts(paths, gt, frames)
    force = gt.read("grf/force")
    if force.shape != (frames, 2, 3):
        raise ArtifactError(f"{gt.path}: grf/force {force.shape}, expected ({frames}, 2, 3)")
    measured_fz = force[..., 2]
    ground_z = float(gt.config.get("ground_offset_m", 0.0) or 0.0)
    height, speed = opts["contact_height_m"], opts["contact_speed_mps"]
    lowpass = opts["com_lowpass_hz"] or None

    gt_com = center_of_mass(gt)
    gt_points = _contact_points(gt)
    gt_contact = foot_ground_contact(gt_points, fps, height, speed, ground_z)
    acc = com_acceleration(gt_com, fps, lowpass)
    valid = valid_frames(measured_fz, gt_contact, opts["stance_force_N"]) & np.isfinite(acc[:, 2])
    mass = plate_mass_kg(np.nansum(measured_fz, axis=1), acc[:, 2], valid)
    measured_bw = measured_fz / (mass * GRAVITY)
    with np.errstate(invalid="ignore"):
        measured_stance = measured_fz > opts["stance_force_N"]

    estimates: dict[str, np.ndarray] = {}
    stance: dict[str, np.ndarray] = {}
    masses: dict[str, float] = {}
    for name in (PHYSFIT, *(ablations or {})):
        estimates[name], stance[name], masses[name] = _physics_estimate(arts[name], frames)
    kin = arts[BASELINE_KINFIT]
    kin_points = _contact_points(kin)
    stance[BASELINE_KINFIT] = foot_ground_contact(kin_points, fps, height, speed, ground_z)
    estimates[BASELINE_KINFIT] = kinematic_baseline(
        center_of_mass(kin), kin_points, stance[BASELINE_KINFIT], fps, lowpass
    )
    stance[BASELINE_GT] = gt_contact
    estimates[BASELINE_GT] = kinematic_baseline(gt_com, gt_points, gt_contact, fps, lowpass)

    chunk = ChunkGRF(
        fps=fps,
        title=chunk_title(gt),
        valid=valid,
        measured_bw=measured_bw,
        measured_stance=measured_stance,
        plate_mass_kg=mass,
        estimates=estimates,
        stance=stance,
        rows=pd.DataFrame(),
    )
    meta = {k: gt.attrs.get(k, "") for k in METADATA_KEYS}
    chunk.rows = _metric_rows(chunk, masses, meta)
    return chunk


def _matching_artifacts(
    paths: Mapping[str, str | os.PathLike], gt: Artifact, frames: int
) -> dict[str, Artifact]:
    """name -> Artifact of ``paths``, each checked to have ``gt``'s frames and fps."""
    arts = {name: Artifact(p) for name, p in paths.items()}
    for art in arts.values():
        if art.fps != gt.fps or int(art.read("joints").shape[0]) != frames:
            raise ArtifactError(
                f"{art.path}: {art.read('joints').shape[0]} frames at {art.fps:g} fps do not "
                f"match {gt.path} ({frames} frames at {gt.fps:g} fps)"
            )
    return arts


def _metric_rows(
    chunk: ChunkGRF, masses: Mapping[str, float], meta: Mapping[str, Any]
) -> pd.DataFrame:
    """One row per method of ``chunk.estimates`` (``force_metrics``, its fitted mass; NaN for
    a baseline), then the row ``measured`` (the plates' peaks, no RMSE); each begins with the
    sequence metadata ``meta``, the method, the fps and the chunk's frames."""
    frames = len(chunk.valid)
    rows = []
    for name, est in chunk.estimates.items():
        row = {**meta, "method": name, "fps": chunk.fps, "chunk_frames": frames}
        row.update(
            force_metrics(
                est, chunk.measured_bw, chunk.valid, chunk.stance[name], chunk.measured_stance
            )
        )
        row["mass_kg"] = masses.get(name, float("nan"))
        row["plate_mass_kg"] = chunk.plate_mass_kg
        rows.append(row)
    row = {**meta, "method": MEASURED, "fps": chunk.fps, "chunk_frames": frames}
    row.update(
        force_metrics(
            chunk.measured_bw, chunk.measured_bw, chunk.valid, None, chunk.measured_stance
        )
    )
    row.update({m: float("nan") for m in METRIC_COLUMNS if "rmse" in m})
    row.update(mass_kg=chunk.plate_mass_kg, plate_mass_kg=chunk.plate_mass_kg)
    rows.append(row)
    return pd.DataFrame(rows)


# --- per-dataset table ------------------------------------------------------------------------

METHOD_ORDER: tuple[str, ...] = (PHYSFIT, BASELINE_KINFIT, BASELINE_GT, MEASURED)


def summarize_chunks(per_chunk: pd.DataFrame) -> pd.DataFrame:
    """Per split and method, over the chunks: RMSEs pooled (the root of the frame-weighted
    mean of the squares, i.e. the RMSE over all valid frames of the split), peaks and masses
    frame-weighted means of the chunks', stance scores from the summed counts; ``frames`` the
    valid frames, ``chunks`` the chunks behind each row."""
    out = []
    for (split, method), g in per_chunk.groupby(["split", "method"], sort=False):
        w = g["frames"].to_numpy(dtype=float)
        row: dict[str, Any] = {"split": split, "method": method}
        for m in METRIC_COLUMNS:
            if m.startswith("stance_"):
                continue
            v = g[m].to_numpy(dtype=float)
            ok = np.isfinite(v) & (w > 0)
            if not ok.any():
                row[m] = float("nan")
            elif "rmse" in m:
                row[m] = float(np.sqrt(np.average(v[ok] ** 2, weights=w[ok])))
            else:
                row[m] = float(np.average(v[ok], weights=w[ok]))
        counts = {k: float(g[k].sum(min_count=1)) for k in STANCE_NAMES}
        row.update(stance_scores(*(np.nan_to_num(counts[k]) for k in STANCE_NAMES)))
        for m in ("mass_kg", "plate_mass_kg"):
            v = g[m].to_numpy(dtype=float)
            ok = np.isfinite(v) & (w > 0)
            row[m] = float(np.average(v[ok], weights=w[ok])) if ok.any() else float("nan")
        row.update(counts)
        row["frames"] = int(w.sum())
        row["chunks"] = len(g)
        out.append(row)
    summary = pd.DataFrame(out)
    if summary.empty:
        return summary
    known = {m: i for i, m in enumerate(METHOD_ORDER)}
    summary["_split"] = summary["split"].map(split_order_key)
    summary["_method"] = summary["method"].map(lambda m: (known.get(m, 0.5), m))
    summary = summary.sort_values(["_split", "_method"]).drop(columns=["_split", "_method"])
    return summary.reset_index(drop=True)


def grf_markdown(
    summary: pd.DataFrame, dataset: str, fps: float, options: Mapping[str, Any] | None = None
) -> str:
    """The Markdown of ``tables/grf.md``: a definitions paragraph, then one table per split
    (val first)."""
    opts = _options(options)
    lines = [f"# Ground reaction forces: dataset `{dataset}`, {fps:g} fps", ""]
    lines.append(
        "Estimated vs measured vertical ground reaction force per foot, in body weights (BW): "
        "a physics fit's forces (the sum of `contact/forces` z over the foot's 4 points) over "
        "its own m g (`body_mass_kg`), the measured forces over the m g of the mass the plates "
        "imply (`plate_mass_kg`: least squares of the measured total against m (g + a_com) of "
        "the ground-truth motion). Kinematic baselines: m (g + a_com_z) from the centre of mass "
        "of the motion (the fits' body model of its bone lengths) split between the feet in "
        "kinematic contact by their distance to the centre of mass's ground projection (the "
        "nearer foot carries more), `baseline_kinfit` from the physics fit's input motion, "
        "`baseline_gt` from the ground truth. Scored frames (`frames`): both feet measured, "
        f"total above {opts['stance_force_N']:g} N, and no foot on the ground (ground truth: "
        f"lowest contact point under {opts['contact_height_m']:g} m, slower than "
        f"{opts['contact_speed_mps']:g} m/s) that the plates measure at "
        f"{opts['stance_force_N']:g} N or less (it stands off the plates). RMSE over those "
        "frames (`grf_rmse_feet_bw`: both feet pooled); peaks: the largest force of the "
        "method over them (row `measured`: the plates'); stance: the method's contact "
        "(physics fit: any point's contact variable c > 0.5; baselines: kinematic contact) "
        f"against measured force > {opts['stance_force_N']:g} N, both feet pooled. "
        "Chunk means: RMSE pooled over frames, peaks and masses frame-weighted "
        "(docs/forces.md)."
    )
    cols = ["method", "frames", *METRIC_COLUMNS, "mass_kg", "plate_mass_kg"]
    fmt = {m: 3 for m in METRIC_COLUMNS} | {"mass_kg": 1, "plate_mass_kg": 1}
    for split in summary["split"].unique():
        t = summary[summary["split"] == split].rename(columns={"method": "stage"})
        lines += ["", f"## split `{split}` ({int(t['chunks'].max())} chunk(s))", ""]
        table = markdown_table(t, ["stage", *cols[1:]], fmt)
        table[0] = table[0].replace("| stage |", "| method |", 1)
        lines += table
    return "\n".join(lines) + "\n"
