"""Per-chunk evaluation and per-dataset tables of the estimation metrics."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from physmotion.io.artifacts import METADATA_KEYS, Artifact, ArtifactError
from physmotion.metrics import METRIC_NAMES, estimation_metrics


def evaluate_chunk(gt_path: str | os.PathLike, stage_paths: Mapping[str, str]) -> pd.DataFrame:
    """One row per stage: sequence metadata, frames, fps and every estimation metric."""
    gt = Artifact(gt_path)
    gt_joints = gt.read("joints")
    rows = []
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
        row = {k: gt.attrs.get(k, "") for k in METADATA_KEYS}
        row.update(stage=stage, frames=joints.shape[0], fps=gt.fps)
        row.update(estimation_metrics(joints, gt_joints))
        rows.append(row)
    return pd.DataFrame(rows)


def _weighted(group: pd.DataFrame) -> pd.Series:
    w = group["frames"].to_numpy(dtype=float)
    out = {m: float(np.average(group[m].to_numpy(dtype=float), weights=w)) for m in METRIC_NAMES}
    out["frames"] = int(w.sum())
    out["chunks"] = len(group)
    return pd.Series(out)


def summarize(per_chunk: pd.DataFrame, stage_order: Sequence[str] | None = None) -> pd.DataFrame:
    """Frame-weighted means per split x action x stage, plus an ``all`` action per split."""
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


def markdown_tables(summary: pd.DataFrame, dataset: str, fps: float) -> str:
    """Markdown: the headline (val, all actions) first, then per split and action."""
    cols = ["stage", "frames", *METRIC_NAMES]
    lines = [f"# Estimation metrics: dataset `{dataset}`, {fps:g} fps", ""]
    lines.append(
        "Errors in mm against the ingested ground truth (`mpjpe_mm` root-aligned, 15 joints, no "
        "Procrustes; `foot_vxy_err_mm` per frame). Frame-weighted means over chunks; `frames` is "
        "the number of frames behind each figure. The headline split is `val`: its subjects fed "
        "no fitted prior."
    )
    for split in sorted(summary["split"].unique(), key=lambda s: s != "val"):
        sub = summary[summary["split"] == split]
        for action in ["all", *sorted(a for a in sub["action"].unique() if a != "all")]:
            t = sub[sub["action"] == action]
            lines += ["", f"## split `{split}`, action `{action}`", ""]
            lines.append("| " + " | ".join(cols) + " |")
            lines.append("|" + "|".join("---" for _ in cols) + "|")
            for _, r in t.iterrows():
                vals = [str(r["stage"]), str(int(r["frames"]))]
                vals += [f"{r[m]:.1f}" for m in METRIC_NAMES]
                lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"
