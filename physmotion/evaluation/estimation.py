"""Per-chunk evaluation and per-dataset tables: estimation and physical-plausibility metrics.

``evaluate_chunk`` scores every motion-bearing stage of one chunk against the ingested ground
truth (physmotion.evaluation.metrics) and checks its physics (physmotion.evaluation.plausibility):
one row per stage, plus a row ``stage = gt`` with the ground truth's own plausibility (its
estimation columns are NaN), at the working fps and at every rate of ``evaluate.extra_fps`` (25 fps,
the rate of the paper's comparison with PhysCap: every 2nd frame, frames 0, 2, 4, ..., of estimate
and ground truth alike, scored as a 25 fps motion). ``summarize`` averages the chunk rows per split,
action, fps and stage (frame weighted, NaN-aware); ``markdown_tables`` renders both families of
tables (docs/metrics.md).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from physmotion.body import contacts
from physmotion.evaluation import plausibility as pl
from physmotion.evaluation.metrics import METRIC_NAMES, estimation_metrics
from physmotion.evaluation.plausibility import FORCE_CHECK_NAMES, PLAUSIBILITY_NAMES
from physmotion.evaluation.rates import evaluation_rates
from physmotion.io.artifacts import METADATA_KEYS, Artifact, ArtifactError
from physmotion.io.sheet import SPLIT_ORDER, split_order_key
from physmotion.io.tables import markdown_table

GT_STAGE = "gt"
"""The ``stage`` of the ground truth's own plausibility row."""
ESTIMATED, BEST_NONNEG = "estimated", "best_nonneg"
"""Values of the ``residual_forces`` column: the stage's own forces, or the best ones."""
COP_ACTIONS: tuple[str, ...] = ("standing",)
"""Actions whose sequences get the centre-of-pressure check (quasi-static support)."""
FD_SCHEME = "paper"
"""Finite-difference scheme of the residual (physmotion.dynamics.finite_differences)."""

EVALUATE_DEFAULTS: dict[str, float] = {
    "contact_height_m": pl.CONTACT_HEIGHT_M,
    "contact_speed_mps": pl.CONTACT_SPEED_MPS,
    "best_forces_max_height_m": pl.BEST_FORCES_MAX_HEIGHT_M,
    "friction_mu": contacts.FRICTION_MU,
}
"""The ``evaluate:`` config keys the evaluation reads, with their defaults."""

_MOTION = ("root_pos", "root_quat", "local_quat", "bone_lengths")


def _options(options: Mapping[str, Any] | None) -> dict[str, float]:
    opts = dict(EVALUATE_DEFAULTS)
    opts.update({k: float(v) for k, v in (options or {}).items() if k in EVALUATE_DEFAULTS})
    return opts


def _motion(art: Artifact, step: int = 1) -> dict[str, np.ndarray]:
    """The motion datasets, every ``step``-th frame (frames 0, step, 2 step, ...)."""
    out = {name: art.read(name) for name in _MOTION}
    return {k: v if k == "bone_lengths" else v[::step] for k, v in out.items()}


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
    step: int = 1,
) -> dict[str, Any]:
    """``residual_forces`` and every plausibility column for one stage artifact.

    With ``contact/forces`` (a physics stage): the force checks on them, and the residual
    ``dynamics/root_residual`` if the artifact has it, else physmotion.dynamics.rnea' residual of
    the stage's motion with those forces. Without forces (ik, smooth, kinfit, the ground
    truth): the residual with ``best_nonnegative_forces`` and NaN force checks (with
    ``reference``, the ground truth's row, the swing load of those best forces as a
    reference). Contact points by forward kinematics of the stage's own rotations and bone
    lengths; ``ground_labels`` (``gt_ground_labels``) decide which feet are in swing.

    ``step`` > 1 scores every ``step``-th frame (0, step, 2 step, ...) as a motion at
    ``fps / step``: motion and forces subsampled, finite differences (residual, best forces)
    at that rate, and the residual always recomputed (a stored one is of the full rate).
    ``gt_labels`` and ``ground_labels`` must be of the subsampled frames.
    """
    opts = _options(options)
    motion = _motion(art, step)
    fps = art.fps / step
    points = pl.contact_points_from_motion(**motion)
    t = points.shape[0]
    body = pl.body_of(motion["bone_lengths"])
    forces = None
    reference_forces = None
    if "contact/forces" in art:
        forces = art.read("contact/forces")[::step]
        if forces.shape != (t, contacts.NUM_CONTACTS, 3):
            raise ArtifactError(f"{art.path}: contact/forces {forces.shape}, expected ({t}, 8, 3)")
        if step == 1 and "dynamics/root_residual" in art:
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


def align_horizontally(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """``pred`` (T, J, 3) turned about z and shifted in x, y onto ``gt``: the least-squares
    rigid motion of the ground plane over all frames and joints (heights kept: both frames are
    z up with the floor at 0, so what differs is the heading and the origin on the floor)."""
    p, g = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    pc, gc = p[..., :2].reshape(-1, 2).mean(0), g[..., :2].reshape(-1, 2).mean(0)
    a, b = p[..., :2].reshape(-1, 2) - pc, g[..., :2].reshape(-1, 2) - gc
    u, _, vt = np.linalg.svd(b.T @ a)
    rot = u @ np.diag([1.0, np.sign(np.linalg.det(u @ vt))]) @ vt  # a proper rotation
    out = p.copy()
    out[..., :2] = (p[..., :2] - pc) @ rot.T + gc
    return out


def evaluate_chunk(
    gt_path: str | os.PathLike | None,
    stage_paths: Mapping[str, str],
    options: Mapping[str, Any] | None = None,
    *,
    ground_z: float | None = None,
    align: bool = False,
) -> pd.DataFrame:
    """Per evaluated frame rate (the working fps, then ``extra_fps``), one row per stage (the
    ``gt`` row first): sequence metadata, frames and fps (of that rate), every estimation
    metric (NaN for ``gt``), ``residual_forces`` and every plausibility metric.

    A rate fps / k scores frames 0, k, 2k, ... of the ground truth and of every stage as a
    motion sampled at that rate (dt = k / fps): the same figures as evaluating artifacts
    sampled at that rate from frame 0 (GT contact labels, velocities, finite differences and
    best forces at that rate; per-frame metrics per frame of that rate).

    Without ground truth (``gt_path`` None: a dataset of video or detections only) there is no
    ``gt`` row, the estimation metrics are NaN, and the plausibility metrics that need the
    ground truth's contact states (``swing_load_frac_bw``, ``cop_inside_support_frac``) are NaN;
    foot skate then uses each stage's *own* contact labels (the same height and speed test on
    its own contact points), and ``gt_contact_frac`` is the fraction of those.

    Args:
        gt_path: the chunk's ``ingest.h5``, or None.
        stage_paths: stage name -> artifact path, in table order.
        options: the ``evaluate:`` config section (EVALUATE_DEFAULTS for missing keys;
            ``extra_fps``: the rates besides the working fps, default
            physmotion.evaluation.rates.EVALUATE_EXTRA_FPS).
        ground_z: the ground height; None: the ground truth's (``ground_offset_m`` of its
            ingest), or 0 without ground truth.
        align: the stages' world frame is not the ground truth's (detections whose camera was
            estimated from the floor, ``camera_source`` estimated): their joints are aligned
            to the ground truth by :func:`align_horizontally`, per stage, before the
            estimation metrics (column ``aligned``).
    """
    if gt_path is None:
        return _evaluate_without_ground_truth(stage_paths, options, ground_z or 0.0)
    opts = _options(options)
    gt = Artifact(gt_path)
    rates = evaluation_rates(gt.fps, (options or {}).get("extra_fps"))
    gt_joints_full = gt.read("joints")
    ground_z = _ground_z(gt) if ground_z is None else ground_z
    score_cop = str(gt.attrs.get("action", "")) in COP_ACTIONS
    meta = {k: gt.attrs.get(k, "") for k in METADATA_KEYS}
    stages: dict[str, tuple[Artifact, np.ndarray]] = {}
    for stage, path in stage_paths.items():
        art = Artifact(path)
        joints = art.read("joints")
        if joints.shape != gt_joints_full.shape:
            raise ArtifactError(
                f"{path}: joints {joints.shape} do not match the ground truth "
                f"{gt_joints_full.shape} of {gt_path}"
            )
        if art.fps != gt.fps:
            raise ArtifactError(f"{path}: fps {art.fps} differs from the ground truth's {gt.fps}")
        stages[stage] = (art, joints if not align else align_horizontally(joints, gt_joints_full))
    rows = []
    for rate, step in rates:
        gt_joints = gt_joints_full[::step]
        gt_points = pl.contact_points_from_motion(**_motion(gt, step))
        labels = pl.gt_contact_labels(
            gt_points, rate, opts["contact_height_m"], opts["contact_speed_mps"], ground_z
        )
        ground_labels = pl.gt_ground_labels(gt_points, opts["contact_height_m"], ground_z)
        common = {"ground_z": ground_z, "score_cop": score_cop, "ground_labels": ground_labels}
        gt_row = {**meta, "stage": GT_STAGE, "frames": gt_joints.shape[0], "fps": rate}
        gt_row["aligned"] = bool(align)
        gt_row.update(dict.fromkeys(METRIC_NAMES, float("nan")))
        gt_row.update(stage_plausibility(gt, labels, opts, **common, reference=True, step=step))
        rows.append(gt_row)
        for stage, (art, joints) in stages.items():
            row = {**meta, "stage": stage, "frames": gt_joints.shape[0], "fps": rate}
            row["aligned"] = bool(align)
            row.update(estimation_metrics(joints[::step], gt_joints))
            row.update(stage_plausibility(art, labels, opts, **common, step=step))
            rows.append(row)
    return pd.DataFrame(rows)


def _evaluate_without_ground_truth(
    stage_paths: Mapping[str, str], options: Mapping[str, Any] | None, ground_z: float
) -> pd.DataFrame:
    """``evaluate_chunk`` for a chunk without ground truth: plausibility only, each stage
    judged on its own contact states."""
    if not stage_paths:
        raise ValueError("evaluate_chunk: no ground truth and no stage to evaluate")
    opts = _options(options)
    arts = {stage: Artifact(path) for stage, path in stage_paths.items()}
    first = next(iter(arts.values()))
    frames = {a.read("joints").shape[0] for a in arts.values()}
    fps_set = {a.fps for a in arts.values()}
    if len(frames) != 1 or len(fps_set) != 1:
        raise ArtifactError(
            "stages of one chunk differ in frames or fps: "
            + ", ".join(
                f"{a.path} ({a.read('joints').shape[0]} at {a.fps:g})" for a in arts.values()
            )
        )
    rates = evaluation_rates(first.fps, (options or {}).get("extra_fps"))
    meta = {k: first.attrs.get(k, "") for k in METADATA_KEYS}
    nan = float("nan")
    rows = []
    for rate, step in rates:
        for stage, art in arts.items():
            points = pl.contact_points_from_motion(**_motion(art, step))
            own = pl.gt_contact_labels(
                points, rate, opts["contact_height_m"], opts["contact_speed_mps"], ground_z
            )
            row = {**meta, "stage": stage, "frames": points.shape[0], "fps": rate}
            row.update(dict.fromkeys(METRIC_NAMES, nan))
            row.update(stage_plausibility(art, own, opts, ground_z=ground_z, step=step))
            row.update(swing_load_frac_bw=nan, cop_inside_support_frac=nan, cop_frames=0.0)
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


def _rate_key(fps: Any) -> float:
    """An fps as compared across tables (metrics.tsv stores 4 decimals)."""
    return round(float(fps), 3)


def missing_stage_rows(
    per_chunk: pd.DataFrame, stages: Sequence[str], rates: Sequence[float] | None = None
) -> list[str]:
    """``"<dataset>/<subject>/<sequence>/<chunk>: <stage>"`` for every chunk of ``per_chunk``
    that has no row for one of ``stages`` (so a table would average fewer chunks).

    With an ``fps`` column, per evaluated rate (``rates``; None: every rate ``per_chunk``
    has): ``"<dataset>/<subject>/<sequence>/<chunk> at <rate> fps: <stage>"``.
    """
    keys = [k for k in CHUNK_KEYS if k in per_chunk]
    by_rate = "fps" in per_chunk
    if by_rate:
        wanted = sorted(
            {_rate_key(r) for r in (per_chunk["fps"] if rates is None else rates)}, reverse=True
        )
    missing = []
    for key, group in per_chunk.groupby(keys, sort=True):
        name = "/".join(str(k) for k in (key if isinstance(key, tuple) else (key,)))
        if not by_rate:
            have = set(group["stage"])
            missing += [f"{name}: {stage}" for stage in stages if stage not in have]
            continue
        have_at = set(zip(group["fps"].map(_rate_key), group["stage"], strict=True))
        for rate in wanted:
            missing += [
                f"{name} at {rate:g} fps: {stage}"
                for stage in stages
                if (rate, stage) not in have_at
            ]
    return missing


def summarize(per_chunk: pd.DataFrame, stage_order: Sequence[str] | None = None) -> pd.DataFrame:
    """Per split x action x fps x stage, plus an ``all`` action per split: frame-weighted
    means over the chunks that have a value (penetration_mm weighted by penetrating
    point-frames, foot_skate_mm by GT contact point-frames, cop_inside_support_frac by its
    scored frames), maxima (``*_max_*``), minima (``normal_force_min_N``) and the sum of
    ``cop_frames``. Rows ordered split (``SPLIT_ORDER``: val, test, train), action (``all``
    first), fps (the working rate first), stage."""
    stage_order = list(stage_order or dict.fromkeys(per_chunk["stage"]))
    rate = ["fps"] if "fps" in per_chunk else []
    parts = []
    for key, g in per_chunk.groupby(["split", "action", *rate, "stage"]):
        parts.append(dict(zip(["split", "action", *rate, "stage"], key, strict=True)))
        parts[-1].update(_weighted(g))
    for key, g in per_chunk.groupby(["split", *rate, "stage"]):
        parts.append({"action": "all", **dict(zip(["split", *rate, "stage"], key, strict=True))})
        parts[-1].update(_weighted(g))
    table = pd.DataFrame(parts)
    first = ["split", "action", *rate, "stage"]
    table = table[first + [c for c in table.columns if c not in first]]
    table["stage"] = pd.Categorical(table["stage"], categories=stage_order, ordered=True)
    table["_all"] = table["action"] != "all"
    table["_split"] = table["split"].map(lambda s: SPLIT_ORDER.index(s) if s in SPLIT_ORDER else 9)
    order = ["_split", "split", "_all", "action", *rate, "stage"]
    ascending = [True, True, True, True, *([False] * len(rate)), True]
    table = table.sort_values(order, ascending=ascending)
    return table.drop(columns=["_all", "_split"]).reset_index(drop=True)


# --- markdown ---------------------------------------------------------------------------------


def _digits(metric: str) -> int:
    if metric == "cop_frames":
        return 0
    if metric.endswith(("_frac", "_bw")):
        return 3
    return 2


def _sections(summary: pd.DataFrame) -> list[tuple[str, str, float | None, pd.DataFrame]]:
    """(split, action, fps, rows) in table order: the splits in ``SPLIT_ORDER`` (val, test,
    train), ``all`` first per
    split, the working (highest) rate first per action (fps None without an ``fps`` column)."""
    out = []
    for split in sorted(summary["split"].unique(), key=split_order_key):
        sub = summary[summary["split"] == split]
        for action in ["all", *sorted(a for a in sub["action"].unique() if a != "all")]:
            rows = sub[sub["action"] == action]
            if "fps" not in rows:
                out.append((split, action, None, rows))
                continue
            for rate in sorted(rows["fps"].unique(), reverse=True):
                out.append((split, action, float(rate), rows[rows["fps"] == rate]))
    return out


def _heading(split: str, action: str, rate: float | None) -> str:
    where = f"## split `{split}`, action `{action}`"
    return where if rate is None else f"{where}, {rate:g} fps"


def _summary_rates(summary: pd.DataFrame, fps: float) -> list[float]:
    """The summary's rates, highest first (``[fps]`` without an ``fps`` column)."""
    if "fps" not in summary:
        return [float(fps)]
    return sorted({float(r) for r in summary["fps"]}, reverse=True)


def _rates_title(rates: Sequence[float]) -> str:
    names = [f"{r:g}" for r in rates]
    return (", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else names[0]) + " fps"


def _subsampled(rates: Sequence[float], fps: float) -> list[str]:
    """ "25 fps (every 2nd frame: frames 0, 2, 4, ...)" for every rate below the working fps."""
    out = []
    for r in rates:
        step = round(float(fps) / r)
        if step > 1:
            nth = {2: "2nd", 3: "3rd"}.get(step, f"{step}th")
            out.append(f"{r:g} fps (every {nth} frame: frames 0, {step}, {2 * step}, ...)")
    return out


def estimation_markdown(summary: pd.DataFrame, dataset: str, fps: float) -> str:
    """The estimation tables (stages with no estimation metric, such as ``gt``, left out)."""
    est = [m for m in METRIC_NAMES if m in summary]
    has_est = summary[est].notna().any(axis=1) if est else pd.Series(False, index=summary.index)
    rows = summary[has_est]
    rates = _summary_rates(summary, fps)
    lines = [f"# Estimation metrics: dataset `{dataset}`, {_rates_title(rates)}", ""]
    lines.append(
        "Errors in mm against the ingested ground truth (`mpjpe_mm` root-aligned, 15 joints, no "
        "Procrustes; `foot_vxy_err_mm` per frame). Frame-weighted means over chunks; `frames` is "
        "the number of frames behind each figure. Neither `val` nor `test` subjects fed a fitted "
        "prior; settings are confirmed on `val`, and nothing is chosen on `test`, which is "
        "reported once."
    )
    sub = _subsampled(rates, fps)
    if sub:
        lines += [
            "",
            f"Frame rates: {fps:g} fps is the working rate (every frame); "
            + "; ".join(sub)
            + " scores those frames of the estimate and of the ground truth as a motion at that "
            "rate"
            + (" (25 fps: the paper's comparison with PhysCap)" if 25.0 in rates else "")
            + ". `e_smooth_mm`, `sigma_smooth_mm` and `foot_vxy_err_mm` are per frame of the "
            "table's rate: a "
            f"constant velocity error gives {round(fps / rates[-1])} times the {fps:g} fps value "
            f"per frame at {rates[-1]:g} fps (about what the fits show), noise independent from "
            "frame to frame about the same value.",
        ]
    if rows.empty:
        lines += [
            "",
            "No ground truth in this dataset: the estimation metrics are n/a; the physics "
            "plausibility tables below judge each stage on its own contact states.",
        ]
    for split, action, rate, t in _sections(rows):
        lines += ["", _heading(split, action, rate), ""]
        lines += markdown_table(t, ["stage", "frames", *est], dict.fromkeys(est, 1))
    return "\n".join(lines) + "\n"


def plausibility_markdown(
    summary: pd.DataFrame, dataset: str, fps: float, options: Mapping[str, Any] | None = None
) -> str:
    """The "Physics plausibility" tables, per split and action, ``gt`` beside the stages."""
    opts = _options(options)
    cols = [m for m in PLAUSIBILITY_NAMES if m in summary]
    rates = _summary_rates(summary, fps)
    lines = [f"# Physics plausibility: dataset `{dataset}`, {_rates_title(rates)}", ""]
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
    sub = _subsampled(rates, fps)
    if sub:
        lines += [
            "",
            "Frame rates: at "
            + "; ".join(sub)
            + " the motion of every stage and of the ground truth is scored as a motion sampled "
            "at that rate: GT contact labels from those frames (speeds at that rate), the root "
            "residual recomputed by finite differences at that rate with the stage's forces at "
            f"those frames (a stored {fps:g} fps residual is not used), the best non-negative "
            "forces of that motion; `foot_skate_mm` per frame of that rate.",
        ]
    fmt = {m: _digits(m) for m in cols}
    motion = [c for c in ("residual_forces", *cols) if c in summary and c not in FORCE_CHECK_NAMES]
    forces = [c for c in cols if c in FORCE_CHECK_NAMES]
    for split, action, rate, t in _sections(summary):
        lines += ["", _heading(split, action, rate), ""]
        lines += markdown_table(t, ["stage", "frames", *motion], fmt)
        if forces:
            lines += ["", "Contact-force checks:", ""]
            lines += markdown_table(t, ["stage", "frames", *forces], fmt)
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
