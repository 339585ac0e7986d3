"""Per-chunk evaluation and per-dataset tables: estimation and physical-plausibility metrics.

``evaluate_chunk`` scores every motion-bearing stage of one chunk against the ingested ground
truth (physmotion.metrics) and checks its physics (physmotion.plausibility): one row per
stage, plus a row ``stage = gt`` with the ground truth's own plausibility (its estimation
columns are NaN). ``summarize`` averages the chunk rows per split, action and stage (frame
weighted, NaN-aware); ``markdown_tables`` renders both families of tables (docs/metrics.md).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from physmotion import plausibility as pl
from physmotion.io.artifacts import METADATA_KEYS, Artifact, ArtifactError
from physmotion.metrics import METRIC_NAMES, estimation_metrics
from physmotion.plausibility import FORCE_CHECK_NAMES, PLAUSIBILITY_NAMES

GT_STAGE = "gt"
"""The ``stage`` of the ground truth's own plausibility row."""
ESTIMATED, BEST_NONNEG = "estimated", "best_nonneg"
"""Values of the ``residual_forces`` column: the stage's own forces, or the best ones."""
COP_ACTIONS: tuple[str, ...] = ("standing",)
"""Actions whose sequences get the centre-of-pressure check (quasi-static support)."""
FD_SCHEME = "paper"
"""Finite-difference scheme of the residual (physmotion.finite_differences)."""

EVALUATE_DEFAULTS: dict[str, float] = {
    "contact_height_m": pl.CONTACT_HEIGHT_M,
    "contact_speed_mps": pl.CONTACT_SPEED_MPS,
    "best_forces_max_height_m": pl.BEST_FORCES_MAX_HEIGHT_M,
    "friction_mu": pl.FRICTION_MU,
}
"""The ``evaluate:`` config keys the evaluation reads, with their defaults."""

_MOTION = ("root_pos", "root_quat", "local_quat", "bone_lengths")


def _options(options: Mapping[str, Any] | None) -> dict[str, float]:
    opts = dict(EVALUATE_DEFAULTS)
    opts.update({k: float(v) for k, v in (options or {}).items() if k in EVALUATE_DEFAULTS})
    return opts


def _motion(art: Artifact) -> dict[str, np.ndarray]:
    return {name: art.read(name) for name in _MOTION}


def _ground_z(gt: Artifact) -> float:
    """The ground height the ingest placed (the dataset's ``ground_offset_m``, default 0)."""
    return float(gt.config.get("ground_offset_m", 0.0) or 0.0)


def stage_plausibility(
    art: Artifact,
    gt_labels: np.ndarray,
    options: Mapping[str, Any] | None = None,
    *,
    ground_z: float = 0.0,
    score_cop: bool = False,
    ground_labels: np.ndarray | None = None,
    reference: bool = False,
) -> dict[str, Any]:
    """``residual_forces`` and every plausibility column for one stage artifact.

    With ``contact/forces`` (a physics stage): the force checks on them, and the residual
    ``dynamics/root_residual`` if the artifact has it, else physmotion.dynamics' residual of
    the stage's motion with those forces. Without forces (ik, smooth, kinfit, the ground
    truth): the residual with ``best_nonnegative_forces`` and NaN force checks (with
    ``reference``, the ground truth's row, the swing load of those best forces as a
    reference). Contact points by forward kinematics of the stage's own rotations and bone
    lengths; ``ground_labels`` (``gt_ground_labels``) decide which feet are in swing.
    """
    opts = _options(options)
    motion = _motion(art)
    fps = art.fps
    points = pl.contact_points_from_motion(**motion)
    t = points.shape[0]
    body = pl.body_of(motion["bone_lengths"])
    forces = None
    reference_forces = None
    if "contact/forces" in art:
        forces = art.read("contact/forces")
        if forces.shape != (t, pl.NUM_CONTACTS, 3):
            raise ArtifactError(f"{art.path}: contact/forces {forces.shape}, expected ({t}, 8, 3)")
        if "dynamics/root_residual" in art:
            residual = art.read("dynamics/root_residual")
            if residual.shape != (t, 6):
                raise ArtifactError(
                    f"{art.path}: dynamics/root_residual {residual.shape}, expected ({t}, 6)"
                )
        else:
            residual = pl.root_residual_per_kg(
                **motion, fps=fps, forces=np.nan_to_num(forces), scheme=FD_SCHEME, body=body
            )
        mass = float(art.attrs.get("body_mass_kg", float(body.total_mass)))
        kind = ESTIMATED
    else:
        best = pl.best_nonnegative_forces(
            **motion,
            fps=fps,
            mu=opts["friction_mu"],
            max_height_m=opts["best_forces_max_height_m"],
            ground_z=ground_z,
            scheme=FD_SCHEME,
        )
        residual = best.residual_per_kg
        reference_forces = best.forces if reference else None
        mass = float(body.total_mass)
        kind = BEST_NONNEG
    row: dict[str, Any] = {"residual_forces": kind}
    row.update(
        pl.plausibility_metrics(
            points,
            residual,
            gt_labels,
            mass,
            forces=forces,
            mu=opts["friction_mu"],
            ground_z=ground_z,
            score_cop=score_cop,
            ground_labels=ground_labels,
            reference_forces=reference_forces,
        )
    )
    return row


def evaluate_chunk(
    gt_path: str | os.PathLike,
    stage_paths: Mapping[str, str],
    options: Mapping[str, Any] | None = None,
) -> pd.DataFrame:
    """One row per stage (the ``gt`` row first): sequence metadata, frames, fps, every
    estimation metric (NaN for ``gt``), ``residual_forces`` and every plausibility metric.

    Args:
        gt_path: the chunk's ``ingest.h5``.
        stage_paths: stage name -> artifact path, in table order.
        options: the ``evaluate:`` config section (EVALUATE_DEFAULTS for missing keys).
    """
    opts = _options(options)
    gt = Artifact(gt_path)
    gt_joints = gt.read("joints")
    ground_z = _ground_z(gt)
    gt_points = pl.contact_points_from_motion(**_motion(gt))
    labels = pl.gt_contact_labels(
        gt_points, gt.fps, opts["contact_height_m"], opts["contact_speed_mps"], ground_z
    )
    ground_labels = pl.gt_ground_labels(gt_points, opts["contact_height_m"], ground_z)
    score_cop = str(gt.attrs.get("action", "")) in COP_ACTIONS
    meta = {k: gt.attrs.get(k, "") for k in METADATA_KEYS}
    gt_row = {**meta, "stage": GT_STAGE, "frames": gt_joints.shape[0], "fps": gt.fps}
    gt_row.update(dict.fromkeys(METRIC_NAMES, float("nan")))
    gt_row.update(
        stage_plausibility(
            gt,
            labels,
            opts,
            ground_z=ground_z,
            score_cop=score_cop,
            ground_labels=ground_labels,
            reference=True,
        )
    )
    rows = [gt_row]
    for stage, path in stage_paths.items():
        art = Artifact(path)
        joints = art.read("joints")
        if joints.shape != gt_joints.shape:
            raise ArtifactError(
                f"{path}: joints {joints.shape} do not match the ground truth {gt_joints.shape} "
                f"of {gt_path}"
            )
        if art.fps != gt.fps:
            raise ArtifactError(f"{path}: fps {art.fps} differs from the ground truth's {gt.fps}")
        row = {**meta, "stage": stage, "frames": joints.shape[0], "fps": gt.fps}
        row.update(estimation_metrics(joints, gt_joints))
        row.update(
            stage_plausibility(
                art,
                labels,
                opts,
                ground_z=ground_z,
                score_cop=score_cop,
                ground_labels=ground_labels,
            )
        )
        rows.append(row)
    return pd.DataFrame(rows)


# --- aggregation ------------------------------------------------------------------------------

_MAX = ("penetration_max_mm", "friction_violation_max_N", "force_cap_violation_max_N")
_MIN = ("normal_force_min_N",)
_SUM = ("cop_frames",)


def _weights(group: pd.DataFrame, metric: str) -> np.ndarray:
    """Chunk weights of a mean column: the frames, or the point-frames behind the figure."""
    frames = group["frames"].to_numpy(dtype=float)
    if metric == "penetration_mm" and "penetration_frac" in group:
        return frames * group["penetration_frac"].to_numpy(dtype=float)
    if metric == "foot_skate_mm" and "gt_contact_frac" in group:
        return frames * group["gt_contact_frac"].to_numpy(dtype=float)
    if metric == "cop_inside_support_frac" and "cop_frames" in group:
        return group["cop_frames"].to_numpy(dtype=float)
    return frames


def nan_weighted_mean(values: np.ndarray, weights: np.ndarray) -> float:
    """Weighted mean over the entries with a finite value (NaN if none).

    Where the finite entries' weights sum to 0 (e.g. penetration_mm = 0 of chunks without
    penetration), their plain mean.
    """
    v = np.asarray(values, dtype=float)
    w = np.nan_to_num(np.asarray(weights, dtype=float))
    ok = np.isfinite(v)
    if not ok.any():
        return float("nan")
    if w[ok].sum() <= 0:
        return float(v[ok].mean())
    return float(np.average(v[ok], weights=w[ok]))


def _aggregate(group: pd.DataFrame, metric: str) -> float:
    v = group[metric].to_numpy(dtype=float)
    if metric in _MAX + _MIN + _SUM:
        if not np.isfinite(v).any():
            return float("nan")
        return float(
            np.nanmax(v) if metric in _MAX else np.nanmin(v) if metric in _MIN else np.nansum(v)
        )
    return nan_weighted_mean(v, _weights(group, metric))


def _weighted(group: pd.DataFrame) -> pd.Series:
    out: dict[str, Any] = {}
    for m in (*METRIC_NAMES, *PLAUSIBILITY_NAMES):
        if m in group:
            out[m] = _aggregate(group, m)
    if "residual_forces" in group:
        kinds = sorted(set(group["residual_forces"].dropna().astype(str)))
        out["residual_forces"] = "+".join(kinds)
    out["frames"] = int(group["frames"].to_numpy(dtype=float).sum())
    out["chunks"] = len(group)
    return pd.Series(out)


CHUNK_KEYS: tuple[str, ...] = ("dataset", "subject", "sequence", "chunk")


def missing_stage_rows(per_chunk: pd.DataFrame, stages: Sequence[str]) -> list[str]:
    """``"<dataset>/<subject>/<sequence>/<chunk>: <stage>"`` for every chunk of ``per_chunk``
    that has no row for one of ``stages`` (so a table would average fewer chunks)."""
    keys = [k for k in CHUNK_KEYS if k in per_chunk]
    missing = []
    for key, group in per_chunk.groupby(keys, sort=True):
        have = set(group["stage"])
        name = "/".join(str(k) for k in (key if isinstance(key, tuple) else (key,)))
        missing += [f"{name}: {stage}" for stage in stages if stage not in have]
    return missing


def summarize(per_chunk: pd.DataFrame, stage_order: Sequence[str] | None = None) -> pd.DataFrame:
    """Per split x action x stage, plus an ``all`` action per split: frame-weighted means over
    the chunks that have a value (penetration_mm weighted by penetrating point-frames,
    foot_skate_mm by GT contact point-frames, cop_inside_support_frac by its scored frames),
    maxima (``*_max_*``), minima (``normal_force_min_N``) and the sum of ``cop_frames``."""
    stage_order = list(stage_order or dict.fromkeys(per_chunk["stage"]))
    parts = []
    for (split, action, stage), g in per_chunk.groupby(["split", "action", "stage"]):
        parts.append({"split": split, "action": action, "stage": stage, **_weighted(g)})
    for (split, stage), g in per_chunk.groupby(["split", "stage"]):
        parts.append({"split": split, "action": "all", "stage": stage, **_weighted(g)})
    table = pd.DataFrame(parts)
    table["stage"] = pd.Categorical(table["stage"], categories=stage_order, ordered=True)
    table["_all"] = table["action"] != "all"
    table = table.sort_values(
        ["split", "_all", "action", "stage"], ascending=[False, True, True, True]
    )
    return table.drop(columns="_all").reset_index(drop=True)


# --- markdown ---------------------------------------------------------------------------------


def _fmt(value: Any, digits: int) -> str:
    try:
        x = float(value)
    except (TypeError, ValueError):
        return str(value)
    if math.isnan(x):
        return "n/a"
    return f"{x:.{digits}f}"


def _digits(metric: str) -> int:
    if metric == "cop_frames":
        return 0
    if metric.endswith(("_frac", "_bw")):
        return 3
    return 2


def _sections(summary: pd.DataFrame) -> list[tuple[str, str, pd.DataFrame]]:
    """(split, action, rows) in table order: the val split first, ``all`` first per split."""
    out = []
    for split in sorted(summary["split"].unique(), key=lambda s: (s != "val", s)):
        sub = summary[summary["split"] == split]
        for action in ["all", *sorted(a for a in sub["action"].unique() if a != "all")]:
            out.append((split, action, sub[sub["action"] == action]))
    return out


def _table(rows: pd.DataFrame, cols: Sequence[str], fmt: Mapping[str, int]) -> list[str]:
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, r in rows.iterrows():
        vals = []
        for c in cols:
            if c == "stage":
                vals.append(str(r[c]))
            elif c == "frames":
                vals.append(str(int(r[c])))
            else:
                vals.append(_fmt(r[c], fmt.get(c, 2)))
        lines.append("| " + " | ".join(vals) + " |")
    return lines


def estimation_markdown(summary: pd.DataFrame, dataset: str, fps: float) -> str:
    """The estimation tables (stages with no estimation metric, such as ``gt``, left out)."""
    est = [m for m in METRIC_NAMES if m in summary]
    has_est = summary[est].notna().any(axis=1) if est else pd.Series(False, index=summary.index)
    rows = summary[has_est]
    lines = [f"# Estimation metrics: dataset `{dataset}`, {fps:g} fps", ""]
    lines.append(
        "Errors in mm against the ingested ground truth (`mpjpe_mm` root-aligned, 15 joints, no "
        "Procrustes; `foot_vxy_err_mm` per frame). Frame-weighted means over chunks; `frames` is "
        "the number of frames behind each figure. The headline split is `val`: its subjects fed "
        "no fitted prior."
    )
    for split, action, t in _sections(rows):
        lines += ["", f"## split `{split}`, action `{action}`", ""]
        lines += _table(t, ["stage", "frames", *est], dict.fromkeys(est, 1))
    return "\n".join(lines) + "\n"


def plausibility_markdown(
    summary: pd.DataFrame, dataset: str, fps: float, options: Mapping[str, Any] | None = None
) -> str:
    """The "Physics plausibility" tables, per split and action, ``gt`` beside the stages."""
    opts = _options(options)
    cols = [m for m in PLAUSIBILITY_NAMES if m in summary]
    lines = [f"# Physics plausibility: dataset `{dataset}`, {fps:g} fps", ""]
    lines.append(
        "`root_residual_N_per_kg` (`_torque_Nm_per_kg`): norm of the root residual force "
        "(torque about the root) of eq. 3 per kg of body mass, mean over frames 1..T-2, "
        f"finite differences `{FD_SCHEME}`. `residual_forces`: `{ESTIMATED}` = with the "
        f"stage's own contact forces; `{BEST_NONNEG}` = the stage has no forces (and `gt`, the "
        "ground-truth motion itself): the residual with the best non-negative forces, per frame "
        "the non-negative least-squares forces at the 8 foot contact points inside the "
        f"4-edge friction pyramid (mu = {opts['friction_mu']:g}) at points at most "
        f"{opts['best_forces_max_height_m']:g} m above the ground, i.e. the least residual any "
        "feasible foot forces leave. Penetration: contact points below the ground "
        "(`penetration_mm` mean depth over penetrating point-frames, `_max_mm` the deepest, "
        "`_frac` the fraction of point-frames). `foot_skate_mm`: horizontal contact-point motion "
        "per frame while the ground truth has the point in contact (GT height < "
        f"{opts['contact_height_m']:g} m and speed < {opts['contact_speed_mps']:g} m/s; "
        "`gt_contact_frac` the fraction of point-frames in contact). Force checks "
        "(`normal_force_min_N` .. `swing_load_frac_bw`) only for stages with estimated forces "
        "(`swing_load_frac_bw` also for `gt`, with its best non-negative forces; a foot is in "
        "swing when all its ground-truth points are higher than the contact height); "
        "`cop_inside_support_frac` only for `standing` sequences (`cop_frames` frames behind it). "
        "n/a: not applicable. Frame-weighted means over the chunks that have a value; maxima "
        "and minima over chunks (docs/metrics.md)."
    )
    fmt = {m: _digits(m) for m in cols}
    motion = [c for c in ("residual_forces", *cols) if c in summary and c not in FORCE_CHECK_NAMES]
    forces = [c for c in cols if c in FORCE_CHECK_NAMES]
    for split, action, t in _sections(summary):
        lines += ["", f"## split `{split}`, action `{action}`", ""]
        lines += _table(t, ["stage", "frames", *motion], fmt)
        if forces:
            lines += ["", "Contact-force checks:", ""]
            lines += _table(t, ["stage", "frames", *forces], fmt)
    return "\n".join(lines) + "\n"


def markdown_tables(
    summary: pd.DataFrame, dataset: str, fps: float, options: Mapping[str, Any] | None = None
) -> str:
    """Markdown: the estimation tables (headline: val, all actions, first), then the physics
    plausibility tables when the summary has them."""
    text = estimation_markdown(summary, dataset, fps)
    if any(m in summary for m in PLAUSIBILITY_NAMES):
        text += "\n" + plausibility_markdown(summary, dataset, fps, options)
    return text
